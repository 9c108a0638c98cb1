// SPDX-License-Identifier: MIT
// Training checkpoints: round trip of parameters, Adam state, step and RNG states;
// refusal of mismatched files without touching the model; and a resumed run that
// continues with exactly the losses of an uninterrupted one.

#include <filesystem>
#include <fstream>

#include "../test_util.hpp"

#include <samor/io/checkpoint.hpp>
#include <samor/nn.hpp>
#include <samor/optim.hpp>

using namespace samor;
namespace fs = std::filesystem;

namespace {

struct Mlp {
  nn::Linear<float> l1, l2;
  explicit Mlp(std::uint64_t seed, index_t hidden = 16) : l1(rng_for(seed), 3, hidden), l2(rng_for(seed + 1), hidden, 1) {}
  static Rng& rng_for(std::uint64_t seed) {
    static thread_local Rng r;
    r.reseed(seed);
    return r;
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    l1.for_each_parameter(nn::join_name(prefix, "l1"), f);
    l2.for_each_parameter(nn::join_name(prefix, "l2"), f);
  }
  Var<float, 2> operator()(Tape<float>& tape, const Var<float, 2>& x) { return l2(tape, gelu(l1(tape, x))); }
};

// One training step on a batch drawn from data_rng; returns the loss.
float train_step(Mlp& m, optim::Adam<float>& adam, Rng& data_rng, Tape<float>& tape) {
  DTensor<float, 2> x({32, 3}), y({32, 1});
  fill_normal(x, data_rng);
  for (index_t i = 0; i < 32; ++i) y(i, 0) = x(i, 0) * x(i, 1) - x(i, 2);
  tape.clear();
  nn::zero_grad(m);
  auto l = mse_loss(m(tape, tape.input(x)), tape.input(y));
  backward(l);
  adam.step(nn::parameters<float>(m));
  return l.item();
}

fs::path temp_dir() {
  const fs::path d = fs::temp_directory_path() / ("samor_ckpt_test_" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d;
}

}  // namespace

TEST_CASE("a resumed run continues with the same losses", "[io][checkpoint]") {
  const fs::path dir = temp_dir();
  const fs::path file = dir / "run.safetensors";
  Tape<float> tape;
  // Uninterrupted: 20 steps.
  Mlp a(1);
  optim::Adam<float> adam_a({.lr = 1e-2});
  Rng data_a(42);
  std::vector<float> straight;
  for (int s = 0; s < 20; ++s) straight.push_back(train_step(a, adam_a, data_a, tape));
  // Interrupted at 10: save, then a fresh process-like start from other weights.
  Mlp b(1);
  optim::Adam<float> adam_b({.lr = 1e-2});
  Rng data_b(42);
  for (int s = 0; s < 10; ++s) CHECK(train_step(b, adam_b, data_b, tape) == straight[static_cast<std::size_t>(s)]);
  io::TrainingState st;
  st.step = 10;
  st.rngs["data"] = data_b.state();
  st.metadata["config"] = "{\"hidden\": 16}";
  io::save_checkpoint(file, nn::parameters<float>(b), &adam_b, st);

  Mlp c(999);  // different initial weights: everything must come from the file
  optim::Adam<float> adam_c({.lr = 1e-2});
  const auto loaded = io::load_checkpoint(file, nn::parameters<float>(c), &adam_c);
  CHECK(loaded.step == 10);
  CHECK(loaded.metadata.at("config") == "{\"hidden\": 16}");
  CHECK(adam_c.steps() == 10);
  Rng data_c(0);
  data_c.set_state(loaded.rngs.at("data"));
  for (int s = 10; s < 20; ++s) CHECK(train_step(c, adam_c, data_c, tape) == straight[static_cast<std::size_t>(s)]);
  fs::remove_all(dir);
}

TEST_CASE("mismatched checkpoints are refused and nothing is loaded", "[io][checkpoint]") {
  const fs::path dir = temp_dir();
  const fs::path file = dir / "small.safetensors";
  Mlp small(1, 16);
  optim::Adam<float> adam;
  io::save_checkpoint(file, nn::parameters<float>(small), &adam, {});
  Mlp wider(2, 32);
  const DTensor<float, 2> before = wider.l1.weight.value;
  try {
    io::load_checkpoint(file, nn::parameters<float>(wider), static_cast<optim::Adam<float>*>(nullptr));
    FAIL("no exception");
  } catch (const io_error& e) {
    const std::string msg = e.what();
    CHECK(msg.find("shape mismatch") != std::string::npos);
    CHECK(msg.find("param.l1.weight") != std::string::npos);
  }
  CHECK(samor_test::identical(wider.l1.weight.value, before));
  // A plain safetensors file without samor metadata is not a checkpoint.
  io::SafetensorsWriter w;
  w.add("x", DTensor<float, 1>({2}));
  w.write(dir / "plain.safetensors");
  CHECK_THROWS_AS(io::load_checkpoint(dir / "plain.safetensors", nn::parameters<float>(small),
                                      static_cast<optim::Adam<float>*>(nullptr)),
                  io_error);
  // Reserved metadata keys are refused on save.
  io::TrainingState bad;
  bad.metadata["samor.step"] = "3";
  CHECK_THROWS_AS(io::save_checkpoint(dir / "bad.safetensors", nn::parameters<float>(small), &adam, bad), samor::error);
  // A truncated checkpoint is refused.
  {
    std::ifstream in(file, std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    std::ofstream out(dir / "cut.safetensors", std::ios::binary);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size() / 2));
  }
  CHECK_THROWS_AS(io::load_checkpoint(dir / "cut.safetensors", nn::parameters<float>(small), &adam), io_error);
  fs::remove_all(dir);
}
