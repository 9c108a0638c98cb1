// SPDX-License-Identifier: MIT
// PyTorch parity: the modules and Adam against references that PyTorch computed
// (tools/make_nn_fixtures.py writes tests/nn/fixtures/<case>.safetensors). Each module case
// loads every parameter and input by name, runs forward on a tape, backpropagates
// loss = sum(output * R) with the stored R, and compares the output and the gradient of every
// parameter and input element-wise, |samor - torch| <= tol max(1, |torch|):
//   float32 against PyTorch's float32 run, tol 1e-5 (2e-5 for the transformer block, see there);
//   float64 against PyTorch's float64 run from the same values, tol 1e-10: this one tells a
//   formula difference (which shows in double too) from float32 rounding (which does not).
// Set SAMOR_PARITY_REPORT=1 to print the worst error of every case.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "../test_util.hpp"

#include <samor/io.hpp>
#include <samor/nn.hpp>
#include <samor/optim.hpp>

using namespace samor;
namespace fs = std::filesystem;

namespace {

constexpr double kTolerance = 1e-5;     // float32 vs torch float32
constexpr double kTolerance64 = 1e-10;  // float64 vs torch float64

io::SafetensorsFile open_fixture(const std::string& name) {
  return io::SafetensorsFile::open(fs::path(SAMOR_TESTS_DIR) / "nn" / "fixtures" / (name + ".safetensors"));
}

index_t count_prefix(const io::SafetensorsFile& f, const std::string& prefix) {
  return std::count_if(f.names().begin(), f.names().end(),
                       [&](const std::string& n) { return n.rfind(prefix, 0) == 0; });
}

/// Stored F32 or F64 tensor `name` as a flat vector of T; its shape must be `shape`.
template <class T>
std::vector<T> read_flat(const io::SafetensorsFile& f, const std::string& name, const std::vector<index_t>& shape) {
  INFO("tensor " << name);
  const auto& info = f.info(name);
  REQUIRE(info.shape == shape);
  REQUIRE((info.dtype == io::dtype::f32 || info.dtype == io::dtype::f64));
  const auto bytes = f.raw(name);
  std::vector<T> out(static_cast<std::size_t>(info.size()));
  auto convert = [&](auto tag) {
    using S = decltype(tag);
    REQUIRE(bytes.size() == out.size() * sizeof(S));
    std::vector<S> raw(out.size());
    std::memcpy(raw.data(), bytes.data(), bytes.size());  // little-endian host (as the writer)
    std::transform(raw.begin(), raw.end(), out.begin(), [](S v) { return static_cast<T>(v); });
  };
  if (info.dtype == io::dtype::f32)
    convert(float{});
  else
    convert(double{});
  return out;
}

template <std::size_t R>
std::vector<index_t> shape_of(const extents_t<R>& e) {
  return std::vector<index_t>(e.begin(), e.end());
}

/// Stored tensor `name` (float32) as a T tensor of rank R.
template <class T, std::size_t R>
DTensor<T, R> read_as(const io::SafetensorsFile& f, const std::string& name) {
  const auto& shape = f.info(name).shape;
  REQUIRE(shape.size() == R);
  extents_t<R> e{};
  std::copy(shape.begin(), shape.end(), e.begin());
  DTensor<T, R> out(e);
  const auto v = read_flat<T>(f, name, shape);
  std::copy(v.begin(), v.end(), out.data());
  return out;
}

/// What a T run compares against, and how closely.
template <class T>
struct Reference {
  std::string prefix;  // "" (torch float32) or "f64." (torch float64)
  double tolerance;
};
template <class T>
Reference<T> reference(double float_tolerance = kTolerance) {
  if constexpr (std::is_same_v<T, float>)
    return {"", float_tolerance};
  else
    return {"f64.", kTolerance64};
}

/// Worst error of one case, for the report.
struct Worst {
  std::string label;
  double error = 0;
  std::string where;
  explicit Worst(std::string l) : label(std::move(l)) {}
  Worst(const Worst&) = delete;
  Worst& operator=(const Worst&) = delete;
  ~Worst() {
    if (std::getenv("SAMOR_PARITY_REPORT"))
      std::cout << "torch parity " << label << ": max error " << error << " (" << where << ")\n";
  }
};

/// Checks actual (product(shape) values, row-major) against stored tensor `name`.
template <class T>
void check_close(const io::SafetensorsFile& f, const std::string& name, const T* actual,
                 const std::vector<index_t>& shape, double tolerance, Worst& worst) {
  const auto expected = read_flat<double>(f, name, shape);
  double err = 0;
  std::size_t at = 0;
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const double a = static_cast<double>(actual[i]), b = expected[i];
    const double e = std::abs(a - b) / std::max(1.0, std::abs(b));
    if (!(e <= err)) {  // NaN sticks
      err = e;
      at = i;
    }
  }
  INFO(worst.label << ": " << name << " element " << at << ": samor " << actual[at] << ", torch " << expected[at]
                   << ", error " << err << ", tolerance " << tolerance);
  CHECK(err <= tolerance);
  if (worst.where.empty() || !(err <= worst.error)) {
    worst.error = err;
    worst.where = name;
  }
}

