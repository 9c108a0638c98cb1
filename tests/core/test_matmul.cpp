// SPDX-License-Identifier: MIT
// matmul against a naive triple loop: plain, transposed operands (views), batched,
// broadcast batches, the folded x * W path, column-major and strided destinations,
// += and -=, aliasing, errors and determinism across thread counts.

#include "../test_util.hpp"

using namespace samor;
using samor_test::random_tensor;
using samor_test::require_close;

namespace {

// Naive (..., M, K) x (..., K, N) with rank-3 operands (batch axis broadcast when 1).
template <class T, class A, class B>
DTensor<T, 3> naive_bmm(const A& a, const B& b) {
  const auto ea = a.extents(), eb = b.extents();
  const index_t batch = std::max(ea[0], eb[0]), M = ea[1], K = ea[2], N = eb[2];
  DTensor<T, 3> c({batch, M, N});
  for (index_t p = 0; p < batch; ++p)
    for (index_t i = 0; i < M; ++i)
      for (index_t j = 0; j < N; ++j) {
        long double acc = 0;
        for (index_t k = 0; k < K; ++k)
          acc += static_cast<long double>(a(ea[0] == 1 ? 0 : p, i, k)) * b(eb[0] == 1 ? 0 : p, k, j);
        c(p, i, j) = static_cast<T>(acc);
      }
  return c;
}

// Naive 2-D product.
template <class T, class A, class B>
DTensor<T, 2> naive_mm(const A& a, const B& b) {
  const auto full = naive_bmm<T>(a.unsqueeze(0), b.unsqueeze(0));
  return full.select(0, 0).eval();
}

template <class T>
double mm_tol(index_t K) {
  return (std::is_same_v<T, float> ? 2e-6 : 1e-14) * static_cast<double>(K);
}

}  // namespace

TEMPLATE_TEST_CASE("matmul of matrices and transposed views", "[core][matmul]", float, double) {
  using T = TestType;
  // The last two: blocks of B wider than 256 columns (a short K: one block of 600, three of 384).
  for (const auto& [M, K, N] : {std::array<index_t, 3>{1, 1, 1}, {3, 5, 7}, {17, 33, 9}, {64, 128, 40}, {130, 70, 1},
                                {40, 128, 600}, {31, 300, 1000}}) {
    INFO("M " << M << " K " << K << " N " << N);
    const auto a = random_tensor<T, 2>({M, K}, 1);
    const auto b = random_tensor<T, 2>({K, N}, 2);
    const auto ref = naive_mm<T>(a, b);
    require_close(DTensor<T, 2>(matmul(a, b)), ref, mm_tol<T>(K));
    const DTensor<T, 2> at = a.transpose();  // (K, M) stored
    const DTensor<T, 2> bt = b.transpose();
    require_close(DTensor<T, 2>(matmul(at.transpose(), b)), ref, mm_tol<T>(K));
    require_close(DTensor<T, 2>(matmul(a, bt.transpose())), ref, mm_tol<T>(K));
    require_close(DTensor<T, 2>(matmul(at.transpose(), bt.transpose())), ref, mm_tol<T>(K));
    // Into a column-major destination (a transposed view) and accumulating.
    DTensor<T, 2> ct({N, M});
    ct.transpose() = matmul(a, b);
    require_close(ct.transpose(), ref, mm_tol<T>(K));
    DTensor<T, 2> acc(extents_t<2>{M, N}, T(1));
    acc += matmul(a, b);
    acc -= matmul(a, b) ;
    acc -= matmul(a, b);
    DTensor<T, 2> expect = T(1) - ref;
    require_close(acc, expect, mm_tol<T>(K) * 4);
  }
}

TEMPLATE_TEST_CASE("batched and broadcast matmul", "[core][matmul]", float, double) {
  using T = TestType;
  const auto a = random_tensor<T, 3>({5, 6, 7}, 3);
  const auto b = random_tensor<T, 3>({5, 7, 4}, 4);
  require_close(DTensor<T, 3>(matmul(a, b)), naive_bmm<T>(a, b), mm_tol<T>(7));
  // b shared by every batch (rank 2): the folded single-GEMM path.
  const auto w = random_tensor<T, 2>({7, 4}, 5);
  require_close(DTensor<T, 3>(matmul(a, w)), naive_bmm<T>(a, w.unsqueeze(0)), mm_tol<T>(7));
  // a shared by every batch.
  const auto m = random_tensor<T, 2>({6, 7}, 6);
  require_close(DTensor<T, 3>(matmul(m, b)), naive_bmm<T>(m.unsqueeze(0), b), mm_tol<T>(7));
  // Batch axis of extent 1 broadcast.
  const auto b1 = random_tensor<T, 3>({1, 7, 4}, 7);
  require_close(DTensor<T, 3>(matmul(a, b1)), naive_bmm<T>(a, b1), mm_tol<T>(7));
  // Rank 4 with transposed per-batch operands (attention-like q k^T).
  const auto q = random_tensor<T, 4>({2, 3, 5, 8}, 8);
  const auto k = random_tensor<T, 4>({2, 3, 6, 8}, 9);
  const DTensor<T, 4> s = matmul(q, k.transpose());
  REQUIRE(s.extents() == extents_t<4>{2, 3, 5, 6});
  for (index_t i = 0; i < 2; ++i)
    for (index_t h = 0; h < 3; ++h)
      for (index_t r = 0; r < 5; ++r)
        for (index_t c = 0; c < 6; ++c) {
          long double acc = 0;
          for (index_t d = 0; d < 8; ++d) acc += static_cast<long double>(q(i, h, r, d)) * k(i, h, c, d);
          CHECK(samor_test::close(s(i, h, r, c), static_cast<T>(acc), mm_tol<T>(8)));
        }
}

