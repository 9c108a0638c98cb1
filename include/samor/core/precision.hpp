// SPDX-License-Identifier: MIT
#pragma once
// The precision of float matrix products, process-wide (as torch.set_float32_matmul_precision):
//
//   fp32  the default: float inputs, float accumulation.
//   bf16  float GEMMs round their inputs to bfloat16 (8 significant bits, float's exponent range)
//         and accumulate in float, through AVX512-BF16's dot-product instruction
//         (core/detail/sbgemm_avx512bf16.hpp). Tensors, parameters (the master weights), Adam's
//         moments and every other operation stay float; only what a product reads is rounded.
//         Chosen at run time: on a CPU without AVX512-BF16 (or a compiler without the kernel)
//         the products stay fp32 (bf16_matmul_supported() says which).
//
// The setting is read by every product as it starts (the thread pool's workers too), so change
// it between steps, not during one. Small products (at most 64 x 64 x 16 multiply-adds, such as
// one head's attention scores) run the fp32 small-matrix kernel either way.

#include <atomic>
#include <cstdint>
#include <string>
#include <string_view>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <cpuid.h>
#define SAMOR_HAS_BF16_KERNEL 1
#endif

#include <samor/core/error.hpp>

namespace samor {

enum class MatmulPrecision { fp32, bf16 };

inline std::string_view to_string(MatmulPrecision p) noexcept { return p == MatmulPrecision::bf16 ? "bf16" : "fp32"; }

/// "fp32" or "bf16"; anything else throws, naming what was expected.
inline MatmulPrecision parse_matmul_precision(std::string_view s) {
  if (s == "fp32") return MatmulPrecision::fp32;
  if (s == "bf16") return MatmulPrecision::bf16;
  throw error("samor: unknown matmul precision '" + std::string(s) + "' (expected fp32 or bf16)");
}

namespace detail {
inline std::atomic<MatmulPrecision>& matmul_precision_setting() noexcept {
  static std::atomic<MatmulPrecision> p{MatmulPrecision::fp32};
  return p;
}

// AVX-512 F, BW, VL and BF16 in the CPU, and the OS saving the zmm and mask registers.
inline bool cpu_has_avx512_bf16() noexcept {
#if defined(SAMOR_HAS_BF16_KERNEL)
  unsigned a = 0, b = 0, c = 0, d = 0;
  if (!__get_cpuid(1, &a, &b, &c, &d) || !(c & (1u << 27))) return false;  // OSXSAVE
  std::uint32_t xcr0_lo = 0, xcr0_hi = 0;
  __asm__ volatile("xgetbv" : "=a"(xcr0_lo), "=d"(xcr0_hi) : "c"(0));
  if ((xcr0_lo & 0xE6u) != 0xE6u) return false;  // SSE, AVX, opmask, ZMM_Hi256, Hi16_ZMM state
  if (!__get_cpuid_count(7, 0, &a, &b, &c, &d)) return false;
  const unsigned f = 1u << 16, bw = 1u << 30, vl = 1u << 31;
  if ((b & (f | bw | vl)) != (f | bw | vl)) return false;
  if (a < 1 || !__get_cpuid_count(7, 1, &a, &b, &c, &d)) return false;
  return (a & (1u << 5)) != 0;  // AVX512_BF16
#else
  return false;
#endif
}
}  // namespace detail

/// Whether bf16 products run here (the CPU has AVX512-BF16 and the build has the kernel).
inline bool bf16_matmul_supported() noexcept {
  static const bool yes = detail::cpu_has_avx512_bf16();
  return yes;
}

/// The precision asked for (see the header comment).
inline MatmulPrecision matmul_precision() noexcept {
  return detail::matmul_precision_setting().load(std::memory_order_relaxed);
}

/// The precision products run at now: bf16 only where it was asked for and is supported.
inline MatmulPrecision effective_matmul_precision() noexcept {
  return matmul_precision() == MatmulPrecision::bf16 && bf16_matmul_supported() ? MatmulPrecision::bf16
                                                                                 : MatmulPrecision::fp32;
}

/// Asks for `p` from now on, process-wide.
inline void set_matmul_precision(MatmulPrecision p) noexcept {
  detail::matmul_precision_setting().store(p, std::memory_order_relaxed);
}

/// Sets a precision for a scope and restores the one before when it ends.
class MatmulPrecisionScope {
 public:
  explicit MatmulPrecisionScope(MatmulPrecision p) noexcept : before_(matmul_precision()) { set_matmul_precision(p); }
  ~MatmulPrecisionScope() { set_matmul_precision(before_); }
  MatmulPrecisionScope(const MatmulPrecisionScope&) = delete;
  MatmulPrecisionScope& operator=(const MatmulPrecisionScope&) = delete;

 private:
  MatmulPrecision before_;
};

}  // namespace samor
