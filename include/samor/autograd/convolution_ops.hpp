// SPDX-License-Identifier: MIT
// Temporal convolution and transposed convolution, channels-last, as fused differentiable ops
// (im2col / col2im around one GEMM each way), in PyTorch's weight layouts. The im2col and
// col2im kernels are samor::kernels, beside the ops, and so are both convolutions on tensors
// without a tape (inference).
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

namespace kernels {

/// im2col for a channels-last temporal convolution, no tape: from src (N, Lsrc, C), cols
/// (N * Lrows, C * K) with cols[n * Lrows + t][c * K + kk] = src[n, t * stride + kk - pad, c]
/// (0 outside the sequence). A convolution's forward pass reads its input so (Lrows = Lout),
/// a transposed convolution's backward pass its output gradient (Lrows = its input length).
template <class T>
void im2col_1d(const T* src, T* cols, index_t N, index_t Lsrc, index_t C, index_t K, index_t Lrows, index_t stride,
               index_t pad) {
  detail::run_chunks(N * Lrows, 8, [&](index_t r0, index_t r1, int) {
    for (index_t r = r0; r < r1; ++r) {
      const index_t n = r / Lrows, t = r % Lrows;
      T* crow = cols + r * C * K;
      for (index_t kk = 0; kk < K; ++kk) {
        const index_t s = t * stride + kk - pad;
        const T* in = (s >= 0 && s < Lsrc) ? src + (n * Lsrc + s) * C : nullptr;
        for (index_t c = 0; c < C; ++c) crow[c * K + kk] = in ? in[c] : T(0);
      }
    }
  });
}

/// col2im, its adjoint, no tape: dst (N, Ldst, C) row (n, s) gathers cols (N * Lcols, C * K)
/// entries [n * Lcols + t][c * K + kk] with t * stride + kk - pad = s. Each row starts from
/// itself (accumulate), from `bias` (C) or from 0. A convolution's backward pass writes its
/// input gradient so, a transposed convolution's forward pass its output (each output row
/// gathers from the rows that reach it: no write races).
template <class T>
void col2im_1d(const T* cols, T* dst, index_t N, index_t Ldst, index_t C, index_t K, index_t Lcols, index_t stride,
               index_t pad, bool accumulate, const T* bias = nullptr) {
  detail::run_chunks(N * Ldst, 8, [&](index_t r0, index_t r1, int) {
    for (index_t r = r0; r < r1; ++r) {
      const index_t n = r / Ldst, s = r % Ldst;
      T* out = dst + r * C;
      if (!accumulate)
        for (index_t c = 0; c < C; ++c) out[c] = bias ? bias[c] : T(0);
      for (index_t kk = 0; kk < K; ++kk) {
        const index_t num = s + pad - kk;  // = t * stride
        if (num < 0 || num % stride) continue;
        const index_t t = num / stride;
        if (t >= Lcols) continue;
        const T* crow = cols + (n * Lcols + t) * C * K;
        for (index_t c = 0; c < C; ++c) out[c] += crow[c * K + kk];
      }
    }
  });
}

/// conv1d without a tape (inference): x (N, L, Cin), weight (Cout, Cin, K), bias (Cout) or
/// null -> (N, Lout, Cout), as samor::conv1d.
template <class T>
Tensor<T, dynamic_shape<3>> conv1d(const Tensor<T, dynamic_shape<3>>& x, const Tensor<T, dynamic_shape<3>>& weight,
                                   const Tensor<T, dynamic_shape<1>>* bias, index_t stride, index_t pad) {
  const auto ex = x.extents(), ew = weight.extents();
  const index_t N = ex[0], L = ex[1], Cin = ex[2], Cout = ew[0], K = ew[2];
  if (ew[1] != Cin || stride < 1 || pad < 0 || L + 2 * pad < K || (bias && bias->extents()[0] != Cout))
    throw shape_error("samor::kernels::conv1d: input " + shape_string(ex) + " (N, L, Cin), weight " + shape_string(ew) +
                      " (Cout, Cin, K), stride " + std::to_string(stride) + " and padding " + std::to_string(pad) +
                      " do not fit together" + (bias ? ", or the bias is not (Cout)" : ""));
  const index_t Lout = detail::conv_out_length(L, K, stride, pad);
  Tensor<T, dynamic_shape<2>> cols({N * Lout, Cin * K}, uninitialized);
  im2col_1d(x.data(), cols.data(), N, L, Cin, K, Lout, stride, pad);
  Tensor<T, dynamic_shape<3>> y({N, Lout, Cout}, uninitialized);
  auto y2 = reshape(y, extents_t<2>{N * Lout, Cout});
  y2 = matmul(cols, transpose(reshape(weight, extents_t<2>{Cout, Cin * K})));
  if (bias) y2 += *bias;
  return y;
}

/// conv_transpose1d without a tape (inference): x (N, L, Cin), weight (Cin, Cout, K), bias
/// (Cout) or null -> (N, (L - 1) stride - 2 pad + K, Cout), as samor::conv_transpose1d.
template <class T>
Tensor<T, dynamic_shape<3>> conv_transpose1d(const Tensor<T, dynamic_shape<3>>& x, const Tensor<T, dynamic_shape<3>>& weight,
                                             const Tensor<T, dynamic_shape<1>>* bias, index_t stride, index_t pad) {
  const auto ex = x.extents(), ew = weight.extents();
  const index_t N = ex[0], L = ex[1], Cin = ex[2], Cout = ew[1], K = ew[2];
  const index_t Lout = (L - 1) * stride - 2 * pad + K;
  if (ew[0] != Cin || stride < 1 || pad < 0 || Lout < 1 || (bias && bias->extents()[0] != Cout))
    throw shape_error("samor::kernels::conv_transpose1d: input " + shape_string(ex) + " (N, L, Cin), weight " +
                      shape_string(ew) + " (Cin, Cout, K), stride " + std::to_string(stride) + " and padding " +
                      std::to_string(pad) + " do not fit together" + (bias ? ", or the bias is not (Cout)" : ""));
  const Tensor<T, dynamic_shape<2>> ycol =
      matmul(reshape(x, extents_t<2>{N * L, Cin}), reshape(weight, extents_t<2>{Cin, Cout * K}));
  Tensor<T, dynamic_shape<3>> y({N, Lout, Cout}, uninitialized);
  col2im_1d(ycol.data(), y.data(), N, Lout, Cout, K, L, stride, pad, false, bias ? bias->data() : static_cast<const T*>(nullptr));
  return y;
}

}  // namespace kernels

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
  kernels::im2col_1d(xin.value().data(), cols.data(), N, L, Cin, K, Lout, stride, pad);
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
      kernels::col2im_1d(dcols.data(), xin.grad().data(), N, L, Cin, K, Lout, stride, pad, true);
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
  kernels::col2im_1d(ycol.data(), out.value().data(), N, Lout, Cout, K, L, stride, pad, false,
                     bias ? bias->value().data() : static_cast<const T*>(nullptr));
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [x2, w2, b, has_bias, out, N, L, K, Lout, stride, pad, Cout] {
    const T* g = out.grad().data();
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(reshape(out.grad(), extents_t<2>{N * Lout, Cout}), 0));
    if (!x2.requires_grad() && !w2.requires_grad()) return;
    Tensor<T, dynamic_shape<2>> dycol({N * L, Cout * K}, uninitialized);  // every element gathered below
    kernels::im2col_1d(g, dycol.data(), N, Lout, Cout, K, L, stride, pad);
    if (x2.requires_grad()) detail::add_grad(x2, matmul(dycol, transpose(w2.value())));
    if (w2.requires_grad()) detail::add_grad(w2, matmul(transpose(x2.value()), dycol));
  });
  return out;
}

}  // namespace samor
