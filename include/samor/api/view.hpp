// SPDX-License-Identifier: MIT
#pragma once
// Clips on a motion viewer page (io/view_page.hpp): each brought into the canonical frame (Y up,
// extent 1, on the floor, facing where the rig faces), its joints coloured by part slot.
//
//   samor::write_view("walk.html", {samor::read_clip("walk.bvh"), tok.reconstruct(clip)});

#include <filesystem>
#include <string>
#include <vector>

#include <samor/api/clip.hpp>
#include <samor/core/error.hpp>
#include <samor/io/view_page.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/skeleton/rest_frame.hpp>

namespace samor {

/// The clip as the viewer draws it (canonical positions at the clip's own frame rate).
inline io::ViewClip view_clip(const Clip& clip, std::string name = {}) {
  if (clip.frames() < 1) throw error("samor::view_clip: " + clip.name() + " has no frames to show");
  const double fps = clip.fps() > 0 ? clip.fps() : 30.0;
  StandingPose standing;
  const CanonicalClip c = canonicalize_rig(clip.skeleton(), clip.motion(), fps, RigFacing::rig_left, &standing);
  io::ViewClip v;
  v.name = name.empty() ? clip.name() : std::move(name);
  v.positions = c.positions;
  v.parents.assign(clip.skeleton().parents.begin(), clip.skeleton().parents.end());
  v.joint_names = clip.skeleton().names;
  for (PartSlot s : part_slots(c, standing).hard) v.slots.push_back(static_cast<int>(s));
  v.fps = fps;
  return v;
}

/// Writes a viewer page of the clips (named by their sources unless `names` says otherwise).
inline void write_view(const std::filesystem::path& path, const std::vector<Clip>& clips, const io::ViewOptions& options = {},
                       const std::vector<std::string>& names = {}) {
  std::vector<io::ViewClip> v;
  for (std::size_t i = 0; i < clips.size(); ++i) v.push_back(view_clip(clips[i], i < names.size() ? names[i] : std::string()));
  io::write_view_page(path, v, options);
}

}  // namespace samor
