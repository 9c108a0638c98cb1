// SPDX-License-Identifier: MIT
// Fused differentiable kernels for neural networks: layer norm, attention
// probabilities (scaled scores + additive bias + key padding mask + softmax),
// temporal convolution and transposed convolution (channels-last), dropout, and
// the losses (MSE, Smooth-L1, cross-entropy with an ignore index, masked mean).
// The formulas follow PyTorch's definitions so that its modules are the reference.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <samor/autograd/elementwise_ops.hpp>
#include <samor/autograd/linalg_ops.hpp>
#include <samor/autograd/reduce_ops.hpp>
#include <samor/autograd/shape_ops.hpp>
#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/tape.hpp>
#include <samor/core/random.hpp>
#include <samor/core/reduce.hpp>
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

/// Layer normalization over the last axis (PyTorch LayerNorm, biased variance):
/// y = (x - mean) / sqrt(var + eps) * gamma + beta. x (..., d), gamma and beta (d).
template <class T, std::size_t R>
Var<T, R> layer_norm(const Var<T, R>& x, const Var<T, 1>& gamma, const Var<T, 1>& beta, T eps = T(1e-5)) {
  const auto e = x.extents();
  const index_t d = e[R - 1];
  if (gamma.extents()[0] != d || beta.extents()[0] != d)
    throw shape_error("samor::layer_norm: input " + shape_string(e) + " needs gamma and beta of (" +
                      std::to_string(d) + ",), got " + shape_string(gamma.extents()) + " and " +
                      shape_string(beta.extents()));
  const index_t rows = d ? product(e) / d : 0;
  const auto xin = contiguous(x);
  const bool rg = x.requires_grad() || gamma.requires_grad() || beta.requires_grad();
  auto out = x.tape().template make<R>(e, rg);
  Tensor<T, dynamic_shape<1>> mean_r({rows}), rstd_r({rows});  // per row
  {
    const T* xp = xin.value().data();
    const T* gp = gamma.value().data();
    const T* bp = beta.value().data();
    T* yp = out.value().data();
    T* mp = mean_r.data();
    T* sp = rstd_r.data();
    detail::run_chunks(rows, 16, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const T* xr = xp + r * d;
        const T m = detail::reduce_row<detail::SumReducer>(xr, d) / static_cast<T>(d);
        const T v = detail::centered_square_sum(xr, m, d) / static_cast<T>(d);
        const T rs = T(1) / std::sqrt(v + eps);
        mp[r] = m;
        sp[r] = rs;
        T* yr = yp + r * d;
        for (index_t j = 0; j < d; ++j) yr[j] = (xr[j] - m) * rs * gp[j] + bp[j];
      }
    });
  }
  out.tape().set_backward(out.id(), [xin, gamma, beta, out, mean_r = std::move(mean_r), rstd_r = std::move(rstd_r), rows, d] {
    const T* xp = xin.value().data();
    const T* gp = gamma.value().data();
    const T* dy = out.grad().data();
    // The first contribution to x's gradient is written, not added to a zero fill.
    // (Plain variables, not a structured binding: the chunk lambda below uses them, and
    // clang 14 cannot capture bindings.)
    const std::pair<T*, bool> dx_slot =
        xin.requires_grad() ? xin.tape().grad_for_update(xin.id()) : std::pair<T*, bool>{nullptr, false};
    T* const dx = dx_slot.first;
    const bool dx_fresh = dx_slot.second;
    const bool want_params = gamma.requires_grad() || beta.requires_grad();
    const int max_chunks = num_threads();
    std::vector<T> partial(want_params ? static_cast<std::size_t>(2 * d * max_chunks) : 0, T(0));
    const int chunks = detail::run_chunks(rows, 16, [&](index_t r0, index_t r1, int c) {
      T* pg = want_params ? partial.data() + 2 * d * c : nullptr;
      for (index_t r = r0; r < r1; ++r) {
        const T* xr = xp + r * d;
        const T* gr = dy + r * d;
        const T m = mean_r.data()[r], rs = rstd_r.data()[r];
        // mean(dxhat), mean(dxhat * xhat)
        auto [s1, s2] = detail::layer_norm_row_sums(xr, gr, gp, m, rs, d, pg, pg ? pg + d : nullptr);
        s1 /= static_cast<T>(d);
        s2 /= static_cast<T>(d);
        if (dx) {
          T* dr = dx + r * d;
          if (dx_fresh) {
            for (index_t j = 0; j < d; ++j) dr[j] = rs * (gr[j] * gp[j] - s1 - (xr[j] - m) * rs * s2);
          } else {
            for (index_t j = 0; j < d; ++j) dr[j] += rs * (gr[j] * gp[j] - s1 - (xr[j] - m) * rs * s2);
          }
        }
      }
    });
    if (want_params) {
      T* dg = gamma.requires_grad() ? gamma.grad().data() : nullptr;
      T* db = beta.requires_grad() ? beta.grad().data() : nullptr;
      for (int c = 0; c < chunks; ++c)
        for (index_t j = 0; j < d; ++j) {
          if (dg) dg[j] += partial[static_cast<std::size_t>(2 * d * c + j)];
          if (db) db[j] += partial[static_cast<std::size_t>(2 * d * c + d + j)];
        }
    }
  });
  return out;
}

