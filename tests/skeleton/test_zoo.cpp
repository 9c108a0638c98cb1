// SPDX-License-Identifier: MIT
// The procedural zoo: determinism, joint counts per family, skeleton well-formedness, floor
// and radius checks after FK, planted feet, gait phases, every motion moves, speed and style
// change the motion, captions, naming conventions, part slots against the layout each
// character was built from, and the variation towards real capture (pace, tremor, wander).
#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "../test_util.hpp"
#include "catch.hpp"

#include <samor/eval/motion_statistics.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/skeleton/reexpress.hpp>
#include <samor/skeleton/rest_frame.hpp>
#include <samor/skeleton/zoo.hpp>

namespace {

using namespace samor;
using namespace samor::zoo;

double extent(const Character& c) { return std::max({c.rig.height, c.rig.length, c.rig.width}); }

Vec3 at(const Tensor<double, dynamic_shape<3>>& p, index_t t, index_t j) { return {p(t, j, 0), p(t, j, 1), p(t, j, 2)}; }

/// Mean over joints of the path length travelled by each joint, in units of the rest extent.
double mean_path(const zoo::Clip& c) {
  const auto pose = forward_kinematics(c.character.skeleton, c.motion);
  const index_t T = pose.positions.extents()[0], J = pose.positions.extents()[1];
  double s = 0;
  for (index_t j = 0; j < J; ++j)
    for (index_t t = 1; t < T; ++t) s += norm(at(pose.positions, t, j) - at(pose.positions, t - 1, j));
  return s / static_cast<double>(J) / extent(c.character);
}

/// Largest root-relative joint path (pure articulation, no translation), in extents.
double articulation(const zoo::Clip& c) {
  const auto pose = forward_kinematics(c.character.skeleton, c.motion);
  const index_t T = pose.positions.extents()[0], J = pose.positions.extents()[1];
  double best = 0;
  for (index_t j = 0; j < J; ++j) {
    double s = 0;
    for (index_t t = 1; t < T; ++t) {
      const Vec3 a = at(pose.positions, t, j) - at(pose.positions, t, 0);
      const Vec3 b = at(pose.positions, t - 1, j) - at(pose.positions, t - 1, 0);
      s += norm(a - b);
    }
    best = std::max(best, s);
  }
  return best / extent(c.character);
}

bool is_dfs_order(const Skeleton& sk) {
  // every joint's parent is the previous joint or one of its ancestors
  for (index_t j = 1; j < sk.joint_count(); ++j) {
    int a = static_cast<int>(j) - 1;
    const int p = sk.parents[static_cast<std::size_t>(j)];
    while (a >= 0 && a != p) a = sk.parents[static_cast<std::size_t>(a)];
    if (a != p) return false;
  }
  return true;
}

}  // namespace

TEST_CASE("zoo: deterministic for a seed, different for another", "[zoo]") {
  const auto a = make_zoo(24, 7), b = make_zoo(24, 7), c = make_zoo(24, 8);
  REQUIRE(a.size() == 24);
  bool any_diff = false;
  for (std::size_t i = 0; i < a.size(); ++i) {
    REQUIRE(a[i].character.skeleton.names == b[i].character.skeleton.names);
    REQUIRE(a[i].caption == b[i].caption);
    REQUIRE(samor_test::identical(a[i].motion.data, b[i].motion.data));
    if (a[i].character.skeleton.names != c[i].character.skeleton.names ||
        !samor_test::identical(a[i].motion.data, c[i].motion.data))
      any_diff = true;
  }
  REQUIRE(any_diff);
  // a longer zoo extends a shorter one
  const auto d = make_zoo(30, 7);
  for (std::size_t i = 0; i < a.size(); ++i) REQUIRE(samor_test::identical(a[i].motion.data, d[i].motion.data));
}

