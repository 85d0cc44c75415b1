# The twin: rig and camera models, scenes, procedural objects, the Embree and OpenGL renderers.
file(READ ${PROJECT_SOURCE_DIR}/scenes/default.yaml TWIN_DEFAULT_SCENE_TEXT)
file(READ ${PROJECT_SOURCE_DIR}/scenes/skull_sequence.yaml TWIN_SEQUENCE_SCENE_TEXT)
configure_file(default_scene.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/default_scene.cpp @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/scenes/default.yaml
                                                                ${PROJECT_SOURCE_DIR}/scenes/skull_sequence.yaml)

add_library(twin_sim
  camera.cpp
  rig.cpp
  params.cpp
  scene.cpp
  mesh.cpp
  objects.cpp
  head.cpp
  random.cpp
  skull.cpp
  ray_caster.cpp
  dorsal_map.cpp
  specimen.cpp
  dataset.cpp
  embree_renderer.cpp
  shading.cpp
  gl_renderer.cpp
  gl_context.cpp
  renderer.cpp
  frame_io.cpp
  ct_volume.cpp
  ct_readers.cpp
  landmarks.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/default_scene.cpp
)
add_library(twin::sim ALIAS twin_sim)
target_include_directories(twin_sim PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/mscs_twin>)
target_link_libraries(twin_sim
  PUBLIC twin::io twin::geometry Eigen3::Eigen opencv_core yaml-cpp
  PRIVATE embree assimp::assimp TBB::tbb fmt::fmt opencv_imgcodecs opencv_imgproc nanoflann::nanoflann)
# EGL/OSMesa stay private: only gl_context.cpp includes them (gl_renderer.cpp and the private
# gl_context.hpp see only GL's headers). GL is called only through pointers from the current
# context's GetProcAddress (OpenGL::EGL brings libOpenGL along, unused). libOSMesa is loaded by
# gl_context.cpp when an OSMesa context is first made (its headers only here), except in the
# sanitizer build, which links it: LeakSanitizer (clang 14) can crash at exit on the dynamic TLS
# of a library dlopen loaded while its threads live (llvmpipe's), as with libtorch.
target_link_libraries(twin_sim PRIVATE OpenGL::EGL ${CMAKE_DL_LIBS})
target_include_directories(twin_sim SYSTEM PRIVATE ${OSMESA_INCLUDE_DIRS})
if(TWIN_SANITIZE)
  target_link_libraries(twin_sim PRIVATE PkgConfig::OSMESA)
endif()
# VTK stays private: only ct_volume.cpp and ct_readers.cpp (and its private header) include it, and
# zlib, for NIfTI headers before VTK (ct_readers.cpp).
target_link_libraries(twin_sim PRIVATE ZLIB::ZLIB)
target_link_libraries(twin_sim PRIVATE VTK::CommonCore VTK::CommonDataModel VTK::CommonExecutionModel
                                       VTK::IOImage VTK::FiltersCore)
# The render's kernels are cloned for AVX2 and AVX-512 (sim/simd.hpp): no fused multiply-adds, so
# that every clone, and every machine, gives the baseline's bits; no trapping math, so that the
# vectoriser may turn branches into selects.
set_source_files_properties(shading.cpp objects.cpp PROPERTIES COMPILE_OPTIONS
                            "-ffp-contract=off;-fno-trapping-math")
# GCC's code sinking moves loads that only one arm of a select needs into a branch, which it then
# cannot turn back into a select (the load might trap): the resolve loop stayed scalar.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  set_property(SOURCE shading.cpp APPEND PROPERTY COMPILE_OPTIONS "-fno-tree-sink")
endif()
