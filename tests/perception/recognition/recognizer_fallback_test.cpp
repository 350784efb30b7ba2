// Pruning's fallback bounded per frame (RecognizerConfig::fallback_models):
// a segment no kept model verifies gets a share of the dropped models per
// frame, going on through them where its last frame stopped (the track's
// SegmentTrack::fallback_next) and trying again those that had a detection
// on it (fallback_hits). So a true model that a bad size estimate dropped is
// still found, within as many frames as there are dropped models at a
// budget of one; and once every dropped model was tried, a segment's
// detections are those of the unbounded fallback.
#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/recognition/recognizer.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/data.h"
#include "support/temp_dir.h"
#include "support/trained_models.h"

namespace sp = scenekb::perception;

namespace {

using Models = std::vector<std::shared_ptr<const sp::ObjectModel>>;

// The segment holding most of the renderer's pixels of object `label`.
int SegmentOf(const sp::SegmentationResult& seg, const cv::Mat& ids, int label) {
  int best = -1, best_n = 0;
  for (const sp::Segment& s : seg.segments) {
    int n = 0;
    for (int v = s.bbox.y; v < s.bbox.y + s.bbox.height; ++v)
      for (int u = s.bbox.x; u < s.bbox.x + s.bbox.width; ++u)
        n += s.mask.at<uint8_t>(v, u) && ids.at<uint16_t>(v, u) == label;
    if (n > best_n) best = s.id, best_n = n;
  }
  return best;
}

bool Verified(const sp::RecognitionResult& r, int segment_id, const std::string& model) {
  return std::any_of(r.detections.begin(), r.detections.end(), [&](const sp::Detection& d) {
    return d.segment_id == segment_id && d.model == model && d.source == sp::DetectionSource::kLinemodHs;
  });
}

// The next frame's tracks as the pipeline makes them: a segment left
// without an HS-verified detection keeps what its fallback tried.
std::vector<sp::SegmentTrack> NextTracks(const sp::RecognitionResult& r) {
  std::vector<sp::SegmentTrack> out;
  for (const sp::RecognitionResult::Fallback& f : r.fallbacks) {
    const bool verified = std::any_of(r.detections.begin(), r.detections.end(), [&](const sp::Detection& d) {
      return d.segment_id == f.segment_id && d.source == sp::DetectionSource::kLinemodHs;
    });
    if (verified) continue;
    sp::SegmentTrack t;
    t.segment_id = f.segment_id;
    t.fallback_hits = f.hits;
    t.fallback_next = f.next;
    out.push_back(std::move(t));
  }
  return out;
}

// Per segment, its detections' models and sources, sorted.
std::map<int, std::vector<std::string>> PerSegment(const sp::RecognitionResult& r) {
  std::map<int, std::vector<std::string>> out;
  for (const sp::Detection& d : r.detections)
    out[d.segment_id].push_back(fmt::format("{} {}", d.model, static_cast<int>(d.source)));
  for (auto& [id, v] : out) std::sort(v.begin(), v.end());
  return out;
}

class RecognizerFallback : public ::testing::Test {
 protected:
  void SetUp() override {
    auto scene = sp::LoadScene(scenekb::testing::SourceDir() + "/examples/scenes/tabletop_ten.json");
    ASSERT_TRUE(scene.ok());
    sp::ModelLibrary lib;
    const auto trained = scenekb::testing::TrainInto(lib, scene->objects);
    ASSERT_TRUE(trained.ok()) << trained.ToString();
    models_ = lib.models();
    auto renderer = sp::Renderer::Create(*scene);
    ASSERT_TRUE(renderer.ok());
    truth_ = (*renderer)->objects();
    sp::RenderedFrame rf = (*renderer)->Render(0);
    frame_ = rf.frame;
    ids_ = rf.object_ids;
    sp::Segmenter segmenter(sp::PipelineConfig::For(sp::Scenario::kTabletop).segmentation);
    auto seg = segmenter.Segment(frame_);
    ASSERT_TRUE(seg.ok());
    seg_ = *seg;
  }

  int LabelOf(const std::string& id) const {
    for (const sp::ObjectTruth& t : truth_)
      if (t.id == id) return t.label;
    return -1;
  }

  sp::Recognizer Make(const Models& models, int fallback_models) const {
    sp::RecognizerConfig config = sp::RecognizerConfig::Tabletop();
    config.fallback_models = fallback_models;
    sp::Recognizer r(config);
    EXPECT_TRUE(r.SetModels(models).ok());
    return r;
  }

