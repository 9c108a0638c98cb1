// SPDX-License-Identifier: MIT
// The matrix products as the examples and benchmarks compile them (-march=native): on an
// AVX-512 machine that is the blocked kernel of core/detail/sgemm_avx512.hpp and the
// small-matrix AVX-512 kernel, which the other test executables (portable flags) never run.
// Every case is checked against a naive loop in long double: shapes on both sides of each
// block edge (6-row strips, 64-column panels, 256-column and 512-deep blocks), operands
// read in place and packed (transposed views), =, += and -=, batches, and 1 and 2 threads.

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <samor/autograd.hpp>

#include "../test_util.hpp"

using namespace samor;
using samor_test::random_tensor;

namespace {

// The product a b (any strides) in long double, as doubles (M x N, row-major).
template <class A, class B>
std::vector<double> naive_product(const A& a, const B& b) {
  const index_t M = a.extents()[0], K = a.extents()[1], N = b.extents()[1];
  std::vector<double> ref(static_cast<std::size_t>(M * N));
  for (index_t i = 0; i < M; ++i)
    for (index_t j = 0; j < N; ++j) {
      long double acc = 0;
      for (index_t k = 0; k < K; ++k) acc += static_cast<long double>(a(i, k)) * b(k, j);
      ref[static_cast<std::size_t>(i * N + j)] = static_cast<double>(acc);
    }
  return ref;
}

// max |c - (c0_scale c0 + sign ab)| / (1 + |that|) over all elements.
template <class C>
double worst_error(const C& c, const std::vector<double>& ab, double c0_scale, const DTensor<float, 2>& c0, double sign) {
  const index_t M = c0.extents()[0], N = c0.extents()[1];
  double worst = 0;
  for (index_t i = 0; i < M; ++i)
    for (index_t j = 0; j < N; ++j) {
      const double ref = c0_scale * c0(i, j) + sign * ab[static_cast<std::size_t>(i * N + j)];
      worst = std::max(worst, std::abs(static_cast<double>(c(i, j)) - ref) / (1.0 + std::abs(ref)));
    }
  return worst;
}

struct Case {
  index_t M, K, N;
};

// Shapes around every blocking edge of the AVX-512 kernel plus the model's own shapes.
const Case cases[] = {
    {1, 1, 1},     {5, 7, 3},      {6, 64, 64},    {7, 65, 63},    {13, 300, 77},  {31, 128, 512},
    {32, 128, 512}, {48, 96, 130},  {191, 33, 257}, {193, 513, 65}, {200, 1030, 70}, {384, 128, 384},
    {97, 17, 600},  {600, 5, 40},   {12, 2000, 24}, {250, 64, 1},   {1, 200, 300},
};

}  // namespace

// [long]: the long-double references take minutes at -O0 under ASan; the sanitizer build runs
// the two cases below instead.
TEST_CASE("native matmul: every layout and blocking edge against a naive loop", "[native][matmul][long]") {
#if defined(__AVX512F__)
  INFO("the AVX-512 kernels are compiled in");
#else
  WARN("this compiler/CPU has no AVX-512: the portable kernels are what runs here");
#endif
  for (int threads : {1, 2}) {
    set_num_threads(threads);
    std::uint64_t seed = 11;
    for (const Case& cs : cases) {
      for (int layout = 0; layout < 4; ++layout) {  // bit 0: A is a transposed view, bit 1: B is
        const bool ta = layout & 1, tb = layout & 2;
        const auto a_store = random_tensor<float, 2>(ta ? extents_t<2>{cs.K, cs.M} : extents_t<2>{cs.M, cs.K}, ++seed);
        const auto b_store = random_tensor<float, 2>(tb ? extents_t<2>{cs.N, cs.K} : extents_t<2>{cs.K, cs.N}, ++seed);
        const auto c0 = random_tensor<float, 2>({cs.M, cs.N}, ++seed);
        const auto check = [&](auto&& a, auto&& b) {
          CAPTURE(threads, cs.M, cs.K, cs.N, ta, tb);
          const std::vector<double> ab = naive_product(a, b);
          const double tol = 4e-7 * static_cast<double>(cs.K) + 1e-6;
          DTensor<float, 2> c = c0;
          c = matmul(a, b);
          CHECK(worst_error(c, ab, 0.0, c0, 1.0) <= tol);
          c = c0;
          c += matmul(a, b);
          CHECK(worst_error(c, ab, 1.0, c0, 1.0) <= tol);
          c = c0;
          c -= matmul(a, b);
          CHECK(worst_error(c, ab, 1.0, c0, -1.0) <= tol);
          // A column-major destination (the product is computed transposed).
          DTensor<float, 2> ct = transpose(c0).eval();
          auto cv = transpose(ct);
          cv = matmul(a, b);
          CHECK(worst_error(cv, ab, 0.0, c0, 1.0) <= tol);
        };
        if (ta && tb)
          check(transpose(a_store), transpose(b_store));
        else if (ta)
          check(transpose(a_store), b_store);
        else if (tb)
          check(a_store, transpose(b_store));
        else
          check(a_store, b_store);
      }
    }
  }
  set_num_threads(1);
}

