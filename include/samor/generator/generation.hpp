// SPDX-License-Identifier: MIT
#pragma once
// Generating and editing code sequences with a trained MaskGenerator.
//
// Base layer (MaskGIT): all positions to generate start as [MASK]; each of `iterations`
// steps predicts every masked position (classifier-free guidance: uncond + scale (cond -
// uncond), the unconditional pass with the text replaced by its null vector, batched with the
// conditional one), samples a code (temperature, top-k) and keeps the most confident
// samples, re-masking the rest so that floor(n cos(pi/2 (i+1)/N)) stay masked. Residual
// layers 1..Q-1 then follow one pass each (their own guidance scale).
//
// Editing: a (S, K) mask names the positions to regenerate; every other position keeps the
// source's codes in every layer, bit for bit, and conditions the prediction of the others.
//
//   samor::model::GenerationOptions o;            // 10 iterations, CFG 4 / 5, seed 1
//   auto cond = samor::model::make_condition(gen, "a bird flaps its wings", {}, rig);
//   auto codes = samor::model::generate_codes(gen, cond, 20, o);   // (20, K, Q)

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/core/reduce.hpp>
#include <samor/generator/mask_generator.hpp>
#include <samor/generator/mask_schedule.hpp>

namespace samor::model {

struct GenerationOptions {
  index_t iterations = 10;
  double temperature = 1.0;  // base layer; 0: always the most likely code
  double residual_temperature = 1.0;  // residual layers; 0: always the most likely code
  index_t top_k = 0;         // sample among the k most likely codes; 0: all
  double cfg_scale = 4.0;    // base layer
  double residual_cfg_scale = 5.0;
  std::uint64_t seed = 1;

