// LINE-MOD + H-S recognition on rendered scenes. Truth (which object is
// where, its kind and color) comes from the renderer, never from the code
// under test.
#include "scenekb/perception/recognition/recognizer.h"

#include <algorithm>
#include <cstdio>
#include <map>
#include <numeric>
#include <set>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "scenekb/perception/segmentation/hs_histogram.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/truth_segments.h"
// The LINE-MOD plumbing under test (private to the library).
#include "../../../perception/recognition/src/linemod_internal.h"

namespace sp = scenekb::perception;

namespace {

using scenekb::testing::TruthSegments;

// A model description: a scene object without a position.
sp::ObjectDesc ObjectOf(const std::string& json_object) {
  const std::string placed = json_object.substr(0, json_object.rfind('}')) + R"(, "position": [0, 0]})";
  auto scene = sp::ParseScene(R"({"objects": [)" + placed + "]}", "test object");
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  return scene.ok() ? scene->objects.at(0) : sp::ObjectDesc{};
}

sp::TrainingOptions QuickTraining(const std::string& scenario) {
  sp::TrainingOptions t;
  t.scenario = scenario;
  t.sphere.distances_m = {0.85, 1.1, 1.4};
  t.sphere.elevations_deg = {18, 30};
  t.sphere.azimuths = 8;
  return t;
}

std::shared_ptr<const sp::ObjectModel> Train(const std::string& name, const std::string& object,
                                             const sp::TrainingOptions& t) {
  sp::TrainingStats stats;
  auto m = sp::TrainFromRendering(name, ObjectOf(object), t, &stats);
  EXPECT_TRUE(m.ok()) << name << ": " << m.status().ToString();
  if (!m.ok()) return nullptr;
  std::printf("trained %s: %d/%d views, %.0f ms (%.0f render)\n", name.c_str(), stats.views_ok,
              stats.views_tried, stats.ms_total, stats.ms_render);
  return std::make_shared<const sp::ObjectModel>(std::move(m).value());
}

// The detections attached to the segment of truth object `label`.
std::vector<const sp::Detection*> On(const sp::RecognitionResult& r, int label) {
  std::vector<const sp::Detection*> out;
  for (const auto& d : r.detections)
    if (d.segment_id == label) out.push_back(&d);
  return out;
}

constexpr const char* kRedBox =
    R"({"id": "m", "kind": "box", "size": [0.12, 0.10, 0.10], "color": "red", "material": "cardboard"})";
constexpr const char* kGreenCylinder =
    R"({"id": "m", "kind": "cylinder", "diameter": 0.08, "height": 0.15, "color": "green"})";
constexpr const char* kBlueBall = R"({"id": "m", "kind": "sphere", "diameter": 0.11, "color": "blue"})";
constexpr const char* kYellowPin =
    R"({"id": "m", "kind": "pin", "diameter": 0.06, "height": 0.19, "color": "yellow"})";

std::string GroundScene(const std::string& objects, int frames, int seed) {
  return R"({"name": "recog", "scenario": "ground",
    "support": {"kind": "ground", "extent": [5, 5], "color": "grey", "texture": "noise", "texture_scale": 0.25},
    "camera": {"trajectory": {"type": "arc", "center": [0, 0, 0.05], "radius": 1.05, "height": 0.45,
               "from_deg": -15, "to_deg": 15, "frames": )" +
         std::to_string(frames) + R"(}},
    "noise": {"enabled": true, "seed": )" +
         std::to_string(seed) + R"(},
    "objects": [)" + objects + "]}";
}

// A red box and a blue ball on the ground (GroundScene objects).
constexpr const char* kBoxAndBall = R"(
    {"id": "box", "kind": "box", "size": [0.12, 0.10, 0.10], "position": [-0.2, 0.05], "yaw_deg": 20, "color": "red"},
    {"id": "ball", "kind": "sphere", "diameter": 0.11, "position": [0.1, 0.0], "color": "blue"})";

