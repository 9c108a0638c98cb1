// SPDX-License-Identifier: MIT
#pragma once
// A blocked GEMM with bfloat16 inputs and float accumulation for AVX512-BF16:
// C (unit column stride) = beta C + alpha A B (+ bias), A and B float in memory.
//
// VDPBF16PS multiplies pairs: each float lane j of the accumulator gains
// a[2j] b[2j] + a[2j+1] b[2j+1] from two registers of 32 bfloat16 each, twice the
// multiply-adds of one FMA. The kernel pairs along k: the register tile (6 x 64 of C in 24 zmm,
// the fp32 kernel's shape) broadcasts one (A[r, 2p], A[r, 2p+1]) pair per row and loads four
// registers of (B[2p, j], B[2p+1, j]) pairs, so one step of the loop covers two k.
//   - B is packed per (kc x nc) block (wider when K is short) into 64-column panels of pairs (kc / 2 x 64 x 2), rounded
//     to nearest even, zero past K and N.
//   - A is packed per block of mc rows: when its rows are unit-stride each row is rounded into
//     a bfloat16 row (its pairs are then adjacent; the tile reads six row pointers), otherwise
//     (a transposed view, a weight gradient's g^T) into k-major 6-row strips of pairs.
// Packing is all the rounding there is; what the tile accumulates is float.
//
// Compiled for every x86-64 GCC or Clang build through function target attributes, and called
// only where the CPU has AVX512-BF16 (bf16_matmul_supported(), core/precision.hpp), so a
// portable build picks it at run time. Intrinsics only inside SAMOR_BF16_TARGET functions
// (a lambda would not inherit the target).

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <new>

#include <samor/core/detail/gemm_blocking.hpp>
#include <samor/core/precision.hpp>
#include <samor/core/shape.hpp>

#if defined(SAMOR_HAS_BF16_KERNEL)
#include <immintrin.h>

#define SAMOR_BF16_TARGET __attribute__((target("avx512f,avx512bw,avx512vl,avx512dq,avx512bf16")))

