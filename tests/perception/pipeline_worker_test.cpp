// PipelineConfig::unknown_worker: reasoning about new unknowns and learning
// their models on the pipeline's worker thread. The answers are those of the
// in-step path (the same reasoning on the same segments), only later: the
// same models are learned (shape, color) and the objects end with the
// colors the in-step pipeline believes; the library is changed on the
// pipeline's thread only; the worker stops with the pipeline. Truth for the
// in-step path itself: pipeline_test.cpp.
#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/data.h"
#include "support/temp_dir.h"

namespace sp = scenekb::perception;

namespace {

// tabletop_ten with models of its first four objects: the other six are
// unknown, reasoned about against those four and learned.
class PipelineWorker : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    auto scene = sp::LoadScene(scenekb::testing::SourceDir() + "/examples/scenes/tabletop_ten.json");
    ASSERT_TRUE(scene.ok());
    scene_ = new sp::SceneDescription(*scene);
    models_ = new std::vector<sp::ObjectModel>;
    for (size_t k = 0; k < 4; ++k) {
      auto m = sp::TrainFromRendering(scene->objects[k].id, scene->objects[k]);
      ASSERT_TRUE(m.ok());
      models_->push_back(std::move(m).value());
    }
    auto renderer = sp::Renderer::Create(*scene);
    ASSERT_TRUE(renderer.ok());
    frames_ = new std::vector<sp::Frame>;
    for (int i = 0; i < (*renderer)->frame_count(); ++i) frames_->push_back((*renderer)->Render(i).frame);
    truth_ = new std::vector<sp::ObjectTruth>((*renderer)->objects());
  }
  static void TearDownTestSuite() {
    delete scene_;
    delete models_;
    delete frames_;
    delete truth_;
  }

  std::unique_ptr<sp::Pipeline> Open(const std::string& dir, bool worker) {
    sp::ModelLibrary lib;
    EXPECT_TRUE(lib.Load(dir, /*create=*/true).ok());
    for (const sp::ObjectModel& m : *models_) EXPECT_TRUE(lib.Add(m).ok());
    auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
    config.models_dir = dir;
    config.unknown_worker = worker;
    auto p = sp::Pipeline::Create(config);
    EXPECT_TRUE(p.ok()) << p.status().ToString();
    return p.ok() ? std::move(p).value() : nullptr;
  }

  struct Run {
    std::vector<std::string> learned;  // "shape/color" of each learned model, sorted
    std::map<std::string, std::string> colors;  // true object id -> believed color
    int arrived = 0;
  };
  // There and back along the arc, twice; `wait`: for the worker after each
  // step. Then (worker) until it is idle and one more pass.
  Run Drive(sp::Pipeline* p, bool wait) {
    Run run;
    const int n = static_cast<int>(frames_->size());
    int64_t step = 0;
    sp::FactSet facts;
    const int passes = p->config().unknown_worker && !wait ? 3 : 2;
    for (int pass = 0; pass < passes; ++pass) {
      if (pass == 2) {
        EXPECT_TRUE(p->WaitForUnknownWorker(60000));
      }
      for (int i = 0; i < n; ++i) {
        auto r = p->Process((*frames_)[static_cast<size_t>(pass % 2 == 0 ? i : n - 1 - i)], ++step);
        EXPECT_TRUE(r.ok()) << r.status().ToString();
        if (!r.ok()) return run;
        run.arrived += r->reasonings_arrived;
        facts = r->facts;
        if (wait) {
          EXPECT_TRUE(p->WaitForUnknownWorker(60000));
        }
      }
    }
    for (const auto& m : p->library().models())
      if (m->learned) run.learned.push_back(m->shape + "/" + m->color);
    std::sort(run.learned.begin(), run.learned.end());
    // Believed colors by the nearest true object (within 4 cm).
    std::map<std::string, Eigen::Vector3d> position;
    std::map<std::string, std::string> color;
    for (const sp::Fact& f : facts) {
      const std::string id = std::get<sp::Atom>(f.args.at(0)).name;
      if (f.name == "color" && f.args.size() == 2) color[id] = std::get<sp::Atom>(f.args[1]).name;
      if (f.name == "position" && f.args.size() == 4) {
        Eigen::Vector3d v;
        for (int k = 0; k < 3; ++k) {
          const sp::Value& x = f.args[static_cast<size_t>(k + 1)];
          v[k] = std::holds_alternative<double>(x) ? std::get<double>(x) : static_cast<double>(std::get<int64_t>(x));
        }
        position[id] = v;
      }
    }
    for (const sp::ObjectTruth& o : *truth_) {
      for (const auto& [id, v] : position)
        if ((v - o.position).norm() < 0.04) run.colors[o.id] = color[id];
    }
    return run;
  }

  static sp::SceneDescription* scene_;
  static std::vector<sp::ObjectModel>* models_;
  static std::vector<sp::Frame>* frames_;
  static std::vector<sp::ObjectTruth>* truth_;
};
std::vector<sp::ObjectTruth>* PipelineWorker::truth_ = nullptr;
sp::SceneDescription* PipelineWorker::scene_ = nullptr;
std::vector<sp::ObjectModel>* PipelineWorker::models_ = nullptr;
std::vector<sp::Frame>* PipelineWorker::frames_ = nullptr;

