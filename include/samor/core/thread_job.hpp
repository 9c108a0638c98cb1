// SPDX-License-Identifier: MIT
#pragma once
// A data-parallel job of N threads in one process: rank(r) is the Collective that thread r
// trains through, as a process of an MPI job does through MpiCollective. Each collective is
// a meeting of all N threads: every thread publishes its buffer, each sums (or takes the
// maximum of) one slice of the elements over the ranks in rank order, then writes that slice
// into every rank's buffer, so every thread receives the same bits.
//
//   samor::ThreadJob job(2);
//   // on thread r (0 or 1), each with its own replica:
//   trainer_r.distribute(job.rank(r));
//
// A thread that fails outside a collective calls abort(): the others, waiting in one or
// arriving at the next, throw JobAborted instead of waiting for it forever.

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <samor/core/collective.hpp>
#include <samor/core/error.hpp>

namespace samor {

/// Thrown in the threads of a ThreadJob that another thread of it abandoned.
class JobAborted : public error {
 public:
  using error::error;
};

class ThreadJob {
 public:
  explicit ThreadJob(int threads) : size_(threads) {
    if (threads < 1) throw error("samor::ThreadJob: a job needs at least one thread, not " + std::to_string(threads));
    slots_.assign(static_cast<std::size_t>(threads), nullptr);
    counts_.assign(static_cast<std::size_t>(threads), 0);
    values_.assign(static_cast<std::size_t>(threads), 0);
    for (int r = 0; r < threads; ++r) ranks_.push_back(std::make_unique<Rank>(*this, r));
  }
  ThreadJob(const ThreadJob&) = delete;
  ThreadJob& operator=(const ThreadJob&) = delete;

  int size() const noexcept { return size_; }
  /// The Collective of thread r (0 .. size() - 1); valid as long as the job.
  Collective& rank(int r) {
    if (r < 0 || r >= size_) throw error("samor::ThreadJob::rank: " + std::to_string(r) + " is not in [0, " + std::to_string(size_) + ")");
    return *ranks_[static_cast<std::size_t>(r)];
  }
  /// Wakes every thread waiting in a collective, and fails every later one, with JobAborted.
  void abort() {
    {
      std::lock_guard<std::mutex> lk(mutex_);
      aborted_.store(true, std::memory_order_release);
    }
    cv_.notify_all();
  }
  bool aborted() const noexcept { return aborted_.load(std::memory_order_acquire); }

 private:
  class Rank final : public Collective {
   public:
    Rank(ThreadJob& job, int rank) : job_(job), rank_(rank) {}
    int rank() const noexcept override { return rank_; }
    int size() const noexcept override { return job_.size_; }
    void sum(float* data, std::size_t n) override { job_.reduce(rank_, data, n, partial_f_, [](float a, float b) { return a + b; }); }
    void sum(double* data, std::size_t n) override { job_.reduce(rank_, data, n, partial_d_, [](double a, double b) { return a + b; }); }
    void max(double* data, std::size_t n) override {
      job_.reduce(rank_, data, n, partial_d_, [](double a, double b) { return std::max(a, b); });
    }
    std::vector<long long> all_gather(long long value) override { return job_.gather(rank_, value); }
    using Collective::max;
    using Collective::sum;

   private:
    ThreadJob& job_;
    int rank_;
    std::vector<float> partial_f_;  // this rank's slice of a sum on its way to every buffer
    std::vector<double> partial_d_;
  };

  // Every thread of the job arrives before any leaves. Spins briefly first: the threads of a
  // training step meet within microseconds of each other, and a sleep and a wake-up through
  // the kernel cost tens of microseconds.
  void meet() {
    if (aborted()) throw JobAborted("samor::ThreadJob: another thread of the job failed");
    const unsigned long long gen = generation_.load(std::memory_order_acquire);
    if (arrived_.fetch_add(1, std::memory_order_acq_rel) + 1 == size_) {
      arrived_.store(0, std::memory_order_relaxed);  // before the others can arrive at the next meeting
      {
        std::lock_guard<std::mutex> lk(mutex_);
        generation_.store(gen + 1, std::memory_order_release);
      }
      cv_.notify_all();
      return;
    }
    for (int i = 0; i < spin_iterations && generation_.load(std::memory_order_acquire) == gen && !aborted(); ++i) {
#if defined(__x86_64__) || defined(__i386__)
      __builtin_ia32_pause();
#endif
    }
    if (generation_.load(std::memory_order_acquire) == gen) {
      std::unique_lock<std::mutex> lk(mutex_);
      cv_.wait(lk, [&] { return generation_.load(std::memory_order_acquire) != gen || aborted(); });
    }
    if (generation_.load(std::memory_order_acquire) == gen) throw JobAborted("samor::ThreadJob: another thread of the job failed");
  }

  // [begin, end) of the n elements that rank r combines.
  std::pair<std::size_t, std::size_t> slice(int r, std::size_t n) const {
    const auto p = static_cast<std::size_t>(size_), q = static_cast<std::size_t>(r);
    return {n * q / p, n * (q + 1) / p};
  }

  template <class V, class Op>
  void reduce(int r, V* data, std::size_t n, std::vector<V>& partial, Op op) {
    if (size_ == 1) return;
    slots_[static_cast<std::size_t>(r)] = data;
    counts_[static_cast<std::size_t>(r)] = n;
    meet();
    for (int q = 0; q < size_; ++q)
      if (counts_[static_cast<std::size_t>(q)] != n)  // every thread sees the same counts, so all throw
        throw error("samor::ThreadJob: a collective of " + std::to_string(n) + " values on thread " + std::to_string(r) + " met one of " +
                    std::to_string(counts_[static_cast<std::size_t>(q)]) + " on thread " + std::to_string(q));
    const auto [b, e] = slice(r, n);
    partial.resize(e - b);
    for (std::size_t i = b; i < e; ++i) {
      V acc = static_cast<const V*>(slots_[0])[i];
      for (int q = 1; q < size_; ++q) acc = op(acc, static_cast<const V*>(slots_[static_cast<std::size_t>(q)])[i]);
      partial[i - b] = acc;
    }
    meet();  // every slice is combined: no thread reads a buffer any more
    for (int q = 0; q < size_; ++q) std::copy(partial.begin(), partial.end(), static_cast<V*>(slots_[static_cast<std::size_t>(q)]) + b);
    meet();  // every buffer holds every slice
  }

  std::vector<long long> gather(int r, long long value) {
    if (size_ == 1) return {value};
    values_[static_cast<std::size_t>(r)] = value;
    meet();
    std::vector<long long> out = values_;
    meet();  // all read before a next gather writes
    return out;
  }

  static constexpr int spin_iterations = 4000;
  int size_;
  std::vector<void*> slots_;         // each rank's buffer in the collective under way
  std::vector<std::size_t> counts_;  // and its length
  std::vector<long long> values_;    // all_gather's values
  std::vector<std::unique_ptr<Rank>> ranks_;
  std::atomic<int> arrived_{0};
  std::atomic<unsigned long long> generation_{0};
  std::atomic<bool> aborted_{false};
  std::mutex mutex_;
  std::condition_variable cv_;
};

}  // namespace samor
