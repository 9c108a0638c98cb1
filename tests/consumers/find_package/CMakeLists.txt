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

# The optional compiled part travels with the package as source: samor_add_compiled makes a
# library of it with this project's flags. Built only when linked (compiling it takes a minute;
# samor's own build compiles the same file through the same function), so check what it made.
samor_add_compiled(consumer_samor_compiled)
set_target_properties(consumer_samor_compiled PROPERTIES EXCLUDE_FROM_ALL ON)
get_target_property(_compiled_sources consumer_samor_compiled SOURCES)
get_target_property(_compiled_definitions consumer_samor_compiled INTERFACE_COMPILE_DEFINITIONS)
if(NOT EXISTS "${_compiled_sources}" OR NOT _compiled_definitions MATCHES "SAMOR_COMPILED")
  message(FATAL_ERROR "samor_add_compiled: source '${_compiled_sources}', definitions '${_compiled_definitions}'")
endif()
file(READ "${_compiled_sources}" _compiled_text)
if(NOT _compiled_text MATCHES "template class PartTokenizer<float>;")
  message(FATAL_ERROR "samor_add_compiled: ${_compiled_sources} is not samor's compiled part")
endif()
message(STATUS "samor's compiled part: ${_compiled_sources}")
