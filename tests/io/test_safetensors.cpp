// SPDX-License-Identifier: MIT
// safetensors: round trips against the written values, byte layout and determinism, a file
// written from PyTorch tensors (tools/make_safetensors_fixture.py), every truncation and a list
// of corruptions refused with a named reason, and atomic writes that fail cleanly.

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include <sys/stat.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include "../test_util.hpp"

#include <samor/io.hpp>

using namespace samor;
using io::SafetensorsFile;
using io::SafetensorsWriter;
using samor_test::for_each_index;
using samor_test::random_tensor;
namespace fs = std::filesystem;
using Catch::Matchers::Contains;
using Catch::Matchers::StartsWith;

namespace {

/// A fresh directory under the system temp dir, removed (with everything in it) at the end.
struct TempDir {
  fs::path path;
  TempDir() {
    static int counter = 0;
    path = fs::temp_directory_path() /
           ("samor_io_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::permissions(path, fs::perms::owner_all, fs::perm_options::add, ec);
    fs::remove_all(path, ec);
  }
  fs::path operator/(const std::string& name) const { return path / name; }
};

std::string read_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void write_bytes(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  REQUIRE(out.good());
}

std::uint64_t read_u64_le(const std::string& b, std::size_t at) {
  std::uint64_t n = 0;
  for (int i = 0; i < 8; ++i) n |= std::uint64_t(static_cast<unsigned char>(b[at + i])) << (8 * i);
  return n;
}

/// A file of header text `json` (padded to 8) and `data` bytes; `length` overrides the length field.
std::string make_file(const std::string& json, const std::string& data, std::int64_t length = -1) {
  std::string head = json;
  head.append((8 - head.size() % 8) % 8, ' ');
  const std::uint64_t n = length < 0 ? head.size() : static_cast<std::uint64_t>(length);
  std::string out(8, '\0');
  for (int i = 0; i < 8; ++i) out[i] = static_cast<char>((n >> (8 * i)) & 0xff);
  return out + head + data;
}

/// The io_error message of opening p, or "" when it opens (other exceptions propagate).
std::string open_error(const fs::path& p) {
  try {
    (void)SafetensorsFile::open(p);
  } catch (const io_error& e) {
    return e.what();
  }
  return "";
}

/// Names of the entries of dir.
std::vector<std::string> listing(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

bool has_temp_file(const fs::path& dir) {
  for (const auto& n : listing(dir))
    if (n.find(".tmp-") != std::string::npos) return true;
  return false;
}

template <class A, class B>
void require_equal(const A& a, const B& b) {
  REQUIRE(a.extents() == b.extents());
  bool same = true;
  std::string where;
  for_each_index(a.extents(), [&](const auto& idx) {
    if (same && !(a.at(idx) == b.at(idx))) {
      same = false;
      where = "at " + shape_string(idx);
    }
  });
  INFO(where);
  REQUIRE(same);
}

/// A small writer with a few tensors of different dtypes and some metadata.
SafetensorsWriter small_writer() {
  SafetensorsWriter w;
  w.add("a", random_tensor<float, 2>({2, 3}, 11));
  w.add("b", DTensor<index_t, 1>({3}, {5, -6, 7}));
  w.add("c", random_tensor<double, 1>({2}, 12));
  w.set_metadata("format", "samor");
  return w;
}

}  // namespace

TEST_CASE("dtype names, sizes and C++ element types", "[io][safetensors]") {
  STATIC_REQUIRE(io::dtype_of<float>() == io::dtype::f32);
  STATIC_REQUIRE(io::dtype_of<double>() == io::dtype::f64);
  STATIC_REQUIRE(io::dtype_of<index_t>() == io::dtype::i64);
  STATIC_REQUIRE(io::dtype_of<std::int64_t>() == io::dtype::i64);
  STATIC_REQUIRE(io::dtype_of<std::int32_t>() == io::dtype::i32);
  STATIC_REQUIRE(io::dtype_of<std::int16_t>() == io::dtype::i16);
  STATIC_REQUIRE(io::dtype_of<std::int8_t>() == io::dtype::i8);
  STATIC_REQUIRE(io::dtype_of<std::uint8_t>() == io::dtype::u8);
  STATIC_REQUIRE(io::dtype_of<bool>() == io::dtype::boolean);
  const std::vector<std::pair<io::dtype, std::pair<std::string, std::size_t>>> all = {
      {io::dtype::f32, {"F32", 4}}, {io::dtype::f64, {"F64", 8}}, {io::dtype::f16, {"F16", 2}},
      {io::dtype::bf16, {"BF16", 2}}, {io::dtype::i64, {"I64", 8}}, {io::dtype::i32, {"I32", 4}},
      {io::dtype::i16, {"I16", 2}}, {io::dtype::i8, {"I8", 1}}, {io::dtype::u8, {"U8", 1}},
      {io::dtype::boolean, {"BOOL", 1}}};
  for (const auto& [t, ns] : all) {
    CHECK(io::dtype_name(t) == ns.first);
    CHECK(io::dtype_size(t) == ns.second);
    CHECK(io::dtype_from_name(ns.first) == t);
  }
  CHECK(!io::dtype_from_name("f32").has_value());
  CHECK(!io::dtype_from_name("F8_E4M3").has_value());
}

TEST_CASE("round trip: ranks 0..4, empty, f64, i64, i32, u8, bool, a strided view, metadata",
          "[io][safetensors]") {
  TempDir dir;
  const auto path = dir / "model.safetensors";

  Tensor<float, Shape<>> r0;
  r0() = 3.5f;
  const auto r1 = random_tensor<float, 1>({5}, 1);
  const auto r2 = random_tensor<float, 2>({3, 4}, 2);
  const auto r3 = random_tensor<float, 3>({2, 3, 4}, 3);
  const auto r4 = random_tensor<float, 4>({2, 1, 3, 2}, 4);
  const DTensor<float, 2> empty({0, 3});
  const auto f64 = random_tensor<double, 2>({2, 2}, 5);
  const DTensor<index_t, 1> i64({4}, {0, -1, std::int64_t(1) << 40, std::numeric_limits<index_t>::min()});
  const DTensor<std::int32_t, 1> i32({2}, {-5, 2147483647});
  const DTensor<std::uint8_t, 1> u8({3}, {0, 128, 255});
  const DTensor<bool, 1> flags({3}, {true, false, true});
  const auto base = random_tensor<float, 2>({4, 5}, 6);
  const auto strided = base.transpose().slice(0, 1, 5, 2);  // (2, 4), strides (2, 5)
  REQUIRE(!strided.is_contiguous());
  const Tensor<float, Shape<2, 3>> fixed({2, 3}, {1, 2, 3, 4, 5, 6});

  SafetensorsWriter w;
  w.add("r0", r0);
  w.add("r1", r1);
  w.add("r2", r2);
  w.add("layer.0.r3", r3);
  w.add("r4", r4);
  w.add("empty", empty);
  w.add("f64", f64);
  w.add("i64", i64);
  w.add("i32", i32);
  w.add("u8", u8);
  w.add("flags", flags);
  w.add("strided", strided);
  w.add("fixed", fixed.view());
  w.set_metadata("format", "pt");
  w.set_metadata("note", "quotes \" and \\ and unicode \xc3\xa9");
  CHECK(w.size() == 13);
  w.write(path);
  CHECK(listing(dir.path) == std::vector<std::string>{"model.safetensors"});

  const auto f = SafetensorsFile::open(path);
  CHECK(f.names() == std::vector<std::string>{"r0", "r1", "r2", "layer.0.r3", "r4", "empty", "f64", "i64",
                                              "i32", "u8", "flags", "strided", "fixed"});
  // Iterating the names of a file opened in the loop header: the file is gone before the loop
  // body runs, so names() on a temporary gives a copy (ASan flags a reference into it).
  std::vector<std::string> iterated;
  for (const auto& n : SafetensorsFile::open(path).names()) iterated.push_back(n);
  CHECK(iterated == f.names());
  CHECK(f.metadata() ==
        std::map<std::string, std::string>{{"format", "pt"}, {"note", "quotes \" and \\ and unicode \xc3\xa9"}});
  CHECK(f.has("r2"));
  CHECK(!f.has("r5"));
  CHECK(!f.has("__metadata__"));

  CHECK(f.info("r0").shape.empty());
  CHECK(f.info("layer.0.r3").shape == std::vector<index_t>{2, 3, 4});
  CHECK(!f.has("r3"));
  Tensor<float, Shape<2, 3>> fixed_back;
  f.read_into("fixed", fixed_back);
  require_equal(fixed_back, fixed);
}

TEST_CASE("round trip values", "[io][safetensors]") {
  TempDir dir;
  const auto path = dir / "m.safetensors";
  Tensor<float, Shape<>> r0;
  r0() = -0.125f;
  const auto r1 = random_tensor<float, 1>({5}, 1);
  const auto r3 = random_tensor<float, 3>({2, 3, 4}, 3);
  const auto r4 = random_tensor<float, 4>({2, 1, 3, 2}, 4);
  const DTensor<float, 2> empty({0, 3});
  const auto f64 = random_tensor<double, 2>({2, 2}, 5);
  const DTensor<index_t, 1> i64({4}, {0, -1, std::int64_t(1) << 40, std::numeric_limits<index_t>::min()});
  const DTensor<std::int32_t, 1> i32({2}, {-5, 2147483647});
  const DTensor<std::uint8_t, 1> u8({3}, {0, 128, 255});
  const DTensor<bool, 1> flags({3}, {true, false, true});
  const auto base = random_tensor<float, 2>({4, 5}, 6);
  const auto strided = base.transpose().slice(0, 1, 5, 2);  // (2, 4)

  SafetensorsWriter w;
  w.add("r0", r0);
  w.add("r1", r1);
  w.add("r3", r3);
  w.add("r4", r4);
  w.add("empty", empty);
  w.add("f64", f64);
  w.add("i64", i64);
  w.add("i32", i32);
  w.add("u8", u8);
  w.add("flags", flags);
  w.add("strided", strided);
  w.set_metadata("k", "v");
  w.write(path);
  const auto f = SafetensorsFile::open(path);

  const auto g0 = f.read<float, 0>("r0");
  CHECK(g0() == -0.125f);
  require_equal(f.read<float, 1>("r1"), r1);
  require_equal(f.read<float, 3>("r3"), r3);
  require_equal(f.read<float, 4>("r4"), r4);
  const auto ge = f.read<float, 2>("empty");
  CHECK(ge.extents() == extents_t<2>{0, 3});
  require_equal(f.read<double, 2>("f64"), f64);
  require_equal(f.read<index_t, 1>("i64"), i64);
  require_equal(f.read<std::int32_t, 1>("i32"), i32);
  require_equal(f.read<std::uint8_t, 1>("u8"), u8);
  require_equal(f.read<bool, 1>("flags"), flags);

  // The strided view was written contiguously: element (i, j) of the view, row-major.
  const auto gs = f.read<float, 2>("strided");
  REQUIRE(gs.extents() == extents_t<2>{2, 4});
  for (index_t i = 0; i < 2; ++i)
    for (index_t j = 0; j < 4; ++j) CHECK(gs(i, j) == base(j, 1 + 2 * i));
  const auto si = f.info("strided");
  CHECK(si.end - si.begin == 2 * 4 * sizeof(float));

  // read_into a tensor of the right shape, and into a strided view.
  DTensor<float, 3> into({2, 3, 4});
  f.read_into("r3", into);
  require_equal(into, r3);
  DTensor<float, 2> big({4, 2});  // its transpose is a (2, 4) strided view
  f.read_into("strided", big.transpose());
  for (index_t i = 0; i < 2; ++i)
    for (index_t j = 0; j < 4; ++j) CHECK(big(j, i) == gs(i, j));

  const auto& info = f.info("r4");
  CHECK(info.dtype == io::dtype::f32);
  CHECK(info.shape == std::vector<index_t>{2, 1, 3, 2});
  CHECK(info.size() == 12);
  CHECK(f.info("i64").dtype == io::dtype::i64);
  CHECK(f.info("flags").dtype == io::dtype::boolean);
  CHECK(f.info("empty").begin == f.info("empty").end);
  CHECK(f.raw("u8").size() == 3);
  CHECK(std::to_integer<int>(f.raw("u8")[2]) == 255);
}

TEST_CASE("byte layout: length field, padded header, offsets in order of add()", "[io][safetensors]") {
  TempDir dir;
  auto w = small_writer();
  w.add("z_empty", DTensor<float, 1>({0}));
  w.write(dir / "x.safetensors");
  const std::string b = read_bytes(dir / "x.safetensors");
  const std::uint64_t n = read_u64_le(b, 0);
  REQUIRE(b.size() >= 8 + n);
  CHECK(n % 8 == 0);
  const std::string head = b.substr(8, n);
  CHECK(head.front() == '{');
  const auto last = head.find_last_not_of(' ');
  CHECK(head[last] == '}');
  CHECK(n - (last + 1) < 8);  // only the padding follows the JSON
  CHECK(head == w.header());

  const auto h = nlohmann::ordered_json::parse(head);
  std::vector<std::string> keys;
  for (const auto& [k, v] : h.items()) keys.push_back(k);
  CHECK(keys == std::vector<std::string>{"__metadata__", "a", "b", "c", "z_empty"});
  CHECK(h["__metadata__"] == nlohmann::ordered_json({{"format", "samor"}}));
  CHECK(h["a"]["dtype"] == "F32");
  CHECK(h["a"]["shape"] == nlohmann::ordered_json({2, 3}));
  CHECK(h["a"]["data_offsets"] == nlohmann::ordered_json({0, 24}));
  CHECK(h["b"]["dtype"] == "I64");
  CHECK(h["b"]["data_offsets"] == nlohmann::ordered_json({24, 48}));
  CHECK(h["c"]["dtype"] == "F64");
  CHECK(h["c"]["data_offsets"] == nlohmann::ordered_json({48, 64}));
  CHECK(h["z_empty"]["shape"] == nlohmann::ordered_json({0}));
  CHECK(h["z_empty"]["data_offsets"] == nlohmann::ordered_json({64, 64}));
  CHECK(b.size() == 8 + n + 64);

  // The data bytes are the little-endian values: b = [5, -6, 7] as I64 at offset 24.
  const std::uint64_t v0 = read_u64_le(b, 8 + n + 24);
  const std::uint64_t v1 = read_u64_le(b, 8 + n + 32);
  CHECK(v0 == 5);
  CHECK(static_cast<std::int64_t>(v1) == -6);
}

TEST_CASE("output bytes are deterministic", "[io][safetensors]") {
  TempDir dir;
  const auto w = small_writer();
  w.write(dir / "one.safetensors");
  w.write(dir / "two.safetensors");
  small_writer().write(dir / "three.safetensors");
  const auto one = read_bytes(dir / "one.safetensors");
  CHECK(one.size() > 8);
  CHECK(one == read_bytes(dir / "two.safetensors"));
  CHECK(one == read_bytes(dir / "three.safetensors"));
  // Metadata set in another order gives the same bytes; a different value does not.
  SafetensorsWriter a, b;
  a.set_metadata("x", "1");
  a.set_metadata("y", "2");
  b.set_metadata("y", "2");
  b.set_metadata("x", "1");
  CHECK(a.header() == b.header());
  b.set_metadata("x", "3");
  CHECK(a.header() != b.header());
}

TEST_CASE("reads a file written from PyTorch tensors (tools/make_safetensors_fixture.py)",
          "[io][safetensors]") {
  const fs::path fixtures = fs::path(SAMOR_TESTS_DIR) / "io" / "fixtures";
  const auto f = SafetensorsFile::open(fixtures / "torch_small.safetensors");
  std::ifstream in(fixtures / "torch_small.json");
  REQUIRE(in.good());
  const auto expected = nlohmann::json::parse(in);

  std::map<std::string, std::string> meta = expected["metadata"];
  CHECK(f.metadata() == meta);
  std::vector<std::string> names;
  for (const auto& t : expected["tensors"]) names.push_back(t["name"]);
  CHECK(f.names() == names);
  REQUIRE(names.size() >= 8);

  for (const auto& t : expected["tensors"]) {
    const std::string name = t["name"];
    INFO("tensor " << name);
    const auto& info = f.info(name);
    CHECK(io::dtype_name(info.dtype) == t["dtype"].get<std::string>());
    CHECK(info.shape == t["shape"].get<std::vector<index_t>>());
    const auto& values = t["values"];
    REQUIRE(static_cast<index_t>(values.size()) == info.size());
    auto check_values = [&](const auto& got) {
      using T = typename std::remove_cvref_t<decltype(got)>::value_type;
      for (index_t i = 0; i < got.size(); ++i) CHECK(got.data()[i] == values[i].get<T>());
    };
    switch (info.dtype) {
      case io::dtype::f32:
        if (info.shape.size() == 2) check_values(f.read<float, 2>(name));
        else if (info.shape.empty()) check_values(f.read<float, 0>(name));
        else FAIL("unexpected rank");
        break;
      case io::dtype::f64: check_values(f.read<double, 3>(name)); break;
      case io::dtype::i64: check_values(f.read<std::int64_t, 2>(name)); break;
      case io::dtype::i32: check_values(f.read<std::int32_t, 1>(name)); break;
      case io::dtype::u8: check_values(f.read<std::uint8_t, 1>(name)); break;
      case io::dtype::bf16: {
        // No C++ element type: raw bytes are the bit patterns; typed reads are refused.
        const auto raw = f.raw(name);
        REQUIRE(raw.size() == 2 * values.size());
        for (std::size_t i = 0; i < values.size(); ++i) {
          const int bits = std::to_integer<int>(raw[2 * i]) | (std::to_integer<int>(raw[2 * i + 1]) << 8);
          CHECK(static_cast<std::int16_t>(bits) == values[i].get<std::int16_t>());
        }
        CHECK_THROWS_AS((f.read<float, 1>(name)), io_error);
        break;
      }
      default: FAIL("unexpected dtype in the fixture");
    }
  }
  // Spot checks independent of the .json: torch.manual_seed(0); torch.randn(3, 4)[0, 0].
  CHECK(f.read<float, 2>("weight")(0, 0) == Approx(1.5409961));
  CHECK(f.read<std::int64_t, 2>("steps")(1, 2) == 3);
}

TEST_CASE("every truncation of a valid file is refused", "[io][safetensors]") {
  TempDir dir;
  const auto good = dir / "good.safetensors";
  small_writer().write(good);
  const std::string bytes = read_bytes(good);
  REQUIRE(open_error(good).empty());
  REQUIRE(bytes.size() > 100);
  const auto cut = dir / "cut.safetensors";
  std::size_t refused = 0;
  for (std::size_t len = 0; len < bytes.size(); ++len) {
    write_bytes(cut, bytes.substr(0, len));
    const std::string msg = open_error(cut);
    INFO("length " << len << ": " << msg);
    CHECK(!msg.empty());
    CHECK_THAT(msg, StartsWith(cut.string() + ": "));
    refused += !msg.empty();
  }
  CHECK(refused == bytes.size());
}

TEST_CASE("corrupted files are refused with the problem named", "[io][safetensors]") {
  TempDir dir;
  const auto p = dir / "bad.safetensors";
  const std::string data(24, '\x01');  // room for a (2, 3) F32
  const std::string ok = R"({"a":{"dtype":"F32","shape":[2,3],"data_offsets":[0,24]}})";
  write_bytes(p, make_file(ok, data));
  REQUIRE(open_error(p).empty());

  struct Case {
    const char* what;
    std::string file;
    std::string message;
  };
  const std::string pre = p.string() + ": ";
  const std::vector<Case> cases = {
      {"empty file", "", "shorter than the 8-byte header length"},
      {"7 bytes", std::string(7, '\0'), "shorter than the 8-byte header length"},
      {"length past the end", make_file(ok, data, 8 + 64 + 24), "runs past the end of the file"},
      {"absurd length", make_file(ok, data, std::int64_t(1) << 40), "larger than the limit"},
      {"length 0", make_file(ok, data, 0), "header is not valid JSON"},
      {"bad JSON", make_file(R"({"a":{"dtype":"F32",)", ""), "header is not valid JSON"},
      {"JSON not an object", make_file("[1, 2, 3]", ""), "header is not a JSON object"},
      {"entry not an object", make_file(R"({"a":[1]})", ""), "entry is not an object (tensor 'a')"},
      {"missing dtype", make_file(R"({"a":{"shape":[2,3],"data_offsets":[0,24]}})", data),
       "entry has no 'dtype' (tensor 'a')"},
      {"missing shape", make_file(R"({"a":{"dtype":"F32","data_offsets":[0,24]}})", data),
       "entry has no 'shape' (tensor 'a')"},
      {"missing data_offsets", make_file(R"({"a":{"dtype":"F32","shape":[2,3]}})", data),
       "entry has no 'data_offsets' (tensor 'a')"},
      {"dtype not a string", make_file(R"({"a":{"dtype":4,"shape":[2,3],"data_offsets":[0,24]}})", data),
       "'dtype' is not a string (tensor 'a')"},
      {"wrong dtype string", make_file(R"({"a":{"dtype":"F33","shape":[2,3],"data_offsets":[0,24]}})", data),
       "unknown dtype \"F33\" (tensor 'a')"},
      {"shape not an array", make_file(R"({"a":{"dtype":"F32","shape":6,"data_offsets":[0,24]}})", data),
       "'shape' is not an array (tensor 'a')"},
      {"negative extent", make_file(R"({"a":{"dtype":"F32","shape":[-2,-3],"data_offsets":[0,24]}})", data),
       "negative extent -2 (tensor 'a')"},
      {"fractional extent", make_file(R"({"a":{"dtype":"F32","shape":[2.5,3],"data_offsets":[0,24]}})", data),
       "non-integer extent 2.5 (tensor 'a')"},
      {"overflowing shape",
       make_file(R"({"a":{"dtype":"F32","shape":[4294967296,4294967296,0],"data_offsets":[0,0]}})", ""),
       "too many elements (tensor 'a')"},
      {"offsets not a pair", make_file(R"({"a":{"dtype":"F32","shape":[2,3],"data_offsets":[0]}})", data),
       "'data_offsets' is not [begin, end]"},
      {"negative offset", make_file(R"({"a":{"dtype":"F32","shape":[2,3],"data_offsets":[-4,20]}})", data),
       "'data_offsets' is not [begin, end]"},
      {"begin after end", make_file(R"({"a":{"dtype":"F32","shape":[0],"data_offsets":[24,0]}})", data),
       "has begin after end (tensor 'a')"},
      {"offsets beyond the end", make_file(R"({"a":{"dtype":"F32","shape":[2,3],"data_offsets":[8,32]}})", data),
       "end beyond the data section of 24 bytes (tensor 'a')"},
      {"size mismatch", make_file(R"({"a":{"dtype":"F64","shape":[2,3],"data_offsets":[0,24]}})", data),
       "size mismatch"},
      {"overlap",
       make_file(R"({"a":{"dtype":"F32","shape":[4],"data_offsets":[0,16]},"b":{"dtype":"F32","shape":[4],"data_offsets":[8,24]}})",
                 data),
       "data overlaps tensor 'a'"},
      {"gap between",
       make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[2],"data_offsets":[16,24]}})",
                 data),
       "gap in the data section: bytes [8, 16)"},
      {"gap at the end", make_file(R"({"a":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}})", data),
       "gap in the data section: bytes [16, 24)"},
      {"gap at the start", make_file(R"({"a":{"dtype":"F32","shape":[4],"data_offsets":[8,24]}})", data),
       "gap in the data section: bytes [0, 8)"},
      {"metadata not an object", make_file(R"({"__metadata__":["pt"]})", ""),
       "'__metadata__' is not an object of strings"},
      {"metadata value not a string", make_file(R"({"__metadata__":{"format":1}})", ""),
       "'__metadata__' entry 'format' is not a string"},
      {"duplicate tensor",
       make_file(R"({"a":{"dtype":"U8","shape":[0],"data_offsets":[0,0]},"a":{"dtype":"U8","shape":[0],"data_offsets":[0,0]}})",
                 ""),
       "header has the key 'a' twice"},
      {"invalid UTF-8", make_file("{\"\xff\":{}}", ""), "header is not valid JSON"},
  };
  for (const auto& c : cases) {
    INFO(c.what);
    write_bytes(p, c.file);
    const std::string msg = open_error(p);
    CHECK_THAT(msg, StartsWith(pre) && Contains(c.message));
  }
  // A missing file names the OS reason.
  CHECK_THAT(open_error(dir / "missing.safetensors"), StartsWith((dir / "missing.safetensors").string()) &&
                                                           Contains("cannot open: No such file or directory"));
  // Unknown dtype-less extras are tolerated, and empty tensors may sit at any boundary.
  write_bytes(p, make_file(R"({"e":{"dtype":"BOOL","shape":[0,2],"data_offsets":[24,24]},)"
                           R"("a":{"dtype":"F32","shape":[2,3],"data_offsets":[0,24],"extra":1}})",
                           data));
  CHECK(open_error(p).empty());
}

