// SPDX-License-Identifier: MIT
// samor train-generator / generate / edit / eval-generator / train-evaluator: the MaskGIT
// generator over a trained tokenizer's codes from the command line, and the independent
// evaluator that grades what it generates. A generator directory holds
// checkpoint.safetensors (the model, its configuration, the optimizer and generator states,
// the tokenizer it was trained on), config.json, log.csv, validation.csv and loss.png.

#include "generator_commands.hpp"

#include "common.hpp"

#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>

#include <nlohmann/json.hpp>

#include <samor/samor.hpp>

namespace samor_cli {

struct GeneratorCommands {
  CLI::App *train = nullptr, *generate = nullptr, *edit = nullptr, *eval = nullptr, *export_ = nullptr, *train_evaluator = nullptr;
  std::string tokenizer_ref;  // export-generator
  std::string tokenizer, out, config = "small", text_table;
  data::ClipSource clips = [] {
    data::ClipSource s;
    s.zoo_count = 2000;
    s.validation_fraction = 0.05;
    return s;
  }();
  TrainingRun run;  // train-generator and train-evaluator
  ComputeOptions compute;
  // generate / edit / eval
  std::string generator, text, target, source, parts = "hind_left,hind_right", out_file, render, view;
  double seconds = 4, from = 0, to = -1;
  model::GenerationOptions gen;
  int eval_count = 200;
  std::uint64_t eval_seed = 99;
  bool json = false, lenient = false;
  DecodeFlags decode_flags;
  index_t max_steps = 0;  // train-generator: 0 keeps the configuration's
  // train-evaluator / eval-generator --evaluator
  std::string evaluator, evaluator_config = "small";
  data::ClipSource evaluator_clips = [] {
    data::ClipSource s;
    s.zoo_count = 4000;
    s.validation_fraction = 0.1;
    return s;
  }();
};

namespace {

// The generator a command names (or the shipped one) with its tokenizer and text table.
Generator load_generator(const GeneratorCommands& c, const std::string& who) {
  GeneratorFiles files;
  if (!c.tokenizer.empty()) files.tokenizer = c.tokenizer;
  files.text_table = c.text_table;
  return Generator::load(model_or_shipped(c.generator, "generator.safetensors", who), files);
}

// ---------------------------------------------------------------------------------------------
// samor train-generator
// ---------------------------------------------------------------------------------------------

int cmd_train(GeneratorCommands& c) {
  c.run.default_length(5);
  samor::retain_freed_memory();
  const fs::path run(c.out), ckpt = run / "checkpoint.safetensors";
  c.compute.apply_to_run("samor train-generator", c.run.resume, ckpt, "generator");
  // A data-parallel job (mpirun): every process encodes the same clips and trains its share of
  // each batch; process 0 alone writes the run directory and prints.
  Collective& world = job();
  const bool writer = world.rank() == 0;
  if (writer) {
    fs::create_directories(run);
    clean_run_directory(run, "samor train-generator");
  }
  c.run.check_checkpoint(ckpt, "samor train-generator");
  const fs::path tok_path = fs::absolute(model_or_shipped(c.tokenizer, "tokenizer.safetensors", "samor train-generator"));
  auto loaded = model::load_tokenizer(tok_path);
  auto& tok = *loaded.model;
  auto cfg = model::GeneratorConfig::named(c.config);
  cfg.adopt(tok.config());
  if (c.max_steps > 0) cfg.max_steps = c.max_steps;
  model::GeneratorData gd;
  if (!c.text_table.empty()) {
    gd.text = model::TextEmbeddingTable::load(c.text_table);
    cfg.text_dim = gd.text.width();
  }
  cfg.validate();
  const double fps = static_cast<double>(tok.config().fps);

  auto clips = training_clips_for(c.clips, c.run.seed, fps, "samor train-generator");

  model::ClipCodec<float> codec(tok, loaded.stats);
  const bool tty = isatty(fileno(stderr));
  auto encode = [&](const std::vector<data::MotionClip>& in, const char* what) {
    const auto t0 = std::chrono::steady_clock::now();
    auto out = model::encode_clips(codec, in, [&](std::size_t i, std::size_t n) {
      if (tty && (i % 20 == 0 || i == n))
        std::fprintf(stderr, "\r\033[Ksamor train-generator: encoding %s clips %s %zu/%zu", what,
                     progress_bar(static_cast<double>(i) / static_cast<double>(n)).c_str(), i, n);
    });
    if (tty) std::fprintf(stderr, "\n");
    std::fprintf(stderr, "samor train-generator: %zu %s clips encoded in %.1f s\n", out.size(), what,
                 std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    return out;
  };
  gd.train = encode(clips.train, "training");
  gd.validation = encode(clips.validation, "validation");
  clips = {};
  if (!cfg.builtin_text())
    for (const auto* set : {&gd.train, &gd.validation})
      for (const auto& cc : *set)
        if (!gd.text.contains(cc.caption))
          throw error("samor train-generator: " + c.text_table + " has no vector for the caption '" + cc.caption + "' (" + cc.source + ")");

  const long long planned = c.run.planned_steps(ckpt, "generator", "samor train-generator", 5);
  // Replica r's trainer; every replica alike (replica 0 says what it does).
  auto make_trainer = [&](int r, model::GeneratorData data) {
    auto trainer = std::make_unique<model::GeneratorTrainer>(cfg, std::move(data), c.run.seed, planned);
    c.run.plan_time(*trainer, planned);
    if (c.run.resume) {
      trainer->resume(ckpt);
      if (r == 0)
        std::fprintf(stderr, "samor train-generator: resumed %s at step %lld (%s trained)\n", ckpt.string().c_str(),
                     trainer->steps(), fmt_time(trainer->trained_seconds()).c_str());
    }
    return trainer;
  };
  const int replicas = c.compute.replicas_for("samor train-generator", world, cfg.batch);
  TrainerReplicas<model::GeneratorTrainer> trainers(replicas, world, std::move(gd), make_trainer);
  model::GeneratorTrainer& trainer = trainers.primary();
  if (c.run.resume) {
    const auto f = io::SafetensorsFile::open(ckpt);
    const auto written_by = f.metadata().find("generator.processes");
    note_other_job_size("samor train-generator", written_by == f.metadata().end() ? std::string() : written_by->second,
                        trainer.job(), cfg.batch, "clips");
  }
  if (writer) io::write_file_atomically(run / "config.json", nlohmann::json::parse(model::to_json(cfg)).dump(2) + "\n");
  std::fprintf(stderr, "samor train-generator: config %s, %lld parameters, %zu training clips, %zu validation clips\n",
               cfg.name.c_str(), static_cast<long long>(nn::parameter_count<float>(trainer.model())),
               trainer.data().train.size(), trainer.data().validation.size());
  describe_job("samor train-generator", trainer.job(), cfg.batch, "clips", replicas > 1);
  std::map<std::string, std::string> meta{{"generator.tokenizer", tok_path.string()},
                                          {"generator.tokenizer_id", model::tokenizer_identity(tok_path)}};
  if (!c.text_table.empty()) meta["generator.text_table"] = fs::absolute(c.text_table).string();

  CsvLog log{run / "log.csv", {}, "step,lr,total,base,residual,contrastive,base_accuracy,residual_accuracy,grad_norm,seconds,reduce_seconds"};
  CsvLog vlog{run / "validation.csv", {}, "step,clips,total,base,residual,base_accuracy,residual_accuracy"};
  if (c.run.resume) {
    log.load(trainer.steps());
    vlog.load(trainer.steps());
  }
  const long long first = trainer.steps();
  const TrainLoop loop = c.run.loop("samor train-generator");
  auto train_with = [&](auto& driver) {
    return run_train_loop(
      loop, world, driver, log, vlog,
      [&](const model::GeneratorStepLog& s) {
        return std::to_string(s.step) + "," + fmt(s.lr, 8) + "," + fmt(s.total, 6) + "," + fmt(s.base, 6) + "," +
               fmt(s.residual, 6) + "," + fmt(s.contrastive, 6) + "," + fmt(s.base_accuracy, 4) + "," +
               fmt(s.residual_accuracy, 4) + "," + fmt(s.grad_norm, 4) + "," + fmt(s.seconds, 4) + "," + fmt(s.reduce_seconds, 5);
      },
      [&](const model::GeneratorStepLog& s) {
        return "loss " + fmt(s.total) + " base " + fmt(s.base) + " (acc " + fmt(s.base_accuracy, 3) + ") residual " +
               fmt(s.residual) + " (acc " + fmt(s.residual_accuracy, 3) + ") nce " + fmt(s.contrastive, 3);
      },
      [&] {
        const auto v = driver.validate();
        vlog.rows.push_back(std::to_string(v.step) + "," + std::to_string(v.clips) + "," + fmt(v.total, 6) + "," + fmt(v.base, 6) +
                            "," + fmt(v.residual, 6) + "," + fmt(v.base_accuracy, 6) + "," + fmt(v.residual_accuracy, 6));
        std::fprintf(stderr, "%svalidation at step %lld: base CE %.4f (accuracy %.3f), residual CE %.4f (accuracy %.3f) over %lld clips\n",
                     tty ? "\r\033[K" : "", v.step, v.base, v.base_accuracy, v.residual, v.residual_accuracy,
                     static_cast<long long>(v.clips));
      },
      [&] {
        log.save();
        vlog.save();
        trainer.save(ckpt, meta);
        write_loss_plot(run / "loss.png", log, vlog, 3, 3, "train base cross-entropy", "validation base cross-entropy");
      });
  };
  const double took = trainers.train(train_with);
  if (!writer) return 0;
  std::printf("trained %lld steps in %s; generator: %s; logs: %s, %s, %s\n", trainer.steps() - first, fmt_time(took).c_str(),
              ckpt.string().c_str(), (run / "log.csv").string().c_str(), (run / "validation.csv").string().c_str(),
              (run / "loss.png").string().c_str());
  return 0;
}

// ---------------------------------------------------------------------------------------------
// samor export-generator
// ---------------------------------------------------------------------------------------------

// A generator's training checkpoint in its shipped form (parameters only), recording its
// tokenizer as --tokenizer-ref (relative paths are relative to the output's folder).
int cmd_export(GeneratorCommands& c) {
  const fs::path from = model_file_of(c.generator, "generator.safetensors");
  auto lg = model::load_generator(from);
  std::map<std::string, std::string> meta;
  for (const auto& [k, v] : lg.metadata)
    if (k.rfind("generator.", 0) == 0 && k != "generator.config") meta[k] = v;
  if (!c.tokenizer_ref.empty()) {
    const fs::path ref(c.tokenizer_ref);
    const fs::path resolved = ref.is_relative() ? fs::path(c.out_file).parent_path() / ref : ref;
    std::error_code ec;
    if (!fs::is_regular_file(resolved, ec))
      throw error("samor export-generator: --tokenizer-ref " + c.tokenizer_ref + " does not name a file (" + resolved.string() + ")");
    meta["generator.tokenizer"] = c.tokenizer_ref;
  }
  meta["generator.exported_from"] = from.string();
  const auto step_it = lg.metadata.find("samor.step");
  const long long step = step_it == lg.metadata.end() ? 0 : std::atoll(step_it->second.c_str());
  model::save_generator(c.out_file, *lg.model, step, meta);
  std::printf("wrote %s (%lld parameters, step %lld, tokenizer %s)\n", c.out_file.c_str(),
              static_cast<long long>(nn::parameter_count<float>(*lg.model)), step, meta["generator.tokenizer"].c_str());
  return 0;
}

// ---------------------------------------------------------------------------------------------
// samor generate / edit
// ---------------------------------------------------------------------------------------------

int cmd_generate(GeneratorCommands& c, bool edit) {
  const std::string who = edit ? "samor edit" : "samor generate";
  check_outputs(who, {c.out_file, c.render, c.view}, {c.source, c.target});
  c.compute.apply(who);
  c.gen.validate();
  auto gen = load_generator(c, who);
  auto& tok = gen.tokenizer();
  const auto t0 = std::chrono::steady_clock::now();
  if (!edit) {
    const Rig target = read_rig(c.target, read_options(c.lenient));
    const auto tokens = gen.generate(c.text, target, c.seconds, c.gen);
    const double gen_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const DecodeOptions decode = c.decode_flags.options();
    const Clip motion = tok.decode(tokens, target, decode);
    std::printf("generated \"%s\" on %s: %lld steps x %lld parts x %lld layers in %.2f s (decoded in %.2f s)\n", c.text.c_str(),
                c.target.c_str(), static_cast<long long>(tokens.steps()), static_cast<long long>(tokens.tokens()),
                static_cast<long long>(tokens.layers()), gen_s,
                std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() - gen_s);
    write_clip(c.out_file, motion, c.render, c.view, {{"target: " + fs::path(c.target).filename().string(), &target.clip()}});
    print_floor_and_limbs("result", motion, target, tok.fps());
    return 0;
  }
  std::set<index_t> slots;
  std::stringstream ss(c.parts);
  std::string name;
  while (std::getline(ss, name, ',')) {
    const auto slot = static_cast<index_t>(part_slot_from_name(name));  // throws for an unknown name
    if (slot >= gen.config().parts)
      throw error("samor edit: slot " + name + " is not among the generator's " + std::to_string(gen.config().parts) + " parts");
    slots.insert(slot);
  }
  if (slots.empty()) throw error("samor edit: --parts names no part slot");
  const Clip source = read_clip(c.source, read_options(c.lenient));
  const Rig target = c.target.empty() ? Rig(source) : read_rig(c.target, read_options(c.lenient));
  const auto before = tok.encode(source);  // (S, K, Q)
  const auto r = gen.edit(before, target, c.text, slots, c.from, c.to, c.gen);
  index_t regenerated = 0, kept_same = 0, kept = 0;
  for (index_t t = 0; t < before.steps(); ++t)
    for (index_t k = 0; k < before.tokens(); ++k) {
      if (r.mask(t, k)) {
        ++regenerated;
        continue;
      }
      ++kept;
      bool same = true;
      for (index_t q = 0; q < before.layers(); ++q) same = same && r.tokens.codes(t, k, q) == before.codes(t, k, q);
      kept_same += same;
    }
  std::printf("edited %s: %lld of %lld tokens regenerated (slots %s, steps %lld..%lld); %lld of %lld others identical\n",
              c.source.c_str(), static_cast<long long>(regenerated), static_cast<long long>(before.codes.extents()[0] * before.tokens()),
              c.parts.c_str(), static_cast<long long>(r.first_step), static_cast<long long>(r.end_step - 1),
              static_cast<long long>(kept_same), static_cast<long long>(kept));
  const DecodeOptions decode = c.decode_flags.options();
  const Clip result = tok.decode(r.tokens, target, decode);
  write_clip(c.out_file, result, c.render, c.view, {{"source: " + fs::path(c.source).filename().string(), &source}});
  print_floor_and_limbs("result", result, target, tok.fps());
  return 0;
}

// ---------------------------------------------------------------------------------------------
// samor train-evaluator
// ---------------------------------------------------------------------------------------------

// The independent evaluator: motion and text encoders trained contrastively on captioned clips,
// apart from any generator. EVAL_DIR holds checkpoint.safetensors (resumable), evaluator.safetensors
// (its shipped form, what eval-generator --evaluator reads), config.json, log.csv,
// validation.csv and accuracy.png.
int cmd_train_evaluator(GeneratorCommands& c) {
  c.run.default_length(5, 4000);
  const std::string who = "samor train-evaluator";
  const fs::path run(c.out), ckpt = run / "checkpoint.safetensors", shipped = run / "evaluator.safetensors";
  c.compute.apply_to_run(who, c.run.resume, ckpt, "evaluator");
  fs::create_directories(run);
  clean_run_directory(run, who);
  c.run.check_checkpoint(ckpt, who);
  const auto cfg = eval::EvaluatorConfig::named(c.evaluator_config);
  auto clips = training_clips_for(c.evaluator_clips, c.run.seed, cfg.fps, who);
  auto data = model::evaluator_data(clips.train, clips.validation, cfg.window);
  const std::size_t dropped = clips.train.size() + clips.validation.size() - data.train.size() - data.validation.size();
  if (dropped > 0)
    std::fprintf(stderr, "%s: %zu clips left out (no caption, or training clips shorter than the %lld-frame window)\n", who.c_str(),
                 dropped, static_cast<long long>(cfg.window));
  clips = {};
  const long long planned = c.run.planned_steps(ckpt, "evaluator", who, 5);
  auto trainer = std::make_unique<model::EvaluatorTrainer>(cfg, std::move(data), c.run.seed, planned);
  c.run.plan_time(*trainer, planned);
  if (c.run.resume) {
    trainer->resume(ckpt);
    std::fprintf(stderr, "%s: resumed %s at step %lld (%s trained)\n", who.c_str(), ckpt.string().c_str(), trainer->steps(),
                 fmt_time(trainer->trained_seconds()).c_str());
  }
  io::write_file_atomically(run / "config.json", nlohmann::json::parse(eval::to_json(cfg)).dump(2) + "\n");
  std::fprintf(stderr, "%s: config %s, %lld parameters, %zu training clips, %zu validation clips (characters never trained on)\n",
               who.c_str(), cfg.name.c_str(), static_cast<long long>(nn::parameter_count<float>(trainer->model())),
               trainer->data().train.size(), trainer->data().validation.size());
  CsvLog log{run / "log.csv", {}, "step,lr,total,accuracy,grad_norm,seconds"};
  CsvLog vlog{run / "validation.csv", {}, "step,clips,top1,top3,chance_top1"};
  if (c.run.resume) {
    log.load(trainer->steps());
    vlog.load(trainer->steps());
  }
  const bool tty = isatty(fileno(stderr));
  const long long first = trainer->steps();
  const TrainLoop loop = c.run.loop(who);
  const double took = run_train_loop(
      loop, job(), *trainer, log, vlog,
      [&](const model::EvaluatorStepLog& s) {
        return std::to_string(s.step) + "," + fmt(s.lr, 8) + "," + fmt(s.total, 6) + "," + fmt(s.accuracy, 4) + "," +
               fmt(s.grad_norm, 4) + "," + fmt(s.seconds, 4);
      },
      [&](const model::EvaluatorStepLog& s) { return "InfoNCE " + fmt(s.total) + " batch accuracy " + fmt(s.accuracy, 3); },
      [&] {
        const auto v = trainer->validate();
        vlog.rows.push_back(std::to_string(v.step) + "," + std::to_string(v.clips) + "," + fmt(v.top1, 6) + "," + fmt(v.top3, 6) +
                            "," + fmt(v.chance_top1, 6));
        std::fprintf(stderr, "%svalidation at step %lld: R-precision top-1 %.3f, top-3 %.3f over %lld clips (chance %.3f)\n",
                     tty ? "\r\033[K" : "", v.step, v.top1, v.top3, static_cast<long long>(v.clips), v.chance_top1);
      },
      [&] {
        log.save();
        vlog.save();
        trainer->save(ckpt);
        eval::save_evaluator(shipped, trainer->model(), trainer->steps());
        write_loss_plot(run / "accuracy.png", log, vlog, 3, 2, "train in-batch accuracy", "validation R-precision top-1");
      });
  std::printf("trained %lld steps in %s; evaluator: %s (checkpoint %s); logs: %s, %s\n", trainer->steps() - first,
              fmt_time(took).c_str(), shipped.string().c_str(), ckpt.string().c_str(), (run / "log.csv").string().c_str(),
              (run / "validation.csv").string().c_str());
  return 0;
}

// ---------------------------------------------------------------------------------------------
// samor eval-generator
// ---------------------------------------------------------------------------------------------

Tensor<double, dynamic_shape<2>> rows_as_double(const std::vector<Tensor<float, dynamic_shape<2>>>& rows) {
  const index_t E = rows.front().extents()[1];
  Tensor<double, dynamic_shape<2>> out({static_cast<index_t>(rows.size()), E});
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (index_t e = 0; e < E; ++e) out(static_cast<index_t>(i), e) = rows[i](0, e);
  return out;
}

// Codes (S, K, Q) with every residual layer dropped (-1: decoding stops after layer 0).
Tensor<index_t, dynamic_shape<3>> base_layer_only(Tensor<index_t, dynamic_shape<3>> codes) {
  const auto e = codes.extents();
  for (index_t n = 0; n < e[0] * e[1]; ++n)
    for (index_t q = 1; q < e[2]; ++q) codes.data()[n * e[2] + q] = -1;
  return codes;
}

// The evaluator eval-generator grades with: the one named (its folder's evaluator.safetensors, or
// a file), else the shipped one where it exists, else none (said).
std::unique_ptr<eval::MotionTextEvaluator<float>> load_evaluator_for(const GeneratorCommands& c, fs::path& file) {
  const std::string who = "samor eval-generator";
  std::error_code ec;
  if (!c.evaluator.empty()) {
    file = fs::is_directory(c.evaluator, ec) ? fs::path(c.evaluator) / "evaluator.safetensors" : fs::path(c.evaluator);
    if (!fs::is_regular_file(file, ec)) throw error(who + ": --evaluator " + c.evaluator + ": no evaluator at " + file.string());
  } else {
    const auto dir = shipped_model_dir();
    if (dir.empty() || !fs::is_regular_file(dir / "evaluator.safetensors", ec)) {
      std::fprintf(stderr, "%s: no independent evaluator (none shipped at '%s'; train one with samor train-evaluator and pass "
                           "--evaluator): only the generator's own retrieval space is reported\n",
                   who.c_str(), (dir / "evaluator.safetensors").string().c_str());
      return nullptr;
    }
    file = dir / "evaluator.safetensors";
    std::fprintf(stderr, "%s: using the shipped evaluator %s\n", who.c_str(), file.string().c_str());
  }
  return std::move(eval::load_evaluator(file).model);
}

int cmd_eval(GeneratorCommands& c) {
  c.compute.apply("samor eval-generator");
  auto generator = load_generator(c, "samor eval-generator");
  fs::path evaluator_file;
  auto evaluator = load_evaluator_for(c, evaluator_file);
  if (evaluator && std::abs(evaluator->config().fps - generator.tokenizer().fps()) > 1e-9)
    throw error("samor eval-generator: the evaluator reads clips at " + fmt(evaluator->config().fps) + " fps, the generator's tokenizer at " +
                fmt(generator.tokenizer().fps()));
  // What the evaluator reads of each clip (descriptors (frames, 123)): as captured, through its
  // tokens and back (the tokenizer's share of the loss), and generated from its caption.
  std::vector<Tensor<float, dynamic_shape<2>>> d_real, d_recon, d_gen;
  // The same two decoded from their base layer alone (residual codes dropped): what layers 1..Q-1
  // add to, or take from, what the evaluator reads.
  std::vector<Tensor<float, dynamic_shape<2>>> d_recon_base, d_gen_base;
  std::vector<std::string> captions;
  const fs::path gen_file = generator.file();
  auto& g = generator.model();
  const double fps = generator.tokenizer().fps();
  auto& codec = generator.tokenizer().codec();
  const auto opts = c.gen;
  opts.validate();
  std::vector<data::MotionClip> clips;
  std::string data_name;
  if (c.source.empty()) {
    clips = data::zoo_clips(c.eval_count, c.eval_seed, fps);
    data_name = "zoo seed " + std::to_string(c.eval_seed) + ", " + std::to_string(c.eval_count) + " clips";
  } else {
    for (const auto& f : expand_inputs({c.source})) clips.push_back(read_clip(f, read_options(c.lenient)).at(fps));
    data_name = c.source;
  }
  if (clips.size() < 4) throw error("samor eval-generator: needs at least 4 clips, got " + std::to_string(clips.size()));
  std::map<std::string, index_t> caption_ids;
  std::vector<index_t> group;
  std::vector<Tensor<float, dynamic_shape<2>>> zt, zr, zg;
  const bool tty = isatty(fileno(stderr));
  const auto t0 = std::chrono::steady_clock::now();
  double gen_seconds = 0;
  index_t tokens = 0;
  for (std::size_t i = 0; i < clips.size(); ++i) {
    const auto& clip = clips[i];
    auto real = codec.encode_sequence(clip);
    const index_t S = std::min(real.extents()[0], g.config().max_steps);
    real = slice(real, 0, 0, S).eval();
    const auto cond = generator.condition(clip.caption, clip);
    auto o = opts;
    o.seed = c.gen.seed * 1000003 + i;
    const auto tg = std::chrono::steady_clock::now();
    const auto gen = model::generate_codes(g, cond, S, o);
    gen_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - tg).count();
    tokens += gen.size();
    NoGrad ng;
    Tape<float> tape;
    auto base_of = [&](const Tensor<index_t, dynamic_shape<3>>& x) {
      Tensor<index_t, dynamic_shape<2>> b({1, S * g.config().parts});
      for (index_t n = 0; n < S * g.config().parts; ++n) b(0, n) = x(n / g.config().parts, n % g.config().parts, 0);
      return b;
    };
    zr.push_back(g.motion_embedding(tape, base_of(real), {S}, S).value().eval());
    zg.push_back(g.motion_embedding(tape, base_of(gen), {S}, S).value().eval());
    zt.push_back(g.text_embedding(tape, tape.constant(cond.text)).value().eval());
    if (evaluator) {
      // The same span of each: the generated clip's S token steps (the real clip cropped to them).
      const index_t frames = std::min(clip.frames(), S * generator.tokenizer().downsample());
      auto described = [&](const Tensor<float, dynamic_shape<3>>& f) {
        return eval::motion_descriptor(slice(f, 0, 0, std::min(frames, f.extents()[0])).eval(), clip.slots.labels, clip.rest);
      };
      d_real.push_back(described(clip.features));
      d_recon.push_back(described(codec.decode_sequence(real, clip)));
      d_gen.push_back(described(codec.decode_sequence(gen, clip)));
      d_recon_base.push_back(described(codec.decode_sequence(base_layer_only(real), clip)));
      d_gen_base.push_back(described(codec.decode_sequence(base_layer_only(gen), clip)));
      captions.push_back(clip.caption);
    }
    group.push_back(caption_ids.emplace(clip.caption, static_cast<index_t>(caption_ids.size())).first->second);
    if (tty) std::fprintf(stderr, "\r\033[Ksamor eval-generator: %s %zu/%zu", progress_bar(static_cast<double>(i + 1) / static_cast<double>(clips.size())).c_str(), i + 1, clips.size());
  }
  if (tty) std::fprintf(stderr, "\n");
  const auto T = rows_as_double(zt), R = rows_as_double(zr), G = rows_as_double(zg);
  Rng rng(c.gen.seed);
  const index_t pool = std::min<index_t>(32, static_cast<index_t>(clips.size()));
  const auto rp_real = eval::r_precision(R, T, pool, rng, group);
  const auto rp_gen = eval::r_precision(G, T, pool, rng, group);
  const index_t pairs = 300;
  const double div_real = eval::diversity(R, pairs, rng), div_gen = eval::diversity(G, pairs, rng);
  const double fid = eval::frechet_distance(G, R);
  // The floor the Frechet distance reaches between two halves of the real set.
  const index_t half = R.extents()[0] / 2;
  const Tensor<double, dynamic_shape<2>> r1 = slice(R, 0, 0, half).eval(), r2 = slice(R, 0, half, 2 * half).eval();
  const double fid_real = eval::frechet_distance(r1, r2);
  nlohmann::ordered_json out;
  out["generator"] = gen_file.string();
  out["data"] = data_name;
  out["clips"] = clips.size();
  out["options"] = {{"iterations", opts.iterations}, {"temperature", opts.temperature},
                    {"residual_temperature", opts.residual_temperature}, {"top_k", opts.top_k},
                    {"cfg_scale", opts.cfg_scale}, {"residual_cfg_scale", opts.residual_cfg_scale}};
  out["r_precision"] = {{"pool", pool}, {"generated_top1", rp_gen.top1}, {"generated_top3", rp_gen.top3},
                        {"real_top1", rp_real.top1}, {"real_top3", rp_real.top3}, {"chance_top1", 1.0 / static_cast<double>(pool)}};
  out["diversity"] = {{"generated", div_gen}, {"real", div_real}};
  out["frechet"] = {{"generated_vs_real", fid}, {"real_half_vs_half", fid_real}};
  // The independent evaluator's figures (same pool, groups and distractor seed for every set).
  struct Graded {
    eval::RetrievalScore real, recon, gen, recon_base, gen_base;
    double div_real = 0, div_recon = 0, div_gen = 0, fid_recon = 0, fid_gen = 0, fid_floor = 0, fid_recon_base = 0, fid_gen_base = 0;
    nlohmann::ordered_json by_family, by_motion;  // top-1 of each set per zoo family / motion
  } ev;
  if (evaluator) {
    const auto M = evaluator->embed_motions(d_real), C = evaluator->embed_motions(d_recon), Gm = evaluator->embed_motions(d_gen);
    const auto Tx = evaluator->embed_texts(captions);
    auto graded = [&](const Tensor<double, dynamic_shape<2>>& m) {
      Rng r(c.gen.seed + 17);
      return eval::r_precision(m, Tx, pool, r, group);
    };
    ev.real = graded(M);
    ev.recon = graded(C);
    ev.gen = graded(Gm);
    const auto Cb = evaluator->embed_motions(d_recon_base), Gb = evaluator->embed_motions(d_gen_base);
    ev.recon_base = graded(Cb);
    ev.gen_base = graded(Gb);
    ev.fid_recon_base = eval::frechet_distance(Cb, M);
    ev.fid_gen_base = eval::frechet_distance(Gb, M);
    Rng dr(c.gen.seed + 29);
    ev.div_real = eval::diversity(M, pairs, dr);
    ev.div_recon = eval::diversity(C, pairs, dr);
    ev.div_gen = eval::diversity(Gm, pairs, dr);
    ev.fid_recon = eval::frechet_distance(C, M);
    ev.fid_gen = eval::frechet_distance(Gm, M);
    const Tensor<double, dynamic_shape<2>> m1 = slice(M, 0, 0, half).eval(), m2 = slice(M, 0, half, 2 * half).eval();
    ev.fid_floor = eval::frechet_distance(m1, m2);
    // Top-1 per zoo family and per zoo motion (where the generator falls short); other clips
    // (--bvh) have neither.
    auto by_group = [&](auto key_of) {
      std::map<std::string, std::array<double, 4>> acc;  // clips, real, reconstructed, generated hits
      for (std::size_t i = 0; i < clips.size(); ++i) {
        const std::string key = key_of(clips[i]);
        if (key.empty() || ev.real.closer[i] < 0) continue;
        auto& a = acc[key];
        a[0] += 1;
        a[1] += ev.real.closer[i] == 0;
        a[2] += ev.recon.closer[i] == 0;
        a[3] += ev.gen.closer[i] == 0;
      }
      nlohmann::ordered_json j = nlohmann::ordered_json::object();
      for (const auto& [key, a] : acc)
        j[key] = {{"clips", a[0]}, {"real_top1", a[1] / a[0]}, {"reconstructed_top1", a[2] / a[0]}, {"generated_top1", a[3] / a[0]}};
      return j;
    };
    const auto family_of = [](const data::MotionClip& m) { return data::zoo_family(m); };
    const auto motion_of = [](const data::MotionClip& m) {
      return data::zoo_family(m).empty() ? std::string() : m.source.substr(m.source.rfind('/') + 1);
    };
    ev.by_family = by_group(family_of);
    ev.by_motion = by_group(motion_of);
    out["evaluator"] = {{"file", evaluator_file.string()},
                        {"r_precision", {{"pool", pool}, {"generated_top1", ev.gen.top1}, {"generated_top3", ev.gen.top3},
                                         {"reconstructed_top1", ev.recon.top1}, {"reconstructed_top3", ev.recon.top3},
                                         {"real_top1", ev.real.top1}, {"real_top3", ev.real.top3}}},
                        {"diversity", {{"generated", ev.div_gen}, {"reconstructed", ev.div_recon}, {"real", ev.div_real}}},
                        {"frechet", {{"generated_vs_real", ev.fid_gen}, {"reconstructed_vs_real", ev.fid_recon},
                                     {"real_half_vs_half", ev.fid_floor}}},
                        {"base_layer_only", {{"generated_top1", ev.gen_base.top1}, {"generated_top3", ev.gen_base.top3},
                                             {"reconstructed_top1", ev.recon_base.top1}, {"reconstructed_top3", ev.recon_base.top3},
                                             {"frechet_generated_vs_real", ev.fid_gen_base},
                                             {"frechet_reconstructed_vs_real", ev.fid_recon_base}}},
                        {"by_family", ev.by_family},
                        {"by_motion", ev.by_motion}};
  }
  out["timing"] = {{"seconds", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count()},
                   {"generation_seconds", gen_seconds}, {"tokens_per_second", static_cast<double>(tokens) / std::max(gen_seconds, 1e-9)}};
  if (c.json) {
    std::printf("%s\n", json_text(out).c_str());
  } else {
    std::printf("%zu clips (%s)\n", clips.size(), data_name.c_str());
    if (evaluator) {
      std::printf("independent evaluator (%s), on decoded motion:\n", evaluator_file.string().c_str());
      std::printf("  R-precision (pool %lld): generated top-1 %.3f top-3 %.3f; reconstructed top-1 %.3f top-3 %.3f; real clips top-1 %.3f "
                  "top-3 %.3f; chance %.3f\n",
                  static_cast<long long>(pool), ev.gen.top1, ev.gen.top3, ev.recon.top1, ev.recon.top3, ev.real.top1, ev.real.top3,
                  1.0 / static_cast<double>(pool));
      std::printf("  diversity: generated %.3f, reconstructed %.3f, real %.3f\n", ev.div_gen, ev.div_recon, ev.div_real);
      std::printf("  Frechet distance to the real clips: generated %.4f, reconstructed %.4f (real half vs half %.4f)\n", ev.fid_gen,
                  ev.fid_recon, ev.fid_floor);
      std::printf("  base layer alone (residual codes dropped): generated top-1 %.3f top-3 %.3f, Frechet %.4f; reconstructed top-1 "
                  "%.3f top-3 %.3f, Frechet %.4f\n",
                  ev.gen_base.top1, ev.gen_base.top3, ev.fid_gen_base, ev.recon_base.top1, ev.recon_base.top3, ev.fid_recon_base);
      for (const auto* group : {&ev.by_family, &ev.by_motion}) {
        if (group->empty()) continue;
        std::printf("  top-1 by %s (generated / reconstructed / real, clips):", group == &ev.by_family ? "family" : "motion");
        for (const auto& [key, v] : group->items())
          std::printf(" %s %.2f/%.2f/%.2f (%d)", key.c_str(), v["generated_top1"].get<double>(), v["reconstructed_top1"].get<double>(),
                      v["real_top1"].get<double>(), static_cast<int>(v["clips"].get<double>()));
        std::printf("\n");
      }
    }
    std::printf("%sR-precision (pool %lld): generated top-1 %.3f top-3 %.3f; real clips top-1 %.3f top-3 %.3f; chance %.3f\n",
                evaluator ? "generator's own retrieval space, on base-layer codes:\n  " : "", static_cast<long long>(pool), rp_gen.top1,
                rp_gen.top3, rp_real.top1, rp_real.top3, 1.0 / static_cast<double>(pool));
    std::printf("%sdiversity: generated %.3f, real %.3f\n", evaluator ? "  " : "", div_gen, div_real);
    std::printf("%sFrechet distance: generated vs real %.4f (real half vs half %.4f)\n", evaluator ? "  " : "", fid, fid_real);
    std::printf("generation: %.1f tokens/s\n", static_cast<double>(tokens) / std::max(gen_seconds, 1e-9));
  }
  return 0;
}

void add_sampling_options(CLI::App* a, GeneratorCommands& c) {
  a->add_option("--iterations", c.gen.iterations, "Decoding iterations of the base layer")->capture_default_str()
      ->check(CLI::Range(1, 10000));
  a->add_option("--temperature", c.gen.temperature, "Sampling temperature of the base layer (0: most likely code)")->capture_default_str()
      ->check(finite_range(0, 100));
  a->add_option("--residual-temperature", c.gen.residual_temperature, "Sampling temperature of the residual layers (0: most likely code)")
      ->capture_default_str()->check(finite_range(0, 100));
  a->add_option("--top-k", c.gen.top_k, "Sample among the k most likely codes (0: all)")->capture_default_str()
      ->check(CLI::Range(0, 1000000));
  a->add_option("--cfg", c.gen.cfg_scale, "Classifier-free guidance scale, base layer (1: none)")->capture_default_str()
      ->check(finite_range(0, 100));
  a->add_option("--residual-cfg", c.gen.residual_cfg_scale, "Guidance scale of the residual layers")->capture_default_str()
      ->check(finite_range(0, 100));
  a->add_option("--seed", c.gen.seed, "Sampling seed")->capture_default_str();
  a->add_option("--tokenizer", c.tokenizer, "Tokenizer run directory (default: the one the generator was trained on)");
  a->add_option("--text-embeddings", c.text_table, "Precomputed text table (default: the one the generator was trained with)");
  add_compute_options(a, c.compute);
  add_lenient_flag(a, c.lenient);
}

}  // namespace

std::shared_ptr<GeneratorCommands> add_generator_commands(CLI::App& app) {
  auto c = std::make_shared<GeneratorCommands>();
  auto* t = c->train = app.add_subcommand("train-generator", "Train the MaskGIT generator on a tokenizer's codes (zoo captions by default)");
  t->add_option("--tokenizer", c->tokenizer, "Tokenizer run directory, model folder or checkpoint (default: the shipped one)");
  t->add_option("--out", c->out, "Generator directory (checkpoint, config.json, log.csv, validation.csv, loss.png)")->required();
  t->add_option("--config", c->config, "tiny or small")->capture_default_str();
  t->add_option("--max-steps", c->max_steps,
                "Longest token sequence trained on (default: the configuration's, 24 for small: 4.8 s of a tokenizer with a "
                "token step every 4 frames, 2.4 s of one with a step every 2; recorded, so a resume must give the same)")
      ->check(CLI::Range(1, 4096));
  add_clip_source_options(t, c->clips, "Directory of BVH files to train on as well (captions from folder and file names; repeatable)");
  add_training_run_options(t, c->run, {"GEN_DIR", "default 5 when --steps is not given", "data, initialization and noise"});
  t->add_option("--text-embeddings", c->text_table,
                "Precomputed sentence vectors (safetensors: 'embeddings' (N, E), metadata 'captions') instead of the built-in encoder");
  add_compute_options(t, c->compute);
  add_replicas_option(t, c->compute);
  add_lenient_flag(t, c->clips.lenient);

  auto* g = c->generate = app.add_subcommand("generate", "Text to motion on any rig: a clip of TARGET's skeleton doing TEXT");
  g->add_option("--generator", c->generator, "Generator directory, model folder or checkpoint (default: the shipped one)");
  g->add_option("--text", c->text, "What the character does")->required();
  g->add_option("--target", c->target, "BVH whose skeleton performs it")->required();
  g->add_option("--seconds", c->seconds, "Length of the clip")->capture_default_str()->check(finite_range(0.05, 3600));
  add_out_bvh_option(g, c->out_file);
  add_render_option(g, c->render);
  add_view_option(g, c->view);
  add_decode_flags(g, c->decode_flags);
  add_sampling_options(g, *c);

  auto* e = c->edit = app.add_subcommand("edit", "Regenerate some part slots of a clip from a prompt; every other slot's tokens stay");
  e->add_option("--generator", c->generator, "Generator directory, model folder or checkpoint (default: the shipped one)");
  e->add_option("--source", c->source, "BVH to edit")->required();
  e->add_option("--parts", c->parts, "Slots to regenerate: root,spine,head,tail,front_left,front_right,hind_left,hind_right")
      ->capture_default_str();
  e->add_option("--text", c->text, "What the regenerated parts do")->required();
  e->add_option("--from", c->from, "Start of the edited time range (seconds)")->capture_default_str()->check(finite_range(0, 1e7));
  e->add_option("--to", c->to, "End of the edited time range (seconds; default: the end)")->check(finite_range(0, 1e7));
  e->add_option("--target", c->target, "BVH whose skeleton receives the result (default: the source's)");
  add_out_bvh_option(e, c->out_file);
  add_render_option(e, c->render);
  add_view_option(e, c->view);
  add_decode_flags(e, c->decode_flags);
  add_sampling_options(e, *c);

  auto* v = c->eval = app.add_subcommand("eval-generator",
                                          "Retrieval (R-precision), diversity and Frechet distance of generated motion against real clips");
  v->add_option("--generator", c->generator, "Generator directory, model folder or checkpoint (default: the shipped one)");
  v->add_option("--count", c->eval_count, "Held-out zoo clips (new characters) to caption and regenerate")->capture_default_str()
      ->check(CLI::Range(4, 100000));
  v->add_option("--zoo-seed", c->eval_seed, "Seed of the held-out zoo clips")->capture_default_str();
  v->add_option("--bvh", c->source, "Evaluate on these BVH files (a file or a directory) instead of zoo clips");
  v->add_option("--evaluator", c->evaluator,
                "Independent evaluator (a train-evaluator directory or its evaluator.safetensors; default: the shipped one)");
  v->add_flag("--json", c->json, "Print JSON");
  add_sampling_options(v, *c);

  auto* te = c->train_evaluator = app.add_subcommand(
      "train-evaluator", "Train the independent evaluator of generated motion (motion and text encoders, contrastive, on captioned clips)");
  te->add_option("--out", c->out, "Evaluator directory (checkpoint, evaluator.safetensors, config.json, log.csv, validation.csv, accuracy.png)")
      ->required();
  te->add_option("--config", c->evaluator_config, "tiny or small")->capture_default_str();
  add_clip_source_options(te, c->evaluator_clips, "Directory of BVH files to train on as well (captions from folder and file names; repeatable)");
  add_training_run_options(te, c->run, {"EVAL_DIR", "default 4000 steps when neither this nor --steps is given", "data and initialization"});
  add_compute_options(te, c->compute);
  add_lenient_flag(te, c->evaluator_clips.lenient);

  auto* x = c->export_ = app.add_subcommand("export-generator", "Write a trained generator in its shipped form (weights only)");
  x->add_option("--generator", c->generator, "Generator directory or checkpoint")->required();
  x->add_option("--out", c->out_file, "Output .safetensors")->required();
  x->add_option("--tokenizer-ref", c->tokenizer_ref,
                "Tokenizer to record, relative to the output's folder (e.g. tokenizer.safetensors); default: the recorded one");
  return c;
}

int run_generator_command(GeneratorCommands& c) {
  if (*c.export_) return cmd_export(c);
  if (*c.train) return cmd_train(c);
  if (*c.generate) return cmd_generate(c, false);
  if (*c.edit) return cmd_generate(c, true);
  if (*c.eval) return cmd_eval(c);
  if (*c.train_evaluator) return cmd_train_evaluator(c);
  return -1;
}

}  // namespace samor_cli
