// SPDX-License-Identifier: MIT
// Element-wise expressions: samor's assignment layer against a hand-written loop over raw
// pointers (same flags, auto-vectorized by the compiler) and Eigen arrays.
//
//   fma   c = a * b + d          bytes: 3 reads + 1 write per element
//   exp   c = exp(a)             bytes: 1 read + 1 write
//   gelu  c = gelu(a) (erf form) bytes: 1 read + 1 write
//   bias  y = x + bias, x (N, 512), bias (512)
//
// Sizes are element counts of the result: 4K, 64K, 1M, 16M floats. Every benchmark sets
// samor's thread count (second argument); the hand loops and Eigen are single-threaded.

#include <benchmark/benchmark.h>

#include <cmath>
#include <cstddef>
#include <map>
#include <memory>

#include <Eigen/Core>
#include <unsupported/Eigen/SpecialFunctions>

#include <samor/core.hpp>

namespace {

using samor::index_t;
using Vec = samor::DTensor<float, 1>;
using Mat = samor::DTensor<float, 2>;
using EArr = Eigen::Map<Eigen::ArrayXf, Eigen::Aligned64>;
using ERowArr = Eigen::Map<Eigen::Array<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>, Eigen::Aligned64>;
using ERow = Eigen::Map<Eigen::Array<float, 1, Eigen::Dynamic>, Eigen::Aligned64>;

constexpr index_t kBiasWidth = 512;

// Inputs are made once per size and shared by every benchmark of that size.
struct Inputs {
  Vec a, b, d, c;
  Mat x, y;
  Vec bias;
  explicit Inputs(index_t n)
      : a({n}), b({n}), d({n}), c({n}), x({n / kBiasWidth, kBiasWidth}), y({n / kBiasWidth, kBiasWidth}),
        bias({kBiasWidth}) {
    samor::Rng rng(42);
    samor::fill_uniform(a, rng, -3.0, 3.0);
    samor::fill_uniform(b, rng, -3.0, 3.0);
    samor::fill_uniform(d, rng, -3.0, 3.0);
    samor::fill_uniform(x, rng, -3.0, 3.0);
    samor::fill_uniform(bias, rng, -3.0, 3.0);
  }
};
Inputs& inputs(index_t n) {
  static std::map<index_t, std::unique_ptr<Inputs>> cache;
  auto& p = cache[n];
  if (!p) p = std::make_unique<Inputs>(n);
  return *p;
}

enum class Impl { samor, hand, eigen };

inline float gelu_scalar(float v) { return 0.5f * v * (1.0f + std::erf(v * 0.70710678118654752440f)); }

template <Impl I>
void BM_fma(benchmark::State& state) {
  const index_t n = state.range(0);
  samor::set_num_threads(static_cast<int>(state.range(1)));
  Inputs& in = inputs(n);
  for (auto _ : state) {
    if constexpr (I == Impl::samor) {
      in.c = in.a * in.b + in.d;
    } else if constexpr (I == Impl::hand) {
      const float* __restrict a = in.a.data();
      const float* __restrict b = in.b.data();
      const float* __restrict d = in.d.data();
      float* __restrict c = in.c.data();
      for (index_t i = 0; i < n; ++i) c[i] = a[i] * b[i] + d[i];
    } else {
      EArr c(in.c.data(), n);
      c = EArr(in.a.data(), n) * EArr(in.b.data(), n) + EArr(in.d.data(), n);
    }
    benchmark::DoNotOptimize(in.c.data());
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(state.iterations() * n * 4 * static_cast<index_t>(sizeof(float)));
}

template <Impl I>
void BM_exp(benchmark::State& state) {
  const index_t n = state.range(0);
  samor::set_num_threads(static_cast<int>(state.range(1)));
  Inputs& in = inputs(n);
  for (auto _ : state) {
    if constexpr (I == Impl::samor) {
      in.c = samor::exp(in.a);
    } else if constexpr (I == Impl::hand) {
      const float* __restrict a = in.a.data();
      float* __restrict c = in.c.data();
      for (index_t i = 0; i < n; ++i) c[i] = std::exp(a[i]);
    } else {
      EArr c(in.c.data(), n);
      c = EArr(in.a.data(), n).exp();
    }
    benchmark::DoNotOptimize(in.c.data());
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(state.iterations() * n * 2 * static_cast<index_t>(sizeof(float)));
}

template <Impl I>
void BM_gelu(benchmark::State& state) {
  const index_t n = state.range(0);
  samor::set_num_threads(static_cast<int>(state.range(1)));
  Inputs& in = inputs(n);
  for (auto _ : state) {
    if constexpr (I == Impl::samor) {
      in.c = samor::gelu(in.a);
    } else if constexpr (I == Impl::hand) {
      const float* __restrict a = in.a.data();
      float* __restrict c = in.c.data();
      for (index_t i = 0; i < n; ++i) c[i] = gelu_scalar(a[i]);
    } else {
      EArr c(in.c.data(), n);
      const EArr a(in.a.data(), n);
      c = 0.5f * a * (1.0f + (a * 0.70710678118654752440f).erf());
    }
    benchmark::DoNotOptimize(in.c.data());
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(state.iterations() * n * 2 * static_cast<index_t>(sizeof(float)));
}

template <Impl I>
void BM_bias(benchmark::State& state) {
  const index_t n = state.range(0);
  const index_t rows = n / kBiasWidth;
  samor::set_num_threads(static_cast<int>(state.range(1)));
  Inputs& in = inputs(n);
  for (auto _ : state) {
    if constexpr (I == Impl::samor) {
      in.y = in.x + in.bias;
    } else if constexpr (I == Impl::hand) {
      const float* __restrict x = in.x.data();
      const float* __restrict bias = in.bias.data();
      float* __restrict y = in.y.data();
      for (index_t r = 0; r < rows; ++r)
        for (index_t j = 0; j < kBiasWidth; ++j) y[r * kBiasWidth + j] = x[r * kBiasWidth + j] + bias[j];
    } else {
      ERowArr y(in.y.data(), rows, kBiasWidth);
      y = ERowArr(in.x.data(), rows, kBiasWidth).rowwise() + ERow(in.bias.data(), kBiasWidth);
    }
    benchmark::DoNotOptimize(in.y.data());
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(state.iterations() * (2 * n + kBiasWidth) * static_cast<index_t>(sizeof(float)));
}

// Arguments: {elements, samor threads}. Single-threaded at every size (CPU time, which on a
// shared machine does not count time the thread was descheduled); two samor threads at the
// sizes above its parallel grain, measured in wall-clock time.
void sizes_1t(benchmark::internal::Benchmark* b) {
  b->ArgNames({"n", "threads"});
  for (index_t n : {index_t{1} << 12, index_t{1} << 16, index_t{1} << 20, index_t{1} << 24}) b->Args({n, 1});
}
void sizes_2t(benchmark::internal::Benchmark* b) {
  b->ArgNames({"n", "threads"});
  for (index_t n : {index_t{1} << 20, index_t{1} << 24}) b->Args({n, 2});
}

#define SAMOR_EW_BENCH(OP)                                                                      \
  BENCHMARK(BM_##OP<Impl::samor>)->Name(#OP "/samor")->Apply(sizes_1t);                         \
  BENCHMARK(BM_##OP<Impl::hand>)->Name(#OP "/hand")->Apply(sizes_1t);                           \
  BENCHMARK(BM_##OP<Impl::eigen>)->Name(#OP "/eigen")->Apply(sizes_1t);                         \
  BENCHMARK(BM_##OP<Impl::samor>)->Name(#OP "/samor")->Apply(sizes_2t)->UseRealTime();

SAMOR_EW_BENCH(fma)
SAMOR_EW_BENCH(exp)
SAMOR_EW_BENCH(gelu)
SAMOR_EW_BENCH(bias)
#undef SAMOR_EW_BENCH

}  // namespace
