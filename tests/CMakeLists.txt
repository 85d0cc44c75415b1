include(GoogleTest)
add_executable(twin_unit_tests
  test_camera.cpp
  test_scene.cpp
  test_skull.cpp
  test_ct.cpp
  test_specimen.cpp
  test_gl_render.cpp
  test_shading.cpp
)
target_link_libraries(twin_unit_tests PRIVATE twin::sim GTest::gtest_main GTest::gmock opencv_calib3d opencv_imgproc)
target_compile_definitions(twin_unit_tests PRIVATE TWIN_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(twin_unit_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)

# The pipeline's tests link the pipeline alone: they cannot see the twin (DESIGN.md rule 1).
add_executable(twin_pipeline_tests test_pipeline.cpp test_stage_distance.cpp test_locate.cpp test_bag.cpp)
target_link_libraries(twin_pipeline_tests PRIVATE twin::pipeline twin::bag GTest::gtest_main GTest::gmock)
gtest_discover_tests(twin_pipeline_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)

# The segmenter, pipeline only as well (libtorch stays inside the segmenter's module).
add_executable(twin_segmenter_tests test_segmenter.cpp)
target_link_libraries(twin_segmenter_tests PRIVATE twin::pipeline GTest::gtest_main GTest::gmock opencv_imgcodecs opencv_imgproc)
# The sanitizer build's processes that segment get libtorch at start (pipeline/CMakeLists.txt).
set(TWIN_TORCH_TEST_ENV "")
if(TWIN_SANITIZE)
  set(TWIN_TORCH_TEST_ENV ENVIRONMENT "LD_PRELOAD=${TWIN_TORCH_PRELOAD}")
endif()
gtest_discover_tests(twin_segmenter_tests PROPERTIES LABELS unit ${TWIN_TORCH_TEST_ENV}
                     DISCOVERY_TIMEOUT 60)

# Registration, pipeline only as well.
add_executable(twin_registration_tests test_registration.cpp test_icp.cpp test_register_generality.cpp)
target_link_libraries(twin_registration_tests PRIVATE twin::pipeline GTest::gtest_main GTest::gmock TBB::tbb)
# One light PCL header (console verbosity), to check that the pipeline leaves it alone.
target_include_directories(twin_registration_tests SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_link_libraries(twin_registration_tests PRIVATE pcl_common)
gtest_discover_tests(twin_registration_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)

# The report layer's figures (gnuplot).
add_executable(twin_report_tests test_plot.cpp)
target_link_libraries(twin_report_tests PRIVATE twin::validation GTest::gtest_main)
gtest_discover_tests(twin_report_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)

add_executable(twin_e2e_tests
  test_render.cpp
  test_hostile.cpp
  test_interrupted.cpp
  test_determinism.cpp
  test_stereo.cpp
  test_external_mesh.cpp
  test_sequence.cpp
  test_registration_e2e.cpp
  test_real_skull.cpp
  test_dataset.cpp
  test_segmentation_e2e.cpp
  test_field.cpp
  test_score_ci.cpp
  test_sweep.cpp
  test_view.cpp
  test_register_table.cpp
)
# A stand-in for a lab's programs with known bugs, for the CI runner's tests.
add_executable(twin_fake_lab fake_lab.cpp)
target_link_libraries(twin_fake_lab PRIVATE opencv_core opencv_imgcodecs)
find_package(EXPAT REQUIRED)
target_link_libraries(twin_e2e_tests PRIVATE twin::validation GTest::gtest_main GTest::gmock opencv_calib3d opencv_imgproc opencv_imgcodecs fmt::fmt EXPAT::EXPAT)
target_compile_definitions(twin_e2e_tests PRIVATE TWIN_CLI_PATH="$<TARGET_FILE:mscs-twin>"
                                                  TWIN_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                  TWIN_FAKE_LAB_PATH="$<TARGET_FILE:twin_fake_lab>"
                                                  TWIN_TEST_CACHE_DIR="${CMAKE_CURRENT_BINARY_DIR}/cache"
                                                  TWIN_LIBTORCH_AT_START=$<BOOL:${TWIN_SANITIZE}>)
add_dependencies(twin_e2e_tests mscs-twin twin_fake_lab)
gtest_discover_tests(twin_e2e_tests PROPERTIES LABELS e2e DISCOVERY_TIMEOUT 60)
if(TWIN_SANITIZE)
  # The sanitizer build runs none of these (ci/sanitize says why): not built by default there,
  # a fifth of its compile time.
  set_target_properties(twin_e2e_tests twin_fake_lab PROPERTIES EXCLUDE_FROM_ALL ON)
endif()

# The command line's own tests (Cli.*), apart: the sanitizer build runs them without building
# the rest of the end-to-end suite (ci/sanitize).
add_executable(twin_cli_tests test_cli.cpp)
target_link_libraries(twin_cli_tests PRIVATE twin::validation GTest::gtest_main GTest::gmock
                                             opencv_imgcodecs fmt::fmt)
target_compile_definitions(twin_cli_tests PRIVATE TWIN_CLI_PATH="$<TARGET_FILE:mscs-twin>"
                                                  TWIN_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                  TWIN_LIBTORCH_AT_START=$<BOOL:${TWIN_SANITIZE}>)
add_dependencies(twin_cli_tests mscs-twin)
gtest_discover_tests(twin_cli_tests PROPERTIES LABELS e2e ${TWIN_TORCH_TEST_ENV}
                     DISCOVERY_TIMEOUT 60)

# The layering (docs/design.md): the pipeline never includes or links the twin, no include loops
# between folders. The link lines are the ones CMake resolved, written at generate time.
file(GENERATE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/layering_links.txt CONTENT
"twin_io: $<TARGET_PROPERTY:twin_io,LINK_LIBRARIES>
twin_geometry: $<TARGET_PROPERTY:twin_geometry,INTERFACE_LINK_LIBRARIES>
twin_pipeline: $<TARGET_PROPERTY:twin_pipeline,LINK_LIBRARIES>
twin_bag: $<TARGET_PROPERTY:twin_bag,LINK_LIBRARIES>
twin_sim: $<TARGET_PROPERTY:twin_sim,LINK_LIBRARIES>
")
find_package(Python3 REQUIRED COMPONENTS Interpreter)  # Debian's python3 (ci/install-deps)
add_test(NAME layering
         COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/check_layering.py ${PROJECT_SOURCE_DIR}
                 ${CMAKE_CURRENT_BINARY_DIR}/layering_links.txt)
set_tests_properties(layering PROPERTIES LABELS unit)
# The size rules (docs/design.md, "Sizes"): functions, files and the CLI's ceiling.
add_test(NAME size_rules COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/check_sizes.py
                                 ${PROJECT_SOURCE_DIR})
set_tests_properties(size_rules PROPERTIES LABELS unit)
# docs/scenes.md lists exactly the keys the scene reader (sim/scene.cpp) accepts.
add_test(NAME scene_keys
         COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/check_scene_keys.py
                 ${PROJECT_SOURCE_DIR})
set_tests_properties(scene_keys PROPERTIES LABELS unit)
# The documentation's links, the README's size and no words about the software's making.
add_test(NAME docs_rules
         COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/check_docs.py ${PROJECT_SOURCE_DIR})
set_tests_properties(docs_rules PROPERTIES LABELS unit)

# Every option of every command at its extremes (docs/robustness.md), on small valid inputs made
# first; about 10 minutes on 2 cores.
add_test(NAME cli_enumeration
         COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/enumerate_cli.py
                 $<TARGET_FILE:mscs-twin> ${PROJECT_SOURCE_DIR}
                 ${CMAKE_CURRENT_BINARY_DIR}/cli_enumeration --jobs 2)
set_tests_properties(cli_enumeration PROPERTIES LABELS e2e TIMEOUT 3600 PROCESSORS 2)

# A real single-node Slurm cluster (tests/slurm/cluster.sh) runs a 4-task sweep; skipped (77)
# without Slurm unless TWIN_REQUIRE_SLURM=1, as ci/test sets.
add_test(NAME slurm_sweep
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/slurm/test_slurm_sweep.sh $<TARGET_FILE:mscs-twin>
                 ${CMAKE_CURRENT_SOURCE_DIR}/data/sweep_small.yaml)
set_tests_properties(slurm_sweep PROPERTIES LABELS slurm SKIP_RETURN_CODE 77 TIMEOUT 1200
                                            RUN_SERIAL TRUE)
add_subdirectory(fuzz)

# Bags (docs/ros.md): the MCAP read back by Foxglove's reference reader and ROS 2 deserialiser
# (Node, tests/bag/node_modules from ci/install-deps), both formats replayed through
# `reconstruct --bag` against the folder. Debian's python3 (NumPy, OpenCV).
if(NOT TWIN_SANITIZE)
  add_test(NAME bag_readers
           COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/bag/check_bag.py
                   $<TARGET_FILE:mscs-twin> ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/bag_readers)
  set_tests_properties(bag_readers PROPERTIES LABELS e2e TIMEOUT 600)
  add_test(NAME bag_experiment
           COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/bag/check_bag_experiment.py
                   $<TARGET_FILE:mscs-twin> ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/bag_experiment)
  set_tests_properties(bag_experiment PROPERTIES LABELS e2e TIMEOUT 900)
endif()

# The Python package (validation/python) against the CLI's files, with Debian's python3.
if(TARGET mscs_twin_core)
  add_test(NAME python_package
           COMMAND ${TWIN_PYTHON} -m pytest -q -p no:cacheprovider
                   ${PROJECT_SOURCE_DIR}/validation/python/tests)
  set_tests_properties(python_package PROPERTIES LABELS e2e TIMEOUT 600 ENVIRONMENT
      "PYTHONPATH=${CMAKE_BINARY_DIR}/python;MSCS_TWIN_CLI=$<TARGET_FILE:mscs-twin>")
endif()
