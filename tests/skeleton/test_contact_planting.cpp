// SPDX-License-Identifier: MIT
// Feet planted (skeleton/contact_planting.hpp): a hand-built biped whose body sinks through the
// floor and whose marked foot slides, checked against what the header promises: no leg joint
// under the floor, a held foot still and on the floor, bone lengths and the trunk as given,
// untouched frames exact, eval::ground_contact's slide lower; a doubtful mark and a rig without
// legs left alone; bad input refused.
#include <algorithm>
#include <cmath>
#include <vector>

#include "catch.hpp"

#include <samor/eval/ground_contact.hpp>
#include <samor/skeleton/contact_planting.hpp>

#include "hand_built_biped.hpp"

using namespace samor;
using samor::test::Biped;
using samor::test::bone_length;
using samor::test::frames_of;

namespace {
using P = Tensor<double, dynamic_shape<3>>;
using C = Tensor<float, dynamic_shape<2>>;

// The biped of hand_built_biped.hpp with its knees a little bent (FABRIK bends a chain that is
// not straight); its arm is not a leg: its lowest joint stands 0.5 above the floor.
Biped bent_biped() { return Biped(0.03); }

// The biped with two more toes on its right ankle (12) beside toe 13, a little above it so that
// 13 stays the foot: the chicken's foot of several toes.
struct ThreeToedBiped {
  std::vector<int> parents;
  std::vector<PartSlot> slots;
  Tensor<double, dynamic_shape<2>> standing{{16, 3}};  // (J, 3)
  explicit ThreeToedBiped(const Biped& base) : parents(base.parents), slots(base.slots) {
    parents.insert(parents.end(), {12, 12});
    slots.insert(slots.end(), {PartSlot::hind_right, PartSlot::hind_right});
    for (index_t j = 0; j < 14; ++j)
      for (int a = 0; a < 3; ++a) standing(j, a) = base.standing(j, a);
    const double toes[2][3] = {{-0.14, 0.005, 0.06}, {-0.06, 0.005, 0.06}};
    for (int i = 0; i < 2; ++i)
      for (int a = 0; a < 3; ++a) standing(14 + i, a) = toes[i][a];
  }
  static constexpr index_t joints = 16;
};

void check_bones_and_trunk(const P& p, const P& given, const Biped& b) {
  for (index_t t = 0; t < p.extents()[0]; ++t) {
    for (int j = 1; j < 14; ++j) CHECK(bone_length(p, t, j, b.parents[j]) == Approx(bone_length(given, t, j, b.parents[j])).margin(1e-9));
    for (int j : {0, 1, 2, 3, 4, 5, 6, 10})  // the trunk, the arm and the hips never move
      for (int a = 0; a < 3; ++a) CHECK(p(t, j, a) == given(t, j, a));
  }
}
}  // namespace

TEST_CASE("contact planting: a body sunk through the floor bends its legs to stand on it", "[skeleton][contacts]") {
  const Biped b = bent_biped();
  const index_t T = 8;
  P p = frames_of(b, T);
  // Frames 2..5 sink the whole body 0.01 to 0.04 (a generated walk's bob): the toes, then the ankles,
  // go under the floor.
  for (index_t t = 2; t < 6; ++t)
    for (index_t j = 0; j < b.joints(); ++j) p(t, j, 1) -= 0.01 * static_cast<double>(t - 1);
  const P given = p;
  const C none({T, b.joints()});  // no contact marked: only the lifts
  const auto r = plant_contacts(p, b.parents, b.standing, b.slots, none);
  CHECK(r.legs == 2);  // the arm is no leg
  CHECK(r.contacts == 0);
  CHECK(r.frames_changed == 4);
  CHECK(r.largest_move > 0.03);
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < b.joints(); ++j) CHECK(p(t, j, 1) >= -1e-6);
  check_bones_and_trunk(p, given, b);
  for (index_t t : {0, 1, 6, 7})
    for (index_t i = 0; i < b.joints() * 3; ++i) CHECK(p.data()[t * b.joints() * 3 + i] == given.data()[t * b.joints() * 3 + i]);
  // The toes lifted straight up onto the floor, the legs folded to reach: hip to toe shorter.
  for (index_t t = 2; t < 6; ++t)
    for (int toe : {9, 13}) {
      CHECK(p(t, toe, 0) == Approx(given(t, toe, 0)).margin(1e-6));
      CHECK(p(t, toe, 1) == Approx(0.0).margin(1e-6));
      CHECK(p(t, toe, 2) == Approx(given(t, toe, 2)).margin(1e-6));
      CHECK(bone_length(p, t, toe, toe - 3) < bone_length(given, t, toe, toe - 3));
    }
  // eval::ground_contact, independently: nothing under the floor now, the sunk clip was.
  CHECK(eval::ground_contact(given, 20.0).deepest < -0.03);
  CHECK(eval::ground_contact(p, 20.0).deepest > -1e-6);
  // lift_legs_onto_floor is the same without marks.
  P q = given;
  CHECK(lift_legs_onto_floor(q, b.parents, b.standing, b.slots).frames_changed == 4);
  CHECK(std::equal(q.data(), q.data() + q.size(), p.data()));
}

