// SPDX-License-Identifier: MIT
#pragma once
// The processes of one data-parallel job and the few collective operations training needs:
// elementwise sums (gradients, the quantizer's EMA statistics, logged losses), maxima (a
// shared clock) and an all-gather of one integer per process (batch offsets). A single
// process is a job of one: `single_process()` does nothing and costs nothing, so code written
// against a Collective runs unchanged without MPI.
//
// The MPI implementation is a header of its own (samor/distributed/mpi_collective.hpp), which
// a program includes only when it links MPI; nothing here includes <mpi.h>.
//
//   samor::Collective& comm = samor::single_process();
//   std::vector<double> counts(C);  ...
//   comm.sum(counts.data(), counts.size());  // every process now holds the job's totals

#include <algorithm>
#include <cstddef>
#include <utility>
#include <vector>

namespace samor {

class Collective {
 public:
  virtual ~Collective() = default;
  /// This process's index in the job, 0 .. size() - 1.
  virtual int rank() const noexcept = 0;
  /// How many processes the job has.
  virtual int size() const noexcept = 0;
  /// In place, elementwise over every process's n values; every process receives the same
  /// bits (data-parallel replicas stay identical only if they do).
  virtual void sum(float* data, std::size_t n) = 0;
  virtual void sum(double* data, std::size_t n) = 0;
  /// In place, the elementwise maximum over every process.
  virtual void max(double* data, std::size_t n) = 0;
  /// Every process's value, in rank order.
  virtual std::vector<long long> all_gather(long long value) = 0;

  double sum(double value) {
    sum(&value, 1);
    return value;
  }
  double max(double value) {
    max(&value, 1);
    return value;
  }
  /// The sum of `value` over the processes before this one, and over all of them: where this
  /// process's share starts in the job's concatenation, and the job's total.
  struct Share {
    long long offset = 0, total = 0;
  };
  Share share(long long value) {
    const auto all = all_gather(value);
    Share s;
    for (std::size_t r = 0; r < all.size(); ++r) {
      if (static_cast<int>(r) < rank()) s.offset += all[r];
      s.total += all[r];
    }
    return s;
  }
  /// [begin, end) of this process's part when n items are split over the job in rank order,
  /// as evenly as possible (the first n % size() processes take one more).
  std::pair<std::size_t, std::size_t> part_of(std::size_t n) const {
    const auto p = static_cast<std::size_t>(size()), r = static_cast<std::size_t>(rank());
    const std::size_t base = n / p, extra = n % p;
    const std::size_t begin = r * base + std::min(r, extra);
    return {begin, begin + base + (r < extra ? 1 : 0)};
  }
};

/// A job of one process: every collective is the identity.
class SingleProcess final : public Collective {
 public:
  int rank() const noexcept override { return 0; }
  int size() const noexcept override { return 1; }
  void sum(float*, std::size_t) override {}
  void sum(double*, std::size_t) override {}
  void max(double*, std::size_t) override {}
  std::vector<long long> all_gather(long long value) override { return {value}; }
  using Collective::max;
  using Collective::sum;
};

/// The shared single-process collective (the default wherever a Collective is taken).
inline Collective& single_process() {
  static SingleProcess one;
  return one;
}

}  // namespace samor