  /// Throws samor::error naming the first option out of range (NaN included).
  void validate() const {
    if (iterations < 1) throw error("samor: generation needs iterations >= 1, got " + std::to_string(iterations));
    if (!(temperature >= 0) || !std::isfinite(temperature) || !(residual_temperature >= 0) || !std::isfinite(residual_temperature))
      throw error("samor: the temperatures must be finite numbers >= 0");
    if (top_k < 0) throw error("samor: top_k must be >= 0, got " + std::to_string(top_k));
    if (!std::isfinite(cfg_scale) || !std::isfinite(residual_cfg_scale)) throw error("samor: the guidance scales must be finite");
  }
};

/// One request's conditions, computed once.
struct GenerationCondition {
  Tensor<float, dynamic_shape<2>> text;      // (1, E)
  Tensor<float, dynamic_shape<2>> skeleton;  // (1, d)
};

/// The conditions of a caption (or its precomputed vector (1, E)) on one target rig.
template <class T>
GenerationCondition make_condition(MaskGenerator<T>& g, const std::string& caption, const Tensor<float, dynamic_shape<2>>& precomputed,
                                   const SkeletonInputs& rig) {
  if (rig.size() != 1) throw error("samor::model::make_condition: one target skeleton expected, got " + std::to_string(rig.size()));
  NoGrad ng;
  Tape<T> tape;
  GenerationCondition c;
  c.text = g.text_vectors(tape, {caption}, precomputed).value().eval();
  c.skeleton = g.skeleton_vectors(tape, rig).value().eval();
  return c;
}

namespace detail {
// Rows repeated: (1, W) -> (n, W).
inline Tensor<float, dynamic_shape<2>> repeat_rows(const Tensor<float, dynamic_shape<2>>& x, index_t n) {
  const index_t W = x.extents()[1];
  Tensor<float, dynamic_shape<2>> out({n, W});
  for (index_t i = 0; i < n; ++i) std::copy_n(x.data(), W, out.data() + i * W);
  return out;
}
// Guidance from a (2 N, C) pass of [cond; uncond] -> (N, C).
inline Tensor<float, dynamic_shape<2>> guide(const TensorView<float, dynamic_shape<2>>& both, index_t N, double scale) {
  const index_t C = both.extents()[1];
  Tensor<float, dynamic_shape<2>> out({N, C});
  const auto s = static_cast<float>(scale);
  for (index_t i = 0; i < N * C; ++i) {
    const float c = both.data()[i], u = both.data()[N * C + i];
    out.data()[i] = u + s * (c - u);
  }
  return out;
}
}  // namespace detail

/// Guided base-layer logits (S K, codes) of tokens (1, S K); scale 1 is the conditional pass alone.
template <class T>
Tensor<float, dynamic_shape<2>> guided_base_logits(MaskGenerator<T>& g, const Tensor<index_t, dynamic_shape<2>>& tokens, index_t steps,
                                                   const GenerationCondition& c, double scale) {
  NoGrad ng;
  Tape<T> tape;
  const index_t N = tokens.extents()[1];
  if (scale == 1.0)
    return g.base_logits(tape, tokens, steps, tape.constant(c.text), tape.constant(c.skeleton), {}, nullptr, false).value().eval();
  Tensor<index_t, dynamic_shape<2>> two({2, N});
  std::copy_n(tokens.data(), N, two.data());
  std::copy_n(tokens.data(), N, two.data() + N);
  ConditionDrop drop{{false, true}, {}};
  auto both = g.base_logits(tape, two, steps, tape.constant(detail::repeat_rows(c.text, 2)),
                            tape.constant(detail::repeat_rows(c.skeleton, 2)), drop, nullptr, false);
  return detail::guide(both.value(), N, scale);
}

/// Guided residual logits (S K, codes) of layer q from codes (1, S K, Q) with layers < q known.
template <class T>
Tensor<float, dynamic_shape<2>> guided_residual_logits(MaskGenerator<T>& g, const Tensor<index_t, dynamic_shape<3>>& codes, index_t q,
                                                       index_t steps, const GenerationCondition& c, double scale) {
  NoGrad ng;
  Tape<T> tape;
  const index_t N = codes.extents()[1], Q = codes.extents()[2];
  if (scale == 1.0)
    return g.residual_logits(tape, codes, {q}, steps, tape.constant(c.text), tape.constant(c.skeleton), {}, nullptr, false)
        .value().eval();
  Tensor<index_t, dynamic_shape<3>> two({2, N, Q});
  std::copy_n(codes.data(), N * Q, two.data());
  std::copy_n(codes.data(), N * Q, two.data() + N * Q);
  ConditionDrop drop{{false, true}, {}};
  auto both = g.residual_logits(tape, two, {q, q}, steps, tape.constant(detail::repeat_rows(c.text, 2)),
                                tape.constant(detail::repeat_rows(c.skeleton, 2)), drop, nullptr, false);
  return detail::guide(both.value(), N, scale);
}

/// Draws a code from one row of logits (C): softmax(logits / temperature) over the top_k most
/// likely codes (all when 0); temperature 0 picks the most likely. -> (code, its probability).
inline std::pair<index_t, double> sample_code(const float* logits, index_t C, double temperature, index_t top_k, Rng& rng) {
  index_t best = 0;
  for (index_t c = 1; c < C; ++c)
    if (logits[c] > logits[best]) best = c;
  float threshold = -std::numeric_limits<float>::infinity();
  if (top_k > 0 && top_k < C) {
    std::vector<float> v(logits, logits + C);
    std::nth_element(v.begin(), v.begin() + (top_k - 1), v.end(), std::greater<float>());
    threshold = v[static_cast<std::size_t>(top_k - 1)];
  }
  // p_c = exp((l_c - l_best) / t) over the kept codes (SIMD exp), normalized by their sum.
  const auto inv_t = static_cast<float>(1.0 / std::max(temperature, 1e-6));
  std::vector<float> p(static_cast<std::size_t>(C));
  for (index_t c = 0; c < C; ++c)
    p[static_cast<std::size_t>(c)] = logits[c] >= threshold ? logits[c] * inv_t : -std::numeric_limits<float>::infinity();
  const double z = samor::detail::exp_shifted_sum(p.data(), p.data(), C, logits[best] * inv_t);
  if (temperature <= 0) return {best, p[static_cast<std::size_t>(best)] / z};
  double u = rng.uniform() * z;
  for (index_t c = 0; c < C; ++c) {
    u -= p[static_cast<std::size_t>(c)];
    if (u < 0) return {c, p[static_cast<std::size_t>(c)] / z};
  }
  return {best, p[static_cast<std::size_t>(best)] / z};
}

/// The (S, K) editing mask: the given part slots over steps [t0, t1) (clamped to S).
inline Tensor<std::uint8_t, dynamic_shape<2>> part_edit_mask(index_t steps, index_t parts, const std::set<index_t>& slots, index_t t0 = 0,
                                                             index_t t1 = std::numeric_limits<index_t>::max()) {
  Tensor<std::uint8_t, dynamic_shape<2>> m({steps, parts});
  for (index_t s = std::max<index_t>(0, t0); s < std::min(steps, t1); ++s)
    for (index_t k : slots) {
      if (k < 0 || k >= parts) throw error("samor::model::part_edit_mask: part " + std::to_string(k) + " outside 0.." + std::to_string(parts - 1));
      m(s, k) = 1;
    }
  return m;
}

/// Generates codes (S, K, Q) for `steps` steps. With `source` (S, K, Q) and `regenerate`
/// (S, K), only the positions where regenerate is nonzero are generated; the others keep
/// the source's codes in every layer.
template <class T>
Tensor<index_t, dynamic_shape<3>> generate_codes(MaskGenerator<T>& g, const GenerationCondition& c, index_t steps,
                                                 const GenerationOptions& o, const Tensor<index_t, dynamic_shape<3>>* source = nullptr,
                                                 const Tensor<std::uint8_t, dynamic_shape<2>>* regenerate = nullptr) {
  const auto& cfg = g.config();
  const index_t K = cfg.parts, Q = cfg.rvq_layers, C = cfg.codebook_size, N = steps * K;
  if (steps < 1) throw error("samor::model::generate_codes: needs at least one step");
  o.validate();
  if ((source == nullptr) != (regenerate == nullptr))
    throw error("samor::model::generate_codes: editing needs both the source codes and the mask of what to regenerate");
  if (source && (source->extents()[0] != steps || source->extents()[1] != K || source->extents()[2] != Q ||
                 regenerate->extents()[0] != steps || regenerate->extents()[1] != K))
    throw shape_error("samor::model::generate_codes: source " + shape_string(source->extents()) + " and mask " +
                      shape_string(regenerate->extents()) + " for " + std::to_string(steps) + " steps of " + std::to_string(K) +
                      " parts and " + std::to_string(Q) + " layers");
  Rng rng(o.seed);
  Tensor<index_t, dynamic_shape<3>> codes({1, N, Q});  // working layout: position-major
  std::vector<index_t> todo;                           // positions to generate
  for (index_t n = 0; n < N; ++n) {
    const bool gen = !regenerate || (*regenerate)(n / K, n % K) != 0;
    if (gen) todo.push_back(n);
    for (index_t q = 0; q < Q; ++q) codes(0, n, q) = source ? (*source)(n / K, n % K, q) : 0;
  }
  Tensor<index_t, dynamic_shape<2>> tokens({1, N});
  for (index_t n = 0; n < N; ++n) tokens(0, n) = codes(0, n, 0);
  for (index_t n : todo) tokens(0, n) = cfg.mask_id();
  // Base layer: iterative unmasking.
  std::vector<index_t> masked = todo;
  const index_t total = static_cast<index_t>(todo.size());
  for (index_t it = 0; it < o.iterations && !masked.empty(); ++it) {
    const auto logits = guided_base_logits(g, tokens, steps, c, o.cfg_scale);  // (N, C)
    std::vector<std::pair<double, index_t>> conf;                             // (probability, position)
    for (index_t n : masked) {
      const auto [code, p] = sample_code(logits.data() + n * C, C, o.temperature, o.top_k, rng);
      tokens(0, n) = code;
      conf.emplace_back(p, n);
    }
    const index_t keep_masked = masked_after_iteration(total, it, o.iterations);
    // Re-mask the least confident (ties: the later position first, deterministic).
    std::sort(conf.begin(), conf.end(), [](const auto& a, const auto& b) { return a.first < b.first || (a.first == b.first && a.second > b.second); });
    masked.clear();
    for (index_t i = 0; i < std::min<index_t>(keep_masked, static_cast<index_t>(conf.size())); ++i) {
      tokens(0, conf[static_cast<std::size_t>(i)].second) = cfg.mask_id();
      masked.push_back(conf[static_cast<std::size_t>(i)].second);
    }
  }
  for (index_t n : todo) codes(0, n, 0) = tokens(0, n);
  // Residual layers, one pass each.
  for (index_t q = 1; q < Q; ++q) {
    const auto logits = guided_residual_logits(g, codes, q, steps, c, o.residual_cfg_scale);
    for (index_t n : todo) codes(0, n, q) = sample_code(logits.data() + n * C, C, o.residual_temperature, o.top_k, rng).first;
  }
  Tensor<index_t, dynamic_shape<3>> out({steps, K, Q});
  std::copy_n(codes.data(), codes.size(), out.data());
  return out;
}

}  // namespace samor::model
