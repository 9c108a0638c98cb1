// SPDX-License-Identifier: MIT
// Differentiable views and joins of Var: reshape, transpose, permute, slice, select,
// unsqueeze, squeeze (aliases of the source node: no copy, and the gradient lands
// in the source's buffer directly), plus contiguous, concat and index_select (copies,
// with backward rules).
#pragma once

#include <vector>

#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/tape.hpp>
#include <samor/core/indexing.hpp>
#include <samor/core/views.hpp>

namespace samor {

namespace detail {
// A node aliasing the view v of a's value.
template <class T, std::size_t R, class View>
auto alias_of(const Var<T, R>& a, const View& v) {
  constexpr std::size_t RV = rank_v<View>;
  return a.tape().template alias<RV>(a.id(), v.data(), v.extents(), v.strides());
}
}  // namespace detail

/// A contiguous copy of a (a no-op alias when a already is contiguous).
template <class T, std::size_t R>
Var<T, R> contiguous(const Var<T, R>& a) {
  if (a.value().is_contiguous()) return a;
  auto out = a.tape().template make<R>(a.extents(), a.requires_grad());
  out.value() = a.value();
  out.tape().set_backward(out.id(), [a, out] { detail::add_grad(a, out.grad()); });
  return out;
}

/// New extents over the same elements (one may be -1); copies first when a is strided.
template <class T, std::size_t R, std::size_t R2>
Var<T, R2> reshape(const Var<T, R>& a, const extents_t<R2>& ext) {
  const auto c = contiguous(a);
  return detail::alias_of(c, reshape(c.value(), ext));
}
template <class T, std::size_t R, std::size_t R2>
Var<T, R2> reshape(const Var<T, R>& a, const index_t (&ext)[R2]) {
  extents_t<R2> e{};
  std::copy(ext, ext + R2, e.begin());
  return reshape(a, e);
}

/// Swaps the last two axes (a strided alias).
template <class T, std::size_t R>
Var<T, R> transpose(const Var<T, R>& a) {
  return detail::alias_of(a, transpose(a.value()));
}
/// Swaps axes i and j.
template <class T, std::size_t R>
Var<T, R> transpose(const Var<T, R>& a, index_t i, index_t j) {
  return detail::alias_of(a, transpose(a.value(), i, j));
}
/// Reorders axes: result axis k is source axis axes[k].
template <class T, std::size_t R>
Var<T, R> permute(const Var<T, R>& a, const extents_t<R>& axes) {
  return detail::alias_of(a, permute(a.value(), axes));
}
/// Range [begin, end) with step along axis.
template <class T, std::size_t R>
Var<T, R> slice(const Var<T, R>& a, index_t axis, index_t begin, index_t end, index_t step = 1) {
  return detail::alias_of(a, slice(a.value(), axis, begin, end, step));
}
/// One index along axis; the rank drops by one.
template <class T, std::size_t R>
Var<T, R - 1> select(const Var<T, R>& a, index_t axis, index_t index) {
  return detail::alias_of(a, select(a.value(), axis, index));
}
/// Splits axis into (extent / inner, inner) without a copy, whatever the strides.
template <class T, std::size_t R>
Var<T, R + 1> split_axis(const Var<T, R>& a, index_t axis, index_t inner) {
  return detail::alias_of(a, split_axis(a.value(), axis, inner));
}
/// A new axis of extent 1.
template <class T, std::size_t R>
Var<T, R + 1> unsqueeze(const Var<T, R>& a, index_t axis) {
  return detail::alias_of(a, unsqueeze(a.value(), axis));
}
/// Drops an axis of extent 1.
template <class T, std::size_t R>
Var<T, R - 1> squeeze(const Var<T, R>& a, index_t axis) {
  return detail::alias_of(a, squeeze(a.value(), axis));
}

/// Joins along axis; the other extents must agree.
template <class T, std::size_t R>
Var<T, R> concat(const std::vector<Var<T, R>>& parts, index_t axis) {
  if (parts.empty()) throw shape_error("samor::concat: no variables given");
  const std::size_t a = normalize_axis(axis, R, "samor::concat");
  std::vector<TensorView<T, dynamic_shape<R>>> views;
  bool rg = false;
  for (const auto& p : parts) {
    if (&p.tape() != &parts[0].tape()) throw error("samor::concat: variables on different tapes");
    views.push_back(p.value());
    rg = rg || p.requires_grad();
  }
  const auto joined = concat(views, static_cast<index_t>(a));
  auto out = parts[0].tape().template make<R>(joined.extents(), rg);
  out.value() = joined;
  out.tape().set_backward(out.id(), [parts, out, a] {
    index_t at = 0;
    for (const auto& p : parts) {
      const index_t n = p.extents()[a];
      if (p.requires_grad()) detail::add_grad(p, slice(out.grad(), static_cast<index_t>(a), at, at + n));
      at += n;
    }
  });
  return out;
}

/// Rows of a picked by indices along axis (an embedding lookup with axis 0); the
/// backward rule scatter-adds into the picked rows.
template <class T, std::size_t R, class S>
Var<T, R> index_select(const Var<T, R>& a, index_t axis, const Tensor<index_t, S>& indices) {
  static_assert(S::rank == 1, "samor::index_select: indices must have rank 1");
  const std::size_t ax = normalize_axis(axis, R, "samor::index_select");
  const auto picked = index_select(a.value(), static_cast<index_t>(ax), indices);  // checks the indices
  auto out = a.tape().template make<R>(picked.extents(), a.requires_grad());
  out.value() = picked;
  Tensor<index_t, dynamic_shape<1>> idx = indices;
  out.tape().set_backward(out.id(), [a, out, ax, idx] {
    const auto g = out.grad();
    auto ga = a.grad();
    for (index_t k = 0; k < idx.size(); ++k)
      select(ga, static_cast<index_t>(ax), idx(k)) += select(g, static_cast<index_t>(ax), k);
  });
  return out;
}

}  // namespace samor
