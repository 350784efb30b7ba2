// World model + relations per step for 10, 100 and 1,000 objects.
//
// Each step: every object is detected by segmentation and LINE-MOD & HS
// (boxes with 2 mm noise), 10 % of them are missed (so the field-of-view test
// with the depth image runs for them), one object in five is stacked on its
// neighbour; then BeliefFacts() builds the FactSet (attributes + relations).
//
//   build-world/bench/world_model_bench --benchmark_min_time=1
#include <benchmark/benchmark.h>

#include <random>
#include <vector>

#include "scenekb/perception/world/world_model.h"

namespace scenekb::perception {
namespace {

struct Setup {
  Frame frame;
  SupportPlane plane;
  std::vector<Box3> boxes;
};

Setup MakeSetup(int n) {
  Setup s;
  s.frame.intrinsics = Intrinsics{};
  // Camera 1.5 m above the grid centre looking straight down.
  const int side = static_cast<int>(std::ceil(std::sqrt(n)));
  const double pitch = 0.15;
  Eigen::Isometry3d support_T_camera = Eigen::Isometry3d::Identity();
  support_T_camera.linear() << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  support_T_camera.translation() = Eigen::Vector3d(side * pitch / 2, side * pitch / 2, 1.5);
  s.frame.world_T_camera = support_T_camera;
  s.frame.depth = cv::Mat(480, 640, CV_32FC1, cv::Scalar(1.5f));
  s.plane.support_T_camera = support_T_camera;
  for (int i = 0; i < n; ++i) {
    Box3 b;
    b.size = {0.06, 0.06, 0.06};
    const bool stacked = i % 5 == 4;
    const int cell = stacked ? i - 1 : i;
    b.center = {(cell % side + 0.5) * pitch, (cell / side + 0.5) * pitch, stacked ? 0.09 : 0.03};
    s.boxes.push_back(b);
  }
  return s;
}

void BM_WorldModelStep(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  Setup s = MakeSetup(n);
  auto wm_or = WorldModel::Create();
  WorldModel wm = std::move(wm_or).value();
  std::mt19937 rng(1);
  std::normal_distribution<double> noise(0, 0.002);
  std::uniform_real_distribution<double> u(0, 1);
  int64_t step = 0;
  auto one_step = [&] {
    WorldModelInput in;
    in.step = ++step;
    in.frame = &s.frame;
    in.support = s.plane;
    in.detections.reserve(2 * s.boxes.size());
    for (const Box3& b : s.boxes) {
      if (u(rng) < 0.1) continue;
      Box3 m = b;
      for (int k = 0; k < 3; ++k) m.center[k] += noise(rng);
      Detection seg;
      seg.has_box = true;
      seg.box = m;
      in.detections.push_back(seg);
      Detection lm = seg;
      lm.source = DetectionSource::kLinemodHs;
      lm.type = lm.model = "cube";
      lm.color = "red";
      lm.shape = "prism";
      lm.similarity = 0.9;
      in.detections.push_back(lm);
    }
    Status st = wm.Update(in);
    if (!st.ok()) state.SkipWithError(st.ToString().c_str());
    FactSet facts = wm.BeliefFacts();
    benchmark::DoNotOptimize(facts);
    return facts.size();
  };
  for (int i = 0; i < 5; ++i) one_step();  // all objects believed
  size_t facts = 0;
  for (auto _ : state) facts = one_step();
  state.counters["objects"] = static_cast<double>(wm.Believed().size());
  state.counters["facts"] = static_cast<double>(facts);
}
BENCHMARK(BM_WorldModelStep)->Arg(10)->Arg(100)->Arg(1000)->Unit(benchmark::kMicrosecond);

// Relations alone on the believed boxes.
void BM_Relations(benchmark::State& state) {
  Setup s = MakeSetup(static_cast<int>(state.range(0)));
  RelationsConfig cfg;
  size_t pairs = 0;
  for (auto _ : state) {
    Relations r = ComputeRelations(s.boxes, cfg);
    pairs = r.on.size() + r.near.size();
    benchmark::DoNotOptimize(r);
  }
  state.counters["on+near"] = static_cast<double>(pairs);
}
BENCHMARK(BM_Relations)->Arg(10)->Arg(100)->Arg(1000)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace scenekb::perception

BENCHMARK_MAIN();
