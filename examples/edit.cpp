// SPDX-License-Identifier: MIT
// Part-wise editing: the tokens of some part slots of a clip are regenerated for a caption, every
// other token stays (here the arms or forelegs: front_left, front_right; any of root, spine,
// head, tail, front_left, front_right, hind_left, hind_right).
//
//   samor_edit SOURCE.bvh "TEXT" SLOTS OUT.bvh      (SLOTS: comma-separated; the shipped models)
#include <cstdio>
#include <filesystem>
#include <set>
#include <sstream>
#include <string>

#include <samor/samor.hpp>

int main(int argc, char** argv) try {
  if (argc != 5) {
    std::fprintf(stderr, "usage: %s SOURCE.bvh \"TEXT\" SLOTS OUT.bvh\n", argv[0]);
    return 2;
  }
  std::set<samor::index_t> slots;
  std::stringstream list(argv[3]);
  for (std::string name; std::getline(list, name, ',');) slots.insert(static_cast<samor::index_t>(samor::part_slot_from_name(name)));
  auto gen = samor::Generator::load();
  const auto clip = samor::read_clip(argv[1]);
  const samor::Rig rig(clip);
  const samor::Tokens before = gen.tokenizer().encode(clip);             // (S, K, Q)
  const samor::EditResult edited = gen.edit(before, rig, argv[2], slots);  // the whole clip; from / to seconds narrow it
  samor::write_bvh(argv[4], gen.tokenizer().decode(edited.tokens, rig));
  samor::index_t regenerated = 0;
  for (samor::index_t i = 0; i < edited.mask.size(); ++i) regenerated += edited.mask.data()[i];
  std::printf("%s: %lld of %lld tokens regenerated for \"%s\" -> %s\n", argv[1], static_cast<long long>(regenerated),
              static_cast<long long>(edited.mask.size()), argv[2], argv[4]);
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "samor_edit: %s\n", e.what());
  return 1;
}
