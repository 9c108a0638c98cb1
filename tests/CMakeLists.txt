# SPDX-License-Identifier: MIT
# samor's test suite. Everything here is registered with ctest:
#
#   <module>.<Catch2 test name>    one executable samor_test_<module> per folder tests/<module>/,
#                                  built from all its test_*.cpp, each Catch2 test case a ctest
#                                  test (labels: <module>; plus `long` for Catch2 tag [long]);
#                                  tests/native/ is built with -march=native
#   headers.self_contained         every include/samor/*/**.hpp compiles on its own, twice
#   io.export_imports_into_blender what samor exports imports into Blender (needs Blender)
#   io.export_reads_in_threejs     ... reads in three.js's BVHLoader (needs Node; npm ci of three)
#   io.export_reads_in_assimp      ... reads in Assimp (needs assimp-utils)
#   python.bindings                the Python module under pytest (python/CMakeLists.txt)
#   fuzz.bvh_reader_60s            libFuzzer over the BVH reader for 60 s (needs clang)
#   fuzz.safetensors_30s, fuzz.config_30s   the checkpoint reader and the configuration JSON
#   compile_fail.<name>[.control]  see tests/compile_fail/CMakeLists.txt
#   consumer.*                     downstream projects using find_package / add_subdirectory
#   cli.commands                   the samor tool end to end (tests/cli/test_cli.py; examples built)
#   cli.reliability                outputs, refused inputs and arguments, SIGKILLed training (test_reliability.py)
#   cli.examples                   the example programs against the tool; the README's C++ usage compiled (test_examples.py)
#   cli.view_in_browser            samor view's page in headless Chromium (test_view.py; skipped, said, without Chromium)
#   single_include.up_to_date      single_include/samor/samor.hpp matches include/

find_package(Catch2 2 REQUIRED)
include(Catch)

# Test data lives next to the repository (../shared); tests skip when it does not exist.
get_filename_component(_shared_default "${PROJECT_SOURCE_DIR}/../shared" ABSOLUTE)
set(SAMOR_SHARED_DIR "${_shared_default}" CACHE PATH "Shared test data (tests skip without it)")

# Tests that drive `cmake --build` on this build tree must not run two ninjas on it at once.
set(SAMOR_BUILD_TREE_LOCK samor_build_tree)

# ---------------------------------------------------------------------------------------------
# Unit tests: tests/<module>/**/test_*.cpp -> samor_test_<module>
# ---------------------------------------------------------------------------------------------
file(GLOB_RECURSE _test_sources CONFIGURE_DEPENDS RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}"
     "${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp")
set(_modules)
foreach(_src IN LISTS _test_sources)
  string(REGEX MATCH "^[^/]+/" _dir "${_src}")
  string(REGEX REPLACE "/$" "" _module "${_dir}")
  if(_module STREQUAL "" OR _module STREQUAL "consumers" OR _module STREQUAL "compile_fail")
    continue()
  endif()
  list(APPEND _modules "${_module}")
  list(APPEND _sources_of_${_module} "${_src}")
endforeach()
list(REMOVE_DUPLICATES _modules)
list(SORT _modules)

# One precompiled header (all of samor + Catch2) shared by every test executable: each
# test source otherwise re-parses Eigen, xsimd, nlohmann/json and the whole library.
# Header self-containment is checked separately (headers.self_contained), so the
# forced include cannot hide a missing #include. SAMOR_TEST_PCH=OFF turns it off.
option(SAMOR_TEST_PCH "Build the tests with a shared precompiled header" ON)
set(_pch_owner "")

