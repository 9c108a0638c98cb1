// SPDX-License-Identifier: MIT
#pragma once
// Normalization statistics of the features (DESIGN.md step 6): mean and standard deviation
// of each of the 13 feature dimensions over a training set, one set for the root rows
// (joint 0: facing change, root height, ...) and one for every other joint, shared across
// rigs. A dimension that barely varies (the root's always-zero column 2) gets the std floor
// (1e-4) instead of a near-zero divisor. The statistics travel with a checkpoint as a JSON
// string (to_metadata / stats_from_metadata).
//
//   auto stats = samor::data::compute_stats(train);
//   auto x = samor::data::normalize(clip.features, stats);  // (T, J, 13)
//   auto y = samor::data::denormalize(x, stats);            // == clip.features (to rounding)

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/data/batch.hpp>
#include <samor/data/clip.hpp>
#include <samor/skeleton/features.hpp>

namespace samor::data {

/// Per-dimension mean and std of the root rows and of the other joints' rows.
struct FeatureStats {
  static constexpr std::size_t D = static_cast<std::size_t>(feature_dim);
  std::array<float, D> root_mean{}, root_std{}, joint_mean{}, joint_std{};
  double std_floor = 1e-4;
  std::uint64_t root_rows = 0, joint_rows = 0;  // rows the statistics were computed from

