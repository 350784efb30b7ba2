// LINE-MOD + H-S recognition over a model library (recognizer.h).
#include "scenekb/perception/recognition/recognizer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <iterator>
#include <map>
#include <mutex>
#include <optional>
#include <set>

#include <fmt/format.h>
#include <opencv2/core.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

#include "linemod_internal.h"
#include "scenekb/perception/segmentation/hs_histogram.h"

namespace scenekb::perception {
namespace li = linemod_internal;

namespace {

using Clock = std::chrono::steady_clock;
double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

double Iou(const cv::Rect& a, const cv::Rect& b) {
  const double inter = (a & b).area();
  if (inter <= 0) return 0;
  return inter / (a.area() + b.area() - inter);
}

// Scale bands of views: log-spaced by kBandStep; views without a depth get
// band kNoBand and are always used.
constexpr double kBandStep = 1.12;
constexpr int kNoBand = -1000;
int BandOf(double depth_m) {
  if (!(depth_m > 0)) return kNoBand;
  return static_cast<int>(std::floor(std::log(depth_m) / std::log(kBandStep)));
}

}  // namespace

RecognizerConfig RecognizerConfig::Ground() {
  RecognizerConfig c;
  c.similarity_threshold = 0.8;
  return c;
}
RecognizerConfig RecognizerConfig::Tabletop() {
  RecognizerConfig c;
  c.similarity_threshold = 0.9;
  return c;
}

Status RecognizerConfig::Validate() const {
  if (!(similarity_threshold > 0 && similarity_threshold <= 1))
    return Status::InvalidArgument("recognizer: similarity_threshold must be in (0, 1]");
  if (!(hs_threshold >= -1 && hs_threshold <= 1))
    return Status::InvalidArgument("recognizer: hs_threshold must be in [-1, 1]");
  if (region_margin_px < 0 || mask_dilation_px < 0 || mask_dilation_px > 64)
    return Status::InvalidArgument("recognizer: region_margin_px / mask_dilation_px out of range");
  if (!(occlusion_slack >= 0 && occlusion_slack < 1) ||
      !(min_visible_features > 0 && min_visible_features <= 1))
    return Status::InvalidArgument(
        "recognizer: occlusion_slack must be in [0, 1), min_visible_features in (0, 1]");
  if (local_reach_px < 0 || local_reach_px > 256)
    return Status::InvalidArgument("recognizer: local_reach_px must be in [0, 256]");
  if (!(prune_size_over >= 1) || !(prune_size_under >= 0 && prune_size_under <= 1) ||
      !(prune_size_margin_m >= 0) || !(prune_hs_margin >= 0))
    return Status::InvalidArgument(
        "recognizer: prune_size_over must be >= 1, prune_size_under in [0, 1], margins >= 0");
  if (fallback_models < 0) return Status::InvalidArgument("recognizer: fallback_models must be >= 0");
  if (!(nms_iou >= 0 && nms_iou <= 1)) return Status::InvalidArgument("recognizer: nms_iou not in [0, 1]");
  if (max_models_per_object < 1) return Status::InvalidArgument("recognizer: max_models_per_object < 1");
  if (!(segment_overlap > 0 && segment_overlap <= 1))
    return Status::InvalidArgument("recognizer: segment_overlap must be in (0, 1]");
  return linemod.Validate();
}

namespace {
// cv::linemod::Detector keeps its templates in a protected map by class id
// (filled on first use; InsertModel renames classes without copying them).
struct DetectorAccess : cv::linemod::Detector {
  static auto Map() { return &DetectorAccess::class_templates; }
};
}  // namespace

struct Recognizer::Impl {
  struct ClassInfo {
    std::string id;
    int model = 0;
    int band = kNoBand;
    std::vector<int> views;  // linemod template id -> model view index
    cv::Size max_size;       // largest level-0 template
    cv::Size min_size;       // smallest
    double band_lo = 0, band_hi = 0;  // the band's depths, m (band != kNoBand; Reindex)
  };
  std::vector<std::shared_ptr<const ObjectModel>> models;
  // The modalities (quantization); its templates only on first use of
  // cv::linemod's own search (MatchingDetector).
  cv::Ptr<cv::linemod::Detector> detector;
  mutable std::mutex detector_mutex;
  mutable bool detector_filled = false;  // guarded by detector_mutex
  std::vector<ClassInfo> classes;
  std::map<std::string, int> class_index;
  // Derived from models and classes by Reindex() (SetModels; whatever
  // changes models or classes must call it again):
  std::vector<int> class_rank;                  // per class, its id's rank in string order
  std::vector<std::vector<int>> model_classes;  // per model, its classes (ascending)
  std::map<std::string, int, std::less<>> model_index;  // ObjectModel::name -> index
  std::vector<int> by_name;    // model indices in name order (pruning's fallback rotates so)
  std::vector<int> name_rank;  // per model, its position in by_name
  // Per class, per entry of its views: the view's coarsest level packed
  // for li::MatchPyramid (li::PackCoarse with T), words in coarse_words;
  // count < 0 when it could not be packed. One buffer for the library, read
  // in class order.
  struct Coarse {
    int width = 0, height = 0;
    size_t begin = 0;
    int count = -1;
  };
  std::vector<std::vector<Coarse>> coarse;
  std::vector<uint32_t> coarse_words;
  std::vector<int> T;  // the recognizer's LINE-MOD sampling steps
  size_t templates = 0;

  void Reindex() {
    coarse.assign(classes.size(), {});
    coarse_words.clear();
    for (size_t i = 0; i < classes.size(); ++i) {
      for (int v : classes[i].views)
        coarse[i].push_back(PackView(models[static_cast<size_t>(classes[i].model)]->views[static_cast<size_t>(v)]));
    }
    ReindexTables();
  }
  // A view's coarsest level appended to coarse_words.
  Coarse PackView(const ModelView& view) {
    Coarse c;
    c.begin = coarse_words.size();
    if (!T.empty() && li::PackCoarse(view.templates, T, &coarse_words)) {
      const cv::linemod::Template& top = view.templates[view.templates.size() - 2];
      c.width = top.width;
      c.height = top.height;
      c.count = static_cast<int>(coarse_words.size() - c.begin);
    }
    return c;
  }
  // Everything Reindex derives but the packed levels (`coarse` must have an
  // entry per class and view already): what InsertModel/ExtendModel redo,
  // having packed only the new views.
  void ReindexTables() {
    model_classes.assign(models.size(), {});
    model_index.clear();
    for (size_t m = 0; m < models.size(); ++m)
      model_index[models[m]->name] = static_cast<int>(m);  // the last of a name, as a scan finds
    by_name.resize(models.size());
    for (size_t m = 0; m < models.size(); ++m) by_name[m] = static_cast<int>(m);
    std::stable_sort(by_name.begin(), by_name.end(),
                     [&](int a, int b) { return models[static_cast<size_t>(a)]->name < models[static_cast<size_t>(b)]->name; });
    name_rank.assign(models.size(), 0);
    for (size_t r = 0; r < by_name.size(); ++r) name_rank[static_cast<size_t>(by_name[r])] = static_cast<int>(r);
    for (size_t i = 0; i < classes.size(); ++i) {
      ClassInfo& c = classes[i];
      if (c.model >= 0 && c.model < static_cast<int>(models.size()))
        model_classes[static_cast<size_t>(c.model)].push_back(static_cast<int>(i));
      if (c.band != kNoBand) {
        c.band_lo = std::pow(kBandStep, c.band);
        c.band_hi = c.band_lo * kBandStep;
      }
    }
    class_index.clear();
    for (size_t i = 0; i < classes.size(); ++i) class_index.emplace(classes[i].id, static_cast<int>(i));
    // class_index is ordered by id: its order gives the ranks.
    class_rank.assign(classes.size(), 0);
    int rank = 0;
    for (const auto& [id, index] : class_index) class_rank[static_cast<size_t>(index)] = rank++;
  }

  // The detector with every class's templates, for Detector::match (regions
  // without a frame quantization, Match()), filled on first use: the
  // frame's regions are scored on the models' own templates
  // (li::MatchPyramid), so a recognizer that never needs Detector::match
  // holds no second copy of the library's templates (about 80 MB at 1,000
  // models). Filled from `classes` alone (whatever the detector held before
  // is replaced); once filled, changes of the classes must be made to the
  // detector too. Thread-safe.
  const cv::linemod::Detector& MatchingDetector() const {
    std::lock_guard<std::mutex> lock(detector_mutex);
    if (!detector_filled) {
      (detector.get()->*DetectorAccess::Map()).clear();
      for (const ClassInfo& c : classes)
        for (int v : c.views)
          detector->addSyntheticTemplate(
              models[static_cast<size_t>(c.model)]->views[static_cast<size_t>(v)].templates, c.id);
      detector_filled = true;
    }
    return *detector;
  }

  // Whether class `c` can be tried at depths [lo, hi] (all_depths: any)
  // for an object of image size `object` (empty: any).
  bool Fits(const ClassInfo& c, bool all_depths, double lo, double hi, cv::Size object,
            double size_ratio) const {
    if (!all_depths && c.band != kNoBand && (c.band_hi < lo || c.band_lo > hi)) return false;
    if (object.area() > 0 && size_ratio > 1) {
      const bool too_small = c.max_size.width * size_ratio < object.width &&
                             c.max_size.height * size_ratio < object.height;
      const bool too_large = c.min_size.width > object.width * size_ratio ||
                             c.min_size.height > object.height * size_ratio;
      if (too_small || too_large) return false;
    }
    return true;
  }

