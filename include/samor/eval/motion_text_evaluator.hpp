// SPDX-License-Identifier: MIT
#pragma once
// The independent evaluator of generated motion, as HumanML3D's evaluator is to text-to-motion:
// a motion encoder and a text encoder trained contrastively (symmetric InfoNCE) on captioned
// clips, apart from any generator, so that R-precision and the Frechet distance of generated
// motion are measured in a space the generator never shaped.
//
//   motion: descriptors (B, L, 123) (motion_descriptor.hpp: any rig, the same size), standardized
//           by the training set's statistics -> Linear -> GELU -> 2 x [Conv1d k4 s2 -> GELU]
//           (L / 4 steps) -> mean over time -> LayerNorm -> Linear -> L2-normalized (B, E)
//   text:   each caption's bag of hashed words, character trigrams and word pairs (its own
//           table and salts, no transformer: not the generator's encoder) -> mean -> Linear ->
//           GELU -> Linear -> L2-normalized (B, E)
//
// It reads motion, not tokens: a generated clip is graded after the tokenizer decodes it, as a
// user would see it, and a real clip as it was captured.
//
//   samor::eval::MotionTextEvaluator<float> ev(samor::eval::EvaluatorConfig::named("small"), 1);
//   auto zm = ev.embed_motions({samor::eval::motion_descriptor(clip.features, clip.slots.labels, clip.rest)});  // (1, E)
//   auto zt = ev.embed_texts({clip.caption});                                                                   // (1, E)

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <concepts>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include <samor/autograd.hpp>
#include <samor/core/error.hpp>
#include <samor/core/random.hpp>
#include <samor/eval/motion_descriptor.hpp>
#include <samor/generator/text_encoder.hpp>
#include <samor/io/checkpoint.hpp>
#include <samor/io/config_json.hpp>
#include <samor/nn/layers.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/tokenizer/name_embedding.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/core/compiled.hpp>

namespace samor::eval {

struct EvaluatorConfig {
  std::string name = "small";
  index_t d_model = 128;        // hidden width of both encoders
  index_t embed_dim = 64;       // the shared space
  index_t text_buckets = 4096;  // rows of the hashed text table
  index_t max_words = 24;       // words of a caption read
  index_t window = 48;          // frames of a training crop (the zoo's shortest clip)
  index_t batch = 64;           // clips of distinct captions per step
  double temperature = 0.1;     // of the InfoNCE logits
  double lr = 1e-3;
  long long warmup = 100;
  double grad_clip = 1.0;
  double weight_decay = 1e-4;
  double fps = 20;              // frame rate of the clips it reads
  // Least scale of the root's 6D rotation channels in the standardization. The root hardly tilts
  // in most clips (those channels' std is about 1e-4 on the zoo), so without a floor half a degree
  // of tilt in a decoded clip reads as tens of standard deviations and outweighs everything the
  // motion does (a tokenizer whose root rotation is 0.008 off lost 55 % of its retrievability).
  // 0.25 is the tokenizer's own floor on those features (TokenizerConfig::rotation_std_floor);
  // a stored configuration without the field reads 0, as the evaluator was trained then.
  double rotation_std_floor = 0;

