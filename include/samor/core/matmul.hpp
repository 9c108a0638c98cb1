// SPDX-License-Identifier: MIT
#pragma once
// matmul(a, b): (..., M, K) x (..., K, N) -> (..., M, N), written straight into the
// destination: float products on AVX-512 targets through samor's blocked kernel
// (core/detail/sgemm_avx512.hpp), small products through a register-tiled kernel, the rest
// through Eigen's GEMM; at matmul_precision() bf16 (core/precision.hpp) the float products
// that are not small through the bfloat16 kernel (core/detail/sbgemm_avx512bf16.hpp). Batch
// axes broadcast (NumPy rules); a batch that only a shares (b of rank 2, the usual x * W)
// folds into one large GEMM. Transposed operands are views (transpose(w)), mapped to Eigen's
// column-major layout without copies. Large products are split across the thread pool by rows
// (or columns) of the destination, one single-threaded GEMM per part, so the
// result depends only on the thread count.

#include <algorithm>
#include <string>
#include <type_traits>
#include <vector>

#include <Eigen/Core>

// Before the kernels: the single header keeps one copy of it, outside their #if.
#include <samor/core/detail/gemm_blocking.hpp>

#if defined(__AVX512F__)
#include <immintrin.h>

#include <samor/core/detail/sgemm_avx512.hpp>
#endif

#include <samor/core/detail/sbgemm_avx512bf16.hpp>
#include <samor/core/elementwise.hpp>
#include <samor/core/functors.hpp>
#include <samor/core/precision.hpp>
#include <samor/core/simd.hpp>
#include <samor/core/tensor.hpp>
#include <samor/core/threads.hpp>