  const float* mean(bool root) const noexcept { return root ? root_mean.data() : joint_mean.data(); }
  const float* std_dev(bool root) const noexcept { return root ? root_std.data() : joint_std.data(); }
  bool operator==(const FeatureStats&) const = default;
};

/// Statistics over every frame of every clip (features (T, J, 13); row 0 of a frame is the
/// root). Sums in double; std is the population std, floored at std_floor, and the 6D rotation
/// dimensions (3..8) of both groups at rotation_std_floor (0: no more than std_floor): the
/// zoo's roots barely tilt (their rotation std is 0.002-0.04), so without a floor a real
/// root's tilt (a dog rearing, a dancer's hips) is normalized to tens or hundreds of standard
/// deviations. A group without rows (no clip has a second joint) gets mean 0, std 1.
inline FeatureStats compute_stats(const std::vector<MotionClip>& clips, double std_floor = 1e-4,
                                  double rotation_std_floor = 0.0) {
  if (!(std_floor > 0) || !(rotation_std_floor >= 0) || !std::isfinite(rotation_std_floor))
    throw error("samor::data::compute_stats: std_floor must be > 0 and rotation_std_floor >= 0 and finite");
  constexpr std::size_t D = FeatureStats::D;
  FeatureStats st;
  st.std_floor = std_floor;
  // Two passes (mean, then squared deviations): no cancellation for large offsets.
  std::array<double, D> sum_r{}, sum_j{};
  for (const auto& c : clips) {
    const index_t T = c.features.extents()[0], J = c.features.extents()[1];
    if (c.features.extents()[2] != feature_dim)
      throw shape_error("samor::data::compute_stats: features of " + c.source + " are " +
                        shape_string(c.features.extents()) + ", expected (T, J, 13)");
    for (index_t t = 0; t < T; ++t)
      for (index_t j = 0; j < J; ++j) {
        const float* row = c.features.data() + (t * J + j) * feature_dim;
        auto& s = j == 0 ? sum_r : sum_j;
        for (std::size_t d = 0; d < D; ++d) s[d] += row[d];
        (j == 0 ? st.root_rows : st.joint_rows) += 1;
      }
  }
  std::array<double, D> mean_r{}, mean_j{};
  for (std::size_t d = 0; d < D; ++d) {
    mean_r[d] = st.root_rows ? sum_r[d] / static_cast<double>(st.root_rows) : 0.0;
    mean_j[d] = st.joint_rows ? sum_j[d] / static_cast<double>(st.joint_rows) : 0.0;
  }
  std::array<double, D> sq_r{}, sq_j{};
  for (const auto& c : clips) {
    const index_t T = c.features.extents()[0], J = c.features.extents()[1];
    for (index_t t = 0; t < T; ++t)
      for (index_t j = 0; j < J; ++j) {
        const float* row = c.features.data() + (t * J + j) * feature_dim;
        auto& q = j == 0 ? sq_r : sq_j;
        const auto& m = j == 0 ? mean_r : mean_j;
        for (std::size_t d = 0; d < D; ++d) q[d] += (row[d] - m[d]) * (row[d] - m[d]);
      }
  }
  for (std::size_t d = 0; d < D; ++d) {
    st.root_mean[d] = static_cast<float>(mean_r[d]);
    st.joint_mean[d] = static_cast<float>(mean_j[d]);
    st.root_std[d] = st.root_rows ? static_cast<float>(std::max(std::sqrt(sq_r[d] / st.root_rows), std_floor)) : 1.0f;
    st.joint_std[d] =
        st.joint_rows ? static_cast<float>(std::max(std::sqrt(sq_j[d] / st.joint_rows), std_floor)) : 1.0f;
  }
  for (std::size_t d = 3; d < 9; ++d) {  // the 6D rotation
    if (st.root_rows) st.root_std[d] = std::max(st.root_std[d], static_cast<float>(rotation_std_floor));
    if (st.joint_rows) st.joint_std[d] = std::max(st.joint_std[d], static_cast<float>(rotation_std_floor));
  }
  return st;
}

namespace detail {

/// In place over rows of 13: x (..., J, 13), row index j = 0 is the root.
template <class T, class S, class F>
void for_each_feature_row(Tensor<T, S>& x, const char* what, F&& f) {
  constexpr std::size_t R = S::rank;
  static_assert(R >= 2, "features must be (..., J, 13)");
  const auto e = x.extents();
  if (e[R - 1] != feature_dim)
    throw shape_error(std::string("samor::data::") + what + ": features " + shape_string(e) + " must end in 13");
  const index_t J = e[R - 2];
  const index_t rows = J > 0 ? x.size() / feature_dim : 0;
  for (index_t r = 0; r < rows; ++r) f(x.data() + r * feature_dim, r % J == 0);
}

}  // namespace detail

/// (x - mean) / std per row group: features (..., J, 13), e.g. (T, J, 13) or (B, T, J, 13).
template <class S>
Tensor<float, S> normalize(const Tensor<float, S>& features, const FeatureStats& s) {
  Tensor<float, S> out = features;
  detail::for_each_feature_row(out, "normalize", [&](float* row, bool root) {
    const float* m = s.mean(root);
    const float* sd = s.std_dev(root);
    for (index_t d = 0; d < feature_dim; ++d) row[d] = (row[d] - m[d]) / sd[d];
  });
  return out;
}

/// Inverse of normalize: x * std + mean, features (..., J, 13).
template <class S>
Tensor<float, S> denormalize(const Tensor<float, S>& features, const FeatureStats& s) {
  Tensor<float, S> out = features;
  detail::for_each_feature_row(out, "denormalize", [&](float* row, bool root) {
    const float* m = s.mean(root);
    const float* sd = s.std_dev(root);
    for (index_t d = 0; d < feature_dim; ++d) row[d] = row[d] * sd[d] + m[d];
  });
  return out;
}

/// Normalizes a batch's features (B, T, Jmax, 13) in place; padded joints stay 0.
inline void normalize(Batch& b, const FeatureStats& s) {
  b.features = normalize(b.features, s);
  const index_t B = b.size(), T = b.frames(), Jmax = b.max_joints();
  for (index_t i = 0; i < B; ++i)
    for (index_t t = 0; t < T; ++t)
      for (index_t j = b.joint_counts[static_cast<std::size_t>(i)]; j < Jmax; ++j)
        std::fill_n(b.features.data() + ((i * T + t) * Jmax + j) * feature_dim, feature_dim, 0.0f);
}

/// The statistics as a JSON string (for checkpoint metadata): format, version, feature_dim,
/// std_floor, row counts, and {mean, std} of "root" and "joint". Floats round-trip exactly.
inline std::string to_metadata(const FeatureStats& s) {
  nlohmann::ordered_json j;
  j["format"] = "samor.feature_stats";
  j["version"] = 1;
  j["feature_dim"] = feature_dim;
  j["std_floor"] = s.std_floor;
  j["root_rows"] = s.root_rows;
  j["joint_rows"] = s.joint_rows;
  j["root"] = {{"mean", s.root_mean}, {"std", s.root_std}};
  j["joint"] = {{"mean", s.joint_mean}, {"std", s.joint_std}};
  return j.dump();
}

/// Parses to_metadata's string. Throws samor::parse_error naming what is wrong.
inline FeatureStats stats_from_metadata(const std::string& text) {
  auto fail = [](const std::string& why) -> FeatureStats {
    throw parse_error("samor::data::stats_from_metadata: " + why);
  };
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    return fail(std::string("not JSON: ") + e.what());
  }
  try {
    if (!j.is_object() || j.value("format", nlohmann::json()) != nlohmann::json("samor.feature_stats"))
      return fail("not a samor.feature_stats object");
    // Types checked before each get: a float where an integer belongs, or a number beyond float,
    // must be refused, not truncated or cast out of range.
    auto unsigned_at = [&](const char* key) {
      const auto& v = j.at(key);
      if (!v.is_number_unsigned()) fail(std::string(key) + " must be a non-negative integer, found " + v.dump());
      return v.get<std::uint64_t>();
    };
    if (unsigned_at("version") != 1) return fail("unsupported version " + j.at("version").dump());
    if (unsigned_at("feature_dim") != static_cast<std::uint64_t>(feature_dim))
      return fail("feature_dim " + j.at("feature_dim").dump() + ", this build has 13");
    FeatureStats s;
    if (!j.at("std_floor").is_number()) return fail("std_floor must be a number");
    s.std_floor = j.at("std_floor").get<double>();
    s.root_rows = unsigned_at("root_rows");
    s.joint_rows = unsigned_at("joint_rows");
    auto read = [&](const char* group, const char* key, std::array<float, FeatureStats::D>& out) {
      const auto& a = j.at(group).at(key);
      if (!a.is_array() || a.size() != FeatureStats::D)
        fail(std::string(group) + "." + key + " must be an array of 13 numbers");
      for (std::size_t d = 0; d < FeatureStats::D; ++d) {
        if (!a[d].is_number()) fail(std::string(group) + "." + key + "[" + std::to_string(d) + "] is not a number");
        const double v = a[d].get<double>();
        if (!(std::abs(v) <= static_cast<double>(std::numeric_limits<float>::max())))
          fail(std::string(group) + "." + key + "[" + std::to_string(d) + "] is beyond float range");
        out[d] = static_cast<float>(v);
      }
    };
    read("root", "mean", s.root_mean);
    read("root", "std", s.root_std);
    read("joint", "mean", s.joint_mean);
    read("joint", "std", s.joint_std);
    for (std::size_t d = 0; d < FeatureStats::D; ++d)
      if (!(s.root_std[d] > 0) || !(s.joint_std[d] > 0)) fail("std must be > 0");
    return s;
  } catch (const nlohmann::json::exception& e) {
    return fail(std::string("missing or mistyped field: ") + e.what());
  }
}

}  // namespace samor::data
