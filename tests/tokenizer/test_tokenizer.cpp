// SPDX-License-Identifier: MIT
// The part tokenizer: shapes, padding, RVQ mechanics, attention supervision, learning.

#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <memory>
#include <set>

#include <catch2/catch.hpp>

#include <samor/samor.hpp>

#include "../thread_job.hpp"

using namespace samor;

namespace {

struct ZooData {
  std::vector<data::MotionClip> clips;
  data::FeatureStats stats;
};

const ZooData& zoo_data() {
  static const ZooData z = [] {
    ZooData d;
    d.clips = data::zoo_clips(24, 7);
    d.stats = data::compute_stats(d.clips);
    return d;
  }();
  return z;
}

data::Batch normalized_batch(const std::vector<data::MotionClip>& clips, const std::vector<data::Window>& w, index_t T,
                             const data::FeatureStats& st) {
  auto b = data::make_batch(clips, w, T);
  data::normalize(b, st);
  return b;
}

}  // namespace

TEST_CASE("tokenizer: shapes of codes and decoded features, parameters are named", "[tokenizer]") {
  auto cfg = model::TokenizerConfig::named("tiny");
  model::PartTokenizer<float> tok(cfg, 3);
  const auto& z = zoo_data();
  const auto windows = data::make_windows(z.clips, 16, 16);
  auto b = normalized_batch(z.clips, {windows[0], windows[5], windows[11]}, 16, z.stats);
  const auto src = model::skeleton_inputs(b);
  const auto codes = tok.encode_codes(b.features, src);
  CHECK(codes.extents() == extents_t<4>{3, 4, 8, 2});
  for (index_t i = 0; i < codes.size(); ++i) {
    CHECK(codes.data()[i] >= 0);
    CHECK(codes.data()[i] < cfg.codebook_size);
  }
  const auto out = tok.decode_codes(codes, src);
  CHECK(out.extents() == b.features.extents());
  std::set<std::string> names;
  for (const auto& p : nn::parameters<float>(tok)) CHECK(names.insert(p.name).second);
  CHECK(names.count("pool.queries"));
  CHECK(names.count("encoder.blocks.0.graph_bias.table"));
  CHECK(nn::parameter_count<float>(tok) > 10000);
}

TEST_CASE("tokenizer: the typed stages name the parameters as the shipped checkpoint holds them", "[tokenizer]") {
  // The shipped model was written before the stages had types of their own: the same names, in
  // the same order (a tokenizer's identity hashes its tensors in file order).
  const auto file = std::filesystem::path(SAMOR_TESTS_DIR) / ".." / "models" / "samor-small" / "tokenizer.safetensors";
  const auto cfg = model::read_model_metadata(file).first;
  model::PartTokenizer<float> tok(cfg, 1);
  std::vector<std::string> ours, stored;
  for (const auto& p : nn::parameters<float>(tok)) ours.push_back(p.name);
  const auto checkpoint = io::SafetensorsFile::open(file);
  for (const auto& n : checkpoint.names())
    if (n.rfind("param.", 0) == 0) stored.push_back(n.substr(6));
  CHECK(ours == stored);
  REQUIRE(ours.size() > 50);
  // Each stage's own names are the tokenizer's under its prefix.
  auto under = [&](const std::string& prefix) {
    std::vector<std::string> v;
    for (const auto& n : ours)
      if (n.rfind(prefix + ".", 0) == 0 && n != "decoder.part_embedding") v.push_back(n);
    return v;
  };
  auto names_of = [](auto& stage, const std::string& prefix) {
    std::vector<std::string> v;
    stage.for_each_parameter(prefix, [&](const std::string& n, auto&) { v.push_back(n); });
    return v;
  };
  CHECK(names_of(tok.encoder(), "encoder") == under("encoder"));
  CHECK(names_of(tok.pooling(), "pool") == under("pool"));
  CHECK(names_of(tok.decoder(), "decoder") == under("decoder"));
  CHECK(tok.encoder().blocks.size() == static_cast<std::size_t>(cfg.encoder_blocks));
  CHECK(tok.decoder().blocks.size() == static_cast<std::size_t>(cfg.decoder_blocks));
  CHECK(tok.encoder().down.size() == static_cast<std::size_t>(model::temporal_convolutions(cfg.downsample)));
  CHECK(tok.decoder().up.size() == tok.encoder().down.size());
  CHECK(tok.pooling().queries.value.extents() == extents_t<2>{cfg.parts, cfg.d_model});
  CHECK(tok.decoder().part_embedding.value.extents() == extents_t<2>{cfg.parts, cfg.d_model});
  // And the shipped weights load into it.
  auto loaded = model::load_tokenizer<float>(file);
  CHECK(nn::parameter_count<float>(*loaded.model) == nn::parameter_count<float>(tok));
}

TEST_CASE("tokenizer: padded joints never leak into real ones", "[tokenizer]") {
  auto cfg = model::TokenizerConfig::named("tiny");
  cfg.slot_attention_prior = GENERATE(false, true);  // the prior is built per rig, padded rows 0
  model::PartTokenizer<float> tok(cfg, 5);
  const auto& z = zoo_data();
  const auto windows = data::make_windows(z.clips, 16, 16);
  // A small rig alone, then with a much larger rig in the batch (more padding for it).
  std::size_t small = 0, large = 0;
  for (std::size_t i = 0; i < windows.size(); ++i) {
    const auto J = z.clips[windows[i].clip].joints();
    if (J < z.clips[windows[small].clip].joints()) small = i;
    if (J > z.clips[windows[large].clip].joints()) large = i;
  }
  REQUIRE(z.clips[windows[large].clip].joints() > z.clips[windows[small].clip].joints() + 5);
  auto alone = normalized_batch(z.clips, {windows[small]}, 16, z.stats);
  auto mixed = normalized_batch(z.clips, {windows[large], windows[small]}, 16, z.stats);
  const auto sa = model::skeleton_inputs(alone), sm = model::skeleton_inputs(mixed);
  const auto ca = tok.encode_codes(alone.features, sa), cm = tok.encode_codes(mixed.features, sm);
  for (index_t t = 0; t < ca.extents()[1]; ++t)
    for (index_t k = 0; k < ca.extents()[2]; ++k)
      for (index_t q = 0; q < ca.extents()[3]; ++q) CHECK(ca(0, t, k, q) == cm(1, t, k, q));
  const auto da = tok.decode_codes(ca, sa), dm = tok.decode_codes(cm, sm);
  const index_t J = alone.joint_counts[0];
  double worst = 0;
  for (index_t t = 0; t < 16; ++t)
    for (index_t j = 0; j < J; ++j)
      for (index_t d = 0; d < feature_dim; ++d) worst = std::max(worst, double(std::abs(da(0, t, j, d) - dm(1, t, j, d))));
  CHECK(worst < 1e-4);
}

