// SPDX-License-Identifier: MIT
#pragma once
// Cross-attention pooling: K learned queries read the J joint states of each token step.
//
//   joints (B T', J, d), padding mask (B T', J) -> q + attention(q, LayerNorm(joints))
//   (B T', K, d), with q the K queries; optionally an attention bias (B, H, K, J) (the slot
//   prior) and the attention itself (B T', H, K, J) for the supervision and for inspection.
//
// Parameters: queries (K, d), ln, attn (under the tokenizer's "pool").

#include <cstdint>
#include <string>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/nn/attention.hpp>
#include <samor/nn/layers.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

template <class T>
struct PartPooling {
  Parameter<T, 2> queries;  // (K, d), N(0, 0.5)
  nn::LayerNorm<T> ln;
  nn::MultiHeadAttention<T> attn;

  /// The queries are drawn by init_queries (after every other layer of the tokenizer).
  PartPooling(Rng& rng, index_t d_model, index_t heads) : ln(d_model), attn(rng, {d_model, heads}) {}
  void init_queries(Rng& rng, index_t parts, index_t d_model) {
    queries = Parameter<T, 2>({parts, d_model});
    fill_normal(queries.value, rng, 0.0, 0.5);
  }

  /// joints (B T', J, d) -> part tokens (B T', K, d). prior (B, H, K, J) or null, mask
  /// (B T', J) (1 = padded) or null; probs, if given, receives the attention (B T', H, K, J).
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& joints, const Var<T, 4>* prior,
                       const Tensor<std::uint8_t, dynamic_shape<2>>* mask, Var<T, 4>* probs) {
    const index_t N = joints.extents()[0], K = queries.value.extents()[0], d = queries.value.extents()[1];
    auto q = tape.constant(Tensor<T, dynamic_shape<3>>({N, K, d})) + tape.parameter(queries);  // (B T', K, d)
    return q + attn.cross(tape, q, ln(tape, joints), prior, mask, probs);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "queries"), queries);
    ln.for_each_parameter(nn::join_name(prefix, "ln"), f);
    attn.for_each_parameter(nn::join_name(prefix, "attn"), f);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct PartPooling<float>);

}  // namespace samor::model
