// SPDX-License-Identifier: MIT
// EXPECT: would dangle
// A view of a temporary tensor is refused at compile time.
#include <samor/core.hpp>  // only the module under test: each case compiles in seconds

void misuse() {
  samor::Tensor<float, samor::Shape<2, 3>> a;
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  auto v = (a * 2.0f).eval().transpose();
#else
  auto e = (a * 2.0f).eval();
  auto v = e.transpose();
#endif
  (void)v;
}