TEST_CASE("contact planting: a foot of several toes stays one rigid piece", "[skeleton][contacts]") {
  // The biped's right ankle (12) with two more toes beside toe 13 (the chicken's foot): the
  // lifts move toe 13 with the chain hip -> knee -> ankle -> toe; the other toes hang from the
  // ankle. They must turn with the ankle as one piece (IK with the rig's bone lengths can write
  // nothing else): every distance between the ankle and its toes stays as it was.
  const ThreeToedBiped b(bent_biped());
  const auto& [parents, slots, standing] = b;
  const index_t J = ThreeToedBiped::joints, T = 6;
  P p({T, J, 3});
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) p(t, j, a) = standing(j, a) - (a == 1 ? 0.015 * static_cast<double>(t) : 0.0);  // sinking
  const P given = p;
  const auto r = lift_legs_onto_floor(p, parents, standing, slots);
  CHECK(r.legs == 2);
  CHECK(r.frames_changed >= 4);
  const std::vector<int> foot{12, 13, 14, 15};
  double ankle_turn = 0;  // how much the chain bent at the ankle (the toe bone against the shin)
  for (index_t t = 0; t < T; ++t) {
    for (std::size_t x = 0; x < foot.size(); ++x)
      for (std::size_t y = x + 1; y < foot.size(); ++y)
        CHECK(bone_length(p, t, foot[x], foot[y]) == Approx(bone_length(given, t, foot[x], foot[y])).margin(1e-9));
    for (index_t j = 0; j < J; ++j) CHECK(p(t, j, 1) >= -1e-6);
    auto angle = [&](const P& q) {
      double d = 0, a = 0, b = 0;
      for (int k = 0; k < 3; ++k) {
        const double u = q(t, 12, k) - q(t, 11, k), v = q(t, 13, k) - q(t, 12, k);
        d += u * v, a += u * u, b += v * v;
      }
      return std::acos(std::clamp(d / std::sqrt(a * b), -1.0, 1.0));
    };
    ankle_turn = std::max(ankle_turn, std::abs(angle(p) - angle(given)));
  }
  CHECK(ankle_turn > 0.01);  // the chain did bend there: a shin-only turn of the other toes would break the piece
}

