// SPDX-License-Identifier: MIT
// The row kernels of layer norm and attention as the examples compile them (-march=native):
// vector accumulators in a fixed order, the 0 / -inf key-mask row, the softmax tail through
// one padded register. On an AVX-512 machine a float register holds 16 lanes, which the
// portable test builds never run. Forward and backward, in float, against naive loops in
// double, at row widths on both sides of every register and unroll edge.

#include <cmath>
#include <cstdint>
#include <vector>

#include <samor/autograd.hpp>

#include "../test_util.hpp"

using namespace samor;
using samor_test::random_tensor;

namespace {

template <std::size_t R>
Parameter<float, R> random_parameter(const extents_t<R>& e, std::uint64_t seed, double lo = -2.0, double hi = 2.0) {
  Parameter<float, R> p(e);
  p.value = random_tensor<float, R>(e, seed, lo, hi);
  return p;
}

// Widths around 1, 2 and 4 registers of 16 floats (and the 8-lane double and AVX2 widths).
const index_t widths[] = {1, 3, 8, 15, 16, 17, 31, 33, 63, 64, 65, 100, 256, 300};

}  // namespace

TEST_CASE("native layer_norm: rows of every width against a naive loop", "[native][nn]") {
  constexpr double eps = 1e-5;
  std::uint64_t seed = 300;
  for (index_t n : widths) {
    const index_t rows = 7;
    CAPTURE(n);
    auto x = random_parameter<2>({rows, n}, ++seed, -3.0, 5.0);  // not centred: the mean matters
    auto gamma = random_parameter<1>({n}, ++seed, 0.5, 1.5);
    auto beta = random_parameter<1>({n}, ++seed);
    const auto w = random_tensor<float, 2>({rows, n}, ++seed);  // d loss / d y
    Tape<float> tape;
    auto y = layer_norm(tape.parameter(x), tape.parameter(gamma), tape.parameter(beta), static_cast<float>(eps));
    backward(sum(y * tape.constant(w)));

    std::vector<double> dgamma(static_cast<std::size_t>(n)), dbeta(static_cast<std::size_t>(n));
    for (index_t r = 0; r < rows; ++r) {
      double mu = 0, var = 0;
      for (index_t j = 0; j < n; ++j) mu += x.value(r, j);
      mu /= static_cast<double>(n);
      for (index_t j = 0; j < n; ++j) var += (x.value(r, j) - mu) * (x.value(r, j) - mu);
      var /= static_cast<double>(n);
      const double inv = 1.0 / std::sqrt(var + eps);
      double mean_g = 0, mean_gx = 0;  // means of dxhat and dxhat * xhat
      for (index_t j = 0; j < n; ++j) {
        const double xhat = (x.value(r, j) - mu) * inv, g = w(r, j) * gamma.value(j);
        CHECK(samor_test::close(static_cast<double>(y.value()(r, j)), xhat * gamma.value(j) + beta.value(j), 2e-5));
        mean_g += g / static_cast<double>(n);
        mean_gx += g * xhat / static_cast<double>(n);
        dgamma[static_cast<std::size_t>(j)] += w(r, j) * xhat;
        dbeta[static_cast<std::size_t>(j)] += w(r, j);
      }
      for (index_t j = 0; j < n; ++j) {
        const double xhat = (x.value(r, j) - mu) * inv, g = w(r, j) * gamma.value(j);
        const double dx = inv * (g - mean_g - xhat * mean_gx);
        CHECK(samor_test::close(static_cast<double>(x.grad(r, j)), dx, 1e-4));
      }
    }
    for (index_t j = 0; j < n; ++j) {
      CHECK(samor_test::close(static_cast<double>(gamma.grad(j)), dgamma[static_cast<std::size_t>(j)], 1e-4));
      CHECK(samor_test::close(static_cast<double>(beta.grad(j)), dbeta[static_cast<std::size_t>(j)], 1e-4));
    }
  }
}

