// SPDX-License-Identifier: MIT
#pragma once
// The SAMoR part tokenizer (stage 1 of DESIGN.md): an RVQ-VAE that turns motion of any
// skeleton into K part tokens per (downsampled) time step, and decodes tokens on any
// target skeleton. Shapes: B clips, T frames, T' = T / downsample, J joints (padded, with a
// mask), d width, K parts, Q residual layers.
//
//   encoder: features (B, T, J, 13) -> linear + skeleton encoding -> temporal downsampling
//            per joint -> + time embedding -> L graph blocks (spatial attention with graph
//            bias and mask, temporal attention, feed-forward)
//   pooling: K learned queries cross-attend to the J joints of each step -> (B, T', K, d)
//   RVQ:     one shared codebook set -> codes (B, T', K, Q), straight-through values
//   decoder: the target skeleton's joint encodings (+ time) cross-attend to the K tokens
//            (+ part embedding) -> L graph blocks on the target -> temporal upsampling ->
//            layer norm -> head -> features (B, T, J', 13)
//
// With parts = 0 the tokens are the joints themselves (no pooling): the per-joint
// baseline, whose decoder attends to the source's joint tokens instead of K parts.
//
// Each stage is a module of its own, its parameter names from its structure: encoder
// (TokenizerEncoder), pool (PartPooling), prequant (TokenProjection), rvq (ResidualVQ's
// buffers), decoder (TokenizerDecoder).

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/data/batch.hpp>
#include <samor/data/padding_groups.hpp>
#include <samor/data/stats.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/tokenizer/part_pooling.hpp>
#include <samor/tokenizer/rvq.hpp>
#include <samor/tokenizer/skeleton_encoding.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/tokenizer/token_projection.hpp>
#include <samor/tokenizer/tokenizer_decoder.hpp>
#include <samor/tokenizer/tokenizer_encoder.hpp>
#include <samor/tokenizer/tokenizer_losses.hpp>
#include <samor/tokenizer/trajectory_loss.hpp>
#include <samor/nn/attention.hpp>
#include <samor/nn/layers.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// What the encoder hands to the quantizer.
template <class T>
struct Encoded {
  Var<T, 3> tokens;  // (B T', K, d), or (B T', J, d) for per-joint tokens
  Var<T, 4> probs;   // pooling attention (B T', H, K, J); empty for per-joint tokens
  index_t steps = 0; // T'
};

template <class T>
class PartTokenizer {
 public:
  /// A new tokenizer, its layers drawn from `seed` (encoder, pooling, projection, codebooks,
  /// decoder, then the pooling queries and part embeddings).
  explicit PartTokenizer(const TokenizerConfig& config, std::uint64_t seed = 1)
      : cfg_((config.validate(), config)), init_rng_(seed), rng_(seed ^ 0x5eed5eed5eedULL), encoder_(init_rng_, cfg_),
        pooling_(init_rng_, cfg_.d_model, cfg_.heads), prequant_(init_rng_, cfg_.d_model),
        rvq_(init_rng_, cfg_.rvq_layers, cfg_.codebook_size, cfg_.d_model, cfg_.ema_decay, cfg_.dead_code_threshold),
        decoder_(init_rng_, cfg_) {
    const index_t K = std::max<index_t>(cfg_.parts, 1);
    pooling_.init_queries(init_rng_, K, cfg_.d_model);
    decoder_.init_part_embedding(init_rng_, K, cfg_.d_model);
  }

  const TokenizerConfig& config() const noexcept { return cfg_; }
  ResidualVQ<T>& quantizer() noexcept { return rvq_; }
  const ResidualVQ<T>& quantizer() const noexcept { return rvq_; }
  TokenizerEncoder<T>& encoder() noexcept { return encoder_; }
  PartPooling<T>& pooling() noexcept { return pooling_; }
  TokenizerDecoder<T>& decoder() noexcept { return decoder_; }
  /// The generator behind name dropout, quantizer dropout and code resets.
  Rng& rng() noexcept { return rng_; }
  const Rng& rng() const noexcept { return rng_; }

