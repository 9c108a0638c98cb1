// SPDX-License-Identifier: MIT
// The body frame of a pose (the rest pose, or a clip's mean pose where a rig's bind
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
#include <optional>
#include <vector>

#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

/// Below this RestFrame::forward_cue a pose does not say clearly where its front is.
inline constexpr double forward_cue_clear = 1e-3;

/// Orthonormal body axes of a rest pose, in file coordinates.
struct RestFrame {
  int up_axis = 1;          // 1 = Y, 2 = Z (of the file)
  Vec3 left{1, 0, 0};       // the character's left
  Vec3 up{0, 1, 0};
  Vec3 forward{0, 0, 1};
  bool mirrored = false;    // true when mirrored limbs fixed left-right (else the file's x)
  std::vector<bool> in_pair;  // per joint: inside one of a pair of mirrored sibling subtrees
  int head_leaf = -1;       // deepest joint outside mirrored limbs: the head end (-1: none)
  double forward_cue = 0;   // how clearly the pose itself says where its front is (|cue| / extent; 0: not at all)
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

/// Same-shaped sibling subtrees of a pose and how well a plane mirrors them onto each other:
/// what rest_frame searches its left-right plane with, and lies_on_its_side asks whether that
/// plane stands upright.
struct MirrorGroups {
  struct Group {
    int parent;
    std::vector<std::vector<int>> members;  // per sibling: its subtree joints in corresponding order
    Vec3 centre{0, 0, 0};                   // mean of the members' roots
  };
  const Tensor<double, dynamic_shape<2>>* pose = nullptr;  // (J, 3) file coordinates, the caller's
  std::vector<std::vector<int>> kids;                      // per joint: its children
  std::vector<Group> groups;
  std::vector<bool> in_group;  // per joint: inside one of the groups' subtrees
  double extent = 0;           // largest_extent(*pose)

  /// Each sibling's best partner across the plane is capped at this cost, so that an unpaired
  /// sibling (an abdomen beside two chelicerae) adds the same whatever the plane: (0.1 extent)^2.
  static constexpr double cap = 0.01;

  Vec3 P(int j) const { return Vec3{(*pose)(j, 0), (*pose)(j, 1), (*pose)(j, 2)}; }

  // Cost of mirroring sibling a onto sibling b across the plane with normal n through the
  // centre of their group's roots (on the mid-plane for a mirrored group, which the parent
  // need not be when the spine bends): the subtree roots (attached at the torso, they stay
  // mirrored in any pose while the rest of a limb swings with the gait), plus a little of
  // the whole subtree (which decides when the roots sit on the parent). In units of the
  // extent, squared.
  double mirror_cost(const Group& g, std::size_t a, std::size_t b, const Vec3& n, bool whole = true) const {
    const double inv_e2 = 1.0 / (extent * extent);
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
  }

  // The mean squared distance (units of the extent) between sibling a's joints mirrored and
  // sibling b's: how well the plane maps one whole limb onto the other in a pose that holds
  // still (a rest pose), where roots that sit close together would let many planes pass.
  double whole_limb_cost(const Group& g, std::size_t a, std::size_t b, const Vec3& n) const {
    const auto& ma = g.members[a];
    const auto& mb = g.members[b];
    double sum = 0;
    for (std::size_t k = 0; k < ma.size(); ++k) {
      const Vec3 q = P(ma[k]) - g.centre;
      const Vec3 d = g.centre + q - n * (2.0 * dot(q, n)) - P(mb[k]);
      sum += dot(d, d);
    }
    return sum / (static_cast<double>(ma.size()) * extent * extent);
  }

