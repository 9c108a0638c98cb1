// SPDX-License-Identifier: MIT
#pragma once
// Curation (DESIGN.md step 4, from the paper's appendix): which clips enter the dataset.
// A clip is dropped when its skeleton has fewer than 5 or more than 96 joints, when it is
// shorter than 16 frames after resampling, when it is near-static (no joint moves more
// than 0.02 normalized units from where it was at frame 0), when a joint leaves the
// 3.0-unit radius, or when it exactly duplicates an earlier clip (same character id and
// bitwise-identical features).
//
// The radius is measured from the root, frame by frame (the root-relative positions of
// the features): a joint three rest-pose extents away from its own root is broken data.
// Distance travelled does not count, so long walks are kept; windows crop them anyway.
//
//   auto cur = samor::data::curate(std::move(clips), {});
//   for (auto& s : cur.skipped) std::cerr << s.source << ": " << s.reason << "\n";

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/tensor.hpp>
#include <samor/data/clip.hpp>
#include <samor/skeleton/features.hpp>

namespace samor::data {

/// Thresholds of curation.
struct CurationOptions {
  index_t min_joints = 5;
  index_t max_joints = 96;
  index_t min_frames = 16;        // after resampling to the dataset's frame rate
  double static_threshold = 0.02; // max displacement of any joint over the clip, normalized units
  double max_radius = 3.0;        // max distance of any joint from the root, normalized units
};

/// Why a clip or file did not make it into the dataset.
enum class SkipKind : std::uint8_t {
  unreadable,       // the file could not be opened or read
  parse_error,      // malformed BVH ("FILE:LINE: ...")
  invalid,          // parsed, but the clip could not be built (samor::error)
  too_few_joints,
  too_many_joints,
  too_short,
  near_static,
  out_of_radius,
  duplicate,
};

inline const char* skip_kind_name(SkipKind k) noexcept {
  static const char* n[] = {"unreadable",     "parse_error", "invalid",       "too_few_joints", "too_many_joints",
                            "too_short",      "near_static", "out_of_radius", "duplicate"};
  return n[static_cast<int>(k)];
}

/// A dropped clip or file.
struct Skipped {
  std::string source;
  std::string reason;
  SkipKind kind = SkipKind::invalid;
};

/// A rejection: its kind and the message.
struct Rejection {
  SkipKind kind;
  std::string reason;
};

namespace detail {

inline std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.4g", v);
  return buf;
}

}  // namespace detail

/// The joint-count rule alone (usable before a clip is built).
inline std::optional<Rejection> joint_count_rejection(index_t joints, const CurationOptions& o) {
  if (joints < o.min_joints)
    return Rejection{SkipKind::too_few_joints, "fewer than " + std::to_string(o.min_joints) + " joints (" +
                                                   std::to_string(joints) + ")"};
  if (joints > o.max_joints)
    return Rejection{SkipKind::too_many_joints, "more than " + std::to_string(o.max_joints) + " joints (" +
                                                    std::to_string(joints) + ")"};
  return std::nullopt;
}

/// The length rule alone: `frames` counted after resampling.
inline std::optional<Rejection> frame_count_rejection(index_t frames, double fps, const CurationOptions& o) {
  if (frames < o.min_frames)
    return Rejection{SkipKind::too_short, "shorter than " + std::to_string(o.min_frames) + " frames after resampling to " +
                                              detail::fmt(fps) + " fps (" + std::to_string(frames) + ")"};
  return std::nullopt;
}

/// Frames a motion has after canonicalize(sk, m, fps) (the rule of samor::resample).
inline index_t resampled_frames(const Motion& m, double fps) {
  const index_t T = m.frames();
  if (T == 0 || std::abs(m.fps() - fps) < 1e-6 || !(m.frame_time > 0) || !(fps > 0)) return T;
  // Clamped before the cast (a frame time of 1e30 must not overflow); make_clip refuses it.
  const double frames = std::floor(static_cast<double>(T - 1) * m.frame_time * fps + 1e-9) + 1;
  return frames > static_cast<double>(max_resampled_frames) ? max_resampled_frames + 1 : static_cast<index_t>(frames);
}