/// Attention probabilities softmax(q k^T * scale + bias + mask) along the keys.
/// q (B, H, Lq, dh), k (B, H, Lk, dh); bias (G, H, Lq, Lk) or null with B % G == 0: batch
/// item b uses bias group b / (B / G) (G = 1: one bias for all; G = B: one per item; a
/// skeleton's graph bias shared by its T frames: B = clips x T, G = clips);
/// key_padding_mask (B, Lk) or null, nonzero = padded key (ignored, as in PyTorch).
/// A query whose keys are all padded gets all-zero probabilities (PyTorch gives NaN).
template <class T>
Var<T, 4> attention_probs(const Var<T, 4>& q, const Var<T, 4>& k, const std::type_identity_t<Var<T, 4>>* bias,
                          const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask, T scale) {
  const auto eq = q.extents(), ek = k.extents();
  const index_t B = eq[0], H = eq[1], Lq = eq[2], Lk = ek[2];
  if (ek[0] != B || ek[1] != H || ek[3] != eq[3])
    throw shape_error("samor::attention: q " + shape_string(eq) + " and k " + shape_string(ek) +
                      " need equal batch, heads and head width");
  const index_t G = bias ? bias->extents()[0] : 1;
  if (bias && (G < 1 || B % G != 0 || bias->extents() != extents_t<4>{G, H, Lq, Lk}))
    throw shape_error("samor::attention: bias must be (G, H, Lq, Lk) = (G, " + std::to_string(H) + ", " +
                      std::to_string(Lq) + ", " + std::to_string(Lk) + ") with G dividing the batch " +
                      std::to_string(B) + ", got " + shape_string(bias->extents()));
  const index_t per_group = B / G;
  if (key_padding_mask && key_padding_mask->extents() != extents_t<2>{B, Lk})
    throw shape_error("samor::attention: key_padding_mask must be (B, Lk) = " + shape_string(extents_t<2>{B, Lk}) +
                      ", got " + shape_string(key_padding_mask->extents()));
  const bool rg = q.requires_grad() || k.requires_grad() || (bias && bias->requires_grad());
  auto p = q.tape().template make<4>({B, H, Lq, Lk}, rg);
  auto pv = p.value();
  pv = matmul(q.value(), transpose(k.value()));
  T* pp = pv.data();
  const std::uint8_t* mp = key_padding_mask ? key_padding_mask->data() : nullptr;
  const Var<T, 4> bvar = bias ? contiguous(*bias) : Var<T, 4>();
  const T* bp = bias ? bvar.value().data() : nullptr;
  detail::run_chunks(B * H * Lq, 64, [&](index_t r0, index_t r1, int) {
    // The key padding mask of the current batch item as an additive row (0 or -inf).
    std::vector<T> mask_add(mp ? static_cast<std::size_t>(Lk) : 0);
    index_t mask_item = -1;
    for (index_t r = r0; r < r1; ++r) {
      const index_t b = r / (H * Lq), hq = r % (H * Lq);  // hq = h * Lq + i
      T* row = pp + r * Lk;
      const T* brow = bp ? bp + ((b / per_group) * H * Lq + hq) * Lk : nullptr;
      if (mp && b != mask_item) {
        for (index_t j = 0; j < Lk; ++j)
          mask_add[static_cast<std::size_t>(j)] = mp[b * Lk + j] ? -std::numeric_limits<T>::infinity() : T(0);
        mask_item = b;
      }
      const T mx = detail::scale_bias_mask_max(row, brow, mp ? mask_add.data() : nullptr, scale, Lk);
      if (!std::isfinite(mx)) {
        for (index_t j = 0; j < Lk; ++j) row[j] = T(0);
        continue;
      }
      const T inv = T(1) / samor::detail::exp_shifted_sum(row, row, Lk, mx);
      for (index_t j = 0; j < Lk; ++j) row[j] *= inv;
    }
  });
  const bool has_bias = bias != nullptr;
  p.tape().set_backward(p.id(), [q, k, bvar, has_bias, p, scale, B, H, Lq, Lk, G, per_group] {
    // dS = P * (dP - rowsum(dP * P)), then dq = scale dS k, dk = scale dS^T q, dbias = sum_B dS.
    const auto pvv = p.value();
    const auto dp = p.grad();
    Tensor<T, dynamic_shape<4>> ds({B, H, Lq, Lk}, uninitialized);  // every element written below
    const T* P = pvv.data();
    const T* dP = dp.data();
    T* dS = ds.data();
    detail::run_chunks(B * H * Lq, 64, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const T* pr = P + r * Lk;
        const T* gr = dP + r * Lk;
        const T dot = detail::row_dot(pr, gr, Lk);
        T* sr = dS + r * Lk;
        for (index_t j = 0; j < Lk; ++j) sr[j] = pr[j] * (gr[j] - dot);
      }
    });
    if (has_bias && bvar.requires_grad()) {
      if (G == 1) {
        detail::add_grad(bvar, sum(ds, 0));
      } else {
        const TensorView<T, dynamic_shape<5>> grouped(ds.data(), {G, per_group, H, Lq, Lk});
        detail::add_grad(bvar, sum(grouped, 1));  // (G, H, Lq, Lk)
      }
    }
    if (!q.requires_grad() && !k.requires_grad()) return;
    ds *= scale;  // in place: the products below read scale * dS without a temporary each
    if (q.requires_grad()) detail::add_grad(q, matmul(ds, k.value()));
    if (k.requires_grad()) detail::add_grad(k, matmul(transpose(ds), q.value()));
  });
  return p;
}

