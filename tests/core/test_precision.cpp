// SPDX-License-Identifier: MIT
// The matmul precision (core/precision.hpp) and the bfloat16 kernel
// (core/detail/sbgemm_avx512bf16.hpp): every product at bf16 against a naive loop in long double
// over the bf16-rounded inputs (what the kernel must compute, within float summation error) and
// against the unrounded product (within bfloat16's own bound), on shapes on both sides of each
// block edge (6-row strips, 64-column panels, 256-column, 264-row and 512-deep blocks, odd depths),
// operands in place and transposed, =, += and -=, a bias, 1 and 2 threads. On a CPU without
// AVX512-BF16 the products must stay exactly fp32.

#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include "../test_util.hpp"

using namespace samor;
using samor_test::random_tensor;

namespace {

#if defined(SAMOR_HAS_BF16_KERNEL)
float bf16_rounded(float x) { return detail::bf16::bf16_to_float(detail::bf16::round_to_bf16(x)); }
std::uint16_t bf16_bits(float x) { return detail::bf16::round_to_bf16(x); }
#endif

struct Case {
  index_t M, K, N;
};
// Each is too large for the small-matrix kernel (which stays fp32 at either precision).
const Case cases[] = {
    {5, 7, 300},   {7, 65, 63},   {13, 300, 77},  {6, 64, 257},   {193, 513, 65},
    {270, 33, 70}, {31, 1030, 300}, {600, 5, 40}, {1, 200, 300},  {2000, 64, 1},
    {9, 300, 900},  // blocks of B wider than 256 columns (a short K), three of them
};

}  // namespace

TEST_CASE("precision: names, the scope, bfloat16 rounding to nearest even", "[core][precision]") {
  CHECK(parse_matmul_precision("fp32") == MatmulPrecision::fp32);
  CHECK(parse_matmul_precision("bf16") == MatmulPrecision::bf16);
  CHECK(to_string(MatmulPrecision::bf16) == "bf16");
  CHECK_THROWS_WITH(parse_matmul_precision("fp16"), Catch::Contains("'fp16'") && Catch::Contains("expected fp32 or bf16"));
  CHECK(matmul_precision() == MatmulPrecision::fp32);
  {
    const MatmulPrecisionScope scope(MatmulPrecision::bf16);
    CHECK(matmul_precision() == MatmulPrecision::bf16);
    CHECK(effective_matmul_precision() == (bf16_matmul_supported() ? MatmulPrecision::bf16 : MatmulPrecision::fp32));
  }
  CHECK(matmul_precision() == MatmulPrecision::fp32);
  CHECK(effective_matmul_precision() == MatmulPrecision::fp32);
#if defined(SAMOR_HAS_BF16_KERNEL)
  CHECK(bf16_bits(1.0f) == 0x3F80);
  CHECK(bf16_bits(-2.0f) == 0xC000);
  CHECK(bf16_bits(1.0f + 0x1p-8f) == 0x3F80);      // halfway: to the even neighbour below
  CHECK(bf16_bits(1.0f + 3 * 0x1p-8f) == 0x3F82);  // halfway: to the even neighbour above
  CHECK(bf16_bits(1.0f + 0x1p-8f + 0x1p-20f) == 0x3F81);  // above halfway: up
  CHECK(bf16_bits(std::numeric_limits<float>::max()) == 0x7F80);  // rounds to infinity, as the hardware
  CHECK(bf16_bits(std::numeric_limits<float>::infinity()) == 0x7F80);
  CHECK(bf16_bits(-0.0f) == 0x8000);
  CHECK(std::isnan(bf16_rounded(std::numeric_limits<float>::quiet_NaN())));
  CHECK(bf16_rounded(0.1f) == 0.10009765625f);
#endif
}