TEST_CASE("contact planting: a foot of several toes marked in contact stands still as a whole", "[skeleton][contacts]") {
  // The three-toed right foot again; the body walks forward and the foot turns about the vertical
  // (a decoded foot that slides and twists on the floor), toe 13 marked in contact in frames 8..15.
  // Held, every toe stands still, not only the marked one (holding one toe tip let the others
  // swing about it), the foot one rigid piece on the floor. The knees bent 0.1, so that the leg
  // reaches the held ankle as the body walks on.
  const ThreeToedBiped b{Biped(0.1)};
  const auto& [parents, slots, standing] = b;
  const index_t J = ThreeToedBiped::joints, T = 24;
  P p({T, J, 3});
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      Vec3 v{standing(j, 0), standing(j, 1), standing(j, 2)};
      if (j >= 12) {  // the foot turns about the ankle's vertical, 0.6 degrees a frame
        const Vec3 ankle{standing(12, 0), standing(12, 1), standing(12, 2)};
        v = ankle + axis_rotation(1, deg_to_rad(0.6 * static_cast<double>(t))) * (v - ankle);
      }
      v[1] += 0.03;  // floating a little: only what is held counts as planted below
      for (int a = 0; a < 3; ++a) p(t, j, a) = v[static_cast<std::size_t>(a)] + (a == 2 ? 0.004 * static_cast<double>(t) : 0.0);
    }
  const P given = p;
  C contact({T, J});
  for (index_t t = 8; t < 16; ++t) contact(t, 13) = 0.9f;
  ContactPlantingOptions opt;
  opt.blend_frames = 2;
  const auto r = plant_contacts(p, parents, standing, slots, contact, opt);
  CHECK(r.contacts == 1);
  const std::vector<int> foot{12, 13, 14, 15};
  for (index_t t = 10; t < 14; ++t)  // where the blend is whole (FABRIK's 24 rounds reach a leg this straight to 1e-5)
    for (int j : foot)
      for (int a = 0; a < 3; ++a) CHECK(p(t, j, a) == Approx(p(10, j, a)).margin(1e-5));
  CHECK(p(12, 13, 1) == Approx(0.0).margin(1e-4));  // the marked toe on the floor (as near as FABRIK reaches the ankle)
  for (index_t t = 0; t < T; ++t)
    for (std::size_t x = 0; x < foot.size(); ++x)
      for (std::size_t y = x + 1; y < foot.size(); ++y)
        CHECK(bone_length(p, t, foot[x], foot[y]) == Approx(bone_length(given, t, foot[x], foot[y])).margin(1e-9));
  // The other toes slid before: 0.004 a frame forward and the turn.
  CHECK(std::abs(given(13, 14, 2) - given(10, 14, 2)) > 0.01);
  // eval::ground_contact, independently: the floating foot was never planted; held, it is.
  CHECK(eval::ground_contact(given, 20.0).planted == 0);
  CHECK(eval::ground_contact(p, 20.0).planted > 0);
}

TEST_CASE("contact planting: a foot joint that stands above the floor goes no lower than half as high", "[skeleton][contacts]") {
  // The rig stands on paws that are no joints: its lowest joints, the toes, stand 0.05 above the
  // floor. Sunk so that they are 0.01 above it, they are lifted to 0.025, no higher.
  Biped b = bent_biped();
  for (int j = 0; j < 14; ++j) b.standing(j, 1) += 0.05;
  P p = frames_of(b, 3);
  for (index_t j = 0; j < b.joints(); ++j) p(1, j, 1) -= 0.04;
  const P given = p;
  const auto r = lift_legs_onto_floor(p, b.parents, b.standing, b.slots);
  CHECK(r.frames_changed == 1);
  for (int toe : {9, 13}) {
    CHECK(p(1, toe, 1) == Approx(0.025).margin(1e-6));
    CHECK(p(0, toe, 1) == given(0, toe, 1));
  }
  check_bones_and_trunk(p, given, b);
}

