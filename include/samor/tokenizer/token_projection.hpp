// SPDX-License-Identifier: MIT
#pragma once
// The last step before the quantizer: LayerNorm then a linear map, token by token.
//   tokens (N, M, d) -> (N, M, d). Parameters: ln, proj (under the tokenizer's "prequant").

#include <string>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/nn/layers.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

template <class T>
struct TokenProjection {
  nn::LayerNorm<T> ln;
  nn::Linear<T> proj;

  TokenProjection(Rng& rng, index_t d_model) : ln(d_model), proj(rng, d_model, d_model) {}

  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& tokens) { return proj(tape, ln(tape, tokens)); }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    ln.for_each_parameter(nn::join_name(prefix, "ln"), f);
    proj.for_each_parameter(nn::join_name(prefix, "proj"), f);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct TokenProjection<float>);

}  // namespace samor::model
