cmake_minimum_required(VERSION 3.22)
project(mscs_twin VERSION 0.1.0 LANGUAGES C CXX)  # C: FindMPI (for VTK, for PCL) needs it

# Release unless the user asks otherwise; never override an explicit choice.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
# The static libraries link into the Python module too (validation/python).
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

option(TWIN_BUILD_TESTS "Build the GoogleTest suite" ON)
option(TWIN_WERROR "Treat warnings as errors" OFF)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
endif()

add_compile_options(-Wall -Wextra -Wpedantic -Wno-deprecated-declarations)
# No code reads errno from maths functions; this lets sqrt compile to one instruction.
add_compile_options(-fno-math-errno)
if(TWIN_WERROR)
  add_compile_options(-Werror)
endif()

# The sanitizer build (ci/sanitize): AddressSanitizer and UndefinedBehaviorSanitizer, every
# finding fatal. TWIN_FUZZ (clang only) instruments the code for libFuzzer as well and builds the
# fuzz programs tests/fuzz/fuzz_<target>; both serve one build.
option(TWIN_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(TWIN_FUZZ "Build the libFuzzer targets (clang)" OFF)
if(TWIN_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all
                      -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()
if(TWIN_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "TWIN_FUZZ needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d video)
find_package(embree 3 REQUIRED)
find_package(assimp REQUIRED)
find_package(yaml-cpp REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(fmt REQUIRED)
find_package(TBB REQUIRED)
# PCL 1.13 loads VTK, whose Debian targets name MPI::MPI_C without finding MPI themselves.
find_package(MPI QUIET COMPONENTS C)
find_package(PCL 1.13 REQUIRED COMPONENTS common io features kdtree search)
# CT volumes and their bone isosurface (sim/ct_volume.cpp and ct_readers.cpp only).
find_package(VTK 9.1 REQUIRED COMPONENTS CommonCore CommonDataModel CommonExecutionModel IOImage
             FiltersCore)
find_package(nanoflann REQUIRED)
find_package(ZLIB REQUIRED)  # NIfTI headers, read before VTK (sim/ct_readers.cpp)
# The OpenGL renderer (sim/gl_renderer.cpp and gl_context.cpp): EGL (glvnd + Mesa) and OSMesa,
# both headless.
find_package(OpenGL REQUIRED COMPONENTS OpenGL EGL)
find_package(PkgConfig REQUIRED)
pkg_check_modules(OSMESA REQUIRED IMPORTED_TARGET GLOBAL osmesa)
# The segmenter's module (pipeline/segmentation/torch_module.cpp only): Debian's libtorch-dev, CPU.
find_package(Torch REQUIRED)
# Optional: Open3D's colored ICP as the benchmark's reference (here, so that its targets are seen
# by every directory that links twin_validation).
find_package(Open3D QUIET)

include(GNUInstallDirs)  # before the libraries: their install include path
add_subdirectory(pipeline)
add_subdirectory(sim)
add_subdirectory(validation)

if(TWIN_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()

# `cmake --install`: the program, headers, static libraries and an exported CMake package
# (find_package(MscsTwin CONFIG) gives MscsTwin::io, ::geometry, ::sim, ::pipeline, ::validation).
include(CMakePackageConfigHelpers)
set_target_properties(twin_io PROPERTIES EXPORT_NAME io)
set_target_properties(twin_geometry PROPERTIES EXPORT_NAME geometry)
set_target_properties(twin_sim PROPERTIES EXPORT_NAME sim)
set_target_properties(twin_pipeline PROPERTIES EXPORT_NAME pipeline)
set_target_properties(twin_bag PROPERTIES EXPORT_NAME bag)
set_target_properties(twin_validation PROPERTIES EXPORT_NAME validation)
set_target_properties(twin_segmenter_runtime PROPERTIES EXPORT_NAME segmenter_runtime)
install(TARGETS twin_io twin_geometry twin_sim twin_pipeline twin_bag twin_segmenter_runtime twin_validation
                mscs-twin EXPORT MscsTwinTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# The segmenter's libtorch module, which twin_pipeline loads at run time (torch_module.hpp).
install(TARGETS twin_segmenter_torch LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}/mscs_twin)
install(DIRECTORY pipeline sim validation DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/mscs_twin
        FILES_MATCHING PATTERN "*.hpp"
        PATTERN "ct_readers.hpp" EXCLUDE  # private, and includes VTK (a private dependency)
        PATTERN "gl_context.hpp" EXCLUDE)  # private, and includes GL (a private dependency)
install(EXPORT MscsTwinTargets NAMESPACE MscsTwin:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/MscsTwin)
configure_package_config_file(cmake/MscsTwinConfig.cmake.in
                              ${CMAKE_CURRENT_BINARY_DIR}/MscsTwinConfig.cmake
                              INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/MscsTwin)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/MscsTwinConfigVersion.cmake
                                 COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/MscsTwinConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/MscsTwinConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/MscsTwin)
