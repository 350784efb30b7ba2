// cv::linemod plumbing: detector construction, safe image geometry, template
// checks and view extraction (see linemod_internal.h).
#include <algorithm>
#include <array>
#include <atomic>
#include <climits>
#include <cmath>
#include <cstdint>
#include <mutex>
#include <numeric>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "linemod_internal.h"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

namespace scenekb::perception {

Status LinemodParams::Validate() const {
  if (T.empty() || T.size() > 4) return Status::InvalidArgument("linemod: T needs 1..4 levels");
  for (int t : T) {
    if (t < 1 || t > 16) return Status::InvalidArgument("linemod: T values must be in [1, 16]");
  }
  const int min_features = 1 << (T.size() - 1);  // halved at every level
  if (color_features < min_features || color_features > 63)
    return Status::InvalidArgument(fmt::format("linemod: color_features must be in [{}, 63]", min_features));
  if (depth_features < min_features || depth_features > 63)
    return Status::InvalidArgument(fmt::format("linemod: depth_features must be in [{}, 63]", min_features));
  if (!(weak_threshold > 0) || !(strong_threshold >= weak_threshold))
    return Status::InvalidArgument("linemod: need 0 < weak_threshold <= strong_threshold");
  if (depth_distance_threshold_mm <= 0 || depth_difference_threshold_mm <= 0 ||
      depth_extract_threshold < 0)
    return Status::InvalidArgument("linemod: depth thresholds must be positive");
  return Status::Ok();
}

namespace linemod_internal {

cv::Ptr<cv::linemod::Detector> MakeDetector(const LinemodParams& p) {
  std::vector<cv::Ptr<cv::linemod::Modality>> modalities;
  modalities.push_back(cv::makePtr<cv::linemod::ColorGradient>(
      p.weak_threshold, static_cast<size_t>(p.color_features), p.strong_threshold));
  modalities.push_back(cv::makePtr<cv::linemod::DepthNormal>(
      p.depth_distance_threshold_mm, p.depth_difference_threshold_mm,
      static_cast<size_t>(p.depth_features), p.depth_extract_threshold));
  return cv::makePtr<cv::linemod::Detector>(modalities, p.T);
}

cv::Ptr<cv::linemod::Detector> MakeIoDetector(int levels) {
  LinemodParams p;
  p.T.assign(static_cast<size_t>(std::max(levels, 1)), 4);
  return MakeDetector(p);
}

int RegionAlignment(const LinemodParams& p) {
  const int levels = p.pyramid_levels();
  int a = 16 << (levels - 1);
  for (int l = 0; l < levels; ++l) a = std::lcm(a, p.T[static_cast<size_t>(l)] << l);
  return a;
}

// Detector::match refines candidates in 16 x 16 cells of T[0] pixels around
// them (clamped to 8 cells from the edge), so a template needs 8·T[0] pixels
// of image on each side.
int RegionBorder(const LinemodParams& p) { return 8 * p.T[0]; }

cv::Mat DepthToMillimetres(const cv::Mat& depth) {
  if (depth.type() == CV_16UC1) return depth;
  cv::Mat out(depth.size(), CV_16UC1, cv::Scalar(0));
  if (depth.type() != CV_32FC1) return out;
  for (int r = 0; r < depth.rows; ++r) {
    const float* d = depth.ptr<float>(r);
    uint16_t* o = out.ptr<uint16_t>(r);
    for (int c = 0; c < depth.cols; ++c) {
      const float z = d[c];
      if (std::isfinite(z) && z > 0.0f && z < 65.0f) o[c] = static_cast<uint16_t>(z * 1000.0f + 0.5f);
    }
  }
  return out;
}

Result<LinemodImage> PrepareImage(const cv::Mat& color_bgr, const cv::Mat& depth,
                                  const LinemodParams& params) {
  if (color_bgr.empty() || color_bgr.type() != CV_8UC3)
    return Status::InvalidArgument("linemod: color must be a non-empty CV_8UC3 image");
  if (depth.size() != color_bgr.size() || (depth.type() != CV_32FC1 && depth.type() != CV_16UC1))
    return Status::InvalidArgument("linemod: depth must be CV_32FC1 metres or CV_16UC1 mm, color-sized");
  const int a = RegionAlignment(params);
  const int w = (color_bgr.cols + a - 1) / a * a;
  const int h = (color_bgr.rows + a - 1) / a * a;
  LinemodImage img;
  img.original = color_bgr.size();
  cv::Mat mm = DepthToMillimetres(depth);
  if (w == color_bgr.cols && h == color_bgr.rows) {
    img.color = color_bgr.isContinuous() ? color_bgr : color_bgr.clone();
    img.depth_mm = mm.isContinuous() ? mm : mm.clone();
  } else {
    cv::copyMakeBorder(color_bgr, img.color, 0, h - color_bgr.rows, 0, w - color_bgr.cols,
                       cv::BORDER_REPLICATE);
    cv::copyMakeBorder(mm, img.depth_mm, 0, h - color_bgr.rows, 0, w - color_bgr.cols,
                       cv::BORDER_CONSTANT, cv::Scalar(0));
  }
  return img;
}

cv::Rect FitRegion(const cv::Rect& want, cv::Size min_size, cv::Size image, int align,
                   int origin_align) {
  auto fit = [&](int lo, int len, int min_len, int limit) {
    int size = std::max(len, min_len);
    size = (size + align - 1) / align * align;
    size = std::min(size, limit / align * align);
    int start = lo + len / 2 - size / 2;
    if (origin_align > 1) start -= ((start % origin_align) + origin_align) % origin_align;
    start = std::clamp(start, 0, limit - size);
    return std::pair<int, int>(start, size);
  };
  auto [x, w] = fit(want.x, want.width, min_size.width, image.width);
  auto [y, h] = fit(want.y, want.height, min_size.height, image.height);
  return {x, y, w, h};
}

std::vector<cv::Mat> Sources(const LinemodImage& image, const cv::Rect& region) {
  if (region == cv::Rect(0, 0, image.color.cols, image.color.rows))
    return {image.color, image.depth_mm};
  return {image.color(region).clone(), image.depth_mm(region).clone()};
}

std::string CheckTemplates(const std::vector<cv::linemod::Template>& t, int levels) {
  if (levels < 1 || levels > 4) return fmt::format("pyramid_levels {} not in [1, 4]", levels);
  if (static_cast<int>(t.size()) != levels * kNumModalities)
    return fmt::format("{} templates in a pyramid, expected {}", t.size(), levels * kNumModalities);
  for (size_t i = 0; i < t.size(); ++i) {
    const cv::linemod::Template& tp = t[i];
    const int level = static_cast<int>(i) / kNumModalities;
    if (tp.pyramid_level != level)
      return fmt::format("template {} has pyramid_level {}, expected {}", i, tp.pyramid_level, level);
    if (tp.width < 1 || tp.height < 1 || tp.width > 4096 || tp.height > 4096)
      return fmt::format("template {} has size {}x{}", i, tp.width, tp.height);
    if (tp.width != t[static_cast<size_t>(level * kNumModalities)].width ||
        tp.height != t[static_cast<size_t>(level * kNumModalities)].height)
      return fmt::format("template {} differs in size from its level", i);
    if (tp.features.empty() || tp.features.size() > 63)
      return fmt::format("template {} has {} features (1..63 allowed)", i, tp.features.size());
    for (const cv::linemod::Feature& f : tp.features) {
      if (f.label < 0 || f.label > 7)
        return fmt::format("template {} has feature label {}", i, f.label);
      if (f.x < 0 || f.y < 0 || f.x > tp.width || f.y > tp.height)
        return fmt::format("template {} has a feature at ({}, {}) outside {}x{}", i, f.x, f.y,
                           tp.width, tp.height);
    }
  }
  return "";
}

double MedianDepthM(const cv::Mat& depth_mm, const cv::Mat& mask) {
  std::vector<uint16_t> v;
  for (int r = 0; r < depth_mm.rows; ++r) {
    const uint16_t* d = depth_mm.ptr<uint16_t>(r);
    const uint8_t* m = mask.ptr<uint8_t>(r);
    for (int c = 0; c < depth_mm.cols; ++c)
      if (m[c] && d[c]) v.push_back(d[c]);
  }
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
  return v[v.size() / 2] / 1000.0;
}

Result<ModelView> ExtractView(const LinemodParams& params, const std::vector<cv::Mat>& sources,
                              const cv::Mat& mask, cv::Rect* box) {
  if (sources.size() != 2 || sources[0].type() != CV_8UC3 || sources[1].type() != CV_16UC1 ||
      sources[0].size() != sources[1].size() || mask.size() != sources[0].size() ||
      mask.type() != CV_8UC1)
    return Status::InvalidArgument("linemod: view needs color, depth (mm) and mask of one size");
  const int a = RegionAlignment(params);
  if (sources[0].cols % a != 0 || sources[0].rows % a != 0)
    return Status::InvalidArgument(fmt::format("linemod: view size {}x{} not a multiple of {}",
                                               sources[0].cols, sources[0].rows, a));
  cv::Ptr<cv::linemod::Detector> det = MakeDetector(params);
  cv::Rect bb;
  int id = -1;
  try {
    id = det->addTemplate(sources, "view", mask, &bb);
  } catch (const cv::Exception& e) {
    return Status::Internal(std::string("linemod addTemplate: ") + e.what());
  }
  if (id < 0) return Status::NotFound("too few LINE-MOD features on the object (small or low contrast)");
  ModelView view;
  view.templates = det->getTemplates("view", id);
  if (std::string err = CheckTemplates(view.templates, params.pyramid_levels()); !err.empty())
    return Status::Internal("linemod produced an unusable template: " + err);
  const cv::Rect inside = bb & cv::Rect(0, 0, mask.cols, mask.rows);
  cv::Mat box_mask = cv::Mat::zeros(bb.height, bb.width, CV_8UC1);
  if (inside.area() > 0) {
    mask(inside).copyTo(box_mask(cv::Rect(inside.x - bb.x, inside.y - bb.y, inside.width,
                                          inside.height)));
  }
  view.mask = ViewMask(box_mask);
  view.depth_m = MedianDepthM(sources[1], mask);
  if (box) *box = bb;
  return view;
}

Result<QuantizedRegion> QuantizeRegion(const cv::linemod::Detector& detector,
                                       const LinemodImage& image, const cv::Rect& region,
                                       const cv::Mat& mask, int T) {
  const cv::Rect r = region & cv::Rect(0, 0, image.color.cols, image.color.rows);
  if (r.area() <= 0 || T < 1) return Status::InvalidArgument("linemod: empty region to quantize");
  QuantizedRegion out;
  out.region = r;
  const std::vector<cv::Mat> sources = {image.color(r).clone(), image.depth_mm(r).clone()};
  cv::Mat m;
  if (!mask.empty()) m = mask(r).clone();
  const auto& modalities = detector.getModalities();
  if (modalities.size() != sources.size())
    return Status::Internal("linemod: detector modalities differ from the sources");
  try {
    for (size_t i = 0; i < modalities.size(); ++i) {
      cv::Mat q;
      modalities[i]->process(sources[i], m)->quantize(q);
      // Spread: bit l at (y, x) when orientation l occurs in [y, y+T) x [x, x+T)
      // (cv::linemod's spread(), section 2.3 of the LINE-MOD paper).
      cv::Mat rows = cv::Mat::zeros(q.size(), CV_8U), s = cv::Mat::zeros(q.size(), CV_8U);
      for (int y = 0; y < q.rows; ++y) {
        const uint8_t* src = q.ptr<uint8_t>(y);
        uint8_t* dst = rows.ptr<uint8_t>(y);
        for (int x = 0; x < q.cols; ++x) {
          uint8_t v = 0;
          for (int c = 0; c < T && x + c < q.cols; ++c) v |= src[x + c];
          dst[x] = v;
        }
      }
      for (int y = 0; y < q.rows; ++y) {
        uint8_t* dst = s.ptr<uint8_t>(y);
        for (int r2 = 0; r2 < T && y + r2 < q.rows; ++r2) {
          const uint8_t* src = rows.ptr<uint8_t>(y + r2);
          for (int x = 0; x < q.cols; ++x) dst[x] |= src[x];
        }
      }
      out.spread.push_back(s);
    }
  } catch (const cv::Exception& e) {
    return Status::Internal(std::string("linemod quantize: ") + e.what());
  }
  return out;
}

namespace {

// cv::linemod's response of a feature with orientation `label` to the spread
// bits at a pixel: 4 minus the circular distance to the nearest orientation
// present (0 at >= 4), the SIMILARITY_LUT of computeResponseMaps.
const std::array<std::array<uint8_t, 256>, 8>& ResponseLut() {
  static const auto lut = [] {
    std::array<std::array<uint8_t, 256>, 8> t{};
    for (int label = 0; label < 8; ++label) {
      for (int bits = 0; bits < 256; ++bits) {
        int best = 0;
        for (int b = 0; b < 8; ++b) {
          if (!(bits & (1 << b))) continue;
          const int d = std::abs(b - label);
          best = std::max(best, 4 - std::min(d, 8 - d));
        }
        t[static_cast<size_t>(label)][static_cast<size_t>(bits)] = static_cast<uint8_t>(best);
      }
    }
    return t;
  }();
  return lut;
}

}  // namespace

double ScoreTemplates(const QuantizedRegion& q, const std::vector<cv::linemod::Template>& templates,
                      cv::Point pos, const cv::Mat& ignore, double* visible) {
  // cv::linemod's similarity: per feature its response (ResponseLut),
  // summed and divided by 4 x features.
  const auto& kResponse = ResponseLut();
  long sum = 0, counted = 0, total = 0;
  for (size_t m = 0; m < q.spread.size() && m < templates.size(); ++m) {
    const cv::linemod::Template& t = templates[m];  // level 0: one per modality
    for (const cv::linemod::Feature& f : t.features) {
      ++total;
      const cv::Point p(pos.x + f.x, pos.y + f.y);  // frame coordinates
      if (!ignore.empty() && p.x >= 0 && p.y >= 0 && p.x < ignore.cols && p.y < ignore.rows &&
          ignore.at<uint8_t>(p.y, p.x))
        continue;
      ++counted;
      const cv::Point l = p - q.region.tl();
      if (l.x < 0 || l.y < 0 || l.x >= q.spread[m].cols || l.y >= q.spread[m].rows) continue;
      sum += kResponse[static_cast<size_t>(f.label & 7)][q.spread[m].at<uint8_t>(l.y, l.x)];
    }
  }
  if (visible) *visible = total > 0 ? static_cast<double>(counted) / static_cast<double>(total) : 0.0;
  return counted > 0 ? static_cast<double>(sum) / (4.0 * static_cast<double>(counted)) : 0.0;
}

// ---- FrameQuantization and the caching detector ----

namespace {

// Caches registered for caching detectors to serve (FrameQuantization::Register).
std::mutex& RegistryMutex() {
  static std::mutex m;
  return m;
}
std::vector<const FrameQuantization*>& Registry() {
  static std::vector<const FrameQuantization*> r;
  return r;
}

// A region's quantized pyramid served from a FrameQuantization.
class CachedPyramid : public cv::linemod::QuantizedPyramid {
 public:
  CachedPyramid(const FrameQuantization* cache, int modality, cv::Rect roi)
      : cache_(cache), modality_(modality), roi_(roi) {}
  void quantize(cv::Mat& dst) const override {
    if (!cache_->Crop(modality_, level_, roi_, &dst))
      dst = cv::Mat::zeros(roi_.height >> level_, roi_.width >> level_, CV_8U);
  }
  bool extractTemplate(cv::linemod::Template&) const override { return false; }
  void pyrDown() override { ++level_; }

