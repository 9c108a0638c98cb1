// SPDX-License-Identifier: MIT
// Stick-figure rendering: floor line, figure pixels, left/right colours, PNG round trip
// through stb_image (both encoders), animated GIF header.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <unistd.h>

#include "../test_util.hpp"
#include "catch.hpp"

#include <samor/io/render.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/zoo.hpp>

#if __has_include(<stb/stb_image.h>)
#define STB_IMAGE_STATIC
#define STB_IMAGE_IMPLEMENTATION
#include <stb/stb_image.h>
#define SAMOR_TEST_HAVE_STB_IMAGE 1
#endif

namespace {

using namespace samor;

bool same_rgb(const std::uint8_t* p, std::array<std::uint8_t, 3> c) { return p[0] == c[0] && p[1] == c[1] && p[2] == c[2]; }

std::filesystem::path temp_path(const std::string& name) {
  return std::filesystem::temp_directory_path() / ("samor_test_render_" + std::to_string(::getpid()) + "_" + name);
}

}  // namespace

TEST_CASE("render: a strip has a floor line, a figure and both side colours", "[render]") {
  Rng rng(3);
  const auto clip = zoo::make_clip(zoo::Family::biped, zoo::MotionType::walk, rng);
  const auto pose = forward_kinematics(clip.character.skeleton, clip.motion);
  io::RenderOptions o;
  o.width = 128;
  o.height = 128;
  o.frames = 6;
  o.view = io::View::side;
  const io::Image im = io::render_strip(clip.character.skeleton, pose, o);
  REQUIRE(im.width == 128 * 6);
  REQUIRE(im.height == 128);
  for (int panel = 0; panel < 6; ++panel) {
    // a floor row: most pixels of one row in the panel are floor-coloured (the line is 1 px)
    int best = 0, floor_row = -1;
    for (int y = 0; y < im.height; ++y) {
      int n = 0;
      for (int x = panel * 128 + 2; x < panel * 128 + 126; ++x) n += im.at(x, y)[0] < 235 ? 1 : 0;
      if (n > best) {
        best = n;
        floor_row = y;
      }
    }
    REQUIRE(best > 100);
    // figure pixels above the floor, inside the panel's middle
    int figure = 0, left = 0, right = 0;
    for (int y = 0; y < floor_row - 1; ++y)
      for (int x = panel * 128 + 16; x < panel * 128 + 112; ++x) {
        const auto* p = im.at(x, y);
        if (!same_rgb(p, o.background)) ++figure;
        left += same_rgb(p, o.left);
        right += same_rgb(p, o.right);
      }
    REQUIRE(figure > 150);
    REQUIRE(left > 10);
    REQUIRE(right > 10);
  }
  // different frames of a walk look different
  int diff = 0;
  for (int y = 0; y < 128; ++y)
    for (int x = 0; x < 128; ++x) diff += !same_rgb(im.at(x, y), {im.at(x + 3 * 128, y)[0], im.at(x + 3 * 128, y)[1], im.at(x + 3 * 128, y)[2]});
  REQUIRE(diff > 50);
}

TEST_CASE("render: every family renders in every view", "[render]") {
  Rng rng(8);
  for (auto f : zoo::all_families) {
    const auto clip = zoo::make_clip(f, zoo::motions_for(f).front(), rng);
    const auto pose = forward_kinematics(clip.character.skeleton, clip.motion);
    for (auto v : {io::View::side, io::View::three_quarter, io::View::front, io::View::top}) {
      io::RenderOptions o;
      o.width = 64;
      o.height = 64;
      o.frames = 3;
      o.view = v;
      const auto im = io::render_strip(clip.character.skeleton, pose, o);
      int ink = 0;
      for (std::size_t i = 0; i < im.rgb.size(); i += 3) ink += im.rgb[i] < 128 || im.rgb[i + 2] < 128;
      INFO(zoo::family_name(f) << " view " << static_cast<int>(v));
      REQUIRE(ink > 30);
    }
  }
}

TEST_CASE("render: PNG written atomically and read back with the same pixels", "[render]") {
  Rng rng(5);
  const auto clip = zoo::make_clip(zoo::Family::quadruped, zoo::MotionType::trot, rng);
  const auto pose = forward_kinematics(clip.character.skeleton, clip.motion);
  const io::Image im = io::render_strip(clip.character.skeleton, pose, {});
  REQUIRE(im.width == 256 * 8);
  const auto path = temp_path("strip.png");
  io::write_png(path, im);
  REQUIRE(std::filesystem::exists(path));
  auto tmp = path;
  tmp += ".tmp";
  REQUIRE(!std::filesystem::exists(tmp));
#ifdef SAMOR_TEST_HAVE_STB_IMAGE
  for (int encoder = 0; encoder < 2; ++encoder) {
    if (encoder == 1) {
      const auto bytes = io::detail::encode_png_plain(im);
      std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
    }
    int w = 0, h = 0, n = 0;
    unsigned char* data = stbi_load(path.string().c_str(), &w, &h, &n, 3);
    REQUIRE(data != nullptr);
    REQUIRE(w == im.width);
    REQUIRE(h == im.height);
    REQUIRE(std::equal(im.rgb.begin(), im.rgb.end(), data));
    stbi_image_free(data);
  }
#endif
  std::filesystem::remove(path);
  REQUIRE_THROWS_AS(io::write_png(std::filesystem::path("/nonexistent_dir_samor/x.png"), im), samor::io_error);
}

TEST_CASE("render: animated GIF", "[render]") {
  Rng rng(6);
  const auto clip = zoo::make_clip(zoo::Family::spider, zoo::MotionType::scuttle, rng);
  const auto pose = forward_kinematics(clip.character.skeleton, clip.motion);
  io::RenderOptions o;
  o.width = 96;
  o.height = 96;
  const auto frames = io::render_frames(clip.character.skeleton, pose, o, 4);
  REQUIRE(frames.size() == static_cast<std::size_t>((clip.motion.frames() + 3) / 4));
  const auto path = temp_path("anim.gif");
  io::write_gif(path, frames);
  std::ifstream f(path, std::ios::binary);
  std::string head(6, '\0');
  f.read(head.data(), 6);
  REQUIRE(head == "GIF89a");
#ifdef SAMOR_TEST_HAVE_STB_IMAGE
  int w = 0, h = 0, n = 0;
  unsigned char* data = stbi_load(path.string().c_str(), &w, &h, &n, 3);  // first frame
  REQUIRE(data != nullptr);
  REQUIRE(w == 96);
  REQUIRE(h == 96);
  // colours quantized to the 6x7x6 cube: within half a step of the rendered frame
  int bad = 0;
  for (std::size_t i = 0; i < frames[0].rgb.size(); ++i) bad += std::abs(int(data[i]) - int(frames[0].rgb[i])) > 26;
  REQUIRE(bad == 0);
  stbi_image_free(data);
#endif
  std::filesystem::remove(path);
}
