// Which of this frame's segments shows which believed object: for drawing
// KB ids on images (the live view, scenekb-eval's annotated frames).
#pragma once

#include <Eigen/Geometry>
#include <vector>

#include "scenekb/perception/frames/geometry.h"

namespace scenekb::perception {

// For each object box (support frame), the index of its segment (centroid in
// the camera frame), or -1. An object's segment is the one whose centroid is
// nearest its box centre, within half the box's largest extent plus 3 cm (the
// box's hidden base is completed; the centroid sees only the visible part);
// each segment goes to at most one object, nearest pairs first.
std::vector<int> MatchObjectsToSegments(const std::vector<Box3>& object_boxes,
                                        const std::vector<Eigen::Vector3d>& segment_centers,
                                        const Eigen::Isometry3d& camera_T_support);

}  // namespace scenekb::perception
