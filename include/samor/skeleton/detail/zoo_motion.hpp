// SPDX-License-Identifier: MIT
// Motion synthesis of the procedural zoo. Every clip is made per frame as local joint
// rotations plus a root position:
//  - a root trajectory (speed, yaw rate, direction of travel; jumps piecewise ballistic);
//  - legs by analytic two-bone IK towards foot targets of a periodic gait: a foot in stance is
//    held at the footprint the body will pass over mid-stance, a foot in swing moves between
//    footprints on an arc; joints below the two IK segments keep the heading (feet stay flat);
//    the root is lowered where a stance foot would be out of reach, so planted feet never slide;
//  - the rest (spines, necks, tails, arms, wings, fins, antennae, claws, fingers, snake and fish
//    bodies, robot arm joints) by oscillators whose amplitude follows the style and whose
//    frequency follows the speed; snakes follow their own path (no sideways slip).
// Finally a floor pass lifts the root in the rare frame where a joint would dip below y = 0,
// and rotations become Euler channels in each joint's order, unwrapped frame to frame.
#pragma once

#include <algorithm>
#include <cmath>
#include <functional>
#include <string>
#include <vector>

#include <samor/core/random.hpp>
#include <samor/skeleton/detail/zoo_types.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor::zoo::detail {

/// Rotation by `angle` radians about a unit axis (Rodrigues).
inline Mat3 axis_angle(const Vec3& axis, double angle) {
  const Vec3 k = normalized(axis);
  const double c = std::cos(angle), s = std::sin(angle), v = 1 - c;
  return {{{c + k[0] * k[0] * v, k[0] * k[1] * v - k[2] * s, k[0] * k[2] * v + k[1] * s},
           {k[1] * k[0] * v + k[2] * s, c + k[1] * k[1] * v, k[1] * k[2] * v - k[0] * s},
           {k[2] * k[0] * v - k[1] * s, k[2] * k[1] * v + k[0] * s, c + k[2] * k[2] * v}}};
}

/// Root trajectory in the floor plane.
struct Trajectory {
  std::function<Vec3(double)> xz;    // (x, 0, z) at time t
  std::function<double(double)> yaw;  // heading (radians, about +Y; 0 faces +Z)
};

/// Constant speed v along heading + alpha, constant yaw rate omega, from the origin facing +Z.
inline Trajectory arc_trajectory(double v, double omega, double alpha) {
  Trajectory tr;
  tr.yaw = [omega](double t) { return omega * t; };
  tr.xz = [v, omega, alpha](double t) -> Vec3 {
    if (std::abs(omega) < 1e-9) return {v * t * std::sin(alpha), 0, v * t * std::cos(alpha)};
    const double a0 = alpha, a1 = alpha + omega * t;
    return {v / omega * (std::cos(a0) - std::cos(a1)), 0, v / omega * (std::sin(a1) - std::sin(a0))};
  };
  return tr;
}

/// arc_trajectory whose heading also wanders: the yaw rate omega + wander * (a slow random wave of
/// two sinusoids, 0.1-0.5 Hz, drawn from `seed`), the path integrated along that heading (midpoint
/// rule, 10 ms steps, backwards for t < 0): a walk that drifts left and right as real walks do.
inline Trajectory wandering_trajectory(double v, double omega, double alpha, double wander, std::uint64_t seed) {
  Rng r(seed ^ 0x77616e646572ULL);
  const double f1 = r.uniform(0.1, 0.3), f2 = r.uniform(0.3, 0.5);
  const double p1 = r.uniform(0.0, 2 * pi), p2 = r.uniform(0.0, 2 * pi);
  Trajectory tr;
  tr.yaw = [=](double t) {
    const double w1 = 2 * pi * f1, w2 = 2 * pi * f2;
    return omega * t + wander * (0.6 * (std::cos(p1) - std::cos(w1 * t + p1)) / w1 + 0.4 * (std::cos(p2) - std::cos(w2 * t + p2)) / w2);
  };
  tr.xz = [=, yaw = tr.yaw](double t) -> Vec3 {
    const int n = std::max(1, static_cast<int>(std::ceil(std::abs(t) / 0.01)));
    const double h = t / n;
    double x = 0, z = 0;
    for (int k = 0; k < n; ++k) {
      const double a = yaw((k + 0.5) * h) + alpha;
      x += v * h * std::sin(a);
      z += v * h * std::cos(a);
    }
    return {x, 0, z};
  };
  return tr;
}

struct Gait {
  double freq = 0;  // cycles per second; 0: feet stay planted
  double duty = 1;  // stance fraction of a cycle
  std::vector<double> phase;  // per leg
  double lift = 0;  // swing height
};

struct LegIK {
  int a = -1, b = -1, c = -1;  // first IK joint, second, ankle (-1: the ankle is the tip End Site)
  int parent = -1;
  double la = 0, lb = 0;
  Vec3 d1r{}, d2r{}, n0{}, tip_from_ankle{}, tip_rel{}, pole{};
};

struct Synth {
  const Character& ch;
  const Skeleton& sk;
  const Rig& rig;
  ClipSpec spec;
  Rng& rng;
  int T = 0, J = 0;
  double dt = 0.05;
  std::vector<Vec3> rest, rest_site;
  std::vector<std::vector<Mat3>> L;
  std::vector<Vec3> rootp;
  std::vector<Mat3> G;
  std::vector<Vec3> P;
  std::vector<LegIK> legs;
  std::vector<double> tau;  // the motion's time at each frame (s): t * dt, warped by spec.pace_variation

  Synth(const Character& c, const ClipSpec& s, Rng& r) : ch(c), sk(c.skeleton), rig(c.rig), spec(s), rng(r) {
    T = std::max(2, spec.frames);
    J = static_cast<int>(sk.joint_count());
    dt = 1.0 / spec.fps;
    tau = warped_time(T, dt, spec.pace_variation, spec.variation_seed);
    const auto rp = rest_positions(sk);
    for (int j = 0; j < J; ++j) rest.push_back({rp(j, 0), rp(j, 1), rp(j, 2)});
    for (const auto& e : sk.end_sites) rest_site.push_back(rest[static_cast<std::size_t>(e.parent)] + e.offset);
    L.assign(static_cast<std::size_t>(T), std::vector<Mat3>(static_cast<std::size_t>(J), identity3()));
    rootp.assign(static_cast<std::size_t>(T), rest[static_cast<std::size_t>(rig.root)]);
    G.assign(static_cast<std::size_t>(J), identity3());
    P.assign(static_cast<std::size_t>(J), Vec3{});
    for (const auto& l : rig.legs) legs.push_back(make_leg(l));
  }

  /// The time (s) frame t shows: t * dt, or with pace variation a warped time whose rate is
  /// 1 + pace * (a slow random wave of two sinusoids, 0.15-0.9 Hz), at least 0.3, rescaled so
  /// that the clip lasts as long: a character that speeds up and slows down (gait, trajectory
  /// and every other time-driven part together, so stance feet stay planted).
  static std::vector<double> warped_time(int frames, double dt, double pace, std::uint64_t seed) {
    std::vector<double> out(static_cast<std::size_t>(frames));
    for (int t = 0; t < frames; ++t) out[static_cast<std::size_t>(t)] = t * dt;
    if (!(pace > 0) || frames < 2) return out;
    Rng vr(seed ^ 0x7061636576617279ULL);
    const double f1 = vr.uniform(0.15, 0.4), f2 = vr.uniform(0.4, 0.9);
    const double p1 = vr.uniform(0.0, 2 * pi), p2 = vr.uniform(0.0, 2 * pi);
    double acc = 0;
    for (int t = 1; t < frames; ++t) {
      const double x = (t - 0.5) * dt;
      const double rate = 1 + pace * (0.7 * std::sin(2 * pi * f1 * x + p1) + 0.3 * std::sin(2 * pi * f2 * x + p2));
      acc += dt * std::max(0.3, rate);
      out[static_cast<std::size_t>(t)] = acc;
    }
    const double k = (frames - 1) * dt / acc;
    for (double& v : out) v *= k;
    return out;
  }
  double time(int t) const { return tau[static_cast<std::size_t>(t)]; }