/// The same with one bias (H, Lq, Lk) for every batch item.
template <class T>
Var<T, 4> attention_probs(const Var<T, 4>& q, const Var<T, 4>& k, const std::type_identity_t<Var<T, 3>>* bias,
                          const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask, T scale) {
  if (!bias) return attention_probs(q, k, static_cast<const Var<T, 4>*>(nullptr), key_padding_mask, scale);
  const Var<T, 4> b4 = unsqueeze(*bias, 0);  // (1, H, Lq, Lk)
  return attention_probs(q, k, &b4, key_padding_mask, scale);
}

namespace detail {
// softmax(q k^T / sqrt(dh) + bias + mask) (B, H, Lq, Lk), also stored in *probs when given:
// what attention() and attention_merged() share.
template <class T, std::size_t RB>
Var<T, 4> scaled_attention_probs(const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, RB>* bias,
                                 const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask, Var<T, 4>* probs) {
  const T scale = T(1) / std::sqrt(static_cast<T>(q.extents()[3]));
  auto p = attention_probs(q, k, bias, key_padding_mask, scale);
  if (probs) *probs = p;
  return p;
}
}  // namespace detail

/// Multi-head scaled dot-product attention: softmax(q k^T / sqrt(dh) + bias + mask) v.
/// q (B, H, Lq, dh), k (B, H, Lk, dh), v (B, H, Lk, dv) -> (B, H, Lq, dv); bias (H, Lq, Lk)
/// or grouped (G, H, Lq, Lk) as attention_probs says.
/// If `probs` is given it receives the probabilities (differentiable: a loss on them,
/// such as attention supervision, back-propagates into q, k and the bias).
template <class T, std::size_t RB = 3>
  requires(RB == 3 || RB == 4)
