// SPDX-License-Identifier: MIT
// The library API (samor/api.hpp): clips and rigs read and written, the Tokenizer facade
// against the ClipCodec it wraps, Generator loading (recorded tokenizer, identity, text) and
// generation/editing, the training-clip loader. References: the lower-level calls the facade
// stands for, and files written here.

#include "catch.hpp"

#include <filesystem>
#include <fstream>
#include <string>
#include <unistd.h>

#include <samor/samor.hpp>

using namespace samor;
namespace fs = std::filesystem;

namespace {

// A scratch directory removed at the end of a test.
struct Scratch {
  fs::path dir;
  explicit Scratch(const std::string& name)
      : dir(fs::temp_directory_path() / ("samor_api_" + name + "_" + std::to_string(::getpid()))) {
    fs::remove_all(dir);
    fs::create_directories(dir);
  }
  ~Scratch() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
};

// Zoo clips of four families written as BVH files; returns their paths.
std::vector<fs::path> write_zoo(const fs::path& dir, int count, std::uint64_t seed) {
  std::vector<fs::path> out;
  Rng rng(seed);
  const zoo::Family families[] = {zoo::Family::biped, zoo::Family::quadruped, zoo::Family::bird, zoo::Family::hexapod};
  for (int i = 0; i < count; ++i) {
    const auto f = families[i % 4];
    const auto c = zoo::make_clip(f, zoo::motions_for(f).front(), rng);
    const auto p = dir / (std::string(zoo::family_name(f)) + "_walk_" + std::to_string(i) + ".bvh");
    io::write_bvh(p, c.character.skeleton, c.motion);
    out.push_back(p);
  }
  return out;
}

// A tiny untrained tokenizer saved as a shipped model folder would hold it.
fs::path save_tiny_tokenizer(const fs::path& file, std::uint64_t seed) {
  auto cfg = model::TokenizerConfig::named("tiny");
  model::PartTokenizer<float> tok(cfg, seed);
  const auto stats = data::compute_stats(data::zoo_clips(8, 3, static_cast<double>(cfg.fps)));
  model::save_tokenizer(file, tok, stats, 0);
  return file;
}

}  // namespace

TEST_CASE("api: read_clip reads a BVH file as it was written, the model's view made once", "[api]") {
  Scratch s("read");
  const auto files = write_zoo(s.dir, 2, 7);
  const auto bvh = io::read_bvh(files[0]);
  const Clip c = read_clip(files[0]);
  CHECK(c.source() == files[0].string());
  CHECK(c.caption() == data::caption_from_path(files[0].filename()));
  CHECK(c.joints() == bvh.skeleton.joint_count());
  CHECK(c.frames() == bvh.motion.frames());
  CHECK(c.fps() == Approx(bvh.motion.fps()));
  CHECK(c.warnings().empty());
  // The model's view is data::make_clip's, made once and shared by copies.
  const auto& mc = c.at(20);
  const auto ref = data::make_clip(bvh.skeleton, bvh.motion, files[0].string(), c.caption(), 20);
  REQUIRE(mc.features.extents() == ref.features.extents());
  CHECK(std::equal(mc.features.data(), mc.features.data() + mc.features.size(), ref.features.data()));
  CHECK(mc.character == ref.character);
  const Clip copy = c;
  CHECK(&copy.at(20) == &mc);
  CHECK(&c.at(30) != &mc);
  CHECK(c.at(30).frame.fps == 30);
  // Positions are forward kinematics of the file's motion.
  const auto pos = c.positions();
  const auto fk = forward_kinematics(bvh.skeleton, bvh.motion).positions;
  CHECK(pos.extents() == fk.extents());
  CHECK(std::equal(pos.data(), pos.data() + pos.size(), fk.data()));
  // Written back, it reads the same.
  write_bvh(s.dir / "again.bvh", c);
  const Clip again = read_clip(s.dir / "again.bvh");
  CHECK(again.frames() == c.frames());
  double worst = 0;
  for (index_t i = 0; i < c.motion().data.size(); ++i)
    worst = std::max(worst, std::abs(again.motion().data.data()[i] - c.motion().data.data()[i]));
  CHECK(worst < 1e-6);
}

