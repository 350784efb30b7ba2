// pipeline_step_bench: the whole perception step of DESIGN.md's target —
// segmentation + recognition against 10 models + unknown-object reasoning +
// world model + relations + KB sync — per 640x480 frame, in one process on
// one thread (no server, no clients: bench/pipeline_bench.py measures the
// daemon with clients). Whole-process driver:
//
//   pipeline_step_bench [--scene FILE.json] [--models DIR] [--passes N] [--frames N]
//                       [--threads N]   (OpenCV's threads; 1 = all on one core)
//                       [--default-malloc] (glibc's defaults, not frame_allocator.h's)
//
// The scene defaults to examples/scenes/tabletop_ten.json (ten objects, an
// arc of 24 frames). Without --models, every object of the scene is trained
// into a temporary library first (not timed). Frames are rendered once
// before timing. Pass 1 includes the one-off reasoning about unknowns;
// passes 2..N (the steady state of a robot looking at its scene) are
// reported separately. Prints median, p90 and mean per stage and frames/s
// (1000 / mean total ms), in wall time and in process CPU time — compare ratios within one run, the machines are
// noisy.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <numeric>
#include <string>
#include <vector>

#include <chrono>
#include <opencv2/core/utility.hpp>
#include <ctime>

#include "scenekb/perception/frame_allocator.h"
#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/renderer.h"
#include "scenekb/perception/scene_description.h"
#include "scenekb/perception/training.h"
#include "scenekb/prolog/knowledge_base.h"

namespace sp = scenekb::perception;

namespace {

struct Series {
  std::vector<double> seg, seg_normals, seg_planes, seg_clusters, seg_features, rec, unk, world, facts, kb, total, cpu;
};

double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())))];
}

// CPU time of the process (all threads: OpenCV's and PCL's pools too). On a
// loaded machine the wall time includes waiting for a core; CPU time is
// what the step costs, and with --threads 1 it is the time on one core.
double ProcessCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) / 1e6;
}

double Mean(const std::vector<double>& v) {
  return v.empty() ? 0 : std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
}

void Print(const char* title, const Series& s) {
  std::printf("\n%s (%zu frames)\n", title, s.total.size());
  std::printf("| stage | median ms | p90 ms | mean ms |\n|---|---:|---:|---:|\n");
  auto row = [](const char* name, const std::vector<double>& v) {
    std::printf("| %s | %.2f | %.2f | %.2f |\n", name, Quantile(v, 0.5), Quantile(v, 0.9), Mean(v));
  };
  row("segmentation", s.seg);
  row("  normals", s.seg_normals);
  row("  planes", s.seg_planes);
  row("  clusters + splits", s.seg_clusters);
  row("  segment features", s.seg_features);
  row("recognition", s.rec);
  row("unknown objects", s.unk);
  row("world model", s.world);
  row("belief facts + relations", s.facts);
  row("KB commit", s.kb);
  row("**total** (wall)", s.total);
  row("**total** (process CPU)", s.cpu);
  const double mean = Mean(s.total), cpu = Mean(s.cpu);
  std::printf("frames/s (1000 / mean total): %.1f wall, %.1f per CPU core   (target >= 30)\n",
              mean > 0 ? 1000 / mean : 0, cpu > 0 ? 1000 / cpu : 0);
}

}  // namespace