// `models` as cv::linemod classes m0, m1, ... of every detector: the class
// ids, and the model of each.
struct LinemodClasses {
  std::vector<cv::String> ids;
  std::map<cv::String, const sp::ObjectModel*> model_of;
};
LinemodClasses AddClasses(const std::vector<std::shared_ptr<const sp::ObjectModel>>& models,
                          const std::vector<cv::linemod::Detector*>& detectors) {
  LinemodClasses out;
  for (size_t i = 0; i < models.size(); ++i) {
    const cv::String id = "m" + std::to_string(i);
    out.ids.push_back(id);
    out.model_of[id] = models[i].get();
    for (const sp::ModelView& v : models[i]->views)
      for (cv::linemod::Detector* d : detectors) d->addSyntheticTemplate(v.templates, id);
  }
  return out;
}

// A linemod match as text: class/template@x,y=similarity.
std::string MatchKey(const cv::linemod::Match& m) {
  return std::string(m.class_id) + "/" + std::to_string(m.template_id) + "@" + std::to_string(m.x) +
         "," + std::to_string(m.y) + "=" + std::to_string(m.similarity);
}

class RecognizerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const auto t = QuickTraining("ground");
    models_ = new std::vector<std::shared_ptr<const sp::ObjectModel>>{
        Train("red_box", kRedBox, t), Train("green_cylinder", kGreenCylinder, t),
        Train("blue_ball", kBlueBall, t), Train("yellow_pin", kYellowPin, t)};
    blue_box_ = new std::shared_ptr<const sp::ObjectModel>(
        Train("blue_box", R"({"id": "m", "kind": "box", "size": [0.12, 0.10, 0.10], "color": "blue"})", t));
  }
  static void TearDownTestSuite() {
    delete models_;
    models_ = nullptr;
    delete blue_box_;
    blue_box_ = nullptr;
  }
  static std::vector<std::shared_ptr<const sp::ObjectModel>>* models_;
  static std::shared_ptr<const sp::ObjectModel>* blue_box_;
};
std::vector<std::shared_ptr<const sp::ObjectModel>>* RecognizerTest::models_ = nullptr;
std::shared_ptr<const sp::ObjectModel>* RecognizerTest::blue_box_ = nullptr;

TEST_F(RecognizerTest, KnownObjectsRecognisedInMostFrames) {
  for (const auto& m : *models_) ASSERT_NE(m, nullptr);
  sp::Recognizer rec(sp::RecognizerConfig::Ground());
  ASSERT_TRUE(rec.SetModels(*models_).ok());
  const std::string objects = R"(
    {"id": "box", "kind": "box", "size": [0.12, 0.10, 0.10], "position": [-0.3, 0.05], "yaw_deg": 20, "color": "red", "material": "cardboard"},
    {"id": "cyl", "kind": "cylinder", "diameter": 0.08, "height": 0.15, "position": [-0.1, 0.15], "color": "green"},
    {"id": "ball", "kind": "sphere", "diameter": 0.11, "position": [0.1, 0.0], "color": "blue"},
    {"id": "pin", "kind": "pin", "diameter": 0.06, "height": 0.19, "position": [0.3, 0.12], "color": "yellow"})";
  auto renderer = sp::Renderer::Create(*sp::ParseScene(GroundScene(objects, 6, 7)));
  ASSERT_TRUE(renderer.ok()) << renderer.status().ToString();
  const std::map<std::string, std::string> expected = {
      {"box", "red_box"}, {"cyl", "green_cylinder"}, {"ball", "blue_ball"}, {"pin", "yellow_pin"}};
  std::map<std::string, int> correct;
  const int frames = (*renderer)->frame_count();
  for (int i = 0; i < frames; ++i) {
    sp::RenderedFrame rf = (*renderer)->Render(i);
    sp::SegmentationResult seg = TruthSegments(rf);
    auto r = rec.Recognize(rf.frame, &seg);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    std::printf("frame %d: %zu detections, %d regions, %.1f+%.1f+%.1f ms\n", i, r->detections.size(),
                r->regions, r->ms_prepare, r->ms_match, r->ms_verify);
    for (const sp::ObjectTruth& o : rf.truth.objects) {
      auto on = On(*r, o.label);
      for (const auto* d : on)
        std::printf("  %s: %s %.2f %s\n", o.id.c_str(), d->model.c_str(), d->similarity,
                    std::string(sp::SourceName(d->source)).c_str());
      if (!on.empty() && on.front()->model == expected.at(o.id)) ++correct[o.id];
    }
  }
  for (const auto& [id, model] : expected) {
    EXPECT_GT(correct[id], frames / 2) << id << " recognised as " << model << " in " << correct[id]
                                       << "/" << frames << " frames";
  }
}