 private:
  const FrameQuantization* cache_;
  int modality_;
  cv::Rect roi_;
  int level_ = 0;
};

// Wraps a plain modality: a source that is a ROI of a registered
// FrameQuantization's image is served from it; anything else is processed
// by the plain modality (a ROI as a continuous copy, as Sources() gives).
class CachingModality : public cv::linemod::Modality {
 public:
  CachingModality(cv::Ptr<cv::linemod::Modality> base, int index)
      : base_(std::move(base)), index_(index) {}
  cv::String name() const override { return base_->name(); }
  void read(const cv::FileNode& fn) override { base_->read(fn); }
  void write(cv::FileStorage& fs) const override { base_->write(fs); }
  const cv::Ptr<cv::linemod::Modality>& base() const { return base_; }

 protected:
  cv::Ptr<cv::linemod::QuantizedPyramid> processImpl(const cv::Mat& src,
                                                      const cv::Mat& mask) const override {
    cv::Size whole;
    cv::Point ofs;
    src.locateROI(whole, ofs);
    {
      std::lock_guard<std::mutex> lock(RegistryMutex());
      for (const FrameQuantization* c : Registry()) {
        if (c->key(index_) != src.datastart || c->size() != whole) continue;
        const cv::Rect roi(ofs, src.size());
        const int a = 1 << (c->levels() - 1);
        if (roi.x % a == 0 && roi.y % a == 0 && c->Crop(index_, 0, roi, nullptr))
          return cv::makePtr<CachedPyramid>(c, index_, roi);
      }
    }
    if (src.isSubmatrix() || !src.isContinuous()) return base_->process(src.clone(), mask);
    return base_->process(src, mask);
  }

