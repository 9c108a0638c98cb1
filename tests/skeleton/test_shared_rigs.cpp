// SPDX-License-Identifier: MIT
// The skeleton pipeline on the real BVH files of ../shared/data/bvh: up-axis
// detection, features -> positions, IK round trips back to channels, part slots (from
// geometry alone checked against what the joint names say; the same for every clip of a rig
// and for renamed, unnamed and re-rooted copies of it) and name normalization on every rig.
// Skips when ../shared is absent.

#include <filesystem>
#include <map>
#include <optional>
#include <set>

#include "../test_util.hpp"

#include <samor/data/clip.hpp>
#include <samor/io/bvh.hpp>
#include <samor/skeleton.hpp>

using namespace samor;
namespace fs = std::filesystem;

namespace {

std::vector<fs::path> shared_bvh_files() {
  std::vector<fs::path> out;
  const fs::path dir = fs::path(SAMOR_SHARED_DIR) / "data" / "bvh";
  if (!fs::is_directory(dir)) return out;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file() && e.path().extension() == ".bvh" && e.path().parent_path().filename() != "malformed")
      out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

std::string rig_of(const fs::path& p) { return p.parent_path().filename().string(); }


// At most 200 frames, to keep the suite quick.
io::BvhData load_short(const fs::path& p) {
  auto d = io::read_bvh(p);
  if (d.motion.frames() > 200) d.motion.data = d.motion.data.slice(0, 0, 200).eval();
  return d;
}

// What a name says about the slot: side and limb words, or nothing.
std::optional<PartSlot> slot_from_name(const std::string& raw) {
  const NormalizedName n = normalize_joint_name(raw);
  if (n.side == NameSide::none) return std::nullopt;
  auto has = [&](std::initializer_list<const char*> words) {
    for (const auto& p : n.pieces)
      for (const char* w : words)
        if (p == w) return true;
    return false;
  };
  const bool left = n.side == NameSide::left;
  if (has({"arm", "forearm", "hand", "elbow", "wrist", "upperarm"}))
    return left ? PartSlot::front_left : PartSlot::front_right;
  if (has({"leg", "thigh", "calf", "knee", "foot", "ankle", "toe", "upleg", "shin"}))
    return left ? PartSlot::hind_left : PartSlot::hind_right;
  return std::nullopt;
}

}  // namespace

TEST_CASE("real files: up axis, features and IK round trips", "[skeleton][shared]") {
  const auto files = shared_bvh_files();
  if (files.empty()) {
    WARN("../shared/data/bvh not found: skipped");
    return;
  }
  // The Z-up files of QUIRKS.md, plus two more this detector finds Z-up by their shape
  // (pybvh60's body stands along Z; MakeHuman 163's face clip too).
  const std::set<std::string> z_up_rigs = {"human_pybvh24", "human_makehuman75"};
  double worst_features = 0, worst_ik_pos = 0, worst_ik_rot = 0;
  for (const auto& path : files) {
    INFO(path.string());
    const auto d = load_short(path);
    const CanonicalClip c = canonicalize(d.skeleton, d.motion, 20.0);
    if (z_up_rigs.count(rig_of(path))) CHECK(c.frame.up_axis == 2);
    else if (rig_of(path) != "human_pybvh60" && rig_of(path) != "human_makehuman163") CHECK(c.frame.up_axis == 1);
    const auto f = encode_features(c);
    const DecodedMotion dec = decode_features(f);
    const index_t T = c.positions.extents()[0], J = c.positions.extents()[1];
    double e = 0;
    for (index_t t = 0; t < T; ++t)
      for (index_t j = 0; j < J; ++j)
        for (int a = 0; a < 3; ++a) e = std::max(e, std::abs(dec.positions(t, j, a) - c.positions(t, j, a)));
    CHECK(e < 1e-4);
    worst_features = std::max(worst_features, e);
    // Back to channels (from positions alone, and with the 6D rotations), then FK again.
    for (bool with_rotations : {false, true}) {
      const Motion m = motion_from_positions(d.skeleton, c.frame, dec, {.use_rotations = with_rotations});
      const Pose pose = forward_kinematics(d.skeleton, m);
      const Mat3 rot = c.frame.rotation();
      double ik = 0;
      for (index_t t = 0; t < T; ++t)
        for (index_t j = 0; j < J; ++j) {
          const Vec3 q = rot * Vec3{pose.positions(t, j, 0), pose.positions(t, j, 1), pose.positions(t, j, 2)};
          for (int a = 0; a < 3; ++a)
            ik = std::max(ik, std::abs((q[static_cast<std::size_t>(a)] - c.frame.origin[static_cast<std::size_t>(a)]) *
                                           c.frame.scale - c.positions(t, j, a)));
        }
      CHECK(ik < 1e-4);
      (with_rotations ? worst_ik_rot : worst_ik_pos) = std::max(with_rotations ? worst_ik_rot : worst_ik_pos, ik);
    }
  }
  WARN("worst position error in normalized units: features " << worst_features << ", IK from positions "
                                                            << worst_ik_pos << ", IK with 6D rotations " << worst_ik_rot);
}

