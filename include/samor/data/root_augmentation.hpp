// SPDX-License-Identifier: MIT
#pragma once
// Root-motion augmentation of training windows: the root's path changed while the body's pose
// stays, so that a tokenizer cannot tie the root's speed and turning to the gait of the zoo.
// Written when a model read a real walk's speed off its legs; that turned out to come from the
// root's features (its rotation relative to the facing alone, the dog facing its side: fixed in
// canonicalize_rig and make_clip), and on the evaluation sets this augmentation's effect is
// mixed (docs/QUALITY.md, "Root rotation relative to the standing root"), so it is off by default.
//
// For a window picked with probability `probability`, one draw each:
//   speed    the root's horizontal velocity scaled by s, log-uniform in [1/speed_range, speed_range]
//   heading  the velocity's direction turned about +Y by up to +-heading_range radians
//   turn     up to +-turn_range radians per frame added to the facing change
// The other joints' velocities (feature dims 9..11) follow exactly, v_j = v_root + R_y(dyaw)
// rel_j(t+1) - rel_j(t) (features.hpp), rel_j(t+1) of the window's last frame taken as
// rel_j(t); contacts (dim 12) are relabelled from the new speeds as encode_features does.
// Runs on features before normalization.
//
//   samor::data::RootAugmentation aug{0.5, 3.0, 0.35, 0.03};
//   samor::data::augment_root_motion(batch, aug, rng);  // batch.features (B, T, Jmax, 13)

#include <cmath>
#include <string>

#include <samor/core/error.hpp>
#include <samor/core/random.hpp>
#include <samor/data/batch.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/rotation.hpp>

namespace samor::data {

/// How often and how far the root's path is changed (see the header comment).
struct RootAugmentation {
  double probability = 0;     // share of windows changed; 0 = off
  double speed_range = 3.0;   // >= 1: speed scaled within [1/r, r], log-uniform
  double heading_range = 0.35;  // radians the velocity's direction turns at most
  double turn_range = 0.03;   // radians per frame added to the facing change at most
  ContactOptions contact{};   // the contact label's thresholds (encode_features' defaults)

  /// Throws samor::error naming the first field out of range.
  void validate() const {
    auto fail = [](const std::string& why) { throw error("samor::data::RootAugmentation: " + why); };
    if (!(probability >= 0 && probability <= 1)) fail("probability must be in [0, 1]");
    if (!(speed_range >= 1 && speed_range <= 100)) fail("speed_range must be in [1, 100]");
    if (!(heading_range >= 0 && heading_range <= 3.15)) fail("heading_range must be in [0, pi]");
    if (!(turn_range >= 0 && turn_range <= 0.5)) fail("turn_range must be in [0, 0.5] radians per frame");
  }
};

/// Changes the root path of one window, features (T, J, 13) at `f` (row-major, `stride`
/// rows per frame, the first J real): speed scale s, heading turn phi, extra turn per frame delta.
inline void change_root_path(float* f, index_t T, index_t J, index_t stride, double s, double phi, double delta,
                             const ContactOptions& contact) {
  constexpr index_t D = feature_dim;
  const Mat3 head = axis_rotation(1, phi);
  for (index_t t = 0; t < T; ++t) {
    float* frame = f + t * stride * D;
    const float* next = t + 1 < T ? frame + stride * D : frame;  // rel_j(t+1); the last frame's own
    float* root = frame;
    const double theta = root[0], theta2 = theta + delta;
    const Vec3 v_old{root[9], root[10], root[11]};
    Vec3 v_new = head * Vec3{s * v_old[0], v_old[1], s * v_old[2]};
    const Mat3 turn_old = axis_rotation(1, theta), turn_new = axis_rotation(1, theta2);
    root[0] = static_cast<float>(theta2);
    for (int a = 0; a < 3; ++a) root[9 + a] = static_cast<float>(v_new[static_cast<std::size_t>(a)]);
    const double root_height = root[1];
    root[12] = (root_height <= contact.height && std::hypot(v_new[0], v_new[2]) <= contact.speed) ? 1.0f : 0.0f;
    const Vec3 dv = v_new - v_old;
    for (index_t j = 1; j < J; ++j) {
      float* row = frame + j * D;
      const float* nrow = next + j * D;
      const Vec3 rel_next{nrow[0], nrow[1], nrow[2]};
      const Vec3 v = Vec3{row[9], row[10], row[11]} + dv + (turn_new * rel_next - turn_old * rel_next);
      for (int a = 0; a < 3; ++a) row[9 + a] = static_cast<float>(v[static_cast<std::size_t>(a)]);
      row[12] = (root_height + row[1] <= contact.height && std::hypot(v[0], v[2]) <= contact.speed) ? 1.0f : 0.0f;
    }
  }
}

/// Changes the root path of each window of `b` (unnormalized features) with probability
/// aug.probability; draws from rng only as many numbers as the batch has windows times four.
/// before, after: windows of the same step that other processes of a data-parallel job hold
/// (their share comes before, after this batch's); their draws are made and left unused, so
/// every process's generator stays in step.
inline void augment_root_motion(Batch& b, const RootAugmentation& aug, Rng& rng, index_t before = 0, index_t after = 0) {
  aug.validate();
  if (aug.probability <= 0) return;
  const index_t B = b.size(), T = b.frames(), Jmax = b.max_joints();
  const double log_range = std::log(aug.speed_range);
  for (index_t i = 0; i < 4 * before; ++i) rng.uniform();
  for (index_t i = 0; i < B; ++i) {
    // Four draws per window whether it is changed or not: the stream stays aligned.
    const double pick = rng.uniform(), u_s = rng.uniform(-1, 1), u_h = rng.uniform(-1, 1), u_t = rng.uniform(-1, 1);
    if (pick >= aug.probability) continue;
    change_root_path(b.features.data() + i * T * Jmax * feature_dim, T, b.joint_counts[static_cast<std::size_t>(i)], Jmax,
                     std::exp(u_s * log_range), u_h * aug.heading_range, u_t * aug.turn_range, aug.contact);
  }
  for (index_t i = 0; i < 4 * after; ++i) rng.uniform();
}

}  // namespace samor::data