TEST_CASE("api: read_clip is strict by default and lenient on request, with the warnings handed over", "[api]") {
  Scratch s("strict");
  const auto files = write_zoo(s.dir, 1, 8);
  std::string text;
  {
    std::ifstream f(files[0]);
    text.assign(std::istreambuf_iterator<char>(f), {});
  }
  // One frame fewer than the header promises.
  const auto cut_at = text.rfind('\n', text.size() - 2);
  const auto bad = s.dir / "short.bvh";
  std::ofstream(bad) << text.substr(0, cut_at + 1);
  CHECK_THROWS_AS(read_clip(bad), parse_error);
  CHECK_THROWS_WITH(read_clip(bad), Catch::Contains(bad.string() + ":"));
  int seen = 0;
  ReadOptions lenient;
  lenient.lenient = true;
  lenient.on_warning = [&](const std::string&) { ++seen; };
  const Clip c = read_clip(bad, lenient);
  CHECK(!c.warnings().empty());
  CHECK(seen == static_cast<int>(c.warnings().size()));
  CHECK(c.frames() == io::read_bvh(files[0]).motion.frames() - 1);
  CHECK_THROWS_AS(read_clip(s.dir / "missing.bvh"), io_error);
}

TEST_CASE("api: a rig from a skeleton alone stands in its rest pose", "[api]") {
  Rng rng(4);
  const auto c = zoo::make_clip(zoo::Family::quadruped, zoo::motions_for(zoo::Family::quadruped).front(), rng);
  const Rig rig(c.character.skeleton, "dog");
  CHECK(rig.clip().frames() == 1);
  CHECK(rig.joints() == c.character.skeleton.joint_count());
  const auto pos = rig.clip().positions();
  const auto rest = rest_positions(c.character.skeleton);
  for (index_t j = 0; j < rig.joints(); ++j)
    for (int a = 0; a < 3; ++a) CHECK(pos(0, j, a) == Approx(rest(j, a)).margin(1e-12));
  CHECK(rig.at(20).frames() == 1);
}

// The first `frames` frames of a zoo clip relabelled to `fps` (no resampling when the model reads it).
Clip clip_at_rate(zoo::Family family, std::uint64_t seed, double fps, index_t frames) {
  Rng rng(seed);
  const auto c = zoo::make_clip(family, zoo::motions_for(family).front(), rng);
  Motion m;
  m.frame_time = 1.0 / fps;
  const index_t C = c.character.skeleton.channel_count();
  m.data = Tensor<double, dynamic_shape<2>>({frames, C});
  for (index_t t = 0; t < frames; ++t)
    for (index_t ch = 0; ch < C; ++ch) m.data(t, ch) = c.motion.data(std::min(t, c.motion.frames() - 1), ch);
  return Clip(c.character.skeleton, std::move(m), std::string(zoo::family_name(family)), "a walk");
}

