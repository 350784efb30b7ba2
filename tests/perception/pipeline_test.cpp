// The whole perception step (segmentation → LINE-MOD + HS → world model →
// relations) with trained models, on a rendered stack. Truth: the renderer's
// scene description (positions, on/2), never the pipeline's own output.
#include "scenekb/perception/pipeline.h"

#include <gtest/gtest.h>

#include <map>
#include <optional>
#include <string>

#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/data.h"
#include "support/temp_dir.h"

namespace sp = scenekb::perception;

namespace {

std::string Scene(const std::string& name) {
  return scenekb::testing::SourceDir() + "/examples/scenes/" + name;
}

std::string AtomArg(const sp::Fact& f, size_t i) { return std::get<sp::Atom>(f.args.at(i)).name; }

double Num(const sp::Value& v) {
  if (auto* d = std::get_if<double>(&v)) return *d;
  return static_cast<double>(std::get<int64_t>(v));
}

struct Believed {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  std::string type, color;
};

std::map<std::string, Believed> ObjectsOf(const sp::FactSet& facts) {
  std::map<std::string, Believed> out;
  for (const sp::Fact& f : facts) {
    if (f.name == "position" && f.args.size() == 4) {
      out[AtomArg(f, 0)].position = {Num(f.args[1]), Num(f.args[2]), Num(f.args[3])};
    } else if (f.name == "type" && f.args.size() == 2) {
      out[AtomArg(f, 0)].type = AtomArg(f, 1);
    } else if (f.name == "color" && f.args.size() == 2) {
      out[AtomArg(f, 0)].color = AtomArg(f, 1);
    }
  }
  return out;
}

// The believed object nearest to a true object's centre (within 4 cm).
std::optional<std::string> Nearest(const std::map<std::string, Believed>& objects,
                                   const sp::ObjectTruth& truth) {
  std::optional<std::string> best;
  double best_d = 0.04;
  for (const auto& [id, o] : objects) {
    const double d = (o.position - truth.position).norm();
    if (d < best_d) best_d = d, best = id;
  }
  return best;
}

// Trains the scene's objects (all, or those in `only`) into a library in
// `dir` and opens a tabletop pipeline on it that learns nothing.
void TrainAndOpen(const sp::SceneDescription& scene, const std::string& dir,
                  const std::vector<std::string>& only, std::unique_ptr<sp::Pipeline>* out) {
  sp::ModelLibrary lib;
  ASSERT_TRUE(lib.Load(dir, /*create=*/true).ok());
  for (const sp::ObjectDesc& o : scene.objects) {
    if (!only.empty() && std::find(only.begin(), only.end(), o.id) == only.end()) continue;
    auto model = sp::TrainFromRendering(o.id, o);
    ASSERT_TRUE(model.ok()) << o.id << ": " << model.status().ToString();
    ASSERT_TRUE(lib.Add(std::move(model).value()).ok());
  }
  auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
  config.models_dir = dir;
  config.learn_unknown = false;
  auto pipeline = sp::Pipeline::Create(config);
  ASSERT_TRUE(pipeline.ok()) << pipeline.status().ToString();
  *out = std::move(pipeline).value();
}

class PipelineWithModels : public testing::TestWithParam<std::vector<std::string>> {};

// Session 1's bug: with LINE-MOD models the stacked b (green cube) and c
// (yellow block) fused into one believed object, because a template spilling
// over both segments joined them. Every true object must stay one object,
// and on(b, c) must hold, whichever subset of the objects has a model.
TEST_P(PipelineWithModels, StackStaysTwoObjectsAndOnHolds) {
  auto scene = sp::LoadScene(Scene("blocks_stack.json"));
  ASSERT_TRUE(scene.ok()) << scene.status().ToString();
  scenekb::testing::TempDir dir("scenekb_pipeline");
  std::unique_ptr<sp::Pipeline> pipeline;
  ASSERT_NO_FATAL_FAILURE(TrainAndOpen(*scene, dir.path(), GetParam(), &pipeline));
  auto renderer = sp::Renderer::Create(*scene);
  ASSERT_TRUE(renderer.ok());
  ASSERT_EQ(pipeline->library().size(), GetParam().size());

  sp::FactSet facts;
  int recognised = 0;
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    auto step = pipeline->Process((*renderer)->Render(i).frame, i + 1);
    ASSERT_TRUE(step.ok()) << step.status().ToString();
    for (const auto& d : step->detections) recognised += d.source != sp::DetectionSource::kSegmentation;
    facts = step->facts;
  }
  EXPECT_GT(recognised, 0) << "no LINE-MOD detection at all: the test would not test the bug";

  const auto objects = ObjectsOf(facts);
  EXPECT_EQ(objects.size(), (*renderer)->objects().size()) << "believed objects";
  std::map<std::string, std::string> id_of;  // truth id -> believed id
  for (const sp::ObjectTruth& t : (*renderer)->objects()) {
    auto id = Nearest(objects, t);
    ASSERT_TRUE(id.has_value()) << "no believed object at true " << t.id;
    id_of[t.id] = *id;
    // A modelled cube is recognised as itself (type and HS-verified color).
    if (t.type == "cube" &&
        std::find(GetParam().begin(), GetParam().end(), t.id) != GetParam().end()) {
      EXPECT_EQ(objects.at(*id).type, "cube") << t.id;
      EXPECT_EQ(objects.at(*id).color, t.color) << t.id;
    }
  }
  EXPECT_NE(id_of.at("b"), id_of.at("c"));
  for (const auto& [top, bottom] : (*renderer)->relations().on) {
    EXPECT_TRUE(facts.Contains(sp::MakeFact("on", sp::A(id_of.at(top)), sp::A(id_of.at(bottom)))))
        << "on(" << top << ", " << bottom << ") true but not believed";
  }
  EXPECT_FALSE(facts.Contains(sp::MakeFact("clear", sp::A(id_of.at("c")))));
}

