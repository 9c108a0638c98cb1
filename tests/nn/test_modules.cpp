// SPDX-License-Identifier: MIT
// Modules: parameter names and order, static and dynamic widths, gradient checks of
// the composite modules in double, and toy tasks that an MLP and a tiny transformer
// must learn (the loss must fall below what an untrained model can reach).

#include <cmath>

#include "../autograd/gradcheck.hpp"

#include <samor/nn.hpp>
#include <samor/optim.hpp>

using namespace samor;
using samor_test::gradcheck;
using samor_test::weighted_sum;

namespace {
// Every parameter of a module as FlatParams for gradcheck.
template <class M>
std::vector<samor_test::FlatParam> flat_all(M& m) {
  std::vector<samor_test::FlatParam> out;
  for (const auto& p : nn::parameters<double>(m)) out.push_back({p.name, p.value, p.grad, p.size});
  return out;
}
}  // namespace

TEST_CASE("parameters are listed by name in a fixed order", "[nn]") {
  Rng rng(1);
  nn::TransformerBlock<float> block(rng, {.d_model = 16, .heads = 4, .ff_mult = 2});
  std::vector<std::string> names;
  for (const auto& p : nn::parameters<float>(block, "encoder.blocks.2")) names.push_back(p.name);
  const std::vector<std::string> expect = {
      "encoder.blocks.2.ln1.weight",          "encoder.blocks.2.ln1.bias",
      "encoder.blocks.2.attn.in_proj_weight", "encoder.blocks.2.attn.in_proj_bias",
      "encoder.blocks.2.attn.out_proj.weight", "encoder.blocks.2.attn.out_proj.bias",
      "encoder.blocks.2.ln2.weight",          "encoder.blocks.2.ln2.bias",
      "encoder.blocks.2.ff1.weight",          "encoder.blocks.2.ff1.bias",
      "encoder.blocks.2.ff2.weight",          "encoder.blocks.2.ff2.bias"};
  CHECK(names == expect);
  // 2 LN (2*16 each) + in_proj (48*16 + 48) + out_proj (16*16 + 16) + ff (16*32 + 32 + 32*16 + 16)
  CHECK(nn::parameter_count<float>(block) == 64 + 816 + 272 + 544 + 528);
}

TEST_CASE("static and dynamic widths: one implementation", "[nn]") {
  Rng r1(5), r2(5);
  nn::Linear<float, 6, 3> fixed(r1);
  nn::Linear<float> dyn(r2, 6, 3);
  CHECK(samor_test::identical(fixed.weight.value, dyn.weight.value));
  Tape<float> tape;
  auto x = tape.constant(samor_test::random_tensor<float, 2>({4, 6}, 3));
  auto a = fixed(tape, x), b = dyn(tape, x);
  CHECK(samor_test::identical(a.value(), b.value()));
  CHECK_THROWS_AS((nn::Linear<float, 6, 3>(r1, 5, 3)), shape_error);
  CHECK_THROWS_AS((nn::Linear<float>(r1)), shape_error);  // dynamic widths must be given
  auto wrong = tape.constant(samor_test::random_tensor<float, 2>({4, 5}, 3));
  CHECK_THROWS_AS(dyn(tape, wrong), shape_error);
  // Static widths chain at compile time.
  Rng r3(2);
  nn::Sequential net(nn::Linear<float, 6, 8>(r3), nn::Lambda{[](const auto& v) { return gelu(v); }},
                     nn::Linear<float, 8, 2>(r3));
  auto y = net(tape, x);
  CHECK(y.extents() == extents_t<2>{4, 2});
  CHECK(nn::parameters<float>(net)[2].name == "2.weight");
}

TEST_CASE("gradient checks of the composite modules", "[nn][gradcheck]") {
  Tape<double> tape;
  Rng rng(11);
  SECTION("multi-head self- and cross-attention with bias and mask") {
    nn::MultiHeadAttention<double> mha(rng, {.d_model = 8, .heads = 2});
    auto x = samor_test::random_param<3>({2, 3, 8}, 1);
    auto mem = samor_test::random_param<3>({2, 4, 8}, 2);
    auto bias = samor_test::random_param<3>({2, 3, 3}, 3);
    auto cbias = samor_test::random_param<3>({2, 3, 4}, 4);
    Tensor<std::uint8_t, dynamic_shape<2>> mask({2, 3}), cmask({2, 4});
    mask(1, 2) = 1;
    cmask(0, 0) = 1;
    auto params = flat_all(mha);
    params.push_back(samor_test::flat("x", x));
    params.push_back(samor_test::flat("mem", mem));
    params.push_back(samor_test::flat("bias", bias));
    params.push_back(samor_test::flat("cbias", cbias));
    gradcheck(tape, [&] {
      auto X = tape.parameter(x);
      auto M = tape.parameter(mem);
      auto B = tape.parameter(bias);
      auto CB = tape.parameter(cbias);
      Var<double, 4> probs;
      auto s = mha(tape, X, &B, &mask);
      auto c = mha.cross(tape, X, M, &CB, &cmask, &probs);
      return weighted_sum(s, 1) + weighted_sum(c, 2) + weighted_sum(probs, 3);
    }, params);
  }
  SECTION("pre-LayerNorm transformer block") {
    nn::TransformerBlock<double> block(rng, {.d_model = 8, .heads = 2, .ff_mult = 2});
    auto x = samor_test::random_param<3>({2, 3, 8}, 5);
    auto params = flat_all(block);
    params.push_back(samor_test::flat("x", x));
    gradcheck(tape, [&] { return weighted_sum(block(tape, tape.parameter(x))); }, params);
  }
  SECTION("conv modules and embedding") {
    nn::Conv1d<double> conv(rng, 3, 4, 4, 2, 1);
    nn::ConvTranspose1d<double> deconv(rng, 4, 3, 4, 2, 1);
    nn::Embedding<double> emb(rng, 5, 3);
    const DTensor<index_t, 1> ids({4}, {4, 0, 4, 2});
    auto x = samor_test::random_param<3>({2, 8, 3}, 6);
    auto params = flat_all(conv);
    for (auto& p : flat_all(deconv)) params.push_back(p);
    for (auto& p : flat_all(emb)) params.push_back(p);
    params.push_back(samor_test::flat("x", x));
    gradcheck(tape, [&] {
      auto y = deconv(tape, conv(tape, tape.parameter(x)));  // (2, 8, 3) again
      REQUIRE(y.extents() == extents_t<3>{2, 8, 3});
      return weighted_sum(y, 1) + weighted_sum(emb(tape, ids), 2);
    }, params);
  }
}

