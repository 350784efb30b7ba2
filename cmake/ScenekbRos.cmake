# ROS 1 (Debian's 1.15 packages, no catkin): found through pkg-config.
# SCENEKB_ROS defaults to ON when every package is there; ON without them is
# an error, OFF builds the daemon without ROS (as before).
#
# rosbag_storage.pc requires pluginlib.pc, which Debian's pluginlib-dev (the
# ROS 2 one rosbag's headers use) does not ship: rosbag_storage's include
# directories and libraries are listed here by hand instead.
set(_scenekb_ros_modules roscpp rostime roscpp_serialization message_filters tf2 tf2_ros
    std_msgs sensor_msgs visualization_msgs geometry_msgs tf2_msgs)
pkg_check_modules(SCENEKB_ROS_PC QUIET ${_scenekb_ros_modules})
find_path(SCENEKB_ROSBAG_INCLUDE rosbag/bag.h)
find_path(SCENEKB_PLUGINLIB_INCLUDE pluginlib/class_loader.hpp PATH_SUFFIXES pluginlib)
find_path(SCENEKB_CLASS_LOADER_INCLUDE class_loader/class_loader.hpp PATH_SUFFIXES class_loader)
find_path(SCENEKB_RCPPUTILS_INCLUDE rcpputils/shared_library.hpp PATH_SUFFIXES rcpputils)
find_path(SCENEKB_RCUTILS_INCLUDE rcutils/types.h PATH_SUFFIXES rcutils)
find_path(SCENEKB_AMENT_INDEX_INCLUDE ament_index_cpp/get_package_prefix.hpp
          PATH_SUFFIXES ament_index_cpp)
find_library(SCENEKB_ROSBAG_STORAGE_LIB rosbag_storage)
find_library(SCENEKB_CONSOLE_BRIDGE_LIB console_bridge)
find_library(SCENEKB_CLASS_LOADER_LIB class_loader)
find_library(SCENEKB_RCPPUTILS_LIB rcpputils)
find_library(SCENEKB_RCUTILS_LIB rcutils)
find_library(SCENEKB_AMENT_INDEX_LIB ament_index_cpp)
set(_scenekb_ros_found OFF)
if(SCENEKB_ROS_PC_FOUND AND SCENEKB_ROSBAG_INCLUDE AND SCENEKB_PLUGINLIB_INCLUDE
   AND SCENEKB_CLASS_LOADER_INCLUDE AND SCENEKB_RCPPUTILS_INCLUDE AND SCENEKB_RCUTILS_INCLUDE
   AND SCENEKB_AMENT_INDEX_INCLUDE AND SCENEKB_ROSBAG_STORAGE_LIB AND SCENEKB_CONSOLE_BRIDGE_LIB
   AND SCENEKB_CLASS_LOADER_LIB AND SCENEKB_RCPPUTILS_LIB AND SCENEKB_RCUTILS_LIB
   AND SCENEKB_AMENT_INDEX_LIB)
  set(_scenekb_ros_found ON)
endif()
option(SCENEKB_ROS "ROS 1: --source ros / rosbag:, markers and changes topics (ON when found)"
       ${_scenekb_ros_found})
if(SCENEKB_ROS AND NOT _scenekb_ros_found)
  message(FATAL_ERROR "SCENEKB_ROS=ON but the ROS 1 packages are missing (.ci/packages.txt: "
                      "libroscpp-dev librosbag-dev libtf2-ros-dev libmessage-filters-dev "
                      "libsensor-msgs-dev libvisualization-msgs-dev ...)")
endif()
if(SCENEKB_ROS)
  add_library(scenekb_ros_deps INTERFACE)
  target_include_directories(scenekb_ros_deps SYSTEM INTERFACE ${SCENEKB_ROS_PC_INCLUDE_DIRS}
    ${SCENEKB_ROSBAG_INCLUDE} ${SCENEKB_PLUGINLIB_INCLUDE} ${SCENEKB_CLASS_LOADER_INCLUDE}
    ${SCENEKB_RCPPUTILS_INCLUDE} ${SCENEKB_RCUTILS_INCLUDE} ${SCENEKB_AMENT_INDEX_INCLUDE})
  target_link_libraries(scenekb_ros_deps INTERFACE ${SCENEKB_ROS_PC_LINK_LIBRARIES}
    ${SCENEKB_ROSBAG_STORAGE_LIB} ${SCENEKB_CONSOLE_BRIDGE_LIB} ${SCENEKB_CLASS_LOADER_LIB}
    ${SCENEKB_RCPPUTILS_LIB} ${SCENEKB_RCUTILS_LIB} ${SCENEKB_AMENT_INDEX_LIB})
  message(STATUS "ROS 1: on (--source ros, rosbag:)")
else()
  message(STATUS "ROS 1: off (SCENEKB_ROS=OFF or packages not found)")
endif()
