// Training object models (what `scenekb-train` runs):
//   - from rendered views of a described object: the renderer (renderer.h)
//     draws the object alone on a plain support from a view sphere (several
//     distances, elevations and azimuths), noise off by default; each view's
//     object mask (renderer truth) gives one LINE-MOD template, and the views'
//     H-S histograms are averaged;
//   - from real masked RGB-D crops: color + depth + mask images per view.
//
// Thread-safety: free functions without shared state.
#pragma once

#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "scenekb/perception/frame.h"
#include "scenekb/perception/model.h"
#include "scenekb/perception/scene_description.h"
#include "scenekb/status.h"

namespace scenekb::perception {

struct ViewSphere {
  std::vector<double> distances_m = {0.7, 1.0, 1.4};  // camera to object centre
  std::vector<double> elevations_deg = {30, 50};      // above the support plane
  int azimuths = 6;                                   // evenly spaced around the object
  double azimuth_offset_deg = 0;
  int views() const {
    return static_cast<int>(distances_m.size() * elevations_deg.size()) * azimuths;
  }
};

struct TrainingOptions {
  ViewSphere sphere;
  LinemodParams linemod;
  Intrinsics intrinsics;            // of the rendered views (default 640x480, f = 525)
  // Render only a window around the object (same focal length, principal
  // point at its centre): the object is centred in every view, so this gives
  // the same templates at a fraction of the rendering cost.
  bool crop_window = true;
  std::string scenario = "tabletop";  // support drawn under the object: table or ground
  std::string support_color = "";     // default: beige table / grey ground
  bool noise = false;                 // render with the Kinect-like noise model
  uint64_t seed = 1;
};

struct TrainingStats {
  int views_tried = 0;
  int views_ok = 0;      // gave a template (others had too few features)
  double ms_total = 0;
  double ms_render = 0;  // of which rendering
};

// Trains a model of `object` (a renderer primitive; its id is ignored) named
// `name`. Attributes come from the description: type (default the kind),
// shape (ShapeOfKind), color name, material and the true size.
// InvalidArgument for a bad name/description, NotFound when no view gave a
// template (object too small for the distances).
Result<ObjectModel> TrainFromRendering(const std::string& name, const ObjectDesc& object,
                                       const TrainingOptions& options = {},
                                       TrainingStats* stats = nullptr);

// One real masked view: color (CV_8UC3 BGR), depth (CV_16UC1 mm or CV_32FC1
// metres), mask (CV_8UC1, non-zero = object), all the same size.
struct MaskedCrop {
  cv::Mat color, depth, mask;
  std::string name;  // for messages
};

// Reads crops from `dir`: for every image in dir/color (or dir/rgb), the
// same file name in dir/depth (16-bit PNG, `depth_scale` units per metre)
// and dir/mask. Errors name the file (NotFound, Corrupt for undecodable or
// mismatched images).
Result<std::vector<MaskedCrop>> LoadCrops(const std::string& dir, double depth_scale = 1000.0);

// Trains from crops; `attributes` supplies name, type, shape, color,
// material and size (its views and histogram are replaced).
Result<ObjectModel> TrainFromCrops(ObjectModel attributes, const std::vector<MaskedCrop>& crops,
                                   const LinemodParams& params = {}, TrainingStats* stats = nullptr);

// One template view of the object under `mask` in an image of any size
// (the region is padded and aligned for linemod). `scale` != 1 resamples the
// region first (as if the object were 1/scale times as far; depth scaled
// too), which lets one observation cover nearby distances.
// NotFound when the object has too few features.
Result<ModelView> ExtractModelView(const cv::Mat& color_bgr, const cv::Mat& depth,
                                   const cv::Mat& mask, const LinemodParams& params,
                                   double scale = 1.0);

}  // namespace scenekb::perception