/// Copies every "param.<name>" into the module; the file must hold exactly its parameters.
template <class T, class M>
void load_parameters(const io::SafetensorsFile& f, M& module) {
  const auto params = nn::parameters<T>(module);
  REQUIRE(count_prefix(f, "param.") == static_cast<index_t>(params.size()));
  for (const auto& p : params) {
    INFO("parameter " << p.name);
    REQUIRE(f.has("param." + p.name));
    const auto v = read_flat<T>(f, "param." + p.name, p.shape);
    std::copy(v.begin(), v.end(), p.value);
    std::fill(p.grad, p.grad + p.size, T(0));
  }
}

/// A differentiable input "input.<name>" as a leaf with its own gradient.
template <class T, std::size_t R>
Parameter<T, R> load_input(const io::SafetensorsFile& f, const std::string& name) {
  Parameter<T, R> p;
  p.value = read_as<T, R>(f, "input." + name);
  p.grad = DTensor<T, R>(p.value.extents());
  return p;
}

template <class T>
struct InputGrad {
  std::string name;
  const T* grad;
  std::vector<index_t> shape;
};
template <class T, std::size_t R>
InputGrad<T> input_grad(const std::string& name, const Parameter<T, R>& p) {
  return {name, p.grad.data(), shape_of(p.grad.extents())};
}

/// loss = sum(y * R), backward, then output and every gradient against the file.
template <class T, class M, std::size_t R>
void finish(const io::SafetensorsFile& f, Tape<T>& tape, const Var<T, R>& y, M& module,
            const std::vector<InputGrad<T>>& inputs, const Reference<T>& ref, Worst& worst) {
  const auto weights = read_as<T, R>(f, "R");
  REQUIRE(weights.extents() == y.extents());
  backward(sum(y * tape.constant(weights)));
  const DTensor<T, R> out = y.value();  // contiguous copy
  check_close(f, ref.prefix + "output", out.data(), shape_of(out.extents()), ref.tolerance, worst);
  const auto params = nn::parameters<T>(module);
  REQUIRE(count_prefix(f, ref.prefix + "grad.param.") == static_cast<index_t>(params.size()));
  for (const auto& p : params)
    check_close(f, ref.prefix + "grad.param." + p.name, p.grad, p.shape, ref.tolerance, worst);
  REQUIRE(count_prefix(f, ref.prefix + "grad.input.") == static_cast<index_t>(inputs.size()));
  for (const auto& in : inputs)
    check_close(f, ref.prefix + "grad.input." + in.name, in.grad, in.shape, ref.tolerance, worst);
}

index_t meta_int(const io::SafetensorsFile& f, const std::string& key) { return std::stoll(f.metadata().at(key)); }
double meta_double(const io::SafetensorsFile& f, const std::string& key) { return std::stod(f.metadata().at(key)); }

template <class T>
std::string label(const std::string& name) {
  return name + (std::is_same_v<T, float> ? " f32" : " f64");
}

// --- the cases, for T = float and T = double ---

template <class T>
void linear_case(const io::SafetensorsFile& f) {
  Worst worst{label<T>("linear")};
  Rng rng(1);
  nn::Linear<T> m(rng, meta_int(f, "in_features"), meta_int(f, "out_features"));
  load_parameters<T>(f, m);
  auto x = load_input<T, 3>(f, "x");  // (3, 4, 7)
  Tape<T> tape;
  auto y = m(tape, tape.parameter(x));
  finish(f, tape, y, m, {input_grad("x", x)}, reference<T>(), worst);
}

