// SPDX-License-Identifier: MIT
// Mean of bags of table rows (PyTorch's EmbeddingBag, mode "mean") as a differentiable op.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <samor/autograd/detail/row_kernels.hpp>
#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/tape.hpp>

namespace samor {

/// Mean of bags of table rows (PyTorch's EmbeddingBag, mode "mean"): bag i is the rows
/// weight[indices[offsets[i] .. offsets[i + 1])]; weight (N, d), indices (M), offsets
/// (bags + 1) non-decreasing from 0 to M -> (bags, d). An empty bag gives zeros. The
/// backward rule scatter-adds into the picked rows.
template <class T>
Var<T, 2> embedding_bag_mean(const Var<T, 2>& weight, const std::vector<index_t>& indices,
                             const std::vector<index_t>& offsets) {
  const index_t N = weight.extents()[0], d = weight.extents()[1];
  if (offsets.empty() || offsets.front() != 0 || offsets.back() != static_cast<index_t>(indices.size()))
    throw shape_error("samor::embedding_bag_mean: offsets must run from 0 to the " + std::to_string(indices.size()) +
                      " indices");
  for (std::size_t i = 1; i < offsets.size(); ++i)
    if (offsets[i] < offsets[i - 1]) throw shape_error("samor::embedding_bag_mean: offsets must not decrease");
  for (index_t id : indices)
    if (id < 0 || id >= N)
      throw shape_error("samor::embedding_bag_mean: index " + std::to_string(id) + " is out of range for " +
                        std::to_string(N) + " rows");
  const index_t bags = static_cast<index_t>(offsets.size()) - 1;
  const auto wc = contiguous(weight);
  auto out = weight.tape().template make<2>({bags, d}, weight.requires_grad());
  T* o = out.value().data();
  const T* w = wc.value().data();
  for (index_t b = 0; b < bags; ++b) {
    T* row = o + b * d;
    std::fill(row, row + d, T(0));
    const index_t lo = offsets[static_cast<std::size_t>(b)], hi = offsets[static_cast<std::size_t>(b + 1)];
    for (index_t m = lo; m < hi; ++m) {
      const T* src = w + indices[static_cast<std::size_t>(m)] * d;
      for (index_t c = 0; c < d; ++c) row[c] += src[c];
    }
    if (hi > lo)
      for (index_t c = 0; c < d; ++c) row[c] /= static_cast<T>(hi - lo);
  }
  out.tape().set_backward(out.id(), [wc, out, indices, offsets, bags, d] {
    const auto gc = out.grad();  // contiguous: a fresh node
    T* gw = wc.grad().data();
    for (index_t b = 0; b < bags; ++b) {
      const index_t lo = offsets[static_cast<std::size_t>(b)], hi = offsets[static_cast<std::size_t>(b + 1)];
      if (hi == lo) continue;
      const T inv = T(1) / static_cast<T>(hi - lo);
      const T* g = gc.data() + b * d;
      for (index_t m = lo; m < hi; ++m) {
        T* dst = gw + indices[static_cast<std::size_t>(m)] * d;
        for (index_t c = 0; c < d; ++c) dst[c] += g[c] * inv;
      }
    }
  });
  return out;
}

}  // namespace samor
