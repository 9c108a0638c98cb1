// SPDX-License-Identifier: MIT
#pragma once
// Training the part tokenizer: window sampling, forward, backward, clipping, Adam with a
// warmup then cosine schedule over the run's plan (steps, or a wall-time budget on the
// caller's clock: plan_time / set_trained_seconds), validation on whole characters never
// seen in training, and checkpoints that resume exactly (parameters, Adam moments, the
// quantizer's EMA buffers, every random generator, the step).
//
// Data-parallel (distribute(job) with a Collective of N processes, each holding the same
// data and replica): every process draws the same batch and works on its share (batch / N
// windows, in rank order); the loss terms are shares of the whole batch's means, gradients
// are summed over the job in buckets, the quantizer's statistics are the job's, so the
// replicas stay identical and N processes train as one process with the whole batch (up to
// the order of float sums). Validation is split over the job the same way.
//
//   samor::model::TokenizerTrainer trainer(cfg, std::move(data), seed, total_steps);
//   while (trainer.steps() < total_steps) auto log = trainer.step();
//   trainer.save("run/checkpoint.safetensors");

#include <chrono>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/collective.hpp>
#include <samor/data/batch.hpp>
#include <samor/data/clip.hpp>
#include <samor/data/root_augmentation.hpp>
#include <samor/data/stats.hpp>
#include <samor/data/windows.hpp>
#include <samor/eval/metrics.hpp>
#include <samor/io/checkpoint.hpp>
#include <samor/tokenizer/clip_codec.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/tokenizer/part_tokenizer.hpp>
#include <samor/training/training_loop.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// Clips to train on and to validate with (whole characters), and the normalization.
struct TrainingData {
  std::vector<data::MotionClip> train, validation;
  data::FeatureStats stats;  // computed from `train` (training_stats)
};

/// The normalization a tokenizer of `cfg` trains with: data::compute_stats of the training
/// clips with the configuration's floor on the 6D rotation features.
inline data::FeatureStats training_stats(const TokenizerConfig& cfg, const std::vector<data::MotionClip>& train) {
  return data::compute_stats(train, 1e-4, cfg.rotation_std_floor);
}

/// What one tokenizer step did (GeneratorStepLog is the generator's).
struct TokenizerStepLog {
  long long step = 0;  // after this step
  double lr = 0, total = 0, reconstruction = 0, position = 0, velocity = 0, commitment = 0, attention = 0;
  double decoder_attention = 0, trajectory = 0;
  double grad_norm = 0, perplexity = 0, usage = 0, seconds = 0;
  double reduce_seconds = 0;  // of `seconds`: summing the gradients over a data-parallel job
  index_t resets = 0, active_layers = 0;
};

/// A tokenizer validation pass: mean losses (eval mode) and reconstruction metrics over windows.
struct TokenizerValidationLog {
  long long step = 0;
  index_t windows = 0;
  double total = 0, reconstruction = 0, nmpjpe = 0, nmpjpe_global = 0;
};

/// The names before 2026-12-19, kept for code written against them.
using StepLog [[deprecated("use TokenizerStepLog")]] = TokenizerStepLog;
using ValidationLog [[deprecated("use TokenizerValidationLog")]] = TokenizerValidationLog;

/// Reads the configuration and normalization stored in a checkpoint's metadata.
inline std::pair<TokenizerConfig, data::FeatureStats> read_model_metadata(const std::filesystem::path& path) {
  const auto f = io::SafetensorsFile::open(path);
  const auto& meta = f.metadata();
  const auto cfg = meta.find("tokenizer.config");
  const auto st = meta.find("tokenizer.stats");
  if (cfg == meta.end() || st == meta.end())
    throw io_error(path.string() + ": not a samor tokenizer checkpoint (no tokenizer.config / tokenizer.stats metadata)");
  try {
    return {config_from_json(cfg->second), data::stats_from_metadata(st->second)};
  } catch (const error& e) {  // name the file the metadata came from
    throw parse_error(path.string() + ": " + e.what());
  }
}

/// A class template only so that including this header instantiates nothing: its members
/// instantiate the whole model's forward and backward. T is the model's scalar; the
/// tokenizer trains in float (`TokenizerTrainer`). The schedule, the update, the step count,
/// the plan and clock, the job and the replica checks are TrainingLoop's.
template <class T>
class BasicTokenizerTrainer : public TrainingLoop<T> {
  using Loop = TrainingLoop<T>;

