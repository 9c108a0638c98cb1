// SPDX-License-Identifier: MIT
// Reductions: softmax along the last axis (samor vs a hand loop: max, exp-sum, scale) and
// sums along the last axis and along axis 0 (samor vs a hand loop vs Eigen rowwise /
// colwise sums). Bytes counted: the input read plus the output written.
// Single-threaded unless the benchmark's threads argument says otherwise.

#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <memory>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include <samor/core.hpp>

namespace {

using samor::index_t;
using Mat = samor::DTensor<float, 2>;
using Vec = samor::DTensor<float, 1>;
using ERowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using EMap = Eigen::Map<const ERowMat, Eigen::Aligned64>;

struct Inputs {
  Mat x, y;
  Vec rows, cols;
  Inputs(index_t r, index_t c) : x({r, c}), y({r, c}), rows({r}), cols({c}) {
    samor::Rng rng(3);
    samor::fill_normal(x, rng, 0.0, 2.0);
  }
};
Inputs& inputs(index_t r, index_t c) {
  static std::map<std::pair<index_t, index_t>, std::unique_ptr<Inputs>> cache;
  auto& p = cache[{r, c}];
  if (!p) p = std::make_unique<Inputs>(r, c);
  return *p;
}

// The plain loop one would write: max, exp and sum, scale by the reciprocal.
void softmax_rows_hand(const float* __restrict x, float* __restrict y, index_t rows, index_t n) {
  for (index_t r = 0; r < rows; ++r) {
    const float* p = x + r * n;
    float* q = y + r * n;
    float m = -std::numeric_limits<float>::infinity();
    for (index_t j = 0; j < n; ++j) m = std::max(m, p[j]);
    float total = 0.0f;
    for (index_t j = 0; j < n; ++j) {
      q[j] = std::exp(p[j] - m);
      total += q[j];
    }
    const float inv = 1.0f / total;
    for (index_t j = 0; j < n; ++j) q[j] *= inv;
  }
}

enum class Impl { samor, samor_local, hand, hand_alloc, eigen };

// Arguments: {rows, cols, samor threads}.
template <Impl I>
void BM_softmax(benchmark::State& state) {
  const index_t rows = state.range(0), n = state.range(1);
  samor::set_num_threads(static_cast<int>(state.range(2)));
  Inputs& in = inputs(rows, n);
  for (auto _ : state) {
    if constexpr (I == Impl::samor) {
      in.y = samor::softmax(in.x, -1);  // the result replaces y's buffer
      benchmark::DoNotOptimize(in.y.data());
    } else if constexpr (I == Impl::samor_local) {
      auto y = samor::softmax(in.x, -1);  // a result that dies each iteration
      benchmark::DoNotOptimize(y.data());
    } else if constexpr (I == Impl::hand) {
      softmax_rows_hand(in.x.data(), in.y.data(), rows, n);
      benchmark::DoNotOptimize(in.y.data());
    } else {
      // As samor's API does: a fresh zero-filled result per call (a diagnostic baseline).
      Mat out({rows, n});
      softmax_rows_hand(in.x.data(), out.data(), rows, n);
      benchmark::DoNotOptimize(out.data());
    }
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(state.iterations() * 2 * rows * n * static_cast<index_t>(sizeof(float)));
}

// Sum along the last axis. The hand loop keeps 64 independent partial sums (4 AVX-512
// registers' worth), so the compiler vectorizes it without reassociating.
template <Impl I>
void BM_sum_last(benchmark::State& state) {
  const index_t rows = state.range(0), n = state.range(1);
  samor::set_num_threads(static_cast<int>(state.range(2)));
  Inputs& in = inputs(rows, n);
  for (auto _ : state) {
    if constexpr (I == Impl::samor) {
      in.rows = samor::sum(in.x, -1);
    } else if constexpr (I == Impl::hand) {
      const float* __restrict x = in.x.data();
      float* __restrict out = in.rows.data();
      constexpr index_t L = 64;
      for (index_t r = 0; r < rows; ++r) {
        const float* p = x + r * n;
        float acc[L] = {};
        index_t j = 0;
        for (; j + L <= n; j += L)
          for (index_t l = 0; l < L; ++l) acc[l] += p[j + l];
        float total = 0.0f;
        for (index_t l = 0; l < L; ++l) total += acc[l];
        for (; j < n; ++j) total += p[j];
        out[r] = total;
      }
    } else {
      Eigen::Map<Eigen::VectorXf, Eigen::Aligned64> out(in.rows.data(), rows);
      out.noalias() = EMap(in.x.data(), rows, n).rowwise().sum();
    }
    benchmark::DoNotOptimize(in.rows.data());
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(state.iterations() * (rows * n + rows) * static_cast<index_t>(sizeof(float)));
}

// Sum along axis 0 (over rows, one result per column).
template <Impl I>
void BM_sum_first(benchmark::State& state) {
  const index_t rows = state.range(0), n = state.range(1);
  samor::set_num_threads(static_cast<int>(state.range(2)));
  Inputs& in = inputs(rows, n);
  for (auto _ : state) {
    if constexpr (I == Impl::samor) {
      in.cols = samor::sum(in.x, 0);
    } else if constexpr (I == Impl::hand) {
      const float* __restrict x = in.x.data();
      float* __restrict out = in.cols.data();
      for (index_t j = 0; j < n; ++j) out[j] = 0.0f;
      for (index_t r = 0; r < rows; ++r)
        for (index_t j = 0; j < n; ++j) out[j] += x[r * n + j];
    } else {
      Eigen::Map<Eigen::RowVectorXf, Eigen::Aligned64> out(in.cols.data(), n);
      out.noalias() = EMap(in.x.data(), rows, n).colwise().sum();
    }
    benchmark::DoNotOptimize(in.cols.data());
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(state.iterations() * (rows * n + n) * static_cast<index_t>(sizeof(float)));
}

constexpr index_t kAttnRows = 16 * 64 * 4, kJ = 24;  // attention scores over the joints

// Single-threaded runs report CPU time, two-thread runs (samor only) wall-clock time.
void softmax_args(benchmark::internal::Benchmark* b, index_t threads) {
  b->ArgNames({"rows", "n", "threads"});
  b->Args({kAttnRows, kJ, threads})->Args({4096, 512, threads});
}
void sum_args(benchmark::internal::Benchmark* b, index_t threads) {
  b->ArgNames({"rows", "n", "threads"});
  b->Args({4096, 512, threads});
}

BENCHMARK(BM_softmax<Impl::samor>)->Name("softmax/samor")->Apply([](auto* b) { softmax_args(b, 1); });
BENCHMARK(BM_softmax<Impl::samor_local>)->Name("softmax/samor_local")->Apply([](auto* b) { softmax_args(b, 1); });
BENCHMARK(BM_softmax<Impl::hand>)->Name("softmax/hand")->Apply([](auto* b) { softmax_args(b, 1); });
BENCHMARK(BM_softmax<Impl::hand_alloc>)->Name("softmax/hand_alloc")->Apply([](auto* b) { softmax_args(b, 1); });
BENCHMARK(BM_softmax<Impl::samor>)->Name("softmax/samor")->Apply([](auto* b) { softmax_args(b, 2); })->UseRealTime();
BENCHMARK(BM_sum_last<Impl::samor>)->Name("sum_last/samor")->Apply([](auto* b) { sum_args(b, 1); });
BENCHMARK(BM_sum_last<Impl::hand>)->Name("sum_last/hand")->Apply([](auto* b) { sum_args(b, 1); });
BENCHMARK(BM_sum_last<Impl::eigen>)->Name("sum_last/eigen")->Apply([](auto* b) { sum_args(b, 1); });
BENCHMARK(BM_sum_last<Impl::samor>)->Name("sum_last/samor")->Apply([](auto* b) { sum_args(b, 2); })->UseRealTime();
BENCHMARK(BM_sum_first<Impl::samor>)->Name("sum_first/samor")->Apply([](auto* b) { sum_args(b, 1); });
BENCHMARK(BM_sum_first<Impl::hand>)->Name("sum_first/hand")->Apply([](auto* b) { sum_args(b, 1); });
BENCHMARK(BM_sum_first<Impl::eigen>)->Name("sum_first/eigen")->Apply([](auto* b) { sum_args(b, 1); });
BENCHMARK(BM_sum_first<Impl::samor>)->Name("sum_first/samor")->Apply([](auto* b) { sum_args(b, 2); })->UseRealTime();

}  // namespace
