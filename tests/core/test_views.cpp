// SPDX-License-Identifier: MIT
// Views without copies (transpose, permute, slice, select, reshape, unsqueeze, squeeze,
// broadcast_to, flatten) against index arithmetic, and their errors.

#include "../test_util.hpp"

using namespace samor;
using samor_test::for_each_index;
using samor_test::random_tensor;

TEST_CASE("shapes: static extents, broadcasting at compile time, printing", "[core][shape]") {
  STATIC_REQUIRE(Shape<2, 3>::is_static);
  STATIC_REQUIRE(!Shape<dynamic, 3>::is_static);
  STATIC_REQUIRE(Shape<2, 3, 4>::static_size == 24);
  STATIC_REQUIRE(Shape<>::rank == 0);
  STATIC_REQUIRE(std::is_same_v<broadcast_shape_t<Shape<2, 3>, Shape<3>>, Shape<2, 3>>);
  STATIC_REQUIRE(std::is_same_v<broadcast_shape_t<Shape<dynamic, 1>, Shape<4, 5>>, Shape<4, 5>>);
  STATIC_REQUIRE(std::is_same_v<broadcast_shape_t<Shape<dynamic>, Shape<1>>, Shape<dynamic>>);
  STATIC_REQUIRE(std::is_same_v<dynamic_shape<2>, Shape<dynamic, dynamic>>);
  CHECK(shape_string(extents_t<2>{2, 3}) == "(2, 3)");
  CHECK(shape_string(extents_t<1>{7}) == "(7,)");
  CHECK(contiguous_strides(extents_t<3>{2, 3, 4}) == extents_t<3>{12, 4, 1});
  CHECK(normalize_axis(-1, 3, "t") == 2);
  CHECK_THROWS_AS(normalize_axis(3, 3, "t"), shape_error);
  CHECK_THROWS_AS(broadcast_extents(extents_t<2>{2, 3}, extents_t<1>{4}, "t"), shape_error);
}

TEST_CASE("transpose and permute are strided views", "[core][views]") {
  const auto a = random_tensor<float, 3>({2, 3, 4}, 1);
  auto t = a.transpose();
  REQUIRE(t.extents() == extents_t<3>{2, 4, 3});
  CHECK(t.data() == a.data());
  for_each_index(t.extents(), [&](const extents_t<3>& i) { CHECK(t.at(i) == a(i[0], i[2], i[1])); });
  auto p = permute<2, 0, 1>(a);
  REQUIRE(p.extents() == extents_t<3>{4, 2, 3});
  for_each_index(p.extents(), [&](const extents_t<3>& i) { CHECK(p.at(i) == a(i[1], i[2], i[0])); });
  auto q = a.permute({1, 2, 0});
  REQUIRE(q.extents() == extents_t<3>{3, 4, 2});
  for_each_index(q.extents(), [&](const extents_t<3>& i) { CHECK(q.at(i) == a(i[2], i[0], i[1])); });
  auto s = transpose(a, 0, 2);
  for_each_index(s.extents(), [&](const extents_t<3>& i) { CHECK(s.at(i) == a(i[2], i[1], i[0])); });
  CHECK_THROWS_AS(a.permute({0, 0, 1}), shape_error);
  // Static extents follow the permutation.
  Tensor<float, Shape<2, 5>> st;
  STATIC_REQUIRE(std::is_same_v<decltype(st.transpose())::shape_type, Shape<5, 2>>);
  STATIC_REQUIRE(std::is_same_v<decltype(permute<1, 0>(st))::shape_type, Shape<5, 2>>);
  // Views of a const tensor have const elements.
  STATIC_REQUIRE(std::is_const_v<std::remove_pointer_t<decltype(a.transpose().data())>>);
}

