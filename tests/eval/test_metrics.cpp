// SPDX-License-Identifier: MIT
// Reconstruction metrics against naive references: the per-frame pose error nmpjpe_pose
// (root-aligned, best yaw) against a brute-force search over the yaw; the motion statistics of
// `samor stats` against clips with known values and the Kolmogorov-Smirnov distance against a
// brute force.

#include <cmath>

#include "../test_util.hpp"

#include <samor/core/random.hpp>
#include <samor/eval/metrics.hpp>

using namespace samor;

namespace {
// A chain of J joints (a valid skeleton for the metrics' bone terms).
Skeleton chain(index_t J) {
  Skeleton sk;
  for (index_t j = 0; j < J; ++j) {
    sk.names.push_back("j" + std::to_string(j));
    sk.parents.push_back(static_cast<int>(j) - 1);
    sk.offsets.push_back(j == 0 ? Vec3{0, 0, 0} : Vec3{0, 0.2, 0.1});
    sk.channels.push_back(j == 0 ? std::vector<Channel>{Channel::x_position, Channel::y_position, Channel::z_position,
                                                        Channel::z_rotation, Channel::x_rotation, Channel::y_rotation}
                                 : std::vector<Channel>{Channel::z_rotation, Channel::x_rotation, Channel::y_rotation});
  }
  return sk;
}
}  // namespace

TEST_CASE("metrics: the pose error removes the root and the best yaw of every frame", "[eval][metrics]") {
  const index_t T = 7, J = 6;
  const Skeleton sk = chain(J);
  Rng rng(3);
  auto u = [&](double lo, double hi) { return lo + (hi - lo) * rng.uniform(); };
  Tensor<double, dynamic_shape<3>> ref({T, J, 3}), turned({T, J, 3}), noisy({T, J, 3});
  Tensor<double, dynamic_shape<2>> rest({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) rest(j, a) = u(-0.5, 0.5);
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) ref(t, j, a) = u(-0.5, 0.5);
  // The same poses, each frame turned about the vertical through its root by its own yaw and
  // moved: the pose error is zero, the root-aligned error is not.
  for (index_t t = 0; t < T; ++t) {
    const double yaw = 0.3 + 0.4 * static_cast<double>(t), c = std::cos(yaw), s = std::sin(yaw);
    for (index_t j = 0; j < J; ++j) {
      const double x = ref(t, j, 0) - ref(t, 0, 0), z = ref(t, j, 2) - ref(t, 0, 2);
      turned(t, j, 0) = 2.0 + ref(t, 0, 0) + c * x + s * z;
      turned(t, j, 1) = ref(t, j, 1) + 0.1;
      turned(t, j, 2) = -1.0 + ref(t, 0, 2) - s * x + c * z;
    }
  }
  const Tensor<float, dynamic_shape<2>> contacts({T, J});
  const auto m = eval::motion_metrics(turned, ref, sk, rest, contacts);
  CHECK(m.nmpjpe_pose < 1e-12);
  CHECK(m.nmpjpe > 0.1);
  // Noise on top: the best yaw by least squares, found again by a fine search.
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) noisy(t, j, a) = turned(t, j, a) + u(-0.05, 0.05);
  const auto n = eval::motion_metrics(noisy, ref, sk, rest, contacts);
  double expect = 0;
  for (index_t t = 0; t < T; ++t) {
    double best_sq = 1e300, best_mean = 0;
    for (int k = 0; k < 200000; ++k) {
      const double yaw = 2 * M_PI * k / 200000.0, c = std::cos(yaw), s = std::sin(yaw);
      double sq = 0, sum = 0;
      for (index_t j = 0; j < J; ++j) {
        const double px = noisy(t, j, 0) - noisy(t, 0, 0), py = noisy(t, j, 1) - noisy(t, 0, 1), pz = noisy(t, j, 2) - noisy(t, 0, 2);
        const double dx = c * px + s * pz - (ref(t, j, 0) - ref(t, 0, 0)), dy = py - (ref(t, j, 1) - ref(t, 0, 1)),
                     dz = -s * px + c * pz - (ref(t, j, 2) - ref(t, 0, 2));
        sq += dx * dx + dy * dy + dz * dz;
        sum += std::sqrt(dx * dx + dy * dy + dz * dz);
      }
      if (sq < best_sq) {
        best_sq = sq;
        best_mean = sum;
      }
    }
    expect += best_mean;
  }
  expect /= static_cast<double>(T * J);
  CHECK(samor_test::close(n.nmpjpe_pose, expect, 1e-4));
  CHECK(n.nmpjpe_pose > 0.01);
  // A perfect prediction has none; the mean over clips averages it.
  const auto same = eval::motion_metrics(ref, ref, sk, rest, contacts);
  CHECK(same.nmpjpe_pose < 1e-12);
  eval::MetricsMean mm;
  mm.add(m);
  mm.add(n);
  CHECK(samor_test::close(mm.mean().nmpjpe_pose, 0.5 * (m.nmpjpe_pose + n.nmpjpe_pose), 1e-12));
}