  /// spec.tremor: every joint but the root turned by a slow random rotation (each axis two
  /// sinusoids of 0.2-1.2 Hz, up to spec.tremor degrees): the small idiosyncratic wobble of
  /// real capture, which also lets planted feet slide a little, as captured feet do.
  void add_tremor() {
    if (!(spec.tremor > 0)) return;
    Rng vr(spec.variation_seed ^ 0x7472656d6f72ULL);
    for (int j = 0; j < J; ++j) {
      if (parent(j) < 0) continue;
      double amp[3], f[3][2], ph[3][2];
      for (int a = 0; a < 3; ++a) {
        amp[a] = deg_to_rad(spec.tremor) * vr.uniform(0.3, 1.0);
        for (int k = 0; k < 2; ++k) {
          f[a][k] = vr.uniform(0.2, 1.2);
          ph[a][k] = vr.uniform(0.0, 2 * pi);
        }
      }
      for (int t = 0; t < T; ++t) {
        double ang[3];
        for (int a = 0; a < 3; ++a)
          ang[a] = amp[a] * (0.6 * std::sin(2 * pi * f[a][0] * t * dt + ph[a][0]) + 0.4 * std::sin(2 * pi * f[a][1] * t * dt + ph[a][1]));
        loc(t, j) = loc(t, j) * rot_x(ang[0]) * rot_y(ang[1]) * rot_z(ang[2]);
      }
    }
  }

  const Vec3& R(int j) const { return rest[static_cast<std::size_t>(j)]; }
  Mat3& loc(int t, int j) { return L[static_cast<std::size_t>(t)][static_cast<std::size_t>(j)]; }
  int parent(int j) const { return sk.parents[static_cast<std::size_t>(j)]; }
  double U(double a, double b) { return rng.uniform(a, b); }

  LegIK make_leg(const Limb& l) const {
    LegIK g;
    const auto& js = l.joints;
    const std::size_t k = static_cast<std::size_t>(l.ik);
    g.a = js[k];
    g.b = js[k + 1];
    g.c = k + 2 < js.size() ? js[k + 2] : -1;
    g.parent = parent(g.a);
    const Vec3 tip = l.tip_site >= 0 ? rest_site[static_cast<std::size_t>(l.tip_site)] : R(js.back());
    const Vec3 ank = g.c >= 0 ? R(g.c) : tip;
    g.la = norm(R(g.b) - R(g.a));
    g.lb = norm(ank - R(g.b));
    g.d1r = normalized(R(g.b) - R(g.a));
    g.d2r = normalized(ank - R(g.b));
    g.pole = l.pole;
    g.n0 = normalized(cross(ank - R(g.a), l.pole));
    if (norm(g.n0) < 1e-9) g.n0 = normalized(cross(g.d1r, Vec3{1, 0, 0}));
    g.tip_from_ankle = tip - ank;
    g.tip_rel = tip - R(rig.root);
    return g;
  }

  /// Global rotations and positions of one frame.
  void fk(int t) {
    const auto& Lt = L[static_cast<std::size_t>(t)];
    for (int j = 0; j < J; ++j) {
      const int p = parent(j);
      const std::size_t u = static_cast<std::size_t>(j);
      if (p < 0) {
        G[u] = Lt[u];
        P[u] = rootp[static_cast<std::size_t>(t)];
      } else {
        G[u] = G[static_cast<std::size_t>(p)] * Lt[u];
        P[u] = P[static_cast<std::size_t>(p)] + G[static_cast<std::size_t>(p)] * sk.offsets[u];
      }
    }
  }

  /// Where a stance foot is, for a body at time tc of trajectory tr.
  Vec3 footprint(const LegIK& g, const Trajectory& tr, double tc, double spread = 1.0) const {
    const Vec3 rel{g.tip_rel[0] * spread, 0, g.tip_rel[2]};
    Vec3 p = tr.xz(tc) + rot_y(tr.yaw(tc)) * rel;
    p[1] = R(rig.root)[1] + g.tip_rel[1];
    return p;
  }

  struct Foot {
    Vec3 p;
    bool stance;
  };
  Foot gait_foot(const LegIK& g, const Gait& gait, std::size_t l, const Trajectory& tr, double tau, double spread) const {
    if (gait.freq <= 0) return {footprint(g, tr, tau, spread), true};
    const double ph = gait.phase[l];
    const double u = gait.freq * tau + ph;
    const double k = std::floor(u), fr = u - k;
    auto print = [&](double kk) { return footprint(g, tr, (kk + gait.duty / 2 - ph) / gait.freq, spread); };
    if (fr < gait.duty) return {print(k), true};
    const double s = (fr - gait.duty) / (1 - gait.duty);
    const Vec3 a = print(k), b = print(k + 1);
    Vec3 p = a + (b - a) * smoothstep(s);
    p[1] += gait.lift * std::sin(pi * s);
    return {p, false};
  }

  /// Two-bone IK of leg g towards tip target; the foot keeps heading rotation Rh.
  void solve_leg(int t, const LegIK& g, const Vec3& tip, const Mat3& Rh) {
    const Vec3 ankle_t = tip - Rh * g.tip_from_ankle;
    const Vec3 hip = P[static_cast<std::size_t>(g.a)];
    Vec3 v = ankle_t - hip;
    double d = norm(v);
    const Vec3 u = d > 1e-12 ? v * (1 / d) : Vec3{0, -1, 0};
    d = std::clamp(d, std::abs(g.la - g.lb) * 1.001 + 1e-9, (g.la + g.lb) * 0.9999);
    const double x = (g.la * g.la - g.lb * g.lb + d * d) / (2 * d);
    const double h = std::sqrt(std::max(0.0, g.la * g.la - x * x));
    const Vec3 pole = Rh * g.pole;
    Vec3 w = pole - u * dot(u, pole);
    if (norm(w) < 1e-9) w = Rh * Vec3{0, 0, 1} - u * dot(u, Rh * Vec3{0, 0, 1});
    w = normalized(w);
    const Vec3 knee = hip + u * x + w * h;
    const Vec3 ankle = hip + u * d;
    Vec3 n = normalized(cross(ankle - hip, pole));
    if (norm(n) < 1e-9) n = normalized(cross(knee - hip, w));
    const Mat3 G1 = align(g.d1r, g.n0, knee - hip, n);
    const Mat3 G2 = align(g.d2r, g.n0, ankle - knee, n);
    const Mat3& Gp = G[static_cast<std::size_t>(g.parent)];
    loc(t, g.a) = transpose(Gp) * G1;
    loc(t, g.b) = transpose(G1) * G2;
    if (g.c >= 0) loc(t, g.c) = transpose(G2) * Rh;
  }

  /// How far the root must come down for stance feet to be reachable.
  double needed_drop(const LegIK& g, const Vec3& tip, const Mat3& Rh) const {
    const Vec3 ankle_t = tip - Rh * g.tip_from_ankle;
    const Vec3 hip = P[static_cast<std::size_t>(g.a)];
    const double reach = (g.la + g.lb) * 0.995;
    const double dh = std::hypot(hip[0] - ankle_t[0], hip[2] - ankle_t[2]);
    if (dh >= reach) return hip[1] - ankle_t[1] - 0.3 * reach;
    const double ymax = ankle_t[1] + std::sqrt(reach * reach - dh * dh);
    return hip[1] - ymax;
  }

  void drop_root(int t, double dy) {
    rootp[static_cast<std::size_t>(t)][1] -= dy;
    for (auto& p : P) p[1] -= dy;
  }

