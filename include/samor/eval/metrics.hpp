// SPDX-License-Identifier: MIT
#pragma once
// Motion reconstruction metrics (DESIGN.md, Metrics), on decoded joint positions in
// normalized units (the rest pose's largest extent is 1; canonicalize_rig for bind poses):
//   nmpjpe         mean joint-position error, each frame root-aligned
//   nmpjpe_global  mean joint-position error, global (root trajectory integrated)
//   nmpjpe_pose    mean joint-position error, each frame root-aligned and turned about the
//                  vertical by the yaw that fits it best: the body's pose alone. nmpjpe keeps
//                  the heading the decoder integrated from per-frame facing changes, so on long
//                  clips it also counts the heading's drift (a 12-second CMU clip: nmpjpe 0.17,
//                  its 2-second pieces 0.05-0.06; docs/QUALITY.md)
//   san_error      Skeleton-Aware Networks' error: global MSE / h^2, h = the tree path length
//                  from the lowest rest-pose joint to the root plus from the highest one (1,
//                  the rest pose's extent, when both are the root)
//   mpjpe_bone     global MPJPE / mean bone length
//   velocity       mean error of per-frame joint displacements
//   foot_slide     mean horizontal displacement per frame of predicted joints at frames where
//                  the reference marks them in contact with the floor
//   window_heading_error (features, not positions) the error of the facing change summed over
//                  each window, RMS over a clip's windows: the heading drift nmpjpe integrates
//
//   auto m = samor::eval::motion_metrics(pred_positions, true_positions, clip.skeleton, contacts);

#include <algorithm>
#include <cmath>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor::eval {

/// The metrics of one clip (or a mean over clips).
struct MotionMetrics {
  double nmpjpe = 0, nmpjpe_global = 0, san_error = 0, mpjpe_bone = 0, velocity = 0, foot_slide = 0;
  double nmpjpe_pose = 0;
};

/// SAN's height h of a rest pose (J, 3): path length lowest joint -> root + highest -> root.
inline double san_height(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest) {
  const index_t J = sk.joint_count();
  index_t lo = 0, hi = 0;
  for (index_t j = 1; j < J; ++j) {
    if (rest(j, 1) < rest(lo, 1)) lo = j;
    if (rest(j, 1) > rest(hi, 1)) hi = j;
  }
  auto chain = [&](index_t j) {
    double len = 0;
    for (int k = static_cast<int>(j); sk.parents[static_cast<std::size_t>(k)] >= 0; k = sk.parents[static_cast<std::size_t>(k)]) {
      const int p = sk.parents[static_cast<std::size_t>(k)];
      double s = 0;
      for (int a = 0; a < 3; ++a) s += (rest(k, a) - rest(p, a)) * (rest(k, a) - rest(p, a));
      len += std::sqrt(s);
    }
    return len;
  };
  return chain(lo) + chain(hi);
}

