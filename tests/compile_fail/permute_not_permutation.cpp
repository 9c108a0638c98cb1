// SPDX-License-Identifier: MIT
// EXPECT: must be a permutation
// permute<0, 0> repeats an axis.
#include <samor/core.hpp>  // only the module under test: each case compiles in seconds

void misuse() {
  samor::Tensor<float, samor::Shape<2, 3>> a;
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  auto v = samor::permute<0, 0>(a);
#else
  auto v = samor::permute<1, 0>(a);
#endif
  (void)v;
}
