// Segmentation timing per 640x480 frame, per stage (normals incl. building
// the grid, planes, clustering incl. the candidates' chromaticity, splitting
// and mapping back, segment features) and total, on the real mOSD captures and on
// rendered frames (a mixed table, the ground, and flush stacks + touching
// neighbours + a ball). Whole-process driver:
//
//   segmentation_bench [--reps N] [--data DIR] [--captures DIR] [--scene FILE.json]...
//                      [--only NAME]... [--dump FILE] [--check FILE] [--check-cells]
//                      [--no-join-footprint-pieces] [--no-join-level-tops]
//                      [--no-join-unsupported-tops] [--no-rejoin-under-standing]
//                      [--no-join-inclined-seams]
//
// DIR defaults to $SCENEKB_DATA, else ../shared/data beside the source tree;
// its mosd/ folder holds the captures, or --captures names a folder of PCDs
// (e.g. the moved copies scenekb-eval --suite real --write-captures writes).
// After the captures, the slowest one (median thread CPU) and how many are
// over 10 ms.
// Prints the median and the minimum over N repetitions of every frame, in
// wall time per stage and in the thread's CPU time per call (each
// mOSD capture and bench scene N times in a row; a --scene's frames in
// order, N times over, as a moving robot sees them). --only keeps the frames
// and scenes whose name contains NAME (e.g. --only test5 for the complex
// tables). --dump writes every frame's segments, exactly, to compare two
// builds; --check compares them with a file --dump wrote (exit status 1 and
// the first difference when they differ); with --check-cells all but each
// segment's camera-frame centroid (which may move in its last bits when the
// same cells' points are computed otherwise): planes, cells, image and
// support-frame boxes, histograms. --no-join-... turns that Segmenter::Config
// rule off, to time what it costs.
#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/segmentation/segmentation.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"

namespace sp = scenekb::perception;

namespace {

struct Times {
  std::vector<double> normals, planes, clusters, features, total, cpu;
  void Add(const sp::SegmentationResult& r, double cpu_ms) {
    normals.push_back(r.ms_normals);
    planes.push_back(r.ms_planes);
    clusters.push_back(r.ms_clusters);
    features.push_back(r.ms_features);
    total.push_back(r.ms_normals + r.ms_planes + r.ms_clusters + r.ms_features);
    cpu.push_back(cpu_ms);
  }
};

// CPU time of the calling thread: what a Segment() call costs on its core,
// without the time other processes had it (the machine is shared).
double ThreadCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) / 1e6;
}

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
      "TOTAL %.2f -> %.0f frames/s | min ms: %.2f %.2f %.2f %.2f TOTAL %.2f | thread CPU ms "
      "median %.2f min %.2f\n",
      what, t.total.size(), Median(t.normals), Median(t.planes), Median(t.clusters),
      Median(t.features), Median(t.total), 1000.0 / std::max(1e-6, Median(t.total)),
      Min(t.normals), Min(t.planes), Min(t.clusters), Min(t.features), Min(t.total),
      Median(t.cpu), Min(t.cpu));
}

// A rendered bench scene: a static camera at `position` looking at
// `look_at`, on a wooden table (with the floor below) or on textured ground.
std::string BenchScene(const char* name, bool ground, const char* position, const char* look_at,
                       const char* objects) {
  const char* support =
      ground ? R"({"kind":"ground","extent":[5,5],"texture":"noise","texture_scale":0.25})"
             : R"({"kind":"table","extent":[1.4,0.9],"texture":"wood","floor":true})";
  return std::string(R"({"name":")") + name + R"(","scenario":")" +
         (ground ? "ground" : "tabletop") + R"(","support":)" + support +
         R"(,"camera":{"trajectory":{"type":"static","position":)" + position + R"(,"look_at":)" +
         look_at + R"(}},"objects":)" + objects + "}";
}

