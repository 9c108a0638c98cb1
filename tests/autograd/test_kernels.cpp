// SPDX-License-Identifier: MIT
// The fused ops' kernels called without a tape (samor::kernels): on tensors they give what a
// naive double loop gives, and what the differentiable op gives (which runs the same kernels,
// so the gradient checks cover their backward halves).

#include <cmath>
#include <limits>

#include "catch.hpp"

#include <samor/autograd.hpp>

using namespace samor;

namespace {

template <std::size_t R>
Tensor<double, dynamic_shape<R>> random_tensor(const extents_t<R>& e, std::uint64_t seed) {
  Tensor<double, dynamic_shape<R>> t(e);
  Rng rng(seed);
  fill_normal(t, rng);
  return t;
}

template <class A, class B>
double max_difference(const A& a, const B& b) {
  REQUIRE(a.size() == b.size());
  double m = 0;
  for (index_t i = 0; i < a.size(); ++i) m = std::max(m, std::abs(static_cast<double>(a.data()[i]) - static_cast<double>(b.data()[i])));
  return m;
}

}  // namespace

TEST_CASE("kernels: layer norm without a tape", "[autograd][kernels]") {
  const auto x = random_tensor<3>({2, 3, 7}, 1);
  const auto gamma = random_tensor<1>({7}, 2), beta = random_tensor<1>({7}, 3);
  const auto y = kernels::layer_norm(x, gamma, beta, 1e-5);
  CHECK(y.extents() == x.extents());
  // Naive: per row, mean and biased variance.
  Tensor<double, dynamic_shape<3>> ref(x.extents());
  for (index_t a = 0; a < 2; ++a)
    for (index_t b = 0; b < 3; ++b) {
      double m = 0, v = 0;
      for (index_t j = 0; j < 7; ++j) m += x(a, b, j) / 7;
      for (index_t j = 0; j < 7; ++j) v += (x(a, b, j) - m) * (x(a, b, j) - m) / 7;
      for (index_t j = 0; j < 7; ++j) ref(a, b, j) = (x(a, b, j) - m) / std::sqrt(v + 1e-5) * gamma(j) + beta(j);
    }
  CHECK(max_difference(y, ref) < 1e-12);
  Tape<double> tape;
  Parameter<double, 1> g({7}), b({7});
  g.value = gamma;
  b.value = beta;
  const auto op = layer_norm(tape.input(x), tape.parameter(g), tape.parameter(b), 1e-5);
  CHECK(max_difference(y, op.value()) == 0);
  CHECK_THROWS_AS(kernels::layer_norm(x, random_tensor<1>({6}, 4), beta), shape_error);
}

TEST_CASE("kernels: attention without a tape, with a grouped bias and padded keys", "[autograd][kernels]") {
  const index_t B = 4, H = 2, Lq = 3, Lk = 5, dh = 4, dv = 3, G = 2;
  const auto q = random_tensor<4>({B, H, Lq, dh}, 5), k = random_tensor<4>({B, H, Lk, dh}, 6);
  const auto v = random_tensor<4>({B, H, Lk, dv}, 7), bias = random_tensor<4>({G, H, Lq, Lk}, 8);
  Tensor<std::uint8_t, dynamic_shape<2>> mask({B, Lk});
  mask(0, 4) = 1;
  mask(1, 0) = mask(1, 2) = 1;
  for (index_t j = 0; j < Lk; ++j) mask(3, j) = 1;  // every key padded: zero probabilities
  const double scale = 1 / std::sqrt(static_cast<double>(dh));
  const auto p = kernels::attention_probs(q, k, &bias, &mask, scale);
  const auto out = kernels::attention(q, k, v, &bias, &mask);
  Tensor<double, dynamic_shape<4>> ref_p({B, H, Lq, Lk}), ref_o({B, H, Lq, dv});
  for (index_t b = 0; b < B; ++b)
    for (index_t h = 0; h < H; ++h)
      for (index_t i = 0; i < Lq; ++i) {
        double s[Lk], mx = -std::numeric_limits<double>::infinity(), z = 0;
        for (index_t j = 0; j < Lk; ++j) {
          double d = 0;
          for (index_t c = 0; c < dh; ++c) d += q(b, h, i, c) * k(b, h, j, c);
          s[j] = mask(b, j) ? -std::numeric_limits<double>::infinity() : d * scale + bias(b / (B / G), h, i, j);
          mx = std::max(mx, s[j]);
        }
        for (index_t j = 0; j < Lk; ++j) z += std::isfinite(mx) ? std::exp(s[j] - mx) : 0;
        for (index_t j = 0; j < Lk; ++j) ref_p(b, h, i, j) = std::isfinite(mx) ? std::exp(s[j] - mx) / z : 0;
        for (index_t c = 0; c < dv; ++c)
          for (index_t j = 0; j < Lk; ++j) ref_o(b, h, i, c) += ref_p(b, h, i, j) * v(b, h, j, c);
      }
  CHECK(max_difference(p, ref_p) < 1e-12);
  CHECK(max_difference(out, ref_o) < 1e-12);
  CHECK(p(3, 1, 2, 0) == 0);
  Tape<double> tape;
  const auto bv = tape.input(bias);
  const auto op = attention(tape.input(q), tape.input(k), tape.input(v), &bv, &mask);
  CHECK(max_difference(out, op.value()) == 0);
  const auto wrong_bias = random_tensor<4>({3, H, Lq, Lk}, 9);  // 3 groups do not divide 4 items
  CHECK_THROWS_AS(kernels::attention_probs(q, k, &wrong_bias, &mask, scale), shape_error);
}

