// SPDX-License-Identifier: MIT
// The body frame of a pose (the rest pose, or a clip's first frame where a rig's bind
// pose is degenerate), from geometry and the tree alone: up (the up-axis
// cues), left-right (the vertical plane that best mirrors same-shaped sibling subtrees
// onto each other: a left and a right leg hang from the same joint, with the same shape),
// and forward (toes and paws point forward, paired limbs lean forward, a head sits ahead
// of the root). Rest poses do not always face +Z: a dog authored along +X
// needs this to tell its forelegs from its hind legs.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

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
// A signature of a subtree's shape, the same whatever order the file lists children in
// (MakeHuman's left hand lists its fingers in another order than its right): each joint's
// depth and child count, then its children's signatures in sorted order. order collects
// the subtree's joints, j first.
inline void subtree_signature(const std::vector<std::vector<int>>& kids, int j, int depth, std::vector<int>& out,
                              std::vector<int>& order) {
  out.push_back(depth * 1000 + static_cast<int>(kids[static_cast<std::size_t>(j)].size()));
  order.push_back(j);
  std::vector<std::vector<int>> child_sigs;
  for (int c : kids[static_cast<std::size_t>(j)]) {
    child_sigs.emplace_back();
    subtree_signature(kids, c, depth + 1, child_sigs.back(), order);
  }
  std::sort(child_sigs.begin(), child_sigs.end());
  for (const auto& cs : child_sigs) out.insert(out.end(), cs.begin(), cs.end());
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
  const double extent = largest_extent(rest);
  if (extent <= 0) return f;
  std::vector<std::vector<int>> kids(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0)
      kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  // Left-right: the vertical plane that mirrors same-shaped sibling subtrees onto each
  // other best. A left and a right leg hang from one joint with the same shape; so do a
  // spider's eight legs, four on each side, which is why the plane is searched (a leg's
  // nearest same-shaped sibling may be on its own side) rather than read off sibling
  // differences.
  struct Group {
    int parent;
    std::vector<std::vector<int>> members;  // per sibling: its subtree joints in corresponding order
    Vec3 centre{0, 0, 0};                   // mean of the members' roots
  };
  std::vector<Group> groups;
  for (index_t j = 0; j < J; ++j) {
    const auto& ch = kids[static_cast<std::size_t>(j)];
    std::vector<std::pair<std::vector<int>, std::vector<int>>> sigs;  // (signature, joints)
    for (int c : ch) {
      sigs.emplace_back();
      detail::subtree_signature(kids, c, 0, sigs.back().first, sigs.back().second);
    }
    std::vector<bool> used(sigs.size(), false);
    for (std::size_t a = 0; a < sigs.size(); ++a) {
      if (used[a]) continue;
      Group g{static_cast<int>(j), {sigs[a].second}};
      for (std::size_t b = a + 1; b < sigs.size(); ++b)
        if (!used[b] && sigs[b].first == sigs[a].first) {
          used[b] = true;
          g.members.push_back(sigs[b].second);
        }
      if (g.members.size() < 2) continue;
      for (const auto& m : g.members) g.centre = g.centre + P(m[0]) * (1.0 / static_cast<double>(g.members.size()));
      groups.push_back(std::move(g));
    }
  }
  // Groups inside another group's subtrees (the fingers of a hand, the toes of a foot)
  // spread along the limb, not across the body: they do not vote on the plane.
  std::vector<bool> in_group(static_cast<std::size_t>(J), false);
  for (const Group& g : groups)
    for (const auto& m : g.members)
      for (int k : m) in_group[static_cast<std::size_t>(k)] = true;
  // Cost of mirroring sibling a onto sibling b across the plane with normal n through the
  // centre of their group's roots (on the mid-plane for a mirrored group, which the parent
  // need not be when the spine bends): the subtree roots (attached at the torso, they stay
  // mirrored in any pose while the rest of a limb swings with the gait), plus a little of
  // the whole subtree (which decides when the roots sit on the parent). In units of the
  // extent, squared.
  const double inv_e2 = 1.0 / (extent * extent);
  auto mirror_cost = [&](const Group& g, std::size_t a, std::size_t b, const Vec3& n, bool whole = true) {
    const Vec3 o = g.centre;
    auto mirrored_point = [&](int k) {
      const Vec3 q = P(k) - o;
      return o + q - n * (2.0 * dot(q, n));
    };
    const auto& ma = g.members[a];
    const auto& mb = g.members[b];
    const Vec3 d0 = mirrored_point(ma[0]) - P(mb[0]);
    if (!whole) return dot(d0, d0) * inv_e2;
    double sub = 0;
    for (std::size_t k = 0; k < ma.size(); ++k) {
      const Vec3 d = mirrored_point(ma[k]) - P(mb[k]);
      sub += dot(d, d);
    }
    // A rectangle of four legs has two mirror planes; bodies are longer than wide, so a
    // faint preference for near partners picks the one across the body.
    const Vec3 gap = P(ma[0]) - P(mb[0]);
    return (dot(d0, d0) + 0.1 * sub / static_cast<double>(ma.size()) + 1e-3 * dot(gap, gap)) * inv_e2;
  };
  // Each sibling's best partner across the plane; capped so that an unpaired sibling (an
  // abdomen beside two chelicerae) adds the same whatever the plane.
  const double cap = 0.01;  // (0.1 extent)^2
  auto plane_cost = [&](const Vec3& n) {
    double total = 0;
    for (const Group& g : groups) {
      if (in_group[static_cast<std::size_t>(g.parent)]) continue;
      for (std::size_t a = 0; a < g.members.size(); ++a) {
        double best = cap;
        for (std::size_t b = 0; b < g.members.size(); ++b)
          if (b != a) best = std::min(best, mirror_cost(g, a, b, n));
        total += best;
      }
    }
    return total;
  };
  const Vec3 h0 = f.up_axis == 2 ? Vec3{1, 0, 0} : Vec3{0, 0, 1};  // two horizontal axes
  const Vec3 h1 = cross(f.up, h0);
  auto normal_at = [&](double theta) { return h0 * std::cos(theta) + h1 * std::sin(theta); };
  Vec3 lateral{1, 0, 0};
  if (!groups.empty()) {
    const double pi = 3.14159265358979323846;
    double best_theta = 0, best_cost = 1e300, worst_cost = 0;
    const int steps = 180;  // 1 degree
    for (int i = 0; i < steps; ++i) {
      const double theta = pi * i / steps;
      const double c = plane_cost(normal_at(theta));
      worst_cost = std::max(worst_cost, c);
      if (c < best_cost) {
        best_cost = c;
        best_theta = theta;
      }
    }
    for (double step = pi / steps / 2; step > 1e-4; step /= 2) {  // refine by bisection
      for (double t : {best_theta - step, best_theta + step}) {
        const double c = plane_cost(normal_at(t));
        if (c < best_cost) {
          best_cost = c;
          best_theta = t;
        }
      }
    }
    if (worst_cost - best_cost > 1e-9) {  // some plane mirrors the limbs better than others
      lateral = normal_at(best_theta);
      f.mirrored = true;
    }
  }
  // Mirrored limbs: same-shaped siblings on either side of the plane that are each other's
  // best mirror image, with roots the plane maps within 0.1 of the extent (limbs swing in
  // a gait pose, roots do not). An abdomen that merely has the shape of a chelicera is not
  // one, nor a neck that has the shape of a clavicle, nor a mouth beside a head's end.
  std::vector<bool> in_pair(static_cast<std::size_t>(J), false);
  for (const Group& g : groups) {
    const std::size_t n = g.members.size();
    auto best_partner = [&](std::size_t a) {
      std::size_t best = a;
      double c = 1e300;
      for (std::size_t b = 0; b < n; ++b)
        if (b != a) {
          const double cb = mirror_cost(g, a, b, lateral);
          if (cb < c) {
            c = cb;
            best = b;
          }
        }
      return best;
    };
    // Where a sibling lies across the plane: its subtree's mean (a pelvis.L and a pelvis.R
    // may start on the plane; their legs do not).
    auto side = [&](std::size_t a) {
      Vec3 c{0, 0, 0};
      for (int k : g.members[a]) c = c + P(k) * (1.0 / static_cast<double>(g.members[a].size()));
      return dot(c - g.centre, lateral) / extent;
    };
    for (std::size_t a = 0; a < n; ++a) {
      const std::size_t b = best_partner(a);
      const bool across = side(a) * side(b) < 0 && std::min(std::abs(side(a)), std::abs(side(b))) > 0.01;
      const bool paired = !f.mirrored ||  // without a plane, shape is all there is
                          (best_partner(b) == a && across && mirror_cost(g, a, b, lateral, false) < cap);
      if (paired)
        for (int k : g.members[a]) in_pair[static_cast<std::size_t>(k)] = true;
    }
  }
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
  // Paired limbs lean towards the head: a spider's front legs, pedipalps and chelicerae
  // reach forward, its hind legs less far back; a crab's claws; an insect's antennae.
  // Each outermost mirrored subtree adds where its deepest joint lies from its root.
  for (const Group& g : groups) {
    if (in_pair[static_cast<std::size_t>(g.parent)]) continue;  // fingers, toes: inside a limb
    for (const auto& m : g.members) {
      if (!in_pair[static_cast<std::size_t>(m[0])]) continue;
      int tip = m[0];
      for (int k : m)
        if (sk.depth(k) > sk.depth(tip)) tip = k;
      cue += dot(P(tip) - P(m[0]), fwd);
    }
  }
  // The head end. Mirrored limbs hang off the torso (arms, forelegs, wings, an insect's
  // antennae on its head) and not off a tail, so the head chain is the one through the
  // deepest central joint that carries a mirrored limb; its end is the deepest joint
  // outside the mirrored limbs below that joint (the spine and neck; paired eyes or jaw
  // tips do not count). Where every limb leaves the root it is the deepest central joint
  // (a snake's, a fish's without fins too), unless the limbs point away from it. The
  // head counts double.
  auto deepest_central = [&](int from) {
    int best = -1;
    std::vector<int> todo{from};
    for (std::size_t i = 0; i < todo.size(); ++i) {
      const int j = todo[i];
      if (in_pair[static_cast<std::size_t>(j)]) continue;
      if (best < 0 || sk.depth(j) > sk.depth(best)) best = j;
      for (int c : kids[static_cast<std::size_t>(j)]) todo.push_back(c);
    }
    return best;
  };
  // The carrier of the largest mirrored limb (arms and wings outweigh a bird's two tail
  // feathers), the deeper one on a tie (forelegs on the chest, hind legs on a pelvis).
  int carrier = -1;
  std::size_t carried = 0;
  bool any_pair = false;
  for (index_t j = 0; j < J; ++j) {
    if (in_pair[static_cast<std::size_t>(j)]) continue;
    std::size_t largest = 0;
    for (const Group& g : groups)
      if (g.parent == static_cast<int>(j))
        for (const auto& m : g.members)
          if (in_pair[static_cast<std::size_t>(m[0])]) largest = std::max(largest, m.size());
    if (largest == 0) continue;
    any_pair = true;
    if (j == 0 || sk.parents[static_cast<std::size_t>(j)] < 0) continue;
    if (carrier < 0 || largest > carried || (largest == carried && sk.depth(static_cast<int>(j)) > sk.depth(carrier))) {
      carrier = static_cast<int>(j);
      carried = largest;
    }
  }
  int head = carrier >= 0 ? carrier : 0;
  head = deepest_central(head);
  // Every limb leaves the root: the deepest central chain is the head unless the limbs
  // and feet clearly say it lies behind (a spider's abdomen), where it is a tail.
  if (head == 0 ||
      (carrier < 0 && any_pair && head >= 0 && std::abs(cue) > 0.05 * extent && cue * dot(P(head) - P(0), fwd) < 0))
    head = -1;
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

namespace detail {
// End Site tips of a pose without rotations (J, 3): each parent's position plus its offset.
inline std::vector<Vec3> unrotated_end_tips(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& pose) {
  std::vector<Vec3> tips;
  for (const auto& e : sk.end_sites) tips.push_back(Vec3{pose(e.parent, 0), pose(e.parent, 1), pose(e.parent, 2)} + e.offset);
  return tips;
}

// True when more than half of the non-root joints of a pose (J, 3) sit on their parent:
// a pose that has lost the rig's shape.
inline bool collapsed(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& pose) {
  const index_t J = sk.joint_count();
  const double extent = largest_extent(pose);
  index_t on_parent = 0;
  for (index_t j = 1; j < J; ++j) {
    const int par = sk.parents[static_cast<std::size_t>(j)];
    if (par < 0) continue;
    double d2 = 0;
    for (int a = 0; a < 3; ++a) d2 += (pose(j, a) - pose(par, a)) * (pose(j, a) - pose(par, a));
    if (std::sqrt(d2) <= 1e-3 * extent) ++on_parent;
  }
  return 2 * on_parent > J - 1;
}
}  // namespace detail

/// The pose a rig's body is read from: its own rest pose (OFFSETs, or frame 0's position
/// channels where a file has them; no rotations) when that pose stands the way the clip
/// does (the same up axis, at least half of frame 0's height); MakeHuman's folded poses
/// (the position channels collapse the body) use the OFFSETs alone; rigs whose rest lies
/// flat or stretches the legs along the body (LAFAN, the shared dog) use frame 0.
struct StandingPose {
  enum Source { rest, offsets, first_frame } source = rest;
  Tensor<double, dynamic_shape<2>> positions;  // (J, 3) file coordinates
  std::vector<Vec3> end_tips;                  // where each End Site ends in that pose
  Mat3 root_rotation = identity3();            // the root's global rotation in it (file axes)
};

inline StandingPose standing_pose(const CanonicalClip& c) {
  const Pose pose = forward_kinematics(c.skeleton, c.motion);
  const index_t J = c.skeleton.joint_count();
  Tensor<double, dynamic_shape<2>> f0({J, 3});  // (J, 3) frame 0, file coordinates
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) f0(j, a) = pose.positions(0, j, a);
  StandingPose sp;
  const auto rest = unrotated_pose(c.skeleton, c.motion, 0);  // (J, 3)
  const int up = c.frame.up_axis;
  auto height = [&](const Tensor<double, dynamic_shape<2>>& q) {
    double lo = 1e300, hi = -1e300;
    for (index_t j = 0; j < J; ++j) {
      lo = std::min(lo, q(j, up));
      hi = std::max(hi, q(j, up));
    }
    return hi - lo;
  };
  if (!detail::collapsed(c.skeleton, rest) && detect_up_axis(rest, c.skeleton) == up && height(rest) >= 0.5 * height(f0)) {
    sp.positions = rest;
    sp.end_tips = detail::unrotated_end_tips(c.skeleton, rest);
    return sp;
  }
  if (detail::collapsed(c.skeleton, f0)) {
    sp.source = StandingPose::offsets;
    sp.positions = rest_positions(c.skeleton);
    sp.end_tips = detail::unrotated_end_tips(c.skeleton, sp.positions);
    return sp;
  }
  sp.source = StandingPose::first_frame;
  sp.positions = f0;
  const auto ends = end_site_positions(c.skeleton, pose);  // (T, E, 3)
  for (index_t e = 0; e < static_cast<index_t>(c.skeleton.end_sites.size()); ++e) sp.end_tips.push_back({ends(0, e, 0), ends(0, e, 1), ends(0, e, 2)});
  sp.root_rotation = pose.rotation(0, 0, J);
  return sp;
}

