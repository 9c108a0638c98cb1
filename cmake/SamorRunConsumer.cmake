# SPDX-License-Identifier: MIT
# cmake -D MODE=add_subdirectory|find_package_build_tree|find_package_install
#       -D CONSUMER_SOURCE_DIR=... -D WORK_DIR=... -D SAMOR_SOURCE_DIR=... -D SAMOR_BUILD_DIR=...
#       -D CMAKE_GENERATOR=... [-D CMAKE_MAKE_PROGRAM=...] [-D CMAKE_CXX_COMPILER=...]
#       [-D BUILD_TYPE=...] -P SamorRunConsumer.cmake
#
# Configures, builds and runs one downstream project of tests/consumers/ from scratch in
# WORK_DIR. find_package_install first installs SAMOR_BUILD_DIR into WORK_DIR/prefix. The
# consumer checks that the samor it found is the one this mode means (SAMOR_EXPECTED_DIR).

foreach(_v MODE CONSUMER_SOURCE_DIR WORK_DIR SAMOR_SOURCE_DIR SAMOR_BUILD_DIR CMAKE_GENERATOR)
  if(NOT DEFINED ${_v})
    message(FATAL_ERROR "SamorRunConsumer.cmake: ${_v} is not set")
  endif()
endforeach()
if(NOT BUILD_TYPE)
  set(BUILD_TYPE Release)
endif()

function(run_step what)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE _rc OUTPUT_VARIABLE _out ERROR_VARIABLE _out)
  if(NOT _rc EQUAL 0)
    message(FATAL_ERROR "consumer ${MODE}: ${what} failed (${_rc}):\n${_out}")
  endif()
  message(STATUS "consumer ${MODE}: ${what}: ok")
endfunction()

file(REMOVE_RECURSE "${WORK_DIR}")
file(MAKE_DIRECTORY "${WORK_DIR}")

set(_args -G "${CMAKE_GENERATOR}" "-DCMAKE_BUILD_TYPE=${BUILD_TYPE}"
          # Only the paths given here may provide samor.
          -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF -DCMAKE_FIND_USE_SYSTEM_PACKAGE_REGISTRY=OFF)
if(CMAKE_MAKE_PROGRAM)
  list(APPEND _args "-DCMAKE_MAKE_PROGRAM=${CMAKE_MAKE_PROGRAM}")
endif()
if(CMAKE_CXX_COMPILER)
  list(APPEND _args "-DCMAKE_CXX_COMPILER=${CMAKE_CXX_COMPILER}")
endif()

if(MODE STREQUAL "add_subdirectory")
  list(APPEND _args "-DSAMOR_SOURCE_DIR=${SAMOR_SOURCE_DIR}")
elseif(MODE STREQUAL "find_package_build_tree")
  list(APPEND _args "-Dsamor_DIR=${SAMOR_BUILD_DIR}" "-DSAMOR_EXPECTED_DIR=${SAMOR_BUILD_DIR}")
elseif(MODE STREQUAL "find_package_install")
  set(_prefix "${WORK_DIR}/prefix")
  run_step("cmake --install" "${CMAKE_COMMAND}" --install "${SAMOR_BUILD_DIR}" --prefix "${_prefix}"
           --config "${BUILD_TYPE}")
  list(APPEND _args "-DCMAKE_PREFIX_PATH=${_prefix}" "-DSAMOR_EXPECTED_DIR=${_prefix}")
else()
  message(FATAL_ERROR "SamorRunConsumer.cmake: unknown MODE ${MODE}")
endif()

run_step("configure" "${CMAKE_COMMAND}" -S "${CONSUMER_SOURCE_DIR}" -B "${WORK_DIR}/build" ${_args})
run_step("build" "${CMAKE_COMMAND}" --build "${WORK_DIR}/build" --config "${BUILD_TYPE}")
run_step("run" "${WORK_DIR}/build/samor_consumer")
