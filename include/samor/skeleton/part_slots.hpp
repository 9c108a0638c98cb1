// SPDX-License-Identifier: MIT
// The 8 functional part slots of DESIGN.md for every joint, from the rest pose and
// the tree alone (no names): root, spine, head, tail, front-left, front-right,
// hind-left, hind-right. Soft labels (J, 8) feed the attention-supervision loss.
//
// The method:
// 1. Rest pose in its body frame (rest_frame.hpp: up, left from the plane that mirrors
//    same-shaped limbs, forward from toes, limbs and head; x = left, y = up, z = forward),
//    scaled to extent 1. A clip whose own rest pose does not stand uses its mean pose;
//    one whose every pose folds onto a few points (MakeHuman's zeroed position channels)
//    uses the OFFSETs.
// 2. The head end is the deepest joint outside mirrored limbs beyond the torso joint
//    that carries the largest of them (rest_frame.hpp); a tail tip the deepest other
//    unpaired joint clearly behind the root. Whatever hangs below the head end (eyes,
//    jaw) is head.
// 3. The torso path runs from the root to the head tip, the tail path to the tail tip.
//    Every other subtree hanging off the torso is a limb when it is one of a mirrored
//    pair or lies off the mid-plane (side from the sign of x of its first joint off the
//    mid-plane), or belongs to its attachment joint's slot when it stays central (a jaw,
//    face bones). Off the tail only what reaches the floor is a limb (feathers, fins are
//    tail); what reaches less than a quarter as far as the longest limb (face bones in
//    mirrored pairs, chelicerae) belongs to its attachment too.
// 4. Limbs of one side are ranked by where they attach (forward + up, then where their
//    first joint sits): the upper half are front limbs, the lower half hind limbs, a
//    middle one of an odd count is half of each. A single limb per side is hind when it
//    hangs below a low attachment (legs), front otherwise (arms, wings).
// 5. On the torso path, joints after the last front-limb attachment are head (neck and
//    head); the others spine; with no limbs, the forward 30% of the path is head.
// 6. Then the names (slot_names.hpp), where they speak clearly: a joint named for the head
//    (neck, head, ears, brows, jaw, nose...) and everything below it that no limb word
//    names is head, a tail-named chain is tail, and a limb joint takes its side from its
//    name (or its limb's) and front / hind from arm or leg words (an unqualified leg is hind
//    on rigs whose names also have arms or wings; else geometry ranks it). Geometry decides
//    every joint whose names are silent; `geometric` keeps what it said alone, `by_name`
//    marks the joints whose name decided. Names are the same for every clip of a rig, so
//    the slots of a named rig do not depend on the pose a clip starts in.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include <samor/core/tensor.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/rest_frame.hpp>
#include <samor/skeleton/skeleton.hpp>
#include <samor/skeleton/slot_names.hpp>

