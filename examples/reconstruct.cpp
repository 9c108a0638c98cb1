// SPDX-License-Identifier: MIT
// A BVH clip through the tokenizer and back on its own skeleton: what the K = 8 part tokens per
// step keep of a motion (`samor eval` measures how far it is from the original).
//
//   samor_reconstruct CLIP.bvh OUT.bvh [MODEL]      (default: the shipped model, or $SAMOR_MODEL_DIR)
#include <cstdio>
#include <filesystem>

#include <samor/samor.hpp>

int main(int argc, char** argv) try {
  if (argc != 3 && argc != 4) {
    std::fprintf(stderr, "usage: %s CLIP.bvh OUT.bvh [MODEL]\n", argv[0]);
    return 2;
  }
  auto tok = samor::Tokenizer::load(argc == 4 ? argv[3] : "");  // a file, model folder or run directory
  const auto clip = samor::read_clip(argv[1]);
  const samor::Tokens codes = tok.encode(clip);                   // (S, K, Q)
  const samor::Clip back = tok.decode(codes, samor::Rig(clip));   // the same skeleton
  samor::write_bvh(argv[2], back);
  std::printf("%s: %lld frames -> %lld steps x %lld tokens x %lld layers -> %s\n", argv[1],
              static_cast<long long>(clip.frames()), static_cast<long long>(codes.steps()),
              static_cast<long long>(codes.tokens()), static_cast<long long>(codes.layers()), argv[2]);
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "samor_reconstruct: %s\n", e.what());
  return 1;
}