  // Classes to try for an object at depth_m (<= 0: all), restricted to
  // models, and (when `object` is not empty) to templates of a size that can
  // explain an object of that image size (`size_ratio` either way).
  std::vector<int> Select(double depth_m, double depth_band, const std::vector<int>& only,
                          cv::Size object = {}, double size_ratio = 0) const {
    std::vector<int> out;
    const bool all_depths = !(depth_m > 0) || depth_band <= 1;
    const double lo = all_depths ? 0 : depth_m / depth_band;
    const double hi = all_depths ? 0 : depth_m * depth_band;
    if (only.empty()) {
      for (size_t i = 0; i < classes.size(); ++i)
        if (Fits(classes[i], all_depths, lo, hi, object, size_ratio)) out.push_back(static_cast<int>(i));
      return out;
    }
    // Only the given models' classes: the cost follows them, not the library.
    for (int m : only) {
      if (m < 0 || m >= static_cast<int>(model_classes.size())) continue;
      for (int i : model_classes[static_cast<size_t>(m)])
        if (Fits(classes[static_cast<size_t>(i)], all_depths, lo, hi, object, size_ratio)) out.push_back(i);
    }
    std::sort(out.begin(), out.end());
    out.erase(std::unique(out.begin(), out.end()), out.end());
    return out;
  }
};

Recognizer::Recognizer(RecognizerConfig config)
    : config_(std::move(config)), impl_(std::make_unique<Impl>()) {
  impl_->detector = li::MakeCachingDetector(config_.linemod);
}
Recognizer::~Recognizer() = default;
Recognizer::Recognizer(Recognizer&&) noexcept = default;
Recognizer& Recognizer::operator=(Recognizer&&) noexcept = default;

const std::vector<std::shared_ptr<const ObjectModel>>& Recognizer::models() const {
  return impl_->models;
}
size_t Recognizer::template_count() const { return impl_->templates; }

std::vector<int> Recognizer::Candidates(const Segment& segment, bool isolated) const {
  const auto& models = impl_->models;
  std::vector<int> out;
  out.reserve(models.size());
  const Eigen::Vector3d ss = segment.box.size;
  const bool has_size = ss.allFinite() && ss.minCoeff() >= 0 && ss.maxCoeff() > 0;
  const double s_h = ss.z(), s_xy = std::max(ss.x(), ss.y());
  const double over = config_.prune_size_over, under = config_.prune_size_under;
  const double margin = config_.prune_size_margin_m;
  const double hs_min = config_.hs_threshold - config_.prune_hs_margin;
  for (size_t i = 0; i < models.size(); ++i) {
    const ObjectModel& m = *models[i];
    if (config_.prune) {
      const Eigen::Vector3d& ms = m.size;
      if (has_size && ms.allFinite() && ms.minCoeff() > 0) {
        const double m_h = ms.z(), m_xy = std::hypot(ms.x(), ms.y());
        const double m_min = std::min(ms.x(), ms.y());
        if (s_h > over * m_h + margin || s_xy > over * m_xy + margin) continue;
        if (isolated && (s_h < under * m_h - margin || s_xy < under * m_min - margin)) continue;
      }
      if (!segment.hs_hist.empty() && !m.hs_hist.empty() &&
          CompareHsHistograms(segment.hs_hist, m.hs_hist) < hs_min)
        continue;
    }
    out.push_back(static_cast<int>(i));
  }
  return out;
}

Status Recognizer::SetModels(std::vector<std::shared_ptr<const ObjectModel>> models) {
  if (Status s = config_.Validate(); !s.ok()) return s;
  auto impl = std::make_unique<Impl>();
  impl->detector = li::MakeCachingDetector(config_.linemod);
  impl->T = config_.linemod.T;
  std::vector<std::string> skipped;
  for (auto& m : models) {
    if (!m) continue;
    if (m->pyramid_levels != config_.linemod.pyramid_levels()) {
      skipped.push_back(fmt::format("{} ({} pyramid levels, recognizer uses {})", m->name,
                                    m->pyramid_levels, config_.linemod.pyramid_levels()));
      continue;
    }
    const int model_index = static_cast<int>(impl->models.size());
    impl->models.push_back(m);
    for (size_t v = 0; v < m->views.size(); ++v) {
      const ModelView& view = m->views[v];
      if (!li::CheckTemplates(view.templates, m->pyramid_levels).empty()) continue;
      const int band = BandOf(view.depth_m);
      const std::string id = fmt::format("{}#{}", model_index, band);
      auto [it, inserted] = impl->class_index.emplace(id, static_cast<int>(impl->classes.size()));
      if (inserted) impl->classes.push_back({id, model_index, band, {}, {0, 0}, {1 << 20, 1 << 20}});
      Impl::ClassInfo& c = impl->classes[static_cast<size_t>(it->second)];
      c.views.push_back(static_cast<int>(v));
      c.max_size.width = std::max(c.max_size.width, view.width());
      c.max_size.height = std::max(c.max_size.height, view.height());
      c.min_size.width = std::min(c.min_size.width, view.width());
      c.min_size.height = std::min(c.min_size.height, view.height());
      ++impl->templates;
    }
  }
  impl->Reindex();
  impl_ = std::move(impl);
  if (!skipped.empty()) {
    std::string msg = "recognizer: models skipped:";
    for (const auto& s : skipped) msg += " " + s;
    return Status::InvalidArgument(msg);
  }
  return Status::Ok();
}

Status Recognizer::InsertModel(size_t index, std::shared_ptr<const ObjectModel> model) {
  Impl& im = *impl_;
  if (!model || index > im.models.size())
    return Status::InvalidArgument("recognizer: no model, or its index is past the end");
  if (model->pyramid_levels != config_.linemod.pyramid_levels())
    return Status::InvalidArgument(fmt::format("recognizer: models skipped: {} ({} pyramid levels, recognizer uses {})",
                                               model->name, model->pyramid_levels,
                                               config_.linemod.pyramid_levels()));
  // The detector holds templates only once it was filled (MatchingDetector);
  // then it is changed with the classes, else it is filled from them later.
  std::lock_guard<std::mutex> lock(im.detector_mutex);
  const bool filled = im.detector_filled;
  // The models from `index` on move up by one, and so do their class ids
  // (highest first, so no new id meets an old one).
  auto& map = (*im.detector).*DetectorAccess::Map();
  for (auto c = im.classes.rbegin(); c != im.classes.rend(); ++c) {
    if (c->model < static_cast<int>(index)) continue;
    auto node = filled ? map.extract(c->id) : decltype(map.extract(c->id)){};
    c->id = fmt::format("{}#{}", ++c->model, c->band);
    if (!node.empty()) {
      node.key() = c->id;
      map.insert(std::move(node));
    }
  }
  // Its classes where SetModels puts them: after those of the models before it.
  std::vector<Impl::ClassInfo> fresh;
  for (size_t v = 0; v < model->views.size(); ++v) {
    const ModelView& view = model->views[v];
    if (!li::CheckTemplates(view.templates, model->pyramid_levels).empty()) continue;
    const int band = BandOf(view.depth_m);
    const std::string id = fmt::format("{}#{}", index, band);
    auto c = std::find_if(fresh.begin(), fresh.end(), [&](const Impl::ClassInfo& x) { return x.id == id; });
    if (c == fresh.end()) {
      fresh.push_back({id, static_cast<int>(index), band, {}, {0, 0}, {1 << 20, 1 << 20}});
      c = fresh.end() - 1;
    }
    if (filled) im.detector->addSyntheticTemplate(view.templates, id);
    c->views.push_back(static_cast<int>(v));
    c->max_size.width = std::max(c->max_size.width, view.width());
    c->max_size.height = std::max(c->max_size.height, view.height());
    c->min_size.width = std::min(c->min_size.width, view.width());
    c->min_size.height = std::min(c->min_size.height, view.height());
    ++im.templates;
  }
  const auto at = std::find_if(im.classes.begin(), im.classes.end(),
                               [&](const Impl::ClassInfo& c) { return c.model > static_cast<int>(index); });
  // Only the new views are packed (appended to the buffer; the others keep
  // their words), then the tables derived from the classes are redone.
  std::vector<std::vector<Impl::Coarse>> packed;
  for (const Impl::ClassInfo& c : fresh) {
    packed.emplace_back();
    for (int v : c.views) packed.back().push_back(im.PackView(model->views[static_cast<size_t>(v)]));
  }
  const auto pos = at - im.classes.begin();
  im.classes.insert(at, fresh.begin(), fresh.end());
  im.coarse.insert(im.coarse.begin() + pos, packed.begin(), packed.end());
  im.models.insert(im.models.begin() + static_cast<long>(index), std::move(model));
  im.ReindexTables();  // ranks, per-model classes, names
  return Status::Ok();
}

Status Recognizer::ExtendModel(size_t index, std::shared_ptr<const ObjectModel> model) {
  Impl& im = *impl_;
  if (!model || index >= im.models.size() || model->name != im.models[index]->name ||
      model->views.size() < im.models[index]->views.size() ||
      model->pyramid_levels != im.models[index]->pyramid_levels)
    return Status::InvalidArgument("recognizer: ExtendModel needs the same model with views added");
  std::lock_guard<std::mutex> lock(im.detector_mutex);
  const bool filled = im.detector_filled;  // as in InsertModel
  const size_t old_views = im.models[index]->views.size();
  for (size_t v = old_views; v < model->views.size(); ++v) {
    const ModelView& view = model->views[v];
    if (!li::CheckTemplates(view.templates, model->pyramid_levels).empty()) continue;
    const int band = BandOf(view.depth_m);
    const std::string id = fmt::format("{}#{}", index, band);
    auto it = im.class_index.find(id);
    if (it == im.class_index.end()) {
      // A new band: after the model's other classes, as SetModels adds it.
      auto at = std::find_if(im.classes.begin(), im.classes.end(),
                             [&](const Impl::ClassInfo& c) { return c.model > static_cast<int>(index); });
      im.coarse.insert(im.coarse.begin() + (at - im.classes.begin()), std::vector<Impl::Coarse>{});
      im.classes.insert(at, {id, static_cast<int>(index), band, {}, {0, 0}, {1 << 20, 1 << 20}});
      im.class_index.clear();
      for (size_t i = 0; i < im.classes.size(); ++i) im.class_index.emplace(im.classes[i].id, static_cast<int>(i));
      it = im.class_index.find(id);
    }
    Impl::ClassInfo& c = im.classes[static_cast<size_t>(it->second)];
    if (filled) im.detector->addSyntheticTemplate(view.templates, id);
    c.views.push_back(static_cast<int>(v));
    im.coarse[static_cast<size_t>(it->second)].push_back(im.PackView(view));
    c.max_size.width = std::max(c.max_size.width, view.width());
    c.max_size.height = std::max(c.max_size.height, view.height());
    c.min_size.width = std::min(c.min_size.width, view.width());
    c.min_size.height = std::min(c.min_size.height, view.height());
    ++im.templates;
  }
  im.models[index] = std::move(model);
  im.ReindexTables();
  return Status::Ok();
}

namespace {

struct RegionJob {
  cv::Rect want;            // area of interest (frame coordinates)
  std::vector<int> classes;
  cv::Mat mask;             // frame-size CV_8UC1: where features count (empty = everywhere)
  double threshold = 0;     // similarity in [0, 1]; 0 = the configured threshold
  // At least this room (template plus borders) for the region: the classes
  // before pruning need it, and the region (so the matches) must be the
  // unpruned path's (RecognizerConfig::prune).
  cv::Size need{0, 0};
  // Models among the classes matched only for pruning's fallback of some
  // segment (no segment of the job keeps them), sorted; and the segments
  // the job is for (indices into the segments SegmentJobs was given).
  std::vector<int> fallback;
  std::vector<int> members;
};

// The room `classes` need (largest template plus linemod's borders).
cv::Size NeedOf(const Recognizer::Impl& impl, const RecognizerConfig& cfg, const std::vector<int>& classes) {
  const int border = li::RegionBorder(cfg.linemod);
  cv::Size need(0, 0);
  for (int c : classes) {
    need.width = std::max(need.width, impl.classes[static_cast<size_t>(c)].max_size.width + 2 * border);
    need.height = std::max(need.height, impl.classes[static_cast<size_t>(c)].max_size.height + 2 * border);
  }
  return need;
}

// The aligned region Detector::match gets for `want` and `classes` (and at
// least `need0` of room).
cv::Rect JobRegion(const Recognizer::Impl& impl, const RecognizerConfig& cfg, cv::Size img,
                   const cv::Rect& want, const std::vector<int>& classes, cv::Size need0 = {}) {
  const int border = li::RegionBorder(cfg.linemod);
  cv::Size need = need0;
  for (int c : classes) {
    need.width = std::max(need.width, impl.classes[static_cast<size_t>(c)].max_size.width + 2 * border);
    need.height = std::max(need.height, impl.classes[static_cast<size_t>(c)].max_size.height + 2 * border);
  }
  return li::FitRegion(want, need, img, li::RegionAlignment(cfg.linemod),
                       1 << (cfg.linemod.pyramid_levels() - 1));
}

// Appends view `view` of class `c` matched at (x, y) of `region` with
// `similarity` (percent) as a frame match, unless the template reaches past
// the region (linemod lets templates wrap around the row ends at the
// coarsest level).
void AppendMatch(const Recognizer::Impl& impl, const Recognizer::Impl::ClassInfo& c, int view,
                 int x, int y, float similarity, const cv::Rect& region,
                 std::vector<RawMatch>* out) {
  const ModelView& v = impl.models[static_cast<size_t>(c.model)]->views[static_cast<size_t>(view)];
  const cv::Rect local(x, y, v.width(), v.height());
  if (local.x < 0 || local.y < 0 || local.x + local.width > region.width ||
      local.y + local.height > region.height)
    return;
  RawMatch r;
  r.model = c.model;
  r.view = view;
  r.similarity = std::clamp(similarity / 100.0, 0.0, 1.0);
  r.box = local + region.tl();
  out->push_back(r);
}

// Matches `classes` in `region` of the prepared image; appends frame matches.
// `cache`: a FrameQuantization of the image that covers the region, made
// with `mask` as its feature mask; the region is then scored on it directly.
// Without, cv::linemod matches the region (quantized on its own).
Status MatchRegion(const Recognizer::Impl& impl, const RecognizerConfig& cfg,
                   const li::LinemodImage& image, const cv::Rect& want, std::vector<int> classes,
                   const cv::Mat& mask, double threshold, std::vector<RawMatch>* out,
                   RecognitionResult* stats, const li::FrameQuantization* cache = nullptr,
                   cv::Size need = {}, const std::vector<int>* fallback = nullptr) {
  if (classes.empty()) return Status::Ok();
  const int border = li::RegionBorder(cfg.linemod);
  const cv::Rect region = JobRegion(impl, cfg, image.color.size(), want, classes, need);
  // Templates that do not fit (larger than the image allows) are not tried.
  std::vector<cv::String> ids;
  for (int c : classes) {
    const cv::Size s = impl.classes[static_cast<size_t>(c)].max_size;
    if (s.width + 2 * border <= region.width && s.height + 2 * border <= region.height)
      ids.push_back(impl.classes[static_cast<size_t>(c)].id);
    if (stats) {
      const long views = static_cast<long>(impl.classes[static_cast<size_t>(c)].views.size());
      stats->templates_matched += views;
      if (fallback && std::binary_search(fallback->begin(), fallback->end(), impl.classes[static_cast<size_t>(c)].model))
        stats->fallback_templates += views;
    }
  }
  if (ids.empty()) return Status::Ok();
  if (stats) {
    ++stats->regions;
    stats->pixels_matched += region.area();
  }
  std::vector<cv::linemod::Match> matches;
  if (cache) {
    // Scored directly on the region's spread orientations (li::MatchPyramid:
    // Detector::match's search, with the same matches, without its
    // per-region response maps and per-template allocations; about twice as
    // fast on a frame's regions).
    Result<li::RegionSpread> spread = li::SpreadRegion(*cache, region, cfg.linemod.T);
    if (!spread.ok()) return spread.status();
    // li::DedupMatches' order and de-duplication, on class ranks (the
    // classes' ids in string order) instead of the id strings: the same
    // matches in the same order, without a string per match.
    struct Scored {
      int rank;
      float similarity;
      int y, x, template_id, cls;
    };
    std::vector<Scored> scored;
    std::vector<li::PyramidMatch> found;
    for (int ci : classes) {
      const Recognizer::Impl::ClassInfo& c = impl.classes[static_cast<size_t>(ci)];
      const cv::Size s = c.max_size;
      if (s.width + 2 * border > region.width || s.height + 2 * border > region.height) continue;
      // A model matched for pruning's fallback only is not matched lower for
      // occlusion: what the occlusion re-scoring keeps must verify by color,
      // and a dropped model has the wrong colors or is smaller than what
      // the segment shows (the bounds that hold under occlusion).
      const bool fallback_only =
          fallback && std::binary_search(fallback->begin(), fallback->end(), c.model);
      const double class_threshold = fallback_only ? std::max(threshold, cfg.similarity_threshold) : threshold;
      for (size_t t = 0; t < c.views.size(); ++t) {
        found.clear();
        const ModelView& v = impl.models[static_cast<size_t>(c.model)]->views[static_cast<size_t>(c.views[t])];
        const auto& packs = impl.coarse[static_cast<size_t>(ci)];
        li::PackedCoarse packed;
        const bool use_pack = t < packs.size() && packs[t].count >= 0 && impl.T == cfg.linemod.T;
        if (use_pack)
          packed = {packs[t].width, packs[t].height, impl.coarse_words.data() + packs[t].begin, packs[t].count};
        li::MatchPyramid(*spread, cfg.linemod.T, v.templates, static_cast<float>(class_threshold * 100.0),
                         &found, nullptr, use_pack ? &packed : nullptr);
        for (const li::PyramidMatch& p : found)
          scored.push_back({impl.class_rank[static_cast<size_t>(ci)], p.similarity, p.y, p.x,
                            static_cast<int>(t), ci});
      }
    }
    std::sort(scored.begin(), scored.end(), [](const Scored& a, const Scored& b) {
      if (a.rank != b.rank) return a.rank < b.rank;
      if (a.similarity != b.similarity) return a.similarity > b.similarity;
      if (a.y != b.y) return a.y < b.y;
      if (a.x != b.x) return a.x < b.x;
      return a.template_id < b.template_id;
    });
    scored.erase(std::unique(scored.begin(), scored.end(),
                             [](const Scored& a, const Scored& b) {
                               return a.rank == b.rank && a.similarity == b.similarity && a.y == b.y &&
                                      a.x == b.x;
                             }),
                 scored.end());
    for (const Scored& m : scored) {
      const Recognizer::Impl::ClassInfo& c = impl.classes[static_cast<size_t>(m.cls)];
      AppendMatch(impl, c, c.views[static_cast<size_t>(m.template_id)], m.x, m.y, m.similarity, region,
                  out);
    }
    return Status::Ok();
  } else
  try {
    std::vector<cv::Mat> masks;
    if (!mask.empty()) {
      cv::Mat m = cv::Mat::zeros(region.size(), CV_8UC1);
      const cv::Rect inside = region & cv::Rect(0, 0, mask.cols, mask.rows);
      mask(inside).copyTo(m(inside - region.tl()));
      masks = {m, m};
    }
    impl.MatchingDetector().match(li::Sources(image, region), static_cast<float>(threshold * 100.0),
                         matches, ids, cv::noArray(), masks);
  } catch (const cv::Exception& e) {
    return Status::Internal(std::string("linemod match: ") + e.what());
  }
  // On Detector::match's list too: its own std::unique keeps, of each
  // duplicate group, the lowest template id, so this gives what it gives
  // on the undeduplicated matches (whatever else was matched with them).
  li::DedupMatches(&matches);
  for (const cv::linemod::Match& m : matches) {
    auto it = impl.class_index.find(m.class_id);
    if (it == impl.class_index.end()) continue;
    const Recognizer::Impl::ClassInfo& c = impl.classes[static_cast<size_t>(it->second)];
    if (m.template_id < 0 || m.template_id >= static_cast<int>(c.views.size())) continue;
    AppendMatch(impl, c, c.views[static_cast<size_t>(m.template_id)], m.x, m.y, m.similarity,
                region, out);
  }
  return Status::Ok();
}

// A tracked model's local search: its classes in the region Detector::match
// would get for `want`, scored on the frame's quantization (li::MatchPyramid)
// from only the coarse positions whose refinement reaches `predicted` (the
// template's top-left expected from the last frame, frame coordinates)
// within RecognizerConfig::local_reach_px. Appends frame matches.
Status MatchLocal(const Recognizer::Impl& impl, const RecognizerConfig& cfg,
                  const li::LinemodImage& image, li::FrameQuantization* cache, const cv::Rect& want,
                  const std::vector<int>& classes, double threshold, cv::Point predicted,
                  std::vector<RawMatch>* out, RecognitionResult* stats) {
  if (classes.empty()) return Status::Ok();
  const int border = li::RegionBorder(cfg.linemod);
  const cv::Rect region = JobRegion(impl, cfg, image.color.size(), want, classes);
  std::vector<cv::Rect> pieces;
  for (const cv::Rect& r : cache->areas())
    if ((r & region).area() > 0) pieces.push_back(r & region);
  if (Status s = cache->Ensure(pieces); !s.ok()) return s;
  Result<li::RegionSpread> spread = li::SpreadRegion(*cache, region, cfg.linemod.T);
  if (!spread.ok()) return spread.status();
  const int reach = cfg.local_reach_px;
  // Positions are reported one pixel past where they are scored (linemod's offset).
  const cv::Rect near(predicted.x - region.x - 1 - reach, predicted.y - region.y - 1 - reach,
                      2 * reach + 1, 2 * reach + 1);
  std::vector<li::PyramidMatch> found;
  for (int ci : classes) {
    const Recognizer::Impl::ClassInfo& c = impl.classes[static_cast<size_t>(ci)];
    const cv::Size s = c.max_size;
    if (s.width + 2 * border > region.width || s.height + 2 * border > region.height) continue;
    stats->templates_matched += static_cast<long>(c.views.size());
    for (int view : c.views) {
      const ModelView& v = impl.models[static_cast<size_t>(c.model)]->views[static_cast<size_t>(view)];
      found.clear();
      li::MatchPyramid(*spread, cfg.linemod.T, v.templates, static_cast<float>(threshold * 100.0),
                       &found, &near);
      for (const li::PyramidMatch& p : found)
        AppendMatch(impl, c, view, p.x, p.y, p.similarity, region, out);
    }
  }
  return Status::Ok();
}

// The regions' matches, in job order. Regions are matched in parallel on
// OpenCV's threads (cv::setNumThreads; 1 = in this thread), each into its
// own list and counters. `job_end` (optional): per job, the size of `out`
// after its matches.
Status MatchJobs(const Recognizer::Impl& impl, const RecognizerConfig& cfg,
                 const li::LinemodImage& image, const std::vector<RegionJob>& jobs,
                 std::vector<RawMatch>* out, RecognitionResult* stats,
                 li::FrameQuantization* cache = nullptr, std::vector<size_t>* job_end = nullptr) {
  // The frame's quantization, once, where the jobs' regions meet the
  // segments (the feature mask is zero elsewhere).
  bool cached = false;
  if (cache && cache->registered()) {
    std::vector<cv::Rect> pieces;
    for (const RegionJob& job : jobs) {
      if (job.classes.empty()) continue;
      const cv::Rect region = JobRegion(impl, cfg, image.color.size(), job.want, job.classes, job.need);
      for (const cv::Rect& r : cache->areas()) {
        const cv::Rect piece = r & region;
        if (piece.area() > 0) pieces.push_back(piece);
      }
    }
    if (Status s = cache->Ensure(pieces); !s.ok()) return s;
    cached = true;
  }
  std::vector<std::vector<RawMatch>> found(jobs.size());
  std::vector<RecognitionResult> counts(jobs.size());
  std::vector<Status> status(jobs.size(), Status::Ok());
  cv::parallel_for_(cv::Range(0, static_cast<int>(jobs.size())), [&](const cv::Range& r) {
    for (int i = r.start; i < r.end; ++i) {
      const RegionJob& job = jobs[static_cast<size_t>(i)];
      status[static_cast<size_t>(i)] =
          MatchRegion(impl, cfg, image, job.want, job.classes, job.mask,
                      job.threshold > 0 ? job.threshold : cfg.similarity_threshold,
                      &found[static_cast<size_t>(i)], &counts[static_cast<size_t>(i)],
                      cached ? cache : nullptr, job.need, &job.fallback);
    }
  });
  for (size_t i = 0; i < jobs.size(); ++i) {
    if (!status[i].ok()) return status[i];
    out->insert(out->end(), found[i].begin(), found[i].end());
    if (job_end) job_end->push_back(out->size());
    stats->regions += counts[i].regions;
    stats->pixels_matched += counts[i].pixels_matched;
    stats->templates_matched += counts[i].templates_matched;
    stats->fallback_templates += counts[i].fallback_templates;
  }
  return Status::Ok();
}

Status CheckFrame(const Frame& frame) {
  if (frame.color.empty() || frame.color.type() != CV_8UC3)
    return Status::InvalidArgument(fmt::format("recognizer: frame '{}' has no CV_8UC3 color", frame.name));
  if (frame.depth.size() != frame.color.size() ||
      (frame.depth.type() != CV_32FC1 && frame.depth.type() != CV_16UC1))
    return Status::InvalidArgument(
        fmt::format("recognizer: frame '{}' depth must be CV_32FC1 and color-sized", frame.name));
  return Status::Ok();
}

double DepthAt(const cv::Mat& depth, int u, int v) {
  if (depth.type() == CV_32FC1) {
    const float z = depth.at<float>(v, u);
    return std::isfinite(z) && z > 0 ? z : 0.0;
  }
  return depth.at<uint16_t>(v, u) / 1000.0;
}

// Support-frame box and world position of the depth points under `mask`
// (within `box`). False when there are too few points.
bool BoxFromDepth(const Frame& frame, const cv::Mat& mask, const cv::Rect& box,
                  const SupportPlane* support, Detection* d) {
  std::vector<Eigen::Vector3d> pts;
  const int step = std::max(1, static_cast<int>(std::sqrt(box.area() / 2000.0)));
  for (int v = box.y; v < box.y + box.height; v += step) {
    const uint8_t* m = mask.ptr<uint8_t>(v);
    for (int u = box.x; u < box.x + box.width; u += step) {
      if (!m[u]) continue;
      const double z = DepthAt(frame.depth, u, v);
      if (z > 0) pts.push_back(frame.intrinsics.Unproject(u, v, z));
    }
  }
  if (pts.size() < 10) return false;
  // Depth outliers (background seen through the mask's edge): keep points
  // within 10 cm of the median depth... scaled with the object size.
  std::vector<double> zs;
  for (const auto& p : pts) zs.push_back(p.z());
  std::nth_element(zs.begin(), zs.begin() + static_cast<long>(zs.size() / 2), zs.end());
  const double zmed = zs[zs.size() / 2];
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  std::vector<Eigen::Vector3d> kept;
  for (const auto& p : pts) {
    if (std::abs(p.z() - zmed) < 0.15) kept.push_back(p);
  }
  if (kept.size() < 10) return false;
  for (const auto& p : kept) centroid += p;
  centroid /= static_cast<double>(kept.size());
  if (!support) {
    d->position_world = frame.world_T_camera * centroid;
    return true;
  }
  std::vector<double> xs, ys, zz;
  for (const auto& p : kept) {
    const Eigen::Vector3d s = support->support_T_camera * p;
    xs.push_back(s.x());
    ys.push_back(s.y());
    zz.push_back(s.z());
  }
  auto pct = [](std::vector<double>& v, double q) {
    const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())));
    std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
    return v[k];
  };
  const Eigen::Vector3d lo(pct(xs, 0.03), pct(ys, 0.03), pct(zz, 0.03));
  const Eigen::Vector3d hi(pct(xs, 0.97), pct(ys, 0.97), pct(zz, 0.97));
  d->box.center = (lo + hi) / 2;
  d->box.size = hi - lo;
  d->has_box = true;
  d->position_world = frame.world_T_camera * (support->support_T_camera.inverse() * d->box.center);
  return true;
}

}  // namespace