 private:
  cv::Ptr<cv::linemod::Modality> base_;
  int index_;
};

}  // namespace

cv::Ptr<cv::linemod::Detector> MakeCachingDetector(const LinemodParams& p) {
  cv::Ptr<cv::linemod::Detector> plain = MakeDetector(p);
  std::vector<cv::Ptr<cv::linemod::Modality>> modalities;
  int index = 0;
  for (const auto& m : plain->getModalities())
    modalities.push_back(cv::makePtr<CachingModality>(m, index++));
  return cv::makePtr<cv::linemod::Detector>(modalities, p.T);
}

std::vector<cv::Ptr<cv::linemod::Modality>> BaseModalities(const cv::linemod::Detector& detector) {
  std::vector<cv::Ptr<cv::linemod::Modality>> out;
  for (const auto& m : detector.getModalities()) {
    const auto* caching = dynamic_cast<const CachingModality*>(m.get());
    out.push_back(caching ? caching->base() : m);
  }
  return out;
}

FrameQuantization::FrameQuantization(const cv::linemod::Detector& detector,
                                     const LinemodImage& image, const cv::Mat& mask,
                                     std::vector<cv::Rect> areas)
    : base_(BaseModalities(detector)),
      image_(image),
      mask_(mask),
      areas_(std::move(areas)),
      color_key_(image.color.datastart),
      depth_key_(image.depth_mm.datastart),
      size_(image.color.size()),
      levels_(detector.pyramidLevels()) {
  q_.assign(static_cast<size_t>(levels_), {});
  for (int l = 0; l < levels_; ++l)
    for (size_t m = 0; m < base_.size(); ++m)
      q_[static_cast<size_t>(l)].push_back(cv::Mat::zeros(size_.height >> l, size_.width >> l, CV_8U));
  // Where the mask is zero every quantized orientation is zero: valid as is.
  covered_ = cv::Mat::zeros(size_, CV_8U);
  if (mask_.size() == size_) {
    cv::compare(mask_, 0, covered_, cv::CMP_EQ);
  } else {
    mask_.release();  // a mask that does not fit: nothing is valid until computed
  }
}

FrameQuantization::~FrameQuantization() {
  if (!registered_) return;
  std::lock_guard<std::mutex> lock(RegistryMutex());
  std::erase(Registry(), this);
}

bool FrameQuantization::Register() {
  if (registered_) return true;
  std::lock_guard<std::mutex> lock(RegistryMutex());
  for (const FrameQuantization* c : Registry())
    if (c->color_key_ == color_key_ || c->depth_key_ == depth_key_) return false;
  Registry().push_back(this);
  registered_ = true;
  return true;
}

bool FrameQuantization::Crop(int modality, int level, const cv::Rect& roi, cv::Mat* out) const {
  if (modality < 0 || modality >= static_cast<int>(base_.size()) || level < 0 || level >= levels_)
    return false;
  if ((roi & cv::Rect(0, 0, size_.width, size_.height)) != roi || roi.area() <= 0) return false;
  if (cv::countNonZero(covered_(roi)) != roi.area()) return false;
  if (out) {
    const cv::Rect r(roi.x >> level, roi.y >> level, roi.width >> level, roi.height >> level);
    q_[static_cast<size_t>(level)][static_cast<size_t>(modality)](r).copyTo(*out);
  }
  return true;
}

Status FrameQuantization::Ensure(const std::vector<cv::Rect>& rects) {
  const cv::Rect image_rect(0, 0, size_.width, size_.height);
  // Corners on the coarsest level's grid (level l is every 2^l-th pixel of
  // level 0), not yet covered.
  std::vector<cv::Rect> todo;
  for (const cv::Rect& want : rects) {
    cv::Rect r = want & image_rect;
    if (r.area() <= 0) continue;
    const int a = 1 << (levels_ - 1);
    const int x0 = r.x & ~(a - 1), y0 = r.y & ~(a - 1);
    const int x1 = std::min(size_.width, (r.x + r.width + a - 1) & ~(a - 1));
    const int y1 = std::min(size_.height, (r.y + r.height + a - 1) & ~(a - 1));
    r = cv::Rect(x0, y0, x1 - x0, y1 - y0);
    if (cv::countNonZero(covered_(r)) == r.area()) continue;
    todo.push_back(r);
  }
  // Context each side of a computed rectangle for the gradients: the 7 x 7
  // blur, Sobel and the 3 x 3 vote reach 5 pixels; at level 1 that is 10
  // level-0 pixels, and pyrDown's 5 taps 2 more (the normals need less:
  // kDepthMargin). FrameCropsEqualWholeFrame fails at 8.
  constexpr int kMargin = 12;
  auto cost = [&](const cv::Rect& r) {
    return static_cast<double>(r.width + 2 * kMargin) * (r.height + 2 * kMargin);
  };
  for (bool merged = true; merged;) {
    merged = false;
    for (size_t i = 0; i < todo.size() && !merged; ++i) {
      for (size_t j = i + 1; j < todo.size() && !merged; ++j) {
        const cv::Rect u = todo[i] | todo[j];
        if (cost(u) <= cost(todo[i]) + cost(todo[j])) {
          todo[i] = u;
          todo.erase(todo.begin() + static_cast<long>(j));
          merged = true;
        }
      }
    }
  }
  for (const cv::Rect& inner : todo) {
    if (!mask_.empty() && cv::countNonZero(mask_(inner)) == 0) {
      covered_(inner).setTo(255);
      continue;
    }
    auto grown = [&](int margin) {
      return cv::Rect(inner.x - margin, inner.y - margin, inner.width + 2 * margin,
                      inner.height + 2 * margin) &
             image_rect;
    };
    // The normals need less context: 5 pixels (6 right and below) and the
    // 5 x 5 median; level 1 is level 0 subsampled.
    constexpr int kDepthMargin = 8;
    const cv::Rect outers[] = {grown(kMargin), grown(kDepthMargin)};
    const std::vector<cv::Mat> sources = {image_.color(outers[0]).clone(),
                                          image_.depth_mm(outers[1]).clone()};
    if (sources.size() != base_.size())
      return Status::Internal("linemod: detector modalities differ from the sources");
    try {
      for (size_t i = 0; i < base_.size(); ++i) {
        const cv::Rect& outer = outers[i];
        cv::Mat m;
        if (!mask_.empty()) m = mask_(outer).clone();
        // Per level, the crop's quantized orientations: the color gradients
        // by QuantizeColorGradient (the same bytes, faster), the rest by the
        // modality itself.
        std::vector<cv::Mat> levels;
        const auto* gradient = dynamic_cast<const cv::linemod::ColorGradient*>(base_[i].get());
        if (gradient && sources[i].type() == CV_8UC3) {
          levels = QuantizeColorGradient(sources[i], m, gradient->weak_threshold, levels_);
        } else {
          cv::Ptr<cv::linemod::QuantizedPyramid> pyr = base_[i]->process(sources[i], m);
          for (int l = 0; l < levels_; ++l) {
            if (l > 0) pyr->pyrDown();
            pyr->quantize(levels.emplace_back());
          }
        }
        for (int l = 0; l < levels_; ++l) {
          const cv::Mat& q = levels[static_cast<size_t>(l)];
          const cv::Rect in_l((inner.x - outer.x) >> l, (inner.y - outer.y) >> l, inner.width >> l,
                              inner.height >> l);
          const cv::Rect at_l(inner.x >> l, inner.y >> l, inner.width >> l, inner.height >> l);
          q(in_l & cv::Rect(0, 0, q.cols, q.rows))
              .copyTo(q_[static_cast<size_t>(l)][i](at_l));
        }
      }
    } catch (const cv::Exception& e) {
      return Status::Internal(std::string("linemod quantize: ") + e.what());
    }
    covered_(inner).setTo(255);
    pixels_ += outers[0].area();
  }
  return Status::Ok();
}

namespace {

// Off: MatchPyramid's scalar code only (UseVectorInstructions).
std::atomic<bool> g_vector_instructions{true};
bool VectorInstructions() { return g_vector_instructions.load(std::memory_order_relaxed); }

// Template features as offsets into a spread image with `step` bytes a row.
struct FlatFeature {
  int x, y;
  const uint8_t* lut;
};

// Nibble tables of ResponseLut(): response = max(lo[v & 15], hi[v >> 4]);
// its shortfall from the best response 4, 4 - response =
// min(miss_lo[v & 15], miss_hi[v >> 4]).
struct NibbleLut {
  alignas(16) uint8_t lo[8][16];
  alignas(16) uint8_t hi[8][16];
  alignas(16) uint8_t miss_lo[8][16];
  alignas(16) uint8_t miss_hi[8][16];
};
const NibbleLut& Nibbles() {
  static const NibbleLut n = [] {
    NibbleLut t{};
    const auto& lut = ResponseLut();
    for (int l = 0; l < 8; ++l) {
      for (int v = 0; v < 16; ++v) {
        t.lo[l][v] = lut[static_cast<size_t>(l)][static_cast<size_t>(v)];
        t.hi[l][v] = lut[static_cast<size_t>(l)][static_cast<size_t>(v << 4)];
        t.miss_lo[l][v] = static_cast<uint8_t>(4 - t.lo[l][v]);
        t.miss_hi[l][v] = static_cast<uint8_t>(4 - t.hi[l][v]);
      }
    }
    return t;
  }();
  return n;
}

// A feature for the window scorer: its phase image and cell offset.
struct PhaseFeature {
  const cv::Mat* phase;
  int dx, dy, label;
};

// Scores of the 16 x 16 window of T-spaced positions whose top-left cell
// is (cx0, cy0), into out[row * 16 + col]; false when the window reads
// outside the padded phase images (the caller scores it position by position).
#if defined(__x86_64__) || defined(__i386__)
__attribute__((target("ssse3"))) bool WindowSsse3(const std::vector<PhaseFeature>* features,
                                                  size_t modalities, int cx0, int cy0, int* out) {
  const NibbleLut& nl = Nibbles();
  const __m128i low4 = _mm_set1_epi8(0x0f);
  __m128i acc_lo[16], acc_hi[16];
  for (int r = 0; r < 16; ++r) acc_lo[r] = acc_hi[r] = _mm_setzero_si128();
  for (size_t m = 0; m < modalities; ++m) {
    __m128i a8[16];
    for (int r = 0; r < 16; ++r) a8[r] = _mm_setzero_si128();
    for (const PhaseFeature& f : features[m]) {
      const int row = 16 + cy0 + f.dy, col = 16 + cx0 + f.dx;
      if (row < 0 || col < 0 || row + 16 > f.phase->rows || col + 16 > f.phase->cols) return false;
      const uint8_t* p = f.phase->ptr<uint8_t>(row) + col;
      const size_t step = f.phase->step[0];  // CV_8U: bytes (step1() divides)
      const __m128i lo = _mm_load_si128(reinterpret_cast<const __m128i*>(nl.lo[f.label]));
      const __m128i hi = _mm_load_si128(reinterpret_cast<const __m128i*>(nl.hi[f.label]));
      for (int r = 0; r < 16; ++r) {
        const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(p + static_cast<size_t>(r) * step));
        const __m128i a = _mm_shuffle_epi8(lo, _mm_and_si128(v, low4));
        const __m128i b = _mm_shuffle_epi8(hi, _mm_and_si128(_mm_srli_epi16(v, 4), low4));
        a8[r] = _mm_add_epi8(a8[r], _mm_max_epu8(a, b));
      }
    }
    const __m128i zero = _mm_setzero_si128();
    for (int r = 0; r < 16; ++r) {
      acc_lo[r] = _mm_add_epi16(acc_lo[r], _mm_unpacklo_epi8(a8[r], zero));
      acc_hi[r] = _mm_add_epi16(acc_hi[r], _mm_unpackhi_epi8(a8[r], zero));
    }
  }
  for (int r = 0; r < 16; ++r) {
    alignas(16) int16_t v[16];
    _mm_store_si128(reinterpret_cast<__m128i*>(v), acc_lo[r]);
    _mm_store_si128(reinterpret_cast<__m128i*>(v + 8), acc_hi[r]);
    for (int c = 0; c < 16; ++c) out[r * 16 + c] = v[c];
  }
  return true;
}
// WindowSsse3 for the positions whose shortfall from the best score (4 a
// feature) can stay within `max_miss` (0 <= max_miss < 255): those get their
// score, the others 0. A row of 16 positions all short by more is not read
// further (as CoarseAvx2 does at the coarsest level); the window's best
// position, when it passes, is the same.
__attribute__((target("ssse3"))) bool WindowMissSsse3(const std::vector<PhaseFeature>* features,
                                                      size_t modalities, int cx0, int cy0,
                                                      int max_miss, int* out) {
  int n = 0;
  for (size_t m = 0; m < modalities; ++m) {
    for (const PhaseFeature& f : features[m]) {
      const int row = 16 + cy0 + f.dy, col = 16 + cx0 + f.dx;
      if (row < 0 || col < 0 || row + 16 > f.phase->rows || col + 16 > f.phase->cols) return false;
      ++n;
    }
  }
  const NibbleLut& nl = Nibbles();
  const __m128i low4 = _mm_set1_epi8(0x0f);
  const __m128i limit = _mm_set1_epi8(static_cast<char>(max_miss));
  __m128i miss[16];
  for (int r = 0; r < 16; ++r) miss[r] = _mm_setzero_si128();
  uint32_t alive = 0xffff;  // rows with a position still within max_miss
  int k = 0;
  for (size_t m = 0; m < modalities && alive; ++m) {
    for (const PhaseFeature& f : features[m]) {
      const uint8_t* p = f.phase->ptr<uint8_t>(16 + cy0 + f.dy) + 16 + cx0 + f.dx;
      const size_t step = f.phase->step[0];
      const __m128i lo = _mm_load_si128(reinterpret_cast<const __m128i*>(nl.miss_lo[f.label]));
      const __m128i hi = _mm_load_si128(reinterpret_cast<const __m128i*>(nl.miss_hi[f.label]));
      for (uint32_t rows = alive; rows; rows &= rows - 1) {
        const int r = __builtin_ctz(rows);
        const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(p + static_cast<size_t>(r) * step));
        const __m128i a = _mm_shuffle_epi8(lo, _mm_and_si128(v, low4));
        const __m128i b = _mm_shuffle_epi8(hi, _mm_and_si128(_mm_srli_epi16(v, 4), low4));
        miss[r] = _mm_adds_epu8(miss[r], _mm_min_epu8(a, b));
      }
      if ((++k & 7) == 0) {
        for (uint32_t rows = alive; rows; rows &= rows - 1) {
          const int r = __builtin_ctz(rows);
          if (_mm_movemask_epi8(_mm_cmpeq_epi8(_mm_min_epu8(miss[r], limit), miss[r])) == 0)
            alive &= ~(1u << r);
        }
        if (!alive) break;
      }
    }
  }
  for (int r = 0; r < 16; ++r) {
    alignas(16) uint8_t v[16];
    _mm_store_si128(reinterpret_cast<__m128i*>(v), miss[r]);
    const bool row_alive = (alive >> r) & 1u;
    for (int c = 0; c < 16; ++c)
      out[r * 16 + c] = row_alive && v[c] <= max_miss ? 4 * n - v[c] : 0;
  }
  return true;
}
bool HaveSsse3() {
  static const bool have = __builtin_cpu_supports("ssse3");
  return have && VectorInstructions();
}
#else
bool WindowSsse3(const std::vector<PhaseFeature>*, size_t, int, int, int*) { return false; }
bool WindowMissSsse3(const std::vector<PhaseFeature>*, size_t, int, int, int, int*) { return false; }
bool HaveSsse3() { return false; }
#endif

// A coarse-level feature for the linear scorers: its phase's linear memory
// from the feature's offset on (RegionSpread::linear), and its label.
struct LinearFeature {
  const uint8_t* mem;
  int label;
};

// Features summed in 8 bits at a time: 63 responses of at most 4 fit.
constexpr size_t kChunk8 = 63;

// scores[i] = the sum over `features` of their responses at linear
// position i, for 0 <= i < n.
void CoarseScalar(const std::vector<LinearFeature>& features, int n, int16_t* scores) {
  const auto& lut = ResponseLut();
  for (int i = 0; i < n; ++i) {
    int sum = 0;
    for (const LinearFeature& f : features) sum += lut[static_cast<size_t>(f.label)][f.mem[i]];
    scores[i] = static_cast<int16_t>(sum);
  }
}

#if defined(__x86_64__) || defined(__i386__)
// CoarseScalar 32 positions at a time, for the positions that can score
// above `raw_threshold`; the others get 0. A position's shortfall from the
// best score (4 per feature) only grows feature by feature, so once every
// one of 32 positions has fallen short by more than 4 x features -
// raw_threshold - 1, the block's remaining features are not read (at
// linemod's coarse threshold, half-way between the requested similarity and
// 100 %, most blocks end after a few features). scores must hold n rounded
// up to 32, and the memories must be readable that far
// (RegionSpread::kLinearPad).
__attribute__((target("avx2"))) void CoarseAvx2(const std::vector<LinearFeature>& features, int n,
                                                int raw_threshold, int16_t* scores) {
  const NibbleLut& nl = Nibbles();
  const int nf = static_cast<int>(features.size());
  const int max_miss = 4 * nf - raw_threshold - 1;  // largest shortfall that can still pass
  if (max_miss < 0) {
    std::fill(scores, scores + (n + 31) / 32 * 32, int16_t{0});
    return;
  }
  const __m256i low4 = _mm256_set1_epi8(0x0f), zero = _mm256_setzero_si256();
  if (max_miss >= 255) {
    // The shortfall does not fit a saturating byte: every position in full.
    for (int i = 0; i < n; i += 32) {
      __m256i lo16 = zero, hi16 = zero;
      for (size_t c = 0; c < features.size(); c += kChunk8) {
        __m256i a8 = zero;
        for (size_t k = c; k < std::min(features.size(), c + kChunk8); ++k) {
          const LinearFeature& f = features[k];
          const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(f.mem + i));
          const __m256i lo = _mm256_broadcastsi128_si256(
              _mm_load_si128(reinterpret_cast<const __m128i*>(nl.lo[f.label])));
          const __m256i hi = _mm256_broadcastsi128_si256(
              _mm_load_si128(reinterpret_cast<const __m128i*>(nl.hi[f.label])));
          const __m256i a = _mm256_shuffle_epi8(lo, _mm256_and_si256(v, low4));
          const __m256i b = _mm256_shuffle_epi8(hi, _mm256_and_si256(_mm256_srli_epi16(v, 4), low4));
          a8 = _mm256_add_epi8(a8, _mm256_max_epu8(a, b));
        }
        lo16 = _mm256_add_epi16(lo16, _mm256_cvtepu8_epi16(_mm256_castsi256_si128(a8)));
        hi16 = _mm256_add_epi16(hi16, _mm256_cvtepu8_epi16(_mm256_extracti128_si256(a8, 1)));
      }
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(scores + i), lo16);
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(scores + i + 16), hi16);
    }
    return;
  }
  const __m256i limit = _mm256_set1_epi8(static_cast<char>(max_miss));
  const __m256i best = _mm256_set1_epi16(static_cast<int16_t>(4 * nf));
  // Shortfalls summed in saturating bytes: exact while <= max_miss < 255.
  for (int i = 0; i < n; i += 32) {
    __m256i miss = zero;
    bool alive = true;
    for (size_t k = 0; k < features.size(); ++k) {
      const LinearFeature& f = features[k];
      const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(f.mem + i));
      const __m256i lo = _mm256_broadcastsi128_si256(
          _mm_load_si128(reinterpret_cast<const __m128i*>(nl.miss_lo[f.label])));
      const __m256i hi = _mm256_broadcastsi128_si256(
          _mm_load_si128(reinterpret_cast<const __m128i*>(nl.miss_hi[f.label])));
      const __m256i a = _mm256_shuffle_epi8(lo, _mm256_and_si256(v, low4));
      const __m256i b = _mm256_shuffle_epi8(hi, _mm256_and_si256(_mm256_srli_epi16(v, 4), low4));
      miss = _mm256_adds_epu8(miss, _mm256_min_epu8(a, b));
      if ((k & 3) == 3 &&
          _mm256_movemask_epi8(_mm256_cmpeq_epi8(_mm256_min_epu8(miss, limit), miss)) == 0) {
        alive = false;
        break;
      }
    }
    if (!alive) {
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(scores + i), zero);
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(scores + i + 16), zero);
      continue;
    }
    // 4 x features - shortfall where it can pass, else 0.
    const __m256i ok = _mm256_cmpeq_epi8(_mm256_min_epu8(miss, limit), miss);
    const __m256i lo16 = _mm256_and_si256(
        _mm256_sub_epi16(best, _mm256_cvtepu8_epi16(_mm256_castsi256_si128(miss))),
        _mm256_cvtepi8_epi16(_mm256_castsi256_si128(ok)));
    const __m256i hi16 = _mm256_and_si256(
        _mm256_sub_epi16(best, _mm256_cvtepu8_epi16(_mm256_extracti128_si256(miss, 1))),
        _mm256_cvtepi8_epi16(_mm256_extracti128_si256(ok, 1)));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(scores + i), lo16);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(scores + i + 16), hi16);
  }
}
bool HaveAvx2() {
  static const bool have = __builtin_cpu_supports("avx2");
  return have && VectorInstructions();
}
#else
void CoarseAvx2(const std::vector<LinearFeature>& f, int n, int, int16_t* s) { CoarseScalar(f, n, s); }
bool HaveAvx2() { return false; }
#endif

