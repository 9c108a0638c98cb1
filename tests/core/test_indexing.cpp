// SPDX-License-Identifier: MIT
// index_select, gather, scatter_add, concat, stack, factories: against naive loops,
// with out-of-range indices refused.

#include "../test_util.hpp"

using namespace samor;
using samor_test::for_each_index;
using samor_test::random_tensor;

TEMPLATE_TEST_CASE("index_select along each axis", "[core][indexing]", float, double) {
  using T = TestType;
  const auto x = random_tensor<T, 3>({4, 5, 6}, 1);
  const DTensor<index_t, 1> idx({4}, {3, 0, 3, 1});
  for (index_t a = 0; a < 3; ++a) {
    const auto y = index_select(x, a, idx);
    for_each_index(y.extents(), [&](const extents_t<3>& i) {
      auto src = i;
      src[static_cast<std::size_t>(a)] = idx(i[static_cast<std::size_t>(a)]);
      CHECK(y.at(i) == x.at(src));
    });
  }
  const DTensor<index_t, 1> bad({1}, {4});
  CHECK_THROWS_AS(index_select(x, 0, bad), shape_error);
  CHECK_NOTHROW(index_select(x, 1, bad));
}

TEMPLATE_TEST_CASE("gather and scatter_add are adjoint", "[core][indexing]", float, double) {
  using T = TestType;
  const auto x = random_tensor<T, 3>({3, 4, 5}, 2);
  for (index_t a = 0; a < 3; ++a) {
    const std::size_t ua = static_cast<std::size_t>(a);
    extents_t<3> ie{2, 3, 4};
    ie[ua] = 7;
    DTensor<index_t, 3> idx(ie);
    Rng rng(static_cast<std::uint64_t>(a) + 5);
    for (index_t i = 0; i < idx.size(); ++i)
      idx.data()[i] = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(x.extents()[ua])));
    const auto g = gather(x, a, idx);
    REQUIRE(g.extents() == ie);
    for_each_index(ie, [&](const extents_t<3>& i) {
      auto src = i;
      src[ua] = idx.at(i);
      CHECK(g.at(i) == x.at(src));
    });
    // <gather(x), y> == <x, scatter_add(0, y)>
    const auto y = random_tensor<T, 3>(ie, 9);
    DTensor<T, 3> s(x.extents());
    scatter_add(s, a, idx, y);
    DTensor<T, 3> naive(x.extents());
    for_each_index(ie, [&](const extents_t<3>& i) {
      auto dst = i;
      dst[ua] = idx.at(i);
      naive.at(dst) += y.at(i);
    });
    samor_test::require_close(s, naive, 1e-6);
    CHECK(samor_test::close(sum(g * y), sum(x * s), 1e-4));
  }
  DTensor<index_t, 3> bad(extents_t<3>{1, 1, 1}, index_t{5});
  CHECK_THROWS_AS(gather(x, 1, bad), shape_error);
  DTensor<T, 3> dst(x.extents());
  const DTensor<T, 3> src(extents_t<3>{1, 1, 1});
  CHECK_THROWS_AS(scatter_add(dst, 1, bad, src), shape_error);
  CHECK(sum(dst) == T(0));  // nothing was half-applied
}

TEST_CASE("concat and stack", "[core][indexing]") {
  const auto a = random_tensor<float, 2>({2, 3}, 3);
  const auto b = random_tensor<float, 2>({4, 3}, 4);
  const auto c = concat(std::vector<DTensor<float, 2>>{a, b}, 0);
  REQUIRE(c.extents() == extents_t<2>{6, 3});
  CHECK(c(1, 2) == a(1, 2));
  CHECK(c(5, 0) == b(3, 0));
  const auto d = concat(std::vector<DTensor<float, 2>>{a, a.eval()}, -1);
  REQUIRE(d.extents() == extents_t<2>{2, 6});
  CHECK(d(1, 4) == a(1, 1));
  CHECK_THROWS_AS(concat(std::vector<DTensor<float, 2>>{a, b}, 1), shape_error);
  const auto s = stack(std::vector<DTensor<float, 2>>{a, a, a}, 1);
  REQUIRE(s.extents() == extents_t<3>{2, 3, 3});
  CHECK(s(1, 2, 0) == a(1, 0));
  CHECK_THROWS_AS(stack(std::vector<DTensor<float, 2>>{a, b}, 0), shape_error);
  CHECK_THROWS_AS(stack(std::vector<DTensor<float, 2>>{}, 0), shape_error);
}

TEST_CASE("factories: zeros, ones, full, arange, fill", "[core][factory]") {
  const auto z = zeros<double>({2, 3});
  CHECK(sum(z) == 0.0);
  const auto o = ones<float>({4});
  CHECK(sum(o) == 4.0f);
  const auto f = full<float>({2, 2}, 2.5f);
  CHECK(f(1, 1) == 2.5f);
  const auto r = arange<index_t>(5);
  REQUIRE(r.size() == 5);
  CHECK(r(4) == 4);
  const auto r2 = arange(1.0, 2.0, 0.3);  // 1.0, 1.3, 1.6, 1.9
  REQUIRE(r2.size() == 4);
  CHECK(samor_test::close(r2(3), 1.9, 1e-12));
  CHECK(arange<index_t>(5, 0, -2).size() == 3);
  CHECK(arange<index_t>(3, 3).size() == 0);
  CHECK_THROWS_AS(arange<index_t>(0, 3, 0), shape_error);
  auto t = zeros<float>({3, 3});
  fill(t.slice(0, 1, 2), 7.0f);
  CHECK(sum(t) == 21.0f);
}