  /// Encoder and pooling: x (B, T, J, 13) normalized features of the `src` skeletons. job
  /// (training only): the processes whose batches together are the step's batch; name
  /// dropout is drawn for the whole batch, so every process's generator stays in step.
  Encoded<T> encode(Tape<T>& tape, const Var<T, 4>& x, const SkeletonInputs& src, bool training,
                    Collective& job = single_process()) {
    check_inputs(x.extents(), src, "encode");
    return encode_dropped(tape, x, src, name_dropout(x.extents()[0], training, job));
  }

  /// Quantizes tokens (N, K, d) -> (values (N K, d) straight-through, codes (N K, Q), commitment).
  /// job (training only): as for encode; the codebook's statistics are the job's.
  Quantized<T> quantize(Tape<T>& tape, const Var<T, 3>& tokens, bool training, Collective& job = single_process()) {
    const auto e = tokens.extents();
    return rvq_(tape, reshape(tokens, extents_t<2>{e[0] * e[1], e[2]}), training, cfg_.quantizer_dropout, rng_, job);
  }

  /// Decoder: token values (B T', K, d) (or (B T', Jsrc, d) per joint, with `src` the source
  /// skeletons) on the `dst` skeletons -> features (B, T' downsample, Jdst, 13).
  /// unpool_probs, if given, receives the inverse pooling's attention (B T', H, Jdst, K).
  Var<T, 4> decode(Tape<T>& tape, const Var<T, 3>& values, const SkeletonInputs& dst, index_t steps,
                   const SkeletonInputs* src = nullptr, Var<T, 4>* unpool_probs = nullptr) {
    const index_t B = dst.size(), d = cfg_.d_model;
    const auto ev = values.extents();
    if (ev[0] != B * steps || ev[2] != d)
      throw shape_error("samor::model::PartTokenizer::decode: token values " + shape_string(ev) + " for " +
                        std::to_string(B) + " target skeletons and " + std::to_string(steps) + " steps");
    Var<T, 3> memory;
    Tensor<std::uint8_t, dynamic_shape<2>> memory_mask;
    if (cfg_.per_joint_tokens()) {
      if (!src || src->size() != B || src->max_joints() != ev[1])
        throw shape_error("samor::model::PartTokenizer::decode: per-joint tokens need the source skeletons");
      const std::vector<bool> none(static_cast<std::size_t>(B));
      auto src_cond = reshape(encoder_.skeleton(tape, *src, none), extents_t<4>{B, 1, ev[1], d});
      memory = reshape(reshape(values, extents_t<4>{B, steps, ev[1], d}) + src_cond, extents_t<3>{B * steps, ev[1], d});
      memory_mask = repeat_mask(src->joint_mask, steps);
    } else {
      if (ev[1] != cfg_.parts)
        throw shape_error("samor::model::PartTokenizer::decode: " + std::to_string(ev[1]) + " tokens per step, the model has " +
                          std::to_string(cfg_.parts) + " parts");
      memory = decoder_.part_memory(tape, values);
    }
    const auto prior = uses_slot_prior() ? slot_prior(tape, dst, true) : Var<T, 4>();  // (B, H, J, K)
    return decoder_(tape, memory, dst, steps, uses_slot_prior() ? &prior : nullptr,
                    cfg_.per_joint_tokens() ? &memory_mask : nullptr, unpool_probs);  // (B, T, J, 13)
  }

  /// How losses() lays out a batch of rigs of different sizes: its windows sorted by joint
  /// count and cut into up to this many runs (data::plan_padding_groups), each encoded and
  /// decoded padded only to its own largest rig, while the quantizer and every loss mean still
  /// run over the whole batch in its own order: the terms and gradients are those of the one
  /// padded batch up to float rounding, at about 1.1 padded rows per real one instead of 1.76
  /// (the main job's batches). 1: the whole batch padded to its largest rig. Per-joint tokens
  /// always take one run (their tokens are the joints). Throws samor::error below 1.
  void set_padding_groups(index_t groups) {
    if (groups < 1) throw error("samor::model::PartTokenizer::set_padding_groups: groups must be >= 1, got " + std::to_string(groups));
    padding_groups_ = groups;
  }
  index_t padding_groups() const noexcept { return padding_groups_; }

