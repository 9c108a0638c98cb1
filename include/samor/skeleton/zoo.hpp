// SPDX-License-Identifier: MIT
// The procedural character zoo: the library's built-in training data. Randomized skeletons of
// eleven families (bipeds with and without fingers, quadrupeds, insects, spiders, crabs,
// snakes, birds, fish, robot arms, legged robots; 5 to 96 joints) with joint names in many
// conventions, procedural clips of the motions that fit each family (walk, trot, run, turn,
// jump, idle, flap, glide, slither, swim, wave, scuttle, reach) and a caption for every clip.
// Everything is deterministic for a seed.
//
//   samor::Rng rng(7);
//   auto c = samor::zoo::make_character(samor::zoo::Family::spider, rng);
//   auto clip = samor::zoo::make_clip(samor::zoo::Family::bird, samor::zoo::MotionType::flap, rng);
//   auto zoo = samor::zoo::make_zoo(1000, 42);  // families and their motions covered evenly
//
// Conventions: Y up, facing +Z at frame 0, +X is the character's left, metres, rest pose with
// its lowest point on the floor (y = 0), root at the origin of the floor plane at frame 0.
// Channels: root Xposition Yposition Zposition + three rotations, every other joint three
// rotations, one rotation order per character (ZXY, ZYX, XYZ, YXZ, YZX or XZY); an End Site
// on every leaf.
#pragma once

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/random.hpp>
#include <samor/skeleton/detail/zoo_bodies.hpp>
#include <samor/skeleton/detail/zoo_motion.hpp>
#include <samor/skeleton/detail/zoo_naming.hpp>
#include <samor/skeleton/detail/zoo_types.hpp>
#include <samor/skeleton/reexpress.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor::zoo {

/// The motions that make sense for a family (every one of them is implemented for it).
inline std::vector<MotionType> motions_for(Family f) {
  using M = MotionType;
  switch (f) {
    case Family::biped:
    case Family::biped_fingers: return {M::walk, M::run, M::turn, M::jump, M::idle, M::wave};
    case Family::quadruped: return {M::walk, M::trot, M::run, M::turn, M::jump, M::idle};
    case Family::hexapod: return {M::walk, M::scuttle, M::turn, M::idle};
    case Family::spider: return {M::walk, M::scuttle, M::turn, M::jump, M::idle};
    case Family::crab: return {M::walk, M::scuttle, M::turn, M::idle, M::wave};
    case Family::snake: return {M::slither, M::turn, M::idle};
    case Family::bird: return {M::walk, M::run, M::turn, M::jump, M::idle, M::flap, M::glide};
    case Family::fish: return {M::swim, M::turn, M::idle};
    case Family::robot_arm: return {M::wave, M::reach, M::turn, M::idle};
    case Family::robot_legged: return {M::walk, M::trot, M::run, M::turn, M::jump, M::idle};
  }
  return {};
}

/// A random character of a family.
inline Character make_character(Family f, Rng& rng) {
  switch (f) {
    case Family::biped: return detail::build_biped(rng, false);
    case Family::biped_fingers: return detail::build_biped(rng, true);
    case Family::quadruped: return detail::build_quadruped(rng);
    case Family::hexapod: return detail::build_hexapod(rng);
    case Family::spider: return detail::build_spider(rng);
    case Family::crab: return detail::build_crab(rng);
    case Family::snake: return detail::build_snake(rng);
    case Family::bird: return detail::build_bird(rng);
    case Family::fish: return detail::build_fish(rng);
    case Family::robot_arm: return detail::build_robot_arm(rng);
    case Family::robot_legged: return detail::build_robot_legged(rng);
  }
  throw error("samor::zoo::make_character: unknown family");
}

