// SPDX-License-Identifier: MIT
#pragma once
// What every samor trainer does around its own losses, written once: the learning-rate plan
// (warmup, then a cosine over the run's steps or over the caller's clock), the update (backward,
// the gradient sum over a data-parallel job, norm clipping, Adam), the step count, the batch
// generator, the run's part of a checkpoint (step, generators, plan, clock, job size) and the
// replica checks of a job. A trainer derives from TrainingLoop<T> and supplies the sampling,
// the losses, the logging and what its checkpoint holds beyond that.
//
//   class MyTrainer : public samor::model::TrainingLoop<float> {
//    public:
//     MyTrainer(...) : TrainingLoop({"my", "MyTrainer", lr, warmup, clip, steps}, adam_options, seed), model_(...) {
//       attach(nn::parameters<float>(model_), nn::buffers<float>(model_));
//     }
//     Log step() {
//       auto l = model_.losses(fresh_tape(), sample(data_rng()));  // this trainer's batch and losses
//       const UpdateLog u = update(l.total);                      // backward, job sum, clip, Adam, ++step
//       return {steps(), u.lr, u.total};
//     }
//   };

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/collective.hpp>
#include <samor/core/precision.hpp>
#include <samor/core/random.hpp>
#include <samor/io/checkpoint.hpp>
#include <samor/optim/adam.hpp>
#include <samor/optim/schedule.hpp>
#include <samor/training/data_parallel.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// What a trainer tells the loop about itself.
struct LoopSettings {
  std::string prefix;     // of its checkpoint metadata keys: "tokenizer" -> tokenizer.total_steps, ...
  std::string who;        // for messages: "samor::model::TokenizerTrainer"
  double lr = 0;          // the peak learning rate; the cosine ends at lr / 10
  long long warmup = 0;   // steps of linear warmup
  double grad_clip = 0;   // the gradients' global norm is clipped to this
  long long total_steps = 0;  // the planned length (0: unknown, or planned by time)
};

/// What one update did.
struct UpdateLog {
  double total = 0;  // the loss it followed (this process's share of it, in a job)
  double lr = 0, grad_norm = 0;
  double reduce_seconds = 0;  // summing the gradients over a data-parallel job
};

template <class T>
class TrainingLoop {
  static_assert(std::is_floating_point_v<T>, "samor::model::TrainingLoop: T is the model's floating-point type");

 public:
  long long steps() const noexcept { return step_; }

  /// The learning rate at a step.
  double lr_at(long long step) const {
    return optim::planned_lr(plan_, step, trained_seconds_, settings_.warmup, settings_.lr, settings_.lr / 10);
  }

  /// A run planned by wall time instead of steps: the cosine decay follows the caller's
  /// clock (set_trained_seconds) over `seconds`. Ignored when the run has a step plan.
  void plan_time(double seconds) { plan_.time_budget = seconds; }
  /// The caller's clock: seconds trained so far, earlier processes of a resumed run included.
  void set_trained_seconds(double seconds) noexcept { trained_seconds_ = seconds; }
  double trained_seconds() const noexcept { return trained_seconds_; }
  const optim::RunPlan& plan() const noexcept { return plan_; }

  Collective& job() const noexcept { return *job_; }

  /// A hash of the parameters, the buffers and the step: equal on every process of a job
  /// whose replicas are in step.
  std::uint64_t replica_hash() const { return model::replica_hash<T>({&params_, &buffers_}, step_); }

  /// Every process of the job checks that all replicas are the same (call it on all of them
  /// together); throws samor::error naming the processes that differ from process 0.
  void check_replicas() const { model::check_replicas(*job_, replica_hash(), step_, settings_.who); }

 protected:
  /// data_seed: the batch generator's seed (each trainer derives its own from the run's seed).
  TrainingLoop(LoopSettings settings, const optim::AdamOptions& adam, std::uint64_t data_seed)
      : settings_(std::move(settings)), data_rng_(data_seed), plan_{settings_.total_steps, 0.0}, adam_(adam) {}

  // The loop keeps references into the model: a trainer is neither copied nor moved.
  TrainingLoop(const TrainingLoop&) = delete;
  TrainingLoop& operator=(const TrainingLoop&) = delete;

