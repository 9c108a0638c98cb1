// SPDX-License-Identifier: MIT
#pragma once
// Train / validation splits BY CHARACTER (DESIGN.md step 4): every clip of a character lands
// on the same side, so validation measures unseen skeletons, never unseen clips of a seen
// rig. split_by_character draws the validation characters with a seeded shuffle of the
// sorted character ids (deterministic for a seed, independent of clip order);
// split_by_predicate holds out whatever the caller's function of a clip selects (the dog and
// the chicken, some zoo families), widened to whole characters.
//
//   auto s = samor::data::split_by_character(clips, 0.1, 7);
//   auto held = samor::data::split_by_predicate(clips, [](const MotionClip& c) {
//     return c.source.rfind("dog/", 0) == 0 || samor::data::zoo_family(c) == "spider"; });

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <set>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/random.hpp>
#include <samor/data/clip.hpp>

namespace samor::data {

/// A split: the clips of each side (copies, input order) and their indices into the input.
struct Split {
  std::vector<MotionClip> train, validation;
  std::vector<std::size_t> train_index, validation_index;
  std::vector<std::string> validation_characters;  // sorted
};

namespace detail {

inline Split split_by_set(const std::vector<MotionClip>& clips, const std::set<std::string>& held) {
  Split s;
  for (std::size_t i = 0; i < clips.size(); ++i) {
    if (held.count(clips[i].character)) {
      s.validation.push_back(clips[i]);
      s.validation_index.push_back(i);
    } else {
      s.train.push_back(clips[i]);
      s.train_index.push_back(i);
    }
  }
  s.validation_characters.assign(held.begin(), held.end());
  return s;
}

}  // namespace detail

/// Holds out round(validation_fraction x characters) characters (at least one when the
/// fraction is > 0 and there are two or more characters; never all of them unless the
/// fraction is 1). Throws samor::error for a fraction outside [0, 1].
inline Split split_by_character(const std::vector<MotionClip>& clips, double validation_fraction, std::uint64_t seed) {
  if (!(validation_fraction >= 0 && validation_fraction <= 1))
    throw error("samor::data::split_by_character: validation_fraction must be in [0, 1], got " +
                std::to_string(validation_fraction));
  std::set<std::string> unique;
  for (const auto& c : clips) unique.insert(c.character);
  std::vector<std::string> ids(unique.begin(), unique.end());  // sorted: independent of clip order
  const std::size_t n = ids.size();
  std::size_t k = static_cast<std::size_t>(std::llround(validation_fraction * static_cast<double>(n)));
  if (validation_fraction > 0 && n >= 2) k = std::max<std::size_t>(k, 1);
  if (validation_fraction < 1 && n >= 2) k = std::min(k, n - 1);
  Rng rng(seed);
  for (std::size_t i = n; i-- > 1;) std::swap(ids[i], ids[static_cast<std::size_t>(rng.below(i + 1))]);
  return detail::split_by_set(clips, std::set<std::string>(ids.begin(), ids.begin() + static_cast<std::ptrdiff_t>(k)));
}

/// Validation = every clip of every character for which `hold_out` is true on some clip.
inline Split split_by_predicate(const std::vector<MotionClip>& clips,
                                const std::function<bool(const MotionClip&)>& hold_out) {
  std::set<std::string> held;
  for (const auto& c : clips)
    if (hold_out(c)) held.insert(c.character);
  return detail::split_by_set(clips, held);
}

}  // namespace samor::data
