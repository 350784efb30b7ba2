# scenekb::client — C++ client library for the MQI wire protocol, the
# `scenekb` CLI and console. Uses only the wire protocol (no Prolog, no
# perception). Prolog and Python helpers live in client/prolog, client/python.
file(GLOB SCENEKB_CLIENT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(scenekb_client STATIC ${SCENEKB_CLIENT_SOURCES})
add_library(scenekb::client ALIAS scenekb_client)
target_include_directories(scenekb_client PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                          PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(scenekb_client
  PUBLIC Threads::Threads
  PRIVATE nlohmann_json::nlohmann_json Boost::system fmt::fmt scenekb_warnings)
# `scenekb export --history`: read a fleet's PostgreSQL history store.
if(SCENEKB_POSTGRES)
  target_sources(scenekb_client PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src/postgres/ilp_export_pg.cpp)
  target_link_libraries(scenekb_client PRIVATE PkgConfig::LIBPQ)
  target_compile_definitions(scenekb_client PRIVATE SCENEKB_HAVE_POSTGRES=1)
endif()

if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/scenekb_main.cpp)
  add_executable(scenekb ${CMAKE_CURRENT_SOURCE_DIR}/scenekb_main.cpp)
  target_link_libraries(scenekb PRIVATE scenekb::client CLI11::CLI11
    nlohmann_json::nlohmann_json fmt::fmt scenekb_warnings)
  if(LIBEDIT_FOUND)
    target_link_libraries(scenekb PRIVATE PkgConfig::LIBEDIT)
    target_compile_definitions(scenekb PRIVATE SCENEKB_HAVE_LIBEDIT=1)
  endif()
endif()
