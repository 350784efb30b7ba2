// Recognition benchmark: time per 640x480 frame to match 10 models with 10,
// 50 and 200 templates each (whole frame, and only around segments as the
// pipeline runs it), and training time per model.
//
//   recognition_bench [--quick] [--repeat N]
//                     [--distractors N[,N...]] [--distractor-cache DIR] [--distractor-distinct D]
//
// --distractors: instead of the template counts, the 10 models (all their
// views) plus N random distractor models (bench/distractors.h; the
// tabletop-trained cache pipeline_step_bench fills, trained when missing),
// around segments, without and with pruning (RecognizerConfig::prune),
// interleaved per repetition.
//
// Models are trained from rendered view spheres (200 views each, subsampled
// for the smaller counts); the frame is a rendered ground scene with 5
// objects and Kinect-like noise; segments come from the renderer's truth so
// the figure is recognition alone.
#include <time.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "scenekb/perception/recognition/recognizer.h"
#include "scenekb/perception/segmentation/hs_histogram.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/truth_segments.h"
#include "distractors.h"

namespace sp = scenekb::perception;
using Clock = std::chrono::steady_clock;

namespace {

double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}
// CPU time of this thread: the machine is shared, wall time includes waiting.
double CpuMs() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

using scenekb::testing::TruthSegments;

const char* kModels[] = {
    R"({"id": "m", "kind": "box", "size": [0.12, 0.10, 0.10], "color": "red", "position": [0, 0]})",
    R"({"id": "m", "kind": "box", "size": [0.20, 0.14, 0.12], "color": "black", "position": [0, 0]})",
    R"({"id": "m", "kind": "cylinder", "diameter": 0.08, "height": 0.15, "color": "green", "position": [0, 0]})",
    R"({"id": "m", "kind": "cylinder", "diameter": 0.08, "height": 0.15, "color": "red", "position": [0, 0]})",
    R"({"id": "m", "kind": "sphere", "diameter": 0.11, "color": "blue", "position": [0, 0]})",
    R"({"id": "m", "kind": "sphere", "diameter": 0.30, "color": "yellow", "position": [0, 0]})",
    R"({"id": "m", "kind": "pin", "diameter": 0.06, "height": 0.19, "color": "green", "position": [0, 0]})",
    R"({"id": "m", "kind": "pin", "diameter": 0.06, "height": 0.19, "color": "red", "position": [0, 0]})",
    R"({"id": "m", "kind": "car", "size": [0.16, 0.08, 0.07], "color": "yellow", "position": [0, 0]})",
    R"({"id": "m", "kind": "box", "size": [0.08, 0.08, 0.08], "color": "pink", "position": [0, 0]})",
};

const char* kScene = R"({"name": "bench", "scenario": "ground",
  "support": {"kind": "ground", "extent": [5, 5], "color": "grey", "texture": "noise", "texture_scale": 0.25},
  "camera": {"trajectory": {"type": "arc", "center": [0, 0.1, 0.05], "radius": 1.1, "height": 0.45,
             "from_deg": -10, "to_deg": 10, "frames": 5}},
  "noise": {"enabled": true, "seed": 5},
  "objects": [
    {"id": "a", "kind": "box", "size": [0.12, 0.10, 0.10], "position": [-0.35, 0.05], "yaw_deg": 20, "color": "red"},
    {"id": "b", "kind": "cylinder", "diameter": 0.08, "height": 0.15, "position": [-0.15, 0.2], "color": "green"},
    {"id": "c", "kind": "sphere", "diameter": 0.11, "position": [0.05, 0.0], "color": "blue"},
    {"id": "d", "kind": "pin", "diameter": 0.06, "height": 0.19, "position": [0.22, 0.2], "color": "red"},
    {"id": "e", "kind": "sphere", "diameter": 0.30, "position": [0.5, 0.35], "color": "yellow"}]})";