TEST_CASE("native matmul: small products with B a transposed column block, as attention's q k^T", "[native][matmul]") {
  // B = (a column block of a wider row-major matrix)^T: the small-matrix kernel packs it by
  // 16 x 16 register tiles. Shapes cover every register count of C's rows (N up to 64), the
  // row blocks' remainders (6 and 8 rows), partial tiles in both directions, and A row-major
  // or transposed. The wider matrix's other columns are NaN: reading one poisons the result.
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::uint64_t seed = 40;
  for (const index_t M : {1, 5, 7, 13, 24, 31})
    for (const index_t K : {1, 16, 17, 33, 64})
      for (const index_t N : {1, 15, 16, 24, 40, 57, 64}) {
        CAPTURE(M, K, N);
        const auto a = random_tensor<float, 2>({M, K}, ++seed);
        const DTensor<float, 2> at = transpose(a).eval();  // (K, M) stored
        const auto wide = random_tensor<float, 2>({N, K + 7}, ++seed);
        DTensor<float, 2> poisoned(extents_t<2>{N, K + 7}, nan);
        poisoned.slice(1, 3, 3 + K) = wide.slice(1, 3, 3 + K);
        const auto b = transpose(poisoned.slice(1, 3, 3 + K));  // (K, N), unit row stride
        const std::vector<double> ab = naive_product(a, transpose(wide.slice(1, 3, 3 + K)));
        const auto c0 = random_tensor<float, 2>({M, N}, ++seed);
        const double tol = 4e-7 * static_cast<double>(K) + 1e-6;
        auto all_finite = [](const DTensor<float, 2>& c) {
          for (index_t i = 0; i < c.size(); ++i)
            if (!std::isfinite(c.data()[i])) return false;
          return true;
        };
        DTensor<float, 2> c = matmul(a, b);
        CHECK(all_finite(c));
        CHECK(worst_error(c, ab, 0.0, c0, 1.0) <= tol);
        c = matmul(transpose(at), b);
        CHECK(all_finite(c));
        CHECK(worst_error(c, ab, 0.0, c0, 1.0) <= tol);
        c = c0;
        c += matmul(a, b);
        CHECK(all_finite(c));
        CHECK(worst_error(c, ab, 1.0, c0, 1.0) <= tol);
      }
}