template <class T>
void layer_norm_case(const io::SafetensorsFile& f) {
  Worst worst{label<T>("layer_norm")};
  nn::LayerNorm<T> m(meta_int(f, "d"), static_cast<T>(meta_double(f, "eps")));
  load_parameters<T>(f, m);
  auto x = load_input<T, 2>(f, "x");  // (4, 6)
  Tape<T> tape;
  auto y = m(tape, tape.parameter(x));
  finish(f, tape, y, m, {input_grad("x", x)}, reference<T>(), worst);
}

template <class T>
void mha_self_case(const io::SafetensorsFile& f) {
  Worst worst{label<T>("mha_self")};
  Rng rng(2);
  nn::MultiHeadAttention<T> m(rng, {.d_model = meta_int(f, "d_model"), .heads = meta_int(f, "heads")});
  load_parameters<T>(f, m);
  auto x = load_input<T, 3>(f, "x");        // (B, L, d)
  auto bias = load_input<T, 3>(f, "bias");  // (H, L, L), additive per head
  const auto mask = f.read<std::uint8_t, 2>("mask.key_padding_mask");  // (B, L), 1 = padded
  Tape<T> tape;
  auto b = tape.parameter(bias);
  auto y = m(tape, tape.parameter(x), &b, &mask);
  finish(f, tape, y, m, {input_grad("x", x), input_grad("bias", bias)}, reference<T>(), worst);
}

template <class T>
void mha_cross_case(const io::SafetensorsFile& f) {
  Worst worst{label<T>("mha_cross")};
  Rng rng(3);
  nn::MultiHeadAttention<T> m(rng, {.d_model = meta_int(f, "d_model"), .heads = meta_int(f, "heads")});
  load_parameters<T>(f, m);
  auto query = load_input<T, 3>(f, "query");    // (B, Lq, d)
  auto memory = load_input<T, 3>(f, "memory");  // (B, Lk, d)
  auto bias = load_input<T, 3>(f, "bias");      // (H, Lq, Lk)
  const auto mask = f.read<std::uint8_t, 2>("mask.key_padding_mask");  // (B, Lk)
  Tape<T> tape;
  auto b = tape.parameter(bias);
  auto y = m.cross(tape, tape.parameter(query), tape.parameter(memory), &b, &mask);
  finish(f, tape, y, m, {input_grad("query", query), input_grad("memory", memory), input_grad("bias", bias)},
         reference<T>(), worst);
}

template <class T>
void transformer_block_case(const io::SafetensorsFile& f) {
  Worst worst{label<T>("transformer_block")};
  Rng rng(4);
  nn::TransformerBlock<T> m(
      rng, {.d_model = meta_int(f, "d_model"), .heads = meta_int(f, "heads"), .ff_mult = meta_int(f, "ff_mult")});
  load_parameters<T>(f, m);
  auto x = load_input<T, 3>(f, "x");        // (B, L, d)
  auto bias = load_input<T, 3>(f, "bias");  // (H, L, L)
  const auto mask = f.read<std::uint8_t, 2>("mask.key_padding_mask");
  Tape<T> tape;
  auto b = tape.parameter(bias);
  auto y = m(tape, tape.parameter(x), &b, &mask, /*training=*/false);
  // float32: 2e-5. The chained stages (two LayerNorms, attention, GELU MLP, two residuals)
  // accumulate float32 rounding: against PyTorch's float64 run of this case, PyTorch's float32
  // run is off by up to 7.9e-6 and samor's float32 by ~1e-5 (9.8e-6 to 1.1e-5 depending on the
  // GEMM's accumulation order; both worst on attn.in_proj_weight), so the two float32 runs
  // differ by up to ~1.5e-5. The float64 check holds samor to 1e-10 on the same case (it is
  // 4e-14 off), which a formula difference would fail.
  finish(f, tape, y, m, {input_grad("x", x), input_grad("bias", bias)}, reference<T>(2e-5), worst);
}