/// The rig's left in its root joint's frame (the turned axes of CanonicalFrame), for
/// canonicalize(): the body's left (rest_frame on the standing pose: the plane that mirrors its
/// limbs) carried into the root's frame and snapped to the nearest axis (bind poses are
/// authored along axes). The left rather than the forward, because it stays put when the body
/// pitches (the shared dog's clips start standing, sitting or rearing: the forward in its root's
/// frame varies between them, the left is its root's +Z in every one).
/// Only legged rigs in a degenerate bind pose (degenerate_bind_pose: the shared dog, LaFAN,
/// the chicken) are read this way: a rig that stands in its rest pose is authored facing +Z,
/// as BVH has it, and keeps the default +X; so does one without legs (a snake, a fish, a
/// robot arm, whose bones also lie along one axis), whose left nothing tells reliably.
/// The fraction of a skeleton's bones (non-root offsets longer than 1e-6 of the longest) that
/// point along its most common signed axis (within 11 degrees). Rigs built in world space
/// (the zoo, CMU, mixamo) have at most a half along one axis; bind poses with every bone
/// along one axis (the shared dog 0.79, LaFAN 0.76, 3ds Max's Biped chicken 0.62) more.
inline double bones_along_one_axis(const Skeleton& sk) {
  std::array<int, 6> along{};  // +X, -X, +Y, -Y, +Z, -Z
  int bones = 0;
  double longest = 0;
  for (const auto& o : sk.offsets) longest = std::max(longest, norm(o));
  for (std::size_t j = 1; j < sk.offsets.size(); ++j) {
    const Vec3& o = sk.offsets[j];
    const double l = norm(o);
    if (l <= 1e-6 * longest) continue;
    ++bones;
    int b = 0;
    for (int a = 1; a < 3; ++a)
      if (std::abs(o[static_cast<std::size_t>(a)]) > std::abs(o[static_cast<std::size_t>(b)])) b = a;
    if (std::abs(o[static_cast<std::size_t>(b)]) > 0.98 * l) ++along[static_cast<std::size_t>(2 * b + (o[static_cast<std::size_t>(b)] < 0))];
  }
  return bones ? static_cast<double>(*std::max_element(along.begin(), along.end())) / bones : 0.0;
}

