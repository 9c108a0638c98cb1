// SPDX-License-Identifier: MIT
// EXPECT: static shapes differ
// Initializing a (2,3) tensor from a (3,2) expression.
#include <samor/core.hpp>  // only the module under test: each case compiles in seconds

void misuse() {
  samor::Tensor<float, samor::Shape<3, 2>> a;
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  samor::Tensor<float, samor::Shape<2, 3>> b = a * 2.0f;
#else
  samor::Tensor<float, samor::Shape<2, 3>> b = a.transpose() * 2.0f;
#endif
  (void)b;
}
