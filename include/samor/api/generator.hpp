// SPDX-License-Identifier: MIT
#pragma once
// Generator: a trained MaskGIT generator with the tokenizer it was trained on and the text it
// reads, owned: text to motion on any rig, and part-wise editing of a clip's tokens. This is
// what `samor generate` and `samor edit` run.
//
//   auto gen = samor::Generator::load("models/samor-small");   // its tokenizer comes along
//   auto rig = samor::read_rig("dog.bvh");
//   auto tokens = gen.generate("a dog trots forward", rig, 4.0);
//   samor::write_bvh("trot.bvh", gen.tokenizer().decode(tokens, rig));

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <filesystem>
#include <limits>
#include <memory>
#include <set>
#include <string>
#include <utility>

#include <samor/api/clip.hpp>
#include <samor/api/model_files.hpp>
#include <samor/api/tokenizer.hpp>
#include <samor/core/error.hpp>
#include <samor/generator/generation.hpp>
#include <samor/training/generator_trainer.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/generator/text_table.hpp>

namespace samor {

/// Where a generator's parts come from when they are not the ones its checkpoint records.
struct GeneratorFiles {
  std::filesystem::path tokenizer;   // default: the tokenizer the generator records (relative to its folder)
  std::filesystem::path text_table;  // default: the text table it records (generators with precomputed text vectors)
};

/// What an edit regenerated.
struct EditResult {
  Tokens tokens;                                 // the edited tokens (S, K, Q)
  Tensor<std::uint8_t, dynamic_shape<2>> mask;   // (S, K): 1 where tokens were regenerated
  index_t first_step = 0, end_step = 0;          // the steps [first, end) edited
};

class Generator {
 public:
  /// Loads a generator (checkpoint, training run directory or model folder; empty: the
  /// shipped model) and the tokenizer whose codes it generates. A generator records its
  /// tokenizer's identity (model::tokenizer_identity); another tokenizer is refused, since its
  /// codebook would decode these codes into nonsense.
  static Generator load(const std::filesystem::path& path = {}, const GeneratorFiles& files = {}) {
    namespace fs = std::filesystem;
    const fs::path file = path.empty() ? shipped_model_file("generator.safetensors") : model_file_of(path, "generator.safetensors");
    auto lg = model::load_generator<float>(file);
    // The tokenizer.
    fs::path tok_file;
    if (!files.tokenizer.empty()) {
      tok_file = model_file_of(files.tokenizer, "tokenizer.safetensors");
    } else {
      const auto it = lg.metadata.find("generator.tokenizer");
      if (it == lg.metadata.end())
        throw error("samor::Generator: " + file.string() + " does not record its tokenizer; name one (GeneratorFiles::tokenizer, --tokenizer)");
      const fs::path recorded(it->second);
      tok_file = recorded.is_relative() ? file.parent_path() / recorded : recorded;
    }
    if (const auto id = lg.metadata.find("generator.tokenizer_id"); id != lg.metadata.end()) {
      const std::string found = model::tokenizer_identity(tok_file);
      if (found != id->second)
        throw error("samor::Generator: " + file.string() + " was trained on the codes of tokenizer " + id->second + "; " + tok_file.string() +
                    " is tokenizer " + found + " (name the tokenizer it was trained on)");
    }
    Tokenizer tok = Tokenizer::load(tok_file);
    const auto& g = lg.model->config();
    if (tok.parts() != g.parts || tok.config().rvq_layers != g.rvq_layers || tok.config().codebook_size != g.codebook_size)
      throw error("samor::Generator: the generator's tokens (K " + std::to_string(g.parts) + ", Q " + std::to_string(g.rvq_layers) + ", " +
                  std::to_string(g.codebook_size) + " codes) do not match the tokenizer's (K " + std::to_string(tok.parts()) + ", Q " +
                  std::to_string(tok.config().rvq_layers) + ", " + std::to_string(tok.config().codebook_size) + " codes)");
    // The text it reads: its own encoder, or a table of precomputed vectors.
    model::TextEmbeddingTable table;
    if (g.builtin_text()) {
      if (!files.text_table.empty())
        throw error("samor::Generator: " + file.string() + " reads text with its built-in encoder; the text table " + files.text_table.string() +
                    " (GeneratorFiles::text_table, --text-embeddings) does not apply to it");
    } else {
      fs::path t = files.text_table;
      if (t.empty()) {
        const auto it = lg.metadata.find("generator.text_table");
        if (it == lg.metadata.end())
          throw error("samor::Generator: " + file.string() + " reads precomputed text vectors; name the table (GeneratorFiles::text_table, --text-embeddings)");
        t = it->second;
      }
      table = model::TextEmbeddingTable::load(t);
    }
    return Generator(std::move(lg), std::move(tok), std::move(table), file);
  }

