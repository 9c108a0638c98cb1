// SPDX-License-Identifier: MIT
#pragma once
// A batch of code sequences for the generator: codes, lengths, captions, text vectors, rigs.

#include <string>
#include <vector>

#include <samor/core/tensor.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>

namespace samor::model {

/// A batch of code sequences for the generator.
struct GeneratorBatch {
  Tensor<index_t, dynamic_shape<4>> codes;  // (B, S, K, Q), padded steps hold code 0
  std::vector<index_t> lengths;             // B real step counts (>= 1)
  std::vector<std::string> captions;        // B
  Tensor<float, dynamic_shape<2>> text;     // (B, E) precomputed sentence vectors; empty for the built-in encoder
  SkeletonInputs skeletons;                 // B rigs
  index_t size() const noexcept { return codes.extents()[0]; }
  index_t steps() const noexcept { return codes.extents()[1]; }
};

}  // namespace samor::model
