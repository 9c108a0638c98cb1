// SPDX-License-Identifier: MIT
#pragma once
// Lazy element-wise nodes: UnaryExpr<F, A> and BinaryExpr<F, A, B> differ only by
// their functor (functors.hpp). Binary operands broadcast under NumPy rules; a
// scalar operand becomes a rank-0 ScalarExpr. Nothing is computed until the
// expression is assigned or .eval()'d.

#include <string>
#include <type_traits>
#include <utility>

#include <samor/core/expr.hpp>
#include <samor/core/functors.hpp>
#include <samor/core/tensor.hpp>

namespace samor {

namespace detail {

template <class F, class CE>
struct UnaryEval {
  using value_type = decltype(std::declval<const F&>()(std::declval<typename CE::value_type>()));
  static constexpr bool simd_ok = F::has_packet && CE::simd_ok && simd::vectorizable_v<value_type> &&
                                  std::is_same_v<value_type, typename CE::value_type>;
  F f;
  CE c;
  template <class V>
  void visit_strides(V&& v) {
    c.visit_strides(v);
  }
  template <class V>
  void visit_leaves(V&& v) const {
    c.visit_leaves(v);
  }
  void set_inner(std::size_t nd) { c.set_inner(nd); }
  bool unit_inner() const { return c.unit_inner(); }
  template <std::size_t R>
  void seek(const extents_t<R>& idx, std::size_t nd) {
    c.seek(idx, nd);
  }
  value_type scalar(index_t k) const { return f(c.scalar(k)); }
  auto packet(index_t k) const
    requires simd_ok
  {
    return f.packet(c.packet(k));
  }
  bool all_unit() const { return c.all_unit(); }
  auto packet_unit(index_t k) const
    requires simd_ok
  {
    return f.packet(c.packet_unit(k));
  }
};

template <class F, class LE, class RE>
struct BinaryEval {
  using value_type = typename LE::value_type;
  static constexpr bool simd_ok = F::has_packet && LE::simd_ok && RE::simd_ok;
  F f;
  LE l;
  RE r;
  template <class V>
  void visit_strides(V&& v) {
    l.visit_strides(v);
    r.visit_strides(v);
  }
  template <class V>
  void visit_leaves(V&& v) const {
    l.visit_leaves(v);
    r.visit_leaves(v);
  }
  void set_inner(std::size_t nd) {
    l.set_inner(nd);
    r.set_inner(nd);
  }
  bool unit_inner() const { return l.unit_inner() && r.unit_inner(); }
  template <std::size_t R>
  void seek(const extents_t<R>& idx, std::size_t nd) {
    l.seek(idx, nd);
    r.seek(idx, nd);
  }
  value_type scalar(index_t k) const { return f(l.scalar(k), r.scalar(k)); }
  auto packet(index_t k) const
    requires simd_ok
  {
    return f.packet(l.packet(k), r.packet(k));
  }
  bool all_unit() const { return l.all_unit() && r.all_unit(); }
  auto packet_unit(index_t k) const
    requires simd_ok
  {
    return f.packet(l.packet_unit(k), r.packet_unit(k));
  }
};

}  // namespace detail

/// f(a) element by element.
template <class F, class A>
class UnaryExpr : public Expr<UnaryExpr<F, A>> {
  using AD = std::remove_cvref_t<A>;

 public:
  using value_type = decltype(std::declval<const F&>()(std::declval<value_type_t<AD>>()));
  using shape_type = shape_type_t<AD>;
  static constexpr std::size_t rank = shape_type::rank;

  UnaryExpr(F f, A a) : f_(f), a_(std::forward<A>(a)) {}
  extents_t<rank> extents() const { return a_.extents(); }
  template <std::size_t R>
  auto evaluator(const extents_t<R>& dst) const {
    using CE = decltype(a_.template evaluator<R>(dst));
    return detail::UnaryEval<F, CE>{f_, a_.template evaluator<R>(dst)};
  }

 private:
  F f_;
  A a_;  // a const reference for lvalue tensors, a value otherwise
};

/// f(a, b) element by element, with NumPy broadcasting.
template <class F, class A, class B>
class BinaryExpr : public Expr<BinaryExpr<F, A, B>> {
  using AD = std::remove_cvref_t<A>;
  using BD = std::remove_cvref_t<B>;
  static_assert(std::is_same_v<value_type_t<AD>, value_type_t<BD>>,
                "samor: the operands have different element types; convert one with samor::cast<T>(x)");

 public:
  using value_type = value_type_t<AD>;
  using shape_type = broadcast_shape_t<shape_type_t<AD>, shape_type_t<BD>>;
  static constexpr std::size_t rank = shape_type::rank;

