// SPDX-License-Identifier: MIT
// Differentiable reductions of Var (sum, mean: whole or along an axis) and the
// softmax family along an axis.
#pragma once

#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/tape.hpp>
#include <samor/core/reduce.hpp>
#include <samor/core/views.hpp>

namespace samor {

/// Sum of all elements (rank 0).
template <class T, std::size_t R>
Var<T, 0> sum(const Var<T, R>& a) {
  auto out = a.tape().template make<0>({}, a.requires_grad());
  out.value()() = sum(a.value());
  out.tape().set_backward(out.id(), [a, out] { detail::add_grad(a, out.grad()); });
  return out;
}
/// Mean of all elements (rank 0).
template <class T, std::size_t R>
Var<T, 0> mean(const Var<T, R>& a) {
  const index_t n = a.size();
  if (n == 0) throw shape_error("samor::mean: empty variable");
  auto out = a.tape().template make<0>({}, a.requires_grad());
  out.value()() = sum(a.value()) / static_cast<T>(n);
  out.tape().set_backward(out.id(), [a, out, n] { detail::add_grad(a, out.grad() * (T(1) / static_cast<T>(n))); });
  return out;
}
/// Sum along axis; the axis is removed.
template <class T, std::size_t R>
Var<T, R - 1> sum(const Var<T, R>& a, index_t axis) {
  const std::size_t ax = normalize_axis(axis, R, "samor::sum");
  const auto s = sum(a.value(), static_cast<index_t>(ax));
  auto out = a.tape().template make<R - 1>(s.extents(), a.requires_grad());
  out.value() = s;
  out.tape().set_backward(out.id(), [a, out, ax] { detail::add_grad(a, out.grad().unsqueeze(static_cast<index_t>(ax))); });
  return out;
}
/// Mean along axis; the axis is removed.
template <class T, std::size_t R>
Var<T, R - 1> mean(const Var<T, R>& a, index_t axis) {
  const std::size_t ax = normalize_axis(axis, R, "samor::mean");
  const T inv = T(1) / static_cast<T>(a.extents()[ax]);
  const auto s = sum(a.value(), static_cast<index_t>(ax));
  auto out = a.tape().template make<R - 1>(s.extents(), a.requires_grad());
  out.value() = s * inv;
  out.tape().set_backward(out.id(), [a, out, ax, inv] {
    detail::add_grad(a, out.grad().unsqueeze(static_cast<index_t>(ax)) * inv);
  });
  return out;
}

/// Softmax along axis. Backward: dx = y (g - sum(g y)).
template <class T, std::size_t R>
Var<T, R> softmax(const Var<T, R>& a, index_t axis) {
  const std::size_t ax = normalize_axis(axis, R, "samor::softmax");
  auto out = a.tape().template make<R>(a.extents(), a.requires_grad());
  out.value() = softmax(a.value(), static_cast<index_t>(ax));
  out.tape().set_backward(out.id(), [a, out, ax] {
    const auto y = out.value();
    const auto g = out.grad();
    const auto gy = sum(g * y, static_cast<index_t>(ax));
    detail::add_grad(a, y * (g - gy.unsqueeze(static_cast<index_t>(ax))));
  });
  return out;
}
/// log(softmax) along axis. Backward: dx = g - softmax(x) sum(g).
template <class T, std::size_t R>
Var<T, R> log_softmax(const Var<T, R>& a, index_t axis) {
  const std::size_t ax = normalize_axis(axis, R, "samor::log_softmax");
  auto out = a.tape().template make<R>(a.extents(), a.requires_grad());
  out.value() = log_softmax(a.value(), static_cast<index_t>(ax));
  out.tape().set_backward(out.id(), [a, out, ax] {
    const auto y = out.value();
    const auto g = out.grad();
    const auto gs = sum(g, static_cast<index_t>(ax));
    detail::add_grad(a, g - samor::exp(y) * gs.unsqueeze(static_cast<index_t>(ax)));
  });
  return out;
}

}  // namespace samor
