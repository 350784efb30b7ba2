// Unknown objects (paper §3.2), reproducing the shape of the paper's ground
// experiment: models exist for some objects, the attributes of the others
// are reasoned out from similarities with them. Truth (object kind, color,
// mask) comes from the renderer. Each case runs >= 5 trials with different
// poses, camera positions and noise seeds.
#include "scenekb/perception/recognition/unknown_objects.h"

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <random>
#include <string>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "scenekb/perception/recognition/recognizer.h"
#include "scenekb/perception/segmentation/hs_histogram.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/truth_segments.h"
#include "support/temp_dir.h"

namespace fs = std::filesystem;
namespace sp = scenekb::perception;

namespace {

// Temp directories named after this test.
struct TempDir : scenekb::testing::TempDir {
  TempDir() : scenekb::testing::TempDir("scenekb_unknown_test") {}
};

using scenekb::testing::TruthSegments;

// `object` is a JSON object body without position/yaw, e.g.
// "kind": "box", "size": [0.1, 0.1, 0.1], "color": "red".
sp::ObjectDesc Describe(const std::string& object) {
  auto scene = sp::ParseScene(R"({"objects": [{"id": "m", "position": [0, 0], )" + object + "}]}");
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  return scene.ok() ? scene->objects.at(0) : sp::ObjectDesc{};
}

// One rendered trial: `object` alone on a noisy ground at a random pose,
// seen from a random point of an arc.
sp::RenderedFrame RenderTrial(const std::string& object, int trial, double x = 0, double y = 0) {
  std::mt19937 rng(1000 + trial);
  std::uniform_real_distribution<double> u(-1, 1);
  const double yaw = 45 * u(rng), angle = 12 * u(rng), dx = 0.1 * u(rng), dy = 0.05 * u(rng);
  const std::string json = fmt::format(
      R"({{"scenario": "ground",
      "support": {{"kind": "ground", "extent": [5, 5], "color": "grey", "texture": "noise", "texture_scale": 0.25}},
      "camera": {{"trajectory": {{"type": "arc", "center": [{}, {}, 0.05], "radius": 1.05, "height": 0.45,
                 "from_deg": {}, "to_deg": {}, "frames": 1}}}},
      "noise": {{"enabled": true, "seed": {}}},
      "objects": [{{"id": "obj", "position": [{}, {}], "yaw_deg": {}, {}}}]}})",
      x, y, angle, angle, 50 + trial, x + dx, y + dy, yaw, object);
  auto scene = sp::ParseScene(json);
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  auto renderer = sp::Renderer::Create(*scene);
  EXPECT_TRUE(renderer.ok());
  return (*renderer)->Render(0);
}

constexpr const char* kBigBox = R"("kind": "box", "size": [0.24, 0.16, 0.14], "color": "brown")";
constexpr const char* kBeachBall = R"("kind": "sphere", "diameter": 0.30, "color": "yellow")";
constexpr const char* kGreenCylinder = R"("kind": "cylinder", "diameter": 0.08, "height": 0.15, "color": "green")";
constexpr const char* kRedCylinder = R"("kind": "cylinder", "diameter": 0.08, "height": 0.15, "color": "red")";

sp::TrainingOptions QuickTraining() {
  sp::TrainingOptions t;
  t.scenario = "ground";
  t.sphere.distances_m = {0.8, 1.05, 1.35};
  t.sphere.elevations_deg = {18, 30};
  t.sphere.azimuths = 6;
  return t;
}

class UnknownObjectsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    library_ = new sp::ModelLibrary();
    const auto t = QuickTraining();
    for (auto [name, obj] : {std::pair{"big_box", kBigBox}, {"beach_ball", kBeachBall},
                             {"green_cylinder", kGreenCylinder}, {"red_cylinder", kRedCylinder}}) {
      auto m = sp::TrainFromRendering(name, Describe(obj), t);
      ASSERT_TRUE(m.ok()) << m.status().ToString();
      ASSERT_TRUE(library_->Add(std::move(m).value()).ok());
    }
  }
  static void TearDownTestSuite() {
    delete library_;
    library_ = nullptr;
  }

  // Reasons about `object` in 5 trials; counts shapes and colors.
  static void Trials(const std::string& object, const sp::ModelLibrary& lib,
                     std::map<std::string, int>* shapes, std::map<std::string, int>* colors) {
    sp::UnknownObjectReasoner reasoner(sp::UnknownObjectConfig::Ground());
    for (int trial = 0; trial < 5; ++trial) {
      sp::RenderedFrame rf = RenderTrial(object, trial);
      sp::SegmentationResult seg = TruthSegments(rf);
      ASSERT_EQ(seg.segments.size(), 1u);
      auto r = reasoner.Reason(rf.frame, seg.segments[0], lib);
      ASSERT_TRUE(r.ok()) << r.status().ToString();
      std::printf("  trial %d: shape %s (%s %.2f) color %s (%s %.2f)\n", trial, r->model.shape.c_str(),
                  r->shape_model.c_str(), r->shape_similarity, r->model.color.c_str(),
                  r->color_model.c_str(), r->color_correlation);
      ++(*shapes)[r->model.shape];
      ++(*colors)[r->model.color];
    }
  }
  static sp::ModelLibrary* library_;
};
sp::ModelLibrary* UnknownObjectsTest::library_ = nullptr;

TEST_F(UnknownObjectsTest, SmallBoxIsAPrismWithTheModelledBoxColor) {
  std::map<std::string, int> shapes, colors;
  Trials(R"("kind": "box", "size": [0.11, 0.08, 0.07], "color": "brown")", *library_, &shapes, &colors);
  EXPECT_GE(shapes["prism"], 4);
  EXPECT_GE(colors["brown"], 4);
}

TEST_F(UnknownObjectsTest, SmallBallIsASphereWhereASphereIsModelled) {
  std::map<std::string, int> shapes, colors;
  Trials(R"("kind": "sphere", "diameter": 0.10, "color": "red")", *library_, &shapes, &colors);
  EXPECT_GE(shapes["sphere"], 4);
  EXPECT_GE(colors["red"], 4);  // the closest modelled color (red cylinder)
}

TEST_F(UnknownObjectsTest, ObjectUnlikeAnyModelHasShapeNone) {
  // Only a box and a big ball are known; a bowling pin resembles neither.
  sp::ModelLibrary lib;
  ASSERT_TRUE(lib.Add(*library_->Find("big_box")).ok());
  ASSERT_TRUE(lib.Add(*library_->Find("beach_ball")).ok());
  std::map<std::string, int> shapes, colors;
  Trials(R"("kind": "pin", "diameter": 0.06, "height": 0.19, "color": "purple")", lib, &shapes, &colors);
  EXPECT_GE(shapes["none"], 4);  // no support plane given: no shape from geometry
  // No purple-ish model: the color is named from the pin's own pixels.
  EXPECT_GE(colors["purple"], 4);
}

