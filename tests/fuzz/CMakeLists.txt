# libFuzzer harnesses (SCENEKB_FUZZ=ON, with clang; in a build directory of
# their own, see README "Fuzzing"): the MQI frame decoder, the term -> JSON
# encoder, the facts-file reader and the PCD/PNG readers. Each harness is
# built from the sources it fuzzes (instrumented with
# -fsanitize=fuzzer,address,undefined), not from the project's libraries,
# so the fuzz build compiles a handful of files. ctest runs each for
# SCENEKB_FUZZ_SECONDS (label `fuzz`), from the seeds in seeds/<name>/ and
# a corpus kept in the build directory.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "SCENEKB_FUZZ needs clang (configure with -DCMAKE_CXX_COMPILER=clang++ "
                      "-DCMAKE_C_COMPILER=clang)")
endif()
set(SCENEKB_FUZZ_SECONDS 20 CACHE STRING "Seconds each fuzz test runs")
# With RUNS > 0 each harness runs that many inputs from seed 1 instead of for
# SCENEKB_FUZZ_SECONDS: the same inputs on every machine, so a CI run is
# reproducible (a time budget explores more but differs from run to run).
set(SCENEKB_FUZZ_RUNS 0 CACHE STRING "Inputs each fuzz test runs (0: run for SCENEKB_FUZZ_SECONDS)")
if(SCENEKB_FUZZ_RUNS GREATER 0)
  set(SCENEKB_FUZZ_BUDGET -runs=${SCENEKB_FUZZ_RUNS} -seed=1)
else()
  set(SCENEKB_FUZZ_BUDGET -max_total_time=${SCENEKB_FUZZ_SECONDS})
endif()
set(SCENEKB_FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined
    -fno-omit-frame-pointer -g -O1)
set(S ${CMAKE_SOURCE_DIR})

function(scenekb_fuzzer name)
  cmake_parse_arguments(F "" "MAX_LEN" "SOURCES;LIBS;INCLUDES" ${ARGN})
  add_executable(${name} ${name}.cpp ${F_SOURCES})
  target_compile_options(${name} PRIVATE ${SCENEKB_FUZZ_FLAGS})
  target_link_options(${name} PRIVATE ${SCENEKB_FUZZ_FLAGS})
  target_include_directories(${name} PRIVATE ${F_INCLUDES})
  target_link_libraries(${name} PRIVATE ${F_LIBS} scenekb_warnings)
  set(corpus ${CMAKE_CURRENT_BINARY_DIR}/corpus/${name})
  file(MAKE_DIRECTORY ${corpus})
  add_test(NAME fuzz_${name}
    COMMAND ${name} ${SCENEKB_FUZZ_BUDGET} -max_len=${F_MAX_LEN}
            -rss_limit_mb=4096 -malloc_limit_mb=512 -timeout=10 -print_final_stats=1
            ${corpus} ${CMAKE_CURRENT_SOURCE_DIR}/seeds/${name})
  set_tests_properties(fuzz_${name} PROPERTIES LABELS fuzz
    TIMEOUT 300 ENVIRONMENT "ASAN_OPTIONS=detect_leaks=0:allocator_may_return_null=1:quarantine_size_mb=64")
endfunction()

scenekb_fuzzer(fuzz_frame_codec MAX_LEN 4096
  SOURCES ${S}/server/src/frame_codec.cpp
  INCLUDES ${S}/server/include)
scenekb_fuzzer(fuzz_term_json MAX_LEN 4096
  SOURCES ${S}/server/src/term_json.cpp ${S}/server/src/frame_codec.cpp
  INCLUDES ${S}/server/include ${S}/server/src
  LIBS PkgConfig::SWIPL)
scenekb_fuzzer(fuzz_facts_reader MAX_LEN 8192
  SOURCES ${S}/server/daemon/facts_reader.cpp ${S}/server/src/prolog_text.cpp
          ${S}/server/src/frame_codec.cpp ${S}/perception/common/src/fact_set.cpp
  INCLUDES ${S}/server/include ${S}/server/daemon ${S}/perception/common/include
  LIBS PkgConfig::SWIPL ${OpenCV_LIBS} Eigen3::Eigen)
target_include_directories(fuzz_facts_reader SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
scenekb_fuzzer(fuzz_png MAX_LEN 65536
  SOURCES ${S}/perception/frames/src/png_decode.cpp
  INCLUDES ${S}/perception/frames/include ${S}/perception/common/include
  LIBS ${OpenCV_LIBS} PkgConfig::LIBDEFLATE fmt::fmt)
target_include_directories(fuzz_png SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
scenekb_fuzzer(fuzz_pcd MAX_LEN 65536
  SOURCES ${S}/perception/frames/src/pcd_io.cpp ${S}/perception/frames/src/pcd_lzf.cpp
  INCLUDES ${S}/perception/frames/include ${S}/perception/frames/src ${S}/perception/common/include
  LIBS ${OpenCV_LIBS} Eigen3::Eigen scenekb_pcl fmt::fmt)
target_include_directories(fuzz_pcd SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

add_custom_target(fuzz_targets DEPENDS
  fuzz_frame_codec fuzz_term_json fuzz_facts_reader fuzz_png fuzz_pcd)
