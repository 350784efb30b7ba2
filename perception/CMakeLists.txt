# scenekb::perception — frames, sources, renderer, segmentation, recognition,
# model library, world model, relations. Pure C++: no Prolog, no sockets.
#
# Every src/*.cpp is part of the library; every tools/<name>.cpp is an
# executable called <name> (scenekb-render, scenekb-segment, ...).
file(GLOB SCENEKB_PERCEPTION_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(scenekb_perception STATIC ${SCENEKB_PERCEPTION_SOURCES})
add_library(scenekb::perception ALIAS scenekb_perception)
target_include_directories(scenekb_perception PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                              PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_include_directories(scenekb_perception SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(scenekb_perception
  PUBLIC ${OpenCV_LIBS} Eigen3::Eigen Threads::Threads
  PRIVATE scenekb_pcl PkgConfig::LIBDEFLATE nlohmann_json::nlohmann_json fmt::fmt scenekb_warnings)
set_target_properties(scenekb_perception PROPERTIES POSITION_INDEPENDENT_CODE ON)

file(GLOB SCENEKB_PERCEPTION_TOOLS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tools/*.cpp)
foreach(tool_src ${SCENEKB_PERCEPTION_TOOLS})
  get_filename_component(tool ${tool_src} NAME_WE)
  add_executable(${tool} ${tool_src})
  target_link_libraries(${tool} PRIVATE scenekb::perception CLI11::CLI11
                        nlohmann_json::nlohmann_json fmt::fmt scenekb_warnings)
endforeach()
