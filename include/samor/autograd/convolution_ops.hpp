// SPDX-License-Identifier: MIT
// Temporal convolution and transposed convolution, channels-last, as fused differentiable ops
// (im2col / col2im around one GEMM each way), in PyTorch's weight layouts.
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
#include <samor/autograd/linalg_ops.hpp>
#include <samor/autograd/shape_ops.hpp>
#include <samor/autograd/tape.hpp>

namespace samor {

namespace detail {
inline index_t conv_out_length(index_t L, index_t K, index_t stride, index_t pad) {
  return (L + 2 * pad - K) / stride + 1;
}
}  // namespace detail

/// Temporal convolution, channels-last: x (N, L, Cin), weight (Cout, Cin, K) in
/// PyTorch's layout, bias (Cout) or null -> (N, Lout, Cout) with
/// Lout = (L + 2 pad - K) / stride + 1. Computed as im2col then one GEMM.
template <class T>
Var<T, 3> conv1d(const Var<T, 3>& x, const Var<T, 3>& weight, const std::type_identity_t<Var<T, 1>>* bias,
                 index_t stride, index_t pad) {
  const auto ex = x.extents(), ew = weight.extents();
  const index_t N = ex[0], L = ex[1], Cin = ex[2], Cout = ew[0], K = ew[2];
  if (ew[1] != Cin)
    throw shape_error("samor::conv1d: input " + shape_string(ex) + " (N, L, Cin) and weight " + shape_string(ew) +
                      " (Cout, Cin, K) disagree on Cin");
  if (stride < 1 || pad < 0 || L + 2 * pad < K)
    throw shape_error("samor::conv1d: stride " + std::to_string(stride) + ", padding " + std::to_string(pad) +
                      " and kernel " + std::to_string(K) + " do not fit length " + std::to_string(L));
  if (bias && bias->extents()[0] != Cout) throw shape_error("samor::conv1d: bias must have Cout elements");
  const index_t Lout = detail::conv_out_length(L, K, stride, pad);
  const auto xin = contiguous(x);
  // cols: (N * Lout, Cin * K), column ci * K + kk = x[n, t * stride + kk - pad, ci]
  Tensor<T, dynamic_shape<2>> cols({N * Lout, Cin * K}, uninitialized);  // every element written below
  {
    const T* xp = xin.value().data();
    T* cp = cols.data();
    detail::run_chunks(N * Lout, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / Lout, t = r % Lout;
        T* crow = cp + r * Cin * K;
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t s = t * stride + kk - pad;
          const T* src = (s >= 0 && s < L) ? xp + (n * L + s) * Cin : nullptr;
          for (index_t ci = 0; ci < Cin; ++ci) crow[ci * K + kk] = src ? src[ci] : T(0);
        }
      }
    });
  }
  const bool rg = x.requires_grad() || weight.requires_grad() || (bias && bias->requires_grad());
  auto out = x.tape().template make<3>({N, Lout, Cout}, rg);
  const auto w2 = reshape(contiguous(weight), extents_t<2>{Cout, Cin * K});
  {
    auto y2 = reshape(out.value(), extents_t<2>{N * Lout, Cout});
    y2 = matmul(cols, transpose(w2.value()));
    if (bias) y2 += bias->value();
  }
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [xin, w2, b, has_bias, out, cols = std::move(cols), N, L, Cin, K, Lout, stride, pad, Cout] {
    const auto g2 = reshape(out.grad(), extents_t<2>{N * Lout, Cout});
    if (w2.requires_grad()) detail::add_grad(w2, matmul(transpose(g2), cols));
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(g2, 0));
    if (xin.requires_grad()) {
      const Tensor<T, dynamic_shape<2>> dcols = matmul(g2, w2.value());  // (N * Lout, Cin * K)
      T* dx = xin.grad().data();
      const T* dc = dcols.data();
      // col2im: each input row gathers from the output rows that read it (no write races).
      detail::run_chunks(N * L, 8, [&](index_t r0, index_t r1, int) {
        for (index_t r = r0; r < r1; ++r) {
          const index_t n = r / L, s = r % L;
          T* dxr = dx + r * Cin;
          for (index_t kk = 0; kk < K; ++kk) {
            const index_t num = s + pad - kk;  // = t * stride
            if (num < 0 || num % stride) continue;
            const index_t t = num / stride;
            if (t >= Lout) continue;
            const T* crow = dc + (n * Lout + t) * Cin * K;
            for (index_t ci = 0; ci < Cin; ++ci) dxr[ci] += crow[ci * K + kk];
          }
        }
      });
    }
  });
  return out;
}

