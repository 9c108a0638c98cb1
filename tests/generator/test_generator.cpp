// SPDX-License-Identifier: MIT
// The MaskGIT generator: schedule, text encoding, gradients, guidance, sampling, editing,
// learning a toy task, training checkpoints, generation metrics. (The tokenizer's code
// sequences, ClipCodec::encode_sequence / decode_sequence, are tested in tests/model.)

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <numbers>
#include <set>

#include <catch2/catch.hpp>

#include <samor/samor.hpp>

#include "../thread_job.hpp"

using namespace samor;
namespace fs = std::filesystem;

namespace {

const std::vector<data::MotionClip>& rigs() {
  static const std::vector<data::MotionClip> r = [] {
    std::vector<data::MotionClip> out;
    for (const auto& c : data::zoo_clips(4, 11)) out.push_back(model::rig_only(c));
    return out;
  }();
  return r;
}

model::GeneratorConfig toy_config() {
  auto cfg = model::GeneratorConfig::named("tiny");
  cfg.parts = 8;
  cfg.rvq_layers = 2;
  cfg.codebook_size = 16;
  return cfg;
}

// A coded clip whose codes follow a pattern of its caption: code(t, k, q).
model::CodedClip coded(const std::string& caption, index_t steps, const data::MotionClip& rig, int pattern) {
  model::CodedClip c;
  c.caption = caption;
  c.source = "toy/" + caption;
  c.rig = rig;
  c.codes = Tensor<index_t, dynamic_shape<3>>({steps, 8, 2});
  for (index_t t = 0; t < steps; ++t)
    for (index_t k = 0; k < 8; ++k) {
      const index_t base = pattern == 0 ? k : 15 - k;  // every part differs between the captions
      c.codes(t, k, 0) = base;
      c.codes(t, k, 1) = (base * 5 + 1) % 16;
    }
  return c;
}

Tensor<index_t, dynamic_shape<3>> random_codes(index_t S, index_t K, index_t Q, index_t C, std::uint64_t seed) {
  Rng rng(seed);
  Tensor<index_t, dynamic_shape<3>> c({S, K, Q});
  for (index_t i = 0; i < c.size(); ++i) c.data()[i] = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(C)));
  return c;
}

model::GeneratorBatch random_batch(const model::GeneratorConfig& cfg, std::uint64_t seed) {
  std::vector<model::CodedClip> clips;
  const std::vector<std::string> caps = {"a dog trots", "a bird flaps its wings", "the snake slithers left", "a crab scuttles"};
  for (int i = 0; i < 4; ++i) {
    model::CodedClip c;
    c.caption = caps[static_cast<std::size_t>(i)];
    c.rig = rigs()[static_cast<std::size_t>(i)];
    c.codes = random_codes(3 + i, cfg.parts, cfg.rvq_layers, cfg.codebook_size, seed + static_cast<std::uint64_t>(i));
    clips.push_back(std::move(c));
  }
  Rng rng(seed);
  return model::make_generator_batch(clips, {0, 1, 2, 3}, cfg.max_steps, rng, nullptr);
}

}  // namespace

TEST_CASE("generator: the cosine mask schedule", "[generator]") {
  CHECK(model::cosine_mask_ratio(0) == Approx(1));
  CHECK(model::cosine_mask_ratio(1) == Approx(0).margin(1e-12));
  CHECK(model::cosine_mask_ratio(0.5) == Approx(std::cos(std::numbers::pi / 4)));
  CHECK(model::cosine_mask_ratio(-1) == Approx(1));
  for (index_t n : {1, 7, 64, 200}) {
    for (double u : {0.0, 0.1, 0.5, 0.9, 0.999}) {
      const index_t m = model::training_mask_count(n, u);
      CHECK(m >= 1);
      CHECK(m <= n);
      CHECK(m == std::max<index_t>(1, static_cast<index_t>(std::ceil(std::cos(std::numbers::pi / 2 * u) * static_cast<double>(n) - 1e-9))));
    }
    index_t prev = n;
    for (index_t i = 0; i < 10; ++i) {
      const index_t m = model::masked_after_iteration(n, i, 10);
      CHECK(m <= prev);
      CHECK(m < n);  // every iteration decides at least one token at the first
      prev = m;
    }
    CHECK(model::masked_after_iteration(n, 9, 10) == 0);
    CHECK(model::masked_after_iteration(n, 4, 10) ==
          std::min<index_t>(n - 1, static_cast<index_t>(std::floor(std::cos(std::numbers::pi / 4) * static_cast<double>(n)))));
  }
  CHECK_THROWS_AS(model::masked_after_iteration(5, 10, 10), error);
  CHECK_THROWS_AS(model::training_mask_count(0, 0.5), error);
}

