// SPDX-License-Identifier: MIT
#pragma once
// Central-difference gradient checks in double: every element of every parameter
// (up to a cap, sampled evenly beyond it) is perturbed by +-h and the numerical
// derivative compared with what backward() accumulated.

#include <functional>
#include <string>
#include <vector>

#include "../test_util.hpp"

#include <samor/autograd.hpp>

namespace samor_test {

/// A parameter of any rank seen as flat value and gradient arrays.
struct FlatParam {
  std::string name;
  double* value;
  double* grad;
  samor::index_t size;
};

template <std::size_t R>
FlatParam flat(const std::string& name, samor::Parameter<double, R>& p) {
  return {name, p.value.data(), p.grad.data(), p.value.size()};
}

/// Checks d loss / d p for every listed parameter. `loss` records a fresh forward pass
/// on the tape and returns the scalar.
inline void gradcheck(samor::Tape<double>& tape, const std::function<samor::Var<double, 0>()>& loss,
                      std::vector<FlatParam> params, double tol = 1e-6, double h = 1e-5,
                      samor::index_t max_checks_per_param = 200) {
  for (auto& p : params) std::fill_n(p.grad, p.size, 0.0);
  tape.clear();
  auto l = loss();
  samor::backward(l);
  for (auto& p : params) {
    const samor::index_t step = std::max<samor::index_t>(1, p.size / max_checks_per_param);
    for (samor::index_t i = 0; i < p.size; i += step) {
      const double old = p.value[i];
      p.value[i] = old + h;
      tape.clear();
      const double lp = loss().item();
      p.value[i] = old - h;
      tape.clear();
      const double lm = loss().item();
      p.value[i] = old;
      const double numeric = (lp - lm) / (2 * h);
      const double analytic = p.grad[i];
      INFO(p.name << "[" << i << "]: analytic " << analytic << " numeric " << numeric);
      CHECK(std::abs(analytic - numeric) <= tol * std::max(1.0, std::abs(numeric)));
    }
  }
  tape.clear();
}

/// A parameter filled with values in [lo, hi) from a seed.
template <std::size_t R>
samor::Parameter<double, R> random_param(const samor::extents_t<R>& e, std::uint64_t seed, double lo = -1.0,
                                         double hi = 1.0) {
  samor::Parameter<double, R> p(e);
  samor::Rng rng(seed);
  samor::fill_uniform(p.value, rng, lo, hi);
  return p;
}

/// sum(out * w) for a fixed random w: a scalar whose gradient reaches every element
/// of out with a different weight.
template <std::size_t R>
samor::Var<double, 0> weighted_sum(const samor::Var<double, R>& out, std::uint64_t seed = 99) {
  auto w = random_tensor<double, R>(out.extents(), seed);
  return samor::sum(out * out.tape().constant(w));
}

}  // namespace samor_test
