// SPDX-License-Identifier: MIT
#pragma once
// One graph-transformer block over motion laid out (B, T, J, d), pre-LayerNorm residuals:
//   spatial:  multi-head self-attention over the J joints of each frame, with the graph
//             bias of the frame's skeleton and its padding mask;
//   temporal: multi-head self-attention over the T frames of each joint;
//   feed-forward: Linear, GELU, Linear (width ff_mult d).
// Padded joints never reach real ones: they are masked keys in the spatial step, and the
// temporal and feed-forward steps treat each joint by itself.

#include <string>

#include <samor/autograd.hpp>
#include <samor/nn/attention.hpp>
#include <samor/nn/layers.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

template <class T>
struct GraphBlock {
  index_t d = 0;
  nn::LayerNorm<T> ln_spatial, ln_temporal, ln_ff;
  nn::MultiHeadAttention<T> spatial, temporal;
  nn::Linear<T> ff1, ff2;

  GraphBlock(Rng& rng, index_t d_model, index_t heads, index_t ff_mult)
      : d(d_model), ln_spatial(d_model), ln_temporal(d_model), ln_ff(d_model), spatial(rng, {d_model, heads}),
        temporal(rng, {d_model, heads}), ff1(rng, d_model, ff_mult * d_model), ff2(rng, ff_mult * d_model, d_model) {}

  /// x (B, T, J, d) -> (B, T, J, d). graph_bias (B, H, J, J) or null; joint_mask (B * T, J)
  /// (1 = padded) or null.
  Var<T, 4> operator()(Tape<T>& tape, const Var<T, 4>& x, const Var<T, 4>* graph_bias,
                       const Tensor<std::uint8_t, dynamic_shape<2>>* joint_mask) {
    const auto e = x.extents();
    const index_t B = e[0], Tn = e[1], J = e[2];
    auto s = reshape(x, extents_t<3>{B * Tn, J, d});  // frames as attention batches
    s = s + spatial(tape, ln_spatial(tape, s), nn::AttentionBias<T>(graph_bias), joint_mask);
    // Joints as attention batches: (B, T, J, d) -> (B, J, T, d) -> (B J, T, d).
    auto t = reshape(permute(reshape(s, extents_t<4>{B, Tn, J, d}), extents_t<4>{0, 2, 1, 3}),
                     extents_t<3>{B * J, Tn, d});
    t = t + temporal(tape, ln_temporal(tape, t));
    t = t + ff2(tape, gelu(ff1(tape, ln_ff(tape, t))));
    return contiguous(permute(reshape(t, extents_t<4>{B, J, Tn, d}), extents_t<4>{0, 2, 1, 3}));
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    ln_spatial.for_each_parameter(nn::join_name(prefix, "ln_spatial"), f);
    spatial.for_each_parameter(nn::join_name(prefix, "spatial"), f);
    ln_temporal.for_each_parameter(nn::join_name(prefix, "ln_temporal"), f);
    temporal.for_each_parameter(nn::join_name(prefix, "temporal"), f);
    ln_ff.for_each_parameter(nn::join_name(prefix, "ln_ff"), f);
    ff1.for_each_parameter(nn::join_name(prefix, "ff1"), f);
    ff2.for_each_parameter(nn::join_name(prefix, "ff2"), f);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct GraphBlock<float>);

}  // namespace samor::model
