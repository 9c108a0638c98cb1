// SPDX-License-Identifier: MIT
#pragma once
// Loading datasets: a directory tree of BVH files, or the procedural zoo.
//
// load_bvh_directory walks the tree (sorted paths: the result does not depend on the file
// system's order), reads every file whose extension is .bvh in any case with read_bvh
// (strict unless bvh_options say otherwise), builds its clip and curates. A file that cannot
// be read or parsed, whose clip cannot be built, or that curation rejects is reported in `skipped` with the reason
// (parse errors as "FILE:LINE: ...", FILE relative to the directory); one bad file never
// throws. The joint-count and length rules run before the clip is built, so a 1-joint
// object or a 173-joint rest pose costs only its parse.
//
// Captions come from the folder and the file name: "human_cmu31/walk-03-sneak.bvh" ->
// "a human_cmu31 character: walk 03 sneak" (separators become spaces, camelCase splits,
// lower case).
//
//   auto report = samor::data::load_bvh_directory("../shared/data/bvh", {});
//   auto zoo = samor::data::zoo_clips(1000, 42);

#include <algorithm>
#include <cctype>
#include <cstdint>
#include <exception>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/data/clip.hpp>
#include <samor/data/curation.hpp>
#include <samor/io/bvh.hpp>
#include <samor/skeleton/zoo.hpp>

