// SPDX-License-Identifier: MIT
// The independent evaluator of generated motion: the motion descriptor against a naive reading of
// the features (and the same on a uniformly scaled rig, zeros for slots a rig lacks), the
// evaluator's gradients against central differences in double, its save / load round trip, and
// a tiny evaluator trained on zoo clips retrieving captions of characters it never saw far
// above chance, with exact resume.

#include <cmath>
#include <filesystem>

#include "../test_util.hpp"

#include <samor/data/loader.hpp>
#include <samor/data/split.hpp>
#include <samor/eval/motion_descriptor.hpp>
#include <samor/eval/motion_text_evaluator.hpp>
#include <samor/training/evaluator_trainer.hpp>

using namespace samor;

namespace {
// A random (T, J, 13) feature tensor, soft labels (J, 8) with slot `missing` empty, a rest pose.
struct Inputs {
  Tensor<float, dynamic_shape<3>> features;
  Tensor<float, dynamic_shape<2>> labels, rest;
};
Inputs random_inputs(index_t T, index_t J, int missing, std::uint64_t seed) {
  Rng rng(seed);
  Inputs in{Tensor<float, dynamic_shape<3>>({T, J, feature_dim}), Tensor<float, dynamic_shape<2>>({J, part_slot_count}),
            Tensor<float, dynamic_shape<2>>({J, 3})};
  for (index_t i = 0; i < in.features.size(); ++i) in.features.data()[i] = static_cast<float>(rng.uniform(-1, 1));
  for (index_t j = 0; j < J; ++j) {
    double total = 0;
    for (int s = 0; s < part_slot_count; ++s) {
      const double w = s == missing ? 0.0 : rng.uniform() * (s == static_cast<int>(j % part_slot_count) ? 4 : 1);
      in.labels(j, s) = static_cast<float>(w);
      total += w;
    }
    for (int s = 0; s < part_slot_count; ++s) in.labels(j, s) = static_cast<float>(in.labels(j, s) / total);
    for (int a = 0; a < 3; ++a) in.rest(j, a) = static_cast<float>(rng.uniform(-1, 1));
  }
  return in;
}
}  // namespace

TEST_CASE("evaluator: the motion descriptor against a naive reading of the features", "[eval]") {
  const index_t T = 5, J = 11;
  const int missing = static_cast<int>(PartSlot::tail);
  const auto in = random_inputs(T, J, missing, 3);
  const auto d = eval::motion_descriptor(in.features, in.labels, in.rest);
  REQUIRE(d.extents()[0] == T);
  REQUIRE(d.extents()[1] == eval::descriptor_dim);
  for (index_t t = 0; t < T; ++t) {
    CHECK(d(t, 0) == in.features(t, 0, 0));  // facing change
    CHECK(d(t, 1) == in.features(t, 0, 1));  // height
    for (int a = 0; a < 3; ++a) CHECK(d(t, 2 + a) == in.features(t, 0, 9 + a));
    for (int a = 0; a < 6; ++a) CHECK(d(t, 5 + a) == in.features(t, 0, 3 + a));
    for (int s = 0; s < part_slot_count; ++s) {
      const index_t o = eval::descriptor_root_dim + s * eval::descriptor_slot_dim;
      if (s == missing) {
        for (index_t k = 0; k < eval::descriptor_slot_dim; ++k) CHECK(d(t, o + k) == 0.0f);
        continue;
      }
      CHECK(d(t, o) == 1.0f);
      // Weighted means over joints 1.. (the root row holds other things).
      double w = 0, pos[3] = {0, 0, 0}, vel[3] = {0, 0, 0}, contact = 0;
      for (index_t j = 1; j < J; ++j) {
        w += in.labels(j, s);
        for (int a = 0; a < 3; ++a) {
          pos[a] += in.labels(j, s) * in.features(t, j, a);
          vel[a] += in.labels(j, s) * in.features(t, j, 9 + a);
        }
        contact += in.labels(j, s) * in.features(t, j, 12);
      }
      for (int a = 0; a < 3; ++a) {
        CHECK(d(t, o + 1 + a) == Approx(pos[a] / w).margin(1e-5));
        CHECK(d(t, o + 4 + a) == Approx(vel[a] / w).margin(1e-5));
      }
      CHECK(d(t, o + 7) == Approx(contact / w).margin(1e-5));
      // The tip: of the joints whose largest label is s, the farthest from the root at rest.
      index_t tip = -1;
      double far = -1;
      for (index_t j = 1; j < J; ++j) {
        int best = 0;
        for (int q = 1; q < part_slot_count; ++q)
          if (in.labels(j, q) > in.labels(j, best)) best = q;
        if (best != s) continue;
        double d2 = 0;
        for (int a = 0; a < 3; ++a) d2 += std::pow(in.rest(j, a) - in.rest(0, a), 2);
        if (d2 > far) far = d2, tip = j;
      }
      for (int a = 0; a < 3; ++a) {
        CHECK(d(t, o + 8 + a) == (tip >= 0 ? in.features(t, tip, a) : 0.0f));
        CHECK(d(t, o + 11 + a) == (tip >= 0 ? in.features(t, tip, 9 + a) : 0.0f));
      }
    }
  }
  // Shapes that disagree are refused.
  CHECK_THROWS_AS(eval::motion_descriptor(in.features, slice(in.labels, 0, 0, J - 1).eval(), in.rest), shape_error);
}

