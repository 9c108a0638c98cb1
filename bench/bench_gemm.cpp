// SPDX-License-Identifier: MIT
// C = A * B in float: samor::matmul (Eigen's GEMM underneath, split by samor's pool)
// against Eigen called directly on row-major maps of the same memory. Eigen here is
// single-threaded (samor's target defines EIGEN_DONT_PARALLELIZE); Eigen with its own
// OpenMP threads is bench_gemm_eigen_omp. Shapes: gemm_shapes.hpp. gemm/samor_bf16: the same
// products at matmul_precision bf16; peak: one core's measured FMA and VDPBF16PS peaks;
// attention_pair_products: the small-matrix kernel at the attention ops' per-(b, h) shapes.

#include <benchmark/benchmark.h>

#include <map>
#include <memory>
#include <tuple>

#include <Eigen/Core>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include <samor/core.hpp>

#include "gemm_shapes.hpp"

namespace {

using samor::index_t;
using namespace samor_bench;
using Mat = samor::DTensor<float, 2>;
using Tensor3 = samor::DTensor<float, 3>;
using ERowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using EMap = Eigen::Map<ERowMat, Eigen::Aligned64>;

struct Operands {
  Mat a, b, c;
};
// A and B as stored (transposed storage for the kTN / kNT modes), made once per shape.
Operands& operands(index_t m, index_t k, index_t n, index_t mode) {
  static std::map<std::tuple<index_t, index_t, index_t, index_t>, std::unique_ptr<Operands>> cache;
  auto& p = cache[{m, k, n, mode}];
  if (!p) {
    p = std::make_unique<Operands>(Operands{Mat(mode == kTN ? samor::extents_t<2>{k, m} : samor::extents_t<2>{m, k}),
                                            Mat(mode == kNT ? samor::extents_t<2>{n, k} : samor::extents_t<2>{k, n}),
                                            Mat({m, n})});
    samor::Rng rng(7);
    samor::fill_normal(p->a, rng);
    samor::fill_normal(p->b, rng);
  }
  return *p;
}

void set_counters(benchmark::State& state, index_t m, index_t k, index_t n) {
  state.counters["GFLOP/s"] =
      benchmark::Counter(gemm_flops(m, k, n) * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

void BM_gemm_samor(benchmark::State& state) {
  const index_t m = state.range(0), k = state.range(1), n = state.range(2), mode = state.range(3);
  samor::set_num_threads(static_cast<int>(state.range(4)));
  Operands& op = operands(m, k, n, mode);
  for (auto _ : state) {
    if (mode == kNN)
      op.c = samor::matmul(op.a, op.b);
    else if (mode == kTN)
      op.c = samor::matmul(samor::transpose(op.a), op.b);
    else
      op.c = samor::matmul(op.a, samor::transpose(op.b));
    benchmark::DoNotOptimize(op.c.data());
    benchmark::ClobberMemory();
  }
  set_counters(state, m, k, n);
}

// The same products with matmul_precision bf16 (core/precision.hpp): bfloat16 inputs, float sums.
void BM_gemm_samor_bf16(benchmark::State& state) {
  if (!samor::bf16_matmul_supported()) return state.SkipWithError("this CPU has no AVX512-BF16");
  const samor::MatmulPrecisionScope precision(samor::MatmulPrecision::bf16);
  BM_gemm_samor(state);
}

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
// The measured peak of one core, what model FLOP utilization is reported against: 12
// independent accumulators (enough to cover the latency) of FMA (32 FLOP per zmm instruction)
// or VDPBF16PS (64 FLOP: 32 bf16 products summed pairwise into 16 floats), registers only.
__attribute__((target("avx512f"), noinline)) float fma_peak_loop(long iters, float x) {
  __m512 acc[12];
  for (int j = 0; j < 12; ++j) acc[j] = _mm512_set1_ps(x * static_cast<float>(j));
  const __m512 m = _mm512_set1_ps(0.999999f), a = _mm512_set1_ps(1e-7f);
  for (long i = 0; i < iters; ++i)
    for (int j = 0; j < 12; ++j) acc[j] = _mm512_fmadd_ps(acc[j], m, a);
  for (int j = 1; j < 12; ++j) acc[0] = _mm512_add_ps(acc[0], acc[j]);
  return _mm512_reduce_add_ps(acc[0]);
}
__attribute__((target("avx512f,avx512bw,avx512bf16"), noinline)) float bf16_peak_loop(long iters, float x) {
  __m512 acc[12];
  for (int j = 0; j < 12; ++j) acc[j] = _mm512_set1_ps(x * static_cast<float>(j));
  const __m512bh u = _mm512_cvtne2ps_pbh(_mm512_set1_ps(1e-3f), _mm512_set1_ps(x));
  const __m512bh v = _mm512_cvtne2ps_pbh(_mm512_set1_ps(x), _mm512_set1_ps(1e-3f));
  for (long i = 0; i < iters; ++i)
    for (int j = 0; j < 12; ++j) acc[j] = _mm512_dpbf16_ps(acc[j], u, v);
  for (int j = 1; j < 12; ++j) acc[0] = _mm512_add_ps(acc[0], acc[j]);
  return _mm512_reduce_add_ps(acc[0]);
}

void BM_peak(benchmark::State& state) {
  const bool bf16 = state.range(0) != 0;
  if (!__builtin_cpu_supports("avx512f")) return state.SkipWithError("this CPU has no AVX-512");
  if (bf16 && !samor::bf16_matmul_supported()) return state.SkipWithError("this CPU has no AVX512-BF16");
  constexpr long iters = 1 << 20;
  for (auto _ : state) {
    float x = 1e-3f;
    benchmark::DoNotOptimize(x);  // else the call, a pure function of constants, is hoisted out
    benchmark::DoNotOptimize(bf16 ? bf16_peak_loop(iters, x) : fma_peak_loop(iters, x));
  }
  state.counters["GFLOP/s"] = benchmark::Counter(static_cast<double>(iters) * 12 * (bf16 ? 64 : 32) * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
}
#endif

void BM_gemm_eigen(benchmark::State& state) {
  const index_t m = state.range(0), k = state.range(1), n = state.range(2), mode = state.range(3);
  Operands& op = operands(m, k, n, mode);
  EMap a(op.a.data(), op.a.extent(0), op.a.extent(1));
  EMap b(op.b.data(), op.b.extent(0), op.b.extent(1));
  EMap c(op.c.data(), m, n);
  for (auto _ : state) {
    if (mode == kNN)
      c.noalias() = a * b;
    else if (mode == kTN)
      c.noalias() = a.transpose() * b;
    else
      c.noalias() = a * b.transpose();
    benchmark::DoNotOptimize(op.c.data());
    benchmark::ClobberMemory();
  }
  set_counters(state, m, k, n);
}

// Single-threaded runs report CPU time (robust to a shared machine descheduling the thread),
// two-thread runs wall-clock time.
BENCHMARK(BM_gemm_samor)->Name("gemm/samor")->Apply([](auto* b) { gemm_shapes(b, {1}); });
BENCHMARK(BM_gemm_eigen)->Name("gemm/eigen")->Apply([](auto* b) { gemm_shapes(b, {1}); });
BENCHMARK(BM_gemm_samor)->Name("gemm/samor")->Apply([](auto* b) { gemm_shapes(b, {2}); })->UseRealTime();
BENCHMARK(BM_gemm_samor_bf16)->Name("gemm/samor_bf16")->Apply([](auto* b) { gemm_shapes(b, {1}); });
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
// One core's peak: peak/bf16:0 (FMA, fp32), peak/bf16:1 (VDPBF16PS).
BENCHMARK(BM_peak)->Name("peak")->ArgName("bf16")->Arg(0)->Arg(1);
#endif

// Batched: (kBatches, 24, 32) x (kBatches, 32, 24).
struct Batched {
  Tensor3 a{{kBatches, kBM, kBK}}, b{{kBatches, kBK, kBN}}, c{{kBatches, kBM, kBN}};
  Batched() {
    samor::Rng rng(11);
    samor::fill_normal(a, rng);
    samor::fill_normal(b, rng);
  }
};
Batched& batched() {
  static Batched x;
  return x;
}

void BM_bmm_samor(benchmark::State& state) {
  samor::set_num_threads(static_cast<int>(state.range(0)));
  Batched& x = batched();
  for (auto _ : state) {
    x.c = samor::matmul(x.a, x.b);
    benchmark::DoNotOptimize(x.c.data());
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] = benchmark::Counter(kBatches * gemm_flops(kBM, kBK, kBN) * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
}

void BM_bmm_eigen(benchmark::State& state) {
  Batched& x = batched();
  for (auto _ : state) {
    for (index_t i = 0; i < kBatches; ++i) {
      EMap c(x.c.data() + i * kBM * kBN, kBM, kBN);
      c.noalias() = EMap(x.a.data() + i * kBM * kBK, kBM, kBK) * EMap(x.b.data() + i * kBK * kBN, kBK, kBN);
    }
    benchmark::DoNotOptimize(x.c.data());
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] = benchmark::Counter(kBatches * gemm_flops(kBM, kBK, kBN) * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
}

// The six products of one attention (b, h) pair, forward and backward, as the attention ops
// run them (autograd/attention_ops.hpp): q, k, v and the output gradient are (L x dh) head
// blocks of (L x 3 H dh) rows (H = 4), P and dS (L x L). S = q k^T and dP = dO v^T read a
// transposed view, the others plain or transposed left operands. One thread, in cache.
void BM_attention_pair_products(benchmark::State& state) {
  using samor::detail::MatrixDesc;
  const index_t L = state.range(0), dh = state.range(1), rs = 3 * 4 * dh;
  Mat qkv({L, rs}), g({L, rs}), o({L, rs}), s({L, L});
  samor::Rng rng(13);
  samor::fill_normal(qkv, rng);
  samor::fill_normal(g, rng);
  samor::fill_normal(s, rng);
  const MatrixDesc<const float> q{qkv.data(), L, dh, rs, 1}, k{qkv.data() + 4 * dh, L, dh, rs, 1},
      v{qkv.data() + 8 * dh, L, dh, rs, 1}, dout{g.data(), L, dh, rs, 1}, p{s.data(), L, L, L, 1};
  const MatrixDesc<float> sm{s.data(), L, L, L, 1}, om{o.data(), L, dh, rs, 1};
  for (auto _ : state) {
    samor::detail::gemm_serial<float>(sm, q, k.transposed(), 1.f, false);     // S = q k^T
    samor::detail::gemm_serial<float>(om, p, v, 1.f, false);                  // O = P v
    samor::detail::gemm_serial<float>(sm, dout, v.transposed(), 1.f, false);  // dP = dO v^T
    samor::detail::gemm_serial<float>(om, p.transposed(), dout, 1.f, true);   // dv += P^T dO
    samor::detail::gemm_serial<float>(om, p, k, 1.f, true);                   // dq += dS k
    samor::detail::gemm_serial<float>(om, p.transposed(), q, 1.f, true);      // dk += dS^T q
    benchmark::DoNotOptimize(o.data());
    benchmark::DoNotOptimize(s.data());
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] =
      benchmark::Counter(6 * gemm_flops(L, dh, L) * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}
// The reference configuration's spatial (24 joints) and temporal (16 steps) pairs, `small`'s
// at the main job's median rig (57 joints) and its temporal ones.
BENCHMARK(BM_attention_pair_products)->Name("attention_pair_products")->ArgNames({"L", "dh"})
    ->Args({24, 32})->Args({16, 32})->Args({57, 16})->Args({16, 16});

BENCHMARK(BM_bmm_samor)->Name("bmm/samor")->ArgName("threads")->Arg(1);
BENCHMARK(BM_bmm_eigen)->Name("bmm/eigen")->ArgName("threads")->Arg(1);
BENCHMARK(BM_bmm_samor)->Name("bmm/samor")->ArgName("threads")->Arg(2)->UseRealTime();

}  // namespace
