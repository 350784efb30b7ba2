// Pruning before matching (RecognizerConfig::prune, UnknownObjectConfig::
// prune; issue 15) must never drop the true model: on rendered scenes (with
// distractor models of the same sizes in other colors and the same colors
// in other sizes) and on the mOSD labelled models, the pipeline with pruning
// gives the HS-verified detections (model, segment, color; box within a few
// pixels) and exactly the believed types and colors of the pipeline
// without, frame by frame, while trying fewer templates. The unpruned path is the reference; the
// scenes' truth says the reference is right (pipeline_test.cpp and
// scenekb-eval).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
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
#include "support/temp_dir.h"
#include "support/trained_models.h"

namespace sp = scenekb::perception;

namespace {

// Distractors: near misses of the scene objects (same size, other color;
// same color, other size) and unrelated ones.
std::vector<sp::ObjectDesc> Distractors() {
  struct D {
    sp::PrimitiveKind kind;
    Eigen::Vector3d size;
    const char* color;
  };
  const D ds[] = {
      {sp::PrimitiveKind::kBox, {0.06, 0.06, 0.06}, "blue"},        // red_cube's size
      {sp::PrimitiveKind::kBox, {0.20, 0.16, 0.18}, "red"},         // red, large
      {sp::PrimitiveKind::kCylinder, {0.066, 0.066, 0.12}, "red"},  // green_can's size
      {sp::PrimitiveKind::kSphere, {0.07, 0.07, 0.07}, "green"},    // orange_ball's size
      {sp::PrimitiveKind::kSphere, {0.25, 0.25, 0.25}, "orange"},   // orange, large
      {sp::PrimitiveKind::kBox, {0.12, 0.08, 0.04}, "purple"},      // yellow_block's size
  };
  std::vector<sp::ObjectDesc> out;
  int k = 0;
  for (const D& d : ds) {
    sp::ObjectDesc o;
    o.id = fmt::format("distractor_{}", k++);
    o.kind = d.kind;
    o.type = sp::PrimitiveKindName(d.kind);
    o.size = d.size;
    o.color_name = d.color;
    EXPECT_TRUE(sp::ColorByName(d.color, &o.rgb));
    out.push_back(o);
  }
  return out;
}

std::string Key(const sp::Detection& d) {
  return fmt::format("{} seg {} box {},{},{}x{} {} {:.4f}", d.model, d.segment_id, d.bbox.x, d.bbox.y,
                     d.bbox.width, d.bbox.height, d.color, d.similarity);
}

// The believed objects' (type, color) pairs, ids aside (an object's id
// comes from the first type voted for it, and an unverified LINE-MOD match
// of a pruned model may have voted first).
std::vector<std::string> Beliefs(const sp::FactSet& facts) {
  std::map<std::string, std::pair<std::string, std::string>> objects;
  for (const sp::Fact& f : facts) {
    if (f.args.size() != 2) continue;
    if (f.name == "type") objects[std::get<sp::Atom>(f.args[0]).name].first = std::get<sp::Atom>(f.args[1]).name;
    if (f.name == "color") objects[std::get<sp::Atom>(f.args[0]).name].second = std::get<sp::Atom>(f.args[1]).name;
  }
  std::vector<std::string> out;
  for (const auto& [id, tc] : objects) out.push_back(tc.first + "/" + tc.second);
  std::sort(out.begin(), out.end());
  return out;
}

// Recognition with and without pruning on one segmentation: every
// HS-verified detection without pruning has one with pruning of the same
// model on the same segment with the same color (its box within a few
// pixels: li::MatchPyramid's matches of a template were seen to depend on
// the other templates matched in the region). Pruning may add one where
// the unpruned path had max_models_per_object detections on the segment
// (unverified matches of models the pruning rules out had pushed it out).
// Returns the detections added.
// `ids` (rendered frames): the renderer's object ids; then a detection
// pruning loses may only be of a model that is not the segment's true
// object (models are named by object id; the true object is the majority
// id under the segment's mask). Without, none may be lost.
int CompareRecognition(const sp::Recognizer& plain, const sp::Recognizer& pruned, const sp::Frame& f,
                       const sp::SegmentationResult& seg, long* tried_plain, long* tried_pruned,
                       const cv::Mat& ids = {}, const std::vector<sp::ObjectTruth>* truth = nullptr) {
  auto a = plain.Recognize(f, &seg);
  auto b = pruned.Recognize(f, &seg);
  EXPECT_TRUE(a.ok() && b.ok()) << f.name;
  if (!a.ok() || !b.ok()) return 0;
  *tried_plain += a->templates_matched;
  *tried_pruned += b->templates_matched;
  std::map<int, int> per_segment;  // detections of the unpruned path per segment
  auto same = [](const sp::Detection& x, const sp::Detection& y) {
    return x.model == y.model && x.segment_id == y.segment_id && x.color == y.color &&
           std::abs(x.bbox.x - y.bbox.x) <= 8 && std::abs(x.bbox.y - y.bbox.y) <= 8;
  };
  auto verified = [](const sp::RecognitionResult& r) {
    std::vector<sp::Detection> out;
    for (const sp::Detection& d : r.detections)
      if (d.source == sp::DetectionSource::kLinemodHs) out.push_back(d);
    return out;
  };
  for (const sp::Detection& d : a->detections) ++per_segment[d.segment_id];
  const std::vector<sp::Detection> want = verified(*a), got = verified(*b);
  auto true_object = [&](int segment_id) -> std::string {
    if (ids.empty() || !truth) return "";
    for (const sp::Segment& s : seg.segments) {
      if (s.id != segment_id) continue;
      std::map<int, int> count;
      for (int v = s.bbox.y; v < s.bbox.y + s.bbox.height; ++v)
        for (int u = s.bbox.x; u < s.bbox.x + s.bbox.width; ++u)
          if (s.mask.at<uint8_t>(v, u)) ++count[ids.at<uint16_t>(v, u)];
      int best = 0, best_n = 0;
      for (const auto& [label, n] : count)
        if (label > 0 && n > best_n) best = label, best_n = n;
      for (const sp::ObjectTruth& t : *truth)
        if (t.label == best) return t.id;
    }
    return "";
  };
  for (const sp::Detection& d : want) {
    if (std::any_of(got.begin(), got.end(), [&](const sp::Detection& g) { return same(d, g); })) continue;
    if (truth) {
      EXPECT_NE(d.model, true_object(d.segment_id)) << f.name << ": pruning lost the true model " << Key(d);
    } else {
      ADD_FAILURE() << f.name << ": pruning lost " << Key(d);
    }
  }
  int extras = 0;
  for (const sp::Detection& d : got) {
    if (std::any_of(want.begin(), want.end(), [&](const sp::Detection& w) { return same(d, w); })) continue;
    ++extras;
    EXPECT_GE(per_segment[d.segment_id], plain.config().max_models_per_object)
        << f.name << ": pruning added " << Key(d);
  }
  return extras;
}

// Pipelines with and without pruning over the frames (there and back
// twice: tracking and the library's full passes both happen): the same
// believed types and colors after every step; and recognition on each
// step's segmentation compared as above. Returns the templates tried
// (pruned, unpruned) by the recognition comparison.
std::pair<long, long> Compare(sp::PipelineConfig config, const std::vector<sp::Frame>& frames,
                              const std::vector<cv::Mat>& ids = {},
                              const std::vector<sp::ObjectTruth>* truth = nullptr) {
  config.learn_unknown = false;
  config.recognition.prune = false;
  config.unknown.prune = false;
  auto plain = sp::Pipeline::Create(config);
  config.recognition.prune = true;
  config.unknown.prune = true;
  auto pruned = sp::Pipeline::Create(config);
  EXPECT_TRUE(plain.ok() && pruned.ok());
  if (!plain.ok() || !pruned.ok()) return {0, 0};
  long tried_plain = 0, tried_pruned = 0;
  int64_t step = 0;
  int extras = 0;
  const int n = static_cast<int>(frames.size());
  for (int pass = 0; pass < 2; ++pass) {
    for (int i = 0; i < n; ++i) {
      const sp::Frame& f = frames[static_cast<size_t>(pass % 2 == 0 ? i : n - 1 - i)];
      ++step;
      auto a = (*plain)->Process(f, step);
      auto b = (*pruned)->Process(f, step);
      EXPECT_TRUE(a.ok() && b.ok()) << f.name;
      if (!a.ok() || !b.ok()) return {0, 0};
      // After the first frames (single votes: an unverified match of a
      // pruned model may have voted first), the same beliefs.
      if (step > 2) {
        EXPECT_EQ(Beliefs(a->facts), Beliefs(b->facts)) << "step " << step << " " << f.name;
      }
      if (pass == 0)
        extras += CompareRecognition((*plain)->recognizer(), (*pruned)->recognizer(), f, a->segmentation,
                                     &tried_plain, &tried_pruned,
                                     ids.empty() ? cv::Mat() : ids[static_cast<size_t>(i)], truth);
    }
  }
  std::printf("templates tried: %ld unpruned, %ld pruned; verified detections added by pruning: %d\n",
              tried_plain, tried_pruned, extras);
  return {tried_pruned, tried_plain};
}

void RenderedSuite(const std::string& scene_name, int distractors) {
  auto scene = sp::LoadScene(scenekb::testing::SourceDir() + "/examples/scenes/" + scene_name);
  ASSERT_TRUE(scene.ok()) << scene.status().ToString();
  const bool ground = scene->scenario == "ground";
  scenekb::testing::TempDir dir("scenekb_pruning");
  sp::ModelLibrary lib;
  ASSERT_TRUE(lib.Load(dir.path(), /*create=*/true).ok());
  sp::TrainingOptions opt;
  if (ground) opt.scenario = "ground";
  std::vector<sp::ObjectDesc> objects = scene->objects;
  const std::vector<sp::ObjectDesc> extra = Distractors();
  objects.insert(objects.end(), extra.begin(), extra.begin() + std::min<long>(distractors, static_cast<long>(extra.size())));
  const auto trained = scenekb::testing::TrainInto(lib, objects, opt);
  ASSERT_TRUE(trained.ok()) << trained.ToString();
  auto renderer = sp::Renderer::Create(*scene);
  ASSERT_TRUE(renderer.ok());
  std::vector<sp::Frame> frames;
  std::vector<cv::Mat> ids;
  std::vector<sp::ObjectTruth> truth = (*renderer)->objects();
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    sp::RenderedFrame rf = (*renderer)->Render(i);
    frames.push_back(rf.frame);
    ids.push_back(rf.object_ids);
  }
  auto config = sp::PipelineConfig::For(ground ? sp::Scenario::kGround : sp::Scenario::kTabletop);
  config.models_dir = dir.path();
  const auto [pruned, plain] = Compare(config, frames, ids, &truth);
  EXPECT_LT(pruned, plain * 3 / 4) << "pruning should leave out a good part of the templates";
}

}  // namespace