TEST_CASE("api: Tokenizer encodes and decodes as the ClipCodec it wraps", "[api]") {
  Scratch s("tok");
  const auto file = save_tiny_tokenizer(s.dir / "tokenizer.safetensors", 5);
  auto tok = Tokenizer::load(file);
  const index_t ds = tok.downsample(), w = tok.config().window;
  model::ClipCodec<float> codec(tok.model(), tok.stats());
  const Clip b = clip_at_rate(zoo::Family::quadruped, 2, tok.fps(), w);
  const auto& mb = b.at(tok.fps());
  // Whole windows: the token sequence decodes to the window path's features, bit for bit.
  const Clip a = clip_at_rate(zoo::Family::biped, 1, tok.fps(), 2 * w);
  const auto& ma = a.at(tok.fps());
  REQUIRE(ma.frames() == 2 * w);
  const auto codes = tok.encode(a);
  CHECK(codes.steps() == 2 * w / ds);
  CHECK(codes.tokens() == tok.parts());
  CHECK(codes.layers() == tok.config().rvq_layers);
  CHECK(codes.frames == 2 * w);
  CHECK(codes.caption == "a walk");
  const auto window_codes = codec.encode(ma);  // (3, w / ds, K, Q): windows half a window apart, one code a step
  REQUIRE(window_codes.starts == std::vector<index_t>{0, w / 2, w});
  for (std::size_t i = 0; i < window_codes.starts.size(); ++i)
    for (index_t t = 0; t < w / ds; ++t)
      for (index_t k = 0; k < codes.tokens(); ++k)
        for (index_t q = 0; q < codes.layers(); ++q)
          CHECK(codes.codes(window_codes.starts[i] / ds + t, k, q) == window_codes.codes(static_cast<index_t>(i), t, k, q));
  const auto window_path = codec.decode(window_codes, mb, &ma);  // (T, Jb, 13)
  const auto api_path = tok.decode_features(codes, Rig(b));
  REQUIRE(api_path.extents() == window_path.extents());
  CHECK(std::equal(api_path.data(), api_path.data() + api_path.size(), window_path.data()));
  // decode() is IK (positions only) from those features on the rig's canonical frame, the clip
  // first set on the floor: as high as the encoded clip stood (Tokens::floor_height, the lowest
  // joint in the median frame, measured again after IK), or, for tokens that came from no clip,
  // where the decoder marks contacts (grounding_offset).
  // Then the limbs kept apart (skeleton/limb_clearance.hpp) on what IK wrote, fitted again where
  // a limb turned.
  IkOptions ik;
  ik.use_rotations = false;
  auto limbs_apart = [&](Motion m) {
    DecodedMotion p;
    p.positions = positions_in_frame(mb.skeleton, m, mb.frame);  // (T, Jb, 3)
    if (keep_limbs_apart(p.positions, mb.skeleton.parents, mb.rest, mb.slots.hard).frames_changed > 0)
      m = motion_from_positions(mb.skeleton, mb.frame, p, ik);
    return m;
  };
  DecodeOptions as_decoded;
  as_decoded.ground = false;
  const Clip raw = tok.decode(codes, Rig(b), as_decoded);
  auto d = decode_features(api_path, mb.frame.root_standing);
  const Motion ref_raw = limbs_apart(motion_from_positions(mb.skeleton, mb.frame, d, ik));
  as_decoded.limb_clearance = 0;
  const Motion unmended = motion_from_positions(mb.skeleton, mb.frame, d, ik);
  CHECK(std::equal(unmended.data.data(), unmended.data.data() + unmended.data.size(),
                   tok.decode(codes, Rig(b), as_decoded).motion().data.data()));
  REQUIRE(ref_raw.data.size() == raw.motion().data.size());
  CHECK(std::equal(ref_raw.data.data(), ref_raw.data.data() + ref_raw.data.size(), raw.motion().data.data()));
  REQUIRE(codes.floor_height);
  CHECK(*codes.floor_height == Approx(median_lowest_height(decode_features(ma.features).positions)).margin(1e-12));
  DecodeOptions unplanted;  // the floor alone; the feet planted below
  unplanted.plant_feet = false;
  const Clip on_b = tok.decode(codes, Rig(b), unplanted);
  CHECK(on_b.skeleton().names == b.skeleton().names);
  CHECK(on_b.frames() == 2 * w);
  CHECK(on_b.fps() == Approx(tok.fps()));
  CHECK(median_lowest_height(positions_in_frame(on_b.skeleton(), on_b.motion(), mb.frame)) == Approx(*codes.floor_height).margin(1e-9));
  auto unsourced = codes;
  unsourced.floor_height.reset();
  const Clip by_contacts = tok.decode(unsourced, Rig(b), unplanted);
  shift_vertically(d, grounding_offset(api_path, d));
  Motion ref = limbs_apart(motion_from_positions(mb.skeleton, mb.frame, d, ik));
  // ... and again after IK, which fits b's bone lengths: the contact joints of what is written
  // on the floor, no joint of the median frame under it.
  DecodedMotion written;
  written.positions = positions_in_frame(mb.skeleton, ref, mb.frame);
  REQUIRE(raise_root(mb.skeleton, ref, mb.frame, grounding_offset(api_path, written)));
  written.positions = positions_in_frame(mb.skeleton, ref, mb.frame);
  CHECK(grounding_offset(api_path, written) == Approx(0).margin(1e-9));
  CHECK(median_lowest_height(written.positions) >= -1e-9);
  REQUIRE(ref.data.size() == by_contacts.motion().data.size());
  CHECK(std::equal(ref.data.data(), ref.data.data() + ref.data.size(), by_contacts.motion().data.data()));
  // By default the feet are planted too, after the shift (skeleton/contact_planting.hpp, with the
  // decoder's contact marks), then the limbs kept apart and the legs lifted again where a limb
  // turned (twice where the lift moved a leg); fitted again where anything but the shift moved.
  auto planted = [&](Motion m, double floor) {
    DecodedMotion p;
    p.positions = positions_in_frame(mb.skeleton, m, mb.frame);  // (T, Jb, 3)
    const double rise = floor - median_lowest_height(p.positions);
    shift_vertically(p, rise);
    Tensor<float, dynamic_shape<2>> contact({api_path.extents()[0], api_path.extents()[1]});  // (T, Jb)
    for (index_t t = 0; t < contact.extents()[0]; ++t)
      for (index_t j = 0; j < contact.extents()[1]; ++j) contact(t, j) = api_path(t, j, 12);
    bool refit = plant_contacts(p.positions, mb.skeleton.parents, mb.rest, mb.slots.hard, contact).frames_changed > 0;
    for (int round = 0; round < 2 && keep_limbs_apart(p.positions, mb.skeleton.parents, mb.rest, mb.slots.hard).frames_changed > 0;
         ++round) {  // a second round where the lift moved something
      refit = true;
      if (lift_legs_onto_floor(p.positions, mb.skeleton.parents, mb.rest, mb.slots.hard).frames_changed == 0) break;
    }
    if (refit) m = motion_from_positions(mb.skeleton, mb.frame, p, ik);
    else raise_root(mb.skeleton, m, mb.frame, rise);
    return m;
  };
  auto d_sourced = decode_features(api_path, mb.frame.root_standing);
  shift_vertically(d_sourced, *codes.floor_height - median_lowest_height(d_sourced.positions));
  const Motion ref_planted = planted(motion_from_positions(mb.skeleton, mb.frame, d_sourced, ik), *codes.floor_height);
  const Clip on_b_planted = tok.decode(codes, Rig(b));
  REQUIRE(ref_planted.data.size() == on_b_planted.motion().data.size());
  CHECK(std::equal(ref_planted.data.data(), ref_planted.data.data() + ref_planted.data.size(), on_b_planted.motion().data.data()));
  // DecodeOptions::floor_height overrides the tokens'.
  DecodeOptions higher = unplanted;
  higher.floor_height = *codes.floor_height + 0.05;
  CHECK(median_lowest_height(positions_in_frame(mb.skeleton, tok.decode(codes, Rig(b), higher).motion(), mb.frame)) ==
        Approx(*codes.floor_height + 0.05).margin(1e-9));
  // transfer and reconstruct are encode + decode.
  const Clip t = tok.transfer(a, Rig(b));
  CHECK(std::equal(t.motion().data.data(), t.motion().data.data() + t.motion().data.size(), on_b_planted.motion().data.data()));
  DecodeOptions off;
  off.ground = false;
  const Clip t_raw = tok.transfer(a, Rig(b), off);
  CHECK(std::equal(t_raw.motion().data.data(), t_raw.motion().data.data() + t_raw.motion().data.size(), raw.motion().data.data()));
  CHECK(tok.reconstruct(a).joints() == a.joints());
  // Any other length: every frame comes back (the last step padded with the last frame).
  for (index_t frames : {index_t(1), ds + 1, w - 1, w + ds + 2, 3 * w - 1}) {
    const Clip c = clip_at_rate(zoo::Family::bird, 3, tok.fps(), frames);
    const auto tk = tok.encode(c);
    CHECK(tk.steps() == (frames + ds - 1) / ds);
    const Clip back = tok.decode(tk, Rig(b));
    CHECK(back.frames() == frames);
    bool finite = true;
    for (index_t i = 0; i < back.motion().data.size(); ++i) finite = finite && std::isfinite(back.motion().data.data()[i]);
    CHECK(finite);
  }
}