TEST_CASE("native attention_probs: scale, bias, key mask and softmax rows against a naive loop", "[native][nn]") {
  std::uint64_t seed = 500;
  const index_t B = 2, H = 2, Lq = 3, dh = 5;
  for (index_t Lk : widths) {
    CAPTURE(Lk);
    auto q = random_parameter<4>({B, H, Lq, dh}, ++seed);
    auto k = random_parameter<4>({B, H, Lk, dh}, ++seed);
    auto bias = random_parameter<3>({H, Lq, Lk}, ++seed);
    const auto w = random_tensor<float, 4>({B, H, Lq, Lk}, ++seed);  // d loss / d p
    // Batch 0 pads every third key from the second on; batch 1 pads none (a row with no
    // padding and a row with some both run).
    Tensor<std::uint8_t, dynamic_shape<2>> mask({B, Lk});
    for (index_t j = 1; j < Lk; j += 3) mask(0, j) = 1;
    const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
    Tape<float> tape;
    auto Bv = tape.parameter(bias);
    auto p = attention_probs(tape.parameter(q), tape.parameter(k), &Bv, &mask, scale);
    backward(sum(p * tape.constant(w)));

    // Naive: s = scale q k^T + bias (masked keys -inf), p = softmax(s), dS = p (w - sum p w).
    std::vector<double> dq(static_cast<std::size_t>(B * H * Lq * dh)), dk(static_cast<std::size_t>(B * H * Lk * dh)),
        dbias(static_cast<std::size_t>(H * Lq * Lk));
    for (index_t b = 0; b < B; ++b)
      for (index_t h = 0; h < H; ++h)
        for (index_t i = 0; i < Lq; ++i) {
          std::vector<double> s(static_cast<std::size_t>(Lk)), pr(static_cast<std::size_t>(Lk));
          double mx = -INFINITY;
          for (index_t j = 0; j < Lk; ++j) {
            double dot = 0;
            for (index_t c = 0; c < dh; ++c) dot += static_cast<double>(q.value(b, h, i, c)) * k.value(b, h, j, c);
            s[static_cast<std::size_t>(j)] = mask(b, j) ? -INFINITY : scale * dot + bias.value(h, i, j);
            mx = std::max(mx, s[static_cast<std::size_t>(j)]);
          }
          double z = 0;
          for (index_t j = 0; j < Lk; ++j) z += std::exp(s[static_cast<std::size_t>(j)] - mx);
          double pw = 0;
          for (index_t j = 0; j < Lk; ++j) {
            pr[static_cast<std::size_t>(j)] = std::exp(s[static_cast<std::size_t>(j)] - mx) / z;
            CHECK(samor_test::close(static_cast<double>(p.value()(b, h, i, j)), pr[static_cast<std::size_t>(j)], 2e-6));
            pw += pr[static_cast<std::size_t>(j)] * w(b, h, i, j);
          }
          for (index_t j = 0; j < Lk; ++j) {
            const double ds = pr[static_cast<std::size_t>(j)] * (w(b, h, i, j) - pw);
            dbias[static_cast<std::size_t>((h * Lq + i) * Lk + j)] += ds;
            for (index_t c = 0; c < dh; ++c) {
              dq[static_cast<std::size_t>(((b * H + h) * Lq + i) * dh + c)] += scale * ds * k.value(b, h, j, c);
              dk[static_cast<std::size_t>(((b * H + h) * Lk + j) * dh + c)] += scale * ds * q.value(b, h, i, c);
            }
          }
        }
    samor_test::for_each_index(q.value.extents(), [&](const extents_t<4>& ix) {
      const auto at = static_cast<std::size_t>(((ix[0] * H + ix[1]) * Lq + ix[2]) * dh + ix[3]);
      CHECK(samor_test::close(static_cast<double>(q.grad(ix[0], ix[1], ix[2], ix[3])), dq[at], 2e-5));
    });
    samor_test::for_each_index(k.value.extents(), [&](const extents_t<4>& ix) {
      const auto at = static_cast<std::size_t>(((ix[0] * H + ix[1]) * Lk + ix[2]) * dh + ix[3]);
      CHECK(samor_test::close(static_cast<double>(k.grad(ix[0], ix[1], ix[2], ix[3])), dk[at], 2e-5));
    });
    samor_test::for_each_index(bias.value.extents(), [&](const extents_t<3>& ix) {
      const auto at = static_cast<std::size_t>((ix[0] * Lq + ix[1]) * Lk + ix[2]);
      CHECK(samor_test::close(static_cast<double>(bias.grad(ix[0], ix[1], ix[2])), dbias[at], 2e-5));
    });
  }
}
