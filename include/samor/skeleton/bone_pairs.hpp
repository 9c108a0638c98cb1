// SPDX-License-Identifier: MIT
#pragma once
// Bones as segments, and the pairs of them that stand apart. A bone is the segment from a joint
// to its parent (named by its child joint); two bones are "apart" when they share no joint and
// their segments are at least `apart` from each other in the rig's standing pose, so that fingers
// side by side or a clavicle beside the neck, close by construction, are never a pair. What
// eval/limb_crossings.hpp counts (limbs through the body) and skeleton/limb_clearance.hpp
// mends (keeps those pairs apart in decoded motion).
//
//   auto c = samor::closest_points_of_segments(p0, p1, q0, q1);  // c.s, c.t in [0, 1], c.distance
//   auto pairs = samor::bones_apart(sk.parents, clip.rest, 0.06);  // (child a, child b) per pair

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>

namespace samor {

/// The closest points of two segments: p0 + s (p1 - p0) and q0 + t (q1 - q0), and their distance.
struct SegmentClosest {
  double s = 0, t = 0, distance = 0;
};

/// The closest points of segments [p0, p1] and [q0, q1] (clamped to both; a degenerate segment
/// is a point; parallel segments take s = 0 where every s is as close).
inline SegmentClosest closest_points_of_segments(const double* p0, const double* p1, const double* q0, const double* q1) {
  double d1[3], d2[3], r[3];
  for (int a = 0; a < 3; ++a) {
    d1[a] = p1[a] - p0[a];
    d2[a] = q1[a] - q0[a];
    r[a] = p0[a] - q0[a];
  }
  auto dot = [](const double* x, const double* y) { return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]; };
  const double a = dot(d1, d1), e = dot(d2, d2), f = dot(d2, r);
  constexpr double tiny = 1e-18;
  double s = 0, t = 0;
  if (a <= tiny && e <= tiny) {
    s = t = 0;
  } else if (a <= tiny) {
    t = std::clamp(f / e, 0.0, 1.0);
  } else {
    const double c = dot(d1, r);
    if (e <= tiny) {
      s = std::clamp(-c / a, 0.0, 1.0);
    } else {
      const double b = dot(d1, d2), denom = a * e - b * b;
      s = denom > tiny * a * e ? std::clamp((b * f - c * e) / denom, 0.0, 1.0) : 0.0;  // parallel: any s
      t = (b * s + f) / e;
      if (t < 0) {
        t = 0;
        s = std::clamp(-c / a, 0.0, 1.0);
      } else if (t > 1) {
        t = 1;
        s = std::clamp((b - c) / a, 0.0, 1.0);
      }
    }
  }
  double d2sum = 0;
  for (int k = 0; k < 3; ++k) {
    const double x = (p0[k] + s * d1[k]) - (q0[k] + t * d2[k]);
    d2sum += x * x;
  }
  return {s, t, std::sqrt(d2sum)};
}

/// The pairs of bones (child joints a < b) that share no joint and are at least `apart` from each
/// other in `standing` (J, 3), a pose of the rig; bones of zero length there are left out.
/// parents per joint (-1: a root). Throws samor::shape_error on mismatched shapes.
template <class S>
std::vector<std::pair<int, int>> bones_apart(const std::vector<int>& parents, const Tensor<S, dynamic_shape<2>>& standing, double apart) {
  const index_t J = standing.extents()[0];
  if (standing.extents()[1] != 3 || static_cast<index_t>(parents.size()) != J)
    throw shape_error("samor::bones_apart: standing pose " + shape_string(standing.extents()) + " and " +
                      std::to_string(parents.size()) + " parents must be (J, 3) and J");
  auto at = [&](index_t j, double* out) {
    for (int a = 0; a < 3; ++a) out[a] = static_cast<double>(standing(j, a));
  };
  std::vector<int> bone;  // child joint of each bone
  for (index_t j = 0; j < J; ++j) {
    const int p = parents[static_cast<std::size_t>(j)];
    if (p < 0) continue;
    if (p >= J) throw error("samor::bones_apart: joint " + std::to_string(j) + "'s parent is out of range");
    double a[3], b[3];
    at(j, a);
    at(p, b);
    if (std::hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]) > 1e-9) bone.push_back(static_cast<int>(j));
  }
  std::vector<std::pair<int, int>> pairs;
  for (std::size_t x = 0; x < bone.size(); ++x)
    for (std::size_t y = x + 1; y < bone.size(); ++y) {
      const int a = bone[x], pa = parents[static_cast<std::size_t>(a)], b = bone[y], pb = parents[static_cast<std::size_t>(b)];
      if (a == pb || b == pa || pa == pb) continue;
      double a0[3], a1[3], b0[3], b1[3];
      at(pa, a0);
      at(a, a1);
      at(pb, b0);
      at(b, b1);
      if (closest_points_of_segments(a0, a1, b0, b1).distance >= apart) pairs.push_back({a, b});
    }
  return pairs;
}

}  // namespace samor
