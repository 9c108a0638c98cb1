// SPDX-License-Identifier: MIT
#pragma once
// The MaskGIT generator (stage 2 of DESIGN.md) over a tokenizer's codes: S steps x K part
// tokens x Q residual layers per clip.
//
//   text:      the built-in TextEncoder (trained with the generator) or precomputed vectors
//   skeleton:  SkeletonPool of the target rig
//   base:      TokenTransformer over layer-0 codes with [MASK] tokens -> logits of layer 0
//   residual:  TokenTransformer over the sum of the embeddings of layers 0 .. q-1 plus a layer
//              embedding -> logits of layer q (as MoMask)
//   retrieval: a motion embedding of layer-0 codes and a text embedding in one space,
//              trained with InfoNCE (the evaluation's R-precision reads it)
//
// Training (losses): the masking noise of generator/masking_noise.hpp (masked or replaced
// base tokens, whole part slots, a residual layer per sample, dropped conditions), then
// cross-entropy on the masked positions, the residual stage's on layer q given the true lower
// layers, and the retrieval term.

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/collective.hpp>
#include <samor/core/random.hpp>
#include <samor/data/batch.hpp>
#include <samor/generator/generator_batch.hpp>
#include <samor/generator/generator_config.hpp>
#include <samor/generator/mask_schedule.hpp>
#include <samor/generator/masking_noise.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/generator/skeleton_pool.hpp>
#include <samor/generator/text_encoder.hpp>
#include <samor/generator/token_transformer.hpp>
#include <samor/nn/layers.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// What one pass computed.
template <class T>
struct GeneratorLosses {
  Var<T, 0> total;
  double base = 0, residual = 0, contrastive = 0;
  double base_accuracy = 0, residual_accuracy = 0;  // argmax = target on the predicted positions
  index_t masked = 0;                               // base-stage targets
};

template <class T>
class MaskGenerator {
 public:
  explicit MaskGenerator(const GeneratorConfig& config, std::uint64_t seed = 1)
      : cfg_((config.validate(), config)), init_rng_(seed), rng_(seed ^ 0x6e6e6e6e6eULL),
        skeleton_(init_rng_, cfg_.d_model, 2048, anchor_pose_named(cfg_.anchor_pose)),
        base_embed_({cfg_.codebook_size + 1, cfg_.d_model}),
        residual_embed_({std::max<index_t>(1, cfg_.rvq_layers) * cfg_.codebook_size, cfg_.d_model}),
        layer_embed_({cfg_.rvq_layers, cfg_.d_model}),
        base_(init_rng_, cfg_.d_model, cfg_.heads, cfg_.ff_mult, cfg_.layers, cfg_.parts, cfg_.text_width(),
              cfg_.codebook_size, cfg_.dropout),
        residual_(init_rng_, cfg_.d_model, cfg_.heads, cfg_.ff_mult, cfg_.residual_layers, cfg_.parts, cfg_.text_width(),
                  cfg_.codebook_size, cfg_.dropout),
        motion_embed_({cfg_.codebook_size, cfg_.embed_dim}),
        motion_proj_(init_rng_, cfg_.parts * cfg_.embed_dim, cfg_.embed_dim),
        text_proj_(init_rng_, cfg_.text_width(), cfg_.embed_dim) {
    if (cfg_.builtin_text())
      text_.push_back(TextEncoder<T>(init_rng_, cfg_.text_buckets, cfg_.d_model, cfg_.heads, cfg_.text_layers, cfg_.ff_mult,
                                     cfg_.max_words));
    for (auto* p : {&base_embed_, &residual_embed_, &layer_embed_, &motion_embed_}) {
      fill_normal(p->value, init_rng_, 0.0, 0.5);
      p->zero_grad();
    }
  }

  const GeneratorConfig& config() const noexcept { return cfg_; }
  /// The generator behind training noise and condition dropout.
  Rng& rng() noexcept { return rng_; }
  const Rng& rng() const noexcept { return rng_; }
  /// The states of every dropout layer's generator, in a fixed order (checkpoints save them).
  std::vector<Rng::state_type> dropout_states() const {
    std::vector<Rng::state_type> out;
    for_each_dropout(*this, [&](const auto& d) { out.push_back(d.rng.state()); });
    return out;
  }
  void set_dropout_states(const std::vector<Rng::state_type>& states) {
    std::size_t i = 0;
    for_each_dropout(*this, [&](auto& d) {
      if (i < states.size()) d.rng.set_state(states[i]);
      ++i;
    });
  }

