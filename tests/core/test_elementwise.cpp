// SPDX-License-Identifier: MIT
// Element-wise expressions against naive loops: every unary and binary functor, float
// and double, static and dynamic shapes, broadcasting, strided operands, compound
// assignment, aliasing, errors, and determinism across thread counts.

#include <cmath>
#include <functional>

#include "../test_util.hpp"

using namespace samor;
using samor_test::close;
using samor_test::for_each_index;
using samor_test::random_tensor;
using samor_test::require_close;
using samor_test::tolerance;

namespace {

template <class T>
T ref_gelu(T x) {
  return T(0.5) * x * (T(1) + std::erf(x / std::sqrt(T(2))));
}
template <class T>
T ref_gelu_tanh(T x) {
  const T c = std::sqrt(T(2) / T(3.14159265358979323846));
  return T(0.5) * x * (T(1) + std::tanh(c * (x + T(0.044715) * x * x * x)));
}

// Applies a lazy unary expression maker and a scalar reference over sizes that hit the
// SIMD body, the tail and the threaded path.
template <class T, class Make, class Ref>
void check_unary(Make make, Ref ref, double lo, double hi, double tol) {
  for (index_t n : {index_t{1}, index_t{7}, index_t{37}, index_t{100003}}) {
    const auto x = random_tensor<T, 1>({n}, 11 + static_cast<std::uint64_t>(n), lo, hi);
    DTensor<T, 1> y = make(x);
    DTensor<T, 1> expect(x.extents());
    for (index_t i = 0; i < n; ++i) expect(i) = ref(x(i));
    require_close(y, expect, tol);
  }
}

}  // namespace

TEMPLATE_TEST_CASE("unary functions match the standard library", "[core][elementwise]", float, double) {
  using T = TestType;
  const double tol = std::is_same_v<T, float> ? 1e-5 : 1e-12;
  check_unary<T>([](const auto& x) { return -x; }, [](T v) { return -v; }, -3, 3, 0);
  check_unary<T>([](const auto& x) { return samor::abs(x); }, [](T v) { return std::abs(v); }, -3, 3, 0);
  check_unary<T>([](const auto& x) { return samor::exp(x); }, [](T v) { return std::exp(v); }, -10, 10, tol);
  check_unary<T>([](const auto& x) { return samor::log(x); }, [](T v) { return std::log(v); }, 1e-3, 50, tol);
  check_unary<T>([](const auto& x) { return samor::sqrt(x); }, [](T v) { return std::sqrt(v); }, 0, 50, tol);
  check_unary<T>([](const auto& x) { return samor::rsqrt(x); }, [](T v) { return T(1) / std::sqrt(v); }, 0.01, 50, tol);
  check_unary<T>([](const auto& x) { return samor::square(x); }, [](T v) { return v * v; }, -3, 3, tol);
  check_unary<T>([](const auto& x) { return samor::reciprocal(x); }, [](T v) { return T(1) / v; }, 0.1, 5, tol);
  check_unary<T>([](const auto& x) { return samor::tanh(x); }, [](T v) { return std::tanh(v); }, -6, 6, tol);
  check_unary<T>([](const auto& x) { return samor::sin(x); }, [](T v) { return std::sin(v); }, -6, 6, tol);
  check_unary<T>([](const auto& x) { return samor::cos(x); }, [](T v) { return std::cos(v); }, -6, 6, tol);
  check_unary<T>([](const auto& x) { return samor::sigmoid(x); }, [](T v) { return T(1) / (T(1) + std::exp(-v)); }, -8, 8, tol);
  check_unary<T>([](const auto& x) { return samor::relu(x); }, [](T v) { return v > 0 ? v : T(0); }, -3, 3, 0);
  check_unary<T>([](const auto& x) { return samor::gelu(x); }, ref_gelu<T>, -5, 5, tol);
  check_unary<T>([](const auto& x) { return samor::gelu_tanh(x); }, ref_gelu_tanh<T>, -5, 5, tol);
}

