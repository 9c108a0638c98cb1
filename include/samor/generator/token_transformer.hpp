// SPDX-License-Identifier: MIT
#pragma once
// The transformer both generator stages share: a token sequence of S steps x K parts laid
// out time-major (position t K + k), each position's input embedding plus its time
// (sinusoid) and part (learned) embedding, after two condition tokens: the text vector and
// the target skeleton's pooled vector, each replaceable by a learned null vector (condition
// dropout in training; the unconditional pass of classifier-free guidance). Pre-LN
// transformer blocks with a key padding mask, then a layer norm and a head over the codes.
//
//   x (B, S K, d), text (B, E), skeleton (B, d) -> logits (B S K, codes)

#include <cstdint>
#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/tokenizer/time_embedding.hpp>
#include <samor/nn/attention.hpp>
#include <samor/nn/layers.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// Which conditions each batch item sees (true = replaced by the null vector).
struct ConditionDrop {
  std::vector<bool> text, skeleton;  // B each (empty: none dropped)
};

template <class T>
struct TokenTransformer {
  index_t d = 0, parts = 0;
  Parameter<T, 2> part_embed;               // (K, d)
  Parameter<T, 2> null_text, null_skeleton;  // (1, d)
  nn::Linear<T> text_in, skeleton_in;       // (E -> d), (d -> d)
  std::vector<nn::TransformerBlock<T>> blocks;
  nn::LayerNorm<T> out_ln;
  nn::Linear<T> head;  // (d -> codes)

  TokenTransformer(Rng& rng, index_t d_model, index_t heads, index_t ff_mult, index_t layers, index_t K, index_t text_width,
                   index_t codes, double dropout)
      : d(d_model), parts(K), part_embed({K, d_model}), null_text({1, d_model}), null_skeleton({1, d_model}),
        text_in(rng, text_width, d_model), skeleton_in(rng, d_model, d_model), out_ln(d_model), head(rng, d_model, codes) {
    fill_normal(part_embed.value, rng, 0.0, 0.5);
    fill_normal(null_text.value, rng, 0.0, 0.5);
    fill_normal(null_skeleton.value, rng, 0.0, 0.5);
    for (index_t i = 0; i < layers; ++i) blocks.emplace_back(rng, nn::BlockOptions{d_model, heads, ff_mult, dropout});
  }

  /// x: (B, S K, d) input embeddings; text (B, E); skeleton (B, d); pad (B, S K) nonzero =
  /// padded position (or null) -> logits (B S K, codes).
  Var<T, 2> operator()(Tape<T>& tape, const Var<T, 3>& x, index_t steps, const Var<T, 2>& text, const Var<T, 2>& skeleton,
                       const ConditionDrop& drop, const Tensor<std::uint8_t, dynamic_shape<2>>* pad, bool training) {
    const index_t B = x.extents()[0], N = steps * parts;
    if (x.extents()[1] != N || x.extents()[2] != d)
      throw shape_error("samor::model::TokenTransformer: inputs " + shape_string(x.extents()) + " for " +
                        std::to_string(steps) + " steps of " + std::to_string(parts) + " parts, width " + std::to_string(d));
    auto cond_text = mix(tape, text_in(tape, text), null_text, drop.text, B);                   // (B, d)
    auto cond_skel = mix(tape, skeleton_in(tape, skeleton), null_skeleton, drop.skeleton, B);  // (B, d)
    // Position: time sinusoid (S, 1, d) + part embedding (1, K, d) -> (1, S K, d).
    auto time = tape.constant(cast<T>(reshape(time_embedding(steps, d), extents_t<3>{steps, 1, d})));
    auto pos = reshape(time + reshape(tape.parameter(part_embed), extents_t<3>{1, parts, d}), extents_t<3>{1, N, d});
    auto h = concat(std::vector<Var<T, 3>>{unsqueeze(cond_text, 1), unsqueeze(cond_skel, 1), x + pos}, 1);  // (B, 2 + N, d)
    Tensor<std::uint8_t, dynamic_shape<2>> mask({B, N + 2});
    if (pad)
      for (index_t b = 0; b < B; ++b) std::copy_n(pad->data() + b * N, N, mask.data() + b * (N + 2) + 2);
    for (auto& blk : blocks) h = blk(tape, h, {}, pad ? &mask : nullptr, training);
    auto out = head(tape, out_ln(tape, slice(h, 1, 2, N + 2)));  // (B, N, codes)
    return reshape(contiguous(out), extents_t<2>{B * N, out.extents()[2]});
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    f(join_name(prefix, "part_embedding"), part_embed);
    f(join_name(prefix, "null_text"), null_text);
    f(join_name(prefix, "null_skeleton"), null_skeleton);
    text_in.for_each_parameter(join_name(prefix, "text_in"), f);
    skeleton_in.for_each_parameter(join_name(prefix, "skeleton_in"), f);
    for (std::size_t i = 0; i < blocks.size(); ++i) blocks[i].for_each_parameter(join_name(prefix, "blocks." + std::to_string(i)), f);
    out_ln.for_each_parameter(join_name(prefix, "out_ln"), f);
    head.for_each_parameter(join_name(prefix, "head"), f);
  }

 private:
  // value (B, d) where drop[b] is false, the null vector where it is true.
  static Var<T, 2> mix(Tape<T>& tape, const Var<T, 2>& value, Parameter<T, 2>& null, const std::vector<bool>& drop, index_t B) {
    bool any = false;
    for (bool x : drop) any = any || x;
    if (!any) return value;
    Tensor<T, dynamic_shape<2>> keep({B, 1}), off({B, 1});
    for (index_t b = 0; b < B; ++b) {
      const bool dropped = static_cast<std::size_t>(b) < drop.size() && drop[static_cast<std::size_t>(b)];
      keep(b, 0) = dropped ? T(0) : T(1);
      off(b, 0) = dropped ? T(1) : T(0);
    }
    return value * tape.constant(keep) + tape.parameter(null) * tape.constant(off);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct TokenTransformer<float>);

}  // namespace samor::model
