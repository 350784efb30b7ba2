// Private helpers around cv::linemod (OpenCV 4.6 contrib rgbd) shared by
// model I/O, training, recognition and unknown-object learning. They keep
// every call inside what linemod handles safely:
//   - images are continuous, CV_8UC3 BGR + CV_16UC1 millimetres, in that order;
//   - width and height are multiples of RegionAlignment() (linemod needs
//     (size >> l) % T[l] == 0 at every level, and SIGSEGVs on widths that
//     are not multiples of 16);
//   - a region is at least the template size plus 8·T[0] pixels on each side
//     (the local refinement reads 16 x 16 cells around each candidate);
//   - templates have 1..63 features per modality.
#pragma once

#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>
#include <opencv2/rgbd/linemod.hpp>

#include "scenekb/perception/frame.h"
#include "scenekb/perception/model.h"
#include "scenekb/status.h"

namespace scenekb::perception::linemod_internal {

inline constexpr int kNumModalities = 2;  // ColorGradient, DepthNormal

cv::Ptr<cv::linemod::Detector> MakeDetector(const LinemodParams& params);
// A detector with the two modalities and `levels` pyramid levels, for reading
// and writing templates (thresholds do not matter there).
cv::Ptr<cv::linemod::Detector> MakeIoDetector(int levels);

// Image sizes handed to linemod are multiples of this.
int RegionAlignment(const LinemodParams& params);
// Extra pixels each side of a template that a matching region needs.
int RegionBorder(const LinemodParams& params);

// Depth in metres (CV_32F, NaN = missing) or CV_16U millimetres to CV_16U
// millimetres (0 = missing).
cv::Mat DepthToMillimetres(const cv::Mat& depth);

// Color and depth padded (replicate / zero) to aligned dimensions.
struct LinemodImage {
  cv::Mat color;     // CV_8UC3, padded
  cv::Mat depth_mm;  // CV_16UC1, padded
  cv::Size original; // size before padding
};
Result<LinemodImage> PrepareImage(const cv::Mat& color_bgr, const cv::Mat& depth,
                                  const LinemodParams& params);

// An aligned rectangle inside `image` (itself aligned) that contains as much
// of `want` as fits and is at least `min_size`; centred on `want`.
cv::Rect FitRegion(const cv::Rect& want, cv::Size min_size, cv::Size image, int align);

// Continuous copies of a region, ready for Detector::match/addTemplate.
std::vector<cv::Mat> Sources(const LinemodImage& image, const cv::Rect& region);

// "" when the template pyramid is safe to match; else what is wrong.
std::string CheckTemplates(const std::vector<cv::linemod::Template>& templates, int levels);

// Median of the valid depths (metres) of `depth_mm` under `mask`; 0 if none.
double MedianDepthM(const cv::Mat& depth_mm, const cv::Mat& mask);

// Extracts one template view from an aligned image where `mask` (CV_8UC1,
// same size) marks the object. NotFound when the object has too few
// features for the configured counts (too small, too little contrast).
// `box` (optional) receives the template box in the sources' coordinates.
Result<ModelView> ExtractView(const LinemodParams& params, const std::vector<cv::Mat>& sources,
                              const cv::Mat& mask, cv::Rect* box = nullptr);

// Level-0 quantized orientations of one region, spread by T (what
// cv::linemod computes its response maps from), one image per modality in
// the detector's order. For re-scoring a match with some features ignored.
struct QuantizedRegion {
  cv::Rect region;              // frame (padded image) coordinates
  std::vector<cv::Mat> spread;  // CV_8UC1, bit l = orientation l within T pixels
};
Result<QuantizedRegion> QuantizeRegion(const cv::linemod::Detector& detector,
                                       const LinemodImage& image, const cv::Rect& region,
                                       const cv::Mat& mask, int T);

// cv::linemod's similarity in [0, 1] of a view's level-0 templates (one per
// modality) with their box's top-left at `pos` (frame coordinates),
// counting only the features where `ignore` (frame-size CV_8UC1, may be
// empty) is zero; `visible` gets the fraction of features counted.
double ScoreTemplates(const QuantizedRegion& q, const std::vector<cv::linemod::Template>& templates,
                      cv::Point pos, const cv::Mat& ignore, double* visible);

}  // namespace scenekb::perception::linemod_internal
