// Attributes and models of unknown objects (unknown_objects.h, paper §3.2).
#include "scenekb/perception/recognition/unknown_objects.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <mutex>
#include <set>

#include <fmt/format.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "scenekb/perception/recognition/recognizer.h"
#include "scenekb/perception/recognition/training.h"
#include "scenekb/perception/segmentation/hs_histogram.h"

namespace scenekb::perception {
namespace {

double Iou(const cv::Rect& a, const cv::Rect& b) {
  const double inter = (a & b).area();
  if (inter <= 0) return 0;
  return inter / (a.area() + b.area() - inter);
}

Status CheckInput(const Frame& frame, const Segment& segment) {
  if (frame.color.empty() || frame.color.type() != CV_8UC3 || frame.depth.size() != frame.color.size())
    return Status::InvalidArgument(fmt::format("unknown object: frame '{}' is empty or inconsistent", frame.name));
  if (segment.mask.type() != CV_8UC1 || segment.mask.size() != frame.color.size())
    return Status::InvalidArgument(
        fmt::format("unknown object: segment {} has no frame-size CV_8UC1 mask", segment.id));
  if (segment.bbox.area() <= 0 || cv::countNonZero(segment.mask(segment.bbox)) == 0)
    return Status::InvalidArgument(fmt::format("unknown object: segment {} is empty", segment.id));
  return Status::Ok();
}

// The known models (indices into `models`) the shape search tries
// (UnknownObjectConfig::prune): proportions within prune_aspect.
std::vector<int> ShapeCandidates(const UnknownObjectConfig& config, const Segment& segment,
                                 const std::vector<std::shared_ptr<const ObjectModel>>& models) {
  std::vector<int> out;
  const Eigen::Vector3d& ss = segment.box.size;
  const double s_xy = std::max(ss.x(), ss.y());
  const bool use = config.prune && config.prune_aspect > 1 && ss.allFinite() && ss.z() > 0 && s_xy > 0;
  const double aspect = use ? ss.z() / s_xy : 0;
  for (size_t i = 0; i < models.size(); ++i) {
    const Eigen::Vector3d& ms = models[i]->size;
    if (use && ms.allFinite() && ms.minCoeff() > 0) {
      // A view shows between the footprint's smallest side and its diagonal.
      const double hi = ms.z() / std::min(ms.x(), ms.y()), lo = ms.z() / std::hypot(ms.x(), ms.y());
      if (aspect > hi * config.prune_aspect || aspect < lo / config.prune_aspect) continue;
    }
    out.push_back(static_cast<int>(i));
  }
  return out;
}

}  // namespace

std::string ColorNameOfPixels(const cv::Mat& bgr, const cv::Mat& mask) {
  if (bgr.empty() || bgr.type() != CV_8UC3 || mask.size() != bgr.size() || mask.type() != CV_8UC1)
    return "none";
  const cv::Rect box = cv::boundingRect(mask);
  if (box.area() == 0) return "none";
  cv::Mat hsv;
  cv::cvtColor(bgr(box), hsv, cv::COLOR_BGR2HSV_FULL);  // H 0-255 for 0-360 degrees
  const cv::Mat m = mask(box);
  // Chromatic pixels: saturated and lit enough for their hue to mean
  // something. Specular highlights (bright, unsaturated) and deep shadows
  // (dark) are neither chromatic nor used for the hue; shading changes V but
  // hardly H, so the hue is a circular mean over the chromatic pixels.
  std::vector<float> v_all, s_chroma, v_chroma;
  double hx = 0, hy = 0;
  for (int y = 0; y < hsv.rows; ++y) {
    const auto* px = hsv.ptr<cv::Vec3b>(y);
    const auto* mk = m.ptr<uint8_t>(y);
    for (int x = 0; x < hsv.cols; ++x) {
      if (!mk[x]) continue;
      const float h = px[x][0] * (360.0f / 256.0f), sat = px[x][1] / 255.0f, val = px[x][2] / 255.0f;
      v_all.push_back(val);
      if (sat >= 0.28f && val >= 0.18f) {
        const double a = h * M_PI / 180.0;
        hx += sat * std::cos(a);
        hy += sat * std::sin(a);
        s_chroma.push_back(sat);
        v_chroma.push_back(val);
      }
    }
  }
  if (v_all.size() < 20) return "none";
  auto quantile = [](std::vector<float> v, double q) {
    const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())));
    std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
    return v[k];
  };
  const double chroma_fraction =
      static_cast<double>(s_chroma.size()) / static_cast<double>(v_all.size());
  if (chroma_fraction < 0.35) {
    // Achromatic: the lit part (upper V quantile) for white, the median for
    // black (its highlights are few), grey in between.
    if (quantile(v_all, 0.5) < 0.25) return "black";
    if (quantile(v_all, 0.75) > 0.62) return "white";
    return "grey";
  }
  double hue = std::atan2(hy, hx) * 180.0 / M_PI;
  if (hue < 0) hue += 360.0;
  const double sat = quantile(s_chroma, 0.5);
  const double val = quantile(v_chroma, 0.8);  // the lit side: shading darkens, not hue-shifts
  // Hue sectors of the KB's color names (the renderer's palette: red 0°,
  // orange 31°, brown 28° dark, beige 42° pale, yellow 54°, green 130°,
  // blue 229°, purple 284°, pink 330° pale).
  if (hue >= 345 || hue < 15) return (sat < 0.5 && val > 0.75) ? "pink" : "red";
  if (hue < 42) {
    if (sat < 0.4 && val > 0.6) return "beige";
    return val < 0.6 ? "brown" : "orange";
  }
  if (hue < 72) {
    if (sat < 0.45 && val > 0.6) return "beige";
    return val < 0.45 ? "brown" : "yellow";
  }
  if (hue < 190) return "green";
  if (hue < 262) return "blue";
  if (hue < 305) return "purple";
  return "pink";
}