  /// Floor pass, then Euler channels.
  Motion finish() {
    add_tremor();
    for (int t = 0; t < T; ++t) {
      fk(t);
      double lo = 0;
      for (int j = 0; j < J; ++j) lo = std::min(lo, P[static_cast<std::size_t>(j)][1]);
      for (const auto& e : sk.end_sites) {
        const Vec3 q = P[static_cast<std::size_t>(e.parent)] + G[static_cast<std::size_t>(e.parent)] * e.offset;
        lo = std::min(lo, q[1]);
      }
      if (lo < 0) rootp[static_cast<std::size_t>(t)][1] -= lo;
    }
    Motion m;
    m.frame_time = 1.0 / spec.fps;
    const index_t C = sk.channel_count();
    m.data = Tensor<double, dynamic_shape<2>>({static_cast<index_t>(T), C});
    const auto first = sk.channel_offsets();
    std::vector<Vec3> prev(static_cast<std::size_t>(J), Vec3{0, 0, 0});
    for (int t = 0; t < T; ++t)
      for (int j = 0; j < J; ++j) {
        const auto& chs = sk.channels[static_cast<std::size_t>(j)];
        const auto order = rotation_order(chs);
        Vec3 e = matrix_to_euler(order, L[static_cast<std::size_t>(t)][static_cast<std::size_t>(j)]);
        for (int a = 0; a < 3; ++a) {
          double& x = e[static_cast<std::size_t>(a)];
          const double pv = prev[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)];
          if (t > 0) x += 360.0 * std::round((pv - x) / 360.0);
        }
        prev[static_cast<std::size_t>(j)] = e;
        int r = 0;
        for (std::size_t c = 0; c < chs.size(); ++c) {
          double v;
          if (is_rotation(chs[c])) v = e[static_cast<std::size_t>(r++)];
          else v = rootp[static_cast<std::size_t>(t)][static_cast<std::size_t>(channel_axis(chs[c]))];
          m.data(t, first[static_cast<std::size_t>(j)] + static_cast<index_t>(c)) = v;
        }
      }
    return m;
  }
};

// ---------------------------------------------------------------------------------------------
// Legged locomotion (bipeds, quadrupeds, insects, spiders, crabs, birds on foot, robots)
// ---------------------------------------------------------------------------------------------
struct LegPlan {
  Trajectory tr;
  Gait gait;
  std::function<double(double)> height;  // root height above its rest height (negative: lower)
  std::function<double(double)> pitch, roll, sway;
  bool jump = false;
  double t_off = 0, t_land = 0;  // jump: take-off and landing times
  double tuck = 0;
  double spread = 1.0;
};

inline double speed_adjusted_freq(double v, double duty, double stride_ref, double f_nominal, double f_max) {
  double f = f_nominal;
  if (v > 0 && stride_ref > 0) f = std::max(f, v * duty / stride_ref);
  return std::min(f, f_max);
}

/// Phase offsets of the gait for a rig's legs (ordered front to back, left then right).
inline std::vector<double> gait_phases(const Rig& rig, MotionType m, Family f) {
  std::vector<double> ph;
  for (const auto& l : rig.legs) {
    const bool left = l.side == Side::left;
    const int p = l.pair;
    double v = 0;
    if (rig.legs.size() == 2) {
      v = left ? 0.0 : 0.5;
    } else if (rig.legs.size() == 4) {
      const bool front = p == 0;
      if (m == MotionType::walk || m == MotionType::turn || m == MotionType::idle) {
        // lateral sequence: LH 0, LF 0.25, RH 0.5, RF 0.75
        v = front ? (left ? 0.25 : 0.75) : (left ? 0.0 : 0.5);
      } else if (m == MotionType::run && f == Family::quadruped) {
        v = front ? (left ? 0.55 : 0.65) : (left ? 0.0 : 0.1);  // rotary gallop
      } else if (m == MotionType::run) {
        v = front ? 0.0 : 0.5;  // bound
        if (!left) v += 0.05;
      } else {
        v = (front == left) ? 0.0 : 0.5;  // trot: diagonal pairs
      }
    } else {
      // hexapod tripod (L1 R2 L3 | R1 L2 R3); spider / crab alternating tetrapod (L1 R2 L3 R4 | R1 L2 R3 L4)
      v = ((p % 2 == 0) == left) ? 0.0 : 0.5;
      if (rig.legs.size() == 8) v += 0.04 * p;  // slight metachronal ripple front to back
    }
    ph.push_back(v);
  }
  return ph;
}

inline void upper_body(Synth& s, int t, double tau, const LegPlan& plan, double cyc);

