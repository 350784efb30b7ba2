// PublisherIo (publisher_io.h): advertises /scenekb/objects and
// /scenekb/changes (latched) and turns ObjectMarkers into a MarkerArray.
#include "publisher_io.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <std_msgs/String.h>
#include <visualization_msgs/MarkerArray.h>

#include <array>
#include <map>

#include "ros_internal.h"

namespace scenekb::ros {
namespace {

// RGB of the color names the recognizer and the renderer use.
std_msgs::ColorRGBA ColorOf(const std::string& name) {
  static const std::map<std::string, std::array<float, 3>> kColors = {
      {"red", {0.9f, 0.1f, 0.1f}},    {"green", {0.1f, 0.75f, 0.2f}},
      {"blue", {0.15f, 0.3f, 0.9f}},  {"yellow", {0.95f, 0.85f, 0.1f}},
      {"orange", {1.0f, 0.55f, 0.1f}}, {"purple", {0.55f, 0.2f, 0.7f}},
      {"pink", {1.0f, 0.5f, 0.7f}},   {"brown", {0.5f, 0.3f, 0.15f}},
      {"white", {0.95f, 0.95f, 0.95f}}, {"black", {0.1f, 0.1f, 0.1f}},
      {"gray", {0.5f, 0.5f, 0.5f}},   {"grey", {0.5f, 0.5f, 0.5f}},
      {"beige", {0.9f, 0.85f, 0.7f}}, {"cyan", {0.1f, 0.85f, 0.85f}},
      {"magenta", {0.85f, 0.1f, 0.85f}}};
  std_msgs::ColorRGBA c;
  auto it = kColors.find(name);
  const std::array<float, 3> rgb = it == kColors.end() ? std::array<float, 3>{0.6f, 0.6f, 0.6f}
                                                       : it->second;
  c.r = rgb[0];
  c.g = rgb[1];
  c.b = rgb[2];
  c.a = 0.8f;
  return c;
}

class RosPublisherIo : public PublisherIo {
 public:
  bool ready() const override { return ready_.load(); }

  std::string FrameId() const override {
    const Options o = CurrentOptions();
    if (!o.world_frame.empty()) return o.world_frame;
    std::string camera = Node::Get().camera_frame();
    return camera.empty() ? "scenekb_world" : camera;
  }

  void Advertise(::ros::NodeHandle& nh) {
    markers_ = nh.advertise<visualization_msgs::MarkerArray>("/scenekb/objects", 10);
    changes_ = nh.advertise<std_msgs::String>("/scenekb/changes", 10, /*latch=*/true);
    ready_ = true;
    spdlog::info("ros: publishing /scenekb/objects (MarkerArray) and /scenekb/changes (latched)");
  }

  void Publish(int64_t step, double stamp_s, const std::string& frame_id,
               const std::vector<ObjectMarker>& objects,
               const std::string& changes_json) override {
    std_msgs::Header header;
    header.seq = static_cast<uint32_t>(step);
    // ros::Time throws outside [0, 2^32) s; a stamp there (a facts file's
    // own clock) is published as 0.
    header.stamp = stamp_s > 0 && stamp_s < 4.0e9 ? ::ros::Time(stamp_s) : ::ros::Time();
    header.frame_id = frame_id;
    visualization_msgs::MarkerArray array;
    for (const ObjectMarker& o : objects) {
      visualization_msgs::Marker box;
      box.header = header;
      box.ns = "scenekb_objects";
      box.id = o.id;
      box.text = o.name;
      if (o.deleted) {
        box.action = visualization_msgs::Marker::DELETE;
        array.markers.push_back(box);
        box.ns = "scenekb_labels";
        array.markers.push_back(box);
        continue;
      }
      box.type = visualization_msgs::Marker::CUBE;
      box.action = visualization_msgs::Marker::ADD;
      box.pose.position.x = o.position[0];
      box.pose.position.y = o.position[1];
      box.pose.position.z = o.position[2];
      box.pose.orientation.w = 1.0;
      box.scale.x = std::max(0.005, o.size[0]);
      box.scale.y = std::max(0.005, o.size[1]);
      box.scale.z = std::max(0.005, o.size[2]);
      box.color = ColorOf(o.color);
      array.markers.push_back(box);
      visualization_msgs::Marker label = box;
      label.ns = "scenekb_labels";
      label.type = visualization_msgs::Marker::TEXT_VIEW_FACING;
      label.pose.position.z = o.position[2] + 0.5 * box.scale.z + 0.03;
      label.scale.x = label.scale.y = 0.0;
      label.scale.z = 0.025;
      label.color.r = label.color.g = label.color.b = label.color.a = 1.0f;
      label.text = fmt::format("{} {} {:.2f}", o.name, o.type, o.confidence);
      array.markers.push_back(label);
    }
    markers_.publish(array);
    std_msgs::String msg;
    msg.data = changes_json;
    changes_.publish(msg);
  }

 private:
  std::atomic<bool> ready_{false};
  ::ros::Publisher markers_, changes_;
};

}  // namespace

std::shared_ptr<PublisherIo> PublisherIo::Start() {
  auto io = std::make_shared<RosPublisherIo>();
  Node::Get().Start();
  std::weak_ptr<RosPublisherIo> weak = io;
  Node::Get().WhenConnected([weak](::ros::NodeHandle& nh) {
    if (auto p = weak.lock()) p->Advertise(nh);
  });
  return io;
}

}  // namespace scenekb::ros
