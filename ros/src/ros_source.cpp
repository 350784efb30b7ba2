// --source ros: live camera topics. Messages arrive in roscpp's spinner
// threads, are paired and converted there (FrameAssembler) and handed over
// through a one-slot mailbox: the newest frame wins, as for the OpenNI2
// camera (perception wants the latest view, not a backlog; the frames
// replaced are counted as dropped).
#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>

#include <chrono>
#include <condition_variable>

#include "ros_internal.h"

namespace scenekb::ros {

Result<std::unique_ptr<perception::FrameSource>> OpenRosbagSource(const std::string& path,
                                                                  const Options& options);
Eigen::Isometry3d ToEigen(const geometry_msgs::Transform& t);

namespace {

// Everything the ROS callbacks touch; they hold it weakly, so a callback
// that runs while the source goes away finds nothing.
struct LiveState {
  explicit LiveState(Options o)
      : options(std::move(o)),
        assembler(
            options,
            [this](const std::string& camera, const ::ros::Time& stamp) {
              return Lookup(camera, stamp);
            },
            [this](perception::Frame f) { Deliver(std::move(f)); }) {}

  Result<Eigen::Isometry3d> Lookup(const std::string& camera, const ::ros::Time& stamp) {
    if (!tf) return Status::Unavailable("tf not started");
    try {
      return ToEigen(
          tf->lookupTransform(options.world_frame, camera, stamp, ::ros::Duration(0.2)).transform);
    } catch (const std::exception& e) {
      return Status::NotFound(e.what());
    }
  }
  void Deliver(perception::Frame f) {  // under mu (from AddColor/AddDepth)
    if (pending) ++assembler.counts().dropped;
    pending = std::move(f);
    cv.notify_one();
  }

  Options options;
  std::mutex mu;
  std::condition_variable cv;
  FrameAssembler assembler;                // guarded by mu
  std::optional<perception::Frame> pending;  // guarded by mu
  std::unique_ptr<tf2_ros::Buffer> tf;
  std::unique_ptr<tf2_ros::TransformListener> listener;
  ::ros::Subscriber color_sub, depth_sub, info_sub;
};

class RosLiveSource : public perception::FrameSource {
 public:
  explicit RosLiveSource(const Options& options)
      : state_(std::make_shared<LiveState>(options)) {}

  ~RosLiveSource() override {
    {
      std::lock_guard lock(state_->mu);
      spdlog::info("ros source: {}", state_->assembler.Summary());
    }
    state_->color_sub.shutdown();
    state_->depth_sub.shutdown();
    state_->info_sub.shutdown();
  }

  void Subscribe() {
    std::weak_ptr<LiveState> weak = state_;
    Node::Get().Start();
    Node::Get().WhenConnected([weak](::ros::NodeHandle& nh) {
      auto s = weak.lock();
      if (!s) return;
      const Topics& t = s->options.topics;
      if (!s->options.world_frame.empty()) {
        s->tf = std::make_unique<tf2_ros::Buffer>();
        s->listener = std::make_unique<tf2_ros::TransformListener>(*s->tf, nh);
      }
      const uint32_t q = static_cast<uint32_t>(std::max(2, s->options.sync_queue));
      s->color_sub = nh.subscribe<sensor_msgs::Image>(
          t.color, q, [weak](const sensor_msgs::ImageConstPtr& m) {
            if (auto st = weak.lock()) {
              std::lock_guard lock(st->mu);
              st->assembler.AddColor(m);
            }
          });
      s->depth_sub = nh.subscribe<sensor_msgs::Image>(
          t.depth, q, [weak](const sensor_msgs::ImageConstPtr& m) {
            if (auto st = weak.lock()) {
              std::lock_guard lock(st->mu);
              st->assembler.AddDepth(m);
            }
          });
      s->info_sub = nh.subscribe<sensor_msgs::CameraInfo>(
          t.info, 1, [weak](const sensor_msgs::CameraInfoConstPtr& m) {
            if (auto st = weak.lock()) {
              std::lock_guard lock(st->mu);
              st->assembler.AddInfo(*m);
            }
          });
      spdlog::info("ros: subscribed to {} + {} (CameraInfo {}){}", t.color, t.depth, t.info,
                   s->options.world_frame.empty()
                       ? std::string()
                       : fmt::format(", camera pose from tf in '{}'", s->options.world_frame));
    });
  }

  Result<perception::Frame> Next() override {
    std::unique_lock lock(state_->mu);
    const auto timeout = std::chrono::duration<double>(std::max(0.1, state_->options.frame_timeout_s));
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    // In slices, so Interrupt() (the daemon stopping) ends the wait soon.
    while (!state_->pending && !Node::Get().interrupted() &&
           std::chrono::steady_clock::now() < deadline) {
      state_->cv.wait_for(lock, std::chrono::milliseconds(100));
    }
    if (Node::Get().interrupted()) return Status::EndOfStream();
    if (!state_->pending) {
      if (!Node::Get().connected()) {
        return Status::Unavailable(fmt::format(
            "no ROS master at {} (is roscore running?); retrying", Node::Get().master_uri()));
      }
      const Topics& t = state_->options.topics;
      return Status::Unavailable(fmt::format(
          "no frames on {} ({} publisher{}) + {} ({} publisher{}) for {:.0f} s", t.color,
          state_->color_sub.getNumPublishers(), state_->color_sub.getNumPublishers() == 1 ? "" : "s",
          t.depth, state_->depth_sub.getNumPublishers(),
          state_->depth_sub.getNumPublishers() == 1 ? "" : "s", timeout.count()));
    }
    perception::Frame f = std::move(*state_->pending);
    state_->pending.reset();
    return f;
  }

  std::string Describe() const override {
    const Options& o = state_->options;
    return fmt::format("ros: {} + {} (CameraInfo {}){}", o.topics.color, o.topics.depth,
                       o.topics.info,
                       o.world_frame.empty() ? std::string()
                                             : fmt::format(", world frame '{}'", o.world_frame));
  }

 private:
  std::shared_ptr<LiveState> state_;
};

}  // namespace

std::vector<perception::SourceScheme> SourceSchemes() {
  perception::SourceScheme live{
      "ros", "ros",
      [](const std::string& arg,
         const perception::SourceOptions&) -> Result<std::unique_ptr<perception::FrameSource>> {
        if (!arg.empty()) {
          return Status::InvalidArgument(fmt::format(
              "'ros:{}': the ros source takes no argument (topics: --ros-topics, "
              "--ros-color-topic, --ros-depth-topic, --ros-info-topic)",
              arg));
        }
        auto source = std::make_unique<RosLiveSource>(CurrentOptions());
        source->Subscribe();
        return std::unique_ptr<perception::FrameSource>(std::move(source));
      }};
  live.argument_optional = true;
  perception::SourceScheme bag{
      "rosbag", "rosbag:FILE.bag",
      [](const std::string& arg, const perception::SourceOptions&) {
        return OpenRosbagSource(arg, CurrentOptions());
      }};
  return {live, bag};
}

}  // namespace scenekb::ros