  /// "tiny" (tests) or "small" (the shipped one).
  static EvaluatorConfig named(const std::string& n) {
    EvaluatorConfig c;
    c.name = n;
    c.rotation_std_floor = 0.25;
    if (n == "tiny") {
      c.d_model = 32;
      c.embed_dim = 16;
      c.text_buckets = 512;
      c.batch = 16;
      c.window = 16;
      c.warmup = 10;
    } else if (n != "small") {
      throw error("samor::eval::EvaluatorConfig: unknown configuration '" + n + "' (expected tiny or small)");
    }
    return c;
  }
  void validate() const {
    if (d_model < 1 || embed_dim < 1) throw error("samor::eval::EvaluatorConfig: widths must be positive");
    if (text_buckets < 8) throw error("samor::eval::EvaluatorConfig: needs at least 8 text buckets");
    if (max_words < 1) throw error("samor::eval::EvaluatorConfig: max_words must be positive");
    if (window < 4) throw error("samor::eval::EvaluatorConfig: window must be at least 4 frames");
    if (batch < 2) throw error("samor::eval::EvaluatorConfig: the contrastive batch needs at least 2 clips");
    if (!(temperature > 0) || !(lr > 0) || !(fps > 0)) throw error("samor::eval::EvaluatorConfig: temperature, lr and fps must be positive");
    if (!(rotation_std_floor >= 0 && rotation_std_floor <= 10))
      throw error("samor::eval::EvaluatorConfig: rotation_std_floor must be in [0, 10]");
  }
};

/// Visits every field once, in the order of its JSON form (io::config_to_json, io::read_config_json).
template <class C, class F>
  requires std::same_as<std::remove_const_t<C>, EvaluatorConfig>
void for_each_config_field(C& c, F&& visit) {
  visit("name", c.name); visit("d_model", c.d_model); visit("embed_dim", c.embed_dim); visit("text_buckets", c.text_buckets);
  visit("max_words", c.max_words); visit("window", c.window); visit("batch", c.batch); visit("temperature", c.temperature);
  visit("lr", c.lr); visit("warmup", c.warmup); visit("grad_clip", c.grad_clip); visit("weight_decay", c.weight_decay);
  visit("fps", c.fps); visit("rotation_std_floor", c.rotation_std_floor);
}

/// The configuration as a JSON object string.
inline std::string to_json(const EvaluatorConfig& c) { return io::config_to_json(c, "samor.evaluator_config"); }

/// Parses to_json's string (missing fields keep their defaults). Throws samor::parse_error.
inline EvaluatorConfig evaluator_config_from_json(const std::string& text) {
  EvaluatorConfig c;
  io::read_config_json(c, text, "samor.evaluator_config", "samor::eval::evaluator_config_from_json");
  c.validate();
  return c;
}

/// The table rows of one caption's bag: per word (at most max_words) its hashed row and its
/// character trigrams', per adjacent word pair one row; rows 0 .. buckets - 1. An empty caption
/// is the bag of the empty word's trigram "<>".
inline std::vector<index_t> caption_bag(std::string_view caption, index_t buckets, index_t max_words) {
  auto words = model::text_words(caption);
  if (static_cast<index_t>(words.size()) > max_words) words.resize(static_cast<std::size_t>(max_words));
  const auto hashed = [&](std::string_view kind, std::string_view s) {
    return static_cast<index_t>(model::detail::fnv1a(s, model::detail::fnv1a(kind)) % static_cast<std::uint64_t>(buckets));
  };
  std::vector<index_t> rows;
  for (std::size_t w = 0; w < words.size(); ++w) {
    rows.push_back(hashed("eval.word:", words[w]));
    const std::string framed = "<" + words[w] + ">";
    for (std::size_t i = 0; i + 3 <= framed.size(); ++i) rows.push_back(hashed("eval.gram:", std::string_view(framed).substr(i, 3)));
    if (w + 1 < words.size()) rows.push_back(hashed("eval.pair:", words[w] + " " + words[w + 1]));
  }
  if (rows.empty()) rows.push_back(hashed("eval.gram:", "<>"));
  return rows;
}

template <class T>
class MotionTextEvaluator {
 public:
  MotionTextEvaluator(const EvaluatorConfig& cfg, std::uint64_t seed)
      : cfg_((cfg.validate(), cfg)),
        rng_(seed),
        in_(rng_, descriptor_dim, cfg.d_model),
        down1_(rng_, cfg.d_model, cfg.d_model, 4, 2, 1),
        down2_(rng_, cfg.d_model, cfg.d_model, 4, 2, 1),
        motion_ln_(cfg.d_model),
        motion_out_(rng_, cfg.d_model, cfg.embed_dim),
        table_({cfg.text_buckets, cfg.d_model}),
        text_hidden_(rng_, cfg.d_model, cfg.d_model),
        text_out_(rng_, cfg.d_model, cfg.embed_dim),
        mean_({descriptor_dim}),
        scale_({descriptor_dim}) {
    fill_normal(table_.value, rng_, 0.0, 0.3);
    table_.zero_grad();
    for (index_t f = 0; f < descriptor_dim; ++f) scale_(f) = T(1);
  }

  const EvaluatorConfig& config() const noexcept { return cfg_; }