TEST_CASE("zoo: joint counts per family are realistic and within 5..96", "[zoo]") {
  Rng rng(11);
  std::map<Family, std::pair<int, int>> seen;
  for (Family f : all_families)
    for (int k = 0; k < 40; ++k) {
      const Character c = make_character(f, rng);
      const Skeleton& sk = c.skeleton;
      const int J = static_cast<int>(sk.joint_count());
      INFO(family_name(f) << " J=" << J);
      REQUIRE(J >= 5);
      REQUIRE(J <= 96);
      auto& mm = seen.try_emplace(f, 1000, 0).first->second;
      mm.first = std::min(mm.first, J);
      mm.second = std::max(mm.second, J);
      const auto& r = c.rig;
      switch (f) {
        case Family::biped:
        case Family::biped_fingers:
          REQUIRE(r.legs.size() == 2);
          REQUIRE(r.arms.size() == 2);
          REQUIRE(r.fingers.size() == (f == Family::biped_fingers ? 10u : 0u));
          REQUIRE(c.rig.height > 0.9);
          REQUIRE(c.rig.height < 2.1);
          break;
        case Family::quadruped:
          REQUIRE(r.legs.size() == 4);
          REQUIRE(r.spine.size() >= 2);
          break;
        case Family::hexapod: REQUIRE(r.legs.size() == 6); break;
        case Family::spider: REQUIRE(r.legs.size() == 8); break;
        case Family::crab:
          REQUIRE(r.legs.size() == 8);
          REQUIRE(r.claws.size() == 2);
          break;
        case Family::snake:
          REQUIRE(r.body.size() - 1 >= 10);  // body segments behind the root
          REQUIRE(r.body.size() - 1 <= 40);
          break;
        case Family::bird:
          REQUIRE(r.legs.size() == 2);
          REQUIRE(r.wings.size() == 2);
          REQUIRE(!r.tail.empty());
          break;
        case Family::fish:
          REQUIRE(r.body.size() >= 5);
          REQUIRE(r.fins.size() >= 2);
          break;
        case Family::robot_arm:
          REQUIRE(J <= 12);
          REQUIRE(r.arms.front().joints.size() >= 4);
          break;
        case Family::robot_legged: REQUIRE((r.legs.size() == 4 || r.legs.size() == 6)); break;
      }
      // well-formed: file order, channels, End Sites on every leaf, feet on the floor
      REQUIRE_NOTHROW(sk.validate());
      REQUIRE(is_dfs_order(sk));
      REQUIRE(sk.channels[0].size() == 6);
      for (index_t j = 1; j < sk.joint_count(); ++j) REQUIRE(sk.channels[static_cast<std::size_t>(j)].size() == 3);
      std::set<int> with_site;
      for (const auto& e : sk.end_sites) with_site.insert(e.parent);
      for (int leaf : sk.leaves()) REQUIRE(with_site.count(leaf) == 1);
      const auto rest = rest_positions(sk);
      double lo = 1e9;
      for (index_t j = 0; j < sk.joint_count(); ++j) lo = std::min(lo, rest(j, 1));
      for (const auto& e : sk.end_sites) lo = std::min(lo, rest(e.parent, 1) + e.offset[1]);
      REQUIRE(std::abs(lo) < 1e-9);
      std::set<std::string> names(sk.names.begin(), sk.names.end());
      REQUIRE(names.size() == sk.names.size());
    }
  // the families differ in size as they should
  REQUIRE(seen[Family::biped].second <= 34);
  REQUIRE(seen[Family::biped_fingers].first >= 40);
  REQUIRE(seen[Family::snake].second > seen[Family::snake].first + 10);
  REQUIRE(seen[Family::robot_arm].second <= 12);
  REQUIRE(seen[Family::spider].first >= 30);
}

TEST_CASE("zoo: every joint stays above the floor and inside a sane radius", "[zoo][long]") {
  const auto zoo = make_zoo(200, 2024);
  std::set<Family> fams;
  for (const auto& c : zoo) {
    fams.insert(c.character.family);
    const auto pose = forward_kinematics(c.character.skeleton, c.motion);
    const auto ends = end_site_positions(c.character.skeleton, pose);
    const double ext = extent(c.character);
    const index_t T = pose.positions.extents()[0], J = pose.positions.extents()[1];
    INFO(c.caption << " (" << family_name(c.character.family) << ", " << motion_name(c.spec.type) << ")");
    REQUIRE(T == c.spec.frames);
    REQUIRE(c.motion.frame_time == Approx(1.0 / c.spec.fps));
    double lo = 1e9, far = 0;
    bool finite = true;
    for (index_t t = 0; t < T; ++t) {
      const Vec3 root = at(pose.positions, t, 0);
      for (index_t j = 0; j < J; ++j) {
        const Vec3 p = at(pose.positions, t, j);
        finite = finite && std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]);
        lo = std::min(lo, p[1]);
        far = std::max(far, norm(p - root));
      }
      for (index_t e = 0; e < ends.extents()[1]; ++e) lo = std::min(lo, ends(t, e, 1));
      // the root stays within a few body sizes per second of travel of the start
      const Vec3 r0 = at(pose.positions, 0, 0);
      REQUIRE(std::hypot(root[0] - r0[0], root[2] - r0[2]) <= 6.0 * ext * (1 + t * c.motion.frame_time));
      REQUIRE(root[1] <= 6.0 * ext);
    }
    REQUIRE(finite);
    REQUIRE(lo >= -1e-3 * ext);
    REQUIRE(far <= 1.5 * ext);
  }
  REQUIRE(fams.size() == all_families.size());
}

