# Validation: where the twin and the pipeline meet (DESIGN.md rule 2), split by concern.
add_library(twin_validation
  scene_args.cpp
  assets.cpp
  threads.cpp
  program/program.cpp
  cli/options.cpp
  cli/render_command.cpp
  render/render_files.cpp
  cli/pipeline_commands.cpp
  cli/register_command.cpp
  stereo/stereo_files.cpp
  registration/register_files.cpp
  cli/skull_command.cpp
  cli/experiment_commands.cpp
  cli/bench_commands.cpp
  cli/dataset_command.cpp
  dataset/dataset_files.cpp
  cli/segment_commands.cpp
  segmentation/segment_files.cpp
  ground_truth/ground_truth.cpp
  experiments/experiment_options.cpp
  experiments/twin_calibration.cpp
  experiments/stepped_plate.cpp
  experiments/step_height.cpp
  experiments/resolution.cpp
  experiments/depth_map.cpp
  experiments/specular.cpp
  experiments/registration.cpp
  experiments/fidelity.cpp
  experiments/segmentation.cpp
  experiments/field_colour.cpp
  experiments/landmarks.cpp
  score/score.cpp
  score/score_files.cpp
  specimens/skull_files.cpp
  api/bench.cpp
  cli/score_commands.cpp
  cli/ci_command.cpp
  cli/bag_command.cpp
  bag/frame_bag.cpp
  ci/ci_runner.cpp
  bench/bench_render.cpp
  bench/bench_reconstruct.cpp
  bench/bench_register.cpp
  bench/bench_segment.cpp
  bench/bench_locate.cpp
  bench/bench_startup.cpp
  bench/bench_bag.cpp
  bench/register_table.cpp
  bench/bench_stereo_pair.cpp
  bench/open3d_reference.cpp
  report/csv.cpp
  report/plot.cpp
  report/report.cpp
  sweep/figures.cpp
  sweep/sweep.cpp
  sweep/sweep_config.cpp
  sweep/sweep_report.cpp
  sweep/slurm.cpp
  sweep/sweep_files.cpp
  cli/sweep_commands.cpp
)
add_library(twin::validation ALIAS twin_validation)
# DefaultAsset: the source tree's assets/ when the working folder has none.
set_source_files_properties(assets.cpp PROPERTIES COMPILE_DEFINITIONS TWIN_SOURCE_ROOT="${PROJECT_SOURCE_DIR}")
target_include_directories(twin_validation PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/mscs_twin>)
target_link_libraries(twin_validation PUBLIC twin::sim twin::pipeline twin::bag twin::io CLI11::CLI11
                                      PRIVATE fmt::fmt opencv_imgcodecs TBB::tbb)
# Optional reference for `bench register`: Open3D's colored ICP (Debian's libopen3d-dev).
if(Open3D_FOUND)
  message(STATUS "Open3D ${Open3D_VERSION}: bench register compares with its colored ICP")
  set_source_files_properties(bench/open3d_reference.cpp PROPERTIES COMPILE_DEFINITIONS TWIN_HAVE_OPEN3D)
  target_link_libraries(twin_validation PRIVATE Open3D::Open3D)
else()
  message(STATUS "Open3D not found: bench register runs without its reference")
endif()

# `mscs-twin view`: VTK's rendering modules stay in this library, which only the program links,
# so the installed twin_validation package needs none of them. Debian's VTK 9.1 renders through
# GLX only: Xlib opens the display, or an Xvfb the command starts.
find_package(VTK 9.1 REQUIRED COMPONENTS RenderingCore RenderingOpenGL2 InteractionStyle
             RenderingFreeType FiltersPoints)
find_package(X11 REQUIRED)
add_library(twin_view STATIC
  view/view_scene.cpp
  view/x_server.cpp
  view/viewer.cpp
  view/view_files.cpp
  cli/view_command.cpp
)
target_link_libraries(twin_view PUBLIC twin::validation CLI11::CLI11
                                PRIVATE fmt::fmt opencv_imgproc X11::X11 VTK::CommonCore
                                        VTK::CommonDataModel VTK::RenderingCore
                                        VTK::RenderingOpenGL2 VTK::InteractionStyle
                                        VTK::RenderingFreeType VTK::FiltersPoints)
# One light PCL header: the command quiets PCL's own messages about a broken PLY.
target_include_directories(twin_view SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_link_libraries(twin_view PRIVATE pcl_common)
vtk_module_autoinit(TARGETS twin_view
                    MODULES VTK::RenderingOpenGL2 VTK::InteractionStyle VTK::RenderingFreeType)

add_executable(mscs-twin cli/main.cpp)
target_link_libraries(mscs-twin PRIVATE twin::validation twin_view CLI11::CLI11 fmt::fmt)

# The Python package mscs_twin.
add_subdirectory(python)
