// Field of view f_ij of Formula 2 (paper §3.1): is an object expected to be
// seen in this frame? It is when its support-frame box
//   1. lies in front of the camera and projects inside the image (all eight
//      corners, minus a margin, when require_full_box; else its centre),
//   2. has its centre within [min_range, max_range] of the camera along the
//      optical axis (the range the sensor recognises at, default 2 m), and
//   3. is not occluded: depth samples over the central part of its projected
//      box must reach its front (depth >= nearest-corner depth -
//      occlusion_margin) for at least min_visible_fraction of the samples.
//      Missing depth (NaN/0) counts as not visible, so a region the sensor
//      cannot measure never makes an object "expected".
// An empty depth image skips test 3.
//
// Thread-safety: pure functions.
#pragma once

#include <Eigen/Geometry>
#include <opencv2/core/mat.hpp>
#include <opencv2/core/types.hpp>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/frames/geometry.h"
#include "scenekb/status.h"

namespace scenekb::perception {

struct FieldOfViewConfig {
  double min_range = 0.3;          // m, along the optical axis
  double max_range = 2.0;          // m, recognition range (paper: 2 m)
  int image_margin_px = 4;         // corners must be this far inside the image
  bool require_full_box = true;    // partly visible objects are not expected
  double occlusion_margin = 0.03;  // m: depth this much nearer than the box occludes it
  double min_visible_fraction = 0.5;
  int samples_per_axis = 7;    // depth samples: samples_per_axis² over the region
  double sample_region = 0.5;  // central fraction (per axis) of the projected box

  // Invalid: non-finite or negative ranges, min_range >= max_range, fractions
  // outside [0,1] (sample_region in (0,1]), samples_per_axis < 1.
  Status Validate() const;
};

struct ViewCheck {
  enum class Reason { kInView, kBehind, kOutOfRange, kOutsideImage, kOccluded };
  bool in_view = false;
  Reason reason = Reason::kBehind;
  cv::Rect2d projected;         // image box of the eight projected corners
  double center_depth = 0;      // m, camera z of the box centre
  double front_depth = 0;       // m, camera z of the nearest corner
  double visible_fraction = 1;  // of the depth samples (1 when not tested)
};

const char* ReasonName(ViewCheck::Reason r);

// Depth at (u, v) in metres from a CV_32FC1 (metres) or CV_16UC1 (mm) image;
// NaN when missing, zero or out of bounds.
double DepthAt(const cv::Mat& depth, int u, int v);

// camera_T_support maps support-frame points into the camera (optical) frame.
// `depth` may be empty (no occlusion test).
ViewCheck CheckFieldOfView(const Box3& box, const Eigen::Isometry3d& camera_T_support,
                           const Intrinsics& intrinsics, const cv::Mat& depth,
                           const FieldOfViewConfig& config);

}  // namespace scenekb::perception
