// SPDX-License-Identifier: MIT
#pragma once
// Helpers shared by the tests: deterministic random tensors, multi-index loops and
// element-wise comparison against references computed by naive loops.

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "catch.hpp"

#include <samor/core.hpp>

namespace samor_test {

using samor::index_t;

/// Calls f(idx) for every multi-index of extents e, in row-major order.
template <std::size_t R, class F>
void for_each_index(const samor::extents_t<R>& e, F&& f) {
  const index_t n = samor::product(e);
  samor::extents_t<R> idx{};
  for (index_t lin = 0; lin < n; ++lin) {
    f(idx);
    for (std::size_t d = R; d-- > 0;) {
      if (++idx[d] < e[d]) break;
      idx[d] = 0;
    }
  }
}

/// A dynamic tensor with values in [lo, hi), from a fixed seed.
template <class T, std::size_t R>
samor::DTensor<T, R> random_tensor(const samor::extents_t<R>& e, std::uint64_t seed, double lo = -2.0,
                                   double hi = 2.0) {
  samor::DTensor<T, R> t(e);
  samor::Rng rng(seed);
  samor::fill_uniform(t, rng, lo, hi);
  return t;
}

/// Relative-or-absolute closeness: |a - b| <= tol * max(1, |b|).
template <class T>
bool close(T a, T b, double tol) {
  if (std::isnan(a) || std::isnan(b)) return std::isnan(a) && std::isnan(b);
  if (std::isinf(b)) return a == b;
  return std::abs(static_cast<double>(a) - static_cast<double>(b)) <=
         tol * std::max(1.0, std::abs(static_cast<double>(b)));
}

/// Default tolerance per element type.
template <class T>
constexpr double tolerance() {
  return std::is_same_v<T, float> ? 2e-5 : 1e-12;
}

/// Requires equal extents and element-wise closeness; reports the first mismatch.
template <class A, class B>
void require_close(const A& actual, const B& expected, double tol) {
  REQUIRE(actual.extents() == expected.extents());
  bool ok = true;
  std::string where;
  for_each_index(actual.extents(), [&](const auto& idx) {
    if (!ok) return;
    const auto a = actual.at(idx);
    const auto b = expected.at(idx);
    if (!close(a, b, tol)) {
      ok = false;
      where = "at " + samor::shape_string(idx) + ": " + std::to_string(a) + " vs expected " + std::to_string(b);
    }
  });
  INFO(where);
  REQUIRE(ok);
}

/// Bitwise-equal tensors (determinism checks).
template <class A, class B>
bool identical(const A& a, const B& b) {
  if (a.extents() != b.extents()) return false;
  bool same = true;
  for_each_index(a.extents(), [&](const auto& idx) { same = same && a.at(idx) == b.at(idx); });
  return same;
}

/// Restores the thread count when a test changes it.
struct ThreadCountGuard {
  int saved = samor::num_threads();
  ~ThreadCountGuard() { samor::set_num_threads(saved); }
};

}  // namespace samor_test
