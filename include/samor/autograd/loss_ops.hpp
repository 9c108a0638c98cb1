// SPDX-License-Identifier: MIT
// Losses as differentiable ops: MSE, Smooth-L1, cross-entropy with an ignore index (a fused
// log-softmax), and the masked mean. PyTorch's definitions (and default reductions) are the
// reference. The Smooth-L1 and cross-entropy kernels (samor::kernels) sit beside them and run
// without a tape.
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

namespace kernels {

/// Smooth-L1 summed over n elements of a and b, no tape: 0.5 d^2 / beta where |d| < beta,
/// |d| - 0.5 beta elsewhere, d = a - b.
template <class T>
T smooth_l1_sum(const T* a, const T* b, index_t n, T beta) {
  T total = 0;
  for (index_t i = 0; i < n; ++i) {
    const T d = a[i] - b[i], ad = std::abs(d);
    total += ad < beta ? T(0.5) * d * d / beta : ad - T(0.5) * beta;
  }
  return total;
}

/// Its backward pass for an upstream gradient g of each element's term: adds d/da to ga and
/// d/db to gb (each null when not wanted).
template <class T>
void smooth_l1_backward(const T* a, const T* b, index_t n, T beta, T g, T* ga, T* gb) {
  for (index_t i = 0; i < n; ++i) {
    const T d = a[i] - b[i];
    const T dd = (std::abs(d) < beta ? d / beta : (d > 0 ? T(1) : T(-1))) * g;
    if (ga) ga[i] += dd;
    if (gb) gb[i] -= dd;
  }
}

/// Cross-entropy's backward pass on rows of log-probabilities logp (N, C): adds
/// g (exp(logp) - onehot(target)) to the rows of dlogits (N, C) whose target is not
/// ignore_index.
template <class T>
void cross_entropy_backward(const T* logp, const index_t* targets, index_t N, index_t C, index_t ignore_index, T g,
                            T* dlogits) {
  for (index_t i = 0; i < N; ++i) {
    const index_t t = targets[i];
    if (t == ignore_index) continue;
    T* row = dlogits + i * C;
    const T* lp = logp + i * C;
    for (index_t c = 0; c < C; ++c) row[c] += g * (std::exp(lp[c]) - (c == t ? T(1) : T(0)));
  }
}

}  // namespace kernels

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
  auto out = pred.tape().template make<0>({}, pred.requires_grad() || target.requires_grad());
  out.value()() = kernels::smooth_l1_sum(pc.value().data(), tc.value().data(), n, beta) / static_cast<T>(n);
  out.tape().set_backward(out.id(), [pc, tc, out, n, beta] {
    kernels::smooth_l1_backward(pc.value().data(), tc.value().data(), n, beta, out.grad()() / static_cast<T>(n),
                                pc.requires_grad() ? pc.grad().data() : static_cast<T*>(nullptr),
                                tc.requires_grad() ? tc.grad().data() : static_cast<T*>(nullptr));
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
    kernels::cross_entropy_backward(logp.data(), targets.data(), N, C, ignore_index, out.grad()() / static_cast<T>(count),
                                    lc.grad().data());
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
