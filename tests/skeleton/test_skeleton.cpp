// SPDX-License-Identifier: MIT
// Skeleton graph, canonical frame, resampling, the feature codec and its inverse,
// part slots and joint-name normalization, on synthetic rigs built here.

#include <cmath>

#include "../test_util.hpp"

#include <samor/skeleton.hpp>

using namespace samor;

namespace {

// A builder for synthetic rigs: joints with offsets (Y up, facing +Z, left = +x).
struct Rig {
  Skeleton sk;
  int add(const std::string& name, int parent, Vec3 off, bool root = false) {
    sk.names.push_back(name);
    sk.parents.push_back(parent);
    sk.offsets.push_back(off);
    if (root)
      sk.channels.push_back({Channel::x_position, Channel::y_position, Channel::z_position, Channel::z_rotation,
                             Channel::x_rotation, Channel::y_rotation});
    else
      sk.channels.push_back({Channel::z_rotation, Channel::x_rotation, Channel::y_rotation});
    return static_cast<int>(sk.names.size()) - 1;
  }
};

// A human in T-pose: hips at 1.0 m, legs down, spine up, arms along +-x.
Skeleton human() {
  Rig r;
  const int hips = r.add("Hips", -1, {0, 1.0, 0}, true);
  for (int side : {1, -1}) {
    const std::string s = side > 0 ? "Left" : "Right";
    const int up = r.add(s + "UpLeg", hips, {0.1 * side, -0.05, 0});
    const int leg = r.add(s + "Leg", up, {0, -0.45, 0});
    const int foot = r.add(s + "Foot", leg, {0, -0.45, 0.02});
    r.add(s + "ToeBase", foot, {0, -0.05, 0.12});
  }
  const int spine = r.add("Spine", hips, {0, 0.15, 0});
  const int chest = r.add("Chest", spine, {0, 0.2, 0});
  const int neck = r.add("Neck", chest, {0, 0.2, 0});
  r.add("Head", neck, {0, 0.15, 0.02});
  for (int side : {1, -1}) {
    const std::string s = side > 0 ? "Left" : "Right";
    const int sh = r.add(s + "Shoulder", chest, {0.05 * side, 0.15, 0});
    const int arm = r.add(s + "Arm", sh, {0.12 * side, 0, 0});
    const int fore = r.add(s + "ForeArm", arm, {0.28 * side, 0, 0});
    const int hand = r.add(s + "Hand", fore, {0.25 * side, 0, 0});
    r.add(s + "HandIndex1", hand, {0.08 * side, 0, 0.02});
    r.add(s + "HandPinky1", hand, {0.07 * side, 0, -0.02});
  }
  return r.sk;
}

// A dog: body along +z, legs down, a tail behind, a head ahead.
Skeleton dog() {
  Rig r;
  const int pelvis = r.add("pelvis", -1, {0, 0.5, 0}, true);
  const int s1 = r.add("spine1", pelvis, {0, 0.02, 0.2});
  const int chest = r.add("chest", s1, {0, 0.02, 0.2});
  const int neck = r.add("neck", chest, {0, 0.1, 0.1});
  r.add("head", neck, {0, 0.05, 0.12});
  int t = pelvis;
  for (int i = 0; i < 4; ++i) t = r.add("tail" + std::to_string(i), t, {0, 0.02, -0.1});
  for (int side : {1, -1})
    for (int front : {1, 0}) {
      const int at = front ? chest : pelvis;
      const std::string n = std::string(front ? "fore" : "hind") + (side > 0 ? "_l" : "_r");
      const int a = r.add(n + "_upper", at, {0.08 * side, -0.05, 0});
      const int b = r.add(n + "_lower", a, {0, -0.2, 0});
      r.add(n + "_paw", b, {0, -0.22, 0.02});
    }
  return r.sk;
}

// A motion of `frames` frames at 30 fps: walking forward along the character's facing
// with a yaw of `yaw_deg`, legs swinging.
Motion walk(const Skeleton& sk, int frames, double yaw_deg, double fps = 30.0) {
  Motion m;
  m.frame_time = 1.0 / fps;
  m.data = Tensor<double, dynamic_shape<2>>({frames, sk.channel_count()});
  const auto first = sk.channel_offsets();
  const double yaw = deg_to_rad(yaw_deg);
  for (int t = 0; t < frames; ++t) {
    const double s = 0.03 * t;
    m.data(t, 0) = std::sin(yaw) * s + 0.3;
    m.data(t, 1) = sk.offsets[0][1] + 0.01 * std::sin(0.5 * t);
    m.data(t, 2) = std::cos(yaw) * s - 0.2;
    m.data(t, 5) = yaw_deg;  // root Y rotation (channel order Z X Y)
    for (index_t j = 1; j < sk.joint_count(); ++j)
      m.data(t, first[static_cast<std::size_t>(j)] + 1) = 20.0 * std::sin(0.3 * t + 0.7 * static_cast<double>(j));
  }
  return m;
}

}  // namespace