// The clip with position channels on every joint as well (the chicken's, Mixamo's, MakeHuman's
// way), holding each joint's OFFSET.
Clip with_position_channels(const Clip& c) {
  const Skeleton& sk = c.skeleton();
  Skeleton six = sk;
  const std::vector<Channel> xyz{Channel::x_position, Channel::y_position, Channel::z_position};
  for (index_t j = 0; j < sk.joint_count(); ++j)
    if (sk.parents[static_cast<std::size_t>(j)] >= 0) six.channels[static_cast<std::size_t>(j)].insert(six.channels[static_cast<std::size_t>(j)].begin(), xyz.begin(), xyz.end());
  Motion m;
  m.frame_time = c.motion().frame_time;
  m.data = Tensor<double, dynamic_shape<2>>({c.frames(), six.channel_count()});
  const auto from = sk.channel_offsets(), to = six.channel_offsets();
  for (index_t t = 0; t < c.frames(); ++t)
    for (index_t j = 0; j < sk.joint_count(); ++j) {
      const auto J = static_cast<std::size_t>(j);
      const index_t extra = static_cast<index_t>(six.channels[J].size() - sk.channels[J].size());
      for (index_t a = 0; a < extra; ++a) m.data(t, to[J] + a) = sk.offsets[J][static_cast<std::size_t>(a)];
      for (std::size_t k = 0; k < sk.channels[J].size(); ++k) m.data(t, to[J] + extra + static_cast<index_t>(k)) = c.motion().data(t, from[J] + static_cast<index_t>(k));
    }
  return Clip(six, std::move(m), c.source(), c.caption());
}

