// SPDX-License-Identifier: MIT
// The whole part tokenizer at the reference configuration (/work/shared/DESIGN.md,
// "Reference benchmark configuration"): TokenizerConfig::named("reference"), B = 16
// windows of T = 64 frames, J = 24 joints (padded), D = 13 features, d = 128, 4 heads,
// 3 + 3 graph blocks, x4 temporal down/upsampling, K = 8, Q = 4, 512 codes, Adam.
// tokenizer_small/*: the `small` configuration the main job trains (d = 64, 2 + 2 blocks,
// T = 32, B = 16) at the main job's median padded joint count (main_job_padded_joints), without
// the trajectory term (as the PyTorch counterpart).
//
//   tokenizer/train_step     one TokenizerTrainer::step on a fixed batch: tape.clear(),
//                            zero_grad, losses(training = true), backward(total),
//                            clip_grad_norm, Adam step (and tape.clear()).
//   tokenizer/encode_decode  inference on the same batch: encode_codes + decode_codes.
// Each at 1 and 2 threads, and with the products at fp32 (bf16:0) and bf16 (bf16:1,
// core/precision.hpp; skipped where the CPU has no AVX512-BF16).
//
// The batch: procedural zoo clips (data::zoo_clips) with at most 24 joints and at least 64
// frames, one 64-frame window per clip (24-joint rigs first), padded to exactly 24 joints,
// normalized with data::compute_stats of those clips. Counters: `FLOP` (the analytic
// count per iteration, see tokenizer_flops below), `FLOP/s` (per wall-clock second),
// `params`, `joints` (mean real joints per window), `peak_MiB` (the most tensor storage live
// during the timed iterations, tensor_memory(): the model, Adam's moments, the batch and one
// step's activations and gradients); the label lists each window's real joints.
// tokenizer_small/main_job_step/threads:bf16:groups: the training step on a batch of the
// main job's own mix of rigs (16 windows drawn as the trainer draws them from its 440 zoo
// clips, the first batch whose largest rig has the median padded count, 57 joints; its rigs
// have far fewer), padded as one batch (groups:1, what tokenizer_small/train_step and the
// PyTorch counterpart compute at J = 57) or encoded and decoded in up to 4 runs of one size
// (groups:4, PartTokenizer::set_padding_groups, what `samor train` does); FLOP counts the
// padded batch in both, so FLOP/s compares the same work.
// The fixed-shape rows above pad as one batch (groups 1), as their PyTorch counterparts do.
// tokenizer/train_step_replicas, tokenizer_small/main_job_step_replicas (replicas:bf16:groups):
// those steps as 2 data-parallel replicas of one thread each (model::ThreadReplicas, what
// `samor train --threads 2` runs), each its half of the same batch, gradients summed.
// tokenizer_small_growth/*: the small configuration one factor at a time around the main job's
// shapes (J = 57, T = 32, B = 16; see growth_train_args), one thread: how cost grows.
// The counterpart in PyTorch: bench/torch/bench_tokenizer.py.
//
// Reproduce (repository root):
//   cmake --preset release && cmake --build build/release --target bench_tokenizer
//   build/release/bench/bench_tokenizer --benchmark_min_time=2 --benchmark_repetitions=3
// (one iteration, to check that it runs: --benchmark_min_time=0.01).

#include <benchmark/benchmark.h>

#include <algorithm>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core.hpp>
#include <samor/data/batch.hpp>
#include <samor/data/loader.hpp>
#include <samor/data/stats.hpp>
#include <samor/data/windows.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/tokenizer/part_tokenizer.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/optim/adam.hpp>
#include <samor/optim/schedule.hpp>
#include <samor/training/data_parallel.hpp>
#include <samor/training/thread_replicas.hpp>

