// SPDX-License-Identifier: MIT
// Gradient-norm clipping and learning-rate schedules.
#pragma once

#include <cmath>
#include <numbers>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/nn/parameters.hpp>

namespace samor::optim {

/// Scales all gradients so that their global L2 norm is at most max_norm, as
/// torch.nn.utils.clip_grad_norm_ (factor max_norm / (norm + 1e-6)). Returns the norm
/// before clipping.
template <class T>
double clip_grad_norm(const std::vector<nn::ParamRef<T>>& params, double max_norm) {
  if (!(max_norm > 0)) throw error("samor::optim::clip_grad_norm: max_norm must be > 0");
  double total = 0;
  for (const auto& p : params)
    for (index_t j = 0; j < p.size; ++j) total += static_cast<double>(p.grad[j]) * static_cast<double>(p.grad[j]);
  const double norm = std::sqrt(total);
  const double coef = max_norm / (norm + 1e-6);
  if (coef < 1.0)
    for (const auto& p : params)
      for (index_t j = 0; j < p.size; ++j) p.grad[j] = static_cast<T>(p.grad[j] * coef);
  return norm;
}

/// Linear warmup from 0 to base over `warmup` steps, then cosine decay to min_lr at
/// `total` steps (and min_lr after).
inline double warmup_cosine(long long step, long long warmup, long long total, double base, double min_lr = 0.0) {
  if (warmup < 0 || total < 1) throw error("samor::optim::warmup_cosine: needs warmup >= 0 and total >= 1");
  if (step < warmup) return base * static_cast<double>(step + 1) / static_cast<double>(warmup + 1);
  if (step >= total) return min_lr;
  const double progress = static_cast<double>(step - warmup) / static_cast<double>(std::max<long long>(1, total - warmup));
  return min_lr + 0.5 * (base - min_lr) * (1.0 + std::cos(std::numbers::pi * progress));
}

/// base * gamma^(step / step_size): multiplies the rate by gamma every step_size steps.
inline double step_decay(long long step, long long step_size, double gamma, double base) {
  if (step_size < 1) throw error("samor::optim::step_decay: step_size must be >= 1");
  return base * std::pow(gamma, static_cast<double>(step / step_size));
}

}  // namespace samor::optim
