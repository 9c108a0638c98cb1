// SPDX-License-Identifier: MIT
// Root-motion augmentation against finite differences of the motion it describes: decode the
// changed features, and every joint's velocity channel must be that motion's per-frame
// displacement in the facing frame, its contact label the codec's rule on that motion, the
// root's speed scaled and its direction and facing turned as asked, the pose untouched.

#include <cmath>
#include <vector>

#include "../test_util.hpp"

#include <samor/data.hpp>

using namespace samor;
using namespace samor::data;

namespace {

// Joint velocities (T-1, J, 3) of decoded positions, each in its frame's facing frame: the
// facing at t is the sum of the facing changes before t (decode_features' convention).
std::vector<Vec3> facing_frame_displacements(const Tensor<float, dynamic_shape<3>>& f) {
  const index_t T = f.extents()[0], J = f.extents()[1];
  const auto d = decode_features(f);
  std::vector<Vec3> out;
  double yaw = 0;
  for (index_t t = 0; t + 1 < T; ++t) {
    const Mat3 inv = axis_rotation(1, -yaw);
    for (index_t j = 0; j < J; ++j) {
      Vec3 g{};
      for (int a = 0; a < 3; ++a) g[static_cast<std::size_t>(a)] = d.positions(t + 1, j, a) - d.positions(t, j, a);
      out.push_back(inv * g);
    }
    yaw += f(t, 0, 0);
  }
  return out;
}

}  // namespace

TEST_CASE("root augmentation: velocities are the changed motion's finite differences, pose kept", "[data][augmentation]") {
  const auto clips = zoo_clips(12, 5);
  const index_t T = 24;
  int walking = 0;
  for (std::size_t ci = 0; ci < clips.size(); ++ci) {
    const MotionClip& clip = clips[ci];
    if (clip.frames() < T) continue;
    const Batch original = make_batch(clips, {{ci, 0}}, T);
    const index_t J = clip.joints();
    const Tensor<float, dynamic_shape<3>> before = slice(select(original.features, 0, 0), 1, 0, J).eval();  // (T, J, 13)
    for (const auto& [s, phi, delta] : std::vector<std::array<double, 3>>{{2.5, 0.3, 0.02}, {0.4, -0.35, -0.03}, {1, 0, 0}}) {
      INFO(clip.source << " s " << s << " phi " << phi << " delta " << delta);
      Batch b = original;
      change_root_path(b.features.data(), T, J, b.max_joints(), s, phi, delta, ContactOptions{});
      const Tensor<float, dynamic_shape<3>> after = slice(select(b.features, 0, 0), 1, 0, J).eval();
      // The pose: positions relative to the root and rotations in the facing frame, root height.
      double pose_change = 0;
      for (index_t t = 0; t < T; ++t) {
        pose_change = std::max(pose_change, std::abs(double(after(t, 0, 1)) - before(t, 0, 1)));
        for (index_t j = 0; j < J; ++j)
          for (int k = j == 0 ? 3 : 0; k < 9; ++k) pose_change = std::max(pose_change, std::abs(double(after(t, j, k)) - before(t, j, k)));
      }
      CHECK(pose_change == 0);
      // Root: facing change + delta, horizontal velocity scaled by s and turned by phi.
      double root_err = 0, speed = 0;
      for (index_t t = 0; t < T; ++t) {
        root_err = std::max(root_err, std::abs(double(after(t, 0, 0)) - (before(t, 0, 0) + delta)));
        const double c = std::cos(phi), sn = std::sin(phi), vx = s * before(t, 0, 9), vz = s * before(t, 0, 11);
        root_err = std::max(root_err, std::abs(after(t, 0, 9) - (c * vx + sn * vz)));
        root_err = std::max(root_err, std::abs(after(t, 0, 11) - (-sn * vx + c * vz)));
        root_err = std::max(root_err, std::abs(double(after(t, 0, 10)) - before(t, 0, 10)));
        speed += std::hypot(before(t, 0, 9), before(t, 0, 11));
      }
      CHECK(root_err < 1e-6);
      if (speed / T > 0.005 && s != 1) ++walking;
      // Every joint's velocity channel: the displacement of the decoded changed motion, in
      // the facing frame of its frame (the window's last frame has no next frame: not checked).
      const auto disp = facing_frame_displacements(after);
      double vel_err = 0, vel_scale = 0;
      for (index_t t = 0; t + 1 < T; ++t)
        for (index_t j = 0; j < J; ++j)
          for (int a = 0; a < 3; ++a) {
            const double want = disp[static_cast<std::size_t>(t * J + j)][static_cast<std::size_t>(a)];
            vel_err = std::max(vel_err, std::abs(after(t, j, 9 + a) - want));
            vel_scale = std::max(vel_scale, std::abs(want));
          }
      CHECK(vel_err < 1e-5 + 1e-4 * vel_scale);
      // Contacts: encode_features' rule (height and horizontal speed) on the changed motion.
      const auto d = decode_features(after);
      int wrong = 0;
      for (index_t t = 0; t + 1 < T; ++t)
        for (index_t j = 0; j < J; ++j) {
          const Vec3& v = disp[static_cast<std::size_t>(t * J + j)];
          const bool contact = d.positions(t, j, 1) <= ContactOptions{}.height && std::hypot(v[0], v[2]) <= ContactOptions{}.speed;
          wrong += contact != (after(t, j, 12) > 0.5f);
        }
      // Float rounding may flip a label sitting on a threshold, nothing more.
      CHECK(wrong <= 1);
      if (s == 1 && phi == 0 && delta == 0) CHECK(samor_test::identical(b.features, original.features));
    }
  }
  CHECK(walking >= 4);  // the speed change was checked on clips that move
}

TEST_CASE("root augmentation: probability, draws and validation", "[data][augmentation]") {
  const auto clips = zoo_clips(6, 9);
  std::vector<Window> w;
  for (std::size_t i = 0; i < clips.size(); ++i)
    for (int k = 0; k < 10; ++k) w.push_back({i, 0});
  const Batch original = make_batch(clips, w, 16);
  const auto changed_windows = [&](double p, std::uint64_t seed, Rng* out_rng = nullptr) {
    Batch b = original;
    Rng rng(seed);
    RootAugmentation aug;
    aug.probability = p;
    augment_root_motion(b, aug, rng);
    if (out_rng) *out_rng = rng;
    int changed = 0;
    const index_t per = 16 * b.max_joints() * feature_dim;
    for (index_t i = 0; i < b.size(); ++i)
      changed += !std::equal(b.features.data() + i * per, b.features.data() + (i + 1) * per, original.features.data() + i * per);
    return changed;
  };
  Rng untouched(3), after_off(0);
  CHECK(changed_windows(0, 3, &after_off) == 0);
  CHECK(after_off.state() == untouched.state());  // off draws nothing: old runs resume bit for bit
  CHECK(changed_windows(1, 3) == 60);
  const int half = changed_windows(0.5, 3);
  CHECK(half > 15);
  CHECK(half < 45);
  CHECK(changed_windows(0.5, 3) == half);  // deterministic in the generator
  RootAugmentation bad;
  bad.probability = 1.5;
  CHECK_THROWS_WITH(bad.validate(), Catch::Matchers::Contains("probability"));
  bad = RootAugmentation{};
  bad.speed_range = 0.5;
  CHECK_THROWS_WITH(bad.validate(), Catch::Matchers::Contains("speed_range"));
}