namespace samor {

/// Multiply-add count above which a single GEMM is split across threads.
inline constexpr index_t parallel_gemm_grain = index_t{1} << 18;

namespace detail {

// A matrix inside some memory: rows x cols with strides rs, cs (elements).
template <class T>
struct MatrixDesc {
  T* p;
  index_t rows, cols, rs, cs;
  MatrixDesc transposed() const { return {p, cols, rows, cs, rs}; }
  bool unit_cols() const { return cs == 1 || cols == 1; }
  bool unit_rows() const { return rs == 1 || rows == 1; }
};

template <class T>
using EigenRowMajor = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <class T>
using EigenColMajor = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor>;
using EigenStride = Eigen::OuterStride<>;

// Calls f with an Eigen map of m: row-major when its columns are unit-stride,
// column-major when its rows are. Needs one of the two (see pack_if_strided).
template <class T, class F>
void with_eigen_map(const MatrixDesc<const T>& m, F&& f) {
  if (m.unit_cols() && !(m.cols == 1 && m.rows > 1 && m.rs == 1)) {
    f(Eigen::Map<const EigenRowMajor<T>, Eigen::Unaligned, EigenStride>(
        m.p, m.rows, m.cols, EigenStride(std::max(m.rs, m.cols))));
  } else {
    f(Eigen::Map<const EigenColMajor<T>, Eigen::Unaligned, EigenStride>(
        m.p, m.rows, m.cols, EigenStride(std::max(m.cs, m.rows))));
  }
}

// Limits of the small-matrix kernel: B (K x N) fits a 16 KiB stack buffer once packed and
// the product is too small for Eigen's blocking (packing, kernel set-up) to pay off.
inline constexpr index_t small_gemm_max_n = 64, small_gemm_max_k = 64, small_gemm_max_work = index_t{1} << 16;

template <class T>
bool use_small_gemm(index_t m, index_t n, index_t k) {
  return simd::vectorizable_v<T> && n <= small_gemm_max_n && k <= small_gemm_max_k && m * n * k <= small_gemm_max_work;
}

// ROWS rows of C starting at i0: C[i0 + r, :] (+)= alpha * A[i0 + r, :] * Bp (added when
// accumulate, else written), with Bp the packed (K x NP) copy of B, NP a multiple of the
// register width, zero padded.
template <int ROWS, class T>
void gemm_small_rows(const MatrixDesc<T>& c, const MatrixDesc<const T>& a, const T* bp, index_t np, index_t i0,
                     T alpha, bool accumulate) {
  using B = simd::batch<T>;
  constexpr index_t W = static_cast<index_t>(B::size);
  const index_t N = c.cols, K = a.cols;
  const T* ar[ROWS];
  for (int r = 0; r < ROWS; ++r) ar[r] = a.p + (i0 + r) * a.rs;
  for (index_t jb = 0; jb < np; jb += W) {
    B acc[ROWS];
    for (int r = 0; r < ROWS; ++r) acc[r] = B(T(0));
    for (index_t k = 0; k < K; ++k) {
      const B bv = B::load_aligned(bp + k * np + jb);
      for (int r = 0; r < ROWS; ++r) acc[r] = xsimd::fma(B(ar[r][k * a.cs]), bv, acc[r]);
    }
    const index_t w = std::min(W, N - jb);
    for (int r = 0; r < ROWS; ++r) {
      T* cr = c.p + (i0 + r) * c.rs + jb;
      if (w == W) {
        const B v = acc[r] * B(alpha);
        (accumulate ? B::load_unaligned(cr) + v : v).store_unaligned(cr);
      } else {
        alignas(64) T lanes[B::size];
        acc[r].store_aligned(lanes);
        for (index_t j = 0; j < w; ++j) cr[j] = alpha * lanes[j] + (accumulate ? cr[j] : T(0));
      }
    }
  }
}

#if defined(__AVX512F__)
#define SAMOR_UNROLL _Pragma("GCC unroll 16")
// AVX-512 float form: ROWS rows x CB registers of 16 columns of C accumulate in registers
// (8 or more independent FMA chains hide the FMA latency); B is read in place (row stride
// brs, unit columns) and the last register of a row is a masked load / store, so nothing
// is padded.
template <int ROWS, int CB, bool AUnit>
void sgemm_small_rows_avx512(const MatrixDesc<float>& c, const MatrixDesc<const float>& a, const float* b,
                             index_t brs, index_t i0, float alpha, bool accumulate) {
  const index_t N = c.cols, K = a.cols;
  const index_t acs = AUnit ? 1 : a.cs;
  const float* ar[ROWS];
  SAMOR_UNROLL
  for (int r = 0; r < ROWS; ++r) ar[r] = a.p + (i0 + r) * a.rs;
  const index_t wl = N - 16 * (CB - 1);  // columns in the last register, 1..16
  const __mmask16 ml = static_cast<__mmask16>((1u << wl) - 1u);
  __m512 acc[ROWS][CB];
  SAMOR_UNROLL
  for (int r = 0; r < ROWS; ++r) {
    SAMOR_UNROLL
    for (int q = 0; q < CB; ++q) acc[r][q] = _mm512_setzero_ps();
  }
  for (index_t k = 0; k < K; ++k) {
    const float* bk = b + k * brs;
    __m512 bv[CB];
    SAMOR_UNROLL
    for (int q = 0; q + 1 < CB; ++q) bv[q] = _mm512_loadu_ps(bk + 16 * q);
    bv[CB - 1] = _mm512_maskz_loadu_ps(ml, bk + 16 * (CB - 1));
    SAMOR_UNROLL
    for (int r = 0; r < ROWS; ++r) {
      const __m512 av = _mm512_set1_ps(ar[r][k * acs]);
      SAMOR_UNROLL
      for (int q = 0; q < CB; ++q) acc[r][q] = _mm512_fmadd_ps(av, bv[q], acc[r][q]);
    }
  }
  const __m512 va = _mm512_set1_ps(alpha);
  SAMOR_UNROLL
  for (int r = 0; r < ROWS; ++r) {
    float* cr = c.p + (i0 + r) * c.rs;
    float* cl = cr + 16 * (CB - 1);
    if (accumulate) {
      SAMOR_UNROLL
      for (int q = 0; q + 1 < CB; ++q)
        _mm512_storeu_ps(cr + 16 * q, _mm512_fmadd_ps(acc[r][q], va, _mm512_loadu_ps(cr + 16 * q)));
      _mm512_mask_storeu_ps(cl, ml, _mm512_fmadd_ps(acc[r][CB - 1], va, _mm512_maskz_loadu_ps(ml, cl)));
    } else {
      SAMOR_UNROLL
      for (int q = 0; q + 1 < CB; ++q) _mm512_storeu_ps(cr + 16 * q, _mm512_mul_ps(acc[r][q], va));
      _mm512_mask_storeu_ps(cl, ml, _mm512_mul_ps(acc[r][CB - 1], va));
    }
  }
}
template <int CB, bool AUnit>
void sgemm_small_avx512_cb(const MatrixDesc<float>& c, const MatrixDesc<const float>& a, const float* b, index_t brs,
                           float alpha, bool accumulate) {
  // 8 to 24 accumulators: enough independent FMA chains for the latency of both pipes, with the
  // row pointers, B's registers and a broadcast still in the 32 registers (measured: 6 rows for
  // two registers of columns 1.5-1.9x 4 rows; 12 rows for one register no better than 8).
  constexpr int ROWS = CB == 1 ? 8 : CB == 2 ? 6 : CB == 3 ? 8 : 6;
  const index_t M = c.rows;
  index_t i = 0;
  for (; i + ROWS <= M; i += ROWS) sgemm_small_rows_avx512<ROWS, CB, AUnit>(c, a, b, brs, i, alpha, accumulate);
  for (; i + 2 <= M; i += 2) sgemm_small_rows_avx512<2, CB, AUnit>(c, a, b, brs, i, alpha, accumulate);
  for (; i < M; ++i) sgemm_small_rows_avx512<1, CB, AUnit>(c, a, b, brs, i, alpha, accumulate);
}
template <bool AUnit>
void sgemm_small_avx512(const MatrixDesc<float>& c, const MatrixDesc<const float>& a, const float* b, index_t brs,
                        float alpha, bool accumulate) {
  switch ((c.cols + 15) / 16) {
    case 1: sgemm_small_avx512_cb<1, AUnit>(c, a, b, brs, alpha, accumulate); break;
    case 2: sgemm_small_avx512_cb<2, AUnit>(c, a, b, brs, alpha, accumulate); break;
    case 3: sgemm_small_avx512_cb<3, AUnit>(c, a, b, brs, alpha, accumulate); break;
    default: sgemm_small_avx512_cb<4, AUnit>(c, a, b, brs, alpha, accumulate); break;
  }
}

// dst (cols x rows, row stride dst_rs) = the transpose of src (rows x cols, row stride src_rs,
// unit columns), 16 x 16 tiles through registers: what a transposed view of B (k^T in q k^T)
// is packed with. A tile's missing rows are zeros and its missing columns are not stored, so
// nothing outside either matrix is read or written.
inline void transpose_pack_avx512(const float* src, index_t src_rs, index_t rows, index_t cols, float* dst,
                                  index_t dst_rs) {
  for (index_t r0 = 0; r0 < rows; r0 += 16) {
    const index_t nr = std::min<index_t>(16, rows - r0);
    const __mmask16 row_mask = static_cast<__mmask16>((1u << nr) - 1u);  // the tile's rows: dst's columns
    for (index_t c0 = 0; c0 < cols; c0 += 16) {
      const index_t nc = std::min<index_t>(16, cols - c0);
      const __mmask16 col_mask = static_cast<__mmask16>((1u << nc) - 1u);
      __m512 r[16], t[16];
      SAMOR_UNROLL
      for (int i = 0; i < 16; ++i)
        r[i] = i < nr ? _mm512_maskz_loadu_ps(col_mask, src + (r0 + i) * src_rs + c0) : _mm512_setzero_ps();
      // Pairs of rows interleaved, then quadruples: r[4 i + j] holds, in its 128-bit lane L, the
      // elements of column 4 L + j of rows 4 i .. 4 i + 3.
      SAMOR_UNROLL
      for (int i = 0; i < 8; ++i) {
        t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
        t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
      }
      SAMOR_UNROLL
      for (int i = 0; i < 4; ++i) {
        r[4 * i] = _mm512_shuffle_ps(t[4 * i], t[4 * i + 2], _MM_SHUFFLE(1, 0, 1, 0));
        r[4 * i + 1] = _mm512_shuffle_ps(t[4 * i], t[4 * i + 2], _MM_SHUFFLE(3, 2, 3, 2));
        r[4 * i + 2] = _mm512_shuffle_ps(t[4 * i + 1], t[4 * i + 3], _MM_SHUFFLE(1, 0, 1, 0));
        r[4 * i + 3] = _mm512_shuffle_ps(t[4 * i + 1], t[4 * i + 3], _MM_SHUFFLE(3, 2, 3, 2));
      }
      // Then the lanes: column j's four lanes come from r[j], r[4 + j], r[8 + j], r[12 + j].
      SAMOR_UNROLL
      for (int j = 0; j < 4; ++j) {
        const __m512 u0 = _mm512_shuffle_f32x4(r[j], r[4 + j], 0x88), u1 = _mm512_shuffle_f32x4(r[j], r[4 + j], 0xDD);
        const __m512 u2 = _mm512_shuffle_f32x4(r[8 + j], r[12 + j], 0x88),
                     u3 = _mm512_shuffle_f32x4(r[8 + j], r[12 + j], 0xDD);
        t[j] = _mm512_shuffle_f32x4(u0, u2, 0x88);
        t[8 + j] = _mm512_shuffle_f32x4(u0, u2, 0xDD);
        t[4 + j] = _mm512_shuffle_f32x4(u1, u3, 0x88);
        t[12 + j] = _mm512_shuffle_f32x4(u1, u3, 0xDD);
      }
      SAMOR_UNROLL
      for (int j = 0; j < 16; ++j)
        if (j < nc) _mm512_mask_storeu_ps(dst + (c0 + j) * dst_rs + r0, row_mask, t[j]);
    }
  }
}
#undef SAMOR_UNROLL
#endif

// C (unit column stride) = alpha * A * B, or += when accumulate, for small products (see
// use_small_gemm), any strides of A and B: B is packed once where it is a transposed view (by
// register transposes on AVX-512), then a few rows of C at a time stay in registers.
template <class T>
void gemm_small(const MatrixDesc<T>& c, const MatrixDesc<const T>& a, const MatrixDesc<const T>& b, T alpha,
                bool accumulate) {
  constexpr index_t W = simd::width<T>;
  const index_t M = c.rows, N = c.cols, K = a.cols;
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    alignas(64) float packed[small_gemm_max_k * small_gemm_max_n];
    const float* bb = b.p;
    index_t brs = b.rs;
    if (!(b.cs == 1 || N == 1)) {  // a transposed view: pack B into (K x N) row-major
      if (b.rs == 1) {  // B^T is row-major (N x K): 16 x 16 tiles through registers
        transpose_pack_avx512(b.p, b.cs, N, K, packed, N);
      } else {
        for (index_t k = 0; k < K; ++k)
          for (index_t j = 0; j < N; ++j) packed[k * N + j] = b.p[k * b.rs + j * b.cs];
      }
      bb = packed;
      brs = N;
    }
    if (a.cs == 1 || K == 1)
      sgemm_small_avx512<true>(c, a, bb, brs, alpha, accumulate);
    else
      sgemm_small_avx512<false>(c, a, bb, brs, alpha, accumulate);
    return;
  }
#endif
  const index_t np = (N + W - 1) / W * W;
  alignas(64) T bp[small_gemm_max_k * ((small_gemm_max_n + W - 1) / W * W)];
  for (index_t k = 0; k < K; ++k) {
    T* dst = bp + k * np;
    const T* src = b.p + k * b.rs;
    if (b.cs == 1) {
      for (index_t j = 0; j < N; ++j) dst[j] = src[j];
    } else {
      for (index_t j = 0; j < N; ++j) dst[j] = src[j * b.cs];
    }
    for (index_t j = N; j < np; ++j) dst[j] = T(0);
  }
  index_t i = 0;
  for (; i + 4 <= M; i += 4) gemm_small_rows<4>(c, a, bp, np, i, alpha, accumulate);
  switch (M - i) {
    case 3: gemm_small_rows<3>(c, a, bp, np, i, alpha, accumulate); break;
    case 2: gemm_small_rows<2>(c, a, bp, np, i, alpha, accumulate); break;
    case 1: gemm_small_rows<1>(c, a, bp, np, i, alpha, accumulate); break;
    default: break;
  }
}

// C[i, :] += bias for every row i of C.
template <class T>
void add_column_bias(const MatrixDesc<T>& c, const T* bias) {
  for (index_t i = 0; i < c.rows; ++i) {
    T* cr = c.p + i * c.rs;
    if (c.cs == 1) {
      for (index_t j = 0; j < c.cols; ++j) cr[j] += bias[j];  // vectorized
    } else {
      for (index_t j = 0; j < c.cols; ++j) cr[j * c.cs] += bias[j];
    }
  }
}

// One matrix triple: C = alpha A B (+ C when accumulate) (+ col_bias (N) on every row, when
// given), through the small-matrix kernel, samor's AVX-512 kernel or Eigen.
template <class T>
void gemm_serial(const MatrixDesc<T>& c, const MatrixDesc<const T>& a, const MatrixDesc<const T>& b, T alpha,
                 bool accumulate, const T* col_bias = nullptr) {
#if defined(SAMOR_HAS_BF16_KERNEL)
  if constexpr (std::is_same_v<T, float>) {
    // bf16 products (core/precision.hpp): everything but the small ones.
    if (effective_matmul_precision() == MatmulPrecision::bf16 && (c.cs == 1 || c.cols == 1) &&
        !use_small_gemm<T>(c.rows, c.cols, a.cols)) {
      bf16::sbgemm(c.rows, c.cols, a.cols, alpha, a.p, a.rs, a.cs, b.p, b.rs, b.cs, accumulate, c.p, c.rs, col_bias);
      return;
    }
  }
#endif
  if constexpr (simd::vectorizable_v<T>) {
    if (use_small_gemm<T>(c.rows, c.cols, a.cols) && (c.cs == 1 || c.cols == 1)) {
      gemm_small(c, a, b, alpha, accumulate);
      if (col_bias) add_column_bias(c, col_bias);
      return;
    }
  }
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    // Eigen does better only where B must be transposed while packing and there are too
    // few rows of C to repay it.
    if ((c.cs == 1 || c.cols == 1) && !(b.cs != 1 && b.cols > 1 && c.rows < 32)) {
      avx512::sgemm(c.rows, c.cols, a.cols, alpha, a.p, a.rs, a.cs, b.p, b.rs, b.cs, accumulate, c.p, c.rs,
                    col_bias);
      return;
    }
  }
#endif
  Eigen::Map<EigenRowMajor<T>, Eigen::Unaligned, EigenStride> cm(c.p, c.rows, c.cols,
                                                                   EigenStride(std::max(c.rs, c.cols)));
  with_eigen_map(a, [&](const auto& am) {
    with_eigen_map(b, [&](const auto& bm) {
      if (accumulate)
        cm.noalias() += alpha * (am * bm);
      else
        cm.noalias() = alpha * (am * bm);
    });
  });
  if (col_bias) add_column_bias(c, col_bias);
}