TEST_CASE("real rigs: part slots from geometry alone agree with what the names say", "[skeleton][shared][parts]") {
  const auto files = shared_bvh_files();
  if (files.empty()) {
    WARN("../shared/data/bvh not found: skipped");
    return;
  }
  index_t agree = 0, total = 0, head_named = 0, head_agree = 0;
  std::map<std::string, std::pair<index_t, index_t>> per_rig;
  std::string head_misses;
  for (const auto& path : files) {
    const auto d = load_short(path);
    const PartSlots slots = part_slots(canonicalize(d.skeleton, d.motion, 20.0));
    for (index_t j = 0; j < d.skeleton.joint_count(); ++j) {
      // Joints on the head (neck, head, ears, eyes, jaw, ...): geometry puts them on the head too,
      // never on a front limb.
      const auto& name = d.skeleton.names[static_cast<std::size_t>(j)];
      if (name_slot_hint(normalize_joint_name(name)).kind == NameKind::head) {
        ++head_named;
        const PartSlot g = slots.geometric[static_cast<std::size_t>(j)];
        if (g == PartSlot::head) ++head_agree;
        else if (head_misses.size() < 600) head_misses += path.filename().string() + ":" + name + "=" + part_slot_name(g) + " ";
        CHECK(g != PartSlot::front_left);
        CHECK(g != PartSlot::front_right);
      }
      const auto expect = slot_from_name(d.skeleton.names[static_cast<std::size_t>(j)]);
      if (!expect) continue;
      ++total;
      auto& r = per_rig[rig_of(path)];
      ++r.second;
      // Geometry alone: the names decide the final slots where they speak (tested below), so
      // this is where the slot finder is checked against them independently.
      if (slots.geometric[static_cast<std::size_t>(j)] == *expect) {
        ++agree;
        ++r.first;
      }
    }
  }
  std::string table;
  for (const auto& [rig, r] : per_rig) table += rig + " " + std::to_string(r.first) + "/" + std::to_string(r.second) + "; ";
  WARN("limb joints whose slot matches their name: " << agree << " of " << total << " (" << table << ")");
  WARN("head-named joints geometry puts on the head: " << head_agree << " of " << head_named << "; others: " << head_misses);
  REQUIRE(total > 500);
  // 1158 of 1158 when measured (2026-12-14; 1026 before the mirror-plane search, the side
  // from the first joint off the mid-plane and MakeHuman's folded poses).
  CHECK(static_cast<double>(agree) >= 0.99 * static_cast<double>(total));
}

