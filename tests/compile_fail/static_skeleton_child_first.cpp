// SPDX-License-Identifier: MIT
// EXPECT: every parent must come before its child
// Joint 1 names joint 2 as its parent: not in parent order.
#include <samor/skeleton/static_skeleton.hpp>  // only the module under test: each case compiles in seconds

void misuse() {
#ifndef SAMOR_COMPILE_FAIL_CONTROL
  samor::StaticSkeleton<-1, 2, 0> rig;
#else
  samor::StaticSkeleton<-1, 0, 1> rig;
#endif
  (void)rig;
}
