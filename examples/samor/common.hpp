// SPDX-License-Identifier: MIT
// What the `samor` subcommands share: number formatting, the BVH read policy, expanding file
// arguments, writing decoded clips as BVH (and a PNG strip), CSV logs that survive a resume,
// loss plots and progress bars. The work itself is the library's (samor/api.hpp).
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <system_error>
#include <thread>
#include <vector>

#include <unistd.h>

#include <CLI/CLI.hpp>

#include <samor/samor.hpp>

#include "job.hpp"

namespace samor_cli {

namespace fs = std::filesystem;
using namespace samor;

inline std::string fmt(double v, int precision = 4) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", precision, v);
  return b;
}
inline std::string fmt_time(double s) {
  if (!std::isfinite(s) || s < 0) return "--:--";
  const long long t = static_cast<long long>(s + 0.5);
  char b[32];
  if (t >= 3600) std::snprintf(b, sizeof b, "%lld:%02lld:%02lld", t / 3600, (t / 60) % 60, t % 60);
  else std::snprintf(b, sizeof b, "%02lld:%02lld", t / 60, t % 60);
  return b;
}

// How every command reads BVH (samor::ReadOptions): strict, or with --lenient what can be
// read is read and each oddity becomes a warning on stderr. Training (--bvh) and evaluation share it.
inline ReadOptions read_options(bool lenient) {
  ReadOptions o;
  o.lenient = lenient;
  o.on_warning = [](const std::string& w) { std::fprintf(stderr, "samor: warning: %s\n", w.c_str()); };
  return o;
}
inline constexpr const char* kLenientHelp =
    "Read BVH files leniently: accept a frame count that disagrees with the data, a repeated joint name or channel "
    "(each reported as a warning); strict by default";

// JSON text for the terminal: bytes that are not UTF-8 (a joint name or path in another
// encoding) become U+FFFD instead of losing the whole report to an exception.
inline std::string json_text(const nlohmann::json& j) { return j.dump(2, ' ', false, nlohmann::json::error_handler_t::replace); }
inline std::string json_text(const nlohmann::ordered_json& j) {
  return j.dump(2, ' ', false, nlohmann::ordered_json::error_handler_t::replace);
}

// Every output of a command checked before anything is read or written: each may be written
// (io::check_destination: no link, device, FIFO, directory or read-only file), no two are the
// same, and none is one of the inputs (the same file through any path). `who` prefixes errors.
inline void check_outputs(const std::string& who, const std::vector<fs::path>& outputs, const std::vector<fs::path>& inputs) {
  std::vector<fs::path> seen;
  for (const auto& o : outputs) {
    if (o.empty()) continue;
    try {
      io::check_destination(o);
      io::check_not_an_input(o, inputs);
    } catch (const std::exception& e) {
      throw error(who + ": " + e.what());
    }
    for (const auto& s : seen)
      if (fs::weakly_canonical(s) == fs::weakly_canonical(o))
        throw error(who + ": " + o.string() + " is named as two outputs");
    seen.push_back(o);
  }
}

// CLI11 validators for numbers that must be finite (CLI::Range lets NaN through).
inline std::string fmt_g(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}
// A finite number in [lo, hi] (lo_open: > lo) or the reason it is not.
inline std::string finite_number_error(const std::string& in, double lo, double hi, bool lo_open) {
  double v = 0;
  try {
    std::size_t used = 0;
    v = std::stod(in, &used);
    if (used != in.size()) return "not a number: " + in;
  } catch (const std::exception&) {
    return "not a number: " + in;
  }
  if (!std::isfinite(v) || (lo_open ? !(v > lo) : v < lo) || v > hi)
    return "must be a finite number " + std::string(lo_open ? "> " + fmt_g(lo) + " and <= " + fmt_g(hi)
                                                            : "in [" + fmt_g(lo) + ", " + fmt_g(hi) + "]") +
           ", got " + in;
  return {};
}
inline CLI::Validator finite_range(double lo, double hi) {
  return CLI::Validator([lo, hi](std::string& in) { return finite_number_error(in, lo, hi, false); },
                        "FINITE in [" + fmt_g(lo) + ", " + fmt_g(hi) + "]");
}
inline CLI::Validator finite_positive(double hi = 1e12) {
  return CLI::Validator([hi](std::string& in) { return finite_number_error(in, 0, hi, true); }, "FINITE > 0");
}
// Worker threads: 1 up to a sane multiple of the machine's cores.
inline int max_threads() { return std::max(64, 4 * static_cast<int>(std::thread::hardware_concurrency())); }

