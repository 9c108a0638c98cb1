# SPDX-License-Identifier: MIT
cmake_minimum_required(VERSION 3.25)

project(samor VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "Header-only C++20 motion modelling for articulated characters of any skeleton")

list(APPEND CMAKE_MODULE_PATH "${PROJECT_SOURCE_DIR}/cmake")

option(SAMOR_BUILD_TESTS "Build samor's tests" ${PROJECT_IS_TOP_LEVEL})
option(SAMOR_BUILD_EXAMPLES "Build samor's examples" ${PROJECT_IS_TOP_LEVEL})
option(SAMOR_BUILD_BENCHMARKS "Build samor's benchmarks" ${PROJECT_IS_TOP_LEVEL})
option(SAMOR_BUILD_PYTHON "Build the samor Python module (needs python3-dev and pybind11-dev; skipped, said, without them)"
       ${PROJECT_IS_TOP_LEVEL})
option(SAMOR_USE_SINGLE_INCLUDE
       "Compile tests, examples and benchmarks against single_include/ instead of include/" OFF)

# ---------------------------------------------------------------------------------------------
# Dependencies
# ---------------------------------------------------------------------------------------------
include(SamorDependencies)  # Eigen3::Eigen, xsimd (with the phantom-xtl fix), Threads::Threads, nlohmann_json

# ---------------------------------------------------------------------------------------------
# The library
# ---------------------------------------------------------------------------------------------
include(GNUInstallDirs)

add_library(samor INTERFACE)
add_library(samor::samor ALIAS samor)
target_include_directories(samor INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(samor INTERFACE cxx_std_20)
# samor owns threading; Eigen must not start its own OpenMP pool.
target_compile_definitions(samor INTERFACE EIGEN_DONT_PARALLELIZE)
target_link_libraries(samor INTERFACE Eigen3::Eigen xsimd Threads::Threads nlohmann_json::nlohmann_json)

# The same library through the generated single header (tools/amalgamate.py).
set(SAMOR_SINGLE_INCLUDE_DIR "${PROJECT_SOURCE_DIR}/single_include")
add_library(samor_single INTERFACE)
add_library(samor::samor_single ALIAS samor_single)
target_include_directories(samor_single INTERFACE
  $<BUILD_INTERFACE:${SAMOR_SINGLE_INCLUDE_DIR}>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/samor_single>)
target_compile_features(samor_single INTERFACE cxx_std_20)
target_compile_definitions(samor_single INTERFACE EIGEN_DONT_PARALLELIZE)
target_link_libraries(samor_single INTERFACE Eigen3::Eigen xsimd Threads::Threads nlohmann_json::nlohmann_json)

# The optional compiled part (cmake/SamorCompiled.cmake): samor::compiled is the float models,
# layers, optimizer and trainers prebuilt with this build's flags; linking it makes a program's
# translation units call them instead of compiling them again. Built only when linked.
include(SamorCompiled)
samor_add_compiled(samor_compiled LINK samor)
set_target_properties(samor_compiled PROPERTIES EXCLUDE_FROM_ALL ON)
add_library(samor::compiled ALIAS samor_compiled)

# Opt-in helper for our own benchmarks and examples only; never linked into samor itself.
add_library(samor_native INTERFACE)
target_compile_options(samor_native INTERFACE -march=native)
# GCC 12 flags the self-initialized `__Y = __Y` inside its own AVX-512 intrinsic headers
# (reached through xsimd's exp/erf kernels) as maybe-uninitialized, or, once inlined into a
# larger function, as uninitialized: false positives, both.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(samor_native INTERFACE -Wno-maybe-uninitialized -Wno-uninitialized)
endif()

# What our tests, examples, benchmarks and the Python module compile against (see SAMOR_USE_SINGLE_INCLUDE).
# Also defines samor_warnings, the warning flags of our own code.
if(SAMOR_BUILD_TESTS OR SAMOR_BUILD_EXAMPLES OR SAMOR_BUILD_BENCHMARKS OR SAMOR_BUILD_PYTHON)
  include(SamorUnderTest)
endif()

# ---------------------------------------------------------------------------------------------
# Install and export
# ---------------------------------------------------------------------------------------------
include(CMakePackageConfigHelpers)
set(SAMOR_INSTALL_CMAKEDIR "${CMAKE_INSTALL_DATADIR}/cmake/samor" CACHE STRING
    "Where samorConfig.cmake is installed, relative to the prefix")

install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR} FILES_MATCHING PATTERN "*.hpp")
set(_samor_export_targets samor)
if(EXISTS "${SAMOR_SINGLE_INCLUDE_DIR}/samor/samor.hpp")
  install(FILES "${SAMOR_SINGLE_INCLUDE_DIR}/samor/samor.hpp"
          DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/samor_single/samor)
  list(APPEND _samor_export_targets samor_single)