/// Transposed temporal convolution, channels-last: x (N, L, Cin), weight (Cin, Cout, K)
/// in PyTorch's layout, bias (Cout) or null -> (N, Lout, Cout) with
/// Lout = (L - 1) stride - 2 pad + K.
template <class T>
Var<T, 3> conv_transpose1d(const Var<T, 3>& x, const Var<T, 3>& weight, const std::type_identity_t<Var<T, 1>>* bias,
                           index_t stride, index_t pad) {
  const auto ex = x.extents(), ew = weight.extents();
  const index_t N = ex[0], L = ex[1], Cin = ex[2], Cout = ew[1], K = ew[2];
  if (ew[0] != Cin)
    throw shape_error("samor::conv_transpose1d: input " + shape_string(ex) + " (N, L, Cin) and weight " +
                      shape_string(ew) + " (Cin, Cout, K) disagree on Cin");
  const index_t Lout = (L - 1) * stride - 2 * pad + K;
  if (stride < 1 || pad < 0 || Lout < 1)
    throw shape_error("samor::conv_transpose1d: stride " + std::to_string(stride) + ", padding " +
                      std::to_string(pad) + " and kernel " + std::to_string(K) + " give no output for length " +
                      std::to_string(L));
  if (bias && bias->extents()[0] != Cout) throw shape_error("samor::conv_transpose1d: bias must have Cout elements");
  const auto xin = contiguous(x);
  const auto x2 = reshape(xin, extents_t<2>{N * L, Cin});
  const auto w2 = reshape(contiguous(weight), extents_t<2>{Cin, Cout * K});
  // ycol: (N * L, Cout * K), column co * K + kk contributes to out[n, t * stride + kk - pad, co]
  const Tensor<T, dynamic_shape<2>> ycol = matmul(x2.value(), w2.value());
  const bool rg = x.requires_grad() || weight.requires_grad() || (bias && bias->requires_grad());
  auto out = x.tape().template make<3>({N, Lout, Cout}, rg);
  {
    T* yp = out.value().data();
    const T* yc = ycol.data();
    const T* bp = bias ? bias->value().data() : nullptr;
    detail::run_chunks(N * Lout, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / Lout, o = r % Lout;
        T* yr = yp + r * Cout;
        for (index_t co = 0; co < Cout; ++co) yr[co] = bp ? bp[co] : T(0);
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t num = o + pad - kk;  // = t * stride
          if (num < 0 || num % stride) continue;
          const index_t t = num / stride;
          if (t >= L) continue;
          const T* crow = yc + (n * L + t) * Cout * K;
          for (index_t co = 0; co < Cout; ++co) yr[co] += crow[co * K + kk];
        }
      }
    });
  }
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [x2, w2, b, has_bias, out, N, L, K, Lout, stride, pad, Cout] {
    const T* g = out.grad().data();
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(reshape(out.grad(), extents_t<2>{N * Lout, Cout}), 0));
    if (!x2.requires_grad() && !w2.requires_grad()) return;
    Tensor<T, dynamic_shape<2>> dycol({N * L, Cout * K}, uninitialized);  // every element gathered below
    T* dc = dycol.data();
    detail::run_chunks(N * L, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / L, t = r % L;
        T* crow = dc + r * Cout * K;
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t o = t * stride + kk - pad;
          const T* gr = (o >= 0 && o < Lout) ? g + (n * Lout + o) * Cout : nullptr;
          for (index_t co = 0; co < Cout; ++co) crow[co * K + kk] = gr ? gr[co] : T(0);
        }
      }
    });
    if (x2.requires_grad()) detail::add_grad(x2, matmul(dycol, transpose(w2.value())));
    if (w2.requires_grad()) detail::add_grad(w2, matmul(transpose(x2.value()), dycol));
  });
  return out;
}

}  // namespace samor