  /// One training (or validation) pass over a normalized batch: reconstruction on the
  /// batch's own skeletons and every loss term. stats: the normalization (for the position
  /// and velocity terms in normalized units). The batch is encoded and decoded in runs of
  /// rigs of about one size (set_padding_groups); `prediction` is the whole batch's, in its
  /// order, padded as the batch is.
  ///
  /// Data-parallel training: with `job` of several processes (training only), `batch` is this
  /// process's share of the step's batch and every term is this share's part of the mean
  /// over the whole batch (the denominators are the job's), so the terms, and their
  /// gradients, summed over the job are those of one process holding the whole batch.
  TokenizerLosses<T> losses(Tape<T>& tape, const data::Batch& batch, const data::FeatureStats& stats, bool training,
                            Collective& job = single_process()) {
    Collective& share = training ? job : single_process();
    const auto e = batch.features.extents();
    const index_t B = e[0], Tn = e[1], J = e[2];
    check_inputs(e, skeleton_shape_of(batch), "losses");
    // Runs of rigs of about one size, or the batch as it is.
    const data::PaddingGroups plan = cfg_.per_joint_tokens() || padding_groups_ == 1
                                         ? data::PaddingGroups{}
                                         : data::plan_padding_groups(batch.joint_counts, padding_groups_);
    const bool split = plan.count() > 1;
    const index_t G = split ? plan.count() : 1;
    std::vector<data::Batch> picked;  // the runs' batches, when split
    if (split)
      for (index_t g = 0; g < G; ++g) picked.push_back(data::select_items(batch, plan.items(g)));
    auto run_batch = [&](index_t g) -> const data::Batch& { return split ? picked[static_cast<std::size_t>(g)] : batch; };

    struct Run {
      SkeletonInputs src;
      Var<T, 4> x, pred, unpool_probs;  // (Bg, T, Jg, 13); unpool_probs (Bg T', H, Jg, K)
      Encoded<T> enc;
    };
    std::vector<Run> runs(static_cast<std::size_t>(G));
    const std::vector<bool> dropped = name_dropout(B, training, share);
    for (index_t g = 0; g < G; ++g) {
      Run& r = runs[static_cast<std::size_t>(g)];
      r.src = skeleton_inputs(run_batch(g));
      // (Bg, T, Jg, 13): the caller's batch is borrowed; a run's, which dies with this call, copied.
      r.x = split ? tape.constant(run_batch(g).features) : tape.input(batch.features);
      std::vector<bool> drop = dropped;
      if (split) {
        drop.clear();
        for (index_t i : plan.items(g)) drop.push_back(dropped[static_cast<std::size_t>(i)]);
      }
      r.enc = encode_dropped(tape, r.x, r.src, drop);
    }
    const index_t Ts = runs[0].enc.steps;
    // The quantizer sees the whole batch's tokens in its own order.
    Var<T, 3> tokens = runs[0].enc.tokens;  // (B T', K, d)
    if (split) {
      std::vector<Var<T, 3>> parts;
      for (const Run& r : runs) parts.push_back(r.enc.tokens);
      tokens = index_select(concat(parts, 0), 0, step_rows(plan.positions(), Ts));
    }
    auto qz = quantize(tape, tokens, training, share);
    auto values = reshape(qz.values, tokens.extents());  // (B T', K, d), batch order
    const auto sorted_values = split ? index_select(values, 0, step_rows(plan.order, Ts)) : values;
    const bool supervise_parts = !cfg_.per_joint_tokens() && cfg_.parts > 1;
    const bool supervise = cfg_.attention_supervision > 0 && supervise_parts;
    const bool supervise_decoder = cfg_.decoder_attention_supervision > 0 && supervise_parts;
    for (index_t g = 0; g < G; ++g) {
      Run& r = runs[static_cast<std::size_t>(g)];
      const auto v = split ? slice(sorted_values, 0, plan.bounds[static_cast<std::size_t>(g)] * Ts,
                                   plan.bounds[static_cast<std::size_t>(g) + 1] * Ts)
                           : values;
      r.pred = decode(tape, v, r.src, Ts, &r.src, supervise_decoder ? &r.unpool_probs : nullptr);
    }
    TokenizerLosses<T> out;
    out.prediction = split ? batch_order_prediction(tape, runs, plan, J) : runs[0].pred;
    out.quantizer = qz.stats;
    // The denominators of the means: real joints, windows, slot labels of the pooling and of
    // the inverse pooling, over the whole batch (the job's).
    std::vector<SlotLabels<T>> pool_labels(static_cast<std::size_t>(G)), unpool_labels(static_cast<std::size_t>(G));
    double totals[4] = {0, static_cast<double>(B), 0, 0};
    for (index_t b = 0; b < B; ++b) totals[0] += static_cast<double>(batch.joint_counts[static_cast<std::size_t>(b)]);
    for (index_t g = 0; g < G; ++g) {
      const Run& r = runs[static_cast<std::size_t>(g)];
      const index_t Jg = r.src.max_joints();
      if (supervise) pool_labels[static_cast<std::size_t>(g)] = pooling_slot_labels<T>(r.src, cfg_.parts, Jg);
      if (supervise_decoder) unpool_labels[static_cast<std::size_t>(g)] = unpooling_slot_labels<T>(r.src, Jg, cfg_.parts);
      totals[2] += static_cast<double>(pool_labels[static_cast<std::size_t>(g)].rows);
      totals[3] += static_cast<double>(unpool_labels[static_cast<std::size_t>(g)].rows);
    }
    if (share.size() > 1) share.sum(totals, 4);
    const double real_total = totals[0], body_total = totals[0] - totals[1];
    // Each run's part of every mean: its sums over the whole batch's denominators.
    Var<T, 0> rec, pos, vel, traj, att, datt;
    // The first run's term starts each sum.
    auto add = [](Var<T, 0>& sum, const Var<T, 0>& term) { sum = sum.id() >= 0 ? sum + term : term; };
    for (index_t g = 0; g < G; ++g) {
      Run& r = runs[static_cast<std::size_t>(g)];
      const data::Batch& rb = run_batch(g);
      const index_t Bg = rb.size(), Jg = rb.max_joints();
      // Reconstruction: Smooth-L1 on normalized features over real joints.
      Tensor<T, dynamic_shape<4>> real({Bg, 1, Jg, 1}), body({Bg, 1, Jg, 1});
      for (index_t b = 0; b < Bg; ++b)
        for (index_t j = 0; j < rb.joint_counts[static_cast<std::size_t>(b)]; ++j) {
          real(b, 0, j, 0) = T(1);
          body(b, 0, j, 0) = j > 0 ? T(1) : T(0);
        }
      auto m = tape.constant(real);  // constant: a copy (the local dies before backward)
      const double rows = static_cast<double>(Bg * Jg);
      add(rec, smooth_l1_loss(r.pred * m, r.x * m) * static_cast<T>(rows / std::max(real_total, 1.0)));
      const T body_fill = static_cast<T>(rows / std::max(body_total, 1.0));
      if (cfg_.position_weight > 0) {
        auto [p, q] = joint_position_losses(tape, r.pred, r.x, body, stats, body_fill);
        add(pos, p);
        add(vel, q);
      }
      if (cfg_.trajectory_weight > 0 && Tn > 1) add(traj, trajectory_loss(tape, r.pred, r.x, body, stats) * body_fill);
      if (supervise) add(att, label_kl_divergence(tape, r.enc.probs, pool_labels[static_cast<std::size_t>(g)].target, totals[2], Ts));
      if (supervise_decoder)
        add(datt, label_kl_divergence(tape, r.unpool_probs, unpool_labels[static_cast<std::size_t>(g)].target, totals[3], Ts));
    }
    Var<T, 0> total = rec;
    out.reconstruction = rec.item();
    if (cfg_.position_weight > 0) {
      out.position = pos.item();
      out.velocity = vel.item();
      total = total + (pos + vel) * static_cast<T>(cfg_.position_weight);
    }
    if (traj.id() >= 0) {
      out.trajectory = traj.item();
      total = total + traj * static_cast<T>(cfg_.trajectory_weight);
    }
    out.commitment = qz.commitment.item();
    total = total + qz.commitment * static_cast<T>(cfg_.commitment);
    if (supervise) {
      out.attention = att.item();
      total = total + att * static_cast<T>(cfg_.attention_supervision);
    }
    if (supervise_decoder) {
      out.decoder_attention = datt.item();
      total = total + datt * static_cast<T>(cfg_.decoder_attention_supervision);
    }
    out.total = total;
    return out;
  }

