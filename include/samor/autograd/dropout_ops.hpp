// SPDX-License-Identifier: MIT
// Inverted dropout as a differentiable op.
#pragma once

#include <cstddef>
#include <string>

#include <samor/autograd/elementwise_ops.hpp>
#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/tape.hpp>
#include <samor/core/random.hpp>

namespace samor {

/// Inverted dropout: zeroes each element with probability p and scales the rest by
/// 1 / (1 - p). Identity when p == 0 or `training` is false.
template <class T, std::size_t R>
Var<T, R> dropout(const Var<T, R>& x, T p, Rng& rng, bool training = true) {
  if (p < T(0) || p >= T(1)) throw error("samor::dropout: p must be in [0, 1), got " + std::to_string(p));
  if (!training || p == T(0)) return x;
  Tensor<T, dynamic_shape<R>> mask(x.extents());
  const T keep = T(1) / (T(1) - p);
  for (index_t i = 0; i < mask.size(); ++i) mask.data()[i] = rng.uniform() < static_cast<double>(p) ? T(0) : keep;
  auto out = x.tape().template make<R>(x.extents(), x.requires_grad());
  out.value() = x.value() * mask;
  out.tape().set_backward(out.id(), [x, out, mask = std::move(mask)] { detail::add_grad(x, out.grad() * mask); });
  return out;
}

}  // namespace samor
