// SPDX-License-Identifier: MIT
#pragma once
// The same motion on a rig whose joint frames are turned: another rest (zero-rotation) pose for
// the same character doing the same thing, as exporters that write bind poses do. Every joint
// lands where it did in every frame; only the offsets and the channels' values change.
//
//   // the zero pose laid flat: every joint's +X along its first child (a bind pose)
//   if (auto r = samor::reexpress(sk, m, samor::flat_bind_frames(sk))) use(r->first, r->second);

#include <optional>
#include <utility>
#include <vector>

#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/rotation.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

/// The same motion with joint j's frame turned by the constant rotation A[j] (file axes), so
/// that its new global rotation is G_j A_j: offsets (and non-root position channels, End Sites)
/// become A_p^T o in the parent's new frame, local rotations A_p^T R_j A_j (a root's parent frame
/// is the file's). Joints without three rotation channels keep their parent's A (they cannot
/// turn on their own). nullopt where the rig cannot be re-expressed: a joint with one or two
/// rotation channels or with one or two position channels, or A of the wrong size.
inline std::optional<std::pair<Skeleton, Motion>> reexpress(const Skeleton& sk, const Motion& m, std::vector<Mat3> A) {
  const index_t J = sk.joint_count(), T = m.frames();
  if (static_cast<index_t>(A.size()) != J) return std::nullopt;
  const auto first = sk.channel_offsets();
  for (index_t j = 0; j < J; ++j) {
    int rot = 0, pos = 0;
    for (Channel c : sk.channels[static_cast<std::size_t>(j)]) (is_rotation(c) ? rot : pos)++;
    if ((rot != 0 && rot != 3) || (pos != 0 && pos != 3)) return std::nullopt;
    const int par = sk.parents[static_cast<std::size_t>(j)];
    if (rot == 0) A[static_cast<std::size_t>(j)] = par < 0 ? identity3() : A[static_cast<std::size_t>(par)];
  }
  auto A_of_parent = [&](int par) { return par < 0 ? identity3() : A[static_cast<std::size_t>(par)]; };
  Skeleton out = sk;
  for (index_t j = 0; j < J; ++j) {
    const int par = sk.parents[static_cast<std::size_t>(j)];
    if (par >= 0) out.offsets[static_cast<std::size_t>(j)] = transpose(A_of_parent(par)) * sk.offsets[static_cast<std::size_t>(j)];
  }
  for (auto& e : out.end_sites) e.offset = transpose(A[static_cast<std::size_t>(e.parent)]) * e.offset;
  Motion om = m;
  for (index_t t = 0; t < T; ++t) {
    const double* f = m.data.data() + t * sk.channel_count();
    double* g = om.data.data() + t * sk.channel_count();
    for (index_t j = 0; j < J; ++j) {
      const int par = sk.parents[static_cast<std::size_t>(j)];
      Vec3 tr;
      Mat3 r;
      local_transform(sk, j, f, first[static_cast<std::size_t>(j)], tr, r);
      const Mat3 Ap = A_of_parent(par);
      write_rotation_channels(sk, j, transpose(Ap) * r * A[static_cast<std::size_t>(j)], g, first[static_cast<std::size_t>(j)]);
      if (par < 0) continue;  // a root's position channels are in the file's frame
      const Vec3 tn = transpose(Ap) * tr;
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      for (std::size_t c = 0; c < ch.size(); ++c)
        if (!is_rotation(ch[c])) g[first[static_cast<std::size_t>(j)] + static_cast<index_t>(c)] = tn[static_cast<std::size_t>(channel_axis(ch[c]))];
    }
  }
  return std::make_pair(std::move(out), std::move(om));
}

/// Frames A_j (for reexpress) that lay the zero pose flat: every joint's +X along its first
/// child with a non-zero offset (a joint without one keeps its parent's frame; the root keeps
/// the file's), as exporters write bind poses with the bones along one axis. `roll` (radians,
/// one per joint, or empty for none) turns each such frame about its new +X: the bone stays on
/// +X and the other two axes point elsewhere, as exporters' joint orients differ (the shortest
/// turn onto the bone, roll 0, is only one of them).
inline std::vector<Mat3> flat_bind_frames(const Skeleton& sk, const std::vector<double>& roll = {}) {
  if (!roll.empty() && roll.size() != sk.names.size())
    throw error("samor::flat_bind_frames: " + std::to_string(roll.size()) + " rolls for " + std::to_string(sk.names.size()) + " joints");
  std::vector<Mat3> A(sk.names.size(), identity3());
  for (std::size_t j = 1; j < sk.names.size(); ++j) {
    A[j] = A[static_cast<std::size_t>(sk.parents[j])];
    for (std::size_t c = j + 1; c < sk.names.size(); ++c)
      if (sk.parents[c] == static_cast<int>(j) && norm(sk.offsets[c]) > 1e-9) {
        A[j] = detail::rotation_between(Vec3{1, 0, 0}, sk.offsets[c]);
        if (!roll.empty()) A[j] = A[j] * axis_rotation(0, roll[j]);
        break;
      }
  }
  return A;
}

}  // namespace samor