TEST_F(PipelineWorker, WaitedForAfterEachStepLearnsWhatTheStepLearns) {
  scenekb::testing::TempDir a("scenekb_worker_sync"), b("scenekb_worker_waited");
  auto sync = Open(a.path(), false);
  auto worker = Open(b.path(), true);
  ASSERT_TRUE(sync && worker);
  const Run want = Drive(sync.get(), false);
  const Run got = Drive(worker.get(), true);
  EXPECT_GE(want.learned.size(), 5u);
  EXPECT_GE(want.colors.size(), 9u);
  EXPECT_EQ(got.learned, want.learned);
  EXPECT_EQ(got.colors, want.colors);
  EXPECT_EQ(sync->unknown_jobs_pending(), 0);
  EXPECT_EQ(worker->unknown_jobs_pending(), 0);
  EXPECT_GE(got.arrived, 5);
  EXPECT_EQ(want.arrived, 0);  // no worker: answers are not "arriving"
  // Saved on the pipeline's thread: a fresh library loads the learned models.
  sp::ModelLibrary reloaded;
  ASSERT_TRUE(reloaded.Load(b.path()).ok());
  EXPECT_EQ(reloaded.size(), worker->library().size());
}

// Free running, the worker's answers arrive when they arrive: every unknown
// is still learned, with its color, and the objects end with the colors the
// in-step pipeline believes. The shapes are not compared: a later unknown's
// reasoning works on the library as it is when the unknown is first seen,
// and on a loaded machine an earlier unknown's model may not be learned yet
// by then (shape by similarity: a green prism came out a sphere under load
// 10 on 2 cores). The waited-for test above compares them exactly.
TEST_F(PipelineWorker, FreeRunningLearnsAModelOfEachColor) {
  scenekb::testing::TempDir a("scenekb_worker_sync2"), b("scenekb_worker_free");
  auto sync = Open(a.path(), false);
  auto worker = Open(b.path(), true);
  ASSERT_TRUE(sync && worker);
  const Run want = Drive(sync.get(), false);
  const Run got = Drive(worker.get(), false);
  auto colors_of = [](const std::vector<std::string>& learned) {
    std::vector<std::string> out;
    for (const std::string& m : learned) out.push_back(m.substr(m.find('/') + 1));
    std::sort(out.begin(), out.end());
    return out;
  };
  EXPECT_GE(want.learned.size(), 5u);
  EXPECT_EQ(colors_of(got.learned), colors_of(want.learned));
  EXPECT_EQ(got.colors, want.colors);
}

// Jobs still queued and one running when the pipeline goes: it stops (the
// test's timeout bounds it), nothing is left running.
TEST_F(PipelineWorker, StopsWithJobsQueued) {
  scenekb::testing::TempDir b("scenekb_worker_stop");
  auto worker = Open(b.path(), true);
  ASSERT_TRUE(worker);
  int queued = 0;
  for (int i = 0; i < 3; ++i) {
    auto r = worker->Process((*frames_)[static_cast<size_t>(i)], i + 1);
    ASSERT_TRUE(r.ok());
    queued = std::max(queued, r->unknown_jobs_pending);
  }
  EXPECT_GT(queued, 0);
  worker.reset();
}

}  // namespace