namespace {

using samor::index_t;

constexpr index_t kJoints = 24;

// ---------------------------------------------------------------------------------------
// Analytic FLOP count. Only matrix products are counted, 2 FLOP per multiply-add
// (element-wise ops, softmax, LayerNorm, GELU, EMA, Adam: not counted). With
//   B clips, T frames, T' = T / 4, J joints (padded), d width, F = ff_mult d, H heads,
//   dh = d / H, K parts, Q layers, C codes, R = B T' J (joint rows at the reduced rate):
// linear(rows, in, out)            = 2 rows in out
// self-attention on N sequences of L (rows = N L):
//                                    linear(rows, d, 3d) + linear(rows, d, d)    projections
//                                  + 2 * 2 N H L L dh                           Q K^T and P V
// graph block                      = self-attention(N = B T', L = J)            spatial
//                                  + self-attention(N = B J,  L = T')           temporal
//                                  + linear(R, d, F) + linear(R, F, d)          feed-forward
// conv1d (stride 2, kernel k = 4)  = 2 (N Lout) (Cin k) Cout      (im2col GEMM), N = B J
// conv_transpose1d (kernel 4)      = 2 (N Lin) Cin (Cout k)       (one GEMM, then col2im)
// forward, differentiable part     = linear(B T J, 13, d) + 2 linear(B J, 52, d)   input, anchors
//                                  + conv(T -> T/2) + conv(T/2 -> T')               downsampling
//                                  + L_enc graph blocks
//                                  + pooling: linear(B T' K, d, d) + linear(R, d, 2d)
//                                             + 2 * 2 (B T') H K J dh + linear(B T' K, d, d)
//                                  + prequant linear(B T' K, d, d)
//                                  + unpooling: linear(R, d, d) + linear(B T' K, d, 2d)
//                                             + 2 * 2 (B T') H J K dh + linear(R, d, d)
//                                             + linear(R, d, F) + linear(R, F, d)
//                                  + L_dec graph blocks
//                                  + convT(T' -> T/2) + convT(T/2 -> T) + linear(B T J, d, 13)
// RVQ nearest-code search          = Q * 2 (B T' K) C d            (no backward)
// training step = 3 * differentiable forward (backward = 2 forward: dX and dW products;
//                 the few dX no one needs, of the input and anchor linears, are counted)
//               + RVQ search (all Q layers; quantizer dropout sometimes uses fewer)
// encode+decode = differentiable forward + RVQ search.
// At the reference configuration (J = 24 padded joints): graph block 3.35 GFLOP, the four
// convolutions 4.83, differentiable forward 27.89, RVQ search 1.07; encode+decode 28.96 GFLOP,
// training step 84.74 GFLOP.
// ---------------------------------------------------------------------------------------
struct FlopCount {
  double forward = 0;  // differentiable part of one forward pass
  double rvq = 0;      // nearest-code search
  double train() const { return 3 * forward + rvq; }
  double inference() const { return forward + rvq; }
};

FlopCount tokenizer_flops(const samor::model::TokenizerConfig& c, double B, double T, double J) {
  const double d = static_cast<double>(c.d_model), F = static_cast<double>(c.ff_mult * c.d_model);
  const double H = static_cast<double>(c.heads), dh = d / H, K = static_cast<double>(c.parts);
  const double Ts = T / static_cast<double>(c.downsample), R = B * Ts * J;
  const auto linear = [](double rows, double in, double out) { return 2 * rows * in * out; };
  const auto self_attention = [&](double N, double L) {
    return linear(N * L, d, 3 * d) + linear(N * L, d, d) + 2 * 2 * N * H * L * L * dh;
  };
  const double block = self_attention(B * Ts, J) + self_attention(B * J, Ts) + linear(R, d, F) + linear(R, F, d);
  const double N = B * J;  // sequences of the temporal convolutions
  double convs = 0;
  for (double L = T; L > Ts; L /= 2) convs += 2 * (N * L / 2) * (d * 4) * d;  // down: output L / 2 frames
  for (double L = Ts; L < T; L *= 2) convs += 2 * (N * L) * d * (d * 4);      // up: input L frames
  FlopCount f;
  f.forward = linear(B * T * J, 13, d) + 2 * linear(B * J, 52, d) + convs +
              static_cast<double>(c.encoder_blocks + c.decoder_blocks) * block +
              (linear(B * Ts * K, d, d) + linear(R, d, 2 * d) + 2 * 2 * B * Ts * H * K * J * dh +
               linear(B * Ts * K, d, d)) +
              linear(B * Ts * K, d, d) +
              (linear(R, d, d) + linear(B * Ts * K, d, 2 * d) + 2 * 2 * B * Ts * H * J * K * dh + linear(R, d, d) +
               linear(R, d, F) + linear(R, F, d)) +
              linear(B * T * J, d, 13);
  f.rvq = static_cast<double>(c.rvq_layers) * 2 * (B * Ts * K) * static_cast<double>(c.codebook_size) * d;
  return f;
}

// ---------------------------------------------------------------------------------------
// The fixed batch.
// ---------------------------------------------------------------------------------------

// Pads a batch's joints to J (padded joints: zero features, mask 1, no graph, no labels).
samor::data::Batch pad_joints(const samor::data::Batch& b, index_t J) {
  std::vector<index_t> all(static_cast<std::size_t>(b.size()));
  for (std::size_t i = 0; i < all.size(); ++i) all[i] = static_cast<index_t>(i);
  return samor::data::select_items(b, all, J);
}

struct Fixture {
  samor::model::TokenizerConfig cfg;
  samor::data::Batch batch;
  samor::data::FeatureStats stats;
  double mean_joints = 0;
};

// The padded joint count of the batches the main job trains on (samor train --config small:
// 440 zoo clips, windows of the configuration's length every quarter window, batches of 16
// drawn at random): the median over 201 batches of the largest rig in each.
index_t main_job_padded_joints(const samor::model::TokenizerConfig& cfg) {
  const auto clips = samor::data::zoo_clips(440, 1);
  const auto windows = samor::data::make_windows(clips, cfg.window, std::max<index_t>(1, cfg.window / 4));
  samor::Rng rng(1);
  std::vector<index_t> padded;
  for (int b = 0; b < 201; ++b) {
    index_t J = 0;
    for (const auto& w : samor::data::sample_windows(windows, static_cast<std::size_t>(cfg.batch), rng))
      J = std::max(J, clips[w.clip].joints());
    padded.push_back(J);
  }
  std::nth_element(padded.begin(), padded.begin() + 100, padded.end());
  return padded[100];
}

// The batch of f->cfg (B windows of its T frames) from the zoo clips with at most J joints and
// at least T frames, the largest rigs first, padded to exactly J and normalized with their own
// statistics. Fewer than B such clips: an error, or with `repeat` the clips again in turn.
void fill_batch(Fixture& f, std::vector<samor::data::MotionClip> all, index_t J, bool repeat) {
  const index_t B = f.cfg.batch, T = f.cfg.window;
  std::vector<samor::data::MotionClip> clips;
  for (auto& c : all)
    if (c.joints() <= J && c.frames() >= T) clips.push_back(std::move(c));
  std::stable_sort(clips.begin(), clips.end(), [](const auto& a, const auto& b) { return a.joints() > b.joints(); });
  if (clips.empty() || (!repeat && static_cast<index_t>(clips.size()) < B))
    throw samor::error("bench_tokenizer: not enough zoo clips with at most " + std::to_string(J) + " joints and " + std::to_string(T) +
                       " frames");
  std::vector<samor::data::MotionClip> picked;
  for (index_t i = 0; i < B; ++i) picked.push_back(clips[static_cast<std::size_t>(i) % clips.size()]);
  std::vector<samor::data::Window> windows;
  for (std::size_t i = 0; i < picked.size(); ++i) windows.push_back({i, 0});
  f.stats = samor::data::compute_stats(picked);
  f.batch = pad_joints(samor::data::make_batch(picked, windows, T), J);
  samor::data::normalize(f.batch, f.stats);
  for (index_t j : f.batch.joint_counts) f.mean_joints += static_cast<double>(j) / static_cast<double>(B);
}

// The fixed batch of a configuration: B windows of zoo clips with at most J joints, the
// largest rigs first (the batch as full as possible), padded to exactly J. reference: J = 24
// (DESIGN.md); small: the main job's median padded J, and no trajectory term (the PyTorch
// counterpart has none; `samor train` steps/s measure the whole step).
Fixture& fixture(const std::string& config) {
  static std::map<std::string, std::unique_ptr<Fixture>> made;
  auto& f = made[config];
  if (f) return *f;
  f = std::make_unique<Fixture>();
  f->cfg = samor::model::TokenizerConfig::named(config);
  if (config == "small") f->cfg.trajectory_weight = 0;
  fill_batch(*f, samor::data::zoo_clips(400, 7), config == "reference" ? kJoints : main_job_padded_joints(f->cfg), false);
  return *f;
}

// The main job's kind of batch (see the header): `small` without the trajectory term, 16
// windows of the 440 zoo clips of seed 1, drawn as sample_windows draws them, the first draw
// whose largest rig has the median padded joint count; normalized with those clips' statistics.
Fixture& main_job_fixture() {
  static const std::unique_ptr<Fixture> f = [] {
    auto fx = std::make_unique<Fixture>();
    fx->cfg = samor::model::TokenizerConfig::named("small");
    fx->cfg.trajectory_weight = 0;
    const index_t median = main_job_padded_joints(fx->cfg);
    const auto clips = samor::data::zoo_clips(440, 1);
    const auto windows = samor::data::make_windows(clips, fx->cfg.window, std::max<index_t>(1, fx->cfg.window / 4));
    samor::Rng rng(2);
    for (;;) {
      const auto w = samor::data::sample_windows(windows, static_cast<std::size_t>(fx->cfg.batch), rng);
      index_t J = 0;
      for (const auto& x : w) J = std::max(J, clips[x.clip].joints());
      if (J != median) continue;
      fx->stats = samor::data::compute_stats(clips);
      fx->batch = samor::data::make_batch(clips, w, fx->cfg.window);
      samor::data::normalize(fx->batch, fx->stats);
      break;
    }
    for (index_t j : fx->batch.joint_counts) fx->mean_joints += static_cast<double>(j) / static_cast<double>(fx->cfg.batch);
    return fx;
  }();
  return *f;
}

// The `small` configuration (no trajectory term) with a window of T frames and a batch of B,
// padded to J joints (the clips repeated when fewer than B have at most J joints), sampled at a
// rate that gives every zoo clip at least T frames (they last 2.4 s or more). The step's cost
// does not depend on the motion.
Fixture& growth_fixture(index_t J, index_t T, index_t B) {
  static std::map<std::vector<index_t>, std::unique_ptr<Fixture>> made;
  auto& f = made[{J, T, B}];
  if (f) return *f;
  f = std::make_unique<Fixture>();
  f->cfg = samor::model::TokenizerConfig::named("small");
  f->cfg.trajectory_weight = 0;
  f->cfg.window = T;
  f->cfg.batch = B;
  fill_batch(*f, samor::data::zoo_clips(200, 7, std::max(20.0, 20.0 * static_cast<double>(T) / 40.0)), J, true);
  return *f;
}

// The second argument: 1 runs the products at bf16 (core/precision.hpp), 0 at fp32.
samor::MatmulPrecision precision_arg(const benchmark::State& state) {
  return state.range(1) ? samor::MatmulPrecision::bf16 : samor::MatmulPrecision::fp32;
}

void set_counters(benchmark::State& state, const Fixture& fx, double flops, double params) {
  state.counters["FLOP"] = flops;
  state.counters["FLOP/s"] = benchmark::Counter(flops, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["params"] = params;
  state.counters["joints"] = fx.mean_joints;
  state.counters["peak_MiB"] = static_cast<double>(samor::tensor_memory().peak) / (1 << 20);
  std::string label = std::string(fx.cfg.name) + " J=";
  for (std::size_t i = 0; i < fx.batch.joint_counts.size(); ++i) {
    if (i > 0) label += ',';
    label += std::to_string(fx.batch.joint_counts[i]);
  }
  state.SetLabel(label);
}

// TokenizerTrainer::step without sampling the batch, over a job (single_process() for one
// trainer; a ThreadReplicas rank for replicas): its share of the fixture's batch (rows in order,
// padded as the whole batch; the batch itself for a job of one), its own model (the same initial
// weights in every replica), tape and Adam; the gradients summed over the job before clipping, as
// TrainingLoop::update does.
struct StepReplica {
  Fixture* fx = nullptr;
  index_t padding_groups = 1;
  samor::model::PartTokenizer<float> model;
  std::vector<samor::nn::ParamRef<float>> params;
  samor::optim::Adam<float> adam;
  samor::Tape<float> tape;
  samor::data::Batch share;                   // this rank's rows, when the job has several
  const samor::data::Batch* batch = nullptr;  // what the step trains on
  samor::model::GradientReducer<float> reduce;
  samor::Collective* job = nullptr;

  StepReplica(Fixture& f, index_t groups)
      : fx(&f), padding_groups(groups), model(f.cfg, 1), params(samor::nn::parameters<float>(model)), adam([&] {
          samor::optim::AdamOptions ao;
          ao.lr = f.cfg.lr;
          return ao;
        }()) {
    model.set_padding_groups(groups);
    distribute(samor::single_process());
  }
  void distribute(samor::Collective& c) {
    job = &c;
    if (c.size() == 1) {
      batch = &fx->batch;
      return;
    }
    const auto [b, e] = c.part_of(static_cast<std::size_t>(fx->batch.size()));
    std::vector<index_t> rows;
    for (std::size_t i = b; i < e; ++i) rows.push_back(static_cast<index_t>(i));
    share = samor::data::select_items(fx->batch, rows, fx->batch.max_joints());
    batch = &share;
  }
  double step() {
    tape.clear();
    samor::nn::zero_grad(model);
    auto l = model.losses(tape, *batch, fx->stats, true, *job);
    samor::backward(l.total);
    reduce(params, *job);
    benchmark::DoNotOptimize(samor::optim::clip_grad_norm(params, fx->cfg.grad_clip));
    adam.step(params);
    const double loss = l.total.item();
    tape.clear();
    return loss;
  }
};

void train_step_of(benchmark::State& state, Fixture& fx, index_t padding_groups = 1) {
  StepReplica one(fx, padding_groups);
  for (int i = 0; i < 2; ++i) one.step();  // codebook init from the data, tape buffer pool
  samor::reset_tensor_memory_peak();
  for (auto _ : state) {
    benchmark::DoNotOptimize(one.step());
    benchmark::ClobberMemory();
  }
  const auto e = fx.batch.features.extents();
  set_counters(state, fx, tokenizer_flops(fx.cfg, e[0], e[1], e[2]).train(),
               static_cast<double>(samor::nn::parameter_count<float>(one.model)));
}

void BM_train_step(benchmark::State& state, const char* config) {
  samor::retain_freed_memory();
  samor::set_num_threads(static_cast<int>(state.range(0)));
  const samor::MatmulPrecisionScope precision(precision_arg(state));
  if (state.range(1) && !samor::bf16_matmul_supported()) return state.SkipWithError("this CPU has no AVX512-BF16");
  train_step_of(state, fixture(config));
}

// Arguments: threads, bf16, padding groups.
void BM_main_job_step(benchmark::State& state) {
  samor::retain_freed_memory();
  samor::set_num_threads(static_cast<int>(state.range(0)));
  const samor::MatmulPrecisionScope precision(precision_arg(state));
  if (state.range(1) && !samor::bf16_matmul_supported()) return state.SkipWithError("this CPU has no AVX512-BF16");
  train_step_of(state, main_job_fixture(), state.range(2));
}

// Arguments: replicas (one thread each), bf16, padding groups.
void replica_step_of(benchmark::State& state, Fixture& fx) {
  samor::retain_freed_memory();
  const int R = static_cast<int>(state.range(0));
  samor::set_num_threads(R);  // the pool as `samor train --threads R` leaves it; the replicas do not use it
  const samor::MatmulPrecisionScope precision(precision_arg(state));
  if (state.range(1) && !samor::bf16_matmul_supported()) return state.SkipWithError("this CPU has no AVX512-BF16");
  samor::model::ThreadReplicas<StepReplica> reps(R, [&](int) { return std::make_unique<StepReplica>(fx, state.range(2)); });
  for (int i = 0; i < 2; ++i) reps.step();  // codebook init from the data, tape buffer pools
  samor::reset_tensor_memory_peak();
  for (auto _ : state) {
    benchmark::DoNotOptimize(reps.step());
    benchmark::ClobberMemory();
  }
  const auto e = fx.batch.features.extents();
  set_counters(state, fx, tokenizer_flops(fx.cfg, e[0], e[1], e[2]).train(),
               static_cast<double>(samor::nn::parameter_count<float>(reps.primary().model)));
}
void BM_train_step_replicas(benchmark::State& state, const char* config) { replica_step_of(state, fixture(config)); }
void BM_main_job_step_replicas(benchmark::State& state) { replica_step_of(state, main_job_fixture()); }

// Arguments: J, T, B (one thread).
void BM_train_step_growth(benchmark::State& state) {
  samor::retain_freed_memory();
  samor::set_num_threads(1);
  train_step_of(state, growth_fixture(state.range(0), state.range(1), state.range(2)));
}

void encode_decode_of(benchmark::State& state, Fixture& fx) {
  samor::model::PartTokenizer<float> model(fx.cfg, 1);
  const auto src = samor::model::skeleton_inputs(fx.batch);
  auto once = [&] {
    const auto codes = model.encode_codes(fx.batch.features, src);
    const auto out = model.decode_codes(codes, src, &src);
    benchmark::DoNotOptimize(out.data());
  };
  for (int i = 0; i < 2; ++i) once();
  samor::reset_tensor_memory_peak();
  for (auto _ : state) {
    once();
    benchmark::ClobberMemory();
  }
  const auto e = fx.batch.features.extents();
  set_counters(state, fx, tokenizer_flops(fx.cfg, e[0], e[1], e[2]).inference(),
               static_cast<double>(samor::nn::parameter_count<float>(model)));
}

void BM_encode_decode(benchmark::State& state, const char* config) {
  samor::retain_freed_memory();
  samor::set_num_threads(static_cast<int>(state.range(0)));
  const samor::MatmulPrecisionScope precision(precision_arg(state));
  if (state.range(1) && !samor::bf16_matmul_supported()) return state.SkipWithError("this CPU has no AVX512-BF16");
  encode_decode_of(state, fixture(config));
}

// Arguments: J, T, B (one thread).
void BM_encode_decode_growth(benchmark::State& state) {
  samor::retain_freed_memory();
  samor::set_num_threads(1);
  encode_decode_of(state, growth_fixture(state.range(0), state.range(1), state.range(2)));
}

}  // namespace

// reference: DESIGN.md's configuration (names as before); small: the main job's.
#define SAMOR_TOKENIZER_BENCH(fn, config, name) \
  BENCHMARK_CAPTURE(fn, config, #config)->Name(name)->ArgNames({"threads", "bf16"})->ArgsProduct({{1, 2}, {0, 1}}) \
      ->Unit(benchmark::kMillisecond)->UseRealTime();
SAMOR_TOKENIZER_BENCH(BM_train_step, reference, "tokenizer/train_step")
SAMOR_TOKENIZER_BENCH(BM_encode_decode, reference, "tokenizer/encode_decode")
SAMOR_TOKENIZER_BENCH(BM_train_step, small, "tokenizer_small/train_step")
SAMOR_TOKENIZER_BENCH(BM_encode_decode, small, "tokenizer_small/encode_decode")
BENCHMARK(BM_main_job_step)->Name("tokenizer_small/main_job_step")->ArgNames({"threads", "bf16", "groups"})
    ->ArgsProduct({{1, 2}, {0, 1}, {1, 4}})->Unit(benchmark::kMillisecond)->UseRealTime();
// The same steps as data-parallel replicas on the threads (ThreadReplicas: samor train's default).
BENCHMARK_CAPTURE(BM_train_step_replicas, reference, "reference")->Name("tokenizer/train_step_replicas")
    ->ArgNames({"replicas", "bf16", "groups"})->ArgsProduct({{2}, {0, 1}, {1}})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_main_job_step_replicas)->Name("tokenizer_small/main_job_step_replicas")->ArgNames({"replicas", "bf16", "groups"})
    ->ArgsProduct({{2}, {0, 1}, {4}})->Unit(benchmark::kMillisecond)->UseRealTime();

// How cost grows (issue: "step time and peak memory against J, T and batch"), one factor at a
// time around the main job's shapes J = 57, T = 32, B = 16, one thread:
//   tokenizer_small_growth/train_step/J:T:B     J 16 .. 96, T 32 .. 256, B 4 .. 64
//   tokenizer_small_growth/encode_decode/J:T:B  also J = 163 and 173 (MakeHuman's rigs), B = 1
void growth_train_args(benchmark::internal::Benchmark* b) {
  for (index_t J : {16, 24, 32, 48, 57, 64, 96}) b->Args({J, 32, 16});
  for (index_t T : {64, 128, 256}) b->Args({57, T, 16});
  for (index_t B : {4, 8, 32, 64}) b->Args({57, 32, B});
}
void growth_inference_args(benchmark::internal::Benchmark* b) {
  for (index_t J : {16, 32, 57, 96, 163, 173}) b->Args({J, 32, 1});
  for (index_t T : {64, 128, 256}) b->Args({57, T, 1});
}
BENCHMARK(BM_train_step_growth)->Name("tokenizer_small_growth/train_step")->ArgNames({"J", "T", "B"})->Apply(growth_train_args)
    ->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_encode_decode_growth)->Name("tokenizer_small_growth/encode_decode")->ArgNames({"J", "T", "B"})
    ->Apply(growth_inference_args)->Unit(benchmark::kMillisecond)->UseRealTime();
