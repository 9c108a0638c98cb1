// SPDX-License-Identifier: MIT
// Threads standing in for the processes of a data-parallel job (samor::Collective), so that
// the trainers' job semantics are tested without MPI, under the sanitizers too: the library's
// samor::ThreadJob (core/thread_job.hpp), with each process's body on a thread of its own.
#pragma once

#include <exception>
#include <string>
#include <thread>
#include <vector>

#include <samor/core/collective.hpp>
#include <samor/core/thread_job.hpp>

namespace test {

using samor::Collective;

class ThreadJob {
 public:
  explicit ThreadJob(int n) : job_(n) {}
  Collective& member(int r) { return job_.rank(r); }

  /// Runs body(member, rank) on one thread per process, all at once; returns each process's
  /// error message (empty where it finished). A process that fails aborts the job, so the
  /// others leave their collectives with samor::JobAborted rather than wait forever.
  template <class F>
  std::vector<std::string> run(F body) {
    std::vector<std::string> failures(static_cast<std::size_t>(job_.size()));
    std::vector<std::jthread> procs;
    for (int r = 0; r < job_.size(); ++r)
      procs.emplace_back([&, r] {
        try {
          body(member(r), r);
        } catch (const std::exception& e) {
          failures[static_cast<std::size_t>(r)] = e.what();
          job_.abort();
        }
      });
    procs.clear();  // joins
    return failures;
  }

 private:
  samor::ThreadJob job_;
};

}  // namespace test