// Splits one GEMM by rows (or, when there are few, by columns) of C across threads.
template <class T>
void gemm_parallel(const MatrixDesc<T>& c, const MatrixDesc<const T>& a, const MatrixDesc<const T>& b, T alpha,
                   bool accumulate, const T* col_bias = nullptr) {
  const index_t work = c.rows * c.cols * a.cols;
  const index_t threads = num_threads();
  if (threads == 1 || work < parallel_gemm_grain) {
    gemm_serial(c, a, b, alpha, accumulate, col_bias);
    return;
  }
  const index_t K = a.cols;
  if (K >= 8 * std::max(c.rows, c.cols) && c.rows * c.cols <= (index_t{1} << 20)) {
    // A long inner extent and a small C (weight gradients, x^T g over many rows): split K,
    // so that each thread packs only its share of the operands; thread 0 writes C, the others
    // their own partial products, summed into C afterwards in a fixed order.
    const index_t parts = threads;
    // The partial products' buffers, kept by the calling thread across calls (a training
    // step makes dozens of these products; each allocation was a page-faulting mmap).
    // (Workers reach it through this reference: by name they would see their own instance.)
    thread_local std::vector<AlignedBuffer<T>> caller_partials;
    std::vector<AlignedBuffer<T>>& partial = caller_partials;
    if (partial.size() < static_cast<std::size_t>(parts - 1)) partial.resize(static_cast<std::size_t>(parts - 1));
    for (index_t p = 1; p < parts; ++p) {
      auto& buf = partial[static_cast<std::size_t>(p - 1)];
      if (buf.size() < c.rows * c.cols) buf = AlignedBuffer<T>(c.rows * c.cols, uninitialized);
    }
    parallel_for(parts, 1, [&](index_t p0, index_t p1) {
      for (index_t p = p0; p < p1; ++p) {
        const index_t k0 = K * p / parts, k1 = K * (p + 1) / parts;
        const MatrixDesc<const T> ap{a.p + k0 * a.cs, a.rows, k1 - k0, a.rs, a.cs};
        const MatrixDesc<const T> bp{b.p + k0 * b.rs, k1 - k0, b.cols, b.rs, b.cs};
        if (p == 0) {
          gemm_serial(c, ap, bp, alpha, accumulate, col_bias);
        } else {
          gemm_serial<T>({partial[static_cast<std::size_t>(p - 1)].data(), c.rows, c.cols, c.cols, 1}, ap, bp,
                         alpha, false);
        }
      }
    });
    for (index_t p = 1; p < parts; ++p) {
      const T* buf = partial[static_cast<std::size_t>(p - 1)].data();
      for (index_t i = 0; i < c.rows; ++i) {
        T* cr = c.p + i * c.rs;
        const T* pr = buf + i * c.cols;
        if (c.cs == 1) {
          for (index_t j = 0; j < c.cols; ++j) cr[j] += pr[j];  // vectorized
        } else {
          for (index_t j = 0; j < c.cols; ++j) cr[j * c.cs] += pr[j];
        }
      }
    }
    return;
  }
  if (c.rows >= 16 * threads || c.rows >= c.cols) {
    parallel_for(c.rows, 8, [&](index_t r0, index_t r1) {
      gemm_serial<T>({c.p + r0 * c.rs, r1 - r0, c.cols, c.rs, c.cs},
                     {a.p + r0 * a.rs, r1 - r0, a.cols, a.rs, a.cs}, b, alpha, accumulate, col_bias);
    });
  } else {
    parallel_for(c.cols, 16, [&](index_t c0, index_t c1) {
      gemm_serial<T>({c.p + c0 * c.cs, c.rows, c1 - c0, c.rs, c.cs}, a,
                     {b.p + c0 * b.cs, b.rows, c1 - c0, b.rs, b.cs}, alpha, accumulate,
                     col_bias ? col_bias + c0 : nullptr);
    });
  }
}

