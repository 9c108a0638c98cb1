// SPDX-License-Identifier: MIT
#pragma once
// A batch of windows, joints padded to the batch's largest skeleton. Joint j of sample b is
// real when j < joint_counts[b]; padded joints carry zeros everywhere and are flagged in
// joint_mask with 1 (the key_padding_mask convention of autograd/nn_ops.hpp: nonzero =
// padded key, ignored by attention).
//
//   auto batch = samor::data::make_batch(train, windows, 64);
//   batch.features;    // (B, 64, Jmax, 13)
//   batch.joint_mask;  // (B, Jmax)

#include <algorithm>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/core/views.hpp>
#include <samor/data/clip.hpp>
#include <samor/data/windows.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/part_slots.hpp>

namespace samor::data {

/// Padded tensors of B windows of T frames.
struct Batch {
  Tensor<float, dynamic_shape<4>> features;          // (B, T, Jmax, 13); padded joints 0
  Tensor<std::uint8_t, dynamic_shape<2>> joint_mask;  // (B, Jmax): 1 = padded joint
  Tensor<std::uint8_t, dynamic_shape<3>> hops;        // (B, Jmax, Jmax): clip graph hops; padded entries 0
  Tensor<std::uint8_t, dynamic_shape<3>> edge_types;  // (B, Jmax, Jmax): EdgeType; padded entries 0
  Tensor<float, dynamic_shape<3>> part_labels;        // (B, Jmax, 8): soft part slots; padded rows 0
  Tensor<float, dynamic_shape<3>> rest;               // (B, Jmax, 3): normalized standing pose; padded rows 0
  Tensor<float, dynamic_shape<3>> first_pose;         // (B, Jmax, 3): normalized frame 0; padded rows 0
  Tensor<float, dynamic_shape<2>> depth;              // (B, Jmax): tree depth (root 0); padded 0
  std::vector<index_t> joint_counts;                  // B real joint counts
  std::vector<std::vector<NormalizedName>> names;     // B lists of joint names (real joints only)
  std::vector<std::string> captions;                  // B captions
  std::vector<std::string> characters;                // B character ids
  std::vector<Window> windows;                        // B windows the batch was made of

  index_t size() const noexcept { return features.extents()[0]; }
  index_t frames() const noexcept { return features.extents()[1]; }
  index_t max_joints() const noexcept { return features.extents()[2]; }
};

/// B skeletons padded to Jmax joints, without motion: joint j of skeleton b is real when
/// j < joint_counts[b]. What a model needs to know about the rigs of a batch (the sources) or
/// of the rigs it decodes onto (the targets).
struct SkeletonBatch {
  Tensor<float, dynamic_shape<3>> rest;               // (B, Jmax, 3) normalized standing pose (MotionClip::rest); padded 0
  Tensor<float, dynamic_shape<3>> first_pose;         // (B, Jmax, 3) normalized frame 0 (MotionClip::first_pose); padded 0
  Tensor<float, dynamic_shape<2>> depth;              // (B, Jmax) tree depth (root 0); padded 0
  Tensor<std::uint8_t, dynamic_shape<3>> hops;        // (B, Jmax, Jmax) hop distance clipped at 5; padded 0
  Tensor<std::uint8_t, dynamic_shape<3>> edge_types;  // (B, Jmax, Jmax) EdgeType; padded 0
  Tensor<std::uint8_t, dynamic_shape<2>> joint_mask;  // (B, Jmax) 1 = padded joint
  Tensor<float, dynamic_shape<3>> part_labels;        // (B, Jmax, 8) soft part slots; padded rows 0
  std::vector<index_t> joint_counts;                  // B
  std::vector<std::vector<NormalizedName>> names;     // B lists of joint_counts[b] names