// The scores of `features` at linear positions [0, n) (CoarseScalar) where
// they exceed `raw_threshold`; elsewhere the score or 0 (with AVX2, 32 at a
// time, most positions given up early). `scores` is resized to fit.
void CoarseScores(const std::vector<LinearFeature>& features, int n, int raw_threshold,
                  std::vector<int16_t>* scores) {
  scores->resize(static_cast<size_t>((n + 31) / 32 * 32));
  if (HaveAvx2())
    CoarseAvx2(features, n, raw_threshold, scores->data());
  else
    CoarseScalar(features, n, scores->data());
}

}  // namespace

// Every duplicate is adjacent in this order: std::unique merges them all.
void DedupMatches(std::vector<cv::linemod::Match>* matches) {
  auto order = [](const cv::linemod::Match& a, const cv::linemod::Match& b) {
    if (a.class_id != b.class_id) return a.class_id < b.class_id;
    if (a.similarity != b.similarity) return a.similarity > b.similarity;
    if (a.y != b.y) return a.y < b.y;
    if (a.x != b.x) return a.x < b.x;
    return a.template_id < b.template_id;
  };
  std::sort(matches->begin(), matches->end(), order);
  matches->erase(std::unique(matches->begin(), matches->end()), matches->end());
}

void UseVectorInstructions(bool on) { g_vector_instructions.store(on); }

