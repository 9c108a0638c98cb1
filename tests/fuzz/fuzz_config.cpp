// SPDX-License-Identifier: MIT
// libFuzzer target for the configuration JSON of the tokenizer and the generator
// (tools/fuzz_bvh.sh with FUZZ_TARGET=config). samor::error is the only acceptable failure;
// what parses validates and survives to_json -> from_json unchanged.

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/generator/generator_config.hpp>

namespace {
[[noreturn]] void die(const char* what) {
  std::fprintf(stderr, "fuzz_config: invariant broken: %s\n", what);
  std::abort();
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const auto c = samor::model::config_from_json(text);
    c.validate();
    const std::string once = samor::model::to_json(c);
    if (samor::model::to_json(samor::model::config_from_json(once)) != once) die("tokenizer config round trip");
  } catch (const samor::error&) {
  }
  try {
    const auto g = samor::model::generator_config_from_json(text);
    g.validate();
    const std::string once = samor::model::to_json(g);
    if (samor::model::to_json(samor::model::generator_config_from_json(once)) != once) die("generator config round trip");
  } catch (const samor::error&) {
  }
  return 0;
}