TEST_CASE("generator: caption words and their hashed rows", "[generator]") {
  const auto w = model::text_words("A Spider, scuttles-LEFT quickly 2x!");
  CHECK(w == std::vector<std::string>{"a", "spider", "scuttles", "left", "quickly", "2x"});
  CHECK(model::text_words("  ,;  ").empty());
  const auto rows = model::word_rows("dog", 512);
  CHECK(rows.size() == 4);  // the word and the trigrams of "<dog>"
  for (index_t r : rows) {
    CHECK(r >= 1);
    CHECK(r < 512);
  }
  CHECK(model::word_rows("dog", 512) == rows);
  CHECK(model::word_rows("cat", 512) != rows);
}

TEST_CASE("generator: losses are finite, parameters named once, every parameter reached", "[generator]") {
  auto cfg = toy_config();
  model::MaskGenerator<float> g(cfg, 3);
  std::set<std::string> names;
  for (const auto& p : nn::parameters<float>(g)) CHECK(names.insert(p.name).second);
  CHECK(names.count("text.table"));
  CHECK(names.count("base.null_text"));
  CHECK(names.count("residual.layer_embedding"));
  const auto batch = random_batch(cfg, 5);
  CHECK(batch.codes.extents() == extents_t<4>{4, 6, 8, 2});
  CHECK(batch.lengths == std::vector<index_t>{3, 4, 5, 6});
  Tape<float> tape;
  nn::zero_grad(g);
  auto l = g.losses(tape, batch, true);
  CHECK(std::isfinite(l.total.item()));
  CHECK(l.base > 0);
  CHECK(l.residual > 0);
  CHECK(l.contrastive > 0);
  CHECK(l.masked >= 4);
  backward(l.total);
  // The transformers, the text encoder and the retrieval heads all get gradient.
  for (const char* n : {"text.table", "base.blocks.0.attn.in_proj_weight", "residual.head.weight", "base.token_embedding",
                        "retrieval.motion_proj.weight", "skeleton.slots.weight"}) {
    double s = 0;
    for (const auto& p : nn::parameters<float>(g))
      if (p.name == n)
        for (index_t i = 0; i < p.size; ++i) s += std::abs(p.grad[i]);
    INFO(n);
    CHECK(s > 0);
  }
}

TEST_CASE("generator: padded steps do not change the real positions' logits", "[generator]") {
  auto cfg = toy_config();
  model::MaskGenerator<float> g(cfg, 4);
  const auto codes = random_codes(3, 8, 2, 16, 9);
  const auto rig = model::skeleton_inputs({&rigs()[0]});
  NoGrad ng;
  Tape<float> tape;
  auto text = g.text_vectors(tape, {"a dog trots"}, {});
  auto skel = g.skeleton_vectors(tape, rig);
  Tensor<index_t, dynamic_shape<2>> short_tokens({1, 24}), long_tokens({1, 40});
  for (index_t n = 0; n < 24; ++n) short_tokens(0, n) = long_tokens(0, n) = codes(n / 8, n % 8, 0);
  for (index_t n = 24; n < 40; ++n) long_tokens(0, n) = 3;
  Tensor<std::uint8_t, dynamic_shape<2>> pad({1, 40});
  for (index_t n = 24; n < 40; ++n) pad(0, n) = 1;
  const auto a = g.base_logits(tape, short_tokens, 3, text, skel, {}, nullptr, false).value().eval();
  const auto b = g.base_logits(tape, long_tokens, 5, text, skel, {}, &pad, false).value().eval();
  for (index_t i = 0; i < 24; ++i)
    for (index_t c = 0; c < 16; ++c) CHECK(a(i, c) == Approx(b(i, c)).margin(1e-4));
}