namespace {
// The planted feet of a clip: frames in contact and the fastest horizontal motion of a foot in
// contact, in leg lengths per frame. A foot tip (its End Site) is in contact while it is within
// 1% of the leg length (rest hip height) of its rest height in two consecutive frames.
std::pair<int, double> planted_feet(const zoo::Clip& c) {
  const auto& rig = c.character.rig;
  const auto pose = forward_kinematics(c.character.skeleton, c.motion);
  const auto ends = end_site_positions(c.character.skeleton, pose);
  const auto rest = rest_positions(c.character.skeleton);
  const double LL = rig.leg_length, h_thr = 0.01 * LL;
  int contacts = 0;
  double worst = 0;
  for (const auto& leg : rig.legs) {
    const auto e = static_cast<index_t>(leg.tip_site);
    const auto& es = c.character.skeleton.end_sites[static_cast<std::size_t>(e)];
    const double rest_y = rest(es.parent, 1) + es.offset[1];
    for (index_t t = 1; t < pose.positions.extents()[0]; ++t) {
      const bool in0 = ends(t - 1, e, 1) <= rest_y + h_thr, in1 = ends(t, e, 1) <= rest_y + h_thr;
      if (!(in0 && in1)) continue;
      ++contacts;
      worst = std::max(worst, std::hypot(ends(t, e, 0) - ends(t - 1, e, 0), ends(t, e, 2) - ends(t - 1, e, 2)) / LL);
    }
  }
  return {contacts, worst};
}
}  // namespace

TEST_CASE("zoo: feet in contact with the floor do not slide", "[zoo]") {
  // While in contact a foot may move at most 1% of the leg length per frame horizontally. A
  // sliding foot of a walking human moves 2-5 cm per frame at 20 fps, well above this.
  Rng rng(5);
  int checked = 0, contacts = 0;
  for (Family f : all_families)
    for (MotionType m : motions_for(f)) {
      if (m == MotionType::flap || m == MotionType::glide) continue;
      for (int k = 0; k < 3; ++k) {
        const zoo::Clip c = make_clip(f, m, rng);
        if (c.character.rig.legs.empty()) continue;
        INFO(c.caption << " (" << family_name(f) << ", " << motion_name(m) << ")");
        const auto [n, worst] = planted_feet(c);
        contacts += n;
        REQUIRE(worst <= 0.01);
        ++checked;
      }
    }
  REQUIRE(checked > 50);
  REQUIRE(contacts > 1000);
}

// [long]: statistics over the whole zoo five times: 1.3 s in release, 55 s under ASan, where the
// varied zoo still runs through the training-clip tests (training_zoo_options is the default).
TEST_CASE("zoo: pace variation, tremor and heading wander change the motion, not the characters", "[zoo][long]") {
  const int n = static_cast<int>(zoo_pairs().size());
  const auto plain = make_zoo(n, 7), also_plain = make_zoo(n, 7, ZooOptions{});
  const auto paced = make_zoo(n, 7, ZooOptions{0.6, 0}), varied = make_zoo(n, 7, ZooOptions{0.6, 1.0});
  namespace ms = eval::motion_stat;
  int differ = 0, moving = 0;
  std::vector<double> plain_variation, paced_variation, plain_period, varied_period, varied_slide;
  for (int i = 0; i < n; ++i) {
    const auto& a = plain[static_cast<std::size_t>(i)];
    INFO(a.caption);
    // The plain zoo is the zoo of one clip at a time (make_clip with the clip's own stream).
    Rng rng(zoo::detail::mix_seed(7, static_cast<std::uint64_t>(i)));
    REQUIRE(samor_test::identical(a.motion.data, make_clip(a.character.family, a.spec.type, rng).motion.data));
    REQUIRE(samor_test::identical(a.motion.data, also_plain[static_cast<std::size_t>(i)].motion.data));
    for (const auto* v : {&paced[static_cast<std::size_t>(i)], &varied[static_cast<std::size_t>(i)]}) {
      REQUIRE(v->character.skeleton.names == a.character.skeleton.names);
      REQUIRE(v->character.skeleton.offsets == a.character.skeleton.offsets);
      REQUIRE(v->caption == a.caption);
      REQUIRE(v->spec.type == a.spec.type);
      REQUIRE(v->motion.frames() == a.motion.frames());
      CHECK(v->spec.pace_variation <= 0.6);
    }
    CHECK(varied[static_cast<std::size_t>(i)].spec.tremor <= 1.0);
    differ += samor_test::identical(varied[static_cast<std::size_t>(i)].motion.data, a.motion.data) ? 0 : 1;
    // Pace alone keeps planted feet planted (the gait, the trajectory and the footprints all run
    // on the warped time).
    if (!a.character.rig.legs.empty() && a.spec.type != MotionType::flap && a.spec.type != MotionType::glide)
      CHECK(planted_feet(paced[static_cast<std::size_t>(i)]).second <= 0.01);
    auto stats = [](const zoo::Clip& c) { return eval::motion_statistics(canonicalize(c.character.skeleton, c.motion, 20.0)).values; };
    const auto sa = stats(a), sp = stats(paced[static_cast<std::size_t>(i)]), sv = stats(varied[static_cast<std::size_t>(i)]);
    if (std::isfinite(sa[ms::root_speed_variation]) && std::isfinite(sp[ms::root_speed_variation])) {
      ++moving;
      plain_variation.push_back(sa[ms::root_speed_variation]);
      paced_variation.push_back(sp[ms::root_speed_variation]);
    }
    if (std::isfinite(sa[ms::periodicity]) && std::isfinite(sv[ms::periodicity])) {
      plain_period.push_back(sa[ms::periodicity]);
      varied_period.push_back(sv[ms::periodicity]);
    }
    if (std::isfinite(sv[ms::planted_slide])) varied_slide.push_back(sv[ms::planted_slide]);
  }
  CHECK(differ > n * 9 / 10);
  REQUIRE(moving > 10);
  // A moving plain clip keeps its pace (the median clip's speed varies by less than 1e-6); with
  // pace variation the median swings by more than 5 %. The pose repeats less, and tremor lets
  // planted feet slide a little (real capture: docs/QUALITY.md).
  CHECK(eval::finite_quantile(plain_variation, 0.5) < 1e-6);
  CHECK(eval::finite_quantile(paced_variation, 0.5) > 0.05);
  CHECK(eval::finite_quantile(varied_period, 0.5) < eval::finite_quantile(plain_period, 0.5) - 0.1);
  CHECK(eval::finite_quantile(varied_slide, 0.5) > 1e-4);
  // Heading wander: travelling clips turn more, and their planted feet stay planted (the
  // footprints follow the same wandering path).
  ZooOptions wander;
  wander.heading_wander = 0.8;
  const auto wandering = make_zoo(n, 7, wander);
  std::vector<double> plain_turn, wander_turn;
  for (int i = 0; i < n; ++i) {
    const auto& a = plain[static_cast<std::size_t>(i)];
    const auto& w = wandering[static_cast<std::size_t>(i)];
    const auto t = a.spec.type;
    if (t != MotionType::walk && t != MotionType::trot && t != MotionType::run && t != MotionType::scuttle) continue;
    if (a.character.rig.legs.empty()) continue;
    INFO(w.caption);
    CHECK(planted_feet(w).second <= 0.01);
    auto turn = [](const zoo::Clip& c) {
      return eval::motion_statistics(canonicalize(c.character.skeleton, c.motion, 20.0)).values[eval::motion_stat::turn_rate];
    };
    plain_turn.push_back(turn(a));
    wander_turn.push_back(turn(w));
  }
  REQUIRE(plain_turn.size() > 8);
  CHECK(eval::finite_quantile(wander_turn, 0.5) > eval::finite_quantile(plain_turn, 0.5) + 0.05);
  CHECK_THROWS_AS(make_zoo(2, 7, ZooOptions{-0.1, 0}), samor::error);
  CHECK_THROWS_AS(make_zoo(2, 7, ZooOptions{0, 1e9}), samor::error);
}

