// Private: the ROS side of Publisher (publisher_io.cpp, C++17 with ROS
// headers), fed plain values by publisher.cpp (C++20, no ROS headers).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace scenekb::ros {

struct ObjectMarker {
  int id = 0;  // stable per object name
  std::string name, type, color;
  double position[3] = {0, 0, 0};
  double size[3] = {0, 0, 0};
  double confidence = 0;
  bool deleted = false;  // the belief went: DELETE its box and label
};

class PublisherIo {
 public:
  // Advertises /scenekb/objects and /scenekb/changes once the node is
  // connected (ros_internal.h Node).
  static std::shared_ptr<PublisherIo> Start();
  virtual ~PublisherIo() = default;
  virtual bool ready() const = 0;
  // The markers' frame (see publisher.h).
  virtual std::string FrameId() const = 0;
  virtual void Publish(int64_t step, double stamp_s, const std::string& frame_id,
                       const std::vector<ObjectMarker>& objects, const std::string& changes_json) = 0;
};

}  // namespace scenekb::ros
