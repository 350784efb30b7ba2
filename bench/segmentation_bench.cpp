// Segmentation timing per 640x480 frame, per stage (normals incl. building
// the grid and its chromaticity, planes, clustering incl. splitting and
// mapping back, segment features) and total, on the real mOSD captures and on
// rendered frames (a mixed table, the ground, and flush stacks + touching
// neighbours + a ball). Whole-process driver:
//
//   segmentation_bench [--reps N] [--data DIR]
//
// DIR defaults to $SCENEKB_DATA, else ../shared/data beside the source tree.
// Prints the median and the minimum over N repetitions of every frame.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "scenekb/perception/pcd_io.h"
#include "scenekb/perception/renderer.h"
#include "scenekb/perception/scene_description.h"
#include "scenekb/perception/segmentation.h"

namespace sp = scenekb::perception;

namespace {

struct Times {
  std::vector<double> normals, planes, clusters, features, total;
  void Add(const sp::SegmentationResult& r) {
    normals.push_back(r.ms_normals);
    planes.push_back(r.ms_planes);
    clusters.push_back(r.ms_clusters);
    features.push_back(r.ms_features);
    total.push_back(r.ms_normals + r.ms_planes + r.ms_clusters + r.ms_features);
  }
};

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}
double Min(const std::vector<double>& v) {
  return v.empty() ? 0 : *std::min_element(v.begin(), v.end());
}

void Print(const char* what, const Times& t) {
  std::printf(
      "%-10s frames=%zu  median ms: normals %.2f planes %.2f clusters %.2f features %.2f "
      "TOTAL %.2f -> %.0f frames/s | min ms: %.2f %.2f %.2f %.2f TOTAL %.2f\n",
      what, t.total.size(), Median(t.normals), Median(t.planes), Median(t.clusters),
      Median(t.features), Median(t.total), 1000.0 / std::max(1e-6, Median(t.total)),
      Min(t.normals), Min(t.planes), Min(t.clusters), Min(t.features), Min(t.total));
}

const char* kScenes[] = {
    R"({"name":"bench_tabletop","scenario":"tabletop",
        "support":{"kind":"table","extent":[1.4,0.9],"texture":"wood","floor":true},
        "camera":{"trajectory":{"type":"static","position":[0,-0.8,0.55],"look_at":[0,0.05,0]}},
        "objects":[
          {"id":"b1","kind":"box","size":[0.14,0.10,0.06],"position":[-0.15,0.05],"color":"blue"},
          {"id":"b2","kind":"box","size":[0.08,0.06,0.10],"on":"b1","color":"red"},
          {"id":"c1","kind":"cylinder","diameter":0.07,"height":0.12,"position":[0.08,0.0],"color":"green"},
          {"id":"s1","kind":"sphere","diameter":0.07,"position":[0.2,0.12],"color":"orange"},
          {"id":"b3","kind":"box","size":[0.1,0.1,0.05],"position":[0.02,0.2],"color":"yellow"}]})",
    R"({"name":"bench_ground","scenario":"ground",
        "support":{"kind":"ground","extent":[5,5],"texture":"noise","texture_scale":0.25},
        "camera":{"trajectory":{"type":"static","position":[0,-1.2,0.45],"look_at":[0,0.3,0.05]}},
        "objects":[
          {"id":"p1","kind":"pin","diameter":0.06,"height":0.19,"position":[-0.3,0.3],"color":"red"},
          {"id":"c1","kind":"cylinder","diameter":0.08,"height":0.15,"position":[0,0.3],"color":"blue"},
          {"id":"s1","kind":"sphere","diameter":0.1,"position":[0.18,0.2],"color":"green"},
          {"id":"b1","kind":"box","size":[0.14,0.1,0.1],"position":[0.45,0.2],"yaw_deg":15,"color":"purple"},
          {"id":"b2","kind":"box","size":[0.1,0.1,0.08],"position":[-0.45,0.1],"color":"brown"}]})",
    // Flush stacks (split at color bands), touching neighbours, a ball.
    R"({"name":"bench_flush","scenario":"tabletop",
        "support":{"kind":"table","extent":[1.4,0.9],"texture":"wood","floor":true},
        "camera":{"trajectory":{"type":"static","position":[0.15,-0.75,0.5],"look_at":[0,0.05,0.04]}},
        "objects":[
          {"id":"f1","kind":"box","size":[0.06,0.06,0.06],"position":[-0.15,0.05],"color":"red"},
          {"id":"f2","kind":"box","size":[0.06,0.06,0.05],"on":"f1","color":"green"},
          {"id":"f3","kind":"box","size":[0.06,0.06,0.05],"on":"f2","color":"yellow"},
          {"id":"g1","kind":"box","size":[0.07,0.07,0.07],"position":[0.02,0.08],"yaw_deg":20,"color":"blue"},
          {"id":"g2","kind":"box","size":[0.07,0.07,0.05],"on":"g1","color":"white"},
          {"id":"low","kind":"box","size":[0.1,0.08,0.04],"position":[0.17,0.02],"color":"purple"},
          {"id":"tall","kind":"box","size":[0.06,0.06,0.14],"position":[0.25,0.03],"color":"orange"},
          {"id":"ball","kind":"sphere","diameter":0.07,"position":[-0.02,-0.08],"color":"red"}]})"};

}  // namespace