namespace samor::detail::bf16 {

inline constexpr index_t mr = 6;    // rows of the register tile
inline constexpr index_t nr = 64;   // columns of the register tile (4 registers)
inline constexpr index_t kc = 512;  // depth of one block (256 pairs), even
inline constexpr index_t nc = 256;  // columns of one packed block of B
inline constexpr index_t mc = 264;  // rows of one packed block of A (44 strips; 264 KiB as rows)

// float -> bfloat16, round to nearest even (NaN kept a NaN), as VCVTNEPS2BF16 does.
inline std::uint16_t round_to_bf16(float x) noexcept {
  std::uint32_t u;
  std::memcpy(&u, &x, 4);
  if ((u & 0x7FFFFFFFu) > 0x7F800000u) return static_cast<std::uint16_t>((u >> 16) | 0x40u);
  u += 0x7FFFu + ((u >> 16) & 1u);
  return static_cast<std::uint16_t>(u >> 16);
}
inline float bf16_to_float(std::uint16_t h) noexcept {
  const std::uint32_t u = std::uint32_t{h} << 16;
  float x;
  std::memcpy(&x, &u, 4);
  return x;
}
inline std::uint32_t bf16_pair(float lo, float hi) noexcept {
  return std::uint32_t{round_to_bf16(lo)} | (std::uint32_t{round_to_bf16(hi)} << 16);
}

// Per-thread packing memory of at least `words` 32-bit words (grown on demand, kept).
inline std::uint32_t* scratch(std::size_t words) {
  struct FreeDeleter {
    void operator()(std::uint32_t* p) const noexcept { std::free(p); }
  };
  thread_local std::unique_ptr<std::uint32_t, FreeDeleter> buf;
  thread_local std::size_t capacity = 0;
  if (capacity < words) {
    buf.reset(static_cast<std::uint32_t*>(std::aligned_alloc(64, (words * 4 + 63) / 64 * 64)));
    if (!buf) {
      capacity = 0;
      throw std::bad_alloc();
    }
    capacity = words;
  }
  return buf.get();
}

SAMOR_BF16_TARGET inline __mmask16 lanes(index_t n) noexcept {
  return static_cast<__mmask16>((1u << std::clamp<index_t>(n, 0, 16)) - 1u);
}

// 16 floats of x and of y (masked to n lanes, zero past) -> 16 pairs (x[i], y[i]) in one register.
SAMOR_BF16_TARGET inline __m512i interleave_to_pairs(__m512 x, __m512 y) noexcept {
  // cvtne2ps(y, x): bf16 lanes 0..15 from x, 16..31 from y; then x0 y0 x1 y1 ...
  const __m512i v = reinterpret_cast<__m512i>(_mm512_cvtne2ps_pbh(y, x));
  const __m512i idx = _mm512_set_epi16(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6,
                                       21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
  return _mm512_permutexvar_epi16(idx, v);
}

// B[0 : kc, 0 : n] (strides brs, bcs) -> panels of 64 columns, each (kc / 2 rounded up) x 64
// pairs: out[panel * kp * 64 + p * 64 + j] = (B[2p, j], B[2p + 1, j]), zero past kc and n.
SAMOR_BF16_TARGET inline void pack_b(const float* b, index_t brs, index_t bcs, index_t kcb, index_t n,
                                     std::uint32_t* out) {
  const index_t kp = (kcb + 1) / 2;
  for (index_t jp = 0; jp < n; jp += nr) {
    const index_t w = std::min(nr, n - jp);
    std::uint32_t* panel = out + jp * kp;
    if (bcs == 1) {
      const __mmask16 m[4] = {lanes(w), lanes(w - 16), lanes(w - 32), lanes(w - 48)};
      for (index_t p = 0; p < kp; ++p) {
        const float* r0 = b + 2 * p * brs + jp;
        const bool odd = 2 * p + 1 >= kcb;
        for (int q = 0; q < 4; ++q) {
          const __m512 x = _mm512_maskz_loadu_ps(m[q], r0 + 16 * q);
          const __m512 y = odd ? _mm512_setzero_ps() : _mm512_maskz_loadu_ps(m[q], r0 + brs + 16 * q);
          _mm512_store_si512(panel + p * nr + 16 * q, interleave_to_pairs(x, y));
        }
      }
    } else {  // a transposed view (a linear layer's W^T) or any strides: small, packed once per block
      for (index_t p = 0; p < kp; ++p) {
        std::uint32_t* d = panel + p * nr;
        const bool odd = 2 * p + 1 >= kcb;
        for (index_t j = 0; j < w; ++j) {
          const float* col = b + (jp + j) * bcs + 2 * p * brs;
          d[j] = bf16_pair(col[0], odd ? 0.f : col[brs]);
        }
        for (index_t j = w; j < nr; ++j) d[j] = 0;
      }
    }
  }
}

// A[0 : m, 0 : kc] with unit-stride rows -> m rows of kp pairs each (out[r * kp + p]).
SAMOR_BF16_TARGET inline void pack_a_rows(const float* a, index_t ars, index_t m, index_t kcb, std::uint32_t* out) {
  const index_t kp = (kcb + 1) / 2;
  for (index_t r = 0; r < m; ++r) {
    const float* src = a + r * ars;
    std::uint32_t* dst = out + r * kp;
    for (index_t k = 0; k < kcb; k += 32) {  // 32 floats -> 16 pairs
      const __m512 x = _mm512_maskz_loadu_ps(lanes(kcb - k), src + k);
      const __m512 y = _mm512_maskz_loadu_ps(lanes(kcb - k - 16), src + k + 16);
      const __m512i v = reinterpret_cast<__m512i>(_mm512_cvtne2ps_pbh(y, x));  // pairs in order
      _mm512_mask_storeu_epi32(dst + k / 2, lanes(kp - k / 2), v);
    }
  }
}

// A[0 : m, 0 : kc] (strides ars, acs) -> k-major strips of 6 rows of pairs:
// out[s * kp * 6 + p * 6 + r] = (A[6s + r, 2p], A[6s + r, 2p + 1]), rows past m zero.
SAMOR_BF16_TARGET inline void pack_a_strips(const float* a, index_t ars, index_t acs, index_t m, index_t kcb,
                                            std::uint32_t* out) {
  const index_t kp = (kcb + 1) / 2;
  for (index_t s0 = 0; s0 < m; s0 += mr) {
    const index_t rows = std::min(mr, m - s0);
    std::uint32_t* dst = out + (s0 / mr) * kp * mr;
    const float* src = a + s0 * ars;
    if (ars == 1) {  // a transposed view: memory row k holds A[., k], rows of A adjacent
      const __mmask8 mrows = static_cast<__mmask8>((1u << rows) - 1u);
      for (index_t p = 0; p < kp; ++p) {
        const __m256 x = _mm256_maskz_loadu_ps(mrows, src + 2 * p * acs);
        const __m256 y = 2 * p + 1 < kcb ? _mm256_maskz_loadu_ps(mrows, src + (2 * p + 1) * acs) : _mm256_setzero_ps();
        const __m128i xb = reinterpret_cast<__m128i>(_mm256_cvtneps_pbh(x));
        const __m128i yb = reinterpret_cast<__m128i>(_mm256_cvtneps_pbh(y));
        const __m256i pairs = _mm256_inserti128_si256(_mm256_castsi128_si256(_mm_unpacklo_epi16(xb, yb)),
                                                      _mm_unpackhi_epi16(xb, yb), 1);
        _mm256_mask_storeu_epi32(dst + p * mr, 0x3F, pairs);  // rows past m: zero from the masked loads
      }
    } else {
      for (index_t p = 0; p < kp; ++p) {
        const bool odd = 2 * p + 1 >= kcb;
        for (index_t r = 0; r < mr; ++r) {
          const float* e = src + r * ars + 2 * p * acs;
          dst[p * mr + r] = r < rows ? bf16_pair(e[0], odd ? 0.f : e[acs]) : 0u;
        }
      }
    }
  }
}

// One row of the tile: C = alpha acc (+ C) (+ bias), four registers masked past nr.
SAMOR_BF16_TARGET inline void store_row(float* cr, __m512 x0, __m512 x1, __m512 x2, __m512 x3, __m512 va, bool beta,
                                        const float* bias, const __mmask16* m) {
  if (beta) {
    x0 = _mm512_fmadd_ps(x0, va, _mm512_maskz_loadu_ps(m[0], cr));
    x1 = _mm512_fmadd_ps(x1, va, _mm512_maskz_loadu_ps(m[1], cr + 16));
    x2 = _mm512_fmadd_ps(x2, va, _mm512_maskz_loadu_ps(m[2], cr + 32));
    x3 = _mm512_fmadd_ps(x3, va, _mm512_maskz_loadu_ps(m[3], cr + 48));
  } else {
    x0 = _mm512_mul_ps(x0, va);
    x1 = _mm512_mul_ps(x1, va);
    x2 = _mm512_mul_ps(x2, va);
    x3 = _mm512_mul_ps(x3, va);
  }
  if (bias) {
    x0 = _mm512_add_ps(x0, _mm512_maskz_loadu_ps(m[0], bias));
    x1 = _mm512_add_ps(x1, _mm512_maskz_loadu_ps(m[1], bias + 16));
    x2 = _mm512_add_ps(x2, _mm512_maskz_loadu_ps(m[2], bias + 32));
    x3 = _mm512_add_ps(x3, _mm512_maskz_loadu_ps(m[3], bias + 48));
  }
  _mm512_mask_storeu_ps(cr, m[0], x0);
  _mm512_mask_storeu_ps(cr + 16, m[1], x1);
  _mm512_mask_storeu_ps(cr + 32, m[2], x2);
  _mm512_mask_storeu_ps(cr + 48, m[3], x3);
}

// The register tile over kp pairs: acc (6 x 64) = sum_p A[r, pair p] . B[pair p, 0:64], then
// C[0:rows, 0:cols] = (beta ? C : 0) + alpha acc (+ bias).
//   Strips: a[p * 6 + r]; otherwise row r's pairs at a + r * ars (rows past `rows` repeat the last).
//   b: a packed panel, b[p * 64 + j].
template <bool Strips>
SAMOR_BF16_TARGET inline void tile(index_t kp, const std::uint32_t* __restrict a, index_t ars,
                                   const std::uint32_t* __restrict b, float* c, index_t crs, float alpha, bool beta,
                                   const float* bias, index_t rows, index_t cols) {
  const int* a0 = reinterpret_cast<const int*>(a);
  const int* a1 = a0 + (Strips ? 0 : std::min<index_t>(1, rows - 1) * ars);
  const int* a2 = a0 + (Strips ? 0 : std::min<index_t>(2, rows - 1) * ars);
  const int* a3 = a0 + (Strips ? 0 : std::min<index_t>(3, rows - 1) * ars);
  const int* a4 = a0 + (Strips ? 0 : std::min<index_t>(4, rows - 1) * ars);
  const int* a5 = a0 + (Strips ? 0 : std::min<index_t>(5, rows - 1) * ars);
  const __mmask16 m[4] = {lanes(cols), lanes(cols - 16), lanes(cols - 32), lanes(cols - 48)};
  // C's lines, read (beta) or written at the end, fetched while the k loop runs (as the fp32 tile).
  for (index_t r = 0; r < rows; ++r)
    for (int q = 0; q < 4; ++q) {
      if (beta)
        _mm_prefetch(reinterpret_cast<const char*>(c + r * crs + 16 * q), _MM_HINT_T0);
      else
        __builtin_prefetch(c + r * crs + 16 * q, 1, 3);
    }

  __m512 c00 = _mm512_setzero_ps(), c01 = c00, c02 = c00, c03 = c00;
  __m512 c10 = c00, c11 = c00, c12 = c00, c13 = c00;
  __m512 c20 = c00, c21 = c00, c22 = c00, c23 = c00;
  __m512 c30 = c00, c31 = c00, c32 = c00, c33 = c00;
  __m512 c40 = c00, c41 = c00, c42 = c00, c43 = c00;
  __m512 c50 = c00, c51 = c00, c52 = c00, c53 = c00;
  for (index_t p = 0; p < kp; ++p) {
    const __m512bh b0 = reinterpret_cast<__m512bh>(_mm512_load_si512(b));
    const __m512bh b1 = reinterpret_cast<__m512bh>(_mm512_load_si512(b + 16));
    const __m512bh b2 = reinterpret_cast<__m512bh>(_mm512_load_si512(b + 32));
    const __m512bh b3 = reinterpret_cast<__m512bh>(_mm512_load_si512(b + 48));
    b += nr;
    __m512bh av;
#define SAMOR_SBGEMM_ROW(r)                                                    \
  av = reinterpret_cast<__m512bh>(_mm512_set1_epi32(Strips ? a0[r] : a##r[p])); \
  c##r##0 = _mm512_dpbf16_ps(c##r##0, av, b0);                                  \
  c##r##1 = _mm512_dpbf16_ps(c##r##1, av, b1);                                  \
  c##r##2 = _mm512_dpbf16_ps(c##r##2, av, b2);                                  \
  c##r##3 = _mm512_dpbf16_ps(c##r##3, av, b3);
    SAMOR_SBGEMM_ROW(0)
    SAMOR_SBGEMM_ROW(1)
    SAMOR_SBGEMM_ROW(2)
    SAMOR_SBGEMM_ROW(3)
    SAMOR_SBGEMM_ROW(4)
    SAMOR_SBGEMM_ROW(5)
#undef SAMOR_SBGEMM_ROW
    if constexpr (Strips) a0 += mr;
  }
  const __m512 va = _mm512_set1_ps(alpha);
  store_row(c, c00, c01, c02, c03, va, beta, bias, m);
  if (rows > 1) store_row(c + crs, c10, c11, c12, c13, va, beta, bias, m);
  if (rows > 2) store_row(c + 2 * crs, c20, c21, c22, c23, va, beta, bias, m);
  if (rows > 3) store_row(c + 3 * crs, c30, c31, c32, c33, va, beta, bias, m);
  if (rows > 4) store_row(c + 4 * crs, c40, c41, c42, c43, va, beta, bias, m);
  if (rows > 5) store_row(c + 5 * crs, c50, c51, c52, c53, va, beta, bias, m);
}

// C (M x N at c, row stride crs, unit columns) = (beta ? C : 0) + alpha A B (+ bias on every
// row), A (M x K) and B (K x N) float with any strides, multiplied as bfloat16 with float sums.
// Call only where bf16_matmul_supported().
SAMOR_BF16_TARGET inline void sbgemm(index_t M, index_t N, index_t K, float alpha, const float* a, index_t ars,
                                     index_t acs, const float* b, index_t brs, index_t bcs, bool beta, float* c,
                                     index_t crs, const float* bias = nullptr) {
  if (M <= 0 || N <= 0) return;
  if (K <= 0) {
    for (index_t i = 0; i < M; ++i)
      for (index_t j = 0; j < N; ++j) c[i * crs + j] = (beta ? c[i * crs + j] : 0.f) + (bias ? bias[j] : 0.f);
    return;
  }
  const bool a_rows = acs == 1 || K == 1;  // pack A as bfloat16 rows, else as strips of pairs
  const index_t mcb = std::min(M, mc);
  const index_t strips_mc = (mcb + mr - 1) / mr;
  // B's blocks: wider than nc when K is short (the packed block kept at kc / 2 x nc pairs), so
  // that A's rows are also rounded to bfloat16 once for all of N.
  const index_t ncb_max = packed_block_columns(N, (std::min(K, kc) + 1) / 2, kc / 2 * nc, nc, nr);
  const std::size_t b_words = static_cast<std::size_t>(kc / 2 * nc);
  const std::size_t a_words = static_cast<std::size_t>(kc / 2 * strips_mc * mr);
  std::uint32_t* const bpack = scratch(b_words + a_words);
  std::uint32_t* const apack = bpack + b_words;
  for (index_t k0 = 0; k0 < K; k0 += kc) {
    const index_t kcb = std::min(kc, K - k0);
    const index_t kp = (kcb + 1) / 2;
    const bool acc = beta || k0 > 0;
    // B's block is packed once and A's rows once per block of B: the models' products have
    // many rows and few columns (A is packed once), and B's transposed views are packed by the
    // scalar path.
    for (index_t j0 = 0; j0 < N; j0 += ncb_max) {
      const index_t ncb = std::min(ncb_max, N - j0);
      pack_b(b + k0 * brs + j0 * bcs, brs, bcs, kcb, ncb, bpack);
      for (index_t m0 = 0; m0 < M; m0 += mc) {
        const index_t mb = std::min(mc, M - m0);
        const float* ablock = a + m0 * ars + k0 * acs;
        if (a_rows)
          pack_a_rows(ablock, ars, mb, kcb, apack);
        else
          pack_a_strips(ablock, ars, acs, mb, kcb, apack);
        for (index_t i0 = 0; i0 < mb; i0 += mr) {
          const index_t rows = std::min(mr, mb - i0);
          float* crow = c + (m0 + i0) * crs + j0;
          for (index_t jp = 0; jp < ncb; jp += nr) {
            const index_t cols = std::min(nr, ncb - jp);
            const float* tb = bias && k0 == 0 ? bias + j0 + jp : nullptr;  // added once, with the first block
            if (a_rows)
              tile<false>(kp, apack + i0 * kp, kp, bpack + jp * kp, crow + jp, crs, alpha, acc, tb, rows, cols);
            else
              tile<true>(kp, apack + i0 * kp, 0, bpack + jp * kp, crow + jp, crs, alpha, acc, tb, rows, cols);
          }
        }
      }
    }
  }
}

}  // namespace samor::detail::bf16

#undef SAMOR_BF16_TARGET
#endif  // SAMOR_HAS_BF16_KERNEL
