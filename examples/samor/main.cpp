// SPDX-License-Identifier: MIT
// samor: the command-line tool. One binary, subcommands in three groups, one file each:
//   inspect / zoo / render                                   files without a model (file_commands.cpp)
//   train / eval / reconstruct / transfer / compose / export the part tokenizer (tokenizer_commands.cpp)
//   train-generator / generate / edit / eval-generator / export-generator
//                                                            the generator (generator_commands.cpp)
// The work is the library's (samor/api.hpp); these files parse options and print. Errors print
// FILE:LINE: message (for BVH files) and exit non-zero.

#include <cstdio>
#include <cstring>
#include <exception>

#include <CLI/CLI.hpp>

#include "file_commands.hpp"
#include "generator_commands.hpp"
#include "tokenizer_commands.hpp"

int main(int argc, char** argv) {
  CLI::App app{"samor: motion of articulated characters of any skeleton (BVH tools, procedural zoo, part tokenizer, text-to-motion generator)"};
  app.require_subcommand(1);
  auto file_commands = samor_cli::add_file_commands(app);
  auto model_commands = samor_cli::add_model_commands(app);
  auto generator_commands = samor_cli::add_generator_commands(app);

  CLI11_PARSE(app, argc, argv);
  try {
    if (const int rc = samor_cli::run_model_command(*model_commands); rc >= 0) return rc;
    if (const int rc = samor_cli::run_generator_command(*generator_commands); rc >= 0) return rc;
    if (const int rc = samor_cli::run_file_command(*file_commands); rc >= 0) return rc;
  } catch (const std::exception& e) {
    // Our messages already name their source ("samor train: ...", "samor::read_bvh: ...").
    const bool named = std::strncmp(e.what(), "samor", 5) == 0;
    std::fprintf(stderr, "%s%s\n", named ? "" : "samor: ", e.what());
    return 1;
  }
  return 0;
}
