// Recognizer: LINE-MOD (color gradients + depth normals, cv::linemod) over a
// model library's templates, verified by H-S histograms (paper §3.1).
//
// For each frame:
//   1. regions: with a segmentation, one aligned region around each segment
//      (overlapping ones merged) and only the templates trained at a similar
//      depth (Config::depth_band); without one, the whole frame and every
//      template. With tracks (tracking before detection, see the Recognize
//      overload), a tracked segment first gets only its track's model;
//   2. cv::linemod::Detector::match in each region at the similarity
//      threshold (80 % ground, 90 % tabletop by default);
//   3. non-maximum suppression per model; detections of different models on
//      intersecting regions are all kept (up to max_models_per_object), so
//      the world model sees disagreeing types and colors;
//   3b. occlusion: a segment left unverified with nearer segments around it
//      is matched again lower and re-scored without the template features
//      on those segments (Config::occlusion_slack);
//   4. each match is verified by the H-S correlation of the matched region
//      with the model's histogram: >= hs_threshold gives source linemod_hs
//      with the model's color; otherwise source linemod, color not asserted;
//   5. the detection gets its mask (the view's mask at the match), the
//      segment it overlaps, and its support-frame box and world position.
//
// Thread-safety: SetModels() must not run concurrently with anything else;
// Recognize()/Match() are const and may run from several threads at once.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/recognition/detection.h"
#include "scenekb/perception/recognition/model.h"
#include "scenekb/perception/recognition/model_library.h"
#include "scenekb/perception/segmentation/segment.h"
#include "scenekb/status.h"

namespace scenekb::perception {

struct RecognizerConfig {
  double similarity_threshold = 0.8;  // LINE-MOD similarity in [0, 1]
  double hs_threshold = 0.3;          // H-S correlation that verifies a match
  bool regions_from_segments = true;  // match only around segments when given
  int region_margin_px = 8;           // added around a segment's box
  // Use only views trained at depth within [d / depth_band, d * depth_band]
  // of the segment's depth d (scale selection); <= 1 uses every view.
  double depth_band = 1.35;
  // Around a segment, use only templates whose size is within this factor of
  // the segment's image box (<= 1: any size); smaller regions, fewer templates.
  double size_ratio = 1.4;
  // Count features only on the segments (all of them, dilated by
  // mask_dilation_px): the support's texture gives no spurious candidates,
  // and an object split into several segments still shows all its parts.
  bool mask_features = true;
  int mask_dilation_px = 12;
  // Occlusion. A segment with nearer segments around it (an object standing
  // on it or in front of it) that was left without an HS-verified match
  // before (a SegmentTrack without model), or is tracked (then only its
  // track's model is tried), is matched at similarity_threshold -
  // occlusion_slack; if it ends without an HS-verified match, its matches
  // below the threshold are re-scored as cv::linemod scores them but without
  // the template features that fall on the nearer segments. (Segments seen
  // for the first time are matched at the threshold: lowering it for every
  // occluded segment costs a quarter of the recognition time.) A re-scored
  // similarity at or above the threshold, with at least
  // min_visible_features of the features counted, is kept as the match's
  // similarity, and only if the H-S histogram verifies it (shape evidence
  // from part of the object alone is too weak to vote). 0 disables.
  double occlusion_slack = 0.1;
  double min_visible_features = 0.6;
  // Tracking: a tracked segment whose track gives the model's predicted box
  // (SegmentTrack::box) is searched locally: the model's templates, scored
  // as cv::linemod scores them, from only the coarse positions whose
  // refinement can reach a top-left within local_reach_px of the predicted
  // one (the matches are those of the full search that come from there).
  // The track's fallback (lost: whole library) is unchanged. false: the
  // tracked model is matched over the segment's whole region.
  bool local_tracking = true;
  int local_reach_px = 8;
  // Pruning (issue 15): before any template is tried on a segment, the
  // models its metric size and colors rule out are dropped, so the cost
  // grows with the models that could be there, not with the library:
  //   - size: a segment whose support-frame height exceeds a model's by
  //     more than prune_size_over times (plus prune_size_margin_m), or whose
  //     horizontal extent exceeds the model's footprint diagonal so, cannot
  //     be that model; an isolated segment (no other segment within half its
  //     size in the image, clear of the image border: nothing occludes,
  //     splits or cuts it) also not when
  //     smaller than prune_size_under times the model's height and smallest
  //     horizontal extent (minus the margin). Partial views only shrink a
  //     segment, so the upper bounds hold under occlusion;
  //   - color: the segment's H-S histogram against the model's (the paper's
  //     verification moved first as a cheap filter): below
  //     hs_threshold - prune_hs_margin the model is dropped (the margin: the
  //     verification looks at the matched region only, the filter at the
  //     whole segment).
  // Models without a size or histogram are never dropped by that test; a
  // tracked segment's model is never dropped. A segment left without an
  // HS-verified detection is then matched against the dropped models too
  // (pruning's fallback: a true model dropped by a bad size or histogram
  // estimate is still found, and the segment's LINE-MOD-only type evidence
  // stays), so the cost saved is on the segments a model explains. The
  // regions matched are those of the unpruned path, so are the matches of
  // the models kept: HS-verified detections are the unpruned path's, plus,
  // where the unpruned path had max_models_per_object detections on a
  // segment, verified ones that unverified matches of dropped models had
  // pushed out (tests/perception/recognition/pruning_test.cpp).
  bool prune = true;
  double prune_size_over = 1.5;
  double prune_size_under = 0.35;
  double prune_size_margin_m = 0.03;
  double prune_hs_margin = 0.25;
  // The fallback's cost per frame: at most this many dropped models are
  // tried in a frame, over all the segments that need the fallback (shared
  // so that a segment needing fewer gets all of its own, at least one
  // each); 0: every dropped model every time. With tracks
  // (SegmentTrack::fallback_hits / _next), a segment that needs it frame
  // after frame (an unknown object) goes on through its dropped models in
  // name order where its last frame stopped, so each is tried on it within
  // ceil(dropped / share) of its matched frames; the dropped models that
  // had a detection on such a segment last time are tried again on each of
  // them, outside the budget (a detection may come from a neighbour's
  // region), so its LINE-MOD-only votes stay. A segment left unverified
  // before gets its share in the same pass as the kept models (those
  // matches are dropped again if a kept model verifies it after all).
  // Without tracks, a segment's share starts at the first model by name.
  // When a frame's dropped models (summed over those segments) fit the
  // budget, every one is tried, as with an unbounded fallback. Measured at
  // 1,000 models: pipeline_step_bench --leave-out (README).
  int fallback_models = 100;
  double nms_iou = 0.3;               // same-model matches overlapping more are one
  int max_models_per_object = 3;      // detections kept per object region (best first)
  // A detection belongs to the segment holding this fraction of its mask
  // (or of the segment, when the segment is smaller).
  double segment_overlap = 0.3;
  LinemodParams linemod;

