// SPDX-License-Identifier: MIT
// EXPECT: static output width differs
// Linear<128, 512> feeding Linear<256, 10>: the widths are known at compile time.
#include <samor/nn.hpp>  // only the module under test: each case compiles in seconds

void misuse() {
  samor::Rng rng(0);
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  samor::nn::Sequential net{samor::nn::Linear<float, 128, 512>{rng}, samor::nn::Linear<float, 256, 10>{rng}};
#else
  samor::nn::Sequential net{samor::nn::Linear<float, 128, 512>{rng}, samor::nn::Linear<float, 512, 10>{rng}};
#endif
  (void)net;
}
