// SPDX-License-Identifier: MIT
// samor::ThreadJob (a data-parallel job of threads), samor::SerialKernels and
// model::ThreadReplicas' failure path: every rank receives the same bits, equal to a sum in
// rank order by hand; mismatched collectives and a failing thread end the job instead of
// hanging it.
#include <catch2/catch.hpp>

#include <atomic>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <thread>
#include <vector>

#include <samor/core.hpp>
#include <samor/training/thread_replicas.hpp>

#include "../thread_job.hpp"

using namespace samor;

TEST_CASE("thread job: sums, maxima and gathers give every rank the same bits", "[core]") {
  for (int N : {1, 2, 3, 5}) {
    INFO(N << " threads");
    constexpr std::size_t n = 1001;  // not a multiple of any N: uneven slices
    std::vector<std::vector<float>> f(static_cast<std::size_t>(N));
    std::vector<std::vector<double>> d(static_cast<std::size_t>(N)), m(static_cast<std::size_t>(N));
    std::vector<std::vector<long long>> gathered(static_cast<std::size_t>(N));
    for (int r = 0; r < N; ++r)
      for (std::size_t i = 0; i < n; ++i) {
        // Values of mixed magnitude, so that the order of the float sum shows in the bits.
        f[static_cast<std::size_t>(r)].push_back(static_cast<float>(std::sin(1.0 + i * 0.37 + r) * std::pow(10.0, static_cast<int>((i + static_cast<std::size_t>(r)) % 7) - 3)));
        d[static_cast<std::size_t>(r)].push_back(std::cos(i * 0.11 + r * 1.7) * 1e3 + r);
        m[static_cast<std::size_t>(r)].push_back(std::sin(i * 0.7 * (r + 1)));
      }
    // By hand, in rank order.
    std::vector<float> f_ref(n);
    std::vector<double> d_ref(n), m_ref(n);
    for (std::size_t i = 0; i < n; ++i) {
      float a = f[0][i];
      double b = d[0][i], c = m[0][i];
      for (int r = 1; r < N; ++r) {
        a += f[static_cast<std::size_t>(r)][i];
        b += d[static_cast<std::size_t>(r)][i];
        c = std::max(c, m[static_cast<std::size_t>(r)][i]);
      }
      f_ref[i] = a, d_ref[i] = b, m_ref[i] = c;
    }
    test::ThreadJob job(N);
    const auto failures = job.run([&](Collective& c, int r) {
      CHECK(c.rank() == r);
      CHECK(c.size() == N);
      const auto R = static_cast<std::size_t>(r);
      for (int round = 0; round < 3; ++round) {  // meetings in quick succession
        auto fr = f[R];
        auto dr = d[R], mr = m[R];
        c.sum(fr.data(), n);
        c.sum(dr.data(), n);
        c.max(mr.data(), n);
        if (round == 2) f[R] = fr, d[R] = dr, m[R] = mr;
      }
      gathered[R] = c.all_gather(100 + r);
    });
    for (int r = 0; r < N; ++r) {
      const auto R = static_cast<std::size_t>(r);
      CHECK(failures[R].empty());
      CHECK(f[R] == f_ref);
      CHECK(d[R] == d_ref);
      CHECK(m[R] == m_ref);
      REQUIRE(gathered[R].size() == static_cast<std::size_t>(N));
      for (int q = 0; q < N; ++q) CHECK(gathered[R][static_cast<std::size_t>(q)] == 100 + q);
    }
  }
  CHECK_THROWS_WITH(ThreadJob(0), Catch::Contains("at least one thread"));
  ThreadJob two(2);
  CHECK_THROWS_WITH(two.rank(2), Catch::Contains("not in [0, 2)"));
}

TEST_CASE("thread job: collectives of different lengths fail on every thread, and a failing thread ends the job", "[core]") {
  test::ThreadJob job(3);
  auto failures = job.run([&](Collective& c, int r) {
    std::vector<double> v(static_cast<std::size_t>(r == 1 ? 4 : 5), 1.0);
    c.sum(v.data(), v.size());
  });
  for (const auto& f : failures) CHECK_THAT(f, Catch::Contains("a collective of"));

  // Thread 2 fails before its collective: the others, waiting in theirs, are released.
  test::ThreadJob job2(3);
  failures = job2.run([&](Collective& c, int r) {
    if (r == 2) throw std::runtime_error("replica 2's data is bad");
    double x = 1;
    c.sum(&x, 1);
  });
  CHECK(failures[2] == "replica 2's data is bad");
  CHECK_THAT(failures[0], Catch::Contains("another thread of the job failed"));
  CHECK_THAT(failures[1], Catch::Contains("another thread of the job failed"));
}

namespace {
// The smallest trainer ThreadReplicas drives: each step sums its rank + 1 over the job.
struct CountingTrainer {
  Collective* job = nullptr;
  long long step_ = 0;
  double seconds = 0;
  int fail_at = -1;  // this replica throws at that step, outside any collective
  void distribute(Collective& j) { job = &j; }
  double step() {
    if (step_ + 1 == fail_at) throw std::runtime_error("replica " + std::to_string(job->rank()) + " failed");
    double x = job->rank() + 1.0;
    job->sum(&x, 1);
    ++step_;
    return x;
  }
  int validate() { return num_threads(); }  // what the replica's kernels would split over
  void check_replicas() {}
  long long steps() const { return step_; }
  double trained_seconds() const { return seconds; }
  void set_trained_seconds(double s) { seconds = s; }
};
}  // namespace

TEST_CASE("thread replicas: every replica steps at once on its own thread, and a failure is rethrown, not waited for", "[core]") {
  const int before = num_threads();
  set_num_threads(2);
  {
    model::ThreadReplicas<CountingTrainer> reps(4, [](int) { return std::make_unique<CountingTrainer>(); });
    CHECK(reps.step() == 1 + 2 + 3 + 4);
    CHECK(reps.step() == 10);
    CHECK(reps.steps() == 2);
    CHECK(reps.validate() == 1);  // kernels alone on each replica's thread
    std::atomic<int> distinct{0};
    std::vector<std::thread::id> ids(4);
    reps.each([&](CountingTrainer&, int r) {
      ids[static_cast<std::size_t>(r)] = std::this_thread::get_id();
      // parallel_for inside a replica stays on its thread
      parallel_for(1000, 1, [&](index_t, index_t) {
        if (std::this_thread::get_id() != ids[static_cast<std::size_t>(r)]) distinct.fetch_add(1);
      });
    });
    CHECK(distinct.load() == 0);
    for (int a = 0; a < 4; ++a)
      for (int b = a + 1; b < 4; ++b) CHECK(ids[static_cast<std::size_t>(a)] != ids[static_cast<std::size_t>(b)]);
    CHECK(num_threads() == 2);  // outside the replicas the pool is as it was
    {
      SerialKernels alone;
      CHECK(num_threads() == 1);
    }
    CHECK(num_threads() == 2);
  }
  {
    model::ThreadReplicas<CountingTrainer> reps(3, [](int r) {
      auto t = std::make_unique<CountingTrainer>();
      if (r == 1) t->fail_at = 2;
      return t;
    });
    CHECK(reps.step() == 6);
    CHECK_THROWS_WITH(reps.step(), "replica 1 failed");  // the cause, not the others' JobAborted
  }
  CHECK_THROWS_WITH(model::ThreadReplicas<CountingTrainer>(2, [](int) { return std::unique_ptr<CountingTrainer>(); }),
                    Catch::Contains("no trainer for replica 0"));
  set_num_threads(before);
}
