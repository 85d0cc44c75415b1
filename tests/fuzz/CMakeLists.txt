# Fuzz targets (issue 15). Each target's LLVMFuzzerTestOneInput is built twice: replay_<t>, with
# replay_main.cpp, runs the corpus under tests/fuzz/corpus/<t> (the seeds and every crash input
# kept) as a test in every build; with TWIN_FUZZ (clang), fuzz_<t> is the libFuzzer program.
set(TWIN_FUZZ_TARGETS scene calibration mesh volume landmarks image_pair cloud sweep_config
                      dataset_config bag_mcap bag_ros1)

add_library(twin_fuzz_support STATIC fuzz_support.cpp)
target_include_directories(twin_fuzz_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(twin_fuzz_support PUBLIC twin::validation PRIVATE fmt::fmt)
add_library(twin_fuzz_replay STATIC replay_main.cpp)

foreach(t IN LISTS TWIN_FUZZ_TARGETS)
  add_executable(replay_${t} fuzz_${t}.cpp)
  target_link_libraries(replay_${t} PRIVATE twin_fuzz_support twin_fuzz_replay)
  add_test(NAME fuzz_corpus_${t}
           COMMAND replay_${t} ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${t})
  set_tests_properties(fuzz_corpus_${t} PROPERTIES LABELS "unit;fuzz" TIMEOUT 600)
  if(TWIN_FUZZ)
    add_executable(fuzz_${t} fuzz_${t}.cpp)
    target_link_libraries(fuzz_${t} PRIVATE twin_fuzz_support)
    target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer)
  endif()
endforeach()
