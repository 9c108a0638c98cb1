// SPDX-License-Identifier: MIT
#pragma once
// Feet planted on the floor in decoded motion. The decoder predicts every joint's position and
// whether it touches the floor (feature 12), but not exactly consistently: a generated dog's
// body bobs more than its legs bend, so in its lowest frames the paws go under the floor, and a
// transferred foot marked in contact drifts along the floor instead of standing. Here, leg by
// leg, from the positions and the contact marks:
//
// - a leg is a limb (a part slot's chain below its top joint, as in limb_clearance.hpp; the
//   trunk never moves) whose lowest joint in the rig's standing pose is within `foot_reach` of
//   the pose's lowest point: its foot is that joint;
// - while the foot is marked in contact (a run of frames), it is held at one point on the floor:
//   the run's mean horizontal position, as high as it is in the rig's standing pose (a toe tip:
//   about 0). A run whose foot would move farther than
//   `max_move` to get there is left as it is (a doubtful mark); the holds fade in and out over
//   `blend_frames` either side (a binomial kernel smooths where a hold applies), so a step does not pop;
//   a foot of several toes (a joint between the leg's top and its foot with more than one child:
//   the chicken's ankle) is held as one piece, that joint and all below it in the pose of the
//   run's middle frame with the foot on the spot, the leg reaching that joint;
// - in every frame no joint of a leg stays under the floor, and the foot not under half its
//   standing height: the deepest is lifted onto it;
// - the leg reaches each target by FABRIK on the chain from its top joint to the joint moved
//   (bone lengths kept, the top joint fixed, the knee bending as it already bends); joints off
//   that chain (other toes, a heel) move rigidly with the chain's bone into the joint they hang
//   from, turned on by the least turn that follows the chain's bone out of it, so every joint's
//   children stay a rigid set.
//
// Bone lengths and the trunk stay exactly as they are, so IK from the result gives joint
// rotations of the rig again. A clip whose feet already stand still on the floor where marked,
// and never go under it, is left exactly as it was.
//
//   auto p = samor::positions_in_frame(sk, m, rig.frame);                 // (T, J, 3) normalized
//   auto r = samor::plant_contacts(p, sk.parents, rig.rest, rig.slots.hard, contact);  // contact (T, J)
//   DecodedMotion d;
//   d.positions = p;
//   if (r.frames_changed) m = samor::motion_from_positions(sk, rig.frame, d, {.use_rotations = false});

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/detail/binomial_kernel.hpp>
#include <samor/skeleton/detail/joint_ancestry.hpp>
#include <samor/skeleton/ik.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/skeleton/rotation.hpp>

