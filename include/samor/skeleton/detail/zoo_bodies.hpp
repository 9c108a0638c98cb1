// SPDX-License-Identifier: MIT
// Skeleton builders of the procedural zoo: one randomized body plan per family. Each builds
// a rest pose in global coordinates (Y up, facing +Z, +X = the character's left, metres),
// which finish() turns into a samor::Skeleton: joints in depth-first file order, feet on the
// floor (lowest rest point at y = 0), an End Site on every leaf, a random rotation order and
// names in a random convention.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/random.hpp>
#include <samor/skeleton/detail/zoo_naming.hpp>
#include <samor/skeleton/detail/zoo_types.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor::zoo::detail {

struct Builder {
  explicit Builder(Rng& r) : rng(r) {}
  Rng& rng;
  std::vector<Vec3> pos;  // rest global positions
  std::vector<int> parents;
  std::vector<Sem> sems;
  std::vector<std::pair<int, Vec3>> sites;  // parent, global position

  double U(double a, double b) { return rng.uniform(a, b); }
  int I(int a, int b) { return a + static_cast<int>(rng.below(static_cast<std::uint64_t>(b - a + 1))); }
  bool chance(double p) { return rng.uniform() < p; }
  template <class T>
  const T& pick(const std::vector<T>& v) { return v[static_cast<std::size_t>(rng.below(v.size()))]; }

  int add(int parent, Sem s, const Vec3& p) {
    parents.push_back(parent);
    pos.push_back(p);
    sems.push_back(std::move(s));
    return static_cast<int>(pos.size()) - 1;
  }
  int site(int parent, const Vec3& p) {
    sites.emplace_back(parent, p);
    return static_cast<int>(sites.size()) - 1;
  }
  const Vec3& at(int j) const { return pos[static_cast<std::size_t>(j)]; }
};

inline Sem S(Side side, std::vector<std::string> words, int index = 0, bool always_number = true) {
  Sem s;
  s.side = side;
  s.words = std::move(words);
  s.index = index;
  s.always_number = always_number;
  return s;
}
inline Side side_of(double sx) { return sx > 0 ? Side::left : Side::right; }

struct Weighted {
  Naming naming;
  double weight;
};

inline void remap_rig(Rig& rig, const std::vector<int>& jmap, const std::vector<int>& smap) {
  auto J = [&](int& j) {
    if (j >= 0) j = jmap[static_cast<std::size_t>(j)];
  };
  auto V = [&](std::vector<int>& v) {
    for (auto& j : v) J(j);
  };
  J(rig.root);
  J(rig.head);
  J(rig.jaw);
  V(rig.spine);
  V(rig.neck);
  V(rig.tail);
  V(rig.body);
  for (auto* ls : {&rig.legs, &rig.arms, &rig.wings, &rig.fins, &rig.antennae, &rig.fingers, &rig.claws, &rig.extras})
    for (auto& l : *ls) {
      V(l.joints);
      if (l.tip_site >= 0) l.tip_site = smap[static_cast<std::size_t>(l.tip_site)];
    }
}

/// Turns a built rest pose into the character.
inline Character finish(Builder& b, Family family, Rig rig, std::string noun, std::vector<std::string> traits,
                        const std::vector<Weighted>& conventions) {
  const int n = static_cast<int>(b.pos.size());
  // End Sites on leaves that have none: continue the last bone by a third.
  {
    std::vector<bool> has_child(static_cast<std::size_t>(n), false), has_site(static_cast<std::size_t>(n), false);
    for (int j = 0; j < n; ++j)
      if (b.parents[static_cast<std::size_t>(j)] >= 0) has_child[static_cast<std::size_t>(b.parents[static_cast<std::size_t>(j)])] = true;
    for (auto& s : b.sites) has_site[static_cast<std::size_t>(s.first)] = true;
    double floor_y = 1e300;
    for (auto& p : b.pos) floor_y = std::min(floor_y, p[1]);
    for (auto& s : b.sites) floor_y = std::min(floor_y, s.second[1]);
    for (int j = 0; j < n; ++j)
      if (!has_child[static_cast<std::size_t>(j)] && !has_site[static_cast<std::size_t>(j)]) {
        const int p = b.parents[static_cast<std::size_t>(j)];
        Vec3 d = p >= 0 ? (b.at(j) - b.at(p)) * 0.33 : Vec3{0, 0.05, 0};
        if (norm(d) < 1e-9) d = {0, 0.01, 0};
        Vec3 e = b.at(j) + d;
        e[1] = std::max(e[1], floor_y);  // an added End Site never sets the floor
        b.site(j, e);
      }
  }
  // Floor: lowest rest point at y = 0.
  double ymin = 1e300;
  for (auto& p : b.pos) ymin = std::min(ymin, p[1]);
  for (auto& s : b.sites) ymin = std::min(ymin, s.second[1]);
  for (auto& p : b.pos) p[1] -= ymin;
  for (auto& s : b.sites) s.second[1] -= ymin;
  // Depth-first order (children in insertion order), as a BVH file lists them.
  std::vector<std::vector<int>> kids(static_cast<std::size_t>(n));
  int root = -1;
  for (int j = 0; j < n; ++j) {
    const int p = b.parents[static_cast<std::size_t>(j)];
    if (p < 0) root = j;
    else kids[static_cast<std::size_t>(p)].push_back(j);
  }
  std::vector<int> order;
  std::vector<int> stack{root};
  while (!stack.empty()) {
    const int j = stack.back();
    stack.pop_back();
    order.push_back(j);
    const auto& k = kids[static_cast<std::size_t>(j)];
    for (auto it = k.rbegin(); it != k.rend(); ++it) stack.push_back(*it);
  }
  std::vector<int> jmap(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) jmap[static_cast<std::size_t>(order[static_cast<std::size_t>(i)])] = i;
  // End Sites sorted by their parent's new index (stable).
  std::vector<int> sorder(b.sites.size());
  std::iota(sorder.begin(), sorder.end(), 0);
  std::stable_sort(sorder.begin(), sorder.end(), [&](int a, int c) {
    return jmap[static_cast<std::size_t>(b.sites[static_cast<std::size_t>(a)].first)] <
           jmap[static_cast<std::size_t>(b.sites[static_cast<std::size_t>(c)].first)];
  });
  std::vector<int> smap(b.sites.size());
  for (std::size_t i = 0; i < sorder.size(); ++i) smap[static_cast<std::size_t>(sorder[i])] = static_cast<int>(i);
  remap_rig(rig, jmap, smap);

  // Convention and rotation order.
  double total = 0;
  for (auto& c : conventions) total += c.weight;
  double r = b.U(0, total);
  Naming naming = conventions.back().naming;
  for (auto& c : conventions) {
    if (r < c.weight) {
      naming = c.naming;
      break;
    }
    r -= c.weight;
  }
  NamingStyle style;
  style.naming = naming;
  style.short_side = b.chance(0.35);
  style.pad = b.chance(0.7) ? 2 : 1;
  style.bone_style = b.chance(0.5);
  static const std::array<std::array<int, 3>, 6> orders = {
      {{2, 0, 1}, {2, 1, 0}, {0, 1, 2}, {1, 0, 2}, {1, 2, 0}, {0, 2, 1}}};  // ZXY ZYX XYZ YXZ YZX XZY
  static const double order_w[6] = {4, 3, 3, 1, 1, 1};
  double ro = b.U(0, 13);
  int oi = 0;
  while (oi < 5 && ro >= order_w[oi]) ro -= order_w[oi++];
  const auto& ax = orders[static_cast<std::size_t>(oi)];
  std::vector<Channel> rot;
  for (int a : ax) rot.push_back(static_cast<Channel>(3 + a));

  Character c;
  c.family = family;
  c.naming = naming_name(naming);
  c.noun = std::move(noun);
  c.traits = std::move(traits);
  Skeleton& sk = c.skeleton;
  for (int i = 0; i < n; ++i) {
    const int j = order[static_cast<std::size_t>(i)];
    const int p = b.parents[static_cast<std::size_t>(j)];
    sk.names.push_back(format_name(b.sems[static_cast<std::size_t>(j)], style, i));
    sk.parents.push_back(p >= 0 ? jmap[static_cast<std::size_t>(p)] : -1);
    sk.offsets.push_back(p >= 0 ? b.at(j) - b.at(p) : b.at(j));
    std::vector<Channel> ch;
    if (p < 0) ch = {Channel::x_position, Channel::y_position, Channel::z_position};
    ch.insert(ch.end(), rot.begin(), rot.end());
    sk.channels.push_back(ch);
  }
  for (int si : sorder) {
    const auto& s = b.sites[static_cast<std::size_t>(si)];
    sk.end_sites.push_back({jmap[static_cast<std::size_t>(s.first)], s.second - b.at(s.first)});
  }
  // Unique names.
  for (std::size_t i = 0; i < sk.names.size(); ++i)
    for (std::size_t k = 0; k < i; ++k)
      if (sk.names[k] == sk.names[i]) {
        sk.names[i] += "_" + std::to_string(i);
        break;
      }
  // Extents.
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  auto grow = [&](const Vec3& p) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], p[static_cast<std::size_t>(a)]);
      hi[a] = std::max(hi[a], p[static_cast<std::size_t>(a)]);
    }
  };
  for (auto& p : b.pos) grow(p);
  for (auto& s : b.sites) grow(s.second);
  rig.width = hi[0] - lo[0];
  rig.height = hi[1] - lo[1];
  rig.length = hi[2] - lo[2];
  c.rig = std::move(rig);
  sk.validate();
  return c;
}

