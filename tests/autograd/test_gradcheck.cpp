// SPDX-License-Identifier: MIT
// Central-difference gradient checks in double for every differentiable op.

#include "gradcheck.hpp"

using namespace samor;
using samor_test::flat;
using samor_test::gradcheck;
using samor_test::random_param;
using samor_test::weighted_sum;

TEST_CASE("gradients of broadcasting arithmetic", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto a = random_param<3>({2, 3, 4}, 1);
  auto b = random_param<2>({3, 1}, 2, 0.5, 2.0);  // broadcast over axes 0 and 2
  auto c = random_param<1>({4}, 3, 0.5, 2.0);
  gradcheck(tape, [&] {
    auto A = tape.parameter(a);
    auto B = tape.parameter(b);
    auto C = tape.parameter(c);
    auto y = (A + B) * C - A / B + C / (A * A + 1.0) - B * 2.0 + 3.0 - (1.0 - A) * 0.5;
    return weighted_sum(y);
  }, {flat("a", a), flat("b", b), flat("c", c)});
}

TEST_CASE("gradients of unary functions", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto a = random_param<2>({3, 5}, 4, -2.0, 2.0);
  auto pos = random_param<2>({3, 5}, 5, 0.2, 3.0);
  gradcheck(tape, [&] {
    auto A = tape.parameter(a);
    auto P = tape.parameter(pos);
    auto y = exp(A) + log(P) + sqrt(P) + square(A) + tanh(A) + sigmoid(A) + gelu(A) + gelu_tanh(A) + sin(A) +
             cos(A) - A + relu(A * 3.0);
    return weighted_sum(y);
  }, {flat("a", a), flat("pos", pos)});
}

TEST_CASE("gradients through views and joins", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto a = random_param<3>({2, 3, 4}, 6);
  auto b = random_param<3>({2, 3, 2}, 7);
  const DTensor<index_t, 1> idx({5}, {2, 0, 2, 1, 2});
  gradcheck(tape, [&] {
    auto A = tape.parameter(a);
    auto B = tape.parameter(b);
    auto t = transpose(A);                          // (2, 4, 3) strided
    auto p = permute(A, {2, 0, 1});                 // (4, 2, 3)
    auto r = reshape(t, {8, 3});                    // copies the strided view
    auto s = slice(A, 2, 1, 4, 2);                  // (2, 3, 2)
    auto sel = select(A, 1, 2);                     // (2, 4)
    auto u = squeeze(unsqueeze(sel, 1), 1);         // (2, 4)
    auto cat = concat(std::vector<Var<double, 3>>{s, B, s}, 2);  // (2, 3, 6)
    auto e = index_select(A, 1, idx);               // (2, 5, 4): repeated rows accumulate
    return weighted_sum(t, 1) + weighted_sum(p, 2) + weighted_sum(r, 3) + weighted_sum(u, 4) +
           weighted_sum(cat, 5) + weighted_sum(e, 6);
  }, {flat("a", a), flat("b", b)});
}

TEST_CASE("gradients of reductions and softmax", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto a = random_param<3>({2, 3, 5}, 8, -2.0, 2.0);
  gradcheck(tape, [&] {
    auto A = tape.parameter(a);
    return sum(A) * 0.3 + mean(A) + weighted_sum(sum(A, 1), 1) + weighted_sum(mean(A, 2), 2) +
           weighted_sum(softmax(A, 2), 3) + weighted_sum(softmax(A, 0), 4) + weighted_sum(log_softmax(A, 1), 5);
  }, {flat("a", a)});
}

