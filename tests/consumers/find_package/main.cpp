// SPDX-License-Identifier: MIT
// A downstream program: the smallest real use of samor.
#include <samor/samor.hpp>

int main() {
  samor::Tensor<float, samor::Shape<2, 3>> a;
  a.fill(2.0f);
  samor::Tensor<float, samor::Shape<2, 3>> b = a + a;
  return b(1, 2) == 4.0f ? 0 : 1;
}