int main(int argc, char** argv) {
  std::string scene_path = std::string(SCENEKB_SOURCE_DIR) + "/examples/scenes/tabletop_ten.json";
  std::string models;
  int passes = 3, max_frames = 0;
  bool default_malloc = false;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--scene") && i + 1 < argc) scene_path = argv[++i];
    else if (!std::strcmp(argv[i], "--models") && i + 1 < argc) models = argv[++i];
    else if (!std::strcmp(argv[i], "--passes") && i + 1 < argc) passes = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--frames") && i + 1 < argc) max_frames = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--threads") && i + 1 < argc) cv::setNumThreads(std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--default-malloc")) default_malloc = true;
    else {
      std::fprintf(stderr, "usage: %s [--scene FILE.json] [--models DIR] [--passes N] [--frames N] [--threads N] [--default-malloc]\n",
                   argv[0]);
      return 2;
    }
  }
  // As scenekbd does (frame_allocator.h); --default-malloc to see the difference.
  if (!default_malloc && !sp::ConfigureAllocatorForFrames()) {
    std::fprintf(stderr, "warning: allocator settings not applied\n");
  }
  auto scene = sp::LoadScene(scene_path);
  if (!scene.ok()) {
    std::fprintf(stderr, "%s\n", scene.status().ToString().c_str());
    return 1;
  }
  std::string tmp;
  if (models.empty()) {
    tmp = (std::filesystem::temp_directory_path() / "scenekb_pipeline_step_bench").string();
    std::filesystem::remove_all(tmp);
    sp::ModelLibrary lib;
    if (auto st = lib.Load(tmp, /*create=*/true); !st.ok()) {
      std::fprintf(stderr, "%s\n", st.ToString().c_str());
      return 1;
    }
    for (const sp::ObjectDesc& o : scene->objects) {
      sp::TrainingOptions opt;
      if (scene->scenario == "ground") opt.scenario = "ground";
      auto m = sp::TrainFromRendering(o.id, o, opt);
      if (!m.ok() || !lib.Add(std::move(m).value()).ok()) {
        std::fprintf(stderr, "training %s failed\n", o.id.c_str());
        return 1;
      }
    }
    models = tmp;
  }
  auto renderer = sp::Renderer::Create(*scene);
  if (!renderer.ok()) return 1;
  int n = (*renderer)->frame_count();
  if (max_frames > 0) n = std::min(n, max_frames);
  std::vector<sp::Frame> frames;
  for (int i = 0; i < n; ++i) frames.push_back((*renderer)->Render(i).frame);

  const sp::Scenario scenario = scene->scenario == "ground" ? sp::Scenario::kGround : sp::Scenario::kTabletop;
  auto config = sp::PipelineConfig::For(scenario);
  config.models_dir = models;
  config.learn_unknown = false;  // the library stays the 10 given models
  auto pipeline = sp::Pipeline::Create(config);
  if (!pipeline.ok()) {
    std::fprintf(stderr, "%s\n", pipeline.status().ToString().c_str());
    return 1;
  }
  auto kb = scenekb::prolog::KnowledgeBase::Open({});
  if (!kb.ok()) {
    std::fprintf(stderr, "%s\n", kb.status().ToString().c_str());
    return 1;
  }
  std::printf("pipeline_step_bench: %s, %d frames x %d passes, %zu models, one thread\n",
              scene->name.c_str(), n, passes, (*pipeline)->library().size());
  Series first, steady;
  int64_t step = 0;
  size_t believed = 0;
  for (int pass = 0; pass < passes; ++pass) {
    Series& s = pass == 0 ? first : steady;
    for (int i = 0; i < n; ++i) {
      // There and back along the trajectory, so consecutive frames stay near.
      const sp::Frame& frame = frames[static_cast<size_t>(pass % 2 == 0 ? i : n - 1 - i)];
      const double cpu0 = ProcessCpuMs();
      auto r = (*pipeline)->Process(frame, ++step);
      if (!r.ok()) {
        std::fprintf(stderr, "frame %d: %s\n", i, r.status().ToString().c_str());
        continue;
      }
      const auto t0 = std::chrono::steady_clock::now();
      auto diff = (*kb)->Commit(step, static_cast<double>(step) / 30.0, r->facts);
      const double kb_ms =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      if (!diff.ok()) {
        std::fprintf(stderr, "commit: %s\n", diff.status().ToString().c_str());
        return 1;
      }
      s.seg.push_back(r->timings.segmentation_ms);
      s.seg_normals.push_back(r->segmentation.ms_normals);
      s.seg_planes.push_back(r->segmentation.ms_planes);
      s.seg_clusters.push_back(r->segmentation.ms_clusters);
      s.seg_features.push_back(r->segmentation.ms_features);
      s.rec.push_back(r->timings.recognition_ms);
      s.unk.push_back(r->timings.unknown_ms);
      s.world.push_back(r->timings.world_ms);
      s.facts.push_back(r->timings.facts_ms);
      s.kb.push_back(kb_ms);
      s.total.push_back(r->timings.total_ms() + kb_ms);
      s.cpu.push_back(ProcessCpuMs() - cpu0);
      believed = (*pipeline)->world().Believed().size();
    }
  }
  Print("pass 1 (includes reasoning about unknowns)", first);
  if (passes > 1) Print("passes 2.. (steady state)", steady);
  std::printf("objects believed at the end: %zu\n", believed);
  if (!tmp.empty()) std::filesystem::remove_all(tmp);
  return 0;
}
