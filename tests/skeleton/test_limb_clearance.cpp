// SPDX-License-Identifier: MIT
// Limbs kept apart (skeleton/limb_clearance.hpp): a hand-built biped whose legs scissor and an arm
// swung through the trunk, checked with eval::limb_crossings (the independent count), bone
// lengths, the trunk and untouched frames; the faster limb gives way; bad input refused.
#include <cmath>
#include <vector>

#include "catch.hpp"

#include <samor/eval/limb_crossings.hpp>
#include <samor/skeleton/limb_clearance.hpp>

#include "hand_built_biped.hpp"

using namespace samor;
using samor::test::Biped;
using samor::test::bone_length;
using samor::test::frames_of;

namespace {
using P = Tensor<double, dynamic_shape<3>>;

// Turns joints `moving` of frame t about joint `pivot` by `angle` about the forward (Z) axis.
void swing(P& p, index_t t, int pivot, const std::vector<int>& moving, double angle) {
  const double c = std::cos(angle), s = std::sin(angle), ox = p(t, pivot, 0), oy = p(t, pivot, 1);
  for (int j : moving) {
    const double x = p(t, j, 0) - ox, y = p(t, j, 1) - oy;
    p(t, j, 0) = ox + c * x - s * y;
    p(t, j, 1) = oy + s * x + c * y;
  }
}

// The least distance of every pair bones_apart watches, in every frame.
double closest_pair(const P& p, const Biped& b) {
  double least = 1e300;
  for (const auto& [x, y] : bones_apart(b.parents, b.standing, 0.06))
    for (index_t t = 0; t < p.extents()[0]; ++t) {
      const double* f = p.data() + t * b.joints() * 3;
      least = std::min(least, closest_points_of_segments(f + 3 * b.parents[x], f + 3 * x, f + 3 * b.parents[y], f + 3 * y).distance);
    }
  return least;
}
}  // namespace

TEST_CASE("limb clearance: scissored legs are turned apart about the hips, nothing else moves", "[skeleton][limbs]") {
  const Biped b;
  const index_t T = 6;
  P p = frames_of(b, T);
  // Frame 0 stands; frames 1..5 swing the left leg inwards about its hip, more each frame, until
  // its shin crosses the right one (the X of a transfer whose source's feet pass close).
  for (index_t t = 1; t < T; ++t) swing(p, t, 6, {7, 8, 9}, -0.45 - 0.05 * static_cast<double>(t));
  const P given = p;
  const auto before = eval::limb_crossings(given, b.parents, b.standing);
  REQUIRE(before.share > 0.5);
  LimbClearanceOptions opt;
  opt.smooth_frames = 0;
  const auto report = keep_limbs_apart(p, b.parents, b.standing, b.slots, opt);
  CHECK(report.frames_changed == T - 1);
  CHECK(report.largest_push > opt.clearance);  // crossed bones are pushed back across, beyond the clearance
  CHECK(eval::limb_crossings(p, b.parents, b.standing).share == 0);
  CHECK(closest_pair(p, b) >= opt.clearance - 1e-6);
  for (index_t t = 0; t < T; ++t) {
    for (index_t j = 1; j < b.joints(); ++j)  // rigid turns: every bone keeps its length
      CHECK(bone_length(p, t, static_cast<int>(j), b.parents[j]) == Approx(bone_length(given, t, static_cast<int>(j), b.parents[j])).epsilon(1e-12));
    for (int j : {0, 1, 2, 3, 6, 10})  // the trunk and the limbs' root joints stay
      for (int a = 0; a < 3; ++a) CHECK(p(t, j, a) == given(t, j, a));
    CHECK(p(t, 8, 0) > p(t, 12, 0));  // the left ankle back on the left
  }
  for (index_t i = 0; i < b.joints() * 3; ++i) CHECK(p.data()[i] == given.data()[i]);  // frame 0 as it was
  // Smoothed over frames (the default), the pairs are still kept apart.
  P smooth = given;
  keep_limbs_apart(smooth, b.parents, b.standing, b.slots);
  CHECK(closest_pair(smooth, b) >= LimbClearanceOptions{}.clearance - 1e-6);
}

TEST_CASE("limb clearance: the swinging leg gives way to the planted one", "[skeleton][limbs]") {
  const Biped b;
  const index_t T = 5;
  P p = frames_of(b, T);
  // The left leg swings inwards faster and faster; the right stands still.
  for (index_t t = 0; t < T; ++t) swing(p, t, 6, {7, 8, 9}, -0.08 * static_cast<double>(t + 1));
  const P given = p;
  LimbClearanceOptions opt;
  opt.smooth_frames = 0;
  keep_limbs_apart(p, b.parents, b.standing, b.slots, opt);
  double moved_left = 0, moved_right = 0;
  for (index_t t = 0; t < T; ++t)
    for (int a = 0; a < 3; ++a) {
      moved_left += std::abs(p(t, 8, a) - given(t, 8, a));
      moved_right += std::abs(p(t, 12, a) - given(t, 12, a));
    }
  CHECK(moved_left > 0);
  CHECK(moved_right < 0.05 * moved_left);
  CHECK(closest_pair(p, b) >= opt.clearance - 1e-6);
}

TEST_CASE("limb clearance: an arm through the trunk comes out, the trunk stays", "[skeleton][limbs]") {
  const Biped b;
  const index_t T = 3;
  P p = frames_of(b, T);
  // The forearm swung across the spine (the hand 0.15 to the other side of it).
  for (index_t t = 0; t < T; ++t) {
    p(t, 4, 0) = 0.08;
    p(t, 4, 2) = 0.05 * static_cast<double>(t);
    p(t, 5, 0) = -0.1;
    p(t, 5, 1) = 0.62;
    p(t, 5, 2) = p(t, 4, 2);
  }
  const P given = p;
  REQUIRE(eval::limb_crossings(given, b.parents, b.standing).share > 0);
  const auto report = keep_limbs_apart(p, b.parents, b.standing, b.slots);
  CHECK(report.frames_changed > 0);
  CHECK(closest_pair(p, b) >= LimbClearanceOptions{}.clearance - 1e-6);
  for (index_t t = 0; t < T; ++t)
    for (int j : {0, 1, 2, 6, 7, 8, 9, 10, 11, 12, 13})  // trunk and legs untouched: only the arm turned
      for (int a = 0; a < 3; ++a) CHECK(p(t, j, a) == given(t, j, a));
}

TEST_CASE("limb clearance: bad input is refused", "[skeleton][limbs]") {
  const Biped b;
  P p = frames_of(b, 2);
  std::vector<PartSlot> short_slots(b.slots.begin(), b.slots.end() - 1);
  CHECK_THROWS_AS(keep_limbs_apart(p, b.parents, b.standing, short_slots), samor::shape_error);
  P wrong({2, b.joints() + 1, 3});
  CHECK_THROWS_AS(keep_limbs_apart(wrong, b.parents, b.standing, b.slots), samor::shape_error);
  LimbClearanceOptions bad;
  bad.clearance = 0;
  CHECK_THROWS_AS(keep_limbs_apart(p, b.parents, b.standing, b.slots, bad), samor::error);
  bad = {};
  bad.apart = bad.clearance / 2;
  CHECK_THROWS_AS(keep_limbs_apart(p, b.parents, b.standing, b.slots, bad), samor::error);
}