Result<GeometryFit> FitSegmentGeometry(const Frame& frame, const Segment& segment,
                                       const SupportPlane& support,
                                       const GeometryFitConfig& config) {
  if (frame.depth.type() != CV_32FC1 || segment.mask.size() != frame.depth.size() ||
      segment.mask.type() != CV_8UC1)
    return Status::InvalidArgument("geometry fit: depth or mask missing or of the wrong type");
  const cv::Rect box = segment.bbox & cv::Rect(0, 0, frame.depth.cols, frame.depth.rows);
  std::vector<Eigen::Vector3d> pts;
  const int stride = std::max(1, config.stride);
  for (int v = box.y; v < box.y + box.height; v += stride) {
    const auto* mk = segment.mask.ptr<uint8_t>(v);
    const auto* dp = frame.depth.ptr<float>(v);
    for (int u = box.x; u < box.x + box.width; u += stride) {
      if (!mk[u] || !std::isfinite(dp[u]) || dp[u] <= 0) continue;
      const Eigen::Vector3d p = support.support_T_camera * frame.intrinsics.Unproject(u, v, dp[u]);
      if (p.z() >= config.min_height_m) pts.push_back(p);
    }
  }
  if (static_cast<int>(pts.size()) < config.min_points)
    return Status::NotFound(fmt::format("geometry fit: segment {} has {} points above the plane",
                                        segment.id, pts.size()));
  std::vector<double> z;
  z.reserve(pts.size());
  for (const auto& p : pts) z.push_back(p.z());
  std::sort(z.begin(), z.end());
  const double top = z[std::min(z.size() - 1, static_cast<size_t>(0.98 * static_cast<double>(z.size())))];
  std::vector<cv::Point2f> band, all;
  for (const auto& p : pts) {
    all.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()));
    if (p.z() >= top - config.top_band_m && p.z() <= top + config.top_band_m)
      band.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()));
  }
  if (band.size() < 8) return Status::NotFound("geometry fit: no top face");
  // Robust extent (2-98 %) of a point set along its principal axes.
  auto extent = [](const std::vector<cv::Point2f>& p) {
    cv::Mat data(static_cast<int>(p.size()), 2, CV_32F, const_cast<cv::Point2f*>(p.data()));
    cv::PCA pca(data, cv::Mat(), cv::PCA::DATA_AS_ROW);
    double e = 0;
    for (int k = 0; k < 2; ++k) {
      std::vector<float> proj(p.size());
      for (size_t i = 0; i < p.size(); ++i)
        proj[i] = (p[i].x - pca.mean.at<float>(0)) * pca.eigenvectors.at<float>(k, 0) +
                  (p[i].y - pca.mean.at<float>(1)) * pca.eigenvectors.at<float>(k, 1);
      std::sort(proj.begin(), proj.end());
      const size_t n = proj.size();
      e = std::max(e, static_cast<double>(proj[std::min(n - 1, n * 98 / 100)] - proj[n * 2 / 100]));
    }
    return e;
  };
  GeometryFit fit;
  const double whole = extent(all);
  fit.cap_ratio = whole > 0 ? extent(band) / whole : 1.0;
  std::vector<cv::Point2f> hull;
  cv::convexHull(band, hull);
  const cv::RotatedRect rect = cv::minAreaRect(hull);
  const double hull_area = cv::contourArea(hull);
  cv::Point2f circle_center;
  float circle_r = 0;
  cv::minEnclosingCircle(hull, circle_center, circle_r);
  const double circle_area = M_PI * static_cast<double>(circle_r) * circle_r;
  fit.fill = circle_area > 0 ? hull_area / circle_area : 0.0;
  if (fit.cap_ratio < config.sphere_cap_ratio) {
    fit.shape = "sphere";
    fit.size = Eigen::Vector3d(top, top, top);
    cv::Point2f c;
    float r = 0;
    cv::minEnclosingCircle(all, c, r);
    fit.center_xy = {c.x, c.y};
  } else if (fit.fill >= config.round_fill) {
    fit.shape = "cylinder";
    fit.size = Eigen::Vector3d(2.0 * circle_r, 2.0 * circle_r, top);
    fit.center_xy = {circle_center.x, circle_center.y};
  } else {
    fit.shape = "prism";
    double l = rect.size.width, w = rect.size.height;
    double yaw = rect.angle * M_PI / 180.0;
    if (w > l) {
      std::swap(l, w);
      yaw += M_PI / 2;
    }
    fit.size = Eigen::Vector3d(l, w, top);
    fit.yaw_rad = std::remainder(yaw, M_PI);  // a box's yaw is defined modulo 180°
    fit.center_xy = {rect.center.x, rect.center.y};
  }
  return fit;
}

