// SPDX-License-Identifier: MIT
// The canonical frame of DESIGN.md: Y up (Z-up files detected and turned), scaled so
// the rest pose's largest bounding-box extent is 1 ("normalized units"; canonicalize_rig in
// rest_frame.hpp scales a degenerate bind pose by its stretched length instead), the lowest
// joint of the clip on the floor (y = 0), the root at the origin at frame 0, facing
// +Z at frame 0 (the facing is the root's global rotation applied to +Z, projected on
// the floor: no joint names needed), resampled to a common frame rate (slerp for
// rotations).
//
// The floor comes from the clip rather than from the offsets-only rest pose: BVH rest
// poses often keep the root at the origin while the motion's channels lift it to
// standing height, so the offsets alone do not say where the ground is.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/rotation.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

/// The feet cue per axis: the leaves lying at the axis' minimum (feet on the floor),
/// clustered so that the fingers of one hand count once, each cluster scoring how
/// straight its root-to-leaf vector points along the axis (legs hang nearly straight
/// below the root; arms reaching forward or toes sticking out do not, mostly).
template <class S>
std::array<double, 3> feet_scores(const Tensor<double, S>& pos, const Skeleton& sk) {
  const index_t J = pos.extents()[0];
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], pos(j, a));
      hi[a] = std::max(hi[a], pos(j, a));
    }
  const double big = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-12});
  std::array<double, 3> score{};
  for (int a = 0; a < 3; ++a) {
    std::vector<int> heads;     // first leaf of each cluster
    std::vector<double> align;  // best alignment in the cluster
    for (int l : sk.leaves()) {
      if (pos(l, a) > lo[a] + 0.05 * big) continue;
      double d[3], n2 = 0;
      for (int k = 0; k < 3; ++k) {
        d[k] = pos(l, k) - pos(0, k);
        n2 += d[k] * d[k];
      }
      if (n2 <= 0) continue;
      const double al = std::abs(d[a]) / std::sqrt(n2);
      std::size_t c = 0;
      for (; c < heads.size(); ++c) {
        double q = 0;
        for (int k = 0; k < 3; ++k) q += (pos(l, k) - pos(heads[c], k)) * (pos(l, k) - pos(heads[c], k));
        if (std::sqrt(q) < 0.1 * big) break;
      }
      if (c == heads.size()) {
        heads.push_back(l);
        align.push_back(al);
      } else {
        align[c] = std::max(align[c], al);
      }
    }
    for (double al : align)
      if (al > 0.85) score[static_cast<std::size_t>(a)] += al;
  }
  return score;
}

/// The largest of a pose's three axis-aligned extents: joint positions (J, 3).
template <class S>
double largest_extent(const Tensor<double, S>& pos) {
  const index_t J = pos.extents()[0];
  double big = 0;
  for (int a = 0; a < 3; ++a) {
    double lo = 1e300, hi = -1e300;
    for (index_t j = 0; j < J; ++j) {
      lo = std::min(lo, pos(j, a));
      hi = std::max(hi, pos(j, a));
    }
    big = std::max(big, hi - lo);
  }
  return big;
}

/// Which axis of these joint positions (J, 3) points up: 1 (Y) or 2 (Z).
///
/// Shape cues first: an elongated body (two thin axes: a snake, a pole) says nothing
/// and keeps BVH's Y; a planar one (one thin axis: a T-pose) has up among its two
/// wide axes. Between the remaining candidates, the feet cue decides
/// (see the code). Ties keep Y. For a whole clip prefer detect_clip_up_axis.
template <class S>
int detect_up_axis(const Tensor<double, S>& pos, const Skeleton& sk) {
  const index_t J = pos.extents()[0];
  double lo[3], hi[3];
  for (int a = 0; a < 3; ++a) {
    lo[a] = std::numeric_limits<double>::infinity();
    hi[a] = -lo[a];
  }
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], pos(j, a));
      hi[a] = std::max(hi[a], pos(j, a));
    }
  const double ext[3] = {hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]};
  const double big = std::max({ext[0], ext[1], ext[2]});
  if (big <= 0) return 1;
  const bool thin[3] = {ext[0] < 0.15 * big, ext[1] < 0.15 * big, ext[2] < 0.15 * big};
  const int thin_count = int(thin[0]) + int(thin[1]) + int(thin[2]);
  if (thin_count >= 2) return 1;  // a pole or a snake: nothing tells, keep BVH's convention
  std::vector<int> candidates;
  for (int a : {1, 2})
    if (!(thin_count == 1 && thin[a])) candidates.push_back(a);
  if (candidates.size() == 1) return candidates[0];
  const auto scores = feet_scores(pos, sk);
  int best = candidates[0];
  for (int a : candidates)
    if (scores[static_cast<std::size_t>(a)] > scores[static_cast<std::size_t>(best)] + 1e-9) best = a;
  return best;
}

