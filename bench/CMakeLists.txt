# Benchmarks: bench/<name>_bench.cpp, each an executable (Google Benchmark or
# a whole-process driver printing its own numbers). Not run as tests.
file(GLOB bench_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_bench.cpp)
foreach(src ${bench_sources})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE scenekb::server scenekb::client scenekb::perception
    scenekb::perception_sim     benchmark::benchmark nlohmann_json::nlohmann_json fmt::fmt scenekb_warnings)
  target_include_directories(${name} PRIVATE ${CMAKE_SOURCE_DIR}/tests)
  target_compile_definitions(${name} PRIVATE
    SCENEKB_SOURCE_DIR="${CMAKE_SOURCE_DIR}" SCENEKB_BINARY_DIR="${CMAKE_BINARY_DIR}")
endforeach()
# kb_lifelong_bench generates history straight into the store (prolog/src).
target_include_directories(kb_lifelong_bench PRIVATE ${CMAKE_SOURCE_DIR}/prolog/src)
target_link_libraries(kb_lifelong_bench PRIVATE scenekb::prolog SQLite::SQLite3)
