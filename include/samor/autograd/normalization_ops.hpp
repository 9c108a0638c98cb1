// SPDX-License-Identifier: MIT
// Layer normalization (PyTorch's LayerNorm) as one fused differentiable op, its forward and
// backward kernels side by side, callable without a tape (samor::kernels: on raw rows, and on
// a tensor for inference).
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
#include <samor/core/reduce.hpp>

namespace samor {

namespace kernels {

/// Layer normalization of `rows` rows of width d, no tape: y = (x - mean) / sqrt(var + eps) *
/// gamma + beta per row (biased variance). x, y (rows, d); gamma, beta (d); mean and rstd
/// (rows), the row means and 1 / sqrt(var + eps), written when not null (the backward pass
/// reads them). Rows run on the thread pool.
template <class T>
void layer_norm_rows(const T* x, const T* gamma, const T* beta, T* y, T* mean, T* rstd, index_t rows, index_t d, T eps) {
  detail::run_chunks(rows, 16, [&](index_t r0, index_t r1, int) {
    for (index_t r = r0; r < r1; ++r) {
      const T* xr = x + r * d;
      const T m = detail::reduce_row<detail::SumReducer>(xr, d) / static_cast<T>(d);
      const T v = detail::centered_square_sum(xr, m, d) / static_cast<T>(d);
      const T rs = T(1) / std::sqrt(v + eps);
      if (mean) mean[r] = m;
      if (rstd) rstd[r] = rs;
      T* yr = y + r * d;
      for (index_t j = 0; j < d; ++j) yr[j] = (xr[j] - m) * rs * gamma[j] + beta[j];
    }
  });
}

/// Its backward pass: from dy (rows, d) and what the forward pass kept (x, gamma, mean, rstd),
/// dx (rows, d; written, or with accumulate_dx added to; null: not wanted) and dgamma, dbeta
/// (d; added to; null: not wanted).
template <class T>
void layer_norm_rows_backward(const T* x, const T* gamma, const T* mean, const T* rstd, const T* dy, T* dx,
                              bool accumulate_dx, T* dgamma, T* dbeta, index_t rows, index_t d) {
  const bool want_params = dgamma || dbeta;
  std::vector<T> partial(want_params ? static_cast<std::size_t>(2 * d * num_threads()) : 0, T(0));
  const int chunks = detail::run_chunks(rows, 16, [&](index_t r0, index_t r1, int c) {
    T* pg = want_params ? partial.data() + 2 * d * c : nullptr;
    for (index_t r = r0; r < r1; ++r) {
      const T* xr = x + r * d;
      const T* gr = dy + r * d;
      const T m = mean[r], rs = rstd[r];
      // mean(dxhat), mean(dxhat * xhat)
      auto [s1, s2] = detail::layer_norm_row_sums(xr, gr, gamma, m, rs, d, pg, pg ? pg + d : nullptr);
      s1 /= static_cast<T>(d);
      s2 /= static_cast<T>(d);
      if (dx) {
        T* dr = dx + r * d;
        if (accumulate_dx) {
          for (index_t j = 0; j < d; ++j) dr[j] += rs * (gr[j] * gamma[j] - s1 - (xr[j] - m) * rs * s2);
        } else {
          for (index_t j = 0; j < d; ++j) dr[j] = rs * (gr[j] * gamma[j] - s1 - (xr[j] - m) * rs * s2);
        }
      }
    }
  });
  if (want_params)
    for (int c = 0; c < chunks; ++c)
      for (index_t j = 0; j < d; ++j) {
        if (dgamma) dgamma[j] += partial[static_cast<std::size_t>(2 * d * c + j)];
        if (dbeta) dbeta[j] += partial[static_cast<std::size_t>(2 * d * c + d + j)];
      }
}

/// Layer normalization of a tensor over its last axis, no tape (inference): x (..., d),
/// gamma and beta (d) -> (..., d).
template <class T, class S>
Tensor<T, dynamic_shape<S::rank>> layer_norm(const Tensor<T, S>& x, const Tensor<T, dynamic_shape<1>>& gamma,
                                             const Tensor<T, dynamic_shape<1>>& beta, T eps = T(1e-5)) {
  const auto e = x.extents();
  const index_t d = e[S::rank - 1];
  if (gamma.extents()[0] != d || beta.extents()[0] != d)
    throw shape_error("samor::kernels::layer_norm: input " + shape_string(e) + " needs gamma and beta of (" +
                      std::to_string(d) + ",), got " + shape_string(gamma.extents()) + " and " + shape_string(beta.extents()));
  Tensor<T, dynamic_shape<S::rank>> y(e, uninitialized);
  layer_norm_rows(x.data(), gamma.data(), beta.data(), y.data(), static_cast<T*>(nullptr), static_cast<T*>(nullptr),
                  d ? product(e) / d : 0, d, eps);
  return y;
}

}  // namespace kernels

/// Layer normalization over the last axis (PyTorch LayerNorm, biased variance):
/// y = (x - mean) / sqrt(var + eps) * gamma + beta. x (..., d), gamma and beta (d).
/// The kernels: kernels::layer_norm_rows and layer_norm_rows_backward.
template <class T, std::size_t R>
Var<T, R> layer_norm(const Var<T, R>& x, const Var<T, 1>& gamma, const Var<T, 1>& beta, T eps = T(1e-5)) {
  const auto e = x.extents();
  const index_t d = e[R - 1];
  if (gamma.extents()[0] != d || beta.extents()[0] != d)
    throw shape_error("samor::layer_norm: input " + shape_string(e) + " needs gamma and beta of (" +
                      std::to_string(d) + ",), got " + shape_string(gamma.extents()) + " and " +
                      shape_string(beta.extents()));
  const index_t rows = d ? product(e) / d : 0;
  const auto xin = contiguous(x);
  const bool rg = x.requires_grad() || gamma.requires_grad() || beta.requires_grad();
  auto out = x.tape().template make<R>(e, rg);
  Tensor<T, dynamic_shape<1>> mean_r({rows}), rstd_r({rows});  // per row
  kernels::layer_norm_rows(xin.value().data(), gamma.value().data(), beta.value().data(), out.value().data(), mean_r.data(),
                           rstd_r.data(), rows, d, eps);
  out.tape().set_backward(out.id(), [xin, gamma, beta, out, mean_r = std::move(mean_r), rstd_r = std::move(rstd_r), rows, d] {
    // The first contribution to x's gradient is written, not added to a zero fill.
    const std::pair<T*, bool> dx =
        xin.requires_grad() ? xin.tape().grad_for_update(xin.id()) : std::pair<T*, bool>{nullptr, false};
    kernels::layer_norm_rows_backward(xin.value().data(), gamma.value().data(), mean_r.data(), rstd_r.data(),
                                      out.grad().data(), dx.first, !dx.second,
                                      gamma.requires_grad() ? gamma.grad().data() : static_cast<T*>(nullptr),
                                      beta.requires_grad() ? beta.grad().data() : static_cast<T*>(nullptr), rows, d);
  });
  return out;
}

}  // namespace samor
