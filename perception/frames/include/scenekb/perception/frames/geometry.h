// Small geometric value types shared by segmentation, recognition, the world
// model and relations. No PCL here (PCL stays inside the .cpp files of the stages).
#pragma once

#include <Eigen/Geometry>

namespace scenekb::perception {

// Axis-aligned box in the support frame (origin on the support plane, z up
// along the plane normal, x/y in the plane).
struct Box3 {
  Eigen::Vector3d center = Eigen::Vector3d::Zero();  // metres
  Eigen::Vector3d size = Eigen::Vector3d::Zero();    // full extents, metres

  Eigen::Vector3d min() const { return center - size / 2; }
  Eigen::Vector3d max() const { return center + size / 2; }
  double bottom() const { return center.z() - size.z() / 2; }
  double top() const { return center.z() + size.z() / 2; }
};

// The support surface (table or ground) found in a frame.
struct SupportPlane {
  // Plane in the camera frame: n . p + d = 0, |n| = 1, n pointing towards the
  // camera (so "up" for a table seen from above).
  Eigen::Vector3d normal_camera = Eigen::Vector3d(0, -1, 0);
  double d_camera = 0.0;
  // Rigid transform from camera frame to support frame (z = height above
  // the plane). support_T_camera * p_camera = p_support.
  Eigen::Isometry3d support_T_camera = Eigen::Isometry3d::Identity();
  size_t inliers = 0;
};

}  // namespace scenekb::perception