// The frame's shared quantization and li::MatchPyramid give exactly what
// cv::linemod's own Detector::match gives on the same region: every match
// (template, position, similarity), with the regions' sources served from
// the cache (caching detector) or scored directly; a local search returns
// those of the full search that come from near the predicted position.
TEST_F(RecognizerTest, DirectScoringEqualsLinemodMatch) {
  namespace li = sp::linemod_internal;
  for (const auto& m : *models_) ASSERT_NE(m, nullptr);
  const sp::LinemodParams params;
  cv::Ptr<cv::linemod::Detector> plain = li::MakeDetector(params);
  cv::Ptr<cv::linemod::Detector> caching = li::MakeCachingDetector(params);
  const auto [ids, model_of] = AddClasses(*models_, {plain.get(), caching.get()});
  auto renderer = sp::Renderer::Create(*sp::ParseScene(GroundScene(kBoxAndBall, 2, 3)));
  ASSERT_TRUE(renderer.ok());
  sp::RenderedFrame rf = (*renderer)->Render(0);
  sp::SegmentationResult seg = TruthSegments(rf);
  auto image = li::PrepareImage(rf.frame.color, rf.frame.depth, params);
  ASSERT_TRUE(image.ok());
  cv::Mat mask = cv::Mat::zeros(image->color.size(), CV_8UC1);
  std::vector<cv::Rect> areas;
  for (const sp::Segment& s : seg.segments) {
    cv::Mat grown;
    cv::dilate(s.mask, grown, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(25, 25)));
    mask(cv::Rect(0, 0, grown.cols, grown.rows)) |= grown;
    areas.push_back(cv::Rect(s.bbox.x - 12, s.bbox.y - 12, s.bbox.width + 24, s.bbox.height + 24) &
                    cv::Rect(0, 0, mask.cols, mask.rows));
  }
  li::FrameQuantization q(*caching, *image, mask, areas);
  ASSERT_TRUE(q.Register());
  const auto key = MatchKey;
  int compared = 0, local_found = 0;
  for (const sp::Segment& s : seg.segments) {
    const cv::Rect region = li::FitRegion(s.bbox, cv::Size(200, 200), image->color.size(),
                                          li::RegionAlignment(params), 2);
    std::vector<cv::Rect> pieces;
    for (const cv::Rect& a : areas) pieces.push_back(a & region);
    ASSERT_TRUE(q.Ensure(pieces).ok());
    cv::Mat m = mask(region).clone();
    const std::vector<cv::Mat> masks = {m, m};
    std::vector<cv::linemod::Match> expected, served, direct;
    plain->match(li::Sources(*image, region), 75.0f, expected, ids, cv::noArray(), masks);
    caching->match({image->color(region), image->depth_mm(region)}, 75.0f, served, ids,
                   cv::noArray(), masks);
    auto spread = li::SpreadRegion(q, region, params.T);
    ASSERT_TRUE(spread.ok()) << spread.status().ToString();
    for (const cv::String& id : ids) {
      const auto& views = model_of.at(id)->views;
      for (size_t t = 0; t < views.size(); ++t) {
        std::vector<li::PyramidMatch> found;
        li::MatchPyramid(*spread, params.T, views[t].templates, 75.0f, &found);
        for (const auto& p : found) direct.emplace_back(p.x, p.y, p.similarity, id, static_cast<int>(t));
      }
    }
    std::set<std::string> a, b, c, all;
    for (const auto& x : direct) all.insert(key(x));
    // Detector::match's own de-duplication: sorted, equal position,
    // similarity and class are one match.
    std::sort(direct.begin(), direct.end());
    direct.erase(std::unique(direct.begin(), direct.end()), direct.end());
    for (const auto& x : expected) a.insert(key(x));
    for (const auto& x : served) b.insert(key(x));
    for (const auto& x : direct) c.insert(key(x));
    ASSERT_FALSE(a.empty()) << "no match to compare on segment " << s.id;
    // The plain detector quantizes the region alone (its borders differ
    // from the frame's): equal where it matters, so compare the sets.
    EXPECT_EQ(b, c) << "segment " << s.id;
    size_t same = 0;
    for (const auto& k : a) same += b.count(k);
    EXPECT_GE(same, a.size() * 9 / 10) << "segment " << s.id;
    compared += static_cast<int>(c.size());
    // Local search around the best match: a subset of the full search
    // that still holds the best match.
    const cv::linemod::Match& best = served.front();
    const cv::Rect near(best.x - 1 - 8, best.y - 1 - 8, 17, 17);
    const auto& views = model_of.at(best.class_id)->views;
    std::vector<li::PyramidMatch> found;
    li::MatchPyramid(*spread, params.T, views[static_cast<size_t>(best.template_id)].templates, 75.0f,
                     &found, &near);
    bool has_best = false;
    for (const auto& p : found) {
      const cv::linemod::Match lm(p.x, p.y, p.similarity, best.class_id, best.template_id);
      EXPECT_TRUE(all.count(key(lm))) << "local match not in the full search: " << key(lm);
      has_best = has_best || key(lm) == key(best);
    }
    EXPECT_TRUE(has_best) << "local search lost the best match " << key(best);
    local_found += has_best;
  }
  EXPECT_GT(compared, 0);
  EXPECT_GT(local_found, 0);
}