// Not in the ASan build: the generator in double is a second instantiation of the whole model
// (a third of this file's -O0 + ASan compile time) for code ASan already runs in float.
#if !defined(__SANITIZE_ADDRESS__)
TEST_CASE("generator: gradients match central differences (double)", "[generator]") {
  auto cfg = toy_config();
  cfg.d_model = 8;
  cfg.heads = 2;
  cfg.embed_dim = 4;
  cfg.text_buckets = 64;
  model::MaskGenerator<double> g(cfg, 8);
  const auto batch = random_batch(cfg, 12);
  const auto state = g.rng().state();
  auto loss = [&] {
    g.rng().set_state(state);  // the same masks every evaluation
    Tape<double> tape;
    return g.losses(tape, batch, false).total.item();
  };
  g.rng().set_state(state);
  Tape<double> tape;
  nn::zero_grad(g);
  auto l = g.losses(tape, batch, false);
  backward(l.total);
  const auto params = nn::parameters<double>(g);
  index_t checked = 0;
  for (const auto& p : params) {
    for (index_t i : {index_t{0}, p.size / 2, p.size - 1}) {
      if (p.size == 0) continue;
      const double keep = p.value[i], h = 1e-5;
      p.value[i] = keep + h;
      const double up = loss();
      p.value[i] = keep - h;
      const double down = loss();
      p.value[i] = keep;
      const double fd = (up - down) / (2 * h);
      INFO(p.name << "[" << i << "] analytic " << p.grad[i] << " numeric " << fd);
      CHECK(p.grad[i] == Approx(fd).margin(1e-6).epsilon(1e-4));
      ++checked;
    }
  }
  CHECK(checked > 60);
}
#endif

TEST_CASE("generator: guidance at scale 1 is the conditional pass, other scales extrapolate", "[generator]") {
  auto cfg = toy_config();
  model::MaskGenerator<float> g(cfg, 5);
  const auto rig = model::skeleton_inputs({&rigs()[1]});
  const auto cond = model::make_condition(g, "a bird flaps its wings", {}, rig);
  Tensor<index_t, dynamic_shape<2>> tokens({1, 32});
  for (index_t n = 0; n < 32; ++n) tokens(0, n) = n % 3 ? cfg.mask_id() : n % 16;
  NoGrad ng;
  Tape<float> tape;
  const auto c = g.base_logits(tape, tokens, 4, tape.constant(cond.text), tape.constant(cond.skeleton), {}, nullptr, false).value().eval();
  model::ConditionDrop drop{{true}, {}};
  const auto u = g.base_logits(tape, tokens, 4, tape.constant(cond.text), tape.constant(cond.skeleton), drop, nullptr, false).value().eval();
  const auto g1 = model::guided_base_logits(g, tokens, 4, cond, 1.0);
  const auto g4 = model::guided_base_logits(g, tokens, 4, cond, 4.0);
  double differ = 0;
  for (index_t i = 0; i < c.size(); ++i) {
    CHECK(g1.data()[i] == c.data()[i]);
    CHECK(g4.data()[i] == Approx(u.data()[i] + 4 * (c.data()[i] - u.data()[i])).margin(1e-4));
    differ += std::abs(c.data()[i] - u.data()[i]);
  }
  CHECK(differ > 0);  // the text matters
  // The residual stage likewise.
  const auto codes3 = [&] {
    Tensor<index_t, dynamic_shape<3>> x({1, 32, 2});
    for (index_t n = 0; n < 32; ++n) x(0, n, 0) = n % 16;
    return x;
  }();
  const auto r1 = model::guided_residual_logits(g, codes3, 1, 4, cond, 1.0);
  const auto rc = g.residual_logits(tape, codes3, {1}, 4, tape.constant(cond.text), tape.constant(cond.skeleton), {}, nullptr, false).value().eval();
  for (index_t i = 0; i < rc.size(); ++i) CHECK(r1.data()[i] == rc.data()[i]);
}