TEST_CASE("tokenizer: a batch in runs of one size has the padded batch's losses, gradients and codebooks", "[tokenizer]") {
  // Two tokenizers of one seed, one padding the whole batch to its largest rig, the other
  // encoding and decoding runs of rigs of about one size; every loss term on (both attention
  // supervisions, names dropped at random, the trajectory term), two training passes (the
  // codebooks' first-batch start, then an EMA update with dead-code resets) and an eval pass.
  auto cfg = model::TokenizerConfig::named("tiny");
  cfg.decoder_attention_supervision = 0.5;
  cfg.name_dropout = 0.3;
  cfg.dead_code_threshold = 4.0;  // resets in the second pass
  model::PartTokenizer<float> padded(cfg, 8), runs(cfg, 8);
  padded.set_padding_groups(1);
  runs.set_padding_groups(4);
  CHECK_THROWS_WITH(runs.set_padding_groups(0), Catch::Contains("groups must be >= 1"));
  const auto& z = zoo_data();
  const auto windows = data::make_windows(z.clips, 16, 16);
  // Ten windows of rigs of many sizes, in no order of size.
  std::vector<data::Window> w;
  std::set<index_t> sizes;
  for (const auto& x : windows)
    if (w.size() < 10 && sizes.insert(z.clips[x.clip].joints()).second) w.push_back(x);
  REQUIRE(w.size() == 10);
  std::swap(w[0], w[7]);
  std::swap(w[2], w[9]);
  const auto batch = normalized_batch(z.clips, w, 16, z.stats);
  const auto plan = data::plan_padding_groups(batch.joint_counts, 4);
  REQUIRE(plan.count() > 1);
  REQUIRE(data::padded_rows(plan, batch.joint_counts) < batch.size() * batch.max_joints() * 3 / 4);

  const auto pa = nn::parameters<float>(padded), pr = nn::parameters<float>(runs);
  const auto ba = nn::buffers<float>(padded), br = nn::buffers<float>(runs);
  REQUIRE(pa.size() == pr.size());
  REQUIRE(ba.size() == br.size());
  const auto near = [](double a, double b) { return std::abs(a - b) <= 2e-5 * std::max({std::abs(a), std::abs(b), 1e-2}); };
  index_t resets = 0;
  for (int pass = 0; pass < 2; ++pass) {
    INFO("training pass " << pass);
    nn::zero_grad(padded);
    nn::zero_grad(runs);
    Tape<float> ta, tr;
    const auto la = padded.losses(ta, batch, z.stats, true), lr = runs.losses(tr, batch, z.stats, true);
    backward(la.total);
    backward(lr.total);
    CHECK(near(lr.total.item(), la.total.item()));
    CHECK(near(lr.reconstruction, la.reconstruction));
    CHECK(near(lr.position, la.position));
    CHECK(near(lr.velocity, la.velocity));
    CHECK(near(lr.trajectory, la.trajectory));
    CHECK(near(lr.commitment, la.commitment));
    CHECK(near(lr.attention, la.attention));
    CHECK(near(lr.decoder_attention, la.decoder_attention));
    CHECK(la.attention > 0);
    CHECK(la.decoder_attention > 0);
    CHECK(la.trajectory > 0);
    CHECK(lr.quantizer.resets == la.quantizer.resets);
    resets += la.quantizer.resets;
    // Every parameter's gradient and every codebook buffer: the largest difference against the
    // largest entry.
    const auto relative_difference = [](const float* a, const float* b, index_t n) {
      double diff = 0, scale = 1e-6;
      for (index_t k = 0; k < n; ++k) {
        diff = std::max(diff, double(std::abs(a[k] - b[k])));
        scale = std::max(scale, double(std::abs(a[k])));
      }
      return diff / scale;
    };
    for (std::size_t i = 0; i < pa.size(); ++i) {
      INFO(pa[i].name);
      CHECK(relative_difference(pa[i].grad, pr[i].grad, pa[i].size) <= 1e-4);
    }
    for (std::size_t i = 0; i < ba.size(); ++i) {
      INFO(ba[i].name);
      CHECK(relative_difference(ba[i].value, br[i].value, ba[i].size) <= 1e-4);
    }
  }
  CHECK(resets > 0);
  // Eval: the same prediction of every real joint, in the batch's order (padded joints carry no meaning).
  Tape<float> ta, tr;
  const auto la = padded.losses(ta, batch, z.stats, false), lr = runs.losses(tr, batch, z.stats, false);
  REQUIRE(lr.prediction.extents() == batch.features.extents());
  const auto a = la.prediction.value(), r = lr.prediction.value();
  double worst = 0;
  for (index_t b = 0; b < batch.size(); ++b)
    for (index_t t = 0; t < batch.frames(); ++t)
      for (index_t j = 0; j < batch.max_joints(); ++j)
        for (index_t d = 0; d < feature_dim; ++d) {
          if (j < batch.joint_counts[static_cast<std::size_t>(b)]) worst = std::max(worst, double(std::abs(a(b, t, j, d) - r(b, t, j, d))));
        }
  CHECK(worst < 1e-4);
  CHECK(near(lr.total.item(), la.total.item()));
}

TEST_CASE("attention supervision terms are KL divergences: 0 when the attention is the labels", "[tokenizer]") {
  auto cfg = model::TokenizerConfig::named("tiny");
  model::PartTokenizer<float> tok(cfg, 5);
  const auto& z = zoo_data();
  const auto windows = data::make_windows(z.clips, 16, 16);
  const auto b = normalized_batch(z.clips, {windows[0], windows[windows.size() / 2]}, 16, z.stats);
  const auto src = model::skeleton_inputs(b);
  const index_t B = b.size(), J = src.max_joints(), K = 8, H = 2, steps = 3;
  // Encoder side: part k's attention over the joints is slot k's label (uniform where a rig
  // lacks the slot); decoder side: joint j's attention over the parts is j's label.
  Tensor<float, dynamic_shape<4>> enc({B * steps, H, K, J}), dec({B * steps, H, J, K}), uniform({B * steps, H, K, J});
  for (index_t i = 0; i < B; ++i)
    for (index_t t = 0; t < steps; ++t)
      for (index_t h = 0; h < H; ++h) {
        const index_t r = i * steps + t, Jr = b.joint_counts[static_cast<std::size_t>(i)];
        for (index_t k = 0; k < K; ++k) {
          double total = 0;
          for (index_t j = 0; j < J; ++j) total += src.part_labels(i, j, k);
          for (index_t j = 0; j < Jr; ++j) {
            enc(r, h, k, j) = total > 0 ? static_cast<float>(src.part_labels(i, j, k) / total) : 1.0f / static_cast<float>(Jr);
            uniform(r, h, k, j) = 1.0f / static_cast<float>(Jr);
          }
        }
        for (index_t j = 0; j < J; ++j) {
          double total = 0;
          for (index_t k = 0; k < K; ++k) total += src.part_labels(i, j, k);
          for (index_t k = 0; k < K; ++k)
            dec(r, h, j, k) = total > 0 ? static_cast<float>(src.part_labels(i, j, k) / total) : 1.0f / static_cast<float>(K);
        }
      }
  Tape<float> tape;
  const double at_labels = tok.attention_supervision(tape, tape.constant(enc), src, steps).item();
  const double at_uniform = tok.attention_supervision(tape, tape.constant(uniform), src, steps).item();
  const double dec_at_labels = tok.decoder_attention_supervision(tape, tape.constant(dec), src, steps).item();
  INFO("encoder term at the labels " << at_labels << ", uniform over the joints " << at_uniform
                                     << "; decoder term at the labels " << dec_at_labels);
  CHECK(std::abs(at_labels) < 1e-3);  // the 1e-6 inside the log keeps it from exactly 0
  CHECK(std::abs(dec_at_labels) < 1e-3);
  CHECK(at_uniform > 0.5);  // spreading every part over the whole rig costs
  auto bad = cfg;
  bad.decoder_attention_supervision = -0.1;
  CHECK_THROWS_WITH(bad.validate(), Catch::Contains("attention supervision weights"));
}