  /// Text vectors (B, E): the built-in encoder of the captions, or the precomputed rows.
  Var<T, 2> text_vectors(Tape<T>& tape, const std::vector<std::string>& captions, const Tensor<float, dynamic_shape<2>>& precomputed) {
    if (cfg_.builtin_text()) return text_.front()(tape, captions);
    if (precomputed.extents()[0] != static_cast<index_t>(captions.size()) || precomputed.extents()[1] != cfg_.text_dim)
      throw shape_error("samor::model::MaskGenerator: precomputed text vectors " + shape_string(precomputed.extents()) +
                        " for " + std::to_string(captions.size()) + " captions; the model reads width " +
                        std::to_string(cfg_.text_dim));
    return tape.constant(cast<T>(precomputed));
  }

  /// Pooled target-rig vectors (B, d).
  Var<T, 2> skeleton_vectors(Tape<T>& tape, const SkeletonInputs& s) { return skeleton_(tape, s); }

  /// Base stage: tokens (B, S K) of layer-0 codes or mask_id() -> logits (B S K, codes).
  Var<T, 2> base_logits(Tape<T>& tape, const Tensor<index_t, dynamic_shape<2>>& tokens, index_t steps, const Var<T, 2>& text,
                        const Var<T, 2>& skeleton, const ConditionDrop& drop,
                        const Tensor<std::uint8_t, dynamic_shape<2>>* pad, bool training) {
    const index_t B = tokens.extents()[0], N = tokens.extents()[1];
    const Tensor<index_t, dynamic_shape<1>> flat = reshape(tokens, extents_t<1>{B * N});
    for (index_t i = 0; i < flat.size(); ++i)
      if (flat(i) < 0 || flat(i) > cfg_.mask_id())
        throw shape_error("samor::model::MaskGenerator: token " + std::to_string(flat(i)) + " outside 0.." +
                          std::to_string(cfg_.mask_id()));
    auto x = reshape(index_select(tape.parameter(base_embed_), 0, flat), extents_t<3>{B, N, cfg_.d_model});
    return base_(tape, x, steps, text, skeleton, drop, pad, training);
  }

  /// Residual stage: codes (B, S K, Q) whose layers below layer[b] are known -> logits
  /// (B S K, codes) of layer[b] (1 <= layer[b] < Q).
  Var<T, 2> residual_logits(Tape<T>& tape, const Tensor<index_t, dynamic_shape<3>>& codes, const std::vector<index_t>& layer,
                            index_t steps, const Var<T, 2>& text, const Var<T, 2>& skeleton, const ConditionDrop& drop,
                            const Tensor<std::uint8_t, dynamic_shape<2>>* pad, bool training) {
    const index_t B = codes.extents()[0], N = codes.extents()[1], Q = cfg_.rvq_layers, C = cfg_.codebook_size;
    if (Q < 2) throw error("samor::model::MaskGenerator: a single RVQ layer has no residual stage");
    std::vector<index_t> rows, off{0};
    Tensor<T, dynamic_shape<3>> count({B, 1, 1});
    Tensor<index_t, dynamic_shape<1>> lidx({B});
    for (index_t b = 0; b < B; ++b) {
      const index_t q = layer[static_cast<std::size_t>(b)];
      if (q < 1 || q >= Q) throw error("samor::model::MaskGenerator: residual layer " + std::to_string(q) + " outside 1.." + std::to_string(Q - 1));
      count(b, 0, 0) = static_cast<T>(q);
      lidx(b) = q;
      for (index_t n = 0; n < N; ++n) {
        for (index_t l = 0; l < q; ++l) rows.push_back(l * C + codes(b, n, l));
        off.push_back(static_cast<index_t>(rows.size()));
      }
    }
    // Sum of the lower layers' embeddings: the bag mean times the bag size.
    auto lower = reshape(embedding_bag_mean(tape.parameter(residual_embed_), rows, off), extents_t<3>{B, N, cfg_.d_model});
    auto which = unsqueeze(index_select(tape.parameter(layer_embed_), 0, lidx), 1);  // (B, 1, d)
    auto x = lower * tape.constant(count) + which;
    return residual_(tape, x, steps, text, skeleton, drop, pad, training);
  }