TEST_CASE("an MLP learns a nonlinear regression", "[nn][train][long]") {
  Rng rng(3);
  nn::Sequential net(nn::Linear<float>(rng, 2, 32), nn::Lambda{[](const auto& v) { return tanh(v); }},
                     nn::Linear<float>(rng, 32, 32), nn::Lambda{[](const auto& v) { return gelu(v); }},
                     nn::Linear<float>(rng, 32, 1));
  DTensor<float, 2> x({256, 2}), y({256, 1});
  fill_uniform(x, rng, -2.0, 2.0);
  for (index_t i = 0; i < 256; ++i) y(i, 0) = std::sin(2.0f * x(i, 0)) * std::cos(x(i, 1));  // needs hidden units
  Tape<float> tape;
  auto params = nn::parameters<float>(net);
  optim::Adam<float> adam({.lr = 1e-2});
  auto loss_now = [&] {
    tape.clear();
    return mse_loss(net(tape, tape.input(x)), tape.input(y));
  };
  const float initial = loss_now().item();
  float last = initial;
  for (int step = 0; step < 400; ++step) {
    nn::zero_grad(net);
    auto l = loss_now();
    backward(l);
    adam.step(params);
    last = l.item();
  }
  // The best constant predictor has the variance of y (about 0.2); the net must beat it by far.
  DTensor<float, 2> centered = y - mean(y);
  const float variance = mean(square(centered));
  INFO("initial " << initial << " final " << last << " variance " << variance);
  CHECK(last < 0.1f * variance);
}

namespace {
// Token and position embeddings, two blocks, a final norm and a classifier head.
struct ReverseModel {
  static constexpr index_t V = 6, L = 6, D = 32;
  nn::Embedding<float> tok, pos;
  nn::TransformerBlock<float> b1, b2;
  nn::LayerNorm<float> ln;
  nn::Linear<float> head;
  explicit ReverseModel(Rng& rng)
      : tok(rng, V, D), pos(rng, L, D), b1(rng, {.d_model = D, .heads = 4, .ff_mult = 2}),
        b2(rng, {.d_model = D, .heads = 4, .ff_mult = 2}), ln(D), head(rng, D, V) {}
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    tok.for_each_parameter(nn::join_name(prefix, "tok"), f);
    pos.for_each_parameter(nn::join_name(prefix, "pos"), f);
    b1.for_each_parameter(nn::join_name(prefix, "b1"), f);
    b2.for_each_parameter(nn::join_name(prefix, "b2"), f);
    ln.for_each_parameter(nn::join_name(prefix, "ln"), f);
    head.for_each_parameter(nn::join_name(prefix, "head"), f);
  }
  // ids (N * L) -> logits (N * L, V)
  Var<float, 2> operator()(Tape<float>& tape, const DTensor<index_t, 1>& ids, const DTensor<index_t, 1>& positions,
                           index_t N) {
    auto h = reshape(tok(tape, ids) + pos(tape, positions), extents_t<3>{N, L, D});
    h = b2(tape, b1(tape, h));
    return reshape(head(tape, ln(tape, h)), extents_t<2>{N * L, V});
  }
};
}  // namespace

TEST_CASE("a tiny transformer learns to reverse sequences", "[nn][train][long]") {
  // Tokens 0..V-1, length L; target at position i is the input at L-1-i. Without
  // attention across positions this is impossible (loss stays near log V).
  constexpr index_t V = ReverseModel::V, L = ReverseModel::L, N = 64;
  Rng rng(7);
  ReverseModel model(rng);
  auto params = nn::parameters<float>(model);
  optim::Adam<float> adam({.lr = 3e-3});
  Tape<float> tape;
  DTensor<index_t, 1> positions({N * L});
  for (index_t i = 0; i < N * L; ++i) positions(i) = i % L;
  float loss = 0;
  for (int step = 0; step < 300; ++step) {
    DTensor<index_t, 1> ids({N * L}), target({N * L});
    for (index_t n = 0; n < N; ++n)
      for (index_t i = 0; i < L; ++i) ids(n * L + i) = static_cast<index_t>(rng.below(V));
    for (index_t n = 0; n < N; ++n)
      for (index_t i = 0; i < L; ++i) target(n * L + i) = ids(n * L + (L - 1 - i));
    tape.clear();
    nn::zero_grad(model);
    auto l = cross_entropy(model(tape, ids, positions, N), target);
    backward(l);
    optim::clip_grad_norm(params, 1.0);
    adam.step(params);
    loss = l.item();
  }
  INFO("final loss " << loss << " vs chance " << std::log(float(V)));
  CHECK(loss < 0.15f * std::log(float(V)));
}
