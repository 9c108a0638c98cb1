// SPDX-License-Identifier: MIT
// Sequential<M...>: modules applied in order. Where neighbours declare static widths
// (Linear<T, 128, 512> then Linear<T, 512, 10>), a mismatch is a compile error.
#pragma once

#include <string>
#include <tuple>

#include <samor/nn/parameters.hpp>

namespace samor::nn {

namespace detail {
template <class M>
constexpr index_t static_in() {
  if constexpr (requires { M::in_features_static; }) return M::in_features_static;
  else return dynamic;
}
template <class M>
constexpr index_t static_out() {
  if constexpr (requires { M::out_features_static; }) return M::out_features_static;
  else return dynamic;
}
template <class A, class B>
constexpr bool widths_chain() {
  return static_out<A>() == dynamic || static_in<B>() == dynamic || static_out<A>() == static_in<B>();
}
template <class... M>
struct chain_ok;
template <class A>
struct chain_ok<A> : std::true_type {};
template <class A, class B, class... Rest>
struct chain_ok<A, B, Rest...> : std::bool_constant<widths_chain<A, B>() && chain_ok<B, Rest...>::value> {};
}  // namespace detail

/// Modules applied one after another; module i is named "<prefix>.<i>".
template <class... M>
struct Sequential {
  static_assert(sizeof...(M) > 0, "samor::nn::Sequential: give at least one module");
  static_assert(detail::chain_ok<M...>::value,
                "samor::nn::Sequential: a module's static output width differs from the next one's input width");
  std::tuple<M...> modules;

  explicit Sequential(M... m) : modules(std::move(m)...) {}

  template <class Tape, class X>
  auto operator()(Tape& tape, const X& x) {
    return apply<0>(tape, x);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    visit<0>(prefix, f);
  }

 private:
  template <std::size_t I, class Tape, class X>
  auto apply(Tape& tape, const X& x) {
    auto y = std::get<I>(modules)(tape, x);
    if constexpr (I + 1 < sizeof...(M)) return apply<I + 1>(tape, y);
    else return y;
  }
  template <std::size_t I, class F>
  void visit(const std::string& prefix, F& f) {
    std::get<I>(modules).for_each_parameter(join_name(prefix, std::to_string(I)), f);
    if constexpr (I + 1 < sizeof...(M)) visit<I + 1>(prefix, f);
  }
};

/// A module wrapping a parameter-free function of one Var (GELU, ReLU ...).
template <class F>
struct Lambda {
  F fn;
  template <class Tape, class X>
  auto operator()(Tape&, const X& x) {
    return fn(x);
  }
  template <class G>
  void for_each_parameter(const std::string&, G&&) {}
};
template <class F>
Lambda(F) -> Lambda<F>;

}  // namespace samor::nn