INSTANTIATE_TEST_SUITE_P(Models, PipelineWithModels,
                         testing::Values(std::vector<std::string>{"a", "b", "c"},
                                         std::vector<std::string>{"a"}),
                         [](const auto& info) { return info.param.size() == 3 ? "all" : "only_a"; });

}  // namespace

// Lifelong learning (paper §3.2) with an empty library: every object is an
// unknown, learned once — a learned object seen again from a view its
// templates miss grows its own model instead of becoming a second unknown_N.
// Two passes of the arc (there and back) see every object from 8 views.
TEST(PipelineLearning, EachUnknownObjectIsLearnedOnce) {
  auto scene = sp::LoadScene(Scene("blocks_stack.json"));
  ASSERT_TRUE(scene.ok()) << scene.status().ToString();
  scenekb::testing::TempDir dir("scenekb_pipeline_learn");
  auto renderer = sp::Renderer::Create(*scene);
  ASSERT_TRUE(renderer.ok());
  auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
  config.models_dir = dir.path();
  auto pipeline = sp::Pipeline::Create(config);
  ASSERT_TRUE(pipeline.ok()) << pipeline.status().ToString();

  const int n = (*renderer)->frame_count();
  sp::FactSet facts;
  int learned = 0;
  for (int k = 0; k < 2 * n; ++k) {
    const int i = k < n ? k : 2 * n - 1 - k;
    auto step = (*pipeline)->Process((*renderer)->Render(i).frame, k + 1);
    ASSERT_TRUE(step.ok()) << step.status().ToString();
    learned += static_cast<int>(step->learned.size());
    facts = step->facts;
  }
  const size_t truth_objects = (*renderer)->objects().size();
  EXPECT_EQ(learned, static_cast<int>(truth_objects));
  EXPECT_EQ((*pipeline)->library().size(), truth_objects);
  // The learned models were saved: a fresh library loads them all.
  sp::ModelLibrary reloaded;
  ASSERT_TRUE(reloaded.Load(dir.path()).ok());
  EXPECT_EQ(reloaded.size(), truth_objects);
  const auto objects = ObjectsOf(facts);
  EXPECT_EQ(objects.size(), truth_objects);
  for (const sp::ObjectTruth& t : (*renderer)->objects()) {
    EXPECT_TRUE(Nearest(objects, t).has_value()) << "no believed object at true " << t.id;
  }
}

// Issue 5's moving camera, on the real path: ten objects (boxes, cylinders,
// spheres, a pin, a car, a cube on a block), models trained from rendered
// views, an arc of 24 frames. No ghost survives, every object is one believed
// object with its true color, on(green_cube, yellow_block) holds, and every
// object gets its true type — the yellow block, its top hidden under the
// cube, through the recognizer's occlusion re-scoring. The table is printed.
TEST(PipelineMovingCamera, TenObjectsNoGhostsTrueColors) {
  auto scene = sp::LoadScene(Scene("tabletop_ten.json"));
  ASSERT_TRUE(scene.ok()) << scene.status().ToString();
  scenekb::testing::TempDir dir("scenekb_pipeline_ten");
  std::unique_ptr<sp::Pipeline> pipeline;
  ASSERT_NO_FATAL_FAILURE(TrainAndOpen(*scene, dir.path(), {}, &pipeline));
  auto renderer = sp::Renderer::Create(*scene);
  ASSERT_TRUE(renderer.ok());
  ASSERT_EQ(pipeline->library().size(), 10u);

  sp::FactSet facts;
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    auto step = pipeline->Process((*renderer)->Render(i).frame, i + 1);
    ASSERT_TRUE(step.ok()) << step.status().ToString();
    facts = step->facts;
  }
  const auto objects = ObjectsOf(facts);
  std::map<std::string, std::string> truth_of;  // believed id -> truth id
  int right_types = 0;
  for (const sp::ObjectTruth& t : (*renderer)->objects()) {
    auto id = Nearest(objects, t);
    if (!id) {
      ADD_FAILURE() << "no believed object at true " << t.id;
      continue;
    }
    EXPECT_TRUE(truth_of.emplace(*id, t.id).second) << *id << " is two true objects";
    const Believed& b = objects.at(*id);
    EXPECT_EQ(b.color, t.color) << t.id << " (" << *id << ")";
    right_types += b.type == t.type;
    std::printf("  %-13s -> %-15s type %-12s color %s\n", t.id.c_str(), id->c_str(),
                b.type.empty() ? "(unknown)" : b.type.c_str(), b.color.c_str());
  }
  for (const auto& [id, b] : objects) EXPECT_TRUE(truth_of.count(id)) << "ghost " << id;
  std::printf("moving camera, real recognizer: %d/%zu true types, %zu believed objects\n",
              right_types, (*renderer)->objects().size(), objects.size());
  EXPECT_EQ(right_types, 10);
  if (truth_of.size() == objects.size()) {
    std::string cube, block;
    for (const auto& [id, t] : truth_of) {
      if (t == "green_cube") cube = id;
      if (t == "yellow_block") block = id;
    }
    EXPECT_TRUE(facts.Contains(sp::MakeFact("on", sp::A(cube), sp::A(block))));
  }
}