TEST_CASE("kernels: convolution and transposed convolution without a tape", "[autograd][kernels]") {
  const index_t N = 2, L = 9, Cin = 3, Cout = 4, K = 4, stride = 2, pad = 1;
  const auto x = random_tensor<3>({N, L, Cin}, 10);
  const auto w = random_tensor<3>({Cout, Cin, K}, 11), wt = random_tensor<3>({Cin, Cout, K}, 12);
  const auto bias = random_tensor<1>({Cout}, 13);
  const auto y = kernels::conv1d(x, w, &bias, stride, pad);
  const index_t Lout = (L + 2 * pad - K) / stride + 1;
  REQUIRE(y.extents() == extents_t<3>{N, Lout, Cout});
  Tensor<double, dynamic_shape<3>> ref({N, Lout, Cout});
  for (index_t n = 0; n < N; ++n)
    for (index_t t = 0; t < Lout; ++t)
      for (index_t co = 0; co < Cout; ++co) {
        double acc = bias(co);
        for (index_t ci = 0; ci < Cin; ++ci)
          for (index_t kk = 0; kk < K; ++kk) {
            const index_t s = t * stride + kk - pad;
            if (s >= 0 && s < L) acc += w(co, ci, kk) * x(n, s, ci);
          }
        ref(n, t, co) = acc;
      }
  CHECK(max_difference(y, ref) < 1e-12);
  // Transposed: every input step scatters K weighted copies, stride apart.
  const auto z = kernels::conv_transpose1d(x, wt, &bias, stride, pad);
  const index_t Lt = (L - 1) * stride - 2 * pad + K;
  REQUIRE(z.extents() == extents_t<3>{N, Lt, Cout});
  Tensor<double, dynamic_shape<3>> ref_t({N, Lt, Cout});
  for (index_t n = 0; n < N; ++n)
    for (index_t o = 0; o < Lt; ++o)
      for (index_t co = 0; co < Cout; ++co) ref_t(n, o, co) = bias(co);
  for (index_t n = 0; n < N; ++n)
    for (index_t t = 0; t < L; ++t)
      for (index_t kk = 0; kk < K; ++kk) {
        const index_t o = t * stride + kk - pad;
        if (o < 0 || o >= Lt) continue;
        for (index_t ci = 0; ci < Cin; ++ci)
          for (index_t co = 0; co < Cout; ++co) ref_t(n, o, co) += x(n, t, ci) * wt(ci, co, kk);
      }
  CHECK(max_difference(z, ref_t) < 1e-12);
  Tape<double> tape;
  const auto xv = tape.input(x);
  const auto bv = tape.input(bias);
  CHECK(max_difference(y, conv1d(xv, tape.input(w), &bv, stride, pad).value()) == 0);
  CHECK(max_difference(z, conv_transpose1d(xv, tape.input(wt), &bv, stride, pad).value()) == 0);
  CHECK_THROWS_AS(kernels::conv1d(x, wt, &bias, stride, pad), shape_error);  // Cin disagrees
}

TEST_CASE("kernels: Smooth-L1 and cross-entropy halves", "[autograd][kernels]") {
  const auto a = random_tensor<2>({3, 4}, 14), b = random_tensor<2>({3, 4}, 15);
  double ref = 0;
  for (index_t i = 0; i < a.size(); ++i) {
    const double d = a.data()[i] - b.data()[i];
    ref += std::abs(d) < 0.5 ? 0.5 * d * d / 0.5 : std::abs(d) - 0.25;
  }
  CHECK(kernels::smooth_l1_sum(a.data(), b.data(), a.size(), 0.5) == Approx(ref).epsilon(1e-14));
  Tensor<double, dynamic_shape<2>> ga({3, 4}), gb({3, 4});
  kernels::smooth_l1_backward(a.data(), b.data(), a.size(), 0.5, 2.0, ga.data(), gb.data());
  for (index_t i = 0; i < a.size(); ++i) {
    const double d = a.data()[i] - b.data()[i];
    const double want = 2.0 * (std::abs(d) < 0.5 ? d / 0.5 : (d > 0 ? 1.0 : -1.0));
    CHECK(ga.data()[i] == Approx(want));
    CHECK(gb.data()[i] == Approx(-want));
  }
  // Cross-entropy's gradient rows: softmax minus the target's one-hot, ignored rows untouched.
  const auto logits = random_tensor<2>({3, 4}, 16);
  const Tensor<double, dynamic_shape<2>> logp = log_softmax(logits, 1);
  Tensor<index_t, dynamic_shape<1>> targets({3});
  targets(0) = 2;
  targets(1) = -100;
  targets(2) = 0;
  Tensor<double, dynamic_shape<2>> dl({3, 4});
  kernels::cross_entropy_backward(logp.data(), targets.data(), 3, 4, index_t(-100), 1.0, dl.data());
  for (index_t c = 0; c < 4; ++c) {
    CHECK(dl(1, c) == 0);
    CHECK(dl(0, c) == Approx(std::exp(logp(0, c)) - (c == 2 ? 1.0 : 0.0)));
  }
}
