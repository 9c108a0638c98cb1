// SPDX-License-Identifier: MIT
#pragma once
// Sinusoidal position features (Vaswani et al.): step t, channel pair i ->
// sin(t f_i), cos(t f_i) with f_i = 10000^(-2 i / d). Used for time steps of the tokenizer
// and the generator and for word positions of the text encoder.

#include <cmath>

#include <samor/core/tensor.hpp>

namespace samor::model {

/// Sinusoidal embedding of time steps 0 .. steps - 1: (steps, d).
inline Tensor<float, dynamic_shape<2>> time_embedding(index_t steps, index_t d) {
  Tensor<float, dynamic_shape<2>> e({steps, d});
  for (index_t t = 0; t < steps; ++t)
    for (index_t i = 0; i < d / 2; ++i) {
      const double f = std::pow(10000.0, -2.0 * static_cast<double>(i) / static_cast<double>(d));
      e(t, 2 * i) = static_cast<float>(std::sin(static_cast<double>(t) * f));
      e(t, 2 * i + 1) = static_cast<float>(std::cos(static_cast<double>(t) * f));
    }
  return e;
}

}  // namespace samor::model