namespace samor {

/// Options of plant_contacts (normalized units: the body's largest extent is 1).
struct ContactPlantingOptions {
  double contact_threshold = 0.5;  // a foot is in contact where its mark is above this
  double foot_reach = 0.1;         // a limb is a leg where its lowest standing joint is this close to the pose's lowest point
  double max_move = 0.06;          // a contact run whose foot would move farther than this is not held
  index_t blend_frames = 3;        // holds fade in and out over this many frames either side
  bool hold_in_place = true;       // hold a foot's horizontal position through a contact (false: only its height)
  int iterations = 24;             // FABRIK rounds a target (at most)
};

/// What plant_contacts did.
struct ContactPlantingReport {
  index_t legs = 0;            // limbs found to be legs
  index_t contacts = 0;        // contact runs held
  index_t frames_changed = 0;  // frames where some joint moved
  double largest_move = 0;     // the longest move of a joint (normalized units)
};

namespace detail {
// FABRIK: chain (n + 1 points, chain[0] fixed) with bone lengths `lengths` (n) reaching towards
// `goal`; straight towards it where it is out of reach.
inline void reach_with_chain(std::vector<Vec3>& chain, const std::vector<double>& lengths, const Vec3& goal, int iterations) {
  const std::size_t n = lengths.size();
  const Vec3 root = chain[0];
  auto along = [](const Vec3& from, const Vec3& towards, const Vec3& fallback, double length) {
    Vec3 d = towards - from;
    double l = norm(d);
    if (l < 1e-12) d = fallback, l = norm(d);
    return l < 1e-12 ? from : from + d * (length / l);
  };
  double total = 0;
  for (double l : lengths) total += l;
  if (norm(goal - root) >= total) {
    for (std::size_t i = 0; i < n; ++i) chain[i + 1] = along(chain[i], goal, chain[i + 1] - chain[i], lengths[i]);
    return;
  }
  for (int it = 0; it < iterations && norm(chain[n] - goal) > 1e-7; ++it) {
    chain[n] = goal;
    for (std::size_t i = n; i-- > 0;) chain[i] = along(chain[i + 1], chain[i], chain[i] - root, lengths[i]);
    chain[0] = root;
    for (std::size_t i = 0; i < n; ++i) chain[i + 1] = along(chain[i], chain[i + 1], goal - chain[i], lengths[i]);
  }
}
}  // namespace detail

/// positions (T, J, 3): a motion of one rig in its canonical frame (Y up, floor at y = 0,
/// normalized units; changed in place); parents per joint (-1: a root); standing (J, 3) the rig's
/// standing pose (MotionClip::rest); slots the joints' part slots (MotionClip::slots.hard);
/// contact (T, J) each joint's contact mark (the decoder's feature 12). Throws samor::shape_error
/// on mismatched shapes, samor::error on bad options.
template <class S>
ContactPlantingReport plant_contacts(Tensor<double, dynamic_shape<3>>& positions, const std::vector<int>& parents,
                                     const Tensor<S, dynamic_shape<2>>& standing, const std::vector<PartSlot>& slots,
                                     const Tensor<float, dynamic_shape<2>>& contact, const ContactPlantingOptions& opt = {}) {
  const index_t T = positions.extents()[0], J = positions.extents()[1];
  if (positions.extents()[2] != 3 || standing.extents()[0] != J || standing.extents()[1] != 3 ||
      static_cast<index_t>(slots.size()) != J || static_cast<index_t>(parents.size()) != J || contact.extents()[0] != T ||
      contact.extents()[1] != J)
    throw shape_error("samor::plant_contacts: positions " + shape_string(positions.extents()) + ", standing pose " +
                      shape_string(standing.extents()) + ", " + std::to_string(parents.size()) + " parents, " +
                      std::to_string(slots.size()) + " slots and contact " + shape_string(contact.extents()) +
                      " must be (T, J, 3), (J, 3), J, J and (T, J)");
  if (!(opt.foot_reach >= 0) || !(opt.max_move >= 0) || !std::isfinite(opt.foot_reach) || !std::isfinite(opt.max_move) ||
      opt.blend_frames < 0 || opt.iterations < 1)
    throw error("samor::plant_contacts: foot_reach and max_move must be finite and >= 0, blend_frames >= 0, iterations >= 1");
  ContactPlantingReport report;
  if (T < 1 || J < 1) return report;
  auto parent = [&](int j) { return parents[static_cast<std::size_t>(j)]; };
  auto slot = [&](int j) { return slots[static_cast<std::size_t>(j)]; };
  auto is_trunk = [&](int j) { return slot(j) == PartSlot::root || slot(j) == PartSlot::spine; };
  double standing_low = 1e300;
  for (index_t j = 0; j < J; ++j) standing_low = std::min(standing_low, static_cast<double>(standing(j, 1)));
  // The legs: a top joint (its parent of another slot, or the trunk) and the joints below it.
  struct Leg {
    int top = -1, foot = -1;
    int block = -1;            // the lowest joint between top and foot with several children (a
                               // chicken's ankle above its four toes), or -1
    double sole = 0;           // the foot's height on the floor
    std::vector<int> moving;   // strict descendants of top
    std::vector<int> in_block; // strict descendants of block
  };
  std::vector<int> children(static_cast<std::size_t>(J), 0);
  for (index_t j = 0; j < J; ++j)
    if (parent(static_cast<int>(j)) >= 0) ++children[static_cast<std::size_t>(parent(static_cast<int>(j)))];
  std::vector<Leg> legs;
  for (int x = 0; x < static_cast<int>(J); ++x) {
    if (is_trunk(x) || parent(x) < 0 || slot(parent(x)) == slot(x)) continue;
    Leg leg;
    leg.top = x;
    for (int j = 0; j < static_cast<int>(J); ++j)
      if (j != x && detail::is_self_or_ancestor(parents, x, j)) leg.moving.push_back(j);
    if (leg.moving.empty()) continue;
    for (int j : leg.moving)
      if (leg.foot < 0 || standing(j, 1) < standing(leg.foot, 1)) leg.foot = j;
    if (static_cast<double>(standing(leg.foot, 1)) - standing_low > opt.foot_reach) continue;
    // As high as it is when the rig stands: about 0 for a toe tip; a dog's hind foot joint, whose
    // paw below it is no joint, stays that high.
    leg.sole = std::max(0.0, static_cast<double>(standing(leg.foot, 1)));
    for (int j = parent(leg.foot); j != leg.top && leg.block < 0; j = parent(j))
      if (children[static_cast<std::size_t>(j)] > 1) leg.block = j;
    if (leg.block >= 0)
      for (int j : leg.moving)
        if (j != leg.block && detail::is_self_or_ancestor(parents, leg.block, j)) leg.in_block.push_back(j);
    legs.push_back(std::move(leg));
  }
  report.legs = static_cast<index_t>(legs.size());
  if (legs.empty()) return report;
  auto at = [&](index_t t, int j) { return Vec3{positions(t, j, 0), positions(t, j, 1), positions(t, j, 2)}; };
  auto set = [&](index_t t, int j, const Vec3& v) {
    for (int k = 0; k < 3; ++k) positions(t, j, k) = v[static_cast<std::size_t>(k)];
  };
  // Moves joint `e` of `leg` in frame t to `goal` with the chain from the leg's top down to it;
  // the leg's other joints follow the chain joint they hang from (its bones in and out).
  std::vector<Vec3> chain, before;
  std::vector<double> lengths;
  std::vector<int> path;
  auto reach = [&](index_t t, const Leg& leg, int e, const Vec3& goal) {
    path.clear();
    for (int j = e; j != leg.top; j = parent(j)) path.push_back(j);
    path.push_back(leg.top);
    std::reverse(path.begin(), path.end());  // top ... e
    const std::size_t n = path.size() - 1;
    chain.resize(n + 1);
    lengths.resize(n);
    for (std::size_t i = 0; i <= n; ++i) chain[i] = at(t, path[i]);
    for (std::size_t i = 0; i < n; ++i) lengths[i] = norm(chain[i + 1] - chain[i]);
    before = chain;
    detail::reach_with_chain(chain, lengths, goal, opt.iterations);
    // How the joints off the chain hanging from chain joint i turn about it: with the chain's
    // bone into i (a foot's other toes move with the shin), then by the least turn that puts the
    // chain's bone out of i where FABRIK put it. So each joint's children stay one rigid set
    // (IK with the rig's bone lengths gives them back exactly: with the shin's turn alone the
    // chicken's toes were refitted up to 0.05 away) and the foot turns no more than the chain needs.
    std::vector<Mat3> turns(n + 1);
    for (std::size_t i = 0; i <= n; ++i) {
      const Mat3 in = i == 0 ? detail::rotation_between(before[1] - before[0], chain[1] - chain[0])
                             : detail::rotation_between(before[i] - before[i - 1], chain[i] - chain[i - 1]);
      turns[i] = i < n ? detail::rotation_between(in * (before[i + 1] - before[i]), chain[i + 1] - chain[i]) * in : in;
    }
    for (int j : leg.moving) {
      if (std::find(path.begin(), path.end(), j) != path.end()) continue;
      int a = parent(j);  // the chain joint j hangs from
      while (std::find(path.begin(), path.end(), a) == path.end()) a = parent(a);
      const std::size_t i = static_cast<std::size_t>(std::find(path.begin(), path.end(), a) - path.begin());
      set(t, j, chain[i] + turns[i] * (at(t, j) - before[i]));
    }
    for (std::size_t i = 1; i <= n; ++i) set(t, path[i], chain[i]);
  };
  const Tensor<double, dynamic_shape<3>> as_given = positions;  // (T, J, 3)
  // Holds: per leg, where its foot stands in each frame of a held contact run and a weight, 1 in
  // those frames, smoothed over time (a binomial kernel of 2 blend_frames + 1 taps) so that a
  // hold fades in before the run and out after it, towards the nearest run's spot.
  const index_t R = opt.blend_frames;
  const std::vector<double> kernel = detail::binomial_kernel(R);
  std::vector<Vec3> spot_at(static_cast<std::size_t>(T));
  std::vector<index_t> shape_at(static_cast<std::size_t>(T));  // the frame whose foot shape a hold keeps
  std::vector<double> held(static_cast<std::size_t>(T));
  for (const Leg& leg : legs) {
    std::fill(held.begin(), held.end(), 0.0);
    bool any = false;
    const double sole = leg.sole;
    for (index_t a = 0; a < T;) {
      if (!(contact(a, leg.foot) > opt.contact_threshold)) {
        ++a;
        continue;
      }
      index_t b = a;  // the run a..b-1
      while (b < T && contact(b, leg.foot) > opt.contact_threshold) ++b;
      Vec3 spot{0, 0, 0};
      for (index_t t = a; t < b; ++t) spot = spot + at(t, leg.foot);
      spot = spot * (1.0 / static_cast<double>(b - a));
      spot[1] = sole;
      double farthest = 0;
      for (index_t t = a; t < b; ++t) {
        const Vec3 p = at(t, leg.foot);
        spot_at[static_cast<std::size_t>(t)] = opt.hold_in_place ? spot : Vec3{p[0], sole, p[2]};
        farthest = std::max(farthest, norm(spot_at[static_cast<std::size_t>(t)] - p));
      }
      if (farthest <= opt.max_move && farthest > 0) {
        for (index_t t = a; t < b; ++t) held[static_cast<std::size_t>(t)] = 1, shape_at[static_cast<std::size_t>(t)] = a + (b - a) / 2;
        ++report.contacts;
        any = true;
      }
      a = b;
    }
    if (!any) continue;
    for (index_t t = 0; t < T; ++t) {
      double w = 0;
      for (index_t k = -R; k <= R; ++k) {
        const index_t u = t + k;
        if (u >= 0 && u < T) w += held[static_cast<std::size_t>(u)] * kernel[static_cast<std::size_t>(k + R)];
      }
      if (w <= 0) continue;
      index_t from = t;  // the held frame whose spot applies: t, or fading, the nearest (the one before on a tie)
      for (index_t k = 1; k <= R && !(held[static_cast<std::size_t>(from)] > 0); ++k) {
        if (t - k >= 0 && held[static_cast<std::size_t>(t - k)] > 0) from = t - k;
        else if (t + k < T && held[static_cast<std::size_t>(t + k)] > 0) from = t + k;
      }
      const Vec3 goal = spot_at[static_cast<std::size_t>(from)];
      const double blend = std::min(w, 1.0);
      if (leg.block < 0 || !opt.hold_in_place) {
        const Vec3 p = at(t, leg.foot);
        reach(t, leg, leg.foot, p + (goal - p) * blend);
        continue;
      }
      // A foot of several toes stands as one piece: the block joint and everything below it are
      // held in the pose they have in the run's middle frame, the foot joint on the spot (holding
      // one toe tip let the other toes swing about it on the floor), and the leg reaches the
      // block joint. Fading, the piece turns part of the way (slerp) and moves part of the way.
      const index_t shape = shape_at[static_cast<std::size_t>(from)];
      auto given = [&](index_t u, int j) { return Vec3{as_given(u, j, 0), as_given(u, j, 1), as_given(u, j, 2)}; };
      const Vec3 block_now = at(t, leg.block), block_held = goal + (given(shape, leg.block) - given(shape, leg.foot));
      std::vector<Vec3> now, then;  // the piece's joints from its block joint: in frame t, held
      for (int j : leg.in_block) {
        now.push_back(at(t, j) - block_now);
        then.push_back(given(shape, j) - given(shape, leg.block));
      }
      const Mat3 turn = quat_to_matrix(slerp(Quat{1, 0, 0, 0}, matrix_to_quat(detail::best_rotation(now, then)), blend));
      reach(t, leg, leg.block, block_now + (block_held - block_now) * blend);
      const Vec3 block_at = at(t, leg.block);
      for (std::size_t i = 0; i < leg.in_block.size(); ++i) set(t, leg.in_block[i], block_at + turn * now[i]);
    }
  }
  // No joint of a leg under the floor, and the foot not under half its sole height (a foot joint
  // above a paw or toes that are no joints tips lower than it stands: the real dog's hind feet,
  // standing at 0.053, go down to 0.031): the deepest lifted onto it, until none is (at most 8
  // rounds).
  for (index_t t = 0; t < T; ++t)
    for (const Leg& leg : legs)
      for (int round = 0; round < 8; ++round) {
        int low = -1;
        double deepest = 1e-9, floor_of_low = 0;
        for (int j : leg.moving) {
          const double f = j == leg.foot ? 0.5 * leg.sole : 0.0;
          if (f - positions(t, j, 1) > deepest) low = j, deepest = f - positions(t, j, 1), floor_of_low = f;
        }
        if (low < 0) break;
        Vec3 goal = at(t, low);
        goal[1] = floor_of_low;
        reach(t, leg, low, goal);
      }
  for (index_t t = 0; t < T; ++t) {
    double moved = 0;
    for (index_t j = 0; j < J; ++j) {
      double d2 = 0;
      for (int k = 0; k < 3; ++k) {
        const double d = positions(t, j, k) - as_given(t, j, k);
        d2 += d * d;
      }
      moved = std::max(moved, std::sqrt(d2));
    }
    if (moved > 0) ++report.frames_changed;
    report.largest_move = std::max(report.largest_move, moved);
  }
  return report;
}

/// plant_contacts with no contact marked: only the lifts (no joint of a leg under the floor, no
/// foot under half its standing height). For after something else moved the legs.
template <class S>
ContactPlantingReport lift_legs_onto_floor(Tensor<double, dynamic_shape<3>>& positions, const std::vector<int>& parents,
                                           const Tensor<S, dynamic_shape<2>>& standing, const std::vector<PartSlot>& slots,
                                           const ContactPlantingOptions& opt = {}) {
  Tensor<float, dynamic_shape<2>> none({positions.extents()[0], positions.extents()[1]});  // (T, J), zeros
  return plant_contacts(positions, parents, standing, slots, none, opt);
}

}  // namespace samor