// ---------------------------------------------------------------------------------------------
// Humans
// ---------------------------------------------------------------------------------------------
inline Character build_biped(Rng& rng, bool fingers) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const bool child = b.chance(0.12);
  const double H = child ? b.U(1.0, 1.35) : b.U(1.5, 1.95);
  const double LL = H * b.U(0.5, 0.55);
  const double ah = H * b.U(0.04, 0.05);
  const double hipx = H * b.U(0.045, 0.06);
  const double thigh = (LL - ah) * b.U(0.48, 0.53);
  const int root = b.add(-1, S(C, {"hips"}), {0, LL + 0.02 * H, 0});
  rig.root = root;
  const int nS = b.I(1, 4);
  const double y0 = LL + 0.02 * H, ynb = H * b.U(0.8, 0.83);
  int chest = root;
  for (int k = 1; k <= nS; ++k) {
    const double f = static_cast<double>(k) / (nS + 1);
    chest = b.add(chest, S(C, {"spine"}, k, false), {0, y0 + (ynb - y0) * f, -0.01 * H * std::sin(pi * f)});
    rig.spine.push_back(chest);
  }
  const int nN = b.I(1, 2);
  int nk = chest;
  for (int k = 1; k <= nN; ++k) {
    nk = b.add(nk, S(C, {"neck"}, k, false), {0, ynb + 0.03 * H * (k - 1), 0.005 * H * k});
    rig.neck.push_back(nk);
  }
  const int head = b.add(nk, S(C, {"head"}), {0, H * b.U(0.865, 0.885), 0.015 * H});
  rig.head = head;
  if (b.chance(0.3)) b.add(head, S(C, {"headend"}), {0, H, 0.02 * H});
  else b.site(head, {0, H, 0.02 * H});
  const bool tpose = b.chance(0.6);
  const double aang = deg_to_rad(b.U(30, 50));
  const bool clav = b.chance(0.8), meta = b.chance(0.3), hipj = b.chance(0.25), toe = b.chance(0.7);
  const double ua = H * b.U(0.17, 0.19), fa = H * b.U(0.14, 0.16), shx = H * b.U(0.09, 0.11);
  for (double sx : {1.0, -1.0}) {
    const Side sd = side_of(sx);
    const Vec3 dir = tpose ? Vec3{sx, 0, 0} : Vec3{sx * std::cos(aang), -std::sin(aang), 0};
    Limb arm;
    arm.side = sd;
    int par = chest;
    if (clav) {
      par = b.add(par, S(sd, {"clavicle"}), {sx * 0.02 * H, ynb - 0.025 * H, 0.01 * H});
      arm.joints.push_back(par);
      arm.ik = 1;
    }
    const Vec3 sh{sx * shx, ynb - 0.03 * H, 0};
    const int up = b.add(par, S(sd, {"upperarm"}), sh);
    const int fo = b.add(up, S(sd, {"forearm"}), sh + dir * ua);
    const Vec3 wr = sh + dir * (ua + fa);
    const int hd = b.add(fo, S(sd, {"hand"}), wr);
    arm.joints.insert(arm.joints.end(), {up, fo, hd});
    rig.arms.push_back(arm);
    if (!fingers) {
      b.site(hd, wr + dir * (0.09 * H));
      continue;
    }
    const Vec3 fwd{0, 0, 1};
    const char* names[] = {"fthumb", "findex", "fmiddle", "fring", "fpinky"};
    const double zoff[] = {0.02, 0.015, 0.004, -0.007, -0.017};
    const double lenf[] = {1.0, 1.0, 1.08, 1.0, 0.8};
    for (int f = 0; f < 5; ++f) {
      Limb fl;
      fl.side = sd;
      fl.pair = f;
      Vec3 d = f == 0 ? normalized(dir * 0.6 + Vec3{0, -0.2, 0.75}) : dir;
      Vec3 p = f == 0 ? wr + dir * (0.015 * H) + Vec3{0, -0.008 * H, zoff[0] * H}
                      : wr + dir * (0.045 * H) + fwd * (zoff[f] * H);
      int par2 = hd;
      int idx = 1;
      if (meta && f > 0) {
        par2 = b.add(par2, S(sd, {names[f]}, idx++), wr + dir * (0.01 * H) + fwd * (zoff[f] * H * 0.6));
        fl.joints.push_back(par2);
      }
      const double seg[] = {0.025, 0.018, 0.014};
      for (int s = 0; s < 3; ++s) {
        par2 = b.add(par2, S(sd, {names[f]}, idx++), p);
        fl.joints.push_back(par2);
        p = p + d * (seg[s] * H * lenf[f]);
      }
      b.site(par2, p);
      rig.fingers.push_back(fl);
    }
  }
  for (double sx : {1.0, -1.0}) {
    const Side sd = side_of(sx);
    Limb leg;
    leg.side = sd;
    leg.pole = {0, 0, 1};
    int par = root;
    if (hipj) {
      par = b.add(par, S(sd, {"hipjoint"}), {sx * hipx * 0.4, LL + 0.01 * H, 0});
      leg.joints.push_back(par);
      leg.ik = 1;
    }
    const int up = b.add(par, S(sd, {"upperleg"}), {sx * hipx, LL, 0});
    const int lo = b.add(up, S(sd, {"lowerleg"}), {sx * hipx, LL - thigh, 0.004 * H});
    const int ft = b.add(lo, S(sd, {"foot"}), {sx * hipx, ah, 0});
    leg.joints.insert(leg.joints.end(), {up, lo, ft});
    const double fl = H * b.U(0.095, 0.11);
    if (toe) {
      const int tj = b.add(ft, S(sd, {"toe"}), {sx * hipx * 1.05, 0.012 * H, fl});
      leg.joints.push_back(tj);
      leg.tip_site = b.site(tj, {sx * hipx * 1.05, 0, fl + 0.04 * H});
    } else {
      leg.tip_site = b.site(ft, {sx * hipx * 1.05, 0, fl + 0.04 * H});
    }
    rig.legs.push_back(leg);
  }
  rig.leg_length = LL;
  rig.stride_ref = 0.75 * LL;
  rig.body_length = LL;
  std::vector<std::string> traits;
  if (H > 1.85) traits.push_back("tall");
  if (H < 1.6 && !child) traits.push_back("short");
  if (!child && b.chance(0.3)) traits.push_back(b.pick(std::vector<std::string>{"young", "slim", "stocky", "old"}));
  const std::string noun = child ? "child" : b.pick(std::vector<std::string>{"person", "man", "woman", "humanoid"});
  return finish(b, fingers ? Family::biped_fingers : Family::biped, rig, noun, traits,
                {{Naming::mixamo, 3},
                 {Naming::camel, 2},
                 {Naming::bip01, 2},
                 {Naming::bip01_underscore, 1},
                 {Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::rigify_def, 1},
                 {Naming::org_prefix, 1},
                 {Naming::bn_prefix, 1},
                 {Naming::smpl, 1},
                 {Naming::smpl_lower, 1},
                 {Naming::numbered, 0.3}});
}

