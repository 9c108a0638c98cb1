// SPDX-License-Identifier: MIT
#pragma once
// Where training clips come from, for the tokenizer and the generator alike: the procedural
// zoo (seeded) plus any directories of BVH files (read strictly unless told otherwise, then
// curated), minus excluded paths, split into training and validation by whole characters
// (held-out zoo families plus a random fraction of the other characters).
//
//   samor::data::ClipSource src;                 // 440 zoo clips (training_zoo_options), 10 % of characters held out
//   src.bvh_dirs = {"my_captures"};
//   auto clips = samor::data::load_training_clips(src, /*seed*/ 1, /*fps*/ 20);

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/data/clip.hpp>
#include <samor/data/loader.hpp>
#include <samor/data/split.hpp>
#include <samor/io/bvh.hpp>
#include <samor/skeleton/zoo.hpp>

namespace samor::data {

/// The zoo's variation that training uses unless told otherwise: a pace that swings by up to 0.6,
/// a tremor of up to 1 degree, 30 % of the rigs in a bind pose with the bones along one axis.
/// Against the plain zoo (three seeds of `small`, 2000 steps; docs/QUALITY.md, "The zoo against
/// real capture"): the real chicken and dog 0.173 against 0.233 nMPJPE (lower in every seed),
/// real humans never trained on 0.145 against 0.148, new zoo characters 0.064 against 0.057.
inline zoo::ZooOptions training_zoo_options() {
  zoo::ZooOptions o;
  o.pace_variation = 0.6;
  o.tremor = 1.0;
  o.flat_bind_pose = 0.3;
  return o;
}

/// Where training clips come from.
struct ClipSource {
  std::string data = "zoo";  // zoo (procedural clips with captions) or none (only bvh_dirs)
  std::vector<std::string> bvh_dirs;        // directories of BVH files searched recursively
  std::vector<std::string> exclude;         // drop clips whose source path contains one of these
  std::vector<std::string> holdout_family;  // zoo families kept out of training, validated on
  int zoo_count = 440;
  double validation_fraction = 0.1;  // of the other characters
  bool lenient = false;              // read the BVH files leniently (strict by default)
  zoo::ZooOptions zoo_options = training_zoo_options();  // how far zoo clips depart from clean procedural motion
};

/// Training and validation clips.
struct TrainingClips {
  std::vector<MotionClip> train, validation;
  std::size_t validation_characters = 0;
};

/// The clips `s` names at `fps`, split by character with `seed`. `who` prefixes errors;
/// `note` receives progress and warnings (one line each; default: none).
inline TrainingClips load_training_clips(const ClipSource& s, std::uint64_t seed, double fps,
                                         const std::string& who = "samor::data::load_training_clips",
                                         const std::function<void(const std::string&)>& note = {}) {
  auto say = [&](const std::string& line) {
    if (note) note(line);
  };
  if (s.data != "zoo" && s.data != "none") throw error(who + ": --data must be zoo or none, got '" + s.data + "'");
  const std::set<std::string> families(s.holdout_family.begin(), s.holdout_family.end());
  for (const auto& f : families) {
    bool known = false;
    for (auto fam : zoo::all_families) known = known || f == zoo::family_name(fam);
    if (!known) throw error(who + ": unknown zoo family '" + f + "' in --holdout-family");
  }
  std::vector<MotionClip> clips;
  if (s.data == "zoo") {
    const auto& o = s.zoo_options;
    char variation[200] = "", roll[48] = "";
    if (o.bind_roll > 0) std::snprintf(roll, sizeof roll, " (rolled up to %g deg)", o.bind_roll);
    if (o.pace_variation > 0 || o.tremor > 0 || o.heading_wander > 0 || o.flat_bind_pose > 0)
      std::snprintf(variation, sizeof variation, "; pace up to %g, tremor up to %g deg, wander up to %g rad/s, %g%% flat bind poses%s",
                    o.pace_variation, o.tremor, o.heading_wander, 100 * o.flat_bind_pose, roll);
    say("building " + std::to_string(s.zoo_count) + " zoo clips (seed " + std::to_string(seed) + variation + ")...");
    clips = zoo_clips(s.zoo_count, seed, fps, s.zoo_options);
  }
  io::BvhOptions bvh;
  bvh.strict = !s.lenient;
  for (const auto& dir : s.bvh_dirs) {
    auto rep = load_bvh_directory(dir, {}, fps, bvh);
    for (const auto& w : rep.warnings) say("warning: " + w);
    say(dir + ": " + rep.summary());
    for (auto& clip : rep.clips) {
      clip.source = (std::filesystem::path(dir) / clip.source).generic_string();
      clips.push_back(std::move(clip));
    }
  }
  auto excluded = [&](const MotionClip& clip) {
    for (const auto& e : s.exclude)
      if (clip.source.find(e) != std::string::npos) return true;
    return false;
  };
  clips.erase(std::remove_if(clips.begin(), clips.end(), excluded), clips.end());
  if (clips.empty()) throw error(who + ": no training clips (use --data zoo or --bvh DIR)");
  auto by_family = split_by_predicate(clips, [&](const MotionClip& m) { return families.count(zoo_family(m)) > 0; });
  auto rest = split_by_character(by_family.train, s.validation_fraction, seed);
  TrainingClips out;
  out.train = std::move(rest.train);
  out.validation = std::move(by_family.validation);
  for (auto& v : rest.validation) out.validation.push_back(std::move(v));
  out.validation_characters = by_family.validation_characters.size() + rest.validation_characters.size();
  return out;
}

}  // namespace samor::data