/// True for a rig whose zero-rotation pose is a bind pose no body takes: most bones along one
/// axis (bones_along_one_axis >= 0.55) and a rest pose that does not stand the way its clips
/// do (standing_pose reads the body from the first frame).
inline bool degenerate_bind_pose(const CanonicalClip& c) {
  return bones_along_one_axis(c.skeleton) >= 0.55 && standing_pose(c).source == StandingPose::first_frame;
}

inline Vec3 rig_left(const CanonicalClip& c) {
  const StandingPose sp = standing_pose(c);
  if (sp.source != StandingPose::first_frame || bones_along_one_axis(c.skeleton) < 0.55) return {1, 0, 0};
  // A body that rises from the floor (its height at least 0.3 of its largest extent in the
  // first frame): a swimming fish's fins say nothing reliable about its left.
  {
    const int up = c.frame.up_axis;
    double lo = 1e300, hi = -1e300;
    for (index_t j = 0; j < sp.positions.extents()[0]; ++j) {
      lo = std::min(lo, sp.positions(j, up));
      hi = std::max(hi, sp.positions(j, up));
    }
    if (hi - lo < 0.3 * largest_extent(sp.positions)) return {1, 0, 0};
  }
  // One pose can mislead the mirror plane (a leg in mid-swing): seven frames spread over the
  // clip vote, and only a clear majority of them moves the left off the default.
  const Pose pose = forward_kinematics(c.skeleton, c.motion);
  const index_t T = c.motion.frames(), J = c.skeleton.joint_count();
  const index_t n = std::min<index_t>(T, 7);
  const Mat3 turn = c.frame.axis_turn();
  std::array<int, 6> votes{};  // +X, -X, +Y, -Y, +Z, -Z
  Tensor<double, dynamic_shape<2>> at({J, 3});  // (J, 3) one frame, file coordinates
  for (index_t k = 0; k < n; ++k) {
    const index_t t = n > 1 ? k * (T - 1) / (n - 1) : 0;
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) at(j, a) = pose.positions(t, j, a);
    const RestFrame body = rest_frame(c.skeleton, at, c.frame.up_axis);
    if (!body.mirrored) continue;
    const Vec3 local = turn * (transpose(pose.rotation(t, 0, J)) * body.left);  // root frame, turned axes
    int best = 0;
    for (int a = 1; a < 3; ++a)
      if (std::abs(local[static_cast<std::size_t>(a)]) > std::abs(local[static_cast<std::size_t>(best)]) + 1e-9) best = a;
    ++votes[static_cast<std::size_t>(2 * best + (local[static_cast<std::size_t>(best)] < 0 ? 1 : 0))];
  }
  const auto top = static_cast<int>(std::max_element(votes.begin(), votes.end()) - votes.begin());
  if (2 * votes[static_cast<std::size_t>(top)] <= n) return {1, 0, 0};
  Vec3 axis{0, 0, 0};
  axis[static_cast<std::size_t>(top / 2)] = top % 2 ? -1.0 : 1.0;
  return axis;
}

/// canonicalize() with the rig's own left (rig_left): what clips, inspection and rendering
/// use. Rigs authored facing +Z are canonicalized once, others twice.
inline CanonicalClip canonicalize_with_rig_left(const Skeleton& sk, const Motion& m, double fps = 20.0) {
  CanonicalClip c = canonicalize(sk, m, fps);
  const Vec3 left = rig_left(c);
  if (left[0] == 1.0) return c;
  return canonicalize(sk, m, fps, left);
}

}  // namespace samor