TEST_CASE("generator: sampling respects temperature 0 and top-k", "[generator]") {
  const float logits[5] = {0.1f, 2.0f, 1.9f, -1.0f, 0.0f};
  Rng rng(3);
  CHECK(model::sample_code(logits, 5, 0.0, 0, rng).first == 1);
  std::set<index_t> seen;
  for (int i = 0; i < 400; ++i) seen.insert(model::sample_code(logits, 5, 1.0, 2, rng).first);
  CHECK(seen == std::set<index_t>{1, 2});
  seen.clear();
  for (int i = 0; i < 2000; ++i) seen.insert(model::sample_code(logits, 5, 1.0, 0, rng).first);
  CHECK(seen.size() == 5);
}

TEST_CASE("generator: decoding is deterministic for a seed, editing keeps the other slots", "[generator]") {
  auto cfg = toy_config();
  model::MaskGenerator<float> g(cfg, 6);
  const auto rig = model::skeleton_inputs({&rigs()[2]});
  const auto cond = model::make_condition(g, "the snake slithers left", {}, rig);
  model::GenerationOptions o;
  o.seed = 5;
  const auto a = model::generate_codes(g, cond, 6, o);
  const auto b = model::generate_codes(g, cond, 6, o);
  CHECK(a.extents() == extents_t<3>{6, 8, 2});
  bool same = true;
  for (index_t i = 0; i < a.size(); ++i) same = same && a.data()[i] == b.data()[i];
  CHECK(same);
  o.seed = 6;
  const auto c = model::generate_codes(g, cond, 6, o);
  bool differ = false;
  for (index_t i = 0; i < a.size(); ++i) differ = differ || a.data()[i] != c.data()[i];
  CHECK(differ);
  for (index_t i = 0; i < a.size(); ++i) {
    CHECK(a.data()[i] >= 0);
    CHECK(a.data()[i] < 16);
  }
  // Editing: slots 6 and 7 (hind legs) over steps 2..4 regenerate; the rest stay.
  const auto source = random_codes(6, 8, 2, 16, 77);
  const auto mask = model::part_edit_mask(6, 8, {6, 7}, 2, 5);
  const auto edited = model::generate_codes(g, cond, 6, o, &source, &mask);
  index_t changed = 0;
  for (index_t t = 0; t < 6; ++t)
    for (index_t k = 0; k < 8; ++k)
      for (index_t q = 0; q < 2; ++q) {
        if (mask(t, k)) changed += edited(t, k, q) != source(t, k, q);
        else CHECK(edited(t, k, q) == source(t, k, q));
      }
  CHECK(changed > 0);
  CHECK_THROWS_AS(model::part_edit_mask(6, 8, {9}), error);
  CHECK_THROWS_AS(model::generate_codes(g, cond, 6, o, &source, nullptr), error);
}