  Models models_;
  std::vector<sp::ObjectTruth> truth_;
  sp::Frame frame_;
  cv::Mat ids_;
  sp::SegmentationResult seg_;
};

// The scene's models, red_cube's with a size far too small (a bad
// estimate): pruning drops it from its own segment.
Models WithShrunkRedCube(Models models) {
  for (auto& m : models) {
    if (m->name != "red_cube") continue;
    auto shrunk = std::make_shared<sp::ObjectModel>(*m);
    shrunk->size = Eigen::Vector3d(0.01, 0.01, 0.01);
    m = shrunk;
  }
  return models;
}

// The fallback must find the dropped true model.
TEST_F(RecognizerFallback, DroppedTrueModelIsFoundWithinACycle) {
  const Models models = WithShrunkRedCube(models_);
  const int segment = SegmentOf(seg_, ids_, LabelOf("red_cube"));
  ASSERT_GE(segment, 0);
  const sp::Segment* s = nullptr;
  for (const sp::Segment& x : seg_.segments)
    if (x.id == segment) s = &x;
  ASSERT_NE(s, nullptr);

  // Unbounded: found in the frame, by the fallback.
  const sp::Recognizer whole = Make(models, 0);
  const std::vector<int> kept = whole.Candidates(*s, false);
  const int red_cube = static_cast<int>(
      std::find_if(models.begin(), models.end(), [](const auto& m) { return m->name == "red_cube"; }) - models.begin());
  ASSERT_EQ(std::count(kept.begin(), kept.end(), red_cube), 0) << "the bad size should drop red_cube";
  auto r0 = whole.Recognize(frame_, &seg_);
  ASSERT_TRUE(r0.ok());
  EXPECT_GT(r0->pruning_fallbacks, 0);
  ASSERT_TRUE(Verified(*r0, segment, "red_cube")) << "the unbounded fallback finds the dropped true model";

  // One dropped model a frame: found once the rotation reaches it, with no
  // more than one dropped model (plus the remembered hits) per segment tried
  // in each frame.
  const sp::Recognizer bounded = Make(models, 1);
  std::vector<sp::SegmentTrack> tracks;
  int found_at = -1;
  const int dropped = static_cast<int>(models.size() - kept.size());
  for (int call = 1; call <= dropped + 1 && found_at < 0; ++call) {
    std::set<std::string> hits;  // tried again on every such segment, outside the budget
    for (const sp::SegmentTrack& t : tracks) hits.insert(t.fallback_hits.begin(), t.fallback_hits.end());
    auto r = bounded.Recognize(frame_, &seg_, tracks);
    ASSERT_TRUE(r.ok());
    int rotated = 0;
    for (const sp::RecognitionResult::Fallback& f : r->fallbacks) {
      EXPECT_LE(f.rotated, 1) << "call " << call << " segment " << f.segment_id;
      EXPECT_LE(f.tried, f.rotated + static_cast<int>(hits.size())) << "call " << call;
      rotated += f.rotated;
    }
    EXPECT_LE(rotated, std::max<int>(1, static_cast<int>(r->fallbacks.size()))) << "call " << call;
    if (Verified(*r, segment, "red_cube")) found_at = call;
    tracks = NextTracks(*r);
  }
  EXPECT_GT(found_at, 0) << "not found within " << dropped + 1 << " frames";
  // Models before red_cube in name order (blue_box, the green ones) are
  // dropped from a red segment too and tried first: the budget was binding.
  EXPECT_GT(found_at, 1);
}

// The same through the pipeline, which keeps each unverified segment's
// fallback in its track from frame to frame (and skips such a segment every
// other frame, PipelineConfig::unmatched_every): red_cube is believed after
// all, not at the first frame.
TEST_F(RecognizerFallback, PipelineTracksCarryTheRotation) {
  scenekb::testing::TempDir dir("scenekb_fallback");
  sp::ModelLibrary lib;
  ASSERT_TRUE(lib.Load(dir.path(), /*create=*/true).ok());
  for (const auto& m : WithShrunkRedCube(models_)) ASSERT_TRUE(lib.Add(*m).ok());
  auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
  config.models_dir = dir.path();
  config.learn_unknown = false;
  config.recognition.fallback_models = 1;
  auto pipeline = sp::Pipeline::Create(config);
  ASSERT_TRUE(pipeline.ok());
  const int label = LabelOf("red_cube");
  int found_at = -1;
  const int steps = 2 * (static_cast<int>(models_.size()) + 1);
  for (int step = 1; step <= steps && found_at < 0; ++step) {
    auto r = (*pipeline)->Process(frame_, step);
    ASSERT_TRUE(r.ok());
    const int segment = SegmentOf(r->segmentation, ids_, label);
    for (const sp::Detection& d : r->detections)
      if (d.segment_id == segment && d.model == "red_cube" && d.source == sp::DetectionSource::kLinemodHs)
        found_at = step;
  }
  EXPECT_GT(found_at, 1);
  EXPECT_GT(found_at, 0) << "not found within " << steps << " steps";
}

// The scene's last five objects unknown to a library of the first five:
// with a budget of one dropped model a frame and the tracks' memory, once
// the rotation went round, every segment's detections are those of the
// unbounded fallback (which also matches, from its second frame on, in the
// same pass as the kept models).
TEST_F(RecognizerFallback, RotationWithHitsGivesTheUnboundedDetections) {
  const Models models(models_.begin(), models_.begin() + 5);
  const sp::Recognizer whole = Make(models, 0), bounded = Make(models, 1);
  auto w1 = whole.Recognize(frame_, &seg_);
  ASSERT_TRUE(w1.ok());
  ASSERT_GT(w1->pruning_fallbacks, 0);
  auto w2 = whole.Recognize(frame_, &seg_, NextTracks(*w1));
  ASSERT_TRUE(w2.ok());
  for (const sp::RecognitionResult::Fallback& f : w2->fallbacks) EXPECT_TRUE(f.whole);
  std::vector<sp::SegmentTrack> tracks;
  sp::RecognitionResult last;
  bool partial = false;
  for (int call = 0; call < static_cast<int>(models.size()) + 2; ++call) {
    auto r = bounded.Recognize(frame_, &seg_, tracks);
    ASSERT_TRUE(r.ok());
    for (const sp::RecognitionResult::Fallback& f : r->fallbacks) partial = partial || !f.whole;
    tracks = NextTracks(*r);
    last = std::move(r).value();
  }
  EXPECT_TRUE(partial) << "a budget of one should leave some fallback partial";
  const auto want = PerSegment(*w2), got = PerSegment(last);
  EXPECT_EQ(want, got);
  // Some detection on an unknown segment comes from a dropped model (else
  // the comparison says little about the fallback).
  int from_fallback = 0;
  for (const auto& f : w2->fallbacks) from_fallback += static_cast<int>(f.hits.size());
  EXPECT_GT(from_fallback, 0);
}

}  // namespace