TEST_CASE("trajectory loss: decode_features' start-frame positions, finite-difference gradient", "[tokenizer]") {
  const auto& z = zoo_data();
  const index_t Tn = 24;
  const auto windows = data::make_windows(z.clips, Tn, Tn);
  auto b = normalized_batch(z.clips, {windows[1], windows[9]}, Tn, z.stats);  // two rigs, padded J
  const auto e = b.features.extents();
  const index_t B = e[0], J = e[2];
  // A prediction that differs from the truth everywhere, the root's turn and path included.
  Tensor<float, dynamic_shape<4>> pred = b.features;
  for (index_t i = 0; i < pred.size(); ++i) pred.data()[i] += 0.3f * static_cast<float>(std::sin(0.37 * static_cast<double>(i)));
  Tensor<float, dynamic_shape<4>> body({B, 1, J, 1});
  for (index_t i = 0; i < B; ++i)
    for (index_t j = 1; j < b.joint_counts[static_cast<std::size_t>(i)]; ++j) body(i, 0, j, 0) = 1.0f;
  // Reference: decode_features integrates every window from yaw 0 at the origin, which is the
  // window's start frame; the term compares root-relative heights, so the root's is taken off.
  auto world_of = [&](const Tensor<float, dynamic_shape<4>>& f, index_t i) {
    const index_t Jr = b.joint_counts[static_cast<std::size_t>(i)];
    Tensor<float, dynamic_shape<3>> one({Tn, Jr, feature_dim});
    for (index_t t = 0; t < Tn; ++t)
      for (index_t j = 0; j < Jr; ++j)
        for (index_t d = 0; d < feature_dim; ++d) one(t, j, d) = f(i, t, j, d);
    return decode_features(data::denormalize(one, z.stats)).positions;  // (T, Jr, 3)
  };
  double reference = 0;
  for (index_t i = 0; i < B; ++i) {
    const auto wp = world_of(pred, i), wt = world_of(b.features, i);
    for (index_t t = 0; t < Tn; ++t)
      for (index_t j = 1; j < b.joint_counts[static_cast<std::size_t>(i)]; ++j)
        for (int a = 0; a < 3; ++a) {
          const double dp = wp(t, j, a) - (a == 1 ? wp(t, 0, 1) : 0.0), dt = wt(t, j, a) - (a == 1 ? wt(t, 0, 1) : 0.0);
          const double d = std::abs(dp - dt);
          reference += d < 0.02 ? 0.5 * d * d / 0.02 : d - 0.01;
        }
  }
  reference /= static_cast<double>(B * Tn * J * 3);
  Tape<float> tape;
  const double got = model::trajectory_loss(tape, tape.constant(pred), tape.constant(b.features), body, z.stats).item();
  CHECK(reference > 0.01);
  CHECK(got == Approx(reference).epsilon(1e-3));
  Tape<float> same;
  CHECK(model::trajectory_loss(same, same.constant(b.features), same.constant(b.features), body, z.stats).item() == 0.0);

  // Gradient in double against central differences, at the root's turn and velocity and at
  // a joint's position, early and late in the window.
  Tensor<double, dynamic_shape<4>> pd({B, Tn, J, feature_dim}), xd({B, Tn, J, feature_dim}), bd({B, 1, J, 1});
  for (index_t i = 0; i < pd.size(); ++i) {
    pd.data()[i] = pred.data()[i];
    xd.data()[i] = b.features.data()[i];
  }
  for (index_t i = 0; i < bd.size(); ++i) bd.data()[i] = body.data()[i];
  Tensor<double, dynamic_shape<4>> grad({B, Tn, J, feature_dim});
  Tape<double> gt;
  backward(model::trajectory_loss(gt, gt.leaf<4>(pd, grad), gt.constant(xd), bd, z.stats));
  auto loss_at = [&](index_t i, index_t t, index_t j, index_t d, double v) {
    const double keep = pd(i, t, j, d);
    pd(i, t, j, d) = v;
    Tape<double> t2;
    const double l = model::trajectory_loss(t2, t2.constant(pd), t2.constant(xd), bd, z.stats).item();
    pd(i, t, j, d) = keep;
    return l;
  };
  const double eps = 1e-6;
  for (const auto& [i, t, j, d] : std::vector<std::array<index_t, 4>>{{0, 2, 0, 0}, {1, 15, 0, 0}, {0, 5, 0, 9}, {1, 3, 0, 11}, {0, 7, 3, 0}, {1, 20, 2, 2}}) {
    const double x0 = pd(i, t, j, d);
    const double fd = (loss_at(i, t, j, d, x0 + eps) - loss_at(i, t, j, d, x0 - eps)) / (2 * eps);
    INFO("b " << i << " t " << t << " j " << j << " d " << d);
    CHECK(grad(i, t, j, d) == Approx(fd).margin(1e-7).epsilon(1e-4));
    CHECK(std::abs(fd) > 1e-6);  // the entry matters
  }
}

TEST_CASE("rvq: nearest codes, straight-through gradient, commitment gradient, EMA, dead codes, dropout", "[tokenizer]") {
  Rng rng(3);
  model::ResidualVQ<float> vq(rng, 3, 16, 4, 0.9, 1.0);
  Tensor<float, dynamic_shape<2>> x({40, 4});
  fill_normal(x, rng);
  Tensor<float, dynamic_shape<2>> g({40, 4});
  Tape<float> tape;
  auto xv = tape.leaf<2>(x, g);
  Rng r2(9);
  auto q = vq(tape, xv, true, 0.0, r2);  // first training call initializes from the batch
  CHECK(q.stats.active_layers == 3);
  // Codes are the nearest ones of each layer's residual, and the value is their sum.
  tape.clear();
  g.fill(0);
  auto xe = tape.leaf<2>(x, g);
  auto qe = vq(tape, xe, false, 0.0, r2);
  const auto& cb = vq.codebook();
  for (index_t m = 0; m < 40; ++m) {
    float r[4], sum[4] = {0, 0, 0, 0};
    for (int k = 0; k < 4; ++k) r[k] = x(m, k);
    for (index_t l = 0; l < 3; ++l) {
      index_t best = 0;
      double bd = 1e300;
      for (index_t c = 0; c < 16; ++c) {
        double dd = 0;
        for (int k = 0; k < 4; ++k) dd += (r[k] - cb(l, c, k)) * (r[k] - cb(l, c, k));
        if (dd < bd) bd = dd, best = c;
      }
      CHECK(qe.codes(m, l) == best);
      for (int k = 0; k < 4; ++k) {
        r[k] -= cb(l, best, k);
        sum[k] += cb(l, best, k);
      }
    }
    for (int k = 0; k < 4; ++k) CHECK(qe.values.value()(m, k) == Approx(sum[k]).margin(1e-5));
  }
  // Straight-through: d(sum(w * values))/dx = w; commitment: 2 sum_q (r_q - c_q) / (Q M d).
  Tensor<float, dynamic_shape<2>> w({40, 4});
  fill_normal(w, rng);
  backward(sum(qe.values * tape.input(w)));
  for (index_t i = 0; i < w.size(); ++i) CHECK(g.data()[i] == Approx(w.data()[i]).margin(1e-6));
  tape.clear();
  g.fill(0);
  auto xc = tape.leaf<2>(x, g);
  auto qc = vq(tape, xc, false, 0.0, r2);
  backward(qc.commitment);
  const double eps = 1e-3;
  for (index_t i : {0, 17, 91}) {  // finite differences with the codes held (small steps keep them)
    const float keep = x.data()[i];
    auto loss_at = [&](float v) {
      x.data()[i] = v;
      Tape<float> t2;
      Tensor<float, dynamic_shape<2>> g2({40, 4});
      auto xx = t2.leaf<2>(x, g2);
      const double l = vq(t2, xx, false, 0.0, r2).commitment.item();
      x.data()[i] = keep;
      return l;
    };
    const double fd = (loss_at(keep + float(eps)) - loss_at(keep - float(eps))) / (2 * eps);
    CHECK(g.data()[i] == Approx(fd).margin(2e-4));
  }
  // EMA: repeated steps move each code to the mean of the vectors assigned to it, so the two
  // codes settle on the two cluster means (1.1, 0.9) and (-0.9, -1.1).
  {
    Rng r3(1);
    model::ResidualVQ<float> one(r3, 1, 2, 2, 0.5, 0.0);  // threshold 0: no resets
    Tensor<float, dynamic_shape<2>> pts({4, 2}, {1, 1, 1.2f, 0.8f, -1, -1, -0.8f, -1.2f});
    Tape<float> t3;
    Rng r4(2);
    for (int i = 0; i < 40; ++i) one(t3, t3.constant(pts), true, 0.0, r4);
    const auto& c = one.codebook();
    const index_t pos = c(0, 0, 0) > c(0, 1, 0) ? 0 : 1, neg = 1 - pos;
    CHECK(c(0, pos, 0) == Approx(1.1).margin(1e-3));
    CHECK(c(0, pos, 1) == Approx(0.9).margin(1e-3));
    CHECK(c(0, neg, 0) == Approx(-0.9).margin(1e-3));
    CHECK(c(0, neg, 1) == Approx(-1.1).margin(1e-3));
  }
  // Dead codes: a codebook far from the data gets reset onto batch vectors.
  {
    Rng r5(4);
    model::ResidualVQ<float> dead(r5, 1, 8, 2, 0.99, 1.0);
    Tape<float> t4;
    Tensor<float, dynamic_shape<2>> pts({64, 2});
    fill_normal(pts, r5);
    Rng r6(5);
    dead(t4, t4.constant(pts), true, 0.0, r6);  // init
    // Move the data far away: every code but the nearest goes unused, its EMA count decays
    // below the threshold within a few dozen steps, and it is reset onto a batch vector.
    pts += 100.0f;
    index_t resets = 0;
    for (int i = 0; i < 40; ++i) resets += dead(t4, t4.constant(pts), true, 0.0, r6).stats.resets;
    CHECK(resets >= 6);
    index_t near = 0;
    for (index_t c = 0; c < 8; ++c) near += dead.codebook()(0, c, 0) > 90 ? 1 : 0;
    CHECK(near >= 6);
  }
  // Quantizer dropout: with probability 1 some steps use fewer layers; unused layers are -1.
  {
    index_t fewer = 0;
    for (int i = 0; i < 20; ++i) {
      Tape<float> t5;
      auto res = vq(t5, t5.constant(x), true, 1.0, r2);
      if (res.stats.active_layers < 3) {
        ++fewer;
        CHECK(res.codes(0, 2) == -1);
      }
    }
    CHECK(fewer >= 5);
  }
}

