// Segments straight from the renderer's per-pixel object ids, so that
// recognition and unknown-object reasoning are tested (and benchmarked) on
// their own, whatever the segmenter does. Used by tests and bench/.
#pragma once

#include <utility>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "scenekb/perception/segmentation/hs_histogram.h"
#include "scenekb/perception/segmentation/segment.h"
#include "scenekb/perception/sim/renderer.h"

namespace scenekb::testing {

// One segment per truth object with at least `min_pixels` visible pixels.
inline perception::SegmentationResult TruthSegments(const perception::RenderedFrame& rf,
                                                    int min_pixels = 50) {
  perception::SegmentationResult seg;
  seg.has_support = true;
  seg.support = rf.truth.support;
  for (const perception::ObjectTruth& o : rf.truth.objects) {
    cv::Mat mask = rf.object_ids == o.label;
    if (cv::countNonZero(mask) < min_pixels) continue;
    perception::Segment s;
    s.id = o.label;
    s.mask = mask;
    s.bbox = cv::boundingRect(mask);
    s.box = o.box;
    s.center_camera = rf.truth.world_T_camera.inverse() * o.box.center;
    s.hs_hist = perception::ComputeHsHistogram(rf.frame.color, mask);
    seg.segments.push_back(std::move(s));
  }
  return seg;
}

}  // namespace scenekb::testing
