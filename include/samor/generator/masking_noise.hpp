// SPDX-License-Identifier: MIT
#pragma once
// The generator's training noise for one batch (MaskGIT with MoMask's residual stage):
//   - per sample, text and skeleton conditions each dropped with probability cond_dropout
//     (classifier-free guidance);
//   - per sample, the base-layer tokens to predict: a share cos(pi u / 2), u ~ U(0, 1), of its
//     real tokens in random order (u = 0.5 for validation), or, with part_mask_probability,
//     whole part slots over a time range, as editing asks; of those chosen tokens
//     random_fraction get a random code, mask_fraction [MASK], the rest keep theirs (whole
//     slots: all [MASK]);
//   - per sample, the residual layer q in 1..Q-1 the residual stage learns (when it trains).
// Drawn for the whole batch in one order from one generator, so every process of a
// data-parallel job draws the same noise and takes its share.
//
//   auto noise = samor::model::draw_masking_noise(batch, cfg, training, rng);

#include <algorithm>
#include <cstdint>
#include <vector>

#include <samor/core/random.hpp>
#include <samor/core/tensor.hpp>
#include <samor/generator/generator_batch.hpp>
#include <samor/generator/generator_config.hpp>
#include <samor/generator/mask_schedule.hpp>
#include <samor/generator/token_transformer.hpp>

namespace samor::model {

/// The noise of a batch of B samples, S steps, K parts (N = S K tokens per sample).
struct MaskingNoise {
  ConditionDrop drop;                          // per sample: its text / skeleton condition dropped
  Tensor<std::uint8_t, dynamic_shape<2>> pad;  // (B, N) 1 = a step past the sample's length
  Tensor<index_t, dynamic_shape<2>> base;      // (B, N) the true layer-0 codes
  Tensor<index_t, dynamic_shape<2>> tokens;    // (B, N) base with the chosen tokens masked or replaced
  Tensor<index_t, dynamic_shape<1>> targets;   // (B N) a chosen token's true code, -100 elsewhere
  std::vector<index_t> masked;                 // per sample: how many tokens were chosen
  std::vector<index_t> residual_layer;         // per sample: the layer in 1..Q-1 (0 without a residual stage)
};

/// Draws the noise of `batch` from `rng` (training: random shares; validation: half the
/// tokens, no condition dropout), in the one order every process of a job repeats.
inline MaskingNoise draw_masking_noise(const GeneratorBatch& batch, const GeneratorConfig& cfg, bool training, Rng& rng) {
  const index_t B = batch.size(), S = batch.steps(), K = cfg.parts, Q = cfg.rvq_layers, N = S * K;
  MaskingNoise noise;
  noise.drop.text.resize(static_cast<std::size_t>(B));
  noise.drop.skeleton.resize(static_cast<std::size_t>(B));
  if (training)
    for (index_t b = 0; b < B; ++b) {
      noise.drop.text[static_cast<std::size_t>(b)] = rng.uniform() < cfg.cond_dropout;
      noise.drop.skeleton[static_cast<std::size_t>(b)] = rng.uniform() < cfg.cond_dropout;
    }
  noise.pad = Tensor<std::uint8_t, dynamic_shape<2>>({B, N});
  noise.base = Tensor<index_t, dynamic_shape<2>>({B, N});
  for (index_t b = 0; b < B; ++b)
    for (index_t n = 0; n < N; ++n) {
      noise.pad(b, n) = n / K >= batch.lengths[static_cast<std::size_t>(b)] ? 1 : 0;
      noise.base(b, n) = batch.codes(b, n / K, n % K, 0);
    }
  // Base stage: noise the layer-0 tokens.
  noise.tokens = noise.base;
  noise.targets = Tensor<index_t, dynamic_shape<1>>({B * N});
  noise.targets.fill(-100);
  noise.masked.assign(static_cast<std::size_t>(B), 0);
  for (index_t b = 0; b < B; ++b) {
    const index_t len = batch.lengths[static_cast<std::size_t>(b)], real = len * K;
    std::vector<index_t> chosen;
    const bool whole_parts = rng.uniform() < cfg.part_mask_probability;
    if (whole_parts) {
      // Whole part slots over a time range: what editing asks the model to fill in.
      std::vector<bool> slot(static_cast<std::size_t>(K));
      bool any = false;
      for (auto&& s : slot) any = (s = rng.uniform() < 0.5) || any;
      if (!any) slot[static_cast<std::size_t>(rng.below(static_cast<std::uint64_t>(K)))] = true;
      index_t t0 = 0, t1 = len;
      if (rng.uniform() < 0.5) {
        t0 = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(len)));
        t1 = t0 + 1 + static_cast<index_t>(rng.below(static_cast<std::uint64_t>(len - t0)));
      }
      for (index_t t = t0; t < t1; ++t)
        for (index_t k = 0; k < K; ++k)
          if (slot[static_cast<std::size_t>(k)]) chosen.push_back(t * K + k);
    } else {
      const index_t m = training ? training_mask_count(real, rng.uniform()) : training_mask_count(real, 0.5);
      std::vector<index_t> perm(static_cast<std::size_t>(real));
      for (index_t i = 0; i < real; ++i) perm[static_cast<std::size_t>(i)] = i;
      for (index_t i = 0; i < m; ++i) {  // partial Fisher-Yates: the first m of a random order
        const auto j = static_cast<std::size_t>(i + static_cast<index_t>(rng.below(static_cast<std::uint64_t>(real - i))));
        std::swap(perm[static_cast<std::size_t>(i)], perm[j]);
      }
      chosen.assign(perm.begin(), perm.begin() + m);
    }
    for (index_t n : chosen) {
      noise.targets(b * N + n) = noise.base(b, n);
      ++noise.masked[static_cast<std::size_t>(b)];
      const double r = whole_parts ? 0.5 : rng.uniform();
      if (!whole_parts && r < cfg.random_fraction)
        noise.tokens(b, n) = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(cfg.codebook_size)));
      else if (whole_parts || r < cfg.random_fraction + cfg.mask_fraction)
        noise.tokens(b, n) = cfg.mask_id();
    }
  }
  noise.residual_layer.assign(static_cast<std::size_t>(B), 0);
  if (Q > 1 && cfg.residual_weight > 0)
    for (auto& q : noise.residual_layer) q = 1 + static_cast<index_t>(rng.below(static_cast<std::uint64_t>(Q - 1)));
  return noise;
}

}  // namespace samor::model
