// SPDX-License-Identifier: MIT
// Differentiable matmul (batched, broadcast batches, transposed views) and the
// fused linear layer y = x W^T + b (PyTorch's weight layout (out, in)).
#pragma once

#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/tape.hpp>
#include <samor/core/matmul.hpp>
#include <samor/core/reduce.hpp>

namespace samor {

namespace detail {

// True when operand extents e (rank RE) have the batch axes of a result of rank R.
template <std::size_t R, std::size_t RE>
bool same_batch(const extents_t<RE>& e, const extents_t<R>& result) {
  if constexpr (RE != R) {
    return false;
  } else {
    for (std::size_t i = 0; i + 2 < R; ++i)
      if (e[i] != result[i]) return false;
    return true;
  }
}

// A (rows, last extent) contiguous 2-D view of x, copying only when x is strided.
template <class T, std::size_t R>
class RowsOf {
 public:
  explicit RowsOf(const TensorView<T, dynamic_shape<R>>& x) : in_(x) {
    const auto e = x.extents();
    cols_ = e[R - 1];
    rows_ = cols_ ? product(e) / cols_ : 0;
  }
  TensorView<const T, dynamic_shape<2>> view() const { return {in_.data(), {rows_, cols_}}; }

 private:
  ContiguousInput<TensorView<T, dynamic_shape<R>>> in_;
  index_t rows_ = 0, cols_ = 0;
};
template <class T, class S>
RowsOf<T, S::rank> rows_of(const TensorView<T, S>& x) {
  return RowsOf<T, S::rank>(x);
}

}  // namespace detail

/// (..., M, K) x (..., K, N). Backward: dA = dC B^T, dB = A^T dC, each reduced over
/// the batch axes the operand was broadcast along.
template <class T, std::size_t RA, std::size_t RB>
auto matmul(const Var<T, RA>& a, const Var<T, RB>& b) {
  const auto av = a.value();
  const auto bv = b.value();
  const auto prod = matmul(av, bv);  // checks shapes
  constexpr std::size_t R = decltype(prod)::rank;
  auto out = a.tape().template make<R>(prod.extents(), a.requires_grad() || b.requires_grad());
  out.value() = prod;
  out.tape().set_backward(out.id(), [a, b, out] {
    const auto g = out.grad();
    if (a.requires_grad()) {
      bool direct = false;
      if constexpr (RA == R) {
        direct = detail::same_batch<R>(a.extents(), g.extents());
        if (direct) detail::add_grad(a, matmul(g, transpose(b.value())));
      }
      if (!direct) detail::add_grad(a, matmul(g, transpose(b.value())).eval());
    }
    if (b.requires_grad()) {
      if constexpr (RB == 2 && R > 2) {
        // Shared weights: fold every batch into rows, one GEMM (K x rows) x (rows x N).
        const auto a2 = detail::rows_of(a.value());
        const auto g2 = detail::rows_of(g);
        detail::add_grad(b, matmul(transpose(a2.view()), g2.view()));
      } else {
        bool direct = false;
        if constexpr (RB == R) {
          direct = detail::same_batch<R>(b.extents(), g.extents());
          if (direct) detail::add_grad(b, matmul(transpose(a.value()), g));
        }
        if (!direct) detail::add_grad(b, matmul(transpose(a.value()), g).eval());
      }
    }
  });
  return out;
}

/// y = x W^T + b over the last axis of x: x (..., in), weight (out, in), bias (out).
template <class T, std::size_t R>
Var<T, R> linear(const Var<T, R>& x, const Var<T, 2>& weight, const std::type_identity_t<Var<T, 1>>* bias) {
  const index_t in = weight.extents()[1], outf = weight.extents()[0];
  if (x.extents()[R - 1] != in)
    throw shape_error("samor::linear: input " + shape_string(x.extents()) + " does not end in the weight's " +
                      std::to_string(in) + " input features (weight " + shape_string(weight.extents()) + ")");
  if (bias && bias->extents()[0] != outf)
    throw shape_error("samor::linear: bias " + shape_string(bias->extents()) + " does not match weight " +
                      shape_string(weight.extents()));
  auto ext = x.extents();
  ext[R - 1] = outf;
  const bool rg = x.requires_grad() || weight.requires_grad() || (bias && bias->requires_grad());
  auto out = x.tape().template make<R>(ext, rg);
  auto y = out.value();
  const auto wv = weight.value();
  const auto ws = wv.strides();
  if (bias && (ws[0] == 1 || ws[1] == 1) && bias->value().strides()[0] == 1) {
    // One GEMM of every row of x with W^T, the bias added where the product is stored (no
    // second pass over y).
    const auto x2 = detail::rows_of(x.value());
    const auto xv = x2.view();  // (rows, in), contiguous
    const index_t rows = xv.extents()[0];
    detail::gemm_parallel<T>({y.data(), rows, outf, outf, 1}, {xv.data(), rows, in, in, 1},
                             {wv.data(), in, outf, ws[1], ws[0]}, T(1), false, bias->value().data());
  } else {
    y = matmul(x.value(), transpose(wv));
    if (bias) y += bias->value();
  }
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [x, weight, b, has_bias, out] {
    const auto g2 = detail::rows_of(out.grad());  // the output gradient is contiguous: no copy
    if (x.requires_grad()) detail::add_grad(x, matmul(out.grad(), weight.value()));
    if (weight.requires_grad()) detail::add_grad(weight, matmul(transpose(g2.view()), detail::rows_of(x.value()).view()));
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(g2.view(), 0));
  });
  return out;
}
template <class T, std::size_t R>
Var<T, R> linear(const Var<T, R>& x, const Var<T, 2>& weight, const Var<T, 1>& bias) {
  return linear(x, weight, &bias);
}

}  // namespace samor
