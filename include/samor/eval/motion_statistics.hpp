// SPDX-License-Identifier: MIT
#pragma once
// Statistics that say how a clip moves (how fast, how far from its rest pose, how smooth, how
// regular, how it meets the floor), and how far apart two sets of clips are on each: the
// procedural zoo against real capture (issue 17: "a zoo-vs-real distance per statistic").
// Every length is in normalized units of the clip's canonical frame (canonicalize_rig: the rest
// pose's largest extent is 1), every rate per second.
//
//   const auto s = samor::eval::motion_statistics(canonicalize_rig(sk, m, 20.0, RigFacing::root_z));
//   double d = samor::eval::ks_distance(zoo_values, real_values);  // 0 (same) .. 1 (disjoint)

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <limits>
#include <vector>

#include <samor/core/tensor.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/rest_frame.hpp>
#include <samor/skeleton/rotation.hpp>

namespace samor::eval {

/// What one statistic measures.
struct MotionStatisticInfo {
  const char* name;
  const char* unit;
  const char* what;
};

/// Index of each statistic in MotionStatistics::values and motion_statistic_info.
namespace motion_stat {
enum Index : std::size_t {
  joints, seconds, root_speed, root_speed_variation, turn_rate, root_height_range, joint_speed, angular_speed,
  pose_range, rest_rotation, rest_distance, jerk_ratio, contact_fraction, planted_slide, periodicity
};
}  // namespace motion_stat

inline constexpr std::size_t motion_statistic_count = 15;

/// The statistics, in the order of MotionStatistics::values.
inline constexpr std::array<MotionStatisticInfo, motion_statistic_count> motion_statistic_info = {{
    {"joints", "", "joints in the rig"},
    {"seconds", "s", "length of the clip"},
    {"root_speed", "1/s", "mean horizontal speed of the root"},
    {"root_speed_variation", "", "std / mean of the root's horizontal speed over 0.5 s windows (moving clips)"},
    {"turn_rate", "rad/s", "mean absolute change of the facing"},
    {"root_height_range", "", "5th to 95th percentile of the root's height"},
    {"joint_speed", "1/s", "mean speed of the joints relative to the root, in the facing frame"},
    {"angular_speed", "rad/s", "mean rotation speed of the joints relative to their parents"},
    {"pose_range", "", "mean RMS distance of each joint from its mean place (root-relative, facing frame)"},
    {"rest_rotation", "deg", "mean angle of the joints' local rotations from the rest pose's"},
    {"rest_distance", "", "mean distance of the mean pose's joints from the standing pose's (root-relative)"},
    {"jerk_ratio", "", "mean |third difference| / mean |first difference| of joint positions (noise)"},
    {"contact_fraction", "", "frames with some joint on the floor and nearly still"},
    {"planted_slide", "1/s", "median horizontal speed of the lowest joint while it touches the floor"},
    {"periodicity", "", "highest autocorrelation of the pose at lags of 0.4 to 2.5 s (1: repeats exactly)"},
}};

/// One clip's statistics; NaN where a statistic is not defined for it (too short to tell, or a
/// clip that does not travel for root_speed_variation).
struct MotionStatistics {
  std::array<double, motion_statistic_count> values{};
};

namespace detail {
inline double rotation_angle(const Mat3& r) {
  const double c = (r[0][0] + r[1][1] + r[2][2] - 1) / 2;
  return std::acos(std::clamp(c, -1.0, 1.0));
}
inline double quantile(std::vector<double> v, double q) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::sort(v.begin(), v.end());
  const double x = q * static_cast<double>(v.size() - 1);
  const auto i = static_cast<std::size_t>(x);
  const double f = x - static_cast<double>(i);
  return i + 1 < v.size() ? v[i] * (1 - f) + v[i + 1] * f : v[i];
}
}  // namespace detail

