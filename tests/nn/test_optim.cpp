// SPDX-License-Identifier: MIT
// Adam / AdamW against the update formulas written out in double, clipping and
// schedules.

#include <cmath>

#include "../test_util.hpp"

#include <samor/nn.hpp>
#include <samor/optim.hpp>

using namespace samor;

namespace {
struct OneParam {
  Parameter<double, 1> p;
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "p"), p);
  }
};
}  // namespace

TEST_CASE("Adam and AdamW follow the bias-corrected update", "[optim]") {
  for (bool decoupled : {false, true}) {
    OneParam m{Parameter<double, 1>({3})};
    m.p.value.assign(DTensor<double, 1>({3}, {1.0, -2.0, 0.5}));
    optim::AdamOptions o{.lr = 0.1, .beta1 = 0.8, .beta2 = 0.95, .eps = 1e-6, .weight_decay = 0.05,
                         .decoupled_weight_decay = decoupled};
    optim::Adam<double> adam(o);
    auto params = nn::parameters<double>(m);
    double w[3] = {1.0, -2.0, 0.5}, mm[3] = {}, vv[3] = {};
    for (int t = 1; t <= 5; ++t) {
      for (int j = 0; j < 3; ++j) m.p.grad(j) = 0.3 * w[j] * w[j] - 0.1 * j + 0.01 * t;  // some gradient
      double g[3];
      for (int j = 0; j < 3; ++j) g[j] = m.p.grad(j);
      adam.step(params);
      for (int j = 0; j < 3; ++j) {
        double gj = g[j];
        if (decoupled) w[j] *= 1 - o.lr * o.weight_decay;
        else gj += o.weight_decay * w[j];
        mm[j] = o.beta1 * mm[j] + (1 - o.beta1) * gj;
        vv[j] = o.beta2 * vv[j] + (1 - o.beta2) * gj * gj;
        const double mhat = mm[j] / (1 - std::pow(o.beta1, t)), vhat = vv[j] / (1 - std::pow(o.beta2, t));
        w[j] -= o.lr * mhat / (std::sqrt(vhat) + o.eps);
        CHECK(samor_test::close(m.p.value(j), w[j], 1e-12));
      }
    }
    CHECK(adam.steps() == 5);
  }
}

TEST_CASE("Adam refuses a parameter list that changed", "[optim]") {
  OneParam a{Parameter<double, 1>({3})}, b{Parameter<double, 1>({4})};
  optim::Adam<double> adam;
  adam.step(nn::parameters<double>(a));
  CHECK_THROWS_AS(adam.step(nn::parameters<double>(b)), samor::error);
}

TEST_CASE("gradient clipping and schedules", "[optim]") {
  OneParam m{Parameter<double, 1>({2})};
  m.p.grad(0) = 3.0;
  m.p.grad(1) = 4.0;
  auto params = nn::parameters<double>(m);
  CHECK(optim::clip_grad_norm(params, 10.0) == 5.0);
  CHECK(m.p.grad(0) == 3.0);  // under the limit: untouched
  CHECK(optim::clip_grad_norm(params, 1.0) == 5.0);
  CHECK(samor_test::close(std::hypot(m.p.grad(0), m.p.grad(1)), 1.0, 1e-6));
  CHECK_THROWS_AS(optim::clip_grad_norm(params, 0.0), samor::error);
  CHECK(optim::warmup_cosine(0, 9, 100, 1.0) == 0.1);
  CHECK(optim::warmup_cosine(9, 9, 100, 1.0) == 1.0);
  CHECK(samor_test::close(optim::warmup_cosine(54, 9, 100, 1.0), 0.5 * (1 + std::cos(M_PI * 45.0 / 91.0)), 1e-12));
  CHECK(optim::warmup_cosine(100, 9, 100, 1.0, 0.01) == 0.01);
  CHECK(optim::step_decay(25, 10, 0.5, 1.0) == 0.25);
}
