// SPDX-License-Identifier: MIT
#pragma once
// Training the independent evaluator (eval/motion_text_evaluator.hpp) on captioned clips: a
// step draws `batch` clips whose captions all differ (identical text would be its own negative),
// crops each to `window` frames at a random start, and follows the symmetric InfoNCE of the
// batch. Validation is retrieval on clips of held-out characters, whole clips as evaluation reads
// them: R-precision top-1 / top-3 of each clip's caption among 32 (identical captions are no
// distractors). The schedule, the update, checkpoints and exact resume are TrainingLoop's.
//
//   const auto split = samor::data::split_by_character(clips, 0.1, 1);
//   auto data = samor::model::evaluator_data(split.train, split.validation, 48);
//   samor::model::EvaluatorTrainer trainer(samor::eval::EvaluatorConfig::named("small"), std::move(data), 1, 3000);
//   while (trainer.steps() < 3000) trainer.step();
//   samor::eval::save_evaluator("evaluator.safetensors", trainer.model(), trainer.steps());

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <map>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/data/clip.hpp>
#include <samor/data/split.hpp>
#include <samor/eval/generation_metrics.hpp>
#include <samor/eval/motion_descriptor.hpp>
#include <samor/eval/motion_text_evaluator.hpp>
#include <samor/training/training_loop.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// One captioned clip as the evaluator reads it.
struct EvaluatorClip {
  Tensor<float, dynamic_shape<2>> descriptor;  // (T, 123)
  std::string caption, character, source;
};

struct EvaluatorData {
  std::vector<EvaluatorClip> train, validation;
};

/// A clip's descriptor with its caption (the clip's features, slots and standing pose).
inline EvaluatorClip evaluator_clip(const data::MotionClip& c) {
  return {eval::motion_descriptor(c.features, c.slots.labels, c.rest), c.caption, c.character, c.source};
}

/// The descriptors of training and validation clips. Clips without a caption are left out, and
/// training clips shorter than `min_frames` (the configuration's window: a crop needs that many)
/// and validation clips shorter than 4 frames.
inline EvaluatorData evaluator_data(const std::vector<data::MotionClip>& train, const std::vector<data::MotionClip>& validation,
                                    index_t min_frames = 48) {
  EvaluatorData d;
  auto add = [](const std::vector<data::MotionClip>& in, std::vector<EvaluatorClip>& out, index_t least) {
    for (const auto& c : in)
      if (!c.caption.empty() && c.frames() >= least) out.push_back(evaluator_clip(c));
  };
  add(train, d.train, std::max<index_t>(4, min_frames));
  add(validation, d.validation, 4);
  return d;
}

struct EvaluatorStepLog {
  long long step = 0;
  double lr = 0, total = 0, accuracy = 0, grad_norm = 0, seconds = 0;
};

struct EvaluatorValidationLog {
  long long step = 0;
  index_t clips = 0;
  double top1 = 0, top3 = 0, chance_top1 = 0;
};

/// A class template only so that including this header instantiates nothing.
template <class T>
class BasicEvaluatorTrainer : public TrainingLoop<T> {
  using Loop = TrainingLoop<T>;

  static LoopSettings loop_settings(const eval::EvaluatorConfig& cfg, long long total_steps) {
    return {"evaluator", "samor::model::EvaluatorTrainer", cfg.lr, cfg.warmup, cfg.grad_clip, total_steps};
  }
  static optim::AdamOptions adam_options(const eval::EvaluatorConfig& cfg) {
    optim::AdamOptions ao;
    ao.lr = cfg.lr;
    ao.weight_decay = cfg.weight_decay;
    ao.decoupled_weight_decay = true;
    return ao;
  }

 public:
  BasicEvaluatorTrainer(const eval::EvaluatorConfig& cfg, EvaluatorData data, std::uint64_t seed, long long total_steps = 0)
      : Loop(loop_settings(cfg, total_steps), adam_options(cfg), seed * 0x9e3779b97f4a7c15ULL + 11),
        cfg_((cfg.validate(), cfg)), data_(std::move(data)), model_(cfg_, seed) {
    std::set<std::string> captions;
    for (const auto& c : data_.train) {
      if (c.descriptor.extents()[0] < cfg_.window)
        throw error("samor::model::EvaluatorTrainer: " + c.source + " has " + std::to_string(c.descriptor.extents()[0]) +
                    " frames, fewer than the training window of " + std::to_string(cfg_.window));
      captions.insert(c.caption);
    }
    if (static_cast<index_t>(captions.size()) < cfg_.batch)
      throw error("samor::model::EvaluatorTrainer: " + std::to_string(captions.size()) + " distinct captions among " +
                  std::to_string(data_.train.size()) + " training clips; a batch needs " + std::to_string(cfg_.batch));
    std::vector<Tensor<float, dynamic_shape<2>>> d;
    for (const auto& c : data_.train) d.push_back(c.descriptor);
    model_.fit_statistics(d);
    this->attach(nn::parameters<T>(model_), nn::buffers<T>(model_));
  }