TEST_CASE("skeleton graph: hops clipped at 5 and edge types", "[skeleton][graph]") {
  const Skeleton sk = human();
  const SkeletonGraph g = build_graph(sk);
  const int hips = sk.find("Hips"), lleg = sk.find("LeftLeg"), lup = sk.find("LeftUpLeg"), rup = sk.find("RightUpLeg");
  const int lhand = sk.find("LeftHand"), rtoe = sk.find("RightToeBase"), head = sk.find("Head");
  CHECK(g.hops(hips, hips) == 0);
  CHECK(g.hops(lup, lleg) == 1);
  CHECK(g.hops(lup, rup) == 2);
  CHECK(g.hops(lhand, rtoe) == 5);  // 9 edges apart, clipped
  CHECK(static_cast<EdgeType>(g.edge_types(lleg, lup)) == EdgeType::parent);
  CHECK(static_cast<EdgeType>(g.edge_types(lup, lleg)) == EdgeType::child);
  CHECK(static_cast<EdgeType>(g.edge_types(lup, rup)) == EdgeType::sibling);
  CHECK(static_cast<EdgeType>(g.edge_types(lhand, head)) == EdgeType::end_effector);
  CHECK(static_cast<EdgeType>(g.edge_types(head, lhand)) == EdgeType::other);
  CHECK(static_cast<EdgeType>(g.edge_types(head, head)) == EdgeType::self);
  CHECK(g.adjacency(lup, hips) == 1);
  CHECK(g.adjacency(lleg, hips) == 0);
  CHECK(g.bias_index(lup, lleg) == 1 * edge_type_count + 2);
  for (index_t i = 0; i < g.joints; ++i)
    for (index_t j = 0; j < g.joints; ++j) CHECK(g.hops(i, j) == g.hops(j, i));
}

TEST_CASE("canonical frame: scale, floor, origin, facing and Z-up do not matter", "[skeleton][canonical]") {
  const Skeleton sk = human();
  const Motion m = walk(sk, 40, 0.0);
  const CanonicalClip ref = canonicalize(sk, m, 30.0);
  CHECK(ref.frame.up_axis == 1);
  // Lowest joint of the clip on the floor, root above the origin at frame 0.
  double miny = 1e9;
  for (index_t t = 0; t < 40; ++t)
    for (index_t j = 0; j < sk.joint_count(); ++j) miny = std::min(miny, ref.positions(t, j, 1));
  CHECK(std::abs(miny) < 1e-12);
  CHECK(std::abs(ref.positions(0, 0, 0)) < 1e-12);
  CHECK(std::abs(ref.positions(0, 0, 2)) < 1e-12);
  // Rest-pose extent 1: the height (1.7 m) is the largest extent of this rig.
  const auto rest = rest_positions(sk);
  const double height = rest(sk.find("Head"), 1) - rest(sk.find("LeftToeBase"), 1);
  CHECK(samor_test::close(height, 1.7, 1e-12));
  CHECK(samor_test::close(ref.frame.scale, 1.0 / height, 1e-12));

  // The same character 10x larger, turned by 70 degrees, in a Z-up file.
  Skeleton big = sk;
  const Mat3 to_zup{{{1, 0, 0}, {0, 0, -1}, {0, 1, 0}}};  // Y-up -> Z-up
  for (auto& o : big.offsets) o = to_zup * (o * 10.0);
  Motion m2 = walk(sk, 40, 70.0);
  // Root: positions scaled and turned; rotation: the yaw of 70 degrees about the file's
  // up axis, C R_y(70) C^T, as Z X Y Euler angles.
  for (index_t t = 0; t < 40; ++t) {
    const Vec3 p = to_zup * (Vec3{m2.data(t, 0), m2.data(t, 1), m2.data(t, 2)} * 10.0);
    for (int a = 0; a < 3; ++a) m2.data(t, a) = p[static_cast<std::size_t>(a)];
    const Mat3 r = to_zup * axis_rotation(1, deg_to_rad(70.0)) * transpose(to_zup);
    const Vec3 e = matrix_to_euler({2, 0, 1}, r);
    m2.data(t, 3) = e[0];
    m2.data(t, 4) = e[1];
    m2.data(t, 5) = e[2];
  }
  // Child rotations would need the same conjugation; keep them at zero in both clips
  // (a rigid walk of the rest pose).
  Motion rigid1 = walk(sk, 40, 0.0), rigid2 = m2;
  for (index_t t = 0; t < 40; ++t)
    for (index_t c = 6; c < sk.channel_count(); ++c) rigid1.data(t, c) = rigid2.data(t, c) = 0.0;
  const CanonicalClip a = canonicalize(sk, rigid1, 30.0);
  const CanonicalClip b = canonicalize(big, rigid2, 30.0);
  {
    const Pose pb = forward_kinematics(big, rigid2);
    Tensor<double, dynamic_shape<2>> f0({big.joint_count(), 3});
    for (index_t j = 0; j < big.joint_count(); ++j)
      for (int k = 0; k < 3; ++k) f0(j, k) = pb.positions(0, j, k);
    const auto fs = feet_scores(f0, big);
    INFO("feet scores y " << fs[1] << " z " << fs[2] << " frame-0 cue " << detect_up_axis(f0, big));
    CHECK(b.frame.up_axis == 2);
  }
  samor_test::require_close(b.positions, a.positions, 1e-9);
}

