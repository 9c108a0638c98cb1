// SPDX-License-Identifier: MIT
#pragma once
// Blocking shared by the GEMM kernels (sgemm_avx512.hpp, sbgemm_avx512bf16.hpp).

#include <algorithm>

#include <samor/core/shape.hpp>

namespace samor::detail {

/// Columns of one packed block of B, for a product of N columns whose packed block holds at most
/// `budget` elements at depth `depth`: `nc` at the full depth, wider when the depth is short, so
/// that A's rows stream past once for all of N (the models' K = 128 products have N = 384 or 512,
/// and A, 6144 x 128 activations, comes from memory); a multiple of the register tile's `nr`.
inline constexpr index_t packed_block_columns(index_t N, index_t depth, index_t budget, index_t nc, index_t nr) {
  return std::max(nc, std::min((N + nr - 1) / nr * nr, budget / std::max<index_t>(depth, 1) / nr * nr));
}

}  // namespace samor::detail