TEST_CASE("read_into and read refuse a wrong dtype, shape, rank or name and leave dst unchanged",
          "[io][safetensors]") {
  TempDir dir;
  small_writer().write(dir / "m.safetensors");
  const auto f = SafetensorsFile::open(dir / "m.safetensors");
  const std::string pre = (dir / "m.safetensors").string() + ": ";

  DTensor<double, 2> wrong_type({2, 3}, 9.0);
  CHECK_THROWS_MATCHES(f.read_into("a", wrong_type), io_error,
                       Catch::Matchers::Message(pre + "dtype mismatch: expected F64, found F32 (tensor 'a')"));
  CHECK(samor_test::identical(wrong_type, DTensor<double, 2>({2, 3}, 9.0)));

  DTensor<float, 2> wrong_shape({3, 2}, 9.0f);
  CHECK_THROWS_MATCHES(f.read_into("a", wrong_shape), io_error,
                       Catch::Matchers::Message(pre + "shape mismatch: expected (3, 2), found (2, 3) (tensor 'a')"));
  CHECK(samor_test::identical(wrong_shape, DTensor<float, 2>({3, 2}, 9.0f)));

  Tensor<float, Shape<2, 3, 1>> wrong_rank;
  wrong_rank.fill(9.0f);
  CHECK_THROWS_AS(f.read_into("a", wrong_rank), io_error);
  CHECK(wrong_rank(1, 2, 0) == 9.0f);

  CHECK_THROWS_MATCHES((f.read<float, 3>("a")), io_error,
                       Catch::Matchers::Message(pre + "shape mismatch: asked for rank 3, found shape (2, 3) of rank 2 (tensor 'a')"));
  CHECK_THROWS_MATCHES((f.read<std::int32_t, 1>("b")), io_error,
                       Catch::Matchers::Message(pre + "dtype mismatch: expected I32, found I64 (tensor 'b')"));
  CHECK_THROWS_MATCHES((f.read<float, 2>("nope")), io_error, Catch::Matchers::Message(pre + "no tensor named 'nope'"));
  CHECK_THROWS_AS(f.info("__metadata__"), io_error);

  // The right destination works after the refusals.
  DTensor<float, 2> right({2, 3});
  f.read_into("a", right);
  require_equal(right, random_tensor<float, 2>({2, 3}, 11));
}