TEST_CASE("zoo: warped time starts and ends with the clip and never runs backwards", "[zoo]") {
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    const auto tau = zoo::detail::Synth::warped_time(120, 0.05, 0.6, seed);
    REQUIRE(tau.size() == 120);
    CHECK(tau.front() == 0);
    CHECK(tau.back() == Approx(119 * 0.05));
    double lo = 1e9, hi = 0;
    for (std::size_t t = 1; t < tau.size(); ++t) {
      REQUIRE(tau[t] > tau[t - 1]);
      lo = std::min(lo, tau[t] - tau[t - 1]);
      hi = std::max(hi, tau[t] - tau[t - 1]);
    }
    CHECK(hi / lo > 1.3);  // the pace changes
  }
  const auto plain = zoo::detail::Synth::warped_time(10, 0.05, 0.0, 1);
  for (std::size_t t = 0; t < plain.size(); ++t) CHECK(plain[t] == static_cast<double>(t) * 0.05);
}

TEST_CASE("zoo: gaits have the right phase structure", "[zoo]") {
  // correlation of foot heights over a clip: in phase > 0.5, in anti-phase < -0.5
  auto corr = [](const std::vector<double>& a, const std::vector<double>& b) {
    const double n = static_cast<double>(a.size());
    double ma = 0, mb = 0;
    for (std::size_t i = 0; i < a.size(); ++i) {
      ma += a[i] / n;
      mb += b[i] / n;
    }
    double sab = 0, saa = 0, sbb = 0;
    for (std::size_t i = 0; i < a.size(); ++i) {
      sab += (a[i] - ma) * (b[i] - mb);
      saa += (a[i] - ma) * (a[i] - ma);
      sbb += (b[i] - mb) * (b[i] - mb);
    }
    return sab / std::sqrt(saa * sbb + 1e-300);
  };
  auto heights = [](const zoo::Clip& c) {
    const auto pose = forward_kinematics(c.character.skeleton, c.motion);
    const auto ends = end_site_positions(c.character.skeleton, pose);
    std::vector<std::vector<double>> h;
    for (const auto& leg : c.character.rig.legs) {
      std::vector<double> v;
      for (index_t t = 0; t < ends.extents()[0]; ++t) v.push_back(ends(t, leg.tip_site, 1));
      h.push_back(v);
    }
    return h;
  };
  Rng rng(3);
  for (int k = 0; k < 3; ++k) {
    Character dog = make_character(Family::quadruped, rng);
    ClipSpec s{MotionType::trot, 1.0, 0.6, 0.0, 100, 20};
    const auto h = heights(make_clip(dog, s, rng));  // legs: LF, RF, LH, RH
    REQUIRE(corr(h[0], h[3]) > 0.5);                 // diagonal pair together
    REQUIRE(corr(h[1], h[2]) > 0.5);
    REQUIRE(corr(h[0], h[1]) < -0.5);  // left and right front alternate
    Character bug = make_character(Family::hexapod, rng);
    s.type = MotionType::walk;
    const auto g = heights(make_clip(bug, s, rng));  // L1 R1 L2 R2 L3 R3: tripods L1 R2 L3 | R1 L2 R3
    REQUIRE(corr(g[0], g[3]) > 0.5);
    REQUIRE(corr(g[0], g[4]) > 0.5);
    REQUIRE(corr(g[0], g[1]) < -0.3);
    Character person = make_character(Family::biped, rng);
    const auto p = heights(make_clip(person, s, rng));
    REQUIRE(corr(p[0], p[1]) < -0.3);
  }
}

