#include "live_frames.h"

#include <pthread.h>
#include <spdlog/spdlog.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "scenekb/perception/world/segment_match.h"

namespace scenekb::daemon {

struct LiveFrames::Snapshot {
  int64_t step = 0;
  cv::Mat color;  // BGR, a copy (the source may reuse its buffers)
  struct Region {
    cv::Mat mask;  // shared with the step's segmentation (not written after the step)
    cv::Rect bbox;
    Eigen::Vector3d center_camera;
  };
  std::vector<Region> segments;
  struct Object {
    std::string id, type, color;
    double confidence = 0;
    perception::Box3 box;  // the world model's support frame
  };
  std::vector<Object> objects;
  Eigen::Isometry3d camera_T_support = Eigen::Isometry3d::Identity();
  perception::Intrinsics intrinsics;
};

LiveFrames::LiveFrames(Wanted wanted, Publish publish)
    : wanted_(std::move(wanted)), publish_(std::move(publish)) {
  thread_ = std::thread([this] { Run(); });
}

LiveFrames::~LiveFrames() {
  {
    std::lock_guard lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void LiveFrames::Offer(const perception::Frame& frame, const perception::StepResult& result,
                       const perception::WorldModel& world) {
  const auto now = std::chrono::steady_clock::now();
  if (frame.color.empty() || now - last_offer_ < std::chrono::milliseconds(100) || !wanted_()) {
    return;
  }
  last_offer_ = now;
  auto snap = std::make_unique<Snapshot>();
  snap->step = result.step;
  snap->color = frame.color.clone();
  snap->intrinsics = frame.intrinsics;
  snap->camera_T_support = frame.world_T_camera.inverse() * world.world_T_support();
  for (const auto& s : result.segmentation.segments) {
    snap->segments.push_back({s.mask, s.bbox, s.center_camera});
  }
  for (const perception::TrackedObject* o : world.Believed()) {
    snap->objects.push_back(
        {o->id, o->type(), o->colors.Best(), std::min(1.0, o->confidence), o->reported_box});
  }
  {
    std::lock_guard lock(mu_);
    waiting_ = std::move(snap);  // replaces one the encoder has not taken yet
  }
  cv_.notify_one();
}

void LiveFrames::Run() {
  pthread_setname_np(pthread_self(), "sk-liveframes");
  // Below the server and perception: a page's frames wait, they do not.
  (void)setpriority(PRIO_PROCESS, static_cast<id_t>(gettid()), 10);
  std::unique_lock lock(mu_);
  while (true) {
    cv_.wait(lock, [&] { return stop_ || waiting_; });
    if (stop_) return;
    std::unique_ptr<Snapshot> snap = std::move(waiting_);
    lock.unlock();
    std::string message = Encode(*snap);
    if (!message.empty()) publish_(std::move(message));
    lock.lock();
  }
}

namespace {

// The largest outer contour of a mask, simplified, as [[x, y], ...].
nlohmann::json Outline(const cv::Mat& mask, const cv::Rect& bbox) {
  nlohmann::json out = nlohmann::json::array();
  if (mask.empty()) return out;
  cv::Rect roi = bbox.area() > 0 ? (bbox & cv::Rect(0, 0, mask.cols, mask.rows))
                                 : cv::Rect(0, 0, mask.cols, mask.rows);
  if (roi.area() == 0) return out;
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(mask(roi).clone(), contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE,
                   roi.tl());
  auto best = std::max_element(contours.begin(), contours.end(), [](const auto& a, const auto& b) {
    return cv::contourArea(a) < cv::contourArea(b);
  });
  if (best == contours.end()) return out;
  std::vector<cv::Point> poly;
  cv::approxPolyDP(*best, poly, 1.5, true);
  for (const cv::Point& p : poly) out.push_back({p.x, p.y});
  return out;
}

nlohmann::json Box(const cv::Rect& r) { return {r.x, r.y, r.width, r.height}; }

}  // namespace

std::string LiveFrames::Encode(const Snapshot& snap) {
  const perception::Intrinsics& k = snap.intrinsics;
  std::vector<perception::Box3> boxes;
  for (const auto& obj : snap.objects) boxes.push_back(obj.box);
  std::vector<Eigen::Vector3d> centers;
  for (const auto& seg : snap.segments) centers.push_back(seg.center_camera);
  const std::vector<int> segment_of =
      perception::MatchObjectsToSegments(boxes, centers, snap.camera_T_support);
  std::vector<int> object_of(snap.segments.size(), -1);
  for (size_t o = 0; o < segment_of.size(); ++o) {
    if (segment_of[o] >= 0) object_of[segment_of[o]] = static_cast<int>(o);
  }

  nlohmann::json overlay = {{"step", snap.step},
                            {"width", snap.color.cols},
                            {"height", snap.color.rows},
                            {"objects", nlohmann::json::array()},
                            {"segments", nlohmann::json::array()}};
  for (size_t o = 0; o < snap.objects.size(); ++o) {
    const auto& obj = snap.objects[o];
    nlohmann::json j = {{"id", obj.id},
                        {"type", obj.type},
                        {"color", obj.color},
                        {"confidence", std::round(obj.confidence * 100) / 100}};
    if (segment_of[o] >= 0) {
      const auto& seg = snap.segments[segment_of[o]];
      j["box"] = Box(seg.bbox);
      j["outline"] = Outline(seg.mask, seg.bbox);
      j["seen"] = true;
    } else {
      // Not segmented in this frame (occluded, out of view): its box as the
      // camera would see it, when in front of the camera.
      const perception::Box3& b = obj.box;
      double x0 = 1e9, y0 = 1e9, x1 = -1e9, y1 = -1e9;
      bool front = true;
      for (int c = 0; c < 8; ++c) {
        Eigen::Vector3d corner = b.center + 0.5 * Eigen::Vector3d((c & 1 ? 1 : -1) * b.size.x(),
                                                                  (c & 2 ? 1 : -1) * b.size.y(),
                                                                  (c & 4 ? 1 : -1) * b.size.z());
        Eigen::Vector3d p = snap.camera_T_support * corner;
        if (p.z() < 0.05) {
          front = false;
          break;
        }
        Eigen::Vector2d uv = k.Project(p);
        x0 = std::min(x0, uv.x());
        y0 = std::min(y0, uv.y());
        x1 = std::max(x1, uv.x());
        y1 = std::max(y1, uv.y());
      }
      cv::Rect r(cv::Point(static_cast<int>(x0), static_cast<int>(y0)),
                 cv::Point(static_cast<int>(x1), static_cast<int>(y1)));
      r &= cv::Rect(0, 0, snap.color.cols, snap.color.rows);
      if (front && r.area() > 0) j["box"] = Box(r);
      j["seen"] = false;
    }
    overlay["objects"].push_back(std::move(j));
  }
  for (size_t s = 0; s < snap.segments.size(); ++s) {
    if (object_of[s] >= 0) continue;  // drawn as its object
    const auto& seg = snap.segments[s];
    overlay["segments"].push_back(
        {{"box", Box(seg.bbox)}, {"outline", Outline(seg.mask, seg.bbox)}});
  }

  std::vector<uchar> jpeg;
  if (!cv::imencode(".jpg", snap.color, jpeg, {cv::IMWRITE_JPEG_QUALITY, 80})) {
    spdlog::warn("live view: cannot JPEG-encode frame {}", snap.step);
    return {};
  }
  const std::string meta = overlay.dump();
  std::string message;
  message.reserve(4 + meta.size() + jpeg.size());
  const uint32_t n = static_cast<uint32_t>(meta.size());
  for (int shift = 24; shift >= 0; shift -= 8)
    message.push_back(static_cast<char>((n >> shift) & 0xff));
  message += meta;
  message.append(reinterpret_cast<const char*>(jpeg.data()), jpeg.size());
  return message;
}

}  // namespace scenekb::daemon
