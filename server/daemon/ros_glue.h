// scenekbd's ROS 1 options and wiring (built with SCENEKB_ROS; without it
// AddRosOptions adds nothing and StartRos does nothing, and --source ros is
// an unknown source). --source ros / rosbag:FILE are perception sources
// (scenekb/ros/ros.h); publishing /scenekb/objects and /scenekb/changes is
// on with --ros and always with --source ros.
#pragma once

#include <memory>
#include <string>

#include <CLI/CLI.hpp>

#include "scenekb/prolog/knowledge_base.h"
#include "scenekb/status.h"

namespace scenekb::daemon {

struct RosDaemonOptions {
  bool publish = false;             // --ros
  std::string topics = "openni2";   // --ros-topics preset
  std::string color_topic, depth_topic, info_topic;  // overrides
  std::string world_frame;          // --ros-world-frame
  std::string node_name = "scenekbd";  // --ros-node-name
};

void AddRosOptions(CLI::App& app, RosDaemonOptions* options);

// Holds the ROS side while the daemon runs; destroying it stops the node
// (after the producers have been joined).
class RosGlue {
 public:
  // Configures the ros / rosbag: sources (before the producers open them)
  // and starts the publisher when asked for; nullptr when ROS is not used.
  static Result<std::unique_ptr<RosGlue>> Start(const RosDaemonOptions& options,
                                                const std::string& source,
                                                prolog::KnowledgeBase* kb);
  ~RosGlue();
  // The daemon is stopping: live ROS sources stop waiting for frames.
  void Interrupt();

 private:
  RosGlue() = default;
};

}  // namespace scenekb::daemon