int main(int argc, char** argv) {
  int reps = 20;
  std::string data;
  if (const char* env = std::getenv("SCENEKB_DATA")) data = env;
  if (data.empty()) data = std::string(SCENEKB_SOURCE_DIR) + "/../shared/data";
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--reps" && i + 1 < argc) {
      reps = std::max(1, std::atoi(argv[++i]));
    } else if (a == "--data" && i + 1 < argc) {
      data = argv[++i];
    } else {
      std::fprintf(stderr, "usage: %s [--reps N] [--data DIR]\n", argv[0]);
      return 2;
    }
  }

  // Real frames.
  const sp::Segmenter tabletop(sp::Segmenter::Config::Tabletop());
  const sp::Segmenter ground(sp::Segmenter::Config::Ground());
  Times real;
  const std::filesystem::path mosd = std::filesystem::path(data) / "mosd";
  std::vector<std::string> files;
  if (std::filesystem::is_directory(mosd)) {
    for (const auto& e : std::filesystem::directory_iterator(mosd)) {
      if (e.path().extension() == ".pcd") files.push_back(e.path().string());
    }
  }
  std::sort(files.begin(), files.end(), sp::NaturalLess);
  for (const std::string& f : files) {
    auto pf = sp::ReadPcdFrame(f);
    if (!pf.ok()) {
      std::fprintf(stderr, "%s\n", pf.status().ToString().c_str());
      continue;
    }
    Times one;
    for (int r = 0; r < reps; ++r) {
      auto res = tabletop.Segment(pf->frame);
      if (!res.ok()) {
        std::fprintf(stderr, "%s: %s\n", f.c_str(), res.status().ToString().c_str());
        break;
      }
      one.Add(*res);
      real.Add(*res);
    }
    Print(std::filesystem::path(f).filename().c_str(), one);
  }
  if (files.empty()) std::printf("mOSD not found under %s: real frames skipped\n", data.c_str());
  else Print("mOSD all", real);

  // Rendered frames.
  for (const char* json : kScenes) {
    auto scene = sp::ParseScene(json, "bench scene");
    if (!scene.ok()) {
      std::fprintf(stderr, "%s\n", scene.status().ToString().c_str());
      return 1;
    }
    const bool is_ground = scene->scenario == "ground";
    auto renderer = sp::Renderer::Create(*scene);
    if (!renderer.ok()) {
      std::fprintf(stderr, "%s\n", renderer.status().ToString().c_str());
      return 1;
    }
    const sp::RenderedFrame rf = (*renderer)->Render(0);
    Times t;
    size_t n_segments = 0;
    for (int r = 0; r < reps; ++r) {
      auto res = (is_ground ? ground : tabletop).Segment(rf.frame);
      if (!res.ok()) {
        std::fprintf(stderr, "%s\n", res.status().ToString().c_str());
        return 1;
      }
      n_segments = res->segments.size();
      t.Add(*res);
    }
    std::printf("(%s: %zu objects, %zu segments)\n", scene->name.c_str(), scene->objects.size(),
                n_segments);
    Print(is_ground ? "render-gnd" : scene->name == "bench_flush" ? "render-flush" : "render-tab", t);
  }
  return 0;
}
