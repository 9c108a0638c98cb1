# SPDX-License-Identifier: MIT
# libFuzzer targets (SAMOR_BUILD_FUZZERS=ON, clang only): the BVH reader, the safetensors /
# checkpoint reader and the configuration JSON. tools/fuzz_bvh.sh configures a build directory
# with clang, builds samor_fuzz_$FUZZ_TARGET and runs it over a seeded corpus (the ctest
# entries fuzz.* call it for a fixed time).

if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "SAMOR_BUILD_FUZZERS needs clang (libFuzzer); configure with "
                      "-DCMAKE_CXX_COMPILER=clang++ (found ${CMAKE_CXX_COMPILER_ID})")
endif()

set(SAMOR_FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g)

foreach(target bvh safetensors config)
  add_executable(samor_fuzz_${target} fuzz_${target}.cpp)
  target_link_libraries(samor_fuzz_${target} PRIVATE samor_under_test samor_warnings)
  target_compile_options(samor_fuzz_${target} PRIVATE ${SAMOR_FUZZ_FLAGS})
  target_link_options(samor_fuzz_${target} PRIVATE ${SAMOR_FUZZ_FLAGS})
endforeach()
