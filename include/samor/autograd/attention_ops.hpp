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
#include <tuple>
#include <type_traits>
#include <utility>
#include <vector>

#include <samor/autograd/detail/row_kernels.hpp>
#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/linalg_ops.hpp>
#include <samor/autograd/shape_ops.hpp>
#include <samor/autograd/tape.hpp>
#include <samor/core/matmul.hpp>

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

// One row of attention scores (Lk) holding q k^T -> softmax(row * scale + bias + mask) in place;
// brow (Lk) or null, mask_add (Lk: 0 or -inf) or null. A row whose keys are all masked becomes zeros.
template <class T>
void attention_softmax_row(T* row, const T* brow, const T* mask_add, T scale, index_t Lk) {
  const T mx = scale_bias_mask_max(row, brow, mask_add, scale, Lk);
  if (!std::isfinite(mx)) {
    for (index_t j = 0; j < Lk; ++j) row[j] = T(0);
    return;
  }
  const T inv = T(1) / exp_shifted_sum(row, row, Lk, mx);
  for (index_t j = 0; j < Lk; ++j) row[j] *= inv;
}

// The (b, h) matrix of a (B, H, rows, cols) tensor at `base` with strides st.
template <class T>
MatrixDesc<T> head_matrix(T* base, const extents_t<4>& e, const extents_t<4>& st, index_t b, index_t h) {
  return {base + b * st[0] + h * st[1], e[2], e[3], st[2], st[3]};
}

// Chunk grain over the B H pairs of an attention kernel whose pairs each take `work` multiply-adds:
// the thread pool only when the batch of products would use it (the batched matmul's rule).
inline index_t attention_pair_grain(index_t pairs, index_t work) {
  return pairs * work >= parallel_gemm_grain ? 1 : std::max<index_t>(pairs, 1);
}

// Whether the (b, h) matrices of a view (strides st) can go to gemm_serial as they are: unit
// column stride (the row kernels' destinations need it; operands are read with any row stride).
inline bool unit_head_columns(const extents_t<4>& e, const extents_t<4>& st) { return st[3] == 1 || e[3] == 1; }

// Whether two (B, H, rows, cols) views certainly share no element: their address ranges do not
// meet, or they are column blocks of one row-major buffer that do not meet within a row (the
// heads of q, k and v as slices of one projection's rows: same strides, unit columns, batch
// and row strides multiples of the row length s2, all H heads within it). Otherwise false.
template <class T>
bool head_views_disjoint(const T* a, const extents_t<4>& ea, const extents_t<4>& sa, const T* b, const extents_t<4>& eb,
                         const extents_t<4>& sb) {
  const auto ra = byte_range<4>(a, ea, sa, sizeof(T)), rb = byte_range<4>(b, eb, sb, sizeof(T));
  if (ra.lo >= rb.hi || rb.lo >= ra.hi) return true;
  const index_t s2 = sa[2];
  if (sa != sb || sa[3] != 1 || s2 <= 0 || sa[0] % s2 != 0 || sa[1] < 0 || ea[1] != eb[1]) return false;
  const index_t span_a = (ea[1] - 1) * sa[1] + ea[3], span_b = (eb[1] - 1) * sb[1] + eb[3];  // columns a row holds
  if (span_a > s2 || span_b > s2) return false;
  const index_t x = (((b - a) % s2) + s2) % s2;  // where b's columns start within a's rows
  return x >= span_a && x + span_b <= s2;
}

}  // namespace detail