TEST_CASE("matmul with strided operands, expressions and slices of the destination", "[core][matmul]") {
  const auto a = random_tensor<double, 2>({9, 12}, 10);
  const auto b = random_tensor<double, 2>({6, 5}, 11);
  // Every other column of a: no unit stride in either axis after the step.
  auto a_cols = a.slice(1, 0, 12, 2);  // (9, 6), column stride 2
  const auto ref = naive_mm<double>(a_cols, b);
  require_close(DTensor<double, 2>(matmul(a_cols, b)), ref, 1e-12);
  require_close(DTensor<double, 2>(matmul(a_cols.transpose().transpose(), b)), ref, 1e-12);
  // An expression operand is evaluated once.
  const DTensor<double, 2> twice = matmul(a_cols * 2.0, b);
  DTensor<double, 2> ref2 = ref * 2.0;
  require_close(twice, ref2, 1e-12);
  // Into a slice of a larger tensor.
  DTensor<double, 2> big(extents_t<2>{12, 8}, -7.0);
  big.slice(0, 2, 11).slice(1, 1, 6) = matmul(a_cols, b);
  for (index_t i = 0; i < 12; ++i)
    for (index_t j = 0; j < 8; ++j) {
      const bool inside = i >= 2 && i < 11 && j >= 1 && j < 6;
      CHECK(samor_test::close(big(i, j), inside ? ref(i - 2, j - 1) : -7.0, 1e-12));
    }
}

TEST_CASE("matmul into one of its operands is alias-safe", "[core][matmul][alias]") {
  auto c = random_tensor<float, 2>({16, 16}, 12);
  const auto w = random_tensor<float, 2>({16, 16}, 13);
  const auto ref = DTensor<float, 2>(matmul(c, w));
  c = matmul(c, w);
  require_close(c, ref, 1e-4);
  auto d = random_tensor<float, 2>({16, 16}, 14);
  const auto d0 = d;
  d += matmul(d, w);
  DTensor<float, 2> expect = d0 + DTensor<float, 2>(matmul(d0, w));
  require_close(d, expect, 1e-4);
}

TEST_CASE("matmul shape errors", "[core][matmul][errors]") {
  DTensor<float, 2> a({3, 4}), b({5, 6});
  CHECK_THROWS_AS(matmul(a, b), shape_error);
  DTensor<float, 3> x({2, 3, 4}), y({3, 4, 5});
  CHECK_THROWS_AS(matmul(x, y), shape_error);
  DTensor<float, 2> c({3, 7});
  DTensor<float, 2> w({4, 6});
  c = matmul(a, w);  // a tensor takes the product's extents
  CHECK(c.extents() == extents_t<2>{3, 6});
  DTensor<float, 2> wrong({3, 7});
  CHECK_THROWS_AS(wrong += matmul(a, w), shape_error);
}

TEST_CASE("large matmuls are identical for 1 and 2 threads", "[core][matmul][threads]") {
  samor_test::ThreadCountGuard guard;
  const auto a = random_tensor<float, 3>({4, 96, 128}, 15);
  const auto w = random_tensor<float, 2>({128, 80}, 16);
  const auto q = random_tensor<float, 2>({40, 300}, 17);
  const auto r = random_tensor<float, 2>({300, 200}, 18);
  set_num_threads(1);
  const DTensor<float, 3> f1 = matmul(a, w);
  const DTensor<float, 2> g1 = matmul(q, r);
  const DTensor<float, 3> h1 = matmul(a, a.transpose());
  set_num_threads(2);
  const DTensor<float, 3> f2 = matmul(a, w);
  const DTensor<float, 2> g2 = matmul(q, r);
  const DTensor<float, 3> h2 = matmul(a, a.transpose());
  // Thread count may change the GEMM blocking, so compare with a tolerance, and check
  // that a repeat at the same count is bitwise identical.
  require_close(f1, f2, 1e-4);
  require_close(g1, g2, 1e-4);
  require_close(h1, h2, 1e-4);
  const DTensor<float, 2> g3 = matmul(q, r);
  CHECK(samor_test::identical(g2, g3));
  require_close(g2, naive_mm<float>(q, r), 1e-4);
}