UnknownObjectConfig UnknownObjectConfig::Ground() {
  UnknownObjectConfig c;
  c.recognition_threshold = 0.8;
  return c;
}
UnknownObjectConfig UnknownObjectConfig::Tabletop() {
  UnknownObjectConfig c;
  c.recognition_threshold = 0.9;
  return c;
}

struct UnknownObjectReasoner::ShapeMatcherCache {
  std::mutex mutex;
  std::shared_ptr<const Recognizer> recognizer;
  std::vector<const ObjectModel*> models;                 // the key
  std::vector<std::shared_ptr<const ObjectModel>> keep;  // keeps the key's models alive
};

UnknownObjectReasoner::UnknownObjectReasoner(UnknownObjectConfig config)
    : config_(std::move(config)), cache_(std::make_shared<ShapeMatcherCache>()) {}

std::vector<int> UnknownObjectReasoner::UnexplainedSegments(
    const SegmentationResult& segmentation, const std::vector<Detection>& detections) const {
  std::vector<int> out;
  for (const Segment& s : segmentation.segments) {
    bool explained = false;
    for (const Detection& d : detections) {
      if (d.source == DetectionSource::kSegmentation) continue;
      if (d.source == DetectionSource::kLinemod && !config_.unverified_explains) continue;
      if (d.segment_id == s.id) {
        explained = true;
        break;
      }
      if (s.bbox.area() > 0 &&
          (d.bbox & s.bbox).area() >= config_.explained_iou * s.bbox.area()) {
        explained = true;
        break;
      }
    }
    if (!explained) out.push_back(s.id);
  }
  return out;
}

