// UnknownObjectReasoner: models for objects no model explains (paper §3.2,
// lifelong learning of models).
//
// For a segment that no detection explains:
//   - LINE-MOD templates are made automatically from its mask and depth
//     (plus resampled copies, so it is found again a little nearer or
//     farther), and its H-S histogram;
//   - shape: the known models' templates are matched on the segment,
//     resampled to each template's size; the most similar model whose match
//     covers the segment, above half the recognition threshold, gives the
//     shape; else, given the support plane, the class of the segment's own
//     geometry (FitSegmentGeometry: prism, cylinder or sphere); else `none`;
//   - color: H-S correlation of the segment against the known models'
//     histograms; the best above 0.2 gives the color; else the color name
//     of the segment's own pixels (ColorNameOfPixels);
//   - size: the segment's support-frame box;
//   - the model (named unknown_N) is added to the library, which saves it,
//     so it is recognised as itself from then on and survives a restart.
//
// "Known" models are those not learned this way (ObjectModel::learned).
//
// Thread-safety: Learn() modifies the library; callers serialise it with
// other users of the library.
#pragma once

#include <atomic>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/recognition/detection.h"
#include "scenekb/perception/recognition/model.h"
#include "scenekb/perception/recognition/model_library.h"
#include "scenekb/perception/segmentation/segment.h"
#include "scenekb/status.h"

namespace scenekb::perception {

// The geometry of a segment's points standing on `support` (support frame,
// z up): its shape class and oriented extents in the support plane.
// Boxes and cylinders seen from above show their flat top whole, and their
// vertical sides project onto its outline; a sphere shows a small cap whose
// outline is well inside the footprint of its visible sides. So:
//   top band = points within top_band_m of the top (the top face: mixed
//   depth-edge pixels lie lower and drop out);
//   sphere   if the top band's extent is below sphere_cap_ratio of the whole
//            footprint's (2-98 % quantiles along its principal axes);
//   cylinder if the top band's convex hull fills its enclosing circle by
//            round_fill or more (a disc fills it; no rectangle fills more
//            than 2/pi = 0.64 of it, a square);
//   prism    otherwise.
// Extents: prism — the top band's minimum-area rectangle (length >= width;
// yaw of the length axis about z), cylinder — its enclosing circle's
// diameter twice, sphere — the height; height = the top's height above the
// plane (objects rest on something; a base hidden behind another object is
// not measured). NotFound when fewer than min_points points lie above the
// plane.
struct GeometryFit {
  std::string shape;                                  // prism, cylinder, sphere
  Eigen::Vector3d size = Eigen::Vector3d::Zero();     // length, width, height (m)
  double yaw_rad = 0;                                 // of the length axis, support frame
  Eigen::Vector2d center_xy = Eigen::Vector2d::Zero();  // footprint centre, support frame
  double fill = 0, cap_ratio = 0;  // the measures that decided (fill: of the circle)
};
struct GeometryFitConfig {
  double top_band_m = 0.012;
  double min_height_m = 0.008;  // points below this height are the table
  double sphere_cap_ratio = 0.75;
  double round_fill = 0.8;
  int min_points = 40;
  int stride = 2;  // pixel stride
};
Result<GeometryFit> FitSegmentGeometry(const Frame& frame, const Segment& segment,
                                       const SupportPlane& support,
                                       const GeometryFitConfig& config = {});

struct UnknownObjectConfig {
  double recognition_threshold = 0.8;  // shape needs > half of it (paper)
  double shape_factor = 0.5;
  double color_threshold = 0.2;        // best H-S correlation must exceed it
  // A known model's match "covers" the segment when the boxes' IoU is at least this.
  double shape_min_iou = 0.5;
  std::string name_prefix = "unknown_";
  // Resampling factors for the learned templates (1 = as observed).
  std::vector<double> scales = {0.87, 1.0, 1.15};
  // A detection explains a segment when it is attached to it
  // (Detection::segment_id) or covers this fraction of the segment's box.
  double explained_iou = 0.3;
  // Whether a LINE-MOD match the H-S check rejected (source linemod) still
  // explains a segment. Off: a same-shape object of another color is a new
  // object to learn (the world model still gets the unverified detection).
  bool unverified_explains = false;
  // Without a similar known model, the color is named from the segment's
  // own pixels (ColorNameOfPixels); off: `none`.
  bool color_from_pixels = true;
  // Without a similar known model, the shape is the class of the segment's
  // geometry (FitSegmentGeometry; needs the support plane); off: `none`.
  bool shape_from_geometry = true;
  GeometryFitConfig geometry;
  // Shape comparison is size-normalised: the segment is resampled so that it
  // has the image size of each known template (steps of this factor, within
  // [1/max_scale, max_scale]); a small box is compared with a big box's
  // templates, a small ball with a beach ball's.
  double scale_step = 1.15;
  double max_scale = 4.0;
  // Pruning (issue 15). Per scale, only the templates whose box can cover
  // the segment (the IoU of their sizes and top-left positions can reach
  // shape_min_iou: what the answer needs, an exact bound) and, coarse to
  // fine, each one's coarsest-level LINE-MOD score where its refinement can
  // reach a covering position; then the full refinement best coarse score
  // first, until the best covering match found so far is above the next
  // template's coarse score plus prune_coarse_slack (similarity, 0-1: the
  // coarse level, at half resolution with twice the spreading, scores
  // higher; no refined score was seen more than 0.017 above its coarse one,
  // against 110 trained models on tabletop_ten). Candidates below what can
  // still win are not refined either, refined positions below the best
  // match so far are given up, a scale after the best match's has to beat
  // it (the earliest scale's of equal matches is the answer), and a first
  // best match comes from every 16th template, so that the coarse level of
  // all the others keeps only candidates that can reach it. Should the
  // best match found not be the answer (de-duplicated away), the search is
  // run again without these bounds. The answer is the best covering
  // match, as without pruning (tests/perception/recognition/
  // unknown_reasoning_test.cpp compares both on rendered scenes and mOSD
  // captures). The comparison is size-normalised, so metric size does not
  // prune it, and color is another question (the histograms below). Off:
  // every template of about the segment's size at every scale, matched by
  // cv::linemod (the reference).
  bool prune = true;
  double prune_coarse_slack = 0.05;
  LinemodParams linemod;