  /// Topology-agnostic attention supervision: cross-entropy between the pooling attention
  /// of part k (mean over heads) and slot k's soft labels normalized over the joints, for
  /// k < min(K, 8) and the slots each rig has, less the labels' entropy (so the KL
  /// divergence: 0 when the attention matches). probs (B T', H, K, J).
  Var<T, 0> attention_supervision(Tape<T>& tape, const Var<T, 4>& probs, const SkeletonInputs& src, index_t steps) {
    const auto labels = pooling_slot_labels<T>(src, probs.extents()[2], probs.extents()[3]);
    return label_kl_divergence(tape, probs, labels.target, static_cast<double>(labels.rows), steps);
  }

  /// The same labels read the other way, on the decoder's inverse pooling: cross-entropy
  /// (less the labels' entropy) between the attention of joint j over the part tokens (mean
  /// over heads) and j's slot label over the first min(K, 8) tokens, for the real joints
  /// with a label. probs (B T', H, J, K).
  Var<T, 0> decoder_attention_supervision(Tape<T>& tape, const Var<T, 4>& probs, const SkeletonInputs& dst,
                                          index_t steps) {
    const auto labels = unpooling_slot_labels<T>(dst, probs.extents()[2], probs.extents()[3]);
    return label_kl_divergence(tape, probs, labels.target, static_cast<double>(labels.rows), steps);
  }

