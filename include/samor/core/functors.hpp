// SPDX-License-Identifier: MIT
#pragma once
// The element-wise functors: each has a scalar operator() and, where it pays, a
// packet() over SIMD registers. Expression nodes differ only by these.

#include <cmath>
#include <type_traits>

#include <samor/core/simd.hpp>

namespace samor::ops {

// A functor with `static constexpr bool has_packet = true` provides packet(batch...).

/// erf over a register. Float: the rational approximation of Eigen's generic_fast_erf_float
/// (inputs clamped to [-4, 4], max abs error 3.3e-7 against erf in double over [-10, 10]),
/// several times faster than xsimd's erf, whose speed was also found to vary from one
/// process to the next (bench/RESULTS.md). Double: xsimd's erf.
template <class B>
B erf_packet(const B& a) noexcept {
  using T = typename B::value_type;
  if constexpr (std::is_same_v<T, float>) {
    const B x = xsimd::max(xsimd::min(a, B(4.f)), B(-4.f));
    const B x2 = x * x;
    B p = xsimd::fma(x2, B(-2.72614225801306e-10f), B(2.77068142495902e-08f));
    p = xsimd::fma(x2, p, B(-2.10102402082508e-06f));
    p = xsimd::fma(x2, p, B(-5.69250639462346e-05f));
    p = xsimd::fma(x2, p, B(-7.34990630326855e-04f));
    p = xsimd::fma(x2, p, B(-2.95459980854025e-03f));
    p = xsimd::fma(x2, p, B(-1.60960333262415e-02f));
    p = x * p;
    B q = xsimd::fma(x2, B(-1.45660718464996e-05f), B(-2.13374055278905e-04f));
    q = xsimd::fma(x2, q, B(-1.68282697438203e-03f));
    q = xsimd::fma(x2, q, B(-7.37332916720468e-03f));
    q = xsimd::fma(x2, q, B(-1.42647390514189e-02f));
    return p / q;
  } else {
    return xsimd::erf(a);
  }
}

#define SAMOR_DEFINE_UNARY(NAME, SCALAR_EXPR, PACKET_EXPR)            \
  struct NAME {                                                       \
    static constexpr bool has_packet = true;                          \
    template <class T>                                                \
    T operator()(T x) const noexcept {                                \
      using std::abs, std::exp, std::log, std::sqrt, std::tanh;       \
      using std::sin, std::cos, std::erf;                             \
      return SCALAR_EXPR;                                             \
    }                                                                 \
    template <class B>                                                \
    B packet(const B& x) const noexcept {                             \
      using T = typename B::value_type;                               \
      (void)sizeof(T);                                                \
      return PACKET_EXPR;                                             \
    }                                                                 \
  };

SAMOR_DEFINE_UNARY(Neg, -x, -x)
SAMOR_DEFINE_UNARY(Abs, abs(x), xsimd::abs(x))
SAMOR_DEFINE_UNARY(Exp, exp(x), xsimd::exp(x))
SAMOR_DEFINE_UNARY(Log, log(x), xsimd::log(x))
SAMOR_DEFINE_UNARY(Sqrt, sqrt(x), xsimd::sqrt(x))
SAMOR_DEFINE_UNARY(Rsqrt, T(1) / sqrt(x), B(T(1)) / xsimd::sqrt(x))
SAMOR_DEFINE_UNARY(Square, x* x, x* x)
SAMOR_DEFINE_UNARY(Reciprocal, T(1) / x, B(T(1)) / x)
SAMOR_DEFINE_UNARY(Tanh, tanh(x), xsimd::tanh(x))
SAMOR_DEFINE_UNARY(Sin, sin(x), xsimd::sin(x))
SAMOR_DEFINE_UNARY(Cos, cos(x), xsimd::cos(x))
// sigmoid(x) = 1 / (1 + exp(-x))
SAMOR_DEFINE_UNARY(Sigmoid, T(1) / (T(1) + exp(-x)), B(T(1)) / (B(T(1)) + xsimd::exp(-x)))
SAMOR_DEFINE_UNARY(Relu, x > T(0) ? x : T(0), xsimd::max(x, B(T(0))))
// GELU with the exact erf form, as torch.nn.GELU() by default: x/2 (1 + erf(x / sqrt 2)).
SAMOR_DEFINE_UNARY(Gelu, T(0.5) * x * (T(1) + erf(x * T(0.70710678118654752440))),
                   B(T(0.5)) * x * (B(T(1)) + erf_packet(x * B(T(0.70710678118654752440)))))
// GELU with the tanh approximation (torch approximate='tanh').
SAMOR_DEFINE_UNARY(GeluTanh,
                   T(0.5) * x * (T(1) + tanh(T(0.79788456080286535588) * (x + T(0.044715) * x * x * x))),
                   B(T(0.5)) * x *
                       (B(T(1)) + xsimd::tanh(B(T(0.79788456080286535588)) * (x + B(T(0.044715)) * x * x * x))))
// Derivatives used by the backward rules.
// d/dx gelu(x) = Phi(x) + x phi(x), Phi the normal CDF, phi its density.
SAMOR_DEFINE_UNARY(GeluGrad,
                   T(0.5) * (T(1) + erf(x * T(0.70710678118654752440))) +
                       x * T(0.39894228040143267794) * exp(T(-0.5) * x * x),
                   B(T(0.5)) * (B(T(1)) + erf_packet(x * B(T(0.70710678118654752440)))) +
                       x * B(T(0.39894228040143267794)) * xsimd::exp(B(T(-0.5)) * x * x))
// d/dx of the tanh form: with u = c (x + a x^3), 0.5 (1 + tanh u) + 0.5 x (1 - tanh^2 u) c (1 + 3 a x^2).
SAMOR_DEFINE_UNARY(GeluTanhGrad,
                   [&] {
                     const T t = tanh(T(0.79788456080286535588) * (x + T(0.044715) * x * x * x));
                     return T(0.5) * (T(1) + t) +
                            T(0.5) * x * (T(1) - t * t) * T(0.79788456080286535588) * (T(1) + T(3 * 0.044715) * x * x);
                   }(),
                   [&] {
                     const B t = xsimd::tanh(B(T(0.79788456080286535588)) * (x + B(T(0.044715)) * x * x * x));
                     return B(T(0.5)) * (B(T(1)) + t) + B(T(0.5)) * x * (B(T(1)) - t * t) *
                                                          B(T(0.79788456080286535588)) * (B(T(1)) + B(T(3 * 0.044715)) * x * x);
                   }())
// 1 where x > 0, else 0 (the derivative of relu).
SAMOR_DEFINE_UNARY(Step, x > T(0) ? T(1) : T(0), xsimd::select(x > B(T(0)), B(T(1)), B(T(0))))
#undef SAMOR_DEFINE_UNARY

#define SAMOR_DEFINE_BINARY(NAME, SCALAR_EXPR, PACKET_EXPR)   \
  struct NAME {                                               \
    static constexpr bool has_packet = true;                  \
    template <class T>                                        \
    T operator()(T a, T b) const noexcept {                   \
      using std::pow;                                         \
      return SCALAR_EXPR;                                     \
    }                                                         \
    template <class B>                                        \
    B packet(const B& a, const B& b) const noexcept {         \
      return PACKET_EXPR;                                     \
    }                                                         \
  };

SAMOR_DEFINE_BINARY(Add, a + b, a + b)
SAMOR_DEFINE_BINARY(Sub, a - b, a - b)
SAMOR_DEFINE_BINARY(Mul, a* b, a* b)
SAMOR_DEFINE_BINARY(Div, a / b, a / b)
SAMOR_DEFINE_BINARY(Minimum, b < a ? b : a, xsimd::min(a, b))
SAMOR_DEFINE_BINARY(Maximum, a < b ? b : a, xsimd::max(a, b))
SAMOR_DEFINE_BINARY(Pow, pow(a, b), xsimd::pow(a, b))
#undef SAMOR_DEFINE_BINARY

/// Converts to U; scalar only (lane counts differ between types).
template <class U>
struct Cast {
  static constexpr bool has_packet = false;
  template <class T>
  U operator()(T x) const noexcept {
    return static_cast<U>(x);
  }
};

// The assignment layer computes dst = op(dst, src): AssignOp for `=`, and the
// binary functors Add, Sub, Mul, Div for `+=`, `-=`, `*=`, `/=`.
struct AssignOp {
  static constexpr bool has_packet = true;
  template <class T>
  T operator()(T, T s) const noexcept {
    return s;
  }
  template <class B>
  B packet(const B&, const B& s) const noexcept {
    return s;
  }
};

}  // namespace samor::ops
