// SPDX-License-Identifier: MIT
#pragma once
// The MaskGIT cosine schedule: the fraction of tokens masked is gamma(r) = cos(pi r / 2)
// for r in [0, 1]. Training draws r ~ U(0, 1) per sample; decoding in N iterations keeps
// floor(n gamma((i + 1) / N)) of n tokens masked after iteration i (all n before the first,
// none after the last).

#include <algorithm>
#include <cmath>
#include <numbers>

#include <samor/core/error.hpp>
#include <samor/core/shape.hpp>

namespace samor::model {

/// gamma(r) = cos(pi r / 2): 1 at r = 0, 0 at r = 1, r clamped to [0, 1].
inline double cosine_mask_ratio(double r) noexcept {
  return std::cos(std::numbers::pi / 2 * std::clamp(r, 0.0, 1.0));
}

/// Tokens to mask in training for n tokens and a draw u in [0, 1): ceil(gamma(u) n), at least 1
/// (so every sample has a target).
inline index_t training_mask_count(index_t n, double u) {
  if (n < 1) throw error("samor::model::training_mask_count: needs at least one token");
  const auto m = static_cast<index_t>(std::ceil(cosine_mask_ratio(u) * static_cast<double>(n) - 1e-9));
  return std::clamp<index_t>(m, 1, n);
}

/// Tokens still masked after decoding iteration i (0-based) of `iterations` for n tokens to
/// generate: floor(n gamma((i + 1) / iterations)); 0 after the last iteration.
inline index_t masked_after_iteration(index_t n, index_t i, index_t iterations) {
  if (iterations < 1 || i < 0 || i >= iterations)
    throw error("samor::model::masked_after_iteration: iteration " + std::to_string(i) + " of " +
                std::to_string(iterations));
  if (n < 1 || i + 1 == iterations) return 0;
  const double r = static_cast<double>(i + 1) / static_cast<double>(iterations);
  return std::min<index_t>(n - 1, static_cast<index_t>(std::floor(cosine_mask_ratio(r) * static_cast<double>(n))));
}

}  // namespace samor::model