namespace samor::data {

/// What load_bvh_directory found.
struct LoadReport {
  std::vector<MotionClip> clips;  // kept, in sorted path order
  std::vector<Skipped> skipped;   // in sorted path order (duplicates last)
  std::size_t files = 0;          // .bvh files seen
  std::vector<std::string> warnings;  // what the reader accepted but flagged, "FILE:LINE: ..." relative to dir
  /// How many were skipped for this reason.
  std::size_t count(SkipKind k) const {
    return static_cast<std::size_t>(
        std::count_if(skipped.begin(), skipped.end(), [k](const Skipped& s) { return s.kind == k; }));
  }
  /// "kept 31 of 60 files; skipped: too_short 9, too_many_joints 3, ..." (kinds in enum order).
  std::string summary() const {
    std::string s = "kept " + std::to_string(clips.size()) + " of " + std::to_string(files) + " files";
    std::string by;
    for (int k = 0; k <= static_cast<int>(SkipKind::duplicate); ++k)
      if (const std::size_t n = count(static_cast<SkipKind>(k)))
        by += (by.empty() ? "" : ", ") + std::string(skip_kind_name(static_cast<SkipKind>(k))) + " " + std::to_string(n);
    return by.empty() ? s : s + "; skipped: " + by;
  }
};

namespace detail {

inline bool has_bvh_extension(const std::filesystem::path& p) {
  std::string e = p.extension().string();
  for (auto& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e == ".bvh";
}

/// "walk-03-sneak" -> "walk 03 sneak", "Chicken_EggLaying" -> "chicken egg laying".
inline std::string caption_words(const std::string& stem) {
  std::string out;
  auto space = [&] {
    if (!out.empty() && out.back() != ' ') out += ' ';
  };
  for (std::size_t i = 0; i < stem.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(stem[i]);
    if (c == '-' || c == '_' || c == '.' || std::isspace(c)) {
      space();
      continue;
    }
    if (i > 0 && std::isupper(c) && std::islower(static_cast<unsigned char>(stem[i - 1]))) space();
    out += static_cast<char>(std::tolower(c));
  }
  while (!out.empty() && out.back() == ' ') out.pop_back();
  return out;
}

}  // namespace detail

/// The caption of a file from its path relative to the dataset root:
/// "human_cmu31/walk-03-sneak.bvh" -> "a human_cmu31 character: walk 03 sneak"; a file at the
/// root: "a character: walk 03 sneak".
inline std::string caption_from_path(const std::filesystem::path& relative) {
  const std::string folder = relative.parent_path().filename().string();
  const std::string words = detail::caption_words(relative.stem().string());
  return (folder.empty() ? std::string("a character") : "a " + folder + " character") + ": " + words;
}

/// Loads and curates every .bvh file under `dir` (recursively). Throws samor::io_error only
/// when `dir` itself is not a readable directory.
inline LoadReport load_bvh_directory(const std::filesystem::path& dir, CurationOptions options = {}, double fps = 20,
                                     io::BvhOptions bvh_options = {}) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw io_error(dir.string() + ": not a directory");
  std::vector<std::pair<std::string, fs::path>> files;  // (relative generic path, path)
  for (fs::recursive_directory_iterator it(dir, fs::directory_options::skip_permission_denied, ec), end;
       !ec && it != end; it.increment(ec)) {
    std::error_code fe;
    if (!it->is_regular_file(fe) || !detail::has_bvh_extension(it->path())) continue;
    files.emplace_back(fs::relative(it->path(), dir, fe).generic_string(), it->path());
  }
  if (ec) throw io_error(dir.string() + ": cannot list: " + ec.message());
  std::sort(files.begin(), files.end());
  LoadReport report;
  report.files = files.size();
  std::vector<MotionClip> built;
  for (const auto& entry : files) {
    const std::string& rel = entry.first;  // (not a structured binding: lambdas capture these)
    const fs::path& path = entry.second;
    auto skip = [&](SkipKind k, std::string reason) { report.skipped.push_back({rel, std::move(reason), k}); };
    // Messages of read_bvh start with the path as given; name the file relative to dir.
    auto relative_message = [&](const std::exception& e) {
      std::string m = e.what();
      const std::string full = path.string();
      if (m.compare(0, full.size(), full) == 0) m = rel + m.substr(full.size());
      return m;
    };
    io::BvhData bvh;
    try {
      bvh = io::read_bvh(path, bvh_options);
      for (const auto& w : bvh.warnings) report.warnings.push_back(relative_message(std::runtime_error(w)));
    } catch (const parse_error& e) {
      skip(SkipKind::parse_error, relative_message(e));
      continue;
    } catch (const std::exception& e) {
      skip(SkipKind::unreadable, relative_message(e));
      continue;
    }
    if (auto r = joint_count_rejection(bvh.skeleton.joint_count(), options)) {
      skip(r->kind, std::move(r->reason));
      continue;
    }
    if (auto r = frame_count_rejection(resampled_frames(bvh.motion, fps), fps, options)) {
      skip(r->kind, std::move(r->reason));
      continue;
    }
    try {
      built.push_back(make_clip(bvh.skeleton, bvh.motion, rel, caption_from_path(fs::path(rel)), fps));
    } catch (const std::exception& e) {
      skip(SkipKind::invalid, e.what());
      continue;
    }
  }
  Curated cur = curate(std::move(built), options);
  report.clips = std::move(cur.kept);
  // Curation's rejections back in path order, among the earlier ones.
  for (auto& s : cur.skipped) report.skipped.push_back(std::move(s));
  std::stable_sort(report.skipped.begin(), report.skipped.end(), [](const Skipped& a, const Skipped& b) {
    const bool da = a.kind == SkipKind::duplicate, db = b.kind == SkipKind::duplicate;
    return da != db ? db : a.source < b.source;
  });
  return report;
}

/// The source name of zoo clip i: "zoo/SEED/I/FAMILY/MOTION".
inline std::string zoo_source(std::uint64_t seed, int i, const zoo::Clip& c) {
  return "zoo/" + std::to_string(seed) + "/" + std::to_string(i) + "/" + zoo::family_name(c.character.family) + "/" +
         zoo::motion_name(c.spec.type);
}

/// The zoo family of a clip made by zoo_clips ("quadruped", ...), or "" for other clips.
inline std::string zoo_family(const MotionClip& c) {
  if (c.source.rfind("zoo/", 0) != 0) return "";
  std::size_t at = 4;
  for (int k = 0; k < 2; ++k) {
    at = c.source.find('/', at);
    if (at == std::string::npos) return "";
    ++at;
  }
  const std::size_t end = c.source.find('/', at);
  return c.source.substr(at, end == std::string::npos ? std::string::npos : end - at);
}

/// `count` clips of the procedural zoo (zoo::make_zoo(count, seed, options)), each made into a
/// MotionClip at `fps`: character id from the zoo character's skeleton, caption from the zoo,
/// source zoo_source(seed, i, clip). Not curated (the zoo makes clips that pass).
inline std::vector<MotionClip> zoo_clips(int count, std::uint64_t seed, double fps = 20, const zoo::ZooOptions& options = {}) {
  const std::vector<zoo::Clip> zc = zoo::make_zoo(count, seed, options);
  std::vector<MotionClip> out;
  out.reserve(zc.size());
  for (std::size_t i = 0; i < zc.size(); ++i) {
    const auto& c = zc[i];
    out.push_back(make_clip(c.character.skeleton, c.motion, zoo_source(seed, static_cast<int>(i), c), c.caption, fps));
  }
  return out;
}

}  // namespace samor::data
