// SPDX-License-Identifier: MIT
#pragma once
// The part tokenizer's configuration: every width, count and loss weight, with the named
// configurations `tiny` (tests), `small` (learns something useful in minutes on 2 cores) and
// `reference` (DESIGN.md's benchmark configuration), and a JSON form stored with the model.
//
//   auto cfg = samor::model::TokenizerConfig::named("small");
//   cfg.parts = 1;                              // the K = 1 baseline
//   std::string text = samor::model::to_json(cfg);

#include <cmath>
#include <concepts>
#include <cstdint>
#include <string>
#include <type_traits>

#include <nlohmann/json.hpp>

#include <samor/core/error.hpp>
#include <samor/io/config_json.hpp>
#include <samor/core/shape.hpp>
#include <samor/tokenizer/anchor_pose.hpp>

namespace samor::model {

/// Everything that defines a tokenizer and how it is trained.
struct TokenizerConfig {
  std::string name = "small";
  // Widths and depths.
  index_t d_model = 64;
  index_t heads = 4;
  index_t ff_mult = 4;
  index_t encoder_blocks = 2;
  index_t decoder_blocks = 2;
  index_t downsample = 4;  // temporal factor: 1, 2 or 4 (stride-2 convolutions of kernel 4)
  // Tokens.
  index_t parts = 8;           // K part queries; 0 = per-joint tokens (no pooling; a baseline)
  index_t rvq_layers = 4;      // Q
  index_t codebook_size = 512; // codes per layer, one set shared by all parts and rigs
  double ema_decay = 0.99;
  double dead_code_threshold = 1.0;  // EMA count below which a code is reset from the batch
  double quantizer_dropout = 0.2;    // probability of using only the first n ~ U{1..Q} layers
  double commitment = 0.02;
  // Skeleton conditioning.
  bool use_names = true;
  double name_dropout = 0.3;      // probability that a whole skeleton's names become "unknown"
  index_t name_buckets = 4096;    // hashed word pieces and character trigrams
  index_t anchor_frequencies = 6; // sinusoidal frequencies of the rest-pose anchor
  // The pose the anchor reads (anchor_pose.hpp): "standing" (the rig's standing pose, the same
  // for every clip of a rig) or "first_frame" (each clip's frame 0); a configuration stored
  // before the field existed reads "first_frame", as it was trained.
  std::string anchor_pose = "standing";
  // Losses.
  double position_weight = 1.0;   // position + velocity term (normalized units)
  // Positions in the window's start frame, the root's facing and path integrated as decoding
  // does (model::trajectory_loss): penalizes the heading drift of long clips. Halved the zoo's
  // error in an A/B (docs/QUALITY.md); a configuration stored before the term existed reads 0.
  double trajectory_weight = 1.0;
  double attention_supervision = 0.5;  // lambda_att; 0 = off (a baseline)
  // Weight of the same slot labels on the decoder's inverse pooling: joint j of the target
  // attends to the part tokens as its own slot label says. 0 = off (DESIGN.md's method).
  double decoder_attention_supervision = 0.0;
  // The slot labels as an additive attention prior, log(label + 0.1), on the pooling (part k
  // over the joints) and on the inverse pooling (joint j over the part tokens), for the first
  // min(K, 8) tokens: a part starts out reading its slot's joints and a joint its slot's
  // token, on every rig, seen or not. false = off (DESIGN.md's method).
  bool slot_attention_prior = false;
  // Root-motion augmentation (data/root_augmentation.hpp): the share of training windows
  // whose root path is changed (speed scaled within [1/r, r], travel direction turned by up to
  // the heading range, up to the turn range added to every frame's facing change) while the
  // body's pose stays. Off by default: its effect on real rigs was mixed (docs/QUALITY.md);
  // the shipped model's fine-tune used 0.5. A configuration stored before the fields existed
  // reads 0 (off). RootAugmentation::validate checks the same ranges for direct callers.
  double root_augmentation = 0.0;
  double root_speed_range = 3.0;     // r >= 1
  double root_heading_range = 0.35;  // radians
  double root_turn_range = 0.03;     // radians per frame
  // Normalization: the std by which the 6D rotation features (root and joints) are divided is
  // at least this (data::compute_stats' rotation_std_floor; training_stats applies it). The
  // zoo's roots barely tilt, so without a floor a real root's tilt arrives tens of stds out of
  // range (docs/QUALITY.md). 0 = no floor beyond the usual 1e-4; a configuration stored before
  // the field existed reads 0, as it was trained.
  double rotation_std_floor = 0.0;
  // Training.
  index_t window = 64;  // frames per training window
  index_t batch = 16;
  // Each batch's windows from one of this many groups of rigs of about one size
  // (data::JointGroups): its skeletons pad to about the joints they have. 1: from all rigs.
  index_t joint_groups = 1;
  double lr = 1e-3;
  index_t warmup = 100;
  double grad_clip = 1.0;
  index_t fps = 20;