namespace {

// The joint names of a skeleton rewritten in another convention from their normalized pieces:
// Blender ("upper_arm.L"), 3ds Max Biped ("Bip01 L UpperArm"), a mixamo namespace with
// CamelCase ("mixamorig:LeftUpperArm"), or none at all ("joint_7").
Skeleton renamed(Skeleton sk, const std::string& convention) {
  for (std::size_t j = 0; j < sk.names.size(); ++j) {
    const NormalizedName n = normalize_joint_name(sk.names[j]);
    const char* side_short = n.side == NameSide::left ? "L" : n.side == NameSide::right ? "R" : "";
    const char* side_long = n.side == NameSide::left ? "Left" : n.side == NameSide::right ? "Right" : "";
    std::string joined, camel;
    for (const auto& p : n.pieces) {
      joined += (joined.empty() ? "" : "_") + p;
      camel += std::string(1, static_cast<char>(std::toupper(static_cast<unsigned char>(p[0])))) + p.substr(1);
    }
    std::string out;
    if (convention == "blender") out = joined + (*side_short ? std::string(".") + side_short : "");
    else if (convention == "bip01") out = std::string("Bip01 ") + (*side_short ? std::string(side_short) + " " : "") + camel;
    else if (convention == "mixamo") out = "mixamorig:" + std::string(side_long) + camel;
    else out = "joint_" + std::to_string(j);
    if (out.empty() || out == "mixamorig:" || out == "Bip01 ") out = "joint_" + std::to_string(j);
    sk.names[j] = out + "_" + std::to_string(j);  // unique whatever the pieces were
  }
  return sk;
}

// The skeleton and motion with a static joint above the root ("joint_Root", no channels,
// at the old root's offset; the old root at zero offset under it), as some exporters write.
std::pair<Skeleton, Motion> with_static_root(const Skeleton& sk, const Motion& m) {
  Skeleton out;
  out.names.push_back("joint_Root");
  out.parents.push_back(-1);
  out.offsets.push_back(sk.offsets[0]);
  out.channels.emplace_back();
  for (std::size_t j = 0; j < sk.names.size(); ++j) {
    out.names.push_back(sk.names[j]);
    out.parents.push_back(sk.parents[j] + 1);
    out.offsets.push_back(j == 0 ? Vec3{0, 0, 0} : sk.offsets[j]);
    out.channels.push_back(sk.channels[j]);
  }
  for (auto e : sk.end_sites) {
    ++e.parent;
    out.end_sites.push_back(e);
  }
  return {out, m};  // no channels were added: the motion's columns stay
}

}  // namespace

