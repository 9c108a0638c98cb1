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

}  // namespace samor