template <class X>
using matmul_operand_t = std::conditional_t<strided_tensor<X>, stored_t<X>,
                                            Tensor<value_type_t<X>, shape_type_t<X>>>;

template <class SA, class SB>
struct matmul_shape {
  static constexpr std::size_t RA = SA::rank, RB = SB::rank;
  static_assert(RA >= 2 && RB >= 2, "samor::matmul: both operands need rank >= 2 (use unsqueeze for vectors)");
  static constexpr index_t KA = SA::static_extents[RA - 1], KB = SB::static_extents[RB - 2];
  static_assert(KA == dynamic || KB == dynamic || KA == KB,
                "samor::matmul: the inner extents differ ((..., M, K) x (..., K, N))");
  static constexpr std::size_t BA = RA - 2, BB = RB - 2;
  static constexpr std::size_t R = (BA > BB ? BA : BB) + 2;
  static constexpr extents_t<R> compute() {
    extents_t<R> e{};
    for (std::size_t i = 0; i + 2 < R; ++i) {
      const std::size_t pa = (R - 2) - BA, pb = (R - 2) - BB;
      const index_t x = i < pa ? 1 : SA::static_extents[i - pa];
      const index_t y = i < pb ? 1 : SB::static_extents[i - pb];
      const index_t z = broadcast_extent(x, y);
      e[i] = z == -2 ? dynamic : z;
    }
    e[R - 2] = SA::static_extents[RA - 2];
    e[R - 1] = SB::static_extents[RB - 1];
    return e;
  }
  static constexpr extents_t<R> value = compute();
  using type = shape_from_array<value>;
};

}  // namespace detail