template <class T, template <class> class Conv>
void conv_case(const io::SafetensorsFile& f, const std::string& name) {
  Worst worst{label<T>(name)};
  Rng rng(5);
  Conv<T> m(rng, meta_int(f, "cin"), meta_int(f, "cout"), meta_int(f, "kernel"), meta_int(f, "stride"),
            meta_int(f, "padding"));
  load_parameters<T>(f, m);
  auto x = load_input<T, 3>(f, "x");  // (N, L, Cin), channels-last
  Tape<T> tape;
  auto y = m(tape, tape.parameter(x));  // (N, Lout, Cout)
  finish(f, tape, y, m, {input_grad("x", x)}, reference<T>(), worst);
}

}  // namespace

TEST_CASE("torch parity: Linear", "[nn][torch]") {
  const auto f = open_fixture("linear");
  SECTION("float32") { linear_case<float>(f); }
  SECTION("float64") { linear_case<double>(f); }
}

TEST_CASE("torch parity: LayerNorm", "[nn][torch]") {
  const auto f = open_fixture("layer_norm");
  SECTION("float32") { layer_norm_case<float>(f); }
  SECTION("float64") { layer_norm_case<double>(f); }
}

TEST_CASE("torch parity: MultiHeadAttention, self-attention with bias and key padding mask", "[nn][torch]") {
  const auto f = open_fixture("mha_self");
  SECTION("float32") { mha_self_case<float>(f); }
  SECTION("float64") { mha_self_case<double>(f); }
}

TEST_CASE("torch parity: MultiHeadAttention, cross-attention with bias and key padding mask", "[nn][torch]") {
  const auto f = open_fixture("mha_cross");
  SECTION("float32") { mha_cross_case<float>(f); }
  SECTION("float64") { mha_cross_case<double>(f); }
}

TEST_CASE("torch parity: pre-LayerNorm TransformerBlock with bias and key padding mask", "[nn][torch]") {
  const auto f = open_fixture("transformer_block");
  SECTION("float32") { transformer_block_case<float>(f); }
  SECTION("float64") { transformer_block_case<double>(f); }
}

TEST_CASE("torch parity: Conv1d and ConvTranspose1d (channels-last)", "[nn][torch]") {
  const auto conv = open_fixture("conv1d");
  const auto deconv = open_fixture("conv_transpose1d");
  SECTION("Conv1d float32") { conv_case<float, nn::Conv1d>(conv, "conv1d"); }
  SECTION("Conv1d float64") { conv_case<double, nn::Conv1d>(conv, "conv1d"); }
  SECTION("ConvTranspose1d float32") { conv_case<float, nn::ConvTranspose1d>(deconv, "conv_transpose1d"); }
  SECTION("ConvTranspose1d float64") { conv_case<double, nn::ConvTranspose1d>(deconv, "conv_transpose1d"); }
}

TEST_CASE("torch parity: Adam and AdamW, two steps", "[nn][torch][optim]") {
  for (const std::string name : {"adam", "adamw"}) {
    DYNAMIC_SECTION(name) {
      const auto f = open_fixture(name);
      Worst worst{name};
      const optim::AdamOptions o{.lr = meta_double(f, "lr"),
                                 .beta1 = meta_double(f, "beta1"),
                                 .beta2 = meta_double(f, "beta2"),
                                 .eps = meta_double(f, "eps"),
                                 .weight_decay = meta_double(f, "weight_decay"),
                                 .decoupled_weight_decay = f.metadata().at("decoupled_weight_decay") == "true"};
      CHECK(o.decoupled_weight_decay == (name == "adamw"));
      Parameter<float, 2> p;
      p.value = f.read<float, 2>("param.p");
      const auto e = p.value.extents();
      std::vector<nn::ParamRef<float>> refs(1);
      refs[0] = {"p", p.value.data(), nullptr, shape_of(e), p.value.size()};
      optim::Adam<float> opt(o);
      for (int step = 1; step <= 2; ++step) {
        p.grad = f.read<float, 2>("grad.step" + std::to_string(step));
        refs[0].grad = p.grad.data();
        opt.step(refs);
        check_close(f, "after.step" + std::to_string(step), p.value.data(), shape_of(e), kTolerance, worst);
      }
      CHECK(opt.steps() == 2);
    }
  }
}
