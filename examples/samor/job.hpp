// SPDX-License-Identifier: MIT
// The data-parallel job this process belongs to: main() sets it when the process was started by
// an MPI launcher (a `samor` built with MPI); a job of one otherwise. Only `samor train` runs on
// more than one process. Light on purpose: main.cpp includes it without the library.
#pragma once

#include <samor/core/collective.hpp>

namespace samor_cli {

inline samor::Collective*& job_slot() {
  static samor::Collective* job = &samor::single_process();
  return job;
}
inline samor::Collective& job() { return *job_slot(); }

}  // namespace samor_cli
