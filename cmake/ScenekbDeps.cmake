# All third-party dependencies, found once. Every one is a Debian package
# (see .ci/run for the list).

find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)

# Known snag: PCL 1.13's VTK exports reference VTK::mpi / MPI::MPI_C; without
# MPI found first the generate step fails.
find_package(MPI COMPONENTS C QUIET)
find_package(PCL 1.12 REQUIRED COMPONENTS common io features segmentation filters search kdtree)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs rgbd)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Boost 1.74 REQUIRED COMPONENTS system)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(fmt REQUIRED)
find_package(spdlog REQUIRED)
find_package(SQLite3 REQUIRED)  # the history store (prolog/src/history_store.cpp)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)
# Debian's python3: the reference MQI client swiplserver comes with
# Debian's SWI-Prolog packages, not from PyPI.
if(EXISTS /usr/bin/python3 AND NOT Python3_EXECUTABLE)
  set(Python3_EXECUTABLE /usr/bin/python3)
endif()
find_package(Python3 COMPONENTS Interpreter REQUIRED)

# SWI-Prolog: Debian ships swipl.pc.
pkg_check_modules(SWIPL REQUIRED IMPORTED_TARGET swipl)
find_program(SWIPL_EXECUTABLE swipl REQUIRED)
# PLBASE: where swiplserver (Python MQI client) and library(mqi) live.
execute_process(COMMAND ${SWIPL_EXECUTABLE} --dump-runtime-variables
                OUTPUT_VARIABLE _swipl_vars ERROR_QUIET)
string(REGEX MATCH "PLBASE=\"([^\"]*)\"" _m "${_swipl_vars}")
set(SWIPL_HOME "${CMAKE_MATCH_1}" CACHE PATH "SWI-Prolog home (PLBASE)")
message(STATUS "SWI-Prolog home: ${SWIPL_HOME}")
pkg_check_modules(LIBEDIT IMPORTED_TARGET libedit)
# libpq: the fleet's shared history store in PostgreSQL (--history
# postgresql://...), on when found.
pkg_check_modules(LIBPQ IMPORTED_TARGET libpq)
option(SCENEKB_POSTGRES "PostgreSQL history store for a fleet (libpq)" ${LIBPQ_FOUND})
if(SCENEKB_POSTGRES AND NOT LIBPQ_FOUND)
  message(FATAL_ERROR "SCENEKB_POSTGRES=ON needs libpq (Debian: libpq-dev)")
endif()
# libdeflate: inflates PNG frames about twice as fast as zlib (png_decode.cpp).
pkg_check_modules(LIBDEFLATE REQUIRED IMPORTED_TARGET libdeflate)

# PCL's own CMake targets vary between versions; wrap them in one target
# that only the perception .cpp files which need PCL link against.
add_library(scenekb_pcl INTERFACE)
target_include_directories(scenekb_pcl SYSTEM INTERFACE ${PCL_INCLUDE_DIRS})
target_link_libraries(scenekb_pcl INTERFACE ${PCL_LIBRARIES})
target_compile_definitions(scenekb_pcl INTERFACE ${PCL_DEFINITIONS})
