// SPDX-License-Identifier: MIT
// The model subcommands of the `samor` tool (train, eval, reconstruct, transfer, compose),
// in their own translation unit: the tokenizer's templates are instantiated once, here.
#pragma once

#include <memory>

#include <CLI/CLI.hpp>

namespace samor_cli {

struct ModelCommands;

/// Registers the subcommands on app; the returned object holds their options.
std::shared_ptr<ModelCommands> add_model_commands(CLI::App& app);

/// Runs the selected model subcommand: its exit status, or -1 when none was selected.
int run_model_command(ModelCommands& commands);

}  // namespace samor_cli
