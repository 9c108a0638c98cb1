// SPDX-License-Identifier: MIT
#pragma once
// Training the MaskGIT generator on the codes a trained tokenizer gives: every clip becomes
// one code sequence (S, K, Q) with its caption and rig; a step samples a batch, crops long
// sequences to max_steps at a random step, pads the rest (masked), and runs Adam(W) with
// warmup and cosine decay; validation is the masked-token accuracy and loss on held-out
// characters with fixed noise; checkpoints resume exactly (parameters, moments, generators,
// the step).
//
// Data-parallel (distribute(job)): every process draws the same batch and noise and computes
// its share of the samples; gradients are summed over the job, so N processes train as one
// process with the whole batch (up to the order of float sums). Validation batches are
// split over the job.
//
//   auto train = samor::model::encode_clips(codec, clips);          // CodedClip each
//   samor::model::GeneratorTrainer trainer(cfg, {train, val, {}}, seed, steps);
//   while (trainer.steps() < steps) trainer.step();
//   trainer.save("gen/checkpoint.safetensors");

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/data/batch.hpp>
#include <samor/data/clip.hpp>
#include <samor/io/checkpoint.hpp>
#include <samor/tokenizer/clip_codec.hpp>
#include <samor/generator/mask_generator.hpp>
#include <samor/generator/generator_config.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/generator/text_table.hpp>
#include <samor/training/training_loop.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// One clip as the generator sees it.
struct CodedClip {
  Tensor<index_t, dynamic_shape<3>> codes;  // (S, K, Q)
  std::string caption;
  std::string source;
  data::MotionClip rig;  // the clip's skeleton (features cut to the first frame: only the rig matters)
  index_t steps() const noexcept { return codes.extents()[0]; }
};

/// Keeps a clip's rig and drops its motion (features cut to frame 0).
inline data::MotionClip rig_only(const data::MotionClip& c) {
  data::MotionClip r = c;
  r.features = slice(c.features, 0, 0, 1).eval();
  return r;
}

/// Every clip's code sequence through a tokenizer. progress(i, n) after each clip (optional).
template <class T>
std::vector<CodedClip> encode_clips(ClipCodec<T>& codec, const std::vector<data::MotionClip>& clips,
                                    const std::function<void(std::size_t, std::size_t)>& progress = {}) {
  std::vector<CodedClip> out;
  out.reserve(clips.size());
  for (std::size_t i = 0; i < clips.size(); ++i) {
    CodedClip c;
    c.codes = codec.encode_sequence(clips[i]);
    c.caption = clips[i].caption;
    c.source = clips[i].source;
    c.rig = rig_only(clips[i]);
    out.push_back(std::move(c));
    if (progress) progress(i + 1, clips.size());
  }
  return out;
}

/// A batch of the given clips: sequences longer than max_steps cropped at a random step
/// (rng), shorter ones padded. text: the table of precomputed vectors, or null.
inline GeneratorBatch make_generator_batch(const std::vector<CodedClip>& clips, const std::vector<std::size_t>& picks, index_t max_steps,
                                           Rng& rng, const TextEmbeddingTable* text) {
  if (picks.empty()) throw error("samor::model::make_generator_batch: no clips picked");
  GeneratorBatch b;
  const auto& e0 = clips[picks[0]].codes.extents();
  const index_t K = e0[1], Q = e0[2];
  index_t S = 1;
  for (auto i : picks) S = std::max(S, std::min(max_steps, clips[i].steps()));
  const index_t B = static_cast<index_t>(picks.size()), per = K * Q;
  b.codes = Tensor<index_t, dynamic_shape<4>>({B, S, K, Q});
  std::vector<const data::MotionClip*> rigs;
  for (index_t bi = 0; bi < B; ++bi) {
    const auto& c = clips[picks[static_cast<std::size_t>(bi)]];
    if (c.codes.extents()[1] != K || c.codes.extents()[2] != Q)
      throw shape_error("samor::model::make_generator_batch: " + c.source + " has codes " + shape_string(c.codes.extents()));
    const index_t len = std::min(max_steps, c.steps());
    const index_t start = c.steps() > len ? static_cast<index_t>(rng.below(static_cast<std::uint64_t>(c.steps() - len + 1))) : 0;
    std::copy_n(c.codes.data() + start * per, len * per, b.codes.data() + bi * S * per);
    b.lengths.push_back(len);
    b.captions.push_back(c.caption);
    rigs.push_back(&c.rig);
  }
  b.skeletons = skeleton_inputs(rigs);
  if (text) b.text = text->lookup(b.captions);
  return b;
}

/// Clips to train on and to validate with, and precomputed text vectors where the
/// configuration reads them.
struct GeneratorData {
  std::vector<CodedClip> train, validation;
  TextEmbeddingTable text;  // used when the configuration's text_dim > 0
};

struct GeneratorStepLog {
  long long step = 0;
  double lr = 0, total = 0, base = 0, residual = 0, contrastive = 0, base_accuracy = 0, residual_accuracy = 0;
  double grad_norm = 0, seconds = 0;
  double reduce_seconds = 0;  // of `seconds`: summing the gradients over a data-parallel job
};