TEST_CASE("real rigs: every clip of a rig gets the same part slots", "[skeleton][shared][parts]") {
  const auto files = shared_bvh_files();
  if (files.empty()) {
    WARN("../shared/data/bvh not found: skipped");
    return;
  }
  // One rig, whatever the clip does: slots from a clip's start, its middle and its last third,
  // and from every clip of the same skeleton (its character id) in a folder.
  // The canonical scale too: the rest pose's, or for a degenerate bind pose the standing
  // pose's, which the motion decides, within 10 % for every clip of the rig.
  // The pose anchor (standing_anchor) too: the rest pose's, the same for every part of a clip;
  // the mean pose's moves with what the part does (the second half of a pecking chicken, of a
  // LaFAN dance: up to 0.27 of the body's extent at the farthest joint when measured), but less
  // than frame 0 (the anchor before, measured beside it) moves.
  std::map<std::string, std::pair<std::vector<PartSlot>, double>> by_rig;
  index_t clips = 0, rigs_with_several = 0;
  double worst_scale = 1, worst_rest_anchor = 0, worst_mean_anchor = 0, sum_first_pose_gap = 0, sum_anchor_gap = 0;
  double mean_anchor_gap = 0, mean_first_pose_gap = 0;  // over the clips whose anchor is a mean pose
  std::string up_axis_changes;
  std::set<std::string> seen_twice;
  auto same_scale = [&](double a, double b) {
    const double r = a / b;
    if (std::abs(std::log(r)) > std::abs(std::log(worst_scale))) worst_scale = r;
    CHECK(r > 1 / 1.1);
    CHECK(r < 1.1);
  };
  for (const auto& path : files) {
    INFO(path.string());
    const auto d = load_short(path);
    StandingPose sp;
    const CanonicalClip c = canonicalize_rig(d.skeleton, d.motion, 20.0, RigFacing::root_z, &sp);
    const PartSlots whole = part_slots(c, sp);
    CHECK(whole.hard == part_slots(c).hard);
    const auto anchor = standing_anchor(c, sp);  // (J, 3)
    const index_t T = d.motion.frames(), J = d.skeleton.joint_count();
    for (index_t start : {T / 2, (2 * T) / 3}) {
      if (start == 0) continue;
      Motion part = d.motion;
      part.data = d.motion.data.slice(0, start, T).eval();
      StandingPose later_sp;
      const CanonicalClip later_clip = canonicalize_rig(d.skeleton, part, 20.0, RigFacing::root_z, &later_sp);
      const PartSlots later = part_slots(later_clip, later_sp);
      CHECK(later.hard == whole.hard);
      if (later_clip.frame.up_axis == c.frame.up_axis && later_sp.source == sp.source) {
        const auto later_anchor = standing_anchor(later_clip, later_sp);
        double gap = 0, first_gap = 0;
        for (index_t j = 0; j < J; ++j) {
          double g = 0, f = 0;
          for (int a = 0; a < 3; ++a) {
            g += (anchor(j, a) - later_anchor(j, a)) * (anchor(j, a) - later_anchor(j, a));
            f += (c.positions(0, j, a) - c.positions(0, 0, a) - later_clip.positions(0, j, a) + later_clip.positions(0, 0, a)) *
                 (c.positions(0, j, a) - c.positions(0, 0, a) - later_clip.positions(0, j, a) + later_clip.positions(0, 0, a));
          }
          gap = std::max(gap, std::sqrt(g));
          first_gap = std::max(first_gap, std::sqrt(f));
        }
        sum_anchor_gap += gap;
        sum_first_pose_gap += first_gap;
        double& worst = sp.source == StandingPose::mean_of_motion ? worst_mean_anchor : worst_rest_anchor;
        worst = std::max(worst, gap);
        if (sp.source == StandingPose::mean_of_motion) {
          mean_anchor_gap += gap;
          mean_first_pose_gap += first_gap;
        }
      }
      // The up axis is still read from each clip: where a later part of a clip reads another one
      // (the second half of the chicken laying an egg, sitting still, reads as Z up), the scale
      // follows the other rest pose it then sees.
      if (later_clip.frame.up_axis == c.frame.up_axis) same_scale(later_clip.frame.scale, c.frame.scale);
      else up_axis_changes += path.filename().string() + " ";
      ++clips;
    }
    // Files of one character may be in other units (metres, centimetres): the scale against
    // the rig's stretched length, which the units scale alike.
    const std::string key = rig_of(path) + "/" + data::character_id(d.skeleton);
    const double size = c.frame.scale * stretched_length(d.skeleton);
    const auto [it, fresh] = by_rig.emplace(key, std::make_pair(whole.hard, size));
    if (!fresh) {
      CHECK(it->second.first == whole.hard);
      same_scale(size, it->second.second);
      if (seen_twice.insert(key).second) ++rigs_with_several;
    }
  }
  WARN("part slots and scales compared over " << clips << " later starts of clips and " << rigs_with_several
                                   << " rigs with several files; scale ratio furthest from 1: " << worst_scale
                                   << "; parts of clips that read another up axis: " << up_axis_changes
                                   << "; pose anchor's largest joint gap to the whole clip's: rest pose " << worst_rest_anchor
                                   << ", mean pose " << worst_mean_anchor << "; summed " << sum_anchor_gap << " (mean poses "
                                   << mean_anchor_gap << ")"
                                   << ", frame 0's root-relative " << sum_first_pose_gap << " (" << mean_first_pose_gap << ")");
  CHECK(worst_rest_anchor < 1e-6);
  CHECK(worst_mean_anchor < 0.35);
  CHECK(mean_anchor_gap < 0.5 * mean_first_pose_gap);
  CHECK(sum_anchor_gap < 0.25 * sum_first_pose_gap);
  CHECK(up_axis_changes.size() < 60);  // Chicken_EggLaying.bvh's two later parts when measured
  CHECK(rigs_with_several >= 5);
}

