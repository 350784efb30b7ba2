// sensor_msgs/Image + CameraInfo to perception::Frame (frame.h conventions:
// color CV_8UC3 BGR, depth CV_32FC1 metres with NaN = missing).
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <message_filters/sync_policies/approximate_time.h>
#include <message_filters/synchronizer.h>
#include <opencv2/imgproc.hpp>

#include "ros_internal.h"

namespace scenekb::ros {
namespace {

constexpr bool kHostBigEndian = __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__;

// The image's pixels as a cv::Mat header (no copy), when the buffer holds
// height × step bytes and step covers a row.
Result<cv::Mat> View(const sensor_msgs::Image& m, int type, const std::string& topic) {
  const size_t row = static_cast<size_t>(m.width) * CV_ELEM_SIZE(type);
  if (m.width == 0 || m.height == 0 || m.step < row ||
      m.data.size() < static_cast<size_t>(m.step) * m.height) {
    return Status::InvalidArgument(
        fmt::format("{}: {}x{} {} image with step {} and {} bytes of data", topic, m.width,
                    m.height, m.encoding, m.step, m.data.size()));
  }
  return cv::Mat(static_cast<int>(m.height), static_cast<int>(m.width), type,
                 const_cast<uint8_t*>(m.data.data()), m.step);
}

Result<cv::Mat> ColorToBgr(const sensor_msgs::Image& m, const std::string& topic) {
  struct Enc {
    const char* name;
    int type;
    int code;  // cv::cvtColor code to BGR, -1 = none
  };
  static const Enc kEncodings[] = {{"bgr8", CV_8UC3, -1},
                                   {"rgb8", CV_8UC3, cv::COLOR_RGB2BGR},
                                   {"bgra8", CV_8UC4, cv::COLOR_BGRA2BGR},
                                   {"rgba8", CV_8UC4, cv::COLOR_RGBA2BGR},
                                   {"mono8", CV_8UC1, cv::COLOR_GRAY2BGR}};
  for (const Enc& e : kEncodings) {
    if (m.encoding != e.name) continue;
    auto view = View(m, e.type, topic);
    if (!view.ok()) return view.status();
    cv::Mat out;
    if (e.code < 0) {
      out = view->clone();
    } else {
      cv::cvtColor(*view, out, e.code);
    }
    return out;
  }
  return Status::InvalidArgument(fmt::format(
      "{}: unsupported color encoding '{}' (rgb8, bgr8, rgba8, bgra8 or mono8)", topic,
      m.encoding));
}

Result<cv::Mat> DepthToMetres(const sensor_msgs::Image& m, const std::string& topic) {
  const bool swap = static_cast<bool>(m.is_bigendian) != kHostBigEndian;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  if (m.encoding == "16UC1" || m.encoding == "mono16") {
    auto view = View(m, CV_16UC1, topic);
    if (!view.ok()) return view.status();
    cv::Mat out(view->size(), CV_32FC1);
    for (int v = 0; v < out.rows; ++v) {
      const uint16_t* s = view->ptr<uint16_t>(v);
      float* d = out.ptr<float>(v);
      for (int u = 0; u < out.cols; ++u) {
        const uint16_t mm = swap ? static_cast<uint16_t>((s[u] >> 8) | (s[u] << 8)) : s[u];
        d[u] = mm == 0 ? nan : static_cast<float>(mm) * 0.001f;
      }
    }
    return out;
  }
  if (m.encoding == "32FC1") {
    auto view = View(m, CV_32FC1, topic);
    if (!view.ok()) return view.status();
    cv::Mat out(view->size(), CV_32FC1);
    for (int v = 0; v < out.rows; ++v) {
      const uint8_t* s = view->ptr<uint8_t>(v);
      float* d = out.ptr<float>(v);
      for (int u = 0; u < out.cols; ++u) {
        uint8_t b[4];
        std::memcpy(b, s + 4 * u, 4);
        if (swap) {
          std::swap(b[0], b[3]);
          std::swap(b[1], b[2]);
        }
        float z;
        std::memcpy(&z, b, 4);
        d[u] = std::isfinite(z) && z > 0 ? z : nan;
      }
    }
    return out;
  }
  return Status::InvalidArgument(fmt::format(
      "{}: unsupported depth encoding '{}' (16UC1 millimetres or 32FC1 metres)", topic,
      m.encoding));
}

// The color camera's intrinsics for a w × h image (CameraInfo scaled when
// the driver bins or crops to another size), else the defaults.
perception::Intrinsics FromInfo(const std::optional<sensor_msgs::CameraInfo>& info, int w, int h) {
  perception::Intrinsics k;
  k.width = w;
  k.height = h;
  if (info && info->K[0] > 0 && info->K[4] > 0 && info->width > 0 && info->height > 0) {
    const double sx = static_cast<double>(w) / info->width;
    const double sy = static_cast<double>(h) / info->height;
    k.fx = info->K[0] * sx;
    k.cx = info->K[2] * sx;
    k.fy = info->K[4] * sy;
    k.cy = info->K[5] * sy;
  } else {
    k.fx = k.fy = 525.0 * w / 640.0;
    k.cx = (w - 1) / 2.0;
    k.cy = (h - 1) / 2.0;
  }
  return k;
}

}  // namespace

void FrameAssembler::WarnOnce(const std::string& key, const std::string& message) {
  if (warned_.insert(key).second) spdlog::warn("ros: {} (logged once)", message);
}

bool FrameAssembler::InOrder(int topic, const ::ros::Time& stamp) {
  if (topic == 0) {
    ++counts_.color;
  } else {
    ++counts_.depth;
  }
  ::ros::Time& last = last_[topic];
  if (!last.isZero() && stamp < last) {
    ++counts_.out_of_order;
    WarnOnce(fmt::format("order{}", topic),
             fmt::format("{}: a message older than the previous one (stamp {:.6f} after {:.6f}) "
                         "is dropped; out-of-order messages are counted in the summary",
                         topic == 0 ? options_.topics.color : options_.topics.depth,
                         stamp.toSec(), last.toSec()));
    return false;
  }
  last = stamp;
  if (topic == 0) ++counts_.color_in_order;
  return true;
}

using SyncPolicy =
    message_filters::sync_policies::ApproximateTime<sensor_msgs::Image, sensor_msgs::Image>;
struct FrameAssembler::Sync {
  explicit Sync(int queue) : sync(SyncPolicy(static_cast<uint32_t>(std::max(2, queue)))) {}
  message_filters::Synchronizer<SyncPolicy> sync;
};

FrameAssembler::FrameAssembler(Options options, TfLookup lookup, Emit emit)
    : options_(std::move(options)), lookup_(std::move(lookup)), emit_(std::move(emit)),
      sync_(std::make_unique<Sync>(options_.sync_queue)) {
  sync_->sync.registerCallback(&FrameAssembler::OnPair, this);
}

FrameAssembler::~FrameAssembler() = default;

void FrameAssembler::AddColor(const sensor_msgs::ImageConstPtr& msg) {
  if (InOrder(0, msg->header.stamp)) sync_->sync.add<0>(msg);
}

void FrameAssembler::AddDepth(const sensor_msgs::ImageConstPtr& msg) {
  if (InOrder(1, msg->header.stamp)) sync_->sync.add<1>(msg);
}

void FrameAssembler::Flush() {
  if (last_[0].isZero() || last_[1].isZero()) return;
  // The policy emits a set once later messages on every topic show that no
  // better match can come: two empty sentinels per topic, far later.
  sentinels_ = std::max(last_[0], last_[1]) + ::ros::Duration(1000.0);
  for (int k = 0; k < 2; ++k) {
    auto c = boost::make_shared<sensor_msgs::Image>();
    c->header.stamp = sentinels_ + ::ros::Duration(static_cast<double>(k));
    auto d = boost::make_shared<sensor_msgs::Image>(*c);
    sync_->sync.add<0>(sensor_msgs::ImageConstPtr(c));
    sync_->sync.add<1>(sensor_msgs::ImageConstPtr(d));
  }
}

void FrameAssembler::OnPair(const sensor_msgs::ImageConstPtr& color_msg,
                            const sensor_msgs::ImageConstPtr& depth_msg) {
  const sensor_msgs::Image& color = *color_msg;
  const sensor_msgs::Image& depth = *depth_msg;
  if (!sentinels_.isZero() && color.header.stamp >= sentinels_) return;  // Flush()'s
  ++counts_.pairs;
  auto bgr = ColorToBgr(color, options_.topics.color);
  auto metres = DepthToMetres(depth, options_.topics.depth);
  for (const Status* s : {&bgr.status(), &metres.status()}) {
    if (!s->ok()) {
      ++counts_.bad_encoding;
      WarnOnce(s->message(), s->message() + "; such frames are skipped");
      return;
    }
  }
  if (bgr->size() != metres->size()) {
    ++counts_.bad_encoding;
    WarnOnce("size", fmt::format("{} is {}x{} but {} is {}x{}: color and depth must be registered "
                                 "(depth_registered / aligned_depth_to_color); skipped",
                                 options_.topics.color, bgr->cols, bgr->rows,
                                 options_.topics.depth, metres->cols, metres->rows));
    return;
  }
  if (!info_) {
    WarnOnce("info", fmt::format("no CameraInfo on {} yet: default intrinsics (fx = fy = 525 at "
                                 "640x480) until one arrives",
                                 options_.topics.info));
  }
  perception::Frame f;
  f.color = std::move(bgr).value();
  f.depth = std::move(metres).value();
  f.intrinsics = FromInfo(info_, f.color.cols, f.color.rows);
  f.stamp_ns = static_cast<int64_t>(color.header.stamp.toNSec());
  const std::string camera = StripSlash(color.header.frame_id);
  f.name = fmt::format("{} at {:.6f}", options_.topics.color, color.header.stamp.toSec());
  if (!options_.world_frame.empty()) {
    auto pose = lookup_(camera, color.header.stamp);
    if (!pose.ok()) {
      ++counts_.no_tf;
      WarnOnce("tf", fmt::format("no transform from {} to '{}' at {:.6f}: {}; frames without one "
                                 "are skipped",
                                 options_.world_frame, camera, color.header.stamp.toSec(),
                                 pose.status().message()));
      return;
    }
    f.world_T_camera = pose.value();
    f.has_pose = true;
  }
  Node::Get().set_camera_frame(camera);
  ++counts_.frames;
  emit_(std::move(f));
}

std::string FrameAssembler::Summary() const {
  const Counts& c = counts_;
  return fmt::format(
      "{} color + {} depth messages, {} frames, {} color images unpaired, {} messages out of "
      "order, {} frames dropped as perception fell behind, {} pairs with an unsupported encoding "
      "or size, {} without a transform",
      c.color, c.depth, c.frames, c.color_in_order > c.pairs ? c.color_in_order - c.pairs : 0,
      c.out_of_order, c.dropped, c.bad_encoding, c.no_tf);
}

}  // namespace scenekb::ros