  /// Tokens per time step: parts, or 0 for per-joint tokens.
  bool per_joint_tokens() const noexcept { return parts == 0; }

  /// Throws samor::error naming the first invalid field.
  void validate() const {
    auto fail = [&](const std::string& why) { throw error("samor::model::TokenizerConfig '" + name + "': " + why); };
    if (d_model < 8) fail("d_model must be >= 8");
    if (heads < 1 || d_model % heads) fail("d_model must be divisible by heads");
    if (ff_mult < 1) fail("ff_mult must be >= 1");
    if (encoder_blocks < 0 || decoder_blocks < 0) fail("block counts must be >= 0");
    if (downsample != 1 && downsample != 2 && downsample != 4) fail("downsample must be 1, 2 or 4");
    if (parts < 0 || parts > 64) fail("parts must be in [0, 64]");
    if (rvq_layers < 1 || rvq_layers > 16) fail("rvq_layers must be in [1, 16]");
    if (codebook_size < 2) fail("codebook_size must be >= 2");
    if (!(ema_decay > 0 && ema_decay < 1)) fail("ema_decay must be in (0, 1)");
    if (!(quantizer_dropout >= 0 && quantizer_dropout <= 1)) fail("quantizer_dropout must be in [0, 1]");
    if (!(name_dropout >= 0 && name_dropout <= 1)) fail("name_dropout must be in [0, 1]");
    if (name_buckets < 8) fail("name_buckets must be >= 8");
    if (!is_anchor_pose_name(anchor_pose))
      fail("anchor_pose must be \"standing\" or \"first_frame\", found \"" + anchor_pose + "\"");
    if (window < 4 || window % downsample) fail("window must be >= 4 and a multiple of downsample");
    if (batch < 1) fail("batch must be >= 1");
    if (joint_groups < 1 || joint_groups > 1024) fail("joint_groups must be in [1, 1024]");
    if (!(lr >= 0) || !std::isfinite(lr)) fail("lr must be finite and >= 0 (0: only the codebooks' running means move)");
    if (!(position_weight >= 0) || !(trajectory_weight >= 0)) fail("position and trajectory weights must be >= 0");
    if (!(attention_supervision >= 0) || !(decoder_attention_supervision >= 0))
      fail("attention supervision weights must be >= 0");
    if (!(root_augmentation >= 0 && root_augmentation <= 1)) fail("root_augmentation must be in [0, 1]");
    if (!(root_speed_range >= 1 && root_speed_range <= 100)) fail("root_speed_range must be in [1, 100]");
    if (!(root_heading_range >= 0 && root_heading_range <= 3.15)) fail("root_heading_range must be in [0, pi]");
    if (!(root_turn_range >= 0 && root_turn_range <= 0.5)) fail("root_turn_range must be in [0, 0.5]");
    if (!(rotation_std_floor >= 0 && rotation_std_floor <= 10)) fail("rotation_std_floor must be in [0, 10]");
  }

