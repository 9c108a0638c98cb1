// SPDX-License-Identifier: MIT
#pragma once
// Limbs through the body, from the skeleton alone: how often two bones that are apart when the
// rig stands come so close that the body parts around them would pass through each other (an
// arm through the chest, a leg through the other leg, a wing through the body). The pairs watched
// are skeleton/bone_pairs.hpp's bones_apart: sharing no joint, at least `apart` (3 clearances by
// default) from each other in the rig's standing pose, so that fingers side by side or a clavicle
// beside the neck, close by construction, are not counted (skeleton/limb_clearance.hpp keeps
// them apart in decoded motion). A watched pair crosses in a frame when its segments come within `clearance`
// (normalized units: the body's largest extent is 1; 0.02 is 3.5 cm on a 1.75 m human, less
// than any limb's thickness, so the surfaces around the two bones would be well inside each other).
//
//   share            share of frames in which some watched pair crosses
//   pairs_per_frame  mean number of crossing pairs a frame
//   closest          the least distance between the segments of a watched pair over the clip
//   watched          number of pairs watched
//   worst_a, worst_b the child joints of the bones of the pair that crosses in the most frames
//                    (-1 when none crosses)
//
//   auto c = samor::eval::limb_crossings(positions, sk.parents, clip.rest);  // (T, J, 3), (J, 3)
//   auto r = samor::eval::limb_crossings(result.skeleton(), result.motion(), target.at(20));

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/data/clip.hpp>
#include <samor/skeleton/bone_pairs.hpp>
#include <samor/skeleton/canonical.hpp>

namespace samor::eval {

struct LimbCrossings {
  double share = 0, pairs_per_frame = 0, closest = 0;
  index_t frames = 0, watched = 0;
  int worst_a = -1, worst_b = -1;
};

/// positions (T, J, 3) and standing (J, 3): normalized units of one rig (its canonical frame; only
/// distances are read, so any rotation and origin will do); parents per joint (-1: a root).
/// Throws samor::shape_error on mismatched shapes, samor::error on bad thresholds.
template <class S>
LimbCrossings limb_crossings(const Tensor<double, dynamic_shape<3>>& positions, const std::vector<int>& parents,
                             const Tensor<S, dynamic_shape<2>>& standing, double clearance = 0.02, double apart = -1) {
  const index_t T = positions.extents()[0], J = positions.extents()[1];
  if (positions.extents()[2] != 3 || standing.extents()[0] != J || standing.extents()[1] != 3 ||
      static_cast<index_t>(parents.size()) != J)
    throw shape_error("samor::eval::limb_crossings: positions " + shape_string(positions.extents()) + ", standing pose " +
                      shape_string(standing.extents()) + " and " + std::to_string(parents.size()) +
                      " parents must be (T, J, 3), (J, 3) and J");
  if (apart < 0) apart = 3 * clearance;
  if (!(clearance > 0) || !(apart >= clearance) || !std::isfinite(apart))
    throw error("samor::eval::limb_crossings: clearance must be > 0 and apart >= clearance");
  const auto watched = bones_apart(parents, standing, apart);  // (child a, child b)
  LimbCrossings out;
  out.frames = T;
  out.watched = static_cast<index_t>(watched.size());
  out.closest = watched.empty() ? 0 : 1e300;
  std::vector<index_t> count(watched.size(), 0);
  index_t frames_crossing = 0, crossings = 0;
  for (index_t t = 0; t < T; ++t) {
    const double* f = positions.data() + t * J * 3;  // contiguous (a Tensor)
    bool any = false;
    for (std::size_t w = 0; w < watched.size(); ++w) {
      const auto [a, b] = watched[w];
      const double d = closest_points_of_segments(f + 3 * parents[static_cast<std::size_t>(a)], f + 3 * a,
                                                  f + 3 * parents[static_cast<std::size_t>(b)], f + 3 * b)
                           .distance;
      out.closest = std::min(out.closest, d);
      if (d < clearance) {
        ++count[w];
        ++crossings;
        any = true;
      }
    }
    frames_crossing += any;
  }
  if (T > 0) {
    out.share = static_cast<double>(frames_crossing) / static_cast<double>(T);
    out.pairs_per_frame = static_cast<double>(crossings) / static_cast<double>(T);
  }
  const auto most = std::max_element(count.begin(), count.end());
  if (most != count.end() && *most > 0) {
    out.worst_a = watched[static_cast<std::size_t>(most - count.begin())].first;
    out.worst_b = watched[static_cast<std::size_t>(most - count.begin())].second;
  }
  return out;
}

/// The same of a motion of `sk` measured against a rig (`rig`: the clip data::make_clip made of
/// it, whose canonical frame places the motion and whose standing pose picks the pairs; a
/// transfer's result is measured against its target).
inline LimbCrossings limb_crossings(const Skeleton& sk, const Motion& m, const data::MotionClip& rig,
                                    double clearance = 0.02, double apart = -1) {
  return limb_crossings(positions_in_frame(sk, m, rig.frame), sk.parents, rig.rest, clearance, apart);
}

}  // namespace samor::eval
