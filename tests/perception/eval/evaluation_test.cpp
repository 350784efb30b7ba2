// The evaluation harness on small suites, scored against the renderer's
// truth (or mOSD's labels): relations (paper Tables 2/4; F-scores must reach
// the paper's), unknown objects' shape/color (Tables 1/3), per-object type
// and color counts with the final interpretation of a moving run (Tables
// 5/6), and the labelled-sequence path (truth files).
#include "scenekb/perception/eval/evaluation.h"

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sources.h"
#include "support/data.h"
#include "support/temp_dir.h"

namespace scenekb::perception {
namespace {

// A labelled frame's objects as a truth file lists them: id, color, image
// box (and type when `with_type`) of every object in view of `rf`.
nlohmann::json LabelledObjects(const RenderedFrame& rf, bool with_type) {
  nlohmann::json objects = nlohmann::json::array();
  for (const auto& o : rf.truth.objects) {
    cv::Rect b = cv::boundingRect(rf.object_ids == o.label);
    if (b.empty()) continue;  // not in view: not labelled
    nlohmann::json j = {{"id", o.id}, {"color", o.color}, {"bbox", {b.x, b.y, b.width, b.height}}};
    if (with_type) j["type"] = o.type;
    objects.push_back(std::move(j));
  }
  return objects;
}

// Feeds every frame of `source_spec` to `ev`, with its truth-file label
// where it has one.
struct Fed {
  int frames = 0, labelled = 0;
};
Fed AddLabelledFrames(const std::string& source_spec, const TruthFile& truth,
                      SequenceEvaluator* ev) {
  Fed fed;
  auto source = OpenSource(source_spec);
  EXPECT_TRUE(source.ok()) << source.status().ToString();
  if (!source.ok()) return fed;
  for (;; ++fed.frames) {
    auto frame = (*source)->Next();
    if (!frame.ok()) break;
    const TruthFileFrame* tf = FindTruthFrame(truth, fed.frames, *frame);
    fed.labelled += tf != nullptr;
    EXPECT_TRUE(ev->Add(*frame, tf ? &tf->label : nullptr).ok()) << "frame " << fed.frames;
  }
  return fed;
}

TEST(GenerateRelationScene, TruthHasTheIntendedRelation) {
  std::mt19937_64 rng(7);
  for (Scenario sc : {Scenario::kTabletop, Scenario::kGround}) {
    for (int i = 0; i < 5; ++i) {
      auto on = Renderer::Create(GenerateRelationScene(RelationSceneKind::kOn, sc, 2, rng, "on"));
      ASSERT_TRUE(on.ok());
      EXPECT_EQ((*on)->relations().on.size(), 1u);
      EXPECT_TRUE((*on)->relations().near.empty());
      auto nr =
          Renderer::Create(GenerateRelationScene(RelationSceneKind::kNear, sc, 2, rng, "near"));
      ASSERT_TRUE(nr.ok());
      EXPECT_TRUE((*nr)->relations().on.empty());
      EXPECT_EQ((*nr)->relations().near.size(), 2u);
      auto none =
          Renderer::Create(GenerateRelationScene(RelationSceneKind::kNone, sc, 2, rng, "none"));
      ASSERT_TRUE(none.ok());
      EXPECT_TRUE((*none)->relations().on.empty());
      EXPECT_TRUE((*none)->relations().near.empty());
    }
  }
}

TEST(RunRelationSuite, RejectsBadOptions) {
  RelationSuiteOptions o;
  o.frames = 0;
  EXPECT_FALSE(RunRelationSuite(o).ok());
}

// The paper's F-scores (Tables 2/4) on a small suite (4 on + 4 near + 4
// no-relation scenes). Enabled at 14:35 UTC once the segmenter split stacks
// (f2d33d0) and the world model kept them apart (b5bc892): all relations
// 1.000 on this suite. `stable` too since the world model keeps the
// segmenter's knowledge of hidden footprints when it re-measures a box on a
// turned frame (the lower object's footprint was short under the object on
// it: believed 0.37 vs true 0.95); 20-scene suites: stable F 1.000
// tabletop, 0.974 ground.
void CheckSuite(Scenario sc, double on, double stable, double support_f, double clear, double near) {
  RelationSuiteOptions o;
  o.scenario = sc;
  o.scenes_per_kind = 4;
  o.frames = 4;
  o.seed = 11;
  auto r = RunRelationSuite(o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  std::cout << RelationTableMarkdown(*r);
  for (const auto& s : r->scenes) {
    for (const auto& fp : s.false_positives) std::cout << s.name << " FP " << fp << "\n";
    for (const auto& fn : s.false_negatives) std::cout << s.name << " FN " << fn << "\n";
    for (const auto& st : s.stability) std::cout << s.name << " " << st << "\n";
  }
  const std::string support = SupportPredicate(sc);
  // Every relation occurred in the truth, so the scores are not vacuous.
  for (const auto& key : r->order) EXPECT_GT(r->counts.at(key).tp + r->counts.at(key).fn, 0) << key;
  EXPECT_GE(r->counts.at("on").f_score(), on);
  EXPECT_GE(r->counts.at("stable").f_score(), stable);
  EXPECT_GE(r->counts.at(support).f_score(), support_f);
  EXPECT_GE(r->counts.at("clear").f_score(), clear);
  EXPECT_GE(r->counts.at("near").f_score(), near);
}

// Paper Table 4 (tabletop) and Table 2 (ground) F-scores.
TEST(RunRelationSuite, TabletopReachesThePaper) {
  CheckSuite(Scenario::kTabletop, 0.9744, 0.9444, 0.9901, 0.9901, 1.0);
}
TEST(RunRelationSuite, GroundReachesThePaper) {
  CheckSuite(Scenario::kGround, 0.9231, 0.9412, 0.9806, 0.9806, 1.0);
}

// Tables 1/3 on a small suite: the paper's ground library (large black box,
// beach ball, green and red cylinders), two unknown objects x 3 trials,
// real segmentation.
TEST(RunUnknownSuite, SmallBallAndSmallBoxGetTheirShapes) {
  UnknownSuiteOptions o = PaperUnknownSuite(Scenario::kGround);
  std::vector<ObjectDesc> unknown;
  for (const auto& u : o.unknown) {
    if (u.id == "pink_ball" || u.id == "black_box") unknown.push_back(u);
  }
  ASSERT_EQ(unknown.size(), 2u);
  o.unknown = unknown;
  o.trials = 3;
  o.seed = 5;
  auto r = RunUnknownSuite(o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const std::string table = UnknownTableMarkdown(*r);
  std::cout << table;
  // Each header cell names one column: the two groups' "none" are told apart.
  const std::string header = table.substr(table.find("| object |"));
  EXPECT_EQ(header.substr(0, header.find('\n')).find(" none |"), std::string::npos) << header;
  EXPECT_NE(table.find(" no shape |"), std::string::npos);
  EXPECT_NE(table.find(" no color |"), std::string::npos);
  EXPECT_EQ(r->trials_run, 6);
  EXPECT_EQ(r->missed.at("pink_ball") + r->missed.at("black_box"), 0);
  // Unknown to the recognizer too (no known model's verified match).
  EXPECT_EQ(r->recognized.at("pink_ball") + r->recognized.at("black_box"), 0);
  EXPECT_GE(r->shapes["pink_ball"]["sphere"], 2);
  EXPECT_GE(r->shapes["black_box"]["prism"], 2);
  EXPECT_GE(r->shape_accuracy(), 0.66);
  // The color columns are the known models' colors plus none.
  EXPECT_EQ(r->color_columns.back(), "none");
  EXPECT_NE(std::find(r->color_columns.begin(), r->color_columns.end(), "green"),
            r->color_columns.end());
}

// A relation with no instance at all has no precision, recall or F-score:
// its row says n/a, not 1.000.
TEST(Counts, MarkdownCellsSayNaForWhatMeasuredNothing) {
  EXPECT_EQ(Counts{}.MarkdownCells(), "0 | 0 | 0 | n/a | n/a | n/a");
  EXPECT_EQ((Counts{0, 0, 2}).MarkdownCells(), "0 | 0 | 2 | n/a | 0.000 | 0.000");
  EXPECT_EQ((Counts{3, 1, 0}).MarkdownCells(), "3 | 1 | 0 | 0.750 | 1.000 | 0.857");
}

TEST(RunUnknownSuite, RejectsEmptyLists) {
  UnknownSuiteOptions o = PaperUnknownSuite(Scenario::kTabletop);
  o.unknown.clear();
  EXPECT_FALSE(RunUnknownSuite(o).ok());
}

// Tables 5/6 on a small moving run: four known objects (models trained from
// the renderer), the camera driving past them; every object is believed
// with its true type and color, and its true type is the type its LINE-MOD
// detections name most often.
TEST(RunMovingRun, FinalInterpretationMatchesTruth) {
  SceneDescription full = PaperMovingScene(12, 3);
  SceneDescription scene = full;
  scene.objects.clear();
  for (const auto& o : full.objects) {
    if (o.id == "red_cylinder" || o.id == "pink_ball" || o.id == "red_pin" ||
        o.id == "yellow_ball") {
      scene.objects.push_back(o);
    }
  }
  ASSERT_EQ(scene.objects.size(), 4u);
  // The robot passes the left part of the layout.
  scene.trajectory.clear();
  for (int i = 0; i < 12; ++i) {
    double x = -0.9 + 1.2 * i / 11;
    scene.trajectory.push_back(LookAt({x, -1.0, 0.5}, {0.7 * x - 0.1, 0.1, 0.08}));
  }
  scenekb::testing::TempDir models("scenekb_eval_models");
  MovingRunOptions mo;
  mo.scene = scene;
  mo.models_dir = models.path();  // kept for the labelled replay below
  mo.training.sphere.distances_m = {0.9, 1.2, 1.6};
  mo.training.sphere.elevations_deg = {15, 28};
  mo.training.sphere.azimuths = 6;
  int frames_seen = 0;
  mo.on_frame = [&](const Frame&, const StepResult&, int) { ++frames_seen; };
  auto r = RunMovingRun(mo);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  std::cout << TypeTableMarkdown(*r) << ColorTableMarkdown(*r);
  EXPECT_EQ(r->frames, 12);
  EXPECT_EQ(frames_seen, 12 - r->frame_errors);
  EXPECT_EQ(r->frame_errors, 0);
  int rows = 0;
  for (const auto& o : r->objects) {
    if (o.id == "(background)") continue;
    ++rows;
    EXPECT_TRUE(o.believed) << o.id;
    EXPECT_EQ(o.believed_type, o.truth_type) << o.id;
    EXPECT_EQ(o.believed_color, o.truth_color) << o.id;
    // The true type is detected most often (ties allowed; the paper's beach
    // ball had equal counts).
    const int right = o.type_counts.count(o.truth_type) ? o.type_counts.at(o.truth_type) : 0;
    EXPECT_GT(right, 0) << o.id;
    for (const auto& [type, n] : o.type_counts) EXPECT_GE(right, n) << o.id << " " << type;
  }
  EXPECT_EQ(rows, 4);
  EXPECT_EQ(r->types_right(), 4);
  EXPECT_EQ(r->colors_right(), 4);
  EXPECT_EQ(r->unmatched_believed_final, 0);

  // The same run as a labelled sequence: a TUM directory and a truth file
  // with image boxes, types and colors only (as for real data). Detections
  // are attributed by box IoU and believed objects matched by their
  // projected boxes; the interpretation is the same.
  auto renderer = Renderer::Create(scene);
  ASSERT_TRUE(renderer.ok());
  scenekb::testing::TempDir tum("scenekb_eval_tum");
  ASSERT_TRUE(WriteTumDataset(**renderer, tum.path()).ok());
  nlohmann::json frames = nlohmann::json::array();
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    RenderedFrame rf = (*renderer)->Render(i);
    frames.push_back({{"frame", i}, {"objects", LabelledObjects(rf, true)}});
  }
  auto truth =
      ParseTruthFile(nlohmann::json{{"scenario", "ground"}, {"frames", frames}}.dump(), "moving");
  ASSERT_TRUE(truth.ok()) << truth.status().ToString();
  SequenceOptions so;
  so.scenario = Scenario::kGround;
  so.models_dir = models.path();
  auto ev = SequenceEvaluator::Create(so);
  ASSERT_TRUE(ev.ok());
  Fed fed = AddLabelledFrames("tum:" + tum.path(), *truth, ev->get());
  EXPECT_EQ(fed.labelled, fed.frames);
  SequenceResult lr = (*ev)->Finish();
  std::cout << TypeTableMarkdown(lr) << ColorTableMarkdown(lr);
  EXPECT_EQ(lr.labelled_frames, 12);
  EXPECT_EQ(lr.types_right(), 4);
  EXPECT_EQ(lr.colors_right(), 4);
  for (const auto& o : lr.objects) {
    if (o.id == "(background)") continue;
    const int right = o.type_counts.count(o.truth_type) ? o.type_counts.at(o.truth_type) : 0;
    EXPECT_GT(right, 0) << o.id;
  }
}

TEST(TruthFile, ParsesFramesAndScenesAndNamesErrors) {
  auto t = ParseTruthFile(R"J({"scenario": "ground", "frames": [
      {"frame": 2, "objects": [{"id": "a", "type": "pin", "color": "red", "bbox": [10, 20, 30, 40]},
                              {"id": 7, "bbox_xyxy": [50, 60, 79, 99]}],
       "on": [["a", 7]], "clear": ["a"], "on_ground": [7], "uncertain": ["near(a, 7)"]},
      {"timestamp": 12.5}]})J",
                          "t.json");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(t->scenario, "ground");
  EXPECT_FALSE(t->independent);
  ASSERT_EQ(t->frames.size(), 2u);
  const FrameLabel& l = t->frames[0].label;
  ASSERT_EQ(l.objects.size(), 2u);
  EXPECT_EQ(l.objects[1].id, "7");
  EXPECT_EQ(l.objects[0].bbox, cv::Rect(10, 20, 30, 40));
  EXPECT_EQ(l.objects[1].bbox, cv::Rect(50, 60, 30, 40));
  EXPECT_TRUE(l.relations.labelled);
  EXPECT_FALSE(l.relations.has_stable);
  EXPECT_EQ(l.relations.on.at(0), (std::pair<std::string, std::string>{"a", "7"}));
  EXPECT_EQ(l.relations.on_support, std::vector<std::string>{"7"});
  EXPECT_EQ(l.relations.uncertain, std::vector<std::string>{"near(a,7)"});
  EXPECT_FALSE(t->frames[1].label.relations.labelled);
  Frame f;
  f.stamp_ns = 12'500'000'000;
  EXPECT_EQ(FindTruthFrame(*t, 2, Frame{}), &t->frames[0]);
  EXPECT_EQ(FindTruthFrame(*t, 5, f), &t->frames[1]);
  EXPECT_EQ(FindTruthFrame(*t, 5, Frame{}), nullptr);

