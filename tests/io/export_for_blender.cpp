// SPDX-License-Identifier: MIT
// Writes the BVH files samor exports (tests/io/export_cases.hpp) and the joint positions each
// is meant to carry, for tools/blender_export_check.sh to import into Blender:
//
//   samor_export_for_blender SHARED_BVH_DIR OUT_DIR
//
// OUT_DIR/NAME.bvh and OUT_DIR/NAME.intended.json ({"names": [...], "frames": [T][J][3]},
// file units and axes) for every case; prints one NAME per line.
#include <cstdio>
#include <exception>
#include <fstream>

#include <nlohmann/json.hpp>

#include "export_cases.hpp"

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: %s SHARED_BVH_DIR OUT_DIR\n", argv[0]);
    return 2;
  }
  try {
    const std::filesystem::path out = argv[2];
    std::filesystem::create_directories(out);
    for (const auto& c : samor::test::export_cases(argv[1])) {
      samor::io::write_bvh(out / (c.name + ".bvh"), c.skeleton, c.motion);
      nlohmann::json frames = nlohmann::json::array();
      const auto e = c.intended.extents();
      for (samor::index_t t = 0; t < e[0]; ++t) {
        nlohmann::json f = nlohmann::json::array();
        for (samor::index_t j = 0; j < e[1]; ++j) f.push_back({c.intended(t, j, 0), c.intended(t, j, 1), c.intended(t, j, 2)});
        frames.push_back(std::move(f));
      }
      std::ofstream(out / (c.name + ".intended.json")) << nlohmann::json{{"names", c.skeleton.names}, {"frames", frames}}.dump();
      std::printf("%s\n", c.name.c_str());
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "samor_export_for_blender: %s\n", e.what());
    return 1;
  }
  return 0;
}