// How a command computes: --threads and --precision (the float products' precision,
// core/precision.hpp). A training run records the precision it trains at in its checkpoint
// (TrainingLoop::run_state); --resume without --precision continues at that one.
struct ComputeOptions {
  int threads = 0;        // 0: all cores
  std::string precision;  // empty: fp32, or a resumed run's own
  int replicas = 0;       // training: data-parallel replicas on threads (0: one a thread; 1: kernels on the threads)

  // How many replicas a training command runs (training/thread_replicas.hpp): --replicas, or by
  // default one a thread (at most one a batch item), each on one thread; 1 in an MPI job, whose
  // processes are the replicas.
  int replicas_for(const std::string& command, Collective& world, long long batch) const {
    if (world.size() > 1) {
      if (replicas > 1)
        throw error(command + ": --replicas " + std::to_string(replicas) + " in an MPI job of " + std::to_string(world.size()) +
                    " processes: the processes are the replicas (leave --replicas out)");
      return 1;
    }
    if (replicas > batch)
      throw error(command + ": --replicas " + std::to_string(replicas) + " is more than the batch of " + std::to_string(batch) +
                  " (each replica trains a share of every batch)");
    if (replicas > 0) return replicas;
    return static_cast<int>(std::min<long long>(num_threads(), batch));
  }

  // Sets the thread count and the precision (empty: `fallback`), saying on stderr when bf16 was
  // asked for on a CPU without AVX512-BF16 (the products then stay fp32).
  void apply(const std::string& command, const std::string& fallback = "fp32") const {
    if (threads > 0) set_num_threads(threads);
    const auto p = parse_matmul_precision(precision.empty() ? fallback : precision);
    set_matmul_precision(p);
    if (p == MatmulPrecision::bf16)
      std::fprintf(stderr, bf16_matmul_supported() ? "%s: matrix products at bf16 (bfloat16 inputs, float sums)\n"
                                                   : "%s: this CPU has no AVX512-BF16; the products run at fp32\n",
                   command.c_str());
  }
  // A training command: a resumed run continues at the precision its checkpoint (`prefix`.
  // matmul_precision) trained at unless --precision says otherwise (said on stderr).
  void apply_to_run(const std::string& command, bool resume, const fs::path& ckpt, const std::string& prefix) const {
    std::string stored;
    if (resume && fs::exists(ckpt)) {
      const auto meta = io::SafetensorsFile::open(ckpt).metadata();
      const auto it = meta.find(prefix + ".matmul_precision");
      if (it != meta.end()) stored = it->second;
    }
    if (!stored.empty() && !precision.empty() && precision != stored)
      std::fprintf(stderr, "%s: the run trained at %s; continuing at %s (not the steps it would have taken)\n", command.c_str(),
                   stored.c_str(), precision.c_str());
    apply(command, stored.empty() ? "fp32" : stored);
  }
};

