// SPDX-License-Identifier: MIT
// EXPECT: shapes do not broadcast
// Adding tensors of static shapes (2,3) and (4,5) must be rejected at compile time.
#include <samor/core.hpp>  // only the module under test: each case compiles in seconds

void misuse() {
  samor::Tensor<float, samor::Shape<2, 3>> a;
  samor::Tensor<float, samor::Shape<4, 5>> b;
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  auto c = (a + b).eval();
  (void)c;
#endif
  (void)a;
  (void)b;
}
