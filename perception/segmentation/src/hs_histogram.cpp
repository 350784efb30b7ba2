#include "scenekb/perception/segmentation/hs_histogram.h"

#include <opencv2/imgproc.hpp>

namespace scenekb::perception {

namespace {

// The L1-normalised H-S histogram of the HSV pixels of `hsv` where `mask` is
// non-zero (empty = all).
cv::Mat HsHistogramOfHsv(const cv::Mat& hsv, const cv::Mat& mask, const HsHistogramParams& params) {
  const int channels[] = {0, 1};
  const int sizes[] = {params.h_bins, params.s_bins};
  const float h_range[] = {0, 180};
  const float s_range[] = {0, 256};
  const float* ranges[] = {h_range, s_range};
  cv::Mat hist;
  cv::calcHist(&hsv, 1, channels, mask, hist, 2, sizes, ranges, true, false);
  double total = cv::sum(hist)[0];
  if (total > 0) hist /= total;
  return hist;
}

}  // namespace

cv::Mat ComputeHsHistogram(const cv::Mat& color_bgr, const cv::Mat& mask,
                           const HsHistogramParams& params) {
  cv::Mat hsv;
  cv::cvtColor(color_bgr, hsv, cv::COLOR_BGR2HSV);
  return HsHistogramOfHsv(hsv, mask, params);
}

cv::Mat ComputeHsHistogram(const cv::Mat& color_bgr, const std::vector<int>& pixels,
                           const HsHistogramParams& params) {
  // The listed pixels side by side in one row: converted and counted alone
  // (both are per pixel, so the counts are those of the masked image).
  if (pixels.empty()) return cv::Mat::zeros(params.h_bins, params.s_bins, CV_32F);
  cv::Mat bgr(1, static_cast<int>(pixels.size()), CV_8UC3), hsv;
  cv::Vec3b* const out = bgr.ptr<cv::Vec3b>(0);
  const int w = color_bgr.cols;
  int v = 0;  // (pixels ascend: rows only advance)
  const cv::Vec3b* row = color_bgr.ptr<cv::Vec3b>(0);
  for (size_t j = 0; j < pixels.size(); ++j) {
    const int i = pixels[j];
    if (i >= (v + 1) * w) {
      v = i / w;
      row = color_bgr.ptr<cv::Vec3b>(v);
    }
    out[j] = row[i - v * w];
  }
  cv::cvtColor(bgr, hsv, cv::COLOR_BGR2HSV);
  return HsHistogramOfHsv(hsv, cv::Mat(), params);
}

double CompareHsHistograms(const cv::Mat& a, const cv::Mat& b) {
  if (a.empty() || b.empty() || a.size != b.size || a.type() != b.type()) return 0.0;
  return cv::compareHist(a, b, cv::HISTCMP_CORREL);
}

}  // namespace scenekb::perception