// ---------------------------------------------------------------------------------------------
// Quadrupeds
// ---------------------------------------------------------------------------------------------
struct QuadSpecies {
  const char* name;
  double bl0, bl1, leg0, leg1, neck, neck_deg, tail0, tail1;
  int tn0, tn1;
  double head, meta;
};

/// A leg built from (y, z) directions and length fractions, scaled so it reaches the floor.
inline std::vector<Vec3> leg_points(const Vec3& hip, double height, double sx, const std::vector<std::array<double, 3>>& segs,
                                    double splay) {
  // segs: {dir_y, dir_z, fraction}; returns the joint points after hip (the last is the tip)
  double vy = 0;
  for (auto& s : segs) vy += -s[0] * s[2];
  const double k = height / vy;
  std::vector<Vec3> pts;
  Vec3 p = hip;
  for (auto& s : segs) {
    p = p + Vec3{sx * splay * s[2] * k, s[0] * s[2] * k, s[1] * s[2] * k};
    pts.push_back(p);
  }
  pts.back()[1] = 0;
  return pts;
}

inline Character build_quadruped(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  static const QuadSpecies sp[] = {
      {"dog", 0.5, 0.9, 0.8, 1.0, 0.35, 40, 0.6, 0.9, 3, 10, 0.3, 0.28},
      {"cat", 0.35, 0.5, 0.7, 0.8, 0.25, 35, 0.8, 1.0, 6, 14, 0.25, 0.3},
      {"horse", 1.1, 1.5, 1.05, 1.2, 0.6, 50, 0.45, 0.55, 2, 6, 0.45, 0.36},
      {"deer", 0.9, 1.2, 1.0, 1.2, 0.55, 55, 0.1, 0.15, 1, 2, 0.33, 0.38},
      {"bear", 1.2, 1.8, 0.5, 0.6, 0.3, 15, 0.06, 0.1, 1, 1, 0.3, 0.15},
      {"fox", 0.5, 0.75, 0.65, 0.8, 0.3, 35, 0.8, 1.0, 4, 10, 0.28, 0.3},
      {"wolf", 0.9, 1.2, 0.8, 0.95, 0.35, 35, 0.5, 0.6, 3, 8, 0.3, 0.28},
  };
  const QuadSpecies& s = sp[rng.below(7)];
  const double BL = b.U(s.bl0, s.bl1);
  const double hh = BL * b.U(s.leg0, s.leg1);
  const double hs = hh * b.U(0.95, 1.05);
  const double w = BL * b.U(0.1, 0.14);
  const int root = b.add(-1, S(C, {"hips"}), {0, hh + 0.06 * BL, 0});
  rig.root = root;
  const int nS = b.I(2, 6);
  int chest = root;
  const Vec3 c0{0, hh + 0.06 * BL, 0}, c1{0, hs + 0.08 * BL, BL};
  for (int k = 1; k <= nS; ++k) {
    const double f = static_cast<double>(k) / nS;
    chest = b.add(chest, S(C, {"spine"}, k, false), c0 + (c1 - c0) * f + Vec3{0, 0.03 * BL * std::sin(pi * f), 0});
    rig.spine.push_back(chest);
  }
  // neck and head
  const int nN = s.neck > 0.5 ? b.I(3, 6) : b.I(1, 4);
  const double NL = BL * s.neck * b.U(0.85, 1.15), na = deg_to_rad(s.neck_deg + b.U(-8, 8));
  const Vec3 nd{0, std::sin(na), std::cos(na)};
  int nk = chest;
  Vec3 p = c1 + Vec3{0, 0.02 * BL, 0.05 * BL};
  for (int k = 1; k <= nN; ++k) {
    nk = b.add(nk, S(C, {"neck"}, k, false), p);
    rig.neck.push_back(nk);
    p = p + nd * (NL / nN);
  }
  const double HL = BL * s.head * b.U(0.85, 1.15);
  const int head = b.add(nk, S(C, {"head"}), p);
  rig.head = head;
  b.site(head, p + Vec3{0, -0.35, 0.94} * HL);
  if (b.chance(0.35)) {
    rig.jaw = b.add(head, S(C, {"jaw"}), p + Vec3{0, -0.15, 0.3} * HL);
    b.site(rig.jaw, p + Vec3{0, -0.3, 0.85} * HL);
  }
  if (b.chance(0.4))
    for (double sx : {1.0, -1.0}) {
      const int ear = b.add(head, S(side_of(sx), {"ear"}), p + Vec3{sx * 0.25, 0.25, -0.05} * HL);
      b.site(ear, p + Vec3{sx * 0.3, 0.55, -0.1} * HL);
      Limb e;
      e.joints = {ear};
      e.side = side_of(sx);
      rig.extras.push_back(e);
    }
  // tail
  const int nT = b.I(s.tn0, s.tn1);
  const double TL = BL * b.U(s.tail0, s.tail1);
  double droop = deg_to_rad(b.U(-15, 35));
  const double ty = hh + 0.08 * BL;
  if (TL * std::sin(droop) > 0.6 * ty) droop = std::asin(0.6 * ty / TL);
  Vec3 tp{0, ty, -0.12 * BL};
  const Vec3 td{0, -std::sin(droop), -std::cos(droop)};
  int tj = root;
  for (int k = 1; k <= nT; ++k) {
    tj = b.add(tj, S(C, {"tail"}, k), tp);
    rig.tail.push_back(tj);
    tp = tp + td * (TL / nT);
  }
  if (nT > 0) b.site(tj, tp);
  // legs: front pair first
  const bool scap = b.chance(0.7), paw = b.chance(0.7), hipj = b.chance(0.3);
  const double m = s.meta;
  for (int pair = 0; pair < 2; ++pair)
    for (double sx : {1.0, -1.0}) {
      const Side sd = side_of(sx);
      Limb leg;
      leg.side = sd;
      leg.pair = pair;
      int par = pair == 0 ? chest : root;
      if (pair == 0) {
        leg.pole = {0, 0, -1};
        if (scap) {
          par = b.add(par, S(sd, {"clavicle"}), {sx * 0.7 * w, hs + 0.1 * BL, BL - 0.04 * BL});
          leg.joints.push_back(par);
          leg.ik = 1;
        }
        const Vec3 sh{sx * w, hs, BL + 0.02 * BL};
        const double a1 = deg_to_rad(35), a2 = deg_to_rad(5), a3 = deg_to_rad(12);
        auto pts = leg_points(sh, hs, sx, {{-std::cos(a1), -std::sin(a1), 0.36}, {-std::cos(a2), std::sin(a2), 0.62 - m},
                                           {-std::cos(a3), std::sin(a3), m}, {-0.25, 0.97, 0.07}},
                              0.02);
        const int up = b.add(par, S(sd, {"upperarm"}), sh);
        const int fo = b.add(up, S(sd, {"forearm"}), pts[0]);
        const int hd = b.add(fo, S(sd, {"hand"}), pts[1]);
        leg.joints.insert(leg.joints.end(), {up, fo, hd});
        if (paw) {
          const int pw = b.add(hd, S(sd, {"paw"}), pts[2]);
          leg.joints.push_back(pw);
          leg.tip_site = b.site(pw, pts[3]);
        } else {
          leg.tip_site = b.site(hd, pts[3]);
        }
      } else {
        leg.pole = {0, 0, 1};
        if (hipj) {
          par = b.add(par, S(sd, {"hipjoint"}), {sx * 0.6 * w, hh + 0.03 * BL, 0});
          leg.joints.push_back(par);
          leg.ik = 1;
        }
        const Vec3 hp{sx * w, hh, 0};
        const double a1 = deg_to_rad(30), a2 = deg_to_rad(40), a3 = deg_to_rad(10);
        auto pts = leg_points(hp, hh, sx, {{-std::cos(a1), std::sin(a1), 0.36}, {-std::cos(a2), -std::sin(a2), 0.42},
                                           {-std::cos(a3), std::sin(a3), m}, {-0.25, 0.97, 0.07}},
                              0.02);
        const int up = b.add(par, S(sd, {"upperleg"}), hp);
        const int lo = b.add(up, S(sd, {"lowerleg"}), pts[0]);
        const int hk = b.add(lo, S(sd, {"horselink"}), pts[1]);
        leg.joints.insert(leg.joints.end(), {up, lo, hk});
        if (paw) {
          const int pw = b.add(hk, S(sd, {"foot"}), pts[2]);
          leg.joints.push_back(pw);
          leg.tip_site = b.site(pw, pts[3]);
        } else {
          leg.tip_site = b.site(hk, pts[3]);
        }
      }
      rig.legs.push_back(leg);
    }
  rig.leg_length = hh;
  rig.stride_ref = 0.55 * hh;
  rig.body_length = BL;
  std::vector<std::string> traits;
  if (TL > 0.75 * BL && nT > 0) traits.push_back("long-tailed");
  if (BL < 0.5) traits.push_back("small");
  if (BL > 1.3) traits.push_back("large");
  if (s.neck > 0.5) traits.push_back("long-necked");
  return finish(b, Family::quadruped, rig, s.name, traits,
                {{Naming::bip01, 2},
                 {Naming::bip01_underscore, 1},
                 {Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::camel, 1},
                 {Naming::bn_prefix, 2},
                 {Naming::rigify_def, 1},
                 {Naming::org_prefix, 1},
                 {Naming::numbered, 0.3}});
}

