// SPDX-License-Identifier: MIT
#pragma once
// Limbs kept apart in decoded motion. A transfer reproduces its source's paths on a body of other
// proportions: a human's feet that pass close to each other become a chicken's feet whose wide
// toes go through each other, an arm swung close to a thin chest goes through a broad one. Here
// every pair of bones that stands apart (skeleton/bone_pairs.hpp's bones_apart: apart in the
// rig's standing pose, sharing no joint) and comes closer than `clearance` in a frame is pushed
// back to it by turning the limbs the two bones are on, each about its own root joint:
//
// - the limb of a bone is its part slot's chain (part_slots.hpp): from the bone up to the last
//   joint of the same slot, never up to the joint where the two bones' branches meet; a thigh for
//   a foot against the other foot, a clavicle for a hand against the other hand or a leg, the
//   first joint below the hand for two fingers of one hand;
// - the trunk (root and spine slots) never turns: a limb gives way to the body, and a bone that is
//   its limb's root joint's own bone turns nothing either; the other limb then takes the whole push;
// - turning a limb about its root joint is a rigid turn of all of it: bone lengths, the limb's own
//   pose and the trunk stay as they are, and the result is again joint rotations of the rig (IK from
//   these positions gives them exactly);
// - of two limbs, the faster in the motion as given takes more of the push (a swinging leg gives
//   way, a planted foot stays), in proportion to the joints' speeds;
// - two bones that have crossed over (one clearly on the far side of the other from where its
//   limb's root is: the legs scissor) are pushed back across, not further apart the wrong way.
//
// The push grows as bones come closer than `clearance` and is nothing at it or beyond; pairs are
// mended in turn, then again (`passes`), as one push can bring another pair close. Frame by frame
// the pushes jitter, so the displacements are then smoothed over 2 smooth_frames + 1 frames and
// each frame mended once more. A clip where no pair comes close is left exactly as it was, and so
// is every frame more than smooth_frames from one where a pair did.
//
//   auto p = samor::positions_in_frame(sk, m, rig.frame);            // (T, J, 3) normalized
//   auto r = samor::keep_limbs_apart(p, sk.parents, rig.rest, rig.slots.hard);
//   DecodedMotion d;
//   d.positions = p;
//   if (r.frames_changed) m = samor::motion_from_positions(sk, rig.frame, d, {.use_rotations = false});

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/bone_pairs.hpp>
#include <samor/skeleton/detail/binomial_kernel.hpp>
#include <samor/skeleton/detail/joint_ancestry.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/skeleton/rotation.hpp>