TEST_CASE("api: decoding onto a rig with position channels on every joint writes the rig's bone lengths", "[api]") {
  Scratch s("lengths");
  auto tok = Tokenizer::load(save_tiny_tokenizer(s.dir / "tokenizer.safetensors", 5));
  const Clip a = clip_at_rate(zoo::Family::biped, 1, tok.fps(), tok.config().window);
  std::vector<Clip> rigs{with_position_channels(clip_at_rate(zoo::Family::quadruped, 2, tok.fps(), tok.config().window))};
  // The real chicken, whose Hips -> Bip01_Pelvis bone has length 0 (a tiny untrained model
  // decodes its pelvis anywhere).
  const fs::path chicken = fs::path(SAMOR_SHARED_DIR) / "data" / "bvh" / "chicken" / "Chicken_Walk.bvh";
  if (fs::exists(chicken)) rigs.push_back(read_clip(chicken));
  else WARN("../shared/data/bvh not found: the chicken skipped");
  const auto codes = tok.encode(a);
  for (const Clip& b : rigs) {
    INFO(b.source());
    const Skeleton& sk = b.skeleton();
    double longest = 0;
    for (const Vec3& o : sk.offsets) longest = std::max(longest, norm(o));
    auto longest_change = [&](const Clip& out) {  // of a bone's length against the rig's OFFSET, over the longest bone
      const Pose pose = forward_kinematics(out.skeleton(), out.motion());  // (T, J, 3) file units
      double worst = 0;
      for (index_t t = 0; t < out.frames(); ++t)
        for (index_t j = 0; j < sk.joint_count(); ++j) {
          const int p = sk.parents[static_cast<std::size_t>(j)];
          if (p < 0) continue;
          const double l = std::hypot(pose.positions(t, j, 0) - pose.positions(t, p, 0), pose.positions(t, j, 1) - pose.positions(t, p, 1),
                                      pose.positions(t, j, 2) - pose.positions(t, p, 2));
          worst = std::max(worst, std::abs(l - norm(sk.offsets[static_cast<std::size_t>(j)])) / longest);
        }
      return worst;
    };
    for (const DecodeOptions& o : {DecodeOptions{}, DecodeOptions{.ground = false, .limb_clearance = 0}}) {
      const Clip out = tok.decode(codes, Rig(b), o);
      CHECK(longest_change(out) < 1e-5);  // the chicken's channels hold its OFFSETs to 1e-5 units (its longest bone: 7.2)
    }
    DecodeOptions decoded_lengths;
    decoded_lengths.rig_bone_lengths = false;
    CHECK(longest_change(tok.decode(codes, Rig(b), decoded_lengths)) > 0.05);
  }
}