TEST_CASE("real rigs: renamed, unnamed and re-rooted copies keep their part slots", "[skeleton][shared][parts]") {
  const auto files = shared_bvh_files();
  if (files.empty()) {
    WARN("../shared/data/bvh not found: skipped");
    return;
  }
  index_t by_name = 0, joints = 0;
  for (const auto& path : files) {
    INFO(path.string());
    const auto d = load_short(path);
    const CanonicalClip c = canonicalize(d.skeleton, d.motion, 20.0);
    const PartSlots plain = part_slots(c);
    for (std::size_t j = 0; j < plain.hard.size(); ++j) by_name += plain.by_name[j];
    joints += static_cast<index_t>(plain.hard.size());
    // The same names in other conventions: the same slots.
    for (const char* convention : {"blender", "bip01", "mixamo"}) {
      INFO(convention);
      CanonicalClip r = c;
      r.skeleton = renamed(d.skeleton, convention);
      CHECK(part_slots(r).hard == plain.hard);
    }
    // No names: geometry alone decides, as it did under the names.
    CanonicalClip anon = c;
    anon.skeleton = renamed(d.skeleton, "none");
    const PartSlots a = part_slots(anon);
    CHECK(a.hard == plain.geometric);
    CHECK(std::none_of(a.by_name.begin(), a.by_name.end(), [](bool b) { return b; }));
    // A static joint above the root: the old joints keep their slots, the new one is root.
    const auto [sk2, m2] = with_static_root(d.skeleton, d.motion);
    const PartSlots re = part_slots(canonicalize(sk2, m2, 20.0));
    REQUIRE(re.hard.size() == plain.hard.size() + 1);
    CHECK(re.hard[0] == PartSlot::root);
    CHECK(std::vector<PartSlot>(re.hard.begin() + 1, re.hard.end()) == plain.hard);
  }
  WARN("joints whose name decided their slot: " << by_name << " of " << joints);
  CHECK(by_name > joints / 2);
}

namespace {

// The mirror image of a rig and its motion (x -> -x in file axes): offsets and position channels
// change sign along x, rotations about Y and Z turn the other way. Names kept.
std::pair<Skeleton, Motion> mirrored(const Skeleton& sk, const Motion& m) {
  Skeleton out = sk;
  for (auto& o : out.offsets) o[0] = -o[0];
  for (auto& e : out.end_sites) e.offset[0] = -e.offset[0];
  Motion om = m;
  const auto first = sk.channel_offsets();
  for (index_t t = 0; t < m.frames(); ++t)
    for (index_t j = 0; j < sk.joint_count(); ++j) {
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      for (std::size_t c = 0; c < ch.size(); ++c) {
        const bool flip = ch[c] == Channel::x_position || ch[c] == Channel::y_rotation || ch[c] == Channel::z_rotation;
        if (flip) om.data(t, first[static_cast<std::size_t>(j)] + static_cast<index_t>(c)) *= -1;
      }
    }
  return {out, om};
}

PartSlot other_side(PartSlot s) {
  switch (s) {
    case PartSlot::front_left: return PartSlot::front_right;
    case PartSlot::front_right: return PartSlot::front_left;
    case PartSlot::hind_left: return PartSlot::hind_right;
    case PartSlot::hind_right: return PartSlot::hind_left;
    default: return s;
  }
}

bool is_front(PartSlot s) { return s == PartSlot::front_left || s == PartSlot::front_right; }

}  // namespace