Var<T, 4> attention(const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, 4>& v, const Var<T, RB>* bias,
                    const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                    std::type_identity_t<Var<T, 4>>* probs = nullptr) {
  return matmul(detail::scaled_attention_probs(q, k, bias, key_padding_mask, probs), v);
}
template <class T>
Var<T, 4> attention(const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, 4>& v, std::nullptr_t = nullptr,
                    const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                    std::type_identity_t<Var<T, 4>>* probs = nullptr) {
  return attention(q, k, v, static_cast<const Var<T, 4>*>(nullptr), key_padding_mask, probs);
}

/// Attention's value product with the heads merged into the feature axis: p (B, H, Lq, Lk),
/// v (B, H, Lk, dv) -> (B, Lq, H * dv) with out[b, i, h * dv + c] = sum_j p[b, h, i, j]
/// v[b, h, j, c]. The same as reshape(permute(matmul(p, v), {0, 2, 1, 3}), (B, Lq, H * dv))
/// without that copy (forward and backward): each head's product is written straight into
/// its columns, and its gradient read from them, as strided matrices.
template <class T>
Var<T, 3> attention_values_merged(const Var<T, 4>& p, const Var<T, 4>& v) {
  const auto ep = p.extents(), ev = v.extents();
  if (ev[0] != ep[0] || ev[1] != ep[1] || ev[2] != ep[3])
    throw shape_error("samor::attention_values_merged: probabilities " + shape_string(ep) + " and values " +
                      shape_string(ev) + " need equal batch and heads, and keys (Lk) on both");
  const index_t B = ep[0], H = ep[1], Lq = ep[2], dv = ev[3];
  // The (B, H, Lq, dv) view of a (B, Lq, H * dv) buffer.
  auto heads = [B, H, Lq, dv](T* data) {
    return TensorView<T, dynamic_shape<4>>(data, {B, H, Lq, dv}, {Lq * H * dv, dv, H * dv, 1});
  };
  auto out = p.tape().template make<3>({B, Lq, H * dv}, p.requires_grad() || v.requires_grad());
  heads(out.value().data()) = matmul(p.value(), v.value());
  out.tape().set_backward(out.id(), [p, v, out, heads] {
    const auto g = heads(out.grad().data());  // (B, H, Lq, dv), rows H * dv apart
    if (p.requires_grad()) detail::add_grad(p, matmul(g, transpose(v.value())));
    if (v.requires_grad()) detail::add_grad(v, matmul(transpose(p.value()), g));
  });
  return out;
}

/// attention() with the heads merged into the feature axis: q (B, H, Lq, dh), k (B, H, Lk, dh),
/// v (B, H, Lk, dv) -> (B, Lq, H * dv), ready for the output projection (no permute copy).
/// bias, key_padding_mask and probs as attention() takes them.
template <class T, std::size_t RB = 4>
  requires(RB == 3 || RB == 4)
Var<T, 3> attention_merged(const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, 4>& v, const Var<T, RB>* bias,
                           const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                           std::type_identity_t<Var<T, 4>>* probs = nullptr) {
  return attention_values_merged(detail::scaled_attention_probs(q, k, bias, key_padding_mask, probs), v);
}

namespace detail {
inline index_t conv_out_length(index_t L, index_t K, index_t stride, index_t pad) {
  return (L + 2 * pad - K) / stride + 1;
}
}  // namespace detail