TEST(RecognitionPruning, TabletopTenSameAsUnpruned) { RenderedSuite("tabletop_ten.json", 6); }

TEST(RecognitionPruning, GroundObjectsSameAsUnpruned) { RenderedSuite("ground_objects.json", 0); }

TEST(RecognitionPruning, BlocksStackSameAsUnpruned) { RenderedSuite("blocks_stack.json", 6); }

// mOSD: models of the labelled objects of some captures (as `scenekb-train
// labelled` makes them), recognised in the learn captures.
TEST(RecognitionPruning, MosdLabelledSameAsUnpruned) {
  SCENEKB_REQUIRE_DATA(mosd, "mosd");
  scenekb::testing::TempDir dir("scenekb_pruning_mosd");
  sp::ModelLibrary lib;
  ASSERT_TRUE(lib.Load(dir.path(), /*create=*/true).ok());
  std::vector<sp::Frame> frames;
  for (int k : {0, 4, 8, 12, 16, 20, 24, 28}) {
    auto pcd = sp::ReadPcdFrame(fmt::format("{}/learn{}.pcd", mosd, k));
    ASSERT_TRUE(pcd.ok()) << pcd.status().ToString();
    frames.push_back(pcd->frame);
    if (k > 12 || pcd->labels.empty()) continue;  // models from the first captures only
    for (auto& [id, crop] : sp::LabelledCrops(pcd->frame.color, pcd->frame.depth, pcd->labels, 500)) {
      sp::ObjectModel attrs;
      attrs.name = fmt::format("learn{}_{}", k, id);
      attrs.type = attrs.name;
      auto m = sp::TrainFromCrops(std::move(attrs), {crop});
      if (m.ok()) {
        ASSERT_TRUE(lib.Add(std::move(m).value()).ok());
      }
    }
  }
  ASSERT_GE(lib.size(), 5u);
  auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
  config.models_dir = dir.path();
  const auto [pruned, plain] = Compare(config, frames);
  EXPECT_LE(pruned, plain);
}

