// SPDX-License-Identifier: MIT
#pragma once
// The library's thread pool: a fixed set of workers that run a static partition
// of a task range. The partition depends only on the range and the thread count,
// so results are deterministic for a given thread count.

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdlib>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

#include <samor/core/shape.hpp>

namespace samor {

namespace detail {

class ThreadPool {
 public:
  static ThreadPool& instance() {
    static ThreadPool pool;
    return pool;
  }

  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;
  ~ThreadPool() { stop_workers(); }

  int num_threads() const noexcept { return num_threads_; }

  /// Whether this thread runs its kernels alone, as a process of one thread would (a
  /// SerialKernels scope); num_threads() is 1 there.
  static bool serial_here() noexcept { return serial_scope_; }
  static void set_serial_here(bool on) noexcept { serial_scope_ = on; }

  void set_num_threads(int n) {
    if (n < 1) throw error("samor::set_num_threads: the thread count must be >= 1");
    std::lock_guard<std::mutex> run_lock(run_mutex_);
    stop_workers();
    num_threads_ = n;
    start_workers();
  }

  // Runs f(chunk) for chunk in [0, chunks) on up to num_threads() threads; chunk c
  // runs on thread c % num_threads. Nested calls from inside a task run serially.
  void run(int chunks, const std::function<void(int)>& f) {
    if (chunks <= 0) return;
    if (chunks == 1 || num_threads_ == 1 || in_task_ || serial_scope_) {
      for (int c = 0; c < chunks; ++c) f(c);
      return;
    }
    std::lock_guard<std::mutex> run_lock(run_mutex_);
    std::exception_ptr first_error;
    {
      std::unique_lock<std::mutex> lk(mutex_);
      task_ = &f;
      task_chunks_ = chunks;
      errors_.assign(static_cast<std::size_t>(num_threads_), nullptr);
      pending_.store(num_threads_ - 1, std::memory_order_relaxed);
      generation_.fetch_add(1, std::memory_order_release);
    }
    cv_start_.notify_all();
    run_share(0, f);
    // The workers usually finish within microseconds of this thread: wait for them spinning
    // first (a sleep and a wake-up through the kernel cost tens of microseconds here).
    for (int i = 0; i < spin_iterations && pending_.load(std::memory_order_acquire) != 0; ++i) spin_pause();
    {
      std::unique_lock<std::mutex> lk(mutex_);
      cv_done_.wait(lk, [&] { return pending_.load(std::memory_order_acquire) == 0; });
      task_ = nullptr;
      for (auto& e : errors_)
        if (e && !first_error) first_error = e;
    }
    if (first_error) std::rethrow_exception(first_error);
  }

 private:
  ThreadPool() {
    int n = static_cast<int>(std::thread::hardware_concurrency());
    if (const char* env = std::getenv("SAMOR_NUM_THREADS")) {
      const int v = std::atoi(env);
      if (v > 0) n = v;
    }
    num_threads_ = std::max(1, n);
    start_workers();
  }

  void run_share(int thread, const std::function<void(int)>& f) {
    in_task_ = true;
    try {
      for (int c = thread; c < task_chunks_; c += num_threads_) f(c);
    } catch (...) {
      errors_[static_cast<std::size_t>(thread)] = std::current_exception();
    }
    in_task_ = false;
  }

  // `seen` starts at the generation current when the worker was created, so a
  // restarted pool does not replay the last task.
  void worker(int thread, unsigned long long seen) {
    for (;;) {
      // Spin a little before sleeping: parallel regions come in quick succession.
      for (int i = 0; i < spin_iterations && generation_.load(std::memory_order_acquire) == seen &&
                      !stopping_.load(std::memory_order_relaxed);
           ++i)
        spin_pause();
      const std::function<void(int)>* task = nullptr;
      {
        std::unique_lock<std::mutex> lk(mutex_);
        cv_start_.wait(lk, [&] { return stopping_.load() || generation_.load() != seen; });
        if (stopping_) return;
        seen = generation_.load();
        task = task_;
      }
      run_share(thread, *task);
      if (pending_.fetch_sub(1, std::memory_order_acq_rel) == 1) {
        std::lock_guard<std::mutex> lk(mutex_);  // the waiter checks pending_ under this lock
        cv_done_.notify_one();
      }
    }
  }

  static void spin_pause() noexcept {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#endif
  }

  void start_workers() {
    stopping_.store(false);
    const unsigned long long gen = generation_.load();
    for (int t = 1; t < num_threads_; ++t) workers_.emplace_back([this, t, gen] { worker(t, gen); });
  }
  void stop_workers() {
    {
      std::lock_guard<std::mutex> lk(mutex_);
      stopping_.store(true);
    }
    cv_start_.notify_all();
    for (auto& w : workers_) w.join();
    workers_.clear();
  }

  int num_threads_ = 1;
  std::vector<std::thread> workers_;
  std::mutex run_mutex_;  // one parallel region at a time
  std::mutex mutex_;
  std::condition_variable cv_start_, cv_done_;
  const std::function<void(int)>* task_ = nullptr;
  int task_chunks_ = 0;
  std::atomic<int> pending_{0};
  std::atomic<unsigned long long> generation_{0};
  std::atomic<bool> stopping_{false};
  // About 20-40 microseconds of pause instructions: longer than the gap between the parallel
  // regions of a training step, short enough not to hold a core that another process needs.
  static constexpr int spin_iterations = 2000;
  std::vector<std::exception_ptr> errors_;
  static inline thread_local bool in_task_ = false;
  static inline thread_local bool serial_scope_ = false;
};

}  // namespace detail

/// Number of threads samor's kernels use (default: hardware threads, or $SAMOR_NUM_THREADS).
/// 1 on a thread under SerialKernels.
inline int num_threads() { return detail::ThreadPool::serial_here() ? 1 : detail::ThreadPool::instance().num_threads(); }

/// Sets the number of threads samor's kernels use (>= 1). Not to be called from inside a kernel.
inline void set_num_threads(int n) { detail::ThreadPool::instance().set_num_threads(n); }

/// While alive, samor's kernels called from this thread run on this thread alone, never on the
/// pool, and num_threads() is 1 on it: the thread computes as a process of one thread does. For
/// a thread that is itself one of several working side by side (the data-parallel replicas of
/// training/thread_replicas.hpp).
class SerialKernels {
 public:
  SerialKernels() noexcept : before_(detail::ThreadPool::serial_here()) { detail::ThreadPool::set_serial_here(true); }
  ~SerialKernels() { detail::ThreadPool::set_serial_here(before_); }
  SerialKernels(const SerialKernels&) = delete;
  SerialKernels& operator=(const SerialKernels&) = delete;

 private:
  bool before_;
};

/// Splits [0, n) into at most num_threads() contiguous ranges of at least `grain`
/// items and runs f(begin, end) on each, in parallel. The split depends only on
/// n, grain and the thread count.
template <class F>
void parallel_for(index_t n, index_t grain, F&& f) {
  if (n <= 0) return;
  const index_t threads = num_threads();
  const index_t chunks = std::max<index_t>(1, std::min<index_t>(threads, n / std::max<index_t>(grain, 1)));
  if (chunks == 1) {
    f(index_t{0}, n);
    return;
  }
  const std::function<void(int)> task = [&](int c) {
    const index_t b = n * c / chunks, e = n * (c + 1) / chunks;
    if (b < e) f(b, e);
  };
  detail::ThreadPool::instance().run(static_cast<int>(chunks), task);
}

}  // namespace samor
