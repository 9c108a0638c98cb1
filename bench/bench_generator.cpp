// SPDX-License-Identifier: MIT
// The MaskGIT generator (include/samor/generator/mask_generator.hpp) at GeneratorConfig::named("small")
// with the default token layout: K = 8 parts, Q = 4 RVQ layers, 512 codes; d = 128, 4 heads,
// FF 4d, 4 base blocks + 2 residual blocks, the built-in text encoder (2 blocks, 8192 hashed
// buckets), dropout 0.1 in training. A randomly initialized model: the cost does not depend on
// the weights.
//
//   generator/generate_4s  the whole generation of a 4-second clip on one rig: 4 s x 20 fps /
//                          downsample 4 = S = 20 token steps, N = S K = 160 tokens:
//                          model::make_condition (text encoder + skeleton pool) and
//                          model::generate_codes with default GenerationOptions (10 base
//                          iterations at CFG 4, then Q - 1 = 3 residual passes at CFG 5; every
//                          pass is one batch-2 forward of [cond; uncond], plus the sampling,
//                          confidence sort and re-masking on the CPU). NOT included: the
//                          tokenizer's decode of the codes to motion (see bench_tokenizer).
//   generator/base_pass    one guided base pass: model::guided_base_logits at scale 4 (batch 2,
//                          N = 160 tokens + 2 condition tokens), the unit generate_4s runs 10
//                          times.
//   generator/train_step   one GeneratorTrainer::step at batch 32, S = max_steps = 32 steps per
//                          sequence (N = 256 tokens): make_generator_batch, tape.clear, zero_grad,
//                          losses(training = true) (masked base CE + residual CE + InfoNCE),
//                          backward, clip_grad_norm, AdamW step.
//   generator_small/train_step  the same at the `small` configuration's own batch and length
//                          (24 sequences x 24 steps, N = 192 tokens): what the main job's
//                          `samor train-generator` runs (bench/torch/bench_generator.py
//                          --train-shape 24 24 is its counterpart).
//
// The rig of generate_4s / base_pass: data::zoo_clips(1, 3) (a 44-joint spider) and its caption.
// The training data: 32 synthetic model::CodedClip entries whose rigs and captions are those of
// data::zoo_clips(32, 7) and whose codes are uniform random, each exactly 32 steps long (no
// cropping, no padding); the trainer samples 32 of them with replacement per step, so the
// padded joint count of the skeleton pool varies from step to step (the pool is a small part
// of the cost).
// Counters: `params` (nn::parameter_count), `tokens/s` (generate_4s: N Q generated codes per
// second; train_step: B N training tokens per second), `s/clip` (generate_4s: seconds per clip).
// The counterpart in PyTorch: bench/torch/bench_generator.py.
//
// Reproduce (repository root):
//   cmake --preset release && cmake --build build/release --target bench_generator
//   build/release/bench/bench_generator --benchmark_min_time=2 --benchmark_repetitions=3
// (one iteration, to check that it runs: --benchmark_min_time=0.01).

#include <benchmark/benchmark.h>

#include <memory>
#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core.hpp>
#include <samor/data/loader.hpp>
#include <samor/generator/generation.hpp>
#include <samor/generator/mask_generator.hpp>
#include <samor/generator/generator_config.hpp>
#include <samor/training/generator_trainer.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/nn/parameters.hpp>

namespace {

using samor::index_t;

constexpr index_t kClipSteps = 4 * 20 / 4;  // 4 s at 20 fps, downsampled 4x by the tokenizer
constexpr index_t kTrainClips = 32;

struct Fixture {
  // "small" with the benchmark's batch shape fixed (batch 32 x 32 steps, as in
  // bench/torch/bench_generator.py), whatever the named configuration's defaults become;
  // fixture(true): the named configuration's own batch and length (the main job's).
  samor::model::GeneratorConfig cfg;
  samor::data::MotionClip clip;            // the generation rig and caption
  samor::model::SkeletonInputs rig;        // (1 rig)
  std::vector<samor::model::CodedClip> train;
  double train_joints = 0;                 // mean real joints of the training rigs
};

Fixture& fixture(bool main_job_shape = false) {
  static std::unique_ptr<Fixture> made[2];
  auto& f = made[main_job_shape ? 1 : 0];
  if (f) return *f;
  f = std::make_unique<Fixture>();
  f->cfg = samor::model::GeneratorConfig::named("small");
  if (!main_job_shape) {
    f->cfg.lr = 5e-4;
    f->cfg.batch = 32;
    f->cfg.max_steps = 32;
  }
  f->clip = samor::data::zoo_clips(1, 3).front();
  f->rig = samor::model::skeleton_inputs({&f->clip});
  const index_t S = f->cfg.max_steps, K = f->cfg.parts, Q = f->cfg.rvq_layers;
  samor::Rng rng(11);
  for (const auto& c : samor::data::zoo_clips(static_cast<int>(kTrainClips), 7)) {
    samor::model::CodedClip cc;
    cc.caption = c.caption;
    cc.source = c.source;
    cc.rig = samor::model::rig_only(c);
    cc.codes = samor::Tensor<index_t, samor::dynamic_shape<3>>({S, K, Q});
    for (index_t i = 0; i < cc.codes.size(); ++i)
      cc.codes.data()[i] = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(f->cfg.codebook_size)));
    f->train_joints += static_cast<double>(c.joints()) / static_cast<double>(kTrainClips);
    f->train.push_back(std::move(cc));
  }
  return *f;
}