// Unmasked, on a region quantized on its own (as Recognizer::Match does for
// unknown-object reasoning): li::MatchPyramid gives exactly Detector::match's
// matches, also where templates come close to the region's edges.
TEST_F(RecognizerTest, DirectScoringEqualsLinemodMatchOnUnmaskedRegion) {
  namespace li = sp::linemod_internal;
  const sp::LinemodParams params;
  cv::Ptr<cv::linemod::Detector> plain = li::MakeDetector(params);
  const auto [ids, model_of] = AddClasses(*models_, {plain.get()});
  auto renderer = sp::Renderer::Create(*sp::ParseScene(GroundScene(kBoxAndBall, 2, 3)));
  ASSERT_TRUE(renderer.ok());
  sp::RenderedFrame rf = (*renderer)->Render(0);
  auto image = li::PrepareImage(rf.frame.color, rf.frame.depth, params);
  ASSERT_TRUE(image.ok());
  const auto key = MatchKey;
  long compared = 0;
  // With the vector code and with its scalar fallback.
  for (const bool vectors : {true, false})
  for (const sp::Segment& s : TruthSegments(rf).segments) {
    li::UseVectorInstructions(vectors);
    SCOPED_TRACE(vectors ? "vector code" : "scalar fallback");
    // Tight regions, as the reasoner's padded crops are.
    for (const cv::Size min : {cv::Size(160, 160), cv::Size(208, 176)}) {
      const cv::Rect region = li::FitRegion(s.bbox, min, image->color.size(),
                                            li::RegionAlignment(params), 2);
      const std::vector<cv::Mat> crop = li::Sources(*image, region);
      std::vector<cv::linemod::Match> expected, direct;
      plain->match(crop, 60.0f, expected, ids);
      li::LinemodImage own{crop[0], crop[1], region.size()};
      const cv::Rect whole(0, 0, region.width, region.height);
      li::FrameQuantization q(*plain, own, cv::Mat(), {whole});
      ASSERT_TRUE(q.Ensure({whole}).ok());
      auto spread = li::SpreadRegion(q, whole, params.T);
      ASSERT_TRUE(spread.ok()) << spread.status().ToString();
      for (const cv::String& id : ids) {
        const auto& views = model_of.at(id)->views;
        for (size_t t = 0; t < views.size(); ++t) {
          if (views[t].width() + 64 > region.width || views[t].height() + 64 > region.height) continue;
          std::vector<li::PyramidMatch> found;
          li::MatchPyramid(*spread, params.T, views[t].templates, 60.0f, &found);
          for (const auto& p : found) direct.emplace_back(p.x, p.y, p.similarity, id, static_cast<int>(t));
        }
      }
      std::sort(direct.begin(), direct.end());
      direct.erase(std::unique(direct.begin(), direct.end()), direct.end());
      std::set<std::string> a, c;
      for (const auto& x : expected) {
        const auto& v = model_of.at(x.class_id)->views[static_cast<size_t>(x.template_id)];
        if (v.width() + 64 <= region.width && v.height() + 64 <= region.height) a.insert(key(x));
      }
      for (const auto& x : direct) c.insert(key(x));
      ASSERT_FALSE(a.empty()) << "no match to compare on segment " << s.id;
      EXPECT_EQ(a, c) << "segment " << s.id << " region " << region;
      compared += static_cast<long>(a.size());
    }
  }
  li::UseVectorInstructions(true);
  EXPECT_GT(compared, 0);
}