TEST_CASE("precision: bf16 products are the bf16-rounded inputs' products summed in float", "[core][precision]") {
  if (!bf16_matmul_supported()) {
    WARN("this CPU has no AVX512-BF16: checking that bf16 products stay exactly fp32");
    const auto a = random_tensor<float, 2>({40, 70}, 1), b = random_tensor<float, 2>({70, 90}, 2);
    const DTensor<float, 2> c32 = matmul(a, b);
    const MatmulPrecisionScope scope(MatmulPrecision::bf16);
    const DTensor<float, 2> c16 = matmul(a, b);
    CHECK(std::memcmp(c32.data(), c16.data(), sizeof(float) * static_cast<std::size_t>(c32.size())) == 0);
    return;
  }
#if defined(SAMOR_HAS_BF16_KERNEL)
  const MatmulPrecisionScope scope(MatmulPrecision::bf16);
  std::uint64_t seed = 100;
  for (const Case& cs : cases) {
    for (int layout = 0; layout < 4; ++layout) {  // bit 0: A is a transposed view, bit 1: B is
      const bool ta = layout & 1, tb = layout & 2;
      const auto a_store = random_tensor<float, 2>(ta ? extents_t<2>{cs.K, cs.M} : extents_t<2>{cs.M, cs.K}, ++seed);
      const auto b_store = random_tensor<float, 2>(tb ? extents_t<2>{cs.N, cs.K} : extents_t<2>{cs.K, cs.N}, ++seed);
      const auto c0 = random_tensor<float, 2>({cs.M, cs.N}, ++seed);
      const auto bias = random_tensor<float, 1>({cs.N}, ++seed);
      // A (M x K) and B (K x N) as values, exact and rounded to bfloat16.
      std::vector<double> ae(static_cast<std::size_t>(cs.M * cs.K)), ar(ae.size());
      std::vector<double> be(static_cast<std::size_t>(cs.K * cs.N)), br(be.size());
      for (index_t i = 0; i < cs.M; ++i)
        for (index_t k = 0; k < cs.K; ++k) {
          const float x = ta ? a_store(k, i) : a_store(i, k);
          ae[static_cast<std::size_t>(i * cs.K + k)] = x;
          ar[static_cast<std::size_t>(i * cs.K + k)] = bf16_rounded(x);
        }
      for (index_t k = 0; k < cs.K; ++k)
        for (index_t j = 0; j < cs.N; ++j) {
          const float y = tb ? b_store(j, k) : b_store(k, j);
          be[static_cast<std::size_t>(k * cs.N + j)] = y;
          br[static_cast<std::size_t>(k * cs.N + j)] = bf16_rounded(y);
        }
      // Per element: the product of the rounded inputs, of the exact ones, and sum |a b|.
      std::vector<double> rounded(static_cast<std::size_t>(cs.M * cs.N)), exact(rounded.size()), mag(rounded.size());
      for (index_t i = 0; i < cs.M; ++i)
        for (index_t j = 0; j < cs.N; ++j) {
          long double r = 0, e = 0, m = 0;
          for (index_t k = 0; k < cs.K; ++k) {
            const auto ik = static_cast<std::size_t>(i * cs.K + k), kj = static_cast<std::size_t>(k * cs.N + j);
            r += static_cast<long double>(ar[ik]) * br[kj];
            e += static_cast<long double>(ae[ik]) * be[kj];
            m += std::abs(static_cast<long double>(ae[ik]) * be[kj]);
          }
          const auto at = static_cast<std::size_t>(i * cs.N + j);
          rounded[at] = static_cast<double>(r);
          exact[at] = static_cast<double>(e);
          mag[at] = static_cast<double>(m);
        }
      for (int threads : {1, 2}) {
        set_num_threads(threads);
        // c = c0_scale c0 + sign a b (+ bias): the worst error against the rounded inputs' product,
        // and against the exact one, each relative to |c0| + sum |a b| (+ |bias|).
        auto check = [&](const DTensor<float, 2>& c, double c0_scale, double sign, bool with_bias) {
          double worst_rounded = 0, worst_exact = 0;
          for (index_t i = 0; i < cs.M; ++i)
            for (index_t j = 0; j < cs.N; ++j) {
              const auto at = static_cast<std::size_t>(i * cs.N + j);
              const double base = c0_scale * c0(i, j) + (with_bias ? bias(j) : 0.0);
              const double scale = std::abs(c0_scale * c0(i, j)) + mag[at] + (with_bias ? std::abs(bias(j)) : 0.0) + 1e-30;
              worst_rounded = std::max(worst_rounded, std::abs(c(i, j) - (base + sign * rounded[at])) / scale);
              worst_exact = std::max(worst_exact, std::abs(c(i, j) - (base + sign * exact[at])) / scale);
            }
          CAPTURE(threads, cs.M, cs.K, cs.N, ta, tb, c0_scale, sign, with_bias, worst_rounded, worst_exact);
          CHECK(worst_rounded < 1e-6 * (1 + std::sqrt(static_cast<double>(cs.K))));  // float sums of exact products
          CHECK(worst_exact < 0x1p-7);  // each input within 2^-8 (relative), each product within 2 x 2^-8
          CHECK(worst_exact > 1e-5);    // and the inputs were rounded: bf16 ran
        };
        DTensor<float, 2> c(c0);
        auto run = [&](auto op) {
          if (ta && tb) op(c, matmul(transpose(a_store), transpose(b_store)));
          else if (ta) op(c, matmul(transpose(a_store), b_store));
          else if (tb) op(c, matmul(a_store, transpose(b_store)));
          else op(c, matmul(a_store, b_store));
        };
        run([](auto& dst, auto&& prod) { dst = prod; });
        check(c, 0, 1, false);
        c = c0;
        run([](auto& dst, auto&& prod) { dst += prod; });
        check(c, 1, 1, false);
        c = c0;
        run([](auto& dst, auto&& prod) { dst -= prod; });
        check(c, 1, -1, false);
        // A linear layer's bias, added in the same pass (gemm_serial's col_bias).
        const auto at = ta ? detail::MatrixDesc<const float>{a_store.data(), cs.M, cs.K, 1, cs.M}
                           : detail::MatrixDesc<const float>{a_store.data(), cs.M, cs.K, cs.K, 1};
        const auto bt = tb ? detail::MatrixDesc<const float>{b_store.data(), cs.K, cs.N, 1, cs.K}
                           : detail::MatrixDesc<const float>{b_store.data(), cs.K, cs.N, cs.N, 1};
        detail::gemm_parallel<float>({c.data(), cs.M, cs.N, cs.N, 1}, at, bt, 1.f, false, bias.data());
        check(c, 0, 1, true);
      }
    }
  }
  set_num_threads(1);
#endif
}

