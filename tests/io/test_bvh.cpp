// SPDX-License-Identifier: MIT
// BVH: every shared file loads (counts checked against SOURCES.md), the malformed one fails
// strictly naming its line and loads leniently with a warning, one synthetic text per error
// kind (each with its line), the spellings real files use (CRLF, CR, tabs, e-005, BOM, names
// with ':' and spaces, several ROOTs), size limits refused up front, write -> read round trips
// of synthetic and shared files, atomic writes, forward kinematics computed by hand and
// against Blender's importer (tests/io/fixtures/bvh_fk, made by tools/make_fk_fixtures.sh).

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>

#include <nlohmann/json.hpp>

#include "../test_util.hpp"

#include <samor/io.hpp>
#include <samor/skeleton.hpp>

using namespace samor;
using io::BvhData;
using io::BvhOptions;
using io::format_bvh;
using io::parse_bvh;
using io::read_bvh;
using io::write_bvh;
namespace fs = std::filesystem;
using Catch::Matchers::Contains;
using Catch::Matchers::StartsWith;
using Catch::Matchers::EndsWith;

namespace {

const fs::path shared_bvh_dir = fs::path(SAMOR_SHARED_DIR) / "data" / "bvh";
const fs::path fixture_dir = fs::path(SAMOR_TESTS_DIR) / "io" / "fixtures" / "bvh_fk";

/// Every .bvh under the shared data (sorted), or empty with a WARN when it is absent.
std::vector<fs::path> shared_files(bool malformed) {
  std::vector<fs::path> out;
  if (!fs::is_directory(shared_bvh_dir)) return out;
  for (const auto& e : fs::recursive_directory_iterator(shared_bvh_dir)) {
    if (!e.is_regular_file() || e.path().extension() != ".bvh") continue;
    const bool in_malformed = fs::relative(e.path(), shared_bvh_dir).begin()->string() == "malformed";
    if (in_malformed == malformed) out.push_back(e.path());
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::string rel(const fs::path& p) { return fs::relative(p, shared_bvh_dir).generic_string(); }

/// A fresh directory under the system temp dir, removed at the end.
struct TempDir {
  fs::path path;
  TempDir() {
    static int counter = 0;
    path = fs::temp_directory_path() / ("samor_bvh_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::permissions(path, fs::perms::owner_all, fs::perm_options::add, ec);
    fs::remove_all(path, ec);
  }
};

std::string read_text(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// The parse_error message of parsing text (FAIL if it parses or throws something else).
std::string parse_failure(const std::string& text, BvhOptions opt = {}) {
  try {
    (void)parse_bvh(text, "t.bvh", opt);
  } catch (const parse_error& e) {
    return e.what();
  }
  FAIL("parsed without a parse_error:\n" << text);
  return {};
}

// A small valid file: three joints, ZXY root with 6 channels, XYZ child, a child with
// position channels only, an End Site; frame 1 posed, frame 2 all zero.
const std::string tiny_bvh =
    "HIERARCHY\n"
    "ROOT root\n"
    "{\n"
    "  OFFSET 1 2 3\n"
    "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    "  JOINT a\n"
    "  {\n"
    "    OFFSET 0 10 0\n"
    "    CHANNELS 3 Xrotation Yrotation Zrotation\n"
    "    JOINT b\n"
    "    {\n"
    "      OFFSET 5 0 0\n"
    "      CHANNELS 3 Xposition Yposition Zposition\n"
    "      End Site\n"
    "      {\n"
    "        OFFSET 0 0 2\n"
    "      }\n"
    "    }\n"
    "  }\n"
    "}\n"
    "MOTION\n"
    "Frames: 2\n"
    "Frame Time: 0.04\n"
    "10 20 30 90 90 0 90 90 0 0 0 4\n"
    "0 0 0 0 0 0 0 0 0 0 0 0\n";

/// Requires equal hierarchy and channel layout, and values within rel_tol; returns the
/// largest relative difference of the motion values (and frame time).
double require_same(const BvhData& a, const BvhData& b, double rel_tol) {
  const Skeleton& x = a.skeleton;
  const Skeleton& y = b.skeleton;
  REQUIRE(x.names == y.names);
  REQUIRE(x.parents == y.parents);
  REQUIRE(x.channels == y.channels);
  REQUIRE(x.end_sites.size() == y.end_sites.size());
  double worst = 0;
  auto rel_err = [](double u, double v) { return std::abs(u - v) / std::max(1e-300, std::max(std::abs(u), std::abs(v))); };
  auto track = [&](double u, double v) {
    if (u == v) return;
    worst = std::max(worst, rel_err(u, v));
  };
  for (std::size_t j = 0; j < x.offsets.size(); ++j)
    for (int k = 0; k < 3; ++k) track(x.offsets[j][k], y.offsets[j][k]);
  for (std::size_t e = 0; e < x.end_sites.size(); ++e) {
    REQUIRE(x.end_sites[e].parent == y.end_sites[e].parent);
    for (int k = 0; k < 3; ++k) track(x.end_sites[e].offset[k], y.end_sites[e].offset[k]);
  }
  REQUIRE(a.motion.data.extents() == b.motion.data.extents());
  track(a.motion.frame_time, b.motion.frame_time);
  const index_t n = a.motion.data.size();
  for (index_t i = 0; i < n; ++i) track(a.motion.data.data()[i], b.motion.data.data()[i]);
  REQUIRE(worst <= rel_tol);
  return worst;
}

/// The first `frames` frames of a motion.
Motion first_frames(const Motion& m, index_t frames) {
  Motion out;
  out.frame_time = m.frame_time;
  const index_t T = std::min(frames, m.frames()), C = m.data.extents()[1];
  out.data = Tensor<double, dynamic_shape<2>>({T, C});
  std::copy(m.data.data(), m.data.data() + T * C, out.data.data());
  return out;
}

Vec3 position(const Pose& p, index_t t, index_t j) {
  return {p.positions(t, j, 0), p.positions(t, j, 1), p.positions(t, j, 2)};
}

void require_vec(const Vec3& a, const Vec3& b, double tol) {
  INFO("(" << a[0] << ", " << a[1] << ", " << a[2] << ") vs expected (" << b[0] << ", " << b[1] << ", " << b[2]
           << ")");
  REQUIRE(norm(a - b) <= tol);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Shared files
// ---------------------------------------------------------------------------------------------

TEST_CASE("bvh: every shared file loads strictly, with the counts SOURCES.md lists", "[io][bvh]") {
  if (!fs::is_directory(shared_bvh_dir)) {
    WARN("skipped: no shared data at " << shared_bvh_dir);
    return;
  }
  // | file | joints | frames | fps | ...
  std::map<std::string, std::pair<index_t, index_t>> listed;
  {
    std::istringstream in(read_text(shared_bvh_dir / "SOURCES.md"));
    std::string line;
    while (std::getline(in, line)) {
      std::vector<std::string> cells;
      std::stringstream ss(line);
      std::string cell;
      while (std::getline(ss, cell, '|')) {
        const auto b = cell.find_first_not_of(' '), e = cell.find_last_not_of(' ');
        cells.push_back(b == std::string::npos ? "" : cell.substr(b, e - b + 1));
      }
      if (cells.size() > 4 && cells[1].size() > 4 && cells[1].substr(cells[1].size() - 4) == ".bvh")
        listed[cells[1]] = {std::stoll(cells[2]), std::stoll(cells[3])};
    }
  }
  const auto files = shared_files(false);
  REQUIRE(files.size() >= 40);
  for (const auto& f : files) {
    const BvhData d = read_bvh(f);
    INFO(rel(f) << ": " << d.skeleton.joint_count() << " joints, " << d.skeleton.end_sites.size() << " End Sites, "
                << d.skeleton.channel_count() << " channels, " << d.motion.frames() << " frames at "
                << d.motion.fps() << " fps");
    CHECK(d.warnings.empty());
    CHECK_NOTHROW(d.skeleton.validate());
    CHECK(d.motion.data.extents()[1] == d.skeleton.channel_count());
    CHECK(d.motion.frames() >= 1);
    CHECK(d.motion.frame_time > 0);
    const auto it = listed.find(rel(f));
    if (it != listed.end()) {
      CHECK(d.skeleton.joint_count() == it->second.first);
      CHECK(d.motion.frames() == it->second.second);
    } else {
      WARN(rel(f) << " is not listed in SOURCES.md");
    }
    index_t non_finite = 0;
    for (index_t i = 0; i < d.motion.data.size(); ++i) non_finite += !std::isfinite(d.motion.data.data()[i]);
    CHECK(non_finite == 0);
  }
}

TEST_CASE("bvh: shared facts QUIRKS.md names", "[io][bvh]") {
  if (!fs::is_directory(shared_bvh_dir)) {
    WARN("skipped: no shared data at " << shared_bvh_dir);
    return;
  }
  // Names with ':'.
  const BvhData mix = read_bvh(shared_bvh_dir / "human_mixamo65" / "Walk-In-Circle.bvh");
  CHECK(mix.skeleton.names[0] == "mixamorig7:Hips");
  // Mixed rotation orders within one file.
  const BvhData cmu = read_bvh(shared_bvh_dir / "human_cmu43" / "08_01_trimmed.bvh");
  std::vector<std::array<int, 3>> orders;
  for (const auto& ch : cmu.skeleton.channels)
    if (!ch.empty()) orders.push_back(rotation_order(ch));
  std::sort(orders.begin(), orders.end());
  orders.erase(std::unique(orders.begin(), orders.end()), orders.end());
  CHECK(orders.size() >= 2);
  // The one-joint rigid object: a ROOT with only an End Site.
  const BvhData cup = read_bvh(shared_bvh_dir / "rigid_object" / "cup1.bvh");
  CHECK(cup.skeleton.joint_count() == 1);
  CHECK(cup.skeleton.end_sites.size() == 1);
  CHECK(cup.skeleton.channels[0].size() == 6);
  // The largest tree: 173 joints, 49 End Sites.
  const BvhData mh = read_bvh(shared_bvh_dir / "human_makehuman173" / "tpose.bvh");
  CHECK(mh.skeleton.joint_count() == 173);
  CHECK(mh.skeleton.end_sites.size() == 49);
  // 'Frame Time: 1' placeholders.
  CHECK(read_bvh(shared_bvh_dir / "human_mixamo24" / "traj-example.bvh").motion.frame_time == 1.0);
}

TEST_CASE("bvh: malformed/Boxing_Toes.bvh fails strictly at its extra line, loads leniently with a warning",
          "[io][bvh]") {
  if (!fs::is_directory(shared_bvh_dir)) {
    WARN("skipped: no shared data at " << shared_bvh_dir);
    return;
  }
  const auto bad = shared_files(true);
  REQUIRE(!bad.empty());
  for (const auto& f : bad) {
    INFO(rel(f));
    std::string msg;
    try {
      (void)read_bvh(f);
    } catch (const parse_error& e) {
      msg = e.what();
    }
    INFO("strict: " << msg);
    REQUIRE(!msg.empty());
    REQUIRE_THAT(msg, StartsWith(f.string() + ":"));
    const BvhData d = read_bvh(f, BvhOptions{.strict = false});
    REQUIRE(d.warnings.size() == 1);
    INFO("lenient: " << d.warnings[0]);
    REQUIRE_THAT(d.warnings[0], StartsWith(f.string() + ":"));
    if (f.filename() == "Boxing_Toes.bvh") {
      // 'Frames: 3069' on line 128, data on lines 130..3199: the 3070th frame is line 3199.
      REQUIRE_THAT(msg, StartsWith(f.string() + ":3199: expected 3069 frames ('Frames: 3069' on line 128)"));
      REQUIRE_THAT(d.warnings[0], StartsWith(f.string() + ":128: 'Frames: 3069' but the file has 3070 data lines"));
      REQUIRE(d.motion.frames() == 3070);
      REQUIRE(d.skeleton.joint_count() == 21);
    }
  }
}

// Real captures that need no ../shared: Debian's assimp-testmodels ships three BVH files under a
// BSD licence (the CMU subject 1 clips as converted by cgspeed, and a boxing clip whose rotation
// order is ZXY and whose frame count is one short).
TEST_CASE("bvh: Debian's assimp-testmodels captures: counts, rotation orders, the boxing clip's extra frame", "[io][bvh]") {
  const fs::path dir = "/usr/share/assimp/models/BVH";
  if (!fs::is_directory(dir)) {
    WARN("skipped: no " << dir << " (Debian: apt-get install assimp-testmodels)");
    return;
  }
  for (const char* name : {"01_01.bvh", "01_03.bvh"}) {
    INFO(name);
    const BvhData d = read_bvh(dir / name);
    CHECK(d.warnings.empty());
    CHECK(d.skeleton.joint_count() == 31);
    CHECK(d.skeleton.end_sites.size() == 7);
    CHECK(d.skeleton.channel_count() == 96);
    CHECK(d.motion.frames() == (std::string(name) == "01_01.bvh" ? 2752 : 4511));
    CHECK(std::abs(d.motion.fps() - 120) < 1e-3);
    CHECK(rotation_order(d.skeleton.channels[0]) == std::array<int, 3>{2, 1, 0});  // Zrotation Yrotation Xrotation
    // A person standing up: in the first frame the head is the highest joint and well above the hips.
    const Pose p = forward_kinematics(d.skeleton, first_frames(d.motion, 1));
    const auto head = static_cast<index_t>(std::find(d.skeleton.names.begin(), d.skeleton.names.end(), "Head") - d.skeleton.names.begin());
    REQUIRE(head < d.skeleton.joint_count());
    for (index_t j = 0; j < d.skeleton.joint_count(); ++j) CHECK(p.positions(0, j, 1) <= p.positions(0, head, 1) + 1e-9);
    CHECK(p.positions(0, head, 1) - p.positions(0, 0, 1) > 3);  // CMU units: the body is about 17 tall
  }
  const fs::path boxing = dir / "Boxing_Toes.bvh";
  std::string msg;
  try {
    (void)read_bvh(boxing);
  } catch (const parse_error& e) {
    msg = e.what();
  }
  REQUIRE_THAT(msg, StartsWith(boxing.string() + ":3199: expected 3069 frames ('Frames: 3069' on line 128)"));
  const BvhData d = read_bvh(boxing, BvhOptions{.strict = false});
  REQUIRE(d.warnings.size() == 1);
  CHECK(d.motion.frames() == 3070);
  CHECK(d.skeleton.joint_count() == 21);
  CHECK(rotation_order(d.skeleton.channels[0]) == std::array<int, 3>{2, 0, 1});  // Zrotation Xrotation Yrotation
}

// ---------------------------------------------------------------------------------------------
// Error kinds, each with its line
// ---------------------------------------------------------------------------------------------

namespace {
/// tiny_bvh with the text of line `line` (1-based) replaced (or removed when `with` is null).
std::string edit_line(int line, const char* with) {
  std::istringstream in(tiny_bvh);
  std::string l, out;
  for (int n = 1; std::getline(in, l); ++n) {
    if (n == line) {
      if (!with) continue;
      l = with;
    }
    out += l + "\n";
  }
  return out;
}
}  // namespace

TEST_CASE("bvh: every kind of malformed text throws parse_error naming its line", "[io][bvh]") {
  REQUIRE_NOTHROW(parse_bvh(tiny_bvh, "t.bvh"));
  struct Case {
    const char* what;
    std::string text;
    const char* starts;  // expected message start
  };
  const std::vector<Case> cases = {
      {"empty", "", "t.bvh:1: expected HIERARCHY, found end of file"},
      {"no HIERARCHY", edit_line(1, "HIERARCH"), "t.bvh:1: expected HIERARCHY, found 'HIERARCH'"},
      {"no ROOT", edit_line(2, "JOINT root"), "t.bvh:2: expected ROOT, found 'JOINT'"},
      {"no name", edit_line(2, "ROOT   "), "t.bvh:2: expected a joint name after ROOT"},
      {"no '{'", edit_line(3, "OFFSET 1 2 3"), "t.bvh:3: expected '{' opening ROOT 'root' (line 2), found 'OFFSET'"},
      {"OFFSET short", edit_line(8, "    OFFSET 0 10"), "t.bvh:8: expected 3 numbers after OFFSET of JOINT 'a' (line 6), found 2"},
      {"OFFSET non-numeric", edit_line(8, "    OFFSET 0 1O 0"), "t.bvh:8: expected a number (OFFSET y of JOINT 'a' (line 6)), found '1O'"},
      {"OFFSET twice", edit_line(9, "    OFFSET 0 1 0"), "t.bvh:9: expected one OFFSET in JOINT 'a' (line 6), found a second"},
      {"no OFFSET", edit_line(8, nullptr), "t.bvh:18: expected OFFSET in JOINT 'a' (line 6), found '}'"},
      {"unknown channel", edit_line(9, "    CHANNELS 3 Xrotation Yrotation Wrotation"),
       "t.bvh:9: expected a channel name (Xposition Yposition Zposition Xrotation Yrotation Zrotation) as channel 3 of "
       "JOINT 'a' (line 6), found 'Wrotation'"},
      {"count > names", edit_line(9, "    CHANNELS 4 Xrotation Yrotation Zrotation"),
       "t.bvh:9: expected 4 channel names after 'CHANNELS 4' of JOINT 'a' (line 6), found 3"},
      {"count < names", edit_line(9, "    CHANNELS 2 Xrotation Yrotation Zrotation"),
       "t.bvh:9: expected 2 channel names after 'CHANNELS 2' of JOINT 'a' (line 6), found 3"},
      {"bad count", edit_line(9, "    CHANNELS -3 Xrotation Yrotation Zrotation"),
       "t.bvh:9: expected a channel count (a non-negative integer) after CHANNELS of JOINT 'a' (line 6), found '-3'"},
      {"too many channels", edit_line(9, "    CHANNELS 65"), "t.bvh:9: expected at most 64 channels for JOINT 'a'"},
      {"CHANNELS twice", edit_line(8, "    CHANNELS 0"), "t.bvh:9: expected one CHANNELS line in JOINT 'a' (line 6)"},
      {"unknown keyword", edit_line(8, "    OFSET 0 10 0"),
       "t.bvh:8: expected OFFSET, CHANNELS, JOINT, End Site or '}' in JOINT 'a' (line 6), found 'OFSET'"},
      {"CHANNELS in End Site", edit_line(16, "        CHANNELS 0"),
       "t.bvh:16: expected OFFSET or '}' in the End Site of 'b' (line 14), found 'CHANNELS'"},
      {"End without Site", edit_line(14, "      End Sight"), "t.bvh:14: expected 'End Site', found 'End' followed by 'Sight'"},
      {"missing '}'", edit_line(20, nullptr), "t.bvh:20: expected '}' closing ROOT 'root' (line 2), found 'MOTION'"},
      {"extra '}'", edit_line(20, "}\n}"), "t.bvh:21: expected ROOT or MOTION after the hierarchy, found '}'"},
      {"no MOTION", edit_line(21, nullptr), "t.bvh:21: expected ROOT or MOTION after the hierarchy, found 'Frames:'"},
      {"no Frames", edit_line(22, nullptr), "t.bvh:22: expected 'Frames:', found 'Frame'"},
      {"Frames non-numeric", edit_line(22, "Frames: two"),
       "t.bvh:22: expected a frame count (a non-negative integer) after 'Frames:', found 'two'"},
      {"Frames negative", edit_line(22, "Frames: -2"),
       "t.bvh:22: expected a frame count (a non-negative integer) after 'Frames:', found '-2'"},
      {"Frames without value", edit_line(22, "Frames:"), "t.bvh:22: expected a value after 'Frames:', found end of line"},
      {"no Frame Time", edit_line(23, nullptr), "t.bvh:23: expected 'Frame Time:' after 'Frames:' (line 22), found '10'"},
      {"Frame Time non-numeric", edit_line(23, "Frame Time: fast"), "t.bvh:23: expected a number after 'Frame Time:', found 'fast'"},
      {"Frame Time negative", edit_line(23, "Frame Time: -0.04"), "t.bvh:23: expected a positive frame time, found '-0.04'"},
      {"Frame Time zero", edit_line(23, "Frame Time: 0"), "t.bvh:23: expected a positive frame time, found '0'"},
      {"Frame Time nan", edit_line(23, "Frame Time: nan"), "t.bvh:23: expected a number after 'Frame Time:', found 'nan'"},
      {"missing values", edit_line(25, "0 0 0 0 0 0 0 0 0 0 0"), "t.bvh:25: expected 12 values in frame 2, found 11"},
      {"extra values", edit_line(25, "0 0 0 0 0 0 0 0 0 0 0 0 0"), "t.bvh:25: expected 12 values in frame 2, found 13"},
      {"non-numeric value", edit_line(25, "0 0 0 0 0 0 0 x 0 0 0 0"),
       "t.bvh:25: expected a number (frame 2, value 8 of 12), found 'x'"},
      {"inf value", edit_line(24, "10 20 30 90 90 0 90 90 0 0 0 inf"),
       "t.bvh:24: expected a number (frame 1, value 12 of 12), found 'inf'"},
      {"junk number", edit_line(24, "10 20 30 90 90 0 90 90 0 0 0 4e"),
       "t.bvh:24: expected a number (frame 1, value 12 of 12), found '4e'"},
      {"fewer frames", edit_line(25, nullptr), "t.bvh:24: expected 2 frames ('Frames: 2' on line 22), found 1 at end of file"},
      {"more frames", edit_line(25, "0 0 0 0 0 0 0 0 0 0 0 0\n1 1 1 1 1 1 1 1 1 1 1 1"),
       "t.bvh:26: expected 2 frames ('Frames: 2' on line 22), found more: frame 3 here"},
      {"absurd frame count", edit_line(22, "Frames: 1000000"),
       "t.bvh:22: expected a frame count the file can hold, found 'Frames: 1000000'"},
      {"beyond max_frames", edit_line(22, "Frames: 10000001"),
       "t.bvh:22: expected at most 10000000 frames (BvhOptions::max_frames), found 'Frames: 10000001'"},
      {"text after frame time", edit_line(23, "Frame Time: 0.04 0.05"),
       "t.bvh:23: expected end of line after the frame time, found '0.05'"},
      // The pipeline computes in float: a value float cannot hold is refused like inf.
      {"value beyond float", edit_line(24, "10 20 30 90 90 0 90 90 0 0 0 1e39"),
       "t.bvh:24: expected a number within float range (magnitude at most 3.4e38) (frame 1, value 12 of 12), found '1e39'"},
      {"OFFSET beyond float", edit_line(8, "    OFFSET 0 -4e38 0"),
       "t.bvh:8: expected a number within float range (magnitude at most 3.4e38) (OFFSET y of JOINT 'a' (line 6)), found '-4e38'"},
      {"repeated channel", edit_line(9, "    CHANNELS 3 Xrotation Yrotation Xrotation"),
       "t.bvh:9: expected each channel once in CHANNELS, found 'Xrotation' again (channel 3 of JOINT 'a' (line 6))"},
      {"repeated joint name", edit_line(10, "    JOINT a"),
       "t.bvh:10: expected a joint name not used before, found 'a' again (first on line 6)"},
  };
  for (const auto& c : cases) {
    INFO(c.what);
    const std::string msg = parse_failure(c.text);
    INFO(msg);
    CHECK_THAT(msg, StartsWith(c.starts));
    // Lenient mode tolerates only a frame-count mismatch (and a zero frame time).
    const std::string w(c.what);
    const bool lenient_reads = w == "fewer frames" || w == "more frames" || w == "absurd frame count" ||
                               w == "Frame Time zero" || w == "repeated channel" || w == "repeated joint name";
    if (!lenient_reads)
      CHECK_THAT(parse_failure(c.text, BvhOptions{.strict = false}), StartsWith(c.starts));
  }
  // Lenient mode keeps a repeated channel or joint name, with a warning naming the line; a name
  // with spaces is kept whole in both modes, with a warning (3ds Max Biped names: "Bip01 L Thigh").
  {
    const auto rep_channel = parse_bvh(edit_line(9, "    CHANNELS 3 Xrotation Yrotation Xrotation"), "t.bvh", BvhOptions{.strict = false});
    REQUIRE(rep_channel.warnings.size() == 1);
    CHECK_THAT(rep_channel.warnings[0], StartsWith("t.bvh:9: CHANNELS has 'Xrotation' again"));
    const auto rep_name = parse_bvh(edit_line(10, "    JOINT a"), "t.bvh", BvhOptions{.strict = false});
    REQUIRE(rep_name.warnings.size() == 1);
    CHECK_THAT(rep_name.warnings[0], StartsWith("t.bvh:10: joint name 'a' is used again (first on line 6)"));
    CHECK(rep_name.skeleton.names == std::vector<std::string>{"root", "a", "a"});
    const auto spaced = parse_bvh(edit_line(10, "    JOINT Bip01 L Thigh"), "t.bvh");
    REQUIRE(spaced.warnings.size() == 1);
    CHECK_THAT(spaced.warnings[0], StartsWith("t.bvh:10: joint name 'Bip01 L Thigh' has spaces"));
    CHECK(spaced.skeleton.names[2] == "Bip01 L Thigh");
    // Several such names: still one warning, the first named and the others counted.
    std::string two = edit_line(10, "    JOINT Bip01 L Thigh");
    two.replace(two.find("JOINT a"), 7, "JOINT Bip01 Spine");
    const auto spaced2 = parse_bvh(two, "t.bvh");
    REQUIRE(spaced2.warnings.size() == 1);
    CHECK_THAT(spaced2.warnings[0], StartsWith("t.bvh:6: joint name 'Bip01 Spine' has spaces"));
    CHECK_THAT(spaced2.warnings[0], EndsWith("(and 1 more joint names with spaces)"));
    CHECK(parse_bvh(tiny_bvh, "t.bvh").warnings.empty());
  }
  // CHANNELS after the joint's first child.
  const std::string late = "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nJOINT c\n{\nOFFSET 0 1 0\n}\nCHANNELS 0\n}\n"
                           "MOTION\nFrames: 1\nFrame Time: 1\n";
  CHECK_THAT(parse_failure(late),
             StartsWith("t.bvh:9: expected CHANNELS of ROOT 'r' (line 2) before its first JOINT or End Site"));
  // Unprintable bytes are escaped and long tokens cut in messages.
  CHECK_THAT(parse_failure(std::string("HIER\x01\xff") + std::string(100, 'A')),
             StartsWith("t.bvh:1: expected HIERARCHY, found 'HIER\\x01\\xffAAAA"));
  CHECK_THAT(parse_failure(std::string("HIER\x01\xff") + std::string(100, 'A')), Contains("A...'"));
}

TEST_CASE("bvh: lenient mode reads the data lines present and warns", "[io][bvh]") {
  const BvhOptions lenient{.strict = false};
  {  // fewer lines than declared
    const BvhData d = parse_bvh(edit_line(22, "Frames: 5"), "t.bvh", lenient);
    REQUIRE(d.motion.frames() == 2);
    REQUIRE(d.warnings.size() == 1);
    CHECK(d.warnings[0] == "t.bvh:22: 'Frames: 5' but the file has 2 data lines (the last on line 25); read 2 frames");
  }
  {  // more lines than declared
    const BvhData d = parse_bvh(edit_line(22, "Frames: 1"), "t.bvh", lenient);
    REQUIRE(d.motion.frames() == 2);
    REQUIRE(d.warnings.size() == 1);
    CHECK_THAT(d.warnings[0], StartsWith("t.bvh:22: 'Frames: 1' but the file has 2 data lines"));
    CHECK(d.motion.data(1, 0) == 0.0);
    CHECK(d.motion.data(0, 11) == 4.0);
  }
  {  // an absurd declared count costs nothing: the buffer is sized from the lines present
    const BvhData d = parse_bvh(edit_line(22, "Frames: 9999999"), "t.bvh", lenient);
    REQUIRE(d.motion.frames() == 2);
    REQUIRE(d.warnings.size() == 1);
  }
  {  // zero frame time
    const BvhData d = parse_bvh(edit_line(23, "Frame Time: 0"), "t.bvh", lenient);
    REQUIRE(d.motion.frame_time == 0.0);
    REQUIRE(d.warnings.size() == 1);
    CHECK_THAT(d.warnings[0], StartsWith("t.bvh:23: frame time is 0"));
  }
  // Strict is the default and never warns.
  CHECK(parse_bvh(tiny_bvh, "t.bvh").warnings.empty());
}

TEST_CASE("bvh: size limits are refused before memory is spent", "[io][bvh]") {
  // max_joints
  std::string chain = "HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 1 Zrotation\n";
  for (int i = 1; i < 10; ++i) chain += "JOINT j" + std::to_string(i) + "\n{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n";
  for (int i = 0; i < 10; ++i) chain += "}\n";
  chain += "MOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0 0 0 0 0 0 0 0\n";
  REQUIRE(parse_bvh(chain, "c.bvh").skeleton.joint_count() == 10);
  REQUIRE(parse_bvh(chain, "c.bvh", BvhOptions{.max_joints = 10}).skeleton.joint_count() == 10);
  std::string msg;
  try {
    (void)parse_bvh(chain, "c.bvh", BvhOptions{.max_joints = 9});
  } catch (const parse_error& e) {
    msg = e.what();
  }
  CHECK(msg == "c.bvh:38: expected at most 9 joints (BvhOptions::max_joints), found more");
  // max_frames, declared and present
  try {
    (void)parse_bvh(chain, "c.bvh", BvhOptions{.max_frames = 0});
    FAIL("max_frames = 0 accepted a frame");
  } catch (const parse_error& e) {
    CHECK_THAT(e.what(), StartsWith("c.bvh:53: expected at most 0 frames (BvhOptions::max_frames)"));
  }
  // A deep chain (no recursion in the parser): 4096 joints nest fine; 4097 are refused.
  auto deep = [](int n) {
    std::string s = "HIERARCHY\nROOT j\n{\nOFFSET 0 0 0\n";
    for (int i = 1; i < n; ++i) s += "JOINT j" + std::to_string(i) + "\n{\nOFFSET 0 1 0\n";
    for (int i = 0; i < n; ++i) s += "}\n";
    return s + "MOTION\nFrames: 1\nFrame Time: 0.1\n";
  };
  CHECK(parse_bvh(deep(4096), "d.bvh").skeleton.joint_count() == 4096);
  CHECK_THAT(parse_failure(deep(4097)), Contains("expected at most 4096 joints"));
  // A joint without channels: Frames: N frames of nothing.
  const BvhData none = parse_bvh(deep(3), "d.bvh");
  CHECK(none.motion.frames() == 1);
  CHECK(none.motion.data.extents()[1] == 0);
  CHECK_THAT(parse_failure(deep(3) + "0\n"), StartsWith("t.bvh:17: expected no values (the skeleton has no channels), found '0'"));
}

// ---------------------------------------------------------------------------------------------
// Spellings
// ---------------------------------------------------------------------------------------------

TEST_CASE("bvh: CRLF, CR, tabs, exponents, BOM, case, braces on the name line, odd names, several ROOTs",
          "[io][bvh]") {
  const BvhData ref = parse_bvh(tiny_bvh, "t.bvh");
  auto replace_all = [](std::string s, const std::string& from, const std::string& to) {
    for (std::size_t at = 0; (at = s.find(from, at)) != std::string::npos; at += to.size()) s.replace(at, from.size(), to);
    return s;
  };
  SECTION("CRLF") { require_same(parse_bvh(replace_all(tiny_bvh, "\n", "\r\n"), "t.bvh"), ref, 0); }
  SECTION("CR only") { require_same(parse_bvh(replace_all(tiny_bvh, "\n", "\r"), "t.bvh"), ref, 0); }
  SECTION("tabs and blank lines") {
    std::string s = replace_all(tiny_bvh, "  ", "\t");
    s = replace_all(s, "Frames: 2", "Frames:\t2");
    s = replace_all(s, "Frame Time: 0.04", "Frame Time:\t0.04\t");
    s = replace_all(s, " 0 0 4\n", "\t0\t0   4  \n\n   \n");
    require_same(parse_bvh(s, "t.bvh"), ref, 0);
  }
  SECTION("exponents and signs") {
    std::string s = replace_all(tiny_bvh, "10 20 30 90 90 0 90 90 0 0 0 4", "1.0E+001 2e1 +30 9.0e+001 90. 0.0 90 90 -0 0e-005 0 4.000000e+000");
    s = replace_all(s, "OFFSET 0 0 2", "OFFSET 1e-400 -0.0 .2e1");  // too small for a double: 0
    require_same(parse_bvh(s, "t.bvh"), ref, 0);
    CHECK_THAT(parse_failure(replace_all(tiny_bvh, "OFFSET 0 0 2", "OFFSET 0 0 2e400")),
               StartsWith("t.bvh:16: expected a number within float range (magnitude at most 3.4e38) (OFFSET z of the End Site "
                          "of 'b' (line 14)), found '2e400'"));
    CHECK_THAT(parse_failure(replace_all(tiny_bvh, "OFFSET 0 0 2", "OFFSET 0 0 ++2")), StartsWith("t.bvh:16:"));
    CHECK_THAT(parse_failure(replace_all(tiny_bvh, "OFFSET 0 0 2", "OFFSET 0 0 0x2")), StartsWith("t.bvh:16:"));
    CHECK_THAT(parse_failure(replace_all(tiny_bvh, "OFFSET 0 0 2", "OFFSET 0 0 2,0")), StartsWith("t.bvh:16:"));
  }
  SECTION("BOM and lower-case keywords, '{' on the name line, labels without spaces") {
    std::string s = "\xEF\xBB\xBF" + replace_all(tiny_bvh, "HIERARCHY", "hierarchy");
    s = replace_all(s, "ROOT root\n{", "Root root {");
    s = replace_all(s, "JOINT a\n  {", "joint a{");
    s = replace_all(s, "End Site\n      {", "end site {");
    s = replace_all(s, "Frames: 2", "FRAMES:2");
    s = replace_all(s, "Frame Time: 0.04", "Frame Time :0.04");
    s = replace_all(s, "CHANNELS 3 Xposition", "channels 3 XPOSITION");
    require_same(parse_bvh(s, "t.bvh"), ref, 0);
  }
  SECTION("names: the rest of the line, trimmed") {
    std::string s = replace_all(tiny_bvh, "ROOT root", "ROOT  mixamorig:Hips \t");
    s = replace_all(s, "JOINT a", "JOINT Bip01 L Fore-arm.001");
    s = replace_all(s, "JOINT b", "JOINT _b:{x}");
    const BvhData d = parse_bvh(s, "t.bvh");
    CHECK(d.skeleton.names == std::vector<std::string>{"mixamorig:Hips", "Bip01 L Fore-arm.001", "_b:{x}"});
    // ... and the writer keeps them.
    CHECK(parse_bvh(format_bvh(d.skeleton, d.motion), "w.bvh").skeleton.names == d.skeleton.names);
  }
  SECTION("several ROOTs") {
    const std::string two =
        "HIERARCHY\nROOT a\n{\n OFFSET 1 0 0\n CHANNELS 3 Xposition Yposition Zposition\n End Site\n {\n OFFSET 0 1 0\n }\n}\n"
        "ROOT b\n{\n OFFSET 0 0 1\n CHANNELS 1 Yrotation\n JOINT c\n {\n  OFFSET 1 0 0\n  CHANNELS 0\n }\n}\n"
        "MOTION\nFrames: 1\nFrame Time: 0.5\n5 6 7 90\n";
    const BvhData d = parse_bvh(two, "two.bvh");
    CHECK(d.skeleton.parents == std::vector<int>{-1, -1, 1});
    CHECK(d.skeleton.channel_count() == 4);
    const Pose p = forward_kinematics(d.skeleton, d.motion);
    require_vec(position(p, 0, 0), {5, 6, 7}, 1e-12);
    require_vec(position(p, 0, 1), {0, 0, 1}, 1e-12);
    require_vec(position(p, 0, 2), {0, 0, 0}, 1e-12);  // Ry(90) takes +x to -z
    require_same(parse_bvh(format_bvh(d.skeleton, d.motion), "w.bvh"), d, 0);
  }
  SECTION("End Site with a name, zero frames") {
    std::string s = replace_all(tiny_bvh, "End Site", "End Site tip");
    s = s.substr(0, s.find("Frames:")) + "Frames: 0\nFrame Time: 0.04\n";
    const BvhData d = parse_bvh(s, "t.bvh");
    CHECK(d.motion.frames() == 0);
    CHECK(d.skeleton.end_sites.size() == 1);
  }
}

// ---------------------------------------------------------------------------------------------
// Forward kinematics
// ---------------------------------------------------------------------------------------------

TEST_CASE("bvh: forward kinematics of a tiny file, computed by hand", "[io][bvh]") {
  const BvhData d = parse_bvh(tiny_bvh, "t.bvh");
  const Skeleton& sk = d.skeleton;
  REQUIRE(sk.names == std::vector<std::string>{"root", "a", "b"});
  REQUIRE(sk.parents == std::vector<int>{-1, 0, 1});
  REQUIRE(sk.channels[0] == std::vector<Channel>{Channel::x_position, Channel::y_position, Channel::z_position,
                                                  Channel::z_rotation, Channel::x_rotation, Channel::y_rotation});
  REQUIRE(rotation_order(sk.channels[0]) == std::array<int, 3>{2, 0, 1});  // ZXY
  REQUIRE(rotation_order(sk.channels[1]) == std::array<int, 3>{0, 1, 2});  // XYZ
  REQUIRE(sk.end_sites.size() == 1);
  REQUIRE(sk.end_sites[0].parent == 2);
  REQUIRE(d.motion.frame_time == 0.04);

  const Pose p = forward_kinematics(sk, d.motion);
  const auto ends = end_site_positions(sk, p);
  // Frame 1. Root: at its position channels (10, 20, 30), R0 = Rz(90) Rx(90) (ZXY, Y = 0):
  // R0 x = y, R0 y = z, R0 z = x. a = root + R0 (0, 10, 0) = (10, 20, 40).
  // Ra = Rx(90) Ry(90) (XYZ): Ra z = x. b's position channels (0, 0, 4) replace its OFFSET:
  // b = a + R0 Ra (0, 0, 4) = a + R0 (4, 0, 0) = (10, 24, 40). End Site: b has no rotation, so
  // b + R0 Ra (0, 0, 2) = (10, 26, 40).
  require_vec(position(p, 0, 0), {10, 20, 30}, 1e-12);
  require_vec(position(p, 0, 1), {10, 20, 40}, 1e-12);
  require_vec(position(p, 0, 2), {10, 24, 40}, 1e-12);
  require_vec({ends(0, 0, 0), ends(0, 0, 1), ends(0, 0, 2)}, {10, 26, 40}, 1e-12);
  // The other order would put a elsewhere: Rx(90) Rz(90) (0, 10, 0) = (-10, 0, 0).
  // Frame 2: all zero; position channels still replace the OFFSETs (root at 0, b on a).
  require_vec(position(p, 1, 0), {0, 0, 0}, 1e-12);
  require_vec(position(p, 1, 1), {0, 10, 0}, 1e-12);
  require_vec(position(p, 1, 2), {0, 10, 0}, 1e-12);
  require_vec({ends(1, 0, 0), ends(1, 0, 1), ends(1, 0, 2)}, {0, 10, 2}, 1e-12);
  // Rest pose from the OFFSETs alone.
  const auto rest = rest_positions(sk);
  require_vec({rest(2, 0), rest(2, 1), rest(2, 2)}, {6, 12, 3}, 1e-12);
}

TEST_CASE("bvh: forward kinematics matches Blender's importer on one file per rig family", "[io][bvh]") {
  if (!fs::is_directory(shared_bvh_dir)) {
    WARN("skipped: no shared data at " << shared_bvh_dir);
    return;
  }
  std::vector<fs::path> fixtures;
  for (const auto& e : fs::directory_iterator(fixture_dir))
    if (e.path().extension() == ".json") fixtures.push_back(e.path());
  std::sort(fixtures.begin(), fixtures.end());
  REQUIRE(fixtures.size() >= 5);
  for (const auto& fx : fixtures) {
    const auto j = nlohmann::json::parse(read_text(fx));
    const fs::path src = shared_bvh_dir / j.at("source").get<std::string>();
    INFO(fx.filename().string() << " <- " << rel(src));
    const BvhData d = read_bvh(src);
    const auto names = j.at("names").get<std::vector<std::string>>();
    REQUIRE(names == d.skeleton.names);
    // Blender may report a frame more than the file has (a 1-frame file gives 2): compare the
    // frames both have.
    const auto& all_frames = j.at("frames");
    REQUIRE(all_frames.size() >= 1);
    const std::size_t T = std::min<std::size_t>(all_frames.size(), static_cast<std::size_t>(d.motion.frames()));
    const nlohmann::json frames(std::vector<nlohmann::json>(all_frames.begin(), all_frames.begin() + static_cast<std::ptrdiff_t>(T)));
    const Pose p = forward_kinematics(d.skeleton, first_frames(d.motion, static_cast<index_t>(T)));
    // Blender works in float32 (and the fixture keeps 7 digits): allow 1e-5 of the pose's
    // extent, plus a little absolute.
    double extent = 0;
    for (index_t i = 0; i < p.positions.size(); ++i) extent = std::max(extent, std::abs(p.positions.data()[i]));
    const double tol = 1e-5 * extent + 1e-5;
    double worst = 0;
    for (std::size_t t = 0; t < frames.size(); ++t)
      for (std::size_t k = 0; k < names.size(); ++k) {
        const auto b = frames[t][k].get<std::vector<double>>();
        const Vec3 ours = position(p, static_cast<index_t>(t), static_cast<index_t>(k));
        const double err = norm(ours - Vec3{b[0], b[1], b[2]});
        worst = std::max(worst, err);
        INFO("frame " << t << ", joint '" << names[k] << "'");
        require_vec(ours, {b[0], b[1], b[2]}, tol);
      }
    INFO(rel(src) << ": largest difference to Blender " << worst << " (extent " << extent << ", tolerance " << tol << ")");
    CHECK(worst <= tol);
  }
}

// ---------------------------------------------------------------------------------------------
// Writer
// ---------------------------------------------------------------------------------------------

TEST_CASE("bvh: write -> read round trips synthetic skeletons exactly in layout", "[io][bvh]") {
  const BvhData d = parse_bvh(tiny_bvh, "t.bvh");
  const std::string text = format_bvh(d.skeleton, d.motion);
  CHECK_THAT(text, StartsWith("HIERARCHY\nROOT root\n{\n\tOFFSET 1 2 3\n\tCHANNELS 6 Xposition Yposition Zposition "
                              "Zrotation Xrotation Yrotation\n\tJOINT a\n"));
  CHECK_THAT(text, Contains("MOTION\nFrames: 2\nFrame Time: 0.04\n10 20 30 90 90 0 90 90 0 0 0 4\n"));
  require_same(parse_bvh(text, "w.bvh"), d, 0);

  // Random values at full precision: %.9g keeps 1e-8 relative; precision 0 is exact.
  BvhData r = d;
  r.motion.data = samor_test::random_tensor<double, 2>({50, 12}, 7, -1e3, 1e3);
  r.motion.frame_time = 1.0 / 120.0;
  r.skeleton.offsets[1] = {0.123456789012, -1e-7, 3.5e12};
  CHECK(require_same(parse_bvh(format_bvh(r.skeleton, r.motion), "w.bvh"), r, 1e-8) > 0);
  CHECK(require_same(parse_bvh(format_bvh(r.skeleton, r.motion, 0), "w.bvh"), r, 0) == 0);
  CHECK(require_same(parse_bvh(format_bvh(r.skeleton, r.motion, 17), "w.bvh"), r, 0) == 0);

  // A skeleton built out of depth-first order is written depth-first, columns following.
  Skeleton sk;
  sk.names = {"r", "a", "b", "a1"};
  sk.parents = {-1, 0, 0, 1};
  sk.offsets = {Vec3{0, 0, 0}, Vec3{1, 0, 0}, Vec3{-1, 0, 0}, Vec3{0, 1, 0}};
  sk.channels = {{Channel::y_rotation}, {Channel::x_rotation}, {Channel::z_rotation}, {Channel::x_position}};
  sk.end_sites = {EndSite{3, Vec3{0, 2, 0}}, EndSite{2, Vec3{0, 3, 0}}};
  Motion m;
  m.frame_time = 0.1;
  m.data = Tensor<double, dynamic_shape<2>>({1, 4}, {1, 2, 3, 4});
  const BvhData back = parse_bvh(format_bvh(sk, m), "w.bvh");
  CHECK(back.skeleton.names == std::vector<std::string>{"r", "a", "a1", "b"});
  CHECK(back.skeleton.parents == std::vector<int>{-1, 0, 1, 0});
  CHECK(back.motion.data(0, 2) == 4);
  CHECK(back.motion.data(0, 3) == 3);
  CHECK(back.skeleton.end_sites[0].parent == 2);  // a1's, then b's
  CHECK(back.skeleton.end_sites[1].parent == 3);
  // Same positions either way.
  const Pose p0 = forward_kinematics(sk, m), p1 = forward_kinematics(back.skeleton, back.motion);
  require_vec(position(p0, 0, 3), position(p1, 0, 2), 1e-12);

  // An End Site before a sibling joint stays before it.
  const std::string early = "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 0\nEnd Site\n{\nOFFSET 1 0 0\n}\n"
                            "JOINT c\n{\nOFFSET 0 1 0\nCHANNELS 0\nEnd Site\n{\nOFFSET 0 0 1\n}\n}\n}\n"
                            "MOTION\nFrames: 1\nFrame Time: 1\n";
  const BvhData e = parse_bvh(early, "e.bvh");
  REQUIRE(e.skeleton.end_sites[0].parent == 0);
  require_same(parse_bvh(format_bvh(e.skeleton, e.motion), "w.bvh"), e, 0);
}

TEST_CASE("bvh: format_bvh refuses what BVH cannot carry", "[io][bvh]") {
  const BvhData d = parse_bvh(tiny_bvh, "t.bvh");
  auto refused = [](const Skeleton& sk, const Motion& m) {
    try {
      (void)format_bvh(sk, m);
    } catch (const error& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  for (const char* bad : {"", " a", "a ", "a\nb", "a{"}) {
    Skeleton sk = d.skeleton;
    sk.names[1] = bad;
    CHECK_THAT(refused(sk, d.motion), Contains("which BVH cannot carry"));
  }
  Motion m = d.motion;
  m.data(1, 3) = std::nan("");
  CHECK_THAT(refused(d.skeleton, m), Contains("frame 1, channel 3 is not finite"));
  m = d.motion;
  m.frame_time = 0;
  CHECK_THAT(refused(d.skeleton, m), Contains("frame time must be positive"));
  m.frame_time = 0.1;
  m.data = Tensor<double, dynamic_shape<2>>({1, 11});
  CHECK_THAT(refused(d.skeleton, m), Contains("the motion has 11 channels per frame, the skeleton 12"));
}

TEST_CASE("bvh: write -> read round trips every shared file (first 200 frames)", "[io][bvh]") {
  if (!fs::is_directory(shared_bvh_dir)) {
    WARN("skipped: no shared data at " << shared_bvh_dir);
    return;
  }
  double worst = 0;
  std::string worst_file;
  for (const auto& f : shared_files(false)) {
    INFO(rel(f));
    BvhData d = read_bvh(f);
    d.motion = first_frames(d.motion, 200);
    const BvhData back = parse_bvh(format_bvh(d.skeleton, d.motion), rel(f) + " (written)");
    const double w = require_same(back, d, 1e-8);
    if (w > worst) {
      worst = w;
      worst_file = rel(f);
    }
    // Positions agree too.
    const Pose a = forward_kinematics(d.skeleton, d.motion), b = forward_kinematics(back.skeleton, back.motion);
    double extent = 0, err = 0;
    for (index_t i = 0; i < a.positions.size(); ++i) {
      extent = std::max(extent, std::abs(a.positions.data()[i]));
      err = std::max(err, std::abs(a.positions.data()[i] - b.positions.data()[i]));
    }
    CHECK(err <= 1e-6 * std::max(1.0, extent));
  }
  INFO("largest relative difference after a %.9g round trip: " << worst << " (" << worst_file << ")");
  CHECK(worst <= 1e-8);
}

TEST_CASE("bvh: write_bvh is atomic and names the OS reason", "[io][bvh]") {
  TempDir dir;
  const BvhData d = parse_bvh(tiny_bvh, "t.bvh");
  const fs::path p = dir.path / "out.bvh";
  write_bvh(p, d.skeleton, d.motion);
  require_same(read_bvh(p), d, 0);
  CHECK(read_text(p) == format_bvh(d.skeleton, d.motion));
  // Overwrite; no temporaries left behind.
  BvhData d2 = d;
  d2.motion.data(0, 0) = 11;
  write_bvh(p, d2.skeleton, d2.motion);
  CHECK(read_bvh(p).motion.data(0, 0) == 11);
  CHECK(std::distance(fs::directory_iterator(dir.path), fs::directory_iterator()) == 1);
  // A refused motion leaves the old file alone.
  Motion bad = d.motion;
  bad.frame_time = -1;
  CHECK_THROWS_AS(write_bvh(p, d.skeleton, bad), error);
  CHECK(read_bvh(p).motion.data(0, 0) == 11);
  // A missing directory: io_error with the reason, nothing created.
  try {
    write_bvh(dir.path / "no" / "such.bvh", d.skeleton, d.motion);
    FAIL("wrote into a missing directory");
  } catch (const io_error& e) {
    CHECK_THAT(e.what(), StartsWith((dir.path / "no" / "such.bvh").string() + ": cannot create"));
    CHECK_THAT(e.what(), Contains("No such file or directory"));
  }
  // An unwritable directory (unless we are root).
  if (::geteuid() != 0) {
    const fs::path ro = dir.path / "ro";
    fs::create_directories(ro);
    fs::permissions(ro, fs::perms::owner_read | fs::perms::owner_exec);
    CHECK_THROWS_AS(write_bvh(ro / "x.bvh", d.skeleton, d.motion), io_error);
    CHECK(fs::is_empty(ro));
    fs::permissions(ro, fs::perms::owner_all);
  }
  // Reading a missing file or a directory.
  try {
    (void)read_bvh(dir.path / "missing.bvh");
    FAIL("read a missing file");
  } catch (const io_error& e) {
    CHECK_THAT(e.what(), Contains("missing.bvh: cannot open: No such file or directory"));
  }
  CHECK_THROWS_AS(read_bvh(dir.path), io_error);
}
