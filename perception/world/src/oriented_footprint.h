// The footprint rectangle of a segment for the relations (Box3::oriented):
// measured from its points, grown, and turned to a track's yaw. Private to
// the world stage (world_model.cpp).
#pragma once

#include <Eigen/Geometry>
#include <opencv2/core.hpp>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/frames/geometry.h"
#include "scenekb/perception/recognition/detection.h"
#include "scenekb/perception/world/world_model.h"

namespace scenekb::perception::world_internal {

// The oriented rectangle of the points under a segmentation mask (d.mask
// within `rect`, every depth_box_stride-th pixel with depth) in the model
// frame: along yaw_rad (NaN: the minimum-area rectangle of the points'
// footprint), between the depth_box_quantile quantiles along each of its
// axes (the box's robust extent, turned). `visible_lo`/`visible_hi`: the
// same points' axis-aligned extent in x and y; `fill`: the area of their
// footprint's convex hull over the rectangle's (a partly hidden footprint,
// bounded by occlusion lines, fills its rectangle less). False when fewer
// than 10 points.
struct OrientedView {
  OrientedRect rect;
  Eigen::Vector2d visible_lo = Eigen::Vector2d::Zero(), visible_hi = Eigen::Vector2d::Zero();
  double fill = 0;
};
bool OrientedFromDepth(const Detection& d, const cv::Rect& rect, const Frame& frame,
                       const Eigen::Isometry3d& model_T_camera, double yaw_rad,
                       const WorldModelConfig& config, OrientedView* out);

// The yaw (modulo 90 degrees, in (-45, 45]) the segment's vertical faces
// turn to: the normals of its surface (from neighbours face_arm apart on
// the mask, in the model frame) within 15 degrees of horizontal, their
// azimuths folded to a quarter turn, the peak of their histogram and the
// circular mean within 5 degrees of it. False when fewer than 30 such
// normals, or when less than half of them lie within 5 degrees of the peak
// (no two faces at a right angle: a round or crumpled thing).
bool FaceYaw(const Detection& d, const cv::Rect& rect, const Frame& frame,
             const Eigen::Isometry3d& model_T_camera, const WorldModelConfig& config,
             double* yaw_rad);

// Grows an oriented rectangle just enough to hold point p (its axes kept).
void GrowToHold(OrientedRect* r, const Eigen::Vector2d& p);

// The rectangle turned by a multiple of 90 degrees (its extents swapped for
// an odd one) so that its yaw is within 45 degrees of `yaw_rad`: a
// rectangle's yaw is defined modulo 90 degrees when its extents may swap.
OrientedRect AlignYaw(OrientedRect r, double yaw_rad);

}  // namespace scenekb::perception::world_internal