namespace kernels {

/// Attention probabilities into p (B, H, Lq, Lk), contiguous, one (b, h) pair at a time: the
/// pair's scores q k^T (Lq x Lk) are still in cache when its softmax rows read them. q (B, H,
/// Lq, dh) and k (B, H, Lk, dh) with strides sq, sk and unit column strides; bias, G, mask and
/// scale as attention_softmax_rows takes them.
template <class T>
void attention_probs_into(T* p, const T* q, const extents_t<4>& eq, const extents_t<4>& sq, const T* k,
                          const extents_t<4>& ek, const extents_t<4>& sk, const T* bias, index_t G,
                          const std::uint8_t* key_padding_mask, T scale) {
  const index_t B = eq[0], H = eq[1], Lq = eq[2], dh = eq[3], Lk = ek[2];
  const index_t per_group = B / std::max<index_t>(G, 1);
  detail::run_chunks(B * H, detail::attention_pair_grain(B * H, Lq * Lk * dh), [&](index_t i0, index_t i1, int) {
    std::vector<T> mask_add(key_padding_mask ? static_cast<std::size_t>(Lk) : 0);
    index_t mask_item = -1;
    for (index_t i = i0; i < i1; ++i) {
      const index_t b = i / H, h = i % H;
      T* pi = p + i * Lq * Lk;
      const auto qm = detail::head_matrix(q, eq, sq, b, h);
      const auto km = detail::head_matrix(k, ek, sk, b, h);  // (Lk, dh): its transpose is the right operand
      detail::gemm_serial<T>({pi, Lq, Lk, Lk, 1}, qm, km.transposed(), T(1), false);
      if (key_padding_mask && b != mask_item) {
        for (index_t j = 0; j < Lk; ++j)
          mask_add[static_cast<std::size_t>(j)] = key_padding_mask[b * Lk + j] ? -std::numeric_limits<T>::infinity() : T(0);
        mask_item = b;
      }
      const T* bh = bias ? bias + ((b / per_group) * H + h) * Lq * Lk : nullptr;
      for (index_t r = 0; r < Lq; ++r)
        detail::attention_softmax_row(pi + r * Lk, bh ? bh + r * Lk : nullptr, key_padding_mask ? mask_add.data() : nullptr,
                                      scale, Lk);
    }
  });
}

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
      detail::attention_softmax_row(row, brow, key_padding_mask ? mask_add.data() : nullptr, scale, Lk);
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
  const T* bias_data = bias ? bias->data() : static_cast<const T*>(nullptr);
  const index_t G = bias ? bias->extents()[0] : 1;
  const std::uint8_t* mask_data = key_padding_mask ? key_padding_mask->data() : nullptr;
  if (!detail::unit_head_columns(eq, q.strides()) || !detail::unit_head_columns(ek, k.strides())) {
    Tensor<T, dynamic_shape<4>> p(matmul(q, transpose(k)));
    attention_softmax_rows(p.data(), bias_data, G, mask_data, scale, B, H, Lq, Lk);
    return p;
  }
  Tensor<T, dynamic_shape<4>> p({B, H, Lq, Lk}, uninitialized);  // every element written below
  attention_probs_into(p.data(), q.data(), eq, q.strides(), k.data(), ek, k.strides(), bias_data, G, mask_data, scale);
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

namespace detail {
// The bias gradient of attention_probs: dS (B, H, Lq, Lk) summed over each group's batch items
// -> (G, H, Lq, Lk).
template <class T>
void add_attention_bias_grad(const Var<T, 4>& bias, const Tensor<T, dynamic_shape<4>>& ds, index_t G, index_t per_group) {
  const auto e = ds.extents();
  if (G == 1) {
    add_grad(bias, sum(ds, 0));
  } else {
    const TensorView<const T, dynamic_shape<5>> grouped(ds.data(), {G, per_group, e[1], e[2], e[3]});
    add_grad(bias, sum(grouped, 1));  // (G, H, Lq, Lk)
  }
}

// Whether two nodes' gradients, seen as (B, H, rows, cols) views, may share memory: the pairs
// the backward rules below write from different threads must not meet.
template <class T>
bool head_grads_meet(const Var<T, 4>& a, const Var<T, 4>& b) {
  if (a.id() == b.id() || !a.requires_grad() || !b.requires_grad()) return false;
  Tape<T>& tape = a.tape();
  // A gradient not yet allocated is an owned buffer of its own (an alias's source gets its
  // buffer when the alias is made).
  if (!tape.has_grad(a.id()) || !tape.has_grad(b.id())) return false;
  return !head_views_disjoint<T>(a.grad().data(), a.extents(), tape.template strides_of<4>(a.id()), b.grad().data(),
                                 b.extents(), tape.template strides_of<4>(b.id()));
}

// One operand of a backward rule that works (b, h) pair by pair: its value and, where it needs
// one, its gradient, both (B, H, rows, cols) views with their strides.
template <class T>
struct PairOperand {
  const Var<T, 4>& var;
  extents_t<4> e, value_strides, grad_strides;
  const T* value;
  T* grad = nullptr;   // set by take_grad where the node needs a gradient
  bool fresh = false;  // the buffer is owned and untouched: the first contribution is written, not added