  static LoopSettings loop_settings(const TokenizerConfig& cfg, long long total_steps) {
    return {"tokenizer", "samor::model::TokenizerTrainer", cfg.lr, cfg.warmup, cfg.grad_clip, total_steps};
  }
  static optim::AdamOptions adam_options(const TokenizerConfig& cfg) {
    optim::AdamOptions ao;
    ao.lr = cfg.lr;
    return ao;
  }

 public:
  /// total_steps: the planned length (cosine decay to lr / 10 over it), 0 when unknown or when
  /// the run is planned by time (plan_time). Throws samor::error when no training window fits.
  BasicTokenizerTrainer(const TokenizerConfig& cfg, TrainingData data, std::uint64_t seed, long long total_steps = 0)
      : Loop(loop_settings(cfg, total_steps), adam_options(cfg), seed * 0x9e3779b97f4a7c15ULL + 1), cfg_(cfg),
        data_(std::move(data)), model_(cfg, seed) {
    cfg_.validate();
    train_windows_ = data::make_windows(data_.train, cfg_.window, std::max<index_t>(1, cfg_.window / 4));
    if (train_windows_.empty())
      throw error("samor::model::TokenizerTrainer: no training clip has " + std::to_string(cfg_.window) + " frames");
    val_windows_ = data::make_windows(data_.validation, cfg_.window, cfg_.window);
    if (cfg_.joint_groups > 1) joint_groups_ = data::JointGroups(data_.train, train_windows_, cfg_.joint_groups);
    this->attach(nn::parameters<T>(model_), nn::buffers<T>(model_));
  }

  PartTokenizer<T>& model() noexcept { return model_; }
  const TrainingData& data() const noexcept { return data_; }
  const TokenizerConfig& config() const noexcept { return cfg_; }
  std::size_t train_windows() const noexcept { return train_windows_.size(); }
  std::size_t validation_windows() const noexcept { return val_windows_.size(); }

  /// Trains as one process of a data-parallel job (every process of `job` constructs its
  /// trainer from the same configuration, data and seed, and calls step() and validate() in
  /// step). The job must outlive the trainer and have at most `batch` processes. Call before
  /// the first step.
  void distribute(Collective& job) { this->join(job, cfg_.batch, "windows"); }

  /// One optimization step on a random batch (this process's share of it, in a job).
  TokenizerStepLog step() {
    const auto t0 = std::chrono::steady_clock::now();
    Collective& job = this->job();
    Rng& rng = this->data_rng();
    const auto windows = cfg_.joint_groups > 1 ? joint_groups_.sample(static_cast<std::size_t>(cfg_.batch), rng)
                                               : data::sample_windows(train_windows_, static_cast<std::size_t>(cfg_.batch), rng);
    const auto [begin, end] = job.part_of(windows.size());
    const std::vector<data::Window> mine(windows.begin() + static_cast<std::ptrdiff_t>(begin),
                                         windows.begin() + static_cast<std::ptrdiff_t>(end));
    auto batch = data::make_batch(data_.train, mine, cfg_.window);
    // Draws nothing when off; in a job, also the other processes' draws.
    data::augment_root_motion(batch, root_augmentation(), rng, static_cast<index_t>(begin),
                              static_cast<index_t>(windows.size() - end));
    data::normalize(batch, data_.stats);
    auto l = model_.losses(this->fresh_tape(), batch, data_.stats, true, job);
    const UpdateLog u = this->update(l.total);
    TokenizerStepLog log;
    log.reduce_seconds = u.reduce_seconds;
    log.grad_norm = u.grad_norm;
    log.lr = u.lr;
    log.step = this->steps();
    // This process's shares of the terms; the job's sums are the whole batch's.
    double terms[8] = {u.total, l.reconstruction, l.position, l.velocity, l.trajectory, l.commitment, l.attention,
                       l.decoder_attention};
    if (job.size() > 1) job.sum(terms, 8);
    log.total = terms[0];
    log.reconstruction = terms[1];
    log.position = terms[2];
    log.velocity = terms[3];
    log.trajectory = terms[4];
    log.commitment = terms[5];
    log.attention = terms[6];
    log.decoder_attention = terms[7];
    log.perplexity = l.quantizer.perplexity;
    log.usage = l.quantizer.usage;
    log.resets = l.quantizer.resets;
    log.active_layers = l.quantizer.active_layers;
    log.seconds = seconds_since(t0);
    return log;
  }