  index_t size() const noexcept { return rest.extents()[0]; }
  index_t max_joints() const noexcept { return rest.extents()[1]; }
};

/// The skeletons of the given clips, one per batch item (repeats are fine). Throws
/// samor::error for an empty list or a null clip.
inline SkeletonBatch make_skeleton_batch(const std::vector<const MotionClip*>& clips) {
  if (clips.empty()) throw error("samor::data::make_skeleton_batch: no clips");
  const index_t B = static_cast<index_t>(clips.size());
  index_t Jmax = 0;
  for (const auto* c : clips) {
    if (!c) throw error("samor::data::make_skeleton_batch: null clip");
    Jmax = std::max(Jmax, c->joints());
  }
  constexpr index_t K = part_slot_count;
  SkeletonBatch s;
  s.rest = Tensor<float, dynamic_shape<3>>({B, Jmax, 3});
  s.first_pose = Tensor<float, dynamic_shape<3>>({B, Jmax, 3});
  s.depth = Tensor<float, dynamic_shape<2>>({B, Jmax});
  s.hops = Tensor<std::uint8_t, dynamic_shape<3>>({B, Jmax, Jmax});
  s.edge_types = Tensor<std::uint8_t, dynamic_shape<3>>({B, Jmax, Jmax});
  s.joint_mask = Tensor<std::uint8_t, dynamic_shape<2>>({B, Jmax}, std::uint8_t{1});
  s.part_labels = Tensor<float, dynamic_shape<3>>({B, Jmax, K});
  for (index_t i = 0; i < B; ++i) {
    const MotionClip& c = *clips[static_cast<std::size_t>(i)];
    const index_t J = c.joints();
    for (index_t j = 0; j < J; ++j) {
      s.joint_mask(i, j) = 0;
      for (index_t k = 0; k < J; ++k) {
        s.hops(i, j, k) = c.graph.hops(j, k);
        s.edge_types(i, j, k) = c.graph.edge_types(j, k);
      }
      for (index_t p = 0; p < K; ++p) s.part_labels(i, j, p) = c.slots.labels(j, p);
      for (int a = 0; a < 3; ++a) {
        s.rest(i, j, a) = c.rest(j, a);
        s.first_pose(i, j, a) = c.first_pose(j, a);
      }
      s.depth(i, j) = static_cast<float>(c.skeleton.depth(static_cast<int>(j)));
    }
    s.joint_counts.push_back(J);
    s.names.push_back(c.names);
  }
  return s;
}

/// Skeletons [begin, end) of a skeleton batch (joints padded as in `s`).
inline SkeletonBatch slice_skeletons(const SkeletonBatch& s, index_t begin, index_t end) {
  if (begin < 0 || end > s.size() || begin >= end)
    throw error("samor::data::slice_skeletons: [" + std::to_string(begin) + ", " + std::to_string(end) + ") of " +
                std::to_string(s.size()) + " skeletons");
  SkeletonBatch out;
  out.rest = slice(s.rest, 0, begin, end).eval();
  out.first_pose = slice(s.first_pose, 0, begin, end).eval();
  out.depth = slice(s.depth, 0, begin, end).eval();
  out.hops = slice(s.hops, 0, begin, end).eval();
  out.edge_types = slice(s.edge_types, 0, begin, end).eval();
  out.joint_mask = slice(s.joint_mask, 0, begin, end).eval();
  out.part_labels = slice(s.part_labels, 0, begin, end).eval();
  out.joint_counts.assign(s.joint_counts.begin() + begin, s.joint_counts.begin() + end);
  out.names.assign(s.names.begin() + begin, s.names.begin() + end);
  return out;
}

/// Builds the batch of `windows` (each T frames of clips[w.clip] from w.start). Throws
/// samor::error for an empty window list, a clip index out of range or a window that does
/// not fit its clip.
inline Batch make_batch(const std::vector<MotionClip>& clips, const std::vector<Window>& windows, index_t T) {
  if (windows.empty()) throw error("samor::data::make_batch: no windows");
  if (T < 1) throw error("samor::data::make_batch: T must be >= 1, got " + std::to_string(T));
  const index_t B = static_cast<index_t>(windows.size());
  index_t Jmax = 0;
  for (const auto& w : windows) {
    if (w.clip >= clips.size())
      throw error("samor::data::make_batch: window of clip " + std::to_string(w.clip) + " but there are " +
                  std::to_string(clips.size()) + " clips");
    const MotionClip& c = clips[w.clip];
    if (w.start < 0 || w.start + T > c.frames())
      throw error("samor::data::make_batch: window [" + std::to_string(w.start) + ", " + std::to_string(w.start + T) +
                  ") does not fit " + c.source + " (" + std::to_string(c.frames()) + " frames)");
    Jmax = std::max(Jmax, c.joints());
  }
  constexpr index_t D = feature_dim;
  Batch b;
  b.features = Tensor<float, dynamic_shape<4>>({B, T, Jmax, D});
  b.windows = windows;
  std::vector<const MotionClip*> rigs;
  for (index_t i = 0; i < B; ++i) {
    const Window& w = windows[static_cast<std::size_t>(i)];
    const MotionClip& c = clips[w.clip];
    const index_t J = c.joints();
    for (index_t t = 0; t < T; ++t) {
      const float* src = c.features.data() + (w.start + t) * J * D;  // (J, 13) of frame start + t
      float* dst = b.features.data() + ((i * T + t) * Jmax) * D;      // (Jmax, 13)
      std::copy(src, src + J * D, dst);
    }
    rigs.push_back(&c);
    b.captions.push_back(c.caption);
    b.characters.push_back(c.character);
  }
  SkeletonBatch s = make_skeleton_batch(rigs);
  b.joint_mask = std::move(s.joint_mask);
  b.hops = std::move(s.hops);
  b.edge_types = std::move(s.edge_types);
  b.part_labels = std::move(s.part_labels);
  b.rest = std::move(s.rest);
  b.first_pose = std::move(s.first_pose);
  b.depth = std::move(s.depth);
  b.joint_counts = std::move(s.joint_counts);
  b.names = std::move(s.names);
  return b;
}

/// The batch of items `items` of `b` (in that order, repeats allowed), padded to the largest
/// of their rigs instead of b's (data/padding_groups.hpp cuts a batch into such runs), or to
/// `joints` when given (at least that largest rig; more pads further). Throws samor::error for
/// an empty list, an item out of range or too few joints.
inline Batch select_items(const Batch& b, const std::vector<index_t>& items, index_t joints = 0) {
  if (items.empty()) throw error("samor::data::select_items: no items");
  const index_t B = b.size(), Tn = b.frames(), Jb = b.max_joints();
  index_t largest = 0;
  for (index_t i : items) {
    if (i < 0 || i >= B)
      throw error("samor::data::select_items: item " + std::to_string(i) + " of a batch of " + std::to_string(B));
    largest = std::max(largest, b.joint_counts[static_cast<std::size_t>(i)]);
  }
  if (joints != 0 && joints < largest)
    throw error("samor::data::select_items: " + std::to_string(joints) + " joints for a rig of " + std::to_string(largest));
  const index_t J = joints != 0 ? joints : largest;
  const index_t Jc = std::min(J, Jb);  // joints to copy: b holds no more
  constexpr index_t D = feature_dim, K = part_slot_count;
  const index_t n = static_cast<index_t>(items.size());
  Batch s;
  s.features = Tensor<float, dynamic_shape<4>>({n, Tn, J, D});
  s.joint_mask = Tensor<std::uint8_t, dynamic_shape<2>>({n, J}, std::uint8_t{1});
  s.hops = Tensor<std::uint8_t, dynamic_shape<3>>({n, J, J});
  s.edge_types = Tensor<std::uint8_t, dynamic_shape<3>>({n, J, J});
  s.part_labels = Tensor<float, dynamic_shape<3>>({n, J, K});
  s.rest = Tensor<float, dynamic_shape<3>>({n, J, 3});
  s.first_pose = Tensor<float, dynamic_shape<3>>({n, J, 3});
  s.depth = Tensor<float, dynamic_shape<2>>({n, J});
  for (index_t k = 0; k < n; ++k) {
    const index_t i = items[static_cast<std::size_t>(k)];
    const auto iu = static_cast<std::size_t>(i);
    for (index_t t = 0; t < Tn; ++t)  // rows of frame t: the first Jc of (Jb, 13); padded rows are zeros in both
      std::copy_n(b.features.data() + ((i * Tn + t) * Jb) * D, Jc * D, s.features.data() + ((k * Tn + t) * J) * D);
    for (index_t j = 0; j < Jc; ++j) {
      s.joint_mask(k, j) = b.joint_mask(i, j);
      for (index_t m = 0; m < Jc; ++m) {
        s.hops(k, j, m) = b.hops(i, j, m);
        s.edge_types(k, j, m) = b.edge_types(i, j, m);
      }
      for (index_t p = 0; p < K; ++p) s.part_labels(k, j, p) = b.part_labels(i, j, p);
      for (int a = 0; a < 3; ++a) {
        s.rest(k, j, a) = b.rest(i, j, a);
        s.first_pose(k, j, a) = b.first_pose(i, j, a);
      }
      s.depth(k, j) = b.depth(i, j);
    }
    s.joint_counts.push_back(b.joint_counts[iu]);
    if (iu < b.names.size()) s.names.push_back(b.names[iu]);
    if (iu < b.captions.size()) s.captions.push_back(b.captions[iu]);
    if (iu < b.characters.size()) s.characters.push_back(b.characters[iu]);
    if (iu < b.windows.size()) s.windows.push_back(b.windows[iu]);
  }
  return s;
}

}  // namespace samor::data
