// SPDX-License-Identifier: MIT
// Row kernels of the fused neural-network ops (autograd/*_ops.hpp): fixed-chunk parallel loops
// whose partial sums add in a fixed order, and vector-accumulator row reductions (a plain
// loop's running sum is one serial chain the compiler keeps scalar). Deterministic results.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include <samor/core/shape.hpp>
#include <samor/core/simd.hpp>
#include <samor/core/threads.hpp>

namespace samor {

namespace detail {

// Runs f(begin, end, chunk) over [0, n) in num_threads() fixed chunks and returns the
// chunk count, so callers can keep per-chunk partial sums and add them in order.
template <class F>
int run_chunks(index_t n, index_t grain, F&& f) {
  const int chunks = static_cast<int>(std::max<index_t>(1, std::min<index_t>(num_threads(), n / std::max<index_t>(grain, 1))));
  if (chunks == 1) {
    f(index_t{0}, n, 0);
    return 1;
  }
  parallel_for(chunks, 1, [&](index_t c0, index_t c1) {
    for (index_t c = c0; c < c1; ++c) f(n * c / chunks, n * (c + 1) / chunks, static_cast<int>(c));
  });
  return chunks;
}

// Row kernels of layer_norm. A plain loop's running sum is one serial chain of adds,
// which the compiler (rightly, without -ffast-math) keeps scalar: d = 256 costs ~1000
// cycles per row that way. These keep independent vector accumulators instead, in a
// fixed order, so results stay deterministic.

// sum over j < n of (x[j] - m)^2.
template <class T>
T centered_square_sum(const T* x, T m, index_t n) {
  index_t j = 0;
  T acc = 0;
  if constexpr (simd::vectorizable_v<T>) {
    using B = simd::batch<T>;
    constexpr index_t W = simd::width<T>;
    const B mv = simd::splat(m);
    B a0 = simd::splat(T(0)), a1 = a0;
    for (; j + 2 * W <= n; j += 2 * W) {
      const B u = simd::load(x + j) - mv, w = simd::load(x + j + W) - mv;
      a0 = xsimd::fma(u, u, a0);
      a1 = xsimd::fma(w, w, a1);
    }
    for (; j + W <= n; j += W) {
      const B u = simd::load(x + j) - mv;
      a0 = xsimd::fma(u, u, a0);
    }
    acc = simd::hsum(a0 + a1);
  }
  for (; j < n; ++j) acc += (x[j] - m) * (x[j] - m);
  return acc;
}

// One row of the layer-norm backward: with xh = (x - m) * rs and dxh = dy * g, returns
// {sum dxh, sum dxh * xh}, and when pg is given adds dy * xh to pg and dy to pb.
template <class T>
std::pair<T, T> layer_norm_row_sums(const T* x, const T* dy, const T* g, T m, T rs, index_t n, T* pg, T* pb) {
  index_t j = 0;
  T s1 = 0, s2 = 0;
  if constexpr (simd::vectorizable_v<T>) {
    using B = simd::batch<T>;
    constexpr index_t W = simd::width<T>;
    const B mv = simd::splat(m), rv = simd::splat(rs);
    B a1 = simd::splat(T(0)), a2 = a1;
    for (; j + W <= n; j += W) {
      const B xh = (simd::load(x + j) - mv) * rv;
      const B gy = simd::load(dy + j);
      const B dxh = gy * simd::load(g + j);
      a1 += dxh;
      a2 = xsimd::fma(dxh, xh, a2);
      if (pg) {
        simd::store(pg + j, xsimd::fma(gy, xh, simd::load(pg + j)));
        simd::store(pb + j, simd::load(pb + j) + gy);
      }
    }
    s1 = simd::hsum(a1);
    s2 = simd::hsum(a2);
  }
  for (; j < n; ++j) {
    const T xh = (x[j] - m) * rs;
    const T dxh = dy[j] * g[j];
    s1 += dxh;
    s2 += dxh * xh;
    if (pg) {
      pg[j] += dy[j] * xh;
      pb[j] += dy[j];
    }
  }
  return {s1, s2};
}

// sum over j < n of a[j] * b[j], with a vector accumulator (rows as short as 24).
template <class T>
T row_dot(const T* a, const T* b, index_t n) {
  index_t j = 0;
  T acc = 0;
  if constexpr (simd::vectorizable_v<T>) {
    constexpr index_t W = simd::width<T>;
    auto av = simd::splat(T(0));
    for (; j + W <= n; j += W) av = xsimd::fma(simd::load(a + j), simd::load(b + j), av);
    acc = simd::hsum(av);
  }
  for (; j < n; ++j) acc += a[j] * b[j];
  return acc;
}

// One row of attention scores before the softmax: row = row * scale + bias + mask, where
// bias may be null and mask is 0 or -inf per key (null: no mask); returns the row's max.
template <class T>
T scale_bias_mask_max(T* row, const T* bias, const T* mask, T scale, index_t n) {
  index_t j = 0;
  T mx = -std::numeric_limits<T>::infinity();
  if constexpr (simd::vectorizable_v<T>) {
    constexpr index_t W = simd::width<T>;
    const auto sv = simd::splat(scale);
    auto mv = simd::splat(mx);
    for (; j + W <= n; j += W) {
      auto v = simd::load(row + j) * sv;
      if (bias) v += simd::load(bias + j);
      if (mask) v += simd::load(mask + j);
      simd::store(row + j, v);
      mv = xsimd::max(mv, v);
    }
    mx = simd::hmax(mv);
  }
  for (; j < n; ++j) {
    T v = row[j] * scale;
    if (bias) v += bias[j];
    if (mask) v += mask[j];
    row[j] = v;
    mx = v > mx ? v : mx;
  }
  return mx;
}

}  // namespace detail

}  // namespace samor