// Options several commands share, each registered here once.
inline void add_compute_options(CLI::App* a, ComputeOptions& c) {
  a->add_option("--threads", c.threads, "Worker threads (default: all cores)")->check(CLI::Range(1, max_threads()));
  a->add_option("--precision", c.precision,
                "Precision of the matrix products: fp32 (the default; a resumed run: its own) or bf16 (bfloat16 inputs, float "
                "sums, float weights and everything else; through AVX512-BF16 where the CPU has it, fp32 elsewhere)")
      ->check(CLI::IsMember({"fp32", "bf16"}));
}
// The training commands' --replicas.
inline void add_replicas_option(CLI::App* a, ComputeOptions& c) {
  a->add_option("--replicas", c.replicas,
                "Data-parallel replicas on the threads of this process, each training its share of every batch on one "
                "thread (default: one a thread, --threads or all cores; 1: one replica whose matrix products and other "
                "kernels are split over the threads, as before 2026-12-25). The gradients are summed over the replicas, "
                "which stay identical; results depend on the count as on an MPI job's size")
      ->check(CLI::Range(1, 4096));
}
inline void add_lenient_flag(CLI::App* a, bool& lenient) { a->add_flag("--lenient", lenient, kLenientHelp); }
// How the model commands write decoded motion (DecodeOptions), from their flags.
struct DecodeFlags {
  bool no_ground = false;
  bool no_plant = false;
  double limb_clearance = LimbClearanceOptions{}.clearance;
  DecodeOptions options() const {
    DecodeOptions d;
    d.ground = !no_ground;
    d.plant_feet = !no_plant;
    d.limb_clearance = limb_clearance;
    return d;
  }
};
inline void add_decode_flags(CLI::App* a, DecodeFlags& d) {
  a->add_flag("--no-ground", d.no_ground,
              "Write the motion as decoded, without shifting it vertically onto the target's floor (by default a clip meets "
              "the floor as the clip it was encoded from did: a transfer its source, a composition clip B, an edit its "
              "source; a generated clip stands where the decoder marks contacts)");
  a->add_option("--limb-clearance", d.limb_clearance,
                "Keep bones that stand apart at least this far apart (normalized units, the body's largest extent 1: 0.03 is "
                "5 cm on a 1.75 m human), turning the limbs about their roots where they come closer; 0 writes them as "
                "decoded")
      ->check(CLI::Range(0.0, 0.5))
      ->capture_default_str();
  a->add_flag("--no-plant", d.no_plant,
              "Leave the feet as decoded: by default a foot the decoder marks in contact stands still on the floor for the "
              "contact, as high as when the rig stands, and no joint of a leg goes under the floor (the legs bend to reach)");
}
inline void add_render_option(CLI::App* a, std::string& png) { a->add_option("--render", png, "Also draw the result as a PNG strip"); }
inline void add_out_bvh_option(CLI::App* a, std::string& out) { a->add_option("--out", out, "Output BVH")->required(); }
inline void add_view_option(CLI::App* a, std::string& html) {
  a->add_option("--view", html, "Also write a viewer page (one self-contained HTML file) of the inputs and the result");
}

// Files named on the command line: BVH files, or directories searched recursively.
inline std::vector<fs::path> expand_inputs(const std::vector<std::string>& inputs) {
  std::vector<fs::path> files;
  for (const auto& in : inputs) {
    std::error_code ec;
    if (fs::is_directory(in, ec)) {
      std::vector<fs::path> found;
      for (fs::recursive_directory_iterator it(in, fs::directory_options::skip_permission_denied, ec), end;
           !ec && it != end; it.increment(ec))
        if (it->is_regular_file(ec) && data::detail::has_bvh_extension(it->path())) found.push_back(it->path());
      std::sort(found.begin(), found.end());
      files.insert(files.end(), found.begin(), found.end());
    } else {
      files.emplace_back(in);
    }
  }
  return files;
}

// The model a command uses: the one named (run directory, model folder or file), or the shipped
// one when none is (said on stderr, so that output piped elsewhere stays clean).
inline fs::path model_or_shipped(const std::string& named, const char* shipped_name, const std::string& who) {
  if (!named.empty()) return model_file_of(named, shipped_name);
  try {
    const fs::path p = shipped_model_file(shipped_name);
    std::fprintf(stderr, "%s: using the shipped model %s\n", who.c_str(), p.string().c_str());
    return p;
  } catch (const std::exception&) {
    throw error(who + ": no model named and no shipped model at '" + (shipped_model_dir() / shipped_name).string() +
                "' (pass one, or set SAMOR_MODEL_DIR to a folder holding " + shipped_name + ")");
  }
}

