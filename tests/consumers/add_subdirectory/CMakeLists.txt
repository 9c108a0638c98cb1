# SPDX-License-Identifier: MIT
# A downstream project that vendors samor's source tree with add_subdirectory().
cmake_minimum_required(VERSION 3.25)
project(samor_consumer_add_subdirectory LANGUAGES CXX)

set(SAMOR_SOURCE_DIR "" CACHE PATH "samor's source tree")
if(NOT EXISTS "${SAMOR_SOURCE_DIR}/CMakeLists.txt")
  message(FATAL_ERROR "set SAMOR_SOURCE_DIR to samor's source tree")
endif()
add_subdirectory("${SAMOR_SOURCE_DIR}" samor_build)

# samor is not the top-level project here: none of its tests, examples or benchmarks exist.
foreach(_option SAMOR_BUILD_TESTS SAMOR_BUILD_EXAMPLES SAMOR_BUILD_BENCHMARKS)
  if(${_option})
    message(FATAL_ERROR "${_option} is ON in a consumer; it must default to OFF")
  endif()
endforeach()
get_property(_samor_targets DIRECTORY "${SAMOR_SOURCE_DIR}" PROPERTY BUILDSYSTEM_TARGETS)
get_property(_samor_subdirs DIRECTORY "${SAMOR_SOURCE_DIR}" PROPERTY SUBDIRECTORIES)
get_property(_samor_tests DIRECTORY "${SAMOR_SOURCE_DIR}" PROPERTY TESTS)
if(_samor_subdirs OR _samor_tests)
  message(FATAL_ERROR "samor added subdirectories (${_samor_subdirs}) or tests (${_samor_tests})")
endif()
message(STATUS "samor targets in this build: ${_samor_targets}")

add_executable(samor_consumer main.cpp)
target_link_libraries(samor_consumer PRIVATE samor::samor)
