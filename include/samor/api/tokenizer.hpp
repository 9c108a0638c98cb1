// SPDX-License-Identifier: MIT
#pragma once
// Tokenizer: a trained part tokenizer with its normalization, owned, behind the shortest
// honest path from a clip to tokens and back. Tokens are K part tokens of Q residual layers per
// step of `downsample` frames, whatever the skeleton; decoding them on another rig is
// cross-topology transfer. This is what `samor reconstruct`, `transfer` and `compose` run.
//
//   auto tok = samor::Tokenizer::load("models/samor-small");     // file, run or model folder
//   samor::Tokens codes = tok.encode(samor::read_clip("dog.bvh"));  // (S, K, Q)
//   samor::write_bvh("dog_on_human.bvh", tok.decode(codes, samor::read_rig("human.bvh")));

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <utility>

#include <samor/api/clip.hpp>
#include <samor/api/model_files.hpp>
#include <samor/core/error.hpp>
#include <samor/tokenizer/clip_codec.hpp>
#include <samor/training/tokenizer_trainer.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/grounding.hpp>
#include <samor/skeleton/ik.hpp>
#include <samor/skeleton/contact_planting.hpp>
#include <samor/skeleton/limb_clearance.hpp>

namespace samor {

/// A clip's tokens and what decoding them needs.
struct Tokens {
  Tensor<index_t, dynamic_shape<3>> codes;  // (S, tokens, Q): tokens = K part tokens (J of the source for per-joint models)
  index_t frames = 0;                       // frames they stand for at `fps`; decode gives this many (<= S downsample)
  double fps = 0;                           // the tokenizer's frame rate
  std::string caption;                      // of the clip they came from, or the text they were generated from
  std::shared_ptr<const Clip> source;       // per-joint models only: the clip encoded (they decode with its skeleton)
  std::optional<double> floor_height;       // of the clip encoded: its lowest joint's height above its floor in its median
                                            // frame (normalized units); decoding sets the result as high. None for
                                            // generated tokens (they are grounded where the decoder marks contacts)

  index_t steps() const noexcept { return codes.extents()[0]; }
  index_t tokens() const noexcept { return codes.extents()[1]; }
  index_t layers() const noexcept { return codes.extents()[2]; }
  double seconds() const noexcept { return fps > 0 ? static_cast<double>(frames) / fps : 0.0; }
};

/// How decoded positions become BVH channels of the target skeleton.
struct DecodeOptions {
  // The model reconstructs positions; its 6D rotations are less accurate than IK from them.
  IkOptions ik{.use_rotations = false};
  // Write the rig's own bone lengths where its joints have position channels (the offsets its
  // clip holds, rig_channel_offsets; unless ik.channel_offsets gives others), as every other rig
  // gets them; false writes the decoded ones. The chicken's zero-length Hips -> Bip01_Pelvis bone
  // was written 0.25 body extents long, wherever the decoder put the pelvis.
  bool rig_bone_lengths = true;
  // Shift the whole clip vertically onto the target's floor (skeleton/grounding.hpp): a transfer
  // between bodies of other proportions otherwise sinks or floats by the difference in root
  // height. With a floor height (the tokens' own, Tokens::floor_height, unless this one is set),
  // the decoded clip's lowest joint in its median frame goes that high above the floor, so a
  // transfer meets the floor as its source does; without, the joints the decoder marks in
  // contact go on it.
  bool ground = true;
  std::optional<double> floor_height{};  // overrides the tokens'; normalized units of the target rig
  // Keep bones that stand apart at least this far apart (skeleton/limb_clearance.hpp: limbs
  // turned about their roots, normalized units); 0 writes them as decoded. A transfer onto a body
  // of other proportions otherwise puts a chicken's toes through each other where a human's feet
  // pass close. Where it turns a limb, the frame's rotations are fitted again from positions
  // (ik.use_rotations has no effect there).
  double limb_clearance = LimbClearanceOptions{}.clearance;
  // Plant the feet (skeleton/contact_planting.hpp): a foot the decoder marks in contact stands
  // still on the floor for the run of frames, as high as it is when the rig stands, and no joint
  // of a leg goes under the floor; the legs bend to reach (bone lengths kept). After the clip is
  // set on the floor, so a transfer's contacts meet the target's floor however high its source
  // stood. Only with `ground` (without, the clip stays where the decoder put it). Where it moves
  // a foot, the frame's rotations are fitted again from positions.
  bool plant_feet = true;
};

class Tokenizer {
 public:
  /// Loads a tokenizer: a checkpoint, a training run directory or a model folder; an empty path
  /// loads the shipped model (shipped_model_dir()).
  static Tokenizer load(const std::filesystem::path& path = {}) {
    const auto file = path.empty() ? shipped_model_file("tokenizer.safetensors") : model_file_of(path, "tokenizer.safetensors");
    auto loaded = model::load_tokenizer<float>(file);
    return Tokenizer(std::move(loaded.model), std::move(loaded.stats), file);
  }

