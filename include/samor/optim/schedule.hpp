// SPDX-License-Identifier: MIT
// Gradient-norm clipping and learning-rate schedules.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <map>
#include <string>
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

/// How long a run is planned to be: a number of steps, a wall-time budget in seconds, or
/// neither (0, 0: the length is unknown). The learning rate anneals over whichever is given.
struct RunPlan {
  long long total_steps = 0;
  double time_budget = 0;  // seconds

  bool timed() const noexcept { return total_steps <= 0 && time_budget > 0; }
};

/// The learning rate of a planned run: linear warmup over `warmup` steps, then cosine decay
/// from base to min_lr over the plan. With a step plan this is warmup_cosine; with a time
/// budget the cosine follows `trained_seconds / time_budget` (the caller's clock, the seconds
/// trained so far in this and earlier processes), so a run given minutes anneals as one given
/// steps does; with neither the rate stays at base after warmup.
inline double planned_lr(const RunPlan& plan, long long step, double trained_seconds, long long warmup, double base,
                         double min_lr) {
  if (plan.total_steps > 0) return warmup_cosine(step, warmup, plan.total_steps, base, min_lr);
  const double ramp = step < warmup ? static_cast<double>(step + 1) / static_cast<double>(warmup) : 1.0;
  if (!(plan.time_budget > 0)) return base * ramp;
  const double progress = std::clamp(trained_seconds / plan.time_budget, 0.0, 1.0);
  return ramp * (min_lr + 0.5 * (base - min_lr) * (1.0 + std::cos(std::numbers::pi * progress)));
}

/// A resumed run's plan and clock from its checkpoint metadata (`PREFIX.total_steps`,
/// `PREFIX.time_budget`, `PREFIX.trained_seconds`, written by the trainers' save()): the clock
/// always; the step plan and time budget where the caller set none.
inline void restore_plan(const std::map<std::string, std::string>& metadata, const std::string& prefix, RunPlan& plan,
                         double& trained_seconds) {
  auto number = [&](const char* key) -> double {
    const auto it = metadata.find(prefix + "." + key);
    if (it == metadata.end()) return 0;
    const double v = std::strtod(it->second.c_str(), nullptr);
    return std::isfinite(v) && v > 0 ? v : 0;
  };
  trained_seconds = number("trained_seconds");
  if (plan.total_steps <= 0 && plan.time_budget <= 0) {
    plan.total_steps = static_cast<long long>(number("total_steps"));
    plan.time_budget = number("time_budget");
  }
}

/// base * gamma^(step / step_size): multiplies the rate by gamma every step_size steps.
inline double step_decay(long long step, long long step_size, double gamma, double base) {
  if (step_size < 1) throw error("samor::optim::step_decay: step_size must be >= 1");
  return base * std::pow(gamma, static_cast<double>(step / step_size));
}

}  // namespace samor::optim