// Positions (T, J, 3) of denormalized features.
inline Tensor<double, dynamic_shape<3>> positions_of(const Tensor<float, dynamic_shape<3>>& f) {
  return decode_features(f).positions;
}

// Writes a decoded clip as BVH, with `render` a PNG strip of it and with `view` a viewer page
// showing the clips in `beside` (name, clip: the inputs) and the result. Every file is made in
// memory before any is written, so a failure leaves none.
inline void write_clip(const fs::path& out, const Clip& clip, const std::string& render, const std::string& view = {},
                       const std::vector<std::pair<std::string, const Clip*>>& beside = {}) {
  std::optional<io::Image> strip;
  if (!render.empty()) {
    strip = render_strip(clip);
    io::check_destination(render);  // before the BVH is written (write_file_atomically checks out)
  }
  std::string page;
  if (!view.empty()) {
    std::vector<io::ViewClip> shown;
    for (const auto& [name, c] : beside) shown.push_back(view_clip(*c, name));
    shown.push_back(view_clip(clip, "result: " + out.filename().string()));
    page = io::format_view_page(shown);
    io::check_destination(view);
  }
  write_bvh(out, clip);
  std::printf("wrote %s (%lld frames, %lld joints)\n", out.string().c_str(), static_cast<long long>(clip.frames()),
              static_cast<long long>(clip.joints()));
  if (strip) {
    io::write_png(render, *strip);
    std::printf("wrote %s\n", render.c_str());
  }
  if (!page.empty()) {
    io::write_file_atomically(view, page);
    std::printf("wrote %s\n", view.c_str());
  }
}

// How `clip` meets the floor of `frame_of` (a rig at `fps`; a transfer's result in its target's
// frame) and whether its limbs pass through the body (bones apart when that rig stands, come
// within 0.02 of each other): two lines on stdout, in body extents (the rig's normalized units).
inline void print_floor_and_limbs(const std::string& label, const Clip& clip, const Rig& frame_of, double fps) {
  const auto& rig = frame_of.at(fps);
  const auto g = eval::ground_contact(clip.skeleton(), clip.motion(), rig.frame);
  std::printf("  floor, %s: lowest joint %+.3f (median over frames), deepest %+.3f; below the floor in %.0f %% of frames, in the air in "
              "%.0f %%; planted joints slide %.3f /s (body extents)\n",
              label.c_str(), g.lowest_median, g.deepest, 100 * g.below_share, 100 * g.above_share, g.foot_slide);
  const auto l = eval::limb_crossings(clip.skeleton(), clip.motion(), rig);
  const auto& names = clip.skeleton().names;
  std::printf("  limbs, %s: bones apart when standing cross (within 0.02) in %.0f %% of frames, %.2f pairs a frame, closest %.3f "
              "(%lld pairs watched)%s\n",
              label.c_str(), 100 * l.share, l.pairs_per_frame, l.closest, static_cast<long long>(l.watched),
              l.worst_a < 0 ? ""
                            : ("; most often the bones to " + names[static_cast<std::size_t>(l.worst_a)] + " and " +
                               names[static_cast<std::size_t>(l.worst_b)])
                                  .c_str());
}

struct CsvLog {
  fs::path path;
  std::vector<std::string> rows;  // without the header
  std::string header;
  void load(long long up_to_step) {  // keep rows of steps <= up_to_step (resume)
    std::ifstream f(path);
    std::string line;
    bool first = true;
    while (std::getline(f, line)) {
      if (first) {
        first = false;
        continue;
      }
      if (std::atoll(line.c_str()) <= up_to_step) rows.push_back(line);
    }
  }
  void save() const {
    std::string text = header + "\n";
    for (const auto& r : rows) text += r + "\n";
    io::write_file_atomically(path, text);
  }
};

