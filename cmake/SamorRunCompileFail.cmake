# SPDX-License-Identifier: MIT
# cmake -D BUILD_DIR=... -D TARGET=... -D SOURCE=... -D EXPECT=FAIL|SUCCESS [-D CONFIG=...]
#       -P SamorRunCompileFail.cmake
#
# Builds TARGET in BUILD_DIR. EXPECT=FAIL: passes only if the build fails AND the compiler's
# diagnostics match the regex on the `// EXPECT: <regex>` line of SOURCE (a CMake regex).
# EXPECT=SUCCESS (the .control twin, with SAMOR_COMPILE_FAIL_CONTROL defined): passes only if
# the build succeeds, so an unrelated error in the file cannot make the FAIL test pass.

foreach(_v BUILD_DIR TARGET SOURCE EXPECT)
  if(NOT DEFINED ${_v})
    message(FATAL_ERROR "SamorRunCompileFail.cmake: ${_v} is not set")
  endif()
endforeach()

set(_config_args)
if(CONFIG)
  set(_config_args --config "${CONFIG}")
endif()
execute_process(
  COMMAND "${CMAKE_COMMAND}" --build "${BUILD_DIR}" ${_config_args} --target "${TARGET}"
  OUTPUT_VARIABLE _output
  ERROR_VARIABLE _output
  RESULT_VARIABLE _result)

if(EXPECT STREQUAL "SUCCESS")
  if(NOT _result EQUAL 0)
    message(FATAL_ERROR "${TARGET}: the control build (SAMOR_COMPILE_FAIL_CONTROL defined) must "
                        "compile, but it failed:\n${_output}")
  endif()
  message(STATUS "${TARGET}: control compiles")
  return()
endif()

file(STRINGS "${SOURCE}" _expect_lines REGEX "^// EXPECT: ")
list(LENGTH _expect_lines _n)
if(NOT _n EQUAL 1)
  message(FATAL_ERROR "${SOURCE}: needs exactly one line `// EXPECT: <regex>`, found ${_n}")
endif()
string(REGEX REPLACE "^// EXPECT: " "" _regex "${_expect_lines}")
string(STRIP "${_regex}" _regex)

if(_result EQUAL 0)
  message(FATAL_ERROR "${TARGET}: compiled, but it must fail with a diagnostic matching "
                      "\"${_regex}\"")
endif()

# Match the compiler's diagnostics only, not the build tool's lines (the command line contains
# the file name, which could match the regex by accident).
set(_diagnostics "\n${_output}")
foreach(_tool_line "\\[[0-9]+/[0-9]+\\] " "FAILED: " "ninja: " "gmake" "[^\n]* -o [^\n]* -c "
                   "[^\n]* -c [^\n]* -o ")
  string(REGEX REPLACE "\n${_tool_line}[^\n]*" "" _diagnostics "${_diagnostics}")
endforeach()

if(NOT _diagnostics MATCHES "${_regex}")
  message(FATAL_ERROR "${TARGET}: failed to compile as expected, but no diagnostic matches "
                      "\"${_regex}\". Output:\n${_output}")
endif()
message(STATUS "${TARGET}: fails to compile with \"${CMAKE_MATCH_0}\", as expected")