  /// Retrieval embedding of layer-0 codes (B, S K) with B real lengths: per part the mean
  /// code embedding over time, projected, L2-normalized -> (B, embed_dim).
  Var<T, 2> motion_embedding(Tape<T>& tape, const Tensor<index_t, dynamic_shape<2>>& base_codes, const std::vector<index_t>& lengths,
                             index_t steps) {
    const index_t B = base_codes.extents()[0], K = cfg_.parts, E = cfg_.embed_dim;
    const Tensor<index_t, dynamic_shape<1>> flat = reshape(base_codes, extents_t<1>{B * steps * K});
    auto e = reshape(index_select(tape.parameter(motion_embed_), 0, flat), extents_t<4>{B, steps, K, E});
    Tensor<T, dynamic_shape<4>> w({B, steps, 1, 1});
    for (index_t b = 0; b < B; ++b)
      for (index_t s = 0; s < lengths[static_cast<std::size_t>(b)]; ++s) w(b, s, 0, 0) = T(1) / static_cast<T>(lengths[static_cast<std::size_t>(b)]);
    auto per_part = sum(e * tape.constant(w), 1);  // (B, K, E)
    return l2_normalize(motion_proj_(tape, reshape(per_part, extents_t<2>{B, K * E})));
  }

  /// Retrieval embedding of text vectors (B, text width) -> (B, embed_dim), L2-normalized.
  Var<T, 2> text_embedding(Tape<T>& tape, const Var<T, 2>& text) { return l2_normalize(text_proj_(tape, text)); }

