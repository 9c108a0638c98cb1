// SPDX-License-Identifier: MIT
#pragma once
// Shape<E...>: a static rank with each extent either a compile-time constant or
// samor::dynamic. Also the runtime helpers every tensor uses: extents arrays,
// their printing, contiguous strides and the NumPy broadcasting rule.

#include <array>
#include <cstddef>
#include <string>
#include <utility>

#include <samor/core/error.hpp>

namespace samor {

/// Signed index and extent type used everywhere (like Eigen::Index).
using index_t = std::ptrdiff_t;

/// Marks an extent known only at run time.
inline constexpr index_t dynamic = -1;

/// Runtime extents or strides of a rank-R tensor.
template <std::size_t R>
using extents_t = std::array<index_t, R>;

/// A tensor shape: rank sizeof...(E), extent i is E_i or samor::dynamic.
template <index_t... E>
struct Shape {
  static_assert(((E == dynamic || E >= 0) && ...),
                "samor::Shape: an extent must be >= 0 or samor::dynamic");
  static constexpr std::size_t rank = sizeof...(E);
  static constexpr extents_t<rank> static_extents{E...};
  /// True when every extent is a compile-time constant (the tensor stores no shape).
  static constexpr bool is_static = ((E != dynamic) && ...);
  /// Number of elements when static, samor::dynamic otherwise.
  static constexpr index_t static_size = is_static ? (index_t{1} * ... * (E < 0 ? 1 : E)) : dynamic;
};

template <class S>
inline constexpr bool is_shape_v = false;
template <index_t... E>
inline constexpr bool is_shape_v<Shape<E...>> = true;

namespace detail {
template <class Seq>
struct dynamic_shape_impl;
template <std::size_t... I>
struct dynamic_shape_impl<std::index_sequence<I...>> {
  using type = Shape<((void)I, dynamic)...>;
};

template <const auto& Arr, class Seq>
struct shape_from_array_impl;
template <const auto& Arr, std::size_t... I>
struct shape_from_array_impl<Arr, std::index_sequence<I...>> {
  using type = Shape<Arr[I]...>;
};
}  // namespace detail

/// Shape<dynamic, ..., dynamic> of rank R.
template <std::size_t R>
using dynamic_shape = typename detail::dynamic_shape_impl<std::make_index_sequence<R>>::type;

/// Turns a constexpr std::array of extents into a Shape.
template <const auto& Arr>
using shape_from_array =
    typename detail::shape_from_array_impl<Arr, std::make_index_sequence<Arr.size()>>::type;

/// "(2, 3, dynamic)" style text of a runtime extents array.
template <std::size_t R>
std::string shape_string(const extents_t<R>& e) {
  std::string s = "(";
  for (std::size_t i = 0; i < R; ++i) {
    if (i) s += ", ";
    s += e[i] == dynamic ? std::string("dynamic") : std::to_string(e[i]);
  }
  if (R == 1) s += ",";
  return s + ")";
}

/// Product of the extents.
template <std::size_t R>
constexpr index_t product(const extents_t<R>& e) noexcept {
  index_t n = 1;
  for (std::size_t i = 0; i < R; ++i) n *= e[i];
  return n;
}

/// Row-major (C order) strides of extents e, in elements.
template <std::size_t R>
constexpr extents_t<R> contiguous_strides(const extents_t<R>& e) noexcept {
  extents_t<R> s{};
  index_t acc = 1;
  for (std::size_t i = R; i-- > 0;) {
    s[i] = acc;
    acc *= e[i];
  }
  return s;
}

/// Throws shape_error unless e has the static extents of S.
template <class S>
void check_extents(const extents_t<S::rank>& e, const char* what) {
  for (std::size_t i = 0; i < S::rank; ++i) {
    if (e[i] < 0)
      throw shape_error(std::string(what) + ": negative extent in " + shape_string(e));
    if (S::static_extents[i] != dynamic && S::static_extents[i] != e[i])
      throw shape_error(std::string(what) + ": extents " + shape_string(e) +
                        " do not match the static shape " + shape_string(S::static_extents));
  }
}

/// Normalizes a possibly negative axis (-1 = last) and throws shape_error when out of range.
inline std::size_t normalize_axis(index_t axis, std::size_t rank, const char* what) {
  const index_t r = static_cast<index_t>(rank);
  const index_t a = axis < 0 ? axis + r : axis;
  if (a < 0 || a >= r)
    throw shape_error(std::string(what) + ": axis " + std::to_string(axis) +
                      " is out of range for rank " + std::to_string(rank));
  return static_cast<std::size_t>(a);
}

namespace detail {

// Combines two extents under NumPy broadcasting; static-only reasoning.
// Returns -2 when two static extents conflict.
constexpr index_t broadcast_extent(index_t a, index_t b) {
  if (a == 1) return b;
  if (b == 1) return a;
  if (a == dynamic) return b;
  if (b == dynamic) return a;
  return a == b ? a : -2;
}

template <class A, class B>
struct broadcast_shape_impl {
  static constexpr std::size_t rank = A::rank > B::rank ? A::rank : B::rank;
  static constexpr extents_t<rank> compute() {
    extents_t<rank> r{};
    for (std::size_t i = 0; i < rank; ++i) {
      const std::size_t pa = rank - A::rank, pb = rank - B::rank;
      const index_t a = i < pa ? 1 : A::static_extents[i - pa];
      const index_t b = i < pb ? 1 : B::static_extents[i - pb];
      r[i] = broadcast_extent(a, b);
    }
    return r;
  }
  static constexpr extents_t<rank> value = compute();
  static constexpr bool ok = [] {
    for (std::size_t i = 0; i < rank; ++i)
      if (value[i] == -2) return false;
    return true;
  }();
  static constexpr extents_t<rank> cleaned = [] {
    extents_t<rank> r = value;
    for (auto& x : r)
      if (x == -2) x = dynamic;
    return r;
  }();
};

}  // namespace detail

/// The static shape of broadcasting A against B (right-aligned, NumPy rules).
/// Mismatched static extents are a compile error.
template <class A, class B>
struct broadcast_shape {
  using impl = detail::broadcast_shape_impl<A, B>;
  static_assert(impl::ok, "samor: static shapes do not broadcast (each extent pair must be equal or 1)");
  using type = shape_from_array<impl::cleaned>;
};
template <class A, class B>
using broadcast_shape_t = typename broadcast_shape<A, B>::type;

namespace detail {
// Out of line and cold, so that the loop of broadcast_extents inlines into its callers.
template <std::size_t RA, std::size_t RB>
[[noreturn, gnu::noinline, gnu::cold]] void throw_not_broadcastable(const extents_t<RA>& a,
                                                                    const extents_t<RB>& b,
                                                                    const char* what) {
  throw shape_error(std::string(what) + ": shapes " + shape_string(a) + " and " + shape_string(b) +
                    " do not broadcast");
}
}  // namespace detail

/// Runtime NumPy broadcast of two extents arrays; throws shape_error naming both.
template <std::size_t RA, std::size_t RB>
auto broadcast_extents(const extents_t<RA>& a, const extents_t<RB>& b, const char* what) {
  constexpr std::size_t R = RA > RB ? RA : RB;
  extents_t<R> r{};
  for (std::size_t i = 0; i < R; ++i) {
    const std::size_t pa = R - RA, pb = R - RB;
    const index_t x = i < pa ? 1 : a[i - pa];
    const index_t y = i < pb ? 1 : b[i - pb];
    if (x != y && x != 1 && y != 1) detail::throw_not_broadcastable(a, b, what);
    r[i] = x == 1 ? y : x;
  }
  return r;
}

/// True when `from` broadcasts to `to` (right-aligned; each extent equal or 1).
template <std::size_t RF, std::size_t RT>
constexpr bool broadcasts_to(const extents_t<RF>& from, const extents_t<RT>& to) noexcept {
  if (RF > RT) return false;
  for (std::size_t i = 0; i < RF; ++i) {
    const index_t f = from[i], t = to[i + (RT - RF)];
    if (f != t && f != 1) return false;
  }
  return true;
}

}  // namespace samor
