// SPDX-License-Identifier: MIT
#pragma once
// The tokenizer's decoder: tokens to motion of any target rig.
//
//   the target's skeleton encoding (B, J, d) + time embedding -> queries (B T', J, d);
//   inverse pooling: queries cross-attend to the memory (B T', M, d) (the K part tokens plus
//   their part embedding, or a source's joint tokens), then a feed-forward step -> L graph
//   blocks on the target -> temporal upsampling (transposed convolutions) -> LayerNorm ->
//   head -> features (B, T, J, 13)
//
// Parameters: part_embedding (K, d), skeleton, unpool.{ln_q, ln_m, attn, ln_ff, ff1, ff2},
// blocks.<i>.graph_bias, blocks.<i>, up.<i>, out_ln, head (under the tokenizer's "decoder").

#include <cstdint>
#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/tokenizer/graph_block.hpp>
#include <samor/tokenizer/skeleton_encoding.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/tokenizer/time_embedding.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/tokenizer/tokenizer_encoder.hpp>
#include <samor/nn/attention.hpp>
#include <samor/nn/layers.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

template <class T>
struct TokenizerDecoder {
  Parameter<T, 2> part_embedding;  // (K, d), N(0, 0.5): which part a token is
  SkeletonEncoding<T> skeleton;    // the target rig's joints
  nn::LayerNorm<T> unpool_ln_q, unpool_ln_m;
  nn::MultiHeadAttention<T> unpool;
  nn::LayerNorm<T> unpool_ln_ff;
  nn::Linear<T> unpool_ff1, unpool_ff2;
  std::vector<GraphBias<T>> bias;
  std::vector<GraphBlock<T>> blocks;
  std::vector<nn::ConvTranspose1d<T>> up;
  nn::LayerNorm<T> out_ln;
  nn::Linear<T> head;  // d -> 13

  /// The part embedding is drawn by init_part_embedding (after every other layer of the tokenizer).
  TokenizerDecoder(Rng& rng, const TokenizerConfig& c)
      : skeleton(rng, c.d_model, c.anchor_frequencies, c.name_buckets, c.use_names, anchor_pose_named(c.anchor_pose)),
        unpool_ln_q(c.d_model), unpool_ln_m(c.d_model), unpool(rng, {c.d_model, c.heads}), unpool_ln_ff(c.d_model),
        unpool_ff1(rng, c.d_model, c.ff_mult * c.d_model), unpool_ff2(rng, c.ff_mult * c.d_model, c.d_model),
        out_ln(c.d_model), head(rng, c.d_model, feature_dim) {
    for (index_t i = 0; i < temporal_convolutions(c.downsample); ++i) up.emplace_back(rng, c.d_model, c.d_model, 4, 2, 1);
    for (index_t i = 0; i < c.decoder_blocks; ++i) {
      blocks.emplace_back(rng, c.d_model, c.heads, c.ff_mult);
      bias.emplace_back(c.heads);
    }
  }
  void init_part_embedding(Rng& rng, index_t parts, index_t d_model) {
    part_embedding = Parameter<T, 2>({parts, d_model});
    fill_normal(part_embedding.value, rng, 0.0, 0.5);
  }

  /// Part token values (B T', K, d) with their part embedding: the memory the joints read.
  Var<T, 3> part_memory(Tape<T>& tape, const Var<T, 3>& values) { return values + tape.parameter(part_embedding); }

  /// memory (B T', M, d) on the `dst` skeletons, `steps` = T' -> features (B, T' downsample,
  /// J, 13). prior (B, H, J, M) or null; memory_mask (B T', M) (1 = padded) or null;
  /// unpool_probs, if given, receives the inverse pooling's attention (B T', H, J, M).
  Var<T, 4> operator()(Tape<T>& tape, const Var<T, 3>& memory, const SkeletonInputs& dst, index_t steps,
                       const Var<T, 4>* prior, const Tensor<std::uint8_t, dynamic_shape<2>>* memory_mask,
                       Var<T, 4>* unpool_probs) {
    const index_t B = dst.size(), J = dst.max_joints(), d = head.in_features();
    const std::vector<bool> none(static_cast<std::size_t>(B));
    auto cond = skeleton(tape, dst, none);  // (B, J, d)
    auto qry = unsqueeze(cond, 1) + tape.constant(reshape(time_embedding(steps, d), extents_t<4>{1, steps, 1, d}));
    auto q3 = reshape(qry, extents_t<3>{B * steps, J, d});  // (B T', J, d)
    auto h3 = q3 + unpool.cross(tape, unpool_ln_q(tape, q3), unpool_ln_m(tape, memory), prior, memory_mask, unpool_probs);
    h3 = h3 + unpool_ff2(tape, gelu(unpool_ff1(tape, unpool_ln_ff(tape, h3))));
    auto h = reshape(h3, extents_t<4>{B, steps, J, d});
    const auto pair_index = pair_bias_index(dst);
    const auto mask = repeat_mask(dst.joint_mask, steps);
    for (std::size_t i = 0; i < blocks.size(); ++i) {
      const auto b = bias[i](tape, pair_index, B, J);
      h = blocks[i](tape, h, &b, &mask);
    }
    return head(tape, out_ln(tape, convolve_each_joint(tape, h, up)));  // (B, T, J, 13)
  }

  /// Every parameter but the part embedding, which the tokenizer registers ahead of the
  /// quantizer's projection (for_each_part_embedding): the order checkpoints hold them in.
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    skeleton.for_each_parameter(join_name(prefix, "skeleton"), f);
    unpool_ln_q.for_each_parameter(join_name(prefix, "unpool.ln_q"), f);
    unpool_ln_m.for_each_parameter(join_name(prefix, "unpool.ln_m"), f);
    unpool.for_each_parameter(join_name(prefix, "unpool.attn"), f);
    unpool_ln_ff.for_each_parameter(join_name(prefix, "unpool.ln_ff"), f);
    unpool_ff1.for_each_parameter(join_name(prefix, "unpool.ff1"), f);
    unpool_ff2.for_each_parameter(join_name(prefix, "unpool.ff2"), f);
    for (std::size_t i = 0; i < blocks.size(); ++i) {
      bias[i].for_each_parameter(join_name(prefix, "blocks." + std::to_string(i) + ".graph_bias"), f);
      blocks[i].for_each_parameter(join_name(prefix, "blocks." + std::to_string(i)), f);
    }
    for (std::size_t i = 0; i < up.size(); ++i) up[i].for_each_parameter(join_name(prefix, "up." + std::to_string(i)), f);
    out_ln.for_each_parameter(join_name(prefix, "out_ln"), f);
    head.for_each_parameter(join_name(prefix, "head"), f);
  }
  template <class F>
  void for_each_part_embedding(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "part_embedding"), part_embedding);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct TokenizerDecoder<float>);

}  // namespace samor::model
