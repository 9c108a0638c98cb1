// SPDX-License-Identifier: MIT
// The file subcommands of the `samor` tool (inspect, zoo, render): no model involved.
#pragma once

#include <memory>

#include <CLI/CLI.hpp>

namespace samor_cli {

struct FileCommands;

/// Registers the subcommands on app; the returned object holds their options.
std::shared_ptr<FileCommands> add_file_commands(CLI::App& app);

/// Runs the selected file subcommand: its exit status, or -1 when none was selected.
int run_file_command(FileCommands& commands);

}  // namespace samor_cli