// ---------------------------------------------------------------------------------------------
// Motion statistics (samor stats): each against a clip whose value is known in closed form.

#include <samor/eval/motion_statistics.hpp>
#include <samor/skeleton/canonical.hpp>

namespace {
// A three-joint rig: a root, a hinge 0.5 above it and a tip 0.5 above the hinge (the rest pose's
// extent is 1, so normalized units are file units). The root walks along +Z at `speed` (file
// units per second, facing +Z), the hinge swings the tip about X by amp * sin(2 pi f t)
// degrees. 20 fps.
std::pair<Skeleton, Motion> swinging_bone(index_t T, double speed, double amp, double f) {
  Skeleton sk = chain(3);
  sk.offsets[1] = Vec3{0, 0.5, 0};
  sk.offsets[2] = Vec3{0, 0.5, 0};
  Motion m;
  m.frame_time = 1.0 / 20;
  m.data = Tensor<double, dynamic_shape<2>>({T, sk.channel_count()});
  m.data.fill(0.0);
  for (index_t t = 0; t < T; ++t) {
    const double s = static_cast<double>(t) / 20;
    m.data(t, 1) = 1;              // the root's Yposition
    m.data(t, 2) = speed * s;      // its Zposition
    m.data(t, 7) = amp * std::sin(2 * 3.14159265358979323846 * f * s);  // the hinge's Xrotation
  }
  return {sk, m};
}
}  // namespace

TEST_CASE("metrics: the heading error per window against a loop over the windows", "[eval][metrics]") {
  Rng rng(7);
  for (index_t T : {5, 32, 70, 96}) {
    Tensor<float, dynamic_shape<3>> ref({T, 3, 13}), pred({T, 3, 13});
    fill_normal(ref, rng, 0.0, 0.05);
    pred = ref;
    for (index_t t = 0; t < T; ++t) pred(t, 0, 0) += static_cast<float>(0.01 + 0.002 * static_cast<double>(t % 7));
    for (index_t t = 0; t < T; ++t) pred(t, 1, 0) += 1.0f;  // other joints' dim 0 is not the facing: ignored
    const index_t w = 32;
    // Windows [0, 32), [32, 64), ...; the frames after the last whole one are left out, and a clip
    // shorter than a window is one run of all its frames.
    double sq = 0;
    index_t runs = 0;
    for (index_t t0 = 0; t0 + w <= T || (runs == 0 && t0 == 0); t0 += w) {
      double d = 0;
      for (index_t t = t0; t < std::min(T, t0 + w); ++t) d += double(pred(t, 0, 0)) - double(ref(t, 0, 0));
      sq += d * d;
      ++runs;
    }
    INFO("T " << T);
    CHECK(runs == std::max<index_t>(1, T / w));
    CHECK(eval::window_heading_error(pred, ref, w) == Approx(std::sqrt(sq / double(runs))).epsilon(1e-9));
    CHECK(eval::window_heading_error(ref, ref, w) == 0.0);
  }
  // A steady error of 0.01 rad a frame is 0.32 rad a window of 32.
  Tensor<float, dynamic_shape<3>> ref({64, 2, 13}), pred({64, 2, 13});
  for (index_t t = 0; t < 64; ++t) pred(t, 0, 0) = 0.01f;
  CHECK(eval::window_heading_error(pred, ref, 32) == Approx(0.32).epsilon(1e-5));
  CHECK_THROWS_AS(eval::window_heading_error(pred, ref, 0), error);
  Tensor<float, dynamic_shape<3>> other({63, 2, 13});
  CHECK_THROWS_AS(eval::window_heading_error(pred, other, 32), shape_error);
}