Result<std::vector<RawMatch>> Recognizer::Match(const Frame& frame, const cv::Rect& region,
                                                double threshold, double depth_m,
                                                const std::vector<int>& models,
                                                cv::Size object) const {
  if (Status s = CheckFrame(frame); !s.ok()) return s;
  if (!(threshold > 0 && threshold <= 1))
    return Status::InvalidArgument("recognizer: match threshold must be in (0, 1]");
  Result<li::LinemodImage> image = li::PrepareImage(frame.color, frame.depth, config_.linemod);
  if (!image.ok()) return image.status();
  std::vector<RawMatch> out;
  const cv::Rect want = region & cv::Rect(0, 0, frame.color.cols, frame.color.rows);
  if (want.area() <= 0) return out;
  if (Status s = MatchRegion(*impl_, config_, *image, want,
                             impl_->Select(depth_m, config_.depth_band, models, object,
                                           config_.size_ratio),
                             cv::Mat(), threshold, &out, nullptr);
      !s.ok())
    return s;
  // Detector::match on the region's crop, not li::MatchPyramid on its own
  // quantization (the same matches, recognizer_test's
  // DirectScoringEqualsLinemodMatchOnUnmaskedRegion): with the reasoner's
  // many templates on one small crop, linemod's response maps, made once
  // per call, cost less CPU than scoring template by template (1.5 vs
  // 1.2 s per segment at 110 models, pipeline_step_bench's [CPU p90]).
  // Stable: ties keep MatchRegion's order (li::DedupMatches'), so the
  // reasoner's choice among equal matches does not change run to run.
  std::stable_sort(out.begin(), out.end(),
                   [](const RawMatch& a, const RawMatch& b) { return a.similarity > b.similarity; });
  return out;
}

