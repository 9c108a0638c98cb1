// SPDX-License-Identifier: MIT
#pragma once
// The GEMM shapes shared by bench_gemm (samor and single-threaded Eigen) and
// bench_gemm_eigen_omp (Eigen with its OpenMP parallelism): square products and the
// products of the reference benchmark configuration (DESIGN.md: B*T*... rows of d = 128
// features, feed-forward 4d = 512, QKV 3d = 384) with their backward forms.

#include <benchmark/benchmark.h>

#include <cstdint>
#include <initializer_list>

namespace samor_bench {

// C (m x n) = op(A) (m x k) * op(B) (k x n).
enum GemmMode : std::int64_t {
  kNN = 0,  // A stored m x k, B stored k x n
  kTN = 1,  // A^T B: A stored k x m (a transpose view)
  kNT = 2,  // A B^T: B stored n x k (a transpose view)
};

inline double gemm_flops(std::int64_t m, std::int64_t k, std::int64_t n) { return 2.0 * double(m) * double(n) * double(k); }

// Arguments {m, k, n, mode, threads} for the given thread counts.
inline void gemm_shapes(benchmark::internal::Benchmark* b, std::initializer_list<std::int64_t> threads) {
  b->ArgNames({"m", "k", "n", "mode", "threads"});
  for (std::int64_t t : threads) {
    for (std::int64_t s : {64, 128, 256, 512, 1024}) b->Args({s, s, s, kNN, t});
    b->Args({6144, 128, 512, kNN, t});   // x W1: d -> 4d
    b->Args({6144, 512, 128, kNN, t});   // x W2: 4d -> d
    b->Args({6144, 128, 384, kNN, t});   // x Wqkv
    b->Args({6144, 128, 128, kNN, t});   // x Wo
    b->Args({128, 6144, 512, kTN, t});   // dW1 = x^T dy
    b->Args({6144, 512, 128, kNT, t});   // (6144x512) B^T with B stored 128x512
    b->Args({6144, 128, 384, kNT, t});   // x Wqkv^T as the linear layers store W (out x in)
    b->Args({6144, 128, 512, kNT, t});   // x W1^T
  }
}

// Attention-like batched product: 16 * 64 batches of (24 x 32) * (32 x 24).
inline constexpr std::int64_t kBatches = 16 * 64, kBM = 24, kBK = 32, kBN = 24;

}  // namespace samor_bench
