// The process-wide node (ros_internal.h), the options and topic presets.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <chrono>

#include "ros_internal.h"

namespace scenekb::ros {
namespace {

std::mutex g_options_mu;
Options g_options;  // guarded by g_options_mu

}  // namespace

void Configure(const Options& options) {
  std::lock_guard lock(g_options_mu);
  g_options = options;
}

Options CurrentOptions() {
  std::lock_guard lock(g_options_mu);
  return g_options;
}

Result<Topics> TopicsPreset(const std::string& name) {
  if (name == "openni2" || name == "astra") {
    return Topics{"/camera/rgb/image_raw", "/camera/depth_registered/image_raw",
                  "/camera/rgb/camera_info"};
  }
  if (name == "realsense") {
    return Topics{"/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw",
                  "/camera/color/camera_info"};
  }
  if (name == "tum") {
    return Topics{"/camera/rgb/image_color", "/camera/depth/image", "/camera/rgb/camera_info"};
  }
  return Status::InvalidArgument(fmt::format(
      "--ros-topics {}: unknown preset (openni2, astra, realsense or tum)", name));
}

std::string StripSlash(const std::string& frame_id) {
  size_t i = 0;
  while (i < frame_id.size() && frame_id[i] == '/') ++i;
  return frame_id.substr(i);
}

Node& Node::Get() {
  static Node* node = new Node();  // never destroyed: roscpp's statics outlive main
  return *node;
}

std::string Node::master_uri() const { return ::ros::master::getURI(); }

void Node::Start() {
  std::lock_guard lock(mu_);
  if (started_) return;
  started_ = true;
  int argc = 0;
  ::ros::init(argc, nullptr, CurrentOptions().node_name,
              ::ros::init_options::NoSigintHandler | ::ros::init_options::NoRosout);
  connector_ = std::thread([this] { Connect(); });
}

void Node::Connect() {
  using Clock = std::chrono::steady_clock;
  bool warned = false;
  auto last_warning = Clock::now();
  while (!stop_.load()) {
    if (::ros::master::check()) {
      ::ros::start();
      nh_ = std::make_unique<::ros::NodeHandle>();
      spinner_ = std::make_unique<::ros::AsyncSpinner>(2);
      spinner_->start();
      spdlog::info("ros: connected to the ROS master at {} as node {}", master_uri(),
                   ::ros::this_node::getName());
      std::vector<std::function<void(::ros::NodeHandle&)>> todo;
      {
        std::lock_guard lock(mu_);
        connected_ = true;
        todo.swap(pending_);
      }
      for (auto& f : todo) f(*nh_);
      return;
    }
    if (!warned || Clock::now() - last_warning > std::chrono::seconds(30)) {
      spdlog::error("ros: {} ROS master at {} (ROS_MASTER_URI; is roscore running?); retrying "
                    "every second",
                    warned ? "still no" : "no", master_uri());
      warned = true;
      last_warning = Clock::now();
    }
    for (int i = 0; i < 10 && !stop_.load(); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
}

void Node::WhenConnected(std::function<void(::ros::NodeHandle&)> f) {
  {
    std::lock_guard lock(mu_);
    if (!connected_) {
      pending_.push_back(std::move(f));
      return;
    }
  }
  f(*nh_);
}

void Node::Stop() {
  stop_ = true;
  if (connector_.joinable()) connector_.join();
  if (spinner_) spinner_->stop();
  if (::ros::isStarted()) ::ros::shutdown();
}

void Node::set_camera_frame(const std::string& frame) {
  std::lock_guard lock(mu_);
  camera_frame_ = frame;
}

std::string Node::camera_frame() const {
  std::lock_guard lock(mu_);
  return camera_frame_;
}

void Interrupt() { Node::Get().Interrupt(); }

void Shutdown() { Node::Get().Stop(); }

}  // namespace scenekb::ros