Result<RegionSpread> SpreadRegion(const FrameQuantization& q, const cv::Rect& region,
                                  const std::vector<int>& T) {
  RegionSpread out;
  out.region = region;
  const int levels = static_cast<int>(T.size());
  if (levels != q.levels()) return Status::Internal("linemod: spread levels differ from the cache's");
  out.s.resize(T.size());
  for (int l = 0; l < levels; ++l) {
    for (int m = 0; m < 2; ++m) {
      cv::Mat src;
      if (!q.Crop(m, l, region, &src)) return Status::Internal("linemod: region not quantized");
      // cv::linemod's spread(): dst(y, x) |= src(y + r, x + c), r, c < T.
      const int t = T[static_cast<size_t>(l)];
      cv::Mat dst = cv::Mat::zeros(src.size(), CV_8U);
      for (int r = 0; r < t && r < src.rows; ++r) {
        for (int c = 0; c < t && c < src.cols; ++c) {
          const cv::Rect from(c, r, src.cols - c, src.rows - r);
          cv::Mat d = dst(cv::Rect(0, 0, from.width, from.height));
          cv::bitwise_or(d, src(from), d);
        }
      }
      out.s[static_cast<size_t>(l)].push_back(dst);
    }
  }
  out.phases.resize(T.size());
  for (int l = 0; l + 1 < levels; ++l) {
    const int t = T[static_cast<size_t>(l)];
    for (const cv::Mat& sp : out.s[static_cast<size_t>(l)]) {
      std::vector<cv::Mat> ph;
      const int hc = (sp.rows + t - 1) / t, wc = (sp.cols + t - 1) / t;
      for (int i = 0; i < t * t; ++i) ph.push_back(cv::Mat::zeros(hc + 32, wc + 32, CV_8U));
      for (int py = 0; py < t; ++py) {
        for (int px = 0; px < t; ++px) {
          cv::Mat& dst = ph[static_cast<size_t>(py * t + px)];
          for (int y = py, i = 16; y < sp.rows; y += t, ++i) {
            const uint8_t* row = sp.ptr<uint8_t>(y);
            uint8_t* d = dst.ptr<uint8_t>(i) + 16;
            for (int x = px; x < sp.cols; x += t) *d++ = row[x];
          }
        }
      }
      out.phases[static_cast<size_t>(l)].push_back(std::move(ph));
    }
  }
  // The coarsest level's linear memories (RegionSpread::linear).
  const int top = levels - 1;
  const int tt = T[static_cast<size_t>(top)];
  const std::vector<cv::Mat>& coarse = out.s[static_cast<size_t>(top)];
  out.cells = cv::Size(coarse[0].cols / tt, coarse[0].rows / tt);
  const size_t cells = static_cast<size_t>(out.cells.area());
  out.linear.resize(coarse.size());
  for (size_t m = 0; m < coarse.size(); ++m) {
    auto& mems = out.linear[m];
    mems.assign(static_cast<size_t>(tt * tt), std::vector<uint8_t>(cells + RegionSpread::kLinearPad, 0));
    for (int y = 0; y < out.cells.height * tt; ++y) {
      const uint8_t* row = coarse[m].ptr<uint8_t>(y);
      const int py = y % tt, cy = y / tt;
      for (int px = 0; px < tt; ++px) {
        uint8_t* d = mems[static_cast<size_t>(py * tt + px)].data() +
                     static_cast<size_t>(cy) * static_cast<size_t>(out.cells.width);
        for (int cx = 0, x = px; cx < out.cells.width; ++cx, x += tt) d[cx] = row[x];
      }
    }
  }
  return out;
}