TEST_CASE("zoo: every motion of every family moves, idle moves a little", "[zoo]") {
  Rng rng(9);
  for (Family f : all_families)
    for (MotionType m : motions_for(f)) {
      double lo = 1e9, hi = 0;
      for (int k = 0; k < 3; ++k) {
        const zoo::Clip c = make_clip(f, m, rng);
        const double a = articulation(c), p = mean_path(c);
        lo = std::min(lo, std::max(a, p));
        hi = std::max(hi, std::max(a, p));
      }
      INFO(family_name(f) << " " << motion_name(m) << " min movement " << lo << " max " << hi);
      if (m == MotionType::idle) {
        REQUIRE(lo > 0.005);
      } else {
        REQUIRE(lo > 0.1);
      }
    }
}

TEST_CASE("zoo: speed and style change the motion", "[zoo]") {
  Rng rng(21);
  for (Family f : {Family::biped, Family::quadruped, Family::spider, Family::snake, Family::fish, Family::bird}) {
    const Character c = make_character(f, rng);
    const MotionType m = motions_for(f).front();
    auto travel = [&](double speed, double style) {
      ClipSpec s{m, speed, style, 0.0, 80, 20};
      const zoo::Clip clip = make_clip(c, s, rng);
      const auto pose = forward_kinematics(c.skeleton, clip.motion);
      const index_t T = pose.positions.extents()[0];
      return std::hypot(pose.positions(T - 1, 0, 0) - pose.positions(0, 0, 0), pose.positions(T - 1, 0, 2) - pose.positions(0, 0, 2));
    };
    INFO(family_name(f));
    REQUIRE(travel(1.6, 0.5) > 1.5 * travel(0.6, 0.5));
    if (!c.rig.legs.empty()) {
      auto lift = [&](double style) {
        ClipSpec s{m, 1.0, style, 0.0, 80, 20};
        const zoo::Clip clip = make_clip(c, s, rng);
        const auto pose = forward_kinematics(c.skeleton, clip.motion);
        const auto ends = end_site_positions(c.skeleton, pose);
        double top = 0;
        for (index_t t = 0; t < ends.extents()[0]; ++t) top = std::max(top, ends(t, c.rig.legs[0].tip_site, 1));
        return top;
      };
      REQUIRE(lift(1.0) > 1.3 * lift(0.0));
    }
  }
}

TEST_CASE("zoo: turning clips change heading in the asked direction", "[zoo]") {
  Rng rng(4);
  for (Family f : {Family::biped, Family::quadruped, Family::hexapod, Family::fish, Family::robot_legged})
    for (double dir : {1.0, -1.0}) {
      const Character c = make_character(f, rng);
      ClipSpec s{MotionType::turn, 1.0, 0.5, dir * 0.8, 20, 20};  // about 115 degrees in 1 s
      const zoo::Clip clip = make_clip(c, s, rng);
      const auto pose = forward_kinematics(c.skeleton, clip.motion);
      const index_t T = pose.positions.extents()[0], J = pose.positions.extents()[1];
      const Vec3 f0 = pose.rotation(0, 0, J) * Vec3{0, 0, 1}, f1 = pose.rotation(T - 1, 0, J) * Vec3{0, 0, 1};
      const double yaw = std::atan2(f0[2] * f1[0] - f0[0] * f1[2], f0[0] * f1[0] + f0[2] * f1[2]);  // + = to the left
      INFO(family_name(f) << " dir " << dir << " yaw " << yaw);
      REQUIRE(yaw * dir > 0.3);
      REQUIRE(clip.caption.find(dir > 0 ? "left" : "right") != std::string::npos);
    }
}