TEMPLATE_TEST_CASE("binary operators and functions broadcast like NumPy", "[core][elementwise]", float, double) {
  using T = TestType;
  const double tol = tolerance<T>();
  struct Case {
    extents_t<3> a, b;
  };
  // Right-aligned broadcasting over rank 3 (a rank-1/2 operand is padded with unit axes).
  const Case cases[] = {{{2, 3, 5}, {2, 3, 5}}, {{2, 3, 5}, {1, 1, 5}}, {{2, 1, 5}, {1, 3, 1}},
                        {{1, 3, 1}, {2, 3, 9}}, {{4, 1, 17}, {4, 6, 17}}, {{2, 3, 1}, {1, 1, 1}}};
  for (const auto& c : cases) {
    const auto a = random_tensor<T, 3>(c.a, 1, 0.5, 2.0);
    const auto b = random_tensor<T, 3>(c.b, 2, 0.5, 2.0);
    const auto out = broadcast_extents(c.a, c.b, "test");
    auto ref = [&](auto f) {
      DTensor<T, 3> r(out);
      for_each_index(out, [&](const extents_t<3>& i) {
        extents_t<3> ia{}, ib{};
        for (int d = 0; d < 3; ++d) {
          ia[d] = c.a[d] == 1 ? 0 : i[d];
          ib[d] = c.b[d] == 1 ? 0 : i[d];
        }
        r.at(i) = f(a.at(ia), b.at(ib));
      });
      return r;
    };
    INFO("a " << shape_string(c.a) << " b " << shape_string(c.b));
    require_close(DTensor<T, 3>(a + b), ref(std::plus<T>()), tol);
    require_close(DTensor<T, 3>(a - b), ref(std::minus<T>()), tol);
    require_close(DTensor<T, 3>(a * b), ref(std::multiplies<T>()), tol);
    require_close(DTensor<T, 3>(a / b), ref(std::divides<T>()), tol);
    require_close(DTensor<T, 3>(minimum(a, b)), ref([](T x, T y) { return std::min(x, y); }), 0);
    require_close(DTensor<T, 3>(maximum(a, b)), ref([](T x, T y) { return std::max(x, y); }), 0);
    require_close(DTensor<T, 3>(samor::pow(a, b)), ref([](T x, T y) { return std::pow(x, y); }),
                  std::is_same_v<T, float> ? 1e-5 : 1e-12);
  }
}

TEMPLATE_TEST_CASE("scalars on either side, lower-rank operands, nesting", "[core][elementwise]", float, double) {
  using T = TestType;
  const auto x = random_tensor<T, 2>({5, 9}, 3);
  const auto bias = random_tensor<T, 1>({9}, 4);
  DTensor<T, 2> y = T(2) * x + bias - x / T(4) + T(1);
  DTensor<T, 2> z = samor::exp(-samor::abs(x)) * (x + T(0.5));
  for (index_t i = 0; i < 5; ++i)
    for (index_t j = 0; j < 9; ++j) {
      CHECK(close(y(i, j), T(2) * x(i, j) + bias(j) - x(i, j) / T(4) + T(1), tolerance<T>()));
      CHECK(close(z(i, j), std::exp(-std::abs(x(i, j))) * (x(i, j) + T(0.5)), 1e-6));
    }
  // Integer scalars convert to the tensor's element type.
  DTensor<T, 2> w = x * 3 + 1;
  CHECK(close(w(4, 8), x(4, 8) * T(3) + T(1), tolerance<T>()));
}

TEST_CASE("static shapes evaluate to static tensors that store no extents", "[core][elementwise]") {
  Tensor<float, Shape<2, 3>> a({2, 3}, {1, 2, 3, 4, 5, 6});
  Tensor<float, Shape<3>> b({3}, {10, 20, 30});
  auto e = (a + b).eval();
  STATIC_REQUIRE(std::is_same_v<decltype(e), Tensor<float, Shape<2, 3>>>);
  STATIC_REQUIRE(sizeof(Tensor<float, Shape<2, 3>>) == sizeof(AlignedBuffer<float>));
  STATIC_REQUIRE(sizeof(DTensor<float, 2>) > sizeof(AlignedBuffer<float>));
  CHECK(e(1, 2) == 36.0f);
  CHECK(e(0, 0) == 11.0f);
  // Mixing static and dynamic extents: the static ones win in the result type.
  DTensor<float, 1> d({3}, {1, 1, 1});
  auto f = (a + d).eval();
  STATIC_REQUIRE(std::is_same_v<decltype(f)::shape_type, Shape<2, 3>>);
  CHECK(f(1, 0) == 5.0f);
  // 64-byte alignment of every allocation.
  DTensor<double, 1> g({13});
  CHECK(reinterpret_cast<std::uintptr_t>(g.data()) % 64 == 0);
  CHECK(reinterpret_cast<std::uintptr_t>(a.data()) % 64 == 0);
}

