// Hue-Saturation histograms (paper §3.1: V is ignored, it depends on the
// lighting). Used by segmentation (one per segment), recognition (verifying
// LINE-MOD matches, correlation >= 0.3) and unknown-object colour reasoning
// (best correlation > 0.2).
#pragma once

#include <vector>

#include <opencv2/core/mat.hpp>

namespace scenekb::perception {

struct HsHistogramParams {
  int h_bins = 30;  // hue 0..180 (OpenCV 8-bit HSV)
  int s_bins = 32;  // saturation 0..256
};

// H-S histogram of the BGR pixels of `color` where `mask` is non-zero
// (CV_8UC1, same size; empty = whole image). CV_32F, h_bins x s_bins,
// L1-normalised (sums to 1; all zero if the mask is empty).
cv::Mat ComputeHsHistogram(const cv::Mat& color_bgr, const cv::Mat& mask,
                           const HsHistogramParams& params = {});

// The same histogram of the pixels listed by index (row-major, ascending,
// within `color`), without a mask: converts and counts only those pixels.
cv::Mat ComputeHsHistogram(const cv::Mat& color_bgr, const std::vector<int>& pixels,
                           const HsHistogramParams& params = {});

// Correlation (cv::HISTCMP_CORREL) of two histograms from ComputeHsHistogram;
// in [-1, 1]. Returns 0 if either is empty or they differ in shape.
double CompareHsHistograms(const cv::Mat& a, const cv::Mat& b);

}  // namespace scenekb::perception
