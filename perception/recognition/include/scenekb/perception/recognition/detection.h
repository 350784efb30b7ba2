// Detection: one observation of an object in one frame, by one source
// (paper §3.1: LINE-MOD, LINE-MOD&HS, segmentation). The world model fuses
// detections whose regions intersect into one object.
#pragma once

#include <string>
#include <string_view>

#include <opencv2/core/mat.hpp>

#include "scenekb/perception/frames/geometry.h"

namespace scenekb::perception {

enum class DetectionSource { kLinemod, kLinemodHs, kSegmentation };

inline std::string_view SourceName(DetectionSource s) {
  switch (s) {
    case DetectionSource::kLinemod: return "linemod";
    case DetectionSource::kLinemodHs: return "linemod_hs";
    case DetectionSource::kSegmentation: return "segmentation";
  }
  return "unknown";
}

struct Detection {
  DetectionSource source = DetectionSource::kSegmentation;
  std::string model;     // model name; empty for segmentation-only detections
  // Attributes the source asserts (from the model for LINE-MOD; empty = unknown).
  std::string type, shape, color, material;
  double similarity = 1.0;   // in [0, 1]; 1 for segmentation
  cv::Rect bbox;             // image box
  cv::Mat mask;              // optional CV_8UC1 frame-size mask (may be empty); when
                             // bbox is set too, its non-zero pixels lie inside bbox
  bool has_box = false;      // box below is valid
  Box3 box;                  // support frame
  Eigen::Vector3d position_world = Eigen::Vector3d::Zero();  // centre, world frame
  int segment_id = -1;       // segment this detection came from / was matched to
};

}  // namespace scenekb::perception