void BM_generate_4s(benchmark::State& state) {
  samor::retain_freed_memory();
  samor::set_num_threads(static_cast<int>(state.range(0)));
  Fixture& fx = fixture();
  samor::model::MaskGenerator<float> model(fx.cfg, 1);
  const samor::model::GenerationOptions o;  // 10 iterations, CFG 4 / 5, temperature 1, seed 1
  auto once = [&] {
    const auto cond = samor::model::make_condition(model, fx.clip.caption, {}, fx.rig);
    const auto codes = samor::model::generate_codes(model, cond, kClipSteps, o);  // (S, K, Q)
    benchmark::DoNotOptimize(codes.data());
  };
  once();  // buffer pools
  for (auto _ : state) {
    once();
    benchmark::ClobberMemory();
  }
  const double codes = static_cast<double>(kClipSteps * fx.cfg.parts * fx.cfg.rvq_layers);
  state.counters["tokens/s"] = benchmark::Counter(codes, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["s/clip"] =
      benchmark::Counter(1, benchmark::Counter::kIsIterationInvariantRate | benchmark::Counter::kInvert);
  state.counters["params"] = static_cast<double>(samor::nn::parameter_count<float>(model));
  state.SetLabel("J=" + std::to_string(fx.clip.joints()) + ", N=" + std::to_string(kClipSteps * fx.cfg.parts));
}

void BM_base_pass(benchmark::State& state) {
  samor::retain_freed_memory();
  samor::set_num_threads(static_cast<int>(state.range(0)));
  Fixture& fx = fixture();
  samor::model::MaskGenerator<float> model(fx.cfg, 1);
  const auto cond = samor::model::make_condition(model, fx.clip.caption, {}, fx.rig);
  const index_t N = kClipSteps * fx.cfg.parts;
  samor::Tensor<index_t, samor::dynamic_shape<2>> tokens({1, N});
  tokens.fill(fx.cfg.mask_id());  // the first iteration: everything masked
  auto once = [&] {
    const auto logits = samor::model::guided_base_logits(model, tokens, kClipSteps, cond, 4.0);  // (N, codes)
    benchmark::DoNotOptimize(logits.data());
  };
  once();
  for (auto _ : state) {
    once();
    benchmark::ClobberMemory();
  }
  state.counters["params"] = static_cast<double>(samor::nn::parameter_count<float>(model));
  state.SetLabel("B=2, N=" + std::to_string(N));
}

// Arguments: threads, and bf16 (1: the products at bf16, core/precision.hpp).
void BM_train_step(benchmark::State& state, bool main_job_shape) {
  samor::retain_freed_memory();
  samor::set_num_threads(static_cast<int>(state.range(0)));
  const samor::MatmulPrecisionScope precision(state.range(1) ? samor::MatmulPrecision::bf16 : samor::MatmulPrecision::fp32);
  if (state.range(1) && !samor::bf16_matmul_supported()) return state.SkipWithError("this CPU has no AVX512-BF16");
  Fixture& fx = fixture(main_job_shape);
  samor::model::GeneratorTrainer trainer(fx.cfg, {fx.train, {}, {}}, 1);
  for (int i = 0; i < 2; ++i) trainer.step();  // tape buffer pool, Adam moments
  for (auto _ : state) {
    const auto log = trainer.step();
    benchmark::DoNotOptimize(log.total);
    benchmark::ClobberMemory();
  }
  const double tokens = static_cast<double>(fx.cfg.batch * fx.cfg.max_steps * fx.cfg.parts);
  state.counters["tokens/s"] = benchmark::Counter(tokens, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["params"] = static_cast<double>(samor::nn::parameter_count<float>(trainer.model()));
  state.counters["joints"] = fx.train_joints;
  state.SetLabel("B=" + std::to_string(fx.cfg.batch) + ", S=" + std::to_string(fx.cfg.max_steps));
}

}  // namespace

BENCHMARK(BM_generate_4s)
    ->Name("generator/generate_4s")
    ->ArgName("threads")
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_base_pass)
    ->Name("generator/base_pass")
    ->ArgName("threads")
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_train_step, fixed, false)
    ->Name("generator/train_step")
    ->ArgNames({"threads", "bf16"})
    ->ArgsProduct({{1, 2}, {0, 1}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_train_step, main_job, true)
    ->Name("generator_small/train_step")
    ->ArgNames({"threads", "bf16"})
    ->ArgsProduct({{1, 2}, {0, 1}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