// ---------------------------------------------------------------------------------------------
// Arthropods: a generic radial leg (coxa, optional trochanter, femur up, tibia down to reach
// the floor, tarsal segments), and insects, spiders and crabs built from it.
// ---------------------------------------------------------------------------------------------
struct RadialLeg {
  double coxa, troch;  // lengths (0: no trochanter)
  double femur, femur_up_deg, tibia_down_deg;
  std::vector<std::array<double, 2>> tarsi;  // {length, down angle deg}
};

inline Limb add_radial_leg(Builder& b, Rig& rig, int parent, const Vec3& attach, double radial_deg, double sx, int pair,
                           const RadialLeg& g, const std::vector<std::vector<std::string>>& words) {
  // words: per segment (coxa, trochanter, femur, tibia, tarsus...) the words of its joint
  const Side sd = side_of(sx);
  const double a = deg_to_rad(radial_deg);
  const Vec3 r{sx * std::cos(a), 0, std::sin(a)};
  const Vec3 up{0, 1, 0};
  Limb leg;
  leg.side = sd;
  leg.pair = pair;
  leg.pole = {0, 1, 0};
  std::size_t wi = 0;
  auto W = [&](int idx) {
    Sem s = S(sd, words[std::min(wi, words.size() - 1)], idx);
    ++wi;
    return s;
  };
  Vec3 p = attach;
  int j = b.add(parent, W(0), p);
  leg.joints.push_back(j);
  p = p + r * g.coxa;
  if (g.troch > 0) {
    j = b.add(j, W(0), p);
    leg.joints.push_back(j);
    p = p + r * g.troch;
  } else {
    ++wi;
  }
  leg.ik = static_cast<int>(leg.joints.size());
  const double fu = deg_to_rad(g.femur_up_deg), td = deg_to_rad(g.tibia_down_deg);
  j = b.add(j, W(0), p);
  leg.joints.push_back(j);
  p = p + r * (g.femur * std::cos(fu)) + up * (g.femur * std::sin(fu));
  // tibia length so that the tip reaches y = 0
  double drop = 0;
  for (auto& t : g.tarsi) drop += t[0] * std::sin(deg_to_rad(t[1]));
  const double tib = std::max(0.2 * g.femur, (p[1] - drop) / std::sin(td));
  j = b.add(j, W(0), p);
  leg.joints.push_back(j);
  p = p + r * (tib * std::cos(td)) - up * (tib * std::sin(td));
  for (std::size_t t = 0; t < g.tarsi.size(); ++t) {
    const bool numbered = words.size() < 4 + g.tarsi.size() + 1 && g.tarsi.size() > 1;  // one word for all tarsi
    j = b.add(j, W(numbered ? static_cast<int>(t + 1) : 0), p);
    leg.joints.push_back(j);
    const double ta = deg_to_rad(g.tarsi[t][1]);
    p = p + r * (g.tarsi[t][0] * std::cos(ta)) - up * (g.tarsi[t][0] * std::sin(ta));
  }
  p[1] = std::max(0.0, p[1]);
  leg.tip_site = b.site(j, p);
  rig.legs.push_back(leg);
  return leg;
}

inline double radial_reach(const Builder& b, const Limb& l) {
  const Vec3 h = b.at(l.joints[static_cast<std::size_t>(l.ik)]);
  const Vec3 t = b.sites[static_cast<std::size_t>(l.tip_site)].second;
  return std::hypot(t[0] - h[0], t[2] - h[2]);
}

inline std::vector<Weighted> arthropod_conventions() {
  return {{Naming::snake_case, 2}, {Naming::blender, 2}, {Naming::camel, 1},      {Naming::bn_prefix, 1},
          {Naming::org_prefix, 1}, {Naming::bip01, 1},   {Naming::rigify_def, 1}, {Naming::numbered, 0.5}};
}

inline void add_antenna(Builder& b, Rig& rig, int parent, const Vec3& at, const Vec3& dir, double len, int n, double sx,
                        const std::string& word) {
  Limb a;
  a.side = side_of(sx);
  int j = parent;
  Vec3 p = at;
  for (int k = 1; k <= n; ++k) {
    j = b.add(j, S(a.side, {word}, n > 1 ? k : 0), p);
    a.joints.push_back(j);
    p = p + dir * (len / n);
  }
  a.tip_site = b.site(j, p);
  rig.antennae.push_back(a);
}

inline Character build_hexapod(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const double BL = b.U(0.03, 0.12);
  const double h = BL * b.U(0.12, 0.22);
  const int root = b.add(-1, S(C, {"thorax"}), {0, h, 0});
  rig.root = root;
  const int head = b.add(root, S(C, {"head"}), {0, h + 0.02 * BL, 0.22 * BL});
  rig.head = head;
  b.site(head, {0, h + 0.01 * BL, 0.32 * BL});
  if (b.chance(0.85)) {
    const int n = b.I(2, 4);
    const double len = BL * b.U(0.35, 0.7);
    for (double sx : {1.0, -1.0})
      add_antenna(b, rig, head, {sx * 0.03 * BL, h + 0.04 * BL, 0.28 * BL}, normalized(Vec3{sx * 0.4, 0.45, 0.8}), len, n, sx,
                  "antenna");
  }
  if (b.chance(0.4))
    for (double sx : {1.0, -1.0}) {
      const int mj = b.add(head, S(side_of(sx), {"mandible"}), {sx * 0.02 * BL, h, 0.3 * BL});
      b.site(mj, {sx * 0.005 * BL, h - 0.01 * BL, 0.36 * BL});
    }
  const int nA = b.I(1, 4);
  int aj = root;
  Vec3 ap{0, h + 0.01 * BL, -0.12 * BL};
  for (int k = 1; k <= nA; ++k) {
    aj = b.add(aj, S(C, {"abdomen"}, nA > 1 ? k : 0), ap);
    rig.tail.push_back(aj);
    ap = ap + Vec3{0, -0.03 * BL / nA, -0.5 * BL / nA};
  }
  b.site(aj, ap);
  const bool pairwords = b.chance(0.5), troch = b.chance(0.3);
  const int ntars = b.I(1, 2);
  static const char* pw[] = {"front", "mid", "hind"};
  const double zs[] = {0.12, 0.0, -0.12}, ang[] = {b.U(35, 55), b.U(-10, 10), b.U(-60, -40)};
  const double fl = BL * b.U(0.25, 0.4), fu = b.U(25, 45), td = b.U(60, 80);
  double reach = 0;
  for (int pr = 0; pr < 3; ++pr)
    for (double sx : {1.0, -1.0}) {
      RadialLeg g;
      g.coxa = 0.05 * BL;
      g.troch = troch ? 0.03 * BL : 0;
      g.femur = fl * (pr == 2 ? 1.2 : 1.0);
      g.femur_up_deg = fu;
      g.tibia_down_deg = td;
      for (int t = 0; t < ntars; ++t) g.tarsi.push_back({0.15 * BL / ntars, 30.0 - 10 * t});
      const std::string lw = pairwords ? std::string(pw[pr]) + "_leg" : "leg" + std::to_string(pr + 1);
      auto leg = add_radial_leg(b, rig, root, {sx * 0.05 * BL, h, zs[pr] * BL}, ang[pr], sx, pr, g,
                                {{lw, "coxa"}, {lw, "trochanter"}, {lw, "femur"}, {lw, "tibia"}, {lw, "tarsus"}});
      reach = std::max(reach, radial_reach(b, leg));
    }
  rig.leg_length = h;
  rig.stride_ref = 0.35 * reach;
  rig.body_length = BL;
  std::vector<std::string> traits;
  if (!rig.antennae.empty() && b.chance(0.5)) traits.push_back("six-legged");
  const std::string noun = b.pick(std::vector<std::string>{"ant", "beetle", "cockroach", "insect"});
  return finish(b, Family::hexapod, rig, noun, traits, arthropod_conventions());
}

