cmake_minimum_required(VERSION 3.22)
# Language C is needed: PCL 1.13's VTK config asks for MPI::MPI_C (see below).
project(scenekb VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(SCENEKB_WERROR "Treat warnings as errors (on in CI)" OFF)
option(SCENEKB_BUILD_TESTS "Build the tests" ON)
option(SCENEKB_BUILD_BENCH "Build the benchmarks" ON)
option(SCENEKB_FUZZ "Build the libFuzzer harnesses of tests/fuzz (clang; own build dir)" OFF)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
  set(CMAKE_C_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

# Warnings for our own code only (third-party headers come in as SYSTEM).
add_library(scenekb_warnings INTERFACE)
target_compile_options(scenekb_warnings INTERFACE -Wall -Wextra)
if(SCENEKB_WERROR)
  target_compile_options(scenekb_warnings INTERFACE -Werror)
endif()

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(ScenekbDeps)

enable_testing()

add_subdirectory(perception)
add_subdirectory(prolog)
add_subdirectory(server)
add_subdirectory(client)
if(SCENEKB_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(SCENEKB_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
add_subdirectory(examples)
if(SCENEKB_BUILD_BENCH)
  add_subdirectory(bench)
endif()
