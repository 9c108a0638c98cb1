// SPDX-License-Identifier: MIT
// EXPECT: different element types
// float + double tensors need an explicit cast.
#include <samor/core.hpp>  // only the module under test: each case compiles in seconds

void misuse() {
  samor::Tensor<float, samor::Shape<2, 3>> a;
  samor::Tensor<double, samor::Shape<2, 3>> b;
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  auto c = (a + b).eval();
#else
  auto c = (samor::cast<double>(a) + b).eval();
#endif
  (void)c;
}