inline void legged_clip(Synth& s) {
  const Rig& rig = s.rig;
  const Family fam = s.ch.family;
  const MotionType m = s.spec.type;
  const double sp = s.spec.speed, st = s.spec.style;
  const double LL = rig.leg_length, BL = rig.body_length;
  const bool biped = fam == Family::biped || fam == Family::biped_fingers || fam == Family::bird;
  const bool arthropod = fam == Family::hexapod || fam == Family::spider || fam == Family::crab;
  LegPlan plan;
  double v = 0, omega = 0, alpha = 0, duty = 0.6, fnom = 1.0, fmax = 2.5;
  // speeds: bipeds and quadrupeds in leg lengths per second, small animals in body lengths
  const double unit = arthropod ? BL : LL;
  switch (m) {
    case MotionType::walk:
      v = (biped ? 1.1 : arthropod ? 1.0 : 0.9) * unit * sp;
      duty = biped ? 0.62 : arthropod ? 0.6 : 0.72;
      fnom = (biped ? 0.9 : arthropod ? 1.3 : 0.9) * std::sqrt(sp);
      break;
    case MotionType::trot:
      v = 2.0 * unit * sp;
      duty = 0.5;
      fnom = 1.5 * std::sqrt(sp);
      break;
    case MotionType::run:
      v = (biped ? 2.6 : 3.5) * unit * sp;
      duty = biped ? 0.36 : 0.32;
      fnom = (biped ? 1.35 : 1.9) * std::sqrt(sp);
      fmax = 3.0;
      break;
    case MotionType::scuttle:
      v = 2.8 * unit * sp;
      duty = 0.5;
      fnom = 2.2 * std::sqrt(sp);
      fmax = 3.0;
      break;
    case MotionType::turn:
      v = (biped ? 0.4 : 0.3) * unit * s.U(0.0, 1.0) * sp;
      duty = biped ? 0.65 : 0.7;
      fnom = (biped ? 0.9 : 1.1) * std::sqrt(sp);
      break;
    default: break;
  }
  if (fam == Family::crab) alpha = (s.spec.turn >= 0 ? 1 : -1) * pi / 2;  // sideways, to the left for turn >= 0
  // yaw rate
  if (m == MotionType::turn) {
    const double sign = s.spec.turn >= 0 ? 1 : -1;
    omega = sign * deg_to_rad(50 + 80 * std::min(1.0, std::abs(s.spec.turn))) * std::sqrt(sp);
  } else if (m != MotionType::jump && m != MotionType::idle && m != MotionType::wave) {
    omega = fam == Family::crab ? 0.0 : s.spec.turn * 0.6 * std::sqrt(sp);
  }
  const double crouch = LL * (biped ? 0.035 : 0.03) * (0.6 + 0.8 * st) + (fam == Family::robot_legged ? 0.12 * LL : 0.0) +
                        (arthropod ? 0.15 * LL : 0.0);
  // a stance may sweep a foot no further than its leg can reach (at the standing height)
  double stride_ref = rig.stride_ref;
  for (const auto& g : s.legs) {
    const Vec3 hip = s.R(g.a), ank = s.R(g.c >= 0 ? g.c : g.a) ;
    Vec3 ankle = g.c >= 0 ? ank : s.R(rig.root) + g.tip_rel;
    const double dy = hip[1] - crouch - ankle[1];
    const double dh = std::hypot(hip[0] - ankle[0], hip[2] - ankle[2]);
    const double reach = 0.97 * (g.la + g.lb);
    if (reach > dy) stride_ref = std::min(stride_ref, 1.8 * std::max(0.0, std::sqrt(reach * reach - dy * dy) - dh) + 0.3 * stride_ref);
  }
  Gait& gait = plan.gait;
  gait.duty = duty;
  gait.phase = gait_phases(rig, m, fam);
  if (m == MotionType::idle && (arthropod || fam == Family::robot_legged)) {
    // Many legs on a wide stance: swaying the body barely moves anything in normalized
    // units (curation would drop the clip as near-static), so these shift their feet in
    // place instead, slowly, a leg group at a time.
    gait.freq = s.U(0.35, 0.6);
  } else if (m == MotionType::idle || m == MotionType::wave || m == MotionType::jump) {
    gait.freq = 0;
  } else {
    double foot_radius = 0;
    for (const auto& g : s.legs) foot_radius = std::max(foot_radius, std::hypot(g.tip_rel[0], g.tip_rel[2]));
    const double sweep_v = std::abs(v) + std::abs(omega) * foot_radius;
    gait.freq = speed_adjusted_freq(sweep_v, duty, stride_ref, fnom, fmax);
    const double vmax = stride_ref * gait.freq / duty;
    if (sweep_v > vmax) {  // too fast for this body: slow the body down
      v *= vmax / sweep_v;
      omega *= vmax / sweep_v;
    }
  }
  gait.lift = LL * (biped ? 0.08 : arthropod ? 0.25 : 0.12) * (0.6 + 0.8 * st) * (m == MotionType::run ? 1.5 : 1.0);
  if (arthropod || fam == Family::robot_legged) {
    if (m == MotionType::idle) gait.lift = std::max(gait.lift, 0.3 * LL);  // a visible shift of the feet
    gait.lift = std::min(gait.lift, 0.6 * LL);
  }
  const bool travels = m == MotionType::walk || m == MotionType::trot || m == MotionType::run || m == MotionType::scuttle;
  plan.tr = s.spec.heading_wander > 0 && travels && gait.freq > 0
                ? wandering_trajectory(v, omega, alpha, s.spec.heading_wander, s.spec.variation_seed)
                : arc_trajectory(v, omega, alpha);
  const double f = gait.freq;
  const double bob = (m == MotionType::run ? 0.035 : 0.012) * LL * (0.5 + st) * (f > 0 ? 1 : 0);
  const double bob_mult = biped ? 2.0 : (gait.phase.size() == 4 && m == MotionType::trot ? 2.0 : 1.0);
  const double bob_phase = m == MotionType::run && biped ? 0.425 : 0.31;
  plan.height = [=](double tau) {
    return -crouch + bob * std::cos(2 * pi * bob_mult * (f * tau - bob_phase));
  };
  plan.pitch = [=](double) { return (m == MotionType::run ? deg_to_rad(4 + 6 * st) : deg_to_rad(1.5 * st)) * (biped ? 1 : 0.3); };
  plan.roll = [=](double tau) { return f > 0 ? deg_to_rad(2 * st) * std::sin(2 * pi * f * tau) : 0.0; };
  const double sway_f = s.U(0.15, 0.3), sway_a = (m == MotionType::idle || m == MotionType::wave ? 0.02 : 0.0) * LL * (0.5 + st);
  plan.sway = [=](double tau) { return sway_a * std::sin(2 * pi * sway_f * tau); };
  if (m == MotionType::idle || m == MotionType::wave) {
    const double bf = s.U(0.2, 0.35);
    plan.height = [=](double tau) { return -crouch + 0.004 * LL * std::sin(2 * pi * bf * tau); };
  }
  // jump: crouch, push, ballistic flight, landing, recovery
  if (m == MotionType::jump) {
    plan.jump = true;
    const double t0 = s.U(0.2, 0.5), tc = 0.3 + 0.1 * st, tp = 0.15;
    const double c = LL * (biped ? 0.18 : arthropod ? 0.25 : 0.2) * (0.6 + 0.6 * st);
    const double hgt = (arthropod ? 0.3 * BL : LL * (biped ? 0.25 : 0.35)) * (0.5 + 0.7 * st) * std::sqrt(sp);
    const double tf = std::max(0.3, 2 * std::sqrt(2 * hgt / 9.81));
    const double g_eff = 8 * hgt / (tf * tf);
    const double t1 = t0 + tc + tp, t2 = t1 + tf;
    plan.t_off = t1;
    plan.t_land = t2;
    const double D = (sp < 0.75 ? 0.1 : 0.6 * sp) * (biped ? LL : unit) * (0.6 + 0.6 * st);
    const double yaw_total = s.spec.turn * pi / 2;
    plan.tr.xz = [=](double tau) -> Vec3 {
      const double w = std::clamp((tau - t1) / tf, 0.0, 1.0);
      return {0, 0, D * w};
    };
    plan.tr.yaw = [=](double tau) { return yaw_total * smoothstep((tau - t1) / tf); };
    const double ext = 0.02 * LL;
    plan.height = [=](double tau) {
      if (tau < t0) return -crouch;
      if (tau < t0 + tc) return -crouch - c * smoothstep((tau - t0) / tc);
      if (tau < t1) {
        const double q = (tau - t0 - tc) / tp;
        return -crouch - c + (c + crouch + ext) * q * q;
      }
      if (tau < t2) {
        const double q = tau - t1;
        return ext + 0.5 * g_eff * tf * q - 0.5 * g_eff * q * q;
      }
      const double q = tau - t2;
      if (q < 0.15) return ext - (ext + crouch + 0.7 * c) * std::sin(pi / 2 * q / 0.15);
      return -crouch - 0.7 * c * (1 - smoothstep((q - 0.15) / 0.45));
    };
    plan.pitch = [=](double tau) {
      const double k = (tau > t0 && tau < t1) ? smoothstep((tau - t0) / (t1 - t0)) : 0.0;
      return (biped ? deg_to_rad(15) : deg_to_rad(5)) * k * (1 - smoothstep((tau - t1) / tf));
    };
    plan.tuck = std::min(0.6 * hgt, 0.35 * LL);
  }
  const double spread = biped ? 0.85 : 1.0;
  plan.spread = spread;

  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    const Vec3 base = plan.tr.xz(tau);
    const double psi = plan.tr.yaw(tau);
    const Mat3 Rh = rot_y(psi);
    Vec3 rp = base + Rh * Vec3{plan.sway(tau), 0, 0};
    rp[1] = s.R(rig.root)[1] + plan.height(tau);
    s.rootp[static_cast<std::size_t>(t)] = rp;
    double yaw_wiggle = 0;
    if (biped && f > 0) yaw_wiggle = deg_to_rad(4 + 4 * st) * std::sin(2 * pi * f * tau) * (m == MotionType::run ? 1.3 : 1.0);
    s.loc(t, rig.root) = rot_y(psi + yaw_wiggle) * rot_x(plan.pitch(tau)) * rot_z(plan.roll(tau));
    const double cyc = f * tau;
    upper_body(s, t, tau, plan, cyc);
    s.fk(t);
    // feet
    std::vector<Synth::Foot> feet;
    for (std::size_t l = 0; l < s.legs.size(); ++l) {
      const LegIK& g = s.legs[l];
      Synth::Foot ft;
      if (plan.jump) {
        const Vec3 a = s.footprint(g, plan.tr, 0.0, spread), b = s.footprint(g, plan.tr, 1e9, spread);
        if (tau <= plan.t_off) ft = {a, true};
        else if (tau >= plan.t_land) ft = {b, true};
        else {
          const double q = (tau - plan.t_off) / (plan.t_land - plan.t_off);
          Vec3 p = a + (b - a) * smoothstep(q);
          p[1] += plan.tuck * std::sin(pi * q);
          ft = {p, false};
        }
      } else {
        ft = s.gait_foot(g, gait, l, plan.tr, tau, spread);
      }
      feet.push_back(ft);
    }
    double drop = 0;
    for (std::size_t l = 0; l < s.legs.size(); ++l)
      if (feet[l].stance) drop = std::max(drop, s.needed_drop(s.legs[l], feet[l].p, Rh));
    drop = std::min(drop, 0.4 * LL);
    if (drop > 0) s.drop_root(t, drop);
    for (std::size_t l = 0; l < s.legs.size(); ++l) s.solve_leg(t, s.legs[l], feet[l].p, Rh);
  }
}

