// Pipeline: one perception step per frame — segmentation, LINE-MOD + HS
// recognition, reasoning about unknown objects (and learning their models),
// the world model and the spatial relations — ending in the FactSet the KB
// commits (DESIGN.md "Data flow of one frame", steps 2-6).
//
// Unknown objects: a segment that no detection explains is reasoned about
// once (shape and color from the most similar known models, paper §3.2) and
// remembered as a pending unknown at its world position. Its segmentation
// detections carry the reasoned shape and color. When the same pending
// unknown has been seen in `learn_after_frames` frames, its model is learned
// (templates from the segment's mask, HS histogram), added to the library
// (saved when the library has a directory) and given to the recognizer, so
// it is recognised as itself from then on. Detections of learned models keep
// their model's shape and color and vote the type `unknown`, so the object
// stays unknown/1 with an `unknown_N` id. A learned unknown stays remembered at its
// position: when a view its templates miss leaves it unexplained again, the
// new views are added to its model (up to max_learned_views) instead of
// learning a second model for the same object.
//
// Thread-safety: none; one thread calls Process(). The model library is
// owned by the pipeline and changed only inside Process(). With
// PipelineConfig::unknown_worker the pipeline runs one worker thread of its
// own (see there); the destructor stops it (a job in progress finishes, the
// queued ones are dropped: those objects are reasoned about and learned
// again when next seen).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "scenekb/fact_set.h"
#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/recognition/detection.h"
#include "scenekb/perception/recognition/model_library.h"
#include "scenekb/perception/recognition/recognizer.h"
#include "scenekb/perception/recognition/unknown_objects.h"
#include "scenekb/perception/segmentation/segment.h"
#include "scenekb/perception/segmentation/segmentation.h"
#include "scenekb/perception/world/relations.h"
#include "scenekb/perception/world/world_model.h"
#include "scenekb/status.h"

namespace scenekb::perception {

struct PipelineConfig {
  Scenario scenario = Scenario::kTabletop;
  Segmenter::Config segmentation = Segmenter::Config::Tabletop();
  RecognizerConfig recognition = RecognizerConfig::Tabletop();
  UnknownObjectConfig unknown = UnknownObjectConfig::Tabletop();
  WorldModelConfig world;

  // Model library directory ("" = none: only segmentation, nothing learned
  // persists). Created when missing.
  std::string models_dir;
  bool learn_unknown = true;
  int learn_after_frames = 3;         // sightings of a pending unknown before learning
  double pending_match_m = 0.06;      // world-frame distance that is the same pending unknown
                                      // (capped at half the segment's smallest extent)
  int pending_forget_frames = 30;     // drop pending unknowns not seen for this long
  // A learned unknown that is again unexplained (seen from a view its
  // templates do not cover) gets this frame's views added to ITS model, every
  // learn_after_frames sightings, up to this many views in all — it is not
  // learned a second time as a new unknown_N.
  int max_learned_views = 24;
  // New unknowns reasoned about per frame (each costs a match of every known
  // template); the rest are reasoned about at their next sightings, so one
  // frame full of new objects does not stall perception for a second.
  int max_reasoning_per_step = 1;
  // Reasoning and learning beside the pipeline: the reasoning about a new
  // unknown, the templates of a learned model and of a learned model's new
  // views are made on a worker thread the pipeline owns, from copies of the
  // frame and segment and a snapshot of the known models; Process() hands
  // them over (at most max_reasoning_per_step new unknowns a step, none when
  // unknown_queue jobs are already waiting) and takes what has arrived at
  // its start, so a step never waits for them. Until its reasoning arrives
  // a new unknown votes the attributes of its own geometry and pixels
  // (FitSegmentGeometry's class, ColorNameOfPixels); then the reasoned ones.
  // Learned models are added to the library (saved) and the recognizer on
  // Process()'s thread. Off (default): all of it inside Process(), in step
  // order, deterministic (tests, evaluation, replays).
  bool unknown_worker = false;
  int unknown_queue = 4;

  // Tracking before detection (Recognizer::Recognize with tracks). A
  // segment whose centre lies within track_match_m (capped at half its
  // smallest extent, at least 2 cm) of a segment where model M was found
  // HS-verified in the previous frame is first matched only against M; if M
  // holds, the rest of the library is skipped for it. Every tracked segment
  // still gets the whole library every full_library_every frames (staggered
  // across segments, so the other models' votes keep arriving for the
  // world model's vote lists), and whenever its track is lost.
  // full_library_every = 1 disables tracking. A segment the whole library
  // left without an HS-verified match is matched again only every
  // unmatched_every frames (1: every frame): what no model explained from
  // one view rarely changes in the next. A tracked segment's model is
  // searched only around its last box moved with the segment
  // (RecognizerConfig::local_tracking, SegmentTrack::box).
  int full_library_every = 4;
  int unmatched_every = 2;
  double track_match_m = 0.04;