TEST_CASE("contact planting: a foot marked in contact stands still on the floor for the contact", "[skeleton][contacts]") {
  const Biped b = bent_biped();
  const index_t T = 24;
  P p = frames_of(b, T);
  // The body walks forward (+Z) 0.004 a frame with both legs as they stand, so the right toe,
  // marked in contact in frames 8..15, slides along the floor; it floats 0.03 above it too.
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < b.joints(); ++j) {
      p(t, j, 2) += 0.004 * static_cast<double>(t);
      p(t, j, 1) += 0.03;
    }
  const P given = p;
  C contact({T, b.joints()});
  for (index_t t = 8; t < 16; ++t) contact(t, 13) = 0.9f;
  ContactPlantingOptions opt;
  opt.blend_frames = 2;
  const auto r = plant_contacts(p, b.parents, b.standing, b.slots, contact, opt);
  CHECK(r.legs == 2);
  CHECK(r.contacts == 1);
  // Held where the blend is whole (frames 8 + 2 .. 15 - 2): one spot, on the floor, the run's mean.
  for (index_t t = 10; t < 14; ++t) {
    CHECK(p(t, 13, 0) == Approx(given(8, 13, 0)).margin(1e-6));
    CHECK(p(t, 13, 1) == Approx(0.0).margin(1e-6));
    CHECK(p(t, 13, 2) == Approx(given(8, 13, 2) + 0.004 * 3.5).margin(1e-6));
  }
  check_bones_and_trunk(p, given, b);
  for (index_t t = 0; t < T; ++t)
    for (int j : {7, 8, 9})
      for (int a = 0; a < 3; ++a) CHECK(p(t, j, a) == given(t, j, a));  // the other leg stays
  // Frames more than blend_frames from the run are exact; the hold fades in and out.
  for (index_t t : {0, 1, 2, 3, 4, 5, 18, 19, 20, 21, 22, 23})
    for (index_t i = 0; i < b.joints() * 3; ++i) CHECK(p.data()[t * b.joints() * 3 + i] == given.data()[t * b.joints() * 3 + i]);
  CHECK(r.frames_changed == 12);  // 6 .. 17
  const double toe_move_6 = std::abs(p(6, 13, 2) - given(6, 13, 2)), toe_move_10 = std::abs(p(10, 13, 2) - given(10, 13, 2));
  CHECK(toe_move_6 > 0);
  CHECK(toe_move_6 < toe_move_10);
  // eval::ground_contact, independently: the floating toe was never counted as planted; now it is,
  // and it barely slides.
  const auto after = eval::ground_contact(p, 20.0);
  CHECK(after.planted > 0);
  CHECK(eval::ground_contact(given, 20.0).planted == 0);
  CHECK(after.foot_slide < 0.5 * 0.004 * 20.0);  // under half the walk's speed
}

TEST_CASE("contact planting: a doubtful mark, a rig without legs and bad input", "[skeleton][contacts]") {
  const Biped b = bent_biped();
  const index_t T = 6;
  // A foot marked in contact 0.2 above the floor is not pulled down: farther than max_move.
  P p = frames_of(b, T);
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < b.joints(); ++j) p(t, j, 1) += 0.2;
  const P given = p;
  C contact({T, b.joints()});
  for (index_t t = 0; t < T; ++t) contact(t, 13) = 1.0f;
  auto r = plant_contacts(p, b.parents, b.standing, b.slots, contact);
  CHECK(r.contacts == 0);
  CHECK(r.frames_changed == 0);
  CHECK(std::equal(p.data(), p.data() + p.size(), given.data()));
  // A snake (root and spine only) has no legs: through the floor as it is.
  const std::vector<int> chain{-1, 0, 1, 2};
  const std::vector<PartSlot> trunk{PartSlot::root, PartSlot::spine, PartSlot::spine, PartSlot::spine};
  Tensor<double, dynamic_shape<2>> lying({4, 3});
  for (int j = 0; j < 4; ++j) lying(j, 2) = 0.3 * j;
  P s({2, 4, 3});
  for (int j = 0; j < 4; ++j) s(1, j, 1) = -0.05, s(1, j, 2) = 0.3 * j, s(0, j, 2) = 0.3 * j;
  const P s_given = s;
  r = plant_contacts(s, chain, lying, trunk, C({2, 4}, 1.0f));
  CHECK(r.legs == 0);
  CHECK(std::equal(s.data(), s.data() + s.size(), s_given.data()));
  // Shapes that disagree, bad options.
  CHECK_THROWS_AS(plant_contacts(p, b.parents, b.standing, b.slots, C({T + 1, b.joints()})), shape_error);
  CHECK_THROWS_AS(plant_contacts(p, chain, b.standing, b.slots, contact), shape_error);
  ContactPlantingOptions bad;
  bad.max_move = -1;
  CHECK_THROWS_AS(plant_contacts(p, b.parents, b.standing, b.slots, contact, bad), error);
  bad = {};
  bad.iterations = 0;
  CHECK_THROWS_AS(plant_contacts(p, b.parents, b.standing, b.slots, contact, bad), error);
}
