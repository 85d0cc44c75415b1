# The file-format layer: what a real microscope rig reads and writes (images, clouds, JSON).
# Every layer uses it; it depends on nothing of the project. Rule 1: nothing here uses sim.
file(READ ${PROJECT_SOURCE_DIR}/assets/labels.json TWIN_LABELS_JSON)
configure_file(io/labels.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/labels.cpp @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/assets/labels.json)
add_library(twin_io
  io/files.cpp
  io/images.cpp
  io/ply.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/labels.cpp
)
add_library(twin::io ALIAS twin_io)
target_include_directories(twin_io PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/mscs_twin>)
target_link_libraries(twin_io PUBLIC opencv_core opencv_imgcodecs Eigen3::Eigen nlohmann_json::nlohmann_json
                              PRIVATE fmt::fmt)

# The geometry layer: rotations, pose errors, the JSON form of transforms (header only). With
# twin_io it is the foundation that every layer, the twin included, builds on.
add_library(twin_geometry INTERFACE)
add_library(twin::geometry ALIAS twin_geometry)
target_include_directories(twin_geometry INTERFACE $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/mscs_twin>)
target_link_libraries(twin_geometry INTERFACE Eigen3::Eigen nlohmann_json::nlohmann_json)

# The pipeline: calibration (linear and pinhole models, files, lm to camera), stereo (SGBM,
# sub-pixel refinement, the linear model) and registration.
add_library(twin_pipeline
  stereo/disparity.cpp
  stereo/linear_model.cpp
  calibration/board.cpp
  calibration/linear_calibration.cpp
  calibration/pinhole_calibration.cpp
  calibration/stage_distance.cpp
  calibration/calibration_io.cpp
  calibration/lm_to_camera.cpp
  registration/icp.cpp
  registration/masked_cloud.cpp
  registration/register.cpp
  registration/prepared_model.cpp
  registration/second_opinion.cpp
  registration/ply_reader.cpp
  registration/descriptors.cpp
  registration/presets.cpp
  segmentation/segmenter.cpp
  landmarks/locate.cpp
)
add_library(twin::pipeline ALIAS twin_pipeline)
target_include_directories(twin_pipeline PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/mscs_twin>)
target_link_libraries(twin_pipeline PUBLIC twin::io twin::geometry opencv_core opencv_imgproc opencv_calib3d opencv_video Eigen3::Eigen
                                    PRIVATE fmt::fmt)
