// SPDX-License-Identifier: MIT
#pragma once
// Index-based ops (index_select, gather, scatter_add) and joining (concat, stack).
// Indices are checked: an index outside [0, extent) throws shape_error naming it.

#include <string>
#include <vector>

#include <samor/core/reduce.hpp>
#include <samor/core/tensor.hpp>

namespace samor {

namespace detail {

inline void check_index(index_t i, index_t extent, const char* what) {
  if (i < 0 || i >= extent)
    throw shape_error(std::string(what) + ": index " + std::to_string(i) + " is out of range [0, " +
                      std::to_string(extent) + ")");
}

}  // namespace detail

/// Picks entries along axis: out has extent indices.size() there, out[..., k, ...] =
/// x[..., indices[k], ...]. `indices` is any rank-1 index_t expression.
template <expression E, expression I>
auto index_select(const E& x, index_t axis, const I& indices) {
  static_assert(rank_v<I> == 1, "samor::index_select: indices must have rank 1");
  static_assert(std::is_same_v<value_type_t<I>, index_t>, "samor::index_select: indices must be index_t");
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, "samor::index_select");
  const detail::ContiguousInput<E> in(x);
  const detail::ContiguousInput<I> idx(indices);
  const detail::AxisSplit s = detail::split_at(in.extents(), a);
  const index_t m = idx.extents()[0];
  for (index_t k = 0; k < m; ++k) detail::check_index(idx.data()[k], s.n, "samor::index_select");
  auto ext = in.extents();
  ext[a] = m;
  Tensor<T, dynamic_shape<R>> out(ext);
  for (index_t o = 0; o < s.outer; ++o)
    for (index_t k = 0; k < m; ++k)
      std::copy_n(in.data() + (o * s.n + idx.data()[k]) * s.inner, s.inner, out.data() + (o * m + k) * s.inner);
  return out;
}

/// PyTorch's gather: out has the extents of index, and along axis
/// out[i..., j, k...] = x[i..., index[i..., j, k...], k...]. index has x's rank and
/// may be smaller than x on the other axes.
template <expression E, expression I>
auto gather(const E& x, index_t axis, const I& index) {
  static_assert(rank_v<I> == rank_v<E>, "samor::gather: index must have the rank of x");
  static_assert(std::is_same_v<value_type_t<I>, index_t>, "samor::gather: index must be index_t");
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, "samor::gather");
  const detail::ContiguousInput<E> in(x);
  const detail::ContiguousInput<I> idx(index);
  const auto ex = in.extents();
  const auto ei = idx.extents();
  for (std::size_t d = 0; d < R; ++d)
    if (d != a && ei[d] > ex[d])
      throw shape_error("samor::gather: index shape " + shape_string(ei) + " exceeds " + shape_string(ex) +
                        " on axis " + std::to_string(d));
  Tensor<T, dynamic_shape<R>> out(ei);
  const auto sx = contiguous_strides(ex);
  extents_t<R> pos{};
  const index_t n = product(ei);
  for (index_t lin = 0; lin < n; ++lin) {
    const index_t j = idx.data()[lin];
    detail::check_index(j, ex[a], "samor::gather");
    index_t off = 0;
    for (std::size_t d = 0; d < R; ++d) off += (d == a ? j : pos[d]) * sx[d];
    out.data()[lin] = in.data()[off];
    for (std::size_t d = R; d-- > 0;) {
      if (++pos[d] < ei[d]) break;
      pos[d] = 0;
    }
  }
  return out;
}