inline Character build_spider(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const double BL = b.U(0.02, 0.15);
  const double h = BL * b.U(0.14, 0.25);
  const int root = b.add(-1, S(C, {"cephalothorax"}), {0, h, 0});
  rig.root = root;
  int par = root;
  if (b.chance(0.4)) {
    par = b.add(root, S(C, {"pedicel"}), {0, h, -0.12 * BL});
    rig.tail.push_back(par);
  }
  const int ab = b.add(par, S(C, {"abdomen"}), {0, h + 0.04 * BL, -0.2 * BL});
  rig.tail.push_back(ab);
  b.site(ab, {0, h + 0.06 * BL, -0.75 * BL});
  rig.head = root;
  if (b.chance(0.7)) {
    const int n = b.I(2, 3);
    for (double sx : {1.0, -1.0})
      add_antenna(b, rig, root, {sx * 0.04 * BL, h, 0.14 * BL}, normalized(Vec3{sx * 0.3, -0.25, 0.9}), 0.2 * BL, n, sx,
                  "pedipalp");
  }
  if (b.chance(0.4))
    for (double sx : {1.0, -1.0}) {
      const int cj = b.add(root, S(side_of(sx), {"chelicera"}), {sx * 0.02 * BL, h, 0.16 * BL});
      b.site(cj, {sx * 0.02 * BL, h - 0.05 * BL, 0.2 * BL});
    }
  const bool troch = b.chance(0.4), tarsus = b.chance(0.6);
  const double fl = BL * b.U(0.4, 0.6), fu = b.U(40, 60), td = b.U(55, 75);
  const double ang[] = {b.U(50, 65), b.U(20, 30), b.U(-20, -10), b.U(-55, -45)};
  const double zs[] = {0.1, 0.04, -0.02, -0.08}, lf[] = {1.15, 1.0, 0.9, 1.15};
  double reach = 0;
  for (int pr = 0; pr < 4; ++pr)
    for (double sx : {1.0, -1.0}) {
      RadialLeg g;
      g.coxa = 0.05 * BL;
      g.troch = troch ? 0.03 * BL : 0;
      g.femur = fl * lf[pr];
      g.femur_up_deg = fu;
      g.tibia_down_deg = td;
      g.tarsi.push_back({0.3 * g.femur, 50});
      if (tarsus) g.tarsi.push_back({0.15 * g.femur, 25});
      const std::string lw = "leg" + std::to_string(pr + 1);
      auto leg = add_radial_leg(b, rig, root, {sx * 0.07 * BL, h, zs[pr] * BL}, ang[pr], sx, pr, g,
                                {{lw, "coxa"}, {lw, "trochanter"}, {lw, "femur"}, {lw, "tibia"}, {lw, "metatarsus"}, {lw, "tarsus"}});
      reach = std::max(reach, radial_reach(b, leg));
    }
  rig.leg_length = h;
  rig.stride_ref = 0.3 * reach;
  rig.body_length = BL;
  std::vector<std::string> traits;
  if (BL > 0.1) traits.push_back("large");
  if (BL < 0.04) traits.push_back("tiny");
  if (fl > 0.55 * BL) traits.push_back("long-legged");
  const std::string noun = BL > 0.1 && b.chance(0.5) ? "tarantula" : "spider";
  return finish(b, Family::spider, rig, noun, traits, arthropod_conventions());
}

inline Character build_crab(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const double CW = b.U(0.08, 0.35);
  const double h = CW * b.U(0.18, 0.3);
  const int root = b.add(-1, S(C, {"carapace"}), {0, h, 0});
  rig.root = root;
  rig.head = root;
  if (b.chance(0.3)) {
    const int abd = b.add(root, S(C, {"abdomen"}), {0, h - 0.05 * CW, -0.15 * CW});
    rig.tail.push_back(abd);
    b.site(abd, {0, h - 0.07 * CW, -0.3 * CW});
  }
  if (b.chance(0.7)) {
    const int n = b.I(1, 2);
    for (double sx : {1.0, -1.0})
      add_antenna(b, rig, root, {sx * 0.08 * CW, h + 0.05 * CW, 0.3 * CW}, normalized(Vec3{sx * 0.2, 0.9, 0.3}), 0.12 * CW, n,
                  sx, "eyestalk");
  }
  // claws
  const bool pollex = b.chance(0.6);
  const double cs = b.U(0.8, 1.3);
  for (double sx : {1.0, -1.0}) {
    const Side sd = side_of(sx);
    Limb cl;
    cl.side = sd;
    Vec3 p{sx * 0.3 * CW, h, 0.28 * CW};
    int j = b.add(root, S(sd, {"claw", "coxa"}), p);
    cl.joints.push_back(j);
    p = p + Vec3{sx * 0.08, 0.02, 0.08} * (CW * cs);
    j = b.add(j, S(sd, {"claw", "merus"}), p);
    cl.joints.push_back(j);
    p = p + Vec3{sx * 0.15, 0.03, 0.15} * (CW * cs);
    j = b.add(j, S(sd, {"claw", "carpus"}), p);
    cl.joints.push_back(j);
    p = p + Vec3{sx * 0.02, 0.0, 0.12} * (CW * cs);
    const int prop = b.add(j, S(sd, {"claw", "propodus"}), p);
    cl.joints.push_back(prop);
    const Vec3 pd = p + Vec3{0, 0.025, 0.15} * (CW * cs);
    const int dac = b.add(prop, S(sd, {"claw", "dactyl"}), pd);
    cl.joints.push_back(dac);
    cl.tip_site = b.site(dac, pd + Vec3{0, -0.01, 0.12} * (CW * cs));
    if (pollex) {
      const Vec3 pp = p + Vec3{0, -0.02, 0.15} * (CW * cs);
      const int po = b.add(prop, S(sd, {"claw", "pollex"}), pp);
      b.site(po, pp + Vec3{0, 0.005, 0.12} * (CW * cs));
    }
    rig.claws.push_back(cl);
  }
  const bool dactyl = b.chance(0.7);
  const double ml = CW * b.U(0.35, 0.5), mu = b.U(25, 35), td = b.U(45, 60);
  const double ang[] = {b.U(20, 30), b.U(3, 12), b.U(-15, -5), b.U(-35, -25)};
  const double zs[] = {0.12, 0.04, -0.04, -0.12};
  double reach = 0;
  for (int pr = 0; pr < 4; ++pr)
    for (double sx : {1.0, -1.0}) {
      RadialLeg g;
      g.coxa = 0.06 * CW;
      g.troch = 0;
      g.femur = ml * (pr == 3 ? 0.9 : 1.0);
      g.femur_up_deg = mu;
      g.tibia_down_deg = td;
      if (dactyl) {
        g.tarsi.push_back({0.25 * CW, 65});
        g.tarsi.push_back({0.15 * CW, 80});
      } else {
        g.tarsi.push_back({0.35 * CW, 70});
      }
      const std::string lw = "leg" + std::to_string(pr + 1);
      auto leg = add_radial_leg(b, rig, root, {sx * 0.4 * CW, h, zs[pr] * CW}, ang[pr], sx, pr, g,
                                {{lw, "coxa"}, {lw, "basis"}, {lw, "merus"}, {lw, "carpus"}, {lw, "propodus"}, {lw, "dactyl"}});
      reach = std::max(reach, radial_reach(b, leg));
    }
  rig.leg_length = h;
  rig.stride_ref = 0.3 * reach;
  rig.body_length = CW;
  std::vector<std::string> traits;
  if (cs > 1.15) traits.push_back("big-clawed");
  if (CW < 0.12) traits.push_back("small");
  return finish(b, Family::crab, rig, "crab", traits, arthropod_conventions());
}

