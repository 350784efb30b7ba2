// cv::linemod plumbing: detector construction, safe image geometry, template
// checks and view extraction (see linemod_internal.h).
#include <algorithm>
#include <array>
#include <cmath>
#include <numeric>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "linemod_internal.h"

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

cv::Rect FitRegion(const cv::Rect& want, cv::Size min_size, cv::Size image, int align) {
  auto fit = [&](int lo, int len, int min_len, int limit) {
    int size = std::max(len, min_len);
    size = (size + align - 1) / align * align;
    size = std::min(size, limit / align * align);
    int start = lo + len / 2 - size / 2;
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
  view.mask = cv::Mat::zeros(bb.height, bb.width, CV_8UC1);
  if (inside.area() > 0) {
    mask(inside).copyTo(view.mask(cv::Rect(inside.x - bb.x, inside.y - bb.y, inside.width,
                                           inside.height)));
  }
  cv::threshold(view.mask, view.mask, 0, 255, cv::THRESH_BINARY);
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

double ScoreTemplates(const QuantizedRegion& q, const std::vector<cv::linemod::Template>& templates,
                      cv::Point pos, const cv::Mat& ignore, double* visible) {
  // cv::linemod's similarity: per feature 4 minus the circular distance
  // between its label and the nearest orientation present (0 at >= 4),
  // summed and divided by 4 x features.
  static const auto kResponse = [] {
    std::array<std::array<uint8_t, 256>, 8> lut{};
    for (int label = 0; label < 8; ++label) {
      for (int bits = 0; bits < 256; ++bits) {
        int best = 0;
        for (int b = 0; b < 8; ++b) {
          if (!(bits & (1 << b))) continue;
          const int d = std::abs(b - label);
          best = std::max(best, 4 - std::min(d, 8 - d));
        }
        lut[static_cast<size_t>(label)][static_cast<size_t>(bits)] = static_cast<uint8_t>(best);
      }
    }
    return lut;
  }();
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

}  // namespace linemod_internal
}  // namespace scenekb::perception