// A red and a blue box of one shape: LINE-MOD (shape) matches both models on
// each box, the H-S check verifies only the right color, and both
// detections are reported on the intersecting region.
TEST_F(RecognizerTest, HsVerificationRejectsSameShapeOtherColor) {
  ASSERT_NE(*blue_box_, nullptr);
  // The verification and tracking themselves: without pruning, which would
  // leave the other color's model out before matching (pruning_test.cpp).
  sp::RecognizerConfig config = sp::RecognizerConfig::Ground();
  config.prune = false;
  sp::Recognizer rec(config);
  ASSERT_TRUE(rec.SetModels({(*models_)[0], *blue_box_}).ok());
  const std::string objects = R"(
    {"id": "red", "kind": "box", "size": [0.12, 0.10, 0.10], "position": [-0.15, 0.05], "yaw_deg": 10, "color": "red"},
    {"id": "blue", "kind": "box", "size": [0.12, 0.10, 0.10], "position": [0.15, 0.05], "yaw_deg": 10, "color": "blue"})";
  auto renderer = sp::Renderer::Create(*sp::ParseScene(GroundScene(objects, 5, 11)));
  ASSERT_TRUE(renderer.ok());
  int verified_right = 0, rejected_wrong = 0, wrong_verified = 0, both_reported = 0;
  const int frames = (*renderer)->frame_count();
  for (int i = 0; i < frames; ++i) {
    sp::RenderedFrame rf = (*renderer)->Render(i);
    sp::SegmentationResult seg = TruthSegments(rf);
    auto r = rec.Recognize(rf.frame, &seg);
    ASSERT_TRUE(r.ok());
    for (const sp::ObjectTruth& o : rf.truth.objects) {
      const std::string right = o.color + "_box";
      bool saw_right = false, saw_wrong = false;
      for (const auto* d : On(*r, o.label)) {
        if (d->model == right) {
          saw_right = true;
          if (d->source == sp::DetectionSource::kLinemodHs && d->color == o.color) ++verified_right;
        } else {
          saw_wrong = true;
          if (d->source == sp::DetectionSource::kLinemod && d->color.empty()) ++rejected_wrong;
          if (d->source == sp::DetectionSource::kLinemodHs) ++wrong_verified;
        }
      }
      if (saw_right && saw_wrong) ++both_reported;
    }
  }
  std::printf("verified right %d, rejected wrong %d, wrong verified %d, both reported %d (of %d)\n",
              verified_right, rejected_wrong, wrong_verified, both_reported, 2 * frames);
  EXPECT_GT(verified_right, frames);   // a clear majority of the 2 x frames object views
  EXPECT_GT(rejected_wrong, 0);        // the other color's match was seen and rejected
  EXPECT_EQ(wrong_verified, 0);        // never verified
  EXPECT_GT(both_reported, 0);         // intersecting detections are all reported
}

