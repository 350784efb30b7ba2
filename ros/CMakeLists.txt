# scenekb::ros — ROS 1 at the edge (ros/include/scenekb/ros/ros.h): the ros
# and rosbag: sources (added to OpenSource by perception/src/sources.cpp)
# and the /scenekb/objects + /scenekb/changes publisher of scenekbd. ROS
# headers only in src/. Built when SCENEKB_ROS is on (cmake/ScenekbRos.cmake).
file(GLOB SCENEKB_ROS_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(scenekb_ros STATIC ${SCENEKB_ROS_SOURCES})
add_library(scenekb::ros ALIAS scenekb_ros)
target_include_directories(scenekb_ros PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                       PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(scenekb_ros
  PUBLIC scenekb::perception_frames
  PRIVATE scenekb_ros_deps nlohmann_json::nlohmann_json fmt::fmt spdlog::spdlog scenekb_warnings)
set_target_properties(scenekb_ros PROPERTIES POSITION_INDEPENDENT_CODE ON)
# ROS 1's message headers need C++17 (std::allocator<void>::rebind is gone in
# C++20): every file with ROS headers; publisher.cpp (the KB's facts, C++20)
# has none.
set_source_files_properties(
  ${CMAKE_CURRENT_SOURCE_DIR}/src/ros_node.cpp ${CMAKE_CURRENT_SOURCE_DIR}/src/frame_assembler.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/src/ros_source.cpp ${CMAKE_CURRENT_SOURCE_DIR}/src/rosbag_source.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/src/publisher_io.cpp
  PROPERTIES COMPILE_OPTIONS "-std=c++17")