endif()
install(TARGETS ${_samor_export_targets} EXPORT samorTargets)
install(EXPORT samorTargets NAMESPACE samor:: DESTINATION ${SAMOR_INSTALL_CMAKEDIR})
# The build tree is a package too: find_package(samor) with samor_DIR=<this build dir>.
export(EXPORT samorTargets NAMESPACE samor:: FILE "${PROJECT_BINARY_DIR}/samorTargets.cmake")

# The config only refers to CMAKE_CURRENT_LIST_DIR, so one file serves build tree and install.
configure_package_config_file(cmake/samorConfig.cmake.in "${PROJECT_BINARY_DIR}/samorConfig.cmake"
  INSTALL_DESTINATION ${SAMOR_INSTALL_CMAKEDIR}
  NO_SET_AND_CHECK_MACRO)
write_basic_package_version_file("${PROJECT_BINARY_DIR}/samorConfigVersion.cmake"
  COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
install(FILES "${PROJECT_BINARY_DIR}/samorConfig.cmake" "${PROJECT_BINARY_DIR}/samorConfigVersion.cmake"
        DESTINATION ${SAMOR_INSTALL_CMAKEDIR})
# The compiled part travels as source (samor_add_compiled builds it with the consumer's flags):
# beside the config, in the install tree and in the build tree's package.
install(FILES cmake/SamorCompiled.cmake src/samor_compiled.cpp DESTINATION ${SAMOR_INSTALL_CMAKEDIR})
configure_file(cmake/SamorCompiled.cmake "${PROJECT_BINARY_DIR}/SamorCompiled.cmake" COPYONLY)
configure_file(src/samor_compiled.cpp "${PROJECT_BINARY_DIR}/samor_compiled.cpp" COPYONLY)

# ---------------------------------------------------------------------------------------------
# Tests, examples, benchmarks
# ---------------------------------------------------------------------------------------------
# Data-parallel `mpirun -np N samor train` where MPI is found (Debian: libopenmpi-dev); the
# library stays header-only and MPI-free (samor/distributed/mpi_collective.hpp is opt-in).
option(SAMOR_WITH_MPI "Build the samor tool with MPI (data-parallel training) when MPI is found" ON)
set(SAMOR_CLI_WITH_MPI OFF)
if(SAMOR_WITH_MPI AND SAMOR_BUILD_EXAMPLES)
  find_package(MPI COMPONENTS CXX QUIET)
  if(MPI_CXX_FOUND)
    set(SAMOR_CLI_WITH_MPI ON)
    message(STATUS "samor: the samor tool trains data-parallel over MPI ${MPI_CXX_VERSION} (${MPIEXEC_EXECUTABLE})")
  else()
    message(STATUS "samor: MPI not found; the samor tool trains on one process (install libopenmpi-dev for mpirun)")
  endif()
endif()
if(SAMOR_BUILD_TESTS AND EXISTS "${PROJECT_SOURCE_DIR}/tests/CMakeLists.txt")
  enable_testing()
  add_subdirectory(tests)
endif()
if(SAMOR_BUILD_EXAMPLES AND EXISTS "${PROJECT_SOURCE_DIR}/examples/CMakeLists.txt")
  add_subdirectory(examples)
endif()
if(SAMOR_BUILD_PYTHON AND EXISTS "${PROJECT_SOURCE_DIR}/python/CMakeLists.txt")
  # tools/install_deps.sh installs NumPy, pytest and pybind11 for Debian's interpreter; an
  # interpreter earlier on the PATH (pyenv, conda) lacks them. -DPython3_EXECUTABLE=... builds
  # for another one (a virtual environment: its bin/python).
  if(NOT DEFINED Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
    set(Python3_EXECUTABLE /usr/bin/python3)
  endif()
  find_package(Python3 COMPONENTS Interpreter Development.Module)
  if(Python3_FOUND)
    find_package(pybind11 CONFIG QUIET)
  endif()
  if(Python3_FOUND AND pybind11_FOUND)
    add_subdirectory(python)
  else()
    message(STATUS "samor: the Python module is not built (needs python3-dev and pybind11-dev: tools/install_deps.sh)")
  endif()
endif()
if(SAMOR_BUILD_BENCHMARKS AND EXISTS "${PROJECT_SOURCE_DIR}/bench/CMakeLists.txt")
  add_subdirectory(bench)
endif()