struct GeneratorValidationLog {
  long long step = 0;
  index_t clips = 0;
  double total = 0, base = 0, residual = 0, base_accuracy = 0, residual_accuracy = 0;
};

/// A class template only so that including this header instantiates nothing: its members
/// instantiate the whole generator's forward and backward. T is the model's scalar; the
/// generator trains in float (`GeneratorTrainer`). The schedule, the update, the step count,
/// the plan and clock, the job and the replica checks are TrainingLoop's.
template <class T>
class BasicGeneratorTrainer : public TrainingLoop<T> {
  using Loop = TrainingLoop<T>;

  static LoopSettings loop_settings(const GeneratorConfig& cfg, long long total_steps) {
    return {"generator", "samor::model::GeneratorTrainer", cfg.lr, cfg.warmup, cfg.grad_clip, total_steps};
  }
  static optim::AdamOptions adam_options(const GeneratorConfig& cfg) {
    optim::AdamOptions ao;
    ao.lr = cfg.lr;
    ao.weight_decay = cfg.weight_decay;
    ao.decoupled_weight_decay = true;
    return ao;
  }

 public:
  BasicGeneratorTrainer(const GeneratorConfig& cfg, GeneratorData data, std::uint64_t seed, long long total_steps = 0)
      : Loop(loop_settings(cfg, total_steps), adam_options(cfg), seed * 0x9e3779b97f4a7c15ULL + 7),
        cfg_((cfg.validate(), cfg)), data_(std::move(data)), model_(cfg_, seed) {
    if (data_.train.empty()) throw error("samor::model::GeneratorTrainer: no training clips");
    if (!cfg_.builtin_text() && data_.text.width() != cfg_.text_dim)
      throw error("samor::model::GeneratorTrainer: the configuration reads text vectors of width " + std::to_string(cfg_.text_dim) +
                  ", the table has width " + std::to_string(data_.text.width()));
    this->attach(nn::parameters<T>(model_));
  }

  MaskGenerator<T>& model() noexcept { return model_; }
  const GeneratorConfig& config() const noexcept { return cfg_; }
  const GeneratorData& data() const noexcept { return data_; }

  /// Trains as one process of a data-parallel job (every process constructs its trainer from
  /// the same configuration, data and seed, and calls step() and validate() in step). The
  /// job must outlive the trainer and have at most `batch` processes. Call before the first step.
  void distribute(Collective& job) { this->join(job, cfg_.batch, "clips"); }

  /// One optimization step on a random batch (this process's share of it, in a job).
  GeneratorStepLog step() {
    const auto t0 = std::chrono::steady_clock::now();
    Collective& job = this->job();
    Rng& rng = this->data_rng();
    std::vector<std::size_t> picks;
    for (index_t i = 0; i < cfg_.batch; ++i) picks.push_back(static_cast<std::size_t>(rng.below(data_.train.size())));
    // The whole batch on every process (its crops draw from the shared generator); the model
    // computes this process's share of it.
    const auto batch = make_generator_batch(data_.train, picks, cfg_.max_steps, rng, text_table());
    auto l = model_.losses(this->fresh_tape(), batch, true, job);
    const UpdateLog u = this->update(l.total);
    GeneratorStepLog log;
    log.reduce_seconds = u.reduce_seconds;
    log.grad_norm = u.grad_norm;
    log.lr = u.lr;
    log.step = this->steps();
    // The shares summed over the job; the contrastive term is the whole batch's everywhere.
    const double contrastive = l.contrastive * cfg_.contrastive_weight;
    double terms[5] = {u.total - contrastive, l.base, l.residual, l.base_accuracy, l.residual_accuracy};
    if (job.size() > 1) job.sum(terms, 5);
    log.total = terms[0] + contrastive;
    log.base = terms[1];
    log.residual = terms[2];
    log.contrastive = l.contrastive;
    log.base_accuracy = terms[3];
    log.residual_accuracy = terms[4];
    log.seconds = seconds_since(t0);
    return log;
  }

