// SPDX-License-Identifier: MIT
#pragma once
// Clip and Rig: motion and skeletons as a user holds them. A Clip is a BVH file's skeleton
// and motion as read (file units, file frame rate), with where it came from and a caption; the
// model-side view (canonical frame, (T, J, 13) features, part slots, graph) is made from it on
// demand at a model's frame rate and kept. A Rig is a skeleton that receives motion: a file's
// skeleton with its frames (they fix its up axis and scale), or a skeleton alone in its rest
// pose.
//
//   auto dog = samor::read_clip("dog.bvh");                 // strict; {.lenient = true} to opt in
//   auto human = samor::read_rig("human.bvh");
//   samor::write_bvh("dog_again.bvh", dog);                 // atomic: the old file or the new one

#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/data/clip.hpp>
#include <samor/data/loader.hpp>
#include <samor/io/atomic_file.hpp>
#include <samor/io/bvh.hpp>
#include <samor/io/render.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

/// How BVH files are read: strict by default (a file that disagrees with itself is refused
/// with FILE:LINE), or lenient (what can be read is read; each oddity becomes a warning).
/// Every samor command and the training loader read through this one policy.
struct ReadOptions {
  bool lenient = false;
  std::function<void(const std::string&)> on_warning;  // each warning as it is found (default: kept in Clip::warnings only)

  io::BvhOptions bvh() const {
    io::BvhOptions o;
    o.strict = !lenient;
    return o;
  }
};

/// A motion clip as read: skeleton and motion in file units, immutable once made. Copies share
/// the data (a Clip is cheap to pass by value or to make a Rig of).
class Clip {
 public:
  Clip() : d_(std::make_shared<Data>()) {}
  Clip(Skeleton skeleton, Motion motion, std::string source = {}, std::string caption = {}, std::vector<std::string> warnings = {})
      : d_(std::make_shared<Data>()) {
    skeleton.validate();
    if (motion.data.extents()[1] != skeleton.channel_count())
      throw shape_error("samor::Clip: motion has " + std::to_string(motion.data.extents()[1]) + " channels, the skeleton " +
                        std::to_string(skeleton.channel_count()));
    if (!(motion.frame_time > 0)) throw error("samor::Clip: frame time must be > 0");
    d_->skeleton = std::move(skeleton);
    d_->motion = std::move(motion);
    d_->source = std::move(source);
    d_->caption = std::move(caption);
    d_->warnings = std::move(warnings);
  }

  const Skeleton& skeleton() const noexcept { return d_->skeleton; }
  const Motion& motion() const noexcept { return d_->motion; }
  const std::string& source() const noexcept { return d_->source; }
  const std::string& caption() const noexcept { return d_->caption; }
  const std::vector<std::string>& warnings() const noexcept { return d_->warnings; }
  index_t frames() const noexcept { return d_->motion.frames(); }
  index_t joints() const noexcept { return d_->skeleton.joint_count(); }
  double fps() const noexcept { return d_->motion.fps(); }
  double seconds() const noexcept { return static_cast<double>(frames()) * d_->motion.frame_time; }

  /// World positions (T, J, 3) of the joints, file units.
  Tensor<double, dynamic_shape<3>> positions() const { return forward_kinematics(d_->skeleton, d_->motion).positions; }

  /// The clip as a model reads it at `fps` (canonical frame, (T, J, 13) features, part slots,
  /// graph, names): made once per frame rate and shared by copies of this Clip.
  const data::MotionClip& at(double fps) const {
    std::lock_guard lock(d_->mutex);
    for (const auto& [rate, clip] : d_->views)
      if (rate == fps) return *clip;
    if (frames() < 1) throw error("samor::Clip: " + name() + " has no frames");
    d_->views.emplace_back(fps, std::make_unique<data::MotionClip>(data::make_clip(d_->skeleton, d_->motion, d_->source, d_->caption, fps)));
    return *d_->views.back().second;
  }

  /// The source, or "a clip" when it has none (for messages).
  std::string name() const { return d_->source.empty() ? std::string("a clip") : d_->source; }

 private:
  struct Data {
    Skeleton skeleton;
    Motion motion;
    std::string source, caption;
    std::vector<std::string> warnings;
    std::mutex mutex;  // guards views
    std::vector<std::pair<double, std::unique_ptr<data::MotionClip>>> views;  // at(fps), per frame rate
  };
  std::shared_ptr<Data> d_;
};

/// Reads a BVH file as a Clip; the caption comes from the file name ("dog_trot.bvh" -> "dog
/// trot"). Throws samor::parse_error (FILE:LINE: what was expected) or samor::io_error.
inline Clip read_clip(const std::filesystem::path& path, const ReadOptions& options = {}) {
  io::BvhData d = io::read_bvh(path, options.bvh());
  if (options.on_warning)
    for (const auto& w : d.warnings) options.on_warning(w);
  return Clip(std::move(d.skeleton), std::move(d.motion), path.string(), data::caption_from_path(path.filename()), std::move(d.warnings));
}

/// A skeleton that receives motion (a decoding target). Made from a clip (its frames fix the
/// canonical frame: up axis, scale, floor) or from a skeleton alone (one frame, the rest pose).
class Rig {
 public:
  Rig() = default;
  Rig(Clip clip) : clip_(std::move(clip)) {}  // NOLINT: any clip is a rig
  explicit Rig(const Skeleton& skeleton, std::string source = {})
      : clip_(skeleton, rest_motion(skeleton), std::move(source)) {}

  const Clip& clip() const noexcept { return clip_; }
  const Skeleton& skeleton() const noexcept { return clip_.skeleton(); }
  index_t joints() const noexcept { return clip_.joints(); }
  const data::MotionClip& at(double fps) const { return clip_.at(fps); }

  /// One frame of the rest pose: no rotation, and position channels at their joint's OFFSET
  /// (they replace it), so that forward kinematics gives rest_positions(sk).
  static Motion rest_motion(const Skeleton& sk) {
    sk.validate();
    Motion m;
    m.frame_time = 1.0 / 30.0;
    m.data = Tensor<double, dynamic_shape<2>>({1, sk.channel_count()});
    const auto first = sk.channel_offsets();
    for (index_t j = 0; j < sk.joint_count(); ++j) {
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      for (std::size_t c = 0; c < ch.size(); ++c)
        if (!is_rotation(ch[c]))
          m.data(0, first[static_cast<std::size_t>(j)] + static_cast<index_t>(c)) =
              sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(channel_axis(ch[c]))];
    }
    return m;
  }

 private:
  Clip clip_;
};

/// Reads a BVH file as a rig (its skeleton and its frames).
inline Rig read_rig(const std::filesystem::path& path, const ReadOptions& options = {}) { return Rig(read_clip(path, options)); }

/// Writes a clip as BVH, atomically (the old file or the new one, never half of it), with the
/// root's OFFSET zeroed where its position channels set it (io::portable_skeleton: readers
/// that add OFFSET to position channels, such as three.js, play it as samor and Blender do).
inline void write_bvh(const std::filesystem::path& path, const Clip& clip, int precision = 9) {
  io::write_file_atomically(path, io::format_bvh(io::portable_skeleton(clip.skeleton()), clip.motion(), precision));
}

/// A PNG strip of evenly spaced frames of the clip.
inline io::Image render_strip(const Clip& clip, const io::RenderOptions& options = {}) {
  return io::render_strip(clip.skeleton(), forward_kinematics(clip.skeleton(), clip.motion()), options);
}

}  // namespace samor