// [long]: every shared rig in five transformed copies: 2 s in release, 47 s under ASan, where the
// renamed / re-rooted copies and the rig-level consistency test still run the same slot code.
TEST_CASE("real rigs: turned, rolled, A-posed, mirrored and flat-bind-pose copies keep their part slots", "[skeleton][shared][parts][long]") {
  const auto files = shared_bvh_files();
  if (files.empty()) {
    WARN("../shared/data/bvh not found: skipped");
    return;
  }
  index_t flat_rigs = 0, flat_joints = 0, flat_geo_agree = 0, turned_rigs = 0, a_posed = 0, rolled_rigs = 0, rolled_tried = 0;
  std::string ambiguous;
  double worst_scale = 1;
  std::string worst_scale_file;
  for (const auto& path : files) {
    INFO(path.string());
    const auto d = load_short(path);
    if (d.motion.frames() < 2) continue;
    const CanonicalClip c = canonicalize_rig(d.skeleton, d.motion, 20.0);
    if (degenerate_bind_pose(c)) continue;  // the dog, LaFAN, the chicken: already in a bind pose
    const PartSlots plain = part_slots(c);
    const int up = c.frame.up_axis;
    // A rest pose that does not say where its front is (no toes, no face, the head straight above
    // the hips), in a clip that does not travel: nothing tells its front from its back, and the
    // file's own axes decide geometry's slots, so turning or mirroring the rig turns them.
    const StandingPose sp = standing_pose(c);
    const bool facing_known = sp.source != StandingPose::rest ||
                              rest_frame(d.skeleton, sp.positions, up, sp.end_tips).forward_cue >= forward_cue_clear ||
                              travel_forward(c).has_value();
    if (!facing_known) ambiguous += path.filename().string() + " ";
    // Turned: the same rig authored facing +X, -X and -Z (the rest pose turned about the up
    // axis, the motion's root turned back): the same slots, with and without names.
    for (double degrees : {90.0, -90.0, 180.0}) {
      INFO("turned " << degrees);
      const auto r = reexpress(d.skeleton, d.motion, std::vector<Mat3>(d.skeleton.names.size(), axis_rotation(up, degrees * 3.14159265358979323846 / 180)));
      if (!r) break;
      const CanonicalClip ct = canonicalize_rig(r->first, r->second, 20.0);
      const PartSlots s = part_slots(ct);
      CHECK(s.hard == plain.hard);
      if (facing_known) CHECK(s.geometric == plain.geometric);
      CHECK(ct.frame.scale == Approx(c.frame.scale).epsilon(1e-6));
      turned_rigs += degrees == 180.0;
    }
    // Rolled: the rest pose turned a quarter turn about its facing axis (a T-pose on its side,
    // as tall as the standing one), the motion's root rolling it back: the rolled rest is never
    // read as it is; stood up by the root, it gives the plain rig's slots and scale. (Rigs with
    // mirrored limbs: a cup has no side to lie on.)
    if (const RestFrame body = rest_frame(d.skeleton, sp.positions, up, sp.end_tips); sp.source == StandingPose::rest && body.mirrored) {
      const Vec3 fwd = body.forward;
      const int roll_axis = up == 1 ? (std::abs(fwd[2]) >= std::abs(fwd[0]) ? 2 : 0) : (std::abs(fwd[1]) >= std::abs(fwd[0]) ? 1 : 0);
      for (double degrees : {90.0, -90.0}) {
        INFO("rolled " << degrees << " about file axis " << roll_axis);
        const auto r = reexpress(d.skeleton, d.motion, std::vector<Mat3>(d.skeleton.names.size(), axis_rotation(roll_axis, degrees * 3.14159265358979323846 / 180)));
        if (!r) break;
        StandingPose rolled_sp;
        const CanonicalClip cr = canonicalize_rig(r->first, r->second, 20.0, RigFacing::rig_left, &rolled_sp);
        CHECK(rolled_sp.source != StandingPose::rest);
        const PartSlots s = part_slots(cr, rolled_sp);
        CHECK(s.hard == plain.hard);
        if (facing_known && rolled_sp.source == StandingPose::rest_stood_up) CHECK(s.geometric == plain.geometric);
        CHECK(cr.frame.scale == Approx(c.frame.scale).epsilon(1e-6));
        rolled_rigs += degrees > 0 && rolled_sp.source == StandingPose::rest_stood_up;
        rolled_tried += degrees > 0;
      }
    }
    // A-pose: the arms of a Y-up human lowered by 45 degrees in the rest pose.
    if (rig_of(path).rfind("human", 0) == 0 && up == 1 && standing_pose(c).source == StandingPose::rest) {
      std::vector<Mat3> A(d.skeleton.names.size(), identity3());
      for (std::size_t j = 0; j < A.size(); ++j)
        if (is_front(plain.hard[j])) A[j] = axis_rotation(2, (plain.hard[j] == PartSlot::front_left ? 1 : -1) * 3.14159265358979323846 / 4);
      if (const auto r = reexpress(d.skeleton, d.motion, A)) {
        INFO("A-pose");
        const PartSlots s = part_slots(canonicalize_rig(r->first, r->second, 20.0));
        CHECK(s.hard == plain.hard);
        if (facing_known) CHECK(s.geometric == plain.geometric);
        ++a_posed;
      }
    }
    // Mirrored (names kept, so they now name the other side): geometry alone finds every limb on
    // the other side.
    {
      INFO("mirrored");
      const auto [sk2, m2] = mirrored(d.skeleton, d.motion);
      const PartSlots s = part_slots(canonicalize_rig(sk2, m2, 20.0));
      std::vector<PartSlot> swapped;
      for (PartSlot g : plain.geometric) swapped.push_back(other_side(g));
      if (facing_known) CHECK(s.geometric == swapped);
    }
    // A zero pose that lies flat (each joint's first child along its +X): a degenerate bind
    // pose, read from the motion; the names' slots stay, geometry on the mean pose mostly agrees
    // with geometry on the real rest pose, and the scale comes from that standing pose.
    const auto r = reexpress(d.skeleton, d.motion, flat_bind_frames(d.skeleton));
    if (!r) continue;
    const CanonicalClip cf = canonicalize_rig(r->first, r->second, 20.0);
    if (bones_along_one_axis(r->first) < 0.55) continue;  // a rig of many branches stays no line
    INFO("flat bind pose");
    CHECK(degenerate_bind_pose(cf));
    const PartSlots s = part_slots(cf);
    CHECK(s.hard == plain.hard);
    ++flat_rigs;
    for (std::size_t j = 0; j < s.geometric.size(); ++j) {
      ++flat_joints;
      flat_geo_agree += s.geometric[j] == plain.geometric[j];
    }
    const double ratio = cf.frame.scale / c.frame.scale;
    if (std::abs(std::log(ratio)) > std::abs(std::log(worst_scale))) {
      worst_scale = ratio;
      worst_scale_file = path.filename().string();
    }
    CHECK(ratio > 0.75);
    CHECK(ratio < 1.33);
  }
  WARN("turned rigs " << turned_rigs << ", rolled " << rolled_rigs << " of " << rolled_tried << " stood up by the root, A-posed " << a_posed << ", flat bind poses " << flat_rigs << ": geometry agrees on "
                      << flat_geo_agree << " of " << flat_joints << " joints; scale ratio furthest from 1: " << worst_scale
                      << " (" << worst_scale_file << "); front and back told by nothing: " << ambiguous);
  CHECK(ambiguous.size() < 40);  // human_classic18/example.bvh when measured
  CHECK(turned_rigs >= 10);
  CHECK(rolled_rigs == rolled_tried);  // every rig whose rest pose stands, stood up again
  CHECK(a_posed >= 5);
  CHECK(flat_rigs >= 10);
  CHECK(flat_geo_agree >= 0.9 * static_cast<double>(flat_joints));
}