  auto scenes = ParseTruthFile(R"({"scenes": [{"file": "learn6.pcd", "objects": []}]})", "s.json");
  ASSERT_TRUE(scenes.ok());
  EXPECT_TRUE(scenes->independent);
  f.name = "/data/mosd/learn6.pcd";
  EXPECT_EQ(FindTruthFrame(*scenes, 0, f), &scenes->frames[0]);
  f.name = "/data/mosd/xlearn6.pcd";
  EXPECT_EQ(FindTruthFrame(*scenes, 0, f), nullptr);

  for (const char* bad :
       {"[1]", "{\"frames\": 3}", "{\"frames\": [{\"objects\": []}]}",
        "{\"frames\": [{\"frame\": 0, \"on\": [[\"a\"]]}]}",
        "{\"frames\": [{\"frame\": 0, \"objects\": [{\"id\": \"a\", \"bbox\": [1, 2]}]}]}",
        "{\"frames\": [{\"frame\": 0, \"objects\": [{\"id\": 1}, {\"id\": 1}]}]}", "{nope"}) {
    auto r = ParseTruthFile(bad, "bad.json");
    EXPECT_FALSE(r.ok()) << bad;
    if (!r.ok()) {
      EXPECT_NE(r.status().message().find("bad.json"), std::string::npos) << bad;
    }
  }
  EXPECT_EQ(LoadTruthFile("/nonexistent/truth.json").status().code(), Status::Code::kNotFound);
}