/// Arm of a biped: swing / raise angles about the chest's forward and lateral axes.
inline void pose_arm(Synth& s, int t, const Limb& arm, double swing, double abduct, double elbow, double wave_fore) {
  const int up = arm.joints[static_cast<std::size_t>(arm.ik)];
  const int fo = arm.joints[static_cast<std::size_t>(arm.ik) + 1];
  const double sx = arm.side == Side::left ? 1 : -1;
  const Vec3 rest_dir = normalized(s.R(fo) - s.R(up));
  const Mat3 A = align(rest_dir, Vec3{0, 0, 1}, Vec3{0, -1, 0}, Vec3{0, 0, 1});  // rest -> hanging
  const Mat3 up_g = rot_z(sx * abduct) * rot_x(-swing);                            // in the chest frame
  // global rotation of the arm's parent chain down to the upper arm's parent, this frame
  s.fk(t);
  const Mat3& Gp = s.G[static_cast<std::size_t>(s.parent(up))];
  // the chest frame: the parent's rotation relative to its rest (rest rotations are identity)
  const Mat3 Gup = Gp * up_g * A;
  s.loc(t, up) = transpose(Gp) * Gup;
  Mat3 fore = rot_x(-elbow);
  if (wave_fore != 0) fore = rot_z(sx * wave_fore);
  s.loc(t, fo) = transpose(A) * fore * A;
}

