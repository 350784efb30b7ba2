# Tests mirror the tree: tests/<folder>/<name>_test.cpp is one GoogleTest
# binary linked against that folder's library; tests/<folder>/*.plt are plunit
# files; tests/integration/test_*.py start real daemons and clients.
# Tests that need the real captures look for ../shared/data (or
# $SCENEKB_DATA) and skip with a message when it is absent.
include(GoogleTest)

get_filename_component(SCENEKB_DEFAULT_DATA ${CMAKE_SOURCE_DIR}/../shared/data ABSOLUTE)
set(SCENEKB_TEST_ENV
  "SCENEKB_SOURCE_DIR=${CMAKE_SOURCE_DIR}"
  "SCENEKB_BINARY_DIR=${CMAKE_BINARY_DIR}"
  "SCENEKB_DEFAULT_DATA=${SCENEKB_DEFAULT_DATA}"
  "SWIPL=${SWIPL_EXECUTABLE}"
  "SWIPL_HOME=${SWIPL_HOME}"
  "PYTHONPATH=${SWIPL_HOME}/lib:${CMAKE_SOURCE_DIR}/client/python:${CMAKE_SOURCE_DIR}/tests")

# folder may be nested (perception/frames): the target is then
# perception_frames_<name>, labelled with the top folder (perception).
function(scenekb_add_gtests folder libs)
  file(GLOB test_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${folder}/*_test.cpp)
  string(REPLACE "/" "_" prefix ${folder})
  string(REGEX REPLACE "/.*" "" label ${folder})
  foreach(src ${test_sources})
    get_filename_component(name ${src} NAME_WE)
    set(target ${prefix}_${name})
    add_executable(${target} ${src})
    target_include_directories(${target} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
    target_link_libraries(${target} PRIVATE ${libs} GTest::gtest GTest::gtest_main GTest::gmock
      nlohmann_json::nlohmann_json fmt::fmt scenekb_warnings)
    target_compile_definitions(${target} PRIVATE
      SCENEKB_SOURCE_DIR="${CMAKE_SOURCE_DIR}" SCENEKB_BINARY_DIR="${CMAKE_BINARY_DIR}"
      SCENEKB_DEFAULT_DATA="${SCENEKB_DEFAULT_DATA}")
    add_test(NAME ${target} COMMAND ${target})
    set_tests_properties(${target} PROPERTIES LABELS ${label} TIMEOUT 600
      ENVIRONMENT "${SCENEKB_TEST_ENV}")
  endforeach()
endfunction()

# Perception's tests mirror its stages (tests/perception/<stage>/); the
# pipeline's are at the top. They link every stage: the fixtures render scenes.
set(SCENEKB_PERCEPTION_ALL scenekb::perception_eval scenekb::perception_sim scenekb::perception)
foreach(stage frames segmentation recognition world sim eval)
  scenekb_add_gtests(perception/${stage} "${SCENEKB_PERCEPTION_ALL}")
endforeach()
scenekb_add_gtests(perception "${SCENEKB_PERCEPTION_ALL}")
# The segmenter's private grid helpers (perception/segmentation/src/seg_grid.h).
target_include_directories(perception_segmentation_seg_grid_test PRIVATE ${CMAKE_SOURCE_DIR}/perception/segmentation/src)
scenekb_add_gtests(prolog "scenekb::prolog")
# Writes old journals (prolog/src/journal.h) and foreign SQLite files.
target_include_directories(prolog_history_store_test PRIVATE ${CMAKE_SOURCE_DIR}/prolog/src)
target_link_libraries(prolog_history_store_test PRIVATE SQLite::SQLite3)
scenekb_add_gtests(server "scenekb::server")
# The daemon's commit-error log is a header of server/daemon (not a library).
target_include_directories(server_commit_log_test PRIVATE ${CMAKE_SOURCE_DIR}/server/daemon)
target_link_libraries(server_commit_log_test PRIVATE spdlog::spdlog)
scenekb_add_gtests(client "scenekb::client")
scenekb_add_gtests(integration "scenekb::server;scenekb::client;${SCENEKB_PERCEPTION_ALL}")

# plunit files: tests/<folder>/<name>.plt, run with swipl.
file(GLOB plunit_files CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*/*.plt)
foreach(plt ${plunit_files})
  get_filename_component(name ${plt} NAME_WE)
  get_filename_component(dir ${plt} DIRECTORY)
  get_filename_component(folder ${dir} NAME)
  add_test(NAME ${folder}_plunit_${name}
    COMMAND ${SWIPL_EXECUTABLE} -q -g "load_test_files([]),(run_tests->halt(0);halt(1))" -t "halt(1)" ${plt})
  set_tests_properties(${folder}_plunit_${name} PROPERTIES LABELS ${folder} TIMEOUT 300
    ENVIRONMENT "${SCENEKB_TEST_ENV}")
