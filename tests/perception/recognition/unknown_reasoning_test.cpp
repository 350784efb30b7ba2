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

#include <algorithm>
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
#include "../../../perception/recognition/src/linemod_internal.h"

namespace sp = scenekb::perception;

namespace {

// Seeded random primitives: boxes, cylinders and spheres of 3-30 cm in the
// renderer's palette.
std::vector<sp::ObjectDesc> RandomPrimitives(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<sp::ObjectDesc> out;
  for (int k = 0; k < n; ++k) {
    out.push_back(sp::RandomPrimitive(&rng));
    out.back().id = fmt::format("random_{:02d}", k);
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

// The pruned search's pieces of li::MatchPyramid: its coarse candidates
// then their refinement give its matches in its order; with a higher final
// threshold, exactly those of its matches at or above it; packed features
// (li::PackCoarse) change nothing; a local search's candidates are the
// whole search's whose refinement window (16 x 16 cells of T[0] around the
// cell, clamped as the refinement clamps it) can reach `near`. On the
// reasoner's regions of a rendered scene (the segments' boxes and their
// surroundings, unmasked), every view of the scene's own trained models.
TEST(UnknownReasoning, CoarseCandidatesThenRefinementIsMatchPyramid) {
  namespace li = sp::linemod_internal;
  auto scene = sp::LoadScene(scenekb::testing::SourceDir() + "/examples/scenes/tabletop_ten.json");
  ASSERT_TRUE(scene.ok());
  sp::ModelLibrary lib;
  Train(std::vector<sp::ObjectDesc>(scene->objects.begin(), scene->objects.begin() + 4), "tabletop", &lib);
  ASSERT_GE(lib.size(), 3u);
  auto renderer = sp::Renderer::Create(*scene);
  ASSERT_TRUE(renderer.ok());
  const sp::Frame frame = (*renderer)->Render(0).frame;
  auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
  auto seg = sp::Segmenter(config.segmentation).Segment(frame);
  ASSERT_TRUE(seg.ok());
  const sp::LinemodParams params;
  ASSERT_EQ(params.T.size(), 2u);
  cv::Ptr<cv::linemod::Detector> detector = li::MakeDetector(params);
  auto image = li::PrepareImage(frame.color, frame.depth, params);
  ASSERT_TRUE(image.ok());
  const float threshold = 45.0f;
  int compared = 0, raised = 0, pruned_away = 0, high_candidates = 0;
  for (const sp::Segment& s : seg->segments) {
    const cv::Rect region = li::FitRegion(s.bbox, cv::Size(240, 240), image->color.size(),
                                          li::RegionAlignment(params), 2);
    const std::vector<cv::Mat> crop = li::Sources(*image, region);
    const li::LinemodImage own{crop[0], crop[1], region.size()};
    const cv::Rect whole(0, 0, region.width, region.height);
    li::FrameQuantization q(*detector, own, cv::Mat(), {whole});
    ASSERT_TRUE(q.Ensure({whole}).ok());
    auto spread = li::SpreadRegion(q, whole, params.T);
    ASSERT_TRUE(spread.ok()) << spread.status().ToString();
    // Around the segment's box, as the reasoner's covering positions are.
    const cv::Rect near = cv::Rect(s.bbox.x - region.x - 6, s.bbox.y - region.y - 6, 13, 13);
    for (const auto& model : lib.models()) {
      for (const sp::ModelView& v : model->views) {
        const auto& tp = v.templates;
        std::vector<li::PyramidMatch> expected;
        li::MatchPyramid(*spread, params.T, tp, threshold, &expected);
        std::vector<li::CoarseCandidate> cands;
        li::CoarseCandidates(*spread, params.T, tp, threshold, &cands);
        std::vector<li::PyramidMatch> got;
        li::RefineCandidates(*spread, params.T, tp, threshold, threshold, cands.data(), cands.size(), &got);
        auto same = [](const std::vector<li::PyramidMatch>& a, const std::vector<li::PyramidMatch>& b) {
          return a.size() == b.size() &&
                 std::equal(a.begin(), a.end(), b.begin(), [](const auto& x, const auto& y) {
                   return x.x == y.x && x.y == y.y && x.similarity == y.similarity;
                 });
        };
        ASSERT_TRUE(same(expected, got)) << model->name << " segment " << s.id;
        compared += static_cast<int>(expected.size());
        // Packed coarsest and finest levels.
        std::vector<uint32_t> coarse_words, fine_words;
        const std::vector<cv::linemod::Template> level0(tp.begin(), tp.begin() + 2);
        ASSERT_TRUE(li::PackCoarse(tp, params.T, &coarse_words));
        ASSERT_TRUE(li::PackCoarse(level0, {params.T[0]}, &fine_words));
        const li::PackedCoarse coarse{tp[2].width, tp[2].height, coarse_words.data(), static_cast<int>(coarse_words.size())};
        const li::PackedCoarse finest{tp[0].width, tp[0].height, fine_words.data(), static_cast<int>(fine_words.size())};
        std::vector<li::CoarseCandidate> packed_cands;
        li::CoarseCandidates(*spread, params.T, tp, threshold, &packed_cands, nullptr, &coarse, &finest);
        ASSERT_EQ(packed_cands.size(), cands.size()) << model->name;
        // At high thresholds too (packed templates are first scored on
        // their first features alone), with and without `near`.
        for (float high : {80.0f, 90.0f, 95.0f}) {
          for (const cv::Rect* where : {static_cast<const cv::Rect*>(nullptr), &near}) {
            std::vector<li::CoarseCandidate> a, b;
            li::CoarseCandidates(*spread, params.T, tp, high, &a, where);
            li::CoarseCandidates(*spread, params.T, tp, high, &b, where, &coarse, &finest);
            ASSERT_EQ(a.size(), b.size()) << model->name << " at " << high;
            for (size_t i = 0; i < a.size(); ++i) {
              EXPECT_EQ(a[i].x, b[i].x);
              EXPECT_EQ(a[i].y, b[i].y);
              EXPECT_EQ(a[i].raw, b[i].raw);
            }
            high_candidates += static_cast<int>(a.size());
          }
        }
        got.clear();
        li::RefineCandidates(*spread, params.T, tp, threshold, threshold, packed_cands.data(),
                             packed_cands.size(), &got, &finest, &coarse);
        ASSERT_TRUE(same(expected, got)) << model->name << " packed, segment " << s.id;
        // A final threshold between the matches: those at or above it.
        if (!expected.empty()) {
          std::vector<float> sims;
          for (const auto& m : expected) sims.push_back(m.similarity);
          std::sort(sims.begin(), sims.end());
          const float final_threshold = sims[sims.size() / 2];
          std::vector<li::PyramidMatch> kept;
          for (const auto& m : expected)
            if (m.similarity >= final_threshold) kept.push_back(m);
          got.clear();
          li::RefineCandidates(*spread, params.T, tp, threshold, final_threshold, cands.data(), cands.size(), &got);
          ASSERT_TRUE(same(kept, got)) << model->name << " at " << final_threshold << ", segment " << s.id;
          raised += static_cast<int>(expected.size() - kept.size());
        }
        // Local: the candidates whose window can reach `near`.
        std::vector<li::CoarseCandidate> local;
        li::CoarseCandidates(*spread, params.T, tp, threshold, &local, &near, &coarse, &finest);
        const int t0 = params.T[0], border = 8 * t0;
        const cv::Size size0 = spread->s[0][0].size();
        auto reaches = [&](int c, int max, int lo, int hi) {
          const int x = std::min(std::max(c * 2 + 1, border), max);
          const int first = (x / t0 - 8) * t0;
          return first + 15 * t0 >= lo && first <= hi;
        };
        std::vector<li::CoarseCandidate> want;
        for (const auto& c : cands)
          if (reaches(c.x, size0.width - tp[0].width - border, near.x, near.x + near.width - 1) &&
              reaches(c.y, size0.height - tp[0].height - border, near.y, near.y + near.height - 1))
            want.push_back(c);
        ASSERT_EQ(local.size(), want.size()) << model->name << " segment " << s.id;
        for (size_t i = 0; i < want.size(); ++i) {
          EXPECT_EQ(local[i].x, want[i].x);
          EXPECT_EQ(local[i].y, want[i].y);
          EXPECT_EQ(local[i].raw, want[i].raw);
        }
        pruned_away += static_cast<int>(cands.size() - want.size());
      }
    }
  }
  EXPECT_GT(compared, 100);
  EXPECT_GT(raised, 20);
  EXPECT_GT(pruned_away, 100);
  EXPECT_GT(high_candidates, 10);
}
