// Evaluation harness (issue 6, "scenekb-eval"): generates rendered scenario
// suites with a seeded RNG, runs the Pipeline on their frames, matches the
// believed objects to the renderer's truth objects and scores the believed
// relations (paper Tables 2/4) and the unknown objects' attributes (Tables
// 1/3) against the truth. Truth comes only from the renderer (its geometry),
// never from the code under test.
//
// Matching: after the last frame of a scene, each believed object's reported
// box centre is taken to the world (= renderer support) frame with
// world_T_support() and matched greedily (nearest first) to the nearest
// unmatched truth object within `match_distance_m` of its centre (or within
// its true box grown by 2 cm). Unmatched believed objects take part in the
// relations under their own name, so every relation they appear in is a
// false positive; truth relations of unmatched truth objects are false
// negatives.
//
// Thread-safety: plain functions; each call owns its pipeline.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <opencv2/core/mat.hpp>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/frames/geometry.h"
#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/scene_description.h"
#include "scenekb/perception/world/relations.h"
#include "scenekb/status.h"

namespace scenekb::perception {

struct RenderedFrame;  // renderer.h
struct StepResult;     // pipeline.h
class WorldModel;      // world_model.h

enum class RelationSceneKind { kOn, kNear, kNone };
const char* RelationSceneKindName(RelationSceneKind kind);

// Makes `scene` a ground scene with the suites' ground support: a 5 x 5 m
// grey floor with noise texture at height 0 (scenario "ground").
void UseGroundSupport(SceneDescription* scene);

// A random scene of the relations suite: kOn has one object resting on
// another (plus a far one), kNear two objects with a 1.5-3.5 cm gap, kNone
// 2-3 objects at least 12 cm apart. Camera: a short arc (`frames` poses) in
// front of the objects. Deterministic for a given rng state.
SceneDescription GenerateRelationScene(RelationSceneKind kind, Scenario scenario, int frames,
                                       std::mt19937_64& rng, const std::string& name);

struct Counts {
  int tp = 0, fp = 0, fn = 0;
  double precision() const { return tp + fp == 0 ? 1.0 : double(tp) / (tp + fp); }
  double recall() const { return tp + fn == 0 ? 1.0 : double(tp) / (tp + fn); }
  double f_score() const {
    double p = precision(), r = recall();
    return p + r == 0 ? 0.0 : 2 * p * r / (p + r);
  }
  // Whether precision / recall / F-score measured anything (not 0/0): with no
  // instance at all a table says n/a rather than 1.000.
  bool has_precision() const { return tp + fp > 0; }
  bool has_recall() const { return tp + fn > 0; }
  bool has_f_score() const { return tp + fp + fn > 0; }
  // "TP | FP | FN | precision | recall | F-score" cells of a markdown row,
  // n/a for a ratio that measured nothing.
  std::string MarkdownCells() const;
};

struct RelationSuiteOptions {
  Scenario scenario = Scenario::kTabletop;
  int scenes_per_kind = 20;  // N on, N near, N no-relation scenes
  int frames = 4;            // frames per scene
  uint64_t seed = 1;
  double match_distance_m = 0.05;
};

struct SceneOutcome {
  std::string name;
  RelationSceneKind kind = RelationSceneKind::kNone;
  int truth_objects = 0, believed = 0, matched = 0;
  std::vector<std::string> false_positives, false_negatives;  // relation texts
  // "stability(o2) 0.43 (truth 0.78)" for every believed top of an on pair.
  std::vector<std::string> stability;
};

struct RelationSuiteResult {
  Scenario scenario = Scenario::kTabletop;
  // Keys: on, stable, on_table|on_ground, clear, near (in that order in
  // `order`).
  std::vector<std::string> order;
  std::map<std::string, Counts> counts;
  std::vector<SceneOutcome> scenes;
  int frames_processed = 0, frame_errors = 0;
  double seconds = 0;
};

// Renders and runs the suite. Fails only on invalid options or when the
// pipeline cannot be created; frames the pipeline rejects are counted in
// frame_errors.
Result<RelationSuiteResult> RunRelationSuite(const RelationSuiteOptions& options);

// Markdown table: relation | TP | FP | FN | precision | recall | F-score.
std::string RelationTableMarkdown(const RelationSuiteResult& result);

// ---------------------------------------------------------------------------
// Unknown objects (paper Tables 1 and 3; evaluation_unknown.cpp).
//
// The paper's experiment: models of some objects are trained (here from
// rendered views, training.h); each of the other objects is shown
// `trials` times (random pose, camera position on an arc, noise seed), the
// real Segmenter segments the frame, the segment covering the object (best
// IoU with the renderer's object mask, >= min_segment_iou) is reasoned about
// by UnknownObjectReasoner::Reason against the trained library, and the
// reasoned shape and color are tabulated against the renderer's truth. A
// trial whose object no segment covers is counted as `missed`. The
// recognizer also runs on the frame: trials where a known model's verified
// detection explains the segment are counted (`recognized`), as the pipeline
// would not treat the object as unknown there.

struct UnknownSuiteOptions {
  Scenario scenario = Scenario::kGround;
  std::vector<ObjectDesc> known;    // trained into the library (id = model name)
  std::vector<ObjectDesc> unknown;  // shown one at a time (id = row name)
  int trials = 5;                   // per unknown object
  uint64_t seed = 1;
  double min_segment_iou = 0.3;
  // When true the segments come from the renderer's masks (isolates the
  // reasoning from segmentation); default: the real Segmenter.
  bool truth_segments = false;
  TrainingOptions training;  // scenario field set from `scenario` when empty
};

// The paper's object sets: ground (known: large black box, beach ball,
// green and red cylinders; unknown: green pin, red pin, pink ball, small
// black box) and tabletop (known: pink box, brown tape (cylinder), yellow
// toy car, beige globe; unknown: red car, pumpkin, wagon, plastic bag).
// Renderer substitutes: the beach ball is yellow (the renderer has no
// multi-coloured surface), the pumpkin an orange sphere, the plastic bag a
// white sphere, the wagon a beige box.
UnknownSuiteOptions PaperUnknownSuite(Scenario scenario);

struct UnknownTrial {
  std::string object;
  int trial = 0;
  bool segmented = false;
  double segment_iou = 0;
  std::string shape, color;              // reasoned ("" when not segmented)
  std::string shape_model, color_model;  // known models that gave them
  double shape_similarity = 0, color_correlation = 0;
  std::string error;  // reasoning error, if any
  // The known model whose verified (LINE-MOD&HS) detection explains the
  // segment ("" = none): the pipeline would take the object for that known
  // one and never reason about it. The reasoning is tabulated regardless.
  std::string recognized_as;
};

struct UnknownSuiteResult {
  Scenario scenario = Scenario::kGround;
  std::vector<std::string> objects;  // row order
  std::map<std::string, std::string> truth_shape, truth_color;
  std::vector<std::string> shape_columns;  // prism cylinder sphere none
  std::vector<std::string> color_columns;  // known models' colors, none
  // object -> value -> trials
  std::map<std::string, std::map<std::string, int>> shapes, colors;
  std::map<std::string, int> missed;
  std::map<std::string, int> recognized;  // trials with recognized_as set
  std::vector<UnknownTrial> trials;
  int trials_run = 0;
  double train_seconds = 0, seconds = 0;
  // Over segmented trials: reasoned value equals the truth.
  double shape_accuracy() const;
  double color_accuracy() const;
};

// InvalidArgument for empty object lists or trials < 1; training errors.
Result<UnknownSuiteResult> RunUnknownSuite(const UnknownSuiteOptions& options);

// Markdown: object | truth | shape columns | color columns | missed.
std::string UnknownTableMarkdown(const UnknownSuiteResult& result);

// ---------------------------------------------------------------------------
// Moving robot (paper Tables 5 and 6) and labelled sequences
// (evaluation_sequence.cpp).
//
// A sequence of frames with (optional) truth per frame is run through one
// Pipeline. For every frame with truth, each LINE-MOD detection (sources
// linemod and linemod_hs) is attributed to the truth object under it — the
// renderer's object-id image under the detection's mask/box (majority, at
// least `attribution_min_fraction` of its pixels), or for labelled data the
// labelled box with the best IoU (>= attribution_min_iou) — and its type is
// counted (Table 5); linemod_hs detections also count their color (Table 6,
// the paper's LINE-MOD&HS colors). Detections attributed to no object are
// counted under "(background)". The final interpretation is the world
// model's belief (type/2, color/2), after the last frame, of the tracked
// object the truth object matched in the last labelled frame showing it. Relations are scored at
// every labelled frame that lists relations, as in the relations suite.

struct TruthObject {
  std::string id;
  std::string type, shape, color;  // "" = not labelled
  cv::Rect bbox;                   // image box (empty = none)
  bool has_box = false;            // world-frame box below
  Box3 box;
  uint16_t label = 0;  // renderer id in `labels` (0 = none)
};

struct TruthRelationsLabel {
  bool labelled = false;
  std::vector<std::pair<std::string, std::string>> on, near;  // near: either direction
  std::vector<std::string> on_support, clear, stable;
  bool has_stable = false;             // stable labelled (else not scored)
  std::vector<std::string> uncertain;  // relation texts left out of scoring
};

struct FrameLabel {
  std::vector<TruthObject> objects;
  cv::Mat labels;  // optional CV_16UC1 renderer object ids
  TruthRelationsLabel relations;
};

struct SequenceOptions {
  Scenario scenario = Scenario::kGround;
  std::string models_dir;  // model library the pipeline loads ("" = none)
  bool learn_unknown = false;
  double attribution_min_fraction = 0.5;
  double attribution_min_iou = 0.3;
  double match_distance_m = 0.08;  // believed-to-truth matching with world boxes
  double match_min_iou = 0.3;      // ... with image boxes (believed box projected)
  // Each frame is its own scene (single captures): a fresh pipeline per
  // frame, the frame processed `repeat` times (belief needs a few steps).
  bool independent = false;
  int repeat = 3;
};

struct ObjectInterpretation {
  std::string id, truth_type, truth_color;
  std::map<std::string, int> type_counts, color_counts;
  std::string believed_id, believed_type, believed_color;  // "" = not believed
  bool believed = false;
};

struct SequenceResult {
  Scenario scenario = Scenario::kGround;
  std::vector<ObjectInterpretation> objects;  // truth order; last "(background)" if any
  std::vector<std::string> type_columns, color_columns;
  std::vector<std::string> relation_order;
  std::map<std::string, Counts> relation_counts;
  std::vector<std::string> relation_errors;  // "frame k: FP on(a,b)"
  int frames = 0, frame_errors = 0, labelled_frames = 0, relation_frames = 0;
  int believed_final = 0, unmatched_believed_final = 0;
  double seconds = 0;
  // Objects whose believed type / color equals the truth (labelled ones).
  int types_right() const;
  int colors_right() const;
};

// Incremental evaluator: feed frames in order.
class SequenceEvaluator {
 public:
  static Result<std::unique_ptr<SequenceEvaluator>> Create(const SequenceOptions& options);
  ~SequenceEvaluator();
  // `label` may be null (frame without truth). Pipeline errors on a frame are
  // counted, not returned; only invalid labels fail.
  Status Add(const Frame& frame, const FrameLabel* label);
  SequenceResult Finish();
  // The last frame's step (segments, detections, facts), for figures.
  const StepResult* last_step() const;
  // The pipeline's world model (after the last frame).
  const WorldModel& world() const;

