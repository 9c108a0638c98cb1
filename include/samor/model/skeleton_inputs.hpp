// SPDX-License-Identifier: MIT
#pragma once
// What the tokenizer needs to know about a set of skeletons, padded to the largest: the
// rest-pose anchor, tree depth, graph hops and edge types, the padding mask, part-slot
// labels and normalized names. The encoder reads the source skeletons of a batch; the
// decoder reads target skeletons, which are the same for reconstruction and others for
// transfer.
//
//   auto src = samor::model::skeleton_inputs(batch);            // the batch's own rigs
//   auto dst = samor::model::skeleton_inputs({&dog, &dog});     // decode both samples on a dog

#include <algorithm>
#include <cstdint>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/data/batch.hpp>
#include <samor/data/clip.hpp>
#include <samor/skeleton/part_slots.hpp>

namespace samor::model {

/// B skeletons padded to Jmax joints; joint j of skeleton b is real when j < joint_counts[b].
struct SkeletonInputs {
  Tensor<float, dynamic_shape<3>> rest;               // (B, Jmax, 3) normalized rest pose; padded 0
  Tensor<float, dynamic_shape<2>> depth;              // (B, Jmax) tree depth; padded 0
  Tensor<std::uint8_t, dynamic_shape<3>> hops;        // (B, Jmax, Jmax) hop distance clipped at 5
  Tensor<std::uint8_t, dynamic_shape<3>> edge_types;  // (B, Jmax, Jmax) EdgeType
  Tensor<std::uint8_t, dynamic_shape<2>> joint_mask;  // (B, Jmax) 1 = padded joint
  Tensor<float, dynamic_shape<3>> part_labels;        // (B, Jmax, 8) soft part slots; padded 0
  std::vector<index_t> joint_counts;                  // B
  std::vector<std::vector<NormalizedName>> names;     // B lists of joint_counts[b] names

  index_t size() const noexcept { return rest.extents()[0]; }
  index_t max_joints() const noexcept { return rest.extents()[1]; }
};

/// The source skeletons of a batch.
inline SkeletonInputs skeleton_inputs(const data::Batch& b) {
  SkeletonInputs s;
  s.rest = b.rest;
  s.depth = b.depth;
  s.hops = b.hops;
  s.edge_types = b.edge_types;
  s.joint_mask = b.joint_mask;
  s.part_labels = b.part_labels;
  s.joint_counts = b.joint_counts;
  s.names = b.names;
  return s;
}

/// The skeletons of the given clips (one entry per batch item; repeats are fine).
inline SkeletonInputs skeleton_inputs(const std::vector<const data::MotionClip*>& clips) {
  if (clips.empty()) throw error("samor::model::skeleton_inputs: no clips");
  const index_t B = static_cast<index_t>(clips.size());
  index_t Jmax = 0;
  for (const auto* c : clips) {
    if (!c) throw error("samor::model::skeleton_inputs: null clip");
    Jmax = std::max(Jmax, c->joints());
  }
  constexpr index_t K = part_slot_count;
  SkeletonInputs s;
  s.rest = Tensor<float, dynamic_shape<3>>({B, Jmax, 3});
  s.depth = Tensor<float, dynamic_shape<2>>({B, Jmax});
  s.hops = Tensor<std::uint8_t, dynamic_shape<3>>({B, Jmax, Jmax});
  s.edge_types = Tensor<std::uint8_t, dynamic_shape<3>>({B, Jmax, Jmax});
  s.joint_mask = Tensor<std::uint8_t, dynamic_shape<2>>({B, Jmax}, std::uint8_t{1});
  s.part_labels = Tensor<float, dynamic_shape<3>>({B, Jmax, K});
  for (index_t i = 0; i < B; ++i) {
    const data::MotionClip& c = *clips[static_cast<std::size_t>(i)];
    const index_t J = c.joints();
    for (index_t j = 0; j < J; ++j) {
      s.joint_mask(i, j) = 0;
      for (index_t k = 0; k < J; ++k) {
        s.hops(i, j, k) = c.graph.hops(j, k);
        s.edge_types(i, j, k) = c.graph.edge_types(j, k);
      }
      for (index_t p = 0; p < K; ++p) s.part_labels(i, j, p) = c.slots.labels(j, p);
      for (int a = 0; a < 3; ++a) s.rest(i, j, a) = c.rest(j, a);
      s.depth(i, j) = static_cast<float>(c.skeleton.depth(static_cast<int>(j)));
    }
    s.joint_counts.push_back(J);
    s.names.push_back(c.names);
  }
  return s;
}

/// The (B * reps, Jmax) mask of each skeleton repeated `reps` times in a row (skeleton b
/// covers rows b * reps .. b * reps + reps - 1): the key padding mask of attention over the
/// joints of every frame, batch items laid out (B, T').
inline Tensor<std::uint8_t, dynamic_shape<2>> repeat_mask(const Tensor<std::uint8_t, dynamic_shape<2>>& mask,
                                                          index_t reps) {
  const index_t B = mask.extents()[0], J = mask.extents()[1];
  Tensor<std::uint8_t, dynamic_shape<2>> out({B * reps, J});
  for (index_t b = 0; b < B; ++b)
    for (index_t r = 0; r < reps; ++r) std::copy_n(mask.data() + b * J, J, out.data() + (b * reps + r) * J);
  return out;
}

}  // namespace samor::model