  // Defaults of the paper for the scenario (thresholds 90 % / 80 %, ...).
  static PipelineConfig For(Scenario scenario);
};

struct StepTimings {
  double segmentation_ms = 0, recognition_ms = 0, unknown_ms = 0, world_ms = 0, facts_ms = 0;
  // Recognition's parts (RecognitionResult's ms_prepare/ms_match/ms_verify)
  // and work: regions matched, their pixels, templates tried.
  double recognition_prepare_ms = 0, recognition_match_ms = 0, recognition_verify_ms = 0;
  int recognition_regions = 0;
  long recognition_pixels = 0, recognition_templates = 0;
  long recognition_quantized = 0;  // RecognitionResult::pixels_quantized
  int recognition_tracked = 0, recognition_tracks_lost = 0, recognition_skipped = 0;
  int recognition_tracked_local = 0;  // RecognitionResult::tracked_local
  int recognition_occlusion_checked = 0, recognition_occlusion_found = 0;
  // Pruning's fallback (RecognitionResult): segments, templates, ms; the
  // occlusion re-scoring's ms.
  int recognition_fallbacks = 0;
  long recognition_fallback_models = 0, recognition_fallback_templates = 0;
  double recognition_fallback_ms = 0, recognition_occlusion_ms = 0;
  double total_ms() const { return segmentation_ms + recognition_ms + unknown_ms + world_ms + facts_ms; }
};

struct StepResult {
  int64_t step = 0;
  SegmentationResult segmentation;
  std::vector<Detection> detections;   // all sources, as given to the world model
  std::vector<std::string> learned;    // names of models learned in this step
  std::vector<std::string> grown;      // learned models that got more views in this step
  // unknown_worker: reasonings whose answers arrived (and were applied) in
  // this step, and worker jobs still queued or running after it.
  int reasonings_arrived = 0;
  int unknown_jobs_pending = 0;
  int unknowns_first_seen = 0;  // pending unknowns that began in this step
  FactSet facts;                       // the believed facts after this step
  StepTimings timings;
};

class Pipeline {
 public:
  // Validates the configuration and loads the model library (a model that
  // fails to load is reported in load_errors() and skipped).
  static Result<std::unique_ptr<Pipeline>> Create(const PipelineConfig& config);

  // Processes one frame as step `step` (steps must increase). A frame that
  // cannot be segmented (no support plane, bad images) returns its error and
  // leaves the world model unchanged, so the caller logs it and goes on.
  Result<StepResult> Process(const Frame& frame, int64_t step);

  const WorldModel& world() const { return world_; }
  const ModelLibrary& library() const { return library_; }
  const Recognizer& recognizer() const { return recognizer_; }
  const std::vector<Status>& load_errors() const { return library_.load_errors(); }
  const PipelineConfig& config() const { return config_; }

  // unknown_worker: jobs queued or running on the worker (0 without one).
  int unknown_jobs_pending() const;
  // unknown_worker: blocks until the worker has no job or `timeout_ms` passed;
  // true when idle. Its answers are applied by the next Process(). For tests
  // and benchmarks that need them at a known step.
  bool WaitForUnknownWorker(int timeout_ms) const;

  ~Pipeline();

 private:
  struct PendingUnknown {
    uint64_t uid = 0;  // names it in the worker's answers (indices shift)
    Eigen::Vector3d position_world;
    std::string shape, color;
    LearnedObject reasoning;  // what Reason() gave (valid when `reasoned`)
    int sightings = 0;
    int64_t last_step = 0;
    bool learn_failed = false;
    bool reasoned = false;  // shape/color reasoned (max_reasoning_per_step)
    std::string model;  // learned model's name ("" = not learned yet)
    // unknown_worker: reasoning / templates asked for and not back yet; the
    // attributes of its own geometry and pixels, voted until reasoned.
    bool reasoning_queued = false, learning_queued = false;
    bool provisional = false;
    std::string own_shape, own_color;
  };
  class UnknownWorker;  // pipeline.cpp

  struct Track {
    std::string model;               // found HS-verified on the segment ("" = none)
    Eigen::Vector3d position_world;  // the segment's centre
    int64_t last_full = 0;           // last step the segment got the whole library
    cv::Rect box;                    // the model's template box (empty: unknown)
    cv::Rect segment_bbox;           // the segment's image box
    // No model: what pruning's fallback keeps for the segment's next frame
    // (SegmentTrack::fallback_hits / fallback_next).
    std::vector<std::string> fallback_hits;
    std::string fallback_next;
  };

  Pipeline(const PipelineConfig& config, WorldModel world);
  // Index of the pending unknown nearest to the position within
  // max_distance and not taken, or -1.
  int FindPending(const Eigen::Vector3d& position_world, double max_distance,
                  const std::vector<char>& taken) const;
  // Adds the segment's views to the learned model `name`; true if it grew.
  bool AddLearnedViews(const Frame& frame, const Segment& segment, const std::string& name);
  // The views of the segment a learned model would get (config_.unknown.scales).
  static std::vector<ModelView> LearnedViews(const UnknownObjectConfig& config, const Frame& frame,
                                             const Segment& segment, size_t room);
  // Adds `views` to the learned model `name` (up to max_learned_views) and
  // gives it to the recognizer; true if it grew.
  bool GrowLearned(const std::string& name, std::vector<ModelView> views);
  // Adds a learned model (named here) to the library and the recognizer.
  Result<std::string> AddLearned(ObjectModel model);
  // The unknown part of Process() (reasoning, learning, segmentation detections).
  void ProcessUnknowns(const Frame& frame, int64_t step, StepResult* out);
  // unknown_worker: applies the worker's answers that have arrived.
  void ApplyWorkerResults(StepResult* out);
  PendingUnknown* PendingByUid(uint64_t uid);

  PipelineConfig config_;
  Segmenter segmenter_;
  Recognizer recognizer_;
  UnknownObjectReasoner reasoner_;
  WorldModel world_;
  ModelLibrary library_;
  std::vector<PendingUnknown> pending_;
  uint64_t next_pending_uid_ = 1;
  std::vector<Track> tracks_;  // of the previous step
  std::unique_ptr<UnknownWorker> worker_;  // unknown_worker only; last: stopped first
};

}  // namespace scenekb::perception