  /// Eval-mode losses and accuracies over up to max_clips validation clips (the same clips,
  /// crops and masks every time; the training generators are left untouched).
  GeneratorValidationLog validate(std::size_t max_clips = 128) {
    GeneratorValidationLog v;
    v.step = this->steps();
    Collective& job = this->job();
    const std::size_t n = std::min(max_clips, data_.validation.size());
    if (n == 0) return v;
    const auto saved = model_.rng().state();
    model_.rng() = Rng(0x7a11da7e);
    Rng crop(0xc409);
    NoGrad ng;
    double w = 0;
    // Batch c of the list is validated by process c % size (the whole job's sums below), with
    // noise and crops of its own fixed seed: the figures do not depend on the split.
    std::size_t c = 0;
    for (std::size_t b0 = 0; b0 < n; b0 += static_cast<std::size_t>(cfg_.batch), ++c) {
      std::vector<std::size_t> picks;
      for (std::size_t i = b0; i < std::min(n, b0 + static_cast<std::size_t>(cfg_.batch)); ++i) picks.push_back(i * data_.validation.size() / n);
      if (picks.size() < 2) break;  // the contrastive term needs two samples
      if (static_cast<int>(c % static_cast<std::size_t>(job.size())) != job.rank()) continue;
      model_.rng() = Rng(0x7a11da7e + c);
      crop = Rng(0xc409 + c);
      const auto batch = make_generator_batch(data_.validation, picks, cfg_.max_steps, crop, text_table());
      Tape<T> tape;
      const auto l = model_.losses(tape, batch, false);
      const double k = static_cast<double>(picks.size());
      v.total += l.total.item() * k;
      v.base += l.base * k;
      v.residual += l.residual * k;
      v.base_accuracy += l.base_accuracy * k;
      v.residual_accuracy += l.residual_accuracy * k;
      w += k;
    }
    model_.rng().set_state(saved);
    if (job.size() > 1) {
      double sums[6] = {v.total, v.base, v.residual, v.base_accuracy, v.residual_accuracy, w};
      job.sum(sums, 6);
      v.total = sums[0];
      v.base = sums[1];
      v.residual = sums[2];
      v.base_accuracy = sums[3];
      v.residual_accuracy = sums[4];
      w = sums[5];
    }
    if (w > 0) {
      v.total /= w;
      v.base /= w;
      v.residual /= w;
      v.base_accuracy /= w;
      v.residual_accuracy /= w;
    }
    v.clips = static_cast<index_t>(w);
    return v;
  }

  /// A checkpoint that resume() continues exactly; `metadata` is stored beside the
  /// configuration (the CLI records the tokenizer and the text table there).
  void save(const std::filesystem::path& path, const std::map<std::string, std::string>& metadata = {}) const {
    io::TrainingState st = this->run_state();
    st.rngs["model"] = model_.rng().state();
    const auto drops = model_.dropout_states();
    for (std::size_t i = 0; i < drops.size(); ++i) st.rngs["dropout." + std::to_string(i)] = drops[i];
    for (const auto& kv : metadata) st.metadata.insert(kv);  // the run's own keys win
    st.metadata["generator.config"] = to_json(cfg_);
    this->write_checkpoint(path, st);
  }

  void resume(const std::filesystem::path& path) {
    const auto f = io::SafetensorsFile::open(path);
    const auto it = f.metadata().find("generator.config");
    if (it == f.metadata().end()) throw io_error(path.string() + ": not a samor generator checkpoint (no generator.config metadata)");
    io::require_training_state(f, path.string(), "samor::model::GeneratorTrainer::resume");
    const std::string stored = to_json(generator_config_from_json(it->second));
    if (stored != to_json(cfg_))
      throw error("samor::model::GeneratorTrainer::resume: " + path.string() + " was trained with another configuration (" +
                  io::config_differences(stored, to_json(cfg_)) + ")");
    const auto st = this->read_checkpoint(path);
    if (st.rngs.count("model")) model_.rng().set_state(st.rngs.at("model"));
    auto drops = model_.dropout_states();
    for (std::size_t i = 0; i < drops.size(); ++i)
      if (st.rngs.count("dropout." + std::to_string(i))) drops[i] = st.rngs.at("dropout." + std::to_string(i));
    model_.set_dropout_states(drops);
  }

 private:
  const TextEmbeddingTable* text_table() const { return cfg_.builtin_text() ? nullptr : &data_.text; }

  GeneratorConfig cfg_;
  GeneratorData data_;
  MaskGenerator<T> model_;
};

using GeneratorTrainer = BasicGeneratorTrainer<float>;

/// A trained generator and the metadata stored with it.
template <class T = float>
struct LoadedGenerator {
  std::unique_ptr<MaskGenerator<T>> model;
  std::map<std::string, std::string> metadata;
};

template <class T = float>
LoadedGenerator<T> load_generator(const std::filesystem::path& path) {
  const auto f = io::SafetensorsFile::open(path);
  const auto it = f.metadata().find("generator.config");
  if (it == f.metadata().end()) throw io_error(path.string() + ": not a samor generator checkpoint (no generator.config metadata)");
  LoadedGenerator<T> out;
  out.metadata = f.metadata();
  GeneratorConfig cfg;
  try {
    cfg = generator_config_from_json(it->second);
  } catch (const error& e) {  // name the file the configuration came from
    throw parse_error(path.string() + ": " + e.what());
  }
  out.model = std::make_unique<MaskGenerator<T>>(cfg, 1);
  io::load_checkpoint<T>(path, nn::parameters<T>(*out.model), nullptr);
  return out;
}

/// Writes a generator the way a model ships: parameters only (no optimizer state), its
/// configuration, and `metadata` (generator.tokenizer: the tokenizer it was trained on, a
/// path that may be relative to this file's folder). load_generator reads it.
template <class T>
void save_generator(const std::filesystem::path& path, MaskGenerator<T>& model, long long step,
                    const std::map<std::string, std::string>& metadata = {}) {
  io::TrainingState st;
  st.step = step;
  st.metadata = metadata;
  st.metadata["generator.config"] = to_json(model.config());
  io::save_checkpoint<T>(path, nn::parameters<T>(model), nullptr, st);
}

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class BasicGeneratorTrainer<float>);

}  // namespace samor::model