// A loss curve from CSV rows: column train_col of `train` (smoothed over 20 steps) and
// val_col of `val`, against column 0 (the step).
inline void write_loss_plot(const fs::path& png, const CsvLog& train, const CsvLog& val, int train_col, int val_col,
                            const std::string& train_label, const std::string& val_label) {
  auto column = [](const CsvLog& log, int col, std::vector<double>& x, std::vector<double>& y) {
    for (const auto& r : log.rows) {
      std::stringstream ss(r);
      std::string cell;
      std::vector<double> v;
      while (std::getline(ss, cell, ',')) v.push_back(std::atof(cell.c_str()));
      if (static_cast<int>(v.size()) > col) {
        x.push_back(v[0]);
        y.push_back(v[static_cast<std::size_t>(col)]);
      }
    }
  };
  io::Plot p;
  std::vector<double> x, y, vx, vy;
  column(train, train_col, x, y);
  column(val, val_col, vx, vy);
  std::vector<double> sm(y.size());
  double acc = 0;
  for (std::size_t i = 0; i < y.size(); ++i) {
    acc += y[i];
    if (i >= 20) acc -= y[i - 20];
    sm[i] = acc / static_cast<double>(std::min<std::size_t>(i + 1, 20));
  }
  p.add(train_label + " (blue)", x, sm);
  p.add(val_label + " (red)", vx, vy);
  io::write_png(png, p.render(720, 360));
}

// How far zoo clips depart from clean procedural motion (train, train-generator, zoo, stats).
inline void add_zoo_variation_options(CLI::App* a, zoo::ZooOptions& o) {
  a->add_option("--zoo-pace", o.pace_variation, "Most a zoo clip's pace swings (its time runs at 1 +- up to this; 0: constant pace)")
      ->capture_default_str()->check(finite_range(0, 0.9));
  a->add_option("--zoo-tremor", o.tremor, "Most a zoo joint's slow random wobble turns it, in degrees (0: none)")
      ->capture_default_str()->check(finite_range(0, 30));
  a->add_option("--zoo-wander", o.heading_wander, "Most a walking zoo clip's yaw rate drifts, in rad/s (0: straight lines and steady arcs)")
      ->capture_default_str()->check(finite_range(0, 3));
  a->add_option("--zoo-flat-bind", o.flat_bind_pose, "Share of zoo characters written in a bind pose with the bones along one axis "
                                                      "(the same motion; as many real exporters write rigs)")
      ->capture_default_str()->check(finite_range(0, 1));
  a->add_option("--zoo-bind-roll", o.bind_roll, "Most each joint of those bind-pose rigs is rolled about its bone, in degrees (exporters "
                                                "orient the other two axes differently; 0: the shortest turn onto the bone)")
      ->capture_default_str()->check(finite_range(0, 180));
}

// Where training clips come from: the options `train` and `train-generator` share.
inline void add_clip_source_options(CLI::App* t, data::ClipSource& s, const std::string& bvh_help) {
  t->add_option("--data", s.data, "zoo (procedural clips with captions) or none (only --bvh)")->capture_default_str();
  t->add_option("--bvh", s.bvh_dirs, bvh_help);
  t->add_option("--exclude", s.exclude, "Drop clips whose source path contains this text (repeatable)");
  t->add_option("--holdout-family", s.holdout_family, "Zoo family kept out of training, validated on (repeatable)");
  t->add_option("--zoo-clips", s.zoo_count, "Number of zoo clips")->capture_default_str()->check(CLI::Range(4, 100000));
  add_zoo_variation_options(t, s.zoo_options);
  t->add_option("--validation", s.validation_fraction, "Fraction of characters held out for validation")
      ->capture_default_str()->check(CLI::Range(0.0, 0.9));
}