namespace {

model::TrainingData tiny_data(int clips, std::uint64_t seed) {
  auto all = data::zoo_clips(clips, seed);
  auto split = data::split_by_character(all, 0.2, seed);
  model::TrainingData d;
  d.stats = data::compute_stats(split.train);
  d.train = std::move(split.train);
  d.validation = std::move(split.validation);
  return d;
}

// Up to 8 normalized validation windows of d.
data::Batch validation_batch(const model::PartTokenizer<float>& tok, const model::TrainingData& d) {
  const auto windows = data::make_windows(d.validation, tok.config().window, tok.config().window);
  std::vector<data::Window> w(windows.begin(), windows.begin() + std::min<std::ptrdiff_t>(8, std::ssize(windows)));
  auto b = data::make_batch(d.validation, w, tok.config().window);
  data::normalize(b, d.stats);
  return b;
}

// Mean over (sample, present slot k < 8) of the pooling attention mass that part k puts on
// the joints labelled with slot k: 1 when every part attends only to its own slot.
double slot_agreement(model::PartTokenizer<float>& tok, const model::TrainingData& d) {
  const auto b = validation_batch(tok, d);
  const auto src = model::skeleton_inputs(b);
  const auto att = tok.pooling_attention(b.features, src);  // (B T', K, J)
  const index_t B = b.size(), Ts = att.extents()[0] / B, J = att.extents()[2];
  double total = 0;
  index_t n = 0;
  for (index_t i = 0; i < B; ++i)
    for (index_t k = 0; k < 8; ++k) {
      double present = 0;
      for (index_t j = 0; j < J; ++j) present += src.part_labels(i, j, k);
      if (present <= 0) continue;
      for (index_t t = 0; t < Ts; ++t) {
        double mass = 0;
        for (index_t j = 0; j < J; ++j) mass += att(i * Ts + t, k, j) * src.part_labels(i, j, k);
        total += mass;
        ++n;
      }
    }
  return total / static_cast<double>(n);
}

// The decoder's side: mean over (sample, real labelled joint j, step) of the inverse-pooling
// attention mass that j puts on the part tokens of its own slots (weighted by its label):
// 1 when every joint reads only its own slot's token.
double decoder_slot_agreement(model::PartTokenizer<float>& tok, const model::TrainingData& d) {
  const auto b = validation_batch(tok, d);
  const auto src = model::skeleton_inputs(b);
  const auto att = tok.unpooling_attention(b.features, src);  // (B T', J, K)
  const index_t B = b.size(), Ts = att.extents()[0] / B;
  double total = 0;
  index_t n = 0;
  for (index_t i = 0; i < B; ++i)
    for (index_t j = 0; j < b.joint_counts[static_cast<std::size_t>(i)]; ++j) {
      double label = 0;
      for (index_t k = 0; k < 8; ++k) label += src.part_labels(i, j, k);
      if (label <= 0) continue;
      for (index_t t = 0; t < Ts; ++t) {
        double mass = 0;
        for (index_t k = 0; k < 8; ++k) mass += att(i * Ts + t, j, k) * src.part_labels(i, j, k) / label;
        total += mass;
        ++n;
      }
    }
  return total / static_cast<double>(n);
}

}  // namespace

// `steps` steps straight against half of them, a checkpoint at `path`, a fresh trainer resumed
// from it and the other half: every step's total loss the same, and finite.
static void check_resumes_exactly(const model::TokenizerConfig& cfg, const model::TrainingData& d, int steps,
                           const std::filesystem::path& path) {
  model::TokenizerTrainer straight(cfg, d, 5, steps);
  std::vector<double> a, b;
  for (int i = 0; i < steps; ++i) a.push_back(straight.step().total);
  {
    model::TokenizerTrainer first(cfg, d, 5, steps);
    for (int i = 0; i < steps / 2; ++i) b.push_back(first.step().total);
    first.save(path);
  }
  model::TokenizerTrainer second(cfg, d, 5, steps);
  second.resume(path);
  CHECK(second.steps() == steps / 2);
  for (int i = steps / 2; i < steps; ++i) b.push_back(second.step().total);
  for (int i = 0; i < steps; ++i) {
    CHECK(a[static_cast<std::size_t>(i)] == b[static_cast<std::size_t>(i)]);
    CHECK(std::isfinite(a[static_cast<std::size_t>(i)]));
  }
}

TEST_CASE("trainer: a checkpoint resumes exactly (the same losses as an uninterrupted run)", "[tokenizer]") {
  auto cfg = model::TokenizerConfig::named("tiny");
  cfg.batch = 4;
  const auto d = tiny_data(30, 11);
  const auto path = std::filesystem::temp_directory_path() / ("samor_resume_" + std::to_string(::getpid()) + ".safetensors");
  check_resumes_exactly(cfg, d, 8, path);
  // A checkpoint of another configuration is refused, naming the file.
  auto other = cfg;
  other.d_model = 16;
  model::TokenizerTrainer wrong(other, d, 5, 8);
  CHECK_THROWS_WITH(wrong.resume(path), Catch::Contains("another configuration"));
  // The normalization's floor on the 6D rotation features is a configuration field:
  // training_stats applies it, a run of another floor is refused naming the field, and a
  // configuration stored before the field existed reads 0 (no floor), as it was trained.
  auto floored = cfg;
  floored.rotation_std_floor = 0.25;
  auto floored_data = d;
  floored_data.stats = model::training_stats(floored, d.train);
  CHECK(floored_data.stats == data::compute_stats(d.train, 1e-4, 0.25));
  CHECK(!(floored_data.stats == d.stats));
  CHECK(model::training_stats(cfg, d.train) == d.stats);
  model::TokenizerTrainer other_floor(floored, floored_data, 5, 8);
  CHECK_THROWS_WITH(other_floor.resume(path), Catch::Contains("rotation_std_floor"));
  CHECK(model::config_from_json(model::to_json(floored)).rotation_std_floor == 0.25);
  CHECK(model::config_from_json(R"({"format":"samor.tokenizer_config","name":"tiny"})").rotation_std_floor == 0);
  floored.rotation_std_floor = -1;
  CHECK_THROWS_WITH(floored.validate(), Catch::Contains("rotation_std_floor"));
  // The trained model loads for inference with its normalization.
  const auto loaded = model::load_tokenizer(path);
  CHECK(loaded.stats == d.stats);
  CHECK(loaded.model->config().d_model == cfg.d_model);
  // Its exported form has the same identity (what a generator records), another model not.
  const auto exported = std::filesystem::path(path.string() + ".export.safetensors");
  model::save_tokenizer(exported, *loaded.model, loaded.stats, 4);
  CHECK(model::tokenizer_identity(exported) == model::tokenizer_identity(path));
  CHECK(model::tokenizer_identity(exported).rfind("h64:", 0) == 0);
  model::TokenizerTrainer fresh(cfg, d, 6, 8);
  const auto fresh_path = std::filesystem::path(path.string() + ".fresh.safetensors");
  fresh.save(fresh_path);
  CHECK(model::tokenizer_identity(fresh_path) != model::tokenizer_identity(path));
  // A configuration that does not parse: the error names the file it came from.
  const auto bad = std::filesystem::path(path.string() + ".bad.safetensors");
  {
    io::TrainingState st;
    st.metadata["tokenizer.config"] = "{\"format\": \"samor.tokenizer_config\", \"d_model\": -1}";
    st.metadata["tokenizer.stats"] = data::to_metadata(d.stats);
    io::save_checkpoint<float>(bad, nn::parameters<float>(*loaded.model), nullptr, st);
  }
  CHECK_THROWS_WITH(model::load_tokenizer(bad), Catch::StartsWith(bad.string() + ": ") && Catch::Contains("d_model must be >= 8"));
  for (const auto& p : {exported, fresh_path, bad}) std::filesystem::remove(p);
  std::filesystem::remove(path);
}

