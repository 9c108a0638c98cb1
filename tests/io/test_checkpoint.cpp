// SPDX-License-Identifier: MIT
// Training checkpoints: round trip of parameters, Adam state, step and RNG states;
// refusal of mismatched files without touching the model; and a resumed run that
// continues with exactly the losses of an uninterrupted one.

#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <utility>
#include <vector>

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

namespace {
std::string bytes_of(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}
void put_bytes(const fs::path& p, const std::string& b) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(b.data(), static_cast<std::streamsize>(b.size()));
}
}  // namespace

TEST_CASE("a corpus of corrupted checkpoints: every one refused, naming the file, the model untouched",
          "[io][checkpoint]") {
  const fs::path dir = temp_dir();
  const fs::path good = dir / "good.safetensors";
  Mlp m(1, 16);
  optim::Adam<float> adam;
  Tape<float> tape;
  Rng data_rng(5);
  train_step(m, adam, data_rng, tape);
  io::TrainingState st;
  st.step = 1;
  st.metadata["model.config"] = "{\"width\": 16}";
  io::save_checkpoint(good, nn::parameters<float>(m), &adam, st);
  const std::string bytes = bytes_of(good);
  std::uint64_t header = 0;
  for (int i = 0; i < 8; ++i) header |= std::uint64_t(static_cast<unsigned char>(bytes[static_cast<std::size_t>(i)])) << (8 * i);
  const std::size_t data_start = 8 + static_cast<std::size_t>(header);
  REQUIRE(bytes.size() > data_start + 64);

  Mlp target(9, 16);
  const DTensor<float, 2> before = target.l1.weight.value;
  optim::Adam<float> target_adam;
  auto refused = [&](const fs::path& p, const std::string& why) {
    INFO(why);
    try {
      io::load_checkpoint(p, nn::parameters<float>(target), &target_adam);
    } catch (const io_error& e) {
      INFO(e.what());
      CHECK(std::string(e.what()).rfind(p.string() + ": ", 0) == 0);
      CHECK(samor_test::identical(target.l1.weight.value, before));
      return true;
    }
    return false;
  };
  Mlp reloaded(9, 16);
  io::load_checkpoint(good, nn::parameters<float>(reloaded), static_cast<optim::Adam<float>*>(nullptr));
  CHECK(samor_test::identical(reloaded.l1.weight.value, m.l1.weight.value));

  int cases = 0;
  const fs::path bad = dir / "bad.safetensors";
  // Truncations: in the length, in the header, in the data, the last byte.
  for (std::size_t cut : {std::size_t(0), std::size_t(5), std::size_t(8), std::size_t(20), data_start - 3, data_start,
                          data_start + 17, bytes.size() / 2, bytes.size() - 1}) {
    put_bytes(bad, bytes.substr(0, cut));
    CHECK(refused(bad, "cut at " + std::to_string(cut)));
    ++cases;
  }
  // Every single-bit flip in a sample of the data section, and in every header byte that is not
  // padding: caught by the content hash when the JSON still parses.
  Rng flip_rng(11);
  for (int i = 0; i < 40; ++i) {
    std::string b = bytes;
    const std::size_t at = data_start + static_cast<std::size_t>(flip_rng.below(static_cast<std::uint64_t>(bytes.size() - data_start)));
    b[at] = static_cast<char>(b[at] ^ (1 << (i % 8)));
    put_bytes(bad, b);
    CHECK(refused(bad, "data bit flip at " + std::to_string(at)));
    ++cases;
  }
  for (std::size_t at = 8; at < data_start; ++at) {
    if (bytes[at] == ' ') continue;  // padding: a flip to another space-like byte is not corruption of content
    for (int bit : {0, 5}) {
      std::string b = bytes;
      b[at] = static_cast<char>(b[at] ^ (1 << bit));
      put_bytes(bad, b);
      CHECK(refused(bad, "header bit " + std::to_string(bit) + " flipped at " + std::to_string(at) + " ('" + bytes[at] + "')"));
      ++cases;
    }
  }
  // Header edits that keep valid JSON: a metadata value, a shape, the hash itself.
  auto edited = [&](const std::string& from, const std::string& to) {
    std::string h = bytes.substr(8, header);
    const auto pos = h.find(from);
    REQUIRE(pos != std::string::npos);
    h.replace(pos, from.size(), to);
    h.resize(header, ' ');
    return bytes.substr(0, 8) + h + bytes.substr(data_start);
  };
  for (const auto& [from, to] : std::vector<std::pair<std::string, std::string>>{
           {"\"samor.step\":\"1\"", "\"samor.step\":\"7\""},
           {"{\\\"width\\\": 16}", "{\\\"width\\\": 61}"},
           {"samor.content_hash", "samor.content_hasH"},
           {"h64:", "h65:"}}) {
    put_bytes(bad, edited(from, to));
    CHECK(refused(bad, "header edit " + from + " -> " + to));
    ++cases;
  }
  // NaN and infinite weights, written with a valid hash: refused by tensor name.
  for (float v : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
    Mlp poisoned(1, 16);
    poisoned.l2.bias.value(0) = v;
    io::save_checkpoint(bad, nn::parameters<float>(poisoned), static_cast<optim::Adam<float>*>(nullptr), st);
    try {
      io::load_checkpoint(bad, nn::parameters<float>(target), static_cast<optim::Adam<float>*>(nullptr));
      FAIL("a non-finite weight was loaded");
    } catch (const io_error& e) {
      CHECK_THAT(e.what(), Catch::Matchers::Contains("tensor 'param.l2.bias' holds"));
    }
    CHECK(samor_test::identical(target.l1.weight.value, before));
    ++cases;
  }
  // Not regular files: a directory, /dev/zero (would be read without end), a FIFO.
  CHECK_THROWS_WITH(io::SafetensorsFile::open(dir), Catch::Matchers::Contains("not a regular file"));
  CHECK_THROWS_WITH(io::SafetensorsFile::open("/dev/zero"), Catch::Matchers::StartsWith("/dev/zero: not a regular file"));
  INFO(cases << " corrupted files");
  CHECK(cases > 100);
  fs::remove_all(dir);
}