  /// "tiny", "small" or "reference"; throws samor::error for another name.
  static TokenizerConfig named(const std::string& n) {
    TokenizerConfig c;
    c.name = n;
    if (n == "tiny") {
      c.d_model = 32;
      c.heads = 2;
      c.ff_mult = 2;
      c.encoder_blocks = 1;
      c.decoder_blocks = 1;
      c.codebook_size = 64;
      c.rvq_layers = 2;
      c.window = 16;
      c.batch = 8;
      c.name_buckets = 512;
      c.warmup = 10;
      c.lr = 2e-3;
    } else if (n == "small") {
      c.window = 32;  // defaults above otherwise
    } else if (n == "reference") {
      c.d_model = 128;
      c.encoder_blocks = 3;
      c.decoder_blocks = 3;
      c.window = 64;
      c.batch = 16;
      c.lr = 2e-4;
      c.warmup = 500;
    } else {
      throw error("samor::model::TokenizerConfig: unknown configuration '" + n +
                  "' (expected tiny, small or reference)");
    }
    return c;
  }
};


/// Visits every field once, in the order of its JSON form: ("name", c.name), ... (what
/// io::config_to_json writes and io::read_config_json reads).
template <class C, class F>
  requires std::same_as<std::remove_const_t<C>, TokenizerConfig>
void for_each_config_field(C& c, F&& visit) {
  visit("name", c.name); visit("d_model", c.d_model); visit("heads", c.heads); visit("ff_mult", c.ff_mult);
  visit("encoder_blocks", c.encoder_blocks); visit("decoder_blocks", c.decoder_blocks); visit("downsample", c.downsample);
  visit("parts", c.parts); visit("rvq_layers", c.rvq_layers); visit("codebook_size", c.codebook_size);
  visit("ema_decay", c.ema_decay); visit("dead_code_threshold", c.dead_code_threshold);
  visit("quantizer_dropout", c.quantizer_dropout); visit("commitment", c.commitment);
  visit("use_names", c.use_names); visit("name_dropout", c.name_dropout); visit("name_buckets", c.name_buckets);
  visit("anchor_frequencies", c.anchor_frequencies); visit("anchor_pose", c.anchor_pose);
  visit("position_weight", c.position_weight); visit("trajectory_weight", c.trajectory_weight);
  visit("attention_supervision", c.attention_supervision); visit("decoder_attention_supervision", c.decoder_attention_supervision);
  visit("slot_attention_prior", c.slot_attention_prior);
  visit("root_augmentation", c.root_augmentation); visit("root_speed_range", c.root_speed_range);
  visit("root_heading_range", c.root_heading_range); visit("root_turn_range", c.root_turn_range);
  visit("rotation_std_floor", c.rotation_std_floor);
  visit("window", c.window); visit("batch", c.batch); visit("joint_groups", c.joint_groups); visit("lr", c.lr);
  visit("warmup", c.warmup); visit("grad_clip", c.grad_clip); visit("fps", c.fps);
}

/// The configuration as a JSON object string.
inline std::string to_json(const TokenizerConfig& c) { return io::config_to_json(c, "samor.tokenizer_config"); }

/// The fields of the architecture (what the weights' shapes and the forward pass depend on) in
/// which two configurations differ, as config_differences writes them; empty when a model of
/// one can start from the weights of the other (fine-tuning with other losses or schedule).
inline std::string architecture_differences(const TokenizerConfig& a, const TokenizerConfig& b) {
  auto arch = [](const TokenizerConfig& c) {
    nlohmann::ordered_json j;
#define SAMOR_ARCH_FIELD(f) j[#f] = c.f;
    SAMOR_ARCH_FIELD(d_model) SAMOR_ARCH_FIELD(heads) SAMOR_ARCH_FIELD(ff_mult) SAMOR_ARCH_FIELD(encoder_blocks)
    SAMOR_ARCH_FIELD(decoder_blocks) SAMOR_ARCH_FIELD(downsample) SAMOR_ARCH_FIELD(parts) SAMOR_ARCH_FIELD(rvq_layers)
    SAMOR_ARCH_FIELD(codebook_size) SAMOR_ARCH_FIELD(use_names) SAMOR_ARCH_FIELD(name_buckets)
    SAMOR_ARCH_FIELD(anchor_frequencies) SAMOR_ARCH_FIELD(anchor_pose) SAMOR_ARCH_FIELD(slot_attention_prior)
    SAMOR_ARCH_FIELD(fps)
#undef SAMOR_ARCH_FIELD
    return j.dump();
  };
  return io::config_differences(arch(a), arch(b));
}

/// Parses to_json's string (missing fields keep their defaults). Throws samor::parse_error.
inline TokenizerConfig config_from_json(const std::string& text) {
  TokenizerConfig c;
  c.trajectory_weight = 0;        // absent: the model was trained before the term existed
  c.anchor_pose = "first_frame";  // absent: trained before the standing anchor existed
  io::read_config_json(c, text, "samor.tokenizer_config", "samor::model::config_from_json");
  c.validate();
  return c;
}

}  // namespace samor::model