std::vector<std::string> BenchScenes() {
  return {BenchScene("bench_tabletop", false, "[0,-0.8,0.55]", "[0,0.05,0]", R"([
          {"id":"b1","kind":"box","size":[0.14,0.10,0.06],"position":[-0.15,0.05],"color":"blue"},
          {"id":"b2","kind":"box","size":[0.08,0.06,0.10],"on":"b1","color":"red"},
          {"id":"c1","kind":"cylinder","diameter":0.07,"height":0.12,"position":[0.08,0.0],"color":"green"},
          {"id":"s1","kind":"sphere","diameter":0.07,"position":[0.2,0.12],"color":"orange"},
          {"id":"b3","kind":"box","size":[0.1,0.1,0.05],"position":[0.02,0.2],"color":"yellow"}])"),
          BenchScene("bench_ground", true, "[0,-1.2,0.45]", "[0,0.3,0.05]", R"([
          {"id":"p1","kind":"pin","diameter":0.06,"height":0.19,"position":[-0.3,0.3],"color":"red"},
          {"id":"c1","kind":"cylinder","diameter":0.08,"height":0.15,"position":[0,0.3],"color":"blue"},
          {"id":"s1","kind":"sphere","diameter":0.1,"position":[0.18,0.2],"color":"green"},
          {"id":"b1","kind":"box","size":[0.14,0.1,0.1],"position":[0.45,0.2],"yaw_deg":15,"color":"purple"},
          {"id":"b2","kind":"box","size":[0.1,0.1,0.08],"position":[-0.45,0.1],"color":"brown"}])"),
          // Flush stacks (split at color bands), touching neighbours, a ball.
          BenchScene("bench_flush", false, "[0.15,-0.75,0.5]", "[0,0.05,0.04]", R"([
          {"id":"f1","kind":"box","size":[0.06,0.06,0.06],"position":[-0.15,0.05],"color":"red"},
          {"id":"f2","kind":"box","size":[0.06,0.06,0.05],"on":"f1","color":"green"},
          {"id":"f3","kind":"box","size":[0.06,0.06,0.05],"on":"f2","color":"yellow"},
          {"id":"g1","kind":"box","size":[0.07,0.07,0.07],"position":[0.02,0.08],"yaw_deg":20,"color":"blue"},
          {"id":"g2","kind":"box","size":[0.07,0.07,0.05],"on":"g1","color":"white"},
          {"id":"low","kind":"box","size":[0.1,0.08,0.04],"position":[0.17,0.02],"color":"purple"},
          {"id":"tall","kind":"box","size":[0.06,0.06,0.14],"position":[0.25,0.03],"color":"orange"},
          {"id":"ball","kind":"sphere","diameter":0.07,"position":[-0.02,-0.08],"color":"red"}])")};
}

// --dump: one line per frame (support plane, planes, segments) and one per
// segment (pixel count, a hash of its pixel indices, image box, support-frame
// box, camera-frame centroid, a hash of its H-S histogram), every number in
// full (%.17g): two builds whose segments differ in one cell or one bit of a
// box differ here.
uint64_t Fnv(uint64_t h, const void* data, size_t n) {
  const auto* b = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ull;
  return h;
}
constexpr uint64_t kFnvBasis = 1469598103934665603ull;