TEST_CASE("resampling to 20 fps keeps the motion", "[skeleton][canonical]") {
  const Skeleton sk = human();
  const Motion m = walk(sk, 61, 30.0, 60.0);  // 1 s at 60 fps
  const Motion r = resample(sk, m, 20.0);
  REQUIRE(r.frames() == 21);
  CHECK(samor_test::close(r.fps(), 20.0, 1e-12));
  const Pose pm = forward_kinematics(sk, m), pr = forward_kinematics(sk, r);
  for (index_t t = 0; t < 21; ++t)  // every third source frame is hit exactly
    for (index_t j = 0; j < sk.joint_count(); ++j)
      for (int a = 0; a < 3; ++a) CHECK(samor_test::close(pr.positions(t, j, a), pm.positions(3 * t, j, a), 1e-9));
  const Motion half = resample(sk, m, 120.0);  // upsampling interpolates between frames
  REQUIRE(half.frames() == 121);
  const Pose ph = forward_kinematics(sk, half);
  CHECK(samor_test::close(ph.positions(2, 5, 0), pm.positions(1, 5, 0), 1e-9));
  CHECK_THROWS_AS(resample(sk, m, 0.0), samor::error);
  // A small file must not make the program allocate without bound: a frame time above 1 s, or
  // more than max_resampled_frames frames after resampling, is refused before any allocation;
  // 1e30 s (an integer overflow once) as well.
  Motion slow = m;
  slow.frame_time = 100;  // 61 frames: 120 k frames at 20 fps
  CHECK_THROWS_WITH(resample(sk, slow, 20.0), Catch::Matchers::Contains("more than 1.000000 s"));
  slow.frame_time = 1e30;
  CHECK_THROWS_WITH(resample(sk, slow, 20.0), Catch::Matchers::Contains("fewer than one frame per second"));
  CHECK_THROWS_WITH(resampled_frame_count(2, 1.0, 1e7), Catch::Matchers::Contains("more than the limit of 1048576"));
  CHECK(resampled_frame_count(61, 1.0 / 60, 20.0) == 21);
}

