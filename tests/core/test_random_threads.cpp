// SPDX-License-Identifier: MIT
// The seeded RNG (determinism, moments, state round trip) and the thread pool
// (coverage of ranges, exceptions, changing the thread count).

#include <atomic>
#include <chrono>
#include <thread>
#include <cmath>
#include <set>
#include <stdexcept>

#include "../test_util.hpp"

using namespace samor;

TEST_CASE("Rng is deterministic for a seed and restorable", "[core][random]") {
  Rng a(7), b(7), c(8);
  std::vector<std::uint64_t> xs;
  for (int i = 0; i < 100; ++i) {
    const auto x = a.next();
    CHECK(x == b.next());
    xs.push_back(x);
  }
  int same = 0;
  for (int i = 0; i < 100; ++i) same += c.next() == xs[static_cast<std::size_t>(i)];
  CHECK(same == 0);
  const auto st = a.state();
  const double u1 = a.uniform(), n1 = a.normal();
  a.set_state(st);
  CHECK(a.uniform() == u1);
  CHECK(a.normal() == n1);
}

TEST_CASE("Rng distributions have the right moments", "[core][random]") {
  Rng rng(123);
  DTensor<double, 1> n({200000});
  fill_normal(n, rng, 1.5, 2.0);
  const double m = mean(n);
  DTensor<double, 1> centered = n - m;
  const double var = mean(square(centered));
  CHECK(std::abs(m - 1.5) < 0.02);
  CHECK(std::abs(std::sqrt(var) - 2.0) < 0.02);
  DTensor<float, 1> u({100000});
  fill_uniform(u, rng, -1.0, 3.0);
  CHECK(samor::min(u, 0)() >= -1.0f);
  CHECK(samor::max(u) < 3.0f);
  CHECK(std::abs(mean(u) - 1.0f) < 0.02f);
  std::set<std::uint64_t> seen;
  for (int i = 0; i < 1000; ++i) {
    const auto v = rng.below(10);
    REQUIRE(v < 10);
    seen.insert(v);
  }
  CHECK(seen.size() == 10);
  // Fills are the same for any thread count and go through strided views in element order.
  DTensor<float, 2> t1({3, 4}), t2({4, 3});
  Rng r1(5), r2(5);
  fill_normal(t1, r1);
  fill_normal(t2.transpose(), r2);
  CHECK(samor_test::identical(t1, t2.transpose()));
}

TEST_CASE("parallel_for covers the range once, in contiguous chunks", "[core][threads]") {
  samor_test::ThreadCountGuard guard;
  for (int threads : {1, 2, 3}) {
    set_num_threads(threads);
    REQUIRE(num_threads() == threads);
    std::vector<std::atomic<int>> hits(1000);
    std::atomic<int> chunks{0};
    parallel_for(1000, 10, [&](index_t b, index_t e) {
      CHECK(b < e);
      ++chunks;
      for (index_t i = b; i < e; ++i) ++hits[static_cast<std::size_t>(i)];
    });
    for (auto& h : hits) CHECK(h.load() == 1);
    CHECK(chunks.load() == threads);
    // Fewer items than the grain asks for: one chunk.
    std::atomic<int> small{0};
    parallel_for(5, 10, [&](index_t b, index_t e) { small += static_cast<int>(e - b); });
    CHECK(small.load() == 5);
  }
  CHECK_THROWS_AS(set_num_threads(0), samor::error);
}

TEST_CASE("parallel regions in quick succession and after the workers sleep", "[core][threads]") {
  // The pool hands a region to spinning workers without a lock and wakes sleeping ones through
  // a condition variable: every region's work must be done, and seen by the caller, on both
  // paths, with regions back to back and with pauses long enough for the workers to sleep.
  samor_test::ThreadCountGuard guard;
  for (int threads : {2, 3}) {
    set_num_threads(threads);
    std::vector<long> v(64);
    long wrong = 0;
    for (int it = 0; it < 20000; ++it) {
      const index_t n = 1 + it % 64;
      parallel_for(n, 1, [&](index_t b, index_t e) {
        for (index_t i = b; i < e; ++i) v[static_cast<std::size_t>(i)] = it * 100 + i;
      });
      for (index_t i = 0; i < n; ++i) wrong += v[static_cast<std::size_t>(i)] != it * 100 + i;
      if (it % 2000 == 0) std::this_thread::sleep_for(std::chrono::milliseconds(2));  // the workers fall asleep
    }
    CHECK(wrong == 0);
  }
}

TEST_CASE("exceptions in parallel work reach the caller", "[core][threads]") {
  samor_test::ThreadCountGuard guard;
  set_num_threads(2);
  CHECK_THROWS_AS(parallel_for(100, 1,
                               [](index_t b, index_t) {
                                 if (b > 0) throw std::runtime_error("boom");
                               }),
                  std::runtime_error);
  // The pool still works afterwards.
  std::atomic<index_t> total{0};
  parallel_for(100, 1, [&](index_t b, index_t e) { total += e - b; });
  CHECK(total.load() == 100);
}