TEST_CASE("gradients of matmul: plain, batched, broadcast, transposed", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto a = random_param<3>({3, 4, 5}, 9);
  auto w = random_param<2>({5, 2}, 10);
  auto b = random_param<3>({3, 5, 6}, 11);
  auto m = random_param<2>({4, 5}, 12);
  auto one = random_param<3>({1, 5, 3}, 13);
  gradcheck(tape, [&] {
    auto A = tape.parameter(a);
    auto W = tape.parameter(w);
    auto B = tape.parameter(b);
    auto M = tape.parameter(m);
    auto O = tape.parameter(one);
    return weighted_sum(matmul(A, W), 1) + weighted_sum(matmul(A, B), 2) + weighted_sum(matmul(M, B), 3) +
           weighted_sum(matmul(A, O), 4) + weighted_sum(matmul(A, transpose(A)), 5) +
           weighted_sum(matmul(transpose(M), M), 6);
  }, {flat("a", a), flat("w", w), flat("b", b), flat("m", m), flat("one", one)});
}

TEST_CASE("gradients of linear and layer_norm", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto x = random_param<3>({2, 3, 6}, 14);
  auto w = random_param<2>({4, 6}, 15);
  auto bias = random_param<1>({4}, 16);
  auto gamma = random_param<1>({6}, 17, 0.5, 1.5);
  auto beta = random_param<1>({6}, 18);
  gradcheck(tape, [&] {
    auto X = tape.parameter(x);
    auto Wv = tape.parameter(w);
    auto Bv = tape.parameter(bias);
    auto G = tape.parameter(gamma);
    auto Be = tape.parameter(beta);
    auto y = linear(X, Wv, Bv);
    auto n = layer_norm(X, G, Be);
    auto nt = layer_norm(transpose(transpose(X)), G, Be);  // through an alias
    return weighted_sum(y, 1) + weighted_sum(n, 2) + weighted_sum(nt, 3);
  }, {flat("x", x), flat("w", w), flat("bias", bias), flat("gamma", gamma), flat("beta", beta)});
}

TEST_CASE("gradients of attention with bias and key padding mask", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto q = random_param<4>({2, 2, 3, 4}, 19);
  auto k = random_param<4>({2, 2, 5, 4}, 20);
  auto v = random_param<4>({2, 2, 5, 3}, 21);
  auto bias = random_param<3>({2, 3, 5}, 22);
  Tensor<std::uint8_t, dynamic_shape<2>> mask({2, 5});
  mask(0, 4) = 1;  // batch 0: last key padded
  mask(1, 1) = 1;
  mask(1, 2) = 1;
  gradcheck(tape, [&] {
    auto Q = tape.parameter(q);
    auto K = tape.parameter(k);
    auto V = tape.parameter(v);
    auto Bi = tape.parameter(bias);
    Var<double, 4> probs;
    auto o = attention(Q, K, V, &Bi, &mask, &probs);
    return weighted_sum(o, 1) + weighted_sum(probs, 2);  // a loss on the probabilities too
  }, {flat("q", q), flat("k", k), flat("v", v), flat("bias", bias)});
  // Padded keys get zero probability.
  tape.clear();
  auto Q = tape.parameter(q);
  auto K = tape.parameter(k);
  auto V = tape.parameter(v);
  Var<double, 4> probs;
  attention(Q, K, V, nullptr, &mask, &probs);
  for (index_t h = 0; h < 2; ++h)
    for (index_t i = 0; i < 3; ++i) {
      CHECK(probs.value()(0, h, i, 4) == 0.0);
      CHECK(probs.value()(1, h, i, 2) == 0.0);
    }
}

TEST_CASE("gradients of the merged-heads value product", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto p = random_param<4>({2, 3, 4, 5}, 71);  // (B, H, Lq, Lk)
  auto v = random_param<4>({2, 3, 5, 2}, 72);  // (B, H, Lk, dv)
  gradcheck(tape, [&] {
    auto P = tape.parameter(p);
    auto V = tape.parameter(v);
    auto vt = transpose(transpose(V));  // through an alias, as attention's strided head views
    return weighted_sum(attention_values_merged(P, vt), 1);
  }, {flat("p", p), flat("v", v)});
  // The same numbers as the product followed by the head permute and reshape, written out.
  tape.clear();
  auto P = tape.parameter(p);
  auto V = tape.parameter(v);
  const auto merged = attention_values_merged(P, V).value().eval();  // (B, Lq, H * dv)
  REQUIRE(merged.extents() == extents_t<3>{2, 4, 6});
  for (index_t b = 0; b < 2; ++b)
    for (index_t h = 0; h < 3; ++h)
      for (index_t i = 0; i < 4; ++i)
        for (index_t c = 0; c < 2; ++c) {
          double ref = 0;
          for (index_t j = 0; j < 5; ++j) ref += p.value(b, h, i, j) * v.value(b, h, j, c);
          CHECK(merged(b, i, h * 2 + c) == Approx(ref).epsilon(1e-13));
        }
  auto wrong = random_param<4>({2, 3, 4, 2}, 73);  // 4 keys against the probabilities' 5
  CHECK_THROWS_AS(attention_values_merged(P, tape.parameter(wrong)), shape_error);
}