  Tokenizer& tokenizer() noexcept { return tokenizer_; }
  const model::GeneratorConfig& config() const noexcept { return model_->config(); }
  model::MaskGenerator<float>& model() noexcept { return *model_; }
  const std::filesystem::path& file() const noexcept { return file_; }
  const std::map<std::string, std::string>& metadata() const noexcept { return metadata_; }

  /// Token steps for `seconds` of motion (at least one).
  index_t steps_for(double seconds) const {
    const double steps = seconds * tokenizer_.fps() / static_cast<double>(tokenizer_.downsample());
    if (!std::isfinite(seconds) || !(seconds > 0) || steps * static_cast<double>(tokenizer_.downsample()) > static_cast<double>(max_resampled_frames))
      throw error("samor::Generator: the length must be a finite number of seconds > 0 and at most " +
                  std::to_string(max_resampled_frames) + " frames");
    return std::max<index_t>(1, static_cast<index_t>(std::lround(steps)));
  }

  /// Tokens of `seconds` of motion for `text` on `rig`.
  Tokens generate(const std::string& text, const Rig& rig, double seconds, const model::GenerationOptions& options = {}) {
    options.validate();
    const index_t S = steps_for(seconds);
    const auto cond = condition(text, rig);
    Tokens t;
    t.codes = model::generate_codes(*model_, cond, S, options);
    t.frames = S * tokenizer_.downsample();
    t.fps = tokenizer_.fps();
    t.caption = text;
    return t;
  }

  /// Regenerates the tokens of the part `slots` (part_slot_from_name) over the seconds
  /// [from, to) (to < 0: to the end) for `text` on `rig`; every other token stays as it was.
  EditResult edit(const Tokens& tokens, const Rig& rig, const std::string& text, const std::set<index_t>& slots, double from = 0,
                  double to = -1, const model::GenerationOptions& options = {}) {
    options.validate();
    const index_t S = tokens.steps(), K = config().parts, ds = tokenizer_.downsample();
    if (tokens.tokens() != K || tokens.layers() != config().rvq_layers)
      throw shape_error("samor::Generator::edit: tokens " + shape_string(tokens.codes.extents()) + " for a generator of K " +
                        std::to_string(K) + ", Q " + std::to_string(config().rvq_layers));
    if (slots.empty()) throw error("samor::Generator::edit: no part slot to regenerate");
    for (index_t k : slots)
      if (k < 0 || k >= K) throw error("samor::Generator::edit: slot " + std::to_string(k) + " is not among the generator's " + std::to_string(K) + " parts");
    if (!std::isfinite(from) || !std::isfinite(to)) throw error("samor::Generator::edit: the time range must be finite");
    const double fps = tokenizer_.fps();
    EditResult r;
    r.first_step = std::max<index_t>(0, static_cast<index_t>(std::floor(from * fps / static_cast<double>(ds))));
    r.end_step = to < 0 ? S : std::min<index_t>(S, static_cast<index_t>(std::ceil(to * fps / static_cast<double>(ds))));
    if (r.end_step <= r.first_step)
      throw error("samor::Generator::edit: the time range " + seconds_text(from) + " .. " + seconds_text(to) + " s holds no token step of the " +
                  seconds_text(static_cast<double>(S * ds) / fps) + " s clip");
    r.mask = model::part_edit_mask(S, K, slots, r.first_step, r.end_step);
    const auto cond = condition(text, rig);
    r.tokens = tokens;
    r.tokens.codes = model::generate_codes(*model_, cond, S, options, &tokens.codes, &r.mask);
    r.tokens.caption = text;
    return r;
  }

  /// The text and skeleton conditions of one request.
  model::GenerationCondition condition(const std::string& text, const Rig& rig) { return condition(text, rig.at(tokenizer_.fps())); }
  /// The same for a clip made at the tokenizer's frame rate (a zoo or training clip).
  model::GenerationCondition condition(const std::string& text, const data::MotionClip& rig) {
    Tensor<float, dynamic_shape<2>> vector;  // (1, E) precomputed, or empty for the built-in encoder
    if (!config().builtin_text()) vector = table_.lookup({text});
    return model::make_condition(*model_, text, vector, model::skeleton_inputs({&rig}));
  }

 private:
  static std::string seconds_text(double s) {
    char b[32];
    std::snprintf(b, sizeof b, "%.2f", s);
    return b;
  }
  Generator(model::LoadedGenerator<float> lg, Tokenizer tok, model::TextEmbeddingTable table, std::filesystem::path file)
      : model_(std::move(lg.model)), metadata_(std::move(lg.metadata)), tokenizer_(std::move(tok)), table_(std::move(table)),
        file_(std::move(file)) {}

  std::unique_ptr<model::MaskGenerator<float>> model_;
  std::map<std::string, std::string> metadata_;
  Tokenizer tokenizer_;
  model::TextEmbeddingTable table_;
  std::filesystem::path file_;
};

}  // namespace samor
