// SPDX-License-Identifier: MIT
#pragma once
// Views without copies: transpose, permute, slice, select, reshape, unsqueeze,
// squeeze, broadcast_to, flatten. Each returns a TensorView over the same memory
// (const elements when the source is a const tensor). A view does not keep its
// source alive.

#include <algorithm>
#include <string>
#include <type_traits>

#include <samor/core/tensor.hpp>

namespace samor {

namespace detail {

template <class X>
struct view_elem;
template <class T, class S>
struct view_elem<Tensor<T, S>> {
  using type = T;
};
template <class T, class S>
struct view_elem<const Tensor<T, S>> {
  using type = const T;
};
template <class T, class S>
struct view_elem<TensorView<T, S>> {
  using type = T;
};
template <class T, class S>
struct view_elem<const TensorView<T, S>> {
  using type = T;
};
// Element type (const-qualified where needed) of views of X.
template <class X>
using view_elem_t = typename view_elem<std::remove_reference_t<X>>::type;

template <std::size_t R, std::size_t... I>
constexpr bool is_permutation(const std::array<std::size_t, R>& p) {
  std::array<bool, R> seen{};
  for (auto a : p) {
    if (a >= R || seen[a]) return false;
    seen[a] = true;
  }
  return true;
}

template <class S, std::size_t... P>
struct permuted_shape {
  static constexpr extents_t<S::rank> value{S::static_extents[P]...};
  using type = shape_from_array<value>;
};

}  // namespace detail

/// A view of the whole of x.
template <strided_tensor X>
auto make_view(X&& x) {
  using T = detail::view_elem_t<X>;
  return TensorView<T, shape_type_t<X>>(x.data(), x.extents(), x.strides());
}

/// Swaps the last two axes (rank >= 2); static extents follow.
template <strided_tensor X>
auto transpose(X&& x) {
  using S = shape_type_t<X>;
  constexpr std::size_t R = S::rank;
  static_assert(R >= 2, "samor::transpose: needs rank >= 2 (use permute for other axes)");
  using T = detail::view_elem_t<X>;
  constexpr auto swapped = [] {
    auto e = S::static_extents;
    std::swap(e[R - 1], e[R - 2]);
    return e;
  }();
  static constexpr extents_t<R> se = swapped;
  auto e = x.extents();
  auto s = x.strides();
  std::swap(e[R - 1], e[R - 2]);
  std::swap(s[R - 1], s[R - 2]);
  return TensorView<T, shape_from_array<se>>(x.data(), e, s);
}

/// Swaps axes a and b (negative axes count from the end).
template <strided_tensor X>
auto transpose(X&& x, index_t a, index_t b) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t i = normalize_axis(a, R, "samor::transpose"), j = normalize_axis(b, R, "samor::transpose");
  auto e = x.extents();
  auto s = x.strides();
  std::swap(e[i], e[j]);
  std::swap(s[i], s[j]);
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R>>(x.data(), e, s);
}

/// Reorders axes: result axis k is source axis P_k. Static extents follow.
template <std::size_t... P, strided_tensor X>
  requires(sizeof...(P) > 0)
auto permute(X&& x) {
  using S = shape_type_t<X>;
  constexpr std::size_t R = S::rank;
  static_assert(sizeof...(P) == R, "samor::permute: give one axis per dimension");
  static_assert(detail::is_permutation<R>(std::array<std::size_t, R>{P...}),
                "samor::permute: the axes must be a permutation of 0..rank-1");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  return TensorView<detail::view_elem_t<X>, typename detail::permuted_shape<S, P...>::type>(
      x.data(), extents_t<R>{e0[P]...}, extents_t<R>{s0[P]...});
}

/// Reorders axes at run time: result axis k is source axis axes[k].
// The rank is spelled through shape_type rather than rank_v so that a non-tensor argument (an
// autograd Var) is a substitution failure in the signature, not a hard error (clang).
template <strided_tensor X>
auto permute(X&& x, const extents_t<std::remove_cvref_t<X>::shape_type::rank>& axes) {
  constexpr std::size_t R = rank_v<X>;
  std::array<std::size_t, R> p{};
  for (std::size_t k = 0; k < R; ++k) p[k] = normalize_axis(axes[k], R, "samor::permute");
  if (!detail::is_permutation<R>(p))
    throw shape_error("samor::permute: " + shape_string(axes) + " is not a permutation of the axes");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  extents_t<R> e{}, s{};
  for (std::size_t k = 0; k < R; ++k) {
    e[k] = e0[p[k]];
    s[k] = s0[p[k]];
  }
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R>>(x.data(), e, s);
}