namespace samor {

/// The functional part slots.
enum class PartSlot : int { root = 0, spine, head, tail, front_left, front_right, hind_left, hind_right };
inline constexpr int part_slot_count = 8;

inline const char* part_slot_name(PartSlot s) {
  static const char* names[] = {"root",       "spine",       "head",      "tail",
                                "front_left", "front_right", "hind_left", "hind_right"};
  return names[static_cast<int>(s)];
}
/// Parses "hind_left" etc.; throws samor::error on an unknown name.
inline PartSlot part_slot_from_name(const std::string& n) {
  for (int i = 0; i < part_slot_count; ++i)
    if (n == part_slot_name(static_cast<PartSlot>(i))) return static_cast<PartSlot>(i);
  throw error("samor: unknown part slot '" + n + "' (expected root, spine, head, tail, front_left, front_right, "
              "hind_left or hind_right)");
}

/// Soft slot labels of a skeleton's joints.
struct PartSlots {
  Tensor<float, dynamic_shape<2>> labels;  // (J, 8), rows sum to 1
  std::vector<PartSlot> hard;              // argmax per joint
  std::vector<PartSlot> geometric;         // per joint: what the tree and the pose alone say
  std::vector<bool> by_name;               // per joint: its name (or its chain's) decided the slot
  /// True where the name decided a slot other than the one geometry found.
  bool names_disagree(index_t j) const {
    const auto k = static_cast<std::size_t>(j);
    return k < by_name.size() && by_name[k] && hard[k] != geometric[k];
  }
  /// True when some joint has weight in slot s (slots a rig lacks get no target).
  bool present(PartSlot s) const {
    for (index_t j = 0; j < labels.extents()[0]; ++j)
      if (labels(j, static_cast<int>(s)) > 0) return true;
    return false;
  }
};

namespace detail {
// The root chain: joint 0, and while a joint of it has one child sitting where it does, that
// child (a static root above the real one, as some exporters write "joint_Root" -> "Hips").
// All of it is the root slot; the last joint is the body's real root.
inline std::vector<int> root_chain(const Skeleton& sk) {
  std::vector<int> chain;
  if (sk.joint_count() == 0) return chain;
  double longest = 0;
  for (const auto& o : sk.offsets) longest = std::max(longest, norm(o));
  chain.push_back(0);
  for (;;) {
    int only = -1, count = 0;
    for (index_t c = chain.back() + 1; c < sk.joint_count(); ++c)
      if (sk.parents[static_cast<std::size_t>(c)] == chain.back()) {
        only = static_cast<int>(c);
        ++count;
      }
    if (count != 1 || norm(sk.offsets[static_cast<std::size_t>(only)]) > 1e-3 * longest) return chain;
    chain.push_back(only);
  }
}

// Sets the joints of the root chain to the root slot.
inline void mark_root_chain(const Skeleton& sk, PartSlots& s) {
  for (int j : root_chain(sk)) {
    for (int k = 0; k < part_slot_count; ++k) s.labels(j, k) = k == static_cast<int>(PartSlot::root) ? 1.f : 0.f;
    s.hard[static_cast<std::size_t>(j)] = PartSlot::root;
  }
}
}  // namespace detail

/// Part slots from the tree and a pose of the skeleton alone (steps 1-5 of the header, no
/// names): joint positions (J, 3) in file coordinates. Use the rest pose (part_slots(sk)) when
/// the rig has a natural one, or a pose of its motion (standing_pose): some rigs are authored in a degenerate bind pose (every bone
/// along one axis), where only their motion shows the body.
/// up_axis: 1 (Y) or 2 (Z) when known (CanonicalFrame::up_axis of a clip), 0 to detect.
/// forward_hint: see rest_frame.
inline PartSlots geometric_part_slots(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest0, int up_axis = 0,
                                      const std::vector<Vec3>& end_tips = {}, const std::optional<Vec3>& forward_hint = {}) {
  sk.validate();
  const index_t J = sk.joint_count();
  // A static root above the real one sits wherever the exporter left it: it takes the real
  // root's place, so that it changes neither the body axes nor the extent nor the floor.
  const auto chain = detail::root_chain(sk);
  Tensor<double, dynamic_shape<2>> pose = rest0;  // (J, 3)
  for (int j : chain)
    for (int a = 0; a < 3; ++a) pose(j, a) = rest0(chain.back(), a);
  const RestFrame body = rest_frame(sk, pose, up_axis, end_tips, forward_hint);
  std::vector<Vec3> p(static_cast<std::size_t>(J));
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  for (index_t j = 0; j < J; ++j) {
    p[static_cast<std::size_t>(j)] = body.to_body(Vec3{pose(j, 0), pose(j, 1), pose(j, 2)});
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], p[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)]);
      hi[a] = std::max(hi[a], p[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)]);
    }
  }
  const double extent = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-12});
  const Vec3 root = p[0];
  for (auto& q : p) q = (q - root) * (1.0 / extent);  // root at the origin, extent 1
  auto x = [&](index_t j) { return p[static_cast<std::size_t>(j)][0]; };
  auto score = [&](index_t j) { return p[static_cast<std::size_t>(j)][2] + p[static_cast<std::size_t>(j)][1]; };
  const double central_eps = 0.03;
  double floor_y = 1e300;
  for (const auto& q : p) floor_y = std::min(floor_y, q[1]);

  std::vector<std::vector<int>> kids(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0) kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  auto path_to = [&](int leaf) {
    std::vector<int> path;
    for (int j = leaf; j >= 0; j = sk.parents[static_cast<std::size_t>(j)]) path.push_back(j);
    std::reverse(path.begin(), path.end());
    return path;
  };
  // The head tip ends the longest chain outside the mirrored limbs; a tail tip is
  // another such leaf behind the root, off the head's path.
  const int head_leaf = body.head_leaf >= 0 && path_to(body.head_leaf).front() == 0 ? body.head_leaf : -1;
  int tail_leaf = -1;
  {
    std::vector<bool> on_head(static_cast<std::size_t>(J), false);
    if (head_leaf >= 0)
      for (int j : path_to(head_leaf)) on_head[static_cast<std::size_t>(j)] = true;
    for (index_t jj = 0; jj < J; ++jj) {
      const int l = static_cast<int>(jj);
      if (on_head[static_cast<std::size_t>(l)] || body.in_pair[static_cast<std::size_t>(l)] || path_to(l).front() != 0)
        continue;
      // Away from the head (behind the root, or curled up but pointing away from the head
      // end) and not far to a side (tails wag, so the side test is loose).
      const Vec3 hd = head_leaf >= 0 ? p[static_cast<std::size_t>(head_leaf)] : Vec3{0, 0, 1};
      const bool behind = p[static_cast<std::size_t>(l)][2] < -0.1 || dot(p[static_cast<std::size_t>(l)], hd) < 0;
      if (!behind || std::abs(x(l)) > 0.3 || norm(p[static_cast<std::size_t>(l)]) < 0.05) continue;
      // Branching off the head's path close to the root (within two joints).
      const auto path = path_to(l);
      std::size_t shared = 0;
      while (shared < path.size() && on_head[static_cast<std::size_t>(path[shared])]) ++shared;
      if (shared > 3) continue;
      if (tail_leaf < 0 || sk.depth(l) > sk.depth(tail_leaf)) tail_leaf = l;
    }
  }
  std::vector<int> torso = head_leaf >= 0 ? path_to(head_leaf) : std::vector<int>{0};
  std::vector<int> tail_path = tail_leaf >= 0 ? path_to(tail_leaf) : std::vector<int>{};
  std::vector<int> on_path(static_cast<std::size_t>(J), 0);  // 1 torso, 2 tail
  for (int j : torso) on_path[static_cast<std::size_t>(j)] = 1;
  for (int j : tail_path)
    if (!on_path[static_cast<std::size_t>(j)]) on_path[static_cast<std::size_t>(j)] = 2;

  // Subtrees hanging off the paths.
  struct Limb {
    int start, attach;
    double cx, score, reach;  // side, rank, farthest joint from the attachment
    bool down;
  };
  std::vector<Limb> limbs;
  auto subtree = [&](int s) {
    std::vector<int> out{s};
    for (std::size_t i = 0; i < out.size(); ++i)
      for (int c : kids[static_cast<std::size_t>(out[i])]) out.push_back(c);
    return out;
  };
  auto torso_index = [&](int j) {
    const auto it = std::find(torso.begin(), torso.end(), j);
    return it == torso.end() ? -1 : static_cast<int>(it - torso.begin());
  };
  int last_pair_attach = static_cast<int>(torso.size());  // torso index; none: nothing is neck
  for (std::size_t k = 0; k < torso.size(); ++k)
    for (int c : kids[static_cast<std::size_t>(torso[k])])
      if (body.in_pair[static_cast<std::size_t>(c)])
        last_pair_attach = last_pair_attach == static_cast<int>(torso.size()) ? static_cast<int>(k)
                                                                              : std::max(last_pair_attach, static_cast<int>(k));
  // Joints that carry limbs: the paths, and central unpaired subtrees hanging off them
  // (a separate pelvis under the root that holds the legs), added as they are found.
  std::vector<bool> trunk(static_cast<std::size_t>(J), false);
  for (index_t j = 0; j < J; ++j) trunk[static_cast<std::size_t>(j)] = on_path[static_cast<std::size_t>(j)] != 0;
  for (index_t j = 0; j < J; ++j) {
    if (!trunk[static_cast<std::size_t>(j)]) continue;
    for (int c : kids[static_cast<std::size_t>(j)]) {
      if (on_path[static_cast<std::size_t>(c)]) continue;
      const auto st = subtree(c);
      double cx = 0, miny = 1e300, reach = 0;
      for (int k : st) {
        cx += x(k);
        miny = std::min(miny, p[static_cast<std::size_t>(k)][1]);
        reach = std::max(reach, norm(p[static_cast<std::size_t>(k)] - p[static_cast<std::size_t>(j)]));
      }
      cx /= static_cast<double>(st.size());
      const bool at_head_end = !torso.empty() && static_cast<int>(j) == torso.back() && head_leaf >= 0;
      // Beyond the last mirrored limb on the torso (the neck and head), an unpaired
      // subtree is part of the head however it turns (a chicken's beak bone).
      const bool on_neck = on_path[static_cast<std::size_t>(j)] == 1 && torso_index(static_cast<int>(j)) > last_pair_attach &&
                           !body.in_pair[static_cast<std::size_t>(c)];
      // Off the tail, only what stands on the floor is a limb (hind legs of a rig rooted
      // in its spine); tail feathers and fins are tail.
      const bool tail_part = on_path[static_cast<std::size_t>(j)] == 2 && miny > floor_y + 0.1;
      // Central subtrees (the head end, the neck, tail parts, a central pelvis) are no limbs:
      // they take the slot of where they attach, later, from their parent.
      if (at_head_end || on_neck || tail_part) continue;
      if (!body.in_pair[static_cast<std::size_t>(c)] && std::abs(cx) < central_eps) {
        trunk[static_cast<std::size_t>(c)] = true;  // children come later in parent order
        continue;
      }
      const double attach_y = p[static_cast<std::size_t>(j)][1];
      // The side from where the limb leaves the mid-plane (its first joint clearly to one
      // side): a centroid would follow the gait's swing, and a clavicle that starts on
      // the mid-plane (pybvh's shoulders sit 0.02 units across it) says nothing.
      double side_x = cx;
      for (int k : st)
        if (std::abs(x(k)) > central_eps) {
          side_x = x(k);
          break;
        }
      // Ranked by where the limb leaves the torso: its attachment, then its first joint
      // (a spider's legs all leave one joint).
      limbs.push_back(
          {c, static_cast<int>(j), side_x, score(j) + 0.5 * score(c), reach, miny < attach_y - 0.15 && attach_y <= 0.05});
    }
  }
  // A limb reaches away from the body: what reaches less than a quarter as far as the
  // longest limb (a face's bones, which MakeHuman gives in mirrored pairs; a chelicera; a
  // head's end bone turned aside) belongs to where it attaches.
  double longest = 0;
  for (const Limb& l : limbs) longest = std::max(longest, l.reach);
  std::erase_if(limbs, [&](const Limb& l) { return l.reach < 0.25 * longest; });
  // Two same-shaped limbs leaving one joint, and only two, are a left and a right one (a
  // spider's eight legs leaving one joint are not: four of them share each side).
  auto paired_at = [&](int attach) {
    int n = 0;
    for (const Limb& l : limbs) n += l.attach == attach && body.in_pair[static_cast<std::size_t>(l.start)];
    return n;
  };
  for (std::size_t a = 0; a < limbs.size(); ++a)
    for (std::size_t b = a + 1; b < limbs.size(); ++b) {
      if (limbs[a].attach != limbs[b].attach || paired_at(limbs[a].attach) != 2) continue;
      if (!body.in_pair[static_cast<std::size_t>(limbs[a].start)] || !body.in_pair[static_cast<std::size_t>(limbs[b].start)])
        continue;
      if ((limbs[a].cx > 0) != (limbs[b].cx > 0)) continue;
      Limb& lower = limbs[a].cx < limbs[b].cx ? limbs[a] : limbs[b];
      lower.cx = -std::abs(lower.cx) - 1e-9;
      Limb& upper = limbs[a].cx < limbs[b].cx ? limbs[b] : limbs[a];
      upper.cx = std::abs(upper.cx) + 1e-9;
    }
  // Front / hind per side.
  std::vector<std::array<double, part_slot_count>> lab(static_cast<std::size_t>(J));
  for (auto& r : lab) r.fill(0.0);
  std::vector<double> front_weight(limbs.size(), 0.0);
  for (int side = 0; side < 2; ++side) {  // 0: left (+x), 1: right
    std::vector<std::size_t> ids;
    for (std::size_t i = 0; i < limbs.size(); ++i)
      if ((limbs[i].cx > 0) == (side == 0)) ids.push_back(i);
    std::sort(ids.begin(), ids.end(), [&](std::size_t a, std::size_t b) { return limbs[a].score > limbs[b].score; });
    const std::size_t n = ids.size();
    if (n == 1) {
      front_weight[ids[0]] = limbs[ids[0]].down ? 0.0 : 1.0;
    } else {
      for (std::size_t r = 0; r < n; ++r) {
        if (n % 2 == 1 && r == n / 2) front_weight[ids[r]] = 0.5;
        else front_weight[ids[r]] = r < n / 2 ? 1.0 : 0.0;
      }
    }
  }
  // The last torso joint where a front limb attaches.
  int last_front_attach = -1;
  for (std::size_t i = 0; i < limbs.size(); ++i)
    if (front_weight[i] > 0) {
      const auto it = std::find(torso.begin(), torso.end(), limbs[i].attach);
      if (it != torso.end()) last_front_attach = std::max(last_front_attach, static_cast<int>(it - torso.begin()));
    }
  // Torso path: root, spine, head.
  lab[0][static_cast<int>(PartSlot::root)] = 1.0;
  const std::size_t L = torso.size();
  for (std::size_t k = 1; k < L; ++k) {
    bool head;
    if (last_front_attach >= 0) head = static_cast<int>(k) > last_front_attach;
    else head = static_cast<double>(k) >= 0.7 * static_cast<double>(L - 1) && L > 2;
    lab[static_cast<std::size_t>(torso[k])][static_cast<int>(head ? PartSlot::head : PartSlot::spine)] = 1.0;
  }
  for (int j : tail_path)
    if (on_path[static_cast<std::size_t>(j)] == 2) lab[static_cast<std::size_t>(j)][static_cast<int>(PartSlot::tail)] = 1.0;
  // Limbs.
  for (std::size_t i = 0; i < limbs.size(); ++i) {
    const bool left = limbs[i].cx > 0;
    const PartSlot f = left ? PartSlot::front_left : PartSlot::front_right;
    const PartSlot h = left ? PartSlot::hind_left : PartSlot::hind_right;
    for (int k : subtree(limbs[i].start)) {
      lab[static_cast<std::size_t>(k)][static_cast<int>(f)] = front_weight[i];
      lab[static_cast<std::size_t>(k)][static_cast<int>(h)] = 1.0 - front_weight[i];
    }
  }
  // Central subtrees, other trees and anything left: inherit from the parent (parents
  // come first, so one pass suffices).
  for (index_t j = 1; j < J; ++j) {
    double s = 0;
    for (double v : lab[static_cast<std::size_t>(j)]) s += v;
    if (s > 0) continue;
    const int par = sk.parents[static_cast<std::size_t>(j)];
    if (par >= 0) lab[static_cast<std::size_t>(j)] = lab[static_cast<std::size_t>(par)];
    else lab[static_cast<std::size_t>(j)][static_cast<int>(PartSlot::root)] = 1.0;
  }
  PartSlots out;
  out.labels = Tensor<float, dynamic_shape<2>>({J, part_slot_count});
  out.hard.resize(static_cast<std::size_t>(J));
  for (index_t j = 0; j < J; ++j) {
    int best = 0;
    for (int s = 0; s < part_slot_count; ++s) {
      out.labels(j, s) = static_cast<float>(lab[static_cast<std::size_t>(j)][static_cast<std::size_t>(s)]);
      if (lab[static_cast<std::size_t>(j)][static_cast<std::size_t>(s)] > lab[static_cast<std::size_t>(j)][static_cast<std::size_t>(best)]) best = s;
    }
    out.hard[static_cast<std::size_t>(j)] = static_cast<PartSlot>(best);
  }
  detail::mark_root_chain(sk, out);
  out.geometric = out.hard;
  out.by_name.assign(static_cast<std::size_t>(J), false);
  return out;
}

