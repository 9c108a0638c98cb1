// SPDX-License-Identifier: MIT
// Forward kinematics: per-frame local transforms from the channels (position
// channels replace the joint's OFFSET; rotation channels compose in file order),
// then global rotations and positions by one pass over joints in parent order.
#pragma once

#include <string>
#include <vector>

#include <samor/core/tensor.hpp>
#include <samor/skeleton/rotation.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

/// Global joint transforms of a motion.
struct Pose {
  Tensor<double, dynamic_shape<3>> positions;  // (T, J, 3), file units
  std::vector<Mat3> rotations;                  // T * J global rotations, frame-major
  const Mat3& rotation(index_t t, index_t j, index_t joints) const {
    return rotations[static_cast<std::size_t>(t * joints + j)];
  }
};

/// The local translation and rotation of joint j in one frame of channel values.
inline void local_transform(const Skeleton& sk, index_t j, const double* frame, index_t first_channel, Vec3& trans,
                            Mat3& rot) {
  const auto& ch = sk.channels[static_cast<std::size_t>(j)];
  trans = sk.offsets[static_cast<std::size_t>(j)];
  rot = identity3();
  bool pos_seen[3] = {false, false, false};
  for (std::size_t c = 0; c < ch.size(); ++c) {
    const double v = frame[first_channel + static_cast<index_t>(c)];
    if (is_rotation(ch[c])) {
      rot = rot * axis_rotation(channel_axis(ch[c]), deg_to_rad(v));
    } else {
      const int a = channel_axis(ch[c]);
      trans[static_cast<std::size_t>(a)] = v;  // position channels replace OFFSET
      pos_seen[a] = true;
    }
  }
  (void)pos_seen;
}

/// Writes a local rotation into joint j's rotation channels of one frame of channel values, as
/// Euler angles in degrees in the joint's own channel order (the inverse of local_transform's
/// rotation). A joint with fewer than three rotation channels keeps only the angles it has.
inline void write_rotation_channels(const Skeleton& sk, index_t j, const Mat3& rot, double* frame, index_t first_channel) {
  const auto& ch = sk.channels[static_cast<std::size_t>(j)];
  const Vec3 e = matrix_to_euler(rotation_order(ch), rot);
  // The k-th rotation channel is rotation_order's k-th axis (it keeps file order).
  for (std::size_t c = 0, k = 0; c < ch.size(); ++c)
    if (is_rotation(ch[c])) frame[first_channel + static_cast<index_t>(c)] = e[k++];
}

/// Global positions (T, J, 3) and rotations of every joint in every frame.
inline Pose forward_kinematics(const Skeleton& sk, const Motion& m) {
  sk.validate();
  const index_t J = sk.joint_count(), T = m.frames();
  if (m.data.extents()[1] != sk.channel_count())
    throw shape_error("samor::forward_kinematics: motion has " + std::to_string(m.data.extents()[1]) +
                      " channels per frame, the skeleton " + std::to_string(sk.channel_count()));
  const auto first = sk.channel_offsets();
  Pose pose;
  pose.positions = Tensor<double, dynamic_shape<3>>({T, J, 3});
  pose.rotations.assign(static_cast<std::size_t>(T * J), identity3());
  for (index_t t = 0; t < T; ++t) {
    const double* frame = m.data.data() + t * m.data.extents()[1];
    for (index_t j = 0; j < J; ++j) {
      Vec3 tr;
      Mat3 r;
      local_transform(sk, j, frame, first[static_cast<std::size_t>(j)], tr, r);
      const int p = sk.parents[static_cast<std::size_t>(j)];
      Mat3& g = pose.rotations[static_cast<std::size_t>(t * J + j)];
      Vec3 pos;
      if (p < 0) {
        g = r;
        pos = tr;
      } else {
        const Mat3& gp = pose.rotations[static_cast<std::size_t>(t * J + p)];
        g = gp * r;
        const Vec3 pp{pose.positions(t, p, 0), pose.positions(t, p, 1), pose.positions(t, p, 2)};
        pos = pp + gp * tr;
      }
      for (int a = 0; a < 3; ++a) pose.positions(t, j, a) = pos[static_cast<std::size_t>(a)];
    }
  }
  return pose;
}

/// Rest-pose global positions (J, 3) from the offsets alone (all channels zero, so
/// position channels do not apply).
inline Tensor<double, dynamic_shape<2>> rest_positions(const Skeleton& sk) {
  sk.validate();
  const index_t J = sk.joint_count();
  Tensor<double, dynamic_shape<2>> out({J, 3});
  for (index_t j = 0; j < J; ++j) {
    const int p = sk.parents[static_cast<std::size_t>(j)];
    for (int a = 0; a < 3; ++a)
      out(j, a) = sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)] + (p >= 0 ? out(p, a) : 0.0);
  }
  return out;
}

/// Global positions (T, E, 3) of the End Sites (in skeleton.end_sites order).
inline Tensor<double, dynamic_shape<3>> end_site_positions(const Skeleton& sk, const Pose& pose) {
  const index_t T = pose.positions.extents()[0], J = sk.joint_count();
  const index_t E = static_cast<index_t>(sk.end_sites.size());
  Tensor<double, dynamic_shape<3>> out({T, E, 3});
  for (index_t t = 0; t < T; ++t)
    for (index_t e = 0; e < E; ++e) {
      const auto& es = sk.end_sites[static_cast<std::size_t>(e)];
      const Vec3 off = pose.rotation(t, es.parent, J) * es.offset;
      for (int a = 0; a < 3; ++a) out(t, e, a) = pose.positions(t, es.parent, a) + off[static_cast<std::size_t>(a)];
    }
  return out;
}

}  // namespace samor
