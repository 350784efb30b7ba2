// Renderer and frame-source speed: a VGA frame with 10 objects (noise on and
// off), writing/reading a TUM frame, reading a real organized PCD.
//   build-*/bench/render_bench [--benchmark_filter=...]
#include <benchmark/benchmark.h>

#include <filesystem>
#include <string>

#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sources.h"

namespace {

using namespace scenekb::perception;

const char* kTenObjects = R"({
  "name": "bench_ten",
  "support": {"kind": "table", "extent": [1.4, 0.9], "floor": true},
  "camera": {"trajectory": {"type": "arc", "center": [0, 0.05, 0], "radius": 0.85, "height": 0.6,
                            "from_deg": -20, "to_deg": 20, "frames": 30}},
  "objects": [
    {"id": "b1", "kind": "box", "size": [0.08, 0.06, 0.05], "position": [-0.3, 0.0], "color": "red"},
    {"id": "b2", "kind": "box", "size": [0.06, 0.06, 0.06], "on": "b1", "color": "green"},
    {"id": "c1", "kind": "cylinder", "diameter": 0.07, "height": 0.12, "position": [-0.15, 0.15],
     "color": "blue", "material": "metal"},
    {"id": "s1", "kind": "sphere", "diameter": 0.07, "position": [-0.05, -0.05], "color": "orange"},
    {"id": "p1", "kind": "pin", "diameter": 0.05, "height": 0.16, "position": [0.05, 0.2], "color": "white"},
    {"id": "k1", "kind": "car", "size": [0.14, 0.07, 0.06], "position": [0.15, 0.0], "yaw_deg": 30,
     "color": "yellow"},
    {"id": "b3", "kind": "box", "size": [0.1, 0.1, 0.1], "position": [0.32, 0.15], "color": "purple"},
    {"id": "c2", "kind": "cylinder", "diameter": 0.09, "height": 0.08, "position": [0.3, -0.12],
     "color": "pink"},
    {"id": "s2", "kind": "sphere", "diameter": 0.05, "position": [0.0, -0.2], "color": "black"},
    {"id": "p2", "kind": "pin", "diameter": 0.04, "height": 0.12, "position": [-0.3, -0.2], "color": "red"}
  ]})";

std::unique_ptr<Renderer> TenObjects(bool noise) {
  auto scene = ParseScene(kTenObjects, "bench_ten");
  if (!scene.ok()) std::abort();
  scene->noise.enabled = noise;
  auto r = Renderer::Create(std::move(scene).value());
  if (!r.ok()) std::abort();
  return std::move(r).value();
}

void BM_RenderVga10Objects(benchmark::State& state) {
  auto r = TenObjects(state.range(0) != 0);
  int i = 0;
  for (auto _ : state) {
    RenderedFrame f = r->Render(i++ % r->frame_count());
    benchmark::DoNotOptimize(f.frame.depth.data);
  }
  state.SetLabel(state.range(0) ? "noise on" : "noise off");
}
BENCHMARK(BM_RenderVga10Objects)->Arg(1)->Arg(0)->Unit(benchmark::kMillisecond);

void BM_TumReadVgaFrame(benchmark::State& state) {
  const auto dir = std::filesystem::temp_directory_path() / "scenekb_render_bench_tum";
  auto r = TenObjects(true);
  DatasetWriteOptions opts;
  opts.max_frames = 1;
  if (!WriteTumDataset(*r, dir.string(), opts).ok()) std::abort();
  for (auto _ : state) {
    auto src = OpenSource("tum:" + dir.string());
    auto f = (*src)->Next();
    if (!f.ok()) std::abort();
    benchmark::DoNotOptimize(f->depth.data);
  }
  std::filesystem::remove_all(dir);
}
BENCHMARK(BM_TumReadVgaFrame)->Unit(benchmark::kMillisecond);

void BM_ReadMosdPcd(benchmark::State& state) {
  const std::string path = std::string(SCENEKB_SOURCE_DIR) + "/../shared/data/mosd/learn21.pcd";
  if (!std::filesystem::exists(path)) {
    state.SkipWithError("mOSD data not found");
    return;
  }
  for (auto _ : state) {
    auto f = ReadPcdFrame(path);
    if (!f.ok()) std::abort();
    benchmark::DoNotOptimize(f->frame.depth.data);
  }
}
BENCHMARK(BM_ReadMosdPcd)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