TEST_CASE("gradients of attention whose heads are views of one buffer, one node, or overlapping nodes", "[autograd][gradcheck]") {
  // The backward rules take the (b, h) pairs one at a time where they can: q, k and v as
  // column slices of one (B, L, 3 H dh) projection (multi-head attention's views, gradients
  // added into one buffer), q = k = v one node (its pairs' blocks take both products), and q
  // and k overlapping views of one buffer as two nodes (the rules fall back to whole products).
  Tape<double> tape;
  auto x = random_param<3>({2, 5, 12}, 81);  // (B, L, 3 d), d = H dh = 2 x 2
  auto bias = random_param<3>({2, 5, 5}, 82);
  Tensor<std::uint8_t, dynamic_shape<2>> mask({2, 5});
  mask(1, 3) = 1;
  auto heads = [](const Var<double, 3>& t, index_t c0) {  // (B, L, 2 x 2) columns -> (B, H, L, dh)
    return permute(split_axis(slice(t, 2, c0, c0 + 4), 2, 2), extents_t<4>{0, 2, 1, 3});
  };
  gradcheck(tape, [&] {
    auto X = tape.parameter(x);
    auto Bi = tape.parameter(bias);
    Var<double, 4> probs;
    auto o = attention_merged(heads(X, 0), heads(X, 4), heads(X, 8), &Bi, &mask, &probs);
    return weighted_sum(o, 1) + weighted_sum(probs, 2);
  }, {flat("x", x), flat("bias", bias)});
  gradcheck(tape, [&] {
    auto X = tape.parameter(x);
    auto h = heads(X, 0);
    return weighted_sum(attention_merged(h, h, h, static_cast<const Var<double, 3>*>(nullptr)), 3);
  }, {flat("x", x)});
  gradcheck(tape, [&] {
    auto X = tape.parameter(x);
    auto Bi = tape.parameter(bias);
    return weighted_sum(attention_merged(heads(X, 0), heads(X, 2), heads(X, 8), &Bi), 4);  // q, k share columns 2-3
  }, {flat("x", x), flat("bias", bias)});
}

TEST_CASE("gradients of attention with a grouped bias (one per skeleton, shared by its frames)", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto q = random_param<4>({4, 2, 3, 4}, 61);   // 2 clips x 2 frames
  auto k = random_param<4>({4, 2, 3, 4}, 62);
  auto v = random_param<4>({4, 2, 3, 2}, 63);
  auto bias = random_param<4>({2, 2, 3, 3}, 64);  // (G = clips, H, Lq, Lk)
  gradcheck(tape, [&] {
    auto Q = tape.parameter(q);
    auto K = tape.parameter(k);
    auto V = tape.parameter(v);
    auto Bi = tape.parameter(bias);
    return weighted_sum(attention(Q, K, V, &Bi), 1);
  }, {flat("q", q), flat("k", k), flat("v", v), flat("bias", bias)});
  // Item n uses group n / 2: the same as the ungrouped op on each half with that group's bias.
  tape.clear();
  auto Q = tape.parameter(q);
  auto K = tape.parameter(k);
  auto V = tape.parameter(v);
  auto Bi = tape.parameter(bias);
  const auto grouped = attention(Q, K, V, &Bi).value().eval();
  for (index_t g = 0; g < 2; ++g) {
    auto bg = select(Bi, 0, g);  // (H, Lq, Lk)
    const auto part = attention(slice(Q, 0, 2 * g, 2 * g + 2), slice(K, 0, 2 * g, 2 * g + 2),
                                slice(V, 0, 2 * g, 2 * g + 2), &bg).value().eval();
    for (index_t n = 0; n < 2; ++n)
      for (index_t h = 0; h < 2; ++h)
        for (index_t i = 0; i < 3; ++i)
          for (index_t c = 0; c < 2; ++c) CHECK(part(n, h, i, c) == Approx(grouped(2 * g + n, h, i, c)).epsilon(1e-12));
  }
  tape.clear();
  auto bad = random_param<4>({3, 2, 3, 3}, 65);  // 3 groups do not divide 4 items
  auto Bb = tape.parameter(bad);
  CHECK_THROWS_AS(attention(tape.parameter(q), tape.parameter(k), tape.parameter(v), &Bb), shape_error);
}

