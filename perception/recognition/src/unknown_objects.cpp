// Attributes and models of unknown objects (unknown_objects.h, paper §3.2).
#include "scenekb/perception/recognition/unknown_objects.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <mutex>
#include <numeric>
#include <unordered_map>
#include <set>

#include <fmt/format.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "linemod_internal.h"
#include "scenekb/perception/recognition/recognizer.h"
#include "scenekb/perception/recognition/training.h"
#include "scenekb/perception/segmentation/hs_histogram.h"

namespace scenekb::perception {
namespace li = linemod_internal;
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

Status Stopped() { return Status::Unavailable("unknown object: reasoning stopped"); }

// The part of the frame the shape search resamples: the segment's box and
// a quarter of its size around it.
cv::Rect ShapeRoi(const Frame& frame, const Segment& segment) {
  const int margin = std::max(segment.bbox.width, segment.bbox.height) / 4 + 8;
  return cv::Rect(segment.bbox.x - margin, segment.bbox.y - margin,
                  segment.bbox.width + 2 * margin, segment.bbox.height + 2 * margin) &
         cv::Rect(0, 0, frame.color.cols, frame.color.rows);
}

// `roi` of the frame resampled by `s` (depth as if nearer when larger), with
// a border for linemod; `seg_box` gets the segment's box in it.
Frame ScaledCrop(const Frame& frame, const Segment& segment, const cv::Rect& roi, double s,
                 cv::Rect* seg_box) {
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
  *seg_box = cv::Rect(pad + static_cast<int>(std::lround((segment.bbox.x - roi.x) * s)),
                      pad + static_cast<int>(std::lround((segment.bbox.y - roi.y) * s)),
                      static_cast<int>(std::lround(segment.bbox.width * s)),
                      static_cast<int>(std::lround(segment.bbox.height * s)));
  return scaled;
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

namespace {

// The known models as the reference's matcher (a Recognizer over them)
// holds them, so the pruned search orders equal matches as it does: the
// models it accepts (same pyramid levels), classes `<model>#<depth band>` in
// its creation order, template ids in view order within a class.
struct ShapeIndex {
  struct Class {
    std::string id;
    int model = 0;
    cv::Size max_size{0, 0}, min_size{1 << 20, 1 << 20};
    std::vector<int> views;  // template id -> view index
    std::vector<cv::Size> sizes;  // template id -> its view's box
    // template id -> its coarsest level packed (li::PackCoarse; count 0:
    // could not be packed, read from the view's templates).
    std::vector<li::PackedCoarse> coarse;
    // template id -> its finest level packed (PackCoarse of that level with
    // T[0]; count 0: not packed), read when it is refined.
    std::vector<li::PackedCoarse> finest;
  };
  std::vector<std::shared_ptr<const ObjectModel>> models;
  // The distinct boxes of the models' views (they set the scales).
  std::vector<cv::Size> view_sizes;
  // The coarsest and finest levels' features in one buffer each, in class
  // and template order: at 1,000 models a search tries about 100,000
  // templates and refines tens of thousands, and reading their features
  // from each view's heap-scattered vectors cost more than scoring them
  // (4 bytes a feature, about 1 KB a view for both: 56 MB more peak RSS in
  // pipeline_step_bench --distractors 1000, README).
  std::vector<uint32_t> coarse_words, finest_words;
  std::vector<Class> classes;
  std::unordered_map<std::string, int> class_of;  // id -> index into classes
  cv::Ptr<cv::linemod::Detector> detector;  // its modalities quantize (const use only)
};

// The recognizer's scale bands (recognizer.cpp's BandOf): log-spaced by
// 1.12; views without a depth share one band.
int DepthBand(double depth_m) {
  if (!(depth_m > 0)) return -1000;
  return static_cast<int>(std::floor(std::log(depth_m) / std::log(1.12)));
}

std::shared_ptr<const ShapeIndex> MakeShapeIndex(
    const std::vector<std::shared_ptr<const ObjectModel>>& known, const LinemodParams& params) {
  auto ix = std::make_shared<ShapeIndex>();
  ix->detector = li::MakeDetector(params);
  std::unordered_map<std::string, int>& index = ix->class_of;
  for (const auto& m : known) {
    if (m->pyramid_levels != params.pyramid_levels()) continue;
    const int model = static_cast<int>(ix->models.size());
    ix->models.push_back(m);
    for (size_t v = 0; v < m->views.size(); ++v) {
      const ModelView& view = m->views[v];
      if (!li::CheckTemplates(view.templates, m->pyramid_levels).empty()) continue;
      const std::string id = fmt::format("{}#{}", model, DepthBand(view.depth_m));
      auto [it, inserted] = index.emplace(id, static_cast<int>(ix->classes.size()));
      if (inserted) {
        ix->classes.push_back({});
        ix->classes.back().id = id;
        ix->classes.back().model = model;
      }
      ShapeIndex::Class& c = ix->classes[static_cast<size_t>(it->second)];
      c.views.push_back(static_cast<int>(v));
      c.sizes.emplace_back(view.width(), view.height());
      // Offsets into coarse_words for now (pointers once it is filled).
      li::PackedCoarse packed;
      const size_t first = ix->coarse_words.size();
      if (li::PackCoarse(view.templates, params.T, &ix->coarse_words)) {
        const cv::linemod::Template& top = view.templates[view.templates.size() - li::kNumModalities];
        packed.width = top.width;
        packed.height = top.height;
        packed.count = static_cast<int>(ix->coarse_words.size() - first);
        packed.features = reinterpret_cast<const uint32_t*>(first);
      }
      c.coarse.push_back(packed);
      li::PackedCoarse fine;
      const size_t fine_first = ix->finest_words.size();
      const std::vector<cv::linemod::Template> level0(view.templates.begin(),
                                                      view.templates.begin() + li::kNumModalities);
      if (params.pyramid_levels() > 1 && li::PackCoarse(level0, {params.T[0]}, &ix->finest_words)) {
        fine.width = level0[0].width;
        fine.height = level0[0].height;
        fine.count = static_cast<int>(ix->finest_words.size() - fine_first);
        fine.features = reinterpret_cast<const uint32_t*>(fine_first);
      }
      c.finest.push_back(fine);
      c.max_size.width = std::max(c.max_size.width, view.width());
      c.max_size.height = std::max(c.max_size.height, view.height());
      c.min_size.width = std::min(c.min_size.width, view.width());
      c.min_size.height = std::min(c.min_size.height, view.height());
    }
  }
  ix->coarse_words.shrink_to_fit();  // before the pointers into them are set
  ix->finest_words.shrink_to_fit();
  std::set<std::pair<int, int>> sizes;
  for (const auto& m : ix->models)
    for (const ModelView& v : m->views) sizes.emplace(v.width(), v.height());
  for (const auto& [w, h] : sizes) ix->view_sizes.emplace_back(w, h);
  for (ShapeIndex::Class& c : ix->classes) {
    for (li::PackedCoarse& p : c.coarse)
      if (p.count > 0) p.features = ix->coarse_words.data() + reinterpret_cast<size_t>(p.features);
    for (li::PackedCoarse& p : c.finest)
      if (p.count > 0) p.features = ix->finest_words.data() + reinterpret_cast<size_t>(p.features);
  }
  return ix;
}

// Top-left positions (of a w x h box) whose IoU with `target` can reach
// `min_iou`: a superset (each side's overlap bounded by the other side's
// full overlap); empty when no position can.
cv::Rect CoveringPositions(cv::Size box, const cv::Rect& target, double min_iou) {
  const double a = static_cast<double>(box.area()), b = target.area();
  const double iw = std::min(box.width, target.width), ih = std::min(box.height, target.height);
  if (a <= 0 || b <= 0 || iw * ih < min_iou * (a + b - iw * ih)) return {};
  const double inter = min_iou * (a + b) / (1 + min_iou);  // IoU >= t  <=>  inter >= t(a+b)/(1+t)
  const double ix = inter / ih, iy = inter / iw;            // least overlap along x, along y
  const int x0 = static_cast<int>(std::floor(target.x + ix - box.width)) - 1;
  const int x1 = static_cast<int>(std::ceil(target.x + target.width - ix)) + 1;
  const int y0 = static_cast<int>(std::floor(target.y + iy - box.height)) - 1;
  const int y1 = static_cast<int>(std::ceil(target.y + target.height - iy)) + 1;
  if (x1 < x0 || y1 < y0) return {};
  return {x0, y0, x1 - x0 + 1, y1 - y0 + 1};
}

}  // namespace

struct UnknownObjectReasoner::ShapeMatcherCache {
  std::mutex mutex;
  std::shared_ptr<const Recognizer> recognizer;
  std::vector<const ObjectModel*> models;                 // the key
  std::vector<std::shared_ptr<const ObjectModel>> keep;  // keeps the key's models alive
  std::shared_ptr<const ShapeIndex> index;               // the pruned search's
  std::vector<const ObjectModel*> index_models;          // its key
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
  return Reason(frame, segment, library.models(), support);
}

Result<LearnedObject> UnknownObjectReasoner::Reason(
    const Frame& frame, const Segment& segment,
    const std::vector<std::shared_ptr<const ObjectModel>>& models,
    const SupportPlane* support, const std::atomic<bool>* stop) const {
  if (Status s = CheckInput(frame, segment); !s.ok()) return s;
  LearnedObject out;
  out.model.shape = "none";
  out.model.color = "none";
  std::vector<std::shared_ptr<const ObjectModel>> known;
  for (const auto& m : models)
    if (m && !m->learned) known.push_back(m);

  // Shape: the known templates most similar on this segment.
  if (!known.empty()) {
    Status st = config_.prune ? ShapeSearchPruned(frame, segment, known, stop, &out)
                              : ShapeSearch(frame, segment, known, stop, &out);
    if (!st.ok()) return st;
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

// The reference search (UnknownObjectConfig::prune off): the segment
// resampled at every scale a known template needs, each matched by
// cv::linemod against every known model's templates of about that size.
Status UnknownObjectReasoner::ShapeSearch(const Frame& frame, const Segment& segment,
                                          const std::vector<std::shared_ptr<const ObjectModel>>& known,
                                          const std::atomic<bool>* stop, LearnedObject* out) const {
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
  std::vector<int> candidates(recognizer.models().size());
  std::iota(candidates.begin(), candidates.end(), 0);
  std::set<int> steps;
  const double log_step = std::log(std::max(1.01, config_.scale_step));
  for (int c : candidates) {
    for (const ModelView& v : recognizer.models()[static_cast<size_t>(c)]->views) {
      const double s = std::sqrt(static_cast<double>(v.width()) * v.height()) / seg_size;
      if (s < 1.0 / config_.max_scale || s > config_.max_scale) continue;
      steps.insert(static_cast<int>(std::lround(std::log(s) / log_step)));
    }
  }
  const cv::Rect roi = ShapeRoi(frame, segment);
  for (int k : steps) {
    if (stop && stop->load(std::memory_order_relaxed)) return Stopped();
    const double s = std::exp(k * log_step);
    cv::Rect seg_box;
    const Frame scaled = ScaledCrop(frame, segment, roi, s, &seg_box);
    const cv::Size padded = scaled.color.size();
    Result<std::vector<RawMatch>> matches =
        recognizer.Match(scaled, cv::Rect(0, 0, padded.width, padded.height), threshold, 0,
                         candidates, seg_box.size());
    if (!matches.ok()) return matches.status();
    for (const RawMatch& m : *matches) {  // best first
      if (Iou(m.box, seg_box) < config_.shape_min_iou) continue;
      if (m.similarity > out->shape_similarity) {
        const ObjectModel& model = *recognizer.models()[static_cast<size_t>(m.model)];
        out->shape_model = model.name;
        out->shape_similarity = m.similarity;
        out->model.shape = model.shape.empty() ? "none" : model.shape;
      }
      break;
    }
  }
  return Status::Ok();
}

// The pruned search (UnknownObjectConfig::prune): the reference's scales,
// regions and quantization (each scale's region quantized on its own, as
// cv::linemod::Detector::match does), scored with li::MatchPyramid's two
// steps (the same matches, recognizer_test's
// DirectScoringEqualsLinemodMatchOnUnmaskedRegion) and only where a match
// can count: templates and positions that can cover the segment; refinement
// only for templates whose coarse score is near the best one, and of their
// positions only those that can reach the best match so far. Equal matches
// are ordered as the reference orders them.
Status UnknownObjectReasoner::ShapeSearchPruned(
    const Frame& frame, const Segment& segment,
    const std::vector<std::shared_ptr<const ObjectModel>>& known, const std::atomic<bool>* stop,
    LearnedObject* out) const {
  std::shared_ptr<const ShapeIndex> index;
  {
    std::vector<const ObjectModel*> key;
    for (const auto& m : known) key.push_back(m.get());
    std::lock_guard<std::mutex> lock(cache_->mutex);
    if (!cache_->index || cache_->index_models != key) {
      cache_->index = MakeShapeIndex(known, config_.linemod);
      cache_->index_models = std::move(key);
    }
    index = cache_->index;
  }
  const ShapeIndex& ix = *index;
  const LinemodParams& lp = config_.linemod;
  const std::vector<int>& T = lp.T;
  const int border = li::RegionBorder(lp);
  const double threshold = config_.recognition_threshold * config_.shape_factor;
  const float threshold_pct = static_cast<float>(threshold * 100.0);
  const double size_ratio = RecognizerConfig().size_ratio;  // the reference's matcher's
  const double seg_size = std::sqrt(static_cast<double>(segment.bbox.area()));
  std::set<int> steps;
  const double log_step = std::log(std::max(1.01, config_.scale_step));
  for (const cv::Size& v : ix.view_sizes) {  // as the reference, from every view's box
    const double s = std::sqrt(static_cast<double>(v.width) * v.height) / seg_size;
    if (s < 1.0 / config_.max_scale || s > config_.max_scale) continue;
    steps.insert(static_cast<int>(std::lround(std::log(s) / log_step)));
  }
  const cv::Rect roi = ShapeRoi(frame, segment);

  struct Scale {
    cv::Rect seg_box;  // in the scaled image
    cv::Rect region;   // matched (scaled image coordinates)
    li::RegionSpread spread;
  };
  // A template that can give a covering match at a scale: its coarse
  // candidates (stored[first, first + count)) and the best of their
  // similarities (percent).
  struct Work {
    size_t scale;
    int cls, tid;
    float coarse;
    size_t first, count;
  };
  std::vector<Scale> scales;
  struct ScaleTry {
    size_t scale;
    int cls, tid;
    cv::Rect near;
  };
  std::vector<ScaleTry> all_tries;
  for (int k : steps) {
    if (stop && stop->load(std::memory_order_relaxed)) return Stopped();
    const double s = std::exp(k * log_step);
    Scale sc;
    const Frame scaled = ScaledCrop(frame, segment, roi, s, &sc.seg_box);
    const cv::Size object = sc.seg_box.size();
    // The reference's class selection (Recognizer::Match: any depth, the
    // size_ratio rule on the segment's box).
    std::vector<int> classes;
    cv::Size need(0, 0);
    for (size_t i = 0; i < ix.classes.size(); ++i) {
      const ShapeIndex::Class& c = ix.classes[i];
      if (object.area() > 0 && size_ratio > 1) {
        const bool too_small = c.max_size.width * size_ratio < object.width &&
                               c.max_size.height * size_ratio < object.height;
        const bool too_large = c.min_size.width > object.width * size_ratio ||
                               c.min_size.height > object.height * size_ratio;
        if (too_small || too_large) continue;
      }
      classes.push_back(static_cast<int>(i));
      need.width = std::max(need.width, c.max_size.width + 2 * border);
      need.height = std::max(need.height, c.max_size.height + 2 * border);
    }
    if (classes.empty()) continue;
    Result<li::LinemodImage> image = li::PrepareImage(scaled.color, scaled.depth, lp);
    if (!image.ok()) return image.status();
    const cv::Rect want(0, 0, scaled.color.cols, scaled.color.rows);
    sc.region = li::FitRegion(want, need, image->color.size(), li::RegionAlignment(lp), 1 << (lp.pyramid_levels() - 1));
    // The templates that can give a covering match, and where.
    struct Try {
      int cls, tid;
      cv::Rect near;
    };
    std::vector<Try> tries;
    for (int ci : classes) {
      const ShapeIndex::Class& c = ix.classes[static_cast<size_t>(ci)];
      if (c.max_size.width + 2 * border > sc.region.width ||
          c.max_size.height + 2 * border > sc.region.height)
        continue;  // does not fit: the reference does not try the class
      for (size_t t = 0; t < c.views.size(); ++t) {
        const cv::Rect covering = CoveringPositions(c.sizes[t], sc.seg_box, config_.shape_min_iou);
        if (covering.area() <= 0) continue;
        // Region coordinates, one pixel before the reported position (where
        // MatchPyramid scores it).
        tries.push_back({ci, static_cast<int>(t), covering - sc.region.tl() - cv::Point(1, 1)});
      }
    }
    if (tries.empty()) continue;
    const std::vector<cv::Mat> crop = li::Sources(*image, sc.region);
    const li::LinemodImage own{crop[0], crop[1], sc.region.size()};
    const cv::Rect whole(0, 0, sc.region.width, sc.region.height);
    li::FrameQuantization q(*ix.detector, own, cv::Mat(), {whole});
    if (Status st = q.Ensure({whole}); !st.ok()) return st;
    Result<li::RegionSpread> spread = li::SpreadRegion(q, whole, T);
    if (!spread.ok()) return spread.status();
    sc.spread = std::move(spread).value();
    for (const Try& tr : tries) all_tries.push_back({scales.size(), tr.cls, tr.tid, tr.near});
    scales.push_back(std::move(sc));
  }
  if (all_tries.empty()) return Status::Ok();
  // Coarse: each template's coarsest-level candidates above `t` (percent)
  // whose refinement window (16 x 16 cells of T[0]) can reach a covering
  // position; every `stride`-th template.
  std::vector<li::CoarseCandidate> stored;
  auto coarse_pass = [&](float t, size_t stride, std::vector<Work>* out_work) -> Status {
    out_work->clear();
    stored.clear();
    for (size_t i = 0; i < all_tries.size(); i += stride) {
      if ((i / stride) % 1024 == 1023 && stop && stop->load(std::memory_order_relaxed)) return Stopped();
      const ScaleTry& tr = all_tries[i];
      const ShapeIndex::Class& c = ix.classes[static_cast<size_t>(tr.cls)];
      const ModelView& v = ix.models[static_cast<size_t>(c.model)]->views[static_cast<size_t>(c.views[static_cast<size_t>(tr.tid)])];
      const size_t first = stored.size();
      const li::PackedCoarse& packed = c.coarse[static_cast<size_t>(tr.tid)];
      const li::PackedCoarse& finest = c.finest[static_cast<size_t>(tr.tid)];
      li::CoarseCandidates(scales[tr.scale].spread, T, v.templates, t, &stored, &tr.near,
                           packed.count > 0 ? &packed : nullptr, finest.count > 0 ? &finest : nullptr);
      if (stored.size() == first) continue;
      float best = -1;
      for (size_t k = first; k < stored.size(); ++k) best = std::max(best, stored[k].similarity);
      out_work->push_back({tr.scale, tr.cls, tr.tid, best, first, stored.size() - first});
    }
    // Best coarse score first.
    std::stable_sort(out_work->begin(), out_work->end(),
                     [](const Work& a, const Work& b) { return a.coarse > b.coarse; });
    return Status::Ok();
  };
  // Fine, best coarse score first: a template's refined similarity does not
  // exceed its coarse one by more than prune_coarse_slack, so once a
  // covering match is above a template's coarse score plus the slack,
  // neither it nor any after it can beat (or equal) that match.
  const float slack = static_cast<float>(config_.prune_coarse_slack * 100.0);
  // Linemod keeps a coarse candidate above (100 + t) / 2 percent for
  // threshold t, so t = 2 (best - slack) - 100 drops those whose refinement
  // cannot reach `best`.
  auto coarse_threshold = [&](float best) { return std::max(threshold_pct, 2 * (best - slack) - 100); };
  // The refinement of `todo`, bounded by the best covering match so far
  // (`best`, from the scale `best_scale`) or not; its matches appended per
  // scale. The answer is the earliest scale's of equal matches, so a later
  // scale has to beat the best, an earlier one (or its own) only equal it;
  // no similarity is above 100 %.
  std::vector<std::vector<cv::linemod::Match>> per_scale(scales.size());
  std::vector<li::PyramidMatch> found;
  auto refine = [&](const std::vector<Work>& todo, bool bounded, float* best, size_t* best_scale) -> Status {
    float& best_fine = *best;
    size_t done = 0;
    for (const Work& w : todo) {
      if (bounded && w.coarse + slack < best_fine) break;
      const bool later = bounded && best_fine >= 0 && w.scale > *best_scale;
      if (later && std::min(w.coarse + slack, 100.0f) <= best_fine) continue;
      if (++done % 64 == 0 && stop && stop->load(std::memory_order_relaxed)) return Stopped();
      const ShapeIndex::Class& c = ix.classes[static_cast<size_t>(w.cls)];
      const ModelView& v = ix.models[static_cast<size_t>(c.model)]->views[static_cast<size_t>(c.views[static_cast<size_t>(w.tid)])];
      const Scale& sc = scales[w.scale];
      // Of the refined matches only those that can equal (or beat) the best
      // so far are needed.
      const float t = bounded ? coarse_threshold(best_fine) : threshold_pct;
      const float keep = !bounded ? t : later ? std::nextafter(best_fine, 1000.0f) : best_fine;
      found.clear();
      const li::PackedCoarse& finest = c.finest[static_cast<size_t>(w.tid)];
      const li::PackedCoarse& packed = c.coarse[static_cast<size_t>(w.tid)];
      li::RefineCandidates(sc.spread, T, v.templates, t, keep, stored.data() + w.first, w.count, &found,
                           finest.count > 0 ? &finest : nullptr, packed.count > 0 ? &packed : nullptr);
      for (const li::PyramidMatch& m : found) {
        per_scale[w.scale].emplace_back(m.x, m.y, m.similarity, c.id, w.tid);
        const cv::Size size = c.sizes[static_cast<size_t>(w.tid)];
        const cv::Rect box(m.x + sc.region.x, m.y + sc.region.y, size.width, size.height);
        const bool better = m.similarity > best_fine || (m.similarity == best_fine && w.scale < *best_scale);
        if (better && Iou(box, sc.seg_box) >= config_.shape_min_iou && m.x >= 0 && m.y >= 0 &&
            m.x + size.width <= sc.region.width && m.y + size.height <= sc.region.height) {
          best_fine = m.similarity;
          *best_scale = w.scale;
        }
      }
    }
    return Status::Ok();
  };
  // Per scale (in the reference's order) its best covering match, the first
  // of equal ones as the reference orders them; the answer is the best of
  // those, the first scale's of equal ones. Its similarity (percent) and
  // scale.
  auto select = [&](LearnedObject* o, size_t* chosen_scale) {
    float chosen = -1;
    for (size_t k = 0; k < scales.size(); ++k) {
      std::vector<cv::linemod::Match>& matches = per_scale[k];
      if (matches.empty()) continue;
      li::DedupMatches(&matches);
      std::vector<std::pair<RawMatch, float>> raw;
      const cv::Rect& region = scales[k].region;
      for (const cv::linemod::Match& m : matches) {
        auto it = ix.class_of.find(m.class_id);
        if (it == ix.class_of.end()) continue;
        const ShapeIndex::Class& c = ix.classes[static_cast<size_t>(it->second)];
        const cv::Size size = c.sizes[static_cast<size_t>(m.template_id)];
        const cv::Rect local(m.x, m.y, size.width, size.height);
        if (local.x < 0 || local.y < 0 || local.x + local.width > region.width ||
            local.y + local.height > region.height)
          continue;  // as the recognizer's AppendMatch
        RawMatch r;
        r.model = c.model;
        r.view = c.views[static_cast<size_t>(m.template_id)];
        r.similarity = std::clamp(m.similarity / 100.0, 0.0, 1.0);
        r.box = local + region.tl();
        raw.emplace_back(r, m.similarity);
      }
      std::stable_sort(raw.begin(), raw.end(),
                       [](const auto& a, const auto& b) { return a.first.similarity > b.first.similarity; });
      for (const auto& [m, pct] : raw) {  // best first
        if (Iou(m.box, scales[k].seg_box) < config_.shape_min_iou) continue;
        if (m.similarity > o->shape_similarity) {
          const ObjectModel& model = *ix.models[static_cast<size_t>(m.model)];
          o->shape_model = model.name;
          o->shape_similarity = m.similarity;
          o->model.shape = model.shape.empty() ? "none" : model.shape;
          chosen = pct;
          *chosen_scale = k;
        }
        break;
      }
    }
    return chosen;
  };
  // A first bound from every 16th template (a covering match that exists:
  // the best of the others has to reach it), then all templates' coarse
  // candidates that can reach it.
  constexpr size_t kPilotStride = 16;
  std::vector<Work> work;
  float best_fine = -1;
  size_t best_scale = 0;
  if (Status st = coarse_pass(threshold_pct, kPilotStride, &work); !st.ok()) return st;
  if (Status st = refine(work, true, &best_fine, &best_scale); !st.ok()) return st;
  if (Status st = coarse_pass(coarse_threshold(best_fine), 1, &work); !st.ok()) return st;
  if (Status st = refine(work, true, &best_fine, &best_scale); !st.ok()) return st;
  LearnedObject answer = *out;
  size_t chosen_scale = 0;
  const float chosen = select(&answer, &chosen_scale);
  if (chosen < best_fine || (best_fine >= 0 && chosen_scale != best_scale)) {
    // The best covering match found was de-duplicated away (an equal match
    // of the same class and position, a lower template id, another box):
    // the bounds assumed it would be the answer, so search without them.
    for (auto& m : per_scale) m.clear();
    best_fine = -1;
    if (Status st = coarse_pass(threshold_pct, 1, &work); !st.ok()) return st;
    if (Status st = refine(work, false, &best_fine, &best_scale); !st.ok()) return st;
    answer = *out;
    (void)select(&answer, &chosen_scale);
  }
  *out = std::move(answer);
  return Status::Ok();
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
  Result<LearnedObject> made = MakeModel(frame, segment, reasoned);
  if (!made.ok()) return made.status();
  LearnedObject out = std::move(made).value();
  out.model.name = library.NextName(config_.name_prefix);
  out.model.type = out.model.name;
  if (Status s = library.Add(out.model); !s.ok()) return s;
  return out;
}

Result<LearnedObject> UnknownObjectReasoner::MakeModel(const Frame& frame, const Segment& segment,
                                                       const LearnedObject& reasoned) const {
  if (Status s = CheckInput(frame, segment); !s.ok()) return s;
  LearnedObject out = reasoned;
  ObjectModel& m = out.model;
  if (m.shape.empty()) m.shape = "none";
  if (m.color.empty()) m.color = "none";
  m.hs_hist = segment.hs_hist.empty() ? ComputeHsHistogram(frame.color, segment.mask) : segment.hs_hist;
  m.size = segment.box.size;
  m.views.clear();
  m.name.clear();
  m.type.clear();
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
  return out;
}

}  // namespace scenekb::perception
