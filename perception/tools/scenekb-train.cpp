// scenekb-train: builds object models (LINE-MOD templates + H-S histogram +
// attributes) into a model library directory.
//
//   scenekb-train render --name red_box --object '{"kind": "box", "size": [0.1, 0.1, 0.1],
//                        "color": "red"}' --models models/
//   scenekb-train scene examples/scenes/ground_objects.json --models models/ [--only ID ...]
//   scenekb-train crops --crops DIR --name mug --shape cylinder --color red --size 0.08,0.08,0.1
//                       --models models/
//   scenekb-train labelled learn17.pcd learn20.pcd --models models/ [--min-points 500]
//
// --models is the model library directory, as for scenekbd and scenekb-eval
// (--library / -l are kept as aliases). Exit codes: 0 trained, 1 nothing
// could be trained, 2 usage or error.
//
// `render` and `scene` render a view sphere around each described object
// (renderer, noise off unless --noise); `crops` reads real masked RGB-D
// views from DIR/color|rgb, DIR/depth (16-bit), DIR/mask with matching names;
// `labelled` trains one model per labelled object of organized PCDs with a
// `label` field in the mOSD/OSD convention (object id = label / 10, ids >= 2;
// 0 and 1 are background and table), named <file stem>_<id>, one real view
// each (attributes none: nobody told us what the objects are).
#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>
#include <opencv2/core.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/recognition/model_library.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/scene_description.h"
#include "tool_cli.h"

namespace sp = scenekb::perception;

