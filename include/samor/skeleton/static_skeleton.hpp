// SPDX-License-Identifier: MIT
// StaticSkeleton<P...>: a rig whose joint count and parent table are fixed at compile
// time (P_j is joint j's parent, -1 for the root), checked by static_assert: one root
// first, parents before children. For users with one fixed rig; it converts to
// Skeleton, so every algorithm that takes a Skeleton takes it.
#pragma once

#include <array>
#include <string>
#include <vector>

#include <samor/skeleton/skeleton.hpp>

namespace samor {

namespace detail {
template <int... P>
constexpr bool parents_before_children() {
  constexpr int parents[] = {P...};
  for (int j = 0; j < static_cast<int>(sizeof...(P)); ++j)
    if (parents[j] >= j || parents[j] < -1) return false;
  return true;
}
template <int... P>
constexpr bool single_root_first() {
  constexpr int parents[] = {P...};
  if (parents[0] != -1) return false;
  for (int j = 1; j < static_cast<int>(sizeof...(P)); ++j)
    if (parents[j] == -1) return false;
  return true;
}
}  // namespace detail

template <int... Parents>
struct StaticSkeleton {
  static constexpr std::size_t joint_count = sizeof...(Parents);
  static_assert(joint_count > 0, "samor::StaticSkeleton: a skeleton needs at least one joint");
  static_assert(detail::single_root_first<Parents...>(),
                "samor::StaticSkeleton: joint 0 must be the only root (parent -1)");
  static_assert(detail::parents_before_children<Parents...>(),
                "samor::StaticSkeleton: every parent must come before its child (a tree in parent order)");
  static constexpr std::array<int, joint_count> parents{Parents...};

  std::array<std::string, joint_count> names{};
  std::array<Vec3, joint_count> offsets{};
  /// Channels per joint; by default the root has 6 (XYZ position, ZXY rotation), others 3.
  std::array<std::vector<Channel>, joint_count> channels = default_channels();

  static std::array<std::vector<Channel>, joint_count> default_channels() {
    std::array<std::vector<Channel>, joint_count> c{};
    for (std::size_t j = 0; j < joint_count; ++j) {
      if (j == 0)
        c[j] = {Channel::x_position, Channel::y_position, Channel::z_position, Channel::z_rotation,
                Channel::x_rotation, Channel::y_rotation};
      else
        c[j] = {Channel::z_rotation, Channel::x_rotation, Channel::y_rotation};
    }
    return c;
  }

  /// The same rig as a run-time Skeleton (End Sites at the leaves are not implied).
  Skeleton to_skeleton() const {
    Skeleton s;
    s.names.assign(names.begin(), names.end());
    s.parents.assign(parents.begin(), parents.end());
    s.offsets.assign(offsets.begin(), offsets.end());
    s.channels.assign(channels.begin(), channels.end());
    for (std::size_t j = 0; j < joint_count; ++j)
      if (s.names[j].empty()) s.names[j] = "joint" + std::to_string(j);
    return s;
  }
  operator Skeleton() const { return to_skeleton(); }  // NOLINT: the algorithms take it as is
};

}  // namespace samor
