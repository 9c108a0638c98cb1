# SPDX-License-Identifier: MIT
# libFuzzer targets (SAMOR_BUILD_FUZZERS=ON, clang only). tools/fuzz_bvh.sh configures a
# build directory with clang, builds samor_fuzz_bvh and runs it over a corpus seeded from
# ../shared/data/bvh. Not registered with ctest: fuzzing runs for a chosen time.

if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "SAMOR_BUILD_FUZZERS needs clang (libFuzzer); configure with "
                      "-DCMAKE_CXX_COMPILER=clang++ (found ${CMAKE_CXX_COMPILER_ID})")
endif()

set(SAMOR_FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g)

add_executable(samor_fuzz_bvh fuzz_bvh.cpp)
target_link_libraries(samor_fuzz_bvh PRIVATE samor_under_test samor_warnings)
target_compile_options(samor_fuzz_bvh PRIVATE ${SAMOR_FUZZ_FLAGS})
target_link_options(samor_fuzz_bvh PRIVATE ${SAMOR_FUZZ_FLAGS})
