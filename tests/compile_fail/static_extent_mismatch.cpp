// SPDX-License-Identifier: MIT
// EXPECT: static shapes differ
// Initializing a (2,3) tensor from a (3,2) expression.
#include <samor/samor.hpp>

void misuse() {
  samor::Tensor<float, samor::Shape<3, 2>> a;
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  samor::Tensor<float, samor::Shape<2, 3>> b = a * 2.0f;
#else
  samor::Tensor<float, samor::Shape<2, 3>> b = a.transpose() * 2.0f;
#endif
  (void)b;
}