namespace {

// Segments' regions (box plus margin) with their classes, all sharing one
// feature mask; heavily overlapping regions merged so shared pixels are
// processed once. `fallback` (optional): per segment, the models (sorted)
// whose classes among its own are there for pruning's fallback only.
std::vector<RegionJob> SegmentJobs(const Recognizer::Impl& impl, const RecognizerConfig& config,
                                   const Frame& frame, const std::vector<const Segment*>& segments,
                                   const std::vector<std::vector<int>>& classes,
                                   const cv::Mat& objects_mask,
                                   const std::vector<double>& thresholds,
                                   const std::vector<cv::Size>& needs,
                                   const std::vector<std::vector<int>>* fallback = nullptr) {
  const cv::Rect frame_rect(0, 0, frame.color.cols, frame.color.rows);
  std::vector<RegionJob> jobs;
  for (size_t k = 0; k < segments.size(); ++k) {
    const Segment& s = *segments[k];
    // A segment whose models were all pruned still takes part in merging
    // (the regions stay the unpruned path's); it adds no classes.
    const cv::Size need = k < needs.size() ? needs[k] : cv::Size();
    if (s.bbox.area() <= 0 || (classes[k].empty() && need.area() <= 0)) continue;
    const int m = config.region_margin_px;
    RegionJob job;
    job.want = cv::Rect(s.bbox.x - m, s.bbox.y - m, s.bbox.width + 2 * m, s.bbox.height + 2 * m) &
               frame_rect;
    job.classes = classes[k];
    job.mask = objects_mask;
    job.threshold = thresholds[k];
    job.need = need;
    job.members = {static_cast<int>(k)};
    if (fallback && k < fallback->size()) job.fallback = (*fallback)[k];
    jobs.push_back(std::move(job));
  }
  // The models a job keeps (matched for some member's own sake).
  auto kept_models = [&](const RegionJob& job) {
    std::vector<int> out;
    for (int c : job.classes) {
      const int m = impl.classes[static_cast<size_t>(c)].model;
      if (!std::binary_search(job.fallback.begin(), job.fallback.end(), m)) out.push_back(m);
    }
    std::sort(out.begin(), out.end());
    out.erase(std::unique(out.begin(), out.end()), out.end());
    return out;
  };
  for (bool merged = true; merged;) {
    merged = false;
    for (size_t i = 0; i < jobs.size() && !merged; ++i) {
      for (size_t j = i + 1; j < jobs.size() && !merged; ++j) {
        // Merge when one region costs less than two (pixels are the cost).
        const cv::Rect u = jobs[i].want | jobs[j].want;
        if (u.area() < jobs[i].want.area() + jobs[j].want.area()) {
          jobs[i].want |= jobs[j].want;
          jobs[i].threshold = std::min(jobs[i].threshold, jobs[j].threshold);
          jobs[i].need.width = std::max(jobs[i].need.width, jobs[j].need.width);
          jobs[i].need.height = std::max(jobs[i].need.height, jobs[j].need.height);
          if (!jobs[i].fallback.empty() || !jobs[j].fallback.empty()) {
            // Matched only for a fallback: unless the other job keeps it.
            std::vector<int> kept = kept_models(jobs[i]), kept_j = kept_models(jobs[j]), both, fb;
            std::set_union(kept.begin(), kept.end(), kept_j.begin(), kept_j.end(), std::back_inserter(both));
            std::set_union(jobs[i].fallback.begin(), jobs[i].fallback.end(), jobs[j].fallback.begin(),
                           jobs[j].fallback.end(), std::back_inserter(fb));
            jobs[i].fallback.clear();
            std::set_difference(fb.begin(), fb.end(), both.begin(), both.end(),
                                std::back_inserter(jobs[i].fallback));
          }
          std::set<int> cu(jobs[i].classes.begin(), jobs[i].classes.end());
          cu.insert(jobs[j].classes.begin(), jobs[j].classes.end());
          jobs[i].classes.assign(cu.begin(), cu.end());
          jobs[i].members.insert(jobs[i].members.end(), jobs[j].members.begin(), jobs[j].members.end());
          jobs.erase(jobs.begin() + static_cast<long>(j));
          merged = true;
        }
      }
    }
  }
  return jobs;
}

// Pruning's fallback on one segment (RecognizerConfig::fallback_models).
struct FallbackPick {
  std::vector<int> classes;  // the classes to match, sorted
  std::vector<int> models;   // their models, sorted
  std::string next;          // where the rotation goes on
  bool whole = false;        // every dropped model is among them
  long rotated = 0;          // models of the budget (not hits)
};

// The dropped models (of the classes `dropped`, sorted) in the order the
// fallback tries them: those named in `hits` (sorted) first, then the
// others in name order from the first at or after `next`, wrapping around.
std::vector<int> FallbackOrder(const Recognizer::Impl& impl, const std::vector<int>& dropped,
                               const std::vector<std::string>& hits, const std::string& next,
                               size_t* hit_count) {
  std::vector<int> models;
  for (int c : dropped) models.push_back(impl.classes[static_cast<size_t>(c)].model);
  std::sort(models.begin(), models.end());
  models.erase(std::unique(models.begin(), models.end()), models.end());
  std::vector<int> first, rest;
  for (int m : models) {
    const std::string& name = impl.models[static_cast<size_t>(m)]->name;
    (std::binary_search(hits.begin(), hits.end(), name) ? first : rest).push_back(m);
  }
  const int n = static_cast<int>(impl.by_name.size());
  auto it = impl.model_index.lower_bound(next);
  const int from = it == impl.model_index.end() ? 0 : impl.name_rank[static_cast<size_t>(it->second)];
  auto key = [&](int m) { return (impl.name_rank[static_cast<size_t>(m)] - from + n) % n; };
  std::sort(rest.begin(), rest.end(), [&](int a, int b) { return key(a) < key(b); });
  *hit_count = first.size();
  first.insert(first.end(), rest.begin(), rest.end());
  return first;
}

// The fallback's classes for a segment: its hits and up to `budget` more
// dropped models (budget < 0: all).
FallbackPick PickFallback(const Recognizer::Impl& impl, const std::vector<int>& dropped,
                          const std::vector<std::string>& hits, const std::string& next, long budget) {
  FallbackPick pick;
  size_t nhits = 0;
  const std::vector<int> order = FallbackOrder(impl, dropped, hits, next, &nhits);
  const size_t take = budget < 0 ? order.size() : std::min(order.size(), nhits + static_cast<size_t>(budget));
  pick.models.assign(order.begin(), order.begin() + static_cast<long>(take));
  pick.rotated = static_cast<long>(take - std::min(take, nhits));
  pick.whole = take == order.size();
  pick.next = next;
  if (!pick.whole && take > nhits) {
    // The model after the last one taken, in name order over the library.
    const int last = order[take - 1];
    const size_t r = static_cast<size_t>(impl.name_rank[static_cast<size_t>(last)] + 1) % impl.by_name.size();
    pick.next = impl.models[static_cast<size_t>(impl.by_name[r])]->name;
  }
  std::sort(pick.models.begin(), pick.models.end());
  for (int c : dropped)
    if (std::binary_search(pick.models.begin(), pick.models.end(), impl.classes[static_cast<size_t>(c)].model))
      pick.classes.push_back(c);
  return pick;
}

// Water-filling: each demand gets all it asks when the demands fit
// `budget`; otherwise the smaller ones are served in full and the rest
// share what is left equally (at least one each). budget < 0: unbounded
// (-1 each: all).
std::vector<long> FallbackShares(const std::vector<long>& demand, long budget) {
  std::vector<long> share(demand.size(), -1);
  if (budget < 0) return share;
  std::vector<size_t> order(demand.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return demand[a] < demand[b]; });
  long left = budget;
  for (size_t k = 0; k < order.size(); ++k) {
    const long n = static_cast<long>(order.size() - k);
    const long level = std::max(1L, left / n);
    const size_t i = order[k];
    share[i] = std::min(demand[i], level);
    left = std::max(0L, left - share[i]);
  }
  return share;
}

}  // namespace

