// SPDX-License-Identifier: MIT
// The smoothing kernel the decode's mends share (limb_clearance.hpp, contact_planting.hpp):
// row 2R of Pascal's triangle, normalized to sum 1, 2R + 1 taps (R = 0: the one tap 1).
#pragma once

#include <cstddef>
#include <utility>
#include <vector>

#include <samor/core/tensor.hpp>

namespace samor::detail {

inline std::vector<double> binomial_kernel(index_t radius) {
  std::vector<double> w{1.0};
  for (index_t n = 0; n < 2 * radius; ++n) {
    std::vector<double> next(w.size() + 1, 0.0);
    for (std::size_t k = 0; k < w.size(); ++k) next[k] += 0.5 * w[k], next[k + 1] += 0.5 * w[k];
    w = std::move(next);
  }
  return w;
}

}  // namespace samor::detail
