# SPDX-License-Identifier: MIT
# Example programs: small programs a user would copy.

function(samor_add_example name)
  add_executable(${name} ${ARGN})
  # The float models prebuilt once (the compiled part, core/compiled.hpp), -march=native.
  target_link_libraries(${name} PRIVATE samor_compiled_native samor_warnings)
endfunction()

samor_add_example(samor_least_squares least_squares.cpp)

# Programs on the library API that default to the model shipped in the source tree
# ($SAMOR_MODEL_DIR overrides): one per use, each run by ctest cli.examples against the tool.
function(samor_add_model_example name)
  samor_add_example(${name} ${ARGN})
  target_compile_definitions(${name} PRIVATE SAMOR_SHIPPED_MODEL_DIR="${PROJECT_SOURCE_DIR}/models/samor-small")
endfunction()
samor_add_model_example(samor_quickstart quickstart.cpp)      # the README's C++ usage: transfer, then text to motion
samor_add_model_example(samor_reconstruct reconstruct.cpp)    # a clip through the tokens and back
samor_add_model_example(samor_generate generate.cpp)          # text to motion on a given rig
samor_add_model_example(samor_edit edit.cpp)                  # part-wise editing

# The `samor` command-line tool.
find_package(CLI11 REQUIRED)
# examples/samor/: one file per command group (file_commands, tokenizer_commands, generator_commands).
samor_add_example(samor_cli samor/main.cpp samor/file_commands.cpp samor/tokenizer_commands.cpp
                  samor/generator_commands.cpp)  # the library owns the target name `samor`
target_link_libraries(samor_cli PRIVATE CLI11::CLI11)
# The model commands default to the model that ships in the source tree (SAMOR_MODEL_DIR overrides).
target_compile_definitions(samor_cli PRIVATE SAMOR_SHIPPED_MODEL_DIR="${PROJECT_SOURCE_DIR}/models/samor-small")
set_target_properties(samor_cli PROPERTIES OUTPUT_NAME samor)
if(SAMOR_CLI_WITH_MPI)  # found in the top-level CMakeLists.txt
  target_link_libraries(samor_cli PRIVATE MPI::MPI_CXX)
  target_compile_definitions(samor_cli PRIVATE SAMOR_WITH_MPI)
endif()

samor_add_example(samor_train_tokenizer train_tokenizer.cpp)
