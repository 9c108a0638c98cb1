// SPDX-License-Identifier: MIT
#pragma once
// Tensor<T, Shape<...>>: owning, contiguous (row-major), 64-byte aligned.
// TensorView<T, Shape<...>>: non-owning and strided; a map over user memory or a
// view (slice, permute, broadcast ...) of another tensor. T may be const.
// Both are element-wise expressions and share the accessors of StridedBase.

#include <algorithm>
#include <initializer_list>
#include <string>
#include <type_traits>
#include <utility>

#include <samor/core/assign.hpp>
#include <samor/core/expr.hpp>
#include <samor/core/functors.hpp>
#include <samor/core/shape.hpp>
#include <samor/core/storage.hpp>

namespace samor {

template <class T, class S>
class TensorView;

namespace detail {

// Holds the extents of a tensor; empty when the shape is fully static.
template <class S, bool Static = S::is_static>
struct ExtentsHolder {
  static constexpr extents_t<S::rank> get() noexcept { return S::static_extents; }
  void set(const extents_t<S::rank>&) noexcept {}
};
template <class S>
struct ExtentsHolder<S, false> {
  extents_t<S::rank> value = [] {
    extents_t<S::rank> e = S::static_extents;
    for (auto& x : e)
      if (x == dynamic) x = 0;
    return e;
  }();
  extents_t<S::rank> get() const noexcept { return value; }
  void set(const extents_t<S::rank>& e) noexcept { value = e; }
};

template <class X>
inline constexpr bool is_tensor_view_v = false;
template <class T, class S>
inline constexpr bool is_tensor_view_v<TensorView<T, S>> = true;

}  // namespace detail

/// Tensors and views: anything with data(), extents() and strides().
template <class X>
concept strided_tensor = detail::is_owning_tensor_v<std::remove_cvref_t<X>> ||
                         detail::is_tensor_view_v<std::remove_cvref_t<X>>;

namespace detail {
// The view-making members forward here; defined in views.hpp (included at the end
// of this header) so that the free functions can see Tensor and TensorView.
struct ViewOps;
template <class D>
struct deferred {
  using type = ViewOps;
};
}  // namespace detail

// Three overloads per view member: on lvalues, const lvalues, and rvalues (refused
// for owning tensors, whose views would dangle).
#define SAMOR_VIEW_MEMBER(NAME)                                                            \
  template <class... A>                                                                    \
  auto NAME(A&&... a)& {                                                                   \
    return detail::deferred<D>::type::NAME(self(), std::forward<A>(a)...);                 \
  }                                                                                        \
  template <class... A>                                                                    \
  auto NAME(A&&... a) const& {                                                             \
    return detail::deferred<D>::type::NAME(self(), std::forward<A>(a)...);                 \
  }                                                                                        \
  template <class... A>                                                                    \
  auto NAME(A&&... a)&& {                                                                  \
    static_assert(!detail::is_owning_tensor_v<D>,                                          \
                  "samor: a view of a temporary tensor would dangle; name the tensor first"); \
    return detail::deferred<D>::type::NAME(self(), std::forward<A>(a)...);                 \
  }

// The braced-extents forms: `t.reshape({2, 3})`.
#define SAMOR_VIEW_MEMBER_BRACED(NAME)                                                     \
  template <std::size_t N>                                                                 \
  auto NAME(const index_t(&e)[N])& {                                                       \
    return detail::deferred<D>::type::NAME(self(), e);                                     \
  }                                                                                        \
  template <std::size_t N>                                                                 \
  auto NAME(const index_t(&e)[N]) const& {                                                 \
    return detail::deferred<D>::type::NAME(self(), e);                                     \
  }                                                                                        \
  template <std::size_t N>                                                                 \
  auto NAME(const index_t(&e)[N])&& {                                                      \
    static_assert(!detail::is_owning_tensor_v<D>,                                          \
                  "samor: a view of a temporary tensor would dangle; name the tensor first"); \
    return detail::deferred<D>::type::NAME(self(), e);                                     \
  }

/// What Tensor and TensorView share: extents, checked element access, the leaf
/// evaluator and the view-making members (defined in views.hpp).
template <class D, class T, class S>
class StridedBase {
 public:
  using value_type = std::remove_const_t<T>;
  using shape_type = S;
  static constexpr std::size_t rank = S::rank;

  index_t extent(index_t axis) const {
    return self().extents()[normalize_axis(axis, rank, "samor::extent")];
  }
  /// Number of elements.
  index_t size() const noexcept { return product(self().extents()); }
  bool empty() const noexcept { return size() == 0; }
  /// True when the elements are laid out row-major without gaps.
  bool is_contiguous() const noexcept {
    const auto e = self().extents();
    const auto s = self().strides();
    index_t expect = 1;
    for (std::size_t i = rank; i-- > 0;) {
      if (e[i] != 1 && s[i] != expect) return false;
      expect *= e[i];
    }
    return true;
  }

