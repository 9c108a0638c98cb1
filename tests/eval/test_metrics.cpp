// SPDX-License-Identifier: MIT
// Reconstruction metrics against naive references: the per-frame pose error nmpjpe_pose
// (root-aligned, best yaw) against a brute-force search over the yaw.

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
