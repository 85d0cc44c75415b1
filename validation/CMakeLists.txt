# Validation: commands that join the twin and the pipeline, benchmarks, and the CLI.
add_library(twin_validation
  render_command.cpp
  bench_render.cpp
  pipeline_commands.cpp
  experiments.cpp
  report.cpp
  skull_command.cpp
  registration.cpp
  open3d_reference.cpp
)
add_library(twin::validation ALIAS twin_validation)
target_include_directories(twin_validation PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(twin_validation PUBLIC twin::sim twin::pipeline twin::io PRIVATE fmt::fmt opencv_imgcodecs)
# Optional reference for `bench register`: Open3D's colored ICP (Debian's libopen3d-dev).
if(Open3D_FOUND)
  message(STATUS "Open3D ${Open3D_VERSION}: bench register compares with its colored ICP")
  set_source_files_properties(open3d_reference.cpp PROPERTIES COMPILE_DEFINITIONS TWIN_HAVE_OPEN3D)
  target_link_libraries(twin_validation PRIVATE Open3D::Open3D)
else()
  message(STATUS "Open3D not found: bench register runs without its reference")
endif()

add_executable(mscs-twin main.cpp)
target_link_libraries(mscs-twin PRIVATE twin::validation CLI11::CLI11 fmt::fmt)
