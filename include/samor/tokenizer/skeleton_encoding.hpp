// SPDX-License-Identifier: MIT
#pragma once
// Skeleton conditioning: what the transformer knows about a rig besides its motion.
//  - SkeletonEncoding: per joint, the rest-pose anchor (position and tree depth ->
//    sinusoidal features -> linear) plus the joint-name embedding (with whole-skeleton name
//    dropout in training) -> (B, Jmax, d).
//  - GraphBias: per attention head, a learned logit bias indexed by (hop distance, edge
//    type) of every joint pair -> (B, H, Jmax, Jmax), one bias group per skeleton.

#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/tokenizer/anchor_pose.hpp>
#include <samor/tokenizer/name_embedding.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/nn/layers.hpp>
#include <samor/skeleton/graph.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// Width of the anchor features for `frequencies` sinusoid frequencies.
inline constexpr index_t anchor_width(index_t frequencies) { return 4 * (2 * frequencies + 1); }

/// Anchor features (B * Jmax, anchor_width(F)): for each of x, y, z (the normalized pose `pose`
/// names: s.rest or s.first_pose) and depth / 8, the value and sin / cos at frequencies pi 2^k,
/// k < F.
inline Tensor<float, dynamic_shape<2>> anchor_features(const SkeletonInputs& s, index_t frequencies,
                                                       AnchorPose pose = AnchorPose::standing) {
  const index_t B = s.size(), J = s.max_joints(), W = anchor_width(frequencies);
  const auto& p = pose == AnchorPose::standing ? s.rest : s.first_pose;  // (B, Jmax, 3)
  if (p.extents()[0] != B || p.extents()[1] != J)
    throw error("samor::model::anchor_features: the skeleton batch has no " +
                std::string(pose == AnchorPose::standing ? "standing pose" : "first pose"));
  Tensor<float, dynamic_shape<2>> out({B * J, W});
  for (index_t b = 0; b < B; ++b)
    for (index_t j = 0; j < J; ++j) {
      const double v[4] = {p(b, j, 0), p(b, j, 1), p(b, j, 2), s.depth(b, j) / 8.0};
      float* row = out.data() + (b * J + j) * W;
      index_t at = 0;
      for (double x : v) {
        row[at++] = static_cast<float>(x);
        for (index_t k = 0; k < frequencies; ++k) {
          const double f = std::numbers::pi * std::ldexp(1.0, static_cast<int>(k));
          row[at++] = static_cast<float>(std::sin(f * x));
          row[at++] = static_cast<float>(std::cos(f * x));
        }
      }
    }
  return out;
}

/// Per-joint skeleton embedding: anchor + names.
template <class T>
struct SkeletonEncoding {
  index_t d = 0, frequencies = 6;
  bool use_names = true;
  AnchorPose pose = AnchorPose::standing;  // which pose the anchor reads
  nn::Linear<T> anchor;
  NameEmbedding<T> names;

  SkeletonEncoding(Rng& rng, index_t d_model, index_t anchor_frequencies, index_t name_buckets, bool with_names,
                   AnchorPose anchor_pose = AnchorPose::standing)
      : d(d_model), frequencies(anchor_frequencies), use_names(with_names), pose(anchor_pose),
        anchor(rng, anchor_width(anchor_frequencies), d_model), names(rng, with_names ? name_buckets : 8, d_model) {}

  /// s: B skeletons; dropped[b]: skeleton b's names replaced by "unknown" -> (B, Jmax, d).
  Var<T, 3> operator()(Tape<T>& tape, const SkeletonInputs& s, const std::vector<bool>& dropped) {
    const index_t B = s.size(), J = s.max_joints();
    auto feats = tape.constant(cast<T>(anchor_features(s, frequencies, pose)));  // (B * J, W)
    auto e = anchor(tape, feats);                                  // (B * J, d)
    if (use_names) e = e + names(tape, s.names, J, dropped);
    return reshape(e, extents_t<3>{B, J, d});
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    anchor.for_each_parameter(nn::join_name(prefix, "anchor"), f);
    if (use_names) names.for_each_parameter(nn::join_name(prefix, "names"), f);
  }
};

/// (B * Jmax * Jmax) rows of the (hop, edge type) bias table for every joint pair.
inline Tensor<index_t, dynamic_shape<1>> pair_bias_index(const SkeletonInputs& s) {
  const index_t B = s.size(), J = s.max_joints();
  Tensor<index_t, dynamic_shape<1>> idx({B * J * J});
  for (index_t b = 0; b < B; ++b)
    for (index_t i = 0; i < J; ++i)
      for (index_t j = 0; j < J; ++j)
        idx((b * J + i) * J + j) =
            static_cast<index_t>(s.hops(b, i, j)) * edge_type_count + static_cast<index_t>(s.edge_types(b, i, j));
  return idx;
}

/// Learned per-head bias over (hop, edge type); zero at initialization.
template <class T>
struct GraphBias {
  static constexpr index_t table_rows = 6 * edge_type_count;  // hops 0..5 x edge types
  Parameter<T, 2> table;                                      // (36, H)

  explicit GraphBias(index_t heads) : table({table_rows, heads}) {}

  /// pair_index: pair_bias_index of B skeletons of Jmax joints -> (B, H, Jmax, Jmax).
  Var<T, 4> operator()(Tape<T>& tape, const Tensor<index_t, dynamic_shape<1>>& pair_index, index_t B, index_t J) {
    const index_t H = table.value.extents()[1];
    auto rows = index_select(tape.parameter(table), 0, pair_index);                    // (B J J, H)
    auto grid = reshape(rows, extents_t<4>{B, J, J, H});                               // (B, J, J, H)
    return contiguous(permute(grid, extents_t<4>{0, 3, 1, 2}));                        // (B, H, J, J)
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "table"), table);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct SkeletonEncoding<float>);
SAMOR_EXTERN_TEMPLATE(struct GraphBias<float>);

}  // namespace samor::model