TEST(SequenceEvaluator, RejectsBadOptionsAndLabels) {
  SequenceOptions bad;
  bad.repeat = 0;
  EXPECT_FALSE(SequenceEvaluator::Create(bad).ok());
  auto ev = SequenceEvaluator::Create(SequenceOptions{});
  ASSERT_TRUE(ev.ok());
  Frame frame;
  frame.color = cv::Mat(480, 640, CV_8UC3, cv::Scalar(0, 0, 0));
  frame.depth = cv::Mat(480, 640, CV_32FC1, cv::Scalar(0));
  FrameLabel label;
  label.labels = cv::Mat(10, 10, CV_16UC1, cv::Scalar(0));  // wrong size
  EXPECT_EQ((*ev)->Add(frame, &label).code(), Status::Code::kInvalidArgument);
  label.labels.release();
  label.objects.push_back(TruthObject{});  // no id
  EXPECT_EQ((*ev)->Add(frame, &label).code(), Status::Code::kInvalidArgument);
  // A frame the pipeline rejects (no depth: no support plane) is counted.
  EXPECT_TRUE((*ev)->Add(frame, nullptr).ok());
  SequenceResult r = (*ev)->Finish();
  EXPECT_EQ(r.frames, 1);
  EXPECT_EQ(r.frame_errors, 1);
}

