// SPDX-License-Identifier: MIT
// Text to motion on any skeleton: the generator writes part tokens for the caption on the target
// rig, the tokenizer decodes them into that rig's channels.
//
//   samor_generate TARGET.bvh "TEXT" SECONDS OUT.bvh [SEED]   (the shipped models, or $SAMOR_MODEL_DIR)
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

#include <samor/samor.hpp>

int main(int argc, char** argv) try {
  if (argc != 5 && argc != 6) {
    std::fprintf(stderr, "usage: %s TARGET.bvh \"TEXT\" SECONDS OUT.bvh [SEED]\n", argv[0]);
    return 2;
  }
  char* end = nullptr;
  const double seconds = std::strtod(argv[3], &end);
  if (*end != '\0' || !(seconds > 0)) throw samor::error(std::string("SECONDS must be a number > 0, got '") + argv[3] + "'");
  auto gen = samor::Generator::load();      // the shipped generator and the tokenizer it was trained on
  const auto rig = samor::read_rig(argv[1]);
  samor::model::GenerationOptions options;  // iterations, temperature, top-k, guidance, seed
  if (argc == 6) {
    options.seed = std::strtoull(argv[5], &end, 10);
    if (*end != '\0' || argv[5][0] == '-' || argv[5][0] == '\0')
      throw samor::error(std::string("SEED must be a whole number >= 0, got '") + argv[5] + "'");
  }
  const samor::Tokens tokens = gen.generate(argv[2], rig, seconds, options);
  samor::write_bvh(argv[4], gen.tokenizer().decode(tokens, rig));
  std::printf("\"%s\" on %s: %lld steps x %lld tokens -> %s\n", argv[2], argv[1], static_cast<long long>(tokens.steps()),
              static_cast<long long>(tokens.tokens()), argv[4]);
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "samor_generate: %s\n", e.what());
  return 1;
}
