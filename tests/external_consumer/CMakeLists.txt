# A lab's own test, outside the project: it finds the installed bench, renders a frame in memory,
# runs its own disparity (OpenCV's block matcher) and fails above a threshold.
# cmake -S tests/external_consumer -B /tmp/consumer -DCMAKE_PREFIX_PATH=<install prefix>
cmake_minimum_required(VERSION 3.22)
project(mscs_twin_consumer LANGUAGES C CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(MscsTwin CONFIG REQUIRED)
add_executable(consumer_test consumer_test.cpp)
target_link_libraries(consumer_test PRIVATE MscsTwin::validation opencv_calib3d)
enable_testing()
add_test(NAME block_matcher_disparity COMMAND consumer_test)