TEST_CASE("features invert: features -> positions match the canonical positions", "[skeleton][features]") {
  for (const Skeleton& sk : {human(), dog()}) {
    Motion m = walk(sk, 50, 35.0);
    for (index_t t = 0; t < 50; ++t) m.data(t, 5) = 35.0 + 1.5 * t;  // turning
    const CanonicalClip c = canonicalize(sk, m, 20.0);
    const auto f = encode_features(c);
    REQUIRE(f.extents() == extents_t<3>{c.positions.extents()[0], sk.joint_count(), feature_dim});
    const DecodedMotion d = decode_features(f);
    samor_test::require_close(d.positions, c.positions, 1e-4);
    // The local rotations come back from the 6D part.
    const index_t J = sk.joint_count();
    for (index_t t = 0; t < c.positions.extents()[0]; t += 7)
      for (index_t j = 1; j < J; ++j)
        for (int r = 0; r < 3; ++r)
          for (int k = 0; k < 3; ++k)
            CHECK(std::abs(d.rotations[static_cast<std::size_t>(t * J + j)][r][k] -
                           c.local_rotations[static_cast<std::size_t>(t * J + j)][r][k]) < 1e-5);
  }
}

// A root authored turned (LAFAN's hips roll 85 degrees about their +Z in a bind pose with the
// bones along one axis) reads as the same rig's root authored plain: the root's rotation
// feature is relative to the rig's standing root (CanonicalFrame::root_standing, from the
// mean pose there), and decoding with it gives the root's canonical rotation back exactly.
TEST_CASE("features: a root authored turned reads as the plain rig's root", "[skeleton][features]") {
  for (const Skeleton& sk : {human(), dog()}) {
    Motion m = walk(sk, 50, 35.0);
    std::vector<Mat3> frames = flat_bind_frames(sk);
    const auto flat = reexpress(sk, m, frames);
    frames[0] = axis_rotation(2, 85.0 * std::numbers::pi / 180);  // about the root's +Z: its facing stays
    const auto turned = reexpress(sk, m, frames);
    REQUIRE(flat);
    REQUIRE(turned);
    const CanonicalClip plain = canonicalize_rig(flat->first, flat->second, 20.0, RigFacing::root_z);
    const CanonicalClip c = canonicalize_rig(turned->first, turned->second, 20.0, RigFacing::root_z);
    double off_identity = 0;
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 3; ++k) off_identity = std::max(off_identity, std::abs(c.frame.root_standing[r][k] - (r == k ? 1.0 : 0.0)));
    CHECK(off_identity > 0.5);  // the turn was found
    const auto fp = encode_features(plain), ft = encode_features(c);
    REQUIRE(fp.extents() == ft.extents());
    const index_t T = fp.extents()[0], J = sk.joint_count();
    double root_diff = 0, pos_diff = 0;
    for (index_t t = 0; t < T; ++t) {
      for (int k = 3; k < 9; ++k) root_diff = std::max(root_diff, double(std::abs(ft(t, 0, k) - fp(t, 0, k))));
      for (index_t j = 1; j < J; ++j)
        for (int k = 0; k < 3; ++k) pos_diff = std::max(pos_diff, double(std::abs(ft(t, j, k) - fp(t, j, k))));
    }
    CHECK(pos_diff < 1e-4);   // the same motion in the same facing frames
    CHECK(root_diff < 1e-4);  // the 85-degree roll is gone (it moves the 6D by about 1.4)
    const DecodedMotion d = decode_features(ft, c.frame.root_standing);
    // The decode integrates the facing from 0, as the canonical frame faces +Z at frame 0.
    double rot_err = 0;
    for (index_t t = 0; t < T; t += 7)
      for (int r = 0; r < 3; ++r)
        for (int k = 0; k < 3; ++k)
          rot_err = std::max(rot_err, std::abs(d.rotations[static_cast<std::size_t>(t * J)][r][k] -
                                               c.global_rotations[static_cast<std::size_t>(t * J)][r][k]));
    CHECK(rot_err < 1e-4);
  }
}

TEST_CASE("foot contact marks planted feet only", "[skeleton][features]") {
  const Skeleton sk = human();
  Motion m = walk(sk, 30, 0.0);
  for (index_t t = 0; t < 30; ++t)
    for (index_t c = 6; c < sk.channel_count(); ++c) m.data(t, c) = 0.0;
  for (index_t t = 0; t < 30; ++t) m.data(t, 2) = 0.0;  // standing still
  const auto f = encode_features(canonicalize(sk, m, 30.0));
  const int toe = sk.find("LeftToeBase"), head = sk.find("Head");
  CHECK(f(10, toe, 12) == 1.0f);
  CHECK(f(10, head, 12) == 0.0f);
  Motion moving = walk(sk, 30, 0.0);
  for (index_t t = 0; t < 30; ++t)
    for (index_t c = 6; c < sk.channel_count(); ++c) moving.data(t, c) = 0.0;
  for (index_t t = 0; t < 30; ++t) moving.data(t, 2) = 0.2 * t;  // sliding fast
  const auto g = encode_features(canonicalize(sk, moving, 30.0));
  CHECK(g(10, toe, 12) == 0.0f);
}