/// Step 6 of the header: lets the joint names decide where they speak clearly. `s` comes
/// from geometric_part_slots of the same skeleton.
inline PartSlots apply_slot_names(const Skeleton& sk, PartSlots s) {
  const index_t J = sk.joint_count();
  const auto n = static_cast<std::size_t>(J);
  std::vector<NameSlotHint> own(n), eff(n);
  for (std::size_t j = 0; j < n; ++j) own[j] = name_slot_hint(normalize_joint_name(sk.names[j]));
  // Effective hints, parents first: a joint the name says nothing about inherits its parent's
  // part kind (fingers below a hand, what hangs below a head, tail tips) and side; root and
  // spine words describe that joint alone.
  for (std::size_t j = 0; j < n; ++j) {
    eff[j] = own[j];
    const int par = sk.parents[j];
    if (par < 0) continue;
    const NameSlotHint& up = eff[static_cast<std::size_t>(par)];
    const bool inheritable = up.kind != NameKind::none && up.kind != NameKind::root && up.kind != NameKind::spine;
    if (eff[j].kind == NameKind::none && inheritable) eff[j].kind = up.kind;
    // The front of a foot (a human's RightFoot -> RightForeFoot) stays on its leg.
    if (eff[j].fore_foot && (up.kind == NameKind::leg || up.kind == NameKind::hind)) eff[j].kind = up.kind;
    if (eff[j].side == NameSide::none && eff[j].kind == up.kind && inheritable) eff[j].side = up.side;
  }
  // Named limb chains per side (a chain starts where a joint's kind differs from its
  // parent's): front ones, and legs or hind ones. A side with one leg beside named arms or
  // wings (a biped, a bird, a 3ds Max quadruped) has that leg behind; where a side has several
  // legs (a crab's beside its claws, a spider's) geometry ranks them.
  std::array<int, 2> front_chains{}, leg_chains{};  // [left, right]
  for (std::size_t j = 0; j < n; ++j) {
    const NameSlotHint& h = eff[j];
    if (h.side == NameSide::none) continue;
    const int par = sk.parents[j];
    const bool starts = par < 0 || eff[static_cast<std::size_t>(par)].kind != h.kind;
    const std::size_t side = h.side == NameSide::left ? 0 : 1;
    if (starts && h.kind == NameKind::front) ++front_chains[side];
    if (starts && (h.kind == NameKind::leg || h.kind == NameKind::hind)) ++leg_chains[side];
  }
  auto limb_slot = [](bool front, bool left) {
    return front ? (left ? PartSlot::front_left : PartSlot::front_right) : (left ? PartSlot::hind_left : PartSlot::hind_right);
  };
  auto is_limb = [](PartSlot p) { return static_cast<int>(p) >= static_cast<int>(PartSlot::front_left); };
  for (std::size_t j = 0; j < n; ++j) {
    const NameSlotHint& h = eff[j];
    const PartSlot geo = s.geometric[j];
    const auto row = static_cast<index_t>(j);
    std::array<double, part_slot_count> lab{};
    for (int k = 0; k < part_slot_count; ++k) lab[static_cast<std::size_t>(k)] = s.labels(row, k);
    bool decided = true;
    const bool left = h.side == NameSide::left;
    switch (h.kind) {
      case NameKind::head: lab = {}; lab[static_cast<int>(PartSlot::head)] = 1; break;
      case NameKind::tail: lab = {}; lab[static_cast<int>(PartSlot::tail)] = 1; break;
      case NameKind::root:
      case NameKind::spine:
        lab = {};
        lab[static_cast<int>(h.kind == NameKind::root ? PartSlot::root : PartSlot::spine)] = 1;
        break;
      case NameKind::front:
      case NameKind::hind:
      case NameKind::leg: {
        const std::size_t side = h.side == NameSide::left ? 0 : 1;
        const bool known_end = h.kind != NameKind::leg ||
                               (h.side != NameSide::none && front_chains[side] > 0 && leg_chains[side] == 1);
        if (h.side != NameSide::none && known_end) {
          lab = {};
          lab[static_cast<int>(limb_slot(h.kind == NameKind::front, left))] = 1;
        } else if (h.side != NameSide::none && is_limb(geo)) {
          // The side from the name, front / hind as geometry weighed them.
          const double front_w = lab[static_cast<int>(PartSlot::front_left)] + lab[static_cast<int>(PartSlot::front_right)];
          lab = {};
          lab[static_cast<int>(limb_slot(true, left))] = front_w;
          lab[static_cast<int>(limb_slot(false, left))] = 1 - front_w;
        } else if (h.side != NameSide::none) {
          lab = {};  // a named leg geometry did not find as a limb: a hind one
          lab[static_cast<int>(limb_slot(false, left))] = 1;
        } else if (known_end && is_limb(geo)) {
          // Front / hind from the name, the side from geometry.
          const bool geo_left = geo == PartSlot::front_left || geo == PartSlot::hind_left;
          lab = {};
          lab[static_cast<int>(limb_slot(h.kind == NameKind::front, geo_left))] = 1;
        } else {
          decided = false;
        }
        break;
      }
      case NameKind::none: decided = false; break;
    }
    if (!decided) continue;
    int best = 0;
    for (int k = 0; k < part_slot_count; ++k) {
      s.labels(row, k) = static_cast<float>(lab[static_cast<std::size_t>(k)]);
      if (lab[static_cast<std::size_t>(k)] > lab[static_cast<std::size_t>(best)]) best = k;
    }
    s.hard[j] = static_cast<PartSlot>(best);
    s.by_name[j] = true;
  }
  // The root chain stays the root, whatever it is called: the slot the tokenizer's root
  // features belong to.
  for (int j : detail::root_chain(sk)) s.by_name[static_cast<std::size_t>(j)] = false;
  detail::mark_root_chain(sk, s);
  return s;
}