# PCL only inside registration/descriptors.cpp (normals, FPFH) and ply_reader.cpp (PLY reading).
target_include_directories(twin_pipeline SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_link_libraries(twin_pipeline PRIVATE ${PCL_LIBRARIES} nanoflann::nanoflann TBB::tbb)
# libtorch only inside segmentation/torch_module.cpp, a shared module of its own that
# segmenter.cpp loads at the first use (torch_module.hpp): libtorch's start-up would otherwise
# cost every command about 0.6 s. The build tree keeps it in lib/mscs_twin/, one folder above the
# programs' folders (validation/, tests/), as an install keeps it beside bin/.
set(TWIN_TORCH_MODULE_NAME libtwin_segmenter_torch.so)
math(EXPR TWIN_VERSION_NUMBER
     "${PROJECT_VERSION_MAJOR} * 1000000 + ${PROJECT_VERSION_MINOR} * 1000 + ${PROJECT_VERSION_PATCH}")
set(TWIN_TORCH_MODULE_DEFINITIONS
  TWIN_TORCH_MODULE_NAME="${TWIN_TORCH_MODULE_NAME}"
  TWIN_VERSION_NUMBER=${TWIN_VERSION_NUMBER}
  TWIN_TORCH_MODULE_BUILD_PATH="${PROJECT_BINARY_DIR}/lib/mscs_twin/${TWIN_TORCH_MODULE_NAME}"
  TWIN_INSTALL_LIBDIR="${CMAKE_INSTALL_LIBDIR}"
  TWIN_INSTALL_FULL_LIBDIR="${CMAKE_INSTALL_FULL_LIBDIR}")
target_compile_definitions(twin_pipeline PRIVATE ${TWIN_TORCH_MODULE_DEFINITIONS})
# The module has its own copy of segmenter.cpp (the checks and the sidecar) and links twin_io;
# not twin_pipeline, which depends on it being built.
set_target_properties(twin_io PROPERTIES POSITION_INDEPENDENT_CODE ON)
add_library(twin_segmenter_torch MODULE segmentation/torch_module.cpp segmentation/segmenter.cpp)
target_compile_definitions(twin_segmenter_torch PRIVATE ${TWIN_TORCH_MODULE_DEFINITIONS})
set_target_properties(twin_segmenter_torch PROPERTIES
  PREFIX "" OUTPUT_NAME libtwin_segmenter_torch SUFFIX ".so"
  LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/lib/mscs_twin
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_link_libraries(twin_segmenter_torch PRIVATE twin_io torch fmt::fmt)
# Only the libraries it calls as its dependencies; the static libraries' symbols kept inside.
target_link_options(twin_segmenter_torch PRIVATE -Wl,--as-needed -Wl,--exclude-libs,ALL)
# Whatever links twin_pipeline gets the module built: an interface library's dependencies are
# followed by its consumers.
add_library(twin_segmenter_runtime INTERFACE)
add_dependencies(twin_segmenter_runtime twin_segmenter_torch)
target_link_libraries(twin_pipeline PUBLIC twin_segmenter_runtime)
if(TWIN_SANITIZE)
  # LeakSanitizer (clang 14) crashes at exit ("Tracer caught signal 11") reading the dynamic TLS
  # of a library that dlopen loaded while that library's threads live (libtorch's worker pool).
  # The sanitizer build's processes that may segment therefore get libtorch at start through
  # LD_PRELOAD (its TLS static; the module finds it loaded): the segmenter's and the CLI's tests
  # (tests/CMakeLists.txt) and the enumeration's segmenting commands (ci/sanitize). Linking it
  # into every program instead cost each sanitized process about 3 s of libtorch's start.
  set(TWIN_TORCH_PRELOAD ${TORCH_LIBRARY} CACHE INTERNAL "libtorch, for LD_PRELOAD (sanitizer build)")
  file(WRITE ${PROJECT_BINARY_DIR}/torch_preload.txt "${TORCH_LIBRARY}")
endif()
# libtorch 1.13's headers do not compile as C++20 with clang 14 (std::vector of the incomplete
# c10::IValue in a constexpr destructor); that one file is C++17 under clang (the sanitizer build).
if(CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  set_source_files_properties(segmentation/torch_module.cpp TARGET_DIRECTORY twin_segmenter_torch
                              PROPERTIES COMPILE_OPTIONS -std=c++17)
endif()

# Bags: MCAP (ROS 2; zstd and lz4 from Debian) and ROS 1 (Debian's librosbag_storage, whose
# CMake package pulls in ROS 2's ament through pluginlib: the libraries are found directly).
# librosbag's headers (and boost's) only inside bag/ros1_bag.cpp.
find_library(TWIN_ROSBAG_STORAGE rosbag_storage REQUIRED)
find_library(TWIN_ROSCPP_SERIALIZATION roscpp_serialization REQUIRED)
find_library(TWIN_ROSTIME rostime REQUIRED)
find_library(TWIN_CPP_COMMON cpp_common REQUIRED)
find_library(TWIN_CONSOLE_BRIDGE console_bridge REQUIRED)
find_library(TWIN_ZSTD zstd REQUIRED)
find_library(TWIN_LZ4 lz4 REQUIRED)
add_library(twin_bag bag/bag.cpp bag/cdr.cpp bag/mcap.cpp bag/ros1_bag.cpp bag/stereo_bag.cpp)
add_library(twin::bag ALIAS twin_bag)
target_include_directories(twin_bag PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/mscs_twin>)
# ROS 1's generated message headers use std::allocator<void>::rebind, gone in C++20: that file
# is C++17 (messages.hpp, which it shares, is kept C++17).
set_source_files_properties(bag/ros1_bag.cpp PROPERTIES COMPILE_OPTIONS
  "-std=c++17;-isystem;/usr/include/pluginlib;-isystem;/usr/include/class_loader;-isystem;/usr/include/rcpputils;-isystem;/usr/include/rcutils;-isystem;/usr/include/ament_index_cpp")
target_link_libraries(twin_bag PUBLIC twin::io twin::pipeline opencv_core opencv_imgproc
                               PRIVATE fmt::fmt ZLIB::ZLIB ${TWIN_ZSTD} ${TWIN_LZ4}
                                       ${TWIN_ROSBAG_STORAGE} ${TWIN_ROSCPP_SERIALIZATION}
                                       ${TWIN_ROSTIME} ${TWIN_CPP_COMMON} ${TWIN_CONSOLE_BRIDGE})