TEST_CASE("part slots of synthetic rigs", "[skeleton][parts]") {
  const Skeleton h = human();
  const PartSlots ph = part_slots(h);
  auto slot = [&](const Skeleton& sk, const PartSlots& p, const char* name) {
    const int j = sk.find(name);
    REQUIRE(j >= 0);
    return p.hard[static_cast<std::size_t>(j)];
  };
  CHECK(slot(h, ph, "Hips") == PartSlot::root);
  CHECK(slot(h, ph, "Spine") == PartSlot::spine);
  CHECK(slot(h, ph, "Chest") == PartSlot::spine);
  CHECK(slot(h, ph, "Neck") == PartSlot::head);
  CHECK(slot(h, ph, "Head") == PartSlot::head);
  CHECK(slot(h, ph, "LeftForeArm") == PartSlot::front_left);
  CHECK(slot(h, ph, "RightHandPinky1") == PartSlot::front_right);
  CHECK(slot(h, ph, "LeftShoulder") == PartSlot::front_left);
  CHECK(slot(h, ph, "LeftToeBase") == PartSlot::hind_left);
  CHECK(slot(h, ph, "RightLeg") == PartSlot::hind_right);
  CHECK_FALSE(ph.present(PartSlot::tail));
  const Skeleton d = dog();
  const PartSlots pd = part_slots(d);
  CHECK(slot(d, pd, "head") == PartSlot::head);
  CHECK(slot(d, pd, "tail3") == PartSlot::tail);
  CHECK(slot(d, pd, "fore_l_paw") == PartSlot::front_left);
  CHECK(slot(d, pd, "fore_r_lower") == PartSlot::front_right);
  CHECK(slot(d, pd, "hind_l_paw") == PartSlot::hind_left);
  CHECK(slot(d, pd, "hind_r_upper") == PartSlot::hind_right);
  for (index_t j = 0; j < d.joint_count(); ++j) {
    float s = 0;
    for (int k = 0; k < part_slot_count; ++k) s += pd.labels(j, k);
    CHECK(s == Approx(1.0f));
  }
  // The names play no part: renaming every joint changes nothing.
  Skeleton anon = d;
  for (std::size_t j = 0; j < anon.names.size(); ++j) anon.names[j] = "j" + std::to_string(j);
  CHECK(part_slots(anon).hard == pd.hard);
  CHECK(part_slot_from_name("hind_left") == PartSlot::hind_left);
  CHECK_THROWS_AS(part_slot_from_name("wing"), samor::error);
}

TEST_CASE("a fore foot is the front of a foot on a leg, a front foot on a foreleg", "[skeleton][parts][names]") {
  // pybvh's 60-joint human has RightFoot -> RightForeFoot: "fore" there is the front of the foot,
  // not a front limb. A quadruped's LeftForeFoot below its foreleg is a front foot.
  Skeleton h = human();
  for (auto& n : h.names)
    if (n == "LeftToeBase" || n == "RightToeBase") n = n.substr(0, n.size() - 7) + "ForeFoot";
  const PartSlots ph = part_slots(h);
  CHECK(ph.hard[static_cast<std::size_t>(h.find("LeftForeFoot"))] == PartSlot::hind_left);
  CHECK(ph.hard[static_cast<std::size_t>(h.find("RightForeFoot"))] == PartSlot::hind_right);
  CHECK(name_slot_hint(normalize_joint_name("RightForeFoot")).fore_foot);
  CHECK_FALSE(name_slot_hint(normalize_joint_name("RightForeArm")).fore_foot);
  Skeleton d = dog();
  for (auto& n : d.names)
    if (n == "fore_l_paw") n = "LeftForeFoot";
  const PartSlots pd = part_slots(d);
  CHECK(pd.hard[static_cast<std::size_t>(d.find("LeftForeFoot"))] == PartSlot::front_left);
}