/// Elements begin, begin+step, ... < end along axis (0 <= begin <= end <= extent, step >= 1).
template <strided_tensor X>
auto slice(X&& x, index_t axis, index_t begin, index_t end, index_t step = 1) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t a = normalize_axis(axis, R, "samor::slice");
  auto e = x.extents();
  auto s = x.strides();
  if (step < 1 || begin < 0 || end < begin || end > e[a])
    throw shape_error("samor::slice: range [" + std::to_string(begin) + ", " + std::to_string(end) +
                      ") step " + std::to_string(step) + " is invalid for axis " + std::to_string(a) +
                      " of shape " + shape_string(e));
  auto* p = x.data() + (e[a] > 0 ? begin * s[a] : 0);
  e[a] = (end - begin + step - 1) / step;
  s[a] *= step;
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R>>(p, e, s);
}

/// The sub-tensor at `index` along axis; rank drops by one.
template <strided_tensor X>
auto select(X&& x, index_t axis, index_t index) {
  constexpr std::size_t R = rank_v<X>;
  static_assert(R >= 1, "samor::select: needs rank >= 1");
  const std::size_t a = normalize_axis(axis, R, "samor::select");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  if (index < 0 || index >= e0[a])
    throw shape_error("samor::select: index " + std::to_string(index) + " is out of range for axis " +
                      std::to_string(a) + " of shape " + shape_string(e0));
  extents_t<R - 1> e{}, s{};
  for (std::size_t i = 0, k = 0; i < R; ++i)
    if (i != a) {
      e[k] = e0[i];
      s[k++] = s0[i];
    }
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R - 1>>(x.data() + index * s0[a], e, s);
}

/// New extents over the same elements; needs contiguous data. One extent may be -1
/// (inferred).
template <strided_tensor X, std::size_t R2>
auto reshape(X&& x, extents_t<R2> ext) {
  const index_t n = x.size();
  index_t known = 1;
  int infer = -1;
  for (std::size_t i = 0; i < R2; ++i) {
    if (ext[i] == -1 && infer < 0) {
      infer = static_cast<int>(i);
    } else if (ext[i] < 0) {
      throw shape_error("samor::reshape: invalid target " + shape_string(ext));
    } else {
      known *= ext[i];
    }
  }
  if (infer >= 0) {
    if (known == 0 || n % known != 0)
      throw shape_error("samor::reshape: cannot infer an extent of " + shape_string(ext) +
                        " for shape " + shape_string(x.extents()));
    ext[static_cast<std::size_t>(infer)] = n / known;
  }
  if (product(ext) != n)
    throw shape_error("samor::reshape: cannot view shape " + shape_string(x.extents()) + " as " +
                      shape_string(ext) + " (element counts differ)");
  if (!x.is_contiguous())
    throw shape_error("samor::reshape: shape " + shape_string(x.extents()) +
                      " is not contiguous; call .eval() first");
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R2>>(x.data(), ext);
}
/// Overload so that `reshape(x, {2, 3})` deduces the rank.
template <strided_tensor X, std::size_t R2>
auto reshape(X&& x, const index_t (&ext)[R2]) {
  extents_t<R2> e{};
  std::copy(ext, ext + R2, e.begin());
  return reshape(std::forward<X>(x), e);
}
/// Reshape to a static shape.
template <class S2, strided_tensor X>
  requires is_shape_v<S2>
auto reshape(X&& x) {
  static_assert(S2::is_static, "samor::reshape<S>: S must be fully static");
  if constexpr (shape_type_t<X>::is_static)
    static_assert(shape_type_t<X>::static_size == S2::static_size,
                  "samor::reshape<S>: the element counts differ");
  const auto v = reshape(std::forward<X>(x), S2::static_extents);
  return TensorView<detail::view_elem_t<X>, S2>(v.data(), S2::static_extents);
}

/// Inserts an axis of extent 1 at position axis (0..rank).
template <strided_tensor X>
auto unsqueeze(X&& x, index_t axis) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t a = normalize_axis(axis, R + 1, "samor::unsqueeze");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  extents_t<R + 1> e{}, s{};
  for (std::size_t i = 0, k = 0; i <= R; ++i) {
    if (i == a) {
      e[i] = 1;
      s[i] = (k < R) ? s0[k] * e0[k] : 1;
    } else {
      e[i] = e0[k];
      s[i] = s0[k++];
    }
  }
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R + 1>>(x.data(), e, s);
}