  /// Inference: codes (B, T', tokens, Q) of normalized features x (B, T, J, 13).
  Tensor<index_t, dynamic_shape<4>> encode_codes(const Tensor<float, dynamic_shape<4>>& x, const SkeletonInputs& src) {
    NoGrad ng;
    Tape<T> tape;
    auto enc = encode(tape, tape.input(x), src, false);
    auto qz = quantize(tape, enc.tokens, false);
    const auto e = enc.tokens.extents();
    const index_t B = x.extents()[0];
    Tensor<index_t, dynamic_shape<4>> codes({B, enc.steps, e[1], cfg_.rvq_layers});
    std::copy_n(qz.codes.data(), qz.codes.size(), codes.data());
    return codes;
  }

  /// Inference: features (B, T' downsample, Jdst, 13) from codes (B, T', tokens, Q) on `dst`
  /// (`src`: the source skeletons, needed for per-joint tokens).
  Tensor<float, dynamic_shape<4>> decode_codes(const Tensor<index_t, dynamic_shape<4>>& codes, const SkeletonInputs& dst,
                                               const SkeletonInputs* src = nullptr) {
    NoGrad ng;
    Tape<T> tape;
    const auto e = codes.extents();
    const index_t B = e[0], steps = e[1], tokens = e[2];
    const Tensor<index_t, dynamic_shape<2>> flat = reshape(codes, extents_t<2>{B * steps * tokens, e[3]});
    auto values = tape.constant(reshape(rvq_.lookup(flat), extents_t<3>{B * steps, tokens, cfg_.d_model}));
    auto out = decode(tape, values, dst, steps, src);
    return out.value().eval();
  }

  /// Inference: x (B, T, J, 13) encoded and decoded on its own skeletons with the continuous
  /// tokens, skipping the codebook: what the reconstruction would be without quantization.
  Tensor<float, dynamic_shape<4>> reconstruct_unquantized(const Tensor<float, dynamic_shape<4>>& x, const SkeletonInputs& src) {
    NoGrad ng;
    Tape<T> tape;
    auto enc = encode(tape, tape.input(x), src, false);
    return decode(tape, enc.tokens, src, enc.steps, &src).value().eval();
  }

  /// Inference: the pooling attention (B T', K, J) averaged over heads, for inspection.
  Tensor<float, dynamic_shape<3>> pooling_attention(const Tensor<float, dynamic_shape<4>>& x, const SkeletonInputs& src) {
    NoGrad ng;
    Tape<T> tape;
    auto enc = encode(tape, tape.input(x), src, false);
    if (cfg_.per_joint_tokens()) throw error("samor::model::PartTokenizer: per-joint tokens have no pooling attention");
    return mean(enc.probs.value(), 1).eval();
  }