// data::load_training_clips with its progress and warnings on stderr, prefixed by `who`.
inline data::TrainingClips training_clips_for(const data::ClipSource& s, std::uint64_t seed, double fps, const std::string& who) {
  return data::load_training_clips(s, seed, fps, who, [&](const std::string& line) { std::fprintf(stderr, "%s: %s\n", who.c_str(), line.c_str()); });
}

// A run directory at the start of training: the temporaries a killed run left are removed.
inline void clean_run_directory(const fs::path& run, const std::string& who) {
  for (const auto& p : io::remove_stale_temporaries(run))
    std::fprintf(stderr, "%s: removed %s, left by a run that was killed while writing\n", who.c_str(), p.string().c_str());
}

// A one-line progress bar: "[#####.......]" for a fraction in [0, 1].
inline std::string progress_bar(double fraction, int width = 24) {
  const int filled = static_cast<int>(std::min(1.0, std::max(0.0, fraction)) * width);
  return "[" + std::string(static_cast<std::size_t>(filled), '#') + std::string(static_cast<std::size_t>(width - filled), '.') + "]";
}

// What a `train` command says about its data-parallel job: at the start (more than one process),
// and on resuming a checkpoint that a job of another size wrote (`written_by`: its metadata value,
// empty where it has none). items: "windows" or "clips".
// A training command's trainer: `replicas` of it on this process's threads (ThreadReplicas,
// built by make(r, data) from copies of `data`, the last one moved), or one trainer distributed
// over `world` (a process of one, or one process of an MPI job). train(driver) runs the loop on
// whichever it is.
template <class Trainer>
struct TrainerReplicas {
  std::unique_ptr<Trainer> single;
  std::unique_ptr<model::ThreadReplicas<Trainer>> threaded;

  template <class Data, class Make>
  TrainerReplicas(int replicas, Collective& world, Data&& data, Make make) {
    if (replicas > 1) {
      threaded = std::make_unique<model::ThreadReplicas<Trainer>>(
          replicas, [&](int r) { return make(r, r + 1 < replicas ? std::decay_t<Data>(data) : std::move(data)); });
    } else {
      single = make(0, std::move(data));
      single->distribute(world);
    }
  }
  Trainer& primary() { return threaded ? threaded->primary() : *single; }
  template <class F>
  auto train(F&& loop) {
    return threaded ? loop(*threaded) : loop(*single);
  }
};

// `job`: the processes of an MPI job, or the replicas on this process's threads (`threads`).
inline void describe_job(const std::string& command, Collective& job, long long batch, const char* items, bool threads = false) {
  if (job.size() == 1) return;
  const long long least = batch / job.size(), most = least + (batch % job.size() ? 1 : 0);
  if (threads)
    std::fprintf(stderr, "%s: data-parallel over %d replicas, one thread each: each batch of %lld %s split %lld or %lld per replica\n",
                 command.c_str(), job.size(), batch, items, least, most);
  else
    std::fprintf(stderr, "%s: data-parallel over %d processes, %d threads each: each batch of %lld %s split %lld or %lld per process\n",
                 command.c_str(), job.size(), num_threads(), batch, items, least, most);
}
inline void note_other_job_size(const std::string& command, const std::string& written_by, Collective& world, long long batch,
                                const char* items) {
  if (!written_by.empty() && std::atoi(written_by.c_str()) != world.size())
    std::fprintf(stderr, "%s: the checkpoint was written by a job of %s process(es), this one has %d: the same training (each "
                         "batch of %lld %s is split over the processes), up to the order of float sums\n",
                 command.c_str(), written_by.c_str(), world.size(), batch, items);
}