  /// One training (or validation) pass.
  ///
  /// Data-parallel training: with `job` of several processes (training only), every process
  /// passes the step's whole batch and computes its share of it (samples split in rank
  /// order). The noise is drawn for the whole batch on every process (the generators stay in
  /// step), each cross-entropy is this share's part of the whole batch's mean, and the
  /// contrastive term is the whole batch's, computed on every process with the other
  /// processes' embeddings as constants (so its gradient, summed over the job, is the whole
  /// term's). The returned terms are this process's shares, except `contrastive`, which is
  /// the whole batch's on every process.
  GeneratorLosses<T> losses(Tape<T>& tape, const GeneratorBatch& batch, bool training, Collective& job = single_process()) {
    Collective& share = training ? job : single_process();
    const index_t B = batch.size(), S = batch.steps(), K = cfg_.parts, Q = cfg_.rvq_layers, N = S * K;
    check_batch(batch);
    // The noise of the whole batch (generator/masking_noise.hpp): condition dropout, masks,
    // residual layers.
    const MaskingNoise noise = draw_masking_noise(batch, cfg_, training, rng_);
    const bool residual_stage = Q > 1 && cfg_.residual_weight > 0;

    // This process's samples [b0, b1) (all of them alone), with the whole batch's denominators.
    const auto [p0, p1] = share.part_of(static_cast<std::size_t>(B));
    const index_t b0 = static_cast<index_t>(p0), b1 = static_cast<index_t>(p1), Bp = b1 - b0;
    index_t masked = 0, masked_here = 0, real_tokens = 0, real_here = 0;
    for (index_t b = 0; b < B; ++b) {
      const index_t m = noise.masked[static_cast<std::size_t>(b)], r = batch.lengths[static_cast<std::size_t>(b)] * K;
      masked += m;
      real_tokens += r;
      if (b >= b0 && b < b1) {
        masked_here += m;
        real_here += r;
      }
    }
    const bool whole = Bp == B;
    const std::vector<std::string> captions(batch.captions.begin() + b0, batch.captions.begin() + b1);
    const Tensor<float, dynamic_shape<2>> text_rows =
        whole || batch.text.size() == 0 ? batch.text : slice(batch.text, 0, b0, b1).eval();
    auto text = text_vectors(tape, captions, text_rows);
    auto skel = skeleton_vectors(tape, whole ? batch.skeletons : data::slice_skeletons(batch.skeletons, b0, b1));
    ConditionDrop drop;
    drop.text.assign(noise.drop.text.begin() + b0, noise.drop.text.begin() + b1);
    drop.skeleton.assign(noise.drop.skeleton.begin() + b0, noise.drop.skeleton.begin() + b1);
    const Tensor<std::uint8_t, dynamic_shape<2>> pad = whole ? noise.pad : slice(noise.pad, 0, b0, b1).eval();
    const Tensor<index_t, dynamic_shape<2>> base_codes = whole ? noise.base : slice(noise.base, 0, b0, b1).eval();
    const Tensor<index_t, dynamic_shape<2>> tokens = whole ? noise.tokens : slice(noise.tokens, 0, b0, b1).eval();
    const Tensor<index_t, dynamic_shape<1>> targets = whole ? noise.targets : slice(noise.targets, 0, b0 * N, b1 * N).eval();
    DropoutShare dropout_share(*this, b0, B - b1);  // the other processes' rows of every dropout mask

    GeneratorLosses<T> out;
    auto logits = base_logits(tape, tokens, S, text, skel, drop, &pad, training);
    const T base_part = static_cast<T>(static_cast<double>(masked_here) / static_cast<double>(std::max<index_t>(masked, 1)));
    auto base_loss = cross_entropy(logits, targets) * base_part;
    out.base = base_loss.item();
    out.masked = masked;
    out.base_accuracy = accuracy(logits.value(), targets) * static_cast<double>(base_part);
    Var<T, 0> total = base_loss;
    if (residual_stage) {
      Tensor<index_t, dynamic_shape<3>> codes({Bp, N, Q});
      const std::vector<index_t> layer(noise.residual_layer.begin() + b0, noise.residual_layer.begin() + b1);
      Tensor<index_t, dynamic_shape<1>> rt({Bp * N});
      rt.fill(-100);
      for (index_t b = 0; b < Bp; ++b) {
        const index_t q = layer[static_cast<std::size_t>(b)];
        for (index_t n = 0; n < N; ++n) {
          for (index_t l = 0; l < Q; ++l) codes(b, n, l) = batch.codes(b0 + b, n / K, n % K, l);
          if (!pad(b, n)) rt(b * N + n) = codes(b, n, q);
        }
      }
      auto rlogits = residual_logits(tape, codes, layer, S, text, skel, drop, &pad, training);
      const T residual_part = static_cast<T>(static_cast<double>(real_here) / static_cast<double>(std::max<index_t>(real_tokens, 1)));
      auto rloss = cross_entropy(rlogits, rt) * residual_part;
      out.residual = rloss.item();
      out.residual_accuracy = accuracy(rlogits.value(), rt) * static_cast<double>(residual_part);
      total = total + rloss * static_cast<T>(cfg_.residual_weight);
    }
    if (cfg_.contrastive_weight > 0) {
      auto zt = text_embedding(tape, text);                              // (Bp, E)
      auto zm = motion_embedding(tape, base_codes, std::vector<index_t>(batch.lengths.begin() + b0, batch.lengths.begin() + b1), S);
      if (!whole) {  // the whole batch's embeddings, this process's rows differentiable
        zt = job_rows(tape, zt, b0, B, share);
        zm = job_rows(tape, zm, b0, B, share);
      }
      auto sim = matmul(zt, transpose(zm)) * T(1 / 0.1);                 // (B, B), temperature 0.1
      Tensor<index_t, dynamic_shape<1>> diag({B});
      for (index_t b = 0; b < B; ++b) diag(b) = b;
      auto nce = (cross_entropy(sim, diag) + cross_entropy(contiguous(transpose(sim)), diag)) * T(0.5);
      out.contrastive = nce.item();
      total = total + nce * static_cast<T>(cfg_.contrastive_weight);
    }
    out.total = total;
    return out;
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    if (!text_.empty()) text_.front().for_each_parameter(join_name(prefix, "text"), f);
    skeleton_.for_each_parameter(join_name(prefix, "skeleton"), f);
    f(join_name(prefix, "base.token_embedding"), base_embed_);
    base_.for_each_parameter(join_name(prefix, "base"), f);
    f(join_name(prefix, "residual.token_embedding"), residual_embed_);
    f(join_name(prefix, "residual.layer_embedding"), layer_embed_);
    residual_.for_each_parameter(join_name(prefix, "residual"), f);
    f(join_name(prefix, "retrieval.motion_embedding"), motion_embed_);
    motion_proj_.for_each_parameter(join_name(prefix, "retrieval.motion_proj"), f);
    text_proj_.for_each_parameter(join_name(prefix, "retrieval.text_proj"), f);
  }