  /// Inference: the decoder's inverse-pooling attention (B T', J, K) averaged over heads when
  /// the codes of x (B, T, J, 13) are decoded on their own skeletons: which part token each
  /// joint reads.
  Tensor<float, dynamic_shape<3>> unpooling_attention(const Tensor<float, dynamic_shape<4>>& x, const SkeletonInputs& src) {
    NoGrad ng;
    Tape<T> tape;
    if (cfg_.per_joint_tokens()) throw error("samor::model::PartTokenizer: per-joint tokens have no part tokens to read");
    auto enc = encode(tape, tape.input(x), src, false);
    auto qz = quantize(tape, enc.tokens, false);
    Var<T, 4> probs;
    decode(tape, reshape(qz.values, enc.tokens.extents()), src, enc.steps, &src, &probs);
    return mean(probs.value(), 1).eval();
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    encoder_.for_each_parameter(join_name(prefix, "encoder"), f);
    if (!cfg_.per_joint_tokens()) {
      pooling_.for_each_parameter(join_name(prefix, "pool"), f);
      // Ahead of the projection, where checkpoints hold it: a tokenizer's identity hashes its
      // tensors in file order (tokenizer_identity), and a generator records that identity.
      decoder_.for_each_part_embedding(join_name(prefix, "decoder"), f);
    }
    prequant_.for_each_parameter(join_name(prefix, "prequant"), f);
    decoder_.for_each_parameter(join_name(prefix, "decoder"), f);
  }

  /// Non-trained state (the quantizer's codebooks and EMA statistics).
  template <class F>
  void for_each_buffer(const std::string& prefix, F&& f) {
    rvq_.for_each_buffer(nn::join_name(prefix, "rvq"), f);
  }

 private:
  // The slot labels of skeletons s as an attention bias, one per skeleton shared by its
  // frames and heads: (B, H, K, J) for the pooling (parts over joints), or (B, H, J, K) for
  // the inverse pooling (joints_query: joints over parts); log(label + 0.1) for the first
  // min(K, 8) tokens, 0 beyond. A slot a rig lacks has the same bias on every joint, so it
  // changes nothing there. Used when the configuration asks for it and has part tokens.
  bool uses_slot_prior() const noexcept { return cfg_.slot_attention_prior && cfg_.parts > 1; }
  Var<T, 4> slot_prior(Tape<T>& tape, const SkeletonInputs& s, bool joints_query) const {
    const index_t B = s.size(), J = s.max_joints(), K = cfg_.parts, H = cfg_.heads;
    const index_t slots = std::min<index_t>(K, part_slot_count);
    Tensor<T, dynamic_shape<4>> bias(joints_query ? extents_t<4>{B, H, J, K} : extents_t<4>{B, H, K, J});
    for (index_t b = 0; b < B; ++b)
      for (index_t j = 0; j < s.joint_counts[static_cast<std::size_t>(b)]; ++j)
        for (index_t k = 0; k < slots; ++k) {
          const T v = static_cast<T>(std::log(s.part_labels(b, j, k) + 0.1));
          for (index_t h = 0; h < H; ++h) (joints_query ? bias(b, h, j, k) : bias(b, h, k, j)) = v;
        }
    return tape.constant(std::move(bias));
  }

  // Features (B, T, J, 13) of B skeletons of up to J joints, T a multiple of the downsampling.
  struct SkeletonShape {
    index_t size, max_joints;
  };
  static SkeletonShape skeleton_shape_of(const data::Batch& b) { return {static_cast<index_t>(b.joint_counts.size()), b.max_joints()}; }
  static SkeletonShape skeleton_shape_of(const SkeletonInputs& s) { return {s.size(), s.max_joints()}; }
  void check_inputs(const extents_t<4>& e, const SkeletonInputs& s, const char* what) const {
    check_inputs(e, skeleton_shape_of(s), what);
  }
  void check_inputs(const extents_t<4>& e, SkeletonShape s, const char* what) const {
    if (e[3] != feature_dim || e[0] != s.size || e[2] != s.max_joints)
      throw shape_error(std::string("samor::model::PartTokenizer::") + what + ": features " + shape_string(e) +
                        " do not match " + std::to_string(s.size) + " skeletons of up to " +
                        std::to_string(s.max_joints) + " joints (expected (B, T, J, 13))");
    if (e[1] % cfg_.downsample)
      throw shape_error(std::string("samor::model::PartTokenizer::") + what + ": " + std::to_string(e[1]) +
                        " frames is not a multiple of the downsampling factor " + std::to_string(cfg_.downsample));
  }