// ---------------------------------------------------------------------------------------------
// Snakes and fish
// ---------------------------------------------------------------------------------------------
inline Character build_snake(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const int N = b.I(10, 40);
  const double SL = b.U(0.6, 3.0);
  const double seg = SL * 0.9 / N;
  const int root = b.add(-1, S(C, {"root"}), {0, 0, 0});
  rig.root = root;
  const double hl = 0.05 * SL;
  const int head = b.add(root, S(C, {"head"}), {0, 0, seg * 0.8});
  rig.head = head;
  b.site(head, {0, 0, seg * 0.8 + hl});
  if (b.chance(0.4)) {
    rig.jaw = b.add(head, S(C, {"jaw"}), {0, 0, seg * 0.8 + 0.2 * hl});
    b.site(rig.jaw, {0, 0, seg * 0.8 + 0.9 * hl});
  }
  if (b.chance(0.2)) {
    int t = b.add(head, S(C, {"tongue"}, 1), {0, 0, seg * 0.8 + 0.5 * hl});
    t = b.add(t, S(C, {"tongue"}, 2), {0, 0, seg * 0.8 + 1.0 * hl});
    b.site(t, {0, 0, seg * 0.8 + 1.5 * hl});
  }
  rig.body.push_back(root);
  const int nspine = static_cast<int>(std::lround(N * b.U(0.7, 0.85)));
  int j = root;
  for (int k = 1; k <= N; ++k) {
    const bool tail = k > nspine;
    j = b.add(j, S(C, {tail ? "tail" : "spine"}, tail ? k - nspine : k), {0, 0, -seg * k});
    rig.body.push_back(j);
  }
  const int tip = b.site(j, {0, 0, -seg * (N + 0.7)});
  Limb body;
  body.joints = rig.body;
  body.tip_site = tip;
  rig.extras.push_back(body);
  rig.body_length = SL;
  rig.leg_length = 0;
  std::vector<std::string> traits;
  if (SL > 2.2) traits.push_back("long");
  if (SL < 1.0) traits.push_back("small");
  return finish(b, Family::snake, rig, b.chance(0.85) ? "snake" : "serpent", traits,
                {{Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::camel, 1},
                 {Naming::bn_prefix, 2},
                 {Naming::bip01, 1},
                 {Naming::org_prefix, 1},
                 {Naming::numbered, 0.5}});
}

inline Character build_fish(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  static const char* kinds[] = {"fish", "trout", "shark", "tuna", "goldfish", "carp"};
  const std::string noun = kinds[rng.below(6)];
  const double FL = noun == "shark" ? b.U(1.0, 3.0) : noun == "goldfish" ? b.U(0.08, 0.2) : b.U(0.2, 1.2);
  const double fh = FL * (noun == "goldfish" ? b.U(0.2, 0.3) : b.U(0.1, 0.18));
  const int root = b.add(-1, S(C, {"root"}), {0, fh, 0});
  rig.root = root;
  const int head = b.add(root, S(C, {"head"}), {0, fh, 0.12 * FL});
  rig.head = head;
  b.site(head, {0, fh - 0.01 * FL, 0.25 * FL});
  if (b.chance(0.4)) {
    rig.jaw = b.add(head, S(C, {"jaw"}), {0, fh - 0.03 * FL, 0.17 * FL});
    b.site(rig.jaw, {0, fh - 0.04 * FL, 0.25 * FL});
  }
  const int nB = b.I(4, 14);
  rig.body.push_back(root);
  int j = root;
  for (int k = 1; k <= nB; ++k) {
    j = b.add(j, S(C, {"spine"}, k), {0, fh, -0.7 * FL * k / nB});
    rig.body.push_back(j);
  }
  const Vec3 tb = b.at(j);
  Limb caudal;
  if (b.chance(0.6)) {
    const int up = b.add(j, S(C, {"tail", "fin", "upper"}), tb + Vec3{0, 0.02, -0.03} * FL);
    b.site(up, tb + Vec3{0, 0.12, -0.13} * FL);
    const int lo = b.add(j, S(C, {"tail", "fin", "lower"}), tb + Vec3{0, -0.02, -0.03} * FL);
    b.site(lo, tb + Vec3{0, -0.1, -0.12} * FL);
    caudal.joints = {up, lo};
  } else {
    const int tf = b.add(j, S(C, {"tail", "fin"}), tb + Vec3{0, 0, -0.04} * FL);
    b.site(tf, tb + Vec3{0, 0, -0.15} * FL);
    caudal.joints = {tf};
  }
  rig.tail = caudal.joints;
  const int np = b.I(1, 2);
  for (double sx : {1.0, -1.0}) {
    Limb f;
    f.side = side_of(sx);
    Vec3 p{sx * 0.05 * FL, fh - 0.04 * FL, 0.03 * FL};
    const Vec3 d = normalized(Vec3{sx * 0.7, -0.4, -0.6});
    int fj = root;
    for (int k = 1; k <= np; ++k) {
      fj = b.add(fj, S(f.side, {"pectoral", "fin"}, np > 1 ? k : 0), p);
      f.joints.push_back(fj);
      p = p + d * (0.12 * FL / np);
    }
    f.tip_site = b.site(fj, p);
    rig.fins.push_back(f);
  }
  const int third = rig.body[static_cast<std::size_t>(std::max(1, nB / 3))];
  if (b.chance(0.4))
    for (double sx : {1.0, -1.0}) {
      Limb f;
      f.side = side_of(sx);
      f.pair = 1;
      const Vec3 p = b.at(third) + Vec3{sx * 0.03, -0.06, 0} * FL;
      const int fj = b.add(third, S(f.side, {"pelvic", "fin"}), p);
      f.joints = {fj};
      f.tip_site = b.site(fj, p + Vec3{sx * 0.02, -0.05, -0.06} * FL);
      rig.fins.push_back(f);
    }
  if (b.chance(0.6)) {
    const int quarter = rig.body[static_cast<std::size_t>(std::max(1, nB / 4))];
    const int nd = b.I(1, 2);
    Limb f;
    f.pair = 2;
    int fj = quarter;
    Vec3 p = b.at(quarter) + Vec3{0, 0.8 * fh, 0};
    for (int k = 1; k <= nd; ++k) {
      fj = b.add(fj, S(C, {"dorsal", "fin"}, nd > 1 ? k : 0), p);
      f.joints.push_back(fj);
      p = p + Vec3{0, 0.08, -0.06} * (FL / nd);
    }
    f.tip_site = b.site(fj, p);
    rig.fins.push_back(f);
  }
  if (b.chance(0.3)) {
    const int two = rig.body[static_cast<std::size_t>(std::max(1, 2 * nB / 3))];
    Limb f;
    f.pair = 3;
    const Vec3 p = b.at(two) + Vec3{0, -0.7 * fh, 0};
    const int fj = b.add(two, S(C, {"anal", "fin"}), p);
    f.joints = {fj};
    f.tip_site = b.site(fj, p + Vec3{0, -0.04, -0.05} * FL);
    rig.fins.push_back(f);
  }
  rig.body_length = FL;
  std::vector<std::string> traits;
  if (FL > 1.5) traits.push_back("large");
  if (FL < 0.25) traits.push_back("small");
  return finish(b, Family::fish, rig, noun, traits,
                {{Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::camel, 1},
                 {Naming::bn_prefix, 2},
                 {Naming::bip01, 1},
                 {Naming::org_prefix, 1},
                 {Naming::numbered, 0.5}});
}

