// SPDX-License-Identifier: MIT
// C = A * B in float: samor::matmul (Eigen's GEMM underneath, split by samor's pool)
// against Eigen called directly on row-major maps of the same memory. Eigen here is
// single-threaded (samor's target defines EIGEN_DONT_PARALLELIZE); Eigen with its own
// OpenMP threads is bench_gemm_eigen_omp. Shapes: gemm_shapes.hpp.

#include <benchmark/benchmark.h>

#include <map>
#include <memory>
#include <tuple>

#include <Eigen/Core>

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

BENCHMARK(BM_bmm_samor)->Name("bmm/samor")->ArgName("threads")->Arg(1);
BENCHMARK(BM_bmm_eigen)->Name("bmm/eigen")->ArgName("threads")->Arg(1);
BENCHMARK(BM_bmm_samor)->Name("bmm/samor")->ArgName("threads")->Arg(2)->UseRealTime();

}  // namespace
