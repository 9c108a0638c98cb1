// SPDX-License-Identifier: MIT
#pragma once
// BVH files samor exports, with the joint positions each is meant to carry: the input of the
// Blender import check (the hidden case [write_exports] of test_bvh_export.cpp writes them for Blender,
// tests/io/test_bvh_export.cpp compares them with the positions Blender computed).
//
// Two ways samor writes BVH: the procedural zoo's own channels (`samor zoo`), and IK from
// decoded positions back to each rig's channels (`samor reconstruct / transfer / generate`:
// features -> positions -> motion_from_positions -> write_bvh), with and without the decoded
// 6D rotations. The intended positions are in the file's own units and axes (what Blender
// reports with axis conversion off).

#include <filesystem>
#include <string>
#include <vector>

#include <samor/samor.hpp>

namespace samor::test {

struct ExportCase {
  std::string name;
  Skeleton skeleton;
  Motion motion;                                // what is written
  Tensor<double, dynamic_shape<3>> intended;    // (T, J, 3) file units and axes
};

/// First `frames` frames of a clip's features, decoded and turned back into `sk`'s channels.
inline ExportCase ik_export(const std::string& name, const Skeleton& sk, const Motion& m, bool use_rotations, index_t frames) {
  const data::MotionClip clip = data::make_clip(sk, m, name, "");
  const index_t T = std::min<index_t>(frames, clip.frames());
  const Tensor<float, dynamic_shape<3>> f = slice(clip.features, 0, 0, T).eval();  // (T, J, 13)
  const DecodedMotion d = decode_features(f, clip.frame.root_standing);
  IkOptions ik;
  ik.use_rotations = use_rotations;
  ExportCase c;
  c.name = name + (use_rotations ? "_ik_rot" : "_ik_pos");
  c.skeleton = sk;
  c.motion = motion_from_positions(sk, clip.frame, d, ik);
  // The decoded positions taken back to file units and axes, as motion_from_positions does.
  const Mat3 rot_t = transpose(clip.frame.rotation());
  const index_t J = sk.joint_count();
  c.intended = Tensor<double, dynamic_shape<3>>({T, J, 3});
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      const Vec3 q{d.positions(t, j, 0), d.positions(t, j, 1), d.positions(t, j, 2)};
      const Vec3 p = rot_t * (q * (1.0 / clip.frame.scale) + clip.frame.origin);
      for (int a = 0; a < 3; ++a) c.intended(t, j, a) = p[static_cast<std::size_t>(a)];
    }
  return c;
}

/// A zoo clip's own channels (first `frames` frames); intended = our forward kinematics.
inline ExportCase zoo_export(const std::string& name, const zoo::Clip& z, index_t frames) {
  ExportCase c;
  c.name = name;
  c.skeleton = z.character.skeleton;
  c.motion.frame_time = z.motion.frame_time;
  c.motion.data = slice(z.motion.data, 0, 0, std::min<index_t>(frames, z.motion.frames())).eval();  // (T, C)
  c.intended = forward_kinematics(c.skeleton, c.motion).positions;
  return c;
}

/// The cases: zoo clips of four families written directly, and IK exports of zoo and real
/// rigs (a CMU human, the dog with its body along +Z, the chicken with six channels on every
/// joint) where ../shared is present, else a CMU human of Debian's assimp-testmodels where that is.
inline std::vector<ExportCase> export_cases(const std::filesystem::path& shared_bvh_dir, index_t frames = 4) {
  std::vector<ExportCase> out;
  Rng rng(20261213);
  const auto quad = zoo::make_clip(zoo::Family::quadruped, zoo::MotionType::trot, rng);
  const auto bird = zoo::make_clip(zoo::Family::bird, zoo::MotionType::flap, rng);
  const auto snake = zoo::make_clip(zoo::Family::snake, zoo::MotionType::slither, rng);
  const auto hand = zoo::make_clip(zoo::Family::biped_fingers, zoo::MotionType::wave, rng);
  out.push_back(zoo_export("zoo_quadruped_trot", quad, frames));
  out.push_back(zoo_export("zoo_bird_flap", bird, frames));
  out.push_back(zoo_export("zoo_snake_slither", snake, frames));
  out.push_back(zoo_export("zoo_biped_fingers_wave", hand, frames));
  out.push_back(ik_export("zoo_quadruped_trot", quad.character.skeleton, quad.motion, false, frames));
  out.push_back(ik_export("zoo_bird_flap", bird.character.skeleton, bird.motion, true, frames));
  if (std::filesystem::is_directory(shared_bvh_dir)) {
    const std::vector<std::pair<std::string, std::string>> real = {
        {"human_cmu43", "human_cmu43/08_01_trimmed.bvh"},
        {"dog", "dog/Dog_example.bvh"},
        {"chicken", "chicken/Chicken_EggLaying.bvh"}};
    for (const auto& [name, rel] : real) {
      const io::BvhData d = io::read_bvh(shared_bvh_dir / rel);
      out.push_back(ik_export(name, d.skeleton, d.motion, false, frames));
      out.push_back(ik_export(name, d.skeleton, d.motion, true, frames));
    }
  } else if (const std::filesystem::path debian = "/usr/share/assimp/models/BVH"; std::filesystem::is_directory(debian)) {
    // Without ../shared, a real human from Debian's assimp-testmodels (BSD; CMU subject 1).
    const io::BvhData d = io::read_bvh(debian / "01_01.bvh");
    out.push_back(ik_export("debian_cmu_01_01", d.skeleton, d.motion, false, frames));
    out.push_back(ik_export("debian_cmu_01_01", d.skeleton, d.motion, true, frames));
  }
  return out;
}

}  // namespace samor::test