  /// Validation over up to max_windows windows of the validation characters (the same
  /// windows every time): eval-mode losses and root-aligned / global nMPJPE. In a job each
  /// process takes its share of the windows and every process returns the job's means (the
  /// losses are means per batch of up to `batch` windows, so they depend a little on the
  /// split; the nMPJPE is per window and does not).
  TokenizerValidationLog validate(std::size_t max_windows = 64) {
    TokenizerValidationLog v;
    v.step = this->steps();
    Collective& job = this->job();
    const std::size_t n = std::min(max_windows, val_windows_.size());
    if (n == 0) return v;
    // Evenly spread over the list: every validation character is represented.
    std::vector<data::Window> chosen;
    for (std::size_t i = 0; i < n; ++i) chosen.push_back(val_windows_[i * val_windows_.size() / n]);
    const auto [first, last] = job.part_of(n);
    NoGrad ng;
    for (std::size_t b0 = first; b0 < last; b0 += static_cast<std::size_t>(cfg_.batch)) {
      const std::vector<data::Window> w(chosen.begin() + static_cast<std::ptrdiff_t>(b0),
                                        chosen.begin() + static_cast<std::ptrdiff_t>(std::min(last, b0 + static_cast<std::size_t>(cfg_.batch))));
      auto batch = data::make_batch(data_.validation, w, cfg_.window);
      data::normalize(batch, data_.stats);
      Tape<T> tape;
      const auto l = model_.losses(tape, batch, data_.stats, false);
      const double k = static_cast<double>(w.size());
      v.total += l.total.item() * k;
      v.reconstruction += l.reconstruction * k;
      // Positions of each window: the pass above decoded it already (eval mode).
      const Tensor<float, dynamic_shape<4>> pred = denormalize(l.prediction.value().eval(), data_.stats);  // (B, T, J, 13)
      for (std::size_t i = 0; i < w.size(); ++i) {
        const index_t J = batch.joint_counts[i];
        const auto& clip = data_.validation[w[i].clip];
        const Tensor<float, dynamic_shape<3>> p = slice(select(pred, 0, static_cast<index_t>(i)), 1, 0, J).eval();
        const Tensor<float, dynamic_shape<3>> r = slice(clip.features, 0, w[i].start, w[i].start + cfg_.window).eval();
        const auto pd = decode_features(p), rd = decode_features(r);
        Tensor<float, dynamic_shape<2>> no_contacts;
        const auto m = eval::motion_metrics(pd.positions, rd.positions, clip.skeleton, rest_of(clip), no_contacts);
        v.nmpjpe += m.nmpjpe;
        v.nmpjpe_global += m.nmpjpe_global;
      }
    }
    if (job.size() > 1) {
      double sums[4] = {v.total, v.reconstruction, v.nmpjpe, v.nmpjpe_global};
      job.sum(sums, 4);
      v.total = sums[0];
      v.reconstruction = sums[1];
      v.nmpjpe = sums[2];
      v.nmpjpe_global = sums[3];
    }
    const double inv = 1.0 / static_cast<double>(n);
    v.windows = static_cast<index_t>(n);
    v.total *= inv;
    v.reconstruction *= inv;
    v.nmpjpe *= inv;
    v.nmpjpe_global *= inv;
    return v;
  }

  /// Writes a checkpoint that resume() continues from exactly.
  void save(const std::filesystem::path& path) const {
    io::TrainingState st = this->run_state();
    st.rngs["model"] = model_.rng().state();
    st.metadata["tokenizer.config"] = to_json(cfg_);
    st.metadata["tokenizer.stats"] = data::to_metadata(data_.stats);
    if (!initialized_from_.empty()) st.metadata["tokenizer.initialized_from"] = initialized_from_;
    this->write_checkpoint(path, st);
  }

  /// Continues from a checkpoint written by save() with the same configuration and data.
  void resume(const std::filesystem::path& path) {
    const auto file = io::SafetensorsFile::open(path);
    io::require_training_state(file, path.string(), "samor::model::TokenizerTrainer::resume");
    const auto [cfg, stats] = read_model_metadata(path);
    if (to_json(cfg) != to_json(cfg_))
      throw error("samor::model::TokenizerTrainer::resume: " + path.string() + " was trained with another configuration (" +
                  io::config_differences(to_json(cfg), to_json(cfg_)) + ")");
    const auto init = file.metadata().find("tokenizer.initialized_from");
    if (init != file.metadata().end()) {
      // A fine-tuned run normalizes as the model it started from did, not as its data would.
      initialized_from_ = init->second;
      data_.stats = stats;
    } else if (!(stats == data_.stats)) {
      throw error("samor::model::TokenizerTrainer::resume: " + path.string() +
                  " was trained on other data (its normalization statistics differ)");
    }
    const auto st = this->read_checkpoint(path);
    if (st.rngs.count("model")) model_.rng().set_state(st.rngs.at("model"));
  }