inline void upper_body(Synth& s, int t, double tau, const LegPlan& plan, double cyc) {
  const Rig& rig = s.rig;
  const Family fam = s.ch.family;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed;
  const double w = 2 * pi * cyc;
  const bool moving = plan.gait.freq > 0;
  auto spread_chain = [&](const std::vector<int>& ch, const Mat3& total_each) {
    for (int j : ch) s.loc(t, j) = total_each;
  };
  if (fam == Family::biped || fam == Family::biped_fingers) {
    const double ns = std::max<std::size_t>(1, rig.spine.size());
    const double lean = (m == MotionType::run ? deg_to_rad(6 + 6 * st) : deg_to_rad(2 * st)) -
                        (m == MotionType::idle ? deg_to_rad(1.5) * std::sin(2 * pi * 0.3 * tau) : 0.0);
    const double twist = moving ? -deg_to_rad(5 + 6 * st) * std::sin(w) : 0.0;
    double jump_bend = 0;
    if (plan.jump) {
      const double k = plan.height(tau) < -0.05 * rig.leg_length ? std::min(1.0, -plan.height(tau) / (0.2 * rig.leg_length)) : 0.0;
      jump_bend = deg_to_rad(20) * k;
    }
    spread_chain(rig.spine, rot_y(twist / ns) * rot_x((lean + jump_bend) / ns));
    const double look = (m == MotionType::idle ? deg_to_rad(25 * st + 10) * std::sin(2 * pi * 0.13 * tau) : 0.0);
    const double neck_pitch = -(lean + jump_bend + plan.pitch(tau)) * 0.7;
    const double nn = std::max<std::size_t>(1, rig.neck.size() + 1);
    spread_chain(rig.neck, rot_y(look / nn - twist / nn) * rot_x(neck_pitch / nn));
    if (rig.head >= 0) s.loc(t, rig.head) = rot_y(look / nn - twist / nn) * rot_x(neck_pitch / nn);
    // arms
    const bool run = m == MotionType::run;
    for (const auto& arm : rig.arms) {
      const double sx = arm.side == Side::left ? 1 : -1;
      double swing = 0, abduct = deg_to_rad(8 + 4 * st), elbow = deg_to_rad(12 + 10 * st), wf = 0;
      if (moving) {
        const double ph = arm.side == Side::left ? 0.0 : 0.5;
        swing = -(run ? deg_to_rad(30 + 25 * st) : deg_to_rad(12 + 20 * st)) * std::cos(2 * pi * (cyc + ph)) * std::sqrt(sp);
        elbow = run ? deg_to_rad(75 + 15 * st) : deg_to_rad(15 + 15 * st) + 0.5 * std::max(0.0, swing);
      }
      if (m == MotionType::idle) swing = deg_to_rad(2) * std::sin(2 * pi * 0.3 * tau + sx);
      if (plan.jump) {
        const double h = plan.height(tau);
        const double k = std::clamp(-h / (0.15 * rig.leg_length), 0.0, 1.0);
        const bool air = tau > plan.t_off && tau < plan.t_land;
        swing = air ? deg_to_rad(60 + 60 * st) * std::sin(pi * (tau - plan.t_off) / (plan.t_land - plan.t_off)) : -deg_to_rad(35) * k;
        elbow = deg_to_rad(20 + 20 * k);
      }
      if (m == MotionType::wave && (arm.side == Side::right) == (s.spec.turn <= 0)) {
        const double fw = 1.2 + 0.8 * sp;
        abduct = deg_to_rad(95 + 20 * st);
        swing = deg_to_rad(10);
        wf = deg_to_rad(35 + 15 * st) + deg_to_rad(15 + 15 * st) * std::sin(2 * pi * fw * tau);
        elbow = 0;
      }
      pose_arm(s, t, arm, swing, abduct, elbow, wf);
      const int hand = arm.joints.back();
      s.loc(t, hand) = rot_x(-deg_to_rad(run ? 10 : 5) * (0.5 + st));
    }
    // fingers curl (about the axis across the palm)
    for (const auto& fl : rig.fingers) {
      const bool waving = m == MotionType::wave && (fl.side == Side::right) == (s.spec.turn <= 0);
      const double curl = waving ? deg_to_rad(5) : m == MotionType::run ? deg_to_rad(55 + 20 * st)
                                                                        : deg_to_rad(18 + 10 * st) + deg_to_rad(4) * std::sin(2 * pi * 0.25 * tau);
      for (std::size_t k = 0; k < fl.joints.size(); ++k) {
        const int j = fl.joints[k];
        const int c = k + 1 < fl.joints.size() ? fl.joints[k + 1] : -1;
        const Vec3 d = c >= 0 ? normalized(s.R(c) - s.R(j)) : normalized(s.R(j) - s.R(s.parent(j)));
        Vec3 axis = cross(d, Vec3{0, -1, 0});  // bends towards the palm (palms face down at rest)
        if (norm(axis) < 1e-6) axis = {0, 0, 1};
        s.loc(t, j) = axis_angle(axis, (fl.pair == 0 ? 0.5 : 1.0) * curl);
      }
    }
    return;
  }
  if (fam == Family::quadruped || fam == Family::robot_legged) {
    const double ns = std::max<std::size_t>(1, rig.spine.size());
    double flex = 0;
    if (m == MotionType::run) flex = deg_to_rad(6 + 8 * st) * std::sin(w);
    const double bend = -plan.tr.yaw(tau + 0.1) + plan.tr.yaw(tau);  // lean into a turn
    spread_chain(rig.spine, rot_y(-bend * 2 / ns) * rot_x(flex / ns));
    const double nn = std::max<std::size_t>(1, rig.neck.size());
    double nod = moving ? deg_to_rad(3 + 4 * st) * std::sin(2 * w) : 0.0;
    double look = 0;
    if (m == MotionType::idle) {
      nod = deg_to_rad(10 * st) * (0.5 - 0.5 * std::cos(2 * pi * 0.1 * tau));
      look = deg_to_rad(10 + 20 * st) * std::sin(2 * pi * 0.12 * tau);
    }
    spread_chain(rig.neck, rot_y(look / nn) * rot_x(nod / nn));
    if (rig.head >= 0 && rig.head != rig.root) s.loc(t, rig.head) = rot_x(-nod * 0.5);
    if (rig.jaw >= 0) s.loc(t, rig.jaw) = rot_x(deg_to_rad(8 * st) * (0.5 + 0.5 * std::sin(2 * pi * 1.5 * tau)));
    const double nt = std::max<std::size_t>(1, rig.tail.size());
    const double wag_f = m == MotionType::idle ? 1.2 + st : std::max(1.0, 2 * plan.gait.freq);
    const double wag = deg_to_rad(6 + 14 * st) * (m == MotionType::idle ? 1.5 : 1.0);
    const double lift = deg_to_rad(-5 + 20 * st) / nt;  // positive raises a backward chain
    for (std::size_t k = 0; k < rig.tail.size(); ++k)
      s.loc(t, rig.tail[k]) = rot_y(wag / std::sqrt(nt) * std::sin(2 * pi * wag_f * tau - 0.7 * static_cast<double>(k))) *
                              rot_x(lift);
    for (const auto& e : rig.extras)
      for (int j : e.joints) s.loc(t, j) = rot_x(deg_to_rad(5) * std::sin(2 * pi * 0.7 * tau + (e.side == Side::left ? 0 : 2)));
    for (const auto& a : rig.arms)
      for (std::size_t k = 0; k < a.joints.size(); ++k)
        s.loc(t, a.joints[k]) = rot_x(deg_to_rad(k == 0 ? -20.0 : 15.0) + deg_to_rad(5) * std::sin(2 * pi * 0.4 * tau));
    return;
  }
  if (fam == Family::hexapod || fam == Family::spider || fam == Family::crab) {
    for (const auto& a : rig.antennae) {
      const double sx = a.side == Side::left ? 1 : -1;
      const double na = static_cast<double>(a.joints.size());
      for (std::size_t k = 0; k < a.joints.size(); ++k)
        s.loc(t, a.joints[k]) = rot_y(sx * deg_to_rad(10 + 10 * st) / na * std::sin(2 * pi * 0.8 * tau + sx + 0.5 * static_cast<double>(k))) *
                                rot_x(deg_to_rad(8) / na * std::sin(2 * pi * 0.5 * tau + static_cast<double>(k)));
    }
    for (std::size_t k = 0; k < rig.tail.size(); ++k)
      s.loc(t, rig.tail[k]) = rot_x(deg_to_rad(3 + 3 * st) * std::sin(2 * pi * (moving ? cyc : 0.3 * tau)) / (1.0 + static_cast<double>(k)));
    for (std::size_t c = 0; c < rig.claws.size(); ++c) {
      const Limb& cl = rig.claws[c];
      const double sx = cl.side == Side::left ? 1 : -1;
      const bool waving = m == MotionType::wave && (cl.side == Side::right) == (s.spec.turn <= 0);
      const double pinch = deg_to_rad(10 + 15 * st) * (0.5 + 0.5 * std::sin(2 * pi * (0.6 + 0.5 * st) * tau + sx));
      if (waving) {
        const double fw = 1.0 + 0.6 * sp;
        s.loc(t, cl.joints[0]) = rot_x(-deg_to_rad(50 + 25 * st)) * rot_y(sx * deg_to_rad(15));
        s.loc(t, cl.joints[1]) = rot_x(-deg_to_rad(20 + 20 * st) * (0.6 + 0.4 * std::sin(2 * pi * fw * tau)));
        s.loc(t, cl.joints[2]) = rot_y(sx * deg_to_rad(25) * std::sin(2 * pi * fw * tau));
      } else {
        s.loc(t, cl.joints[0]) = rot_x(-deg_to_rad(5 * st) * std::sin(2 * pi * 0.4 * tau));
        s.loc(t, cl.joints[2]) = rot_y(-sx * deg_to_rad(10));
      }
      s.loc(t, cl.joints[4]) = rot_x(pinch);
    }
    return;
  }
  if (fam == Family::bird) {
    // folded wings, head bob, tail bob
    for (const auto& wg : rig.wings) {
      const double sx = wg.side == Side::left ? 1 : -1;
      s.loc(t, wg.joints[0]) = rot_y(sx * deg_to_rad(80)) * rot_z(-sx * deg_to_rad(10));
      s.loc(t, wg.joints[1]) = rot_y(-sx * deg_to_rad(155));
      s.loc(t, wg.joints[2]) = rot_y(sx * deg_to_rad(150));
      if (m == MotionType::jump && tau > plan.t_off - 0.1 && tau < plan.t_land + 0.1) {
        const double q = std::sin(pi * std::clamp((tau - plan.t_off + 0.1) / (plan.t_land - plan.t_off + 0.2), 0.0, 1.0));
        s.loc(t, wg.joints[0]) = rot_y(sx * deg_to_rad(80 * (1 - q))) * rot_z(sx * deg_to_rad(40 * q * std::sin(2 * pi * 3 * tau)));
        s.loc(t, wg.joints[1]) = rot_y(-sx * deg_to_rad(155 * (1 - q)));
        s.loc(t, wg.joints[2]) = rot_y(sx * deg_to_rad(150 * (1 - q)));
      }
    }
    const double nn = std::max<std::size_t>(1, rig.neck.size());
    double bob = moving ? deg_to_rad(6 + 8 * st) * std::sin(2 * w) : 0.0;
    double peck = 0, look = 0;
    if (m == MotionType::idle) {
      const double q = std::fmod(tau * (0.4 + 0.3 * st), 1.0);
      peck = q > 0.7 ? deg_to_rad(25 + 20 * st) * std::sin(pi * (q - 0.7) / 0.3) : 0.0;
      look = deg_to_rad(30) * std::sin(2 * pi * 0.15 * tau);
    }
    for (std::size_t k = 0; k < rig.neck.size(); ++k)
      s.loc(t, rig.neck[k]) = rot_y(look / nn) * rot_x((bob + (k == 0 ? peck * 2 : -peck * 0.3)) / nn);
    if (rig.head >= 0) s.loc(t, rig.head) = rot_x(-bob * 0.5 / nn);
    for (std::size_t k = 0; k < rig.tail.size(); ++k) s.loc(t, rig.tail[k]) = rot_x(deg_to_rad(4) * std::sin(w + 1));
    return;
  }
}

