// SPDX-License-Identifier: MIT
// Layer normalization (PyTorch's LayerNorm) as one fused differentiable op, its forward and
// backward rows side by side.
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

/// Layer normalization over the last axis (PyTorch LayerNorm, biased variance):
/// y = (x - mean) / sqrt(var + eps) * gamma + beta. x (..., d), gamma and beta (d).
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
  {
    const T* xp = xin.value().data();
    const T* gp = gamma.value().data();
    const T* bp = beta.value().data();
    T* yp = out.value().data();
    T* mp = mean_r.data();
    T* sp = rstd_r.data();
    detail::run_chunks(rows, 16, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const T* xr = xp + r * d;
        const T m = detail::reduce_row<detail::SumReducer>(xr, d) / static_cast<T>(d);
        const T v = detail::centered_square_sum(xr, m, d) / static_cast<T>(d);
        const T rs = T(1) / std::sqrt(v + eps);
        mp[r] = m;
        sp[r] = rs;
        T* yr = yp + r * d;
        for (index_t j = 0; j < d; ++j) yr[j] = (xr[j] - m) * rs * gp[j] + bp[j];
      }
    });
  }
  out.tape().set_backward(out.id(), [xin, gamma, beta, out, mean_r = std::move(mean_r), rstd_r = std::move(rstd_r), rows, d] {
    const T* xp = xin.value().data();
    const T* gp = gamma.value().data();
    const T* dy = out.grad().data();
    // The first contribution to x's gradient is written, not added to a zero fill.
    // (Plain variables, not a structured binding: the chunk lambda below uses them, and
    // clang 14 cannot capture bindings.)
    const std::pair<T*, bool> dx_slot =
        xin.requires_grad() ? xin.tape().grad_for_update(xin.id()) : std::pair<T*, bool>{nullptr, false};
    T* const dx = dx_slot.first;
    const bool dx_fresh = dx_slot.second;
    const bool want_params = gamma.requires_grad() || beta.requires_grad();
    const int max_chunks = num_threads();
    std::vector<T> partial(want_params ? static_cast<std::size_t>(2 * d * max_chunks) : 0, T(0));
    const int chunks = detail::run_chunks(rows, 16, [&](index_t r0, index_t r1, int c) {
      T* pg = want_params ? partial.data() + 2 * d * c : nullptr;
      for (index_t r = r0; r < r1; ++r) {
        const T* xr = xp + r * d;
        const T* gr = dy + r * d;
        const T m = mean_r.data()[r], rs = rstd_r.data()[r];
        // mean(dxhat), mean(dxhat * xhat)
        auto [s1, s2] = detail::layer_norm_row_sums(xr, gr, gp, m, rs, d, pg, pg ? pg + d : nullptr);
        s1 /= static_cast<T>(d);
        s2 /= static_cast<T>(d);
        if (dx) {
          T* dr = dx + r * d;
          if (dx_fresh) {
            for (index_t j = 0; j < d; ++j) dr[j] = rs * (gr[j] * gp[j] - s1 - (xr[j] - m) * rs * s2);
          } else {
            for (index_t j = 0; j < d; ++j) dr[j] += rs * (gr[j] * gp[j] - s1 - (xr[j] - m) * rs * s2);
          }
        }
      }
    });
    if (want_params) {
      T* dg = gamma.requires_grad() ? gamma.grad().data() : nullptr;
      T* db = beta.requires_grad() ? beta.grad().data() : nullptr;
      for (int c = 0; c < chunks; ++c)
        for (index_t j = 0; j < d; ++j) {
          if (dg) dg[j] += partial[static_cast<std::size_t>(2 * d * c + j)];
          if (db) db[j] += partial[static_cast<std::size_t>(2 * d * c + d + j)];
        }
    }
  });
  return out;
}

}  // namespace samor