Result<RecognitionResult> Recognizer::Recognize(const Frame& frame,
                                                const SegmentationResult* seg) const {
  return Recognize(frame, seg, {});
}

Result<RecognitionResult> Recognizer::Recognize(const Frame& frame, const SegmentationResult* seg,
                                                const std::vector<SegmentTrack>& tracks) const {
  if (Status s = config_.Validate(); !s.ok()) return s;
  if (Status s = CheckFrame(frame); !s.ok()) return s;
  RecognitionResult result;
  if (impl_->classes.empty()) return result;
  const auto t0 = Clock::now();
  Result<li::LinemodImage> image = li::PrepareImage(frame.color, frame.depth, config_.linemod);
  if (!image.ok()) return image.status();
  const cv::Rect frame_rect(0, 0, frame.color.cols, frame.color.rows);

  // 1. Regions. A tracked segment first gets only its track's model.
  std::vector<RegionJob> jobs;
  const bool use_segments = seg && config_.regions_from_segments;
  std::vector<const Segment*> segments;
  std::vector<int> tracked_model;  // per entry of `segments`: model index, -1 = full library
  std::vector<cv::Rect> track_box;  // per entry of `segments`: predicted box of the tracked model
  // Per entry of `segments`: the tracked model's classes when searched
  // locally around track_box (li::MatchPyramid), else empty.
  std::vector<std::vector<int>> local_classes;
  cv::Mat objects_mask;            // where features count (empty: everywhere)
  std::optional<li::FrameQuantization> quantization;  // over objects_mask, shared by the regions
  std::vector<cv::Mat> occluders;  // per entry of `segments`: nearer segments' pixels (or empty)
  std::vector<double> thresholds;  // per entry of `segments`
  std::vector<char> occlusion_candidate;  // per entry of `segments`
  const double low = std::max(0.01, config_.similarity_threshold - config_.occlusion_slack);
  // A segment is isolated when no other segment lies within half its size
  // in the image and it does not touch the image border (nothing occludes,
  // splits or cuts it; RecognizerConfig::prune).
  auto isolated = [&](const Segment& s) {
    // Cut by the image border: a partial view too.
    if (s.bbox.x <= 2 || s.bbox.y <= 2 || s.bbox.x + s.bbox.width >= frame_rect.width - 2 ||
        s.bbox.y + s.bbox.height >= frame_rect.height - 2)
      return false;
    const int grow = std::max(s.bbox.width, s.bbox.height) / 2;
    const cv::Rect around(s.bbox.x - grow, s.bbox.y - grow, s.bbox.width + 2 * grow,
                          s.bbox.height + 2 * grow);
    for (const Segment& o : seg->segments)
      if (o.id != s.id && (o.bbox & around).area() > 0) return false;
    return true;
  };
  // The classes to match on `s` (of `only`, or of the pruned library) and
  // the room their region needs (that of the unpruned classes).
  auto full_classes = [&](const Segment& s, const std::vector<int>& only, cv::Size* need,
                          std::vector<int>* rest = nullptr) {
    const double depth = s.center_camera.z() > 0 ? s.center_camera.z() : 0.0;
    std::vector<int> all = impl_->Select(depth, config_.depth_band, only, s.bbox.size(), config_.size_ratio);
    *need = NeedOf(*impl_, config_, all);
    if (rest) rest->clear();
    if (only.empty() && config_.prune && !all.empty()) {
      // Pruned by size and colors first (RecognizerConfig::prune).
      const std::vector<int> candidates = Candidates(s, seg->has_support && isolated(s));
      result.models_pruned += static_cast<long>(impl_->models.size() - candidates.size());
      std::vector<int> kept;
      if (!candidates.empty())
        kept = impl_->Select(depth, config_.depth_band, candidates, s.bbox.size(), config_.size_ratio);
      if (rest) std::set_difference(all.begin(), all.end(), kept.begin(), kept.end(), std::back_inserter(*rest));
      return kept;
    }
    return all;
  };
  std::vector<cv::Size> needs;  // per entry of `segments`: room of its unpruned classes
  // Per entry of `segments`: the classes pruning left out (matched after all
  // when the segment ends without an HS-verified detection).
  std::vector<std::vector<int>> pruned_classes;
  // Pruning's fallback (RecognizerConfig::fallback_models), per entry of
  // `segments`: the track of a segment left unverified before (its memory),
  // what the fallback tries on it this frame, and of those the models no
  // kept model needs (matched in the first pass for its sake only).
  std::vector<const SegmentTrack*> memory;
  std::vector<std::optional<FallbackPick>> picks;
  std::vector<std::vector<int>> fallback_only;
  const long fallback_budget = config_.fallback_models > 0 ? config_.fallback_models : -1;
  long fallback_used = 0;  // of the budget, by the first pass
  static const std::vector<std::string> kNoHits;
  if (use_segments) {
    std::vector<std::vector<int>> classes;
    for (const Segment& s : seg->segments) {
      int model = -1;
      bool skip = false, unverified = false;
      cv::Rect box;
      const SegmentTrack* remembered = nullptr;
      for (const SegmentTrack& t : tracks) {
        if (t.segment_id != s.id) continue;
        skip = skip || t.skip;
        unverified = unverified || (!t.skip && t.model.empty());
        if (!t.skip && t.model.empty()) remembered = &t;
        if (auto it = impl_->model_index.find(t.model); it != impl_->model_index.end())
          model = it->second, box = t.box;
      }
      if (skip) {
        ++result.skipped;
        continue;
      }
      cv::Size need;
      std::vector<int> c = model >= 0 ? full_classes(s, {model}, &need) : std::vector<int>{};
      if (c.empty()) model = -1;  // no view of the tracked model at this scale
      pruned_classes.emplace_back();
      if (model < 0) c = full_classes(s, {}, &need, &pruned_classes.back());
      needs.push_back(need);
      segments.push_back(&s);
      // Matched lower when occluded (below): only what was left unverified
      // before, or the one model of a track (cheap).
      occlusion_candidate.push_back(unverified || model >= 0);
      occluders.emplace_back();
      thresholds.push_back(config_.similarity_threshold);
      tracked_model.push_back(model);
      track_box.push_back(model >= 0 ? box : cv::Rect());
      classes.push_back(std::move(c));
      memory.push_back(model < 0 ? remembered : nullptr);
      result.tracked += model >= 0;
    }
    picks.assign(segments.size(), std::nullopt);
    fallback_only.assign(segments.size(), {});
    if (config_.prune) {
      // The fallback's first part: a segment left unverified before (an
      // unknown object, most likely unverified again) gets its share of the
      // dropped models in this pass, with the kept ones (one region, one
      // spreading of its orientations, one verification). The budget is
      // shared with the segments that may need it after this pass (those
      // without a track).
      // The dropped models that had a detection on any such segment are
      // tried again in all of their regions (a detection on a segment may
      // come from a neighbour's region).
      std::vector<std::string> hits;
      for (const SegmentTrack* m : memory)
        if (m) hits.insert(hits.end(), m->fallback_hits.begin(), m->fallback_hits.end());
      std::sort(hits.begin(), hits.end());
      hits.erase(std::unique(hits.begin(), hits.end()), hits.end());
      std::vector<size_t> who;
      std::vector<long> demand;
      for (size_t k = 0; k < segments.size(); ++k) {
        if (pruned_classes[k].empty()) continue;
        std::vector<int> models;
        for (int c : pruned_classes[k]) models.push_back(impl_->classes[static_cast<size_t>(c)].model);
        std::sort(models.begin(), models.end());
        models.erase(std::unique(models.begin(), models.end()), models.end());
        long tried_anyway = 0;
        if (memory[k])
          for (const std::string& h : hits)
            if (auto it = impl_->model_index.find(h); it != impl_->model_index.end())
              tried_anyway += std::binary_search(models.begin(), models.end(), it->second);
        who.push_back(k);
        demand.push_back(static_cast<long>(models.size()) - tried_anyway);
      }
      const std::vector<long> share = FallbackShares(demand, fallback_budget);
      for (size_t i = 0; i < who.size(); ++i) {
        const size_t k = who[i];
        if (!memory[k]) continue;  // after this pass, if unverified
        picks[k] = PickFallback(*impl_, pruned_classes[k], hits, memory[k]->fallback_next, share[i]);
        fallback_used += picks[k]->rotated;
        fallback_only[k] = picks[k]->models;
        std::vector<int> both;
        std::set_union(classes[k].begin(), classes[k].end(), picks[k]->classes.begin(),
                       picks[k]->classes.end(), std::back_inserter(both));
        classes[k] = std::move(both);
      }
    }
    if (config_.mask_features) {
      // Features count only on and around the segments (outlines keep their
      // gradients): the support's texture gives no spurious candidates. All
      // segments, not just the region's own: an object split into two
      // segments (a car's cabin and body) still shows both to its templates.
      objects_mask = cv::Mat::zeros(frame.color.size(), CV_8UC1);
      cv::Rect all;
      for (const Segment& s : seg->segments) {
        if (s.mask.size() != frame.color.size() || s.mask.type() != CV_8UC1 || s.bbox.area() <= 0)
          continue;
        cv::bitwise_or(objects_mask(s.bbox), s.mask(s.bbox), objects_mask(s.bbox));
        all |= s.bbox;
      }
      const int d = config_.mask_dilation_px;
      const cv::Rect roi =
          cv::Rect(all.x - d, all.y - d, all.width + 2 * d, all.height + 2 * d) & frame_rect;
      if (roi.area() > 0 && d > 0) {
        cv::Mat grown;
        cv::dilate(objects_mask(roi), grown,
                   cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * d + 1, 2 * d + 1)));
        grown.copyTo(objects_mask(roi));
      }
    }
    // Occluders: nearer segments around each segment (the other segment's
    // centre is not behind this one's far side). Regions with an occluded
    // segment are matched lower; those matches are only re-scored.
    if (config_.occlusion_slack > 0) {
      for (size_t k = 0; k < segments.size(); ++k) {
        if (!occlusion_candidate[k]) continue;
        const Segment& s = *segments[k];
        const int grow = std::max(s.bbox.width, s.bbox.height) / 2;
        const cv::Rect around = cv::Rect(s.bbox.x - grow, s.bbox.y - grow, s.bbox.width + 2 * grow,
                                         s.bbox.height + 2 * grow) &
                                frame_rect;
        const double far = s.center_camera.z() + 0.5 * s.box.size.maxCoeff();
        cv::Mat occluder;
        for (const Segment& o : seg->segments) {
          const cv::Rect r = o.bbox & around;
          if (o.id == s.id || r.area() <= 0 || o.mask.size() != frame.color.size()) continue;
          if (!(o.center_camera.z() > 0 && o.center_camera.z() < far)) continue;
          if (occluder.empty()) occluder = cv::Mat::zeros(frame.color.size(), CV_8UC1);
          cv::bitwise_or(occluder(r), o.mask(r), occluder(r));
        }
        if (!occluder.empty() && cv::countNonZero(occluder(around)) > 0) {
          occluders[k] = occluder;
          thresholds[k] = low;
        }
      }
    }
    if (!objects_mask.empty()) {
      // Where the feature mask can be non-zero: the segments' boxes, dilated.
      std::vector<cv::Rect> areas;
      const int d = config_.mask_dilation_px;
      for (const Segment& s : seg->segments) {
        if (s.mask.size() != frame.color.size() || s.bbox.area() <= 0) continue;
        const cv::Rect a =
            cv::Rect(s.bbox.x - d, s.bbox.y - d, s.bbox.width + 2 * d, s.bbox.height + 2 * d) &
            frame_rect;
        if (a.area() > 0) areas.push_back(a);
      }
      quantization.emplace(*impl_->detector, *image, objects_mask, std::move(areas));
      // Another Recognize() on the same image buffers holds the registry:
      // this one matches as without a cache.
      (void)quantization->Register();
    }
    // A tracked segment with a predicted box is searched locally, on the
    // frame's quantization, not by Detector::match (RecognizerConfig::
    // local_tracking).
    local_classes.assign(segments.size(), {});
    if (config_.local_tracking && quantization && quantization->registered() &&
        config_.linemod.pyramid_levels() == 2) {
      for (size_t k = 0; k < segments.size(); ++k) {
        if (tracked_model[k] < 0 || track_box[k].area() <= 0) continue;
        local_classes[k] = std::move(classes[k]);
        classes[k].clear();
        needs[k] = cv::Size();
      }
    }
    jobs = SegmentJobs(*impl_, config_, frame, segments, classes, objects_mask, thresholds, needs,
                       &fallback_only);
  } else {
    RegionJob whole;
    whole.want = frame_rect;
    whole.classes = impl_->Select(0, 0, {});
    jobs.push_back(std::move(whole));
  }
  const auto t1 = Clock::now();

  // 2. Matching. Matches below the threshold (regions with occluded
  // segments) are kept apart for the occlusion re-scoring.
  std::vector<RawMatch> raw, below;
  auto split = [&](std::vector<RawMatch>* all) {
    for (const RawMatch& r : *all)
      (r.similarity >= config_.similarity_threshold ? raw : below).push_back(r);
    all->clear();
  };
  std::vector<RawMatch> matched;
  std::vector<size_t> job_end;
  if (Status s = MatchJobs(*impl_, config_, *image, jobs, &matched, &result,
                           quantization ? &*quantization : nullptr, &job_end);
      !s.ok())
    return s;
  // The matches of models matched for a fallback only, apart (with their
  // job): they count only for a segment no kept model verifies.
  std::vector<std::pair<RawMatch, size_t>> fallback_matched;
  if (std::any_of(jobs.begin(), jobs.end(), [](const RegionJob& j) { return !j.fallback.empty(); })) {
    std::vector<RawMatch> kept;
    size_t j = 0;
    for (size_t i = 0; i < matched.size(); ++i) {
      while (j < job_end.size() && i >= job_end[j]) ++j;
      if (j < jobs.size() && std::binary_search(jobs[j].fallback.begin(), jobs[j].fallback.end(), matched[i].model))
        fallback_matched.emplace_back(matched[i], j);
      else
        kept.push_back(matched[i]);
    }
    matched = std::move(kept);
  }
  for (size_t k = 0; k < segments.size(); ++k) {
    if (local_classes[k].empty()) continue;
    const Segment& sg = *segments[k];
    const int m = config_.region_margin_px;
    const cv::Rect want =
        cv::Rect(sg.bbox.x - m, sg.bbox.y - m, sg.bbox.width + 2 * m, sg.bbox.height + 2 * m) &
        frame_rect;
    if (Status s = MatchLocal(*impl_, config_, *image, &*quantization, want, local_classes[k],
                              thresholds[k], track_box[k].tl(), &matched, &result);
        !s.ok())
      return s;
    ++result.tracked_local;
  }
  split(&matched);
  auto verified_on = [&](size_t k, const std::vector<int>* except) {
    for (const Detection& d : result.detections) {
      if (d.segment_id != segments[k]->id || d.source != DetectionSource::kLinemodHs) continue;
      if (!except) return true;
      auto it = impl_->model_index.find(d.model);
      if (it == impl_->model_index.end() || !std::binary_search(except->begin(), except->end(), it->second))
        return true;
    }
    return false;
  };
  if (fallback_matched.empty()) {
    Verify(frame, seg, raw, &result);
  } else {
    // Verified with the first pass's fallback matches; a job whose segments
    // left unverified before are all verified by kept models now loses them
    // (and the detections are verified again without).
    std::vector<char> keep(jobs.size(), 0);
    auto with = [&]() {
      std::vector<RawMatch> all = raw;
      for (const auto& [r, j] : fallback_matched)
        if (keep[j] && r.similarity >= config_.similarity_threshold) all.push_back(r);
      return all;
    };
    keep.assign(jobs.size(), 1);
    Verify(frame, seg, with(), &result);
    std::vector<char> explained(segments.size(), 0);
    for (size_t k = 0; k < segments.size(); ++k)
      if (picks[k]) explained[k] = verified_on(k, &fallback_only[k]);
    bool dropped = false;
    for (size_t j = 0; j < jobs.size(); ++j) {
      if (jobs[j].fallback.empty()) continue;
      keep[j] = std::any_of(jobs[j].members.begin(), jobs[j].members.end(), [&](int k) {
        return picks[static_cast<size_t>(k)] && !explained[static_cast<size_t>(k)];
      });
      dropped = dropped || !keep[j];
    }
    for (size_t k = 0; k < segments.size(); ++k)
      if (explained[k]) picks[k].reset();  // no fallback for it this frame
    if (dropped) {
      result.detections.clear();
      result.info.clear();
      Verify(frame, seg, with(), &result);
    }
    for (const auto& [r, j] : fallback_matched)
      if (keep[j]) (r.similarity >= config_.similarity_threshold ? raw : below).push_back(r);
  }
  // More segments matched with other classes; the detections verified anew.
  // `fallback` (optional): per segment, the models matched for pruning's
  // fallback only.
  auto rematch = [&](const std::vector<const Segment*>& which, const std::vector<std::vector<int>>& cls,
                     const std::vector<double>& thr, const std::vector<cv::Size>& room,
                     const std::vector<std::vector<int>>* fallback = nullptr) -> Status {
    if (Status s = MatchJobs(*impl_, config_, *image,
                             SegmentJobs(*impl_, config_, frame, which, cls, objects_mask, thr, room, fallback),
                             &matched, &result, quantization ? &*quantization : nullptr);
        !s.ok())
      return s;
    split(&matched);
    result.detections.clear();
    result.info.clear();
    Verify(frame, seg, raw, &result);
    return Status::Ok();
  };
  // Pruning's fallback, the rest: a segment left without an HS-verified
  // detection (and not given its share above) is matched against the
  // models pruning left out, too, so a true model a bad size or histogram
  // estimate dropped is still found and the segment's LINE-MOD-only
  // evidence (a type vote without color) is what it is without pruning;
  // within what is left of the frame's budget (RecognizerConfig::
  // fallback_models), shared among these segments.
  if (use_segments && config_.prune) {
    std::vector<size_t> open_k;
    std::vector<long> demand;
    for (size_t k = 0; k < segments.size(); ++k) {
      if (k >= pruned_classes.size() || pruned_classes[k].empty() || picks[k] || memory[k]) continue;
      if (verified_on(k, nullptr)) continue;
      std::vector<int> models;
      for (int c : pruned_classes[k]) models.push_back(impl_->classes[static_cast<size_t>(c)].model);
      std::sort(models.begin(), models.end());
      open_k.push_back(k);
      demand.push_back(static_cast<long>(std::unique(models.begin(), models.end()) - models.begin()));
    }
    if (!open_k.empty()) {
      const std::vector<long> share =
          FallbackShares(demand, fallback_budget < 0 ? -1 : std::max(0L, fallback_budget - fallback_used));
      std::vector<const Segment*> open;
      std::vector<std::vector<int>> open_classes;
      std::vector<double> open_thresholds;
      std::vector<cv::Size> open_needs;
      std::vector<std::vector<int>> open_models;
      for (size_t i = 0; i < open_k.size(); ++i) {
        const size_t k = open_k[i];
        picks[k] = PickFallback(*impl_, pruned_classes[k], kNoHits, "", share[i]);
        open.push_back(segments[k]);
        open_classes.push_back(picks[k]->classes);
        open_models.push_back(picks[k]->models);
        open_thresholds.push_back(thresholds[k]);
        open_needs.push_back(needs[k]);
      }
      const auto tf = Clock::now();
      if (Status s = rematch(open, open_classes, open_thresholds, open_needs, &open_models); !s.ok()) return s;
      result.ms_fallback += Ms(tf, Clock::now());
    }
  }
  const auto t2 = Clock::now();

  // 3b. Occlusion: a segment without an HS-verified match, with nearer
  // segments around it: its low matches re-scored without the template
  // features that fall on those segments (RecognizerConfig).
  auto rescue = [&](const std::vector<size_t>& which) -> Status {
    std::vector<RawMatch> extra;
    // The matches below the threshold, best first (stable: ties in match
    // order), sorted once for all the segments checked.
    std::vector<RawMatch> sorted;
    bool sorted_ready = false;
    for (size_t k : which) {
      if (occluders[k].empty()) continue;
      const Segment& s = *segments[k];
      bool verified = false;
      for (const Detection& d : result.detections)
        verified = verified || (d.segment_id == s.id && d.source == DetectionSource::kLinemodHs);
      if (verified) continue;
      ++result.occlusion_checked;
      // Candidates: the best 8 matches per model on the segment whose
      // template has some (3 %) of its features on the occluders.
      std::vector<RawMatch> candidates;
      std::map<int, int> per_model;
      if (!sorted_ready) {
        sorted = below;
        std::stable_sort(sorted.begin(), sorted.end(), [](const RawMatch& a, const RawMatch& b) {
          return a.similarity > b.similarity;
        });
        sorted_ready = true;
      }
      cv::Rect need;
      for (const RawMatch& r : sorted) {
        if ((r.box & s.bbox).area() < 0.5 * std::min(r.box.area(), s.bbox.area())) continue;
        if (per_model[r.model] >= 8) continue;
        const ModelView& v =
            impl_->models[static_cast<size_t>(r.model)]->views[static_cast<size_t>(r.view)];
        double visible = 1;
        int counted = 0, total = 0;
        for (size_t t = 0; t < v.templates.size() && t < 2; ++t) {
          for (const cv::linemod::Feature& f : v.templates[t].features) {
            const cv::Point p = r.box.tl() + cv::Point(f.x, f.y);
            ++total;
            counted += !(p.x >= 0 && p.y >= 0 && p.x < occluders[k].cols && p.y < occluders[k].rows &&
                         occluders[k].at<uint8_t>(p.y, p.x));
          }
        }
        if (total > 0) visible = static_cast<double>(counted) / total;
        if (visible > 0.97) continue;
        ++per_model[r.model];
        candidates.push_back(r);
        need |= cv::Rect(r.box.x - 2 * config_.linemod.T[0], r.box.y - 2 * config_.linemod.T[0],
                         v.width() + 4 * config_.linemod.T[0], v.height() + 4 * config_.linemod.T[0]);
      }
      if (candidates.empty()) continue;
      std::optional<li::QuantizedRegion> q;
      for (RawMatch r : candidates) {
        const ModelView& v =
            impl_->models[static_cast<size_t>(r.model)]->views[static_cast<size_t>(r.view)];
        if (!q) {
          const cv::Rect qr = need & cv::Rect(0, 0, image->color.cols, image->color.rows);
          Result<li::QuantizedRegion> made =
              li::QuantizeRegion(*impl_->detector, *image, qr, objects_mask, config_.linemod.T[0]);
          if (!made.ok()) return made.status();
          q = std::move(made).value();
        }
        // The match's position is on linemod's sampling grid: look around it.
        double best = 0, best_visible = 0;
        cv::Point best_pos = r.box.tl();
        const int step = std::max(1, config_.linemod.T[0] / 2), reach = config_.linemod.T[0];
        for (int dy = -reach; dy <= reach; dy += step) {
          for (int dx = -reach; dx <= reach; dx += step) {
            double visible = 0;
            const cv::Point pos = r.box.tl() + cv::Point(dx, dy);
            const double score = li::ScoreTemplates(*q, v.templates, pos, occluders[k], &visible);
            if (visible >= config_.min_visible_features && score > best)
              best = score, best_visible = visible, best_pos = pos;
          }
        }
        if (best < config_.similarity_threshold || best_visible >= 0.999) continue;
        r.similarity = best;
        r.occluded = true;
        r.box = cv::Rect(best_pos.x, best_pos.y, v.width(), v.height());
        extra.push_back(r);
      }
    }
    if (!extra.empty()) {
      result.occlusion_found += static_cast<int>(extra.size());
      raw.insert(raw.end(), extra.begin(), extra.end());
      result.detections.clear();
      result.info.clear();
      Verify(frame, seg, raw, &result);
    }
    return Status::Ok();
  };
  double ms_retry = 0;
  if (use_segments && config_.occlusion_slack > 0) {
    const auto t4 = Clock::now();
    std::vector<size_t> all(segments.size());
    for (size_t k = 0; k < all.size(); ++k) all[k] = k;
    if (Status s = rescue(all); !s.ok()) return s;
    ms_retry += Ms(t4, Clock::now());
    result.ms_occlusion += Ms(t4, Clock::now());
  }

  // A track holds when its model is found on its segment, HS-verified;
  // the other tracked segments are matched against the whole library.
  if (result.tracked > 0) {
    std::vector<const Segment*> lost;
    std::vector<size_t> lost_k;
    std::vector<std::vector<int>> classes;
    std::vector<double> lost_thresholds;
    std::vector<cv::Size> lost_needs;
    for (size_t k = 0; k < segments.size(); ++k) {
      if (tracked_model[k] < 0) continue;
      const std::string& name = impl_->models[static_cast<size_t>(tracked_model[k])]->name;
      bool held = false;
      for (const Detection& d : result.detections)
        held = held || (d.segment_id == segments[k]->id && d.model == name &&
                        d.source == DetectionSource::kLinemodHs);
      if (held) continue;
      lost.push_back(segments[k]);
      lost_k.push_back(k);
      cv::Size need;
      classes.push_back(full_classes(*segments[k], {}, &need));
      lost_needs.push_back(need);
      lost_thresholds.push_back(thresholds[k]);
    }
    result.tracks_lost = static_cast<int>(lost.size());
    if (!lost.empty()) {
      const auto t3 = Clock::now();
      if (Status s = rematch(lost, classes, lost_thresholds, lost_needs); !s.ok()) return s;
      if (config_.occlusion_slack > 0) {
        if (Status s = rescue(lost_k); !s.ok()) return s;
      }
      ms_retry += Ms(t3, Clock::now());
    }
  }
  // What each segment's track keeps of its fallback: the dropped models
  // that have a detection on it now, and where the rotation goes on.
  for (size_t k = 0; k < picks.size(); ++k) {
    if (!picks[k]) continue;
    RecognitionResult::Fallback f;
    f.segment_id = segments[k]->id;
    f.next = picks[k]->next;
    f.whole = picks[k]->whole;
    f.tried = static_cast<int>(picks[k]->models.size());
    f.rotated = static_cast<int>(picks[k]->rotated);
    for (const Detection& d : result.detections) {
      if (d.segment_id != f.segment_id || std::find(f.hits.begin(), f.hits.end(), d.model) != f.hits.end())
        continue;
      auto it = impl_->model_index.find(d.model);
      if (it != impl_->model_index.end() &&
          std::binary_search(picks[k]->models.begin(), picks[k]->models.end(), it->second))
        f.hits.push_back(d.model);
    }
    ++result.pruning_fallbacks;
    result.fallback_models += static_cast<long>(picks[k]->models.size());
    result.fallbacks.push_back(std::move(f));
  }
  if (quantization) result.pixels_quantized = quantization->pixels();
  result.ms_prepare = Ms(t0, t1);
  result.ms_match = Ms(t1, t2) + ms_retry;
  result.ms_verify = Ms(t2, Clock::now()) - ms_retry;
  return result;
}

