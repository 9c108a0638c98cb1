// SPDX-License-Identifier: MIT
#pragma once
// A description of motion that is the same size for every skeleton: what the independent
// evaluator of generated motion reads (motion_text_evaluator.hpp). Whatever the rig, each frame
// becomes descriptor_dim numbers from the clip codec's features (skeleton/features.hpp, canonical
// units: extent 1, Y up, facing +Z) and the rig's part slots:
//
//   root (11):            facing change per frame, root height, root velocity (3) in the facing
//                         frame, the root's 6D rotation (6)
//   per part slot (8 x 14): present (1 when some joint of the rig has weight in the slot),
//                         the slot's mean position (3) and velocity (3) relative to the root,
//                         weighted by the joints' slot labels, its mean contact (1), and the
//                         position (3) and velocity (3) of its tip: the joint of the slot farthest
//                         from the root in the standing pose (a hand, a wing tip, a tail's end)
//
// A slot the rig lacks is all zeros. Joint 0 (the root) enters only the root's numbers. The
// descriptor sees neither the tokenizer's codes nor its learned features, so a model that grades
// generated motion through it does not grade the generator by the generator's own yardstick.
//
//   auto d = samor::eval::motion_descriptor(clip.features, clip.slots.labels, clip.rest);  // (T, 123)

#include <cmath>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/part_slots.hpp>

namespace samor::eval {

inline constexpr index_t descriptor_root_dim = 11;
inline constexpr index_t descriptor_root_rotation = 5;  // first of the root's six 6D rotation channels
inline constexpr index_t descriptor_slot_dim = 14;
inline constexpr index_t descriptor_dim = descriptor_root_dim + part_slot_count * descriptor_slot_dim;  // 123

/// features (T, J, 13) in canonical units (a clip's `features`, or a tokenizer's decoded
/// features on that clip's rig), labels (J, 8) soft part-slot weights, rest (J, 3) the rig's
/// standing pose -> (T, descriptor_dim). Throws shape_error when the shapes disagree.
inline Tensor<float, dynamic_shape<2>> motion_descriptor(const Tensor<float, dynamic_shape<3>>& features,
                                                         const Tensor<float, dynamic_shape<2>>& labels,
                                                         const Tensor<float, dynamic_shape<2>>& rest) {
  const index_t T = features.extents()[0], J = features.extents()[1];
  if (features.extents()[2] != feature_dim) throw shape_error("samor::eval::motion_descriptor: features need 13 channels");
  if (labels.extents()[0] != J || labels.extents()[1] != part_slot_count)
    throw shape_error("samor::eval::motion_descriptor: labels " + shape_string(labels.extents()) + " for " + std::to_string(J) +
                      " joints (expected (J, 8))");
  if (rest.extents()[0] != J || rest.extents()[1] != 3)
    throw shape_error("samor::eval::motion_descriptor: rest pose " + shape_string(rest.extents()) + " for " + std::to_string(J) +
                      " joints (expected (J, 3))");
  // Per slot: the total label weight and the tip (the hard member farthest from the root at rest).
  std::vector<double> weight(part_slot_count, 0.0), tip_distance(part_slot_count, -1.0);
  std::vector<index_t> tip(part_slot_count, -1);
  for (index_t j = 1; j < J; ++j) {
    int best = 0;
    for (int s = 0; s < part_slot_count; ++s) {
      weight[static_cast<std::size_t>(s)] += labels(j, s);
      if (labels(j, s) > labels(j, best)) best = s;
    }
    if (!(labels(j, best) > 0)) continue;
    double d2 = 0;
    for (int a = 0; a < 3; ++a) d2 += (rest(j, a) - rest(0, a)) * (rest(j, a) - rest(0, a));
    if (d2 > tip_distance[static_cast<std::size_t>(best)]) {
      tip_distance[static_cast<std::size_t>(best)] = d2;
      tip[static_cast<std::size_t>(best)] = j;
    }
  }
  Tensor<float, dynamic_shape<2>> out({T, descriptor_dim});  // zeros
  for (index_t t = 0; t < T; ++t) {
    out(t, 0) = features(t, 0, 0);
    out(t, 1) = features(t, 0, 1);
    for (int a = 0; a < 3; ++a) out(t, 2 + a) = features(t, 0, 9 + a);
    for (int a = 0; a < 6; ++a) out(t, 5 + a) = features(t, 0, 3 + a);
    for (int s = 0; s < part_slot_count; ++s) {
      const double w = weight[static_cast<std::size_t>(s)];
      if (!(w > 0)) continue;
      const index_t o = descriptor_root_dim + s * descriptor_slot_dim;
      double acc[7] = {0, 0, 0, 0, 0, 0, 0};
      for (index_t j = 1; j < J; ++j) {
        const double l = labels(j, s);
        if (l == 0) continue;
        for (int a = 0; a < 3; ++a) {
          acc[a] += l * features(t, j, a);
          acc[3 + a] += l * features(t, j, 9 + a);
        }
        acc[6] += l * features(t, j, 12);
      }
      out(t, o) = 1;
      for (int i = 0; i < 7; ++i) out(t, o + 1 + i) = static_cast<float>(acc[i] / w);
      if (const index_t k = tip[static_cast<std::size_t>(s)]; k >= 0)
        for (int a = 0; a < 3; ++a) {
          out(t, o + 8 + a) = features(t, k, a);
          out(t, o + 11 + a) = features(t, k, 9 + a);
        }
    }
  }
  return out;
}

}  // namespace samor::eval
