// SPDX-License-Identifier: MIT
#pragma once
// The tokenizer's loss terms, apart from the model that computes its predictions
// (PartTokenizer::losses sums them with the configuration's weights):
//   - TokenizerLosses: the terms of one pass, for logging, and the total to back-propagate;
//   - joint_position_losses: root-relative joint positions and their per-frame velocities,
//     Smooth-L1 in normalized units (feature dims 0..2 of the non-root joints);
//   - the topology-agnostic attention supervision: slot labels of each rig as distributions
//     over its joints (pooling) or over the part tokens (inverse pooling), and the KL
//     divergence of an attention from them.
// The trajectory term (integrated heading and path) is trajectory_loss.hpp.

#include <algorithm>
#include <cmath>
#include <utility>

#include <samor/autograd.hpp>
#include <samor/data/stats.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/tokenizer/rvq.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/tokenizer/trajectory_loss.hpp>

namespace samor::model {

/// The loss terms of one forward pass (values for logging; `total` to back-propagate).
template <class T>
struct TokenizerLosses {
  Var<T, 0> total;
  Var<T, 4> prediction;  // (B, T, J, 13) normalized features decoded on the batch's own rigs
  double reconstruction = 0, position = 0, velocity = 0, trajectory = 0, commitment = 0, attention = 0, decoder_attention = 0;
  QuantizeStats quantizer;
};

/// Slot labels as attention targets: rows that are distributions, zero rows elsewhere.
template <class T>
struct SlotLabels {
  Tensor<T, dynamic_shape<4>> target;
  index_t rows = 0;  // the rows that are distributions
};
/// For the pooling, (B, 1, K, J): slot k's labels over the joints, for the slots each rig has
/// among the first min(K, 8).
template <class T>
SlotLabels<T> pooling_slot_labels(const SkeletonInputs& src, index_t K, index_t J) {
  const index_t B = src.size(), slots = std::min<index_t>(K, part_slot_count);
  SlotLabels<T> l{Tensor<T, dynamic_shape<4>>({B, 1, K, J}), 0};
  for (index_t b = 0; b < B; ++b)
    for (index_t k = 0; k < slots; ++k) {
      double total = 0;
      for (index_t j = 0; j < J; ++j) total += src.part_labels(b, j, k);
      if (total <= 1e-6) continue;  // the rig lacks this slot
      ++l.rows;
      for (index_t j = 0; j < J; ++j) l.target(b, 0, k, j) = static_cast<T>(src.part_labels(b, j, k) / total);
    }
  return l;
}
/// For the inverse pooling, (B, 1, J, K): each real joint's label over the first min(K, 8) tokens.
template <class T>
SlotLabels<T> unpooling_slot_labels(const SkeletonInputs& dst, index_t J, index_t K) {
  const index_t B = dst.size(), slots = std::min<index_t>(K, part_slot_count);
  SlotLabels<T> l{Tensor<T, dynamic_shape<4>>({B, 1, J, K}), 0};
  for (index_t b = 0; b < B; ++b)
    for (index_t j = 0; j < dst.joint_counts[static_cast<std::size_t>(b)]; ++j) {
      double total = 0;
      for (index_t k = 0; k < slots; ++k) total += dst.part_labels(b, j, k);
      if (total <= 1e-6) continue;
      ++l.rows;
      for (index_t k = 0; k < slots; ++k) l.target(b, 0, j, k) = static_cast<T>(dst.part_labels(b, j, k) / total);
    }
  return l;
}

/// The mean over label rows of KL(label || p) = cross-entropy - entropy of the label, with p
/// the attention (B T', H, A, C) averaged over heads and target (B, 1, A, C) the labels
/// (`targets` rows that are distributions, zero rows elsewhere). The entropy is a constant
/// (the gradient is the cross-entropy's), taken off so that the logged term reads 0 when
/// the attention matches the labels: a slot's label spread over 4 joints alone is
/// log 4 = 1.39 nats of cross-entropy that no attention can remove.
template <class T>
Var<T, 0> label_kl_divergence(Tape<T>& tape, const Var<T, 4>& probs, const Tensor<T, dynamic_shape<4>>& target,
                              double targets, index_t steps) {
  const auto e = target.extents();
  auto p = reshape(mean(probs, 1), extents_t<4>{e[0], steps, e[2], e[3]});  // (B, T', A, C)
  auto ce = sum(log(p + T(1e-6)) * tape.constant(target));
  double entropy = 0;
  for (index_t i = 0; i < target.size(); ++i) {
    const double t = static_cast<double>(target.data()[i]);
    if (t > 0) entropy -= t * std::log(t);
  }
  const double rows = std::max(targets, 1.0);
  return ce * (T(-1) / static_cast<T>(rows * static_cast<double>(steps))) - static_cast<T>(entropy / rows);
}

/// The position and velocity terms: root-relative joint positions of pred and x (B, T, J, 13)
/// normalized features, denormalized by `stats`, compared by Smooth-L1 (beta 0.02) over the
/// joints body (B, 1, J, 1) marks, each scaled by `fill` (what makes a mean over the marked
/// joints); the velocity term (frame-to-frame differences) weighted 4 times. T >= 2.
template <class T>
std::pair<Var<T, 0>, Var<T, 0>> joint_position_losses(Tape<T>& tape, const Var<T, 4>& pred, const Var<T, 4>& x,
                                                      const Tensor<T, dynamic_shape<4>>& body,
                                                      const data::FeatureStats& stats, T fill) {
  const index_t Tn = x.extents()[1];
  const auto scale = joint_position_scale(tape, stats);  // (std (3), mean (3)); plain names: clang 14 cannot capture bindings
  const Var<T, 1>& sdv = scale.first;
  const Var<T, 1>& muv = scale.second;
  auto mb = tape.constant(body);                          // (B, 1, J, 1)
  auto pp = (slice(pred, 3, 0, 3) * sdv + muv) * mb;      // (B, T, J, 3)
  auto tp = (slice(x, 3, 0, 3) * sdv + muv) * mb;
  auto pos = smooth_l1_loss(pp, tp, T(0.02)) * fill;
  auto vel = smooth_l1_loss(slice(pp, 1, 1, Tn) - slice(pp, 1, 0, Tn - 1), slice(tp, 1, 1, Tn) - slice(tp, 1, 0, Tn - 1),
                            T(0.02)) * (fill * T(4));
  return {pos, vel};
}

}  // namespace samor::model