void Recognizer::Verify(const Frame& frame, const SegmentationResult* seg, std::vector<RawMatch> raw,
                        RecognitionResult* out) const {
  RecognitionResult& result = *out;
  const cv::Rect frame_rect(0, 0, frame.color.cols, frame.color.rows);
  // 3. NMS per model.
  std::stable_sort(raw.begin(), raw.end(),
                   [](const RawMatch& a, const RawMatch& b) { return a.similarity > b.similarity; });
  std::vector<RawMatch> kept;
  // Per model, its kept matches (indices into kept): NMS compares a match
  // with its own model's only, not with a whole library's.
  std::vector<std::vector<size_t>> kept_of(impl_->models.size());
  for (RawMatch r : raw) {
    r.box &= frame_rect;
    bool suppressed = false;
    for (size_t i : kept_of[static_cast<size_t>(r.model)]) {
      const RawMatch& k = kept[i];
      if (Iou(k.box, r.box) > config_.nms_iou ||
          (k.box & r.box).area() > 0.7 * std::min(k.box.area(), r.box.area())) {
        suppressed = true;
        break;
      }
    }
    if (!suppressed && r.box.area() > 0) {
      kept_of[static_cast<size_t>(r.model)].push_back(kept.size());
      kept.push_back(r);
    }
  }

  // 4-5. Detections, verification, segments, 3D.
  std::vector<int> per_object;  // detections kept per object cluster
  std::vector<cv::Rect> clusters;
  std::vector<int> cluster_segment;
  for (const RawMatch& r : kept) {
    const ObjectModel& model = *impl_->models[static_cast<size_t>(r.model)];
    const ModelView& view = model.views[static_cast<size_t>(r.view)];
    Detection d;
    d.model = model.name;
    d.type = model.type.empty() ? model.name : model.type;
    d.shape = model.shape;
    d.material = model.material;
    d.similarity = r.similarity;
    d.bbox = r.box;
    // r.box is the template box clipped to the frame; the view mask is
    // placed at its top-left. `paint` writes it into `dst`, a zeroed image
    // over the frame rectangle `at`. The mask within the box decides the
    // segment, the cap and the colors; the frame-size mask is made only for
    // the detections kept (a library's matches are mostly dropped).
    const cv::Rect full(r.box.x, r.box.y, view.width(), view.height());
    const cv::Rect inside = full & frame_rect;
    auto paint = [&](cv::Mat dst, const cv::Rect& at) {
      const cv::Rect part = inside & at;
      if (part.area() <= 0) return;
      if (!view.mask.empty())
        view.mask.CopyTo(part - full.tl(), dst(part - at.tl()));
      else
        dst(part - at.tl()).setTo(255);
    };
    cv::Mat box_mask = cv::Mat::zeros(d.bbox.size(), CV_8UC1);
    paint(box_mask, d.bbox);
    // Segment overlap.
    int best_segment = -1;
    double best_overlap = 0;
    const int det_pixels = cv::countNonZero(box_mask);
    if (seg && det_pixels > 0) {
      for (const Segment& s : seg->segments) {
        const cv::Rect inter = s.bbox & d.bbox;
        if (inter.area() <= 0 || s.mask.size() != frame.color.size()) continue;
        cv::Mat both;
        cv::bitwise_and(s.mask(inter), box_mask(inter - d.bbox.tl()), both);
        const int n = cv::countNonZero(both);
        const int seg_pixels = s.indices.empty() ? cv::countNonZero(s.mask(s.bbox))
                                                 : static_cast<int>(s.indices.size());
        const double overlap = n / static_cast<double>(std::max(1, std::min(det_pixels, seg_pixels)));
        if (overlap > best_overlap) {
          best_overlap = overlap;
          best_segment = s.id;
        }
      }
    }
    if (best_overlap >= config_.segment_overlap) d.segment_id = best_segment;

    // Cap the detections per object (segment or overlapping cluster).
    int cluster = -1;
    for (size_t c = 0; c < clusters.size(); ++c) {
      const bool same = d.segment_id >= 0 ? cluster_segment[c] == d.segment_id
                                          : (cluster_segment[c] < 0 && Iou(clusters[c], d.bbox) > config_.nms_iou);
      if (same) {
        cluster = static_cast<int>(c);
        break;
      }
    }
    if (cluster < 0) {
      clusters.push_back(d.bbox);
      cluster_segment.push_back(d.segment_id);
      per_object.push_back(0);
      cluster = static_cast<int>(clusters.size()) - 1;
    }
    if (per_object[static_cast<size_t>(cluster)] >= config_.max_models_per_object) continue;
    ++per_object[static_cast<size_t>(cluster)];

    // H-S verification over the matched region (restricted to the segment
    // when there is one: the template mask may include some background).
    cv::Mat region_mask = box_mask.clone();
    const Segment* segment = nullptr;
    if (seg && d.segment_id >= 0) {
      for (const Segment& s : seg->segments)
        if (s.id == d.segment_id) segment = &s;
      if (segment) {
        cv::Mat both;
        cv::bitwise_and(region_mask, segment->mask(d.bbox), both);
        if (cv::countNonZero(both) > 0.3 * det_pixels) region_mask = both;
      }
    }
    MatchInfo info;
    info.model = model.name;
    info.view = r.view;
    info.hs_correlation = model.hs_hist.empty()
                              ? 0.0
                              : CompareHsHistograms(ComputeHsHistogram(frame.color(d.bbox), region_mask),
                                                    model.hs_hist);
    if (!model.hs_hist.empty() && info.hs_correlation >= config_.hs_threshold) {
      d.source = DetectionSource::kLinemodHs;
      d.color = model.color;
    } else {
      // A match kept only by the occlusion re-scoring needs its color too.
      if (r.occluded) {
        --per_object[static_cast<size_t>(cluster)];
        continue;
      }
      d.source = DetectionSource::kLinemod;
    }
    d.mask = cv::Mat::zeros(frame.color.size(), CV_8UC1);
    paint(d.mask, frame_rect);

    // Box and position: the segment's when attached, else from depth.
    const SupportPlane* support = seg && seg->has_support ? &seg->support : nullptr;
    if (segment && support) {
      d.has_box = true;
      d.box = segment->box;
      d.position_world = frame.world_T_camera * (support->support_T_camera.inverse() * d.box.center);
    } else {
      cv::Mat m3 = d.mask;
      if (segment) {
        m3 = cv::Mat::zeros(d.mask.size(), CV_8UC1);
        cv::bitwise_and(d.mask, segment->mask, m3);
      }
      if (!BoxFromDepth(frame, m3, d.bbox, support, &d)) {
        const double z = DepthAt(frame.depth, d.bbox.x + d.bbox.width / 2, d.bbox.y + d.bbox.height / 2);
        if (z > 0)
          d.position_world = frame.world_T_camera *
                             frame.intrinsics.Unproject(d.bbox.x + d.bbox.width / 2.0,
                                                        d.bbox.y + d.bbox.height / 2.0, z);
      }
    }
    result.detections.push_back(std::move(d));
    result.info.push_back(std::move(info));
  }
}


}  // namespace scenekb::perception
