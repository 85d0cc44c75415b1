# The Python package mscs_twin (docs/python.md): pybind11 over the bench's C++ API, for Debian's
# python3 (which has NumPy). Importable from the build tree with PYTHONPATH=<build>/python.
# Not in the sanitizer build: python3 cannot load an ASan-instrumented module without preloading
# the runtime.
if(TWIN_SANITIZE)
  return()
endif()
if(NOT DEFINED Python_EXECUTABLE AND EXISTS /usr/bin/python3)
  set(Python_EXECUTABLE /usr/bin/python3)  # Debian's, not a pyenv shim on PATH
endif()
set(PYBIND11_FINDPYTHON ON)
find_package(pybind11 2.10 CONFIG REQUIRED)
set(TWIN_PYTHON ${Python_EXECUTABLE} CACHE INTERNAL "The python3 the package is built for")
set(TWIN_PYTHON_PACKAGE_DIR ${CMAKE_BINARY_DIR}/python/mscs_twin)
pybind11_add_module(mscs_twin_core MODULE module.cpp convert.cpp)
set_target_properties(mscs_twin_core PROPERTIES OUTPUT_NAME _core
                                                LIBRARY_OUTPUT_DIRECTORY ${TWIN_PYTHON_PACKAGE_DIR})
target_link_libraries(mscs_twin_core PRIVATE twin::validation opencv_imgproc)
# The package's Python part, copied again whenever it changes.
add_custom_command(OUTPUT ${TWIN_PYTHON_PACKAGE_DIR}/__init__.py
                   COMMAND ${CMAKE_COMMAND} -E copy ${CMAKE_CURRENT_SOURCE_DIR}/mscs_twin/__init__.py
                           ${TWIN_PYTHON_PACKAGE_DIR}/__init__.py
                   DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/mscs_twin/__init__.py)
add_custom_target(mscs_twin_python ALL DEPENDS ${TWIN_PYTHON_PACKAGE_DIR}/__init__.py)
add_dependencies(mscs_twin_core mscs_twin_python)
# Where Debian's python3 looks under a prefix (/usr/local/lib/python3.11/dist-packages).
set(TWIN_PYTHON_INSTALL_DIR
    ${CMAKE_INSTALL_LIBDIR}/python${Python_VERSION_MAJOR}.${Python_VERSION_MINOR}/dist-packages
    CACHE PATH "Where cmake --install puts the Python package mscs_twin (relative to the prefix)")
install(TARGETS mscs_twin_core LIBRARY DESTINATION ${TWIN_PYTHON_INSTALL_DIR}/mscs_twin)
install(FILES mscs_twin/__init__.py DESTINATION ${TWIN_PYTHON_INSTALL_DIR}/mscs_twin)