/// The product of two (batched) matrices; a computation evaluated into its
/// destination by assignment (`c = matmul(a, b)`, `c += matmul(a, b)`, `c -= ...`).
template <class A, class B>
class MatmulExpr : public ComputationTag {
  using AD = std::remove_cvref_t<A>;
  using BD = std::remove_cvref_t<B>;
  static_assert(std::is_same_v<value_type_t<AD>, value_type_t<BD>>,
                "samor::matmul: the operands have different element types");
  static_assert(std::is_same_v<value_type_t<AD>, float> || std::is_same_v<value_type_t<AD>, double>,
                "samor::matmul: float and double only");

 public:
  using value_type = value_type_t<AD>;
  using shape_type = typename detail::matmul_shape<shape_type_t<AD>, shape_type_t<BD>>::type;
  static constexpr std::size_t rank = shape_type::rank;

  MatmulExpr(A a, B b) : a_(std::forward<A>(a)), b_(std::forward<B>(b)) {
    constexpr std::size_t RA = AD::rank, RB = BD::rank;
    const auto ea = a_.extents();
    const auto eb = b_.extents();
    if (ea[RA - 1] != eb[RB - 2])
      throw shape_error("samor::matmul: inner extents differ: " + shape_string(ea) + " x " + shape_string(eb));
    extents_t<RA - 2> ba{};
    extents_t<RB - 2> bb{};
    for (std::size_t i = 0; i + 2 < RA; ++i) ba[i] = ea[i];
    for (std::size_t i = 0; i + 2 < RB; ++i) bb[i] = eb[i];
    const auto batch = broadcast_extents(ba, bb, "samor::matmul (batch axes)");
    for (std::size_t i = 0; i + 2 < rank; ++i) ext_[i] = batch[i];
    ext_[rank - 2] = ea[RA - 2];
    ext_[rank - 1] = eb[RB - 1];
  }

