// SPDX-License-Identifier: MIT
#pragma once
// Which pose of a rig the skeleton encoding's anchor reads (SkeletonEncoding, SkeletonPool):
// the rig's standing pose (data::MotionClip::rest: its rest pose, or for a degenerate bind pose
// its clips' mean pose, in the canonical frame), the same for every clip of a rig, as DESIGN.md
// has it; or frame 0 of each clip (MotionClip::first_pose), what models trained before the
// standing anchor existed read, so that they keep decoding as they were trained.
//
//   cfg.anchor_pose = "first_frame";
//   const AnchorPose a = anchor_pose_named(cfg.anchor_pose);  // throws for another name

#include <string>

#include <samor/core/error.hpp>

namespace samor::model {

enum class AnchorPose { standing, first_frame };

/// Whether `name` names an anchor pose ("standing" or "first_frame"): what a configuration's
/// validate() checks.
inline bool is_anchor_pose_name(const std::string& name) { return name == "standing" || name == "first_frame"; }

/// "standing" or "first_frame"; throws samor::error naming the two for another name.
inline AnchorPose anchor_pose_named(const std::string& name) {
  if (!is_anchor_pose_name(name)) throw error("samor::model: unknown anchor pose '" + name + "' (expected standing or first_frame)");
  return name == "standing" ? AnchorPose::standing : AnchorPose::first_frame;
}

}  // namespace samor::model