  /// Element access, bounds-checked: out-of-range indices throw shape_error.
  template <std::integral... I>
  decltype(auto) operator()(I... idx) {
    static_assert(sizeof...(I) == rank, "samor: wrong number of indices for this tensor's rank");
    return self().data()[offset_of(extents_t<rank>{static_cast<index_t>(idx)...})];
  }
  template <std::integral... I>
  const value_type& operator()(I... idx) const {
    static_assert(sizeof...(I) == rank, "samor: wrong number of indices for this tensor's rank");
    return self().data()[offset_of(extents_t<rank>{static_cast<index_t>(idx)...})];
  }
  decltype(auto) at(const extents_t<rank>& idx) { return self().data()[offset_of(idx)]; }
  const value_type& at(const extents_t<rank>& idx) const { return self().data()[offset_of(idx)]; }

  /// Views (see views.hpp for the free functions and their rules): swap the last two
  /// axes or two given axes, reorder axes, a range along an axis, one index along an
  /// axis, new extents over contiguous data, a new unit axis, drop a unit axis,
  /// repeat along unit axes without copying, flatten to rank 1.
  SAMOR_VIEW_MEMBER(transpose)
  SAMOR_VIEW_MEMBER(permute)
  SAMOR_VIEW_MEMBER(slice)
  SAMOR_VIEW_MEMBER(select)
  SAMOR_VIEW_MEMBER(reshape)
  SAMOR_VIEW_MEMBER_BRACED(reshape)
  SAMOR_VIEW_MEMBER_BRACED(permute)
  SAMOR_VIEW_MEMBER_BRACED(broadcast_to)
  SAMOR_VIEW_MEMBER(unsqueeze)
  SAMOR_VIEW_MEMBER(squeeze)
  SAMOR_VIEW_MEMBER(broadcast_to)
  SAMOR_VIEW_MEMBER(flatten)
  SAMOR_VIEW_MEMBER(split_axis)

  template <std::size_t R>
  detail::LeafEval<value_type, R> evaluator(const extents_t<R>& dst) const {
    return detail::LeafEval<value_type, R>(self().data(), self().extents(), self().strides(), dst);
  }

 protected:
  index_t offset_of(const extents_t<rank>& idx) const {
    const auto e = self().extents();
    const auto s = self().strides();
    index_t off = 0;
    for (std::size_t i = 0; i < rank; ++i) {
      if (idx[i] < 0 || idx[i] >= e[i])
        throw shape_error("samor: index " + shape_string(idx) + " is out of range for shape " +
                          shape_string(e));
      off += idx[i] * s[i];
    }
    return off;
  }

  template <class Op, class E>
  void assign_expr(const E& e, Op op = {}) {
    static_assert(!std::is_const_v<T>, "samor: cannot assign through a view of const elements");
    if constexpr (arithmetic<E>) {
      assign_strided(self().data(), self().extents(), self().strides(),
                     ScalarExpr<value_type>(static_cast<value_type>(e)), op);
    } else if constexpr (computation<E>) {
      e.apply_to(self().data(), self().extents(), self().strides(), op);
    } else {
      static_assert(expression<E>, "samor: the right-hand side is not a tensor expression");
      assign_strided(self().data(), self().extents(), self().strides(), e, op);
    }
  }

 private:
  D& self() noexcept { return static_cast<D&>(*this); }
  const D& self() const noexcept { return static_cast<const D&>(*this); }
};

/// Right-hand sides accepted by assignment and compound assignment.
template <class E>
concept assignable_source = expression<E> || computation<E> || arithmetic<E>;

/// Owning, contiguous row-major tensor. A fully static shape stores no extents.
/// Copies are deep; `t = expr` takes the expression's extents (ranks must agree,
/// static extents must match); `t.assign(expr)`, `+=` ... broadcast into t's extents.
template <class T, class S>
class Tensor : public Expr<Tensor<T, S>>, public StridedBase<Tensor<T, S>, T, S> {
  static_assert(is_shape_v<S>, "samor::Tensor: the second argument must be a samor::Shape<...>");
  static_assert(std::is_arithmetic_v<T> && !std::is_const_v<T>,
                "samor::Tensor: the element type must be a non-const arithmetic type");
  using Base = StridedBase<Tensor<T, S>, T, S>;
  friend Base;

 public:
  using value_type = T;
  using shape_type = S;
  static constexpr std::size_t rank = S::rank;

