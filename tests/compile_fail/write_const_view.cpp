// SPDX-License-Identifier: MIT
// EXPECT: cannot assign through a view of const elements
// Views of a const tensor are read-only.
#include <samor/core.hpp>  // only the module under test: each case compiles in seconds

void misuse(const samor::Tensor<float, samor::Shape<2, 3>>& a, samor::Tensor<float, samor::Shape<2, 3>>& m) {
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  a.view() = 1.0f;
#else
  m.view() = 1.0f;
#endif
  (void)a;
  (void)m;
}
