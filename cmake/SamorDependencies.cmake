# SPDX-License-Identifier: MIT
# samor's link dependencies. Included by the top-level CMakeLists.txt; samorConfig.cmake.in
# repeats the same steps for installed consumers.

find_package(Eigen3 3.4 REQUIRED NO_MODULE)

# Debian's xsimd 8.1 package links a phantom `xtl` target that it never defines, which would
# turn into `-lxtl` at link time. An empty imported target satisfies it. GLOBAL so that a
# consumer that adds samor with add_subdirectory() and calls find_package(xsimd) itself sees it.
if(NOT TARGET xtl)
  add_library(xtl INTERFACE IMPORTED GLOBAL)
endif()
find_package(xsimd REQUIRED)

set(THREADS_PREFER_PTHREAD_FLAG ON)
find_package(Threads REQUIRED)

# The JSON header of safetensors checkpoints (samor/io/safetensors.hpp).
find_package(nlohmann_json 3 REQUIRED)