TEST_CASE("real rigs: the canonical frame faces where the rig faces", "[skeleton][shared][parts]") {
  const auto files = shared_bvh_files();
  if (files.empty()) {
    WARN("../shared/data/bvh not found: skipped");
    return;
  }
  // The rigs whose root is authored another way than facing +Z: the dog's left is its root's
  // +Z (its bones lie along +X in the zero pose), LaFAN's too, the chicken's (3ds Max Biped)
  // +Y. Every clip of one rig finds the same; the others keep the default (+X).
  const std::map<std::string, Vec3> lefts = {{"dog", {0, 0, 1}}, {"human_lafan22", {0, 0, 1}}, {"chicken", {0, 1, 0}}};
  std::string changed;
  for (const auto& path : files) {
    INFO(path.string());
    const auto d = load_short(path);
    const CanonicalClip c = canonicalize_rig(d.skeleton, d.motion, 20.0);
    const Vec3 l = c.frame.root_left;
    // The rigs whose zero pose is a bind pose with the bones along one axis are those three.
    if (d.motion.frames() > 1) CHECK(degenerate_bind_pose(c) == (lefts.count(rig_of(path)) > 0));
    if (!(l[0] == 1.0)) changed += path.filename().string() + " ";
    const auto it = lefts.find(rig_of(path));
    const Vec3 expect = it == lefts.end() ? Vec3{1, 0, 0} : it->second;
    if (rig_of(path) != "rigid_object") CHECK((l[0] == expect[0] && l[1] == expect[1] && l[2] == expect[2]));
    // Facing where it goes: over a walking clip the root travels along +Z of the canonical frame.
    const std::string name = path.filename().string();
    if (name == "Dog_example.bvh" || name == "go2props_go2.bvh" || name == "cmu_12_01_walk.bvh") {
      const index_t T = c.positions.extents()[0];
      CHECK(c.positions(T - 1, 0, 2) - c.positions(0, 0, 2) > 2 * std::abs(c.positions(T - 1, 0, 0) - c.positions(0, 0, 0)));
    }
  }
  WARN("files whose root's left is not +X: " << (changed.empty() ? "none" : changed));
}