/// The statistics of a clip in its canonical frame. `standing`: the rig's standing pose
/// (standing_pose(c)), for rest_distance.
inline MotionStatistics motion_statistics(const CanonicalClip& c, const StandingPose& standing) {
  constexpr double nan = std::numeric_limits<double>::quiet_NaN();
  const index_t T = c.positions.extent(0), J = c.positions.extent(1);
  const double fps = c.frame.fps, dt = 1 / fps;
  MotionStatistics out;
  out.values.fill(nan);
  auto set = [&](motion_stat::Index s, double v) { out.values[s] = v; };
  set(motion_stat::joints, static_cast<double>(J));
  set(motion_stat::seconds, static_cast<double>(T) * dt);
  if (T < 2 || J < 1) return out;

  // The facing of every frame and the joints relative to the root in its facing frame.
  std::vector<double> yaw(static_cast<std::size_t>(T));
  for (index_t t = 0; t < T; ++t) yaw[static_cast<std::size_t>(t)] = facing_yaw(c.global_rotations[static_cast<std::size_t>(t * J)], c.frame.root_left);
  Tensor<double, dynamic_shape<3>> local({T, J, 3});  // (T, J, 3) root-relative, facing frame
  for (index_t t = 0; t < T; ++t) {
    const double cy = std::cos(yaw[static_cast<std::size_t>(t)]), sy = std::sin(yaw[static_cast<std::size_t>(t)]);
    for (index_t j = 0; j < J; ++j) {
      const double x = c.positions(t, j, 0) - c.positions(t, 0, 0), y = c.positions(t, j, 1) - c.positions(t, 0, 1),
                   z = c.positions(t, j, 2) - c.positions(t, 0, 2);
      local(t, j, 0) = cy * x - sy * z;  // R_y(-yaw)
      local(t, j, 1) = y;
      local(t, j, 2) = sy * x + cy * z;
    }
  }

  // The root: speed, its variation, turning, height.
  std::vector<double> speed(static_cast<std::size_t>(T - 1)), height(static_cast<std::size_t>(T));
  double turn = 0;
  for (index_t t = 0; t + 1 < T; ++t) {
    const double dx = c.positions(t + 1, 0, 0) - c.positions(t, 0, 0), dz = c.positions(t + 1, 0, 2) - c.positions(t, 0, 2);
    speed[static_cast<std::size_t>(t)] = std::hypot(dx, dz) * fps;
    turn += std::abs(samor::detail::wrap_angle(yaw[static_cast<std::size_t>(t + 1)] - yaw[static_cast<std::size_t>(t)])) * fps;
  }
  for (index_t t = 0; t < T; ++t) height[static_cast<std::size_t>(t)] = c.positions(t, 0, 1);
  double mean_speed = 0;
  for (double s : speed) mean_speed += s;
  mean_speed /= static_cast<double>(speed.size());
  set(motion_stat::root_speed, mean_speed);
  set(motion_stat::turn_rate, turn / static_cast<double>(T - 1));
  set(motion_stat::root_height_range, detail::quantile(height, 0.95) - detail::quantile(height, 0.05));
  const index_t w = std::max<index_t>(1, static_cast<index_t>(std::lround(0.5 * fps)));  // 0.5 s
  if (mean_speed > 0.05 && T - 1 >= 2 * w) {
    std::vector<double> windows;
    for (index_t t = 0; t + w <= T - 1; t += w) {
      double s = 0;
      for (index_t k = 0; k < w; ++k) s += speed[static_cast<std::size_t>(t + k)];
      windows.push_back(s / static_cast<double>(w));
    }
    double m = 0, v = 0;
    for (double s : windows) m += s;
    m /= static_cast<double>(windows.size());
    for (double s : windows) v += (s - m) * (s - m);
    set(motion_stat::root_speed_variation, std::sqrt(v / static_cast<double>(windows.size())) / m);
  }

  // The joints: speed, rotation speed, range, rotation from rest, smoothness.
  double jspeed = 0, aspeed = 0, rest_rot = 0, d1 = 0, d3 = 0;
  index_t n_d3 = 0;
  for (index_t j = 1; j < J; ++j) {
    for (index_t t = 0; t + 1 < T; ++t) {
      double s = 0;
      for (int a = 0; a < 3; ++a) s += (local(t + 1, j, a) - local(t, j, a)) * (local(t + 1, j, a) - local(t, j, a));
      jspeed += std::sqrt(s) * fps;
      d1 += std::sqrt(s);
      const Mat3& r0 = c.local_rotations[static_cast<std::size_t>(t * J + j)];
      const Mat3& r1 = c.local_rotations[static_cast<std::size_t>((t + 1) * J + j)];
      aspeed += detail::rotation_angle(transpose(r0) * r1) * fps;
    }
    for (index_t t = 0; t < T; ++t) rest_rot += rad_to_deg(detail::rotation_angle(c.local_rotations[static_cast<std::size_t>(t * J + j)]));
    for (index_t t = 0; t + 3 < T; ++t) {
      double s = 0;
      for (int a = 0; a < 3; ++a) {
        const double v = local(t + 3, j, a) - 3 * local(t + 2, j, a) + 3 * local(t + 1, j, a) - local(t, j, a);
        s += v * v;
      }
      d3 += std::sqrt(s);
      ++n_d3;
    }
  }
  if (J > 1) {
    const double pairs = static_cast<double>((J - 1) * (T - 1));
    set(motion_stat::joint_speed, jspeed / pairs);
    set(motion_stat::angular_speed, aspeed / pairs);
    set(motion_stat::rest_rotation, rest_rot / static_cast<double>((J - 1) * T));
    if (n_d3 > 0 && d1 > 0) set(motion_stat::jerk_ratio, (d3 / static_cast<double>(n_d3)) / (d1 / pairs));
  }
  Tensor<double, dynamic_shape<2>> mean_pose({J, 3});  // (J, 3) root-relative, facing frame
  mean_pose.fill(0.0);
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) mean_pose(j, a) += local(t, j, a) / static_cast<double>(T);
  double range = 0;
  for (index_t j = 1; j < J; ++j) {
    double s = 0;
    for (index_t t = 0; t < T; ++t)
      for (int a = 0; a < 3; ++a) s += (local(t, j, a) - mean_pose(j, a)) * (local(t, j, a) - mean_pose(j, a));
    range += std::sqrt(s / static_cast<double>(T));
  }
  if (J > 1) set(motion_stat::pose_range, range / static_cast<double>(J - 1));
  {
    const auto anchor = standing_anchor(c, standing);  // (J, 3), root above the origin, facing +Z
    double d = 0;
    for (index_t j = 1; j < J; ++j) {
      double s = 0;
      for (int a = 0; a < 3; ++a) {
        const double v = (anchor(j, a) - anchor(0, a)) - mean_pose(j, a);
        s += v * v;
      }
      d += std::sqrt(s);
    }
    if (J > 1) set(motion_stat::rest_distance, d / static_cast<double>(J - 1));
  }

  // The floor: contacts (the feature codec's own label, encode_features' last column) and how
  // the planted joint slides.
  const auto features = encode_features(c);  // (T, J, 13)
  const ContactOptions contact;
  index_t contact_frames = 0;
  std::vector<double> slide;
  for (index_t t = 0; t < T; ++t) {
    const index_t u = t + 1 < T ? t + 1 : t - 1;  // the last frame looks back
    bool any = false;
    index_t lowest = 0;
    for (index_t j = 0; j < J; ++j) {
      if (c.positions(t, j, 1) < c.positions(t, lowest, 1)) lowest = j;
      any = any || features(t, j, 12) > 0.5f;
    }
    contact_frames += any ? 1 : 0;
    if (c.positions(t, lowest, 1) <= contact.height / 2)
      slide.push_back(std::hypot(c.positions(u, lowest, 0) - c.positions(t, lowest, 0), c.positions(u, lowest, 2) - c.positions(t, lowest, 2)) * fps);
  }
  set(motion_stat::contact_fraction, static_cast<double>(contact_frames) / static_cast<double>(T));
  if (!slide.empty()) set(motion_stat::planted_slide, detail::quantile(slide, 0.5));

  // Regularity: the pose's autocorrelation (joints about their mean places) at gait-like lags.
  const index_t lag_lo = static_cast<index_t>(std::lround(0.4 * fps));
  const index_t lag_hi = std::min<index_t>(static_cast<index_t>(std::lround(2.5 * fps)), T / 2);
  if (lag_lo >= 1 && lag_hi >= lag_lo && range > 0) {
    double best = -1;
    for (index_t lag = lag_lo; lag <= lag_hi; ++lag) {
      double xy = 0, xx = 0, yy = 0;
      for (index_t t = 0; t + lag < T; ++t)
        for (index_t j = 1; j < J; ++j)
          for (int a = 0; a < 3; ++a) {
            const double x = local(t, j, a) - mean_pose(j, a), y = local(t + lag, j, a) - mean_pose(j, a);
            xy += x * y;
            xx += x * x;
            yy += y * y;
          }
      if (xx > 0 && yy > 0) best = std::max(best, xy / std::sqrt(xx * yy));
    }
    if (best > -1) set(motion_stat::periodicity, best);
  }
  return out;
}

