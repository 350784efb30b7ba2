#include "ros_glue.h"

#ifdef SCENEKB_HAVE_ROS
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>

#include "scenekb/ros/publisher.h"
#include "scenekb/ros/ros.h"
#endif

namespace scenekb::daemon {

#ifdef SCENEKB_HAVE_ROS

void AddRosOptions(CLI::App& app, RosDaemonOptions* o) {
  app.add_flag("--ros", o->publish,
               "Publish the beliefs on ROS 1: /scenekb/objects (MarkerArray) and /scenekb/changes "
               "(latched JSON diff per step); always on with --source ros");
  app.add_option("--ros-topics", o->topics,
                 "Topic preset of --source ros / rosbag: openni2 (also astra), realsense or tum")
      ->check(CLI::IsMember({"openni2", "astra", "realsense", "tum"}))
      ->capture_default_str();
  app.add_option("--ros-color-topic", o->color_topic, "Color image topic (overrides the preset)");
  app.add_option("--ros-depth-topic", o->depth_topic,
                 "Registered depth image topic, 16UC1 mm or 32FC1 m (overrides the preset)");
  app.add_option("--ros-info-topic", o->info_topic,
                 "CameraInfo topic of the color camera (overrides the preset)");
  app.add_option("--ros-world-frame", o->world_frame,
                 "tf2 frame of the camera pose (e.g. map, odom, world): position/4 is then in it; "
                 "default: no pose, the camera frame");
  // A ROS base name: a letter, then letters, digits and underscores.
  auto base_name = [](const std::string& v) -> std::string {
    const bool ok = !v.empty() && std::isalpha(static_cast<unsigned char>(v[0])) &&
                    std::all_of(v.begin(), v.end(), [](char c) {
                      return std::isalnum(static_cast<unsigned char>(c)) || c == '_';
                    });
    return ok ? std::string() : "a ROS node name is a letter, then letters, digits or _";
  };
  app.add_option("--ros-node-name", o->node_name,
                 "ROS node name, unique on the master (two daemons on one robot need two)")
      ->check(base_name)
      ->capture_default_str();
}

Result<std::unique_ptr<RosGlue>> RosGlue::Start(const RosDaemonOptions& o,
                                                const std::string& source,
                                                prolog::KnowledgeBase* kb) {
  const bool ros_source = source == "ros" || source.rfind("ros:", 0) == 0;
  const bool bag_source = source.rfind("rosbag:", 0) == 0;
  if (!o.publish && !ros_source && !bag_source) return std::unique_ptr<RosGlue>();
  ros::Options ro;
  auto topics = ros::TopicsPreset(o.topics);
  if (!topics.ok()) return topics.status();
  ro.topics = topics.value();
  if (!o.color_topic.empty()) ro.topics.color = o.color_topic;
  if (!o.depth_topic.empty()) ro.topics.depth = o.depth_topic;
  if (!o.info_topic.empty()) ro.topics.info = o.info_topic;
  ro.world_frame = o.world_frame;
  ro.node_name = o.node_name;
  ros::Configure(ro);
  std::unique_ptr<RosGlue> glue(new RosGlue());
  if (o.publish || ros_source) {
    auto publisher = ros::Publisher::Create();
    if (!publisher.ok()) return publisher.status();
    std::shared_ptr<ros::Publisher> p = std::move(publisher).value();
    kb->AddCommitListener([p](const prolog::CommitDiff& d) {
      p->OnCommit(d.step, d.stamp_s, d.added, d.removed);
    });
  }
  return glue;
}

RosGlue::~RosGlue() { ros::Shutdown(); }

void RosGlue::Interrupt() { ros::Interrupt(); }

#else

void AddRosOptions(CLI::App&, RosDaemonOptions*) {}

Result<std::unique_ptr<RosGlue>> RosGlue::Start(const RosDaemonOptions&, const std::string&,
                                                prolog::KnowledgeBase*) {
  return std::unique_ptr<RosGlue>();
}

RosGlue::~RosGlue() = default;

void RosGlue::Interrupt() {}

#endif

}  // namespace scenekb::daemon