foreach(_module IN LISTS _modules)
  set(_target samor_test_${_module})
  add_executable(${_target} ${_sources_of_${_module}})
  target_link_libraries(${_target} PRIVATE samor_warnings Catch2::Catch2WithMain)
  target_include_directories(${_target} PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}")  # "catch.hpp"
  if(_module STREQUAL "native")
    # tests/native/: compiled as the examples and benchmarks are (-march=native), so the
    # CPU-specific kernels they run are tested too; other flags than the shared PCH's. Header-only
    # (no compiled part), so the suite builds samor both ways.
    target_link_libraries(${_target} PRIVATE samor_under_test samor_native)
  else()
    # The float models come prebuilt from the compiled part (core/compiled.hpp).
    target_link_libraries(${_target} PRIVATE samor_compiled_tests)
    if(SAMOR_TEST_PCH)
      if(_pch_owner STREQUAL "")
        target_precompile_headers(${_target} PRIVATE <samor/samor.hpp> "${CMAKE_CURRENT_SOURCE_DIR}/catch.hpp")
        set(_pch_owner ${_target})
      else()
        target_precompile_headers(${_target} REUSE_FROM ${_pch_owner})
      endif()
    endif()
  endif()
  target_compile_definitions(${_target} PRIVATE
    SAMOR_ASSERT_THROWS
    SAMOR_SHARED_DIR="${SAMOR_SHARED_DIR}"
    SAMOR_TESTS_DIR="${CMAKE_CURRENT_SOURCE_DIR}")  # committed fixtures: tests/<module>/fixtures/
  # -w NoTests: a ctest entry whose name matches no Catch2 test fails instead of passing
  # silently (a ';' in a test name splits it into two ctest entries that match nothing).
  catch_discover_tests(${_target}
    TEST_PREFIX "${_module}."
    EXTRA_ARGS -w NoTests
    PROPERTIES LABELS "${_module}")
  # Label the Catch2 test cases tagged [long] with the ctest label `long` (the asan test preset
  # excludes it). Runs after the discovery step above, at build time, like it.
  set(_labels_file "${CMAKE_CURRENT_BINARY_DIR}/${_target}_long_labels.cmake")
  add_custom_command(TARGET ${_target} POST_BUILD
    BYPRODUCTS "${_labels_file}"
    COMMAND "${CMAKE_COMMAND}" -D "TEST_EXECUTABLE=$<TARGET_FILE:${_target}>"
            -D "TEST_PREFIX=${_module}." -D "TEST_LABELS=${_module}" -D "OUTPUT=${_labels_file}"
            -P "${PROJECT_SOURCE_DIR}/cmake/SamorCatchLongLabels.cmake"
    VERBATIM)
  set(_labels_include "${CMAKE_CURRENT_BINARY_DIR}/${_target}_long_labels_include.cmake")
  file(WRITE "${_labels_include}" "if(EXISTS \"${_labels_file}\")\n  include(\"${_labels_file}\")\nendif()\n")
  set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES "${_labels_include}")
endforeach()

# ---------------------------------------------------------------------------------------------
# Every header compiles on its own (include/ only: the single header has no separate headers)
# ---------------------------------------------------------------------------------------------
if(NOT SAMOR_USE_SINGLE_INCLUDE)
  include(SamorHeaderCheck)
  samor_add_header_check()
endif()

# ---------------------------------------------------------------------------------------------
# What samor exports imports into Blender (include/ build only; skipped without Blender or
# ../shared). tests/io/test_bvh_export.cpp checks the committed Blender positions everywhere.
# ---------------------------------------------------------------------------------------------
if(NOT SAMOR_USE_SINGLE_INCLUDE AND TARGET samor_test_io)
  add_test(NAME io.export_imports_into_blender
    COMMAND bash "${PROJECT_SOURCE_DIR}/tools/blender_export_check.sh"
            "$<TARGET_FILE:samor_test_io>" "${SAMOR_SHARED_DIR}")
  set_tests_properties(io.export_imports_into_blender PROPERTIES LABELS "io;blender" SKIP_RETURN_CODE 77)
  # three.js's BVHLoader (Node; three from tools/threejs/package-lock.json, npm ci on first use).
  add_test(NAME io.export_reads_in_threejs
    COMMAND bash "${PROJECT_SOURCE_DIR}/tools/threejs_export_check.sh" "$<TARGET_FILE:samor_test_io>")
  set_tests_properties(io.export_reads_in_threejs PROPERTIES LABELS "io;threejs" SKIP_RETURN_CODE 77 TIMEOUT 300)
  # Assimp (Debian assimp-utils: `assimp dump` of each export, world positions from its scene).
  add_test(NAME io.export_reads_in_assimp
    COMMAND bash "${PROJECT_SOURCE_DIR}/tools/assimp_export_check.sh" "$<TARGET_FILE:samor_test_io>")
  set_tests_properties(io.export_reads_in_assimp PROPERTIES LABELS "io;assimp" SKIP_RETURN_CODE 77 TIMEOUT 300)