void Dump(std::string& out, const std::string& name, const sp::SegmentationResult& r) {
  char line[1024];
  auto plane = [&](const sp::SupportPlane& p) {
    std::snprintf(line, sizeof line, "n %.17g %.17g %.17g d %.17g inliers %zu", p.normal_camera.x(),
                  p.normal_camera.y(), p.normal_camera.z(), p.d_camera, p.inliers);
    return std::string(line);
  };
  out += name + ": support " + (r.has_support ? "1 " : "0 ") + plane(r.support) + " planes " +
         std::to_string(r.planes.size()) + " segments " + std::to_string(r.segments.size()) + "\n";
  for (const sp::SupportPlane& p : r.planes) out += "  plane " + plane(p) + "\n";
  for (const sp::Segment& s : r.segments) {
    const uint64_t h = Fnv(kFnvBasis, s.indices.data(), s.indices.size() * sizeof(int));
    uint64_t hh = kFnvBasis;
    if (!s.hs_hist.empty() && s.hs_hist.isContinuous()) {
      hh = Fnv(hh, s.hs_hist.data, s.hs_hist.total() * s.hs_hist.elemSize());
    }
    std::snprintf(line, sizeof line,
                  "  seg %d: %zu px hash %016llx bbox %d %d %d %d center %.17g %.17g %.17g size "
                  "%.17g %.17g %.17g camera %.17g %.17g %.17g hist %016llx\n",
                  s.id, s.indices.size(), static_cast<unsigned long long>(h), s.bbox.x, s.bbox.y,
                  s.bbox.width, s.bbox.height, s.box.center.x(), s.box.center.y(),
                  s.box.center.z(), s.box.size.x(), s.box.size.y(), s.box.size.z(),
                  s.center_camera.x(), s.center_camera.y(), s.center_camera.z(),
                  static_cast<unsigned long long>(hh));
    out += line;
  }
}

// --check-cells: a dump line without a segment's camera-frame centroid (the
// numbers between "camera" and "hist"), which may move in its last bits when
// the same cells' points are computed otherwise.
std::string CellsOnly(const std::string& line) {
  const size_t a = line.find(" camera "), b = line.find(" hist ");
  if (line.rfind("  seg ", 0) != 0 || a == std::string::npos || b == std::string::npos || b < a) return line;
  return line.substr(0, a) + line.substr(b);
}

// Keeps the entries whose name contains one of `only` (all when empty).
bool Wanted(const std::string& name, const std::vector<std::string>& only) {
  if (only.empty()) return true;
  for (const std::string& o : only) {
    if (name.find(o) != std::string::npos) return true;
  }
  return false;
}