  extents_t<rank> extents() const { return ext_; }
  auto eval() const { return Tensor<value_type, shape_type>(*this); }

  /// dst = op(dst, a b) for op in {assign, add, subtract}.
  template <class Op>
  void apply_to(value_type* dst, const extents_t<rank>& ext, const extents_t<rank>& st, Op) const {
    using T = value_type;
    static_assert(std::is_same_v<Op, ops::AssignOp> || std::is_same_v<Op, ops::Add> ||
                      std::is_same_v<Op, ops::Sub>,
                  "samor::matmul: only =, += and -= take a matmul");
    if (ext != ext_)
      throw shape_error("samor::matmul: the product has shape " + shape_string(ext_) +
                        " but the destination has shape " + shape_string(ext));
    if (product(ext) == 0) return;
    for (std::size_t i = 0; i < rank; ++i)
      if (st[i] == 0 && ext[i] > 1)
        throw shape_error("samor::matmul: cannot write into a broadcast view");
    const index_t K = a_.extents()[AD::rank - 1];
    const bool overlap = overlaps(dst, ext, st, a_) || overlaps(dst, ext, st, b_);
    const bool dst_ok = st[rank - 1] == 1 || st[rank - 2] == 1 || ext[rank - 1] == 1 || ext[rank - 2] == 1;
    if (overlap || !dst_ok) {  // compute into a fresh buffer, then combine
      Tensor<T, dynamic_shape<rank>> tmp(ext_, uninitialized);
      compute(tmp.data(), tmp.extents(), tmp.strides(), T(1), K, false);
      assign_strided(dst, ext, st, tmp, Op{});
      return;
    }
    // `=` overwrites (every element of dst is written by the GEMM); += and -= accumulate.
    compute(dst, ext, st, std::is_same_v<Op, ops::Sub> ? T(-1) : T(1), K, !std::is_same_v<Op, ops::AssignOp>);
  }

