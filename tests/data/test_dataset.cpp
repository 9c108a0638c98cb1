// SPDX-License-Identifier: MIT
// The dataset layer: every curation rule rejects a crafted clip with its reason and keeps a
// good one, exact duplicates go; character ids follow the rig; a temporary BVH tree and the
// shared BVH directory load with a report (parse errors with their line, the 1-joint object,
// rest poses too short, rigs too large); zoo clips pass curation; splits by character share
// no character and are deterministic; windows and padded batches; normalization statistics.

#include <algorithm>
#include <bit>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <unistd.h>

#include "../test_util.hpp"

#include <samor/data.hpp>
#include <samor/io/bvh.hpp>

using namespace samor;
using namespace samor::data;
namespace fs = std::filesystem;
using Catch::Matchers::Contains;
using Catch::Matchers::StartsWith;

namespace {

const fs::path shared_bvh_dir = fs::path(SAMOR_SHARED_DIR) / "data" / "bvh";

/// A small biped-like rig: root, spine chain, head, two legs, extra head-chain joints beyond 5
/// (joints < 5 drop the legs first). Root: 6 channels; others: ZXY rotations; `flying`
/// (>= 0) gives that joint position channels too.
Skeleton rig(int joints, int flying = -1, double scale = 1.0, std::string prefix = "j_") {
  Skeleton sk;
  auto add = [&](const std::string& name, int parent, Vec3 off) {
    sk.names.push_back(prefix + name);
    sk.parents.push_back(parent);
    sk.offsets.push_back(off * scale);
    sk.channels.push_back({Channel::z_rotation, Channel::x_rotation, Channel::y_rotation});
  };
  add("hips", -1, {0, 0, 0});
  sk.channels[0] = {Channel::x_position, Channel::y_position, Channel::z_position,
                    Channel::z_rotation, Channel::x_rotation, Channel::y_rotation};
  if (joints > 1) add("spine", 0, {0, 0.5, 0});
  if (joints > 2) add("head", 1, {0, 0.4, 0.05});
  if (joints > 3) add("leftLeg", 0, {0.2, -0.9, 0});
  if (joints > 4) add("rightLeg", 0, {-0.2, -0.9, 0});
  for (int j = 5; j < joints; ++j) add("extra" + std::to_string(j), j == 5 ? 2 : j - 1, {0, 0.05, 0.02});
  if (flying >= 0)
    sk.channels[static_cast<std::size_t>(flying)].insert(sk.channels[static_cast<std::size_t>(flying)].begin(),
                                                         {Channel::x_position, Channel::y_position, Channel::z_position});
  for (int j : sk.leaves()) sk.end_sites.push_back({j, Vec3{0, 0.1, 0} * scale});
  return sk;
}

/// T frames at 20 fps: the root walks along +Z and bobs, the legs swing; `still` keeps every
/// frame equal to frame 0; `fly_at` moves the flying joint 40 units away in that frame.
Motion walk(const Skeleton& sk, index_t T, bool still = false, int flying = -1, index_t fly_at = -1,
            double scale = 1.0) {
  Motion m;
  m.frame_time = 1.0 / 20;
  m.data = Tensor<double, dynamic_shape<2>>({T, sk.channel_count()});
  const auto first = sk.channel_offsets();
  for (index_t t = 0; t < T; ++t) {
    const double u = still ? 0.0 : static_cast<double>(t);
    m.data(t, 0) = 0.01 * u * scale;
    m.data(t, 1) = (0.95 + 0.02 * std::sin(0.5 * u)) * scale;
    m.data(t, 2) = 0.06 * u * scale;
    m.data(t, 5) = 5 * std::sin(0.1 * u);  // root yaw
    for (index_t j = 1; j < sk.joint_count(); ++j) {
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      const index_t c0 = first[static_cast<std::size_t>(j)];
      std::size_t k = 0;
      if (ch.size() == 6) {  // position channels first: the offset, or far away
        const Vec3 off = sk.offsets[static_cast<std::size_t>(j)];
        for (int a = 0; a < 3; ++a) m.data(t, c0 + a) = off[static_cast<std::size_t>(a)] + (t == fly_at ? 40.0 * scale : 0.0);
        k = 3;
      }
      const double swing = (j % 2 ? 1 : -1) * 25 * std::sin(0.4 * u);
      m.data(t, c0 + static_cast<index_t>(k) + 1) = swing;  // Xrotation
    }
  }
  (void)flying;
  return m;
}

MotionClip clip_of(int joints, index_t T, std::string source = "synthetic/good.bvh", bool still = false,
                   int flying = -1, index_t fly_at = -1) {
  const Skeleton sk = rig(joints, flying);
  return make_clip(sk, walk(sk, T, still, flying, fly_at), std::move(source), "a test rig walks");
}

/// A fresh directory under the system temp dir, removed at the end.
struct TempDir {
  fs::path path;
  TempDir() {
    static int counter = 0;
    path = fs::temp_directory_path() / ("samor_data_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
};

const Skipped* find_skipped(const LoadReport& r, const std::string& source) {
  for (const auto& s : r.skipped)
    if (s.source == source) return &s;
  return nullptr;
}
const MotionClip* find_clip(const std::vector<MotionClip>& clips, const std::string& source) {
  for (const auto& c : clips)
    if (c.source == source) return &c;
  return nullptr;
}

}  // namespace

TEST_CASE("make_clip: shapes, rest anchor, names, graph, part slots", "[data][clip]") {
  const MotionClip c = clip_of(9, 40);
  REQUIRE(c.features.extents() == extents_t<3>{40, 9, 13});
  REQUIRE(c.rest.extents() == extents_t<2>{9, 3});
  REQUIRE(c.first_pose.extents() == extents_t<2>{9, 3});
  REQUIRE(c.slots.labels.extents() == extents_t<2>{9, 8});
  REQUIRE(c.graph.hops.extents() == extents_t<2>{9, 9});
  REQUIRE(c.names.size() == 9);
  CHECK(c.names[3].side == NameSide::left);
  CHECK(c.caption == "a test rig walks");
  CHECK(c.frame.fps == 20);
  // first_pose is frame 0 of the canonical positions: root at the origin of the floor plane,
  // the lowest joint of the clip at y >= 0, extent 1.
  CHECK(std::abs(c.first_pose(0, 0)) < 1e-6);
  CHECK(std::abs(c.first_pose(0, 2)) < 1e-6);
  float lo = 1e9f, hi = -1e9f;
  for (index_t j = 0; j < 9; ++j) {
    lo = std::min(lo, c.first_pose(j, 1));
    hi = std::max(hi, c.first_pose(j, 1));
  }
  CHECK(lo >= -1e-6f);
  CHECK(hi - lo == Approx(1.0).epsilon(0.05));
  // The root row of the features carries the root height, equal to frame 0's.
  CHECK(c.features(0, 0, 1) == Approx(c.first_pose(0, 1)).margin(1e-6));
  // Non-root rows 0..2 are root-relative positions: equal to first_pose - first_pose(root)
  // (facing +Z at frame 0).
  for (index_t j = 1; j < 9; ++j)
    for (int a = 0; a < 3; ++a) CHECK(c.features(0, j, a) == Approx(c.first_pose(j, a) - c.first_pose(0, a)).margin(1e-5));
  // The anchor (rest) is the rig's rest pose, which stands: the OFFSETs' pose scaled by the
  // canonical scale (Y up, the root unrotated faces +Z: no turn), root above the origin, its
  // lowest joint on the floor. The same for a clip of the same rig doing something else.
  const Skeleton sk = rig(9, -1);
  const auto offsets_pose = rest_positions(sk);  // (9, 3) file units
  float rest_lo = 1e9f;
  for (index_t j = 0; j < 9; ++j) {
    rest_lo = std::min(rest_lo, c.rest(j, 1));
    for (int a = 0; a < 3; ++a)
      CHECK(c.rest(j, a) - c.rest(0, a) ==
            Approx((offsets_pose(j, a) - offsets_pose(0, a)) * c.frame.scale).margin(1e-5));
  }
  CHECK(std::abs(c.rest(0, 0)) < 1e-6);
  CHECK(std::abs(c.rest(0, 2)) < 1e-6);
  CHECK(std::abs(rest_lo) < 1e-6);
  Motion later = walk(sk, 40);
  later.data = later.data.slice(0, 12, 40).eval();  // starts mid-stride, turned
  const MotionClip mid = make_clip(sk, later, "synthetic/mid.bvh", "a test rig walks");
  double first_pose_gap = 0;
  for (index_t j = 0; j < 9; ++j)
    for (int a = 0; a < 3; ++a) {
      CHECK(mid.rest(j, a) == Approx(c.rest(j, a)).margin(1e-5));
      first_pose_gap = std::max(first_pose_gap, static_cast<double>(std::abs(mid.first_pose(j, a) - c.first_pose(j, a))));
    }
  CHECK(first_pose_gap > 0.05);  // frame 0 is not: it is where each clip starts
  // Legs are limbs, not the head.
  CHECK(c.slots.hard[3] != PartSlot::head);
  CHECK(c.slots.hard[0] == PartSlot::root);
}

TEST_CASE("character ids follow the rig: topology, names, offsets, not the motion or the scale", "[data][clip]") {
  const Skeleton a = rig(7);
  const std::string id = character_id(a);
  CHECK(id.size() == 16);
  CHECK(id.find_first_not_of("0123456789abcdef") == std::string::npos);
  CHECK(character_id(rig(7, -1, 30.0)) == id);          // uniformly scaled copy: same character
  CHECK(character_id(rig(7, -1, 1.0, "k_")) != id);      // other names
  CHECK(character_id(rig(8)) != id);                    // other topology
  Skeleton b = a;
  b.offsets[3][0] += 0.01;  // 1% of the extent
  CHECK(character_id(b) != id);
  Skeleton c = a;
  c.offsets[3][0] += 1e-7;  // far below 1e-4 relative
  CHECK(character_id(c) == id);
  Skeleton d = a;
  d.offsets[0] = {10, 20, -30};  // where the root stands in the file: same rig
  CHECK(character_id(d) == id);
  // Two motions of one rig: one character.
  CHECK(make_clip(a, walk(a, 30), "x", "").character == make_clip(a, walk(a, 50), "y", "").character);
}

TEST_CASE("curation: every rule rejects a crafted clip with its reason, a good clip stays", "[data][curation]") {
  const CurationOptions o;
  const MotionClip good = clip_of(9, 40);
  CHECK_FALSE(rejection_reason(good, o).has_value());

  const auto few = rejection_reason(clip_of(4, 40), o);
  REQUIRE(few);
  CHECK_THAT(*few, StartsWith("fewer than 5 joints (4)"));
  CHECK(check_clip(clip_of(4, 40), o)->kind == SkipKind::too_few_joints);
  CHECK_FALSE(rejection_reason(clip_of(5, 40), o));  // 5 is enough

  const auto many = rejection_reason(clip_of(97, 40), o);
  REQUIRE(many);
  CHECK_THAT(*many, StartsWith("more than 96 joints (97)"));
  CHECK_FALSE(rejection_reason(clip_of(96, 40), o));

  const auto shortc = rejection_reason(clip_of(9, 15), o);
  REQUIRE(shortc);
  CHECK_THAT(*shortc, StartsWith("shorter than 16 frames after resampling to 20 fps (15)"));
  CHECK_FALSE(rejection_reason(clip_of(9, 16), o));
  // Resampling counts: 16 frames at 60 fps are 6 frames at 20.
  {
    const Skeleton sk = rig(9);
    Motion m = walk(sk, 16);
    m.frame_time = 1.0 / 60;
    const MotionClip c = make_clip(sk, m, "fast", "");
    CHECK(c.frames() == 6);
    CHECK(resampled_frames(m, 20) == 6);
    REQUIRE(rejection_reason(c, o));
    CHECK_THAT(*rejection_reason(c, o), Contains("(6)"));
  }

  const MotionClip still = clip_of(9, 40, "still", true);
  const auto st = rejection_reason(still, o);
  REQUIRE(st);
  CHECK_THAT(*st, StartsWith("near-static"));
  CHECK(check_clip(still, o)->kind == SkipKind::near_static);
  // The threshold decides: at 0 nothing is near-static.
  CurationOptions strict = o;
  strict.static_threshold = 0.0;
  CHECK_FALSE(rejection_reason(still, strict));

  const MotionClip fly = clip_of(9, 40, "fly", false, 8, 20);
  const auto out = rejection_reason(fly, o);
  REQUIRE(out);
  CHECK_THAT(*out, StartsWith("a joint leaves the 3-unit radius (joint 8"));
  CHECK_THAT(*out, Contains("at frame 20"));
  CHECK(check_clip(fly, o)->kind == SkipKind::out_of_radius);
  // The same rig with the joint staying home passes.
  CHECK_FALSE(rejection_reason(clip_of(9, 40, "home", false, 8, -1), o));
  CurationOptions wide = o;
  wide.max_radius = 1e6;
  CHECK_FALSE(rejection_reason(fly, wide));
}

TEST_CASE("resampled frame counts are clamped and never overflow", "[data][curation]") {
  Motion m;
  m.frame_time = 1e30;  // 'Frame Time 1e30' overflowed the frame count into a negative extent once
  m.data = Tensor<double, dynamic_shape<2>>({64, 6});
  CHECK(data::resampled_frames(m, 20.0) == max_resampled_frames + 1);
  m.frame_time = 0.05;
  CHECK(data::resampled_frames(m, 20.0) == 64);
  m.frame_time = 0.5;
  CHECK(data::resampled_frames(m, 20.0) == 631);
}

TEST_CASE("curate drops rule breakers and exact duplicates, keeps order", "[data][curation]") {
  std::vector<MotionClip> clips;
  clips.push_back(clip_of(9, 40, "a"));
  clips.push_back(clip_of(3, 40, "b"));
  clips.push_back(clip_of(9, 40, "c"));  // same rig and motion as a: duplicate
  clips.push_back(clip_of(9, 41, "d"));  // same rig, other motion: kept
  clips.push_back(clip_of(10, 40, "e"));  // other rig
  const Curated cur = curate(clips, {});
  REQUIRE(cur.kept.size() == 3);
  CHECK(cur.kept[0].source == "a");
  CHECK(cur.kept[1].source == "d");
  CHECK(cur.kept[2].source == "e");
  REQUIRE(cur.skipped.size() == 2);
  CHECK(cur.skipped[0].source == "b");
  CHECK(cur.skipped[0].kind == SkipKind::too_few_joints);
  CHECK(cur.skipped[1].source == "c");
  CHECK(cur.skipped[1].kind == SkipKind::duplicate);
  CHECK_THAT(cur.skipped[1].reason, StartsWith("duplicate of a"));
}

TEST_CASE("load_bvh_directory on a temporary tree: order, captions, case, bad files reported", "[data][loader]") {
  TempDir dir;
  fs::create_directories(dir.path / "human_test" / "deep");
  const Skeleton sk = rig(9);
  io::write_bvh(dir.path / "human_test" / "walk-03-sneak.bvh", sk, walk(sk, 40));
  io::write_bvh(dir.path / "human_test" / "deep" / "Chicken_EggLaying.BVH", sk, walk(sk, 45));
  io::write_bvh(dir.path / "top.bvh", sk, walk(sk, 50));
  io::write_bvh(dir.path / "human_test" / "short.bvh", sk, walk(sk, 5));
  {
    const Skeleton tiny = rig(2);
    io::write_bvh(dir.path / "human_test" / "tiny.bvh", tiny, walk(tiny, 40));
  }
  {
    std::ofstream f(dir.path / "human_test" / "broken.bvh");
    f << "HIERARCHY\nROOT a\n{\n  OFFSET 0 0 x\n}\n";
  }
  {
    std::ofstream f(dir.path / "notes.txt");
    f << "not a bvh";
  }
  const LoadReport r = load_bvh_directory(dir.path, {});
  CHECK(r.files == 6);
  REQUIRE(r.clips.size() == 3);
  CHECK(r.clips[0].source == "human_test/deep/Chicken_EggLaying.BVH");
  CHECK(r.clips[1].source == "human_test/walk-03-sneak.bvh");
  CHECK(r.clips[2].source == "top.bvh");
  CHECK(r.clips[0].caption == "a deep character: chicken egg laying");
  CHECK(r.clips[1].caption == "a human_test character: walk 03 sneak");
  CHECK(r.clips[2].caption == "a character: top");
  CHECK(caption_from_path("human_cmu31/walk-03-sneak.bvh") == "a human_cmu31 character: walk 03 sneak");
  for (const auto& c : r.clips) CHECK(c.character == r.clips[0].character);  // one rig
  REQUIRE(r.skipped.size() == 3);
  const Skipped* broken = find_skipped(r, "human_test/broken.bvh");
  REQUIRE(broken);
  CHECK(broken->kind == SkipKind::parse_error);
  CHECK_THAT(broken->reason, StartsWith("human_test/broken.bvh:4:"));
  const Skipped* tiny = find_skipped(r, "human_test/tiny.bvh");
  REQUIRE(tiny);
  CHECK(tiny->kind == SkipKind::too_few_joints);
  const Skipped* shortc = find_skipped(r, "human_test/short.bvh");
  REQUIRE(shortc);
  CHECK(shortc->kind == SkipKind::too_short);
  CHECK_THAT(r.summary(), StartsWith("kept 3 of 6 files; skipped: parse_error 1, too_few_joints 1, too_short 1"));
  // Deterministic: a second load gives the same clips.
  const LoadReport r2 = load_bvh_directory(dir.path, {});
  REQUIRE(r2.clips.size() == r.clips.size());
  for (std::size_t i = 0; i < r.clips.size(); ++i) {
    CHECK(r2.clips[i].source == r.clips[i].source);
    CHECK(samor_test::identical(r2.clips[i].features, r.clips[i].features));
  }
  CHECK_THROWS_AS(load_bvh_directory(dir.path / "missing", {}), io_error);
}

TEST_CASE("load_bvh_directory on the shared BVH files: report of what was skipped and why", "[data][loader][shared][long]") {
  if (!fs::is_directory(shared_bvh_dir)) {
    WARN("no shared BVH directory at " << shared_bvh_dir << "; skipped");
    return;
  }
  const LoadReport r = load_bvh_directory(shared_bvh_dir, {});
  INFO(r.summary());
  for (const auto& s : r.skipped) UNSCOPED_INFO(s.source << " [" << skip_kind_name(s.kind) << "]: " << s.reason);
  CHECK(r.files >= 50);
  CHECK(r.clips.size() + r.skipped.size() == r.files);
  // The malformed file: strict mode, an error naming the file and its line.
  const Skipped* mal = find_skipped(r, "malformed/Boxing_Toes.bvh");
  REQUIRE(mal);
  CHECK(mal->kind == SkipKind::parse_error);
  CHECK_THAT(mal->reason, StartsWith("malformed/Boxing_Toes.bvh:"));
  REQUIRE(mal->reason.size() > std::string("malformed/Boxing_Toes.bvh:").size());
  CHECK(std::isdigit(static_cast<unsigned char>(mal->reason[std::string("malformed/Boxing_Toes.bvh:").size()])));
  // The 1-joint rigid objects.
  for (const char* f : {"rigid_object/cup1.bvh", "rigid_object/mug1.bvh"}) {
    const Skipped* s = find_skipped(r, f);
    REQUIRE(s);
    CHECK(s->kind == SkipKind::too_few_joints);
    CHECK_THAT(s->reason, StartsWith("fewer than 5 joints (1)"));
  }
  // 1-frame rest poses are too short.
  for (const char* f : {"human_cmu31/rest.bvh", "dog/dog_std.bvh", "human_lafan22/hum_std.bvh",
                        "human_pybvh24/standard_skeleton.bvh"}) {
    const Skipped* s = find_skipped(r, f);
    REQUIRE(s);
    CHECK(s->kind == SkipKind::too_short);
    CHECK_THAT(s->reason, Contains("(1)"));
  }
  // MakeHuman's 163-joint rig is too large.
  const Skipped* big = find_skipped(r, "human_makehuman163/face-poseunits.bvh");
  REQUIRE(big);
  CHECK(big->kind == SkipKind::too_many_joints);
  // Real motions of several species stay, each valid.
  for (const char* f : {"human_cmu31/01_01.bvh", "dog/Dog_example.bvh", "chicken/Chicken_Walk.bvh",
                        "human_lafan22/Lafan1_example.bvh"}) {
    const MotionClip* c = find_clip(r.clips, f);
    INFO(f);
    REQUIRE(c);
    CHECK_FALSE(rejection_reason(*c, {}));
    CHECK(c->features.extents()[2] == 13);
  }
  CHECK(r.count(SkipKind::unreadable) == 0);
  CHECK(r.count(SkipKind::invalid) == 0);
  // Files of one rig are one character; other rigs are others.
  const MotionClip* a = find_clip(r.clips, "dog/Dog_example.bvh");
  const MotionClip* b = find_clip(r.clips, "dog/go2props_go2.bvh");
  const MotionClip* h = find_clip(r.clips, "human_cmu31/01_01.bvh");
  REQUIRE(a);
  REQUIRE(b);
  REQUIRE(h);
  CHECK(a->character != b->character);  // same topology, other proportions
  CHECK(a->character != h->character);
  WARN("shared BVH load: " << r.summary());
}

TEST_CASE("zoo clips pass curation, with zoo captions and sources", "[data][loader][zoo]") {
  const int n = static_cast<int>(zoo::zoo_pairs().size());
  const auto clips = zoo_clips(2 * n, 11);
  REQUIRE(clips.size() == static_cast<std::size_t>(2 * n));
  std::set<std::string> families, characters;
  for (const auto& c : clips) {
    INFO(c.source << ": " << c.caption);
    CHECK_THAT(c.source, StartsWith("zoo/11/"));
    INFO(rejection_reason(c, {}).value_or("kept"));
    CHECK_FALSE(check_clip(c, {}));  // the zoo makes nothing the curation would drop
    CHECK_FALSE(c.caption.empty());
    families.insert(zoo_family(c));
    characters.insert(c.character);
  }
  CHECK(families.size() == zoo::all_families.size());
  CHECK(characters.size() == clips.size());  // a new character per clip
  CHECK(zoo_family(clip_of(9, 20)) == "");
  const auto again = zoo_clips(3, 11);
  for (std::size_t i = 0; i < again.size(); ++i) {
    CHECK(again[i].source == clips[i].source);
    CHECK(again[i].caption == clips[i].caption);
    CHECK(samor_test::identical(again[i].features, clips[i].features));
  }
}

// The zoo's idle clips of crabs, spiders and legged robots once stood so still that curation
// dropped them as near-static (15 of 550); they now shift their feet in place. Many clips, so
// every family's idle is drawn several times.
TEST_CASE("zoo idle clips move more than the near-static threshold", "[data][zoo][long]") {
  const auto clips = zoo_clips(static_cast<int>(zoo::zoo_pairs().size()) * 8, 11);
  std::size_t idle = 0;
  for (const auto& c : clips) {
    INFO(c.source << ": " << c.caption << ": " << rejection_reason(c, {}).value_or("kept"));
    CHECK_FALSE(rejection_reason(c, {}));
    idle += c.source.find("/idle") != std::string::npos;
  }
  CHECK(idle >= 40);
}

TEST_CASE("split by character: no character on both sides, deterministic, order-independent", "[data][split]") {
  std::vector<MotionClip> clips = zoo_clips(30, 5);
  for (int k = 0; k < 4; ++k) clips.push_back(clip_of(9, 30 + k, "rigA/" + std::to_string(k)));
  for (int k = 0; k < 3; ++k) clips.push_back(clip_of(12, 30 + k, "rigB/" + std::to_string(k)));
  std::set<std::string> all;
  for (const auto& c : clips) all.insert(c.character);
  REQUIRE(all.size() == 32);
  const Split s = split_by_character(clips, 0.25, 3);
  CHECK(s.train.size() + s.validation.size() == clips.size());
  CHECK(s.validation_characters.size() == 8);
  std::set<std::string> tr, va;
  for (const auto& c : s.train) tr.insert(c.character);
  for (const auto& c : s.validation) va.insert(c.character);
  for (const auto& id : va) CHECK(tr.count(id) == 0);
  CHECK(va.size() == 8);
  CHECK(std::set<std::string>(s.validation_characters.begin(), s.validation_characters.end()) == va);
  for (std::size_t i = 0; i < s.train.size(); ++i) CHECK(clips[s.train_index[i]].source == s.train[i].source);
  // Same seed: same split; reversed clip order: same characters held out.
  const Split s2 = split_by_character(clips, 0.25, 3);
  CHECK(s2.validation_index == s.validation_index);
  std::vector<MotionClip> rev(clips.rbegin(), clips.rend());
  CHECK(split_by_character(rev, 0.25, 3).validation_characters == s.validation_characters);
  // Another seed draws other characters (for some seed).
  bool differs = false;
  for (std::uint64_t seed = 4; seed < 10 && !differs; ++seed)
    differs = split_by_character(clips, 0.25, seed).validation_characters != s.validation_characters;
  CHECK(differs);
  CHECK(split_by_character(clips, 0.0, 3).validation.empty());
  CHECK(split_by_character(clips, 0.01, 3).validation_characters.size() == 1);
  CHECK_THROWS_AS(split_by_character(clips, 1.5, 3), error);
  // By predicate: all of rig A (one clip named is enough) and every zoo spider.
  const Split p = split_by_predicate(clips, [](const MotionClip& c) {
    return c.source == "rigA/2" || zoo_family(c) == "spider";
  });
  for (const auto& c : p.validation) CHECK((c.source.rfind("rigA/", 0) == 0 || zoo_family(c) == "spider"));
  for (const auto& c : p.train) {
    CHECK(c.source.rfind("rigA/", 0) != 0);
    CHECK(zoo_family(c) != "spider");
  }
  CHECK(std::count_if(p.validation.begin(), p.validation.end(),
                      [](const MotionClip& c) { return c.source.rfind("rigA/", 0) == 0; }) == 4);
}

TEST_CASE("windows: strides, short clips skipped, deterministic sampling", "[data][windows]") {
  std::vector<MotionClip> clips{clip_of(9, 40, "a"), clip_of(6, 10, "short"), clip_of(12, 33, "b")};
  const auto w = make_windows(clips, 16, 8);
  // a: starts 0, 8, 16, 24; short: none; b: 0, 8, 16.
  const std::vector<Window> expect{{0, 0}, {0, 8}, {0, 16}, {0, 24}, {2, 0}, {2, 8}, {2, 16}};
  CHECK(w == expect);
  CHECK(make_windows(clips, 40, 1).size() == 1);
  CHECK_THROWS_AS(make_windows(clips, 0, 1), error);
  Rng r1(9), r2(9);
  const auto s1 = sample_windows(w, 5, r1);
  const auto s2 = sample_windows(w, 5, r2);
  CHECK(s1 == s2);
  std::set<std::pair<std::size_t, index_t>> distinct;
  for (const auto& x : s1) distinct.insert({x.clip, x.start});
  CHECK(distinct.size() == 5);  // without replacement
  const auto many = sample_windows(w, 20, r1);
  CHECK(many.size() == 20);
  std::map<std::pair<std::size_t, index_t>, int> uses;
  for (const auto& x : many) ++uses[{x.clip, x.start}];
  for (const auto& [k, n] : uses) CHECK(n <= 3);  // 20 = 2 full passes of 7 + 6
  CHECK(uses.size() == 7);
}

TEST_CASE("joint groups: batches of rigs of about one size, every window as likely as without groups", "[data][windows]") {
  // Six rigs of 4 to 24 joints, ten windows each.
  std::vector<MotionClip> clips;
  for (int j : {24, 4, 12, 8, 20, 16}) clips.push_back(clip_of(j, 25, "rig" + std::to_string(j)));
  const auto w = make_windows(clips, 16, 1);
  REQUIRE(w.size() == 60);
  const JointGroups groups(clips, w, 3);
  REQUIRE(groups.size() == 3);
  index_t previous_max = 0;
  std::size_t total = 0;
  for (std::size_t g = 0; g < groups.size(); ++g) {
    CHECK(groups.group(g).size() == 20);
    index_t lo = 1000, hi = 0;
    for (const auto& x : groups.group(g)) {
      lo = std::min(lo, clips[x.clip].joints());
      hi = std::max(hi, clips[x.clip].joints());
    }
    CHECK(lo >= previous_max);  // sorted by size: 4 and 8, 12 and 16, 20 and 24
    CHECK(hi - lo == 4);
    previous_max = hi;
    total += groups.group(g).size();
  }
  CHECK(total == w.size());
  // A batch comes from one group; over many draws every window comes up about equally often.
  Rng rng(3);
  std::map<std::pair<std::size_t, index_t>, int> uses;
  const int draws = 30000;
  for (int i = 0; i < draws; ++i) {
    const auto batch = groups.sample(2, rng);
    REQUIRE(batch.size() == 2);
    CHECK(std::abs(clips[batch[0].clip].joints() - clips[batch[1].clip].joints()) <= 4);
    for (const auto& x : batch) ++uses[{x.clip, x.start}];
  }
  REQUIRE(uses.size() == w.size());
  const double expect = 2.0 * draws / static_cast<double>(w.size());  // 1000
  for (const auto& [k, n] : uses) {
    CHECK(n > 0.85 * expect);
    CHECK(n < 1.15 * expect);
  }
  Rng a(5), b(5);
  CHECK(groups.sample(4, a) == groups.sample(4, b));  // deterministic for the generator's state
  CHECK_THROWS_AS(JointGroups(clips, w, 0), error);
  CHECK(JointGroups(clips, w, 100).size() == 60);  // never more groups than windows
}

TEST_CASE("padding groups: the cut of least padded rows, against every cut", "[data][batch]") {
  Rng rng(11);
  for (int trial = 0; trial < 300; ++trial) {
    const std::size_t B = 1 + static_cast<std::size_t>(rng.below(9));
    std::vector<index_t> joints(B);
    for (auto& j : joints) j = 1 + static_cast<index_t>(rng.below(trial % 3 == 0 ? 4 : 60));  // ties too
    const index_t G = 1 + static_cast<index_t>(rng.below(5));
    const double run_cost = static_cast<double>(rng.below(40));
    const auto plan = plan_padding_groups(joints, G, run_cost);
    INFO("trial " << trial << ", B " << B << ", G " << G << ", run cost " << run_cost);
    // order: a permutation, ascending, stable among equals.
    REQUIRE(plan.order.size() == B);
    std::vector<index_t> seen(plan.order);
    std::sort(seen.begin(), seen.end());
    for (std::size_t i = 0; i < B; ++i) CHECK(seen[i] == static_cast<index_t>(i));
    for (std::size_t i = 1; i < B; ++i) {
      const index_t a = plan.order[i - 1], b = plan.order[i];
      CHECK(joints[static_cast<std::size_t>(a)] <= joints[static_cast<std::size_t>(b)]);
      if (joints[static_cast<std::size_t>(a)] == joints[static_cast<std::size_t>(b)]) CHECK(a < b);
    }
    const auto pos = plan.positions();
    for (std::size_t i = 0; i < B; ++i) CHECK(plan.order[static_cast<std::size_t>(pos[i])] == static_cast<index_t>(i));
    // bounds: 0 .. B, strictly rising, at most G runs.
    REQUIRE(plan.count() >= 1);
    CHECK(plan.count() <= G);
    CHECK(plan.bounds.front() == 0);
    CHECK(plan.bounds.back() == static_cast<index_t>(B));
    for (index_t g = 0; g < plan.count(); ++g) CHECK(plan.bounds[static_cast<std::size_t>(g)] < plan.bounds[static_cast<std::size_t>(g) + 1]);
    // Its cost is the least over every cut of the sorted items into at most G runs (2^(B-1) cuts).
    std::vector<index_t> sorted(joints);
    std::sort(sorted.begin(), sorted.end());
    double best = 1e300;
    for (unsigned mask = 0; mask < (1u << (B - 1)); ++mask) {
      const int runs = 1 + std::popcount(mask);
      if (runs > G) continue;
      double c = run_cost * (runs - 1);
      std::size_t start = 0;
      for (std::size_t i = 0; i < B; ++i)
        if (i == B - 1 || (mask >> i & 1u)) {
          c += static_cast<double>(i + 1 - start) * static_cast<double>(sorted[i]);
          start = i + 1;
        }
      best = std::min(best, c);
    }
    CHECK(static_cast<double>(padded_rows(plan, joints)) + run_cost * static_cast<double>(plan.count() - 1) == best);
  }
  // One run costs the batch as padded; free runs pad nothing.
  const std::vector<index_t> j{57, 8, 23, 8, 31};
  CHECK(padded_rows(plan_padding_groups(j, 1), j) == 5 * 57);
  CHECK(padded_rows(plan_padding_groups(j, 5, 0.0), j) == 57 + 8 + 23 + 8 + 31);
  CHECK(plan_padding_groups(j, 5, 0.0).count() == 4);  // the two 8s share a run: a fifth would cost the same
  CHECK_THROWS_WITH(plan_padding_groups({}, 2), Contains("an empty batch"));
  CHECK_THROWS_WITH(plan_padding_groups(j, 0), Contains("max_groups must be >= 1"));
  CHECK_THROWS_WITH(plan_padding_groups({3, 0}, 2), Contains("a joint count of 0"));
}

TEST_CASE("select_items: the batch those windows make, padded to their own largest rig", "[data][batch]") {
  std::vector<MotionClip> clips{clip_of(9, 40, "a"), clip_of(6, 30, "b"), clip_of(14, 20, "c"), clip_of(4, 20, "d")};
  const std::vector<Window> w{{1, 3}, {0, 10}, {2, 0}, {3, 2}, {1, 0}};
  const index_t T = 16;
  const Batch b = make_batch(clips, w, T);
  for (const std::vector<index_t>& items : std::vector<std::vector<index_t>>{{3, 0, 4}, {1}, {2, 2}, {4, 3, 2, 1, 0}}) {
    std::vector<Window> picked;
    for (index_t i : items) picked.push_back(w[static_cast<std::size_t>(i)]);
    const Batch want = make_batch(clips, picked, T), got = select_items(b, items);
    INFO("items " << items.size() << " from " << items.front());
    REQUIRE(got.features.extents() == want.features.extents());
    CHECK(std::equal(got.features.data(), got.features.data() + got.features.size(), want.features.data()));
    CHECK(std::equal(got.joint_mask.data(), got.joint_mask.data() + got.joint_mask.size(), want.joint_mask.data()));
    CHECK(std::equal(got.hops.data(), got.hops.data() + got.hops.size(), want.hops.data()));
    CHECK(std::equal(got.edge_types.data(), got.edge_types.data() + got.edge_types.size(), want.edge_types.data()));
    CHECK(std::equal(got.part_labels.data(), got.part_labels.data() + got.part_labels.size(), want.part_labels.data()));
    CHECK(std::equal(got.rest.data(), got.rest.data() + got.rest.size(), want.rest.data()));
    CHECK(std::equal(got.first_pose.data(), got.first_pose.data() + got.first_pose.size(), want.first_pose.data()));
    CHECK(std::equal(got.depth.data(), got.depth.data() + got.depth.size(), want.depth.data()));
    CHECK(got.joint_counts == want.joint_counts);
    CHECK(got.names == want.names);
    CHECK(got.captions == want.captions);
    CHECK(got.characters == want.characters);
    CHECK(got.windows == want.windows);
  }
  // Padded further: the same rows, then padded joints (mask 1, zeros).
  const Batch wide = select_items(b, {1, 3}, 20);
  REQUIRE(wide.features.extents() == extents_t<4>{2, T, 20, 13});
  const Batch tight = select_items(b, {1, 3});
  for (index_t i = 0; i < 2; ++i)
    for (index_t j = 0; j < 20; ++j) {
      const bool real = j < tight.max_joints();
      CHECK(wide.joint_mask(i, j) == (real ? tight.joint_mask(i, j) : 1));
      CHECK(wide.depth(i, j) == (real ? tight.depth(i, j) : 0.0f));
      for (index_t t = 0; t < T; ++t) CHECK(wide.features(i, t, j, 4) == (real ? tight.features(i, t, j, 4) : 0.0f));
    }
  CHECK_THROWS_WITH(select_items(b, {2}, 13), Contains("13 joints for a rig of 14"));
  CHECK_THROWS_WITH(select_items(b, {}), Contains("no items"));
  CHECK_THROWS_WITH(select_items(b, {5}), Contains("item 5 of a batch of 5"));
}

TEST_CASE("batches pad joints: mask, zeros, graph, labels, rest, depth", "[data][batch]") {
  std::vector<MotionClip> clips{clip_of(9, 40, "a"), clip_of(6, 30, "b"), clip_of(14, 20, "c")};
  const std::vector<Window> w{{1, 3}, {0, 10}, {2, 0}, {1, 0}};
  const index_t T = 16;
  const Batch b = make_batch(clips, w, T);
  const index_t B = 4, Jmax = 14;
  REQUIRE(b.features.extents() == extents_t<4>{B, T, Jmax, 13});
  REQUIRE(b.joint_mask.extents() == extents_t<2>{B, Jmax});
  REQUIRE(b.hops.extents() == extents_t<3>{B, Jmax, Jmax});
  REQUIRE(b.edge_types.extents() == extents_t<3>{B, Jmax, Jmax});
  REQUIRE(b.part_labels.extents() == extents_t<3>{B, Jmax, 8});
  REQUIRE(b.rest.extents() == extents_t<3>{B, Jmax, 3});
  REQUIRE(b.depth.extents() == extents_t<2>{B, Jmax});
  CHECK(b.joint_counts == std::vector<index_t>{6, 9, 14, 6});
  for (index_t i = 0; i < B; ++i) {
    const Window& win = w[static_cast<std::size_t>(i)];
    const MotionClip& c = clips[win.clip];
    const index_t J = c.joints();
    CHECK(b.characters[static_cast<std::size_t>(i)] == c.character);
    CHECK(b.names[static_cast<std::size_t>(i)].size() == static_cast<std::size_t>(J));
    for (index_t j = 0; j < Jmax; ++j) {
      const bool real = j < J;
      CHECK(b.joint_mask(i, j) == (real ? 0 : 1));
      for (index_t t = 0; t < T; ++t)
        for (index_t d = 0; d < 13; ++d)
          REQUIRE(b.features(i, t, j, d) == (real ? c.features(win.start + t, j, d) : 0.0f));
      for (index_t k = 0; k < Jmax; ++k) {
        const bool both = real && k < J;
        REQUIRE(b.hops(i, j, k) == (both ? c.graph.hops(j, k) : 0));
        REQUIRE(b.edge_types(i, j, k) == (both ? c.graph.edge_types(j, k) : 0));
      }
      for (index_t s = 0; s < 8; ++s) CHECK(b.part_labels(i, j, s) == (real ? c.slots.labels(j, s) : 0.0f));
      for (int a = 0; a < 3; ++a) {
        CHECK(b.rest(i, j, a) == (real ? c.rest(j, a) : 0.0f));
        CHECK(b.first_pose(i, j, a) == (real ? c.first_pose(j, a) : 0.0f));
      }
      CHECK(b.depth(i, j) == (real ? static_cast<float>(c.skeleton.depth(static_cast<int>(j))) : 0.0f));
    }
  }
  CHECK(b.depth(1, 2) == 2.0f);  // hips -> spine -> head
  CHECK_THROWS_AS(make_batch(clips, {{2, 10}}, T), error);  // 10 + 16 > 20 frames
  CHECK_THROWS_AS(make_batch(clips, {{3, 0}}, T), error);
  CHECK_THROWS_AS(make_batch(clips, {}, T), error);
}

TEST_CASE("normalization statistics: mean 0 and std 1 per dim, inverse, metadata round trip", "[data][stats]") {
  std::vector<MotionClip> clips = zoo_clips(22, 3);
  clips.push_back(clip_of(9, 40));
  const FeatureStats st = compute_stats(clips);
  CHECK(st.root_rows == [&] {
    std::uint64_t n = 0;
    for (const auto& c : clips) n += static_cast<std::uint64_t>(c.frames());
    return n;
  }());
  // The root's column 2 is always 0: std floored.
  CHECK(st.root_std[2] == Approx(1e-4f));
  CHECK(st.root_mean[2] == 0.0f);
  // Normalized features: per group and dim, mean ~0 and std ~1 (or < 1 where floored).
  double sum[2][13] = {}, sq[2][13] = {};
  double n[2] = {0, 0};
  for (const auto& c : clips) {
    const auto x = normalize(c.features, st);
    REQUIRE(x.extents() == c.features.extents());
    for (index_t t = 0; t < c.frames(); ++t)
      for (index_t j = 0; j < c.joints(); ++j) {
        const int g = j == 0 ? 0 : 1;
        n[g] += 1;
        for (index_t d = 0; d < 13; ++d) {
          sum[g][d] += x(t, j, d);
          sq[g][d] += double(x(t, j, d)) * x(t, j, d);
        }
      }
    // denormalize(normalize(x)) == x
    const auto y = denormalize(x, st);
    samor_test::require_close(y, c.features, 1e-5);
  }
  for (int g = 0; g < 2; ++g)
    for (int d = 0; d < 13; ++d) {
      const double mean = sum[g][d] / n[g];
      const double sd = std::sqrt(std::max(0.0, sq[g][d] / n[g] - mean * mean));
      const float raw_sd = g == 0 ? st.root_std[static_cast<std::size_t>(d)] : st.joint_std[static_cast<std::size_t>(d)];
      INFO("group " << g << " dim " << d << ": mean " << mean << " std " << sd << " raw std " << raw_sd);
      CHECK(std::abs(mean) < 1e-3);
      if (raw_sd > 1.5e-4f) CHECK(std::abs(sd - 1) < 1e-3);
      else CHECK(sd <= 1 + 1e-3);
    }
  // A batch normalizes with its padded joints kept at 0.
  {
    const auto w = make_windows(clips, 32, 32);
    Batch b = make_batch(clips, {w[0], w.back()}, 32);
    const auto raw = b.features;
    normalize(b, st);
    for (index_t i = 0; i < 2; ++i)
      for (index_t j = 0; j < b.max_joints(); ++j) {
        const bool real = j < b.joint_counts[static_cast<std::size_t>(i)];
        for (index_t d = 0; d < 13; ++d) {
          const float m = j == 0 ? st.root_mean[static_cast<std::size_t>(d)] : st.joint_mean[static_cast<std::size_t>(d)];
          const float s = j == 0 ? st.root_std[static_cast<std::size_t>(d)] : st.joint_std[static_cast<std::size_t>(d)];
          REQUIRE(b.features(i, 5, j, d) == (real ? (raw(i, 5, j, d) - m) / s : 0.0f));
        }
      }
  }
  // Metadata: exact round trip; bad text throws parse_error.
  const std::string meta = to_metadata(st);
  CHECK_THAT(meta, Contains("samor.feature_stats"));
  CHECK(stats_from_metadata(meta) == st);
  CHECK_THROWS_AS(stats_from_metadata("{"), parse_error);
  CHECK_THROWS_AS(stats_from_metadata("{\"format\":\"other\"}"), parse_error);
  std::string bad = meta;
  bad.replace(bad.find("\"feature_dim\":13"), 16, "\"feature_dim\":12");
  CHECK_THROWS_AS(stats_from_metadata(bad), parse_error);
  // A floor on the 6D rotation dimensions (3..8) of both groups: the zoo's root barely tilts.
  const FeatureStats floored = compute_stats(clips, 1e-4, 0.25);
  for (std::size_t d = 0; d < 13; ++d) {
    const bool rotation = d >= 3 && d < 9;
    INFO("dim " << d);
    CHECK(floored.root_mean[d] == st.root_mean[d]);
    CHECK(floored.joint_mean[d] == st.joint_mean[d]);
    CHECK(floored.root_std[d] == (rotation ? std::max(st.root_std[d], 0.25f) : st.root_std[d]));
    CHECK(floored.joint_std[d] == (rotation ? std::max(st.joint_std[d], 0.25f) : st.joint_std[d]));
  }
  CHECK(*std::max_element(st.root_std.begin() + 3, st.root_std.begin() + 9) < 0.25f);  // the floor did something
  CHECK(stats_from_metadata(to_metadata(floored)) == floored);
  CHECK_THROWS_AS(compute_stats(clips, 1e-4, -1.0), error);
  CHECK_THROWS_AS(compute_stats(clips, 0.0), error);
}