// ---------------------------------------------------------------------------------------------
// Birds
// ---------------------------------------------------------------------------------------------
struct BirdSpecies {
  const char* name;
  double bl0, bl1, leg, neck;
  int nn0, nn1;
  double wing, tail;
};

inline Character build_bird(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  static const BirdSpecies sp[] = {
      {"pigeon", 0.25, 0.35, 0.45, 0.35, 3, 5, 1.2, 0.4}, {"crow", 0.35, 0.5, 0.5, 0.3, 3, 5, 1.4, 0.4},
      {"chicken", 0.35, 0.5, 0.7, 0.4, 3, 6, 0.9, 0.35}, {"duck", 0.4, 0.6, 0.4, 0.5, 4, 7, 1.3, 0.2},
      {"heron", 0.6, 0.9, 1.3, 1.0, 5, 8, 1.5, 0.25},    {"eagle", 0.6, 0.9, 0.6, 0.35, 3, 5, 1.9, 0.45},
      {"parrot", 0.3, 0.45, 0.45, 0.3, 3, 4, 1.1, 0.6},
  };
  const BirdSpecies& s = sp[rng.below(7)];
  const double BL = b.U(s.bl0, s.bl1);
  const double LH = BL * s.leg * b.U(0.9, 1.1);
  const int root = b.add(-1, S(C, {"hips"}), {0, LH + 0.05 * BL, 0});
  rig.root = root;
  const int nS = b.I(1, 3);
  int chest = root;
  const Vec3 c0{0, LH + 0.05 * BL, 0}, c1{0, LH + 0.15 * BL, 0.35 * BL};
  for (int k = 1; k <= nS; ++k) {
    chest = b.add(chest, S(C, {"spine"}, k, false), c0 + (c1 - c0) * (static_cast<double>(k) / nS));
    rig.spine.push_back(chest);
  }
  const int nN = b.I(s.nn0, s.nn1);
  const double NL = BL * s.neck * b.U(0.85, 1.15), na = deg_to_rad(b.U(55, 75));
  const Vec3 nd{0, std::sin(na), std::cos(na)};
  Vec3 p = c1 + Vec3{0, 0.04 * BL, 0.08 * BL};
  int nk = chest;
  for (int k = 1; k <= nN; ++k) {
    nk = b.add(nk, S(C, {"neck"}, k, false), p);
    rig.neck.push_back(nk);
    p = p + nd * (NL / nN);
  }
  const int head = b.add(nk, S(C, {"head"}), p);
  rig.head = head;
  const double beak = BL * b.U(0.08, 0.2) * (s.name == std::string("heron") ? 1.8 : 1.0);
  b.site(head, p + Vec3{0, -0.02 * BL, 0.06 * BL + beak});
  if (b.chance(0.3)) {
    rig.jaw = b.add(head, S(C, {"beak", "lower"}), p + Vec3{0, -0.03 * BL, 0.05 * BL});
    b.site(rig.jaw, p + Vec3{0, -0.04 * BL, 0.05 * BL + 0.9 * beak});
  }
  // wings
  const double W = BL * s.wing * b.U(0.9, 1.1);
  const int nd_ = b.I(0, 2);
  for (double sx : {1.0, -1.0}) {
    Limb wing;
    wing.side = side_of(sx);
    Vec3 q = c1 + Vec3{sx * 0.1 * BL, 0.04 * BL, -0.02 * BL};
    const double segs[] = {0.28, 0.32, 0.25};
    int j = chest;
    int idx = 1;
    for (double sg : segs) {
      j = b.add(j, S(wing.side, {"wing"}, idx++), q);
      wing.joints.push_back(j);
      q = q + Vec3{sx, 0, -0.06} * (sg * W);
    }
    for (int k = 0; k < nd_; ++k) {
      j = b.add(j, S(wing.side, {"wing"}, idx++), q);
      wing.joints.push_back(j);
      q = q + Vec3{sx, 0, -0.1} * (0.15 * W / nd_);
    }
    wing.tip_site = b.site(j, q);
    rig.wings.push_back(wing);
  }
  // tail
  const int nT = b.I(1, 3);
  const double TL = BL * s.tail * b.U(0.8, 1.2);
  Vec3 tp{0, LH + 0.06 * BL, -0.12 * BL};
  int tj = root;
  for (int k = 1; k <= nT; ++k) {
    tj = b.add(tj, S(C, {"tail"}, k), tp);
    rig.tail.push_back(tj);
    tp = tp + Vec3{0, 0.25, -0.97} * (TL / nT);
  }
  b.site(tj, tp);
  if (b.chance(0.3))
    for (double sx : {1.0, -1.0}) {
      const int fj = b.add(tj, S(side_of(sx), {"tail", "feather"}), tp);
      b.site(fj, tp + Vec3{sx * 0.12, 0.02, -0.2} * TL);
    }
  // legs
  const bool hipj = b.chance(0.3), toes = b.chance(0.4);
  for (double sx : {1.0, -1.0}) {
    const Side sd = side_of(sx);
    Limb leg;
    leg.side = sd;
    leg.pole = {0, 0, 1};
    int par = root;
    if (hipj) {
      par = b.add(par, S(sd, {"hipjoint"}), {sx * 0.06 * BL, LH + 0.04 * BL, 0.02 * BL});
      leg.joints.push_back(par);
      leg.ik = 1;
    }
    const Vec3 hp{sx * 0.1 * BL, LH, 0.03 * BL};
    const double fh = 0.03 * LH;
    const double a1 = deg_to_rad(40), a2 = deg_to_rad(35), a3 = deg_to_rad(8);
    auto pts = leg_points(hp, LH - fh, sx, {{-std::cos(a1), std::sin(a1), 0.28}, {-std::cos(a2), -std::sin(a2), 0.42},
                                            {-std::cos(a3), std::sin(a3), 0.3}},
                          0.0);
    const int th = b.add(par, S(sd, {"upperleg"}), hp);
    const int sh = b.add(th, S(sd, {"lowerleg"}), pts[0]);
    const int ta = b.add(sh, S(sd, {"tarsus"}), pts[1]);
    Vec3 fp = pts[2];
    fp[1] = fh;
    const int ft = b.add(ta, S(sd, {"foot"}), fp);
    leg.joints.insert(leg.joints.end(), {th, sh, ta, ft});
    const double tl = 0.25 * LH * (s.name == std::string("heron") ? 0.6 : 1.0);
    if (toes) {
      const double angs[] = {0, 25, -25};
      for (int t = 0; t < 3; ++t) {
        const double a = deg_to_rad(angs[t]) * sx;
        const Vec3 tq = fp + Vec3{std::sin(a) * 0.1 * tl, -fh * 0.5, std::cos(a) * 0.1 * tl};
        const int tjn = b.add(ft, S(sd, {"toe"}, t + 1), tq);
        const int st = b.site(tjn, Vec3{tq[0] + std::sin(a) * tl, 0, tq[2] + std::cos(a) * tl});
        if (t == 0) leg.tip_site = st;
      }
      const int hx = b.add(ft, S(sd, {"hallux"}), fp + Vec3{0, -fh * 0.5, -0.05 * tl});
      b.site(hx, fp + Vec3{0, -fh, -0.5 * tl});
    } else {
      leg.tip_site = b.site(ft, Vec3{fp[0], 0, fp[2] + tl});
    }
    rig.legs.push_back(leg);
  }
  rig.leg_length = LH;
  rig.stride_ref = 0.5 * LH;
  rig.body_length = BL;
  std::vector<std::string> traits;
  if (s.neck >= 0.5) traits.push_back("long-necked");
  if (BL < 0.32) traits.push_back("small");
  if (W > 1.6 * BL) traits.push_back("broad-winged");
  return finish(b, Family::bird, rig, s.name, traits,
                {{Naming::bip01, 1},
                 {Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::camel, 1},
                 {Naming::bn_prefix, 2},
                 {Naming::rigify_def, 1},
                 {Naming::org_prefix, 1},
                 {Naming::numbered, 0.3}});
}