  /// Fine-tuning: starts from the weights and codebooks of a trained tokenizer (a training
  /// checkpoint or an export) with a fresh optimizer and this trainer's schedule and losses.
  /// The architecture must be this configuration's (the fields training does not change);
  /// the normalization becomes the checkpoint's, since the weights were trained on it.
  /// Call before the first step.
  void initialize_from(const std::filesystem::path& path) {
    if (this->steps() != 0) throw error("samor::model::TokenizerTrainer::initialize_from: call it before the first step");
    const auto [cfg, stats] = read_model_metadata(path);
    const std::string diff = architecture_differences(cfg, cfg_);
    if (!diff.empty())
      throw error("samor::model::TokenizerTrainer::initialize_from: " + path.string() + " has another architecture (" + diff + ")");
    io::load_checkpoint<T>(path, this->params(), nullptr, this->buffers());
    data_.stats = stats;
    initialized_from_ = path.string();
  }

  /// The root-motion augmentation the configuration asks for.
  data::RootAugmentation root_augmentation() const {
    data::RootAugmentation a;
    a.probability = cfg_.root_augmentation;
    a.speed_range = cfg_.root_speed_range;
    a.heading_range = cfg_.root_heading_range;
    a.turn_range = cfg_.root_turn_range;
    return a;
  }

  /// The rest pose (J, 3) in normalized units of a clip (its anchor, as double).
  static Tensor<double, dynamic_shape<2>> rest_of(const data::MotionClip& c) {
    Tensor<double, dynamic_shape<2>> r({c.joints(), 3});
    for (index_t j = 0; j < c.joints(); ++j)
      for (int a = 0; a < 3; ++a) r(j, a) = c.rest(j, a);
    return r;
  }

 private:
  TokenizerConfig cfg_;
  TrainingData data_;
  PartTokenizer<T> model_;
  std::string initialized_from_;  // fine-tuning: the checkpoint whose weights and normalization it started from
  std::vector<data::Window> train_windows_, val_windows_;
  data::JointGroups joint_groups_;  // where cfg_.joint_groups > 1
};

using TokenizerTrainer = BasicTokenizerTrainer<float>;

/// Loads a trained tokenizer (parameters and buffers) and its normalization from a checkpoint.
template <class T = float>
struct LoadedTokenizer {
  std::unique_ptr<PartTokenizer<T>> model;
  data::FeatureStats stats;
};
template <class T = float>
LoadedTokenizer<T> load_tokenizer(const std::filesystem::path& path) {
  auto [cfg, stats] = read_model_metadata(path);
  LoadedTokenizer<T> out;
  out.model = std::make_unique<PartTokenizer<T>>(cfg, 1);
  out.stats = stats;
  const auto params = nn::parameters<T>(*out.model);
  const auto buffers = nn::buffers<T>(*out.model);
  io::load_checkpoint<T>(path, params, nullptr, buffers);
  return out;
}

/// What identifies a tokenizer's codes: a hash of its parameters and codebooks, the same for a
/// training checkpoint and its export. A generator records it and refuses another tokenizer.
inline std::string tokenizer_identity(const std::filesystem::path& path) {
  const auto f = io::SafetensorsFile::open(path);
  io::detail::ContentHasher h;
  for (const auto& n : f.names())
    if (n.rfind("param.", 0) == 0 || n.rfind("buffer.", 0) == 0) {
      h.add(n);
      h.add(f.raw(n));
    }
  return h.hex();
}

/// Writes a tokenizer the way a model ships: its parameters and codebook buffers (no optimizer
/// state, a third of a training checkpoint), its configuration and normalization, and
/// `metadata` beside them (where it came from). load_tokenizer reads it; training cannot
/// resume from it. `step`: how long it trained.
template <class T>
void save_tokenizer(const std::filesystem::path& path, PartTokenizer<T>& model, const data::FeatureStats& stats,
                    long long step, const std::map<std::string, std::string>& metadata = {}) {
  io::TrainingState st;
  st.step = step;
  st.metadata = metadata;
  st.metadata["tokenizer.config"] = to_json(model.config());
  st.metadata["tokenizer.stats"] = data::to_metadata(stats);
  io::save_checkpoint<T>(path, nn::parameters<T>(model), nullptr, st, nn::buffers<T>(model));
}

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class BasicTokenizerTrainer<float>);

}  // namespace samor::model
