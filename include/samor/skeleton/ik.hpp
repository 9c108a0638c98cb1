// SPDX-License-Identifier: MIT
// From decoded positions (and optionally rotations) back to BVH channels of a
// skeleton: the inverse of the canonical frame, then joint rotations top-down.
//
// With the 6D rotations of the features, each joint's local rotation is taken as
// given. From positions alone, a joint with one child gets the smallest rotation
// (swing, no twist) that points its bone at the child's position; a joint with several
// children gets the rotation that best maps all rest offsets onto the observed ones
// (Kabsch / Wahba, by SVD). A non-root joint with position channels gets the offset
// IkOptions::channel_offsets gives it (the rig's own: rig_channel_offsets), or else the observed
// one, so bone lengths that differ from the rig's rest are reproduced too.
#pragma once

#include <algorithm>
#include <cmath>
#include <string>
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
  // Per joint (J entries, or none): the offset a non-root joint's position channels are written
  // with, in its parent's frame (file units). None: the observed offset, so the decoded bone
  // lengths are written. A rig whose every joint has position channels (the chicken, Mixamo,
  // MakeHuman) otherwise takes every bone length from the decoder, and a bone of length 0 (the
  // chicken's Hips -> Bip01_Pelvis) from wherever the decoder put its child.
  std::vector<Vec3> channel_offsets{};
};

/// The offsets a rig's position channels hold: per joint, the median over the frames of `m` of
/// each of its position channels (an axis without one keeps the OFFSET), as motion_from_positions
/// takes them (IkOptions::channel_offsets). The roots' entries are their OFFSET (a root's position
/// channels are where it goes, not a bone).
inline std::vector<Vec3> rig_channel_offsets(const Skeleton& sk, const Motion& m) {
  sk.validate();
  const index_t J = sk.joint_count(), T = m.frames();
  if (m.data.extents()[1] != sk.channel_count())
    throw shape_error("samor::rig_channel_offsets: a motion of " + std::to_string(m.data.extents()[1]) +
                      " channels for a skeleton of " + std::to_string(sk.channel_count()));
  std::vector<Vec3> out(sk.offsets.begin(), sk.offsets.end());
  const auto first = sk.channel_offsets();
  std::vector<double> column(static_cast<std::size_t>(T));
  for (index_t j = 0; j < J; ++j) {
    if (sk.parents[static_cast<std::size_t>(j)] < 0 || T == 0) continue;
    const auto& chs = sk.channels[static_cast<std::size_t>(j)];
    for (std::size_t c = 0; c < chs.size(); ++c) {
      if (is_rotation(chs[c])) continue;
      for (index_t t = 0; t < T; ++t) column[static_cast<std::size_t>(t)] = m.data(t, first[static_cast<std::size_t>(j)] + static_cast<index_t>(c));
      auto mid = column.begin() + T / 2;
      std::nth_element(column.begin(), mid, column.end());
      out[static_cast<std::size_t>(j)][static_cast<std::size_t>(channel_axis(chs[c]))] = *mid;
    }
  }
  return out;
}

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
  const bool fixed = !opt.channel_offsets.empty();
  if (fixed && static_cast<index_t>(opt.channel_offsets.size()) != J)
    throw shape_error("samor::motion_from_positions: " + std::to_string(opt.channel_offsets.size()) +
                      " channel offsets for a skeleton of " + std::to_string(J) + " joints");
  const Mat3 turn = frame.axis_turn(), turn_t = transpose(turn);
  const Mat3 rot_t = transpose(frame.rotation());
  Motion m;
  m.frame_time = 1.0 / frame.fps;
  m.data = Tensor<double, dynamic_shape<2>>({T, sk.channel_count()});
  const auto first = sk.channel_offsets();
  std::vector<std::vector<int>> kids(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0) kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  std::vector<bool> has_position(static_cast<std::size_t>(J), false);
  for (index_t j = 0; j < J; ++j)
    for (Channel c : sk.channels[static_cast<std::size_t>(j)]) has_position[static_cast<std::size_t>(j)] = has_position[static_cast<std::size_t>(j)] || !is_rotation(c);
  // The offset of joint j in its parent's frame as written: the fixed one where it has position
  // channels and they are given, else its OFFSET (an observed offset is known only once the
  // parent is placed).
  auto rig_offset = [&](index_t j) {
    return fixed && has_position[static_cast<std::size_t>(j)] ? opt.channel_offsets[static_cast<std::size_t>(j)]
                                                               : sk.offsets[static_cast<std::size_t>(j)];
  };
  auto observed = [&](index_t j) {  // written where it was decoded: a root, or observed position channels
    return sk.parents[static_cast<std::size_t>(j)] < 0 || (has_position[static_cast<std::size_t>(j)] && !fixed);
  };
  double zero_length = 0;  // bones this short are of length 0 (1e-6 of the longest: file values like -9.5e-7)
  for (index_t j = 0; j < J; ++j) zero_length = std::max(zero_length, 1e-6 * norm(rig_offset(j)));
  std::vector<Vec3> p(static_cast<std::size_t>(J));   // decoded positions (file units)
  std::vector<Vec3> at(static_cast<std::size_t>(J));  // where the written channels put each joint
  std::vector<Mat3> g(static_cast<std::size_t>(J));
  for (index_t t = 0; t < T; ++t) {
    for (index_t j = 0; j < J; ++j) {  // back to file units and axes
      const Vec3 q{d.positions(t, j, 0), d.positions(t, j, 1), d.positions(t, j, 2)};
      p[static_cast<std::size_t>(j)] = rot_t * (q * (1.0 / frame.scale) + frame.origin);
      // A joint the rig keeps on its parent (a bone of length 0 written) is where its parent is,
      // wherever it was decoded: its children are aimed from there.
      if (!observed(j) && norm(rig_offset(j)) <= zero_length)
        p[static_cast<std::size_t>(j)] = p[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])];
    }
    for (index_t j = 0; j < J; ++j) {
      const int par = sk.parents[static_cast<std::size_t>(j)];
      const Mat3 gp = par >= 0 ? g[static_cast<std::size_t>(par)] : identity3();
      // Where j goes: a root or a joint with observed position channels where it was decoded,
      // any other joint at its parent plus its (rig's) offset turned by the parent.
      const Vec3 off = observed(j) ? (par < 0 ? p[static_cast<std::size_t>(j)]
                                              : transpose(gp) * (p[static_cast<std::size_t>(j)] - at[static_cast<std::size_t>(par)]))
                                   : rig_offset(j);
      at[static_cast<std::size_t>(j)] = par < 0 ? p[static_cast<std::size_t>(j)] : at[static_cast<std::size_t>(par)] + gp * off;
      Mat3 gj;
      if (have_rot) {
        // Features carry canonical rotations: the root's global one, the others local.
        const Mat3 r = d.rotations[static_cast<std::size_t>(t * J + j)];
        gj = par < 0 ? rot_t * r * turn : gp * (turn_t * r * turn);
      } else {
        const auto& ch = kids[static_cast<std::size_t>(j)];
        std::vector<Vec3> rest, seen;
        for (int c : ch) {  // the decoded bone's direction (the decoder places a joint relative to its parent
                            // better than in the world: aiming from where j is written was worse)
          const Vec3 obs = p[static_cast<std::size_t>(c)] - p[static_cast<std::size_t>(j)];
          const Vec3 o = rig_offset(c);
          if (norm(obs) < 1e-12 || norm(o) < 1e-12) continue;
          rest.push_back(gp * o);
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