TEMPLATE_TEST_CASE("strided operands and destinations", "[core][elementwise]", float, double) {
  using T = TestType;
  const auto a = random_tensor<T, 2>({6, 4}, 5);
  const auto b = random_tensor<T, 2>({4, 6}, 6);
  DTensor<T, 2> c = a + b.transpose();
  for (index_t i = 0; i < 6; ++i)
    for (index_t j = 0; j < 4; ++j) CHECK(c(i, j) == a(i, j) + b(j, i));
  // Writing through a strided view touches exactly the viewed elements.
  DTensor<T, 2> d(extents_t<2>{6, 4}, T(-1));
  d.slice(0, 1, 6, 2) = a.slice(0, 0, 3) * T(2);
  for (index_t i = 0; i < 6; ++i)
    for (index_t j = 0; j < 4; ++j) CHECK(d(i, j) == (i % 2 == 1 ? a(i / 2, j) * T(2) : T(-1)));
  // A column of a row-major tensor (stride 4), broadcast over another axis.
  DTensor<T, 2> e(extents_t<2>{6, 3});
  e.assign(a.slice(1, 2, 3));  // (6, 1) broadcast to (6, 3)
  for (index_t i = 0; i < 6; ++i)
    for (index_t j = 0; j < 3; ++j) CHECK(e(i, j) == a(i, 2));
}

TEMPLATE_TEST_CASE("compound assignment broadcasts into the destination", "[core][elementwise]", float, double) {
  using T = TestType;
  auto x = random_tensor<T, 2>({3, 70}, 7);
  const auto x0 = x;
  const auto row = random_tensor<T, 1>({70}, 8);
  x += row;
  x *= T(2);
  x -= x0;
  x /= T(0.5);
  for (index_t i = 0; i < 3; ++i)
    for (index_t j = 0; j < 70; ++j)
      CHECK(close(x(i, j), ((x0(i, j) + row(j)) * T(2) - x0(i, j)) / T(0.5), tolerance<T>()));
  x = T(3);
  CHECK(samor::sum(x) == T(3 * 210));
}

TEST_CASE("aliased assignments are computed as if from a copy", "[core][elementwise][alias]") {
  SECTION("square transpose in place, static and dynamic") {
    Tensor<float, Shape<3, 3>> s({3, 3}, {1, 2, 3, 4, 5, 6, 7, 8, 9});
    s = s.transpose();
    CHECK(s(0, 1) == 4.0f);
    CHECK(s(2, 0) == 3.0f);
    auto d = random_tensor<double, 2>({33, 33}, 9);
    const auto d0 = d;
    d = d.transpose();
    for (index_t i = 0; i < 33; ++i)
      for (index_t j = 0; j < 33; ++j) CHECK(d(i, j) == d0(j, i));
  }
  SECTION("non-square transpose resizes") {
    auto a = random_tensor<float, 2>({4, 7}, 10);
    const auto a0 = a;
    a = a.transpose();
    REQUIRE(a.extents() == extents_t<2>{7, 4});
    for (index_t i = 0; i < 7; ++i)
      for (index_t j = 0; j < 4; ++j) CHECK(a(i, j) == a0(j, i));
  }
  SECTION("a = a + a.transpose()") {
    auto a = random_tensor<double, 2>({16, 16}, 11);
    const auto a0 = a;
    a = a + a.transpose();
    for (index_t i = 0; i < 16; ++i)
      for (index_t j = 0; j < 16; ++j) CHECK(a(i, j) == a0(i, j) + a0(j, i));
  }
  SECTION("overlapping shifted slices") {
    DTensor<float, 1> v({8}, {0, 1, 2, 3, 4, 5, 6, 7});
    v.slice(0, 1, 8) = v.slice(0, 0, 7);
    for (index_t i = 1; i < 8; ++i) CHECK(v(i) == float(i - 1));
    DTensor<float, 1> w({8}, {0, 1, 2, 3, 4, 5, 6, 7});
    w.slice(0, 0, 7) += w.slice(0, 1, 8);
    for (index_t i = 0; i < 7; ++i) CHECK(w(i) == float(2 * i + 1));
  }
  SECTION("broadcasting a row of the destination over the destination") {
    auto m = random_tensor<float, 2>({5, 6}, 12);
    const auto m0 = m;
    m -= m.slice(0, 0, 1);  // subtract the original first row from every row
    for (index_t i = 0; i < 5; ++i)
      for (index_t j = 0; j < 6; ++j) CHECK(m(i, j) == m0(i, j) - m0(0, j));
  }
  SECTION("exact self-reference needs no copy and is correct") {
    auto m = random_tensor<float, 2>({50, 60}, 13);
    const auto m0 = m;
    m = m * m + m;
    for (index_t i = 0; i < 50; ++i)
      for (index_t j = 0; j < 60; ++j) CHECK(m(i, j) == m0(i, j) * m0(i, j) + m0(i, j));
  }
}

