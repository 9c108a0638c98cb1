// SPDX-License-Identifier: MIT
// libFuzzer target for the safetensors reader and what samor reads from a checkpoint's
// metadata (tools/fuzz_bvh.sh with FUZZ_TARGET=safetensors builds and runs it). io_error
// (and the configuration's parse_error) are the only acceptable failures. What parses must
// be consistent: every tensor's bytes lie inside the data section, the byte ranges tile it,
// the content hash is computable, and the configurations and statistics in the metadata
// either parse and validate or are refused with samor::error.

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <vector>

#include <samor/data/stats.hpp>
#include <samor/io/safetensors.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/generator/generator_config.hpp>

namespace {
[[noreturn]] void die(const char* what) {
  std::fprintf(stderr, "fuzz_safetensors: invariant broken: %s\n", what);
  std::abort();
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::vector<std::byte> bytes(size);
  for (std::size_t i = 0; i < size; ++i) bytes[i] = static_cast<std::byte>(data[i]);
  try {
    const auto f = samor::io::SafetensorsFile::from_bytes(std::move(bytes), "fuzz.safetensors");
    std::uint64_t total = 0;
    for (const auto& n : f.names()) {
      const auto& info = f.info(n);
      const auto raw = f.raw(n);
      if (raw.size() != info.end - info.begin) die("raw size differs from the byte range");
      if (info.end > f.data_size()) die("tensor bytes beyond the data section");
      total += raw.size();
    }
    if (total != f.data_size()) die("the tensors do not tile the data section");
    if (f.content_hash().rfind("h64:", 0) != 0) die("content hash");
    const auto& meta = f.metadata();
    if (auto it = meta.find("tokenizer.config"); it != meta.end()) {
      try {
        (void)samor::model::config_from_json(it->second);
      } catch (const samor::error&) {
      }
    }
    if (auto it = meta.find("generator.config"); it != meta.end()) {
      try {
        (void)samor::model::generator_config_from_json(it->second);
      } catch (const samor::error&) {
      }
    }
    if (auto it = meta.find("tokenizer.stats"); it != meta.end()) {
      try {
        (void)samor::data::stats_from_metadata(it->second);
      } catch (const samor::error&) {
      }
    }
  } catch (const samor::io_error&) {
  }
  return 0;
}
