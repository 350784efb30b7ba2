// H-S histograms: of a masked image and of the same pixels listed by index.
#include <gtest/gtest.h>

#include <random>
#include <vector>

#include <opencv2/core.hpp>

#include "scenekb/perception/segmentation/hs_histogram.h"

namespace scenekb::perception {
namespace {

// Every bin of two CV_32F histograms, bit for bit.
void ExpectSameBins(const cv::Mat& a, const cv::Mat& b) {
  ASSERT_EQ(a.type(), CV_32F);
  ASSERT_EQ(b.type(), CV_32F);
  ASSERT_EQ(a.rows, b.rows);
  ASSERT_EQ(a.cols, b.cols);
  for (int r = 0; r < a.rows; ++r) {
    for (int c = 0; c < a.cols; ++c) {
      EXPECT_EQ(a.at<float>(r, c), b.at<float>(r, c)) << "bin " << r << "," << c;
    }
  }
}

// A noisy color image with a blob of another hue, a mask over part of it and
// the mask's pixels listed by index.
TEST(HsHistogram, ListedPixelsGiveTheMaskedHistogram) {
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> noise(0, 255);
  cv::Mat color(48, 64, CV_8UC3), mask = cv::Mat::zeros(48, 64, CV_8UC1);
  std::vector<int> pixels;
  for (int v = 0; v < color.rows; ++v) {
    for (int u = 0; u < color.cols; ++u) {
      const bool blob = (u - 40) * (u - 40) + (v - 20) * (v - 20) < 150;
      color.at<cv::Vec3b>(v, u) = blob ? cv::Vec3b(30, 40, static_cast<uint8_t>(200 + noise(rng) % 56))
                                       : cv::Vec3b(static_cast<uint8_t>(noise(rng)),
                                                   static_cast<uint8_t>(noise(rng)),
                                                   static_cast<uint8_t>(noise(rng)));
      if (u > 20 && (blob || noise(rng) < 64)) {
        mask.at<uint8_t>(v, u) = 255;
        pixels.push_back(v * color.cols + u);
      }
    }
  }
  ASSERT_GT(pixels.size(), 100u);
  const cv::Mat masked = ComputeHsHistogram(color, mask);
  ExpectSameBins(masked, ComputeHsHistogram(color, pixels));
  // A region of interest (a segment's box): indices within the full image.
  const cv::Rect box(16, 4, 40, 40);
  std::vector<int> in_box;
  for (int i : pixels) {
    const int v = i / color.cols, u = i % color.cols;
    if (box.contains(cv::Point(u, v))) in_box.push_back(i);
  }
  ExpectSameBins(ComputeHsHistogram(color(box), mask(box)), ComputeHsHistogram(color, in_box));
  // The histogram is not that of the whole image.
  EXPECT_GT(cv::norm(masked, ComputeHsHistogram(color, cv::Mat()), cv::NORM_L1), 0.1);
}

TEST(HsHistogram, NoPixelsGiveAnEmptyMasksZeros) {
  const cv::Mat color(8, 8, CV_8UC3, cv::Scalar(10, 200, 30));
  const cv::Mat none = ComputeHsHistogram(color, std::vector<int>{});
  ExpectSameBins(ComputeHsHistogram(color, cv::Mat::zeros(8, 8, CV_8UC1)), none);
  EXPECT_EQ(cv::countNonZero(none), 0);
}

}  // namespace
}  // namespace scenekb::perception
