// SPDX-License-Identifier: MIT
#pragma once
// Rng: an explicit, seeded random generator (xoshiro256**, seeded through
// splitmix64) whose state can be saved and restored, and the fills that use it.
// Fills run serially in element order, so they are identical for any thread count.

#include <array>
#include <cmath>
#include <cstdint>
#include <limits>

#include <samor/core/tensor.hpp>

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
