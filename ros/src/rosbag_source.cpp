// --source rosbag:FILE.bag: the camera topics replayed from a bag in the
// order they were recorded (no master needed). With a world frame the bag's
// /tf and /tf_static are loaded into a tf2 buffer first, so every frame's
// pose is looked up at its own stamp. Frame ids written with a leading slash
// (TUM's bags) are taken without it.
#include <fmt/format.h>
#include <fmt/ranges.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <spdlog/spdlog.h>
#include <tf2/buffer_core.h>
#include <tf2_msgs/TFMessage.h>

#include <deque>
#include <filesystem>

#include "ros_internal.h"

namespace scenekb::ros {

Eigen::Isometry3d ToEigen(const geometry_msgs::Transform& t) {
  Eigen::Isometry3d m = Eigen::Isometry3d::Identity();
  m.linear() = Eigen::Quaterniond(t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z)
                   .normalized()
                   .toRotationMatrix();
  m.translation() = Eigen::Vector3d(t.translation.x, t.translation.y, t.translation.z);
  return m;
}

namespace {

class RosbagSource : public perception::FrameSource {
 public:
  RosbagSource(std::string path, const Options& options)
      : path_(std::move(path)),
        options_(options),
        assembler_(
            options,
            [this](const std::string& camera, const ::ros::Time& stamp)
                -> Result<Eigen::Isometry3d> {
              try {
                return ToEigen(tf_->lookupTransform(options_.world_frame, camera, stamp).transform);
              } catch (const std::exception& e) {
                return Status::NotFound(e.what());
              }
            },
            [this](perception::Frame f) { pending_.push_back(std::move(f)); }) {}

  ~RosbagSource() override {
    if (view_) spdlog::info("rosbag source {}: {}", path_, assembler_.Summary());
  }

  Status Open() {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path_, ec)) {
      return Status::NotFound(fmt::format("rosbag:{}: no such bag file", path_));
    }
    try {
      bag_.open(path_, rosbag::bagmode::Read);
    } catch (const std::exception& e) {
      return Status::Corrupt(fmt::format("rosbag:{}: cannot read the bag: {}", path_, e.what()));
    }
    const Topics& t = options_.topics;
    rosbag::View colors(bag_, rosbag::TopicQuery(std::vector<std::string>{t.color}));
    rosbag::View depths(bag_, rosbag::TopicQuery(std::vector<std::string>{t.depth}));
    colors_ = colors.size();
    depths_ = depths.size();
    if (colors_ == 0 || depths_ == 0) {
      rosbag::View all(bag_);
      std::vector<std::string> topics;
      for (const rosbag::ConnectionInfo* c : all.getConnections()) {
        topics.push_back(c->topic + " (" + c->datatype + ")");
      }
      return Status::InvalidArgument(fmt::format(
          "rosbag:{}: no messages on {} — the bag has {}; choose the topics with --ros-topics "
          "openni2|realsense|tum or --ros-color-topic/--ros-depth-topic/--ros-info-topic",
          path_, colors_ == 0 ? t.color : t.depth,
          topics.empty() ? std::string("no messages") : fmt::format("{}", fmt::join(topics, ", "))));
    }
    if (!options_.world_frame.empty()) {
      rosbag::View whole(bag_);
      const double secs = (whole.getEndTime() - whole.getBeginTime()).toSec();
      tf_ = std::make_unique<tf2::BufferCore>(::ros::Duration(secs + 60.0));
      rosbag::View tfs(bag_, rosbag::TopicQuery(std::vector<std::string>{"/tf", "/tf_static"}));
      size_t n = 0;
      for (const rosbag::MessageInstance& m : tfs) {
        auto msg = m.instantiate<tf2_msgs::TFMessage>();
        if (!msg) continue;
        const bool is_static = m.getTopic() == "/tf_static";
        for (geometry_msgs::TransformStamped ts : msg->transforms) {
          ts.header.frame_id = StripSlash(ts.header.frame_id);
          ts.child_frame_id = StripSlash(ts.child_frame_id);
          try {
            tf_->setTransform(ts, "rosbag", is_static);
            ++n;
          } catch (const std::exception&) {  // counted below as frames without a pose
          }
        }
      }
      spdlog::info("rosbag:{}: {} transforms from /tf and /tf_static", path_, n);
    }
    view_ = std::make_unique<rosbag::View>(
        bag_, rosbag::TopicQuery(std::vector<std::string>{t.color, t.depth, t.info}));
    it_ = view_->begin();
    return Status::Ok();
  }

  Result<perception::Frame> Next() override {
    const Topics& t = options_.topics;
    while (pending_.empty() && it_ != view_->end()) {
      const rosbag::MessageInstance& m = *it_;
      try {
        if (m.getTopic() == t.info) {
          if (auto info = m.instantiate<sensor_msgs::CameraInfo>()) assembler_.AddInfo(*info);
        } else if (auto image = m.instantiate<sensor_msgs::Image>()) {
          if (m.getTopic() == t.color) {
            assembler_.AddColor(image);
          } else {
            assembler_.AddDepth(image);
          }
        }
      } catch (const std::exception& e) {
        ++it_;
        return Status::Corrupt(fmt::format("rosbag:{}: message on {} at {:.6f}: {}", path_,
                                           m.getTopic(), m.getTime().toSec(), e.what()));
      }
      ++it_;
    }
    if (pending_.empty() && !flushed_) {
      flushed_ = true;
      assembler_.Flush();
    }
    if (pending_.empty()) return Status::EndOfStream();
    perception::Frame f = std::move(pending_.front());
    pending_.pop_front();
    return f;
  }

  std::optional<size_t> size() const override { return std::min(colors_, depths_); }

  std::string Describe() const override {
    return fmt::format("rosbag:{} ({} color + {} depth images on {} + {}{})", path_, colors_,
                       depths_, options_.topics.color, options_.topics.depth,
                       options_.world_frame.empty()
                           ? std::string()
                           : fmt::format(", poses from /tf in '{}'", options_.world_frame));
  }

 private:
  std::string path_;
  Options options_;
  rosbag::Bag bag_;
  std::unique_ptr<tf2::BufferCore> tf_;
  std::unique_ptr<rosbag::View> view_;
  rosbag::View::iterator it_;
  size_t colors_ = 0, depths_ = 0;
  std::deque<perception::Frame> pending_;
  bool flushed_ = false;
  FrameAssembler assembler_;
};

}  // namespace

Result<std::unique_ptr<perception::FrameSource>> OpenRosbagSource(const std::string& path,
                                                                  const Options& options) {
  ::ros::Time::init();
  auto source = std::make_unique<RosbagSource>(path, options);
  if (Status s = source->Open(); !s.ok()) return s;
  return std::unique_ptr<perception::FrameSource>(std::move(source));
}

}  // namespace scenekb::ros
