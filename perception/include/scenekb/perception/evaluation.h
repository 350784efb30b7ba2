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
#include <map>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "scenekb/perception/relations.h"
#include "scenekb/perception/scene_description.h"
#include "scenekb/status.h"

namespace scenekb::perception {

enum class RelationSceneKind { kOn, kNear, kNone };
const char* RelationSceneKindName(RelationSceneKind kind);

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

}  // namespace scenekb::perception