TEST_CASE("dynamic shape errors throw shape_error naming the shapes", "[core][elementwise][errors]") {
  DTensor<float, 2> a({2, 3});
  DTensor<float, 2> b({4, 3});
  try {
    auto c = (a + b).eval();
    FAIL("no exception");
  } catch (const shape_error& e) {
    const std::string msg = e.what();
    CHECK(msg.find("(2, 3)") != std::string::npos);
    CHECK(msg.find("(4, 3)") != std::string::npos);
  }
  DTensor<float, 2> d({2, 5});
  CHECK_THROWS_AS(d.assign(a), shape_error);
  CHECK_THROWS_AS(d += a, shape_error);
  CHECK_THROWS_AS(a(2, 0), shape_error);
  CHECK_THROWS_AS(a(0, -1), shape_error);
  CHECK_THROWS_AS((DTensor<float, 1>({3}, {1.0f, 2.0f})), shape_error);
  CHECK_THROWS_AS((Tensor<float, Shape<2, dynamic>>(extents_t<2>{3, 4})), shape_error);
  // A broadcast view shares memory between elements: writing into it is refused.
  DTensor<float, 1> r({3});
  auto bv = r.broadcast_to({4, 3});
  STATIC_REQUIRE(std::is_const_v<std::remove_pointer_t<decltype(bv.data())>>);
  TensorView<float, dynamic_shape<2>> writable(r.data(), {4, 3}, {0, 1});
  CHECK_THROWS_AS(writable = 1.0f, shape_error);
  // The failed assignments left a and d untouched.
  CHECK(samor::sum(d) == 0.0f);
}

TEST_CASE("expressions are lazy until assigned", "[core][elementwise]") {
  DTensor<float, 1> a({4}, {1, 2, 3, 4});
  DTensor<float, 1> b({4}, {1, 1, 1, 1});
  auto expr = a + b;  // refers to a and b
  a(0) = 100.0f;
  DTensor<float, 1> c = expr;
  CHECK(c(0) == 101.0f);
  // A temporary operand is owned by the expression.
  auto owned = DTensor<float, 1>({4}, {5, 5, 5, 5}) * 2.0f;
  DTensor<float, 1> d = owned;
  CHECK(d(3) == 10.0f);
}

TEST_CASE("cast converts element types", "[core][elementwise]") {
  DTensor<float, 1> a({3}, {1.5f, -2.25f, 3.0f});
  DTensor<double, 1> b = cast<double>(a) * 2.0;
  CHECK(b(1) == -4.5);
  DTensor<index_t, 1> c = cast<index_t>(a);
  CHECK(c(0) == 1);
  CHECK(c(1) == -2);
}

TEST_CASE("large element-wise work is identical for 1 and 2 threads", "[core][elementwise][threads]") {
  samor_test::ThreadCountGuard guard;
  const auto x = random_tensor<float, 2>({300, 1001}, 14);
  const auto y = random_tensor<float, 1>({1001}, 15);
  const auto big = random_tensor<float, 1>({1 << 20}, 16);  // one long line: split within the line
  set_num_threads(1);
  DTensor<float, 2> r1 = samor::gelu(x) * y + samor::exp(-x);
  DTensor<float, 1> l1 = samor::tanh(big) + big;
  set_num_threads(2);
  DTensor<float, 2> r2 = samor::gelu(x) * y + samor::exp(-x);
  DTensor<float, 1> l2 = samor::tanh(big) + big;
  CHECK(samor_test::identical(r1, r2));
  CHECK(samor_test::identical(l1, l2));
  for (index_t i : {index_t{0}, index_t{123}, index_t{299}})
    for (index_t j : {index_t{0}, index_t{500}, index_t{1000}})
      CHECK(close(r2(i, j), ref_gelu(x(i, j)) * y(j) + std::exp(-x(i, j)), 1e-5));
}