// Tracking before detection: a segment tracked as the model that is there is
// matched against that model only (fewer templates, same detection); a
// segment tracked as another model loses its track and is matched against
// the whole library in the same call, which finds the right model.
TEST_F(RecognizerTest, TrackHoldsOrFallsBackToTheWholeLibrary) {
  for (const auto& m : *models_) ASSERT_NE(m, nullptr);
  // The verification and tracking themselves: without pruning, which would
  // leave the other color's model out before matching (pruning_test.cpp).
  sp::RecognizerConfig config = sp::RecognizerConfig::Ground();
  config.prune = false;
  sp::Recognizer rec(config);
  ASSERT_TRUE(rec.SetModels(*models_).ok());
  const std::string objects = R"(
    {"id": "box", "kind": "box", "size": [0.12, 0.10, 0.10], "position": [-0.3, 0.05], "yaw_deg": 20, "color": "red"},
    {"id": "ball", "kind": "sphere", "diameter": 0.11, "position": [0.1, 0.0], "color": "blue"})";
  auto renderer = sp::Renderer::Create(*sp::ParseScene(GroundScene(objects, 3, 5)));
  ASSERT_TRUE(renderer.ok());
  const std::map<std::string, std::string> right = {{"box", "red_box"}, {"ball", "blue_ball"}};
  const std::map<std::string, std::string> wrong = {{"box", "blue_ball"}, {"ball", "red_box"}};
  auto verified = [](const sp::RecognitionResult& r, int label, const std::string& model) {
    for (const auto* d : On(r, label))
      if (d->model == model && d->source == sp::DetectionSource::kLinemodHs) return true;
    return false;
  };
  int held = 0, recovered = 0, checked = 0, local_held = 0;
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    sp::RenderedFrame rf = (*renderer)->Render(i);
    sp::SegmentationResult seg = TruthSegments(rf);
    auto full = rec.Recognize(rf.frame, &seg);
    ASSERT_TRUE(full.ok());
    EXPECT_EQ(full->tracked, 0);
    std::vector<sp::SegmentTrack> good, bad;
    for (const sp::ObjectTruth& o : rf.truth.objects) {
      if (!verified(*full, o.label, right.at(o.id))) continue;  // nothing to track
      good.push_back({o.label, right.at(o.id)});
      bad.push_back({o.label, wrong.at(o.id)});
    }
    if (good.empty()) continue;
    ++checked;
    auto tracked = rec.Recognize(rf.frame, &seg, good);
    ASSERT_TRUE(tracked.ok());
    EXPECT_EQ(tracked->tracked, static_cast<int>(good.size()));
    EXPECT_EQ(tracked->tracks_lost, 0);
    EXPECT_LT(tracked->templates_matched, full->templates_matched);
    auto lost = rec.Recognize(rf.frame, &seg, bad);
    ASSERT_TRUE(lost.ok());
    EXPECT_EQ(lost->tracks_lost, static_cast<int>(bad.size()));
    for (const sp::SegmentTrack& t : good) {
      held += verified(*tracked, t.segment_id, t.model);
      recovered += verified(*lost, t.segment_id, t.model);
    }
    // With the model's box (as the pipeline predicts it from the last
    // frame; here this frame's full-search box): searched locally, and the
    // track holds wherever it held searched over the whole region.
    std::vector<sp::SegmentTrack> boxed = good;
    for (sp::SegmentTrack& t : boxed)
      for (const auto& d : full->detections)
        if (d.segment_id == t.segment_id && d.model == t.model && d.bbox.x > 0 && d.bbox.y > 0)
          t.box = d.bbox;
    auto local = rec.Recognize(rf.frame, &seg, boxed);
    ASSERT_TRUE(local.ok());
    int with_box = 0;
    for (const sp::SegmentTrack& t : boxed) with_box += t.box.area() > 0;
    EXPECT_EQ(local->tracked_local, with_box);
    EXPECT_LE(local->templates_matched, tracked->templates_matched);
    for (const sp::SegmentTrack& t : boxed) {
      if (t.box.area() <= 0) continue;
      EXPECT_EQ(verified(*local, t.segment_id, t.model), verified(*tracked, t.segment_id, t.model))
          << t.model << " on segment " << t.segment_id;
      local_held += verified(*local, t.segment_id, t.model);
    }
    // A skipped segment gets no detection at all.
    std::vector<sp::SegmentTrack> skip = {{good[0].segment_id, "", true}};
    auto skipped = rec.Recognize(rf.frame, &seg, skip);
    ASSERT_TRUE(skipped.ok());
    EXPECT_EQ(skipped->skipped, 1);
    EXPECT_TRUE(On(*skipped, good[0].segment_id).empty());
  }
  ASSERT_GT(checked, 0) << "no frame with a verified detection to track";
  EXPECT_GT(held, 0);
  EXPECT_EQ(held, recovered);
  EXPECT_GT(local_held, 0);
}

