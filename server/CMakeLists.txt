# scenekb::server — Boost.Asio server speaking SWI-Prolog's MQI protocol 1.0;
# session, codec, limits, auth, sandbox. Uses scenekb::prolog.
# The daemon scenekbd (daemon/*.cpp) is the one place that wires
# perception -> KB -> server.
file(GLOB SCENEKB_SERVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(scenekb_server STATIC ${SCENEKB_SERVER_SOURCES})
add_library(scenekb::server ALIAS scenekb_server)
target_include_directories(scenekb_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                          PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(scenekb_server
  PUBLIC scenekb::prolog Boost::system Threads::Threads
  PRIVATE nlohmann_json::nlohmann_json fmt::fmt spdlog::spdlog scenekb_warnings)

# The live view's page (server/web: plain HTML, CSS, JavaScript; no build
# step) is embedded in the binary by cmake/EmbedWeb.cmake.
file(GLOB SCENEKB_WEB_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/web/*.html
     ${CMAKE_CURRENT_SOURCE_DIR}/web/*.js ${CMAKE_CURRENT_SOURCE_DIR}/web/*.css)
set(SCENEKB_WEB_INC ${CMAKE_CURRENT_BINARY_DIR}/generated/web_assets.inc)
add_custom_command(OUTPUT ${SCENEKB_WEB_INC}
  COMMAND ${CMAKE_COMMAND} -DDIR=${CMAKE_CURRENT_SOURCE_DIR}/web -DOUT=${SCENEKB_WEB_INC}
          -P ${PROJECT_SOURCE_DIR}/cmake/EmbedWeb.cmake
  DEPENDS ${SCENEKB_WEB_FILES} ${PROJECT_SOURCE_DIR}/cmake/EmbedWeb.cmake
  COMMENT "Embedding the live view's page")
target_sources(scenekb_server PRIVATE ${SCENEKB_WEB_INC})
target_include_directories(scenekb_server PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)

file(GLOB SCENEKBD_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/daemon/*.cpp)
if(SCENEKBD_SOURCES)
  add_executable(scenekbd ${SCENEKBD_SOURCES})
  target_link_libraries(scenekbd PRIVATE scenekb::server scenekb::prolog scenekb::perception
    CLI11::CLI11 nlohmann_json::nlohmann_json fmt::fmt spdlog::spdlog scenekb_warnings)
  if(SCENEKB_ROS)  # daemon/ros_glue.cpp: --ros options, the publisher
    target_link_libraries(scenekbd PRIVATE scenekb::ros)
    target_compile_definitions(scenekbd PRIVATE SCENEKB_HAVE_ROS)
  endif()
endif()