TEST_CASE("evaluator: a zoo clip's descriptor is the same for a uniformly scaled copy of its rig", "[eval]") {
  const auto zc = zoo::make_zoo(2, 5);
  REQUIRE(zc.size() == 2);
  for (const auto& z : zc) {
    Skeleton big = z.character.skeleton;
    Motion m = z.motion;
    for (auto& o : big.offsets) o = o * 3.0;
    const auto& root_channels = big.channels[0];  // the root's channels come first in a frame
    for (std::size_t k = 0; k < root_channels.size(); ++k) {
      const Channel ch = root_channels[k];
      if (ch != Channel::x_position && ch != Channel::y_position && ch != Channel::z_position) continue;
      for (index_t t = 0; t < m.frames(); ++t) m.data(t, static_cast<index_t>(k)) *= 3.0;
    }
    const auto a = data::make_clip(z.character.skeleton, z.motion, "a", z.caption);
    const auto b = data::make_clip(big, m, "b", z.caption);
    const auto da = eval::motion_descriptor(a.features, a.slots.labels, a.rest);
    const auto db = eval::motion_descriptor(b.features, b.slots.labels, b.rest);
    REQUIRE(da.extents() == db.extents());
    double worst = 0;
    for (index_t i = 0; i < da.size(); ++i) worst = std::max(worst, std::abs(static_cast<double>(da.data()[i]) - db.data()[i]));
    CHECK(worst < 1e-4);
  }
}

TEST_CASE("evaluator: the root's 6D rotation channels standardized by at least the floor", "[eval]") {
  // Descriptors whose root rotation channels hardly vary (std 2e-4, as the zoo's root tilt),
  // every other channel by about 0.3: with the floor those six channels keep scale 0.25, so a
  // decoded clip's half-degree tilt (0.008) moves them by 0.03 standardized units, not 40.
  Rng rng(5);
  std::vector<Tensor<float, dynamic_shape<2>>> d(3, Tensor<float, dynamic_shape<2>>({400, eval::descriptor_dim}));
  for (auto& x : d)
    for (index_t t = 0; t < 400; ++t)
      for (index_t f = 0; f < eval::descriptor_dim; ++f) {
        const bool rot = f >= eval::descriptor_root_rotation && f < eval::descriptor_root_rotation + 6;
        x(t, f) = static_cast<float>((rot ? 2e-4 : 0.3) * rng.normal() + (f == eval::descriptor_root_rotation ? 1 : 0));
      }
  auto scales = [&](double floor) {
    auto cfg = eval::EvaluatorConfig::named("tiny");
    cfg.rotation_std_floor = floor;
    eval::MotionTextEvaluator<float> ev(cfg, 1);
    ev.fit_statistics(d);
    std::vector<float> out;
    ev.for_each_buffer("", [&](const std::string& name, auto& t) {
      if (name == "descriptor_scale") out.assign(t.data(), t.data() + t.size());
    });
    return out;
  };
  CHECK(eval::EvaluatorConfig::named("small").rotation_std_floor == 0.25);
  const auto floored = scales(0.25), raw = scales(0);
  REQUIRE(floored.size() == static_cast<std::size_t>(eval::descriptor_dim));
  for (index_t f = 0; f < eval::descriptor_dim; ++f) {
    INFO("channel " << f);
    const bool rot = f >= eval::descriptor_root_rotation && f < eval::descriptor_root_rotation + 6;
    CHECK(raw[f] == Approx(rot ? 2e-4 : 0.3).epsilon(0.15));
    CHECK(floored[f] == (rot ? 0.25f : raw[f]));
  }
  // A stored configuration without the field reads 0: the evaluator as it was trained then.
  CHECK(eval::evaluator_config_from_json(R"({"format":"samor.evaluator_config","version":1,"name":"small"})").rotation_std_floor == 0);
  auto bad = eval::EvaluatorConfig::named("small");
  bad.rotation_std_floor = -1;
  CHECK_THROWS_WITH(bad.validate(), Catch::Contains("rotation_std_floor"));
}