TEST_CASE("api: Tokenizer composes part slots and refuses tokens that are not its own", "[api]") {
  Scratch s("compose");
  const auto files = write_zoo(s.dir, 2, 10);
  auto tok = Tokenizer::load(save_tiny_tokenizer(s.dir / "t.safetensors", 6));
  const auto a = tok.encode(read_clip(files[0])), b = tok.encode(read_clip(files[1]));
  const std::set<index_t> from_a{static_cast<index_t>(PartSlot::hind_left), static_cast<index_t>(PartSlot::hind_right)};
  const auto c = tok.compose(a, b, from_a);
  CHECK(c.steps() == std::min(a.steps(), b.steps()));
  CHECK(c.frames == std::min(a.frames, b.frames));
  for (index_t t = 0; t < c.steps(); ++t)
    for (index_t k = 0; k < c.tokens(); ++k)
      for (index_t q = 0; q < c.layers(); ++q) CHECK(c.codes(t, k, q) == (from_a.count(k) ? a.codes(t, k, q) : b.codes(t, k, q)));
  // Tokens that do not fit the model.
  auto wrong = a;
  wrong.codes = Tensor<index_t, dynamic_shape<3>>({a.steps(), a.tokens(), a.layers() + 1});
  CHECK_THROWS_AS(tok.decode(wrong, read_rig(files[1])), shape_error);
  auto outside = a;
  outside.codes(0, 0, 0) = tok.config().codebook_size;
  CHECK_THROWS_WITH(tok.decode(outside, read_rig(files[1])), Catch::Contains("outside the codebook"));
  auto other_rate = a;
  other_rate.fps = tok.fps() + 1;
  CHECK_THROWS_WITH(tok.decode(other_rate, read_rig(files[1])), Catch::Contains("fps"));
  auto too_many = a;
  too_many.frames = a.steps() * tok.downsample() + 1;
  CHECK_THROWS_WITH(tok.decode(too_many, read_rig(files[1])), Catch::Contains("frames for"));
  CHECK_THROWS_WITH(tok.compose(a, b, {99}), Catch::Contains("out of range"));
}

TEST_CASE("api: Tokenizer::load takes a file, a model folder or a run directory, and nothing the shipped model", "[api]") {
  Scratch s("load");
  const auto folder = s.dir / "model";
  const auto run = s.dir / "run";
  fs::create_directories(folder);
  fs::create_directories(run);
  save_tiny_tokenizer(folder / "tokenizer.safetensors", 7);
  fs::copy_file(folder / "tokenizer.safetensors", run / "checkpoint.safetensors");
  CHECK(model_file_of(folder) == folder / "tokenizer.safetensors");
  CHECK(model_file_of(run) == run / "checkpoint.safetensors");
  CHECK(model_file_of(run / "checkpoint.safetensors") == run / "checkpoint.safetensors");
  const auto files = write_zoo(s.dir, 1, 11);
  const Clip clip = read_clip(files[0]);
  auto t1 = Tokenizer::load(folder), t2 = Tokenizer::load(run), t3 = Tokenizer::load(folder / "tokenizer.safetensors");
  CHECK(t1.file() == folder / "tokenizer.safetensors");
  const auto c1 = t1.encode(clip), c2 = t2.encode(clip), c3 = t3.encode(clip);
  CHECK(std::equal(c1.codes.data(), c1.codes.data() + c1.codes.size(), c2.codes.data()));
  CHECK(std::equal(c1.codes.data(), c1.codes.data() + c1.codes.size(), c3.codes.data()));
  CHECK_THROWS_AS(Tokenizer::load(s.dir / "nothing_here"), io_error);
  // The shipped model: $SAMOR_MODEL_DIR.
  const char* before = std::getenv("SAMOR_MODEL_DIR");
  const std::string saved = before ? before : "";
  ::setenv("SAMOR_MODEL_DIR", folder.c_str(), 1);
  CHECK(Tokenizer::load().file() == folder / "tokenizer.safetensors");
  ::setenv("SAMOR_MODEL_DIR", (s.dir / "empty").c_str(), 1);
  CHECK_THROWS_WITH(Tokenizer::load(), Catch::Contains("no shipped model"));
  if (before) ::setenv("SAMOR_MODEL_DIR", saved.c_str(), 1);
  else ::unsetenv("SAMOR_MODEL_DIR");
}