/// The first curation rule a clip breaks, or nothing. Rules in order: joint count, length,
/// radius (any frame, any joint: |root-relative position| > max_radius), near-static (the
/// largest displacement of any joint from its frame-0 position, global positions decoded
/// from the features, below static_threshold).
inline std::optional<Rejection> check_clip(const MotionClip& c, const CurationOptions& o) {
  const index_t T = c.features.extents()[0], J = c.features.extents()[1];
  if (auto r = joint_count_rejection(c.skeleton.joint_count(), o)) return r;
  if (auto r = frame_count_rejection(T, c.frame.fps, o)) return r;
  // Radius: non-root rows 0..2 are the position relative to the root (a rotation of it).
  double worst = 0;
  index_t worst_t = 0, worst_j = 0;
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 1; j < J; ++j) {
      const float* row = c.features.data() + (t * J + j) * feature_dim;
      const double r = std::sqrt(double(row[0]) * row[0] + double(row[1]) * row[1] + double(row[2]) * row[2]);
      if (!(r <= worst) || !std::isfinite(r)) {  // NaN counts as leaving
        worst = std::isfinite(r) ? r : 1e300;
        worst_t = t;
        worst_j = j;
      }
    }
  if (!(worst <= o.max_radius))
    return Rejection{SkipKind::out_of_radius,
                     "a joint leaves the " + detail::fmt(o.max_radius) + "-unit radius (joint " + std::to_string(worst_j) +
                         " '" + c.skeleton.names[static_cast<std::size_t>(worst_j)] + "' at frame " +
                         std::to_string(worst_t) + ": " + detail::fmt(worst) + " from the root)"};
  // Near-static: global positions (T, J, 3) from the features.
  const DecodedMotion d = decode_features(c.features);
  double moved = 0;
  for (index_t t = 1; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      double q = 0;
      for (int a = 0; a < 3; ++a) {
        const double dv = d.positions(t, j, a) - d.positions(0, j, a);
        q += dv * dv;
      }
      moved = std::max(moved, std::sqrt(q));
    }
  if (moved < o.static_threshold)
    return Rejection{SkipKind::near_static, "near-static (no joint moves more than " + detail::fmt(moved) +
                                                " units; threshold " + detail::fmt(o.static_threshold) + ")"};
  return std::nullopt;
}

/// Why a clip is dropped by curation (not counting duplicates), or nothing when it stays.
inline std::optional<std::string> rejection_reason(const MotionClip& c, const CurationOptions& o = {}) {
  if (auto r = check_clip(c, o)) return std::move(r->reason);
  return std::nullopt;
}

/// Clips that passed curation and what was dropped (in input order).
struct Curated {
  std::vector<MotionClip> kept;
  std::vector<Skipped> skipped;
};

namespace detail {

/// FNV-1a of the features' extents and bytes.
inline std::uint64_t feature_hash(const Tensor<float, dynamic_shape<3>>& f) {
  std::uint64_t h = 0xcbf29ce484222325ULL;
  for (index_t e : f.extents()) fnv_i64(h, e);
  fnv_bytes(h, f.data(), static_cast<std::size_t>(f.size()) * sizeof(float));
  return h;
}

inline bool same_features(const Tensor<float, dynamic_shape<3>>& a, const Tensor<float, dynamic_shape<3>>& b) {
  return a.extents() == b.extents() &&
         std::memcmp(a.data(), b.data(), static_cast<std::size_t>(a.size()) * sizeof(float)) == 0;
}

}  // namespace detail

/// Drops the clips that break a curation rule and the exact duplicates of earlier kept
/// clips (same character id, identical features); keeps the order of the rest.
inline Curated curate(std::vector<MotionClip> clips, const CurationOptions& o = {}) {
  Curated out;
  // (character, feature hash) -> indices into out.kept
  std::map<std::pair<std::string, std::uint64_t>, std::vector<std::size_t>> seen;
  for (auto& c : clips) {
    if (auto r = check_clip(c, o)) {
      out.skipped.push_back({c.source, std::move(r->reason), r->kind});
      continue;
    }
    auto& bucket = seen[{c.character, detail::feature_hash(c.features)}];
    const MotionClip* dup = nullptr;
    for (std::size_t k : bucket)
      if (detail::same_features(out.kept[k].features, c.features)) dup = &out.kept[k];
    if (dup) {
      out.skipped.push_back({c.source, "duplicate of " + dup->source + " (character " + c.character + ")",
                             SkipKind::duplicate});
      continue;
    }
    bucket.push_back(out.kept.size());
    out.kept.push_back(std::move(c));
  }
  return out;
}

}  // namespace samor::data