 private:
  template <class X>
  static bool overlaps(const value_type* dst, const extents_t<rank>& ext, const extents_t<rank>& st, const X& x) {
    const auto d = detail::byte_range<rank>(dst, ext, st, sizeof(value_type));
    const auto s = detail::byte_range<std::remove_cvref_t<X>::rank>(x.data(), x.extents(), x.strides(),
                                                                    sizeof(value_type));
    return !(s.lo >= d.hi || d.lo >= s.hi);
  }

  // Broadcast strides over the batch axes of the result for an operand of rank RX.
  template <std::size_t RX>
  extents_t<rank> batch_strides(const extents_t<RX>& e, const extents_t<RX>& s) const {
    extents_t<rank> r{};
    for (std::size_t i = 0; i + 2 < rank; ++i) {
      const std::size_t off = rank - RX;
      r[i] = (i < off || e[i - off] == 1) ? 0 : s[i - off];
    }
    return r;
  }

  // An operand as pointer and strides; one whose matrices have no unit stride (a rare
  // strided view) is first copied into `pack`.
  template <class X>
  static const value_type* resolve(const X& x, Tensor<value_type, dynamic_shape<std::remove_cvref_t<X>::rank>>& pack,
                                   extents_t<std::remove_cvref_t<X>::rank>& strides) {
    constexpr std::size_t RX = std::remove_cvref_t<X>::rank;
    const auto e = x.extents();
    strides = x.strides();
    const bool unit = strides[RX - 1] == 1 || strides[RX - 2] == 1 || e[RX - 1] == 1 || e[RX - 2] == 1;
    if (unit) return x.data();
    pack = Tensor<value_type, dynamic_shape<RX>>(x);
    strides = pack.strides();
    return pack.data();
  }