  /// The model's parameters (trained) and buffers (saved, hashed, not trained). Call once the
  /// model exists.
  void attach(std::vector<nn::ParamRef<T>> params, std::vector<nn::ParamRef<T>> buffers = {}) {
    params_ = std::move(params);
    buffers_ = std::move(buffers);
  }

  /// Trains as one process of `job` (see the trainers' distribute); at most `batch` processes.
  void join(Collective& job, long long batch, const char* items) {
    check_job_size(job, batch, settings_.who, items);
    job_ = &job;
  }

  /// The tape a step records on, cleared and with the gradients zeroed.
  Tape<T>& fresh_tape() {
    tape_.clear();
    for (const auto& p : params_) std::fill_n(p.grad, p.size, T(0));
    return tape_;
  }

  /// Backward from `total` (recorded on fresh_tape()), the job's gradient sum, clipping, the
  /// step's learning rate and Adam; counts the step and clears the tape (every Var of the step
  /// is gone after it: read what the log needs first).
  UpdateLog update(const Var<T, 0>& total) {
    backward(total);
    UpdateLog u;
    u.total = static_cast<double>(total.item());
    u.reduce_seconds = reduce_(params_, *job_);
    u.grad_norm = optim::clip_grad_norm(params_, settings_.grad_clip);
    u.lr = lr_at(step_);
    adam_.options().lr = u.lr;
    adam_.step(params_);
    ++step_;
    tape_.clear();
    return u;
  }

  Rng& data_rng() noexcept { return data_rng_; }
  const std::vector<nn::ParamRef<T>>& params() const noexcept { return params_; }
  const std::vector<nn::ParamRef<T>>& buffers() const noexcept { return buffers_; }

  /// The run's part of a checkpoint: the step, the batch generator, the plan, the clock and the
  /// job that wrote it (any job size may resume it). The trainer adds its configuration and
  /// generators to `st`, then calls write_checkpoint.
  io::TrainingState run_state() const {
    io::TrainingState st;
    st.step = step_;
    st.rngs["data"] = data_rng_.state();
    st.metadata[settings_.prefix + ".total_steps"] = std::to_string(plan_.total_steps);
    st.metadata[settings_.prefix + ".time_budget"] = std::to_string(plan_.time_budget);
    st.metadata[settings_.prefix + ".trained_seconds"] = std::to_string(trained_seconds_);
    st.metadata[settings_.prefix + ".processes"] = std::to_string(job_->size());
    // What the products ran at (core/precision.hpp): a resumed run continues at it (samor train).
    st.metadata[settings_.prefix + ".matmul_precision"] = std::string(to_string(effective_matmul_precision()));
    return st;
  }

  /// Parameters, Adam's moments, buffers and `st` (from run_state) to `path`.
  void write_checkpoint(const std::filesystem::path& path, const io::TrainingState& st) const {
    io::save_checkpoint(path, params_, &adam_, st, buffers_);
  }

  /// Loads what write_checkpoint wrote and restores the step, the plan, the clock and the batch
  /// generator; returns the state for the trainer's own generators. The caller has checked that
  /// the checkpoint is a training state of its configuration.
  io::TrainingState read_checkpoint(const std::filesystem::path& path) {
    auto st = io::load_checkpoint(path, params_, &adam_, buffers_);
    step_ = st.step;
    optim::restore_plan(st.metadata, settings_.prefix, plan_, trained_seconds_);
    if (st.rngs.count("data")) data_rng_.set_state(st.rngs.at("data"));
    return st;
  }

 private:
  LoopSettings settings_;
  Rng data_rng_;
  optim::RunPlan plan_;
  double trained_seconds_ = 0;
  long long step_ = 0;
  std::vector<nn::ParamRef<T>> params_, buffers_;
  optim::Adam<T> adam_;
  Tape<T> tape_;
  Collective* job_ = &single_process();
  GradientReducer<T> reduce_;
};

/// Seconds since `t0` on the steady clock (a step's wall time).
inline double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class TrainingLoop<float>);

}  // namespace samor::model