/// Metrics of predicted against reference positions (T, J, 3), normalized units, for the
/// skeleton `sk` (its tree; `rest` (J, 3) a rest pose in normalized units) with reference
/// contacts (T, J) (nonzero = in contact; may be empty: no foot slide).
inline MotionMetrics motion_metrics(const Tensor<double, dynamic_shape<3>>& pred, const Tensor<double, dynamic_shape<3>>& ref,
                                    const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest,
                                    const Tensor<float, dynamic_shape<2>>& contacts) {
  const auto e = ref.extents();
  const index_t T = e[0], J = e[1];
  if (pred.extents() != e || e[2] != 3 || J != sk.joint_count())
    throw shape_error("samor::eval::motion_metrics: predicted " + shape_string(pred.extents()) + " and reference " +
                      shape_string(e) + " positions must both be (T, J, 3) for a skeleton of " +
                      std::to_string(sk.joint_count()) + " joints");
  if (T == 0) throw shape_error("samor::eval::motion_metrics: no frames");
  MotionMetrics m;
  double sq = 0;
  for (index_t t = 0; t < T; ++t) {
    // The yaw turning the predicted root-relative pose onto the reference best (least squares
    // in the floor plane): angle of sum(p x r, p . r) over the joints.
    double sin_sum = 0, cos_sum = 0;
    for (index_t j = 0; j < J; ++j) {
      const double px = pred(t, j, 0) - pred(t, 0, 0), pz = pred(t, j, 2) - pred(t, 0, 2);
      const double rx = ref(t, j, 0) - ref(t, 0, 0), rz = ref(t, j, 2) - ref(t, 0, 2);
      sin_sum += pz * rx - px * rz;
      cos_sum += px * rx + pz * rz;
    }
    const double yaw = std::atan2(sin_sum, cos_sum), cy = std::cos(yaw), sy = std::sin(yaw);
    for (index_t j = 0; j < J; ++j) {
      const double px = pred(t, j, 0) - pred(t, 0, 0), py = pred(t, j, 1) - pred(t, 0, 1), pz = pred(t, j, 2) - pred(t, 0, 2);
      const double qx = cy * px + sy * pz, qz = -sy * px + cy * pz;  // turned about +Y by yaw
      const double dx = qx - (ref(t, j, 0) - ref(t, 0, 0)), dy = py - (ref(t, j, 1) - ref(t, 0, 1)),
                   dz = qz - (ref(t, j, 2) - ref(t, 0, 2));
      m.nmpjpe_pose += std::sqrt(dx * dx + dy * dy + dz * dz);
    }
  }
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      double a = 0, g = 0;
      for (int k = 0; k < 3; ++k) {
        const double dg = pred(t, j, k) - ref(t, j, k);
        const double da = (pred(t, j, k) - pred(t, 0, k)) - (ref(t, j, k) - ref(t, 0, k));
        g += dg * dg;
        a += da * da;
      }
      m.nmpjpe += std::sqrt(a);
      m.nmpjpe_global += std::sqrt(g);
      sq += g;
    }
  const double n = static_cast<double>(T * J);
  m.nmpjpe /= n;
  m.nmpjpe_global /= n;
  m.nmpjpe_pose /= n;
  double h = san_height(sk, rest);
  if (!(h > 1e-6)) h = 1;  // lowest and highest joint are the root (a snake lying flat): the extent
  m.san_error = (sq / n) / (h * h);
  double bones = 0;
  index_t nb = 0;
  for (index_t j = 0; j < J; ++j) {
    const int p = sk.parents[static_cast<std::size_t>(j)];
    if (p < 0) continue;
    double s = 0;
    for (int a = 0; a < 3; ++a) s += (rest(j, a) - rest(p, a)) * (rest(j, a) - rest(p, a));
    bones += std::sqrt(s);
    ++nb;
  }
  m.mpjpe_bone = nb && bones > 0 ? m.nmpjpe_global / (bones / static_cast<double>(nb)) : 0;
  if (T > 1) {
    double v = 0;
    double slide = 0;
    index_t contacts_seen = 0;
    for (index_t t = 1; t < T; ++t)
      for (index_t j = 0; j < J; ++j) {
        double s = 0;
        for (int k = 0; k < 3; ++k) {
          const double d = (pred(t, j, k) - pred(t - 1, j, k)) - (ref(t, j, k) - ref(t - 1, j, k));
          s += d * d;
        }
        v += std::sqrt(s);
        if (contacts.size() && contacts(t, j) != 0 && contacts(t - 1, j) != 0) {
          const double dx = pred(t, j, 0) - pred(t - 1, j, 0), dz = pred(t, j, 2) - pred(t - 1, j, 2);
          slide += std::sqrt(dx * dx + dz * dz);
          ++contacts_seen;
        }
      }
    m.velocity = v / static_cast<double>((T - 1) * J);
    m.foot_slide = contacts_seen ? slide / static_cast<double>(contacts_seen) : 0;
  }
  return m;
}

/// The heading error per window: the root's facing change summed over each run of `window`
/// frames (consecutive, from frame 0; a clip shorter than one window is one run), decoded
/// against true, root mean square over the runs, in radians. Features pred and ref (T, J, 13),
/// denormalized (the root row's dim 0 is the facing change per frame). Root-aligned nMPJPE
/// counts the heading integrated over the whole clip, so on long clips a steady error of a few
/// degrees a window outweighs the pose (docs/QUALITY.md); this separates it.
inline double window_heading_error(const Tensor<float, dynamic_shape<3>>& pred, const Tensor<float, dynamic_shape<3>>& ref,
                                   index_t window) {
  const auto e = ref.extents();
  if (pred.extents() != e || e[2] != 13 || e[1] < 1)
    throw shape_error("samor::eval::window_heading_error: predicted " + shape_string(pred.extents()) + " and reference " +
                      shape_string(e) + " features must both be (T, J, 13)");
  if (window < 1) throw error("samor::eval::window_heading_error: the window must be at least one frame");
  const index_t T = e[0];
  if (T == 0) throw shape_error("samor::eval::window_heading_error: no frames");
  double sq = 0;
  index_t runs = 0;
  for (index_t t0 = 0; t0 == 0 || t0 + window <= T; t0 += window) {
    const index_t t1 = std::min(T, t0 + window);
    double d = 0;
    for (index_t t = t0; t < t1; ++t) d += static_cast<double>(pred(t, 0, 0)) - static_cast<double>(ref(t, 0, 0));
    sq += d * d;
    ++runs;
  }
  return std::sqrt(sq / static_cast<double>(runs));
}

/// Running mean of metrics.
struct MetricsMean {
  MotionMetrics sum;
  index_t count = 0;
  void add(const MotionMetrics& m) {
    sum.nmpjpe += m.nmpjpe;
    sum.nmpjpe_global += m.nmpjpe_global;
    sum.nmpjpe_pose += m.nmpjpe_pose;
    sum.san_error += m.san_error;
    sum.mpjpe_bone += m.mpjpe_bone;
    sum.velocity += m.velocity;
    sum.foot_slide += m.foot_slide;
    ++count;
  }
  MotionMetrics mean() const {
    MotionMetrics m = sum;
    if (!count) return m;
    const double k = 1.0 / static_cast<double>(count);
    m.nmpjpe *= k;
    m.nmpjpe_global *= k;
    m.nmpjpe_pose *= k;
    m.san_error *= k;
    m.mpjpe_bone *= k;
    m.velocity *= k;
    m.foot_slide *= k;
    return m;
  }
};

}  // namespace samor::eval
