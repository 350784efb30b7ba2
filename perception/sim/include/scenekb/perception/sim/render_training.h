// Training object models from rendered views of a described object: the
// renderer (renderer.h) draws the object alone on a plain support from a view
// sphere (several distances, elevations and azimuths), noise off by default;
// each view's object mask (renderer truth) gives one LINE-MOD template, and
// the views' H-S histograms are averaged.
//
// Thread-safety: free functions without shared state.
#pragma once

#include <string>
#include <vector>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/recognition/model.h"
#include "scenekb/perception/recognition/training.h"
#include "scenekb/perception/sim/scene_description.h"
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

// Trains a model of `object` (a renderer primitive; its id is ignored) named
// `name`. Attributes come from the description: type (default the kind),
// shape (ShapeOfKind), color name, material and the true size.
// InvalidArgument for a bad name/description, NotFound when no view gave a
// template (object too small for the distances).
Result<ObjectModel> TrainFromRendering(const std::string& name, const ObjectDesc& object,
                                       const TrainingOptions& options = {},
                                       TrainingStats* stats = nullptr);

}  // namespace scenekb::perception