// The step plan a resumed run keeps (its checkpoint's, under metadata `prefix`; returned, 0 when
// the run was planned by time), said when --steps moves it. Without --steps or --minutes the run
// finishes its own plan: its steps, or its time budget (default_minutes where it has none).
inline long long resumed_plan(const io::SafetensorsFile& f, const std::string& prefix, const std::string& command,
                              long long& steps, double& minutes, double default_minutes) {
  optim::RunPlan stored;
  double stored_seconds = 0;
  optim::restore_plan(f.metadata(), prefix, stored, stored_seconds);
  if (steps > 0 && stored.total_steps > 0 && stored.total_steps != steps)
    std::fprintf(stderr, "%s: the run was planned for %lld steps; continuing to %lld with its schedule\n", command.c_str(),
                 stored.total_steps, steps);
  if (steps <= 0 && minutes <= 0) {
    if (stored.total_steps > 0) steps = stored.total_steps;
    else minutes = stored.time_budget > 0 ? stored.time_budget / 60 : default_minutes;
  }
  return stored.total_steps;
}

// The loop the `train` commands run: steps until --steps (goal), --stop-at or the --minutes
// budget (the whole run's, earlier processes of a resumed run included); a progress line on
// stderr (redrawn on a terminal, every 50 steps otherwise), validation and checkpoints every
// so many steps, a last validation (unless the last step had one) and a last checkpoint. In a
// data-parallel job the run's clock is the slowest process's, so every process anneals the
// learning rate and stops a timed run on the same step, and the replicas are compared at every
// checkpoint. The command supplies its log row, its progress details, its validation (which
// appends to vlog) and its writing of logs and checkpoint (process 0 only). Returns the
// seconds trained by this process.
struct TrainLoop {
  std::string command;  // "samor train", for messages
  long long goal = 0, stop_at = 0, validate_every = 0, checkpoint_every = 0;
  double budget = 0;  // seconds, when there is no goal
};

template <class Trainer, class Row, class Line, class Validate, class Save>
double run_train_loop(const TrainLoop& o, Collective& world, Trainer& trainer, CsvLog& log, CsvLog& vlog, Row row, Line line,
                      Validate validate, Save save) {
  const bool tty = isatty(fileno(stderr));
  const auto start = std::chrono::steady_clock::now();
  const long long first = trainer.steps();
  const double before = trainer.trained_seconds();
  auto local_now = [&] { return before + std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(); };
  auto clock = [&] { return world.max(local_now()); };  // a collective: every process calls it alike
  auto done = [&] {
    if (o.stop_at > 0 && trainer.steps() >= o.stop_at) return true;
    if (o.goal > 0) return trainer.steps() >= o.goal;
    return clock() >= o.budget;
  };
  auto checkpoint = [&] {
    // The checkpoint is the commit point: the logs go first, and a resume keeps only their rows
    // up to the checkpoint's step, so a kill between the two loses nothing.
    trainer.set_trained_seconds(clock());
    trainer.check_replicas();  // every process, together
    if (world.rank() == 0) save();
  };
  double ema_s = 0;
  while (!done()) {
    trainer.set_trained_seconds(clock());
    const auto s = trainer.step();
    if (!std::isfinite(s.total)) throw error(o.command + ": the loss became " + fmt(s.total) + " at step " + std::to_string(s.step));
    ema_s = ema_s == 0 ? s.seconds : 0.95 * ema_s + 0.05 * s.seconds;
    log.rows.push_back(row(s));
    const double frac = o.goal > 0 ? static_cast<double>(s.step) / static_cast<double>(o.goal) : local_now() / o.budget;
    const double eta = o.goal > 0 ? static_cast<double>(o.goal - s.step) * ema_s : o.budget - local_now();
    const std::string text = progress_bar(frac) + " step " + std::to_string(s.step) +
                             (o.goal ? "/" + std::to_string(o.goal) : std::string()) + "  " + line(s) + "  " +
                             fmt(1.0 / std::max(ema_s, 1e-9), 2) + " steps/s  ETA " + fmt_time(eta);
    if (tty) std::fprintf(stderr, "\r\033[K%s", text.c_str());
    else if (s.step % 50 == 0 || s.step == first + 1) std::fprintf(stderr, "%s\n", text.c_str());
    if (o.validate_every > 0 && s.step % o.validate_every == 0) validate();
    if (o.checkpoint_every > 0 && s.step % o.checkpoint_every == 0) checkpoint();
  }
  if (tty) std::fprintf(stderr, "\n");
  if (vlog.rows.empty() || std::atoll(vlog.rows.back().c_str()) != trainer.steps()) validate();
  checkpoint();
  return clock() - before;
}