  // Each sibling's best partner across the plane with normal n, summed (mirror_cost, or
  // whole_limb_cost where `whole_limbs`). Groups inside another group's subtrees (the fingers
  // of a hand, the toes of a foot) spread along the limb, not across the body: they do not
  // vote on the plane.
  double plane_cost(const Vec3& n, bool whole_limbs = false) const {
    double total = 0;
    for (const Group& g : groups) {
      if (in_group[static_cast<std::size_t>(g.parent)]) continue;
      for (std::size_t a = 0; a < g.members.size(); ++a) {
        double best = cap;
        for (std::size_t b = 0; b < g.members.size(); ++b)
          if (b != a) best = std::min(best, whole_limbs ? whole_limb_cost(g, a, b, n) : mirror_cost(g, a, b, n));
        total += best;
      }
    }
    return total;
  }
};

/// The mirror groups of a pose (J, 3) of sk: siblings whose subtrees have the same shape. A
/// left and a right leg hang from the same joint with the same shape; so do a spider's eight
/// legs, four on each side, which is why a plane is searched (a leg's nearest same-shaped
/// sibling may be on its own side) rather than read off sibling differences. `pose` must
/// outlive the result.
inline MirrorGroups mirror_groups(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& pose) {
  const index_t J = sk.joint_count();
  MirrorGroups m;
  m.pose = &pose;
  m.extent = largest_extent(pose);
  m.kids.resize(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0)
      m.kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  for (index_t j = 0; j < J; ++j) {
    const auto& ch = m.kids[static_cast<std::size_t>(j)];
    std::vector<std::pair<std::vector<int>, std::vector<int>>> sigs;  // (signature, joints)
    for (int c : ch) {
      sigs.emplace_back();
      detail::subtree_signature(m.kids, c, 0, sigs.back().first, sigs.back().second);
    }
    std::vector<bool> used(sigs.size(), false);
    for (std::size_t a = 0; a < sigs.size(); ++a) {
      if (used[a]) continue;
      MirrorGroups::Group g{static_cast<int>(j), {sigs[a].second}};
      for (std::size_t b = a + 1; b < sigs.size(); ++b)
        if (!used[b] && sigs[b].first == sigs[a].first) {
          used[b] = true;
          g.members.push_back(sigs[b].second);
        }
      if (g.members.size() < 2) continue;
      for (const auto& mem : g.members) g.centre = g.centre + m.P(mem[0]) * (1.0 / static_cast<double>(g.members.size()));
      m.groups.push_back(std::move(g));
    }
  }
  m.in_group.assign(static_cast<std::size_t>(J), false);
  for (const auto& g : m.groups)
    for (const auto& mem : g.members)
      for (int k : mem) m.in_group[static_cast<std::size_t>(k)] = true;
  return m;
}

/// The body frame of a pose of a skeleton: joint positions (J, 3) in file coordinates.
/// up_axis 1 (Y) or 2 (Z) when known (a clip's canonical frame found it from the whole
/// motion), 0 to detect it from this pose alone. end_tips: where each of sk.end_sites ends
/// in the same pose (empty: unknown); feet whose toes are End Sites point forward.
/// forward_hint: where another pose of the rig says the front is (file axes of this pose), which
/// decides only where this pose says nothing (a T-pose with its feet straight below the ankles
/// and its head straight above the hips).
inline RestFrame rest_frame(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest, int up_axis = 0,
                            const std::vector<Vec3>& end_tips = {}, const std::optional<Vec3>& forward_hint = {}) {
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
  // Left-right: the vertical plane that mirrors same-shaped sibling subtrees onto each other best.
  const MirrorGroups mg = mirror_groups(sk, rest);
  const auto& kids = mg.kids;
  const auto& groups = mg.groups;
  using Group = MirrorGroups::Group;
  const double cap = MirrorGroups::cap;
  auto mirror_cost = [&](const Group& g, std::size_t a, std::size_t b, const Vec3& n, bool whole = true) {
    return mg.mirror_cost(g, a, b, n, whole);
  };
  auto plane_cost = [&](const Vec3& n) { return mg.plane_cost(n); };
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
  f.forward_cue = std::abs(cue) / extent;
  if (f.forward_cue < forward_cue_clear && forward_hint) {
    const double d = dot(*forward_hint, fwd) / std::max(norm(*forward_hint), 1e-12);
    if (std::abs(d) > 0.1) cue = d * extent;
  }
  if (cue < 0) fwd = fwd * -1.0;
  if (std::abs(cue) < 1e-9 * extent && !f.mirrored) fwd = f.up_axis == 2 ? Vec3{0, -1, 0} : Vec3{0, 0, 1};
  f.forward = fwd;
  f.left = cross(f.up, f.forward);  // facing +Z with +Y up puts the left at +X
  return f;
}

/// The body frame of the rest pose given by the offsets alone.
inline RestFrame rest_frame(const Skeleton& sk) { return rest_frame(sk, rest_positions(sk)); }

/// True for a pose (J, 3) whose mirrored limbs mirror across a plane that lies rather than
/// stands: a T-pose rolled a quarter turn about its facing axis (arms spanning the height, legs
/// sideways) is as tall as the standing one, but the plane that mirrors its left limbs onto its
/// right ones is the floor's, not a vertical one. Normals are searched in 5-degree steps of
/// azimuth and elevation, each plane scored by how well it maps whole limbs onto their
/// partners (MirrorGroups::whole_limb_cost); the pose lies when the best plane within 45
/// degrees of the floor mirrors clearly better (a quarter of the cost, and by more than one sibling's cap) than the
/// best within 30 degrees of the vertical. False where nothing pairs (a snake, a fish).
/// up_axis: 1 (Y) or 2 (Z) of the file.
inline bool lies_on_its_side(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& pose, int up_axis) {
  const MirrorGroups mg = mirror_groups(sk, pose);
  if (mg.groups.empty() || !(mg.extent > 0)) return false;
  const Vec3 up = up_axis == 2 ? Vec3{0, 0, 1} : Vec3{0, 1, 0};
  const Vec3 h0 = up_axis == 2 ? Vec3{1, 0, 0} : Vec3{0, 0, 1};
  const Vec3 h1 = cross(up, h0);
  const double step = 3.14159265358979323846 / 36;  // 5 degrees
  double upright = 1e300, lying = 1e300;
  for (int e = 0; e <= 18; ++e)
    for (int a = 0; a < (e == 18 ? 1 : 36); ++a) {  // azimuths over half a turn: n and -n are one plane
      const Vec3 n = (h0 * std::cos(a * step) + h1 * std::sin(a * step)) * std::cos(e * step) + up * std::sin(e * step);
      const double cost = mg.plane_cost(n, true);
      if (e <= 6) upright = std::min(upright, cost);  // the plane within 30 degrees of the vertical
      if (e >= 9) lying = std::min(lying, cost);      // within 45 degrees of the floor
    }
  return lying < 0.25 * upright && upright - lying > MirrorGroups::cap;
}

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

/// A pose the rig takes, whatever one frame of a clip does: each joint's local rotation
/// averaged over up to 64 frames spread over the clip (unit quaternions brought onto one
/// hemisphere, summed and normalized: the chordal mean), position channels averaged, and the
/// heading of every root taken out of each frame before its rotation is averaged (a clip that
/// turns would otherwise average its facing away). up_axis: 1 (Y) or 2 (Z) of the file.
/// Returns one frame of channel values (1, C).
inline Motion mean_pose_motion(const Skeleton& sk, const Motion& m, int up_axis) {
  sk.validate();
  const index_t T = m.frames(), J = sk.joint_count(), C = sk.channel_count();
  if (T < 1) throw error("samor::mean_pose_motion: the motion has no frames");
  const int up = up_axis == 2 ? 2 : 1;
  const index_t n = std::min<index_t>(T, 64);
  std::vector<const double*> frames;  // the sampled frames' channel values
  for (index_t k = 0; k < n; ++k) frames.push_back(m.data.data() + (n > 1 ? k * (T - 1) / (n - 1) : 0) * C);
  const auto first = sk.channel_offsets();
  Motion out;
  out.frame_time = m.frame_time;
  out.data = Tensor<double, dynamic_shape<2>>({1, C});
  for (index_t j = 0; j < J; ++j) {
    const bool root = sk.parents[static_cast<std::size_t>(j)] < 0;
    const index_t c0 = first[static_cast<std::size_t>(j)];
    // A root's heading: that of its local axis that stays nearest the floor plane.
    int level = 0;
    if (root) {
      std::array<double, 3> tilt{};
      for (const double* f : frames) {
        Vec3 tr;
        Mat3 r;
        local_transform(sk, j, f, c0, tr, r);
        for (int a = 0; a < 3; ++a) tilt[static_cast<std::size_t>(a)] += std::abs(r[up][a]);
      }
      level = static_cast<int>(std::min_element(tilt.begin(), tilt.end()) - tilt.begin());
    }
    Quat sum{0, 0, 0, 0}, ref{1, 0, 0, 0};
    for (std::size_t i = 0; i < frames.size(); ++i) {
      Vec3 tr;
      Mat3 r;
      local_transform(sk, j, frames[i], c0, tr, r);
      if (root) {
        const Vec3 v{r[0][level], r[1][level], r[2][level]};
        const double heading = up == 1 ? std::atan2(v[0], v[2]) : std::atan2(v[1], v[0]);
        r = axis_rotation(up, -heading) * r;
      }
      Quat q = matrix_to_quat(r);
      if (i == 0) ref = q;
      const double d = q[0] * ref[0] + q[1] * ref[1] + q[2] * ref[2] + q[3] * ref[3];
      for (int a = 0; a < 4; ++a) sum[static_cast<std::size_t>(a)] += d < 0 ? -q[static_cast<std::size_t>(a)] : q[static_cast<std::size_t>(a)];
    }
    const double len = std::sqrt(sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2] + sum[3] * sum[3]);
    const Quat mean = len > 1e-12 ? Quat{sum[0] / len, sum[1] / len, sum[2] / len, sum[3] / len} : ref;
    write_rotation_channels(sk, j, quat_to_matrix(mean), out.data.data(), c0);
    const auto& ch = sk.channels[static_cast<std::size_t>(j)];
    for (std::size_t c = 0; c < ch.size(); ++c) {
      if (is_rotation(ch[c])) continue;
      double v = 0;
      for (const double* f : frames) v += f[c0 + static_cast<index_t>(c)];
      out.data(0, c0 + static_cast<index_t>(c)) = v / static_cast<double>(frames.size());
    }
  }
  return out;
}