TEST_CASE("model soup: the mean of the parameters, the codebooks of one model", "[tokenizer]") {
  const auto cfg = model::TokenizerConfig::named("tiny");
  const auto& stats = zoo_data().stats;
  const auto dir = std::filesystem::temp_directory_path() / ("samor_soup_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  std::vector<std::filesystem::path> paths;
  std::vector<std::unique_ptr<model::PartTokenizer<float>>> models;
  for (int i = 0; i < 3; ++i) {
    models.push_back(std::make_unique<model::PartTokenizer<float>>(cfg, 11 + i));
    // Codebooks of their own (a fresh model's are not yet set): which one the soup has shows.
    for (const auto& b : nn::buffers<float>(*models.back()))
      for (index_t e = 0; e < b.size; ++e) b.value[e] = static_cast<float>(i + 1) + 0.001f * static_cast<float>(e % 7);
    paths.push_back(dir / ("m" + std::to_string(i) + ".safetensors"));
    model::save_tokenizer(paths.back(), *models.back(), stats, 100 * (i + 1));
  }
  for (const std::size_t from : {std::size_t{0}, std::size_t{2}}) {
    CAPTURE(from);
    const auto soup = model::average_tokenizers(paths, from);
    CHECK(soup.stats == stats);
    CHECK(model::to_json(soup.model->config()) == model::to_json(cfg));
    const auto sp = nn::parameters<float>(*soup.model);
    std::vector<std::vector<nn::ParamRef<float>>> mp;
    for (auto& m : models) mp.push_back(nn::parameters<float>(*m));
    REQUIRE(sp.size() == mp[0].size());
    std::size_t differing = 0, wrong = 0;
    for (std::size_t p = 0; p < sp.size(); ++p)
      for (index_t e = 0; e < sp[p].size; ++e) {
        const double mean = (static_cast<double>(mp[0][p].value[e]) + mp[1][p].value[e] + mp[2][p].value[e]) / 3.0;
        if (sp[p].value[e] != static_cast<float>(mean)) ++wrong;
        if (mp[0][p].value[e] != mp[1][p].value[e]) ++differing;
      }
    CHECK(wrong == 0);
    CHECK(differing > 1000);  // the seeds gave different weights: the mean is not trivially one of them
    const auto sb = nn::buffers<float>(*soup.model), fb = nn::buffers<float>(*models[from]);
    REQUIRE(sb.size() == fb.size());
    for (std::size_t b = 0; b < sb.size(); ++b)
      CHECK(std::equal(sb[b].value, sb[b].value + sb[b].size, fb[b].value));
  }
  // Refused, naming why: one model, a codebook index past them, another architecture or window,
  // another normalization.
  CHECK_THROWS_WITH(model::average_tokenizers({paths[0]}), Catch::Contains("two or more"));
  CHECK_THROWS_WITH(model::average_tokenizers(paths, 3), Catch::Contains("model 3 of 3"));
  // Losses and schedule may differ (fine-tunes with other settings); the soup has the first's.
  auto tuned_cfg = cfg;
  tuned_cfg.trajectory_weight = 2;
  tuned_cfg.root_augmentation = 0.5;
  model::PartTokenizer<float> tuned(tuned_cfg, 14);
  const auto tuned_path = dir / "tuned.safetensors";
  model::save_tokenizer(tuned_path, tuned, stats, 1);
  CHECK(model::to_json(model::average_tokenizers({paths[0], tuned_path}).model->config()) == model::to_json(cfg));
  for (int arm = 0; arm < 2; ++arm) {
    auto other_cfg = cfg;
    if (arm == 0) other_cfg.d_model = 2 * cfg.d_model;
    else other_cfg.window = 2 * cfg.window;
    model::PartTokenizer<float> other(other_cfg, 11);
    const auto other_path = dir / "other.safetensors";
    model::save_tokenizer(other_path, other, stats, 1);
    CHECK_THROWS_WITH(model::average_tokenizers({paths[0], other_path}),
                      Catch::Contains(other_path.string()) && Catch::Contains("another architecture") &&
                          Catch::Contains(arm == 0 ? "d_model" : "window"));
  }
  const auto other_path = dir / "other.safetensors";
  auto other_stats = stats;
  other_stats.root_mean[0] += 0.5f;
  model::save_tokenizer(other_path, *models[1], other_stats, 1);
  CHECK_THROWS_WITH(model::average_tokenizers({paths[0], other_path}), Catch::Contains("normalizes its features otherwise"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("trainer: batches drawn from joint groups train and resume exactly", "[tokenizer]") {
  auto cfg = model::TokenizerConfig::named("tiny");
  cfg.batch = 4;
  cfg.joint_groups = 3;
  const auto d = tiny_data(30, 12);
  const auto path = std::filesystem::temp_directory_path() / ("samor_groups_" + std::to_string(::getpid()) + ".safetensors");
  check_resumes_exactly(cfg, d, 6, path);
  // Another grouping is another configuration: resuming with it is refused by name.
  auto ungrouped = cfg;
  ungrouped.joint_groups = 1;
  model::TokenizerTrainer wrong(ungrouped, d, 5, 6);
  CHECK_THROWS_WITH(wrong.resume(path), Catch::Contains("joint_groups 3, not 1"));
  std::filesystem::remove(path);
}

TEST_CASE("trainer: a data-parallel job of 3 processes trains as one process with the whole batch", "[tokenizer]") {
  // Threads stand in for MPI processes (cli.mpi_data_parallel runs the real thing); root
  // augmentation and name dropout on, so every process's generators must stay in step.
  auto cfg = model::TokenizerConfig::named("tiny");
  cfg.batch = 7;  // split 3 + 2 + 2
  cfg.root_augmentation = 0.5;
  cfg.name_dropout = 0.3;
  const auto d = tiny_data(30, 13);
  const int threads_before = num_threads();
  set_num_threads(1);
  constexpr int steps = 6, N = 3;
  model::TokenizerTrainer alone(cfg, d, 9, steps);
  std::vector<model::TokenizerStepLog> expected;
  for (int i = 0; i < steps; ++i) expected.push_back(alone.step());
  const auto expected_val = alone.validate(20);

  test::ThreadJob job(N);
  std::vector<std::vector<model::TokenizerStepLog>> got(N);
  std::vector<model::TokenizerValidationLog> val(N);
  std::vector<std::uint64_t> hashes(N);
  const auto failures = job.run([&](Collective& member, int r) {
    model::TokenizerTrainer t(cfg, d, 9, steps);
    t.distribute(member);
    for (int i = 0; i < steps; ++i) got[static_cast<std::size_t>(r)].push_back(t.step());
    val[static_cast<std::size_t>(r)] = t.validate(20);
    t.check_replicas();
    hashes[static_cast<std::size_t>(r)] = t.replica_hash();
  });
  set_num_threads(threads_before);
  for (int r = 0; r < N; ++r) {
    INFO("process " << r);
    CHECK(failures[static_cast<std::size_t>(r)].empty());
    REQUIRE(got[static_cast<std::size_t>(r)].size() == static_cast<std::size_t>(steps));
    CHECK(hashes[static_cast<std::size_t>(r)] == hashes[0]);  // identical replicas
  }
  const auto near = [](double a, double b) { return std::abs(a - b) <= 1e-4 * std::max({std::abs(a), std::abs(b), 1e-3}); };
  int resets = 0;
  for (int i = 0; i < steps; ++i) {
    const auto& e = expected[static_cast<std::size_t>(i)];
    const auto& g = got[1][static_cast<std::size_t>(i)];  // every process logs the job's terms
    INFO("step " << i + 1);
    CHECK(near(g.total, e.total));
    CHECK(near(g.reconstruction, e.reconstruction));
    CHECK(near(g.position, e.position));
    CHECK(near(g.trajectory, e.trajectory));
    CHECK(near(g.commitment, e.commitment));
    CHECK(near(g.attention, e.attention));
    CHECK(near(g.grad_norm, e.grad_norm));
    CHECK(g.resets == e.resets);
    CHECK(g.active_layers == e.active_layers);
    CHECK(g.perplexity == Approx(e.perplexity).epsilon(1e-9));
    resets += static_cast<int>(e.resets);
  }
  CHECK(resets > 0);  // the reset path ran
  CHECK(val[2].windows == expected_val.windows);
  CHECK(val[2].nmpjpe == Approx(expected_val.nmpjpe).epsilon(1e-4));
  // More processes than the batch has windows: refused.
  test::ThreadJob big(8);
  model::TokenizerTrainer t(cfg, d, 9, steps);
  CHECK_THROWS_WITH(t.distribute(big.member(0)), Catch::Contains("8 processes for a batch of 7 windows"));
}

TEST_CASE("trainer: replicas on the threads of one process train as the job of processes does", "[tokenizer]") {
  // ThreadReplicas (what `samor train` runs by default on several threads): the same steps,
  // bit for bit, as 3 trainers distributed over a job of 3 by hand, whatever the pool's size.
  auto cfg = model::TokenizerConfig::named("tiny");
  cfg.batch = 7;
  cfg.root_augmentation = 0.5;
  cfg.name_dropout = 0.3;
  const auto d = tiny_data(30, 13);
  constexpr int steps = 4, N = 3;
  const int threads_before = num_threads();
  set_num_threads(1);
  test::ThreadJob job(N);
  std::vector<model::TokenizerStepLog> by_hand;
  model::TokenizerValidationLog by_hand_val;
  const auto failures = job.run([&](Collective& member, int r) {
    model::TokenizerTrainer t(cfg, d, 9, steps);
    t.distribute(member);
    for (int i = 0; i < steps; ++i) {
      const auto s = t.step();
      if (r == 0) by_hand.push_back(s);
    }
    const auto v = t.validate(20);
    if (r == 0) by_hand_val = v;
  });
  for (const auto& f : failures) CHECK(f.empty());
  set_num_threads(2);  // the pool has threads; the replicas use none of them
  {
    model::ThreadReplicas<model::TokenizerTrainer> replicas(N, [&](int) { return std::make_unique<model::TokenizerTrainer>(cfg, d, 9, steps); });
    REQUIRE(replicas.size() == N);
    CHECK(replicas.primary().job().size() == N);
    for (int i = 0; i < steps; ++i) {
      const auto s = replicas.step();
      const auto& e = by_hand[static_cast<std::size_t>(i)];
      INFO("step " << i + 1);
      CHECK(s.step == i + 1);
      CHECK(s.total == e.total);
      CHECK(s.reconstruction == e.reconstruction);
      CHECK(s.grad_norm == e.grad_norm);
      CHECK(s.perplexity == e.perplexity);
    }
    CHECK(replicas.steps() == steps);
    const auto v = replicas.validate(20);
    CHECK(v.nmpjpe == by_hand_val.nmpjpe);
    CHECK(v.total == by_hand_val.total);
    replicas.check_replicas();
    for (int r = 1; r < N; ++r) CHECK(replicas.replica(r).replica_hash() == replicas.primary().replica_hash());
    replicas.set_trained_seconds(12.5);
    CHECK(replicas.replica(2).trained_seconds() == 12.5);
  }
  set_num_threads(threads_before);
}

TEST_CASE("trainer: a short run on the zoo cuts the reconstruction error by a clear factor", "[tokenizer][long]") {
  auto cfg = model::TokenizerConfig::named("tiny");
  const auto d = tiny_data(60, 3);
  model::TokenizerTrainer t(cfg, d, 2, 300);
  const auto before = t.validate();  // untrained, on characters it will never see
  double first = 0, last = 0;
  for (int i = 0; i < 300; ++i) {
    const auto s = t.step();
    REQUIRE(std::isfinite(s.total));
    if (i < 20) first += s.position / 20;
    if (i >= 280) last += s.position / 20;
  }
  const auto after = t.validate();
  INFO("position loss " << first << " -> " << last << "; validation nMPJPE " << before.nmpjpe << " -> " << after.nmpjpe);
  CHECK(last < first / 3);
  CHECK(after.nmpjpe < before.nmpjpe / 2);
}

// [long]: 300 training steps; the sanitizer build checks the products themselves (tests/core).
TEST_CASE("trainer: bf16 and fp32 runs of one seed end within a stated margin", "[tokenizer][precision][long]") {
  if (!bf16_matmul_supported()) {
    WARN("this CPU has no AVX512-BF16: bf16 training runs at fp32 here (core tests check that)");
    return;
  }
  auto cfg = model::TokenizerConfig::named("tiny");
  const auto d = tiny_data(40, 21);
  constexpr int steps = 150;
  // The mean position loss of the last 20 steps, the validation nMPJPE and the first step's loss.
  struct Run {
    double first = 0, last = 0, nmpjpe = 0;
  };
  auto train = [&](MatmulPrecision p) {
    const MatmulPrecisionScope scope(p);
    model::TokenizerTrainer t(cfg, d, 3, steps);
    Run r;
    for (int i = 0; i < steps; ++i) {
      const auto s = t.step();
      REQUIRE(std::isfinite(s.total));
      if (i == 0) r.first = s.total;
      if (i >= steps - 20) r.last += s.position / 20;
    }
    r.nmpjpe = t.validate().nmpjpe;
    // The checkpoint records what the products ran at (a resumed `samor train` continues at it).
    const auto path = std::filesystem::temp_directory_path() /
                      ("samor_precision_" + std::to_string(::getpid()) + std::string(to_string(p)) + ".safetensors");
    t.save(path);
    CHECK(io::SafetensorsFile::open(path).metadata().at("tokenizer.matmul_precision") == to_string(p));
    std::filesystem::remove(path);
    return r;
  };
  const Run fp32 = train(MatmulPrecision::fp32), bf16 = train(MatmulPrecision::bf16);
  INFO("position loss of the last 20 steps: fp32 " << fp32.last << ", bf16 " << bf16.last << "; validation nMPJPE: fp32 "
                                                   << fp32.nmpjpe << ", bf16 " << bf16.nmpjpe);
  CHECK(bf16.first != fp32.first);  // the products really ran at bf16
  CHECK(std::abs(bf16.first - fp32.first) < 1e-2 * fp32.first);
  // The margin: within 10 % of the fp32 run's loss and validation error after 150 steps.
  CHECK(std::abs(bf16.last - fp32.last) < 0.10 * fp32.last);
  CHECK(std::abs(bf16.nmpjpe - fp32.nmpjpe) < 0.10 * fp32.nmpjpe);
}

TEST_CASE("attention supervision makes the pooling attention follow the part slots", "[tokenizer][long]") {
  const auto d = tiny_data(60, 4);
  auto run = [&](double lambda) {
    auto cfg = model::TokenizerConfig::named("tiny");
    cfg.attention_supervision = lambda;
    model::TokenizerTrainer t(cfg, d, 6, 150);
    for (int i = 0; i < 150; ++i) t.step();
    return slot_agreement(t.model(), t.data());
  };
  const double with = run(0.5), without = run(0.0);
  INFO("slot agreement with supervision " << with << ", without " << without);
  CHECK(with > 0.5);
  CHECK(with > 2 * without);
}

TEST_CASE("decoder attention supervision makes each joint read its own slot's part token", "[tokenizer][long]") {
  const auto d = tiny_data(60, 4);
  auto run = [&](double lambda) {
    auto cfg = model::TokenizerConfig::named("tiny");
    cfg.decoder_attention_supervision = lambda;
    model::TokenizerTrainer t(cfg, d, 6, 150);
    double term = 0;
    for (int i = 0; i < 150; ++i) term = t.step().decoder_attention;
    if (lambda == 0) CHECK(term == 0);  // not computed when off
    return decoder_slot_agreement(t.model(), t.data());
  };
  const double with = run(0.5), without = run(0.0);
  INFO("decoder slot agreement with supervision " << with << ", without " << without);
  CHECK(with > 0.5);
  CHECK(with > 2 * without);
}

TEST_CASE("slot attention prior: untrained, parts read their slots' joints and joints their slots' tokens", "[tokenizer]") {
  const auto d = tiny_data(30, 5);
  auto agreement = [&](bool prior) {
    auto cfg = model::TokenizerConfig::named("tiny");
    cfg.slot_attention_prior = prior;
    model::PartTokenizer<float> tok(cfg, 4);
    return std::pair{slot_agreement(tok, d), decoder_slot_agreement(tok, d)};
  };
  const auto [enc_with, dec_with] = agreement(true);
  const auto [enc_without, dec_without] = agreement(false);
  INFO("pooling agreement " << enc_with << " with the prior, " << enc_without << " without; inverse pooling "
                            << dec_with << " with, " << dec_without << " without");
  CHECK(enc_with > 0.4);
  CHECK(enc_with > 2 * enc_without);
  CHECK(dec_with > 0.4);
  CHECK(dec_with > 2 * dec_without);
  // K = 1 has no slots to read: the option changes nothing there.
  auto cfg = model::TokenizerConfig::named("tiny");
  cfg.parts = 1;
  model::PartTokenizer<float> plain(cfg, 4);
  cfg.slot_attention_prior = true;
  model::PartTokenizer<float> flagged(cfg, 4);
  const auto b = validation_batch(plain, d);
  const auto src = model::skeleton_inputs(b);
  const auto c1 = plain.encode_codes(b.features, src), c2 = flagged.encode_codes(b.features, src);
  for (index_t i = 0; i < c1.size(); ++i) REQUIRE(c1.data()[i] == c2.data()[i]);
}

TEST_CASE("clip codec: reconstruction without the codebook, the inverse pooling's entropy", "[tokenizer]") {
  const auto& z = zoo_data();
  const auto& clip = z.clips[2];
  auto cfg = model::TokenizerConfig::named("tiny");
  model::PartTokenizer<float> tok(cfg, 8);
  model::ClipCodec<float> codec(tok, z.stats, 4);
  const auto unq = codec.reconstruct_unquantized(clip);
  const auto quant = codec.decode(codec.encode(clip), clip);
  REQUIRE(unq.extents() == extents_t<3>{clip.frames(), clip.joints(), feature_dim});
  double differ = 0;
  for (index_t i = 0; i < unq.size(); ++i) {
    REQUIRE(std::isfinite(unq.data()[i]));
    differ = std::max(differ, double(std::abs(unq.data()[i] - quant.data()[i])));
  }
  CHECK(differ > 1e-4);  // an untrained codebook is far from the tokens
  // One window by hand: encode, then decode the continuous tokens.
  const auto x = data::normalize(codec.windows_of(clip.features, {0}), z.stats);
  const auto src = model::skeleton_inputs(std::vector<const data::MotionClip*>{&clip});
  const auto direct = tok.reconstruct_unquantized(x, src);
  const auto first = data::normalize(unq, z.stats);
  // Batched with other windows, denormalized and normalized again: equal to float rounding
  // (over the first half window, which no other window overlaps).
  for (index_t t = 0; t < codec.hop(); ++t)
    for (index_t j = 0; j < clip.joints(); ++j)
      for (index_t d = 0; d < feature_dim; ++d) REQUIRE(first(t, j, d) == Approx(direct(0, t, j, d)).margin(1e-3));
  // Entropy in [0, log K]; the slot prior concentrates each joint's reading.
  const double spread = codec.unpooling_entropy(clip);
  auto with_prior = cfg;
  with_prior.slot_attention_prior = true;
  model::PartTokenizer<float> prior_tok(with_prior, 8);
  model::ClipCodec<float> prior_codec(prior_tok, z.stats, 4);
  const double focused = prior_codec.unpooling_entropy(clip);
  INFO("entropy " << spread << " without the prior, " << focused << " with it");
  CHECK(spread > 0);
  CHECK(spread <= std::log(8.0) + 1e-6);
  CHECK(focused < spread - 0.3);
  cfg.parts = 0;
  model::PartTokenizer<float> per_joint(cfg, 8);
  model::ClipCodec<float> pj_codec(per_joint, z.stats, 4);
  CHECK_THROWS_AS(pj_codec.unpooling_entropy(clip), samor::error);
  CHECK(pj_codec.reconstruct_unquantized(clip).extents() == unq.extents());
}

TEST_CASE("clip codec: whole clips transfer to another rig as BVH our reader reads, round trip, compose", "[tokenizer]") {
  auto cfg = model::TokenizerConfig::named("tiny");
  model::PartTokenizer<float> tok(cfg, 8);
  const auto& z = zoo_data();
  model::ClipCodec<float> codec(tok, z.stats, 4);
  const auto& a = z.clips[0];
  const auto& b = z.clips[1];
  REQUIRE(a.frames() > cfg.window);  // several windows, the last one shifted
  const auto starts = codec.window_starts(a.frames());
  CHECK(starts.front() == 0);
  CHECK(starts.back() == a.frames() - cfg.window);
  // windows_of / stitch invert each other.
  const auto w = codec.windows_of(a.features, starts);
  const auto back = codec.stitch(w, starts, a.frames());
  for (index_t i = 0; i < back.size(); ++i) REQUIRE(back.data()[i] == a.features.data()[i]);
  const auto codes = codec.encode(a);
  CHECK(codes.codes.extents()[0] == static_cast<index_t>(starts.size()));
  const auto on_b = codec.decode(codes, b);  // (T_a, J_b, 13)
  CHECK(on_b.extents() == extents_t<3>{a.frames(), b.joints(), feature_dim});
  const auto decoded = decode_features(on_b);
  IkOptions ik;
  ik.use_rotations = false;
  const Motion m = motion_from_positions(b.skeleton, b.frame, decoded, ik);
  const auto text = io::format_bvh(b.skeleton, m);
  const auto parsed = io::parse_bvh(text, "transfer.bvh");
  CHECK(parsed.skeleton.joint_count() == b.joints());
  CHECK(parsed.motion.frames() == a.frames());
  for (index_t i = 0; i < parsed.motion.data.size(); ++i) REQUIRE(std::isfinite(parsed.motion.data.data()[i]));
  const auto rt = codec.round_trip(a, b);
  CHECK(rt.extents() == a.features.extents());
  const auto composed = codec.compose(a, b, {static_cast<index_t>(PartSlot::front_left)}, z.clips[2]);
  CHECK(composed.extents() == extents_t<3>{std::min(a.frames(), b.frames()), z.clips[2].joints(), feature_dim});
  // Per-joint tokens need their source skeleton to decode.
  auto pj = cfg;
  pj.parts = 0;
  model::PartTokenizer<float> joint_tok(pj, 8);
  model::ClipCodec<float> joint_codec(joint_tok, z.stats);
  const auto jc = joint_codec.encode(a);
  CHECK(jc.codes.extents()[2] == a.joints());
  CHECK_THROWS_WITH(joint_codec.decode(jc, b), Catch::Contains("source skeleton"));
  CHECK(joint_codec.decode(jc, b, &a).extents() == extents_t<3>{a.frames(), b.joints(), feature_dim});
}

TEST_CASE("clip codec: windows overlap by half, one code a step from its most central window, frames blended", "[tokenizer]") {
  auto cfg = model::TokenizerConfig::named("tiny");  // window 16 frames, a step every 4
  model::PartTokenizer<float> tok(cfg, 8);
  const auto& z = zoo_data();
  model::ClipCodec<float> codec(tok, z.stats, 3);  // chunks of 3 windows: the chunking is not what is tested
  const auto& a = z.clips[0];
  const auto& b = z.clips[1];
  const index_t w = cfg.window, ds = cfg.downsample, Tw = w / ds;
  REQUIRE(a.frames() > 3 * w);
  REQUIRE(codec.overlap());
  CHECK(codec.hop() == w / 2);
  // Starts half a window apart, the last one shifted to end at the last frame.
  const auto starts = codec.window_starts(a.frames());
  REQUIRE(starts.size() >= 6);
  CHECK(starts.front() == 0);
  CHECK(starts.back() == a.frames() - w);
  for (std::size_t i = 1; i + 1 < starts.size(); ++i) CHECK(starts[i] - starts[i - 1] == w / 2);
  // windows_of / stitch still invert each other (a blend of equal values is the value).
  const auto back = codec.stitch(codec.windows_of(a.features, starts), starts, a.frames());
  for (index_t i = 0; i < back.size(); ++i) REQUIRE(back.data()[i] == a.features.data()[i]);

  // Encoding: windows on whole steps; each step's code is the one its most central window
  // gives it (the later window on a tie), in every window that holds it.
  const auto codes = codec.encode(a);
  const index_t S = (a.frames() + ds - 1) / ds;
  CHECK(codes.frames == a.frames());
  CHECK(codes.starts == codec.window_starts(S * ds));
  const auto raw = codec.encode_windows(data::normalize(codec.windows_of(a.features, codes.starts), z.stats), a);  // (W, Tw, K, Q)
  const auto e = raw.extents();
  index_t disagreeing = 0;  // steps whose two windows' own codes differ: what the choice decides
  for (index_t s = 0; s < S; ++s) {
    index_t best = -1, best_central = -1;
    std::vector<index_t> holders;
    for (index_t i = 0; i < e[0]; ++i) {
      const index_t t = s - codes.starts[static_cast<std::size_t>(i)] / ds;
      if (t < 0 || t >= Tw) continue;
      holders.push_back(i);
      const index_t central = std::min(t, Tw - 1 - t);
      if (central >= best_central) best = i, best_central = central;
    }
    REQUIRE(!holders.empty());
    const index_t tb = s - codes.starts[static_cast<std::size_t>(best)] / ds;
    bool differs = false;
    for (index_t i : holders) {
      const index_t t = s - codes.starts[static_cast<std::size_t>(i)] / ds;
      for (index_t k = 0; k < e[2]; ++k)
        for (index_t q = 0; q < e[3]; ++q) {
          REQUIRE(codes.codes(i, t, k, q) == raw(best, tb, k, q));
          differs = differs || raw(i, t, k, q) != raw(best, tb, k, q);
        }
    }
    disagreeing += differs;
  }
  CHECK(disagreeing > 0);

  // Decoding: each frame the weighted mean of the windows holding it, frame t of a window
  // weighted min(t + 1, window - t); by hand here.
  const auto on_b = codec.decode(codes, b);  // (T_a, J_b, 13)
  const auto dec = data::denormalize(codec.decode_windows(codes.codes, b), z.stats);  // (W, w, J_b, 13)
  const index_t row = b.joints() * feature_dim;
  REQUIRE(on_b.extents() == extents_t<3>{a.frames(), b.joints(), feature_dim});
  double worst = 0, seam = 0;
  for (index_t f = 0; f < a.frames(); ++f)
    for (index_t k = 0; k < row; ++k) {
      double sum = 0, weight = 0, lo = 1e30, hi = -1e30;
      for (index_t i = 0; i < e[0]; ++i) {
        const index_t t = f - codes.starts[static_cast<std::size_t>(i)];
        if (t < 0 || t >= w) continue;
        const double x = dec.data()[(i * w + t) * row + k], wt = static_cast<double>(std::min(t + 1, w - t));
        sum += wt * x, weight += wt, lo = std::min(lo, x), hi = std::max(hi, x);
      }
      worst = std::max(worst, std::abs(sum / weight - static_cast<double>(on_b.data()[f * row + k])));
      seam = std::max(seam, hi - lo);
    }
  CHECK(worst < 1e-5);
  CHECK(seam > 1e-3);  // the windows do disagree, so the blend is not vacuous
  // The code sequence decodes through the same windows: decode_sequence is decode.
  const auto seq = codec.encode_steps(a);  // (S, K, Q)
  REQUIRE(seq.extents()[0] == S);
  const auto via_seq = codec.decode_sequence(seq, b);  // (S ds, J_b, 13)
  for (index_t i = 0; i < on_b.size(); ++i) REQUIRE(via_seq.data()[i] == on_b.data()[i]);

  // Off: windows side by side, each window's own codes, each frame from the last window.
  codec.set_overlap(false);
  CHECK(codec.hop() == w);
  const auto side = codec.window_starts(a.frames());
  for (std::size_t i = 1; i + 1 < side.size(); ++i) CHECK(side[i] - side[i - 1] == w);
  const auto plain = codec.encode(a);
  CHECK(plain.starts == side);
  const auto plain_raw = codec.encode_windows(data::normalize(codec.windows_of(a.features, side), z.stats), a);
  for (index_t i = 0; i < plain_raw.size(); ++i) REQUIRE(plain.codes.data()[i] == plain_raw.data()[i]);
  const auto plain_dec = data::denormalize(codec.decode_windows(plain.codes, b), z.stats);
  const auto plain_b = codec.decode(plain, b);
  for (index_t f = 0; f < a.frames(); ++f) {
    std::size_t last = 0;
    for (std::size_t i = 0; i < side.size(); ++i)
      if (side[i] <= f) last = i;
    for (index_t k = 0; k < row; ++k)
      REQUIRE(plain_b.data()[f * row + k] == plain_dec.data()[(static_cast<index_t>(last) * w + f - side[last]) * row + k]);
  }
}

TEST_CASE("clip codec: a rig decodes the same whichever of its clips names it (standing anchor)", "[tokenizer]") {
  // One zoo character, two motions: the target rig given by either clip. The standing-pose
  // anchor is a property of the rig, so the decoded motion is the same; each clip's frame 0
  // (the anchor before, "first_frame") makes it depend on what the target file happens to do.
  Rng rng(5);
  const zoo::Character dog = zoo::make_character(zoo::Family::quadruped, rng);
  const auto motions = zoo::motions_for(zoo::Family::quadruped);
  REQUIRE(motions.size() >= 2);
  const auto walk = zoo::make_clip(dog, zoo::random_spec(motions[0], rng), rng);
  const auto other = zoo::make_clip(dog, zoo::random_spec(motions[1], rng), rng);
  const auto as_walk = data::make_clip(dog.skeleton, walk.motion, "zoo/walk", walk.caption);
  const auto as_other = data::make_clip(dog.skeleton, other.motion, "zoo/other", other.caption);
  REQUIRE(as_walk.character == as_other.character);
  const auto& z = zoo_data();
  const auto& source = z.clips[0];
  double first_frame_gap = 0;
  for (const char* anchor : {"standing", "first_frame"}) {
    INFO(anchor);
    auto cfg = model::TokenizerConfig::named("tiny");
    cfg.anchor_pose = anchor;
    model::PartTokenizer<float> tok(cfg, 8);
    model::ClipCodec<float> codec(tok, z.stats, 4);
    const auto codes = codec.encode(source);
    const auto a = codec.decode(codes, as_walk), b = codec.decode(codes, as_other);  // (T, J, 13) each
    REQUIRE(a.extents() == b.extents());
    double gap = 0;
    for (index_t i = 0; i < a.size(); ++i) gap = std::max(gap, static_cast<double>(std::abs(a.data()[i] - b.data()[i])));
    if (std::string(anchor) == "standing") CHECK(gap == 0.0);
    else first_frame_gap = gap;
  }
  CHECK(first_frame_gap > 1e-3);
  // The anchor pose is part of the configuration: stored and read back, and a configuration
  // stored before the field existed reads "first_frame" (what it was trained with).
  auto cfg = model::TokenizerConfig::named("tiny");
  CHECK(cfg.anchor_pose == "standing");
  CHECK(model::config_from_json(model::to_json(cfg)).anchor_pose == "standing");
  CHECK(model::config_from_json(R"({"format":"samor.tokenizer_config","name":"tiny"})").anchor_pose == "first_frame");
  cfg.anchor_pose = "frame_zero";
  CHECK_THROWS_WITH(cfg.validate(), Catch::Contains("anchor_pose must be"));
}

TEST_CASE("clip codec: code sequences for the generator invert the windowing", "[tokenizer]") {
  auto tcfg = model::TokenizerConfig::named("tiny");
  model::PartTokenizer<float> tok(tcfg, 2);
  auto clips = data::zoo_clips(3, 21);
  const auto stats = data::compute_stats(clips);
  model::ClipCodec<float> codec(tok, stats);
  for (const auto& clip : clips) {
    const auto seq = codec.encode_sequence(clip);
    const index_t S = clip.frames() / 4;
    REQUIRE(seq.extents() == extents_t<3>{S, 8, 2});
    // The first window's codes are the sequence's first steps; the last window's its last.
    const auto w = codec.encode(clip);
    for (index_t t = 0; t < 4; ++t)
      for (index_t k = 0; k < 8; ++k) CHECK(seq(t, k, 0) == w.codes(0, t, k, 0));
    const auto f = codec.decode_sequence(seq, clip);
    CHECK(f.extents() == extents_t<3>{S * 4, clip.joints(), 13});
    for (index_t i = 0; i < f.size(); ++i) REQUIRE(std::isfinite(f.data()[i]));
    // A short sequence (fewer steps than a window) decodes to its own length.
    const Tensor<index_t, dynamic_shape<3>> two = slice(seq, 0, 0, 2).eval();
    CHECK(codec.decode_sequence(two, clip).extents() == extents_t<3>{8, clip.joints(), 13});
  }
}