TEST_CASE("native matmul: batched products and the folded x * W path", "[native][matmul]") {
  for (int threads : {1, 2}) {
    set_num_threads(threads);
    const auto x = random_tensor<float, 3>({4, 70, 130}, 3);  // (batch, M, K)
    const auto w = random_tensor<float, 2>({90, 130}, 4);     // (N, K): y = x w^T
    const auto bb = random_tensor<float, 3>({4, 130, 33}, 5);  // per-batch B
    DTensor<float, 3> y({4, 70, 90}), z({4, 70, 33});
    y = matmul(x, transpose(w));
    z = matmul(x, bb);
    double worst_y = 0, worst_z = 0;
    for (index_t p = 0; p < 4; ++p)
      for (index_t i = 0; i < 70; ++i) {
        for (index_t j = 0; j < 90; ++j) {
          long double acc = 0;
          for (index_t k = 0; k < 130; ++k) acc += static_cast<long double>(x(p, i, k)) * w(j, k);
          worst_y = std::max(worst_y, std::abs(static_cast<double>(y(p, i, j) - acc)) / (1.0 + std::abs(double(acc))));
        }
        for (index_t j = 0; j < 33; ++j) {
          long double acc = 0;
          for (index_t k = 0; k < 130; ++k) acc += static_cast<long double>(x(p, i, k)) * bb(p, k, j);
          worst_z = std::max(worst_z, std::abs(static_cast<double>(z(p, i, j) - acc)) / (1.0 + std::abs(double(acc))));
        }
      }
    CAPTURE(threads);
    CHECK(worst_y <= 1e-4);
    CHECK(worst_z <= 1e-4);
  }
  set_num_threads(1);
}

TEST_CASE("native matmul: results do not depend on the run, only on the thread count", "[native][matmul]") {
  const auto a = random_tensor<float, 2>({300, 700}, 8);
  const auto b = random_tensor<float, 2>({700, 333}, 9);
  for (int threads : {1, 2}) {
    set_num_threads(threads);
    const DTensor<float, 2> first = matmul(a, b).eval();
    const DTensor<float, 2> second = matmul(a, b).eval();
    bool same = true;
    for (index_t i = 0; i < first.size(); ++i) same = same && first.data()[i] == second.data()[i];
    CHECK(same);
  }
  set_num_threads(1);
}

TEST_CASE("native linear: the bias is added in the GEMM's store, once", "[native][matmul]") {
  // Shapes for each path: the small-matrix kernel, the blocked kernel with one and with
  // several 512-deep blocks (the bias must be added with the first only) and 256-column
  // blocks, C read in place (<= 24 rows), and the K split of two threads (K >= 8 max(M, N)).
  const Case shapes[] = {{5, 7, 3}, {70, 130, 90}, {193, 1030, 300}, {24, 600, 70}, {12, 2000, 24}};
  for (int threads : {1, 2}) {
    set_num_threads(threads);
    std::uint64_t seed = 100;
    for (const Case& cs : shapes) {
      const auto x = random_tensor<float, 2>({cs.K, cs.M}, ++seed);  // stored transposed: x^T is a strided view
      Parameter<float, 2> w({cs.N + 2, cs.K});  // rows 1..N are used
      Parameter<float, 1> bias({cs.N + 1});      // entries 1..N
      w.value = random_tensor<float, 2>({cs.N + 2, cs.K}, ++seed);
      bias.value = random_tensor<float, 1>({cs.N + 1}, ++seed);
      Tape<float> tape;
      auto X = tape.constant(x);
      auto W = slice(tape.parameter(w), 0, 1, cs.N + 1);  // (N, K), a view with rows K apart
      auto Bv = slice(tape.parameter(bias), 0, 1, cs.N + 1);
      const auto y = linear(transpose(X), W, Bv).value().eval();  // (M, N)
      double worst = 0;
      for (index_t i = 0; i < cs.M; ++i)
        for (index_t j = 0; j < cs.N; ++j) {
          long double acc = bias.value(j + 1);
          for (index_t k = 0; k < cs.K; ++k) acc += static_cast<long double>(x(k, i)) * w.value(j + 1, k);
          worst = std::max(worst, std::abs(static_cast<double>(y(i, j) - acc)) / (1.0 + std::abs(double(acc))));
        }
      CAPTURE(threads, cs.M, cs.K, cs.N);
      CHECK(worst <= 4e-7 * static_cast<double>(cs.K) + 1e-6);
    }
  }
  set_num_threads(1);
}