TEST_CASE("generator: a tiny generator learns a two-caption toy task", "[generator][long]") {
  auto cfg = toy_config();
  cfg.cond_dropout = 0.1;
  std::vector<model::CodedClip> train;
  for (int i = 0; i < 8; ++i) {
    train.push_back(coded("a robot waves its arm", 6 + i % 3, rigs()[0], 0));
    train.push_back(coded("a snake coils up slowly", 6 + i % 3, rigs()[0], 1));
  }
  model::GeneratorTrainer trainer(cfg, {train, {}, {}}, 3, 400);
  double first = 0, last = 0;
  for (int s = 0; s < 400; ++s) {
    const auto log = trainer.step();
    if (s < 10) first += log.base / 10;
    if (s >= 390) last += log.base / 10;
  }
  INFO("base loss " << first << " -> " << last);
  CHECK(last < 0.3 * first);
  const auto rig = model::skeleton_inputs({&rigs()[0]});
  model::GenerationOptions o;
  o.temperature = 0.5;
  o.residual_temperature = 0.5;
  for (int pattern = 0; pattern < 2; ++pattern) {
    const auto cond = model::make_condition(trainer.model(), pattern == 0 ? "a robot waves its arm" : "a snake coils up slowly", {}, rig);
    const auto want = coded("", 6, rigs()[0], pattern).codes;
    index_t hit0 = 0, hit1 = 0;
    for (std::uint64_t seed = 1; seed <= 3; ++seed) {
      o.seed = seed;
      const auto got = model::generate_codes(trainer.model(), cond, 6, o);
      for (index_t t = 0; t < 6; ++t)
        for (index_t k = 0; k < 8; ++k) {
          hit0 += got(t, k, 0) == want(t, k, 0);
          hit1 += got(t, k, 1) == want(t, k, 1);
        }
    }
    INFO("pattern " << pattern << ": base " << hit0 << "/144, residual " << hit1 << "/144");
    CHECK(hit0 > 0.9 * 144);
    CHECK(hit1 > 0.9 * 144);
  }
}

