// SPDX-License-Identifier: MIT
// Skeleton: the joint tree of a character (names, parents, rest offsets, the BVH
// channel layout, End Sites) and Motion: per-frame channel values. Parents always
// come before their children (the order of a BVH file), so one forward pass visits
// every joint after its parent.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/rotation.hpp>

namespace samor {

/// A BVH channel.
enum class Channel : std::uint8_t { x_position, y_position, z_position, x_rotation, y_rotation, z_rotation };

inline constexpr bool is_rotation(Channel c) noexcept { return c >= Channel::x_rotation; }
/// 0, 1, 2 for x, y, z.
inline constexpr int channel_axis(Channel c) noexcept { return static_cast<int>(c) % 3; }
/// "Xposition" ... "Zrotation", as BVH writes them.
inline const char* channel_name(Channel c) noexcept {
  static const char* names[] = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"};
  return names[static_cast<int>(c)];
}

/// An End Site: a rest offset from its parent joint, no channels.
struct EndSite {
  int parent = -1;
  Vec3 offset{};
};

/// The joint tree of a character.
struct Skeleton {
  std::vector<std::string> names;             // per joint
  std::vector<int> parents;                   // per joint, -1 for a root; parents[j] < j
  std::vector<Vec3> offsets;                  // per joint, rest offset from the parent (file units)
  std::vector<std::vector<Channel>> channels;  // per joint, in file order (0, 3 or 6 typically)
  std::vector<EndSite> end_sites;             // in file order

  index_t joint_count() const noexcept { return static_cast<index_t>(names.size()); }
  /// Sum of the channel counts.
  index_t channel_count() const noexcept {
    index_t n = 0;
    for (const auto& c : channels) n += static_cast<index_t>(c.size());
    return n;
  }
  /// Index of joint j's first channel in a frame.
  std::vector<index_t> channel_offsets() const {
    std::vector<index_t> o(channels.size());
    index_t at = 0;
    for (std::size_t j = 0; j < channels.size(); ++j) {
      o[j] = at;
      at += static_cast<index_t>(channels[j].size());
    }
    return o;
  }
  /// Children of joint j, in order.
  std::vector<int> children(int j) const {
    std::vector<int> c;
    for (std::size_t k = 0; k < parents.size(); ++k)
      if (parents[k] == j) c.push_back(static_cast<int>(k));
    return c;
  }
  /// Number of edges from the root.
  int depth(int j) const {
    int d = 0;
    for (int p = parents[static_cast<std::size_t>(j)]; p >= 0; p = parents[static_cast<std::size_t>(p)]) ++d;
    return d;
  }
  /// Joints without child joints.
  std::vector<int> leaves() const {
    std::vector<bool> has_child(parents.size(), false);
    for (int p : parents)
      if (p >= 0) has_child[static_cast<std::size_t>(p)] = true;
    std::vector<int> l;
    for (std::size_t j = 0; j < parents.size(); ++j)
      if (!has_child[j]) l.push_back(static_cast<int>(j));
    return l;
  }
  /// Index of a joint by exact name, or -1.
  int find(const std::string& name) const {
    for (std::size_t j = 0; j < names.size(); ++j)
      if (names[j] == name) return static_cast<int>(j);
    return -1;
  }
  /// Throws samor::error unless the arrays agree and parents precede children.
  void validate() const {
    const std::size_t n = names.size();
    if (parents.size() != n || offsets.size() != n || channels.size() != n)
      throw error("samor::Skeleton: names, parents, offsets and channels must have one entry per joint");
    if (n == 0) throw error("samor::Skeleton: no joints");
    for (std::size_t j = 0; j < n; ++j) {
      const int p = parents[j];
      if (p >= static_cast<int>(j) || p < -1)
        throw error("samor::Skeleton: joint " + std::to_string(j) + " ('" + names[j] + "') has parent " +
                    std::to_string(p) + "; parents must come before their children");
    }
    for (const auto& e : end_sites)
      if (e.parent < 0 || e.parent >= static_cast<int>(n))
        throw error("samor::Skeleton: an End Site has parent " + std::to_string(e.parent));
  }
};

/// Per-frame channel values of a skeleton (file units and degrees).
struct Motion {
  double frame_time = 1.0 / 30.0;        // seconds per frame
  Tensor<double, dynamic_shape<2>> data;  // (frames, channel_count)

  index_t frames() const noexcept { return data.extents()[0]; }
  double fps() const noexcept { return frame_time > 0 ? 1.0 / frame_time : 0.0; }
};

/// The rotation axes of a joint's rotation channels in file order, e.g. {2, 0, 1} for
/// "Zrotation Xrotation Yrotation"; missing axes are appended (and read as 0 degrees).
inline std::array<int, 3> rotation_order(const std::vector<Channel>& ch) {
  std::array<int, 3> order{};
  int n = 0;
  bool used[3] = {false, false, false};
  for (Channel c : ch)
    if (is_rotation(c) && n < 3 && !used[channel_axis(c)]) {
      order[static_cast<std::size_t>(n++)] = channel_axis(c);
      used[channel_axis(c)] = true;
    }
  for (int a = 0; a < 3; ++a)
    if (!used[a]) order[static_cast<std::size_t>(n++)] = a;
  return order;
}

}  // namespace samor