// The unknown-object reasoner's shape search with pruning gives the shape
// and color it gives without, on every segment of a rendered scene whose
// objects are unknown to a library of other models.
TEST(RecognitionPruning, UnknownReasoningSameAsUnpruned) {
  auto scene = sp::LoadScene(scenekb::testing::SourceDir() + "/examples/scenes/tabletop_ten.json");
  ASSERT_TRUE(scene.ok());
  sp::ModelLibrary lib;
  const auto trained = scenekb::testing::TrainInto(lib, Distractors());
  ASSERT_TRUE(trained.ok()) << trained.ToString();
  auto renderer = sp::Renderer::Create(*scene);
  ASSERT_TRUE(renderer.ok());
  auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
  config.learn_unknown = false;
  auto pipeline = sp::Pipeline::Create(config);  // no models: segments only
  ASSERT_TRUE(pipeline.ok());
  sp::UnknownObjectConfig plain_cfg = config.unknown, pruned_cfg = config.unknown;
  plain_cfg.prune = false;
  pruned_cfg.prune = true;
  const sp::UnknownObjectReasoner plain(plain_cfg), pruned(pruned_cfg);
  int segments = 0;
  for (int i = 0; i < (*renderer)->frame_count(); i += 12) {
    const sp::Frame frame = (*renderer)->Render(i).frame;
    auto r = (*pipeline)->Process(frame, i + 1);
    ASSERT_TRUE(r.ok());
    for (const sp::Segment& s : r->segmentation.segments) {
      auto a = plain.Reason(frame, s, lib);
      auto b = pruned.Reason(frame, s, lib);
      ASSERT_TRUE(a.ok() && b.ok());
      EXPECT_EQ(a->model.shape, b->model.shape) << "frame " << i << " segment " << s.id;
      EXPECT_EQ(a->shape_model, b->shape_model) << "frame " << i << " segment " << s.id;
      EXPECT_EQ(a->model.color, b->model.color) << "frame " << i << " segment " << s.id;
      ++segments;
    }
  }
  EXPECT_GE(segments, 20);
}