TEST_CASE("slice and select", "[core][views]") {
  auto a = random_tensor<double, 3>({5, 4, 6}, 2);
  auto s = a.slice(2, 1, 6, 2);  // 1, 3, 5
  REQUIRE(s.extents() == extents_t<3>{5, 4, 3});
  for_each_index(s.extents(), [&](const extents_t<3>& i) { CHECK(s.at(i) == a(i[0], i[1], 1 + 2 * i[2])); });
  auto s2 = a.slice(-3, 2, 4);
  REQUIRE(s2.extents() == extents_t<3>{2, 4, 6});
  CHECK(s2(1, 3, 5) == a(3, 3, 5));
  auto empty = a.slice(0, 3, 3);
  CHECK(empty.size() == 0);
  auto row = a.select(1, 2);
  REQUIRE(row.extents() == extents_t<2>{5, 6});
  for_each_index(row.extents(), [&](const extents_t<2>& i) { CHECK(row.at(i) == a(i[0], 2, i[1])); });
  // Views write through.
  row(0, 0) = 42.0;
  CHECK(a(0, 2, 0) == 42.0);
  CHECK_THROWS_AS(a.slice(0, 2, 6), shape_error);
  CHECK_THROWS_AS(a.slice(0, 3, 2), shape_error);
  CHECK_THROWS_AS(a.slice(0, 0, 2, 0), shape_error);
  CHECK_THROWS_AS(a.select(2, 6), shape_error);
  CHECK_THROWS_AS(a.slice(3, 0, 1), shape_error);
}

TEST_CASE("reshape, flatten, unsqueeze, squeeze", "[core][views]") {
  auto a = random_tensor<float, 2>({4, 6}, 3);
  auto r = a.reshape({2, -1, 3});
  REQUIRE(r.extents() == extents_t<3>{2, 4, 3});
  CHECK(r.data() == a.data());
  CHECK(r(1, 3, 2) == a.data()[1 * 12 + 3 * 3 + 2]);
  auto st = reshape<Shape<3, 8>>(a);
  STATIC_REQUIRE(std::is_same_v<decltype(st)::shape_type, Shape<3, 8>>);
  CHECK(st(2, 7) == a(3, 5));
  auto f = flatten(a);
  CHECK(f.size() == 24);
  CHECK(f(13) == a(2, 1));
  CHECK_THROWS_AS(a.reshape({5, -1}), shape_error);
  CHECK_THROWS_AS(a.reshape({5, 5}), shape_error);
  CHECK_THROWS_AS(a.transpose().reshape({24}), shape_error);  // not contiguous
  auto u = a.unsqueeze(1);
  REQUIRE(u.extents() == extents_t<3>{4, 1, 6});
  CHECK(u(3, 0, 5) == a(3, 5));
  auto u_end = a.unsqueeze(-1);
  REQUIRE(u_end.extents() == extents_t<3>{4, 6, 1});
  CHECK(u_end.is_contiguous());
  auto sq = u.squeeze(1);
  REQUIRE(sq.extents() == extents_t<2>{4, 6});
  CHECK_THROWS_AS(u.squeeze(0), shape_error);
}

TEST_CASE("broadcast_to repeats without copying", "[core][views]") {
  DTensor<float, 2> col({3, 1}, {1, 2, 3});
  auto b = col.broadcast_to({2, 3, 4});
  REQUIRE(b.extents() == extents_t<3>{2, 3, 4});
  CHECK(b.strides()[0] == 0);
  CHECK(b.strides()[2] == 0);
  for_each_index(b.extents(), [&](const extents_t<3>& i) { CHECK(b.at(i) == col(i[1], 0)); });
  DTensor<float, 3> m = b * 2.0f;
  CHECK(m(1, 2, 3) == 6.0f);
  CHECK_THROWS_AS(col.broadcast_to({2, 3}), shape_error);
}

TEST_CASE("maps over user memory and view conversions", "[core][views]") {
  std::vector<float> mem(12);
  for (int i = 0; i < 12; ++i) mem[static_cast<std::size_t>(i)] = float(i);
  TensorView<float, Shape<3, 4>> m(mem.data(), {3, 4});
  CHECK(m(2, 1) == 9.0f);
  m(0, 0) = -1.0f;
  CHECK(mem[0] == -1.0f);
  TensorView<const float, dynamic_shape<2>> cm = m;  // mutable -> const, static -> dynamic
  CHECK(cm(1, 1) == 5.0f);
  CHECK_THROWS_AS((TensorView<float, Shape<3, 4>>(mem.data(), {4, 3})), shape_error);
  // Assigning a view copies elements; copying a view aliases.
  DTensor<float, 2> t({3, 4});
  auto tv = t.view();
  tv = m;
  CHECK(t(2, 3) == 11.0f);
  auto alias = tv;
  alias(0, 1) = 100.0f;
  CHECK(t(0, 1) == 100.0f);
}
