// The unknown-object reasoner's pruned shape search (UnknownObjectConfig::
// prune: covering templates and positions only, coarse to fine) gives the
// answers of the reference search (every template of about the segment's
// size at every scale, matched by cv::linemod): on every segment of rendered
// scenes and of real mOSD captures, the same shape, the same model giving
// it, the same similarity and the same color, with libraries of trained
// models (seeded random primitives of many sizes and colors, the scenes' own
// objects, the mOSD labelled objects). The reference is what the reasoner
// did before pruning; pipeline_test.cpp and scenekb-eval check it against
// the scenes' truth.
#include <gtest/gtest.h>

#include <map>
#include <random>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/recognition/training.h"
#include "scenekb/perception/recognition/unknown_objects.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/data.h"

namespace sp = scenekb::perception;

namespace {

// Seeded random primitives: boxes, cylinders and spheres of 3-30 cm in the
// renderer's palette.
std::vector<sp::ObjectDesc> RandomPrimitives(int n, uint64_t seed) {
  static const char* kColors[] = {"red",    "green", "blue",  "yellow", "pink",  "purple",
                                  "orange", "brown", "beige", "white",  "black", "grey"};
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> size(0.03, 0.30);
  std::vector<sp::ObjectDesc> out;
  for (int k = 0; k < n; ++k) {
    sp::ObjectDesc o;
    o.id = fmt::format("random_{:02d}", k);
    const int kind = static_cast<int>(rng() % 3);
    if (kind == 0) {
      o.kind = sp::PrimitiveKind::kBox;
      o.size = {size(rng), size(rng), size(rng)};
    } else if (kind == 1) {
      o.kind = sp::PrimitiveKind::kCylinder;
      const double d = size(rng);
      o.size = {d, d, size(rng)};
    } else {
      o.kind = sp::PrimitiveKind::kSphere;
      const double d = size(rng);
      o.size = {d, d, d};
    }
    o.type = sp::PrimitiveKindName(o.kind);
    o.color_name = kColors[rng() % 12];
    EXPECT_TRUE(sp::ColorByName(o.color_name, &o.rgb));
    out.push_back(o);
  }
  return out;
}

void Train(const std::vector<sp::ObjectDesc>& objects, const std::string& scenario, sp::ModelLibrary* lib) {
  sp::TrainingOptions opt;
  opt.scenario = scenario;
  for (const sp::ObjectDesc& o : objects) {
    auto model = sp::TrainFromRendering(o.id, o, opt);
    if (!model.ok()) continue;  // too small for the view sphere's distances
    ASSERT_TRUE(lib->Add(std::move(model).value()).ok());
  }
}

// Both searches on every segment; returns the segments compared.
int CompareOn(const sp::Frame& frame, const sp::SegmentationResult& seg, const sp::ModelLibrary& lib,
              const sp::UnknownObjectConfig& config, const std::string& what) {
  sp::UnknownObjectConfig plain_cfg = config, pruned_cfg = config;
  plain_cfg.prune = false;
  pruned_cfg.prune = true;
  const sp::UnknownObjectReasoner plain(plain_cfg), pruned(pruned_cfg);
  const sp::SupportPlane* support = seg.has_support ? &seg.support : nullptr;
  int n = 0;
  for (const sp::Segment& s : seg.segments) {
    auto a = plain.Reason(frame, s, lib, support);
    auto b = pruned.Reason(frame, s, lib, support);
    EXPECT_EQ(a.ok(), b.ok()) << what << " segment " << s.id;
    if (!a.ok() || !b.ok()) continue;
    EXPECT_EQ(a->model.shape, b->model.shape) << what << " segment " << s.id;
    EXPECT_EQ(a->shape_model, b->shape_model) << what << " segment " << s.id;
    EXPECT_DOUBLE_EQ(a->shape_similarity, b->shape_similarity) << what << " segment " << s.id;
    EXPECT_EQ(a->model.color, b->model.color) << what << " segment " << s.id;
    ++n;
  }
  return n;
}

// A rendered scene's segments (every `every`-th frame) against `lib`.
int CompareScene(const std::string& scene_name, const sp::ModelLibrary& lib, int every) {
  auto scene = sp::LoadScene(scenekb::testing::SourceDir() + "/examples/scenes/" + scene_name);
  EXPECT_TRUE(scene.ok());
  if (!scene.ok()) return 0;
  auto renderer = sp::Renderer::Create(*scene);
  EXPECT_TRUE(renderer.ok());
  if (!renderer.ok()) return 0;
  const auto scenario = scene->scenario == "ground" ? sp::Scenario::kGround : sp::Scenario::kTabletop;
  auto config = sp::PipelineConfig::For(scenario);
  sp::Segmenter segmenter(config.segmentation);
  int n = 0;
  for (int i = 0; i < (*renderer)->frame_count(); i += every) {
    const sp::Frame frame = (*renderer)->Render(i).frame;
    auto seg = segmenter.Segment(frame);
    EXPECT_TRUE(seg.ok()) << scene_name << " frame " << i;
    if (!seg.ok()) continue;
    n += CompareOn(frame, *seg, lib, config.unknown, fmt::format("{} frame {}", scene_name, i));
  }
  return n;
}

}  // namespace