TEST_CASE("api: Generator loads its recorded tokenizer, refuses another one, generates and edits", "[api]") {
  Scratch s("gen");
  const auto tok_file = save_tiny_tokenizer(s.dir / "tokenizer.safetensors", 8);
  const auto other_tok = save_tiny_tokenizer(s.dir / "other.safetensors", 9);
  auto tokcfg = model::load_tokenizer(tok_file).model->config();
  auto cfg = model::GeneratorConfig::named("tiny");
  cfg.adopt(tokcfg);
  cfg.validate();
  model::MaskGenerator<float> g(cfg, 3);
  const auto gen_file = s.dir / "generator.safetensors";
  model::save_generator(gen_file, g, 0,
                        {{"generator.tokenizer", "tokenizer.safetensors"}, {"generator.tokenizer_id", model::tokenizer_identity(tok_file)}});
  auto gen = Generator::load(s.dir);  // a model folder: generator.safetensors and its tokenizer
  CHECK(gen.file() == gen_file);
  CHECK(gen.tokenizer().file() == s.dir / "tokenizer.safetensors");
  GeneratorFiles other;
  other.tokenizer = other_tok;
  CHECK_THROWS_WITH(Generator::load(gen_file, other), Catch::Contains("was trained on the codes of tokenizer"));
  GeneratorFiles table;
  table.text_table = s.dir / "table.safetensors";
  CHECK_THROWS_WITH(Generator::load(gen_file, table), Catch::Contains("built-in encoder"));

  const auto files = write_zoo(s.dir, 1, 12);
  const Rig rig = read_rig(files[0]);
  model::GenerationOptions o;
  o.iterations = 3;
  const auto t = gen.generate("a dog walks", rig, 1.0, o);
  CHECK(t.steps() == gen.steps_for(1.0));
  CHECK(t.tokens() == cfg.parts);
  CHECK(t.layers() == cfg.rvq_layers);
  CHECK(t.caption == "a dog walks");
  for (index_t i = 0; i < t.codes.size(); ++i) CHECK((t.codes.data()[i] >= 0 && t.codes.data()[i] < cfg.codebook_size));
  // The same seed gives the same tokens; the lower-level call agrees.
  const auto again = gen.generate("a dog walks", rig, 1.0, o);
  CHECK(std::equal(t.codes.data(), t.codes.data() + t.codes.size(), again.codes.data()));
  const auto ref = model::generate_codes(gen.model(), gen.condition("a dog walks", rig), t.steps(), o);
  CHECK(std::equal(t.codes.data(), t.codes.data() + t.codes.size(), ref.data()));
  CHECK(gen.tokenizer().decode(t, rig).frames() == t.steps() * gen.tokenizer().downsample());
  // Editing: the other slots and steps stay exactly as they were.
  const auto src = gen.tokenizer().encode(read_clip(files[0]));
  const std::set<index_t> slots{static_cast<index_t>(PartSlot::head)};
  const auto e = gen.edit(src, rig, "a dog walks", slots, 0, -1, o);
  CHECK(e.first_step == 0);
  CHECK(e.end_step == src.steps());
  for (index_t st = 0; st < src.steps(); ++st)
    for (index_t k = 0; k < src.tokens(); ++k) {
      CHECK(e.mask(st, k) == (slots.count(k) ? 1 : 0));
      if (!slots.count(k))
        for (index_t q = 0; q < src.layers(); ++q) CHECK(e.tokens.codes(st, k, q) == src.codes(st, k, q));
    }
  CHECK_THROWS_WITH(gen.edit(src, rig, "x", {}, 0, -1, o), Catch::Contains("no part slot"));
  CHECK_THROWS_WITH(gen.edit(src, rig, "x", slots, 100, 200, o), Catch::Contains("holds no token step"));
  // Options and lengths out of range.
  auto bad = o;
  bad.temperature = std::nan("");
  CHECK_THROWS_WITH(gen.generate("x", rig, 1.0, bad), Catch::Contains("temperature"));
  bad.temperature = 1;
  bad.residual_temperature = -0.5;
  CHECK_THROWS_WITH(gen.generate("x", rig, 1.0, bad), Catch::Contains("temperature"));
  bad = o;
  bad.iterations = 0;
  CHECK_THROWS_WITH(gen.generate("x", rig, 1.0, bad), Catch::Contains("iterations"));
  CHECK_THROWS_WITH(gen.generate("x", rig, std::numeric_limits<double>::infinity(), o), Catch::Contains("seconds"));
  CHECK_THROWS_WITH(gen.generate("x", rig, 1e9, o), Catch::Contains("seconds"));
  CHECK_THROWS_WITH(gen.generate("x", rig, -1, o), Catch::Contains("seconds"));
}

