// SPDX-License-Identifier: MIT
#pragma once
// Data-parallel training on the threads of one process: N replicas of a trainer (each built
// from the same configuration, data and seed), replica r distributed over rank r of a
// ThreadJob and stepped on a thread of its own, every kernel of it on that thread alone
// (SerialKernels). It is the MPI job of N processes of one thread each (the trainers'
// distribute), without MPI: each replica works on its share of every batch, the gradients and
// the quantizer's statistics are summed over the replicas, and all take the same step. At the
// training step's small shapes this beats one replica whose kernels are split over the
// threads (fewer, larger pieces of work per thread and no hand-off per operation;
// bench/RESULTS.md).
//
//   samor::model::ThreadReplicas<TokenizerTrainer> replicas(2, [&](int) {
//     return std::make_unique<TokenizerTrainer>(cfg, data, seed, steps); });
//   while (replicas.steps() < steps) auto log = replicas.step();   // replica 0's log
//   replicas.primary().save("run/checkpoint.safetensors");
//
// A replica that throws aborts the job (the others leave their collectives) and the first
// error that is not that abort is rethrown by the call; the replicas are then out of step.

#include <condition_variable>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/thread_job.hpp>
#include <samor/core/threads.hpp>

namespace samor::model {

template <class Trainer>
class ThreadReplicas {
 public:
  /// `make(r)` returns replica r's trainer (std::unique_ptr<Trainer>), built alike for every r.
  template <class Make>
  ThreadReplicas(int replicas, Make&& make) : job_(replicas) {
    for (int r = 0; r < replicas; ++r) {
      trainers_.push_back(make(r));
      if (!trainers_.back()) throw error("samor::model::ThreadReplicas: the factory returned no trainer for replica " + std::to_string(r));
      trainers_.back()->distribute(job_.rank(r));
    }
    errors_.resize(static_cast<std::size_t>(replicas));
    for (int r = 1; r < replicas; ++r) workers_.emplace_back([this, r] { work(r); });
  }
  ThreadReplicas(const ThreadReplicas&) = delete;
  ThreadReplicas& operator=(const ThreadReplicas&) = delete;
  ~ThreadReplicas() {
    {
      std::lock_guard<std::mutex> lk(mutex_);
      stopping_ = true;
    }
    start_.notify_all();
    for (auto& w : workers_) w.join();
  }

  int size() const noexcept { return job_.size(); }
  /// Replica 0: what logs, saves and is read.
  Trainer& primary() noexcept { return *trainers_.front(); }
  const Trainer& primary() const noexcept { return *trainers_.front(); }
  Trainer& replica(int r) { return *trainers_.at(static_cast<std::size_t>(r)); }

  /// f(trainer, r) on every replica at once, replica 0 on the calling thread; returns when
  /// all have finished. Every collective of a replica must be called by all of them in f.
  void each(const std::function<void(Trainer&, int)>& f) {
    {
      std::lock_guard<std::mutex> lk(mutex_);
      task_ = &f;
      pending_ = size() - 1;
      ++generation_;
      for (auto& e : errors_) e = nullptr;
    }
    start_.notify_all();
    {
      SerialKernels alone;  // replica 0's kernels on this thread, as the others' on theirs
      run(0, f);
    }
    {
      std::unique_lock<std::mutex> lk(mutex_);
      done_.wait(lk, [&] { return pending_ == 0; });
      task_ = nullptr;
    }
    std::exception_ptr first, aborted;
    for (const auto& e : errors_) {
      if (!e) continue;
      try {
        std::rethrow_exception(e);
      } catch (const JobAborted&) {
        if (!aborted) aborted = e;
      } catch (...) {
        if (!first) first = e;
      }
    }
    if (first) std::rethrow_exception(first);
    if (aborted) std::rethrow_exception(aborted);
  }

  /// One step of every replica (each its share of the batch); replica 0's log.
  auto step() {
    decltype(primary().step()) out{};
    each([&](Trainer& t, int r) {
      auto s = t.step();
      if (r == 0) out = std::move(s);
    });
    return out;
  }
  /// Validation split over the replicas; replica 0's result (the job's means).
  template <class... A>
  auto validate(A... args) {
    decltype(primary().validate(args...)) out{};
    each([&](Trainer& t, int r) {
      auto v = t.validate(args...);
      if (r == 0) out = std::move(v);
    });
    return out;
  }
  /// Throws where a replica differs from replica 0 (parameters, buffers, step).
  void check_replicas() {
    each([](Trainer& t, int) { t.check_replicas(); });
  }
  long long steps() const noexcept { return primary().steps(); }
  double trained_seconds() const noexcept { return primary().trained_seconds(); }
  void set_trained_seconds(double s) {
    for (auto& t : trainers_) t->set_trained_seconds(s);
  }

 private:
  void run(int r, const std::function<void(Trainer&, int)>& f) {
    try {
      f(*trainers_[static_cast<std::size_t>(r)], r);
    } catch (...) {
      errors_[static_cast<std::size_t>(r)] = std::current_exception();
      job_.abort();
    }
  }
  void work(int r) {
    SerialKernels alone;  // this replica's kernels on this thread
    unsigned long long seen = 0;
    for (;;) {
      const std::function<void(Trainer&, int)>* task = nullptr;
      {
        std::unique_lock<std::mutex> lk(mutex_);
        start_.wait(lk, [&] { return stopping_ || generation_ != seen; });
        if (stopping_) return;
        seen = generation_;
        task = task_;
      }
      run(r, *task);
      {
        std::lock_guard<std::mutex> lk(mutex_);
        --pending_;
      }
      done_.notify_one();
    }
  }

  ThreadJob job_;
  std::vector<std::unique_ptr<Trainer>> trainers_;
  std::vector<std::thread> workers_;
  std::vector<std::exception_ptr> errors_;
  std::mutex mutex_;
  std::condition_variable start_, done_;
  const std::function<void(Trainer&, int)>* task_ = nullptr;
  int pending_ = 0;
  unsigned long long generation_ = 0;
  bool stopping_ = false;
};

}  // namespace samor::model
