# SPDX-License-Identifier: MIT
# Example programs: small programs a user would copy.

function(samor_add_example name source)
  add_executable(${name} ${source})
  target_link_libraries(${name} PRIVATE samor_under_test samor_warnings samor_native)
endfunction()

samor_add_example(samor_least_squares least_squares.cpp)
