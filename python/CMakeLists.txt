# SPDX-License-Identifier: MIT
# The `samor` Python package: the pybind11 extension samor._samor (samor_module.cpp) and the
# package files beside it, assembled in <build>/python/samor/ so that PYTHONPATH=<build>/python
# imports it (the tests do); `cmake --install <build> --component python` installs it into
# SAMOR_PYTHON_INSTALL_DIR (default: the interpreter's platlib, site-packages); tools/install_python.sh
# does configure, build and install in one command.

# NO_EXTRAS: no link-time optimization (minutes of linking on a 2-core machine for nothing measurable).
pybind11_add_module(samor_python MODULE NO_EXTRAS samor_module.cpp)
target_link_libraries(samor_python PRIVATE samor_compiled_native samor_warnings)  # the compiled part, -march=native
# The build tree's module loads the source tree's shipped model; the installed package sets
# SAMOR_MODEL_DIR to the copy installed beside it (__init__.py).
target_compile_definitions(samor_python PRIVATE SAMOR_SHIPPED_MODEL_DIR="${PROJECT_SOURCE_DIR}/models/samor-small")
set(_pkg "${PROJECT_BINARY_DIR}/python/samor")
set_target_properties(samor_python PROPERTIES OUTPUT_NAME _samor LIBRARY_OUTPUT_DIRECTORY "${_pkg}")

set(_package_files __init__.py _samor.pyi py.typed)
foreach(_f IN LISTS _package_files)
  configure_file("${CMAKE_CURRENT_SOURCE_DIR}/samor/${_f}" "${_pkg}/${_f}" COPYONLY)
endforeach()

execute_process(COMMAND "${Python3_EXECUTABLE}" -c "import sysconfig; print(sysconfig.get_path('platlib'))"
                OUTPUT_VARIABLE _platlib OUTPUT_STRIP_TRAILING_WHITESPACE)
set(SAMOR_PYTHON_INSTALL_DIR "${_platlib}" CACHE PATH "Where `cmake --install --component python` puts the samor package")
install(TARGETS samor_python LIBRARY DESTINATION "${SAMOR_PYTHON_INSTALL_DIR}/samor" COMPONENT python EXCLUDE_FROM_ALL)
install(FILES samor/__init__.py samor/_samor.pyi samor/py.typed DESTINATION "${SAMOR_PYTHON_INSTALL_DIR}/samor"
        COMPONENT python EXCLUDE_FROM_ALL)
install(DIRECTORY "${PROJECT_SOURCE_DIR}/models/samor-small" DESTINATION "${SAMOR_PYTHON_INSTALL_DIR}/samor/models"
        COMPONENT python EXCLUDE_FROM_ALL)

# tests/python/test_samor.py under pytest (python3-pytest, python3-numpy), against this build's
# package, the samor tool (when the examples are built) and the shipped model.
if(SAMOR_BUILD_TESTS)
  set(_cli "")
  if(TARGET samor_cli)
    set(_cli "$<TARGET_FILE:samor_cli>")
  endif()
  add_test(NAME python.bindings
    COMMAND "${CMAKE_COMMAND}" -E env "PYTHONPATH=${PROJECT_BINARY_DIR}/python" "SAMOR_CLI=${_cli}"
            "SAMOR_MODEL_DIR=${PROJECT_SOURCE_DIR}/models/samor-small" PYTHONDONTWRITEBYTECODE=1
            "${Python3_EXECUTABLE}" -m pytest -q -p no:cacheprovider "${PROJECT_SOURCE_DIR}/tests/python")
  set_tests_properties(python.bindings PROPERTIES LABELS "python" TIMEOUT 600)
endif()