/// Temporal convolution, channels-last: x (N, L, Cin), weight (Cout, Cin, K) in
/// PyTorch's layout, bias (Cout) or null -> (N, Lout, Cout) with
/// Lout = (L + 2 pad - K) / stride + 1. Computed as im2col then one GEMM.
template <class T>
Var<T, 3> conv1d(const Var<T, 3>& x, const Var<T, 3>& weight, const std::type_identity_t<Var<T, 1>>* bias,
                 index_t stride, index_t pad) {
  const auto ex = x.extents(), ew = weight.extents();
  const index_t N = ex[0], L = ex[1], Cin = ex[2], Cout = ew[0], K = ew[2];
  if (ew[1] != Cin)
    throw shape_error("samor::conv1d: input " + shape_string(ex) + " (N, L, Cin) and weight " + shape_string(ew) +
                      " (Cout, Cin, K) disagree on Cin");
  if (stride < 1 || pad < 0 || L + 2 * pad < K)
    throw shape_error("samor::conv1d: stride " + std::to_string(stride) + ", padding " + std::to_string(pad) +
                      " and kernel " + std::to_string(K) + " do not fit length " + std::to_string(L));
  if (bias && bias->extents()[0] != Cout) throw shape_error("samor::conv1d: bias must have Cout elements");
  const index_t Lout = detail::conv_out_length(L, K, stride, pad);
  const auto xin = contiguous(x);
  // cols: (N * Lout, Cin * K), column ci * K + kk = x[n, t * stride + kk - pad, ci]
  Tensor<T, dynamic_shape<2>> cols({N * Lout, Cin * K}, uninitialized);  // every element written below
  {
    const T* xp = xin.value().data();
    T* cp = cols.data();
    detail::run_chunks(N * Lout, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / Lout, t = r % Lout;
        T* crow = cp + r * Cin * K;
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t s = t * stride + kk - pad;
          const T* src = (s >= 0 && s < L) ? xp + (n * L + s) * Cin : nullptr;
          for (index_t ci = 0; ci < Cin; ++ci) crow[ci * K + kk] = src ? src[ci] : T(0);
        }
      }
    });
  }
  const bool rg = x.requires_grad() || weight.requires_grad() || (bias && bias->requires_grad());
  auto out = x.tape().template make<3>({N, Lout, Cout}, rg);
  const auto w2 = reshape(contiguous(weight), extents_t<2>{Cout, Cin * K});
  {
    auto y2 = reshape(out.value(), extents_t<2>{N * Lout, Cout});
    y2 = matmul(cols, transpose(w2.value()));
    if (bias) y2 += bias->value();
  }
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [xin, w2, b, has_bias, out, cols = std::move(cols), N, L, Cin, K, Lout, stride, pad, Cout] {
    const auto g2 = reshape(out.grad(), extents_t<2>{N * Lout, Cout});
    if (w2.requires_grad()) detail::add_grad(w2, matmul(transpose(g2), cols));
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(g2, 0));
    if (xin.requires_grad()) {
      const Tensor<T, dynamic_shape<2>> dcols = matmul(g2, w2.value());  // (N * Lout, Cin * K)
      T* dx = xin.grad().data();
      const T* dc = dcols.data();
      // col2im: each input row gathers from the output rows that read it (no write races).
      detail::run_chunks(N * L, 8, [&](index_t r0, index_t r1, int) {
        for (index_t r = r0; r < r1; ++r) {
          const index_t n = r / L, s = r % L;
          T* dxr = dx + r * Cin;
          for (index_t kk = 0; kk < K; ++kk) {
            const index_t num = s + pad - kk;  // = t * stride
            if (num < 0 || num % stride) continue;
            const index_t t = num / stride;
            if (t >= Lout) continue;
            const T* crow = dc + (n * Lout + t) * Cin * K;
            for (index_t ci = 0; ci < Cin; ++ci) dxr[ci] += crow[ci * K + kk];
          }
        }
      });
    }
  });
  return out;
}

