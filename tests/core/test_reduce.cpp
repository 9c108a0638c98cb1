// SPDX-License-Identifier: MIT
// Reductions and softmax against naive loops along every axis, float and double, with
// contiguous and strided inputs, plus determinism across thread counts.

#include <cmath>
#include <limits>

#include "../test_util.hpp"

using namespace samor;
using samor_test::close;
using samor_test::for_each_index;
using samor_test::random_tensor;
using samor_test::require_close;

namespace {

// Naive reduction of x (rank 3) along axis a with f(acc, v) from init.
template <class T, class F>
DTensor<T, 2> naive_reduce(const DTensor<T, 3>& x, std::size_t a, T init, F f) {
  const auto e = x.extents();
  extents_t<2> oe{};
  for (std::size_t i = 0, k = 0; i < 3; ++i)
    if (i != a) oe[k++] = e[i];
  DTensor<T, 2> out(oe, init);
  for_each_index(e, [&](const extents_t<3>& i) {
    extents_t<2> o{};
    for (std::size_t d = 0, k = 0; d < 3; ++d)
      if (d != a) o[k++] = i[d];
    out.at(o) = f(out.at(o), x.at(i));
  });
  return out;
}

}  // namespace

TEMPLATE_TEST_CASE("sum, mean, max, min, argmax, logsumexp along each axis", "[core][reduce]", float, double) {
  using T = TestType;
  const double tol = std::is_same_v<T, float> ? 1e-5 : 1e-12;
  for (const auto& e : {extents_t<3>{3, 5, 37}, extents_t<3>{4, 33, 2}, extents_t<3>{1, 70, 9}}) {
    const auto x = random_tensor<T, 3>(e, 21);
    for (std::size_t a = 0; a < 3; ++a) {
      INFO("shape " << shape_string(e) << " axis " << a);
      const index_t ax = static_cast<index_t>(a);
      const auto s = naive_reduce<T>(x, a, T(0), [](T acc, T v) { return acc + v; });
      require_close(sum(x, ax), s, tol);
      DTensor<T, 2> m = s / T(e[a]);
      require_close(mean(x, ax), m, tol);
      const T inf = std::numeric_limits<T>::infinity();
      require_close(samor::max(x, ax), naive_reduce<T>(x, a, -inf, [](T acc, T v) { return std::max(acc, v); }), 0);
      require_close(samor::min(x, ax), naive_reduce<T>(x, a, inf, [](T acc, T v) { return std::min(acc, v); }), 0);
      const auto mx = naive_reduce<T>(x, a, -inf, [](T acc, T v) { return std::max(acc, v); });
      // logsumexp reference in long double.
      DTensor<T, 2> lse(mx.extents());
      for_each_index(mx.extents(), [&](const extents_t<2>& o) {
        long double acc = 0;
        for (index_t k = 0; k < e[a]; ++k) {
          extents_t<3> i{};
          for (std::size_t d = 0, j = 0; d < 3; ++d) i[d] = d == a ? k : o[j++];
          acc += std::exp(static_cast<long double>(x.at(i)));
        }
        lse.at(o) = static_cast<T>(std::log(acc));
      });
      require_close(logsumexp(x, ax), lse, tol);
      const auto am = argmax(x, ax);
      for_each_index(am.extents(), [&](const extents_t<2>& o) {
        extents_t<3> i{};
        for (std::size_t d = 0, j = 0; d < 3; ++d) i[d] = d == a ? am.at(o) : o[j++];
        CHECK(x.at(i) == mx.at(o));
      });
    }
  }
}

TEST_CASE("reductions accept expressions and strided views", "[core][reduce]") {
  const auto x = random_tensor<double, 2>({6, 8}, 22);
  auto t = x.transpose();  // (8, 6), strided
  const auto s = sum(t, 1);  // = sum over rows of x
  for (index_t j = 0; j < 8; ++j) {
    double acc = 0;
    for (index_t i = 0; i < 6; ++i) acc += x(i, j);
    CHECK(close(s(j), acc, 1e-12));
  }
  CHECK(close(sum(x * 2.0), 2.0 * sum(x), 1e-12));
  CHECK(close(mean(x), sum(x) / 48.0, 1e-12));
  CHECK(samor::max(x) == samor::max(samor::max(x, 1), 0)());
}

TEST_CASE("argmax picks the first maximum, empty axes are refused", "[core][reduce]") {
  DTensor<float, 2> x({2, 4}, {1, 3, 3, 0, 5, 5, 5, 5});
  const auto am = argmax(x, 1);
  CHECK(am(0) == 1);
  CHECK(am(1) == 0);
  DTensor<float, 2> empty({3, 0});
  CHECK_THROWS_AS(samor::max(empty, 1), shape_error);
  CHECK_THROWS_AS(argmax(empty, 1), shape_error);
  CHECK(sum(empty, 1)(2) == 0.0f);
  CHECK_THROWS_AS(sum(x, 2), shape_error);
}

TEMPLATE_TEST_CASE("softmax and log_softmax along each axis", "[core][reduce][softmax]", float, double) {
  using T = TestType;
  const double tol = std::is_same_v<T, float> ? 1e-6 : 1e-13;
  const auto x = random_tensor<T, 3>({3, 19, 20}, 23, -30, 30);
  for (std::size_t a = 0; a < 3; ++a) {
    const index_t ax = static_cast<index_t>(a);
    const auto sm = softmax(x, ax);
    const auto ls = log_softmax(x, ax);
    STATIC_REQUIRE(std::is_same_v<std::remove_cvref_t<decltype(sm)>, DTensor<T, 3>>);
    const auto lse = logsumexp(x, ax);
    for_each_index(x.extents(), [&](const extents_t<3>& i) {
      extents_t<2> o{};
      for (std::size_t d = 0, k = 0; d < 3; ++d)
        if (d != a) o[k++] = i[d];
      const T ref_log = x.at(i) - lse.at(o);
      CHECK(close(ls.at(i), ref_log, tol * 10));
      CHECK(close(sm.at(i), std::exp(ref_log), tol * 10));
    });
    const auto total = sum(sm, ax);
    for_each_index(total.extents(), [&](const extents_t<2>& o) { CHECK(close(total.at(o), T(1), tol * 10)); });
  }
}

TEST_CASE("softmax is stable for large logits and handles -inf", "[core][reduce][softmax]") {
  DTensor<float, 1> x({3}, {1000.0f, 1001.0f, -std::numeric_limits<float>::infinity()});
  const auto s = softmax(x, 0);
  CHECK(close(s(0), 1.0f / (1.0f + std::exp(1.0f)), 1e-6));
  CHECK(s(2) == 0.0f);
}

TEST_CASE("reductions are identical for 1 and 2 threads", "[core][reduce][threads]") {
  samor_test::ThreadCountGuard guard;
  const auto x = random_tensor<float, 2>({513, 1000}, 24);
  const auto big = random_tensor<float, 1>({1 << 20}, 25);
  set_num_threads(1);
  const auto a1 = sum(x, 0), b1 = sum(x, 1);
  const auto c1 = softmax(x, 0), d1 = softmax(x, 1);
  const float e1 = sum(big);
  set_num_threads(2);
  const auto a2 = sum(x, 0), b2 = sum(x, 1);
  const auto c2 = softmax(x, 0), d2 = softmax(x, 1);
  const float e2 = sum(big);
  CHECK(samor_test::identical(a1, a2));
  CHECK(samor_test::identical(b1, b2));
  CHECK(samor_test::identical(c1, c2));
  CHECK(samor_test::identical(d1, d2));
  CHECK(e1 == e2);
}
