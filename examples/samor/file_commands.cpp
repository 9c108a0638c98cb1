// SPDX-License-Identifier: MIT
// samor inspect / zoo / render / view: files without a model (what a BVH file holds, the
// procedural zoo as BVH, stick-figure strips and GIFs, a viewer page in the browser).

#include "file_commands.hpp"

#include "common.hpp"

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include <samor/samor.hpp>

namespace samor_cli {

struct FileCommands {
  CLI::App *inspect = nullptr, *zoo = nullptr, *render = nullptr, *view_cmd = nullptr;
  std::vector<std::string> files;
  bool json = false, lenient = false;
  std::string zoo_dir;
  int count = 16;
  std::uint64_t seed = 1;
  std::string render_file, render_out, view = "three_quarter";
  bool gif = false;
  int frames = 8, size = 256;
  std::vector<std::string> view_files;
  std::string view_out;
  bool overlay = false, open = false;
};

namespace {

// A length scale guess from the largest rest-pose extent (file units).
std::string units_guess(double extent) {
  if (extent < 5) return "metres";
  if (extent < 60) return "decimetres or CMU units";
  if (extent < 600) return "centimetres";
  return "millimetres";
}

int cmd_inspect(const std::vector<std::string>& files, bool json, bool lenient) {
  nlohmann::json out = nlohmann::json::array();
  int failures = 0;
  for (const auto& f : files) {
    try {
      const io::BvhData d = io::read_bvh(f, read_options(lenient).bvh());
      for (const auto& w : d.warnings) std::fprintf(stderr, "%s\n", w.c_str());
      const Skeleton& sk = d.skeleton;
      const auto rest = unrotated_pose(sk, d.motion, 0);
      double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
      for (index_t j = 0; j < sk.joint_count(); ++j)
        for (int a = 0; a < 3; ++a) {
          lo[a] = std::min(lo[a], rest(j, a));
          hi[a] = std::max(hi[a], rest(j, a));
        }
      const double extent = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
      int up = 1;
      Vec3 left{1, 0, 0};  // the rig's left in its root's frame
      bool bind_pose = false;  // a zero pose with the bones along one axis
      const char* body_from = "offsets";  // the pose slots and scale are read from
      double scale = extent > 0 ? 1 / extent : 1;  // file units -> normalized units
      PartSlots slots;
      if (d.motion.frames() > 0) {
        const CanonicalClip c = canonicalize_rig(sk, d.motion, d.motion.fps() > 0 ? d.motion.fps() : 20.0);
        up = c.frame.up_axis;
        left = c.frame.root_left;
        bind_pose = degenerate_bind_pose(c);
        const auto source = standing_pose(c).source;
        body_from = source == StandingPose::rest ? "rest pose" : source == StandingPose::offsets ? "offsets" : "mean pose";
        scale = c.frame.scale;
        slots = part_slots(c);
      } else {
        slots = part_slots(sk);
      }
      nlohmann::json j;
      j["path"] = f;
      j["joints"] = sk.joint_count();
      j["end_sites"] = sk.end_sites.size();
      j["channels"] = sk.channel_count();
      j["frames"] = d.motion.frames();
      j["fps"] = d.motion.fps();
      j["extent"] = extent;
      j["units_guess"] = units_guess(extent);
      j["up_axis"] = up == 2 ? "Z" : "Y";
      j["root_left"] = {left[0], left[1], left[2]};
      j["degenerate_bind_pose"] = bind_pose;
      j["body_from"] = body_from;
      j["canonical_scale"] = scale;
      nlohmann::json joints = nlohmann::json::array();
      for (index_t k = 0; k < sk.joint_count(); ++k) {
        const auto& name = sk.names[static_cast<std::size_t>(k)];
        joints.push_back({{"name", name},
                          {"parent", sk.parents[static_cast<std::size_t>(k)]},
                          {"channels", sk.channels[static_cast<std::size_t>(k)].size()},
                          {"slot", part_slot_name(slots.hard[static_cast<std::size_t>(k)])},
                          {"slot_from", slots.by_name[static_cast<std::size_t>(k)] ? "names" : "geometry"},
                          {"geometric_slot", part_slot_name(slots.geometric[static_cast<std::size_t>(k)])},
                          {"normalized", normalize_joint_name(name).text()}});
      }
      index_t disagree = 0;
      for (index_t k = 0; k < sk.joint_count(); ++k) disagree += slots.names_disagree(k);
      j["slot_disagreements"] = disagree;
      j["joint_list"] = joints;
      if (json) {
        out.push_back(j);
      } else {
        std::printf("%s\n  %ld joints (%zu End Sites), %ld channels, %ld frames at %.2f fps\n", f.c_str(),
                    static_cast<long>(sk.joint_count()), sk.end_sites.size(), static_cast<long>(sk.channel_count()),
                    static_cast<long>(d.motion.frames()), d.motion.fps());
        std::printf("  extent %.3f file units (looks like %s), up axis %s, its left is %s%s of its root\n", extent,
                    units_guess(extent).c_str(), up == 2 ? "Z" : "Y", left[0] + left[1] + left[2] < 0 ? "-" : "+",
                    left[0] != 0 ? "X" : left[1] != 0 ? "Y" : "Z");
        std::printf("  body read from its %s; canonical scale %.6g (1 / %.4g file units)\n", body_from, scale, 1 / scale);
        if (bind_pose)
          std::printf("  its zero pose is a bind pose with the bones along one axis: the body (slots, facing) is read "
                      "from the motion's mean pose (each joint's mean rotation), the scale from the rig's stretched "
                      "length\n");
        // Per joint: the slot, whether the name (N) or geometry (G) decided it, the normalized name.
        for (index_t k = 0; k < sk.joint_count(); ++k) {
          const int depth = sk.depth(static_cast<int>(k));
          const auto kk = static_cast<std::size_t>(k);
          const std::string geo = slots.names_disagree(k) ? std::string("  (geometry says ") + part_slot_name(slots.geometric[kk]) + ")" : "";
          std::printf("  %*s%-*s %-12s %s %s%s\n", 2 * depth, "", std::max(1, 34 - 2 * depth), sk.names[kk].c_str(),
                      part_slot_name(slots.hard[kk]), slots.by_name[kk] ? "N" : "G",
                      normalize_joint_name(sk.names[kk]).text().c_str(), geo.c_str());
        }
        if (disagree > 0)
          std::fprintf(stderr, "samor inspect: warning: %s: the names and the geometry disagree on %lld joints' part slots "
                       "(the names decided; marked 'geometry says')\n", f.c_str(), static_cast<long long>(disagree));
      }
    } catch (const samor::error& e) {
      std::fprintf(stderr, "%s\n", e.what());  // parse errors already read FILE:LINE: message
      ++failures;
    }
  }
  if (json) std::printf("%s\n", out.dump(2, ' ', false, nlohmann::json::error_handler_t::replace).c_str());
  return failures ? 1 : 0;
}

int cmd_zoo(const std::string& dir, int count, std::uint64_t seed) {
  if (count < 1) {
    std::fprintf(stderr, "samor zoo: --count must be >= 1\n");
    return 2;
  }
  fs::create_directories(dir);
  const auto clips = zoo::make_zoo(count, seed);
  nlohmann::json index = nlohmann::json::array();
  std::string captions;
  for (std::size_t i = 0; i < clips.size(); ++i) {
    const auto& c = clips[i];
    char name[64];
    std::snprintf(name, sizeof name, "%04zu_%s_%s.bvh", i, zoo::family_name(c.character.family),
                  zoo::motion_name(c.spec.type));
    io::write_bvh(fs::path(dir) / name, io::portable_skeleton(c.character.skeleton), c.motion);
    index.push_back({{"file", name},
                     {"caption", c.caption},
                     {"family", zoo::family_name(c.character.family)},
                     {"motion", zoo::motion_name(c.spec.type)},
                     {"joints", c.character.skeleton.joint_count()},
                     {"frames", c.motion.frames()}});
    captions += std::string(name) + "\t" + c.caption + "\n";
    std::fprintf(stderr, "\r[%zu/%zu] %s", i + 1, clips.size(), name);
  }
  std::fprintf(stderr, "\n");
  io::write_file_atomically(fs::path(dir) / "captions.tsv", captions);
  io::write_file_atomically(fs::path(dir) / "index.json", index.dump(2) + "\n");
  std::printf("wrote %zu clips, captions.tsv and index.json to %s\n", clips.size(), dir.c_str());
  return 0;
}

int cmd_render(const std::string& file, const std::string& out, bool gif, const std::string& view, int frames, int size, bool lenient) {
  try {
    io::check_destination(out);
    io::check_not_an_input(out, {file});
    const io::BvhData d = io::read_bvh(file, read_options(lenient).bvh());
    for (const auto& w : d.warnings) std::fprintf(stderr, "samor: warning: %s\n", w.c_str());
    if (d.motion.frames() < 1) {
      std::fprintf(stderr, "%s: no frames to render\n", file.c_str());
      return 1;
    }
    io::RenderOptions opt;
    opt.frames = frames;
    opt.width = opt.height = size;
    if (view == "side") opt.view = io::View::side;
    else if (view == "front") opt.view = io::View::front;
    else if (view == "top") opt.view = io::View::top;
    else if (view == "three_quarter") opt.view = io::View::three_quarter;
    else {
      std::fprintf(stderr, "samor render: unknown view '%s' (side, three_quarter, front, top)\n", view.c_str());
      return 2;
    }
    // Render in the canonical frame so every file stands on the floor, Y up, facing +Z.
    const CanonicalClip c = canonicalize_rig(d.skeleton, d.motion, 20.0);
    Pose pose;
    pose.positions = c.positions;
    pose.rotations = c.global_rotations;
    // The End Sites hang off the canonical positions: their offsets turned and scaled into
    // the canonical frame as well (in file units a centimetre rig's toes would be 100x long).
    Skeleton canonical = d.skeleton;
    for (auto& e : canonical.end_sites) e.offset = c.frame.axis_turn() * e.offset * c.frame.scale;
    if (gif) io::write_gif(out, io::render_frames(canonical, pose, opt, 1));
    else io::write_png(out, io::render_strip(canonical, pose, opt));
    std::printf("wrote %s\n", out.c_str());
    return 0;
  } catch (const samor::error& e) {
    std::fprintf(stderr, "%s\n", e.what());
    return 1;
  }
}

// Opens a file in the desktop's browser (xdg-open), without a shell.
void open_in_browser(const std::string& path) {
  pid_t pid = 0;
  std::string program = "xdg-open", arg = path;
  char* argv[] = {program.data(), arg.data(), nullptr};
  if (posix_spawnp(&pid, "xdg-open", nullptr, nullptr, argv, environ) != 0) {
    std::fprintf(stderr, "samor view: could not run xdg-open; open %s in a browser\n", path.c_str());
    return;
  }
  int status = 0;
  waitpid(pid, &status, 0);
}

int cmd_view(const FileCommands& c) {
  std::vector<fs::path> inputs(c.view_files.begin(), c.view_files.end());
  check_outputs("samor view", {c.view_out}, inputs);
  std::vector<Clip> clips;
  for (const auto& f : c.view_files) clips.push_back(read_clip(f, read_options(c.lenient)));
  std::vector<std::string> names;
  for (const auto& f : c.view_files) names.push_back(fs::path(f).filename().string());
  io::ViewOptions o;
  o.overlay = c.overlay;
  o.title = "samor view: " + (names.size() == 1 ? names[0] : std::to_string(names.size()) + " clips");
  write_view(c.view_out, clips, o, names);
  std::printf("wrote %s (%zu clip%s)\n", c.view_out.c_str(), clips.size(), clips.size() == 1 ? "" : "s");
  if (c.open) open_in_browser(c.view_out);
  return 0;
}

}  // namespace

std::shared_ptr<FileCommands> add_file_commands(CLI::App& app) {
  auto c = std::make_shared<FileCommands>();
  c->inspect = app.add_subcommand("inspect", "Joints, frames, fps, units guess, up axis and part slot of each joint (N: its name decided, G: geometry)");
  c->inspect->add_option("files", c->files, "BVH files")->required();
  c->inspect->add_flag("--json", c->json, "Print JSON instead of text");
  add_lenient_flag(c->inspect, c->lenient);

  c->zoo = app.add_subcommand("zoo", "Write procedural zoo clips as BVH, with their captions");
  c->zoo->add_option("--out", c->zoo_dir, "Output directory")->required();
  c->zoo->add_option("--count", c->count, "Number of clips")->capture_default_str();
  c->zoo->add_option("--seed", c->seed, "Random seed (same seed, same clips)")->capture_default_str();

  auto* r = c->render = app.add_subcommand("render", "Draw a BVH motion as a strip of stick figures (PNG) or an animated GIF");
  r->add_option("file", c->render_file, "BVH file")->required();
  r->add_option("--out", c->render_out, "Output .png (or .gif with --gif)")->required();
  r->add_flag("--gif", c->gif, "Write an animated GIF of every frame instead of a strip");
  r->add_option("--view", c->view, "side, three_quarter, front or top")->capture_default_str();
  r->add_option("--frames", c->frames, "Panels in the strip")->capture_default_str()->check(CLI::Range(1, 64));
  r->add_option("--size", c->size, "Panel size in pixels")->capture_default_str()->check(CLI::Range(32, 2048));
  add_lenient_flag(r, c->lenient);

  auto* v = c->view_cmd = app.add_subcommand("view", "Write a motion viewer page: one self-contained HTML file (play, scrub, orbit, zoom, part slots)");
  v->add_option("files", c->view_files, "BVH files, shown side by side")->required();
  v->add_option("--out", c->view_out, "Output .html")->required();
  v->add_flag("--overlay", c->overlay, "Overlay the clips at one place instead of side by side");
  v->add_flag("--open", c->open, "Open the page in the desktop's browser (xdg-open)");
  add_lenient_flag(v, c->lenient);
  return c;
}

int run_file_command(FileCommands& c) {
  if (*c.inspect) return cmd_inspect(c.files, c.json, c.lenient);
  if (*c.zoo) return cmd_zoo(c.zoo_dir, c.count, c.seed);
  if (*c.view_cmd) return cmd_view(c);
  if (*c.render) return cmd_render(c.render_file, c.render_out, c.gif, c.view, c.frames, c.size, c.lenient);
  return -1;
}

}  // namespace samor_cli
