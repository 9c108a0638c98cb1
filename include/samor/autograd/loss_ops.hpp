// SPDX-License-Identifier: MIT
// Losses as differentiable ops: MSE, Smooth-L1, cross-entropy with an ignore index (a fused
// log-softmax), and the masked mean. PyTorch's definitions (and default reductions) are the
// reference.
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
#include <samor/autograd/elementwise_ops.hpp>
#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/reduce_ops.hpp>
#include <samor/autograd/tape.hpp>
#include <samor/core/reduce.hpp>

namespace samor {

/// Mean squared error over all elements.
template <class T, std::size_t R>
Var<T, 0> mse_loss(const Var<T, R>& pred, const Var<T, R>& target) {
  return mean(square(pred - target));
}

/// Smooth-L1 (Huber with beta) averaged over all elements:
/// 0.5 d^2 / beta where |d| < beta, |d| - 0.5 beta elsewhere.
template <class T, std::size_t R>
Var<T, 0> smooth_l1_loss(const Var<T, R>& pred, const Var<T, R>& target, T beta = T(1)) {
  if (pred.extents() != target.extents())
    throw shape_error("samor::smooth_l1_loss: shapes " + shape_string(pred.extents()) + " and " +
                      shape_string(target.extents()) + " differ");
  if (!(beta > T(0))) throw error("samor::smooth_l1_loss: beta must be > 0");
  const index_t n = pred.size();
  if (n == 0) throw shape_error("samor::smooth_l1_loss: empty input");
  const auto pc = contiguous(pred), tc = contiguous(target);
  const T* a = pc.value().data();
  const T* b = tc.value().data();
  T total = 0;
  for (index_t i = 0; i < n; ++i) {
    const T d = a[i] - b[i], ad = std::abs(d);
    total += ad < beta ? T(0.5) * d * d / beta : ad - T(0.5) * beta;
  }
  auto out = pred.tape().template make<0>({}, pred.requires_grad() || target.requires_grad());
  out.value()() = total / static_cast<T>(n);
  out.tape().set_backward(out.id(), [pc, tc, out, n, beta] {
    const T g = out.grad()() / static_cast<T>(n);
    const T* a = pc.value().data();
    const T* b = tc.value().data();
    T* ga = pc.requires_grad() ? pc.grad().data() : nullptr;
    T* gb = tc.requires_grad() ? tc.grad().data() : nullptr;
    for (index_t i = 0; i < n; ++i) {
      const T d = a[i] - b[i];
      const T dd = (std::abs(d) < beta ? d / beta : (d > 0 ? T(1) : T(-1))) * g;
      if (ga) ga[i] += dd;
      if (gb) gb[i] -= dd;
    }
  });
  return out;
}

/// Cross-entropy of logits (N, C) against class indices (N), averaged over the
/// targets that are not ignore_index (PyTorch's default reduction). All ignored:
/// the loss is 0.
template <class T>
Var<T, 0> cross_entropy(const Var<T, 2>& logits, const Tensor<index_t, dynamic_shape<1>>& targets,
                        index_t ignore_index = -100) {
  const index_t N = logits.extents()[0], C = logits.extents()[1];
  if (targets.extents()[0] != N)
    throw shape_error("samor::cross_entropy: " + std::to_string(targets.extents()[0]) + " targets for logits " +
                      shape_string(logits.extents()));
  index_t count = 0;
  for (index_t i = 0; i < N; ++i) {
    const index_t t = targets(i);
    if (t == ignore_index) continue;
    if (t < 0 || t >= C)
      throw shape_error("samor::cross_entropy: target " + std::to_string(t) + " at row " + std::to_string(i) +
                        " is out of range for " + std::to_string(C) + " classes");
    ++count;
  }
  const auto lc = contiguous(logits);
  Tensor<T, dynamic_shape<2>> logp = log_softmax(lc.value(), 1);  // (N, C)
  T total = 0;
  for (index_t i = 0; i < N; ++i)
    if (targets(i) != ignore_index) total -= logp(i, targets(i));
  auto out = logits.tape().template make<0>({}, logits.requires_grad());
  out.value()() = count ? total / static_cast<T>(count) : T(0);
  out.tape().set_backward(out.id(), [lc, out, logp = std::move(logp), targets, ignore_index, count, N, C] {
    if (!count) return;
    const T g = out.grad()() / static_cast<T>(count);
    T* gl = lc.grad().data();
    for (index_t i = 0; i < N; ++i) {
      const index_t t = targets(i);
      if (t == ignore_index) continue;
      T* row = gl + i * C;
      const T* lp = logp.data() + i * C;
      for (index_t c = 0; c < C; ++c) row[c] += g * (std::exp(lp[c]) - (c == t ? T(1) : T(0)));
    }
  });
  return out;
}

/// sum(x * mask) / sum(mask): the mean over the positions where mask is nonzero
/// (mask broadcasts to x; a weight mask works too). An all-zero mask gives 0.
template <class T, std::size_t R, class S>
Var<T, 0> masked_mean(const Var<T, R>& x, const Tensor<T, S>& mask) {
  const T denom = sum(mask);
  auto m = x.tape().input(mask);
  auto weighted = sum(x * m);
  if (denom == T(0)) return weighted * T(0);
  return weighted * (T(1) / denom);
}

}  // namespace samor
