// SPDX-License-Identifier: MIT
// Joint naming conventions of the procedural zoo: a joint is described once by its meaning
// (side, words such as {"upperleg"} or {"leg2", "femur"}, a chain index) and rendered in the
// convention a character was given: mixamo ("mixamorig:LeftUpLeg"), CMU-style camel case
// ("LeftUpLeg"), 3ds Max Biped ("Bip01 L Thigh", "Bip01_L_Thigh"), snake_case
// ("left_upper_leg", "tail_03"), Blender ("thigh.L", "tail.002"), Rigify deform bones
// ("DEF-thigh.L"), "ORG_" / "BN_" prefixes, SMPL's joint-centred names ("L_Knee" for the
// lower leg, also "l_knee"), URDF and ANYmal robot names ("FL_thigh_joint", "LF_HFE") and
// numbered rigs ("Bone.007", "joint_12"). These are what a name normalizer has to handle.
#pragma once

#include <array>
#include <cctype>
#include <cstdint>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

namespace samor::zoo {

/// Which side of the body a joint is on (+X is the character's left; it faces +Z).
enum class Side : std::uint8_t { center, left, right };

/// The joint naming conventions of the zoo.
enum class Naming : std::uint8_t {
  mixamo,            // mixamorig:LeftUpLeg, mixamorig:Spine1
  camel,             // LeftUpLeg, Spine1, Tail3 (CMU / BVH exporters)
  bip01,             // Bip01 L Thigh, Bip01 Spine1
  bip01_underscore,  // Bip01_L_Thigh
  snake_case,        // left_upper_leg, tail_03 (or l_upper_leg, tail3)
  blender,           // thigh.L, spine.001
  rigify_def,        // DEF-thigh.L
  org_prefix,        // ORG_left_upper_leg
  bn_prefix,         // BN_Thigh_L, BN_Tail_01
  smpl,              // L_Hip (the upper leg), L_Knee, Pelvis, Spine1
  smpl_lower,        // l_hip, l_knee
  urdf,              // FL_thigh_joint, shoulder_lift_joint
  anymal,            // LF_HAA, LF_HFE, LF_KFE
  numbered,          // Bone, Bone.001 / joint_1, joint_2
};

inline const char* naming_name(Naming n) noexcept {
  static const char* names[] = {"mixamo",     "camel",      "bip01",     "bip01_underscore", "snake_case",
                                "blender",    "rigify_def", "org_prefix", "bn_prefix",       "smpl",
                                "smpl_lower", "urdf",       "anymal",    "numbered"};
  return names[static_cast<int>(n)];
}

namespace detail {

/// What a joint is, independent of naming convention.
struct Sem {
  Side side = Side::center;
  std::vector<std::string> words;  // lower-case tokens; a few are translated per convention
  int index = 0;                   // 1-based position in a chain, 0 for none
  bool always_number = true;       // false: the first of a chain is unnumbered in camel/bip (Spine, Spine1)
};

inline std::string capitalize(std::string w) {
  if (!w.empty()) w[0] = static_cast<char>(std::toupper(static_cast<unsigned char>(w[0])));
  return w;
}
inline std::string pad_number(int k, int width) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%0*d", width, k);
  return buf;
}

/// Convention-specific words for the tokens of human-like and robot anatomy.
inline std::string translate(const std::string& w, Naming n) {
  // columns: camel/mixamo, bip01, snake/org, blender/rigify, smpl, urdf
  struct Row {
    const char* token;
    const char* camel;
    const char* bip;
    const char* snake;
    const char* blender;
    const char* smpl;
  };
  static const Row rows[] = {
      {"hips", "Hips", "Pelvis", "hips", "pelvis", "Pelvis"},
      {"clavicle", "Shoulder", "Clavicle", "clavicle", "shoulder", "Collar"},
      {"upperarm", "Arm", "UpperArm", "upper_arm", "upper_arm", "Shoulder"},
      {"forearm", "ForeArm", "Forearm", "forearm", "forearm", "Elbow"},
      {"hand", "Hand", "Hand", "hand", "hand", "Wrist"},
      {"hipjoint", "HipJoint", "HipJoint", "hip_joint", "hip", "Hip0"},
      {"upperleg", "UpLeg", "Thigh", "upper_leg", "thigh", "Hip"},
      {"lowerleg", "Leg", "Calf", "lower_leg", "shin", "Knee"},
      {"foot", "Foot", "Foot", "foot", "foot", "Ankle"},
      {"toe", "ToeBase", "Toe0", "toe", "toe", "Foot"},
      {"headend", "HeadTop_End", "HeadNub", "head_end", "head_end", "Head_End"},
  };
  for (const auto& r : rows)
    if (w == r.token) switch (n) {
        case Naming::mixamo:
        case Naming::camel:
        case Naming::bn_prefix: return r.camel;
        case Naming::bip01:
        case Naming::bip01_underscore: return r.bip;
        case Naming::blender:
        case Naming::rigify_def: return r.blender;
        case Naming::smpl:
        case Naming::smpl_lower: return r.smpl;
        default: return r.snake;
      }
  switch (n) {
    case Naming::snake_case:
    case Naming::org_prefix:
    case Naming::blender:
    case Naming::rigify_def:
    case Naming::urdf:
    case Naming::smpl_lower: return w;
    default: return capitalize(w);
  }
}

/// Per-character variations inside a convention (chosen once per character).
struct NamingStyle {
  Naming naming = Naming::snake_case;
  bool short_side = false;  // snake_case: l_/r_ instead of left_/right_
  int pad = 2;              // snake_case / bn: zero padding of chain numbers
  bool bone_style = false;  // numbered: "Bone.001" instead of "joint_1"
};

inline std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

inline std::string robot_leg_code(const Sem& s, bool anymal) {
  // words[0] is "front", "middle" or "hind" for robot legs
  const std::string& fb = s.words.empty() ? std::string() : s.words[0];
  const char* lr = s.side == Side::left ? "L" : "R";
  const char* f = fb == "front" ? "F" : fb == "middle" ? "M" : "H";
  if (anymal) return std::string(lr) + f;
  return std::string(f == std::string("H") ? "R" : f) + lr;  // FL, RR (rear), ML
}

/// The name of a joint with meaning s in style st; `serial` is the joint's index in the file.
inline std::string format_name(const Sem& s, const NamingStyle& st, int serial) {
  const Naming n = st.naming;
  const bool num = s.index > 0;
  const int k = s.index;
  auto camel_number = [&]() -> std::string {
    if (!num) return "";
    if (!s.always_number) return k == 1 ? "" : std::to_string(k - 1);
    return std::to_string(k);
  };
  std::vector<std::string> w;
  for (const auto& x : s.words) w.push_back(translate(x, n));
  auto join = [&](const char* sep) {
    std::string r;
    for (std::size_t i = 0; i < w.size(); ++i) r += (i ? sep : "") + w[i];
    return r;
  };
  switch (n) {
    case Naming::mixamo:
    case Naming::camel: {
      std::string side = s.side == Side::left ? "Left" : s.side == Side::right ? "Right" : "";
      return std::string(n == Naming::mixamo ? "mixamorig:" : "") + side + join("") + camel_number();
    }
    case Naming::bip01:
    case Naming::bip01_underscore: {
      const char* sep = n == Naming::bip01 ? " " : "_";
      std::string side = s.side == Side::left ? std::string("L") + sep : s.side == Side::right ? std::string("R") + sep : "";
      return std::string("Bip01") + sep + side + join("") + camel_number();
    }
    case Naming::snake_case:
    case Naming::org_prefix: {
      std::string side = s.side == Side::left    ? (st.short_side ? "l_" : "left_")
                         : s.side == Side::right ? (st.short_side ? "r_" : "right_")
                                                 : "";
      std::string r = side + join("_") + (num ? "_" + pad_number(k, st.pad) : "");
      return n == Naming::org_prefix ? "ORG_" + r : r;
    }
    case Naming::blender:
    case Naming::rigify_def: {
      std::string r = join("_");
      if (num) r += s.always_number ? "." + pad_number(k, 2) : (k == 1 ? "" : "." + pad_number(k - 1, 3));
      if (s.side != Side::center) r += s.side == Side::left ? ".L" : ".R";
      return n == Naming::rigify_def ? "DEF-" + r : r;
    }
    case Naming::bn_prefix: {
      std::string r = "BN_" + join("_");
      if (s.side != Side::center) r += s.side == Side::left ? "_L" : "_R";
      if (num) r += "_" + pad_number(k, st.pad);
      return r;
    }
    case Naming::smpl:
    case Naming::smpl_lower: {
      std::string side = s.side == Side::left ? "L_" : s.side == Side::right ? "R_" : "";
      std::string r = side + join("_") + camel_number();
      return n == Naming::smpl_lower ? lower(r) : r;
    }
    case Naming::urdf:
    case Naming::anymal: {
      // robot legs carry {"front"/"middle"/"hind", part}; other joints plain snake case
      const bool leg = s.words.size() >= 2 && s.side != Side::center &&
                       (s.words[0] == "front" || s.words[0] == "middle" || s.words[0] == "hind");
      if (leg) {
        const std::string part = s.words[1];
        if (n == Naming::anymal) {
          static const std::map<std::string, std::string> code = {
              {"hip", "HAA"}, {"thigh", "HFE"}, {"calf", "KFE"}, {"foot", "FOOT"}, {"ankle", "AFE"}};
          auto it = code.find(part);
          return robot_leg_code(s, true) + "_" + (it != code.end() ? it->second : lower(part));
        }
        return robot_leg_code(s, false) + "_" + part + (part == "foot" ? "" : "_joint");
      }
      std::string side = s.side == Side::left ? "left_" : s.side == Side::right ? "right_" : "";
      std::string r = side + join("_") + (num ? "_" + std::to_string(k) : "");
      if (n == Naming::anymal) {
        std::string c;
        for (auto& x : w) c += capitalize(x);
        return (s.side == Side::left ? "L" : s.side == Side::right ? "R" : "") + c + (num ? std::to_string(k) : "");
      }
      return r == "base" ? "base_link" : r + "_joint";
    }
    case Naming::numbered:
      if (st.bone_style) return serial == 0 ? "Bone" : "Bone." + pad_number(serial, 3);
      return "joint_" + std::to_string(serial);
  }
  return "joint_" + std::to_string(serial);
}

}  // namespace detail
}  // namespace samor::zoo
