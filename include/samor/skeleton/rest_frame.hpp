// SPDX-License-Identifier: MIT
// The body frame of a pose (the rest pose, or a clip's first frame where a rig's bind
// pose is degenerate), from geometry and the tree alone: up (the up-axis
// cues), left-right (mirrored sibling subtrees: a left and a right leg hang from the
// same joint, with the same shape), and forward (toes and paws point forward, a head
// sits ahead of the root). Rest poses do not always face +Z: a dog authored along +X
// needs this to tell its forelegs from its hind legs.
#pragma once

#include <array>
#include <cmath>
#include <functional>
#include <vector>

#include <Eigen/Dense>

#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

/// Orthonormal body axes of a rest pose, in file coordinates.
struct RestFrame {
  int up_axis = 1;          // 1 = Y, 2 = Z (of the file)
  Vec3 left{1, 0, 0};       // the character's left
  Vec3 up{0, 1, 0};
  Vec3 forward{0, 0, 1};
  bool mirrored = false;    // true when mirrored limbs fixed left-right (else the file's x)
  std::vector<bool> in_pair;  // per joint: inside one of a pair of mirrored sibling subtrees
  int head_leaf = -1;       // deepest joint outside mirrored limbs: the head end (-1: none)
  /// Coordinates of a file-space vector in the body frame: (left, up, forward).
  Vec3 to_body(const Vec3& v) const { return {dot(v, left), dot(v, up), dot(v, forward)}; }
};

namespace detail {
// A signature of a subtree's shape: sizes and depths in child order.
inline void subtree_signature(const std::vector<std::vector<int>>& kids, int j, int depth, std::vector<int>& out,
                              std::vector<int>& order) {
  out.push_back(depth * 1000 + static_cast<int>(kids[static_cast<std::size_t>(j)].size()));
  order.push_back(j);
  for (int c : kids[static_cast<std::size_t>(j)]) subtree_signature(kids, c, depth + 1, out, order);
}
}  // namespace detail

