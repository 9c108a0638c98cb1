# SPDX-License-Identifier: MIT
# A downstream project that uses an installed (or exported build tree) samor.
cmake_minimum_required(VERSION 3.25)
project(samor_consumer_find_package LANGUAGES CXX)

find_package(samor 0.1 REQUIRED CONFIG)

# Set by the test driver (cmake/SamorRunConsumer.cmake): samor must come from there.
set(SAMOR_EXPECTED_DIR "" CACHE PATH "Directory (or prefix) samor must be found in")
if(SAMOR_EXPECTED_DIR)
  string(FIND "${samor_DIR}" "${SAMOR_EXPECTED_DIR}" _pos)
  if(NOT _pos EQUAL 0)
    message(FATAL_ERROR "found samor in ${samor_DIR}, expected under ${SAMOR_EXPECTED_DIR}")
  endif()
endif()
message(STATUS "samor ${samor_VERSION} from ${samor_DIR}")

add_executable(samor_consumer main.cpp)
target_link_libraries(samor_consumer PRIVATE samor::samor)
