// SPDX-License-Identifier: MIT
// Types of the procedural zoo (samor/skeleton/zoo.hpp): families, motion types, the rig
// layout of a generated character, clip specifications, and small rotation helpers.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include <samor/skeleton/detail/zoo_naming.hpp>
#include <samor/skeleton/rotation.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor::zoo {

/// Kinds of characters the zoo makes.
enum class Family : std::uint8_t {
  biped,          // human-like, no fingers
  biped_fingers,  // human-like with five-fingered hands
  quadruped,      // dogs, cats, horses, deer, bears, foxes: spine, neck, head, tail, four legs
  hexapod,        // insects: six legs, antennae, abdomen
  spider,         // eight legs, abdomen, pedipalps
  crab,           // eight walking legs, two claws, eye stalks; walks sideways
  snake,          // 10 to 40 body segments and a head
  bird,           // wings, two legs, neck, tail
  fish,           // body chain, tail fin, pectoral / pelvic / dorsal fins
  robot_arm,      // fixed base, 4 to 7 revolute joints, optional gripper
  robot_legged,   // quadruped or hexapod robots
};
inline constexpr std::array<Family, 11> all_families = {
    Family::biped,  Family::biped_fingers, Family::quadruped, Family::hexapod,   Family::spider,      Family::crab,
    Family::snake,  Family::bird,          Family::fish,      Family::robot_arm, Family::robot_legged};

/// Kinds of motion.
enum class MotionType : std::uint8_t { walk, trot, run, turn, jump, idle, flap, glide, slither, swim, wave, scuttle, reach };
inline constexpr std::array<MotionType, 13> all_motion_types = {
    MotionType::walk, MotionType::trot,  MotionType::run,     MotionType::turn, MotionType::jump,
    MotionType::idle, MotionType::flap,  MotionType::glide,   MotionType::slither, MotionType::swim,
    MotionType::wave, MotionType::scuttle, MotionType::reach};

inline const char* family_name(Family f) noexcept {
  static const char* n[] = {"biped", "biped_fingers", "quadruped", "hexapod",   "spider",      "crab",
                            "snake", "bird",          "fish",      "robot_arm", "robot_legged"};
  return n[static_cast<int>(f)];
}
inline const char* motion_name(MotionType m) noexcept {
  static const char* n[] = {"walk", "trot",    "run",  "turn", "jump",    "idle",  "flap",
                            "glide", "slither", "swim", "wave", "scuttle", "reach"};
  return n[static_cast<int>(m)];
}

/// A chain of joints leaving the body (a leg, arm, wing, fin, antenna, finger, claw).
struct Limb {
  std::vector<int> joints;  // from the attachment outwards (parents before children)
  int ik = 0;               // legs: joints[ik], joints[ik + 1] start the two IK segments; the joints
                            // after them keep the heading (feet stay flat); earlier ones are fixed
  int tip_site = -1;        // End Site at the tip (index into Skeleton::end_sites), -1 if none
  Side side = Side::center;
  int pair = 0;             // 0 = front-most pair
  Vec3 pole{0, 0, 1};       // legs: the knee's direction in the body frame
};

/// The functional layout of a zoo skeleton: which joints form which parts. Ground truth for
/// part-slot labels, and what the motion synthesizer drives.
struct Rig {
  int root = 0;
  std::vector<int> spine;  // from the root towards the chest / head
  std::vector<int> neck;   // neck joints (head excluded)
  int head = -1;
  int jaw = -1;
  std::vector<int> tail;  // tail chain from the body outwards
  std::vector<int> body;  // snake / fish: the body chain from the head end backwards
  std::vector<Limb> legs, arms, wings, fins, antennae, fingers, claws, extras;
  std::vector<int> arm_axes;  // robot_arm: per joint of arms[0], 0 = pitch (x), 1 = yaw / roll (y)
  double height = 1;          // rest-pose extents (file units)
  double length = 1;          // along z
  double width = 1;           // along x
  double leg_length = 0;      // rest height of the hips / leg attachments above the floor
  double stride_ref = 0;      // the foot travel a stance may cover (horizontal, file units)
  double body_length = 1;     // a characteristic length for speeds (body lengths per second)
  bool hexapod_robot = false;
};

/// A generated character.
struct Character {
  Skeleton skeleton;
  Family family = Family::biped;
  std::string naming;                // the joint naming convention (naming_name(Naming))
  Rig rig;
  std::string noun;                  // "person", "dog", "spider", "robot arm" ... (used in captions)
  std::vector<std::string> traits;   // caption adjectives: "tall", "long-tailed", ...
};

/// What a clip should show.
struct ClipSpec {
  MotionType type = MotionType::walk;
  double speed = 1.0;  // about 0.5 (slow) to 2 (fast); 1 is a typical pace for the character
  double style = 0.5;  // 0 (subdued: small steps, low amplitude) to 1 (exaggerated)
  double turn = 0.0;   // -1 .. 1: heading change (positive = to the character's left)
  int frames = 80;
  double fps = 20;
  // How far the clip departs from clean procedural motion, towards real capture (ZooOptions):
  double pace_variation = 0;         // slow changes of pace: the clip's time runs at 1 +- about this (0: constant)
  double tremor = 0;                 // degrees: slow random turns of every joint but the root (0: none)
  double heading_wander = 0;         // rad/s: how far a walk's yaw rate drifts (0: a straight line or a steady arc)
  std::uint64_t variation_seed = 0;  // draws those two, apart from the clip's own random stream
};

/// A character, its motion, what was asked for and a caption.
struct Clip {
  Character character;
  Motion motion;
  ClipSpec spec;
  std::string caption;
};

namespace detail {

inline Vec3 normalized(const Vec3& v) {
  const double n = norm(v);
  return n > 1e-12 ? v * (1.0 / n) : Vec3{0, 0, 0};
}
inline Mat3 rot_x(double a) { return axis_rotation(0, a); }
inline Mat3 rot_y(double a) { return axis_rotation(1, a); }
inline Mat3 rot_z(double a) { return axis_rotation(2, a); }
/// Orthonormal frame with columns (d, n', d x n'), n' = n made orthogonal to d.
inline Mat3 frame_of(const Vec3& d0, const Vec3& n0) {
  const Vec3 d = normalized(d0);
  Vec3 n = n0 - d * dot(d, n0);
  if (norm(n) < 1e-9) n = std::abs(d[1]) < 0.9 ? cross(d, Vec3{0, 1, 0}) : cross(d, Vec3{1, 0, 0});
  n = normalized(n);
  const Vec3 b = cross(d, n);
  return {{{d[0], n[0], b[0]}, {d[1], n[1], b[1]}, {d[2], n[2], b[2]}}};
}
/// The rotation taking direction d0 to d1 and (the part orthogonal to d0 of) n0 to n1.
inline Mat3 align(const Vec3& d0, const Vec3& n0, const Vec3& d1, const Vec3& n1) {
  return frame_of(d1, n1) * transpose(frame_of(d0, n0));
}
inline double smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3 - 2 * x);
}
inline double min_jerk(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * x * (10 + x * (-15 + 6 * x));
}
inline constexpr double pi = 3.14159265358979323846;

}  // namespace detail
}  // namespace samor::zoo