TEST_CASE("api: load_training_clips splits the zoo by character and keeps held-out families out", "[api]") {
  data::ClipSource src;
  src.zoo_count = 24;
  src.holdout_family = {"bird"};
  std::vector<std::string> notes;
  const auto clips = data::load_training_clips(src, 3, 20, "test", [&](const std::string& l) { notes.push_back(l); });
  CHECK(clips.train.size() + clips.validation.size() == 24);
  REQUIRE(!notes.empty());
  // Training reads the varied zoo by default and says so; the plain zoo on request.
  CHECK_THAT(notes[0], Catch::Contains("30% flat bind poses") && Catch::Contains("pace up to 0.6"));
  {
    data::ClipSource plain = src;
    plain.zoo_options = {};
    std::vector<std::string> plain_notes;
    const auto p = data::load_training_clips(plain, 3, 20, "test", [&](const std::string& l) { plain_notes.push_back(l); });
    CHECK(plain_notes.at(0).find("flat bind") == std::string::npos);
    REQUIRE(p.train.size() + p.validation.size() == 24);
    const auto plain_zoo = zoo::make_zoo(24, 3), varied_zoo = zoo::make_zoo(24, 3, data::training_zoo_options());
    int flat = 0;
    for (std::size_t i = 0; i < plain_zoo.size(); ++i)
      flat += plain_zoo[i].character.skeleton.offsets != varied_zoo[i].character.skeleton.offsets;
    CHECK(flat >= 2);  // about 30 % of 24 re-expressed in a flat bind pose
    CHECK(flat <= 14);
  }
  for (const auto& c : clips.train) CHECK(data::zoo_family(c) != "bird");
  std::set<std::string> train_chars;
  for (const auto& c : clips.train) train_chars.insert(c.character);
  for (const auto& c : clips.validation) CHECK(train_chars.count(c.character) == 0);
  src.holdout_family = {"unicorn"};
  CHECK_THROWS_WITH(data::load_training_clips(src, 3, 20, "test"), Catch::Contains("unknown zoo family 'unicorn'"));
  src.holdout_family.clear();
  src.exclude = {"zoo/"};
  CHECK_THROWS_WITH(data::load_training_clips(src, 3, 20, "test"), Catch::Contains("no training clips"));
}
