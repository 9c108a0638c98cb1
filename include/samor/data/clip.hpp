// SPDX-License-Identifier: MIT
#pragma once
// MotionClip: one training clip as the tokenizer sees it. A skeleton and its motion go
// through the canonical frame (skeleton/canonical.hpp: Y up, extent 1, floor, origin,
// facing +Z, resampled), the D = 13 feature codec (skeleton/features.hpp), the kinematic
// graph (skeleton/graph.hpp), the part-slot labels (skeleton/part_slots.hpp, from the rig's
// standing rest pose, else the first frame) and joint-name normalization (skeleton/names.hpp).
//
// The character id is a fingerprint of the skeleton alone: the tree, the joint names and
// the non-root rest offsets divided by the rest pose's largest extent and rounded to 1e-4. Every clip
// of one rig (and of a uniformly scaled copy of it) has the same id, so splits by character
// keep a rig's clips together.
//
//   auto bvh = samor::io::read_bvh("walk.bvh");
//   auto clip = samor::data::make_clip(bvh.skeleton, bvh.motion, "walk.bvh", "a person walks");
//   clip.features;  // (T, J, 13) at 20 fps

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/graph.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/names.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor::data {

/// One clip of the dataset, everything the tokenizer needs.
struct MotionClip {
  std::string source;     // where it came from: a path relative to the loaded directory, "zoo/..."
  std::string character;  // character id: character_id(skeleton), 16 hex digits
  std::string caption;    // text for the generator
  Skeleton skeleton;      // as read (file units)
  CanonicalFrame frame;   // how the file was brought into the canonical frame (fps included)
  Tensor<float, dynamic_shape<3>> features;  // (T, J, 13) normalized units, frame.fps frames per second
  PartSlots slots;                           // labels (J, 8) from the first frame's pose
  SkeletonGraph graph;                       // hops, edge_types (J, J)
  std::vector<NormalizedName> names;         // J normalized joint names
  Tensor<float, dynamic_shape<2>> rest;      // (J, 3) normalized standing pose of the rig (standing_anchor:
                                             // its rest pose, or its mean pose for a degenerate bind
                                             // pose): the pose anchor and the metrics' body height
  Tensor<float, dynamic_shape<2>> first_pose;  // (J, 3) canonical positions of frame 0: the pose anchor of
                                               // tokenizers trained before the standing one (anchor_pose
                                               // "first_frame")

  index_t frames() const noexcept { return features.extents()[0]; }
  index_t joints() const noexcept { return features.extents()[1]; }
};

namespace detail {

inline void fnv_bytes(std::uint64_t& h, const void* p, std::size_t n) noexcept {
  const auto* b = static_cast<const unsigned char*>(p);
  for (std::size_t i = 0; i < n; ++i) {
    h ^= b[i];
    h *= 0x100000001b3ULL;
  }
}
inline void fnv_i64(std::uint64_t& h, std::int64_t v) noexcept { fnv_bytes(h, &v, sizeof v); }

inline std::string hex64(std::uint64_t v) {
  static const char* digits = "0123456789abcdef";
  std::string s(16, '0');
  for (int i = 15; i >= 0; --i, v >>= 4) s[static_cast<std::size_t>(i)] = digits[v & 15];
  return s;
}

}  // namespace detail

/// The character id of a skeleton: a 64-bit FNV-1a fingerprint (16 hex digits) of the joint
/// count, the parents, the names and the offsets of non-root joints relative to the rest
/// pose's largest bounding-box extent, rounded to 1e-4. Root offsets (where the rig stands in
/// the file), channels and End Sites do not enter.
inline std::string character_id(const Skeleton& sk) {
  sk.validate();
  const auto rest = rest_positions(sk);  // (J, 3) file units
  const index_t J = sk.joint_count();
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  double longest = 0;
  for (index_t j = 0; j < J; ++j) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], rest(j, a));
      hi[a] = std::max(hi[a], rest(j, a));
    }
    longest = std::max(longest, norm(sk.offsets[static_cast<std::size_t>(j)]));
  }
  double extent = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
  if (!(extent > 0)) extent = longest > 0 ? longest : 1.0;
  std::uint64_t h = 0xcbf29ce484222325ULL;
  detail::fnv_i64(h, J);
  for (index_t j = 0; j < J; ++j) {
    const auto& name = sk.names[static_cast<std::size_t>(j)];
    detail::fnv_i64(h, sk.parents[static_cast<std::size_t>(j)]);
    detail::fnv_i64(h, static_cast<std::int64_t>(name.size()));
    detail::fnv_bytes(h, name.data(), name.size());
    if (sk.parents[static_cast<std::size_t>(j)] < 0) continue;  // where a root sits is no part of the rig
    for (int a = 0; a < 3; ++a) {
      const double v = sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)] / extent;
      std::int64_t q = std::isfinite(v) ? static_cast<std::int64_t>(std::llround(v * 1e4)) : 0;
      if (q == 0) q = 0;  // no negative zero
      detail::fnv_i64(h, q);
    }
  }
  return detail::hex64(h);
}

/// Builds a clip: canonicalizes the motion at `fps` (canonicalize_rig: the rig's own facing from
/// its left (rig_left), the standing pose's scale for a degenerate bind pose), encodes the (T, J, 13) features, the
/// graph, the part slots (part_slots(CanonicalClip): the standing rest pose or the mean pose)
/// and the normalized names; the rest anchor is that standing pose in the canonical frame
/// (standing_anchor), first_pose frame 0 of the canonical positions.
/// Throws samor::error for an invalid skeleton or a motion without frames.
inline MotionClip make_clip(const Skeleton& sk, const Motion& m, std::string source, std::string caption,
                            double fps = 20) {
  // The rig's own facing: the shared dog and LaFAN, whose roots are authored another way, face
  // where they walk, not their root's +Z (the dog's side). Since the root rotation became relative
  // to the standing root it halved the error on the chicken and the dog (docs/QUALITY.md); before,
  // it had made the dog worse. Rigs whose left is their root's +X (the zoo, most files) are unchanged.
  StandingPose standing;  // computed once, for the scale, the slots and the anchor
  const CanonicalClip c = canonicalize_rig(sk, m, fps, RigFacing::rig_left, &standing);
  const index_t J = sk.joint_count();
  MotionClip clip;
  clip.source = std::move(source);
  clip.caption = std::move(caption);
  clip.character = character_id(sk);
  clip.skeleton = sk;
  clip.frame = c.frame;
  clip.features = encode_features(c);  // (T, J, 13)
  clip.graph = build_graph(sk);
  // Part slots from the standing pose, with the up axis the canonical frame found from the whole clip.
  clip.slots = part_slots(c, standing);
  clip.names.reserve(static_cast<std::size_t>(J));
  for (const auto& n : sk.names) clip.names.push_back(normalize_joint_name(n));
  const auto anchor = standing_anchor(c, standing);  // (J, 3)
  clip.rest = Tensor<float, dynamic_shape<2>>({J, 3});
  clip.first_pose = Tensor<float, dynamic_shape<2>>({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) {
      clip.rest(j, a) = static_cast<float>(anchor(j, a));
      clip.first_pose(j, a) = static_cast<float>(c.positions(0, j, a));
    }
  return clip;
}

}  // namespace samor::data