 private:
  struct Impl;
  explicit SequenceEvaluator(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The truth of a rendered frame (objects with masks, world boxes and the
// relations of the renderer).
FrameLabel LabelFromRendering(const RenderedFrame& rendered, Scenario scenario);

// The paper's §4.3 moving-robot scene: two cylinders (red, green), three
// small balls (pink, purple, yellow), two big balls (orange, beach ball —
// yellow-white here), three pins (red, green, blue) on the ground, the
// robot's camera moving along a line past them looking at them. Types:
// cylinder, small_ball, big_ball, pin. Object layout fixed; `seed` sets the
// noise.
SceneDescription PaperMovingScene(int frames, uint64_t seed);

struct MovingRunOptions {
  SceneDescription scene;    // objects to train and render; trajectory
  std::string models_dir;    // "" = a fresh temporary directory (removed)
  TrainingOptions training;  // scenario field set from the scene
  SequenceOptions sequence;  // models_dir and scenario set by the run
  // Called after each frame with the pipeline's step (figures); optional.
  std::function<void(const Frame&, const StepResult&, int frame_index)> on_frame;
};

// Trains one model per scene object (type/color from the description;
// objects sharing type and color share a model), renders the trajectory and
// evaluates it; relations are scored after the last frame only.
Result<SequenceResult> RunMovingRun(const MovingRunOptions& options);

// Tables 5 and 6: object | counts per type (color) | interpretation.
std::string TypeTableMarkdown(const SequenceResult& result);
std::string ColorTableMarkdown(const SequenceResult& result);
// The sequence's relation table (same layout as RelationTableMarkdown).
std::string SequenceRelationTableMarkdown(const SequenceResult& result);

// ---------------------------------------------------------------------------
// Truth files for labelled real sequences (`scenekb-eval --truth FILE`).
//
// JSON, one entry per labelled frame:
// {
//   "scenario": "tabletop" | "ground",            // optional
//   "independent": false,                         // true: every frame its own scene
//   "frames": [                                   // or "scenes" (implies independent;
//                                                 //  the mOSD relations.json reads as is)
//     {"frame": 0,                                // index in the source, or
//      "file": "learn6.pcd",                      //  a name matched against the end of
//                                                 //  Frame::name ("name" also accepted), or
//      "timestamp": 1305031102.175,               //  seconds (within 5 ms)
//      "objects": [{"id": "a" | 2, "type": "cylinder", "shape": "cylinder",
//                   "color": "red",               // all optional
//                   "bbox_xyxy": [x0, y0, x1, y1] | "bbox": [x, y, w, h]}],
//      // relations (each key optional; a missing key is not scored):
//      "on": [[top, bottom]], "near": [[a, b]], "clear": [a],
//      "on_table": [a] | "on_ground": [a], "stable": [a],
//      "uncertain": ["on(3,2)"]}                  // left out of the scores
//   ]
// }
// Errors name the file and the JSON path.
struct TruthFileFrame {
  int index = -1;  // -1 = match by name/timestamp
  std::string name;
  double timestamp = -1;
  FrameLabel label;
};
struct TruthFile {
  std::string scenario;  // "" = not given
  bool independent = false;
  std::vector<TruthFileFrame> frames;
};
Result<TruthFile> LoadTruthFile(const std::string& path);
Result<TruthFile> ParseTruthFile(const std::string& json_text, const std::string& origin);
// The truth entry for source frame `index` (null when none).
const TruthFileFrame* FindTruthFrame(const TruthFile& truth, int index, const Frame& frame);

// ---------------------------------------------------------------------------
// Real captures (`scenekb-eval --suite real --data DIR`): every labelled PCD
// of a folder (mOSD convention: object id = label // 10 for labels >= 20,
// table = labels 1-9) runs through the daemon's pipeline (a fresh Pipeline
// per capture, the capture processed `repeat` times as one static scene, the
// path of `scenekbd --source pcd:`). Segments are scored against the labels:
// an object is found when a segment's mask has IoU >= min_iou with it (such
// pairs are one-to-one: both sides are disjoint masks); precision = segments
// that found an object / segments. Over-segmented: an object not found that
// holds two or more segments each more than half inside it (and >= 10 % of
// it); under-segmented: a segment holding more than half of two or more
// objects. Relations (on, on_table, clear, near) are scored against a truth
// file (the format above; tests/data/mosd_relations.json), believed objects
// matched to truth objects by image box as in SequenceEvaluator. With a
// png_dir, every capture with a missed object or a stray segment gets
// <scene>_miss.png: segments filled, truth outlines green (found) or red.
//
// Truth masks (truth_masks): the relations are also derived from the
// LABELLED masks — each labelled object one segmentation detection (mask,
// image box, the 1st-99th percentile box of its points in the support frame
// of the plane the segmenter found), fed `repeat` times to a fresh WorldModel
// with the pipeline's world config, the code path of the daemon's step 4-6 —
// and scored the same way, so the relation code's own errors show apart
// from segmentation's.
//
// Sizes: each matched believed object's size/4 (the oriented footprint when
// it has one, sorted long/short, and the height) against the labelled
// extents: the labelled points' footprint on the table plane fitted to the
// table labels (the minimum-area rectangle's axes, 1st-99th percentile
// extents along them) and their height, the 98th percentile above the plane
// minus the base (0, or the tallest labelled support's 98th percentile for an
// object labelled on another). Only objects labelled on the table or on
// something count; per category the median absolute error of each extent.

// OSD category of a capture from its file name: learn 0-16 boxes, 17-24
// stacked, 25-32 occluded, 33-44 cylindric; test 0-15 boxes, 16-23 stacked,
// 24-42 occluded/cylindric, 43-54 mixed, 55- complex; else "other".
std::string OsdCategory(const std::string& file_name);

struct RealSuiteOptions {
  std::string data_dir;        // folder (or one file) of labelled PCDs
  std::string relations_file;  // "" = relations not scored
  std::string png_dir;         // "" = no overlays
  PcdReadOptions read;         // intrinsics for unorganized clouds
  double min_iou = 0.5;
  int repeat = 3;  // steps per capture (beliefs need a few)
  bool truth_masks = true;  // also score relations on the labelled masks
  // Every capture mirrored left to right before it is processed (image
  // columns, labels and truth boxes flipped, cx mirrored: the same physical
  // scene seen in a mirror, sampled on the grid at the other phase). A method
  // that holds on real captures gives about the same figures; one that
  // depends on scan direction or on where the grid's cells fall does not.
  bool mirror = false;
  // Every capture shifted by (shift_x, shift_y) pixels first (pixel (u, v)
  // moves to (u - shift_x, v - shift_y), the principal point with it; what
  // leaves the image is lost, what enters is invalid): the same scene seen
  // by a sensor one pixel to the side, so subsampled grids read the other
  // pixels. 0..7 each.
  int shift_x = 0, shift_y = 0;
};

// The capture seen in a mirror (RealSuiteOptions::mirror): color, depth and
// labels flipped left to right, cx mirrored, so every point (x, y, z)
// becomes (-x, y, z).
void MirrorCapture(PcdFrame* capture);
// Truth image boxes mirrored for an image `width` pixels wide.
void MirrorLabel(FrameLabel* label, int width);
// The capture shifted by (dx, dy) pixels (RealSuiteOptions::shift_x/_y), and
// its truth boxes with it.
void ShiftCapture(PcdFrame* capture, int dx, int dy);
void ShiftLabel(FrameLabel* label, int dx, int dy);

// A matched object's measured size against its labelled extents (m).
struct RealSize {
  int id = 0;
  Eigen::Vector3d truth = Eigen::Vector3d::Zero();     // long, short, height
  Eigen::Vector3d measured = Eigen::Vector3d::Zero();  // size/4, footprint sorted
};

struct RealObject {
  int id = 0, pixels = 0;
  double best_iou = 0;
  bool found = false, over_segmented = false;
};

struct RealScene {
  std::string file, category, png;
  bool has_support = false, relations_scored = false;
  std::vector<RealObject> objects;
  int segments = 0, correct = 0, over = 0, under = 0;
  double ms_per_frame = 0, segmentation_ms = 0;
  std::map<std::string, Counts> relation_counts;
  std::vector<std::string> relation_errors;
  // The same from the labelled masks (RealSuiteOptions::truth_masks).
  bool truth_relations_scored = false;
  std::map<std::string, Counts> truth_relation_counts;
  std::vector<std::string> truth_relation_errors;
  std::vector<RealSize> sizes, truth_sizes;  // pipeline / labelled masks
};

struct RealTotals {
  int scenes = 0, objects = 0, found = 0, segments = 0, correct = 0, over = 0, under = 0;
  int no_support = 0, relation_scenes = 0;
  double iou_sum = 0, ms_sum = 0, segmentation_ms_sum = 0;
  std::map<std::string, Counts> relations, truth_relations;
  std::vector<RealSize> sizes, truth_sizes;
  double recall() const { return objects ? double(found) / objects : 1.0; }
  double precision() const { return segments ? double(correct) / segments : 1.0; }
  double mean_iou() const { return objects ? iou_sum / objects : 0.0; }
};

struct RealSuiteResult {
  std::vector<RealScene> scenes;
  std::vector<std::string> category_order, relation_order;
  std::map<std::string, RealTotals> categories;
  RealTotals total;
};

// Fails with the reader's error on an unreadable capture, NotFound when the
// folder holds no labelled capture, the truth file's error on a bad one.
Result<RealSuiteResult> RunRealSuite(const RealSuiteOptions& options);
// One row per category and a total row; then the relations from the
// labelled masks and the median size errors, per category.
std::string RealTableMarkdown(const RealSuiteResult& result);
// Median absolute error of extent k (0 long, 1 short, 2 height) over `sizes`
// (NaN when empty).
double MedianSizeError(const std::vector<RealSize>& sizes, int k);

}  // namespace scenekb::perception
