// SPDX-License-Identifier: MIT
// Threads standing in for the processes of a data-parallel job (samor::Collective), so that
// the trainers' job semantics are tested without MPI, under the sanitizers too.
#pragma once

#include <algorithm>
#include <barrier>
#include <exception>
#include <string>
#include <thread>
#include <vector>

#include <samor/core/collective.hpp>

namespace test {

using samor::Collective;

// N threads as the processes of a data-parallel job: each collective is an exchange through
// shared pointers between two barriers, summed in rank order (every member gets the same bits).
class ThreadJob {
 public:
  explicit ThreadJob(int n) : n_(n), sync_(n), slots_(static_cast<std::size_t>(n)) {
    for (int r = 0; r < n; ++r) members_.emplace_back(*this, r);
  }
  Collective& member(int r) { return members_[static_cast<std::size_t>(r)]; }

  /// Runs body(member, rank) on one thread per process, all at once; returns each process's
  /// error message (empty where it finished).
  template <class F>
  std::vector<std::string> run(F body) {
    std::vector<std::string> failures(static_cast<std::size_t>(n_));
    std::vector<std::jthread> procs;
    for (int r = 0; r < n_; ++r)
      procs.emplace_back([&, r] {
        try {
          body(member(r), r);
        } catch (const std::exception& e) {
          failures[static_cast<std::size_t>(r)] = e.what();
        }
      });
    procs.clear();  // joins
    return failures;
  }

 private:
  class Member final : public Collective {
   public:
    Member(ThreadJob& job, int rank) : job_(job), rank_(rank) {}
    int rank() const noexcept override { return rank_; }
    int size() const noexcept override { return job_.n_; }
    void sum(float* d, std::size_t n) override { job_.exchange(rank_, d, n, [](float& a, float b) { a += b; }); }
    void sum(double* d, std::size_t n) override { job_.exchange(rank_, d, n, [](double& a, double b) { a += b; }); }
    void max(double* d, std::size_t n) override { job_.exchange(rank_, d, n, [](double& a, double b) { a = std::max(a, b); }); }
    std::vector<long long> all_gather(long long v) override {
      std::vector<long long> all(static_cast<std::size_t>(job_.n_));
      all[static_cast<std::size_t>(rank_)] = v;
      job_.exchange(rank_, all.data(), all.size(), [](long long& a, long long b) { a += b; });  // zeros elsewhere
      return all;
    }

   private:
    ThreadJob& job_;
    int rank_;
  };

  template <class V, class Op>
  void exchange(int rank, V* data, std::size_t n, Op op) {
    slots_[static_cast<std::size_t>(rank)] = data;
    sync_.arrive_and_wait();
    std::vector<V> out(static_cast<const V*>(slots_[0]), static_cast<const V*>(slots_[0]) + n);
    for (int r = 1; r < n_; ++r)
      for (std::size_t i = 0; i < n; ++i) op(out[i], static_cast<const V*>(slots_[static_cast<std::size_t>(r)])[i]);
    sync_.arrive_and_wait();  // everyone has read before anyone writes
    std::copy(out.begin(), out.end(), data);
  }

  int n_;
  std::barrier<> sync_;
  std::vector<const void*> slots_;
  std::vector<Member> members_;
};

}  // namespace test