// The labelled-sequence path on a rendered scene written as a TUM directory
// with a truth file of image boxes only (as a human would label a real
// sequence): the relations found equal the renderer's.
TEST(SequenceEvaluator, LabelledTumSequenceFromATruthFile) {
  std::mt19937_64 rng(21);
  SceneDescription scene =
      GenerateRelationScene(RelationSceneKind::kNear, Scenario::kTabletop, 4, rng, "near");
  auto renderer = Renderer::Create(scene);
  ASSERT_TRUE(renderer.ok());
  scenekb::testing::TempDir dir("scenekb_eval_test");
  ASSERT_TRUE(WriteTumDataset(**renderer, dir.path()).ok());
  nlohmann::json frames = nlohmann::json::array();
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    RenderedFrame rf = (*renderer)->Render(i);
    nlohmann::json f = {{"frame", i}, {"objects", LabelledObjects(rf, false)}};
    if (i == (*renderer)->frame_count() - 1) {
      const SceneRelations& tr = rf.truth.relations;
      f["on"] = tr.on;
      f["near"] = tr.near;
      f["clear"] = tr.clear;
      f["on_table"] = tr.on_support;
    }
    frames.push_back(f);
  }
  auto truth = ParseTruthFile(nlohmann::json{{"frames", frames}}.dump(), "rendered truth");
  ASSERT_TRUE(truth.ok()) << truth.status().ToString();
  SequenceOptions so;
  so.scenario = Scenario::kTabletop;
  auto ev = SequenceEvaluator::Create(so);
  ASSERT_TRUE(ev.ok());
  Fed fed = AddLabelledFrames("tum:" + dir.path(), *truth, ev->get());
  EXPECT_EQ(fed.frames, 4);
  EXPECT_EQ(fed.labelled, 4);
  SequenceResult r = (*ev)->Finish();
  std::cout << SequenceRelationTableMarkdown(r);
  for (const auto& e : r.relation_errors) std::cout << e << "\n";
  EXPECT_EQ(r.labelled_frames, 4);
  EXPECT_EQ(r.relation_counts.count("stable"), 0u);  // not labelled, not scored
  EXPECT_EQ(r.relation_counts["near"].tp, 2);
  EXPECT_EQ(r.relation_counts["near"].fp + r.relation_counts["near"].fn, 0);
  EXPECT_EQ(r.relation_counts["on_table"].tp, 2);
  EXPECT_EQ(r.relation_counts["clear"].f_score(), 1.0);
  EXPECT_EQ(r.unmatched_believed_final, 0);
}

