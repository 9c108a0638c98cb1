// SPDX-License-Identifier: MIT
// Autograd and modules at the reference configuration (docs: /work/shared/DESIGN.md,
// "Reference benchmark configuration"): d = 128, 4 heads, feed-forward 4d, float.
//
//   block/spatial   pre-LN TransformerBlock on x (256, 24, 128) (B*T' frames x J joints),
//                   graph bias (4, 24, 24), key padding mask (256, 24), last 2 joints padded
//   block/temporal  the same block on x (384, 16, 128), no bias, no mask
//   attn/spatial, attn/temporal   MultiHeadAttention (self-attention) alone, same inputs
//   linear/static, linear/dynamic nn::Linear<float, 128, 512> vs nn::Linear<float> on (6144, 128)
//
// Modes: fwd_nograd (inside samor::NoGrad: nothing recorded), fwd (recording, then
// tape.clear()), fwdbwd (loss = sum(out * R) for a fixed R, backward, tape.clear()).
// The input x requires a gradient (as inside a stack of blocks); the graph bias is a
// constant. Parameter gradients accumulate (no zero_grad), as in bench/torch/bench_block.py.
// The counterpart in PyTorch: bench/torch/bench_block.py. Results: bench/RESULTS.md.

#include <benchmark/benchmark.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <tuple>

#include <samor/autograd.hpp>
#include <samor/core.hpp>
#include <samor/nn/attention.hpp>
#include <samor/nn/layers.hpp>

namespace {

using samor::index_t;
using T3 = samor::DTensor<float, 3>;
using T2 = samor::DTensor<float, 2>;
using Mask = samor::Tensor<std::uint8_t, samor::dynamic_shape<2>>;

enum Shape : int { kSpatial = 0, kTemporal = 1 };
enum Mode : int { kFwdNoGrad = 0, kFwd = 1, kFwdBwd = 2 };

constexpr index_t kD = 128, kHeads = 4, kFF = 4;

struct Inputs {
  T3 x, xgrad, r;  // x (N, L, d), its gradient, the loss weights R (N, L, d)
  T3 bias;         // (H, L, L), spatial only
  Mask mask;       // (N, L), spatial only
  bool with_bias_mask = false;
};

Inputs& inputs(int shape) {
  static std::map<int, std::unique_ptr<Inputs>> cache;
  auto& p = cache[shape];
  if (!p) {
    p = std::make_unique<Inputs>();
    const index_t N = shape == kSpatial ? 256 : 384, L = shape == kSpatial ? 24 : 16;
    samor::Rng rng(11 + static_cast<std::uint64_t>(shape));
    p->x = T3({N, L, kD});
    p->xgrad = T3({N, L, kD});
    p->r = T3({N, L, kD});
    samor::fill_normal(p->x, rng);
    samor::fill_normal(p->r, rng);
    if (shape == kSpatial) {
      p->with_bias_mask = true;
      p->bias = T3({kHeads, L, L});
      samor::fill_normal(p->bias, rng, 0.0, 0.5);
      p->mask = Mask({N, L});
      for (index_t n = 0; n < N; ++n)
        for (index_t j = 0; j < L; ++j) p->mask(n, j) = j >= L - 2 ? 1 : 0;
    }
  }
  return *p;
}

template <class Module>
Module& module(int which) {
  static std::map<int, std::unique_ptr<Module>> cache;
  auto& p = cache[which];
  if (!p) {
    samor::Rng rng(3);
    if constexpr (std::is_same_v<Module, samor::nn::TransformerBlock<float>>)
      p = std::make_unique<Module>(rng, samor::nn::BlockOptions{kD, kHeads, kFF, 0.0});
    else
      p = std::make_unique<Module>(rng, samor::nn::AttentionOptions{kD, kHeads});
  }
  return *p;
}

// One iteration of `mode` for a block (Block = true) or attention alone.
template <bool Block>
void run_once(samor::Tape<float>& tape, int shape, int mode) {
  using Module = std::conditional_t<Block, samor::nn::TransformerBlock<float>, samor::nn::MultiHeadAttention<float>>;
  Inputs& in = inputs(shape);
  Module& m = module<Module>(shape);
  auto step = [&] {
    auto x = tape.template leaf<3>(in.x, in.xgrad);
    samor::Var<float, 3> bias;
    if (in.with_bias_mask) bias = tape.input(in.bias);
    const samor::Var<float, 3>* bp = in.with_bias_mask ? &bias : nullptr;
    const Mask* mp = in.with_bias_mask ? &in.mask : nullptr;
    auto out = m(tape, x, bp, mp);
    if (mode == kFwdBwd) {
      auto loss = samor::sum(out * tape.input(in.r));
      samor::backward(loss);
    }
    benchmark::DoNotOptimize(tape.value_ptr(out.id()));
  };
  if (mode == kFwdNoGrad) {
    samor::NoGrad ng;
    step();
  } else {
    step();
  }
  tape.clear();
}

template <bool Block>
void BM_module(benchmark::State& state) {
  const int shape = static_cast<int>(state.range(0)), mode = static_cast<int>(state.range(1));
  samor::set_num_threads(static_cast<int>(state.range(2)));
  samor::Tape<float> tape;
  for (int i = 0; i < 2; ++i) run_once<Block>(tape, shape, mode);  // fill the buffer pool
  for (auto _ : state) {
    run_once<Block>(tape, shape, mode);
    benchmark::ClobberMemory();
  }
}

template <class Lin>
void BM_linear(benchmark::State& state) {
  samor::set_num_threads(static_cast<int>(state.range(0)));
  static T2 x, xgrad, r;
  if (x.size() == 0) {
    samor::Rng rng(5);
    x = T2({6144, 128});
    xgrad = T2({6144, 128});
    r = T2({6144, 512});
    samor::fill_normal(x, rng);
    samor::fill_normal(r, rng);
  }
  samor::Rng rng(3);
  Lin lin(rng, 128, 512);
  samor::Tape<float> tape;
  auto once = [&] {
    auto xv = tape.template leaf<2>(x, xgrad);
    auto y = lin(tape, xv);
    samor::backward(samor::sum(y * tape.input(r)));
    tape.clear();
  };
  for (int i = 0; i < 2; ++i) once();
  for (auto _ : state) {
    once();
    benchmark::ClobberMemory();
  }
}

void module_args(benchmark::internal::Benchmark* b) {
  b->ArgNames({"shape", "mode", "threads"});
  for (int t : {1, 2})
    for (int s : {kSpatial, kTemporal})
      for (int m : {kFwdNoGrad, kFwd, kFwdBwd}) b->Args({s, m, t});
  b->Unit(benchmark::kMillisecond)->UseRealTime();
}

}  // namespace

BENCHMARK(BM_module<true>)->Name("block")->Apply(module_args);
BENCHMARK(BM_module<false>)->Name("attn")->Apply(module_args);
BENCHMARK(BM_linear<samor::nn::Linear<float, 128, 512>>)
    ->Name("linear_fwdbwd/static")
    ->ArgName("threads")
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_linear<samor::nn::Linear<float>>)
    ->Name("linear_fwdbwd/dynamic")
    ->ArgName("threads")
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