TEST_CASE("zoo: captions name the character and differ across clips", "[zoo]") {
  const auto zoo = make_zoo(120, 77);
  std::set<std::string> distinct;
  for (const auto& c : zoo) {
    INFO(c.caption);
    REQUIRE(!c.caption.empty());
    REQUIRE(c.caption.find(c.character.noun) != std::string::npos);
    distinct.insert(c.caption);
  }
  REQUIRE(distinct.size() >= 100);
  // the motion shows in the caption's verb
  Rng rng(1);
  REQUIRE(make_clip(Family::snake, MotionType::slither, rng).caption.find("slither") != std::string::npos);
  REQUIRE(make_clip(Family::fish, MotionType::swim, rng).caption.find("swim") != std::string::npos);
  REQUIRE(make_clip(Family::bird, MotionType::glide, rng).caption.find_first_of("gs") != std::string::npos);
  ClipSpec slow{MotionType::walk, 0.6, 0.5, 0.0, 40, 20}, fast{MotionType::walk, 1.6, 0.5, 0.0, 40, 20};
  const Character p = make_character(Family::biped, rng);
  const std::string cs = make_clip(p, slow, rng).caption, cf = make_clip(p, fast, rng).caption;
  REQUIRE((cs.find("slow") != std::string::npos || cs.find("leisurely") != std::string::npos));
  REQUIRE((cf.find("quick") != std::string::npos || cf.find("fast") != std::string::npos || cf.find("briskly") != std::string::npos));
}

TEST_CASE("zoo: joint names follow several conventions", "[zoo]") {
  const auto zoo = make_zoo(200, 31);
  std::set<std::string> conventions;
  std::map<std::string, int> patterns = {{"mixamorig:", 0}, {"Bip01", 0}, {".L", 0}, {"DEF-", 0}, {"ORG_", 0},
                                         {"BN_", 0},        {"left_", 0}, {"L_", 0}, {"_joint", 0}, {"Left", 0}};
  for (const auto& c : zoo) {
    conventions.insert(c.character.naming);
    for (auto& [pat, n] : patterns)
      for (const auto& name : c.character.skeleton.names)
        if (name.find(pat) != std::string::npos) {
          ++n;
          break;
        }
  }
  REQUIRE(conventions.size() >= 8);
  int present = 0;
  for (auto& [pat, n] : patterns) present += n > 0;
  REQUIRE(present >= 8);
  // a mixamo biped reads like one
  Rng rng(2);
  for (int k = 0; k < 200; ++k) {
    const Character c = make_character(Family::biped, rng);
    if (c.naming != "mixamo") continue;
    REQUIRE(c.skeleton.names[0] == "mixamorig:Hips");
    REQUIRE(c.skeleton.find("mixamorig:LeftUpLeg") >= 0);
    REQUIRE(c.skeleton.find("mixamorig:RightForeArm") >= 0);
    break;
  }
  // numbered chains
  bool tail_numbers = false;
  for (int k = 0; k < 50 && !tail_numbers; ++k) {
    const Character c = make_character(Family::quadruped, rng);
    for (const auto& n : c.skeleton.names) tail_numbers = tail_numbers || n.find("tail_01") != std::string::npos || n.find("Tail1") != std::string::npos;
  }
  REQUIRE(tail_numbers);
}

TEST_CASE("zoo: rotation orders vary between characters", "[zoo]") {
  Rng rng(6);
  std::set<std::array<int, 3>> orders;
  for (int k = 0; k < 60; ++k) orders.insert(rotation_order(make_character(Family::biped, rng).skeleton.channels[0]));
  REQUIRE(orders.size() >= 3);
}

TEST_CASE("zoo: make_clip rejects motions a robot arm cannot do", "[zoo]") {
  Rng rng(1);
  const Character c = make_character(Family::robot_arm, rng);
  ClipSpec s{MotionType::walk, 1, 0.5, 0, 40, 20};
  REQUIRE_THROWS_AS(make_clip(c, s, rng), samor::error);
  s.frames = 1;
  s.type = MotionType::idle;
  REQUIRE_THROWS_AS(make_clip(c, s, rng), samor::error);
}