// Segments `frames` `reps` times (each frame reps times in a row when
// `repeat_each`, else the whole sequence reps times, as a moving robot sees
// it); dumps the last repetition of every frame.
bool Run(const sp::Segmenter& segmenter,
         const std::vector<std::pair<std::string, sp::Frame>>& frames, int reps, bool repeat_each,
         Times& all, std::string* dump, bool print_each, size_t* segments = nullptr,
         std::vector<double>* median_cpu = nullptr) {
  std::vector<Times> per(frames.size());
  std::vector<sp::SegmentationResult> last(frames.size());
  const int outer = repeat_each ? 1 : reps, inner = repeat_each ? reps : 1;
  for (int o = 0; o < outer; ++o) {
    for (size_t f = 0; f < frames.size(); ++f) {
      for (int r = 0; r < inner; ++r) {
        const double cpu0 = ThreadCpuMs();
        auto res = segmenter.Segment(frames[f].second);
        const double cpu_ms = ThreadCpuMs() - cpu0;
        if (!res.ok()) {
          std::fprintf(stderr, "%s: %s\n", frames[f].first.c_str(),
                       res.status().ToString().c_str());
          return false;
        }
        per[f].Add(*res, cpu_ms);
        all.Add(*res, cpu_ms);
        last[f] = std::move(*res);
      }
    }
  }
  for (size_t f = 0; f < frames.size(); ++f) {
    if (print_each) Print(frames[f].first.c_str(), per[f]);
    if (dump) Dump(*dump, frames[f].first, last[f]);
    if (segments) *segments += last[f].segments.size();
    if (median_cpu) median_cpu->push_back(Median(per[f].cpu));
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  int reps = 20;
  std::string data;
  std::vector<std::string> scene_files, only;
  std::string dump_file, check_file, captures;
  bool cells_only = false;
  sp::Segmenter::Config tabletop_config = sp::Segmenter::Config::Tabletop();
  sp::Segmenter::Config ground_config = sp::Segmenter::Config::Ground();
  if (const char* env = std::getenv("SCENEKB_DATA")) data = env;
  if (data.empty()) data = std::string(SCENEKB_SOURCE_DIR) + "/../shared/data";
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--reps" && i + 1 < argc) {
      reps = std::max(1, std::atoi(argv[++i]));
    } else if (a == "--data" && i + 1 < argc) {
      data = argv[++i];
    } else if (a == "--captures" && i + 1 < argc) {
      captures = argv[++i];
    } else if (a == "--scene" && i + 1 < argc) {
      scene_files.push_back(argv[++i]);
    } else if (a == "--only" && i + 1 < argc) {
      only.push_back(argv[++i]);
    } else if (a == "--dump" && i + 1 < argc) {
      dump_file = argv[++i];
    } else if (a == "--check" && i + 1 < argc) {
      check_file = argv[++i];
    } else if (a == "--check-cells") {
      cells_only = true;
    } else if (a == "--no-join-footprint-pieces") {
      tabletop_config.join_footprint_pieces = ground_config.join_footprint_pieces = false;
    } else if (a == "--no-join-level-tops") {
      tabletop_config.join_level_tops = ground_config.join_level_tops = false;
    } else if (a == "--no-join-unsupported-tops") {
      tabletop_config.join_unsupported_tops = ground_config.join_unsupported_tops = false;
    } else if (a == "--no-rejoin-under-standing") {
      tabletop_config.rejoin_under_standing = ground_config.rejoin_under_standing = false;
    } else if (a == "--no-join-inclined-seams") {
      tabletop_config.join_inclined_seams = ground_config.join_inclined_seams = false;
    } else {
      std::fprintf(stderr,
                   "usage: %s [--reps N] [--data DIR] [--captures DIR] [--scene FILE.json]...\n"
                   "          [--only NAME]... [--dump FILE] [--check FILE] [--check-cells]\n"
                   "          [--no-join-footprint-pieces] [--no-join-level-tops] [--no-join-unsupported-tops]\n"
                   "          [--no-rejoin-under-standing] [--no-join-inclined-seams]\n"
                   "  --captures: the folder of PCD captures (default DIR/mosd)\n"
                   "  --scene: also segment every frame of the scene in order, --reps times\n"
                   "  --only: only the frames and scenes whose name contains NAME\n"
                   "  --dump: write every frame's segments (last repetition) to FILE\n"
                   "  --check: compare them with FILE (written by --dump); exit 1 if they differ\n"
                   "  --check-cells: compare all but each segment's camera-frame centroid (planes,\n"
                   "                 cells, image and support-frame boxes, histograms)\n"
                   "  --no-join-...: turn that Segmenter::Config rule off (to time what it costs)\n",
                   argv[0]);
      return 2;
    }
  }

  // Real frames, each --reps times in a row.
  const sp::Segmenter tabletop(tabletop_config);
  const sp::Segmenter ground(ground_config);
  const std::filesystem::path mosd =
      captures.empty() ? std::filesystem::path(data) / "mosd" : std::filesystem::path(captures);
  std::vector<std::string> files;
  if (std::filesystem::is_directory(mosd)) {
    for (const auto& e : std::filesystem::directory_iterator(mosd)) {
      if (e.path().extension() == ".pcd" && Wanted(e.path().filename().string(), only)) {
        files.push_back(e.path().string());
      }
    }
  }
  std::sort(files.begin(), files.end(), sp::NaturalLess);
  std::vector<std::pair<std::string, sp::Frame>> real_frames;
  for (const std::string& f : files) {
    auto pf = sp::ReadPcdFrame(f);
    if (!pf.ok()) {
      std::fprintf(stderr, "%s\n", pf.status().ToString().c_str());
      continue;
    }
    real_frames.emplace_back(std::filesystem::path(f).filename().string(), std::move(pf->frame));
  }
  const bool keep = !dump_file.empty() || !check_file.empty();
  std::string dump;
  if (real_frames.empty()) {
    std::printf("no mOSD frames (under %s): real frames skipped\n", mosd.string().c_str());
  } else {
    Times real;
    std::vector<double> median_cpu;
    if (!Run(tabletop, real_frames, reps, true, real, keep ? &dump : nullptr, true, nullptr,
             &median_cpu)) {
      return 1;
    }
    Print("mOSD all", real);
    const size_t slowest = static_cast<size_t>(
        std::max_element(median_cpu.begin(), median_cpu.end()) - median_cpu.begin());
    std::printf("slowest capture %s: thread CPU median %.2f ms; %zu of %zu captures over 10 ms\n",
                real_frames[slowest].first.c_str(), median_cpu[slowest],
                static_cast<size_t>(std::count_if(median_cpu.begin(), median_cpu.end(),
                                                  [](double ms) { return ms > 10.0; })),
                median_cpu.size());
  }

  // Rendered frames: the bench scenes' single frame --reps times in a row,
  // then each --scene's frames in order, --reps times over.
  std::vector<std::pair<std::string, bool>> scenes;  // JSON text or a file, is a file
  for (const std::string& json : BenchScenes()) scenes.emplace_back(json, false);
  for (const std::string& f : scene_files) scenes.emplace_back(f, true);
  for (const auto& [text, is_file] : scenes) {
    auto scene = is_file ? sp::LoadScene(text) : sp::ParseScene(text, "bench scene");
    if (!scene.ok()) {
      std::fprintf(stderr, "%s\n", scene.status().ToString().c_str());
      return 1;
    }
    if (!Wanted(scene->name, only)) continue;
    const bool is_ground = scene->scenario == "ground";
    auto renderer = sp::Renderer::Create(*scene);
    if (!renderer.ok()) {
      std::fprintf(stderr, "%s\n", renderer.status().ToString().c_str());
      return 1;
    }
    std::vector<std::pair<std::string, sp::Frame>> frames;
    const int n = is_file ? (*renderer)->frame_count() : 1;
    for (int k = 0; k < n; ++k) {
      frames.emplace_back(scene->name + " frame " + std::to_string(k),
                          (*renderer)->Render(k).frame);
    }
    Times t;
    size_t segments = 0;
    if (!Run(is_ground ? ground : tabletop, frames, reps, !is_file, t, keep ? &dump : nullptr, false,
             &segments)) {
      return 1;
    }
    std::printf("(%s: %zu objects, %d frame(s), %zu segments)\n", scene->name.c_str(),
                scene->objects.size(), n, segments);
    Print(is_file                        ? scene->name.c_str()
          : is_ground                    ? "render-gnd"
          : scene->name == "bench_flush" ? "render-flush"
                                         : "render-tab",
          t);
  }
  if (!dump_file.empty()) {
    std::ofstream out(dump_file);
    out << dump;
    if (!out.flush()) {
      std::fprintf(stderr, "cannot write %s\n", dump_file.c_str());
      return 2;
    }
  }
  if (!check_file.empty()) {
    std::ifstream in(check_file);
    if (!in) {
      std::fprintf(stderr, "cannot read %s\n", check_file.c_str());
      return 2;
    }
    std::stringstream want;
    want << in.rdbuf();
    std::istringstream a(want.str()), b(dump);
    std::string la, lb;
    for (int line = 1;; ++line) {
      const bool ha = static_cast<bool>(std::getline(a, la)), hb = static_cast<bool>(std::getline(b, lb));
      if (!ha && !hb) break;
      if (ha != hb || (cells_only ? CellsOnly(la) != CellsOnly(lb) : la != lb)) {
        std::printf("CHECK FAILED: segments differ from %s at line %d\n  want: %s\n  got:  %s\n",
                    check_file.c_str(), line, ha ? la.c_str() : "(end)", hb ? lb.c_str() : "(end)");
        return 1;
      }
    }
    std::printf("check: segments%s identical to %s\n",
                cells_only ? " (all but their camera-frame centroids)" : "", check_file.c_str());
  }
  return 0;
}