// Occlusion: a yellow block with a green cube standing on it (its top and
// back edge hidden). The block's own templates, trained on the block alone,
// stay below the 90 % tabletop threshold; re-scored without the features
// that fall on the cube (the nearer segment), the block is found and
// HS-verified in more frames. Truth segments from the renderer; the block is
// passed as left unverified before (what makes it an occlusion candidate).
TEST(RecognizerOcclusionTest, BlockUnderACubeIsFoundWithoutTheCubesFeatures) {
  const std::string block =
      R"({"id": "m", "kind": "box", "size": [0.12, 0.08, 0.04], "color": "yellow"})";
  const std::string cube = R"({"id": "m", "kind": "box", "size": [0.05, 0.05, 0.05], "color": "green"})";
  sp::TrainingOptions t;  // the tabletop defaults (0.7/1.0/1.4 m, 30/50 deg, 6 azimuths)
  auto block_model = Train("yellow_block", block, t);
  auto cube_model = Train("green_cube", cube, t);
  ASSERT_TRUE(block_model && cube_model);
  const std::string scene = R"({"name": "occl", "scenario": "tabletop",
    "support": {"kind": "table", "height": 0.72, "extent": [1.4, 1.0], "color": "beige", "texture": "wood"},
    "camera": {"trajectory": {"type": "arc", "center": [0.0, 0.0, 0.0], "radius": 0.8, "height": 0.6,
               "from_deg": -20, "to_deg": 20, "frames": 5}},
    "noise": {"enabled": true, "seed": 3},
    "objects": [
      {"id": "block", "kind": "box", "size": [0.12, 0.08, 0.04], "position": [0.0, 0.0], "yaw_deg": 5, "color": "yellow"},
      {"id": "cube", "kind": "box", "size": [0.05, 0.05, 0.05], "on": "block", "offset": [0.0, 0.0], "color": "green"}]})";
  auto renderer = sp::Renderer::Create(*sp::ParseScene(scene));
  ASSERT_TRUE(renderer.ok()) << renderer.status().ToString();
  int found[2] = {0, 0}, kept = 0;
  for (int with = 0; with < 2; ++with) {
    sp::RecognizerConfig c = sp::RecognizerConfig::Tabletop();
    c.occlusion_slack = with ? 0.1 : 0.0;
    sp::Recognizer rec(c);
    ASSERT_TRUE(rec.SetModels({block_model, cube_model}).ok());
    for (int i = 0; i < (*renderer)->frame_count(); ++i) {
      sp::RenderedFrame rf = (*renderer)->Render(i);
      sp::SegmentationResult seg = TruthSegments(rf);
      // The block was left unverified before (as the pipeline tells it).
      std::vector<sp::SegmentTrack> tracks;
      for (const sp::ObjectTruth& o : rf.truth.objects)
        if (o.id == "block") tracks.push_back({o.label, "", false});
      auto r = rec.Recognize(rf.frame, &seg, tracks);
      ASSERT_TRUE(r.ok());
      kept += with ? r->occlusion_found : 0;
      for (const sp::ObjectTruth& o : rf.truth.objects) {
        if (o.id != "block") continue;
        for (const auto* d : On(*r, o.label)) {
          if (d->model == "yellow_block" && d->source == sp::DetectionSource::kLinemodHs) {
            ++found[with];
            break;
          }
        }
      }
    }
  }
  std::printf("block verified in %d/%d frames without, %d with occlusion re-scoring (%d kept)\n",
              found[0], (*renderer)->frame_count(), found[1], kept);
  EXPECT_GT(found[1], found[0]);
  EXPECT_GT(kept, 0);
}