namespace {

int Fail(const scenekb::Status& s) {
  std::fprintf(stderr, "scenekb-train: %s\n", s.ToString().c_str());
  return 2;
}

std::vector<double> ParseList(const std::string& text) {
  std::vector<double> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(std::stod(item));
  return out;
}

int Save(sp::ModelLibrary& lib, sp::ObjectModel model, const sp::TrainingStats& st) {
  const std::string name = model.name;
  const size_t views = model.views.size();
  if (auto s = lib.Add(std::move(model), /*replace=*/true); !s.ok()) return Fail(s);
  std::printf("%s: %zu views (%d/%d gave templates) in %.0f ms -> %s/%s\n", name.c_str(), views,
              st.views_ok, st.views_tried, st.ms_total, lib.directory().c_str(), name.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"scenekb-train: build object models into a model library"};
  app.require_subcommand(1);
  app.option_defaults()->always_capture_default();
  std::string library = "models";
  std::string distances = "0.7,1.0,1.4", elevations = "30,50", scenario = "tabletop";
  int azimuths = 6;
  bool noise = false;
  // --models as in scenekbd and scenekb-eval; the old names stay as hidden aliases.
  auto add_models = [&](CLI::App* c) {
    c->add_option("--models", library, "model library directory (created if missing)");
    c->add_option("--library,-l", library)->group("");
  };
  auto add_sphere = [&](CLI::App* c) {
    add_models(c);
    c->add_option("--distances", distances, "camera distances, metres")->capture_default_str();
    c->add_option("--elevations", elevations, "camera elevations, degrees")->capture_default_str();
    c->add_option("--azimuths", azimuths, "views around the object")->capture_default_str();
    c->add_option("--scenario", scenario, "tabletop or ground (support drawn under the object)")
        ->check(CLI::IsMember({"tabletop", "ground"}));
    c->add_flag("--noise", noise, "render with the Kinect-like noise model");
  };

  auto* render = app.add_subcommand("render", "train one described object from rendered views");
  std::string name, object;
  render->add_option("--name", name, "model name")->required();
  render->add_option("--object", object, "object JSON (scene-file object syntax, no position needed)")
      ->required();
  add_sphere(render);

  auto* scene_cmd = app.add_subcommand("scene", "train every object of a scene file (name = its id)");
  std::string scene_path;
  std::vector<std::string> only;
  scene_cmd->add_option("scene", scene_path, "scene JSON")->required();
  scene_cmd->add_option("--only", only, "object ids to train (default: all)");
  add_sphere(scene_cmd);

  auto* crops_cmd = app.add_subcommand("crops", "train from real masked RGB-D crops");
  std::string crops_dir, shape = "none", color = "none", material = "none", type, size = "0,0,0";
  double depth_scale = 1000;
  crops_cmd->add_option("--crops", crops_dir, "directory with color|rgb/, depth/, mask/")->required();
  crops_cmd->add_option("--name", name, "model name")->required();
  crops_cmd->add_option("--type", type, "type/2 of the object (empty: the name)");
  crops_cmd->add_option("--shape", shape, "shape/2 of the object (prism, cylinder, sphere, ...)");
  crops_cmd->add_option("--color", color, "color/2 of the object (red, green, ...)");
  crops_cmd->add_option("--material", material, "material/2 of the object (wood, plastic, ...)");
  crops_cmd->add_option("--size", size, "size x,y,z in metres");
  crops_cmd->add_option("--depth-scale", depth_scale, "depth PNG units per metre");
  add_models(crops_cmd);

  auto* labelled_cmd =
      app.add_subcommand("labelled", "train every labelled object of organized PCDs (mOSD labels)");
  std::vector<std::string> pcds;
  int min_points = 500;
  labelled_cmd->add_option("pcd", pcds, "organized PCD files with a label field")->required();
  labelled_cmd->add_option("--min-points", min_points, "skip objects with fewer labelled pixels");
  add_models(labelled_cmd);

  if (int rc = scenekb::tools::ParseCommandLine(app, argc, argv); rc >= 0) return rc;

  sp::TrainingOptions opt;
  try {
    opt.sphere.distances_m = ParseList(distances);
    opt.sphere.elevations_deg = ParseList(elevations);
  } catch (const std::exception&) {
    return Fail(scenekb::Status::InvalidArgument("--distances/--elevations: comma-separated numbers"));
  }
  opt.sphere.azimuths = azimuths;
  opt.scenario = scenario;
  opt.noise = noise;

  sp::ModelLibrary lib;
  if (auto s = lib.Load(library, /*create=*/true); !s.ok()) return Fail(s);
  for (const auto& e : lib.load_errors())
    std::fprintf(stderr, "scenekb-train: warning: %s\n", e.ToString().c_str());

  if (*render) {
    auto scene = sp::ParseScene(R"({"objects": [)" + object.substr(0, object.rfind('}')) +
                                    R"(, "id": "object", "position": [0, 0]}]})",
                                "--object");
    if (!scene.ok()) return Fail(scene.status());
    sp::TrainingStats st;
    auto m = sp::TrainFromRendering(name, scene->objects.at(0), opt, &st);
    if (!m.ok()) return Fail(m.status());
    return Save(lib, std::move(m).value(), st);
  }
  if (*scene_cmd) {
    auto scene = sp::LoadScene(scene_path);
    if (!scene.ok()) return Fail(scene.status());
    if (scenario == "tabletop" && scene->scenario == "ground") opt.scenario = "ground";
    int trained = 0;
    for (const sp::ObjectDesc& o : scene->objects) {
      if (!only.empty() && std::find(only.begin(), only.end(), o.id) == only.end()) continue;
      sp::TrainingStats st;
      auto m = sp::TrainFromRendering(o.id, o, opt, &st);
      if (!m.ok()) return Fail(m.status());
      if (int rc = Save(lib, std::move(m).value(), st); rc != 0) return rc;
      ++trained;
    }
    if (trained == 0) return Fail(scenekb::Status::NotFound("no object of the scene selected"));
    return 0;
  }
  if (*labelled_cmd) {
    int trained = 0;
    for (const std::string& path : pcds) {
      auto pcd = sp::ReadPcdFrame(path);
      if (!pcd.ok()) return Fail(pcd.status());
      if (pcd->labels.empty()) {
        return Fail(scenekb::Status::InvalidArgument(path + ": no label field"));
      }
      const std::string stem = std::filesystem::path(path).stem().string();
      for (auto& [id, crop] :
           sp::LabelledCrops(pcd->frame.color, pcd->frame.depth, pcd->labels, min_points)) {
        crop.name = fmt::format("{} object {}", path, id);
        sp::ObjectModel attrs;
        attrs.name = fmt::format("{}_{}", stem, id);
        attrs.type = attrs.name;
        sp::TrainingStats st;
        auto m = sp::TrainFromCrops(std::move(attrs), {crop}, opt.linemod, &st);
        if (!m.ok()) {
          std::fprintf(stderr, "scenekb-train: %s: %s (skipped)\n", crop.name.c_str(),
                       m.status().ToString().c_str());
          continue;
        }
        if (int rc = Save(lib, std::move(m).value(), st); rc != 0) return rc;
        ++trained;
      }
    }
    if (trained == 0) {
      std::fprintf(stderr, "scenekb-train: no labelled object could be trained\n");
      return 1;
    }
    return 0;
  }
  // crops
  auto crops = sp::LoadCrops(crops_dir, depth_scale);
  if (!crops.ok()) return Fail(crops.status());
  sp::ObjectModel attrs;
  attrs.name = name;
  attrs.type = type.empty() ? name : type;
  attrs.shape = shape;
  attrs.color = color;
  attrs.material = material;
  std::vector<double> sz;
  try {
    sz = ParseList(size);
  } catch (const std::exception&) {
  }
  if (sz.size() != 3) return Fail(scenekb::Status::InvalidArgument("--size: x,y,z in metres"));
  attrs.size = {sz[0], sz[1], sz[2]};
  sp::TrainingStats st;
  auto m = sp::TrainFromCrops(std::move(attrs), *crops, opt.linemod, &st);
  if (!m.ok()) return Fail(m.status());
  return Save(lib, std::move(m).value(), st);
}