TEST_CASE("generator: a resumed training run continues exactly", "[generator]") {
  auto cfg = toy_config();
  cfg.dropout = 0.1;  // dropout generators are part of the state too
  std::vector<model::CodedClip> train, val;
  for (int i = 0; i < 6; ++i) train.push_back(coded("caption " + std::to_string(i % 3), 5 + i, rigs()[static_cast<std::size_t>(i % 4)], i % 2));
  for (int i = 0; i < 3; ++i) val.push_back(coded("caption " + std::to_string(i), 9, rigs()[1], i % 2));
  const fs::path dir = fs::temp_directory_path() / ("samor_gen_resume_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::vector<double> straight;
  {
    model::GeneratorTrainer t(cfg, {train, val, {}}, 9, 6);
    for (int s = 0; s < 6; ++s) {
      straight.push_back(t.step().total);
      if (s == 2) t.save(dir / "ckpt.safetensors", {{"generator.tokenizer", "none"}});
    }
  }
  model::GeneratorTrainer r(cfg, {train, val, {}}, 9, 6);
  r.resume(dir / "ckpt.safetensors");
  CHECK(r.steps() == 3);
  for (int s = 3; s < 6; ++s) CHECK(r.step().total == straight[static_cast<std::size_t>(s)]);
  const auto v1 = r.validate(), v2 = r.validate();
  CHECK(v1.clips == 3);
  CHECK(v1.total == v2.total);  // fixed validation noise
  const auto loaded = model::load_generator(dir / "ckpt.safetensors");
  CHECK(loaded.metadata.at("generator.tokenizer") == "none");
  CHECK(model::to_json(loaded.model->config()) == model::to_json(cfg));
  auto other = cfg;
  other.layers = 3;
  model::GeneratorTrainer bad(other, {train, val, {}}, 9, 6);
  CHECK_THROWS_AS(bad.resume(dir / "ckpt.safetensors"), error);
  fs::remove_all(dir);
}

TEST_CASE("generator: a data-parallel job of 3 processes trains as one process with the whole batch", "[generator]") {
  // Threads stand in for MPI processes (cli.mpi_data_parallel runs the real thing). Dropout,
  // condition dropout, masks and crops all draw for the whole batch on every process.
  auto cfg = toy_config();
  cfg.dropout = 0.1;
  cfg.batch = 7;  // split 3 + 2 + 2
  std::vector<model::CodedClip> train, val;
  for (int i = 0; i < 9; ++i) train.push_back(coded("caption " + std::to_string(i % 4), 4 + i, rigs()[static_cast<std::size_t>(i % 4)], i % 2));
  for (int i = 0; i < 5; ++i) val.push_back(coded("caption " + std::to_string(i), 6 + i, rigs()[static_cast<std::size_t>(i % 4)], i % 2));
  const int threads_before = num_threads();
  set_num_threads(1);
  constexpr int steps = 5, N = 3;
  model::GeneratorTrainer alone(cfg, {train, val, {}}, 4, steps);
  std::vector<model::GeneratorStepLog> expected;
  for (int i = 0; i < steps; ++i) expected.push_back(alone.step());
  const auto expected_val = alone.validate();
  test::ThreadJob job(N);
  std::vector<std::vector<model::GeneratorStepLog>> got(N);
  std::vector<model::GeneratorValidationLog> val_got(N);
  std::vector<std::uint64_t> hashes(N);
  const auto failures = job.run([&](Collective& member, int r) {
    model::GeneratorTrainer t(cfg, {train, val, {}}, 4, steps);
    t.distribute(member);
    for (int i = 0; i < steps; ++i) got[static_cast<std::size_t>(r)].push_back(t.step());
    val_got[static_cast<std::size_t>(r)] = t.validate();
    t.check_replicas();
    hashes[static_cast<std::size_t>(r)] = t.replica_hash();
  });
  set_num_threads(threads_before);
  for (int r = 0; r < N; ++r) {
    INFO("process " << r);
    CHECK(failures[static_cast<std::size_t>(r)].empty());
    REQUIRE(got[static_cast<std::size_t>(r)].size() == static_cast<std::size_t>(steps));
    CHECK(hashes[static_cast<std::size_t>(r)] == hashes[0]);
  }
  const auto near = [](double a, double b) { return std::abs(a - b) <= 1e-4 * std::max({std::abs(a), std::abs(b), 1e-3}); };
  for (int i = 0; i < steps; ++i) {
    const auto& e = expected[static_cast<std::size_t>(i)];
    const auto& g = got[2][static_cast<std::size_t>(i)];
    INFO("step " << i + 1);
    CHECK(near(g.total, e.total));
    CHECK(near(g.base, e.base));
    CHECK(near(g.residual, e.residual));
    CHECK(near(g.contrastive, e.contrastive));
    CHECK(near(g.base_accuracy, e.base_accuracy));
    CHECK(near(g.grad_norm, e.grad_norm));
  }
  CHECK(val_got[1].clips == expected_val.clips);
  CHECK(near(val_got[1].total, expected_val.total));
  CHECK(near(val_got[1].base_accuracy, expected_val.base_accuracy));
  test::ThreadJob big(8);
  model::GeneratorTrainer t(cfg, {train, val, {}}, 4, steps);
  CHECK_THROWS_WITH(t.distribute(big.member(0)), Catch::Contains("8 processes for a batch of 7 clips"));
}

TEST_CASE("generator: precomputed sentence vectors from a safetensors table", "[generator]") {
  const fs::path dir = fs::temp_directory_path() / ("samor_gen_text_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  Tensor<float, dynamic_shape<2>> rows({4, 6});
  for (index_t i = 0; i < rows.size(); ++i) rows.data()[i] = static_cast<float>(std::sin(0.7 * static_cast<double>(i)));
  const std::vector<std::string> caps = {"a dog trots", "a bird flaps its wings", "the snake slithers left", "a crab scuttles"};
  io::SafetensorsWriter w;
  w.add("embeddings", rows);
  w.set_metadata("captions", nlohmann::json(caps).dump());
  w.write(dir / "text.safetensors");
  const auto table = model::TextEmbeddingTable::load(dir / "text.safetensors");
  CHECK(table.width() == 6);
  CHECK(table.size() == 4);
  const auto v = table.lookup({"a crab scuttles", "a dog trots"});
  for (index_t e = 0; e < 6; ++e) {
    CHECK(v(0, e) == rows(3, e));
    CHECK(v(1, e) == rows(0, e));
  }
  CHECK_THROWS_AS(table.lookup({"an unknown caption"}), error);
  io::SafetensorsWriter bad;
  bad.add("embeddings", rows);
  bad.write(dir / "bad.safetensors");
  CHECK_THROWS_AS(model::TextEmbeddingTable::load(dir / "bad.safetensors"), io_error);
  // A generator reading 6-wide vectors trains on them.
  auto cfg = toy_config();
  cfg.text_dim = 6;
  model::MaskGenerator<float> g(cfg, 2);
  auto batch = random_batch(cfg, 3);
  batch.text = table.lookup(batch.captions);
  Tape<float> tape;
  auto l = g.losses(tape, batch, true);
  CHECK(std::isfinite(l.total.item()));
  for (const auto& p : nn::parameters<float>(g)) CHECK(p.name.rfind("text.", 0) != 0);  // no built-in encoder
  batch.text = Tensor<float, dynamic_shape<2>>({4, 5});
  Tape<float> tape2;
  CHECK_THROWS_AS(g.losses(tape2, batch, true), shape_error);
  fs::remove_all(dir);
}

TEST_CASE("generator: R-precision, diversity and the Frechet distance against references", "[generator]") {
  Rng rng(4);
  Tensor<double, dynamic_shape<2>> a({200, 3}), b({200, 3});
  for (index_t i = 0; i < a.size(); ++i) a.data()[i] = rng.normal();
  for (index_t i = 0; i < 200; ++i)
    for (index_t e = 0; e < 3; ++e) b(i, e) = a(i, e) * 2 + (e == 0 ? 1.5 : 0.0);
  CHECK(eval::frechet_distance(a, a) == Approx(0).margin(1e-9));
  // b = 2 a + shift: S_b = 4 S_a, so the trace term is tr(S_a + 4 S_a - 4 S_a) = tr(S_a), and
  // the means differ by mean(a) + shift.
  double expect = 0;
  for (index_t e = 0; e < 3; ++e) {
    double m = 0, v = 0;
    for (index_t i = 0; i < 200; ++i) m += a(i, e) / 200;
    for (index_t i = 0; i < 200; ++i) v += (a(i, e) - m) * (a(i, e) - m) / 199;
    expect += v + (m + (e == 0 ? 1.5 : 0.0)) * (m + (e == 0 ? 1.5 : 0.0));
  }
  CHECK(eval::frechet_distance(a, b) == Approx(expect).epsilon(1e-6));
  Tensor<double, dynamic_shape<2>> shifted = a;
  for (index_t i = 0; i < 200; ++i) shifted(i, 1) += 0.5;
  CHECK(eval::frechet_distance(a, shifted) == Approx(0.25).epsilon(1e-6));
  // Retrieval: a motion equal to its caption is always found first; random pairs at chance.
  const auto perfect = eval::r_precision(a, a, 32, rng);
  CHECK(perfect.top1 == 1.0);
  CHECK(perfect.top3 == 1.0);
  Tensor<double, dynamic_shape<2>> noise({200, 3});
  for (index_t i = 0; i < noise.size(); ++i) noise.data()[i] = rng.normal();
  const auto chance = eval::r_precision(a, noise, 32, rng);
  CHECK(chance.top1 < 0.15);
  CHECK(chance.top3 < 0.25);
  // Per query: how many distractors were nearer; the hit rates are their shares below 1 and 3.
  REQUIRE(chance.closer.size() == 200);
  double below1 = 0, below3 = 0;
  for (index_t c : chance.closer) {
    CHECK((c >= 0 && c <= 31));
    below1 += c < 1;
    below3 += c < 3;
  }
  CHECK(below1 / 200 == Approx(chance.top1));
  CHECK(below3 / 200 == Approx(chance.top3));
  for (index_t c : perfect.closer) CHECK(c == 0);
  // Two independent N(0, I_3) draws lie sqrt(2) chi_3 apart: mean 2 Gamma(2) / Gamma(1.5).
  CHECK(eval::diversity(a, 2000, rng) == Approx(2 * std::tgamma(2.0) / std::tgamma(1.5)).epsilon(0.05));
}