  /// Static shape: allocated and zeroed. Dynamic extents start at 0.
  Tensor() { buf_.resize(product(ext_.get())); }
  /// Zero-filled tensor of the given extents (checked against the static ones).
  explicit Tensor(const extents_t<rank>& ext) { reset(ext); }
  /// Tensor whose elements the caller will all overwrite (no zero fill).
  Tensor(const extents_t<rank>& ext, uninitialized_t) {
    check_extents<S>(ext, "samor::Tensor");
    ext_.set(ext);
    buf_ = AlignedBuffer<T>(product(ext), uninitialized);
  }
  Tensor(const extents_t<rank>& ext, T value) : Tensor(ext) { std::fill_n(data(), this->size(), value); }
  /// Row-major values; their count must match the extents.
  Tensor(const extents_t<rank>& ext, std::initializer_list<T> values) : Tensor(ext) {
    if (static_cast<index_t>(values.size()) != this->size())
      throw shape_error("samor::Tensor: " + std::to_string(values.size()) +
                        " values given for shape " + shape_string(ext));
    std::copy(values.begin(), values.end(), data());
  }
  /// Evaluates an expression or a computation (matmul ...).
  template <class E>
    requires((expression<E> || computation<E>) && !std::is_same_v<std::remove_cvref_t<E>, Tensor>)
  Tensor(const E& e) {  // NOLINT: implicit, so that `Tensor t = a + b;` works
    static_assert(std::remove_cvref_t<E>::shape_type::rank == rank,
                  "samor::Tensor: the expression has a different rank");
    check_static_compatible<typename std::remove_cvref_t<E>::shape_type>();
    const auto ext = e.extents();
    check_extents<S>(ext, "samor::Tensor");
    ext_.set(ext);
    buf_ = AlignedBuffer<T>(product(ext), uninitialized);  // the assignment writes every element
    this->template assign_expr<ops::AssignOp>(e);
  }

  Tensor(const Tensor&) = default;
  Tensor(Tensor&& o) noexcept(!S::is_static) {
    if constexpr (S::is_static) {
      buf_ = o.buf_;  // a static tensor always owns its elements, also after a move
    } else {
      buf_ = std::move(o.buf_);
      ext_ = std::exchange(o.ext_, detail::ExtentsHolder<S>{});
    }
  }
  Tensor& operator=(const Tensor&) = default;
  Tensor& operator=(Tensor&& o) noexcept(!S::is_static) {
    if (this != &o) {
      if constexpr (S::is_static) {
        buf_ = o.buf_;
      } else {
        buf_ = std::move(o.buf_);
        ext_ = std::exchange(o.ext_, detail::ExtentsHolder<S>{});
      }
    }
    return *this;
  }

  /// Takes the extents of e (alias-safe: `a = a.transpose()` works).
  template <class E>
    requires((expression<E> || computation<E>) && !std::is_same_v<std::remove_cvref_t<E>, Tensor>)
  Tensor& operator=(const E& e) {
    static_assert(std::remove_cvref_t<E>::shape_type::rank == rank,
                  "samor::Tensor: the expression has a different rank; use assign() to broadcast");
    check_static_compatible<typename std::remove_cvref_t<E>::shape_type>();
    const auto ext = e.extents();
    if (ext == extents()) {
      this->template assign_expr<ops::AssignOp>(e);
    } else {
      Tensor tmp(e);
      *this = std::move(tmp);
    }
    return *this;
  }
  /// Sets every element to v.
  Tensor& operator=(T v) {
    std::fill_n(data(), this->size(), v);
    return *this;
  }
  /// Broadcasts e into the current extents.
  template <assignable_source E>
  Tensor& assign(const E& e) {
    this->template assign_expr<ops::AssignOp>(e);
    return *this;
  }
  template <assignable_source E>
  Tensor& operator+=(const E& e) {
    this->template assign_expr<ops::Add>(e);
    return *this;
  }
  template <assignable_source E>
  Tensor& operator-=(const E& e) {
    this->template assign_expr<ops::Sub>(e);
    return *this;
  }
  template <assignable_source E>
  Tensor& operator*=(const E& e) {
    this->template assign_expr<ops::Mul>(e);
    return *this;
  }
  template <assignable_source E>
  Tensor& operator/=(const E& e) {
    this->template assign_expr<ops::Div>(e);
    return *this;
  }

  /// New extents (checked against the static ones); the contents become zero
  /// unless the element count is unchanged, in which case they are kept.
  void resize(const extents_t<rank>& ext) { reset(ext); }
  Tensor& fill(T v) { return *this = v; }

