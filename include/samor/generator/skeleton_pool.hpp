// SPDX-License-Identifier: MIT
#pragma once
// The generator's view of a target rig: one pooled vector per skeleton, so that generated
// tokens fit the rig (a bird's front slots are wings, a snake has no legs). The mean over the
// real joints of a SkeletonEncoding (rest-pose anchor + joint names), plus a linear map of the
// rig's part-slot mass (the fraction of its joints in each of the 8 slots), layer-normalized.

#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/tokenizer/skeleton_encoding.hpp>
#include <samor/nn/layers.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

template <class T>
struct SkeletonPool {
  SkeletonEncoding<T> joints;
  nn::Linear<T> slots;  // (8 -> d)
  nn::LayerNorm<T> ln;

  SkeletonPool(Rng& rng, index_t d, index_t name_buckets, AnchorPose anchor_pose = AnchorPose::standing)
      : joints(rng, d, 6, name_buckets, true, anchor_pose), slots(rng, part_slot_count, d), ln(d) {}

  /// B skeletons -> (B, d).
  Var<T, 2> operator()(Tape<T>& tape, const SkeletonInputs& s) {
    const index_t B = s.size(), J = s.max_joints();
    const std::vector<bool> none(static_cast<std::size_t>(B));
    auto per_joint = joints(tape, s, none);  // (B, J, d)
    Tensor<T, dynamic_shape<3>> w({B, J, 1});
    Tensor<T, dynamic_shape<2>> mass({B, part_slot_count});
    for (index_t b = 0; b < B; ++b) {
      const index_t n = s.joint_counts[static_cast<std::size_t>(b)];
      for (index_t j = 0; j < n; ++j) {
        w(b, j, 0) = T(1) / static_cast<T>(n);
        for (index_t k = 0; k < part_slot_count; ++k) mass(b, k) += static_cast<T>(s.part_labels(b, j, k)) / static_cast<T>(n);
      }
    }
    auto pooled = sum(per_joint * tape.constant(w), 1);  // (B, d)
    return ln(tape, pooled + slots(tape, tape.constant(mass)));
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    joints.for_each_parameter(nn::join_name(prefix, "joints"), f);
    slots.for_each_parameter(nn::join_name(prefix, "slots"), f);
    ln.for_each_parameter(nn::join_name(prefix, "ln"), f);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct SkeletonPool<float>);

}  // namespace samor::model
