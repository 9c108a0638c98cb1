// SPDX-License-Identifier: MIT
#pragma once
// AlignedBuffer: the owning, 64-byte aligned element storage behind Tensor.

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
/// handing it back to the system (glibc: the mmap threshold at its 32 MiB maximum and no
/// heap trimming). Steps that allocate and free the same large temporaries then stop paying
/// for fresh zeroed pages (measured: about 30% of a tokenizer training step on this
/// machine). Process-wide, so the library never calls it itself; a no-op elsewhere.
inline void retain_freed_memory() noexcept {
#if defined(__GLIBC__)
  mallopt(M_MMAP_THRESHOLD, 32 * 1024 * 1024);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
#endif
}

/// Alignment of every tensor allocation, in bytes (a cache line, an AVX-512 register).
inline constexpr std::size_t tensor_alignment = 64;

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
    const std::size_t bytes =
        ((sizeof(T) * static_cast<std::size_t>(n) + tensor_alignment - 1) / tensor_alignment) *
        tensor_alignment;
    data_ = static_cast<T*>(::operator new(bytes, std::align_val_t(tensor_alignment)));
    if (zero) std::memset(static_cast<void*>(data_), 0, bytes);
    size_ = n;
  }
  void release() noexcept {
    if (data_) ::operator delete(data_, std::align_val_t(tensor_alignment));
    data_ = nullptr;
    size_ = 0;
  }

  T* data_ = nullptr;
  index_t size_ = 0;
};

}  // namespace samor
