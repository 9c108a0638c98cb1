# SPDX-License-Identifier: MIT
# The optional compiled part of samor (include/samor/core/compiled.hpp): the float
# instantiations of the models, layers, optimizer and trainers in one translation unit,
# samor_compiled.cpp. Code that links it is compiled with SAMOR_COMPILED and only calls them.
#
#   samor_add_compiled(<target> [LINK <libs>...] [DEFINITIONS <defs>...])
#
# makes a static library of it, built with the flags of the libraries in LINK (default
# samor::samor) and the DEFINITIONS, both passed on to whoever links <target>. The part must be
# built with the flags and ODR-relevant macros of the code that links it (-march=native,
# SAMOR_ASSERT_THROWS): one target per such set. samor's own build offers samor::compiled
# (default flags, built only when something links it).

if(EXISTS "${CMAKE_CURRENT_LIST_DIR}/samor_compiled.cpp")  # installed, or the build tree's package
  set(SAMOR_COMPILED_SOURCE "${CMAKE_CURRENT_LIST_DIR}/samor_compiled.cpp")
else()  # the source tree
  get_filename_component(SAMOR_COMPILED_SOURCE "${CMAKE_CURRENT_LIST_DIR}/../src/samor_compiled.cpp" ABSOLUTE)
endif()

function(samor_add_compiled target)
  cmake_parse_arguments(PARSE_ARGV 1 ARG "" "" "LINK;DEFINITIONS")
  if(ARG_UNPARSED_ARGUMENTS)
    message(FATAL_ERROR "samor_add_compiled(${target}): unexpected arguments ${ARG_UNPARSED_ARGUMENTS}")
  endif()
  if(NOT ARG_LINK)
    set(ARG_LINK samor::samor)
  endif()
  add_library(${target} STATIC "${SAMOR_COMPILED_SOURCE}")
  target_link_libraries(${target} PUBLIC ${ARG_LINK})
  target_compile_definitions(${target} PUBLIC SAMOR_COMPILED ${ARG_DEFINITIONS})
  # A Python module or another shared library may link it.
  set_target_properties(${target} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()
