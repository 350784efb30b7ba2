// Segment: one object candidate found by segmentation (paper §3.2).
#pragma once

#include <vector>

#include <opencv2/core/mat.hpp>

#include "scenekb/perception/frames/geometry.h"

namespace scenekb::perception {

struct Segment {
  int id = 0;               // 1..N within one frame (0 = no segment in label images)
  cv::Mat mask;             // CV_8UC1, frame size, 255 inside
  cv::Rect bbox;            // image bounding box of the mask
  std::vector<int> indices; // point indices (v * width + u) of the segment
  Box3 box;                 // axis-aligned box in the support frame
  Eigen::Vector3d center_camera = Eigen::Vector3d::Zero();  // centroid, camera frame
  cv::Mat hs_hist;          // CV_32F H-S histogram, normalised (see hs_histogram.h)
};

struct SegmentationResult {
  bool has_support = false;
  SupportPlane support;                 // the table or ground plane
  std::vector<SupportPlane> planes;     // all large planes found (support first)
  std::vector<Segment> segments;
  // Stage timings in milliseconds, for the benchmark and --verbose output.
  double ms_normals = 0, ms_planes = 0, ms_clusters = 0, ms_features = 0;
};

}  // namespace scenekb::perception
