// SPDX-License-Identifier: MIT
#pragma once
// Tensor factories: zeros, ones, full, arange, and fill for views.

#include <cmath>
#include <string>

#include <samor/core/tensor.hpp>

namespace samor {

/// A dynamic-shape tensor of zeros.
template <class T = float, std::size_t R>
Tensor<T, dynamic_shape<R>> zeros(const index_t (&ext)[R]) {
  extents_t<R> e{};
  std::copy(ext, ext + R, e.begin());
  return Tensor<T, dynamic_shape<R>>(e);
}
/// A dynamic-shape tensor filled with v.
template <class T = float, std::size_t R>
Tensor<T, dynamic_shape<R>> full(const index_t (&ext)[R], T v) {
  extents_t<R> e{};
  std::copy(ext, ext + R, e.begin());
  return Tensor<T, dynamic_shape<R>>(e, v);
}
/// A dynamic-shape tensor of ones.
template <class T = float, std::size_t R>
Tensor<T, dynamic_shape<R>> ones(const index_t (&ext)[R]) {
  return full<T>(ext, T(1));
}

/// start, start + step, ... < stop (step != 0), as in NumPy.
template <class T = index_t>
Tensor<T, dynamic_shape<1>> arange(T start, T stop, T step = T(1)) {
  if (step == T(0)) throw shape_error("samor::arange: step must not be zero");
  const double n = std::ceil((static_cast<double>(stop) - static_cast<double>(start)) / static_cast<double>(step));
  const index_t count = n > 0 ? static_cast<index_t>(n) : 0;
  Tensor<T, dynamic_shape<1>> out(extents_t<1>{count});
  for (index_t i = 0; i < count; ++i) out.data()[i] = static_cast<T>(start + static_cast<T>(i) * step);
  return out;
}
/// 0, 1, ..., n - 1.
template <class T = index_t>
Tensor<T, dynamic_shape<1>> arange(T n) {
  return arange<T>(T(0), n, T(1));
}

/// Sets every element of a tensor or view to v.
template <strided_tensor X>
void fill(X&& x, value_type_t<X> v) {
  x.fill(v);
}

}  // namespace samor