/// The pose a rig's body is read from: its own rest pose (OFFSETs, or frame 0's position
/// channels where a file has them; no rotations) when that pose stands the way the clip
/// does (the same up axis, at least half the height of the clip's tallest frame, its mirror
/// plane upright); a rest pose that stands tall but lies on its side (lies_on_its_side: a T-pose
/// authored rolled, its root rolling it back in every frame) turned upright by the quarter or
/// half turn the root's axes say (rest_stood_up: still the rig's own rest pose, not one
/// frame's); MakeHuman's folded poses
/// (the position channels collapse the body) use the OFFSETs alone; rigs whose rest lies
/// flat or stretches the legs along the body (LAFAN, the shared dog) use the clip's mean
/// pose (mean_pose_motion), which one frame's gait phase, a sit or a rear moves less than it
/// moves frame 0, so that every clip of a rig reads the same body from it.
struct StandingPose {
  enum Source { rest, rest_stood_up, offsets, mean_of_motion } source = rest;
  Tensor<double, dynamic_shape<2>> positions;  // (J, 3) file coordinates
  std::vector<Vec3> end_tips;                  // where each End Site ends in that pose
  Mat3 root_rotation = identity3();            // the root's global rotation in it (file axes)
};

namespace detail {
// The pose of a one-frame motion (1, C): positions, End Site tips, the root's rotation.
inline StandingPose single_pose(const Skeleton& sk, const Motion& one, StandingPose::Source source) {
  const index_t J = sk.joint_count();
  const Pose pose = forward_kinematics(sk, one);
  StandingPose sp;
  sp.source = source;
  sp.positions = Tensor<double, dynamic_shape<2>>({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) sp.positions(j, a) = pose.positions(0, j, a);
  const auto ends = end_site_positions(sk, pose);  // (1, E, 3)
  for (index_t e = 0; e < static_cast<index_t>(sk.end_sites.size()); ++e)
    sp.end_tips.push_back({ends(0, e, 0), ends(0, e, 1), ends(0, e, 2)});
  if (J > 0) sp.root_rotation = pose.rotation(0, 0, J);
  return sp;
}
}  // namespace detail

inline StandingPose standing_pose(const CanonicalClip& c) {
  const index_t J = c.skeleton.joint_count();
  Motion frame0 = c.motion;
  frame0.data = c.motion.data.slice(0, 0, 1).eval();
  const StandingPose f0 = detail::single_pose(c.skeleton, frame0, StandingPose::rest);  // frame 0; its source unused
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
  // Against the tallest of up to 16 frames spread over the clip, not frame 0 alone: a clip
  // that starts crouched (a chicken laying an egg) must not make a bind pose look standing.
  double tallest = height(f0.positions);
  Mat3 tallest_root = f0.root_rotation;  // the root's global rotation in that frame (file axes)
  const index_t T = c.motion.frames(), n = std::min<index_t>(T, 16);
  if (n > 1) {
    const Pose sampled = forward_kinematics(c.skeleton, [&] {
      Motion m = c.motion;
      m.data = Tensor<double, dynamic_shape<2>>({n, c.skeleton.channel_count()});
      for (index_t k = 0; k < n; ++k)
        for (index_t ch = 0; ch < c.skeleton.channel_count(); ++ch) m.data(k, ch) = c.motion.data(k * (T - 1) / (n - 1), ch);
      return m;
    }());
    for (index_t k = 0; k < n; ++k) {
      double lo = 1e300, hi = -1e300;
      for (index_t j = 0; j < J; ++j) {
        lo = std::min(lo, sampled.positions(k, j, up));
        hi = std::max(hi, sampled.positions(k, j, up));
      }
      if (hi - lo > tallest) {
        tallest = hi - lo;
        tallest_root = sampled.rotation(k, 0, J);
      }
    }
  }
  auto stands_tall = [&](const Tensor<double, dynamic_shape<2>>& q) {
    return !detail::collapsed(c.skeleton, q) && height(q) >= 0.5 * tallest;
  };
  const bool rest_stands = stands_tall(rest) && detect_up_axis(rest, c.skeleton) == up;
  if (rest_stands && !lies_on_its_side(c.skeleton, rest, up)) {
    sp.positions = rest;
    sp.end_tips = detail::unrotated_end_tips(c.skeleton, rest);
    return sp;
  }
  // A rest pose that lies on its side, or one that does not stand but is no bind pose with the
  // bones along one axis (a bird authored rolled, its wings spanning the height): stood up about
  // the root by the quarter or half turn that brings up the root axis nearest the world's up in
  // the clip's tallest frame (rigs are authored along axes; the nearest axis, not the exact
  // rotation, so that how the clip leans or turns does not move the body it reads), where that
  // stands.
  if (rest_stands || bones_along_one_axis(c.skeleton) < 0.55) {
    Vec3 e_up{0, 0, 0};
    e_up[static_cast<std::size_t>(up)] = 1;
    const Vec3 v = transpose(tallest_root) * e_up;  // the world's up in the root's frame = the rest's file axes
    int axis = 0;
    for (int a = 1; a < 3; ++a)
      if (std::abs(v[static_cast<std::size_t>(a)]) > std::abs(v[static_cast<std::size_t>(axis)])) axis = a;
    Vec3 s_axis{0, 0, 0};
    s_axis[static_cast<std::size_t>(axis)] = v[static_cast<std::size_t>(axis)] < 0 ? -1.0 : 1.0;
    if (dot(s_axis, e_up) < 0.5) {  // the rest's up is another axis: the rest is authored turned
      const Mat3 r = detail::rotation_between(s_axis, e_up);
      const Vec3 root{rest(0, 0), rest(0, 1), rest(0, 2)};
      Tensor<double, dynamic_shape<2>> q({J, 3});  // (J, 3) file coordinates
      for (index_t j = 0; j < J; ++j) {
        const Vec3 p = root + r * (Vec3{rest(j, 0), rest(j, 1), rest(j, 2)} - root);
        for (int a = 0; a < 3; ++a) q(j, a) = p[static_cast<std::size_t>(a)];
      }
      // Its up axis is the clip's by construction; one pose's up-axis cues would be misled by
      // a heading the turn leaves (a T-pose facing +X spans Z as far as Y).
      if (stands_tall(q) && !lies_on_its_side(c.skeleton, q, up)) {
        sp.source = StandingPose::rest_stood_up;
        for (const Vec3& tip : detail::unrotated_end_tips(c.skeleton, rest)) sp.end_tips.push_back(root + r * (tip - root));
        sp.positions = std::move(q);
        sp.root_rotation = r;
        return sp;
      }
    }
  }
  if (detail::collapsed(c.skeleton, f0.positions)) {
    sp.source = StandingPose::offsets;
    sp.positions = rest_positions(c.skeleton);
    sp.end_tips = detail::unrotated_end_tips(c.skeleton, sp.positions);
    return sp;
  }
  return detail::single_pose(c.skeleton, mean_pose_motion(c.skeleton, c.motion, up), StandingPose::mean_of_motion);
}

/// Where a clip travels, in its root joint's frame (the file axes of the rig's unrotated rest
/// pose): the root's steps summed in the root's own frame of each frame, along the floor. Legged
/// characters mostly walk forward. nullopt where the clip travels less than its body's extent
/// that way (an idle clip). A hint for rest_frame on a rest pose that does not say where its
/// front is (part_slots). `into`: a rotation from the root's frame into the axes of the pose the
/// hint is for, applied before the floor is taken (a rest pose stood up: its root_rotation).
inline std::optional<Vec3> travel_forward(const CanonicalClip& c, const Mat3& into = identity3()) {
  const index_t T = c.positions.extents()[0], J = c.skeleton.joint_count();
  if (T < 2 || J < 1) return std::nullopt;
  const Mat3 turn = c.frame.axis_turn();
  Vec3 sum{0, 0, 0};
  for (index_t t = 0; t + 1 < T; ++t) {
    const Vec3 step{c.positions(t + 1, 0, 0) - c.positions(t, 0, 0), 0.0, c.positions(t + 1, 0, 2) - c.positions(t, 0, 2)};
    sum = sum + transpose(turn) * (transpose(c.global_rotations[static_cast<std::size_t>(t * J)]) * step);
  }
  const Vec3 up = c.frame.up_axis == 2 ? Vec3{0, 0, 1} : Vec3{0, 1, 0};
  sum = into * sum;
  sum = sum - up * dot(sum, up);  // along the floor of the pose
  if (norm(sum) < 1.0) return std::nullopt;  // normalized units: the rest pose's extent
  return sum;
}

/// The rig's left in its root joint's frame (the turned axes of CanonicalFrame), for
/// True for a rig whose zero-rotation pose is a bind pose no body takes: most bones along one
/// axis (bones_along_one_axis >= 0.55) and a rest pose that does not stand the way its clips
/// do (standing_pose reads the body from the motion).
/// `sp`: the clip's standing_pose(c), where the caller has it already.
inline bool degenerate_bind_pose(const CanonicalClip& c, const StandingPose& sp) {
  return bones_along_one_axis(c.skeleton) >= 0.55 && sp.source == StandingPose::mean_of_motion;
}
inline bool degenerate_bind_pose(const CanonicalClip& c) { return degenerate_bind_pose(c, standing_pose(c)); }

/// canonicalize(): the body's left (rest_frame on the standing pose: the plane that mirrors its
/// limbs) carried into the root's frame and snapped to the nearest axis (bind poses are
/// authored along axes). The left rather than the forward, because it stays put when the body
/// pitches (the shared dog's clips start standing, sitting or rearing: the forward in its root's
/// frame varies between them, the left is its root's +Z in every one).
/// Only legged rigs in a degenerate bind pose (degenerate_bind_pose: the shared dog, LaFAN,
/// the chicken) are read this way: a rig that stands in its rest pose is authored facing +Z,
/// as BVH has it, and keeps the default +X; so does one without legs (a snake, a fish, a
/// robot arm, whose bones also lie along one axis), whose left nothing tells reliably.
/// `sp`: the clip's standing_pose(c).
inline Vec3 rig_left(const CanonicalClip& c, const StandingPose& sp) {
  if (sp.source != StandingPose::mean_of_motion || bones_along_one_axis(c.skeleton) < 0.55) return {1, 0, 0};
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
inline Vec3 rig_left(const CanonicalClip& c) { return rig_left(c, standing_pose(c)); }

/// The body's stretched length: the longest path between two joints through the tree, as the
/// sum of the OFFSETs' lengths along it (fingertip to toe of a human, nose to tail tip of a dog,
/// a snake's length). It depends on the rig alone, not on any pose, and is a fixed multiple of the
/// extent of a T-pose or of a standing quadruped's rest pose (standing_extent_per_stretched_length).
inline double stretched_length(const Skeleton& sk) {
  const auto J = static_cast<std::size_t>(sk.joint_count());
  std::vector<double> down(J, 0.0), best(J, 0.0), second(J, 0.0);  // longest path below j; its two longest branches
  double longest = 0;
  for (std::size_t j = J; j-- > 0;) {  // children come after their parents
    down[j] = best[j];
    longest = std::max(longest, best[j] + second[j]);
    const int par = sk.parents[j];
    if (par < 0) continue;
    const double branch = norm(sk.offsets[j]) + down[j];
    const auto p = static_cast<std::size_t>(par);
    if (branch > best[p]) {
      second[p] = best[p];
      best[p] = branch;
    } else if (branch > second[p]) {
      second[p] = branch;
    }
  }
  return longest;
}

/// The largest extent of a standing rest pose over the rig's stretched length: the median over
/// the zoo's legged families (humans 0.67-0.71, quadrupeds 0.65, insects 0.62, spiders 0.48,
/// crabs 0.80, birds 0.90, robot dogs 0.57; 10 characters each) and near what real rigs have
/// (CMU 0.64, the classic 18-joint rig 0.72). Turns a stretched length into the size the
/// canonical scale reads off a rest pose.
inline constexpr double standing_extent_per_stretched_length = 0.66;

/// Which way canonicalize_rig turns a clip at frame 0: the root's +Z to +Z (BVH's convention,
/// what the tokenizer's clips use), or the rig's own forward (rig_left: rigs whose root is
/// authored another way face where they walk; what inspection, rendering and viewing use).
enum class RigFacing { root_z, rig_left };

/// canonicalize() for a rig as a whole. Facing as `facing` says. Scale: from the rest pose as
/// canonicalize() has it, except for a rig whose zero pose is a degenerate bind pose
/// (degenerate_bind_pose: bones end to end along one axis, the extent of no pose the
/// character takes), whose scale comes from its stretched length (times
/// standing_extent_per_stretched_length: the size a standing rest pose's extent measures), the
/// same for every clip of the rig whatever the clip does (a mean or first pose is not: a
/// pecking chicken's differs from a walking one's by 15 %). Positions follow the scale.
/// `standing`, where given, receives the clip's standing_pose (it does not depend on the facing
/// or the scale), so that a caller reading the rig from it (part_slots, standing_anchor) does not
/// compute it again.
/// The root's rotation relative to its facing in the standing pose `sp`, canonical axes
/// (CanonicalFrame::root_standing): R_y(-facing) * R, R the standing root's rotation as the
/// canonical frame writes rotations (conjugated by the axis turn).
inline Mat3 root_standing_rotation(const CanonicalClip& c, const StandingPose& sp) {
  const Mat3 turn = c.frame.axis_turn();
  const Mat3 r = turn * sp.root_rotation * transpose(turn);
  return axis_rotation(1, -facing_yaw(r, c.frame.root_left)) * r;
}

inline CanonicalClip canonicalize_rig(const Skeleton& sk, const Motion& m, double fps = 20.0,
                                      RigFacing facing = RigFacing::rig_left, StandingPose* standing = nullptr) {
  CanonicalClip c = canonicalize(sk, m, fps);
  StandingPose sp = standing_pose(c);
  if (facing == RigFacing::rig_left) {
    const Vec3 left = rig_left(c, sp);
    if (!(left[0] == 1.0)) c = canonicalize(sk, m, fps, left);
  }
  const bool degenerate = degenerate_bind_pose(c, sp);
  c.frame.root_standing = root_standing_rotation(c, sp);
  if (standing) *standing = std::move(sp);
  if (!degenerate) return c;
  const double extent = standing_extent_per_stretched_length * stretched_length(sk);
  if (!(extent > 0) || !std::isfinite(extent)) return c;
  const double k = (1.0 / extent) / c.frame.scale;  // new scale over old
  c.frame.scale = 1.0 / extent;
  double* p = c.positions.data();
  for (index_t i = 0, n = c.positions.size(); i < n; ++i) p[i] *= k;
  return c;
}

/// The rig's standing pose `sp` (standing_pose(c)) in the clip's canonical frame, normalized
/// units (J, 3): the file's axes turned Y-up, the pose turned about +Y so that its root faces +Z
/// as the clip faces at frame 0 (facing_yaw with the clip's root_left), scaled by the clip's
/// scale, the root above the origin and the lowest joint on the floor. A property of the rig,
/// where frame 0 is one of the clip's: every clip of a rig that stands in its rest pose gives
/// the same, and a rig in a degenerate bind pose its mean pose. The tokenizer's pose anchor and
/// the metrics' body height (data::MotionClip::rest).
inline Tensor<double, dynamic_shape<2>> standing_anchor(const CanonicalClip& c, const StandingPose& sp) {
  const index_t J = c.skeleton.joint_count();
  const Mat3 turn = c.frame.axis_turn();
  const Mat3 rot = axis_rotation(1, -facing_yaw(turn * sp.root_rotation * transpose(turn), c.frame.root_left)) * turn;
  Tensor<double, dynamic_shape<2>> out({J, 3});
  double floor = 1e300;
  for (index_t j = 0; j < J; ++j) {
    const Vec3 q = rot * Vec3{sp.positions(j, 0), sp.positions(j, 1), sp.positions(j, 2)};
    for (int a = 0; a < 3; ++a) out(j, a) = q[static_cast<std::size_t>(a)];
    floor = std::min(floor, q[1]);
  }
  if (J == 0) return out;
  const Vec3 origin{out(0, 0), floor, out(0, 2)};
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) out(j, a) = (out(j, a) - origin[static_cast<std::size_t>(a)]) * c.frame.scale;
  return out;
}

}  // namespace samor