// mOSD (real, labelled by relations.json, every scene its own capture): the
// truth file reads as is; the figures measured at 14:45 UTC were on 8/8,
// on_table 13/13, clear 13/13, near 0 TP / 2 FP (learn6: a 5.3 cm gap, the
// boxes' gap is below 5 cm along an axis).
TEST(SequenceEvaluator, MosdRelationsFromTheirLabels) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  auto truth = LoadTruthFile(dir + "/relations.json");
  ASSERT_TRUE(truth.ok()) << truth.status().ToString();
  EXPECT_TRUE(truth->independent);
  SequenceOptions so;
  so.scenario = Scenario::kTabletop;
  so.independent = true;
  auto ev = SequenceEvaluator::Create(so);
  ASSERT_TRUE(ev.ok());
  EXPECT_EQ(AddLabelledFrames("pcd:" + dir, *truth, ev->get()).labelled, 8);
  SequenceResult r = (*ev)->Finish();
  std::cout << SequenceRelationTableMarkdown(r);
  for (const auto& e : r.relation_errors) std::cout << e << "\n";
  EXPECT_EQ(r.frame_errors, 0);
  EXPECT_GE(r.relation_counts["on"].f_score(), 0.92);        // paper Table 4: 0.97
  EXPECT_GE(r.relation_counts["on_table"].f_score(), 0.95);  // 0.99
  EXPECT_GE(r.relation_counts["clear"].f_score(), 0.95);     // 0.99
}

}  // namespace
}  // namespace scenekb::perception