std::shared_ptr<sp::ObjectModel> Subsample(const sp::ObjectModel& m, int n) {
  auto out = std::make_shared<sp::ObjectModel>(m);
  out->views.clear();
  const int total = static_cast<int>(m.views.size());
  n = std::min(n, total);
  for (int i = 0; i < n; ++i) out->views.push_back(m.views[static_cast<size_t>(i * total / n)]);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  int repeat = 10, distinct = 0;
  std::string distractors, cache = scenekb::bench::DefaultDistractorCache();
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--quick")) quick = true;
    if (!std::strcmp(argv[i], "--repeat") && i + 1 < argc) repeat = std::atoi(argv[++i]);
    if (!std::strcmp(argv[i], "--distractors") && i + 1 < argc) distractors = argv[++i];
    if (!std::strcmp(argv[i], "--distractor-cache") && i + 1 < argc) cache = argv[++i];
    if (!std::strcmp(argv[i], "--distractor-distinct") && i + 1 < argc) distinct = std::atoi(argv[++i]);
  }
  std::vector<int> counts;
  if (!distractors.empty() && (counts = scenekb::bench::ParseCounts(distractors)).empty()) {
    std::fprintf(stderr, "--distractors: a comma-separated list of counts, e.g. 10,100,1000\n");
    return 2;
  }
  sp::TrainingOptions t;
  t.scenario = "ground";
  t.sphere.distances_m = {0.8, 0.95, 1.1, 1.3, 1.5};
  t.sphere.elevations_deg = {12, 20, 28, 36, 44};
  t.sphere.azimuths = 8;
  if (quick) {
    t.sphere.distances_m = {0.9, 1.2};
    t.sphere.elevations_deg = {20, 30};
  }
  std::vector<sp::ObjectModel> full;
  double train_ms = 0;
  int views = 0;
  for (size_t i = 0; i < std::size(kModels); ++i) {
    auto scene = sp::ParseScene(std::string(R"({"objects": [)") + kModels[i] + "]}");
    if (!scene.ok()) {
      std::fprintf(stderr, "%s\n", scene.status().ToString().c_str());
      return 1;
    }
    sp::TrainingStats st;
    auto m = sp::TrainFromRendering("model_" + std::to_string(i), scene->objects[0], t, &st);
    if (!m.ok()) {
      std::fprintf(stderr, "%s\n", m.status().ToString().c_str());
      return 1;
    }
    train_ms += st.ms_total;
    views += st.views_ok;
    std::printf("train model_%zu: %d views in %.0f ms (render %.0f ms, templates %.1f ms/view)\n", i,
                st.views_ok, st.ms_total, st.ms_render, (st.ms_total - st.ms_render) / st.views_ok);
    full.push_back(std::move(m).value());
  }
  std::printf("training: %.0f ms per model (%d views per model), %.1f ms per view\n",
              train_ms / full.size(), views / static_cast<int>(full.size()), train_ms / views);

  auto scene = sp::ParseScene(kScene);
  auto renderer = sp::Renderer::Create(*scene);
  if (!renderer.ok()) return 1;
  std::vector<sp::RenderedFrame> frames;
  for (int i = 0; i < (*renderer)->frame_count(); ++i) frames.push_back((*renderer)->Render(i));

  if (!counts.empty()) {
    scenekb::bench::DistractorStats ds;
    const int most = *std::max_element(counts.begin(), counts.end());
    if (!scenekb::bench::EnsureDistractors(cache, "tabletop", most, &ds, distinct)) return 1;
    std::printf("distractors: %d from the cache %s, %d trained now\n", ds.from_cache, cache.c_str(), ds.trained);
    std::printf("| library | pruned | templates tried / frame | CPU median ms | wall median ms | detections |\n"
                "|---:|:-:|---:|---:|---:|---:|\n");
    for (int c : counts) {
      std::vector<std::shared_ptr<const sp::ObjectModel>> models;
      for (const auto& m : full) models.push_back(std::make_shared<const sp::ObjectModel>(m));
      for (int k = 0; k < c; ++k) {
        auto m = sp::LoadModel(scenekb::bench::DistractorDir(cache, "tabletop", k, distinct).string());
        if (!m.ok()) {
          std::fprintf(stderr, "%s\n", m.status().ToString().c_str());
          return 1;
        }
        models.push_back(std::make_shared<const sp::ObjectModel>(std::move(m).value()));
      }
      sp::RecognizerConfig on = sp::RecognizerConfig::Ground(), off = on;
      off.prune = false;
      sp::Recognizer pruned(on), plain(off);
      (void)pruned.SetModels(models);
      (void)plain.SetModels(models);
      std::vector<double> ms[2], cpu[2];
      double templates[2] = {0, 0}, dets[2] = {0, 0};
      for (int r = 0; r < repeat; ++r) {
        const sp::RenderedFrame& rf = frames[static_cast<size_t>(r) % frames.size()];
        sp::SegmentationResult seg = TruthSegments(rf);
        for (int p = 0; p < 2; ++p) {
          const auto a = Clock::now();
          const double c0 = CpuMs();
          auto res = (p ? pruned : plain).Recognize(rf.frame, &seg);
          cpu[p].push_back(CpuMs() - c0);
          ms[p].push_back(Ms(a, Clock::now()));
          if (!res.ok()) return 1;
          templates[p] += res->templates_matched;
          dets[p] += res->detections.size();
        }
      }
      for (int p = 0; p < 2; ++p) {
        std::sort(ms[p].begin(), ms[p].end());
        std::sort(cpu[p].begin(), cpu[p].end());
        std::printf("| %zu | %s | %.0f | %.1f | %.1f | %.1f |\n", models.size(), p ? "yes" : "no",
                    templates[p] / repeat, cpu[p][cpu[p].size() / 2], ms[p][ms[p].size() / 2], dets[p] / repeat);
      }
    }
    return 0;
  }
  for (int n : {1, 10, 50, 200}) {
    std::vector<std::shared_ptr<const sp::ObjectModel>> models;
    for (const auto& m : full) models.push_back(Subsample(m, n));
    sp::Recognizer rec(sp::RecognizerConfig::Ground());
    if (auto s = rec.SetModels(models); !s.ok()) std::fprintf(stderr, "%s\n", s.ToString().c_str());
    for (int mode = 0; mode < 2; ++mode) {
      if (mode == 0 && n == 200 && quick) continue;
      std::vector<double> ms, cpu;
      double templates = 0, pixels = 0, dets = 0;
      for (int r = 0; r < repeat; ++r) {
        const sp::RenderedFrame& rf = frames[static_cast<size_t>(r) % frames.size()];
        sp::SegmentationResult seg = TruthSegments(rf);
        const auto a = Clock::now();
        const double c0 = CpuMs();
        auto res = rec.Recognize(rf.frame, mode == 0 ? nullptr : &seg);
        cpu.push_back(CpuMs() - c0);
        ms.push_back(Ms(a, Clock::now()));
        if (!res.ok()) {
          std::fprintf(stderr, "%s\n", res.status().ToString().c_str());
          return 1;
        }
        templates += res->templates_matched;
        pixels += res->pixels_matched;
        dets += res->detections.size();
      }
      std::sort(ms.begin(), ms.end());
      std::sort(cpu.begin(), cpu.end());
      std::printf("10 models x %3zu templates (%4zu total), %-15s: CPU median %6.1f ms (min %6.1f), "
                  "wall median %6.1f ms (%.0f templates tried, %.0f kpx, %.1f detections per frame)\n",
                  rec.template_count() / models.size(), rec.template_count(),
                  mode == 0 ? "whole frame" : "segment regions", cpu[cpu.size() / 2], cpu.front(),
                  ms[ms.size() / 2],
                  templates / repeat, pixels / repeat / 1000, dets / repeat);
    }
  }
  return 0;
}
