// Training object models from masked RGB-D crops and single views
// (training.h); from rendered view spheres: sim/render_training.cpp.
#include "scenekb/perception/recognition/training.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <map>

#include <fmt/format.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "linemod_internal.h"
#include "scenekb/perception/segmentation/hs_histogram.h"

namespace fs = std::filesystem;

namespace scenekb::perception {
namespace li = linemod_internal;

namespace {

using Clock = std::chrono::steady_clock;
double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

}  // namespace

void HsHistogramAverage::Add(const cv::Mat& h) {
  if (h.empty() || cv::sum(h)[0] <= 0) return;
  if (sum_.empty()) sum_ = cv::Mat::zeros(h.size(), CV_32F);
  sum_ += h;
  ++n_;
}

cv::Mat HsHistogramAverage::Get() const {
  if (n_ == 0) return {};
  cv::Mat out = sum_ / static_cast<double>(n_);
  const double total = cv::sum(out)[0];
  if (total > 0) out /= total;
  return out;
}

Result<ModelView> ExtractModelView(const cv::Mat& color_bgr, const cv::Mat& depth,
                                   const cv::Mat& mask, const LinemodParams& params, double scale) {
  if (Status s = params.Validate(); !s.ok()) return s;
  if (color_bgr.empty() || color_bgr.type() != CV_8UC3 || mask.type() != CV_8UC1 ||
      mask.size() != color_bgr.size() || depth.size() != color_bgr.size() ||
      (depth.type() != CV_16UC1 && depth.type() != CV_32FC1))
    return Status::InvalidArgument(
        "view: need CV_8UC3 color, CV_16UC1 mm or CV_32FC1 m depth and CV_8UC1 mask of one size");
  if (!(scale > 0.2 && scale < 5)) return Status::InvalidArgument("view: scale must be in (0.2, 5)");
  const cv::Rect bb = cv::boundingRect(mask);
  if (bb.area() <= 0) return Status::InvalidArgument("view: empty mask");
  // Work on the object's neighbourhood only.
  const int margin = std::max(16, std::max(bb.width, bb.height) / 4);
  const cv::Rect roi = cv::Rect(bb.x - margin, bb.y - margin, bb.width + 2 * margin,
                                bb.height + 2 * margin) &
                       cv::Rect(0, 0, color_bgr.cols, color_bgr.rows);
  cv::Mat color = color_bgr(roi), depth_mm = li::DepthToMillimetres(depth)(roi), m;
  cv::threshold(mask(roi), m, 0, 255, cv::THRESH_BINARY);
  if (scale != 1.0) {
    const cv::Size size(std::max(1, static_cast<int>(std::lround(roi.width * scale))),
                        std::max(1, static_cast<int>(std::lround(roi.height * scale))));
    cv::Mat c2, d2, m2;
    cv::resize(color, c2, size, 0, 0, scale < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
    cv::resize(depth_mm, d2, size, 0, 0, cv::INTER_NEAREST);
    d2.convertTo(d2, CV_16U, 1.0 / scale);  // farther when smaller
    cv::resize(m, m2, size, 0, 0, cv::INTER_NEAREST);
    color = c2;
    depth_mm = d2;
    m = m2;
  }
  // Pad to an aligned size with room for linemod's borders.
  const int align = li::RegionAlignment(params);
  const int border = li::RegionBorder(params);
  const int w = (color.cols + 2 * border + align - 1) / align * align;
  const int h = (color.rows + 2 * border + align - 1) / align * align;
  const int left = (w - color.cols) / 2, top = (h - color.rows) / 2;
  cv::Mat pc, pd, pm;
  cv::copyMakeBorder(color, pc, top, h - color.rows - top, left, w - color.cols - left,
                     cv::BORDER_REPLICATE);
  cv::copyMakeBorder(depth_mm, pd, top, h - color.rows - top, left, w - color.cols - left,
                     cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::copyMakeBorder(m, pm, top, h - color.rows - top, left, w - color.cols - left,
                     cv::BORDER_CONSTANT, cv::Scalar(0));
  return li::ExtractView(params, {pc, pd}, pm);
}

std::vector<std::pair<int, MaskedCrop>> LabelledCrops(const cv::Mat& color, const cv::Mat& depth,
                                                      const cv::Mat& labels, int min_pixels) {
  std::map<int, int> pixels;  // object id -> labelled pixels
  for (int v = 0; v < labels.rows; ++v)
    for (int u = 0; u < labels.cols; ++u)
      if (int id = labels.at<int32_t>(v, u) / 10; id >= 2) ++pixels[id];
  std::vector<std::pair<int, MaskedCrop>> out;
  for (const auto& [id, n] : pixels) {
    if (n < min_pixels) continue;
    MaskedCrop crop;
    crop.color = color;
    crop.depth = depth;
    crop.mask = cv::Mat::zeros(labels.size(), CV_8UC1);
    for (int v = 0; v < labels.rows; ++v)
      for (int u = 0; u < labels.cols; ++u)
        if (labels.at<int32_t>(v, u) / 10 == id) crop.mask.at<uint8_t>(v, u) = 255;
    out.emplace_back(id, std::move(crop));
  }
  return out;
}

Result<std::vector<MaskedCrop>> LoadCrops(const std::string& dir, double depth_scale) {
  if (!(depth_scale > 0)) return Status::InvalidArgument("crops: depth_scale must be positive");
  fs::path color_dir = fs::path(dir) / "color";
  if (!fs::is_directory(color_dir)) color_dir = fs::path(dir) / "rgb";
  if (!fs::is_directory(color_dir))
    return Status::NotFound(fmt::format("{}: no color/ or rgb/ directory", dir));
  std::vector<fs::path> files;
  std::error_code ec;
  for (fs::directory_iterator it(color_dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string ext = it->path().extension().string();
    if (ext == ".png" || ext == ".jpg" || ext == ".jpeg") files.push_back(it->path());
  }
  if (ec) return Status::IoError(fmt::format("{}: cannot list: {}", color_dir.string(), ec.message()));
  std::sort(files.begin(), files.end());
  if (files.empty()) return Status::NotFound(fmt::format("{}: no images", color_dir.string()));
  std::vector<MaskedCrop> crops;
  for (const fs::path& f : files) {
    const std::string stem = f.stem().string();
    const fs::path depth_file = fs::path(dir) / "depth" / (stem + ".png");
    fs::path mask_file = fs::path(dir) / "mask" / (stem + ".png");
    MaskedCrop c;
    c.name = f.string();
    for (const fs::path& p : {depth_file, mask_file})
      if (!fs::exists(p)) return Status::NotFound(fmt::format("{}: missing (for {})", p.string(), c.name));
    c.color = cv::imread(f.string(), cv::IMREAD_COLOR);
    if (c.color.empty()) return Status::Corrupt(fmt::format("{}: cannot decode", f.string()));
    cv::Mat d = cv::imread(depth_file.string(), cv::IMREAD_ANYDEPTH);
    if (d.empty() || d.type() != CV_16UC1)
      return Status::Corrupt(fmt::format("{}: not a 16-bit depth image", depth_file.string()));
    if (depth_scale != 1000.0) d.convertTo(d, CV_16U, 1000.0 / depth_scale);
    c.depth = d;
    c.mask = cv::imread(mask_file.string(), cv::IMREAD_GRAYSCALE);
    if (c.mask.empty()) return Status::Corrupt(fmt::format("{}: cannot decode", mask_file.string()));
    if (c.depth.size() != c.color.size() || c.mask.size() != c.color.size())
      return Status::Corrupt(fmt::format("{}: color, depth and mask differ in size", c.name));
    crops.push_back(std::move(c));
  }
  return crops;
}

Result<ObjectModel> TrainFromCrops(ObjectModel model, const std::vector<MaskedCrop>& crops,
                                   const LinemodParams& params, TrainingStats* stats) {
  const auto t0 = Clock::now();
  if (!IsValidModelName(model.name))
    return Status::InvalidArgument(fmt::format("train: bad model name '{}'", model.name));
  if (Status s = params.Validate(); !s.ok()) return s;
  if (model.type.empty()) model.type = model.name;
  if (model.origin.empty()) model.origin = "crops";
  model.pyramid_levels = params.pyramid_levels();
  model.views.clear();
  HsHistogramAverage hist;
  TrainingStats st;
  for (const MaskedCrop& c : crops) {
    ++st.views_tried;
    Result<ModelView> view = ExtractModelView(c.color, c.depth, c.mask, params);
    if (!view.ok()) {
      if (view.status().IsNotFound()) continue;
      return Status::InvalidArgument(fmt::format("{}: {}", c.name, view.status().message()));
    }
    hist.Add(ComputeHsHistogram(c.color, c.mask));
    model.views.push_back(std::move(view).value());
    ++st.views_ok;
  }
  model.hs_hist = hist.Get();
  st.ms_total = Ms(t0, Clock::now());
  if (stats) *stats = st;
  if (model.views.empty())
    return Status::NotFound(fmt::format("train: no crop of '{}' gave a LINE-MOD template ({} tried)",
                                        model.name, st.views_tried));
  return model;
}

}  // namespace scenekb::perception