bool PackCoarse(const std::vector<cv::linemod::Template>& tp, const std::vector<int>& T,
                std::vector<uint32_t>* out) {
  constexpr size_t nm = 2;
  const size_t levels = T.size();
  if (levels == 0 || tp.size() != levels * nm) return false;
  const int Tl = T[levels - 1];
  if (Tl < 1 || Tl > 16) return false;
  const size_t start = out->size();
  for (size_t m = 0; m < nm; ++m) {
    for (const cv::linemod::Feature& f : tp[(levels - 1) * nm + m].features) {
      const int cx = f.x / Tl, cy = f.y / Tl, phase = (f.y % Tl) * Tl + f.x % Tl;
      if (f.x < 0 || f.y < 0 || cx > 255 || cy > 255) {
        out->resize(start);
        return false;
      }
      out->push_back(static_cast<uint32_t>(cy) << 24 | static_cast<uint32_t>(cx) << 16 |
                     static_cast<uint32_t>(phase) << 8 | static_cast<uint32_t>(m) << 3 |
                     static_cast<uint32_t>(f.label & 7));
    }
  }
  return true;
}

namespace {

// Division and remainder by a level's T, by shifts when it is a power of
// two (per feature and template, an integer division costs more than the
// feature's scoring); the same values as / and %.
struct CellDiv {
  explicit CellDiv(int t) : t(t), shift(t > 0 && (t & (t - 1)) == 0 ? __builtin_ctz(static_cast<unsigned>(t)) : -1) {}
  int Div(int v) const { return shift >= 0 && v >= 0 ? v >> shift : v / t; }
  int Mod(int v) const { return shift >= 0 && v >= 0 ? v & (t - 1) : v % t; }
  int t, shift;
};

// MatchPyramid's coarsest level (CoarseCandidates).
void CoarseStage(const RegionSpread& spread, const std::vector<int>& T,
                 const std::vector<cv::linemod::Template>& tp, float threshold, const cv::Rect* near,
                 const PackedCoarse* coarse, std::vector<CoarseCandidate>* out,
                 const PackedCoarse* finest = nullptr) {
  const int levels = static_cast<int>(T.size());
  constexpr size_t nm = 2;
  if (tp.size() != static_cast<size_t>(levels) * nm || spread.s.size() != T.size()) return;
  for (const auto& level : spread.s)
    if (level.size() != nm || level[0].size() != level[1].size()) return;

  // Coarsest level: every grid position of Detector::matchClass's
  // similarity(), on the linear memories as it does. They run on from one
  // row of cells to the next, so it also tries templates that wrap around
  // the right edge (their features past it read the next row, from the
  // left): those are scored the same way here, as their candidates can
  // refine into valid positions.
  const int top = levels - 1;
  const int Tl = T[static_cast<size_t>(top)];
  const int W = spread.cells.width, H = spread.cells.height;
  const int wf = ((coarse ? coarse->width : tp[static_cast<size_t>(top) * nm].width) - 1) / Tl + 1;
  const int hf = ((coarse ? coarse->height : tp[static_cast<size_t>(top) * nm].height) - 1) / Tl + 1;
  const int nf = coarse ? coarse->count
                        : static_cast<int>(tp[static_cast<size_t>(top) * nm].features.size() +
                                           tp[static_cast<size_t>(top) * nm + 1].features.size());
  if (nf <= 0 || spread.linear.size() != nm || W < wf || H < hf) return;
  const int raw_threshold = static_cast<int>(2 * nf + (threshold / 100.f) * (2 * nf) + 0.5f);
  // Positions r * W + c: every c of rows r < H - hf, and c <= W - wf of the last.
  const int positions = (H - hf) * W + (W - wf) + 1;
  // Per thread, reused template after template (regions are matched in
  // parallel; most templates end at this level, so allocation would count).
  thread_local std::vector<LinearFeature> linear;
  thread_local std::vector<int16_t> raw;
  linear.clear();
  const size_t reads = static_cast<size_t>((positions + 31) / 32 * 32);
  if (coarse) {
    linear.resize(static_cast<size_t>(std::max(0, coarse->count)));
    for (int k = 0; k < coarse->count; ++k) {
      const uint32_t w = coarse->features[k];
      const auto& mems = spread.linear[(w >> 3) & 1];
      if (((w >> 8) & 0xff) >= mems.size()) return;
      const auto& mem = mems[(w >> 8) & 0xff];
      const size_t offset = static_cast<size_t>((w >> 24) * static_cast<uint32_t>(W) + ((w >> 16) & 0xff));
      if (offset + reads > mem.size()) return;
      linear[static_cast<size_t>(k)] = {mem.data() + offset, static_cast<int>(w & 7)};
    }
  } else
  for (size_t m = 0; m < nm; ++m) {
    const CellDiv d(Tl);
    const auto& mems = spread.linear[m];
    for (const cv::linemod::Feature& f : tp[static_cast<size_t>(top) * nm + m].features) {
      const auto& mem = mems[static_cast<size_t>(d.Mod(f.y) * Tl + d.Mod(f.x))];
      const size_t offset = static_cast<size_t>(d.Div(f.y) * W + d.Div(f.x));
      // Rounded up to 32 positions, the reads stay inside the padding.
      if (offset + static_cast<size_t>((positions + 31) / 32 * 32) > mem.size()) return;
      linear.push_back({mem.data() + offset, f.label & 7});
    }
  }
  // A local search (two levels): the level-0 window a coarse cell refines in.
  const bool local = near != nullptr && levels == 2;
  const int t0 = T[0];
  const cv::Size size0 = spread.s[0][0].size();
  const int border0 = 8 * t0;
  // (Read only for a local search: most templates end without touching
  // their level-0 templates.)
  const int max_x0 = local ? size0.width - (finest ? finest->width : tp[0].width) - border0 : 0;
  const int max_y0 = local ? size0.height - (finest ? finest->height : tp[0].height) - border0 : 0;
  auto window_reaches = [&](int coarse, int border, int max, int lo, int hi) {
    const int x = std::min(std::max(coarse * 2 + 1, border), max);
    const int first = (x / t0 - 8) * t0, last = first + 15 * t0;
    return last >= lo && first <= hi;
  };
  const int offset_top = Tl / 2 + (Tl % 2 - 1);
  // A local search scores only the rows of cells whose windows can reach
  // `near` (a window's first row only grows with the cell's: one run of
  // rows), from a multiple of 32 positions on, so that the reads stay where
  // the whole search's do.
  int begin = 0, end = positions;
  if (local) {
    int r0 = -1, r1 = -1;
    for (int r = 0; r * W < positions; ++r) {
      if (!window_reaches(r * Tl + offset_top, border0, max_y0, near->y, near->y + near->height - 1)) continue;
      if (r0 < 0) r0 = r;
      r1 = r;
    }
    if (r0 < 0) return;
    begin = r0 * W / 32 * 32;
    end = std::min(positions, (r1 + 1) * W);
    for (LinearFeature& f : linear) f.mem += begin;
  }
  CoarseScores(linear, end - begin, raw_threshold, &raw);
  for (int i = begin; i < end; ++i) {
    const int v = raw[static_cast<size_t>(i - begin)];
    if (v <= raw_threshold) continue;
    const int r = i / W, c = i % W;
    if (local && !(window_reaches(r * Tl + offset_top, border0, max_y0, near->y,
                                  near->y + near->height - 1) &&
                   window_reaches(c * Tl + offset_top, border0, max_x0, near->x,
                                  near->x + near->width - 1)))
      continue;
    out->push_back({c * Tl + offset_top, r * Tl + offset_top, v, (v * 100.f) / (4 * nf) + 0.5f});
  }
}

// MatchPyramid's refinement of `candidates` (in place), the last level kept
// at `final_threshold`.
void RefineStage(const RegionSpread& spread, const std::vector<int>& T,
                 const std::vector<cv::linemod::Template>& tp, float threshold, float final_threshold,
                 std::vector<CoarseCandidate>& candidates, std::vector<PyramidMatch>* out,
                 const PackedCoarse* finest = nullptr) {
  const auto& lut = ResponseLut();
  const int levels = static_cast<int>(T.size());
  constexpr size_t nm = 2;
  if (candidates.empty()) return;
  // Per refinement level: the features as byte offsets into that level's
  // spread images, and how far they reach (positions where all fit skip
  // the bounds checks); the coarsest level, scored on the linear memories,
  // only counts them.
  struct Level {
    std::vector<FlatFeature> f[nm];
    int reach_x = 0, reach_y = 0, n = 0;
  };
  // Built only for the windows scored position by position (the vector
  // window scorers read the phase images instead).
  std::vector<Level> lv;
  auto build_levels = [&] {
    if (!lv.empty()) return;
    lv.resize(static_cast<size_t>(levels));
    for (int l = 0; l < levels; ++l) {
      Level& L = lv[static_cast<size_t>(l)];
      if (l == levels - 1) {
        for (size_t m = 0; m < nm; ++m)
          L.n += static_cast<int>(tp[static_cast<size_t>(l) * nm + m].features.size());
        continue;
      }
      for (size_t m = 0; m < nm; ++m) {
        for (const cv::linemod::Feature& f : tp[static_cast<size_t>(l) * nm + m].features) {
          L.f[m].push_back({f.x, f.y, lut[static_cast<size_t>(f.label & 7)].data()});
          L.reach_x = std::max(L.reach_x, f.x);
          L.reach_y = std::max(L.reach_y, f.y);
        }
        L.n += static_cast<int>(L.f[m].size());
      }
    }
  };
  // Sum of responses of level l's templates with their top-left at (x, y)
  // (level coordinates). Features outside the image count 0.
  auto score = [&](int l, int x, int y) {
    const Level& L = lv[static_cast<size_t>(l)];
    const cv::Mat& s0 = spread.s[static_cast<size_t>(l)][0];
    int sum = 0;
    if (x >= 0 && y >= 0 && x + L.reach_x < s0.cols && y + L.reach_y < s0.rows) {
      for (size_t m = 0; m < nm; ++m) {
        const cv::Mat& s = spread.s[static_cast<size_t>(l)][m];
        const uint8_t* base = s.ptr<uint8_t>(y) + x;
        const size_t step = s.step[0];  // CV_8U
        for (const FlatFeature& f : L.f[m]) sum += f.lut[base[static_cast<size_t>(f.y) * step + static_cast<size_t>(f.x)]];
      }
      return sum;
    }
    for (size_t m = 0; m < nm; ++m) {
      const cv::Mat& s = spread.s[static_cast<size_t>(l)][m];
      for (const FlatFeature& f : L.f[m]) {
        const int px = x + f.x, py = y + f.y;
        if (px < 0 || py < 0 || px >= s.cols || py >= s.rows) continue;
        sum += f.lut[s.ptr<uint8_t>(py)[px]];
      }
    }
    return sum;
  };

  // Refinement, level by level (Detector::matchClass). Refinement windows of
  // neighbouring candidates overlap: scores are computed once per position.
  std::vector<int> memo;
  for (int l = levels - 2; l >= 0 && !candidates.empty(); --l) {
    const int t = T[static_cast<size_t>(l)];
    const cv::Size sz = spread.s[static_cast<size_t>(l)][0].size();
    const int border = 8 * t;
    const int offset = t / 2 + (t % 2 - 1);
    const bool packed = l == 0 && finest != nullptr;
    const int max_x = sz.width - (packed ? finest->width : tp[static_cast<size_t>(l) * nm].width) - border;
    const int max_y = sz.height - (packed ? finest->height : tp[static_cast<size_t>(l) * nm].height) - border;
    const int n = packed ? finest->count
                         : static_cast<int>(tp[static_cast<size_t>(l) * nm].features.size() +
                                            tp[static_cast<size_t>(l) * nm + 1].features.size());
    // Window positions are multiples of t from -8t: memo over that grid
    // (only for the windows scored position by position; filled then).
    const int gw = sz.width / t + 16, gh = sz.height / t + 16;
    memo.clear();
    // The window scorer's features (phase images of this level).
    thread_local std::vector<PhaseFeature> pf[nm];
    for (auto& p : pf) p.clear();
    const bool simd = HaveSsse3() && spread.phases.size() > static_cast<size_t>(l) &&
                      spread.phases[static_cast<size_t>(l)].size() == nm;
    if (simd && packed) {
      // The same features from PackCoarse's words (modality, then feature).
      const size_t phase_count = static_cast<size_t>(t) * static_cast<size_t>(t);
      for (int k = 0; k < finest->count; ++k) {
        const uint32_t w = finest->features[k];
        const size_t m = (w >> 3) & 1, phase = (w >> 8) & 0xff;
        if (phase >= phase_count) return;
        pf[m].push_back({&spread.phases[0][m][phase], static_cast<int>((w >> 16) & 0xff),
                         static_cast<int>(w >> 24), static_cast<int>(w & 7)});
      }
    } else if (simd) {
      const CellDiv d(t);
      for (size_t m = 0; m < nm; ++m) {
        const std::vector<cv::Mat>& phases = spread.phases[static_cast<size_t>(l)][m];
        for (const cv::linemod::Feature& f : tp[static_cast<size_t>(l) * nm + m].features) {
          const cv::Mat* ph = &phases[static_cast<size_t>(d.Mod(f.y) * t + d.Mod(f.x))];
          pf[m].push_back({ph, d.Div(f.x), d.Div(f.y), f.label & 7});
        }
      }
    }
    // The largest shortfall from 4 x n a kept position can have.
    const float keep = l == 0 ? final_threshold : threshold;
    int max_miss = -1;
    while (max_miss + 1 <= 4 * n && ((4 * n - (max_miss + 1)) * 100.f) / (4 * n) >= keep) ++max_miss;
    int window[256];
    auto vector_window = [&](int cx0, int cy0) {
      return simd && ((max_miss >= 0 && max_miss < 255 && WindowMissSsse3(pf, nm, cx0, cy0, max_miss, window)) ||
                      ((max_miss < 0 || max_miss >= 255) && WindowSsse3(pf, nm, cx0, cy0, window)));
    };
    auto window_corner = [&](const CoarseCandidate& cand) {
      const int x = std::min(std::max(cand.x * 2 + 1, border), max_x);
      const int y = std::min(std::max(cand.y * 2 + 1, border), max_y);
      return cv::Point(x / t - 8, y / t - 8);
    };
    // Neighbouring candidates' windows overlap: when fewer 16 x 16 tiles
    // cover their bounding box than there are candidates, the box is scored
    // once, tile by tile (a position's value does not depend on the window
    // it is scored in), and each candidate takes its window's best from it.
    thread_local std::vector<int> map;
    cv::Rect map_box;  // cells
    bool have_map = false;
    if (simd && candidates.size() > 1) {
      cv::Point lo(INT_MAX, INT_MAX), hi(INT_MIN, INT_MIN);
      for (const CoarseCandidate& cand : candidates) {
        const cv::Point c = window_corner(cand);
        lo = cv::Point(std::min(lo.x, c.x), std::min(lo.y, c.y));
        hi = cv::Point(std::max(hi.x, c.x + 16), std::max(hi.y, c.y + 16));
      }
      const int tiles_x = (hi.x - lo.x + 15) / 16, tiles_y = (hi.y - lo.y + 15) / 16;
      if (static_cast<size_t>(tiles_x) * static_cast<size_t>(tiles_y) < candidates.size()) {
        map_box = cv::Rect(lo.x, lo.y, tiles_x * 16, tiles_y * 16);
        map.assign(static_cast<size_t>(map_box.area()), 0);
        have_map = true;
        for (int ty = 0; ty < tiles_y && have_map; ++ty) {
          for (int tx = 0; tx < tiles_x && have_map; ++tx) {
            if (!vector_window(lo.x + tx * 16, lo.y + ty * 16)) {
              have_map = false;
              break;
            }
            for (int r = 0; r < 16; ++r)
              std::copy(window + r * 16, window + r * 16 + 16,
                        map.begin() + static_cast<long>((ty * 16 + r) * map_box.width + tx * 16));
          }
        }
      }
    }
    for (CoarseCandidate& cand : candidates) {
      int x = cand.x * 2 + 1, y = cand.y * 2 + 1;
      x = std::min(std::max(x, border), max_x);
      y = std::min(std::max(y, border), max_y);
      const int cx0 = x / t - 8, cy0 = y / t - 8;
      int best = 0, best_r = -1, best_c = -1;
      if (have_map) {
        for (int rr = 0; rr < 16; ++rr) {
          const int* row = map.data() + static_cast<size_t>((cy0 - map_box.y + rr) * map_box.width + (cx0 - map_box.x));
          for (int cc = 0; cc < 16; ++cc)
            if (row[cc] > best) best = row[cc], best_r = rr, best_c = cc;
        }
      } else if (vector_window(cx0, cy0)) {
        // The first position of the best score above 0 (a vectorized max,
        // then its first index).
        int top_score = 0;
        for (int i = 0; i < 256; ++i) top_score = std::max(top_score, window[i]);
        if (top_score > 0) {
          const int i = static_cast<int>(std::find(window, window + 256, top_score) - window);
          best = top_score, best_r = i / 16, best_c = i % 16;
        }
      } else
      for (int rr = 0; rr < 16; ++rr) {
        build_levels();
        for (int cc = 0; cc < 16; ++cc) {
          const int gx = cx0 + cc + 8, gy = cy0 + rr + 8;
          int v;
          if (gx >= 0 && gy >= 0 && gx < gw && gy < gh) {
            if (memo.empty()) memo.assign(static_cast<size_t>(gw) * static_cast<size_t>(gh), -1);
            int& slot = memo[static_cast<size_t>(gy) * static_cast<size_t>(gw) + static_cast<size_t>(gx)];
            if (slot < 0) slot = score(l, (cx0 + cc) * t, (cy0 + rr) * t);
            v = slot;
          } else {
            v = score(l, (cx0 + cc) * t, (cy0 + rr) * t);
          }
          if (v > best) best = v, best_r = rr, best_c = cc;
        }
      }
      cand.x = (x / t - 8 + best_c) * t + offset;
      cand.y = (y / t - 8 + best_r) * t + offset;
      cand.similarity = (best * 100.f) / (4 * n);
    }
    std::erase_if(candidates, [&](const CoarseCandidate& c) { return c.similarity < keep; });
  }
  for (const CoarseCandidate& c : candidates) out->push_back({c.x, c.y, c.similarity});
}

}  // namespace