TEST_CASE("gradients of embedding_bag_mean, empty bags give zeros", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto w = random_param<2>({6, 3}, 66);
  const std::vector<index_t> idx{0, 5, 5, 2, 1, 3, 3, 3};
  const std::vector<index_t> off{0, 3, 3, 5, 8};  // bags {0,5,5}, {}, {2,1}, {3,3,3}
  gradcheck(tape, [&] { return weighted_sum(embedding_bag_mean(tape.parameter(w), idx, off), 1); }, {flat("w", w)});
  tape.clear();
  const auto y = embedding_bag_mean(tape.parameter(w), idx, off).value().eval();
  for (index_t c = 0; c < 3; ++c) {
    CHECK(y(0, c) == Approx((w.value(0, c) + 2 * w.value(5, c)) / 3));
    CHECK(y(1, c) == 0.0);
    CHECK(y(3, c) == Approx(w.value(3, c)));
  }
  CHECK_THROWS_AS(embedding_bag_mean(tape.parameter(w), idx, std::vector<index_t>{0, 3, 2, 8}), shape_error);
  CHECK_THROWS_AS(embedding_bag_mean(tape.parameter(w), std::vector<index_t>{6}, std::vector<index_t>{0, 1}),
                  shape_error);
}

TEST_CASE("gradients of strided, padded conv1d and conv_transpose1d", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto x = random_param<3>({2, 9, 3}, 23);
  auto w = random_param<3>({4, 3, 4}, 24);   // (Cout, Cin, K)
  auto b = random_param<1>({4}, 25);
  auto wt = random_param<3>({3, 2, 4}, 26);  // (Cin, Cout, K)
  auto bt = random_param<1>({2}, 27);
  gradcheck(tape, [&] {
    auto X = tape.parameter(x);
    auto W = tape.parameter(w);
    auto B = tape.parameter(b);
    auto WT = tape.parameter(wt);
    auto BT = tape.parameter(bt);
    auto y = conv1d(X, W, &B, 2, 1);            // (2, 4, 4)
    auto z = conv1d(X, W, nullptr, 1, 0);       // (2, 6, 4)
    auto u = conv_transpose1d(X, WT, &BT, 2, 1);  // (2, 18, 2)
    auto u3 = conv_transpose1d(X, WT, nullptr, 3, 0);
    return weighted_sum(y, 1) + weighted_sum(z, 2) + weighted_sum(u, 3) + weighted_sum(u3, 4);
  }, {flat("x", x), flat("w", w), flat("b", b), flat("wt", wt), flat("bt", bt)});
}

TEST_CASE("gradients of the losses and dropout", "[autograd][gradcheck]") {
  Tape<double> tape;
  auto p = random_param<2>({4, 5}, 28, -3.0, 3.0);
  auto t = random_param<2>({4, 5}, 29, -3.0, 3.0);
  const DTensor<index_t, 1> classes({4}, {2, -100, 0, 4});
  DTensor<double, 2> mask({4, 5});
  mask(0, 1) = 1.0;
  mask(2, 3) = 1.0;
  mask(3, 0) = 0.5;
  gradcheck(tape, [&] {
    auto P = tape.parameter(p);
    auto T = tape.parameter(t);
    Rng rng(7);  // the same dropout mask at every evaluation
    return mse_loss(P, T) + smooth_l1_loss(P, T) + smooth_l1_loss(P, T, 0.3) + cross_entropy(P, classes) +
           masked_mean(square(P), mask) + weighted_sum(dropout(P, 0.4, rng));
  }, {flat("p", p), flat("t", t)});
}

