// Live OpenNI2 camera (Xtion / Kinect class) through pcl::io::OpenNI2Grabber.
// The grabber delivers registered image + depth pairs on its own thread; they
// are converted to Frames there and handed over through a one-slot mailbox
// (the newest frame wins: perception wants the latest view, not a backlog).
#include <fmt/format.h>
#include <pcl/io/openni2_grabber.h>

#include <chrono>
#include <condition_variable>
#include <functional>
#include <limits>
#include <mutex>
#include <optional>

#include "scenekb/perception/frames/frame_source.h"

namespace scenekb::perception {
namespace {

class OpenNI2Source : public FrameSource {
 public:
  OpenNI2Source(std::string device, int timeout_ms)
      : device_(std::move(device)), timeout_ms_(timeout_ms) {}

  ~OpenNI2Source() override {
    if (grabber_) {
      try {
        grabber_->stop();
      } catch (...) {  // shutting down: nothing useful to report
      }
    }
  }

  Status Start() {
    try {
      grabber_ = std::make_unique<pcl::io::OpenNI2Grabber>(device_);
    } catch (const std::exception& e) {
      // PCL prefixes "function in file @ line : "; keep only its message.
      std::string what = e.what();
      if (const size_t cut = what.rfind(" : "); cut != std::string::npos) {
        what = what.substr(cut + 3);
      }
      return Status::Unavailable(fmt::format("no OpenNI2 device found{}: {}",
                                             device_.empty() ? "" : " at '" + device_ + "'",
                                             what));
    } catch (...) {
      return Status::Unavailable("no OpenNI2 device found");
    }
    try {
      std::function<pcl::io::OpenNI2Grabber::sig_cb_openni_image_depth_image> cb =
          [this](const pcl::io::Image::Ptr& image, const pcl::io::DepthImage::Ptr& depth, float) {
            OnFrame(image, depth);
          };
      grabber_->registerCallback(cb);
      grabber_->start();
    } catch (const std::exception& e) {
      return Status::Unavailable(fmt::format("OpenNI2 device{} cannot stream: {}",
                                             device_.empty() ? "" : " '" + device_ + "'",
                                             e.what()));
    }
    return Status::Ok();
  }

  Result<Frame> Next() override {
    std::unique_lock lock(mutex_);
    if (!cv_.wait_for(lock, std::chrono::milliseconds(timeout_ms_),
                      [this] { return pending_.has_value(); })) {
      return Status::Unavailable(fmt::format("OpenNI2 camera{}: no frame for {} ms (unplugged?)",
                                             device_.empty() ? "" : " '" + device_ + "'",
                                             timeout_ms_));
    }
    Frame f = std::move(*pending_);
    pending_.reset();
    return f;
  }

  std::string Describe() const override {
    return fmt::format("openni2:{}", device_.empty() ? "(first device)" : device_);
  }

 private:
  void OnFrame(const pcl::io::Image::Ptr& image, const pcl::io::DepthImage::Ptr& depth) {
    const unsigned w = depth->getWidth(), h = depth->getHeight();
    Frame f;
    f.name = fmt::format("openni2 frame {}", ++count_);
    cv::Mat rgb(static_cast<int>(h), static_cast<int>(w), CV_8UC3);
    image->fillRGB(w, h, rgb.data, static_cast<unsigned>(rgb.step));
    // fillRGB writes R,G,B; Frame wants BGR.
    f.color.create(rgb.size(), CV_8UC3);
    for (int v = 0; v < rgb.rows; ++v) {
      const cv::Vec3b* s = rgb.ptr<cv::Vec3b>(v);
      cv::Vec3b* d = f.color.ptr<cv::Vec3b>(v);
      for (int u = 0; u < rgb.cols; ++u) d[u] = cv::Vec3b(s[u][2], s[u][1], s[u][0]);
    }
    f.depth.create(static_cast<int>(h), static_cast<int>(w), CV_32FC1);
    depth->fillDepthImage(w, h, f.depth.ptr<float>(), static_cast<unsigned>(f.depth.step));
    const float nan = std::numeric_limits<float>::quiet_NaN();
    for (int v = 0; v < f.depth.rows; ++v) {
      float* d = f.depth.ptr<float>(v);
      for (int u = 0; u < f.depth.cols; ++u) {
        if (!(d[u] > 0) || !std::isfinite(d[u])) d[u] = nan;
      }
    }
    double fx = 0, fy = 0, cx = 0, cy = 0;
    grabber_->getDepthCameraIntrinsics(fx, fy, cx, cy);
    Intrinsics k;
    k.width = static_cast<int>(w);
    k.height = static_cast<int>(h);
    const double focal = depth->getFocalLength();
    k.fx = std::isfinite(fx) && fx > 0 ? fx : focal;
    k.fy = std::isfinite(fy) && fy > 0 ? fy : focal;
    k.cx = std::isfinite(cx) && cx > 0 ? cx : (w - 1) / 2.0;
    k.cy = std::isfinite(cy) && cy > 0 ? cy : (h - 1) / 2.0;
    f.intrinsics = k;
    f.stamp_ns = static_cast<int64_t>(depth->getTimestamp()) * 1000;  // µs → ns
    {
      std::lock_guard lock(mutex_);
      pending_ = std::move(f);
    }
    cv_.notify_one();
  }

  std::string device_;
  int timeout_ms_;
  std::unique_ptr<pcl::io::OpenNI2Grabber> grabber_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::optional<Frame> pending_;  // guarded by mutex_
  uint64_t count_ = 0;            // grabber thread only
};

}  // namespace

Result<std::unique_ptr<FrameSource>> OpenOpenNI2Source(const std::string& device, int timeout_ms) {
  auto source = std::make_unique<OpenNI2Source>(device, timeout_ms);
  if (Status s = source->Start(); !s.ok()) return s;
  return std::unique_ptr<FrameSource>(std::move(source));
}

}  // namespace scenekb::perception