TEST_CASE("zoo: part slots agree with each character's own layout", "[zoo][parts]") {
  // The zoo knows which chain is which limb, on which side, in which pair: ground truth for
  // part_slots, which sees only the rest pose and the tree. Scored: the side of every
  // sided limb joint; front for arms, wings and claws; for legs, the first pair front and
  // the last hind (a lone pair hind); the middle pairs of insects and spiders are ambiguous
  // by design (half front, half hind) and not scored.
  std::map<std::string, std::array<index_t, 4>> per_family;  // side ok/total, front-hind ok/total
  index_t tail_ok = 0, tail_total = 0, head_ok = 0, head_total = 0;
#if defined(__SANITIZE_ADDRESS__)
  const int clips = 300;  // the same code, half the clips: ASan makes this test 10x slower
#else
  const int clips = 600;
#endif
  for (const zoo::Clip& c : make_zoo(clips, 7)) {
    const PartSlots s = part_slots(canonicalize(c.character.skeleton, c.motion, 20.0));
    const zoo::Rig& r = c.character.rig;
    auto& f = per_family[family_name(c.character.family)];
    auto score = [&](const zoo::Limb& l, int front) {  // front: 1 front, 0 hind, -1 not scored
      if (l.side == Side::center) return;
      for (int j : l.joints) {
        const PartSlot h = s.hard[static_cast<std::size_t>(j)];
        const bool left = h == PartSlot::front_left || h == PartSlot::hind_left;
        const bool right = h == PartSlot::front_right || h == PartSlot::hind_right;
        ++f[1];
        f[0] += (l.side == Side::left && left) || (l.side == Side::right && right);
        if (front < 0) continue;
        ++f[3];
        f[2] += (left || right) && (h == PartSlot::front_left || h == PartSlot::front_right) == (front == 1);
      }
    };
    int last_pair = 0;
    for (const auto& l : r.legs) last_pair = std::max(last_pair, l.pair);
    for (const auto& l : r.legs) score(l, last_pair == 0 ? 0 : l.pair == 0 ? 1 : l.pair == last_pair ? 0 : -1);
    for (const auto* limbs : {&r.arms, &r.wings, &r.claws})
      for (const auto& l : *limbs) score(l, 1);
    for (int j : r.tail) {
      ++tail_total;
      tail_ok += s.hard[static_cast<std::size_t>(j)] == PartSlot::tail;
    }
    if (r.head > 0) {
      ++head_total;
      head_ok += s.hard[static_cast<std::size_t>(r.head)] == PartSlot::head;
    }
  }
  std::array<index_t, 4> all{};
  std::string table;
  for (const auto& [family, f] : per_family) {
    for (int i = 0; i < 4; ++i) all[static_cast<std::size_t>(i)] += f[static_cast<std::size_t>(i)];
    if (f[1] > 0)
      table += family + " " + std::to_string(f[0]) + "/" + std::to_string(f[1]) + " " + std::to_string(f[2]) + "/" +
               std::to_string(f[3]) + "; ";
  }
  WARN("zoo limb joints on the right side " << all[0] << " of " << all[1] << ", front/hind right " << all[2] << " of "
                                            << all[3] << " (" << table << "); tail joints tail " << tail_ok << " of "
                                            << tail_total << ", heads head " << head_ok << " of " << head_total);
  REQUIRE(all[1] > 5000);
  // Measured 2026-12-14 on 600 clips: 11208/11476 sides, 8704/8776 front/hind (before the
  // mirror-plane search: 6290 and 5891; spiders, crabs and legged robots were mostly wrong);
  // on 300: 5612/5732 and 4342/4378, hexapods the lowest family at 552/618.
  CHECK(static_cast<double>(all[0]) >= 0.95 * static_cast<double>(all[1]));
  CHECK(static_cast<double>(all[2]) >= 0.97 * static_cast<double>(all[3]));
  for (const auto& [family, f] : per_family) {
    INFO(family);
    CHECK(static_cast<double>(f[0]) >= 0.85 * static_cast<double>(f[1]));
  }
}

TEST_CASE("zoo: every character keeps its left where it was built (its root's +X)", "[zoo][parts]") {
  // The zoo builds every character facing +Z with an unrotated root: rig_left must keep its
  // root's +X (a wrong reading would turn the canonical frame of a training clip). Fish,
  // snakes and robot arms also have most bones along one axis, as degenerate bind poses do.
  index_t kept = 0, clips = 0, along = 0;
  for (const zoo::Clip& c : make_zoo(400, 11)) {
    const CanonicalClip cc = canonicalize(c.character.skeleton, c.motion, 20.0);
    const StandingPose sp = standing_pose(cc);
    ++clips;
    kept += rig_left(cc, sp)[0] == 1.0;
    along += bones_along_one_axis(c.character.skeleton) >= 0.55;
    // Every zoo rest pose that stands is upright: none lies on its side.
    INFO(family_name(c.character.family));
    CHECK(sp.source != StandingPose::rest_stood_up);
  }
  WARN("zoo: rig_left +X for " << kept << " of " << clips << " (" << along << " with most bones along one axis)");
  CHECK(along > 20);
  CHECK(kept == clips);
}

