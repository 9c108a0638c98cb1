// SPDX-License-Identifier: MIT
// Adam and AdamW with bias correction, following torch.optim.Adam / AdamW
// (the same order of operations, so one step matches PyTorch to float rounding).
// State is keyed by the parameter's index in the module's canonical order, never by
// address: rebuilding the model or loading a checkpoint keeps the state attached.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/storage.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/core/compiled.hpp>

namespace samor::optim {

/// Hyper-parameters of Adam / AdamW.
struct AdamOptions {
  double lr = 1e-3;
  double beta1 = 0.9;
  double beta2 = 0.999;
  double eps = 1e-8;
  double weight_decay = 0.0;
  /// true: AdamW (decoupled decay p -= lr wd p); false: Adam (L2 term added to the gradient).
  bool decoupled_weight_decay = false;
};

/// Adam (or AdamW) over a fixed list of parameters.
template <class T>
class Adam {
 public:
  explicit Adam(AdamOptions o = {}) : opt_(o) {}

  AdamOptions& options() noexcept { return opt_; }
  const AdamOptions& options() const noexcept { return opt_; }
  /// Steps taken so far (PyTorch's `step` state).
  long long steps() const noexcept { return step_; }

  /// One update of every parameter from its gradient. The list must be the same
  /// (same count and sizes, in the same order) at every call.
  void step(const std::vector<nn::ParamRef<T>>& params) {
    ensure_state(params);
    ++step_;
    const double bc1 = 1.0 - std::pow(opt_.beta1, static_cast<double>(step_));
    const double bc2 = 1.0 - std::pow(opt_.beta2, static_cast<double>(step_));
    const T lr = static_cast<T>(opt_.lr), b1 = static_cast<T>(opt_.beta1), b2 = static_cast<T>(opt_.beta2);
    const T eps = static_cast<T>(opt_.eps), wd = static_cast<T>(opt_.weight_decay);
    const T step_size = static_cast<T>(opt_.lr / bc1);
    const T sqrt_bc2 = static_cast<T>(std::sqrt(bc2));
    for (std::size_t i = 0; i < params.size(); ++i) {
      const auto& p = params[i];
      T* w = p.value;
      const T* g = p.grad;
      T* m = m_[i].data();
      T* v = v_[i].data();
      const bool decoupled = opt_.decoupled_weight_decay;
      for (index_t j = 0; j < p.size; ++j) {
        T gj = g[j];
        if (wd != T(0)) {
          if (decoupled)
            w[j] *= T(1) - lr * wd;
          else
            gj += wd * w[j];
        }
        m[j] = m[j] * b1 + (T(1) - b1) * gj;  // torch: exp_avg.lerp_(grad, 1 - beta1)
        v[j] = v[j] * b2 + (T(1) - b2) * gj * gj;
        const T denom = std::sqrt(v[j]) / sqrt_bc2 + eps;
        w[j] -= step_size * (m[j] / denom);
      }
    }
  }

  /// The first and second moments of parameter i (its size), for checkpoints.
  AlignedBuffer<T>& first_moment(std::size_t i) { return at(m_, i); }
  AlignedBuffer<T>& second_moment(std::size_t i) { return at(v_, i); }
  std::size_t state_size() const noexcept { return m_.size(); }
  /// Restores the step count (with moments set through first/second_moment).
  void set_steps(long long s) {
    if (s < 0) throw error("samor::optim::Adam: negative step count");
    step_ = s;
  }
  /// Allocates zeroed state for the parameters if there is none yet; checks sizes otherwise.
  void ensure_state(const std::vector<nn::ParamRef<T>>& params) {
    if (m_.empty()) {
      for (const auto& p : params) {
        m_.emplace_back(p.size);
        v_.emplace_back(p.size);
      }
      return;
    }
    if (m_.size() != params.size())
      throw error("samor::optim::Adam: state for " + std::to_string(m_.size()) + " parameters, given " +
                  std::to_string(params.size()));
    for (std::size_t i = 0; i < params.size(); ++i)
      if (m_[i].size() != params[i].size)
        throw error("samor::optim::Adam: parameter " + std::to_string(i) + " ('" + params[i].name + "') has " +
                    std::to_string(params[i].size) + " elements but its state has " + std::to_string(m_[i].size()));
  }

 private:
  AlignedBuffer<T>& at(std::vector<AlignedBuffer<T>>& s, std::size_t i) {
    if (i >= s.size()) throw error("samor::optim::Adam: no state for parameter " + std::to_string(i));
    return s[i];
  }
  AdamOptions opt_;
  long long step_ = 0;
  std::vector<AlignedBuffer<T>> m_, v_;
};

/// AdamW: Adam with decoupled weight decay (default 0.01, as torch.optim.AdamW).
template <class T>
Adam<T> adamw(AdamOptions o = {.lr = 1e-3, .beta1 = 0.9, .beta2 = 0.999, .eps = 1e-8, .weight_decay = 0.01,
                               .decoupled_weight_decay = true}) {
  o.decoupled_weight_decay = true;
  return Adam<T>(o);
}

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class Adam<float>);

}  // namespace samor::optim
