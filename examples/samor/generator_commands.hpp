// SPDX-License-Identifier: MIT
// The generator subcommands of the `samor` tool (train-generator, generate, edit,
// eval-generator), in their own translation unit: the generator's templates are instantiated
// once, here, and it compiles beside tokenizer_commands.cpp.
#pragma once

#include <memory>

#include <CLI/CLI.hpp>

namespace samor_cli {

struct GeneratorCommands;

/// Registers the subcommands on app; the returned object holds their options.
std::shared_ptr<GeneratorCommands> add_generator_commands(CLI::App& app);

/// Runs the selected generator subcommand: its exit status, or -1 when none was selected.
int run_generator_command(GeneratorCommands& commands);

}  // namespace samor_cli
