// SPDX-License-Identifier: MIT
// samor: the command-line tool. One binary, subcommands in three groups, one file each:
//   inspect / zoo / render                                   files without a model (file_commands.cpp)
//   train / eval / reconstruct / transfer / compose / export / average the part tokenizer (tokenizer_commands.cpp)
//   train-generator / generate / edit / eval-generator / export-generator / train-evaluator
//                                                            the generator and its evaluator (generator_commands.cpp)
// The work is the library's (samor/api.hpp); these files parse options and print. Errors print
// FILE:LINE: message (for BVH files) and exit non-zero.

// Built with MPI (SAMOR_WITH_MPI, when CMake finds it), `mpirun -np N samor train ...` trains
// (and train-generator) data-parallel: every process trains its share of each batch, process 0
// alone prints and writes.

#include <cstdio>
#include <cstring>
#include <exception>
#include <optional>
#include <string>

#include <unistd.h>

#include <CLI/CLI.hpp>

#include <samor/core/error.hpp>

#include "file_commands.hpp"
#include "generator_commands.hpp"
#include "job.hpp"
#include "tokenizer_commands.hpp"

#ifdef SAMOR_WITH_MPI
#include <samor/distributed/mpi_collective.hpp>
#endif

int main(int argc, char** argv) {
#ifdef SAMOR_WITH_MPI
  std::optional<samor::MpiSession> mpi;
  std::optional<samor::MpiCollective> world;
  if (samor::launched_by_mpi()) {
    mpi.emplace(argc, argv);
    world.emplace();
    samor_cli::job_slot() = &*world;
  }
#endif
  samor::Collective& job = samor_cli::job();
  CLI::App app{"samor: motion of articulated characters of any skeleton (BVH tools, procedural zoo, part tokenizer, text-to-motion generator)"};
  app.require_subcommand(1);
  auto file_commands = samor_cli::add_file_commands(app);
  auto model_commands = samor_cli::add_model_commands(app);
  auto generator_commands = samor_cli::add_generator_commands(app);

  CLI11_PARSE(app, argc, argv);
  // Processes other than 0 of a job keep quiet; their errors still reach the terminal.
  int error_fd = 2;
  if (job.rank() > 0) {
    error_fd = dup(2);
    if (!std::freopen("/dev/null", "w", stderr)) error_fd = 2;
  }
  try {
    if (job.size() > 1 && !app.got_subcommand("train") && !app.got_subcommand("train-generator"))
      throw samor::error("samor " + app.get_subcommands().front()->get_name() +
                         ": runs on one process; only `samor train` and `samor train-generator` train data-parallel over an "
                         "MPI job (" + std::to_string(job.size()) + " processes here)");
    if (const int rc = samor_cli::run_model_command(*model_commands); rc >= 0) return rc;
    if (const int rc = samor_cli::run_generator_command(*generator_commands); rc >= 0) return rc;
    if (const int rc = samor_cli::run_file_command(*file_commands); rc >= 0) return rc;
  } catch (const std::exception& e) {
    // Our messages already name their source ("samor train: ...", "samor::read_bvh: ...").
    const bool named = std::strncmp(e.what(), "samor", 5) == 0;
    std::string message = std::string(named ? "" : "samor: ") + e.what();
    if (job.size() > 1) message = "[process " + std::to_string(job.rank()) + " of " + std::to_string(job.size()) + "] " + message;
    message += "\n";
    if (write(error_fd, message.data(), message.size()) < 0) return 1;
#ifdef SAMOR_WITH_MPI
    // The other processes may be waiting in a reduction: end the whole job.
    if (world && job.size() > 1) world->abort("samor: ending the job (" + std::to_string(job.size()) + " processes)", 1);
#endif
    return 1;
  }
  return 0;
}
