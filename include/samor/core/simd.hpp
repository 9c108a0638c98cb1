// SPDX-License-Identifier: MIT
#pragma once
// The SIMD vocabulary of the kernels, on top of xsimd. Only float and double are
// vectorized; other element types take the scalar path. xsimd types never appear
// in public signatures.

#include <cstddef>
#include <type_traits>

#include <xsimd/xsimd.hpp>

#include <samor/core/shape.hpp>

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