/// Up axis of a clip, 1 (Y) or 2 (Z). With enough frames, the floor decides: the
/// lowest joint along the vertical stays at the same height (a supporting foot) while
/// along a horizontal axis it wanders as limbs swing and the body travels. A clear Y
/// verdict stands; a clear Z verdict stands unless frame 0's feet clearly say Y; an
/// ambiguous or too short clip is decided by the single-pose cues of frame 0.
inline int detect_clip_up_axis(const Pose& pose, const Skeleton& sk) {
  const index_t T = pose.positions.extents()[0], J = pose.positions.extents()[1];
  Tensor<double, dynamic_shape<2>> frame0({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) frame0(j, a) = pose.positions(0, j, a);
  if (T >= 10 && J > 1) {
    const double big = largest_extent(frame0);
    double spread[3] = {0, 0, 0};
    for (int a : {1, 2}) {
      double mean = 0, sq = 0;
      for (index_t t = 0; t < T; ++t) {
        double lo = 1e300;
        for (index_t j = 0; j < J; ++j) lo = std::min(lo, pose.positions(t, j, a));
        mean += lo;
        sq += lo * lo;
      }
      mean /= static_cast<double>(T);
      spread[a] = std::sqrt(std::max(0.0, sq / static_cast<double>(T) - mean * mean)) / std::max(big, 1e-12);
    }
    // BVH's convention is Y up: a Z verdict of the floor stands unless the feet cue of
    // frame 0 clearly says Y.
    if (spread[1] < 0.5 * spread[2]) return 1;
    if (spread[2] < 0.5 * spread[1]) {
      const auto f = feet_scores(frame0, sk);
      return f[1] > 1.5 * f[2] + 1e-9 ? 1 : 2;
    }
  }
  return detect_up_axis(frame0, sk);
}

/// The unrotated pose of frame t: every rotation channel zero, position channels as
/// in the file (they replace OFFSET; some files pose joints through them), (J, 3).
inline Tensor<double, dynamic_shape<2>> unrotated_pose(const Skeleton& sk, const Motion& m, index_t t = 0) {
  const index_t J = sk.joint_count(), C = sk.channel_count();
  if (m.frames() == 0) return rest_positions(sk);
  Motion one;
  one.frame_time = m.frame_time;
  one.data = Tensor<double, dynamic_shape<2>>({1, C});
  const auto first = sk.channel_offsets();
  for (index_t j = 0; j < J; ++j) {
    const auto& ch = sk.channels[static_cast<std::size_t>(j)];
    for (std::size_t c = 0; c < ch.size(); ++c) {
      const index_t k = first[static_cast<std::size_t>(j)] + static_cast<index_t>(c);
      one.data(0, k) = is_rotation(ch[c]) ? 0.0 : m.data(t, k);
    }
  }
  const Pose p = forward_kinematics(sk, one);
  Tensor<double, dynamic_shape<2>> out({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) out(j, a) = p.positions(0, j, a);
  return out;
}

/// Resamples a motion to `fps` (slerp of every joint's local rotation, linear
/// interpolation of position channels). Rotations are written back as Euler angles
/// in each joint's own channel order.
/// The slowest frame rate resampled (a frame time above 1 s is no motion capture), and the
/// most frames a resampled clip may have (about 14.5 hours at 20 fps): a small file must not
/// make the program allocate without bound.
inline constexpr double max_frame_time = 1.0;
inline constexpr index_t max_resampled_frames = index_t(1) << 20;

/// Frames of a motion of T frames at frame_time seconds resampled to fps; throws samor::error
/// (naming what and the limit) beyond max_frame_time or max_resampled_frames.
inline index_t resampled_frame_count(index_t T, double frame_time, double fps) {
  if (!(fps > 0) || !std::isfinite(fps)) throw error("samor::resample: fps must be a positive number");
  if (T == 0 || !(frame_time > 0)) throw error("samor::resample: the motion needs frames and a positive frame time");
  if (!(frame_time <= max_frame_time))
    throw error("samor::resample: a frame time of " + std::to_string(frame_time) + " s is more than " +
                std::to_string(max_frame_time) + " s (fewer than one frame per second)");
  const double frames = std::floor(static_cast<double>(T - 1) * frame_time * fps + 1e-9) + 1;
  if (!(frames <= static_cast<double>(max_resampled_frames)))
    throw error("samor::resample: " + std::to_string(T) + " frames of " + std::to_string(frame_time) + " s are " +
                std::to_string(static_cast<long long>(std::min(frames, 9e18))) + " frames at " + std::to_string(fps) +
                " fps, more than the limit of " + std::to_string(max_resampled_frames));
  return static_cast<index_t>(frames);
}

inline Motion resample(const Skeleton& sk, const Motion& m, double fps) {
  const index_t T = m.frames(), C = sk.channel_count(), J = sk.joint_count();
  const index_t T2 = resampled_frame_count(T, m.frame_time, fps);
  Motion out;
  out.frame_time = 1.0 / fps;
  out.data = Tensor<double, dynamic_shape<2>>({T2, C});
  const auto first = sk.channel_offsets();
  for (index_t t2 = 0; t2 < T2; ++t2) {
    const double src = std::min(static_cast<double>(T - 1), t2 * out.frame_time / m.frame_time);
    const index_t a = static_cast<index_t>(std::floor(src));
    const index_t b = std::min(a + 1, T - 1);
    const double w = src - static_cast<double>(a);
    const double* fa = m.data.data() + a * C;
    const double* fb = m.data.data() + b * C;
    double* fo = out.data.data() + t2 * C;
    for (index_t j = 0; j < J; ++j) {
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      const index_t c0 = first[static_cast<std::size_t>(j)];
      bool has_rot = false;
      for (std::size_t c = 0; c < ch.size(); ++c) {
        if (is_rotation(ch[c])) has_rot = true;
        else fo[c0 + static_cast<index_t>(c)] = (1 - w) * fa[c0 + static_cast<index_t>(c)] + w * fb[c0 + static_cast<index_t>(c)];
      }
      if (!has_rot) continue;
      Vec3 ta, tb;
      Mat3 ra, rb;
      local_transform(sk, j, fa, c0, ta, ra);
      local_transform(sk, j, fb, c0, tb, rb);
      write_rotation_channels(sk, j, quat_to_matrix(slerp(matrix_to_quat(ra), matrix_to_quat(rb), w)), fo, c0);
    }
  }
  return out;
}

/// How a clip was brought into the canonical frame (to undo it on export).
struct CanonicalFrame {
  int up_axis = 1;          // of the file: 1 = Y, 2 = Z
  double scale = 1.0;       // 1 / (largest rest-pose extent in file units)
  Vec3 origin{};            // normalized = (rotation() * file - origin) * scale
  double yaw = 0.0;         // radians turned about +Y so that frame 0 faces +Z
  double fps = 20.0;
  Vec3 root_left{1, 0, 0};  // the rig's left in its root joint's frame (turned axes; rig_left()):
                            // see facing_yaw
  // The root's rotation relative to its own facing when the rig stands (canonicalize_rig:
  // the standing pose; identity for a plain canonicalize and for rigs that stand in their
  // rest pose). The feature codec's root rotation is relative to it, so that a rig whose
  // root is authored turned (LAFAN's hips lie on their side) reads upright like the zoo.
  Mat3 root_standing = identity3();
  /// The turn from file axes to Y-up: identity, or -90 degrees about X for Z-up.
  Mat3 axis_turn() const { return up_axis == 2 ? Mat3{{{1, 0, 0}, {0, 0, 1}, {0, -1, 0}}} : identity3(); }
  /// Rotation from the (turned) file frame into the canonical frame: R_y(-yaw) * turn.
  Mat3 rotation() const { return axis_rotation(1, -yaw) * axis_turn(); }
};

/// Joint positions (T, J, 3) of a motion of `sk` placed by `frame` (normalized units, Y up,
/// the floor of the clip the frame was made from at y = 0): forward kinematics, then
/// (rotation() * p - origin) * scale. A transfer's result placed by its target rig's frame
/// stands where the target's clip stood.
inline Tensor<double, dynamic_shape<3>> positions_in_frame(const Skeleton& sk, const Motion& m, const CanonicalFrame& frame) {
  auto p = forward_kinematics(sk, m).positions;  // (T, J, 3) file units
  const Mat3 rot = frame.rotation();
  const index_t T = p.extents()[0], J = p.extents()[1];
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      const Vec3 q = rot * Vec3{p(t, j, 0), p(t, j, 1), p(t, j, 2)};
      for (int a = 0; a < 3; ++a) p(t, j, a) = (q[static_cast<std::size_t>(a)] - frame.origin[static_cast<std::size_t>(a)]) * frame.scale;
    }
  return p;
}

/// A clip in the canonical frame.
struct CanonicalClip {
  Skeleton skeleton;                            // as read (file units)
  Motion motion;                                // resampled (file units)
  CanonicalFrame frame;
  Tensor<double, dynamic_shape<3>> positions;   // (T, J, 3) normalized units
  std::vector<Mat3> global_rotations;           // T * J, canonical frame, acting on the turned offsets
  std::vector<Mat3> local_rotations;            // T * J, each joint relative to its parent (root: to the canonical frame)
};

/// The facing yaw (radians about +Y) of a root rotation R. For a rig authored facing +Z
/// (its left, root_left, is the root's +X: the default) the direction R * (0, 0, 1) projected
/// on the floor; for a rig whose root is authored another way (the shared dog's left is its
/// root's +Z, the chicken's +Y) the direction left x up of its left R * root_left, which a
/// pitch of the body (a dog sitting up) does not turn.
inline double facing_yaw(const Mat3& r, const Vec3& root_left = {1, 0, 0}) {
  const bool plain = root_left[0] == 1.0 && root_left[1] == 0.0 && root_left[2] == 0.0;
  const Vec3 l = r * root_left;
  const Vec3 f = plain ? r * Vec3{0, 0, 1} : Vec3{-l[2], 0, l[0]};  // l x (0, 1, 0)
  if (std::abs(f[0]) + std::abs(f[2]) < 1e-9) return 0.0;  // facing straight up or down
  return std::atan2(f[0], f[2]);
}

/// Brings a clip into the canonical frame at `fps` frames per second. Needs >= 1 frame.
/// root_left: the rig's left in its root joint's frame (turned axes; +X for rigs authored
/// facing +Z, the default; rig_left() in rest_frame.hpp finds it from the body).
inline CanonicalClip canonicalize(const Skeleton& sk, const Motion& m, double fps = 20.0,
                                  const Vec3& root_left = {1, 0, 0}) {
  sk.validate();
  if (m.frames() < 1) throw error("samor::canonicalize: the motion has no frames");
  CanonicalClip c;
  c.skeleton = sk;
  c.motion = std::abs(m.fps() - fps) < 1e-6 ? m : resample(sk, m, fps);
  c.frame.fps = fps;
  c.frame.root_left = root_left;
  const Pose pose = forward_kinematics(sk, c.motion);
  const index_t T = c.motion.frames(), J = sk.joint_count();
  c.frame.up_axis = detect_clip_up_axis(pose, sk);
  const Mat3 turn = c.frame.axis_turn();
  // Scale from the rest pose's bounding box: the unrotated pose of frame 0 (offsets, or
  // the position channels where the file has them).
  const auto rest = unrotated_pose(sk, c.motion, 0);
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  for (index_t j = 0; j < J; ++j) {
    const Vec3 p = turn * Vec3{rest(j, 0), rest(j, 1), rest(j, 2)};
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], p[static_cast<std::size_t>(a)]);
      hi[a] = std::max(hi[a], p[static_cast<std::size_t>(a)]);
    }
  }
  const double extent = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
  c.frame.scale = extent > 0 ? 1.0 / extent : 1.0;
  // Facing at frame 0, in the turned frame. Rotations are conjugated by the turn: the
  // canonical skeleton is the turned one (offsets turn * offset), so a file's rest pose
  // authored Z-up faces the turned +Z (-Y in the file, Blender's convention).
  const Mat3 root0 = turn * pose.rotation(0, 0, J) * transpose(turn);
  c.frame.yaw = facing_yaw(root0, root_left);
  const Mat3 rot = c.frame.rotation();
  // Positions: rotate, then origin = root at frame 0 on the floor plane, floor = lowest joint.
  c.positions = Tensor<double, dynamic_shape<3>>({T, J, 3});
  double floor = 1e300;
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      const Vec3 p = rot * Vec3{pose.positions(t, j, 0), pose.positions(t, j, 1), pose.positions(t, j, 2)};
      for (int a = 0; a < 3; ++a) c.positions(t, j, a) = p[static_cast<std::size_t>(a)];
      floor = std::min(floor, p[1]);
    }
  const Vec3 origin_rot{c.positions(0, 0, 0), floor, c.positions(0, 0, 2)};
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a)
        c.positions(t, j, a) = (c.positions(t, j, a) - origin_rot[static_cast<std::size_t>(a)]) * c.frame.scale;
  c.frame.origin = origin_rot;
  // Rotations in the canonical frame.
  c.global_rotations.resize(static_cast<std::size_t>(T * J));
  c.local_rotations.resize(static_cast<std::size_t>(T * J));
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      const Mat3 g = rot * pose.rotation(t, j, J) * transpose(turn);
      c.global_rotations[static_cast<std::size_t>(t * J + j)] = g;
      const int p = sk.parents[static_cast<std::size_t>(j)];
      c.local_rotations[static_cast<std::size_t>(t * J + j)] =
          p < 0 ? g : transpose(c.global_rotations[static_cast<std::size_t>(t * J + p)]) * g;
    }
  return c;
}

}  // namespace samor