#if !defined(__SANITIZE_ADDRESS__)
TEST_CASE("evaluator: gradients match central differences (double)", "[eval]") {
  auto cfg = eval::EvaluatorConfig::named("tiny");
  cfg.d_model = 6;
  cfg.embed_dim = 4;
  cfg.text_buckets = 32;
  eval::MotionTextEvaluator<double> ev(cfg, 4);
  Rng rng(9);
  Tensor<float, dynamic_shape<3>> x({3, 8, eval::descriptor_dim});
  for (index_t i = 0; i < x.size(); ++i) x.data()[i] = static_cast<float>(rng.uniform(-1, 1));
  const std::vector<std::string> captions{"a dog trots", "a bird flaps its wings", "the crab scuttles to the left"};
  auto loss = [&] {
    Tape<double> tape;
    return ev.losses(tape, x, captions).total.item();
  };
  Tape<double> tape;
  nn::zero_grad(ev);
  auto l = ev.losses(tape, x, captions);
  backward(l.total);
  index_t checked = 0;
  for (const auto& p : nn::parameters<double>(ev)) {
    for (index_t i : {index_t{0}, p.size / 2, p.size - 1}) {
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
  CHECK(checked >= 3 * 13);
}
#endif

TEST_CASE("evaluator: a tiny evaluator learns to retrieve the captions of unseen characters, loads as saved and resumes exactly",
          "[eval][long]") {
  auto clips = data::zoo_clips(400, 21);
  const auto split = data::split_by_character(clips, 0.2, 3);
  auto cfg = eval::EvaluatorConfig::named("tiny");
  auto data = model::evaluator_data(split.train, split.validation, cfg.window);
  REQUIRE(data.validation.size() > 40);
  const long long steps = 300;
  model::EvaluatorTrainer trainer(cfg, data, 5, steps);
  const auto before = trainer.validate();
  while (trainer.steps() < steps / 2) trainer.step();
  const auto dir = std::filesystem::temp_directory_path() / ("samor_test_evaluator_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  trainer.save(dir / "checkpoint.safetensors");
  while (trainer.steps() < steps) trainer.step();
  const auto after = trainer.validate();
  INFO("top-1 before " << before.top1 << ", after " << after.top1 << " (chance " << after.chance_top1 << "), top-3 " << after.top3);
  CHECK(after.top1 > 4 * after.chance_top1);
  CHECK(after.top1 > before.top1 + 0.1);
  CHECK(after.top3 > after.top1);

  // The shipped form loads to the same embeddings.
  eval::save_evaluator(dir / "evaluator.safetensors", trainer.model(), trainer.steps());
  auto loaded = eval::load_evaluator(dir / "evaluator.safetensors");
  std::vector<Tensor<float, dynamic_shape<2>>> d{data.validation[0].descriptor, data.validation[1].descriptor};
  const auto za = trainer.model().embed_motions(d), zb = loaded.model->embed_motions(d);
  for (index_t i = 0; i < za.size(); ++i) CHECK(za.data()[i] == zb.data()[i]);
  const auto ta = trainer.model().embed_texts({"a dog trots"}), tb = loaded.model->embed_texts({"a dog trots"});
  for (index_t i = 0; i < ta.size(); ++i) CHECK(ta.data()[i] == tb.data()[i]);
  CHECK_THROWS_AS(model::EvaluatorTrainer(cfg, data, 5, steps).resume(dir / "evaluator.safetensors"), error);  // weights only

  // Resuming the half-way checkpoint ends in the same parameters.
  model::EvaluatorTrainer again(cfg, data, 5, steps);
  again.resume(dir / "checkpoint.safetensors");
  CHECK(again.steps() == steps / 2);
  while (again.steps() < steps) again.step();
  CHECK(again.replica_hash() == trainer.replica_hash());
  std::filesystem::remove_all(dir);
}
