// SPDX-License-Identifier: MIT
#pragma once
// AlignedBuffer: the owning, 64-byte aligned element storage behind Tensor; tensor_memory():
// how many bytes of it are live, and the most that were at once.

#include <atomic>
#include <cstddef>
#include <cstring>
#include <new>
#include <type_traits>
#include <utility>

#include <samor/core/shape.hpp>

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
  // Never trim: a threshold of 1 GiB let glibc hand the heap back after each step of the reference
  // configuration (peak 1.5 GiB) and fault it in again: 52,000 page faults a step, none now.
  mallopt(M_TRIM_THRESHOLD, -1);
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
