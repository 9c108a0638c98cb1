// SPDX-License-Identifier: MIT
#pragma once
// The tokenizer's encoder: motion of one rig to per-joint states at the token rate.
//
//   x (B, T, J, 13) normalized features -> linear + the rig's skeleton encoding (B, J, d)
//   -> temporal downsampling per joint (stride-2 convolutions, GELU between) -> + time
//   embedding -> L graph blocks (graph bias of the rig, its padding mask) -> (B, T', J, d)
//
// Parameters: skeleton, input, down.<i>, blocks.<i>.graph_bias, blocks.<i> (under the
// tokenizer's "encoder").

#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/tokenizer/graph_block.hpp>
#include <samor/tokenizer/skeleton_encoding.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/tokenizer/time_embedding.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/nn/layers.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// Stride-2 convolutions that take T frames to T / downsample (4: two, 2: one, 1: none).
inline index_t temporal_convolutions(index_t downsample) { return downsample == 4 ? 2 : downsample == 2 ? 1 : 0; }

/// The temporal convolutions `convs` (Conv1d down, ConvTranspose1d up; GELU between) over each
/// joint's frames: h (B, T, J, d) -> (B, T', J, d). None: h itself.
template <class T, class Conv>
Var<T, 4> convolve_each_joint(Tape<T>& tape, const Var<T, 4>& h, std::vector<Conv>& convs) {
  if (convs.empty()) return h;
  const auto e = h.extents();
  const index_t B = e[0], J = e[2], d = e[3];
  auto t = reshape(permute(h, extents_t<4>{0, 2, 1, 3}), extents_t<3>{B * J, e[1], d});  // (B J, T, d)
  for (std::size_t i = 0; i < convs.size(); ++i) {
    t = convs[i](tape, t);
    if (i + 1 < convs.size()) t = gelu(t);
  }
  const index_t steps = t.extents()[1];
  return contiguous(permute(reshape(t, extents_t<4>{B, J, steps, d}), extents_t<4>{0, 2, 1, 3}));
}

template <class T>
struct TokenizerEncoder {
  SkeletonEncoding<T> skeleton;  // the source rig's joints (anchors, names)
  nn::Linear<T> input;           // 13 -> d
  std::vector<nn::Conv1d<T>> down;
  std::vector<GraphBias<T>> bias;
  std::vector<GraphBlock<T>> blocks;

  TokenizerEncoder(Rng& rng, const TokenizerConfig& c)
      : skeleton(rng, c.d_model, c.anchor_frequencies, c.name_buckets, c.use_names, anchor_pose_named(c.anchor_pose)),
        input(rng, feature_dim, c.d_model) {
    for (index_t i = 0; i < temporal_convolutions(c.downsample); ++i) down.emplace_back(rng, c.d_model, c.d_model, 4, 2, 1);
    for (index_t i = 0; i < c.encoder_blocks; ++i) {
      blocks.emplace_back(rng, c.d_model, c.heads, c.ff_mult);
      bias.emplace_back(c.heads);
    }
  }

  /// x (B, T, J, 13) of the skeletons `src` (dropped[b]: skeleton b's names hidden) ->
  /// (B, T', J, d). mask: the padding mask (B T', J) of the result's joints.
  Var<T, 4> operator()(Tape<T>& tape, const Var<T, 4>& x, const SkeletonInputs& src, const std::vector<bool>& dropped,
                       const Tensor<std::uint8_t, dynamic_shape<2>>& mask) {
    const index_t B = x.extents()[0], J = x.extents()[2], d = input.out_features();
    auto cond = skeleton(tape, src, dropped);                     // (B, J, d)
    auto h = convolve_each_joint(tape, input(tape, x) + unsqueeze(cond, 1), down);  // (B, T', J, d)
    const index_t Ts = h.extents()[1];
    h = h + tape.constant(reshape(time_embedding(Ts, d), extents_t<4>{1, Ts, 1, d}));
    const auto pair_index = pair_bias_index(src);
    for (std::size_t i = 0; i < blocks.size(); ++i) {
      const auto b = bias[i](tape, pair_index, B, J);
      h = blocks[i](tape, h, &b, &mask);
    }
    return h;
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    skeleton.for_each_parameter(join_name(prefix, "skeleton"), f);
    input.for_each_parameter(join_name(prefix, "input"), f);
    for (std::size_t i = 0; i < down.size(); ++i) down[i].for_each_parameter(join_name(prefix, "down." + std::to_string(i)), f);
    for (std::size_t i = 0; i < blocks.size(); ++i) {
      bias[i].for_each_parameter(join_name(prefix, "blocks." + std::to_string(i) + ".graph_bias"), f);
      blocks[i].for_each_parameter(join_name(prefix, "blocks." + std::to_string(i)), f);
    }
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct TokenizerEncoder<float>);

}  // namespace samor::model
