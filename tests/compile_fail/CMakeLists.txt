# SPDX-License-Identifier: MIT
# Compile-fail tests: static misuse of the API must be rejected with a readable diagnostic.
#
# Each tests/compile_fail/<name>.cpp (picked up automatically) holds one line
#     // EXPECT: <CMake regex the compiler's diagnostics must match>
# and wraps the misuse in `#ifndef SAMOR_COMPILE_FAIL_CONTROL ... #endif`. Two ctest tests:
#   compile_fail.<name>          builds the file; passes only if compilation FAILS and the
#                                diagnostics match the regex
#   compile_fail.<name>.control  builds it with SAMOR_COMPILE_FAIL_CONTROL defined; must
#                                compile, so a typo elsewhere in the file cannot pass as the
#                                expected failure
# The files are compiled (OBJECT libraries, not linked): no main() needed.

file(GLOB _cases CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.cpp")
set(_runner "${PROJECT_SOURCE_DIR}/cmake/SamorRunCompileFail.cmake")

foreach(_src IN LISTS _cases)
  get_filename_component(_name "${_src}" NAME_WE)
  file(STRINGS "${_src}" _expect REGEX "^// EXPECT: ")
  list(LENGTH _expect _n)
  if(NOT _n EQUAL 1)
    message(FATAL_ERROR "${_src}: a compile-fail test needs exactly one line `// EXPECT: <regex>`")
  endif()

  foreach(_variant fail control)
    if(_variant STREQUAL "fail")
      set(_target samor_compile_fail_${_name})
      set(_test compile_fail.${_name})
      set(_expect_result FAIL)
    else()
      set(_target samor_compile_fail_${_name}_control)
      set(_test compile_fail.${_name}.control)
      set(_expect_result SUCCESS)
    endif()
    add_library(${_target} OBJECT EXCLUDE_FROM_ALL "${_src}")
    target_link_libraries(${_target} PRIVATE samor_under_test)
    if(_variant STREQUAL "control")
      target_compile_definitions(${_target} PRIVATE SAMOR_COMPILE_FAIL_CONTROL)
    endif()
    add_test(NAME ${_test}
      COMMAND "${CMAKE_COMMAND}" -D "BUILD_DIR=${PROJECT_BINARY_DIR}" -D "TARGET=${_target}"
              -D "SOURCE=${_src}" -D "EXPECT=${_expect_result}" -D "CONFIG=$<CONFIG>"
              -P "${_runner}")
    set_tests_properties(${_test} PROPERTIES
      LABELS compile_fail
      RESOURCE_LOCK "${SAMOR_BUILD_TREE_LOCK}")
  endforeach()
endforeach()
