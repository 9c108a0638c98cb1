// SPDX-License-Identifier: MIT
// tensor_memory(): live and peak bytes of tensor storage follow every allocation, copy, move and
// release (in whole 64-byte blocks), and reset_tensor_memory_peak() starts a new peak.

#include "../test_util.hpp"

#include <samor/core/storage.hpp>
#include <samor/core/tensor.hpp>

using namespace samor;

TEST_CASE("tensor memory: live and peak bytes follow allocations", "[core]") {
  const auto start = tensor_memory();
  reset_tensor_memory_peak();
  CHECK(tensor_memory().peak == start.live);
  {
    AlignedBuffer<float> a(100);  // 400 bytes -> 448 (7 blocks of 64)
    CHECK(tensor_memory().live == start.live + 448);
    AlignedBuffer<double> b(1, uninitialized);  // 8 -> 64
    CHECK(tensor_memory().live == start.live + 512);
    AlignedBuffer<float> c(a);  // a deep copy counts
    CHECK(tensor_memory().live == start.live + 960);
    AlignedBuffer<float> d(std::move(c));  // a move does not
    CHECK(tensor_memory().live == start.live + 960);
    d.resize(16);  // 448 freed, 64 allocated
    CHECK(tensor_memory().live == start.live + 576);
    AlignedBuffer<float> empty(0);
    CHECK(tensor_memory().live == start.live + 576);
  }
  CHECK(tensor_memory().live == start.live);
  // The peak: copy's buffer allocated before resize freed the old one.
  CHECK(tensor_memory().peak == start.live + 960 + 64);
  reset_tensor_memory_peak();
  CHECK(tensor_memory().peak == start.live);
  {
    Tensor<float, dynamic_shape<2>> t({3, 5});  // 60 bytes -> 64
    CHECK(tensor_memory().live == start.live + 64);
  }
  CHECK(tensor_memory().peak == start.live + 64);
  CHECK(tensor_memory().live == start.live);
}