  static UnknownObjectConfig Ground();    // recognition threshold 0.8
  static UnknownObjectConfig Tabletop();  // 0.9
};

struct LearnedObject {
  ObjectModel model;         // as added to the library
  std::string shape_model;   // the known model that gave the shape ("" = none)
  double shape_similarity = 0;  // its best match similarity on the segment
  std::string color_model;   // the known model that gave the color ("" = none)
  double color_correlation = 0;
  std::optional<GeometryFit> geometry;  // when fitted (a support plane was given)
};

// The KB color name (the renderer's palette: red, green, blue, yellow, pink,
// purple, orange, brown, beige, white, black, grey) of the masked pixels of
// a BGR image, from hue, saturation and value: the circular mean hue of the
// saturated, lit pixels when they are at least a third of the mask (else
// white/grey/black from the value), so shading and specular highlights do
// not change the name. "none" for fewer than 20 pixels or bad input.
std::string ColorNameOfPixels(const cv::Mat& bgr, const cv::Mat& mask);

class UnknownObjectReasoner {
 public:
  explicit UnknownObjectReasoner(UnknownObjectConfig config = {});
  const UnknownObjectConfig& config() const { return config_; }

  // Ids of the segments no detection explains.
  std::vector<int> UnexplainedSegments(const SegmentationResult& segmentation,
                                       const std::vector<Detection>& detections) const;

  // Reasons out the attributes of the object in `segment` of `frame`,
  // creates its model and adds it to `library` (saved when the library has a
  // directory). InvalidArgument for a bad frame/segment; NotFound when the
  // segment has too few features for a template; errors of saving.
  Result<LearnedObject> Learn(const Frame& frame, const Segment& segment, ModelLibrary& library) const;
  // The same with the attributes already reasoned (e.g. when the object was
  // first seen: Reason() costs a match of every known template): `reasoned`
  // gives shape, color and their provenance; the histogram and size come
  // from this segment. Skips the reasoning.
  Result<LearnedObject> Learn(const Frame& frame, const Segment& segment, ModelLibrary& library,
                              const LearnedObject& reasoned) const;

  // The attribute reasoning alone (no model creation, library unchanged).
  // `support` (the frame's support plane, camera frame) enables the shape
  // from geometry when no model is similar.
  Result<LearnedObject> Reason(const Frame& frame, const Segment& segment,
                               const ModelLibrary& library,
                               const SupportPlane* support = nullptr) const;
  // The same against `models` (e.g. a snapshot of a library's models taken
  // on the thread that owns the library; the learned ones are skipped).
  // `stop` (optional), when set by another thread, ends the shape search
  // early with Unavailable (a worker shutting down).
  Result<LearnedObject> Reason(const Frame& frame, const Segment& segment,
                               const std::vector<std::shared_ptr<const ObjectModel>>& models,
                               const SupportPlane* support = nullptr,
                               const std::atomic<bool>* stop = nullptr) const;

  // Learn()'s model without a library: `reasoned`'s attributes, this
  // segment's templates (config().scales), histogram and size; name and type
  // empty (the library's owner names it, ModelLibrary::NextName, and adds
  // it). Pure: safe on any thread. Errors as Learn()'s, saving aside.
  Result<LearnedObject> MakeModel(const Frame& frame, const Segment& segment,
                                  const LearnedObject& reasoned) const;

 private:
  // The shape matcher (a Recognizer over the known models, any scale) is
  // built once per set of known models and reused: building it costs as
  // much as the matching. Shared by copies; guarded by its own mutex.
  struct ShapeMatcherCache;
  // The shape of `segment` (out->model.shape, shape_model,
  // shape_similarity) from the known models: the reference search and the
  // pruned one (UnknownObjectConfig::prune).
  Status ShapeSearch(const Frame& frame, const Segment& segment,
                     const std::vector<std::shared_ptr<const ObjectModel>>& known,
                     const std::atomic<bool>* stop, LearnedObject* out) const;
  Status ShapeSearchPruned(const Frame& frame, const Segment& segment,
                           const std::vector<std::shared_ptr<const ObjectModel>>& known,
                           const std::atomic<bool>* stop, LearnedObject* out) const;
  UnknownObjectConfig config_;
  std::shared_ptr<ShapeMatcherCache> cache_;
};

}  // namespace scenekb::perception