  /// A tokenizer made in code (e.g. by a trainer): owned from here on.
  Tokenizer(std::unique_ptr<model::PartTokenizer<float>> model, data::FeatureStats stats, std::filesystem::path file = {})
      : model_(std::move(model)), stats_(std::move(stats)), file_(std::move(file)) {
    if (!model_) throw error("samor::Tokenizer: no model");
    codec_ = std::make_unique<model::ClipCodec<float>>(*model_, stats_);
  }

  const model::TokenizerConfig& config() const noexcept { return model_->config(); }
  double fps() const noexcept { return static_cast<double>(model_->config().fps); }
  /// Frames per token step.
  index_t downsample() const noexcept { return model_->config().downsample; }
  /// Part tokens per step (0: one token per joint of the source).
  index_t parts() const noexcept { return model_->config().parts; }
  const std::filesystem::path& file() const noexcept { return file_; }
  model::PartTokenizer<float>& model() noexcept { return *model_; }
  const data::FeatureStats& stats() const noexcept { return stats_; }
  model::ClipCodec<float>& codec() noexcept { return *codec_; }

  /// The clip's tokens over all its frames, one code a step (windows of the model's length
  /// overlapping by half, each step's from the window it is most central in: ClipCodec).
  Tokens encode(const Clip& clip) {
    const auto& c = clip.at(fps());
    Tokens t;
    t.codes = codec_->encode_steps(c);
    t.frames = c.frames();
    t.fps = fps();
    t.caption = clip.caption();
    t.floor_height = floor_height_of(clip);
    if (config().per_joint_tokens()) t.source = std::make_shared<const Clip>(clip);  // only they decode with it
    return t;
  }

  /// Denormalized features (frames, J, 13) of the tokens decoded on `rig`'s skeleton (canonical
  /// frame of the rig).
  Tensor<float, dynamic_shape<3>> decode_features(const Tokens& tokens, const Rig& rig) {
    check(tokens);
    const data::MotionClip* source = nullptr;  // part tokens decode without their source
    if (config().per_joint_tokens()) {
      if (!tokens.source) throw error("samor::Tokenizer::decode: per-joint tokens decode only with the clip they came from (Tokens::source)");
      source = &tokens.source->at(fps());
    }
    auto f = codec_->decode_sequence(tokens.codes, rig.at(fps()), source);  // (S ds, J, 13); check(): frames <= S ds
    if (f.extents()[0] == tokens.frames) return f;
    return slice(f, 0, 0, tokens.frames).eval();
  }

  /// The tokens as motion of `rig`'s skeleton, in its file's units and axes (IK from the decoded
  /// positions), at the tokenizer's frame rate.
  Clip decode(const Tokens& tokens, const Rig& rig, const DecodeOptions& options = {}) {
    if (!(options.limb_clearance >= 0) || !std::isfinite(options.limb_clearance))
      throw error("samor::Tokenizer::decode: limb_clearance must be >= 0 (0: limbs as decoded), not " +
                  std::to_string(options.limb_clearance));
    const auto& target = rig.at(fps());
    const auto features = decode_features(tokens, rig);  // (T, J, 13)
    auto decoded = samor::decode_features(features, target.frame.root_standing);
    const std::optional<double> floor = options.floor_height ? options.floor_height : tokens.floor_height;
    if (options.ground)
      shift_vertically(decoded, floor ? *floor - median_lowest_height(decoded.positions) : grounding_offset(features, decoded));
    IkOptions ik = options.ik;
    if (options.rig_bone_lengths && ik.channel_offsets.empty()) ik.channel_offsets = rig_channel_offsets(target.skeleton, rig.clip().motion());
    const IkOptions refit_ik{.use_rotations = false, .channel_offsets = ik.channel_offsets};
    Motion m = motion_from_positions(target.skeleton, target.frame, decoded, ik);
    if (!options.ground && !(options.limb_clearance > 0))
      return Clip(target.skeleton, std::move(m), {}, tokens.caption);
    DecodedMotion written;
    written.positions = positions_in_frame(target.skeleton, m, target.frame);  // (T, J, 3): what is written
    auto limbs_kept_apart = [&] {  // true where a limb turned
      if (!(options.limb_clearance > 0)) return false;
      LimbClearanceOptions clear;
      clear.clearance = options.limb_clearance;
      clear.apart = std::max(clear.apart, clear.clearance);
      return keep_limbs_apart(written.positions, target.skeleton.parents, target.rest, target.slots.hard, clear).frames_changed > 0;
    };
    // IK fits the rig's bone lengths, which moves the joints a little (a generated dog's toes
    // were 0.035 under the floor after it): the floor is measured on what is written.
    auto rise_onto_floor = [&] { return floor ? *floor - median_lowest_height(written.positions) : grounding_offset(features, written); };
    if (options.ground && options.plant_feet) {
      // Set on the floor, then the feet planted, then the limbs kept apart (a swinging limb gives
      // way to a planted one) and the legs lifted again where that dipped a foot.
      const double rise = rise_onto_floor();
      shift_vertically(written, rise);
      const index_t T = features.extents()[0], J = features.extents()[1];
      Tensor<float, dynamic_shape<2>> contact({T, J});  // (T, J): the decoder's contact marks
      for (index_t t = 0; t < T; ++t)
        for (index_t j = 0; j < J; ++j) contact(t, j) = features(t, j, 12);
      bool refit = plant_contacts(written.positions, target.skeleton.parents, target.rest, target.slots.hard, contact).frames_changed > 0;
      // A lift can bring two bones close again (01_01 on the chicken: 0.4 % of frames): a second
      // round where it moved something.
      for (int round = 0; round < 2 && limbs_kept_apart(); ++round) {
        refit = true;
        if (lift_legs_onto_floor(written.positions, target.skeleton.parents, target.rest, target.slots.hard).frames_changed == 0) break;
      }
      if (refit) m = motion_from_positions(target.skeleton, target.frame, written, refit_ik);
      else raise_root(target.skeleton, m, target.frame, rise);
    } else {
      if (limbs_kept_apart()) {
        m = motion_from_positions(target.skeleton, target.frame, written, refit_ik);
        written.positions = positions_in_frame(target.skeleton, m, target.frame);
      }
      if (options.ground) raise_root(target.skeleton, m, target.frame, rise_onto_floor());
    }
    return Clip(target.skeleton, std::move(m), {}, tokens.caption);
  }