/// Transposed temporal convolution, channels-last: x (N, L, Cin), weight (Cin, Cout, K)
/// in PyTorch's layout, bias (Cout) or null -> (N, Lout, Cout) with
/// Lout = (L - 1) stride - 2 pad + K.
template <class T>
Var<T, 3> conv_transpose1d(const Var<T, 3>& x, const Var<T, 3>& weight, const std::type_identity_t<Var<T, 1>>* bias,
                           index_t stride, index_t pad) {
  const auto ex = x.extents(), ew = weight.extents();
  const index_t N = ex[0], L = ex[1], Cin = ex[2], Cout = ew[1], K = ew[2];
  if (ew[0] != Cin)
    throw shape_error("samor::conv_transpose1d: input " + shape_string(ex) + " (N, L, Cin) and weight " +
                      shape_string(ew) + " (Cin, Cout, K) disagree on Cin");
  const index_t Lout = (L - 1) * stride - 2 * pad + K;
  if (stride < 1 || pad < 0 || Lout < 1)
    throw shape_error("samor::conv_transpose1d: stride " + std::to_string(stride) + ", padding " +
                      std::to_string(pad) + " and kernel " + std::to_string(K) + " give no output for length " +
                      std::to_string(L));
  if (bias && bias->extents()[0] != Cout) throw shape_error("samor::conv_transpose1d: bias must have Cout elements");
  const auto xin = contiguous(x);
  const auto x2 = reshape(xin, extents_t<2>{N * L, Cin});
  const auto w2 = reshape(contiguous(weight), extents_t<2>{Cin, Cout * K});
  // ycol: (N * L, Cout * K), column co * K + kk contributes to out[n, t * stride + kk - pad, co]
  const Tensor<T, dynamic_shape<2>> ycol = matmul(x2.value(), w2.value());
  const bool rg = x.requires_grad() || weight.requires_grad() || (bias && bias->requires_grad());
  auto out = x.tape().template make<3>({N, Lout, Cout}, rg);
  {
    T* yp = out.value().data();
    const T* yc = ycol.data();
    const T* bp = bias ? bias->value().data() : nullptr;
    detail::run_chunks(N * Lout, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / Lout, o = r % Lout;
        T* yr = yp + r * Cout;
        for (index_t co = 0; co < Cout; ++co) yr[co] = bp ? bp[co] : T(0);
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t num = o + pad - kk;  // = t * stride
          if (num < 0 || num % stride) continue;
          const index_t t = num / stride;
          if (t >= L) continue;
          const T* crow = yc + (n * L + t) * Cout * K;
          for (index_t co = 0; co < Cout; ++co) yr[co] += crow[co * K + kk];
        }
      }
    });
  }
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [x2, w2, b, has_bias, out, N, L, K, Lout, stride, pad, Cout] {
    const T* g = out.grad().data();
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(reshape(out.grad(), extents_t<2>{N * Lout, Cout}), 0));
    if (!x2.requires_grad() && !w2.requires_grad()) return;
    Tensor<T, dynamic_shape<2>> dycol({N * L, Cout * K}, uninitialized);  // every element gathered below
    T* dc = dycol.data();
    detail::run_chunks(N * L, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / L, t = r % L;
        T* crow = dc + r * Cout * K;
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t o = t * stride + kk - pad;
          const T* gr = (o >= 0 && o < Lout) ? g + (n * Lout + o) * Cout : nullptr;
          for (index_t co = 0; co < Cout; ++co) crow[co * K + kk] = gr ? gr[co] : T(0);
        }
      }
    });
    if (x2.requires_grad()) detail::add_grad(x2, matmul(dycol, transpose(w2.value())));
    if (w2.requires_grad()) detail::add_grad(w2, matmul(transpose(x2.value()), dycol));
  });
  return out;
}

