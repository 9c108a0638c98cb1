// SPDX-License-Identifier: MIT
#pragma once
// The MaskGIT generator's configuration (stage 2 of DESIGN.md): widths and depths of the
// text encoder, the masked (base-layer) transformer and the residual transformer, the
// training noise and the learning schedule, with the named configurations `tiny` (tests)
// and `small` (trains in minutes on 2 cores), and a JSON form stored with the model.
//
// The token layout comes from the tokenizer it generates for: `parts` tokens per step
// (K), `rvq_layers` (Q) codes per token from `codebook_size` codes per layer.
//
//   auto cfg = samor::model::GeneratorConfig::named("small");
//   cfg.adopt(tokenizer.config());   // K, Q and the codebook size of that tokenizer

#include <concepts>
#include <string>

#include <nlohmann/json.hpp>

#include <samor/core/error.hpp>
#include <samor/core/shape.hpp>
#include <samor/io/config_json.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>

namespace samor::model {

struct GeneratorConfig {
  std::string name = "small";
  // The tokens it generates (from the tokenizer).
  index_t parts = 8;            // K tokens per step
  index_t rvq_layers = 4;       // Q codes per token: layer 0 by the masked transformer, 1..Q-1 residual
  index_t codebook_size = 512;  // codes per layer
  // The pose its skeleton pool's anchor reads (anchor_pose.hpp): its tokenizer's (adopt); a
  // configuration stored before the field existed reads "first_frame", as it was trained.
  std::string anchor_pose = "standing";
  // Widths and depths.
  index_t d_model = 128;
  index_t heads = 4;
  index_t ff_mult = 4;
  index_t layers = 4;            // masked transformer blocks
  index_t residual_layers = 2;   // residual transformer blocks
  index_t max_steps = 24;        // longest token sequence trained on (T' steps; crops beyond)
  // Text: the built-in encoder (text_dim = 0) or precomputed sentence vectors of width text_dim.
  index_t text_dim = 0;
  index_t text_layers = 2;
  index_t text_buckets = 8192;   // hashed words and character trigrams
  index_t max_words = 24;
  index_t embed_dim = 64;        // the text-motion retrieval space
  // Training noise.
  double cond_dropout = 0.1;        // each of text and skeleton replaced by a learned null vector
  double random_fraction = 0.1;     // of the masked tokens: a random code
  double mask_fraction = 0.88;      // of the masked tokens: [MASK] (the rest keep their code)
  double part_mask_probability = 0.2;  // a sample masks whole part slots over a time range instead
  double contrastive_weight = 0.1;  // text-motion InfoNCE (trains the retrieval embeddings)
  double residual_weight = 1.0;
  double dropout = 0.1;
  // Optimization.
  index_t batch = 24;
  double lr = 1e-3;
  index_t warmup = 100;
  double grad_clip = 1.0;
  double weight_decay = 0.01;

  bool builtin_text() const noexcept { return text_dim == 0; }
  /// Width of the text vector the transformers read.
  index_t text_width() const noexcept { return builtin_text() ? d_model : text_dim; }
  /// The [MASK] token id of the masked transformer's vocabulary.
  index_t mask_id() const noexcept { return codebook_size; }

  /// Takes K, Q and the codebook size from the tokenizer to generate for.
  void adopt(const TokenizerConfig& t) {
    if (t.per_joint_tokens())
      throw error("samor::model::GeneratorConfig: a per-joint-token tokenizer has no fixed token layout to generate");
    parts = t.parts;
    rvq_layers = t.rvq_layers;
    codebook_size = t.codebook_size;
    anchor_pose = t.anchor_pose;
  }

