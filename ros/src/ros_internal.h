// Private to scenekb::ros: the process-wide node, and the message-to-Frame
// edge shared by the live and the bag source. ROS headers are fine here.
#pragma once

#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/ros/ros.h"

namespace scenekb::ros {

Options CurrentOptions();

// tf2 wants frame ids without the leading slash that TUM's bags (and old
// ROS) write.
std::string StripSlash(const std::string& frame_id);

// The one roscpp node of the process. Start() calls ros::init once and
// starts a thread that waits for the master (ROS_MASTER_URI), logging a clear
// error once and a reminder every 30 s; once reached, ros::start(), an
// AsyncSpinner, and the WhenConnected callbacks.
class Node {
 public:
  static Node& Get();
  void Start();
  // Runs f in the connector thread once the master is reached (at once, in
  // the caller's thread, when it already is).
  void WhenConnected(std::function<void(::ros::NodeHandle&)> f);
  bool connected() const { return connected_.load(); }
  std::string master_uri() const;
  void Stop();
  void Interrupt() { interrupted_ = true; }
  bool interrupted() const { return interrupted_.load(); }

  // The camera frame id of the latest frame of a ROS source (markers'
  // frame when there is no world frame).
  void set_camera_frame(const std::string& frame);
  std::string camera_frame() const;

 private:
  Node() = default;
  void Connect();

  mutable std::mutex mu_;
  bool started_ = false;                                          // guarded by mu_
  std::vector<std::function<void(::ros::NodeHandle&)>> pending_;  // guarded by mu_
  std::unique_ptr<::ros::NodeHandle> nh_;                         // set once connected
  std::unique_ptr<::ros::AsyncSpinner> spinner_;
  std::string camera_frame_;  // guarded by mu_
  std::atomic<bool> connected_{false};
  std::atomic<bool> stop_{false};
  std::atomic<bool> interrupted_{false};
  std::thread connector_;
};

// The camera pose for a frame id at a stamp, or why not.
using TfLookup =
    std::function<Result<Eigen::Isometry3d>(const std::string& camera_frame, const ::ros::Time&)>;

// Color + depth (+ the latest CameraInfo) to perception::Frame: color and
// depth are paired by stamp (message_filters' approximate-time policy) and
// each pair becomes a Frame handed to `emit`, or is dropped and counted; each
// reason is logged once (the first time), not per frame. A message older than
// the previous one on its topic is dropped (counted as out of order). Not
// thread-safe: one caller at a time (emit runs inside AddColor/AddDepth).
class FrameAssembler {
 public:
  using Emit = std::function<void(perception::Frame)>;
  FrameAssembler(Options options, TfLookup lookup, Emit emit);
  ~FrameAssembler();

  void AddInfo(const sensor_msgs::CameraInfo& info) { info_ = info; }
  void AddColor(const sensor_msgs::ImageConstPtr& msg);
  void AddDepth(const sensor_msgs::ImageConstPtr& msg);
  // End of input (a bag): emits the pair the policy still holds back while
  // it waits for later messages. Nothing may be added after it.
  void Flush();

  struct Counts {
    uint64_t color = 0, depth = 0;      // messages received
    uint64_t color_in_order = 0;        // color messages given to the pairing
    uint64_t pairs = 0;                 // pairs made by the approximate-time policy
    uint64_t frames = 0;                // pairs turned into frames
    uint64_t out_of_order = 0;          // messages older than their topic's previous one
    uint64_t bad_encoding = 0;          // pairs with an unsupported encoding or size
    uint64_t no_tf = 0;                 // pairs without a transform to the world frame
    uint64_t dropped = 0;               // frames dropped as perception fell behind (live)
  };
  Counts& counts() { return counts_; }
  // "N color + M depth messages, K frames, ... " for the summary line.
  std::string Summary() const;

 private:
  bool InOrder(int topic, const ::ros::Time& stamp);
  void OnPair(const sensor_msgs::ImageConstPtr& color, const sensor_msgs::ImageConstPtr& depth);
  void WarnOnce(const std::string& key, const std::string& message);

  Options options_;
  TfLookup lookup_;
  Emit emit_;
  struct Sync;  // the message_filters synchronizer
  std::unique_ptr<Sync> sync_;
  std::optional<sensor_msgs::CameraInfo> info_;
  ::ros::Time sentinels_;  // Flush(): pairs from here on are its sentinels
  ::ros::Time last_[2];
  Counts counts_;
  std::set<std::string> warned_;
};

}  // namespace scenekb::ros