namespace detail {

inline const std::string& choose(Rng& rng, const std::vector<std::string>& v) {
  return v[static_cast<std::size_t>(rng.below(v.size()))];
}

inline std::string with_article(const std::string& phrase) {
  const char c = phrase.empty() ? 'x' : phrase[0];
  const bool vowel = c == 'a' || c == 'e' || c == 'i' || c == 'o' || c == 'u';
  return (vowel ? "an " : "a ") + phrase;
}

/// The caption of a clip: family noun, motion, speed adverb, direction where relevant.
inline std::string make_caption(const Character& c, const ClipSpec& s, Rng& rng) {
  using M = MotionType;
  const Family f = c.family;
  const bool biped = f == Family::biped || f == Family::biped_fingers;
  const std::string side = s.turn > 0 ? "left" : "right";
  const double dur = s.frames / s.fps;
  std::string subject = c.noun;
  if (!c.traits.empty() && rng.uniform() < 0.5) subject = choose(rng, c.traits) + " " + subject;
  subject = rng.uniform() < 0.75 ? with_article(subject) : "the " + subject;
  std::string verb;
  bool locomotion = true;
  const bool slow = s.speed < 0.8, fast = s.speed > 1.3;
  switch (s.type) {
    case M::walk:
      verb = f == Family::crab ? "walks sideways to the " + std::string(s.turn >= 0 ? "left" : "right")
             : slow           ? choose(rng, {"walks", "strolls", "walks forward"})
                              : choose(rng, {"walks", "walks forward", "walks ahead"});
      break;
    case M::trot: verb = choose(rng, {"trots", "trots forward", "trots along"}); break;
    case M::run:
      verb = f == Family::quadruped ? choose(rng, {"gallops", "runs", "races"})
             : biped               ? (slow ? "jogs" : fast ? choose(rng, {"sprints", "runs fast"}) : choose(rng, {"runs", "runs forward"}))
             : f == Family::robot_legged ? choose(rng, {"bounds forward", "runs"})
                                         : "runs";
      break;
    case M::scuttle:
      verb = f == Family::crab ? "scuttles sideways to the " + std::string(s.turn >= 0 ? "left" : "right")
                               : choose(rng, {"scuttles", "scurries", "scuttles forward"});
      break;
    case M::turn: {
      locomotion = false;
      double yaw = 0;
      if (f == Family::robot_arm) yaw = 90 + 90 * std::min(1.0, std::abs(s.turn));
      else yaw = (50 + 80 * std::min(1.0, std::abs(s.turn))) * std::sqrt(s.speed) * dur;
      if (f == Family::robot_arm) verb = "rotates its base to the " + side;
      else if (f == Family::snake) verb = choose(rng, {"slithers in a curve to the ", "turns to the "}) + side;
      else if (f == Family::fish) verb = choose(rng, {"swims in a turn to the ", "turns to the "}) + side;
      else if (yaw > 300) verb = choose(rng, {"turns around in a circle to the ", "spins around to the "}) + side;
      else if (yaw > 150) verb = choose(rng, {"turns around to the ", "turns back to the "}) + side;
      else verb = choose(rng, {"turns to the ", "turns ", "turns towards the "}) + side;
      if (verb == "turns " + side) verb = "turns " + side;
      break;
    }
    case M::jump:
      locomotion = false;
      verb = f == Family::bird ? (s.speed < 0.75 ? "hops in place" : "hops forward")
             : f == Family::spider ? (s.speed < 0.75 ? "jumps in place" : "pounces forward")
             : s.speed < 0.75      ? choose(rng, {"jumps in place", "jumps up"})
                                   : choose(rng, {"jumps forward", "leaps forward"});
      if (std::abs(s.turn) > 0.3) verb += ", turning to the " + side;
      break;
    case M::idle:
      locomotion = false;
      verb = f == Family::fish        ? choose(rng, {"hovers in place", "idles in the water", "floats, gently beating its fins"})
             : f == Family::snake     ? choose(rng, {"rests, swaying its head", "lies still, raising its head"})
             : f == Family::robot_arm ? choose(rng, {"holds its pose", "idles with small adjustments"})
             : f == Family::bird      ? choose(rng, {"stands and pecks at the ground", "stands still, looking around"})
             : f == Family::crab      ? choose(rng, {"stands still, snapping its claws", "waits, moving its claws"})
             : s.style > 0.5          ? choose(rng, {"looks around", "stands and looks around"})
                                      : choose(rng, {"stands still", "stands idle", "waits, breathing calmly"});
      break;
    case M::flap: verb = choose(rng, {"flies, flapping its wings", "flaps its wings and flies forward", "flies forward"}); break;
    case M::glide:
      verb = choose(rng, {"glides", "soars"});
      if (std::abs(s.turn) * 0.8 * dur > 5.5) verb += " in a wide circle to the " + side;
      break;
    case M::slither: verb = choose(rng, {"slithers forward", "slithers along the ground", "slithers"}); break;
    case M::swim: verb = choose(rng, {"swims forward", "swims", "swims ahead"}); break;
    case M::wave:
      locomotion = false;
      {
        const std::string arm = s.turn <= 0 ? "right" : "left";
        const std::string their = c.noun == "man" ? "his" : c.noun == "woman" ? "her" : c.noun == "humanoid" ? "its" : "their";
        verb = biped ? choose(rng, {"waves " + their + " " + arm + " hand", "waves " + their + " " + arm + " arm",
                                    "raises " + their + " " + arm + " arm and waves"})
               : f == Family::crab ? "waves its " + arm + " claw"
                                   : choose(rng, {"waves from side to side", "sways back and forth as if waving"});
      }
      break;
    case M::reach: locomotion = false; verb = choose(rng, {"reaches out to several points and returns", "reaches forward and back"}); break;
  }
  std::vector<std::string> mods;
  if (s.type != M::idle) {
    if (slow) mods.push_back(choose(rng, {"slowly", "leisurely", "at a slow pace"}));
    else if (fast) mods.push_back(choose(rng, {"quickly", "fast", "briskly", "at a fast pace"}));
    else if (rng.uniform() < 0.3) mods.push_back(choose(rng, {"at a steady pace", "steadily"}));
  }
  const bool calm_verb = verb.find("calmly") != std::string::npos || verb.find("gently") != std::string::npos;
  if (calm_verb) {
  } else if (s.style < 0.25) mods.push_back(locomotion && f != Family::snake && f != Family::fish && s.type != M::glide && s.type != M::flap
                                         ? choose(rng, {"gently", "calmly", "with small steps"})
                                         : choose(rng, {"gently", "calmly"}));
  else if (s.style > 0.75)
    mods.push_back(locomotion && f != Family::snake && f != Family::fish && s.type != M::glide && s.type != M::flap
                       ? choose(rng, {"energetically", "vigorously", "with big strides"})
                       : choose(rng, {"energetically", "vigorously"}));
  if (locomotion && s.type != M::glide && f != Family::crab && std::abs(s.turn) > 0.15)
    mods.push_back(std::abs(s.turn) * 0.6 * dur > 5.5 ? "in a circle to the " + side : "curving to the " + side);
  auto one_word = [](const std::string& w) { return w.find(' ') == std::string::npos; };
  if (mods.size() > 1 && rng.uniform() < 0.5) std::swap(mods[0], mods[1]);
  std::string out = subject + " " + verb;
  for (std::size_t i = 0; i < mods.size(); ++i) {
    if (i == 1 && one_word(mods[0]) && one_word(mods[1])) out += " and " + mods[i];
    else out += (i == 0 ? " " : ", ") + mods[i];
  }
  return out;
}

inline std::uint64_t mix_seed(std::uint64_t seed, std::uint64_t i) {
  std::uint64_t z = seed + 0x9e3779b97f4a7c15ULL * (i + 1);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

}  // namespace detail

/// A random specification of a motion type.
inline ClipSpec random_spec(MotionType m, Rng& rng) {
  ClipSpec s;
  s.type = m;
  s.speed = std::exp(rng.uniform(std::log(0.6), std::log(1.7)));
  s.style = rng.uniform();
  const double sign = rng.uniform() < 0.5 ? -1.0 : 1.0;
  switch (m) {
    case MotionType::turn: s.turn = sign * rng.uniform(0.3, 1.0); break;
    case MotionType::wave:
    case MotionType::scuttle: s.turn = sign * rng.uniform(0.2, 1.0); break;
    case MotionType::idle:
    case MotionType::reach: s.turn = 0; break;
    case MotionType::jump: s.turn = rng.uniform() < 0.3 ? rng.uniform(-1.0, 1.0) : 0.0; break;
    default: s.turn = rng.uniform() < 0.5 ? 0.0 : rng.uniform(-0.7, 0.7); break;
  }
  s.frames = 48 + static_cast<int>(rng.below(73));
  s.fps = 20;
  return s;
}

/// A clip of a given character.
inline Clip make_clip(const Character& c, const ClipSpec& spec, Rng& rng) {
  if (spec.frames < 2 || !(spec.fps > 0)) throw error("samor::zoo::make_clip: needs frames >= 2 and fps > 0");
  detail::Synth s(c, spec, rng);
  using M = MotionType;
  const Family f = c.family;
  if (f == Family::robot_arm) {
    if (spec.type != M::wave && spec.type != M::reach && spec.type != M::turn && spec.type != M::idle)
      throw error(std::string("samor::zoo::make_clip: a robot arm cannot ") + motion_name(spec.type));
    detail::robot_arm_clip(s);
  } else if (f == Family::snake) {
    detail::snake_clip(s);
  } else if (f == Family::fish) {
    detail::fish_clip(s);
  } else if (f == Family::bird && (spec.type == M::flap || spec.type == M::glide)) {
    detail::flight_clip(s);
  } else {
    detail::legged_clip(s);
  }
  Clip clip;
  clip.motion = s.finish();
  clip.spec = spec;
  clip.caption = detail::make_caption(c, spec, rng);
  clip.character = c;
  return clip;
}

/// A random character of the family doing motion m with a random specification.
inline Clip make_clip(Family f, MotionType m, Rng& rng) {
  Character c = make_character(f, rng);
  const ClipSpec spec = random_spec(m, rng);
  return make_clip(c, spec, rng);
}

/// Every (family, motion) pair that motions_for allows, in a fixed order.
inline std::vector<std::pair<Family, MotionType>> zoo_pairs() {
  std::vector<std::pair<Family, MotionType>> p;
  for (Family f : all_families)
    for (MotionType m : motions_for(f)) p.emplace_back(f, m);
  return p;
}

/// How far zoo clips depart from clean procedural motion towards real capture. Each clip draws
/// its own amount uniformly between 0 and these (ClipSpec::pace_variation, tremor) from a stream
/// of its own, so that the characters, motions and everything else stay those of the plain zoo
/// (all zero, the default). `samor stats` measures the zoo against real files (docs/QUALITY.md).
struct ZooOptions {
  double pace_variation = 0;  // the most a clip's pace swings (0.3: its time runs at 1 +- 0.3)
  double tremor = 0;          // degrees: the most a joint's slow random wobble turns it
  double heading_wander = 0;  // rad/s: the most a walking, trotting or running clip's yaw rate drifts
  double flat_bind_pose = 0;  // the share of characters written in a bind pose with the bones along
                              // one axis (reexpress with flat_bind_frames: the same motion, every
                              // joint's +X along its first child), as many real exporters write rigs
  double bind_roll = 0;       // degrees: the most each joint of such a rig is rolled about its bone
                              // (exporters orient the other two axes differently; 0: the shortest turn)
};

/// count clips, each a new character; every consecutive block of zoo_pairs().size() clips
/// covers every (family, motion) pair once (in a seeded order). Clip i depends only on
/// (seed, i, options), so a longer zoo extends a shorter one.
inline std::vector<Clip> make_zoo(int count, std::uint64_t seed, const ZooOptions& options = {}) {
  if (!(options.pace_variation >= 0 && options.pace_variation <= 0.9) || !(options.tremor >= 0 && options.tremor <= 30) ||
      !(options.flat_bind_pose >= 0 && options.flat_bind_pose <= 1) || !(options.heading_wander >= 0 && options.heading_wander <= 3) ||
      !(options.bind_roll >= 0 && options.bind_roll <= 180))
    throw error("samor::zoo::make_zoo: pace_variation must be in [0, 0.9], tremor in [0, 30] degrees, heading_wander in "
                "[0, 3] rad/s, flat_bind_pose in [0, 1] and bind_roll in [0, 180] degrees");
  const auto pairs = zoo_pairs();
  const std::size_t P = pairs.size();
  std::vector<Clip> out;
  out.reserve(static_cast<std::size_t>(std::max(0, count)));
  std::vector<std::size_t> perm;
  std::size_t round = static_cast<std::size_t>(-1);
  for (int i = 0; i < count; ++i) {
    const std::size_t r = static_cast<std::size_t>(i) / P;
    if (r != round) {
      round = r;
      perm.resize(P);
      for (std::size_t k = 0; k < P; ++k) perm[k] = k;
      Rng pr(detail::mix_seed(seed ^ 0x5a4f4f5a4f4fULL, r));
      for (std::size_t k = P; k-- > 1;) std::swap(perm[k], perm[static_cast<std::size_t>(pr.below(k + 1))]);
    }
    const auto& fm = pairs[perm[static_cast<std::size_t>(i) % P]];
    Rng rng(detail::mix_seed(seed, static_cast<std::uint64_t>(i)));
    // As make_clip(family, motion, rng) draws, with the variation from a stream of its own.
    Character c = make_character(fm.first, rng);
    ClipSpec spec = random_spec(fm.second, rng);
    bool flat = false;
    if (options.pace_variation > 0 || options.tremor > 0 || options.flat_bind_pose > 0 || options.heading_wander > 0) {
      Rng vr(detail::mix_seed(seed ^ 0x7661726961746eULL, static_cast<std::uint64_t>(i)));
      spec.pace_variation = options.pace_variation * vr.uniform();
      spec.tremor = options.tremor * vr.uniform();
      spec.variation_seed = vr.next();
      flat = vr.uniform() < options.flat_bind_pose;
      spec.heading_wander = options.heading_wander * vr.uniform();
    }
    Clip clip = make_clip(c, spec, rng);
    if (flat) {  // a rig with a joint of one or two rotation channels stays as it is
      std::vector<double> roll;  // each joint's roll about its bone, from a stream of its own
      if (options.bind_roll > 0) {
        Rng rr(detail::mix_seed(spec.variation_seed ^ 0x726f6c6cULL, static_cast<std::uint64_t>(i)));
        for (index_t j = 0; j < clip.character.skeleton.joint_count(); ++j)
          roll.push_back((2 * rr.uniform() - 1) * options.bind_roll * std::numbers::pi / 180);
      }
      if (auto r = reexpress(clip.character.skeleton, clip.motion, flat_bind_frames(clip.character.skeleton, roll))) {
        clip.character.skeleton = std::move(r->first);
        clip.motion = std::move(r->second);
      }
    }
    out.push_back(std::move(clip));
  }
  return out;
}

}  // namespace samor::zoo