  /// A clip encoded and decoded on its own skeleton.
  Clip reconstruct(const Clip& clip, const DecodeOptions& options = {}) { return decode(encode(clip), Rig(clip), options); }
  /// A clip's motion on another skeleton (grounded, unless options say otherwise, to meet the
  /// floor as the clip does).
  Clip transfer(const Clip& clip, const Rig& rig, const DecodeOptions& options = {}) { return decode(encode(clip), rig, options); }
  /// How high above its floor a clip's lowest joint is in its median frame (normalized units).
  double floor_height_of(const Clip& clip) const {
    return median_lowest_height(samor::decode_features(clip.at(fps()).features).positions);
  }

  /// Part composition: the slots in `from_a` (part_slot_from_name) take a's tokens, the other
  /// slots b's, over the steps both have. Needs the 8 part slots.
  Tokens compose(const Tokens& a, const Tokens& b, const std::set<index_t>& from_a) const {
    if (parts() != part_slot_count)
      throw error("samor::Tokenizer::compose: the model has " + std::to_string(parts()) + " part tokens; composition needs the " +
                  std::to_string(part_slot_count) + " slots");
    check(a);
    check(b);
    for (index_t k : from_a)
      if (k < 0 || k >= parts()) throw error("samor::Tokenizer::compose: slot " + std::to_string(k) + " out of range");
    const index_t S = std::min(a.steps(), b.steps()), K = a.tokens(), Q = a.layers();
    Tokens out;
    out.codes = Tensor<index_t, dynamic_shape<3>>({S, K, Q});
    for (index_t t = 0; t < S; ++t)
      for (index_t k = 0; k < K; ++k)
        for (index_t q = 0; q < Q; ++q) out.codes(t, k, q) = from_a.count(k) ? a.codes(t, k, q) : b.codes(t, k, q);
    out.frames = std::min(a.frames, b.frames);
    out.fps = fps();
    out.caption = b.caption;
    out.floor_height = b.floor_height;  // the rest of the body is b's
    return out;
  }

 private:
  void check(const Tokens& t) const {
    const auto& cfg = config();
    if (t.codes.extents()[0] < 1) throw error("samor::Tokenizer: the tokens hold no steps");
    if (t.fps != fps())
      throw error("samor::Tokenizer: tokens at " + std::to_string(t.fps) + " fps, the tokenizer runs at " + std::to_string(fps()));
    if (cfg.per_joint_tokens() && t.source && t.tokens() != t.source->joints())
      throw shape_error("samor::Tokenizer: tokens " + shape_string(t.codes.extents()) + " for a source of " + std::to_string(t.source->joints()) +
                        " joints");
    if (!cfg.per_joint_tokens() && t.tokens() != cfg.parts)
      throw shape_error("samor::Tokenizer: tokens " + shape_string(t.codes.extents()) + " for a model of " + std::to_string(cfg.parts) + " parts");
    if (t.layers() != cfg.rvq_layers)
      throw shape_error("samor::Tokenizer: tokens " + shape_string(t.codes.extents()) + " for a model of " + std::to_string(cfg.rvq_layers) +
                        " residual layers");
    for (index_t i = 0; i < t.codes.size(); ++i)
      if (t.codes.data()[i] < 0 || t.codes.data()[i] >= cfg.codebook_size)
        throw error("samor::Tokenizer: code " + std::to_string(t.codes.data()[i]) + " outside the codebook of " +
                    std::to_string(cfg.codebook_size));
    if (t.frames < 1 || t.frames > t.steps() * cfg.downsample)
      throw error("samor::Tokenizer: " + std::to_string(t.frames) + " frames for " + std::to_string(t.steps()) + " steps of " +
                  std::to_string(cfg.downsample));
  }

  std::unique_ptr<model::PartTokenizer<float>> model_;
  data::FeatureStats stats_;
  std::filesystem::path file_;
  std::unique_ptr<model::ClipCodec<float>> codec_;
};

}  // namespace samor
