// SPDX-License-Identifier: MIT
#pragma once
// Sinusoidal position features (Vaswani et al.): step t, channel pair i ->
// sin(t f_i), cos(t f_i) with f_i = 10000^(-2 i / d). Used for time steps of the tokenizer
// and the generator and for word positions of the text encoder.

#include <cmath>
#include <map>
#include <utility>

#include <samor/core/tensor.hpp>

namespace samor::model {

/// Sinusoidal embedding of time steps 0 .. steps - 1: (steps, d). Computed once per (steps, d)
/// and thread (every forward pass of a model asks for the same few shapes).
inline Tensor<float, dynamic_shape<2>> time_embedding(index_t steps, index_t d) {
  thread_local std::map<std::pair<index_t, index_t>, Tensor<float, dynamic_shape<2>>> cache;
  const auto key = std::make_pair(steps, d);
  if (const auto it = cache.find(key); it != cache.end()) return it->second;
  Tensor<float, dynamic_shape<2>> e({steps, d});
  for (index_t t = 0; t < steps; ++t)
    for (index_t i = 0; i < d / 2; ++i) {
      const double f = std::pow(10000.0, -2.0 * static_cast<double>(i) / static_cast<double>(d));
      e(t, 2 * i) = static_cast<float>(std::sin(static_cast<double>(t) * f));
      e(t, 2 * i + 1) = static_cast<float>(std::cos(static_cast<double>(t) * f));
    }
  if (cache.size() < 64) cache.emplace(key, e);
  return e;
}

}  // namespace samor::model
