// SPDX-License-Identifier: MIT
#pragma once
// The expression vocabulary: the CRTP base Expr<D> of everything element-wise
// (tensors, views, lazy nodes), the evaluator protocol the assignment layer
// drives, and how operands are held.
//
// An evaluator mirrors its expression for one destination of rank R. Leaves hold a
// base pointer and one stride per destination axis (0 where they broadcast). The
// assignment layer may rewrite those strides (dropping and merging axes), then walks
// the destination line by line: seek() to the start of a line, then scalar(k) or
// packet(k) along it.

#include <array>
#include <cstddef>
#include <type_traits>
#include <utility>

#include <samor/core/shape.hpp>
#include <samor/core/simd.hpp>

namespace samor {

/// Tag base of every element-wise expression.
struct ExprTag {};

/// Tag base of computations that write into a destination but are not element-wise
/// (matmul). A computation has extents() and apply_to(dst_view, op).
struct ComputationTag {};

template <class T, class S>
class Tensor;

/// CRTP base of element-wise expressions. `auto x = a + b;` is a lazy expression that
/// refers to a and b; `.eval()` (or assigning to a Tensor) computes it.
template <class D>
struct Expr : ExprTag {
  const D& derived() const noexcept { return static_cast<const D&>(*this); }
  /// Computes the expression into a new contiguous Tensor. Defined in tensor.hpp.
  auto eval() const;
};

template <class E>
concept expression = std::is_base_of_v<ExprTag, std::remove_cvref_t<E>>;

template <class E>
concept computation = std::is_base_of_v<ComputationTag, std::remove_cvref_t<E>>;

template <class T>
concept arithmetic = std::is_arithmetic_v<std::remove_cvref_t<T>>;

/// Element type of an expression.
template <class E>
using value_type_t = typename std::remove_cvref_t<E>::value_type;

/// Static shape of an expression.
template <class E>
using shape_type_t = typename std::remove_cvref_t<E>::shape_type;

template <class E>
inline constexpr std::size_t rank_v = shape_type_t<E>::rank;

namespace detail {

template <class X>
inline constexpr bool is_owning_tensor_v = false;
template <class T, class S>
inline constexpr bool is_owning_tensor_v<Tensor<T, S>> = true;

// Operand storage in expression nodes: an lvalue Tensor by const reference (no copy),
// everything else (views, nodes, temporaries) by value, so `f() + a` owns f()'s result.
template <class A>
using stored_t = std::conditional_t<std::is_lvalue_reference_v<A> &&
                                        is_owning_tensor_v<std::remove_cvref_t<A>>,
                                    const std::remove_cvref_t<A>&, std::remove_cvref_t<A>>;

/// Evaluator of a strided leaf (tensor or view) for a rank-R destination.
template <class T, std::size_t R>
struct LeafEval {
  using value_type = T;
  static constexpr bool simd_ok = simd::vectorizable_v<T>;

  const T* base = nullptr;
  const T* cur = nullptr;
  extents_t<R> stride{};  // per destination axis, 0 where broadcast
  index_t inner = 0;

  // Builds strides for a leaf of rank RL with extents ext/strides st against destination dst.
  template <std::size_t RL>
  LeafEval(const T* data, const extents_t<RL>& ext, const extents_t<RL>& st, const extents_t<R>& dst)
      : base(data), cur(data) {
    static_assert(RL <= R, "samor: an operand has a higher rank than the destination");
    for (std::size_t i = 0; i < R; ++i) {
      if (i < R - RL) {
        stride[i] = 0;
      } else {
        const std::size_t j = i - (R - RL);
        stride[i] = (ext[j] == 1 && dst[i] != 1) ? 0 : st[j];
      }
    }
  }

  template <class F>
  void visit_strides(F&& f) {
    f(stride);
  }
  template <class F>
  void visit_leaves(F&& f) const {
    f(static_cast<const void*>(base), stride, sizeof(T));
  }
  void set_inner(std::size_t nd) { inner = stride[nd - 1]; }
  bool unit_inner() const { return inner == 0 || inner == 1; }
  void seek(const extents_t<R>& idx, std::size_t nd) {
    const T* p = base;
    for (std::size_t d = 0; d + 1 < nd; ++d) p += idx[d] * stride[d];
    cur = p;
  }
  T scalar(index_t k) const { return cur[k * inner]; }
  simd::batch<T> packet(index_t k) const requires simd::vectorizable_v<T> {
    return inner ? simd::load(cur + k) : simd::splat(*cur);
  }
  // Lines where no leaf broadcasts take packet_unit: plain loads, no per-packet test.
  bool all_unit() const { return inner == 1; }
  simd::batch<T> packet_unit(index_t k) const requires simd::vectorizable_v<T> { return simd::load(cur + k); }
};

/// Evaluator of a scalar broadcast to every element.
template <class T, std::size_t R>
struct ScalarEval {
  using value_type = T;
  static constexpr bool simd_ok = simd::vectorizable_v<T>;
  T value;
  template <class F>
  void visit_strides(F&&) {}
  template <class F>
  void visit_leaves(F&&) const {}
  void set_inner(std::size_t) {}
  bool unit_inner() const { return true; }
  void seek(const extents_t<R>&, std::size_t) {}
  T scalar(index_t) const { return value; }
  simd::batch<T> packet(index_t) const requires simd::vectorizable_v<T> { return simd::splat(value); }
  bool all_unit() const { return true; }
  simd::batch<T> packet_unit(index_t) const requires simd::vectorizable_v<T> { return simd::splat(value); }
};

}  // namespace detail

/// A scalar operand of rank 0 (`a * 2.0f`).
template <class T>
class ScalarExpr : public Expr<ScalarExpr<T>> {
 public:
  using value_type = T;
  using shape_type = Shape<>;
  explicit ScalarExpr(T v) : value_(v) {}
  extents_t<0> extents() const noexcept { return {}; }
  template <std::size_t R>
  detail::ScalarEval<T, R> evaluator(const extents_t<R>&) const {
    return {value_};
  }

 private:
  T value_;
};

}  // namespace samor