// Issue 14 item 6: with an empty library, color, shape and size come from
// the object itself. Off-palette colors (the name a person gives them is
// the truth), random yaw up to 45 degrees; truth sizes from the scene
// description.
TEST_F(UnknownObjectsTest, OffPaletteObjectsGetColorShapeAndSizeFromThemselves) {
  struct Case {
    const char* object;
    const char* color;  // the palette name a person gives it
    const char* shape;
    double l, w, h;  // truth extents (length >= width), m
  };
  const Case cases[] = {
      {R"("kind": "box", "size": [0.12, 0.07, 0.06], "color": [130, 22, 22])", "red", "prism", 0.12,
       0.07, 0.06},
      {R"("kind": "cylinder", "diameter": 0.08, "height": 0.12, "color": [0, 128, 105])", "green",
       "cylinder", 0.08, 0.08, 0.12},
      {R"("kind": "box", "size": [0.10, 0.10, 0.05], "color": [25, 35, 110])", "blue", "prism", 0.10,
       0.10, 0.05},
      {R"("kind": "sphere", "diameter": 0.12, "color": [205, 165, 40])", "yellow", "sphere", 0.12,
       0.12, 0.12},
      {R"("kind": "cylinder", "diameter": 0.07, "height": 0.14, "color": [140, 80, 200])", "purple",
       "cylinder", 0.07, 0.07, 0.14},
      {R"("kind": "box", "size": [0.15, 0.08, 0.08], "color": [240, 240, 240])", "white", "prism",
       0.15, 0.08, 0.08},
      {R"("kind": "box", "size": [0.09, 0.06, 0.10], "color": [25, 25, 25])", "black", "prism", 0.09,
       0.06, 0.10},
  };
  const sp::ModelLibrary empty;
  sp::UnknownObjectReasoner reasoner(sp::UnknownObjectConfig::Ground());
  int color_right = 0, shape_right = 0, n = 0;
  double worst_size = 0;
  for (const Case& c : cases) {
    for (int trial = 0; trial < 3; ++trial) {
      sp::RenderedFrame rf = RenderTrial(c.object, trial);
      sp::SegmentationResult seg = TruthSegments(rf);
      ASSERT_EQ(seg.segments.size(), 1u);
      auto r = reasoner.Reason(rf.frame, seg.segments[0], empty, &seg.support);
      ASSERT_TRUE(r.ok()) << r.status().ToString();
      ASSERT_TRUE(r->geometry.has_value());
      const Eigen::Vector3d& sz = r->geometry->size;
      const double err = std::max({std::abs(sz.x() - c.l), std::abs(sz.y() - c.w),
                                   std::abs(sz.z() - c.h)});
      std::printf("  %-8s trial %d: color %s shape %s (fill %.2f cap %.2f) size %.3f %.3f %.3f "
                  "(truth %.3f %.3f %.3f, err %.1f cm)\n",
                  c.color, trial, r->model.color.c_str(), r->model.shape.c_str(), r->geometry->fill,
                  r->geometry->cap_ratio, sz.x(), sz.y(), sz.z(), c.l, c.w, c.h, 100 * err);
      ++n;
      color_right += r->model.color == c.color;
      shape_right += r->model.shape == c.shape;
      worst_size = std::max(worst_size, err);
      EXPECT_EQ(r->model.color, c.color) << c.object << " trial " << trial;
      EXPECT_EQ(r->model.shape, c.shape) << c.object << " trial " << trial;
      EXPECT_LE(err, 0.01) << c.object << " trial " << trial;
    }
  }
  std::printf("off-palette: color right %d/%d, shape right %d/%d, worst size error %.1f cm\n",
              color_right, n, shape_right, n, 100 * worst_size);
}

TEST_F(UnknownObjectsTest, UnexplainedSegmentsAreThoseWithoutDetections) {
  sp::SegmentationResult seg;
  sp::Segment a, b;
  a.id = 1;
  a.bbox = {10, 10, 50, 50};
  b.id = 2;
  b.bbox = {200, 100, 40, 60};
  seg.segments = {a, b};
  sp::Segment c;
  c.id = 3;
  c.bbox = {300, 100, 40, 60};
  seg.segments.push_back(c);
  sp::Detection on_a;
  on_a.source = sp::DetectionSource::kLinemodHs;
  on_a.segment_id = 1;
  on_a.bbox = {12, 12, 40, 40};
  sp::Detection seg_only;  // segmentation detections explain nothing
  seg_only.source = sp::DetectionSource::kSegmentation;
  seg_only.segment_id = 2;
  seg_only.bbox = b.bbox;
  sp::Detection unverified;  // same shape, color rejected by the H-S check
  unverified.source = sp::DetectionSource::kLinemod;
  unverified.segment_id = 3;
  unverified.bbox = c.bbox;
  sp::UnknownObjectReasoner reasoner;
  EXPECT_EQ(reasoner.UnexplainedSegments(seg, {on_a, seg_only, unverified}), (std::vector<int>{2, 3}));
  sp::UnknownObjectConfig lenient;
  lenient.unverified_explains = true;
  EXPECT_EQ(sp::UnknownObjectReasoner(lenient).UnexplainedSegments(seg, {on_a, seg_only, unverified}),
            std::vector<int>{2});
}

