// SPDX-License-Identifier: MIT
// samor from C++ in a dozen lines: a clip's motion on another skeleton (cross-topology
// transfer), then motion generated from text on that skeleton. The code between the README
// markers is the README's "C++ usage" section (a test keeps the two the same).
//
//   samor_quickstart SOURCE.bvh TARGET.bvh OUT_DIR      (the shipped model, or $SAMOR_MODEL_DIR)
#include <cstdio>
#include <filesystem>

#include <samor/samor.hpp>

int main(int argc, char** argv) try {
  if (argc != 4) {
    std::fprintf(stderr, "usage: %s SOURCE.bvh TARGET.bvh OUT_DIR\n", argv[0]);
    return 2;
  }
  const std::filesystem::path source = argv[1], target = argv[2], out = argv[3];
  // README begin
  auto tok = samor::Tokenizer::load();            // the shipped model; or a file, model folder or run directory
  auto clip = samor::read_clip(source);           // strict BVH reading; {.lenient = true} to opt in
  auto rig = samor::read_rig(target);             // a skeleton that receives motion
  samor::Tokens codes = tok.encode(clip);         // (S, K, Q): K = 8 part tokens per step, whatever the rig
  samor::write_bvh(out / "transfer.bvh", tok.decode(codes, rig));

  auto gen = samor::Generator::load();            // the generator with the tokenizer it was trained on
  auto walk = gen.generate("a person walks forward", rig, 4.0);
  samor::write_bvh(out / "generated.bvh", gen.tokenizer().decode(walk, rig));
  // README end
  std::printf("%s on %s: %lld steps x %lld tokens x %lld layers -> %s\n", source.string().c_str(), target.string().c_str(),
              static_cast<long long>(codes.steps()), static_cast<long long>(codes.tokens()), static_cast<long long>(codes.layers()),
              (out / "transfer.bvh").string().c_str());
  std::printf("generated %.1f s -> %s\n", walk.seconds(), (out / "generated.bvh").string().c_str());
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "samor_quickstart: %s\n", e.what());
  return 1;
}
