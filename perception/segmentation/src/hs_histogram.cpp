#include "scenekb/perception/segmentation/hs_histogram.h"

#include <opencv2/imgproc.hpp>

namespace scenekb::perception {

cv::Mat ComputeHsHistogram(const cv::Mat& color_bgr, const cv::Mat& mask,
                           const HsHistogramParams& params) {
  cv::Mat hsv;
  cv::cvtColor(color_bgr, hsv, cv::COLOR_BGR2HSV);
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

double CompareHsHistograms(const cv::Mat& a, const cv::Mat& b) {
  if (a.empty() || b.empty() || a.size != b.size || a.type() != b.type()) return 0.0;
  return cv::compareHist(a, b, cv::HISTCMP_CORREL);
}

}  // namespace scenekb::perception