/// Removes an axis of extent 1.
template <strided_tensor X>
auto squeeze(X&& x, index_t axis) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t a = normalize_axis(axis, R, "samor::squeeze");
  if (x.extents()[a] != 1)
    throw shape_error("samor::squeeze: axis " + std::to_string(a) + " of shape " +
                      shape_string(x.extents()) + " is not of extent 1");
  return select(std::forward<X>(x), static_cast<index_t>(a), 0);
}

/// Repeats x along new leading axes and along its unit axes (NumPy rules) without
/// copying: those axes get stride 0. The view is read-only.
template <strided_tensor X, std::size_t R2>
auto broadcast_to(X&& x, const extents_t<R2>& ext) {
  constexpr std::size_t R = rank_v<X>;
  static_assert(R2 >= R, "samor::broadcast_to: the target rank must be at least the source rank");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  if (!broadcasts_to(e0, ext))
    throw shape_error("samor::broadcast_to: shape " + shape_string(e0) + " does not broadcast to " +
                      shape_string(ext));
  extents_t<R2> s{};
  for (std::size_t i = 0; i < R2; ++i) {
    if (i < R2 - R) {
      s[i] = 0;
    } else {
      const std::size_t j = i - (R2 - R);
      s[i] = e0[j] == ext[i] ? s0[j] : 0;
    }
  }
  using T = std::add_const_t<detail::view_elem_t<X>>;
  return TensorView<T, dynamic_shape<R2>>(x.data(), ext, s);
}
template <strided_tensor X, std::size_t R2>
auto broadcast_to(X&& x, const index_t (&ext)[R2]) {
  extents_t<R2> e{};
  std::copy(ext, ext + R2, e.begin());
  return broadcast_to(std::forward<X>(x), e);
}

/// Splits axis (extent n) into two axes (n / inner, inner); works on any strides.
template <strided_tensor X>
auto split_axis(X&& x, index_t axis, index_t inner) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t a = normalize_axis(axis, R, "samor::split_axis");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  if (inner < 1 || e0[a] % inner)
    throw shape_error("samor::split_axis: extent " + std::to_string(e0[a]) + " of axis " + std::to_string(a) +
                      " of shape " + shape_string(e0) + " is not a multiple of " + std::to_string(inner));
  extents_t<R + 1> e{}, s{};
  for (std::size_t i = 0, k = 0; i < R; ++i) {
    if (i == a) {
      e[k] = e0[i] / inner;
      s[k++] = s0[i] * inner;
      e[k] = inner;
      s[k++] = s0[i];
    } else {
      e[k] = e0[i];
      s[k++] = s0[i];
    }
  }
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R + 1>>(x.data(), e, s);
}

/// All elements as rank 1 (contiguous data only).
template <strided_tensor X>
auto flatten(X&& x) {
  return reshape(std::forward<X>(x), extents_t<1>{x.size()});
}

namespace detail {
struct ViewOps {
  template <class X, class... A>
  static auto transpose(X& x, A&&... a) {
    return samor::transpose(x, std::forward<A>(a)...);
  }
  template <class X>
  static auto permute(X& x, const extents_t<rank_v<X>>& axes) {
    return samor::permute(x, axes);
  }
  template <class X, std::size_t N>
  static auto permute(X& x, const index_t (&axes)[N]) {
    static_assert(N == rank_v<X>, "samor::permute: give one axis per dimension");
    extents_t<N> a{};
    std::copy(axes, axes + N, a.begin());
    return samor::permute(x, a);
  }
  template <class X, class... A>
  static auto slice(X& x, A&&... a) {
    return samor::slice(x, std::forward<A>(a)...);
  }
  template <class X, class... A>
  static auto select(X& x, A&&... a) {
    return samor::select(x, std::forward<A>(a)...);
  }
  template <class X, class A>
  static auto reshape(X& x, A&& ext) {
    return samor::reshape(x, std::forward<A>(ext));
  }
  template <class X, class... A>
  static auto unsqueeze(X& x, A&&... a) {
    return samor::unsqueeze(x, std::forward<A>(a)...);
  }
  template <class X, class... A>
  static auto squeeze(X& x, A&&... a) {
    return samor::squeeze(x, std::forward<A>(a)...);
  }
  template <class X, class A>
  static auto broadcast_to(X& x, A&& ext) {
    return samor::broadcast_to(x, std::forward<A>(ext));
  }
  template <class X>
  static auto split_axis(X& x, index_t axis, index_t inner) {
    return samor::split_axis(x, axis, inner);
  }
  template <class X>
  static auto flatten(X& x) {
    return samor::flatten(x);
  }
};
}  // namespace detail

}  // namespace samor
