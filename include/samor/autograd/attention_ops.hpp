// SPDX-License-Identifier: MIT
// Attention as fused differentiable ops: the probabilities (scaled scores + additive bias + key
// padding mask + softmax), scaled dot-product attention, and its value product written with the
// heads merged into the feature axis. PyTorch's definitions are the reference. The softmax rows
// and their backward pass are samor::kernels, beside the ops that use them, and callable without
// a tape (kernels::attention_probs, kernels::attention on tensors).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <samor/autograd/detail/row_kernels.hpp>
#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/linalg_ops.hpp>
#include <samor/autograd/shape_ops.hpp>
#include <samor/autograd/tape.hpp>

namespace samor {

namespace detail {
// The shapes attention_probs takes (its comment), or a shape_error naming them.
inline void check_attention_shapes(const extents_t<4>& eq, const extents_t<4>& ek, const std::optional<extents_t<4>>& bias,
                                   const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask) {
  const index_t B = eq[0], H = eq[1], Lq = eq[2], Lk = ek[2];
  if (ek[0] != B || ek[1] != H || ek[3] != eq[3])
    throw shape_error("samor::attention: q " + shape_string(eq) + " and k " + shape_string(ek) +
                      " need equal batch, heads and head width");
  const index_t G = bias ? (*bias)[0] : 1;
  if (bias && (G < 1 || B % G != 0 || *bias != extents_t<4>{G, H, Lq, Lk}))
    throw shape_error("samor::attention: bias must be (G, H, Lq, Lk) = (G, " + std::to_string(H) + ", " +
                      std::to_string(Lq) + ", " + std::to_string(Lk) + ") with G dividing the batch " +
                      std::to_string(B) + ", got " + shape_string(*bias));
  if (key_padding_mask && key_padding_mask->extents() != extents_t<2>{B, Lk})
    throw shape_error("samor::attention: key_padding_mask must be (B, Lk) = " + shape_string(extents_t<2>{B, Lk}) +
                      ", got " + shape_string(key_padding_mask->extents()));
}
}  // namespace detail

namespace kernels {

/// The softmax rows of attention, no tape, in place: scores (B, H, Lq, Lk) holding q k^T
/// become softmax(scores * scale + bias + mask) along the keys. bias (G, H, Lq, Lk) or null,
/// batch item b reading group b / (B / G); key_padding_mask (B, Lk) or null (nonzero =
/// padded key). A row whose keys are all padded becomes zeros. Rows run on the thread pool.
template <class T>
void attention_softmax_rows(T* scores, const T* bias, index_t G, const std::uint8_t* key_padding_mask, T scale, index_t B,
                            index_t H, index_t Lq, index_t Lk) {
  const index_t per_group = B / std::max<index_t>(G, 1);
  detail::run_chunks(B * H * Lq, 64, [&](index_t r0, index_t r1, int) {
    // The key padding mask of the current batch item as an additive row (0 or -inf).
    std::vector<T> mask_add(key_padding_mask ? static_cast<std::size_t>(Lk) : 0);
    index_t mask_item = -1;
    for (index_t r = r0; r < r1; ++r) {
      const index_t b = r / (H * Lq), hq = r % (H * Lq);  // hq = h * Lq + i
      T* row = scores + r * Lk;
      const T* brow = bias ? bias + ((b / per_group) * H * Lq + hq) * Lk : nullptr;
      if (key_padding_mask && b != mask_item) {
        for (index_t j = 0; j < Lk; ++j)
          mask_add[static_cast<std::size_t>(j)] = key_padding_mask[b * Lk + j] ? -std::numeric_limits<T>::infinity() : T(0);
        mask_item = b;
      }
      const T mx = detail::scale_bias_mask_max(row, brow, key_padding_mask ? mask_add.data() : nullptr, scale, Lk);
      if (!std::isfinite(mx)) {
        for (index_t j = 0; j < Lk; ++j) row[j] = T(0);
        continue;
      }
      const T inv = T(1) / samor::detail::exp_shifted_sum(row, row, Lk, mx);
      for (index_t j = 0; j < Lk; ++j) row[j] *= inv;
    }
  });
}

/// Softmax's backward pass over `rows` rows of width n: ds = p * (dp - rowsum(dp * p)).
template <class T>
void softmax_rows_backward(const T* p, const T* dp, T* ds, index_t rows, index_t n) {
  detail::run_chunks(rows, 64, [&](index_t r0, index_t r1, int) {
    for (index_t r = r0; r < r1; ++r) {
      const T* pr = p + r * n;
      const T* gr = dp + r * n;
      const T dot = detail::row_dot(pr, gr, n);
      T* sr = ds + r * n;
      for (index_t j = 0; j < n; ++j) sr[j] = pr[j] * (gr[j] - dot);
    }
  });
}

/// Attention probabilities without a tape (inference): softmax(q k^T * scale + bias + mask)
/// along the keys, shapes and semantics as samor::attention_probs. q (B, H, Lq, dh),
/// k (B, H, Lk, dh), bias (G, H, Lq, Lk) or null -> (B, H, Lq, Lk).
template <class T>
Tensor<T, dynamic_shape<4>> attention_probs(const Tensor<T, dynamic_shape<4>>& q, const Tensor<T, dynamic_shape<4>>& k,
                                            const Tensor<T, dynamic_shape<4>>* bias,
                                            const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask, T scale) {
  const auto eq = q.extents(), ek = k.extents();
  const index_t B = eq[0], H = eq[1], Lq = eq[2], Lk = ek[2];
  detail::check_attention_shapes(eq, ek, bias ? std::optional<extents_t<4>>(bias->extents()) : std::nullopt,
                                 key_padding_mask);
  Tensor<T, dynamic_shape<4>> p(matmul(q, transpose(k)));
  attention_softmax_rows(p.data(), bias ? bias->data() : static_cast<const T*>(nullptr), bias ? bias->extents()[0] : 1,
                         key_padding_mask ? key_padding_mask->data() : nullptr, scale, B, H, Lq, Lk);
  return p;
}

/// Scaled dot-product attention without a tape: softmax(q k^T / sqrt(dh) + bias + mask) v.
/// v (B, H, Lk, dv) -> (B, H, Lq, dv).
template <class T>
Tensor<T, dynamic_shape<4>> attention(const Tensor<T, dynamic_shape<4>>& q, const Tensor<T, dynamic_shape<4>>& k,
                                      const Tensor<T, dynamic_shape<4>>& v, const Tensor<T, dynamic_shape<4>>* bias = nullptr,
                                      const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr) {
  if (v.extents()[0] != k.extents()[0] || v.extents()[1] != k.extents()[1] || v.extents()[2] != k.extents()[2])
    throw shape_error("samor::kernels::attention: k " + shape_string(k.extents()) + " and v " + shape_string(v.extents()) +
                      " need equal batch, heads and keys");
  const T scale = T(1) / std::sqrt(static_cast<T>(q.extents()[3]));
  return Tensor<T, dynamic_shape<4>>(matmul(attention_probs(q, k, bias, key_padding_mask, scale), v));
}

}  // namespace kernels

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
  detail::check_attention_shapes(eq, ek, bias ? std::optional<extents_t<4>>(bias->extents()) : std::nullopt,
                                 key_padding_mask);
  const index_t G = bias ? bias->extents()[0] : 1;
  const index_t per_group = B / G;
  const bool rg = q.requires_grad() || k.requires_grad() || (bias && bias->requires_grad());
  auto p = q.tape().template make<4>({B, H, Lq, Lk}, rg);
  auto pv = p.value();
  pv = matmul(q.value(), transpose(k.value()));
  const Var<T, 4> bvar = bias ? contiguous(*bias) : Var<T, 4>();
  kernels::attention_softmax_rows(pv.data(), bias ? bvar.value().data() : static_cast<const T*>(nullptr), G,
                                  key_padding_mask ? key_padding_mask->data() : nullptr, scale, B, H, Lq, Lk);
  const bool has_bias = bias != nullptr;
  p.tape().set_backward(p.id(), [q, k, bvar, has_bias, p, scale, B, H, Lq, Lk, G, per_group] {
    // dS = P * (dP - rowsum(dP * P)), then dq = scale dS k, dk = scale dS^T q, dbias = sum_B dS.
    const auto pvv = p.value();
    const auto dp = p.grad();
    Tensor<T, dynamic_shape<4>> ds({B, H, Lq, Lk}, uninitialized);  // every element written below
    kernels::softmax_rows_backward(pvv.data(), dp.data(), ds.data(), B * H * Lq, Lk);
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

}  // namespace samor