TEST_CASE("the dog's and the chicken's parts", "[skeleton][shared][parts]") {
  const fs::path dir = fs::path(SAMOR_SHARED_DIR) / "data" / "bvh";
  if (!fs::is_directory(dir)) {
    WARN("../shared/data/bvh not found: skipped");
    return;
  }
  struct Expect {
    const char* file;
    std::vector<std::pair<const char*, PartSlot>> joints;
  };
  const Expect cases[] = {
      {"dog/Dog_example.bvh",
       {{"Head", PartSlot::head}, {"Spine1", PartSlot::spine}, {"LeftHand", PartSlot::front_left},
        {"RightForeArm", PartSlot::front_right}, {"LeftFoot", PartSlot::hind_left}, {"RightUpLeg", PartSlot::hind_right},
        {"Tail1", PartSlot::tail}, {"Hips", PartSlot::root}}},
      {"dog/dog_std.bvh",
       {{"Head", PartSlot::head}, {"LeftArm", PartSlot::front_left}, {"RightHand", PartSlot::front_right},
        {"LeftLeg", PartSlot::hind_left}, {"RightFoot", PartSlot::hind_right}, {"Tail", PartSlot::tail}}},
      {"chicken/Chicken_TPOSE.bvh",
       {{"Bip01_Head", PartSlot::head}, {"BN_Finger_L_02", PartSlot::front_left}, {"BN_Finger_R_01", PartSlot::front_right},
        {"Bip01_L_Foot", PartSlot::hind_left}, {"Bip01_R_Toe2Nub", PartSlot::hind_right}, {"BN_Tail_03", PartSlot::tail}}},
      {"chicken/Chicken_Walk.bvh",
       {{"Bip01_Neck1", PartSlot::head}, {"BN_Finger_L_01", PartSlot::front_left}, {"Bip01_R_Calf", PartSlot::hind_right},
        {"Bip01_L_Thigh", PartSlot::hind_left}, {"BN_Tail_02", PartSlot::tail}}},
      {"human_cmu31/01_01.bvh",
       {{"Head", PartSlot::head}, {"Spine1", PartSlot::spine}, {"LeftForeArm", PartSlot::front_left},
        {"RThumb", PartSlot::front_right}, {"LeftToeBase", PartSlot::hind_left}, {"RightUpLeg", PartSlot::hind_right}}},
  };
  for (const auto& c : cases) {
    const auto d = load_short(dir / c.file);
    const PartSlots slots = part_slots(canonicalize(d.skeleton, d.motion, 20.0));
    for (const auto& [name, slot] : c.joints) {
      INFO(c.file << ": " << name);
      const int j = d.skeleton.find(name);
      REQUIRE(j >= 0);
      CHECK(part_slot_name(slots.hard[static_cast<std::size_t>(j)]) == std::string(part_slot_name(slot)));
    }
  }
}

TEST_CASE("names of every shared rig normalize to clean pieces", "[skeleton][shared][names]") {
  const auto files = shared_bvh_files();
  if (files.empty()) {
    WARN("../shared/data/bvh not found: skipped");
    return;
  }
  std::map<std::string, bool> seen_rig;
  index_t sided = 0, names = 0;
  for (const auto& path : files) {
    if (seen_rig[rig_of(path)]) continue;
    seen_rig[rig_of(path)] = true;
    const auto d = io::read_bvh(path);
    for (const auto& raw : d.skeleton.names) {
      INFO(rig_of(path) << ": '" << raw << "'");
      const NormalizedName n = normalize_joint_name(raw);
      ++names;
      sided += n.side != NameSide::none;
      CHECK(!n.text().empty());
      for (const auto& p : n.pieces) {
        CHECK(!p.empty());
        for (char ch : p) CHECK((std::islower(static_cast<unsigned char>(ch)) || std::isdigit(static_cast<unsigned char>(ch))));
        CHECK(p != "mixamorig");
        CHECK(p != "left");
        CHECK(p != "right");
      }
      // A side written in the name is found, whatever the convention.
      const std::string low = detail::lower(raw);
      if (low.find("left") != std::string::npos) CHECK(n.side == NameSide::left);
      if (low.find("right") != std::string::npos) CHECK(n.side == NameSide::right);
    }
  }
  CHECK(seen_rig.size() >= 18);
  CHECK(sided > names / 4);
}
