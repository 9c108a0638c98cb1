// SPDX-License-Identifier: MIT
// samor train / eval / reconstruct / transfer / compose: the part tokenizer from the command
// line. A run directory holds checkpoint.safetensors (the model, its configuration and
// normalization, the optimizer and generator states), config.json, log.csv,
// validation.csv and loss.png.

#include "tokenizer_commands.hpp"

#include "common.hpp"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <numbers>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>

#include <nlohmann/json.hpp>

#include <samor/samor.hpp>

namespace fs = std::filesystem;
using namespace samor;

namespace samor_cli {

struct ModelCommands {
  CLI::App *train = nullptr, *eval = nullptr, *reconstruct = nullptr, *transfer = nullptr, *compose = nullptr,
           *export_ = nullptr, *average = nullptr;
  // train
  std::string out, config = "small";
  data::ClipSource clips;
  TrainingRun run;
  int parts = -1;  // -1: the configuration's
  int batch = 0;   // 0: the configuration's
  int joint_groups = 0;  // 0: the configuration's
  int padding_groups = 0;  // 0: PartTokenizer's default
  int d_model = 0, blocks = -1, downsample = 0, window = 0;  // 0 / -1: the configuration's
  double rotation_std_floor = -1;  // -1: the configuration's
  bool no_attention_supervision = false, no_names = false, slot_prior = false;
  double attention_weight = -1;          // -1: the configuration's
  double decoder_attention_weight = -1;  // -1: the configuration's
  double trajectory_weight = -1;         // -1: the configuration's
  std::string anchor_pose;               // empty: the configuration's
  double root_augmentation = -1;         // -1: the configuration's
  double lr = -1;                        // -1: the configuration's
  std::string init_from;                 // fine-tuning: the model whose weights the run starts from
  ComputeOptions compute;
  // eval and friends
  std::string model;
  std::vector<std::string> inputs;
  bool json = false, lenient = false;
  bool no_overlap = false;  // eval: windows side by side (ClipCodec::set_overlap)
  DecodeFlags decode_flags;
  // average
  std::vector<std::string> soup_models;
  int codebooks_from = 0;
  std::string source, target, a_file, b_file, slots = "front_left,front_right", out_file, render, view;
};

namespace {

// ---------------------------------------------------------------------------------------------
// Shared helpers
// ---------------------------------------------------------------------------------------------

// The rigs round trips go through: one zoo character of each of four families (fixed seed).
std::vector<data::MotionClip> round_trip_rigs(double fps) {
  std::vector<data::MotionClip> out;
  Rng rng(20261213);
  for (zoo::Family f : {zoo::Family::biped, zoo::Family::quadruped, zoo::Family::bird, zoo::Family::hexapod}) {
    const auto c = zoo::make_clip(f, zoo::motions_for(f).front(), rng);
    out.push_back(data::make_clip(c.character.skeleton, c.motion, std::string("zoo/via/") + zoo::family_name(f),
                                  c.caption, fps));
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// samor train
// ---------------------------------------------------------------------------------------------

int cmd_train(ModelCommands& c) {
  if (c.out.empty()) throw error("samor train: --out RUN_DIR is required");
  c.run.default_length(10);
  // A data-parallel job (mpirun): every process loads the same data and trains its share of
  // each batch; process 0 alone writes the run directory and prints.
  Collective& world = job();
  const bool writer = world.rank() == 0;
  const fs::path run(c.out);
  if (writer) {
    fs::create_directories(run);
    clean_run_directory(run, "samor train");
  }
  const fs::path ckpt = run / "checkpoint.safetensors";
  c.run.check_checkpoint(ckpt, "samor train");
  c.compute.apply_to_run("samor train", c.run.resume, ckpt, "tokenizer");
  samor::retain_freed_memory();

  auto cfg = model::TokenizerConfig::named(c.config);
  if (c.parts >= 0) cfg.parts = c.parts;
  if (c.batch > 0) cfg.batch = c.batch;
  if (c.d_model > 0) cfg.d_model = c.d_model;
  if (c.blocks >= 0) cfg.encoder_blocks = cfg.decoder_blocks = c.blocks;
  if (c.downsample > 0) cfg.downsample = c.downsample;
  if (c.window > 0) cfg.window = c.window;
  if (c.joint_groups > 0) cfg.joint_groups = c.joint_groups;
  if (c.attention_weight >= 0) cfg.attention_supervision = c.attention_weight;
  if (c.decoder_attention_weight >= 0) cfg.decoder_attention_supervision = c.decoder_attention_weight;
  if (c.trajectory_weight >= 0) cfg.trajectory_weight = c.trajectory_weight;
  if (c.no_attention_supervision) cfg.attention_supervision = 0;
  if (c.no_names) cfg.use_names = false;
  if (c.slot_prior) cfg.slot_attention_prior = true;
  if (!c.anchor_pose.empty()) cfg.anchor_pose = c.anchor_pose;
  if (c.root_augmentation >= 0) cfg.root_augmentation = c.root_augmentation;
  if (c.lr >= 0) cfg.lr = c.lr;
  if (c.rotation_std_floor >= 0) cfg.rotation_std_floor = c.rotation_std_floor;
  if (cfg.parts <= 1) cfg.attention_supervision = cfg.decoder_attention_supervision = 0;  // no slots to supervise
  cfg.validate();

  auto clips = training_clips_for(c.clips, c.run.seed, static_cast<double>(cfg.fps), "samor train");
  model::TrainingData td;
  td.train = std::move(clips.train);
  td.validation = std::move(clips.validation);
  td.stats = model::training_stats(cfg, td.train);
  std::fprintf(stderr, "samor train: %zu training clips, %zu validation clips (%zu held-out characters)\n",
               td.train.size(), td.validation.size(), clips.validation_characters);

  const long long planned = c.run.planned_steps(ckpt, "tokenizer", "samor train", 10);
  // Replica r's trainer; every replica alike (replica 0 says what it does).
  auto make_trainer = [&](int r, model::TrainingData data) {
    auto trainer = std::make_unique<model::TokenizerTrainer>(cfg, std::move(data), c.run.seed, planned);
    c.run.plan_time(*trainer, planned);
    if (c.padding_groups > 0) trainer->model().set_padding_groups(c.padding_groups);
    if (c.run.resume) {
      if (!c.init_from.empty() && r == 0)
        std::fprintf(stderr, "samor train: --resume continues the run's own weights; --init-from is not read again\n");
      trainer->resume(ckpt);
      if (r == 0)
        std::fprintf(stderr, "samor train: resumed %s at step %lld (%s trained)\n", ckpt.string().c_str(), trainer->steps(),
                     fmt_time(trainer->trained_seconds()).c_str());
    } else if (!c.init_from.empty()) {
      const fs::path from = model_file_of(c.init_from);
      trainer->initialize_from(from);
      if (r == 0)
        std::fprintf(stderr, "samor train: fine-tuning %s (its weights, codebooks and normalization; a fresh optimizer)\n",
                     from.string().c_str());
    }
    return trainer;
  };
  const int replicas = c.compute.replicas_for("samor train", world, cfg.batch);
  TrainerReplicas<model::TokenizerTrainer> trainers(replicas, world, std::move(td), make_trainer);
  model::TokenizerTrainer& trainer = trainers.primary();
  if (c.run.resume) {
    // The checkpoint holds one replica and the step's generators, which every process shares:
    // it resumes on any number of processes or replicas (the batch stays the whole job's).
    const auto f = io::SafetensorsFile::open(ckpt);
    const auto written_by = f.metadata().find("tokenizer.processes");
    note_other_job_size("samor train", written_by == f.metadata().end() ? std::string() : written_by->second,
                        trainer.job(), cfg.batch, "windows");
  }
  if (writer) io::write_file_atomically(run / "config.json", nlohmann::json::parse(model::to_json(cfg)).dump(2) + "\n");
  std::fprintf(stderr, "samor train: config %s, %lld parameters, %zu training windows, %zu validation windows\n",
               cfg.name.c_str(), static_cast<long long>(nn::parameter_count<float>(trainer.model())),
               trainer.train_windows(), trainer.validation_windows());
  describe_job("samor train", trainer.job(), cfg.batch, "windows", replicas > 1);

  CsvLog log{run / "log.csv", {}, "step,lr,total,reconstruction,position,velocity,commitment,attention,decoder_attention,grad_norm,perplexity,usage,resets,active_layers,seconds,trajectory,reduce_seconds"};
  CsvLog vlog{run / "validation.csv", {}, "step,windows,total,reconstruction,nmpjpe,nmpjpe_global"};
  if (c.run.resume) {
    log.load(trainer.steps());
    vlog.load(trainer.steps());
  }
  const bool tty = isatty(fileno(stderr));
  const long long first = trainer.steps();
  const TrainLoop loop = c.run.loop("samor train");
  auto train_with = [&](auto& driver) {
    return run_train_loop(
        loop, world, driver, log, vlog,
        [&](const model::TokenizerStepLog& s) {
          return std::to_string(s.step) + "," + fmt(s.lr, 8) + "," + fmt(s.total, 6) + "," + fmt(s.reconstruction, 6) + "," +
                 fmt(s.position, 6) + "," + fmt(s.velocity, 6) + "," + fmt(s.commitment, 6) + "," + fmt(s.attention, 6) + "," +
                 fmt(s.decoder_attention, 6) + "," + fmt(s.grad_norm, 4) + "," + fmt(s.perplexity, 2) + "," + fmt(s.usage, 4) + "," +
                 std::to_string(s.resets) + "," + std::to_string(s.active_layers) + "," + fmt(s.seconds, 4) + "," +
                 fmt(s.trajectory, 6) + "," + fmt(s.reduce_seconds, 5);
        },
        [&](const model::TokenizerStepLog& s) {
          return "loss " + fmt(s.total) + " rec " + fmt(s.reconstruction) + " pos " + fmt(s.position) + " att " +
                 fmt(s.attention, 3) + (cfg.decoder_attention_supervision > 0 ? " datt " + fmt(s.decoder_attention, 3) : std::string()) +
                 " commit " + fmt(s.commitment) + "  ppl " + fmt(s.perplexity, 1) + " use " + fmt(100 * s.usage, 1) + "%";
        },
        [&] {
          const auto v = driver.validate();
          vlog.rows.push_back(std::to_string(v.step) + "," + std::to_string(v.windows) + "," + fmt(v.total, 6) + "," +
                              fmt(v.reconstruction, 6) + "," + fmt(v.nmpjpe, 6) + "," + fmt(v.nmpjpe_global, 6));
          std::fprintf(stderr, "%svalidation at step %lld: reconstruction %.4f, nMPJPE %.4f (global %.4f) over %lld windows\n",
                       tty ? "\r\033[K" : "", v.step, v.reconstruction, v.nmpjpe, v.nmpjpe_global,
                       static_cast<long long>(v.windows));
        },
        [&] {
          log.save();
          vlog.save();
          trainer.save(ckpt);
          write_loss_plot(run / "loss.png", log, vlog, 3, 3, "train reconstruction", "validation reconstruction");
        });
  };
  const double took = trainers.train(train_with);
  if (!writer) return 0;
  std::printf("trained %lld steps in %s; model: %s; logs: %s, %s, %s\n", trainer.steps() - first,
              fmt_time(took).c_str(), ckpt.string().c_str(), (run / "log.csv").string().c_str(),
              (run / "validation.csv").string().c_str(), (run / "loss.png").string().c_str());
  return 0;
}

// ---------------------------------------------------------------------------------------------
// samor eval
// ---------------------------------------------------------------------------------------------

int cmd_eval(ModelCommands& c) {
  c.compute.apply("samor eval");
  samor::retain_freed_memory();
  const fs::path model_file = model_or_shipped(c.model, "tokenizer.safetensors", "samor eval");
  auto tokenizer = Tokenizer::load(model_file);
  auto& tok = tokenizer.model();
  const double fps = tokenizer.fps();
  auto& codec = tokenizer.codec();
  codec.set_overlap(!c.no_overlap);
  const auto vias = round_trip_rigs(fps);
  const auto files = expand_inputs(c.inputs);
  if (files.empty()) throw error("samor eval: no BVH files found in the given inputs");
  const bool tty = isatty(fileno(stderr));
  nlohmann::ordered_json out;
  out["model"] = model_file.string();
  out["config"] = nlohmann::json::parse(model::to_json(tok.config()));
  out["overlapping_windows"] = codec.overlap();
  out["files"] = nlohmann::json::array();
  out["skipped"] = nlohmann::json::array();
  eval::MetricsMean mean;
  double rt_sum = 0, usage_sum = 0, unq_sum = 0, entropy_sum = 0, heading_sum = 0;
  index_t rt_n = 0;
  for (std::size_t i = 0; i < files.size(); ++i) {
    const auto& f = files[i];
    try {
      const Clip file = read_clip(f, read_options(c.lenient));
      const auto& clip = file.at(fps);
      if (auto why = data::rejection_reason(clip)) throw error(*why);
      const auto ref = positions_of(clip.features);
      const auto codes = codec.encode(clip);
      const auto rec = codec.decode(codes, clip, &clip);
      Tensor<float, dynamic_shape<2>> contacts({clip.frames(), clip.joints()});
      for (index_t t = 0; t < clip.frames(); ++t)
        for (index_t j = 0; j < clip.joints(); ++j) contacts(t, j) = clip.features(t, j, 12);
      const auto m = eval::motion_metrics(positions_of(rec), ref, clip.skeleton, model::TokenizerTrainer::rest_of(clip), contacts);
      mean.add(m);
      const double heading = eval::window_heading_error(rec, clip.features, codec.window()) * 180.0 / std::numbers::pi;
      heading_sum += heading;
      // Round trips through the other rigs.
      double rt = 0;
      for (const auto& via : vias) {
        const auto back = codec.round_trip(clip, via);
        rt += eval::motion_metrics(positions_of(back), ref, clip.skeleton, model::TokenizerTrainer::rest_of(clip), contacts).nmpjpe;
      }
      rt /= static_cast<double>(vias.size());
      // Diagnostics: the same reconstruction without the codebook, and how evenly the decoder's
      // joints read the part tokens.
      const double unq = eval::motion_metrics(positions_of(codec.reconstruct_unquantized(clip)), ref, clip.skeleton,
                                              model::TokenizerTrainer::rest_of(clip), contacts).nmpjpe;
      unq_sum += unq;
      const bool parts = !tok.config().per_joint_tokens();
      const double entropy = parts ? codec.unpooling_entropy(clip) : 0.0;
      entropy_sum += entropy;
      rt_sum += rt;
      ++rt_n;
      std::set<index_t> used;
      for (index_t w = 0; w < codes.codes.extents()[0]; ++w)
        for (index_t t = 0; t < codes.codes.extents()[1]; ++t)
          for (index_t k = 0; k < codes.codes.extents()[2]; ++k) used.insert(codes.codes(w, t, k, 0));
      const double usage = static_cast<double>(used.size()) / static_cast<double>(tok.config().codebook_size);
      usage_sum += usage;
      out["files"].push_back({{"path", f.string()},
                              {"joints", clip.joints()},
                              {"frames", clip.frames()},
                              {"nmpjpe", m.nmpjpe},
                              {"nmpjpe_global", m.nmpjpe_global},
                              {"nmpjpe_pose", m.nmpjpe_pose},
                              {"heading_error_deg", heading},
                              {"roundtrip_nmpjpe", rt},
                              {"nmpjpe_unquantized", unq},
                              {"unpooling_entropy", parts ? nlohmann::ordered_json(entropy) : nlohmann::ordered_json()},
                              {"san_error", m.san_error},
                              {"mpjpe_per_bone", m.mpjpe_bone},
                              {"velocity_error", m.velocity},
                              {"foot_slide", m.foot_slide},
                              {"codebook_usage", usage}});
      if (!c.json)
        std::printf("%-60s J %3lld T %5lld  nMPJPE %.4f  global %.4f  pose %.4f  heading %.1f deg  round trip %.4f  unquantized %.4f  SAN %.5f  vel %.4f  slide %.4f\n",
                    f.string().c_str(), static_cast<long long>(clip.joints()), static_cast<long long>(clip.frames()),
                    m.nmpjpe, m.nmpjpe_global, m.nmpjpe_pose, heading, rt, unq, m.san_error, m.velocity, m.foot_slide);
    } catch (const std::exception& e) {
      out["skipped"].push_back({{"path", f.string()}, {"reason", e.what()}});
      if (!c.json) std::printf("%-60s skipped: %s\n", f.string().c_str(), e.what());
    }
    if (c.json && tty) std::fprintf(stderr, "\r\033[K[%zu/%zu] %s", i + 1, files.size(), f.filename().string().c_str());
  }
  if (c.json && tty) std::fprintf(stderr, "\n");
  const auto mm = mean.mean();
  out["mean"] = {{"files", mean.count},
                 {"nmpjpe", mm.nmpjpe},
                 {"nmpjpe_global", mm.nmpjpe_global},
                 {"nmpjpe_pose", mm.nmpjpe_pose},
                 {"heading_error_deg", mean.count ? heading_sum / static_cast<double>(mean.count) : 0.0},
                 {"roundtrip_nmpjpe", rt_n ? rt_sum / static_cast<double>(rt_n) : 0.0},
                 {"nmpjpe_unquantized", rt_n ? unq_sum / static_cast<double>(rt_n) : 0.0},
                 {"unpooling_entropy", tok.config().per_joint_tokens() || !rt_n
                                           ? nlohmann::ordered_json()
                                           : nlohmann::ordered_json(entropy_sum / static_cast<double>(rt_n))},
                 {"san_error", mm.san_error},
                 {"mpjpe_per_bone", mm.mpjpe_bone},
                 {"velocity_error", mm.velocity},
                 {"foot_slide", mm.foot_slide},
                 {"codebook_usage", mean.count ? usage_sum / static_cast<double>(mean.count) : 0.0}};
  if (mean.count == 0) {  // nothing was measured: no mean that reads like a result
    out["mean"] = nullptr;
    if (c.json) std::printf("%s\n", json_text(out).c_str());
    std::fprintf(stderr, "samor eval: no file could be evaluated (%zu skipped)\n", out["skipped"].size());
    return 1;
  }
  if (c.json) {
    std::printf("%s\n", json_text(out).c_str());
  } else {
    std::printf("mean over %lld files: nMPJPE %.4f  global %.4f  pose %.4f  heading %.1f deg  round trip %.4f  unquantized %.4f  (%zu skipped)\n",
                static_cast<long long>(mean.count), mm.nmpjpe, mm.nmpjpe_global, mm.nmpjpe_pose, heading_sum / static_cast<double>(mean.count),
                rt_n ? rt_sum / static_cast<double>(rt_n) : 0.0, rt_n ? unq_sum / static_cast<double>(rt_n) : 0.0,
                out["skipped"].size());
  }
  return mean.count ? 0 : 1;
}

// ---------------------------------------------------------------------------------------------
// samor export
// ---------------------------------------------------------------------------------------------

// A training checkpoint's tokenizer in its shipped form: weights, codebooks, configuration and
// normalization, no optimizer state; where it came from is kept in its metadata.
int cmd_export(ModelCommands& c) {
  const fs::path from = model_file_of(c.model);
  check_outputs("samor export", {c.out_file}, {from});
  auto loaded = model::load_tokenizer(from);
  const auto f = io::SafetensorsFile::open(from);
  std::map<std::string, std::string> meta;
  for (const auto& [k, v] : f.metadata())
    if (k.rfind("tokenizer.", 0) == 0 && k != "tokenizer.config" && k != "tokenizer.stats") meta[k] = v;
  const auto step_it = f.metadata().find("samor.step");
  const long long step = step_it == f.metadata().end() ? 0 : std::atoll(step_it->second.c_str());
  meta["tokenizer.exported_from"] = from.string();
  model::save_tokenizer(c.out_file, *loaded.model, loaded.stats, step, meta);
  std::printf("wrote %s (%lld parameters, step %lld, no optimizer state)\n", c.out_file.c_str(),
              static_cast<long long>(nn::parameter_count<float>(*loaded.model)), step);
  return 0;
}

// ---------------------------------------------------------------------------------------------
// samor average
// ---------------------------------------------------------------------------------------------

// A model soup (model::average_tokenizers): the mean of the parameters of tokenizers fine-tuned
// from one model, the codebooks of one of them, written in the shipped form.
int cmd_average(ModelCommands& c) {
  std::vector<fs::path> paths;
  for (const auto& m : c.soup_models) paths.push_back(model_file_of(m));
  check_outputs("samor average", {c.out_file}, paths);
  const auto from = static_cast<std::size_t>(c.codebooks_from);  // 0..4095 (the option's check); the library checks the rest
  auto soup = model::average_tokenizers(paths, from);
  std::map<std::string, std::string> meta;
  std::string list;
  long long step = 0;
  for (const auto& p : paths) {
    list += (list.empty() ? "" : "; ") + p.string();
    const auto f = io::SafetensorsFile::open(p);
    const auto it = f.metadata().find("samor.step");
    if (it != f.metadata().end()) step = std::max(step, std::atoll(it->second.c_str()));
  }
  meta["tokenizer.averaged_from"] = list;
  meta["tokenizer.codebooks_from"] = paths[from].string();
  model::save_tokenizer(c.out_file, *soup.model, soup.stats, step, meta);
  std::printf("wrote %s: the mean of %zu models' %lld parameters, codebooks from %s\n", c.out_file.c_str(), paths.size(),
              static_cast<long long>(nn::parameter_count<float>(*soup.model)), paths[from].string().c_str());
  return 0;
}

// ---------------------------------------------------------------------------------------------
// samor reconstruct / transfer / compose
// ---------------------------------------------------------------------------------------------

int cmd_transfer(ModelCommands& c, bool same_rig) {
  const std::string who = same_rig ? "samor reconstruct" : "samor transfer";
  check_outputs(who, {c.out_file, c.render, c.view}, {c.source, c.target});
  auto tok = Tokenizer::load(model_or_shipped(c.model, "tokenizer.safetensors", who));
  const Clip src = read_clip(c.source, read_options(c.lenient));
  const Rig dst = same_rig ? Rig(src) : read_rig(c.target, read_options(c.lenient));
  std::vector<std::pair<std::string, const Clip*>> beside{{"source: " + fs::path(c.source).filename().string(), &src}};
  if (!same_rig) beside.emplace_back("target: " + fs::path(c.target).filename().string(), &dst.clip());
  const DecodeOptions decode = c.decode_flags.options();
  const Clip result = tok.transfer(src, dst, decode);
  write_clip(c.out_file, result, c.render, c.view, beside);
  print_floor_and_limbs("source", src, Rig(src), tok.fps());
  print_floor_and_limbs("result", result, dst, tok.fps());
  return 0;
}

int cmd_compose(ModelCommands& c) {
  check_outputs("samor compose", {c.out_file, c.render, c.view}, {c.a_file, c.b_file, c.target});
  auto tok = Tokenizer::load(model_or_shipped(c.model, "tokenizer.safetensors", "samor compose"));
  if (tok.parts() != part_slot_count)
    throw error("samor compose: the model has " + std::to_string(tok.parts()) + " part tokens; composition needs the 8 slots");
  std::set<index_t> from_a;
  std::stringstream ss(c.slots);
  std::string name;
  while (std::getline(ss, name, ',')) from_a.insert(static_cast<index_t>(part_slot_from_name(name)));
  if (from_a.empty()) throw error("samor compose: --slots names no slot (root,spine,head,tail,front_left,front_right,hind_left,hind_right)");
  const Clip a = read_clip(c.a_file, read_options(c.lenient)), b = read_clip(c.b_file, read_options(c.lenient));
  const Rig dst = c.target.empty() ? Rig(b) : read_rig(c.target, read_options(c.lenient));
  const DecodeOptions decode = c.decode_flags.options();
  const Clip result = tok.decode(tok.compose(tok.encode(a), tok.encode(b), from_a), dst, decode);
  write_clip(c.out_file, result, c.render, c.view,
             {{"a: " + fs::path(c.a_file).filename().string(), &a}, {"b: " + fs::path(c.b_file).filename().string(), &b}});
  print_floor_and_limbs("result", result, dst, tok.fps());
  return 0;
}

}  // namespace

constexpr const char* kModelHelp =
    "Run directory, model folder or checkpoint (default: the shipped model, models/samor-small; $SAMOR_MODEL_DIR)";

std::shared_ptr<ModelCommands> add_model_commands(CLI::App& app) {
  auto c = std::make_shared<ModelCommands>();
  auto* t = c->train = app.add_subcommand("train", "Train the part tokenizer (zoo by default; add real BVH with --bvh)");
  t->add_option("--out", c->out, "Run directory (checkpoint, config.json, log.csv, validation.csv, loss.png)")->required();
  t->add_option("--config", c->config, "tiny, small or reference")->capture_default_str();
  add_clip_source_options(t, c->clips, "Directory of BVH files to train on as well (repeatable)");
  add_training_run_options(t, c->run, {"RUN_DIR", "default 10 when --steps is not given", "data, initialization and sampling"});
  t->add_option("--batch", c->batch,
                "Windows per step, the whole job's under mpirun (split over its processes); default: the configuration's "
                "(16 in small and reference)")
      ->check(CLI::Range(1, 65536));
  t->add_option("--d-model", c->d_model,
                "Override the model width (a multiple of the heads, 4 in small and reference; 64 in small, 128 in reference)")
      ->check(CLI::Range(8, 4096));
  t->add_option("--blocks", c->blocks,
                "Override the graph-transformer blocks of the encoder and of the decoder, each (2 in small, 3 in reference)")
      ->check(CLI::Range(0, 64));
  t->add_option("--downsample", c->downsample,
                "Override the temporal downsampling of the tokens: 1, 2 or 4 frames per token step (4 in small and reference)")
      ->check(CLI::IsMember({1, 2, 4}));
  t->add_option("--window", c->window,
                "Override the training window in frames, a multiple of the downsampling (32 in small, 64 in reference); "
                "clips are encoded in windows of this length")
      ->check(CLI::Range(4, 4096));
  t->add_option("--rotation-std-floor", c->rotation_std_floor,
                "The least standard deviation the 6D rotation features are normalized by (0: the data's own); the "
                "zoo's roots barely tilt (std 0.002-0.04), so without it a real root's tilt comes in at up to 200 std; "
                "recorded in the run's configuration; default: the configuration's (0)")
      ->check(finite_range(0, 10));
  t->add_option("--joint-groups", c->joint_groups,
                "Draw each batch from one of N groups of rigs of about one size (less joint padding, faster steps); "
                "default: the configuration's (1: every batch from all rigs)")
      ->check(CLI::Range(1, 1024));
  t->add_option("--padding-groups", c->padding_groups,
                "Encode and decode each batch in up to N runs of rigs of about one size, each padded only to its own "
                "largest (the same batch and gradients, fewer padded rows: faster); 1: the whole batch padded to its "
                "largest rig")
      ->default_str("4")
      ->check(CLI::Range(1, 64));
  t->add_option("--parts", c->parts, "Override K (1: one global query; 0: per-joint tokens, no pooling)");
  t->add_flag("--no-attention-supervision", c->no_attention_supervision, "Train without attention supervision (baseline)");
  t->add_option("--attention-weight", c->attention_weight, "Override lambda_att, the attention-supervision weight (0.5 in small)")
      ->check(finite_range(0, 1e6));
  t->add_option("--decoder-attention-weight", c->decoder_attention_weight,
                "Weight of the slot labels on the decoder's inverse pooling (0 in small: off)")
      ->check(finite_range(0, 1e6));
  t->add_option("--trajectory-weight", c->trajectory_weight,
                "Override the weight of the start-frame trajectory term (integrated heading and path; 1 in small)")
      ->check(finite_range(0, 1e6));
  t->add_flag("--no-names", c->no_names, "Train without joint-name embeddings (baseline)");
  t->add_option("--anchor-pose", c->anchor_pose,
                "The pose the skeleton anchor reads: standing (the rig's standing pose, the default) or first_frame "
                "(each clip's frame 0, as models trained before 2026-12-19)")
      ->check(CLI::IsMember({"standing", "first_frame"}));
  t->add_option("--root-augmentation", c->root_augmentation,
                "Share of training windows whose root path is changed (speed x 1/3..3, direction +-20 deg, turn "
                "+-0.03 rad per frame) while the pose stays (default 0: off; the shipped model's fine-tune used 0.5)")
      ->check(finite_range(0, 1));
  t->add_option("--lr", c->lr,
                "Override the peak learning rate (the cosine ends at a tenth of it; 1e-3 in small); 0 changes no weight and "
                "only the codebooks' running means move: re-fits the codebooks of `samor average`'s soup to its encoder")
      ->check(finite_range(0, 1));
  t->add_option("--init-from", c->init_from,
                "Fine-tune: start from this model's weights, codebooks and normalization (run directory, checkpoint or "
                "exported tokenizer; same architecture) with a fresh optimizer and this run's schedule");
  t->add_flag("--slot-prior", c->slot_prior,
              "Add the slot labels, log(label + 0.1), to the pooling and inverse-pooling attention logits");
  add_compute_options(t, c->compute);
  add_replicas_option(t, c->compute);
  add_lenient_flag(t, c->clips.lenient);

  auto* e = c->eval = app.add_subcommand("eval", "Reconstruction and round-trip errors of BVH files through a trained model");
  e->add_option("--model", c->model, kModelHelp);
  e->add_option("inputs", c->inputs, "BVH files or directories")->required();
  e->add_flag("--json", c->json, "Print JSON (files[], skipped[], mean)");
  e->add_flag("--no-overlap", c->no_overlap,
              "Cut clips into windows side by side, each step and frame from the last window holding it (the codec before "
              "2026-12-25); by default windows overlap by half, each step's code from the window it sits most centrally "
              "in and the decoded windows blended");
  add_lenient_flag(e, c->lenient);
  add_compute_options(e, c->compute);

  auto* r = c->reconstruct = app.add_subcommand("reconstruct", "Encode a BVH file and decode it on its own skeleton");
  r->add_option("--model", c->model, kModelHelp);
  r->add_option("--in", c->source, "Input BVH")->required();
  add_out_bvh_option(r, c->out_file);
  add_render_option(r, c->render);
  add_view_option(r, c->view);
  add_lenient_flag(r, c->lenient);
  add_decode_flags(r, c->decode_flags);

  auto* x = c->transfer = app.add_subcommand("transfer", "The motion of SOURCE on the skeleton of TARGET");
  x->add_option("--model", c->model, kModelHelp);
  x->add_option("--source", c->source, "BVH whose motion is transferred")->required();
  x->add_option("--target", c->target, "BVH whose skeleton receives it")->required();
  add_out_bvh_option(x, c->out_file);
  add_render_option(x, c->render);
  add_view_option(x, c->view);
  add_lenient_flag(x, c->lenient);
  add_decode_flags(x, c->decode_flags);

  auto* m = c->compose = app.add_subcommand("compose", "Part slots from clip A, the rest from clip B, decoded on a target rig");
  m->add_option("--model", c->model, kModelHelp);
  m->add_option("--a", c->a_file, "BVH giving the listed slots")->required();
  m->add_option("--b", c->b_file, "BVH giving the other slots")->required();
  m->add_option("--slots", c->slots, "Slots taken from A: root,spine,head,tail,front_left,front_right,hind_left,hind_right")
      ->capture_default_str();
  m->add_option("--target", c->target, "BVH whose skeleton receives the result (default: B's)");
  add_out_bvh_option(m, c->out_file);
  add_render_option(m, c->render);
  add_view_option(m, c->view);
  add_lenient_flag(m, c->lenient);
  add_decode_flags(m, c->decode_flags);

  auto* xp = c->export_ = app.add_subcommand("export", "Write a trained tokenizer in its shipped form (weights only, no optimizer state)");
  xp->add_option("--model", c->model, "Run directory or checkpoint")->required();
  xp->add_option("--out", c->out_file, "Output .safetensors")->required();

  auto* av = c->average = app.add_subcommand(
      "average", "Average the weights of tokenizers fine-tuned from one model (a model soup), the codebooks of one of them");
  av->add_option("--model", c->soup_models,
                 "Run directory, model folder or checkpoint; two or more (repeat --model), of one architecture, window "
                 "and normalization (fine-tunes of one model)")
      ->required();
  av->add_option("--codebooks-from", c->codebooks_from,
                 "Which --model gives the codebooks (0: the first); codebooks are not averaged")
      ->check(CLI::Range(0, 4095))
      ->capture_default_str();
  av->add_option("--out", c->out_file, "Output .safetensors (the shipped form: weights only)")->required();
  return c;
}

int run_model_command(ModelCommands& c) {
  if (*c.export_) return cmd_export(c);
  if (*c.average) return cmd_average(c);
  if (*c.train) return cmd_train(c);
  if (*c.eval) return cmd_eval(c);
  if (*c.reconstruct) return cmd_transfer(c, true);
  if (*c.transfer) return cmd_transfer(c, false);
  if (*c.compose) return cmd_compose(c);
  return -1;
}

}  // namespace samor_cli