TEST_CASE("losses match their definitions", "[autograd][losses]") {
  Tape<double> tape;
  DTensor<double, 2> logits({2, 3}, {1.0, 2.0, 3.0, 0.5, 0.5, -1.0});
  const DTensor<index_t, 1> y({2}, {2, -100});
  const double ce = cross_entropy(tape.constant(logits), y).item();
  CHECK(samor_test::close(ce, -std::log(std::exp(3.0) / (std::exp(1.0) + std::exp(2.0) + std::exp(3.0))), 1e-12));
  const DTensor<index_t, 1> all_ignored({2}, {-100, -100});
  CHECK(cross_entropy(tape.constant(logits), all_ignored).item() == 0.0);
  const DTensor<index_t, 1> bad({2}, {3, 0});
  CHECK_THROWS_AS(cross_entropy(tape.constant(logits), bad), shape_error);
  DTensor<double, 1> a({3}, {0.0, 0.5, 3.0}), b({3}, {0.0, 0.0, 0.0});
  // smooth L1 (beta 1): 0, 0.125, 2.5
  CHECK(samor_test::close(smooth_l1_loss(tape.constant(a), tape.constant(b)).item(), (0.125 + 2.5) / 3.0, 1e-12));
  Rng rng(3);
  auto x = tape.constant(DTensor<double, 1>({10000}, 1.0));
  const double kept = mean(dropout(x, 0.25, rng)).item();
  CHECK(std::abs(kept - 1.0) < 0.05);  // inverted dropout keeps the mean
  CHECK(dropout(x, 0.25, rng, false).id() == x.id());
  CHECK_THROWS_AS(dropout(x, 1.0, rng), samor::error);
}

TEST_CASE("tape semantics: accumulation, detach, no-grad, errors", "[autograd]") {
  Tape<double> tape;
  Parameter<double, 1> w({3});
  w.value.assign(DTensor<double, 1>({3}, {1.0, 2.0, 3.0}));
  w.zero_grad();
  for (int rep = 0; rep < 2; ++rep) {  // gradients accumulate across backward calls
    tape.clear();
    auto W = tape.parameter(w);
    backward(sum(W * W));
  }
  CHECK(w.grad(2) == 12.0);
  w.zero_grad();
  tape.clear();
  {
    auto W = tape.parameter(w);
    auto d = detach(W * 2.0);
    CHECK_FALSE(d.requires_grad());
    backward(sum(W * d));  // d is a constant: dW = d = 2w
    CHECK(w.grad(1) == 4.0);
  }
  tape.clear();
  {
    NoGrad guard;
    auto W = tape.parameter(w);
    auto y = sum(W * W);
    CHECK_FALSE(y.requires_grad());
    CHECK_THROWS_AS(backward(y), samor::error);
  }
  CHECK(grad_enabled());
  tape.clear();
  auto W = tape.parameter(w);
  Tape<double> other;
  auto V = other.parameter(w);
  CHECK_THROWS_AS(W + V, samor::error);
  auto s = sum(W);
  tape.clear();
  CHECK_THROWS_AS(s.item(), samor::error);  // the node is gone
}

TEST_CASE("a long chain back-propagates without recursion", "[autograd]") {
  Tape<double> tape;
  Parameter<double, 1> w({4});
  w.value.fill(1.0);
  w.zero_grad();
  auto x = tape.parameter(w);
  for (int i = 0; i < 20000; ++i) x = x * 1.0001 + 0.0;  // 40k nodes
  backward(sum(x));
  CHECK(samor_test::close(w.grad(0), std::pow(1.0001, 20000), 1e-9));
}
