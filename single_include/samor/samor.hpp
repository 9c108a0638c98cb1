// SPDX-License-Identifier: MIT
// samor, single-header edition. GENERATED FILE, DO NOT EDIT:
// made from include/samor/samor.hpp by `python3 tools/amalgamate.py`.
#pragma once
// ---- begin samor/samor.hpp ----
// Everything samor offers, one include.

// ---- begin samor/core.hpp ----
// The tensor core: shapes, storage, expressions, views, reductions, matmul,
// indexing ops, random fill, the thread pool and the collectives of a data-parallel job.

// ---- begin samor/core/error.hpp ----
// The exception hierarchy and the internal assertion macro.

#include <stdexcept>
#include <string>

namespace samor {

/// Base of every exception samor throws for something a caller can get wrong.
class error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Dynamic shape mismatch, out-of-range axis or index. The message names the shapes.
class shape_error : public error {
 public:
  using error::error;
};

/// Malformed input text (BVH, JSON ...). The message names file and line.
class parse_error : public error {
 public:
  using error::error;
};

/// A file that cannot be read or written, or whose contents do not match what was asked.
class io_error : public error {
 public:
  using error::error;
};

/// Thrown by SAMOR_ASSERT when SAMOR_ASSERT_THROWS is defined (the tests do).
class assertion_error : public error {
 public:
  using error::error;
};

}  // namespace samor

// SAMOR_ASSERT checks internal invariants. Off under NDEBUG unless SAMOR_ASSERT_THROWS
// is defined; a user may define SAMOR_ASSERT before including samor to route it elsewhere.
#ifndef SAMOR_ASSERT
#if defined(SAMOR_ASSERT_THROWS)
#define SAMOR_ASSERT(cond)                                                              \
  do {                                                                                  \
    if (!(cond))                                                                        \
      throw ::samor::assertion_error(std::string(__FILE__ ":") + std::to_string(__LINE__) + \
                                     ": assertion failed: " #cond);                     \
  } while (0)
#elif defined(NDEBUG)
#define SAMOR_ASSERT(cond) ((void)0)
#else
#include <cassert>
#define SAMOR_ASSERT(cond) assert(cond)
#endif
#endif
// ---- end samor/core/error.hpp ----
// ---- begin samor/core/version.hpp ----

/// Library version, bumped with every release.
#define SAMOR_VERSION_MAJOR 0
#define SAMOR_VERSION_MINOR 1
#define SAMOR_VERSION_PATCH 0

namespace samor {

/// "MAJOR.MINOR.PATCH" of the headers in use.
inline constexpr const char* version_string() noexcept { return "0.1.0"; }

}  // namespace samor
// ---- end samor/core/version.hpp ----
// ---- begin samor/core/shape.hpp ----
// Shape<E...>: a static rank with each extent either a compile-time constant or
// samor::dynamic. Also the runtime helpers every tensor uses: extents arrays,
// their printing, contiguous strides and the NumPy broadcasting rule.

#include <array>
#include <cstddef>
#include <string>
#include <utility>


namespace samor {

/// Signed index and extent type used everywhere (like Eigen::Index).
using index_t = std::ptrdiff_t;

/// Marks an extent known only at run time.
inline constexpr index_t dynamic = -1;

/// Runtime extents or strides of a rank-R tensor.
template <std::size_t R>
using extents_t = std::array<index_t, R>;

/// A tensor shape: rank sizeof...(E), extent i is E_i or samor::dynamic.
template <index_t... E>
struct Shape {
  static_assert(((E == dynamic || E >= 0) && ...),
                "samor::Shape: an extent must be >= 0 or samor::dynamic");
  static constexpr std::size_t rank = sizeof...(E);
  static constexpr extents_t<rank> static_extents{E...};
  /// True when every extent is a compile-time constant (the tensor stores no shape).
  static constexpr bool is_static = ((E != dynamic) && ...);
  /// Number of elements when static, samor::dynamic otherwise.
  static constexpr index_t static_size = is_static ? (index_t{1} * ... * (E < 0 ? 1 : E)) : dynamic;
};

template <class S>
inline constexpr bool is_shape_v = false;
template <index_t... E>
inline constexpr bool is_shape_v<Shape<E...>> = true;

namespace detail {
template <class Seq>
struct dynamic_shape_impl;
template <std::size_t... I>
struct dynamic_shape_impl<std::index_sequence<I...>> {
  using type = Shape<((void)I, dynamic)...>;
};

template <const auto& Arr, class Seq>
struct shape_from_array_impl;
template <const auto& Arr, std::size_t... I>
struct shape_from_array_impl<Arr, std::index_sequence<I...>> {
  using type = Shape<Arr[I]...>;
};
}  // namespace detail

/// Shape<dynamic, ..., dynamic> of rank R.
template <std::size_t R>
using dynamic_shape = typename detail::dynamic_shape_impl<std::make_index_sequence<R>>::type;

/// Turns a constexpr std::array of extents into a Shape.
template <const auto& Arr>
using shape_from_array =
    typename detail::shape_from_array_impl<Arr, std::make_index_sequence<Arr.size()>>::type;

/// "(2, 3, dynamic)" style text of a runtime extents array.
template <std::size_t R>
std::string shape_string(const extents_t<R>& e) {
  std::string s = "(";
  for (std::size_t i = 0; i < R; ++i) {
    if (i) s += ", ";
    s += e[i] == dynamic ? std::string("dynamic") : std::to_string(e[i]);
  }
  if (R == 1) s += ",";
  return s + ")";
}

/// Product of the extents.
template <std::size_t R>
constexpr index_t product(const extents_t<R>& e) noexcept {
  index_t n = 1;
  for (std::size_t i = 0; i < R; ++i) n *= e[i];
  return n;
}

/// Row-major (C order) strides of extents e, in elements.
template <std::size_t R>
constexpr extents_t<R> contiguous_strides(const extents_t<R>& e) noexcept {
  extents_t<R> s{};
  index_t acc = 1;
  for (std::size_t i = R; i-- > 0;) {
    s[i] = acc;
    acc *= e[i];
  }
  return s;
}

/// Throws shape_error unless e has the static extents of S.
template <class S>
void check_extents(const extents_t<S::rank>& e, const char* what) {
  for (std::size_t i = 0; i < S::rank; ++i) {
    if (e[i] < 0)
      throw shape_error(std::string(what) + ": negative extent in " + shape_string(e));
    if (S::static_extents[i] != dynamic && S::static_extents[i] != e[i])
      throw shape_error(std::string(what) + ": extents " + shape_string(e) +
                        " do not match the static shape " + shape_string(S::static_extents));
  }
}

/// Normalizes a possibly negative axis (-1 = last) and throws shape_error when out of range.
inline std::size_t normalize_axis(index_t axis, std::size_t rank, const char* what) {
  const index_t r = static_cast<index_t>(rank);
  const index_t a = axis < 0 ? axis + r : axis;
  if (a < 0 || a >= r)
    throw shape_error(std::string(what) + ": axis " + std::to_string(axis) +
                      " is out of range for rank " + std::to_string(rank));
  return static_cast<std::size_t>(a);
}

namespace detail {

// Combines two extents under NumPy broadcasting; static-only reasoning.
// Returns -2 when two static extents conflict.
constexpr index_t broadcast_extent(index_t a, index_t b) {
  if (a == 1) return b;
  if (b == 1) return a;
  if (a == dynamic) return b;
  if (b == dynamic) return a;
  return a == b ? a : -2;
}

template <class A, class B>
struct broadcast_shape_impl {
  static constexpr std::size_t rank = A::rank > B::rank ? A::rank : B::rank;
  static constexpr extents_t<rank> compute() {
    extents_t<rank> r{};
    for (std::size_t i = 0; i < rank; ++i) {
      const std::size_t pa = rank - A::rank, pb = rank - B::rank;
      const index_t a = i < pa ? 1 : A::static_extents[i - pa];
      const index_t b = i < pb ? 1 : B::static_extents[i - pb];
      r[i] = broadcast_extent(a, b);
    }
    return r;
  }
  static constexpr extents_t<rank> value = compute();
  static constexpr bool ok = [] {
    for (std::size_t i = 0; i < rank; ++i)
      if (value[i] == -2) return false;
    return true;
  }();
  static constexpr extents_t<rank> cleaned = [] {
    extents_t<rank> r = value;
    for (auto& x : r)
      if (x == -2) x = dynamic;
    return r;
  }();
};

}  // namespace detail

/// The static shape of broadcasting A against B (right-aligned, NumPy rules).
/// Mismatched static extents are a compile error.
template <class A, class B>
struct broadcast_shape {
  using impl = detail::broadcast_shape_impl<A, B>;
  static_assert(impl::ok, "samor: static shapes do not broadcast (each extent pair must be equal or 1)");
  using type = shape_from_array<impl::cleaned>;
};
template <class A, class B>
using broadcast_shape_t = typename broadcast_shape<A, B>::type;

namespace detail {
// Out of line and cold, so that the loop of broadcast_extents inlines into its callers.
template <std::size_t RA, std::size_t RB>
[[noreturn, gnu::noinline, gnu::cold]] void throw_not_broadcastable(const extents_t<RA>& a,
                                                                    const extents_t<RB>& b,
                                                                    const char* what) {
  throw shape_error(std::string(what) + ": shapes " + shape_string(a) + " and " + shape_string(b) +
                    " do not broadcast");
}
}  // namespace detail

/// Runtime NumPy broadcast of two extents arrays; throws shape_error naming both.
template <std::size_t RA, std::size_t RB>
auto broadcast_extents(const extents_t<RA>& a, const extents_t<RB>& b, const char* what) {
  constexpr std::size_t R = RA > RB ? RA : RB;
  extents_t<R> r{};
  for (std::size_t i = 0; i < R; ++i) {
    const std::size_t pa = R - RA, pb = R - RB;
    const index_t x = i < pa ? 1 : a[i - pa];
    const index_t y = i < pb ? 1 : b[i - pb];
    if (x != y && x != 1 && y != 1) detail::throw_not_broadcastable(a, b, what);
    r[i] = x == 1 ? y : x;
  }
  return r;
}

/// True when `from` broadcasts to `to` (right-aligned; each extent equal or 1).
template <std::size_t RF, std::size_t RT>
constexpr bool broadcasts_to(const extents_t<RF>& from, const extents_t<RT>& to) noexcept {
  if (RF > RT) return false;
  for (std::size_t i = 0; i < RF; ++i) {
    const index_t f = from[i], t = to[i + (RT - RF)];
    if (f != t && f != 1) return false;
  }
  return true;
}

}  // namespace samor
// ---- end samor/core/shape.hpp ----
// ---- begin samor/core/storage.hpp ----
// AlignedBuffer: the owning, 64-byte aligned element storage behind Tensor; tensor_memory():
// how many bytes of it are live, and the most that were at once.

#include <atomic>
#include <cstddef>
#include <cstring>
#include <new>
#include <type_traits>
#include <utility>


#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace samor {

/// For training programs: asks the C allocator to keep freed memory for reuse instead of
/// handing it back to the system (glibc: no allocation served by its own mmap, and no heap
/// trimming). Steps that allocate and free the same large temporaries then stop paying for
/// fresh zeroed pages (measured: about 30% of a tokenizer training step on this machine; with
/// mmap only above 32 MiB, glibc's largest threshold, a `small` step of 256-frame windows,
/// whose tensors are 60 MB, still spent 44 % of its time clearing pages: 5.3 s, 2.3 s without).
/// The process keeps its peak heap. Process-wide, so the library never calls it itself; a
/// no-op elsewhere.
inline void retain_freed_memory() noexcept {
#if defined(__GLIBC__)
  mallopt(M_MMAP_THRESHOLD, 32 * 1024 * 1024);
  mallopt(M_MMAP_MAX, 0);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
#endif
}

/// Alignment of every tensor allocation, in bytes (a cache line, an AVX-512 register).
inline constexpr std::size_t tensor_alignment = 64;

/// Bytes of tensor storage (every AlignedBuffer: tensors, a tape's values and gradients, its
/// pooled buffers, optimizer moments), process-wide: live now, and the most live at once since
/// the start or the last reset_tensor_memory_peak().
struct TensorMemory {
  std::size_t live = 0, peak = 0;
};

namespace detail {
inline std::atomic<std::size_t>& live_tensor_bytes() noexcept {
  static std::atomic<std::size_t> bytes{0};
  return bytes;
}
inline std::atomic<std::size_t>& peak_tensor_bytes() noexcept {
  static std::atomic<std::size_t> bytes{0};
  return bytes;
}
inline void count_allocation(std::size_t bytes) noexcept {
  const std::size_t now = live_tensor_bytes().fetch_add(bytes, std::memory_order_relaxed) + bytes;
  auto& peak = peak_tensor_bytes();
  std::size_t seen = peak.load(std::memory_order_relaxed);
  while (now > seen && !peak.compare_exchange_weak(seen, now, std::memory_order_relaxed)) {
  }
}
inline void count_release(std::size_t bytes) noexcept { live_tensor_bytes().fetch_sub(bytes, std::memory_order_relaxed); }
}  // namespace detail

inline TensorMemory tensor_memory() noexcept {
  return {detail::live_tensor_bytes().load(std::memory_order_relaxed), detail::peak_tensor_bytes().load(std::memory_order_relaxed)};
}
/// Starts a new peak from what is live now (e.g. before the step a benchmark measures).
inline void reset_tensor_memory_peak() noexcept {
  detail::peak_tensor_bytes().store(detail::live_tensor_bytes().load(std::memory_order_relaxed), std::memory_order_relaxed);
}

/// Tag: allocate without zeroing (the caller overwrites every element).
struct uninitialized_t {
  explicit uninitialized_t() = default;
};
inline constexpr uninitialized_t uninitialized{};

/// Owning array of n trivially copyable elements, 64-byte aligned, zeroed unless
/// constructed with `uninitialized`. Copy is deep.
template <class T>
class AlignedBuffer {
  static_assert(std::is_trivially_copyable_v<T>, "samor: tensor elements must be trivially copyable");

 public:
  AlignedBuffer() noexcept = default;
  explicit AlignedBuffer(index_t n) { allocate(n, true); }
  AlignedBuffer(index_t n, uninitialized_t) { allocate(n, false); }
  AlignedBuffer(const AlignedBuffer& o) {
    allocate(o.size_, false);
    if (size_) std::memcpy(data_, o.data_, sizeof(T) * static_cast<std::size_t>(size_));
  }
  AlignedBuffer(AlignedBuffer&& o) noexcept
      : data_(std::exchange(o.data_, nullptr)), size_(std::exchange(o.size_, 0)) {}
  AlignedBuffer& operator=(const AlignedBuffer& o) {
    if (this != &o) {
      AlignedBuffer tmp(o);
      swap(tmp);
    }
    return *this;
  }
  AlignedBuffer& operator=(AlignedBuffer&& o) noexcept {
    AlignedBuffer tmp(std::move(o));
    swap(tmp);
    return *this;
  }
  ~AlignedBuffer() { release(); }

  void swap(AlignedBuffer& o) noexcept {
    std::swap(data_, o.data_);
    std::swap(size_, o.size_);
  }

  /// Reallocates to n elements when the size changes; contents are then unspecified (zeroed).
  void resize(index_t n) {
    if (n == size_) return;
    AlignedBuffer tmp(n);
    swap(tmp);
  }

  T* data() noexcept { return data_; }
  const T* data() const noexcept { return data_; }
  index_t size() const noexcept { return size_; }

 private:
  void allocate(index_t n, bool zero) {
    if (n < 0) throw shape_error("samor: negative allocation size");
    if (n == 0) return;
    const std::size_t bytes = allocated_bytes(n);
    data_ = static_cast<T*>(::operator new(bytes, std::align_val_t(tensor_alignment)));
    if (zero) std::memset(static_cast<void*>(data_), 0, bytes);
    size_ = n;
    detail::count_allocation(bytes);
  }
  void release() noexcept {
    if (data_) {
      ::operator delete(data_, std::align_val_t(tensor_alignment));
      detail::count_release(allocated_bytes(size_));
    }
    data_ = nullptr;
    size_ = 0;
  }
  // n elements rounded up to whole alignment blocks.
  static std::size_t allocated_bytes(index_t n) noexcept {
    return ((sizeof(T) * static_cast<std::size_t>(n) + tensor_alignment - 1) / tensor_alignment) * tensor_alignment;
  }

  T* data_ = nullptr;
  index_t size_ = 0;
};

}  // namespace samor
// ---- end samor/core/storage.hpp ----
// ---- begin samor/core/threads.hpp ----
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
    if (chunks == 1 || num_threads_ == 1 || in_task_) {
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
};

}  // namespace detail

/// Number of threads samor's kernels use (default: hardware threads, or $SAMOR_NUM_THREADS).
inline int num_threads() { return detail::ThreadPool::instance().num_threads(); }

/// Sets the number of threads samor's kernels use (>= 1). Not to be called from inside a kernel.
inline void set_num_threads(int n) { detail::ThreadPool::instance().set_num_threads(n); }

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
// ---- end samor/core/threads.hpp ----
// ---- begin samor/core/collective.hpp ----
// The processes of one data-parallel job and the few collective operations training needs:
// elementwise sums (gradients, the quantizer's EMA statistics, logged losses), maxima (a
// shared clock) and an all-gather of one integer per process (batch offsets). A single
// process is a job of one: `single_process()` does nothing and costs nothing, so code written
// against a Collective runs unchanged without MPI.
//
// The MPI implementation is a header of its own (samor/distributed/mpi_collective.hpp), which
// a program includes only when it links MPI; nothing here includes <mpi.h>.
//
//   samor::Collective& comm = samor::single_process();
//   std::vector<double> counts(C);  ...
//   comm.sum(counts.data(), counts.size());  // every process now holds the job's totals

#include <algorithm>
#include <cstddef>
#include <utility>
#include <vector>

namespace samor {

class Collective {
 public:
  virtual ~Collective() = default;
  /// This process's index in the job, 0 .. size() - 1.
  virtual int rank() const noexcept = 0;
  /// How many processes the job has.
  virtual int size() const noexcept = 0;
  /// In place, elementwise over every process's n values; every process receives the same
  /// bits (data-parallel replicas stay identical only if they do).
  virtual void sum(float* data, std::size_t n) = 0;
  virtual void sum(double* data, std::size_t n) = 0;
  /// In place, the elementwise maximum over every process.
  virtual void max(double* data, std::size_t n) = 0;
  /// Every process's value, in rank order.
  virtual std::vector<long long> all_gather(long long value) = 0;

  double sum(double value) {
    sum(&value, 1);
    return value;
  }
  double max(double value) {
    max(&value, 1);
    return value;
  }
  /// The sum of `value` over the processes before this one, and over all of them: where this
  /// process's share starts in the job's concatenation, and the job's total.
  struct Share {
    long long offset = 0, total = 0;
  };
  Share share(long long value) {
    const auto all = all_gather(value);
    Share s;
    for (std::size_t r = 0; r < all.size(); ++r) {
      if (static_cast<int>(r) < rank()) s.offset += all[r];
      s.total += all[r];
    }
    return s;
  }
  /// [begin, end) of this process's part when n items are split over the job in rank order,
  /// as evenly as possible (the first n % size() processes take one more).
  std::pair<std::size_t, std::size_t> part_of(std::size_t n) const {
    const auto p = static_cast<std::size_t>(size()), r = static_cast<std::size_t>(rank());
    const std::size_t base = n / p, extra = n % p;
    const std::size_t begin = r * base + std::min(r, extra);
    return {begin, begin + base + (r < extra ? 1 : 0)};
  }
};

/// A job of one process: every collective is the identity.
class SingleProcess final : public Collective {
 public:
  int rank() const noexcept override { return 0; }
  int size() const noexcept override { return 1; }
  void sum(float*, std::size_t) override {}
  void sum(double*, std::size_t) override {}
  void max(double*, std::size_t) override {}
  std::vector<long long> all_gather(long long value) override { return {value}; }
  using Collective::max;
  using Collective::sum;
};

/// The shared single-process collective (the default wherever a Collective is taken).
inline Collective& single_process() {
  static SingleProcess one;
  return one;
}

}  // namespace samor
// ---- end samor/core/collective.hpp ----
// ---- begin samor/core/simd.hpp ----
// The SIMD vocabulary of the kernels, on top of xsimd. Only float and double are
// vectorized; other element types take the scalar path. xsimd types never appear
// in public signatures.

#include <cstddef>
#include <type_traits>

#include <xsimd/xsimd.hpp>


namespace samor::simd {

/// True for the element types with a SIMD path.
template <class T>
inline constexpr bool vectorizable_v = std::is_same_v<T, float> || std::is_same_v<T, double>;

/// The native register of T for the architecture the translation unit is compiled for.
template <class T>
using batch = xsimd::batch<T>;

/// Lanes per register.
template <class T>
inline constexpr index_t width = vectorizable_v<T> ? static_cast<index_t>(batch<T>::size) : 1;

template <class T>
inline batch<T> load(const T* p) noexcept {
  return batch<T>::load_unaligned(p);
}
template <class T>
inline void store(T* p, const batch<T>& v) noexcept {
  v.store_unaligned(p);
}
template <class T>
inline batch<T> splat(T v) noexcept {
  return batch<T>(v);
}
template <class T>
inline T hsum(const batch<T>& v) noexcept {
  return xsimd::hadd(v);
}
template <class T>
inline T hmax(const batch<T>& v) noexcept {
  alignas(64) T lanes[batch<T>::size];
  v.store_aligned(lanes);
  T m = lanes[0];
  for (std::size_t i = 1; i < batch<T>::size; ++i) m = lanes[i] > m ? lanes[i] : m;
  return m;
}

}  // namespace samor::simd
// ---- end samor/core/simd.hpp ----
// ---- begin samor/core/functors.hpp ----
// The element-wise functors: each has a scalar operator() and, where it pays, a
// packet() over SIMD registers. Expression nodes differ only by these.

#include <cmath>
#include <type_traits>


namespace samor::ops {

// A functor with `static constexpr bool has_packet = true` provides packet(batch...).

/// erf over a register. Float: the rational approximation of Eigen's generic_fast_erf_float
/// (inputs clamped to [-4, 4], max abs error 3.3e-7 against erf in double over [-10, 10]),
/// several times faster than xsimd's erf, whose speed was also found to vary from one
/// process to the next (bench/RESULTS.md). Double: xsimd's erf.
template <class B>
B erf_packet(const B& a) noexcept {
  using T = typename B::value_type;
  if constexpr (std::is_same_v<T, float>) {
    const B x = xsimd::max(xsimd::min(a, B(4.f)), B(-4.f));
    const B x2 = x * x;
    B p = xsimd::fma(x2, B(-2.72614225801306e-10f), B(2.77068142495902e-08f));
    p = xsimd::fma(x2, p, B(-2.10102402082508e-06f));
    p = xsimd::fma(x2, p, B(-5.69250639462346e-05f));
    p = xsimd::fma(x2, p, B(-7.34990630326855e-04f));
    p = xsimd::fma(x2, p, B(-2.95459980854025e-03f));
    p = xsimd::fma(x2, p, B(-1.60960333262415e-02f));
    p = x * p;
    B q = xsimd::fma(x2, B(-1.45660718464996e-05f), B(-2.13374055278905e-04f));
    q = xsimd::fma(x2, q, B(-1.68282697438203e-03f));
    q = xsimd::fma(x2, q, B(-7.37332916720468e-03f));
    q = xsimd::fma(x2, q, B(-1.42647390514189e-02f));
    return p / q;
  } else {
    return xsimd::erf(a);
  }
}

#define SAMOR_DEFINE_UNARY(NAME, SCALAR_EXPR, PACKET_EXPR)            \
  struct NAME {                                                       \
    static constexpr bool has_packet = true;                          \
    template <class T>                                                \
    T operator()(T x) const noexcept {                                \
      using std::abs, std::exp, std::log, std::sqrt, std::tanh;       \
      using std::sin, std::cos, std::erf;                             \
      return SCALAR_EXPR;                                             \
    }                                                                 \
    template <class B>                                                \
    B packet(const B& x) const noexcept {                             \
      using T = typename B::value_type;                               \
      (void)sizeof(T);                                                \
      return PACKET_EXPR;                                             \
    }                                                                 \
  };

SAMOR_DEFINE_UNARY(Neg, -x, -x)
SAMOR_DEFINE_UNARY(Abs, abs(x), xsimd::abs(x))
SAMOR_DEFINE_UNARY(Exp, exp(x), xsimd::exp(x))
SAMOR_DEFINE_UNARY(Log, log(x), xsimd::log(x))
SAMOR_DEFINE_UNARY(Sqrt, sqrt(x), xsimd::sqrt(x))
SAMOR_DEFINE_UNARY(Rsqrt, T(1) / sqrt(x), B(T(1)) / xsimd::sqrt(x))
SAMOR_DEFINE_UNARY(Square, x* x, x* x)
SAMOR_DEFINE_UNARY(Reciprocal, T(1) / x, B(T(1)) / x)
SAMOR_DEFINE_UNARY(Tanh, tanh(x), xsimd::tanh(x))
SAMOR_DEFINE_UNARY(Sin, sin(x), xsimd::sin(x))
SAMOR_DEFINE_UNARY(Cos, cos(x), xsimd::cos(x))
// sigmoid(x) = 1 / (1 + exp(-x))
SAMOR_DEFINE_UNARY(Sigmoid, T(1) / (T(1) + exp(-x)), B(T(1)) / (B(T(1)) + xsimd::exp(-x)))
SAMOR_DEFINE_UNARY(Relu, x > T(0) ? x : T(0), xsimd::max(x, B(T(0))))
// GELU with the exact erf form, as torch.nn.GELU() by default: x/2 (1 + erf(x / sqrt 2)).
SAMOR_DEFINE_UNARY(Gelu, T(0.5) * x * (T(1) + erf(x * T(0.70710678118654752440))),
                   B(T(0.5)) * x * (B(T(1)) + erf_packet(x * B(T(0.70710678118654752440)))))
// GELU with the tanh approximation (torch approximate='tanh').
SAMOR_DEFINE_UNARY(GeluTanh,
                   T(0.5) * x * (T(1) + tanh(T(0.79788456080286535588) * (x + T(0.044715) * x * x * x))),
                   B(T(0.5)) * x *
                       (B(T(1)) + xsimd::tanh(B(T(0.79788456080286535588)) * (x + B(T(0.044715)) * x * x * x))))
// Derivatives used by the backward rules.
// d/dx gelu(x) = Phi(x) + x phi(x), Phi the normal CDF, phi its density.
SAMOR_DEFINE_UNARY(GeluGrad,
                   T(0.5) * (T(1) + erf(x * T(0.70710678118654752440))) +
                       x * T(0.39894228040143267794) * exp(T(-0.5) * x * x),
                   B(T(0.5)) * (B(T(1)) + erf_packet(x * B(T(0.70710678118654752440)))) +
                       x * B(T(0.39894228040143267794)) * xsimd::exp(B(T(-0.5)) * x * x))
// d/dx of the tanh form: with u = c (x + a x^3), 0.5 (1 + tanh u) + 0.5 x (1 - tanh^2 u) c (1 + 3 a x^2).
SAMOR_DEFINE_UNARY(GeluTanhGrad,
                   [&] {
                     const T t = tanh(T(0.79788456080286535588) * (x + T(0.044715) * x * x * x));
                     return T(0.5) * (T(1) + t) +
                            T(0.5) * x * (T(1) - t * t) * T(0.79788456080286535588) * (T(1) + T(3 * 0.044715) * x * x);
                   }(),
                   [&] {
                     const B t = xsimd::tanh(B(T(0.79788456080286535588)) * (x + B(T(0.044715)) * x * x * x));
                     return B(T(0.5)) * (B(T(1)) + t) + B(T(0.5)) * x * (B(T(1)) - t * t) *
                                                          B(T(0.79788456080286535588)) * (B(T(1)) + B(T(3 * 0.044715)) * x * x);
                   }())
// 1 where x > 0, else 0 (the derivative of relu).
SAMOR_DEFINE_UNARY(Step, x > T(0) ? T(1) : T(0), xsimd::select(x > B(T(0)), B(T(1)), B(T(0))))
#undef SAMOR_DEFINE_UNARY

#define SAMOR_DEFINE_BINARY(NAME, SCALAR_EXPR, PACKET_EXPR)   \
  struct NAME {                                               \
    static constexpr bool has_packet = true;                  \
    template <class T>                                        \
    T operator()(T a, T b) const noexcept {                   \
      using std::pow;                                         \
      return SCALAR_EXPR;                                     \
    }                                                         \
    template <class B>                                        \
    B packet(const B& a, const B& b) const noexcept {         \
      return PACKET_EXPR;                                     \
    }                                                         \
  };

SAMOR_DEFINE_BINARY(Add, a + b, a + b)
SAMOR_DEFINE_BINARY(Sub, a - b, a - b)
SAMOR_DEFINE_BINARY(Mul, a* b, a* b)
SAMOR_DEFINE_BINARY(Div, a / b, a / b)
SAMOR_DEFINE_BINARY(Minimum, b < a ? b : a, xsimd::min(a, b))
SAMOR_DEFINE_BINARY(Maximum, a < b ? b : a, xsimd::max(a, b))
SAMOR_DEFINE_BINARY(Pow, pow(a, b), xsimd::pow(a, b))
#undef SAMOR_DEFINE_BINARY

/// Converts to U; scalar only (lane counts differ between types).
template <class U>
struct Cast {
  static constexpr bool has_packet = false;
  template <class T>
  U operator()(T x) const noexcept {
    return static_cast<U>(x);
  }
};

// The assignment layer computes dst = op(dst, src): AssignOp for `=`, and the
// binary functors Add, Sub, Mul, Div for `+=`, `-=`, `*=`, `/=`.
struct AssignOp {
  static constexpr bool has_packet = true;
  template <class T>
  T operator()(T, T s) const noexcept {
    return s;
  }
  template <class B>
  B packet(const B&, const B& s) const noexcept {
    return s;
  }
};

}  // namespace samor::ops
// ---- end samor/core/functors.hpp ----
// ---- begin samor/core/expr.hpp ----
// The expression vocabulary: the CRTP base Expr<D> of everything element-wise
// (tensors, views, lazy nodes), the evaluator protocol the assignment layer
// drives, and how operands are held.
//
// An evaluator mirrors its expression for one destination of rank R. Leaves hold a
// base pointer and one stride per destination axis (0 where they broadcast). The
// assignment layer may rewrite those strides (dropping and merging axes), then walks
// the destination line by line: seek() to the start of a line, then scalar(k) or
// packet(k) along it.

#include <array>
#include <cstddef>
#include <type_traits>
#include <utility>


namespace samor {

/// Tag base of every element-wise expression.
struct ExprTag {};

/// Tag base of computations that write into a destination but are not element-wise
/// (matmul). A computation has extents() and apply_to(dst_view, op).
struct ComputationTag {};

template <class T, class S>
class Tensor;

/// CRTP base of element-wise expressions. `auto x = a + b;` is a lazy expression that
/// refers to a and b; `.eval()` (or assigning to a Tensor) computes it.
template <class D>
struct Expr : ExprTag {
  const D& derived() const noexcept { return static_cast<const D&>(*this); }
  /// Computes the expression into a new contiguous Tensor. Defined in tensor.hpp.
  auto eval() const;
};

template <class E>
concept expression = std::is_base_of_v<ExprTag, std::remove_cvref_t<E>>;

template <class E>
concept computation = std::is_base_of_v<ComputationTag, std::remove_cvref_t<E>>;

template <class T>
concept arithmetic = std::is_arithmetic_v<std::remove_cvref_t<T>>;

/// Element type of an expression.
template <class E>
using value_type_t = typename std::remove_cvref_t<E>::value_type;

/// Static shape of an expression.
template <class E>
using shape_type_t = typename std::remove_cvref_t<E>::shape_type;

template <class E>
inline constexpr std::size_t rank_v = shape_type_t<E>::rank;

namespace detail {

template <class X>
inline constexpr bool is_owning_tensor_v = false;
template <class T, class S>
inline constexpr bool is_owning_tensor_v<Tensor<T, S>> = true;

// Operand storage in expression nodes: an lvalue Tensor by const reference (no copy),
// everything else (views, nodes, temporaries) by value, so `f() + a` owns f()'s result.
template <class A>
using stored_t = std::conditional_t<std::is_lvalue_reference_v<A> &&
                                        is_owning_tensor_v<std::remove_cvref_t<A>>,
                                    const std::remove_cvref_t<A>&, std::remove_cvref_t<A>>;

/// Evaluator of a strided leaf (tensor or view) for a rank-R destination.
template <class T, std::size_t R>
struct LeafEval {
  using value_type = T;
  static constexpr bool simd_ok = simd::vectorizable_v<T>;

  const T* base = nullptr;
  const T* cur = nullptr;
  extents_t<R> stride{};  // per destination axis, 0 where broadcast
  index_t inner = 0;

  // Builds strides for a leaf of rank RL with extents ext/strides st against destination dst.
  template <std::size_t RL>
  LeafEval(const T* data, const extents_t<RL>& ext, const extents_t<RL>& st, const extents_t<R>& dst)
      : base(data), cur(data) {
    static_assert(RL <= R, "samor: an operand has a higher rank than the destination");
    for (std::size_t i = 0; i < R; ++i) {
      if (i < R - RL) {
        stride[i] = 0;
      } else {
        const std::size_t j = i - (R - RL);
        stride[i] = (ext[j] == 1 && dst[i] != 1) ? 0 : st[j];
      }
    }
  }

  template <class F>
  void visit_strides(F&& f) {
    f(stride);
  }
  template <class F>
  void visit_leaves(F&& f) const {
    f(static_cast<const void*>(base), stride, sizeof(T));
  }
  void set_inner(std::size_t nd) { inner = stride[nd - 1]; }
  bool unit_inner() const { return inner == 0 || inner == 1; }
  void seek(const extents_t<R>& idx, std::size_t nd) {
    const T* p = base;
    for (std::size_t d = 0; d + 1 < nd; ++d) p += idx[d] * stride[d];
    cur = p;
  }
  T scalar(index_t k) const { return cur[k * inner]; }
  simd::batch<T> packet(index_t k) const requires simd::vectorizable_v<T> {
    return inner ? simd::load(cur + k) : simd::splat(*cur);
  }
  // Lines where no leaf broadcasts take packet_unit: plain loads, no per-packet test.
  bool all_unit() const { return inner == 1; }
  simd::batch<T> packet_unit(index_t k) const requires simd::vectorizable_v<T> { return simd::load(cur + k); }
};

/// Evaluator of a scalar broadcast to every element.
template <class T, std::size_t R>
struct ScalarEval {
  using value_type = T;
  static constexpr bool simd_ok = simd::vectorizable_v<T>;
  T value;
  template <class F>
  void visit_strides(F&&) {}
  template <class F>
  void visit_leaves(F&&) const {}
  void set_inner(std::size_t) {}
  bool unit_inner() const { return true; }
  void seek(const extents_t<R>&, std::size_t) {}
  T scalar(index_t) const { return value; }
  simd::batch<T> packet(index_t) const requires simd::vectorizable_v<T> { return simd::splat(value); }
  bool all_unit() const { return true; }
  simd::batch<T> packet_unit(index_t) const requires simd::vectorizable_v<T> { return simd::splat(value); }
};

}  // namespace detail

/// A scalar operand of rank 0 (`a * 2.0f`).
template <class T>
class ScalarExpr : public Expr<ScalarExpr<T>> {
 public:
  using value_type = T;
  using shape_type = Shape<>;
  explicit ScalarExpr(T v) : value_(v) {}
  extents_t<0> extents() const noexcept { return {}; }
  template <std::size_t R>
  detail::ScalarEval<T, R> evaluator(const extents_t<R>&) const {
    return {value_};
  }

 private:
  T value_;
};

}  // namespace samor
// ---- end samor/core/expr.hpp ----
// ---- begin samor/core/assign.hpp ----
// The assignment layer: the one place that owns element-wise loops. It checks that
// the source broadcasts to the destination, evaluates into a temporary when the
// destination overlaps a source in a way a single pass would corrupt, drops unit
// axes and merges axes that are contiguous for every operand, then runs lines:
// a SIMD body with a scalar tail where every operand is unit-stride or broadcast
// along the line, a strided scalar loop otherwise. Large work is split across the
// thread pool by lines (or by chunks of one long line).

#include <algorithm>
#include <cstdint>
#include <string>


namespace samor {

/// Element count above which element-wise loops use the thread pool.
inline constexpr index_t parallel_elementwise_grain = index_t{1} << 15;

namespace detail {

template <std::size_t R>
struct ByteRange {
  std::uintptr_t lo, hi;  // [lo, hi)
};

template <std::size_t R>
ByteRange<R> byte_range(const void* base, const extents_t<R>& ext, const extents_t<R>& st,
                        std::size_t elem) {
  std::intptr_t lo = 0, hi = 0;
  for (std::size_t d = 0; d < R; ++d) {
    if (ext[d] <= 0) return {0, 0};
    const std::intptr_t span = static_cast<std::intptr_t>(st[d] * (ext[d] - 1));
    (span < 0 ? lo : hi) += span;
  }
  const auto b = reinterpret_cast<std::uintptr_t>(base);
  return {b + static_cast<std::uintptr_t>(lo * static_cast<std::intptr_t>(elem)),
          b + static_cast<std::uintptr_t>((hi + 1) * static_cast<std::intptr_t>(elem))};
}

// True when writing dst element by element could change a source value before it is read:
// some leaf overlaps dst without reading exactly the element being written.
template <class T, std::size_t R, class Ev>
bool unsafe_alias(const T* dst, const extents_t<R>& ext, const extents_t<R>& dst_st, const Ev& ev) {
  const ByteRange<R> d = byte_range<R>(dst, ext, dst_st, sizeof(T));
  if (d.lo == d.hi) return false;
  bool unsafe = false;
  ev.visit_leaves([&](const void* base, const extents_t<R>& st, std::size_t elem) {
    const ByteRange<R> s = byte_range<R>(base, ext, st, elem);
    if (s.lo >= d.hi || d.lo >= s.hi) return;                    // disjoint
    if (base == static_cast<const void*>(dst) && st == dst_st && elem == sizeof(T))
      return;  // every element reads exactly the element it writes
    unsafe = true;
  });
  return unsafe;
}

// The error paths, out of line so that the checks inline into assign_strided.
template <std::size_t RS, std::size_t R>
[[noreturn, gnu::noinline, gnu::cold]] void throw_cannot_assign(const extents_t<RS>& src,
                                                                const extents_t<R>& dst) {
  throw shape_error("samor: cannot assign an expression of shape " + shape_string(src) +
                    " to a destination of shape " + shape_string(dst));
}
template <std::size_t R>
[[noreturn, gnu::noinline, gnu::cold]] void throw_broadcast_destination(const extents_t<R>& ext) {
  throw shape_error("samor: cannot write into a broadcast view of shape " + shape_string(ext) +
                    " (several elements share memory)");
}

template <class Op>
inline constexpr bool reads_dst_v = !std::is_same_v<Op, ops::AssignOp>;

// One run of a line: elements [k0, k1) of the line starting at d with stride ds.
template <class Op, class T, class Ev>
inline void run_span(T* d, index_t ds, Ev& ev, bool simd_path, index_t k0, index_t k1, Op op) {
  index_t k = k0;
  if constexpr (Ev::simd_ok && simd::vectorizable_v<T> && Op::has_packet &&
                std::is_same_v<typename Ev::value_type, T>) {
    if (simd_path) {
      constexpr index_t W = simd::width<T>;
      if (ev.all_unit()) {  // no leaf broadcasts along this line
        // Four packets per step: independent loads and stores keep both load ports busy
        // (1.3x on a 4K-element line against one packet per step).
        for (; k + 4 * W <= k1; k += 4 * W) {
          auto s0 = ev.packet_unit(k);
          auto s1 = ev.packet_unit(k + W);
          auto s2 = ev.packet_unit(k + 2 * W);
          auto s3 = ev.packet_unit(k + 3 * W);
          if constexpr (reads_dst_v<Op>) {
            s0 = op.packet(simd::load(d + k), s0);
            s1 = op.packet(simd::load(d + k + W), s1);
            s2 = op.packet(simd::load(d + k + 2 * W), s2);
            s3 = op.packet(simd::load(d + k + 3 * W), s3);
          }
          simd::store(d + k, s0);
          simd::store(d + k + W, s1);
          simd::store(d + k + 2 * W, s2);
          simd::store(d + k + 3 * W, s3);
        }
        for (; k + W <= k1; k += W) {
          auto s = ev.packet_unit(k);
          if constexpr (reads_dst_v<Op>) s = op.packet(simd::load(d + k), s);
          simd::store(d + k, s);
        }
      }
      for (; k + W <= k1; k += W) {
        auto s = ev.packet(k);
        if constexpr (reads_dst_v<Op>) s = op.packet(simd::load(d + k), s);
        simd::store(d + k, s);
      }
      for (; k < k1; ++k) d[k] = op(d[k], static_cast<T>(ev.scalar(k)));
      return;
    }
  }
  for (; k < k1; ++k) {
    T& x = d[k * ds];
    x = op(x, static_cast<T>(ev.scalar(k)));
  }
}

// Drops unit axes, then merges neighbours that are contiguous for dst and every leaf.
// Returns the number of axes left (>= 1).
template <class T, std::size_t R, class Ev>
std::size_t collapse_axes(extents_t<R>& ext, extents_t<R>& dst_st, Ev& ev) {
  std::size_t nd = R;
  auto erase_axis = [&](std::size_t a) {
    auto erase = [&](extents_t<R>& s) {
      for (std::size_t i = a; i + 1 < nd; ++i) s[i] = s[i + 1];
    };
    erase(ext);
    erase(dst_st);
    ev.visit_strides(erase);
    --nd;
  };
  for (std::size_t a = nd; a-- > 0;)
    if (ext[a] == 1 && nd > 1) erase_axis(a);
  if (nd == 1 && ext[0] == 1) {
    dst_st[0] = 0;
    ev.visit_strides([](extents_t<R>& s) { s[0] = 0; });
  }
  for (std::size_t a = nd - 1; a-- > 0;) {
    bool ok = dst_st[a] == dst_st[a + 1] * ext[a + 1];
    ev.visit_strides([&](extents_t<R>& s) { ok = ok && s[a] == s[a + 1] * ext[a + 1]; });
    if (!ok) continue;
    ext[a + 1] *= ext[a];
    erase_axis(a);
  }
  return nd;
}

template <class Op, class T, std::size_t R, class Ev>
void run_assignment_lines(T* dst, extents_t<R> ext, extents_t<R> dst_st, Ev& ev, Op op) {
  const std::size_t nd = collapse_axes<T>(ext, dst_st, ev);
  ev.set_inner(nd);
  const index_t len = ext[nd - 1];
  const index_t ds = dst_st[nd - 1];
  const bool simd_path = ds == 1 && ev.unit_inner();
  index_t lines = 1;
  for (std::size_t a = 0; a + 1 < nd; ++a) lines *= ext[a];

  // Runs lines [l0, l1), elements [k0, k1) of each, with a private copy of the evaluator.
  auto run_lines = [&](index_t l0, index_t l1, index_t k0, index_t k1) {
    Ev e = ev;
    extents_t<R> idx{};
    index_t rem = l0;
    for (std::size_t a = nd - 1; a-- > 0;) {
      idx[a] = rem % ext[a];
      rem /= ext[a];
    }
    for (index_t l = l0; l < l1; ++l) {
      T* d = dst;
      for (std::size_t a = 0; a + 1 < nd; ++a) d += idx[a] * dst_st[a];
      e.seek(idx, nd);
      run_span(d, ds, e, simd_path, k0, k1, op);
      for (std::size_t a = nd - 1; a-- > 0;) {  // odometer increment
        if (++idx[a] < ext[a]) break;
        idx[a] = 0;
      }
    }
  };

  const index_t total = lines * len;
  if (total < parallel_elementwise_grain || num_threads() == 1) {
    if (nd == 2) {
      // The common collapsed case (matrix rows, a broadcast bias), walked here rather than
      // through run_lines: with the rank known, seek() is one multiply-add per leaf and no
      // odometer runs (run_lines' general walk cost ~10 ns per line, as much as a line of
      // 512 floats itself).
      // (A local copy: the compiler keeps its line pointers in registers, not the caller's.)
      Ev e = ev;
      extents_t<R> idx{};
      for (index_t l = 0; l < lines; ++l) {
        idx[0] = l;
        e.seek(idx, 2);
        run_span(dst + l * dst_st[0], ds, e, simd_path, 0, len, op);
      }
      return;
    }
    run_lines(0, lines, 0, len);
  } else if (lines >= num_threads()) {
    parallel_for(lines, std::max<index_t>(1, parallel_elementwise_grain / std::max<index_t>(len, 1)),
                 [&](index_t b, index_t e) { run_lines(b, e, 0, len); });
  } else {
    // Few long lines: split each line into chunks aligned to the SIMD width.
    constexpr index_t W = simd::width<T>;
    const index_t blocks = (len + W - 1) / W;
    parallel_for(blocks, parallel_elementwise_grain / W, [&](index_t b, index_t e) {
      run_lines(0, lines, b * W, std::min(len, e * W));
    });
  }
}

// ev is taken by reference and changed (its strides collapse): pass a copy to reuse one.
template <class Op, class T, std::size_t R, class Ev>
void run_assignment(T* dst, const extents_t<R>& ext, const extents_t<R>& dst_st, Ev& ev, Op op) {
  if constexpr (R == 0) {
    // A scalar destination: every leaf points at its single element already.
    (void)ext;
    (void)dst_st;
    dst[0] = op(dst[0], static_cast<T>(ev.scalar(0)));
    return;
  } else {
    run_assignment_lines(dst, ext, dst_st, ev, op);
  }
}

}  // namespace detail

/// dst = op(dst, e) element-wise over the destination described by (data, extents,
/// strides); e must broadcast to the destination. Safe when e reads dst: an
/// overlapping source is first evaluated into a temporary.
template <class Op = ops::AssignOp, class T, std::size_t R, expression E>
void assign_strided(T* dst, const extents_t<R>& ext, const extents_t<R>& dst_st, const E& e, Op op = {}) {
  static_assert(rank_v<E> <= R, "samor: cannot assign an expression of higher rank than the destination");
  static_assert(std::is_same_v<value_type_t<E>, T>,
                "samor: element types differ; convert with samor::cast<T>(x)");
  const auto src_ext = e.extents();
  if (!broadcasts_to(src_ext, ext)) detail::throw_cannot_assign(src_ext, ext);
  if (product(ext) == 0) return;
  for (std::size_t a = 0; a < R; ++a)
    if (dst_st[a] == 0 && ext[a] > 1) detail::throw_broadcast_destination(ext);
  auto ev = e.template evaluator<R>(ext);
  if (detail::unsafe_alias(dst, ext, dst_st, ev)) {
    AlignedBuffer<T> tmp(product(ext));
    const extents_t<R> tmp_st = contiguous_strides(ext);
    detail::run_assignment(tmp.data(), ext, tmp_st, ev, ops::AssignOp{});
    detail::LeafEval<T, R> tmp_ev(tmp.data(), ext, tmp_st, ext);
    detail::run_assignment(dst, ext, dst_st, tmp_ev, op);
    return;
  }
  detail::run_assignment(dst, ext, dst_st, ev, op);
}

}  // namespace samor
// ---- end samor/core/assign.hpp ----
// ---- begin samor/core/tensor.hpp ----
// Tensor<T, Shape<...>>: owning, contiguous (row-major), 64-byte aligned.
// TensorView<T, Shape<...>>: non-owning and strided; a map over user memory or a
// view (slice, permute, broadcast ...) of another tensor. T may be const.
// Both are element-wise expressions and share the accessors of StridedBase.

#include <algorithm>
#include <initializer_list>
#include <string>
#include <type_traits>
#include <utility>


namespace samor {

template <class T, class S>
class TensorView;

namespace detail {

// Holds the extents of a tensor; empty when the shape is fully static.
template <class S, bool Static = S::is_static>
struct ExtentsHolder {
  static constexpr extents_t<S::rank> get() noexcept { return S::static_extents; }
  void set(const extents_t<S::rank>&) noexcept {}
};
template <class S>
struct ExtentsHolder<S, false> {
  extents_t<S::rank> value = [] {
    extents_t<S::rank> e = S::static_extents;
    for (auto& x : e)
      if (x == dynamic) x = 0;
    return e;
  }();
  extents_t<S::rank> get() const noexcept { return value; }
  void set(const extents_t<S::rank>& e) noexcept { value = e; }
};

template <class X>
inline constexpr bool is_tensor_view_v = false;
template <class T, class S>
inline constexpr bool is_tensor_view_v<TensorView<T, S>> = true;

}  // namespace detail

/// Tensors and views: anything with data(), extents() and strides().
template <class X>
concept strided_tensor = detail::is_owning_tensor_v<std::remove_cvref_t<X>> ||
                         detail::is_tensor_view_v<std::remove_cvref_t<X>>;

namespace detail {
// The view-making members forward here; defined in views.hpp (included at the end
// of this header) so that the free functions can see Tensor and TensorView.
struct ViewOps;
template <class D>
struct deferred {
  using type = ViewOps;
};
}  // namespace detail

// Three overloads per view member: on lvalues, const lvalues, and rvalues (refused
// for owning tensors, whose views would dangle).
#define SAMOR_VIEW_MEMBER(NAME)                                                            \
  template <class... A>                                                                    \
  auto NAME(A&&... a)& {                                                                   \
    return detail::deferred<D>::type::NAME(self(), std::forward<A>(a)...);                 \
  }                                                                                        \
  template <class... A>                                                                    \
  auto NAME(A&&... a) const& {                                                             \
    return detail::deferred<D>::type::NAME(self(), std::forward<A>(a)...);                 \
  }                                                                                        \
  template <class... A>                                                                    \
  auto NAME(A&&... a)&& {                                                                  \
    static_assert(!detail::is_owning_tensor_v<D>,                                          \
                  "samor: a view of a temporary tensor would dangle; name the tensor first"); \
    return detail::deferred<D>::type::NAME(self(), std::forward<A>(a)...);                 \
  }

// The braced-extents forms: `t.reshape({2, 3})`.
#define SAMOR_VIEW_MEMBER_BRACED(NAME)                                                     \
  template <std::size_t N>                                                                 \
  auto NAME(const index_t(&e)[N])& {                                                       \
    return detail::deferred<D>::type::NAME(self(), e);                                     \
  }                                                                                        \
  template <std::size_t N>                                                                 \
  auto NAME(const index_t(&e)[N]) const& {                                                 \
    return detail::deferred<D>::type::NAME(self(), e);                                     \
  }                                                                                        \
  template <std::size_t N>                                                                 \
  auto NAME(const index_t(&e)[N])&& {                                                      \
    static_assert(!detail::is_owning_tensor_v<D>,                                          \
                  "samor: a view of a temporary tensor would dangle; name the tensor first"); \
    return detail::deferred<D>::type::NAME(self(), e);                                     \
  }

/// What Tensor and TensorView share: extents, checked element access, the leaf
/// evaluator and the view-making members (defined in views.hpp).
template <class D, class T, class S>
class StridedBase {
 public:
  using value_type = std::remove_const_t<T>;
  using shape_type = S;
  static constexpr std::size_t rank = S::rank;

  index_t extent(index_t axis) const {
    return self().extents()[normalize_axis(axis, rank, "samor::extent")];
  }
  /// Number of elements.
  index_t size() const noexcept { return product(self().extents()); }
  bool empty() const noexcept { return size() == 0; }
  /// True when the elements are laid out row-major without gaps.
  bool is_contiguous() const noexcept {
    const auto e = self().extents();
    const auto s = self().strides();
    index_t expect = 1;
    for (std::size_t i = rank; i-- > 0;) {
      if (e[i] != 1 && s[i] != expect) return false;
      expect *= e[i];
    }
    return true;
  }

  /// Element access, bounds-checked: out-of-range indices throw shape_error.
  template <std::integral... I>
  decltype(auto) operator()(I... idx) {
    static_assert(sizeof...(I) == rank, "samor: wrong number of indices for this tensor's rank");
    return self().data()[offset_of(extents_t<rank>{static_cast<index_t>(idx)...})];
  }
  template <std::integral... I>
  const value_type& operator()(I... idx) const {
    static_assert(sizeof...(I) == rank, "samor: wrong number of indices for this tensor's rank");
    return self().data()[offset_of(extents_t<rank>{static_cast<index_t>(idx)...})];
  }
  decltype(auto) at(const extents_t<rank>& idx) { return self().data()[offset_of(idx)]; }
  const value_type& at(const extents_t<rank>& idx) const { return self().data()[offset_of(idx)]; }

  /// Views (see views.hpp for the free functions and their rules): swap the last two
  /// axes or two given axes, reorder axes, a range along an axis, one index along an
  /// axis, new extents over contiguous data, a new unit axis, drop a unit axis,
  /// repeat along unit axes without copying, flatten to rank 1.
  SAMOR_VIEW_MEMBER(transpose)
  SAMOR_VIEW_MEMBER(permute)
  SAMOR_VIEW_MEMBER(slice)
  SAMOR_VIEW_MEMBER(select)
  SAMOR_VIEW_MEMBER(reshape)
  SAMOR_VIEW_MEMBER_BRACED(reshape)
  SAMOR_VIEW_MEMBER_BRACED(permute)
  SAMOR_VIEW_MEMBER_BRACED(broadcast_to)
  SAMOR_VIEW_MEMBER(unsqueeze)
  SAMOR_VIEW_MEMBER(squeeze)
  SAMOR_VIEW_MEMBER(broadcast_to)
  SAMOR_VIEW_MEMBER(flatten)
  SAMOR_VIEW_MEMBER(split_axis)

  template <std::size_t R>
  detail::LeafEval<value_type, R> evaluator(const extents_t<R>& dst) const {
    return detail::LeafEval<value_type, R>(self().data(), self().extents(), self().strides(), dst);
  }

 protected:
  index_t offset_of(const extents_t<rank>& idx) const {
    const auto e = self().extents();
    const auto s = self().strides();
    index_t off = 0;
    for (std::size_t i = 0; i < rank; ++i) {
      if (idx[i] < 0 || idx[i] >= e[i])
        throw shape_error("samor: index " + shape_string(idx) + " is out of range for shape " +
                          shape_string(e));
      off += idx[i] * s[i];
    }
    return off;
  }

  template <class Op, class E>
  void assign_expr(const E& e, Op op = {}) {
    static_assert(!std::is_const_v<T>, "samor: cannot assign through a view of const elements");
    if constexpr (arithmetic<E>) {
      assign_strided(self().data(), self().extents(), self().strides(),
                     ScalarExpr<value_type>(static_cast<value_type>(e)), op);
    } else if constexpr (computation<E>) {
      e.apply_to(self().data(), self().extents(), self().strides(), op);
    } else {
      static_assert(expression<E>, "samor: the right-hand side is not a tensor expression");
      assign_strided(self().data(), self().extents(), self().strides(), e, op);
    }
  }

 private:
  D& self() noexcept { return static_cast<D&>(*this); }
  const D& self() const noexcept { return static_cast<const D&>(*this); }
};

/// Right-hand sides accepted by assignment and compound assignment.
template <class E>
concept assignable_source = expression<E> || computation<E> || arithmetic<E>;

/// Owning, contiguous row-major tensor. A fully static shape stores no extents.
/// Copies are deep; `t = expr` takes the expression's extents (ranks must agree,
/// static extents must match); `t.assign(expr)`, `+=` ... broadcast into t's extents.
template <class T, class S>
class Tensor : public Expr<Tensor<T, S>>, public StridedBase<Tensor<T, S>, T, S> {
  static_assert(is_shape_v<S>, "samor::Tensor: the second argument must be a samor::Shape<...>");
  static_assert(std::is_arithmetic_v<T> && !std::is_const_v<T>,
                "samor::Tensor: the element type must be a non-const arithmetic type");
  using Base = StridedBase<Tensor<T, S>, T, S>;
  friend Base;

 public:
  using value_type = T;
  using shape_type = S;
  static constexpr std::size_t rank = S::rank;

  /// Static shape: allocated and zeroed. Dynamic extents start at 0.
  Tensor() { buf_.resize(product(ext_.get())); }
  /// Zero-filled tensor of the given extents (checked against the static ones).
  explicit Tensor(const extents_t<rank>& ext) { reset(ext); }
  /// Tensor whose elements the caller will all overwrite (no zero fill).
  Tensor(const extents_t<rank>& ext, uninitialized_t) {
    check_extents<S>(ext, "samor::Tensor");
    ext_.set(ext);
    buf_ = AlignedBuffer<T>(product(ext), uninitialized);
  }
  Tensor(const extents_t<rank>& ext, T value) : Tensor(ext) { std::fill_n(data(), this->size(), value); }
  /// Row-major values; their count must match the extents.
  Tensor(const extents_t<rank>& ext, std::initializer_list<T> values) : Tensor(ext) {
    if (static_cast<index_t>(values.size()) != this->size())
      throw shape_error("samor::Tensor: " + std::to_string(values.size()) +
                        " values given for shape " + shape_string(ext));
    std::copy(values.begin(), values.end(), data());
  }
  /// Evaluates an expression or a computation (matmul ...).
  template <class E>
    requires((expression<E> || computation<E>) && !std::is_same_v<std::remove_cvref_t<E>, Tensor>)
  Tensor(const E& e) {  // NOLINT: implicit, so that `Tensor t = a + b;` works
    static_assert(std::remove_cvref_t<E>::shape_type::rank == rank,
                  "samor::Tensor: the expression has a different rank");
    check_static_compatible<typename std::remove_cvref_t<E>::shape_type>();
    const auto ext = e.extents();
    check_extents<S>(ext, "samor::Tensor");
    ext_.set(ext);
    buf_ = AlignedBuffer<T>(product(ext), uninitialized);  // the assignment writes every element
    this->template assign_expr<ops::AssignOp>(e);
  }

  Tensor(const Tensor&) = default;
  Tensor(Tensor&& o) noexcept(!S::is_static) {
    if constexpr (S::is_static) {
      buf_ = o.buf_;  // a static tensor always owns its elements, also after a move
    } else {
      buf_ = std::move(o.buf_);
      ext_ = std::exchange(o.ext_, detail::ExtentsHolder<S>{});
    }
  }
  Tensor& operator=(const Tensor&) = default;
  Tensor& operator=(Tensor&& o) noexcept(!S::is_static) {
    if (this != &o) {
      if constexpr (S::is_static) {
        buf_ = o.buf_;
      } else {
        buf_ = std::move(o.buf_);
        ext_ = std::exchange(o.ext_, detail::ExtentsHolder<S>{});
      }
    }
    return *this;
  }

  /// Takes the extents of e (alias-safe: `a = a.transpose()` works).
  template <class E>
    requires((expression<E> || computation<E>) && !std::is_same_v<std::remove_cvref_t<E>, Tensor>)
  Tensor& operator=(const E& e) {
    static_assert(std::remove_cvref_t<E>::shape_type::rank == rank,
                  "samor::Tensor: the expression has a different rank; use assign() to broadcast");
    check_static_compatible<typename std::remove_cvref_t<E>::shape_type>();
    const auto ext = e.extents();
    if (ext == extents()) {
      this->template assign_expr<ops::AssignOp>(e);
    } else {
      Tensor tmp(e);
      *this = std::move(tmp);
    }
    return *this;
  }
  /// Sets every element to v.
  Tensor& operator=(T v) {
    std::fill_n(data(), this->size(), v);
    return *this;
  }
  /// Broadcasts e into the current extents.
  template <assignable_source E>
  Tensor& assign(const E& e) {
    this->template assign_expr<ops::AssignOp>(e);
    return *this;
  }
  template <assignable_source E>
  Tensor& operator+=(const E& e) {
    this->template assign_expr<ops::Add>(e);
    return *this;
  }
  template <assignable_source E>
  Tensor& operator-=(const E& e) {
    this->template assign_expr<ops::Sub>(e);
    return *this;
  }
  template <assignable_source E>
  Tensor& operator*=(const E& e) {
    this->template assign_expr<ops::Mul>(e);
    return *this;
  }
  template <assignable_source E>
  Tensor& operator/=(const E& e) {
    this->template assign_expr<ops::Div>(e);
    return *this;
  }

  /// New extents (checked against the static ones); the contents become zero
  /// unless the element count is unchanged, in which case they are kept.
  void resize(const extents_t<rank>& ext) { reset(ext); }
  Tensor& fill(T v) { return *this = v; }

  T* data() noexcept { return buf_.data(); }
  const T* data() const noexcept { return buf_.data(); }
  extents_t<rank> extents() const noexcept { return ext_.get(); }
  extents_t<rank> strides() const noexcept { return contiguous_strides(ext_.get()); }

  /// A mutable view of the whole tensor.
  TensorView<T, S> view() & { return TensorView<T, S>(data(), extents(), strides()); }
  TensorView<const T, S> view() const& { return TensorView<const T, S>(data(), extents(), strides()); }
  void view() && = delete;  // a view of a temporary would dangle

 private:
  template <class ES>
  static constexpr void check_static_compatible() {
    constexpr bool ok = [] {
      for (std::size_t i = 0; i < rank; ++i) {
        const index_t a = S::static_extents[i], b = ES::static_extents[i];
        if (a != dynamic && b != dynamic && a != b) return false;
      }
      return true;
    }();
    static_assert(ok, "samor::Tensor: static shapes differ");
  }

  void reset(const extents_t<rank>& ext) {
    check_extents<S>(ext, "samor::Tensor");
    ext_.set(ext);
    buf_.resize(product(ext));
  }

  [[no_unique_address]] detail::ExtentsHolder<S> ext_;
  AlignedBuffer<T> buf_;
};

/// Non-owning, strided tensor over memory someone else owns. Copying a view makes
/// another view of the same memory; assigning to a view writes elements (broadcasting).
template <class T, class S>
class TensorView : public Expr<TensorView<T, S>>, public StridedBase<TensorView<T, S>, T, S> {
  static_assert(is_shape_v<S>, "samor::TensorView: the second argument must be a samor::Shape<...>");
  using Base = StridedBase<TensorView<T, S>, T, S>;
  friend Base;

 public:
  using value_type = std::remove_const_t<T>;
  using shape_type = S;
  static constexpr std::size_t rank = S::rank;

  /// Contiguous row-major map over user memory.
  TensorView(T* data, const extents_t<rank>& ext) : TensorView(data, ext, contiguous_strides(ext)) {}
  /// Map with explicit strides in elements.
  TensorView(T* data, const extents_t<rank>& ext, const extents_t<rank>& strides)
      : data_(data), strides_(strides) {
    check_extents<S>(ext, "samor::TensorView");
    ext_.set(ext);
  }
  TensorView(const TensorView&) = default;
  /// Mutable to const conversion, and conversion to a shape with fewer static extents.
  template <class U, class S2>
    requires(std::is_convertible_v<U*, T*> && S2::rank == rank &&
             !std::is_same_v<TensorView<U, S2>, TensorView>)
  TensorView(const TensorView<U, S2>& o)  // NOLINT
      : TensorView(o.data(), o.extents(), o.strides()) {}

  TensorView& operator=(const TensorView& o) {
    this->template assign_expr<ops::AssignOp>(o);
    return *this;
  }
  template <assignable_source E>
  TensorView& operator=(const E& e) {
    this->template assign_expr<ops::AssignOp>(e);
    return *this;
  }
  template <assignable_source E>
  TensorView& assign(const E& e) {
    return *this = e;
  }
  template <assignable_source E>
  TensorView& operator+=(const E& e) {
    this->template assign_expr<ops::Add>(e);
    return *this;
  }
  template <assignable_source E>
  TensorView& operator-=(const E& e) {
    this->template assign_expr<ops::Sub>(e);
    return *this;
  }
  template <assignable_source E>
  TensorView& operator*=(const E& e) {
    this->template assign_expr<ops::Mul>(e);
    return *this;
  }
  template <assignable_source E>
  TensorView& operator/=(const E& e) {
    this->template assign_expr<ops::Div>(e);
    return *this;
  }
  TensorView& fill(value_type v) { return *this = v; }

  T* data() const noexcept { return data_; }
  extents_t<rank> extents() const noexcept { return ext_.get(); }
  extents_t<rank> strides() const noexcept { return strides_; }
  TensorView view() const noexcept { return *this; }

 private:
  T* data_;
  [[no_unique_address]] detail::ExtentsHolder<S> ext_;
  extents_t<rank> strides_;
};

template <class D>
auto Expr<D>::eval() const {
  using E = D;
  return Tensor<value_type_t<E>, shape_type_t<E>>(derived());
}

/// Dynamic-shape aliases for the common case.
template <class T, std::size_t R>
using DTensor = Tensor<T, dynamic_shape<R>>;
template <class T, std::size_t R>
using DView = TensorView<T, dynamic_shape<R>>;

}  // namespace samor

#undef SAMOR_VIEW_MEMBER
#undef SAMOR_VIEW_MEMBER_BRACED
// ---- begin samor/core/views.hpp ----
// Views without copies: transpose, permute, slice, select, reshape, unsqueeze,
// squeeze, broadcast_to, flatten. Each returns a TensorView over the same memory
// (const elements when the source is a const tensor). A view does not keep its
// source alive.

#include <algorithm>
#include <string>
#include <type_traits>


namespace samor {

namespace detail {

template <class X>
struct view_elem;
template <class T, class S>
struct view_elem<Tensor<T, S>> {
  using type = T;
};
template <class T, class S>
struct view_elem<const Tensor<T, S>> {
  using type = const T;
};
template <class T, class S>
struct view_elem<TensorView<T, S>> {
  using type = T;
};
template <class T, class S>
struct view_elem<const TensorView<T, S>> {
  using type = T;
};
// Element type (const-qualified where needed) of views of X.
template <class X>
using view_elem_t = typename view_elem<std::remove_reference_t<X>>::type;

template <std::size_t R, std::size_t... I>
constexpr bool is_permutation(const std::array<std::size_t, R>& p) {
  std::array<bool, R> seen{};
  for (auto a : p) {
    if (a >= R || seen[a]) return false;
    seen[a] = true;
  }
  return true;
}

template <class S, std::size_t... P>
struct permuted_shape {
  static constexpr extents_t<S::rank> value{S::static_extents[P]...};
  using type = shape_from_array<value>;
};

}  // namespace detail

/// A view of the whole of x.
template <strided_tensor X>
auto make_view(X&& x) {
  using T = detail::view_elem_t<X>;
  return TensorView<T, shape_type_t<X>>(x.data(), x.extents(), x.strides());
}

/// Swaps the last two axes (rank >= 2); static extents follow.
template <strided_tensor X>
auto transpose(X&& x) {
  using S = shape_type_t<X>;
  constexpr std::size_t R = S::rank;
  static_assert(R >= 2, "samor::transpose: needs rank >= 2 (use permute for other axes)");
  using T = detail::view_elem_t<X>;
  constexpr auto swapped = [] {
    auto e = S::static_extents;
    std::swap(e[R - 1], e[R - 2]);
    return e;
  }();
  static constexpr extents_t<R> se = swapped;
  auto e = x.extents();
  auto s = x.strides();
  std::swap(e[R - 1], e[R - 2]);
  std::swap(s[R - 1], s[R - 2]);
  return TensorView<T, shape_from_array<se>>(x.data(), e, s);
}

/// Swaps axes a and b (negative axes count from the end).
template <strided_tensor X>
auto transpose(X&& x, index_t a, index_t b) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t i = normalize_axis(a, R, "samor::transpose"), j = normalize_axis(b, R, "samor::transpose");
  auto e = x.extents();
  auto s = x.strides();
  std::swap(e[i], e[j]);
  std::swap(s[i], s[j]);
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R>>(x.data(), e, s);
}

/// Reorders axes: result axis k is source axis P_k. Static extents follow.
template <std::size_t... P, strided_tensor X>
  requires(sizeof...(P) > 0)
auto permute(X&& x) {
  using S = shape_type_t<X>;
  constexpr std::size_t R = S::rank;
  static_assert(sizeof...(P) == R, "samor::permute: give one axis per dimension");
  static_assert(detail::is_permutation<R>(std::array<std::size_t, R>{P...}),
                "samor::permute: the axes must be a permutation of 0..rank-1");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  return TensorView<detail::view_elem_t<X>, typename detail::permuted_shape<S, P...>::type>(
      x.data(), extents_t<R>{e0[P]...}, extents_t<R>{s0[P]...});
}

/// Reorders axes at run time: result axis k is source axis axes[k].
// The rank is spelled through shape_type rather than rank_v so that a non-tensor argument (an
// autograd Var) is a substitution failure in the signature, not a hard error (clang).
template <strided_tensor X>
auto permute(X&& x, const extents_t<std::remove_cvref_t<X>::shape_type::rank>& axes) {
  constexpr std::size_t R = rank_v<X>;
  std::array<std::size_t, R> p{};
  for (std::size_t k = 0; k < R; ++k) p[k] = normalize_axis(axes[k], R, "samor::permute");
  if (!detail::is_permutation<R>(p))
    throw shape_error("samor::permute: " + shape_string(axes) + " is not a permutation of the axes");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  extents_t<R> e{}, s{};
  for (std::size_t k = 0; k < R; ++k) {
    e[k] = e0[p[k]];
    s[k] = s0[p[k]];
  }
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R>>(x.data(), e, s);
}

/// Elements begin, begin+step, ... < end along axis (0 <= begin <= end <= extent, step >= 1).
template <strided_tensor X>
auto slice(X&& x, index_t axis, index_t begin, index_t end, index_t step = 1) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t a = normalize_axis(axis, R, "samor::slice");
  auto e = x.extents();
  auto s = x.strides();
  if (step < 1 || begin < 0 || end < begin || end > e[a])
    throw shape_error("samor::slice: range [" + std::to_string(begin) + ", " + std::to_string(end) +
                      ") step " + std::to_string(step) + " is invalid for axis " + std::to_string(a) +
                      " of shape " + shape_string(e));
  auto* p = x.data() + (e[a] > 0 ? begin * s[a] : 0);
  e[a] = (end - begin + step - 1) / step;
  s[a] *= step;
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R>>(p, e, s);
}

/// The sub-tensor at `index` along axis; rank drops by one.
template <strided_tensor X>
auto select(X&& x, index_t axis, index_t index) {
  constexpr std::size_t R = rank_v<X>;
  static_assert(R >= 1, "samor::select: needs rank >= 1");
  const std::size_t a = normalize_axis(axis, R, "samor::select");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  if (index < 0 || index >= e0[a])
    throw shape_error("samor::select: index " + std::to_string(index) + " is out of range for axis " +
                      std::to_string(a) + " of shape " + shape_string(e0));
  extents_t<R - 1> e{}, s{};
  for (std::size_t i = 0, k = 0; i < R; ++i)
    if (i != a) {
      e[k] = e0[i];
      s[k++] = s0[i];
    }
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R - 1>>(x.data() + index * s0[a], e, s);
}

/// New extents over the same elements; needs contiguous data. One extent may be -1
/// (inferred).
template <strided_tensor X, std::size_t R2>
auto reshape(X&& x, extents_t<R2> ext) {
  const index_t n = x.size();
  index_t known = 1;
  int infer = -1;
  for (std::size_t i = 0; i < R2; ++i) {
    if (ext[i] == -1 && infer < 0) {
      infer = static_cast<int>(i);
    } else if (ext[i] < 0) {
      throw shape_error("samor::reshape: invalid target " + shape_string(ext));
    } else {
      known *= ext[i];
    }
  }
  if (infer >= 0) {
    if (known == 0 || n % known != 0)
      throw shape_error("samor::reshape: cannot infer an extent of " + shape_string(ext) +
                        " for shape " + shape_string(x.extents()));
    ext[static_cast<std::size_t>(infer)] = n / known;
  }
  if (product(ext) != n)
    throw shape_error("samor::reshape: cannot view shape " + shape_string(x.extents()) + " as " +
                      shape_string(ext) + " (element counts differ)");
  if (!x.is_contiguous())
    throw shape_error("samor::reshape: shape " + shape_string(x.extents()) +
                      " is not contiguous; call .eval() first");
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R2>>(x.data(), ext);
}
/// Overload so that `reshape(x, {2, 3})` deduces the rank.
template <strided_tensor X, std::size_t R2>
auto reshape(X&& x, const index_t (&ext)[R2]) {
  extents_t<R2> e{};
  std::copy(ext, ext + R2, e.begin());
  return reshape(std::forward<X>(x), e);
}
/// Reshape to a static shape.
template <class S2, strided_tensor X>
  requires is_shape_v<S2>
auto reshape(X&& x) {
  static_assert(S2::is_static, "samor::reshape<S>: S must be fully static");
  if constexpr (shape_type_t<X>::is_static)
    static_assert(shape_type_t<X>::static_size == S2::static_size,
                  "samor::reshape<S>: the element counts differ");
  const auto v = reshape(std::forward<X>(x), S2::static_extents);
  return TensorView<detail::view_elem_t<X>, S2>(v.data(), S2::static_extents);
}

/// Inserts an axis of extent 1 at position axis (0..rank).
template <strided_tensor X>
auto unsqueeze(X&& x, index_t axis) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t a = normalize_axis(axis, R + 1, "samor::unsqueeze");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  extents_t<R + 1> e{}, s{};
  for (std::size_t i = 0, k = 0; i <= R; ++i) {
    if (i == a) {
      e[i] = 1;
      s[i] = (k < R) ? s0[k] * e0[k] : 1;
    } else {
      e[i] = e0[k];
      s[i] = s0[k++];
    }
  }
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R + 1>>(x.data(), e, s);
}

/// Removes an axis of extent 1.
template <strided_tensor X>
auto squeeze(X&& x, index_t axis) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t a = normalize_axis(axis, R, "samor::squeeze");
  if (x.extents()[a] != 1)
    throw shape_error("samor::squeeze: axis " + std::to_string(a) + " of shape " +
                      shape_string(x.extents()) + " is not of extent 1");
  return select(std::forward<X>(x), static_cast<index_t>(a), 0);
}

/// Repeats x along new leading axes and along its unit axes (NumPy rules) without
/// copying: those axes get stride 0. The view is read-only.
template <strided_tensor X, std::size_t R2>
auto broadcast_to(X&& x, const extents_t<R2>& ext) {
  constexpr std::size_t R = rank_v<X>;
  static_assert(R2 >= R, "samor::broadcast_to: the target rank must be at least the source rank");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  if (!broadcasts_to(e0, ext))
    throw shape_error("samor::broadcast_to: shape " + shape_string(e0) + " does not broadcast to " +
                      shape_string(ext));
  extents_t<R2> s{};
  for (std::size_t i = 0; i < R2; ++i) {
    if (i < R2 - R) {
      s[i] = 0;
    } else {
      const std::size_t j = i - (R2 - R);
      s[i] = e0[j] == ext[i] ? s0[j] : 0;
    }
  }
  using T = std::add_const_t<detail::view_elem_t<X>>;
  return TensorView<T, dynamic_shape<R2>>(x.data(), ext, s);
}
template <strided_tensor X, std::size_t R2>
auto broadcast_to(X&& x, const index_t (&ext)[R2]) {
  extents_t<R2> e{};
  std::copy(ext, ext + R2, e.begin());
  return broadcast_to(std::forward<X>(x), e);
}

/// Splits axis (extent n) into two axes (n / inner, inner); works on any strides.
template <strided_tensor X>
auto split_axis(X&& x, index_t axis, index_t inner) {
  constexpr std::size_t R = rank_v<X>;
  const std::size_t a = normalize_axis(axis, R, "samor::split_axis");
  const auto e0 = x.extents();
  const auto s0 = x.strides();
  if (inner < 1 || e0[a] % inner)
    throw shape_error("samor::split_axis: extent " + std::to_string(e0[a]) + " of axis " + std::to_string(a) +
                      " of shape " + shape_string(e0) + " is not a multiple of " + std::to_string(inner));
  extents_t<R + 1> e{}, s{};
  for (std::size_t i = 0, k = 0; i < R; ++i) {
    if (i == a) {
      e[k] = e0[i] / inner;
      s[k++] = s0[i] * inner;
      e[k] = inner;
      s[k++] = s0[i];
    } else {
      e[k] = e0[i];
      s[k++] = s0[i];
    }
  }
  return TensorView<detail::view_elem_t<X>, dynamic_shape<R + 1>>(x.data(), e, s);
}

/// All elements as rank 1 (contiguous data only).
template <strided_tensor X>
auto flatten(X&& x) {
  return reshape(std::forward<X>(x), extents_t<1>{x.size()});
}

namespace detail {
struct ViewOps {
  template <class X, class... A>
  static auto transpose(X& x, A&&... a) {
    return samor::transpose(x, std::forward<A>(a)...);
  }
  template <class X>
  static auto permute(X& x, const extents_t<rank_v<X>>& axes) {
    return samor::permute(x, axes);
  }
  template <class X, std::size_t N>
  static auto permute(X& x, const index_t (&axes)[N]) {
    static_assert(N == rank_v<X>, "samor::permute: give one axis per dimension");
    extents_t<N> a{};
    std::copy(axes, axes + N, a.begin());
    return samor::permute(x, a);
  }
  template <class X, class... A>
  static auto slice(X& x, A&&... a) {
    return samor::slice(x, std::forward<A>(a)...);
  }
  template <class X, class... A>
  static auto select(X& x, A&&... a) {
    return samor::select(x, std::forward<A>(a)...);
  }
  template <class X, class A>
  static auto reshape(X& x, A&& ext) {
    return samor::reshape(x, std::forward<A>(ext));
  }
  template <class X, class... A>
  static auto unsqueeze(X& x, A&&... a) {
    return samor::unsqueeze(x, std::forward<A>(a)...);
  }
  template <class X, class... A>
  static auto squeeze(X& x, A&&... a) {
    return samor::squeeze(x, std::forward<A>(a)...);
  }
  template <class X, class A>
  static auto broadcast_to(X& x, A&& ext) {
    return samor::broadcast_to(x, std::forward<A>(ext));
  }
  template <class X>
  static auto split_axis(X& x, index_t axis, index_t inner) {
    return samor::split_axis(x, axis, inner);
  }
  template <class X>
  static auto flatten(X& x) {
    return samor::flatten(x);
  }
};
}  // namespace detail

}  // namespace samor
// ---- end samor/core/views.hpp ----
// ---- end samor/core/tensor.hpp ----
// ---- begin samor/core/elementwise.hpp ----
// Lazy element-wise nodes: UnaryExpr<F, A> and BinaryExpr<F, A, B> differ only by
// their functor (functors.hpp). Binary operands broadcast under NumPy rules; a
// scalar operand becomes a rank-0 ScalarExpr. Nothing is computed until the
// expression is assigned or .eval()'d.

#include <string>
#include <type_traits>
#include <utility>


namespace samor {

namespace detail {

template <class F, class CE>
struct UnaryEval {
  using value_type = decltype(std::declval<const F&>()(std::declval<typename CE::value_type>()));
  static constexpr bool simd_ok = F::has_packet && CE::simd_ok && simd::vectorizable_v<value_type> &&
                                  std::is_same_v<value_type, typename CE::value_type>;
  F f;
  CE c;
  template <class V>
  void visit_strides(V&& v) {
    c.visit_strides(v);
  }
  template <class V>
  void visit_leaves(V&& v) const {
    c.visit_leaves(v);
  }
  void set_inner(std::size_t nd) { c.set_inner(nd); }
  bool unit_inner() const { return c.unit_inner(); }
  template <std::size_t R>
  void seek(const extents_t<R>& idx, std::size_t nd) {
    c.seek(idx, nd);
  }
  value_type scalar(index_t k) const { return f(c.scalar(k)); }
  auto packet(index_t k) const
    requires simd_ok
  {
    return f.packet(c.packet(k));
  }
  bool all_unit() const { return c.all_unit(); }
  auto packet_unit(index_t k) const
    requires simd_ok
  {
    return f.packet(c.packet_unit(k));
  }
};

template <class F, class LE, class RE>
struct BinaryEval {
  using value_type = typename LE::value_type;
  static constexpr bool simd_ok = F::has_packet && LE::simd_ok && RE::simd_ok;
  F f;
  LE l;
  RE r;
  template <class V>
  void visit_strides(V&& v) {
    l.visit_strides(v);
    r.visit_strides(v);
  }
  template <class V>
  void visit_leaves(V&& v) const {
    l.visit_leaves(v);
    r.visit_leaves(v);
  }
  void set_inner(std::size_t nd) {
    l.set_inner(nd);
    r.set_inner(nd);
  }
  bool unit_inner() const { return l.unit_inner() && r.unit_inner(); }
  template <std::size_t R>
  void seek(const extents_t<R>& idx, std::size_t nd) {
    l.seek(idx, nd);
    r.seek(idx, nd);
  }
  value_type scalar(index_t k) const { return f(l.scalar(k), r.scalar(k)); }
  auto packet(index_t k) const
    requires simd_ok
  {
    return f.packet(l.packet(k), r.packet(k));
  }
  bool all_unit() const { return l.all_unit() && r.all_unit(); }
  auto packet_unit(index_t k) const
    requires simd_ok
  {
    return f.packet(l.packet_unit(k), r.packet_unit(k));
  }
};

}  // namespace detail

/// f(a) element by element.
template <class F, class A>
class UnaryExpr : public Expr<UnaryExpr<F, A>> {
  using AD = std::remove_cvref_t<A>;

 public:
  using value_type = decltype(std::declval<const F&>()(std::declval<value_type_t<AD>>()));
  using shape_type = shape_type_t<AD>;
  static constexpr std::size_t rank = shape_type::rank;

  UnaryExpr(F f, A a) : f_(f), a_(std::forward<A>(a)) {}
  extents_t<rank> extents() const { return a_.extents(); }
  template <std::size_t R>
  auto evaluator(const extents_t<R>& dst) const {
    using CE = decltype(a_.template evaluator<R>(dst));
    return detail::UnaryEval<F, CE>{f_, a_.template evaluator<R>(dst)};
  }

 private:
  F f_;
  A a_;  // a const reference for lvalue tensors, a value otherwise
};

/// f(a, b) element by element, with NumPy broadcasting.
template <class F, class A, class B>
class BinaryExpr : public Expr<BinaryExpr<F, A, B>> {
  using AD = std::remove_cvref_t<A>;
  using BD = std::remove_cvref_t<B>;
  static_assert(std::is_same_v<value_type_t<AD>, value_type_t<BD>>,
                "samor: the operands have different element types; convert one with samor::cast<T>(x)");

 public:
  using value_type = value_type_t<AD>;
  using shape_type = broadcast_shape_t<shape_type_t<AD>, shape_type_t<BD>>;
  static constexpr std::size_t rank = shape_type::rank;

  BinaryExpr(F f, A a, B b)
      : f_(f), a_(std::forward<A>(a)), b_(std::forward<B>(b)),
        ext_(broadcast_extents(a_.extents(), b_.extents(), "samor: element-wise operation")) {}
  extents_t<rank> extents() const { return ext_; }
  template <std::size_t R>
  auto evaluator(const extents_t<R>& dst) const {
    using LE = decltype(a_.template evaluator<R>(dst));
    using RE = decltype(b_.template evaluator<R>(dst));
    return detail::BinaryEval<F, LE, RE>{f_, a_.template evaluator<R>(dst), b_.template evaluator<R>(dst)};
  }

 private:
  F f_;
  A a_;
  B b_;
  extents_t<rank> ext_;
};

namespace detail {

template <class F, class A>
auto make_unary(A&& a) {
  return UnaryExpr<F, stored_t<A>>(F{}, std::forward<A>(a));
}
template <class F, class A, class B>
auto make_binary(A&& a, B&& b) {
  if constexpr (arithmetic<A>) {
    using T = value_type_t<B>;
    return BinaryExpr<F, ScalarExpr<T>, stored_t<B>>(F{}, ScalarExpr<T>(static_cast<T>(a)),
                                                     std::forward<B>(b));
  } else if constexpr (arithmetic<B>) {
    using T = value_type_t<A>;
    return BinaryExpr<F, stored_t<A>, ScalarExpr<T>>(F{}, std::forward<A>(a),
                                                     ScalarExpr<T>(static_cast<T>(b)));
  } else {
    return BinaryExpr<F, stored_t<A>, stored_t<B>>(F{}, std::forward<A>(a), std::forward<B>(b));
  }
}

}  // namespace detail

/// Operands of binary functions: two expressions, or an expression and a scalar.
template <class A, class B>
concept binary_operands = (expression<A> && expression<B>) || (expression<A> && arithmetic<B>) ||
                          (arithmetic<A> && expression<B>);

#define SAMOR_BINARY_OPERATOR(OP, F)                    \
  template <class A, class B>                           \
    requires binary_operands<A, B>                      \
  auto operator OP(A&& a, B&& b) {                      \
    return detail::make_binary<ops::F>(std::forward<A>(a), std::forward<B>(b)); \
  }
SAMOR_BINARY_OPERATOR(+, Add)
SAMOR_BINARY_OPERATOR(-, Sub)
SAMOR_BINARY_OPERATOR(*, Mul)
SAMOR_BINARY_OPERATOR(/, Div)
#undef SAMOR_BINARY_OPERATOR

#define SAMOR_BINARY_FUNCTION(NAME, F)                  \
  template <class A, class B>                           \
    requires binary_operands<A, B>                      \
  auto NAME(A&& a, B&& b) {                             \
    return detail::make_binary<ops::F>(std::forward<A>(a), std::forward<B>(b)); \
  }
/// Element-wise minimum and maximum (the reductions are min/max along an axis).
SAMOR_BINARY_FUNCTION(minimum, Minimum)
SAMOR_BINARY_FUNCTION(maximum, Maximum)
SAMOR_BINARY_FUNCTION(pow, Pow)
#undef SAMOR_BINARY_FUNCTION

template <expression A>
auto operator-(A&& a) {
  return detail::make_unary<ops::Neg>(std::forward<A>(a));
}

#define SAMOR_UNARY_FUNCTION(NAME, F)                         \
  template <expression A>                                     \
  auto NAME(A&& a) {                                          \
    return detail::make_unary<ops::F>(std::forward<A>(a));    \
  }
SAMOR_UNARY_FUNCTION(abs, Abs)
SAMOR_UNARY_FUNCTION(exp, Exp)
SAMOR_UNARY_FUNCTION(log, Log)
SAMOR_UNARY_FUNCTION(sqrt, Sqrt)
SAMOR_UNARY_FUNCTION(rsqrt, Rsqrt)
SAMOR_UNARY_FUNCTION(square, Square)
SAMOR_UNARY_FUNCTION(reciprocal, Reciprocal)
SAMOR_UNARY_FUNCTION(tanh, Tanh)
SAMOR_UNARY_FUNCTION(sin, Sin)
SAMOR_UNARY_FUNCTION(cos, Cos)
SAMOR_UNARY_FUNCTION(sigmoid, Sigmoid)
SAMOR_UNARY_FUNCTION(relu, Relu)
SAMOR_UNARY_FUNCTION(gelu, Gelu)
SAMOR_UNARY_FUNCTION(gelu_tanh, GeluTanh)
/// Derivatives of gelu, gelu_tanh and relu (used by backward rules).
SAMOR_UNARY_FUNCTION(gelu_derivative, GeluGrad)
SAMOR_UNARY_FUNCTION(gelu_tanh_derivative, GeluTanhGrad)
SAMOR_UNARY_FUNCTION(step, Step)
#undef SAMOR_UNARY_FUNCTION

/// Element-wise conversion to U.
template <class U, expression A>
auto cast(A&& a) {
  return UnaryExpr<ops::Cast<U>, detail::stored_t<A>>(ops::Cast<U>{}, std::forward<A>(a));
}

}  // namespace samor
// ---- end samor/core/elementwise.hpp ----
// ---- begin samor/core/reduce.hpp ----
// Reductions along an axis (sum, mean, max, min, argmax, logsumexp), whole-tensor
// sums, and the fused softmax / log-softmax along an axis. Each views its input as
// (outer, n, inner) around the axis: rows (inner == 1) reduce with several SIMD
// accumulators, columns (inner > 1) reduce with SIMD across inner. Every output
// element is computed by one thread in a fixed order, so results do not depend on
// the thread count.

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>


namespace samor {

namespace detail {

// Contiguous access to any expression: the tensor's own memory when it already is
// contiguous, otherwise an evaluated copy.
template <class E>
class ContiguousInput {
 public:
  using T = value_type_t<E>;
  static constexpr std::size_t R = rank_v<E>;
  explicit ContiguousInput(const E& e) {
    if constexpr (strided_tensor<E>) {
      if (e.is_contiguous()) {
        ptr_ = e.data();
        ext_ = e.extents();
        return;
      }
    }
    copy_ = Tensor<T, dynamic_shape<R>>(e);
    ptr_ = copy_.data();
    ext_ = copy_.extents();
  }
  const T* data() const { return ptr_; }
  const extents_t<R>& extents() const { return ext_; }

 private:
  const T* ptr_ = nullptr;
  extents_t<R> ext_{};
  Tensor<T, dynamic_shape<R>> copy_;
};

struct AxisSplit {
  index_t outer, n, inner;
};
template <std::size_t R>
AxisSplit split_at(const extents_t<R>& e, std::size_t a) {
  AxisSplit s{1, e[a], 1};
  for (std::size_t i = 0; i < a; ++i) s.outer *= e[i];
  for (std::size_t i = a + 1; i < R; ++i) s.inner *= e[i];
  return s;
}
template <std::size_t R>
extents_t<R - 1> drop_axis(const extents_t<R>& e, std::size_t a) {
  extents_t<R - 1> r{};
  for (std::size_t i = 0, k = 0; i < R; ++i)
    if (i != a) r[k++] = e[i];
  return r;
}

struct SumReducer {
  template <class T>
  static T init() {
    return T(0);
  }
  template <class T>
  static T combine(T a, T b) {
    return a + b;
  }
  template <class B>
  static B combine_packet(const B& a, const B& b) {
    return a + b;
  }
  template <class T>
  static T horizontal(const simd::batch<T>& v) {
    return simd::hsum(v);
  }
};
struct MaxReducer {
  template <class T>
  static T init() {
    return -std::numeric_limits<T>::infinity();
  }
  template <class T>
  static T combine(T a, T b) {
    return b > a ? b : a;
  }
  template <class B>
  static B combine_packet(const B& a, const B& b) {
    return xsimd::max(a, b);
  }
  template <class T>
  static T horizontal(const simd::batch<T>& v) {
    return simd::hmax(v);
  }
};
struct MinReducer {
  template <class T>
  static T init() {
    return std::numeric_limits<T>::infinity();
  }
  template <class T>
  static T combine(T a, T b) {
    return b < a ? b : a;
  }
  template <class B>
  static B combine_packet(const B& a, const B& b) {
    return xsimd::min(a, b);
  }
  template <class T>
  static T horizontal(const simd::batch<T>& v) {
    return -simd::hmax(-v);
  }
};

// Reduces n contiguous values with four independent accumulators.
template <class Red, class T>
T reduce_row(const T* p, index_t n) {
  index_t k = 0;
  T acc = Red::template init<T>();
  if constexpr (simd::vectorizable_v<T>) {
    constexpr index_t W = simd::width<T>;
    if (n >= 4 * W) {
      using B = simd::batch<T>;
      B a0 = simd::load(p), a1 = simd::load(p + W), a2 = simd::load(p + 2 * W), a3 = simd::load(p + 3 * W);
      for (k = 4 * W; k + 4 * W <= n; k += 4 * W) {
        a0 = Red::combine_packet(a0, simd::load(p + k));
        a1 = Red::combine_packet(a1, simd::load(p + k + W));
        a2 = Red::combine_packet(a2, simd::load(p + k + 2 * W));
        a3 = Red::combine_packet(a3, simd::load(p + k + 3 * W));
      }
      for (; k + W <= n; k += W) a0 = Red::combine_packet(a0, simd::load(p + k));
      acc = Red::template horizontal<T>(Red::combine_packet(Red::combine_packet(a0, a1), Red::combine_packet(a2, a3)));
    }
  }
  for (; k < n; ++k) acc = Red::combine(acc, p[k]);
  return acc;
}

// out[j] = reduce over r of p[r * inner + j], j in [j0, j1). Rows outermost, so the
// input streams through once; each out[j] still combines r = 0, 1, ... in order.
template <class Red, class T>
void reduce_columns(const T* p, index_t n, index_t inner, T* out, index_t j0, index_t j1) {
  for (index_t j = j0; j < j1; ++j) out[j] = Red::template init<T>();
  for (index_t r = 0; r < n; ++r) {
    const T* row = p + r * inner;
    index_t j = j0;
    if constexpr (simd::vectorizable_v<T>) {
      constexpr index_t W = simd::width<T>;
      for (; j + W <= j1; j += W)
        simd::store(out + j, Red::combine_packet(simd::load(out + j), simd::load(row + j)));
    }
    for (; j < j1; ++j) out[j] = Red::combine(out[j], row[j]);
  }
}

// Runs f(o, j0, j1) over outer rows o and inner ranges, in parallel when large.
template <class F>
void for_outer_inner(const AxisSplit& s, F&& f) {
  const index_t work = s.outer * s.n * s.inner;
  if (work < parallel_elementwise_grain) {
    for (index_t o = 0; o < s.outer; ++o) f(o, index_t{0}, s.inner);
  } else if (s.outer >= num_threads()) {
    parallel_for(s.outer, 1, [&](index_t b, index_t e) {
      for (index_t o = b; o < e; ++o) f(o, index_t{0}, s.inner);
    });
  } else {
    parallel_for(s.inner, 64, [&](index_t b, index_t e) {
      for (index_t o = 0; o < s.outer; ++o) f(o, b, e);
    });
  }
}

template <class Red, class E>
auto reduce_axis(const E& x, index_t axis, const char* what) {
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  static_assert(R >= 1, "samor: reductions along an axis need rank >= 1");
  const std::size_t a = normalize_axis(axis, R, what);
  const ContiguousInput<E> in(x);
  const AxisSplit s = split_at(in.extents(), a);
  if (s.n == 0 && !std::is_same_v<Red, SumReducer>)
    throw shape_error(std::string(what) + ": axis " + std::to_string(a) + " of shape " +
                      shape_string(in.extents()) + " is empty");
  Tensor<T, dynamic_shape<R - 1>> out(drop_axis(in.extents(), a), uninitialized);
  T* o = out.data();
  const T* p = in.data();
  for_outer_inner(s, [&](index_t r, index_t j0, index_t j1) {
    const T* base = p + r * s.n * s.inner;
    if (s.inner == 1)
      o[r] = reduce_row<Red>(base, s.n);
    else
      reduce_columns<Red>(base, s.n, s.inner, o + r * s.inner, j0, j1);
  });
  return out;
}

}  // namespace detail

/// Sum along axis; the axis is removed. `x` may be any expression.
template <expression E>
auto sum(const E& x, index_t axis) {
  return detail::reduce_axis<detail::SumReducer>(x, axis, "samor::sum");
}
/// Mean along axis (sum / extent).
template <expression E>
auto mean(const E& x, index_t axis) {
  auto s = detail::reduce_axis<detail::SumReducer>(x, axis, "samor::mean");
  const index_t n = x.extents()[normalize_axis(axis, rank_v<E>, "samor::mean")];
  s *= value_type_t<E>(1) / static_cast<value_type_t<E>>(n);
  return s;
}
/// Maximum along axis (throws on an empty axis).
template <expression E>
auto max(const E& x, index_t axis) {
  return detail::reduce_axis<detail::MaxReducer>(x, axis, "samor::max");
}
/// Minimum along axis (throws on an empty axis).
template <expression E>
auto min(const E& x, index_t axis) {
  return detail::reduce_axis<detail::MinReducer>(x, axis, "samor::min");
}

/// Sum of all elements.
template <expression E>
value_type_t<E> sum(const E& x) {
  const detail::ContiguousInput<E> in(x);
  return detail::reduce_row<detail::SumReducer>(in.data(), product(in.extents()));
}
/// Mean of all elements.
template <expression E>
value_type_t<E> mean(const E& x) {
  const detail::ContiguousInput<E> in(x);
  const index_t n = product(in.extents());
  if (n == 0) throw shape_error("samor::mean: the tensor is empty");
  return detail::reduce_row<detail::SumReducer>(in.data(), n) / static_cast<value_type_t<E>>(n);
}
/// Largest element (throws when empty).
template <expression E>
value_type_t<E> max(const E& x) {
  const detail::ContiguousInput<E> in(x);
  const index_t n = product(in.extents());
  if (n == 0) throw shape_error("samor::max: the tensor is empty");
  return detail::reduce_row<detail::MaxReducer>(in.data(), n);
}

/// Index of the first maximum along axis.
template <expression E>
auto argmax(const E& x, index_t axis) {
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, "samor::argmax");
  const detail::ContiguousInput<E> in(x);
  const detail::AxisSplit s = detail::split_at(in.extents(), a);
  if (s.n == 0)
    throw shape_error("samor::argmax: axis " + std::to_string(a) + " of shape " +
                      shape_string(in.extents()) + " is empty");
  Tensor<index_t, dynamic_shape<R - 1>> out(detail::drop_axis(in.extents(), a));
  const T* p = in.data();
  index_t* o = out.data();
  detail::for_outer_inner(s, [&](index_t r, index_t j0, index_t j1) {
    for (index_t j = j0; j < j1; ++j) {
      const T* q = p + r * s.n * s.inner + j;
      index_t best = 0;
      T bv = q[0];
      for (index_t k = 1; k < s.n; ++k)
        if (q[k * s.inner] > bv) {
          bv = q[k * s.inner];
          best = k;
        }
      o[r * s.inner + j] = best;
    }
  });
  return out;
}

namespace detail {

/// sum_k exp(in[k] - shift) over n contiguous values, writing each exp to out[k] unless out
/// is null; SIMD for float and double (out may equal in).
template <class T>
T exp_shifted_sum(const T* in, T* out, index_t n, T shift) {
  T total = 0;
  index_t k = 0;
  if constexpr (simd::vectorizable_v<T>) {
    constexpr index_t W = simd::width<T>;
    auto acc = simd::splat(T(0));
    const auto sh = simd::splat(shift);
    for (; k + W <= n; k += W) {
      auto v = xsimd::exp(simd::load(in + k) - sh);
      if (out) simd::store(out + k, v);
      acc += v;
    }
    if (k < n) {
      // The tail through one padded register (exp(-inf) = 0 adds nothing): short rows such
      // as attention over 24 joints would otherwise spend most of their time in scalar exp.
      alignas(64) T buf[W];
      for (index_t i = 0; i < W; ++i) buf[i] = k + i < n ? in[k + i] : -std::numeric_limits<T>::infinity();
      const auto v = xsimd::exp(simd::load(buf) - sh);
      acc += v;
      if (out) {
        simd::store(buf, v);
        for (index_t i = 0; k + i < n; ++i) out[k + i] = buf[i];
      }
      k = n;
    }
    total = simd::hsum(acc);
  }
  for (; k < n; ++k) {
    const T v = std::exp(in[k] - shift);
    if (out) out[k] = v;
    total += v;
  }
  return total;
}

// The softmax family on (outer, n, inner): out = softmax (Log = false) or
// log_softmax (Log = true), or, with Lse, only the log-sum-exp per column.
template <bool Log, class T>
void softmax_rows(const T* p, T* out, const AxisSplit& s, index_t r, index_t j0, index_t j1) {
  const T* base = p + r * s.n * s.inner;
  T* ob = out + r * s.n * s.inner;
  if (s.inner == 1) {
    const T m = reduce_row<MaxReducer>(base, s.n);
    const T shift = std::isfinite(m) ? m : T(0);
    const T total = exp_shifted_sum(base, Log ? static_cast<T*>(nullptr) : ob, s.n, shift);
    if constexpr (Log) {
      const T l = shift + std::log(total);
      for (index_t i = 0; i < s.n; ++i) ob[i] = base[i] - l;
    } else {
      const T inv = T(1) / total;
      for (index_t i = 0; i < s.n; ++i) ob[i] *= inv;
    }
    return;
  }
  for (index_t j = j0; j < j1; ++j) {
    T m = -std::numeric_limits<T>::infinity();
    for (index_t k = 0; k < s.n; ++k) m = std::max(m, base[k * s.inner + j]);
    const T shift = std::isfinite(m) ? m : T(0);
    T total = 0;
    for (index_t k = 0; k < s.n; ++k) {
      const T v = std::exp(base[k * s.inner + j] - shift);
      if constexpr (!Log) ob[k * s.inner + j] = v;
      total += v;
    }
    if constexpr (Log) {
      const T l = shift + std::log(total);
      for (index_t k = 0; k < s.n; ++k) ob[k * s.inner + j] = base[k * s.inner + j] - l;
    } else {
      const T inv = T(1) / total;
      for (index_t k = 0; k < s.n; ++k) ob[k * s.inner + j] *= inv;
    }
  }
}

template <bool Log, class E>
auto softmax_impl(const E& x, index_t axis, const char* what) {
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, what);
  const ContiguousInput<E> in(x);
  const AxisSplit s = split_at(in.extents(), a);
  Tensor<T, shape_type_t<E>> out(in.extents(), uninitialized);
  for_outer_inner(s, [&](index_t r, index_t j0, index_t j1) {
    softmax_rows<Log>(in.data(), out.data(), s, r, j0, j1);
  });
  return out;
}

}  // namespace detail

/// Softmax along axis, max-shifted for stability (a row of -inf gives NaN, as in PyTorch).
template <expression E>
auto softmax(const E& x, index_t axis) {
  static_assert(std::is_floating_point_v<value_type_t<E>>, "samor::softmax: needs floating point");
  return detail::softmax_impl<false>(x, axis, "samor::softmax");
}
/// log(softmax(x)) along axis, computed stably.
template <expression E>
auto log_softmax(const E& x, index_t axis) {
  static_assert(std::is_floating_point_v<value_type_t<E>>, "samor::log_softmax: needs floating point");
  return detail::softmax_impl<true>(x, axis, "samor::log_softmax");
}

/// log(sum(exp(x))) along axis, max-shifted for stability.
template <expression E>
auto logsumexp(const E& x, index_t axis) {
  using T = value_type_t<E>;
  static_assert(std::is_floating_point_v<T>, "samor::logsumexp: needs floating point");
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, "samor::logsumexp");
  const detail::ContiguousInput<E> in(x);
  const detail::AxisSplit s = detail::split_at(in.extents(), a);
  Tensor<T, dynamic_shape<R - 1>> out(detail::drop_axis(in.extents(), a), uninitialized);
  const T* p = in.data();
  T* o = out.data();
  detail::for_outer_inner(s, [&](index_t r, index_t j0, index_t j1) {
    for (index_t j = j0; j < j1; ++j) {
      const T* q = p + r * s.n * s.inner + j;
      T m = -std::numeric_limits<T>::infinity();
      for (index_t k = 0; k < s.n; ++k) m = std::max(m, q[k * s.inner]);
      if (!std::isfinite(m)) {
        o[r * s.inner + j] = m;  // all -inf (or empty): -inf; +inf stays +inf
        continue;
      }
      T total = 0;
      for (index_t k = 0; k < s.n; ++k) total += std::exp(q[k * s.inner] - m);
      o[r * s.inner + j] = m + std::log(total);
    }
  });
  return out;
}

}  // namespace samor
// ---- end samor/core/reduce.hpp ----
// ---- begin samor/core/matmul.hpp ----
// matmul(a, b): (..., M, K) x (..., K, N) -> (..., M, N), written straight into the
// destination: float products on AVX-512 targets through samor's blocked kernel
// (core/detail/sgemm_avx512.hpp), small products through a register-tiled kernel, the rest
// through Eigen's GEMM. Batch axes broadcast (NumPy rules); a
// batch that only a shares (b of rank 2, the usual x * W) folds into one large
// GEMM. Transposed operands are views (transpose(w)), mapped to Eigen's column-major
// layout without copies. Large products are split across the thread pool by rows
// (or columns) of the destination, one single-threaded GEMM per part, so the
// result depends only on the thread count.

#include <algorithm>
#include <string>
#include <type_traits>
#include <vector>

#include <Eigen/Core>

#if defined(__AVX512F__)
#include <immintrin.h>

// ---- begin samor/core/detail/sgemm_avx512.hpp ----
// A blocked single-precision GEMM for AVX-512: C (unit column stride) = beta C + alpha A B.
//
// Eigen's float GEMM (a 48 x 4 register tile, A and B always packed) runs the model's
// projection shapes, (6144 x 128)(128 x 512) and their backward forms, at 100-150 GFLOP/s on
// one core of the development machine, whose FMA peak is about 210. This kernel keeps a
// 6 x 64 tile of C in 24 zmm registers (4 loads of B and 6 broadcasts of A per 24 FMAs) and
// packs only what needs it:
//   - A is read in place when its rows are unit-stride (six row pointers; the tile walks k
//     along them), and packed into k-major 6-row panels when it is a transposed view.
//   - B is packed into k-major 64-column panels (kc x 64, zero padded) per (kc x nc) block,
//     except when there are few rows of C to amortize packing over and B's rows are
//     unit-stride: then the tile reads B in place.
// Blocking: kc = 512 rows of B per block (one panel, 128 KiB, stays in the 1 MiB L2 while
// the six-row strips of A stream past it), nc = 256 columns.
//
// Empty unless the translation unit targets AVX-512 (-march=native on such a CPU, or
// -mavx512f); gemm_serial in core/matmul.hpp picks it for float products too large for the
// small-matrix kernel.

#include <algorithm>
#include <cstddef>
#include <cstdlib>
#include <memory>
#include <new>


#if defined(__AVX512F__)
#include <immintrin.h>

namespace samor::detail::avx512 {

inline constexpr index_t sgemm_mr = 6;    // rows of the register tile
inline constexpr index_t sgemm_nr = 64;   // columns of the register tile (4 registers)
inline constexpr index_t sgemm_kc = 512;  // depth of one block
inline constexpr index_t sgemm_nc = 256;  // columns of one packed block of B
inline constexpr index_t sgemm_mc = 516;  // rows of one packed block of a transposed A (86 strips)

// Per-thread packing memory of at least `floats` floats (grown on demand, kept for reuse).
inline float* sgemm_scratch(std::size_t floats) {
  struct FreeDeleter {
    void operator()(float* p) const noexcept { std::free(p); }
  };
  thread_local std::unique_ptr<float, FreeDeleter> buf;
  thread_local std::size_t capacity = 0;
  if (capacity < floats) {
    buf.reset(static_cast<float*>(std::aligned_alloc(64, (floats * sizeof(float) + 63) / 64 * 64)));
    if (!buf) {
      capacity = 0;
      throw std::bad_alloc();
    }
    capacity = floats;
  }
  return buf.get();
}

// The register tile: acc (6 x 64) = sum over k < kc of A[r, k] B[k, 0:64], then
// C[0:mr, 0:nr] = (beta ? C : 0) + alpha acc.
//   PackedA: a[k * 6 + r]; otherwise row r starts at a + r * ars (rows past mr repeat the last).
//   PackedB: b[k * 64 + j], 64-byte aligned; otherwise row k at b + k * brs, columns past nr
//            masked off.
template <bool PackedA, bool PackedB>
inline void sgemm_tile(index_t kc, const float* __restrict a, index_t ars, const float* __restrict b, index_t brs,
                       float* c, index_t crs, float alpha, bool beta, const float* bias, index_t mr, index_t nr) {
  const float* a0 = a;
  const float* a1 = a + std::min<index_t>(1, mr - 1) * ars;
  const float* a2 = a + std::min<index_t>(2, mr - 1) * ars;
  const float* a3 = a + std::min<index_t>(3, mr - 1) * ars;
  const float* a4 = a + std::min<index_t>(4, mr - 1) * ars;
  const float* a5 = a + std::min<index_t>(5, mr - 1) * ars;
  auto lane_mask = [nr](int q) -> __mmask16 {
    const index_t w = std::clamp<index_t>(nr - 16 * q, 0, 16);
    return static_cast<__mmask16>((1u << w) - 1u);
  };
  const __mmask16 m0 = lane_mask(0), m1 = lane_mask(1), m2 = lane_mask(2), m3 = lane_mask(3);
  if (beta)  // the tile's rows of C are read at the end: start fetching them now
    for (index_t r = 0; r < mr; ++r)
      for (int q = 0; q < 4; ++q) _mm_prefetch(reinterpret_cast<const char*>(c + r * crs + 16 * q), _MM_HINT_T0);

  __m512 c00 = _mm512_setzero_ps(), c01 = c00, c02 = c00, c03 = c00;
  __m512 c10 = c00, c11 = c00, c12 = c00, c13 = c00;
  __m512 c20 = c00, c21 = c00, c22 = c00, c23 = c00;
  __m512 c30 = c00, c31 = c00, c32 = c00, c33 = c00;
  __m512 c40 = c00, c41 = c00, c42 = c00, c43 = c00;
  __m512 c50 = c00, c51 = c00, c52 = c00, c53 = c00;
  for (index_t k = 0; k < kc; ++k) {
    __m512 b0, b1, b2, b3;
    if constexpr (PackedB) {
      b0 = _mm512_load_ps(b);
      b1 = _mm512_load_ps(b + 16);
      b2 = _mm512_load_ps(b + 32);
      b3 = _mm512_load_ps(b + 48);
      b += sgemm_nr;
    } else {
      b0 = _mm512_maskz_loadu_ps(m0, b);
      b1 = _mm512_maskz_loadu_ps(m1, b + 16);
      b2 = _mm512_maskz_loadu_ps(m2, b + 32);
      b3 = _mm512_maskz_loadu_ps(m3, b + 48);
      b += brs;
    }
    __m512 av;
#define SAMOR_SGEMM_ROW(r)                                    \
  av = _mm512_set1_ps(PackedA ? a[r] : a##r[k]);               \
  c##r##0 = _mm512_fmadd_ps(av, b0, c##r##0);                  \
  c##r##1 = _mm512_fmadd_ps(av, b1, c##r##1);                  \
  c##r##2 = _mm512_fmadd_ps(av, b2, c##r##2);                  \
  c##r##3 = _mm512_fmadd_ps(av, b3, c##r##3);
    SAMOR_SGEMM_ROW(0)
    SAMOR_SGEMM_ROW(1)
    SAMOR_SGEMM_ROW(2)
    SAMOR_SGEMM_ROW(3)
    SAMOR_SGEMM_ROW(4)
    SAMOR_SGEMM_ROW(5)
#undef SAMOR_SGEMM_ROW
    if constexpr (PackedA) a += sgemm_mr;
  }

  const __m512 va = _mm512_set1_ps(alpha);
  // One row of the tile: C = alpha acc (+ C) (+ bias), four registers, masked past nr.
  auto store_row = [&](float* cr, __m512 x0, __m512 x1, __m512 x2, __m512 x3) {
    if (beta) {
      x0 = _mm512_fmadd_ps(x0, va, _mm512_maskz_loadu_ps(m0, cr));
      x1 = _mm512_fmadd_ps(x1, va, _mm512_maskz_loadu_ps(m1, cr + 16));
      x2 = _mm512_fmadd_ps(x2, va, _mm512_maskz_loadu_ps(m2, cr + 32));
      x3 = _mm512_fmadd_ps(x3, va, _mm512_maskz_loadu_ps(m3, cr + 48));
    } else {
      x0 = _mm512_mul_ps(x0, va);
      x1 = _mm512_mul_ps(x1, va);
      x2 = _mm512_mul_ps(x2, va);
      x3 = _mm512_mul_ps(x3, va);
    }
    if (bias) {
      x0 = _mm512_add_ps(x0, _mm512_maskz_loadu_ps(m0, bias));
      x1 = _mm512_add_ps(x1, _mm512_maskz_loadu_ps(m1, bias + 16));
      x2 = _mm512_add_ps(x2, _mm512_maskz_loadu_ps(m2, bias + 32));
      x3 = _mm512_add_ps(x3, _mm512_maskz_loadu_ps(m3, bias + 48));
    }
    _mm512_mask_storeu_ps(cr, m0, x0);
    _mm512_mask_storeu_ps(cr + 16, m1, x1);
    _mm512_mask_storeu_ps(cr + 32, m2, x2);
    _mm512_mask_storeu_ps(cr + 48, m3, x3);
  };
  store_row(c, c00, c01, c02, c03);
  if (mr > 1) store_row(c + crs, c10, c11, c12, c13);
  if (mr > 2) store_row(c + 2 * crs, c20, c21, c22, c23);
  if (mr > 3) store_row(c + 3 * crs, c30, c31, c32, c33);
  if (mr > 4) store_row(c + 4 * crs, c40, c41, c42, c43);
  if (mr > 5) store_row(c + 5 * crs, c50, c51, c52, c53);
}

// B[k0 : k0 + kc, j0 : j0 + nc] (strides brs, bcs) -> panels of 64 columns, each kc x 64
// k-major, zero padded past nc.
inline void sgemm_pack_b(const float* b, index_t brs, index_t bcs, index_t kc, index_t nc, float* out) {
  for (index_t jp = 0; jp < nc; jp += sgemm_nr) {
    const index_t w = std::min(sgemm_nr, nc - jp);
    float* panel = out + jp * kc;
    if (bcs == 1) {
      const __mmask16 m0 = static_cast<__mmask16>((1u << std::clamp<index_t>(w, 0, 16)) - 1u);
      const __mmask16 m1 = static_cast<__mmask16>((1u << std::clamp<index_t>(w - 16, 0, 16)) - 1u);
      const __mmask16 m2 = static_cast<__mmask16>((1u << std::clamp<index_t>(w - 32, 0, 16)) - 1u);
      const __mmask16 m3 = static_cast<__mmask16>((1u << std::clamp<index_t>(w - 48, 0, 16)) - 1u);
      for (index_t k = 0; k < kc; ++k) {
        const float* src = b + k * brs + jp;
        float* d = panel + k * sgemm_nr;
        _mm512_store_ps(d, _mm512_maskz_loadu_ps(m0, src));
        _mm512_store_ps(d + 16, _mm512_maskz_loadu_ps(m1, src + 16));
        _mm512_store_ps(d + 32, _mm512_maskz_loadu_ps(m2, src + 32));
        _mm512_store_ps(d + 48, _mm512_maskz_loadu_ps(m3, src + 48));
      }
    } else if (brs == 1 && 15 * bcs < (index_t{1} << 31) / 4) {
      // A transposed view: gather 16 columns of one row of B per instruction.
      const __m512i idx = _mm512_mullo_epi32(
          _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
          _mm512_set1_epi32(static_cast<int>(bcs)));
      for (int q = 0; q < 4; ++q) {
        const index_t wq = std::clamp<index_t>(w - 16 * q, 0, 16);
        const __mmask16 m = static_cast<__mmask16>((1u << wq) - 1u);
        const float* col = b + (jp + 16 * q) * bcs;
        for (index_t k = 0; k < kc; ++k)
          _mm512_store_ps(panel + k * sgemm_nr + 16 * q,
                          wq == 0 ? _mm512_setzero_ps()
                                  : _mm512_mask_i32gather_ps(_mm512_setzero_ps(), m, idx, col + k, 4));
      }
    } else {  // any other strides
      for (index_t k = 0; k < kc; ++k) {
        float* d = panel + k * sgemm_nr;
        for (index_t j = w; j < sgemm_nr; ++j) d[j] = 0.f;
      }
      for (index_t j = 0; j < w; ++j) {
        const float* src = b + (jp + j) * bcs;
        for (index_t k = 0; k < kc; ++k) panel[k * sgemm_nr + j] = src[k * brs];
      }
    }
  }
}

// A[0 : M, k0 : k0 + kc] (strides ars, acs; a points at element (0, k0)) -> k-major strips
// of 6 rows (strip s at out + s * kc * 6), rows past M zero. A transposed view (ars == 1)
// is read along its unit-stride rows of memory.
inline void sgemm_pack_a(const float* a, index_t ars, index_t acs, index_t M, index_t kc, float* out) {
  const index_t strips = (M + sgemm_mr - 1) / sgemm_mr;
  if (M % sgemm_mr)
    for (index_t k = 0; k < kc; ++k)
      for (index_t r = M % sgemm_mr; r < sgemm_mr; ++r) out[(strips - 1) * kc * sgemm_mr + k * sgemm_mr + r] = 0.f;
  const index_t full = M / sgemm_mr, rest = M % sgemm_mr;
  // Strip by strip, so that the writes are sequential (the reads hit the cache: each row of
  // memory serves about three strips).
  for (index_t st = 0; st < full; ++st) {
    float* dst = out + st * kc * sgemm_mr;
    const float* src = a + st * sgemm_mr * ars;
    if (ars == 1) {  // six neighbours in memory: one masked load and store per k
      for (index_t k = 0; k < kc; ++k)
        _mm256_mask_storeu_ps(dst + k * sgemm_mr, 0x3F, _mm256_maskz_loadu_ps(0x3F, src + k * acs));
    } else {
      for (index_t k = 0; k < kc; ++k)
        for (index_t r = 0; r < sgemm_mr; ++r) dst[k * sgemm_mr + r] = src[k * acs + r * ars];
    }
  }
  for (index_t k = 0; k < kc; ++k)
    for (index_t r = 0; r < rest; ++r)
      out[full * kc * sgemm_mr + k * sgemm_mr + r] = a[k * acs + (full * sgemm_mr + r) * ars];
}

// C (M x N at c, row stride crs, unit columns) = (beta ? C : 0) + alpha A B (+ bias), with
// A (M x K) at a (strides ars, acs), B (K x N) at b (strides brs, bcs), any strides, and
// bias (N) or null added to every row (a linear layer's bias, in the same pass over C).
inline void sgemm(index_t M, index_t N, index_t K, float alpha, const float* a, index_t ars, index_t acs,
                  const float* b, index_t brs, index_t bcs, bool beta, float* c, index_t crs,
                  const float* bias = nullptr) {
  if (M <= 0 || N <= 0) return;
  if (K <= 0) {
    for (index_t i = 0; i < M; ++i)
      for (index_t j = 0; j < N; ++j) c[i * crs + j] = (beta ? c[i * crs + j] : 0.f) + (bias ? bias[j] : 0.f);
    return;
  }
  // Packing B costs K N moves per block; with few rows of C it is not repaid.
  const bool direct_b = bcs == 1 && M <= 4 * sgemm_mr;
  const bool direct_a = acs == 1;
  // A transposed A is packed once per k-block: all of it when it is small (a weight
  // gradient's M rows), otherwise one block of rows at a time.
  const index_t mc = direct_a ? M : std::min(M, sgemm_mc);
  const index_t strips_mc = (mc + sgemm_mr - 1) / sgemm_mr;
  float* const bpack = sgemm_scratch(static_cast<std::size_t>(sgemm_kc * sgemm_nc + sgemm_kc * sgemm_mr * strips_mc));
  float* const apack = bpack + sgemm_kc * sgemm_nc;
  for (index_t k0 = 0; k0 < K; k0 += sgemm_kc) {
    const index_t kc = std::min(sgemm_kc, K - k0);
    const bool acc = beta || k0 > 0;
    for (index_t m0 = 0; m0 < M; m0 += mc) {
      const index_t mb = std::min(mc, M - m0);
      if (!direct_a) sgemm_pack_a(a + m0 * ars + k0 * acs, ars, acs, mb, kc, apack);
      for (index_t j0 = 0; j0 < N; j0 += sgemm_nc) {
        const index_t nc = std::min(sgemm_nc, N - j0);
        const float* bblock = b + k0 * brs + j0 * bcs;
        if (!direct_b) sgemm_pack_b(bblock, brs, bcs, kc, nc, bpack);
        for (index_t i0 = m0; i0 < m0 + mb; i0 += sgemm_mr) {
          const index_t mr = std::min(sgemm_mr, m0 + mb - i0);
          const float* astrip = direct_a ? a + i0 * ars + k0 * acs : apack + (i0 - m0) * kc;
          float* crow = c + i0 * crs + j0;
          for (index_t jp = 0; jp < nc; jp += sgemm_nr) {
            const index_t nr = std::min(sgemm_nr, nc - jp);
            const float* tb = bias && k0 == 0 ? bias + j0 + jp : nullptr;  // added once, with the first block
            if (direct_a && direct_b)
              sgemm_tile<false, false>(kc, astrip, ars, bblock + jp, brs, crow + jp, crs, alpha, acc, tb, mr, nr);
            else if (direct_a)
              sgemm_tile<false, true>(kc, astrip, ars, bpack + jp * kc, 0, crow + jp, crs, alpha, acc, tb, mr, nr);
            else if (direct_b)
              sgemm_tile<true, false>(kc, astrip, 0, bblock + jp, brs, crow + jp, crs, alpha, acc, tb, mr, nr);
            else
              sgemm_tile<true, true>(kc, astrip, 0, bpack + jp * kc, 0, crow + jp, crs, alpha, acc, tb, mr, nr);
          }
        }
      }
    }
  }
}

}  // namespace samor::detail::avx512
#endif  // __AVX512F__
// ---- end samor/core/detail/sgemm_avx512.hpp ----
#endif


namespace samor {

/// Multiply-add count above which a single GEMM is split across threads.
inline constexpr index_t parallel_gemm_grain = index_t{1} << 18;

namespace detail {

// A matrix inside some memory: rows x cols with strides rs, cs (elements).
template <class T>
struct MatrixDesc {
  T* p;
  index_t rows, cols, rs, cs;
  MatrixDesc transposed() const { return {p, cols, rows, cs, rs}; }
  bool unit_cols() const { return cs == 1 || cols == 1; }
  bool unit_rows() const { return rs == 1 || rows == 1; }
};

template <class T>
using EigenRowMajor = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <class T>
using EigenColMajor = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor>;
using EigenStride = Eigen::OuterStride<>;

// Calls f with an Eigen map of m: row-major when its columns are unit-stride,
// column-major when its rows are. Needs one of the two (see pack_if_strided).
template <class T, class F>
void with_eigen_map(const MatrixDesc<const T>& m, F&& f) {
  if (m.unit_cols() && !(m.cols == 1 && m.rows > 1 && m.rs == 1)) {
    f(Eigen::Map<const EigenRowMajor<T>, Eigen::Unaligned, EigenStride>(
        m.p, m.rows, m.cols, EigenStride(std::max(m.rs, m.cols))));
  } else {
    f(Eigen::Map<const EigenColMajor<T>, Eigen::Unaligned, EigenStride>(
        m.p, m.rows, m.cols, EigenStride(std::max(m.cs, m.rows))));
  }
}

// Limits of the small-matrix kernel: B (K x N) fits a 16 KiB stack buffer once packed and
// the product is too small for Eigen's blocking (packing, kernel set-up) to pay off.
inline constexpr index_t small_gemm_max_n = 64, small_gemm_max_k = 64, small_gemm_max_work = index_t{1} << 16;

template <class T>
bool use_small_gemm(index_t m, index_t n, index_t k) {
  return simd::vectorizable_v<T> && n <= small_gemm_max_n && k <= small_gemm_max_k && m * n * k <= small_gemm_max_work;
}

// ROWS rows of C starting at i0: C[i0 + r, :] (+)= alpha * A[i0 + r, :] * Bp (added when
// accumulate, else written), with Bp the packed (K x NP) copy of B, NP a multiple of the
// register width, zero padded.
template <int ROWS, class T>
void gemm_small_rows(const MatrixDesc<T>& c, const MatrixDesc<const T>& a, const T* bp, index_t np, index_t i0,
                     T alpha, bool accumulate) {
  using B = simd::batch<T>;
  constexpr index_t W = static_cast<index_t>(B::size);
  const index_t N = c.cols, K = a.cols;
  const T* ar[ROWS];
  for (int r = 0; r < ROWS; ++r) ar[r] = a.p + (i0 + r) * a.rs;
  for (index_t jb = 0; jb < np; jb += W) {
    B acc[ROWS];
    for (int r = 0; r < ROWS; ++r) acc[r] = B(T(0));
    for (index_t k = 0; k < K; ++k) {
      const B bv = B::load_aligned(bp + k * np + jb);
      for (int r = 0; r < ROWS; ++r) acc[r] = xsimd::fma(B(ar[r][k * a.cs]), bv, acc[r]);
    }
    const index_t w = std::min(W, N - jb);
    for (int r = 0; r < ROWS; ++r) {
      T* cr = c.p + (i0 + r) * c.rs + jb;
      if (w == W) {
        const B v = acc[r] * B(alpha);
        (accumulate ? B::load_unaligned(cr) + v : v).store_unaligned(cr);
      } else {
        alignas(64) T lanes[B::size];
        acc[r].store_aligned(lanes);
        for (index_t j = 0; j < w; ++j) cr[j] = alpha * lanes[j] + (accumulate ? cr[j] : T(0));
      }
    }
  }
}

#if defined(__AVX512F__)
#define SAMOR_UNROLL _Pragma("GCC unroll 16")
// AVX-512 float form: ROWS rows x CB registers of 16 columns of C accumulate in registers
// (8 or more independent FMA chains hide the FMA latency); B is read in place (row stride
// brs, unit columns) and the last register of a row is a masked load / store, so nothing
// is padded.
template <int ROWS, int CB, bool AUnit>
void sgemm_small_rows_avx512(const MatrixDesc<float>& c, const MatrixDesc<const float>& a, const float* b,
                             index_t brs, index_t i0, float alpha, bool accumulate) {
  const index_t N = c.cols, K = a.cols;
  const index_t acs = AUnit ? 1 : a.cs;
  const float* ar[ROWS];
  SAMOR_UNROLL
  for (int r = 0; r < ROWS; ++r) ar[r] = a.p + (i0 + r) * a.rs;
  const index_t wl = N - 16 * (CB - 1);  // columns in the last register, 1..16
  const __mmask16 ml = static_cast<__mmask16>((1u << wl) - 1u);
  __m512 acc[ROWS][CB];
  SAMOR_UNROLL
  for (int r = 0; r < ROWS; ++r) {
    SAMOR_UNROLL
    for (int q = 0; q < CB; ++q) acc[r][q] = _mm512_setzero_ps();
  }
  for (index_t k = 0; k < K; ++k) {
    const float* bk = b + k * brs;
    __m512 bv[CB];
    SAMOR_UNROLL
    for (int q = 0; q + 1 < CB; ++q) bv[q] = _mm512_loadu_ps(bk + 16 * q);
    bv[CB - 1] = _mm512_maskz_loadu_ps(ml, bk + 16 * (CB - 1));
    SAMOR_UNROLL
    for (int r = 0; r < ROWS; ++r) {
      const __m512 av = _mm512_set1_ps(ar[r][k * acs]);
      SAMOR_UNROLL
      for (int q = 0; q < CB; ++q) acc[r][q] = _mm512_fmadd_ps(av, bv[q], acc[r][q]);
    }
  }
  const __m512 va = _mm512_set1_ps(alpha);
  SAMOR_UNROLL
  for (int r = 0; r < ROWS; ++r) {
    float* cr = c.p + (i0 + r) * c.rs;
    float* cl = cr + 16 * (CB - 1);
    if (accumulate) {
      SAMOR_UNROLL
      for (int q = 0; q + 1 < CB; ++q)
        _mm512_storeu_ps(cr + 16 * q, _mm512_fmadd_ps(acc[r][q], va, _mm512_loadu_ps(cr + 16 * q)));
      _mm512_mask_storeu_ps(cl, ml, _mm512_fmadd_ps(acc[r][CB - 1], va, _mm512_maskz_loadu_ps(ml, cl)));
    } else {
      SAMOR_UNROLL
      for (int q = 0; q + 1 < CB; ++q) _mm512_storeu_ps(cr + 16 * q, _mm512_mul_ps(acc[r][q], va));
      _mm512_mask_storeu_ps(cl, ml, _mm512_mul_ps(acc[r][CB - 1], va));
    }
  }
}
template <int CB, bool AUnit>
void sgemm_small_avx512_cb(const MatrixDesc<float>& c, const MatrixDesc<const float>& a, const float* b, index_t brs,
                           float alpha, bool accumulate) {
  constexpr int ROWS = CB == 1 ? 8 : 4;
  const index_t M = c.rows;
  index_t i = 0;
  for (; i + ROWS <= M; i += ROWS) sgemm_small_rows_avx512<ROWS, CB, AUnit>(c, a, b, brs, i, alpha, accumulate);
  for (; i + 2 <= M; i += 2) sgemm_small_rows_avx512<2, CB, AUnit>(c, a, b, brs, i, alpha, accumulate);
  for (; i < M; ++i) sgemm_small_rows_avx512<1, CB, AUnit>(c, a, b, brs, i, alpha, accumulate);
}
template <bool AUnit>
void sgemm_small_avx512(const MatrixDesc<float>& c, const MatrixDesc<const float>& a, const float* b, index_t brs,
                        float alpha, bool accumulate) {
  switch ((c.cols + 15) / 16) {
    case 1: sgemm_small_avx512_cb<1, AUnit>(c, a, b, brs, alpha, accumulate); break;
    case 2: sgemm_small_avx512_cb<2, AUnit>(c, a, b, brs, alpha, accumulate); break;
    case 3: sgemm_small_avx512_cb<3, AUnit>(c, a, b, brs, alpha, accumulate); break;
    default: sgemm_small_avx512_cb<4, AUnit>(c, a, b, brs, alpha, accumulate); break;
  }
}
#undef SAMOR_UNROLL
#endif

// C (unit column stride) = alpha * A * B, or += when accumulate, for small products (see
// use_small_gemm), any strides of A and B: B is packed once, then four rows of C at a time
// stay in registers.
template <class T>
void gemm_small(const MatrixDesc<T>& c, const MatrixDesc<const T>& a, const MatrixDesc<const T>& b, T alpha,
                bool accumulate) {
  constexpr index_t W = simd::width<T>;
  const index_t M = c.rows, N = c.cols, K = a.cols;
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    alignas(64) float packed[small_gemm_max_k * small_gemm_max_n];
    const float* bb = b.p;
    index_t brs = b.rs;
    if (!(b.cs == 1 || N == 1)) {  // a transposed view: pack B into (K x N) row-major
      for (index_t k = 0; k < K; ++k)
        for (index_t j = 0; j < N; ++j) packed[k * N + j] = b.p[k * b.rs + j * b.cs];
      bb = packed;
      brs = N;
    }
    if (a.cs == 1 || K == 1)
      sgemm_small_avx512<true>(c, a, bb, brs, alpha, accumulate);
    else
      sgemm_small_avx512<false>(c, a, bb, brs, alpha, accumulate);
    return;
  }
#endif
  const index_t np = (N + W - 1) / W * W;
  alignas(64) T bp[small_gemm_max_k * ((small_gemm_max_n + W - 1) / W * W)];
  for (index_t k = 0; k < K; ++k) {
    T* dst = bp + k * np;
    const T* src = b.p + k * b.rs;
    if (b.cs == 1) {
      for (index_t j = 0; j < N; ++j) dst[j] = src[j];
    } else {
      for (index_t j = 0; j < N; ++j) dst[j] = src[j * b.cs];
    }
    for (index_t j = N; j < np; ++j) dst[j] = T(0);
  }
  index_t i = 0;
  for (; i + 4 <= M; i += 4) gemm_small_rows<4>(c, a, bp, np, i, alpha, accumulate);
  switch (M - i) {
    case 3: gemm_small_rows<3>(c, a, bp, np, i, alpha, accumulate); break;
    case 2: gemm_small_rows<2>(c, a, bp, np, i, alpha, accumulate); break;
    case 1: gemm_small_rows<1>(c, a, bp, np, i, alpha, accumulate); break;
    default: break;
  }
}

// C[i, :] += bias for every row i of C.
template <class T>
void add_column_bias(const MatrixDesc<T>& c, const T* bias) {
  for (index_t i = 0; i < c.rows; ++i) {
    T* cr = c.p + i * c.rs;
    if (c.cs == 1) {
      for (index_t j = 0; j < c.cols; ++j) cr[j] += bias[j];  // vectorized
    } else {
      for (index_t j = 0; j < c.cols; ++j) cr[j * c.cs] += bias[j];
    }
  }
}

// One matrix triple: C = alpha A B (+ C when accumulate) (+ col_bias (N) on every row, when
// given), through the small-matrix kernel, samor's AVX-512 kernel or Eigen.
template <class T>
void gemm_serial(const MatrixDesc<T>& c, const MatrixDesc<const T>& a, const MatrixDesc<const T>& b, T alpha,
                 bool accumulate, const T* col_bias = nullptr) {
  if constexpr (simd::vectorizable_v<T>) {
    if (use_small_gemm<T>(c.rows, c.cols, a.cols) && (c.cs == 1 || c.cols == 1)) {
      gemm_small(c, a, b, alpha, accumulate);
      if (col_bias) add_column_bias(c, col_bias);
      return;
    }
  }
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    // Eigen does better only where B must be transposed while packing and there are too
    // few rows of C to repay it.
    if ((c.cs == 1 || c.cols == 1) && !(b.cs != 1 && b.cols > 1 && c.rows < 32)) {
      avx512::sgemm(c.rows, c.cols, a.cols, alpha, a.p, a.rs, a.cs, b.p, b.rs, b.cs, accumulate, c.p, c.rs,
                    col_bias);
      return;
    }
  }
#endif
  Eigen::Map<EigenRowMajor<T>, Eigen::Unaligned, EigenStride> cm(c.p, c.rows, c.cols,
                                                                   EigenStride(std::max(c.rs, c.cols)));
  with_eigen_map(a, [&](const auto& am) {
    with_eigen_map(b, [&](const auto& bm) {
      if (accumulate)
        cm.noalias() += alpha * (am * bm);
      else
        cm.noalias() = alpha * (am * bm);
    });
  });
  if (col_bias) add_column_bias(c, col_bias);
}

// Splits one GEMM by rows (or, when there are few, by columns) of C across threads.
template <class T>
void gemm_parallel(const MatrixDesc<T>& c, const MatrixDesc<const T>& a, const MatrixDesc<const T>& b, T alpha,
                   bool accumulate, const T* col_bias = nullptr) {
  const index_t work = c.rows * c.cols * a.cols;
  const index_t threads = num_threads();
  if (threads == 1 || work < parallel_gemm_grain) {
    gemm_serial(c, a, b, alpha, accumulate, col_bias);
    return;
  }
  const index_t K = a.cols;
  if (K >= 8 * std::max(c.rows, c.cols) && c.rows * c.cols <= (index_t{1} << 20)) {
    // A long inner extent and a small C (weight gradients, x^T g over many rows): split K,
    // so that each thread packs only its share of the operands; thread 0 writes C, the others
    // their own partial products, summed into C afterwards in a fixed order.
    const index_t parts = threads;
    // The partial products' buffers, kept by the calling thread across calls (a training
    // step makes dozens of these products; each allocation was a page-faulting mmap).
    // (Workers reach it through this reference: by name they would see their own instance.)
    thread_local std::vector<AlignedBuffer<T>> caller_partials;
    std::vector<AlignedBuffer<T>>& partial = caller_partials;
    if (partial.size() < static_cast<std::size_t>(parts - 1)) partial.resize(static_cast<std::size_t>(parts - 1));
    for (index_t p = 1; p < parts; ++p) {
      auto& buf = partial[static_cast<std::size_t>(p - 1)];
      if (buf.size() < c.rows * c.cols) buf = AlignedBuffer<T>(c.rows * c.cols, uninitialized);
    }
    parallel_for(parts, 1, [&](index_t p0, index_t p1) {
      for (index_t p = p0; p < p1; ++p) {
        const index_t k0 = K * p / parts, k1 = K * (p + 1) / parts;
        const MatrixDesc<const T> ap{a.p + k0 * a.cs, a.rows, k1 - k0, a.rs, a.cs};
        const MatrixDesc<const T> bp{b.p + k0 * b.rs, k1 - k0, b.cols, b.rs, b.cs};
        if (p == 0) {
          gemm_serial(c, ap, bp, alpha, accumulate, col_bias);
        } else {
          gemm_serial<T>({partial[static_cast<std::size_t>(p - 1)].data(), c.rows, c.cols, c.cols, 1}, ap, bp,
                         alpha, false);
        }
      }
    });
    for (index_t p = 1; p < parts; ++p) {
      const T* buf = partial[static_cast<std::size_t>(p - 1)].data();
      for (index_t i = 0; i < c.rows; ++i) {
        T* cr = c.p + i * c.rs;
        const T* pr = buf + i * c.cols;
        if (c.cs == 1) {
          for (index_t j = 0; j < c.cols; ++j) cr[j] += pr[j];  // vectorized
        } else {
          for (index_t j = 0; j < c.cols; ++j) cr[j * c.cs] += pr[j];
        }
      }
    }
    return;
  }
  if (c.rows >= 16 * threads || c.rows >= c.cols) {
    parallel_for(c.rows, 8, [&](index_t r0, index_t r1) {
      gemm_serial<T>({c.p + r0 * c.rs, r1 - r0, c.cols, c.rs, c.cs},
                     {a.p + r0 * a.rs, r1 - r0, a.cols, a.rs, a.cs}, b, alpha, accumulate, col_bias);
    });
  } else {
    parallel_for(c.cols, 16, [&](index_t c0, index_t c1) {
      gemm_serial<T>({c.p + c0 * c.cs, c.rows, c1 - c0, c.rs, c.cs}, a,
                     {b.p + c0 * b.cs, b.rows, c1 - c0, b.rs, b.cs}, alpha, accumulate,
                     col_bias ? col_bias + c0 : nullptr);
    });
  }
}

template <class X>
using matmul_operand_t = std::conditional_t<strided_tensor<X>, stored_t<X>,
                                            Tensor<value_type_t<X>, shape_type_t<X>>>;

template <class SA, class SB>
struct matmul_shape {
  static constexpr std::size_t RA = SA::rank, RB = SB::rank;
  static_assert(RA >= 2 && RB >= 2, "samor::matmul: both operands need rank >= 2 (use unsqueeze for vectors)");
  static constexpr index_t KA = SA::static_extents[RA - 1], KB = SB::static_extents[RB - 2];
  static_assert(KA == dynamic || KB == dynamic || KA == KB,
                "samor::matmul: the inner extents differ ((..., M, K) x (..., K, N))");
  static constexpr std::size_t BA = RA - 2, BB = RB - 2;
  static constexpr std::size_t R = (BA > BB ? BA : BB) + 2;
  static constexpr extents_t<R> compute() {
    extents_t<R> e{};
    for (std::size_t i = 0; i + 2 < R; ++i) {
      const std::size_t pa = (R - 2) - BA, pb = (R - 2) - BB;
      const index_t x = i < pa ? 1 : SA::static_extents[i - pa];
      const index_t y = i < pb ? 1 : SB::static_extents[i - pb];
      const index_t z = broadcast_extent(x, y);
      e[i] = z == -2 ? dynamic : z;
    }
    e[R - 2] = SA::static_extents[RA - 2];
    e[R - 1] = SB::static_extents[RB - 1];
    return e;
  }
  static constexpr extents_t<R> value = compute();
  using type = shape_from_array<value>;
};

}  // namespace detail

/// The product of two (batched) matrices; a computation evaluated into its
/// destination by assignment (`c = matmul(a, b)`, `c += matmul(a, b)`, `c -= ...`).
template <class A, class B>
class MatmulExpr : public ComputationTag {
  using AD = std::remove_cvref_t<A>;
  using BD = std::remove_cvref_t<B>;
  static_assert(std::is_same_v<value_type_t<AD>, value_type_t<BD>>,
                "samor::matmul: the operands have different element types");
  static_assert(std::is_same_v<value_type_t<AD>, float> || std::is_same_v<value_type_t<AD>, double>,
                "samor::matmul: float and double only");

 public:
  using value_type = value_type_t<AD>;
  using shape_type = typename detail::matmul_shape<shape_type_t<AD>, shape_type_t<BD>>::type;
  static constexpr std::size_t rank = shape_type::rank;

  MatmulExpr(A a, B b) : a_(std::forward<A>(a)), b_(std::forward<B>(b)) {
    constexpr std::size_t RA = AD::rank, RB = BD::rank;
    const auto ea = a_.extents();
    const auto eb = b_.extents();
    if (ea[RA - 1] != eb[RB - 2])
      throw shape_error("samor::matmul: inner extents differ: " + shape_string(ea) + " x " + shape_string(eb));
    extents_t<RA - 2> ba{};
    extents_t<RB - 2> bb{};
    for (std::size_t i = 0; i + 2 < RA; ++i) ba[i] = ea[i];
    for (std::size_t i = 0; i + 2 < RB; ++i) bb[i] = eb[i];
    const auto batch = broadcast_extents(ba, bb, "samor::matmul (batch axes)");
    for (std::size_t i = 0; i + 2 < rank; ++i) ext_[i] = batch[i];
    ext_[rank - 2] = ea[RA - 2];
    ext_[rank - 1] = eb[RB - 1];
  }

  extents_t<rank> extents() const { return ext_; }
  auto eval() const { return Tensor<value_type, shape_type>(*this); }

  /// dst = op(dst, a b) for op in {assign, add, subtract}.
  template <class Op>
  void apply_to(value_type* dst, const extents_t<rank>& ext, const extents_t<rank>& st, Op) const {
    using T = value_type;
    static_assert(std::is_same_v<Op, ops::AssignOp> || std::is_same_v<Op, ops::Add> ||
                      std::is_same_v<Op, ops::Sub>,
                  "samor::matmul: only =, += and -= take a matmul");
    if (ext != ext_)
      throw shape_error("samor::matmul: the product has shape " + shape_string(ext_) +
                        " but the destination has shape " + shape_string(ext));
    if (product(ext) == 0) return;
    for (std::size_t i = 0; i < rank; ++i)
      if (st[i] == 0 && ext[i] > 1)
        throw shape_error("samor::matmul: cannot write into a broadcast view");
    const index_t K = a_.extents()[AD::rank - 1];
    const bool overlap = overlaps(dst, ext, st, a_) || overlaps(dst, ext, st, b_);
    const bool dst_ok = st[rank - 1] == 1 || st[rank - 2] == 1 || ext[rank - 1] == 1 || ext[rank - 2] == 1;
    if (overlap || !dst_ok) {  // compute into a fresh buffer, then combine
      Tensor<T, dynamic_shape<rank>> tmp(ext_, uninitialized);
      compute(tmp.data(), tmp.extents(), tmp.strides(), T(1), K, false);
      assign_strided(dst, ext, st, tmp, Op{});
      return;
    }
    // `=` overwrites (every element of dst is written by the GEMM); += and -= accumulate.
    compute(dst, ext, st, std::is_same_v<Op, ops::Sub> ? T(-1) : T(1), K, !std::is_same_v<Op, ops::AssignOp>);
  }

 private:
  template <class X>
  static bool overlaps(const value_type* dst, const extents_t<rank>& ext, const extents_t<rank>& st, const X& x) {
    const auto d = detail::byte_range<rank>(dst, ext, st, sizeof(value_type));
    const auto s = detail::byte_range<std::remove_cvref_t<X>::rank>(x.data(), x.extents(), x.strides(),
                                                                    sizeof(value_type));
    return !(s.lo >= d.hi || d.lo >= s.hi);
  }

  // Broadcast strides over the batch axes of the result for an operand of rank RX.
  template <std::size_t RX>
  extents_t<rank> batch_strides(const extents_t<RX>& e, const extents_t<RX>& s) const {
    extents_t<rank> r{};
    for (std::size_t i = 0; i + 2 < rank; ++i) {
      const std::size_t off = rank - RX;
      r[i] = (i < off || e[i - off] == 1) ? 0 : s[i - off];
    }
    return r;
  }

  // An operand as pointer and strides; one whose matrices have no unit stride (a rare
  // strided view) is first copied into `pack`.
  template <class X>
  static const value_type* resolve(const X& x, Tensor<value_type, dynamic_shape<std::remove_cvref_t<X>::rank>>& pack,
                                   extents_t<std::remove_cvref_t<X>::rank>& strides) {
    constexpr std::size_t RX = std::remove_cvref_t<X>::rank;
    const auto e = x.extents();
    strides = x.strides();
    const bool unit = strides[RX - 1] == 1 || strides[RX - 2] == 1 || e[RX - 1] == 1 || e[RX - 2] == 1;
    if (unit) return x.data();
    pack = Tensor<value_type, dynamic_shape<RX>>(x);
    strides = pack.strides();
    return pack.data();
  }

  // dst = alpha a b (+ dst when `accumulate`).
  void compute(value_type* dst, const extents_t<rank>& ext, const extents_t<rank>& st, value_type alpha,
               index_t K, bool accumulate) const {
    using T = value_type;
    constexpr std::size_t RA = AD::rank, RB = BD::rank;
    Tensor<T, dynamic_shape<RA>> pack_a;
    Tensor<T, dynamic_shape<RB>> pack_b;
    extents_t<RA> sa{};
    extents_t<RB> sb{};
    const T* pa = resolve(a_, pack_a, sa);
    const T* pb = resolve(b_, pack_b, sb);
    const extents_t<rank> ba = batch_strides(a_.extents(), sa), bb = batch_strides(b_.extents(), sb);
    const index_t M = ext[rank - 2], N = ext[rank - 1];
    const detail::MatrixDesc<const T> am{pa, M, K, sa[RA - 2], sa[RA - 1]};
    const detail::MatrixDesc<const T> bm{pb, K, N, sb[RB - 2], sb[RB - 1]};
    const detail::MatrixDesc<T> cm{dst, M, N, st[rank - 2], st[rank - 1]};
    index_t batches = 1;
    for (std::size_t i = 0; i + 2 < rank; ++i) batches *= ext[i];

    // A destination with unit row stride: compute C^T = B^T A^T, whose columns are unit-stride.
    const bool transpose_all = !cm.unit_cols();
    auto run_one = [&](const detail::MatrixDesc<T>& c, const detail::MatrixDesc<const T>& a,
                       const detail::MatrixDesc<const T>& b, bool parallel) {
      const auto cc = transpose_all ? c.transposed() : c;
      const auto aa = transpose_all ? b.transposed() : a;
      const auto bb2 = transpose_all ? a.transposed() : b;
      if (parallel)
        detail::gemm_parallel(cc, aa, bb2, alpha, accumulate);
      else
        detail::gemm_serial(cc, aa, bb2, alpha, accumulate);
    };

    // Fold the batch into M when b is shared by every batch and a and dst stack their
    // matrices along rows: one GEMM of (batches * M) x K times K x N.
    bool b_shared = true;
    for (std::size_t i = 0; i + 2 < rank; ++i) b_shared = b_shared && (bb[i] == 0 || ext[i] == 1);
    if (batches > 1 && b_shared && !transpose_all && am.cs == 1 && cm.cs == 1) {
      bool fold = true;
      index_t expect_a = am.rs * M, expect_c = cm.rs * M;
      for (std::size_t i = rank - 2; i-- > 0;) {
        if (ext[i] == 1) continue;
        fold = fold && ba[i] == expect_a && st[i] == expect_c;
        expect_a *= ext[i];
        expect_c *= ext[i];
      }
      if (fold) {
        run_one({dst, M * batches, N, cm.rs, 1}, {pa, M * batches, K, am.rs, 1}, bm, true);
        return;
      }
    }

    auto matrix_at = [&](index_t batch, auto* base, const extents_t<rank>& bst) {
      index_t off = 0, rem = batch;
      for (std::size_t i = rank - 2; i-- > 0;) {
        off += (rem % ext[i]) * bst[i];
        rem /= ext[i];
      }
      return base + off;
    };
    auto run_batch = [&](index_t i, bool parallel) {
      detail::MatrixDesc<const T> a = am, b = bm;
      detail::MatrixDesc<T> c = cm;
      a.p = matrix_at(i, pa, ba);
      b.p = matrix_at(i, pb, bb);
      c.p = matrix_at(i, dst, st);
      run_one(c, a, b, parallel);
    };
    const bool split_batches = batches >= num_threads() && M * N * K * batches >= parallel_gemm_grain;
    if (split_batches) {
      parallel_for(batches, 1, [&](index_t b0, index_t b1) {
        for (index_t i = b0; i < b1; ++i) run_batch(i, false);
      });
    } else {
      for (index_t i = 0; i < batches; ++i) run_batch(i, true);
    }
  }

  A a_;
  B b_;
  extents_t<rank> ext_{};
};

/// (..., M, K) x (..., K, N) -> (..., M, N). Operands are tensors, views (for example
/// transpose(w)) or expressions, which are evaluated once first.
template <class A, class B>
  requires(expression<A> && expression<B>)
auto matmul(A&& a, B&& b) {
  using SA = detail::matmul_operand_t<A>;
  using SB = detail::matmul_operand_t<B>;
  return MatmulExpr<SA, SB>(std::forward<A>(a), std::forward<B>(b));
}

}  // namespace samor
// ---- end samor/core/matmul.hpp ----
// ---- begin samor/core/indexing.hpp ----
// Index-based ops (index_select, gather, scatter_add) and joining (concat, stack).
// Indices are checked: an index outside [0, extent) throws shape_error naming it.

#include <string>
#include <vector>


namespace samor {

namespace detail {

inline void check_index(index_t i, index_t extent, const char* what) {
  if (i < 0 || i >= extent)
    throw shape_error(std::string(what) + ": index " + std::to_string(i) + " is out of range [0, " +
                      std::to_string(extent) + ")");
}

}  // namespace detail

/// Picks entries along axis: out has extent indices.size() there, out[..., k, ...] =
/// x[..., indices[k], ...]. `indices` is any rank-1 index_t expression.
template <expression E, expression I>
auto index_select(const E& x, index_t axis, const I& indices) {
  static_assert(rank_v<I> == 1, "samor::index_select: indices must have rank 1");
  static_assert(std::is_same_v<value_type_t<I>, index_t>, "samor::index_select: indices must be index_t");
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, "samor::index_select");
  const detail::ContiguousInput<E> in(x);
  const detail::ContiguousInput<I> idx(indices);
  const detail::AxisSplit s = detail::split_at(in.extents(), a);
  const index_t m = idx.extents()[0];
  for (index_t k = 0; k < m; ++k) detail::check_index(idx.data()[k], s.n, "samor::index_select");
  auto ext = in.extents();
  ext[a] = m;
  Tensor<T, dynamic_shape<R>> out(ext);
  for (index_t o = 0; o < s.outer; ++o)
    for (index_t k = 0; k < m; ++k)
      std::copy_n(in.data() + (o * s.n + idx.data()[k]) * s.inner, s.inner, out.data() + (o * m + k) * s.inner);
  return out;
}

/// PyTorch's gather: out has the extents of index, and along axis
/// out[i..., j, k...] = x[i..., index[i..., j, k...], k...]. index has x's rank and
/// may be smaller than x on the other axes.
template <expression E, expression I>
auto gather(const E& x, index_t axis, const I& index) {
  static_assert(rank_v<I> == rank_v<E>, "samor::gather: index must have the rank of x");
  static_assert(std::is_same_v<value_type_t<I>, index_t>, "samor::gather: index must be index_t");
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, "samor::gather");
  const detail::ContiguousInput<E> in(x);
  const detail::ContiguousInput<I> idx(index);
  const auto ex = in.extents();
  const auto ei = idx.extents();
  for (std::size_t d = 0; d < R; ++d)
    if (d != a && ei[d] > ex[d])
      throw shape_error("samor::gather: index shape " + shape_string(ei) + " exceeds " + shape_string(ex) +
                        " on axis " + std::to_string(d));
  Tensor<T, dynamic_shape<R>> out(ei);
  const auto sx = contiguous_strides(ex);
  extents_t<R> pos{};
  const index_t n = product(ei);
  for (index_t lin = 0; lin < n; ++lin) {
    const index_t j = idx.data()[lin];
    detail::check_index(j, ex[a], "samor::gather");
    index_t off = 0;
    for (std::size_t d = 0; d < R; ++d) off += (d == a ? j : pos[d]) * sx[d];
    out.data()[lin] = in.data()[off];
    for (std::size_t d = R; d-- > 0;) {
      if (++pos[d] < ei[d]) break;
      pos[d] = 0;
    }
  }
  return out;
}

/// PyTorch's scatter_add_, in place: along axis,
/// dst[i..., index[i..., j, k...], k...] += src[i..., j, k...]. index and src have the
/// same extents, of dst's rank.
template <class T, class S, expression I, expression E>
void scatter_add(Tensor<T, S>& dst, index_t axis, const I& index, const E& src) {
  constexpr std::size_t R = S::rank;
  static_assert(rank_v<I> == R && rank_v<E> == R, "samor::scatter_add: index and src must have dst's rank");
  static_assert(std::is_same_v<value_type_t<I>, index_t>, "samor::scatter_add: index must be index_t");
  static_assert(std::is_same_v<value_type_t<E>, T>, "samor::scatter_add: src must have dst's element type");
  const std::size_t a = normalize_axis(axis, R, "samor::scatter_add");
  const detail::ContiguousInput<I> idx(index);
  const detail::ContiguousInput<E> in(src);
  const auto ed = dst.extents();
  const auto ei = idx.extents();
  if (in.extents() != ei)
    throw shape_error("samor::scatter_add: index shape " + shape_string(ei) + " and src shape " +
                      shape_string(in.extents()) + " differ");
  for (std::size_t d = 0; d < R; ++d)
    if (d != a && ei[d] > ed[d])
      throw shape_error("samor::scatter_add: index shape " + shape_string(ei) + " exceeds " +
                        shape_string(ed) + " on axis " + std::to_string(d));
  const index_t n = product(ei);
  for (index_t lin = 0; lin < n; ++lin) detail::check_index(idx.data()[lin], ed[a], "samor::scatter_add");
  const auto sd = dst.strides();
  extents_t<R> pos{};
  for (index_t lin = 0; lin < n; ++lin) {
    index_t off = 0;
    for (std::size_t d = 0; d < R; ++d) off += (d == a ? idx.data()[lin] : pos[d]) * sd[d];
    dst.data()[off] += in.data()[lin];
    for (std::size_t d = R; d-- > 0;) {
      if (++pos[d] < ei[d]) break;
      pos[d] = 0;
    }
  }
}

/// Joins tensors of equal rank along axis; the other extents must agree.
template <class X>
auto concat(const std::vector<X>& parts, index_t axis) {
  static_assert(expression<X>, "samor::concat: parts must be tensor expressions");
  using T = value_type_t<X>;
  constexpr std::size_t R = rank_v<X>;
  if (parts.empty()) throw shape_error("samor::concat: no tensors given");
  const std::size_t a = normalize_axis(axis, R, "samor::concat");
  auto ext = parts[0].extents();
  index_t total = 0;
  for (const auto& p : parts) {
    const auto e = p.extents();
    for (std::size_t d = 0; d < R; ++d)
      if (d != a && e[d] != ext[d])
        throw shape_error("samor::concat: shapes " + shape_string(ext) + " and " + shape_string(e) +
                          " differ off the joining axis " + std::to_string(a));
    total += e[a];
  }
  ext[a] = total;
  Tensor<T, dynamic_shape<R>> out(ext);
  index_t at = 0;
  for (const auto& p : parts) {
    const index_t n = p.extents()[a];
    slice(out, static_cast<index_t>(a), at, at + n) = p;
    at += n;
  }
  return out;
}

/// Stacks tensors of equal extents along a new axis at position axis (0..rank).
template <class X>
auto stack(const std::vector<X>& parts, index_t axis) {
  static_assert(expression<X>, "samor::stack: parts must be tensor expressions");
  using T = value_type_t<X>;
  constexpr std::size_t R = rank_v<X>;
  if (parts.empty()) throw shape_error("samor::stack: no tensors given");
  const std::size_t a = normalize_axis(axis, R + 1, "samor::stack");
  const auto e0 = parts[0].extents();
  extents_t<R + 1> ext{};
  for (std::size_t i = 0, k = 0; i <= R; ++i) ext[i] = i == a ? static_cast<index_t>(parts.size()) : e0[k++];
  Tensor<T, dynamic_shape<R + 1>> out(ext);
  for (std::size_t p = 0; p < parts.size(); ++p) {
    if (parts[p].extents() != e0)
      throw shape_error("samor::stack: shapes " + shape_string(e0) + " and " + shape_string(parts[p].extents()) +
                        " differ");
    select(out, static_cast<index_t>(a), static_cast<index_t>(p)) = parts[p];
  }
  return out;
}

}  // namespace samor
// ---- end samor/core/indexing.hpp ----
// ---- begin samor/core/random.hpp ----
// Rng: an explicit, seeded random generator (xoshiro256**, seeded through
// splitmix64) whose state can be saved and restored, and the fills that use it.
// Fills run serially in element order, so they are identical for any thread count.

#include <array>
#include <cmath>
#include <cstdint>
#include <limits>


namespace samor {

/// Seeded pseudo-random generator (xoshiro256** by Blackman and Vigna).
class Rng {
 public:
  using state_type = std::array<std::uint64_t, 4>;

  explicit Rng(std::uint64_t seed = 0) { reseed(seed); }

  void reseed(std::uint64_t seed) {
    std::uint64_t x = seed;
    for (auto& w : s_) {  // splitmix64
      x += 0x9e3779b97f4a7c15ULL;
      std::uint64_t z = x;
      z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
      z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
      w = z ^ (z >> 31);
    }
  }

  /// Next 64 random bits.
  std::uint64_t next() noexcept {
    const std::uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const std::uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }

  /// Uniform in [0, 1) with 53 random bits.
  double uniform() noexcept { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
  /// Uniform in [lo, hi).
  double uniform(double lo, double hi) noexcept { return lo + (hi - lo) * uniform(); }
  /// Uniform integer in [0, n), n >= 1 (Lemire's multiply-shift; bias below 2^-64 n).
  std::uint64_t below(std::uint64_t n) noexcept {
    return static_cast<std::uint64_t>((static_cast<unsigned __int128>(next()) * n) >> 64);
  }
  /// Standard normal sample (Box-Muller; one of the pair).
  double normal() noexcept {
    const auto [a, b] = normal_pair();
    (void)b;
    return a;
  }
  /// Two independent standard normal samples.
  std::array<double, 2> normal_pair() noexcept {
    const double u1 = 1.0 - uniform();  // (0, 1]
    const double u2 = uniform();
    const double r = std::sqrt(-2.0 * std::log(u1));
    const double t = 6.283185307179586476925 * u2;
    return {r * std::cos(t), r * std::sin(t)};
  }

  const state_type& state() const noexcept { return s_; }
  void set_state(const state_type& s) { s_ = s; }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) noexcept { return (x << k) | (x >> (64 - k)); }
  state_type s_{};
};

/// Fills x (a tensor or view) with normal samples of the given mean and std, in element order.
template <strided_tensor X>
void fill_normal(X&& x, Rng& rng, double mean = 0.0, double stddev = 1.0) {
  using T = value_type_t<X>;
  static_assert(std::is_floating_point_v<T>, "samor::fill_normal: needs floating point");
  constexpr std::size_t R = rank_v<X>;
  const auto e = x.extents();
  const index_t n = product(e);
  if (n == 0) return;
  extents_t<R> pos{};
  const auto st = x.strides();
  std::array<double, 2> pair{};
  for (index_t i = 0; i < n; ++i) {
    if (i % 2 == 0) pair = rng.normal_pair();
    index_t off = 0;
    for (std::size_t d = 0; d < R; ++d) off += pos[d] * st[d];
    x.data()[off] = static_cast<T>(mean + stddev * pair[static_cast<std::size_t>(i % 2)]);
    for (std::size_t d = R; d-- > 0;) {
      if (++pos[d] < e[d]) break;
      pos[d] = 0;
    }
  }
}

/// Fills x with uniform samples in [lo, hi), in element order.
template <strided_tensor X>
void fill_uniform(X&& x, Rng& rng, double lo = 0.0, double hi = 1.0) {
  using T = value_type_t<X>;
  constexpr std::size_t R = rank_v<X>;
  const auto e = x.extents();
  const index_t n = product(e);
  if (n == 0) return;
  extents_t<R> pos{};
  const auto st = x.strides();
  for (index_t i = 0; i < n; ++i) {
    index_t off = 0;
    for (std::size_t d = 0; d < R; ++d) off += pos[d] * st[d];
    x.data()[off] = static_cast<T>(rng.uniform(lo, hi));
    for (std::size_t d = R; d-- > 0;) {
      if (++pos[d] < e[d]) break;
      pos[d] = 0;
    }
  }
}

}  // namespace samor
// ---- end samor/core/random.hpp ----
// ---- begin samor/core/factory.hpp ----
// Tensor factories: zeros, ones, full, arange, and fill for views.

#include <cmath>
#include <string>


namespace samor {

/// A dynamic-shape tensor of zeros.
template <class T = float, std::size_t R>
Tensor<T, dynamic_shape<R>> zeros(const index_t (&ext)[R]) {
  extents_t<R> e{};
  std::copy(ext, ext + R, e.begin());
  return Tensor<T, dynamic_shape<R>>(e);
}
/// A dynamic-shape tensor filled with v.
template <class T = float, std::size_t R>
Tensor<T, dynamic_shape<R>> full(const index_t (&ext)[R], T v) {
  extents_t<R> e{};
  std::copy(ext, ext + R, e.begin());
  return Tensor<T, dynamic_shape<R>>(e, v);
}
/// A dynamic-shape tensor of ones.
template <class T = float, std::size_t R>
Tensor<T, dynamic_shape<R>> ones(const index_t (&ext)[R]) {
  return full<T>(ext, T(1));
}

/// start, start + step, ... < stop (step != 0), as in NumPy.
template <class T = index_t>
Tensor<T, dynamic_shape<1>> arange(T start, T stop, T step = T(1)) {
  if (step == T(0)) throw shape_error("samor::arange: step must not be zero");
  const double n = std::ceil((static_cast<double>(stop) - static_cast<double>(start)) / static_cast<double>(step));
  const index_t count = n > 0 ? static_cast<index_t>(n) : 0;
  Tensor<T, dynamic_shape<1>> out(extents_t<1>{count});
  for (index_t i = 0; i < count; ++i) out.data()[i] = static_cast<T>(start + static_cast<T>(i) * step);
  return out;
}
/// 0, 1, ..., n - 1.
template <class T = index_t>
Tensor<T, dynamic_shape<1>> arange(T n) {
  return arange<T>(T(0), n, T(1));
}

/// Sets every element of a tensor or view to v.
template <strided_tensor X>
void fill(X&& x, value_type_t<X> v) {
  x.fill(v);
}

}  // namespace samor
// ---- end samor/core/factory.hpp ----
// ---- end samor/core.hpp ----
// ---- begin samor/autograd.hpp ----
// Reverse-mode automatic differentiation: the tape, Var, and the differentiable ops.

// ---- begin samor/autograd/tape.hpp ----
// Reverse-mode automatic differentiation over tensor-level operations.
//
// A Tape<T> records nodes in creation order; each node owns (or borrows) a value
// buffer and, once needed, a gradient buffer, plus the backward rule that pushes its
// gradient into its inputs. backward() is a reverse loop over the nodes: no
// recursion, no per-scalar variables. Var<T, R> is a cheap handle (tape, node id)
// with a rank known at compile time; its extents are dynamic.
//
// Buffers are recycled through a pool when the tape is cleared, so a training loop that
// clears its tape every step stops allocating after step one. A buffer serves any request
// up to its size (and at least half of it), so batches whose shapes vary (padded joint
// counts) reuse the same memory; whatever a step did not reuse is freed at the next
// clear, so the pool never holds more than about one step's buffers.

#include <cstring>
#include <deque>
#include <functional>
#include <map>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>


namespace samor {

template <class T>
class Tape;
template <class T, std::size_t R>
class Var;

namespace detail {
inline thread_local int no_grad_depth = 0;
}

/// While alive, operations on this thread record no backward rules (inference).
class NoGrad {
 public:
  NoGrad() { ++detail::no_grad_depth; }
  ~NoGrad() { --detail::no_grad_depth; }
  NoGrad(const NoGrad&) = delete;
  NoGrad& operator=(const NoGrad&) = delete;
};

/// True unless a NoGrad scope is active on this thread.
inline bool grad_enabled() noexcept { return detail::no_grad_depth == 0; }

/// A parameter: a value and the gradient that backward accumulates into.
template <class T, std::size_t R>
struct Parameter {
  Tensor<T, dynamic_shape<R>> value;  // any extents
  Tensor<T, dynamic_shape<R>> grad;   // same extents as value

  Parameter() = default;
  explicit Parameter(const extents_t<R>& ext) : value(ext), grad(ext) {}
  void zero_grad() { grad.fill(T(0)); }
};

/// The record of a computation, for one element type T.
template <class T>
class Tape {
 public:
  static constexpr std::size_t max_rank = 8;

  Tape() = default;
  Tape(const Tape&) = delete;
  Tape& operator=(const Tape&) = delete;

  /// Number of recorded nodes.
  std::size_t size() const noexcept { return nodes_.size(); }

  /// Forgets every node; buffers go back to the pool for the next step (and the pooled
  /// buffers this step did not reuse are freed). Clearing an empty tape keeps the pool, so
  /// a loop that clears both before and after each step still reuses last step's memory.
  void clear() {
    if (nodes_.empty()) return;
    pool_.clear();
    for (auto& n : nodes_) {
      recycle(std::move(n.value_buf));
      recycle(std::move(n.grad_buf));
    }
    nodes_.clear();
  }

  /// A node whose value is a copy of x; no gradient flows into it.
  template <expression E>
  Var<T, rank_v<E>> constant(const E& x) {
    constexpr std::size_t R = rank_v<E>;
    auto v = make<R>(x.extents(), false);
    v.value() = x;
    return v;
  }

  /// A node that borrows x's memory (no copy); x must outlive the tape's use of it.
  template <class S>
  Var<T, S::rank> input(const Tensor<T, S>& x) {
    return borrow<S::rank>(const_cast<T*>(x.data()), x.extents(), nullptr, false);
  }

  /// A leaf for a parameter: borrows its value, accumulates into its grad.
  template <std::size_t R>
  Var<T, R> parameter(Parameter<T, R>& p) {
    if (p.grad.extents() != p.value.extents()) p.grad = Tensor<T, dynamic_shape<R>>(p.value.extents());
    return borrow<R>(p.value.data(), p.value.extents(), p.grad.data(), true);
  }

  /// A leaf that borrows a tensor and accumulates its gradient into `grad` (same extents).
  template <std::size_t R>
  Var<T, R> leaf(Tensor<T, dynamic_shape<R>>& value, Tensor<T, dynamic_shape<R>>& grad) {
    if (grad.extents() != value.extents())
      throw shape_error("samor::Tape::leaf: gradient shape " + shape_string(grad.extents()) +
                        " differs from value shape " + shape_string(value.extents()));
    return borrow<R>(value.data(), value.extents(), grad.data(), true);
  }

  /// A fresh node with uninitialized value (the caller writes every element) that
  /// requires a gradient when `requires_grad` and gradients are enabled.
  template <std::size_t R>
  Var<T, R> make(const extents_t<R>& ext, bool requires_grad) {
    Node& n = push<R>(ext, requires_grad && grad_enabled());
    n.value_buf = acquire(product(ext), false);
    n.value = n.value_buf.data();
    return Var<T, R>(this, static_cast<int>(nodes_.size() - 1));
  }

  /// A node that aliases part of another node's value with new extents and strides
  /// (views: reshape, permute, slice ...) and shares its gradient buffer the same way,
  /// so gradients reach the source with no copy and no backward rule.
  template <std::size_t R>
  Var<T, R> alias(int source, T* value, const extents_t<R>& ext, const extents_t<R>& strides) {
    const bool rg = node(source).requires_grad;
    Node& n = push<R>(ext, rg);
    n.value = value;
    for (std::size_t i = 0; i < R; ++i) n.strides[i] = strides[i];
    n.strided = true;
    const int id = static_cast<int>(nodes_.size() - 1);
    if (rg) {
      T* sg = grad_ptr(source);
      Node& a = nodes_[static_cast<std::size_t>(id)];
      a.grad = sg + (a.value - node(source).value);
    }
    return Var<T, R>(this, id);
  }

  /// Sets the backward rule of node id; ignored when the node needs no gradient.
  void set_backward(int id, std::function<void()> rule) {
    Node& n = node(id);
    if (n.requires_grad) n.backward = std::move(rule);
  }

  /// Back-propagates from a rank-0 node: its gradient is seeded with 1.
  template <std::size_t R>
  void backward(const Var<T, R>& root) {
    static_assert(R == 0, "samor::Tape::backward: the root must be a scalar (rank 0); reduce it first");
    Node& r = node(root.id());
    if (!r.requires_grad) throw error("samor::Tape::backward: the root does not depend on any parameter");
    grad_ptr(root.id())[0] += T(1);
    for (int id = root.id(); id >= 0; --id) {
      Node& n = nodes_[static_cast<std::size_t>(id)];
      if (n.backward && n.grad) n.backward();
    }
  }

  // --- node access (used by Var and the ops) ---
  std::size_t rank_of(int id) const { return node(id).rank; }
  bool requires_grad(int id) const { return node(id).requires_grad; }
  T* value_ptr(int id) const { return node(id).value; }
  template <std::size_t R>
  extents_t<R> extents_of(int id) const {
    const Node& n = node(id);
    extents_t<R> e{};
    for (std::size_t i = 0; i < R; ++i) e[i] = n.ext[i];
    return e;
  }
  template <std::size_t R>
  extents_t<R> strides_of(int id) const {
    const Node& n = node(id);
    extents_t<R> s{};
    if (n.strided) {
      for (std::size_t i = 0; i < R; ++i) s[i] = n.strides[i];
    } else {
      s = contiguous_strides(extents_of<R>(id));
    }
    return s;
  }
  bool has_grad(int id) const { return node(id).grad != nullptr; }
  /// For a backward rule about to add its contribution to node id's gradient: the buffer,
  /// and whether it is fresh (allocated just now and uninitialized, so the rule must assign
  /// every element instead of adding: no zero fill, no read). Only a node that owns its whole
  /// gradient buffer gets a fresh one; aliases and parameters' gradients always accumulate.
  std::pair<T*, bool> grad_for_update(int id) {
    Node& n = node(id);
    if (!n.grad && !n.strided && n.count > 0) return {allocate_grad(n, false), true};
    return {grad_ptr(id), false};
  }
  /// The gradient buffer of a node, allocated zeroed on first use. Aliases share
  /// their source's gradient buffer (same strides as their value).
  T* grad_ptr(int id) {
    Node& n = node(id);
    if (!n.grad) {
      if (n.strided) throw error("samor::Tape: internal: gradient of an alias requested before its source");
      allocate_grad(n, true);
    }
    return n.grad;
  }
 private:
  struct Node {
    std::size_t rank = 0;
    std::array<index_t, max_rank> ext{};
    std::array<index_t, max_rank> strides{};
    index_t count = 0;
    bool strided = false;  // value/grad use `strides` (alias nodes)
    bool requires_grad = false;
    T* value = nullptr;
    T* grad = nullptr;
    AlignedBuffer<T> value_buf, grad_buf;
    std::function<void()> backward;
  };

  // Gives a node its gradient buffer from the pool (zeroed, or uninitialized for a rule that
  // assigns every element).
  T* allocate_grad(Node& n, bool zero) {
    n.grad_buf = acquire(n.count, zero);
    n.grad = n.grad_buf.data();
    return n.grad;
  }

  template <std::size_t R>
  Node& push(const extents_t<R>& ext, bool requires_grad) {
    static_assert(R <= max_rank, "samor::Tape: rank too large");
    nodes_.emplace_back();
    Node& n = nodes_.back();
    n.rank = R;
    for (std::size_t i = 0; i < R; ++i) {
      if (ext[i] < 0) throw shape_error("samor::Tape: negative extent in " + shape_string(ext));
      n.ext[i] = ext[i];
    }
    n.count = product(ext);
    n.requires_grad = requires_grad;
    return n;
  }

  template <std::size_t R>
  Var<T, R> borrow(T* value, const extents_t<R>& ext, T* grad, bool requires_grad) {
    Node& n = push<R>(ext, requires_grad && grad_enabled());
    n.value = value;
    if (n.requires_grad) n.grad = grad;
    return Var<T, R>(this, static_cast<int>(nodes_.size() - 1));
  }

  Node& node(int id) {
    if (id < 0 || static_cast<std::size_t>(id) >= nodes_.size())
      throw error("samor::Tape: a Var refers to node " + std::to_string(id) + " of a tape with " +
                  std::to_string(nodes_.size()) + " nodes (was the tape cleared?)");
    return nodes_[static_cast<std::size_t>(id)];
  }
  const Node& node(int id) const { return const_cast<Tape*>(this)->node(id); }

  AlignedBuffer<T> acquire(index_t n, bool zero) {
    auto it = pool_.lower_bound(n);  // the smallest pooled buffer that is large enough
    if (n > 0 && it != pool_.end() && it->first <= 2 * n) {
      AlignedBuffer<T> b = std::move(it->second);
      pool_.erase(it);
      if (zero && n > 0) std::memset(static_cast<void*>(b.data()), 0, sizeof(T) * static_cast<std::size_t>(n));
      return b;
    }
    return zero ? AlignedBuffer<T>(n) : AlignedBuffer<T>(n, uninitialized);
  }
  void recycle(AlignedBuffer<T>&& b) {
    if (b.size() > 0) pool_.emplace(b.size(), std::move(b));
  }

  std::deque<Node> nodes_;
  std::multimap<index_t, AlignedBuffer<T>> pool_;  // by size
};

/// Handle to a node of a Tape: rank R known at compile time, extents at run time.
template <class T, std::size_t R>
class Var {
 public:
  using value_type = T;
  static constexpr std::size_t rank = R;

  Var() = default;
  Var(Tape<T>* tape, int id) : tape_(tape), id_(id) {}

  Tape<T>& tape() const {
    if (!tape_) throw error("samor::Var: empty variable");
    return *tape_;
  }
  int id() const noexcept { return id_; }
  extents_t<R> extents() const { return tape().template extents_of<R>(id_); }
  index_t extent(index_t axis) const { return extents()[normalize_axis(axis, R, "samor::Var::extent")]; }
  index_t size() const { return product(extents()); }
  bool requires_grad() const { return tape().requires_grad(id_); }

  /// The value (writable: ops fill fresh nodes through it).
  TensorView<T, dynamic_shape<R>> value() const {
    return TensorView<T, dynamic_shape<R>>(tape().value_ptr(id_), extents(), tape().template strides_of<R>(id_));
  }
  /// The gradient, allocated zeroed on first access.
  TensorView<T, dynamic_shape<R>> grad() const {
    return TensorView<T, dynamic_shape<R>>(tape().grad_ptr(id_), extents(), tape().template strides_of<R>(id_));
  }
  bool has_grad() const { return tape().has_grad(id_); }
  /// The value of a scalar node.
  T item() const
    requires(R == 0)
  {
    return tape().value_ptr(id_)[0];
  }

 private:
  Tape<T>* tape_ = nullptr;
  int id_ = -1;
};

/// Back-propagates from a scalar loss into every parameter it depends on.
template <class T>
void backward(const Var<T, 0>& loss) {
  loss.tape().backward(loss);
}

/// A copy of v's value that no gradient flows through.
template <class T, std::size_t R>
Var<T, R> detach(const Var<T, R>& v) {
  auto out = v.tape().template make<R>(v.extents(), false);
  out.value() = v.value();
  return out;
}

}  // namespace samor
// ---- end samor/autograd/tape.hpp ----
// ---- begin samor/autograd/grad_utils.hpp ----
// Gradient plumbing shared by the backward rules: reducing a broadcast gradient
// back to an operand's extents and adding it into (or, first, writing) a gradient.


namespace samor::detail {

/// Sums g (extents of the broadcast result) down to `target` extents (NumPy
/// broadcasting in reverse): leading axes are summed away, unit axes of target summed
/// with the axis kept.
template <class T, class SG, std::size_t RT>
Tensor<T, dynamic_shape<RT>> sum_to(const TensorView<const T, SG>& g, const extents_t<RT>& target) {
  constexpr std::size_t RG = SG::rank;
  static_assert(RT <= RG, "samor: cannot reduce a gradient to a higher rank");
  Tensor<T, dynamic_shape<RT>> cur;
  const auto ge = g.extents();
  if constexpr (RG > RT) {
    // Fold the leading axes into one and sum it away.
    Tensor<T, dynamic_shape<RG>> full = g;
    extents_t<RT + 1> folded{};
    folded[0] = 1;
    for (std::size_t i = 0; i < RG - RT; ++i) folded[0] *= ge[i];
    for (std::size_t i = 0; i < RT; ++i) folded[i + 1] = ge[RG - RT + i];
    cur = sum(reshape(full, folded), 0);
  } else {
    cur = g;
  }
  for (std::size_t a = 0; a < RT; ++a) {
    if (target[a] == 1 && cur.extents()[a] != 1) {
      auto reduced = sum(cur, static_cast<index_t>(a));
      cur = reduced.unsqueeze(static_cast<index_t>(a)).eval();
    }
  }
  if (cur.extents() != target)
    throw shape_error("samor: internal: gradient of shape " + shape_string(ge) + " does not reduce to " +
                      shape_string(target));
  return cur;
}

/// dst += g reduced to dst's extents (g may be of higher rank or broadcast; a g with unit
/// extents where dst has more is broadcast onto it); dst = that instead when `assign`.
template <class T, class SD, class E>
void accumulate_grad(const TensorView<T, SD>& dst, const E& g, bool assign = false) {
  constexpr std::size_t RD = SD::rank;
  constexpr std::size_t RG = rank_v<E>;
  auto d = dst;
  if constexpr (RG <= RD) {
    bool fits = true;  // g broadcasts onto dst (lower rank, or unit extents): nothing to reduce
    if constexpr (RG == RD)
      for (std::size_t i = 0; i < RD; ++i) fits = fits && (g.extents()[i] == dst.extents()[i] || g.extents()[i] == 1);
    if (fits) {
      if (assign)
        d = g;
      else
        d += g;
      return;
    }
  }
  if constexpr (RG >= RD && RG > 0) {
    const Tensor<T, dynamic_shape<RG>> full = g;
    auto reduced = sum_to<T>(TensorView<const T, dynamic_shape<RG>>(full.data(), full.extents()), dst.extents());
    if (assign)
      d = reduced;
    else
      d += reduced;
  }
}

/// v's gradient += g (reduced to v's extents where g was broadcast). The first contribution
/// to a gradient buffer is assigned instead (Tape::grad_for_update): no zero fill, no read.
template <class T, std::size_t R, class E>
void add_grad(const Var<T, R>& v, const E& g) {
  const auto [p, fresh] = v.tape().grad_for_update(v.id());
  const TensorView<T, dynamic_shape<R>> dst(p, v.extents(), v.tape().template strides_of<R>(v.id()));
  accumulate_grad(dst, g, fresh);
}

}  // namespace samor::detail
// ---- end samor/autograd/grad_utils.hpp ----
// ---- begin samor/autograd/elementwise_ops.hpp ----
// Differentiable element-wise operations on Var: + - * / with NumPy broadcasting
// (gradients sum-reduced back to each operand), scalar forms, and the unary
// functions a model needs. Forward and backward are lazy expressions run by the
// core's assignment layer, so each is one fused loop.

#include <algorithm>


namespace samor {

namespace detail {

template <class T, std::size_t RA, std::size_t RB>
Tape<T>& same_tape(const Var<T, RA>& a, const Var<T, RB>& b) {
  if (&a.tape() != &b.tape()) throw error("samor: the operands of an operation live on different tapes");
  return a.tape();
}

template <class T, std::size_t RA, std::size_t RB>
auto binary_node(const Var<T, RA>& a, const Var<T, RB>& b, const char* what) {
  constexpr std::size_t R = RA > RB ? RA : RB;
  Tape<T>& tape = same_tape(a, b);
  const auto ext = broadcast_extents(a.extents(), b.extents(), what);
  return tape.template make<R>(ext, a.requires_grad() || b.requires_grad());
}

template <class T, std::size_t R>
Var<T, R> unary_node(const Var<T, R>& a) {
  return a.tape().template make<R>(a.extents(), a.requires_grad());
}

}  // namespace detail

template <class T, std::size_t RA, std::size_t RB>
auto operator+(const Var<T, RA>& a, const Var<T, RB>& b) {
  auto out = detail::binary_node(a, b, "samor: add");
  out.value() = a.value() + b.value();
  out.tape().set_backward(out.id(), [a, b, out] {
    if (a.requires_grad()) detail::add_grad(a, out.grad());
    if (b.requires_grad()) detail::add_grad(b, out.grad());
  });
  return out;
}

template <class T, std::size_t RA, std::size_t RB>
auto operator-(const Var<T, RA>& a, const Var<T, RB>& b) {
  auto out = detail::binary_node(a, b, "samor: subtract");
  out.value() = a.value() - b.value();
  out.tape().set_backward(out.id(), [a, b, out] {
    if (a.requires_grad()) detail::add_grad(a, out.grad());
    if (b.requires_grad()) detail::add_grad(b, -out.grad());
  });
  return out;
}

template <class T, std::size_t RA, std::size_t RB>
auto operator*(const Var<T, RA>& a, const Var<T, RB>& b) {
  auto out = detail::binary_node(a, b, "samor: multiply");
  out.value() = a.value() * b.value();
  out.tape().set_backward(out.id(), [a, b, out] {
    if (a.requires_grad()) detail::add_grad(a, out.grad() * b.value());
    if (b.requires_grad()) detail::add_grad(b, out.grad() * a.value());
  });
  return out;
}

template <class T, std::size_t RA, std::size_t RB>
auto operator/(const Var<T, RA>& a, const Var<T, RB>& b) {
  auto out = detail::binary_node(a, b, "samor: divide");
  out.value() = a.value() / b.value();
  out.tape().set_backward(out.id(), [a, b, out] {
    if (a.requires_grad()) detail::add_grad(a, out.grad() / b.value());
    // d(a/b)/db = -a/b^2 = -out/b
    if (b.requires_grad()) detail::add_grad(b, -(out.grad() * out.value() / b.value()));
  });
  return out;
}

// --- scalar forms ---

template <class T, std::size_t R>
Var<T, R> operator*(const Var<T, R>& a, T s) {
  auto out = detail::unary_node(a);
  out.value() = a.value() * s;
  out.tape().set_backward(out.id(), [a, out, s] { detail::add_grad(a, out.grad() * s); });
  return out;
}
template <class T, std::size_t R>
Var<T, R> operator*(T s, const Var<T, R>& a) {
  return a * s;
}
template <class T, std::size_t R>
Var<T, R> operator/(const Var<T, R>& a, T s) {
  return a * (T(1) / s);
}
template <class T, std::size_t R>
Var<T, R> operator+(const Var<T, R>& a, T s) {
  auto out = detail::unary_node(a);
  out.value() = a.value() + s;
  out.tape().set_backward(out.id(), [a, out] { detail::add_grad(a, out.grad()); });
  return out;
}
template <class T, std::size_t R>
Var<T, R> operator+(T s, const Var<T, R>& a) {
  return a + s;
}
template <class T, std::size_t R>
Var<T, R> operator-(const Var<T, R>& a, T s) {
  return a + (-s);
}
template <class T, std::size_t R>
Var<T, R> operator-(T s, const Var<T, R>& a) {
  return (-a) + s;
}

// --- unary functions; the backward rule reads the input x, the output y, or both ---

#define SAMOR_VAR_UNARY(NAME, FORWARD, GRAD)                                   \
  template <class T, std::size_t R>                                           \
  Var<T, R> NAME(const Var<T, R>& a) {                                        \
    auto out = detail::unary_node(a);                                         \
    {                                                                         \
      const auto x = a.value();                                               \
      out.value() = FORWARD;                                                  \
    }                                                                         \
    out.tape().set_backward(out.id(), [a, out] {                              \
      const auto x = a.value();                                               \
      const auto y = out.value();                                             \
      const auto g = out.grad();                                              \
      (void)x;                                                                \
      (void)y;                                                                \
      detail::add_grad(a, GRAD);                                                       \
    });                                                                       \
    return out;                                                               \
  }

SAMOR_VAR_UNARY(operator-, -x, -g)
SAMOR_VAR_UNARY(exp, samor::exp(x), g * y)
SAMOR_VAR_UNARY(log, samor::log(x), g / x)
SAMOR_VAR_UNARY(sqrt, samor::sqrt(x), g * T(0.5) / y)
SAMOR_VAR_UNARY(square, samor::square(x), g * x * T(2))
SAMOR_VAR_UNARY(tanh, samor::tanh(x), g * (T(1) - y * y))
SAMOR_VAR_UNARY(sigmoid, samor::sigmoid(x), g * y * (T(1) - y))
SAMOR_VAR_UNARY(relu, samor::relu(x), g * samor::step(x))
SAMOR_VAR_UNARY(gelu, samor::gelu(x), g * samor::gelu_derivative(x))
SAMOR_VAR_UNARY(gelu_tanh, samor::gelu_tanh(x), g * samor::gelu_tanh_derivative(x))
SAMOR_VAR_UNARY(sin, samor::sin(x), g * samor::cos(x))
SAMOR_VAR_UNARY(cos, samor::cos(x), -(g * samor::sin(x)))
#undef SAMOR_VAR_UNARY

}  // namespace samor
// ---- end samor/autograd/elementwise_ops.hpp ----
// ---- begin samor/autograd/shape_ops.hpp ----
// Differentiable views and joins of Var: reshape, transpose, permute, slice, select,
// unsqueeze, squeeze (aliases of the source node: no copy, and the gradient lands
// in the source's buffer directly), plus contiguous, concat and index_select (copies,
// with backward rules).

#include <vector>


namespace samor {

namespace detail {
// A node aliasing the view v of a's value.
template <class T, std::size_t R, class View>
auto alias_of(const Var<T, R>& a, const View& v) {
  constexpr std::size_t RV = rank_v<View>;
  return a.tape().template alias<RV>(a.id(), v.data(), v.extents(), v.strides());
}
}  // namespace detail

/// A contiguous copy of a (a no-op alias when a already is contiguous).
template <class T, std::size_t R>
Var<T, R> contiguous(const Var<T, R>& a) {
  if (a.value().is_contiguous()) return a;
  auto out = a.tape().template make<R>(a.extents(), a.requires_grad());
  out.value() = a.value();
  out.tape().set_backward(out.id(), [a, out] { detail::add_grad(a, out.grad()); });
  return out;
}

/// New extents over the same elements (one may be -1); copies first when a is strided.
template <class T, std::size_t R, std::size_t R2>
Var<T, R2> reshape(const Var<T, R>& a, const extents_t<R2>& ext) {
  const auto c = contiguous(a);
  return detail::alias_of(c, reshape(c.value(), ext));
}
template <class T, std::size_t R, std::size_t R2>
Var<T, R2> reshape(const Var<T, R>& a, const index_t (&ext)[R2]) {
  extents_t<R2> e{};
  std::copy(ext, ext + R2, e.begin());
  return reshape(a, e);
}

/// Swaps the last two axes (a strided alias).
template <class T, std::size_t R>
Var<T, R> transpose(const Var<T, R>& a) {
  return detail::alias_of(a, transpose(a.value()));
}
/// Swaps axes i and j.
template <class T, std::size_t R>
Var<T, R> transpose(const Var<T, R>& a, index_t i, index_t j) {
  return detail::alias_of(a, transpose(a.value(), i, j));
}
/// Reorders axes: result axis k is source axis axes[k].
template <class T, std::size_t R>
Var<T, R> permute(const Var<T, R>& a, const extents_t<R>& axes) {
  return detail::alias_of(a, permute(a.value(), axes));
}
/// Range [begin, end) with step along axis.
template <class T, std::size_t R>
Var<T, R> slice(const Var<T, R>& a, index_t axis, index_t begin, index_t end, index_t step = 1) {
  return detail::alias_of(a, slice(a.value(), axis, begin, end, step));
}
/// One index along axis; the rank drops by one.
template <class T, std::size_t R>
Var<T, R - 1> select(const Var<T, R>& a, index_t axis, index_t index) {
  return detail::alias_of(a, select(a.value(), axis, index));
}
/// Splits axis into (extent / inner, inner) without a copy, whatever the strides.
template <class T, std::size_t R>
Var<T, R + 1> split_axis(const Var<T, R>& a, index_t axis, index_t inner) {
  return detail::alias_of(a, split_axis(a.value(), axis, inner));
}
/// A new axis of extent 1.
template <class T, std::size_t R>
Var<T, R + 1> unsqueeze(const Var<T, R>& a, index_t axis) {
  return detail::alias_of(a, unsqueeze(a.value(), axis));
}
/// Drops an axis of extent 1.
template <class T, std::size_t R>
Var<T, R - 1> squeeze(const Var<T, R>& a, index_t axis) {
  return detail::alias_of(a, squeeze(a.value(), axis));
}

/// Joins along axis; the other extents must agree.
template <class T, std::size_t R>
Var<T, R> concat(const std::vector<Var<T, R>>& parts, index_t axis) {
  if (parts.empty()) throw shape_error("samor::concat: no variables given");
  const std::size_t a = normalize_axis(axis, R, "samor::concat");
  std::vector<TensorView<T, dynamic_shape<R>>> views;
  bool rg = false;
  for (const auto& p : parts) {
    if (&p.tape() != &parts[0].tape()) throw error("samor::concat: variables on different tapes");
    views.push_back(p.value());
    rg = rg || p.requires_grad();
  }
  const auto joined = concat(views, static_cast<index_t>(a));
  auto out = parts[0].tape().template make<R>(joined.extents(), rg);
  out.value() = joined;
  out.tape().set_backward(out.id(), [parts, out, a] {
    index_t at = 0;
    for (const auto& p : parts) {
      const index_t n = p.extents()[a];
      if (p.requires_grad()) detail::add_grad(p, slice(out.grad(), static_cast<index_t>(a), at, at + n));
      at += n;
    }
  });
  return out;
}

/// Rows of a picked by indices along axis (an embedding lookup with axis 0); the
/// backward rule scatter-adds into the picked rows.
template <class T, std::size_t R, class S>
Var<T, R> index_select(const Var<T, R>& a, index_t axis, const Tensor<index_t, S>& indices) {
  static_assert(S::rank == 1, "samor::index_select: indices must have rank 1");
  const std::size_t ax = normalize_axis(axis, R, "samor::index_select");
  const auto picked = index_select(a.value(), static_cast<index_t>(ax), indices);  // checks the indices
  auto out = a.tape().template make<R>(picked.extents(), a.requires_grad());
  out.value() = picked;
  Tensor<index_t, dynamic_shape<1>> idx = indices;
  out.tape().set_backward(out.id(), [a, out, ax, idx] {
    const auto g = out.grad();
    auto ga = a.grad();
    for (index_t k = 0; k < idx.size(); ++k)
      select(ga, static_cast<index_t>(ax), idx(k)) += select(g, static_cast<index_t>(ax), k);
  });
  return out;
}

}  // namespace samor
// ---- end samor/autograd/shape_ops.hpp ----
// ---- begin samor/autograd/reduce_ops.hpp ----
// Differentiable reductions of Var (sum, mean: whole or along an axis) and the
// softmax family along an axis.


namespace samor {

/// Sum of all elements (rank 0).
template <class T, std::size_t R>
Var<T, 0> sum(const Var<T, R>& a) {
  auto out = a.tape().template make<0>({}, a.requires_grad());
  out.value()() = sum(a.value());
  out.tape().set_backward(out.id(), [a, out] { detail::add_grad(a, out.grad()); });
  return out;
}
/// Mean of all elements (rank 0).
template <class T, std::size_t R>
Var<T, 0> mean(const Var<T, R>& a) {
  const index_t n = a.size();
  if (n == 0) throw shape_error("samor::mean: empty variable");
  auto out = a.tape().template make<0>({}, a.requires_grad());
  out.value()() = sum(a.value()) / static_cast<T>(n);
  out.tape().set_backward(out.id(), [a, out, n] { detail::add_grad(a, out.grad() * (T(1) / static_cast<T>(n))); });
  return out;
}
/// Sum along axis; the axis is removed.
template <class T, std::size_t R>
Var<T, R - 1> sum(const Var<T, R>& a, index_t axis) {
  const std::size_t ax = normalize_axis(axis, R, "samor::sum");
  const auto s = sum(a.value(), static_cast<index_t>(ax));
  auto out = a.tape().template make<R - 1>(s.extents(), a.requires_grad());
  out.value() = s;
  out.tape().set_backward(out.id(), [a, out, ax] { detail::add_grad(a, out.grad().unsqueeze(static_cast<index_t>(ax))); });
  return out;
}
/// Mean along axis; the axis is removed.
template <class T, std::size_t R>
Var<T, R - 1> mean(const Var<T, R>& a, index_t axis) {
  const std::size_t ax = normalize_axis(axis, R, "samor::mean");
  const T inv = T(1) / static_cast<T>(a.extents()[ax]);
  const auto s = sum(a.value(), static_cast<index_t>(ax));
  auto out = a.tape().template make<R - 1>(s.extents(), a.requires_grad());
  out.value() = s * inv;
  out.tape().set_backward(out.id(), [a, out, ax, inv] {
    detail::add_grad(a, out.grad().unsqueeze(static_cast<index_t>(ax)) * inv);
  });
  return out;
}

/// Softmax along axis. Backward: dx = y (g - sum(g y)).
template <class T, std::size_t R>
Var<T, R> softmax(const Var<T, R>& a, index_t axis) {
  const std::size_t ax = normalize_axis(axis, R, "samor::softmax");
  auto out = a.tape().template make<R>(a.extents(), a.requires_grad());
  out.value() = softmax(a.value(), static_cast<index_t>(ax));
  out.tape().set_backward(out.id(), [a, out, ax] {
    const auto y = out.value();
    const auto g = out.grad();
    const auto gy = sum(g * y, static_cast<index_t>(ax));
    detail::add_grad(a, y * (g - gy.unsqueeze(static_cast<index_t>(ax))));
  });
  return out;
}
/// log(softmax) along axis. Backward: dx = g - softmax(x) sum(g).
template <class T, std::size_t R>
Var<T, R> log_softmax(const Var<T, R>& a, index_t axis) {
  const std::size_t ax = normalize_axis(axis, R, "samor::log_softmax");
  auto out = a.tape().template make<R>(a.extents(), a.requires_grad());
  out.value() = log_softmax(a.value(), static_cast<index_t>(ax));
  out.tape().set_backward(out.id(), [a, out, ax] {
    const auto y = out.value();
    const auto g = out.grad();
    const auto gs = sum(g, static_cast<index_t>(ax));
    detail::add_grad(a, g - samor::exp(y) * gs.unsqueeze(static_cast<index_t>(ax)));
  });
  return out;
}

}  // namespace samor
// ---- end samor/autograd/reduce_ops.hpp ----
// ---- begin samor/autograd/linalg_ops.hpp ----
// Differentiable matmul (batched, broadcast batches, transposed views) and the
// fused linear layer y = x W^T + b (PyTorch's weight layout (out, in)).


namespace samor {

namespace detail {

// True when operand extents e (rank RE) have the batch axes of a result of rank R.
template <std::size_t R, std::size_t RE>
bool same_batch(const extents_t<RE>& e, const extents_t<R>& result) {
  if constexpr (RE != R) {
    return false;
  } else {
    for (std::size_t i = 0; i + 2 < R; ++i)
      if (e[i] != result[i]) return false;
    return true;
  }
}

// A (rows, last extent) contiguous 2-D view of x, copying only when x is strided.
template <class T, std::size_t R>
class RowsOf {
 public:
  explicit RowsOf(const TensorView<T, dynamic_shape<R>>& x) : in_(x) {
    const auto e = x.extents();
    cols_ = e[R - 1];
    rows_ = cols_ ? product(e) / cols_ : 0;
  }
  TensorView<const T, dynamic_shape<2>> view() const { return {in_.data(), {rows_, cols_}}; }

 private:
  ContiguousInput<TensorView<T, dynamic_shape<R>>> in_;
  index_t rows_ = 0, cols_ = 0;
};
template <class T, class S>
RowsOf<T, S::rank> rows_of(const TensorView<T, S>& x) {
  return RowsOf<T, S::rank>(x);
}

}  // namespace detail

/// (..., M, K) x (..., K, N). Backward: dA = dC B^T, dB = A^T dC, each reduced over
/// the batch axes the operand was broadcast along.
template <class T, std::size_t RA, std::size_t RB>
auto matmul(const Var<T, RA>& a, const Var<T, RB>& b) {
  const auto av = a.value();
  const auto bv = b.value();
  const auto prod = matmul(av, bv);  // checks shapes
  constexpr std::size_t R = decltype(prod)::rank;
  auto out = a.tape().template make<R>(prod.extents(), a.requires_grad() || b.requires_grad());
  out.value() = prod;
  out.tape().set_backward(out.id(), [a, b, out] {
    const auto g = out.grad();
    if (a.requires_grad()) {
      bool direct = false;
      if constexpr (RA == R) {
        direct = detail::same_batch<R>(a.extents(), g.extents());
        if (direct) detail::add_grad(a, matmul(g, transpose(b.value())));
      }
      if (!direct) detail::add_grad(a, matmul(g, transpose(b.value())).eval());
    }
    if (b.requires_grad()) {
      if constexpr (RB == 2 && R > 2) {
        // Shared weights: fold every batch into rows, one GEMM (K x rows) x (rows x N).
        const auto a2 = detail::rows_of(a.value());
        const auto g2 = detail::rows_of(g);
        detail::add_grad(b, matmul(transpose(a2.view()), g2.view()));
      } else {
        bool direct = false;
        if constexpr (RB == R) {
          direct = detail::same_batch<R>(b.extents(), g.extents());
          if (direct) detail::add_grad(b, matmul(transpose(a.value()), g));
        }
        if (!direct) detail::add_grad(b, matmul(transpose(a.value()), g).eval());
      }
    }
  });
  return out;
}

/// y = x W^T + b over the last axis of x: x (..., in), weight (out, in), bias (out).
template <class T, std::size_t R>
Var<T, R> linear(const Var<T, R>& x, const Var<T, 2>& weight, const std::type_identity_t<Var<T, 1>>* bias) {
  const index_t in = weight.extents()[1], outf = weight.extents()[0];
  if (x.extents()[R - 1] != in)
    throw shape_error("samor::linear: input " + shape_string(x.extents()) + " does not end in the weight's " +
                      std::to_string(in) + " input features (weight " + shape_string(weight.extents()) + ")");
  if (bias && bias->extents()[0] != outf)
    throw shape_error("samor::linear: bias " + shape_string(bias->extents()) + " does not match weight " +
                      shape_string(weight.extents()));
  auto ext = x.extents();
  ext[R - 1] = outf;
  const bool rg = x.requires_grad() || weight.requires_grad() || (bias && bias->requires_grad());
  auto out = x.tape().template make<R>(ext, rg);
  auto y = out.value();
  const auto wv = weight.value();
  const auto ws = wv.strides();
  if (bias && (ws[0] == 1 || ws[1] == 1) && bias->value().strides()[0] == 1) {
    // One GEMM of every row of x with W^T, the bias added where the product is stored (no
    // second pass over y).
    const auto x2 = detail::rows_of(x.value());
    const auto xv = x2.view();  // (rows, in), contiguous
    const index_t rows = xv.extents()[0];
    detail::gemm_parallel<T>({y.data(), rows, outf, outf, 1}, {xv.data(), rows, in, in, 1},
                             {wv.data(), in, outf, ws[1], ws[0]}, T(1), false, bias->value().data());
  } else {
    y = matmul(x.value(), transpose(wv));
    if (bias) y += bias->value();
  }
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [x, weight, b, has_bias, out] {
    const auto g2 = detail::rows_of(out.grad());  // the output gradient is contiguous: no copy
    if (x.requires_grad()) detail::add_grad(x, matmul(out.grad(), weight.value()));
    if (weight.requires_grad()) detail::add_grad(weight, matmul(transpose(g2.view()), detail::rows_of(x.value()).view()));
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(g2.view(), 0));
  });
  return out;
}
template <class T, std::size_t R>
Var<T, R> linear(const Var<T, R>& x, const Var<T, 2>& weight, const Var<T, 1>& bias) {
  return linear(x, weight, &bias);
}

}  // namespace samor
// ---- end samor/autograd/linalg_ops.hpp ----
// ---- begin samor/autograd/nn_ops.hpp ----
// The fused differentiable kernels for neural networks, one header each: layer norm
// (normalization_ops.hpp), attention (attention_ops.hpp), temporal convolution and transposed
// convolution (convolution_ops.hpp), bags of embeddings (embedding_ops.hpp), dropout
// (dropout_ops.hpp) and the losses (loss_ops.hpp). The formulas follow PyTorch's definitions so
// that its modules are the reference.

// ---- begin samor/autograd/attention_ops.hpp ----
// Attention as fused differentiable ops: the probabilities (scaled scores + additive bias + key
// padding mask + softmax), scaled dot-product attention, and its value product written with the
// heads merged into the feature axis. PyTorch's definitions are the reference.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

// ---- begin samor/autograd/detail/row_kernels.hpp ----
// Row kernels of the fused neural-network ops (autograd/*_ops.hpp): fixed-chunk parallel loops
// whose partial sums add in a fixed order, and vector-accumulator row reductions (a plain
// loop's running sum is one serial chain the compiler keeps scalar). Deterministic results.

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>


namespace samor {

namespace detail {

// Runs f(begin, end, chunk) over [0, n) in num_threads() fixed chunks and returns the
// chunk count, so callers can keep per-chunk partial sums and add them in order.
template <class F>
int run_chunks(index_t n, index_t grain, F&& f) {
  const int chunks = static_cast<int>(std::max<index_t>(1, std::min<index_t>(num_threads(), n / std::max<index_t>(grain, 1))));
  if (chunks == 1) {
    f(index_t{0}, n, 0);
    return 1;
  }
  parallel_for(chunks, 1, [&](index_t c0, index_t c1) {
    for (index_t c = c0; c < c1; ++c) f(n * c / chunks, n * (c + 1) / chunks, static_cast<int>(c));
  });
  return chunks;
}

// Row kernels of layer_norm. A plain loop's running sum is one serial chain of adds,
// which the compiler (rightly, without -ffast-math) keeps scalar: d = 256 costs ~1000
// cycles per row that way. These keep independent vector accumulators instead, in a
// fixed order, so results stay deterministic.

// sum over j < n of (x[j] - m)^2.
template <class T>
T centered_square_sum(const T* x, T m, index_t n) {
  index_t j = 0;
  T acc = 0;
  if constexpr (simd::vectorizable_v<T>) {
    using B = simd::batch<T>;
    constexpr index_t W = simd::width<T>;
    const B mv = simd::splat(m);
    B a0 = simd::splat(T(0)), a1 = a0;
    for (; j + 2 * W <= n; j += 2 * W) {
      const B u = simd::load(x + j) - mv, w = simd::load(x + j + W) - mv;
      a0 = xsimd::fma(u, u, a0);
      a1 = xsimd::fma(w, w, a1);
    }
    for (; j + W <= n; j += W) {
      const B u = simd::load(x + j) - mv;
      a0 = xsimd::fma(u, u, a0);
    }
    acc = simd::hsum(a0 + a1);
  }
  for (; j < n; ++j) acc += (x[j] - m) * (x[j] - m);
  return acc;
}

// One row of the layer-norm backward: with xh = (x - m) * rs and dxh = dy * g, returns
// {sum dxh, sum dxh * xh}, and when pg is given adds dy * xh to pg and dy to pb.
template <class T>
std::pair<T, T> layer_norm_row_sums(const T* x, const T* dy, const T* g, T m, T rs, index_t n, T* pg, T* pb) {
  index_t j = 0;
  T s1 = 0, s2 = 0;
  if constexpr (simd::vectorizable_v<T>) {
    using B = simd::batch<T>;
    constexpr index_t W = simd::width<T>;
    const B mv = simd::splat(m), rv = simd::splat(rs);
    B a1 = simd::splat(T(0)), a2 = a1;
    for (; j + W <= n; j += W) {
      const B xh = (simd::load(x + j) - mv) * rv;
      const B gy = simd::load(dy + j);
      const B dxh = gy * simd::load(g + j);
      a1 += dxh;
      a2 = xsimd::fma(dxh, xh, a2);
      if (pg) {
        simd::store(pg + j, xsimd::fma(gy, xh, simd::load(pg + j)));
        simd::store(pb + j, simd::load(pb + j) + gy);
      }
    }
    s1 = simd::hsum(a1);
    s2 = simd::hsum(a2);
  }
  for (; j < n; ++j) {
    const T xh = (x[j] - m) * rs;
    const T dxh = dy[j] * g[j];
    s1 += dxh;
    s2 += dxh * xh;
    if (pg) {
      pg[j] += dy[j] * xh;
      pb[j] += dy[j];
    }
  }
  return {s1, s2};
}

// sum over j < n of a[j] * b[j], with a vector accumulator (rows as short as 24).
template <class T>
T row_dot(const T* a, const T* b, index_t n) {
  index_t j = 0;
  T acc = 0;
  if constexpr (simd::vectorizable_v<T>) {
    constexpr index_t W = simd::width<T>;
    auto av = simd::splat(T(0));
    for (; j + W <= n; j += W) av = xsimd::fma(simd::load(a + j), simd::load(b + j), av);
    acc = simd::hsum(av);
  }
  for (; j < n; ++j) acc += a[j] * b[j];
  return acc;
}

// One row of attention scores before the softmax: row = row * scale + bias + mask, where
// bias may be null and mask is 0 or -inf per key (null: no mask); returns the row's max.
template <class T>
T scale_bias_mask_max(T* row, const T* bias, const T* mask, T scale, index_t n) {
  index_t j = 0;
  T mx = -std::numeric_limits<T>::infinity();
  if constexpr (simd::vectorizable_v<T>) {
    constexpr index_t W = simd::width<T>;
    const auto sv = simd::splat(scale);
    auto mv = simd::splat(mx);
    for (; j + W <= n; j += W) {
      auto v = simd::load(row + j) * sv;
      if (bias) v += simd::load(bias + j);
      if (mask) v += simd::load(mask + j);
      simd::store(row + j, v);
      mv = xsimd::max(mv, v);
    }
    mx = simd::hmax(mv);
  }
  for (; j < n; ++j) {
    T v = row[j] * scale;
    if (bias) v += bias[j];
    if (mask) v += mask[j];
    row[j] = v;
    mx = v > mx ? v : mx;
  }
  return mx;
}

}  // namespace detail

}  // namespace samor
// ---- end samor/autograd/detail/row_kernels.hpp ----

namespace samor {

/// Attention probabilities softmax(q k^T * scale + bias + mask) along the keys.
/// q (B, H, Lq, dh), k (B, H, Lk, dh); bias (G, H, Lq, Lk) or null with B % G == 0: batch
/// item b uses bias group b / (B / G) (G = 1: one bias for all; G = B: one per item; a
/// skeleton's graph bias shared by its T frames: B = clips x T, G = clips);
/// key_padding_mask (B, Lk) or null, nonzero = padded key (ignored, as in PyTorch).
/// A query whose keys are all padded gets all-zero probabilities (PyTorch gives NaN).
template <class T>
Var<T, 4> attention_probs(const Var<T, 4>& q, const Var<T, 4>& k, const std::type_identity_t<Var<T, 4>>* bias,
                          const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask, T scale) {
  const auto eq = q.extents(), ek = k.extents();
  const index_t B = eq[0], H = eq[1], Lq = eq[2], Lk = ek[2];
  if (ek[0] != B || ek[1] != H || ek[3] != eq[3])
    throw shape_error("samor::attention: q " + shape_string(eq) + " and k " + shape_string(ek) +
                      " need equal batch, heads and head width");
  const index_t G = bias ? bias->extents()[0] : 1;
  if (bias && (G < 1 || B % G != 0 || bias->extents() != extents_t<4>{G, H, Lq, Lk}))
    throw shape_error("samor::attention: bias must be (G, H, Lq, Lk) = (G, " + std::to_string(H) + ", " +
                      std::to_string(Lq) + ", " + std::to_string(Lk) + ") with G dividing the batch " +
                      std::to_string(B) + ", got " + shape_string(bias->extents()));
  const index_t per_group = B / G;
  if (key_padding_mask && key_padding_mask->extents() != extents_t<2>{B, Lk})
    throw shape_error("samor::attention: key_padding_mask must be (B, Lk) = " + shape_string(extents_t<2>{B, Lk}) +
                      ", got " + shape_string(key_padding_mask->extents()));
  const bool rg = q.requires_grad() || k.requires_grad() || (bias && bias->requires_grad());
  auto p = q.tape().template make<4>({B, H, Lq, Lk}, rg);
  auto pv = p.value();
  pv = matmul(q.value(), transpose(k.value()));
  T* pp = pv.data();
  const std::uint8_t* mp = key_padding_mask ? key_padding_mask->data() : nullptr;
  const Var<T, 4> bvar = bias ? contiguous(*bias) : Var<T, 4>();
  const T* bp = bias ? bvar.value().data() : nullptr;
  detail::run_chunks(B * H * Lq, 64, [&](index_t r0, index_t r1, int) {
    // The key padding mask of the current batch item as an additive row (0 or -inf).
    std::vector<T> mask_add(mp ? static_cast<std::size_t>(Lk) : 0);
    index_t mask_item = -1;
    for (index_t r = r0; r < r1; ++r) {
      const index_t b = r / (H * Lq), hq = r % (H * Lq);  // hq = h * Lq + i
      T* row = pp + r * Lk;
      const T* brow = bp ? bp + ((b / per_group) * H * Lq + hq) * Lk : nullptr;
      if (mp && b != mask_item) {
        for (index_t j = 0; j < Lk; ++j)
          mask_add[static_cast<std::size_t>(j)] = mp[b * Lk + j] ? -std::numeric_limits<T>::infinity() : T(0);
        mask_item = b;
      }
      const T mx = detail::scale_bias_mask_max(row, brow, mp ? mask_add.data() : nullptr, scale, Lk);
      if (!std::isfinite(mx)) {
        for (index_t j = 0; j < Lk; ++j) row[j] = T(0);
        continue;
      }
      const T inv = T(1) / samor::detail::exp_shifted_sum(row, row, Lk, mx);
      for (index_t j = 0; j < Lk; ++j) row[j] *= inv;
    }
  });
  const bool has_bias = bias != nullptr;
  p.tape().set_backward(p.id(), [q, k, bvar, has_bias, p, scale, B, H, Lq, Lk, G, per_group] {
    // dS = P * (dP - rowsum(dP * P)), then dq = scale dS k, dk = scale dS^T q, dbias = sum_B dS.
    const auto pvv = p.value();
    const auto dp = p.grad();
    Tensor<T, dynamic_shape<4>> ds({B, H, Lq, Lk}, uninitialized);  // every element written below
    const T* P = pvv.data();
    const T* dP = dp.data();
    T* dS = ds.data();
    detail::run_chunks(B * H * Lq, 64, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const T* pr = P + r * Lk;
        const T* gr = dP + r * Lk;
        const T dot = detail::row_dot(pr, gr, Lk);
        T* sr = dS + r * Lk;
        for (index_t j = 0; j < Lk; ++j) sr[j] = pr[j] * (gr[j] - dot);
      }
    });
    if (has_bias && bvar.requires_grad()) {
      if (G == 1) {
        detail::add_grad(bvar, sum(ds, 0));
      } else {
        const TensorView<T, dynamic_shape<5>> grouped(ds.data(), {G, per_group, H, Lq, Lk});
        detail::add_grad(bvar, sum(grouped, 1));  // (G, H, Lq, Lk)
      }
    }
    if (!q.requires_grad() && !k.requires_grad()) return;
    ds *= scale;  // in place: the products below read scale * dS without a temporary each
    if (q.requires_grad()) detail::add_grad(q, matmul(ds, k.value()));
    if (k.requires_grad()) detail::add_grad(k, matmul(transpose(ds), q.value()));
  });
  return p;
}

/// The same with one bias (H, Lq, Lk) for every batch item.
template <class T>
Var<T, 4> attention_probs(const Var<T, 4>& q, const Var<T, 4>& k, const std::type_identity_t<Var<T, 3>>* bias,
                          const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask, T scale) {
  if (!bias) return attention_probs(q, k, static_cast<const Var<T, 4>*>(nullptr), key_padding_mask, scale);
  const Var<T, 4> b4 = unsqueeze(*bias, 0);  // (1, H, Lq, Lk)
  return attention_probs(q, k, &b4, key_padding_mask, scale);
}

namespace detail {
// softmax(q k^T / sqrt(dh) + bias + mask) (B, H, Lq, Lk), also stored in *probs when given:
// what attention() and attention_merged() share.
template <class T, std::size_t RB>
Var<T, 4> scaled_attention_probs(const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, RB>* bias,
                                 const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask, Var<T, 4>* probs) {
  const T scale = T(1) / std::sqrt(static_cast<T>(q.extents()[3]));
  auto p = attention_probs(q, k, bias, key_padding_mask, scale);
  if (probs) *probs = p;
  return p;
}
}  // namespace detail

/// Multi-head scaled dot-product attention: softmax(q k^T / sqrt(dh) + bias + mask) v.
/// q (B, H, Lq, dh), k (B, H, Lk, dh), v (B, H, Lk, dv) -> (B, H, Lq, dv); bias (H, Lq, Lk)
/// or grouped (G, H, Lq, Lk) as attention_probs says.
/// If `probs` is given it receives the probabilities (differentiable: a loss on them,
/// such as attention supervision, back-propagates into q, k and the bias).
template <class T, std::size_t RB = 3>
  requires(RB == 3 || RB == 4)
Var<T, 4> attention(const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, 4>& v, const Var<T, RB>* bias,
                    const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                    std::type_identity_t<Var<T, 4>>* probs = nullptr) {
  return matmul(detail::scaled_attention_probs(q, k, bias, key_padding_mask, probs), v);
}
template <class T>
Var<T, 4> attention(const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, 4>& v, std::nullptr_t = nullptr,
                    const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                    std::type_identity_t<Var<T, 4>>* probs = nullptr) {
  return attention(q, k, v, static_cast<const Var<T, 4>*>(nullptr), key_padding_mask, probs);
}

/// Attention's value product with the heads merged into the feature axis: p (B, H, Lq, Lk),
/// v (B, H, Lk, dv) -> (B, Lq, H * dv) with out[b, i, h * dv + c] = sum_j p[b, h, i, j]
/// v[b, h, j, c]. The same as reshape(permute(matmul(p, v), {0, 2, 1, 3}), (B, Lq, H * dv))
/// without that copy (forward and backward): each head's product is written straight into
/// its columns, and its gradient read from them, as strided matrices.
template <class T>
Var<T, 3> attention_values_merged(const Var<T, 4>& p, const Var<T, 4>& v) {
  const auto ep = p.extents(), ev = v.extents();
  if (ev[0] != ep[0] || ev[1] != ep[1] || ev[2] != ep[3])
    throw shape_error("samor::attention_values_merged: probabilities " + shape_string(ep) + " and values " +
                      shape_string(ev) + " need equal batch and heads, and keys (Lk) on both");
  const index_t B = ep[0], H = ep[1], Lq = ep[2], dv = ev[3];
  // The (B, H, Lq, dv) view of a (B, Lq, H * dv) buffer.
  auto heads = [B, H, Lq, dv](T* data) {
    return TensorView<T, dynamic_shape<4>>(data, {B, H, Lq, dv}, {Lq * H * dv, dv, H * dv, 1});
  };
  auto out = p.tape().template make<3>({B, Lq, H * dv}, p.requires_grad() || v.requires_grad());
  heads(out.value().data()) = matmul(p.value(), v.value());
  out.tape().set_backward(out.id(), [p, v, out, heads] {
    const auto g = heads(out.grad().data());  // (B, H, Lq, dv), rows H * dv apart
    if (p.requires_grad()) detail::add_grad(p, matmul(g, transpose(v.value())));
    if (v.requires_grad()) detail::add_grad(v, matmul(transpose(p.value()), g));
  });
  return out;
}

/// attention() with the heads merged into the feature axis: q (B, H, Lq, dh), k (B, H, Lk, dh),
/// v (B, H, Lk, dv) -> (B, Lq, H * dv), ready for the output projection (no permute copy).
/// bias, key_padding_mask and probs as attention() takes them.
template <class T, std::size_t RB = 4>
  requires(RB == 3 || RB == 4)
Var<T, 3> attention_merged(const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, 4>& v, const Var<T, RB>* bias,
                           const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                           std::type_identity_t<Var<T, 4>>* probs = nullptr) {
  return attention_values_merged(detail::scaled_attention_probs(q, k, bias, key_padding_mask, probs), v);
}

}  // namespace samor
// ---- end samor/autograd/attention_ops.hpp ----
// ---- begin samor/autograd/convolution_ops.hpp ----
// Temporal convolution and transposed convolution, channels-last, as fused differentiable ops
// (im2col / col2im around one GEMM each way), in PyTorch's weight layouts.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>


namespace samor {

namespace detail {
inline index_t conv_out_length(index_t L, index_t K, index_t stride, index_t pad) {
  return (L + 2 * pad - K) / stride + 1;
}
}  // namespace detail

/// Temporal convolution, channels-last: x (N, L, Cin), weight (Cout, Cin, K) in
/// PyTorch's layout, bias (Cout) or null -> (N, Lout, Cout) with
/// Lout = (L + 2 pad - K) / stride + 1. Computed as im2col then one GEMM.
template <class T>
Var<T, 3> conv1d(const Var<T, 3>& x, const Var<T, 3>& weight, const std::type_identity_t<Var<T, 1>>* bias,
                 index_t stride, index_t pad) {
  const auto ex = x.extents(), ew = weight.extents();
  const index_t N = ex[0], L = ex[1], Cin = ex[2], Cout = ew[0], K = ew[2];
  if (ew[1] != Cin)
    throw shape_error("samor::conv1d: input " + shape_string(ex) + " (N, L, Cin) and weight " + shape_string(ew) +
                      " (Cout, Cin, K) disagree on Cin");
  if (stride < 1 || pad < 0 || L + 2 * pad < K)
    throw shape_error("samor::conv1d: stride " + std::to_string(stride) + ", padding " + std::to_string(pad) +
                      " and kernel " + std::to_string(K) + " do not fit length " + std::to_string(L));
  if (bias && bias->extents()[0] != Cout) throw shape_error("samor::conv1d: bias must have Cout elements");
  const index_t Lout = detail::conv_out_length(L, K, stride, pad);
  const auto xin = contiguous(x);
  // cols: (N * Lout, Cin * K), column ci * K + kk = x[n, t * stride + kk - pad, ci]
  Tensor<T, dynamic_shape<2>> cols({N * Lout, Cin * K}, uninitialized);  // every element written below
  {
    const T* xp = xin.value().data();
    T* cp = cols.data();
    detail::run_chunks(N * Lout, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / Lout, t = r % Lout;
        T* crow = cp + r * Cin * K;
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t s = t * stride + kk - pad;
          const T* src = (s >= 0 && s < L) ? xp + (n * L + s) * Cin : nullptr;
          for (index_t ci = 0; ci < Cin; ++ci) crow[ci * K + kk] = src ? src[ci] : T(0);
        }
      }
    });
  }
  const bool rg = x.requires_grad() || weight.requires_grad() || (bias && bias->requires_grad());
  auto out = x.tape().template make<3>({N, Lout, Cout}, rg);
  const auto w2 = reshape(contiguous(weight), extents_t<2>{Cout, Cin * K});
  {
    auto y2 = reshape(out.value(), extents_t<2>{N * Lout, Cout});
    y2 = matmul(cols, transpose(w2.value()));
    if (bias) y2 += bias->value();
  }
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [xin, w2, b, has_bias, out, cols = std::move(cols), N, L, Cin, K, Lout, stride, pad, Cout] {
    const auto g2 = reshape(out.grad(), extents_t<2>{N * Lout, Cout});
    if (w2.requires_grad()) detail::add_grad(w2, matmul(transpose(g2), cols));
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(g2, 0));
    if (xin.requires_grad()) {
      const Tensor<T, dynamic_shape<2>> dcols = matmul(g2, w2.value());  // (N * Lout, Cin * K)
      T* dx = xin.grad().data();
      const T* dc = dcols.data();
      // col2im: each input row gathers from the output rows that read it (no write races).
      detail::run_chunks(N * L, 8, [&](index_t r0, index_t r1, int) {
        for (index_t r = r0; r < r1; ++r) {
          const index_t n = r / L, s = r % L;
          T* dxr = dx + r * Cin;
          for (index_t kk = 0; kk < K; ++kk) {
            const index_t num = s + pad - kk;  // = t * stride
            if (num < 0 || num % stride) continue;
            const index_t t = num / stride;
            if (t >= Lout) continue;
            const T* crow = dc + (n * Lout + t) * Cin * K;
            for (index_t ci = 0; ci < Cin; ++ci) dxr[ci] += crow[ci * K + kk];
          }
        }
      });
    }
  });
  return out;
}

/// Transposed temporal convolution, channels-last: x (N, L, Cin), weight (Cin, Cout, K)
/// in PyTorch's layout, bias (Cout) or null -> (N, Lout, Cout) with
/// Lout = (L - 1) stride - 2 pad + K.
template <class T>
Var<T, 3> conv_transpose1d(const Var<T, 3>& x, const Var<T, 3>& weight, const std::type_identity_t<Var<T, 1>>* bias,
                           index_t stride, index_t pad) {
  const auto ex = x.extents(), ew = weight.extents();
  const index_t N = ex[0], L = ex[1], Cin = ex[2], Cout = ew[1], K = ew[2];
  if (ew[0] != Cin)
    throw shape_error("samor::conv_transpose1d: input " + shape_string(ex) + " (N, L, Cin) and weight " +
                      shape_string(ew) + " (Cin, Cout, K) disagree on Cin");
  const index_t Lout = (L - 1) * stride - 2 * pad + K;
  if (stride < 1 || pad < 0 || Lout < 1)
    throw shape_error("samor::conv_transpose1d: stride " + std::to_string(stride) + ", padding " +
                      std::to_string(pad) + " and kernel " + std::to_string(K) + " give no output for length " +
                      std::to_string(L));
  if (bias && bias->extents()[0] != Cout) throw shape_error("samor::conv_transpose1d: bias must have Cout elements");
  const auto xin = contiguous(x);
  const auto x2 = reshape(xin, extents_t<2>{N * L, Cin});
  const auto w2 = reshape(contiguous(weight), extents_t<2>{Cin, Cout * K});
  // ycol: (N * L, Cout * K), column co * K + kk contributes to out[n, t * stride + kk - pad, co]
  const Tensor<T, dynamic_shape<2>> ycol = matmul(x2.value(), w2.value());
  const bool rg = x.requires_grad() || weight.requires_grad() || (bias && bias->requires_grad());
  auto out = x.tape().template make<3>({N, Lout, Cout}, rg);
  {
    T* yp = out.value().data();
    const T* yc = ycol.data();
    const T* bp = bias ? bias->value().data() : nullptr;
    detail::run_chunks(N * Lout, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / Lout, o = r % Lout;
        T* yr = yp + r * Cout;
        for (index_t co = 0; co < Cout; ++co) yr[co] = bp ? bp[co] : T(0);
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t num = o + pad - kk;  // = t * stride
          if (num < 0 || num % stride) continue;
          const index_t t = num / stride;
          if (t >= L) continue;
          const T* crow = yc + (n * L + t) * Cout * K;
          for (index_t co = 0; co < Cout; ++co) yr[co] += crow[co * K + kk];
        }
      }
    });
  }
  const Var<T, 1> b = bias ? *bias : Var<T, 1>();
  const bool has_bias = bias != nullptr;
  out.tape().set_backward(out.id(), [x2, w2, b, has_bias, out, N, L, K, Lout, stride, pad, Cout] {
    const T* g = out.grad().data();
    if (has_bias && b.requires_grad()) detail::add_grad(b, sum(reshape(out.grad(), extents_t<2>{N * Lout, Cout}), 0));
    if (!x2.requires_grad() && !w2.requires_grad()) return;
    Tensor<T, dynamic_shape<2>> dycol({N * L, Cout * K}, uninitialized);  // every element gathered below
    T* dc = dycol.data();
    detail::run_chunks(N * L, 8, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const index_t n = r / L, t = r % L;
        T* crow = dc + r * Cout * K;
        for (index_t kk = 0; kk < K; ++kk) {
          const index_t o = t * stride + kk - pad;
          const T* gr = (o >= 0 && o < Lout) ? g + (n * Lout + o) * Cout : nullptr;
          for (index_t co = 0; co < Cout; ++co) crow[co * K + kk] = gr ? gr[co] : T(0);
        }
      }
    });
    if (x2.requires_grad()) detail::add_grad(x2, matmul(dycol, transpose(w2.value())));
    if (w2.requires_grad()) detail::add_grad(w2, matmul(transpose(x2.value()), dycol));
  });
  return out;
}

}  // namespace samor
// ---- end samor/autograd/convolution_ops.hpp ----
// ---- begin samor/autograd/dropout_ops.hpp ----
// Inverted dropout as a differentiable op.

#include <cstddef>
#include <string>


namespace samor {

/// Inverted dropout: zeroes each element with probability p and scales the rest by
/// 1 / (1 - p). Identity when p == 0 or `training` is false.
template <class T, std::size_t R>
Var<T, R> dropout(const Var<T, R>& x, T p, Rng& rng, bool training = true) {
  if (p < T(0) || p >= T(1)) throw error("samor::dropout: p must be in [0, 1), got " + std::to_string(p));
  if (!training || p == T(0)) return x;
  Tensor<T, dynamic_shape<R>> mask(x.extents());
  const T keep = T(1) / (T(1) - p);
  for (index_t i = 0; i < mask.size(); ++i) mask.data()[i] = rng.uniform() < static_cast<double>(p) ? T(0) : keep;
  auto out = x.tape().template make<R>(x.extents(), x.requires_grad());
  out.value() = x.value() * mask;
  out.tape().set_backward(out.id(), [x, out, mask = std::move(mask)] { detail::add_grad(x, out.grad() * mask); });
  return out;
}

}  // namespace samor
// ---- end samor/autograd/dropout_ops.hpp ----
// ---- begin samor/autograd/embedding_ops.hpp ----
// Mean of bags of table rows (PyTorch's EmbeddingBag, mode "mean") as a differentiable op.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>


namespace samor {

/// Mean of bags of table rows (PyTorch's EmbeddingBag, mode "mean"): bag i is the rows
/// weight[indices[offsets[i] .. offsets[i + 1])]; weight (N, d), indices (M), offsets
/// (bags + 1) non-decreasing from 0 to M -> (bags, d). An empty bag gives zeros. The
/// backward rule scatter-adds into the picked rows.
template <class T>
Var<T, 2> embedding_bag_mean(const Var<T, 2>& weight, const std::vector<index_t>& indices,
                             const std::vector<index_t>& offsets) {
  const index_t N = weight.extents()[0], d = weight.extents()[1];
  if (offsets.empty() || offsets.front() != 0 || offsets.back() != static_cast<index_t>(indices.size()))
    throw shape_error("samor::embedding_bag_mean: offsets must run from 0 to the " + std::to_string(indices.size()) +
                      " indices");
  for (std::size_t i = 1; i < offsets.size(); ++i)
    if (offsets[i] < offsets[i - 1]) throw shape_error("samor::embedding_bag_mean: offsets must not decrease");
  for (index_t id : indices)
    if (id < 0 || id >= N)
      throw shape_error("samor::embedding_bag_mean: index " + std::to_string(id) + " is out of range for " +
                        std::to_string(N) + " rows");
  const index_t bags = static_cast<index_t>(offsets.size()) - 1;
  const auto wc = contiguous(weight);
  auto out = weight.tape().template make<2>({bags, d}, weight.requires_grad());
  T* o = out.value().data();
  const T* w = wc.value().data();
  for (index_t b = 0; b < bags; ++b) {
    T* row = o + b * d;
    std::fill(row, row + d, T(0));
    const index_t lo = offsets[static_cast<std::size_t>(b)], hi = offsets[static_cast<std::size_t>(b + 1)];
    for (index_t m = lo; m < hi; ++m) {
      const T* src = w + indices[static_cast<std::size_t>(m)] * d;
      for (index_t c = 0; c < d; ++c) row[c] += src[c];
    }
    if (hi > lo)
      for (index_t c = 0; c < d; ++c) row[c] /= static_cast<T>(hi - lo);
  }
  out.tape().set_backward(out.id(), [wc, out, indices, offsets, bags, d] {
    const auto gc = out.grad();  // contiguous: a fresh node
    T* gw = wc.grad().data();
    for (index_t b = 0; b < bags; ++b) {
      const index_t lo = offsets[static_cast<std::size_t>(b)], hi = offsets[static_cast<std::size_t>(b + 1)];
      if (hi == lo) continue;
      const T inv = T(1) / static_cast<T>(hi - lo);
      const T* g = gc.data() + b * d;
      for (index_t m = lo; m < hi; ++m) {
        T* dst = gw + indices[static_cast<std::size_t>(m)] * d;
        for (index_t c = 0; c < d; ++c) dst[c] += g[c] * inv;
      }
    }
  });
  return out;
}

}  // namespace samor
// ---- end samor/autograd/embedding_ops.hpp ----
// ---- begin samor/autograd/loss_ops.hpp ----
// Losses as differentiable ops: MSE, Smooth-L1, cross-entropy with an ignore index (a fused
// log-softmax), and the masked mean. PyTorch's definitions (and default reductions) are the
// reference.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>


namespace samor {

/// Mean squared error over all elements.
template <class T, std::size_t R>
Var<T, 0> mse_loss(const Var<T, R>& pred, const Var<T, R>& target) {
  return mean(square(pred - target));
}

/// Smooth-L1 (Huber with beta) averaged over all elements:
/// 0.5 d^2 / beta where |d| < beta, |d| - 0.5 beta elsewhere.
template <class T, std::size_t R>
Var<T, 0> smooth_l1_loss(const Var<T, R>& pred, const Var<T, R>& target, T beta = T(1)) {
  if (pred.extents() != target.extents())
    throw shape_error("samor::smooth_l1_loss: shapes " + shape_string(pred.extents()) + " and " +
                      shape_string(target.extents()) + " differ");
  if (!(beta > T(0))) throw error("samor::smooth_l1_loss: beta must be > 0");
  const index_t n = pred.size();
  if (n == 0) throw shape_error("samor::smooth_l1_loss: empty input");
  const auto pc = contiguous(pred), tc = contiguous(target);
  const T* a = pc.value().data();
  const T* b = tc.value().data();
  T total = 0;
  for (index_t i = 0; i < n; ++i) {
    const T d = a[i] - b[i], ad = std::abs(d);
    total += ad < beta ? T(0.5) * d * d / beta : ad - T(0.5) * beta;
  }
  auto out = pred.tape().template make<0>({}, pred.requires_grad() || target.requires_grad());
  out.value()() = total / static_cast<T>(n);
  out.tape().set_backward(out.id(), [pc, tc, out, n, beta] {
    const T g = out.grad()() / static_cast<T>(n);
    const T* a = pc.value().data();
    const T* b = tc.value().data();
    T* ga = pc.requires_grad() ? pc.grad().data() : nullptr;
    T* gb = tc.requires_grad() ? tc.grad().data() : nullptr;
    for (index_t i = 0; i < n; ++i) {
      const T d = a[i] - b[i];
      const T dd = (std::abs(d) < beta ? d / beta : (d > 0 ? T(1) : T(-1))) * g;
      if (ga) ga[i] += dd;
      if (gb) gb[i] -= dd;
    }
  });
  return out;
}

/// Cross-entropy of logits (N, C) against class indices (N), averaged over the
/// targets that are not ignore_index (PyTorch's default reduction). All ignored:
/// the loss is 0.
template <class T>
Var<T, 0> cross_entropy(const Var<T, 2>& logits, const Tensor<index_t, dynamic_shape<1>>& targets,
                        index_t ignore_index = -100) {
  const index_t N = logits.extents()[0], C = logits.extents()[1];
  if (targets.extents()[0] != N)
    throw shape_error("samor::cross_entropy: " + std::to_string(targets.extents()[0]) + " targets for logits " +
                      shape_string(logits.extents()));
  index_t count = 0;
  for (index_t i = 0; i < N; ++i) {
    const index_t t = targets(i);
    if (t == ignore_index) continue;
    if (t < 0 || t >= C)
      throw shape_error("samor::cross_entropy: target " + std::to_string(t) + " at row " + std::to_string(i) +
                        " is out of range for " + std::to_string(C) + " classes");
    ++count;
  }
  const auto lc = contiguous(logits);
  Tensor<T, dynamic_shape<2>> logp = log_softmax(lc.value(), 1);  // (N, C)
  T total = 0;
  for (index_t i = 0; i < N; ++i)
    if (targets(i) != ignore_index) total -= logp(i, targets(i));
  auto out = logits.tape().template make<0>({}, logits.requires_grad());
  out.value()() = count ? total / static_cast<T>(count) : T(0);
  out.tape().set_backward(out.id(), [lc, out, logp = std::move(logp), targets, ignore_index, count, N, C] {
    if (!count) return;
    const T g = out.grad()() / static_cast<T>(count);
    T* gl = lc.grad().data();
    for (index_t i = 0; i < N; ++i) {
      const index_t t = targets(i);
      if (t == ignore_index) continue;
      T* row = gl + i * C;
      const T* lp = logp.data() + i * C;
      for (index_t c = 0; c < C; ++c) row[c] += g * (std::exp(lp[c]) - (c == t ? T(1) : T(0)));
    }
  });
  return out;
}

/// sum(x * mask) / sum(mask): the mean over the positions where mask is nonzero
/// (mask broadcasts to x; a weight mask works too). An all-zero mask gives 0.
template <class T, std::size_t R, class S>
Var<T, 0> masked_mean(const Var<T, R>& x, const Tensor<T, S>& mask) {
  const T denom = sum(mask);
  auto m = x.tape().input(mask);
  auto weighted = sum(x * m);
  if (denom == T(0)) return weighted * T(0);
  return weighted * (T(1) / denom);
}

}  // namespace samor
// ---- end samor/autograd/loss_ops.hpp ----
// ---- begin samor/autograd/normalization_ops.hpp ----
// Layer normalization (PyTorch's LayerNorm) as one fused differentiable op, its forward and
// backward rows side by side.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>


namespace samor {

/// Layer normalization over the last axis (PyTorch LayerNorm, biased variance):
/// y = (x - mean) / sqrt(var + eps) * gamma + beta. x (..., d), gamma and beta (d).
template <class T, std::size_t R>
Var<T, R> layer_norm(const Var<T, R>& x, const Var<T, 1>& gamma, const Var<T, 1>& beta, T eps = T(1e-5)) {
  const auto e = x.extents();
  const index_t d = e[R - 1];
  if (gamma.extents()[0] != d || beta.extents()[0] != d)
    throw shape_error("samor::layer_norm: input " + shape_string(e) + " needs gamma and beta of (" +
                      std::to_string(d) + ",), got " + shape_string(gamma.extents()) + " and " +
                      shape_string(beta.extents()));
  const index_t rows = d ? product(e) / d : 0;
  const auto xin = contiguous(x);
  const bool rg = x.requires_grad() || gamma.requires_grad() || beta.requires_grad();
  auto out = x.tape().template make<R>(e, rg);
  Tensor<T, dynamic_shape<1>> mean_r({rows}), rstd_r({rows});  // per row
  {
    const T* xp = xin.value().data();
    const T* gp = gamma.value().data();
    const T* bp = beta.value().data();
    T* yp = out.value().data();
    T* mp = mean_r.data();
    T* sp = rstd_r.data();
    detail::run_chunks(rows, 16, [&](index_t r0, index_t r1, int) {
      for (index_t r = r0; r < r1; ++r) {
        const T* xr = xp + r * d;
        const T m = detail::reduce_row<detail::SumReducer>(xr, d) / static_cast<T>(d);
        const T v = detail::centered_square_sum(xr, m, d) / static_cast<T>(d);
        const T rs = T(1) / std::sqrt(v + eps);
        mp[r] = m;
        sp[r] = rs;
        T* yr = yp + r * d;
        for (index_t j = 0; j < d; ++j) yr[j] = (xr[j] - m) * rs * gp[j] + bp[j];
      }
    });
  }
  out.tape().set_backward(out.id(), [xin, gamma, beta, out, mean_r = std::move(mean_r), rstd_r = std::move(rstd_r), rows, d] {
    const T* xp = xin.value().data();
    const T* gp = gamma.value().data();
    const T* dy = out.grad().data();
    // The first contribution to x's gradient is written, not added to a zero fill.
    // (Plain variables, not a structured binding: the chunk lambda below uses them, and
    // clang 14 cannot capture bindings.)
    const std::pair<T*, bool> dx_slot =
        xin.requires_grad() ? xin.tape().grad_for_update(xin.id()) : std::pair<T*, bool>{nullptr, false};
    T* const dx = dx_slot.first;
    const bool dx_fresh = dx_slot.second;
    const bool want_params = gamma.requires_grad() || beta.requires_grad();
    const int max_chunks = num_threads();
    std::vector<T> partial(want_params ? static_cast<std::size_t>(2 * d * max_chunks) : 0, T(0));
    const int chunks = detail::run_chunks(rows, 16, [&](index_t r0, index_t r1, int c) {
      T* pg = want_params ? partial.data() + 2 * d * c : nullptr;
      for (index_t r = r0; r < r1; ++r) {
        const T* xr = xp + r * d;
        const T* gr = dy + r * d;
        const T m = mean_r.data()[r], rs = rstd_r.data()[r];
        // mean(dxhat), mean(dxhat * xhat)
        auto [s1, s2] = detail::layer_norm_row_sums(xr, gr, gp, m, rs, d, pg, pg ? pg + d : nullptr);
        s1 /= static_cast<T>(d);
        s2 /= static_cast<T>(d);
        if (dx) {
          T* dr = dx + r * d;
          if (dx_fresh) {
            for (index_t j = 0; j < d; ++j) dr[j] = rs * (gr[j] * gp[j] - s1 - (xr[j] - m) * rs * s2);
          } else {
            for (index_t j = 0; j < d; ++j) dr[j] += rs * (gr[j] * gp[j] - s1 - (xr[j] - m) * rs * s2);
          }
        }
      }
    });
    if (want_params) {
      T* dg = gamma.requires_grad() ? gamma.grad().data() : nullptr;
      T* db = beta.requires_grad() ? beta.grad().data() : nullptr;
      for (int c = 0; c < chunks; ++c)
        for (index_t j = 0; j < d; ++j) {
          if (dg) dg[j] += partial[static_cast<std::size_t>(2 * d * c + j)];
          if (db) db[j] += partial[static_cast<std::size_t>(2 * d * c + d + j)];
        }
    }
  });
  return out;
}

}  // namespace samor
// ---- end samor/autograd/normalization_ops.hpp ----
// ---- end samor/autograd/nn_ops.hpp ----
// ---- end samor/autograd.hpp ----
// ---- begin samor/nn.hpp ----
// Neural-network modules as value types with named parameters.

// ---- begin samor/nn/parameters.hpp ----
// How modules expose their parameters: every module has
//   template <class F> void for_each_parameter(const std::string& prefix, F&& f)
// calling f(name, Parameter<T, R>&) for each parameter in a fixed order, with dotted
// names ("encoder.blocks.2.attn.in_proj.weight"). ParamRef flattens them for
// optimizers and checkpoints; their state is keyed by the index in this order.

#include <string>
#include <vector>


namespace samor::nn {

/// A parameter seen as flat arrays, with its name and extents.
template <class T>
struct ParamRef {
  std::string name;
  T* value = nullptr;
  T* grad = nullptr;
  std::vector<index_t> shape;
  index_t size = 0;
};

/// "prefix.name", or just name at the top level.
inline std::string join_name(const std::string& prefix, const std::string& name) {
  return prefix.empty() ? name : prefix + "." + name;
}

namespace detail {
// A ParamRef over a tensor's elements (grad: null for buffers).
template <class T, class X>
ParamRef<T> param_ref(const std::string& name, X& value, T* grad) {
  ParamRef<T> r;
  r.name = name;
  r.value = value.data();
  r.grad = grad;
  const auto e = value.extents();
  r.shape.assign(e.begin(), e.end());
  r.size = value.size();
  return r;
}
}  // namespace detail

/// Flat list of a module's parameters in its canonical order.
template <class T, class M>
std::vector<ParamRef<T>> parameters(M& module, const std::string& prefix = "") {
  std::vector<ParamRef<T>> out;
  module.for_each_parameter(prefix, [&](const std::string& name, auto& p) {
    out.push_back(detail::param_ref<T>(name, p.value, p.grad.data()));
  });
  return out;
}

/// Flat list of a module's buffers (non-trained state: f(name, Tensor&) through its
/// for_each_buffer), in its canonical order; grad is null.
template <class T, class M>
std::vector<ParamRef<T>> buffers(M& module, const std::string& prefix = "") {
  std::vector<ParamRef<T>> out;
  module.for_each_buffer(prefix, [&](const std::string& name, auto& tensor) {
    out.push_back(detail::param_ref<T>(name, tensor, static_cast<T*>(nullptr)));
  });
  return out;
}

/// Number of scalar parameters.
template <class T, class M>
index_t parameter_count(M& module) {
  index_t n = 0;
  for (const auto& p : parameters<T>(module)) n += p.size;
  return n;
}

/// Sets every gradient of the module to zero.
template <class M>
void zero_grad(M& module) {
  module.for_each_parameter("", [](const std::string&, auto& p) { p.zero_grad(); });
}

}  // namespace samor::nn
// ---- end samor/nn/parameters.hpp ----
// ---- begin samor/nn/layers.hpp ----
// The basic layers as value types: Linear, Embedding, LayerNorm, Dropout, Conv1d,
// ConvTranspose1d. Widths are template arguments (checked at compile time where two
// modules meet, see Sequential) or samor::dynamic with run-time sizes; one
// implementation serves both. Initialization follows PyTorch's defaults.

#include <cmath>
#include <string>


namespace samor::nn {

namespace detail {
template <class T, std::size_t R>
void init_uniform(Parameter<T, R>& p, Rng& rng, double bound) {
  fill_uniform(p.value, rng, -bound, bound);
  p.zero_grad();
}
inline index_t pick_width(index_t static_width, index_t runtime_width, const char* what) {
  if (static_width != dynamic) {
    if (runtime_width != dynamic && runtime_width != static_width)
      throw shape_error(std::string(what) + ": width " + std::to_string(runtime_width) +
                        " given for a module declared with width " + std::to_string(static_width));
    return static_width;
  }
  if (runtime_width < 1) throw shape_error(std::string(what) + ": a dynamic width must be given and >= 1");
  return runtime_width;
}
}  // namespace detail

/// y = x W^T + b over the last axis. weight (Out, In), bias (Out).
template <class T, index_t In = dynamic, index_t Out = dynamic>
struct Linear {
  static constexpr index_t in_features_static = In;
  static constexpr index_t out_features_static = Out;

  Parameter<T, 2> weight;  // (out, in)
  Parameter<T, 1> bias;    // (out), empty when there is no bias
  bool has_bias = true;

  /// PyTorch's default init: U(-1/sqrt(in), 1/sqrt(in)) for weight and bias.
  explicit Linear(Rng& rng, index_t in = In, index_t out = Out, bool with_bias = true) : has_bias(with_bias) {
    const index_t i = detail::pick_width(In, in, "samor::nn::Linear (in)");
    const index_t o = detail::pick_width(Out, out, "samor::nn::Linear (out)");
    weight = Parameter<T, 2>({o, i});
    bias = Parameter<T, 1>({with_bias ? o : 0});
    const double bound = 1.0 / std::sqrt(static_cast<double>(i));
    detail::init_uniform(weight, rng, bound);
    if (with_bias) detail::init_uniform(bias, rng, bound);
  }
  index_t in_features() const { return weight.value.extents()[1]; }
  index_t out_features() const { return weight.value.extents()[0]; }

  template <std::size_t R>
  Var<T, R> operator()(Tape<T>& tape, const Var<T, R>& x) {
    auto w = tape.parameter(weight);
    if (!has_bias) return linear(x, w, nullptr);
    auto b = tape.parameter(bias);
    return linear(x, w, &b);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
    if (has_bias) f(join_name(prefix, "bias"), bias);
  }
};

/// Rows of a (count, dim) table picked by index; N(0, 1) init as in PyTorch.
template <class T>
struct Embedding {
  Parameter<T, 2> weight;  // (count, dim)

  Embedding(Rng& rng, index_t count, index_t dim) : weight({count, dim}) {
    fill_normal(weight.value, rng);
    weight.zero_grad();
  }
  /// indices (N) -> (N, dim)
  Var<T, 2> operator()(Tape<T>& tape, const Tensor<index_t, dynamic_shape<1>>& indices) {
    return index_select(tape.parameter(weight), 0, indices);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
  }
};

/// Layer normalization over the last axis: gamma = 1, beta = 0 at init.
template <class T, index_t D = dynamic>
struct LayerNorm {
  static constexpr index_t in_features_static = D;
  static constexpr index_t out_features_static = D;
  Parameter<T, 1> weight;  // gamma (d)
  Parameter<T, 1> bias;    // beta (d)
  T eps = T(1e-5);

  explicit LayerNorm(index_t d = D, T epsilon = T(1e-5)) : eps(epsilon) {
    const index_t n = detail::pick_width(D, d, "samor::nn::LayerNorm");
    weight = Parameter<T, 1>({n});
    bias = Parameter<T, 1>({n});
    weight.value.fill(T(1));
  }
  template <std::size_t R>
  Var<T, R> operator()(Tape<T>& tape, const Var<T, R>& x) {
    return layer_norm(x, tape.parameter(weight), tape.parameter(bias), eps);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
    f(join_name(prefix, "bias"), bias);
  }
};

/// Inverted dropout with its own seeded generator; identity when not training.
template <class T>
struct Dropout {
  T p = T(0);
  Rng rng;
  // Data-parallel: rows of the leading dimension that other processes of the job hold before
  // and after this process's rows. Their draws are made and left unused, so every process's
  // generator stays in step and the masks are those of one process with the whole batch.
  index_t rows_before = 0, rows_after = 0;
  explicit Dropout(T prob = T(0), std::uint64_t seed = 0) : p(prob), rng(seed) {}
  template <std::size_t R>
  Var<T, R> operator()(Tape<T>&, const Var<T, R>& x, bool training) {
    if (!training || p == T(0) || (rows_before == 0 && rows_after == 0)) return dropout(x, p, rng, training);
    const index_t per_row = x.extents()[0] > 0 ? x.size() / x.extents()[0] : 0;
    for (index_t i = 0; i < rows_before * per_row; ++i) rng.uniform();
    auto out = dropout(x, p, rng, training);
    for (index_t i = 0; i < rows_after * per_row; ++i) rng.uniform();
    return out;
  }
  template <class F>
  void for_each_parameter(const std::string&, F&&) {}
};

/// Temporal convolution, channels-last (N, L, Cin) -> (N, Lout, Cout); weight in
/// PyTorch's (Cout, Cin, K) layout, U(-1/sqrt(Cin K), 1/sqrt(Cin K)) init.
template <class T>
struct Conv1d {
  Parameter<T, 3> weight;  // (cout, cin, k)
  Parameter<T, 1> bias;    // (cout)
  index_t stride = 1, padding = 0;

  Conv1d(Rng& rng, index_t cin, index_t cout, index_t kernel, index_t stride_ = 1, index_t padding_ = 0)
      : weight({cout, cin, kernel}), bias({cout}), stride(stride_), padding(padding_) {
    const double bound = 1.0 / std::sqrt(static_cast<double>(cin * kernel));
    detail::init_uniform(weight, rng, bound);
    detail::init_uniform(bias, rng, bound);
  }
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& x) {
    auto b = tape.parameter(bias);
    return conv1d(x, tape.parameter(weight), &b, stride, padding);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
    f(join_name(prefix, "bias"), bias);
  }
};

/// Transposed temporal convolution, channels-last; weight (Cin, Cout, K) as PyTorch,
/// U(-1/sqrt(Cout K), 1/sqrt(Cout K)) init.
template <class T>
struct ConvTranspose1d {
  Parameter<T, 3> weight;  // (cin, cout, k)
  Parameter<T, 1> bias;    // (cout)
  index_t stride = 1, padding = 0;

  ConvTranspose1d(Rng& rng, index_t cin, index_t cout, index_t kernel, index_t stride_ = 1, index_t padding_ = 0)
      : weight({cin, cout, kernel}), bias({cout}), stride(stride_), padding(padding_) {
    const double bound = 1.0 / std::sqrt(static_cast<double>(cout * kernel));
    detail::init_uniform(weight, rng, bound);
    detail::init_uniform(bias, rng, bound);
  }
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& x) {
    auto b = tape.parameter(bias);
    return conv_transpose1d(x, tape.parameter(weight), &b, stride, padding);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
    f(join_name(prefix, "bias"), bias);
  }
};

}  // namespace samor::nn
// ---- end samor/nn/layers.hpp ----
// ---- begin samor/nn/attention.hpp ----
// MultiHeadAttention and the pre-LayerNorm TransformerBlock.
//
// MultiHeadAttention keeps PyTorch's nn.MultiheadAttention layout: one packed input
// projection in_proj (3d, d) + bias (3d) whose rows are [q; k; v], and out_proj.
// Self-attention projects all three with one GEMM. An additive per-head bias
// (H, Lq, Lk), or grouped (G, H, Lq, Lk) (one per group of B / G batch items: a graph
// bias per skeleton, shared by its frames), and a key padding mask (B, Lk)
// (nonzero = padded) are optional.

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>


namespace samor::nn {

/// An optional attention bias: nothing, (H, Lq, Lk) for every batch item, or grouped
/// (G, H, Lq, Lk) (see attention_probs). Converts implicitly from the pointers.
template <class T>
class AttentionBias {
 public:
  AttentionBias(std::nullptr_t = nullptr) {}
  AttentionBias(const Var<T, 3>* b) {
    if (b) set(unsqueeze(*b, 0));
  }
  AttentionBias(const Var<T, 4>* b) {
    if (b) set(*b);
  }
  /// The bias as (G, H, Lq, Lk), or null.
  const Var<T, 4>* get() const noexcept { return present_ ? &bias_ : nullptr; }

 private:
  void set(const Var<T, 4>& b) {
    bias_ = b;
    present_ = true;
  }
  Var<T, 4> bias_;
  bool present_ = false;
};

/// Options of MultiHeadAttention.
struct AttentionOptions {
  index_t d_model = 128;
  index_t heads = 4;
};

template <class T>
struct MultiHeadAttention {
  index_t d = 0, heads = 0;
  Parameter<T, 2> in_proj_weight;  // (3d, d): rows [q; k; v]
  Parameter<T, 1> in_proj_bias;    // (3d)
  Linear<T> out_proj;              // (d, d)

  MultiHeadAttention(Rng& rng, AttentionOptions o)
      : d(o.d_model), heads(o.heads), in_proj_weight({3 * o.d_model, o.d_model}), in_proj_bias({3 * o.d_model}),
        out_proj(rng, o.d_model, o.d_model) {
    if (o.heads < 1 || o.d_model % o.heads)
      throw shape_error("samor::nn::MultiHeadAttention: d_model " + std::to_string(o.d_model) +
                        " is not divisible by heads " + std::to_string(o.heads));
    // Xavier-uniform as PyTorch for in_proj, zero biases.
    const double bound = std::sqrt(6.0 / static_cast<double>(o.d_model + 3 * o.d_model));
    fill_uniform(in_proj_weight.value, rng, -bound, bound);
    in_proj_weight.zero_grad();
    out_proj.bias.value.fill(T(0));
  }

  /// Self-attention: x (B, L, d) -> (B, L, d).
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& x, const AttentionBias<T>& bias = {},
                       const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                       Var<T, 4>* probs = nullptr) {
    check_width(x, "input");
    auto w = tape.parameter(in_proj_weight);
    auto b = tape.parameter(in_proj_bias);
    auto qkv = linear(x, w, &b);  // (B, L, 3d)
    return attend(tape, heads_of(slice(qkv, 2, 0, d)), heads_of(slice(qkv, 2, d, 2 * d)),
                  heads_of(slice(qkv, 2, 2 * d, 3 * d)), bias, key_padding_mask, probs);
  }

  /// Cross-attention: query (B, Lq, d) attends to memory (B, Lk, d) -> (B, Lq, d).
  Var<T, 3> cross(Tape<T>& tape, const Var<T, 3>& query, const Var<T, 3>& memory, const AttentionBias<T>& bias = {},
                  const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                  Var<T, 4>* probs = nullptr) {
    check_width(query, "query");
    check_width(memory, "memory");
    auto w = tape.parameter(in_proj_weight);
    auto b = tape.parameter(in_proj_bias);
    auto wq = slice(w, 0, 0, d);
    auto bq = slice(b, 0, 0, d);
    auto wkv = slice(w, 0, d, 3 * d);
    auto bkv = slice(b, 0, d, 3 * d);
    auto q = linear(query, wq, &bq);     // (B, Lq, d)
    auto kv = linear(memory, wkv, &bkv);  // (B, Lk, 2d)
    return attend(tape, heads_of(q), heads_of(slice(kv, 2, 0, d)), heads_of(slice(kv, 2, d, 2 * d)), bias,
                  key_padding_mask, probs);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "in_proj_weight"), in_proj_weight);
    f(join_name(prefix, "in_proj_bias"), in_proj_bias);
    out_proj.for_each_parameter(join_name(prefix, "out_proj"), f);
  }

 private:
  void check_width(const Var<T, 3>& x, const char* what) const {
    if (x.extents()[2] != d)
      throw shape_error(std::string("samor::nn::MultiHeadAttention: ") + what + " " + shape_string(x.extents()) +
                        " must end in d_model = " + std::to_string(d));
  }
  // (B, L, d) -> (B, H, L, dh) as a strided view.
  Var<T, 4> heads_of(const Var<T, 3>& x) const {
    return permute(split_axis(x, 2, d / heads), extents_t<4>{0, 2, 1, 3});  // no copy
  }
  Var<T, 3> attend(Tape<T>& tape, const Var<T, 4>& q, const Var<T, 4>& k, const Var<T, 4>& v,
                   const AttentionBias<T>& bias, const Tensor<std::uint8_t, dynamic_shape<2>>* mask,
                   Var<T, 4>* probs) {
    return out_proj(tape, attention_merged(q, k, v, bias.get(), mask, probs));  // (B, Lq, d): heads side by side
  }
};

/// Options of TransformerBlock.
struct BlockOptions {
  index_t d_model = 128;
  index_t heads = 4;
  index_t ff_mult = 4;
  double dropout = 0.0;
};

/// Pre-LayerNorm block: x + attn(ln1(x)), then + ff(ln2(x)) with ff = Linear, GELU, Linear.
template <class T>
struct TransformerBlock {
  LayerNorm<T> ln1, ln2;
  MultiHeadAttention<T> attn;
  Linear<T> ff1, ff2;
  Dropout<T> drop;

  TransformerBlock(Rng& rng, BlockOptions o)
      : ln1(o.d_model), ln2(o.d_model), attn(rng, {o.d_model, o.heads}), ff1(rng, o.d_model, o.ff_mult * o.d_model),
        ff2(rng, o.ff_mult * o.d_model, o.d_model), drop(static_cast<T>(o.dropout), rng.next()) {}

  /// x (B, L, d) -> (B, L, d); bias (H, L, L) or (G, H, L, L) and the key padding mask (B, L)
  /// go to attention.
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& x, const AttentionBias<T>& bias = {},
                       const Tensor<std::uint8_t, dynamic_shape<2>>* key_padding_mask = nullptr,
                       bool training = false) {
    auto h = x + drop(tape, attn(tape, ln1(tape, x), bias, key_padding_mask), training);
    auto f = ff2(tape, gelu(ff1(tape, ln2(tape, h))));
    return h + drop(tape, f, training);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    ln1.for_each_parameter(join_name(prefix, "ln1"), f);
    attn.for_each_parameter(join_name(prefix, "attn"), f);
    ln2.for_each_parameter(join_name(prefix, "ln2"), f);
    ff1.for_each_parameter(join_name(prefix, "ff1"), f);
    ff2.for_each_parameter(join_name(prefix, "ff2"), f);
  }
};

}  // namespace samor::nn
// ---- end samor/nn/attention.hpp ----
// ---- begin samor/nn/sequential.hpp ----
// Sequential<M...>: modules applied in order. Where neighbours declare static widths
// (Linear<T, 128, 512> then Linear<T, 512, 10>), a mismatch is a compile error.

#include <string>
#include <tuple>


namespace samor::nn {

namespace detail {
template <class M>
constexpr index_t static_in() {
  if constexpr (requires { M::in_features_static; }) return M::in_features_static;
  else return dynamic;
}
template <class M>
constexpr index_t static_out() {
  if constexpr (requires { M::out_features_static; }) return M::out_features_static;
  else return dynamic;
}
template <class A, class B>
constexpr bool widths_chain() {
  return static_out<A>() == dynamic || static_in<B>() == dynamic || static_out<A>() == static_in<B>();
}
template <class... M>
struct chain_ok;
template <class A>
struct chain_ok<A> : std::true_type {};
template <class A, class B, class... Rest>
struct chain_ok<A, B, Rest...> : std::bool_constant<widths_chain<A, B>() && chain_ok<B, Rest...>::value> {};
}  // namespace detail

/// Modules applied one after another; module i is named "<prefix>.<i>".
template <class... M>
struct Sequential {
  static_assert(sizeof...(M) > 0, "samor::nn::Sequential: give at least one module");
  static_assert(detail::chain_ok<M...>::value,
                "samor::nn::Sequential: a module's static output width differs from the next one's input width");
  std::tuple<M...> modules;

  explicit Sequential(M... m) : modules(std::move(m)...) {}

  template <class Tape, class X>
  auto operator()(Tape& tape, const X& x) {
    return apply<0>(tape, x);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    visit<0>(prefix, f);
  }

 private:
  template <std::size_t I, class Tape, class X>
  auto apply(Tape& tape, const X& x) {
    auto y = std::get<I>(modules)(tape, x);
    if constexpr (I + 1 < sizeof...(M)) return apply<I + 1>(tape, y);
    else return y;
  }
  template <std::size_t I, class F>
  void visit(const std::string& prefix, F& f) {
    std::get<I>(modules).for_each_parameter(join_name(prefix, std::to_string(I)), f);
    if constexpr (I + 1 < sizeof...(M)) visit<I + 1>(prefix, f);
  }
};

/// A module wrapping a parameter-free function of one Var (GELU, ReLU ...).
template <class F>
struct Lambda {
  F fn;
  template <class Tape, class X>
  auto operator()(Tape&, const X& x) {
    return fn(x);
  }
  template <class G>
  void for_each_parameter(const std::string&, G&&) {}
};
template <class F>
Lambda(F) -> Lambda<F>;

}  // namespace samor::nn
// ---- end samor/nn/sequential.hpp ----
// ---- end samor/nn.hpp ----
// ---- begin samor/optim.hpp ----
// Optimizers, gradient clipping and learning-rate schedules.

// ---- begin samor/optim/adam.hpp ----
// Adam and AdamW with bias correction, following torch.optim.Adam / AdamW
// (the same order of operations, so one step matches PyTorch to float rounding).
// State is keyed by the parameter's index in the module's canonical order, never by
// address: rebuilding the model or loading a checkpoint keeps the state attached.

#include <cmath>
#include <string>
#include <vector>


namespace samor::optim {

/// Hyper-parameters of Adam / AdamW.
struct AdamOptions {
  double lr = 1e-3;
  double beta1 = 0.9;
  double beta2 = 0.999;
  double eps = 1e-8;
  double weight_decay = 0.0;
  /// true: AdamW (decoupled decay p -= lr wd p); false: Adam (L2 term added to the gradient).
  bool decoupled_weight_decay = false;
};

/// Adam (or AdamW) over a fixed list of parameters.
template <class T>
class Adam {
 public:
  explicit Adam(AdamOptions o = {}) : opt_(o) {}

  AdamOptions& options() noexcept { return opt_; }
  const AdamOptions& options() const noexcept { return opt_; }
  /// Steps taken so far (PyTorch's `step` state).
  long long steps() const noexcept { return step_; }

  /// One update of every parameter from its gradient. The list must be the same
  /// (same count and sizes, in the same order) at every call.
  void step(const std::vector<nn::ParamRef<T>>& params) {
    ensure_state(params);
    ++step_;
    const double bc1 = 1.0 - std::pow(opt_.beta1, static_cast<double>(step_));
    const double bc2 = 1.0 - std::pow(opt_.beta2, static_cast<double>(step_));
    const T lr = static_cast<T>(opt_.lr), b1 = static_cast<T>(opt_.beta1), b2 = static_cast<T>(opt_.beta2);
    const T eps = static_cast<T>(opt_.eps), wd = static_cast<T>(opt_.weight_decay);
    const T step_size = static_cast<T>(opt_.lr / bc1);
    const T sqrt_bc2 = static_cast<T>(std::sqrt(bc2));
    for (std::size_t i = 0; i < params.size(); ++i) {
      const auto& p = params[i];
      T* w = p.value;
      const T* g = p.grad;
      T* m = m_[i].data();
      T* v = v_[i].data();
      const bool decoupled = opt_.decoupled_weight_decay;
      for (index_t j = 0; j < p.size; ++j) {
        T gj = g[j];
        if (wd != T(0)) {
          if (decoupled)
            w[j] *= T(1) - lr * wd;
          else
            gj += wd * w[j];
        }
        m[j] = m[j] * b1 + (T(1) - b1) * gj;  // torch: exp_avg.lerp_(grad, 1 - beta1)
        v[j] = v[j] * b2 + (T(1) - b2) * gj * gj;
        const T denom = std::sqrt(v[j]) / sqrt_bc2 + eps;
        w[j] -= step_size * (m[j] / denom);
      }
    }
  }

  /// The first and second moments of parameter i (its size), for checkpoints.
  AlignedBuffer<T>& first_moment(std::size_t i) { return at(m_, i); }
  AlignedBuffer<T>& second_moment(std::size_t i) { return at(v_, i); }
  std::size_t state_size() const noexcept { return m_.size(); }
  /// Restores the step count (with moments set through first/second_moment).
  void set_steps(long long s) {
    if (s < 0) throw error("samor::optim::Adam: negative step count");
    step_ = s;
  }
  /// Allocates zeroed state for the parameters if there is none yet; checks sizes otherwise.
  void ensure_state(const std::vector<nn::ParamRef<T>>& params) {
    if (m_.empty()) {
      for (const auto& p : params) {
        m_.emplace_back(p.size);
        v_.emplace_back(p.size);
      }
      return;
    }
    if (m_.size() != params.size())
      throw error("samor::optim::Adam: state for " + std::to_string(m_.size()) + " parameters, given " +
                  std::to_string(params.size()));
    for (std::size_t i = 0; i < params.size(); ++i)
      if (m_[i].size() != params[i].size)
        throw error("samor::optim::Adam: parameter " + std::to_string(i) + " ('" + params[i].name + "') has " +
                    std::to_string(params[i].size) + " elements but its state has " + std::to_string(m_[i].size()));
  }

 private:
  AlignedBuffer<T>& at(std::vector<AlignedBuffer<T>>& s, std::size_t i) {
    if (i >= s.size()) throw error("samor::optim::Adam: no state for parameter " + std::to_string(i));
    return s[i];
  }
  AdamOptions opt_;
  long long step_ = 0;
  std::vector<AlignedBuffer<T>> m_, v_;
};

/// AdamW: Adam with decoupled weight decay (default 0.01, as torch.optim.AdamW).
template <class T>
Adam<T> adamw(AdamOptions o = {.lr = 1e-3, .beta1 = 0.9, .beta2 = 0.999, .eps = 1e-8, .weight_decay = 0.01,
                               .decoupled_weight_decay = true}) {
  o.decoupled_weight_decay = true;
  return Adam<T>(o);
}

}  // namespace samor::optim
// ---- end samor/optim/adam.hpp ----
// ---- begin samor/optim/schedule.hpp ----
// Gradient-norm clipping and learning-rate schedules.

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <map>
#include <string>
#include <numbers>
#include <vector>


namespace samor::optim {

/// Scales all gradients so that their global L2 norm is at most max_norm, as
/// torch.nn.utils.clip_grad_norm_ (factor max_norm / (norm + 1e-6)). Returns the norm
/// before clipping.
template <class T>
double clip_grad_norm(const std::vector<nn::ParamRef<T>>& params, double max_norm) {
  if (!(max_norm > 0)) throw error("samor::optim::clip_grad_norm: max_norm must be > 0");
  double total = 0;
  for (const auto& p : params)
    for (index_t j = 0; j < p.size; ++j) total += static_cast<double>(p.grad[j]) * static_cast<double>(p.grad[j]);
  const double norm = std::sqrt(total);
  const double coef = max_norm / (norm + 1e-6);
  if (coef < 1.0)
    for (const auto& p : params)
      for (index_t j = 0; j < p.size; ++j) p.grad[j] = static_cast<T>(p.grad[j] * coef);
  return norm;
}

/// Linear warmup from 0 to base over `warmup` steps, then cosine decay to min_lr at
/// `total` steps (and min_lr after).
inline double warmup_cosine(long long step, long long warmup, long long total, double base, double min_lr = 0.0) {
  if (warmup < 0 || total < 1) throw error("samor::optim::warmup_cosine: needs warmup >= 0 and total >= 1");
  if (step < warmup) return base * static_cast<double>(step + 1) / static_cast<double>(warmup + 1);
  if (step >= total) return min_lr;
  const double progress = static_cast<double>(step - warmup) / static_cast<double>(std::max<long long>(1, total - warmup));
  return min_lr + 0.5 * (base - min_lr) * (1.0 + std::cos(std::numbers::pi * progress));
}

/// How long a run is planned to be: a number of steps, a wall-time budget in seconds, or
/// neither (0, 0: the length is unknown). The learning rate anneals over whichever is given.
struct RunPlan {
  long long total_steps = 0;
  double time_budget = 0;  // seconds

  bool timed() const noexcept { return total_steps <= 0 && time_budget > 0; }
};

/// The learning rate of a planned run: linear warmup over `warmup` steps, then cosine decay
/// from base to min_lr over the plan. With a step plan this is warmup_cosine; with a time
/// budget the cosine follows `trained_seconds / time_budget` (the caller's clock, the seconds
/// trained so far in this and earlier processes), so a run given minutes anneals as one given
/// steps does; with neither the rate stays at base after warmup.
inline double planned_lr(const RunPlan& plan, long long step, double trained_seconds, long long warmup, double base,
                         double min_lr) {
  if (plan.total_steps > 0) return warmup_cosine(step, warmup, plan.total_steps, base, min_lr);
  const double ramp = step < warmup ? static_cast<double>(step + 1) / static_cast<double>(warmup) : 1.0;
  if (!(plan.time_budget > 0)) return base * ramp;
  const double progress = std::clamp(trained_seconds / plan.time_budget, 0.0, 1.0);
  return ramp * (min_lr + 0.5 * (base - min_lr) * (1.0 + std::cos(std::numbers::pi * progress)));
}

/// A resumed run's plan and clock from its checkpoint metadata (`PREFIX.total_steps`,
/// `PREFIX.time_budget`, `PREFIX.trained_seconds`, written by the trainers' save()): the clock
/// always; the step plan and time budget where the caller set none.
inline void restore_plan(const std::map<std::string, std::string>& metadata, const std::string& prefix, RunPlan& plan,
                         double& trained_seconds) {
  auto number = [&](const char* key) -> double {
    const auto it = metadata.find(prefix + "." + key);
    if (it == metadata.end()) return 0;
    const double v = std::strtod(it->second.c_str(), nullptr);
    return std::isfinite(v) && v > 0 ? v : 0;
  };
  trained_seconds = number("trained_seconds");
  if (plan.total_steps <= 0 && plan.time_budget <= 0) {
    plan.total_steps = static_cast<long long>(number("total_steps"));
    plan.time_budget = number("time_budget");
  }
}

/// base * gamma^(step / step_size): multiplies the rate by gamma every step_size steps.
inline double step_decay(long long step, long long step_size, double gamma, double base) {
  if (step_size < 1) throw error("samor::optim::step_decay: step_size must be >= 1");
  return base * std::pow(gamma, static_cast<double>(step / step_size));
}

}  // namespace samor::optim
// ---- end samor/optim/schedule.hpp ----
// ---- end samor/optim.hpp ----
// ---- begin samor/skeleton.hpp ----
// Skeletons and motion: the joint tree, rotations, forward kinematics.

// ---- begin samor/skeleton/rotation.hpp ----
// Small fixed-size rotation math in double: 3-vectors, 3x3 matrices, Euler angles in
// any axis order (as BVH channels give them), unit quaternions with slerp, and the
// continuous 6D representation (the first two columns of the matrix, Zhou et al. 2019).

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>

namespace samor {

using Vec3 = std::array<double, 3>;
/// Row-major 3x3 matrix: m[r][c].
using Mat3 = std::array<std::array<double, 3>, 3>;
/// Unit quaternion (w, x, y, z).
using Quat = std::array<double, 4>;

inline Vec3 operator+(const Vec3& a, const Vec3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }
inline Vec3 operator-(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
inline Vec3 operator*(const Vec3& a, double s) { return {a[0] * s, a[1] * s, a[2] * s}; }
inline double dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
inline double norm(const Vec3& a) { return std::sqrt(dot(a, a)); }

inline Mat3 identity3() { return {{{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}}; }
inline Mat3 operator*(const Mat3& a, const Mat3& b) {
  Mat3 r{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
  return r;
}
inline Vec3 operator*(const Mat3& m, const Vec3& v) {
  return {m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2], m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
          m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2]};
}
inline Mat3 transpose(const Mat3& m) {
  Mat3 r{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r[i][j] = m[j][i];
  return r;
}

inline double deg_to_rad(double d) { return d * std::numbers::pi / 180.0; }
inline double rad_to_deg(double r) { return r * 180.0 / std::numbers::pi; }

/// Rotation by `angle` radians about axis 0 (x), 1 (y) or 2 (z).
inline Mat3 axis_rotation(int axis, double angle) {
  const double c = std::cos(angle), s = std::sin(angle);
  switch (axis) {
    case 0: return {{{1, 0, 0}, {0, c, -s}, {0, s, c}}};
    case 1: return {{{c, 0, s}, {0, 1, 0}, {-s, 0, c}}};
    default: return {{{c, -s, 0}, {s, c, 0}, {0, 0, 1}}};
  }
}

/// R = R_{axes[0]}(a0) R_{axes[1]}(a1) R_{axes[2]}(a2), angles in degrees: the BVH
/// convention, where the channel order "Zrotation Xrotation Yrotation" means axes {2, 0, 1}.
inline Mat3 euler_to_matrix(const std::array<int, 3>& axes, const Vec3& degrees) {
  return axis_rotation(axes[0], deg_to_rad(degrees[0])) * axis_rotation(axes[1], deg_to_rad(degrees[1])) *
         axis_rotation(axes[2], deg_to_rad(degrees[2]));
}

/// Inverse of euler_to_matrix for any of the six orders of three distinct axes
/// (degrees; the middle angle in [-90, 90]).
inline Vec3 matrix_to_euler(const std::array<int, 3>& axes, const Mat3& m) {
  // For R = R_i(a) R_j(b) R_k(c) with (i, j, k) a permutation, sign = +1 for cyclic orders.
  const int i = axes[0], j = axes[1], k = axes[2];
  const double sign = ((j - i + 3) % 3 == 1) ? 1.0 : -1.0;
  const double sb = std::clamp(sign * m[i][k], -1.0, 1.0);
  const double b = std::asin(sb);
  double a, c;
  if (std::abs(sb) < 1.0 - 1e-12) {
    a = std::atan2(-sign * m[j][k], m[k][k]);
    c = std::atan2(-sign * m[i][j], m[i][i]);
  } else {  // gimbal lock: put everything into a
    a = std::atan2(sign * m[k][j], m[j][j]);
    c = 0.0;
  }
  return {rad_to_deg(a), rad_to_deg(b), rad_to_deg(c)};
}

/// Unit quaternion of a rotation matrix (Shepperd's method).
inline Quat matrix_to_quat(const Mat3& m) {
  const double tr = m[0][0] + m[1][1] + m[2][2];
  Quat q{};
  if (tr > 0) {
    const double s = std::sqrt(tr + 1.0) * 2;
    q = {0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s};
  } else if (m[0][0] > m[1][1] && m[0][0] > m[2][2]) {
    const double s = std::sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2;
    q = {(m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s};
  } else if (m[1][1] > m[2][2]) {
    const double s = std::sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2;
    q = {(m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s};
  } else {
    const double s = std::sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2;
    q = {(m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s};
  }
  const double n = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  for (auto& x : q) x /= n;
  return q;
}
inline Mat3 quat_to_matrix(const Quat& q) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  return {{{1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)},
           {2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)},
           {2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)}}};
}
/// Spherical interpolation from a (t = 0) to b (t = 1) along the shorter arc.
inline Quat slerp(const Quat& a, Quat b, double t) {
  double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
  if (d < 0) {
    d = -d;
    for (auto& x : b) x = -x;
  }
  Quat r{};
  if (d > 0.9995) {
    for (int i = 0; i < 4; ++i) r[i] = a[i] + t * (b[i] - a[i]);
  } else {
    const double th = std::acos(d), s = std::sin(th);
    const double wa = std::sin((1 - t) * th) / s, wb = std::sin(t * th) / s;
    for (int i = 0; i < 4; ++i) r[i] = wa * a[i] + wb * b[i];
  }
  const double n = std::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]);
  for (auto& x : r) x /= n;
  return r;
}

/// The 6D representation: first two columns of m, (m00, m10, m20, m01, m11, m21).
inline std::array<double, 6> matrix_to_6d(const Mat3& m) {
  return {m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1]};
}
/// Gram-Schmidt back to a rotation matrix (valid for any non-degenerate input).
inline Mat3 matrix_from_6d(const std::array<double, 6>& r) {
  Vec3 a{r[0], r[1], r[2]}, b{r[3], r[4], r[5]};
  const double na = norm(a);
  const Vec3 c0 = na > 0 ? a * (1.0 / na) : Vec3{1, 0, 0};
  Vec3 bb = b - c0 * dot(c0, b);
  const double nb = norm(bb);
  Vec3 c1 = nb > 1e-12 ? bb * (1.0 / nb) : (std::abs(c0[0]) < 0.9 ? Vec3{1, 0, 0} : Vec3{0, 1, 0});
  if (nb <= 1e-12) {
    c1 = c1 - c0 * dot(c0, c1);
    c1 = c1 * (1.0 / norm(c1));
  }
  const Vec3 c2 = cross(c0, c1);
  return {{{c0[0], c1[0], c2[0]}, {c0[1], c1[1], c2[1]}, {c0[2], c1[2], c2[2]}}};
}

namespace detail {

// Smallest rotation taking unit direction a onto unit direction b.
inline Mat3 rotation_between(Vec3 a, Vec3 b) {
  const double na = norm(a), nb = norm(b);
  if (na < 1e-12 || nb < 1e-12) return identity3();
  a = a * (1 / na);
  b = b * (1 / nb);
  const Vec3 v = cross(a, b);
  const double c = dot(a, b);
  if (c < -1 + 1e-12) {  // opposite: half turn about any axis perpendicular to a
    Vec3 axis = std::abs(a[0]) < 0.9 ? cross(a, Vec3{1, 0, 0}) : cross(a, Vec3{0, 1, 0});
    axis = axis * (1 / norm(axis));
    Mat3 r{};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) r[i][j] = 2 * axis[i] * axis[j] - (i == j ? 1 : 0);
    return r;
  }
  const Mat3 vx{{{0, -v[2], v[1]}, {v[2], 0, -v[0]}, {-v[1], v[0], 0}}};
  Mat3 r = identity3();
  const double k = 1 / (1 + c);
  const Mat3 vx2 = vx * vx;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r[i][j] += vx[i][j] + vx2[i][j] * k;
  return r;
}

}  // namespace detail

}  // namespace samor
// ---- end samor/skeleton/rotation.hpp ----
// ---- begin samor/skeleton/skeleton.hpp ----
// Skeleton: the joint tree of a character (names, parents, rest offsets, the BVH
// channel layout, End Sites) and Motion: per-frame channel values. Parents always
// come before their children (the order of a BVH file), so one forward pass visits
// every joint after its parent.

#include <array>
#include <cstdint>
#include <string>
#include <vector>


namespace samor {

/// A BVH channel.
enum class Channel : std::uint8_t { x_position, y_position, z_position, x_rotation, y_rotation, z_rotation };

inline constexpr bool is_rotation(Channel c) noexcept { return c >= Channel::x_rotation; }
/// 0, 1, 2 for x, y, z.
inline constexpr int channel_axis(Channel c) noexcept { return static_cast<int>(c) % 3; }
/// "Xposition" ... "Zrotation", as BVH writes them.
inline const char* channel_name(Channel c) noexcept {
  static const char* names[] = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"};
  return names[static_cast<int>(c)];
}

/// An End Site: a rest offset from its parent joint, no channels.
struct EndSite {
  int parent = -1;
  Vec3 offset{};
};

/// The joint tree of a character.
struct Skeleton {
  std::vector<std::string> names;             // per joint
  std::vector<int> parents;                   // per joint, -1 for a root; parents[j] < j
  std::vector<Vec3> offsets;                  // per joint, rest offset from the parent (file units)
  std::vector<std::vector<Channel>> channels;  // per joint, in file order (0, 3 or 6 typically)
  std::vector<EndSite> end_sites;             // in file order

  index_t joint_count() const noexcept { return static_cast<index_t>(names.size()); }
  /// Sum of the channel counts.
  index_t channel_count() const noexcept {
    index_t n = 0;
    for (const auto& c : channels) n += static_cast<index_t>(c.size());
    return n;
  }
  /// Index of joint j's first channel in a frame.
  std::vector<index_t> channel_offsets() const {
    std::vector<index_t> o(channels.size());
    index_t at = 0;
    for (std::size_t j = 0; j < channels.size(); ++j) {
      o[j] = at;
      at += static_cast<index_t>(channels[j].size());
    }
    return o;
  }
  /// Children of joint j, in order.
  std::vector<int> children(int j) const {
    std::vector<int> c;
    for (std::size_t k = 0; k < parents.size(); ++k)
      if (parents[k] == j) c.push_back(static_cast<int>(k));
    return c;
  }
  /// Number of edges from the root.
  int depth(int j) const {
    int d = 0;
    for (int p = parents[static_cast<std::size_t>(j)]; p >= 0; p = parents[static_cast<std::size_t>(p)]) ++d;
    return d;
  }
  /// Joints without child joints.
  std::vector<int> leaves() const {
    std::vector<bool> has_child(parents.size(), false);
    for (int p : parents)
      if (p >= 0) has_child[static_cast<std::size_t>(p)] = true;
    std::vector<int> l;
    for (std::size_t j = 0; j < parents.size(); ++j)
      if (!has_child[j]) l.push_back(static_cast<int>(j));
    return l;
  }
  /// Index of a joint by exact name, or -1.
  int find(const std::string& name) const {
    for (std::size_t j = 0; j < names.size(); ++j)
      if (names[j] == name) return static_cast<int>(j);
    return -1;
  }
  /// Throws samor::error unless the arrays agree and parents precede children.
  void validate() const {
    const std::size_t n = names.size();
    if (parents.size() != n || offsets.size() != n || channels.size() != n)
      throw error("samor::Skeleton: names, parents, offsets and channels must have one entry per joint");
    if (n == 0) throw error("samor::Skeleton: no joints");
    for (std::size_t j = 0; j < n; ++j) {
      const int p = parents[j];
      if (p >= static_cast<int>(j) || p < -1)
        throw error("samor::Skeleton: joint " + std::to_string(j) + " ('" + names[j] + "') has parent " +
                    std::to_string(p) + "; parents must come before their children");
    }
    for (const auto& e : end_sites)
      if (e.parent < 0 || e.parent >= static_cast<int>(n))
        throw error("samor::Skeleton: an End Site has parent " + std::to_string(e.parent));
  }
};

/// Per-frame channel values of a skeleton (file units and degrees).
struct Motion {
  double frame_time = 1.0 / 30.0;        // seconds per frame
  Tensor<double, dynamic_shape<2>> data;  // (frames, channel_count)

  index_t frames() const noexcept { return data.extents()[0]; }
  double fps() const noexcept { return frame_time > 0 ? 1.0 / frame_time : 0.0; }
};

/// The rotation axes of a joint's rotation channels in file order, e.g. {2, 0, 1} for
/// "Zrotation Xrotation Yrotation"; missing axes are appended (and read as 0 degrees).
inline std::array<int, 3> rotation_order(const std::vector<Channel>& ch) {
  std::array<int, 3> order{};
  int n = 0;
  bool used[3] = {false, false, false};
  for (Channel c : ch)
    if (is_rotation(c) && n < 3 && !used[channel_axis(c)]) {
      order[static_cast<std::size_t>(n++)] = channel_axis(c);
      used[channel_axis(c)] = true;
    }
  for (int a = 0; a < 3; ++a)
    if (!used[a]) order[static_cast<std::size_t>(n++)] = a;
  return order;
}

}  // namespace samor
// ---- end samor/skeleton/skeleton.hpp ----
// ---- begin samor/skeleton/kinematics.hpp ----
// Forward kinematics: per-frame local transforms from the channels (position
// channels replace the joint's OFFSET; rotation channels compose in file order),
// then global rotations and positions by one pass over joints in parent order.

#include <string>
#include <vector>


namespace samor {

/// Global joint transforms of a motion.
struct Pose {
  Tensor<double, dynamic_shape<3>> positions;  // (T, J, 3), file units
  std::vector<Mat3> rotations;                  // T * J global rotations, frame-major
  const Mat3& rotation(index_t t, index_t j, index_t joints) const {
    return rotations[static_cast<std::size_t>(t * joints + j)];
  }
};

/// The local translation and rotation of joint j in one frame of channel values.
inline void local_transform(const Skeleton& sk, index_t j, const double* frame, index_t first_channel, Vec3& trans,
                            Mat3& rot) {
  const auto& ch = sk.channels[static_cast<std::size_t>(j)];
  trans = sk.offsets[static_cast<std::size_t>(j)];
  rot = identity3();
  bool pos_seen[3] = {false, false, false};
  for (std::size_t c = 0; c < ch.size(); ++c) {
    const double v = frame[first_channel + static_cast<index_t>(c)];
    if (is_rotation(ch[c])) {
      rot = rot * axis_rotation(channel_axis(ch[c]), deg_to_rad(v));
    } else {
      const int a = channel_axis(ch[c]);
      trans[static_cast<std::size_t>(a)] = v;  // position channels replace OFFSET
      pos_seen[a] = true;
    }
  }
  (void)pos_seen;
}

/// Writes a local rotation into joint j's rotation channels of one frame of channel values, as
/// Euler angles in degrees in the joint's own channel order (the inverse of local_transform's
/// rotation). A joint with fewer than three rotation channels keeps only the angles it has.
inline void write_rotation_channels(const Skeleton& sk, index_t j, const Mat3& rot, double* frame, index_t first_channel) {
  const auto& ch = sk.channels[static_cast<std::size_t>(j)];
  const Vec3 e = matrix_to_euler(rotation_order(ch), rot);
  // The k-th rotation channel is rotation_order's k-th axis (it keeps file order).
  for (std::size_t c = 0, k = 0; c < ch.size(); ++c)
    if (is_rotation(ch[c])) frame[first_channel + static_cast<index_t>(c)] = e[k++];
}

/// Global positions (T, J, 3) and rotations of every joint in every frame.
inline Pose forward_kinematics(const Skeleton& sk, const Motion& m) {
  sk.validate();
  const index_t J = sk.joint_count(), T = m.frames();
  if (m.data.extents()[1] != sk.channel_count())
    throw shape_error("samor::forward_kinematics: motion has " + std::to_string(m.data.extents()[1]) +
                      " channels per frame, the skeleton " + std::to_string(sk.channel_count()));
  const auto first = sk.channel_offsets();
  Pose pose;
  pose.positions = Tensor<double, dynamic_shape<3>>({T, J, 3});
  pose.rotations.assign(static_cast<std::size_t>(T * J), identity3());
  for (index_t t = 0; t < T; ++t) {
    const double* frame = m.data.data() + t * m.data.extents()[1];
    for (index_t j = 0; j < J; ++j) {
      Vec3 tr;
      Mat3 r;
      local_transform(sk, j, frame, first[static_cast<std::size_t>(j)], tr, r);
      const int p = sk.parents[static_cast<std::size_t>(j)];
      Mat3& g = pose.rotations[static_cast<std::size_t>(t * J + j)];
      Vec3 pos;
      if (p < 0) {
        g = r;
        pos = tr;
      } else {
        const Mat3& gp = pose.rotations[static_cast<std::size_t>(t * J + p)];
        g = gp * r;
        const Vec3 pp{pose.positions(t, p, 0), pose.positions(t, p, 1), pose.positions(t, p, 2)};
        pos = pp + gp * tr;
      }
      for (int a = 0; a < 3; ++a) pose.positions(t, j, a) = pos[static_cast<std::size_t>(a)];
    }
  }
  return pose;
}

/// Rest-pose global positions (J, 3) from the offsets alone (all channels zero, so
/// position channels do not apply).
inline Tensor<double, dynamic_shape<2>> rest_positions(const Skeleton& sk) {
  sk.validate();
  const index_t J = sk.joint_count();
  Tensor<double, dynamic_shape<2>> out({J, 3});
  for (index_t j = 0; j < J; ++j) {
    const int p = sk.parents[static_cast<std::size_t>(j)];
    for (int a = 0; a < 3; ++a)
      out(j, a) = sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)] + (p >= 0 ? out(p, a) : 0.0);
  }
  return out;
}

/// Global positions (T, E, 3) of the End Sites (in skeleton.end_sites order).
inline Tensor<double, dynamic_shape<3>> end_site_positions(const Skeleton& sk, const Pose& pose) {
  const index_t T = pose.positions.extents()[0], J = sk.joint_count();
  const index_t E = static_cast<index_t>(sk.end_sites.size());
  Tensor<double, dynamic_shape<3>> out({T, E, 3});
  for (index_t t = 0; t < T; ++t)
    for (index_t e = 0; e < E; ++e) {
      const auto& es = sk.end_sites[static_cast<std::size_t>(e)];
      const Vec3 off = pose.rotation(t, es.parent, J) * es.offset;
      for (int a = 0; a < 3; ++a) out(t, e, a) = pose.positions(t, es.parent, a) + off[static_cast<std::size_t>(a)];
    }
  return out;
}

}  // namespace samor
// ---- end samor/skeleton/kinematics.hpp ----
// ---- begin samor/skeleton/graph.hpp ----
// The kinematic graph of a skeleton as the transformer sees it: adjacency, hop
// distance (clipped), and an edge type for every ordered joint pair. Attention heads
// add a learned bias indexed by (hop, edge type) to their logits.

#include <algorithm>
#include <cstdint>
#include <deque>
#include <vector>


namespace samor {

/// Kind of relation of joint j as seen from joint i.
enum class EdgeType : std::uint8_t {
  self = 0,          // i == j
  parent = 1,        // j is i's parent
  child = 2,         // j is i's child
  sibling = 3,       // same parent
  end_effector = 4,  // j is a leaf (no child joints), none of the above
  other = 5,
};
inline constexpr int edge_type_count = 6;

/// Pairwise structure of a skeleton's J joints.
struct SkeletonGraph {
  index_t joints = 0;
  int max_hop = 5;
  Tensor<std::uint8_t, dynamic_shape<2>> adjacency;  // (J, J): 1 where parent/child
  Tensor<std::uint8_t, dynamic_shape<2>> hops;       // (J, J): tree distance, clipped at max_hop
  Tensor<std::uint8_t, dynamic_shape<2>> edge_types; // (J, J): EdgeType of j seen from i

  /// Index into a (max_hop + 1) x edge_type_count bias table.
  index_t bias_index(index_t i, index_t j) const {
    return static_cast<index_t>(hops(i, j)) * edge_type_count + static_cast<index_t>(edge_types(i, j));
  }
  index_t bias_table_size() const { return (max_hop + 1) * edge_type_count; }
};

/// Builds the graph of a skeleton (tree distances by breadth-first search from each joint).
inline SkeletonGraph build_graph(const Skeleton& sk, int max_hop = 5) {
  sk.validate();
  if (max_hop < 1 || max_hop > 255) throw error("samor::build_graph: max_hop must be in [1, 255]");
  const index_t J = sk.joint_count();
  SkeletonGraph g;
  g.joints = J;
  g.max_hop = max_hop;
  g.adjacency = Tensor<std::uint8_t, dynamic_shape<2>>({J, J});
  g.hops = Tensor<std::uint8_t, dynamic_shape<2>>({J, J});
  g.edge_types = Tensor<std::uint8_t, dynamic_shape<2>>({J, J});
  std::vector<std::vector<int>> nbr(static_cast<std::size_t>(J));
  std::vector<bool> leaf(static_cast<std::size_t>(J), true);
  for (index_t j = 0; j < J; ++j) {
    const int p = sk.parents[static_cast<std::size_t>(j)];
    if (p >= 0) {
      nbr[static_cast<std::size_t>(j)].push_back(p);
      nbr[static_cast<std::size_t>(p)].push_back(static_cast<int>(j));
      g.adjacency(j, p) = g.adjacency(p, j) = 1;
      leaf[static_cast<std::size_t>(p)] = false;
    }
  }
  std::vector<int> dist(static_cast<std::size_t>(J));
  for (index_t i = 0; i < J; ++i) {
    std::fill(dist.begin(), dist.end(), -1);
    std::deque<int> queue{static_cast<int>(i)};
    dist[static_cast<std::size_t>(i)] = 0;
    while (!queue.empty()) {
      const int u = queue.front();
      queue.pop_front();
      for (int v : nbr[static_cast<std::size_t>(u)])
        if (dist[static_cast<std::size_t>(v)] < 0) {
          dist[static_cast<std::size_t>(v)] = dist[static_cast<std::size_t>(u)] + 1;
          queue.push_back(v);
        }
    }
    for (index_t j = 0; j < J; ++j) {
      const int d = dist[static_cast<std::size_t>(j)];
      // Joints of separate trees (several roots) are "far".
      g.hops(i, j) = static_cast<std::uint8_t>(d < 0 ? max_hop : std::min(d, max_hop));
      const int pi = sk.parents[static_cast<std::size_t>(i)], pj = sk.parents[static_cast<std::size_t>(j)];
      EdgeType t = EdgeType::other;
      if (i == j) t = EdgeType::self;
      else if (pi == j) t = EdgeType::parent;
      else if (pj == i) t = EdgeType::child;
      else if (pi >= 0 && pi == pj) t = EdgeType::sibling;
      else if (leaf[static_cast<std::size_t>(j)]) t = EdgeType::end_effector;
      g.edge_types(i, j) = static_cast<std::uint8_t>(t);
    }
  }
  return g;
}

}  // namespace samor
// ---- end samor/skeleton/graph.hpp ----
// ---- begin samor/skeleton/canonical.hpp ----
// The canonical frame of DESIGN.md: Y up (Z-up files detected and turned), scaled so
// the rest pose's largest bounding-box extent is 1 ("normalized units"; canonicalize_rig in
// rest_frame.hpp scales a degenerate bind pose by its stretched length instead), the lowest
// joint of the clip on the floor (y = 0), the root at the origin at frame 0, facing
// +Z at frame 0 (the facing is the root's global rotation applied to +Z, projected on
// the floor: no joint names needed), resampled to a common frame rate (slerp for
// rotations).
//
// The floor comes from the clip rather than from the offsets-only rest pose: BVH rest
// poses often keep the root at the origin while the motion's channels lift it to
// standing height, so the offsets alone do not say where the ground is.

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>


namespace samor {

/// The feet cue per axis: the leaves lying at the axis' minimum (feet on the floor),
/// clustered so that the fingers of one hand count once, each cluster scoring how
/// straight its root-to-leaf vector points along the axis (legs hang nearly straight
/// below the root; arms reaching forward or toes sticking out do not, mostly).
template <class S>
std::array<double, 3> feet_scores(const Tensor<double, S>& pos, const Skeleton& sk) {
  const index_t J = pos.extents()[0];
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], pos(j, a));
      hi[a] = std::max(hi[a], pos(j, a));
    }
  const double big = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-12});
  std::array<double, 3> score{};
  for (int a = 0; a < 3; ++a) {
    std::vector<int> heads;     // first leaf of each cluster
    std::vector<double> align;  // best alignment in the cluster
    for (int l : sk.leaves()) {
      if (pos(l, a) > lo[a] + 0.05 * big) continue;
      double d[3], n2 = 0;
      for (int k = 0; k < 3; ++k) {
        d[k] = pos(l, k) - pos(0, k);
        n2 += d[k] * d[k];
      }
      if (n2 <= 0) continue;
      const double al = std::abs(d[a]) / std::sqrt(n2);
      std::size_t c = 0;
      for (; c < heads.size(); ++c) {
        double q = 0;
        for (int k = 0; k < 3; ++k) q += (pos(l, k) - pos(heads[c], k)) * (pos(l, k) - pos(heads[c], k));
        if (std::sqrt(q) < 0.1 * big) break;
      }
      if (c == heads.size()) {
        heads.push_back(l);
        align.push_back(al);
      } else {
        align[c] = std::max(align[c], al);
      }
    }
    for (double al : align)
      if (al > 0.85) score[static_cast<std::size_t>(a)] += al;
  }
  return score;
}

/// The largest of a pose's three axis-aligned extents: joint positions (J, 3).
template <class S>
double largest_extent(const Tensor<double, S>& pos) {
  const index_t J = pos.extents()[0];
  double big = 0;
  for (int a = 0; a < 3; ++a) {
    double lo = 1e300, hi = -1e300;
    for (index_t j = 0; j < J; ++j) {
      lo = std::min(lo, pos(j, a));
      hi = std::max(hi, pos(j, a));
    }
    big = std::max(big, hi - lo);
  }
  return big;
}

/// Which axis of these joint positions (J, 3) points up: 1 (Y) or 2 (Z).
///
/// Shape cues first: an elongated body (two thin axes: a snake, a pole) says nothing
/// and keeps BVH's Y; a planar one (one thin axis: a T-pose) has up among its two
/// wide axes. Between the remaining candidates, the feet cue decides
/// (see the code). Ties keep Y. For a whole clip prefer detect_clip_up_axis.
template <class S>
int detect_up_axis(const Tensor<double, S>& pos, const Skeleton& sk) {
  const index_t J = pos.extents()[0];
  double lo[3], hi[3];
  for (int a = 0; a < 3; ++a) {
    lo[a] = std::numeric_limits<double>::infinity();
    hi[a] = -lo[a];
  }
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], pos(j, a));
      hi[a] = std::max(hi[a], pos(j, a));
    }
  const double ext[3] = {hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]};
  const double big = std::max({ext[0], ext[1], ext[2]});
  if (big <= 0) return 1;
  const bool thin[3] = {ext[0] < 0.15 * big, ext[1] < 0.15 * big, ext[2] < 0.15 * big};
  const int thin_count = int(thin[0]) + int(thin[1]) + int(thin[2]);
  if (thin_count >= 2) return 1;  // a pole or a snake: nothing tells, keep BVH's convention
  std::vector<int> candidates;
  for (int a : {1, 2})
    if (!(thin_count == 1 && thin[a])) candidates.push_back(a);
  if (candidates.size() == 1) return candidates[0];
  const auto scores = feet_scores(pos, sk);
  int best = candidates[0];
  for (int a : candidates)
    if (scores[static_cast<std::size_t>(a)] > scores[static_cast<std::size_t>(best)] + 1e-9) best = a;
  return best;
}

/// Up axis of a clip, 1 (Y) or 2 (Z). With enough frames, the floor decides: the
/// lowest joint along the vertical stays at the same height (a supporting foot) while
/// along a horizontal axis it wanders as limbs swing and the body travels. A clear Y
/// verdict stands; a clear Z verdict stands unless frame 0's feet clearly say Y; an
/// ambiguous or too short clip is decided by the single-pose cues of frame 0.
inline int detect_clip_up_axis(const Pose& pose, const Skeleton& sk) {
  const index_t T = pose.positions.extents()[0], J = pose.positions.extents()[1];
  Tensor<double, dynamic_shape<2>> frame0({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) frame0(j, a) = pose.positions(0, j, a);
  if (T >= 10 && J > 1) {
    const double big = largest_extent(frame0);
    double spread[3] = {0, 0, 0};
    for (int a : {1, 2}) {
      double mean = 0, sq = 0;
      for (index_t t = 0; t < T; ++t) {
        double lo = 1e300;
        for (index_t j = 0; j < J; ++j) lo = std::min(lo, pose.positions(t, j, a));
        mean += lo;
        sq += lo * lo;
      }
      mean /= static_cast<double>(T);
      spread[a] = std::sqrt(std::max(0.0, sq / static_cast<double>(T) - mean * mean)) / std::max(big, 1e-12);
    }
    // BVH's convention is Y up: a Z verdict of the floor stands unless the feet cue of
    // frame 0 clearly says Y.
    if (spread[1] < 0.5 * spread[2]) return 1;
    if (spread[2] < 0.5 * spread[1]) {
      const auto f = feet_scores(frame0, sk);
      return f[1] > 1.5 * f[2] + 1e-9 ? 1 : 2;
    }
  }
  return detect_up_axis(frame0, sk);
}

/// The unrotated pose of frame t: every rotation channel zero, position channels as
/// in the file (they replace OFFSET; some files pose joints through them), (J, 3).
inline Tensor<double, dynamic_shape<2>> unrotated_pose(const Skeleton& sk, const Motion& m, index_t t = 0) {
  const index_t J = sk.joint_count(), C = sk.channel_count();
  if (m.frames() == 0) return rest_positions(sk);
  Motion one;
  one.frame_time = m.frame_time;
  one.data = Tensor<double, dynamic_shape<2>>({1, C});
  const auto first = sk.channel_offsets();
  for (index_t j = 0; j < J; ++j) {
    const auto& ch = sk.channels[static_cast<std::size_t>(j)];
    for (std::size_t c = 0; c < ch.size(); ++c) {
      const index_t k = first[static_cast<std::size_t>(j)] + static_cast<index_t>(c);
      one.data(0, k) = is_rotation(ch[c]) ? 0.0 : m.data(t, k);
    }
  }
  const Pose p = forward_kinematics(sk, one);
  Tensor<double, dynamic_shape<2>> out({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) out(j, a) = p.positions(0, j, a);
  return out;
}

/// Resamples a motion to `fps` (slerp of every joint's local rotation, linear
/// interpolation of position channels). Rotations are written back as Euler angles
/// in each joint's own channel order.
/// The slowest frame rate resampled (a frame time above 1 s is no motion capture), and the
/// most frames a resampled clip may have (about 14.5 hours at 20 fps): a small file must not
/// make the program allocate without bound.
inline constexpr double max_frame_time = 1.0;
inline constexpr index_t max_resampled_frames = index_t(1) << 20;

/// Frames of a motion of T frames at frame_time seconds resampled to fps; throws samor::error
/// (naming what and the limit) beyond max_frame_time or max_resampled_frames.
inline index_t resampled_frame_count(index_t T, double frame_time, double fps) {
  if (!(fps > 0) || !std::isfinite(fps)) throw error("samor::resample: fps must be a positive number");
  if (T == 0 || !(frame_time > 0)) throw error("samor::resample: the motion needs frames and a positive frame time");
  if (!(frame_time <= max_frame_time))
    throw error("samor::resample: a frame time of " + std::to_string(frame_time) + " s is more than " +
                std::to_string(max_frame_time) + " s (fewer than one frame per second)");
  const double frames = std::floor(static_cast<double>(T - 1) * frame_time * fps + 1e-9) + 1;
  if (!(frames <= static_cast<double>(max_resampled_frames)))
    throw error("samor::resample: " + std::to_string(T) + " frames of " + std::to_string(frame_time) + " s are " +
                std::to_string(static_cast<long long>(std::min(frames, 9e18))) + " frames at " + std::to_string(fps) +
                " fps, more than the limit of " + std::to_string(max_resampled_frames));
  return static_cast<index_t>(frames);
}

inline Motion resample(const Skeleton& sk, const Motion& m, double fps) {
  const index_t T = m.frames(), C = sk.channel_count(), J = sk.joint_count();
  const index_t T2 = resampled_frame_count(T, m.frame_time, fps);
  Motion out;
  out.frame_time = 1.0 / fps;
  out.data = Tensor<double, dynamic_shape<2>>({T2, C});
  const auto first = sk.channel_offsets();
  for (index_t t2 = 0; t2 < T2; ++t2) {
    const double src = std::min(static_cast<double>(T - 1), t2 * out.frame_time / m.frame_time);
    const index_t a = static_cast<index_t>(std::floor(src));
    const index_t b = std::min(a + 1, T - 1);
    const double w = src - static_cast<double>(a);
    const double* fa = m.data.data() + a * C;
    const double* fb = m.data.data() + b * C;
    double* fo = out.data.data() + t2 * C;
    for (index_t j = 0; j < J; ++j) {
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      const index_t c0 = first[static_cast<std::size_t>(j)];
      bool has_rot = false;
      for (std::size_t c = 0; c < ch.size(); ++c) {
        if (is_rotation(ch[c])) has_rot = true;
        else fo[c0 + static_cast<index_t>(c)] = (1 - w) * fa[c0 + static_cast<index_t>(c)] + w * fb[c0 + static_cast<index_t>(c)];
      }
      if (!has_rot) continue;
      Vec3 ta, tb;
      Mat3 ra, rb;
      local_transform(sk, j, fa, c0, ta, ra);
      local_transform(sk, j, fb, c0, tb, rb);
      write_rotation_channels(sk, j, quat_to_matrix(slerp(matrix_to_quat(ra), matrix_to_quat(rb), w)), fo, c0);
    }
  }
  return out;
}

/// How a clip was brought into the canonical frame (to undo it on export).
struct CanonicalFrame {
  int up_axis = 1;          // of the file: 1 = Y, 2 = Z
  double scale = 1.0;       // 1 / (largest rest-pose extent in file units)
  Vec3 origin{};            // normalized = (rotation() * file - origin) * scale
  double yaw = 0.0;         // radians turned about +Y so that frame 0 faces +Z
  double fps = 20.0;
  Vec3 root_left{1, 0, 0};  // the rig's left in its root joint's frame (turned axes; rig_left()):
                            // see facing_yaw
  // The root's rotation relative to its own facing when the rig stands (canonicalize_rig:
  // the standing pose; identity for a plain canonicalize and for rigs that stand in their
  // rest pose). The feature codec's root rotation is relative to it, so that a rig whose
  // root is authored turned (LAFAN's hips lie on their side) reads upright like the zoo.
  Mat3 root_standing = identity3();
  /// The turn from file axes to Y-up: identity, or -90 degrees about X for Z-up.
  Mat3 axis_turn() const { return up_axis == 2 ? Mat3{{{1, 0, 0}, {0, 0, 1}, {0, -1, 0}}} : identity3(); }
  /// Rotation from the (turned) file frame into the canonical frame: R_y(-yaw) * turn.
  Mat3 rotation() const { return axis_rotation(1, -yaw) * axis_turn(); }
};

/// A clip in the canonical frame.
struct CanonicalClip {
  Skeleton skeleton;                            // as read (file units)
  Motion motion;                                // resampled (file units)
  CanonicalFrame frame;
  Tensor<double, dynamic_shape<3>> positions;   // (T, J, 3) normalized units
  std::vector<Mat3> global_rotations;           // T * J, canonical frame, acting on the turned offsets
  std::vector<Mat3> local_rotations;            // T * J, each joint relative to its parent (root: to the canonical frame)
};

/// The facing yaw (radians about +Y) of a root rotation R. For a rig authored facing +Z
/// (its left, root_left, is the root's +X: the default) the direction R * (0, 0, 1) projected
/// on the floor; for a rig whose root is authored another way (the shared dog's left is its
/// root's +Z, the chicken's +Y) the direction left x up of its left R * root_left, which a
/// pitch of the body (a dog sitting up) does not turn.
inline double facing_yaw(const Mat3& r, const Vec3& root_left = {1, 0, 0}) {
  const bool plain = root_left[0] == 1.0 && root_left[1] == 0.0 && root_left[2] == 0.0;
  const Vec3 l = r * root_left;
  const Vec3 f = plain ? r * Vec3{0, 0, 1} : Vec3{-l[2], 0, l[0]};  // l x (0, 1, 0)
  if (std::abs(f[0]) + std::abs(f[2]) < 1e-9) return 0.0;  // facing straight up or down
  return std::atan2(f[0], f[2]);
}

/// Brings a clip into the canonical frame at `fps` frames per second. Needs >= 1 frame.
/// root_left: the rig's left in its root joint's frame (turned axes; +X for rigs authored
/// facing +Z, the default; rig_left() in rest_frame.hpp finds it from the body).
inline CanonicalClip canonicalize(const Skeleton& sk, const Motion& m, double fps = 20.0,
                                  const Vec3& root_left = {1, 0, 0}) {
  sk.validate();
  if (m.frames() < 1) throw error("samor::canonicalize: the motion has no frames");
  CanonicalClip c;
  c.skeleton = sk;
  c.motion = std::abs(m.fps() - fps) < 1e-6 ? m : resample(sk, m, fps);
  c.frame.fps = fps;
  c.frame.root_left = root_left;
  const Pose pose = forward_kinematics(sk, c.motion);
  const index_t T = c.motion.frames(), J = sk.joint_count();
  c.frame.up_axis = detect_clip_up_axis(pose, sk);
  const Mat3 turn = c.frame.axis_turn();
  // Scale from the rest pose's bounding box: the unrotated pose of frame 0 (offsets, or
  // the position channels where the file has them).
  const auto rest = unrotated_pose(sk, c.motion, 0);
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  for (index_t j = 0; j < J; ++j) {
    const Vec3 p = turn * Vec3{rest(j, 0), rest(j, 1), rest(j, 2)};
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], p[static_cast<std::size_t>(a)]);
      hi[a] = std::max(hi[a], p[static_cast<std::size_t>(a)]);
    }
  }
  const double extent = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
  c.frame.scale = extent > 0 ? 1.0 / extent : 1.0;
  // Facing at frame 0, in the turned frame. Rotations are conjugated by the turn: the
  // canonical skeleton is the turned one (offsets turn * offset), so a file's rest pose
  // authored Z-up faces the turned +Z (-Y in the file, Blender's convention).
  const Mat3 root0 = turn * pose.rotation(0, 0, J) * transpose(turn);
  c.frame.yaw = facing_yaw(root0, root_left);
  const Mat3 rot = c.frame.rotation();
  // Positions: rotate, then origin = root at frame 0 on the floor plane, floor = lowest joint.
  c.positions = Tensor<double, dynamic_shape<3>>({T, J, 3});
  double floor = 1e300;
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      const Vec3 p = rot * Vec3{pose.positions(t, j, 0), pose.positions(t, j, 1), pose.positions(t, j, 2)};
      for (int a = 0; a < 3; ++a) c.positions(t, j, a) = p[static_cast<std::size_t>(a)];
      floor = std::min(floor, p[1]);
    }
  const Vec3 origin_rot{c.positions(0, 0, 0), floor, c.positions(0, 0, 2)};
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a)
        c.positions(t, j, a) = (c.positions(t, j, a) - origin_rot[static_cast<std::size_t>(a)]) * c.frame.scale;
  c.frame.origin = origin_rot;
  // Rotations in the canonical frame.
  c.global_rotations.resize(static_cast<std::size_t>(T * J));
  c.local_rotations.resize(static_cast<std::size_t>(T * J));
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      const Mat3 g = rot * pose.rotation(t, j, J) * transpose(turn);
      c.global_rotations[static_cast<std::size_t>(t * J + j)] = g;
      const int p = sk.parents[static_cast<std::size_t>(j)];
      c.local_rotations[static_cast<std::size_t>(t * J + j)] =
          p < 0 ? g : transpose(c.global_rotations[static_cast<std::size_t>(t * J + p)]) * g;
    }
  return c;
}

}  // namespace samor
// ---- end samor/skeleton/canonical.hpp ----
// ---- begin samor/skeleton/features.hpp ----
// The per-joint feature codec (D = 13) and its inverse.
//
// Row of a joint j > root, frame t (facing frame F_t = rotation about +Y by the root's
// facing yaw at t):
//   0..2   position relative to the root, in F_t
//   3..8   6D local rotation (first two columns of the rotation relative to the parent)
//   9..11  velocity p[t+1] - p[t], in F_t (the last frame repeats the previous one)
//   12     foot contact: 1 when the joint is near the floor and nearly still
// Row of the root:
//   0      facing change yaw[t+1] - yaw[t] (radians per frame)
//   1      root height
//   2      0
//   3..8   6D of the root rotation relative to F_t and to the rig's standing root
//          (R = F_t^-1 G_t S^-1, S = CanonicalFrame::root_standing: identity when the rig
//          stands in its rest pose)
//   9..11  root velocity in F_t
//   12     contact, as for other joints
// Decoding integrates the root: yaw_0 = 0 and the root starts above the origin (the
// canonical frame), so positions come back exactly.

#include <array>
#include <cmath>
#include <vector>


namespace samor {

inline constexpr index_t feature_dim = 13;

/// Thresholds of the contact label (normalized units, per frame at the clip's rate).
struct ContactOptions {
  double height = 0.04;  // at most this far above the floor
  double speed = 0.01;   // horizontal motion per frame at most this
};

namespace detail {
inline double wrap_angle(double a) {
  while (a > std::numbers::pi) a -= 2 * std::numbers::pi;
  while (a < -std::numbers::pi) a += 2 * std::numbers::pi;
  return a;
}
}  // namespace detail

/// Features (T, J, 13) of a canonical clip.
inline Tensor<float, dynamic_shape<3>> encode_features(const CanonicalClip& c, ContactOptions contact = {}) {
  const index_t T = c.positions.extents()[0], J = c.positions.extents()[1];
  Tensor<float, dynamic_shape<3>> f({T, J, feature_dim});
  std::vector<double> yaw(static_cast<std::size_t>(T));
  for (index_t t = 0; t < T; ++t) yaw[static_cast<std::size_t>(t)] = facing_yaw(c.global_rotations[static_cast<std::size_t>(t * J)], c.frame.root_left);
  auto pos = [&](index_t t, index_t j) { return Vec3{c.positions(t, j, 0), c.positions(t, j, 1), c.positions(t, j, 2)}; };
  // Velocity of joint j at t: p[t+1] - p[t]; the last frame repeats the one before.
  auto vel = [&](index_t t, index_t j) -> Vec3 {
    if (T < 2) return {0, 0, 0};
    const index_t a = t + 1 < T ? t : t - 1;
    return pos(a + 1, j) - pos(a, j);
  };
  for (index_t t = 0; t < T; ++t) {
    const double yt = yaw[static_cast<std::size_t>(t)];
    const Mat3 inv_face = axis_rotation(1, -yt);
    const Vec3 root = pos(t, 0);
    for (index_t j = 0; j < J; ++j) {
      float* row = f.data() + (t * J + j) * feature_dim;
      const Vec3 vg = vel(t, j);
      const Vec3 v = inv_face * vg;
      Mat3 local = c.local_rotations[static_cast<std::size_t>(t * J + j)];
      if (j == 0) {
        double dyaw = 0;
        if (T > 1) {
          const index_t a = t + 1 < T ? t : t - 1;
          dyaw = detail::wrap_angle(yaw[static_cast<std::size_t>(a + 1)] - yaw[static_cast<std::size_t>(a)]);
        }
        row[0] = static_cast<float>(dyaw);
        row[1] = static_cast<float>(root[1]);
        row[2] = 0.0f;
        local = inv_face * c.global_rotations[static_cast<std::size_t>(t * J)] * transpose(c.frame.root_standing);
      } else {
        const Vec3 rel = inv_face * (pos(t, j) - root);
        for (int a = 0; a < 3; ++a) row[a] = static_cast<float>(rel[static_cast<std::size_t>(a)]);
      }
      const auto r6 = matrix_to_6d(local);
      for (int k = 0; k < 6; ++k) row[3 + k] = static_cast<float>(r6[static_cast<std::size_t>(k)]);
      for (int a = 0; a < 3; ++a) row[9 + a] = static_cast<float>(v[static_cast<std::size_t>(a)]);
      const double hspeed = std::sqrt(vg[0] * vg[0] + vg[2] * vg[2]);
      row[12] = (pos(t, j)[1] <= contact.height && hspeed <= contact.speed) ? 1.0f : 0.0f;
    }
  }
  return f;
}

/// Decoded motion: positions (T, J, 3) in normalized units and the rotations the
/// features carry (root: global; others: local to their parent).
struct DecodedMotion {
  Tensor<double, dynamic_shape<3>> positions;  // (T, J, 3)
  std::vector<Mat3> rotations;                  // T * J
};

/// Inverse of encode_features: integrates the root's facing and velocity, then places
/// every joint at root + F_t * relative position. root_standing: the rig's
/// (CanonicalFrame::root_standing), for the root's rotation; positions do not depend on it.
template <class S>
DecodedMotion decode_features(const Tensor<float, S>& f, const Mat3& root_standing = identity3()) {
  static_assert(S::rank == 3, "samor::decode_features: features must be (T, J, 13)");
  const index_t T = f.extents()[0], J = f.extents()[1];
  if (f.extents()[2] != feature_dim)
    throw shape_error("samor::decode_features: features " + shape_string(f.extents()) + " must end in " +
                      std::to_string(feature_dim));
  DecodedMotion d;
  d.positions = Tensor<double, dynamic_shape<3>>({T, J, 3});
  d.rotations.resize(static_cast<std::size_t>(T * J));
  double yaw = 0, x = 0, z = 0;
  for (index_t t = 0; t < T; ++t) {
    const float* root = f.data() + t * J * feature_dim;
    const Mat3 face = axis_rotation(1, yaw);
    const Vec3 rp{x, static_cast<double>(root[1]), z};
    for (int a = 0; a < 3; ++a) d.positions(t, 0, a) = rp[static_cast<std::size_t>(a)];
    for (index_t j = 0; j < J; ++j) {
      const float* row = f.data() + (t * J + j) * feature_dim;
      std::array<double, 6> r6{};
      for (int k = 0; k < 6; ++k) r6[static_cast<std::size_t>(k)] = row[3 + k];
      Mat3 r = matrix_from_6d(r6);
      if (j == 0) {
        r = face * r * root_standing;
      } else {
        const Vec3 p = rp + face * Vec3{row[0], row[1], row[2]};
        for (int a = 0; a < 3; ++a) d.positions(t, j, a) = p[static_cast<std::size_t>(a)];
      }
      d.rotations[static_cast<std::size_t>(t * J + j)] = r;
    }
    // Advance the root: velocity is in the facing frame of t.
    const Vec3 v = face * Vec3{root[9], root[10], root[11]};
    x += v[0];
    z += v[2];
    yaw += root[0];
  }
  return d;
}

}  // namespace samor
// ---- end samor/skeleton/features.hpp ----
// ---- begin samor/skeleton/part_slots.hpp ----
// The 8 functional part slots of DESIGN.md for every joint, from the rest pose and
// the tree alone (no names): root, spine, head, tail, front-left, front-right,
// hind-left, hind-right. Soft labels (J, 8) feed the attention-supervision loss.
//
// The method:
// 1. Rest pose in its body frame (rest_frame.hpp: up, left from the plane that mirrors
//    same-shaped limbs, forward from toes, limbs and head; x = left, y = up, z = forward),
//    scaled to extent 1. A clip whose own rest pose does not stand uses its mean pose;
//    one whose every pose folds onto a few points (MakeHuman's zeroed position channels)
//    uses the OFFSETs.
// 2. The head end is the deepest joint outside mirrored limbs beyond the torso joint
//    that carries the largest of them (rest_frame.hpp); a tail tip the deepest other
//    unpaired joint clearly behind the root. Whatever hangs below the head end (eyes,
//    jaw) is head.
// 3. The torso path runs from the root to the head tip, the tail path to the tail tip.
//    Every other subtree hanging off the torso is a limb when it is one of a mirrored
//    pair or lies off the mid-plane (side from the sign of x of its first joint off the
//    mid-plane), or belongs to its attachment joint's slot when it stays central (a jaw,
//    face bones). Off the tail only what reaches the floor is a limb (feathers, fins are
//    tail); what reaches less than a quarter as far as the longest limb (face bones in
//    mirrored pairs, chelicerae) belongs to its attachment too.
// 4. Limbs of one side are ranked by where they attach (forward + up, then where their
//    first joint sits): the upper half are front limbs, the lower half hind limbs, a
//    middle one of an odd count is half of each. A single limb per side is hind when it
//    hangs below a low attachment (legs), front otherwise (arms, wings).
// 5. On the torso path, joints after the last front-limb attachment are head (neck and
//    head); the others spine; with no limbs, the forward 30% of the path is head.
// 6. Then the names (slot_names.hpp), where they speak clearly: a joint named for the head
//    (neck, head, ears, brows, jaw, nose...) and everything below it that no limb word
//    names is head, a tail-named chain is tail, and a limb joint takes its side from its
//    name (or its limb's) and front / hind from arm or leg words (an unqualified leg is hind
//    on rigs whose names also have arms or wings; else geometry ranks it). Geometry decides
//    every joint whose names are silent; `geometric` keeps what it said alone, `by_name`
//    marks the joints whose name decided. Names are the same for every clip of a rig, so
//    the slots of a named rig do not depend on the pose a clip starts in.

#include <algorithm>
#include <array>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

// ---- begin samor/skeleton/rest_frame.hpp ----
// The body frame of a pose (the rest pose, or a clip's mean pose where a rig's bind
// pose is degenerate), from geometry and the tree alone: up (the up-axis
// cues), left-right (the vertical plane that best mirrors same-shaped sibling subtrees
// onto each other: a left and a right leg hang from the same joint, with the same shape),
// and forward (toes and paws point forward, paired limbs lean forward, a head sits ahead
// of the root). Rest poses do not always face +Z: a dog authored along +X
// needs this to tell its forelegs from its hind legs.

#include <algorithm>
#include <array>
#include <cmath>
#include <optional>
#include <vector>


namespace samor {

/// Below this RestFrame::forward_cue a pose does not say clearly where its front is.
inline constexpr double forward_cue_clear = 1e-3;

/// Orthonormal body axes of a rest pose, in file coordinates.
struct RestFrame {
  int up_axis = 1;          // 1 = Y, 2 = Z (of the file)
  Vec3 left{1, 0, 0};       // the character's left
  Vec3 up{0, 1, 0};
  Vec3 forward{0, 0, 1};
  bool mirrored = false;    // true when mirrored limbs fixed left-right (else the file's x)
  std::vector<bool> in_pair;  // per joint: inside one of a pair of mirrored sibling subtrees
  int head_leaf = -1;       // deepest joint outside mirrored limbs: the head end (-1: none)
  double forward_cue = 0;   // how clearly the pose itself says where its front is (|cue| / extent; 0: not at all)
  /// Coordinates of a file-space vector in the body frame: (left, up, forward).
  Vec3 to_body(const Vec3& v) const { return {dot(v, left), dot(v, up), dot(v, forward)}; }
};

namespace detail {
// A signature of a subtree's shape, the same whatever order the file lists children in
// (MakeHuman's left hand lists its fingers in another order than its right): each joint's
// depth and child count, then its children's signatures in sorted order. order collects
// the subtree's joints, j first.
inline void subtree_signature(const std::vector<std::vector<int>>& kids, int j, int depth, std::vector<int>& out,
                              std::vector<int>& order) {
  out.push_back(depth * 1000 + static_cast<int>(kids[static_cast<std::size_t>(j)].size()));
  order.push_back(j);
  std::vector<std::vector<int>> child_sigs;
  for (int c : kids[static_cast<std::size_t>(j)]) {
    child_sigs.emplace_back();
    subtree_signature(kids, c, depth + 1, child_sigs.back(), order);
  }
  std::sort(child_sigs.begin(), child_sigs.end());
  for (const auto& cs : child_sigs) out.insert(out.end(), cs.begin(), cs.end());
}
}  // namespace detail

/// Same-shaped sibling subtrees of a pose and how well a plane mirrors them onto each other:
/// what rest_frame searches its left-right plane with, and lies_on_its_side asks whether that
/// plane stands upright.
struct MirrorGroups {
  struct Group {
    int parent;
    std::vector<std::vector<int>> members;  // per sibling: its subtree joints in corresponding order
    Vec3 centre{0, 0, 0};                   // mean of the members' roots
  };
  const Tensor<double, dynamic_shape<2>>* pose = nullptr;  // (J, 3) file coordinates, the caller's
  std::vector<std::vector<int>> kids;                      // per joint: its children
  std::vector<Group> groups;
  std::vector<bool> in_group;  // per joint: inside one of the groups' subtrees
  double extent = 0;           // largest_extent(*pose)

  /// Each sibling's best partner across the plane is capped at this cost, so that an unpaired
  /// sibling (an abdomen beside two chelicerae) adds the same whatever the plane: (0.1 extent)^2.
  static constexpr double cap = 0.01;

  Vec3 P(int j) const { return Vec3{(*pose)(j, 0), (*pose)(j, 1), (*pose)(j, 2)}; }

  // Cost of mirroring sibling a onto sibling b across the plane with normal n through the
  // centre of their group's roots (on the mid-plane for a mirrored group, which the parent
  // need not be when the spine bends): the subtree roots (attached at the torso, they stay
  // mirrored in any pose while the rest of a limb swings with the gait), plus a little of
  // the whole subtree (which decides when the roots sit on the parent). In units of the
  // extent, squared.
  double mirror_cost(const Group& g, std::size_t a, std::size_t b, const Vec3& n, bool whole = true) const {
    const double inv_e2 = 1.0 / (extent * extent);
    const Vec3 o = g.centre;
    auto mirrored_point = [&](int k) {
      const Vec3 q = P(k) - o;
      return o + q - n * (2.0 * dot(q, n));
    };
    const auto& ma = g.members[a];
    const auto& mb = g.members[b];
    const Vec3 d0 = mirrored_point(ma[0]) - P(mb[0]);
    if (!whole) return dot(d0, d0) * inv_e2;
    double sub = 0;
    for (std::size_t k = 0; k < ma.size(); ++k) {
      const Vec3 d = mirrored_point(ma[k]) - P(mb[k]);
      sub += dot(d, d);
    }
    // A rectangle of four legs has two mirror planes; bodies are longer than wide, so a
    // faint preference for near partners picks the one across the body.
    const Vec3 gap = P(ma[0]) - P(mb[0]);
    return (dot(d0, d0) + 0.1 * sub / static_cast<double>(ma.size()) + 1e-3 * dot(gap, gap)) * inv_e2;
  }

  // The mean squared distance (units of the extent) between sibling a's joints mirrored and
  // sibling b's: how well the plane maps one whole limb onto the other in a pose that holds
  // still (a rest pose), where roots that sit close together would let many planes pass.
  double whole_limb_cost(const Group& g, std::size_t a, std::size_t b, const Vec3& n) const {
    const auto& ma = g.members[a];
    const auto& mb = g.members[b];
    double sum = 0;
    for (std::size_t k = 0; k < ma.size(); ++k) {
      const Vec3 q = P(ma[k]) - g.centre;
      const Vec3 d = g.centre + q - n * (2.0 * dot(q, n)) - P(mb[k]);
      sum += dot(d, d);
    }
    return sum / (static_cast<double>(ma.size()) * extent * extent);
  }

  // Each sibling's best partner across the plane with normal n, summed (mirror_cost, or
  // whole_limb_cost where `whole_limbs`). Groups inside another group's subtrees (the fingers
  // of a hand, the toes of a foot) spread along the limb, not across the body: they do not
  // vote on the plane.
  double plane_cost(const Vec3& n, bool whole_limbs = false) const {
    double total = 0;
    for (const Group& g : groups) {
      if (in_group[static_cast<std::size_t>(g.parent)]) continue;
      for (std::size_t a = 0; a < g.members.size(); ++a) {
        double best = cap;
        for (std::size_t b = 0; b < g.members.size(); ++b)
          if (b != a) best = std::min(best, whole_limbs ? whole_limb_cost(g, a, b, n) : mirror_cost(g, a, b, n));
        total += best;
      }
    }
    return total;
  }
};

/// The mirror groups of a pose (J, 3) of sk: siblings whose subtrees have the same shape. A
/// left and a right leg hang from the same joint with the same shape; so do a spider's eight
/// legs, four on each side, which is why a plane is searched (a leg's nearest same-shaped
/// sibling may be on its own side) rather than read off sibling differences. `pose` must
/// outlive the result.
inline MirrorGroups mirror_groups(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& pose) {
  const index_t J = sk.joint_count();
  MirrorGroups m;
  m.pose = &pose;
  m.extent = largest_extent(pose);
  m.kids.resize(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0)
      m.kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  for (index_t j = 0; j < J; ++j) {
    const auto& ch = m.kids[static_cast<std::size_t>(j)];
    std::vector<std::pair<std::vector<int>, std::vector<int>>> sigs;  // (signature, joints)
    for (int c : ch) {
      sigs.emplace_back();
      detail::subtree_signature(m.kids, c, 0, sigs.back().first, sigs.back().second);
    }
    std::vector<bool> used(sigs.size(), false);
    for (std::size_t a = 0; a < sigs.size(); ++a) {
      if (used[a]) continue;
      MirrorGroups::Group g{static_cast<int>(j), {sigs[a].second}};
      for (std::size_t b = a + 1; b < sigs.size(); ++b)
        if (!used[b] && sigs[b].first == sigs[a].first) {
          used[b] = true;
          g.members.push_back(sigs[b].second);
        }
      if (g.members.size() < 2) continue;
      for (const auto& mem : g.members) g.centre = g.centre + m.P(mem[0]) * (1.0 / static_cast<double>(g.members.size()));
      m.groups.push_back(std::move(g));
    }
  }
  m.in_group.assign(static_cast<std::size_t>(J), false);
  for (const auto& g : m.groups)
    for (const auto& mem : g.members)
      for (int k : mem) m.in_group[static_cast<std::size_t>(k)] = true;
  return m;
}

/// The body frame of a pose of a skeleton: joint positions (J, 3) in file coordinates.
/// up_axis 1 (Y) or 2 (Z) when known (a clip's canonical frame found it from the whole
/// motion), 0 to detect it from this pose alone. end_tips: where each of sk.end_sites ends
/// in the same pose (empty: unknown); feet whose toes are End Sites point forward.
/// forward_hint: where another pose of the rig says the front is (file axes of this pose), which
/// decides only where this pose says nothing (a T-pose with its feet straight below the ankles
/// and its head straight above the hips).
inline RestFrame rest_frame(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest, int up_axis = 0,
                            const std::vector<Vec3>& end_tips = {}, const std::optional<Vec3>& forward_hint = {}) {
  sk.validate();
  const index_t J = sk.joint_count();
  if (rest.extents() != extents_t<2>{J, 3})
    throw shape_error("samor::rest_frame: positions " + shape_string(rest.extents()) + " for " + std::to_string(J) +
                      " joints");
  if (!end_tips.empty() && end_tips.size() != sk.end_sites.size())
    throw shape_error("samor::rest_frame: " + std::to_string(end_tips.size()) + " End Site tips for " +
                      std::to_string(sk.end_sites.size()) + " End Sites");
  RestFrame f;
  f.in_pair.assign(static_cast<std::size_t>(J), false);
  f.up_axis = up_axis == 1 || up_axis == 2 ? up_axis : detect_up_axis(rest, sk);
  f.up = f.up_axis == 2 ? Vec3{0, 0, 1} : Vec3{0, 1, 0};
  auto P = [&](int j) { return Vec3{rest(j, 0), rest(j, 1), rest(j, 2)}; };
  const double extent = largest_extent(rest);
  if (extent <= 0) return f;
  // Left-right: the vertical plane that mirrors same-shaped sibling subtrees onto each other best.
  const MirrorGroups mg = mirror_groups(sk, rest);
  const auto& kids = mg.kids;
  const auto& groups = mg.groups;
  using Group = MirrorGroups::Group;
  const double cap = MirrorGroups::cap;
  auto mirror_cost = [&](const Group& g, std::size_t a, std::size_t b, const Vec3& n, bool whole = true) {
    return mg.mirror_cost(g, a, b, n, whole);
  };
  auto plane_cost = [&](const Vec3& n) { return mg.plane_cost(n); };
  const Vec3 h0 = f.up_axis == 2 ? Vec3{1, 0, 0} : Vec3{0, 0, 1};  // two horizontal axes
  const Vec3 h1 = cross(f.up, h0);
  auto normal_at = [&](double theta) { return h0 * std::cos(theta) + h1 * std::sin(theta); };
  Vec3 lateral{1, 0, 0};
  if (!groups.empty()) {
    const double pi = 3.14159265358979323846;
    double best_theta = 0, best_cost = 1e300, worst_cost = 0;
    const int steps = 180;  // 1 degree
    for (int i = 0; i < steps; ++i) {
      const double theta = pi * i / steps;
      const double c = plane_cost(normal_at(theta));
      worst_cost = std::max(worst_cost, c);
      if (c < best_cost) {
        best_cost = c;
        best_theta = theta;
      }
    }
    for (double step = pi / steps / 2; step > 1e-4; step /= 2) {  // refine by bisection
      for (double t : {best_theta - step, best_theta + step}) {
        const double c = plane_cost(normal_at(t));
        if (c < best_cost) {
          best_cost = c;
          best_theta = t;
        }
      }
    }
    if (worst_cost - best_cost > 1e-9) {  // some plane mirrors the limbs better than others
      lateral = normal_at(best_theta);
      f.mirrored = true;
    }
  }
  // Mirrored limbs: same-shaped siblings on either side of the plane that are each other's
  // best mirror image, with roots the plane maps within 0.1 of the extent (limbs swing in
  // a gait pose, roots do not). An abdomen that merely has the shape of a chelicera is not
  // one, nor a neck that has the shape of a clavicle, nor a mouth beside a head's end.
  std::vector<bool> in_pair(static_cast<std::size_t>(J), false);
  for (const Group& g : groups) {
    const std::size_t n = g.members.size();
    auto best_partner = [&](std::size_t a) {
      std::size_t best = a;
      double c = 1e300;
      for (std::size_t b = 0; b < n; ++b)
        if (b != a) {
          const double cb = mirror_cost(g, a, b, lateral);
          if (cb < c) {
            c = cb;
            best = b;
          }
        }
      return best;
    };
    // Where a sibling lies across the plane: its subtree's mean (a pelvis.L and a pelvis.R
    // may start on the plane; their legs do not).
    auto side = [&](std::size_t a) {
      Vec3 c{0, 0, 0};
      for (int k : g.members[a]) c = c + P(k) * (1.0 / static_cast<double>(g.members[a].size()));
      return dot(c - g.centre, lateral) / extent;
    };
    for (std::size_t a = 0; a < n; ++a) {
      const std::size_t b = best_partner(a);
      const bool across = side(a) * side(b) < 0 && std::min(std::abs(side(a)), std::abs(side(b))) > 0.01;
      const bool paired = !f.mirrored ||  // without a plane, shape is all there is
                          (best_partner(b) == a && across && mirror_cost(g, a, b, lateral, false) < cap);
      if (paired)
        for (int k : g.members[a]) in_pair[static_cast<std::size_t>(k)] = true;
    }
  }
  // Forward axis candidate: lateral x up; its sign from toes/paws and the head.
  Vec3 fwd = cross(lateral, f.up);
  double cue = 0;
  double lo_up = 1e300;
  for (index_t j = 0; j < J; ++j) lo_up = std::min(lo_up, dot(P(static_cast<int>(j)), f.up));
  for (int l : sk.leaves()) {
    const int par = sk.parents[static_cast<std::size_t>(l)];
    if (par < 0) continue;
    if (dot(P(l), f.up) > lo_up + 0.1 * extent) continue;  // feet, paws, toes
    cue += dot(P(l) - P(par), fwd);
  }
  // Toes that are End Sites: the last segment of a foot on the floor, when it lies more
  // along the floor than across it (an End Site straight below the ankle says nothing).
  for (std::size_t e = 0; e < end_tips.size(); ++e) {
    const int par = sk.end_sites[e].parent;
    if (dot(end_tips[e], f.up) > lo_up + 0.1 * extent) continue;
    const Vec3 seg = end_tips[e] - P(par);
    const double rise = dot(seg, f.up);
    if (norm(seg - f.up * rise) < std::abs(rise)) continue;
    cue += dot(seg, fwd);
  }
  // Paired limbs lean towards the head: a spider's front legs, pedipalps and chelicerae
  // reach forward, its hind legs less far back; a crab's claws; an insect's antennae.
  // Each outermost mirrored subtree adds where its deepest joint lies from its root.
  for (const Group& g : groups) {
    if (in_pair[static_cast<std::size_t>(g.parent)]) continue;  // fingers, toes: inside a limb
    for (const auto& m : g.members) {
      if (!in_pair[static_cast<std::size_t>(m[0])]) continue;
      int tip = m[0];
      for (int k : m)
        if (sk.depth(k) > sk.depth(tip)) tip = k;
      cue += dot(P(tip) - P(m[0]), fwd);
    }
  }
  // The head end. Mirrored limbs hang off the torso (arms, forelegs, wings, an insect's
  // antennae on its head) and not off a tail, so the head chain is the one through the
  // deepest central joint that carries a mirrored limb; its end is the deepest joint
  // outside the mirrored limbs below that joint (the spine and neck; paired eyes or jaw
  // tips do not count). Where every limb leaves the root it is the deepest central joint
  // (a snake's, a fish's without fins too), unless the limbs point away from it. The
  // head counts double.
  auto deepest_central = [&](int from) {
    int best = -1;
    std::vector<int> todo{from};
    for (std::size_t i = 0; i < todo.size(); ++i) {
      const int j = todo[i];
      if (in_pair[static_cast<std::size_t>(j)]) continue;
      if (best < 0 || sk.depth(j) > sk.depth(best)) best = j;
      for (int c : kids[static_cast<std::size_t>(j)]) todo.push_back(c);
    }
    return best;
  };
  // The carrier of the largest mirrored limb (arms and wings outweigh a bird's two tail
  // feathers), the deeper one on a tie (forelegs on the chest, hind legs on a pelvis).
  int carrier = -1;
  std::size_t carried = 0;
  bool any_pair = false;
  for (index_t j = 0; j < J; ++j) {
    if (in_pair[static_cast<std::size_t>(j)]) continue;
    std::size_t largest = 0;
    for (const Group& g : groups)
      if (g.parent == static_cast<int>(j))
        for (const auto& m : g.members)
          if (in_pair[static_cast<std::size_t>(m[0])]) largest = std::max(largest, m.size());
    if (largest == 0) continue;
    any_pair = true;
    if (j == 0 || sk.parents[static_cast<std::size_t>(j)] < 0) continue;
    if (carrier < 0 || largest > carried || (largest == carried && sk.depth(static_cast<int>(j)) > sk.depth(carrier))) {
      carrier = static_cast<int>(j);
      carried = largest;
    }
  }
  int head = carrier >= 0 ? carrier : 0;
  head = deepest_central(head);
  // Every limb leaves the root: the deepest central chain is the head unless the limbs
  // and feet clearly say it lies behind (a spider's abdomen), where it is a tail.
  if (head == 0 ||
      (carrier < 0 && any_pair && head >= 0 && std::abs(cue) > 0.05 * extent && cue * dot(P(head) - P(0), fwd) < 0))
    head = -1;
  if (head >= 0) {
    cue += 2.0 * dot(P(head) - P(0), fwd);
    // The face: eyes, jaw, nose hang off the head end and sit ahead of it.
    std::vector<int> face = kids[static_cast<std::size_t>(head)];
    for (std::size_t i = 0; i < face.size(); ++i)
      for (int c : kids[static_cast<std::size_t>(face[i])]) face.push_back(c);
    for (int k : face) cue += 3.0 * dot(P(k) - P(head), fwd);
  }
  f.in_pair = in_pair;
  f.head_leaf = head;
  f.forward_cue = std::abs(cue) / extent;
  if (f.forward_cue < forward_cue_clear && forward_hint) {
    const double d = dot(*forward_hint, fwd) / std::max(norm(*forward_hint), 1e-12);
    if (std::abs(d) > 0.1) cue = d * extent;
  }
  if (cue < 0) fwd = fwd * -1.0;
  if (std::abs(cue) < 1e-9 * extent && !f.mirrored) fwd = f.up_axis == 2 ? Vec3{0, -1, 0} : Vec3{0, 0, 1};
  f.forward = fwd;
  f.left = cross(f.up, f.forward);  // facing +Z with +Y up puts the left at +X
  return f;
}

/// The body frame of the rest pose given by the offsets alone.
inline RestFrame rest_frame(const Skeleton& sk) { return rest_frame(sk, rest_positions(sk)); }

/// True for a pose (J, 3) whose mirrored limbs mirror across a plane that lies rather than
/// stands: a T-pose rolled a quarter turn about its facing axis (arms spanning the height, legs
/// sideways) is as tall as the standing one, but the plane that mirrors its left limbs onto its
/// right ones is the floor's, not a vertical one. Normals are searched in 5-degree steps of
/// azimuth and elevation, each plane scored by how well it maps whole limbs onto their
/// partners (MirrorGroups::whole_limb_cost); the pose lies when the best plane within 45
/// degrees of the floor mirrors clearly better (a quarter of the cost, and by more than one sibling's cap) than the
/// best within 30 degrees of the vertical. False where nothing pairs (a snake, a fish).
/// up_axis: 1 (Y) or 2 (Z) of the file.
inline bool lies_on_its_side(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& pose, int up_axis) {
  const MirrorGroups mg = mirror_groups(sk, pose);
  if (mg.groups.empty() || !(mg.extent > 0)) return false;
  const Vec3 up = up_axis == 2 ? Vec3{0, 0, 1} : Vec3{0, 1, 0};
  const Vec3 h0 = up_axis == 2 ? Vec3{1, 0, 0} : Vec3{0, 0, 1};
  const Vec3 h1 = cross(up, h0);
  const double step = 3.14159265358979323846 / 36;  // 5 degrees
  double upright = 1e300, lying = 1e300;
  for (int e = 0; e <= 18; ++e)
    for (int a = 0; a < (e == 18 ? 1 : 36); ++a) {  // azimuths over half a turn: n and -n are one plane
      const Vec3 n = (h0 * std::cos(a * step) + h1 * std::sin(a * step)) * std::cos(e * step) + up * std::sin(e * step);
      const double cost = mg.plane_cost(n, true);
      if (e <= 6) upright = std::min(upright, cost);  // the plane within 30 degrees of the vertical
      if (e >= 9) lying = std::min(lying, cost);      // within 45 degrees of the floor
    }
  return lying < 0.25 * upright && upright - lying > MirrorGroups::cap;
}

namespace detail {
// End Site tips of a pose without rotations (J, 3): each parent's position plus its offset.
inline std::vector<Vec3> unrotated_end_tips(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& pose) {
  std::vector<Vec3> tips;
  for (const auto& e : sk.end_sites) tips.push_back(Vec3{pose(e.parent, 0), pose(e.parent, 1), pose(e.parent, 2)} + e.offset);
  return tips;
}

// True when more than half of the non-root joints of a pose (J, 3) sit on their parent:
// a pose that has lost the rig's shape.
inline bool collapsed(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& pose) {
  const index_t J = sk.joint_count();
  const double extent = largest_extent(pose);
  index_t on_parent = 0;
  for (index_t j = 1; j < J; ++j) {
    const int par = sk.parents[static_cast<std::size_t>(j)];
    if (par < 0) continue;
    double d2 = 0;
    for (int a = 0; a < 3; ++a) d2 += (pose(j, a) - pose(par, a)) * (pose(j, a) - pose(par, a));
    if (std::sqrt(d2) <= 1e-3 * extent) ++on_parent;
  }
  return 2 * on_parent > J - 1;
}
}  // namespace detail

/// The fraction of a skeleton's bones (non-root offsets longer than 1e-6 of the longest) that
/// point along its most common signed axis (within 11 degrees). Rigs built in world space
/// (the zoo, CMU, mixamo) have at most a half along one axis; bind poses with every bone
/// along one axis (the shared dog 0.79, LaFAN 0.76, 3ds Max's Biped chicken 0.62) more.
inline double bones_along_one_axis(const Skeleton& sk) {
  std::array<int, 6> along{};  // +X, -X, +Y, -Y, +Z, -Z
  int bones = 0;
  double longest = 0;
  for (const auto& o : sk.offsets) longest = std::max(longest, norm(o));
  for (std::size_t j = 1; j < sk.offsets.size(); ++j) {
    const Vec3& o = sk.offsets[j];
    const double l = norm(o);
    if (l <= 1e-6 * longest) continue;
    ++bones;
    int b = 0;
    for (int a = 1; a < 3; ++a)
      if (std::abs(o[static_cast<std::size_t>(a)]) > std::abs(o[static_cast<std::size_t>(b)])) b = a;
    if (std::abs(o[static_cast<std::size_t>(b)]) > 0.98 * l) ++along[static_cast<std::size_t>(2 * b + (o[static_cast<std::size_t>(b)] < 0))];
  }
  return bones ? static_cast<double>(*std::max_element(along.begin(), along.end())) / bones : 0.0;
}

/// A pose the rig takes, whatever one frame of a clip does: each joint's local rotation
/// averaged over up to 64 frames spread over the clip (unit quaternions brought onto one
/// hemisphere, summed and normalized: the chordal mean), position channels averaged, and the
/// heading of every root taken out of each frame before its rotation is averaged (a clip that
/// turns would otherwise average its facing away). up_axis: 1 (Y) or 2 (Z) of the file.
/// Returns one frame of channel values (1, C).
inline Motion mean_pose_motion(const Skeleton& sk, const Motion& m, int up_axis) {
  sk.validate();
  const index_t T = m.frames(), J = sk.joint_count(), C = sk.channel_count();
  if (T < 1) throw error("samor::mean_pose_motion: the motion has no frames");
  const int up = up_axis == 2 ? 2 : 1;
  const index_t n = std::min<index_t>(T, 64);
  std::vector<const double*> frames;  // the sampled frames' channel values
  for (index_t k = 0; k < n; ++k) frames.push_back(m.data.data() + (n > 1 ? k * (T - 1) / (n - 1) : 0) * C);
  const auto first = sk.channel_offsets();
  Motion out;
  out.frame_time = m.frame_time;
  out.data = Tensor<double, dynamic_shape<2>>({1, C});
  for (index_t j = 0; j < J; ++j) {
    const bool root = sk.parents[static_cast<std::size_t>(j)] < 0;
    const index_t c0 = first[static_cast<std::size_t>(j)];
    // A root's heading: that of its local axis that stays nearest the floor plane.
    int level = 0;
    if (root) {
      std::array<double, 3> tilt{};
      for (const double* f : frames) {
        Vec3 tr;
        Mat3 r;
        local_transform(sk, j, f, c0, tr, r);
        for (int a = 0; a < 3; ++a) tilt[static_cast<std::size_t>(a)] += std::abs(r[up][a]);
      }
      level = static_cast<int>(std::min_element(tilt.begin(), tilt.end()) - tilt.begin());
    }
    Quat sum{0, 0, 0, 0}, ref{1, 0, 0, 0};
    for (std::size_t i = 0; i < frames.size(); ++i) {
      Vec3 tr;
      Mat3 r;
      local_transform(sk, j, frames[i], c0, tr, r);
      if (root) {
        const Vec3 v{r[0][level], r[1][level], r[2][level]};
        const double heading = up == 1 ? std::atan2(v[0], v[2]) : std::atan2(v[1], v[0]);
        r = axis_rotation(up, -heading) * r;
      }
      Quat q = matrix_to_quat(r);
      if (i == 0) ref = q;
      const double d = q[0] * ref[0] + q[1] * ref[1] + q[2] * ref[2] + q[3] * ref[3];
      for (int a = 0; a < 4; ++a) sum[static_cast<std::size_t>(a)] += d < 0 ? -q[static_cast<std::size_t>(a)] : q[static_cast<std::size_t>(a)];
    }
    const double len = std::sqrt(sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2] + sum[3] * sum[3]);
    const Quat mean = len > 1e-12 ? Quat{sum[0] / len, sum[1] / len, sum[2] / len, sum[3] / len} : ref;
    write_rotation_channels(sk, j, quat_to_matrix(mean), out.data.data(), c0);
    const auto& ch = sk.channels[static_cast<std::size_t>(j)];
    for (std::size_t c = 0; c < ch.size(); ++c) {
      if (is_rotation(ch[c])) continue;
      double v = 0;
      for (const double* f : frames) v += f[c0 + static_cast<index_t>(c)];
      out.data(0, c0 + static_cast<index_t>(c)) = v / static_cast<double>(frames.size());
    }
  }
  return out;
}

/// The pose a rig's body is read from: its own rest pose (OFFSETs, or frame 0's position
/// channels where a file has them; no rotations) when that pose stands the way the clip
/// does (the same up axis, at least half the height of the clip's tallest frame, its mirror
/// plane upright); a rest pose that stands tall but lies on its side (lies_on_its_side: a T-pose
/// authored rolled, its root rolling it back in every frame) turned upright by the quarter or
/// half turn the root's axes say (rest_stood_up: still the rig's own rest pose, not one
/// frame's); MakeHuman's folded poses
/// (the position channels collapse the body) use the OFFSETs alone; rigs whose rest lies
/// flat or stretches the legs along the body (LAFAN, the shared dog) use the clip's mean
/// pose (mean_pose_motion), which one frame's gait phase, a sit or a rear moves less than it
/// moves frame 0, so that every clip of a rig reads the same body from it.
struct StandingPose {
  enum Source { rest, rest_stood_up, offsets, mean_of_motion } source = rest;
  Tensor<double, dynamic_shape<2>> positions;  // (J, 3) file coordinates
  std::vector<Vec3> end_tips;                  // where each End Site ends in that pose
  Mat3 root_rotation = identity3();            // the root's global rotation in it (file axes)
};

namespace detail {
// The pose of a one-frame motion (1, C): positions, End Site tips, the root's rotation.
inline StandingPose single_pose(const Skeleton& sk, const Motion& one, StandingPose::Source source) {
  const index_t J = sk.joint_count();
  const Pose pose = forward_kinematics(sk, one);
  StandingPose sp;
  sp.source = source;
  sp.positions = Tensor<double, dynamic_shape<2>>({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) sp.positions(j, a) = pose.positions(0, j, a);
  const auto ends = end_site_positions(sk, pose);  // (1, E, 3)
  for (index_t e = 0; e < static_cast<index_t>(sk.end_sites.size()); ++e)
    sp.end_tips.push_back({ends(0, e, 0), ends(0, e, 1), ends(0, e, 2)});
  if (J > 0) sp.root_rotation = pose.rotation(0, 0, J);
  return sp;
}
}  // namespace detail

inline StandingPose standing_pose(const CanonicalClip& c) {
  const index_t J = c.skeleton.joint_count();
  Motion frame0 = c.motion;
  frame0.data = c.motion.data.slice(0, 0, 1).eval();
  const StandingPose f0 = detail::single_pose(c.skeleton, frame0, StandingPose::rest);  // frame 0; its source unused
  StandingPose sp;
  const auto rest = unrotated_pose(c.skeleton, c.motion, 0);  // (J, 3)
  const int up = c.frame.up_axis;
  auto height = [&](const Tensor<double, dynamic_shape<2>>& q) {
    double lo = 1e300, hi = -1e300;
    for (index_t j = 0; j < J; ++j) {
      lo = std::min(lo, q(j, up));
      hi = std::max(hi, q(j, up));
    }
    return hi - lo;
  };
  // Against the tallest of up to 16 frames spread over the clip, not frame 0 alone: a clip
  // that starts crouched (a chicken laying an egg) must not make a bind pose look standing.
  double tallest = height(f0.positions);
  Mat3 tallest_root = f0.root_rotation;  // the root's global rotation in that frame (file axes)
  const index_t T = c.motion.frames(), n = std::min<index_t>(T, 16);
  if (n > 1) {
    const Pose sampled = forward_kinematics(c.skeleton, [&] {
      Motion m = c.motion;
      m.data = Tensor<double, dynamic_shape<2>>({n, c.skeleton.channel_count()});
      for (index_t k = 0; k < n; ++k)
        for (index_t ch = 0; ch < c.skeleton.channel_count(); ++ch) m.data(k, ch) = c.motion.data(k * (T - 1) / (n - 1), ch);
      return m;
    }());
    for (index_t k = 0; k < n; ++k) {
      double lo = 1e300, hi = -1e300;
      for (index_t j = 0; j < J; ++j) {
        lo = std::min(lo, sampled.positions(k, j, up));
        hi = std::max(hi, sampled.positions(k, j, up));
      }
      if (hi - lo > tallest) {
        tallest = hi - lo;
        tallest_root = sampled.rotation(k, 0, J);
      }
    }
  }
  auto stands_tall = [&](const Tensor<double, dynamic_shape<2>>& q) {
    return !detail::collapsed(c.skeleton, q) && height(q) >= 0.5 * tallest;
  };
  const bool rest_stands = stands_tall(rest) && detect_up_axis(rest, c.skeleton) == up;
  if (rest_stands && !lies_on_its_side(c.skeleton, rest, up)) {
    sp.positions = rest;
    sp.end_tips = detail::unrotated_end_tips(c.skeleton, rest);
    return sp;
  }
  // A rest pose that lies on its side, or one that does not stand but is no bind pose with the
  // bones along one axis (a bird authored rolled, its wings spanning the height): stood up about
  // the root by the quarter or half turn that brings up the root axis nearest the world's up in
  // the clip's tallest frame (rigs are authored along axes; the nearest axis, not the exact
  // rotation, so that how the clip leans or turns does not move the body it reads), where that
  // stands.
  if (rest_stands || bones_along_one_axis(c.skeleton) < 0.55) {
    Vec3 e_up{0, 0, 0};
    e_up[static_cast<std::size_t>(up)] = 1;
    const Vec3 v = transpose(tallest_root) * e_up;  // the world's up in the root's frame = the rest's file axes
    int axis = 0;
    for (int a = 1; a < 3; ++a)
      if (std::abs(v[static_cast<std::size_t>(a)]) > std::abs(v[static_cast<std::size_t>(axis)])) axis = a;
    Vec3 s_axis{0, 0, 0};
    s_axis[static_cast<std::size_t>(axis)] = v[static_cast<std::size_t>(axis)] < 0 ? -1.0 : 1.0;
    if (dot(s_axis, e_up) < 0.5) {  // the rest's up is another axis: the rest is authored turned
      const Mat3 r = detail::rotation_between(s_axis, e_up);
      const Vec3 root{rest(0, 0), rest(0, 1), rest(0, 2)};
      Tensor<double, dynamic_shape<2>> q({J, 3});  // (J, 3) file coordinates
      for (index_t j = 0; j < J; ++j) {
        const Vec3 p = root + r * (Vec3{rest(j, 0), rest(j, 1), rest(j, 2)} - root);
        for (int a = 0; a < 3; ++a) q(j, a) = p[static_cast<std::size_t>(a)];
      }
      // Its up axis is the clip's by construction; one pose's up-axis cues would be misled by
      // a heading the turn leaves (a T-pose facing +X spans Z as far as Y).
      if (stands_tall(q) && !lies_on_its_side(c.skeleton, q, up)) {
        sp.source = StandingPose::rest_stood_up;
        for (const Vec3& tip : detail::unrotated_end_tips(c.skeleton, rest)) sp.end_tips.push_back(root + r * (tip - root));
        sp.positions = std::move(q);
        sp.root_rotation = r;
        return sp;
      }
    }
  }
  if (detail::collapsed(c.skeleton, f0.positions)) {
    sp.source = StandingPose::offsets;
    sp.positions = rest_positions(c.skeleton);
    sp.end_tips = detail::unrotated_end_tips(c.skeleton, sp.positions);
    return sp;
  }
  return detail::single_pose(c.skeleton, mean_pose_motion(c.skeleton, c.motion, up), StandingPose::mean_of_motion);
}

/// Where a clip travels, in its root joint's frame (the file axes of the rig's unrotated rest
/// pose): the root's steps summed in the root's own frame of each frame, along the floor. Legged
/// characters mostly walk forward. nullopt where the clip travels less than its body's extent
/// that way (an idle clip). A hint for rest_frame on a rest pose that does not say where its
/// front is (part_slots). `into`: a rotation from the root's frame into the axes of the pose the
/// hint is for, applied before the floor is taken (a rest pose stood up: its root_rotation).
inline std::optional<Vec3> travel_forward(const CanonicalClip& c, const Mat3& into = identity3()) {
  const index_t T = c.positions.extents()[0], J = c.skeleton.joint_count();
  if (T < 2 || J < 1) return std::nullopt;
  const Mat3 turn = c.frame.axis_turn();
  Vec3 sum{0, 0, 0};
  for (index_t t = 0; t + 1 < T; ++t) {
    const Vec3 step{c.positions(t + 1, 0, 0) - c.positions(t, 0, 0), 0.0, c.positions(t + 1, 0, 2) - c.positions(t, 0, 2)};
    sum = sum + transpose(turn) * (transpose(c.global_rotations[static_cast<std::size_t>(t * J)]) * step);
  }
  const Vec3 up = c.frame.up_axis == 2 ? Vec3{0, 0, 1} : Vec3{0, 1, 0};
  sum = into * sum;
  sum = sum - up * dot(sum, up);  // along the floor of the pose
  if (norm(sum) < 1.0) return std::nullopt;  // normalized units: the rest pose's extent
  return sum;
}

/// The rig's left in its root joint's frame (the turned axes of CanonicalFrame), for
/// True for a rig whose zero-rotation pose is a bind pose no body takes: most bones along one
/// axis (bones_along_one_axis >= 0.55) and a rest pose that does not stand the way its clips
/// do (standing_pose reads the body from the motion).
/// `sp`: the clip's standing_pose(c), where the caller has it already.
inline bool degenerate_bind_pose(const CanonicalClip& c, const StandingPose& sp) {
  return bones_along_one_axis(c.skeleton) >= 0.55 && sp.source == StandingPose::mean_of_motion;
}
inline bool degenerate_bind_pose(const CanonicalClip& c) { return degenerate_bind_pose(c, standing_pose(c)); }

/// canonicalize(): the body's left (rest_frame on the standing pose: the plane that mirrors its
/// limbs) carried into the root's frame and snapped to the nearest axis (bind poses are
/// authored along axes). The left rather than the forward, because it stays put when the body
/// pitches (the shared dog's clips start standing, sitting or rearing: the forward in its root's
/// frame varies between them, the left is its root's +Z in every one).
/// Only legged rigs in a degenerate bind pose (degenerate_bind_pose: the shared dog, LaFAN,
/// the chicken) are read this way: a rig that stands in its rest pose is authored facing +Z,
/// as BVH has it, and keeps the default +X; so does one without legs (a snake, a fish, a
/// robot arm, whose bones also lie along one axis), whose left nothing tells reliably.
/// `sp`: the clip's standing_pose(c).
inline Vec3 rig_left(const CanonicalClip& c, const StandingPose& sp) {
  if (sp.source != StandingPose::mean_of_motion || bones_along_one_axis(c.skeleton) < 0.55) return {1, 0, 0};
  // A body that rises from the floor (its height at least 0.3 of its largest extent in the
  // first frame): a swimming fish's fins say nothing reliable about its left.
  {
    const int up = c.frame.up_axis;
    double lo = 1e300, hi = -1e300;
    for (index_t j = 0; j < sp.positions.extents()[0]; ++j) {
      lo = std::min(lo, sp.positions(j, up));
      hi = std::max(hi, sp.positions(j, up));
    }
    if (hi - lo < 0.3 * largest_extent(sp.positions)) return {1, 0, 0};
  }
  // One pose can mislead the mirror plane (a leg in mid-swing): seven frames spread over the
  // clip vote, and only a clear majority of them moves the left off the default.
  const Pose pose = forward_kinematics(c.skeleton, c.motion);
  const index_t T = c.motion.frames(), J = c.skeleton.joint_count();
  const index_t n = std::min<index_t>(T, 7);
  const Mat3 turn = c.frame.axis_turn();
  std::array<int, 6> votes{};  // +X, -X, +Y, -Y, +Z, -Z
  Tensor<double, dynamic_shape<2>> at({J, 3});  // (J, 3) one frame, file coordinates
  for (index_t k = 0; k < n; ++k) {
    const index_t t = n > 1 ? k * (T - 1) / (n - 1) : 0;
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) at(j, a) = pose.positions(t, j, a);
    const RestFrame body = rest_frame(c.skeleton, at, c.frame.up_axis);
    if (!body.mirrored) continue;
    const Vec3 local = turn * (transpose(pose.rotation(t, 0, J)) * body.left);  // root frame, turned axes
    int best = 0;
    for (int a = 1; a < 3; ++a)
      if (std::abs(local[static_cast<std::size_t>(a)]) > std::abs(local[static_cast<std::size_t>(best)]) + 1e-9) best = a;
    ++votes[static_cast<std::size_t>(2 * best + (local[static_cast<std::size_t>(best)] < 0 ? 1 : 0))];
  }
  const auto top = static_cast<int>(std::max_element(votes.begin(), votes.end()) - votes.begin());
  if (2 * votes[static_cast<std::size_t>(top)] <= n) return {1, 0, 0};
  Vec3 axis{0, 0, 0};
  axis[static_cast<std::size_t>(top / 2)] = top % 2 ? -1.0 : 1.0;
  return axis;
}
inline Vec3 rig_left(const CanonicalClip& c) { return rig_left(c, standing_pose(c)); }

/// The body's stretched length: the longest path between two joints through the tree, as the
/// sum of the OFFSETs' lengths along it (fingertip to toe of a human, nose to tail tip of a dog,
/// a snake's length). It depends on the rig alone, not on any pose, and is a fixed multiple of the
/// extent of a T-pose or of a standing quadruped's rest pose (standing_extent_per_stretched_length).
inline double stretched_length(const Skeleton& sk) {
  const auto J = static_cast<std::size_t>(sk.joint_count());
  std::vector<double> down(J, 0.0), best(J, 0.0), second(J, 0.0);  // longest path below j; its two longest branches
  double longest = 0;
  for (std::size_t j = J; j-- > 0;) {  // children come after their parents
    down[j] = best[j];
    longest = std::max(longest, best[j] + second[j]);
    const int par = sk.parents[j];
    if (par < 0) continue;
    const double branch = norm(sk.offsets[j]) + down[j];
    const auto p = static_cast<std::size_t>(par);
    if (branch > best[p]) {
      second[p] = best[p];
      best[p] = branch;
    } else if (branch > second[p]) {
      second[p] = branch;
    }
  }
  return longest;
}

/// The largest extent of a standing rest pose over the rig's stretched length: the median over
/// the zoo's legged families (humans 0.67-0.71, quadrupeds 0.65, insects 0.62, spiders 0.48,
/// crabs 0.80, birds 0.90, robot dogs 0.57; 10 characters each) and near what real rigs have
/// (CMU 0.64, the classic 18-joint rig 0.72). Turns a stretched length into the size the
/// canonical scale reads off a rest pose.
inline constexpr double standing_extent_per_stretched_length = 0.66;

/// Which way canonicalize_rig turns a clip at frame 0: the root's +Z to +Z (BVH's convention,
/// what the tokenizer's clips use), or the rig's own forward (rig_left: rigs whose root is
/// authored another way face where they walk; what inspection, rendering and viewing use).
enum class RigFacing { root_z, rig_left };

/// canonicalize() for a rig as a whole. Facing as `facing` says. Scale: from the rest pose as
/// canonicalize() has it, except for a rig whose zero pose is a degenerate bind pose
/// (degenerate_bind_pose: bones end to end along one axis, the extent of no pose the
/// character takes), whose scale comes from its stretched length (times
/// standing_extent_per_stretched_length: the size a standing rest pose's extent measures), the
/// same for every clip of the rig whatever the clip does (a mean or first pose is not: a
/// pecking chicken's differs from a walking one's by 15 %). Positions follow the scale.
/// `standing`, where given, receives the clip's standing_pose (it does not depend on the facing
/// or the scale), so that a caller reading the rig from it (part_slots, standing_anchor) does not
/// compute it again.
/// The root's rotation relative to its facing in the standing pose `sp`, canonical axes
/// (CanonicalFrame::root_standing): R_y(-facing) * R, R the standing root's rotation as the
/// canonical frame writes rotations (conjugated by the axis turn).
inline Mat3 root_standing_rotation(const CanonicalClip& c, const StandingPose& sp) {
  const Mat3 turn = c.frame.axis_turn();
  const Mat3 r = turn * sp.root_rotation * transpose(turn);
  return axis_rotation(1, -facing_yaw(r, c.frame.root_left)) * r;
}

inline CanonicalClip canonicalize_rig(const Skeleton& sk, const Motion& m, double fps = 20.0,
                                      RigFacing facing = RigFacing::rig_left, StandingPose* standing = nullptr) {
  CanonicalClip c = canonicalize(sk, m, fps);
  StandingPose sp = standing_pose(c);
  if (facing == RigFacing::rig_left) {
    const Vec3 left = rig_left(c, sp);
    if (!(left[0] == 1.0)) c = canonicalize(sk, m, fps, left);
  }
  const bool degenerate = degenerate_bind_pose(c, sp);
  c.frame.root_standing = root_standing_rotation(c, sp);
  if (standing) *standing = std::move(sp);
  if (!degenerate) return c;
  const double extent = standing_extent_per_stretched_length * stretched_length(sk);
  if (!(extent > 0) || !std::isfinite(extent)) return c;
  const double k = (1.0 / extent) / c.frame.scale;  // new scale over old
  c.frame.scale = 1.0 / extent;
  double* p = c.positions.data();
  for (index_t i = 0, n = c.positions.size(); i < n; ++i) p[i] *= k;
  return c;
}

/// The rig's standing pose `sp` (standing_pose(c)) in the clip's canonical frame, normalized
/// units (J, 3): the file's axes turned Y-up, the pose turned about +Y so that its root faces +Z
/// as the clip faces at frame 0 (facing_yaw with the clip's root_left), scaled by the clip's
/// scale, the root above the origin and the lowest joint on the floor. A property of the rig,
/// where frame 0 is one of the clip's: every clip of a rig that stands in its rest pose gives
/// the same, and a rig in a degenerate bind pose its mean pose. The tokenizer's pose anchor and
/// the metrics' body height (data::MotionClip::rest).
inline Tensor<double, dynamic_shape<2>> standing_anchor(const CanonicalClip& c, const StandingPose& sp) {
  const index_t J = c.skeleton.joint_count();
  const Mat3 turn = c.frame.axis_turn();
  const Mat3 rot = axis_rotation(1, -facing_yaw(turn * sp.root_rotation * transpose(turn), c.frame.root_left)) * turn;
  Tensor<double, dynamic_shape<2>> out({J, 3});
  double floor = 1e300;
  for (index_t j = 0; j < J; ++j) {
    const Vec3 q = rot * Vec3{sp.positions(j, 0), sp.positions(j, 1), sp.positions(j, 2)};
    for (int a = 0; a < 3; ++a) out(j, a) = q[static_cast<std::size_t>(a)];
    floor = std::min(floor, q[1]);
  }
  if (J == 0) return out;
  const Vec3 origin{out(0, 0), floor, out(0, 2)};
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) out(j, a) = (out(j, a) - origin[static_cast<std::size_t>(a)]) * c.frame.scale;
  return out;
}

}  // namespace samor
// ---- end samor/skeleton/rest_frame.hpp ----
// ---- begin samor/skeleton/slot_names.hpp ----
// What a joint's name says about its part slot, in any of the conventions names.hpp
// normalizes: a side (left / right) and a kind (head, tail, spine, root, arm-like front limb,
// hind limb, or an unqualified leg). part_slots.hpp lets names decide where they speak
// clearly and geometry where they are silent.
//
//   name_slot_hint(normalize_joint_name("mixamorig:LeftForeArm"));  // {left, front}
//   name_slot_hint(normalize_joint_name("Bip01 R Thigh"));          // {right, leg}
//   name_slot_hint(normalize_joint_name("BN_Ear_L_01"));            // {left, head}
//
// Words are whole word pieces, so "earth" is no ear and "Hips" is not "hip". Deliberately
// narrow: a word that names different things on different rigs ("back": a spine joint or,
// with "leg", a hind leg; "middle": a finger or a hexapod's middle leg) says nothing alone.

#include <algorithm>
#include <initializer_list>
#include <string>

// ---- begin samor/skeleton/names.hpp ----
// Joint-name normalization: "mixamorig:LeftForeArm", "Bip01 L Forearm", "wing_L1",
// "l_elbow", "DEF-thigh.L" -> lower-case word pieces plus a side. Namespaces (up to
// the last ':'), rig prefixes (Bip01, ORG_, DEF_, BN_ ...), camelCase, separators and
// digit runs are split; the side comes from Left/Right words, standalone L/R pieces,
// and .L / _l / l_ style markers.

#include <algorithm>
#include <cctype>
#include <string>
#include <string_view>
#include <vector>

namespace samor {

/// Which side of the body a joint name says it is on.
enum class NameSide { none, left, right };

/// A joint name as the name embedder sees it.
struct NormalizedName {
  std::vector<std::string> pieces;  // lower-case words and numbers, side words removed
  NameSide side = NameSide::none;
  /// "left fore arm" style text: side word first, then the pieces.
  std::string text() const {
    std::string s = side == NameSide::left ? "left" : side == NameSide::right ? "right" : "";
    for (const auto& p : pieces) s += (s.empty() ? "" : " ") + p;
    return s;
  }
};

namespace detail {

inline std::string lower(std::string_view s) {
  std::string r(s);
  for (auto& c : r) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return r;
}

// Splits on separators, camelCase boundaries and letter/digit boundaries.
inline std::vector<std::string> split_words(std::string_view s) {
  std::vector<std::string> out;
  std::string cur;
  auto flush = [&] {
    if (!cur.empty()) out.push_back(cur);
    cur.clear();
  };
  for (std::size_t i = 0; i < s.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    if (!std::isalnum(c)) {
      flush();
      continue;
    }
    if (!cur.empty()) {
      const unsigned char prev = static_cast<unsigned char>(cur.back());
      const bool digit_change = (std::isdigit(prev) != 0) != (std::isdigit(c) != 0);
      const bool camel = std::islower(prev) && std::isupper(c);
      // "HTMLParser" -> "HTML", "Parser": an upper followed by upper+lower starts a word.
      const bool acronym_end = std::isupper(prev) && std::isupper(c) && i + 1 < s.size() &&
                               std::islower(static_cast<unsigned char>(s[i + 1]));
      if (digit_change || camel || acronym_end) flush();
    }
    cur.push_back(static_cast<char>(c));
  }
  flush();
  return out;
}

}  // namespace detail

/// Normalizes a joint name (see the header comment).
inline NormalizedName normalize_joint_name(std::string_view raw) {
  NormalizedName n;
  std::string_view s = raw;
  if (const auto colon = s.rfind(':'); colon != std::string_view::npos) s = s.substr(colon + 1);  // namespaces
  // Blender-style suffix side markers: ".L", ".R", "_L", "_R", "-L", " L" at the end (any case).
  auto strip_suffix_side = [&]() {
    if (s.size() >= 3) {
      const char sep = s[s.size() - 2], c = static_cast<char>(std::tolower(static_cast<unsigned char>(s.back())));
      if ((sep == '.' || sep == '_' || sep == '-' || sep == ' ') && (c == 'l' || c == 'r')) {
        n.side = c == 'l' ? NameSide::left : NameSide::right;
        s = s.substr(0, s.size() - 2);
      }
    }
  };
  strip_suffix_side();
  auto words = detail::split_words(s);
  std::vector<std::string> lw;
  for (const auto& w : words) lw.push_back(detail::lower(w));
  // Rig prefixes.
  static const char* prefixes[] = {"bip", "org", "def", "mch", "bn", "jnt", "jt", "bone", "mixamorig", "rig", "cc", "base"};
  while (!lw.empty()) {
    const std::string& f = lw.front();
    bool is_prefix = std::find_if(std::begin(prefixes), std::end(prefixes), [&](const char* p) { return f == p; }) !=
                     std::end(prefixes);
    if (f == "bip" && lw.size() > 1 && std::all_of(lw[1].begin(), lw[1].end(), ::isdigit)) {
      lw.erase(lw.begin(), lw.begin() + 2);  // "Bip01"
      continue;
    }
    if (!is_prefix || lw.size() == 1) break;
    lw.erase(lw.begin());
  }
  // Side words and standalone l / r pieces (only where another piece remains).
  std::vector<std::string> kept;
  for (std::size_t i = 0; i < lw.size(); ++i) {
    const std::string& w = lw[i];
    const bool single = (w == "l" || w == "r") && lw.size() > 1;
    if (w == "left" || (single && w == "l")) {
      if (n.side == NameSide::none) n.side = NameSide::left;
      continue;
    }
    if (w == "right" || (single && w == "r")) {
      if (n.side == NameSide::none) n.side = NameSide::right;
      continue;
    }
    kept.push_back(w);
  }
  // Digits: drop leading zeros ("01" -> "1").
  for (auto& w : kept)
    if (std::all_of(w.begin(), w.end(), ::isdigit)) {
      const auto nz = w.find_first_not_of('0');
      w = nz == std::string::npos ? "0" : w.substr(nz);
    }
  n.pieces = std::move(kept);
  return n;
}

}  // namespace samor
// ---- end samor/skeleton/names.hpp ----

namespace samor {

/// The kind of body part a name says a joint belongs to.
enum class NameKind {
  none,   // the name says nothing about the part
  root,   // hips, pelvis, root (no side)
  spine,  // spine, chest, torso, thorax, back (no side)
  head,   // neck, head and what is on the head: jaw, eyes, ears, brows, mouth, nose, beak, antennae, horns
  tail,   // tail
  front,  // arm-like limbs: clavicle, shoulder, arm, elbow, hand, fingers, wings, claws; "front" / "fore" legs
  hind,   // "hind" / "rear" / "back" legs
  leg,    // a leg word without front or hind: hind when it is its side's one leg beside an arm or wing
};

inline const char* name_kind_name(NameKind k) {
  static const char* names[] = {"none", "root", "spine", "head", "tail", "front", "hind", "leg"};
  return names[static_cast<int>(k)];
}

/// A name's side and kind.
struct NameSlotHint {
  NameSide side = NameSide::none;
  NameKind kind = NameKind::none;
  bool fore_foot = false;  // front only through "fore" beside a foot word ("RightForeFoot"): the
                           // front of a foot on a leg, a front foot on a foreleg (its parent decides)
};

/// What a normalized joint name says (see the header comment).
inline NameSlotHint name_slot_hint(const NormalizedName& n) {
  auto has = [&](std::initializer_list<const char*> words) {
    return std::any_of(n.pieces.begin(), n.pieces.end(), [&](const std::string& p) {
      return std::any_of(words.begin(), words.end(), [&](const char* w) { return p == w; });
    });
  };
  NameSlotHint h;
  h.side = n.side;
  const bool leg_word = has({"leg", "legs", "upleg", "upperleg", "lowerleg", "thigh", "calf", "knee", "shin", "foot", "feet",
                             "ankle", "toe", "toes", "toebase", "heel", "femur", "tibia", "tarsus", "metatarsus", "horselink",
                             "hallux"});  // not "paw" or "hoof": a front limb's too
  if (has({"tail"})) h.kind = NameKind::tail;
  else if (has({"head", "headend", "headtop", "neck", "skull", "jaw", "chin", "eye", "eyes", "eyelid", "eyeball", "eyebrow",
                "brow", "ear", "ears", "mouth", "lip", "lips", "tongue", "teeth", "tooth", "nose", "beak", "cheek",
                "mandible", "antenna", "antennae", "horn", "snout", "muzzle", "forehead"}) &&
           !leg_word)
    h.kind = NameKind::head;
  else if (has({"hind", "rear"}) || (has({"back"}) && leg_word)) h.kind = NameKind::hind;
  else if (const bool front_word = has({"front", "foreleg", "arm", "upperarm", "forearm", "lowerarm", "clavicle", "collar",
                                         "shoulder", "elbow", "wrist", "hand", "palm", "metacarpal", "finger", "fingers", "thumb",
                                         "pinky", "wing", "claw", "pincer", "chela"});
           front_word || has({"fore"})) {
    h.kind = NameKind::front;
    h.fore_foot = !front_word && leg_word;  // "fore" alone beside a foot word
  }
  else if (leg_word || (has({"hip"}) && n.side != NameSide::none)) h.kind = NameKind::leg;  // SMPL's L_Hip: the thigh
  else if (n.side == NameSide::none && has({"hips", "pelvis", "root"})) h.kind = NameKind::root;
  else if (n.side == NameSide::none && has({"spine", "chest", "torso", "thorax", "back", "lowerback", "upperback", "waist"}))
    h.kind = NameKind::spine;
  return h;
}

}  // namespace samor
// ---- end samor/skeleton/slot_names.hpp ----

namespace samor {

/// The functional part slots.
enum class PartSlot : int { root = 0, spine, head, tail, front_left, front_right, hind_left, hind_right };
inline constexpr int part_slot_count = 8;

inline const char* part_slot_name(PartSlot s) {
  static const char* names[] = {"root",       "spine",       "head",      "tail",
                                "front_left", "front_right", "hind_left", "hind_right"};
  return names[static_cast<int>(s)];
}
/// Parses "hind_left" etc.; throws samor::error on an unknown name.
inline PartSlot part_slot_from_name(const std::string& n) {
  for (int i = 0; i < part_slot_count; ++i)
    if (n == part_slot_name(static_cast<PartSlot>(i))) return static_cast<PartSlot>(i);
  throw error("samor: unknown part slot '" + n + "' (expected root, spine, head, tail, front_left, front_right, "
              "hind_left or hind_right)");
}

/// Soft slot labels of a skeleton's joints.
struct PartSlots {
  Tensor<float, dynamic_shape<2>> labels;  // (J, 8), rows sum to 1
  std::vector<PartSlot> hard;              // argmax per joint
  std::vector<PartSlot> geometric;         // per joint: what the tree and the pose alone say
  std::vector<bool> by_name;               // per joint: its name (or its chain's) decided the slot
  /// True where the name decided a slot other than the one geometry found.
  bool names_disagree(index_t j) const {
    const auto k = static_cast<std::size_t>(j);
    return k < by_name.size() && by_name[k] && hard[k] != geometric[k];
  }
  /// True when some joint has weight in slot s (slots a rig lacks get no target).
  bool present(PartSlot s) const {
    for (index_t j = 0; j < labels.extents()[0]; ++j)
      if (labels(j, static_cast<int>(s)) > 0) return true;
    return false;
  }
};

namespace detail {
// The root chain: joint 0, and while a joint of it has one child sitting where it does, that
// child (a static root above the real one, as some exporters write "joint_Root" -> "Hips").
// All of it is the root slot; the last joint is the body's real root.
inline std::vector<int> root_chain(const Skeleton& sk) {
  std::vector<int> chain;
  if (sk.joint_count() == 0) return chain;
  double longest = 0;
  for (const auto& o : sk.offsets) longest = std::max(longest, norm(o));
  chain.push_back(0);
  for (;;) {
    int only = -1, count = 0;
    for (index_t c = chain.back() + 1; c < sk.joint_count(); ++c)
      if (sk.parents[static_cast<std::size_t>(c)] == chain.back()) {
        only = static_cast<int>(c);
        ++count;
      }
    if (count != 1 || norm(sk.offsets[static_cast<std::size_t>(only)]) > 1e-3 * longest) return chain;
    chain.push_back(only);
  }
}

// Sets the joints of the root chain to the root slot.
inline void mark_root_chain(const Skeleton& sk, PartSlots& s) {
  for (int j : root_chain(sk)) {
    for (int k = 0; k < part_slot_count; ++k) s.labels(j, k) = k == static_cast<int>(PartSlot::root) ? 1.f : 0.f;
    s.hard[static_cast<std::size_t>(j)] = PartSlot::root;
  }
}
}  // namespace detail

/// Part slots from the tree and a pose of the skeleton alone (steps 1-5 of the header, no
/// names): joint positions (J, 3) in file coordinates. Use the rest pose (part_slots(sk)) when
/// the rig has a natural one, or a pose of its motion (standing_pose): some rigs are authored in a degenerate bind pose (every bone
/// along one axis), where only their motion shows the body.
/// up_axis: 1 (Y) or 2 (Z) when known (CanonicalFrame::up_axis of a clip), 0 to detect.
/// forward_hint: see rest_frame.
inline PartSlots geometric_part_slots(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest0, int up_axis = 0,
                                      const std::vector<Vec3>& end_tips = {}, const std::optional<Vec3>& forward_hint = {}) {
  sk.validate();
  const index_t J = sk.joint_count();
  // A static root above the real one sits wherever the exporter left it: it takes the real
  // root's place, so that it changes neither the body axes nor the extent nor the floor.
  const auto chain = detail::root_chain(sk);
  Tensor<double, dynamic_shape<2>> pose = rest0;  // (J, 3)
  for (int j : chain)
    for (int a = 0; a < 3; ++a) pose(j, a) = rest0(chain.back(), a);
  const RestFrame body = rest_frame(sk, pose, up_axis, end_tips, forward_hint);
  std::vector<Vec3> p(static_cast<std::size_t>(J));
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  for (index_t j = 0; j < J; ++j) {
    p[static_cast<std::size_t>(j)] = body.to_body(Vec3{pose(j, 0), pose(j, 1), pose(j, 2)});
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], p[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)]);
      hi[a] = std::max(hi[a], p[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)]);
    }
  }
  const double extent = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-12});
  const Vec3 root = p[0];
  for (auto& q : p) q = (q - root) * (1.0 / extent);  // root at the origin, extent 1
  auto x = [&](index_t j) { return p[static_cast<std::size_t>(j)][0]; };
  auto score = [&](index_t j) { return p[static_cast<std::size_t>(j)][2] + p[static_cast<std::size_t>(j)][1]; };
  const double central_eps = 0.03;
  double floor_y = 1e300;
  for (const auto& q : p) floor_y = std::min(floor_y, q[1]);

  std::vector<std::vector<int>> kids(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0) kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  auto path_to = [&](int leaf) {
    std::vector<int> path;
    for (int j = leaf; j >= 0; j = sk.parents[static_cast<std::size_t>(j)]) path.push_back(j);
    std::reverse(path.begin(), path.end());
    return path;
  };
  // The head tip ends the longest chain outside the mirrored limbs; a tail tip is
  // another such leaf behind the root, off the head's path.
  const int head_leaf = body.head_leaf >= 0 && path_to(body.head_leaf).front() == 0 ? body.head_leaf : -1;
  int tail_leaf = -1;
  {
    std::vector<bool> on_head(static_cast<std::size_t>(J), false);
    if (head_leaf >= 0)
      for (int j : path_to(head_leaf)) on_head[static_cast<std::size_t>(j)] = true;
    for (index_t jj = 0; jj < J; ++jj) {
      const int l = static_cast<int>(jj);
      if (on_head[static_cast<std::size_t>(l)] || body.in_pair[static_cast<std::size_t>(l)] || path_to(l).front() != 0)
        continue;
      // Away from the head (behind the root, or curled up but pointing away from the head
      // end) and not far to a side (tails wag, so the side test is loose).
      const Vec3 hd = head_leaf >= 0 ? p[static_cast<std::size_t>(head_leaf)] : Vec3{0, 0, 1};
      const bool behind = p[static_cast<std::size_t>(l)][2] < -0.1 || dot(p[static_cast<std::size_t>(l)], hd) < 0;
      if (!behind || std::abs(x(l)) > 0.3 || norm(p[static_cast<std::size_t>(l)]) < 0.05) continue;
      // Branching off the head's path close to the root (within two joints).
      const auto path = path_to(l);
      std::size_t shared = 0;
      while (shared < path.size() && on_head[static_cast<std::size_t>(path[shared])]) ++shared;
      if (shared > 3) continue;
      if (tail_leaf < 0 || sk.depth(l) > sk.depth(tail_leaf)) tail_leaf = l;
    }
  }
  std::vector<int> torso = head_leaf >= 0 ? path_to(head_leaf) : std::vector<int>{0};
  std::vector<int> tail_path = tail_leaf >= 0 ? path_to(tail_leaf) : std::vector<int>{};
  std::vector<int> on_path(static_cast<std::size_t>(J), 0);  // 1 torso, 2 tail
  for (int j : torso) on_path[static_cast<std::size_t>(j)] = 1;
  for (int j : tail_path)
    if (!on_path[static_cast<std::size_t>(j)]) on_path[static_cast<std::size_t>(j)] = 2;

  // Subtrees hanging off the paths.
  struct Limb {
    int start, attach;
    double cx, score, reach;  // side, rank, farthest joint from the attachment
    bool down;
  };
  std::vector<Limb> limbs;
  auto subtree = [&](int s) {
    std::vector<int> out{s};
    for (std::size_t i = 0; i < out.size(); ++i)
      for (int c : kids[static_cast<std::size_t>(out[i])]) out.push_back(c);
    return out;
  };
  auto torso_index = [&](int j) {
    const auto it = std::find(torso.begin(), torso.end(), j);
    return it == torso.end() ? -1 : static_cast<int>(it - torso.begin());
  };
  int last_pair_attach = static_cast<int>(torso.size());  // torso index; none: nothing is neck
  for (std::size_t k = 0; k < torso.size(); ++k)
    for (int c : kids[static_cast<std::size_t>(torso[k])])
      if (body.in_pair[static_cast<std::size_t>(c)])
        last_pair_attach = last_pair_attach == static_cast<int>(torso.size()) ? static_cast<int>(k)
                                                                              : std::max(last_pair_attach, static_cast<int>(k));
  // Joints that carry limbs: the paths, and central unpaired subtrees hanging off them
  // (a separate pelvis under the root that holds the legs), added as they are found.
  std::vector<bool> trunk(static_cast<std::size_t>(J), false);
  for (index_t j = 0; j < J; ++j) trunk[static_cast<std::size_t>(j)] = on_path[static_cast<std::size_t>(j)] != 0;
  for (index_t j = 0; j < J; ++j) {
    if (!trunk[static_cast<std::size_t>(j)]) continue;
    for (int c : kids[static_cast<std::size_t>(j)]) {
      if (on_path[static_cast<std::size_t>(c)]) continue;
      const auto st = subtree(c);
      double cx = 0, miny = 1e300, reach = 0;
      for (int k : st) {
        cx += x(k);
        miny = std::min(miny, p[static_cast<std::size_t>(k)][1]);
        reach = std::max(reach, norm(p[static_cast<std::size_t>(k)] - p[static_cast<std::size_t>(j)]));
      }
      cx /= static_cast<double>(st.size());
      const bool at_head_end = !torso.empty() && static_cast<int>(j) == torso.back() && head_leaf >= 0;
      // Beyond the last mirrored limb on the torso (the neck and head), an unpaired
      // subtree is part of the head however it turns (a chicken's beak bone).
      const bool on_neck = on_path[static_cast<std::size_t>(j)] == 1 && torso_index(static_cast<int>(j)) > last_pair_attach &&
                           !body.in_pair[static_cast<std::size_t>(c)];
      // Off the tail, only what stands on the floor is a limb (hind legs of a rig rooted
      // in its spine); tail feathers and fins are tail.
      const bool tail_part = on_path[static_cast<std::size_t>(j)] == 2 && miny > floor_y + 0.1;
      // Central subtrees (the head end, the neck, tail parts, a central pelvis) are no limbs:
      // they take the slot of where they attach, later, from their parent.
      if (at_head_end || on_neck || tail_part) continue;
      if (!body.in_pair[static_cast<std::size_t>(c)] && std::abs(cx) < central_eps) {
        trunk[static_cast<std::size_t>(c)] = true;  // children come later in parent order
        continue;
      }
      const double attach_y = p[static_cast<std::size_t>(j)][1];
      // The side from where the limb leaves the mid-plane (its first joint clearly to one
      // side): a centroid would follow the gait's swing, and a clavicle that starts on
      // the mid-plane (pybvh's shoulders sit 0.02 units across it) says nothing.
      double side_x = cx;
      for (int k : st)
        if (std::abs(x(k)) > central_eps) {
          side_x = x(k);
          break;
        }
      // Ranked by where the limb leaves the torso: its attachment, then its first joint
      // (a spider's legs all leave one joint).
      limbs.push_back(
          {c, static_cast<int>(j), side_x, score(j) + 0.5 * score(c), reach, miny < attach_y - 0.15 && attach_y <= 0.05});
    }
  }
  // A limb reaches away from the body: what reaches less than a quarter as far as the
  // longest limb (a face's bones, which MakeHuman gives in mirrored pairs; a chelicera; a
  // head's end bone turned aside) belongs to where it attaches.
  double longest = 0;
  for (const Limb& l : limbs) longest = std::max(longest, l.reach);
  std::erase_if(limbs, [&](const Limb& l) { return l.reach < 0.25 * longest; });
  // Two same-shaped limbs leaving one joint, and only two, are a left and a right one (a
  // spider's eight legs leaving one joint are not: four of them share each side).
  auto paired_at = [&](int attach) {
    int n = 0;
    for (const Limb& l : limbs) n += l.attach == attach && body.in_pair[static_cast<std::size_t>(l.start)];
    return n;
  };
  for (std::size_t a = 0; a < limbs.size(); ++a)
    for (std::size_t b = a + 1; b < limbs.size(); ++b) {
      if (limbs[a].attach != limbs[b].attach || paired_at(limbs[a].attach) != 2) continue;
      if (!body.in_pair[static_cast<std::size_t>(limbs[a].start)] || !body.in_pair[static_cast<std::size_t>(limbs[b].start)])
        continue;
      if ((limbs[a].cx > 0) != (limbs[b].cx > 0)) continue;
      Limb& lower = limbs[a].cx < limbs[b].cx ? limbs[a] : limbs[b];
      lower.cx = -std::abs(lower.cx) - 1e-9;
      Limb& upper = limbs[a].cx < limbs[b].cx ? limbs[b] : limbs[a];
      upper.cx = std::abs(upper.cx) + 1e-9;
    }
  // Front / hind per side.
  std::vector<std::array<double, part_slot_count>> lab(static_cast<std::size_t>(J));
  for (auto& r : lab) r.fill(0.0);
  std::vector<double> front_weight(limbs.size(), 0.0);
  for (int side = 0; side < 2; ++side) {  // 0: left (+x), 1: right
    std::vector<std::size_t> ids;
    for (std::size_t i = 0; i < limbs.size(); ++i)
      if ((limbs[i].cx > 0) == (side == 0)) ids.push_back(i);
    std::sort(ids.begin(), ids.end(), [&](std::size_t a, std::size_t b) { return limbs[a].score > limbs[b].score; });
    const std::size_t n = ids.size();
    if (n == 1) {
      front_weight[ids[0]] = limbs[ids[0]].down ? 0.0 : 1.0;
    } else {
      for (std::size_t r = 0; r < n; ++r) {
        if (n % 2 == 1 && r == n / 2) front_weight[ids[r]] = 0.5;
        else front_weight[ids[r]] = r < n / 2 ? 1.0 : 0.0;
      }
    }
  }
  // The last torso joint where a front limb attaches.
  int last_front_attach = -1;
  for (std::size_t i = 0; i < limbs.size(); ++i)
    if (front_weight[i] > 0) {
      const auto it = std::find(torso.begin(), torso.end(), limbs[i].attach);
      if (it != torso.end()) last_front_attach = std::max(last_front_attach, static_cast<int>(it - torso.begin()));
    }
  // Torso path: root, spine, head.
  lab[0][static_cast<int>(PartSlot::root)] = 1.0;
  const std::size_t L = torso.size();
  for (std::size_t k = 1; k < L; ++k) {
    bool head;
    if (last_front_attach >= 0) head = static_cast<int>(k) > last_front_attach;
    else head = static_cast<double>(k) >= 0.7 * static_cast<double>(L - 1) && L > 2;
    lab[static_cast<std::size_t>(torso[k])][static_cast<int>(head ? PartSlot::head : PartSlot::spine)] = 1.0;
  }
  for (int j : tail_path)
    if (on_path[static_cast<std::size_t>(j)] == 2) lab[static_cast<std::size_t>(j)][static_cast<int>(PartSlot::tail)] = 1.0;
  // Limbs.
  for (std::size_t i = 0; i < limbs.size(); ++i) {
    const bool left = limbs[i].cx > 0;
    const PartSlot f = left ? PartSlot::front_left : PartSlot::front_right;
    const PartSlot h = left ? PartSlot::hind_left : PartSlot::hind_right;
    for (int k : subtree(limbs[i].start)) {
      lab[static_cast<std::size_t>(k)][static_cast<int>(f)] = front_weight[i];
      lab[static_cast<std::size_t>(k)][static_cast<int>(h)] = 1.0 - front_weight[i];
    }
  }
  // Central subtrees, other trees and anything left: inherit from the parent (parents
  // come first, so one pass suffices).
  for (index_t j = 1; j < J; ++j) {
    double s = 0;
    for (double v : lab[static_cast<std::size_t>(j)]) s += v;
    if (s > 0) continue;
    const int par = sk.parents[static_cast<std::size_t>(j)];
    if (par >= 0) lab[static_cast<std::size_t>(j)] = lab[static_cast<std::size_t>(par)];
    else lab[static_cast<std::size_t>(j)][static_cast<int>(PartSlot::root)] = 1.0;
  }
  PartSlots out;
  out.labels = Tensor<float, dynamic_shape<2>>({J, part_slot_count});
  out.hard.resize(static_cast<std::size_t>(J));
  for (index_t j = 0; j < J; ++j) {
    int best = 0;
    for (int s = 0; s < part_slot_count; ++s) {
      out.labels(j, s) = static_cast<float>(lab[static_cast<std::size_t>(j)][static_cast<std::size_t>(s)]);
      if (lab[static_cast<std::size_t>(j)][static_cast<std::size_t>(s)] > lab[static_cast<std::size_t>(j)][static_cast<std::size_t>(best)]) best = s;
    }
    out.hard[static_cast<std::size_t>(j)] = static_cast<PartSlot>(best);
  }
  detail::mark_root_chain(sk, out);
  out.geometric = out.hard;
  out.by_name.assign(static_cast<std::size_t>(J), false);
  return out;
}

/// Step 6 of the header: lets the joint names decide where they speak clearly. `s` comes
/// from geometric_part_slots of the same skeleton.
inline PartSlots apply_slot_names(const Skeleton& sk, PartSlots s) {
  const index_t J = sk.joint_count();
  const auto n = static_cast<std::size_t>(J);
  std::vector<NameSlotHint> own(n), eff(n);
  for (std::size_t j = 0; j < n; ++j) own[j] = name_slot_hint(normalize_joint_name(sk.names[j]));
  // Effective hints, parents first: a joint the name says nothing about inherits its parent's
  // part kind (fingers below a hand, what hangs below a head, tail tips) and side; root and
  // spine words describe that joint alone.
  for (std::size_t j = 0; j < n; ++j) {
    eff[j] = own[j];
    const int par = sk.parents[j];
    if (par < 0) continue;
    const NameSlotHint& up = eff[static_cast<std::size_t>(par)];
    const bool inheritable = up.kind != NameKind::none && up.kind != NameKind::root && up.kind != NameKind::spine;
    if (eff[j].kind == NameKind::none && inheritable) eff[j].kind = up.kind;
    // The front of a foot (a human's RightFoot -> RightForeFoot) stays on its leg.
    if (eff[j].fore_foot && (up.kind == NameKind::leg || up.kind == NameKind::hind)) eff[j].kind = up.kind;
    if (eff[j].side == NameSide::none && eff[j].kind == up.kind && inheritable) eff[j].side = up.side;
  }
  // Named limb chains per side (a chain starts where a joint's kind differs from its
  // parent's): front ones, and legs or hind ones. A side with one leg beside named arms or
  // wings (a biped, a bird, a 3ds Max quadruped) has that leg behind; where a side has several
  // legs (a crab's beside its claws, a spider's) geometry ranks them.
  std::array<int, 2> front_chains{}, leg_chains{};  // [left, right]
  for (std::size_t j = 0; j < n; ++j) {
    const NameSlotHint& h = eff[j];
    if (h.side == NameSide::none) continue;
    const int par = sk.parents[j];
    const bool starts = par < 0 || eff[static_cast<std::size_t>(par)].kind != h.kind;
    const std::size_t side = h.side == NameSide::left ? 0 : 1;
    if (starts && h.kind == NameKind::front) ++front_chains[side];
    if (starts && (h.kind == NameKind::leg || h.kind == NameKind::hind)) ++leg_chains[side];
  }
  auto limb_slot = [](bool front, bool left) {
    return front ? (left ? PartSlot::front_left : PartSlot::front_right) : (left ? PartSlot::hind_left : PartSlot::hind_right);
  };
  auto is_limb = [](PartSlot p) { return static_cast<int>(p) >= static_cast<int>(PartSlot::front_left); };
  for (std::size_t j = 0; j < n; ++j) {
    const NameSlotHint& h = eff[j];
    const PartSlot geo = s.geometric[j];
    const auto row = static_cast<index_t>(j);
    std::array<double, part_slot_count> lab{};
    for (int k = 0; k < part_slot_count; ++k) lab[static_cast<std::size_t>(k)] = s.labels(row, k);
    bool decided = true;
    const bool left = h.side == NameSide::left;
    switch (h.kind) {
      case NameKind::head: lab = {}; lab[static_cast<int>(PartSlot::head)] = 1; break;
      case NameKind::tail: lab = {}; lab[static_cast<int>(PartSlot::tail)] = 1; break;
      case NameKind::root:
      case NameKind::spine:
        lab = {};
        lab[static_cast<int>(h.kind == NameKind::root ? PartSlot::root : PartSlot::spine)] = 1;
        break;
      case NameKind::front:
      case NameKind::hind:
      case NameKind::leg: {
        const std::size_t side = h.side == NameSide::left ? 0 : 1;
        const bool known_end = h.kind != NameKind::leg ||
                               (h.side != NameSide::none && front_chains[side] > 0 && leg_chains[side] == 1);
        if (h.side != NameSide::none && known_end) {
          lab = {};
          lab[static_cast<int>(limb_slot(h.kind == NameKind::front, left))] = 1;
        } else if (h.side != NameSide::none && is_limb(geo)) {
          // The side from the name, front / hind as geometry weighed them.
          const double front_w = lab[static_cast<int>(PartSlot::front_left)] + lab[static_cast<int>(PartSlot::front_right)];
          lab = {};
          lab[static_cast<int>(limb_slot(true, left))] = front_w;
          lab[static_cast<int>(limb_slot(false, left))] = 1 - front_w;
        } else if (h.side != NameSide::none) {
          lab = {};  // a named leg geometry did not find as a limb: a hind one
          lab[static_cast<int>(limb_slot(false, left))] = 1;
        } else if (known_end && is_limb(geo)) {
          // Front / hind from the name, the side from geometry.
          const bool geo_left = geo == PartSlot::front_left || geo == PartSlot::hind_left;
          lab = {};
          lab[static_cast<int>(limb_slot(h.kind == NameKind::front, geo_left))] = 1;
        } else {
          decided = false;
        }
        break;
      }
      case NameKind::none: decided = false; break;
    }
    if (!decided) continue;
    int best = 0;
    for (int k = 0; k < part_slot_count; ++k) {
      s.labels(row, k) = static_cast<float>(lab[static_cast<std::size_t>(k)]);
      if (lab[static_cast<std::size_t>(k)] > lab[static_cast<std::size_t>(best)]) best = k;
    }
    s.hard[j] = static_cast<PartSlot>(best);
    s.by_name[j] = true;
  }
  // The root chain stays the root, whatever it is called: the slot the tokenizer's root
  // features belong to.
  for (int j : detail::root_chain(sk)) s.by_name[static_cast<std::size_t>(j)] = false;
  detail::mark_root_chain(sk, s);
  return s;
}

/// Part slots from the tree, a pose of the skeleton (joint positions (J, 3) in file
/// coordinates, see geometric_part_slots) and the joint names.
inline PartSlots part_slots(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest0, int up_axis = 0,
                            const std::vector<Vec3>& end_tips = {}, const std::optional<Vec3>& forward_hint = {}) {
  return apply_slot_names(sk, geometric_part_slots(sk, rest0, up_axis, end_tips, forward_hint));
}


/// Part slots from the rest pose given by the offsets.
inline PartSlots part_slots(const Skeleton& sk) {
  const auto rest = rest_positions(sk);
  return part_slots(sk, rest, 0, detail::unrotated_end_tips(sk, rest));
}

/// Part slots of a clip: geometry on the rig's standing pose (standing_pose(): its rest
/// pose where that stands the way the clip does, stood up by the root where it lies on its
/// side, else the motion's mean pose), with the up axis the
/// canonical frame found from the whole motion, then the names.
/// Where the rest pose does not say where the front is (a T-pose with its feet straight below
/// the ankles and nothing ahead of the head), the way the clip travels decides (travel_forward).
/// `sp`: the clip's standing_pose(c), where the caller has it already (canonicalize_rig).
inline PartSlots part_slots(const CanonicalClip& c, const StandingPose& sp) {
  if (sp.source == StandingPose::offsets) return part_slots(c.skeleton);
  std::optional<Vec3> hint;
  if ((sp.source == StandingPose::rest || sp.source == StandingPose::rest_stood_up) &&
      rest_frame(c.skeleton, sp.positions, c.frame.up_axis, sp.end_tips).forward_cue < forward_cue_clear)
    hint = travel_forward(c, sp.root_rotation);
  return part_slots(c.skeleton, sp.positions, c.frame.up_axis, sp.end_tips, hint);
}
inline PartSlots part_slots(const CanonicalClip& c) { return part_slots(c, standing_pose(c)); }

}  // namespace samor
// ---- end samor/skeleton/part_slots.hpp ----
// ---- begin samor/skeleton/ik.hpp ----
// From decoded positions (and optionally rotations) back to BVH channels of a
// skeleton: the inverse of the canonical frame, then joint rotations top-down.
//
// With the 6D rotations of the features, each joint's local rotation is taken as
// given. From positions alone, a joint with one child gets the smallest rotation
// (swing, no twist) that points its bone at the child's position; a joint with several
// children gets the rotation that best maps all rest offsets onto the observed ones
// (Kabsch / Wahba, by SVD). Joints with position channels get the observed offset, so
// bone lengths that differ from the rig's rest are reproduced too.

#include <cmath>
#include <vector>

#include <Eigen/Dense>


namespace samor {

namespace detail {

// Rotation R minimizing sum |R a_i - b_i|^2 (Kabsch), a proper rotation.
inline Mat3 best_rotation(const std::vector<Vec3>& a, const std::vector<Vec3>& b) {
  Eigen::Matrix3d h = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < a.size(); ++i)
    h += Eigen::Vector3d(b[i][0], b[i][1], b[i][2]) * Eigen::Vector3d(a[i][0], a[i][1], a[i][2]).transpose();
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d u = svd.matrixU(), v = svd.matrixV();
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  d(2, 2) = (u * v.transpose()).determinant() < 0 ? -1 : 1;
  const Eigen::Matrix3d r = u * d * v.transpose();
  Mat3 out{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) out[i][j] = r(i, j);
  return out;
}

}  // namespace detail

/// Options of motion_from_positions.
struct IkOptions {
  bool use_rotations = true;  // take the decoded 6D rotations where available
};

/// BVH channels of `sk` for decoded motion `d` (normalized units), undoing `frame`
/// (the canonical frame of the target rig: canonicalize any clip of that rig, or its
/// rest pose). Frame time 1 / frame.fps.
inline Motion motion_from_positions(const Skeleton& sk, const CanonicalFrame& frame, const DecodedMotion& d,
                                    IkOptions opt = {}) {
  sk.validate();
  const index_t T = d.positions.extents()[0], J = d.positions.extents()[1];
  if (J != sk.joint_count())
    throw shape_error("samor::motion_from_positions: " + std::to_string(J) + " joints decoded for a skeleton of " +
                      std::to_string(sk.joint_count()));
  const bool have_rot = opt.use_rotations && static_cast<index_t>(d.rotations.size()) == T * J;
  const Mat3 turn = frame.axis_turn(), turn_t = transpose(turn);
  const Mat3 rot_t = transpose(frame.rotation());
  Motion m;
  m.frame_time = 1.0 / frame.fps;
  m.data = Tensor<double, dynamic_shape<2>>({T, sk.channel_count()});
  const auto first = sk.channel_offsets();
  std::vector<std::vector<int>> kids(static_cast<std::size_t>(J));
  for (index_t j = 1; j < J; ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0) kids[static_cast<std::size_t>(sk.parents[static_cast<std::size_t>(j)])].push_back(static_cast<int>(j));
  std::vector<Vec3> p(static_cast<std::size_t>(J));
  std::vector<Mat3> g(static_cast<std::size_t>(J));
  for (index_t t = 0; t < T; ++t) {
    for (index_t j = 0; j < J; ++j) {  // back to file units and axes
      const Vec3 q{d.positions(t, j, 0), d.positions(t, j, 1), d.positions(t, j, 2)};
      p[static_cast<std::size_t>(j)] = rot_t * (q * (1.0 / frame.scale) + frame.origin);
    }
    for (index_t j = 0; j < J; ++j) {
      const int par = sk.parents[static_cast<std::size_t>(j)];
      const Mat3 gp = par >= 0 ? g[static_cast<std::size_t>(par)] : identity3();
      Mat3 gj;
      if (have_rot) {
        // Features carry canonical rotations: the root's global one, the others local.
        const Mat3 r = d.rotations[static_cast<std::size_t>(t * J + j)];
        gj = par < 0 ? rot_t * r * turn : gp * (turn_t * r * turn);
      } else {
        const auto& ch = kids[static_cast<std::size_t>(j)];
        std::vector<Vec3> rest, seen;
        for (int c : ch) {
          const Vec3 obs = p[static_cast<std::size_t>(c)] - p[static_cast<std::size_t>(j)];
          if (norm(obs) < 1e-12 || norm(sk.offsets[static_cast<std::size_t>(c)]) < 1e-12) continue;
          rest.push_back(gp * sk.offsets[static_cast<std::size_t>(c)]);
          seen.push_back(obs);
        }
        if (rest.empty()) gj = gp;
        else if (rest.size() == 1) gj = detail::rotation_between(rest[0], seen[0]) * gp;
        else gj = detail::best_rotation(rest, seen) * gp;
      }
      g[static_cast<std::size_t>(j)] = gj;
      const Mat3 local = transpose(gp) * gj;
      const auto& chs = sk.channels[static_cast<std::size_t>(j)];
      const Vec3 e = matrix_to_euler(rotation_order(chs), local);
      const Vec3 off = par < 0 ? p[static_cast<std::size_t>(j)]
                               : transpose(gp) * (p[static_cast<std::size_t>(j)] - p[static_cast<std::size_t>(par)]);
      for (std::size_t c = 0, k = 0; c < chs.size(); ++c) {
        double& v = m.data(t, first[static_cast<std::size_t>(j)] + static_cast<index_t>(c));
        if (is_rotation(chs[c])) v = e[k++];
        else v = off[static_cast<std::size_t>(channel_axis(chs[c]))];
      }
    }
  }
  return m;
}

}  // namespace samor
// ---- end samor/skeleton/ik.hpp ----
// ---- begin samor/skeleton/static_skeleton.hpp ----
// StaticSkeleton<P...>: a rig whose joint count and parent table are fixed at compile
// time (P_j is joint j's parent, -1 for the root), checked by static_assert: one root
// first, parents before children. For users with one fixed rig; it converts to
// Skeleton, so every algorithm that takes a Skeleton takes it.

#include <array>
#include <string>
#include <vector>


namespace samor {

namespace detail {
template <int... P>
constexpr bool parents_before_children() {
  constexpr int parents[] = {P...};
  for (int j = 0; j < static_cast<int>(sizeof...(P)); ++j)
    if (parents[j] >= j || parents[j] < -1) return false;
  return true;
}
template <int... P>
constexpr bool single_root_first() {
  constexpr int parents[] = {P...};
  if (parents[0] != -1) return false;
  for (int j = 1; j < static_cast<int>(sizeof...(P)); ++j)
    if (parents[j] == -1) return false;
  return true;
}
}  // namespace detail

template <int... Parents>
struct StaticSkeleton {
  static constexpr std::size_t joint_count = sizeof...(Parents);
  static_assert(joint_count > 0, "samor::StaticSkeleton: a skeleton needs at least one joint");
  static_assert(detail::single_root_first<Parents...>(),
                "samor::StaticSkeleton: joint 0 must be the only root (parent -1)");
  static_assert(detail::parents_before_children<Parents...>(),
                "samor::StaticSkeleton: every parent must come before its child (a tree in parent order)");
  static constexpr std::array<int, joint_count> parents{Parents...};

  std::array<std::string, joint_count> names{};
  std::array<Vec3, joint_count> offsets{};
  /// Channels per joint; by default the root has 6 (XYZ position, ZXY rotation), others 3.
  std::array<std::vector<Channel>, joint_count> channels = default_channels();

  static std::array<std::vector<Channel>, joint_count> default_channels() {
    std::array<std::vector<Channel>, joint_count> c{};
    for (std::size_t j = 0; j < joint_count; ++j) {
      if (j == 0)
        c[j] = {Channel::x_position, Channel::y_position, Channel::z_position, Channel::z_rotation,
                Channel::x_rotation, Channel::y_rotation};
      else
        c[j] = {Channel::z_rotation, Channel::x_rotation, Channel::y_rotation};
    }
    return c;
  }

  /// The same rig as a run-time Skeleton (End Sites at the leaves are not implied).
  Skeleton to_skeleton() const {
    Skeleton s;
    s.names.assign(names.begin(), names.end());
    s.parents.assign(parents.begin(), parents.end());
    s.offsets.assign(offsets.begin(), offsets.end());
    s.channels.assign(channels.begin(), channels.end());
    for (std::size_t j = 0; j < joint_count; ++j)
      if (s.names[j].empty()) s.names[j] = "joint" + std::to_string(j);
    return s;
  }
  operator Skeleton() const { return to_skeleton(); }  // NOLINT: the algorithms take it as is
};

}  // namespace samor
// ---- end samor/skeleton/static_skeleton.hpp ----
// ---- begin samor/skeleton/reexpress.hpp ----
// The same motion on a rig whose joint frames are turned: another rest (zero-rotation) pose for
// the same character doing the same thing, as exporters that write bind poses do. Every joint
// lands where it did in every frame; only the offsets and the channels' values change.
//
//   // the zero pose laid flat: every joint's +X along its first child (a bind pose)
//   if (auto r = samor::reexpress(sk, m, samor::flat_bind_frames(sk))) use(r->first, r->second);

#include <optional>
#include <utility>
#include <vector>


namespace samor {

/// The same motion with joint j's frame turned by the constant rotation A[j] (file axes), so
/// that its new global rotation is G_j A_j: offsets (and non-root position channels, End Sites)
/// become A_p^T o in the parent's new frame, local rotations A_p^T R_j A_j (a root's parent frame
/// is the file's). Joints without three rotation channels keep their parent's A (they cannot
/// turn on their own). nullopt where the rig cannot be re-expressed: a joint with one or two
/// rotation channels or with one or two position channels, or A of the wrong size.
inline std::optional<std::pair<Skeleton, Motion>> reexpress(const Skeleton& sk, const Motion& m, std::vector<Mat3> A) {
  const index_t J = sk.joint_count(), T = m.frames();
  if (static_cast<index_t>(A.size()) != J) return std::nullopt;
  const auto first = sk.channel_offsets();
  for (index_t j = 0; j < J; ++j) {
    int rot = 0, pos = 0;
    for (Channel c : sk.channels[static_cast<std::size_t>(j)]) (is_rotation(c) ? rot : pos)++;
    if ((rot != 0 && rot != 3) || (pos != 0 && pos != 3)) return std::nullopt;
    const int par = sk.parents[static_cast<std::size_t>(j)];
    if (rot == 0) A[static_cast<std::size_t>(j)] = par < 0 ? identity3() : A[static_cast<std::size_t>(par)];
  }
  auto A_of_parent = [&](int par) { return par < 0 ? identity3() : A[static_cast<std::size_t>(par)]; };
  Skeleton out = sk;
  for (index_t j = 0; j < J; ++j) {
    const int par = sk.parents[static_cast<std::size_t>(j)];
    if (par >= 0) out.offsets[static_cast<std::size_t>(j)] = transpose(A_of_parent(par)) * sk.offsets[static_cast<std::size_t>(j)];
  }
  for (auto& e : out.end_sites) e.offset = transpose(A[static_cast<std::size_t>(e.parent)]) * e.offset;
  Motion om = m;
  for (index_t t = 0; t < T; ++t) {
    const double* f = m.data.data() + t * sk.channel_count();
    double* g = om.data.data() + t * sk.channel_count();
    for (index_t j = 0; j < J; ++j) {
      const int par = sk.parents[static_cast<std::size_t>(j)];
      Vec3 tr;
      Mat3 r;
      local_transform(sk, j, f, first[static_cast<std::size_t>(j)], tr, r);
      const Mat3 Ap = A_of_parent(par);
      write_rotation_channels(sk, j, transpose(Ap) * r * A[static_cast<std::size_t>(j)], g, first[static_cast<std::size_t>(j)]);
      if (par < 0) continue;  // a root's position channels are in the file's frame
      const Vec3 tn = transpose(Ap) * tr;
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      for (std::size_t c = 0; c < ch.size(); ++c)
        if (!is_rotation(ch[c])) g[first[static_cast<std::size_t>(j)] + static_cast<index_t>(c)] = tn[static_cast<std::size_t>(channel_axis(ch[c]))];
    }
  }
  return std::make_pair(std::move(out), std::move(om));
}

/// Frames A_j (for reexpress) that lay the zero pose flat: every joint's +X along its first
/// child with a non-zero offset (a joint without one keeps its parent's frame; the root keeps
/// the file's), as exporters write bind poses with the bones along one axis.
inline std::vector<Mat3> flat_bind_frames(const Skeleton& sk) {
  std::vector<Mat3> A(sk.names.size(), identity3());
  for (std::size_t j = 1; j < sk.names.size(); ++j) {
    A[j] = A[static_cast<std::size_t>(sk.parents[j])];
    for (std::size_t c = j + 1; c < sk.names.size(); ++c)
      if (sk.parents[c] == static_cast<int>(j) && norm(sk.offsets[c]) > 1e-9) {
        A[j] = detail::rotation_between(Vec3{1, 0, 0}, sk.offsets[c]);
        break;
      }
  }
  return A;
}

}  // namespace samor
// ---- end samor/skeleton/reexpress.hpp ----
// ---- begin samor/skeleton/zoo.hpp ----
// The procedural character zoo: the library's built-in training data. Randomized skeletons of
// eleven families (bipeds with and without fingers, quadrupeds, insects, spiders, crabs,
// snakes, birds, fish, robot arms, legged robots; 5 to 96 joints) with joint names in many
// conventions, procedural clips of the motions that fit each family (walk, trot, run, turn,
// jump, idle, flap, glide, slither, swim, wave, scuttle, reach) and a caption for every clip.
// Everything is deterministic for a seed.
//
//   samor::Rng rng(7);
//   auto c = samor::zoo::make_character(samor::zoo::Family::spider, rng);
//   auto clip = samor::zoo::make_clip(samor::zoo::Family::bird, samor::zoo::MotionType::flap, rng);
//   auto zoo = samor::zoo::make_zoo(1000, 42);  // families and their motions covered evenly
//
// Conventions: Y up, facing +Z at frame 0, +X is the character's left, metres, rest pose with
// its lowest point on the floor (y = 0), root at the origin of the floor plane at frame 0.
// Channels: root Xposition Yposition Zposition + three rotations, every other joint three
// rotations, one rotation order per character (ZXY, ZYX, XYZ, YXZ, YZX or XZY); an End Site
// on every leaf.

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

// ---- begin samor/skeleton/detail/zoo_bodies.hpp ----
// Skeleton builders of the procedural zoo: one randomized body plan per family. Each builds
// a rest pose in global coordinates (Y up, facing +Z, +X = the character's left, metres),
// which finish() turns into a samor::Skeleton: joints in depth-first file order, feet on the
// floor (lowest rest point at y = 0), an End Site on every leaf, a random rotation order and
// names in a random convention.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

// ---- begin samor/skeleton/detail/zoo_naming.hpp ----
// Joint naming conventions of the procedural zoo: a joint is described once by its meaning
// (side, words such as {"upperleg"} or {"leg2", "femur"}, a chain index) and rendered in the
// convention a character was given: mixamo ("mixamorig:LeftUpLeg"), CMU-style camel case
// ("LeftUpLeg"), 3ds Max Biped ("Bip01 L Thigh", "Bip01_L_Thigh"), snake_case
// ("left_upper_leg", "tail_03"), Blender ("thigh.L", "tail.002"), Rigify deform bones
// ("DEF-thigh.L"), "ORG_" / "BN_" prefixes, SMPL's joint-centred names ("L_Knee" for the
// lower leg, also "l_knee"), URDF and ANYmal robot names ("FL_thigh_joint", "LF_HFE") and
// numbered rigs ("Bone.007", "joint_12"). These are what a name normalizer has to handle.

#include <array>
#include <cctype>
#include <cstdint>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

namespace samor::zoo {

/// Which side of the body a joint is on (+X is the character's left; it faces +Z).
enum class Side : std::uint8_t { center, left, right };

/// The joint naming conventions of the zoo.
enum class Naming : std::uint8_t {
  mixamo,            // mixamorig:LeftUpLeg, mixamorig:Spine1
  camel,             // LeftUpLeg, Spine1, Tail3 (CMU / BVH exporters)
  bip01,             // Bip01 L Thigh, Bip01 Spine1
  bip01_underscore,  // Bip01_L_Thigh
  snake_case,        // left_upper_leg, tail_03 (or l_upper_leg, tail3)
  blender,           // thigh.L, spine.001
  rigify_def,        // DEF-thigh.L
  org_prefix,        // ORG_left_upper_leg
  bn_prefix,         // BN_Thigh_L, BN_Tail_01
  smpl,              // L_Hip (the upper leg), L_Knee, Pelvis, Spine1
  smpl_lower,        // l_hip, l_knee
  urdf,              // FL_thigh_joint, shoulder_lift_joint
  anymal,            // LF_HAA, LF_HFE, LF_KFE
  numbered,          // Bone, Bone.001 / joint_1, joint_2
};

inline const char* naming_name(Naming n) noexcept {
  static const char* names[] = {"mixamo",     "camel",      "bip01",     "bip01_underscore", "snake_case",
                                "blender",    "rigify_def", "org_prefix", "bn_prefix",       "smpl",
                                "smpl_lower", "urdf",       "anymal",    "numbered"};
  return names[static_cast<int>(n)];
}

namespace detail {

/// What a joint is, independent of naming convention.
struct Sem {
  Side side = Side::center;
  std::vector<std::string> words;  // lower-case tokens; a few are translated per convention
  int index = 0;                   // 1-based position in a chain, 0 for none
  bool always_number = true;       // false: the first of a chain is unnumbered in camel/bip (Spine, Spine1)
};

inline std::string capitalize(std::string w) {
  if (!w.empty()) w[0] = static_cast<char>(std::toupper(static_cast<unsigned char>(w[0])));
  return w;
}
inline std::string pad_number(int k, int width) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%0*d", width, k);
  return buf;
}

/// Convention-specific words for the tokens of human-like and robot anatomy.
inline std::string translate(const std::string& w, Naming n) {
  // columns: camel/mixamo, bip01, snake/org, blender/rigify, smpl, urdf
  struct Row {
    const char* token;
    const char* camel;
    const char* bip;
    const char* snake;
    const char* blender;
    const char* smpl;
  };
  static const Row rows[] = {
      {"hips", "Hips", "Pelvis", "hips", "pelvis", "Pelvis"},
      {"clavicle", "Shoulder", "Clavicle", "clavicle", "shoulder", "Collar"},
      {"upperarm", "Arm", "UpperArm", "upper_arm", "upper_arm", "Shoulder"},
      {"forearm", "ForeArm", "Forearm", "forearm", "forearm", "Elbow"},
      {"hand", "Hand", "Hand", "hand", "hand", "Wrist"},
      {"hipjoint", "HipJoint", "HipJoint", "hip_joint", "hip", "Hip0"},
      {"upperleg", "UpLeg", "Thigh", "upper_leg", "thigh", "Hip"},
      {"lowerleg", "Leg", "Calf", "lower_leg", "shin", "Knee"},
      {"foot", "Foot", "Foot", "foot", "foot", "Ankle"},
      {"toe", "ToeBase", "Toe0", "toe", "toe", "Foot"},
      {"headend", "HeadTop_End", "HeadNub", "head_end", "head_end", "Head_End"},
  };
  for (const auto& r : rows)
    if (w == r.token) switch (n) {
        case Naming::mixamo:
        case Naming::camel:
        case Naming::bn_prefix: return r.camel;
        case Naming::bip01:
        case Naming::bip01_underscore: return r.bip;
        case Naming::blender:
        case Naming::rigify_def: return r.blender;
        case Naming::smpl:
        case Naming::smpl_lower: return r.smpl;
        default: return r.snake;
      }
  switch (n) {
    case Naming::snake_case:
    case Naming::org_prefix:
    case Naming::blender:
    case Naming::rigify_def:
    case Naming::urdf:
    case Naming::smpl_lower: return w;
    default: return capitalize(w);
  }
}

/// Per-character variations inside a convention (chosen once per character).
struct NamingStyle {
  Naming naming = Naming::snake_case;
  bool short_side = false;  // snake_case: l_/r_ instead of left_/right_
  int pad = 2;              // snake_case / bn: zero padding of chain numbers
  bool bone_style = false;  // numbered: "Bone.001" instead of "joint_1"
};

inline std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

inline std::string robot_leg_code(const Sem& s, bool anymal) {
  // words[0] is "front", "middle" or "hind" for robot legs
  const std::string& fb = s.words.empty() ? std::string() : s.words[0];
  const char* lr = s.side == Side::left ? "L" : "R";
  const char* f = fb == "front" ? "F" : fb == "middle" ? "M" : "H";
  if (anymal) return std::string(lr) + f;
  return std::string(f == std::string("H") ? "R" : f) + lr;  // FL, RR (rear), ML
}

/// The name of a joint with meaning s in style st; `serial` is the joint's index in the file.
inline std::string format_name(const Sem& s, const NamingStyle& st, int serial) {
  const Naming n = st.naming;
  const bool num = s.index > 0;
  const int k = s.index;
  auto camel_number = [&]() -> std::string {
    if (!num) return "";
    if (!s.always_number) return k == 1 ? "" : std::to_string(k - 1);
    return std::to_string(k);
  };
  std::vector<std::string> w;
  for (const auto& x : s.words) w.push_back(translate(x, n));
  auto join = [&](const char* sep) {
    std::string r;
    for (std::size_t i = 0; i < w.size(); ++i) r += (i ? sep : "") + w[i];
    return r;
  };
  switch (n) {
    case Naming::mixamo:
    case Naming::camel: {
      std::string side = s.side == Side::left ? "Left" : s.side == Side::right ? "Right" : "";
      return std::string(n == Naming::mixamo ? "mixamorig:" : "") + side + join("") + camel_number();
    }
    case Naming::bip01:
    case Naming::bip01_underscore: {
      const char* sep = n == Naming::bip01 ? " " : "_";
      std::string side = s.side == Side::left ? std::string("L") + sep : s.side == Side::right ? std::string("R") + sep : "";
      return std::string("Bip01") + sep + side + join("") + camel_number();
    }
    case Naming::snake_case:
    case Naming::org_prefix: {
      std::string side = s.side == Side::left    ? (st.short_side ? "l_" : "left_")
                         : s.side == Side::right ? (st.short_side ? "r_" : "right_")
                                                 : "";
      std::string r = side + join("_") + (num ? "_" + pad_number(k, st.pad) : "");
      return n == Naming::org_prefix ? "ORG_" + r : r;
    }
    case Naming::blender:
    case Naming::rigify_def: {
      std::string r = join("_");
      if (num) r += s.always_number ? "." + pad_number(k, 2) : (k == 1 ? "" : "." + pad_number(k - 1, 3));
      if (s.side != Side::center) r += s.side == Side::left ? ".L" : ".R";
      return n == Naming::rigify_def ? "DEF-" + r : r;
    }
    case Naming::bn_prefix: {
      std::string r = "BN_" + join("_");
      if (s.side != Side::center) r += s.side == Side::left ? "_L" : "_R";
      if (num) r += "_" + pad_number(k, st.pad);
      return r;
    }
    case Naming::smpl:
    case Naming::smpl_lower: {
      std::string side = s.side == Side::left ? "L_" : s.side == Side::right ? "R_" : "";
      std::string r = side + join("_") + camel_number();
      return n == Naming::smpl_lower ? lower(r) : r;
    }
    case Naming::urdf:
    case Naming::anymal: {
      // robot legs carry {"front"/"middle"/"hind", part}; other joints plain snake case
      const bool leg = s.words.size() >= 2 && s.side != Side::center &&
                       (s.words[0] == "front" || s.words[0] == "middle" || s.words[0] == "hind");
      if (leg) {
        const std::string part = s.words[1];
        if (n == Naming::anymal) {
          static const std::map<std::string, std::string> code = {
              {"hip", "HAA"}, {"thigh", "HFE"}, {"calf", "KFE"}, {"foot", "FOOT"}, {"ankle", "AFE"}};
          auto it = code.find(part);
          return robot_leg_code(s, true) + "_" + (it != code.end() ? it->second : lower(part));
        }
        return robot_leg_code(s, false) + "_" + part + (part == "foot" ? "" : "_joint");
      }
      std::string side = s.side == Side::left ? "left_" : s.side == Side::right ? "right_" : "";
      std::string r = side + join("_") + (num ? "_" + std::to_string(k) : "");
      if (n == Naming::anymal) {
        std::string c;
        for (auto& x : w) c += capitalize(x);
        return (s.side == Side::left ? "L" : s.side == Side::right ? "R" : "") + c + (num ? std::to_string(k) : "");
      }
      return r == "base" ? "base_link" : r + "_joint";
    }
    case Naming::numbered:
      if (st.bone_style) return serial == 0 ? "Bone" : "Bone." + pad_number(serial, 3);
      return "joint_" + std::to_string(serial);
  }
  return "joint_" + std::to_string(serial);
}

}  // namespace detail
}  // namespace samor::zoo
// ---- end samor/skeleton/detail/zoo_naming.hpp ----
// ---- begin samor/skeleton/detail/zoo_types.hpp ----
// Types of the procedural zoo (samor/skeleton/zoo.hpp): families, motion types, the rig
// layout of a generated character, clip specifications, and small rotation helpers.

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>


namespace samor::zoo {

/// Kinds of characters the zoo makes.
enum class Family : std::uint8_t {
  biped,          // human-like, no fingers
  biped_fingers,  // human-like with five-fingered hands
  quadruped,      // dogs, cats, horses, deer, bears, foxes: spine, neck, head, tail, four legs
  hexapod,        // insects: six legs, antennae, abdomen
  spider,         // eight legs, abdomen, pedipalps
  crab,           // eight walking legs, two claws, eye stalks; walks sideways
  snake,          // 10 to 40 body segments and a head
  bird,           // wings, two legs, neck, tail
  fish,           // body chain, tail fin, pectoral / pelvic / dorsal fins
  robot_arm,      // fixed base, 4 to 7 revolute joints, optional gripper
  robot_legged,   // quadruped or hexapod robots
};
inline constexpr std::array<Family, 11> all_families = {
    Family::biped,  Family::biped_fingers, Family::quadruped, Family::hexapod,   Family::spider,      Family::crab,
    Family::snake,  Family::bird,          Family::fish,      Family::robot_arm, Family::robot_legged};

/// Kinds of motion.
enum class MotionType : std::uint8_t { walk, trot, run, turn, jump, idle, flap, glide, slither, swim, wave, scuttle, reach };
inline constexpr std::array<MotionType, 13> all_motion_types = {
    MotionType::walk, MotionType::trot,  MotionType::run,     MotionType::turn, MotionType::jump,
    MotionType::idle, MotionType::flap,  MotionType::glide,   MotionType::slither, MotionType::swim,
    MotionType::wave, MotionType::scuttle, MotionType::reach};

inline const char* family_name(Family f) noexcept {
  static const char* n[] = {"biped", "biped_fingers", "quadruped", "hexapod",   "spider",      "crab",
                            "snake", "bird",          "fish",      "robot_arm", "robot_legged"};
  return n[static_cast<int>(f)];
}
inline const char* motion_name(MotionType m) noexcept {
  static const char* n[] = {"walk", "trot",    "run",  "turn", "jump",    "idle",  "flap",
                            "glide", "slither", "swim", "wave", "scuttle", "reach"};
  return n[static_cast<int>(m)];
}

/// A chain of joints leaving the body (a leg, arm, wing, fin, antenna, finger, claw).
struct Limb {
  std::vector<int> joints;  // from the attachment outwards (parents before children)
  int ik = 0;               // legs: joints[ik], joints[ik + 1] start the two IK segments; the joints
                            // after them keep the heading (feet stay flat); earlier ones are fixed
  int tip_site = -1;        // End Site at the tip (index into Skeleton::end_sites), -1 if none
  Side side = Side::center;
  int pair = 0;             // 0 = front-most pair
  Vec3 pole{0, 0, 1};       // legs: the knee's direction in the body frame
};

/// The functional layout of a zoo skeleton: which joints form which parts. Ground truth for
/// part-slot labels, and what the motion synthesizer drives.
struct Rig {
  int root = 0;
  std::vector<int> spine;  // from the root towards the chest / head
  std::vector<int> neck;   // neck joints (head excluded)
  int head = -1;
  int jaw = -1;
  std::vector<int> tail;  // tail chain from the body outwards
  std::vector<int> body;  // snake / fish: the body chain from the head end backwards
  std::vector<Limb> legs, arms, wings, fins, antennae, fingers, claws, extras;
  std::vector<int> arm_axes;  // robot_arm: per joint of arms[0], 0 = pitch (x), 1 = yaw / roll (y)
  double height = 1;          // rest-pose extents (file units)
  double length = 1;          // along z
  double width = 1;           // along x
  double leg_length = 0;      // rest height of the hips / leg attachments above the floor
  double stride_ref = 0;      // the foot travel a stance may cover (horizontal, file units)
  double body_length = 1;     // a characteristic length for speeds (body lengths per second)
  bool hexapod_robot = false;
};

/// A generated character.
struct Character {
  Skeleton skeleton;
  Family family = Family::biped;
  std::string naming;                // the joint naming convention (naming_name(Naming))
  Rig rig;
  std::string noun;                  // "person", "dog", "spider", "robot arm" ... (used in captions)
  std::vector<std::string> traits;   // caption adjectives: "tall", "long-tailed", ...
};

/// What a clip should show.
struct ClipSpec {
  MotionType type = MotionType::walk;
  double speed = 1.0;  // about 0.5 (slow) to 2 (fast); 1 is a typical pace for the character
  double style = 0.5;  // 0 (subdued: small steps, low amplitude) to 1 (exaggerated)
  double turn = 0.0;   // -1 .. 1: heading change (positive = to the character's left)
  int frames = 80;
  double fps = 20;
  // How far the clip departs from clean procedural motion, towards real capture (ZooOptions):
  double pace_variation = 0;         // slow changes of pace: the clip's time runs at 1 +- about this (0: constant)
  double tremor = 0;                 // degrees: slow random turns of every joint but the root (0: none)
  double heading_wander = 0;         // rad/s: how far a walk's yaw rate drifts (0: a straight line or a steady arc)
  std::uint64_t variation_seed = 0;  // draws those two, apart from the clip's own random stream
};

/// A character, its motion, what was asked for and a caption.
struct Clip {
  Character character;
  Motion motion;
  ClipSpec spec;
  std::string caption;
};

namespace detail {

inline Vec3 normalized(const Vec3& v) {
  const double n = norm(v);
  return n > 1e-12 ? v * (1.0 / n) : Vec3{0, 0, 0};
}
inline Mat3 rot_x(double a) { return axis_rotation(0, a); }
inline Mat3 rot_y(double a) { return axis_rotation(1, a); }
inline Mat3 rot_z(double a) { return axis_rotation(2, a); }
/// Orthonormal frame with columns (d, n', d x n'), n' = n made orthogonal to d.
inline Mat3 frame_of(const Vec3& d0, const Vec3& n0) {
  const Vec3 d = normalized(d0);
  Vec3 n = n0 - d * dot(d, n0);
  if (norm(n) < 1e-9) n = std::abs(d[1]) < 0.9 ? cross(d, Vec3{0, 1, 0}) : cross(d, Vec3{1, 0, 0});
  n = normalized(n);
  const Vec3 b = cross(d, n);
  return {{{d[0], n[0], b[0]}, {d[1], n[1], b[1]}, {d[2], n[2], b[2]}}};
}
/// The rotation taking direction d0 to d1 and (the part orthogonal to d0 of) n0 to n1.
inline Mat3 align(const Vec3& d0, const Vec3& n0, const Vec3& d1, const Vec3& n1) {
  return frame_of(d1, n1) * transpose(frame_of(d0, n0));
}
inline double smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3 - 2 * x);
}
inline double min_jerk(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * x * (10 + x * (-15 + 6 * x));
}
inline constexpr double pi = 3.14159265358979323846;

}  // namespace detail
}  // namespace samor::zoo
// ---- end samor/skeleton/detail/zoo_types.hpp ----

namespace samor::zoo::detail {

struct Builder {
  explicit Builder(Rng& r) : rng(r) {}
  Rng& rng;
  std::vector<Vec3> pos;  // rest global positions
  std::vector<int> parents;
  std::vector<Sem> sems;
  std::vector<std::pair<int, Vec3>> sites;  // parent, global position

  double U(double a, double b) { return rng.uniform(a, b); }
  int I(int a, int b) { return a + static_cast<int>(rng.below(static_cast<std::uint64_t>(b - a + 1))); }
  bool chance(double p) { return rng.uniform() < p; }
  template <class T>
  const T& pick(const std::vector<T>& v) { return v[static_cast<std::size_t>(rng.below(v.size()))]; }

  int add(int parent, Sem s, const Vec3& p) {
    parents.push_back(parent);
    pos.push_back(p);
    sems.push_back(std::move(s));
    return static_cast<int>(pos.size()) - 1;
  }
  int site(int parent, const Vec3& p) {
    sites.emplace_back(parent, p);
    return static_cast<int>(sites.size()) - 1;
  }
  const Vec3& at(int j) const { return pos[static_cast<std::size_t>(j)]; }
};

inline Sem S(Side side, std::vector<std::string> words, int index = 0, bool always_number = true) {
  Sem s;
  s.side = side;
  s.words = std::move(words);
  s.index = index;
  s.always_number = always_number;
  return s;
}
inline Side side_of(double sx) { return sx > 0 ? Side::left : Side::right; }

struct Weighted {
  Naming naming;
  double weight;
};

inline void remap_rig(Rig& rig, const std::vector<int>& jmap, const std::vector<int>& smap) {
  auto J = [&](int& j) {
    if (j >= 0) j = jmap[static_cast<std::size_t>(j)];
  };
  auto V = [&](std::vector<int>& v) {
    for (auto& j : v) J(j);
  };
  J(rig.root);
  J(rig.head);
  J(rig.jaw);
  V(rig.spine);
  V(rig.neck);
  V(rig.tail);
  V(rig.body);
  for (auto* ls : {&rig.legs, &rig.arms, &rig.wings, &rig.fins, &rig.antennae, &rig.fingers, &rig.claws, &rig.extras})
    for (auto& l : *ls) {
      V(l.joints);
      if (l.tip_site >= 0) l.tip_site = smap[static_cast<std::size_t>(l.tip_site)];
    }
}

/// Turns a built rest pose into the character.
inline Character finish(Builder& b, Family family, Rig rig, std::string noun, std::vector<std::string> traits,
                        const std::vector<Weighted>& conventions) {
  const int n = static_cast<int>(b.pos.size());
  // End Sites on leaves that have none: continue the last bone by a third.
  {
    std::vector<bool> has_child(static_cast<std::size_t>(n), false), has_site(static_cast<std::size_t>(n), false);
    for (int j = 0; j < n; ++j)
      if (b.parents[static_cast<std::size_t>(j)] >= 0) has_child[static_cast<std::size_t>(b.parents[static_cast<std::size_t>(j)])] = true;
    for (auto& s : b.sites) has_site[static_cast<std::size_t>(s.first)] = true;
    double floor_y = 1e300;
    for (auto& p : b.pos) floor_y = std::min(floor_y, p[1]);
    for (auto& s : b.sites) floor_y = std::min(floor_y, s.second[1]);
    for (int j = 0; j < n; ++j)
      if (!has_child[static_cast<std::size_t>(j)] && !has_site[static_cast<std::size_t>(j)]) {
        const int p = b.parents[static_cast<std::size_t>(j)];
        Vec3 d = p >= 0 ? (b.at(j) - b.at(p)) * 0.33 : Vec3{0, 0.05, 0};
        if (norm(d) < 1e-9) d = {0, 0.01, 0};
        Vec3 e = b.at(j) + d;
        e[1] = std::max(e[1], floor_y);  // an added End Site never sets the floor
        b.site(j, e);
      }
  }
  // Floor: lowest rest point at y = 0.
  double ymin = 1e300;
  for (auto& p : b.pos) ymin = std::min(ymin, p[1]);
  for (auto& s : b.sites) ymin = std::min(ymin, s.second[1]);
  for (auto& p : b.pos) p[1] -= ymin;
  for (auto& s : b.sites) s.second[1] -= ymin;
  // Depth-first order (children in insertion order), as a BVH file lists them.
  std::vector<std::vector<int>> kids(static_cast<std::size_t>(n));
  int root = -1;
  for (int j = 0; j < n; ++j) {
    const int p = b.parents[static_cast<std::size_t>(j)];
    if (p < 0) root = j;
    else kids[static_cast<std::size_t>(p)].push_back(j);
  }
  std::vector<int> order;
  std::vector<int> stack{root};
  while (!stack.empty()) {
    const int j = stack.back();
    stack.pop_back();
    order.push_back(j);
    const auto& k = kids[static_cast<std::size_t>(j)];
    for (auto it = k.rbegin(); it != k.rend(); ++it) stack.push_back(*it);
  }
  std::vector<int> jmap(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) jmap[static_cast<std::size_t>(order[static_cast<std::size_t>(i)])] = i;
  // End Sites sorted by their parent's new index (stable).
  std::vector<int> sorder(b.sites.size());
  std::iota(sorder.begin(), sorder.end(), 0);
  std::stable_sort(sorder.begin(), sorder.end(), [&](int a, int c) {
    return jmap[static_cast<std::size_t>(b.sites[static_cast<std::size_t>(a)].first)] <
           jmap[static_cast<std::size_t>(b.sites[static_cast<std::size_t>(c)].first)];
  });
  std::vector<int> smap(b.sites.size());
  for (std::size_t i = 0; i < sorder.size(); ++i) smap[static_cast<std::size_t>(sorder[i])] = static_cast<int>(i);
  remap_rig(rig, jmap, smap);

  // Convention and rotation order.
  double total = 0;
  for (auto& c : conventions) total += c.weight;
  double r = b.U(0, total);
  Naming naming = conventions.back().naming;
  for (auto& c : conventions) {
    if (r < c.weight) {
      naming = c.naming;
      break;
    }
    r -= c.weight;
  }
  NamingStyle style;
  style.naming = naming;
  style.short_side = b.chance(0.35);
  style.pad = b.chance(0.7) ? 2 : 1;
  style.bone_style = b.chance(0.5);
  static const std::array<std::array<int, 3>, 6> orders = {
      {{2, 0, 1}, {2, 1, 0}, {0, 1, 2}, {1, 0, 2}, {1, 2, 0}, {0, 2, 1}}};  // ZXY ZYX XYZ YXZ YZX XZY
  static const double order_w[6] = {4, 3, 3, 1, 1, 1};
  double ro = b.U(0, 13);
  int oi = 0;
  while (oi < 5 && ro >= order_w[oi]) ro -= order_w[oi++];
  const auto& ax = orders[static_cast<std::size_t>(oi)];
  std::vector<Channel> rot;
  for (int a : ax) rot.push_back(static_cast<Channel>(3 + a));

  Character c;
  c.family = family;
  c.naming = naming_name(naming);
  c.noun = std::move(noun);
  c.traits = std::move(traits);
  Skeleton& sk = c.skeleton;
  for (int i = 0; i < n; ++i) {
    const int j = order[static_cast<std::size_t>(i)];
    const int p = b.parents[static_cast<std::size_t>(j)];
    sk.names.push_back(format_name(b.sems[static_cast<std::size_t>(j)], style, i));
    sk.parents.push_back(p >= 0 ? jmap[static_cast<std::size_t>(p)] : -1);
    sk.offsets.push_back(p >= 0 ? b.at(j) - b.at(p) : b.at(j));
    std::vector<Channel> ch;
    if (p < 0) ch = {Channel::x_position, Channel::y_position, Channel::z_position};
    ch.insert(ch.end(), rot.begin(), rot.end());
    sk.channels.push_back(ch);
  }
  for (int si : sorder) {
    const auto& s = b.sites[static_cast<std::size_t>(si)];
    sk.end_sites.push_back({jmap[static_cast<std::size_t>(s.first)], s.second - b.at(s.first)});
  }
  // Unique names.
  for (std::size_t i = 0; i < sk.names.size(); ++i)
    for (std::size_t k = 0; k < i; ++k)
      if (sk.names[k] == sk.names[i]) {
        sk.names[i] += "_" + std::to_string(i);
        break;
      }
  // Extents.
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  auto grow = [&](const Vec3& p) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], p[static_cast<std::size_t>(a)]);
      hi[a] = std::max(hi[a], p[static_cast<std::size_t>(a)]);
    }
  };
  for (auto& p : b.pos) grow(p);
  for (auto& s : b.sites) grow(s.second);
  rig.width = hi[0] - lo[0];
  rig.height = hi[1] - lo[1];
  rig.length = hi[2] - lo[2];
  c.rig = std::move(rig);
  sk.validate();
  return c;
}

// ---------------------------------------------------------------------------------------------
// Humans
// ---------------------------------------------------------------------------------------------
inline Character build_biped(Rng& rng, bool fingers) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const bool child = b.chance(0.12);
  const double H = child ? b.U(1.0, 1.35) : b.U(1.5, 1.95);
  const double LL = H * b.U(0.5, 0.55);
  const double ah = H * b.U(0.04, 0.05);
  const double hipx = H * b.U(0.045, 0.06);
  const double thigh = (LL - ah) * b.U(0.48, 0.53);
  const int root = b.add(-1, S(C, {"hips"}), {0, LL + 0.02 * H, 0});
  rig.root = root;
  const int nS = b.I(1, 4);
  const double y0 = LL + 0.02 * H, ynb = H * b.U(0.8, 0.83);
  int chest = root;
  for (int k = 1; k <= nS; ++k) {
    const double f = static_cast<double>(k) / (nS + 1);
    chest = b.add(chest, S(C, {"spine"}, k, false), {0, y0 + (ynb - y0) * f, -0.01 * H * std::sin(pi * f)});
    rig.spine.push_back(chest);
  }
  const int nN = b.I(1, 2);
  int nk = chest;
  for (int k = 1; k <= nN; ++k) {
    nk = b.add(nk, S(C, {"neck"}, k, false), {0, ynb + 0.03 * H * (k - 1), 0.005 * H * k});
    rig.neck.push_back(nk);
  }
  const int head = b.add(nk, S(C, {"head"}), {0, H * b.U(0.865, 0.885), 0.015 * H});
  rig.head = head;
  if (b.chance(0.3)) b.add(head, S(C, {"headend"}), {0, H, 0.02 * H});
  else b.site(head, {0, H, 0.02 * H});
  const bool tpose = b.chance(0.6);
  const double aang = deg_to_rad(b.U(30, 50));
  const bool clav = b.chance(0.8), meta = b.chance(0.3), hipj = b.chance(0.25), toe = b.chance(0.7);
  const double ua = H * b.U(0.17, 0.19), fa = H * b.U(0.14, 0.16), shx = H * b.U(0.09, 0.11);
  for (double sx : {1.0, -1.0}) {
    const Side sd = side_of(sx);
    const Vec3 dir = tpose ? Vec3{sx, 0, 0} : Vec3{sx * std::cos(aang), -std::sin(aang), 0};
    Limb arm;
    arm.side = sd;
    int par = chest;
    if (clav) {
      par = b.add(par, S(sd, {"clavicle"}), {sx * 0.02 * H, ynb - 0.025 * H, 0.01 * H});
      arm.joints.push_back(par);
      arm.ik = 1;
    }
    const Vec3 sh{sx * shx, ynb - 0.03 * H, 0};
    const int up = b.add(par, S(sd, {"upperarm"}), sh);
    const int fo = b.add(up, S(sd, {"forearm"}), sh + dir * ua);
    const Vec3 wr = sh + dir * (ua + fa);
    const int hd = b.add(fo, S(sd, {"hand"}), wr);
    arm.joints.insert(arm.joints.end(), {up, fo, hd});
    rig.arms.push_back(arm);
    if (!fingers) {
      b.site(hd, wr + dir * (0.09 * H));
      continue;
    }
    const Vec3 fwd{0, 0, 1};
    const char* names[] = {"fthumb", "findex", "fmiddle", "fring", "fpinky"};
    const double zoff[] = {0.02, 0.015, 0.004, -0.007, -0.017};
    const double lenf[] = {1.0, 1.0, 1.08, 1.0, 0.8};
    for (int f = 0; f < 5; ++f) {
      Limb fl;
      fl.side = sd;
      fl.pair = f;
      Vec3 d = f == 0 ? normalized(dir * 0.6 + Vec3{0, -0.2, 0.75}) : dir;
      Vec3 p = f == 0 ? wr + dir * (0.015 * H) + Vec3{0, -0.008 * H, zoff[0] * H}
                      : wr + dir * (0.045 * H) + fwd * (zoff[f] * H);
      int par2 = hd;
      int idx = 1;
      if (meta && f > 0) {
        par2 = b.add(par2, S(sd, {names[f]}, idx++), wr + dir * (0.01 * H) + fwd * (zoff[f] * H * 0.6));
        fl.joints.push_back(par2);
      }
      const double seg[] = {0.025, 0.018, 0.014};
      for (int s = 0; s < 3; ++s) {
        par2 = b.add(par2, S(sd, {names[f]}, idx++), p);
        fl.joints.push_back(par2);
        p = p + d * (seg[s] * H * lenf[f]);
      }
      b.site(par2, p);
      rig.fingers.push_back(fl);
    }
  }
  for (double sx : {1.0, -1.0}) {
    const Side sd = side_of(sx);
    Limb leg;
    leg.side = sd;
    leg.pole = {0, 0, 1};
    int par = root;
    if (hipj) {
      par = b.add(par, S(sd, {"hipjoint"}), {sx * hipx * 0.4, LL + 0.01 * H, 0});
      leg.joints.push_back(par);
      leg.ik = 1;
    }
    const int up = b.add(par, S(sd, {"upperleg"}), {sx * hipx, LL, 0});
    const int lo = b.add(up, S(sd, {"lowerleg"}), {sx * hipx, LL - thigh, 0.004 * H});
    const int ft = b.add(lo, S(sd, {"foot"}), {sx * hipx, ah, 0});
    leg.joints.insert(leg.joints.end(), {up, lo, ft});
    const double fl = H * b.U(0.095, 0.11);
    if (toe) {
      const int tj = b.add(ft, S(sd, {"toe"}), {sx * hipx * 1.05, 0.012 * H, fl});
      leg.joints.push_back(tj);
      leg.tip_site = b.site(tj, {sx * hipx * 1.05, 0, fl + 0.04 * H});
    } else {
      leg.tip_site = b.site(ft, {sx * hipx * 1.05, 0, fl + 0.04 * H});
    }
    rig.legs.push_back(leg);
  }
  rig.leg_length = LL;
  rig.stride_ref = 0.75 * LL;
  rig.body_length = LL;
  std::vector<std::string> traits;
  if (H > 1.85) traits.push_back("tall");
  if (H < 1.6 && !child) traits.push_back("short");
  if (!child && b.chance(0.3)) traits.push_back(b.pick(std::vector<std::string>{"young", "slim", "stocky", "old"}));
  const std::string noun = child ? "child" : b.pick(std::vector<std::string>{"person", "man", "woman", "humanoid"});
  return finish(b, fingers ? Family::biped_fingers : Family::biped, rig, noun, traits,
                {{Naming::mixamo, 3},
                 {Naming::camel, 2},
                 {Naming::bip01, 2},
                 {Naming::bip01_underscore, 1},
                 {Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::rigify_def, 1},
                 {Naming::org_prefix, 1},
                 {Naming::bn_prefix, 1},
                 {Naming::smpl, 1},
                 {Naming::smpl_lower, 1},
                 {Naming::numbered, 0.3}});
}

// ---------------------------------------------------------------------------------------------
// Quadrupeds
// ---------------------------------------------------------------------------------------------
struct QuadSpecies {
  const char* name;
  double bl0, bl1, leg0, leg1, neck, neck_deg, tail0, tail1;
  int tn0, tn1;
  double head, meta;
};

/// A leg built from (y, z) directions and length fractions, scaled so it reaches the floor.
inline std::vector<Vec3> leg_points(const Vec3& hip, double height, double sx, const std::vector<std::array<double, 3>>& segs,
                                    double splay) {
  // segs: {dir_y, dir_z, fraction}; returns the joint points after hip (the last is the tip)
  double vy = 0;
  for (auto& s : segs) vy += -s[0] * s[2];
  const double k = height / vy;
  std::vector<Vec3> pts;
  Vec3 p = hip;
  for (auto& s : segs) {
    p = p + Vec3{sx * splay * s[2] * k, s[0] * s[2] * k, s[1] * s[2] * k};
    pts.push_back(p);
  }
  pts.back()[1] = 0;
  return pts;
}

inline Character build_quadruped(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  static const QuadSpecies sp[] = {
      {"dog", 0.5, 0.9, 0.8, 1.0, 0.35, 40, 0.6, 0.9, 3, 10, 0.3, 0.28},
      {"cat", 0.35, 0.5, 0.7, 0.8, 0.25, 35, 0.8, 1.0, 6, 14, 0.25, 0.3},
      {"horse", 1.1, 1.5, 1.05, 1.2, 0.6, 50, 0.45, 0.55, 2, 6, 0.45, 0.36},
      {"deer", 0.9, 1.2, 1.0, 1.2, 0.55, 55, 0.1, 0.15, 1, 2, 0.33, 0.38},
      {"bear", 1.2, 1.8, 0.5, 0.6, 0.3, 15, 0.06, 0.1, 1, 1, 0.3, 0.15},
      {"fox", 0.5, 0.75, 0.65, 0.8, 0.3, 35, 0.8, 1.0, 4, 10, 0.28, 0.3},
      {"wolf", 0.9, 1.2, 0.8, 0.95, 0.35, 35, 0.5, 0.6, 3, 8, 0.3, 0.28},
  };
  const QuadSpecies& s = sp[rng.below(7)];
  const double BL = b.U(s.bl0, s.bl1);
  const double hh = BL * b.U(s.leg0, s.leg1);
  const double hs = hh * b.U(0.95, 1.05);
  const double w = BL * b.U(0.1, 0.14);
  const int root = b.add(-1, S(C, {"hips"}), {0, hh + 0.06 * BL, 0});
  rig.root = root;
  const int nS = b.I(2, 6);
  int chest = root;
  const Vec3 c0{0, hh + 0.06 * BL, 0}, c1{0, hs + 0.08 * BL, BL};
  for (int k = 1; k <= nS; ++k) {
    const double f = static_cast<double>(k) / nS;
    chest = b.add(chest, S(C, {"spine"}, k, false), c0 + (c1 - c0) * f + Vec3{0, 0.03 * BL * std::sin(pi * f), 0});
    rig.spine.push_back(chest);
  }
  // neck and head
  const int nN = s.neck > 0.5 ? b.I(3, 6) : b.I(1, 4);
  const double NL = BL * s.neck * b.U(0.85, 1.15), na = deg_to_rad(s.neck_deg + b.U(-8, 8));
  const Vec3 nd{0, std::sin(na), std::cos(na)};
  int nk = chest;
  Vec3 p = c1 + Vec3{0, 0.02 * BL, 0.05 * BL};
  for (int k = 1; k <= nN; ++k) {
    nk = b.add(nk, S(C, {"neck"}, k, false), p);
    rig.neck.push_back(nk);
    p = p + nd * (NL / nN);
  }
  const double HL = BL * s.head * b.U(0.85, 1.15);
  const int head = b.add(nk, S(C, {"head"}), p);
  rig.head = head;
  b.site(head, p + Vec3{0, -0.35, 0.94} * HL);
  if (b.chance(0.35)) {
    rig.jaw = b.add(head, S(C, {"jaw"}), p + Vec3{0, -0.15, 0.3} * HL);
    b.site(rig.jaw, p + Vec3{0, -0.3, 0.85} * HL);
  }
  if (b.chance(0.4))
    for (double sx : {1.0, -1.0}) {
      const int ear = b.add(head, S(side_of(sx), {"ear"}), p + Vec3{sx * 0.25, 0.25, -0.05} * HL);
      b.site(ear, p + Vec3{sx * 0.3, 0.55, -0.1} * HL);
      Limb e;
      e.joints = {ear};
      e.side = side_of(sx);
      rig.extras.push_back(e);
    }
  // tail
  const int nT = b.I(s.tn0, s.tn1);
  const double TL = BL * b.U(s.tail0, s.tail1);
  double droop = deg_to_rad(b.U(-15, 35));
  const double ty = hh + 0.08 * BL;
  if (TL * std::sin(droop) > 0.6 * ty) droop = std::asin(0.6 * ty / TL);
  Vec3 tp{0, ty, -0.12 * BL};
  const Vec3 td{0, -std::sin(droop), -std::cos(droop)};
  int tj = root;
  for (int k = 1; k <= nT; ++k) {
    tj = b.add(tj, S(C, {"tail"}, k), tp);
    rig.tail.push_back(tj);
    tp = tp + td * (TL / nT);
  }
  if (nT > 0) b.site(tj, tp);
  // legs: front pair first
  const bool scap = b.chance(0.7), paw = b.chance(0.7), hipj = b.chance(0.3);
  const double m = s.meta;
  for (int pair = 0; pair < 2; ++pair)
    for (double sx : {1.0, -1.0}) {
      const Side sd = side_of(sx);
      Limb leg;
      leg.side = sd;
      leg.pair = pair;
      int par = pair == 0 ? chest : root;
      if (pair == 0) {
        leg.pole = {0, 0, -1};
        if (scap) {
          par = b.add(par, S(sd, {"clavicle"}), {sx * 0.7 * w, hs + 0.1 * BL, BL - 0.04 * BL});
          leg.joints.push_back(par);
          leg.ik = 1;
        }
        const Vec3 sh{sx * w, hs, BL + 0.02 * BL};
        const double a1 = deg_to_rad(35), a2 = deg_to_rad(5), a3 = deg_to_rad(12);
        auto pts = leg_points(sh, hs, sx, {{-std::cos(a1), -std::sin(a1), 0.36}, {-std::cos(a2), std::sin(a2), 0.62 - m},
                                           {-std::cos(a3), std::sin(a3), m}, {-0.25, 0.97, 0.07}},
                              0.02);
        const int up = b.add(par, S(sd, {"upperarm"}), sh);
        const int fo = b.add(up, S(sd, {"forearm"}), pts[0]);
        const int hd = b.add(fo, S(sd, {"hand"}), pts[1]);
        leg.joints.insert(leg.joints.end(), {up, fo, hd});
        if (paw) {
          const int pw = b.add(hd, S(sd, {"paw"}), pts[2]);
          leg.joints.push_back(pw);
          leg.tip_site = b.site(pw, pts[3]);
        } else {
          leg.tip_site = b.site(hd, pts[3]);
        }
      } else {
        leg.pole = {0, 0, 1};
        if (hipj) {
          par = b.add(par, S(sd, {"hipjoint"}), {sx * 0.6 * w, hh + 0.03 * BL, 0});
          leg.joints.push_back(par);
          leg.ik = 1;
        }
        const Vec3 hp{sx * w, hh, 0};
        const double a1 = deg_to_rad(30), a2 = deg_to_rad(40), a3 = deg_to_rad(10);
        auto pts = leg_points(hp, hh, sx, {{-std::cos(a1), std::sin(a1), 0.36}, {-std::cos(a2), -std::sin(a2), 0.42},
                                           {-std::cos(a3), std::sin(a3), m}, {-0.25, 0.97, 0.07}},
                              0.02);
        const int up = b.add(par, S(sd, {"upperleg"}), hp);
        const int lo = b.add(up, S(sd, {"lowerleg"}), pts[0]);
        const int hk = b.add(lo, S(sd, {"horselink"}), pts[1]);
        leg.joints.insert(leg.joints.end(), {up, lo, hk});
        if (paw) {
          const int pw = b.add(hk, S(sd, {"foot"}), pts[2]);
          leg.joints.push_back(pw);
          leg.tip_site = b.site(pw, pts[3]);
        } else {
          leg.tip_site = b.site(hk, pts[3]);
        }
      }
      rig.legs.push_back(leg);
    }
  rig.leg_length = hh;
  rig.stride_ref = 0.55 * hh;
  rig.body_length = BL;
  std::vector<std::string> traits;
  if (TL > 0.75 * BL && nT > 0) traits.push_back("long-tailed");
  if (BL < 0.5) traits.push_back("small");
  if (BL > 1.3) traits.push_back("large");
  if (s.neck > 0.5) traits.push_back("long-necked");
  return finish(b, Family::quadruped, rig, s.name, traits,
                {{Naming::bip01, 2},
                 {Naming::bip01_underscore, 1},
                 {Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::camel, 1},
                 {Naming::bn_prefix, 2},
                 {Naming::rigify_def, 1},
                 {Naming::org_prefix, 1},
                 {Naming::numbered, 0.3}});
}

// ---------------------------------------------------------------------------------------------
// Arthropods: a generic radial leg (coxa, optional trochanter, femur up, tibia down to reach
// the floor, tarsal segments), and insects, spiders and crabs built from it.
// ---------------------------------------------------------------------------------------------
struct RadialLeg {
  double coxa, troch;  // lengths (0: no trochanter)
  double femur, femur_up_deg, tibia_down_deg;
  std::vector<std::array<double, 2>> tarsi;  // {length, down angle deg}
};

inline Limb add_radial_leg(Builder& b, Rig& rig, int parent, const Vec3& attach, double radial_deg, double sx, int pair,
                           const RadialLeg& g, const std::vector<std::vector<std::string>>& words) {
  // words: per segment (coxa, trochanter, femur, tibia, tarsus...) the words of its joint
  const Side sd = side_of(sx);
  const double a = deg_to_rad(radial_deg);
  const Vec3 r{sx * std::cos(a), 0, std::sin(a)};
  const Vec3 up{0, 1, 0};
  Limb leg;
  leg.side = sd;
  leg.pair = pair;
  leg.pole = {0, 1, 0};
  std::size_t wi = 0;
  auto W = [&](int idx) {
    Sem s = S(sd, words[std::min(wi, words.size() - 1)], idx);
    ++wi;
    return s;
  };
  Vec3 p = attach;
  int j = b.add(parent, W(0), p);
  leg.joints.push_back(j);
  p = p + r * g.coxa;
  if (g.troch > 0) {
    j = b.add(j, W(0), p);
    leg.joints.push_back(j);
    p = p + r * g.troch;
  } else {
    ++wi;
  }
  leg.ik = static_cast<int>(leg.joints.size());
  const double fu = deg_to_rad(g.femur_up_deg), td = deg_to_rad(g.tibia_down_deg);
  j = b.add(j, W(0), p);
  leg.joints.push_back(j);
  p = p + r * (g.femur * std::cos(fu)) + up * (g.femur * std::sin(fu));
  // tibia length so that the tip reaches y = 0
  double drop = 0;
  for (auto& t : g.tarsi) drop += t[0] * std::sin(deg_to_rad(t[1]));
  const double tib = std::max(0.2 * g.femur, (p[1] - drop) / std::sin(td));
  j = b.add(j, W(0), p);
  leg.joints.push_back(j);
  p = p + r * (tib * std::cos(td)) - up * (tib * std::sin(td));
  for (std::size_t t = 0; t < g.tarsi.size(); ++t) {
    const bool numbered = words.size() < 4 + g.tarsi.size() + 1 && g.tarsi.size() > 1;  // one word for all tarsi
    j = b.add(j, W(numbered ? static_cast<int>(t + 1) : 0), p);
    leg.joints.push_back(j);
    const double ta = deg_to_rad(g.tarsi[t][1]);
    p = p + r * (g.tarsi[t][0] * std::cos(ta)) - up * (g.tarsi[t][0] * std::sin(ta));
  }
  p[1] = std::max(0.0, p[1]);
  leg.tip_site = b.site(j, p);
  rig.legs.push_back(leg);
  return leg;
}

inline double radial_reach(const Builder& b, const Limb& l) {
  const Vec3 h = b.at(l.joints[static_cast<std::size_t>(l.ik)]);
  const Vec3 t = b.sites[static_cast<std::size_t>(l.tip_site)].second;
  return std::hypot(t[0] - h[0], t[2] - h[2]);
}

inline std::vector<Weighted> arthropod_conventions() {
  return {{Naming::snake_case, 2}, {Naming::blender, 2}, {Naming::camel, 1},      {Naming::bn_prefix, 1},
          {Naming::org_prefix, 1}, {Naming::bip01, 1},   {Naming::rigify_def, 1}, {Naming::numbered, 0.5}};
}

inline void add_antenna(Builder& b, Rig& rig, int parent, const Vec3& at, const Vec3& dir, double len, int n, double sx,
                        const std::string& word) {
  Limb a;
  a.side = side_of(sx);
  int j = parent;
  Vec3 p = at;
  for (int k = 1; k <= n; ++k) {
    j = b.add(j, S(a.side, {word}, n > 1 ? k : 0), p);
    a.joints.push_back(j);
    p = p + dir * (len / n);
  }
  a.tip_site = b.site(j, p);
  rig.antennae.push_back(a);
}

inline Character build_hexapod(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const double BL = b.U(0.03, 0.12);
  const double h = BL * b.U(0.12, 0.22);
  const int root = b.add(-1, S(C, {"thorax"}), {0, h, 0});
  rig.root = root;
  const int head = b.add(root, S(C, {"head"}), {0, h + 0.02 * BL, 0.22 * BL});
  rig.head = head;
  b.site(head, {0, h + 0.01 * BL, 0.32 * BL});
  if (b.chance(0.85)) {
    const int n = b.I(2, 4);
    const double len = BL * b.U(0.35, 0.7);
    for (double sx : {1.0, -1.0})
      add_antenna(b, rig, head, {sx * 0.03 * BL, h + 0.04 * BL, 0.28 * BL}, normalized(Vec3{sx * 0.4, 0.45, 0.8}), len, n, sx,
                  "antenna");
  }
  if (b.chance(0.4))
    for (double sx : {1.0, -1.0}) {
      const int mj = b.add(head, S(side_of(sx), {"mandible"}), {sx * 0.02 * BL, h, 0.3 * BL});
      b.site(mj, {sx * 0.005 * BL, h - 0.01 * BL, 0.36 * BL});
    }
  const int nA = b.I(1, 4);
  int aj = root;
  Vec3 ap{0, h + 0.01 * BL, -0.12 * BL};
  for (int k = 1; k <= nA; ++k) {
    aj = b.add(aj, S(C, {"abdomen"}, nA > 1 ? k : 0), ap);
    rig.tail.push_back(aj);
    ap = ap + Vec3{0, -0.03 * BL / nA, -0.5 * BL / nA};
  }
  b.site(aj, ap);
  const bool pairwords = b.chance(0.5), troch = b.chance(0.3);
  const int ntars = b.I(1, 2);
  static const char* pw[] = {"front", "mid", "hind"};
  const double zs[] = {0.12, 0.0, -0.12}, ang[] = {b.U(35, 55), b.U(-10, 10), b.U(-60, -40)};
  const double fl = BL * b.U(0.25, 0.4), fu = b.U(25, 45), td = b.U(60, 80);
  double reach = 0;
  for (int pr = 0; pr < 3; ++pr)
    for (double sx : {1.0, -1.0}) {
      RadialLeg g;
      g.coxa = 0.05 * BL;
      g.troch = troch ? 0.03 * BL : 0;
      g.femur = fl * (pr == 2 ? 1.2 : 1.0);
      g.femur_up_deg = fu;
      g.tibia_down_deg = td;
      for (int t = 0; t < ntars; ++t) g.tarsi.push_back({0.15 * BL / ntars, 30.0 - 10 * t});
      const std::string lw = pairwords ? std::string(pw[pr]) + "_leg" : "leg" + std::to_string(pr + 1);
      auto leg = add_radial_leg(b, rig, root, {sx * 0.05 * BL, h, zs[pr] * BL}, ang[pr], sx, pr, g,
                                {{lw, "coxa"}, {lw, "trochanter"}, {lw, "femur"}, {lw, "tibia"}, {lw, "tarsus"}});
      reach = std::max(reach, radial_reach(b, leg));
    }
  rig.leg_length = h;
  rig.stride_ref = 0.35 * reach;
  rig.body_length = BL;
  std::vector<std::string> traits;
  if (!rig.antennae.empty() && b.chance(0.5)) traits.push_back("six-legged");
  const std::string noun = b.pick(std::vector<std::string>{"ant", "beetle", "cockroach", "insect"});
  return finish(b, Family::hexapod, rig, noun, traits, arthropod_conventions());
}

inline Character build_spider(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const double BL = b.U(0.02, 0.15);
  const double h = BL * b.U(0.14, 0.25);
  const int root = b.add(-1, S(C, {"cephalothorax"}), {0, h, 0});
  rig.root = root;
  int par = root;
  if (b.chance(0.4)) {
    par = b.add(root, S(C, {"pedicel"}), {0, h, -0.12 * BL});
    rig.tail.push_back(par);
  }
  const int ab = b.add(par, S(C, {"abdomen"}), {0, h + 0.04 * BL, -0.2 * BL});
  rig.tail.push_back(ab);
  b.site(ab, {0, h + 0.06 * BL, -0.75 * BL});
  rig.head = root;
  if (b.chance(0.7)) {
    const int n = b.I(2, 3);
    for (double sx : {1.0, -1.0})
      add_antenna(b, rig, root, {sx * 0.04 * BL, h, 0.14 * BL}, normalized(Vec3{sx * 0.3, -0.25, 0.9}), 0.2 * BL, n, sx,
                  "pedipalp");
  }
  if (b.chance(0.4))
    for (double sx : {1.0, -1.0}) {
      const int cj = b.add(root, S(side_of(sx), {"chelicera"}), {sx * 0.02 * BL, h, 0.16 * BL});
      b.site(cj, {sx * 0.02 * BL, h - 0.05 * BL, 0.2 * BL});
    }
  const bool troch = b.chance(0.4), tarsus = b.chance(0.6);
  const double fl = BL * b.U(0.4, 0.6), fu = b.U(40, 60), td = b.U(55, 75);
  const double ang[] = {b.U(50, 65), b.U(20, 30), b.U(-20, -10), b.U(-55, -45)};
  const double zs[] = {0.1, 0.04, -0.02, -0.08}, lf[] = {1.15, 1.0, 0.9, 1.15};
  double reach = 0;
  for (int pr = 0; pr < 4; ++pr)
    for (double sx : {1.0, -1.0}) {
      RadialLeg g;
      g.coxa = 0.05 * BL;
      g.troch = troch ? 0.03 * BL : 0;
      g.femur = fl * lf[pr];
      g.femur_up_deg = fu;
      g.tibia_down_deg = td;
      g.tarsi.push_back({0.3 * g.femur, 50});
      if (tarsus) g.tarsi.push_back({0.15 * g.femur, 25});
      const std::string lw = "leg" + std::to_string(pr + 1);
      auto leg = add_radial_leg(b, rig, root, {sx * 0.07 * BL, h, zs[pr] * BL}, ang[pr], sx, pr, g,
                                {{lw, "coxa"}, {lw, "trochanter"}, {lw, "femur"}, {lw, "tibia"}, {lw, "metatarsus"}, {lw, "tarsus"}});
      reach = std::max(reach, radial_reach(b, leg));
    }
  rig.leg_length = h;
  rig.stride_ref = 0.3 * reach;
  rig.body_length = BL;
  std::vector<std::string> traits;
  if (BL > 0.1) traits.push_back("large");
  if (BL < 0.04) traits.push_back("tiny");
  if (fl > 0.55 * BL) traits.push_back("long-legged");
  const std::string noun = BL > 0.1 && b.chance(0.5) ? "tarantula" : "spider";
  return finish(b, Family::spider, rig, noun, traits, arthropod_conventions());
}

inline Character build_crab(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const double CW = b.U(0.08, 0.35);
  const double h = CW * b.U(0.18, 0.3);
  const int root = b.add(-1, S(C, {"carapace"}), {0, h, 0});
  rig.root = root;
  rig.head = root;
  if (b.chance(0.3)) {
    const int abd = b.add(root, S(C, {"abdomen"}), {0, h - 0.05 * CW, -0.15 * CW});
    rig.tail.push_back(abd);
    b.site(abd, {0, h - 0.07 * CW, -0.3 * CW});
  }
  if (b.chance(0.7)) {
    const int n = b.I(1, 2);
    for (double sx : {1.0, -1.0})
      add_antenna(b, rig, root, {sx * 0.08 * CW, h + 0.05 * CW, 0.3 * CW}, normalized(Vec3{sx * 0.2, 0.9, 0.3}), 0.12 * CW, n,
                  sx, "eyestalk");
  }
  // claws
  const bool pollex = b.chance(0.6);
  const double cs = b.U(0.8, 1.3);
  for (double sx : {1.0, -1.0}) {
    const Side sd = side_of(sx);
    Limb cl;
    cl.side = sd;
    Vec3 p{sx * 0.3 * CW, h, 0.28 * CW};
    int j = b.add(root, S(sd, {"claw", "coxa"}), p);
    cl.joints.push_back(j);
    p = p + Vec3{sx * 0.08, 0.02, 0.08} * (CW * cs);
    j = b.add(j, S(sd, {"claw", "merus"}), p);
    cl.joints.push_back(j);
    p = p + Vec3{sx * 0.15, 0.03, 0.15} * (CW * cs);
    j = b.add(j, S(sd, {"claw", "carpus"}), p);
    cl.joints.push_back(j);
    p = p + Vec3{sx * 0.02, 0.0, 0.12} * (CW * cs);
    const int prop = b.add(j, S(sd, {"claw", "propodus"}), p);
    cl.joints.push_back(prop);
    const Vec3 pd = p + Vec3{0, 0.025, 0.15} * (CW * cs);
    const int dac = b.add(prop, S(sd, {"claw", "dactyl"}), pd);
    cl.joints.push_back(dac);
    cl.tip_site = b.site(dac, pd + Vec3{0, -0.01, 0.12} * (CW * cs));
    if (pollex) {
      const Vec3 pp = p + Vec3{0, -0.02, 0.15} * (CW * cs);
      const int po = b.add(prop, S(sd, {"claw", "pollex"}), pp);
      b.site(po, pp + Vec3{0, 0.005, 0.12} * (CW * cs));
    }
    rig.claws.push_back(cl);
  }
  const bool dactyl = b.chance(0.7);
  const double ml = CW * b.U(0.35, 0.5), mu = b.U(25, 35), td = b.U(45, 60);
  const double ang[] = {b.U(20, 30), b.U(3, 12), b.U(-15, -5), b.U(-35, -25)};
  const double zs[] = {0.12, 0.04, -0.04, -0.12};
  double reach = 0;
  for (int pr = 0; pr < 4; ++pr)
    for (double sx : {1.0, -1.0}) {
      RadialLeg g;
      g.coxa = 0.06 * CW;
      g.troch = 0;
      g.femur = ml * (pr == 3 ? 0.9 : 1.0);
      g.femur_up_deg = mu;
      g.tibia_down_deg = td;
      if (dactyl) {
        g.tarsi.push_back({0.25 * CW, 65});
        g.tarsi.push_back({0.15 * CW, 80});
      } else {
        g.tarsi.push_back({0.35 * CW, 70});
      }
      const std::string lw = "leg" + std::to_string(pr + 1);
      auto leg = add_radial_leg(b, rig, root, {sx * 0.4 * CW, h, zs[pr] * CW}, ang[pr], sx, pr, g,
                                {{lw, "coxa"}, {lw, "basis"}, {lw, "merus"}, {lw, "carpus"}, {lw, "propodus"}, {lw, "dactyl"}});
      reach = std::max(reach, radial_reach(b, leg));
    }
  rig.leg_length = h;
  rig.stride_ref = 0.3 * reach;
  rig.body_length = CW;
  std::vector<std::string> traits;
  if (cs > 1.15) traits.push_back("big-clawed");
  if (CW < 0.12) traits.push_back("small");
  return finish(b, Family::crab, rig, "crab", traits, arthropod_conventions());
}

// ---------------------------------------------------------------------------------------------
// Snakes and fish
// ---------------------------------------------------------------------------------------------
inline Character build_snake(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const int N = b.I(10, 40);
  const double SL = b.U(0.6, 3.0);
  const double seg = SL * 0.9 / N;
  const int root = b.add(-1, S(C, {"root"}), {0, 0, 0});
  rig.root = root;
  const double hl = 0.05 * SL;
  const int head = b.add(root, S(C, {"head"}), {0, 0, seg * 0.8});
  rig.head = head;
  b.site(head, {0, 0, seg * 0.8 + hl});
  if (b.chance(0.4)) {
    rig.jaw = b.add(head, S(C, {"jaw"}), {0, 0, seg * 0.8 + 0.2 * hl});
    b.site(rig.jaw, {0, 0, seg * 0.8 + 0.9 * hl});
  }
  if (b.chance(0.2)) {
    int t = b.add(head, S(C, {"tongue"}, 1), {0, 0, seg * 0.8 + 0.5 * hl});
    t = b.add(t, S(C, {"tongue"}, 2), {0, 0, seg * 0.8 + 1.0 * hl});
    b.site(t, {0, 0, seg * 0.8 + 1.5 * hl});
  }
  rig.body.push_back(root);
  const int nspine = static_cast<int>(std::lround(N * b.U(0.7, 0.85)));
  int j = root;
  for (int k = 1; k <= N; ++k) {
    const bool tail = k > nspine;
    j = b.add(j, S(C, {tail ? "tail" : "spine"}, tail ? k - nspine : k), {0, 0, -seg * k});
    rig.body.push_back(j);
  }
  const int tip = b.site(j, {0, 0, -seg * (N + 0.7)});
  Limb body;
  body.joints = rig.body;
  body.tip_site = tip;
  rig.extras.push_back(body);
  rig.body_length = SL;
  rig.leg_length = 0;
  std::vector<std::string> traits;
  if (SL > 2.2) traits.push_back("long");
  if (SL < 1.0) traits.push_back("small");
  return finish(b, Family::snake, rig, b.chance(0.85) ? "snake" : "serpent", traits,
                {{Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::camel, 1},
                 {Naming::bn_prefix, 2},
                 {Naming::bip01, 1},
                 {Naming::org_prefix, 1},
                 {Naming::numbered, 0.5}});
}

inline Character build_fish(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  static const char* kinds[] = {"fish", "trout", "shark", "tuna", "goldfish", "carp"};
  const std::string noun = kinds[rng.below(6)];
  const double FL = noun == "shark" ? b.U(1.0, 3.0) : noun == "goldfish" ? b.U(0.08, 0.2) : b.U(0.2, 1.2);
  const double fh = FL * (noun == "goldfish" ? b.U(0.2, 0.3) : b.U(0.1, 0.18));
  const int root = b.add(-1, S(C, {"root"}), {0, fh, 0});
  rig.root = root;
  const int head = b.add(root, S(C, {"head"}), {0, fh, 0.12 * FL});
  rig.head = head;
  b.site(head, {0, fh - 0.01 * FL, 0.25 * FL});
  if (b.chance(0.4)) {
    rig.jaw = b.add(head, S(C, {"jaw"}), {0, fh - 0.03 * FL, 0.17 * FL});
    b.site(rig.jaw, {0, fh - 0.04 * FL, 0.25 * FL});
  }
  const int nB = b.I(4, 14);
  rig.body.push_back(root);
  int j = root;
  for (int k = 1; k <= nB; ++k) {
    j = b.add(j, S(C, {"spine"}, k), {0, fh, -0.7 * FL * k / nB});
    rig.body.push_back(j);
  }
  const Vec3 tb = b.at(j);
  Limb caudal;
  if (b.chance(0.6)) {
    const int up = b.add(j, S(C, {"tail", "fin", "upper"}), tb + Vec3{0, 0.02, -0.03} * FL);
    b.site(up, tb + Vec3{0, 0.12, -0.13} * FL);
    const int lo = b.add(j, S(C, {"tail", "fin", "lower"}), tb + Vec3{0, -0.02, -0.03} * FL);
    b.site(lo, tb + Vec3{0, -0.1, -0.12} * FL);
    caudal.joints = {up, lo};
  } else {
    const int tf = b.add(j, S(C, {"tail", "fin"}), tb + Vec3{0, 0, -0.04} * FL);
    b.site(tf, tb + Vec3{0, 0, -0.15} * FL);
    caudal.joints = {tf};
  }
  rig.tail = caudal.joints;
  const int np = b.I(1, 2);
  for (double sx : {1.0, -1.0}) {
    Limb f;
    f.side = side_of(sx);
    Vec3 p{sx * 0.05 * FL, fh - 0.04 * FL, 0.03 * FL};
    const Vec3 d = normalized(Vec3{sx * 0.7, -0.4, -0.6});
    int fj = root;
    for (int k = 1; k <= np; ++k) {
      fj = b.add(fj, S(f.side, {"pectoral", "fin"}, np > 1 ? k : 0), p);
      f.joints.push_back(fj);
      p = p + d * (0.12 * FL / np);
    }
    f.tip_site = b.site(fj, p);
    rig.fins.push_back(f);
  }
  const int third = rig.body[static_cast<std::size_t>(std::max(1, nB / 3))];
  if (b.chance(0.4))
    for (double sx : {1.0, -1.0}) {
      Limb f;
      f.side = side_of(sx);
      f.pair = 1;
      const Vec3 p = b.at(third) + Vec3{sx * 0.03, -0.06, 0} * FL;
      const int fj = b.add(third, S(f.side, {"pelvic", "fin"}), p);
      f.joints = {fj};
      f.tip_site = b.site(fj, p + Vec3{sx * 0.02, -0.05, -0.06} * FL);
      rig.fins.push_back(f);
    }
  if (b.chance(0.6)) {
    const int quarter = rig.body[static_cast<std::size_t>(std::max(1, nB / 4))];
    const int nd = b.I(1, 2);
    Limb f;
    f.pair = 2;
    int fj = quarter;
    Vec3 p = b.at(quarter) + Vec3{0, 0.8 * fh, 0};
    for (int k = 1; k <= nd; ++k) {
      fj = b.add(fj, S(C, {"dorsal", "fin"}, nd > 1 ? k : 0), p);
      f.joints.push_back(fj);
      p = p + Vec3{0, 0.08, -0.06} * (FL / nd);
    }
    f.tip_site = b.site(fj, p);
    rig.fins.push_back(f);
  }
  if (b.chance(0.3)) {
    const int two = rig.body[static_cast<std::size_t>(std::max(1, 2 * nB / 3))];
    Limb f;
    f.pair = 3;
    const Vec3 p = b.at(two) + Vec3{0, -0.7 * fh, 0};
    const int fj = b.add(two, S(C, {"anal", "fin"}), p);
    f.joints = {fj};
    f.tip_site = b.site(fj, p + Vec3{0, -0.04, -0.05} * FL);
    rig.fins.push_back(f);
  }
  rig.body_length = FL;
  std::vector<std::string> traits;
  if (FL > 1.5) traits.push_back("large");
  if (FL < 0.25) traits.push_back("small");
  return finish(b, Family::fish, rig, noun, traits,
                {{Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::camel, 1},
                 {Naming::bn_prefix, 2},
                 {Naming::bip01, 1},
                 {Naming::org_prefix, 1},
                 {Naming::numbered, 0.5}});
}

// ---------------------------------------------------------------------------------------------
// Birds
// ---------------------------------------------------------------------------------------------
struct BirdSpecies {
  const char* name;
  double bl0, bl1, leg, neck;
  int nn0, nn1;
  double wing, tail;
};

inline Character build_bird(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  static const BirdSpecies sp[] = {
      {"pigeon", 0.25, 0.35, 0.45, 0.35, 3, 5, 1.2, 0.4}, {"crow", 0.35, 0.5, 0.5, 0.3, 3, 5, 1.4, 0.4},
      {"chicken", 0.35, 0.5, 0.7, 0.4, 3, 6, 0.9, 0.35}, {"duck", 0.4, 0.6, 0.4, 0.5, 4, 7, 1.3, 0.2},
      {"heron", 0.6, 0.9, 1.3, 1.0, 5, 8, 1.5, 0.25},    {"eagle", 0.6, 0.9, 0.6, 0.35, 3, 5, 1.9, 0.45},
      {"parrot", 0.3, 0.45, 0.45, 0.3, 3, 4, 1.1, 0.6},
  };
  const BirdSpecies& s = sp[rng.below(7)];
  const double BL = b.U(s.bl0, s.bl1);
  const double LH = BL * s.leg * b.U(0.9, 1.1);
  const int root = b.add(-1, S(C, {"hips"}), {0, LH + 0.05 * BL, 0});
  rig.root = root;
  const int nS = b.I(1, 3);
  int chest = root;
  const Vec3 c0{0, LH + 0.05 * BL, 0}, c1{0, LH + 0.15 * BL, 0.35 * BL};
  for (int k = 1; k <= nS; ++k) {
    chest = b.add(chest, S(C, {"spine"}, k, false), c0 + (c1 - c0) * (static_cast<double>(k) / nS));
    rig.spine.push_back(chest);
  }
  const int nN = b.I(s.nn0, s.nn1);
  const double NL = BL * s.neck * b.U(0.85, 1.15), na = deg_to_rad(b.U(55, 75));
  const Vec3 nd{0, std::sin(na), std::cos(na)};
  Vec3 p = c1 + Vec3{0, 0.04 * BL, 0.08 * BL};
  int nk = chest;
  for (int k = 1; k <= nN; ++k) {
    nk = b.add(nk, S(C, {"neck"}, k, false), p);
    rig.neck.push_back(nk);
    p = p + nd * (NL / nN);
  }
  const int head = b.add(nk, S(C, {"head"}), p);
  rig.head = head;
  const double beak = BL * b.U(0.08, 0.2) * (s.name == std::string("heron") ? 1.8 : 1.0);
  b.site(head, p + Vec3{0, -0.02 * BL, 0.06 * BL + beak});
  if (b.chance(0.3)) {
    rig.jaw = b.add(head, S(C, {"beak", "lower"}), p + Vec3{0, -0.03 * BL, 0.05 * BL});
    b.site(rig.jaw, p + Vec3{0, -0.04 * BL, 0.05 * BL + 0.9 * beak});
  }
  // wings
  const double W = BL * s.wing * b.U(0.9, 1.1);
  const int nd_ = b.I(0, 2);
  for (double sx : {1.0, -1.0}) {
    Limb wing;
    wing.side = side_of(sx);
    Vec3 q = c1 + Vec3{sx * 0.1 * BL, 0.04 * BL, -0.02 * BL};
    const double segs[] = {0.28, 0.32, 0.25};
    int j = chest;
    int idx = 1;
    for (double sg : segs) {
      j = b.add(j, S(wing.side, {"wing"}, idx++), q);
      wing.joints.push_back(j);
      q = q + Vec3{sx, 0, -0.06} * (sg * W);
    }
    for (int k = 0; k < nd_; ++k) {
      j = b.add(j, S(wing.side, {"wing"}, idx++), q);
      wing.joints.push_back(j);
      q = q + Vec3{sx, 0, -0.1} * (0.15 * W / nd_);
    }
    wing.tip_site = b.site(j, q);
    rig.wings.push_back(wing);
  }
  // tail
  const int nT = b.I(1, 3);
  const double TL = BL * s.tail * b.U(0.8, 1.2);
  Vec3 tp{0, LH + 0.06 * BL, -0.12 * BL};
  int tj = root;
  for (int k = 1; k <= nT; ++k) {
    tj = b.add(tj, S(C, {"tail"}, k), tp);
    rig.tail.push_back(tj);
    tp = tp + Vec3{0, 0.25, -0.97} * (TL / nT);
  }
  b.site(tj, tp);
  if (b.chance(0.3))
    for (double sx : {1.0, -1.0}) {
      const int fj = b.add(tj, S(side_of(sx), {"tail", "feather"}), tp);
      b.site(fj, tp + Vec3{sx * 0.12, 0.02, -0.2} * TL);
    }
  // legs
  const bool hipj = b.chance(0.3), toes = b.chance(0.4);
  for (double sx : {1.0, -1.0}) {
    const Side sd = side_of(sx);
    Limb leg;
    leg.side = sd;
    leg.pole = {0, 0, 1};
    int par = root;
    if (hipj) {
      par = b.add(par, S(sd, {"hipjoint"}), {sx * 0.06 * BL, LH + 0.04 * BL, 0.02 * BL});
      leg.joints.push_back(par);
      leg.ik = 1;
    }
    const Vec3 hp{sx * 0.1 * BL, LH, 0.03 * BL};
    const double fh = 0.03 * LH;
    const double a1 = deg_to_rad(40), a2 = deg_to_rad(35), a3 = deg_to_rad(8);
    auto pts = leg_points(hp, LH - fh, sx, {{-std::cos(a1), std::sin(a1), 0.28}, {-std::cos(a2), -std::sin(a2), 0.42},
                                            {-std::cos(a3), std::sin(a3), 0.3}},
                          0.0);
    const int th = b.add(par, S(sd, {"upperleg"}), hp);
    const int sh = b.add(th, S(sd, {"lowerleg"}), pts[0]);
    const int ta = b.add(sh, S(sd, {"tarsus"}), pts[1]);
    Vec3 fp = pts[2];
    fp[1] = fh;
    const int ft = b.add(ta, S(sd, {"foot"}), fp);
    leg.joints.insert(leg.joints.end(), {th, sh, ta, ft});
    const double tl = 0.25 * LH * (s.name == std::string("heron") ? 0.6 : 1.0);
    if (toes) {
      const double angs[] = {0, 25, -25};
      for (int t = 0; t < 3; ++t) {
        const double a = deg_to_rad(angs[t]) * sx;
        const Vec3 tq = fp + Vec3{std::sin(a) * 0.1 * tl, -fh * 0.5, std::cos(a) * 0.1 * tl};
        const int tjn = b.add(ft, S(sd, {"toe"}, t + 1), tq);
        const int st = b.site(tjn, Vec3{tq[0] + std::sin(a) * tl, 0, tq[2] + std::cos(a) * tl});
        if (t == 0) leg.tip_site = st;
      }
      const int hx = b.add(ft, S(sd, {"hallux"}), fp + Vec3{0, -fh * 0.5, -0.05 * tl});
      b.site(hx, fp + Vec3{0, -fh, -0.5 * tl});
    } else {
      leg.tip_site = b.site(ft, Vec3{fp[0], 0, fp[2] + tl});
    }
    rig.legs.push_back(leg);
  }
  rig.leg_length = LH;
  rig.stride_ref = 0.5 * LH;
  rig.body_length = BL;
  std::vector<std::string> traits;
  if (s.neck >= 0.5) traits.push_back("long-necked");
  if (BL < 0.32) traits.push_back("small");
  if (W > 1.6 * BL) traits.push_back("broad-winged");
  return finish(b, Family::bird, rig, s.name, traits,
                {{Naming::bip01, 1},
                 {Naming::snake_case, 2},
                 {Naming::blender, 2},
                 {Naming::camel, 1},
                 {Naming::bn_prefix, 2},
                 {Naming::rigify_def, 1},
                 {Naming::org_prefix, 1},
                 {Naming::numbered, 0.3}});
}

// ---------------------------------------------------------------------------------------------
// Robots
// ---------------------------------------------------------------------------------------------
inline Character build_robot_arm(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const int nL = b.I(4, 7);
  const int root = b.add(-1, S(C, {"base"}), {0, 0, 0});
  rig.root = root;
  const double sc = b.U(0.6, 1.4);
  std::vector<double> len = {b.U(0.08, 0.15), b.U(0.3, 0.55), b.U(0.25, 0.5)};
  while (static_cast<int>(len.size()) < nL) len.push_back(b.U(0.05, 0.12));
  std::vector<int> axes;
  if (nL == 7) axes = {1, 0, 1, 0, 1, 0, 1};
  else {
    axes = {1, 0, 0};
    const int rest[] = {0, 1, 0, 1};
    for (int k = 3; k < nL; ++k) axes.push_back(rest[k - 3]);
  }
  static const std::vector<std::vector<std::string>> ur = {{"shoulder", "pan"}, {"shoulder", "lift"}, {"elbow"},
                                                           {"wrist"},           {"wrist"},            {"wrist"}};
  Limb arm;
  double y = b.U(0.05, 0.15) * sc;
  int j = root;
  for (int k = 0; k < nL; ++k) {
    Sem s = nL == 7 || nL == 4 ? S(C, {"joint"}, k + 1) : (k < 3 ? S(C, ur[static_cast<std::size_t>(k)]) : S(C, {"wrist"}, k - 2));
    j = b.add(j, s, {0, y, 0});
    arm.joints.push_back(j);
    y += len[static_cast<std::size_t>(k)] * sc;
  }
  if (b.chance(0.6)) {
    const int g = b.add(j, S(C, {"gripper"}), {0, y, 0});
    for (double sx : {1.0, -1.0}) {
      const int f = b.add(g, S(side_of(sx), {"finger"}), {sx * 0.02 * sc, y + 0.02 * sc, 0});
      b.site(f, {sx * 0.02 * sc, y + 0.08 * sc, 0});
    }
  } else if (b.chance(0.5)) {
    const int t = b.add(j, S(C, {"tool"}), {0, y, 0});
    b.site(t, {0, y + 0.05 * sc, 0});
  } else {
    b.site(j, {0, y, 0});
  }
  rig.arms.push_back(arm);
  rig.arm_axes = axes;
  rig.body_length = y;
  std::vector<std::string> traits;
  if (y > 1.2) traits.push_back("tall");
  if (y < 0.75) traits.push_back("small");
  if (nL == 7) traits.push_back("seven-jointed");
  return finish(b, Family::robot_arm, rig, b.chance(0.7) ? "robot arm" : "robotic arm", traits,
                {{Naming::urdf, 3}, {Naming::numbered, 2}, {Naming::snake_case, 1}, {Naming::camel, 1}});
}

inline Character build_robot_legged(Rng& rng) {
  Builder b(rng);
  Rig rig;
  const Side C = Side::center;
  const bool hex = b.chance(0.3);
  rig.hexapod_robot = hex;
  std::string noun;
  if (!hex) {
    const double BL = b.U(0.4, 1.1), L = BL * b.U(0.4, 0.6), w = BL * b.U(0.15, 0.25), hw = 0.08 * BL;
    const bool foot = b.chance(0.5);
    const double fr = foot ? 0.04 * L : 0;
    const int root = b.add(-1, S(C, {"base"}), {0, 2 * L + fr + 0.03 * BL, 0});
    rig.root = root;
    const int cfg = b.I(0, 2);  // 0 all knees back, 1 X, 2 all forward
    for (int pr = 0; pr < 2; ++pr)
      for (double sx : {1.0, -1.0}) {
        const Side sd = side_of(sx);
        const std::string fb = pr == 0 ? "front" : "hind";
        Limb leg;
        leg.side = sd;
        leg.pair = pr;
        const double z = pr == 0 ? BL / 2 : -BL / 2;
        const bool back = cfg == 0 || (cfg == 1 && pr == 0);
        leg.pole = {0, 0, back ? -1.0 : 1.0};
        const int hip = b.add(root, S(sd, {fb, "hip"}), {sx * w, 2 * L + fr, z});
        const int th = b.add(hip, S(sd, {fb, "thigh"}), {sx * (w + hw), 2 * L + fr, z});
        const int ca = b.add(th, S(sd, {fb, "calf"}), {sx * (w + hw), L + fr, z});
        leg.joints = {hip, th, ca};
        leg.ik = 1;
        if (foot) {
          const int ft = b.add(ca, S(sd, {fb, "foot"}), {sx * (w + hw), fr, z});
          leg.joints.push_back(ft);
          leg.tip_site = b.site(ft, {sx * (w + hw), 0, z});
        } else {
          leg.tip_site = b.site(ca, {sx * (w + hw), 0, z});
        }
        rig.legs.push_back(leg);
      }
    if (b.chance(0.4)) {
      const int h = b.add(root, S(C, {"head"}), {0, 2 * L + fr + 0.05 * BL, BL / 2 + 0.1 * BL});
      rig.head = h;
      b.site(h, {0, 2 * L + fr + 0.05 * BL, BL / 2 + 0.2 * BL});
    }
    if (b.chance(0.2)) {
      Limb arm;
      int j = root;
      Vec3 p{0, 2 * L + fr + 0.08 * BL, 0.2 * BL};
      for (int k = 1; k <= 3; ++k) {
        j = b.add(j, S(C, {"arm"}, k), p);
        arm.joints.push_back(j);
        p = p + Vec3{0, 0.02, 0.25} * BL;
      }
      arm.tip_site = b.site(j, p);
      rig.arms.push_back(arm);
    }
    rig.leg_length = 2 * L;
    rig.stride_ref = 0.45 * L;
    rig.body_length = BL;
    noun = b.pick(std::vector<std::string>{"robot dog", "quadruped robot", "legged robot"});
  } else {
    const double BL = b.U(0.3, 0.8), Lf = BL * b.U(0.35, 0.5), Lt = BL * b.U(0.35, 0.55), co = 0.1 * BL;
    const int root = b.add(-1, S(C, {"base"}), {0, Lt + 0.02 * BL, 0});
    rig.root = root;
    const double ang[] = {40, 0, -40};
    const double zs[] = {0.35, 0, -0.35};
    static const char* fb[] = {"front", "middle", "hind"};
    for (int pr = 0; pr < 3; ++pr)
      for (double sx : {1.0, -1.0}) {
        const Side sd = side_of(sx);
        const double a = deg_to_rad(ang[pr]);
        const Vec3 r{sx * std::cos(a), 0, std::sin(a)};
        Limb leg;
        leg.side = sd;
        leg.pair = pr;
        leg.pole = {0, 1, 0};
        const Vec3 at{sx * 0.2 * BL, Lt, zs[pr] * BL};
        const int cx = b.add(root, S(sd, {fb[pr], "coxa"}), at);
        const int fe = b.add(cx, S(sd, {fb[pr], "femur"}), at + r * co);
        const int ti = b.add(fe, S(sd, {fb[pr], "tibia"}), at + r * (co + Lf));
        leg.joints = {cx, fe, ti};
        leg.ik = 1;
        Vec3 tip = at + r * (co + Lf);
        tip[1] = 0;
        leg.tip_site = b.site(ti, tip);
        rig.legs.push_back(leg);
      }
    rig.leg_length = Lt;
    rig.stride_ref = 0.3 * Lf;
    rig.body_length = BL;
    noun = b.pick(std::vector<std::string>{"hexapod robot", "six-legged robot"});
  }
  std::vector<std::string> traits;
  if (b.chance(0.3)) traits.push_back(b.pick(std::vector<std::string>{"small", "sturdy", "nimble"}));
  std::vector<Weighted> conv = {{Naming::urdf, 3}, {Naming::snake_case, 1}, {Naming::camel, 1}, {Naming::numbered, 0.5}};
  if (!hex) conv.push_back({Naming::anymal, 2});
  return finish(b, Family::robot_legged, rig, noun, traits, conv);
}

}  // namespace samor::zoo::detail
// ---- end samor/skeleton/detail/zoo_bodies.hpp ----
// ---- begin samor/skeleton/detail/zoo_motion.hpp ----
// Motion synthesis of the procedural zoo. Every clip is made per frame as local joint
// rotations plus a root position:
//  - a root trajectory (speed, yaw rate, direction of travel; jumps piecewise ballistic);
//  - legs by analytic two-bone IK towards foot targets of a periodic gait: a foot in stance is
//    held at the footprint the body will pass over mid-stance, a foot in swing moves between
//    footprints on an arc; joints below the two IK segments keep the heading (feet stay flat);
//    the root is lowered where a stance foot would be out of reach, so planted feet never slide;
//  - the rest (spines, necks, tails, arms, wings, fins, antennae, claws, fingers, snake and fish
//    bodies, robot arm joints) by oscillators whose amplitude follows the style and whose
//    frequency follows the speed; snakes follow their own path (no sideways slip).
// Finally a floor pass lifts the root in the rare frame where a joint would dip below y = 0,
// and rotations become Euler channels in each joint's order, unwrapped frame to frame.

#include <algorithm>
#include <cmath>
#include <functional>
#include <string>
#include <vector>


namespace samor::zoo::detail {

/// Rotation by `angle` radians about a unit axis (Rodrigues).
inline Mat3 axis_angle(const Vec3& axis, double angle) {
  const Vec3 k = normalized(axis);
  const double c = std::cos(angle), s = std::sin(angle), v = 1 - c;
  return {{{c + k[0] * k[0] * v, k[0] * k[1] * v - k[2] * s, k[0] * k[2] * v + k[1] * s},
           {k[1] * k[0] * v + k[2] * s, c + k[1] * k[1] * v, k[1] * k[2] * v - k[0] * s},
           {k[2] * k[0] * v - k[1] * s, k[2] * k[1] * v + k[0] * s, c + k[2] * k[2] * v}}};
}

/// Root trajectory in the floor plane.
struct Trajectory {
  std::function<Vec3(double)> xz;    // (x, 0, z) at time t
  std::function<double(double)> yaw;  // heading (radians, about +Y; 0 faces +Z)
};

/// Constant speed v along heading + alpha, constant yaw rate omega, from the origin facing +Z.
inline Trajectory arc_trajectory(double v, double omega, double alpha) {
  Trajectory tr;
  tr.yaw = [omega](double t) { return omega * t; };
  tr.xz = [v, omega, alpha](double t) -> Vec3 {
    if (std::abs(omega) < 1e-9) return {v * t * std::sin(alpha), 0, v * t * std::cos(alpha)};
    const double a0 = alpha, a1 = alpha + omega * t;
    return {v / omega * (std::cos(a0) - std::cos(a1)), 0, v / omega * (std::sin(a1) - std::sin(a0))};
  };
  return tr;
}

/// arc_trajectory whose heading also wanders: the yaw rate omega + wander * (a slow random wave of
/// two sinusoids, 0.1-0.5 Hz, drawn from `seed`), the path integrated along that heading (midpoint
/// rule, 10 ms steps, backwards for t < 0): a walk that drifts left and right as real walks do.
inline Trajectory wandering_trajectory(double v, double omega, double alpha, double wander, std::uint64_t seed) {
  Rng r(seed ^ 0x77616e646572ULL);
  const double f1 = r.uniform(0.1, 0.3), f2 = r.uniform(0.3, 0.5);
  const double p1 = r.uniform(0.0, 2 * pi), p2 = r.uniform(0.0, 2 * pi);
  Trajectory tr;
  tr.yaw = [=](double t) {
    const double w1 = 2 * pi * f1, w2 = 2 * pi * f2;
    return omega * t + wander * (0.6 * (std::cos(p1) - std::cos(w1 * t + p1)) / w1 + 0.4 * (std::cos(p2) - std::cos(w2 * t + p2)) / w2);
  };
  tr.xz = [=, yaw = tr.yaw](double t) -> Vec3 {
    const int n = std::max(1, static_cast<int>(std::ceil(std::abs(t) / 0.01)));
    const double h = t / n;
    double x = 0, z = 0;
    for (int k = 0; k < n; ++k) {
      const double a = yaw((k + 0.5) * h) + alpha;
      x += v * h * std::sin(a);
      z += v * h * std::cos(a);
    }
    return {x, 0, z};
  };
  return tr;
}

struct Gait {
  double freq = 0;  // cycles per second; 0: feet stay planted
  double duty = 1;  // stance fraction of a cycle
  std::vector<double> phase;  // per leg
  double lift = 0;  // swing height
};

struct LegIK {
  int a = -1, b = -1, c = -1;  // first IK joint, second, ankle (-1: the ankle is the tip End Site)
  int parent = -1;
  double la = 0, lb = 0;
  Vec3 d1r{}, d2r{}, n0{}, tip_from_ankle{}, tip_rel{}, pole{};
};

struct Synth {
  const Character& ch;
  const Skeleton& sk;
  const Rig& rig;
  ClipSpec spec;
  Rng& rng;
  int T = 0, J = 0;
  double dt = 0.05;
  std::vector<Vec3> rest, rest_site;
  std::vector<std::vector<Mat3>> L;
  std::vector<Vec3> rootp;
  std::vector<Mat3> G;
  std::vector<Vec3> P;
  std::vector<LegIK> legs;
  std::vector<double> tau;  // the motion's time at each frame (s): t * dt, warped by spec.pace_variation

  Synth(const Character& c, const ClipSpec& s, Rng& r) : ch(c), sk(c.skeleton), rig(c.rig), spec(s), rng(r) {
    T = std::max(2, spec.frames);
    J = static_cast<int>(sk.joint_count());
    dt = 1.0 / spec.fps;
    tau = warped_time(T, dt, spec.pace_variation, spec.variation_seed);
    const auto rp = rest_positions(sk);
    for (int j = 0; j < J; ++j) rest.push_back({rp(j, 0), rp(j, 1), rp(j, 2)});
    for (const auto& e : sk.end_sites) rest_site.push_back(rest[static_cast<std::size_t>(e.parent)] + e.offset);
    L.assign(static_cast<std::size_t>(T), std::vector<Mat3>(static_cast<std::size_t>(J), identity3()));
    rootp.assign(static_cast<std::size_t>(T), rest[static_cast<std::size_t>(rig.root)]);
    G.assign(static_cast<std::size_t>(J), identity3());
    P.assign(static_cast<std::size_t>(J), Vec3{});
    for (const auto& l : rig.legs) legs.push_back(make_leg(l));
  }

  /// The time (s) frame t shows: t * dt, or with pace variation a warped time whose rate is
  /// 1 + pace * (a slow random wave of two sinusoids, 0.15-0.9 Hz), at least 0.3, rescaled so
  /// that the clip lasts as long: a character that speeds up and slows down (gait, trajectory
  /// and every other time-driven part together, so stance feet stay planted).
  static std::vector<double> warped_time(int frames, double dt, double pace, std::uint64_t seed) {
    std::vector<double> out(static_cast<std::size_t>(frames));
    for (int t = 0; t < frames; ++t) out[static_cast<std::size_t>(t)] = t * dt;
    if (!(pace > 0) || frames < 2) return out;
    Rng vr(seed ^ 0x7061636576617279ULL);
    const double f1 = vr.uniform(0.15, 0.4), f2 = vr.uniform(0.4, 0.9);
    const double p1 = vr.uniform(0.0, 2 * pi), p2 = vr.uniform(0.0, 2 * pi);
    double acc = 0;
    for (int t = 1; t < frames; ++t) {
      const double x = (t - 0.5) * dt;
      const double rate = 1 + pace * (0.7 * std::sin(2 * pi * f1 * x + p1) + 0.3 * std::sin(2 * pi * f2 * x + p2));
      acc += dt * std::max(0.3, rate);
      out[static_cast<std::size_t>(t)] = acc;
    }
    const double k = (frames - 1) * dt / acc;
    for (double& v : out) v *= k;
    return out;
  }
  double time(int t) const { return tau[static_cast<std::size_t>(t)]; }

  /// spec.tremor: every joint but the root turned by a slow random rotation (each axis two
  /// sinusoids of 0.2-1.2 Hz, up to spec.tremor degrees): the small idiosyncratic wobble of
  /// real capture, which also lets planted feet slide a little, as captured feet do.
  void add_tremor() {
    if (!(spec.tremor > 0)) return;
    Rng vr(spec.variation_seed ^ 0x7472656d6f72ULL);
    for (int j = 0; j < J; ++j) {
      if (parent(j) < 0) continue;
      double amp[3], f[3][2], ph[3][2];
      for (int a = 0; a < 3; ++a) {
        amp[a] = deg_to_rad(spec.tremor) * vr.uniform(0.3, 1.0);
        for (int k = 0; k < 2; ++k) {
          f[a][k] = vr.uniform(0.2, 1.2);
          ph[a][k] = vr.uniform(0.0, 2 * pi);
        }
      }
      for (int t = 0; t < T; ++t) {
        double ang[3];
        for (int a = 0; a < 3; ++a)
          ang[a] = amp[a] * (0.6 * std::sin(2 * pi * f[a][0] * t * dt + ph[a][0]) + 0.4 * std::sin(2 * pi * f[a][1] * t * dt + ph[a][1]));
        loc(t, j) = loc(t, j) * rot_x(ang[0]) * rot_y(ang[1]) * rot_z(ang[2]);
      }
    }
  }

  const Vec3& R(int j) const { return rest[static_cast<std::size_t>(j)]; }
  Mat3& loc(int t, int j) { return L[static_cast<std::size_t>(t)][static_cast<std::size_t>(j)]; }
  int parent(int j) const { return sk.parents[static_cast<std::size_t>(j)]; }
  double U(double a, double b) { return rng.uniform(a, b); }

  LegIK make_leg(const Limb& l) const {
    LegIK g;
    const auto& js = l.joints;
    const std::size_t k = static_cast<std::size_t>(l.ik);
    g.a = js[k];
    g.b = js[k + 1];
    g.c = k + 2 < js.size() ? js[k + 2] : -1;
    g.parent = parent(g.a);
    const Vec3 tip = l.tip_site >= 0 ? rest_site[static_cast<std::size_t>(l.tip_site)] : R(js.back());
    const Vec3 ank = g.c >= 0 ? R(g.c) : tip;
    g.la = norm(R(g.b) - R(g.a));
    g.lb = norm(ank - R(g.b));
    g.d1r = normalized(R(g.b) - R(g.a));
    g.d2r = normalized(ank - R(g.b));
    g.pole = l.pole;
    g.n0 = normalized(cross(ank - R(g.a), l.pole));
    if (norm(g.n0) < 1e-9) g.n0 = normalized(cross(g.d1r, Vec3{1, 0, 0}));
    g.tip_from_ankle = tip - ank;
    g.tip_rel = tip - R(rig.root);
    return g;
  }

  /// Global rotations and positions of one frame.
  void fk(int t) {
    const auto& Lt = L[static_cast<std::size_t>(t)];
    for (int j = 0; j < J; ++j) {
      const int p = parent(j);
      const std::size_t u = static_cast<std::size_t>(j);
      if (p < 0) {
        G[u] = Lt[u];
        P[u] = rootp[static_cast<std::size_t>(t)];
      } else {
        G[u] = G[static_cast<std::size_t>(p)] * Lt[u];
        P[u] = P[static_cast<std::size_t>(p)] + G[static_cast<std::size_t>(p)] * sk.offsets[u];
      }
    }
  }

  /// Where a stance foot is, for a body at time tc of trajectory tr.
  Vec3 footprint(const LegIK& g, const Trajectory& tr, double tc, double spread = 1.0) const {
    const Vec3 rel{g.tip_rel[0] * spread, 0, g.tip_rel[2]};
    Vec3 p = tr.xz(tc) + rot_y(tr.yaw(tc)) * rel;
    p[1] = R(rig.root)[1] + g.tip_rel[1];
    return p;
  }

  struct Foot {
    Vec3 p;
    bool stance;
  };
  Foot gait_foot(const LegIK& g, const Gait& gait, std::size_t l, const Trajectory& tr, double tau, double spread) const {
    if (gait.freq <= 0) return {footprint(g, tr, tau, spread), true};
    const double ph = gait.phase[l];
    const double u = gait.freq * tau + ph;
    const double k = std::floor(u), fr = u - k;
    auto print = [&](double kk) { return footprint(g, tr, (kk + gait.duty / 2 - ph) / gait.freq, spread); };
    if (fr < gait.duty) return {print(k), true};
    const double s = (fr - gait.duty) / (1 - gait.duty);
    const Vec3 a = print(k), b = print(k + 1);
    Vec3 p = a + (b - a) * smoothstep(s);
    p[1] += gait.lift * std::sin(pi * s);
    return {p, false};
  }

  /// Two-bone IK of leg g towards tip target; the foot keeps heading rotation Rh.
  void solve_leg(int t, const LegIK& g, const Vec3& tip, const Mat3& Rh) {
    const Vec3 ankle_t = tip - Rh * g.tip_from_ankle;
    const Vec3 hip = P[static_cast<std::size_t>(g.a)];
    Vec3 v = ankle_t - hip;
    double d = norm(v);
    const Vec3 u = d > 1e-12 ? v * (1 / d) : Vec3{0, -1, 0};
    d = std::clamp(d, std::abs(g.la - g.lb) * 1.001 + 1e-9, (g.la + g.lb) * 0.9999);
    const double x = (g.la * g.la - g.lb * g.lb + d * d) / (2 * d);
    const double h = std::sqrt(std::max(0.0, g.la * g.la - x * x));
    const Vec3 pole = Rh * g.pole;
    Vec3 w = pole - u * dot(u, pole);
    if (norm(w) < 1e-9) w = Rh * Vec3{0, 0, 1} - u * dot(u, Rh * Vec3{0, 0, 1});
    w = normalized(w);
    const Vec3 knee = hip + u * x + w * h;
    const Vec3 ankle = hip + u * d;
    Vec3 n = normalized(cross(ankle - hip, pole));
    if (norm(n) < 1e-9) n = normalized(cross(knee - hip, w));
    const Mat3 G1 = align(g.d1r, g.n0, knee - hip, n);
    const Mat3 G2 = align(g.d2r, g.n0, ankle - knee, n);
    const Mat3& Gp = G[static_cast<std::size_t>(g.parent)];
    loc(t, g.a) = transpose(Gp) * G1;
    loc(t, g.b) = transpose(G1) * G2;
    if (g.c >= 0) loc(t, g.c) = transpose(G2) * Rh;
  }

  /// How far the root must come down for stance feet to be reachable.
  double needed_drop(const LegIK& g, const Vec3& tip, const Mat3& Rh) const {
    const Vec3 ankle_t = tip - Rh * g.tip_from_ankle;
    const Vec3 hip = P[static_cast<std::size_t>(g.a)];
    const double reach = (g.la + g.lb) * 0.995;
    const double dh = std::hypot(hip[0] - ankle_t[0], hip[2] - ankle_t[2]);
    if (dh >= reach) return hip[1] - ankle_t[1] - 0.3 * reach;
    const double ymax = ankle_t[1] + std::sqrt(reach * reach - dh * dh);
    return hip[1] - ymax;
  }

  void drop_root(int t, double dy) {
    rootp[static_cast<std::size_t>(t)][1] -= dy;
    for (auto& p : P) p[1] -= dy;
  }

  /// Floor pass, then Euler channels.
  Motion finish() {
    add_tremor();
    for (int t = 0; t < T; ++t) {
      fk(t);
      double lo = 0;
      for (int j = 0; j < J; ++j) lo = std::min(lo, P[static_cast<std::size_t>(j)][1]);
      for (const auto& e : sk.end_sites) {
        const Vec3 q = P[static_cast<std::size_t>(e.parent)] + G[static_cast<std::size_t>(e.parent)] * e.offset;
        lo = std::min(lo, q[1]);
      }
      if (lo < 0) rootp[static_cast<std::size_t>(t)][1] -= lo;
    }
    Motion m;
    m.frame_time = 1.0 / spec.fps;
    const index_t C = sk.channel_count();
    m.data = Tensor<double, dynamic_shape<2>>({static_cast<index_t>(T), C});
    const auto first = sk.channel_offsets();
    std::vector<Vec3> prev(static_cast<std::size_t>(J), Vec3{0, 0, 0});
    for (int t = 0; t < T; ++t)
      for (int j = 0; j < J; ++j) {
        const auto& chs = sk.channels[static_cast<std::size_t>(j)];
        const auto order = rotation_order(chs);
        Vec3 e = matrix_to_euler(order, L[static_cast<std::size_t>(t)][static_cast<std::size_t>(j)]);
        for (int a = 0; a < 3; ++a) {
          double& x = e[static_cast<std::size_t>(a)];
          const double pv = prev[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)];
          if (t > 0) x += 360.0 * std::round((pv - x) / 360.0);
        }
        prev[static_cast<std::size_t>(j)] = e;
        int r = 0;
        for (std::size_t c = 0; c < chs.size(); ++c) {
          double v;
          if (is_rotation(chs[c])) v = e[static_cast<std::size_t>(r++)];
          else v = rootp[static_cast<std::size_t>(t)][static_cast<std::size_t>(channel_axis(chs[c]))];
          m.data(t, first[static_cast<std::size_t>(j)] + static_cast<index_t>(c)) = v;
        }
      }
    return m;
  }
};

// ---------------------------------------------------------------------------------------------
// Legged locomotion (bipeds, quadrupeds, insects, spiders, crabs, birds on foot, robots)
// ---------------------------------------------------------------------------------------------
struct LegPlan {
  Trajectory tr;
  Gait gait;
  std::function<double(double)> height;  // root height above its rest height (negative: lower)
  std::function<double(double)> pitch, roll, sway;
  bool jump = false;
  double t_off = 0, t_land = 0;  // jump: take-off and landing times
  double tuck = 0;
  double spread = 1.0;
};

inline double speed_adjusted_freq(double v, double duty, double stride_ref, double f_nominal, double f_max) {
  double f = f_nominal;
  if (v > 0 && stride_ref > 0) f = std::max(f, v * duty / stride_ref);
  return std::min(f, f_max);
}

/// Phase offsets of the gait for a rig's legs (ordered front to back, left then right).
inline std::vector<double> gait_phases(const Rig& rig, MotionType m, Family f) {
  std::vector<double> ph;
  for (const auto& l : rig.legs) {
    const bool left = l.side == Side::left;
    const int p = l.pair;
    double v = 0;
    if (rig.legs.size() == 2) {
      v = left ? 0.0 : 0.5;
    } else if (rig.legs.size() == 4) {
      const bool front = p == 0;
      if (m == MotionType::walk || m == MotionType::turn || m == MotionType::idle) {
        // lateral sequence: LH 0, LF 0.25, RH 0.5, RF 0.75
        v = front ? (left ? 0.25 : 0.75) : (left ? 0.0 : 0.5);
      } else if (m == MotionType::run && f == Family::quadruped) {
        v = front ? (left ? 0.55 : 0.65) : (left ? 0.0 : 0.1);  // rotary gallop
      } else if (m == MotionType::run) {
        v = front ? 0.0 : 0.5;  // bound
        if (!left) v += 0.05;
      } else {
        v = (front == left) ? 0.0 : 0.5;  // trot: diagonal pairs
      }
    } else {
      // hexapod tripod (L1 R2 L3 | R1 L2 R3); spider / crab alternating tetrapod (L1 R2 L3 R4 | R1 L2 R3 L4)
      v = ((p % 2 == 0) == left) ? 0.0 : 0.5;
      if (rig.legs.size() == 8) v += 0.04 * p;  // slight metachronal ripple front to back
    }
    ph.push_back(v);
  }
  return ph;
}

inline void upper_body(Synth& s, int t, double tau, const LegPlan& plan, double cyc);

inline void legged_clip(Synth& s) {
  const Rig& rig = s.rig;
  const Family fam = s.ch.family;
  const MotionType m = s.spec.type;
  const double sp = s.spec.speed, st = s.spec.style;
  const double LL = rig.leg_length, BL = rig.body_length;
  const bool biped = fam == Family::biped || fam == Family::biped_fingers || fam == Family::bird;
  const bool arthropod = fam == Family::hexapod || fam == Family::spider || fam == Family::crab;
  LegPlan plan;
  double v = 0, omega = 0, alpha = 0, duty = 0.6, fnom = 1.0, fmax = 2.5;
  // speeds: bipeds and quadrupeds in leg lengths per second, small animals in body lengths
  const double unit = arthropod ? BL : LL;
  switch (m) {
    case MotionType::walk:
      v = (biped ? 1.1 : arthropod ? 1.0 : 0.9) * unit * sp;
      duty = biped ? 0.62 : arthropod ? 0.6 : 0.72;
      fnom = (biped ? 0.9 : arthropod ? 1.3 : 0.9) * std::sqrt(sp);
      break;
    case MotionType::trot:
      v = 2.0 * unit * sp;
      duty = 0.5;
      fnom = 1.5 * std::sqrt(sp);
      break;
    case MotionType::run:
      v = (biped ? 2.6 : 3.5) * unit * sp;
      duty = biped ? 0.36 : 0.32;
      fnom = (biped ? 1.35 : 1.9) * std::sqrt(sp);
      fmax = 3.0;
      break;
    case MotionType::scuttle:
      v = 2.8 * unit * sp;
      duty = 0.5;
      fnom = 2.2 * std::sqrt(sp);
      fmax = 3.0;
      break;
    case MotionType::turn:
      v = (biped ? 0.4 : 0.3) * unit * s.U(0.0, 1.0) * sp;
      duty = biped ? 0.65 : 0.7;
      fnom = (biped ? 0.9 : 1.1) * std::sqrt(sp);
      break;
    default: break;
  }
  if (fam == Family::crab) alpha = (s.spec.turn >= 0 ? 1 : -1) * pi / 2;  // sideways, to the left for turn >= 0
  // yaw rate
  if (m == MotionType::turn) {
    const double sign = s.spec.turn >= 0 ? 1 : -1;
    omega = sign * deg_to_rad(50 + 80 * std::min(1.0, std::abs(s.spec.turn))) * std::sqrt(sp);
  } else if (m != MotionType::jump && m != MotionType::idle && m != MotionType::wave) {
    omega = fam == Family::crab ? 0.0 : s.spec.turn * 0.6 * std::sqrt(sp);
  }
  const double crouch = LL * (biped ? 0.035 : 0.03) * (0.6 + 0.8 * st) + (fam == Family::robot_legged ? 0.12 * LL : 0.0) +
                        (arthropod ? 0.15 * LL : 0.0);
  // a stance may sweep a foot no further than its leg can reach (at the standing height)
  double stride_ref = rig.stride_ref;
  for (const auto& g : s.legs) {
    const Vec3 hip = s.R(g.a), ank = s.R(g.c >= 0 ? g.c : g.a) ;
    Vec3 ankle = g.c >= 0 ? ank : s.R(rig.root) + g.tip_rel;
    const double dy = hip[1] - crouch - ankle[1];
    const double dh = std::hypot(hip[0] - ankle[0], hip[2] - ankle[2]);
    const double reach = 0.97 * (g.la + g.lb);
    if (reach > dy) stride_ref = std::min(stride_ref, 1.8 * std::max(0.0, std::sqrt(reach * reach - dy * dy) - dh) + 0.3 * stride_ref);
  }
  Gait& gait = plan.gait;
  gait.duty = duty;
  gait.phase = gait_phases(rig, m, fam);
  if (m == MotionType::idle && (arthropod || fam == Family::robot_legged)) {
    // Many legs on a wide stance: swaying the body barely moves anything in normalized
    // units (curation would drop the clip as near-static), so these shift their feet in
    // place instead, slowly, a leg group at a time.
    gait.freq = s.U(0.35, 0.6);
  } else if (m == MotionType::idle || m == MotionType::wave || m == MotionType::jump) {
    gait.freq = 0;
  } else {
    double foot_radius = 0;
    for (const auto& g : s.legs) foot_radius = std::max(foot_radius, std::hypot(g.tip_rel[0], g.tip_rel[2]));
    const double sweep_v = std::abs(v) + std::abs(omega) * foot_radius;
    gait.freq = speed_adjusted_freq(sweep_v, duty, stride_ref, fnom, fmax);
    const double vmax = stride_ref * gait.freq / duty;
    if (sweep_v > vmax) {  // too fast for this body: slow the body down
      v *= vmax / sweep_v;
      omega *= vmax / sweep_v;
    }
  }
  gait.lift = LL * (biped ? 0.08 : arthropod ? 0.25 : 0.12) * (0.6 + 0.8 * st) * (m == MotionType::run ? 1.5 : 1.0);
  if (arthropod || fam == Family::robot_legged) {
    if (m == MotionType::idle) gait.lift = std::max(gait.lift, 0.3 * LL);  // a visible shift of the feet
    gait.lift = std::min(gait.lift, 0.6 * LL);
  }
  const bool travels = m == MotionType::walk || m == MotionType::trot || m == MotionType::run || m == MotionType::scuttle;
  plan.tr = s.spec.heading_wander > 0 && travels && gait.freq > 0
                ? wandering_trajectory(v, omega, alpha, s.spec.heading_wander, s.spec.variation_seed)
                : arc_trajectory(v, omega, alpha);
  const double f = gait.freq;
  const double bob = (m == MotionType::run ? 0.035 : 0.012) * LL * (0.5 + st) * (f > 0 ? 1 : 0);
  const double bob_mult = biped ? 2.0 : (gait.phase.size() == 4 && m == MotionType::trot ? 2.0 : 1.0);
  const double bob_phase = m == MotionType::run && biped ? 0.425 : 0.31;
  plan.height = [=](double tau) {
    return -crouch + bob * std::cos(2 * pi * bob_mult * (f * tau - bob_phase));
  };
  plan.pitch = [=](double) { return (m == MotionType::run ? deg_to_rad(4 + 6 * st) : deg_to_rad(1.5 * st)) * (biped ? 1 : 0.3); };
  plan.roll = [=](double tau) { return f > 0 ? deg_to_rad(2 * st) * std::sin(2 * pi * f * tau) : 0.0; };
  const double sway_f = s.U(0.15, 0.3), sway_a = (m == MotionType::idle || m == MotionType::wave ? 0.02 : 0.0) * LL * (0.5 + st);
  plan.sway = [=](double tau) { return sway_a * std::sin(2 * pi * sway_f * tau); };
  if (m == MotionType::idle || m == MotionType::wave) {
    const double bf = s.U(0.2, 0.35);
    plan.height = [=](double tau) { return -crouch + 0.004 * LL * std::sin(2 * pi * bf * tau); };
  }
  // jump: crouch, push, ballistic flight, landing, recovery
  if (m == MotionType::jump) {
    plan.jump = true;
    const double t0 = s.U(0.2, 0.5), tc = 0.3 + 0.1 * st, tp = 0.15;
    const double c = LL * (biped ? 0.18 : arthropod ? 0.25 : 0.2) * (0.6 + 0.6 * st);
    const double hgt = (arthropod ? 0.3 * BL : LL * (biped ? 0.25 : 0.35)) * (0.5 + 0.7 * st) * std::sqrt(sp);
    const double tf = std::max(0.3, 2 * std::sqrt(2 * hgt / 9.81));
    const double g_eff = 8 * hgt / (tf * tf);
    const double t1 = t0 + tc + tp, t2 = t1 + tf;
    plan.t_off = t1;
    plan.t_land = t2;
    const double D = (sp < 0.75 ? 0.1 : 0.6 * sp) * (biped ? LL : unit) * (0.6 + 0.6 * st);
    const double yaw_total = s.spec.turn * pi / 2;
    plan.tr.xz = [=](double tau) -> Vec3 {
      const double w = std::clamp((tau - t1) / tf, 0.0, 1.0);
      return {0, 0, D * w};
    };
    plan.tr.yaw = [=](double tau) { return yaw_total * smoothstep((tau - t1) / tf); };
    const double ext = 0.02 * LL;
    plan.height = [=](double tau) {
      if (tau < t0) return -crouch;
      if (tau < t0 + tc) return -crouch - c * smoothstep((tau - t0) / tc);
      if (tau < t1) {
        const double q = (tau - t0 - tc) / tp;
        return -crouch - c + (c + crouch + ext) * q * q;
      }
      if (tau < t2) {
        const double q = tau - t1;
        return ext + 0.5 * g_eff * tf * q - 0.5 * g_eff * q * q;
      }
      const double q = tau - t2;
      if (q < 0.15) return ext - (ext + crouch + 0.7 * c) * std::sin(pi / 2 * q / 0.15);
      return -crouch - 0.7 * c * (1 - smoothstep((q - 0.15) / 0.45));
    };
    plan.pitch = [=](double tau) {
      const double k = (tau > t0 && tau < t1) ? smoothstep((tau - t0) / (t1 - t0)) : 0.0;
      return (biped ? deg_to_rad(15) : deg_to_rad(5)) * k * (1 - smoothstep((tau - t1) / tf));
    };
    plan.tuck = std::min(0.6 * hgt, 0.35 * LL);
  }
  const double spread = biped ? 0.85 : 1.0;
  plan.spread = spread;

  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    const Vec3 base = plan.tr.xz(tau);
    const double psi = plan.tr.yaw(tau);
    const Mat3 Rh = rot_y(psi);
    Vec3 rp = base + Rh * Vec3{plan.sway(tau), 0, 0};
    rp[1] = s.R(rig.root)[1] + plan.height(tau);
    s.rootp[static_cast<std::size_t>(t)] = rp;
    double yaw_wiggle = 0;
    if (biped && f > 0) yaw_wiggle = deg_to_rad(4 + 4 * st) * std::sin(2 * pi * f * tau) * (m == MotionType::run ? 1.3 : 1.0);
    s.loc(t, rig.root) = rot_y(psi + yaw_wiggle) * rot_x(plan.pitch(tau)) * rot_z(plan.roll(tau));
    const double cyc = f * tau;
    upper_body(s, t, tau, plan, cyc);
    s.fk(t);
    // feet
    std::vector<Synth::Foot> feet;
    for (std::size_t l = 0; l < s.legs.size(); ++l) {
      const LegIK& g = s.legs[l];
      Synth::Foot ft;
      if (plan.jump) {
        const Vec3 a = s.footprint(g, plan.tr, 0.0, spread), b = s.footprint(g, plan.tr, 1e9, spread);
        if (tau <= plan.t_off) ft = {a, true};
        else if (tau >= plan.t_land) ft = {b, true};
        else {
          const double q = (tau - plan.t_off) / (plan.t_land - plan.t_off);
          Vec3 p = a + (b - a) * smoothstep(q);
          p[1] += plan.tuck * std::sin(pi * q);
          ft = {p, false};
        }
      } else {
        ft = s.gait_foot(g, gait, l, plan.tr, tau, spread);
      }
      feet.push_back(ft);
    }
    double drop = 0;
    for (std::size_t l = 0; l < s.legs.size(); ++l)
      if (feet[l].stance) drop = std::max(drop, s.needed_drop(s.legs[l], feet[l].p, Rh));
    drop = std::min(drop, 0.4 * LL);
    if (drop > 0) s.drop_root(t, drop);
    for (std::size_t l = 0; l < s.legs.size(); ++l) s.solve_leg(t, s.legs[l], feet[l].p, Rh);
  }
}

/// Arm of a biped: swing / raise angles about the chest's forward and lateral axes.
inline void pose_arm(Synth& s, int t, const Limb& arm, double swing, double abduct, double elbow, double wave_fore) {
  const int up = arm.joints[static_cast<std::size_t>(arm.ik)];
  const int fo = arm.joints[static_cast<std::size_t>(arm.ik) + 1];
  const double sx = arm.side == Side::left ? 1 : -1;
  const Vec3 rest_dir = normalized(s.R(fo) - s.R(up));
  const Mat3 A = align(rest_dir, Vec3{0, 0, 1}, Vec3{0, -1, 0}, Vec3{0, 0, 1});  // rest -> hanging
  const Mat3 up_g = rot_z(sx * abduct) * rot_x(-swing);                            // in the chest frame
  // global rotation of the arm's parent chain down to the upper arm's parent, this frame
  s.fk(t);
  const Mat3& Gp = s.G[static_cast<std::size_t>(s.parent(up))];
  // the chest frame: the parent's rotation relative to its rest (rest rotations are identity)
  const Mat3 Gup = Gp * up_g * A;
  s.loc(t, up) = transpose(Gp) * Gup;
  Mat3 fore = rot_x(-elbow);
  if (wave_fore != 0) fore = rot_z(sx * wave_fore);
  s.loc(t, fo) = transpose(A) * fore * A;
}

inline void upper_body(Synth& s, int t, double tau, const LegPlan& plan, double cyc) {
  const Rig& rig = s.rig;
  const Family fam = s.ch.family;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed;
  const double w = 2 * pi * cyc;
  const bool moving = plan.gait.freq > 0;
  auto spread_chain = [&](const std::vector<int>& ch, const Mat3& total_each) {
    for (int j : ch) s.loc(t, j) = total_each;
  };
  if (fam == Family::biped || fam == Family::biped_fingers) {
    const double ns = std::max<std::size_t>(1, rig.spine.size());
    const double lean = (m == MotionType::run ? deg_to_rad(6 + 6 * st) : deg_to_rad(2 * st)) -
                        (m == MotionType::idle ? deg_to_rad(1.5) * std::sin(2 * pi * 0.3 * tau) : 0.0);
    const double twist = moving ? -deg_to_rad(5 + 6 * st) * std::sin(w) : 0.0;
    double jump_bend = 0;
    if (plan.jump) {
      const double k = plan.height(tau) < -0.05 * rig.leg_length ? std::min(1.0, -plan.height(tau) / (0.2 * rig.leg_length)) : 0.0;
      jump_bend = deg_to_rad(20) * k;
    }
    spread_chain(rig.spine, rot_y(twist / ns) * rot_x((lean + jump_bend) / ns));
    const double look = (m == MotionType::idle ? deg_to_rad(25 * st + 10) * std::sin(2 * pi * 0.13 * tau) : 0.0);
    const double neck_pitch = -(lean + jump_bend + plan.pitch(tau)) * 0.7;
    const double nn = std::max<std::size_t>(1, rig.neck.size() + 1);
    spread_chain(rig.neck, rot_y(look / nn - twist / nn) * rot_x(neck_pitch / nn));
    if (rig.head >= 0) s.loc(t, rig.head) = rot_y(look / nn - twist / nn) * rot_x(neck_pitch / nn);
    // arms
    const bool run = m == MotionType::run;
    for (const auto& arm : rig.arms) {
      const double sx = arm.side == Side::left ? 1 : -1;
      double swing = 0, abduct = deg_to_rad(8 + 4 * st), elbow = deg_to_rad(12 + 10 * st), wf = 0;
      if (moving) {
        const double ph = arm.side == Side::left ? 0.0 : 0.5;
        swing = -(run ? deg_to_rad(30 + 25 * st) : deg_to_rad(12 + 20 * st)) * std::cos(2 * pi * (cyc + ph)) * std::sqrt(sp);
        elbow = run ? deg_to_rad(75 + 15 * st) : deg_to_rad(15 + 15 * st) + 0.5 * std::max(0.0, swing);
      }
      if (m == MotionType::idle) swing = deg_to_rad(2) * std::sin(2 * pi * 0.3 * tau + sx);
      if (plan.jump) {
        const double h = plan.height(tau);
        const double k = std::clamp(-h / (0.15 * rig.leg_length), 0.0, 1.0);
        const bool air = tau > plan.t_off && tau < plan.t_land;
        swing = air ? deg_to_rad(60 + 60 * st) * std::sin(pi * (tau - plan.t_off) / (plan.t_land - plan.t_off)) : -deg_to_rad(35) * k;
        elbow = deg_to_rad(20 + 20 * k);
      }
      if (m == MotionType::wave && (arm.side == Side::right) == (s.spec.turn <= 0)) {
        const double fw = 1.2 + 0.8 * sp;
        abduct = deg_to_rad(95 + 20 * st);
        swing = deg_to_rad(10);
        wf = deg_to_rad(35 + 15 * st) + deg_to_rad(15 + 15 * st) * std::sin(2 * pi * fw * tau);
        elbow = 0;
      }
      pose_arm(s, t, arm, swing, abduct, elbow, wf);
      const int hand = arm.joints.back();
      s.loc(t, hand) = rot_x(-deg_to_rad(run ? 10 : 5) * (0.5 + st));
    }
    // fingers curl (about the axis across the palm)
    for (const auto& fl : rig.fingers) {
      const bool waving = m == MotionType::wave && (fl.side == Side::right) == (s.spec.turn <= 0);
      const double curl = waving ? deg_to_rad(5) : m == MotionType::run ? deg_to_rad(55 + 20 * st)
                                                                        : deg_to_rad(18 + 10 * st) + deg_to_rad(4) * std::sin(2 * pi * 0.25 * tau);
      for (std::size_t k = 0; k < fl.joints.size(); ++k) {
        const int j = fl.joints[k];
        const int c = k + 1 < fl.joints.size() ? fl.joints[k + 1] : -1;
        const Vec3 d = c >= 0 ? normalized(s.R(c) - s.R(j)) : normalized(s.R(j) - s.R(s.parent(j)));
        Vec3 axis = cross(d, Vec3{0, -1, 0});  // bends towards the palm (palms face down at rest)
        if (norm(axis) < 1e-6) axis = {0, 0, 1};
        s.loc(t, j) = axis_angle(axis, (fl.pair == 0 ? 0.5 : 1.0) * curl);
      }
    }
    return;
  }
  if (fam == Family::quadruped || fam == Family::robot_legged) {
    const double ns = std::max<std::size_t>(1, rig.spine.size());
    double flex = 0;
    if (m == MotionType::run) flex = deg_to_rad(6 + 8 * st) * std::sin(w);
    const double bend = -plan.tr.yaw(tau + 0.1) + plan.tr.yaw(tau);  // lean into a turn
    spread_chain(rig.spine, rot_y(-bend * 2 / ns) * rot_x(flex / ns));
    const double nn = std::max<std::size_t>(1, rig.neck.size());
    double nod = moving ? deg_to_rad(3 + 4 * st) * std::sin(2 * w) : 0.0;
    double look = 0;
    if (m == MotionType::idle) {
      nod = deg_to_rad(10 * st) * (0.5 - 0.5 * std::cos(2 * pi * 0.1 * tau));
      look = deg_to_rad(10 + 20 * st) * std::sin(2 * pi * 0.12 * tau);
    }
    spread_chain(rig.neck, rot_y(look / nn) * rot_x(nod / nn));
    if (rig.head >= 0 && rig.head != rig.root) s.loc(t, rig.head) = rot_x(-nod * 0.5);
    if (rig.jaw >= 0) s.loc(t, rig.jaw) = rot_x(deg_to_rad(8 * st) * (0.5 + 0.5 * std::sin(2 * pi * 1.5 * tau)));
    const double nt = std::max<std::size_t>(1, rig.tail.size());
    const double wag_f = m == MotionType::idle ? 1.2 + st : std::max(1.0, 2 * plan.gait.freq);
    const double wag = deg_to_rad(6 + 14 * st) * (m == MotionType::idle ? 1.5 : 1.0);
    const double lift = deg_to_rad(-5 + 20 * st) / nt;  // positive raises a backward chain
    for (std::size_t k = 0; k < rig.tail.size(); ++k)
      s.loc(t, rig.tail[k]) = rot_y(wag / std::sqrt(nt) * std::sin(2 * pi * wag_f * tau - 0.7 * static_cast<double>(k))) *
                              rot_x(lift);
    for (const auto& e : rig.extras)
      for (int j : e.joints) s.loc(t, j) = rot_x(deg_to_rad(5) * std::sin(2 * pi * 0.7 * tau + (e.side == Side::left ? 0 : 2)));
    for (const auto& a : rig.arms)
      for (std::size_t k = 0; k < a.joints.size(); ++k)
        s.loc(t, a.joints[k]) = rot_x(deg_to_rad(k == 0 ? -20.0 : 15.0) + deg_to_rad(5) * std::sin(2 * pi * 0.4 * tau));
    return;
  }
  if (fam == Family::hexapod || fam == Family::spider || fam == Family::crab) {
    for (const auto& a : rig.antennae) {
      const double sx = a.side == Side::left ? 1 : -1;
      const double na = static_cast<double>(a.joints.size());
      for (std::size_t k = 0; k < a.joints.size(); ++k)
        s.loc(t, a.joints[k]) = rot_y(sx * deg_to_rad(10 + 10 * st) / na * std::sin(2 * pi * 0.8 * tau + sx + 0.5 * static_cast<double>(k))) *
                                rot_x(deg_to_rad(8) / na * std::sin(2 * pi * 0.5 * tau + static_cast<double>(k)));
    }
    for (std::size_t k = 0; k < rig.tail.size(); ++k)
      s.loc(t, rig.tail[k]) = rot_x(deg_to_rad(3 + 3 * st) * std::sin(2 * pi * (moving ? cyc : 0.3 * tau)) / (1.0 + static_cast<double>(k)));
    for (std::size_t c = 0; c < rig.claws.size(); ++c) {
      const Limb& cl = rig.claws[c];
      const double sx = cl.side == Side::left ? 1 : -1;
      const bool waving = m == MotionType::wave && (cl.side == Side::right) == (s.spec.turn <= 0);
      const double pinch = deg_to_rad(10 + 15 * st) * (0.5 + 0.5 * std::sin(2 * pi * (0.6 + 0.5 * st) * tau + sx));
      if (waving) {
        const double fw = 1.0 + 0.6 * sp;
        s.loc(t, cl.joints[0]) = rot_x(-deg_to_rad(50 + 25 * st)) * rot_y(sx * deg_to_rad(15));
        s.loc(t, cl.joints[1]) = rot_x(-deg_to_rad(20 + 20 * st) * (0.6 + 0.4 * std::sin(2 * pi * fw * tau)));
        s.loc(t, cl.joints[2]) = rot_y(sx * deg_to_rad(25) * std::sin(2 * pi * fw * tau));
      } else {
        s.loc(t, cl.joints[0]) = rot_x(-deg_to_rad(5 * st) * std::sin(2 * pi * 0.4 * tau));
        s.loc(t, cl.joints[2]) = rot_y(-sx * deg_to_rad(10));
      }
      s.loc(t, cl.joints[4]) = rot_x(pinch);
    }
    return;
  }
  if (fam == Family::bird) {
    // folded wings, head bob, tail bob
    for (const auto& wg : rig.wings) {
      const double sx = wg.side == Side::left ? 1 : -1;
      s.loc(t, wg.joints[0]) = rot_y(sx * deg_to_rad(80)) * rot_z(-sx * deg_to_rad(10));
      s.loc(t, wg.joints[1]) = rot_y(-sx * deg_to_rad(155));
      s.loc(t, wg.joints[2]) = rot_y(sx * deg_to_rad(150));
      if (m == MotionType::jump && tau > plan.t_off - 0.1 && tau < plan.t_land + 0.1) {
        const double q = std::sin(pi * std::clamp((tau - plan.t_off + 0.1) / (plan.t_land - plan.t_off + 0.2), 0.0, 1.0));
        s.loc(t, wg.joints[0]) = rot_y(sx * deg_to_rad(80 * (1 - q))) * rot_z(sx * deg_to_rad(40 * q * std::sin(2 * pi * 3 * tau)));
        s.loc(t, wg.joints[1]) = rot_y(-sx * deg_to_rad(155 * (1 - q)));
        s.loc(t, wg.joints[2]) = rot_y(sx * deg_to_rad(150 * (1 - q)));
      }
    }
    const double nn = std::max<std::size_t>(1, rig.neck.size());
    double bob = moving ? deg_to_rad(6 + 8 * st) * std::sin(2 * w) : 0.0;
    double peck = 0, look = 0;
    if (m == MotionType::idle) {
      const double q = std::fmod(tau * (0.4 + 0.3 * st), 1.0);
      peck = q > 0.7 ? deg_to_rad(25 + 20 * st) * std::sin(pi * (q - 0.7) / 0.3) : 0.0;
      look = deg_to_rad(30) * std::sin(2 * pi * 0.15 * tau);
    }
    for (std::size_t k = 0; k < rig.neck.size(); ++k)
      s.loc(t, rig.neck[k]) = rot_y(look / nn) * rot_x((bob + (k == 0 ? peck * 2 : -peck * 0.3)) / nn);
    if (rig.head >= 0) s.loc(t, rig.head) = rot_x(-bob * 0.5 / nn);
    for (std::size_t k = 0; k < rig.tail.size(); ++k) s.loc(t, rig.tail[k]) = rot_x(deg_to_rad(4) * std::sin(w + 1));
    return;
  }
}

// ---------------------------------------------------------------------------------------------
// Birds in the air
// ---------------------------------------------------------------------------------------------
inline void flight_clip(Synth& s) {
  const Rig& rig = s.rig;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed, BL = rig.body_length;
  const bool glide = m == MotionType::glide;
  const double v = (glide ? 4.0 : 3.0) * BL * sp / std::sqrt(BL / 0.4 + 0.5) * 1.5;
  double omega = s.spec.turn * (glide ? 0.8 : 0.5);
  if (glide && std::abs(omega) < 0.05) omega = 0;
  const Trajectory tr = arc_trajectory(v, omega, 0);
  const double alt = rig.height * s.U(1.5, 4.0);
  const double ff = std::clamp(2.8 / std::sqrt(BL / 0.3), 1.5, 3.2) * (0.85 + 0.15 * sp);
  const double amp = deg_to_rad(35 + 25 * st);
  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    const double ph = 2 * pi * ff * tau;
    Vec3 rp = tr.xz(tau);
    rp[1] = s.R(rig.root)[1] + alt + (glide ? 0.05 * BL * std::sin(2 * pi * 0.3 * tau) : 0.06 * BL * std::sin(ph + 1.2));
    s.rootp[static_cast<std::size_t>(t)] = rp;
    const double bank = -std::atan(v * omega / 9.81) * (glide ? 1.0 : 0.6);
    s.loc(t, rig.root) = rot_y(tr.yaw(tau)) * rot_z(-bank) * rot_x(deg_to_rad(glide ? -3 : -8));
    // wings
    for (const auto& wg : rig.wings) {
      const double sx = wg.side == Side::left ? 1 : -1;
      const std::size_t n = wg.joints.size();
      if (glide) {
        const double d = deg_to_rad(6 + 6 * st) + deg_to_rad(3) * std::sin(2 * pi * 0.5 * tau + sx);
        s.loc(t, wg.joints[0]) = rot_z(sx * d) * rot_y(sx * deg_to_rad(5));
        for (std::size_t k = 1; k < n; ++k) s.loc(t, wg.joints[k]) = rot_z(sx * deg_to_rad(2)) * rot_y(sx * deg_to_rad(4));
      } else {
        const double a0 = amp * std::sin(ph) + deg_to_rad(10);
        const double fold = std::max(0.0, std::cos(ph));  // upstroke folds the wing
        s.loc(t, wg.joints[0]) = rot_z(sx * a0) * rot_y(sx * deg_to_rad(10) * std::cos(ph));
        for (std::size_t k = 1; k < n; ++k)
          s.loc(t, wg.joints[k]) = rot_z(sx * 0.35 * amp * std::sin(ph - 0.6 * static_cast<double>(k))) *
                                   rot_y(sx * deg_to_rad(k == 1 ? -25.0 : 25.0) * fold);
      }
    }
    // neck forward, tail spread
    const double nn = std::max<std::size_t>(1, rig.neck.size());
    for (int j : rig.neck) s.loc(t, j) = rot_x(deg_to_rad(45) / nn);
    if (rig.head >= 0) s.loc(t, rig.head) = rot_x(-deg_to_rad(30));
    for (int j : rig.tail) s.loc(t, j) = rot_x(deg_to_rad(3) * std::sin(ph));
    s.fk(t);
    for (auto& g : s.legs) {
      const Mat3& Gr = s.G[static_cast<std::size_t>(rig.root)];
      const Vec3 tip = s.P[static_cast<std::size_t>(g.a)] + Gr * Vec3{0, -0.35 * rig.leg_length, -0.6 * rig.leg_length};
      s.solve_leg(t, g, tip, Gr);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Snakes: the body follows its own path (lateral undulation without sideways slip)
// ---------------------------------------------------------------------------------------------
inline void snake_clip(Synth& s) {
  const Rig& rig = s.rig;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed, SL = rig.body_length;
  const double lambda = SL * s.U(0.35, 0.6);
  const double A = lambda * (0.1 + 0.12 * st);
  double v = m == MotionType::idle ? 0.0 : 0.35 * SL * sp;
  double kappa = m == MotionType::turn ? (s.spec.turn >= 0 ? 1 : -1) * (1.0 + 1.5 * std::abs(s.spec.turn)) / SL
                                       : s.spec.turn * 0.6 / SL;
  if (m == MotionType::idle) kappa = 0;
  // centreline: an arc of curvature kappa from the origin facing +Z, plus a sine across it
  auto centre = [kappa](double u) -> std::pair<Vec3, Vec3> {  // point, unit normal (left)
    if (std::abs(kappa) < 1e-9) return {Vec3{0, 0, u}, Vec3{1, 0, 0}};
    const double th = kappa * u;
    const Vec3 p{(1 - std::cos(th)) / kappa, 0, std::sin(th) / kappa};
    return {p, Vec3{std::cos(th), 0, -std::sin(th)}};
  };
  auto path = [&](double u) {
    const auto [c, n] = centre(u);
    return c + n * (A * std::sin(2 * pi * u / lambda));
  };
  const double total = SL * 1.2;
  const std::vector<int>& body = rig.body;
  const Limb& chain = rig.extras.front();
  std::vector<double> seg;
  for (std::size_t k = 1; k < body.size(); ++k) seg.push_back(norm(s.R(body[k]) - s.R(body[k - 1])));
  const Vec3 tip_r = s.rest_site[static_cast<std::size_t>(chain.tip_site)];
  seg.push_back(norm(tip_r - s.R(body.back())));
  const double head_lift = m == MotionType::idle ? 0.0 : 0.0;
  (void)head_lift;
  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    const double u0 = v * tau;
    // sample the path behind the root densely and walk chord lengths
    const int nsamp = 24 * static_cast<int>(body.size()) + 50;
    std::vector<Vec3> samples;
    for (int i = 0; i <= nsamp; ++i) samples.push_back(path(u0 - total * i / nsamp));
    std::vector<Vec3> pts{samples[0]};
    std::size_t at = 0;
    for (double len : seg) {
      const Vec3 from = pts.back();
      Vec3 found = samples.back();
      for (std::size_t i = at + 1; i < samples.size(); ++i)
        if (norm(samples[i] - from) >= len) {
          const Vec3 a = samples[i - 1], b = samples[i];
          // solve |a + (b - a) x - from| = len for x in [0, 1]
          double lo = 0, hi = 1;
          for (int it = 0; it < 40; ++it) {
            const double mid = 0.5 * (lo + hi);
            if (norm(a + (b - a) * mid - from) < len) lo = mid;
            else hi = mid;
          }
          found = a + (b - a) * (0.5 * (lo + hi));
          at = i - 1;
          break;
        }
      pts.push_back(found);
    }
    s.rootp[static_cast<std::size_t>(t)] = pts[0];
    // each body joint points at the next point (rest direction -Z)
    Mat3 Gp = identity3();
    for (std::size_t k = 0; k < body.size(); ++k) {
      const Vec3 d = normalized(pts[k + 1] - pts[k]);
      const Vec3 rd = normalized((k + 1 < body.size() ? s.R(body[k + 1]) : tip_r) - s.R(body[k]));
      const Mat3 Gk = align(rd, Vec3{0, 1, 0}, d, Vec3{0, 1, 0});
      s.loc(t, body[k]) = transpose(Gp) * Gk;
      Gp = Gk;
    }
    // head looks along the path ahead, raised a little; idle sways
    if (rig.head >= 0) {
      const Vec3 ahead = normalized(path(u0 + 0.05 * SL) - pts[0]);
      const Mat3 Gr = s.loc(t, body[0]);
      const Vec3 hd = normalized(s.R(rig.head) - s.R(rig.root));
      Mat3 Gh = align(hd, Vec3{0, 1, 0}, v > 0 ? ahead : Gr * hd, Vec3{0, 1, 0});
      const double raise = deg_to_rad(8 + 12 * st) + (m == MotionType::idle ? deg_to_rad(10) * std::sin(2 * pi * 0.3 * tau) : 0.0);
      const double sway = m == MotionType::idle ? deg_to_rad(20 + 15 * st) * std::sin(2 * pi * 0.2 * tau) : 0.0;
      Gh = rot_y(sway) * Gh;
      s.loc(t, rig.head) = transpose(Gr) * Gh * rot_x(-raise);
    }
    if (rig.jaw >= 0) s.loc(t, rig.jaw) = rot_x(deg_to_rad(6) * (0.5 + 0.5 * std::sin(2 * pi * 0.7 * tau)));
  }
  // idle: breathe / shift the S-curve a little so the clip is not static
  if (m == MotionType::idle)
    for (int t = 0; t < s.T; ++t) {
      const double tau = s.time(t);
      for (std::size_t k = 1; k < body.size(); ++k)
        s.loc(t, body[k]) = s.loc(t, body[k]) * rot_y(deg_to_rad(1.5 + 2 * st) * std::sin(2 * pi * 0.25 * tau - 0.3 * static_cast<double>(k)));
    }
}

// ---------------------------------------------------------------------------------------------
// Fish: a travelling curvature wave along the body, fins beating
// ---------------------------------------------------------------------------------------------
inline void fish_clip(Synth& s) {
  const Rig& rig = s.rig;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed, FL = rig.body_length;
  const bool idle = m == MotionType::idle;
  const double v = idle ? 0.05 * FL : 1.2 * FL * sp;
  double omega = m == MotionType::turn ? (s.spec.turn >= 0 ? 1 : -1) * deg_to_rad(60 + 60 * std::abs(s.spec.turn)) * std::sqrt(sp)
                                       : s.spec.turn * 0.5;
  if (idle) omega = 0;
  const Trajectory tr = arc_trajectory(v, omega, 0);
  const double f = idle ? 0.6 : std::clamp(1.4 * std::sqrt(sp) / std::sqrt(FL / 0.5), 0.8, 3.0);
  const double A = deg_to_rad(idle ? 6 + 4 * st : 12 + 14 * st);
  const double depth = rig.height + FL * s.U(0.2, 0.8);
  const std::size_t nb = rig.body.size();
  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    const double ph = 2 * pi * f * tau;
    Vec3 rp = tr.xz(tau);
    rp[1] = s.R(rig.root)[1] + depth + 0.02 * FL * std::sin(2 * pi * 0.3 * tau);
    s.rootp[static_cast<std::size_t>(t)] = rp;
    const double head_yaw = 0.25 * A * std::sin(ph + 0.8);
    s.loc(t, rig.root) = rot_y(tr.yaw(tau) + head_yaw) * rot_x(deg_to_rad(2) * std::sin(2 * pi * 0.3 * tau));
    const double bias = -omega * 0.35 / static_cast<double>(nb);
    for (std::size_t k = 1; k < nb; ++k) {
      const double x = static_cast<double>(k) / static_cast<double>(nb - 1);
      const double amp = A * (0.3 + 0.9 * x) / std::sqrt(static_cast<double>(nb)) * 2.0;
      s.loc(t, rig.body[k]) = rot_y(amp * std::sin(ph - 2 * pi * 0.9 * x) + bias);
    }
    for (int j : rig.tail) s.loc(t, j) = rot_y(0.5 * A * std::sin(ph - 2 * pi * 1.0));
    for (const auto& fn : rig.fins) {
      const double sx = fn.side == Side::left ? 1 : fn.side == Side::right ? -1 : 0;
      for (std::size_t k = 0; k < fn.joints.size(); ++k) {
        if (sx != 0)
          s.loc(t, fn.joints[k]) = rot_z(sx * deg_to_rad(idle ? 15 + 10 * st : 8 + 6 * st) * std::sin(2 * pi * (idle ? 1.0 : f) * tau + 0.5 * static_cast<double>(k))) *
                                   rot_y(sx * deg_to_rad(10) * std::sin(ph));
        else
          s.loc(t, fn.joints[k]) = rot_z(deg_to_rad(5) * std::sin(ph + 1.0));
      }
    }
    if (rig.jaw >= 0) s.loc(t, rig.jaw) = rot_x(deg_to_rad(5 + 5 * st) * (0.5 + 0.5 * std::sin(2 * pi * 0.8 * tau)));
  }
}

// ---------------------------------------------------------------------------------------------
// Robot arms: joint-space trajectories (minimum jerk between poses, oscillations)
// ---------------------------------------------------------------------------------------------
inline void robot_arm_clip(Synth& s) {
  const Rig& rig = s.rig;
  const MotionType m = s.spec.type;
  const double st = s.spec.style, sp = s.spec.speed;
  const auto& js = rig.arms.front().joints;
  const auto& ax = rig.arm_axes;
  const std::size_t n = js.size();
  // a pose: pan, lift, elbow, wrist pitches keep the tool roughly level
  auto home = [&](double lift, double elbow) {
    std::vector<double> q(n, 0.0);
    q[1] = lift;
    q[2] = elbow;
    double acc = lift + elbow;
    for (std::size_t k = 3; k < n; ++k)
      if (ax[k] == 0) {
        q[k] = std::clamp(deg_to_rad(90) - acc, -deg_to_rad(100), deg_to_rad(100)) * 0.5;
        acc += q[k];
      }
    return q;
  };
  if (ax[2] == 1) {  // 7-dof (alternating axes): treat joints 1 and 3 as lift and elbow
  }
  const std::size_t lift_j = 1, elbow_j = ax[2] == 0 ? 2 : 3;
  auto pose = [&](double pan, double lift, double elbow) {
    std::vector<double> q = home(0, 0);
    q[0] = pan;
    q[lift_j] = lift;
    q[elbow_j] = elbow;
    double acc = lift + elbow;
    for (std::size_t k = elbow_j + 1; k < n; ++k)
      if (ax[k] == 0) {
        q[k] = std::clamp(deg_to_rad(90) - acc, -deg_to_rad(100), deg_to_rad(100)) * 0.6;
        acc += q[k];
      }
    return q;
  };
  const double L0 = deg_to_rad(s.U(10, 35)), E0 = deg_to_rad(s.U(30, 70));
  std::vector<std::vector<double>> keys;
  std::vector<double> key_t;
  const double dur = s.T * s.dt;
  if (m == MotionType::reach) {
    const int nk = 2 + static_cast<int>(s.rng.below(2));
    keys.push_back(pose(0, L0, E0));
    key_t.push_back(0);
    for (int k = 1; k <= nk; ++k) {
      const double lift = deg_to_rad(s.U(15, 60)), elbow = deg_to_rad(s.U(20, 100 - 0.0)) * 0.9;
      const double e = std::min(elbow, deg_to_rad(105) - lift);
      keys.push_back(pose(deg_to_rad(s.U(-70, 70)), lift, std::max(deg_to_rad(10), e)));
      key_t.push_back(dur * k / (nk + 1));
    }
    keys.push_back(pose(0, L0, E0));
    key_t.push_back(dur);
  }
  const double turn_total = (s.spec.turn >= 0 ? 1 : -1) * deg_to_rad(90 + 90 * std::min(1.0, std::abs(s.spec.turn)));
  for (int t = 0; t < s.T; ++t) {
    const double tau = s.time(t);
    std::vector<double> q;
    if (m == MotionType::reach) {
      std::size_t k = 0;
      while (k + 2 < key_t.size() && tau > key_t[k + 1]) ++k;
      const double x = min_jerk((tau - key_t[k]) / (key_t[k + 1] - key_t[k]) * (1.0 + 0.3 * (sp - 1)));
      q.resize(n);
      for (std::size_t i = 0; i < n; ++i) q[i] = keys[k][i] + (keys[k + 1][i] - keys[k][i]) * x;
    } else if (m == MotionType::wave) {
      const double fw = 0.6 + 0.5 * sp;
      const double wv = std::sin(2 * pi * fw * tau);
      q = pose(deg_to_rad(20 + 20 * st) * wv, deg_to_rad(5), deg_to_rad(10 + 10 * st));
      for (std::size_t k = elbow_j + 1; k < n; ++k)
        if (ax[k] == 0) q[k] = deg_to_rad(25 + 20 * st) * std::sin(2 * pi * fw * tau + 0.8);
    } else if (m == MotionType::turn) {
      const double x = min_jerk(std::min(1.0, tau / (dur * std::clamp(0.9 / sp, 0.4, 1.0))));
      q = pose(turn_total * x, L0 + deg_to_rad(5) * std::sin(pi * x), E0);
    } else {  // idle
      q = pose(deg_to_rad(3 + 4 * st) * std::sin(2 * pi * 0.1 * tau), L0 + deg_to_rad(2) * std::sin(2 * pi * 0.17 * tau),
               E0 + deg_to_rad(3) * std::sin(2 * pi * 0.13 * tau + 1));
    }
    s.rootp[static_cast<std::size_t>(t)] = s.R(rig.root);
    for (std::size_t k = 0; k < n; ++k) s.loc(t, js[k]) = ax[k] == 0 ? rot_x(q[k]) : rot_y(q[k]);
  }
}

}  // namespace samor::zoo::detail
// ---- end samor/skeleton/detail/zoo_motion.hpp ----

namespace samor::zoo {

/// The motions that make sense for a family (every one of them is implemented for it).
inline std::vector<MotionType> motions_for(Family f) {
  using M = MotionType;
  switch (f) {
    case Family::biped:
    case Family::biped_fingers: return {M::walk, M::run, M::turn, M::jump, M::idle, M::wave};
    case Family::quadruped: return {M::walk, M::trot, M::run, M::turn, M::jump, M::idle};
    case Family::hexapod: return {M::walk, M::scuttle, M::turn, M::idle};
    case Family::spider: return {M::walk, M::scuttle, M::turn, M::jump, M::idle};
    case Family::crab: return {M::walk, M::scuttle, M::turn, M::idle, M::wave};
    case Family::snake: return {M::slither, M::turn, M::idle};
    case Family::bird: return {M::walk, M::run, M::turn, M::jump, M::idle, M::flap, M::glide};
    case Family::fish: return {M::swim, M::turn, M::idle};
    case Family::robot_arm: return {M::wave, M::reach, M::turn, M::idle};
    case Family::robot_legged: return {M::walk, M::trot, M::run, M::turn, M::jump, M::idle};
  }
  return {};
}

/// A random character of a family.
inline Character make_character(Family f, Rng& rng) {
  switch (f) {
    case Family::biped: return detail::build_biped(rng, false);
    case Family::biped_fingers: return detail::build_biped(rng, true);
    case Family::quadruped: return detail::build_quadruped(rng);
    case Family::hexapod: return detail::build_hexapod(rng);
    case Family::spider: return detail::build_spider(rng);
    case Family::crab: return detail::build_crab(rng);
    case Family::snake: return detail::build_snake(rng);
    case Family::bird: return detail::build_bird(rng);
    case Family::fish: return detail::build_fish(rng);
    case Family::robot_arm: return detail::build_robot_arm(rng);
    case Family::robot_legged: return detail::build_robot_legged(rng);
  }
  throw error("samor::zoo::make_character: unknown family");
}

namespace detail {

inline const std::string& choose(Rng& rng, const std::vector<std::string>& v) {
  return v[static_cast<std::size_t>(rng.below(v.size()))];
}

inline std::string with_article(const std::string& phrase) {
  const char c = phrase.empty() ? 'x' : phrase[0];
  const bool vowel = c == 'a' || c == 'e' || c == 'i' || c == 'o' || c == 'u';
  return (vowel ? "an " : "a ") + phrase;
}

/// The caption of a clip: family noun, motion, speed adverb, direction where relevant.
inline std::string make_caption(const Character& c, const ClipSpec& s, Rng& rng) {
  using M = MotionType;
  const Family f = c.family;
  const bool biped = f == Family::biped || f == Family::biped_fingers;
  const std::string side = s.turn > 0 ? "left" : "right";
  const double dur = s.frames / s.fps;
  std::string subject = c.noun;
  if (!c.traits.empty() && rng.uniform() < 0.5) subject = choose(rng, c.traits) + " " + subject;
  subject = rng.uniform() < 0.75 ? with_article(subject) : "the " + subject;
  std::string verb;
  bool locomotion = true;
  const bool slow = s.speed < 0.8, fast = s.speed > 1.3;
  switch (s.type) {
    case M::walk:
      verb = f == Family::crab ? "walks sideways to the " + std::string(s.turn >= 0 ? "left" : "right")
             : slow           ? choose(rng, {"walks", "strolls", "walks forward"})
                              : choose(rng, {"walks", "walks forward", "walks ahead"});
      break;
    case M::trot: verb = choose(rng, {"trots", "trots forward", "trots along"}); break;
    case M::run:
      verb = f == Family::quadruped ? choose(rng, {"gallops", "runs", "races"})
             : biped               ? (slow ? "jogs" : fast ? choose(rng, {"sprints", "runs fast"}) : choose(rng, {"runs", "runs forward"}))
             : f == Family::robot_legged ? choose(rng, {"bounds forward", "runs"})
                                         : "runs";
      break;
    case M::scuttle:
      verb = f == Family::crab ? "scuttles sideways to the " + std::string(s.turn >= 0 ? "left" : "right")
                               : choose(rng, {"scuttles", "scurries", "scuttles forward"});
      break;
    case M::turn: {
      locomotion = false;
      double yaw = 0;
      if (f == Family::robot_arm) yaw = 90 + 90 * std::min(1.0, std::abs(s.turn));
      else yaw = (50 + 80 * std::min(1.0, std::abs(s.turn))) * std::sqrt(s.speed) * dur;
      if (f == Family::robot_arm) verb = "rotates its base to the " + side;
      else if (f == Family::snake) verb = choose(rng, {"slithers in a curve to the ", "turns to the "}) + side;
      else if (f == Family::fish) verb = choose(rng, {"swims in a turn to the ", "turns to the "}) + side;
      else if (yaw > 300) verb = choose(rng, {"turns around in a circle to the ", "spins around to the "}) + side;
      else if (yaw > 150) verb = choose(rng, {"turns around to the ", "turns back to the "}) + side;
      else verb = choose(rng, {"turns to the ", "turns ", "turns towards the "}) + side;
      if (verb == "turns " + side) verb = "turns " + side;
      break;
    }
    case M::jump:
      locomotion = false;
      verb = f == Family::bird ? (s.speed < 0.75 ? "hops in place" : "hops forward")
             : f == Family::spider ? (s.speed < 0.75 ? "jumps in place" : "pounces forward")
             : s.speed < 0.75      ? choose(rng, {"jumps in place", "jumps up"})
                                   : choose(rng, {"jumps forward", "leaps forward"});
      if (std::abs(s.turn) > 0.3) verb += ", turning to the " + side;
      break;
    case M::idle:
      locomotion = false;
      verb = f == Family::fish        ? choose(rng, {"hovers in place", "idles in the water", "floats, gently beating its fins"})
             : f == Family::snake     ? choose(rng, {"rests, swaying its head", "lies still, raising its head"})
             : f == Family::robot_arm ? choose(rng, {"holds its pose", "idles with small adjustments"})
             : f == Family::bird      ? choose(rng, {"stands and pecks at the ground", "stands still, looking around"})
             : f == Family::crab      ? choose(rng, {"stands still, snapping its claws", "waits, moving its claws"})
             : s.style > 0.5          ? choose(rng, {"looks around", "stands and looks around"})
                                      : choose(rng, {"stands still", "stands idle", "waits, breathing calmly"});
      break;
    case M::flap: verb = choose(rng, {"flies, flapping its wings", "flaps its wings and flies forward", "flies forward"}); break;
    case M::glide:
      verb = choose(rng, {"glides", "soars"});
      if (std::abs(s.turn) * 0.8 * dur > 5.5) verb += " in a wide circle to the " + side;
      break;
    case M::slither: verb = choose(rng, {"slithers forward", "slithers along the ground", "slithers"}); break;
    case M::swim: verb = choose(rng, {"swims forward", "swims", "swims ahead"}); break;
    case M::wave:
      locomotion = false;
      {
        const std::string arm = s.turn <= 0 ? "right" : "left";
        const std::string their = c.noun == "man" ? "his" : c.noun == "woman" ? "her" : c.noun == "humanoid" ? "its" : "their";
        verb = biped ? choose(rng, {"waves " + their + " " + arm + " hand", "waves " + their + " " + arm + " arm",
                                    "raises " + their + " " + arm + " arm and waves"})
               : f == Family::crab ? "waves its " + arm + " claw"
                                   : choose(rng, {"waves from side to side", "sways back and forth as if waving"});
      }
      break;
    case M::reach: locomotion = false; verb = choose(rng, {"reaches out to several points and returns", "reaches forward and back"}); break;
  }
  std::vector<std::string> mods;
  if (s.type != M::idle) {
    if (slow) mods.push_back(choose(rng, {"slowly", "leisurely", "at a slow pace"}));
    else if (fast) mods.push_back(choose(rng, {"quickly", "fast", "briskly", "at a fast pace"}));
    else if (rng.uniform() < 0.3) mods.push_back(choose(rng, {"at a steady pace", "steadily"}));
  }
  const bool calm_verb = verb.find("calmly") != std::string::npos || verb.find("gently") != std::string::npos;
  if (calm_verb) {
  } else if (s.style < 0.25) mods.push_back(locomotion && f != Family::snake && f != Family::fish && s.type != M::glide && s.type != M::flap
                                         ? choose(rng, {"gently", "calmly", "with small steps"})
                                         : choose(rng, {"gently", "calmly"}));
  else if (s.style > 0.75)
    mods.push_back(locomotion && f != Family::snake && f != Family::fish && s.type != M::glide && s.type != M::flap
                       ? choose(rng, {"energetically", "vigorously", "with big strides"})
                       : choose(rng, {"energetically", "vigorously"}));
  if (locomotion && s.type != M::glide && f != Family::crab && std::abs(s.turn) > 0.15)
    mods.push_back(std::abs(s.turn) * 0.6 * dur > 5.5 ? "in a circle to the " + side : "curving to the " + side);
  auto one_word = [](const std::string& w) { return w.find(' ') == std::string::npos; };
  if (mods.size() > 1 && rng.uniform() < 0.5) std::swap(mods[0], mods[1]);
  std::string out = subject + " " + verb;
  for (std::size_t i = 0; i < mods.size(); ++i) {
    if (i == 1 && one_word(mods[0]) && one_word(mods[1])) out += " and " + mods[i];
    else out += (i == 0 ? " " : ", ") + mods[i];
  }
  return out;
}

inline std::uint64_t mix_seed(std::uint64_t seed, std::uint64_t i) {
  std::uint64_t z = seed + 0x9e3779b97f4a7c15ULL * (i + 1);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

}  // namespace detail

/// A random specification of a motion type.
inline ClipSpec random_spec(MotionType m, Rng& rng) {
  ClipSpec s;
  s.type = m;
  s.speed = std::exp(rng.uniform(std::log(0.6), std::log(1.7)));
  s.style = rng.uniform();
  const double sign = rng.uniform() < 0.5 ? -1.0 : 1.0;
  switch (m) {
    case MotionType::turn: s.turn = sign * rng.uniform(0.3, 1.0); break;
    case MotionType::wave:
    case MotionType::scuttle: s.turn = sign * rng.uniform(0.2, 1.0); break;
    case MotionType::idle:
    case MotionType::reach: s.turn = 0; break;
    case MotionType::jump: s.turn = rng.uniform() < 0.3 ? rng.uniform(-1.0, 1.0) : 0.0; break;
    default: s.turn = rng.uniform() < 0.5 ? 0.0 : rng.uniform(-0.7, 0.7); break;
  }
  s.frames = 48 + static_cast<int>(rng.below(73));
  s.fps = 20;
  return s;
}

/// A clip of a given character.
inline Clip make_clip(const Character& c, const ClipSpec& spec, Rng& rng) {
  if (spec.frames < 2 || !(spec.fps > 0)) throw error("samor::zoo::make_clip: needs frames >= 2 and fps > 0");
  detail::Synth s(c, spec, rng);
  using M = MotionType;
  const Family f = c.family;
  if (f == Family::robot_arm) {
    if (spec.type != M::wave && spec.type != M::reach && spec.type != M::turn && spec.type != M::idle)
      throw error(std::string("samor::zoo::make_clip: a robot arm cannot ") + motion_name(spec.type));
    detail::robot_arm_clip(s);
  } else if (f == Family::snake) {
    detail::snake_clip(s);
  } else if (f == Family::fish) {
    detail::fish_clip(s);
  } else if (f == Family::bird && (spec.type == M::flap || spec.type == M::glide)) {
    detail::flight_clip(s);
  } else {
    detail::legged_clip(s);
  }
  Clip clip;
  clip.motion = s.finish();
  clip.spec = spec;
  clip.caption = detail::make_caption(c, spec, rng);
  clip.character = c;
  return clip;
}

/// A random character of the family doing motion m with a random specification.
inline Clip make_clip(Family f, MotionType m, Rng& rng) {
  Character c = make_character(f, rng);
  const ClipSpec spec = random_spec(m, rng);
  return make_clip(c, spec, rng);
}

/// Every (family, motion) pair that motions_for allows, in a fixed order.
inline std::vector<std::pair<Family, MotionType>> zoo_pairs() {
  std::vector<std::pair<Family, MotionType>> p;
  for (Family f : all_families)
    for (MotionType m : motions_for(f)) p.emplace_back(f, m);
  return p;
}

/// How far zoo clips depart from clean procedural motion towards real capture. Each clip draws
/// its own amount uniformly between 0 and these (ClipSpec::pace_variation, tremor) from a stream
/// of its own, so that the characters, motions and everything else stay those of the plain zoo
/// (all zero, the default). `samor stats` measures the zoo against real files (docs/QUALITY.md).
struct ZooOptions {
  double pace_variation = 0;  // the most a clip's pace swings (0.3: its time runs at 1 +- 0.3)
  double tremor = 0;          // degrees: the most a joint's slow random wobble turns it
  double heading_wander = 0;  // rad/s: the most a walking, trotting or running clip's yaw rate drifts
  double flat_bind_pose = 0;  // the share of characters written in a bind pose with the bones along
                              // one axis (reexpress with flat_bind_frames: the same motion, every
                              // joint's +X along its first child), as many real exporters write rigs
};

/// count clips, each a new character; every consecutive block of zoo_pairs().size() clips
/// covers every (family, motion) pair once (in a seeded order). Clip i depends only on
/// (seed, i, options), so a longer zoo extends a shorter one.
inline std::vector<Clip> make_zoo(int count, std::uint64_t seed, const ZooOptions& options = {}) {
  if (!(options.pace_variation >= 0 && options.pace_variation <= 0.9) || !(options.tremor >= 0 && options.tremor <= 30) ||
      !(options.flat_bind_pose >= 0 && options.flat_bind_pose <= 1) || !(options.heading_wander >= 0 && options.heading_wander <= 3))
    throw error("samor::zoo::make_zoo: pace_variation must be in [0, 0.9], tremor in [0, 30] degrees, heading_wander in "
                "[0, 3] rad/s and flat_bind_pose in [0, 1]");
  const auto pairs = zoo_pairs();
  const std::size_t P = pairs.size();
  std::vector<Clip> out;
  out.reserve(static_cast<std::size_t>(std::max(0, count)));
  std::vector<std::size_t> perm;
  std::size_t round = static_cast<std::size_t>(-1);
  for (int i = 0; i < count; ++i) {
    const std::size_t r = static_cast<std::size_t>(i) / P;
    if (r != round) {
      round = r;
      perm.resize(P);
      for (std::size_t k = 0; k < P; ++k) perm[k] = k;
      Rng pr(detail::mix_seed(seed ^ 0x5a4f4f5a4f4fULL, r));
      for (std::size_t k = P; k-- > 1;) std::swap(perm[k], perm[static_cast<std::size_t>(pr.below(k + 1))]);
    }
    const auto& fm = pairs[perm[static_cast<std::size_t>(i) % P]];
    Rng rng(detail::mix_seed(seed, static_cast<std::uint64_t>(i)));
    // As make_clip(family, motion, rng) draws, with the variation from a stream of its own.
    Character c = make_character(fm.first, rng);
    ClipSpec spec = random_spec(fm.second, rng);
    bool flat = false;
    if (options.pace_variation > 0 || options.tremor > 0 || options.flat_bind_pose > 0 || options.heading_wander > 0) {
      Rng vr(detail::mix_seed(seed ^ 0x7661726961746eULL, static_cast<std::uint64_t>(i)));
      spec.pace_variation = options.pace_variation * vr.uniform();
      spec.tremor = options.tremor * vr.uniform();
      spec.variation_seed = vr.next();
      flat = vr.uniform() < options.flat_bind_pose;
      spec.heading_wander = options.heading_wander * vr.uniform();
    }
    Clip clip = make_clip(c, spec, rng);
    if (flat) {  // a rig with a joint of one or two rotation channels stays as it is
      if (auto r = reexpress(clip.character.skeleton, clip.motion, flat_bind_frames(clip.character.skeleton))) {
        clip.character.skeleton = std::move(r->first);
        clip.motion = std::move(r->second);
      }
    }
    out.push_back(std::move(clip));
  }
  return out;
}

}  // namespace samor::zoo
// ---- end samor/skeleton/zoo.hpp ----
// ---- end samor/skeleton.hpp ----
// ---- begin samor/io.hpp ----
// File input and output: BVH motion files, safetensors checkpoints.

// ---- begin samor/io/bvh.hpp ----
// BVH motion files: read_bvh / parse_bvh fill a Skeleton (names, parents, offsets, the
// channel layout per joint in file order, End Sites) and a Motion (frame time, frames x
// channels); format_bvh / write_bvh write them back.
//
// The reader takes any hierarchy: several ROOTs, any subset of the six channels on any joint
// in any order (so any rotation order, per joint), End Sites, CRLF / CR / LF line ends, tabs,
// any float spelling std::from_chars accepts plus a leading '+' ("1e-005", ".5", "3."), and
// joint names that are the rest of the ROOT / JOINT line, trimmed ("mixamorig:Hips",
// "Bip01 L Forearm"). Keywords are matched case-insensitively.
//
// Everything is validated before anything is returned. Malformed text throws
// samor::parse_error "SOURCE:LINE: expected ..., found ...". Sizes are checked before memory
// is spent: at most BvhOptions::max_joints joints, 64 channels per joint, max_frames frames,
// and (strict mode) a declared frame count the remaining bytes could hold; the motion buffer
// is sized from the data lines actually present, never from the declared count alone.
// With strict = false a "Frames:" count that disagrees with the data lines is accepted (the
// data lines present are used) and reported in BvhData::warnings, as is a zero frame time.

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <string>
#include <string_view>
#include <system_error>
#include <utility>
#include <unordered_map>
#include <vector>


// ---- begin samor/io/atomic_file.hpp ----
// write_file_atomically: the one way samor writes a file, and the checks around it.
//
// The bytes go to a new temporary `<path>.tmp-<pid>-<random>` in the same directory, created
// with O_CREAT | O_EXCL | O_NOFOLLOW (a planted file or symbolic link of that name is never
// followed or reused), written, fsynced, renamed over path, and the directory fsynced. On any
// failure the temporary is removed, path is left as it was, and io_error says
// "<path>: cannot <step> <tmp>: <OS reason>".
//
// Only nothing or a regular file the caller may write is replaced: a symbolic link, a
// directory, a FIFO, a device node, a socket or a read-only file at path is refused before
// anything is written (check_destination, callable up front by a program with several
// outputs). remove_stale_temporaries cleans the temporaries a killed process left behind.

#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <random>
#include <span>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#if defined(__unix__) || defined(__APPLE__)
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>
#define SAMOR_ATOMIC_FILE_POSIX 1
#elif defined(_WIN32)
#include <process.h>
#endif


namespace samor::io {

namespace detail {
inline long current_process_id() noexcept {
#if defined(SAMOR_ATOMIC_FILE_POSIX)
  return static_cast<long>(::getpid());
#elif defined(_WIN32)
  return static_cast<long>(::_getpid());
#else
  return 0;
#endif
}

/// The text of an OS error number (strerror's, but thread-safe).
inline std::string os_reason(int err) { return std::generic_category().message(err); }

// "<path>.tmp-<pid>-<16 hex digits>": unpredictable, so nobody can plant it in advance.
inline std::filesystem::path temporary_name(const std::filesystem::path& path) {
  static thread_local std::mt19937_64 gen{std::random_device{}() ^ (static_cast<std::uint64_t>(current_process_id()) << 32)};
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(gen()));
  std::filesystem::path tmp = path;
  tmp += ".tmp-" + std::to_string(current_process_id()) + "-" + hex;
  return tmp;
}

// The pid in a temporary's name `<anything>.tmp-<pid>-<16 hex digits>`, or -1.
inline long temporary_owner(const std::string& name) {
  const auto at = name.rfind(".tmp-");
  if (at == std::string::npos) return -1;
  const std::string rest = name.substr(at + 5);
  const auto dash = rest.find('-');
  if (dash == std::string::npos || dash == 0 || rest.size() - dash - 1 != 16) return -1;
  for (std::size_t i = 0; i < rest.size(); ++i) {
    const char ch = rest[i];
    const bool digit = ch >= '0' && ch <= '9', hexd = digit || (ch >= 'a' && ch <= 'f');
    if (i < dash ? !digit : (i > dash && !hexd)) return -1;
  }
  return std::stol(rest.substr(0, dash));
}
}  // namespace detail

/// Throws io_error unless `path` may be written by write_file_atomically: its directory
/// exists and nothing stands at path, or a regular file the caller may write does. A
/// symbolic link (even to a regular file), a directory, a FIFO, a device node, a socket or a
/// read-only file is refused, so that `--out /dev/null` or a planted link never turns into
/// a regular file and the file behind it is never written.
inline void check_destination(const std::filesystem::path& path) {
#if defined(SAMOR_ATOMIC_FILE_POSIX)
  struct stat st {};
  if (::lstat(path.c_str(), &st) != 0) {
    const int err = errno;
    if (err != ENOENT) throw io_error(path.string() + ": cannot inspect the destination: " + detail::os_reason(err));
    const std::filesystem::path dir = path.has_parent_path() ? path.parent_path() : std::filesystem::path(".");
    struct stat ds {};
    if (::stat(dir.c_str(), &ds) != 0)
      throw io_error(path.string() + ": cannot create it in " + dir.string() + ": " + detail::os_reason(errno));
    if (!S_ISDIR(ds.st_mode)) throw io_error(path.string() + ": cannot create it: " + dir.string() + " is not a directory");
    return;
  }
  const char* what = nullptr;
  if (S_ISLNK(st.st_mode)) what = "a symbolic link (name the file itself)";
  else if (S_ISDIR(st.st_mode)) what = "a directory";
  else if (S_ISFIFO(st.st_mode)) what = "a FIFO";
  else if (S_ISCHR(st.st_mode) || S_ISBLK(st.st_mode)) what = "a device node";
  else if (S_ISSOCK(st.st_mode)) what = "a socket";
  else if (!S_ISREG(st.st_mode)) what = "not a regular file";
  // Root passes access(W_OK) for any file: the mode bits say read-only for everyone.
  else if ((st.st_mode & 0222) == 0 || ::access(path.c_str(), W_OK) != 0) what = "a read-only file";
  if (what) throw io_error(path.string() + ": refusing to replace it: it is " + what);
#else
  std::error_code ec;
  const auto s = std::filesystem::symlink_status(path, ec);
  if (ec || s.type() == std::filesystem::file_type::not_found) return;
  if (s.type() != std::filesystem::file_type::regular)
    throw io_error(path.string() + ": refusing to replace it: it is not a regular file");
#endif
}

/// Removes the temporaries (`*.tmp-<pid>-<random>`, regular files) in `dir` whose process
/// is gone: what a run killed mid-write left behind. Returns the paths it removed.
inline std::vector<std::filesystem::path> remove_stale_temporaries(const std::filesystem::path& dir) {
  std::vector<std::filesystem::path> removed;
  std::error_code ec;
  for (std::filesystem::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const long pid = detail::temporary_owner(it->path().filename().string());
    if (pid < 0 || !it->is_regular_file(ec) || it->is_symlink(ec)) continue;
#if defined(SAMOR_ATOMIC_FILE_POSIX)
    if (pid == detail::current_process_id() || ::kill(static_cast<pid_t>(pid), 0) == 0 || errno != ESRCH) continue;
#else
    if (pid == detail::current_process_id()) continue;
#endif
    std::error_code rm;
    if (std::filesystem::remove(it->path(), rm)) removed.push_back(it->path());
  }
  return removed;
}

/// Writes the concatenation of `parts` to path atomically (see the header comment).
inline void write_file_atomically(const std::filesystem::path& path, std::span<const std::span<const std::byte>> parts) {
  check_destination(path);
#if defined(SAMOR_ATOMIC_FILE_POSIX)
  std::filesystem::path tmp;
  int fd = -1;
  for (int attempt = 0; attempt < 16 && fd < 0; ++attempt) {
    tmp = detail::temporary_name(path);
    fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0666);
    if (fd < 0 && errno != EEXIST) break;
  }
  if (fd < 0) throw io_error(path.string() + ": cannot create " + tmp.string() + ": " + detail::os_reason(errno));
  auto fail = [&](const char* what, int err) {
    if (fd >= 0) ::close(fd);
    ::unlink(tmp.c_str());
    throw io_error(path.string() + ": " + what + " " + tmp.string() + ": " + detail::os_reason(err));
  };
  // A file replaced keeps its permissions.
  struct stat old {};
  if (::stat(path.c_str(), &old) == 0 && ::fchmod(fd, old.st_mode & 07777) != 0) fail("cannot set the mode of", errno);
  for (const auto& p : parts) {
    const std::byte* at = p.data();
    std::size_t left = p.size();
    while (left > 0) {
      const ::ssize_t n = ::write(fd, at, left);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) fail("cannot write", n < 0 ? errno : EIO);
      at += n;
      left -= static_cast<std::size_t>(n);
    }
  }
  if (::fsync(fd) != 0) fail("cannot sync", errno);
  const int closed = ::close(fd);
  fd = -1;
  if (closed != 0) fail("cannot close", errno);
  if (::rename(tmp.c_str(), path.c_str()) != 0) fail("cannot rename", errno);
  // Make the rename itself durable; best effort (some file systems refuse fsync on directories).
  const std::filesystem::path dir = path.has_parent_path() ? path.parent_path() : ".";
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    (void)::fsync(dfd);
    ::close(dfd);
  }
#else
  std::filesystem::path tmp = detail::temporary_name(path);
  auto fail = [&](const char* what, int err) {
    std::remove(tmp.string().c_str());
    throw io_error(path.string() + ": " + what + " " + tmp.string() + ": " + detail::os_reason(err));
  };
  std::FILE* f = std::fopen(tmp.string().c_str(), "wbx");
  if (!f) throw io_error(path.string() + ": cannot create " + tmp.string() + ": " + detail::os_reason(errno));
  for (const auto& p : parts)
    if (!p.empty() && std::fwrite(p.data(), 1, p.size(), f) != p.size()) {
      std::fclose(f);
      fail("cannot write", errno);
    }
  if (std::fclose(f) != 0) fail("cannot close", errno);
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) fail("cannot rename", ec.value());
#endif
}

/// The same for one contiguous buffer.
inline void write_file_atomically(const std::filesystem::path& path, std::span<const std::byte> bytes) {
  const std::span<const std::byte> one[] = {bytes};
  write_file_atomically(path, std::span<const std::span<const std::byte>>(one));
}

/// The same for text.
inline void write_file_atomically(const std::filesystem::path& path, std::string_view text) {
  write_file_atomically(path, std::as_bytes(std::span<const char>(text.data(), text.size())));
}

/// Throws io_error when `out` is the same file as one of `inputs` (the same inode, through
/// any path or link): writing it would destroy an input before or while it is read.
inline void check_not_an_input(const std::filesystem::path& out, const std::vector<std::filesystem::path>& inputs,
                               const std::string& what = "the output") {
  std::error_code ec;
  if (!std::filesystem::exists(out, ec)) return;
  for (const auto& in : inputs) {
    if (in.empty()) continue;
    std::error_code e2;
    if (std::filesystem::equivalent(out, in, e2))
      throw io_error(out.string() + ": " + what + " is the input " + in.string() + "; refusing to overwrite it");
  }
}

}  // namespace samor::io
// ---- end samor/io/atomic_file.hpp ----

namespace samor::io {

/// How read_bvh / parse_bvh treat doubtful input.
struct BvhOptions {
  bool strict = true;            // false: accept a Frames: count that disagrees with the data (warns)
  index_t max_joints = 4096;     // more joints is refused before they are built
  index_t max_frames = 10'000'000;  // a larger Frames: count (or more data lines) is refused
  std::size_t max_bytes = std::size_t(512) << 20;  // read_bvh refuses a longer file (or stream: /dev/zero)
};

/// A parsed BVH file.
struct BvhData {
  Skeleton skeleton;
  Motion motion;                      // data: (frames, skeleton.channel_count())
  std::vector<std::string> warnings;  // "SOURCE:LINE: ...": what was accepted but looks wrong
};

/// Most channels one joint may declare.
inline constexpr index_t bvh_max_channels_per_joint = 64;

namespace bvh_detail {

inline bool is_space(char c) noexcept { return c == ' ' || c == '\t' || c == '\v' || c == '\f'; }

inline char lower(char c) noexcept { return (c >= 'A' && c <= 'Z') ? static_cast<char>(c - 'A' + 'a') : c; }

inline bool iequals(std::string_view a, std::string_view b) noexcept {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (lower(a[i]) != lower(b[i])) return false;
  return true;
}

inline bool istarts_with(std::string_view s, std::string_view prefix) noexcept {
  return s.size() >= prefix.size() && iequals(s.substr(0, prefix.size()), prefix);
}

inline std::string_view trim(std::string_view s) noexcept {
  while (!s.empty() && is_space(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_space(s.back())) s.remove_suffix(1);
  return s;
}

/// Splits at "\r\n", "\n" or a lone "\r"; line i is line number i + 1.
inline std::vector<std::string_view> split_lines(std::string_view text) {
  std::vector<std::string_view> lines;
  std::size_t start = 0;
  for (std::size_t i = 0; i < text.size(); ++i) {
    if (text[i] == '\n' || text[i] == '\r') {
      lines.push_back(text.substr(start, i - start));
      if (text[i] == '\r' && i + 1 < text.size() && text[i + 1] == '\n') ++i;
      start = i + 1;
    }
  }
  if (start < text.size()) lines.push_back(text.substr(start));
  return lines;
}

/// Whitespace-separated tokens of one line.
template <class F>
void for_each_token(std::string_view line, F&& f) {
  std::size_t i = 0;
  const std::size_t n = line.size();
  while (i < n) {
    while (i < n && is_space(line[i])) ++i;
    if (i == n) break;
    const std::size_t b = i;
    while (i < n && !is_space(line[i])) ++i;
    f(line.substr(b, i - b));
  }
}

inline index_t count_tokens(std::string_view line) {
  index_t n = 0;
  for_each_token(line, [&](std::string_view) { ++n; });
  return n;
}

/// For a well-formed decimal number out of double's range: whether it is too small (then out
/// becomes a signed zero) rather than too large.
inline bool underflows(std::string_view s, double& out) noexcept {
  const bool negative = !s.empty() && s.front() == '-';
  if (negative) s.remove_prefix(1);
  // Decimal exponent of the leading non-zero digit: int_digits - 1 (or -zeros - 1) + exponent.
  long long lead = 0;
  bool seen_digit = false, after_point = false;
  std::size_t i = 0;
  for (; i < s.size() && s[i] != 'e' && s[i] != 'E'; ++i) {
    if (s[i] == '.') {
      after_point = true;
    } else if (!seen_digit && s[i] == '0') {
      if (after_point) --lead;
    } else if (!seen_digit) {
      seen_digit = true;
      if (after_point) --lead;
    } else if (!after_point) {
      ++lead;
    }
  }
  if (!seen_digit) return false;
  long long e = 0;
  bool e_negative = false;
  if (i < s.size()) {
    ++i;
    if (i < s.size() && (s[i] == '-' || s[i] == '+')) e_negative = s[i++] == '-';
    for (; i < s.size(); ++i) e = std::min<long long>(e * 10 + (s[i] - '0'), 1'000'000'000);
  }
  if (lead + (e_negative ? -e : e) >= 0) return false;  // too large
  out = negative ? -0.0 : 0.0;
  return true;
}

/// A finite double, the whole token; an optional leading '+'; values too small for a double
/// read as 0.
inline bool parse_double(std::string_view s, double& out) noexcept {
  if (!s.empty() && s.front() == '+') {
    s.remove_prefix(1);
    if (!s.empty() && (s.front() == '-' || s.front() == '+')) return false;
  }
  if (s.empty()) return false;
  const char* end = s.data() + s.size();
  const auto r = std::from_chars(s.data(), end, out, std::chars_format::general);
  if (r.ptr != end) return false;
  if (r.ec == std::errc::result_out_of_range) return underflows(s, out);
  // The pipeline computes in float: a value beyond float's range would become infinite.
  return r.ec == std::errc() && std::isfinite(out) && std::abs(out) <= static_cast<double>(std::numeric_limits<float>::max());
}

/// "a number", or what parse_double wanted when s is a number beyond float's range.
inline std::string expected_number(std::string_view s) {
  double v = 0;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v, std::chars_format::general);
  const bool beyond = (r.ec == std::errc::result_out_of_range && r.ptr == s.data() + s.size()) ||
                      (r.ec == std::errc() && r.ptr == s.data() + s.size() && std::isfinite(v));
  return beyond ? "a number within float range (magnitude at most 3.4e38)" : "a number";
}

/// A non-negative decimal integer, the whole token (no sign, at most 18 digits).
inline bool parse_count(std::string_view s, index_t& out) noexcept {
  if (s.empty() || s.size() > 18) return false;
  index_t v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return false;
    v = v * 10 + (c - '0');
  }
  out = v;
  return true;
}

/// A token as an error message shows it: quoted, non-printable bytes escaped, cut at 40 chars.
inline std::string quote(std::string_view s) {
  static const char* hex = "0123456789abcdef";
  std::string q = "'";
  const std::size_t n = std::min<std::size_t>(s.size(), 40);
  for (std::size_t i = 0; i < n; ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c >= 0x20 && c < 0x7f) {
      q += static_cast<char>(c);
    } else {
      q += "\\x";
      q += hex[c >> 4];
      q += hex[c & 15];
    }
  }
  if (s.size() > n) q += "...";
  return q + "'";
}

inline bool channel_from_name(std::string_view s, Channel& c) noexcept {
  static constexpr Channel all[] = {Channel::x_position, Channel::y_position, Channel::z_position,
                                    Channel::x_rotation, Channel::y_rotation, Channel::z_rotation};
  for (Channel k : all)
    if (iequals(s, channel_name(k))) {
      c = k;
      return true;
    }
  return false;
}

/// The text of an OS error number.
inline std::string os_reason(int err) { return std::generic_category().message(err); }

/// One parse of one text. Not reusable.
class Reader {
 public:
  Reader(std::string_view text, std::string source, const BvhOptions& opt)
      : source_(std::move(source)), opt_(opt) {
    if (text.size() >= 3 && text.substr(0, 3) == "\xEF\xBB\xBF") text.remove_prefix(3);  // UTF-8 BOM
    lines_ = split_lines(text);
  }

  BvhData run() {
    BvhData out;
    Token t = next();
    if (!iequals(t.text, "HIERARCHY")) fail(t.line, "expected HIERARCHY, found " + describe(t));
    t = next();
    if (!iequals(t.text, "ROOT")) fail(t.line, "expected ROOT, found " + describe(t));
    while (true) {
      if (iequals(t.text, "ROOT")) {
        parse_root(out.skeleton, t.line);
      } else if (iequals(t.text, "MOTION")) {
        break;
      } else {
        fail(t.line, "expected ROOT or MOTION after the hierarchy, found " + describe(t));
      }
      t = next();
    }
    parse_motion(out, t.line);
    out.skeleton.validate();
    out.warnings.insert(out.warnings.begin(), warnings_.begin(), warnings_.end());
    return out;
  }

 private:
  struct Token {
    std::string_view text;  // empty: end of file
    index_t line;
  };

  [[noreturn]] void fail(index_t line, const std::string& what) const {
    throw parse_error(source_ + ":" + std::to_string(line) + ": " + what);
  }
  std::string where(index_t line) const { return source_ + ":" + std::to_string(line) + ": "; }

  static std::string describe(const Token& t) { return t.text.empty() ? "end of file" : quote(t.text); }

  index_t eof_line() const noexcept { return std::max<index_t>(1, static_cast<index_t>(lines_.size())); }

  /// The next token, across lines.
  Token next() {
    while (li_ < lines_.size()) {
      const std::string_view l = lines_[li_];
      while (pos_ < l.size() && is_space(l[pos_])) ++pos_;
      if (pos_ == l.size()) {
        ++li_;
        pos_ = 0;
        continue;
      }
      const std::size_t b = pos_;
      while (pos_ < l.size() && !is_space(l[pos_])) ++pos_;
      return {l.substr(b, pos_ - b), static_cast<index_t>(li_ + 1)};
    }
    return {{}, eof_line()};
  }

  /// The rest of the current line, trimmed; moves to the next line.
  std::string_view rest_of_line() {
    if (li_ >= lines_.size()) return {};
    const std::string_view l = lines_[li_];
    const std::string_view r = trim(l.substr(std::min(pos_, l.size())));
    ++li_;
    pos_ = 0;
    return r;
  }

  /// "{" (unless the header line already ended with one).
  void expect_open(bool already_open, const std::string& what) {
    if (already_open) return;
    const Token t = next();
    if (t.text != "{")
      fail(t.line, "expected '{' opening " + what + ", found " + describe(t));
  }

  /// A joint name: the rest of the ROOT / JOINT line; a trailing '{' opens the block.
  std::string joint_name(index_t line, std::string_view keyword, bool& opened) {
    std::string_view name = rest_of_line();
    opened = false;
    if (!name.empty() && name.back() == '{') {
      name.remove_suffix(1);
      name = trim(name);
      opened = true;
    }
    if (name.empty()) fail(line, "expected a joint name after " + std::string(keyword) + ", found end of line");
    return std::string(name);
  }

  int add_joint(Skeleton& sk, std::string name, int parent, index_t line) {
    if (sk.joint_count() >= opt_.max_joints)
      fail(line, "expected at most " + std::to_string(opt_.max_joints) +
                     " joints (BvhOptions::max_joints), found more");
    // Names identify joints (part slots, name embeddings, other programs' readers).
    if (const auto [it, fresh] = name_lines_.emplace(name, line); !fresh) {
      const std::string first = "(first on line " + std::to_string(it->second) + ")";
      if (opt_.strict) fail(line, "expected a joint name not used before, found " + quote(name) + " again " + first);
      warnings_.push_back(where(line) + "joint name " + quote(name) + " is used again " + first + " (kept)");
    }
    // One warning per file, naming the first such joint and counting the others (a 3ds Max
    // Biped rig has dozens: "Bip01 L Thigh").
    if (name.find_first_of(" \t") != std::string::npos) {
      const std::string first = where(line) + "joint name " + quote(name) +
                                " has spaces: samor keeps the whole line as the name; some readers keep only its first word";
      if (spaced_names_++ == 0) {
        spaced_warning_ = warnings_.size();
        warnings_.push_back(first);
      } else {
        const std::string& w = warnings_[spaced_warning_];
        const std::string head = w.substr(0, w.find(" (and "));
        warnings_[spaced_warning_] = head + " (and " + std::to_string(spaced_names_ - 1) + " more joint names with spaces)";
      }
    }
    sk.names.push_back(std::move(name));
    sk.parents.push_back(parent);
    sk.offsets.push_back(Vec3{0, 0, 0});
    sk.channels.emplace_back();
    return static_cast<int>(sk.names.size() - 1);
  }

  Vec3 read_offset(index_t line, const std::string& what) {
    Vec3 v{};
    static const char* axes[] = {"x", "y", "z"};
    for (int a = 0; a < 3; ++a) {
      const Token t = next();
      if (t.line != line)
        fail(line, "expected 3 numbers after OFFSET of " + what + ", found " + std::to_string(a));
      if (!parse_double(t.text, v[static_cast<std::size_t>(a)]))
        fail(t.line, "expected " + expected_number(t.text) + " (OFFSET " + axes[a] + " of " + what + "), found " + describe(t));
    }
    return v;
  }

  void read_channels(std::vector<Channel>& out, index_t line, const std::string& what) {
    const std::string_view rest = rest_of_line();
    std::vector<std::string_view> tok;
    for_each_token(rest, [&](std::string_view s) {
      if (tok.size() <= static_cast<std::size_t>(bvh_max_channels_per_joint) + 1) tok.push_back(s);
    });
    if (tok.empty()) fail(line, "expected a channel count after CHANNELS of " + what + ", found end of line");
    index_t n = 0;
    if (!parse_count(tok[0], n))
      fail(line, "expected a channel count (a non-negative integer) after CHANNELS of " + what + ", found " +
                     quote(tok[0]));
    if (n > bvh_max_channels_per_joint)
      fail(line, "expected at most " + std::to_string(bvh_max_channels_per_joint) + " channels for " + what +
                     ", found CHANNELS " + std::to_string(n));
    const std::size_t names = tok.size() - 1;
    for (std::size_t k = 1; k < tok.size(); ++k) {
      Channel c{};
      if (!channel_from_name(tok[k], c))
        fail(line, "expected a channel name (Xposition Yposition Zposition Xrotation Yrotation Zrotation) as "
                   "channel " + std::to_string(k) + " of " + what + ", found " + quote(tok[k]));
      // A repeated axis (Xrotation twice) is no rotation order any program agrees on.
      if (std::find(out.begin(), out.end(), c) != out.end()) {
        const std::string msg = quote(tok[k]) + " again (channel " + std::to_string(k) + " of " + what + ")";
        if (opt_.strict) fail(line, "expected each channel once in CHANNELS, found " + msg);
        warnings_.push_back(where(line) + "CHANNELS has " + msg + " (kept)");
      }
      out.push_back(c);
    }
    if (names != static_cast<std::size_t>(n))
      fail(line, "expected " + std::to_string(n) + " channel names after 'CHANNELS " + std::to_string(n) +
                     "' of " + what + ", found " +
                     (names > static_cast<std::size_t>(bvh_max_channels_per_joint) ? std::string("more")
                                                                                     : std::to_string(names)));
  }

  /// ROOT name { ... } with every nested JOINT and End Site, iteratively (no recursion depth).
  void parse_root(Skeleton& sk, index_t root_line) {
    struct Open {
      int joint;          // the joint, or the End Site's parent
      int end_site;       // index into sk.end_sites, or -1
      index_t line;       // where the block's header was
      bool has_offset = false;
      bool has_channels = false;
      bool has_children = false;
    };
    auto what_of = [&](const Open& o) {
      if (o.end_site >= 0)
        return "the End Site of " + quote(sk.names[static_cast<std::size_t>(o.joint)]) + " (line " +
               std::to_string(o.line) + ")";
      return std::string(sk.parents[static_cast<std::size_t>(o.joint)] < 0 ? "ROOT " : "JOINT ") +
             quote(sk.names[static_cast<std::size_t>(o.joint)]) + " (line " + std::to_string(o.line) + ")";
    };
    std::vector<Open> stack;
    bool opened = false;
    {
      std::string name = joint_name(root_line, "ROOT", opened);
      const int j = add_joint(sk, std::move(name), -1, root_line);
      stack.push_back(Open{j, -1, root_line});
      expect_open(opened, what_of(stack.back()));
    }
    while (!stack.empty()) {
      const Token t = next();
      Open& top = stack.back();
      if (t.text == "}") {
        if (!top.has_offset) fail(t.line, "expected OFFSET in " + what_of(top) + ", found '}'");
        stack.pop_back();
      } else if (iequals(t.text, "OFFSET")) {
        if (top.has_offset) fail(t.line, "expected one OFFSET in " + what_of(top) + ", found a second");
        const Vec3 v = read_offset(t.line, what_of(top));
        if (top.end_site >= 0)
          sk.end_sites[static_cast<std::size_t>(top.end_site)].offset = v;
        else
          sk.offsets[static_cast<std::size_t>(top.joint)] = v;
        top.has_offset = true;
      } else if (top.end_site >= 0) {
        fail(t.line, "expected OFFSET or '}' in " + what_of(top) + ", found " + describe(t));
      } else if (iequals(t.text, "CHANNELS")) {
        if (top.has_channels) fail(t.line, "expected one CHANNELS line in " + what_of(top) + ", found a second");
        if (top.has_children)
          fail(t.line, "expected CHANNELS of " + what_of(top) + " before its first JOINT or End Site, found it after");
        top.has_channels = true;
        read_channels(sk.channels[static_cast<std::size_t>(top.joint)], t.line, what_of(top));
      } else if (iequals(t.text, "JOINT")) {
        top.has_children = true;
        const int parent = top.joint;
        std::string name = joint_name(t.line, "JOINT", opened);
        const int j = add_joint(sk, std::move(name), parent, t.line);
        stack.push_back(Open{j, -1, t.line});
        expect_open(opened, what_of(stack.back()));
      } else if (iequals(t.text, "End")) {
        top.has_children = true;
        const Token site = next();
        if (site.line != t.line || !iequals(site.text, "Site"))
          fail(t.line, "expected 'End Site', found 'End' followed by " +
                           (site.line != t.line ? std::string("end of line") : describe(site)));
        // The rest of the line is ignored (some exporters name End Sites), except a '{'.
        const std::string_view rest = rest_of_line();
        opened = !rest.empty() && rest.back() == '{';
        const int parent = top.joint;
        if (static_cast<index_t>(sk.end_sites.size()) >= opt_.max_joints)
          fail(t.line, "expected at most " + std::to_string(opt_.max_joints) +
                           " End Sites (BvhOptions::max_joints), found more");
        sk.end_sites.push_back(EndSite{parent, Vec3{0, 0, 0}});
        stack.push_back(Open{parent, static_cast<int>(sk.end_sites.size() - 1), t.line});
        expect_open(opened, what_of(stack.back()));
      } else if (t.text.empty() || iequals(t.text, "MOTION") || iequals(t.text, "ROOT")) {
        fail(t.line, "expected '}' closing " + what_of(top) + ", found " + describe(t));
      } else {
        fail(t.line, "expected OFFSET, CHANNELS, JOINT, End Site or '}' in " + what_of(top) + ", found " +
                         describe(t));
      }
    }
  }

  /// The value of "LABEL: v", "LABEL : v", "LABEL:v" whose first token is `first`.
  Token labelled_value(const Token& first, std::string_view label, std::string_view shown) {
    if (!istarts_with(first.text, label)) fail(first.line, "expected '" + std::string(shown) + "', found " + describe(first));
    std::string_view r = first.text.substr(label.size());
    Token t = first;
    if (r.empty()) {
      t = next();
      if (t.line != first.line || t.text.empty() || t.text.front() != ':')
        fail(first.line, "expected '" + std::string(shown) + "', found " +
                             (t.line != first.line ? quote(first.text) + " and end of line"
                                                   : quote(first.text) + " followed by " + describe(t)));
      r = t.text;
    }
    if (r.front() != ':') fail(first.line, "expected '" + std::string(shown) + "', found " + describe(first));
    r.remove_prefix(1);
    if (!r.empty()) return {r, t.line};
    const Token v = next();
    if (v.line != first.line)
      fail(first.line, "expected a value after '" + std::string(shown) + "', found end of line");
    return v;
  }

  void parse_motion(BvhData& out, index_t motion_line) {
    const Skeleton& sk = out.skeleton;
    const index_t C = sk.channel_count();
    // Frames: N
    Token t = next();
    if (t.text.empty()) fail(t.line, "expected 'Frames:' after MOTION (line " + std::to_string(motion_line) + "), found end of file");
    const Token fv = labelled_value(t, "Frames", "Frames:");
    const index_t frames_line = fv.line;
    index_t declared = 0;
    if (!parse_count(fv.text, declared))
      fail(fv.line, "expected a frame count (a non-negative integer) after 'Frames:', found " + describe(fv));
    if (declared > opt_.max_frames)
      fail(fv.line, "expected at most " + std::to_string(opt_.max_frames) +
                        " frames (BvhOptions::max_frames), found 'Frames: " + std::to_string(declared) + "'");
    // Frame Time: t
    t = next();
    if (!iequals(t.text, "Frame"))
      fail(t.line, "expected 'Frame Time:' after 'Frames:' (line " + std::to_string(frames_line) + "), found " +
                       describe(t));
    const Token ft_first = next();
    if (ft_first.line != t.line) fail(t.line, "expected 'Frame Time:', found 'Frame' and end of line");
    const Token tv = labelled_value(ft_first, "Time", "Frame Time:");
    double frame_time = 0;
    if (!parse_double(tv.text, frame_time))
      fail(tv.line, "expected " + expected_number(tv.text) + " after 'Frame Time:', found " + describe(tv));
    if (frame_time < 0) fail(tv.line, "expected a positive frame time, found " + quote(tv.text));
    if (frame_time == 0) {
      if (opt_.strict) fail(tv.line, "expected a positive frame time, found " + quote(tv.text));
      out.warnings.push_back(where(tv.line) + "frame time is 0 (kept; fps() reads 0)");
    }
    {
      const std::string_view rest = rest_of_line();
      if (!rest.empty()) fail(tv.line, "expected end of line after the frame time, found " + quote(rest));
    }
    const std::size_t data_begin = li_;

    // Refuse a declared count the bytes left cannot hold (each value needs a digit and a separator).
    std::size_t bytes_left = 0;
    for (std::size_t i = data_begin; i < lines_.size(); ++i) bytes_left += lines_[i].size() + 1;
    // A frame line holds at least C one-character values, C - 1 separators and a line break,
    // so 2 C bytes; refuse a count off by more than a factor of 2 from that at once.
    if (opt_.strict && C > 0 && declared > static_cast<index_t>(bytes_left / static_cast<std::size_t>(C)))
      fail(frames_line, "expected a frame count the file can hold, found 'Frames: " + std::to_string(declared) +
                            "': that many lines of " + std::to_string(C) + " values need at least " +
                            std::to_string(2 * C) + " bytes each, and " + std::to_string(bytes_left) +
                            " bytes are left");

    if (C == 0) {
      for (std::size_t i = data_begin; i < lines_.size(); ++i) {
        const std::string_view l = trim(lines_[i]);
        if (!l.empty())
          fail(static_cast<index_t>(i + 1),
               "expected no values (the skeleton has no channels), found " + quote(l));
      }
      out.motion.frame_time = frame_time;
      out.motion.data = Tensor<double, dynamic_shape<2>>({declared, 0});
      return;
    }

    // Pass 1: the data lines (non-blank), each exactly C values; nothing is allocated yet.
    index_t frames = 0;
    index_t last_line = static_cast<index_t>(data_begin);  // line number of the last data line
    for (std::size_t i = data_begin; i < lines_.size(); ++i) {
      const index_t n = count_tokens(lines_[i]);
      if (n == 0) continue;
      const index_t line = static_cast<index_t>(i + 1);
      ++frames;
      if (frames > declared && opt_.strict)
        fail(line, "expected " + std::to_string(declared) + " frames ('Frames: " + std::to_string(declared) +
                       "' on line " + std::to_string(frames_line) + "), found more: frame " +
                       std::to_string(frames) + " here");
      if (frames > opt_.max_frames)
        fail(line, "expected at most " + std::to_string(opt_.max_frames) +
                       " frames (BvhOptions::max_frames), found more data lines");
      if (n != C)
        fail(line, "expected " + std::to_string(C) + " values in frame " + std::to_string(frames) + ", found " +
                       std::to_string(n));
      last_line = line;
    }
    if (frames != declared) {
      if (opt_.strict)
        fail(eof_line(), "expected " + std::to_string(declared) + " frames ('Frames: " + std::to_string(declared) +
                             "' on line " + std::to_string(frames_line) + "), found " + std::to_string(frames) +
                             " at end of file");
      out.warnings.push_back(where(frames_line) + "'Frames: " + std::to_string(declared) + "' but the file has " +
                             std::to_string(frames) + " data lines (the last on line " +
                             std::to_string(last_line) + "); read " + std::to_string(frames) + " frames");
    }

    // Pass 2: the values.
    Tensor<double, dynamic_shape<2>> data({frames, C}, uninitialized);
    double* dst = data.data();
    index_t f = 0;
    for (std::size_t i = data_begin; i < lines_.size() && f < frames; ++i) {
      const std::string_view l = lines_[i];
      index_t k = 0;
      for_each_token(l, [&](std::string_view s) {
        if (!parse_double(s, dst[k]))
          fail(static_cast<index_t>(i + 1), "expected " + expected_number(s) + " (frame " + std::to_string(f + 1) + ", value " +
                                                std::to_string(k + 1) + " of " + std::to_string(C) + "), found " +
                                                quote(s));
        ++k;
      });
      if (k == 0) continue;
      dst += C;
      ++f;
    }
    out.motion.frame_time = frame_time;
    out.motion.data = std::move(data);
  }

  std::string source_;
  std::vector<std::string> warnings_;                        // the hierarchy's, before the motion's
  std::unordered_map<std::string, index_t> name_lines_;      // joint name -> line of its first use
  std::size_t spaced_names_ = 0, spaced_warning_ = 0;        // names with spaces; their one warning in warnings_
  BvhOptions opt_;
  std::vector<std::string_view> lines_;
  std::size_t li_ = 0;   // current line index
  std::size_t pos_ = 0;  // position in it
};

/// Appends v in %.{precision}g style (precision <= 0: the shortest text that reads back exactly).
inline void append_number(std::string& s, double v, int precision) {
  char buf[64];
  const auto r = precision <= 0 ? std::to_chars(buf, buf + sizeof buf, v)
                                : std::to_chars(buf, buf + sizeof buf, v, std::chars_format::general, precision);
  s.append(buf, r.ptr);
}

inline bool name_survives(const std::string& n) {
  if (n.empty() || is_space(n.front()) || is_space(n.back()) || n.back() == '{') return false;
  for (char c : n)
    if (c == '\n' || c == '\r') return false;
  return true;
}

}  // namespace bvh_detail

/// Parses BVH text; source_name prefixes every message ("SOURCE:LINE: ...").
inline BvhData parse_bvh(std::string_view text, std::string source_name, BvhOptions options = {}) {
  return bvh_detail::Reader(text, std::move(source_name), options).run();
}

/// Reads and parses a BVH file. io_error (with the OS reason) when it cannot be read.
inline BvhData read_bvh(const std::filesystem::path& path, BvhOptions options = {}) {
  std::FILE* f = std::fopen(path.string().c_str(), "rb");
  if (!f) throw io_error(path.string() + ": cannot open: " + bvh_detail::os_reason(errno));
  std::string text;
  char buf[1 << 16];
  while (true) {
    const std::size_t n = std::fread(buf, 1, sizeof buf, f);
    text.append(buf, n);
    if (n < sizeof buf) break;
    if (text.size() > options.max_bytes) {
      std::fclose(f);
      throw io_error(path.string() + ": more than " + std::to_string(options.max_bytes) +
                     " bytes (BvhOptions::max_bytes); not read further");
    }
  }
  if (std::ferror(f)) {
    const int err = errno;
    std::fclose(f);
    throw io_error(path.string() + ": cannot read: " + bvh_detail::os_reason(err));
  }
  std::fclose(f);
  return parse_bvh(text, path.string(), options);
}

/// The skeleton as every BVH reader plays it the same: a root's OFFSET zeroed on the axes its
/// position channels set. samor and Blender take a position channel as the joint's translation
/// (it replaces OFFSET); three.js's BVHLoader adds OFFSET to it. With a zero root OFFSET both
/// readings agree, and the motion is unchanged for samor (forward_kinematics gives the same
/// positions). Position channels below the root cannot be made to agree that way (OFFSET is
/// also the bone there): samor keeps them as the rig had them.
inline Skeleton portable_skeleton(Skeleton sk) {
  for (std::size_t j = 0; j < sk.parents.size(); ++j) {
    if (sk.parents[j] >= 0) continue;
    for (Channel c : sk.channels[j])
      if (!is_rotation(c)) sk.offsets[j][static_cast<std::size_t>(channel_axis(c))] = 0;
  }
  return sk;
}

/// BVH text of a skeleton and its motion. Joints are written depth-first (children in index
/// order), so a skeleton read from a file comes back in the same order; values use `precision`
/// significant digits (%.9g by default; <= 0: shortest exact). Throws samor::error for
/// what BVH cannot carry: a motion whose channel count differs from the skeleton's, a
/// non-finite value, a frame time that is not positive, a name that is empty, spans lines,
/// has surrounding whitespace or ends in '{'.
inline std::string format_bvh(const Skeleton& sk, const Motion& m, int precision = 9) {
  sk.validate();
  const index_t C = sk.channel_count(), T = m.frames();
  if (m.data.extents()[1] != C)
    throw error("samor::io::format_bvh: the motion has " + std::to_string(m.data.extents()[1]) +
                " channels per frame, the skeleton " + std::to_string(C));
  if (!(std::isfinite(m.frame_time) && m.frame_time > 0))
    throw error("samor::io::format_bvh: frame time must be positive and finite");
  if (precision > 17) precision = 17;
  const std::size_t J = sk.names.size();
  for (std::size_t j = 0; j < J; ++j) {
    if (!bvh_detail::name_survives(sk.names[j]))
      throw error("samor::io::format_bvh: joint " + std::to_string(j) + " has name " + bvh_detail::quote(sk.names[j]) +
                  ", which BVH cannot carry (empty, multi-line, surrounding whitespace or a trailing '{')");
    if (sk.channels[j].size() > static_cast<std::size_t>(bvh_max_channels_per_joint))
      throw error("samor::io::format_bvh: joint " + bvh_detail::quote(sk.names[j]) + " has more than 64 channels");
  }
  std::vector<std::vector<int>> kids(J);
  std::vector<std::vector<int>> sites(J);
  for (std::size_t j = 0; j < J; ++j)
    if (sk.parents[j] >= 0) kids[static_cast<std::size_t>(sk.parents[j])].push_back(static_cast<int>(j));
  for (std::size_t e = 0; e < sk.end_sites.size(); ++e)
    sites[static_cast<std::size_t>(sk.end_sites[e].parent)].push_back(static_cast<int>(e));
  // First End Site (list index) in each subtree: an End Site of j goes before child c when it
  // precedes every End Site under c, so the End Sites read back in list order.
  constexpr int none = std::numeric_limits<int>::max();
  std::vector<int> first_site(J, none);
  for (std::size_t j = J; j-- > 0;) {
    if (!sites[j].empty()) first_site[j] = std::min(first_site[j], sites[j].front());
    const int p = sk.parents[j];
    if (p >= 0) first_site[static_cast<std::size_t>(p)] = std::min(first_site[static_cast<std::size_t>(p)], first_site[j]);
  }

  std::string s;
  s.reserve(static_cast<std::size_t>(T * C) * 12 + J * 120 + 64);
  s += "HIERARCHY\n";
  std::vector<int> order;  // joints in file order
  order.reserve(J);
  auto indent = [&](std::size_t d) { s.append(std::min<std::size_t>(d, 32), '\t'); };  // cosmetic; capped
  auto put_offset = [&](const Vec3& v, std::size_t d) {
    indent(d);
    s += "OFFSET";
    for (double x : v) {
      if (!std::isfinite(x)) throw error("samor::io::format_bvh: a non-finite OFFSET");
      s += ' ';
      bvh_detail::append_number(s, x, precision);
    }
    s += '\n';
  };
  auto put_site = [&](int e, std::size_t d) {
    indent(d);
    s += "End Site\n";
    indent(d);
    s += "{\n";
    put_offset(sk.end_sites[static_cast<std::size_t>(e)].offset, d + 1);
    indent(d);
    s += "}\n";
  };
  // Iterative depth-first walk: (joint, next child index, next site index).
  struct Frame {
    int j;
    std::size_t child = 0, site = 0;
  };
  for (std::size_t r = 0; r < J; ++r) {
    if (sk.parents[r] >= 0) continue;
    std::vector<Frame> st;
    auto open = [&](int j) {
      const std::size_t d = st.size();
      indent(d);
      s += (d == 0 ? "ROOT " : "JOINT ");
      s += sk.names[static_cast<std::size_t>(j)];
      s += '\n';
      indent(d);
      s += "{\n";
      put_offset(sk.offsets[static_cast<std::size_t>(j)], d + 1);
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      indent(d + 1);
      s += "CHANNELS " + std::to_string(ch.size());
      for (Channel c : ch) {
        s += ' ';
        s += channel_name(c);
      }
      s += '\n';
      order.push_back(j);
      st.push_back(Frame{j});
    };
    open(static_cast<int>(r));
    while (!st.empty()) {
      Frame& fr = st.back();
      const auto& ks = kids[static_cast<std::size_t>(fr.j)];
      const auto& ss = sites[static_cast<std::size_t>(fr.j)];
      const std::size_t d = st.size();
      if (fr.child < ks.size()) {
        const int c = ks[fr.child];
        const int before = first_site[static_cast<std::size_t>(c)];
        while (before != none && fr.site < ss.size() && ss[fr.site] < before) put_site(ss[fr.site++], d);
        ++fr.child;
        open(c);  // invalidates fr
        continue;
      }
      while (fr.site < ss.size()) put_site(ss[fr.site++], d);
      st.pop_back();
      indent(d - 1);
      s += "}\n";
    }
  }
  s += "MOTION\nFrames: " + std::to_string(T) + "\nFrame Time: ";
  bvh_detail::append_number(s, m.frame_time, 0);
  s += '\n';
  // Column of each written channel.
  const auto first = sk.channel_offsets();
  std::vector<index_t> cols;
  cols.reserve(static_cast<std::size_t>(C));
  for (int j : order)
    for (std::size_t c = 0; c < sk.channels[static_cast<std::size_t>(j)].size(); ++c)
      cols.push_back(first[static_cast<std::size_t>(j)] + static_cast<index_t>(c));
  for (index_t t = 0; t < T; ++t) {
    const double* row = m.data.data() + t * C;
    for (index_t c = 0; c < C; ++c) {
      const double v = row[cols[static_cast<std::size_t>(c)]];
      if (!std::isfinite(v))
        throw error("samor::io::format_bvh: frame " + std::to_string(t) + ", channel " +
                    std::to_string(cols[static_cast<std::size_t>(c)]) + " is not finite");
      if (c) s += ' ';
      bvh_detail::append_number(s, v, precision);
    }
    s += '\n';
  }
  return s;
}

/// Writes format_bvh(sk, m) atomically: `<path>.tmp-<pid>` in the same directory, flushed
/// and synced, then renamed over path. On failure the temporary is removed, path is left as
/// it was, and io_error names path and the OS reason.
inline void write_bvh(const std::filesystem::path& path, const Skeleton& sk, const Motion& m, int precision = 9) {
  const std::string text = format_bvh(sk, m, precision);
  write_file_atomically(path, std::as_bytes(std::span(text)));
}

}  // namespace samor::io
// ---- end samor/io/bvh.hpp ----
// ---- begin samor/io/safetensors.hpp ----
// safetensors checkpoints (https://github.com/huggingface/safetensors): SafetensorsWriter
// collects named tensors and metadata and writes a file atomically; SafetensorsFile reads a
// whole file, validates all of it up front and copies tensors out by name.
//
// Layout: an 8-byte little-endian u64 N; N bytes of UTF-8 JSON mapping each tensor name to
// {"dtype", "shape", "data_offsets": [begin, end)} (offsets relative to the data section),
// plus an optional "__metadata__" string->string object; then the data section, the tensors'
// raw little-endian row-major bytes, which the ranges must tile exactly.

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <span>
#include <string>
#include <string_view>
#include <system_error>
#include <type_traits>
#include <utility>
#include <vector>


#include <nlohmann/json.hpp>


namespace samor::io {

/// Element types of the safetensors format (the subset samor knows by name).
enum class dtype { f32, f64, f16, bf16, i64, i32, i16, i8, u8, boolean };

/// The format's name of a dtype: "F32", "BF16", "BOOL" ...
constexpr std::string_view dtype_name(dtype t) noexcept {
  switch (t) {
    case dtype::f32: return "F32";
    case dtype::f64: return "F64";
    case dtype::f16: return "F16";
    case dtype::bf16: return "BF16";
    case dtype::i64: return "I64";
    case dtype::i32: return "I32";
    case dtype::i16: return "I16";
    case dtype::i8: return "I8";
    case dtype::u8: return "U8";
    case dtype::boolean: return "BOOL";
  }
  return "?";
}

/// Bytes per element of a dtype.
constexpr std::size_t dtype_size(dtype t) noexcept {
  switch (t) {
    case dtype::f64:
    case dtype::i64: return 8;
    case dtype::f32:
    case dtype::i32: return 4;
    case dtype::f16:
    case dtype::bf16:
    case dtype::i16: return 2;
    case dtype::i8:
    case dtype::u8:
    case dtype::boolean: return 1;
  }
  return 0;
}

/// The dtype named `name` ("F32" ...), or nothing for a name samor does not know.
constexpr std::optional<dtype> dtype_from_name(std::string_view name) noexcept {
  for (dtype t : {dtype::f32, dtype::f64, dtype::f16, dtype::bf16, dtype::i64, dtype::i32,
                  dtype::i16, dtype::i8, dtype::u8, dtype::boolean})
    if (dtype_name(t) == name) return t;
  return std::nullopt;
}

/// The dtype that stores C++ element type T: float, double, bool, and the signed 8/16/32/64-bit
/// and unsigned 8-bit integers (so samor::index_t is I64).
template <class T>
constexpr dtype dtype_of() noexcept {
  using U = std::remove_cv_t<T>;
  if constexpr (std::is_same_v<U, bool>) {
    return dtype::boolean;
  } else if constexpr (std::is_same_v<U, float>) {
    static_assert(sizeof(float) == 4 && std::numeric_limits<float>::is_iec559);
    return dtype::f32;
  } else if constexpr (std::is_same_v<U, double>) {
    static_assert(sizeof(double) == 8 && std::numeric_limits<double>::is_iec559);
    return dtype::f64;
  } else if constexpr (std::is_integral_v<U> && std::is_signed_v<U> && sizeof(U) == 8) {
    return dtype::i64;
  } else if constexpr (std::is_integral_v<U> && std::is_signed_v<U> && sizeof(U) == 4) {
    return dtype::i32;
  } else if constexpr (std::is_integral_v<U> && std::is_signed_v<U> && sizeof(U) == 2) {
    return dtype::i16;
  } else if constexpr (std::is_integral_v<U> && std::is_signed_v<U> && sizeof(U) == 1) {
    return dtype::i8;
  } else if constexpr (std::is_integral_v<U> && std::is_unsigned_v<U> && sizeof(U) == 1) {
    return dtype::u8;
  } else {
    static_assert(sizeof(U) == 0,
                  "samor::io::dtype_of: no safetensors dtype for this element type (use float, "
                  "double, bool, int8/16/32/64 or uint8)");
    return dtype::u8;
  }
}

/// Where a tensor lies in a file and what it holds.
struct TensorInfo {
  io::dtype dtype;
  std::vector<index_t> shape;
  std::uint64_t begin = 0;  ///< first byte, relative to the data section
  std::uint64_t end = 0;    ///< one past the last byte
  /// Number of elements (product of shape).
  index_t size() const noexcept {
    index_t n = 1;
    for (index_t e : shape) n *= e;  // cannot overflow: open() bounds the product
    return n;
  }
};

namespace detail {

/// "(2, 3)" text of a runtime shape, "(3,)" at rank 1 and "()" at rank 0 (like shape_string).
inline std::string shape_text(std::span<const index_t> shape) {
  std::string s = "(";
  for (std::size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(shape[i]);
  }
  if (shape.size() == 1) s += ",";
  return s + ")";
}

/// Copies n elements of `size` bytes from host order to little-endian (or back: the same
/// operation). A plain memcpy on little-endian hosts.
inline void copy_swap_le(std::byte* dst, const std::byte* src, std::size_t n, std::size_t size) {
  if (n == 0) return;
  if constexpr (std::endian::native == std::endian::little) {
    std::memcpy(dst, src, n * size);
  } else {
    for (std::size_t i = 0; i < n; ++i)
      for (std::size_t b = 0; b < size; ++b) dst[i * size + b] = src[i * size + size - 1 - b];
  }
}

/// Calls f(offset) with the element offset (in elements, via strides) of every element of
/// extents e in row-major order.
template <std::size_t R, class F>
void for_each_offset(const extents_t<R>& e, const extents_t<R>& strides, F&& f) {
  const index_t n = product(e);
  extents_t<R> idx{};
  index_t off = 0;
  for (index_t lin = 0; lin < n; ++lin) {
    f(off);
    for (std::size_t d = R; d-- > 0;) {
      off += strides[d];
      if (++idx[d] < e[d]) break;
      off -= strides[d] * idx[d];
      idx[d] = 0;
    }
  }
}

/// Tensor data as little-endian bytes in row-major order; strided views are gathered.
template <class T, std::size_t R>
std::vector<std::byte> to_le_bytes(const T* data, const extents_t<R>& e, const extents_t<R>& strides,
                                   bool contiguous) {
  const std::size_t n = static_cast<std::size_t>(product(e));
  std::vector<std::byte> out(n * sizeof(T));
  if (n == 0) return out;
  if (contiguous) {
    copy_swap_le(out.data(), reinterpret_cast<const std::byte*>(data), n, sizeof(T));
  } else {
    std::byte* p = out.data();
    for_each_offset(e, strides, [&](index_t off) {
      copy_swap_le(p, reinterpret_cast<const std::byte*>(data + off), 1, sizeof(T));
      p += sizeof(T);
    });
  }
  return out;
}

/// Throws samor::error when s is not valid UTF-8 (the header is JSON text).
inline void require_utf8(const std::string& s, const char* what) {
  try {
    (void)nlohmann::json(s).dump();
  } catch (const nlohmann::json::exception&) {
    throw error(std::string("samor::io::SafetensorsWriter: ") + what + " is not valid UTF-8");
  }
}

/// A 64-bit hash of byte strings fed in order (8-byte words, multiply and xor-shift mixing):
/// detects corruption (flipped, lost or moved bytes), not a forger who recomputes it.
class ContentHasher {
 public:
  void add(std::span<const std::byte> b) {
    std::size_t i = 0;
    for (; i + 8 <= b.size(); i += 8) {
      std::uint64_t w;
      std::memcpy(&w, b.data() + i, 8);
      if constexpr (std::endian::native == std::endian::big) w = byteswap64(w);
      mix(w);
    }
    std::uint64_t tail = 0;
    for (std::size_t k = 0; i + k < b.size(); ++k) tail |= std::uint64_t(std::to_integer<unsigned>(b[i + k])) << (8 * k);
    mix(tail ^ (std::uint64_t(b.size() & 7) << 56));
    mix(b.size());  // lengths delimit the strings
  }
  void add(std::string_view s) { add(std::as_bytes(std::span<const char>(s.data(), s.size()))); }
  std::uint64_t value() const {
    std::uint64_t h = h_;
    h ^= h >> 33;
    h *= 0xff51afd7ed558ccdULL;
    h ^= h >> 33;
    return h;
  }
  std::string hex() const {
    char out[20];
    std::snprintf(out, sizeof out, "%016llx", static_cast<unsigned long long>(value()));
    return std::string("h64:") + out;
  }

 private:
  static std::uint64_t byteswap64(std::uint64_t v) {
    std::uint64_t r = 0;
    for (int k = 0; k < 8; ++k) r |= ((v >> (8 * k)) & 0xff) << (8 * (7 - k));
    return r;
  }
  void mix(std::uint64_t w) {
    h_ = (h_ ^ w) * 0x9e3779b97f4a7c15ULL;
    h_ ^= h_ >> 29;
  }
  std::uint64_t h_ = 0x243f6a8885a308d3ULL;
};

/// One tensor as content_hash_of sees it.
struct HashedTensor {
  const std::string& name;
  dtype type;
  const std::vector<index_t>& shape;
  std::span<const std::byte> bytes;
};

}  // namespace detail

/// The metadata key under which samor's checkpoints record their content hash (see
/// SafetensorsWriter::content_hash).
inline constexpr const char* content_hash_key = "samor.content_hash";

namespace detail {
/// The hash of n tensors (tensor(i) -> HashedTensor, in order) and every metadata entry but the
/// hash's own: what SafetensorsWriter and SafetensorsFile both compute.
template <class TensorAt>
std::string content_hash_of(std::size_t n, TensorAt tensor, const std::map<std::string, std::string>& metadata) {
  ContentHasher h;
  for (std::size_t i = 0; i < n; ++i) {
    const HashedTensor t = tensor(i);
    h.add(t.name);
    h.add(dtype_name(t.type));
    for (auto d : t.shape) h.add(std::to_string(d));
    h.add(t.bytes);
  }
  for (const auto& [k, v] : metadata)
    if (k != content_hash_key) {
      h.add(k);
      h.add(v);
    }
  return h.hex();
}
}  // namespace detail

/// Collects named tensors (copied at add()) and string metadata, then writes one safetensors
/// file. The output bytes depend only on what was added and in which order.
class SafetensorsWriter {
 public:
  /// Adds a tensor or view of any rank under a unique, non-empty name (not "__metadata__").
  /// The elements are copied now; a strided view is written contiguously (row-major).
  template <strided_tensor X>
  void add(std::string name, const X& t) {  // t: any shape
    using T = typename std::remove_cvref_t<X>::value_type;
    const auto e = t.extents();
    add_entry(std::move(name), dtype_of<T>(), std::vector<index_t>(e.begin(), e.end()),
              detail::to_le_bytes<T>(t.data(), e, t.strides(), t.is_contiguous()));
  }

  /// Adds the elements of t (in row-major order) under another shape with the same
  /// element count: for flat buffers (parameter lists) whose rank is only known at run time.
  template <strided_tensor X>
  void add_with_shape(std::string name, const X& t, const std::vector<index_t>& shape) {
    using T = typename std::remove_cvref_t<X>::value_type;
    index_t n = 1;
    for (auto d : shape) {
      if (d < 0) throw error("samor::io::SafetensorsWriter::add_with_shape: negative extent for '" + name + "'");
      n *= d;
    }
    if (n != t.size())
      throw error("samor::io::SafetensorsWriter::add_with_shape: " + std::to_string(t.size()) +
                  " elements cannot take the given shape for '" + name + "'");
    const auto e = t.extents();
    add_entry(std::move(name), dtype_of<T>(), shape, detail::to_le_bytes<T>(t.data(), e, t.strides(), t.is_contiguous()));
  }

  /// Sets a "__metadata__" entry (a later call with the same key replaces the value).
  void set_metadata(std::string key, std::string value) {
    detail::require_utf8(key, "metadata key");
    detail::require_utf8(value, "metadata value");
    metadata_[std::move(key)] = std::move(value);
  }

  /// Number of tensors added.
  std::size_t size() const noexcept { return entries_.size(); }

  /// A hash of everything the file will hold but the content_hash_key entry: every tensor's
  /// name, dtype, shape and bytes in order, and every other metadata entry.
  /// SafetensorsFile::content_hash computes the same from a file.
  std::string content_hash() const {
    return detail::content_hash_of(entries_.size(), [&](std::size_t i) {
      const Entry& e = entries_[i];
      return detail::HashedTensor{e.name, e.type, e.shape, std::span<const std::byte>(e.bytes)};
    }, metadata_);
  }

  /// The JSON header, space-padded to a multiple of 8 bytes: "__metadata__" first (keys
  /// sorted) when there is any, then the tensors in the order they were added.
  std::string header() const {
    nlohmann::ordered_json h = nlohmann::ordered_json::object();
    if (!metadata_.empty()) {
      nlohmann::ordered_json m = nlohmann::ordered_json::object();
      for (const auto& [k, v] : metadata_) m[k] = v;
      h["__metadata__"] = std::move(m);
    }
    std::uint64_t offset = 0;
    for (const auto& e : entries_) {
      nlohmann::ordered_json t = nlohmann::ordered_json::object();
      t["dtype"] = std::string(dtype_name(e.type));
      t["shape"] = e.shape;
      t["data_offsets"] = {offset, offset + e.bytes.size()};
      offset += e.bytes.size();
      h[e.name] = std::move(t);
    }
    std::string text = h.dump();
    text.append((8 - text.size() % 8) % 8, ' ');
    return text;
  }

  /// Writes the file atomically: `<path>.tmp-<pid>` in the same directory, flushed and fsynced,
  /// then renamed over path. On failure the temporary is removed, path is left as it was, and
  /// io_error names path and the OS reason.
  void write(const std::filesystem::path& path) const {
    const std::string head = header();
    std::byte len[8];
    const std::uint64_t n = head.size();
    for (int i = 0; i < 8; ++i) len[i] = static_cast<std::byte>((n >> (8 * i)) & 0xff);

    std::vector<std::span<const std::byte>> pieces = {std::span<const std::byte>(len, sizeof len),
                                                      std::as_bytes(std::span(head))};
    for (const auto& e : entries_) pieces.emplace_back(e.bytes);
    write_file_atomically(path, pieces);
  }

 private:
  void add_entry(std::string name, dtype t, std::vector<index_t> shape, std::vector<std::byte> bytes) {
    if (name.empty()) throw error("samor::io::SafetensorsWriter::add: empty tensor name");
    if (name == "__metadata__")
      throw error("samor::io::SafetensorsWriter::add: '__metadata__' is reserved and cannot name a tensor");
    if (index_.count(name))
      throw error("samor::io::SafetensorsWriter::add: duplicate tensor name '" + name + "'");
    detail::require_utf8(name, "tensor name");
    index_.insert(name);
    entries_.push_back(Entry{std::move(name), t, std::move(shape), std::move(bytes)});
  }

  struct Entry {
    std::string name;
    dtype type;
    std::vector<index_t> shape;
    std::vector<std::byte> bytes;  // little-endian, row-major
  };

  std::vector<Entry> entries_;
  std::set<std::string, std::less<>> index_;
  std::map<std::string, std::string> metadata_;
};

/// A safetensors file read completely into memory and validated up front by open(): after
/// open() succeeds, every tensor can be read; nothing is ever half-loaded.
class SafetensorsFile {
 public:
  /// Header lengths above this are refused as corrupt (the reference implementation's limit).
  static constexpr std::uint64_t max_header_size = 100'000'000;
  /// Files above this are refused before they are read (a model of 4 G float parameters).
  static constexpr std::uint64_t max_file_size = std::uint64_t(16) << 30;

  /// Reads and validates path. Throws io_error "<path>: <what is wrong>[ (tensor '<name>')]".
  static SafetensorsFile open(const std::filesystem::path& path) {
    SafetensorsFile file;
    file.path_ = path.string();
    file.bytes_ = read_all(path);
    file.parse();
    return file;
  }

  /// The same for bytes already in memory; `name` stands for the path in messages.
  static SafetensorsFile from_bytes(std::vector<std::byte> bytes, std::string name) {
    SafetensorsFile file;
    file.path_ = std::move(name);
    file.bytes_ = std::move(bytes);
    file.parse();
    return file;
  }

  /// Tensor names in the order of the header (for files samor writes: the order of add()).
  const std::vector<std::string>& names() const noexcept { return names_; }
  /// True when a tensor of that name exists ("__metadata__" is never a tensor).
  bool has(std::string_view name) const { return index_.find(name) != index_.end(); }
  /// dtype, shape and byte range of a tensor; io_error when there is none of that name.
  const TensorInfo& info(std::string_view name) const { return infos_[find(name)]; }
  /// The "__metadata__" entries (empty when the file has none).
  const std::map<std::string, std::string>& metadata() const noexcept { return metadata_; }
  /// Size of the data section in bytes.
  std::uint64_t data_size() const noexcept { return bytes_.size() - data_start_; }
  /// SafetensorsWriter::content_hash of what this file holds (tensors in header order).
  std::string content_hash() const {
    return detail::content_hash_of(names_.size(), [&](std::size_t i) {
      return detail::HashedTensor{names_[i], infos_[i].dtype, infos_[i].shape, raw(names_[i])};
    }, metadata_);
  }
  /// The raw little-endian bytes of a tensor (for dtypes with no C++ element type: F16, BF16).
  std::span<const std::byte> raw(std::string_view name) const {
    const TensorInfo& i = info(name);
    return {bytes_.data() + data_start_ + i.begin, static_cast<std::size_t>(i.end - i.begin)};
  }

  /// Copies tensor `name` into dst, whose extents must equal the stored shape and whose element
  /// type must be the stored dtype; otherwise io_error, and dst is left unchanged.
  template <class T, class S>
  void read_into(std::string_view name, Tensor<T, S>& dst) const {  // dst: the stored shape
    copy_out(name, dst.data(), dst.extents(), dst.strides());
  }
  /// The same into a (possibly strided) mutable view, e.g. a parameter inside an arena.
  template <class T, class S>
  void read_into(std::string_view name, TensorView<T, S> dst) const {  // dst: the stored shape
    static_assert(!std::is_const_v<T>, "samor::io::SafetensorsFile::read_into: the view is const");
    copy_out(name, dst.data(), dst.extents(), dst.strides());
  }

  /// Tensor `name` as a new tensor; R must be its rank and T its dtype's element type.
  template <class T, std::size_t R>
  DTensor<T, R> read(std::string_view name) const {  // returns: the stored shape
    const std::size_t i = find(name);
    const TensorInfo& inf = infos_[i];
    check_dtype<T>(i);
    if (inf.shape.size() != R)
      throw io_error(path_ + ": shape mismatch: asked for rank " + std::to_string(R) + ", found shape " +
                     detail::shape_text(inf.shape) + " of rank " + std::to_string(inf.shape.size()) +
                     tensor_suffix(names_[i]));
    extents_t<R> e{};
    std::copy(inf.shape.begin(), inf.shape.end(), e.begin());
    DTensor<T, R> out(e);
    copy_out(name, out.data(), out.extents(), out.strides());
    return out;
  }

 private:
  SafetensorsFile() = default;

  static std::string tensor_suffix(const std::string& name) { return " (tensor '" + name + "')"; }

  [[noreturn]] void fail(const std::string& what, const std::string& tensor = {}) const {
    throw io_error(path_ + ": " + what + (tensor.empty() ? std::string() : tensor_suffix(tensor)));
  }

  static std::vector<std::byte> read_all(const std::filesystem::path& path) {
    // Only a regular file of bounded size: /dev/zero or a FIFO would be read without end.
    std::error_code ec;
    const auto st = std::filesystem::status(path, ec);
    if (!ec && std::filesystem::exists(st) && !std::filesystem::is_regular_file(st))
      throw io_error(path.string() + ": not a regular file");
    if (!ec && std::filesystem::is_regular_file(st)) {
      const auto size = std::filesystem::file_size(path, ec);
      if (!ec && size > max_file_size)
        throw io_error(path.string() + ": " + std::to_string(size) + " bytes, more than the limit of " +
                       std::to_string(max_file_size) + " bytes for a safetensors file");
    }
    std::FILE* f = std::fopen(path.string().c_str(), "rb");
    if (!f) throw io_error(path.string() + ": cannot open: " + detail::os_reason(errno));
    std::vector<std::byte> out;
    std::size_t used = 0;
    out.resize(1 << 16);
    for (;;) {
      const std::size_t got = std::fread(out.data() + used, 1, out.size() - used, f);
      used += got;
      if (used < out.size()) {
        if (std::ferror(f)) {
          const int err = errno;
          std::fclose(f);
          throw io_error(path.string() + ": cannot read: " + detail::os_reason(err));
        }
        if (std::feof(f)) break;
      } else {
        if (out.size() > max_file_size) {
          std::fclose(f);
          throw io_error(path.string() + ": more than the limit of " + std::to_string(max_file_size) +
                         " bytes for a safetensors file");
        }
        out.resize(out.size() * 2);
      }
    }
    std::fclose(f);
    out.resize(used);
    return out;
  }

  void parse() {
    const std::uint64_t file_size = bytes_.size();
    if (file_size < 8)
      fail("file is " + std::to_string(file_size) + " bytes, shorter than the 8-byte header length");
    std::uint64_t n = 0;
    for (int i = 0; i < 8; ++i) n |= std::uint64_t(std::to_integer<unsigned>(bytes_[i])) << (8 * i);
    if (n > max_header_size)
      fail("header length " + std::to_string(n) + " is larger than the limit of " +
           std::to_string(max_header_size) + " bytes");
    if (n > file_size - 8)
      fail("header length " + std::to_string(n) + " runs past the end of the file (" +
           std::to_string(file_size) + " bytes)");
    data_start_ = 8 + n;
    const std::uint64_t data_size = file_size - data_start_;
    const char* text = reinterpret_cast<const char*>(bytes_.data() + 8);

    // Parse, keeping the header's order and refusing duplicate keys at any level.
    std::vector<std::set<std::string>> keys;
    std::string duplicate;
    nlohmann::ordered_json::parser_callback_t on_event =
        [&](int, nlohmann::ordered_json::parse_event_t ev, nlohmann::ordered_json& parsed) {
          using E = nlohmann::ordered_json::parse_event_t;
          if (ev == E::object_start) keys.emplace_back();
          if (ev == E::object_end && !keys.empty()) keys.pop_back();
          if (ev == E::key && !keys.empty() && !keys.back().insert(parsed.get<std::string>()).second &&
              duplicate.empty())
            duplicate = parsed.get<std::string>();
          return true;
        };
    nlohmann::ordered_json h;
    try {
      h = nlohmann::ordered_json::parse(text, text + n, on_event);
    } catch (const nlohmann::json::exception& e) {
      fail(std::string("header is not valid JSON: ") + e.what());
    }
    if (!duplicate.empty()) fail("header has the key '" + duplicate + "' twice");
    if (!h.is_object()) fail("header is not a JSON object");

    struct Range {
      std::uint64_t begin, end;
      std::size_t index;
    };
    std::vector<Range> ranges;
    for (const auto& [name, v] : h.items()) {
      if (name == "__metadata__") {
        if (!v.is_object()) fail("'__metadata__' is not an object of strings");
        for (const auto& [k, s] : v.items()) {
          if (!s.is_string()) fail("'__metadata__' entry '" + k + "' is not a string");
          metadata_[k] = s.get<std::string>();
        }
        continue;
      }
      if (!v.is_object()) fail("entry is not an object", name);
      const auto dt = v.find("dtype");
      const auto sh = v.find("shape");
      const auto off = v.find("data_offsets");
      if (dt == v.end()) fail("entry has no 'dtype'", name);
      if (sh == v.end()) fail("entry has no 'shape'", name);
      if (off == v.end()) fail("entry has no 'data_offsets'", name);
      if (!dt->is_string()) fail("'dtype' is not a string", name);
      const auto type = dtype_from_name(dt->get<std::string>());
      if (!type) fail("unknown dtype \"" + dt->get<std::string>() + "\"", name);

      TensorInfo info{*type, {}, 0, 0};
      if (!sh->is_array()) fail("'shape' is not an array", name);
      // count: product of the non-zero extents, bounded so that every product of extents and
      // every byte count below fits (also for empty tensors).
      const std::uint64_t esize = dtype_size(*type);
      const std::uint64_t limit = static_cast<std::uint64_t>(std::numeric_limits<index_t>::max()) / esize;
      std::uint64_t count = 1;
      bool empty = false;
      for (const auto& x : *sh) {
        if (x.is_number_integer() && !x.is_number_unsigned())
          fail("'shape' has a negative extent " + x.dump(), name);
        if (!x.is_number_unsigned()) fail("'shape' has a non-integer extent " + x.dump(), name);
        const std::uint64_t ext = x.get<std::uint64_t>();
        if (ext == 0) {
          empty = true;
        } else if (ext > limit / count) {
          fail("shape " + sh->dump() + " has too many elements", name);
        } else {
          count *= ext;
        }
        info.shape.push_back(static_cast<index_t>(ext));
      }
      const std::uint64_t nbytes = empty ? 0 : count * esize;

      if (!off->is_array() || off->size() != 2 || !(*off)[0].is_number_unsigned() ||
          !(*off)[1].is_number_unsigned())
        fail("'data_offsets' is not [begin, end] with non-negative integers: " + off->dump(), name);
      info.begin = (*off)[0].get<std::uint64_t>();
      info.end = (*off)[1].get<std::uint64_t>();
      if (info.begin > info.end)
        fail("'data_offsets' " + off->dump() + " has begin after end", name);
      if (info.end > data_size)
        fail("'data_offsets' " + off->dump() + " end beyond the data section of " +
                 std::to_string(data_size) + " bytes",
             name);
      if (info.end - info.begin != nbytes)
        fail("size mismatch: 'data_offsets' " + off->dump() + " hold " +
                 std::to_string(info.end - info.begin) + " bytes, shape " + detail::shape_text(info.shape) +
                 " of " + std::string(dtype_name(*type)) + " needs " + std::to_string(nbytes),
             name);
      ranges.push_back({info.begin, info.end, names_.size()});
      index_.emplace(name, names_.size());
      names_.push_back(name);
      infos_.push_back(std::move(info));
    }

    // The ranges must tile [0, data_size) exactly: no overlap, no gap.
    std::sort(ranges.begin(), ranges.end(), [](const Range& a, const Range& b) {
      return a.begin != b.begin ? a.begin < b.begin : a.end < b.end;
    });
    std::uint64_t cursor = 0;
    std::size_t prev = names_.size();
    for (const Range& r : ranges) {
      if (r.begin < cursor)
        fail("data overlaps tensor '" + names_[prev] + "' (bytes [" + std::to_string(r.begin) + ", " +
                 std::to_string(r.end) + ") vs. up to " + std::to_string(cursor) + ")",
             names_[r.index]);
      if (r.begin > cursor)
        fail("gap in the data section: bytes [" + std::to_string(cursor) + ", " + std::to_string(r.begin) +
                 ") belong to no tensor",
             names_[r.index]);
      cursor = r.end;
      prev = r.index;
    }
    if (cursor != data_size)
      fail("gap in the data section: bytes [" + std::to_string(cursor) + ", " + std::to_string(data_size) +
           ") at the end belong to no tensor");
  }

  std::size_t find(std::string_view name) const {
    const auto it = index_.find(name);
    if (it == index_.end()) fail("no tensor named '" + std::string(name) + "'");
    return it->second;
  }

  template <class T>
  void check_dtype(std::size_t i) const {
    constexpr dtype want = dtype_of<T>();
    if (infos_[i].dtype != want)
      fail("dtype mismatch: expected " + std::string(dtype_name(want)) + ", found " +
               std::string(dtype_name(infos_[i].dtype)),
           names_[i]);
  }

  template <class T, std::size_t R>
  void copy_out(std::string_view name, T* dst, const extents_t<R>& e, const extents_t<R>& strides) const {
    const std::size_t i = find(name);
    const TensorInfo& inf = infos_[i];
    check_dtype<T>(i);
    if (!std::equal(inf.shape.begin(), inf.shape.end(), e.begin(), e.end()))
      fail("shape mismatch: expected " + shape_string(e) + ", found " + detail::shape_text(inf.shape), names_[i]);
    const std::byte* src = bytes_.data() + data_start_ + inf.begin;
    const std::size_t n = static_cast<std::size_t>(product(e));
    if (n == 0) return;
    bool contiguous = true;
    {
      index_t expect = 1;
      for (std::size_t d = R; d-- > 0;) {
        if (e[d] != 1 && strides[d] != expect) contiguous = false;
        expect *= e[d];
      }
    }
    if (contiguous) {
      detail::copy_swap_le(reinterpret_cast<std::byte*>(dst), src, n, sizeof(T));
    } else {
      detail::for_each_offset(e, strides, [&](index_t off) {
        detail::copy_swap_le(reinterpret_cast<std::byte*>(dst + off), src, 1, sizeof(T));
        src += sizeof(T);
      });
    }
  }

  std::string path_;
  std::vector<std::byte> bytes_;  // the whole file
  std::uint64_t data_start_ = 0;  // 8 + header length
  std::vector<std::string> names_;
  std::vector<TensorInfo> infos_;  // parallel to names_
  std::map<std::string, std::size_t, std::less<>> index_;
  std::map<std::string, std::string> metadata_;
};

}  // namespace samor::io

// ---- end samor/io/safetensors.hpp ----
// ---- begin samor/io/checkpoint.hpp ----
// Training checkpoints on top of safetensors: parameters ("param.<name>"), Adam
// moments ("adam.m.<name>", "adam.v.<name>"), and in the metadata the step, the
// optimizer's step count, named RNG states and the caller's own entries (model
// configuration, normalization statistics ...), and a content hash of all of it. Loading
// checks the hash, every name, dtype and shape and that every value is finite before
// anything is copied, so a corrupt or mismatched file leaves the model untouched.

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <string>
#include <vector>


namespace samor::io {

/// What a checkpoint holds besides tensors.
struct TrainingState {
  long long step = 0;                                  // the caller's step counter
  std::map<std::string, Rng::state_type> rngs;        // named generator states
  std::map<std::string, std::string> metadata;        // free-form (config, statistics ...)
};

namespace detail {

inline std::string rng_to_string(const Rng::state_type& s) {
  char buf[4 * 17 + 4];
  std::snprintf(buf, sizeof buf, "%016llx,%016llx,%016llx,%016llx", static_cast<unsigned long long>(s[0]),
                static_cast<unsigned long long>(s[1]), static_cast<unsigned long long>(s[2]),
                static_cast<unsigned long long>(s[3]));
  return buf;
}
inline Rng::state_type rng_from_string(const std::string& text, const std::string& where) {
  Rng::state_type s{};
  std::size_t pos = 0;
  for (int i = 0; i < 4; ++i) {
    const std::size_t end = i < 3 ? text.find(',', pos) : text.size();
    if (end == std::string::npos || end - pos != 16)
      throw io_error(where + ": malformed RNG state '" + text + "'");
    unsigned long long v = 0;
    for (std::size_t k = pos; k < end; ++k) {
      const char c = text[k];
      const int d = c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : -1;
      if (d < 0) throw io_error(where + ": malformed RNG state '" + text + "'");
      v = v * 16 + static_cast<unsigned long long>(d);
    }
    s[static_cast<std::size_t>(i)] = v;
    pos = end + 1;
  }
  return s;
}
inline long long int_from_string(const std::string& text, const std::string& where) {
  if (text.empty()) throw io_error(where + ": empty integer");
  std::size_t used = 0;
  long long v = 0;
  try {
    v = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != text.size()) throw io_error(where + ": '" + text + "' is not an integer");
  return v;
}

template <class T>
void add_flat(SafetensorsWriter& w, const std::string& name, const T* data, const std::vector<index_t>& shape) {
  index_t n = 1;
  for (auto e : shape) n *= e;
  TensorView<const T, dynamic_shape<1>> flat(data, {n});
  // safetensors wants the real shape: write flat bytes under the given shape.
  w.add_with_shape(name, flat, shape);
}

}  // namespace detail

/// Writes parameters, optional Adam state, the training state and optional buffers
/// (non-trained state such as EMA codebooks, stored as "buffer.NAME") to path (atomically).
template <class T>
void save_checkpoint(const std::filesystem::path& path, const std::vector<nn::ParamRef<T>>& params,
                     const optim::Adam<T>* adam, const TrainingState& state,
                     const std::vector<nn::ParamRef<T>>& buffers = {}) {
  SafetensorsWriter w;
  for (const auto& p : params) detail::add_flat(w, "param." + p.name, p.value, p.shape);
  for (const auto& b : buffers) detail::add_flat(w, "buffer." + b.name, b.value, b.shape);
  if (adam && adam->state_size() > 0) {
    auto& a = const_cast<optim::Adam<T>&>(*adam);
    if (a.state_size() != params.size())
      throw error("samor::io::save_checkpoint: optimizer state for " + std::to_string(a.state_size()) +
                  " parameters, given " + std::to_string(params.size()));
    for (std::size_t i = 0; i < params.size(); ++i) {
      detail::add_flat(w, "adam.m." + params[i].name, a.first_moment(i).data(), params[i].shape);
      detail::add_flat(w, "adam.v." + params[i].name, a.second_moment(i).data(), params[i].shape);
    }
    w.set_metadata("samor.adam.steps", std::to_string(a.steps()));
  }
  w.set_metadata("samor.format", "samor-checkpoint-2");
  w.set_metadata("samor.step", std::to_string(state.step));
  for (const auto& [name, s] : state.rngs) w.set_metadata("samor.rng." + name, detail::rng_to_string(s));
  for (const auto& [k, v] : state.metadata) {
    if (k.rfind("samor.", 0) == 0)
      throw error("samor::io::save_checkpoint: metadata key '" + k + "' uses the reserved prefix 'samor.'");
    w.set_metadata(k, v);
  }
  w.set_metadata(content_hash_key, w.content_hash());
  w.write(path);
}

/// Throws samor::error unless the checkpoint carries optimizer state: a model in its shipped
/// form (weights only) cannot continue a training run exactly. `who` prefixes the message.
inline void require_training_state(const SafetensorsFile& f, const std::string& where, const std::string& who) {
  if (!f.metadata().count("samor.adam.steps"))
    throw error(who + ": " + where + " holds weights only (a shipped model, no optimizer state); training cannot resume "
                "from it: start a new run");
}

/// Reads a checkpoint into params (and adam and buffers when given). Every tensor is
/// checked first; on any mismatch io_error names it and nothing is modified.
template <class T>
TrainingState load_checkpoint(const std::filesystem::path& path, const std::vector<nn::ParamRef<T>>& params,
                              optim::Adam<T>* adam, const std::vector<nn::ParamRef<T>>& buffers = {}) {
  const auto f = SafetensorsFile::open(path);
  const std::string where = path.string();
  const auto& meta = f.metadata();
  auto meta_at = [&](const std::string& key) -> const std::string& {
    const auto it = meta.find(key);
    if (it == meta.end()) throw io_error(where + ": missing metadata '" + key + "' (not a samor checkpoint?)");
    return it->second;
  };
  // Format 2 records a content hash of everything in the file; format 1 (before 2026-12-18)
  // has none and is still read.
  const std::string& format = meta_at("samor.format");
  if (format != "samor-checkpoint-1" && format != "samor-checkpoint-2")
    throw io_error(where + ": unknown checkpoint format '" + format + "'");
  if (format == "samor-checkpoint-2") {
    const std::string& recorded = meta_at(content_hash_key);
    if (const std::string computed = f.content_hash(); recorded != computed)
      throw io_error(where + ": the content does not match its recorded hash (" + recorded + ", computed " + computed +
                     "): the file is corrupt");
  }
  auto check = [&](const std::string& name, const std::vector<index_t>& shape) {
    if (!f.has(name)) throw io_error(where + ": missing tensor '" + name + "'");
    const auto& info = f.info(name);
    if (info.dtype != dtype_of<T>())
      throw io_error(where + ": dtype mismatch: expected " + std::string(dtype_name(dtype_of<T>())) + ", found " +
                     std::string(dtype_name(info.dtype)) + " (tensor '" + name + "')");
    if (info.shape != shape) {
      std::string a = "(", b = "(";
      for (auto e : shape) a += std::to_string(e) + ",";
      for (auto e : info.shape) b += std::to_string(e) + ",";
      throw io_error(where + ": shape mismatch: expected " + a + ") found " + b + ") (tensor '" + name + "')");
    }
  };
  for (const auto& p : params) check("param." + p.name, p.shape);
  for (const auto& b : buffers) check("buffer." + b.name, b.shape);
  const bool with_adam = adam && meta.count("samor.adam.steps");
  if (with_adam)
    for (const auto& p : params) {
      check("adam.m." + p.name, p.shape);
      check("adam.v." + p.name, p.shape);
    }
  TrainingState st;
  st.step = detail::int_from_string(meta_at("samor.step"), where + ": samor.step");
  const long long adam_steps = with_adam ? detail::int_from_string(meta_at("samor.adam.steps"), where) : 0;
  for (const auto& [k, v] : meta) {
    if (k.rfind("samor.rng.", 0) == 0) st.rngs[k.substr(10)] = detail::rng_from_string(v, where);
    else if (k.rfind("samor.", 0) != 0) st.metadata[k] = v;
  }
  // Every value finite: a NaN or infinite weight would poison every output without a word.
  auto check_finite = [&](const std::string& name, index_t n) {
    const auto bytes = f.raw(name);
    for (index_t i = 0; i < n; ++i) {
      T v;
      std::memcpy(&v, bytes.data() + sizeof(T) * static_cast<std::size_t>(i), sizeof(T));
      if (!std::isfinite(v))
        throw io_error(where + ": tensor '" + name + "' holds " + (std::isnan(v) ? "NaN" : "an infinite value") +
                       " at element " + std::to_string(i));
    }
  };
  for (const auto& p : params) check_finite("param." + p.name, p.size);
  for (const auto& b : buffers) check_finite("buffer." + b.name, b.size);
  if (with_adam)
    for (const auto& p : params) {
      check_finite("adam.m." + p.name, p.size);
      check_finite("adam.v." + p.name, p.size);
    }
  // Everything is valid: copy.
  auto copy = [&](const std::string& name, T* dst, index_t n) {
    const auto bytes = f.raw(name);
    if (n) std::memcpy(dst, bytes.data(), sizeof(T) * static_cast<std::size_t>(n));
  };
  for (const auto& p : params) copy("param." + p.name, p.value, p.size);
  for (const auto& b : buffers) copy("buffer." + b.name, b.value, b.size);
  if (with_adam) {
    adam->ensure_state(params);
    for (std::size_t i = 0; i < params.size(); ++i) {
      copy("adam.m." + params[i].name, adam->first_moment(i).data(), params[i].size);
      copy("adam.v." + params[i].name, adam->second_moment(i).data(), params[i].size);
    }
    adam->set_steps(adam_steps);
  }
  return st;
}

}  // namespace samor::io
// ---- end samor/io/checkpoint.hpp ----
// ---- begin samor/io/render.hpp ----
// Stick-figure rendering of a motion: render_strip draws evenly spaced frames of a pose
// sequence side by side (orthographic side, three-quarter, front or top view), each panel
// centred on the root's floor position and all panels at one scale fitted to the motion,
// with a floor line and floor grid dots (so foot sliding shows), anti-aliased bones and
// joint dots, the character's left limbs blue and right limbs red (from the rest-pose x
// sign: +X is the left of a character facing +Z). write_png writes an RGB8 image
// atomically (temporary file + rename) through stb_image_write when <stb/stb_image_write.h>
// is available (a private static copy per translation unit), else through a built-in
// uncompressed encoder; define SAMOR_NO_STB to force the built-in one (needed if the same
// translation unit includes stb_image_write.h itself before this header with the
// implementation in it). write_gif writes an animated GIF89a (fixed 6x7x6 colour cube, LZW).

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <system_error>
#include <vector>


#if !defined(SAMOR_NO_STB) && defined(__has_include)
#if __has_include(<stb/stb_image_write.h>) && !defined(INCLUDE_STB_IMAGE_WRITE_H)
#define STB_IMAGE_WRITE_STATIC
#define STB_IMAGE_WRITE_IMPLEMENTATION
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#endif
#include <stb/stb_image_write.h>
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
#undef STB_IMAGE_WRITE_IMPLEMENTATION
#define SAMOR_HAVE_STB_WRITE 1
#endif
#endif

namespace samor::io {

/// An 8-bit RGB image, rows top to bottom.
struct Image {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgb;  // width * height * 3

  Image() = default;
  Image(int w, int h, std::array<std::uint8_t, 3> fill = {255, 255, 255})
      : width(w), height(h), rgb(static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * 3) {
    for (std::size_t i = 0; i < rgb.size(); i += 3) {
      rgb[i] = fill[0];
      rgb[i + 1] = fill[1];
      rgb[i + 2] = fill[2];
    }
  }
  std::uint8_t* at(int x, int y) { return rgb.data() + (static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)) * 3; }
  const std::uint8_t* at(int x, int y) const {
    return rgb.data() + (static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)) * 3;
  }
};

enum class View { side, three_quarter, front, top };

struct RenderOptions {
  int width = 256, height = 256;  // of one panel
  int frames = 8;                 // panels in the strip (frames evenly spaced over the motion)
  View view = View::three_quarter;
  bool follow_root = true;        // centre each panel on the root's floor position
  double line_width = 2.0;        // bones, pixels
  double dot_radius = 2.5;        // joints, pixels
  bool grid = true;               // floor grid dots
  std::array<std::uint8_t, 3> background{255, 255, 255};
  std::array<std::uint8_t, 3> left{40, 90, 220}, right{220, 50, 40}, centre{50, 50, 50};
  std::array<std::uint8_t, 3> floor{150, 150, 150};
};

namespace detail {

inline void blend(Image& im, int x, int y, const std::array<std::uint8_t, 3>& c, double a) {
  if (x < 0 || y < 0 || x >= im.width || y >= im.height || a <= 0) return;
  a = std::min(1.0, a);
  std::uint8_t* p = im.at(x, y);
  for (int k = 0; k < 3; ++k) p[k] = static_cast<std::uint8_t>(std::lround(p[k] * (1 - a) + c[static_cast<std::size_t>(k)] * a));
}

/// Anti-aliased thick segment (coverage from the distance to the segment), clipped to [x0, x1).
inline void segment(Image& im, double ax, double ay, double bx, double by, double width,
                    const std::array<std::uint8_t, 3>& c, int clip0, int clip1) {
  const double r = width / 2;
  const int x0 = std::max(clip0, static_cast<int>(std::floor(std::min(ax, bx) - r - 1)));
  const int x1 = std::min(clip1 - 1, static_cast<int>(std::ceil(std::max(ax, bx) + r + 1)));
  const int y0 = std::max(0, static_cast<int>(std::floor(std::min(ay, by) - r - 1)));
  const int y1 = std::min(im.height - 1, static_cast<int>(std::ceil(std::max(ay, by) + r + 1)));
  const double dx = bx - ax, dy = by - ay, l2 = dx * dx + dy * dy;
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x) {
      const double px = x + 0.5 - ax, py = y + 0.5 - ay;
      double t = l2 > 0 ? (px * dx + py * dy) / l2 : 0.0;
      t = std::clamp(t, 0.0, 1.0);
      const double ex = px - t * dx, ey = py - t * dy;
      const double d = std::sqrt(ex * ex + ey * ey);
      blend(im, x, y, c, r + 0.5 - d);
    }
}

inline std::array<double, 2> project(View v, const Vec3& p) {
  switch (v) {
    case View::side: return {p[2], p[1]};
    case View::front: return {-p[0], p[1]};
    case View::top: return {p[2], p[0]};
    case View::three_quarter:
    default: {
      const double yaw = deg_to_rad(-55), pitch = deg_to_rad(20);
      const double x = std::cos(yaw) * p[0] + std::sin(yaw) * p[2];
      const double z = -std::sin(yaw) * p[0] + std::cos(yaw) * p[2];
      const double y = std::cos(pitch) * p[1] - std::sin(pitch) * z;
      return {-x, y};
    }
  }
}

}  // namespace detail

/// A strip of opts.frames stick figures of the pose sequence (positions (T, J, 3)).
inline Image render_strip(const Skeleton& sk, const Pose& pose, RenderOptions opts = {}) {
  const index_t T = pose.positions.extents()[0], J = pose.positions.extents()[1];
  if (J != sk.joint_count()) throw shape_error("samor::io::render_strip: pose has " + std::to_string(J) + " joints, the skeleton " + std::to_string(sk.joint_count()));
  if (T < 1 || opts.frames < 1 || opts.width < 8 || opts.height < 8) throw error("samor::io::render_strip: nothing to draw");
  const int n = opts.frames, W = opts.width, H = opts.height;
  Image im(W * n, H, opts.background);
  const auto ends = end_site_positions(sk, pose);
  const index_t E = static_cast<index_t>(sk.end_sites.size());
  // sides from the rest pose
  const auto rest = rest_positions(sk);
  double ext = 0;
  for (index_t j = 0; j < J; ++j) ext = std::max(ext, std::abs(rest(j, 0)));
  std::vector<int> side(static_cast<std::size_t>(J), 0);
  for (index_t j = 0; j < J; ++j) side[static_cast<std::size_t>(j)] = rest(j, 0) > 0.05 * ext ? 1 : rest(j, 0) < -0.05 * ext ? -1 : 0;
  auto colour = [&](int s) { return s > 0 ? opts.left : s < 0 ? opts.right : opts.centre; };
  const int root = 0;
  std::vector<index_t> fr(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) fr[static_cast<std::size_t>(i)] = n == 1 ? 0 : static_cast<index_t>(std::lround(static_cast<double>(i) * static_cast<double>(T - 1) / (n - 1)));
  auto P = [&](index_t t, index_t j) { return Vec3{pose.positions(t, j, 0), pose.positions(t, j, 1), pose.positions(t, j, 2)}; };
  auto Ep = [&](index_t t, index_t e) { return Vec3{ends(t, e, 0), ends(t, e, 1), ends(t, e, 2)}; };
  auto centre_of = [&](index_t t) {
    Vec3 c = opts.follow_root ? P(t, root) : P(0, root);
    c[1] = 0;
    return c;
  };
  // one scale for all panels
  double umin = 1e300, umax = -1e300, vmin = 1e300, vmax = -1e300;
  for (int i = 0; i < n; ++i) {
    const index_t t = fr[static_cast<std::size_t>(i)];
    const auto c0 = detail::project(opts.view, centre_of(t));
    auto grow = [&](const Vec3& p) {
      const auto q = detail::project(opts.view, p);
      umin = std::min(umin, q[0] - c0[0]);
      umax = std::max(umax, q[0] - c0[0]);
      vmin = std::min(vmin, q[1] - c0[1]);
      vmax = std::max(vmax, q[1] - c0[1]);
    };
    for (index_t j = 0; j < J; ++j) grow(P(t, j));
    for (index_t e = 0; e < E; ++e) grow(Ep(t, e));
    if (opts.view != View::top) grow(centre_of(t));
  }
  const double span = std::max({umax - umin, vmax - vmin, 1e-9});
  const double scale = 0.84 * std::min(W, H) / span;
  const double uc = 0.5 * (umin + umax), vc = 0.5 * (vmin + vmax);
  for (int i = 0; i < n; ++i) {
    const index_t t = fr[static_cast<std::size_t>(i)];
    const int ox = i * W;
    const Vec3 c = centre_of(t);
    const auto c0 = detail::project(opts.view, c);
    auto screen = [&](const Vec3& p) -> std::array<double, 2> {
      const auto q = detail::project(opts.view, p);
      return {ox + W / 2.0 + (q[0] - c0[0] - uc) * scale, H / 2.0 - (q[1] - c0[1] - vc) * scale};
    };
    if (opts.view != View::top) {
      const double fy = screen(c)[1];
      detail::segment(im, ox, fy, ox + W, fy, 1.0, opts.floor, ox, ox + W);
    }
    if (opts.grid) {
      // world-fixed floor dots (spacing from the fitted span)
      const double g = std::pow(10.0, std::floor(std::log10(span / 4)));
      const double sp = span / g > 20 ? 5 * g : span / g > 8 ? 2 * g : g;
      for (int a = -12; a <= 12; ++a)
        for (int b = -12; b <= 12; ++b) {
          const Vec3 w{std::round(c[0] / sp) * sp + a * sp, 0, std::round(c[2] / sp) * sp + b * sp};
          const auto q = screen(w);
          if (q[0] < ox || q[0] >= ox + W) continue;
          detail::blend(im, static_cast<int>(q[0]), static_cast<int>(q[1]), opts.floor, 0.8);
        }
    }
    if (i > 0) detail::segment(im, ox, 0, ox, H, 1.0, {200, 200, 200}, ox - 1, ox + 1);
    for (index_t j = 0; j < J; ++j) {
      const int p = sk.parents[static_cast<std::size_t>(j)];
      if (p < 0) continue;
      const auto a = screen(P(t, p)), b = screen(P(t, j));
      detail::segment(im, a[0], a[1], b[0], b[1], opts.line_width, colour(side[static_cast<std::size_t>(j)]), ox, ox + W);
    }
    for (index_t e = 0; e < E; ++e) {
      const int p = sk.end_sites[static_cast<std::size_t>(e)].parent;
      const auto a = screen(P(t, p)), b = screen(Ep(t, e));
      detail::segment(im, a[0], a[1], b[0], b[1], opts.line_width * 0.75, colour(side[static_cast<std::size_t>(p)]), ox, ox + W);
    }
    for (index_t j = 0; j < J; ++j) {
      const auto a = screen(P(t, j));
      detail::segment(im, a[0], a[1], a[0], a[1], 2 * opts.dot_radius, j == root ? std::array<std::uint8_t, 3>{0, 0, 0} : colour(side[static_cast<std::size_t>(j)]), ox, ox + W);
    }
  }
  return im;
}

namespace detail {

inline void atomic_write(const std::filesystem::path& path, const std::vector<std::uint8_t>& bytes) {
  write_file_atomically(path, std::as_bytes(std::span(bytes)));
}

inline std::uint32_t crc32(const std::uint8_t* p, std::size_t n, std::uint32_t c = 0) {
  static const auto table = [] {
    std::array<std::uint32_t, 256> t{};
    for (std::uint32_t i = 0; i < 256; ++i) {
      std::uint32_t r = i;
      for (int k = 0; k < 8; ++k) r = (r & 1) ? 0xedb88320u ^ (r >> 1) : r >> 1;
      t[i] = r;
    }
    return t;
  }();
  c = ~c;
  for (std::size_t i = 0; i < n; ++i) c = table[(c ^ p[i]) & 0xff] ^ (c >> 8);
  return ~c;
}

/// A PNG with stored (uncompressed) deflate blocks: no dependencies.
inline std::vector<std::uint8_t> encode_png_plain(const Image& im) {
  std::vector<std::uint8_t> raw;
  const std::size_t row = static_cast<std::size_t>(im.width) * 3;
  for (int y = 0; y < im.height; ++y) {
    raw.push_back(0);
    raw.insert(raw.end(), im.rgb.begin() + static_cast<std::ptrdiff_t>(row * static_cast<std::size_t>(y)),
               im.rgb.begin() + static_cast<std::ptrdiff_t>(row * static_cast<std::size_t>(y + 1)));
  }
  std::vector<std::uint8_t> z{0x78, 0x01};
  std::uint32_t a = 1, b = 0;
  for (std::uint8_t v : raw) {
    a = (a + v) % 65521;
    b = (b + a) % 65521;
  }
  for (std::size_t at = 0; at < raw.size() || at == 0;) {
    const std::size_t len = std::min<std::size_t>(65535, raw.size() - at);
    const bool last = at + len >= raw.size();
    z.push_back(last ? 1 : 0);
    z.push_back(static_cast<std::uint8_t>(len & 0xff));
    z.push_back(static_cast<std::uint8_t>(len >> 8));
    z.push_back(static_cast<std::uint8_t>(~len & 0xff));
    z.push_back(static_cast<std::uint8_t>((~len >> 8) & 0xff));
    z.insert(z.end(), raw.begin() + static_cast<std::ptrdiff_t>(at), raw.begin() + static_cast<std::ptrdiff_t>(at + len));
    at += len;
    if (last) break;
  }
  const std::uint32_t ad = (b << 16) | a;
  for (int s = 24; s >= 0; s -= 8) z.push_back(static_cast<std::uint8_t>(ad >> s));
  std::vector<std::uint8_t> out{0x89, 'P', 'N', 'G', 0x0d, 0x0a, 0x1a, 0x0a};
  auto be32 = [&](std::vector<std::uint8_t>& v, std::uint32_t x) {
    for (int s = 24; s >= 0; s -= 8) v.push_back(static_cast<std::uint8_t>(x >> s));
  };
  auto chunk = [&](const char* type, const std::vector<std::uint8_t>& data) {
    be32(out, static_cast<std::uint32_t>(data.size()));
    std::vector<std::uint8_t> td(type, type + 4);
    td.insert(td.end(), data.begin(), data.end());
    out.insert(out.end(), td.begin(), td.end());
    be32(out, crc32(td.data(), td.size()));
  };
  std::vector<std::uint8_t> ihdr;
  be32(ihdr, static_cast<std::uint32_t>(im.width));
  be32(ihdr, static_cast<std::uint32_t>(im.height));
  ihdr.insert(ihdr.end(), {8, 2, 0, 0, 0});
  chunk("IHDR", ihdr);
  chunk("IDAT", z);
  chunk("IEND", {});
  return out;
}

}  // namespace detail

/// The PNG file bytes of an image.
inline std::vector<std::uint8_t> encode_png(const Image& im) {
  if (im.width <= 0 || im.height <= 0 || im.rgb.size() != static_cast<std::size_t>(im.width) * static_cast<std::size_t>(im.height) * 3)
    throw error("samor::io::encode_png: image size and pixel count disagree");
#ifdef SAMOR_HAVE_STB_WRITE
  std::vector<std::uint8_t> out;
  auto sink = [](void* ctx, void* data, int size) {
    auto* v = static_cast<std::vector<std::uint8_t>*>(ctx);
    const auto* d = static_cast<const std::uint8_t*>(data);
    v->insert(v->end(), d, d + size);
  };
  if (!stbi_write_png_to_func(sink, &out, im.width, im.height, 3, im.rgb.data(), im.width * 3))
    throw io_error("samor::io::encode_png: stb_image_write failed");
  return out;
#else
  return detail::encode_png_plain(im);
#endif
}

/// Writes an RGB8 PNG atomically (temporary file, then rename).
inline void write_png(const std::filesystem::path& path, const Image& im) { detail::atomic_write(path, encode_png(im)); }

/// Writes an animated GIF89a of equally sized frames (delay in hundredths of a second),
/// quantized to a fixed 6x7x6 colour cube, LZW-compressed, looping forever. Atomic.
inline void write_gif(const std::filesystem::path& path, const std::vector<Image>& frames, int delay_cs = 5) {
  if (frames.empty()) throw error("samor::io::write_gif: no frames");
  const int w = frames[0].width, h = frames[0].height;
  for (const auto& f : frames)
    if (f.width != w || f.height != h || f.rgb.size() != static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * 3)
      throw error("samor::io::write_gif: frames differ in size");
  std::vector<std::uint8_t> out = {'G', 'I', 'F', '8', '9', 'a'};
  auto le16 = [&](int v) {
    out.push_back(static_cast<std::uint8_t>(v & 0xff));
    out.push_back(static_cast<std::uint8_t>((v >> 8) & 0xff));
  };
  le16(w);
  le16(h);
  out.insert(out.end(), {0xf7, 0, 0});  // global colour table of 256 entries
  for (int i = 0; i < 256; ++i) {
    if (i < 252) {
      const int r = i / 42, g = (i / 6) % 7, b = i % 6;
      out.push_back(static_cast<std::uint8_t>(r * 255 / 5));
      out.push_back(static_cast<std::uint8_t>(g * 255 / 6));
      out.push_back(static_cast<std::uint8_t>(b * 255 / 5));
    } else {
      out.insert(out.end(), {0, 0, 0});
    }
  }
  out.insert(out.end(), {0x21, 0xff, 0x0b, 'N', 'E', 'T', 'S', 'C', 'A', 'P', 'E', '2', '.', '0', 0x03, 0x01, 0, 0, 0});
  for (const auto& f : frames) {
    out.insert(out.end(), {0x21, 0xf9, 0x04, 0x00});
    le16(delay_cs);
    out.insert(out.end(), {0, 0});
    out.push_back(0x2c);
    le16(0);
    le16(0);
    le16(w);
    le16(h);
    out.push_back(0);
    // indices
    std::vector<std::uint8_t> idx(static_cast<std::size_t>(w) * static_cast<std::size_t>(h));
    for (std::size_t i = 0; i < idx.size(); ++i) {
      const int r = (f.rgb[3 * i] * 5 + 127) / 255, g = (f.rgb[3 * i + 1] * 6 + 127) / 255, b = (f.rgb[3 * i + 2] * 5 + 127) / 255;
      idx[i] = static_cast<std::uint8_t>(r * 42 + g * 6 + b);
    }
    // LZW, min code size 8, codes up to 12 bits, reset when the table is full
    const int min_code = 8, clear = 256, eoi = 257;
    out.push_back(static_cast<std::uint8_t>(min_code));
    std::vector<std::uint8_t> bytes;
    std::uint32_t acc = 0;
    int nbits = 0, width = 9, next = 258;
    auto emit = [&](int code) {
      acc |= static_cast<std::uint32_t>(code) << nbits;
      nbits += width;
      while (nbits >= 8) {
        bytes.push_back(static_cast<std::uint8_t>(acc & 0xff));
        acc >>= 8;
        nbits -= 8;
      }
    };
    std::vector<int> dict(4096 * 256, -1);  // (prefix code, byte) -> code
    emit(clear);
    int prefix = idx[0];
    for (std::size_t i = 1; i < idx.size(); ++i) {
      const int c = idx[i];
      const std::size_t key = static_cast<std::size_t>(prefix) * 256 + static_cast<std::size_t>(c);
      if (dict[key] >= 0) {
        prefix = dict[key];
        continue;
      }
      emit(prefix);
      if (next < 4096) {
        dict[key] = next++;
        if (next > (1 << width) && width < 12) ++width;
      } else {
        emit(clear);
        std::fill(dict.begin(), dict.end(), -1);
        next = 258;
        width = 9;
      }
      prefix = c;
    }
    emit(prefix);
    emit(eoi);
    if (nbits > 0) bytes.push_back(static_cast<std::uint8_t>(acc & 0xff));
    for (std::size_t at = 0; at < bytes.size(); at += 255) {
      const std::size_t len = std::min<std::size_t>(255, bytes.size() - at);
      out.push_back(static_cast<std::uint8_t>(len));
      out.insert(out.end(), bytes.begin() + static_cast<std::ptrdiff_t>(at), bytes.begin() + static_cast<std::ptrdiff_t>(at + len));
    }
    out.push_back(0);
  }
  out.push_back(0x3b);
  detail::atomic_write(path, out);
}

/// Frames for write_gif: one panel per motion frame (every `step`-th), same fitting as render_strip.
inline std::vector<Image> render_frames(const Skeleton& sk, const Pose& pose, RenderOptions opts = {}, int step = 1) {
  const index_t T = pose.positions.extents()[0];
  std::vector<Image> out;
  opts.frames = 1;
  for (index_t t = 0; t < T; t += std::max(1, step)) {
    Pose one;
    const index_t J = pose.positions.extents()[1];
    one.positions = Tensor<double, dynamic_shape<3>>({1, J, 3});
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) one.positions(0, j, a) = pose.positions(t, j, a);
    one.rotations.assign(pose.rotations.begin() + static_cast<std::ptrdiff_t>(t * J), pose.rotations.begin() + static_cast<std::ptrdiff_t>((t + 1) * J));
    out.push_back(render_strip(sk, one, opts));
  }
  return out;
}

}  // namespace samor::io
// ---- end samor/io/render.hpp ----
// ---- begin samor/io/plot.hpp ----
// Line plots as images (training curves): several named series over a shared x axis, y on a
// log scale when every value is positive, light grid lines at each power of ten (log) or at
// 5 even steps (linear), a colour key drawn as swatches in the top-right corner (no text:
// the caller names the series in its log). Written with io::write_png.
//
//   samor::io::Plot p;
//   p.add("train", steps, losses);
//   p.add("validation", val_steps, val_losses);
//   samor::io::write_png("loss.png", p.render(640, 360));

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <vector>


namespace samor::io {

class Plot {
 public:
  /// Adds a series (x and y of equal length); non-finite points are skipped.
  void add(std::string name, std::vector<double> x, std::vector<double> y) {
    if (x.size() != y.size())
      throw error("samor::io::Plot::add: series '" + name + "' has " + std::to_string(x.size()) + " x and " +
                  std::to_string(y.size()) + " y values");
    series_.push_back({std::move(name), std::move(x), std::move(y)});
  }
  std::size_t size() const noexcept { return series_.size(); }

  /// The plot as a width x height image.
  Image render(int width = 640, int height = 360) const {
    Image im(width, height);
    const int left = 12, right = width - 12, top = 12, bottom = height - 12;
    double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
    bool positive = true;
    for (const auto& s : series_)
      for (std::size_t i = 0; i < s.x.size(); ++i) {
        if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
        x0 = std::min(x0, s.x[i]);
        x1 = std::max(x1, s.x[i]);
        y0 = std::min(y0, s.y[i]);
        y1 = std::max(y1, s.y[i]);
        positive = positive && s.y[i] > 0;
      }
    if (x0 > x1) return im;  // nothing to draw
    const bool log_y = positive;
    auto fy = [&](double v) { return log_y ? std::log10(v) : v; };
    double ly0 = fy(y0), ly1 = fy(y1);
    if (ly1 - ly0 < 1e-12) {
      ly0 -= 0.5;
      ly1 += 0.5;
    }
    if (x1 - x0 < 1e-12) x1 = x0 + 1;
    auto px = [&](double x) { return left + (x - x0) / (x1 - x0) * (right - left); };
    auto py = [&](double y) { return bottom - (fy(y) - ly0) / (ly1 - ly0) * (bottom - top); };
    const std::array<std::uint8_t, 3> grid{225, 225, 225}, axis{120, 120, 120};
    if (log_y) {
      for (double e = std::floor(ly0); e <= std::ceil(ly1); e += 1) {
        const double y = bottom - (e - ly0) / (ly1 - ly0) * (bottom - top);
        if (y >= top && y <= bottom) detail::segment(im, left, y, right, y, 1.0, grid, 0, width);
      }
    } else {
      for (int k = 0; k <= 5; ++k) {
        const double y = top + (bottom - top) * k / 5.0;
        detail::segment(im, left, y, right, y, 1.0, grid, 0, width);
      }
    }
    detail::segment(im, left, bottom, right, bottom, 1.0, axis, 0, width);
    detail::segment(im, left, top, left, bottom, 1.0, axis, 0, width);
    for (std::size_t k = 0; k < series_.size(); ++k) {
      const auto c = colour(k);
      const auto& s = series_[k];
      bool have = false;
      double ax = 0, ay = 0;
      for (std::size_t i = 0; i < s.x.size(); ++i) {
        if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i]) || (log_y && !(s.y[i] > 0))) continue;
        const double bx = px(s.x[i]), by = py(s.y[i]);
        if (have) detail::segment(im, ax, ay, bx, by, 1.6, c, 0, width);
        if (s.x.size() <= 64) detail::segment(im, bx, by, bx, by, 5.0, c, 0, width);  // sparse: dots too
        ax = bx;
        ay = by;
        have = true;
      }
      // Key: a swatch per series, top right, in series order.
      const double kx = right - 40, ky = top + 8 + 10 * static_cast<double>(k);
      detail::segment(im, kx, ky, kx + 28, ky, 4.0, c, 0, width);
    }
    return im;
  }

 private:
  struct Series {
    std::string name;
    std::vector<double> x, y;
  };
  static std::array<std::uint8_t, 3> colour(std::size_t k) {
    static const std::array<std::array<std::uint8_t, 3>, 6> c = {
        {{40, 90, 220}, {220, 50, 40}, {40, 160, 70}, {200, 140, 20}, {130, 60, 180}, {60, 60, 60}}};
    return c[k % c.size()];
  }
  std::vector<Series> series_;
};

}  // namespace samor::io
// ---- end samor/io/plot.hpp ----
// ---- begin samor/io/view_page.hpp ----
// A motion viewer as one self-contained HTML file: no network, no library, our own JavaScript
// on a 2D canvas (perspective projection, floor grid). Clips side by side or overlaid in the
// canonical frame (Y up, extent 1, on the floor, facing +Z), play / pause, scrub, speed, orbit
// (drag), zoom (wheel), joints coloured by part slot, a joint's name under the pointer.
// The page reports itself in document.title ("samor view: N clips" once drawn, "samor view
// error: ..." when its script fails), which is what the browser test reads; `#t=SECONDS`
// opens it paused at that time.
//
//   std::vector<samor::io::ViewClip> clips = {...};          // canonical positions per frame
//   samor::io::write_view_page("walk.html", clips);

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>


namespace samor::io {

/// One clip on the page.
struct ViewClip {
  std::string name;                              // shown above it
  Tensor<double, dynamic_shape<3>> positions;    // (T, J, 3) canonical frame (Y up, extent about 1)
  std::vector<int> parents;                      // J, -1 for a root
  std::vector<std::string> joint_names;          // J
  std::vector<int> slots;                        // J part slots 0..7 (root, spine, head, tail, front l/r, hind l/r)
  double fps = 30;
};

struct ViewOptions {
  std::string title = "samor view";
  bool overlay = false;  // all clips at one place (default: side by side along X)
};

namespace detail {

// The page's script: everything it draws comes from the JSON in #samor-data.
inline constexpr const char* view_page_script = R"JS(
(function () {
  'use strict';
  var slotColours = ['#444444', '#7f5fbf', '#d4a017', '#8c564b', '#1f77b4', '#d62728', '#2ca02c', '#ff7f0e'];
  var slotNames = ['root', 'spine', 'head', 'tail', 'front_left', 'front_right', 'hind_left', 'hind_right'];
  function fail(e) { document.title = 'samor view error: ' + (e && e.message ? e.message : e); throw e; }
  window.addEventListener('error', function (ev) { document.title = 'samor view error: ' + ev.message; });
  try {
    var data = JSON.parse(document.getElementById('samor-data').textContent);
    var clips = data.clips;
    if (!clips || !clips.length) fail(new Error('no clips'));
    var canvas = document.getElementById('view'), ctx = canvas.getContext('2d');
    var play = document.getElementById('play'), scrub = document.getElementById('scrub');
    var speed = document.getElementById('speed'), layout = document.getElementById('layout');
    var clock = document.getElementById('clock'), hover = document.getElementById('hover');
    var duration = 0;
    clips.forEach(function (c) {
      if (c.positions.length !== c.frames * c.joints * 3) fail(new Error(c.name + ': positions do not match frames x joints'));
      duration = Math.max(duration, (c.frames - 1) / c.fps);
    });
    var state = { t: 0, playing: true, yaw: 0.6, pitch: 0.35, distance: 0, overlay: !!data.overlay, last: null };
    var m = /[#&]t=([0-9.]+)/.exec(location.hash);
    if (m) { state.t = Math.min(duration, parseFloat(m[1])); state.playing = false; }
    layout.value = state.overlay ? 'overlay' : 'side';
    function offsetOf(i) { return state.overlay ? 0 : (i - (clips.length - 1) / 2) * 1.6; }
    state.distance = 2.4 + (state.overlay ? 0 : clips.length * 0.9);
    function resize() {
      var w = Math.max(320, window.innerWidth - 16), h = Math.max(240, window.innerHeight - 90);
      canvas.width = w; canvas.height = h;
    }
    function project(p) {  // world (x, y, z) -> screen (x, y, depth); camera orbits (0, 0.5, 0)
      var cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
      var x = p[0], y = p[1] - 0.5, z = p[2];
      var x1 = cy * x - sy * z, z1 = sy * x + cy * z;
      var y2 = cp * y - sp * z1, z2 = sp * y + cp * z1;
      var depth = state.distance - z2;
      var f = 0.9 * Math.min(canvas.width, canvas.height) / Math.max(depth, 0.05);
      return [canvas.width / 2 + f * x1, canvas.height * 0.55 - f * y2, depth];
    }
    function framePositions(c, t) {
      var k = Math.min(c.frames - 1, Math.max(0, Math.round(t * c.fps))), J = c.joints, out = [];
      for (var j = 0; j < J; ++j) {
        var b = (k * J + j) * 3;
        out.push([c.positions[b], c.positions[b + 1], c.positions[b + 2]]);
      }
      return out;
    }
    var screen = [];  // per clip, per joint: projected point (for hover)
    function draw() {
      ctx.fillStyle = '#f7f7f2';
      ctx.fillRect(0, 0, canvas.width, canvas.height);
      ctx.strokeStyle = '#d8d8d0'; ctx.lineWidth = 1;  // floor grid
      for (var g = -4; g <= 4; ++g) {
        var a = project([g * 0.5, 0, -2]), b = project([g * 0.5, 0, 2]);
        ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
        a = project([-2, 0, g * 0.5]); b = project([2, 0, g * 0.5]);
        ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
      }
      screen = [];
      clips.forEach(function (c, i) {
        var pos = framePositions(c, state.t), dx = offsetOf(i), pts = [];
        for (var j = 0; j < c.joints; ++j) pts.push(project([pos[j][0] + dx, pos[j][1], pos[j][2]]));
        screen.push(pts);
        ctx.lineWidth = 2.5;
        for (j = 0; j < c.joints; ++j) {
          var p = c.parents[j];
          if (p < 0) continue;
          ctx.strokeStyle = slotColours[c.slots[j]] || '#000';
          ctx.beginPath(); ctx.moveTo(pts[p][0], pts[p][1]); ctx.lineTo(pts[j][0], pts[j][1]); ctx.stroke();
        }
        for (j = 0; j < c.joints; ++j) {
          ctx.fillStyle = slotColours[c.slots[j]] || '#000';
          ctx.beginPath(); ctx.arc(pts[j][0], pts[j][1], 3, 0, 2 * Math.PI); ctx.fill();
        }
        var top = project([dx, 1.15, 0]);
        ctx.fillStyle = '#222'; ctx.font = '13px sans-serif'; ctx.textAlign = 'center';
        ctx.fillText(c.name, top[0], Math.max(14, top[1]));
      });
      clock.textContent = state.t.toFixed(2) + ' / ' + duration.toFixed(2) + ' s';
      scrub.value = duration > 0 ? String(Math.round(1000 * state.t / duration)) : '0';
    }
    function tick(now) {
      if (state.playing) {
        if (state.last !== null) {
          state.t += (now - state.last) / 1000 * parseFloat(speed.value);
          if (state.t > duration) state.t = duration > 0 ? state.t % duration : 0;
        }
        state.last = now;
      } else {
        state.last = null;
      }
      draw();
      window.requestAnimationFrame(tick);
    }
    play.addEventListener('click', function () { state.playing = !state.playing; play.textContent = state.playing ? 'pause' : 'play'; });
    scrub.addEventListener('input', function () { state.playing = false; play.textContent = 'play'; state.t = duration * scrub.value / 1000; draw(); });
    layout.addEventListener('change', function () { state.overlay = layout.value === 'overlay'; draw(); });
    var drag = null;
    canvas.addEventListener('mousedown', function (e) { drag = [e.clientX, e.clientY]; });
    window.addEventListener('mouseup', function () { drag = null; });
    canvas.addEventListener('mousemove', function (e) {
      if (drag) {
        state.yaw += (e.clientX - drag[0]) * 0.01;
        state.pitch = Math.max(-1.4, Math.min(1.4, state.pitch + (e.clientY - drag[1]) * 0.01));
        drag = [e.clientX, e.clientY];
        draw();
        return;
      }
      var r = canvas.getBoundingClientRect(), x = e.clientX - r.left, y = e.clientY - r.top, best = null, bd = 64;
      screen.forEach(function (pts, i) {
        pts.forEach(function (p, j) {
          var d = (p[0] - x) * (p[0] - x) + (p[1] - y) * (p[1] - y);
          if (d < bd) { bd = d; best = [i, j]; }
        });
      });
      hover.textContent = best ? clips[best[0]].name + ': ' + clips[best[0]].names[best[1]] + ' (' + slotNames[clips[best[0]].slots[best[1]]] + ')' : '';
    });
    canvas.addEventListener('wheel', function (e) {
      e.preventDefault();
      state.distance = Math.max(0.8, Math.min(40, state.distance * Math.exp(e.deltaY * 0.001)));
      draw();
    }, { passive: false });
    window.addEventListener('resize', function () { resize(); draw(); });
    resize();
    play.textContent = state.playing ? 'pause' : 'play';
    draw();
    document.title = 'samor view: ' + clips.length + ' clip' + (clips.length === 1 ? '' : 's');
    window.requestAnimationFrame(tick);
  } catch (e) {
    fail(e);
  }
})();
)JS";

// JSON text that may sit inside a <script> element: no '<' at all ("</script>" or "<!--" in a
// joint name cannot end or change it); '<' only occurs inside JSON strings, where \u003c is it.
inline std::string script_safe(const std::string& s) {
  std::string out;
  out.reserve(s.size());
  for (char c : s) {
    if (c == '<') out += "\\u003c";
    else out += c;
  }
  return out;
}

inline std::string html_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '&') out += "&amp;";
    else if (c == '<') out += "&lt;";
    else if (c == '>') out += "&gt;";
    else if (c == '"') out += "&quot;";
    else out += c;
  }
  return out;
}

}  // namespace detail

/// The page's HTML. Throws samor::error for a clip whose arrays disagree or hold a non-finite
/// position.
inline std::string format_view_page(const std::vector<ViewClip>& clips, const ViewOptions& options = {}) {
  if (clips.empty()) throw error("samor::io::format_view_page: no clips");
  nlohmann::json data;
  data["overlay"] = options.overlay;
  data["clips"] = nlohmann::json::array();
  for (const auto& c : clips) {
    const auto e = c.positions.extents();
    const index_t T = e[0], J = e[1];
    if (T < 1 || J < 1 || e[2] != 3) throw shape_error("samor::io::format_view_page: " + c.name + ": positions must be (T, J, 3) with T, J >= 1");
    if (static_cast<index_t>(c.parents.size()) != J || static_cast<index_t>(c.joint_names.size()) != J ||
        static_cast<index_t>(c.slots.size()) != J)
      throw shape_error("samor::io::format_view_page: " + c.name + ": parents, names and slots must have one entry per joint");
    if (!(c.fps > 0) || !std::isfinite(c.fps)) throw error("samor::io::format_view_page: " + c.name + ": fps must be > 0");
    std::vector<double> flat(static_cast<std::size_t>(T * J * 3));
    for (std::size_t i = 0; i < flat.size(); ++i) {
      const double v = c.positions.data()[i];
      if (!std::isfinite(v)) throw error("samor::io::format_view_page: " + c.name + ": a position is not finite");
      flat[i] = std::round(v * 1e4) / 1e4;  // 0.1 mm of a 1 m character: the page stays small
    }
    for (int s : c.slots)
      if (s < 0 || s > 7) throw error("samor::io::format_view_page: " + c.name + ": part slot out of 0..7");
    data["clips"].push_back({{"name", c.name},
                             {"fps", c.fps},
                             {"frames", T},
                             {"joints", J},
                             {"parents", c.parents},
                             {"names", c.joint_names},
                             {"slots", c.slots},
                             {"positions", flat}});
  }
  const std::string json = data.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  std::string html;
  html += "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>" + detail::html_escape(options.title) + "</title>\n";
  html += "<style>body{margin:8px;font:13px sans-serif;background:#fff;color:#222}#bar{display:flex;gap:10px;align-items:center;"
          "margin-bottom:6px}#scrub{flex:1}canvas{display:block;border:1px solid #ccc;cursor:grab}#hover{min-height:1.2em;color:#555}"
          "</style>\n</head>\n<body>\n";
  html += "<div id=\"bar\"><button id=\"play\">pause</button><input id=\"scrub\" type=\"range\" min=\"0\" max=\"1000\" value=\"0\">"
          "<span id=\"clock\"></span><label>speed <select id=\"speed\"><option value=\"0.25\">0.25x</option><option value=\"0.5\">0.5x"
          "</option><option value=\"1\" selected>1x</option><option value=\"2\">2x</option></select></label><select id=\"layout\">"
          "<option value=\"side\">side by side</option><option value=\"overlay\">overlaid</option></select></div>\n";
  html += "<canvas id=\"view\" width=\"960\" height=\"540\"></canvas>\n<div id=\"hover\"></div>\n";
  html += "<script type=\"application/json\" id=\"samor-data\">" + detail::script_safe(json) + "</script>\n";
  html += "<script>" + std::string(detail::view_page_script) + "</script>\n</body>\n</html>\n";
  return html;
}

/// Writes the page atomically.
inline void write_view_page(const std::filesystem::path& path, const std::vector<ViewClip>& clips, const ViewOptions& options = {}) {
  io::write_file_atomically(path, format_view_page(clips, options));
}

}  // namespace samor::io
// ---- end samor/io/view_page.hpp ----
// ---- end samor/io.hpp ----
// ---- begin samor/data.hpp ----
// The dataset layer: clips (canonical frame, features, graph, part slots, names), curation,
// loading BVH directories and the procedural zoo, splits by character, training windows and
// padded batches, normalization statistics.

// ---- begin samor/data/clip.hpp ----
// MotionClip: one training clip as the tokenizer sees it. A skeleton and its motion go
// through the canonical frame (skeleton/canonical.hpp: Y up, extent 1, floor, origin,
// facing +Z, resampled), the D = 13 feature codec (skeleton/features.hpp), the kinematic
// graph (skeleton/graph.hpp), the part-slot labels (skeleton/part_slots.hpp, from the rig's
// standing rest pose, else the first frame) and joint-name normalization (skeleton/names.hpp).
//
// The character id is a fingerprint of the skeleton alone: the tree, the joint names and
// the non-root rest offsets divided by the rest pose's largest extent and rounded to 1e-4. Every clip
// of one rig (and of a uniformly scaled copy of it) has the same id, so splits by character
// keep a rig's clips together.
//
//   auto bvh = samor::io::read_bvh("walk.bvh");
//   auto clip = samor::data::make_clip(bvh.skeleton, bvh.motion, "walk.bvh", "a person walks");
//   clip.features;  // (T, J, 13) at 20 fps

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>


namespace samor::data {

/// One clip of the dataset, everything the tokenizer needs.
struct MotionClip {
  std::string source;     // where it came from: a path relative to the loaded directory, "zoo/..."
  std::string character;  // character id: character_id(skeleton), 16 hex digits
  std::string caption;    // text for the generator
  Skeleton skeleton;      // as read (file units)
  CanonicalFrame frame;   // how the file was brought into the canonical frame (fps included)
  Tensor<float, dynamic_shape<3>> features;  // (T, J, 13) normalized units, frame.fps frames per second
  PartSlots slots;                           // labels (J, 8) from the first frame's pose
  SkeletonGraph graph;                       // hops, edge_types (J, J)
  std::vector<NormalizedName> names;         // J normalized joint names
  Tensor<float, dynamic_shape<2>> rest;      // (J, 3) normalized standing pose of the rig (standing_anchor:
                                             // its rest pose, or its mean pose for a degenerate bind
                                             // pose): the pose anchor and the metrics' body height
  Tensor<float, dynamic_shape<2>> first_pose;  // (J, 3) canonical positions of frame 0: the pose anchor of
                                               // tokenizers trained before the standing one (anchor_pose
                                               // "first_frame")

  index_t frames() const noexcept { return features.extents()[0]; }
  index_t joints() const noexcept { return features.extents()[1]; }
};

namespace detail {

inline void fnv_bytes(std::uint64_t& h, const void* p, std::size_t n) noexcept {
  const auto* b = static_cast<const unsigned char*>(p);
  for (std::size_t i = 0; i < n; ++i) {
    h ^= b[i];
    h *= 0x100000001b3ULL;
  }
}
inline void fnv_i64(std::uint64_t& h, std::int64_t v) noexcept { fnv_bytes(h, &v, sizeof v); }

inline std::string hex64(std::uint64_t v) {
  static const char* digits = "0123456789abcdef";
  std::string s(16, '0');
  for (int i = 15; i >= 0; --i, v >>= 4) s[static_cast<std::size_t>(i)] = digits[v & 15];
  return s;
}

}  // namespace detail

/// The character id of a skeleton: a 64-bit FNV-1a fingerprint (16 hex digits) of the joint
/// count, the parents, the names and the offsets of non-root joints relative to the rest
/// pose's largest bounding-box extent, rounded to 1e-4. Root offsets (where the rig stands in
/// the file), channels and End Sites do not enter.
inline std::string character_id(const Skeleton& sk) {
  sk.validate();
  const auto rest = rest_positions(sk);  // (J, 3) file units
  const index_t J = sk.joint_count();
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  double longest = 0;
  for (index_t j = 0; j < J; ++j) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], rest(j, a));
      hi[a] = std::max(hi[a], rest(j, a));
    }
    longest = std::max(longest, norm(sk.offsets[static_cast<std::size_t>(j)]));
  }
  double extent = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
  if (!(extent > 0)) extent = longest > 0 ? longest : 1.0;
  std::uint64_t h = 0xcbf29ce484222325ULL;
  detail::fnv_i64(h, J);
  for (index_t j = 0; j < J; ++j) {
    const auto& name = sk.names[static_cast<std::size_t>(j)];
    detail::fnv_i64(h, sk.parents[static_cast<std::size_t>(j)]);
    detail::fnv_i64(h, static_cast<std::int64_t>(name.size()));
    detail::fnv_bytes(h, name.data(), name.size());
    if (sk.parents[static_cast<std::size_t>(j)] < 0) continue;  // where a root sits is no part of the rig
    for (int a = 0; a < 3; ++a) {
      const double v = sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)] / extent;
      std::int64_t q = std::isfinite(v) ? static_cast<std::int64_t>(std::llround(v * 1e4)) : 0;
      if (q == 0) q = 0;  // no negative zero
      detail::fnv_i64(h, q);
    }
  }
  return detail::hex64(h);
}

/// Builds a clip: canonicalizes the motion at `fps` (canonicalize_rig: the rig's own facing from
/// its left (rig_left), the standing pose's scale for a degenerate bind pose), encodes the (T, J, 13) features, the
/// graph, the part slots (part_slots(CanonicalClip): the standing rest pose or the mean pose)
/// and the normalized names; the rest anchor is that standing pose in the canonical frame
/// (standing_anchor), first_pose frame 0 of the canonical positions.
/// Throws samor::error for an invalid skeleton or a motion without frames.
inline MotionClip make_clip(const Skeleton& sk, const Motion& m, std::string source, std::string caption,
                            double fps = 20) {
  // The rig's own facing: the shared dog and LaFAN, whose roots are authored another way, face
  // where they walk, not their root's +Z (the dog's side). Since the root rotation became relative
  // to the standing root it halved the error on the chicken and the dog (docs/QUALITY.md); before,
  // it had made the dog worse. Rigs whose left is their root's +X (the zoo, most files) are unchanged.
  StandingPose standing;  // computed once, for the scale, the slots and the anchor
  const CanonicalClip c = canonicalize_rig(sk, m, fps, RigFacing::rig_left, &standing);
  const index_t J = sk.joint_count();
  MotionClip clip;
  clip.source = std::move(source);
  clip.caption = std::move(caption);
  clip.character = character_id(sk);
  clip.skeleton = sk;
  clip.frame = c.frame;
  clip.features = encode_features(c);  // (T, J, 13)
  clip.graph = build_graph(sk);
  // Part slots from the standing pose, with the up axis the canonical frame found from the whole clip.
  clip.slots = part_slots(c, standing);
  clip.names.reserve(static_cast<std::size_t>(J));
  for (const auto& n : sk.names) clip.names.push_back(normalize_joint_name(n));
  const auto anchor = standing_anchor(c, standing);  // (J, 3)
  clip.rest = Tensor<float, dynamic_shape<2>>({J, 3});
  clip.first_pose = Tensor<float, dynamic_shape<2>>({J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) {
      clip.rest(j, a) = static_cast<float>(anchor(j, a));
      clip.first_pose(j, a) = static_cast<float>(c.positions(0, j, a));
    }
  return clip;
}

}  // namespace samor::data
// ---- end samor/data/clip.hpp ----
// ---- begin samor/data/curation.hpp ----
// Curation (DESIGN.md step 4, from the paper's appendix): which clips enter the dataset.
// A clip is dropped when its skeleton has fewer than 5 or more than 96 joints, when it is
// shorter than 16 frames after resampling, when it is near-static (no joint moves more
// than 0.02 normalized units from where it was at frame 0), when a joint leaves the
// 3.0-unit radius, or when it exactly duplicates an earlier clip (same character id and
// bitwise-identical features).
//
// The radius is measured from the root, frame by frame (the root-relative positions of
// the features): a joint three rest-pose extents away from its own root is broken data.
// Distance travelled does not count, so long walks are kept; windows crop them anyway.
//
//   auto cur = samor::data::curate(std::move(clips), {});
//   for (auto& s : cur.skipped) std::cerr << s.source << ": " << s.reason << "\n";

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>


namespace samor::data {

/// Thresholds of curation.
struct CurationOptions {
  index_t min_joints = 5;
  index_t max_joints = 96;
  index_t min_frames = 16;        // after resampling to the dataset's frame rate
  double static_threshold = 0.02; // max displacement of any joint over the clip, normalized units
  double max_radius = 3.0;        // max distance of any joint from the root, normalized units
};

/// Why a clip or file did not make it into the dataset.
enum class SkipKind : std::uint8_t {
  unreadable,       // the file could not be opened or read
  parse_error,      // malformed BVH ("FILE:LINE: ...")
  invalid,          // parsed, but the clip could not be built (samor::error)
  too_few_joints,
  too_many_joints,
  too_short,
  near_static,
  out_of_radius,
  duplicate,
};

inline const char* skip_kind_name(SkipKind k) noexcept {
  static const char* n[] = {"unreadable",     "parse_error", "invalid",       "too_few_joints", "too_many_joints",
                            "too_short",      "near_static", "out_of_radius", "duplicate"};
  return n[static_cast<int>(k)];
}

/// A dropped clip or file.
struct Skipped {
  std::string source;
  std::string reason;
  SkipKind kind = SkipKind::invalid;
};

/// A rejection: its kind and the message.
struct Rejection {
  SkipKind kind;
  std::string reason;
};

namespace detail {

inline std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.4g", v);
  return buf;
}

}  // namespace detail

/// The joint-count rule alone (usable before a clip is built).
inline std::optional<Rejection> joint_count_rejection(index_t joints, const CurationOptions& o) {
  if (joints < o.min_joints)
    return Rejection{SkipKind::too_few_joints, "fewer than " + std::to_string(o.min_joints) + " joints (" +
                                                   std::to_string(joints) + ")"};
  if (joints > o.max_joints)
    return Rejection{SkipKind::too_many_joints, "more than " + std::to_string(o.max_joints) + " joints (" +
                                                    std::to_string(joints) + ")"};
  return std::nullopt;
}

/// The length rule alone: `frames` counted after resampling.
inline std::optional<Rejection> frame_count_rejection(index_t frames, double fps, const CurationOptions& o) {
  if (frames < o.min_frames)
    return Rejection{SkipKind::too_short, "shorter than " + std::to_string(o.min_frames) + " frames after resampling to " +
                                              detail::fmt(fps) + " fps (" + std::to_string(frames) + ")"};
  return std::nullopt;
}

/// Frames a motion has after canonicalize(sk, m, fps) (the rule of samor::resample).
inline index_t resampled_frames(const Motion& m, double fps) {
  const index_t T = m.frames();
  if (T == 0 || std::abs(m.fps() - fps) < 1e-6 || !(m.frame_time > 0) || !(fps > 0)) return T;
  // Clamped before the cast (a frame time of 1e30 must not overflow); make_clip refuses it.
  const double frames = std::floor(static_cast<double>(T - 1) * m.frame_time * fps + 1e-9) + 1;
  return frames > static_cast<double>(max_resampled_frames) ? max_resampled_frames + 1 : static_cast<index_t>(frames);
}

/// The first curation rule a clip breaks, or nothing. Rules in order: joint count, length,
/// radius (any frame, any joint: |root-relative position| > max_radius), near-static (the
/// largest displacement of any joint from its frame-0 position, global positions decoded
/// from the features, below static_threshold).
inline std::optional<Rejection> check_clip(const MotionClip& c, const CurationOptions& o) {
  const index_t T = c.features.extents()[0], J = c.features.extents()[1];
  if (auto r = joint_count_rejection(c.skeleton.joint_count(), o)) return r;
  if (auto r = frame_count_rejection(T, c.frame.fps, o)) return r;
  // Radius: non-root rows 0..2 are the position relative to the root (a rotation of it).
  double worst = 0;
  index_t worst_t = 0, worst_j = 0;
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 1; j < J; ++j) {
      const float* row = c.features.data() + (t * J + j) * feature_dim;
      const double r = std::sqrt(double(row[0]) * row[0] + double(row[1]) * row[1] + double(row[2]) * row[2]);
      if (!(r <= worst) || !std::isfinite(r)) {  // NaN counts as leaving
        worst = std::isfinite(r) ? r : 1e300;
        worst_t = t;
        worst_j = j;
      }
    }
  if (!(worst <= o.max_radius))
    return Rejection{SkipKind::out_of_radius,
                     "a joint leaves the " + detail::fmt(o.max_radius) + "-unit radius (joint " + std::to_string(worst_j) +
                         " '" + c.skeleton.names[static_cast<std::size_t>(worst_j)] + "' at frame " +
                         std::to_string(worst_t) + ": " + detail::fmt(worst) + " from the root)"};
  // Near-static: global positions (T, J, 3) from the features.
  const DecodedMotion d = decode_features(c.features);
  double moved = 0;
  for (index_t t = 1; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      double q = 0;
      for (int a = 0; a < 3; ++a) {
        const double dv = d.positions(t, j, a) - d.positions(0, j, a);
        q += dv * dv;
      }
      moved = std::max(moved, std::sqrt(q));
    }
  if (moved < o.static_threshold)
    return Rejection{SkipKind::near_static, "near-static (no joint moves more than " + detail::fmt(moved) +
                                                " units; threshold " + detail::fmt(o.static_threshold) + ")"};
  return std::nullopt;
}

/// Why a clip is dropped by curation (not counting duplicates), or nothing when it stays.
inline std::optional<std::string> rejection_reason(const MotionClip& c, const CurationOptions& o = {}) {
  if (auto r = check_clip(c, o)) return std::move(r->reason);
  return std::nullopt;
}

/// Clips that passed curation and what was dropped (in input order).
struct Curated {
  std::vector<MotionClip> kept;
  std::vector<Skipped> skipped;
};

namespace detail {

/// FNV-1a of the features' extents and bytes.
inline std::uint64_t feature_hash(const Tensor<float, dynamic_shape<3>>& f) {
  std::uint64_t h = 0xcbf29ce484222325ULL;
  for (index_t e : f.extents()) fnv_i64(h, e);
  fnv_bytes(h, f.data(), static_cast<std::size_t>(f.size()) * sizeof(float));
  return h;
}

inline bool same_features(const Tensor<float, dynamic_shape<3>>& a, const Tensor<float, dynamic_shape<3>>& b) {
  return a.extents() == b.extents() &&
         std::memcmp(a.data(), b.data(), static_cast<std::size_t>(a.size()) * sizeof(float)) == 0;
}

}  // namespace detail

/// Drops the clips that break a curation rule and the exact duplicates of earlier kept
/// clips (same character id, identical features); keeps the order of the rest.
inline Curated curate(std::vector<MotionClip> clips, const CurationOptions& o = {}) {
  Curated out;
  // (character, feature hash) -> indices into out.kept
  std::map<std::pair<std::string, std::uint64_t>, std::vector<std::size_t>> seen;
  for (auto& c : clips) {
    if (auto r = check_clip(c, o)) {
      out.skipped.push_back({c.source, std::move(r->reason), r->kind});
      continue;
    }
    auto& bucket = seen[{c.character, detail::feature_hash(c.features)}];
    const MotionClip* dup = nullptr;
    for (std::size_t k : bucket)
      if (detail::same_features(out.kept[k].features, c.features)) dup = &out.kept[k];
    if (dup) {
      out.skipped.push_back({c.source, "duplicate of " + dup->source + " (character " + c.character + ")",
                             SkipKind::duplicate});
      continue;
    }
    bucket.push_back(out.kept.size());
    out.kept.push_back(std::move(c));
  }
  return out;
}

}  // namespace samor::data
// ---- end samor/data/curation.hpp ----
// ---- begin samor/data/loader.hpp ----
// Loading datasets: a directory tree of BVH files, or the procedural zoo.
//
// load_bvh_directory walks the tree (sorted paths: the result does not depend on the file
// system's order), reads every file whose extension is .bvh in any case with read_bvh
// (strict unless bvh_options say otherwise), builds its clip and curates. A file that cannot
// be read or parsed, whose clip cannot be built, or that curation rejects is reported in `skipped` with the reason
// (parse errors as "FILE:LINE: ...", FILE relative to the directory); one bad file never
// throws. The joint-count and length rules run before the clip is built, so a 1-joint
// object or a 173-joint rest pose costs only its parse.
//
// Captions come from the folder and the file name: "human_cmu31/walk-03-sneak.bvh" ->
// "a human_cmu31 character: walk 03 sneak" (separators become spaces, camelCase splits,
// lower case).
//
//   auto report = samor::data::load_bvh_directory("../shared/data/bvh", {});
//   auto zoo = samor::data::zoo_clips(1000, 42);

#include <algorithm>
#include <cctype>
#include <cstdint>
#include <exception>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <system_error>
#include <utility>
#include <vector>


namespace samor::data {

/// What load_bvh_directory found.
struct LoadReport {
  std::vector<MotionClip> clips;  // kept, in sorted path order
  std::vector<Skipped> skipped;   // in sorted path order (duplicates last)
  std::size_t files = 0;          // .bvh files seen
  std::vector<std::string> warnings;  // what the reader accepted but flagged, "FILE:LINE: ..." relative to dir
  /// How many were skipped for this reason.
  std::size_t count(SkipKind k) const {
    return static_cast<std::size_t>(
        std::count_if(skipped.begin(), skipped.end(), [k](const Skipped& s) { return s.kind == k; }));
  }
  /// "kept 31 of 60 files; skipped: too_short 9, too_many_joints 3, ..." (kinds in enum order).
  std::string summary() const {
    std::string s = "kept " + std::to_string(clips.size()) + " of " + std::to_string(files) + " files";
    std::string by;
    for (int k = 0; k <= static_cast<int>(SkipKind::duplicate); ++k)
      if (const std::size_t n = count(static_cast<SkipKind>(k)))
        by += (by.empty() ? "" : ", ") + std::string(skip_kind_name(static_cast<SkipKind>(k))) + " " + std::to_string(n);
    return by.empty() ? s : s + "; skipped: " + by;
  }
};

namespace detail {

inline bool has_bvh_extension(const std::filesystem::path& p) {
  std::string e = p.extension().string();
  for (auto& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e == ".bvh";
}

/// "walk-03-sneak" -> "walk 03 sneak", "Chicken_EggLaying" -> "chicken egg laying".
inline std::string caption_words(const std::string& stem) {
  std::string out;
  auto space = [&] {
    if (!out.empty() && out.back() != ' ') out += ' ';
  };
  for (std::size_t i = 0; i < stem.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(stem[i]);
    if (c == '-' || c == '_' || c == '.' || std::isspace(c)) {
      space();
      continue;
    }
    if (i > 0 && std::isupper(c) && std::islower(static_cast<unsigned char>(stem[i - 1]))) space();
    out += static_cast<char>(std::tolower(c));
  }
  while (!out.empty() && out.back() == ' ') out.pop_back();
  return out;
}

}  // namespace detail

/// The caption of a file from its path relative to the dataset root:
/// "human_cmu31/walk-03-sneak.bvh" -> "a human_cmu31 character: walk 03 sneak"; a file at the
/// root: "a character: walk 03 sneak".
inline std::string caption_from_path(const std::filesystem::path& relative) {
  const std::string folder = relative.parent_path().filename().string();
  const std::string words = detail::caption_words(relative.stem().string());
  return (folder.empty() ? std::string("a character") : "a " + folder + " character") + ": " + words;
}

/// Loads and curates every .bvh file under `dir` (recursively). Throws samor::io_error only
/// when `dir` itself is not a readable directory.
inline LoadReport load_bvh_directory(const std::filesystem::path& dir, CurationOptions options = {}, double fps = 20,
                                     io::BvhOptions bvh_options = {}) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw io_error(dir.string() + ": not a directory");
  std::vector<std::pair<std::string, fs::path>> files;  // (relative generic path, path)
  for (fs::recursive_directory_iterator it(dir, fs::directory_options::skip_permission_denied, ec), end;
       !ec && it != end; it.increment(ec)) {
    std::error_code fe;
    if (!it->is_regular_file(fe) || !detail::has_bvh_extension(it->path())) continue;
    files.emplace_back(fs::relative(it->path(), dir, fe).generic_string(), it->path());
  }
  if (ec) throw io_error(dir.string() + ": cannot list: " + ec.message());
  std::sort(files.begin(), files.end());
  LoadReport report;
  report.files = files.size();
  std::vector<MotionClip> built;
  for (const auto& entry : files) {
    const std::string& rel = entry.first;  // (not a structured binding: lambdas capture these)
    const fs::path& path = entry.second;
    auto skip = [&](SkipKind k, std::string reason) { report.skipped.push_back({rel, std::move(reason), k}); };
    // Messages of read_bvh start with the path as given; name the file relative to dir.
    auto relative_message = [&](const std::exception& e) {
      std::string m = e.what();
      const std::string full = path.string();
      if (m.compare(0, full.size(), full) == 0) m = rel + m.substr(full.size());
      return m;
    };
    io::BvhData bvh;
    try {
      bvh = io::read_bvh(path, bvh_options);
      for (const auto& w : bvh.warnings) report.warnings.push_back(relative_message(std::runtime_error(w)));
    } catch (const parse_error& e) {
      skip(SkipKind::parse_error, relative_message(e));
      continue;
    } catch (const std::exception& e) {
      skip(SkipKind::unreadable, relative_message(e));
      continue;
    }
    if (auto r = joint_count_rejection(bvh.skeleton.joint_count(), options)) {
      skip(r->kind, std::move(r->reason));
      continue;
    }
    if (auto r = frame_count_rejection(resampled_frames(bvh.motion, fps), fps, options)) {
      skip(r->kind, std::move(r->reason));
      continue;
    }
    try {
      built.push_back(make_clip(bvh.skeleton, bvh.motion, rel, caption_from_path(fs::path(rel)), fps));
    } catch (const std::exception& e) {
      skip(SkipKind::invalid, e.what());
      continue;
    }
  }
  Curated cur = curate(std::move(built), options);
  report.clips = std::move(cur.kept);
  // Curation's rejections back in path order, among the earlier ones.
  for (auto& s : cur.skipped) report.skipped.push_back(std::move(s));
  std::stable_sort(report.skipped.begin(), report.skipped.end(), [](const Skipped& a, const Skipped& b) {
    const bool da = a.kind == SkipKind::duplicate, db = b.kind == SkipKind::duplicate;
    return da != db ? db : a.source < b.source;
  });
  return report;
}

/// The source name of zoo clip i: "zoo/SEED/I/FAMILY/MOTION".
inline std::string zoo_source(std::uint64_t seed, int i, const zoo::Clip& c) {
  return "zoo/" + std::to_string(seed) + "/" + std::to_string(i) + "/" + zoo::family_name(c.character.family) + "/" +
         zoo::motion_name(c.spec.type);
}

/// The zoo family of a clip made by zoo_clips ("quadruped", ...), or "" for other clips.
inline std::string zoo_family(const MotionClip& c) {
  if (c.source.rfind("zoo/", 0) != 0) return "";
  std::size_t at = 4;
  for (int k = 0; k < 2; ++k) {
    at = c.source.find('/', at);
    if (at == std::string::npos) return "";
    ++at;
  }
  const std::size_t end = c.source.find('/', at);
  return c.source.substr(at, end == std::string::npos ? std::string::npos : end - at);
}

/// `count` clips of the procedural zoo (zoo::make_zoo(count, seed, options)), each made into a
/// MotionClip at `fps`: character id from the zoo character's skeleton, caption from the zoo,
/// source zoo_source(seed, i, clip). Not curated (the zoo makes clips that pass).
inline std::vector<MotionClip> zoo_clips(int count, std::uint64_t seed, double fps = 20, const zoo::ZooOptions& options = {}) {
  const std::vector<zoo::Clip> zc = zoo::make_zoo(count, seed, options);
  std::vector<MotionClip> out;
  out.reserve(zc.size());
  for (std::size_t i = 0; i < zc.size(); ++i) {
    const auto& c = zc[i];
    out.push_back(make_clip(c.character.skeleton, c.motion, zoo_source(seed, static_cast<int>(i), c), c.caption, fps));
  }
  return out;
}

}  // namespace samor::data
// ---- end samor/data/loader.hpp ----
// ---- begin samor/data/split.hpp ----
// Train / validation splits BY CHARACTER (DESIGN.md step 4): every clip of a character lands
// on the same side, so validation measures unseen skeletons, never unseen clips of a seen
// rig. split_by_character draws the validation characters with a seeded shuffle of the
// sorted character ids (deterministic for a seed, independent of clip order);
// split_by_predicate holds out whatever the caller's function of a clip selects (the dog and
// the chicken, some zoo families), widened to whole characters.
//
//   auto s = samor::data::split_by_character(clips, 0.1, 7);
//   auto held = samor::data::split_by_predicate(clips, [](const MotionClip& c) {
//     return c.source.rfind("dog/", 0) == 0 || samor::data::zoo_family(c) == "spider"; });

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <set>
#include <string>
#include <vector>


namespace samor::data {

/// A split: the clips of each side (copies, input order) and their indices into the input.
struct Split {
  std::vector<MotionClip> train, validation;
  std::vector<std::size_t> train_index, validation_index;
  std::vector<std::string> validation_characters;  // sorted
};

namespace detail {

inline Split split_by_set(const std::vector<MotionClip>& clips, const std::set<std::string>& held) {
  Split s;
  for (std::size_t i = 0; i < clips.size(); ++i) {
    if (held.count(clips[i].character)) {
      s.validation.push_back(clips[i]);
      s.validation_index.push_back(i);
    } else {
      s.train.push_back(clips[i]);
      s.train_index.push_back(i);
    }
  }
  s.validation_characters.assign(held.begin(), held.end());
  return s;
}

}  // namespace detail

/// Holds out round(validation_fraction x characters) characters (at least one when the
/// fraction is > 0 and there are two or more characters; never all of them unless the
/// fraction is 1). Throws samor::error for a fraction outside [0, 1].
inline Split split_by_character(const std::vector<MotionClip>& clips, double validation_fraction, std::uint64_t seed) {
  if (!(validation_fraction >= 0 && validation_fraction <= 1))
    throw error("samor::data::split_by_character: validation_fraction must be in [0, 1], got " +
                std::to_string(validation_fraction));
  std::set<std::string> unique;
  for (const auto& c : clips) unique.insert(c.character);
  std::vector<std::string> ids(unique.begin(), unique.end());  // sorted: independent of clip order
  const std::size_t n = ids.size();
  std::size_t k = static_cast<std::size_t>(std::llround(validation_fraction * static_cast<double>(n)));
  if (validation_fraction > 0 && n >= 2) k = std::max<std::size_t>(k, 1);
  if (validation_fraction < 1 && n >= 2) k = std::min(k, n - 1);
  Rng rng(seed);
  for (std::size_t i = n; i-- > 1;) std::swap(ids[i], ids[static_cast<std::size_t>(rng.below(i + 1))]);
  return detail::split_by_set(clips, std::set<std::string>(ids.begin(), ids.begin() + static_cast<std::ptrdiff_t>(k)));
}

/// Validation = every clip of every character for which `hold_out` is true on some clip.
inline Split split_by_predicate(const std::vector<MotionClip>& clips,
                                const std::function<bool(const MotionClip&)>& hold_out) {
  std::set<std::string> held;
  for (const auto& c : clips)
    if (hold_out(c)) held.insert(c.character);
  return detail::split_by_set(clips, held);
}

}  // namespace samor::data
// ---- end samor/data/split.hpp ----
// ---- begin samor/data/windows.hpp ----
// Fixed-length training windows over clips. A window is a clip index and a start frame;
// make_windows lists starts 0, stride, 2 stride ... while the window of T frames fits, so
// clips shorter than T frames give no window at all (they are skipped, not padded in time)
// and the last frames of a clip whose length is not start + T for some start are not
// covered. sample_windows draws from the list with a caller's Rng: deterministic for its
// state. JointGroups draws each batch from rigs of about one size (less joint padding).
//
//   auto w = samor::data::make_windows(train, 64, 16);
//   samor::Rng rng(1);
//   auto pick = samor::data::sample_windows(w, 16, rng);  // then make_batch(train, pick, 64)

#include <algorithm>
#include <cstdint>
#include <string>
#include <vector>


namespace samor::data {

/// T frames of clips[clip] from `start`.
struct Window {
  std::size_t clip = 0;
  index_t start = 0;
  bool operator==(const Window&) const = default;
};

/// Every window of T frames at the given stride, clip by clip. Clips with fewer than T frames
/// are skipped. Throws samor::error unless T >= 1 and stride >= 1.
inline std::vector<Window> make_windows(const std::vector<MotionClip>& clips, index_t T, index_t stride) {
  if (T < 1 || stride < 1)
    throw error("samor::data::make_windows: T and stride must be >= 1, got T = " + std::to_string(T) +
                ", stride = " + std::to_string(stride));
  std::vector<Window> w;
  for (std::size_t c = 0; c < clips.size(); ++c)
    for (index_t s = 0; s + T <= clips[c].frames(); s += stride) w.push_back({c, s});
  return w;
}

/// `count` windows drawn from `windows`: without replacement while count <= windows.size(),
/// otherwise whole shuffled passes followed by a partial one (every window at most once per
/// pass). Advances rng. Throws samor::error when count > 0 and there are no windows.
inline std::vector<Window> sample_windows(const std::vector<Window>& windows, std::size_t count, Rng& rng) {
  if (count > 0 && windows.empty()) throw error("samor::data::sample_windows: no windows to sample from");
  std::vector<Window> out;
  out.reserve(count);
  std::vector<std::size_t> order(windows.size());
  while (out.size() < count) {
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    const std::size_t take = std::min(count - out.size(), order.size());
    // Partial Fisher-Yates: the first `take` entries are a uniform sample without replacement.
    for (std::size_t i = 0; i < take; ++i) {
      const std::size_t j = i + static_cast<std::size_t>(rng.below(order.size() - i));
      std::swap(order[i], order[j]);
      out.push_back(windows[order[i]]);
    }
  }
  return out;
}

/// Training windows grouped by the size of their rig, so that a batch drawn from one group pads
/// its skeletons to about the joints they have: a batch is as expensive as its largest rig, and
/// batches drawn from all the zoo's rigs (5 to 96 joints) pad to ~57 joints where most rigs
/// have far fewer. The windows sorted by joint count, cut into `groups` runs of equal length.
class JointGroups {
 public:
  JointGroups() = default;
  /// Throws samor::error unless groups >= 1.
  JointGroups(const std::vector<MotionClip>& clips, std::vector<Window> windows, index_t groups) {
    if (groups < 1) throw error("samor::data::JointGroups: groups must be >= 1, got " + std::to_string(groups));
    std::stable_sort(windows.begin(), windows.end(),
                     [&](const Window& a, const Window& b) { return clips[a.clip].joints() < clips[b.clip].joints(); });
    const std::size_t n = windows.size(), g = std::min<std::size_t>(static_cast<std::size_t>(groups), std::max<std::size_t>(n, 1));
    for (std::size_t i = 0; i < g; ++i)
      groups_.emplace_back(windows.begin() + static_cast<std::ptrdiff_t>(i * n / g),
                           windows.begin() + static_cast<std::ptrdiff_t>((i + 1) * n / g));
    total_ = n;
  }

  std::size_t size() const noexcept { return groups_.size(); }
  const std::vector<Window>& group(std::size_t i) const { return groups_.at(i); }

  /// `count` windows of one group, the group drawn with probability proportional to its
  /// windows: every window is as likely to be drawn as with sample_windows over all of them.
  /// Advances rng. Throws samor::error when count > 0 and there are no windows.
  std::vector<Window> sample(std::size_t count, Rng& rng) const {
    if (count > 0 && total_ == 0) throw error("samor::data::JointGroups::sample: no windows to sample from");
    if (count == 0) return {};
    std::size_t r = static_cast<std::size_t>(rng.below(total_)), g = 0;
    while (r >= groups_[g].size()) r -= groups_[g++].size();
    return sample_windows(groups_[g], count, rng);
  }

 private:
  std::vector<std::vector<Window>> groups_;
  std::size_t total_ = 0;
};

}  // namespace samor::data
// ---- end samor/data/windows.hpp ----
// ---- begin samor/data/batch.hpp ----
// A batch of windows, joints padded to the batch's largest skeleton. Joint j of sample b is
// real when j < joint_counts[b]; padded joints carry zeros everywhere and are flagged in
// joint_mask with 1 (the key_padding_mask convention of autograd/nn_ops.hpp: nonzero =
// padded key, ignored by attention).
//
//   auto batch = samor::data::make_batch(train, windows, 64);
//   batch.features;    // (B, 64, Jmax, 13)
//   batch.joint_mask;  // (B, Jmax)

#include <algorithm>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>


namespace samor::data {

/// Padded tensors of B windows of T frames.
struct Batch {
  Tensor<float, dynamic_shape<4>> features;          // (B, T, Jmax, 13); padded joints 0
  Tensor<std::uint8_t, dynamic_shape<2>> joint_mask;  // (B, Jmax): 1 = padded joint
  Tensor<std::uint8_t, dynamic_shape<3>> hops;        // (B, Jmax, Jmax): clip graph hops; padded entries 0
  Tensor<std::uint8_t, dynamic_shape<3>> edge_types;  // (B, Jmax, Jmax): EdgeType; padded entries 0
  Tensor<float, dynamic_shape<3>> part_labels;        // (B, Jmax, 8): soft part slots; padded rows 0
  Tensor<float, dynamic_shape<3>> rest;               // (B, Jmax, 3): normalized standing pose; padded rows 0
  Tensor<float, dynamic_shape<3>> first_pose;         // (B, Jmax, 3): normalized frame 0; padded rows 0
  Tensor<float, dynamic_shape<2>> depth;              // (B, Jmax): tree depth (root 0); padded 0
  std::vector<index_t> joint_counts;                  // B real joint counts
  std::vector<std::vector<NormalizedName>> names;     // B lists of joint names (real joints only)
  std::vector<std::string> captions;                  // B captions
  std::vector<std::string> characters;                // B character ids
  std::vector<Window> windows;                        // B windows the batch was made of

  index_t size() const noexcept { return features.extents()[0]; }
  index_t frames() const noexcept { return features.extents()[1]; }
  index_t max_joints() const noexcept { return features.extents()[2]; }
};

/// B skeletons padded to Jmax joints, without motion: joint j of skeleton b is real when
/// j < joint_counts[b]. What a model needs to know about the rigs of a batch (the sources) or
/// of the rigs it decodes onto (the targets).
struct SkeletonBatch {
  Tensor<float, dynamic_shape<3>> rest;               // (B, Jmax, 3) normalized standing pose (MotionClip::rest); padded 0
  Tensor<float, dynamic_shape<3>> first_pose;         // (B, Jmax, 3) normalized frame 0 (MotionClip::first_pose); padded 0
  Tensor<float, dynamic_shape<2>> depth;              // (B, Jmax) tree depth (root 0); padded 0
  Tensor<std::uint8_t, dynamic_shape<3>> hops;        // (B, Jmax, Jmax) hop distance clipped at 5; padded 0
  Tensor<std::uint8_t, dynamic_shape<3>> edge_types;  // (B, Jmax, Jmax) EdgeType; padded 0
  Tensor<std::uint8_t, dynamic_shape<2>> joint_mask;  // (B, Jmax) 1 = padded joint
  Tensor<float, dynamic_shape<3>> part_labels;        // (B, Jmax, 8) soft part slots; padded rows 0
  std::vector<index_t> joint_counts;                  // B
  std::vector<std::vector<NormalizedName>> names;     // B lists of joint_counts[b] names

  index_t size() const noexcept { return rest.extents()[0]; }
  index_t max_joints() const noexcept { return rest.extents()[1]; }
};

/// The skeletons of the given clips, one per batch item (repeats are fine). Throws
/// samor::error for an empty list or a null clip.
inline SkeletonBatch make_skeleton_batch(const std::vector<const MotionClip*>& clips) {
  if (clips.empty()) throw error("samor::data::make_skeleton_batch: no clips");
  const index_t B = static_cast<index_t>(clips.size());
  index_t Jmax = 0;
  for (const auto* c : clips) {
    if (!c) throw error("samor::data::make_skeleton_batch: null clip");
    Jmax = std::max(Jmax, c->joints());
  }
  constexpr index_t K = part_slot_count;
  SkeletonBatch s;
  s.rest = Tensor<float, dynamic_shape<3>>({B, Jmax, 3});
  s.first_pose = Tensor<float, dynamic_shape<3>>({B, Jmax, 3});
  s.depth = Tensor<float, dynamic_shape<2>>({B, Jmax});
  s.hops = Tensor<std::uint8_t, dynamic_shape<3>>({B, Jmax, Jmax});
  s.edge_types = Tensor<std::uint8_t, dynamic_shape<3>>({B, Jmax, Jmax});
  s.joint_mask = Tensor<std::uint8_t, dynamic_shape<2>>({B, Jmax}, std::uint8_t{1});
  s.part_labels = Tensor<float, dynamic_shape<3>>({B, Jmax, K});
  for (index_t i = 0; i < B; ++i) {
    const MotionClip& c = *clips[static_cast<std::size_t>(i)];
    const index_t J = c.joints();
    for (index_t j = 0; j < J; ++j) {
      s.joint_mask(i, j) = 0;
      for (index_t k = 0; k < J; ++k) {
        s.hops(i, j, k) = c.graph.hops(j, k);
        s.edge_types(i, j, k) = c.graph.edge_types(j, k);
      }
      for (index_t p = 0; p < K; ++p) s.part_labels(i, j, p) = c.slots.labels(j, p);
      for (int a = 0; a < 3; ++a) {
        s.rest(i, j, a) = c.rest(j, a);
        s.first_pose(i, j, a) = c.first_pose(j, a);
      }
      s.depth(i, j) = static_cast<float>(c.skeleton.depth(static_cast<int>(j)));
    }
    s.joint_counts.push_back(J);
    s.names.push_back(c.names);
  }
  return s;
}

/// Skeletons [begin, end) of a skeleton batch (joints padded as in `s`).
inline SkeletonBatch slice_skeletons(const SkeletonBatch& s, index_t begin, index_t end) {
  if (begin < 0 || end > s.size() || begin >= end)
    throw error("samor::data::slice_skeletons: [" + std::to_string(begin) + ", " + std::to_string(end) + ") of " +
                std::to_string(s.size()) + " skeletons");
  SkeletonBatch out;
  out.rest = slice(s.rest, 0, begin, end).eval();
  out.first_pose = slice(s.first_pose, 0, begin, end).eval();
  out.depth = slice(s.depth, 0, begin, end).eval();
  out.hops = slice(s.hops, 0, begin, end).eval();
  out.edge_types = slice(s.edge_types, 0, begin, end).eval();
  out.joint_mask = slice(s.joint_mask, 0, begin, end).eval();
  out.part_labels = slice(s.part_labels, 0, begin, end).eval();
  out.joint_counts.assign(s.joint_counts.begin() + begin, s.joint_counts.begin() + end);
  out.names.assign(s.names.begin() + begin, s.names.begin() + end);
  return out;
}

/// Builds the batch of `windows` (each T frames of clips[w.clip] from w.start). Throws
/// samor::error for an empty window list, a clip index out of range or a window that does
/// not fit its clip.
inline Batch make_batch(const std::vector<MotionClip>& clips, const std::vector<Window>& windows, index_t T) {
  if (windows.empty()) throw error("samor::data::make_batch: no windows");
  if (T < 1) throw error("samor::data::make_batch: T must be >= 1, got " + std::to_string(T));
  const index_t B = static_cast<index_t>(windows.size());
  index_t Jmax = 0;
  for (const auto& w : windows) {
    if (w.clip >= clips.size())
      throw error("samor::data::make_batch: window of clip " + std::to_string(w.clip) + " but there are " +
                  std::to_string(clips.size()) + " clips");
    const MotionClip& c = clips[w.clip];
    if (w.start < 0 || w.start + T > c.frames())
      throw error("samor::data::make_batch: window [" + std::to_string(w.start) + ", " + std::to_string(w.start + T) +
                  ") does not fit " + c.source + " (" + std::to_string(c.frames()) + " frames)");
    Jmax = std::max(Jmax, c.joints());
  }
  constexpr index_t D = feature_dim;
  Batch b;
  b.features = Tensor<float, dynamic_shape<4>>({B, T, Jmax, D});
  b.windows = windows;
  std::vector<const MotionClip*> rigs;
  for (index_t i = 0; i < B; ++i) {
    const Window& w = windows[static_cast<std::size_t>(i)];
    const MotionClip& c = clips[w.clip];
    const index_t J = c.joints();
    for (index_t t = 0; t < T; ++t) {
      const float* src = c.features.data() + (w.start + t) * J * D;  // (J, 13) of frame start + t
      float* dst = b.features.data() + ((i * T + t) * Jmax) * D;      // (Jmax, 13)
      std::copy(src, src + J * D, dst);
    }
    rigs.push_back(&c);
    b.captions.push_back(c.caption);
    b.characters.push_back(c.character);
  }
  SkeletonBatch s = make_skeleton_batch(rigs);
  b.joint_mask = std::move(s.joint_mask);
  b.hops = std::move(s.hops);
  b.edge_types = std::move(s.edge_types);
  b.part_labels = std::move(s.part_labels);
  b.rest = std::move(s.rest);
  b.first_pose = std::move(s.first_pose);
  b.depth = std::move(s.depth);
  b.joint_counts = std::move(s.joint_counts);
  b.names = std::move(s.names);
  return b;
}

}  // namespace samor::data
// ---- end samor/data/batch.hpp ----
// ---- begin samor/data/root_augmentation.hpp ----
// Root-motion augmentation of training windows: the root's path changed while the body's pose
// stays, so that a tokenizer cannot tie the root's speed and turning to the gait of the zoo.
// Written when a model read a real walk's speed off its legs; that turned out to come from the
// root's features (its rotation relative to the facing alone, the dog facing its side: fixed in
// canonicalize_rig and make_clip), and on the evaluation sets this augmentation's effect is
// mixed (docs/QUALITY.md, "Root rotation relative to the standing root"), so it is off by default.
//
// For a window picked with probability `probability`, one draw each:
//   speed    the root's horizontal velocity scaled by s, log-uniform in [1/speed_range, speed_range]
//   heading  the velocity's direction turned about +Y by up to +-heading_range radians
//   turn     up to +-turn_range radians per frame added to the facing change
// The other joints' velocities (feature dims 9..11) follow exactly, v_j = v_root + R_y(dyaw)
// rel_j(t+1) - rel_j(t) (features.hpp), rel_j(t+1) of the window's last frame taken as
// rel_j(t); contacts (dim 12) are relabelled from the new speeds as encode_features does.
// Runs on features before normalization.
//
//   samor::data::RootAugmentation aug{0.5, 3.0, 0.35, 0.03};
//   samor::data::augment_root_motion(batch, aug, rng);  // batch.features (B, T, Jmax, 13)

#include <cmath>
#include <string>


namespace samor::data {

/// How often and how far the root's path is changed (see the header comment).
struct RootAugmentation {
  double probability = 0;     // share of windows changed; 0 = off
  double speed_range = 3.0;   // >= 1: speed scaled within [1/r, r], log-uniform
  double heading_range = 0.35;  // radians the velocity's direction turns at most
  double turn_range = 0.03;   // radians per frame added to the facing change at most
  ContactOptions contact{};   // the contact label's thresholds (encode_features' defaults)

  /// Throws samor::error naming the first field out of range.
  void validate() const {
    auto fail = [](const std::string& why) { throw error("samor::data::RootAugmentation: " + why); };
    if (!(probability >= 0 && probability <= 1)) fail("probability must be in [0, 1]");
    if (!(speed_range >= 1 && speed_range <= 100)) fail("speed_range must be in [1, 100]");
    if (!(heading_range >= 0 && heading_range <= 3.15)) fail("heading_range must be in [0, pi]");
    if (!(turn_range >= 0 && turn_range <= 0.5)) fail("turn_range must be in [0, 0.5] radians per frame");
  }
};

/// Changes the root path of one window, features (T, J, 13) at `f` (row-major, `stride`
/// rows per frame, the first J real): speed scale s, heading turn phi, extra turn per frame delta.
inline void change_root_path(float* f, index_t T, index_t J, index_t stride, double s, double phi, double delta,
                             const ContactOptions& contact) {
  constexpr index_t D = feature_dim;
  const Mat3 head = axis_rotation(1, phi);
  for (index_t t = 0; t < T; ++t) {
    float* frame = f + t * stride * D;
    const float* next = t + 1 < T ? frame + stride * D : frame;  // rel_j(t+1); the last frame's own
    float* root = frame;
    const double theta = root[0], theta2 = theta + delta;
    const Vec3 v_old{root[9], root[10], root[11]};
    Vec3 v_new = head * Vec3{s * v_old[0], v_old[1], s * v_old[2]};
    const Mat3 turn_old = axis_rotation(1, theta), turn_new = axis_rotation(1, theta2);
    root[0] = static_cast<float>(theta2);
    for (int a = 0; a < 3; ++a) root[9 + a] = static_cast<float>(v_new[static_cast<std::size_t>(a)]);
    const double root_height = root[1];
    root[12] = (root_height <= contact.height && std::hypot(v_new[0], v_new[2]) <= contact.speed) ? 1.0f : 0.0f;
    const Vec3 dv = v_new - v_old;
    for (index_t j = 1; j < J; ++j) {
      float* row = frame + j * D;
      const float* nrow = next + j * D;
      const Vec3 rel_next{nrow[0], nrow[1], nrow[2]};
      const Vec3 v = Vec3{row[9], row[10], row[11]} + dv + (turn_new * rel_next - turn_old * rel_next);
      for (int a = 0; a < 3; ++a) row[9 + a] = static_cast<float>(v[static_cast<std::size_t>(a)]);
      row[12] = (root_height + row[1] <= contact.height && std::hypot(v[0], v[2]) <= contact.speed) ? 1.0f : 0.0f;
    }
  }
}

/// Changes the root path of each window of `b` (unnormalized features) with probability
/// aug.probability; draws from rng only as many numbers as the batch has windows times four.
/// before, after: windows of the same step that other processes of a data-parallel job hold
/// (their share comes before, after this batch's); their draws are made and left unused, so
/// every process's generator stays in step.
inline void augment_root_motion(Batch& b, const RootAugmentation& aug, Rng& rng, index_t before = 0, index_t after = 0) {
  aug.validate();
  if (aug.probability <= 0) return;
  const index_t B = b.size(), T = b.frames(), Jmax = b.max_joints();
  const double log_range = std::log(aug.speed_range);
  for (index_t i = 0; i < 4 * before; ++i) rng.uniform();
  for (index_t i = 0; i < B; ++i) {
    // Four draws per window whether it is changed or not: the stream stays aligned.
    const double pick = rng.uniform(), u_s = rng.uniform(-1, 1), u_h = rng.uniform(-1, 1), u_t = rng.uniform(-1, 1);
    if (pick >= aug.probability) continue;
    change_root_path(b.features.data() + i * T * Jmax * feature_dim, T, b.joint_counts[static_cast<std::size_t>(i)], Jmax,
                     std::exp(u_s * log_range), u_h * aug.heading_range, u_t * aug.turn_range, aug.contact);
  }
  for (index_t i = 0; i < 4 * after; ++i) rng.uniform();
}

}  // namespace samor::data
// ---- end samor/data/root_augmentation.hpp ----
// ---- begin samor/data/stats.hpp ----
// Normalization statistics of the features (DESIGN.md step 6): mean and standard deviation
// of each of the 13 feature dimensions over a training set, one set for the root rows
// (joint 0: facing change, root height, ...) and one for every other joint, shared across
// rigs. A dimension that barely varies (the root's always-zero column 2) gets the std floor
// (1e-4) instead of a near-zero divisor. The statistics travel with a checkpoint as a JSON
// string (to_metadata / stats_from_metadata).
//
//   auto stats = samor::data::compute_stats(train);
//   auto x = samor::data::normalize(clip.features, stats);  // (T, J, 13)
//   auto y = samor::data::denormalize(x, stats);            // == clip.features (to rounding)

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>


namespace samor::data {

/// Per-dimension mean and std of the root rows and of the other joints' rows.
struct FeatureStats {
  static constexpr std::size_t D = static_cast<std::size_t>(feature_dim);
  std::array<float, D> root_mean{}, root_std{}, joint_mean{}, joint_std{};
  double std_floor = 1e-4;
  std::uint64_t root_rows = 0, joint_rows = 0;  // rows the statistics were computed from

  const float* mean(bool root) const noexcept { return root ? root_mean.data() : joint_mean.data(); }
  const float* std_dev(bool root) const noexcept { return root ? root_std.data() : joint_std.data(); }
  bool operator==(const FeatureStats&) const = default;
};

/// Statistics over every frame of every clip (features (T, J, 13); row 0 of a frame is the
/// root). Sums in double; std is the population std, floored at std_floor. A group without
/// rows (no clip has a second joint) gets mean 0, std 1.
inline FeatureStats compute_stats(const std::vector<MotionClip>& clips, double std_floor = 1e-4) {
  constexpr std::size_t D = FeatureStats::D;
  FeatureStats st;
  st.std_floor = std_floor;
  // Two passes (mean, then squared deviations): no cancellation for large offsets.
  std::array<double, D> sum_r{}, sum_j{};
  for (const auto& c : clips) {
    const index_t T = c.features.extents()[0], J = c.features.extents()[1];
    if (c.features.extents()[2] != feature_dim)
      throw shape_error("samor::data::compute_stats: features of " + c.source + " are " +
                        shape_string(c.features.extents()) + ", expected (T, J, 13)");
    for (index_t t = 0; t < T; ++t)
      for (index_t j = 0; j < J; ++j) {
        const float* row = c.features.data() + (t * J + j) * feature_dim;
        auto& s = j == 0 ? sum_r : sum_j;
        for (std::size_t d = 0; d < D; ++d) s[d] += row[d];
        (j == 0 ? st.root_rows : st.joint_rows) += 1;
      }
  }
  std::array<double, D> mean_r{}, mean_j{};
  for (std::size_t d = 0; d < D; ++d) {
    mean_r[d] = st.root_rows ? sum_r[d] / static_cast<double>(st.root_rows) : 0.0;
    mean_j[d] = st.joint_rows ? sum_j[d] / static_cast<double>(st.joint_rows) : 0.0;
  }
  std::array<double, D> sq_r{}, sq_j{};
  for (const auto& c : clips) {
    const index_t T = c.features.extents()[0], J = c.features.extents()[1];
    for (index_t t = 0; t < T; ++t)
      for (index_t j = 0; j < J; ++j) {
        const float* row = c.features.data() + (t * J + j) * feature_dim;
        auto& q = j == 0 ? sq_r : sq_j;
        const auto& m = j == 0 ? mean_r : mean_j;
        for (std::size_t d = 0; d < D; ++d) q[d] += (row[d] - m[d]) * (row[d] - m[d]);
      }
  }
  for (std::size_t d = 0; d < D; ++d) {
    st.root_mean[d] = static_cast<float>(mean_r[d]);
    st.joint_mean[d] = static_cast<float>(mean_j[d]);
    st.root_std[d] = st.root_rows ? static_cast<float>(std::max(std::sqrt(sq_r[d] / st.root_rows), std_floor)) : 1.0f;
    st.joint_std[d] =
        st.joint_rows ? static_cast<float>(std::max(std::sqrt(sq_j[d] / st.joint_rows), std_floor)) : 1.0f;
  }
  return st;
}

namespace detail {

/// In place over rows of 13: x (..., J, 13), row index j = 0 is the root.
template <class T, class S, class F>
void for_each_feature_row(Tensor<T, S>& x, const char* what, F&& f) {
  constexpr std::size_t R = S::rank;
  static_assert(R >= 2, "features must be (..., J, 13)");
  const auto e = x.extents();
  if (e[R - 1] != feature_dim)
    throw shape_error(std::string("samor::data::") + what + ": features " + shape_string(e) + " must end in 13");
  const index_t J = e[R - 2];
  const index_t rows = J > 0 ? x.size() / feature_dim : 0;
  for (index_t r = 0; r < rows; ++r) f(x.data() + r * feature_dim, r % J == 0);
}

}  // namespace detail

/// (x - mean) / std per row group: features (..., J, 13), e.g. (T, J, 13) or (B, T, J, 13).
template <class S>
Tensor<float, S> normalize(const Tensor<float, S>& features, const FeatureStats& s) {
  Tensor<float, S> out = features;
  detail::for_each_feature_row(out, "normalize", [&](float* row, bool root) {
    const float* m = s.mean(root);
    const float* sd = s.std_dev(root);
    for (index_t d = 0; d < feature_dim; ++d) row[d] = (row[d] - m[d]) / sd[d];
  });
  return out;
}

/// Inverse of normalize: x * std + mean, features (..., J, 13).
template <class S>
Tensor<float, S> denormalize(const Tensor<float, S>& features, const FeatureStats& s) {
  Tensor<float, S> out = features;
  detail::for_each_feature_row(out, "denormalize", [&](float* row, bool root) {
    const float* m = s.mean(root);
    const float* sd = s.std_dev(root);
    for (index_t d = 0; d < feature_dim; ++d) row[d] = row[d] * sd[d] + m[d];
  });
  return out;
}

/// Normalizes a batch's features (B, T, Jmax, 13) in place; padded joints stay 0.
inline void normalize(Batch& b, const FeatureStats& s) {
  b.features = normalize(b.features, s);
  const index_t B = b.size(), T = b.frames(), Jmax = b.max_joints();
  for (index_t i = 0; i < B; ++i)
    for (index_t t = 0; t < T; ++t)
      for (index_t j = b.joint_counts[static_cast<std::size_t>(i)]; j < Jmax; ++j)
        std::fill_n(b.features.data() + ((i * T + t) * Jmax + j) * feature_dim, feature_dim, 0.0f);
}

/// The statistics as a JSON string (for checkpoint metadata): format, version, feature_dim,
/// std_floor, row counts, and {mean, std} of "root" and "joint". Floats round-trip exactly.
inline std::string to_metadata(const FeatureStats& s) {
  nlohmann::ordered_json j;
  j["format"] = "samor.feature_stats";
  j["version"] = 1;
  j["feature_dim"] = feature_dim;
  j["std_floor"] = s.std_floor;
  j["root_rows"] = s.root_rows;
  j["joint_rows"] = s.joint_rows;
  j["root"] = {{"mean", s.root_mean}, {"std", s.root_std}};
  j["joint"] = {{"mean", s.joint_mean}, {"std", s.joint_std}};
  return j.dump();
}

/// Parses to_metadata's string. Throws samor::parse_error naming what is wrong.
inline FeatureStats stats_from_metadata(const std::string& text) {
  auto fail = [](const std::string& why) -> FeatureStats {
    throw parse_error("samor::data::stats_from_metadata: " + why);
  };
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    return fail(std::string("not JSON: ") + e.what());
  }
  try {
    if (!j.is_object() || j.value("format", nlohmann::json()) != nlohmann::json("samor.feature_stats"))
      return fail("not a samor.feature_stats object");
    // Types checked before each get: a float where an integer belongs, or a number beyond float,
    // must be refused, not truncated or cast out of range.
    auto unsigned_at = [&](const char* key) {
      const auto& v = j.at(key);
      if (!v.is_number_unsigned()) fail(std::string(key) + " must be a non-negative integer, found " + v.dump());
      return v.get<std::uint64_t>();
    };
    if (unsigned_at("version") != 1) return fail("unsupported version " + j.at("version").dump());
    if (unsigned_at("feature_dim") != static_cast<std::uint64_t>(feature_dim))
      return fail("feature_dim " + j.at("feature_dim").dump() + ", this build has 13");
    FeatureStats s;
    if (!j.at("std_floor").is_number()) return fail("std_floor must be a number");
    s.std_floor = j.at("std_floor").get<double>();
    s.root_rows = unsigned_at("root_rows");
    s.joint_rows = unsigned_at("joint_rows");
    auto read = [&](const char* group, const char* key, std::array<float, FeatureStats::D>& out) {
      const auto& a = j.at(group).at(key);
      if (!a.is_array() || a.size() != FeatureStats::D)
        fail(std::string(group) + "." + key + " must be an array of 13 numbers");
      for (std::size_t d = 0; d < FeatureStats::D; ++d) {
        if (!a[d].is_number()) fail(std::string(group) + "." + key + "[" + std::to_string(d) + "] is not a number");
        const double v = a[d].get<double>();
        if (!(std::abs(v) <= static_cast<double>(std::numeric_limits<float>::max())))
          fail(std::string(group) + "." + key + "[" + std::to_string(d) + "] is beyond float range");
        out[d] = static_cast<float>(v);
      }
    };
    read("root", "mean", s.root_mean);
    read("root", "std", s.root_std);
    read("joint", "mean", s.joint_mean);
    read("joint", "std", s.joint_std);
    for (std::size_t d = 0; d < FeatureStats::D; ++d)
      if (!(s.root_std[d] > 0) || !(s.joint_std[d] > 0)) fail("std must be > 0");
    return s;
  } catch (const nlohmann::json::exception& e) {
    return fail(std::string("missing or mistyped field: ") + e.what());
  }
}

}  // namespace samor::data
// ---- end samor/data/stats.hpp ----
// ---- begin samor/data/training_clips.hpp ----
// Where training clips come from, for the tokenizer and the generator alike: the procedural
// zoo (seeded) plus any directories of BVH files (read strictly unless told otherwise, then
// curated), minus excluded paths, split into training and validation by whole characters
// (held-out zoo families plus a random fraction of the other characters).
//
//   samor::data::ClipSource src;                 // 440 zoo clips (training_zoo_options), 10 % of characters held out
//   src.bvh_dirs = {"my_captures"};
//   auto clips = samor::data::load_training_clips(src, /*seed*/ 1, /*fps*/ 20);

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <set>
#include <string>
#include <utility>
#include <vector>


namespace samor::data {

/// The zoo's variation that training uses unless told otherwise: a pace that swings by up to 0.6,
/// a tremor of up to 1 degree, 30 % of the rigs in a bind pose with the bones along one axis.
/// Against the plain zoo (three seeds of `small`, 2000 steps; docs/QUALITY.md, "The zoo against
/// real capture"): the real chicken and dog 0.173 against 0.233 nMPJPE (lower in every seed),
/// real humans never trained on 0.145 against 0.148, new zoo characters 0.064 against 0.057.
inline zoo::ZooOptions training_zoo_options() {
  zoo::ZooOptions o;
  o.pace_variation = 0.6;
  o.tremor = 1.0;
  o.flat_bind_pose = 0.3;
  return o;
}

/// Where training clips come from.
struct ClipSource {
  std::string data = "zoo";  // zoo (procedural clips with captions) or none (only bvh_dirs)
  std::vector<std::string> bvh_dirs;        // directories of BVH files searched recursively
  std::vector<std::string> exclude;         // drop clips whose source path contains one of these
  std::vector<std::string> holdout_family;  // zoo families kept out of training, validated on
  int zoo_count = 440;
  double validation_fraction = 0.1;  // of the other characters
  bool lenient = false;              // read the BVH files leniently (strict by default)
  zoo::ZooOptions zoo_options = training_zoo_options();  // how far zoo clips depart from clean procedural motion
};

/// Training and validation clips.
struct TrainingClips {
  std::vector<MotionClip> train, validation;
  std::size_t validation_characters = 0;
};

/// The clips `s` names at `fps`, split by character with `seed`. `who` prefixes errors;
/// `note` receives progress and warnings (one line each; default: none).
inline TrainingClips load_training_clips(const ClipSource& s, std::uint64_t seed, double fps,
                                         const std::string& who = "samor::data::load_training_clips",
                                         const std::function<void(const std::string&)>& note = {}) {
  auto say = [&](const std::string& line) {
    if (note) note(line);
  };
  if (s.data != "zoo" && s.data != "none") throw error(who + ": --data must be zoo or none, got '" + s.data + "'");
  const std::set<std::string> families(s.holdout_family.begin(), s.holdout_family.end());
  for (const auto& f : families) {
    bool known = false;
    for (auto fam : zoo::all_families) known = known || f == zoo::family_name(fam);
    if (!known) throw error(who + ": unknown zoo family '" + f + "' in --holdout-family");
  }
  std::vector<MotionClip> clips;
  if (s.data == "zoo") {
    const auto& o = s.zoo_options;
    char variation[160] = "";
    if (o.pace_variation > 0 || o.tremor > 0 || o.heading_wander > 0 || o.flat_bind_pose > 0)
      std::snprintf(variation, sizeof variation, "; pace up to %g, tremor up to %g deg, wander up to %g rad/s, %g%% flat bind poses",
                    o.pace_variation, o.tremor, o.heading_wander, 100 * o.flat_bind_pose);
    say("building " + std::to_string(s.zoo_count) + " zoo clips (seed " + std::to_string(seed) + variation + ")...");
    clips = zoo_clips(s.zoo_count, seed, fps, s.zoo_options);
  }
  io::BvhOptions bvh;
  bvh.strict = !s.lenient;
  for (const auto& dir : s.bvh_dirs) {
    auto rep = load_bvh_directory(dir, {}, fps, bvh);
    for (const auto& w : rep.warnings) say("warning: " + w);
    say(dir + ": " + rep.summary());
    for (auto& clip : rep.clips) {
      clip.source = (std::filesystem::path(dir) / clip.source).generic_string();
      clips.push_back(std::move(clip));
    }
  }
  auto excluded = [&](const MotionClip& clip) {
    for (const auto& e : s.exclude)
      if (clip.source.find(e) != std::string::npos) return true;
    return false;
  };
  clips.erase(std::remove_if(clips.begin(), clips.end(), excluded), clips.end());
  if (clips.empty()) throw error(who + ": no training clips (use --data zoo or --bvh DIR)");
  auto by_family = split_by_predicate(clips, [&](const MotionClip& m) { return families.count(zoo_family(m)) > 0; });
  auto rest = split_by_character(by_family.train, s.validation_fraction, seed);
  TrainingClips out;
  out.train = std::move(rest.train);
  out.validation = std::move(by_family.validation);
  for (auto& v : rest.validation) out.validation.push_back(std::move(v));
  out.validation_characters = by_family.validation_characters.size() + rest.validation_characters.size();
  return out;
}

}  // namespace samor::data
// ---- end samor/data/training_clips.hpp ----
// ---- end samor/data.hpp ----
// ---- begin samor/eval.hpp ----
// Evaluation: motion reconstruction metrics in normalized units; metrics of generated motion;
// statistics of how a clip moves (the zoo against real capture); the independent evaluator of
// generated motion (a skeleton-agnostic motion descriptor, motion and text encoders trained apart).

// ---- begin samor/eval/metrics.hpp ----
// Motion reconstruction metrics (DESIGN.md, Metrics), on decoded joint positions in
// normalized units (the rest pose's largest extent is 1; canonicalize_rig for bind poses):
//   nmpjpe         mean joint-position error, each frame root-aligned
//   nmpjpe_global  mean joint-position error, global (root trajectory integrated)
//   nmpjpe_pose    mean joint-position error, each frame root-aligned and turned about the
//                  vertical by the yaw that fits it best: the body's pose alone. nmpjpe keeps
//                  the heading the decoder integrated from per-frame facing changes, so on long
//                  clips it also counts the heading's drift (a 12-second CMU clip: nmpjpe 0.17,
//                  its 2-second pieces 0.05-0.06; docs/QUALITY.md)
//   san_error      Skeleton-Aware Networks' error: global MSE / h^2, h = the tree path length
//                  from the lowest rest-pose joint to the root plus from the highest one (1,
//                  the rest pose's extent, when both are the root)
//   mpjpe_bone     global MPJPE / mean bone length
//   velocity       mean error of per-frame joint displacements
//   foot_slide     mean horizontal displacement per frame of predicted joints at frames where
//                  the reference marks them in contact with the floor
//
//   auto m = samor::eval::motion_metrics(pred_positions, true_positions, clip.skeleton, contacts);

#include <algorithm>
#include <cmath>
#include <vector>


namespace samor::eval {

/// The metrics of one clip (or a mean over clips).
struct MotionMetrics {
  double nmpjpe = 0, nmpjpe_global = 0, san_error = 0, mpjpe_bone = 0, velocity = 0, foot_slide = 0;
  double nmpjpe_pose = 0;
};

/// SAN's height h of a rest pose (J, 3): path length lowest joint -> root + highest -> root.
inline double san_height(const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest) {
  const index_t J = sk.joint_count();
  index_t lo = 0, hi = 0;
  for (index_t j = 1; j < J; ++j) {
    if (rest(j, 1) < rest(lo, 1)) lo = j;
    if (rest(j, 1) > rest(hi, 1)) hi = j;
  }
  auto chain = [&](index_t j) {
    double len = 0;
    for (int k = static_cast<int>(j); sk.parents[static_cast<std::size_t>(k)] >= 0; k = sk.parents[static_cast<std::size_t>(k)]) {
      const int p = sk.parents[static_cast<std::size_t>(k)];
      double s = 0;
      for (int a = 0; a < 3; ++a) s += (rest(k, a) - rest(p, a)) * (rest(k, a) - rest(p, a));
      len += std::sqrt(s);
    }
    return len;
  };
  return chain(lo) + chain(hi);
}

/// Metrics of predicted against reference positions (T, J, 3), normalized units, for the
/// skeleton `sk` (its tree; `rest` (J, 3) a rest pose in normalized units) with reference
/// contacts (T, J) (nonzero = in contact; may be empty: no foot slide).
inline MotionMetrics motion_metrics(const Tensor<double, dynamic_shape<3>>& pred, const Tensor<double, dynamic_shape<3>>& ref,
                                    const Skeleton& sk, const Tensor<double, dynamic_shape<2>>& rest,
                                    const Tensor<float, dynamic_shape<2>>& contacts) {
  const auto e = ref.extents();
  const index_t T = e[0], J = e[1];
  if (pred.extents() != e || e[2] != 3 || J != sk.joint_count())
    throw shape_error("samor::eval::motion_metrics: predicted " + shape_string(pred.extents()) + " and reference " +
                      shape_string(e) + " positions must both be (T, J, 3) for a skeleton of " +
                      std::to_string(sk.joint_count()) + " joints");
  if (T == 0) throw shape_error("samor::eval::motion_metrics: no frames");
  MotionMetrics m;
  double sq = 0;
  for (index_t t = 0; t < T; ++t) {
    // The yaw turning the predicted root-relative pose onto the reference best (least squares
    // in the floor plane): angle of sum(p x r, p . r) over the joints.
    double sin_sum = 0, cos_sum = 0;
    for (index_t j = 0; j < J; ++j) {
      const double px = pred(t, j, 0) - pred(t, 0, 0), pz = pred(t, j, 2) - pred(t, 0, 2);
      const double rx = ref(t, j, 0) - ref(t, 0, 0), rz = ref(t, j, 2) - ref(t, 0, 2);
      sin_sum += pz * rx - px * rz;
      cos_sum += px * rx + pz * rz;
    }
    const double yaw = std::atan2(sin_sum, cos_sum), cy = std::cos(yaw), sy = std::sin(yaw);
    for (index_t j = 0; j < J; ++j) {
      const double px = pred(t, j, 0) - pred(t, 0, 0), py = pred(t, j, 1) - pred(t, 0, 1), pz = pred(t, j, 2) - pred(t, 0, 2);
      const double qx = cy * px + sy * pz, qz = -sy * px + cy * pz;  // turned about +Y by yaw
      const double dx = qx - (ref(t, j, 0) - ref(t, 0, 0)), dy = py - (ref(t, j, 1) - ref(t, 0, 1)),
                   dz = qz - (ref(t, j, 2) - ref(t, 0, 2));
      m.nmpjpe_pose += std::sqrt(dx * dx + dy * dy + dz * dz);
    }
  }
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) {
      double a = 0, g = 0;
      for (int k = 0; k < 3; ++k) {
        const double dg = pred(t, j, k) - ref(t, j, k);
        const double da = (pred(t, j, k) - pred(t, 0, k)) - (ref(t, j, k) - ref(t, 0, k));
        g += dg * dg;
        a += da * da;
      }
      m.nmpjpe += std::sqrt(a);
      m.nmpjpe_global += std::sqrt(g);
      sq += g;
    }
  const double n = static_cast<double>(T * J);
  m.nmpjpe /= n;
  m.nmpjpe_global /= n;
  m.nmpjpe_pose /= n;
  double h = san_height(sk, rest);
  if (!(h > 1e-6)) h = 1;  // lowest and highest joint are the root (a snake lying flat): the extent
  m.san_error = (sq / n) / (h * h);
  double bones = 0;
  index_t nb = 0;
  for (index_t j = 0; j < J; ++j) {
    const int p = sk.parents[static_cast<std::size_t>(j)];
    if (p < 0) continue;
    double s = 0;
    for (int a = 0; a < 3; ++a) s += (rest(j, a) - rest(p, a)) * (rest(j, a) - rest(p, a));
    bones += std::sqrt(s);
    ++nb;
  }
  m.mpjpe_bone = nb && bones > 0 ? m.nmpjpe_global / (bones / static_cast<double>(nb)) : 0;
  if (T > 1) {
    double v = 0;
    double slide = 0;
    index_t contacts_seen = 0;
    for (index_t t = 1; t < T; ++t)
      for (index_t j = 0; j < J; ++j) {
        double s = 0;
        for (int k = 0; k < 3; ++k) {
          const double d = (pred(t, j, k) - pred(t - 1, j, k)) - (ref(t, j, k) - ref(t - 1, j, k));
          s += d * d;
        }
        v += std::sqrt(s);
        if (contacts.size() && contacts(t, j) != 0 && contacts(t - 1, j) != 0) {
          const double dx = pred(t, j, 0) - pred(t - 1, j, 0), dz = pred(t, j, 2) - pred(t - 1, j, 2);
          slide += std::sqrt(dx * dx + dz * dz);
          ++contacts_seen;
        }
      }
    m.velocity = v / static_cast<double>((T - 1) * J);
    m.foot_slide = contacts_seen ? slide / static_cast<double>(contacts_seen) : 0;
  }
  return m;
}

/// Running mean of metrics.
struct MetricsMean {
  MotionMetrics sum;
  index_t count = 0;
  void add(const MotionMetrics& m) {
    sum.nmpjpe += m.nmpjpe;
    sum.nmpjpe_global += m.nmpjpe_global;
    sum.nmpjpe_pose += m.nmpjpe_pose;
    sum.san_error += m.san_error;
    sum.mpjpe_bone += m.mpjpe_bone;
    sum.velocity += m.velocity;
    sum.foot_slide += m.foot_slide;
    ++count;
  }
  MotionMetrics mean() const {
    MotionMetrics m = sum;
    if (!count) return m;
    const double k = 1.0 / static_cast<double>(count);
    m.nmpjpe *= k;
    m.nmpjpe_global *= k;
    m.nmpjpe_pose *= k;
    m.san_error *= k;
    m.mpjpe_bone *= k;
    m.velocity *= k;
    m.foot_slide *= k;
    return m;
  }
};

}  // namespace samor::eval
// ---- end samor/eval/metrics.hpp ----
// ---- begin samor/eval/generation_metrics.hpp ----
// Metrics of generated motion, over embeddings (N, E) of motions and of their captions
// (the generator's retrieval space, or any other):
//  - R-precision (text-to-motion retrieval, as HumanML3D's evaluation): for each motion, its
//    own caption among `pool - 1` others drawn at random; top-1 and top-3 hit rates of the
//    caption ranked by Euclidean distance to the motion.
//  - Diversity: the mean distance between random pairs of motion embeddings.
//  - Frechet distance between two sets: |mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_a^1/2 S_b S_a^1/2)^1/2),
//    the covariance square roots from symmetric eigendecompositions (double).

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Dense>


namespace samor::eval {

struct RetrievalScore {
  double top1 = 0, top3 = 0;
  index_t queries = 0, pool = 0;
  std::vector<index_t> closer;  // per motion row: distractors nearer than its own caption (0: top-1), -1 without any
};

namespace detail {
inline double row_distance(const Tensor<double, dynamic_shape<2>>& a, index_t i, const Tensor<double, dynamic_shape<2>>& b, index_t j) {
  double s = 0;
  for (index_t e = 0; e < a.extents()[1]; ++e) {
    const double d = a(i, e) - b(j, e);
    s += d * d;
  }
  return std::sqrt(s);
}
// Templates (here and below) so that including this header instantiates no Eigen solver.
template <class Real>
Eigen::MatrixXd as_matrix(const Tensor<Real, dynamic_shape<2>>& x) {  // (N, E) in double
  Eigen::MatrixXd m(x.extents()[0], x.extents()[1]);
  for (index_t i = 0; i < x.extents()[0]; ++i)
    for (index_t j = 0; j < x.extents()[1]; ++j) m(i, j) = static_cast<double>(x(i, j));
  return m;
}
// Square roots of eigenvalues clamped at 0 (scalar: Eigen's AVX-512 packet sqrt trips a GCC 12
// false uninitialized warning inside its own intrinsic headers).
template <class Vector>
Eigen::VectorXd sqrt_clamped(const Vector& v) {
  Eigen::VectorXd out(v.size());
  for (Eigen::Index i = 0; i < v.size(); ++i) out(i) = std::sqrt(std::max(0.0, v(i)));
  return out;
}
template <class Matrix>
Eigen::MatrixXd psd_sqrt(const Matrix& s) {
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(s);
  const Eigen::VectorXd ev = sqrt_clamped(es.eigenvalues());
  return es.eigenvectors() * ev.asDiagonal() * es.eigenvectors().transpose();
}
}  // namespace detail

/// motion (N, E), text (N, E): row i of each belongs together. Captions that are identical
/// text should not be drawn as each other's distractors: `group[i]` (N ids, e.g. the caption
/// index) excludes distractors of the same group; empty means all rows differ.
inline RetrievalScore r_precision(const Tensor<double, dynamic_shape<2>>& motion, const Tensor<double, dynamic_shape<2>>& text,
                                  index_t pool, Rng& rng, const std::vector<index_t>& group = {}) {
  const index_t N = motion.extents()[0];
  if (text.extents() != motion.extents()) throw shape_error("samor::eval::r_precision: motion and text embeddings differ in shape");
  if (pool < 2 || N < 2) throw error("samor::eval::r_precision: needs a pool of at least 2 and 2 samples");
  RetrievalScore r;
  r.pool = pool;
  r.closer.assign(static_cast<std::size_t>(N), -1);
  for (index_t i = 0; i < N; ++i) {
    std::vector<index_t> cand;
    for (index_t j = 0; j < N; ++j)
      if (j != i && (group.empty() || group[static_cast<std::size_t>(j)] != group[static_cast<std::size_t>(i)])) cand.push_back(j);
    if (cand.empty()) continue;
    // pool - 1 distractors (fewer when there are not enough), partial Fisher-Yates.
    const index_t m = std::min<index_t>(pool - 1, static_cast<index_t>(cand.size()));
    for (index_t k = 0; k < m; ++k)
      std::swap(cand[static_cast<std::size_t>(k)], cand[static_cast<std::size_t>(k + static_cast<index_t>(rng.below(cand.size() - static_cast<std::size_t>(k))))]);
    const double own = detail::row_distance(motion, i, text, i);
    index_t closer = 0;
    for (index_t k = 0; k < m; ++k) closer += detail::row_distance(motion, i, text, cand[static_cast<std::size_t>(k)]) < own;
    r.top1 += closer < 1;
    r.top3 += closer < 3;
    r.closer[static_cast<std::size_t>(i)] = closer;
    ++r.queries;
  }
  if (r.queries) {
    r.top1 /= static_cast<double>(r.queries);
    r.top3 /= static_cast<double>(r.queries);
  }
  return r;
}

/// Mean distance between `pairs` random pairs of distinct rows of x (N, E), N >= 2.
inline double diversity(const Tensor<double, dynamic_shape<2>>& x, index_t pairs, Rng& rng) {
  const index_t N = x.extents()[0];
  if (N < 2 || pairs < 1) throw error("samor::eval::diversity: needs 2 samples and at least one pair");
  double s = 0;
  for (index_t p = 0; p < pairs; ++p) {
    const auto i = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(N)));
    auto j = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(N - 1)));
    if (j >= i) ++j;
    s += detail::row_distance(x, i, x, j);
  }
  return s / static_cast<double>(pairs);
}

/// Frechet distance between the Gaussians fitted to the rows of a (N, E) and b (M, E),
/// computed in double whatever Real is.
template <class Real>
double frechet_distance(const Tensor<Real, dynamic_shape<2>>& a, const Tensor<Real, dynamic_shape<2>>& b) {
  if (a.extents()[1] != b.extents()[1]) throw shape_error("samor::eval::frechet_distance: embeddings of different widths");
  if (a.extents()[0] < 2 || b.extents()[0] < 2) throw error("samor::eval::frechet_distance: needs at least 2 samples per set");
  const Eigen::MatrixXd A = detail::as_matrix(a), Bm = detail::as_matrix(b);
  const Eigen::RowVectorXd ma = A.colwise().mean(), mb = Bm.colwise().mean();
  const Eigen::MatrixXd ca = A.rowwise() - ma, cb = Bm.rowwise() - mb;
  const Eigen::MatrixXd sa = ca.transpose() * ca / static_cast<double>(A.rows() - 1);
  const Eigen::MatrixXd sb = cb.transpose() * cb / static_cast<double>(Bm.rows() - 1);
  const Eigen::MatrixXd ra = detail::psd_sqrt(sa);
  const Eigen::MatrixXd mid = ra * sb * ra;
  const Eigen::MatrixXd sym = 0.5 * (mid + mid.transpose());
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(sym);
  const double tr_sqrt = detail::sqrt_clamped(es.eigenvalues()).sum();
  return (ma - mb).squaredNorm() + sa.trace() + sb.trace() - 2 * tr_sqrt;
}

}  // namespace samor::eval
// ---- end samor/eval/generation_metrics.hpp ----
// ---- begin samor/eval/motion_statistics.hpp ----
// Statistics that say how a clip moves (how fast, how far from its rest pose, how smooth, how
// regular, how it meets the floor), and how far apart two sets of clips are on each: the
// procedural zoo against real capture (issue 17: "a zoo-vs-real distance per statistic").
// Every length is in normalized units of the clip's canonical frame (canonicalize_rig: the rest
// pose's largest extent is 1), every rate per second.
//
//   const auto s = samor::eval::motion_statistics(canonicalize_rig(sk, m, 20.0, RigFacing::root_z));
//   double d = samor::eval::ks_distance(zoo_values, real_values);  // 0 (same) .. 1 (disjoint)

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <limits>
#include <vector>


namespace samor::eval {

/// What one statistic measures.
struct MotionStatisticInfo {
  const char* name;
  const char* unit;
  const char* what;
};

/// Index of each statistic in MotionStatistics::values and motion_statistic_info.
namespace motion_stat {
enum Index : std::size_t {
  joints, seconds, root_speed, root_speed_variation, turn_rate, root_height_range, joint_speed, angular_speed,
  pose_range, rest_rotation, rest_distance, jerk_ratio, contact_fraction, planted_slide, periodicity
};
}  // namespace motion_stat

inline constexpr std::size_t motion_statistic_count = 15;

/// The statistics, in the order of MotionStatistics::values.
inline constexpr std::array<MotionStatisticInfo, motion_statistic_count> motion_statistic_info = {{
    {"joints", "", "joints in the rig"},
    {"seconds", "s", "length of the clip"},
    {"root_speed", "1/s", "mean horizontal speed of the root"},
    {"root_speed_variation", "", "std / mean of the root's horizontal speed over 0.5 s windows (moving clips)"},
    {"turn_rate", "rad/s", "mean absolute change of the facing"},
    {"root_height_range", "", "5th to 95th percentile of the root's height"},
    {"joint_speed", "1/s", "mean speed of the joints relative to the root, in the facing frame"},
    {"angular_speed", "rad/s", "mean rotation speed of the joints relative to their parents"},
    {"pose_range", "", "mean RMS distance of each joint from its mean place (root-relative, facing frame)"},
    {"rest_rotation", "deg", "mean angle of the joints' local rotations from the rest pose's"},
    {"rest_distance", "", "mean distance of the mean pose's joints from the standing pose's (root-relative)"},
    {"jerk_ratio", "", "mean |third difference| / mean |first difference| of joint positions (noise)"},
    {"contact_fraction", "", "frames with some joint on the floor and nearly still"},
    {"planted_slide", "1/s", "median horizontal speed of the lowest joint while it touches the floor"},
    {"periodicity", "", "highest autocorrelation of the pose at lags of 0.4 to 2.5 s (1: repeats exactly)"},
}};

/// One clip's statistics; NaN where a statistic is not defined for it (too short to tell, or a
/// clip that does not travel for root_speed_variation).
struct MotionStatistics {
  std::array<double, motion_statistic_count> values{};
};

namespace detail {
inline double rotation_angle(const Mat3& r) {
  const double c = (r[0][0] + r[1][1] + r[2][2] - 1) / 2;
  return std::acos(std::clamp(c, -1.0, 1.0));
}
inline double quantile(std::vector<double> v, double q) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::sort(v.begin(), v.end());
  const double x = q * static_cast<double>(v.size() - 1);
  const auto i = static_cast<std::size_t>(x);
  const double f = x - static_cast<double>(i);
  return i + 1 < v.size() ? v[i] * (1 - f) + v[i + 1] * f : v[i];
}
}  // namespace detail

/// The statistics of a clip in its canonical frame. `standing`: the rig's standing pose
/// (standing_pose(c)), for rest_distance.
inline MotionStatistics motion_statistics(const CanonicalClip& c, const StandingPose& standing) {
  constexpr double nan = std::numeric_limits<double>::quiet_NaN();
  const index_t T = c.positions.extent(0), J = c.positions.extent(1);
  const double fps = c.frame.fps, dt = 1 / fps;
  MotionStatistics out;
  out.values.fill(nan);
  auto set = [&](motion_stat::Index s, double v) { out.values[s] = v; };
  set(motion_stat::joints, static_cast<double>(J));
  set(motion_stat::seconds, static_cast<double>(T) * dt);
  if (T < 2 || J < 1) return out;

  // The facing of every frame and the joints relative to the root in its facing frame.
  std::vector<double> yaw(static_cast<std::size_t>(T));
  for (index_t t = 0; t < T; ++t) yaw[static_cast<std::size_t>(t)] = facing_yaw(c.global_rotations[static_cast<std::size_t>(t * J)], c.frame.root_left);
  Tensor<double, dynamic_shape<3>> local({T, J, 3});  // (T, J, 3) root-relative, facing frame
  for (index_t t = 0; t < T; ++t) {
    const double cy = std::cos(yaw[static_cast<std::size_t>(t)]), sy = std::sin(yaw[static_cast<std::size_t>(t)]);
    for (index_t j = 0; j < J; ++j) {
      const double x = c.positions(t, j, 0) - c.positions(t, 0, 0), y = c.positions(t, j, 1) - c.positions(t, 0, 1),
                   z = c.positions(t, j, 2) - c.positions(t, 0, 2);
      local(t, j, 0) = cy * x - sy * z;  // R_y(-yaw)
      local(t, j, 1) = y;
      local(t, j, 2) = sy * x + cy * z;
    }
  }

  // The root: speed, its variation, turning, height.
  std::vector<double> speed(static_cast<std::size_t>(T - 1)), height(static_cast<std::size_t>(T));
  double turn = 0;
  for (index_t t = 0; t + 1 < T; ++t) {
    const double dx = c.positions(t + 1, 0, 0) - c.positions(t, 0, 0), dz = c.positions(t + 1, 0, 2) - c.positions(t, 0, 2);
    speed[static_cast<std::size_t>(t)] = std::hypot(dx, dz) * fps;
    turn += std::abs(samor::detail::wrap_angle(yaw[static_cast<std::size_t>(t + 1)] - yaw[static_cast<std::size_t>(t)])) * fps;
  }
  for (index_t t = 0; t < T; ++t) height[static_cast<std::size_t>(t)] = c.positions(t, 0, 1);
  double mean_speed = 0;
  for (double s : speed) mean_speed += s;
  mean_speed /= static_cast<double>(speed.size());
  set(motion_stat::root_speed, mean_speed);
  set(motion_stat::turn_rate, turn / static_cast<double>(T - 1));
  set(motion_stat::root_height_range, detail::quantile(height, 0.95) - detail::quantile(height, 0.05));
  const index_t w = std::max<index_t>(1, static_cast<index_t>(std::lround(0.5 * fps)));  // 0.5 s
  if (mean_speed > 0.05 && T - 1 >= 2 * w) {
    std::vector<double> windows;
    for (index_t t = 0; t + w <= T - 1; t += w) {
      double s = 0;
      for (index_t k = 0; k < w; ++k) s += speed[static_cast<std::size_t>(t + k)];
      windows.push_back(s / static_cast<double>(w));
    }
    double m = 0, v = 0;
    for (double s : windows) m += s;
    m /= static_cast<double>(windows.size());
    for (double s : windows) v += (s - m) * (s - m);
    set(motion_stat::root_speed_variation, std::sqrt(v / static_cast<double>(windows.size())) / m);
  }

  // The joints: speed, rotation speed, range, rotation from rest, smoothness.
  double jspeed = 0, aspeed = 0, rest_rot = 0, d1 = 0, d3 = 0;
  index_t n_d3 = 0;
  for (index_t j = 1; j < J; ++j) {
    for (index_t t = 0; t + 1 < T; ++t) {
      double s = 0;
      for (int a = 0; a < 3; ++a) s += (local(t + 1, j, a) - local(t, j, a)) * (local(t + 1, j, a) - local(t, j, a));
      jspeed += std::sqrt(s) * fps;
      d1 += std::sqrt(s);
      const Mat3& r0 = c.local_rotations[static_cast<std::size_t>(t * J + j)];
      const Mat3& r1 = c.local_rotations[static_cast<std::size_t>((t + 1) * J + j)];
      aspeed += detail::rotation_angle(transpose(r0) * r1) * fps;
    }
    for (index_t t = 0; t < T; ++t) rest_rot += rad_to_deg(detail::rotation_angle(c.local_rotations[static_cast<std::size_t>(t * J + j)]));
    for (index_t t = 0; t + 3 < T; ++t) {
      double s = 0;
      for (int a = 0; a < 3; ++a) {
        const double v = local(t + 3, j, a) - 3 * local(t + 2, j, a) + 3 * local(t + 1, j, a) - local(t, j, a);
        s += v * v;
      }
      d3 += std::sqrt(s);
      ++n_d3;
    }
  }
  if (J > 1) {
    const double pairs = static_cast<double>((J - 1) * (T - 1));
    set(motion_stat::joint_speed, jspeed / pairs);
    set(motion_stat::angular_speed, aspeed / pairs);
    set(motion_stat::rest_rotation, rest_rot / static_cast<double>((J - 1) * T));
    if (n_d3 > 0 && d1 > 0) set(motion_stat::jerk_ratio, (d3 / static_cast<double>(n_d3)) / (d1 / pairs));
  }
  Tensor<double, dynamic_shape<2>> mean_pose({J, 3});  // (J, 3) root-relative, facing frame
  mean_pose.fill(0.0);
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) mean_pose(j, a) += local(t, j, a) / static_cast<double>(T);
  double range = 0;
  for (index_t j = 1; j < J; ++j) {
    double s = 0;
    for (index_t t = 0; t < T; ++t)
      for (int a = 0; a < 3; ++a) s += (local(t, j, a) - mean_pose(j, a)) * (local(t, j, a) - mean_pose(j, a));
    range += std::sqrt(s / static_cast<double>(T));
  }
  if (J > 1) set(motion_stat::pose_range, range / static_cast<double>(J - 1));
  {
    const auto anchor = standing_anchor(c, standing);  // (J, 3), root above the origin, facing +Z
    double d = 0;
    for (index_t j = 1; j < J; ++j) {
      double s = 0;
      for (int a = 0; a < 3; ++a) {
        const double v = (anchor(j, a) - anchor(0, a)) - mean_pose(j, a);
        s += v * v;
      }
      d += std::sqrt(s);
    }
    if (J > 1) set(motion_stat::rest_distance, d / static_cast<double>(J - 1));
  }

  // The floor: contacts (the feature codec's own label, encode_features' last column) and how
  // the planted joint slides.
  const auto features = encode_features(c);  // (T, J, 13)
  const ContactOptions contact;
  index_t contact_frames = 0;
  std::vector<double> slide;
  for (index_t t = 0; t < T; ++t) {
    const index_t u = t + 1 < T ? t + 1 : t - 1;  // the last frame looks back
    bool any = false;
    index_t lowest = 0;
    for (index_t j = 0; j < J; ++j) {
      if (c.positions(t, j, 1) < c.positions(t, lowest, 1)) lowest = j;
      any = any || features(t, j, 12) > 0.5f;
    }
    contact_frames += any ? 1 : 0;
    if (c.positions(t, lowest, 1) <= contact.height / 2)
      slide.push_back(std::hypot(c.positions(u, lowest, 0) - c.positions(t, lowest, 0), c.positions(u, lowest, 2) - c.positions(t, lowest, 2)) * fps);
  }
  set(motion_stat::contact_fraction, static_cast<double>(contact_frames) / static_cast<double>(T));
  if (!slide.empty()) set(motion_stat::planted_slide, detail::quantile(slide, 0.5));

  // Regularity: the pose's autocorrelation (joints about their mean places) at gait-like lags.
  const index_t lag_lo = static_cast<index_t>(std::lround(0.4 * fps));
  const index_t lag_hi = std::min<index_t>(static_cast<index_t>(std::lround(2.5 * fps)), T / 2);
  if (lag_lo >= 1 && lag_hi >= lag_lo && range > 0) {
    double best = -1;
    for (index_t lag = lag_lo; lag <= lag_hi; ++lag) {
      double xy = 0, xx = 0, yy = 0;
      for (index_t t = 0; t + lag < T; ++t)
        for (index_t j = 1; j < J; ++j)
          for (int a = 0; a < 3; ++a) {
            const double x = local(t, j, a) - mean_pose(j, a), y = local(t + lag, j, a) - mean_pose(j, a);
            xy += x * y;
            xx += x * x;
            yy += y * y;
          }
      if (xx > 0 && yy > 0) best = std::max(best, xy / std::sqrt(xx * yy));
    }
    if (best > -1) set(motion_stat::periodicity, best);
  }
  return out;
}

/// motion_statistics with the clip's own standing pose.
inline MotionStatistics motion_statistics(const CanonicalClip& c) { return motion_statistics(c, standing_pose(c)); }

/// The two-sample Kolmogorov-Smirnov distance between two samples (NaNs left out): the largest
/// gap between their empirical distribution functions, 0 for the same distribution, 1 for
/// samples that do not overlap. NaN when either sample has no finite value.
inline double ks_distance(std::vector<double> a, std::vector<double> b) {
  auto finite = [](std::vector<double>& v) {
    v.erase(std::remove_if(v.begin(), v.end(), [](double x) { return !std::isfinite(x); }), v.end());
    std::sort(v.begin(), v.end());
  };
  finite(a);
  finite(b);
  if (a.empty() || b.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::size_t i = 0, k = 0;
  double d = 0;
  while (i < a.size() && k < b.size()) {
    const double x = std::min(a[i], b[k]);
    while (i < a.size() && a[i] <= x) ++i;
    while (k < b.size() && b[k] <= x) ++k;
    d = std::max(d, std::abs(static_cast<double>(i) / static_cast<double>(a.size()) - static_cast<double>(k) / static_cast<double>(b.size())));
  }
  return d;
}

/// A quantile (0..1, linear between order statistics) of the finite values; NaN when none.
inline double finite_quantile(std::vector<double> v, double q) {
  v.erase(std::remove_if(v.begin(), v.end(), [](double x) { return !std::isfinite(x); }), v.end());
  return detail::quantile(std::move(v), q);
}

}  // namespace samor::eval
// ---- end samor/eval/motion_statistics.hpp ----
// ---- begin samor/eval/motion_descriptor.hpp ----
// A description of motion that is the same size for every skeleton: what the independent
// evaluator of generated motion reads (motion_text_evaluator.hpp). Whatever the rig, each frame
// becomes descriptor_dim numbers from the clip codec's features (skeleton/features.hpp, canonical
// units: extent 1, Y up, facing +Z) and the rig's part slots:
//
//   root (11):            facing change per frame, root height, root velocity (3) in the facing
//                         frame, the root's 6D rotation (6)
//   per part slot (8 x 14): present (1 when some joint of the rig has weight in the slot),
//                         the slot's mean position (3) and velocity (3) relative to the root,
//                         weighted by the joints' slot labels, its mean contact (1), and the
//                         position (3) and velocity (3) of its tip: the joint of the slot farthest
//                         from the root in the standing pose (a hand, a wing tip, a tail's end)
//
// A slot the rig lacks is all zeros. Joint 0 (the root) enters only the root's numbers. The
// descriptor sees neither the tokenizer's codes nor its learned features, so a model that grades
// generated motion through it does not grade the generator by the generator's own yardstick.
//
//   auto d = samor::eval::motion_descriptor(clip.features, clip.slots.labels, clip.rest);  // (T, 123)

#include <cmath>
#include <string>
#include <vector>


namespace samor::eval {

inline constexpr index_t descriptor_root_dim = 11;
inline constexpr index_t descriptor_slot_dim = 14;
inline constexpr index_t descriptor_dim = descriptor_root_dim + part_slot_count * descriptor_slot_dim;  // 123

/// features (T, J, 13) in canonical units (a clip's `features`, or a tokenizer's decoded
/// features on that clip's rig), labels (J, 8) soft part-slot weights, rest (J, 3) the rig's
/// standing pose -> (T, descriptor_dim). Throws shape_error when the shapes disagree.
inline Tensor<float, dynamic_shape<2>> motion_descriptor(const Tensor<float, dynamic_shape<3>>& features,
                                                         const Tensor<float, dynamic_shape<2>>& labels,
                                                         const Tensor<float, dynamic_shape<2>>& rest) {
  const index_t T = features.extents()[0], J = features.extents()[1];
  if (features.extents()[2] != feature_dim) throw shape_error("samor::eval::motion_descriptor: features need 13 channels");
  if (labels.extents()[0] != J || labels.extents()[1] != part_slot_count)
    throw shape_error("samor::eval::motion_descriptor: labels " + shape_string(labels.extents()) + " for " + std::to_string(J) +
                      " joints (expected (J, 8))");
  if (rest.extents()[0] != J || rest.extents()[1] != 3)
    throw shape_error("samor::eval::motion_descriptor: rest pose " + shape_string(rest.extents()) + " for " + std::to_string(J) +
                      " joints (expected (J, 3))");
  // Per slot: the total label weight and the tip (the hard member farthest from the root at rest).
  std::vector<double> weight(part_slot_count, 0.0), tip_distance(part_slot_count, -1.0);
  std::vector<index_t> tip(part_slot_count, -1);
  for (index_t j = 1; j < J; ++j) {
    int best = 0;
    for (int s = 0; s < part_slot_count; ++s) {
      weight[static_cast<std::size_t>(s)] += labels(j, s);
      if (labels(j, s) > labels(j, best)) best = s;
    }
    if (!(labels(j, best) > 0)) continue;
    double d2 = 0;
    for (int a = 0; a < 3; ++a) d2 += (rest(j, a) - rest(0, a)) * (rest(j, a) - rest(0, a));
    if (d2 > tip_distance[static_cast<std::size_t>(best)]) {
      tip_distance[static_cast<std::size_t>(best)] = d2;
      tip[static_cast<std::size_t>(best)] = j;
    }
  }
  Tensor<float, dynamic_shape<2>> out({T, descriptor_dim});  // zeros
  for (index_t t = 0; t < T; ++t) {
    out(t, 0) = features(t, 0, 0);
    out(t, 1) = features(t, 0, 1);
    for (int a = 0; a < 3; ++a) out(t, 2 + a) = features(t, 0, 9 + a);
    for (int a = 0; a < 6; ++a) out(t, 5 + a) = features(t, 0, 3 + a);
    for (int s = 0; s < part_slot_count; ++s) {
      const double w = weight[static_cast<std::size_t>(s)];
      if (!(w > 0)) continue;
      const index_t o = descriptor_root_dim + s * descriptor_slot_dim;
      double acc[7] = {0, 0, 0, 0, 0, 0, 0};
      for (index_t j = 1; j < J; ++j) {
        const double l = labels(j, s);
        if (l == 0) continue;
        for (int a = 0; a < 3; ++a) {
          acc[a] += l * features(t, j, a);
          acc[3 + a] += l * features(t, j, 9 + a);
        }
        acc[6] += l * features(t, j, 12);
      }
      out(t, o) = 1;
      for (int i = 0; i < 7; ++i) out(t, o + 1 + i) = static_cast<float>(acc[i] / w);
      if (const index_t k = tip[static_cast<std::size_t>(s)]; k >= 0)
        for (int a = 0; a < 3; ++a) {
          out(t, o + 8 + a) = features(t, k, a);
          out(t, o + 11 + a) = features(t, k, 9 + a);
        }
    }
  }
  return out;
}

}  // namespace samor::eval
// ---- end samor/eval/motion_descriptor.hpp ----
// ---- begin samor/eval/motion_text_evaluator.hpp ----
// The independent evaluator of generated motion, as HumanML3D's evaluator is to text-to-motion:
// a motion encoder and a text encoder trained contrastively (symmetric InfoNCE) on captioned
// clips, apart from any generator, so that R-precision and the Frechet distance of generated
// motion are measured in a space the generator never shaped.
//
//   motion: descriptors (B, L, 123) (motion_descriptor.hpp: any rig, the same size), standardized
//           by the training set's statistics -> Linear -> GELU -> 2 x [Conv1d k4 s2 -> GELU]
//           (L / 4 steps) -> mean over time -> LayerNorm -> Linear -> L2-normalized (B, E)
//   text:   each caption's bag of hashed words, character trigrams and word pairs (its own
//           table and salts, no transformer: not the generator's encoder) -> mean -> Linear ->
//           GELU -> Linear -> L2-normalized (B, E)
//
// It reads motion, not tokens: a generated clip is graded after the tokenizer decodes it, as a
// user would see it, and a real clip as it was captured.
//
//   samor::eval::MotionTextEvaluator<float> ev(samor::eval::EvaluatorConfig::named("small"), 1);
//   auto zm = ev.embed_motions({samor::eval::motion_descriptor(clip.features, clip.slots.labels, clip.rest)});  // (1, E)
//   auto zt = ev.embed_texts({clip.caption});                                                                   // (1, E)

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

// ---- begin samor/generator/text_encoder.hpp ----
// The built-in text encoder of the generator: a caption becomes lower-case words
// ("A spider scuttles to the left, quickly!" -> a spider scuttles to the left quickly),
// each word the mean of hashed rows for the word and its character trigrams (fastText style, as the joint names), plus a sinusoidal
// word position, then a small pre-LN transformer with a padding mask and a masked mean over
// the words, layer-normalized -> one (d) vector per caption. It is trained with the
// generator; precomputed sentence vectors can replace it (text_table.hpp).

#include <algorithm>
#include <cctype>
#include <string>
#include <string_view>
#include <vector>

// ---- begin samor/tokenizer/name_embedding.hpp ----
// Joint-name embeddings, fastText style: a normalized name ("left fore arm") becomes the
// mean of learned rows for its word pieces, the character trigrams of each piece ("<fo",
// "for", "ore", "re>") and its side, all hashed into one table. Row 0 is the learned
// "unknown" embedding: a name without pieces, or every name of a skeleton hit by name
// dropout, maps to it alone.
//
// The embedder is pluggable: anything with the same operator() (B skeletons' names ->
// (B * Jmax, dim) rows) can replace it, e.g. a table of precomputed CLIP vectors.

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>


namespace samor::model {

namespace detail {
inline std::uint64_t fnv1a(std::string_view s, std::uint64_t h = 0xcbf29ce484222325ULL) noexcept {
  for (unsigned char c : s) {
    h ^= c;
    h *= 0x100000001b3ULL;
  }
  return h;
}
}  // namespace detail

/// The table rows a normalized name pools: side row (1 left, 2 right), then one row per word
/// piece and per character trigram, hashed into rows 3 .. buckets - 1. No side and no
/// pieces: the unknown row 0.
inline std::vector<index_t> name_rows(const NormalizedName& n, index_t buckets) {
  std::vector<index_t> rows;
  const auto hashed = [&](std::string_view kind, std::string_view text) {
    const std::uint64_t h = detail::fnv1a(text, detail::fnv1a(kind));
    return static_cast<index_t>(3 + h % static_cast<std::uint64_t>(buckets - 3));
  };
  if (n.side == NameSide::left) rows.push_back(1);
  if (n.side == NameSide::right) rows.push_back(2);
  for (const auto& p : n.pieces) {
    rows.push_back(hashed("w:", p));
    const std::string framed = "<" + p + ">";
    for (std::size_t i = 0; i + 3 <= framed.size(); ++i) rows.push_back(hashed("g:", std::string_view(framed).substr(i, 3)));
  }
  if (rows.empty()) rows.push_back(0);  // no name at all: unknown
  return rows;
}

/// Learned name embeddings pooled per joint.
template <class T>
struct NameEmbedding {
  Parameter<T, 2> table;  // (buckets, dim)

  NameEmbedding(Rng& rng, index_t buckets, index_t dim) : table({buckets, dim}) {
    if (buckets < 8) throw error("samor::model::NameEmbedding: needs at least 8 buckets");
    fill_normal(table.value, rng, 0.0, 0.1);
    table.zero_grad();
  }
  index_t buckets() const { return table.value.extents()[0]; }

  /// names: B lists (at most Jmax each); dropped[b]: skeleton b's names are all unknown.
  /// -> (B * Jmax, dim); padded joints get the unknown row (they are masked downstream).
  Var<T, 2> operator()(Tape<T>& tape, const std::vector<std::vector<NormalizedName>>& names, index_t Jmax,
                       const std::vector<bool>& dropped) {
    std::vector<index_t> idx, off{0};
    for (std::size_t b = 0; b < names.size(); ++b)
      for (index_t j = 0; j < Jmax; ++j) {
        const bool real = j < static_cast<index_t>(names[b].size());
        if (real && !(b < dropped.size() && dropped[b])) {
          const auto rows = name_rows(names[b][static_cast<std::size_t>(j)], buckets());
          idx.insert(idx.end(), rows.begin(), rows.end());
        } else {
          idx.push_back(0);
        }
        off.push_back(static_cast<index_t>(idx.size()));
      }
    return embedding_bag_mean(tape.parameter(table), idx, off);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "table"), table);
  }
};

}  // namespace samor::model
// ---- end samor/tokenizer/name_embedding.hpp ----
// ---- begin samor/tokenizer/time_embedding.hpp ----
// Sinusoidal position features (Vaswani et al.): step t, channel pair i ->
// sin(t f_i), cos(t f_i) with f_i = 10000^(-2 i / d). Used for time steps of the tokenizer
// and the generator and for word positions of the text encoder.

#include <cmath>
#include <map>
#include <utility>


namespace samor::model {

/// Sinusoidal embedding of time steps 0 .. steps - 1: (steps, d). Computed once per (steps, d)
/// and thread (every forward pass of a model asks for the same few shapes).
inline Tensor<float, dynamic_shape<2>> time_embedding(index_t steps, index_t d) {
  thread_local std::map<std::pair<index_t, index_t>, Tensor<float, dynamic_shape<2>>> cache;
  const auto key = std::make_pair(steps, d);
  if (const auto it = cache.find(key); it != cache.end()) return it->second;
  Tensor<float, dynamic_shape<2>> e({steps, d});
  for (index_t t = 0; t < steps; ++t)
    for (index_t i = 0; i < d / 2; ++i) {
      const double f = std::pow(10000.0, -2.0 * static_cast<double>(i) / static_cast<double>(d));
      e(t, 2 * i) = static_cast<float>(std::sin(static_cast<double>(t) * f));
      e(t, 2 * i + 1) = static_cast<float>(std::cos(static_cast<double>(t) * f));
    }
  if (cache.size() < 64) cache.emplace(key, e);
  return e;
}

}  // namespace samor::model
// ---- end samor/tokenizer/time_embedding.hpp ----

namespace samor::model {

/// The words of a text: maximal runs of letters and digits, lower-cased, in order.
inline std::vector<std::string> text_words(std::string_view text) {
  std::vector<std::string> out;
  std::string cur;
  for (char ch : text) {
    const auto c = static_cast<unsigned char>(ch);
    if (std::isalnum(c)) {
      cur += static_cast<char>(std::tolower(c));
    } else if (!cur.empty()) {
      out.push_back(std::move(cur));
      cur.clear();
    }
  }
  if (!cur.empty()) out.push_back(std::move(cur));
  return out;
}

/// The table rows one word pools: the word's own hashed row and one per character trigram of
/// "<word>", all in rows 1 .. buckets - 1 (row 0 stands for padding).
inline std::vector<index_t> word_rows(const std::string& word, index_t buckets) {
  const auto hashed = [&](std::string_view kind, std::string_view s) {
    return static_cast<index_t>(1 + detail::fnv1a(s, detail::fnv1a(kind)) % static_cast<std::uint64_t>(buckets - 1));
  };
  std::vector<index_t> rows{hashed("w:", word)};
  const std::string framed = "<" + word + ">";
  for (std::size_t i = 0; i + 3 <= framed.size(); ++i) rows.push_back(hashed("g:", std::string_view(framed).substr(i, 3)));
  return rows;
}

template <class T>
struct TextEncoder {
  index_t d = 0, max_words = 24;
  Parameter<T, 2> table;  // (buckets, d)
  std::vector<nn::TransformerBlock<T>> blocks;
  nn::LayerNorm<T> out_ln;

  TextEncoder(Rng& rng, index_t buckets, index_t d_model, index_t heads, index_t layers, index_t ff_mult, index_t words)
      : d(d_model), max_words(words), table({buckets, d_model}), out_ln(d_model) {
    if (buckets < 8) throw error("samor::model::TextEncoder: needs at least 8 buckets");
    fill_normal(table.value, rng, 0.0, 0.3);
    table.zero_grad();
    for (index_t i = 0; i < layers; ++i) blocks.emplace_back(rng, nn::BlockOptions{d_model, heads, ff_mult, 0.0});
  }
  index_t buckets() const { return table.value.extents()[0]; }

  /// B captions -> (B, d). An empty caption encodes as one padding word.
  Var<T, 2> operator()(Tape<T>& tape, const std::vector<std::string>& captions) {
    const index_t B = static_cast<index_t>(captions.size());
    std::vector<std::vector<std::string>> words(captions.size());
    index_t L = 1;
    for (std::size_t b = 0; b < captions.size(); ++b) {
      words[b] = text_words(captions[b]);
      if (static_cast<index_t>(words[b].size()) > max_words) words[b].resize(static_cast<std::size_t>(max_words));
      L = std::max<index_t>(L, static_cast<index_t>(words[b].size()));
    }
    std::vector<index_t> idx, off{0};
    Tensor<std::uint8_t, dynamic_shape<2>> pad({B, L});  // nonzero = padding
    Tensor<T, dynamic_shape<3>> keep({B, L, 1});          // 1 / words on real words
    for (index_t b = 0; b < B; ++b) {
      const auto& w = words[static_cast<std::size_t>(b)];
      const index_t n = static_cast<index_t>(w.size());
      for (index_t l = 0; l < L; ++l) {
        if (l < n) {
          const auto rows = word_rows(w[static_cast<std::size_t>(l)], buckets());
          idx.insert(idx.end(), rows.begin(), rows.end());
          keep(b, l, 0) = T(1) / static_cast<T>(n);
        } else {
          idx.push_back(0);
          pad(b, l) = n == 0 && l == 0 ? 0 : 1;  // an empty caption keeps one (padding-row) word
          if (n == 0 && l == 0) keep(b, l, 0) = T(1);
        }
        off.push_back(static_cast<index_t>(idx.size()));
      }
    }
    auto e = embedding_bag_mean(tape.parameter(table), idx, off);  // (B L, d)
    auto h = reshape(e, extents_t<3>{B, L, d}) + tape.constant(cast<T>(reshape(time_embedding(L, d), extents_t<3>{1, L, d})));
    for (auto& blk : blocks) h = blk(tape, h, {}, &pad);
    auto pooled = sum(h * tape.constant(keep), 1);  // (B, d): mean over real words
    return out_ln(tape, pooled);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "table"), table);
    for (std::size_t i = 0; i < blocks.size(); ++i) blocks[i].for_each_parameter(nn::join_name(prefix, "blocks." + std::to_string(i)), f);
    out_ln.for_each_parameter(nn::join_name(prefix, "out_ln"), f);
  }
};

}  // namespace samor::model
// ---- end samor/generator/text_encoder.hpp ----
// ---- begin samor/tokenizer/tokenizer_config.hpp ----
// The part tokenizer's configuration: every width, count and loss weight, with the named
// configurations `tiny` (tests), `small` (learns something useful in minutes on 2 cores) and
// `reference` (DESIGN.md's benchmark configuration), and a JSON form stored with the model.
//
//   auto cfg = samor::model::TokenizerConfig::named("small");
//   cfg.parts = 1;                              // the K = 1 baseline
//   std::string text = samor::model::to_json(cfg);

#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>

#include <nlohmann/json.hpp>

// ---- begin samor/tokenizer/anchor_pose.hpp ----
// Which pose of a rig the skeleton encoding's anchor reads (SkeletonEncoding, SkeletonPool):
// the rig's standing pose (data::MotionClip::rest: its rest pose, or for a degenerate bind pose
// its clips' mean pose, in the canonical frame), the same for every clip of a rig, as DESIGN.md
// has it; or frame 0 of each clip (MotionClip::first_pose), what models trained before the
// standing anchor existed read, so that they keep decoding as they were trained.
//
//   cfg.anchor_pose = "first_frame";
//   const AnchorPose a = anchor_pose_named(cfg.anchor_pose);  // throws for another name

#include <string>


namespace samor::model {

enum class AnchorPose { standing, first_frame };

/// Whether `name` names an anchor pose ("standing" or "first_frame"): what a configuration's
/// validate() checks.
inline bool is_anchor_pose_name(const std::string& name) { return name == "standing" || name == "first_frame"; }

/// "standing" or "first_frame"; throws samor::error naming the two for another name.
inline AnchorPose anchor_pose_named(const std::string& name) {
  if (!is_anchor_pose_name(name)) throw error("samor::model: unknown anchor pose '" + name + "' (expected standing or first_frame)");
  return name == "standing" ? AnchorPose::standing : AnchorPose::first_frame;
}

}  // namespace samor::model
// ---- end samor/tokenizer/anchor_pose.hpp ----

namespace samor::model {

/// Everything that defines a tokenizer and how it is trained.
struct TokenizerConfig {
  std::string name = "small";
  // Widths and depths.
  index_t d_model = 64;
  index_t heads = 4;
  index_t ff_mult = 4;
  index_t encoder_blocks = 2;
  index_t decoder_blocks = 2;
  index_t downsample = 4;  // temporal factor: 1, 2 or 4 (stride-2 convolutions of kernel 4)
  // Tokens.
  index_t parts = 8;           // K part queries; 0 = per-joint tokens (no pooling; a baseline)
  index_t rvq_layers = 4;      // Q
  index_t codebook_size = 512; // codes per layer, one set shared by all parts and rigs
  double ema_decay = 0.99;
  double dead_code_threshold = 1.0;  // EMA count below which a code is reset from the batch
  double quantizer_dropout = 0.2;    // probability of using only the first n ~ U{1..Q} layers
  double commitment = 0.02;
  // Skeleton conditioning.
  bool use_names = true;
  double name_dropout = 0.3;      // probability that a whole skeleton's names become "unknown"
  index_t name_buckets = 4096;    // hashed word pieces and character trigrams
  index_t anchor_frequencies = 6; // sinusoidal frequencies of the rest-pose anchor
  // The pose the anchor reads (anchor_pose.hpp): "standing" (the rig's standing pose, the same
  // for every clip of a rig) or "first_frame" (each clip's frame 0); a configuration stored
  // before the field existed reads "first_frame", as it was trained.
  std::string anchor_pose = "standing";
  // Losses.
  double position_weight = 1.0;   // position + velocity term (normalized units)
  // Positions in the window's start frame, the root's facing and path integrated as decoding
  // does (model::trajectory_loss): penalizes the heading drift of long clips. Halved the zoo's
  // error in an A/B (docs/QUALITY.md); a configuration stored before the term existed reads 0.
  double trajectory_weight = 1.0;
  double attention_supervision = 0.5;  // lambda_att; 0 = off (a baseline)
  // Weight of the same slot labels on the decoder's inverse pooling: joint j of the target
  // attends to the part tokens as its own slot label says. 0 = off (DESIGN.md's method).
  double decoder_attention_supervision = 0.0;
  // The slot labels as an additive attention prior, log(label + 0.1), on the pooling (part k
  // over the joints) and on the inverse pooling (joint j over the part tokens), for the first
  // min(K, 8) tokens: a part starts out reading its slot's joints and a joint its slot's
  // token, on every rig, seen or not. false = off (DESIGN.md's method).
  bool slot_attention_prior = false;
  // Root-motion augmentation (data/root_augmentation.hpp): the share of training windows
  // whose root path is changed (speed scaled within [1/r, r], travel direction turned by up to
  // the heading range, up to the turn range added to every frame's facing change) while the
  // body's pose stays. Off by default: its effect on real rigs was mixed (docs/QUALITY.md);
  // the shipped model's fine-tune used 0.5. A configuration stored before the fields existed
  // reads 0 (off). RootAugmentation::validate checks the same ranges for direct callers.
  double root_augmentation = 0.0;
  double root_speed_range = 3.0;     // r >= 1
  double root_heading_range = 0.35;  // radians
  double root_turn_range = 0.03;     // radians per frame
  // Training.
  index_t window = 64;  // frames per training window
  index_t batch = 16;
  // Each batch's windows from one of this many groups of rigs of about one size
  // (data::JointGroups): its skeletons pad to about the joints they have. 1: from all rigs.
  index_t joint_groups = 1;
  double lr = 1e-3;
  index_t warmup = 100;
  double grad_clip = 1.0;
  index_t fps = 20;

  /// Tokens per time step: parts, or 0 for per-joint tokens.
  bool per_joint_tokens() const noexcept { return parts == 0; }

  /// Throws samor::error naming the first invalid field.
  void validate() const {
    auto fail = [&](const std::string& why) { throw error("samor::model::TokenizerConfig '" + name + "': " + why); };
    if (d_model < 8) fail("d_model must be >= 8");
    if (heads < 1 || d_model % heads) fail("d_model must be divisible by heads");
    if (ff_mult < 1) fail("ff_mult must be >= 1");
    if (encoder_blocks < 0 || decoder_blocks < 0) fail("block counts must be >= 0");
    if (downsample != 1 && downsample != 2 && downsample != 4) fail("downsample must be 1, 2 or 4");
    if (parts < 0 || parts > 64) fail("parts must be in [0, 64]");
    if (rvq_layers < 1 || rvq_layers > 16) fail("rvq_layers must be in [1, 16]");
    if (codebook_size < 2) fail("codebook_size must be >= 2");
    if (!(ema_decay > 0 && ema_decay < 1)) fail("ema_decay must be in (0, 1)");
    if (!(quantizer_dropout >= 0 && quantizer_dropout <= 1)) fail("quantizer_dropout must be in [0, 1]");
    if (!(name_dropout >= 0 && name_dropout <= 1)) fail("name_dropout must be in [0, 1]");
    if (name_buckets < 8) fail("name_buckets must be >= 8");
    if (!is_anchor_pose_name(anchor_pose))
      fail("anchor_pose must be \"standing\" or \"first_frame\", found \"" + anchor_pose + "\"");
    if (window < 4 || window % downsample) fail("window must be >= 4 and a multiple of downsample");
    if (batch < 1) fail("batch must be >= 1");
    if (joint_groups < 1 || joint_groups > 1024) fail("joint_groups must be in [1, 1024]");
    if (!(lr > 0)) fail("lr must be > 0");
    if (!(position_weight >= 0) || !(trajectory_weight >= 0)) fail("position and trajectory weights must be >= 0");
    if (!(attention_supervision >= 0) || !(decoder_attention_supervision >= 0))
      fail("attention supervision weights must be >= 0");
    if (!(root_augmentation >= 0 && root_augmentation <= 1)) fail("root_augmentation must be in [0, 1]");
    if (!(root_speed_range >= 1 && root_speed_range <= 100)) fail("root_speed_range must be in [1, 100]");
    if (!(root_heading_range >= 0 && root_heading_range <= 3.15)) fail("root_heading_range must be in [0, pi]");
    if (!(root_turn_range >= 0 && root_turn_range <= 0.5)) fail("root_turn_range must be in [0, 0.5]");
  }

  /// "tiny", "small" or "reference"; throws samor::error for another name.
  static TokenizerConfig named(const std::string& n) {
    TokenizerConfig c;
    c.name = n;
    if (n == "tiny") {
      c.d_model = 32;
      c.heads = 2;
      c.ff_mult = 2;
      c.encoder_blocks = 1;
      c.decoder_blocks = 1;
      c.codebook_size = 64;
      c.rvq_layers = 2;
      c.window = 16;
      c.batch = 8;
      c.name_buckets = 512;
      c.warmup = 10;
      c.lr = 2e-3;
    } else if (n == "small") {
      c.window = 32;  // defaults above otherwise
    } else if (n == "reference") {
      c.d_model = 128;
      c.encoder_blocks = 3;
      c.decoder_blocks = 3;
      c.window = 64;
      c.batch = 16;
      c.lr = 2e-4;
      c.warmup = 500;
    } else {
      throw error("samor::model::TokenizerConfig: unknown configuration '" + n +
                  "' (expected tiny, small or reference)");
    }
    return c;
  }
};

namespace detail {

/// True when j is an object whose "format" is the string `format` (a number there is no format).
inline bool has_format(const nlohmann::json& j, const char* format) {
  if (!j.is_object()) return false;
  const auto f = j.find("format");
  return f != j.end() && f->is_string() && f->get<std::string>() == format;
}

/// Reads field `key` of j into out when present; throws parse_error "who: field 'key' ..."
/// unless its JSON type is out's (an integer within range for integers: no silent truncation
/// of 4.5 or overflow of 1e300).
template <class T>
void read_config_field(const nlohmann::json& j, const char* key, T& out, const char* who) {
  const auto it = j.find(key);
  if (it == j.end()) return;
  auto fail = [&](const char* want) {
    throw parse_error(std::string(who) + ": field '" + key + "' must be " + want + ", found " + it->dump());
  };
  if constexpr (std::is_same_v<T, bool>) {
    if (!it->is_boolean()) fail("true or false");
    out = it->get<bool>();
  } else if constexpr (std::is_same_v<T, std::string>) {
    if (!it->is_string()) fail("a string");
    out = it->get<std::string>();
  } else if constexpr (std::is_integral_v<T>) {
    if (it->is_number_unsigned()) {
      const auto v = it->get<std::uint64_t>();
      if (v > static_cast<std::uint64_t>(std::numeric_limits<T>::max())) fail("an integer in range");
      out = static_cast<T>(v);
    } else if (it->is_number_integer()) {
      const auto v = it->get<std::int64_t>();
      if (v < static_cast<std::int64_t>(std::numeric_limits<T>::min()) ||
          (v > 0 && static_cast<std::uint64_t>(v) > static_cast<std::uint64_t>(std::numeric_limits<T>::max())))
        fail("an integer in range");
      out = static_cast<T>(v);
    } else {
      fail("an integer");
    }
  } else {
    static_assert(std::is_floating_point_v<T>, "samor::model::detail::read_config_field: unsupported field type");
    if (!it->is_number()) fail("a number");
    out = it->get<T>();
  }
}

/// The fields in which two configurations' JSON objects differ, as "field stored X, not Y" joined
/// by "; " (empty when none): what a refused resume names.
inline std::string config_differences(const std::string& stored, const std::string& given) {
  const auto a = nlohmann::json::parse(stored), b = nlohmann::json::parse(given);
  std::string out;
  for (auto it = a.begin(); it != a.end(); ++it) {
    const auto other = b.find(it.key());
    if (other != b.end() && *other == it.value()) continue;
    if (!out.empty()) out += "; ";
    out += it.key() + " " + it.value().dump() + ", not " + (other == b.end() ? std::string("absent") : other->dump());
  }
  return out;
}

}  // namespace detail

// Every field, once: what to_json writes and config_from_json reads.
#define SAMOR_TOKENIZER_CONFIG_FIELDS(X)                                                                   \
  X(name) X(d_model) X(heads) X(ff_mult) X(encoder_blocks) X(decoder_blocks) X(downsample) X(parts)         \
  X(rvq_layers) X(codebook_size) X(ema_decay) X(dead_code_threshold) X(quantizer_dropout) X(commitment)      \
  X(use_names) X(name_dropout) X(name_buckets) X(anchor_frequencies) X(anchor_pose) X(position_weight) X(trajectory_weight)  \
  X(attention_supervision) X(decoder_attention_supervision) X(slot_attention_prior)            \
  X(root_augmentation) X(root_speed_range) X(root_heading_range) X(root_turn_range) X(window) X(batch) X(joint_groups) X(lr) X(warmup) X(grad_clip) X(fps)

/// The configuration as a JSON object string.
inline std::string to_json(const TokenizerConfig& c) {
  nlohmann::ordered_json j;
  j["format"] = "samor.tokenizer_config";
  j["version"] = 1;
#define SAMOR_CONFIG_FIELD(f) j[#f] = c.f;
  SAMOR_TOKENIZER_CONFIG_FIELDS(SAMOR_CONFIG_FIELD)
#undef SAMOR_CONFIG_FIELD
  return j.dump();
}

/// The fields of the architecture (what the weights' shapes and the forward pass depend on) in
/// which two configurations differ, as config_differences writes them; empty when a model of
/// one can start from the weights of the other (fine-tuning with other losses or schedule).
inline std::string architecture_differences(const TokenizerConfig& a, const TokenizerConfig& b) {
  auto arch = [](const TokenizerConfig& c) {
    nlohmann::ordered_json j;
#define SAMOR_ARCH_FIELD(f) j[#f] = c.f;
    SAMOR_ARCH_FIELD(d_model) SAMOR_ARCH_FIELD(heads) SAMOR_ARCH_FIELD(ff_mult) SAMOR_ARCH_FIELD(encoder_blocks)
    SAMOR_ARCH_FIELD(decoder_blocks) SAMOR_ARCH_FIELD(downsample) SAMOR_ARCH_FIELD(parts) SAMOR_ARCH_FIELD(rvq_layers)
    SAMOR_ARCH_FIELD(codebook_size) SAMOR_ARCH_FIELD(use_names) SAMOR_ARCH_FIELD(name_buckets)
    SAMOR_ARCH_FIELD(anchor_frequencies) SAMOR_ARCH_FIELD(anchor_pose) SAMOR_ARCH_FIELD(slot_attention_prior)
    SAMOR_ARCH_FIELD(fps)
#undef SAMOR_ARCH_FIELD
    return j.dump();
  };
  return detail::config_differences(arch(a), arch(b));
}

/// Parses to_json's string (missing fields keep their defaults). Throws samor::parse_error.
inline TokenizerConfig config_from_json(const std::string& text) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw parse_error(std::string("samor::model::config_from_json: not JSON: ") + e.what());
  }
  if (!detail::has_format(j, "samor.tokenizer_config"))
    throw parse_error("samor::model::config_from_json: not a samor.tokenizer_config object");
  TokenizerConfig c;
  c.trajectory_weight = 0;      // absent: the model was trained before the term existed
  c.anchor_pose = "first_frame";  // absent: trained before the standing anchor existed
#define SAMOR_CONFIG_FIELD(f) detail::read_config_field(j, #f, c.f, "samor::model::config_from_json");
  SAMOR_TOKENIZER_CONFIG_FIELDS(SAMOR_CONFIG_FIELD)
#undef SAMOR_CONFIG_FIELD
  c.validate();
  return c;
}

}  // namespace samor::model
// ---- end samor/tokenizer/tokenizer_config.hpp ----

namespace samor::eval {

struct EvaluatorConfig {
  std::string name = "small";
  index_t d_model = 128;        // hidden width of both encoders
  index_t embed_dim = 64;       // the shared space
  index_t text_buckets = 4096;  // rows of the hashed text table
  index_t max_words = 24;       // words of a caption read
  index_t window = 48;          // frames of a training crop (the zoo's shortest clip)
  index_t batch = 64;           // clips of distinct captions per step
  double temperature = 0.1;     // of the InfoNCE logits
  double lr = 1e-3;
  long long warmup = 100;
  double grad_clip = 1.0;
  double weight_decay = 1e-4;
  double fps = 20;              // frame rate of the clips it reads

  /// "tiny" (tests) or "small" (the shipped one).
  static EvaluatorConfig named(const std::string& n) {
    EvaluatorConfig c;
    c.name = n;
    if (n == "tiny") {
      c.d_model = 32;
      c.embed_dim = 16;
      c.text_buckets = 512;
      c.batch = 16;
      c.window = 16;
      c.warmup = 10;
    } else if (n != "small") {
      throw error("samor::eval::EvaluatorConfig: unknown configuration '" + n + "' (expected tiny or small)");
    }
    return c;
  }
  void validate() const {
    if (d_model < 1 || embed_dim < 1) throw error("samor::eval::EvaluatorConfig: widths must be positive");
    if (text_buckets < 8) throw error("samor::eval::EvaluatorConfig: needs at least 8 text buckets");
    if (max_words < 1) throw error("samor::eval::EvaluatorConfig: max_words must be positive");
    if (window < 4) throw error("samor::eval::EvaluatorConfig: window must be at least 4 frames");
    if (batch < 2) throw error("samor::eval::EvaluatorConfig: the contrastive batch needs at least 2 clips");
    if (!(temperature > 0) || !(lr > 0) || !(fps > 0)) throw error("samor::eval::EvaluatorConfig: temperature, lr and fps must be positive");
  }
};

#define SAMOR_EVALUATOR_CONFIG_FIELDS(X) \
  X(name) X(d_model) X(embed_dim) X(text_buckets) X(max_words) X(window) X(batch) X(temperature) X(lr) X(warmup) X(grad_clip) \
  X(weight_decay) X(fps)

/// The configuration as a JSON object string.
inline std::string to_json(const EvaluatorConfig& c) {
  nlohmann::ordered_json j;
  j["format"] = "samor.evaluator_config";
  j["version"] = 1;
#define SAMOR_CONFIG_FIELD(f) j[#f] = c.f;
  SAMOR_EVALUATOR_CONFIG_FIELDS(SAMOR_CONFIG_FIELD)
#undef SAMOR_CONFIG_FIELD
  return j.dump();
}

/// Parses to_json's string (missing fields keep their defaults). Throws samor::parse_error.
inline EvaluatorConfig evaluator_config_from_json(const std::string& text) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw parse_error(std::string("samor::eval::evaluator_config_from_json: not JSON: ") + e.what());
  }
  if (!model::detail::has_format(j, "samor.evaluator_config"))
    throw parse_error("samor::eval::evaluator_config_from_json: not a samor.evaluator_config object");
  EvaluatorConfig c;
#define SAMOR_CONFIG_FIELD(f) model::detail::read_config_field(j, #f, c.f, "samor::eval::evaluator_config_from_json");
  SAMOR_EVALUATOR_CONFIG_FIELDS(SAMOR_CONFIG_FIELD)
#undef SAMOR_CONFIG_FIELD
  c.validate();
  return c;
}

/// The table rows of one caption's bag: per word (at most max_words) its hashed row and its
/// character trigrams', per adjacent word pair one row; rows 0 .. buckets - 1. An empty caption
/// is the bag of the empty word's trigram "<>".
inline std::vector<index_t> caption_bag(std::string_view caption, index_t buckets, index_t max_words) {
  auto words = model::text_words(caption);
  if (static_cast<index_t>(words.size()) > max_words) words.resize(static_cast<std::size_t>(max_words));
  const auto hashed = [&](std::string_view kind, std::string_view s) {
    return static_cast<index_t>(model::detail::fnv1a(s, model::detail::fnv1a(kind)) % static_cast<std::uint64_t>(buckets));
  };
  std::vector<index_t> rows;
  for (std::size_t w = 0; w < words.size(); ++w) {
    rows.push_back(hashed("eval.word:", words[w]));
    const std::string framed = "<" + words[w] + ">";
    for (std::size_t i = 0; i + 3 <= framed.size(); ++i) rows.push_back(hashed("eval.gram:", std::string_view(framed).substr(i, 3)));
    if (w + 1 < words.size()) rows.push_back(hashed("eval.pair:", words[w] + " " + words[w + 1]));
  }
  if (rows.empty()) rows.push_back(hashed("eval.gram:", "<>"));
  return rows;
}

template <class T>
class MotionTextEvaluator {
 public:
  MotionTextEvaluator(const EvaluatorConfig& cfg, std::uint64_t seed)
      : cfg_((cfg.validate(), cfg)),
        rng_(seed),
        in_(rng_, descriptor_dim, cfg.d_model),
        down1_(rng_, cfg.d_model, cfg.d_model, 4, 2, 1),
        down2_(rng_, cfg.d_model, cfg.d_model, 4, 2, 1),
        motion_ln_(cfg.d_model),
        motion_out_(rng_, cfg.d_model, cfg.embed_dim),
        table_({cfg.text_buckets, cfg.d_model}),
        text_hidden_(rng_, cfg.d_model, cfg.d_model),
        text_out_(rng_, cfg.d_model, cfg.embed_dim),
        mean_({descriptor_dim}),
        scale_({descriptor_dim}) {
    fill_normal(table_.value, rng_, 0.0, 0.3);
    table_.zero_grad();
    for (index_t f = 0; f < descriptor_dim; ++f) scale_(f) = T(1);
  }

  const EvaluatorConfig& config() const noexcept { return cfg_; }

  /// Standardization of the descriptors (mean and standard deviation per channel of the
  /// training frames; a channel that hardly varies keeps scale 1).
  void fit_statistics(const std::vector<Tensor<float, dynamic_shape<2>>>& descriptors) {
    std::vector<double> s(descriptor_dim, 0.0), s2(descriptor_dim, 0.0);
    double n = 0;
    for (const auto& d : descriptors)
      for (index_t t = 0; t < d.extents()[0]; ++t, n += 1)
        for (index_t f = 0; f < descriptor_dim; ++f) {
          s[static_cast<std::size_t>(f)] += d(t, f);
          s2[static_cast<std::size_t>(f)] += static_cast<double>(d(t, f)) * d(t, f);
        }
    if (n < 2) throw error("samor::eval::MotionTextEvaluator::fit_statistics: needs at least 2 frames");
    for (index_t f = 0; f < descriptor_dim; ++f) {
      const double m = s[static_cast<std::size_t>(f)] / n;
      const double var = std::max(0.0, s2[static_cast<std::size_t>(f)] / n - m * m);
      mean_(f) = static_cast<T>(m);
      scale_(f) = static_cast<T>(std::sqrt(var) > 1e-4 ? std::sqrt(var) : 1.0);
    }
  }

  /// descriptors (B, L, 123) as motion_descriptor writes them (L >= 4) -> (B, E), L2-normalized.
  Var<T, 2> motion_embedding(Tape<T>& tape, const Tensor<float, dynamic_shape<3>>& descriptors) {
    const index_t B = descriptors.extents()[0], L = descriptors.extents()[1];
    if (descriptors.extents()[2] != descriptor_dim)
      throw shape_error("samor::eval::MotionTextEvaluator: descriptors need " + std::to_string(descriptor_dim) + " channels");
    if (L < 4) throw shape_error("samor::eval::MotionTextEvaluator: a clip of " + std::to_string(L) + " frames (needs at least 4)");
    Tensor<T, dynamic_shape<3>> x({B, L, descriptor_dim});
    for (index_t b = 0; b < B; ++b)
      for (index_t l = 0; l < L; ++l)
        for (index_t f = 0; f < descriptor_dim; ++f) x(b, l, f) = (static_cast<T>(descriptors(b, l, f)) - mean_(f)) / scale_(f);
    auto h = gelu(in_(tape, tape.constant(std::move(x))));  // (B, L, d)
    h = gelu(down1_(tape, h));                              // (B, L / 2, d)
    h = gelu(down2_(tape, h));                              // (B, L / 4, d)
    return l2_normalize(motion_out_(tape, motion_ln_(tape, mean(h, 1))));
  }

  /// B captions -> (B, E), L2-normalized.
  Var<T, 2> text_embedding(Tape<T>& tape, const std::vector<std::string>& captions) {
    std::vector<index_t> rows, offsets{0};
    for (const auto& c : captions) {
      const auto bag = caption_bag(c, cfg_.text_buckets, cfg_.max_words);
      rows.insert(rows.end(), bag.begin(), bag.end());
      offsets.push_back(static_cast<index_t>(rows.size()));
    }
    auto e = embedding_bag_mean(tape.parameter(table_), rows, offsets);  // (B, d)
    return l2_normalize(text_out_(tape, gelu(text_hidden_(tape, e))));
  }

  /// Symmetric InfoNCE of B clips and their B captions (row i of each belongs together; the
  /// captions of one batch should differ, or the same text is its own negative).
  struct Losses {
    Var<T, 0> total;
    double text_to_motion_accuracy = 0;  // share of captions whose own clip is the nearest in the batch
  };
  Losses losses(Tape<T>& tape, const Tensor<float, dynamic_shape<3>>& descriptors, const std::vector<std::string>& captions) {
    const index_t B = descriptors.extents()[0];
    if (static_cast<index_t>(captions.size()) != B)
      throw shape_error("samor::eval::MotionTextEvaluator: " + std::to_string(B) + " clips and " + std::to_string(captions.size()) + " captions");
    auto zm = motion_embedding(tape, descriptors);
    auto zt = text_embedding(tape, captions);
    auto sim = matmul(zt, transpose(zm)) * static_cast<T>(1 / cfg_.temperature);  // (B, B)
    Tensor<index_t, dynamic_shape<1>> diag({B});
    for (index_t b = 0; b < B; ++b) diag(b) = b;
    Losses out;
    out.total = (cross_entropy(sim, diag) + cross_entropy(contiguous(transpose(sim)), diag)) * T(0.5);
    index_t hit = 0;
    for (index_t i = 0; i < B; ++i) {
      index_t best = 0;
      for (index_t j = 1; j < B; ++j)
        if (sim.value()(i, j) > sim.value()(i, best)) best = j;
      hit += best == i;
    }
    out.text_to_motion_accuracy = static_cast<double>(hit) / static_cast<double>(B);
    return out;
  }

  /// Embeddings (N, E) in double of N clips' descriptors (each (T_i, 123), T_i >= 4), one clip
  /// at a time: a whole clip of any length.
  Tensor<double, dynamic_shape<2>> embed_motions(const std::vector<Tensor<float, dynamic_shape<2>>>& descriptors) {
    Tensor<double, dynamic_shape<2>> out({static_cast<index_t>(descriptors.size()), cfg_.embed_dim});
    NoGrad ng;
    for (std::size_t i = 0; i < descriptors.size(); ++i) {
      const auto& d = descriptors[i];
      Tape<T> tape;
      const auto z = motion_embedding(tape, reshape(d, extents_t<3>{1, d.extents()[0], d.extents()[1]}).eval());
      for (index_t e = 0; e < cfg_.embed_dim; ++e) out(static_cast<index_t>(i), e) = static_cast<double>(z.value()(0, e));
    }
    return out;
  }

  /// Embeddings (N, E) in double of N captions.
  Tensor<double, dynamic_shape<2>> embed_texts(const std::vector<std::string>& captions) {
    Tensor<double, dynamic_shape<2>> out({static_cast<index_t>(captions.size()), cfg_.embed_dim});
    NoGrad ng;
    Tape<T> tape;
    const auto z = text_embedding(tape, captions);
    for (index_t i = 0; i < out.extents()[0]; ++i)
      for (index_t e = 0; e < cfg_.embed_dim; ++e) out(i, e) = static_cast<double>(z.value()(i, e));
    return out;
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    in_.for_each_parameter(join_name(prefix, "motion.in"), f);
    down1_.for_each_parameter(join_name(prefix, "motion.down1"), f);
    down2_.for_each_parameter(join_name(prefix, "motion.down2"), f);
    motion_ln_.for_each_parameter(join_name(prefix, "motion.ln"), f);
    motion_out_.for_each_parameter(join_name(prefix, "motion.out"), f);
    f(join_name(prefix, "text.table"), table_);
    text_hidden_.for_each_parameter(join_name(prefix, "text.hidden"), f);
    text_out_.for_each_parameter(join_name(prefix, "text.out"), f);
  }
  template <class F>
  void for_each_buffer(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "descriptor_mean"), mean_);
    f(nn::join_name(prefix, "descriptor_scale"), scale_);
  }

 private:
  static Var<T, 2> l2_normalize(const Var<T, 2>& x) { return x / unsqueeze(sqrt(sum(square(x), 1) + T(1e-8)), 1); }

  EvaluatorConfig cfg_;
  Rng rng_;
  nn::Linear<T> in_;
  nn::Conv1d<T> down1_, down2_;
  nn::LayerNorm<T> motion_ln_;
  nn::Linear<T> motion_out_;
  Parameter<T, 2> table_;  // (buckets, d)
  nn::Linear<T> text_hidden_, text_out_;
  Tensor<T, dynamic_shape<1>> mean_, scale_;  // (123) descriptor standardization
};

/// Writes an evaluator the way a model ships: parameters and statistics, its configuration
/// and `metadata` (no optimizer state). load_evaluator reads it.
template <class T>
void save_evaluator(const std::filesystem::path& path, MotionTextEvaluator<T>& model, long long step,
                    const std::map<std::string, std::string>& metadata = {}) {
  io::TrainingState st;
  st.step = step;
  st.metadata = metadata;
  st.metadata["evaluator.config"] = to_json(model.config());
  io::save_checkpoint<T>(path, nn::parameters<T>(model), nullptr, st, nn::buffers<T>(model));
}

/// A trained evaluator (its shipped form or a training checkpoint) and its metadata.
template <class T = float>
struct LoadedEvaluator {
  std::unique_ptr<MotionTextEvaluator<T>> model;
  std::map<std::string, std::string> metadata;
};

template <class T = float>
LoadedEvaluator<T> load_evaluator(const std::filesystem::path& path) {
  const auto f = io::SafetensorsFile::open(path);
  const auto it = f.metadata().find("evaluator.config");
  if (it == f.metadata().end()) throw io_error(path.string() + ": not a samor evaluator (no evaluator.config metadata)");
  EvaluatorConfig cfg;
  try {
    cfg = evaluator_config_from_json(it->second);
  } catch (const error& e) {
    throw parse_error(path.string() + ": " + e.what());
  }
  LoadedEvaluator<T> out;
  out.metadata = f.metadata();
  out.model = std::make_unique<MotionTextEvaluator<T>>(cfg, 1);
  io::load_checkpoint<T>(path, nn::parameters<T>(*out.model), nullptr, nn::buffers<T>(*out.model));
  return out;
}

}  // namespace samor::eval
// ---- end samor/eval/motion_text_evaluator.hpp ----
// ---- end samor/eval.hpp ----
// ---- begin samor/model.hpp ----
// The models, all in namespace samor::model: the part tokenizer (samor/tokenizer/), the
// MaskGIT generator (samor/generator/) and their training (samor/training/).

// ---- begin samor/tokenizer.hpp ----
// The SAMoR part tokenizer: configuration, skeleton encoding (rest-pose anchors, joint names,
// graph bias), graph blocks, pooling into K part tokens, residual vector quantization with one
// shared codebook, decoding on any target rig, its losses, and whole clips through it.

// ---- begin samor/tokenizer/skeleton_inputs.hpp ----
// What the tokenizer needs to know about a set of skeletons, padded to the largest: the
// rest-pose anchor, tree depth, graph hops and edge types, the padding mask, part-slot
// labels and normalized names. The encoder reads the source skeletons of a batch; the
// decoder reads target skeletons, which are the same for reconstruction and others for
// transfer.
//
//   auto src = samor::model::skeleton_inputs(batch);            // the batch's own rigs
//   auto dst = samor::model::skeleton_inputs({&dog, &dog});     // decode both samples on a dog

#include <algorithm>
#include <cstdint>
#include <vector>


namespace samor::model {

/// B skeletons padded to Jmax joints (data::SkeletonBatch).
using SkeletonInputs = data::SkeletonBatch;

/// The source skeletons of a batch.
inline SkeletonInputs skeleton_inputs(const data::Batch& b) {
  SkeletonInputs s;
  s.rest = b.rest;
  s.first_pose = b.first_pose;
  s.depth = b.depth;
  s.hops = b.hops;
  s.edge_types = b.edge_types;
  s.joint_mask = b.joint_mask;
  s.part_labels = b.part_labels;
  s.joint_counts = b.joint_counts;
  s.names = b.names;
  return s;
}

/// The skeletons of the given clips (one entry per batch item; repeats are fine).
inline SkeletonInputs skeleton_inputs(const std::vector<const data::MotionClip*>& clips) {
  return data::make_skeleton_batch(clips);
}

/// The (B * reps, Jmax) mask of each skeleton repeated `reps` times in a row (skeleton b
/// covers rows b * reps .. b * reps + reps - 1): the key padding mask of attention over the
/// joints of every frame, batch items laid out (B, T').
inline Tensor<std::uint8_t, dynamic_shape<2>> repeat_mask(const Tensor<std::uint8_t, dynamic_shape<2>>& mask,
                                                          index_t reps) {
  const index_t B = mask.extents()[0], J = mask.extents()[1];
  Tensor<std::uint8_t, dynamic_shape<2>> out({B * reps, J});
  for (index_t b = 0; b < B; ++b)
    for (index_t r = 0; r < reps; ++r) std::copy_n(mask.data() + b * J, J, out.data() + (b * reps + r) * J);
  return out;
}

}  // namespace samor::model
// ---- end samor/tokenizer/skeleton_inputs.hpp ----
// ---- begin samor/tokenizer/skeleton_encoding.hpp ----
// Skeleton conditioning: what the transformer knows about a rig besides its motion.
//  - SkeletonEncoding: per joint, the rest-pose anchor (position and tree depth ->
//    sinusoidal features -> linear) plus the joint-name embedding (with whole-skeleton name
//    dropout in training) -> (B, Jmax, d).
//  - GraphBias: per attention head, a learned logit bias indexed by (hop distance, edge
//    type) of every joint pair -> (B, H, Jmax, Jmax), one bias group per skeleton.

#include <cmath>
#include <numbers>
#include <string>
#include <vector>


namespace samor::model {

/// Width of the anchor features for `frequencies` sinusoid frequencies.
inline constexpr index_t anchor_width(index_t frequencies) { return 4 * (2 * frequencies + 1); }

/// Anchor features (B * Jmax, anchor_width(F)): for each of x, y, z (the normalized pose `pose`
/// names: s.rest or s.first_pose) and depth / 8, the value and sin / cos at frequencies pi 2^k,
/// k < F.
inline Tensor<float, dynamic_shape<2>> anchor_features(const SkeletonInputs& s, index_t frequencies,
                                                       AnchorPose pose = AnchorPose::standing) {
  const index_t B = s.size(), J = s.max_joints(), W = anchor_width(frequencies);
  const auto& p = pose == AnchorPose::standing ? s.rest : s.first_pose;  // (B, Jmax, 3)
  if (p.extents()[0] != B || p.extents()[1] != J)
    throw error("samor::model::anchor_features: the skeleton batch has no " +
                std::string(pose == AnchorPose::standing ? "standing pose" : "first pose"));
  Tensor<float, dynamic_shape<2>> out({B * J, W});
  for (index_t b = 0; b < B; ++b)
    for (index_t j = 0; j < J; ++j) {
      const double v[4] = {p(b, j, 0), p(b, j, 1), p(b, j, 2), s.depth(b, j) / 8.0};
      float* row = out.data() + (b * J + j) * W;
      index_t at = 0;
      for (double x : v) {
        row[at++] = static_cast<float>(x);
        for (index_t k = 0; k < frequencies; ++k) {
          const double f = std::numbers::pi * std::ldexp(1.0, static_cast<int>(k));
          row[at++] = static_cast<float>(std::sin(f * x));
          row[at++] = static_cast<float>(std::cos(f * x));
        }
      }
    }
  return out;
}

/// Per-joint skeleton embedding: anchor + names.
template <class T>
struct SkeletonEncoding {
  index_t d = 0, frequencies = 6;
  bool use_names = true;
  AnchorPose pose = AnchorPose::standing;  // which pose the anchor reads
  nn::Linear<T> anchor;
  NameEmbedding<T> names;

  SkeletonEncoding(Rng& rng, index_t d_model, index_t anchor_frequencies, index_t name_buckets, bool with_names,
                   AnchorPose anchor_pose = AnchorPose::standing)
      : d(d_model), frequencies(anchor_frequencies), use_names(with_names), pose(anchor_pose),
        anchor(rng, anchor_width(anchor_frequencies), d_model), names(rng, with_names ? name_buckets : 8, d_model) {}

  /// s: B skeletons; dropped[b]: skeleton b's names replaced by "unknown" -> (B, Jmax, d).
  Var<T, 3> operator()(Tape<T>& tape, const SkeletonInputs& s, const std::vector<bool>& dropped) {
    const index_t B = s.size(), J = s.max_joints();
    auto feats = tape.constant(cast<T>(anchor_features(s, frequencies, pose)));  // (B * J, W)
    auto e = anchor(tape, feats);                                  // (B * J, d)
    if (use_names) e = e + names(tape, s.names, J, dropped);
    return reshape(e, extents_t<3>{B, J, d});
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    anchor.for_each_parameter(nn::join_name(prefix, "anchor"), f);
    if (use_names) names.for_each_parameter(nn::join_name(prefix, "names"), f);
  }
};

/// (B * Jmax * Jmax) rows of the (hop, edge type) bias table for every joint pair.
inline Tensor<index_t, dynamic_shape<1>> pair_bias_index(const SkeletonInputs& s) {
  const index_t B = s.size(), J = s.max_joints();
  Tensor<index_t, dynamic_shape<1>> idx({B * J * J});
  for (index_t b = 0; b < B; ++b)
    for (index_t i = 0; i < J; ++i)
      for (index_t j = 0; j < J; ++j)
        idx((b * J + i) * J + j) =
            static_cast<index_t>(s.hops(b, i, j)) * edge_type_count + static_cast<index_t>(s.edge_types(b, i, j));
  return idx;
}

/// Learned per-head bias over (hop, edge type); zero at initialization.
template <class T>
struct GraphBias {
  static constexpr index_t table_rows = 6 * edge_type_count;  // hops 0..5 x edge types
  Parameter<T, 2> table;                                      // (36, H)

  explicit GraphBias(index_t heads) : table({table_rows, heads}) {}

  /// pair_index: pair_bias_index of B skeletons of Jmax joints -> (B, H, Jmax, Jmax).
  Var<T, 4> operator()(Tape<T>& tape, const Tensor<index_t, dynamic_shape<1>>& pair_index, index_t B, index_t J) {
    const index_t H = table.value.extents()[1];
    auto rows = index_select(tape.parameter(table), 0, pair_index);                    // (B J J, H)
    auto grid = reshape(rows, extents_t<4>{B, J, J, H});                               // (B, J, J, H)
    return contiguous(permute(grid, extents_t<4>{0, 3, 1, 2}));                        // (B, H, J, J)
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "table"), table);
  }
};

}  // namespace samor::model
// ---- end samor/tokenizer/skeleton_encoding.hpp ----
// ---- begin samor/tokenizer/graph_block.hpp ----
// One graph-transformer block over motion laid out (B, T, J, d), pre-LayerNorm residuals:
//   spatial:  multi-head self-attention over the J joints of each frame, with the graph
//             bias of the frame's skeleton and its padding mask;
//   temporal: multi-head self-attention over the T frames of each joint;
//   feed-forward: Linear, GELU, Linear (width ff_mult d).
// Padded joints never reach real ones: they are masked keys in the spatial step, and the
// temporal and feed-forward steps treat each joint by itself.

#include <string>


namespace samor::model {

template <class T>
struct GraphBlock {
  index_t d = 0;
  nn::LayerNorm<T> ln_spatial, ln_temporal, ln_ff;
  nn::MultiHeadAttention<T> spatial, temporal;
  nn::Linear<T> ff1, ff2;

  GraphBlock(Rng& rng, index_t d_model, index_t heads, index_t ff_mult)
      : d(d_model), ln_spatial(d_model), ln_temporal(d_model), ln_ff(d_model), spatial(rng, {d_model, heads}),
        temporal(rng, {d_model, heads}), ff1(rng, d_model, ff_mult * d_model), ff2(rng, ff_mult * d_model, d_model) {}

  /// x (B, T, J, d) -> (B, T, J, d). graph_bias (B, H, J, J) or null; joint_mask (B * T, J)
  /// (1 = padded) or null.
  Var<T, 4> operator()(Tape<T>& tape, const Var<T, 4>& x, const Var<T, 4>* graph_bias,
                       const Tensor<std::uint8_t, dynamic_shape<2>>* joint_mask) {
    const auto e = x.extents();
    const index_t B = e[0], Tn = e[1], J = e[2];
    auto s = reshape(x, extents_t<3>{B * Tn, J, d});  // frames as attention batches
    s = s + spatial(tape, ln_spatial(tape, s), nn::AttentionBias<T>(graph_bias), joint_mask);
    // Joints as attention batches: (B, T, J, d) -> (B, J, T, d) -> (B J, T, d).
    auto t = reshape(permute(reshape(s, extents_t<4>{B, Tn, J, d}), extents_t<4>{0, 2, 1, 3}),
                     extents_t<3>{B * J, Tn, d});
    t = t + temporal(tape, ln_temporal(tape, t));
    t = t + ff2(tape, gelu(ff1(tape, ln_ff(tape, t))));
    return contiguous(permute(reshape(t, extents_t<4>{B, J, Tn, d}), extents_t<4>{0, 2, 1, 3}));
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    ln_spatial.for_each_parameter(nn::join_name(prefix, "ln_spatial"), f);
    spatial.for_each_parameter(nn::join_name(prefix, "spatial"), f);
    ln_temporal.for_each_parameter(nn::join_name(prefix, "ln_temporal"), f);
    temporal.for_each_parameter(nn::join_name(prefix, "temporal"), f);
    ln_ff.for_each_parameter(nn::join_name(prefix, "ln_ff"), f);
    ff1.for_each_parameter(nn::join_name(prefix, "ff1"), f);
    ff2.for_each_parameter(nn::join_name(prefix, "ff2"), f);
  }
};

}  // namespace samor::model
// ---- end samor/tokenizer/graph_block.hpp ----
// ---- begin samor/tokenizer/rvq.hpp ----
// Residual vector quantization with one codebook set shared by every token (all parts, all
// rigs). Layer q quantizes what layers < q left over: r_0 = x, c_q = nearest code of r_q,
// r_{q+1} = r_q - c_q; the token's value is the sum of its Q codes.
//
// Training (as MoMask / SoundStream): codebooks follow exponential moving averages of the
// vectors assigned to them (decay 0.99; not gradient descent), codes whose average count
// falls below a threshold are reset to random vectors of the batch, quantizer dropout uses
// only the first n ~ U{1..Q} layers for a step, the commitment loss pulls each residual
// towards its code, and the straight-through estimator passes the decoder's gradient to the
// encoder unchanged. The EMA state is a buffer (for_each_buffer), saved with checkpoints.
//
// Data-parallel training (a Collective of several processes, each quantizing its share of the
// job's batch): the EMA counts and sums are summed over the job, dead codes and the vectors
// that replace them are picked from the whole batch (rows in rank order), the commitment is
// a share of the job's mean, and the statistics are the job's, so every process holds the
// same codebook and a job of N processes trains as one process with the whole batch.

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <span>
#include <string>
#include <vector>


namespace samor::model {

/// What one quantization step did.
struct QuantizeStats {
  index_t active_layers = 0;
  double perplexity = 0;     // of layer 0's code distribution in this batch
  double usage = 0;          // fraction of layer 0's codes used in this batch
  index_t resets = 0;        // dead codes reset (training)
};

/// The result of quantizing M vectors.
template <class T>
struct Quantized {
  Var<T, 2> values;                              // (M, d): sum of the codes, straight-through to the input
  Var<T, 0> commitment;                          // mean over active layers of mean (r_q - c_q)^2
  Tensor<index_t, dynamic_shape<2>> codes;       // (M, Q); -1 for layers not used
  QuantizeStats stats;
};

template <class T>
class ResidualVQ {
 public:
  ResidualVQ(Rng& rng, index_t layers, index_t codes, index_t dim, double decay, double dead_threshold)
      : Q_(layers), C_(codes), d_(dim), decay_(decay), threshold_(dead_threshold),
        codebook_({layers, codes, dim}), ema_count_({layers, codes}), ema_sum_({layers, codes, dim}),
        initialized_({1}) {
    fill_normal(codebook_, rng, 0.0, 1.0 / std::sqrt(static_cast<double>(dim)));
    ema_sum_ = codebook_;
    ema_count_.fill(T(1));
  }

  index_t layers() const noexcept { return Q_; }
  index_t codes() const noexcept { return C_; }
  index_t dim() const noexcept { return d_; }
  /// (Q, C, d) code vectors.
  const Tensor<T, dynamic_shape<3>>& codebook() const noexcept { return codebook_; }
  /// (Q, C) EMA assignment counts.
  const Tensor<T, dynamic_shape<2>>& ema_count() const noexcept { return ema_count_; }

  /// x (M, d). training: EMA updates, dead-code resets, and quantizer dropout with
  /// probability `dropout`; rng drives the dropout draw and the reset picks (the same on
  /// every process of `job`). job: the processes whose rows together are the batch (x holds
  /// this process's rows); used in training only.
  Quantized<T> operator()(Tape<T>& tape, const Var<T, 2>& x, bool training, double dropout, Rng& rng,
                          Collective& job = single_process()) {
    const auto e = x.extents();
    const index_t M = e[0];
    if (e[1] != d_)
      throw shape_error("samor::model::ResidualVQ: input " + shape_string(e) + " must be (M, " + std::to_string(d_) +
                        ")");
    Quantized<T> out;
    index_t active = Q_;
    if (training && Q_ > 1 && rng.uniform() < dropout) active = 1 + static_cast<index_t>(rng.below(static_cast<std::uint64_t>(Q_)));
    out.stats.active_layers = active;
    const auto xc = contiguous(x);
    const T* xv = xc.value().data();
    // Where this process's rows sit among the job's (offset) and how many rows the job has.
    const Collective::Share rows = training ? job.share(M) : Collective::Share{0, M};
    if (training && initialized_(0) == T(0)) init_from(xv, M, rows, rng, job);

    Tensor<T, dynamic_shape<2>> residual({M, d_}, uninitialized);  // r_q
    std::memcpy(residual.data(), xv, sizeof(T) * static_cast<std::size_t>(M * d_));
    Tensor<T, dynamic_shape<2>> sum({M, d_});  // sum of chosen codes so far
    out.codes = Tensor<index_t, dynamic_shape<2>>({M, Q_}, index_t{-1});
    Tensor<T, dynamic_shape<2>> diffs({M, d_}, uninitialized);  // sum over layers of (r_q - c_q)
    diffs.fill(T(0));
    double commit = 0;
    std::vector<index_t> idx(static_cast<std::size_t>(M));
    for (index_t q = 0; q < active; ++q) {
      nearest(q, residual, idx);
      const T* cb = codebook_.data() + q * C_ * d_;
      for (index_t m = 0; m < M; ++m) {
        const index_t c = idx[static_cast<std::size_t>(m)];
        out.codes(m, q) = c;
        T* r = residual.data() + m * d_;
        T* s = sum.data() + m * d_;
        T* df = diffs.data() + m * d_;
        const T* code = cb + c * d_;
        for (index_t k = 0; k < d_; ++k) {
          const T diff = r[k] - code[k];
          commit += static_cast<double>(diff) * static_cast<double>(diff);
          df[k] += diff;
          s[k] += code[k];
        }
      }
      if (training) out.stats.resets += ema_update(q, residual, idx, rows, rng, job, q == 0 ? &out.stats : nullptr);
      else if (q == 0) layer_stats(local_counts(idx), static_cast<double>(M), out.stats);
      // Next residual: r - c (with the codebook before this step's EMA update, as assigned).
      for (index_t m = 0; m < M; ++m) {
        T* r = residual.data() + m * d_;
        const T* s = sum.data() + m * d_;
        const T* x0 = xv + m * d_;
        for (index_t k = 0; k < d_; ++k) r[k] = x0[k] - s[k];
      }
    }
    // Straight-through values: forward = sum of codes, backward = identity into x.
    out.values = tape.template make<2>({M, d_}, x.requires_grad());
    out.values.value() = sum;
    {
      const auto v = out.values;
      tape.set_backward(v.id(), [xc, v] { samor::detail::add_grad(xc, v.grad()); });
    }
    // Commitment: mean over active layers and elements of (r_q - c_q)^2, codes held fixed;
    // d/dx = 2 sum_q (r_q - c_q) / (active M d) (each r_q = x - codes of lower layers). M is
    // the job's row count: the processes' terms add up to the mean over the whole batch.
    const T scale = T(1) / static_cast<T>(static_cast<double>(active) * static_cast<double>(rows.total * d_));
    out.commitment = tape.template make<0>({}, x.requires_grad());
    out.commitment.value()() = static_cast<T>(commit) * scale;
    {
      const auto c = out.commitment;
      tape.set_backward(c.id(), [xc, c, diffs = std::move(diffs), scale] {
        samor::detail::add_grad(xc, diffs * (T(2) * scale * c.grad()()));
      });
    }
    return out;
  }

  /// Codes (M, Q) -> values (M, d): the sum over layers of the chosen codes (-1 stops).
  Tensor<T, dynamic_shape<2>> lookup(const Tensor<index_t, dynamic_shape<2>>& codes) const {
    const index_t M = codes.extents()[0];
    if (codes.extents()[1] != Q_)
      throw shape_error("samor::model::ResidualVQ::lookup: codes " + shape_string(codes.extents()) + " must be (M, " +
                        std::to_string(Q_) + ")");
    Tensor<T, dynamic_shape<2>> out({M, d_});
    for (index_t m = 0; m < M; ++m)
      for (index_t q = 0; q < Q_; ++q) {
        const index_t c = codes(m, q);
        if (c < 0) break;
        if (c >= C_) throw error("samor::model::ResidualVQ::lookup: code " + std::to_string(c) + " out of range");
        const T* code = codebook_.data() + (q * C_ + c) * d_;
        for (index_t k = 0; k < d_; ++k) out(m, k) += code[k];
      }
    return out;
  }

  /// The EMA state and codebook, as named buffers (saved and restored with the parameters).
  template <class F>
  void for_each_buffer(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "codebook"), codebook_);
    f(nn::join_name(prefix, "ema_count"), ema_count_);
    f(nn::join_name(prefix, "ema_sum"), ema_sum_);
    f(nn::join_name(prefix, "initialized"), initialized_);
  }

 private:
  // idx[m] = argmin_c |r_m - code_c|^2 = argmin_c (|code_c|^2 - 2 r_m . code_c), one GEMM.
  void nearest(index_t q, const Tensor<T, dynamic_shape<2>>& r, std::vector<index_t>& idx) const {
    const index_t M = r.extents()[0];
    const TensorView<const T, dynamic_shape<2>> cb(codebook_.data() + q * C_ * d_, {C_, d_});
    Tensor<T, dynamic_shape<2>> dots({M, C_}, uninitialized);
    dots = matmul(r, transpose(cb));  // (M, C)
    std::vector<T> norms(static_cast<std::size_t>(C_));
    for (index_t c = 0; c < C_; ++c) {
      T n = 0;
      for (index_t k = 0; k < d_; ++k) n += cb(c, k) * cb(c, k);
      norms[static_cast<std::size_t>(c)] = n;
    }
    for (index_t m = 0; m < M; ++m) {
      const T* row = dots.data() + m * C_;
      index_t best = 0;
      T best_d = std::numeric_limits<T>::infinity();
      for (index_t c = 0; c < C_; ++c) {
        const T dist = norms[static_cast<std::size_t>(c)] - T(2) * row[c];
        if (dist < best_d) {
          best_d = dist;
          best = c;
        }
      }
      idx[static_cast<std::size_t>(m)] = best;
    }
  }

  std::vector<double> local_counts(const std::vector<index_t>& idx) const {
    std::vector<double> count(static_cast<std::size_t>(C_));
    for (index_t c : idx) count[static_cast<std::size_t>(c)] += 1;
    return count;
  }

  // Perplexity and usage of a layer's code counts over n rows.
  void layer_stats(std::span<const double> count, double n, QuantizeStats& st) const {
    double h = 0;
    index_t used = 0;
    for (double k : count)
      if (k > 0) {
        ++used;
        h -= (k / n) * std::log(k / n);
      }
    st.perplexity = std::exp(h);
    st.usage = static_cast<double>(used) / static_cast<double>(C_);
  }

  // Rows `picks` of the job's batch (job-wide row numbers), (picks, d): each process copies
  // the rows it holds (x: its M rows from rows.offset) and the job sums the zeros around them.
  std::vector<T> job_rows(const T* x, index_t M, const Collective::Share& rows, const std::vector<long long>& picks,
                          Collective& job) const {
    std::vector<T> out(picks.size() * static_cast<std::size_t>(d_), T(0));
    for (std::size_t i = 0; i < picks.size(); ++i) {
      const long long m = picks[i] - rows.offset;
      if (m >= 0 && m < M) std::copy_n(x + m * d_, d_, out.data() + i * static_cast<std::size_t>(d_));
    }
    if (job.size() > 1 && !picks.empty()) job.sum(out.data(), out.size());
    return out;
  }

  // EMA of counts and sums of the residuals assigned to each code of layer q (summed over the
  // job); dead codes (EMA count below threshold) take a random residual of the job's batch.
  // Returns the resets; `stats`, if given, receives the layer's perplexity and usage.
  index_t ema_update(index_t q, const Tensor<T, dynamic_shape<2>>& r, const std::vector<index_t>& idx,
                     const Collective::Share& rows, Rng& rng, Collective& job, QuantizeStats* stats) {
    const index_t M = r.extents()[0];
    // counts (C) then sums (C, d), one buffer: one reduction.
    std::vector<double> acc(static_cast<std::size_t>(C_ + C_ * d_));
    double* count = acc.data();
    double* sums = acc.data() + C_;
    for (index_t m = 0; m < M; ++m) {
      const index_t c = idx[static_cast<std::size_t>(m)];
      count[c] += 1;
      for (index_t k = 0; k < d_; ++k) sums[c * d_ + k] += r(m, k);
    }
    if (job.size() > 1) job.sum(acc.data(), acc.size());
    if (stats) layer_stats({count, static_cast<std::size_t>(C_)}, static_cast<double>(rows.total), *stats);
    const T a = static_cast<T>(decay_), b = static_cast<T>(1 - decay_);
    // Dead codes and the job-wide rows that replace them, drawn in code order.
    std::vector<index_t> dead;
    std::vector<long long> picks;
    for (index_t c = 0; c < C_; ++c) {
      T& n = ema_count_(q, c);
      n = a * n + b * static_cast<T>(count[c]);
      if (n < static_cast<T>(threshold_) && rows.total > 0) {
        dead.push_back(c);
        picks.push_back(static_cast<long long>(rng.below(static_cast<std::uint64_t>(rows.total))));
      }
    }
    const std::vector<T> fresh = job_rows(r.data(), M, rows, picks, job);  // (dead, d)
    std::size_t next = 0;
    for (index_t c = 0; c < C_; ++c) {
      T* s = ema_sum_.data() + (q * C_ + c) * d_;
      T* code = codebook_.data() + (q * C_ + c) * d_;
      if (next < dead.size() && dead[next] == c) {
        const T* v = fresh.data() + next * static_cast<std::size_t>(d_);
        for (index_t k = 0; k < d_; ++k) code[k] = s[k] = v[k];
        ema_count_(q, c) = T(1);
        ++next;
        continue;
      }
      const T n = ema_count_(q, c);
      for (index_t k = 0; k < d_; ++k) {
        s[k] = a * s[k] + b * static_cast<T>(sums[c * d_ + k]);
        code[k] = s[k] / n;
      }
    }
    return static_cast<index_t>(dead.size());
  }

  // First training batch: every layer's codes start as random input vectors of the job's
  // batch, scaled down for the deeper layers (their residuals are smaller).
  void init_from(const T* x, index_t M, const Collective::Share& rows, Rng& rng, Collective& job) {
    if (rows.total == 0) return;
    std::vector<long long> picks(static_cast<std::size_t>(Q_ * C_));
    for (auto& m : picks) m = static_cast<long long>(rng.below(static_cast<std::uint64_t>(rows.total)));
    const std::vector<T> picked = job_rows(x, M, rows, picks, job);  // (Q C, d)
    for (index_t q = 0; q < Q_; ++q) {
      const T scale = static_cast<T>(std::pow(0.5, static_cast<double>(q)));
      for (index_t c = 0; c < C_; ++c) {
        const T* v = picked.data() + (q * C_ + c) * d_;
        T* code = codebook_.data() + (q * C_ + c) * d_;
        T* s = ema_sum_.data() + (q * C_ + c) * d_;
        for (index_t k = 0; k < d_; ++k) code[k] = s[k] = v[k] * (q == 0 ? T(1) : scale * T(0.1));
        ema_count_(q, c) = T(1);
      }
    }
    initialized_(0) = T(1);
  }

  index_t Q_, C_, d_;
  double decay_, threshold_;
  Tensor<T, dynamic_shape<3>> codebook_;   // (Q, C, d)
  Tensor<T, dynamic_shape<2>> ema_count_;  // (Q, C)
  Tensor<T, dynamic_shape<3>> ema_sum_;    // (Q, C, d)
  Tensor<T, dynamic_shape<1>> initialized_;  // (1): 0 until the first training batch
};

}  // namespace samor::model
// ---- end samor/tokenizer/rvq.hpp ----
// ---- begin samor/tokenizer/trajectory_loss.hpp ----
// The tokenizer's trajectory term: decoded and true joint positions compared in the frame of
// the window's first frame, the root's facing and path integrated as decode_features does.
//
//   auto l = samor::model::trajectory_loss(tape, pred, x, body, stats);  // pred, x (B, T, J, 13)

#include <vector>


namespace samor::model {

/// Joint positions in the frame of the window's first frame, as decode_features builds
/// them: the root's facing changes and velocities integrated from the window's start, each
/// root-relative position turned by the facing so far. A small error in every frame's turn
/// adds up along a clip; the position term (each frame's own facing frame) cannot see it,
/// this one does. Smooth-L1 (beta 0.02, normalized units) over the non-root joints of
/// pred and x (B, T, J, 13), normalized; body (B, 1, J, 1) marks them.
template <class T>
Var<T, 0> trajectory_loss(Tape<T>& tape, const Var<T, 4>& pred, const Var<T, 4>& x, const Tensor<T, dynamic_shape<4>>& body,
                          const data::FeatureStats& stats) {
  const auto e = x.extents();
  const index_t Tn = e[1];
  // Exclusive prefix sums over time as one product: (.., T) x upper (T, T), U[s][t] = [s < t].
  Tensor<T, dynamic_shape<2>> upper({Tn, Tn});
  for (index_t s = 0; s < Tn; ++s)
    for (index_t t = s + 1; t < Tn; ++t) upper(s, t) = T(1);
  auto up = tape.constant(upper);  // (T, T)
  Tensor<T, dynamic_shape<1>> sd({3}), mu({3});
  for (int a = 0; a < 3; ++a) {
    sd(a) = static_cast<T>(stats.joint_std[static_cast<std::size_t>(a)]);
    mu(a) = static_cast<T>(stats.joint_mean[static_cast<std::size_t>(a)]);
  }
  auto sdv = tape.constant(sd), muv = tape.constant(mu);  // (3)
  auto mb = tape.constant(body);                          // (B, 1, J, 1)
  auto denorm_root = [&](const Var<T, 4>& f, int dim) {    // (B, T, 1, 1) in feature units
    const auto k = static_cast<std::size_t>(dim);
    return slice(slice(f, 2, 0, 1), 3, dim, dim + 1) * static_cast<T>(stats.root_std[k]) + static_cast<T>(stats.root_mean[k]);
  };
  auto world = [&](const Var<T, 4>& f) {  // (B, T, J, 3): positions in the window's start frame
    const index_t B = f.extents()[0];
    auto turn = reshape(denorm_root(f, 0), {B, index_t(1), Tn});            // facing change per frame
    auto yaw = reshape(matmul(turn, up), {B, Tn, index_t(1), index_t(1)});  // facing at t, from 0
    auto c = cos(yaw), s = sin(yaw);
    auto vx = denorm_root(f, 9), vz = denorm_root(f, 11);                   // root velocity in F_t
    auto gx = c * vx + s * vz, gz = c * vz - s * vx;                       // ... in the start frame
    auto px = reshape(matmul(reshape(gx, {B, index_t(1), Tn}), up), {B, Tn, index_t(1), index_t(1)});
    auto pz = reshape(matmul(reshape(gz, {B, index_t(1), Tn}), up), {B, Tn, index_t(1), index_t(1)});
    auto rel = (slice(f, 3, 0, 3) * sdv + muv) * mb;                        // (B, T, J, 3) in F_t
    auto rx = slice(rel, 3, 0, 1), ry = slice(rel, 3, 1, 2), rz = slice(rel, 3, 2, 3);
    return concat(std::vector<Var<T, 4>>{(c * rx + s * rz + px) * mb, ry, (c * rz - s * rx + pz) * mb}, 3);
  };
  return smooth_l1_loss(world(pred), world(x), T(0.02));
}

}  // namespace samor::model
// ---- end samor/tokenizer/trajectory_loss.hpp ----
// ---- begin samor/tokenizer/part_tokenizer.hpp ----
// The SAMoR part tokenizer (stage 1 of DESIGN.md): an RVQ-VAE that turns motion of any
// skeleton into K part tokens per (downsampled) time step, and decodes tokens on any
// target skeleton. Shapes: B clips, T frames, T' = T / downsample, J joints (padded, with a
// mask), d width, K parts, Q residual layers.
//
//   encoder: features (B, T, J, 13) -> linear + skeleton encoding -> temporal downsampling
//            per joint -> + time embedding -> L graph blocks (spatial attention with graph
//            bias and mask, temporal attention, feed-forward)
//   pooling: K learned queries cross-attend to the J joints of each step -> (B, T', K, d)
//   RVQ:     one shared codebook set -> codes (B, T', K, Q), straight-through values
//   decoder: the target skeleton's joint encodings (+ time) cross-attend to the K tokens
//            (+ part embedding) -> L graph blocks on the target -> temporal upsampling ->
//            layer norm -> head -> features (B, T, J', 13)
//
// With parts = 0 the tokens are the joints themselves (no pooling): the per-joint
// baseline, whose decoder attends to the source's joint tokens instead of K parts.

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>


namespace samor::model {

/// The loss terms of one forward pass (values for logging; `total` to back-propagate).
template <class T>
struct TokenizerLosses {
  Var<T, 0> total;
  Var<T, 4> prediction;  // (B, T, J, 13) normalized features decoded on the batch's own rigs
  double reconstruction = 0, position = 0, velocity = 0, trajectory = 0, commitment = 0, attention = 0, decoder_attention = 0;
  QuantizeStats quantizer;
};

/// What the encoder hands to the quantizer.
template <class T>
struct Encoded {
  Var<T, 3> tokens;  // (B T', K, d), or (B T', J, d) for per-joint tokens
  Var<T, 4> probs;   // pooling attention (B T', H, K, J); empty for per-joint tokens
  index_t steps = 0; // T'
};

template <class T>
class PartTokenizer {
 public:
  explicit PartTokenizer(const TokenizerConfig& config, std::uint64_t seed = 1)
      : cfg_((config.validate(), config)), init_rng_(seed), rng_(seed ^ 0x5eed5eed5eedULL),
        enc_skeleton_(init_rng_, cfg_.d_model, cfg_.anchor_frequencies, cfg_.name_buckets, cfg_.use_names,
                      anchor_pose_named(cfg_.anchor_pose)),
        dec_skeleton_(init_rng_, cfg_.d_model, cfg_.anchor_frequencies, cfg_.name_buckets, cfg_.use_names,
                      anchor_pose_named(cfg_.anchor_pose)),
        input_(init_rng_, feature_dim, cfg_.d_model), pool_ln_(cfg_.d_model),
        pool_(init_rng_, {cfg_.d_model, cfg_.heads}), prequant_ln_(cfg_.d_model),
        prequant_(init_rng_, cfg_.d_model, cfg_.d_model),
        rvq_(init_rng_, cfg_.rvq_layers, cfg_.codebook_size, cfg_.d_model, cfg_.ema_decay, cfg_.dead_code_threshold),
        unpool_ln_q_(cfg_.d_model), unpool_ln_m_(cfg_.d_model), unpool_(init_rng_, {cfg_.d_model, cfg_.heads}),
        unpool_ff_ln_(cfg_.d_model), unpool_ff1_(init_rng_, cfg_.d_model, cfg_.ff_mult * cfg_.d_model),
        unpool_ff2_(init_rng_, cfg_.ff_mult * cfg_.d_model, cfg_.d_model), out_ln_(cfg_.d_model),
        head_(init_rng_, cfg_.d_model, feature_dim) {
    const index_t d = cfg_.d_model;
    const index_t convs = cfg_.downsample == 4 ? 2 : cfg_.downsample == 2 ? 1 : 0;
    for (index_t i = 0; i < convs; ++i) {
      down_.emplace_back(init_rng_, d, d, 4, 2, 1);
      up_.emplace_back(init_rng_, d, d, 4, 2, 1);
    }
    for (index_t i = 0; i < cfg_.encoder_blocks; ++i) {
      enc_blocks_.emplace_back(init_rng_, d, cfg_.heads, cfg_.ff_mult);
      enc_bias_.emplace_back(cfg_.heads);
    }
    for (index_t i = 0; i < cfg_.decoder_blocks; ++i) {
      dec_blocks_.emplace_back(init_rng_, d, cfg_.heads, cfg_.ff_mult);
      dec_bias_.emplace_back(cfg_.heads);
    }
    const index_t K = std::max<index_t>(cfg_.parts, 1);
    queries_ = Parameter<T, 2>({K, d});
    fill_normal(queries_.value, init_rng_, 0.0, 0.5);
    part_embed_ = Parameter<T, 2>({K, d});
    fill_normal(part_embed_.value, init_rng_, 0.0, 0.5);
  }

  const TokenizerConfig& config() const noexcept { return cfg_; }
  ResidualVQ<T>& quantizer() noexcept { return rvq_; }
  const ResidualVQ<T>& quantizer() const noexcept { return rvq_; }
  /// The generator behind name dropout, quantizer dropout and code resets.
  Rng& rng() noexcept { return rng_; }
  const Rng& rng() const noexcept { return rng_; }

  /// Encoder and pooling: x (B, T, J, 13) normalized features of the `src` skeletons. job
  /// (training only): the processes whose batches together are the step's batch; name
  /// dropout is drawn for the whole batch, so every process's generator stays in step.
  Encoded<T> encode(Tape<T>& tape, const Var<T, 4>& x, const SkeletonInputs& src, bool training,
                    Collective& job = single_process()) {
    const auto e = x.extents();
    const index_t B = e[0], Tn = e[1], J = e[2], d = cfg_.d_model;
    check_inputs(e, src, "encode");
    if (Tn % cfg_.downsample)
      throw shape_error("samor::model::PartTokenizer::encode: " + std::to_string(Tn) +
                        " frames is not a multiple of the downsampling factor " + std::to_string(cfg_.downsample));
    std::vector<bool> dropped(static_cast<std::size_t>(B));
    if (training && cfg_.use_names) {
      const auto share = job.share(B);  // this batch's windows in the job's batch
      for (long long b = 0; b < share.total; ++b) {
        const bool drop = rng_.uniform() < cfg_.name_dropout;
        if (b >= share.offset && b < share.offset + B) dropped[static_cast<std::size_t>(b - share.offset)] = drop;
      }
    }
    auto cond = enc_skeleton_(tape, src, dropped);                         // (B, J, d)
    auto h = input_(tape, x) + unsqueeze(cond, 1);                        // (B, T, J, d)
    h = downsample(tape, h);                                               // (B, T', J, d)
    const index_t Ts = h.extents()[1];
    h = h + tape.constant(reshape(time_embedding(Ts, d), extents_t<4>{1, Ts, 1, d}));
    const auto pair_index = pair_bias_index(src);
    const auto mask = repeat_mask(src.joint_mask, Ts);  // (B T', J)
    for (std::size_t i = 0; i < enc_blocks_.size(); ++i) {
      const auto bias = enc_bias_[i](tape, pair_index, B, J);
      h = enc_blocks_[i](tape, h, &bias, &mask);
    }
    auto joints = reshape(h, extents_t<3>{B * Ts, J, d});
    Encoded<T> out;
    out.steps = Ts;
    if (cfg_.per_joint_tokens()) {
      out.tokens = prequant_(tape, prequant_ln_(tape, joints));
      return out;
    }
    const index_t K = cfg_.parts;
    auto q = tape.constant(Tensor<T, dynamic_shape<3>>({B * Ts, K, d})) + tape.parameter(queries_);  // (B T', K, d)
    const auto prior = uses_slot_prior() ? slot_prior(tape, src, false) : Var<T, 4>();  // (B, H, K, J)
    auto pooled = pool_.cross(tape, q, pool_ln_(tape, joints), uses_slot_prior() ? &prior : nullptr, &mask, &out.probs);
    out.tokens = prequant_(tape, prequant_ln_(tape, q + pooled));  // (B T', K, d)
    return out;
  }

  /// Quantizes tokens (N, K, d) -> (values (N K, d) straight-through, codes (N K, Q), commitment).
  /// job (training only): as for encode; the codebook's statistics are the job's.
  Quantized<T> quantize(Tape<T>& tape, const Var<T, 3>& tokens, bool training, Collective& job = single_process()) {
    const auto e = tokens.extents();
    return rvq_(tape, reshape(tokens, extents_t<2>{e[0] * e[1], e[2]}), training, cfg_.quantizer_dropout, rng_, job);
  }

  /// Decoder: token values (B T', K, d) (or (B T', Jsrc, d) per joint, with `src` the source
  /// skeletons) on the `dst` skeletons -> features (B, T' downsample, Jdst, 13).
  /// unpool_probs, if given, receives the inverse pooling's attention (B T', H, Jdst, K).
  Var<T, 4> decode(Tape<T>& tape, const Var<T, 3>& values, const SkeletonInputs& dst, index_t steps,
                   const SkeletonInputs* src = nullptr, Var<T, 4>* unpool_probs = nullptr) {
    const index_t B = dst.size(), J = dst.max_joints(), d = cfg_.d_model;
    const auto ev = values.extents();
    if (ev[0] != B * steps || ev[2] != d)
      throw shape_error("samor::model::PartTokenizer::decode: token values " + shape_string(ev) + " for " +
                        std::to_string(B) + " target skeletons and " + std::to_string(steps) + " steps");
    const std::vector<bool> none(static_cast<std::size_t>(B));
    auto cond = dec_skeleton_(tape, dst, none);  // (B, J, d)
    auto qry = unsqueeze(cond, 1) + tape.constant(reshape(time_embedding(steps, d), extents_t<4>{1, steps, 1, d}));
    auto q3 = reshape(qry, extents_t<3>{B * steps, J, d});  // (B T', J, d)
    Var<T, 3> memory;
    Tensor<std::uint8_t, dynamic_shape<2>> memory_mask;
    if (cfg_.per_joint_tokens()) {
      if (!src || src->size() != B || src->max_joints() != ev[1])
        throw shape_error("samor::model::PartTokenizer::decode: per-joint tokens need the source skeletons");
      auto src_cond = reshape(enc_skeleton_(tape, *src, none), extents_t<4>{B, 1, ev[1], d});
      memory = reshape(reshape(values, extents_t<4>{B, steps, ev[1], d}) + src_cond, extents_t<3>{B * steps, ev[1], d});
      memory_mask = repeat_mask(src->joint_mask, steps);
    } else {
      if (ev[1] != cfg_.parts)
        throw shape_error("samor::model::PartTokenizer::decode: " + std::to_string(ev[1]) + " tokens per step, the model has " +
                          std::to_string(cfg_.parts) + " parts");
      memory = values + tape.parameter(part_embed_);
    }
    const auto prior = uses_slot_prior() ? slot_prior(tape, dst, true) : Var<T, 4>();  // (B, H, J, K)
    auto h3 = q3 + unpool_.cross(tape, unpool_ln_q_(tape, q3), unpool_ln_m_(tape, memory), uses_slot_prior() ? &prior : nullptr,
                                 cfg_.per_joint_tokens() ? &memory_mask : nullptr, unpool_probs);
    h3 = h3 + unpool_ff2_(tape, gelu(unpool_ff1_(tape, unpool_ff_ln_(tape, h3))));
    auto h = reshape(h3, extents_t<4>{B, steps, J, d});
    const auto pair_index = pair_bias_index(dst);
    const auto mask = repeat_mask(dst.joint_mask, steps);
    for (std::size_t i = 0; i < dec_blocks_.size(); ++i) {
      const auto bias = dec_bias_[i](tape, pair_index, B, J);
      h = dec_blocks_[i](tape, h, &bias, &mask);
    }
    h = upsample(tape, h);                     // (B, T, J, d)
    return head_(tape, out_ln_(tape, h));      // (B, T, J, 13)
  }

  /// One training (or validation) pass over a normalized batch: reconstruction on the
  /// batch's own skeletons and every loss term. stats: the normalization (for the position
  /// and velocity terms in normalized units).
  ///
  /// Data-parallel training: with `job` of several processes (training only), `batch` is this
  /// process's share of the step's batch and every term is this share's part of the mean
  /// over the whole batch (the denominators are the job's), so the terms, and their
  /// gradients, summed over the job are those of one process holding the whole batch.
  TokenizerLosses<T> losses(Tape<T>& tape, const data::Batch& batch, const data::FeatureStats& stats, bool training,
                            Collective& job = single_process()) {
    Collective& share = training ? job : single_process();
    const SkeletonInputs src = skeleton_inputs(batch);
    auto x = tape.input(batch.features);  // (B, T, J, 13)
    auto enc = encode(tape, x, src, training, share);
    auto qz = quantize(tape, enc.tokens, training, share);
    auto values = reshape(qz.values, enc.tokens.extents());
    const bool supervise_parts = !cfg_.per_joint_tokens() && cfg_.parts > 1;
    Var<T, 4> unpool_probs;
    auto pred = decode(tape, values, src, enc.steps, &src,
                       supervise_parts && cfg_.decoder_attention_supervision > 0 ? &unpool_probs : nullptr);
    TokenizerLosses<T> out;
    out.prediction = pred;
    out.quantizer = qz.stats;
    const auto e = batch.features.extents();
    const index_t B = e[0], Tn = e[1], J = e[2];
    // Reconstruction: Smooth-L1 on normalized features over real joints.
    Tensor<T, dynamic_shape<4>> real({B, 1, J, 1}), body({B, 1, J, 1});
    index_t real_count = 0;
    for (index_t b = 0; b < B; ++b)
      for (index_t j = 0; j < batch.joint_counts[static_cast<std::size_t>(b)]; ++j) {
        real(b, 0, j, 0) = T(1);
        body(b, 0, j, 0) = j > 0 ? T(1) : T(0);
        ++real_count;
      }
    // The denominators of the means: real joints, windows, slot labels of the pooling and of
    // the inverse pooling, over the whole batch (the job's).
    const bool supervise = cfg_.attention_supervision > 0 && supervise_parts;
    const bool supervise_decoder = cfg_.decoder_attention_supervision > 0 && supervise_parts;
    const SlotLabels pool_labels = supervise ? pooling_labels(src, cfg_.parts, J) : SlotLabels{};
    const SlotLabels unpool_labels = supervise_decoder ? unpooling_labels(src, J, cfg_.parts) : SlotLabels{};
    double totals[4] = {static_cast<double>(real_count), static_cast<double>(B), static_cast<double>(pool_labels.rows),
                        static_cast<double>(unpool_labels.rows)};
    if (share.size() > 1) share.sum(totals, 4);
    const double real_total = totals[0], body_total = totals[0] - totals[1];
    auto m = tape.constant(real);  // constant: a copy (the local dies before backward)
    const T fill = static_cast<T>(static_cast<double>(B * J) / std::max(real_total, 1.0));
    auto rec = smooth_l1_loss(pred * m, x * m) * fill;
    Var<T, 0> total = rec;
    out.reconstruction = rec.item();
    if (cfg_.position_weight > 0) {
      // Root-relative joint positions in normalized units (feature dims 0..2 of non-root rows).
      Tensor<T, dynamic_shape<1>> sd({3}), mu({3});
      for (int a = 0; a < 3; ++a) {
        sd(a) = static_cast<T>(stats.joint_std[static_cast<std::size_t>(a)]);
        mu(a) = static_cast<T>(stats.joint_mean[static_cast<std::size_t>(a)]);
      }
      auto sdv = tape.constant(sd), muv = tape.constant(mu);  // (3)
      auto mb = tape.constant(body);                          // (B, 1, J, 1)
      auto pp = (slice(pred, 3, 0, 3) * sdv + muv) * mb;  // (B, T, J, 3)
      auto tp = (slice(x, 3, 0, 3) * sdv + muv) * mb;
      const T body_fill = static_cast<T>(static_cast<double>(B * J) / std::max(body_total, 1.0));
      auto pos = smooth_l1_loss(pp, tp, T(0.02)) * body_fill;
      auto vel = smooth_l1_loss(slice(pp, 1, 1, Tn) - slice(pp, 1, 0, Tn - 1), slice(tp, 1, 1, Tn) - slice(tp, 1, 0, Tn - 1),
                                T(0.02)) * (body_fill * T(4));
      out.position = pos.item();
      out.velocity = vel.item();
      total = total + (pos + vel) * static_cast<T>(cfg_.position_weight);
    }
    if (cfg_.trajectory_weight > 0 && Tn > 1) {
      auto traj = trajectory_loss(tape, pred, x, body, stats) * static_cast<T>(static_cast<double>(B * J) / std::max(body_total, 1.0));
      out.trajectory = traj.item();
      total = total + traj * static_cast<T>(cfg_.trajectory_weight);
    }
    out.commitment = qz.commitment.item();
    total = total + qz.commitment * static_cast<T>(cfg_.commitment);
    if (supervise) {
      auto att = label_kl_divergence(tape, enc.probs, pool_labels.target, totals[2], enc.steps);
      out.attention = att.item();
      total = total + att * static_cast<T>(cfg_.attention_supervision);
    }
    if (supervise_decoder) {
      auto att = label_kl_divergence(tape, unpool_probs, unpool_labels.target, totals[3], enc.steps);
      out.decoder_attention = att.item();
      total = total + att * static_cast<T>(cfg_.decoder_attention_supervision);
    }
    out.total = total;
    return out;
  }

  /// Topology-agnostic attention supervision: cross-entropy between the pooling attention
  /// of part k (mean over heads) and slot k's soft labels normalized over the joints, for
  /// k < min(K, 8) and the slots each rig has, less the labels' entropy (so the KL
  /// divergence: 0 when the attention matches). probs (B T', H, K, J).
  Var<T, 0> attention_supervision(Tape<T>& tape, const Var<T, 4>& probs, const SkeletonInputs& src, index_t steps) {
    const auto labels = pooling_labels(src, probs.extents()[2], probs.extents()[3]);
    return label_kl_divergence(tape, probs, labels.target, static_cast<double>(labels.rows), steps);
  }

  /// The same labels read the other way, on the decoder's inverse pooling: cross-entropy
  /// (less the labels' entropy) between the attention of joint j over the part tokens (mean
  /// over heads) and j's slot label over the first min(K, 8) tokens, for the real joints
  /// with a label. probs (B T', H, J, K).
  Var<T, 0> decoder_attention_supervision(Tape<T>& tape, const Var<T, 4>& probs, const SkeletonInputs& dst,
                                          index_t steps) {
    const auto labels = unpooling_labels(dst, probs.extents()[2], probs.extents()[3]);
    return label_kl_divergence(tape, probs, labels.target, static_cast<double>(labels.rows), steps);
  }

  /// Inference: codes (B, T', tokens, Q) of normalized features x (B, T, J, 13).
  Tensor<index_t, dynamic_shape<4>> encode_codes(const Tensor<float, dynamic_shape<4>>& x, const SkeletonInputs& src) {
    NoGrad ng;
    Tape<T> tape;
    auto enc = encode(tape, tape.input(x), src, false);
    auto qz = quantize(tape, enc.tokens, false);
    const auto e = enc.tokens.extents();
    const index_t B = x.extents()[0];
    Tensor<index_t, dynamic_shape<4>> codes({B, enc.steps, e[1], cfg_.rvq_layers});
    std::copy_n(qz.codes.data(), qz.codes.size(), codes.data());
    return codes;
  }

  /// Inference: features (B, T' downsample, Jdst, 13) from codes (B, T', tokens, Q) on `dst`
  /// (`src`: the source skeletons, needed for per-joint tokens).
  Tensor<float, dynamic_shape<4>> decode_codes(const Tensor<index_t, dynamic_shape<4>>& codes, const SkeletonInputs& dst,
                                               const SkeletonInputs* src = nullptr) {
    NoGrad ng;
    Tape<T> tape;
    const auto e = codes.extents();
    const index_t B = e[0], steps = e[1], tokens = e[2];
    const Tensor<index_t, dynamic_shape<2>> flat = reshape(codes, extents_t<2>{B * steps * tokens, e[3]});
    auto values = tape.constant(reshape(rvq_.lookup(flat), extents_t<3>{B * steps, tokens, cfg_.d_model}));
    auto out = decode(tape, values, dst, steps, src);
    return out.value().eval();
  }

  /// Inference: x (B, T, J, 13) encoded and decoded on its own skeletons with the continuous
  /// tokens, skipping the codebook: what the reconstruction would be without quantization.
  Tensor<float, dynamic_shape<4>> reconstruct_unquantized(const Tensor<float, dynamic_shape<4>>& x, const SkeletonInputs& src) {
    NoGrad ng;
    Tape<T> tape;
    auto enc = encode(tape, tape.input(x), src, false);
    return decode(tape, enc.tokens, src, enc.steps, &src).value().eval();
  }

  /// Inference: the pooling attention (B T', K, J) averaged over heads, for inspection.
  Tensor<float, dynamic_shape<3>> pooling_attention(const Tensor<float, dynamic_shape<4>>& x, const SkeletonInputs& src) {
    NoGrad ng;
    Tape<T> tape;
    auto enc = encode(tape, tape.input(x), src, false);
    if (cfg_.per_joint_tokens()) throw error("samor::model::PartTokenizer: per-joint tokens have no pooling attention");
    return mean(enc.probs.value(), 1).eval();
  }

  /// Inference: the decoder's inverse-pooling attention (B T', J, K) averaged over heads when
  /// the codes of x (B, T, J, 13) are decoded on their own skeletons: which part token each
  /// joint reads.
  Tensor<float, dynamic_shape<3>> unpooling_attention(const Tensor<float, dynamic_shape<4>>& x, const SkeletonInputs& src) {
    NoGrad ng;
    Tape<T> tape;
    if (cfg_.per_joint_tokens()) throw error("samor::model::PartTokenizer: per-joint tokens have no part tokens to read");
    auto enc = encode(tape, tape.input(x), src, false);
    auto qz = quantize(tape, enc.tokens, false);
    Var<T, 4> probs;
    decode(tape, reshape(qz.values, enc.tokens.extents()), src, enc.steps, &src, &probs);
    return mean(probs.value(), 1).eval();
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    enc_skeleton_.for_each_parameter(join_name(prefix, "encoder.skeleton"), f);
    input_.for_each_parameter(join_name(prefix, "encoder.input"), f);
    for (std::size_t i = 0; i < down_.size(); ++i) down_[i].for_each_parameter(join_name(prefix, "encoder.down." + std::to_string(i)), f);
    for (std::size_t i = 0; i < enc_blocks_.size(); ++i) {
      enc_bias_[i].for_each_parameter(join_name(prefix, "encoder.blocks." + std::to_string(i) + ".graph_bias"), f);
      enc_blocks_[i].for_each_parameter(join_name(prefix, "encoder.blocks." + std::to_string(i)), f);
    }
    if (!cfg_.per_joint_tokens()) {
      f(join_name(prefix, "pool.queries"), queries_);
      pool_ln_.for_each_parameter(join_name(prefix, "pool.ln"), f);
      pool_.for_each_parameter(join_name(prefix, "pool.attn"), f);
      f(join_name(prefix, "decoder.part_embedding"), part_embed_);
    }
    prequant_ln_.for_each_parameter(join_name(prefix, "prequant.ln"), f);
    prequant_.for_each_parameter(join_name(prefix, "prequant.proj"), f);
    dec_skeleton_.for_each_parameter(join_name(prefix, "decoder.skeleton"), f);
    unpool_ln_q_.for_each_parameter(join_name(prefix, "decoder.unpool.ln_q"), f);
    unpool_ln_m_.for_each_parameter(join_name(prefix, "decoder.unpool.ln_m"), f);
    unpool_.for_each_parameter(join_name(prefix, "decoder.unpool.attn"), f);
    unpool_ff_ln_.for_each_parameter(join_name(prefix, "decoder.unpool.ln_ff"), f);
    unpool_ff1_.for_each_parameter(join_name(prefix, "decoder.unpool.ff1"), f);
    unpool_ff2_.for_each_parameter(join_name(prefix, "decoder.unpool.ff2"), f);
    for (std::size_t i = 0; i < dec_blocks_.size(); ++i) {
      dec_bias_[i].for_each_parameter(join_name(prefix, "decoder.blocks." + std::to_string(i) + ".graph_bias"), f);
      dec_blocks_[i].for_each_parameter(join_name(prefix, "decoder.blocks." + std::to_string(i)), f);
    }
    for (std::size_t i = 0; i < up_.size(); ++i) up_[i].for_each_parameter(join_name(prefix, "decoder.up." + std::to_string(i)), f);
    out_ln_.for_each_parameter(join_name(prefix, "decoder.out_ln"), f);
    head_.for_each_parameter(join_name(prefix, "decoder.head"), f);
  }

  /// Non-trained state (the quantizer's codebooks and EMA statistics).
  template <class F>
  void for_each_buffer(const std::string& prefix, F&& f) {
    rvq_.for_each_buffer(nn::join_name(prefix, "rvq"), f);
  }

 private:
  // Slot labels as attention targets: rows that are distributions, zero rows elsewhere.
  struct SlotLabels {
    Tensor<T, dynamic_shape<4>> target;
    index_t rows = 0;  // the rows that are distributions
  };
  // For the pooling, (B, 1, K, J): slot k's labels over the joints, for the slots each rig has
  // among the first min(K, 8).
  static SlotLabels pooling_labels(const SkeletonInputs& src, index_t K, index_t J) {
    const index_t B = src.size(), slots = std::min<index_t>(K, part_slot_count);
    SlotLabels l{Tensor<T, dynamic_shape<4>>({B, 1, K, J}), 0};
    for (index_t b = 0; b < B; ++b)
      for (index_t k = 0; k < slots; ++k) {
        double total = 0;
        for (index_t j = 0; j < J; ++j) total += src.part_labels(b, j, k);
        if (total <= 1e-6) continue;  // the rig lacks this slot
        ++l.rows;
        for (index_t j = 0; j < J; ++j) l.target(b, 0, k, j) = static_cast<T>(src.part_labels(b, j, k) / total);
      }
    return l;
  }
  // For the inverse pooling, (B, 1, J, K): each real joint's label over the first min(K, 8) tokens.
  static SlotLabels unpooling_labels(const SkeletonInputs& dst, index_t J, index_t K) {
    const index_t B = dst.size(), slots = std::min<index_t>(K, part_slot_count);
    SlotLabels l{Tensor<T, dynamic_shape<4>>({B, 1, J, K}), 0};
    for (index_t b = 0; b < B; ++b)
      for (index_t j = 0; j < dst.joint_counts[static_cast<std::size_t>(b)]; ++j) {
        double total = 0;
        for (index_t k = 0; k < slots; ++k) total += dst.part_labels(b, j, k);
        if (total <= 1e-6) continue;
        ++l.rows;
        for (index_t k = 0; k < slots; ++k) l.target(b, 0, j, k) = static_cast<T>(dst.part_labels(b, j, k) / total);
      }
    return l;
  }

  // The mean over label rows of KL(label || p) = cross-entropy - entropy of the label, with p
  // the attention (B T', H, A, C) averaged over heads and target (B, 1, A, C) the labels
  // (`targets` rows that are distributions, zero rows elsewhere). The entropy is a constant
  // (the gradient is the cross-entropy's), taken off so that the logged term reads 0 when
  // the attention matches the labels: a slot's label spread over 4 joints alone is
  // log 4 = 1.39 nats of cross-entropy that no attention can remove.
  static Var<T, 0> label_kl_divergence(Tape<T>& tape, const Var<T, 4>& probs, const Tensor<T, dynamic_shape<4>>& target,
                                       double targets, index_t steps) {
    const auto e = target.extents();
    auto p = reshape(mean(probs, 1), extents_t<4>{e[0], steps, e[2], e[3]});  // (B, T', A, C)
    auto ce = sum(log(p + T(1e-6)) * tape.constant(target));
    double entropy = 0;
    for (index_t i = 0; i < target.size(); ++i) {
      const double t = static_cast<double>(target.data()[i]);
      if (t > 0) entropy -= t * std::log(t);
    }
    const double rows = std::max(targets, 1.0);
    return ce * (T(-1) / static_cast<T>(rows * static_cast<double>(steps))) - static_cast<T>(entropy / rows);
  }

  // The slot labels of skeletons s as an attention bias, one per skeleton shared by its
  // frames and heads: (B, H, K, J) for the pooling (parts over joints), or (B, H, J, K) for
  // the inverse pooling (joints_query: joints over parts); log(label + 0.1) for the first
  // min(K, 8) tokens, 0 beyond. A slot a rig lacks has the same bias on every joint, so it
  // changes nothing there. Used when the configuration asks for it and has part tokens.
  bool uses_slot_prior() const noexcept { return cfg_.slot_attention_prior && cfg_.parts > 1; }
  Var<T, 4> slot_prior(Tape<T>& tape, const SkeletonInputs& s, bool joints_query) const {
    const index_t B = s.size(), J = s.max_joints(), K = cfg_.parts, H = cfg_.heads;
    const index_t slots = std::min<index_t>(K, part_slot_count);
    Tensor<T, dynamic_shape<4>> bias(joints_query ? extents_t<4>{B, H, J, K} : extents_t<4>{B, H, K, J});
    for (index_t b = 0; b < B; ++b)
      for (index_t j = 0; j < s.joint_counts[static_cast<std::size_t>(b)]; ++j)
        for (index_t k = 0; k < slots; ++k) {
          const T v = static_cast<T>(std::log(s.part_labels(b, j, k) + 0.1));
          for (index_t h = 0; h < H; ++h) (joints_query ? bias(b, h, j, k) : bias(b, h, k, j)) = v;
        }
    return tape.constant(std::move(bias));
  }

  void check_inputs(const extents_t<4>& e, const SkeletonInputs& s, const char* what) const {
    if (e[3] != feature_dim || e[0] != s.size() || e[2] != s.max_joints())
      throw shape_error(std::string("samor::model::PartTokenizer::") + what + ": features " + shape_string(e) +
                        " do not match " + std::to_string(s.size()) + " skeletons of up to " +
                        std::to_string(s.max_joints()) + " joints (expected (B, T, J, 13))");
  }
  // (B, T, J, d) -> (B, T / downsample, J, d), two stride-2 convolutions per joint.
  Var<T, 4> downsample(Tape<T>& tape, const Var<T, 4>& h) {
    if (down_.empty()) return h;
    const auto e = h.extents();
    const index_t B = e[0], J = e[2], d = e[3];
    auto t = reshape(permute(h, extents_t<4>{0, 2, 1, 3}), extents_t<3>{B * J, e[1], d});  // (B J, T, d)
    for (std::size_t i = 0; i < down_.size(); ++i) {
      t = down_[i](tape, t);
      if (i + 1 < down_.size()) t = gelu(t);
    }
    const index_t Ts = t.extents()[1];
    return contiguous(permute(reshape(t, extents_t<4>{B, J, Ts, d}), extents_t<4>{0, 2, 1, 3}));
  }
  // (B, T', J, d) -> (B, T' downsample, J, d), transposed convolutions per joint.
  Var<T, 4> upsample(Tape<T>& tape, const Var<T, 4>& h) {
    if (up_.empty()) return h;
    const auto e = h.extents();
    const index_t B = e[0], J = e[2], d = e[3];
    auto t = reshape(permute(h, extents_t<4>{0, 2, 1, 3}), extents_t<3>{B * J, e[1], d});
    for (std::size_t i = 0; i < up_.size(); ++i) {
      t = up_[i](tape, t);
      if (i + 1 < up_.size()) t = gelu(t);
    }
    const index_t Tn = t.extents()[1];
    return contiguous(permute(reshape(t, extents_t<4>{B, J, Tn, d}), extents_t<4>{0, 2, 1, 3}));
  }

  TokenizerConfig cfg_;
  Rng init_rng_, rng_;
  SkeletonEncoding<T> enc_skeleton_, dec_skeleton_;
  nn::Linear<T> input_;
  std::vector<nn::Conv1d<T>> down_;
  std::vector<GraphBlock<T>> enc_blocks_;
  std::vector<GraphBias<T>> enc_bias_;
  Parameter<T, 2> queries_;  // (K, d)
  nn::LayerNorm<T> pool_ln_;
  nn::MultiHeadAttention<T> pool_;
  nn::LayerNorm<T> prequant_ln_;
  nn::Linear<T> prequant_;
  ResidualVQ<T> rvq_;
  Parameter<T, 2> part_embed_;  // (K, d)
  nn::LayerNorm<T> unpool_ln_q_, unpool_ln_m_;
  nn::MultiHeadAttention<T> unpool_;
  nn::LayerNorm<T> unpool_ff_ln_;
  nn::Linear<T> unpool_ff1_, unpool_ff2_;
  std::vector<GraphBlock<T>> dec_blocks_;
  std::vector<GraphBias<T>> dec_bias_;
  std::vector<nn::ConvTranspose1d<T>> up_;
  nn::LayerNorm<T> out_ln_;
  nn::Linear<T> head_;
};

}  // namespace samor::model
// ---- end samor/tokenizer/part_tokenizer.hpp ----
// ---- begin samor/tokenizer/clip_codec.hpp ----
// Whole clips through a trained tokenizer: a clip of any length is cut into windows of the
// model's training length (the last one shifted to end at the clip's last frame; a clip
// shorter than a window repeats its last frame), encoded window by window into codes, and
// decoded on any target skeleton, the windows stitched back into one (T, J, 13) motion.
// This is reconstruction (target = source), cross-topology transfer (target = another rig),
// round trips (A -> B -> A) and part composition (slots from two clips).
//
//   samor::model::ClipCodec codec(tokenizer, stats);
//   auto codes = codec.encode(dog_clip);                    // (W, T', K, Q)
//   auto on_human = codec.decode(codes, human_clip);        // (T, J_human, 13), denormalized

#include <algorithm>
#include <cmath>
#include <set>
#include <vector>


namespace samor::model {

/// A clip's codes, window by window.
struct ClipCodes {
  Tensor<index_t, dynamic_shape<4>> codes;  // (W, T', tokens, Q)
  std::vector<index_t> starts;              // W first frames
  index_t frames = 0;                       // of the clip
};

template <class T>
class ClipCodec {
 public:
  ClipCodec(PartTokenizer<T>& tokenizer, const data::FeatureStats& stats, index_t windows_per_batch = 16)
      : tok_(tokenizer), stats_(stats), chunk_(std::max<index_t>(1, windows_per_batch)) {}

  index_t window() const noexcept { return tok_.config().window; }

  /// First frames of the windows covering T frames.
  std::vector<index_t> window_starts(index_t frames) const {
    const index_t w = window();
    std::vector<index_t> s;
    if (frames <= w) return {0};
    for (index_t t = 0; t + w <= frames; t += w) s.push_back(t);
    if (s.back() + w < frames) s.push_back(frames - w);
    return s;
  }

  /// Codes of a clip (its own skeleton).
  ClipCodes encode(const data::MotionClip& clip) {
    if (clip.frames() < 1) throw error("samor::model::ClipCodec::encode: " + clip.source + " has no frames");
    ClipCodes out;
    out.frames = clip.frames();
    out.starts = window_starts(clip.frames());
    const auto x = normalize(windows_of(clip.features, out.starts), stats_);  // (W, window, J, 13)
    out.codes = encode_windows(x, clip);
    return out;
  }

  /// Normalized windowed features (W, window, J, 13) of `skeleton`'s rig -> codes.
  Tensor<index_t, dynamic_shape<4>> encode_windows(const Tensor<float, dynamic_shape<4>>& x, const data::MotionClip& skeleton) {
    std::vector<Tensor<index_t, dynamic_shape<4>>> parts;
    for_each_chunk(x, skeleton, [&](const Tensor<float, dynamic_shape<4>>& chunk, const SkeletonInputs& src) {
      parts.push_back(tok_.encode_codes(chunk, src));
    });
    return join(parts);
  }

  /// Decodes codes on `target`'s skeleton -> normalized windows (W, window, Jt, 13).
  /// `source`: the clip the codes came from (needed by per-joint tokens).
  Tensor<float, dynamic_shape<4>> decode_windows(const Tensor<index_t, dynamic_shape<4>>& codes, const data::MotionClip& target,
                                                 const data::MotionClip* source = nullptr) {
    if (tok_.config().per_joint_tokens() && !source)
      throw error("samor::model::ClipCodec: per-joint tokens decode only with their source skeleton");
    const index_t W = codes.extents()[0];
    std::vector<Tensor<float, dynamic_shape<4>>> parts;
    for (index_t w0 = 0; w0 < W; w0 += chunk_) {
      const index_t n = std::min(chunk_, W - w0);
      const auto dst = skeleton_inputs(std::vector<const data::MotionClip*>(static_cast<std::size_t>(n), &target));
      SkeletonInputs src;
      if (source) src = skeleton_inputs(std::vector<const data::MotionClip*>(static_cast<std::size_t>(n), source));
      parts.push_back(tok_.decode_codes(slice(codes, 0, w0, w0 + n).eval(), dst, source ? &src : nullptr));
    }
    return join(parts);
  }

  /// Denormalized features (T, Jt, 13) of the codes decoded on `target`.
  Tensor<float, dynamic_shape<3>> decode(const ClipCodes& c, const data::MotionClip& target,
                                         const data::MotionClip* source = nullptr) {
    return stitch(denormalize(decode_windows(c.codes, target, source), stats_), c.starts, c.frames);
  }

  /// The clip encoded and decoded on its own skeleton with continuous tokens (no codebook),
  /// denormalized (T, J, 13): set against decode(encode(clip), clip), the codebook's share of
  /// the reconstruction error.
  Tensor<float, dynamic_shape<3>> reconstruct_unquantized(const data::MotionClip& clip) {
    const auto starts = window_starts(clip.frames());
    std::vector<Tensor<float, dynamic_shape<4>>> parts;
    for_each_chunk(normalize(windows_of(clip.features, starts), stats_), clip,
                   [&](const Tensor<float, dynamic_shape<4>>& chunk, const SkeletonInputs& src) {
                     parts.push_back(tok_.reconstruct_unquantized(chunk, src));
                   });
    return stitch(denormalize(join(parts), stats_), starts, clip.frames());
  }

  /// Mean entropy (nats) over the clip's joints and steps of the decoder's inverse-pooling
  /// attention over the part tokens (mean over heads) when the clip is reconstructed: log K
  /// when every joint reads all tokens evenly, 0 when each reads one. Needs part tokens.
  double unpooling_entropy(const data::MotionClip& clip) {
    if (tok_.config().per_joint_tokens()) throw error("samor::model::ClipCodec::unpooling_entropy: needs part tokens");
    const auto starts = window_starts(clip.frames());
    double total = 0;
    index_t rows = 0;
    for_each_chunk(normalize(windows_of(clip.features, starts), stats_), clip,
                   [&](const Tensor<float, dynamic_shape<4>>& chunk, const SkeletonInputs& src) {
                     const auto att = tok_.unpooling_attention(chunk, src);  // (n T', J, K)
                     const auto e = att.extents();
                     for (index_t r = 0; r < e[0]; ++r)
                       for (index_t j = 0; j < e[1]; ++j, ++rows)
                         for (index_t k = 0; k < e[2]; ++k) {
                           const double p = att(r, j, k);
                           if (p > 0) total -= p * std::log(p);
                         }
                   });
    return total / static_cast<double>(std::max<index_t>(rows, 1));
  }

  /// Source -> via (its skeleton) -> source again, denormalized (T, J, 13): the round trip
  /// through another rig.
  Tensor<float, dynamic_shape<3>> round_trip(const data::MotionClip& source, const data::MotionClip& via) {
    const ClipCodes a = encode(source);
    const auto on_via = decode_windows(a.codes, via, &source);  // normalized (W, window, Jv, 13)
    ClipCodes b = a;
    b.codes = encode_windows(on_via, via);
    return decode(b, source, &via);
  }

  /// Part composition: slots in `from_a` take a's codes, the others b's (over the frames
  /// both have), decoded on `target`. Needs part tokens (parts > 0).
  Tensor<float, dynamic_shape<3>> compose(const data::MotionClip& a, const data::MotionClip& b, const std::set<index_t>& from_a,
                                          const data::MotionClip& target) {
    if (tok_.config().per_joint_tokens()) throw error("samor::model::ClipCodec::compose: needs part tokens");
    // Both over their common length, so the windows line up.
    const index_t frames = std::min(a.frames(), b.frames());
    const auto starts = window_starts(frames);
    ClipCodes ca = encode_prefix(a, frames, starts), cb = encode_prefix(b, frames, starts);
    const auto e = ca.codes.extents();
    for (index_t w = 0; w < e[0]; ++w)
      for (index_t t = 0; t < e[1]; ++t)
        for (index_t k = 0; k < e[2]; ++k)
          if (!from_a.count(k))
            for (index_t q = 0; q < e[3]; ++q) ca.codes(w, t, k, q) = cb.codes(w, t, k, q);
    return decode(ca, target);
  }

  /// Steps per window of codes (window / downsample).
  index_t window_steps() const noexcept { return window() / tok_.config().downsample; }

  /// A clip's codes as one sequence over its whole length: (S, tokens, Q) with S = frames /
  /// downsample (the last frames that do not fill a step are dropped); each step from the
  /// last window that holds it. What the generator trains on.
  Tensor<index_t, dynamic_shape<3>> encode_sequence(const data::MotionClip& clip) {
    const index_t ds = tok_.config().downsample, S = clip.frames() / ds;
    if (S < 1)
      throw error("samor::model::ClipCodec::encode_sequence: " + clip.source + " has " + std::to_string(clip.frames()) +
                  " frames, fewer than one token step of " + std::to_string(ds));
    return encode_steps_of(clip, S);
  }

  /// A clip's codes over all of its frames: (S, tokens, Q) with S = ceil(frames / downsample),
  /// the last step's missing frames repeating the clip's last frame. decode_sequence of them
  /// gives S downsample frames, the clip's and at most downsample - 1 repeats.
  Tensor<index_t, dynamic_shape<3>> encode_steps(const data::MotionClip& clip) {
    if (clip.frames() < 1) throw error("samor::model::ClipCodec::encode_steps: " + clip.source + " has no frames");
    const index_t ds = tok_.config().downsample;
    return encode_steps_of(clip, (clip.frames() + ds - 1) / ds);
  }

  /// Decodes a code sequence (S, tokens, Q) on `target` -> denormalized features (S downsample,
  /// Jt, 13): cut into windows of the model's length (the last one shifted, a short sequence
  /// padded with its last step), decoded, stitched.
  /// `source`: the clip the codes came from (needed by per-joint tokens).
  Tensor<float, dynamic_shape<3>> decode_sequence(const Tensor<index_t, dynamic_shape<3>>& seq, const data::MotionClip& target,
                                                  const data::MotionClip* source = nullptr) {
    if (seq.extents()[0] < 1) throw error("samor::model::ClipCodec::decode_sequence: no steps to decode");
    const index_t ds = tok_.config().downsample, S = seq.extents()[0], tokens = seq.extents()[1], Q = seq.extents()[2];
    const index_t w = window_steps();
    std::vector<index_t> starts;  // in steps
    if (S <= w) {
      starts = {0};
    } else {
      for (index_t t = 0; t + w <= S; t += w) starts.push_back(t);
      if (starts.back() + w < S) starts.push_back(S - w);
    }
    const index_t per = tokens * Q;
    Tensor<index_t, dynamic_shape<4>> windows({static_cast<index_t>(starts.size()), w, tokens, Q});
    for (std::size_t i = 0; i < starts.size(); ++i)
      for (index_t t = 0; t < w; ++t)
        std::copy_n(seq.data() + std::min(starts[i] + t, S - 1) * per, per, windows.data() + (static_cast<index_t>(i) * w + t) * per);
    std::vector<index_t> frame_starts;
    for (index_t s : starts) frame_starts.push_back(s * ds);
    return stitch(denormalize(decode_windows(windows, target, source), stats_), frame_starts, S * ds);
  }

  /// Frames (T, J, 13) of `features` cut into windows at `starts` (frames past the end repeat
  /// the last one) -> (W, window, J, 13).
  Tensor<float, dynamic_shape<4>> windows_of(const Tensor<float, dynamic_shape<3>>& f, const std::vector<index_t>& starts) const {
    const index_t frames = f.extents()[0], J = f.extents()[1], w = window(), W = static_cast<index_t>(starts.size());
    Tensor<float, dynamic_shape<4>> out({W, w, J, feature_dim});
    for (index_t i = 0; i < W; ++i)
      for (index_t t = 0; t < w; ++t) {
        const index_t src = std::min(starts[static_cast<std::size_t>(i)] + t, frames - 1);
        std::copy_n(f.data() + src * J * feature_dim, J * feature_dim, out.data() + (i * w + t) * J * feature_dim);
      }
    return out;
  }

  /// Inverse of windows_of: each frame from the last window that holds it -> (frames, J, 13).
  Tensor<float, dynamic_shape<3>> stitch(const Tensor<float, dynamic_shape<4>>& win, const std::vector<index_t>& starts,
                                         index_t frames) const {
    const index_t w = win.extents()[1], J = win.extents()[2];
    Tensor<float, dynamic_shape<3>> out({frames, J, feature_dim});
    for (std::size_t i = 0; i < starts.size(); ++i)
      for (index_t t = 0; t < w && starts[i] + t < frames; ++t)
        std::copy_n(win.data() + (static_cast<index_t>(i) * w + t) * J * feature_dim, J * feature_dim,
                    out.data() + (starts[i] + t) * J * feature_dim);
    return out;
  }

 private:
  // f(chunk, src) for each run of at most chunk_ windows of x (W, window, J, 13), with src
  // the skeleton of `clip` once per window of the chunk.
  template <class F>
  void for_each_chunk(const Tensor<float, dynamic_shape<4>>& x, const data::MotionClip& clip, F&& f) const {
    const index_t W = x.extents()[0];
    for (index_t w0 = 0; w0 < W; w0 += chunk_) {
      const index_t n = std::min(chunk_, W - w0);
      f(slice(x, 0, w0, w0 + n).eval(), skeleton_inputs(std::vector<const data::MotionClip*>(static_cast<std::size_t>(n), &clip)));
    }
  }
  // Window codes (W, T', tokens, Q) at frame starts -> (S, tokens, Q), each step from the last
  // window that holds it.
  Tensor<index_t, dynamic_shape<3>> stitch_steps(const Tensor<index_t, dynamic_shape<4>>& codes, const std::vector<index_t>& starts,
                                                 index_t S) const {
    const auto e = codes.extents();
    const index_t ds = tok_.config().downsample, per = e[2] * e[3];
    Tensor<index_t, dynamic_shape<3>> out({S, e[2], e[3]});
    for (std::size_t i = 0; i < starts.size(); ++i) {
      const index_t s0 = starts[i] / ds;
      for (index_t t = 0; t < e[1] && s0 + t < S; ++t)
        std::copy_n(codes.data() + (static_cast<index_t>(i) * e[1] + t) * per, per, out.data() + (s0 + t) * per);
    }
    return out;
  }
  // Codes (S, tokens, Q) of the clip's first S downsample frames (frames past its end repeat
  // the last one).
  Tensor<index_t, dynamic_shape<3>> encode_steps_of(const data::MotionClip& clip, index_t S) {
    const index_t ds = tok_.config().downsample, last = clip.frames() - 1, J = clip.joints();
    const auto starts = window_starts(S * ds);  // multiples of ds: S ds and the window are
    Tensor<float, dynamic_shape<3>> frames({S * ds, J, feature_dim});  // (S ds, J, 13)
    for (index_t t = 0; t < S * ds; ++t)
      std::copy_n(clip.features.data() + std::min(t, last) * J * feature_dim, J * feature_dim, frames.data() + t * J * feature_dim);
    const auto codes = encode_windows(normalize(windows_of(frames, starts), stats_), clip);  // (W, T', tokens, Q)
    return stitch_steps(codes, starts, S);
  }
  ClipCodes encode_prefix(const data::MotionClip& c, index_t frames, const std::vector<index_t>& starts) {
    ClipCodes out;
    out.frames = frames;
    out.starts = starts;
    const Tensor<float, dynamic_shape<3>> prefix = slice(c.features, 0, 0, frames).eval();
    out.codes = encode_windows(normalize(windows_of(prefix, starts), stats_), c);
    return out;
  }
  template <class E>
  static Tensor<E, dynamic_shape<4>> join(const std::vector<Tensor<E, dynamic_shape<4>>>& parts) {
    auto e = parts.front().extents();
    index_t W = 0;
    for (const auto& p : parts) W += p.extents()[0];
    e[0] = W;
    Tensor<E, dynamic_shape<4>> out(e);
    index_t at = 0;
    for (const auto& p : parts) {
      std::copy_n(p.data(), p.size(), out.data() + at);
      at += p.size();
    }
    return out;
  }

  PartTokenizer<T>& tok_;
  data::FeatureStats stats_;
  index_t chunk_;
};

}  // namespace samor::model
// ---- end samor/tokenizer/clip_codec.hpp ----
// ---- end samor/tokenizer.hpp ----
// ---- begin samor/generator.hpp ----
// The MaskGIT generator over the tokenizer's codes: configuration, the masking schedule, the
// built-in text encoder and precomputed text tables, the target rig's vector, the token
// transformer, the masked base stage and residual stage, guided decoding and part editing.

// ---- begin samor/generator/generator_config.hpp ----
// The MaskGIT generator's configuration (stage 2 of DESIGN.md): widths and depths of the
// text encoder, the masked (base-layer) transformer and the residual transformer, the
// training noise and the learning schedule, with the named configurations `tiny` (tests)
// and `small` (trains in minutes on 2 cores), and a JSON form stored with the model.
//
// The token layout comes from the tokenizer it generates for: `parts` tokens per step
// (K), `rvq_layers` (Q) codes per token from `codebook_size` codes per layer.
//
//   auto cfg = samor::model::GeneratorConfig::named("small");
//   cfg.adopt(tokenizer.config());   // K, Q and the codebook size of that tokenizer

#include <string>

#include <nlohmann/json.hpp>


namespace samor::model {

struct GeneratorConfig {
  std::string name = "small";
  // The tokens it generates (from the tokenizer).
  index_t parts = 8;            // K tokens per step
  index_t rvq_layers = 4;       // Q codes per token: layer 0 by the masked transformer, 1..Q-1 residual
  index_t codebook_size = 512;  // codes per layer
  // The pose its skeleton pool's anchor reads (anchor_pose.hpp): its tokenizer's (adopt); a
  // configuration stored before the field existed reads "first_frame", as it was trained.
  std::string anchor_pose = "standing";
  // Widths and depths.
  index_t d_model = 128;
  index_t heads = 4;
  index_t ff_mult = 4;
  index_t layers = 4;            // masked transformer blocks
  index_t residual_layers = 2;   // residual transformer blocks
  index_t max_steps = 24;        // longest token sequence trained on (T' steps; crops beyond)
  // Text: the built-in encoder (text_dim = 0) or precomputed sentence vectors of width text_dim.
  index_t text_dim = 0;
  index_t text_layers = 2;
  index_t text_buckets = 8192;   // hashed words and character trigrams
  index_t max_words = 24;
  index_t embed_dim = 64;        // the text-motion retrieval space
  // Training noise.
  double cond_dropout = 0.1;        // each of text and skeleton replaced by a learned null vector
  double random_fraction = 0.1;     // of the masked tokens: a random code
  double mask_fraction = 0.88;      // of the masked tokens: [MASK] (the rest keep their code)
  double part_mask_probability = 0.2;  // a sample masks whole part slots over a time range instead
  double contrastive_weight = 0.1;  // text-motion InfoNCE (trains the retrieval embeddings)
  double residual_weight = 1.0;
  double dropout = 0.1;
  // Optimization.
  index_t batch = 24;
  double lr = 1e-3;
  index_t warmup = 100;
  double grad_clip = 1.0;
  double weight_decay = 0.01;

  bool builtin_text() const noexcept { return text_dim == 0; }
  /// Width of the text vector the transformers read.
  index_t text_width() const noexcept { return builtin_text() ? d_model : text_dim; }
  /// The [MASK] token id of the masked transformer's vocabulary.
  index_t mask_id() const noexcept { return codebook_size; }

  /// Takes K, Q and the codebook size from the tokenizer to generate for.
  void adopt(const TokenizerConfig& t) {
    if (t.per_joint_tokens())
      throw error("samor::model::GeneratorConfig: a per-joint-token tokenizer has no fixed token layout to generate");
    parts = t.parts;
    rvq_layers = t.rvq_layers;
    codebook_size = t.codebook_size;
    anchor_pose = t.anchor_pose;
  }

  /// Throws samor::error naming the first invalid field.
  void validate() const {
    auto fail = [&](const std::string& why) { throw error("samor::model::GeneratorConfig '" + name + "': " + why); };
    if (!is_anchor_pose_name(anchor_pose))
      fail("anchor_pose must be \"standing\" or \"first_frame\", found \"" + anchor_pose + "\"");
    if (parts < 1 || parts > 64) fail("parts must be in [1, 64]");
    if (rvq_layers < 1 || rvq_layers > 16) fail("rvq_layers must be in [1, 16]");
    if (codebook_size < 2) fail("codebook_size must be >= 2");
    if (d_model < 8 || heads < 1 || d_model % heads) fail("d_model must be >= 8 and divisible by heads");
    if (ff_mult < 1 || layers < 1 || residual_layers < 1 || text_layers < 0) fail("layer counts must be >= 1");
    if (max_steps < 1) fail("max_steps must be >= 1");
    if (text_dim < 0) fail("text_dim must be >= 0");
    if (text_buckets < 8 || max_words < 1) fail("text_buckets must be >= 8 and max_words >= 1");
    if (embed_dim < 2) fail("embed_dim must be >= 2");
    auto prob = [&](double p, const char* what) {
      if (!(p >= 0 && p <= 1)) fail(std::string(what) + " must be in [0, 1]");
    };
    prob(cond_dropout, "cond_dropout");
    prob(random_fraction, "random_fraction");
    prob(mask_fraction, "mask_fraction");
    prob(part_mask_probability, "part_mask_probability");
    prob(dropout, "dropout");
    if (random_fraction + mask_fraction > 1) fail("random_fraction + mask_fraction must be <= 1");
    if (batch < 2) fail("batch must be >= 2 (the contrastive loss compares samples)");
    if (!(lr > 0)) fail("lr must be > 0");
  }

  /// "tiny" or "small"; throws samor::error for another name.
  static GeneratorConfig named(const std::string& n) {
    GeneratorConfig c;
    c.name = n;
    if (n == "tiny") {
      c.d_model = 32;
      c.heads = 2;
      c.ff_mult = 2;
      c.layers = 2;
      c.residual_layers = 1;
      c.text_layers = 1;
      c.text_buckets = 512;
      c.max_steps = 8;
      c.embed_dim = 16;
      c.batch = 8;
      c.lr = 2e-3;
      c.warmup = 20;
      c.dropout = 0;
    } else if (n != "small") {
      throw error("samor::model::GeneratorConfig: unknown configuration '" + n + "' (expected tiny or small)");
    }
    return c;
  }
};

#define SAMOR_GENERATOR_CONFIG_FIELDS(X)                                                                      \
  X(name) X(parts) X(rvq_layers) X(codebook_size) X(anchor_pose) X(d_model) X(heads) X(ff_mult) X(layers) X(residual_layers) \
  X(max_steps) X(text_dim) X(text_layers) X(text_buckets) X(max_words) X(embed_dim) X(cond_dropout)          \
  X(random_fraction) X(mask_fraction) X(part_mask_probability) X(contrastive_weight) X(residual_weight)       \
  X(dropout) X(batch) X(lr) X(warmup) X(grad_clip) X(weight_decay)

/// The configuration as a JSON object string.
inline std::string to_json(const GeneratorConfig& c) {
  nlohmann::ordered_json j;
  j["format"] = "samor.generator_config";
  j["version"] = 1;
#define SAMOR_CONFIG_FIELD(f) j[#f] = c.f;
  SAMOR_GENERATOR_CONFIG_FIELDS(SAMOR_CONFIG_FIELD)
#undef SAMOR_CONFIG_FIELD
  return j.dump();
}

/// Parses to_json's string (missing fields keep their defaults). Throws samor::parse_error.
inline GeneratorConfig generator_config_from_json(const std::string& text) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw parse_error(std::string("samor::model::generator_config_from_json: not JSON: ") + e.what());
  }
  if (!detail::has_format(j, "samor.generator_config"))
    throw parse_error("samor::model::generator_config_from_json: not a samor.generator_config object");
  GeneratorConfig c;
  c.anchor_pose = "first_frame";  // absent: trained before the standing anchor existed
#define SAMOR_CONFIG_FIELD(f) detail::read_config_field(j, #f, c.f, "samor::model::generator_config_from_json");
  SAMOR_GENERATOR_CONFIG_FIELDS(SAMOR_CONFIG_FIELD)
#undef SAMOR_CONFIG_FIELD
  c.validate();
  return c;
}

}  // namespace samor::model
// ---- end samor/generator/generator_config.hpp ----
// ---- begin samor/generator/mask_schedule.hpp ----
// The MaskGIT cosine schedule: the fraction of tokens masked is gamma(r) = cos(pi r / 2)
// for r in [0, 1]. Training draws r ~ U(0, 1) per sample; decoding in N iterations keeps
// floor(n gamma((i + 1) / N)) of n tokens masked after iteration i (all n before the first,
// none after the last).

#include <algorithm>
#include <cmath>
#include <numbers>


namespace samor::model {

/// gamma(r) = cos(pi r / 2): 1 at r = 0, 0 at r = 1, r clamped to [0, 1].
inline double cosine_mask_ratio(double r) noexcept {
  return std::cos(std::numbers::pi / 2 * std::clamp(r, 0.0, 1.0));
}

/// Tokens to mask in training for n tokens and a draw u in [0, 1): ceil(gamma(u) n), at least 1
/// (so every sample has a target).
inline index_t training_mask_count(index_t n, double u) {
  if (n < 1) throw error("samor::model::training_mask_count: needs at least one token");
  const auto m = static_cast<index_t>(std::ceil(cosine_mask_ratio(u) * static_cast<double>(n) - 1e-9));
  return std::clamp<index_t>(m, 1, n);
}

/// Tokens still masked after decoding iteration i (0-based) of `iterations` for n tokens to
/// generate: floor(n gamma((i + 1) / iterations)); 0 after the last iteration.
inline index_t masked_after_iteration(index_t n, index_t i, index_t iterations) {
  if (iterations < 1 || i < 0 || i >= iterations)
    throw error("samor::model::masked_after_iteration: iteration " + std::to_string(i) + " of " +
                std::to_string(iterations));
  if (n < 1 || i + 1 == iterations) return 0;
  const double r = static_cast<double>(i + 1) / static_cast<double>(iterations);
  return std::min<index_t>(n - 1, static_cast<index_t>(std::floor(cosine_mask_ratio(r) * static_cast<double>(n))));
}

}  // namespace samor::model
// ---- end samor/generator/mask_schedule.hpp ----
// ---- begin samor/generator/text_table.hpp ----
// Precomputed sentence embeddings (e.g. CLIP or a sentence-transformer run offline) in place
// of the built-in text encoder: a safetensors file with one F32 tensor "embeddings" (N, E) and
// the metadata key "captions", a JSON array of the N captions in row order. A generator
// configured with text_dim = E reads these vectors; a caption that is not in the table is an
// error naming it (the generator cannot embed new text by itself then).
//
//   # Python: write the table
//   safetensors.torch.save_file({"embeddings": E}, "text.safetensors",
//                               metadata={"captions": json.dumps(captions)})
//   auto table = samor::model::TextEmbeddingTable::load("text.safetensors");
//   auto v = table.lookup({"a dog trots"});   // (1, E)

#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>


namespace samor::model {

class TextEmbeddingTable {
 public:
  TextEmbeddingTable() = default;
  /// rows: (N, E); captions: N texts (unique).
  TextEmbeddingTable(Tensor<float, dynamic_shape<2>> rows, const std::vector<std::string>& captions) : rows_(std::move(rows)) {
    if (static_cast<index_t>(captions.size()) != rows_.extents()[0])
      throw error("samor::model::TextEmbeddingTable: " + std::to_string(captions.size()) + " captions for " +
                  std::to_string(rows_.extents()[0]) + " embedding rows");
    for (std::size_t i = 0; i < captions.size(); ++i)
      if (!index_.emplace(captions[i], static_cast<index_t>(i)).second)
        throw error("samor::model::TextEmbeddingTable: caption '" + captions[i] + "' appears twice");
  }

  /// Reads a table; throws samor::io_error naming the file and what is wrong.
  static TextEmbeddingTable load(const std::filesystem::path& path) {
    const auto f = io::SafetensorsFile::open(path);
    if (!f.has("embeddings")) throw io_error(path.string() + ": no tensor 'embeddings' (N, E) of sentence vectors");
    auto rows = f.read<float, 2>("embeddings");
    const auto it = f.metadata().find("captions");
    if (it == f.metadata().end()) throw io_error(path.string() + ": no metadata 'captions' (a JSON array of N strings)");
    std::vector<std::string> captions;
    try {
      captions = nlohmann::json::parse(it->second).get<std::vector<std::string>>();
    } catch (const nlohmann::json::exception& e) {
      throw io_error(path.string() + ": metadata 'captions' is not a JSON array of strings: " + e.what());
    }
    try {
      return TextEmbeddingTable(Tensor<float, dynamic_shape<2>>(rows), captions);
    } catch (const error& e) {
      throw io_error(path.string() + ": " + e.what());
    }
  }

  index_t width() const noexcept { return rows_.extents()[1]; }
  index_t size() const noexcept { return rows_.extents()[0]; }
  bool contains(const std::string& caption) const { return index_.count(caption) > 0; }

  /// The vectors of B captions -> (B, E); throws samor::error for a caption not in the table.
  Tensor<float, dynamic_shape<2>> lookup(const std::vector<std::string>& captions) const {
    const index_t E = width();
    Tensor<float, dynamic_shape<2>> out({static_cast<index_t>(captions.size()), E});
    for (std::size_t b = 0; b < captions.size(); ++b) {
      const auto it = index_.find(captions[b]);
      if (it == index_.end())
        throw error("samor::model::TextEmbeddingTable: no precomputed embedding for the caption '" + captions[b] + "'");
      std::copy_n(rows_.data() + it->second * E, E, out.data() + static_cast<index_t>(b) * E);
    }
    return out;
  }

 private:
  Tensor<float, dynamic_shape<2>> rows_;  // (N, E)
  std::map<std::string, index_t> index_;
};

}  // namespace samor::model
// ---- end samor/generator/text_table.hpp ----
// ---- begin samor/generator/skeleton_pool.hpp ----
// The generator's view of a target rig: one pooled vector per skeleton, so that generated
// tokens fit the rig (a bird's front slots are wings, a snake has no legs). The mean over the
// real joints of a SkeletonEncoding (rest-pose anchor + joint names), plus a linear map of the
// rig's part-slot mass (the fraction of its joints in each of the 8 slots), layer-normalized.

#include <string>
#include <vector>


namespace samor::model {

template <class T>
struct SkeletonPool {
  SkeletonEncoding<T> joints;
  nn::Linear<T> slots;  // (8 -> d)
  nn::LayerNorm<T> ln;

  SkeletonPool(Rng& rng, index_t d, index_t name_buckets, AnchorPose anchor_pose = AnchorPose::standing)
      : joints(rng, d, 6, name_buckets, true, anchor_pose), slots(rng, part_slot_count, d), ln(d) {}

  /// B skeletons -> (B, d).
  Var<T, 2> operator()(Tape<T>& tape, const SkeletonInputs& s) {
    const index_t B = s.size(), J = s.max_joints();
    const std::vector<bool> none(static_cast<std::size_t>(B));
    auto per_joint = joints(tape, s, none);  // (B, J, d)
    Tensor<T, dynamic_shape<3>> w({B, J, 1});
    Tensor<T, dynamic_shape<2>> mass({B, part_slot_count});
    for (index_t b = 0; b < B; ++b) {
      const index_t n = s.joint_counts[static_cast<std::size_t>(b)];
      for (index_t j = 0; j < n; ++j) {
        w(b, j, 0) = T(1) / static_cast<T>(n);
        for (index_t k = 0; k < part_slot_count; ++k) mass(b, k) += static_cast<T>(s.part_labels(b, j, k)) / static_cast<T>(n);
      }
    }
    auto pooled = sum(per_joint * tape.constant(w), 1);  // (B, d)
    return ln(tape, pooled + slots(tape, tape.constant(mass)));
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    joints.for_each_parameter(nn::join_name(prefix, "joints"), f);
    slots.for_each_parameter(nn::join_name(prefix, "slots"), f);
    ln.for_each_parameter(nn::join_name(prefix, "ln"), f);
  }
};

}  // namespace samor::model
// ---- end samor/generator/skeleton_pool.hpp ----
// ---- begin samor/generator/token_transformer.hpp ----
// The transformer both generator stages share: a token sequence of S steps x K parts laid
// out time-major (position t K + k), each position's input embedding plus its time
// (sinusoid) and part (learned) embedding, after two condition tokens: the text vector and
// the target skeleton's pooled vector, each replaceable by a learned null vector (condition
// dropout in training; the unconditional pass of classifier-free guidance). Pre-LN
// transformer blocks with a key padding mask, then a layer norm and a head over the codes.
//
//   x (B, S K, d), text (B, E), skeleton (B, d) -> logits (B S K, codes)

#include <cstdint>
#include <string>
#include <vector>


namespace samor::model {

/// Which conditions each batch item sees (true = replaced by the null vector).
struct ConditionDrop {
  std::vector<bool> text, skeleton;  // B each (empty: none dropped)
};

template <class T>
struct TokenTransformer {
  index_t d = 0, parts = 0;
  Parameter<T, 2> part_embed;               // (K, d)
  Parameter<T, 2> null_text, null_skeleton;  // (1, d)
  nn::Linear<T> text_in, skeleton_in;       // (E -> d), (d -> d)
  std::vector<nn::TransformerBlock<T>> blocks;
  nn::LayerNorm<T> out_ln;
  nn::Linear<T> head;  // (d -> codes)

  TokenTransformer(Rng& rng, index_t d_model, index_t heads, index_t ff_mult, index_t layers, index_t K, index_t text_width,
                   index_t codes, double dropout)
      : d(d_model), parts(K), part_embed({K, d_model}), null_text({1, d_model}), null_skeleton({1, d_model}),
        text_in(rng, text_width, d_model), skeleton_in(rng, d_model, d_model), out_ln(d_model), head(rng, d_model, codes) {
    fill_normal(part_embed.value, rng, 0.0, 0.5);
    fill_normal(null_text.value, rng, 0.0, 0.5);
    fill_normal(null_skeleton.value, rng, 0.0, 0.5);
    for (index_t i = 0; i < layers; ++i) blocks.emplace_back(rng, nn::BlockOptions{d_model, heads, ff_mult, dropout});
  }

  /// x: (B, S K, d) input embeddings; text (B, E); skeleton (B, d); pad (B, S K) nonzero =
  /// padded position (or null) -> logits (B S K, codes).
  Var<T, 2> operator()(Tape<T>& tape, const Var<T, 3>& x, index_t steps, const Var<T, 2>& text, const Var<T, 2>& skeleton,
                       const ConditionDrop& drop, const Tensor<std::uint8_t, dynamic_shape<2>>* pad, bool training) {
    const index_t B = x.extents()[0], N = steps * parts;
    if (x.extents()[1] != N || x.extents()[2] != d)
      throw shape_error("samor::model::TokenTransformer: inputs " + shape_string(x.extents()) + " for " +
                        std::to_string(steps) + " steps of " + std::to_string(parts) + " parts, width " + std::to_string(d));
    auto cond_text = mix(tape, text_in(tape, text), null_text, drop.text, B);                   // (B, d)
    auto cond_skel = mix(tape, skeleton_in(tape, skeleton), null_skeleton, drop.skeleton, B);  // (B, d)
    // Position: time sinusoid (S, 1, d) + part embedding (1, K, d) -> (1, S K, d).
    auto time = tape.constant(cast<T>(reshape(time_embedding(steps, d), extents_t<3>{steps, 1, d})));
    auto pos = reshape(time + reshape(tape.parameter(part_embed), extents_t<3>{1, parts, d}), extents_t<3>{1, N, d});
    auto h = concat(std::vector<Var<T, 3>>{unsqueeze(cond_text, 1), unsqueeze(cond_skel, 1), x + pos}, 1);  // (B, 2 + N, d)
    Tensor<std::uint8_t, dynamic_shape<2>> mask({B, N + 2});
    if (pad)
      for (index_t b = 0; b < B; ++b) std::copy_n(pad->data() + b * N, N, mask.data() + b * (N + 2) + 2);
    for (auto& blk : blocks) h = blk(tape, h, {}, pad ? &mask : nullptr, training);
    auto out = head(tape, out_ln(tape, slice(h, 1, 2, N + 2)));  // (B, N, codes)
    return reshape(contiguous(out), extents_t<2>{B * N, out.extents()[2]});
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    f(join_name(prefix, "part_embedding"), part_embed);
    f(join_name(prefix, "null_text"), null_text);
    f(join_name(prefix, "null_skeleton"), null_skeleton);
    text_in.for_each_parameter(join_name(prefix, "text_in"), f);
    skeleton_in.for_each_parameter(join_name(prefix, "skeleton_in"), f);
    for (std::size_t i = 0; i < blocks.size(); ++i) blocks[i].for_each_parameter(join_name(prefix, "blocks." + std::to_string(i)), f);
    out_ln.for_each_parameter(join_name(prefix, "out_ln"), f);
    head.for_each_parameter(join_name(prefix, "head"), f);
  }

 private:
  // value (B, d) where drop[b] is false, the null vector where it is true.
  static Var<T, 2> mix(Tape<T>& tape, const Var<T, 2>& value, Parameter<T, 2>& null, const std::vector<bool>& drop, index_t B) {
    bool any = false;
    for (bool x : drop) any = any || x;
    if (!any) return value;
    Tensor<T, dynamic_shape<2>> keep({B, 1}), off({B, 1});
    for (index_t b = 0; b < B; ++b) {
      const bool dropped = static_cast<std::size_t>(b) < drop.size() && drop[static_cast<std::size_t>(b)];
      keep(b, 0) = dropped ? T(0) : T(1);
      off(b, 0) = dropped ? T(1) : T(0);
    }
    return value * tape.constant(keep) + tape.parameter(null) * tape.constant(off);
  }
};

}  // namespace samor::model
// ---- end samor/generator/token_transformer.hpp ----
// ---- begin samor/generator/mask_generator.hpp ----
// The MaskGIT generator (stage 2 of DESIGN.md) over a tokenizer's codes: S steps x K part
// tokens x Q residual layers per clip.
//
//   text:      the built-in TextEncoder (trained with the generator) or precomputed vectors
//   skeleton:  SkeletonPool of the target rig
//   base:      TokenTransformer over layer-0 codes with [MASK] tokens -> logits of layer 0
//   residual:  TokenTransformer over the sum of the embeddings of layers 0 .. q-1 plus a layer
//              embedding -> logits of layer q (as MoMask)
//   retrieval: a motion embedding of layer-0 codes and a text embedding in one space,
//              trained with InfoNCE (the evaluation's R-precision reads it)
//
// Training (losses): per sample a mask ratio cos(pi u / 2), u ~ U(0, 1), of the real tokens
// (or, with part_mask_probability, whole part slots over a time range, as editing asks);
// of the masked tokens 10% get a random code, 88% [MASK], the rest keep theirs;
// cross-entropy on the masked positions; the residual stage learns a random layer
// q in 1..Q-1 from the true lower layers; text and skeleton conditions are each replaced by
// a learned null vector with probability 0.1 (classifier-free guidance).

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>


namespace samor::model {

/// A batch of code sequences for the generator.
struct GeneratorBatch {
  Tensor<index_t, dynamic_shape<4>> codes;  // (B, S, K, Q), padded steps hold code 0
  std::vector<index_t> lengths;             // B real step counts (>= 1)
  std::vector<std::string> captions;        // B
  Tensor<float, dynamic_shape<2>> text;     // (B, E) precomputed sentence vectors; empty for the built-in encoder
  SkeletonInputs skeletons;                 // B rigs
  index_t size() const noexcept { return codes.extents()[0]; }
  index_t steps() const noexcept { return codes.extents()[1]; }
};

/// What one pass computed.
template <class T>
struct GeneratorLosses {
  Var<T, 0> total;
  double base = 0, residual = 0, contrastive = 0;
  double base_accuracy = 0, residual_accuracy = 0;  // argmax = target on the predicted positions
  index_t masked = 0;                               // base-stage targets
};

template <class T>
class MaskGenerator {
 public:
  explicit MaskGenerator(const GeneratorConfig& config, std::uint64_t seed = 1)
      : cfg_((config.validate(), config)), init_rng_(seed), rng_(seed ^ 0x6e6e6e6e6eULL),
        skeleton_(init_rng_, cfg_.d_model, 2048, anchor_pose_named(cfg_.anchor_pose)),
        base_embed_({cfg_.codebook_size + 1, cfg_.d_model}),
        residual_embed_({std::max<index_t>(1, cfg_.rvq_layers) * cfg_.codebook_size, cfg_.d_model}),
        layer_embed_({cfg_.rvq_layers, cfg_.d_model}),
        base_(init_rng_, cfg_.d_model, cfg_.heads, cfg_.ff_mult, cfg_.layers, cfg_.parts, cfg_.text_width(),
              cfg_.codebook_size, cfg_.dropout),
        residual_(init_rng_, cfg_.d_model, cfg_.heads, cfg_.ff_mult, cfg_.residual_layers, cfg_.parts, cfg_.text_width(),
                  cfg_.codebook_size, cfg_.dropout),
        motion_embed_({cfg_.codebook_size, cfg_.embed_dim}),
        motion_proj_(init_rng_, cfg_.parts * cfg_.embed_dim, cfg_.embed_dim),
        text_proj_(init_rng_, cfg_.text_width(), cfg_.embed_dim) {
    if (cfg_.builtin_text())
      text_.push_back(TextEncoder<T>(init_rng_, cfg_.text_buckets, cfg_.d_model, cfg_.heads, cfg_.text_layers, cfg_.ff_mult,
                                     cfg_.max_words));
    for (auto* p : {&base_embed_, &residual_embed_, &layer_embed_, &motion_embed_}) {
      fill_normal(p->value, init_rng_, 0.0, 0.5);
      p->zero_grad();
    }
  }

  const GeneratorConfig& config() const noexcept { return cfg_; }
  /// The generator behind training noise and condition dropout.
  Rng& rng() noexcept { return rng_; }
  const Rng& rng() const noexcept { return rng_; }
  /// The states of every dropout layer's generator, in a fixed order (checkpoints save them).
  std::vector<Rng::state_type> dropout_states() const {
    std::vector<Rng::state_type> out;
    for_each_dropout(*this, [&](const auto& d) { out.push_back(d.rng.state()); });
    return out;
  }
  void set_dropout_states(const std::vector<Rng::state_type>& states) {
    std::size_t i = 0;
    for_each_dropout(*this, [&](auto& d) {
      if (i < states.size()) d.rng.set_state(states[i]);
      ++i;
    });
  }

  /// Text vectors (B, E): the built-in encoder of the captions, or the precomputed rows.
  Var<T, 2> text_vectors(Tape<T>& tape, const std::vector<std::string>& captions, const Tensor<float, dynamic_shape<2>>& precomputed) {
    if (cfg_.builtin_text()) return text_.front()(tape, captions);
    if (precomputed.extents()[0] != static_cast<index_t>(captions.size()) || precomputed.extents()[1] != cfg_.text_dim)
      throw shape_error("samor::model::MaskGenerator: precomputed text vectors " + shape_string(precomputed.extents()) +
                        " for " + std::to_string(captions.size()) + " captions; the model reads width " +
                        std::to_string(cfg_.text_dim));
    return tape.constant(cast<T>(precomputed));
  }

  /// Pooled target-rig vectors (B, d).
  Var<T, 2> skeleton_vectors(Tape<T>& tape, const SkeletonInputs& s) { return skeleton_(tape, s); }

  /// Base stage: tokens (B, S K) of layer-0 codes or mask_id() -> logits (B S K, codes).
  Var<T, 2> base_logits(Tape<T>& tape, const Tensor<index_t, dynamic_shape<2>>& tokens, index_t steps, const Var<T, 2>& text,
                        const Var<T, 2>& skeleton, const ConditionDrop& drop,
                        const Tensor<std::uint8_t, dynamic_shape<2>>* pad, bool training) {
    const index_t B = tokens.extents()[0], N = tokens.extents()[1];
    const Tensor<index_t, dynamic_shape<1>> flat = reshape(tokens, extents_t<1>{B * N});
    for (index_t i = 0; i < flat.size(); ++i)
      if (flat(i) < 0 || flat(i) > cfg_.mask_id())
        throw shape_error("samor::model::MaskGenerator: token " + std::to_string(flat(i)) + " outside 0.." +
                          std::to_string(cfg_.mask_id()));
    auto x = reshape(index_select(tape.parameter(base_embed_), 0, flat), extents_t<3>{B, N, cfg_.d_model});
    return base_(tape, x, steps, text, skeleton, drop, pad, training);
  }

  /// Residual stage: codes (B, S K, Q) whose layers below layer[b] are known -> logits
  /// (B S K, codes) of layer[b] (1 <= layer[b] < Q).
  Var<T, 2> residual_logits(Tape<T>& tape, const Tensor<index_t, dynamic_shape<3>>& codes, const std::vector<index_t>& layer,
                            index_t steps, const Var<T, 2>& text, const Var<T, 2>& skeleton, const ConditionDrop& drop,
                            const Tensor<std::uint8_t, dynamic_shape<2>>* pad, bool training) {
    const index_t B = codes.extents()[0], N = codes.extents()[1], Q = cfg_.rvq_layers, C = cfg_.codebook_size;
    if (Q < 2) throw error("samor::model::MaskGenerator: a single RVQ layer has no residual stage");
    std::vector<index_t> rows, off{0};
    Tensor<T, dynamic_shape<3>> count({B, 1, 1});
    Tensor<index_t, dynamic_shape<1>> lidx({B});
    for (index_t b = 0; b < B; ++b) {
      const index_t q = layer[static_cast<std::size_t>(b)];
      if (q < 1 || q >= Q) throw error("samor::model::MaskGenerator: residual layer " + std::to_string(q) + " outside 1.." + std::to_string(Q - 1));
      count(b, 0, 0) = static_cast<T>(q);
      lidx(b) = q;
      for (index_t n = 0; n < N; ++n) {
        for (index_t l = 0; l < q; ++l) rows.push_back(l * C + codes(b, n, l));
        off.push_back(static_cast<index_t>(rows.size()));
      }
    }
    // Sum of the lower layers' embeddings: the bag mean times the bag size.
    auto lower = reshape(embedding_bag_mean(tape.parameter(residual_embed_), rows, off), extents_t<3>{B, N, cfg_.d_model});
    auto which = unsqueeze(index_select(tape.parameter(layer_embed_), 0, lidx), 1);  // (B, 1, d)
    auto x = lower * tape.constant(count) + which;
    return residual_(tape, x, steps, text, skeleton, drop, pad, training);
  }

  /// Retrieval embedding of layer-0 codes (B, S K) with B real lengths: per part the mean
  /// code embedding over time, projected, L2-normalized -> (B, embed_dim).
  Var<T, 2> motion_embedding(Tape<T>& tape, const Tensor<index_t, dynamic_shape<2>>& base_codes, const std::vector<index_t>& lengths,
                             index_t steps) {
    const index_t B = base_codes.extents()[0], K = cfg_.parts, E = cfg_.embed_dim;
    const Tensor<index_t, dynamic_shape<1>> flat = reshape(base_codes, extents_t<1>{B * steps * K});
    auto e = reshape(index_select(tape.parameter(motion_embed_), 0, flat), extents_t<4>{B, steps, K, E});
    Tensor<T, dynamic_shape<4>> w({B, steps, 1, 1});
    for (index_t b = 0; b < B; ++b)
      for (index_t s = 0; s < lengths[static_cast<std::size_t>(b)]; ++s) w(b, s, 0, 0) = T(1) / static_cast<T>(lengths[static_cast<std::size_t>(b)]);
    auto per_part = sum(e * tape.constant(w), 1);  // (B, K, E)
    return l2_normalize(motion_proj_(tape, reshape(per_part, extents_t<2>{B, K * E})));
  }

  /// Retrieval embedding of text vectors (B, text width) -> (B, embed_dim), L2-normalized.
  Var<T, 2> text_embedding(Tape<T>& tape, const Var<T, 2>& text) { return l2_normalize(text_proj_(tape, text)); }

  /// One training (or validation) pass.
  ///
  /// Data-parallel training: with `job` of several processes (training only), every process
  /// passes the step's whole batch and computes its share of it (samples split in rank
  /// order). The noise is drawn for the whole batch on every process (the generators stay in
  /// step), each cross-entropy is this share's part of the whole batch's mean, and the
  /// contrastive term is the whole batch's, computed on every process with the other
  /// processes' embeddings as constants (so its gradient, summed over the job, is the whole
  /// term's). The returned terms are this process's shares, except `contrastive`, which is
  /// the whole batch's on every process.
  GeneratorLosses<T> losses(Tape<T>& tape, const GeneratorBatch& batch, bool training, Collective& job = single_process()) {
    Collective& share = training ? job : single_process();
    const index_t B = batch.size(), S = batch.steps(), K = cfg_.parts, Q = cfg_.rvq_layers, N = S * K;
    check_batch(batch);
    // The noise of the whole batch: condition dropout, masks, residual layers.
    ConditionDrop all_drop;
    all_drop.text.resize(static_cast<std::size_t>(B));
    all_drop.skeleton.resize(static_cast<std::size_t>(B));
    if (training)
      for (index_t b = 0; b < B; ++b) {
        all_drop.text[static_cast<std::size_t>(b)] = rng_.uniform() < cfg_.cond_dropout;
        all_drop.skeleton[static_cast<std::size_t>(b)] = rng_.uniform() < cfg_.cond_dropout;
      }
    Tensor<std::uint8_t, dynamic_shape<2>> all_pad({B, N});
    Tensor<index_t, dynamic_shape<2>> all_base({B, N});
    for (index_t b = 0; b < B; ++b)
      for (index_t n = 0; n < N; ++n) {
        all_pad(b, n) = n / K >= batch.lengths[static_cast<std::size_t>(b)] ? 1 : 0;
        all_base(b, n) = batch.codes(b, n / K, n % K, 0);
      }
    // Base stage: noise the layer-0 tokens.
    Tensor<index_t, dynamic_shape<2>> all_tokens = all_base;
    Tensor<index_t, dynamic_shape<1>> all_targets({B * N});
    all_targets.fill(-100);
    std::vector<index_t> masked_of(static_cast<std::size_t>(B));  // base-stage targets per sample
    for (index_t b = 0; b < B; ++b) {
      const index_t len = batch.lengths[static_cast<std::size_t>(b)], real = len * K;
      std::vector<index_t> chosen;
      const bool whole_parts = rng_.uniform() < cfg_.part_mask_probability;
      if (whole_parts) {
        // Whole part slots over a time range: what editing asks the model to fill in.
        std::vector<bool> slot(static_cast<std::size_t>(K));
        bool any = false;
        for (auto&& s : slot) any = (s = rng_.uniform() < 0.5) || any;
        if (!any) slot[static_cast<std::size_t>(rng_.below(static_cast<std::uint64_t>(K)))] = true;
        index_t t0 = 0, t1 = len;
        if (rng_.uniform() < 0.5) {
          t0 = static_cast<index_t>(rng_.below(static_cast<std::uint64_t>(len)));
          t1 = t0 + 1 + static_cast<index_t>(rng_.below(static_cast<std::uint64_t>(len - t0)));
        }
        for (index_t t = t0; t < t1; ++t)
          for (index_t k = 0; k < K; ++k)
            if (slot[static_cast<std::size_t>(k)]) chosen.push_back(t * K + k);
      } else {
        const index_t m = training ? training_mask_count(real, rng_.uniform()) : training_mask_count(real, 0.5);
        std::vector<index_t> perm(static_cast<std::size_t>(real));
        for (index_t i = 0; i < real; ++i) perm[static_cast<std::size_t>(i)] = i;
        for (index_t i = 0; i < m; ++i) {  // partial Fisher-Yates: the first m of a random order
          const auto j = static_cast<std::size_t>(i + static_cast<index_t>(rng_.below(static_cast<std::uint64_t>(real - i))));
          std::swap(perm[static_cast<std::size_t>(i)], perm[j]);
        }
        chosen.assign(perm.begin(), perm.begin() + m);
      }
      for (index_t n : chosen) {
        all_targets(b * N + n) = all_base(b, n);
        ++masked_of[static_cast<std::size_t>(b)];
        const double r = whole_parts ? 0.5 : rng_.uniform();
        if (!whole_parts && r < cfg_.random_fraction)
          all_tokens(b, n) = static_cast<index_t>(rng_.below(static_cast<std::uint64_t>(cfg_.codebook_size)));
        else if (whole_parts || r < cfg_.random_fraction + cfg_.mask_fraction)
          all_tokens(b, n) = cfg_.mask_id();
      }
    }
    const bool residual_stage = Q > 1 && cfg_.residual_weight > 0;
    std::vector<index_t> all_layer(static_cast<std::size_t>(B));
    if (residual_stage)
      for (auto& q : all_layer) q = 1 + static_cast<index_t>(rng_.below(static_cast<std::uint64_t>(Q - 1)));

    // This process's samples [b0, b1) (all of them alone), with the whole batch's denominators.
    const auto [p0, p1] = share.part_of(static_cast<std::size_t>(B));
    const index_t b0 = static_cast<index_t>(p0), b1 = static_cast<index_t>(p1), Bp = b1 - b0;
    index_t masked = 0, masked_here = 0, real_tokens = 0, real_here = 0;
    for (index_t b = 0; b < B; ++b) {
      const index_t m = masked_of[static_cast<std::size_t>(b)], r = batch.lengths[static_cast<std::size_t>(b)] * K;
      masked += m;
      real_tokens += r;
      if (b >= b0 && b < b1) {
        masked_here += m;
        real_here += r;
      }
    }
    const bool whole = Bp == B;
    const std::vector<std::string> captions(batch.captions.begin() + b0, batch.captions.begin() + b1);
    const Tensor<float, dynamic_shape<2>> text_rows =
        whole || batch.text.size() == 0 ? batch.text : slice(batch.text, 0, b0, b1).eval();
    auto text = text_vectors(tape, captions, text_rows);
    auto skel = skeleton_vectors(tape, whole ? batch.skeletons : data::slice_skeletons(batch.skeletons, b0, b1));
    ConditionDrop drop;
    drop.text.assign(all_drop.text.begin() + b0, all_drop.text.begin() + b1);
    drop.skeleton.assign(all_drop.skeleton.begin() + b0, all_drop.skeleton.begin() + b1);
    const Tensor<std::uint8_t, dynamic_shape<2>> pad = whole ? all_pad : slice(all_pad, 0, b0, b1).eval();
    const Tensor<index_t, dynamic_shape<2>> base_codes = whole ? all_base : slice(all_base, 0, b0, b1).eval();
    const Tensor<index_t, dynamic_shape<2>> tokens = whole ? all_tokens : slice(all_tokens, 0, b0, b1).eval();
    const Tensor<index_t, dynamic_shape<1>> targets = whole ? all_targets : slice(all_targets, 0, b0 * N, b1 * N).eval();
    DropoutShare dropout_share(*this, b0, B - b1);  // the other processes' rows of every dropout mask

    GeneratorLosses<T> out;
    auto logits = base_logits(tape, tokens, S, text, skel, drop, &pad, training);
    const T base_part = static_cast<T>(static_cast<double>(masked_here) / static_cast<double>(std::max<index_t>(masked, 1)));
    auto base_loss = cross_entropy(logits, targets) * base_part;
    out.base = base_loss.item();
    out.masked = masked;
    out.base_accuracy = accuracy(logits.value(), targets) * static_cast<double>(base_part);
    Var<T, 0> total = base_loss;
    if (residual_stage) {
      Tensor<index_t, dynamic_shape<3>> codes({Bp, N, Q});
      const std::vector<index_t> layer(all_layer.begin() + b0, all_layer.begin() + b1);
      Tensor<index_t, dynamic_shape<1>> rt({Bp * N});
      rt.fill(-100);
      for (index_t b = 0; b < Bp; ++b) {
        const index_t q = layer[static_cast<std::size_t>(b)];
        for (index_t n = 0; n < N; ++n) {
          for (index_t l = 0; l < Q; ++l) codes(b, n, l) = batch.codes(b0 + b, n / K, n % K, l);
          if (!pad(b, n)) rt(b * N + n) = codes(b, n, q);
        }
      }
      auto rlogits = residual_logits(tape, codes, layer, S, text, skel, drop, &pad, training);
      const T residual_part = static_cast<T>(static_cast<double>(real_here) / static_cast<double>(std::max<index_t>(real_tokens, 1)));
      auto rloss = cross_entropy(rlogits, rt) * residual_part;
      out.residual = rloss.item();
      out.residual_accuracy = accuracy(rlogits.value(), rt) * static_cast<double>(residual_part);
      total = total + rloss * static_cast<T>(cfg_.residual_weight);
    }
    if (cfg_.contrastive_weight > 0) {
      auto zt = text_embedding(tape, text);                              // (Bp, E)
      auto zm = motion_embedding(tape, base_codes, std::vector<index_t>(batch.lengths.begin() + b0, batch.lengths.begin() + b1), S);
      if (!whole) {  // the whole batch's embeddings, this process's rows differentiable
        zt = job_rows(tape, zt, b0, B, share);
        zm = job_rows(tape, zm, b0, B, share);
      }
      auto sim = matmul(zt, transpose(zm)) * T(1 / 0.1);                 // (B, B), temperature 0.1
      Tensor<index_t, dynamic_shape<1>> diag({B});
      for (index_t b = 0; b < B; ++b) diag(b) = b;
      auto nce = (cross_entropy(sim, diag) + cross_entropy(contiguous(transpose(sim)), diag)) * T(0.5);
      out.contrastive = nce.item();
      total = total + nce * static_cast<T>(cfg_.contrastive_weight);
    }
    out.total = total;
    return out;
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    using nn::join_name;
    if (!text_.empty()) text_.front().for_each_parameter(join_name(prefix, "text"), f);
    skeleton_.for_each_parameter(join_name(prefix, "skeleton"), f);
    f(join_name(prefix, "base.token_embedding"), base_embed_);
    base_.for_each_parameter(join_name(prefix, "base"), f);
    f(join_name(prefix, "residual.token_embedding"), residual_embed_);
    f(join_name(prefix, "residual.layer_embedding"), layer_embed_);
    residual_.for_each_parameter(join_name(prefix, "residual"), f);
    f(join_name(prefix, "retrieval.motion_embedding"), motion_embed_);
    motion_proj_.for_each_parameter(join_name(prefix, "retrieval.motion_proj"), f);
    text_proj_.for_each_parameter(join_name(prefix, "retrieval.text_proj"), f);
  }

 private:
  template <class Self, class F>
  static void for_each_dropout(Self& self, F&& f) {
    auto each = [&](auto& blocks) {
      for (auto& b : blocks) f(b.drop);
    };
    if (!self.text_.empty()) each(self.text_.front().blocks);
    each(self.base_.blocks);
    each(self.residual_.blocks);
  }
  // Sets the data-parallel rows of every dropout layer for one pass, and clears them after.
  struct DropoutShare {
    MaskGenerator& g;
    DropoutShare(MaskGenerator& gen, index_t before, index_t after) : g(gen) { set(before, after); }
    DropoutShare(const DropoutShare&) = delete;
    DropoutShare& operator=(const DropoutShare&) = delete;
    ~DropoutShare() { set(0, 0); }
    void set(index_t before, index_t after) {
      for_each_dropout(g, [&](auto& d) {
        d.rows_before = before;
        d.rows_after = after;
      });
    }
  };

  // The job's rows (B, E) of a per-sample embedding: this process's rows (from row `first`)
  // stay on the tape, the others' arrive through a sum of zero-padded copies as constants.
  static Var<T, 2> job_rows(Tape<T>& tape, const Var<T, 2>& mine, index_t first, index_t B, Collective& job) {
    const index_t n = mine.extents()[0], E = mine.extents()[1];
    Tensor<T, dynamic_shape<2>> all({B, E});
    const auto v = contiguous(mine);
    std::copy_n(v.value().data(), n * E, all.data() + first * E);
    job.sum(all.data(), static_cast<std::size_t>(B * E));
    std::vector<Var<T, 2>> parts;
    if (first > 0) parts.push_back(tape.constant(slice(all, 0, 0, first).eval()));
    parts.push_back(mine);
    if (first + n < B) parts.push_back(tape.constant(slice(all, 0, first + n, B).eval()));
    return parts.size() == 1 ? mine : concat(parts, 0);
  }

  void check_batch(const GeneratorBatch& b) const {
    const auto e = b.codes.extents();
    if (e[2] != cfg_.parts || e[3] != cfg_.rvq_layers)
      throw shape_error("samor::model::MaskGenerator: codes " + shape_string(e) + " for a generator of " +
                        std::to_string(cfg_.parts) + " parts and " + std::to_string(cfg_.rvq_layers) + " layers");
    if (static_cast<index_t>(b.lengths.size()) != e[0] || static_cast<index_t>(b.captions.size()) != e[0] ||
        b.skeletons.size() != e[0])
      throw shape_error("samor::model::MaskGenerator: a batch of " + std::to_string(e[0]) +
                        " code sequences needs as many lengths, captions and skeletons");
    for (index_t L : b.lengths)
      if (L < 1 || L > e[1]) throw shape_error("samor::model::MaskGenerator: length " + std::to_string(L) + " outside 1.." + std::to_string(e[1]));
    for (index_t i = 0; i < b.codes.size(); ++i)
      if (b.codes.data()[i] < 0 || b.codes.data()[i] >= cfg_.codebook_size)
        throw shape_error("samor::model::MaskGenerator: code " + std::to_string(b.codes.data()[i]) + " outside the codebook of " +
                          std::to_string(cfg_.codebook_size));
  }
  static Var<T, 2> l2_normalize(const Var<T, 2>& x) {
    return x / unsqueeze(sqrt(sum(square(x), 1) + T(1e-8)), 1);
  }
  // Share of the rows with a target whose argmax is the target.
  template <class V>
  static double accuracy(const V& logits, const Tensor<index_t, dynamic_shape<1>>& targets) {
    const index_t N = logits.extents()[0], C = logits.extents()[1];
    index_t hit = 0, n = 0;
    for (index_t i = 0; i < N; ++i) {
      if (targets(i) < 0) continue;
      ++n;
      index_t best = 0;
      for (index_t c = 1; c < C; ++c)
        if (logits(i, c) > logits(i, best)) best = c;
      hit += best == targets(i);
    }
    return n ? static_cast<double>(hit) / static_cast<double>(n) : 0.0;
  }

  GeneratorConfig cfg_;
  Rng init_rng_, rng_;
  std::vector<TextEncoder<T>> text_;  // one, or none with precomputed text vectors
  SkeletonPool<T> skeleton_;
  Parameter<T, 2> base_embed_;      // (codes + 1, d): layer-0 codes and [MASK]
  Parameter<T, 2> residual_embed_;  // (Q codes, d): layer l's code c at row l codes + c
  Parameter<T, 2> layer_embed_;     // (Q, d): which layer the residual stage predicts
  TokenTransformer<T> base_, residual_;
  Parameter<T, 2> motion_embed_;  // (codes, embed_dim)
  nn::Linear<T> motion_proj_, text_proj_;
};

}  // namespace samor::model
// ---- end samor/generator/mask_generator.hpp ----
// ---- begin samor/generator/generation.hpp ----
// Generating and editing code sequences with a trained MaskGenerator.
//
// Base layer (MaskGIT): all positions to generate start as [MASK]; each of `iterations`
// steps predicts every masked position (classifier-free guidance: uncond + scale (cond -
// uncond), the unconditional pass with the text replaced by its null vector, batched with the
// conditional one), samples a code (temperature, top-k) and keeps the most confident
// samples, re-masking the rest so that floor(n cos(pi/2 (i+1)/N)) stay masked. Residual
// layers 1..Q-1 then follow one pass each (their own guidance scale).
//
// Editing: a (S, K) mask names the positions to regenerate; every other position keeps the
// source's codes in every layer, bit for bit, and conditions the prediction of the others.
//
//   samor::model::GenerationOptions o;            // 10 iterations, CFG 4 / 5, seed 1
//   auto cond = samor::model::make_condition(gen, "a bird flaps its wings", {}, rig);
//   auto codes = samor::model::generate_codes(gen, cond, 20, o);   // (20, K, Q)

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <set>
#include <string>
#include <utility>
#include <vector>


namespace samor::model {

struct GenerationOptions {
  index_t iterations = 10;
  double temperature = 1.0;  // 0: always the most likely code
  index_t top_k = 0;         // sample among the k most likely codes; 0: all
  double cfg_scale = 4.0;    // base layer
  double residual_cfg_scale = 5.0;
  std::uint64_t seed = 1;

  /// Throws samor::error naming the first option out of range (NaN included).
  void validate() const {
    if (iterations < 1) throw error("samor: generation needs iterations >= 1, got " + std::to_string(iterations));
    if (!(temperature >= 0) || !std::isfinite(temperature)) throw error("samor: the temperature must be a finite number >= 0");
    if (top_k < 0) throw error("samor: top_k must be >= 0, got " + std::to_string(top_k));
    if (!std::isfinite(cfg_scale) || !std::isfinite(residual_cfg_scale)) throw error("samor: the guidance scales must be finite");
  }
};

/// One request's conditions, computed once.
struct GenerationCondition {
  Tensor<float, dynamic_shape<2>> text;      // (1, E)
  Tensor<float, dynamic_shape<2>> skeleton;  // (1, d)
};

/// The conditions of a caption (or its precomputed vector (1, E)) on one target rig.
template <class T>
GenerationCondition make_condition(MaskGenerator<T>& g, const std::string& caption, const Tensor<float, dynamic_shape<2>>& precomputed,
                                   const SkeletonInputs& rig) {
  if (rig.size() != 1) throw error("samor::model::make_condition: one target skeleton expected, got " + std::to_string(rig.size()));
  NoGrad ng;
  Tape<T> tape;
  GenerationCondition c;
  c.text = g.text_vectors(tape, {caption}, precomputed).value().eval();
  c.skeleton = g.skeleton_vectors(tape, rig).value().eval();
  return c;
}

namespace detail {
// Rows repeated: (1, W) -> (n, W).
inline Tensor<float, dynamic_shape<2>> repeat_rows(const Tensor<float, dynamic_shape<2>>& x, index_t n) {
  const index_t W = x.extents()[1];
  Tensor<float, dynamic_shape<2>> out({n, W});
  for (index_t i = 0; i < n; ++i) std::copy_n(x.data(), W, out.data() + i * W);
  return out;
}
// Guidance from a (2 N, C) pass of [cond; uncond] -> (N, C).
inline Tensor<float, dynamic_shape<2>> guide(const TensorView<float, dynamic_shape<2>>& both, index_t N, double scale) {
  const index_t C = both.extents()[1];
  Tensor<float, dynamic_shape<2>> out({N, C});
  const auto s = static_cast<float>(scale);
  for (index_t i = 0; i < N * C; ++i) {
    const float c = both.data()[i], u = both.data()[N * C + i];
    out.data()[i] = u + s * (c - u);
  }
  return out;
}
}  // namespace detail

/// Guided base-layer logits (S K, codes) of tokens (1, S K); scale 1 is the conditional pass alone.
template <class T>
Tensor<float, dynamic_shape<2>> guided_base_logits(MaskGenerator<T>& g, const Tensor<index_t, dynamic_shape<2>>& tokens, index_t steps,
                                                   const GenerationCondition& c, double scale) {
  NoGrad ng;
  Tape<T> tape;
  const index_t N = tokens.extents()[1];
  if (scale == 1.0)
    return g.base_logits(tape, tokens, steps, tape.constant(c.text), tape.constant(c.skeleton), {}, nullptr, false).value().eval();
  Tensor<index_t, dynamic_shape<2>> two({2, N});
  std::copy_n(tokens.data(), N, two.data());
  std::copy_n(tokens.data(), N, two.data() + N);
  ConditionDrop drop{{false, true}, {}};
  auto both = g.base_logits(tape, two, steps, tape.constant(detail::repeat_rows(c.text, 2)),
                            tape.constant(detail::repeat_rows(c.skeleton, 2)), drop, nullptr, false);
  return detail::guide(both.value(), N, scale);
}

/// Guided residual logits (S K, codes) of layer q from codes (1, S K, Q) with layers < q known.
template <class T>
Tensor<float, dynamic_shape<2>> guided_residual_logits(MaskGenerator<T>& g, const Tensor<index_t, dynamic_shape<3>>& codes, index_t q,
                                                       index_t steps, const GenerationCondition& c, double scale) {
  NoGrad ng;
  Tape<T> tape;
  const index_t N = codes.extents()[1], Q = codes.extents()[2];
  if (scale == 1.0)
    return g.residual_logits(tape, codes, {q}, steps, tape.constant(c.text), tape.constant(c.skeleton), {}, nullptr, false)
        .value().eval();
  Tensor<index_t, dynamic_shape<3>> two({2, N, Q});
  std::copy_n(codes.data(), N * Q, two.data());
  std::copy_n(codes.data(), N * Q, two.data() + N * Q);
  ConditionDrop drop{{false, true}, {}};
  auto both = g.residual_logits(tape, two, {q, q}, steps, tape.constant(detail::repeat_rows(c.text, 2)),
                                tape.constant(detail::repeat_rows(c.skeleton, 2)), drop, nullptr, false);
  return detail::guide(both.value(), N, scale);
}

/// Draws a code from one row of logits (C): softmax(logits / temperature) over the top_k most
/// likely codes (all when 0); temperature 0 picks the most likely. -> (code, its probability).
inline std::pair<index_t, double> sample_code(const float* logits, index_t C, double temperature, index_t top_k, Rng& rng) {
  index_t best = 0;
  for (index_t c = 1; c < C; ++c)
    if (logits[c] > logits[best]) best = c;
  float threshold = -std::numeric_limits<float>::infinity();
  if (top_k > 0 && top_k < C) {
    std::vector<float> v(logits, logits + C);
    std::nth_element(v.begin(), v.begin() + (top_k - 1), v.end(), std::greater<float>());
    threshold = v[static_cast<std::size_t>(top_k - 1)];
  }
  // p_c = exp((l_c - l_best) / t) over the kept codes (SIMD exp), normalized by their sum.
  const auto inv_t = static_cast<float>(1.0 / std::max(temperature, 1e-6));
  std::vector<float> p(static_cast<std::size_t>(C));
  for (index_t c = 0; c < C; ++c)
    p[static_cast<std::size_t>(c)] = logits[c] >= threshold ? logits[c] * inv_t : -std::numeric_limits<float>::infinity();
  const double z = samor::detail::exp_shifted_sum(p.data(), p.data(), C, logits[best] * inv_t);
  if (temperature <= 0) return {best, p[static_cast<std::size_t>(best)] / z};
  double u = rng.uniform() * z;
  for (index_t c = 0; c < C; ++c) {
    u -= p[static_cast<std::size_t>(c)];
    if (u < 0) return {c, p[static_cast<std::size_t>(c)] / z};
  }
  return {best, p[static_cast<std::size_t>(best)] / z};
}

/// The (S, K) editing mask: the given part slots over steps [t0, t1) (clamped to S).
inline Tensor<std::uint8_t, dynamic_shape<2>> part_edit_mask(index_t steps, index_t parts, const std::set<index_t>& slots, index_t t0 = 0,
                                                             index_t t1 = std::numeric_limits<index_t>::max()) {
  Tensor<std::uint8_t, dynamic_shape<2>> m({steps, parts});
  for (index_t s = std::max<index_t>(0, t0); s < std::min(steps, t1); ++s)
    for (index_t k : slots) {
      if (k < 0 || k >= parts) throw error("samor::model::part_edit_mask: part " + std::to_string(k) + " outside 0.." + std::to_string(parts - 1));
      m(s, k) = 1;
    }
  return m;
}

/// Generates codes (S, K, Q) for `steps` steps. With `source` (S, K, Q) and `regenerate`
/// (S, K), only the positions where regenerate is nonzero are generated; the others keep
/// the source's codes in every layer.
template <class T>
Tensor<index_t, dynamic_shape<3>> generate_codes(MaskGenerator<T>& g, const GenerationCondition& c, index_t steps,
                                                 const GenerationOptions& o, const Tensor<index_t, dynamic_shape<3>>* source = nullptr,
                                                 const Tensor<std::uint8_t, dynamic_shape<2>>* regenerate = nullptr) {
  const auto& cfg = g.config();
  const index_t K = cfg.parts, Q = cfg.rvq_layers, C = cfg.codebook_size, N = steps * K;
  if (steps < 1) throw error("samor::model::generate_codes: needs at least one step");
  o.validate();
  if ((source == nullptr) != (regenerate == nullptr))
    throw error("samor::model::generate_codes: editing needs both the source codes and the mask of what to regenerate");
  if (source && (source->extents()[0] != steps || source->extents()[1] != K || source->extents()[2] != Q ||
                 regenerate->extents()[0] != steps || regenerate->extents()[1] != K))
    throw shape_error("samor::model::generate_codes: source " + shape_string(source->extents()) + " and mask " +
                      shape_string(regenerate->extents()) + " for " + std::to_string(steps) + " steps of " + std::to_string(K) +
                      " parts and " + std::to_string(Q) + " layers");
  Rng rng(o.seed);
  Tensor<index_t, dynamic_shape<3>> codes({1, N, Q});  // working layout: position-major
  std::vector<index_t> todo;                           // positions to generate
  for (index_t n = 0; n < N; ++n) {
    const bool gen = !regenerate || (*regenerate)(n / K, n % K) != 0;
    if (gen) todo.push_back(n);
    for (index_t q = 0; q < Q; ++q) codes(0, n, q) = source ? (*source)(n / K, n % K, q) : 0;
  }
  Tensor<index_t, dynamic_shape<2>> tokens({1, N});
  for (index_t n = 0; n < N; ++n) tokens(0, n) = codes(0, n, 0);
  for (index_t n : todo) tokens(0, n) = cfg.mask_id();
  // Base layer: iterative unmasking.
  std::vector<index_t> masked = todo;
  const index_t total = static_cast<index_t>(todo.size());
  for (index_t it = 0; it < o.iterations && !masked.empty(); ++it) {
    const auto logits = guided_base_logits(g, tokens, steps, c, o.cfg_scale);  // (N, C)
    std::vector<std::pair<double, index_t>> conf;                             // (probability, position)
    for (index_t n : masked) {
      const auto [code, p] = sample_code(logits.data() + n * C, C, o.temperature, o.top_k, rng);
      tokens(0, n) = code;
      conf.emplace_back(p, n);
    }
    const index_t keep_masked = masked_after_iteration(total, it, o.iterations);
    // Re-mask the least confident (ties: the later position first, deterministic).
    std::sort(conf.begin(), conf.end(), [](const auto& a, const auto& b) { return a.first < b.first || (a.first == b.first && a.second > b.second); });
    masked.clear();
    for (index_t i = 0; i < std::min<index_t>(keep_masked, static_cast<index_t>(conf.size())); ++i) {
      tokens(0, conf[static_cast<std::size_t>(i)].second) = cfg.mask_id();
      masked.push_back(conf[static_cast<std::size_t>(i)].second);
    }
  }
  for (index_t n : todo) codes(0, n, 0) = tokens(0, n);
  // Residual layers, one pass each.
  for (index_t q = 1; q < Q; ++q) {
    const auto logits = guided_residual_logits(g, codes, q, steps, c, o.residual_cfg_scale);
    for (index_t n : todo) codes(0, n, q) = sample_code(logits.data() + n * C, C, o.temperature, o.top_k, rng).first;
  }
  Tensor<index_t, dynamic_shape<3>> out({steps, K, Q});
  std::copy_n(codes.data(), codes.size(), out.data());
  return out;
}

}  // namespace samor::model
// ---- end samor/generator/generation.hpp ----
// ---- end samor/generator.hpp ----
// ---- begin samor/training.hpp ----
// Training both models: one training loop (TrainingLoop: Adam, the run's plan in steps or a
// time budget, the update, the job, the run's part of a checkpoint) under each model's
// sampling, losses and validation; exact-resume checkpoints, and the shipped (weights-only) forms: load_tokenizer,
// save_tokenizer, load_generator, save_generator.

// ---- begin samor/training/data_parallel.hpp ----
// What both trainers do in a data-parallel job (samor::Collective of several processes):
// sum the gradients over the job in buckets, and check that every process's replica is the
// same. Each process computes its share of the step's loss (a share of the whole batch's
// means), so after the sum every process holds the gradient of one process with the whole
// batch and takes the same optimizer step.
//
//   GradientReducer reduce;
//   backward(loss);
//   const double seconds = reduce(params, job);   // before clipping and the optimizer step
//   check_replicas(job, replica_hash(params, buffers, step), step, "samor::model::TokenizerTrainer");

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <initializer_list>
#include <span>
#include <string>
#include <vector>


namespace samor::model {

/// Sums parameter gradients over a job, in buckets of about `bucket_bytes`, last parameters
/// first (the order backward finishes them). Keeps its buffer between steps.
template <class T>
class GradientReducer {
 public:
  explicit GradientReducer(std::size_t bucket_bytes = std::size_t{4} << 20)
      : bucket_elements_(std::max<std::size_t>(1, bucket_bytes / sizeof(T))) {}

  /// Returns the seconds the sums took (0 for a job of one: nothing to do).
  double operator()(const std::vector<nn::ParamRef<T>>& params, Collective& job) {
    if (job.size() == 1) return 0;
    const auto t0 = std::chrono::steady_clock::now();
    std::vector<const nn::ParamRef<T>*> pending;
    std::size_t filled = 0;
    auto flush = [&] {
      if (pending.empty()) return;
      bucket_.resize(filled);
      std::size_t at = 0;
      for (const auto* p : pending) {
        std::copy_n(p->grad, p->size, bucket_.data() + at);
        at += static_cast<std::size_t>(p->size);
      }
      job.sum(bucket_.data(), filled);
      at = 0;
      for (const auto* p : pending) {
        std::copy_n(bucket_.data() + at, p->size, p->grad);
        at += static_cast<std::size_t>(p->size);
      }
      pending.clear();
      filled = 0;
    };
    for (auto it = params.rbegin(); it != params.rend(); ++it) {
      pending.push_back(&*it);
      filled += static_cast<std::size_t>(it->size);
      if (filled >= bucket_elements_) flush();
    }
    flush();
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }

 private:
  std::size_t bucket_elements_;
  std::vector<T> bucket_;  // gradients on their way through the job's sum
};

/// A hash of the named values of `lists` (parameters, buffers) and the step: equal on every
/// process of a job whose replicas are in step.
template <class T>
std::uint64_t replica_hash(std::initializer_list<const std::vector<nn::ParamRef<T>>*> lists, long long step) {
  io::detail::ContentHasher h;
  for (const auto* list : lists)
    for (const auto& p : *list) {
      h.add(p.name);
      h.add(std::as_bytes(std::span<const T>(p.value, static_cast<std::size_t>(p.size))));
    }
  h.add(std::to_string(step));
  return h.value();
}

/// Every process of the job, together: throws samor::error (prefixed `who`) naming the
/// processes whose hash differs from process 0's.
inline void check_replicas(Collective& job, std::uint64_t hash, long long step, const std::string& who) {
  if (job.size() == 1) return;
  const auto all = job.all_gather(static_cast<long long>(hash));
  std::string differ;
  for (std::size_t r = 1; r < all.size(); ++r)
    if (all[r] != all[0]) differ += (differ.empty() ? "" : ", ") + std::to_string(r);
  if (!differ.empty())
    throw error(who + ": at step " + std::to_string(step) + " the replicas of process(es) " + differ +
                " differ from process 0's (the job's reductions did not give every process the same result)");
}

/// The check every trainer's distribute() makes: at most one process per batch item.
/// items: what the batch holds ("windows", "clips").
inline void check_job_size(const Collective& job, long long batch, const std::string& who, const char* items) {
  if (job.size() > batch)
    throw error(who + "::distribute: " + std::to_string(job.size()) + " processes for a batch of " + std::to_string(batch) +
                " " + items + " (at most one process per batch item)");
}

}  // namespace samor::model
// ---- end samor/training/data_parallel.hpp ----
// ---- begin samor/training/training_loop.hpp ----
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

}  // namespace samor::model
// ---- end samor/training/training_loop.hpp ----
// ---- begin samor/training/tokenizer_trainer.hpp ----
// Training the part tokenizer: window sampling, forward, backward, clipping, Adam with a
// warmup then cosine schedule over the run's plan (steps, or a wall-time budget on the
// caller's clock: plan_time / set_trained_seconds), validation on whole characters never
// seen in training, and checkpoints that resume exactly (parameters, Adam moments, the
// quantizer's EMA buffers, every random generator, the step).
//
// Data-parallel (distribute(job) with a Collective of N processes, each holding the same
// data and replica): every process draws the same batch and works on its share (batch / N
// windows, in rank order); the loss terms are shares of the whole batch's means, gradients
// are summed over the job in buckets, the quantizer's statistics are the job's, so the
// replicas stay identical and N processes train as one process with the whole batch (up to
// the order of float sums). Validation is split over the job the same way.
//
//   samor::model::TokenizerTrainer trainer(cfg, std::move(data), seed, total_steps);
//   while (trainer.steps() < total_steps) auto log = trainer.step();
//   trainer.save("run/checkpoint.safetensors");

#include <chrono>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>


namespace samor::model {

/// Clips to train on and to validate with (whole characters), and the normalization.
struct TrainingData {
  std::vector<data::MotionClip> train, validation;
  data::FeatureStats stats;  // computed from `train`
};

/// What one tokenizer step did (GeneratorStepLog is the generator's).
struct TokenizerStepLog {
  long long step = 0;  // after this step
  double lr = 0, total = 0, reconstruction = 0, position = 0, velocity = 0, commitment = 0, attention = 0;
  double decoder_attention = 0, trajectory = 0;
  double grad_norm = 0, perplexity = 0, usage = 0, seconds = 0;
  double reduce_seconds = 0;  // of `seconds`: summing the gradients over a data-parallel job
  index_t resets = 0, active_layers = 0;
};

/// A tokenizer validation pass: mean losses (eval mode) and reconstruction metrics over windows.
struct TokenizerValidationLog {
  long long step = 0;
  index_t windows = 0;
  double total = 0, reconstruction = 0, nmpjpe = 0, nmpjpe_global = 0;
};

/// The names before 2026-12-19, kept for code written against them.
using StepLog [[deprecated("use TokenizerStepLog")]] = TokenizerStepLog;
using ValidationLog [[deprecated("use TokenizerValidationLog")]] = TokenizerValidationLog;

/// Reads the configuration and normalization stored in a checkpoint's metadata.
inline std::pair<TokenizerConfig, data::FeatureStats> read_model_metadata(const std::filesystem::path& path) {
  const auto f = io::SafetensorsFile::open(path);
  const auto& meta = f.metadata();
  const auto cfg = meta.find("tokenizer.config");
  const auto st = meta.find("tokenizer.stats");
  if (cfg == meta.end() || st == meta.end())
    throw io_error(path.string() + ": not a samor tokenizer checkpoint (no tokenizer.config / tokenizer.stats metadata)");
  try {
    return {config_from_json(cfg->second), data::stats_from_metadata(st->second)};
  } catch (const error& e) {  // name the file the metadata came from
    throw parse_error(path.string() + ": " + e.what());
  }
}

/// A class template only so that including this header instantiates nothing: its members
/// instantiate the whole model's forward and backward. T is the model's scalar; the
/// tokenizer trains in float (`TokenizerTrainer`). The schedule, the update, the step count,
/// the plan and clock, the job and the replica checks are TrainingLoop's.
template <class T>
class BasicTokenizerTrainer : public TrainingLoop<T> {
  using Loop = TrainingLoop<T>;

  static LoopSettings loop_settings(const TokenizerConfig& cfg, long long total_steps) {
    return {"tokenizer", "samor::model::TokenizerTrainer", cfg.lr, cfg.warmup, cfg.grad_clip, total_steps};
  }
  static optim::AdamOptions adam_options(const TokenizerConfig& cfg) {
    optim::AdamOptions ao;
    ao.lr = cfg.lr;
    return ao;
  }

 public:
  /// total_steps: the planned length (cosine decay to lr / 10 over it), 0 when unknown or when
  /// the run is planned by time (plan_time). Throws samor::error when no training window fits.
  BasicTokenizerTrainer(const TokenizerConfig& cfg, TrainingData data, std::uint64_t seed, long long total_steps = 0)
      : Loop(loop_settings(cfg, total_steps), adam_options(cfg), seed * 0x9e3779b97f4a7c15ULL + 1), cfg_(cfg),
        data_(std::move(data)), model_(cfg, seed) {
    cfg_.validate();
    train_windows_ = data::make_windows(data_.train, cfg_.window, std::max<index_t>(1, cfg_.window / 4));
    if (train_windows_.empty())
      throw error("samor::model::TokenizerTrainer: no training clip has " + std::to_string(cfg_.window) + " frames");
    val_windows_ = data::make_windows(data_.validation, cfg_.window, cfg_.window);
    if (cfg_.joint_groups > 1) joint_groups_ = data::JointGroups(data_.train, train_windows_, cfg_.joint_groups);
    this->attach(nn::parameters<T>(model_), nn::buffers<T>(model_));
  }

  PartTokenizer<T>& model() noexcept { return model_; }
  const TrainingData& data() const noexcept { return data_; }
  const TokenizerConfig& config() const noexcept { return cfg_; }
  std::size_t train_windows() const noexcept { return train_windows_.size(); }
  std::size_t validation_windows() const noexcept { return val_windows_.size(); }

  /// Trains as one process of a data-parallel job (every process of `job` constructs its
  /// trainer from the same configuration, data and seed, and calls step() and validate() in
  /// step). The job must outlive the trainer and have at most `batch` processes. Call before
  /// the first step.
  void distribute(Collective& job) { this->join(job, cfg_.batch, "windows"); }

  /// One optimization step on a random batch (this process's share of it, in a job).
  TokenizerStepLog step() {
    const auto t0 = std::chrono::steady_clock::now();
    Collective& job = this->job();
    Rng& rng = this->data_rng();
    const auto windows = cfg_.joint_groups > 1 ? joint_groups_.sample(static_cast<std::size_t>(cfg_.batch), rng)
                                               : data::sample_windows(train_windows_, static_cast<std::size_t>(cfg_.batch), rng);
    const auto [begin, end] = job.part_of(windows.size());
    const std::vector<data::Window> mine(windows.begin() + static_cast<std::ptrdiff_t>(begin),
                                         windows.begin() + static_cast<std::ptrdiff_t>(end));
    auto batch = data::make_batch(data_.train, mine, cfg_.window);
    // Draws nothing when off; in a job, also the other processes' draws.
    data::augment_root_motion(batch, root_augmentation(), rng, static_cast<index_t>(begin),
                              static_cast<index_t>(windows.size() - end));
    data::normalize(batch, data_.stats);
    auto l = model_.losses(this->fresh_tape(), batch, data_.stats, true, job);
    const UpdateLog u = this->update(l.total);
    TokenizerStepLog log;
    log.reduce_seconds = u.reduce_seconds;
    log.grad_norm = u.grad_norm;
    log.lr = u.lr;
    log.step = this->steps();
    // This process's shares of the terms; the job's sums are the whole batch's.
    double terms[8] = {u.total, l.reconstruction, l.position, l.velocity, l.trajectory, l.commitment, l.attention,
                       l.decoder_attention};
    if (job.size() > 1) job.sum(terms, 8);
    log.total = terms[0];
    log.reconstruction = terms[1];
    log.position = terms[2];
    log.velocity = terms[3];
    log.trajectory = terms[4];
    log.commitment = terms[5];
    log.attention = terms[6];
    log.decoder_attention = terms[7];
    log.perplexity = l.quantizer.perplexity;
    log.usage = l.quantizer.usage;
    log.resets = l.quantizer.resets;
    log.active_layers = l.quantizer.active_layers;
    log.seconds = seconds_since(t0);
    return log;
  }

  /// Validation over up to max_windows windows of the validation characters (the same
  /// windows every time): eval-mode losses and root-aligned / global nMPJPE. In a job each
  /// process takes its share of the windows and every process returns the job's means (the
  /// losses are means per batch of up to `batch` windows, so they depend a little on the
  /// split; the nMPJPE is per window and does not).
  TokenizerValidationLog validate(std::size_t max_windows = 64) {
    TokenizerValidationLog v;
    v.step = this->steps();
    Collective& job = this->job();
    const std::size_t n = std::min(max_windows, val_windows_.size());
    if (n == 0) return v;
    // Evenly spread over the list: every validation character is represented.
    std::vector<data::Window> chosen;
    for (std::size_t i = 0; i < n; ++i) chosen.push_back(val_windows_[i * val_windows_.size() / n]);
    const auto [first, last] = job.part_of(n);
    NoGrad ng;
    for (std::size_t b0 = first; b0 < last; b0 += static_cast<std::size_t>(cfg_.batch)) {
      const std::vector<data::Window> w(chosen.begin() + static_cast<std::ptrdiff_t>(b0),
                                        chosen.begin() + static_cast<std::ptrdiff_t>(std::min(last, b0 + static_cast<std::size_t>(cfg_.batch))));
      auto batch = data::make_batch(data_.validation, w, cfg_.window);
      data::normalize(batch, data_.stats);
      Tape<T> tape;
      const auto l = model_.losses(tape, batch, data_.stats, false);
      const double k = static_cast<double>(w.size());
      v.total += l.total.item() * k;
      v.reconstruction += l.reconstruction * k;
      // Positions of each window: the pass above decoded it already (eval mode).
      const Tensor<float, dynamic_shape<4>> pred = denormalize(l.prediction.value().eval(), data_.stats);  // (B, T, J, 13)
      for (std::size_t i = 0; i < w.size(); ++i) {
        const index_t J = batch.joint_counts[i];
        const auto& clip = data_.validation[w[i].clip];
        const Tensor<float, dynamic_shape<3>> p = slice(select(pred, 0, static_cast<index_t>(i)), 1, 0, J).eval();
        const Tensor<float, dynamic_shape<3>> r = slice(clip.features, 0, w[i].start, w[i].start + cfg_.window).eval();
        const auto pd = decode_features(p), rd = decode_features(r);
        Tensor<float, dynamic_shape<2>> no_contacts;
        const auto m = eval::motion_metrics(pd.positions, rd.positions, clip.skeleton, rest_of(clip), no_contacts);
        v.nmpjpe += m.nmpjpe;
        v.nmpjpe_global += m.nmpjpe_global;
      }
    }
    if (job.size() > 1) {
      double sums[4] = {v.total, v.reconstruction, v.nmpjpe, v.nmpjpe_global};
      job.sum(sums, 4);
      v.total = sums[0];
      v.reconstruction = sums[1];
      v.nmpjpe = sums[2];
      v.nmpjpe_global = sums[3];
    }
    const double inv = 1.0 / static_cast<double>(n);
    v.windows = static_cast<index_t>(n);
    v.total *= inv;
    v.reconstruction *= inv;
    v.nmpjpe *= inv;
    v.nmpjpe_global *= inv;
    return v;
  }

  /// Writes a checkpoint that resume() continues from exactly.
  void save(const std::filesystem::path& path) const {
    io::TrainingState st = this->run_state();
    st.rngs["model"] = model_.rng().state();
    st.metadata["tokenizer.config"] = to_json(cfg_);
    st.metadata["tokenizer.stats"] = data::to_metadata(data_.stats);
    if (!initialized_from_.empty()) st.metadata["tokenizer.initialized_from"] = initialized_from_;
    this->write_checkpoint(path, st);
  }

  /// Continues from a checkpoint written by save() with the same configuration and data.
  void resume(const std::filesystem::path& path) {
    const auto file = io::SafetensorsFile::open(path);
    io::require_training_state(file, path.string(), "samor::model::TokenizerTrainer::resume");
    const auto [cfg, stats] = read_model_metadata(path);
    if (to_json(cfg) != to_json(cfg_))
      throw error("samor::model::TokenizerTrainer::resume: " + path.string() + " was trained with another configuration (" +
                  detail::config_differences(to_json(cfg), to_json(cfg_)) + ")");
    const auto init = file.metadata().find("tokenizer.initialized_from");
    if (init != file.metadata().end()) {
      // A fine-tuned run normalizes as the model it started from did, not as its data would.
      initialized_from_ = init->second;
      data_.stats = stats;
    } else if (!(stats == data_.stats)) {
      throw error("samor::model::TokenizerTrainer::resume: " + path.string() +
                  " was trained on other data (its normalization statistics differ)");
    }
    const auto st = this->read_checkpoint(path);
    if (st.rngs.count("model")) model_.rng().set_state(st.rngs.at("model"));
  }

  /// Fine-tuning: starts from the weights and codebooks of a trained tokenizer (a training
  /// checkpoint or an export) with a fresh optimizer and this trainer's schedule and losses.
  /// The architecture must be this configuration's (the fields training does not change);
  /// the normalization becomes the checkpoint's, since the weights were trained on it.
  /// Call before the first step.
  void initialize_from(const std::filesystem::path& path) {
    if (this->steps() != 0) throw error("samor::model::TokenizerTrainer::initialize_from: call it before the first step");
    const auto [cfg, stats] = read_model_metadata(path);
    const std::string diff = architecture_differences(cfg, cfg_);
    if (!diff.empty())
      throw error("samor::model::TokenizerTrainer::initialize_from: " + path.string() + " has another architecture (" + diff + ")");
    io::load_checkpoint<T>(path, this->params(), nullptr, this->buffers());
    data_.stats = stats;
    initialized_from_ = path.string();
  }

  /// The root-motion augmentation the configuration asks for.
  data::RootAugmentation root_augmentation() const {
    data::RootAugmentation a;
    a.probability = cfg_.root_augmentation;
    a.speed_range = cfg_.root_speed_range;
    a.heading_range = cfg_.root_heading_range;
    a.turn_range = cfg_.root_turn_range;
    return a;
  }

  /// The rest pose (J, 3) in normalized units of a clip (its anchor, as double).
  static Tensor<double, dynamic_shape<2>> rest_of(const data::MotionClip& c) {
    Tensor<double, dynamic_shape<2>> r({c.joints(), 3});
    for (index_t j = 0; j < c.joints(); ++j)
      for (int a = 0; a < 3; ++a) r(j, a) = c.rest(j, a);
    return r;
  }

 private:
  TokenizerConfig cfg_;
  TrainingData data_;
  PartTokenizer<T> model_;
  std::string initialized_from_;  // fine-tuning: the checkpoint whose weights and normalization it started from
  std::vector<data::Window> train_windows_, val_windows_;
  data::JointGroups joint_groups_;  // where cfg_.joint_groups > 1
};

using TokenizerTrainer = BasicTokenizerTrainer<float>;

/// Loads a trained tokenizer (parameters and buffers) and its normalization from a checkpoint.
template <class T = float>
struct LoadedTokenizer {
  std::unique_ptr<PartTokenizer<T>> model;
  data::FeatureStats stats;
};
template <class T = float>
LoadedTokenizer<T> load_tokenizer(const std::filesystem::path& path) {
  auto [cfg, stats] = read_model_metadata(path);
  LoadedTokenizer<T> out;
  out.model = std::make_unique<PartTokenizer<T>>(cfg, 1);
  out.stats = stats;
  const auto params = nn::parameters<T>(*out.model);
  const auto buffers = nn::buffers<T>(*out.model);
  io::load_checkpoint<T>(path, params, nullptr, buffers);
  return out;
}

/// What identifies a tokenizer's codes: a hash of its parameters and codebooks, the same for a
/// training checkpoint and its export. A generator records it and refuses another tokenizer.
inline std::string tokenizer_identity(const std::filesystem::path& path) {
  const auto f = io::SafetensorsFile::open(path);
  io::detail::ContentHasher h;
  for (const auto& n : f.names())
    if (n.rfind("param.", 0) == 0 || n.rfind("buffer.", 0) == 0) {
      h.add(n);
      h.add(f.raw(n));
    }
  return h.hex();
}

/// Writes a tokenizer the way a model ships: its parameters and codebook buffers (no optimizer
/// state, a third of a training checkpoint), its configuration and normalization, and
/// `metadata` beside them (where it came from). load_tokenizer reads it; training cannot
/// resume from it. `step`: how long it trained.
template <class T>
void save_tokenizer(const std::filesystem::path& path, PartTokenizer<T>& model, const data::FeatureStats& stats,
                    long long step, const std::map<std::string, std::string>& metadata = {}) {
  io::TrainingState st;
  st.step = step;
  st.metadata = metadata;
  st.metadata["tokenizer.config"] = to_json(model.config());
  st.metadata["tokenizer.stats"] = data::to_metadata(stats);
  io::save_checkpoint<T>(path, nn::parameters<T>(model), nullptr, st, nn::buffers<T>(model));
}

}  // namespace samor::model
// ---- end samor/training/tokenizer_trainer.hpp ----
// ---- begin samor/training/generator_trainer.hpp ----
// Training the MaskGIT generator on the codes a trained tokenizer gives: every clip becomes
// one code sequence (S, K, Q) with its caption and rig; a step samples a batch, crops long
// sequences to max_steps at a random step, pads the rest (masked), and runs Adam(W) with
// warmup and cosine decay; validation is the masked-token accuracy and loss on held-out
// characters with fixed noise; checkpoints resume exactly (parameters, moments, generators,
// the step).
//
// Data-parallel (distribute(job)): every process draws the same batch and noise and computes
// its share of the samples; gradients are summed over the job, so N processes train as one
// process with the whole batch (up to the order of float sums). Validation batches are
// split over the job.
//
//   auto train = samor::model::encode_clips(codec, clips);          // CodedClip each
//   samor::model::GeneratorTrainer trainer(cfg, {train, val, {}}, seed, steps);
//   while (trainer.steps() < steps) trainer.step();
//   trainer.save("gen/checkpoint.safetensors");

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>


namespace samor::model {

/// One clip as the generator sees it.
struct CodedClip {
  Tensor<index_t, dynamic_shape<3>> codes;  // (S, K, Q)
  std::string caption;
  std::string source;
  data::MotionClip rig;  // the clip's skeleton (features cut to the first frame: only the rig matters)
  index_t steps() const noexcept { return codes.extents()[0]; }
};

/// Keeps a clip's rig and drops its motion (features cut to frame 0).
inline data::MotionClip rig_only(const data::MotionClip& c) {
  data::MotionClip r = c;
  r.features = slice(c.features, 0, 0, 1).eval();
  return r;
}

/// Every clip's code sequence through a tokenizer. progress(i, n) after each clip (optional).
template <class T>
std::vector<CodedClip> encode_clips(ClipCodec<T>& codec, const std::vector<data::MotionClip>& clips,
                                    const std::function<void(std::size_t, std::size_t)>& progress = {}) {
  std::vector<CodedClip> out;
  out.reserve(clips.size());
  for (std::size_t i = 0; i < clips.size(); ++i) {
    CodedClip c;
    c.codes = codec.encode_sequence(clips[i]);
    c.caption = clips[i].caption;
    c.source = clips[i].source;
    c.rig = rig_only(clips[i]);
    out.push_back(std::move(c));
    if (progress) progress(i + 1, clips.size());
  }
  return out;
}

/// A batch of the given clips: sequences longer than max_steps cropped at a random step
/// (rng), shorter ones padded. text: the table of precomputed vectors, or null.
inline GeneratorBatch make_generator_batch(const std::vector<CodedClip>& clips, const std::vector<std::size_t>& picks, index_t max_steps,
                                           Rng& rng, const TextEmbeddingTable* text) {
  if (picks.empty()) throw error("samor::model::make_generator_batch: no clips picked");
  GeneratorBatch b;
  const auto& e0 = clips[picks[0]].codes.extents();
  const index_t K = e0[1], Q = e0[2];
  index_t S = 1;
  for (auto i : picks) S = std::max(S, std::min(max_steps, clips[i].steps()));
  const index_t B = static_cast<index_t>(picks.size()), per = K * Q;
  b.codes = Tensor<index_t, dynamic_shape<4>>({B, S, K, Q});
  std::vector<const data::MotionClip*> rigs;
  for (index_t bi = 0; bi < B; ++bi) {
    const auto& c = clips[picks[static_cast<std::size_t>(bi)]];
    if (c.codes.extents()[1] != K || c.codes.extents()[2] != Q)
      throw shape_error("samor::model::make_generator_batch: " + c.source + " has codes " + shape_string(c.codes.extents()));
    const index_t len = std::min(max_steps, c.steps());
    const index_t start = c.steps() > len ? static_cast<index_t>(rng.below(static_cast<std::uint64_t>(c.steps() - len + 1))) : 0;
    std::copy_n(c.codes.data() + start * per, len * per, b.codes.data() + bi * S * per);
    b.lengths.push_back(len);
    b.captions.push_back(c.caption);
    rigs.push_back(&c.rig);
  }
  b.skeletons = skeleton_inputs(rigs);
  if (text) b.text = text->lookup(b.captions);
  return b;
}

/// Clips to train on and to validate with, and precomputed text vectors where the
/// configuration reads them.
struct GeneratorData {
  std::vector<CodedClip> train, validation;
  TextEmbeddingTable text;  // used when the configuration's text_dim > 0
};

struct GeneratorStepLog {
  long long step = 0;
  double lr = 0, total = 0, base = 0, residual = 0, contrastive = 0, base_accuracy = 0, residual_accuracy = 0;
  double grad_norm = 0, seconds = 0;
  double reduce_seconds = 0;  // of `seconds`: summing the gradients over a data-parallel job
};

struct GeneratorValidationLog {
  long long step = 0;
  index_t clips = 0;
  double total = 0, base = 0, residual = 0, base_accuracy = 0, residual_accuracy = 0;
};

/// A class template only so that including this header instantiates nothing: its members
/// instantiate the whole generator's forward and backward. T is the model's scalar; the
/// generator trains in float (`GeneratorTrainer`). The schedule, the update, the step count,
/// the plan and clock, the job and the replica checks are TrainingLoop's.
template <class T>
class BasicGeneratorTrainer : public TrainingLoop<T> {
  using Loop = TrainingLoop<T>;

  static LoopSettings loop_settings(const GeneratorConfig& cfg, long long total_steps) {
    return {"generator", "samor::model::GeneratorTrainer", cfg.lr, cfg.warmup, cfg.grad_clip, total_steps};
  }
  static optim::AdamOptions adam_options(const GeneratorConfig& cfg) {
    optim::AdamOptions ao;
    ao.lr = cfg.lr;
    ao.weight_decay = cfg.weight_decay;
    ao.decoupled_weight_decay = true;
    return ao;
  }

 public:
  BasicGeneratorTrainer(const GeneratorConfig& cfg, GeneratorData data, std::uint64_t seed, long long total_steps = 0)
      : Loop(loop_settings(cfg, total_steps), adam_options(cfg), seed * 0x9e3779b97f4a7c15ULL + 7),
        cfg_((cfg.validate(), cfg)), data_(std::move(data)), model_(cfg_, seed) {
    if (data_.train.empty()) throw error("samor::model::GeneratorTrainer: no training clips");
    if (!cfg_.builtin_text() && data_.text.width() != cfg_.text_dim)
      throw error("samor::model::GeneratorTrainer: the configuration reads text vectors of width " + std::to_string(cfg_.text_dim) +
                  ", the table has width " + std::to_string(data_.text.width()));
    this->attach(nn::parameters<T>(model_));
  }

  MaskGenerator<T>& model() noexcept { return model_; }
  const GeneratorConfig& config() const noexcept { return cfg_; }
  const GeneratorData& data() const noexcept { return data_; }

  /// Trains as one process of a data-parallel job (every process constructs its trainer from
  /// the same configuration, data and seed, and calls step() and validate() in step). The
  /// job must outlive the trainer and have at most `batch` processes. Call before the first step.
  void distribute(Collective& job) { this->join(job, cfg_.batch, "clips"); }

  /// One optimization step on a random batch (this process's share of it, in a job).
  GeneratorStepLog step() {
    const auto t0 = std::chrono::steady_clock::now();
    Collective& job = this->job();
    Rng& rng = this->data_rng();
    std::vector<std::size_t> picks;
    for (index_t i = 0; i < cfg_.batch; ++i) picks.push_back(static_cast<std::size_t>(rng.below(data_.train.size())));
    // The whole batch on every process (its crops draw from the shared generator); the model
    // computes this process's share of it.
    const auto batch = make_generator_batch(data_.train, picks, cfg_.max_steps, rng, text_table());
    auto l = model_.losses(this->fresh_tape(), batch, true, job);
    const UpdateLog u = this->update(l.total);
    GeneratorStepLog log;
    log.reduce_seconds = u.reduce_seconds;
    log.grad_norm = u.grad_norm;
    log.lr = u.lr;
    log.step = this->steps();
    // The shares summed over the job; the contrastive term is the whole batch's everywhere.
    const double contrastive = l.contrastive * cfg_.contrastive_weight;
    double terms[5] = {u.total - contrastive, l.base, l.residual, l.base_accuracy, l.residual_accuracy};
    if (job.size() > 1) job.sum(terms, 5);
    log.total = terms[0] + contrastive;
    log.base = terms[1];
    log.residual = terms[2];
    log.contrastive = l.contrastive;
    log.base_accuracy = terms[3];
    log.residual_accuracy = terms[4];
    log.seconds = seconds_since(t0);
    return log;
  }

  /// Eval-mode losses and accuracies over up to max_clips validation clips (the same clips,
  /// crops and masks every time; the training generators are left untouched).
  GeneratorValidationLog validate(std::size_t max_clips = 128) {
    GeneratorValidationLog v;
    v.step = this->steps();
    Collective& job = this->job();
    const std::size_t n = std::min(max_clips, data_.validation.size());
    if (n == 0) return v;
    const auto saved = model_.rng().state();
    model_.rng() = Rng(0x7a11da7e);
    Rng crop(0xc409);
    NoGrad ng;
    double w = 0;
    // Batch c of the list is validated by process c % size (the whole job's sums below), with
    // noise and crops of its own fixed seed: the figures do not depend on the split.
    std::size_t c = 0;
    for (std::size_t b0 = 0; b0 < n; b0 += static_cast<std::size_t>(cfg_.batch), ++c) {
      std::vector<std::size_t> picks;
      for (std::size_t i = b0; i < std::min(n, b0 + static_cast<std::size_t>(cfg_.batch)); ++i) picks.push_back(i * data_.validation.size() / n);
      if (picks.size() < 2) break;  // the contrastive term needs two samples
      if (static_cast<int>(c % static_cast<std::size_t>(job.size())) != job.rank()) continue;
      model_.rng() = Rng(0x7a11da7e + c);
      crop = Rng(0xc409 + c);
      const auto batch = make_generator_batch(data_.validation, picks, cfg_.max_steps, crop, text_table());
      Tape<T> tape;
      const auto l = model_.losses(tape, batch, false);
      const double k = static_cast<double>(picks.size());
      v.total += l.total.item() * k;
      v.base += l.base * k;
      v.residual += l.residual * k;
      v.base_accuracy += l.base_accuracy * k;
      v.residual_accuracy += l.residual_accuracy * k;
      w += k;
    }
    model_.rng().set_state(saved);
    if (job.size() > 1) {
      double sums[6] = {v.total, v.base, v.residual, v.base_accuracy, v.residual_accuracy, w};
      job.sum(sums, 6);
      v.total = sums[0];
      v.base = sums[1];
      v.residual = sums[2];
      v.base_accuracy = sums[3];
      v.residual_accuracy = sums[4];
      w = sums[5];
    }
    if (w > 0) {
      v.total /= w;
      v.base /= w;
      v.residual /= w;
      v.base_accuracy /= w;
      v.residual_accuracy /= w;
    }
    v.clips = static_cast<index_t>(w);
    return v;
  }

  /// A checkpoint that resume() continues exactly; `metadata` is stored beside the
  /// configuration (the CLI records the tokenizer and the text table there).
  void save(const std::filesystem::path& path, const std::map<std::string, std::string>& metadata = {}) const {
    io::TrainingState st = this->run_state();
    st.rngs["model"] = model_.rng().state();
    const auto drops = model_.dropout_states();
    for (std::size_t i = 0; i < drops.size(); ++i) st.rngs["dropout." + std::to_string(i)] = drops[i];
    for (const auto& kv : metadata) st.metadata.insert(kv);  // the run's own keys win
    st.metadata["generator.config"] = to_json(cfg_);
    this->write_checkpoint(path, st);
  }

  void resume(const std::filesystem::path& path) {
    const auto f = io::SafetensorsFile::open(path);
    const auto it = f.metadata().find("generator.config");
    if (it == f.metadata().end()) throw io_error(path.string() + ": not a samor generator checkpoint (no generator.config metadata)");
    io::require_training_state(f, path.string(), "samor::model::GeneratorTrainer::resume");
    const std::string stored = to_json(generator_config_from_json(it->second));
    if (stored != to_json(cfg_))
      throw error("samor::model::GeneratorTrainer::resume: " + path.string() + " was trained with another configuration (" +
                  detail::config_differences(stored, to_json(cfg_)) + ")");
    const auto st = this->read_checkpoint(path);
    if (st.rngs.count("model")) model_.rng().set_state(st.rngs.at("model"));
    auto drops = model_.dropout_states();
    for (std::size_t i = 0; i < drops.size(); ++i)
      if (st.rngs.count("dropout." + std::to_string(i))) drops[i] = st.rngs.at("dropout." + std::to_string(i));
    model_.set_dropout_states(drops);
  }

 private:
  const TextEmbeddingTable* text_table() const { return cfg_.builtin_text() ? nullptr : &data_.text; }

  GeneratorConfig cfg_;
  GeneratorData data_;
  MaskGenerator<T> model_;
};

using GeneratorTrainer = BasicGeneratorTrainer<float>;

/// A trained generator and the metadata stored with it.
template <class T = float>
struct LoadedGenerator {
  std::unique_ptr<MaskGenerator<T>> model;
  std::map<std::string, std::string> metadata;
};

template <class T = float>
LoadedGenerator<T> load_generator(const std::filesystem::path& path) {
  const auto f = io::SafetensorsFile::open(path);
  const auto it = f.metadata().find("generator.config");
  if (it == f.metadata().end()) throw io_error(path.string() + ": not a samor generator checkpoint (no generator.config metadata)");
  LoadedGenerator<T> out;
  out.metadata = f.metadata();
  GeneratorConfig cfg;
  try {
    cfg = generator_config_from_json(it->second);
  } catch (const error& e) {  // name the file the configuration came from
    throw parse_error(path.string() + ": " + e.what());
  }
  out.model = std::make_unique<MaskGenerator<T>>(cfg, 1);
  io::load_checkpoint<T>(path, nn::parameters<T>(*out.model), nullptr);
  return out;
}

/// Writes a generator the way a model ships: parameters only (no optimizer state), its
/// configuration, and `metadata` (generator.tokenizer: the tokenizer it was trained on, a
/// path that may be relative to this file's folder). load_generator reads it.
template <class T>
void save_generator(const std::filesystem::path& path, MaskGenerator<T>& model, long long step,
                    const std::map<std::string, std::string>& metadata = {}) {
  io::TrainingState st;
  st.step = step;
  st.metadata = metadata;
  st.metadata["generator.config"] = to_json(model.config());
  io::save_checkpoint<T>(path, nn::parameters<T>(model), nullptr, st);
}

}  // namespace samor::model
// ---- end samor/training/generator_trainer.hpp ----
// ---- begin samor/training/evaluator_trainer.hpp ----
// Training the independent evaluator (eval/motion_text_evaluator.hpp) on captioned clips: a
// step draws `batch` clips whose captions all differ (identical text would be its own negative),
// crops each to `window` frames at a random start, and follows the symmetric InfoNCE of the
// batch. Validation is retrieval on clips of held-out characters, whole clips as evaluation reads
// them: R-precision top-1 / top-3 of each clip's caption among 32 (identical captions are no
// distractors). The schedule, the update, checkpoints and exact resume are TrainingLoop's.
//
//   const auto split = samor::data::split_by_character(clips, 0.1, 1);
//   auto data = samor::model::evaluator_data(split.train, split.validation, 48);
//   samor::model::EvaluatorTrainer trainer(samor::eval::EvaluatorConfig::named("small"), std::move(data), 1, 3000);
//   while (trainer.steps() < 3000) trainer.step();
//   samor::eval::save_evaluator("evaluator.safetensors", trainer.model(), trainer.steps());

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <map>
#include <set>
#include <string>
#include <utility>
#include <vector>


namespace samor::model {

/// One captioned clip as the evaluator reads it.
struct EvaluatorClip {
  Tensor<float, dynamic_shape<2>> descriptor;  // (T, 123)
  std::string caption, character, source;
};

struct EvaluatorData {
  std::vector<EvaluatorClip> train, validation;
};

/// A clip's descriptor with its caption (the clip's features, slots and standing pose).
inline EvaluatorClip evaluator_clip(const data::MotionClip& c) {
  return {eval::motion_descriptor(c.features, c.slots.labels, c.rest), c.caption, c.character, c.source};
}

/// The descriptors of training and validation clips. Clips without a caption are left out, and
/// training clips shorter than `min_frames` (the configuration's window: a crop needs that many)
/// and validation clips shorter than 4 frames.
inline EvaluatorData evaluator_data(const std::vector<data::MotionClip>& train, const std::vector<data::MotionClip>& validation,
                                    index_t min_frames = 48) {
  EvaluatorData d;
  auto add = [](const std::vector<data::MotionClip>& in, std::vector<EvaluatorClip>& out, index_t least) {
    for (const auto& c : in)
      if (!c.caption.empty() && c.frames() >= least) out.push_back(evaluator_clip(c));
  };
  add(train, d.train, std::max<index_t>(4, min_frames));
  add(validation, d.validation, 4);
  return d;
}

struct EvaluatorStepLog {
  long long step = 0;
  double lr = 0, total = 0, accuracy = 0, grad_norm = 0, seconds = 0;
};

struct EvaluatorValidationLog {
  long long step = 0;
  index_t clips = 0;
  double top1 = 0, top3 = 0, chance_top1 = 0;
};

/// A class template only so that including this header instantiates nothing.
template <class T>
class BasicEvaluatorTrainer : public TrainingLoop<T> {
  using Loop = TrainingLoop<T>;

  static LoopSettings loop_settings(const eval::EvaluatorConfig& cfg, long long total_steps) {
    return {"evaluator", "samor::model::EvaluatorTrainer", cfg.lr, cfg.warmup, cfg.grad_clip, total_steps};
  }
  static optim::AdamOptions adam_options(const eval::EvaluatorConfig& cfg) {
    optim::AdamOptions ao;
    ao.lr = cfg.lr;
    ao.weight_decay = cfg.weight_decay;
    ao.decoupled_weight_decay = true;
    return ao;
  }

 public:
  BasicEvaluatorTrainer(const eval::EvaluatorConfig& cfg, EvaluatorData data, std::uint64_t seed, long long total_steps = 0)
      : Loop(loop_settings(cfg, total_steps), adam_options(cfg), seed * 0x9e3779b97f4a7c15ULL + 11),
        cfg_((cfg.validate(), cfg)), data_(std::move(data)), model_(cfg_, seed) {
    std::set<std::string> captions;
    for (const auto& c : data_.train) {
      if (c.descriptor.extents()[0] < cfg_.window)
        throw error("samor::model::EvaluatorTrainer: " + c.source + " has " + std::to_string(c.descriptor.extents()[0]) +
                    " frames, fewer than the training window of " + std::to_string(cfg_.window));
      captions.insert(c.caption);
    }
    if (static_cast<index_t>(captions.size()) < cfg_.batch)
      throw error("samor::model::EvaluatorTrainer: " + std::to_string(captions.size()) + " distinct captions among " +
                  std::to_string(data_.train.size()) + " training clips; a batch needs " + std::to_string(cfg_.batch));
    std::vector<Tensor<float, dynamic_shape<2>>> d;
    for (const auto& c : data_.train) d.push_back(c.descriptor);
    model_.fit_statistics(d);
    this->attach(nn::parameters<T>(model_), nn::buffers<T>(model_));
  }

  eval::MotionTextEvaluator<T>& model() noexcept { return model_; }
  const eval::EvaluatorConfig& config() const noexcept { return cfg_; }
  const EvaluatorData& data() const noexcept { return data_; }

  /// One step on a random batch of clips with distinct captions, each cropped to the window.
  EvaluatorStepLog step() {
    const auto t0 = std::chrono::steady_clock::now();
    Rng& rng = this->data_rng();
    const index_t B = cfg_.batch, W = cfg_.window;
    std::set<std::string> taken;
    std::vector<std::string> captions;
    Tensor<float, dynamic_shape<3>> x({B, W, eval::descriptor_dim});
    while (static_cast<index_t>(captions.size()) < B) {
      const auto& c = data_.train[rng.below(data_.train.size())];
      if (!taken.insert(c.caption).second) continue;
      const index_t b = static_cast<index_t>(captions.size());
      const index_t start = static_cast<index_t>(rng.below(static_cast<std::size_t>(c.descriptor.extents()[0] - W + 1)));
      for (index_t l = 0; l < W; ++l)
        for (index_t f = 0; f < eval::descriptor_dim; ++f) x(b, l, f) = c.descriptor(start + l, f);
      captions.push_back(c.caption);
    }
    auto l = model_.losses(this->fresh_tape(), x, captions);
    const double accuracy = l.text_to_motion_accuracy;
    const UpdateLog u = this->update(l.total);
    EvaluatorStepLog log;
    log.step = this->steps();
    log.lr = u.lr;
    log.total = u.total;
    log.accuracy = accuracy;
    log.grad_norm = u.grad_norm;
    log.seconds = seconds_since(t0);
    return log;
  }

  /// R-precision over the validation clips (whole clips; at most max_clips of them, spread
  /// over the list), pool 32 or the clip count, distractors of a fixed seed.
  EvaluatorValidationLog validate(std::size_t max_clips = 512) {
    EvaluatorValidationLog v;
    v.step = this->steps();
    const std::size_t n = std::min(max_clips, data_.validation.size());
    if (n < 2) return v;
    std::vector<Tensor<float, dynamic_shape<2>>> d;
    std::vector<std::string> captions;
    std::vector<index_t> group;
    std::map<std::string, index_t> ids;
    for (std::size_t i = 0; i < n; ++i) {
      const auto& c = data_.validation[i * data_.validation.size() / n];
      d.push_back(c.descriptor);
      captions.push_back(c.caption);
      group.push_back(ids.emplace(c.caption, static_cast<index_t>(ids.size())).first->second);
    }
    const auto zm = model_.embed_motions(d);
    const auto zt = model_.embed_texts(captions);
    Rng rng(0xe7a1);
    const index_t pool = std::min<index_t>(32, static_cast<index_t>(n));
    const auto r = eval::r_precision(zm, zt, pool, rng, group);
    v.clips = static_cast<index_t>(n);
    v.top1 = r.top1;
    v.top3 = r.top3;
    v.chance_top1 = 1.0 / static_cast<double>(pool);
    return v;
  }

  /// A checkpoint that resume() continues exactly.
  void save(const std::filesystem::path& path, const std::map<std::string, std::string>& metadata = {}) const {
    io::TrainingState st = this->run_state();
    for (const auto& kv : metadata) st.metadata.insert(kv);
    st.metadata["evaluator.config"] = to_json(cfg_);
    this->write_checkpoint(path, st);
  }

  void resume(const std::filesystem::path& path) {
    const auto f = io::SafetensorsFile::open(path);
    const auto it = f.metadata().find("evaluator.config");
    if (it == f.metadata().end()) throw io_error(path.string() + ": not a samor evaluator checkpoint (no evaluator.config metadata)");
    io::require_training_state(f, path.string(), "samor::model::EvaluatorTrainer::resume");
    const std::string stored = to_json(eval::evaluator_config_from_json(it->second));
    if (stored != to_json(cfg_))
      throw error("samor::model::EvaluatorTrainer::resume: " + path.string() + " was trained with another configuration (" +
                  detail::config_differences(stored, to_json(cfg_)) + ")");
    this->read_checkpoint(path);
  }

 private:
  eval::EvaluatorConfig cfg_;
  EvaluatorData data_;
  eval::MotionTextEvaluator<T> model_;
};

using EvaluatorTrainer = BasicEvaluatorTrainer<float>;

}  // namespace samor::model
// ---- end samor/training/evaluator_trainer.hpp ----
// ---- end samor/training.hpp ----
// ---- end samor/model.hpp ----
// ---- begin samor/api.hpp ----
// The library API: clips and rigs (read, write, render), the tokenizer (encode, decode,
// transfer, compose) and the generator (text to motion, part editing), each an owning
// object with the shortest honest path. Everything below it stays available in its
// namespace (samor::model, samor::data, samor::io, ...).

// ---- begin samor/api/clip.hpp ----
// Clip and Rig: motion and skeletons as a user holds them. A Clip is a BVH file's skeleton
// and motion as read (file units, file frame rate), with where it came from and a caption; the
// model-side view (canonical frame, (T, J, 13) features, part slots, graph) is made from it on
// demand at a model's frame rate and kept. A Rig is a skeleton that receives motion: a file's
// skeleton with its frames (they fix its up axis and scale), or a skeleton alone in its rest
// pose.
//
//   auto dog = samor::read_clip("dog.bvh");                 // strict; {.lenient = true} to opt in
//   auto human = samor::read_rig("human.bvh");
//   samor::write_bvh("dog_again.bvh", dog);                 // atomic: the old file or the new one

#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>


namespace samor {

/// How BVH files are read: strict by default (a file that disagrees with itself is refused
/// with FILE:LINE), or lenient (what can be read is read; each oddity becomes a warning).
/// Every samor command and the training loader read through this one policy.
struct ReadOptions {
  bool lenient = false;
  std::function<void(const std::string&)> on_warning;  // each warning as it is found (default: kept in Clip::warnings only)

  io::BvhOptions bvh() const {
    io::BvhOptions o;
    o.strict = !lenient;
    return o;
  }
};

/// A motion clip as read: skeleton and motion in file units, immutable once made. Copies share
/// the data (a Clip is cheap to pass by value or to make a Rig of).
class Clip {
 public:
  Clip() : d_(std::make_shared<Data>()) {}
  Clip(Skeleton skeleton, Motion motion, std::string source = {}, std::string caption = {}, std::vector<std::string> warnings = {})
      : d_(std::make_shared<Data>()) {
    skeleton.validate();
    if (motion.data.extents()[1] != skeleton.channel_count())
      throw shape_error("samor::Clip: motion has " + std::to_string(motion.data.extents()[1]) + " channels, the skeleton " +
                        std::to_string(skeleton.channel_count()));
    if (!(motion.frame_time > 0)) throw error("samor::Clip: frame time must be > 0");
    d_->skeleton = std::move(skeleton);
    d_->motion = std::move(motion);
    d_->source = std::move(source);
    d_->caption = std::move(caption);
    d_->warnings = std::move(warnings);
  }

  const Skeleton& skeleton() const noexcept { return d_->skeleton; }
  const Motion& motion() const noexcept { return d_->motion; }
  const std::string& source() const noexcept { return d_->source; }
  const std::string& caption() const noexcept { return d_->caption; }
  const std::vector<std::string>& warnings() const noexcept { return d_->warnings; }
  index_t frames() const noexcept { return d_->motion.frames(); }
  index_t joints() const noexcept { return d_->skeleton.joint_count(); }
  double fps() const noexcept { return d_->motion.fps(); }
  double seconds() const noexcept { return static_cast<double>(frames()) * d_->motion.frame_time; }

  /// World positions (T, J, 3) of the joints, file units.
  Tensor<double, dynamic_shape<3>> positions() const { return forward_kinematics(d_->skeleton, d_->motion).positions; }

  /// The clip as a model reads it at `fps` (canonical frame, (T, J, 13) features, part slots,
  /// graph, names): made once per frame rate and shared by copies of this Clip.
  const data::MotionClip& at(double fps) const {
    std::lock_guard lock(d_->mutex);
    for (const auto& [rate, clip] : d_->views)
      if (rate == fps) return *clip;
    if (frames() < 1) throw error("samor::Clip: " + name() + " has no frames");
    d_->views.emplace_back(fps, std::make_unique<data::MotionClip>(data::make_clip(d_->skeleton, d_->motion, d_->source, d_->caption, fps)));
    return *d_->views.back().second;
  }

  /// The source, or "a clip" when it has none (for messages).
  std::string name() const { return d_->source.empty() ? std::string("a clip") : d_->source; }

 private:
  struct Data {
    Skeleton skeleton;
    Motion motion;
    std::string source, caption;
    std::vector<std::string> warnings;
    std::mutex mutex;  // guards views
    std::vector<std::pair<double, std::unique_ptr<data::MotionClip>>> views;  // at(fps), per frame rate
  };
  std::shared_ptr<Data> d_;
};

/// Reads a BVH file as a Clip; the caption comes from the file name ("dog_trot.bvh" -> "dog
/// trot"). Throws samor::parse_error (FILE:LINE: what was expected) or samor::io_error.
inline Clip read_clip(const std::filesystem::path& path, const ReadOptions& options = {}) {
  io::BvhData d = io::read_bvh(path, options.bvh());
  if (options.on_warning)
    for (const auto& w : d.warnings) options.on_warning(w);
  return Clip(std::move(d.skeleton), std::move(d.motion), path.string(), data::caption_from_path(path.filename()), std::move(d.warnings));
}

/// A skeleton that receives motion (a decoding target). Made from a clip (its frames fix the
/// canonical frame: up axis, scale, floor) or from a skeleton alone (one frame, the rest pose).
class Rig {
 public:
  Rig() = default;
  Rig(Clip clip) : clip_(std::move(clip)) {}  // NOLINT: any clip is a rig
  explicit Rig(const Skeleton& skeleton, std::string source = {})
      : clip_(skeleton, rest_motion(skeleton), std::move(source)) {}

  const Clip& clip() const noexcept { return clip_; }
  const Skeleton& skeleton() const noexcept { return clip_.skeleton(); }
  index_t joints() const noexcept { return clip_.joints(); }
  const data::MotionClip& at(double fps) const { return clip_.at(fps); }

  /// One frame of the rest pose: no rotation, and position channels at their joint's OFFSET
  /// (they replace it), so that forward kinematics gives rest_positions(sk).
  static Motion rest_motion(const Skeleton& sk) {
    sk.validate();
    Motion m;
    m.frame_time = 1.0 / 30.0;
    m.data = Tensor<double, dynamic_shape<2>>({1, sk.channel_count()});
    const auto first = sk.channel_offsets();
    for (index_t j = 0; j < sk.joint_count(); ++j) {
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      for (std::size_t c = 0; c < ch.size(); ++c)
        if (!is_rotation(ch[c]))
          m.data(0, first[static_cast<std::size_t>(j)] + static_cast<index_t>(c)) =
              sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(channel_axis(ch[c]))];
    }
    return m;
  }

 private:
  Clip clip_;
};

/// Reads a BVH file as a rig (its skeleton and its frames).
inline Rig read_rig(const std::filesystem::path& path, const ReadOptions& options = {}) { return Rig(read_clip(path, options)); }

/// Writes a clip as BVH, atomically (the old file or the new one, never half of it), with the
/// root's OFFSET zeroed where its position channels set it (io::portable_skeleton: readers
/// that add OFFSET to position channels, such as three.js, play it as samor and Blender do).
inline void write_bvh(const std::filesystem::path& path, const Clip& clip, int precision = 9) {
  io::write_file_atomically(path, io::format_bvh(io::portable_skeleton(clip.skeleton()), clip.motion(), precision));
}

/// A PNG strip of evenly spaced frames of the clip.
inline io::Image render_strip(const Clip& clip, const io::RenderOptions& options = {}) {
  return io::render_strip(clip.skeleton(), forward_kinematics(clip.skeleton(), clip.motion()), options);
}

}  // namespace samor
// ---- end samor/api/clip.hpp ----
// ---- begin samor/api/model_files.hpp ----
// Where a model is: a checkpoint file, a training run directory (its checkpoint.safetensors),
// or a model folder (tokenizer.safetensors and generator.safetensors, as models/samor-small);
// and the folder of the model that ships with samor.

#include <cstdlib>
#include <filesystem>
#include <string>
#include <system_error>


namespace samor {

/// The model file `path` names: the file itself, or in a directory its training checkpoint
/// (a run directory) or else its shipped form `shipped_name`.
inline std::filesystem::path model_file_of(const std::filesystem::path& path, const char* shipped_name = "tokenizer.safetensors") {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(path, ec)) return path;
  if (fs::exists(path / "checkpoint.safetensors", ec) || !fs::exists(path / shipped_name, ec)) return path / "checkpoint.safetensors";
  return path / shipped_name;
}

/// The folder of the shipped model: $SAMOR_MODEL_DIR, else SAMOR_SHIPPED_MODEL_DIR when the
/// program was built with it (the samor tool and tests are: models/samor-small of the source
/// tree), else empty.
inline std::filesystem::path shipped_model_dir() {
  if (const char* e = std::getenv("SAMOR_MODEL_DIR"); e && *e) return e;
#ifdef SAMOR_SHIPPED_MODEL_DIR
  return SAMOR_SHIPPED_MODEL_DIR;
#else
  return {};
#endif
}

/// The shipped model's `shipped_name` file; throws when there is none.
inline std::filesystem::path shipped_model_file(const char* shipped_name = "tokenizer.safetensors") {
  const auto dir = shipped_model_dir();
  const auto p = dir / shipped_name;
  std::error_code ec;
  if (dir.empty() || !std::filesystem::is_regular_file(p, ec))
    throw io_error("samor: no shipped model at '" + p.string() + "' (set SAMOR_MODEL_DIR to a folder holding " + shipped_name +
                   ", or name a model)");
  return p;
}

}  // namespace samor
// ---- end samor/api/model_files.hpp ----
// ---- begin samor/api/tokenizer.hpp ----
// Tokenizer: a trained part tokenizer with its normalization, owned, behind the shortest
// honest path from a clip to tokens and back. Tokens are K part tokens of Q residual layers per
// step of `downsample` frames, whatever the skeleton; decoding them on another rig is
// cross-topology transfer. This is what `samor reconstruct`, `transfer` and `compose` run.
//
//   auto tok = samor::Tokenizer::load("models/samor-small");     // file, run or model folder
//   samor::Tokens codes = tok.encode(samor::read_clip("dog.bvh"));  // (S, K, Q)
//   samor::write_bvh("dog_on_human.bvh", tok.decode(codes, samor::read_rig("human.bvh")));

#include <algorithm>
#include <filesystem>
#include <memory>
#include <set>
#include <string>
#include <utility>


namespace samor {

/// A clip's tokens and what decoding them needs.
struct Tokens {
  Tensor<index_t, dynamic_shape<3>> codes;  // (S, tokens, Q): tokens = K part tokens (J of the source for per-joint models)
  index_t frames = 0;                       // frames they stand for at `fps`; decode gives this many (<= S downsample)
  double fps = 0;                           // the tokenizer's frame rate
  std::string caption;                      // of the clip they came from, or the text they were generated from
  std::shared_ptr<const Clip> source;       // per-joint models only: the clip encoded (they decode with its skeleton)

  index_t steps() const noexcept { return codes.extents()[0]; }
  index_t tokens() const noexcept { return codes.extents()[1]; }
  index_t layers() const noexcept { return codes.extents()[2]; }
  double seconds() const noexcept { return fps > 0 ? static_cast<double>(frames) / fps : 0.0; }
};

/// How decoded positions become BVH channels of the target skeleton.
struct DecodeOptions {
  // The model reconstructs positions; its 6D rotations are less accurate than IK from them.
  IkOptions ik{.use_rotations = false};
};

class Tokenizer {
 public:
  /// Loads a tokenizer: a checkpoint, a training run directory or a model folder; an empty path
  /// loads the shipped model (shipped_model_dir()).
  static Tokenizer load(const std::filesystem::path& path = {}) {
    const auto file = path.empty() ? shipped_model_file("tokenizer.safetensors") : model_file_of(path, "tokenizer.safetensors");
    auto loaded = model::load_tokenizer<float>(file);
    return Tokenizer(std::move(loaded.model), std::move(loaded.stats), file);
  }

  /// A tokenizer made in code (e.g. by a trainer): owned from here on.
  Tokenizer(std::unique_ptr<model::PartTokenizer<float>> model, data::FeatureStats stats, std::filesystem::path file = {})
      : model_(std::move(model)), stats_(std::move(stats)), file_(std::move(file)) {
    if (!model_) throw error("samor::Tokenizer: no model");
    codec_ = std::make_unique<model::ClipCodec<float>>(*model_, stats_);
  }

  const model::TokenizerConfig& config() const noexcept { return model_->config(); }
  double fps() const noexcept { return static_cast<double>(model_->config().fps); }
  /// Frames per token step.
  index_t downsample() const noexcept { return model_->config().downsample; }
  /// Part tokens per step (0: one token per joint of the source).
  index_t parts() const noexcept { return model_->config().parts; }
  const std::filesystem::path& file() const noexcept { return file_; }
  model::PartTokenizer<float>& model() noexcept { return *model_; }
  const data::FeatureStats& stats() const noexcept { return stats_; }
  model::ClipCodec<float>& codec() noexcept { return *codec_; }

  /// The clip's tokens over all its frames (windows of the model's length, stitched).
  Tokens encode(const Clip& clip) {
    const auto& c = clip.at(fps());
    Tokens t;
    t.codes = codec_->encode_steps(c);
    t.frames = c.frames();
    t.fps = fps();
    t.caption = clip.caption();
    if (config().per_joint_tokens()) t.source = std::make_shared<const Clip>(clip);  // only they decode with it
    return t;
  }

  /// Denormalized features (frames, J, 13) of the tokens decoded on `rig`'s skeleton (canonical
  /// frame of the rig).
  Tensor<float, dynamic_shape<3>> decode_features(const Tokens& tokens, const Rig& rig) {
    check(tokens);
    const data::MotionClip* source = nullptr;  // part tokens decode without their source
    if (config().per_joint_tokens()) {
      if (!tokens.source) throw error("samor::Tokenizer::decode: per-joint tokens decode only with the clip they came from (Tokens::source)");
      source = &tokens.source->at(fps());
    }
    auto f = codec_->decode_sequence(tokens.codes, rig.at(fps()), source);  // (S ds, J, 13); check(): frames <= S ds
    if (f.extents()[0] == tokens.frames) return f;
    return slice(f, 0, 0, tokens.frames).eval();
  }

  /// The tokens as motion of `rig`'s skeleton, in its file's units and axes (IK from the decoded
  /// positions), at the tokenizer's frame rate.
  Clip decode(const Tokens& tokens, const Rig& rig, const DecodeOptions& options = {}) {
    const auto& target = rig.at(fps());
    const auto decoded = samor::decode_features(decode_features(tokens, rig), target.frame.root_standing);
    Motion m = motion_from_positions(target.skeleton, target.frame, decoded, options.ik);
    return Clip(target.skeleton, std::move(m), {}, tokens.caption);
  }

  /// A clip encoded and decoded on its own skeleton.
  Clip reconstruct(const Clip& clip, const DecodeOptions& options = {}) { return decode(encode(clip), Rig(clip), options); }
  /// A clip's motion on another skeleton.
  Clip transfer(const Clip& clip, const Rig& rig, const DecodeOptions& options = {}) { return decode(encode(clip), rig, options); }

  /// Part composition: the slots in `from_a` (part_slot_from_name) take a's tokens, the other
  /// slots b's, over the steps both have. Needs the 8 part slots.
  Tokens compose(const Tokens& a, const Tokens& b, const std::set<index_t>& from_a) const {
    if (parts() != part_slot_count)
      throw error("samor::Tokenizer::compose: the model has " + std::to_string(parts()) + " part tokens; composition needs the " +
                  std::to_string(part_slot_count) + " slots");
    check(a);
    check(b);
    for (index_t k : from_a)
      if (k < 0 || k >= parts()) throw error("samor::Tokenizer::compose: slot " + std::to_string(k) + " out of range");
    const index_t S = std::min(a.steps(), b.steps()), K = a.tokens(), Q = a.layers();
    Tokens out;
    out.codes = Tensor<index_t, dynamic_shape<3>>({S, K, Q});
    for (index_t t = 0; t < S; ++t)
      for (index_t k = 0; k < K; ++k)
        for (index_t q = 0; q < Q; ++q) out.codes(t, k, q) = from_a.count(k) ? a.codes(t, k, q) : b.codes(t, k, q);
    out.frames = std::min(a.frames, b.frames);
    out.fps = fps();
    out.caption = b.caption;
    return out;
  }

 private:
  void check(const Tokens& t) const {
    const auto& cfg = config();
    if (t.codes.extents()[0] < 1) throw error("samor::Tokenizer: the tokens hold no steps");
    if (t.fps != fps())
      throw error("samor::Tokenizer: tokens at " + std::to_string(t.fps) + " fps, the tokenizer runs at " + std::to_string(fps()));
    if (cfg.per_joint_tokens() && t.source && t.tokens() != t.source->joints())
      throw shape_error("samor::Tokenizer: tokens " + shape_string(t.codes.extents()) + " for a source of " + std::to_string(t.source->joints()) +
                        " joints");
    if (!cfg.per_joint_tokens() && t.tokens() != cfg.parts)
      throw shape_error("samor::Tokenizer: tokens " + shape_string(t.codes.extents()) + " for a model of " + std::to_string(cfg.parts) + " parts");
    if (t.layers() != cfg.rvq_layers)
      throw shape_error("samor::Tokenizer: tokens " + shape_string(t.codes.extents()) + " for a model of " + std::to_string(cfg.rvq_layers) +
                        " residual layers");
    for (index_t i = 0; i < t.codes.size(); ++i)
      if (t.codes.data()[i] < 0 || t.codes.data()[i] >= cfg.codebook_size)
        throw error("samor::Tokenizer: code " + std::to_string(t.codes.data()[i]) + " outside the codebook of " +
                    std::to_string(cfg.codebook_size));
    if (t.frames < 1 || t.frames > t.steps() * cfg.downsample)
      throw error("samor::Tokenizer: " + std::to_string(t.frames) + " frames for " + std::to_string(t.steps()) + " steps of " +
                  std::to_string(cfg.downsample));
  }

  std::unique_ptr<model::PartTokenizer<float>> model_;
  data::FeatureStats stats_;
  std::filesystem::path file_;
  std::unique_ptr<model::ClipCodec<float>> codec_;
};

}  // namespace samor
// ---- end samor/api/tokenizer.hpp ----
// ---- begin samor/api/generator.hpp ----
// Generator: a trained MaskGIT generator with the tokenizer it was trained on and the text it
// reads, owned: text to motion on any rig, and part-wise editing of a clip's tokens. This is
// what `samor generate` and `samor edit` run.
//
//   auto gen = samor::Generator::load("models/samor-small");   // its tokenizer comes along
//   auto rig = samor::read_rig("dog.bvh");
//   auto tokens = gen.generate("a dog trots forward", rig, 4.0);
//   samor::write_bvh("trot.bvh", gen.tokenizer().decode(tokens, rig));

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <filesystem>
#include <limits>
#include <memory>
#include <set>
#include <string>
#include <utility>


namespace samor {

/// Where a generator's parts come from when they are not the ones its checkpoint records.
struct GeneratorFiles {
  std::filesystem::path tokenizer;   // default: the tokenizer the generator records (relative to its folder)
  std::filesystem::path text_table;  // default: the text table it records (generators with precomputed text vectors)
};

/// What an edit regenerated.
struct EditResult {
  Tokens tokens;                                 // the edited tokens (S, K, Q)
  Tensor<std::uint8_t, dynamic_shape<2>> mask;   // (S, K): 1 where tokens were regenerated
  index_t first_step = 0, end_step = 0;          // the steps [first, end) edited
};

class Generator {
 public:
  /// Loads a generator (checkpoint, training run directory or model folder; empty: the
  /// shipped model) and the tokenizer whose codes it generates. A generator records its
  /// tokenizer's identity (model::tokenizer_identity); another tokenizer is refused, since its
  /// codebook would decode these codes into nonsense.
  static Generator load(const std::filesystem::path& path = {}, const GeneratorFiles& files = {}) {
    namespace fs = std::filesystem;
    const fs::path file = path.empty() ? shipped_model_file("generator.safetensors") : model_file_of(path, "generator.safetensors");
    auto lg = model::load_generator<float>(file);
    // The tokenizer.
    fs::path tok_file;
    if (!files.tokenizer.empty()) {
      tok_file = model_file_of(files.tokenizer, "tokenizer.safetensors");
    } else {
      const auto it = lg.metadata.find("generator.tokenizer");
      if (it == lg.metadata.end())
        throw error("samor::Generator: " + file.string() + " does not record its tokenizer; name one (GeneratorFiles::tokenizer, --tokenizer)");
      const fs::path recorded(it->second);
      tok_file = recorded.is_relative() ? file.parent_path() / recorded : recorded;
    }
    if (const auto id = lg.metadata.find("generator.tokenizer_id"); id != lg.metadata.end()) {
      const std::string found = model::tokenizer_identity(tok_file);
      if (found != id->second)
        throw error("samor::Generator: " + file.string() + " was trained on the codes of tokenizer " + id->second + "; " + tok_file.string() +
                    " is tokenizer " + found + " (name the tokenizer it was trained on)");
    }
    Tokenizer tok = Tokenizer::load(tok_file);
    const auto& g = lg.model->config();
    if (tok.parts() != g.parts || tok.config().rvq_layers != g.rvq_layers || tok.config().codebook_size != g.codebook_size)
      throw error("samor::Generator: the generator's tokens (K " + std::to_string(g.parts) + ", Q " + std::to_string(g.rvq_layers) + ", " +
                  std::to_string(g.codebook_size) + " codes) do not match the tokenizer's (K " + std::to_string(tok.parts()) + ", Q " +
                  std::to_string(tok.config().rvq_layers) + ", " + std::to_string(tok.config().codebook_size) + " codes)");
    // The text it reads: its own encoder, or a table of precomputed vectors.
    model::TextEmbeddingTable table;
    if (g.builtin_text()) {
      if (!files.text_table.empty())
        throw error("samor::Generator: " + file.string() + " reads text with its built-in encoder; the text table " + files.text_table.string() +
                    " (GeneratorFiles::text_table, --text-embeddings) does not apply to it");
    } else {
      fs::path t = files.text_table;
      if (t.empty()) {
        const auto it = lg.metadata.find("generator.text_table");
        if (it == lg.metadata.end())
          throw error("samor::Generator: " + file.string() + " reads precomputed text vectors; name the table (GeneratorFiles::text_table, --text-embeddings)");
        t = it->second;
      }
      table = model::TextEmbeddingTable::load(t);
    }
    return Generator(std::move(lg), std::move(tok), std::move(table), file);
  }

  Tokenizer& tokenizer() noexcept { return tokenizer_; }
  const model::GeneratorConfig& config() const noexcept { return model_->config(); }
  model::MaskGenerator<float>& model() noexcept { return *model_; }
  const std::filesystem::path& file() const noexcept { return file_; }
  const std::map<std::string, std::string>& metadata() const noexcept { return metadata_; }

  /// Token steps for `seconds` of motion (at least one).
  index_t steps_for(double seconds) const {
    const double steps = seconds * tokenizer_.fps() / static_cast<double>(tokenizer_.downsample());
    if (!std::isfinite(seconds) || !(seconds > 0) || steps * static_cast<double>(tokenizer_.downsample()) > static_cast<double>(max_resampled_frames))
      throw error("samor::Generator: the length must be a finite number of seconds > 0 and at most " +
                  std::to_string(max_resampled_frames) + " frames");
    return std::max<index_t>(1, static_cast<index_t>(std::lround(steps)));
  }

  /// Tokens of `seconds` of motion for `text` on `rig`.
  Tokens generate(const std::string& text, const Rig& rig, double seconds, const model::GenerationOptions& options = {}) {
    options.validate();
    const index_t S = steps_for(seconds);
    const auto cond = condition(text, rig);
    Tokens t;
    t.codes = model::generate_codes(*model_, cond, S, options);
    t.frames = S * tokenizer_.downsample();
    t.fps = tokenizer_.fps();
    t.caption = text;
    return t;
  }

  /// Regenerates the tokens of the part `slots` (part_slot_from_name) over the seconds
  /// [from, to) (to < 0: to the end) for `text` on `rig`; every other token stays as it was.
  EditResult edit(const Tokens& tokens, const Rig& rig, const std::string& text, const std::set<index_t>& slots, double from = 0,
                  double to = -1, const model::GenerationOptions& options = {}) {
    options.validate();
    const index_t S = tokens.steps(), K = config().parts, ds = tokenizer_.downsample();
    if (tokens.tokens() != K || tokens.layers() != config().rvq_layers)
      throw shape_error("samor::Generator::edit: tokens " + shape_string(tokens.codes.extents()) + " for a generator of K " +
                        std::to_string(K) + ", Q " + std::to_string(config().rvq_layers));
    if (slots.empty()) throw error("samor::Generator::edit: no part slot to regenerate");
    for (index_t k : slots)
      if (k < 0 || k >= K) throw error("samor::Generator::edit: slot " + std::to_string(k) + " is not among the generator's " + std::to_string(K) + " parts");
    if (!std::isfinite(from) || !std::isfinite(to)) throw error("samor::Generator::edit: the time range must be finite");
    const double fps = tokenizer_.fps();
    EditResult r;
    r.first_step = std::max<index_t>(0, static_cast<index_t>(std::floor(from * fps / static_cast<double>(ds))));
    r.end_step = to < 0 ? S : std::min<index_t>(S, static_cast<index_t>(std::ceil(to * fps / static_cast<double>(ds))));
    if (r.end_step <= r.first_step)
      throw error("samor::Generator::edit: the time range " + seconds_text(from) + " .. " + seconds_text(to) + " s holds no token step of the " +
                  seconds_text(static_cast<double>(S * ds) / fps) + " s clip");
    r.mask = model::part_edit_mask(S, K, slots, r.first_step, r.end_step);
    const auto cond = condition(text, rig);
    r.tokens = tokens;
    r.tokens.codes = model::generate_codes(*model_, cond, S, options, &tokens.codes, &r.mask);
    r.tokens.caption = text;
    return r;
  }

  /// The text and skeleton conditions of one request.
  model::GenerationCondition condition(const std::string& text, const Rig& rig) { return condition(text, rig.at(tokenizer_.fps())); }
  /// The same for a clip made at the tokenizer's frame rate (a zoo or training clip).
  model::GenerationCondition condition(const std::string& text, const data::MotionClip& rig) {
    Tensor<float, dynamic_shape<2>> vector;  // (1, E) precomputed, or empty for the built-in encoder
    if (!config().builtin_text()) vector = table_.lookup({text});
    return model::make_condition(*model_, text, vector, model::skeleton_inputs({&rig}));
  }

 private:
  static std::string seconds_text(double s) {
    char b[32];
    std::snprintf(b, sizeof b, "%.2f", s);
    return b;
  }
  Generator(model::LoadedGenerator<float> lg, Tokenizer tok, model::TextEmbeddingTable table, std::filesystem::path file)
      : model_(std::move(lg.model)), metadata_(std::move(lg.metadata)), tokenizer_(std::move(tok)), table_(std::move(table)),
        file_(std::move(file)) {}

  std::unique_ptr<model::MaskGenerator<float>> model_;
  std::map<std::string, std::string> metadata_;
  Tokenizer tokenizer_;
  model::TextEmbeddingTable table_;
  std::filesystem::path file_;
};

}  // namespace samor
// ---- end samor/api/generator.hpp ----
// ---- begin samor/api/view.hpp ----
// Clips on a motion viewer page (io/view_page.hpp): each brought into the canonical frame (Y up,
// extent 1, on the floor, facing where the rig faces), its joints coloured by part slot.
//
//   samor::write_view("walk.html", {samor::read_clip("walk.bvh"), tok.reconstruct(clip)});

#include <filesystem>
#include <string>
#include <vector>


namespace samor {

/// The clip as the viewer draws it (canonical positions at the clip's own frame rate).
inline io::ViewClip view_clip(const Clip& clip, std::string name = {}) {
  if (clip.frames() < 1) throw error("samor::view_clip: " + clip.name() + " has no frames to show");
  const double fps = clip.fps() > 0 ? clip.fps() : 30.0;
  StandingPose standing;
  const CanonicalClip c = canonicalize_rig(clip.skeleton(), clip.motion(), fps, RigFacing::rig_left, &standing);
  io::ViewClip v;
  v.name = name.empty() ? clip.name() : std::move(name);
  v.positions = c.positions;
  v.parents.assign(clip.skeleton().parents.begin(), clip.skeleton().parents.end());
  v.joint_names = clip.skeleton().names;
  for (PartSlot s : part_slots(c, standing).hard) v.slots.push_back(static_cast<int>(s));
  v.fps = fps;
  return v;
}

/// Writes a viewer page of the clips (named by their sources unless `names` says otherwise).
inline void write_view(const std::filesystem::path& path, const std::vector<Clip>& clips, const io::ViewOptions& options = {},
                       const std::vector<std::string>& names = {}) {
  std::vector<io::ViewClip> v;
  for (std::size_t i = 0; i < clips.size(); ++i) v.push_back(view_clip(clips[i], i < names.size() ? names[i] : std::string()));
  io::write_view_page(path, v, options);
}

}  // namespace samor
// ---- end samor/api/view.hpp ----
// ---- end samor/api.hpp ----
// ---- end samor/samor.hpp ----