endif()

# ---------------------------------------------------------------------------------------------
# Compile-fail tests
# ---------------------------------------------------------------------------------------------
# Only in the include/ build: the single header is the same text, and compiling every case
# twice more against it (with the sanitizers) cost the CI run five minutes for nothing new.
if(NOT SAMOR_USE_SINGLE_INCLUDE AND EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/compile_fail/CMakeLists.txt")
  add_subdirectory(compile_fail)
endif()

# ---------------------------------------------------------------------------------------------
# libFuzzer targets (clang only): tools/fuzz_bvh.sh builds them in a clang build tree of its
# own; the ctest entry fuzz.bvh_reader_60s runs it for 60 s (include/ build only, where a
# clang++ exists; the reader is the same text in the single header).
# ---------------------------------------------------------------------------------------------
option(SAMOR_BUILD_FUZZERS "Build the libFuzzer targets in tests/fuzz (needs clang)" OFF)
if(SAMOR_BUILD_FUZZERS)
  add_subdirectory(fuzz)
elseif(NOT SAMOR_USE_SINGLE_INCLUDE)
  find_program(SAMOR_FUZZ_CXX NAMES clang++-14 clang++ DOC "clang for the libFuzzer test")
  if(SAMOR_FUZZ_CXX)
    add_test(NAME fuzz.bvh_reader_60s
      COMMAND "${CMAKE_COMMAND}" -E env "CXX=${SAMOR_FUZZ_CXX}" "FUZZ_BUILD_DIR=${PROJECT_BINARY_DIR}/fuzz" JOBS=1
              bash "${PROJECT_SOURCE_DIR}/tools/fuzz_bvh.sh" 60 "${SAMOR_SHARED_DIR}")
    set_tests_properties(fuzz.bvh_reader_60s PROPERTIES LABELS fuzz TIMEOUT 600 RESOURCE_LOCK samor_fuzz_build)
    # The safetensors / checkpoint reader and the configuration JSON, 30 s each (same build tree).
    foreach(target safetensors config)
      add_test(NAME fuzz.${target}_30s
        COMMAND "${CMAKE_COMMAND}" -E env "CXX=${SAMOR_FUZZ_CXX}" "FUZZ_BUILD_DIR=${PROJECT_BINARY_DIR}/fuzz" JOBS=1
                FUZZ_TARGET=${target} bash "${PROJECT_SOURCE_DIR}/tools/fuzz_bvh.sh" 30 "${SAMOR_SHARED_DIR}")
      set_tests_properties(fuzz.${target}_30s PROPERTIES LABELS fuzz TIMEOUT 600 RESOURCE_LOCK samor_fuzz_build)
    endforeach()
  else()
    message(STATUS "samor: no clang++; fuzz.bvh_reader_60s is not registered (tools/fuzz_bvh.sh needs clang)")
  endif()
endif()

# ---------------------------------------------------------------------------------------------
# Downstream consumers (normal configuration only: they use include/ and the install tree)
# ---------------------------------------------------------------------------------------------
if(NOT SAMOR_USE_SINGLE_INCLUDE)
  set(_consumer_common
    -D "CMAKE_GENERATOR=${CMAKE_GENERATOR}"
    -D "CMAKE_MAKE_PROGRAM=${CMAKE_MAKE_PROGRAM}"
    -D "CMAKE_CXX_COMPILER=${CMAKE_CXX_COMPILER}"
    -D "BUILD_TYPE=$<IF:$<CONFIG:>,Release,$<CONFIG>>"
    -D "SAMOR_SOURCE_DIR=${PROJECT_SOURCE_DIR}"
    -D "SAMOR_BUILD_DIR=${PROJECT_BINARY_DIR}")
  set(_consumer_script "${PROJECT_SOURCE_DIR}/cmake/SamorRunConsumer.cmake")
  set(_consumer_work "${CMAKE_CURRENT_BINARY_DIR}/consumers")
  foreach(_mode add_subdirectory find_package_build_tree find_package_install)
    if(_mode STREQUAL "add_subdirectory")
      set(_project add_subdirectory)
    else()
      set(_project find_package)
    endif()
    add_test(NAME consumer.${_mode}
      COMMAND "${CMAKE_COMMAND}" ${_consumer_common}
              -D "MODE=${_mode}"
              -D "CONSUMER_SOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/consumers/${_project}"
              -D "WORK_DIR=${_consumer_work}/${_mode}"
              -P "${_consumer_script}")
    set_tests_properties(consumer.${_mode} PROPERTIES LABELS consumer)
  endforeach()
endif()

# ---------------------------------------------------------------------------------------------
# The `samor` tool end to end (where the examples are built): timed training, export, the
# shipped model as the default, inspect's slot report
# ---------------------------------------------------------------------------------------------
find_package(Python3 COMPONENTS Interpreter)
if(SAMOR_BUILD_EXAMPLES AND Python3_Interpreter_FOUND)
  add_test(NAME cli.commands
    COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/cli/test_cli.py" "$<TARGET_FILE:samor_cli>"
            "${PROJECT_SOURCE_DIR}/models/samor-small")
  set_tests_properties(cli.commands PROPERTIES LABELS cli TIMEOUT 600)
  add_test(NAME cli.reliability
    COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/cli/test_reliability.py" "$<TARGET_FILE:samor_cli>" 4)
  set_tests_properties(cli.reliability PROPERTIES LABELS cli TIMEOUT 600
                       ENVIRONMENT "SAMOR_MODEL_DIR=${PROJECT_SOURCE_DIR}/models/samor-small")
  add_test(NAME cli.examples
    COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/cli/test_examples.py" "$<TARGET_FILE:samor_cli>"
            "$<TARGET_FILE:samor_quickstart>" "${PROJECT_SOURCE_DIR}/README.md" "$<TARGET_FILE:samor_reconstruct>"
            "$<TARGET_FILE:samor_generate>" "$<TARGET_FILE:samor_edit>" "$<TARGET_FILE:samor_train_tokenizer>")
  set_tests_properties(cli.examples PROPERTIES LABELS cli TIMEOUT 600)
  # Data-parallel training over MPI, where the tool is built with it and a launcher is found.
  if(SAMOR_CLI_WITH_MPI AND MPIEXEC_EXECUTABLE)
    add_test(NAME cli.mpi_data_parallel
      COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/cli/test_mpi.py" "$<TARGET_FILE:samor_cli>"
              "${MPIEXEC_EXECUTABLE}")
    set_tests_properties(cli.mpi_data_parallel PROPERTIES LABELS "cli;mpi" TIMEOUT 600)
  else()
    message(STATUS "samor: the samor tool is built without MPI; cli.mpi_data_parallel is not registered")
  endif()
  add_test(NAME cli.view_in_browser
    COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/cli/test_view.py" "$<TARGET_FILE:samor_cli>")
  set_tests_properties(cli.view_in_browser PROPERTIES LABELS "cli;browser" TIMEOUT 600 SKIP_RETURN_CODE 77
                       ENVIRONMENT "SAMOR_MODEL_DIR=${PROJECT_SOURCE_DIR}/models/samor-small")
endif()

# ---------------------------------------------------------------------------------------------
# The committed single header is current
# ---------------------------------------------------------------------------------------------
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND)
  add_test(NAME single_include.up_to_date
    COMMAND "${Python3_EXECUTABLE}" "${PROJECT_SOURCE_DIR}/tools/amalgamate.py" --check
    WORKING_DIRECTORY "${PROJECT_SOURCE_DIR}")
  set_tests_properties(single_include.up_to_date PROPERTIES LABELS single_include)
else()
  message(STATUS "samor: python3 not found; single_include.up_to_date is not registered")
endif()
