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
                                                    const ModelLibrary& library) const {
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