/// Mean of bags of table rows (PyTorch's EmbeddingBag, mode "mean"): bag i is the rows
/// weight[indices[offsets[i] .. offsets[i + 1])]; weight (N, d), indices (M), offsets
/// (bags + 1) non-decreasing from 0 to M -> (bags, d). An empty bag gives zeros. The
/// backward rule scatter-adds into the picked rows.
template <class T>
Var<T, 2> embedding_bag_mean(const Var<T, 2>& weight, const std::vector<index_t>& indices,
                             const std::vector<index_t>& offsets) {
  const index_t N = weight.extents()[0], d = weight.extents()[1];
  if (offsets.empty() || offsets.front() != 0 || offsets.back() != static_cast<index_t>(indices.size()))
    throw shape_error("samor::embedding_bag_mean: offsets must run from 0 to the " + std::to_string(indices.size()) +
                      " indices");
  for (std::size_t i = 1; i < offsets.size(); ++i)
    if (offsets[i] < offsets[i - 1]) throw shape_error("samor::embedding_bag_mean: offsets must not decrease");
  for (index_t id : indices)
    if (id < 0 || id >= N)
      throw shape_error("samor::embedding_bag_mean: index " + std::to_string(id) + " is out of range for " +
                        std::to_string(N) + " rows");
  const index_t bags = static_cast<index_t>(offsets.size()) - 1;
  const auto wc = contiguous(weight);
  auto out = weight.tape().template make<2>({bags, d}, weight.requires_grad());
  T* o = out.value().data();
  const T* w = wc.value().data();
  for (index_t b = 0; b < bags; ++b) {
    T* row = o + b * d;
    std::fill(row, row + d, T(0));
    const index_t lo = offsets[static_cast<std::size_t>(b)], hi = offsets[static_cast<std::size_t>(b + 1)];
    for (index_t m = lo; m < hi; ++m) {
      const T* src = w + indices[static_cast<std::size_t>(m)] * d;
      for (index_t c = 0; c < d; ++c) row[c] += src[c];
    }
    if (hi > lo)
      for (index_t c = 0; c < d; ++c) row[c] /= static_cast<T>(hi - lo);
  }
  out.tape().set_backward(out.id(), [wc, out, indices, offsets, bags, d] {
    const auto gc = out.grad();  // contiguous: a fresh node
    T* gw = wc.grad().data();
    for (index_t b = 0; b < bags; ++b) {
      const index_t lo = offsets[static_cast<std::size_t>(b)], hi = offsets[static_cast<std::size_t>(b + 1)];
      if (hi == lo) continue;
      const T inv = T(1) / static_cast<T>(hi - lo);
      const T* g = gc.data() + b * d;
      for (index_t m = lo; m < hi; ++m) {
        T* dst = gw + indices[static_cast<std::size_t>(m)] * d;
        for (index_t c = 0; c < d; ++c) dst[c] += g[c] * inv;
      }
    }
  });
  return out;
}

/// Inverted dropout: zeroes each element with probability p and scales the rest by
/// 1 / (1 - p). Identity when p == 0 or `training` is false.
template <class T, std::size_t R>
Var<T, R> dropout(const Var<T, R>& x, T p, Rng& rng, bool training = true) {
  if (p < T(0) || p >= T(1)) throw error("samor::dropout: p must be in [0, 1), got " + std::to_string(p));
  if (!training || p == T(0)) return x;
  Tensor<T, dynamic_shape<R>> mask(x.extents());
  const T keep = T(1) / (T(1) - p);
  for (index_t i = 0; i < mask.size(); ++i) mask.data()[i] = rng.uniform() < static_cast<double>(p) ? T(0) : keep;
  auto out = x.tape().template make<R>(x.extents(), x.requires_grad());
  out.value() = x.value() * mask;
  out.tape().set_backward(out.id(), [x, out, mask = std::move(mask)] { detail::add_grad(x, out.grad() * mask); });
  return out;
}

/// Mean squared error over all elements.
template <class T, std::size_t R>
Var<T, 0> mse_loss(const Var<T, R>& pred, const Var<T, R>& target) {
  return mean(square(pred - target));
}

