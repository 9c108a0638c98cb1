// SPDX-License-Identifier: MIT
// Adam / AdamW against the update formulas written out in double, clipping and
// schedules.

#include <cmath>
#include <map>
#include <string>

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

TEST_CASE("planned learning rate: steps, a time budget, or neither", "[optim]") {
  // A step plan is warmup_cosine, whatever the clock says.
  const optim::RunPlan by_steps{100, 0.0};
  for (long long s : {0LL, 5LL, 9LL, 54LL, 99LL, 150LL})
    CHECK(optim::planned_lr(by_steps, s, 1e6, 9, 1.0, 0.1) == optim::warmup_cosine(s, 9, 100, 1.0, 0.1));
  // A time budget anneals over the clock: full rate at its start, the midpoint at half the
  // budget, min_lr at and after its end; the warmup still ramps over steps.
  const optim::RunPlan by_time{0, 600.0};
  CHECK(by_time.timed());
  CHECK(optim::planned_lr(by_time, 50, 0.0, 10, 1.0, 0.1) == 1.0);
  CHECK(samor_test::close(optim::planned_lr(by_time, 50, 300.0, 10, 1.0, 0.1), 0.55, 1e-12));
  CHECK(samor_test::close(optim::planned_lr(by_time, 50, 150.0, 10, 1.0, 0.1),
                          0.1 + 0.45 * (1 + std::cos(M_PI * 0.25)), 1e-12));
  CHECK(optim::planned_lr(by_time, 50, 600.0, 10, 1.0, 0.1) == 0.1);
  CHECK(optim::planned_lr(by_time, 50, 1e5, 10, 1.0, 0.1) == 0.1);
  CHECK(samor_test::close(optim::planned_lr(by_time, 4, 0.0, 10, 1.0, 0.1), 0.5, 1e-12));
  // Monotone over the budget (it is a schedule, not noise).
  double prev = 2.0;
  for (double t = 0; t <= 600; t += 37.5) {
    const double lr = optim::planned_lr(by_time, 100, t, 10, 1.0, 0.1);
    CHECK(lr < prev);
    prev = lr;
  }
  // No plan: constant after the warmup (a run of unknown length).
  CHECK(optim::planned_lr({}, 500, 1e4, 10, 1.0, 0.1) == 1.0);
  CHECK(optim::planned_lr({}, 4, 0.0, 10, 1.0, 0.1) == 0.5);
}

TEST_CASE("a resumed run's plan and clock come from its checkpoint metadata", "[optim]") {
  const std::map<std::string, std::string> meta{
      {"tokenizer.total_steps", "0"}, {"tokenizer.time_budget", "480.000000"}, {"tokenizer.trained_seconds", "123.5"}};
  optim::RunPlan plan;
  double clock = -1;
  optim::restore_plan(meta, "tokenizer", plan, clock);
  CHECK(clock == 123.5);
  CHECK(plan.total_steps == 0);
  CHECK(plan.time_budget == 480.0);
  // A plan the caller chose stands; the clock is restored anyway.
  optim::RunPlan mine{0, 60.0};
  optim::restore_plan(meta, "tokenizer", mine, clock);
  CHECK(mine.time_budget == 60.0);
  CHECK(clock == 123.5);
  // Another prefix, missing or unreadable keys: nothing.
  optim::RunPlan none;
  optim::restore_plan(meta, "generator", none, clock);
  CHECK(clock == 0);
  CHECK(none.total_steps == 0);
  CHECK(none.time_budget == 0);
  optim::restore_plan({{"generator.trained_seconds", "nan"}, {"generator.total_steps", "-5"}}, "generator", none, clock);
  CHECK(clock == 0);
  CHECK(none.total_steps == 0);
}