TEST_CASE("joint names normalize to word pieces and a side", "[skeleton][names]") {
  struct Case {
    const char* raw;
    const char* text;
  };
  const Case cases[] = {{"mixamorig:LeftForeArm", "left fore arm"}, {"mixamorig7:Hips", "hips"},
                        {"Bip01 L Forearm", "left forearm"},       {"wing_L1", "left wing 1"},
                        {"l_elbow", "left elbow"},                 {"DEF-thigh.L", "left thigh"},
                        {"ORG_spine.003", "spine 3"},              {"BN_Tail_01", "tail 1"},
                        {"RightHandIndex1", "right hand index 1"}, {"Bip001 R Calf", "right calf"},
                        {"_LeftShoulder", "left shoulder"},        {"hand_r", "right hand"},
                        {"LToeBase", "left toe base"},             {"Chest2", "chest 2"},
                        {"R", "r"},                                {"Neck", "neck"}};
  for (const auto& c : cases) {
    INFO(c.raw);
    CHECK(normalize_joint_name(c.raw).text() == c.text);
  }
  CHECK(normalize_joint_name("RightArm").side == NameSide::right);
  CHECK(normalize_joint_name("Spine").side == NameSide::none);
}

TEST_CASE("a compile-time skeleton works with the run-time algorithms", "[skeleton][static]") {
  // hips -> spine -> head, hips -> left leg, hips -> right leg
  StaticSkeleton<-1, 0, 1, 0, 0> rig;
  STATIC_REQUIRE(decltype(rig)::joint_count == 5);
  STATIC_REQUIRE(decltype(rig)::parents[4] == 0);
  rig.names = {"hips", "spine", "head", "leg_l", "leg_r"};
  rig.offsets = {Vec3{0, 1, 0}, Vec3{0, 0.3, 0}, Vec3{0, 0.3, 0}, Vec3{0.1, -0.9, 0}, Vec3{-0.1, -0.9, 0}};
  const auto rest = rest_positions(rig);  // converts to Skeleton
  CHECK(rest(2, 1) == Approx(1.6));
  const SkeletonGraph g = build_graph(rig);
  CHECK(g.hops(3, 4) == 2);
  const PartSlots p = part_slots(rig);
  CHECK(p.hard[3] == PartSlot::hind_left);
  CHECK(p.hard[2] == PartSlot::head);
}