  // dst = alpha a b (+ dst when `accumulate`).
  void compute(value_type* dst, const extents_t<rank>& ext, const extents_t<rank>& st, value_type alpha,
               index_t K, bool accumulate) const {
    using T = value_type;
    constexpr std::size_t RA = AD::rank, RB = BD::rank;
    Tensor<T, dynamic_shape<RA>> pack_a;
    Tensor<T, dynamic_shape<RB>> pack_b;
    extents_t<RA> sa{};
    extents_t<RB> sb{};
    const T* pa = resolve(a_, pack_a, sa);
    const T* pb = resolve(b_, pack_b, sb);
    const extents_t<rank> ba = batch_strides(a_.extents(), sa), bb = batch_strides(b_.extents(), sb);
    const index_t M = ext[rank - 2], N = ext[rank - 1];
    const detail::MatrixDesc<const T> am{pa, M, K, sa[RA - 2], sa[RA - 1]};
    const detail::MatrixDesc<const T> bm{pb, K, N, sb[RB - 2], sb[RB - 1]};
    const detail::MatrixDesc<T> cm{dst, M, N, st[rank - 2], st[rank - 1]};
    index_t batches = 1;
    for (std::size_t i = 0; i + 2 < rank; ++i) batches *= ext[i];

    // A destination with unit row stride: compute C^T = B^T A^T, whose columns are unit-stride.
    const bool transpose_all = !cm.unit_cols();
    auto run_one = [&](const detail::MatrixDesc<T>& c, const detail::MatrixDesc<const T>& a,
                       const detail::MatrixDesc<const T>& b, bool parallel) {
      const auto cc = transpose_all ? c.transposed() : c;
      const auto aa = transpose_all ? b.transposed() : a;
      const auto bb2 = transpose_all ? a.transposed() : b;
      if (parallel)
        detail::gemm_parallel(cc, aa, bb2, alpha, accumulate);
      else
        detail::gemm_serial(cc, aa, bb2, alpha, accumulate);
    };

    // Fold the batch into M when b is shared by every batch and a and dst stack their
    // matrices along rows: one GEMM of (batches * M) x K times K x N.
    bool b_shared = true;
    for (std::size_t i = 0; i + 2 < rank; ++i) b_shared = b_shared && (bb[i] == 0 || ext[i] == 1);
    if (batches > 1 && b_shared && !transpose_all && am.cs == 1 && cm.cs == 1) {
      bool fold = true;
      index_t expect_a = am.rs * M, expect_c = cm.rs * M;
      for (std::size_t i = rank - 2; i-- > 0;) {
        if (ext[i] == 1) continue;
        fold = fold && ba[i] == expect_a && st[i] == expect_c;
        expect_a *= ext[i];
        expect_c *= ext[i];
      }
      if (fold) {
        run_one({dst, M * batches, N, cm.rs, 1}, {pa, M * batches, K, am.rs, 1}, bm, true);
        return;
      }
    }

    auto matrix_at = [&](index_t batch, auto* base, const extents_t<rank>& bst) {
      index_t off = 0, rem = batch;
      for (std::size_t i = rank - 2; i-- > 0;) {
        off += (rem % ext[i]) * bst[i];
        rem /= ext[i];
      }
      return base + off;
    };
    auto run_batch = [&](index_t i, bool parallel) {
      detail::MatrixDesc<const T> a = am, b = bm;
      detail::MatrixDesc<T> c = cm;
      a.p = matrix_at(i, pa, ba);
      b.p = matrix_at(i, pb, bb);
      c.p = matrix_at(i, dst, st);
      run_one(c, a, b, parallel);
    };
    const bool split_batches = batches >= num_threads() && M * N * K * batches >= parallel_gemm_grain;
    if (split_batches) {
      parallel_for(batches, 1, [&](index_t b0, index_t b1) {
        for (index_t i = b0; i < b1; ++i) run_batch(i, false);
      });
    } else {
      for (index_t i = 0; i < batches; ++i) run_batch(i, true);
    }
  }

  A a_;
  B b_;
  extents_t<rank> ext_{};
};

/// (..., M, K) x (..., K, N) -> (..., M, N). Operands are tensors, views (for example
/// transpose(w)) or expressions, which are evaluated once first.
template <class A, class B>
  requires(expression<A> && expression<B>)
auto matmul(A&& a, B&& b) {
  using SA = detail::matmul_operand_t<A>;
  using SB = detail::matmul_operand_t<B>;
  return MatmulExpr<SA, SB>(std::forward<A>(a), std::forward<B>(b));
}

}  // namespace samor
