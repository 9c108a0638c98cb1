// SPDX-License-Identifier: MIT
// From decoded positions (and optionally rotations) back to BVH channels of a
// skeleton: the inverse of the canonical frame, then joint rotations top-down.
//
// With the 6D rotations of the features, each joint's local rotation is taken as
// given. From positions alone, a joint with one child gets the smallest rotation
// (swing, no twist) that points its bone at the child's position; a joint with several
// children gets the rotation that best maps all rest offsets onto the observed ones
// (Kabsch / Wahba, by SVD). Joints with position channels get the observed offset, so
// bone lengths that differ from the rig's rest are reproduced too.
#pragma once

#include <cmath>
#include <vector>

#include <Eigen/Dense>

#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/rotation.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

namespace detail {

// Rotation R minimizing sum |R a_i - b_i|^2 (Kabsch), a proper rotation.
inline Mat3 best_rotation(const std::vector<Vec3>& a, const std::vector<Vec3>& b) {
  Eigen::Matrix3d h = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < a.size(); ++i)
    h += Eigen::Vector3d(b[i][0], b[i][1], b[i][2]) * Eigen::Vector3d(a[i][0], a[i][1], a[i][2]).transpose();
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d u = svd.matrixU(), v = svd.matrixV();
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  d(2, 2) = (u * v.transpose()).determinant() < 0 ? -1 : 1;
  const Eigen::Matrix3d r = u * d * v.transpose();
  Mat3 out{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) out[i][j] = r(i, j);
  return out;
}

}  // namespace detail

/// Options of motion_from_positions.
struct IkOptions {
  bool use_rotations = true;  // take the decoded 6D rotations where available
};

/// BVH channels of `sk` for decoded motion `d` (normalized units), undoing `frame`
/// (the canonical frame of the target rig: canonicalize any clip of that rig, or its
/// rest pose). Frame time 1 / frame.fps.
inline Motion motion_from_positions(const Skeleton& sk, const CanonicalFrame& frame, const DecodedMotion& d,
                                    IkOptions opt = {}) {
  sk.validate();
  const index_t T = d.positions.extents()[0], J = d.positions.extents()[1];
  if (J != sk.joint_count())
    throw shape_error("samor::motion_from_positions: " + std::to_string(J) + " joints decoded for a skeleton of " +
                      std::to_string(sk.joint_count()));
  const bool have_rot = opt.use_rotations && static_cast<index_t>(d.rotations.size()) == T * J;
  const Mat3 turn = frame.axis_turn(), turn_t = transpose(turn);
  const Mat3 rot_t = transpose(frame.rotation());
  Motion m;
  m.frame_time = 1.0 / frame.fps;
  m.data = Tensor<double, dynamic_shape<2>>({T, sk.channel_count()});
  const auto first = sk.channel_offsets();
  std::vector<std::vector<int>> kids(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0) kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  std::vector<Vec3> p(static_cast<std::size_t>(J));
  std::vector<Mat3> g(static_cast<std::size_t>(J));
  for (index_t t = 0; t < T; ++t) {
    for (index_t j = 0; j < J; ++j) {  // back to file units and axes
      const Vec3 q{d.positions(t, j, 0), d.positions(t, j, 1), d.positions(t, j, 2)};
      p[static_cast<std::size_t>(j)] = rot_t * (q * (1.0 / frame.scale) + frame.origin);
    }
    for (index_t j = 0; j < J; ++j) {
      const int par = sk.parents[static_cast<std::size_t>(j)];
      const Mat3 gp = par >= 0 ? g[static_cast<std::size_t>(par)] : identity3();
      Mat3 gj;
      if (have_rot) {
        // Features carry canonical rotations: the root's global one, the others local.
        const Mat3 r = d.rotations[static_cast<std::size_t>(t * J + j)];
        gj = par < 0 ? rot_t * r * turn : gp * (turn_t * r * turn);
      } else {
        const auto& ch = kids[static_cast<std::size_t>(j)];
        std::vector<Vec3> rest, seen;
        for (int c : ch) {
          const Vec3 obs = p[static_cast<std::size_t>(c)] - p[static_cast<std::size_t>(j)];
          if (norm(obs) < 1e-12 || norm(sk.offsets[static_cast<std::size_t>(c)]) < 1e-12) continue;
          rest.push_back(gp * sk.offsets[static_cast<std::size_t>(c)]);
          seen.push_back(obs);
        }
        if (rest.empty()) gj = gp;
        else if (rest.size() == 1) gj = detail::rotation_between(rest[0], seen[0]) * gp;
        else gj = detail::best_rotation(rest, seen) * gp;
      }
      g[static_cast<std::size_t>(j)] = gj;
      const Mat3 local = transpose(gp) * gj;
      const auto& chs = sk.channels[static_cast<std::size_t>(j)];
      const Vec3 e = matrix_to_euler(rotation_order(chs), local);
      const Vec3 off = par < 0 ? p[static_cast<std::size_t>(j)]
                               : transpose(gp) * (p[static_cast<std::size_t>(j)] - p[static_cast<std::size_t>(par)]);
      for (std::size_t c = 0, k = 0; c < chs.size(); ++c) {
        double& v = m.data(t, first[static_cast<std::size_t>(j)] + static_cast<index_t>(c));
        if (is_rotation(chs[c])) v = e[k++];
        else v = off[static_cast<std::size_t>(channel_axis(chs[c]))];
      }
    }
  }
  return m;
}

}  // namespace samor
