// SPDX-License-Identifier: MIT
// MultiHeadAttention and the pre-LayerNorm TransformerBlock.
//
// MultiHeadAttention keeps PyTorch's nn.MultiheadAttention layout: one packed input
// projection in_proj (3d, d) + bias (3d) whose rows are [q; k; v], and out_proj.
// Self-attention projects all three with one GEMM. An additive per-head bias
// (H, Lq, Lk), or grouped (G, H, Lq, Lk) (one per group of B / G batch items: a graph
// bias per skeleton, shared by its frames), and a key padding mask (B, Lk)
// (nonzero = padded) are optional.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>

#include <samor/autograd.hpp>
#include <samor/nn/layers.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/core/compiled.hpp>

namespace samor::nn {

/// An optional attention bias: nothing, (H, Lq, Lk) for every batch item, or grouped
/// (G, H, Lq, Lk) (see attention_probs). Converts implicitly from the pointers.
template <class T>
class AttentionBias {
 public:
  AttentionBias(std::nullptr_t = nullptr) {}
  AttentionBias(const Var<T, 3>* b) {
    if (b) set(unsqueeze(*b, 0));
  }
  AttentionBias(const Var<T, 4>* b) {
    if (b) set(*b);
  }
  /// The bias as (G, H, Lq, Lk), or null.
  const Var<T, 4>* get() const noexcept { return present_ ? &bias_ : nullptr; }

 private:
  void set(const Var<T, 4>& b) {
    bias_ = b;
    present_ = true;
  }
  Var<T, 4> bias_;
  bool present_ = false;
};

/// Options of MultiHeadAttention.
struct AttentionOptions {
  index_t d_model = 128;
  index_t heads = 4;
};

template <class T>
struct MultiHeadAttention {
  index_t d = 0, heads = 0;
  Parameter<T, 2> in_proj_weight;  // (3d, d): rows [q; k; v]
  Parameter<T, 1> in_proj_bias;    // (3d)
  Linear<T> out_proj;              // (d, d)

  MultiHeadAttention(Rng& rng, AttentionOptions o)
      : d(o.d_model), heads(o.heads), in_proj_weight({3 * o.d_model, o.d_model}), in_proj_bias({3 * o.d_model}),
        out_proj(rng, o.d_model, o.d_model) {
    if (o.heads < 1 || o.d_model % o.heads)
      throw shape_error("samor::nn::MultiHeadAttention: d_model " + std::to_string(o.d_model) +
                        " is not divisible by heads " + std::to_string(o.heads));
    // Xavier-uniform as PyTorch for in_proj, zero biases.
    const double bound = std::sqrt(6.0 / static_cast<double>(o.d_model + 3 * o.d_model));
    fill_uniform(in_proj_weight.value, rng, -bound, bound);
    in_proj_weight.zero_grad();
    out_proj.bias.value.fill(T(0));
  }

  /// Self-attention: x (B, L, d) -> (B, L, d).
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& x, const AttentionBias<T>& bias = {},
                       const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                       Var<T, 4>* probs = nullptr) {
    check_width(x, "input");
    auto w = tape.parameter(in_proj_weight);
    auto b = tape.parameter(in_proj_bias);
    auto qkv = linear(x, w, &b);  // (B, L, 3d)
    return attend(tape, heads_of(slice(qkv, 2, 0, d)), heads_of(slice(qkv, 2, d, 2 * d)),
                  heads_of(slice(qkv, 2, 2 * d, 3 * d)), bias, key_padding_mask, probs);
  }

  /// Cross-attention: query (B, Lq, d) attends to memory (B, Lk, d) -> (B, Lq, d).
  Var<T, 3> cross(Tape<T>& tape, const Var<T, 3>& query, const Var<T, 3>& memory, const AttentionBias<T>& bias = {},
                  const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                  Var<T, 4>* probs = nullptr) {
    check_width(query, "query");
    check_width(memory, "memory");
    auto w = tape.parameter(in_proj_weight);
    auto b = tape.parameter(in_proj_bias);
    auto wq = slice(w, 0, 0, d);
    auto bq = slice(b, 0, 0, d);
    auto wkv = slice(w, 0, d, 3 * d);
    auto bkv = slice(b, 0, d, 3 * d);
    auto q = linear(query, wq, &bq);     // (B, Lq, d)
    auto kv = linear(memory, wkv, &bkv);  // (B, Lk, 2d)
    return attend(tape, heads_of(q), heads_of(slice(kv, 2, 0, d)), heads_of(slice(kv, 2, d, 2 * d)), bias,
                  key_padding_mask, probs);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "in_proj_weight"), in_proj_weight);
    f(join_name(prefix, "in_proj_bias"), in_proj_bias);
    out_proj.for_each_parameter(join_name(prefix, "out_proj"), f);
  }

 private:
  void check_width(const Var<T, 3>& x, const char* what) const {
    if (x.extents()[2] != d)
      throw shape_error(std::string("samor::nn::MultiHeadAttention: ") + what + " " + shape_string(x.extents()) +
                        " must end in d_model = " + std::to_string(d));
  }
  // (B, L, d) -> (B, H, L, dh) as a strided view.
  Var<T, 4> heads_of(const Var<T, 3>& x) const {
    return permute(split_axis(x, 2, d / heads), extents_t<4>{0, 2, 1, 3});  // no copy
  }
  Var<T, 3> attend(Tape<T>& tape, const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, 4>& v,
                   const AttentionBias<T>& bias, const Tensor<std::uint8_t, dynamic_shape<2>>* mask,
                   Var<T, 4>* probs) {
    return out_proj(tape, attention_merged(q, k, v, bias.get(), mask, probs));  // (B, Lq, d): heads side by side
  }
};

/// Options of TransformerBlock.
struct BlockOptions {
  index_t d_model = 128;
  index_t heads = 4;
  index_t ff_mult = 4;
  double dropout = 0.0;
};

/// Pre-LayerNorm block: x + attn(ln1(x)), then + ff(ln2(x)) with ff = Linear, GELU, Linear.
template <class T>
struct TransformerBlock {
  LayerNorm<T> ln1, ln2;
  MultiHeadAttention<T> attn;
  Linear<T> ff1, ff2;
  Dropout<T> drop;

  TransformerBlock(Rng& rng, BlockOptions o)
      : ln1(o.d_model), ln2(o.d_model), attn(rng, {o.d_model, o.heads}), ff1(rng, o.d_model, o.ff_mult * o.d_model),
        ff2(rng, o.ff_mult * o.d_model, o.d_model), drop(static_cast<T>(o.dropout), rng.next()) {}

  /// x (B, L, d) -> (B, L, d); bias (H, L, L) or (G, H, L, L) and the key padding mask (B, L)
  /// go to attention.
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& x, const AttentionBias<T>& bias = {},
                       const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                       bool training = false) {
    auto h = x + drop(tape, attn(tape, ln1(tape, x), bias, key_padding_mask), training);
    auto f = ff2(tape, gelu(ff1(tape, ln2(tape, h))));
    return h + drop(tape, f, training);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    ln1.for_each_parameter(join_name(prefix, "ln1"), f);
    attn.for_each_parameter(join_name(prefix, "attn"), f);
    ln2.for_each_parameter(join_name(prefix, "ln2"), f);
    ff1.for_each_parameter(join_name(prefix, "ff1"), f);
    ff2.for_each_parameter(join_name(prefix, "ff2"), f);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class AttentionBias<float>);
SAMOR_EXTERN_TEMPLATE(struct MultiHeadAttention<float>);
SAMOR_EXTERN_TEMPLATE(struct TransformerBlock<float>);

}  // namespace samor::nn