TEST_CASE("motion statistics: speeds, rotation from rest and periodicity of a swinging bone", "[eval][stats]") {
  const double pi = 3.14159265358979323846, amp = 20, f = 1.0, speed = 0.5;
  const index_t T = 200;  // 10 s, ten periods
  const auto [sk, m] = swinging_bone(T, speed, amp, f);
  const auto s = eval::motion_statistics(canonicalize(sk, m, 20.0)).values;
  namespace ms = eval::motion_stat;
  CHECK(s[ms::joints] == 3);
  CHECK(s[ms::seconds] == Approx(10.0));
  CHECK(s[ms::root_speed] == Approx(speed).epsilon(1e-9));
  CHECK(s[ms::root_speed_variation] == Approx(0).margin(1e-9));
  CHECK(s[ms::turn_rate] == Approx(0).margin(1e-12));
  CHECK(s[ms::root_height_range] == Approx(0).margin(1e-12));
  // Naive references from the angle a(t) alone: the hinge turns by a, the tip does not turn
  // against it; the tip sits at 0.5 (0, 1 + cos a, sin a) above the root, the hinge stays put.
  // Every joint statistic is a mean over the two joints below the root.
  double rest = 0, angular = 0, joint_speed = 0, mean_y = 0, mean_z = 0;
  auto tip = [&](index_t t) {
    const double a = m.data(t, 7) * pi / 180;
    return std::pair<double, double>{0.5 + 0.5 * std::cos(a), 0.5 * std::sin(a)};
  };
  for (index_t t = 0; t < T; ++t) {
    rest += std::abs(m.data(t, 7)) / static_cast<double>(T) / 2;
    mean_y += tip(t).first / static_cast<double>(T);
    mean_z += tip(t).second / static_cast<double>(T);
  }
  for (index_t t = 0; t + 1 < T; ++t) {
    angular += std::abs(m.data(t + 1, 7) - m.data(t, 7)) * pi / 180 * 20 / static_cast<double>(T - 1) / 2;
    joint_speed += std::hypot(tip(t + 1).first - tip(t).first, tip(t + 1).second - tip(t).second) * 20 / static_cast<double>(T - 1) / 2;
  }
  double spread = 0;
  for (index_t t = 0; t < T; ++t) spread += (std::pow(tip(t).first - mean_y, 2) + std::pow(tip(t).second - mean_z, 2)) / static_cast<double>(T);
  CHECK(s[ms::rest_rotation] == Approx(rest).epsilon(1e-9));
  CHECK(2 * rest == Approx(2 * amp / pi).epsilon(0.01));  // mean |amp sin| = 2 amp / pi
  CHECK(s[ms::angular_speed] == Approx(angular).epsilon(1e-6));  // acos of a trace near 3 keeps fewer digits
  CHECK(s[ms::joint_speed] == Approx(joint_speed).epsilon(1e-9));
  CHECK(s[ms::pose_range] == Approx(std::sqrt(spread) / 2).epsilon(1e-9));
  // The mean pose against the rest pose (the tip at (0, 1, 0)).
  CHECK(s[ms::rest_distance] == Approx(std::hypot(1 - mean_y, mean_z) / 2).epsilon(1e-9));
  // Period 1 s, inside the 0.4-2.5 s lags: the pose repeats exactly.
  CHECK(s[ms::periodicity] == Approx(1).epsilon(1e-9));
  // A smooth swing, 20 samples a period: |third difference| / |first| about (2 pi / 20)^2.
  CHECK(s[ms::jerk_ratio] > 0.05);
  CHECK(s[ms::jerk_ratio] < 0.15);

  // The root is the lowest joint, on the floor: it slides at the walking speed, too fast for the
  // contact label (0.01 a frame); standing still it is in contact in every frame.
  CHECK(s[ms::contact_fraction] == 0);
  CHECK(s[ms::planted_slide] == Approx(speed).epsilon(1e-9));
  {
    const auto [sk0, m0] = swinging_bone(T, 0.0, amp, f);
    const auto still = eval::motion_statistics(canonicalize(sk0, m0, 20.0)).values;
    CHECK(still[ms::contact_fraction] == 1);
    CHECK(still[ms::planted_slide] == 0);
    CHECK(std::isnan(still[ms::root_speed_variation]));  // a clip that does not travel
  }

  SECTION("a pace that changes and a swing that does not repeat") {
    auto [sk2, m2] = swinging_bone(T, speed, amp, f);
    for (index_t t = 0; t < T; ++t) {
      const double s2 = static_cast<double>(t) / 20;
      m2.data(t, 2) = speed * s2 + 0.3 * std::sin(2 * pi * 0.25 * s2);  // speeds up and slows down
      m2.data(t, 7) = amp * std::sin(2 * pi * 0.05 * s2 * s2);           // a chirp, 0 to 1 Hz: no period
    }
    const auto v = eval::motion_statistics(canonicalize(sk2, m2, 20.0)).values;
    CHECK(v[ms::root_speed_variation] > 0.3);
    CHECK(v[ms::periodicity] < 0.9);
  }
}