/// Smooth-L1 (Huber with beta) averaged over all elements:
/// 0.5 d^2 / beta where |d| < beta, |d| - 0.5 beta elsewhere.
template <class T, std::size_t R>
Var<T, 0> smooth_l1_loss(const Var<T, R>& pred, const Var<T, R>& target, T beta = T(1)) {
  if (pred.extents() != target.extents())
    throw shape_error("samor::smooth_l1_loss: shapes " + shape_string(pred.extents()) + " and " +
                      shape_string(target.extents()) + " differ");
  if (!(beta > T(0))) throw error("samor::smooth_l1_loss: beta must be > 0");
  const index_t n = pred.size();
  if (n == 0) throw shape_error("samor::smooth_l1_loss: empty input");
  const auto pc = contiguous(pred), tc = contiguous(target);
  const T* a = pc.value().data();
  const T* b = tc.value().data();
  T total = 0;
  for (index_t i = 0; i < n; ++i) {
    const T d = a[i] - b[i], ad = std::abs(d);
    total += ad < beta ? T(0.5) * d * d / beta : ad - T(0.5) * beta;
  }
  auto out = pred.tape().template make<0>({}, pred.requires_grad() || target.requires_grad());
  out.value()() = total / static_cast<T>(n);
  out.tape().set_backward(out.id(), [pc, tc, out, n, beta] {
    const T g = out.grad()() / static_cast<T>(n);
    const T* a = pc.value().data();
    const T* b = tc.value().data();
    T* ga = pc.requires_grad() ? pc.grad().data() : nullptr;
    T* gb = tc.requires_grad() ? tc.grad().data() : nullptr;
    for (index_t i = 0; i < n; ++i) {
      const T d = a[i] - b[i];
      const T dd = (std::abs(d) < beta ? d / beta : (d > 0 ? T(1) : T(-1))) * g;
      if (ga) ga[i] += dd;
      if (gb) gb[i] -= dd;
    }
  });
  return out;
}

/// Cross-entropy of logits (N, C) against class indices (N), averaged over the
/// targets that are not ignore_index (PyTorch's default reduction). All ignored:
/// the loss is 0.
template <class T>
Var<T, 0> cross_entropy(const Var<T, 2>& logits, const Tensor<index_t, dynamic_shape<1>>& targets,
                        index_t ignore_index = -100) {
  const index_t N = logits.extents()[0], C = logits.extents()[1];
  if (targets.extents()[0] != N)
    throw shape_error("samor::cross_entropy: " + std::to_string(targets.extents()[0]) + " targets for logits " +
                      shape_string(logits.extents()));
  index_t count = 0;
  for (index_t i = 0; i < N; ++i) {
    const index_t t = targets(i);
    if (t == ignore_index) continue;
    if (t < 0 || t >= C)
      throw shape_error("samor::cross_entropy: target " + std::to_string(t) + " at row " + std::to_string(i) +
                        " is out of range for " + std::to_string(C) + " classes");
    ++count;
  }
  const auto lc = contiguous(logits);
  Tensor<T, dynamic_shape<2>> logp = log_softmax(lc.value(), 1);  // (N, C)
  T total = 0;
  for (index_t i = 0; i < N; ++i)
    if (targets(i) != ignore_index) total -= logp(i, targets(i));
  auto out = logits.tape().template make<0>({}, logits.requires_grad());
  out.value()() = count ? total / static_cast<T>(count) : T(0);
  out.tape().set_backward(out.id(), [lc, out, logp = std::move(logp), targets, ignore_index, count, N, C] {
    if (!count) return;
    const T g = out.grad()() / static_cast<T>(count);
    T* gl = lc.grad().data();
    for (index_t i = 0; i < N; ++i) {
      const index_t t = targets(i);
      if (t == ignore_index) continue;
      T* row = gl + i * C;
      const T* lp = logp.data() + i * C;
      for (index_t c = 0; c < C; ++c) row[c] += g * (std::exp(lp[c]) - (c == t ? T(1) : T(0)));
    }
  });
  return out;
}

/// sum(x * mask) / sum(mask): the mean over the positions where mask is nonzero
/// (mask broadcasts to x; a weight mask works too). An all-zero mask gives 0.
template <class T, std::size_t R, class S>
Var<T, 0> masked_mean(const Var<T, R>& x, const Tensor<T, S>& mask) {
  const T denom = sum(mask);
  auto m = x.tape().input(mask);
  auto weighted = sum(x * m);
  if (denom == T(0)) return weighted * T(0);
  return weighted * (T(1) / denom);
}

}  // namespace samor