Result<LearnedObject> UnknownObjectReasoner::Reason(const Frame& frame, const Segment& segment,
                                                    const ModelLibrary& library,
                                                    const SupportPlane* support) const {
  if (Status s = CheckInput(frame, segment); !s.ok()) return s;
  LearnedObject out;
  out.model.shape = "none";
  out.model.color = "none";
  std::vector<std::shared_ptr<const ObjectModel>> known;
  for (const auto& m : library.models())
    if (!m->learned) known.push_back(m);

  // Shape: the known templates most similar on this segment.
  if (!known.empty()) {
    std::shared_ptr<const Recognizer> matcher;
    {
      std::vector<const ObjectModel*> key;
      for (const auto& m : known) key.push_back(m.get());
      std::lock_guard<std::mutex> lock(cache_->mutex);
      if (!cache_->recognizer || cache_->models != key) {
        RecognizerConfig rc;
        rc.linemod = config_.linemod;
        rc.depth_band = 0;  // any scale: a small box may look like a far big one
        auto fresh = std::make_shared<Recognizer>(rc);
        // Models with another pyramid layout are skipped (they cannot be compared).
        (void)fresh->SetModels(known);
        cache_->recognizer = std::move(fresh);
        cache_->models = std::move(key);
        cache_->keep = known;  // the raw pointers in `models` stay valid
      }
      matcher = cache_->recognizer;
    }
    const Recognizer& recognizer = *matcher;
    const double threshold = config_.recognition_threshold * config_.shape_factor;
    // Scales that bring the segment to the size of the known templates.
    const double seg_size = std::sqrt(static_cast<double>(segment.bbox.area()));
    const std::vector<int> candidates = ShapeCandidates(config_, segment, recognizer.models());
    std::set<int> steps;
    const double log_step = std::log(std::max(1.01, config_.scale_step));
    for (int c : candidates) {
      for (const ModelView& v : recognizer.models()[static_cast<size_t>(c)]->views) {
        const double s = std::sqrt(static_cast<double>(v.width()) * v.height()) / seg_size;
        if (s < 1.0 / config_.max_scale || s > config_.max_scale) continue;
        steps.insert(static_cast<int>(std::lround(std::log(s) / log_step)));
      }
    }
    const int margin = std::max(segment.bbox.width, segment.bbox.height) / 4 + 8;
    const cv::Rect roi = cv::Rect(segment.bbox.x - margin, segment.bbox.y - margin,
                                  segment.bbox.width + 2 * margin, segment.bbox.height + 2 * margin) &
                         cv::Rect(0, 0, frame.color.cols, frame.color.rows);
    for (int k : steps) {
      const double s = std::exp(k * log_step);
      Frame scaled;
      const cv::Size size(std::max(8, static_cast<int>(std::lround(roi.width * s))),
                          std::max(8, static_cast<int>(std::lround(roi.height * s))));
      cv::resize(frame.color(roi), scaled.color, size, 0, 0, s < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
      cv::Mat depth_m;
      if (frame.depth.type() == CV_16UC1) {
        frame.depth(roi).convertTo(depth_m, CV_32F, 0.001);
      } else {
        depth_m = frame.depth(roi);
      }
      cv::resize(depth_m, scaled.depth, size, 0, 0, cv::INTER_NEAREST);
      scaled.depth /= s;  // as if nearer when larger
      // Room for linemod's 8-cell border around templates of the segment's size.
      const int pad = 40;
      cv::copyMakeBorder(scaled.color, scaled.color, pad, pad, pad, pad, cv::BORDER_REPLICATE);
      cv::copyMakeBorder(scaled.depth, scaled.depth, pad, pad, pad, pad, cv::BORDER_REPLICATE);
      const cv::Size padded = scaled.color.size();
      const cv::Rect seg_box(pad + static_cast<int>(std::lround((segment.bbox.x - roi.x) * s)),
                             pad + static_cast<int>(std::lround((segment.bbox.y - roi.y) * s)),
                             static_cast<int>(std::lround(segment.bbox.width * s)),
                             static_cast<int>(std::lround(segment.bbox.height * s)));
      Result<std::vector<RawMatch>> matches =
          recognizer.Match(scaled, cv::Rect(0, 0, padded.width, padded.height), threshold, 0,
                           candidates, seg_box.size());
      if (!matches.ok()) return matches.status();
      for (const RawMatch& m : *matches) {  // best first
        if (Iou(m.box, seg_box) < config_.shape_min_iou) continue;
        if (m.similarity > out.shape_similarity) {
          const ObjectModel& model = *recognizer.models()[static_cast<size_t>(m.model)];
          out.shape_model = model.name;
          out.shape_similarity = m.similarity;
          out.model.shape = model.shape.empty() ? "none" : model.shape;
        }
        break;
      }
    }
  }

  // Color: the best H-S correlation among the known models.
  out.model.hs_hist = segment.hs_hist.empty() ? ComputeHsHistogram(frame.color, segment.mask)
                                              : segment.hs_hist;
  double best = config_.color_threshold;
  for (const auto& m : known) {
    if (m->hs_hist.empty() || m->color.empty() || m->color == "none") continue;
    const double c = CompareHsHistograms(out.model.hs_hist, m->hs_hist);
    if (c > best) {
      best = c;
      out.color_model = m->name;
      out.color_correlation = c;
      out.model.color = m->color;
    }
  }
  if (support) {
    if (auto fit = FitSegmentGeometry(frame, segment, *support, config_.geometry); fit.ok()) {
      out.geometry = *fit;
      if (out.model.shape == "none" && config_.shape_from_geometry) out.model.shape = fit->shape;
    }
  }
  // No known model similar enough in color: the name of the segment's own
  // pixels (the similarity rule above stays first).
  if (out.model.color == "none" && config_.color_from_pixels) {
    out.model.color = ColorNameOfPixels(frame.color, segment.mask);
  }
  out.model.size = segment.box.size;
  return out;
}

Result<LearnedObject> UnknownObjectReasoner::Learn(const Frame& frame, const Segment& segment,
                                                   ModelLibrary& library) const {
  Result<LearnedObject> reasoned = Reason(frame, segment, library);
  if (!reasoned.ok()) return reasoned.status();
  return Learn(frame, segment, library, *reasoned);
}

Result<LearnedObject> UnknownObjectReasoner::Learn(const Frame& frame, const Segment& segment,
                                                   ModelLibrary& library,
                                                   const LearnedObject& reasoned) const {
  if (Status s = CheckInput(frame, segment); !s.ok()) return s;
  LearnedObject out = reasoned;
  ObjectModel& m = out.model;
  if (m.shape.empty()) m.shape = "none";
  if (m.color.empty()) m.color = "none";
  m.hs_hist = segment.hs_hist.empty() ? ComputeHsHistogram(frame.color, segment.mask) : segment.hs_hist;
  m.size = segment.box.size;
  m.views.clear();
  m.name = library.NextName(config_.name_prefix);
  m.type = m.name;
  m.material = "none";
  m.learned = true;
  m.origin = "segment";
  m.pyramid_levels = config_.linemod.pyramid_levels();
  Status last = Status::NotFound("no scales configured");
  for (double s : config_.scales) {
    Result<ModelView> v = ExtractModelView(frame.color, frame.depth, segment.mask, config_.linemod, s);
    if (v.ok()) {
      m.views.push_back(std::move(v).value());
    } else {
      last = v.status();
      if (!last.IsNotFound()) return last;
    }
  }
  if (m.views.empty())
    return Status::NotFound(fmt::format("unknown object: segment {}: {}", segment.id, last.message()));
  if (Status s = library.Add(m); !s.ok()) return s;
  return out;
}

}  // namespace scenekb::perception
