// SPDX-License-Identifier: MIT
// EXPECT: inner extents differ
// (2,3) x (4,5) with static shapes: the inner extents 3 and 4 differ.
#include <samor/core.hpp>  // only the module under test: each case compiles in seconds

void misuse() {
  samor::Tensor<float, samor::Shape<2, 3>> a;
  samor::Tensor<float, samor::Shape<4, 5>> b;
  samor::Tensor<float, samor::Shape<3, 5>> ok;
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  auto c = samor::matmul(a, b).eval();
  (void)c;
#else
  auto c = samor::matmul(a, ok).eval();
  (void)c;
#endif
}
