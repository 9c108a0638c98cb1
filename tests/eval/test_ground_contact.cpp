// SPDX-License-Identifier: MIT
// How a clip meets the floor (eval/ground_contact.hpp), against hand-built positions and against
// zoo clips moved through and above the floor.
#include <cmath>

#include "catch.hpp"

#include <samor/eval/ground_contact.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/zoo.hpp>

using namespace samor;

TEST_CASE("ground contact: hand-built positions", "[eval][ground]") {
  // Two joints over 10 frames at 20 fps: a foot on the floor sliding 0.01 per frame along X, and
  // a hip at height 0.5; then the same foot lifted to 0.1 in frames 5..9.
  const index_t T = 10;
  Tensor<double, dynamic_shape<3>> p({T, 2, 3});
  for (index_t t = 0; t < T; ++t) {
    p(t, 0, 0) = 0.01 * static_cast<double>(t);
    p(t, 1, 1) = 0.5;
  }
  auto g = eval::ground_contact(p, 20.0);
  CHECK(g.lowest_median == 0);
  CHECK(g.deepest == 0);
  CHECK(g.below_share == 0);
  CHECK(g.above_share == 0);
  CHECK(g.planted == T - 1);
  CHECK(g.foot_slide == Approx(0.01 * 20));
  for (index_t t = 5; t < T; ++t) p(t, 0, 1) = 0.1;
  g = eval::ground_contact(p, 20.0);
  CHECK(g.above_share == Approx(0.5));
  CHECK(g.planted == 4);  // frames 0..4: four steps on the floor
  CHECK(g.lowest_median == Approx(0.1));  // the median of five 0s and five 0.1s, upper middle
  for (index_t t = 0; t < T; ++t) p(t, 0, 1) = -0.05;
  g = eval::ground_contact(p, 20.0);
  CHECK(g.below_share == 1);
  CHECK(g.deepest == Approx(-0.05));
  CHECK(g.planted == 0);  // 0.05 below is not standing on the floor
  CHECK_THROWS_AS(eval::ground_contact(Tensor<double, dynamic_shape<3>>({4, 2, 2}), 20.0), samor::shape_error);
  CHECK_THROWS_AS(eval::ground_contact(p, 0.0), samor::error);
}

TEST_CASE("ground contact: zoo clips on, through and above the floor", "[eval][ground]") {
  int legged = 0;
  for (const auto& clip : zoo::make_zoo(22, 3)) {
    if (clip.character.rig.legs.empty() || clip.spec.type == zoo::MotionType::jump || clip.spec.type == zoo::MotionType::flap ||
        clip.spec.type == zoo::MotionType::glide)
      continue;
    INFO(clip.caption);
    const CanonicalClip c = canonicalize(clip.character.skeleton, clip.motion, 20.0);
    const auto g = eval::ground_contact(c.positions, 20.0);
    // The canonical floor is the clip's lowest joint: never below it, and a standing or walking
    // character keeps a foot on it.
    CHECK(g.deepest == Approx(0).margin(1e-12));
    CHECK(g.below_share == 0);
    CHECK(g.lowest_median < 0.02);
    CHECK(g.above_share < 0.5);
    // Measured from the skeleton and motion in the clip's own frame: the same figures.
    const auto h = eval::ground_contact(clip.character.skeleton, clip.motion, c.frame);
    CHECK(h.lowest_median == Approx(g.lowest_median).margin(0.005));  // its own frame rate, not 20 fps
    // The same motion sunk by 0.1 and lifted by 0.1 body extents.
    auto sunk = c.positions, lifted = c.positions;
    for (index_t t = 0; t < sunk.extents()[0]; ++t)
      for (index_t j = 0; j < sunk.extents()[1]; ++j) {
        sunk(t, j, 1) -= 0.1;
        lifted(t, j, 1) += 0.1;
      }
    const auto gs = eval::ground_contact(sunk, 20.0), gl = eval::ground_contact(lifted, 20.0);
    CHECK(gs.lowest_median == Approx(g.lowest_median - 0.1).margin(1e-12));
    CHECK(gs.below_share > 0.9);
    CHECK(gs.deepest == Approx(-0.1).margin(1e-12));
    CHECK(gl.above_share == 1);
    CHECK(gl.planted == 0);
    ++legged;
  }
  CHECK(legged >= 8);
}
