// SPDX-License-Identifier: MIT
// Decoded motion set on the floor (skeleton/grounding.hpp) and positions placed by a rig's frame
// (positions_in_frame), against hand-built features and zoo clips moved off the floor.
#include <cmath>
#include <numbers>
#include <utility>

#include "catch.hpp"

#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/grounding.hpp>
#include <samor/skeleton/zoo.hpp>

using namespace samor;

namespace {
// Three joints over T frames, joint j of frame t at height height(t, j) (x, z zero), features
// (T, 3, 13) all zero but joint j's contact where contact(t, j).
template <class Height, class Contact>
std::pair<Tensor<float, dynamic_shape<3>>, DecodedMotion> three_joints(index_t T, Height height, Contact contact) {
  std::pair<Tensor<float, dynamic_shape<3>>, DecodedMotion> out{Tensor<float, dynamic_shape<3>>({T, 3, feature_dim}), DecodedMotion{}};
  out.second.positions = Tensor<double, dynamic_shape<3>>({T, 3, 3});
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < 3; ++j) {
      out.second.positions(t, j, 1) = height(t, j);
      if (contact(t, j)) out.first(t, j, 12) = 1;
    }
  return out;
}
}  // namespace

TEST_CASE("grounding: the contact joints go on the floor, one shift for the clip", "[skeleton][grounding]") {
  // Three joints over 20 frames: joint 1 marked in contact in the even frames at height -0.05
  // (through the floor), joint 2 never in contact and higher.
  const index_t T = 20, J = 3;
  auto [f, d] = three_joints(
      T, [](index_t t, index_t j) { return j == 0 ? 0.4 : j == 2 ? 0.3 : t % 2 == 0 ? -0.05 : 0.1; },
      [](index_t t, index_t j) { return j == 1 && t % 2 == 0; });
  CHECK(grounding_offset(f, d) == Approx(0.05));
  shift_vertically(d, grounding_offset(f, d));
  CHECK(d.positions(0, 1, 1) == Approx(0));
  CHECK(d.positions(3, 2, 1) == Approx(0.35));
  CHECK(grounding_offset(f, d) == Approx(0).margin(1e-12));
  // Contacts in fewer than a tenth of the frames (a bird in flight): left where it is.
  for (index_t t = 2; t < T; ++t) f(t, 1, 12) = 0;
  CHECK(grounding_offset(f, d) == 0);
  // The median frame's lowest joint: joint 1 in 10 frames at 0, in 10 at 0.15; the upper middle.
  CHECK(median_lowest_height(d.positions) == Approx(0.15));
  Tensor<float, dynamic_shape<3>> wrong({T, J + 1, feature_dim});
  CHECK_THROWS_AS(grounding_offset(wrong, d), samor::shape_error);
}

TEST_CASE("grounding: no joint left under the floor by the contact joints", "[skeleton][grounding]") {
  // A generated quadruped's pattern: the decoder marks the paws (joint 1) in contact at height
  // 0.02 in every frame, while the toes (joint 2, never marked) sit lower, at -0.03 in most
  // frames and 0.05 in a few (lifted). Putting the paws on the floor alone would leave the toes
  // 0.05 under it; the shift is raised until the median frame's lowest joint is on the floor.
  const index_t T = 21;
  auto [f, d] = three_joints(
      T, [](index_t t, index_t j) { return j == 0 ? 0.5 : j == 1 ? 0.02 : t < 5 ? 0.05 : -0.03; },
      [](index_t, index_t j) { return j == 1; });
  // By the paws alone: -0.02; by the lowest joint of the median frame (the toes, -0.03): +0.03.
  CHECK(median_lowest_height(d.positions) == Approx(-0.03));
  CHECK(grounding_offset(f, d) == Approx(0.03));
  shift_vertically(d, grounding_offset(f, d));
  CHECK(median_lowest_height(d.positions) == Approx(0).margin(1e-12));
  CHECK(d.positions(10, 1, 1) == Approx(0.05));
  // Toes lifted above the paws in most frames: the paws decide again (the bound does not lower).
  for (index_t t = 0; t < T; ++t) d.positions(t, 2, 1) = t < 5 ? -0.2 : 0.3;
  CHECK(grounding_offset(f, d) == Approx(-0.05));
}

TEST_CASE("grounding: positions in a rig's frame, and its root raised in file axes", "[skeleton][grounding]") {
  int tried = 0;
  for (const auto& clip : zoo::make_zoo(11, 4)) {
    INFO(clip.caption);
    const auto& sk = clip.character.skeleton;
    const CanonicalClip c = canonicalize(sk, clip.motion, 20.0);
    // positions_in_frame of the motion as read reproduces the canonical positions at frame 0
    // (canonicalize also resamples; frame 0 is the same instant).
    const auto p = positions_in_frame(sk, clip.motion, c.frame);
    for (index_t j = 0; j < sk.joint_count(); ++j)
      for (int a = 0; a < 3; ++a) CHECK(p(0, j, a) == Approx(c.positions(0, j, a)).margin(1e-9));
    // Raised by 0.07 normalized units, in a frame that is turned (yaw) and, for the Z-up copy,
    // tipped: every joint of every frame 0.07 higher, nothing else moved.
    for (int up : {1, 2}) {
      CanonicalFrame frame = c.frame;
      frame.yaw = 0.6;
      frame.up_axis = up;
      Motion m = clip.motion;
      REQUIRE(raise_root(sk, m, frame, 0.07));
      const auto before = positions_in_frame(sk, clip.motion, frame), after = positions_in_frame(sk, m, frame);
      double worst = 0;
      for (index_t t = 0; t < before.extents()[0]; ++t)
        for (index_t j = 0; j < before.extents()[1]; ++j)
          for (int a = 0; a < 3; ++a) worst = std::max(worst, std::abs(after(t, j, a) - before(t, j, a) - (a == 1 ? 0.07 : 0.0)));
      CHECK(worst < 1e-9);
      CHECK(median_lowest_height(after) == Approx(median_lowest_height(before) + 0.07).margin(1e-9));
    }
    ++tried;
  }
  CHECK(tried == 11);
  // A root without three position channels cannot be raised: said, nothing moved.
  Skeleton sk;
  sk.names = {"root", "tip"};
  sk.parents = {-1, 0};
  sk.offsets = {Vec3{0, 0, 0}, Vec3{0, 1, 0}};
  sk.channels = {{Channel::z_rotation, Channel::x_rotation, Channel::y_rotation}, {}};
  Motion m;
  m.frame_time = 0.05;
  m.data = Tensor<double, dynamic_shape<2>>({2, 3});
  CHECK_FALSE(raise_root(sk, m, CanonicalFrame{}, 0.1));
  CHECK(m.data(1, 0) == 0);
}
