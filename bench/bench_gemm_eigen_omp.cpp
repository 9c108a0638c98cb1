// SPDX-License-Identifier: MIT
// The multi-threaded GEMM baseline: Eigen alone (no samor, so no EIGEN_DONT_PARALLELIZE),
// compiled with -fopenmp and parallelized by Eigen itself (Eigen::setNbThreads). Same
// shapes and counters as bench_gemm (gemm_shapes.hpp). The batched product, whose single
// products are too small for Eigen to split, runs its batch loop under `omp parallel for`.

#include <benchmark/benchmark.h>

#include <cstdint>
#include <map>
#include <memory>
#include <random>
#include <tuple>

#include <Eigen/Core>

#include "gemm_shapes.hpp"

#ifdef EIGEN_DONT_PARALLELIZE
#error "bench_gemm_eigen_omp must be built without EIGEN_DONT_PARALLELIZE (do not link samor)"
#endif
#ifndef _OPENMP
#error "bench_gemm_eigen_omp needs OpenMP"
#endif

namespace {

using namespace samor_bench;
using ERowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using EMap = Eigen::Map<ERowMat>;

ERowMat random_matrix(std::int64_t rows, std::int64_t cols, std::mt19937& gen) {
  std::normal_distribution<float> dist;
  ERowMat x(rows, cols);
  for (Eigen::Index i = 0; i < x.size(); ++i) x.data()[i] = dist(gen);
  return x;
}

struct Operands {
  ERowMat a, b, c;
};
Operands& operands(std::int64_t m, std::int64_t k, std::int64_t n, std::int64_t mode) {
  static std::map<std::tuple<std::int64_t, std::int64_t, std::int64_t, std::int64_t>, std::unique_ptr<Operands>> cache;
  auto& p = cache[{m, k, n, mode}];
  if (!p) {
    std::mt19937 gen(7);
    p = std::make_unique<Operands>();
    p->a = mode == kTN ? random_matrix(k, m, gen) : random_matrix(m, k, gen);
    p->b = mode == kNT ? random_matrix(n, k, gen) : random_matrix(k, n, gen);
    p->c = ERowMat::Zero(m, n);
  }
  return *p;
}

void BM_gemm_eigen_omp(benchmark::State& state) {
  const std::int64_t m = state.range(0), k = state.range(1), n = state.range(2), mode = state.range(3);
  Eigen::setNbThreads(static_cast<int>(state.range(4)));
  Operands& op = operands(m, k, n, mode);
  for (auto _ : state) {
    if (mode == kNN)
      op.c.noalias() = op.a * op.b;
    else if (mode == kTN)
      op.c.noalias() = op.a.transpose() * op.b;
    else
      op.c.noalias() = op.a * op.b.transpose();
    benchmark::DoNotOptimize(op.c.data());
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] =
      benchmark::Counter(gemm_flops(m, k, n) * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_gemm_eigen_omp)->Name("gemm/eigen_omp")->Apply([](auto* b) { gemm_shapes(b, {2}); })->UseRealTime();

void BM_bmm_eigen_omp(benchmark::State& state) {
  const int threads = static_cast<int>(state.range(0));
  Eigen::setNbThreads(1);  // the batch loop is the parallel one
  std::mt19937 gen(11);
  ERowMat a = random_matrix(kBatches * kBM, kBK, gen), b = random_matrix(kBatches * kBK, kBN, gen);
  ERowMat c = ERowMat::Zero(kBatches * kBM, kBN);
  for (auto _ : state) {
#pragma omp parallel for num_threads(threads) schedule(static)
    for (std::int64_t i = 0; i < kBatches; ++i) {
      EMap ci(c.data() + i * kBM * kBN, kBM, kBN);
      ci.noalias() = EMap(a.data() + i * kBM * kBK, kBM, kBK) * EMap(b.data() + i * kBK * kBN, kBK, kBN);
    }
    benchmark::DoNotOptimize(c.data());
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] = benchmark::Counter(kBatches * gemm_flops(kBM, kBK, kBN) * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_bmm_eigen_omp)->Name("bmm/eigen_omp")->ArgName("threads")->Arg(2)->UseRealTime();

}  // namespace