/// The body frame of a pose of a skeleton: joint positions (J, 3) in file coordinates.
/// up_axis 1 (Y) or 2 (Z) when known (a clip's canonical frame found it from the whole
/// motion), 0 to detect it from this pose alone. end_tips: where each of sk.end_sites ends
/// in the same pose (empty: unknown); feet whose toes are End Sites point forward.
inline RestFrame rest_frame(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest, int up_axis = 0,
                            const std::vector<Vec3>& end_tips = {}) {
  sk.validate();
  const index_t J = sk.joint_count();
  if (rest.extents() != extents_t<2>{J, 3})
    throw shape_error("samor::rest_frame: positions " + shape_string(rest.extents()) + " for " + std::to_string(J) +
                      " joints");
  if (!end_tips.empty() && end_tips.size() != sk.end_sites.size())
    throw shape_error("samor::rest_frame: " + std::to_string(end_tips.size()) + " End Site tips for " +
                      std::to_string(sk.end_sites.size()) + " End Sites");
  RestFrame f;
  f.in_pair.assign(static_cast<std::size_t>(J), false);
  f.up_axis = up_axis == 1 || up_axis == 2 ? up_axis : detect_up_axis(rest, sk);
  f.up = f.up_axis == 2 ? Vec3{0, 0, 1} : Vec3{0, 1, 0};
  auto P = [&](int j) { return Vec3{rest(j, 0), rest(j, 1), rest(j, 2)}; };
  double extent = 0;
  for (int a = 0; a < 3; ++a) {
    double lo = 1e300, hi = -1e300;
    for (index_t j = 0; j < J; ++j) {
      lo = std::min(lo, rest(j, a));
      hi = std::max(hi, rest(j, a));
    }
    extent = std::max(extent, hi - lo);
  }
  if (extent <= 0) return f;
  std::vector<std::vector<int>> kids(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0)
      kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  // Left-right: differences of corresponding joints of mirrored sibling subtrees.
  Eigen::Matrix3d m = Eigen::Matrix3d::Zero();
  int pairs = 0;
  std::vector<bool> in_pair(static_cast<std::size_t>(J), false);  // inside a mirrored limb
  for (index_t j = 0; j < J; ++j) {
    const auto& ch = kids[static_cast<std::size_t>(j)];
    for (std::size_t a = 0; a < ch.size(); ++a)
      for (std::size_t b = a + 1; b < ch.size(); ++b) {
        std::vector<int> sa, sb, oa, ob;
        detail::subtree_signature(kids, ch[a], 0, sa, oa);
        detail::subtree_signature(kids, ch[b], 0, sb, ob);
        if (sa != sb) continue;
        // Same shape: a pair of limbs, whatever the pose (this is what the head search
        // needs). For the left-right axis they must also look mirrored: equally far from
        // their parent, at the same height.
        for (int k : oa) in_pair[static_cast<std::size_t>(k)] = true;
        for (int k : ob) in_pair[static_cast<std::size_t>(k)] = true;
        const Vec3 pj = P(static_cast<int>(j));
        const Vec3 da = P(ch[a]) - pj, db = P(ch[b]) - pj;
        if (std::abs(norm(da) - norm(db)) > 0.1 * extent || std::abs(dot(da, f.up) - dot(db, f.up)) > 0.1 * extent)
          continue;
        // Only the two subtree roots (hips, shoulders): attached at the torso, they stay
        // mirrored in any pose, while the rest of a limb swings with the gait.
        for (std::size_t k = 0; k < 1; ++k) {
          Vec3 v = P(oa[k]) - P(ob[k]);
          v = v - f.up * dot(v, f.up);
          const Eigen::Vector3d e(v[0], v[1], v[2]);
          m += e * e.transpose();
        }
        ++pairs;
      }
  }
  Vec3 lateral{1, 0, 0};
  if (pairs > 0 && m.trace() > 1e-12 * extent * extent) {
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(m);
    const Eigen::Vector3d e = es.eigenvectors().col(2);
    lateral = {e(0), e(1), e(2)};
    f.mirrored = true;
  }
  lateral = lateral - f.up * dot(lateral, f.up);
  if (norm(lateral) < 1e-9) lateral = f.up_axis == 2 ? Vec3{1, 0, 0} : Vec3{1, 0, 0};
  lateral = lateral * (1.0 / norm(lateral));
  // Forward axis candidate: lateral x up; its sign from toes/paws and the head.
  Vec3 fwd = cross(lateral, f.up);
  double cue = 0;
  double lo_up = 1e300;
  for (index_t j = 0; j < J; ++j) lo_up = std::min(lo_up, dot(P(static_cast<int>(j)), f.up));
  for (int l : sk.leaves()) {
    const int par = sk.parents[static_cast<std::size_t>(l)];
    if (par < 0) continue;
    if (dot(P(l), f.up) > lo_up + 0.1 * extent) continue;  // feet, paws, toes
    cue += dot(P(l) - P(par), fwd);
  }
  // Toes that are End Sites: the last segment of a foot on the floor, when it lies more
  // along the floor than across it (an End Site straight below the ankle says nothing).
  for (std::size_t e = 0; e < end_tips.size(); ++e) {
    const int par = sk.end_sites[e].parent;
    if (dot(end_tips[e], f.up) > lo_up + 0.1 * extent) continue;
    const Vec3 seg = end_tips[e] - P(par);
    const double rise = dot(seg, f.up);
    if (norm(seg - f.up * rise) < std::abs(rise)) continue;
    cue += dot(seg, fwd);
  }
  // The head: the deepest joint outside the mirrored limbs (the spine and neck are
  // longer than a tail in the tree; paired eyes or jaw tips below it do not count),
  // wherever it turns; it counts double.
  int head = -1;
  for (index_t j = 0; j < J; ++j) {
    if (in_pair[static_cast<std::size_t>(j)]) continue;
    if (head < 0 || sk.depth(static_cast<int>(j)) > sk.depth(head)) head = static_cast<int>(j);
  }
  if (head >= 0) {
    cue += 2.0 * dot(P(head) - P(0), fwd);
    // The face: eyes, jaw, nose hang off the head end and sit ahead of it.
    std::vector<int> face = kids[static_cast<std::size_t>(head)];
    for (std::size_t i = 0; i < face.size(); ++i)
      for (int c : kids[static_cast<std::size_t>(face[i])]) face.push_back(c);
    for (int k : face) cue += 3.0 * dot(P(k) - P(head), fwd);
  }
  f.in_pair = in_pair;
  f.head_leaf = head;
  if (cue < 0) fwd = fwd * -1.0;
  if (std::abs(cue) < 1e-9 * extent && !f.mirrored) fwd = f.up_axis == 2 ? Vec3{0, -1, 0} : Vec3{0, 0, 1};
  f.forward = fwd;
  f.left = cross(f.up, f.forward);  // facing +Z with +Y up puts the left at +X
  return f;
}

/// The body frame of the rest pose given by the offsets alone.
inline RestFrame rest_frame(const Skeleton& sk) { return rest_frame(sk, rest_positions(sk)); }

}  // namespace samor
