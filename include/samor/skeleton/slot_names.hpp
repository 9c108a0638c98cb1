// SPDX-License-Identifier: MIT
// What a joint's name says about its part slot, in any of the conventions names.hpp
// normalizes: a side (left / right) and a kind (head, tail, spine, root, arm-like front limb,
// hind limb, or an unqualified leg). part_slots.hpp lets names decide where they speak
// clearly and geometry where they are silent.
//
//   name_slot_hint(normalize_joint_name("mixamorig:LeftForeArm"));  // {left, front}
//   name_slot_hint(normalize_joint_name("Bip01 R Thigh"));          // {right, leg}
//   name_slot_hint(normalize_joint_name("BN_Ear_L_01"));            // {left, head}
//
// Words are whole word pieces, so "earth" is no ear and "Hips" is not "hip". Deliberately
// narrow: a word that names different things on different rigs ("back": a spine joint or,
// with "leg", a hind leg; "middle": a finger or a hexapod's middle leg) says nothing alone.
#pragma once

#include <algorithm>
#include <initializer_list>
#include <string>

#include <samor/skeleton/names.hpp>

namespace samor {

/// The kind of body part a name says a joint belongs to.
enum class NameKind {
  none,   // the name says nothing about the part
  root,   // hips, pelvis, root (no side)
  spine,  // spine, chest, torso, thorax, back (no side)
  head,   // neck, head and what is on the head: jaw, eyes, ears, brows, mouth, nose, beak, antennae, horns
  tail,   // tail
  front,  // arm-like limbs: clavicle, shoulder, arm, elbow, hand, fingers, wings, claws; "front" / "fore" legs
  hind,   // "hind" / "rear" / "back" legs
  leg,    // a leg word without front or hind: hind when it is its side's one leg beside an arm or wing
};

inline const char* name_kind_name(NameKind k) {
  static const char* names[] = {"none", "root", "spine", "head", "tail", "front", "hind", "leg"};
  return names[static_cast<int>(k)];
}

/// A name's side and kind.
struct NameSlotHint {
  NameSide side = NameSide::none;
  NameKind kind = NameKind::none;
  bool fore_foot = false;  // front only through "fore" beside a foot word ("RightForeFoot"): the
                           // front of a foot on a leg, a front foot on a foreleg (its parent decides)
};

/// What a normalized joint name says (see the header comment).
inline NameSlotHint name_slot_hint(const NormalizedName& n) {
  auto has = [&](std::initializer_list<const char*> words) {
    return std::any_of(n.pieces.begin(), n.pieces.end(), [&](const std::string& p) {
      return std::any_of(words.begin(), words.end(), [&](const char* w) { return p == w; });
    });
  };
  NameSlotHint h;
  h.side = n.side;
  const bool leg_word = has({"leg", "legs", "upleg", "upperleg", "lowerleg", "thigh", "calf", "knee", "shin", "foot", "feet",
                             "ankle", "toe", "toes", "toebase", "heel", "femur", "tibia", "tarsus", "metatarsus", "horselink",
                             "hallux"});  // not "paw" or "hoof": a front limb's too
  if (has({"tail"})) h.kind = NameKind::tail;
  else if (has({"head", "headend", "headtop", "neck", "skull", "jaw", "chin", "eye", "eyes", "eyelid", "eyeball", "eyebrow",
                "brow", "ear", "ears", "mouth", "lip", "lips", "tongue", "teeth", "tooth", "nose", "beak", "cheek",
                "mandible", "antenna", "antennae", "horn", "snout", "muzzle", "forehead"}) &&
           !leg_word)
    h.kind = NameKind::head;
  else if (has({"hind", "rear"}) || (has({"back"}) && leg_word)) h.kind = NameKind::hind;
  else if (const bool front_word = has({"front", "foreleg", "arm", "upperarm", "forearm", "lowerarm", "clavicle", "collar",
                                         "shoulder", "elbow", "wrist", "hand", "palm", "metacarpal", "finger", "fingers", "thumb",
                                         "pinky", "wing", "claw", "pincer", "chela"});
           front_word || has({"fore"})) {
    h.kind = NameKind::front;
    h.fore_foot = !front_word && leg_word;  // "fore" alone beside a foot word
  }
  else if (leg_word || (has({"hip"}) && n.side != NameSide::none)) h.kind = NameKind::leg;  // SMPL's L_Hip: the thigh
  else if (n.side == NameSide::none && has({"hips", "pelvis", "root"})) h.kind = NameKind::root;
  else if (n.side == NameSide::none && has({"spine", "chest", "torso", "thorax", "back", "lowerback", "upperback", "waist"}))
    h.kind = NameKind::spine;
  return h;
}

}  // namespace samor