  /// Standardization of the descriptors (mean and standard deviation per channel of the
  /// training frames; a channel that hardly varies keeps scale 1; the root's 6D rotation
  /// channels at least rotation_std_floor).
  void fit_statistics(const std::vector<Tensor<float, dynamic_shape<2>>>& descriptors) {
    std::vector<double> s(descriptor_dim, 0.0), s2(descriptor_dim, 0.0);
    double n = 0;
    for (const auto& d : descriptors)
      for (index_t t = 0; t < d.extents()[0]; ++t, n += 1)
        for (index_t f = 0; f < descriptor_dim; ++f) {
          s[static_cast<std::size_t>(f)] += d(t, f);
          s2[static_cast<std::size_t>(f)] += static_cast<double>(d(t, f)) * d(t, f);
        }
    if (n < 2) throw error("samor::eval::MotionTextEvaluator::fit_statistics: needs at least 2 frames");
    for (index_t f = 0; f < descriptor_dim; ++f) {
      const double m = s[static_cast<std::size_t>(f)] / n;
      const double var = std::max(0.0, s2[static_cast<std::size_t>(f)] / n - m * m);
      mean_(f) = static_cast<T>(m);
      double scale = std::sqrt(var) > 1e-4 ? std::sqrt(var) : 1.0;
      if (f >= descriptor_root_rotation && f < descriptor_root_rotation + 6) scale = std::max(scale, cfg_.rotation_std_floor);
      scale_(f) = static_cast<T>(scale);
    }
  }

  /// descriptors (B, L, 123) as motion_descriptor writes them (L >= 4) -> (B, E), L2-normalized.
  Var<T, 2> motion_embedding(Tape<T>& tape, const Tensor<float, dynamic_shape<3>>& descriptors) {
    const index_t B = descriptors.extents()[0], L = descriptors.extents()[1];
    if (descriptors.extents()[2] != descriptor_dim)
      throw shape_error("samor::eval::MotionTextEvaluator: descriptors need " + std::to_string(descriptor_dim) + " channels");
    if (L < 4) throw shape_error("samor::eval::MotionTextEvaluator: a clip of " + std::to_string(L) + " frames (needs at least 4)");
    Tensor<T, dynamic_shape<3>> x({B, L, descriptor_dim});
    for (index_t b = 0; b < B; ++b)
      for (index_t l = 0; l < L; ++l)
        for (index_t f = 0; f < descriptor_dim; ++f) x(b, l, f) = (static_cast<T>(descriptors(b, l, f)) - mean_(f)) / scale_(f);
    auto h = gelu(in_(tape, tape.constant(std::move(x))));  // (B, L, d)
    h = gelu(down1_(tape, h));                              // (B, L / 2, d)
    h = gelu(down2_(tape, h));                              // (B, L / 4, d)
    return l2_normalize(motion_out_(tape, motion_ln_(tape, mean(h, 1))));
  }

  /// B captions -> (B, E), L2-normalized.
  Var<T, 2> text_embedding(Tape<T>& tape, const std::vector<std::string>& captions) {
    std::vector<index_t> rows, offsets{0};
    for (const auto& c : captions) {
      const auto bag = caption_bag(c, cfg_.text_buckets, cfg_.max_words);
      rows.insert(rows.end(), bag.begin(), bag.end());
      offsets.push_back(static_cast<index_t>(rows.size()));
    }
    auto e = embedding_bag_mean(tape.parameter(table_), rows, offsets);  // (B, d)
    return l2_normalize(text_out_(tape, gelu(text_hidden_(tape, e))));
  }

  /// Symmetric InfoNCE of B clips and their B captions (row i of each belongs together; the
  /// captions of one batch should differ, or the same text is its own negative).
  struct Losses {
    Var<T, 0> total;
    double text_to_motion_accuracy = 0;  // share of captions whose own clip is the nearest in the batch
  };
  Losses losses(Tape<T>& tape, const Tensor<float, dynamic_shape<3>>& descriptors, const std::vector<std::string>& captions) {
    const index_t B = descriptors.extents()[0];
    if (static_cast<index_t>(captions.size()) != B)
      throw shape_error("samor::eval::MotionTextEvaluator: " + std::to_string(B) + " clips and " + std::to_string(captions.size()) + " captions");
    auto zm = motion_embedding(tape, descriptors);
    auto zt = text_embedding(tape, captions);
    auto sim = matmul(zt, transpose(zm)) * static_cast<T>(1 / cfg_.temperature);  // (B, B)
    Tensor<index_t, dynamic_shape<1>> diag({B});
    for (index_t b = 0; b < B; ++b) diag(b) = b;
    Losses out;
    out.total = (cross_entropy(sim, diag) + cross_entropy(contiguous(transpose(sim)), diag)) * T(0.5);
    index_t hit = 0;
    for (index_t i = 0; i < B; ++i) {
      index_t best = 0;
      for (index_t j = 1; j < B; ++j)
        if (sim.value()(i, j) > sim.value()(i, best)) best = j;
      hit += best == i;
    }
    out.text_to_motion_accuracy = static_cast<double>(hit) / static_cast<double>(B);
    return out;
  }

