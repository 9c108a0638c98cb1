// SPDX-License-Identifier: MIT
// The per-joint feature codec (D = 13) and its inverse.
//
// Row of a joint j > root, frame t (facing frame F_t = rotation about +Y by the root's
// facing yaw at t):
//   0..2   position relative to the root, in F_t
//   3..8   6D local rotation (first two columns of the rotation relative to the parent)
//   9..11  velocity p[t+1] - p[t], in F_t (the last frame repeats the previous one)
//   12     foot contact: 1 when the joint is near the floor and nearly still
// Row of the root:
//   0      facing change yaw[t+1] - yaw[t] (radians per frame)
//   1      root height
//   2      0
//   3..8   6D of the root rotation relative to F_t and to the rig's standing root
//          (R = F_t^-1 G_t S^-1, S = CanonicalFrame::root_standing: identity when the rig
//          stands in its rest pose)
//   9..11  root velocity in F_t
//   12     contact, as for other joints
// Decoding integrates the root: yaw_0 = 0 and the root starts above the origin (the
// canonical frame), so positions come back exactly.
#pragma once

#include <array>
#include <cmath>
#include <vector>

#include <samor/core/tensor.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/rotation.hpp>

namespace samor {

inline constexpr index_t feature_dim = 13;

/// Thresholds of the contact label (normalized units, per frame at the clip's rate).
struct ContactOptions {
  double height = 0.04;  // at most this far above the floor
  double speed = 0.01;   // horizontal motion per frame at most this
};

namespace detail {
inline double wrap_angle(double a) {
  while (a > std::numbers::pi) a -= 2 * std::numbers::pi;
  while (a < -std::numbers::pi) a += 2 * std::numbers::pi;
  return a;
}
}  // namespace detail

/// Features (T, J, 13) of a canonical clip.
inline Tensor<float, dynamic_shape<3>> encode_features(const CanonicalClip& c, ContactOptions contact = {}) {
  const index_t T = c.positions.extents()[0], J = c.positions.extents()[1];
  Tensor<float, dynamic_shape<3>> f({T, J, feature_dim});
  std::vector<double> yaw(static_cast<std::size_t>(T));
  for (index_t t = 0; t < T; ++t) yaw[static_cast<std::size_t>(t)] = facing_yaw(c.global_rotations[static_cast<std::size_t>(t * J)], c.frame.root_left);
  auto pos = [&](index_t t, index_t j) { return Vec3{c.positions(t, j, 0), c.positions(t, j, 1), c.positions(t, j, 2)}; };
  // Velocity of joint j at t: p[t+1] - p[t]; the last frame repeats the one before.
  auto vel = [&](index_t t, index_t j) -> Vec3 {
    if (T < 2) return {0, 0, 0};
    const index_t a = t + 1 < T ? t : t - 1;
    return pos(a + 1, j) - pos(a, j);
  };
  for (index_t t = 0; t < T; ++t) {
    const double yt = yaw[static_cast<std::size_t>(t)];
    const Mat3 inv_face = axis_rotation(1, -yt);
    const Vec3 root = pos(t, 0);
    for (index_t j = 0; j < J; ++j) {
      float* row = f.data() + (t * J + j) * feature_dim;
      const Vec3 vg = vel(t, j);
      const Vec3 v = inv_face * vg;
      Mat3 local = c.local_rotations[static_cast<std::size_t>(t * J + j)];
      if (j == 0) {
        double dyaw = 0;
        if (T > 1) {
          const index_t a = t + 1 < T ? t : t - 1;
          dyaw = detail::wrap_angle(yaw[static_cast<std::size_t>(a + 1)] - yaw[static_cast<std::size_t>(a)]);
        }
        row[0] = static_cast<float>(dyaw);
        row[1] = static_cast<float>(root[1]);
        row[2] = 0.0f;
        local = inv_face * c.global_rotations[static_cast<std::size_t>(t * J)] * transpose(c.frame.root_standing);
      } else {
        const Vec3 rel = inv_face * (pos(t, j) - root);
        for (int a = 0; a < 3; ++a) row[a] = static_cast<float>(rel[static_cast<std::size_t>(a)]);
      }
      const auto r6 = matrix_to_6d(local);
      for (int k = 0; k < 6; ++k) row[3 + k] = static_cast<float>(r6[static_cast<std::size_t>(k)]);
      for (int a = 0; a < 3; ++a) row[9 + a] = static_cast<float>(v[static_cast<std::size_t>(a)]);
      const double hspeed = std::sqrt(vg[0] * vg[0] + vg[2] * vg[2]);
      row[12] = (pos(t, j)[1] <= contact.height && hspeed <= contact.speed) ? 1.0f : 0.0f;
    }
  }
  return f;
}

/// Decoded motion: positions (T, J, 3) in normalized units and the rotations the
/// features carry (root: global; others: local to their parent).
struct DecodedMotion {
  Tensor<double, dynamic_shape<3>> positions;  // (T, J, 3)
  std::vector<Mat3> rotations;                  // T * J
};

/// Inverse of encode_features: integrates the root's facing and velocity, then places
/// every joint at root + F_t * relative position. root_standing: the rig's
/// (CanonicalFrame::root_standing), for the root's rotation; positions do not depend on it.
template <class S>
DecodedMotion decode_features(const Tensor<float, S>& f, const Mat3& root_standing = identity3()) {
  static_assert(S::rank == 3, "samor::decode_features: features must be (T, J, 13)");
  const index_t T = f.extents()[0], J = f.extents()[1];
  if (f.extents()[2] != feature_dim)
    throw shape_error("samor::decode_features: features " + shape_string(f.extents()) + " must end in " +
                      std::to_string(feature_dim));
  DecodedMotion d;
  d.positions = Tensor<double, dynamic_shape<3>>({T, J, 3});
  d.rotations.resize(static_cast<std::size_t>(T * J));
  double yaw = 0, x = 0, z = 0;
  for (index_t t = 0; t < T; ++t) {
    const float* root = f.data() + t * J * feature_dim;
    const Mat3 face = axis_rotation(1, yaw);
    const Vec3 rp{x, static_cast<double>(root[1]), z};
    for (int a = 0; a < 3; ++a) d.positions(t, 0, a) = rp[static_cast<std::size_t>(a)];
    for (index_t j = 0; j < J; ++j) {
      const float* row = f.data() + (t * J + j) * feature_dim;
      std::array<double, 6> r6{};
      for (int k = 0; k < 6; ++k) r6[static_cast<std::size_t>(k)] = row[3 + k];
      Mat3 r = matrix_from_6d(r6);
      if (j == 0) {
        r = face * r * root_standing;
      } else {
        const Vec3 p = rp + face * Vec3{row[0], row[1], row[2]};
        for (int a = 0; a < 3; ++a) d.positions(t, j, a) = p[static_cast<std::size_t>(a)];
      }
      d.rotations[static_cast<std::size_t>(t * J + j)] = r;
    }
    // Advance the root: velocity is in the facing frame of t.
    const Vec3 v = face * Vec3{root[9], root[10], root[11]};
    x += v[0];
    z += v[2];
    yaw += root[0];
  }
  return d;
}

}  // namespace samor