// The scenes' objects unknown to a library of 24 random primitives.
TEST(UnknownReasoning, PrunedAsReferenceOnRenderedScenesWithRandomModels) {
  sp::ModelLibrary tabletop, ground;
  Train(RandomPrimitives(24, 15), "tabletop", &tabletop);
  Train(RandomPrimitives(12, 16), "ground", &ground);
  ASSERT_GE(tabletop.size(), 20u);
  int n = CompareScene("tabletop_ten.json", tabletop, 6);
  n += CompareScene("blocks_stack.json", tabletop, 8);
  n += CompareScene("ground_objects.json", ground, 8);
  EXPECT_GE(n, 40);
}

// The scenes' own objects among the random ones (as when the pipeline
// reasons about a known object's segment it did not explain).
TEST(UnknownReasoning, PrunedAsReferenceWhereTheObjectIsModelled) {
  auto scene = sp::LoadScene(scenekb::testing::SourceDir() + "/examples/scenes/tabletop_ten.json");
  ASSERT_TRUE(scene.ok());
  sp::ModelLibrary lib;
  Train(scene->objects, "tabletop", &lib);
  Train(RandomPrimitives(12, 17), "tabletop", &lib);
  EXPECT_GE(CompareScene("tabletop_ten.json", lib, 5), 40);
}

// mOSD: models of the labelled objects of the first learn captures (as
// `scenekb-train labelled` makes them), the segments of later captures.
TEST(UnknownReasoning, PrunedAsReferenceOnMosdCaptures) {
  SCENEKB_REQUIRE_DATA(mosd, "mosd");
  sp::ModelLibrary lib;
  std::vector<sp::Frame> frames;
  for (int k : {0, 4, 8, 12, 16, 18, 20, 24, 28}) {
    auto pcd = sp::ReadPcdFrame(fmt::format("{}/learn{}.pcd", mosd, k));
    ASSERT_TRUE(pcd.ok()) << pcd.status().ToString();
    if (k > 12) {
      frames.push_back(pcd->frame);
      continue;
    }
    for (auto& [id, crop] : sp::LabelledCrops(pcd->frame.color, pcd->frame.depth, pcd->labels, 500)) {
      sp::ObjectModel attrs;
      attrs.name = fmt::format("learn{}_{}", k, id);
      attrs.type = attrs.name;
      attrs.shape = k % 8 == 0 ? "prism" : "cylinder";  // any: the test compares two searches
      attrs.color = "red";
      auto m = sp::TrainFromCrops(std::move(attrs), {crop});
      if (m.ok()) {
        ASSERT_TRUE(lib.Add(std::move(m).value()).ok());
      }
    }
  }
  ASSERT_GE(lib.size(), 5u);
  auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
  sp::Segmenter segmenter(config.segmentation);
  int n = 0;
  for (size_t i = 0; i < frames.size(); ++i) {
    auto seg = segmenter.Segment(frames[i]);
    ASSERT_TRUE(seg.ok()) << seg.status().ToString();
    n += CompareOn(frames[i], *seg, lib, config.unknown, fmt::format("mosd frame {}", i));
  }
  EXPECT_GE(n, 8);
}