  static RecognizerConfig Ground();    // 80 %
  static RecognizerConfig Tabletop();  // 90 %
  Status Validate() const;
};

// Extra per-detection information (parallel to RecognitionResult::detections).
struct MatchInfo {
  double hs_correlation = 0;  // of the region with the model's histogram
  int view = -1;              // index into the model's views
  std::string model;
};

struct RecognitionResult {
  std::vector<Detection> detections;  // best first
  std::vector<MatchInfo> info;
  // Work done, for benchmarks and --verbose.
  int regions = 0;
  long pixels_matched = 0;
  long templates_matched = 0;  // sum over regions of templates tried
  // Pixels whose gradients and normals were computed (once per frame, shared
  // by the regions; margins included).
  long pixels_quantized = 0;
  int tracked = 0;             // segments first matched against their track's model only
  int tracked_local = 0;       // of which searched locally (RecognizerConfig::local_tracking)
  int tracks_lost = 0;         // of which matched again against the whole library
  int skipped = 0;             // segments not matched this frame (SegmentTrack::skip)
  int occlusion_checked = 0;   // segments matched again for occlusion
  int occlusion_found = 0;     // matches kept by the occlusion re-scoring
  long models_pruned = 0;      // sum over segments of models dropped before matching
  int pruning_fallbacks = 0;   // segments matched against the pruned models too (unverified)
  long fallback_models = 0;    // dropped models tried by the fallback, summed over segments
  long fallback_templates = 0;  // of templates_matched, those of pruning's fallback
  double ms_fallback = 0, ms_occlusion = 0;  // of ms_match: the fallback's second pass, occlusion
  // Per segment that got pruning's fallback: what its track keeps for the
  // next frame (SegmentTrack::fallback_hits / fallback_next).
  struct Fallback {
    int segment_id = -1;
    std::vector<std::string> hits;  // dropped models with a detection on it now
    std::string next;               // where the rotation goes on
    bool whole = false;             // every dropped model was tried this frame
    int tried = 0;                  // dropped models tried on it this frame
    int rotated = 0;                // of which from the rotation (the frame's budget)
  };
  std::vector<Fallback> fallbacks;
  double ms_prepare = 0, ms_match = 0, ms_verify = 0;
};

// A raw LINE-MOD match (before NMS and verification), frame coordinates.
struct RawMatch {
  int model = -1;     // index into Recognizer::models()
  int view = -1;
  double similarity = 0;
  cv::Rect box;       // template box in the frame
  bool occluded = false;  // similarity re-scored without occluded features
};

// A segment expected to show a known model (the pipeline's tracking: the
// model found, HS-verified, at the same place in the previous frame).
struct SegmentTrack {
  int segment_id = -1;
  std::string model;  // ObjectModel::name
  // Not matched at all this frame (the pipeline's choice for a segment the
  // whole library left unverified last frame; it is matched again later).
  // An empty model without skip: left unverified before (see
  // RecognizerConfig::occlusion_slack); matched against the whole library.
  bool skip = false;
  // Where the model's template box is expected in this frame (frame
  // coordinates; the previous match moved with its segment). Empty: the
  // model is searched over the segment's whole region.
  cv::Rect box{};
  // Pruning's fallback on a segment left unverified before (an empty model
  // without skip; RecognizerConfig::fallback_models), from that frame's
  // RecognitionResult::Fallback: the dropped models that had a detection on
  // it (tried again) and the model name its rotation goes on from ("": the
  // first by name). Names of models no longer loaded are ignored.
  std::vector<std::string> fallback_hits{};
  std::string fallback_next{};
};

class Recognizer {
 public:
  explicit Recognizer(RecognizerConfig config = {});
  ~Recognizer();
  Recognizer(Recognizer&&) noexcept;
  Recognizer& operator=(Recognizer&&) noexcept;

