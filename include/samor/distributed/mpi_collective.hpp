// SPDX-License-Identifier: MIT
#pragma once
// MPI as a samor::Collective: data-parallel training over the processes of an MPI job
// (`mpirun -np N prog`, `srun prog` under Slurm). The only samor header that includes
// <mpi.h>: a program includes it when it links MPI (CMake: MPI::MPI_CXX); samor.hpp does not.
//
//   samor::MpiSession mpi(argc, argv);          // MPI_Init_thread .. MPI_Finalize
//   samor::MpiCollective job;                   // MPI_COMM_WORLD
//   trainer.distribute(job);                    // then step() on every process
//   if (job.rank() == 0) trainer.save(path);    // one writer
//
// Only the thread that initialized MPI calls it (MPI_THREAD_FUNNELED): samor's worker
// threads never do. Reductions use MPI_Allreduce, which gives every process the same
// result; TokenizerTrainer::check_replicas verifies that the replicas stayed identical.

#include <mpi.h>

#include <algorithm>
#include <climits>
#include <cstddef>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <samor/core/collective.hpp>
#include <samor/core/error.hpp>

namespace samor {

namespace detail {
inline void check_mpi(int rc, const char* what) {
  if (rc == MPI_SUCCESS) return;
  char text[MPI_MAX_ERROR_STRING];
  int len = 0;
  MPI_Error_string(rc, text, &len);
  throw error(std::string("samor::MpiCollective: ") + what + " failed: " + std::string(text, static_cast<std::size_t>(len)));
}
}  // namespace detail

/// Whether this process was started by an MPI launcher (Open MPI's mpirun / mpiexec, MPICH's
/// Hydra, Slurm's srun with PMI or PMIx): then MPI must be initialized; otherwise a program
/// runs alone without touching MPI.
inline bool launched_by_mpi() {
  for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE", "MPI_LOCALNRANKS"})
    if (std::getenv(v)) return true;
  return false;
}

/// MPI_Init_thread (funneled) on construction unless MPI is initialized already, and
/// MPI_Finalize on destruction if it initialized it. Errors of the job's calls return codes
/// (MpiCollective turns them into samor::error) instead of aborting without a word.
class MpiSession {
 public:
  MpiSession(int& argc, char**& argv) {
    int ready = 0;
    MPI_Initialized(&ready);
    if (ready) return;
    int provided = 0;
    detail::check_mpi(MPI_Init_thread(&argc, &argv, MPI_THREAD_FUNNELED, &provided), "MPI_Init_thread");
    MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN);
    owner_ = true;
  }
  MpiSession(const MpiSession&) = delete;
  MpiSession& operator=(const MpiSession&) = delete;
  ~MpiSession() {
    int done = 0;
    MPI_Finalized(&done);
    if (owner_ && !done) MPI_Finalize();
  }

 private:
  bool owner_ = false;
};

/// A communicator (MPI_COMM_WORLD by default) as a Collective.
class MpiCollective final : public Collective {
 public:
  explicit MpiCollective(MPI_Comm comm = MPI_COMM_WORLD) : comm_(comm) {
    detail::check_mpi(MPI_Comm_rank(comm_, &rank_), "MPI_Comm_rank");
    detail::check_mpi(MPI_Comm_size(comm_, &size_), "MPI_Comm_size");
  }
  int rank() const noexcept override { return rank_; }
  int size() const noexcept override { return size_; }
  void sum(float* data, std::size_t n) override { reduce(data, n, MPI_FLOAT, MPI_SUM, sizeof(float)); }
  void sum(double* data, std::size_t n) override { reduce(data, n, MPI_DOUBLE, MPI_SUM, sizeof(double)); }
  void max(double* data, std::size_t n) override { reduce(data, n, MPI_DOUBLE, MPI_MAX, sizeof(double)); }
  std::vector<long long> all_gather(long long value) override {
    std::vector<long long> out(static_cast<std::size_t>(size_));
    detail::check_mpi(MPI_Allgather(&value, 1, MPI_LONG_LONG, out.data(), 1, MPI_LONG_LONG, comm_), "MPI_Allgather");
    return out;
  }
  using Collective::max;
  using Collective::sum;

  /// Ends every process of the job: `message` on this process's stderr, then MPI_Abort. For
  /// an error one process met that the others cannot know of (they would wait forever).
  [[noreturn]] void abort(const std::string& message, int code = 1) const {
    std::fprintf(stderr, "%s\n", message.c_str());
    std::fflush(stderr);
    MPI_Abort(comm_, code);
    std::exit(code);  // MPI_Abort does not return; this keeps [[noreturn]] honest
  }

 private:
  // In place; counts above INT_MAX go in pieces.
  void reduce(void* data, std::size_t n, MPI_Datatype type, MPI_Op op, std::size_t width) {
    auto* bytes = static_cast<char*>(data);
    while (n > 0) {
      const std::size_t piece = std::min<std::size_t>(n, INT_MAX);
      detail::check_mpi(MPI_Allreduce(MPI_IN_PLACE, bytes, static_cast<int>(piece), type, op, comm_), "MPI_Allreduce");
      bytes += piece * width;
      n -= piece;
    }
  }

  MPI_Comm comm_;
  int rank_ = 0, size_ = 1;
};

}  // namespace samor