void CoarseCandidates(const RegionSpread& spread, const std::vector<int>& T,
                      const std::vector<cv::linemod::Template>& pyramid, float threshold,
                      std::vector<CoarseCandidate>* out, const cv::Rect* near, const PackedCoarse* coarse,
                      const PackedCoarse* finest) {
  CoarseStage(spread, T, pyramid, threshold, near, coarse, out, finest);
}

void RefineCandidates(const RegionSpread& spread, const std::vector<int>& T,
                      const std::vector<cv::linemod::Template>& pyramid, float threshold,
                      float final_threshold, const CoarseCandidate* candidates, size_t count,
                      std::vector<PyramidMatch>* out, const PackedCoarse* finest,
                      const PackedCoarse* coarse) {
  const int levels = static_cast<int>(T.size());
  constexpr size_t nm = 2;
  if (levels < 1 || pyramid.size() != static_cast<size_t>(levels) * nm) return;
  const int nf = coarse ? coarse->count
                        : static_cast<int>(pyramid[static_cast<size_t>(levels - 1) * nm].features.size() +
                                           pyramid[static_cast<size_t>(levels - 1) * nm + 1].features.size());
  if (nf <= 0) return;
  const int raw_threshold = static_cast<int>(2 * nf + (threshold / 100.f) * (2 * nf) + 0.5f);
  thread_local std::vector<CoarseCandidate> kept;
  kept.clear();
  for (size_t i = 0; i < count; ++i)
    if (candidates[i].raw > raw_threshold) kept.push_back(candidates[i]);
  if (kept.empty()) return;
  RefineStage(spread, T, pyramid, threshold, std::max(threshold, final_threshold), kept, out, finest);
}

void MatchPyramid(const RegionSpread& spread, const std::vector<int>& T,
                  const std::vector<cv::linemod::Template>& tp, float threshold,
                  std::vector<PyramidMatch>* out, const cv::Rect* near, const PackedCoarse* coarse) {
  std::vector<CoarseCandidate> candidates;
  CoarseStage(spread, T, tp, threshold, near, coarse, &candidates);
  RefineStage(spread, T, tp, threshold, threshold, candidates, out);
}


}  // namespace linemod_internal
}  // namespace scenekb::perception
