// SPDX-License-Identifier: MIT
// Differentiable element-wise operations on Var: + - * / with NumPy broadcasting
// (gradients sum-reduced back to each operand), scalar forms, and the unary
// functions a model needs. Forward and backward are lazy expressions run by the
// core's assignment layer, so each is one fused loop.
#pragma once

#include <algorithm>

#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/tape.hpp>
#include <samor/core/elementwise.hpp>

namespace samor {

namespace detail {

template <class T, std::size_t RA, std::size_t RB>
Tape<T>& same_tape(const Var<T, RA>& a, const Var<T, RB>& b) {
  if (&a.tape() != &b.tape()) throw error("samor: the operands of an operation live on different tapes");
  return a.tape();
}

template <class T, std::size_t RA, std::size_t RB>
auto binary_node(const Var<T, RA>& a, const Var<T, RB>& b, const char* what) {
  constexpr std::size_t R = RA > RB ? RA : RB;
  Tape<T>& tape = same_tape(a, b);
  const auto ext = broadcast_extents(a.extents(), b.extents(), what);
  return tape.template make<R>(ext, a.requires_grad() || b.requires_grad());
}

template <class T, std::size_t R>
Var<T, R> unary_node(const Var<T, R>& a) {
  return a.tape().template make<R>(a.extents(), a.requires_grad());
}

}  // namespace detail

template <class T, std::size_t RA, std::size_t RB>
auto operator+(const Var<T, RA>& a, const Var<T, RB>& b) {
  auto out = detail::binary_node(a, b, "samor: add");
  out.value() = a.value() + b.value();
  out.tape().set_backward(out.id(), [a, b, out] {
    if (a.requires_grad()) detail::add_grad(a, out.grad());
    if (b.requires_grad()) detail::add_grad(b, out.grad());
  });
  return out;
}

template <class T, std::size_t RA, std::size_t RB>
auto operator-(const Var<T, RA>& a, const Var<T, RB>& b) {
  auto out = detail::binary_node(a, b, "samor: subtract");
  out.value() = a.value() - b.value();
  out.tape().set_backward(out.id(), [a, b, out] {
    if (a.requires_grad()) detail::add_grad(a, out.grad());
    if (b.requires_grad()) detail::add_grad(b, -out.grad());
  });
  return out;
}

template <class T, std::size_t RA, std::size_t RB>
auto operator*(const Var<T, RA>& a, const Var<T, RB>& b) {
  auto out = detail::binary_node(a, b, "samor: multiply");
  out.value() = a.value() * b.value();
  out.tape().set_backward(out.id(), [a, b, out] {
    if (a.requires_grad()) detail::add_grad(a, out.grad() * b.value());
    if (b.requires_grad()) detail::add_grad(b, out.grad() * a.value());
  });
  return out;
}

template <class T, std::size_t RA, std::size_t RB>
auto operator/(const Var<T, RA>& a, const Var<T, RB>& b) {
  auto out = detail::binary_node(a, b, "samor: divide");
  out.value() = a.value() / b.value();
  out.tape().set_backward(out.id(), [a, b, out] {
    if (a.requires_grad()) detail::add_grad(a, out.grad() / b.value());
    // d(a/b)/db = -a/b^2 = -out/b
    if (b.requires_grad()) detail::add_grad(b, -(out.grad() * out.value() / b.value()));
  });
  return out;
}

// --- scalar forms ---

template <class T, std::size_t R>
Var<T, R> operator*(const Var<T, R>& a, T s) {
  auto out = detail::unary_node(a);
  out.value() = a.value() * s;
  out.tape().set_backward(out.id(), [a, out, s] { detail::add_grad(a, out.grad() * s); });
  return out;
}
template <class T, std::size_t R>
Var<T, R> operator*(T s, const Var<T, R>& a) {
  return a * s;
}
template <class T, std::size_t R>
Var<T, R> operator/(const Var<T, R>& a, T s) {
  return a * (T(1) / s);
}
template <class T, std::size_t R>
Var<T, R> operator+(const Var<T, R>& a, T s) {
  auto out = detail::unary_node(a);
  out.value() = a.value() + s;
  out.tape().set_backward(out.id(), [a, out] { detail::add_grad(a, out.grad()); });
  return out;
}
template <class T, std::size_t R>
Var<T, R> operator+(T s, const Var<T, R>& a) {
  return a + s;
}
template <class T, std::size_t R>
Var<T, R> operator-(const Var<T, R>& a, T s) {
  return a + (-s);
}
template <class T, std::size_t R>
Var<T, R> operator-(T s, const Var<T, R>& a) {
  return (-a) + s;
}

// --- unary functions; the backward rule reads the input x, the output y, or both ---

#define SAMOR_VAR_UNARY(NAME, FORWARD, GRAD)                                   \
  template <class T, std::size_t R>                                           \
  Var<T, R> NAME(const Var<T, R>& a) {                                        \
    auto out = detail::unary_node(a);                                         \
    {                                                                         \
      const auto x = a.value();                                               \
      out.value() = FORWARD;                                                  \
    }                                                                         \
    out.tape().set_backward(out.id(), [a, out] {                              \
      const auto x = a.value();                                               \
      const auto y = out.value();                                             \
      const auto g = out.grad();                                              \
      (void)x;                                                                \
      (void)y;                                                                \
      detail::add_grad(a, GRAD);                                                       \
    });                                                                       \
    return out;                                                               \
  }

SAMOR_VAR_UNARY(operator-, -x, -g)
SAMOR_VAR_UNARY(exp, samor::exp(x), g * y)
SAMOR_VAR_UNARY(log, samor::log(x), g / x)
SAMOR_VAR_UNARY(sqrt, samor::sqrt(x), g * T(0.5) / y)
SAMOR_VAR_UNARY(square, samor::square(x), g * x * T(2))
SAMOR_VAR_UNARY(tanh, samor::tanh(x), g * (T(1) - y * y))
SAMOR_VAR_UNARY(sigmoid, samor::sigmoid(x), g * y * (T(1) - y))
SAMOR_VAR_UNARY(relu, samor::relu(x), g * samor::step(x))
SAMOR_VAR_UNARY(gelu, samor::gelu(x), g * samor::gelu_derivative(x))
SAMOR_VAR_UNARY(gelu_tanh, samor::gelu_tanh(x), g * samor::gelu_tanh_derivative(x))
SAMOR_VAR_UNARY(sin, samor::sin(x), g * samor::cos(x))
SAMOR_VAR_UNARY(cos, samor::cos(x), -(g * samor::sin(x)))
#undef SAMOR_VAR_UNARY

}  // namespace samor