 private:
  template <class Self, class F>
  static void for_each_dropout(Self& self, F&& f) {
    auto each = [&](auto& blocks) {
      for (auto& b : blocks) f(b.drop);
    };
    if (!self.text_.empty()) each(self.text_.front().blocks);
    each(self.base_.blocks);
    each(self.residual_.blocks);
  }
  // Sets the data-parallel rows of every dropout layer for one pass, and clears them after.
  struct DropoutShare {
    MaskGenerator& g;
    DropoutShare(MaskGenerator& gen, index_t before, index_t after) : g(gen) { set(before, after); }
    DropoutShare(const DropoutShare&) = delete;
    DropoutShare& operator=(const DropoutShare&) = delete;
    ~DropoutShare() { set(0, 0); }
    void set(index_t before, index_t after) {
      for_each_dropout(g, [&](auto& d) {
        d.rows_before = before;
        d.rows_after = after;
      });
    }
  };

  // The job's rows (B, E) of a per-sample embedding: this process's rows (from row `first`)
  // stay on the tape, the others' arrive through a sum of zero-padded copies as constants.
  static Var<T, 2> job_rows(Tape<T>& tape, const Var<T, 2>& mine, index_t first, index_t B, Collective& job) {
    const index_t n = mine.extents()[0], E = mine.extents()[1];
    Tensor<T, dynamic_shape<2>> all({B, E});
    const auto v = contiguous(mine);
    std::copy_n(v.value().data(), n * E, all.data() + first * E);
    job.sum(all.data(), static_cast<std::size_t>(B * E));
    std::vector<Var<T, 2>> parts;
    if (first > 0) parts.push_back(tape.constant(slice(all, 0, 0, first).eval()));
    parts.push_back(mine);
    if (first + n < B) parts.push_back(tape.constant(slice(all, 0, first + n, B).eval()));
    return parts.size() == 1 ? mine : concat(parts, 0);
  }

  void check_batch(const GeneratorBatch& b) const {
    const auto e = b.codes.extents();
    if (e[2] != cfg_.parts || e[3] != cfg_.rvq_layers)
      throw shape_error("samor::model::MaskGenerator: codes " + shape_string(e) + " for a generator of " +
                        std::to_string(cfg_.parts) + " parts and " + std::to_string(cfg_.rvq_layers) + " layers");
    if (static_cast<index_t>(b.lengths.size()) != e[0] || static_cast<index_t>(b.captions.size()) != e[0] ||
        b.skeletons.size() != e[0])
      throw shape_error("samor::model::MaskGenerator: a batch of " + std::to_string(e[0]) +
                        " code sequences needs as many lengths, captions and skeletons");
    for (index_t L : b.lengths)
      if (L < 1 || L > e[1]) throw shape_error("samor::model::MaskGenerator: length " + std::to_string(L) + " outside 1.." + std::to_string(e[1]));
    for (index_t i = 0; i < b.codes.size(); ++i)
      if (b.codes.data()[i] < 0 || b.codes.data()[i] >= cfg_.codebook_size)
        throw shape_error("samor::model::MaskGenerator: code " + std::to_string(b.codes.data()[i]) + " outside the codebook of " +
                          std::to_string(cfg_.codebook_size));
  }
  static Var<T, 2> l2_normalize(const Var<T, 2>& x) {
    return x / unsqueeze(sqrt(sum(square(x), 1) + T(1e-8)), 1);
  }
  // Share of the rows with a target whose argmax is the target.
  template <class V>
  static double accuracy(const V& logits, const Tensor<index_t, dynamic_shape<1>>& targets) {
    const index_t N = logits.extents()[0], C = logits.extents()[1];
    index_t hit = 0, n = 0;
    for (index_t i = 0; i < N; ++i) {
      if (targets(i) < 0) continue;
      ++n;
      index_t best = 0;
      for (index_t c = 1; c < C; ++c)
        if (logits(i, c) > logits(i, best)) best = c;
      hit += best == targets(i);
    }
    return n ? static_cast<double>(hit) / static_cast<double>(n) : 0.0;
  }

  GeneratorConfig cfg_;
  Rng init_rng_, rng_;
  std::vector<TextEncoder<T>> text_;  // one, or none with precomputed text vectors
  SkeletonPool<T> skeleton_;
  Parameter<T, 2> base_embed_;      // (codes + 1, d): layer-0 codes and [MASK]
  Parameter<T, 2> residual_embed_;  // (Q codes, d): layer l's code c at row l codes + c
  Parameter<T, 2> layer_embed_;     // (Q, d): which layer the residual stage predicts
  TokenTransformer<T> base_, residual_;
  Parameter<T, 2> motion_embed_;  // (codes, embed_dim)
  nn::Linear<T> motion_proj_, text_proj_;
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class MaskGenerator<float>);

}  // namespace samor::model