TEST_CASE("IK writes the rig's own bone lengths where every joint has position channels", "[skeleton][ik]") {
  // The chicken's way: 6 channels on every joint, the position channels as the OFFSET, and a
  // bone of length 0 under the root (Hips -> Bip01_Pelvis).
  const std::vector<Channel> six{Channel::x_position, Channel::y_position, Channel::z_position,
                                 Channel::z_rotation, Channel::x_rotation, Channel::y_rotation};
  Skeleton sk;
  auto add = [&](const std::string& name, int parent, Vec3 off) {
    sk.names.push_back(name);
    sk.parents.push_back(parent);
    sk.offsets.push_back(off);
    sk.channels.push_back(six);
    return static_cast<int>(sk.names.size()) - 1;
  };
  const int hips = add("Hips", -1, {0, 1.0, 0});
  const int pelvis = add("Pelvis", hips, {0, 0, 0});
  const int spine = add("Spine", pelvis, {0, 0.2, 0});
  add("Head", spine, {0, 0.3, 0.05});
  int leg = -1, foot = -1;  // the left shin: LeftLeg -> LeftFoot
  for (int side : {1, -1}) {
    const int up = add(side > 0 ? "LeftUpLeg" : "RightUpLeg", pelvis, {0.1 * side, -0.05, 0});
    const int knee = add(side > 0 ? "LeftLeg" : "RightLeg", up, {0, -0.45, 0});
    const int ankle = add(side > 0 ? "LeftFoot" : "RightFoot", knee, {0, -0.45, 0.05});
    if (side > 0) leg = knee, foot = ankle;
  }
  const index_t J = sk.joint_count(), frames = 12;
  Motion m;
  m.frame_time = 1.0 / 20.0;
  m.data = Tensor<double, dynamic_shape<2>>({frames, sk.channel_count()});
  for (index_t t = 0; t < frames; ++t)
    for (index_t j = 0; j < J; ++j) {
      for (int a = 0; a < 3; ++a) m.data(t, 6 * j + a) = sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)];
      m.data(t, 6 * j + 4) = 25.0 * std::sin(0.4 * static_cast<double>(t) + static_cast<double>(j));  // X rotation
    }
  m.data(5, 6 * 2 + 1) = 0.9;  // one frame's Spine channel off its OFFSET (0.2): the median ignores it
  const CanonicalClip c = canonicalize(sk, m, 20.0);
  const index_t T = c.positions.extents()[0];
  // Decoded positions with every bone 25 % too long and the pelvis 0.2 off the hips.
  DecodedMotion d;
  d.positions = Tensor<double, dynamic_shape<3>>({T, J, 3});
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) {
        const int p = sk.parents[static_cast<std::size_t>(j)];
        d.positions(t, j, a) = p < 0 ? c.positions(t, j, a) : d.positions(t, p, a) + 1.25 * (c.positions(t, j, a) - c.positions(t, p, a));
      }
  for (index_t t = 0; t < T; ++t) d.positions(t, pelvis, 1) += 0.2;
  auto written = [&](const IkOptions& ik) {  // (T, J, 3): FK of what IK writes, in the canonical frame
    const Pose pose = forward_kinematics(sk, motion_from_positions(sk, c.frame, d, ik));
    Tensor<double, dynamic_shape<3>> q({T, J, 3});
    const Mat3 rot = c.frame.rotation();
    for (index_t t = 0; t < T; ++t)
      for (index_t j = 0; j < J; ++j) {
        const Vec3 v = rot * Vec3{pose.positions(t, j, 0), pose.positions(t, j, 1), pose.positions(t, j, 2)};
        for (int a = 0; a < 3; ++a)
          q(t, j, a) = (v[static_cast<std::size_t>(a)] - c.frame.origin[static_cast<std::size_t>(a)]) * c.frame.scale;
      }
    return q;
  };
  auto length = [](const Tensor<double, dynamic_shape<3>>& p, index_t t, index_t j, index_t k) {
    return std::hypot(p(t, j, 0) - p(t, k, 0), p(t, j, 1) - p(t, k, 1), p(t, j, 2) - p(t, k, 2));
  };
  // The rig's offsets: the median of each position channel over the frames.
  const auto offsets = rig_channel_offsets(sk, m);
  REQUIRE(static_cast<index_t>(offsets.size()) == J);
  CHECK(offsets[static_cast<std::size_t>(spine)][1] == 0.2);
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) CHECK(offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)] == sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)]);
  // Given them, every bone is as long as the rig's, the pelvis stays on the hips, and a chain
  // bone points where the decoded one does (from the decoded parent joint).
  IkOptions rig_lengths{.use_rotations = false, .channel_offsets = offsets};
  const auto q = written(rig_lengths);
  for (index_t t = 0; t < T; ++t) {
    for (index_t j = 1; j < J; ++j) {
      const index_t p = sk.parents[static_cast<std::size_t>(j)];
      CHECK(length(q, t, j, p) == Approx(norm(sk.offsets[static_cast<std::size_t>(j)]) * c.frame.scale).margin(1e-9));
    }
    CHECK(length(q, t, pelvis, hips) < 1e-9);
    for (int a = 0; a < 3; ++a) CHECK(q(t, hips, a) == Approx(d.positions(t, hips, a)).margin(1e-9));
    for (int a = 0; a < 3; ++a)
      CHECK((q(t, foot, a) - q(t, leg, a)) / length(q, t, foot, leg) ==
            Approx((d.positions(t, foot, a) - d.positions(t, leg, a)) / length(d.positions, t, foot, leg)).margin(1e-9));
  }
  // Without them, the decoded offsets are written: FK gives the decoded positions back.
  samor_test::require_close(written(IkOptions{.use_rotations = false}), d.positions, 1e-9);
  // Bad input.
  CHECK_THROWS_AS(motion_from_positions(sk, c.frame, d, IkOptions{.use_rotations = false, .channel_offsets = {Vec3{0, 0, 0}}}), shape_error);
  Motion short_rows = m;
  short_rows.data = Tensor<double, dynamic_shape<2>>({2, 5});
  CHECK_THROWS_AS(rig_channel_offsets(sk, short_rows), shape_error);
}