TEST_CASE("precision: a batched product and a small one at bf16", "[core][precision]") {
  if (!bf16_matmul_supported()) return;  // the case above says so
  const MatmulPrecisionScope scope(MatmulPrecision::bf16);
  // A batch of (M x K)(K x N): each matrix as the 2-D product at bf16.
  const auto a = random_tensor<float, 3>({3, 70, 90}, 7), b = random_tensor<float, 3>({3, 90, 80}, 8);
  const DTensor<float, 3> c = matmul(a, b);
  for (index_t p = 0; p < 3; ++p) {
    const DTensor<float, 2> one = matmul(a.select(0, p), b.select(0, p));
    for (index_t i = 0; i < 70; ++i)
      for (index_t j = 0; j < 80; ++j) REQUIRE(c(p, i, j) == one(i, j));
  }
  // Small products (the small-matrix kernel) stay fp32, bit for bit.
  const auto x = random_tensor<float, 2>({16, 16}, 9), y = random_tensor<float, 2>({16, 16}, 10);
  const DTensor<float, 2> s16 = matmul(x, y);
  set_matmul_precision(MatmulPrecision::fp32);
  const DTensor<float, 2> s32 = matmul(x, y);
  set_matmul_precision(MatmulPrecision::bf16);
  CHECK(std::memcmp(s16.data(), s32.data(), sizeof(float) * 256) == 0);
}