  BinaryExpr(F f, A a, B b)
      : f_(f), a_(std::forward<A>(a)), b_(std::forward<B>(b)),
        ext_(broadcast_extents(a_.extents(), b_.extents(), "samor: element-wise operation")) {}
  extents_t<rank> extents() const { return ext_; }
  template <std::size_t R>
  auto evaluator(const extents_t<R>& dst) const {
    using LE = decltype(a_.template evaluator<R>(dst));
    using RE = decltype(b_.template evaluator<R>(dst));
    return detail::BinaryEval<F, LE, RE>{f_, a_.template evaluator<R>(dst), b_.template evaluator<R>(dst)};
  }

 private:
  F f_;
  A a_;
  B b_;
  extents_t<rank> ext_;
};

namespace detail {

template <class F, class A>
auto make_unary(A&& a) {
  return UnaryExpr<F, stored_t<A>>(F{}, std::forward<A>(a));
}
template <class F, class A, class B>
auto make_binary(A&& a, B&& b) {
  if constexpr (arithmetic<A>) {
    using T = value_type_t<B>;
    return BinaryExpr<F, ScalarExpr<T>, stored_t<B>>(F{}, ScalarExpr<T>(static_cast<T>(a)),
                                                     std::forward<B>(b));
  } else if constexpr (arithmetic<B>) {
    using T = value_type_t<A>;
    return BinaryExpr<F, stored_t<A>, ScalarExpr<T>>(F{}, std::forward<A>(a),
                                                     ScalarExpr<T>(static_cast<T>(b)));
  } else {
    return BinaryExpr<F, stored_t<A>, stored_t<B>>(F{}, std::forward<A>(a), std::forward<B>(b));
  }
}

}  // namespace detail

/// Operands of binary functions: two expressions, or an expression and a scalar.
template <class A, class B>
concept binary_operands = (expression<A> && expression<B>) || (expression<A> && arithmetic<B>) ||
                          (arithmetic<A> && expression<B>);

#define SAMOR_BINARY_OPERATOR(OP, F)                    \
  template <class A, class B>                           \
    requires binary_operands<A, B>                      \
  auto operator OP(A&& a, B&& b) {                      \
    return detail::make_binary<ops::F>(std::forward<A>(a), std::forward<B>(b)); \
  }
SAMOR_BINARY_OPERATOR(+, Add)
SAMOR_BINARY_OPERATOR(-, Sub)
SAMOR_BINARY_OPERATOR(*, Mul)
SAMOR_BINARY_OPERATOR(/, Div)
#undef SAMOR_BINARY_OPERATOR

#define SAMOR_BINARY_FUNCTION(NAME, F)                  \
  template <class A, class B>                           \
    requires binary_operands<A, B>                      \
  auto NAME(A&& a, B&& b) {                             \
    return detail::make_binary<ops::F>(std::forward<A>(a), std::forward<B>(b)); \
  }
/// Element-wise minimum and maximum (the reductions are min/max along an axis).
SAMOR_BINARY_FUNCTION(minimum, Minimum)
SAMOR_BINARY_FUNCTION(maximum, Maximum)
SAMOR_BINARY_FUNCTION(pow, Pow)
#undef SAMOR_BINARY_FUNCTION

template <expression A>
auto operator-(A&& a) {
  return detail::make_unary<ops::Neg>(std::forward<A>(a));
}

#define SAMOR_UNARY_FUNCTION(NAME, F)                         \
  template <expression A>                                     \
  auto NAME(A&& a) {                                          \
    return detail::make_unary<ops::F>(std::forward<A>(a));    \
  }
SAMOR_UNARY_FUNCTION(abs, Abs)
SAMOR_UNARY_FUNCTION(exp, Exp)
SAMOR_UNARY_FUNCTION(log, Log)
SAMOR_UNARY_FUNCTION(sqrt, Sqrt)
SAMOR_UNARY_FUNCTION(rsqrt, Rsqrt)
SAMOR_UNARY_FUNCTION(square, Square)
SAMOR_UNARY_FUNCTION(reciprocal, Reciprocal)
SAMOR_UNARY_FUNCTION(tanh, Tanh)
SAMOR_UNARY_FUNCTION(sin, Sin)
SAMOR_UNARY_FUNCTION(cos, Cos)
SAMOR_UNARY_FUNCTION(sigmoid, Sigmoid)
SAMOR_UNARY_FUNCTION(relu, Relu)
SAMOR_UNARY_FUNCTION(gelu, Gelu)
SAMOR_UNARY_FUNCTION(gelu_tanh, GeluTanh)
/// Derivatives of gelu, gelu_tanh and relu (used by backward rules).
SAMOR_UNARY_FUNCTION(gelu_derivative, GeluGrad)
SAMOR_UNARY_FUNCTION(gelu_tanh_derivative, GeluTanhGrad)
SAMOR_UNARY_FUNCTION(step, Step)
#undef SAMOR_UNARY_FUNCTION

/// Element-wise conversion to U.
template <class U, expression A>
auto cast(A&& a) {
  return UnaryExpr<ops::Cast<U>, detail::stored_t<A>>(ops::Cast<U>{}, std::forward<A>(a));
}

}  // namespace samor