  eval::MotionTextEvaluator<T>& model() noexcept { return model_; }
  const eval::EvaluatorConfig& config() const noexcept { return cfg_; }
  const EvaluatorData& data() const noexcept { return data_; }

  /// One step on a random batch of clips with distinct captions, each cropped to the window.
  EvaluatorStepLog step() {
    const auto t0 = std::chrono::steady_clock::now();
    Rng& rng = this->data_rng();
    const index_t B = cfg_.batch, W = cfg_.window;
    std::set<std::string> taken;
    std::vector<std::string> captions;
    Tensor<float, dynamic_shape<3>> x({B, W, eval::descriptor_dim});
    while (static_cast<index_t>(captions.size()) < B) {
      const auto& c = data_.train[rng.below(data_.train.size())];
      if (!taken.insert(c.caption).second) continue;
      const index_t b = static_cast<index_t>(captions.size());
      const index_t start = static_cast<index_t>(rng.below(static_cast<std::size_t>(c.descriptor.extents()[0] - W + 1)));
      for (index_t l = 0; l < W; ++l)
        for (index_t f = 0; f < eval::descriptor_dim; ++f) x(b, l, f) = c.descriptor(start + l, f);
      captions.push_back(c.caption);
    }
    auto l = model_.losses(this->fresh_tape(), x, captions);
    const double accuracy = l.text_to_motion_accuracy;
    const UpdateLog u = this->update(l.total);
    EvaluatorStepLog log;
    log.step = this->steps();
    log.lr = u.lr;
    log.total = u.total;
    log.accuracy = accuracy;
    log.grad_norm = u.grad_norm;
    log.seconds = seconds_since(t0);
    return log;
  }

  /// R-precision over the validation clips (whole clips; at most max_clips of them, spread
  /// over the list), pool 32 or the clip count, distractors of a fixed seed.
  EvaluatorValidationLog validate(std::size_t max_clips = 512) {
    EvaluatorValidationLog v;
    v.step = this->steps();
    const std::size_t n = std::min(max_clips, data_.validation.size());
    if (n < 2) return v;
    std::vector<Tensor<float, dynamic_shape<2>>> d;
    std::vector<std::string> captions;
    std::vector<index_t> group;
    std::map<std::string, index_t> ids;
    for (std::size_t i = 0; i < n; ++i) {
      const auto& c = data_.validation[i * data_.validation.size() / n];
      d.push_back(c.descriptor);
      captions.push_back(c.caption);
      group.push_back(ids.emplace(c.caption, static_cast<index_t>(ids.size())).first->second);
    }
    const auto zm = model_.embed_motions(d);
    const auto zt = model_.embed_texts(captions);
    Rng rng(0xe7a1);
    const index_t pool = std::min<index_t>(32, static_cast<index_t>(n));
    const auto r = eval::r_precision(zm, zt, pool, rng, group);
    v.clips = static_cast<index_t>(n);
    v.top1 = r.top1;
    v.top3 = r.top3;
    v.chance_top1 = 1.0 / static_cast<double>(pool);
    return v;
  }

  /// A checkpoint that resume() continues exactly.
  void save(const std::filesystem::path& path, const std::map<std::string, std::string>& metadata = {}) const {
    io::TrainingState st = this->run_state();
    for (const auto& kv : metadata) st.metadata.insert(kv);
    st.metadata["evaluator.config"] = to_json(cfg_);
    this->write_checkpoint(path, st);
  }

  void resume(const std::filesystem::path& path) {
    const auto f = io::SafetensorsFile::open(path);
    const auto it = f.metadata().find("evaluator.config");
    if (it == f.metadata().end()) throw io_error(path.string() + ": not a samor evaluator checkpoint (no evaluator.config metadata)");
    io::require_training_state(f, path.string(), "samor::model::EvaluatorTrainer::resume");
    const std::string stored = to_json(eval::evaluator_config_from_json(it->second));
    if (stored != to_json(cfg_))
      throw error("samor::model::EvaluatorTrainer::resume: " + path.string() + " was trained with another configuration (" +
                  io::config_differences(stored, to_json(cfg_)) + ")");
    this->read_checkpoint(path);
  }

 private:
  eval::EvaluatorConfig cfg_;
  EvaluatorData data_;
  eval::MotionTextEvaluator<T> model_;
};

using EvaluatorTrainer = BasicEvaluatorTrainer<float>;

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class BasicEvaluatorTrainer<float>);

}  // namespace samor::model
