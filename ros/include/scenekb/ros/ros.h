// scenekb::ros — ROS 1 at the edge of scenekbd (DESIGN.md "Around the robot").
//
//   ros                  live camera topics: color image + depth image,
//                        paired by stamp (message_filters, approximate time),
//                        intrinsics from the color camera's CameraInfo, the
//                        camera pose from tf2 when a world frame is given
//   rosbag:FILE.bag      the same topics replayed from a bag, its /tf and
//                        /tf_static loaded first (no master needed)
//   Publisher            (publisher.h) visualization_msgs/MarkerArray on /scenekb/objects
//                        (a box and a label per believed object) and a latched
//                        std_msgs/String on /scenekb/changes (JSON diff per
//                        committed step)
//
// ROS types stay in this library's .cpp files (compiled as C++17: ROS 1's
// message headers use std::allocator<void>::rebind, gone in C++20; this
// header is C++17 for them): a sensor_msgs/Image becomes a
// perception::Frame at the edge and nothing past the source knows ROS exists.
// The ROS node is process-wide (roscpp allows one): Configure() it once
// before opening a ros/rosbag source or creating a Publisher. The node
// connects to the master in the background and retries while there is none
// (logged once, then every 30 s), so scenekbd starts and serves without one.
//
// Thread-safety: Configure() and Shutdown() from the main thread; sources as
// FrameSource says (one thread).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/status.h"

namespace scenekb::ros {

// Topic names of one camera driver's defaults.
struct Topics {
  std::string color;  // sensor_msgs/Image: rgb8, bgr8, rgba8, bgra8 (or mono8)
  std::string depth;  // sensor_msgs/Image: 16UC1 millimetres or 32FC1 metres, registered
  std::string info;   // sensor_msgs/CameraInfo of the color camera
};

// "openni2" (also "astra"; openni2_launch / astra_camera, the default),
// "realsense" (realsense2_camera with align_depth) or "tum" (the TUM RGB-D
// benchmark's bags). InvalidArgument naming the presets for anything else.
Result<Topics> TopicsPreset(const std::string& name);

struct Options {
  Topics topics = {"/camera/rgb/image_raw", "/camera/depth_registered/image_raw",
                   "/camera/rgb/camera_info"};
  // tf2 frame the camera pose is looked up in (e.g. map, odom, world); "" =
  // no pose (the world frame is then the camera frame, as for other sources).
  // With a world frame a pair whose transform cannot be found is dropped
  // (counted, and the first tf error logged).
  std::string world_frame;
  std::string node_name = "scenekbd";
  // Live source: Next() waits this long for a frame before it returns
  // Unavailable (naming the topics, or the missing master).
  double frame_timeout_s = 5.0;
  // Approximate-time queue size (messages per topic kept for pairing).
  int sync_queue = 10;
};

// Process-wide ROS options; call before the ros/rosbag schemes are used.
void Configure(const Options& options);

// The source schemes "ros" (spec "ros", no argument) and "rosbag:FILE.bag",
// for perception::OpenSource (sources.cpp adds them when built with ROS).
std::vector<perception::SourceScheme> SourceSchemes();

// Ends the live sources' waits: their Next() returns EndOfStream from now on
// (the daemon is stopping; call before joining the threads that read them).
void Interrupt();

// Stops the node (ros::shutdown) if it was started; call after the sources
// and publishers are gone.
void Shutdown();

}  // namespace scenekb::ros
