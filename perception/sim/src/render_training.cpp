// Training object models from rendered views of a described object (what
// `scenekb-train render` runs): the renderer draws the object alone on a
// plain support from a view sphere; each view's object mask (renderer truth)
// gives one LINE-MOD template, and the views' H-S histograms are averaged.
#include "scenekb/perception/sim/render_training.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include <fmt/format.h>
#include <opencv2/core.hpp>

#include "scenekb/perception/segmentation/hs_histogram.h"
#include "scenekb/perception/sim/renderer.h"

namespace scenekb::perception {

namespace {

using Clock = std::chrono::steady_clock;
double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

}  // namespace

Result<ObjectModel> TrainFromRendering(const std::string& name, const ObjectDesc& object,
                                       const TrainingOptions& options, TrainingStats* stats) {
  const auto t0 = Clock::now();
  if (!IsValidModelName(name))
    return Status::InvalidArgument(fmt::format("train: bad model name '{}'", name));
  if (Status s = options.linemod.Validate(); !s.ok()) return s;
  if (options.sphere.views() <= 0) return Status::InvalidArgument("train: the view sphere has no views");
  if (options.scenario != "tabletop" && options.scenario != "ground")
    return Status::InvalidArgument("train: scenario must be tabletop or ground");

  SceneDescription scene;
  scene.name = "train_" + name;
  scene.scenario = options.scenario;
  scene.support.kind = options.scenario == "ground" ? "ground" : "table";
  scene.support.texture = "none";
  scene.support.extent = {8.0, 8.0};
  scene.support.color_name = !options.support_color.empty() ? options.support_color
                             : options.scenario == "ground" ? "grey"
                                                            : "beige";
  if (!ColorByName(scene.support.color_name, &scene.support.rgb))
    return Status::InvalidArgument(fmt::format("train: unknown support color '{}'", scene.support.color_name));
  scene.intrinsics = options.intrinsics;
  if (options.crop_window && !options.sphere.distances_m.empty()) {
    const double radius = 0.5 * (object.kind == PrimitiveKind::kSphere
                                     ? object.size.x() * std::sqrt(3.0)
                                     : object.size.norm());
    const double nearest = *std::min_element(options.sphere.distances_m.begin(),
                                             options.sphere.distances_m.end());
    if (nearest > radius * 1.2) {
      const double px = std::max(options.intrinsics.fx, options.intrinsics.fy) * radius /
                        (nearest - radius);
      const int side = static_cast<int>(std::ceil((2.6 * px + 96) / 32.0)) * 32;
      Intrinsics& in = scene.intrinsics;
      in.width = std::min(options.intrinsics.width, side);
      in.height = std::min(options.intrinsics.height, side);
      in.cx = in.width / 2.0 - 0.5;
      in.cy = in.height / 2.0 - 0.5;
    }
  }
  scene.noise.enabled = options.noise;
  scene.noise.seed = options.seed;
  ObjectDesc obj = object;
  obj.id = "object";
  obj.on.clear();
  obj.position = Eigen::Vector3d::Zero();
  scene.objects = {obj};
  const double height = obj.kind == PrimitiveKind::kSphere ? obj.size.x() : obj.size.z();
  const Eigen::Vector3d target(0, 0, height / 2);
  const ViewSphere& vs = options.sphere;
  for (double r : vs.distances_m) {
    for (double el : vs.elevations_deg) {
      for (int a = 0; a < vs.azimuths; ++a) {
        const double az = (vs.azimuth_offset_deg + 360.0 * a / vs.azimuths) * M_PI / 180.0;
        const double e = el * M_PI / 180.0;
        const Eigen::Vector3d pos =
            target + r * Eigen::Vector3d(std::cos(e) * std::cos(az), std::cos(e) * std::sin(az), std::sin(e));
        scene.trajectory.push_back(LookAt(pos, target));
      }
    }
  }
  Result<std::unique_ptr<Renderer>> renderer = Renderer::Create(scene);
  if (!renderer.ok()) return renderer.status();
  const ObjectTruth& truth = (*renderer)->objects().at(0);

  ObjectModel model;
  model.name = name;
  model.type = object.type.empty() ? PrimitiveKindName(object.kind) : object.type;
  model.shape = ShapeOfKind(object.kind);
  model.color = object.color_name.empty() ? "none" : object.color_name;
  model.material = object.material.empty() ? "none" : object.material;
  model.size = truth.box.size;
  model.origin = "rendered";
  model.pyramid_levels = options.linemod.pyramid_levels();

  HsHistogramAverage hist;
  TrainingStats st;
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    const auto tr = Clock::now();
    RenderedFrame rf = (*renderer)->Render(i);
    st.ms_render += Ms(tr, Clock::now());
    ++st.views_tried;
    cv::Mat mask = rf.object_ids == 1;
    if (cv::countNonZero(mask) < 64) continue;
    hist.Add(ComputeHsHistogram(rf.frame.color, mask));
    Result<ModelView> view = ExtractModelView(rf.frame.color, rf.frame.depth, mask, options.linemod);
    if (!view.ok()) {
      if (view.status().IsNotFound()) continue;
      return view.status();
    }
    model.views.push_back(std::move(view).value());
    ++st.views_ok;
  }
  model.hs_hist = hist.Get();
  st.ms_total = Ms(t0, Clock::now());
  if (stats) *stats = st;
  if (model.views.empty())
    return Status::NotFound(fmt::format("train: no view of '{}' gave a LINE-MOD template ({} tried)",
                                        name, st.views_tried));
  return model;
}

}  // namespace scenekb::perception