// ---------------------------------------------------------------------------------------------
// Robots
// ---------------------------------------------------------------------------------------------
inline Character build_robot_arm(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const int nL = b.I(4, 7);
  const int root = b.add(-1, S(C, {"base"}), {0, 0, 0});
  rig.root = root;
  const double sc = b.U(0.6, 1.4);
  std::vector<double> len = {b.U(0.08, 0.15), b.U(0.3, 0.55), b.U(0.25, 0.5)};
  while (static_cast<int>(len.size()) < nL) len.push_back(b.U(0.05, 0.12));
  std::vector<int> axes;
  if (nL == 7) axes = {1, 0, 1, 0, 1, 0, 1};
  else {
    axes = {1, 0, 0};
    const int rest[] = {0, 1, 0, 1};
    for (int k = 3; k < nL; ++k) axes.push_back(rest[k - 3]);
  }
  static const std::vector<std::vector<std::string>> ur = {{"shoulder", "pan"}, {"shoulder", "lift"}, {"elbow"},
                                                           {"wrist"},           {"wrist"},            {"wrist"}};
  Limb arm;
  double y = b.U(0.05, 0.15) * sc;
  int j = root;
  for (int k = 0; k < nL; ++k) {
    Sem s = nL == 7 || nL == 4 ? S(C, {"joint"}, k + 1) : (k < 3 ? S(C, ur[static_cast<std::size_t>(k)]) : S(C, {"wrist"}, k - 2));
    j = b.add(j, s, {0, y, 0});
    arm.joints.push_back(j);
    y += len[static_cast<std::size_t>(k)] * sc;
  }
  if (b.chance(0.6)) {
    const int g = b.add(j, S(C, {"gripper"}), {0, y, 0});
    for (double sx : {1.0, -1.0}) {
      const int f = b.add(g, S(side_of(sx), {"finger"}), {sx * 0.02 * sc, y + 0.02 * sc, 0});
      b.site(f, {sx * 0.02 * sc, y + 0.08 * sc, 0});
    }
  } else if (b.chance(0.5)) {
    const int t = b.add(j, S(C, {"tool"}), {0, y, 0});
    b.site(t, {0, y + 0.05 * sc, 0});
  } else {
    b.site(j, {0, y, 0});
  }
  rig.arms.push_back(arm);
  rig.arm_axes = axes;
  rig.body_length = y;
  std::vector<std::string> traits;
  if (y > 1.2) traits.push_back("tall");
  if (y < 0.75) traits.push_back("small");
  if (nL == 7) traits.push_back("seven-jointed");
  return finish(b, Family::robot_arm, rig, b.chance(0.7) ? "robot arm" : "robotic arm", traits,
                {{Naming::urdf, 3}, {Naming::numbered, 2}, {Naming::snake_case, 1}, {Naming::camel, 1}});
}

inline Character build_robot_legged(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const bool hex = b.chance(0.3);
  rig.hexapod_robot = hex;
  std::string noun;
  if (!hex) {
    const double BL = b.U(0.4, 1.1), L = BL * b.U(0.4, 0.6), w = BL * b.U(0.15, 0.25), hw = 0.08 * BL;
    const bool foot = b.chance(0.5);
    const double fr = foot ? 0.04 * L : 0;
    const int root = b.add(-1, S(C, {"base"}), {0, 2 * L + fr + 0.03 * BL, 0});
    rig.root = root;
    const int cfg = b.I(0, 2);  // 0 all knees back, 1 X, 2 all forward
    for (int pr = 0; pr < 2; ++pr)
      for (double sx : {1.0, -1.0}) {
        const Side sd = side_of(sx);
        const std::string fb = pr == 0 ? "front" : "hind";
        Limb leg;
        leg.side = sd;
        leg.pair = pr;
        const double z = pr == 0 ? BL / 2 : -BL / 2;
        const bool back = cfg == 0 || (cfg == 1 && pr == 0);
        leg.pole = {0, 0, back ? -1.0 : 1.0};
        const int hip = b.add(root, S(sd, {fb, "hip"}), {sx * w, 2 * L + fr, z});
        const int th = b.add(hip, S(sd, {fb, "thigh"}), {sx * (w + hw), 2 * L + fr, z});
        const int ca = b.add(th, S(sd, {fb, "calf"}), {sx * (w + hw), L + fr, z});
        leg.joints = {hip, th, ca};
        leg.ik = 1;
        if (foot) {
          const int ft = b.add(ca, S(sd, {fb, "foot"}), {sx * (w + hw), fr, z});
          leg.joints.push_back(ft);
          leg.tip_site = b.site(ft, {sx * (w + hw), 0, z});
        } else {
          leg.tip_site = b.site(ca, {sx * (w + hw), 0, z});
        }
        rig.legs.push_back(leg);
      }
    if (b.chance(0.4)) {
      const int h = b.add(root, S(C, {"head"}), {0, 2 * L + fr + 0.05 * BL, BL / 2 + 0.1 * BL});
      rig.head = h;
      b.site(h, {0, 2 * L + fr + 0.05 * BL, BL / 2 + 0.2 * BL});
    }
    if (b.chance(0.2)) {
      Limb arm;
      int j = root;
      Vec3 p{0, 2 * L + fr + 0.08 * BL, 0.2 * BL};
      for (int k = 1; k <= 3; ++k) {
        j = b.add(j, S(C, {"arm"}, k), p);
        arm.joints.push_back(j);
        p = p + Vec3{0, 0.02, 0.25} * BL;
      }
      arm.tip_site = b.site(j, p);
      rig.arms.push_back(arm);
    }
    rig.leg_length = 2 * L;
    rig.stride_ref = 0.45 * L;
    rig.body_length = BL;
    noun = b.pick(std::vector<std::string>{"robot dog", "quadruped robot", "legged robot"});
  } else {
    const double BL = b.U(0.3, 0.8), Lf = BL * b.U(0.35, 0.5), Lt = BL * b.U(0.35, 0.55), co = 0.1 * BL;
    const int root = b.add(-1, S(C, {"base"}), {0, Lt + 0.02 * BL, 0});
    rig.root = root;
    const double ang[] = {40, 0, -40};
    const double zs[] = {0.35, 0, -0.35};
    static const char* fb[] = {"front", "middle", "hind"};
    for (int pr = 0; pr < 3; ++pr)
      for (double sx : {1.0, -1.0}) {
        const Side sd = side_of(sx);
        const double a = deg_to_rad(ang[pr]);
        const Vec3 r{sx * std::cos(a), 0, std::sin(a)};
        Limb leg;
        leg.side = sd;
        leg.pair = pr;
        leg.pole = {0, 1, 0};
        const Vec3 at{sx * 0.2 * BL, Lt, zs[pr] * BL};
        const int cx = b.add(root, S(sd, {fb[pr], "coxa"}), at);
        const int fe = b.add(cx, S(sd, {fb[pr], "femur"}), at + r * co);
        const int ti = b.add(fe, S(sd, {fb[pr], "tibia"}), at + r * (co + Lf));
        leg.joints = {cx, fe, ti};
        leg.ik = 1;
        Vec3 tip = at + r * (co + Lf);
        tip[1] = 0;
        leg.tip_site = b.site(ti, tip);
        rig.legs.push_back(leg);
      }
    rig.leg_length = Lt;
    rig.stride_ref = 0.3 * Lf;
    rig.body_length = BL;
    noun = b.pick(std::vector<std::string>{"hexapod robot", "six-legged robot"});
  }
  std::vector<std::string> traits;
  if (b.chance(0.3)) traits.push_back(b.pick(std::vector<std::string>{"small", "sturdy", "nimble"}));
  std::vector<Weighted> conv = {{Naming::urdf, 3}, {Naming::snake_case, 1}, {Naming::camel, 1}, {Naming::numbered, 0.5}};
  if (!hex) conv.push_back({Naming::anymal, 2});
  return finish(b, Family::robot_legged, rig, noun, traits, conv);
}

}  // namespace samor::zoo::detail