  /// Throws samor::error naming the first invalid field.
  void validate() const {
    auto fail = [&](const std::string& why) { throw error("samor::model::GeneratorConfig '" + name + "': " + why); };
    if (!is_anchor_pose_name(anchor_pose))
      fail("anchor_pose must be \"standing\" or \"first_frame\", found \"" + anchor_pose + "\"");
    if (parts < 1 || parts > 64) fail("parts must be in [1, 64]");
    if (rvq_layers < 1 || rvq_layers > 16) fail("rvq_layers must be in [1, 16]");
    if (codebook_size < 2) fail("codebook_size must be >= 2");
    if (d_model < 8 || heads < 1 || d_model % heads) fail("d_model must be >= 8 and divisible by heads");
    if (ff_mult < 1 || layers < 1 || residual_layers < 1 || text_layers < 0) fail("layer counts must be >= 1");
    if (max_steps < 1) fail("max_steps must be >= 1");
    if (text_dim < 0) fail("text_dim must be >= 0");
    if (text_buckets < 8 || max_words < 1) fail("text_buckets must be >= 8 and max_words >= 1");
    if (embed_dim < 2) fail("embed_dim must be >= 2");
    auto prob = [&](double p, const char* what) {
      if (!(p >= 0 && p <= 1)) fail(std::string(what) + " must be in [0, 1]");
    };
    prob(cond_dropout, "cond_dropout");
    prob(random_fraction, "random_fraction");
    prob(mask_fraction, "mask_fraction");
    prob(part_mask_probability, "part_mask_probability");
    prob(dropout, "dropout");
    if (random_fraction + mask_fraction > 1) fail("random_fraction + mask_fraction must be <= 1");
    if (batch < 2) fail("batch must be >= 2 (the contrastive loss compares samples)");
    if (!(lr > 0)) fail("lr must be > 0");
  }

  /// "tiny" or "small"; throws samor::error for another name.
  static GeneratorConfig named(const std::string& n) {
    GeneratorConfig c;
    c.name = n;
    if (n == "tiny") {
      c.d_model = 32;
      c.heads = 2;
      c.ff_mult = 2;
      c.layers = 2;
      c.residual_layers = 1;
      c.text_layers = 1;
      c.text_buckets = 512;
      c.max_steps = 8;
      c.embed_dim = 16;
      c.batch = 8;
      c.lr = 2e-3;
      c.warmup = 20;
      c.dropout = 0;
    } else if (n != "small") {
      throw error("samor::model::GeneratorConfig: unknown configuration '" + n + "' (expected tiny or small)");
    }
    return c;
  }
};

/// Visits every field once, in the order of its JSON form (io::config_to_json, io::read_config_json).
template <class C, class F>
  requires std::same_as<std::remove_const_t<C>, GeneratorConfig>
void for_each_config_field(C& c, F&& visit) {
  visit("name", c.name); visit("parts", c.parts); visit("rvq_layers", c.rvq_layers); visit("codebook_size", c.codebook_size);
  visit("anchor_pose", c.anchor_pose); visit("d_model", c.d_model); visit("heads", c.heads); visit("ff_mult", c.ff_mult);
  visit("layers", c.layers); visit("residual_layers", c.residual_layers); visit("max_steps", c.max_steps);
  visit("text_dim", c.text_dim); visit("text_layers", c.text_layers); visit("text_buckets", c.text_buckets);
  visit("max_words", c.max_words); visit("embed_dim", c.embed_dim); visit("cond_dropout", c.cond_dropout);
  visit("random_fraction", c.random_fraction); visit("mask_fraction", c.mask_fraction);
  visit("part_mask_probability", c.part_mask_probability); visit("contrastive_weight", c.contrastive_weight);
  visit("residual_weight", c.residual_weight); visit("dropout", c.dropout); visit("batch", c.batch); visit("lr", c.lr);
  visit("warmup", c.warmup); visit("grad_clip", c.grad_clip); visit("weight_decay", c.weight_decay);
}

/// The configuration as a JSON object string.
inline std::string to_json(const GeneratorConfig& c) { return io::config_to_json(c, "samor.generator_config"); }

/// Parses to_json's string (missing fields keep their defaults). Throws samor::parse_error.
inline GeneratorConfig generator_config_from_json(const std::string& text) {
  GeneratorConfig c;
  c.anchor_pose = "first_frame";  // absent: trained before the standing anchor existed
  io::read_config_json(c, text, "samor.generator_config", "samor::model::generator_config_from_json");
  c.validate();
  return c;
}

}  // namespace samor::model