  const RecognizerConfig& config() const { return config_; }

  // Builds the LINE-MOD detector from the models (shared, not copied).
  // Models whose pyramid levels differ from config().linemod are skipped
  // with an error in the returned status (the others are used).
  Status SetModels(std::vector<std::shared_ptr<const ObjectModel>> models);
  Status SetModels(const ModelLibrary& library) { return SetModels(library.models()); }
  // Incremental changes, each leaving the recognizer as SetModels would with
  // the changed list (the same model indices, classes and ids, so the same
  // matches in the same order), without rebuilding the other models'
  // templates (for a library that grows by learning). InsertModel: `model`
  // becomes models()[index] (InvalidArgument, nothing changed, for another
  // pyramid layout or an index past the end). ExtendModel: models()[index]
  // is replaced by `model`, the same model (name, layout) with views added
  // after its old ones. Not concurrently with anything else (as SetModels).
  Status InsertModel(size_t index, std::shared_ptr<const ObjectModel> model);
  Status ExtendModel(size_t index, std::shared_ptr<const ObjectModel> model);
  const std::vector<std::shared_ptr<const ObjectModel>>& models() const;
  size_t template_count() const;

  // The models (indices into models()) that may be on `segment` by
  // RecognizerConfig's pruning (all models when config().prune is false).
  // `isolated`: no other segment near it (see RecognizerConfig::prune).
  std::vector<int> Candidates(const Segment& segment, bool isolated) const;

  // Recognises the models in a frame. `segmentation` (optional) gives the
  // candidate regions, the segments detections are attached to and the
  // support plane for boxes; without it the whole frame is searched and
  // detections have no box (has_box = false) but a world position from depth.
  // InvalidArgument for an empty or inconsistent frame.
  Result<RecognitionResult> Recognize(const Frame& frame,
                                      const SegmentationResult* segmentation = nullptr) const;
  // Tracking before detection: a segment with a track is first matched only
  // against its track's model (the views in its depth band and size range).
  // When that model is found on the segment, HS-verified, the rest of the
  // library is skipped for it; otherwise (track lost) the segment is matched
  // against the whole library in the same call. Segments without a track get
  // the whole library. Tracks naming no loaded model are ignored; a track
  // with `skip` leaves its segment out of this frame.
  Result<RecognitionResult> Recognize(const Frame& frame, const SegmentationResult* segmentation,
                                      const std::vector<SegmentTrack>& tracks) const;

  // Raw matches in one image region at `threshold` (in [0, 1]), restricted to
  // views trained near `depth_m` (<= 0: all views) and to `models` (indices
  // into models(); empty = all). For unknown-object reasoning.
  // `object` (optional) limits the templates to those of about that image
  // size (Config::size_ratio).
  Result<std::vector<RawMatch>> Match(const Frame& frame, const cv::Rect& region, double threshold,
                                      double depth_m, const std::vector<int>& models = {},
                                      cv::Size object = {}) const;

  struct Impl;  // opaque: the LINE-MOD detector and its class tables

 private:
  // Steps 3-5 (NMS, verification, segments, 3D) on the raw matches.
  void Verify(const Frame& frame, const SegmentationResult* segmentation, std::vector<RawMatch> raw,
              RecognitionResult* result) const;

  RecognizerConfig config_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace scenekb::perception