namespace samor {

/// Options of keep_limbs_apart (normalized units: the body's largest extent is 1).
struct LimbClearanceOptions {
  double clearance = 0.03;  // least distance kept between two bones that stand apart (0.02 is where
                            // eval::limb_crossings counts a crossing: this keeps a margin above it)
  double apart = 0.06;      // bones at least this far apart in the standing pose are kept apart
                            // (eval::limb_crossings' default pairs)
  index_t smooth_frames = 2;  // the pushes are smoothed over this many frames either side (0: frame by frame)
  int passes = 8;           // rounds over the pairs a frame (at most; it stops when none is close)
};

/// What keep_limbs_apart did.
struct LimbClearanceReport {
  index_t pairs = 0;           // bone pairs kept apart
  index_t frames_changed = 0;  // frames where some limb turned
  double largest_push = 0;     // the longest push of a pair (normalized units; up to twice the
                               // clearance where crossed bones go back across)
};

namespace detail {
// A pair's two limbs: the joint each turns about (-1: that side stays) and the joints that turn.
struct LimbPairSides {
  int a = -1, b = -1;          // the bones (child joints)
  int pivot_a = -1, pivot_b = -1;
  std::vector<int> moving_a, moving_b;  // strict descendants of each pivot
};

inline bool is_trunk(PartSlot s) { return s == PartSlot::root || s == PartSlot::spine; }
}  // namespace detail

/// positions (T, J, 3): a motion of one rig in its canonical frame (normalized units, changed in
/// place); parents per joint (-1: a root); standing (J, 3) the rig's standing pose (MotionClip::rest);
/// slots the joints' part slots (MotionClip::slots.hard). Throws samor::shape_error on mismatched
/// shapes, samor::error on bad options.
template <class S>
LimbClearanceReport keep_limbs_apart(Tensor<double, dynamic_shape<3>>& positions, const std::vector<int>& parents,
                                     const Tensor<S, dynamic_shape<2>>& standing, const std::vector<PartSlot>& slots,
                                     const LimbClearanceOptions& opt = {}) {
  const index_t T = positions.extents()[0], J = positions.extents()[1];
  if (positions.extents()[2] != 3 || standing.extents()[0] != J || static_cast<index_t>(slots.size()) != J ||
      static_cast<index_t>(parents.size()) != J)
    throw shape_error("samor::keep_limbs_apart: positions " + shape_string(positions.extents()) + ", standing pose " +
                      shape_string(standing.extents()) + ", " + std::to_string(parents.size()) + " parents and " +
                      std::to_string(slots.size()) + " slots must be (T, J, 3), (J, 3), J and J");
  if (!(opt.clearance > 0) || !(opt.apart >= opt.clearance) || !std::isfinite(opt.apart) || opt.passes < 1)
    throw error("samor::keep_limbs_apart: clearance must be > 0, apart >= clearance and passes >= 1");
  const auto watched = bones_apart(parents, standing, opt.apart);
  auto parent = [&](int j) { return parents[static_cast<std::size_t>(j)]; };
  auto slot = [&](int j) { return slots[static_cast<std::size_t>(j)]; };
  // The limbs of each pair, from the tree and the slots alone.
  std::vector<detail::LimbPairSides> sides;
  sides.reserve(watched.size());
  for (const auto& [a, b] : watched) {
    int meet = a;  // the lowest joint above (or at) both bones' child joints
    while (meet >= 0 && !detail::is_self_or_ancestor(parents, meet, b)) meet = parent(meet);
    auto pivot_of = [&](int x) {
      if (x == meet || detail::is_trunk(slot(x))) return -1;
      int top = x;
      while (parent(top) >= 0 && parent(top) != meet && slot(parent(top)) == slot(x)) top = parent(top);
      return top == x ? -1 : top;  // the bone from top's parent to top does not turn about top
    };
    detail::LimbPairSides p;
    p.a = a;
    p.b = b;
    p.pivot_a = pivot_of(a);
    p.pivot_b = pivot_of(b);
    if (p.pivot_a < 0 && p.pivot_b < 0) continue;  // two trunk bones: nothing to turn
    for (int j = 0; j < J; ++j) {
      if (p.pivot_a >= 0 && j != p.pivot_a && detail::is_self_or_ancestor(parents, p.pivot_a, j)) p.moving_a.push_back(j);
      if (p.pivot_b >= 0 && j != p.pivot_b && detail::is_self_or_ancestor(parents, p.pivot_b, j)) p.moving_b.push_back(j);
    }
    sides.push_back(std::move(p));
  }
  LimbClearanceReport report;
  report.pairs = static_cast<index_t>(sides.size());
  auto at = [&](double* f, int j) { return Vec3{f[3 * j], f[3 * j + 1], f[3 * j + 2]}; };
  // Turns the joints `moving` of frame f about joint `pivot` so that point x (on a bone that turns)
  // moves by `push` (as nearly as a turn about the pivot can).
  auto turn = [&](double* f, int pivot, const std::vector<int>& moving, const Vec3& x, const Vec3& push) {
    const Vec3 o = at(f, pivot), r = x - o;
    const Mat3 rot = detail::rotation_between(r, r + push);
    for (int j : moving) {
      const Vec3 q = o + rot * (at(f, j) - o);
      for (int k = 0; k < 3; ++k) f[3 * j + k] = q[static_cast<std::size_t>(k)];
    }
  };
  // How fast each joint moves in the motion as given (normalized units a frame, central
  // differences): of two limbs the faster takes more of a push, as a swinging leg passes a planted
  // one; `still` keeps two resting limbs at half each.
  std::vector<double> speed(static_cast<std::size_t>(T * J), 0.0);
  for (index_t t = 0; t < T; ++t) {
    const index_t u0 = std::max<index_t>(t - 1, 0), u1 = std::min(t + 1, T - 1);
    if (u1 == u0) break;
    for (index_t j = 0; j < J; ++j) {
      double d2 = 0;
      for (int k = 0; k < 3; ++k) {
        const double d = positions(u1, j, k) - positions(u0, j, k);
        d2 += d * d;
      }
      speed[static_cast<std::size_t>(t * J + j)] = std::sqrt(d2) / static_cast<double>(u1 - u0);
    }
  }
  constexpr double still = 1e-3;
  auto mend = [&](index_t t) {  // pushes frame t's pairs apart; true where some limb turned
    double* f = positions.data() + t * J * 3;  // contiguous (a Tensor)
    bool changed = false;
    for (int pass = 0; pass < opt.passes; ++pass) {
      bool pushed = false;
      for (const auto& p : sides) {
        const int pa = parent(p.a), pb = parent(p.b);
        const auto c = closest_points_of_segments(f + 3 * pa, f + 3 * p.a, f + 3 * pb, f + 3 * p.b);
        if (c.distance >= opt.clearance) continue;
        const Vec3 xa = at(f, pa) + (at(f, p.a) - at(f, pa)) * c.s, xb = at(f, pb) + (at(f, p.b) - at(f, pb)) * c.t;
        Vec3 away = xa - xb;  // from b to a
        double need = opt.clearance - c.distance;
        if (p.pivot_a >= 0 && p.pivot_b >= 0) {
          // Two limbs: a's side of b is the side a's root is on. Where the bones have crossed over
          // (the limbs scissor: a is clearly on the far side of b, within 60 degrees of the
          // opposite of where its root is), pushing them apart the way they are would push the
          // crossing up towards the roots, where nothing turns: they go back across instead. A
          // hand beside a thigh is apart across the line between shoulder and hip: pushed the way it is.
          const Vec3 between = at(f, p.pivot_a) - at(f, p.pivot_b);
          if (c.distance < 1e-9) away = between;
          else if (dot(away, between) < -0.5 * norm(away) * norm(between)) {
            away = away * -1.0;
            need = opt.clearance + c.distance;
          }
        } else if (c.distance < 1e-9) {  // through the trunk: out across both bones
          away = cross(at(f, p.a) - at(f, pa), at(f, p.b) - at(f, pb));
        }
        if (norm(away) < 1e-12) continue;
        away = away * (1.0 / norm(away));
        report.largest_push = std::max(report.largest_push, need);
        double wa = p.pivot_a >= 0 ? 1.0 : 0.0;
        if (p.pivot_a >= 0 && p.pivot_b >= 0) {  // the faster limb gives way: a planted foot stays planted
          const double va = speed[static_cast<std::size_t>(t * J + p.a)] + still, vb = speed[static_cast<std::size_t>(t * J + p.b)] + still;
          wa = va / (va + vb);
        }
        if (wa > 0) turn(f, p.pivot_a, p.moving_a, xa, away * (need * wa));
        if (wa < 1) turn(f, p.pivot_b, p.moving_b, xb, away * (-need * (1 - wa)));
        pushed = changed = true;
      }
      if (!pushed) break;
    }
    return changed;
  };
  const Tensor<double, dynamic_shape<3>> as_given = positions;  // (T, J, 3)
  std::vector<char> changed(static_cast<std::size_t>(T), 0);
  bool any = false;
  for (index_t t = 0; t < T; ++t) any |= (changed[static_cast<std::size_t>(t)] = mend(t));
  if (any && opt.smooth_frames > 0 && T > 1) {
    // Frame by frame the pushes jitter (closest points move along the bones, a pair falls under
    // the clearance and out of it): the displacements they made are smoothed over time (a
    // binomial kernel of 2 smooth_frames + 1 taps), then each frame is mended again, which
    // restores the clearance where smoothing lowered a peak.
    const index_t R = opt.smooth_frames;
    const std::vector<double> w = detail::binomial_kernel(R);
    const Tensor<double, dynamic_shape<3>> pushed = positions;
    for (index_t t = 0; t < T; ++t) {
      bool near = false;  // only frames near a push move
      for (index_t k = std::max<index_t>(0, t - R); k <= std::min(T - 1, t + R) && !near; ++k) near = changed[static_cast<std::size_t>(k)];
      if (!near) continue;
      for (index_t i = 0; i < J * 3; ++i) {
        double sum = 0;
        for (index_t k = -R; k <= R; ++k) {
          const index_t u = std::clamp<index_t>(t + k, 0, T - 1);  // the ends held
          sum += w[static_cast<std::size_t>(k + R)] * (pushed.data()[u * J * 3 + i] - as_given.data()[u * J * 3 + i]);
        }
        positions.data()[t * J * 3 + i] = as_given.data()[t * J * 3 + i] + sum;
      }
      changed[static_cast<std::size_t>(t)] = 1;
      mend(t);
    }
  }
  for (char c : changed) report.frames_changed += c;
  return report;
}

}  // namespace samor