// ---------------------------------------------------------------------------------------------
// Birds in the air
// ---------------------------------------------------------------------------------------------
inline void flight_clip(Synth& s) {
  const Rig& rig = s.rig;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed, BL = rig.body_length;
  const bool glide = m == MotionType::glide;
  const double v = (glide ? 4.0 : 3.0) * BL * sp / std::sqrt(BL / 0.4 + 0.5) * 1.5;
  double omega = s.spec.turn * (glide ? 0.8 : 0.5);
  if (glide && std::abs(omega) < 0.05) omega = 0;
  const Trajectory tr = arc_trajectory(v, omega, 0);
  const double alt = rig.height * s.U(1.5, 4.0);
  const double ff = std::clamp(2.8 / std::sqrt(BL / 0.3), 1.5, 3.2) * (0.85 + 0.15 * sp);
  const double amp = deg_to_rad(35 + 25 * st);
  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    const double ph = 2 * pi * ff * tau;
    Vec3 rp = tr.xz(tau);
    rp[1] = s.R(rig.root)[1] + alt + (glide ? 0.05 * BL * std::sin(2 * pi * 0.3 * tau) : 0.06 * BL * std::sin(ph + 1.2));
    s.rootp[static_cast<std::size_t>(t)] = rp;
    const double bank = -std::atan(v * omega / 9.81) * (glide ? 1.0 : 0.6);
    s.loc(t, rig.root) = rot_y(tr.yaw(tau)) * rot_z(-bank) * rot_x(deg_to_rad(glide ? -3 : -8));
    // wings
    for (const auto& wg : rig.wings) {
      const double sx = wg.side == Side::left ? 1 : -1;
      const std::size_t n = wg.joints.size();
      if (glide) {
        const double d = deg_to_rad(6 + 6 * st) + deg_to_rad(3) * std::sin(2 * pi * 0.5 * tau + sx);
        s.loc(t, wg.joints[0]) = rot_z(sx * d) * rot_y(sx * deg_to_rad(5));
        for (std::size_t k = 1; k < n; ++k) s.loc(t, wg.joints[k]) = rot_z(sx * deg_to_rad(2)) * rot_y(sx * deg_to_rad(4));
      } else {
        const double a0 = amp * std::sin(ph) + deg_to_rad(10);
        const double fold = std::max(0.0, std::cos(ph));  // upstroke folds the wing
        s.loc(t, wg.joints[0]) = rot_z(sx * a0) * rot_y(sx * deg_to_rad(10) * std::cos(ph));
        for (std::size_t k = 1; k < n; ++k)
          s.loc(t, wg.joints[k]) = rot_z(sx * 0.35 * amp * std::sin(ph - 0.6 * static_cast<double>(k))) *
                                   rot_y(sx * deg_to_rad(k == 1 ? -25.0 : 25.0) * fold);
      }
    }
    // neck forward, tail spread
    const double nn = std::max<std::size_t>(1, rig.neck.size());
    for (int j : rig.neck) s.loc(t, j) = rot_x(deg_to_rad(45) / nn);
    if (rig.head >= 0) s.loc(t, rig.head) = rot_x(-deg_to_rad(30));
    for (int j : rig.tail) s.loc(t, j) = rot_x(deg_to_rad(3) * std::sin(ph));
    s.fk(t);
    for (auto& g : s.legs) {
      const Mat3& Gr = s.G[static_cast<std::size_t>(rig.root)];
      const Vec3 tip = s.P[static_cast<std::size_t>(g.a)] + Gr * Vec3{0, -0.35 * rig.leg_length, -0.6 * rig.leg_length};
      s.solve_leg(t, g, tip, Gr);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Snakes: the body follows its own path (lateral undulation without sideways slip)
// ---------------------------------------------------------------------------------------------
inline void snake_clip(Synth& s) {
  const Rig& rig = s.rig;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed, SL = rig.body_length;
  const double lambda = SL * s.U(0.35, 0.6);
  const double A = lambda * (0.1 + 0.12 * st);
  double v = m == MotionType::idle ? 0.0 : 0.35 * SL * sp;
  double kappa = m == MotionType::turn ? (s.spec.turn >= 0 ? 1 : -1) * (1.0 + 1.5 * std::abs(s.spec.turn)) / SL
                                       : s.spec.turn * 0.6 / SL;
  if (m == MotionType::idle) kappa = 0;
  // centreline: an arc of curvature kappa from the origin facing +Z, plus a sine across it
  auto centre = [kappa](double u) -> std::pair<Vec3, Vec3> {  // point, unit normal (left)
    if (std::abs(kappa) < 1e-9) return {Vec3{0, 0, u}, Vec3{1, 0, 0}};
    const double th = kappa * u;
    const Vec3 p{(1 - std::cos(th)) / kappa, 0, std::sin(th) / kappa};
    return {p, Vec3{std::cos(th), 0, -std::sin(th)}};
  };
  auto path = [&](double u) {
    const auto [c, n] = centre(u);
    return c + n * (A * std::sin(2 * pi * u / lambda));
  };
  const double total = SL * 1.2;
  const std::vector<int>& body = rig.body;
  const Limb& chain = rig.extras.front();
  std::vector<double> seg;
  for (std::size_t k = 1; k < body.size(); ++k) seg.push_back(norm(s.R(body[k]) - s.R(body[k - 1])));
  const Vec3 tip_r = s.rest_site[static_cast<std::size_t>(chain.tip_site)];
  seg.push_back(norm(tip_r - s.R(body.back())));
  const double head_lift = m == MotionType::idle ? 0.0 : 0.0;
  (void)head_lift;
  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    const double u0 = v * tau;
    // sample the path behind the root densely and walk chord lengths
    const int nsamp = 24 * static_cast<int>(body.size()) + 50;
    std::vector<Vec3> samples;
    for (int i = 0; i <= nsamp; ++i) samples.push_back(path(u0 - total * i / nsamp));
    std::vector<Vec3> pts{samples[0]};
    std::size_t at = 0;
    for (double len : seg) {
      const Vec3 from = pts.back();
      Vec3 found = samples.back();
      for (std::size_t i = at + 1; i < samples.size(); ++i)
        if (norm(samples[i] - from) >= len) {
          const Vec3 a = samples[i - 1], b = samples[i];
          // solve |a + (b - a) x - from| = len for x in [0, 1]
          double lo = 0, hi = 1;
          for (int it = 0; it < 40; ++it) {
            const double mid = 0.5 * (lo + hi);
            if (norm(a + (b - a) * mid - from) < len) lo = mid;
            else hi = mid;
          }
          found = a + (b - a) * (0.5 * (lo + hi));
          at = i - 1;
          break;
        }
      pts.push_back(found);
    }
    s.rootp[static_cast<std::size_t>(t)] = pts[0];
    // each body joint points at the next point (rest direction -Z)
    Mat3 Gp = identity3();
    for (std::size_t k = 0; k < body.size(); ++k) {
      const Vec3 d = normalized(pts[k + 1] - pts[k]);
      const Vec3 rd = normalized((k + 1 < body.size() ? s.R(body[k + 1]) : tip_r) - s.R(body[k]));
      const Mat3 Gk = align(rd, Vec3{0, 1, 0}, d, Vec3{0, 1, 0});
      s.loc(t, body[k]) = transpose(Gp) * Gk;
      Gp = Gk;
    }
    // head looks along the path ahead, raised a little; idle sways
    if (rig.head >= 0) {
      const Vec3 ahead = normalized(path(u0 + 0.05 * SL) - pts[0]);
      const Mat3 Gr = s.loc(t, body[0]);
      const Vec3 hd = normalized(s.R(rig.head) - s.R(rig.root));
      Mat3 Gh = align(hd, Vec3{0, 1, 0}, v > 0 ? ahead : Gr * hd, Vec3{0, 1, 0});
      const double raise = deg_to_rad(8 + 12 * st) + (m == MotionType::idle ? deg_to_rad(10) * std::sin(2 * pi * 0.3 * tau) : 0.0);
      const double sway = m == MotionType::idle ? deg_to_rad(20 + 15 * st) * std::sin(2 * pi * 0.2 * tau) : 0.0;
      Gh = rot_y(sway) * Gh;
      s.loc(t, rig.head) = transpose(Gr) * Gh * rot_x(-raise);
    }
    if (rig.jaw >= 0) s.loc(t, rig.jaw) = rot_x(deg_to_rad(6) * (0.5 + 0.5 * std::sin(2 * pi * 0.7 * tau)));
  }
  // idle: breathe / shift the S-curve a little so the clip is not static
  if (m == MotionType::idle)
    for (int t = 0; t < s.T; ++t) {
      const double tau = s.time(t);
      for (std::size_t k = 1; k < body.size(); ++k)
        s.loc(t, body[k]) = s.loc(t, body[k]) * rot_y(deg_to_rad(1.5 + 2 * st) * std::sin(2 * pi * 0.25 * tau - 0.3 * static_cast<double>(k)));
    }
}

// ---------------------------------------------------------------------------------------------
// Fish: a travelling curvature wave along the body, fins beating
// ---------------------------------------------------------------------------------------------
inline void fish_clip(Synth& s) {
  const Rig& rig = s.rig;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed, FL = rig.body_length;
  const bool idle = m == MotionType::idle;
  const double v = idle ? 0.05 * FL : 1.2 * FL * sp;
  double omega = m == MotionType::turn ? (s.spec.turn >= 0 ? 1 : -1) * deg_to_rad(60 + 60 * std::abs(s.spec.turn)) * std::sqrt(sp)
                                       : s.spec.turn * 0.5;
  if (idle) omega = 0;
  const Trajectory tr = arc_trajectory(v, omega, 0);
  const double f = idle ? 0.6 : std::clamp(1.4 * std::sqrt(sp) / std::sqrt(FL / 0.5), 0.8, 3.0);
  const double A = deg_to_rad(idle ? 6 + 4 * st : 12 + 14 * st);
  const double depth = rig.height + FL * s.U(0.2, 0.8);
  const std::size_t nb = rig.body.size();
  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    const double ph = 2 * pi * f * tau;
    Vec3 rp = tr.xz(tau);
    rp[1] = s.R(rig.root)[1] + depth + 0.02 * FL * std::sin(2 * pi * 0.3 * tau);
    s.rootp[static_cast<std::size_t>(t)] = rp;
    const double head_yaw = 0.25 * A * std::sin(ph + 0.8);
    s.loc(t, rig.root) = rot_y(tr.yaw(tau) + head_yaw) * rot_x(deg_to_rad(2) * std::sin(2 * pi * 0.3 * tau));
    const double bias = -omega * 0.35 / static_cast<double>(nb);
    for (std::size_t k = 1; k < nb; ++k) {
      const double x = static_cast<double>(k) / static_cast<double>(nb - 1);
      const double amp = A * (0.3 + 0.9 * x) / std::sqrt(static_cast<double>(nb)) * 2.0;
      s.loc(t, rig.body[k]) = rot_y(amp * std::sin(ph - 2 * pi * 0.9 * x) + bias);
    }
    for (int j : rig.tail) s.loc(t, j) = rot_y(0.5 * A * std::sin(ph - 2 * pi * 1.0));
    for (const auto& fn : rig.fins) {
      const double sx = fn.side == Side::left ? 1 : fn.side == Side::right ? -1 : 0;
      for (std::size_t k = 0; k < fn.joints.size(); ++k) {
        if (sx != 0)
          s.loc(t, fn.joints[k]) = rot_z(sx * deg_to_rad(idle ? 15 + 10 * st : 8 + 6 * st) * std::sin(2 * pi * (idle ? 1.0 : f) * tau + 0.5 * static_cast<double>(k))) *
                                   rot_y(sx * deg_to_rad(10) * std::sin(ph));
        else
          s.loc(t, fn.joints[k]) = rot_z(deg_to_rad(5) * std::sin(ph + 1.0));
      }
    }
    if (rig.jaw >= 0) s.loc(t, rig.jaw) = rot_x(deg_to_rad(5 + 5 * st) * (0.5 + 0.5 * std::sin(2 * pi * 0.8 * tau)));
  }
}

