// SPDX-License-Identifier: MIT
// samor inspect / zoo / render / view / stats: files without a model (what a BVH file holds, the
// procedural zoo as BVH, stick-figure strips and GIFs, a viewer page in the browser, how clips move).

#include "file_commands.hpp"

#include "common.hpp"

#include <algorithm>
#include <numbers>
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
  CLI::App* stats = nullptr;
  std::vector<std::string> stats_files;
  int stats_zoo = 0;
  std::uint64_t stats_zoo_seed = 1;
  std::string stats_csv;
  double stats_window = 0;
  int stats_pieces = 4;
  std::vector<std::string> stats_families;
  zoo::ZooOptions zoo_options;  // zoo and stats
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
      double root_turn = 0;  // degrees the root's standing rotation is from upright (CanonicalFrame::root_standing)
      PartSlots slots;
      if (d.motion.frames() > 0) {
        StandingPose standing;  // computed once, read by the canonical frame, the slots and the report
        const CanonicalClip c =
            canonicalize_rig(sk, d.motion, d.motion.fps() > 0 ? d.motion.fps() : 20.0, RigFacing::rig_left, &standing);
        up = c.frame.up_axis;
        left = c.frame.root_left;
        bind_pose = degenerate_bind_pose(c, standing);
        const auto source = standing.source;
        body_from = source == StandingPose::rest            ? "rest pose"
                    : source == StandingPose::rest_stood_up ? "rest pose turned upright (it is authored lying down or on its side)"
                    : source == StandingPose::offsets       ? "offsets"
                                                            : "mean pose";
        scale = c.frame.scale;
        const Mat3& rs = c.frame.root_standing;
        root_turn = std::acos(std::clamp((rs[0][0] + rs[1][1] + rs[2][2] - 1) / 2, -1.0, 1.0)) * 180 / std::numbers::pi;
        slots = part_slots(c, standing);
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
      j["root_standing_degrees"] = root_turn;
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
        if (root_turn > 10)
          std::printf("  its root is authored turned %.0f degrees from upright when the character stands: the "
                      "features read the root's rotation relative to that\n", root_turn);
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

int cmd_zoo(const std::string& dir, int count, std::uint64_t seed, const zoo::ZooOptions& options) {
  if (count < 1) {
    std::fprintf(stderr, "samor zoo: --count must be >= 1\n");
    return 2;
  }
  fs::create_directories(dir);
  const auto clips = zoo::make_zoo(count, seed, options);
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

// The statistics of a clip in its canonical frame at 20 fps (the tokenizer's: the root's +Z
// facing), whole (window 0) or of pieces of `window` seconds (a last piece shorter than half a
// window left out; a clip shorter than a window whole), each piece canonicalized on its own as a
// training window is; at most `pieces` of them, evenly spread, so that one long capture does not
// outweigh every other file.
std::vector<eval::MotionStatistics> statistics_of(const Skeleton& sk, const Motion& m, double window, int pieces) {
  auto one = [&](const Motion& piece) {
    StandingPose standing;
    const CanonicalClip c = canonicalize_rig(sk, piece, 20.0, RigFacing::root_z, &standing);
    return eval::motion_statistics(c, standing);
  };
  const index_t T = m.frames(), C = m.data.extent(1);
  const index_t n = window > 0 ? std::max<index_t>(2, static_cast<index_t>(std::lround(window * m.fps()))) : T;
  if (n >= T) return {one(m)};
  std::vector<index_t> starts;
  for (index_t t0 = 0; t0 + n / 2 <= T && T - t0 >= 2; t0 += n) starts.push_back(t0);
  if (static_cast<index_t>(starts.size()) > pieces) {
    std::vector<index_t> spread;
    for (int k = 0; k < pieces; ++k)
      spread.push_back(starts[static_cast<std::size_t>(pieces == 1 ? 0 : k * (static_cast<index_t>(starts.size()) - 1) / (pieces - 1))]);
    starts = spread;
  }
  std::vector<eval::MotionStatistics> out;
  for (const index_t t0 : starts) {
    const index_t len = std::min(n, T - t0);
    Motion piece;
    piece.frame_time = m.frame_time;
    piece.data = Tensor<double, dynamic_shape<2>>({len, C});
    std::copy(m.data.data() + t0 * C, m.data.data() + (t0 + len) * C, piece.data.data());
    out.push_back(one(piece));
  }
  return out;
}

int cmd_stats(const FileCommands& c) {
  const auto files = expand_inputs(c.stats_files);
  if (files.empty() && c.stats_zoo < 1) {
    std::fprintf(stderr, "samor stats: name BVH files or directories, or --zoo N\n");
    return 2;
  }
  if (!c.stats_csv.empty()) check_outputs("samor stats", {c.stats_csv}, files);
  struct Row {
    std::string set, source;
    eval::MotionStatistics s;
  };
  std::vector<Row> rows;
  int failures = 0;
  for (std::size_t i = 0; i < files.size(); ++i) {
    std::fprintf(stderr, "\r[%zu/%zu] files", i + 1, files.size());
    try {
      const io::BvhData d = io::read_bvh(files[i], read_options(c.lenient).bvh());
      if (d.motion.frames() < 2) {
        std::fprintf(stderr, "\nsamor stats: %s: fewer than 2 frames, skipped\n", files[i].string().c_str());
        continue;
      }
      for (const auto& st : statistics_of(d.skeleton, d.motion, c.stats_window, c.stats_pieces)) rows.push_back({"files", files[i].string(), st});
    } catch (const samor::error& e) {
      std::fprintf(stderr, "\n%s\n", e.what());
      ++failures;
    }
  }
  if (!files.empty()) std::fprintf(stderr, "\n");
  if (c.stats_zoo > 0) {
    const auto zoo_clips = zoo::make_zoo(c.stats_zoo, c.stats_zoo_seed, c.zoo_options);
    for (std::size_t i = 0; i < zoo_clips.size(); ++i) {
      std::fprintf(stderr, "\r[%zu/%zu] zoo clips", i + 1, zoo_clips.size());
      const auto& z = zoo_clips[i];
      const std::string family = zoo::family_name(z.character.family);
      if (!c.stats_families.empty() &&
          std::find(c.stats_families.begin(), c.stats_families.end(), family) == c.stats_families.end())
        continue;
      const std::string name = std::string("zoo:") + std::to_string(i) + "_" + zoo::family_name(z.character.family) + "_" +
                               zoo::motion_name(z.spec.type);
      for (const auto& st : statistics_of(z.character.skeleton, z.motion, c.stats_window, c.stats_pieces)) rows.push_back({"zoo", name, st});
    }
    std::fprintf(stderr, "\n");
  }
  auto column = [&](const char* set, std::size_t k) {
    std::vector<double> v;
    for (const auto& r : rows)
      if (r.set == set) v.push_back(r.s.values[k]);
    return v;
  };
  const std::size_t n_files = column("files", 0).size(), n_zoo = column("zoo", 0).size();
  auto summary = [](const std::vector<double>& v) {
    char b[96];
    std::snprintf(b, sizeof b, "%9.4g [%9.4g, %9.4g]", eval::finite_quantile(v, 0.5), eval::finite_quantile(v, 0.1),
                  eval::finite_quantile(v, 0.9));
    return std::string(b);
  };
  if (c.stats_window > 0)
    std::printf("in pieces of %g s, at most %d a clip (a clip shorter than that whole)\n", c.stats_window, c.stats_pieces);
  std::printf("%-22s %-36s %-36s %s\n", "statistic", ("files (" + std::to_string(n_files) + "): median [p10, p90]").c_str(),
              ("zoo (" + std::to_string(n_zoo) + "): median [p10, p90]").c_str(), n_files && n_zoo ? "KS distance" : "");
  for (std::size_t k = 0; k < eval::motion_statistic_count; ++k) {
    const auto f = column("files", k), z = column("zoo", k);
    std::printf("%-22s %-36s %-36s", eval::motion_statistic_info[k].name, n_files ? summary(f).c_str() : "",
                n_zoo ? summary(z).c_str() : "");
    if (n_files && n_zoo) std::printf(" %.3f", eval::ks_distance(z, f));
    std::printf("\n");
  }
  if (!c.stats_csv.empty()) {
    std::string csv = "set,source";
    for (const auto& info : eval::motion_statistic_info) csv += std::string(",") + info.name;
    csv += "\n";
    for (const auto& r : rows) {
      std::string source = r.source;
      std::replace(source.begin(), source.end(), ',', ';');
      csv += r.set + "," + source;
      for (double v : r.s.values) csv += "," + (std::isfinite(v) ? fmt_g(v) : std::string());
      csv += "\n";
    }
    io::write_file_atomically(c.stats_csv, csv);
    std::printf("wrote %s (%zu clips)\n", c.stats_csv.c_str(), rows.size());
  }
  return failures ? 1 : 0;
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
  add_zoo_variation_options(c->zoo, c->zoo_options);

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

  auto* st = c->stats = app.add_subcommand("stats", "How clips move (speeds, ranges, rotation from rest, noise, contacts, periodicity): "
                                                      "per statistic the files' and the zoo's quantiles and their Kolmogorov-Smirnov distance");
  st->add_option("files", c->stats_files, "BVH files or directories (searched recursively)");
  st->add_option("--zoo", c->stats_zoo, "Also this many procedural zoo clips, compared with the files")->capture_default_str()->check(CLI::Range(0, 100000));
  st->add_option("--zoo-seed", c->stats_zoo_seed, "Seed of those zoo clips")->capture_default_str();
  std::vector<std::string> families;
  for (auto f : zoo::all_families) families.push_back(zoo::family_name(f));
  st->add_option("--zoo-family", c->stats_families, "Keep only the zoo clips of this family (repeatable), to compare like with like")
      ->check(CLI::IsMember(families));
  st->add_option("--csv", c->stats_csv, "Write every clip's (or piece's) statistics to this CSV file");
  st->add_option("--window", c->stats_window, "Cut every clip into pieces of this many seconds (0: whole clips), so that long "
                                               "captures and short zoo clips compare at one length")
      ->capture_default_str()->check(finite_range(0, 3600));
  st->add_option("--pieces", c->stats_pieces, "With --window: at most this many pieces of a clip, evenly spread")
      ->capture_default_str()->check(CLI::Range(1, 1000000));
  add_zoo_variation_options(st, c->zoo_options);
  add_lenient_flag(st, c->lenient);
  return c;
}

int run_file_command(FileCommands& c) {
  if (*c.inspect) return cmd_inspect(c.files, c.json, c.lenient);
  if (*c.zoo) return cmd_zoo(c.zoo_dir, c.count, c.seed, c.zoo_options);
  if (*c.view_cmd) return cmd_view(c);
  if (*c.stats) return cmd_stats(c);
  if (*c.render) return cmd_render(c.render_file, c.render_out, c.gif, c.view, c.frames, c.size, c.lenient);
  return -1;
}

}  // namespace samor_cli
