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

/// B skeletons padded to Jmax joints (data::SkeletonBatch).
using SkeletonInputs = data::SkeletonBatch;

/// The source skeletons of a batch.
inline SkeletonInputs skeleton_inputs(const data::Batch& b) {
  SkeletonInputs s;
  s.rest = b.rest;
  s.first_pose = b.first_pose;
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
  return data::make_skeleton_batch(clips);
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
