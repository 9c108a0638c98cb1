// SPDX-License-Identifier: MIT
#pragma once
// How a clip meets the floor, from its joint positions in a rig's canonical frame (Y up, the
// floor at y = 0, normalized units: the rig's body extent is 1): what a transfer's render shows
// as feet through the floor, a character floating above it, or planted feet sliding.
//
//   lowest_median   median over frames of the lowest joint's height (about 0 when grounded)
//   deepest         the lowest point of the whole clip (below 0: through the floor)
//   below_share     share of frames whose lowest joint is more than `tolerance` below the floor
//   above_share     share of frames with no joint within `tolerance` of the floor (in the air)
//   foot_slide      mean horizontal speed, normalized units per second, of joints that stay
//                   within `tolerance` of the floor from one frame to the next (planted joints)
//
//   auto g = samor::eval::ground_contact(canonical_positions, 20.0);   // positions (T, J, 3)
//   auto t = samor::eval::ground_contact(result.skeleton(), result.motion(), target.at(20).frame);

#include <algorithm>
#include <cmath>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/grounding.hpp>

namespace samor::eval {

struct GroundContact {
  double lowest_median = 0, deepest = 0, below_share = 0, above_share = 0, foot_slide = 0;
  index_t frames = 0, planted = 0;  // frames measured; joint-frame pairs counted as planted
};

/// positions (T, J, 3): canonical frame, Y up, the floor at y = 0, normalized units; fps > 0.
inline GroundContact ground_contact(const Tensor<double, dynamic_shape<3>>& positions, double fps, double tolerance = 0.02) {
  const index_t T = positions.extents()[0], J = positions.extents()[1];
  if (positions.extents()[2] != 3) throw shape_error("samor::eval::ground_contact: positions must be (T, J, 3)");
  if (T < 1 || J < 1) throw error("samor::eval::ground_contact: no frames or no joints");
  if (!(fps > 0) || !(tolerance > 0)) throw error("samor::eval::ground_contact: fps and tolerance must be positive");
  GroundContact g;
  g.frames = T;
  g.deepest = positions(0, 0, 1);
  index_t below = 0, above = 0;
  for (index_t t = 0; t < T; ++t) {
    double low = positions(t, 0, 1);
    for (index_t j = 1; j < J; ++j) low = std::min(low, positions(t, j, 1));
    g.deepest = std::min(g.deepest, low);
    below += low < -tolerance;
    above += low > tolerance;
  }
  g.below_share = static_cast<double>(below) / static_cast<double>(T);
  g.above_share = static_cast<double>(above) / static_cast<double>(T);
  g.lowest_median = median_lowest_height(positions);
  double slide = 0;
  for (index_t t = 0; t + 1 < T; ++t)
    for (index_t j = 0; j < J; ++j)
      if (std::abs(positions(t, j, 1)) <= tolerance && std::abs(positions(t + 1, j, 1)) <= tolerance) {
        slide += std::hypot(positions(t + 1, j, 0) - positions(t, j, 0), positions(t + 1, j, 2) - positions(t, j, 2));
        ++g.planted;
      }
  g.foot_slide = g.planted > 0 ? slide / static_cast<double>(g.planted) * fps : 0;
  return g;
}

/// The same of a motion of `sk` placed by `frame` (a rig's canonical frame: its rotation,
/// floor and scale; a transfer's result is measured in its target rig's frame, where its floor
/// is the target's), at the motion's own frame rate.
inline GroundContact ground_contact(const Skeleton& sk, const Motion& m, const CanonicalFrame& frame, double tolerance = 0.02) {
  return ground_contact(positions_in_frame(sk, m, frame), m.fps(), tolerance);
}

}  // namespace samor::eval