// What every train command (train, train-generator, train-evaluator) asks of a run: how long,
// where it stops, how often it validates and checkpoints, its seed and whether it resumes.
// Registered once (add_training_run_options), so the three commands cannot drift apart.
struct TrainingRun {
  double minutes = 0;
  long long steps = 0, stop_at = 0, checkpoint_every = 200, validate_every = 200;
  std::uint64_t seed = 1;
  bool resume = false;

  // A new run given neither --steps nor --minutes trains the command's default length
  // (default_steps when positive, else default_minutes); a resumed one finishes its own plan.
  void default_length(double default_minutes, long long default_steps = 0) {
    if (resume || minutes > 0 || steps > 0) return;
    if (default_steps > 0) steps = default_steps;
    else minutes = default_minutes;
  }
  // A checkpoint already there without --resume, or --resume without one: refused.
  void check_checkpoint(const fs::path& ckpt, const std::string& command) const {
    if (!resume && fs::exists(ckpt)) throw error(command + ": " + ckpt.string() + " exists; pass --resume to continue it or choose another --out");
    if (resume && !fs::exists(ckpt)) throw error(command + " --resume: " + ckpt.string() + " does not exist");
  }
  // The steps the trainer's schedule runs over: a resumed run's own plan (said when --steps
  // moves it; see resumed_plan), else --steps (0: planned by time).
  long long planned_steps(const fs::path& ckpt, const std::string& prefix, const std::string& command, double default_minutes) {
    return resume ? resumed_plan(io::SafetensorsFile::open(ckpt), prefix, command, steps, minutes, default_minutes) : steps;
  }
  // A run planned by time anneals over the clock.
  template <class Trainer>
  void plan_time(Trainer& trainer, long long planned) const {
    if (planned <= 0 && minutes > 0) trainer.plan_time(minutes * 60);
  }
  TrainLoop loop(const std::string& command) const {
    return {command, steps > 0 ? steps : 0, stop_at, validate_every, checkpoint_every, minutes * 60};
  }
};

// The help texts that differ between the train commands.
struct TrainingRunHelp {
  std::string dir;             // "RUN_DIR": what --resume continues
  std::string default_length;  // "default 10 when --steps is not given"
  std::string seed;            // what the seed draws
};

inline void add_training_run_options(CLI::App* t, TrainingRun& r, const TrainingRunHelp& h) {
  auto* mins = t->add_option("--minutes", r.minutes, "Train for this long in all, a resumed run's earlier time included (" + h.default_length +
                                                          "); the learning rate anneals over the time")
                   ->check(finite_positive(1e7));
  auto* steps = t->add_option("--steps", r.steps, "Train until this step (cosine schedule over it)")->check(CLI::Range(1LL, 1000000000LL));
  mins->excludes(steps);
  t->add_option("--stop-at", r.stop_at, "Stop (with a checkpoint) at this step, keeping the --steps schedule; --resume continues")
      ->check(CLI::Range(1LL, 1000000000LL));
  t->add_option("--seed", r.seed, "Seed of " + h.seed)->capture_default_str();
  t->add_flag("--resume", r.resume, "Continue " + h.dir + "/checkpoint.safetensors exactly where it stopped");
  t->add_option("--checkpoint-every", r.checkpoint_every, "Steps between checkpoints (0: only at the end)")
      ->capture_default_str()->check(CLI::Range(0LL, 1000000000LL));
  t->add_option("--validate-every", r.validate_every, "Steps between validations (0: only at the end)")
      ->capture_default_str()->check(CLI::Range(0LL, 1000000000LL));
}

}  // namespace samor_cli
