// WriteTumDataset: a rendered scene as a TUM-style directory plus truth.json
// (what scenekb-render writes).
#include <fmt/format.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "scenekb/perception/sim/renderer.h"

namespace scenekb::perception {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

json Vec(const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); }

json PoseJson(const Eigen::Isometry3d& T) {
  const Eigen::Quaterniond q(T.linear());
  return {{"t", Vec(T.translation())}, {"q", json::array({q.x(), q.y(), q.z(), q.w()})}};
}

json Pairs(const std::vector<std::pair<std::string, std::string>>& v) {
  json a = json::array();
  for (const auto& [x, y] : v) a.push_back(json::array({x, y}));
  return a;
}

json RelationsJson(const SceneRelations& r) {
  json j;
  j["on"] = Pairs(r.on);
  j[r.support_predicate] = r.on_support;
  j["clear"] = r.clear;
  j["near"] = Pairs(r.near);
  j["stable"] = r.stable;
  j["stability"] = r.stability;
  return j;
}

json ObjectJson(const ObjectTruth& o, bool with_pixels) {
  json j = {{"id", o.id},
            {"label", o.label},
            {"kind", o.kind},
            {"type", o.type},
            {"shape", o.shape},
            {"color", o.color},
            {"rgb", Vec(o.rgb)},
            {"material", o.material},
            {"size", Vec(o.size)},
            {"position", Vec(o.position)},
            {"yaw_deg", o.yaw_rad * 180.0 / M_PI},
            {"box", {{"center", Vec(o.box.center)}, {"size", Vec(o.box.size)}}}};
  if (with_pixels) {
    j["visible_pixels"] = o.visible_pixels;
    j["valid_depth_pixels"] = o.valid_depth_pixels;
  }
  return j;
}

Status WriteText(const fs::path& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return Status::IoError(fmt::format("{}: cannot create file", path.string()));
  out << text;
  out.close();
  if (!out) return Status::IoError(fmt::format("{}: write failed", path.string()));
  return Status::Ok();
}

Status WritePng(const fs::path& path, const cv::Mat& img) {
  bool ok = false;
  try {
    ok = cv::imwrite(path.string(), img);
  } catch (const cv::Exception& e) {
    return Status::IoError(fmt::format("{}: cannot write PNG: {}", path.string(), e.what()));
  }
  if (!ok) return Status::IoError(fmt::format("{}: cannot write PNG", path.string()));
  return Status::Ok();
}

}  // namespace

Status WriteTumDataset(const Renderer& renderer, const std::string& out_dir,
                       const DatasetWriteOptions& options) {
  if (!(options.depth_scale > 0)) return Status::InvalidArgument("depth_scale must be positive");
  const fs::path dir(out_dir);
  std::error_code ec;
  for (const char* sub : {"rgb", "depth", "truth"}) {
    fs::create_directories(dir / sub, ec);
    if (ec)
      return Status::IoError(
          fmt::format("{}: cannot create directory: {}", (dir / sub).string(), ec.message()));
  }
  const SceneDescription& scene = renderer.scene();
  const Intrinsics& K = scene.intrinsics;
  json cam = {{"fx", K.fx},
              {"fy", K.fy},
              {"cx", K.cx},
              {"cy", K.cy},
              {"width", K.width},
              {"height", K.height},
              {"depth_scale", options.depth_scale},
              {"fps", scene.fps}};
  if (Status s = WriteText(dir / "camera.json", cam.dump(2) + "\n"); !s.ok()) return s;

  std::string rgb_txt = "# color images\n# timestamp filename\n";
  std::string depth_txt =
      "# depth images (16-bit, depth_scale units per metre: see camera.json)\n# timestamp "
      "filename\n";
  std::string assoc_txt;
  std::string gt_txt =
      "# ground truth trajectory (world_T_camera, world = support frame, z up)\n# timestamp tx ty "
      "tz qx qy qz qw\n";
  json truth;
  truth["scene"] = scene.name;
  truth["scenario"] = scene.scenario;
  truth["support"] = {{"kind", scene.support.kind},
                      {"extent", json::array({scene.support.extent.x(), scene.support.extent.y()})},
                      {"color", scene.support.color_name},
                      {"material", scene.support.material}};
  truth["depth_scale"] = options.depth_scale;
  truth["noise"] = scene.noise.enabled;
  truth["seed"] = scene.noise.seed;
  truth["relation_params"] = {{"tol_z", scene.relations.tol_z},
                              {"tol_xy", scene.relations.tol_xy},
                              {"near_margin", scene.relations.near_margin}};
  json objs = json::array();
  for (const auto& o : renderer.objects()) objs.push_back(ObjectJson(o, false));
  truth["objects"] = objs;
  truth["relations"] = RelationsJson(renderer.relations());
  json frames = json::array();

  const int n = options.max_frames < 0 ? renderer.frame_count()
                                       : std::min(options.max_frames, renderer.frame_count());
  for (int i = 0; i < n; ++i) {
    RenderedFrame r = renderer.Render(i);
    const double t = r.frame.stamp_ns / 1e9;
    const std::string stamp = fmt::format("{:.6f}", t);
    const std::string rgb = "rgb/" + stamp + ".png", depth = "depth/" + stamp + ".png",
                      labels = "truth/" + stamp + ".png";
    if (Status s = WritePng(dir / rgb, r.frame.color); !s.ok()) return s;
    if (Status s = WritePng(dir / depth, DepthMetresToUnits(r.frame.depth, options.depth_scale));
        !s.ok())
      return s;
    if (Status s = WritePng(dir / labels, r.object_ids); !s.ok()) return s;
    rgb_txt += stamp + " " + rgb + "\n";
    depth_txt += stamp + " " + depth + "\n";
    assoc_txt += stamp + " " + rgb + " " + stamp + " " + depth + "\n";
    const Eigen::Vector3d p = r.frame.world_T_camera.translation();
    const Eigen::Quaterniond q(r.frame.world_T_camera.linear());
    gt_txt += fmt::format("{} {:.9f} {:.9f} {:.9f} {:.9f} {:.9f} {:.9f} {:.9f}\n", stamp, p.x(),
                          p.y(), p.z(), q.x(), q.y(), q.z(), q.w());
    json fj;
    fj["index"] = i;
    fj["timestamp"] = stamp;
    fj["rgb"] = rgb;
    fj["depth"] = depth;
    fj["labels"] = labels;
    fj["world_T_camera"] = PoseJson(r.frame.world_T_camera);
    fj["support_plane_camera"] = {{"normal", Vec(r.truth.support.normal_camera)},
                                  {"d", r.truth.support.d_camera},
                                  {"visible_pixels", r.truth.support.inliers}};
    json fo = json::array();
    for (const auto& o : r.truth.objects) fo.push_back(ObjectJson(o, true));
    fj["objects"] = fo;
    fj["relations"] = RelationsJson(r.truth.relations);
    frames.push_back(fj);
  }
  truth["frames"] = frames;
  if (Status s = WriteText(dir / "rgb.txt", rgb_txt); !s.ok()) return s;
  if (Status s = WriteText(dir / "depth.txt", depth_txt); !s.ok()) return s;
  if (Status s = WriteText(dir / "associations.txt", assoc_txt); !s.ok()) return s;
  if (Status s = WriteText(dir / "groundtruth.txt", gt_txt); !s.ok()) return s;
  return WriteText(dir / "truth.json", truth.dump(1) + "\n");
}

}  // namespace scenekb::perception