  // Which of B windows lose their joint names this pass (training with names only): drawn for
  // the job's whole batch, this process's share kept, so every process's generator stays in step.
  std::vector<bool> name_dropout(index_t B, bool training, Collective& job) {
    std::vector<bool> dropped(static_cast<std::size_t>(B));
    if (training && cfg_.use_names) {
      const auto share = job.share(B);  // this batch's windows in the job's batch
      for (long long b = 0; b < share.total; ++b) {
        const bool drop = rng_.uniform() < cfg_.name_dropout;
        if (b >= share.offset && b < share.offset + B) dropped[static_cast<std::size_t>(b - share.offset)] = drop;
      }
    }
    return dropped;
  }

  // encode() once the names to drop are drawn: x (B, T, J, 13) -> tokens (B T', K, d).
  Encoded<T> encode_dropped(Tape<T>& tape, const Var<T, 4>& x, const SkeletonInputs& src, const std::vector<bool>& dropped) {
    const auto e = x.extents();
    const index_t B = e[0], Tn = e[1], J = e[2], d = cfg_.d_model;
    check_inputs(e, src, "encode");
    const index_t Ts = Tn / cfg_.downsample;
    const auto mask = repeat_mask(src.joint_mask, Ts);              // (B T', J)
    auto h = encoder_(tape, x, src, dropped, mask);                 // (B, T', J, d)
    auto joints = reshape(h, extents_t<3>{B * Ts, J, d});
    Encoded<T> out;
    out.steps = Ts;
    if (cfg_.per_joint_tokens()) {
      out.tokens = prequant_(tape, joints);
      return out;
    }
    const auto prior = uses_slot_prior() ? slot_prior(tape, src, false) : Var<T, 4>();  // (B, H, K, J)
    out.tokens = prequant_(tape, pooling_(tape, joints, uses_slot_prior() ? &prior : nullptr, &mask, &out.probs));  // (B T', K, d)
    return out;
  }

  // Rows items[i] * steps + t for i, t: the (B T', ...) rows of those batch items, in that order.
  static Tensor<index_t, dynamic_shape<1>> step_rows(const std::vector<index_t>& items, index_t steps) {
    Tensor<index_t, dynamic_shape<1>> rows({static_cast<index_t>(items.size()) * steps});
    for (std::size_t i = 0; i < items.size(); ++i)
      for (index_t t = 0; t < steps; ++t) rows(static_cast<index_t>(i) * steps + t) = items[i] * steps + t;
    return rows;
  }

  // The runs' predictions (Bg, T, Jg, 13) as the batch's (B, T, J, 13): padded with zeros to J,
  // in the batch's order.
  template <class Run>
  static Var<T, 4> batch_order_prediction(Tape<T>& tape, const std::vector<Run>& runs, const data::PaddingGroups& plan,
                                          index_t J) {
    std::vector<Var<T, 4>> parts;
    for (const Run& r : runs) {
      const auto e = r.pred.extents();
      if (e[2] == J) {
        parts.push_back(r.pred);
      } else {
        auto zeros = tape.constant(Tensor<T, dynamic_shape<4>>({e[0], e[1], J - e[2], e[3]}));
        parts.push_back(concat(std::vector<Var<T, 4>>{r.pred, zeros}, 2));
      }
    }
    const auto pos = plan.positions();
    Tensor<index_t, dynamic_shape<1>> rows({static_cast<index_t>(pos.size())});
    std::copy(pos.begin(), pos.end(), rows.data());
    return index_select(concat(parts, 0), 0, rows);
  }
  TokenizerConfig cfg_;
  Rng init_rng_, rng_;
  TokenizerEncoder<T> encoder_;
  PartPooling<T> pooling_;  // unused by per-joint tokens
  TokenProjection<T> prequant_;
  ResidualVQ<T> rvq_;
  TokenizerDecoder<T> decoder_;
  index_t padding_groups_ = 4;  // set_padding_groups
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class PartTokenizer<float>);

}  // namespace samor::model
