// SPDX-License-Identifier: MIT
#pragma once
// A blocked single-precision GEMM for AVX-512: C (unit column stride) = beta C + alpha A B.
//
// Eigen's float GEMM (a 48 x 4 register tile, A and B always packed) runs the model's
// projection shapes, (6144 x 128)(128 x 512) and their backward forms, at 100-150 GFLOP/s on
// one core of the development machine, whose FMA peak is about 210. This kernel keeps a
// 6 x 64 tile of C in 24 zmm registers (4 loads of B and 6 broadcasts of A per 24 FMAs) and
// packs only what needs it:
//   - A is read in place when its rows are unit-stride (six row pointers; the tile walks k
//     along them), and packed into k-major 6-row panels when it is a transposed view.
//   - B is packed into k-major 64-column panels (kc x 64, zero padded) per (kc x nc) block,
//     except when there are few rows of C to amortize packing over and B's rows are
//     unit-stride: then the tile reads B in place.
// Blocking: kc = 512 rows of B per block (one panel, 128 KiB, stays in the 1 MiB L2 while
// the six-row strips of A stream past it), nc = 256 columns (more when K is short).
//
// Empty unless the translation unit targets AVX-512 (-march=native on such a CPU, or
// -mavx512f); gemm_serial in core/matmul.hpp picks it for float products too large for the
// small-matrix kernel.

#include <algorithm>
#include <cstddef>
#include <cstdlib>
#include <memory>
#include <new>

#include <samor/core/detail/gemm_blocking.hpp>
#include <samor/core/shape.hpp>

#if defined(__AVX512F__)
#include <immintrin.h>