/// Part slots from the tree, a pose of the skeleton (joint positions (J, 3) in file
/// coordinates, see geometric_part_slots) and the joint names.
inline PartSlots part_slots(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest0, int up_axis = 0,
                            const std::vector<Vec3>& end_tips = {}, const std::optional<Vec3>& forward_hint = {}) {
  return apply_slot_names(sk, geometric_part_slots(sk, rest0, up_axis, end_tips, forward_hint));
}


/// Part slots from the rest pose given by the offsets.
inline PartSlots part_slots(const Skeleton& sk) {
  const auto rest = rest_positions(sk);
  return part_slots(sk, rest, 0, detail::unrotated_end_tips(sk, rest));
}

/// Part slots of a clip: geometry on the rig's standing pose (standing_pose(): its rest
/// pose where that stands the way the clip does, stood up by the root where it lies on its
/// side, else the motion's mean pose), with the up axis the
/// canonical frame found from the whole motion, then the names.
/// Where the rest pose does not say where the front is (a T-pose with its feet straight below
/// the ankles and nothing ahead of the head), the way the clip travels decides (travel_forward).
/// `sp`: the clip's standing_pose(c), where the caller has it already (canonicalize_rig).
inline PartSlots part_slots(const CanonicalClip& c, const StandingPose& sp) {
  if (sp.source == StandingPose::offsets) return part_slots(c.skeleton);
  std::optional<Vec3> hint;
  if ((sp.source == StandingPose::rest || sp.source == StandingPose::rest_stood_up) &&
      rest_frame(c.skeleton, sp.positions, c.frame.up_axis, sp.end_tips).forward_cue < forward_cue_clear)
    hint = travel_forward(c, sp.root_rotation);
  return part_slots(c.skeleton, sp.positions, c.frame.up_axis, sp.end_tips, hint);
}
inline PartSlots part_slots(const CanonicalClip& c) { return part_slots(c, standing_pose(c)); }

}  // namespace samor