TEST_CASE("the writer refuses empty, reserved, duplicate and non-UTF-8 names", "[io][safetensors]") {
  SafetensorsWriter w;
  const DTensor<float, 1> x({2}, {1, 2});
  CHECK_THROWS_AS(w.add("", x), error);
  CHECK_THROWS_AS(w.add("__metadata__", x), error);
  w.add("x", x);
  CHECK_THROWS_WITH(w.add("x", x), Contains("duplicate tensor name 'x'"));
  CHECK_THROWS_AS(w.add("bad\xff", x), error);
  CHECK_THROWS_AS(w.set_metadata("k", "bad\xff"), error);
  CHECK(w.size() == 1);
}

TEST_CASE("atomic write: replaces an existing file, failures leave it intact and no temp file",
          "[io][safetensors]") {
  TempDir dir;
  const auto path = dir / "ckpt.safetensors";
  small_writer().write(path);
  const std::string before = read_bytes(path);

  SafetensorsWriter other;
  other.add("only", DTensor<float, 1>({3}, {1, 2, 3}));

  SECTION("a successful write replaces the file") {
    other.write(path);
    const auto f = SafetensorsFile::open(path);
    CHECK(f.names() == std::vector<std::string>{"only"});
    CHECK(listing(dir.path) == std::vector<std::string>{"ckpt.safetensors"});
  }
  SECTION("into a directory that does not exist") {
    const auto missing = dir / "no_such_dir" / "ckpt.safetensors";
    CHECK_THROWS_MATCHES(other.write(missing), io_error,
                         Catch::Matchers::Predicate<io_error>([&](const io_error& e) {
                           const std::string m = e.what();
                           return m.rfind(missing.string() + ": ", 0) == 0 &&
                                  m.find("No such file or directory") != std::string::npos;
                         }));
    CHECK(read_bytes(path) == before);
    CHECK(!has_temp_file(dir.path));
  }
  SECTION("over a directory: refused before anything is written") {
    const auto target = dir / "a_dir";
    fs::create_directories(target / "inside");
    CHECK_THROWS_WITH(other.write(target), StartsWith(target.string() + ": refusing to replace it: it is a directory"));
    CHECK(fs::is_directory(target / "inside"));
    CHECK(!has_temp_file(dir.path));
    CHECK(read_bytes(path) == before);
  }
  SECTION("symbolic links planted at the temporary names a pid would give are never followed") {
    const auto victim = dir / "victim.txt";
    { std::ofstream(victim) << "keep me"; }
    for (long pid = ::getpid(); pid < ::getpid() + 4; ++pid) {
      fs::create_symlink(victim, fs::path(path.string() + ".tmp-" + std::to_string(pid)));
      fs::create_symlink(victim, fs::path(path.string() + ".tmp-" + std::to_string(pid) + "-0000000000000000"));
    }
    other.write(path);
    CHECK(read_bytes(victim) == "keep me");
    CHECK(fs::is_regular_file(fs::symlink_status(path)));
    CHECK(SafetensorsFile::open(path).names() == std::vector<std::string>{"only"});
  }
  SECTION("a symbolic link, a FIFO, a device node or a read-only file at the destination is refused") {
    const auto victim = dir / "victim.txt";
    { std::ofstream(victim) << "keep me"; }
    const auto link = dir / "link.safetensors";
    fs::create_symlink(victim, link);
    CHECK_THROWS_WITH(other.write(link), StartsWith(link.string() + ": refusing to replace it: it is a symbolic link"));
    CHECK(fs::is_symlink(link));
    CHECK(read_bytes(victim) == "keep me");
    const auto fifo = dir / "fifo";
    REQUIRE(::mkfifo(fifo.c_str(), 0644) == 0);
    CHECK_THROWS_WITH(other.write(fifo), Contains("it is a FIFO"));
    CHECK(fs::is_fifo(fifo));
    CHECK_THROWS_WITH(other.write("/dev/null"), StartsWith("/dev/null: refusing to replace it: it is a device node"));
    CHECK(fs::is_character_file("/dev/null"));
    fs::permissions(path, fs::perms::owner_read | fs::perms::group_read | fs::perms::others_read);
    CHECK_THROWS_WITH(other.write(path), Contains("it is a read-only file"));
    CHECK(read_bytes(path) == before);
    fs::permissions(path, fs::perms::owner_write, fs::perm_options::add);
    CHECK(!has_temp_file(dir.path));
  }
  SECTION("a replaced file keeps its permissions; stale temporaries of dead processes are cleaned") {
    fs::permissions(path, fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read);
    other.write(path);
    CHECK((fs::status(path).permissions() & fs::perms::all) ==
          (fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read));
    // A pid beyond pid_max is never alive; our own and a live one's (pid 1) are kept.
    const auto dead = fs::path(path.string() + ".tmp-999999999-0123456789abcdef");
    const auto mine = fs::path(path.string() + ".tmp-" + std::to_string(::getpid()) + "-0123456789abcdef");
    const auto alive = fs::path(path.string() + ".tmp-1-0123456789abcdef");
    const auto not_ours = dir / "notes.tmp-999999999";  // not the pattern
    for (const auto& p : {dead, mine, alive, not_ours}) std::ofstream(p) << "x";
    const auto removed = io::remove_stale_temporaries(dir.path);
    CHECK(removed == std::vector<fs::path>{dead});
    CHECK(!fs::exists(dead));
    CHECK(fs::exists(mine));
    CHECK(fs::exists(alive));
    CHECK(fs::exists(not_ours));
    for (const auto& p : {mine, alive, not_ours}) fs::remove(p);
  }
  SECTION("in a read-only directory (not as root)") {
    if (::geteuid() == 0) {
      WARN("running as root: permissions are not enforced, read-only case skipped");
    } else {
      fs::permissions(dir.path, fs::perms::owner_write | fs::perms::group_write | fs::perms::others_write,
                      fs::perm_options::remove);
      CHECK_THROWS_WITH(other.write(path), StartsWith(path.string() + ": ") && Contains("Permission denied"));
      fs::permissions(dir.path, fs::perms::owner_write, fs::perm_options::add);
      CHECK(read_bytes(path) == before);
      CHECK(!has_temp_file(dir.path));
    }
  }
  CHECK(SafetensorsFile::open(path).names().size() >= 1);
}