namespace samor::detail::avx512 {

inline constexpr index_t sgemm_mr = 6;    // rows of the register tile
inline constexpr index_t sgemm_nr = 64;   // columns of the register tile (4 registers)
inline constexpr index_t sgemm_kc = 512;  // depth of one block
inline constexpr index_t sgemm_nc = 256;  // columns of one packed block of B
inline constexpr index_t sgemm_mc = 516;  // rows of one packed block of a transposed A (86 strips)

// Per-thread packing memory of at least `floats` floats (grown on demand, kept for reuse).
inline float* sgemm_scratch(std::size_t floats) {
  struct FreeDeleter {
    void operator()(float* p) const noexcept { std::free(p); }
  };
  thread_local std::unique_ptr<float, FreeDeleter> buf;
  thread_local std::size_t capacity = 0;
  if (capacity < floats) {
    buf.reset(static_cast<float*>(std::aligned_alloc(64, (floats * sizeof(float) + 63) / 64 * 64)));
    if (!buf) {
      capacity = 0;
      throw std::bad_alloc();
    }
    capacity = floats;
  }
  return buf.get();
}

// The register tile: acc (6 x 64) = sum over k < kc of A[r, k] B[k, 0:64], then
// C[0:mr, 0:nr] = (beta ? C : 0) + alpha acc.
//   PackedA: a[k * 6 + r]; otherwise row r starts at a + r * ars (rows past mr repeat the last).
//   PackedB: b[k * 64 + j], 64-byte aligned; otherwise row k at b + k * brs, columns past nr
//            masked off.
template <bool PackedA, bool PackedB>
inline void sgemm_tile(index_t kc, const float* __restrict a, index_t ars, const float* __restrict b, index_t brs,
                       float* c, index_t crs, float alpha, bool beta, const float* bias, index_t mr, index_t nr) {
  const float* a0 = a;
  const float* a1 = a + std::min<index_t>(1, mr - 1) * ars;
  const float* a2 = a + std::min<index_t>(2, mr - 1) * ars;
  const float* a3 = a + std::min<index_t>(3, mr - 1) * ars;
  const float* a4 = a + std::min<index_t>(4, mr - 1) * ars;
  const float* a5 = a + std::min<index_t>(5, mr - 1) * ars;
  auto lane_mask = [nr](int q) -> __mmask16 {
    const index_t w = std::clamp<index_t>(nr - 16 * q, 0, 16);
    return static_cast<__mmask16>((1u << w) - 1u);
  };
  const __mmask16 m0 = lane_mask(0), m1 = lane_mask(1), m2 = lane_mask(2), m3 = lane_mask(3);
  // The tile's rows of C are read (beta) or written at the end: start fetching them now, so
  // that the stores do not wait for lines a large C has pushed out of the cache.
  for (index_t r = 0; r < mr; ++r)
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
  for (index_t k = 0; k < kc; ++k) {
    __m512 b0, b1, b2, b3;
    if constexpr (PackedB) {
      b0 = _mm512_load_ps(b);
      b1 = _mm512_load_ps(b + 16);
      b2 = _mm512_load_ps(b + 32);
      b3 = _mm512_load_ps(b + 48);
      b += sgemm_nr;
    } else {
      b0 = _mm512_maskz_loadu_ps(m0, b);
      b1 = _mm512_maskz_loadu_ps(m1, b + 16);
      b2 = _mm512_maskz_loadu_ps(m2, b + 32);
      b3 = _mm512_maskz_loadu_ps(m3, b + 48);
      b += brs;
    }
    __m512 av;
#define SAMOR_SGEMM_ROW(r)                                    \
  av = _mm512_set1_ps(PackedA ? a[r] : a##r[k]);               \
  c##r##0 = _mm512_fmadd_ps(av, b0, c##r##0);                  \
  c##r##1 = _mm512_fmadd_ps(av, b1, c##r##1);                  \
  c##r##2 = _mm512_fmadd_ps(av, b2, c##r##2);                  \
  c##r##3 = _mm512_fmadd_ps(av, b3, c##r##3);
    SAMOR_SGEMM_ROW(0)
    SAMOR_SGEMM_ROW(1)
    SAMOR_SGEMM_ROW(2)
    SAMOR_SGEMM_ROW(3)
    SAMOR_SGEMM_ROW(4)
    SAMOR_SGEMM_ROW(5)
#undef SAMOR_SGEMM_ROW
    if constexpr (PackedA) a += sgemm_mr;
  }

  const __m512 va = _mm512_set1_ps(alpha);
  // One row of the tile: C = alpha acc (+ C) (+ bias), four registers, masked past nr.
  auto store_row = [&](float* cr, __m512 x0, __m512 x1, __m512 x2, __m512 x3) {
    if (beta) {
      x0 = _mm512_fmadd_ps(x0, va, _mm512_maskz_loadu_ps(m0, cr));
      x1 = _mm512_fmadd_ps(x1, va, _mm512_maskz_loadu_ps(m1, cr + 16));
      x2 = _mm512_fmadd_ps(x2, va, _mm512_maskz_loadu_ps(m2, cr + 32));
      x3 = _mm512_fmadd_ps(x3, va, _mm512_maskz_loadu_ps(m3, cr + 48));
    } else {
      x0 = _mm512_mul_ps(x0, va);
      x1 = _mm512_mul_ps(x1, va);
      x2 = _mm512_mul_ps(x2, va);
      x3 = _mm512_mul_ps(x3, va);
    }
    if (bias) {
      x0 = _mm512_add_ps(x0, _mm512_maskz_loadu_ps(m0, bias));
      x1 = _mm512_add_ps(x1, _mm512_maskz_loadu_ps(m1, bias + 16));
      x2 = _mm512_add_ps(x2, _mm512_maskz_loadu_ps(m2, bias + 32));
      x3 = _mm512_add_ps(x3, _mm512_maskz_loadu_ps(m3, bias + 48));
    }
    _mm512_mask_storeu_ps(cr, m0, x0);
    _mm512_mask_storeu_ps(cr + 16, m1, x1);
    _mm512_mask_storeu_ps(cr + 32, m2, x2);
    _mm512_mask_storeu_ps(cr + 48, m3, x3);
  };
  store_row(c, c00, c01, c02, c03);
  if (mr > 1) store_row(c + crs, c10, c11, c12, c13);
  if (mr > 2) store_row(c + 2 * crs, c20, c21, c22, c23);
  if (mr > 3) store_row(c + 3 * crs, c30, c31, c32, c33);
  if (mr > 4) store_row(c + 4 * crs, c40, c41, c42, c43);
  if (mr > 5) store_row(c + 5 * crs, c50, c51, c52, c53);
}

// B[k0 : k0 + kc, j0 : j0 + nc] (strides brs, bcs) -> panels of 64 columns, each kc x 64
// k-major, zero padded past nc.
inline void sgemm_pack_b(const float* b, index_t brs, index_t bcs, index_t kc, index_t nc, float* out) {
  for (index_t jp = 0; jp < nc; jp += sgemm_nr) {
    const index_t w = std::min(sgemm_nr, nc - jp);
    float* panel = out + jp * kc;
    if (bcs == 1) {
      const __mmask16 m0 = static_cast<__mmask16>((1u << std::clamp<index_t>(w, 0, 16)) - 1u);
      const __mmask16 m1 = static_cast<__mmask16>((1u << std::clamp<index_t>(w - 16, 0, 16)) - 1u);
      const __mmask16 m2 = static_cast<__mmask16>((1u << std::clamp<index_t>(w - 32, 0, 16)) - 1u);
      const __mmask16 m3 = static_cast<__mmask16>((1u << std::clamp<index_t>(w - 48, 0, 16)) - 1u);
      for (index_t k = 0; k < kc; ++k) {
        const float* src = b + k * brs + jp;
        float* d = panel + k * sgemm_nr;
        _mm512_store_ps(d, _mm512_maskz_loadu_ps(m0, src));
        _mm512_store_ps(d + 16, _mm512_maskz_loadu_ps(m1, src + 16));
        _mm512_store_ps(d + 32, _mm512_maskz_loadu_ps(m2, src + 32));
        _mm512_store_ps(d + 48, _mm512_maskz_loadu_ps(m3, src + 48));
      }
    } else if (brs == 1 && 15 * bcs < (index_t{1} << 31) / 4) {
      // A transposed view: gather 16 columns of one row of B per instruction.
      const __m512i idx = _mm512_mullo_epi32(
          _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
          _mm512_set1_epi32(static_cast<int>(bcs)));
      for (int q = 0; q < 4; ++q) {
        const index_t wq = std::clamp<index_t>(w - 16 * q, 0, 16);
        const __mmask16 m = static_cast<__mmask16>((1u << wq) - 1u);
        const float* col = b + (jp + 16 * q) * bcs;
        for (index_t k = 0; k < kc; ++k)
          _mm512_store_ps(panel + k * sgemm_nr + 16 * q,
                          wq == 0 ? _mm512_setzero_ps()
                                  : _mm512_mask_i32gather_ps(_mm512_setzero_ps(), m, idx, col + k, 4));
      }
    } else {  // any other strides
      for (index_t k = 0; k < kc; ++k) {
        float* d = panel + k * sgemm_nr;
        for (index_t j = w; j < sgemm_nr; ++j) d[j] = 0.f;
      }
      for (index_t j = 0; j < w; ++j) {
        const float* src = b + (jp + j) * bcs;
        for (index_t k = 0; k < kc; ++k) panel[k * sgemm_nr + j] = src[k * brs];
      }
    }
  }
}

// A[0 : M, k0 : k0 + kc] (strides ars, acs; a points at element (0, k0)) -> k-major strips
// of 6 rows (strip s at out + s * kc * 6), rows past M zero. A transposed view (ars == 1)
// is read along its unit-stride rows of memory.
inline void sgemm_pack_a(const float* a, index_t ars, index_t acs, index_t M, index_t kc, float* out) {
  const index_t strips = (M + sgemm_mr - 1) / sgemm_mr;
  if (M % sgemm_mr)
    for (index_t k = 0; k < kc; ++k)
      for (index_t r = M % sgemm_mr; r < sgemm_mr; ++r) out[(strips - 1) * kc * sgemm_mr + k * sgemm_mr + r] = 0.f;
  const index_t full = M / sgemm_mr, rest = M % sgemm_mr;
  // Strip by strip, so that the writes are sequential (the reads hit the cache: each row of
  // memory serves about three strips).
  for (index_t st = 0; st < full; ++st) {
    float* dst = out + st * kc * sgemm_mr;
    const float* src = a + st * sgemm_mr * ars;
    if (ars == 1) {  // six neighbours in memory: one masked load and store per k
      for (index_t k = 0; k < kc; ++k)
        _mm256_mask_storeu_ps(dst + k * sgemm_mr, 0x3F, _mm256_maskz_loadu_ps(0x3F, src + k * acs));
    } else {
      for (index_t k = 0; k < kc; ++k)
        for (index_t r = 0; r < sgemm_mr; ++r) dst[k * sgemm_mr + r] = src[k * acs + r * ars];
    }
  }
  for (index_t k = 0; k < kc; ++k)
    for (index_t r = 0; r < rest; ++r)
      out[full * kc * sgemm_mr + k * sgemm_mr + r] = a[k * acs + (full * sgemm_mr + r) * ars];
}

// C (M x N at c, row stride crs, unit columns) = (beta ? C : 0) + alpha A B (+ bias), with
// A (M x K) at a (strides ars, acs), B (K x N) at b (strides brs, bcs), any strides, and
// bias (N) or null added to every row (a linear layer's bias, in the same pass over C).
inline void sgemm(index_t M, index_t N, index_t K, float alpha, const float* a, index_t ars, index_t acs,
                  const float* b, index_t brs, index_t bcs, bool beta, float* c, index_t crs,
                  const float* bias = nullptr) {
  if (M <= 0 || N <= 0) return;
  if (K <= 0) {
    for (index_t i = 0; i < M; ++i)
      for (index_t j = 0; j < N; ++j) c[i * crs + j] = (beta ? c[i * crs + j] : 0.f) + (bias ? bias[j] : 0.f);
    return;
  }
  // Packing B costs K N moves per block; with few rows of C it is not repaid.
  const bool direct_b = bcs == 1 && M <= 4 * sgemm_mr;
  const bool direct_a = acs == 1;
  // A transposed A is packed once per k-block: all of it when it is small (a weight
  // gradient's M rows), otherwise one block of rows at a time.
  const index_t mc = direct_a ? M : std::min(M, sgemm_mc);
  const index_t strips_mc = (mc + sgemm_mr - 1) / sgemm_mr;
  // B's blocks: wider than sgemm_nc when K is short (the packed block kept at kc x nc floats).
  const index_t nc_max = packed_block_columns(N, std::min(K, sgemm_kc), sgemm_kc * sgemm_nc, sgemm_nc, sgemm_nr);
  float* const bpack = sgemm_scratch(static_cast<std::size_t>(sgemm_kc * sgemm_nc + sgemm_kc * sgemm_mr * strips_mc));
  float* const apack = bpack + sgemm_kc * sgemm_nc;
  for (index_t k0 = 0; k0 < K; k0 += sgemm_kc) {
    const index_t kc = std::min(sgemm_kc, K - k0);
    const bool acc = beta || k0 > 0;
    for (index_t m0 = 0; m0 < M; m0 += mc) {
      const index_t mb = std::min(mc, M - m0);
      if (!direct_a) sgemm_pack_a(a + m0 * ars + k0 * acs, ars, acs, mb, kc, apack);
      for (index_t j0 = 0; j0 < N; j0 += nc_max) {
        const index_t nc = std::min(nc_max, N - j0);
        const float* bblock = b + k0 * brs + j0 * bcs;
        if (!direct_b) sgemm_pack_b(bblock, brs, bcs, kc, nc, bpack);
        for (index_t i0 = m0; i0 < m0 + mb; i0 += sgemm_mr) {
          const index_t mr = std::min(sgemm_mr, m0 + mb - i0);
          const float* astrip = direct_a ? a + i0 * ars + k0 * acs : apack + (i0 - m0) * kc;
          float* crow = c + i0 * crs + j0;
          for (index_t jp = 0; jp < nc; jp += sgemm_nr) {
            const index_t nr = std::min(sgemm_nr, nc - jp);
            const float* tb = bias && k0 == 0 ? bias + j0 + jp : nullptr;  // added once, with the first block
            if (direct_a && direct_b)
              sgemm_tile<false, false>(kc, astrip, ars, bblock + jp, brs, crow + jp, crs, alpha, acc, tb, mr, nr);
            else if (direct_a)
              sgemm_tile<false, true>(kc, astrip, ars, bpack + jp * kc, 0, crow + jp, crs, alpha, acc, tb, mr, nr);
            else if (direct_b)
              sgemm_tile<true, false>(kc, astrip, 0, bblock + jp, brs, crow + jp, crs, alpha, acc, tb, mr, nr);
            else
              sgemm_tile<true, true>(kc, astrip, 0, bpack + jp * kc, 0, crow + jp, crs, alpha, acc, tb, mr, nr);
          }
        }
      }
    }
  }
}

}  // namespace samor::detail::avx512
#endif  // __AVX512F__