endforeach()

# Python tests (integration with the reference swiplserver client, and
# others): tests/<folder>/test_*.py, each run as a script that exits non-zero
# on failure. They find binaries through SCENEKB_BINARY_DIR.
file(GLOB py_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*/test_*.py)
foreach(py ${py_tests})
  get_filename_component(name ${py} NAME_WE)
  get_filename_component(dir ${py} DIRECTORY)
  get_filename_component(folder ${dir} NAME)
  add_test(NAME ${folder}_py_${name} COMMAND ${Python3_EXECUTABLE} -u ${py})
  # Exit code 77: skipped (e.g. the real data is absent), shown as such by ctest.
  set_tests_properties(${folder}_py_${name} PROPERTIES LABELS ${folder} TIMEOUT 600 SKIP_RETURN_CODE 77
    ENVIRONMENT "${SCENEKB_TEST_ENV}")
endforeach()
# The stock MQI suite counts the machine's swipl processes before and after
# each test (its tearDown fails when the count changed): no other test, some
# of which start swipl, may run beside it.
set_tests_properties(integration_py_test_conformance_mqi PROPERTIES RUN_SERIAL TRUE)
# The hostile-client suite (issue 21) is the slow part of the hardening
# tests: label `hostile` (ctest -L hostile to run it alone, -LE hostile to
# skip it; CI runs every label).
set_tests_properties(integration_py_test_hostile_clients PROPERTIES LABELS "integration;hostile")
# ROS 1 (issue 16): integration/test_ros_*.py are labelled `ros` too and skip
# (exit 77) when SCENEKB_ROS is off; ros/raw_frames.cpp gives their Python
# publisher the rendered frames as raw pixels.
if(SCENEKB_ROS)
  add_executable(scenekb_test_raw_frames ${CMAKE_CURRENT_SOURCE_DIR}/ros/raw_frames.cpp)
  target_link_libraries(scenekb_test_raw_frames PRIVATE scenekb::perception fmt::fmt
                        nlohmann_json::nlohmann_json scenekb_warnings)
endif()
file(GLOB ros_py_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/integration/test_ros_*.py)
foreach(py ${ros_py_tests})
  get_filename_component(name ${py} NAME_WE)
  set_tests_properties(integration_py_${name} PROPERTIES LABELS "integration;ros" TIMEOUT 300
    ENVIRONMENT "${SCENEKB_TEST_ENV};SCENEKB_ROS=${SCENEKB_ROS}")
endforeach()
if(SCENEKB_ROS)  # tests/ros/*_test.cpp: the ROS edge without a master (frame_assembler_test
                #  includes ROS 1 headers: C++17)
  scenekb_add_gtests(ros "scenekb::ros;scenekb_ros_deps")
  target_include_directories(ros_frame_assembler_test PRIVATE ${CMAKE_SOURCE_DIR}/ros/src)
  set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/ros/frame_assembler_test.cpp
                              PROPERTIES COMPILE_OPTIONS "-std=c++17")
endif()
# The PostgreSQL history store (issue 17) starts its own server: label
# `postgres` (ctest -L postgres); it skips itself without SCENEKB_POSTGRES.
set_tests_properties(integration_py_test_history_postgres integration_py_test_history_postgres_restart
                     integration_py_test_history_postgres_full_disk integration_py_test_history_postgres_kill
                     PROPERTIES LABELS "integration;postgres")