TEST_F(UnknownObjectsTest, LearnedModelIsFoundAgainAndSurvivesSaveAndLoad) {
  TempDir tmp;
  sp::ModelLibrary lib;
  ASSERT_TRUE(lib.Load(tmp.path()).ok());
  for (const auto& m : library_->models()) ASSERT_TRUE(lib.Add(*m).ok());
  const std::string mug = R"("kind": "cylinder", "diameter": 0.09, "height": 0.11, "color": "purple")";

  // Scene 1: an unmodelled purple cylinder. Nothing explains its segment.
  sp::RenderedFrame first = RenderTrial(mug, 0);
  sp::SegmentationResult seg1 = TruthSegments(first);
  ASSERT_EQ(seg1.segments.size(), 1u);
  sp::Recognizer rec(sp::RecognizerConfig::Ground());
  ASSERT_TRUE(rec.SetModels(lib).ok());
  auto r1 = rec.Recognize(first.frame, &seg1);
  ASSERT_TRUE(r1.ok());
  sp::UnknownObjectReasoner reasoner(sp::UnknownObjectConfig::Ground());
  const std::vector<int> unexplained = reasoner.UnexplainedSegments(seg1, r1->detections);
  ASSERT_EQ(unexplained, std::vector<int>{seg1.segments[0].id});
  auto learned = reasoner.Learn(first.frame, seg1.segments[0], lib);
  ASSERT_TRUE(learned.ok()) << learned.status().ToString();
  const std::string name = learned->model.name;
  EXPECT_EQ(name, "unknown_1");
  EXPECT_TRUE(learned->model.learned);
  EXPECT_NEAR(learned->model.size.z(), 0.11, 0.02);  // from the segment
  ASSERT_NE(lib.Find(name), nullptr);
  EXPECT_TRUE(fs::exists(fs::path(tmp.path()) / name / "model.json"));
  // Learning from an earlier reasoning (the pipeline's first sighting)
  // gives the same model without reasoning again.
  auto reasoned = reasoner.Reason(first.frame, seg1.segments[0], lib);
  ASSERT_TRUE(reasoned.ok());
  sp::ModelLibrary other;
  auto again = reasoner.Learn(first.frame, seg1.segments[0], other, *reasoned);
  ASSERT_TRUE(again.ok()) << again.status().ToString();
  EXPECT_EQ(again->model.shape, learned->model.shape);
  EXPECT_EQ(again->model.color, learned->model.color);
  EXPECT_EQ(again->model.views.size(), learned->model.views.size());
  EXPECT_TRUE(again->model.learned);
  EXPECT_NE(other.Find(again->model.name), nullptr);

  // Later scenes: the same object somewhat moved, another camera position
  // and noise; recognised as itself, also after reloading from disk.
  sp::ModelLibrary reloaded;
  ASSERT_TRUE(reloaded.Load(tmp.path()).ok());
  ASSERT_TRUE(reloaded.load_errors().empty());
  ASSERT_NE(reloaded.Find(name), nullptr);
  EXPECT_EQ(reloaded.Find(name)->shape, learned->model.shape);
  EXPECT_EQ(reloaded.Find(name)->color, learned->model.color);
  EXPECT_TRUE(reloaded.Find(name)->learned);
  int found = 0, found_reloaded = 0;
  const int kLater = 5;
  sp::Recognizer rec2(sp::RecognizerConfig::Ground()), rec3(sp::RecognizerConfig::Ground());
  ASSERT_TRUE(rec2.SetModels(lib).ok());
  ASSERT_TRUE(rec3.SetModels(reloaded).ok());
  for (int trial = 1; trial <= kLater; ++trial) {
    sp::RenderedFrame later = RenderTrial(mug, trial, 0.05 * trial - 0.15, 0.04);
    sp::SegmentationResult seg = TruthSegments(later);
    ASSERT_EQ(seg.segments.size(), 1u);
    for (auto [recognizer, count] : {std::pair{&rec2, &found}, {&rec3, &found_reloaded}}) {
      auto r = recognizer->Recognize(later.frame, &seg);
      ASSERT_TRUE(r.ok());
      for (const auto& d : r->detections) {
        if (d.segment_id == seg.segments[0].id && d.model == name) {
          ++*count;
          break;
        }
      }
    }
  }
  std::printf("learned %s found in %d/%d later scenes (%d after reload)\n", name.c_str(), found, kLater,
              found_reloaded);
  EXPECT_GE(found, 4);
  EXPECT_EQ(found_reloaded, found);
}

}  // namespace
