// SPDX-License-Identifier: MIT
// What samor exports imports into Blender with the joint positions samor meant: the cases of
// export_cases.hpp against the positions Blender's importer computed for them
// (tests/io/fixtures/bvh_export/, written by tools/blender_export_check.sh --fixtures; the
// ctest entry io.export_imports_into_blender runs Blender itself where it is installed, on the
// files the hidden case [write_exports] writes).
// Not in the ASan build: the same zoo, IK and writer code runs under ASan in test_bvh.cpp,
// test_zoo.cpp and test_skeleton.cpp; this file only adds the comparison with Blender.
#if !defined(__SANITIZE_ADDRESS__)
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <cstdlib>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "../test_util.hpp"
#include "export_cases.hpp"

using namespace samor;
namespace fs = std::filesystem;

namespace {

const fs::path shared_bvh_dir = fs::path(SAMOR_SHARED_DIR) / "data" / "bvh";
const fs::path export_fixture_dir = fs::path(SAMOR_TESTS_DIR) / "io" / "fixtures" / "bvh_export";

// Largest distance between (T, J, 3) positions and a fixture's frames [T][J][3].
double largest_difference(const Tensor<double, dynamic_shape<3>>& p, const nlohmann::json& frames) {
  REQUIRE(static_cast<index_t>(frames.size()) == p.extents()[0]);
  double worst = 0;
  for (index_t t = 0; t < p.extents()[0]; ++t) {
    REQUIRE(static_cast<index_t>(frames[static_cast<std::size_t>(t)].size()) == p.extents()[1]);
    for (index_t j = 0; j < p.extents()[1]; ++j) {
      const auto b = frames[static_cast<std::size_t>(t)][static_cast<std::size_t>(j)].get<std::vector<double>>();
      double s = 0;
      for (int a = 0; a < 3; ++a) s += (p(t, j, a) - b[static_cast<std::size_t>(a)]) * (p(t, j, a) - b[static_cast<std::size_t>(a)]);
      worst = std::max(worst, std::sqrt(s));
    }
  }
  return worst;
}

double extent_of(const Tensor<double, dynamic_shape<3>>& p) {
  double e = 0;
  for (index_t i = 0; i < p.size(); ++i) e = std::max(e, std::abs(p.data()[i]));
  return e;
}

}  // namespace

TEST_CASE("bvh export: zoo clips and IK exports import into Blender at the intended positions", "[io][bvh]") {
  std::map<std::string, test::ExportCase> cases;
  for (auto& c : test::export_cases(shared_bvh_dir)) cases.emplace(c.name, std::move(c));
  REQUIRE(cases.size() >= 6);
  std::size_t checked = 0;
  for (const auto& e : fs::directory_iterator(export_fixture_dir)) {
    if (e.path().extension() != ".json") continue;
    std::ifstream f(e.path());
    std::stringstream ss;
    ss << f.rdbuf();
    const auto fx = nlohmann::json::parse(ss.str());
    const auto name = fx.at("case").get<std::string>();
    INFO(e.path().filename().string());
    const auto it = cases.find(name);
    if (it == cases.end()) {
      // Real-rig cases need ../shared; every other fixture must still have its case.
      CHECK(!fs::is_directory(shared_bvh_dir));
      continue;
    }
    const auto& c = it->second;
    REQUIRE(fx.at("names").get<std::vector<std::string>>() == c.skeleton.names);
    // Blender works in float32 and the fixture keeps 7 digits.
    const double tol = 1e-5 * extent_of(c.intended) + 1e-5;
    // Blender's positions are where we meant the joints to be...
    const double to_intended = largest_difference(c.intended, fx.at("frames"));
    INFO(name << ": Blender vs intended " << to_intended << ", tolerance " << tol);
    CHECK(to_intended <= tol);
    // ...and what we write now, read back by our reader, is still what Blender read.
    const io::BvhData back = io::parse_bvh(io::format_bvh(c.skeleton, c.motion), name + ".bvh");
    const double to_ours = largest_difference(forward_kinematics(back.skeleton, back.motion).positions, fx.at("frames"));
    INFO(name << ": Blender vs our reader " << to_ours);
    CHECK(to_ours <= tol);
    ++checked;
  }
  // Six zoo cases always; six more with ../shared.
  CHECK(checked >= (fs::is_directory(shared_bvh_dir) ? 12u : 6u));
}

// Not a check: writes the export cases for tools/blender_export_check.sh, which runs
//   SAMOR_EXPORT_DIR=DIR samor_test_io "[write_exports]"
// DIR/NAME.bvh, DIR/NAME.intended.json ({"names", "frames": [T][J][3]}, file units and axes)
// and DIR/names.txt (one NAME per line). Hidden ([.]): ctest never runs it.
TEST_CASE("bvh export: write the export cases for Blender", "[.][write_exports]") {
  const char* dir = std::getenv("SAMOR_EXPORT_DIR");
  REQUIRE(dir != nullptr);
  const fs::path out = dir;
  fs::create_directories(out);
  std::ofstream names(out / "names.txt");
  for (const auto& c : test::export_cases(shared_bvh_dir)) {
    io::write_bvh(out / (c.name + ".bvh"), io::portable_skeleton(c.skeleton), c.motion);  // as samor writes them
    nlohmann::json frames = nlohmann::json::array();
    const auto e = c.intended.extents();
    for (index_t t = 0; t < e[0]; ++t) {
      nlohmann::json f = nlohmann::json::array();
      for (index_t j = 0; j < e[1]; ++j) f.push_back({c.intended(t, j, 0), c.intended(t, j, 1), c.intended(t, j, 2)});
      frames.push_back(std::move(f));
    }
    std::ofstream(out / (c.name + ".intended.json")) << nlohmann::json{{"names", c.skeleton.names}, {"frames", frames}}.dump();
    names << c.name << "\n";
  }
  REQUIRE(names.good());
}
TEST_CASE("bvh export: the portable skeleton plays the same motion, its roots' position axes at OFFSET 0", "[io][bvh]") {
  for (const auto& c : test::export_cases(shared_bvh_dir)) {
    INFO(c.name);
    const Skeleton p = io::portable_skeleton(c.skeleton);
    for (std::size_t j = 0; j < p.parents.size(); ++j) {
      for (Channel ch : c.skeleton.channels[j]) {
        if (is_rotation(ch) || p.parents[j] >= 0) continue;
        CHECK(p.offsets[j][static_cast<std::size_t>(channel_axis(ch))] == 0);
      }
      if (p.parents[j] >= 0) CHECK(p.offsets[j] == c.skeleton.offsets[j]);  // bones stay as they were
    }
    const auto a = forward_kinematics(c.skeleton, c.motion).positions, b = forward_kinematics(p, c.motion).positions;
    REQUIRE(a.extents() == b.extents());
    CHECK(std::equal(a.data(), a.data() + a.size(), b.data()));
  }
}
#endif  // !__SANITIZE_ADDRESS__