TEST_CASE("motion statistics: the Kolmogorov-Smirnov distance and quantiles", "[eval][stats]") {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  CHECK(eval::ks_distance({1, 2, 3}, {3, 2, 1}) == 0);
  CHECK(eval::ks_distance({1, 2, 3}, {4, 5}) == 1);
  CHECK(eval::ks_distance({1, 2, 3}, {2, 3, 4}) == Approx(1.0 / 3));
  CHECK(eval::ks_distance({1, 2, 3, nan}, {2, 3, 4}) == Approx(1.0 / 3));  // NaNs left out
  CHECK(eval::ks_distance({1, 1, 1, 2}, {1, 2, 2, 2}) == Approx(0.5));     // ties
  CHECK(std::isnan(eval::ks_distance({nan}, {1})));
  // Against a brute force over every threshold, on random samples.
  Rng rng(3);
  for (int trial = 0; trial < 20; ++trial) {
    std::vector<double> a, b;
    for (int i = 0; i < 17; ++i) a.push_back(std::floor(rng.uniform(0.0, 10.0)));
    for (int i = 0; i < 11; ++i) b.push_back(std::floor(rng.uniform(2.0, 12.0)));
    double brute = 0;
    for (double x = -1; x <= 13; x += 0.5) {
      double fa = 0, fb = 0;
      for (double v : a) fa += v <= x ? 1.0 / 17 : 0;
      for (double v : b) fb += v <= x ? 1.0 / 11 : 0;
      brute = std::max(brute, std::abs(fa - fb));
    }
    CHECK(eval::ks_distance(a, b) == Approx(brute).margin(1e-12));
  }
  CHECK(eval::finite_quantile({3, nan, 1, 2}, 0.5) == 2);
  CHECK(eval::finite_quantile({0, 10}, 0.25) == Approx(2.5));
  CHECK(std::isnan(eval::finite_quantile({nan}, 0.5)));
}
