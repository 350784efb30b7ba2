// Publisher: scenekbd's beliefs on ROS 1 (ros.h): a visualization_msgs/
// MarkerArray on /scenekb/objects — a box per believed object, colored by
// its believed color, and a text with its KB id, type and confidence,
// deleted when the belief goes — and a latched std_msgs/String on
// /scenekb/changes per committed step, JSON:
//   {"step": 12, "stamp": 1.5, "frame_id": "map", "added": ["on(b,c)"], "removed": [...]}
// Objects are rebuilt from the committed facts object/1, type/2, color/2,
// size/4, position/4 and confidence/2, so any belief producer shows. Their
// frame is the --ros-world-frame, else the camera frame of the ROS source's
// images, else "scenekb_world"; stamps are the steps'.
//
// Thread-safety: OnCommit from any thread (serialised inside).
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "scenekb/fact_set.h"
#include "scenekb/status.h"

namespace scenekb::ros {

class Publisher {
 public:
  // Starts the node (ros::Configure first). The master may come later:
  // commits before that update the state only; the first one after it
  // publishes every object.
  static Result<std::unique_ptr<Publisher>> Create();
  ~Publisher();
  Publisher(const Publisher&) = delete;
  Publisher& operator=(const Publisher&) = delete;

  // One committed step (a KnowledgeBase commit listener: quick, never blocks).
  void OnCommit(int64_t step, double stamp_s, const std::vector<perception::Fact>& added,
                const std::vector<perception::Fact>& removed);

  struct Impl;

 private:
  explicit Publisher(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace scenekb::ros