/// PyTorch's scatter_add_, in place: along axis,
/// dst[i..., index[i..., j, k...], k...] += src[i..., j, k...]. index and src have the
/// same extents, of dst's rank.
template <class T, class S, expression I, expression E>
void scatter_add(Tensor<T, S>& dst, index_t axis, const I& index, const E& src) {
  constexpr std::size_t R = S::rank;
  static_assert(rank_v<I> == R && rank_v<E> == R, "samor::scatter_add: index and src must have dst's rank");
  static_assert(std::is_same_v<value_type_t<I>, index_t>, "samor::scatter_add: index must be index_t");
  static_assert(std::is_same_v<value_type_t<E>, T>, "samor::scatter_add: src must have dst's element type");
  const std::size_t a = normalize_axis(axis, R, "samor::scatter_add");
  const detail::ContiguousInput<I> idx(index);
  const detail::ContiguousInput<E> in(src);
  const auto ed = dst.extents();
  const auto ei = idx.extents();
  if (in.extents() != ei)
    throw shape_error("samor::scatter_add: index shape " + shape_string(ei) + " and src shape " +
                      shape_string(in.extents()) + " differ");
  for (std::size_t d = 0; d < R; ++d)
    if (d != a && ei[d] > ed[d])
      throw shape_error("samor::scatter_add: index shape " + shape_string(ei) + " exceeds " +
                        shape_string(ed) + " on axis " + std::to_string(d));
  const index_t n = product(ei);
  for (index_t lin = 0; lin < n; ++lin) detail::check_index(idx.data()[lin], ed[a], "samor::scatter_add");
  const auto sd = dst.strides();
  extents_t<R> pos{};
  for (index_t lin = 0; lin < n; ++lin) {
    index_t off = 0;
    for (std::size_t d = 0; d < R; ++d) off += (d == a ? idx.data()[lin] : pos[d]) * sd[d];
    dst.data()[off] += in.data()[lin];
    for (std::size_t d = R; d-- > 0;) {
      if (++pos[d] < ei[d]) break;
      pos[d] = 0;
    }
  }
}

/// Joins tensors of equal rank along axis; the other extents must agree.
template <class X>
auto concat(const std::vector<X>& parts, index_t axis) {
  static_assert(expression<X>, "samor::concat: parts must be tensor expressions");
  using T = value_type_t<X>;
  constexpr std::size_t R = rank_v<X>;
  if (parts.empty()) throw shape_error("samor::concat: no tensors given");
  const std::size_t a = normalize_axis(axis, R, "samor::concat");
  auto ext = parts[0].extents();
  index_t total = 0;
  for (const auto& p : parts) {
    const auto e = p.extents();
    for (std::size_t d = 0; d < R; ++d)
      if (d != a && e[d] != ext[d])
        throw shape_error("samor::concat: shapes " + shape_string(ext) + " and " + shape_string(e) +
                          " differ off the joining axis " + std::to_string(a));
    total += e[a];
  }
  ext[a] = total;
  Tensor<T, dynamic_shape<R>> out(ext);
  index_t at = 0;
  for (const auto& p : parts) {
    const index_t n = p.extents()[a];
    slice(out, static_cast<index_t>(a), at, at + n) = p;
    at += n;
  }
  return out;
}

/// Stacks tensors of equal extents along a new axis at position axis (0..rank).
template <class X>
auto stack(const std::vector<X>& parts, index_t axis) {
  static_assert(expression<X>, "samor::stack: parts must be tensor expressions");
  using T = value_type_t<X>;
  constexpr std::size_t R = rank_v<X>;
  if (parts.empty()) throw shape_error("samor::stack: no tensors given");
  const std::size_t a = normalize_axis(axis, R + 1, "samor::stack");
  const auto e0 = parts[0].extents();
  extents_t<R + 1> ext{};
  for (std::size_t i = 0, k = 0; i <= R; ++i) ext[i] = i == a ? static_cast<index_t>(parts.size()) : e0[k++];
  Tensor<T, dynamic_shape<R + 1>> out(ext);
  for (std::size_t p = 0; p < parts.size(); ++p) {
    if (parts[p].extents() != e0)
      throw shape_error("samor::stack: shapes " + shape_string(e0) + " and " + shape_string(parts[p].extents()) +
                        " differ");
    select(out, static_cast<index_t>(a), static_cast<index_t>(p)) = parts[p];
  }
  return out;
}

}  // namespace samor