/// motion_statistics with the clip's own standing pose.
inline MotionStatistics motion_statistics(const CanonicalClip& c) { return motion_statistics(c, standing_pose(c)); }

/// The two-sample Kolmogorov-Smirnov distance between two samples (NaNs left out): the largest
/// gap between their empirical distribution functions, 0 for the same distribution, 1 for
/// samples that do not overlap. NaN when either sample has no finite value.
inline double ks_distance(std::vector<double> a, std::vector<double> b) {
  auto finite = [](std::vector<double>& v) {
    v.erase(std::remove_if(v.begin(), v.end(), [](double x) { return !std::isfinite(x); }), v.end());
    std::sort(v.begin(), v.end());
  };
  finite(a);
  finite(b);
  if (a.empty() || b.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::size_t i = 0, k = 0;
  double d = 0;
  while (i < a.size() && k < b.size()) {
    const double x = std::min(a[i], b[k]);
    while (i < a.size() && a[i] <= x) ++i;
    while (k < b.size() && b[k] <= x) ++k;
    d = std::max(d, std::abs(static_cast<double>(i) / static_cast<double>(a.size()) - static_cast<double>(k) / static_cast<double>(b.size())));
  }
  return d;
}

/// A quantile (0..1, linear between order statistics) of the finite values; NaN when none.
inline double finite_quantile(std::vector<double> v, double q) {
  v.erase(std::remove_if(v.begin(), v.end(), [](double x) { return !std::isfinite(x); }), v.end());
  return detail::quantile(std::move(v), q);
}

}  // namespace samor::eval
