# Validation: commands that join the twin and the pipeline, benchmarks, and the CLI.
add_library(twin_validation
  render_command.cpp
  bench_render.cpp
  pipeline_commands.cpp
  experiments.cpp
  report.cpp
  skull_command.cpp
  registration.cpp
)
add_library(twin::validation ALIAS twin_validation)
target_include_directories(twin_validation PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(twin_validation PUBLIC twin::sim twin::pipeline twin::io PRIVATE fmt::fmt opencv_imgcodecs)

add_executable(mscs-twin main.cpp)
target_link_libraries(mscs-twin PRIVATE twin::validation CLI11::CLI11 fmt::fmt)
