// Training object models (what `scenekb-train` runs) from real masked RGB-D
// crops (color + depth + mask images per view) and single views; training
// from rendered view spheres is sim/render_training.h.
//
// Thread-safety: free functions without shared state.
#pragma once

#include <string>
#include <utility>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/recognition/model.h"
#include "scenekb/status.h"

namespace scenekb::perception {

// Running average of per-view H-S histograms (empty ones are skipped); Get()
// is normalised to sum 1, empty when nothing was added.
class HsHistogramAverage {
 public:
  void Add(const cv::Mat& hist);
  cv::Mat Get() const;

 private:
  cv::Mat sum_;
  int n_ = 0;
};

struct TrainingStats {
  int views_tried = 0;
  int views_ok = 0;      // gave a template (others had too few features)
  double ms_total = 0;
  double ms_render = 0;  // of which rendering
};

// One real masked view: color (CV_8UC3 BGR), depth (CV_16UC1 mm or CV_32FC1
// metres), mask (CV_8UC1, non-zero = object), all the same size.
struct MaskedCrop {
  cv::Mat color, depth, mask;
  std::string name;  // for messages
};

// Reads crops from `dir`: for every image in dir/color (or dir/rgb), the
// same file name in dir/depth (16-bit PNG, `depth_scale` units per metre)
// and dir/mask. Errors name the file (NotFound, Corrupt for undecodable or
// mismatched images).
Result<std::vector<MaskedCrop>> LoadCrops(const std::string& dir, double depth_scale = 1000.0);

// The labelled objects of a capture as crops (mOSD convention: object id =
// label / 10, ids 0 and 1 are background and table), those with at least
// `min_pixels` labelled pixels, by ascending id: {id, crop sharing the
// capture's color and depth}. `labels` is CV_32SC1 of the frame's size.
std::vector<std::pair<int, MaskedCrop>> LabelledCrops(const cv::Mat& color, const cv::Mat& depth,
                                                      const cv::Mat& labels, int min_pixels);

// Trains from crops; `attributes` supplies name, type, shape, color,
// material and size (its views and histogram are replaced).
Result<ObjectModel> TrainFromCrops(ObjectModel attributes, const std::vector<MaskedCrop>& crops,
                                   const LinemodParams& params = {}, TrainingStats* stats = nullptr);

// One template view of the object under `mask` in an image of any size
// (the region is padded and aligned for linemod). `scale` != 1 resamples the
// region first (as if the object were 1/scale times as far; depth scaled
// too), which lets one observation cover nearby distances.
// NotFound when the object has too few features.
Result<ModelView> ExtractModelView(const cv::Mat& color_bgr, const cv::Mat& depth,
                                   const cv::Mat& mask, const LinemodParams& params,
                                   double scale = 1.0);

}  // namespace scenekb::perception
