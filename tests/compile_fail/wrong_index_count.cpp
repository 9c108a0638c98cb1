// SPDX-License-Identifier: MIT
// EXPECT: wrong number of indices
// Indexing a rank-2 tensor with three indices.
#include <samor/core.hpp>  // only the module under test: each case compiles in seconds

float misuse() {
  samor::Tensor<float, samor::Shape<2, 3>> a;
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  return a(0, 1, 2);
#else
  return a(0, 1);
#endif
}