  explicit PairOperand(const Var<T, 4>& x)
      : var(x), e(x.extents()), value_strides(x.value().strides()), grad_strides(x.tape().template strides_of<4>(x.id())),
        value(x.value().data()) {}
  // Whether the pair-wise products can read its value and write its gradient (unit columns).
  bool unit_columns() const {
    return unit_head_columns(e, value_strides) && (!var.requires_grad() || unit_head_columns(e, grad_strides));
  }
  // Takes the gradient buffer: call once the rule is sure to run (it may allocate).
  void take_grad() {
    if (var.requires_grad()) std::tie(grad, fresh) = var.tape().grad_for_update(var.id());
  }
  MatrixDesc<const T> value_matrix(index_t b, index_t h) const { return head_matrix(value, e, value_strides, b, h); }
  MatrixDesc<T> grad_matrix(index_t b, index_t h) const { return head_matrix(grad, e, grad_strides, b, h); }
};

// attention_probs' backward one (b, h) pair at a time, while the pair's dS is in cache:
// dS = P * (dP - rowsum(dP * P)) (also written to ds_all (B, H, Lq, Lk) when given, for the
// bias), dq (+)= scale dS k, dk (+)= scale dS^T q. p and dp (B, H, Lq, Lk) contiguous.
// Returns false, having done nothing, where the pairs cannot be taken apart: operands or
// gradients without unit columns, or q's and k's gradients in memory they share as two nodes.
template <class T>
bool attention_probs_backward_pairs(const Var<T, 4>& q, const Var<T, 4>& k, const T* p, const T* dp, T* ds_all, T scale) {
  PairOperand<T> qo(q), ko(k);
  if (!qo.unit_columns() || !ko.unit_columns() || head_grads_meet(q, k)) return false;
  qo.take_grad();
  ko.take_grad();  // q and k one node: k gets the buffer q's products write, not fresh
  const index_t B = qo.e[0], H = qo.e[1], Lq = qo.e[2], dh = qo.e[3], Lk = ko.e[2];
  run_chunks(B * H, attention_pair_grain(B * H, 2 * Lq * Lk * dh), [&](index_t i0, index_t i1, int) {
    std::vector<T> scratch(ds_all ? 0 : static_cast<std::size_t>(Lq * Lk));
    for (index_t i = i0; i < i1; ++i) {
      const index_t b = i / H, h = i % H;
      const T* pi = p + i * Lq * Lk;
      const T* gi = dp + i * Lq * Lk;
      T* si = ds_all ? ds_all + i * Lq * Lk : scratch.data();
      for (index_t r = 0; r < Lq; ++r) {
        const T dot = row_dot(pi + r * Lk, gi + r * Lk, Lk);
        for (index_t j = 0; j < Lk; ++j) si[r * Lk + j] = pi[r * Lk + j] * (gi[r * Lk + j] - dot);
      }
      const MatrixDesc<const T> dsm{si, Lq, Lk, Lk, 1};
      if (qo.grad) gemm_serial<T>(qo.grad_matrix(b, h), dsm, ko.value_matrix(b, h), scale, !qo.fresh);
      if (ko.grad) gemm_serial<T>(ko.grad_matrix(b, h), dsm.transposed(), qo.value_matrix(b, h), scale, !ko.fresh);
    }
  });
  return true;
}
}  // namespace detail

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
  const Var<T, 4> bvar = bias ? contiguous(*bias) : Var<T, 4>();
  const T* bias_data = bias ? bvar.value().data() : static_cast<const T*>(nullptr);
  const std::uint8_t* mask_data = key_padding_mask ? key_padding_mask->data() : nullptr;
  const auto qv = q.value(), kv = k.value();
  if (detail::unit_head_columns(eq, qv.strides()) && detail::unit_head_columns(ek, kv.strides())) {
    kernels::attention_probs_into(pv.data(), qv.data(), eq, qv.strides(), kv.data(), ek, kv.strides(), bias_data, G,
                                  mask_data, scale);
  } else {
    pv = matmul(qv, transpose(kv));
    kernels::attention_softmax_rows(pv.data(), bias_data, G, mask_data, scale, B, H, Lq, Lk);
  }
  const bool has_bias = bias != nullptr;
  p.tape().set_backward(p.id(), [q, k, bvar, has_bias, p, scale, B, H, Lq, Lk, G, per_group] {
    // dS = P * (dP - rowsum(dP * P)), then dq = scale dS k, dk = scale dS^T q, dbias = sum_B dS.
    const auto pvv = p.value();
    const auto dp = p.grad();
    const bool bias_grad = has_bias && bvar.requires_grad();
    if (!bias_grad && !q.requires_grad() && !k.requires_grad()) return;
    Tensor<T, dynamic_shape<4>> ds;  // (B, H, Lq, Lk): whole only where the bias needs it
    if (bias_grad) ds = Tensor<T, dynamic_shape<4>>({B, H, Lq, Lk}, uninitialized);  // every element written below
    if (detail::attention_probs_backward_pairs(q, k, pvv.data(), dp.data(), bias_grad ? ds.data() : nullptr, scale)) {
      if (bias_grad) detail::add_attention_bias_grad(bvar, ds, G, per_group);
      return;
    }
    // The pairs could not be taken apart: dS whole, then the batched products.
    if (!bias_grad) ds = Tensor<T, dynamic_shape<4>>({B, H, Lq, Lk}, uninitialized);
    kernels::softmax_rows_backward(pvv.data(), dp.data(), ds.data(), B * H * Lq, Lk);
    if (bias_grad) detail::add_attention_bias_grad(bvar, ds, G, per_group);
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

namespace detail {
// attention_values_merged's backward one (b, h) pair at a time, the pair's gradient g (B, H,
// Lq, dv) read once for both products: dp (+)= g v^T, dv (+)= p^T g. Returns false, having
// done nothing, where the pairs cannot be taken apart (as attention_probs_backward_pairs).
template <class T>
bool attention_values_backward_pairs(const Var<T, 4>& p, const Var<T, 4>& v, const TensorView<T, dynamic_shape<4>>& g) {
  PairOperand<T> po(p), vo(v);
  const auto eg = g.extents(), sg = g.strides();
  if (!po.unit_columns() || !vo.unit_columns() || !unit_head_columns(eg, sg) || head_grads_meet(p, v) || p.id() == v.id())
    return false;
  po.take_grad();
  vo.take_grad();
  const index_t B = po.e[0], H = po.e[1], Lq = po.e[2], Lk = po.e[3], dv = vo.e[3];
  const T* gd = g.data();
  run_chunks(B * H, attention_pair_grain(B * H, 2 * Lq * Lk * dv), [&](index_t i0, index_t i1, int) {
    for (index_t i = i0; i < i1; ++i) {
      const index_t b = i / H, h = i % H;
      const auto gm = head_matrix(gd, eg, sg, b, h);  // (Lq, dv)
      if (po.grad) gemm_serial<T>(po.grad_matrix(b, h), gm, vo.value_matrix(b, h).transposed(), T(1), !po.fresh);
      if (vo.grad) gemm_serial<T>(vo.grad_matrix(b, h), po.value_matrix(b, h).transposed(), gm, T(1), !vo.fresh);
    }
  });
  return true;
}
}  // namespace detail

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
    if (detail::attention_values_backward_pairs(p, v, g)) return;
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