// ---------------------------------------------------------------------------------------------
// Robot arms: joint-space trajectories (minimum jerk between poses, oscillations)
// ---------------------------------------------------------------------------------------------
inline void robot_arm_clip(Synth& s) {
  const Rig& rig = s.rig;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed;
  const auto& js = rig.arms.front().joints;
  const auto& ax = rig.arm_axes;
  const std::size_t n = js.size();
  // a pose: pan, lift, elbow, wrist pitches keep the tool roughly level
  auto home = [&](double lift, double elbow) {
    std::vector<double> q(n, 0.0);
    q[1] = lift;
    q[2] = elbow;
    double acc = lift + elbow;
    for (std::size_t k = 3; k < n; ++k)
      if (ax[k] == 0) {
        q[k] = std::clamp(deg_to_rad(90) - acc, -deg_to_rad(100), deg_to_rad(100)) * 0.5;
        acc += q[k];
      }
    return q;
  };
  if (ax[2] == 1) {  // 7-dof (alternating axes): treat joints 1 and 3 as lift and elbow
  }
  const std::size_t lift_j = 1, elbow_j = ax[2] == 0 ? 2 : 3;
  auto pose = [&](double pan, double lift, double elbow) {
    std::vector<double> q = home(0, 0);
    q[0] = pan;
    q[lift_j] = lift;
    q[elbow_j] = elbow;
    double acc = lift + elbow;
    for (std::size_t k = elbow_j + 1; k < n; ++k)
      if (ax[k] == 0) {
        q[k] = std::clamp(deg_to_rad(90) - acc, -deg_to_rad(100), deg_to_rad(100)) * 0.6;
        acc += q[k];
      }
    return q;
  };
  const double L0 = deg_to_rad(s.U(10, 35)), E0 = deg_to_rad(s.U(30, 70));
  std::vector<std::vector<double>> keys;
  std::vector<double> key_t;
  const double dur = s.T * s.dt;
  if (m == MotionType::reach) {
    const int nk = 2 + static_cast<int>(s.rng.below(2));
    keys.push_back(pose(0, L0, E0));
    key_t.push_back(0);
    for (int k = 1; k <= nk; ++k) {
      const double lift = deg_to_rad(s.U(15, 60)), elbow = deg_to_rad(s.U(20, 100 - 0.0)) * 0.9;
      const double e = std::min(elbow, deg_to_rad(105) - lift);
      keys.push_back(pose(deg_to_rad(s.U(-70, 70)), lift, std::max(deg_to_rad(10), e)));
      key_t.push_back(dur * k / (nk + 1));
    }
    keys.push_back(pose(0, L0, E0));
    key_t.push_back(dur);
  }
  const double turn_total = (s.spec.turn >= 0 ? 1 : -1) * deg_to_rad(90 + 90 * std::min(1.0, std::abs(s.spec.turn)));
  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    std::vector<double> q;
    if (m == MotionType::reach) {
      std::size_t k = 0;
      while (k + 2 < key_t.size() && tau > key_t[k + 1]) ++k;
      const double x = min_jerk((tau - key_t[k]) / (key_t[k + 1] - key_t[k]) * (1.0 + 0.3 * (sp - 1)));
      q.resize(n);
      for (std::size_t i = 0; i < n; ++i) q[i] = keys[k][i] + (keys[k + 1][i] - keys[k][i]) * x;
    } else if (m == MotionType::wave) {
      const double fw = 0.6 + 0.5 * sp;
      const double wv = std::sin(2 * pi * fw * tau);
      q = pose(deg_to_rad(20 + 20 * st) * wv, deg_to_rad(5), deg_to_rad(10 + 10 * st));
      for (std::size_t k = elbow_j + 1; k < n; ++k)
        if (ax[k] == 0) q[k] = deg_to_rad(25 + 20 * st) * std::sin(2 * pi * fw * tau + 0.8);
    } else if (m == MotionType::turn) {
      const double x = min_jerk(std::min(1.0, tau / (dur * std::clamp(0.9 / sp, 0.4, 1.0))));
      q = pose(turn_total * x, L0 + deg_to_rad(5) * std::sin(pi * x), E0);
    } else {  // idle
      q = pose(deg_to_rad(3 + 4 * st) * std::sin(2 * pi * 0.1 * tau), L0 + deg_to_rad(2) * std::sin(2 * pi * 0.17 * tau),
               E0 + deg_to_rad(3) * std::sin(2 * pi * 0.13 * tau + 1));
    }
    s.rootp[static_cast<std::size_t>(t)] = s.R(rig.root);
    for (std::size_t k = 0; k < n; ++k) s.loc(t, js[k]) = ax[k] == 0 ? rot_x(q[k]) : rot_y(q[k]);
  }
}

}  // namespace samor::zoo::detail