// The de-duplication of a region's matches does not depend on the other
// classes matched there (the cause of pruned and unpruned recognition
// choosing different views of a kept model): class "a" has views 0 and 1
// matched at the same position with the same similarity, class "b" a
// match of that similarity too. cv::linemod's own sort + unique keeps a's
// view 1 or not depending on where b's match sorts; DedupMatches gives a's
// matches alone, in every order of the input.
TEST(RecognizerDedupTest, DuplicatesAreMergedWhateverElseWasMatched) {
  namespace li = sp::linemod_internal;
  using M = cv::linemod::Match;
  const std::vector<M> a = {M(10, 20, 90.f, "a", 0), M(10, 20, 90.f, "a", 1), M(12, 20, 90.f, "a", 1),
                            M(10, 20, 85.f, "a", 2), M(10, 20, 90.f, "a", 0)};
  const std::vector<M> b = {M(10, 20, 90.f, "b", 0), M(40, 20, 90.f, "b", 1)};
  auto keys = [](const std::vector<M>& v) {
    std::vector<std::string> out;
    for (const M& m : v) out.push_back(fmt::format("{} {} {} {:.1f} {}", m.class_id, m.x, m.y, m.similarity, m.template_id));
    return out;
  };
  std::vector<M> alone = a;
  li::DedupMatches(&alone);
  // a's view 1 at (10, 20) is a duplicate of view 0 there: three remain.
  EXPECT_EQ(keys(alone), (std::vector<std::string>{"a 10 20 90.0 0", "a 12 20 90.0 1", "a 10 20 85.0 2"}));
  std::vector<M> both = a;
  both.insert(both.end(), b.begin(), b.end());
  std::vector<M> other = b;
  li::DedupMatches(&other);
  std::vector<std::string> want = keys(alone);
  for (const std::string& k : keys(other)) want.push_back(k);
  // The old de-duplication, over a's matches with and without b's: it
  // depends on the order std::sort leaves equal matches of a and b in.
  std::vector<M> old = both;
  std::sort(old.begin(), old.end());
  old.erase(std::unique(old.begin(), old.end()), old.end());
  std::vector<M> old_alone = a;
  std::sort(old_alone.begin(), old_alone.end());
  old_alone.erase(std::unique(old_alone.begin(), old_alone.end()), old_alone.end());
  std::printf("cv::linemod's de-duplication keeps %zu of a's matches alone, %zu with b's\n", old_alone.size(),
              old.size() - b.size());
  std::vector<size_t> order(both.size());
  std::iota(order.begin(), order.end(), 0);
  int orders = 0;
  do {
    std::vector<M> in;
    for (size_t i : order) in.push_back(both[i]);
    li::DedupMatches(&in);
    ASSERT_EQ(keys(in), want);
    ++orders;
  } while (std::next_permutation(order.begin(), order.end()) && orders < 5040);
  EXPECT_EQ(orders, 5040);
}

TEST(RecognizerConfigTest, BadInputIsAnError) {
  sp::Recognizer rec;
  sp::Frame empty;
  EXPECT_FALSE(rec.Recognize(empty).ok());
  sp::RecognizerConfig bad;
  bad.similarity_threshold = 1.5;
  EXPECT_FALSE(bad.Validate().ok());
  sp::RecognizerConfig bad_occlusion;
  bad_occlusion.min_visible_features = 0;
  EXPECT_FALSE(bad_occlusion.Validate().ok());
  sp::RecognizerConfig bad_fallback;
  bad_fallback.fallback_models = -1;
  EXPECT_FALSE(bad_fallback.Validate().ok());
  bad_fallback.fallback_models = 0;  // unbounded
  EXPECT_TRUE(bad_fallback.Validate().ok());
  EXPECT_FALSE(sp::Recognizer(bad).SetModels(std::vector<std::shared_ptr<const sp::ObjectModel>>{}).ok());
}

}  // namespace
