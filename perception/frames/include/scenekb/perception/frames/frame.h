// Frame: one registered RGB-D image pair with its camera model and pose.
//
// Conventions (every source produces exactly this, so later stages never
// convert):
//   color  CV_8UC3, BGR (OpenCV order), width x height
//   depth  CV_32FC1, metres along the optical axis, NaN where there is no data
//          (zero depth from sensors is converted to NaN by the sources)
//   camera frame: x right, y down, z forward (optical frame)
//   world_T_camera: pose of the camera in the world frame. When a source has
//          no poses it is the identity, so the world frame is the camera frame
//          of the first frame (has_pose = false says so).
//
// Thread-safety: a plain value; cv::Mat shares pixel buffers on copy, so clone
// before mutating pixels another thread may read.
#pragma once

#include <cstdint>
#include <string>

#include <Eigen/Geometry>
#include <opencv2/core/mat.hpp>

namespace scenekb::perception {

struct Intrinsics {
  double fx = 525.0;
  double fy = 525.0;
  double cx = 319.5;
  double cy = 239.5;
  int width = 640;
  int height = 480;

  // Pixel (u, v) with depth z (metres) to a camera-frame point.
  Eigen::Vector3d Unproject(double u, double v, double z) const {
    return {(u - cx) * z / fx, (v - cy) * z / fy, z};
  }
  // Camera-frame point to pixel coordinates (no bounds check).
  Eigen::Vector2d Project(const Eigen::Vector3d& p) const {
    return {fx * p.x() / p.z() + cx, fy * p.y() / p.z() + cy};
  }
};

struct Frame {
  cv::Mat color;  // CV_8UC3 BGR
  cv::Mat depth;  // CV_32FC1 metres, NaN = missing
  Intrinsics intrinsics;
  Eigen::Isometry3d world_T_camera = Eigen::Isometry3d::Identity();
  bool has_pose = false;
  int64_t stamp_ns = 0;
  std::string name;  // file name or frame label, for error messages and logs
};

}  // namespace scenekb::perception