TEST_CASE("zoo: a character authored rolled onto its side keeps its slots, scale and anchor", "[zoo][parts]") {
  // A T-pose rolled a quarter turn about its facing axis is as tall as the standing one (the
  // arms span the height), so height alone passes it as standing; the mirror plane of its limbs
  // lies flat. The same motion on the rolled rig (reexpress: the root rolls it back in every
  // frame) must read the rig's body from its rest pose stood up, with the plain rig's slots.
  index_t rolled = 0;
  const double quarter = 3.14159265358979323846 / 2;
  for (const zoo::Clip& c : make_zoo(120, 5)) {
    const Family fam = c.character.family;
    if (fam != Family::biped && fam != Family::biped_fingers && fam != Family::bird) continue;
    const auto& sk = c.character.skeleton;
    const CanonicalClip plain = canonicalize_rig(sk, c.motion, 20.0, RigFacing::root_z);
    const StandingPose plain_sp = standing_pose(plain);
    if (plain_sp.source != StandingPose::rest) continue;
    const PartSlots want = part_slots(plain, plain_sp);
    const auto want_anchor = standing_anchor(plain, plain_sp);
    for (double angle : {quarter, -quarter}) {
      INFO(family_name(fam) << " " << c.caption << ", rolled " << angle);
      const auto r = reexpress(sk, c.motion, std::vector<Mat3>(sk.names.size(), axis_rotation(2, angle)));
      REQUIRE(r);
      const CanonicalClip cr = canonicalize_rig(r->first, r->second, 20.0, RigFacing::root_z);
      CHECK(lies_on_its_side(r->first, rest_positions(r->first), plain.frame.up_axis));
      const StandingPose sp = standing_pose(cr);
      CHECK(sp.source == StandingPose::rest_stood_up);
      const PartSlots got = part_slots(cr, sp);
      CHECK(got.hard == want.hard);
      CHECK(got.geometric == want.geometric);
      CHECK(cr.frame.scale == Approx(plain.frame.scale).epsilon(1e-9));
      // The anchor is the plain rig's: the same rest pose, stood up by a quarter turn exactly
      // (not by how the clip leans).
      const auto anchor = standing_anchor(cr, sp);
      double worst = 0;
      for (index_t i = 0; i < anchor.size(); ++i) worst = std::max(worst, std::abs(anchor.data()[i] - want_anchor.data()[i]));
      CHECK(worst < 1e-9);
      ++rolled;
    }
  }
  CHECK(rolled >= 20);
}

TEST_CASE("zoo: bind-pose rigs rolled about their bones keep every joint where it was", "[zoo]") {
  // bind_roll turns each joint's frame of a flat bind pose about its bone by up to that many
  // degrees: the first child stays on the joint's +X, the other axes point elsewhere, and the
  // motion is rewritten so that every joint lands where it did (reexpress).
  const int n = 24;
  ZooOptions flat, rolled;
  flat.flat_bind_pose = rolled.flat_bind_pose = 1;
  rolled.bind_roll = 180;
  const auto plain = make_zoo(n, 11), a = make_zoo(n, 11, flat), b = make_zoo(n, 11, rolled);
  int turned = 0, joints = 0;
  for (int i = 0; i < n; ++i) {
    const auto &p = plain[static_cast<std::size_t>(i)], &f = a[static_cast<std::size_t>(i)], &r = b[static_cast<std::size_t>(i)];
    INFO(p.caption);
    const auto& sk = r.character.skeleton;
    REQUIRE(sk.names == p.character.skeleton.names);
    REQUIRE(r.caption == f.caption);
    const auto fp = forward_kinematics(p.character.skeleton, p.motion).positions, fr = forward_kinematics(sk, r.motion).positions;
    REQUIRE(fp.extents() == fr.extents());
    double worst = 0;
    for (index_t k = 0; k < fp.size(); ++k) worst = std::max(worst, std::abs(fp.data()[k] - fr.data()[k]));
    CHECK(worst < 1e-6 * (1 + std::abs(fp.data()[0])));
    if (sk.offsets == p.character.skeleton.offsets) continue;  // a rig that cannot be re-expressed stays plain
    // Each joint's first child with an offset lies on its +X, rolled or not.
    for (std::size_t j = 1; j < sk.names.size(); ++j) {
      int rotations = 0;
      for (Channel ch : sk.channels[j]) rotations += is_rotation(ch);
      if (rotations != 3) continue;  // a joint that cannot turn keeps its parent's frame
      for (std::size_t c = j + 1; c < sk.names.size(); ++c)
        if (sk.parents[c] == static_cast<int>(j) && norm(sk.offsets[c]) > 1e-9) {
          CHECK(std::abs(sk.offsets[c][1]) + std::abs(sk.offsets[c][2]) < 1e-9 * (1 + norm(sk.offsets[c])));
          CHECK(sk.offsets[c][0] > 0);
          ++joints;
          break;
        }
    }
    turned += sk.offsets != f.character.skeleton.offsets;  // the other children's offsets move with the roll
  }
  CHECK(joints > 100);
  CHECK(turned > n / 2);
  ZooOptions bad;
  bad.bind_roll = 181;
  CHECK_THROWS_AS(make_zoo(2, 7, bad), samor::error);
}