  T* data() noexcept { return buf_.data(); }
  const T* data() const noexcept { return buf_.data(); }
  extents_t<rank> extents() const noexcept { return ext_.get(); }
  extents_t<rank> strides() const noexcept { return contiguous_strides(ext_.get()); }

  /// A mutable view of the whole tensor.
  TensorView<T, S> view() & { return TensorView<T, S>(data(), extents(), strides()); }
  TensorView<const T, S> view() const& { return TensorView<const T, S>(data(), extents(), strides()); }
  void view() && = delete;  // a view of a temporary would dangle

 private:
  template <class ES>
  static constexpr void check_static_compatible() {
    constexpr bool ok = [] {
      for (std::size_t i = 0; i < rank; ++i) {
        const index_t a = S::static_extents[i], b = ES::static_extents[i];
        if (a != dynamic && b != dynamic && a != b) return false;
      }
      return true;
    }();
    static_assert(ok, "samor::Tensor: static shapes differ");
  }

  void reset(const extents_t<rank>& ext) {
    check_extents<S>(ext, "samor::Tensor");
    ext_.set(ext);
    buf_.resize(product(ext));
  }

  [[no_unique_address]] detail::ExtentsHolder<S> ext_;
  AlignedBuffer<T> buf_;
};

/// Non-owning, strided tensor over memory someone else owns. Copying a view makes
/// another view of the same memory; assigning to a view writes elements (broadcasting).
template <class T, class S>
class TensorView : public Expr<TensorView<T, S>>, public StridedBase<TensorView<T, S>, T, S> {
  static_assert(is_shape_v<S>, "samor::TensorView: the second argument must be a samor::Shape<...>");
  using Base = StridedBase<TensorView<T, S>, T, S>;
  friend Base;

 public:
  using value_type = std::remove_const_t<T>;
  using shape_type = S;
  static constexpr std::size_t rank = S::rank;

  /// Contiguous row-major map over user memory.
  TensorView(T* data, const extents_t<rank>& ext) : TensorView(data, ext, contiguous_strides(ext)) {}
  /// Map with explicit strides in elements.
  TensorView(T* data, const extents_t<rank>& ext, const extents_t<rank>& strides)
      : data_(data), strides_(strides) {
    check_extents<S>(ext, "samor::TensorView");
    ext_.set(ext);
  }
  TensorView(const TensorView&) = default;
  /// Mutable to const conversion, and conversion to a shape with fewer static extents.
  template <class U, class S2>
    requires(std::is_convertible_v<U*, T*> && S2::rank == rank &&
             !std::is_same_v<TensorView<U, S2>, TensorView>)
  TensorView(const TensorView<U, S2>& o)  // NOLINT
      : TensorView(o.data(), o.extents(), o.strides()) {}

  TensorView& operator=(const TensorView& o) {
    this->template assign_expr<ops::AssignOp>(o);
    return *this;
  }
  template <assignable_source E>
  TensorView& operator=(const E& e) {
    this->template assign_expr<ops::AssignOp>(e);
    return *this;
  }
  template <assignable_source E>
  TensorView& assign(const E& e) {
    return *this = e;
  }
  template <assignable_source E>
  TensorView& operator+=(const E& e) {
    this->template assign_expr<ops::Add>(e);
    return *this;
  }
  template <assignable_source E>
  TensorView& operator-=(const E& e) {
    this->template assign_expr<ops::Sub>(e);
    return *this;
  }
  template <assignable_source E>
  TensorView& operator*=(const E& e) {
    this->template assign_expr<ops::Mul>(e);
    return *this;
  }
  template <assignable_source E>
  TensorView& operator/=(const E& e) {
    this->template assign_expr<ops::Div>(e);
    return *this;
  }
  TensorView& fill(value_type v) { return *this = v; }

  T* data() const noexcept { return data_; }
  extents_t<rank> extents() const noexcept { return ext_.get(); }
  extents_t<rank> strides() const noexcept { return strides_; }
  TensorView view() const noexcept { return *this; }

 private:
  T* data_;
  [[no_unique_address]] detail::ExtentsHolder<S> ext_;
  extents_t<rank> strides_;
};

template <class D>
auto Expr<D>::eval() const {
  using E = D;
  return Tensor<value_type_t<E>, shape_type_t<E>>(derived());
}

/// Dynamic-shape aliases for the common case.
template <class T, std::size_t R>
using DTensor = Tensor<T, dynamic_shape<R>>;
template <class T, std::size_t R>
using DView = TensorView<T, dynamic_shape<R>>;

}  // namespace samor

#undef SAMOR_VIEW_MEMBER
#undef SAMOR_VIEW_MEMBER_BRACED
#include <samor/core/views.hpp>