  /// Embeddings (N, E) in double of N clips' descriptors (each (T_i, 123), T_i >= 4), one clip
  /// at a time: a whole clip of any length.
  Tensor<double, dynamic_shape<2>> embed_motions(const std::vector<Tensor<float, dynamic_shape<2>>>& descriptors) {
    Tensor<double, dynamic_shape<2>> out({static_cast<index_t>(descriptors.size()), cfg_.embed_dim});
    NoGrad ng;
    for (std::size_t i = 0; i < descriptors.size(); ++i) {
      const auto& d = descriptors[i];
      Tape<T> tape;
      const auto z = motion_embedding(tape, reshape(d, extents_t<3>{1, d.extents()[0], d.extents()[1]}).eval());
      for (index_t e = 0; e < cfg_.embed_dim; ++e) out(static_cast<index_t>(i), e) = static_cast<double>(z.value()(0, e));
    }
    return out;
  }

  /// Embeddings (N, E) in double of N captions.
  Tensor<double, dynamic_shape<2>> embed_texts(const std::vector<std::string>& captions) {
    Tensor<double, dynamic_shape<2>> out({static_cast<index_t>(captions.size()), cfg_.embed_dim});
    NoGrad ng;
    Tape<T> tape;
    const auto z = text_embedding(tape, captions);
    for (index_t i = 0; i < out.extents()[0]; ++i)
      for (index_t e = 0; e < cfg_.embed_dim; ++e) out(i, e) = static_cast<double>(z.value()(i, e));
    return out;
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    in_.for_each_parameter(join_name(prefix, "motion.in"), f);
    down1_.for_each_parameter(join_name(prefix, "motion.down1"), f);
    down2_.for_each_parameter(join_name(prefix, "motion.down2"), f);
    motion_ln_.for_each_parameter(join_name(prefix, "motion.ln"), f);
    motion_out_.for_each_parameter(join_name(prefix, "motion.out"), f);
    f(join_name(prefix, "text.table"), table_);
    text_hidden_.for_each_parameter(join_name(prefix, "text.hidden"), f);
    text_out_.for_each_parameter(join_name(prefix, "text.out"), f);
  }
  template <class F>
  void for_each_buffer(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "descriptor_mean"), mean_);
    f(nn::join_name(prefix, "descriptor_scale"), scale_);
  }

 private:
  static Var<T, 2> l2_normalize(const Var<T, 2>& x) { return x / unsqueeze(sqrt(sum(square(x), 1) + T(1e-8)), 1); }

  EvaluatorConfig cfg_;
  Rng rng_;
  nn::Linear<T> in_;
  nn::Conv1d<T> down1_, down2_;
  nn::LayerNorm<T> motion_ln_;
  nn::Linear<T> motion_out_;
  Parameter<T, 2> table_;  // (buckets, d)
  nn::Linear<T> text_hidden_, text_out_;
  Tensor<T, dynamic_shape<1>> mean_, scale_;  // (123) descriptor standardization
};

/// Writes an evaluator the way a model ships: parameters and statistics, its configuration
/// and `metadata` (no optimizer state). load_evaluator reads it.
template <class T>
void save_evaluator(const std::filesystem::path& path, MotionTextEvaluator<T>& model, long long step,
                    const std::map<std::string, std::string>& metadata = {}) {
  io::TrainingState st;
  st.step = step;
  st.metadata = metadata;
  st.metadata["evaluator.config"] = to_json(model.config());
  io::save_checkpoint<T>(path, nn::parameters<T>(model), nullptr, st, nn::buffers<T>(model));
}

/// A trained evaluator (its shipped form or a training checkpoint) and its metadata.
template <class T = float>
struct LoadedEvaluator {
  std::unique_ptr<MotionTextEvaluator<T>> model;
  std::map<std::string, std::string> metadata;
};

template <class T = float>
LoadedEvaluator<T> load_evaluator(const std::filesystem::path& path) {
  const auto f = io::SafetensorsFile::open(path);
  const auto it = f.metadata().find("evaluator.config");
  if (it == f.metadata().end()) throw io_error(path.string() + ": not a samor evaluator (no evaluator.config metadata)");
  EvaluatorConfig cfg;
  try {
    cfg = evaluator_config_from_json(it->second);
  } catch (const error& e) {
    throw parse_error(path.string() + ": " + e.what());
  }
  LoadedEvaluator<T> out;
  out.metadata = f.metadata();
  out.model = std::make_unique<MotionTextEvaluator<T>>(cfg, 1);
  io::load_checkpoint<T>(path, nn::parameters<T>(*out.model), nullptr, nn::buffers<T>(*out.model));
  return out;
}

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class MotionTextEvaluator<float>);

}  // namespace samor::eval
