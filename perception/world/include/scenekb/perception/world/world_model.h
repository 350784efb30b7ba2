// WorldModel: temporal anchoring of detections into believed objects (paper
// §3.1, Formula 2; DESIGN.md step 4), their attributes, and — through
// relations.h — the spatial relations of step 6. BeliefFacts() is the
// FactSet the KB commits each step.
//
// One Update() per frame:
//  1. Detections are brought into the model's support frame (the support
//     frame of the first step that had a support plane; world_T_support()
//     ties it to the world frame). A detection without a 3D box gets one from
//     its mask (or image box) and the depth image.
//  2. Association: detections whose 3D boxes intersect (intersection volume
//     >= assoc_min_overlap of the smaller box), or, lacking 3D boxes, whose
//     masks/image boxes intersect (>= assoc_min_overlap_2d of the smaller),
//     form one region — regardless of their types and colors (segmentation
//     detections only with join_overlapping_segments). Segments are
//     the measured regions: a recognizer detection joins only the segment
//     it was matched to (segment_id) or, without one, the segmentation
//     detection it overlaps most, so a template spilling over a neighbour
//     never fuses two segments (a cube matched on a stack). Two segments
//     that are the ends of one object cut apart by a nearer one are one
//     region too (join_occluded_pieces). A region is
//     one observation of the tracked object it overlaps most; a region that
//     overlaps no object creates one. A region that also holds tracked
//     objects no region matched is a merged view of them all
//     (merged_view_containment).
//  3. Confidence, exactly Formula 2, with per-source similarity c_ij = the
//     best similarity of source j's detections in the observation
//     (segmentation: 1) and weights w_j:
//        Δ = −miss_penalty (0.1)      if Σ_j f_ij > 0 and Σ_j c_ij = 0
//        Δ = Σ_j w_j · f_ij · c_ij    if Σ_j c_ij > 0 and c^{t−1} < 1
//        Δ = 0                        otherwise (out of view; or c^{t−1} ≥ 1)
//     f_ij for a source that detected the object is 1 (the detection proves
//     it was in that source's view; sources apply their own range limits);
//     for an undetected object f_ij is CheckFieldOfView() (frustum, range,
//     occlusion by nearer depth), the same for all sources. c ≤ 0 deletes
//     the object.
//     Cap: by default the value follows the formula exactly, so it can end
//     in [1, 1 + Σ_j w_j) after its last increment (and then takes that much
//     longer to decay); confidence/2 reports min(c, 1). clamp_confidence
//     clamps the stored value to 1 instead.
//     Belief: an object is reported (object/1 …) from the step its
//     confidence first reaches belief_threshold until it is deleted, so a
//     one-frame ghost (e.g. one LINE-MOD match, 0.3 · 0.85) never reaches the
//     KB, while the paper's gradual deletion is kept for believed objects.
//  4. Attributes: type, shape, color and material are weighted vote lists
//     (weight = similarity; per observation and source the best similarity
//     per value); the belief is the entry with the largest total weight (the
//     beach-ball case: equal counts, the higher similarities win).
//  5. Ids: atoms assigned when an object is first believed, from its believed
//     type then (`cube_1`, `mug_2`; per-type counters, never reused), or
//     `unknown_N` when it has no type. They stay for the object's lifetime:
//     if the believed type changes later, type/2 changes, the id does not.
//  6. Geometry: a segment's base is where its points end
//     (measure_segment_base); a region's hidden base is completed down to
//     the surface it rests on (complete_resting_base); a thin patch level
//     with the top of a region under it joins that region
//     (surface_patch_height). A segment seen whole gives the object's
//     footprint rectangle for the relations (Box3::oriented, along the fitted
//     box's yaw; RelationsConfig::oriented_footprints, oriented_min_fill).
//     The box is smoothed over observations (running mean for the
//     first 1/smoothing_alpha_min observations, then an exponential average).
//     Reported values are quantised with hysteresis (a reported coordinate
//     changes only when the smoothed one moved at least `hysteresis` from
//     it, then snaps to the nearest multiple of the quantum), so noise does
//     not change facts every step and the KB history stays small.
//
// Thread-safety: none; one thread calls Update() and reads the results.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "scenekb/fact_set.h"
#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/frames/geometry.h"
#include "scenekb/perception/recognition/detection.h"
#include "scenekb/perception/recognition/unknown_objects.h"
#include "scenekb/perception/world/field_of_view.h"
#include "scenekb/perception/world/relations.h"
#include "scenekb/status.h"

namespace scenekb::perception {

// A weighted vote list (paper §3.1: "weighted lists to find the likely
// values").
class VoteList {
 public:
  struct Entry {
    std::string value;
    double weight = 0;  // Σ similarities
    int count = 0;      // number of observations that voted for it
  };
  void Add(const std::string& value, double weight);
  void Merge(const VoteList& other);
  // Largest total weight; ties: more votes, then the earlier entry. "" when
  // empty.
  const std::string& Best() const;
  const std::vector<Entry>& entries() const { return entries_; }
  bool empty() const { return entries_.empty(); }

 private:
  std::vector<Entry> entries_;  // in order of first vote
};

// Which sources vote for an attribute.
struct SourceMask {
  bool linemod = true, linemod_hs = true, segmentation = true;
  bool Has(DetectionSource s) const;
};

struct WorldModelConfig {
  // Source weights w_j of Formula 2. The paper gives no values; it found
  // LINE-MOD verified by the HS histogram more reliable than LINE-MOD alone
  // [5], so linemod_hs weighs most. Segmentation always reports similarity
  // 1 and fires on any cluster (including clutter), so it weighs least: a
  // segment seen alone needs 3 frames to be believed (0.2·3 ≥ 0.5), a model
  // matched by both LINE-MOD sources at ~0.9 is believed in one frame
  // (0.3·0.9 + 0.5·0.9 + 0.2 = 0.92), and a single spurious LINE-MOD match
  // (0.3·0.85 ≈ 0.26) stays below the belief threshold and decays.
  double weight_linemod = 0.3;
  double weight_linemod_hs = 0.5;
  double weight_segmentation = 0.2;
  double miss_penalty = 0.1;      // Formula 2, first case
  double belief_threshold = 0.5;  // confidence at which object/1 is reported
  bool clamp_confidence = false;  // see the file comment

  // Association.
  double assoc_min_overlap = 0.2;     // 3D: vol(∩) / vol(smaller box)
  double assoc_min_overlap_2d = 0.5;  // masks/image boxes: area(∩)/area(smaller)
  double assoc_min_extent = 0.01;     // m: box extents below this count as this (flat objects)
  // Tracked objects whose boxes overlap by this much (3D, of the smaller) are
  // merged into the older one after each step (0 disables), unless both were
  // seen in the step (as two regions: see join_overlapping_segments).
  double merge_overlap = 0.5;
  // A region matched to one tracked object that also holds others no
  // region of the step matched, standing on or under that object (z ranges
  // apart but for relations.tol_z), each inside its box by at least this
  // fraction of its own volume, is a merged view of them (a segmenter that
  // cuts a stack as one segment in some frames): the objects inside are
  // seen by segmentation too (c = 1 in Formula 2), but none of their boxes,
  // nor the matched one's, is measured from it. 0 disables.
  double merged_view_containment = 0.9;
  // Whether segmentation detections of one step whose boxes overlap (>=
  // assoc_min_overlap) are one region, and objects seen in one step as two
  // regions may merge. Off: the segmenter's masks are disjoint, each segment
  // its own region (two boxes side by side, yawed, overlap as axis-aligned
  // boxes without being one object); only join_occluded_pieces joins
  // segments.
  bool join_overlapping_segments = false;

  // Which sources vote for which attribute. Defaults follow the paper
  // (Tables 5 and 6: types from LINE-MOD, colors from LINE-MOD & HS); shape
  // and material come from any source (segmentation carries the unknown-
  // object reasoning of §3.2), color also from segmentation for that reason.
  SourceMask type_sources{true, true, false};
  SourceMask color_sources{false, true, true};
  SourceMask shape_sources{true, true, true};
  SourceMask material_sources{true, true, true};

  // Geometry smoothing and fact quantisation. Relations are computed on the
  // reported boxes, so the quantum and hysteresis bound their error: 2 mm
  // each (5 / 4 mm before) keep an edge within ~3 mm of the smoothed box,
  // below the margins that decide on, near and stability for 3-5 cm objects.
  double smoothing_alpha_min = 0.1;
  double position_quantum = 0.002;     // m (support frame, then world)
  double position_hysteresis = 0.002;  // m
  double size_quantum = 0.002;
  double size_hysteresis = 0.002;
  double world_position_quantum = 0.001;  // position/4 after the rigid transform
  // The footprint rectangle's yaw (Box3::oriented), reported like the box:
  // it changes when the smoothed one moved yaw_hysteresis (2 degrees: a 20
  // cm book's corner moves 3.5 mm), to a multiple of yaw_quantum (1 degree).
  double yaw_quantum = 0.0175;    // rad
  double yaw_hysteresis = 0.035;  // rad
  double confidence_quantum = 0.05;

  // Box recovery from depth for detections without a 3D box: robust extent
  // between these quantiles of the back-projected points.
  double depth_box_quantile = 0.005;
  // Detections whose frame's support frame is turned by more than this about
  // z against the model's are re-boxed from their mask and the depth.
  double rebox_min_angle_rad = 0.035;  // 2°
  int depth_box_stride = 2;            // pixel stride when back-projecting

  // Hidden bases (steps with a support plane): what the camera sees of an
  // object often stops above its base (a ball seen from above curves under
  // out of view; an object standing on another hides its own foot behind
  // the lower one's top edge). Objects rest on something, so a region whose
  // lowest measured point lies above the highest surface under its
  // footprint — the top of another region of the step whose footprint
  // overlaps it by more than relations.tol_xy (and which lies below it), or
  // else the support plane — is extended down to that surface, provided
  // the gap is below resting_gap_fraction of the region's height above it
  // (larger gaps are not a hidden base: something else is going on, and
  // the box is left as measured).
  bool complete_resting_base = true;
  double resting_gap_fraction = 0.5;
  // A segment's box bottom is that of its points (the segmenter's box may
  // put the base on the surface its cluster stood on, e.g. the table under
  // a box lying on another); complete_resting_base then completes it from
  // what lies under it.
  bool measure_segment_base = true;
  // The base is this quantile of the points' heights (mixed pixels at the
  // lower edge, a few of the neighbour below, drop out).
  double segment_base_quantile = 0.02;
  // What the image shows just below a region's lower edge (its lowest pixel
  // with depth, per image column) settles what its base rests on (needs
  // masks and depth):
  //  - another region nearer to the camera there by more than
  //    base_occlusion_step, in at least behind_fraction of the columns where
  //    it lies below (and 3): the region continues behind it, its base
  //    hidden, so that one is no surface under it (a box standing behind a
  //    lower one it touches: a 0.5 cm gap between them still shows as a
  //    2-10 cm depth step along part of the edge; a box standing on another
  //    shows none, its face meets the other's top);
  //  - such occluders and the image border below at least
  //    hidden_base_fraction of its columns: its base is hidden, and it is
  //    completed down to its surface whatever the gap;
  //  - another region below at least contact_fraction of its columns (and
  //    5), not passed behind, whose top is at its base (within
  //    relations.tol_z): it sits on that one, whose top then reaches under
  //    its footprint by at least 2 * relations.tol_xy (what stands on a box
  //    hides the back of its top; an overhanging top stays overhanging).
  //  - the table (or the background) just below at least
  //    base_seen_fraction of its columns: it stands in front of whatever
  //    its footprint overlaps, on the table, and the completion is down to
  //    the table (a can lying in front of a box, its base hidden under its
  //    own curve, its box reaching into the box's). 0 disables.
  //  - another region below at least contact_fraction of its columns (and
  //    5), not passed behind, lower than it, at whose top its points end
  //    (within relations.tol_z): it lies on that one, and its base is
  //    completed to that top, also where its detection's box put the base
  //    higher (a segmenter's box based on a level it cut the cluster at: a
  //    tilted box lying on a book, cut at the top of the box beside it)
  //    (base_on_contact; the highest such top).
  double base_occlusion_step = 0.01;  // m
  double behind_fraction = 0.15;
  double hidden_base_fraction = 0.5;
  double contact_fraction = 0.3;
  double base_seen_fraction = 0.8;
  bool base_on_contact = true;
  // A top seen in pieces around what stands on it (a box on a flat book
  // hides the middle of its top; the strip behind the box is a segment of
  // its own): a region whose lower edge passes behind a region C (as
  // above), where C sits on a region H (as above), is a piece of H's top
  // when it is level with it (top within piece_height_tol of H's top, base
  // not below it by more), smaller than H, and across the view (x) within
  // H's extent (piece_height_tol): it joins H's region.
  bool top_piece_behind = true;

  // Pieces of one object cut apart by an occluder (a box behind a narrower
  // one, a flat box under one lying across it): two segmentation regions of
  // the step are one region when their height ranges agree within
  // piece_height_tol (bottom and top), their near faces lie at the same
  // distance (the minima of their support-frame y within piece_height_tol,
  // y ranges overlapping), and in the image everything between them, on
  // every row both cross, is nearer to the camera than both by at least
  // occluder_margin (at least piece_occluded_fraction of those pixels with
  // depth; pixels without depth, a structured-light sensor's shadow beside
  // the nearer object, count neither way, but at least half of the gap must
  // have depth). Needs masks and a depth image.
  bool join_occluded_pieces = true;
  double piece_height_tol = 0.015;   // m
  double occluder_margin = 0.02;     // m
  double piece_occluded_fraction = 0.9;
  // The pieces' near faces may lie at different distances (a yawed flat box
  // with a box standing across it shows its two ends) when the segment
  // holding most of what lies between them rests on them: its base at their
  // top (relations.tol_z), or above it by less than resting_gap_fraction of
  // its height over it (its base hidden behind their front), and its
  // footprint over theirs by more than relations.tol_xy. An object in front
  // of two others stands on the table, not on them.
  bool pieces_under_occluder = true;

  // Oriented sizes (steps with a support plane and a depth image): each
  // segmentation mask's points are fitted (FitSegmentGeometry) for the
  // extents of the object's footprint in the support plane; off: size/4
  // reports the axis-aligned box.
  bool oriented_size = true;
  // A round fit (cylinder, sphere) is the footprint only when its diameter
  // is within this of the segment's box in x and in y (a can lying on its
  // side fitted as an upright one is not; nor is a circle enclosing rim
  // noise 2-3 cm beyond the rim's points); rectangles are kept.
  double footprint_fit_tol = 0.02;  // m
  // An observation gives the footprint's rectangle for relations
  // (Box3::oriented; RelationsConfig::oriented_footprints) only when the
  // convex hull of its points' footprint fills at least this much of the
  // rectangle: a box whose top is partly hidden (under what stands on it,
  // behind something nearer) shows a footprint bounded by occlusion lines,
  // whose minimum-area rectangle is turned to no edge of the box.
  double oriented_min_fill = 0.85;
  // ... or, filling it less (its top partly hidden, under what lies on it or
  // behind something nearer), when the segment's vertical faces (their
  // normals within 15 degrees of horizontal, at least 30, half of them
  // within 5 degrees of their peak) turn to the rectangle's yaw within this
  // (modulo 90 degrees). The rectangle still has to explain the box
  // (below). 0 disables.
  double oriented_face_yaw_deg = 5;
  // A round fit's footprint for relations: the octagon its box cuts from a
  // square of the box's mean width turned 45 degrees (Box3::oriented at 45
  // degrees), which holds the circle with 8 % of its radius to spare where
  // the box's corners stick out by 41 %: two cans or bowls side by side
  // along a diagonal are as far apart as they are. Off: the box.
  bool round_footprints = true;

  // A segmentation region at most this high whose top lies within this of
  // the top of a taller, wider region it overlaps (footprints by more than
  // relations.tol_xy in x and y), and not below that top by more, is a piece
  // of that top surface and joins its region: a sensor cannot tell a thing
  // thinner than this from the surface it lies on (the segmenter's own
  // minimum object height above the table is 0.8-1.2 cm). 0 disables.
  double surface_patch_height = 0.01;  // m

  // Faces of one object the segmenter cut apart (a box's top face and its
  // front face, a piece of a front face; needs masks and depth). Two
  // segmentation regions that meet in the image along at least
  // face_min_length of boundary without a depth step (most of their row and
  // column crossings at most face_step deep) are one region when the
  // surface bends convexly there by at least convex_face_angle_deg (the
  // median over the crossings of the angle between arms of face_arm into
  // either side): two objects meet at a concave crease (one standing on
  // another, one against another) or with a depth step (one in front of
  // another), the faces of one convex object at a convex edge. A box's edge
  // bends by 90 degrees, an upturned bowl's wall on a tin of its width by
  // 20-30. 0 disables.
  double convex_face_angle_deg = 45;
  // ... or when the surface goes on flat there (bend within
  // smooth_face_angle_deg) and the smaller region lies inside the larger
  // one's box: its height range within the larger one's (piece_height_tol)
  // and at least this fraction of its box's volume inside (grown by
  // face_step) — a piece of a front face cut off — or its height range
  // level with the larger one's top within piece_height_tol (a piece of the
  // top face). Two boxes side by side or stacked flush go on flat too, but
  // neither lies inside the other or level with its top. 0 disables.
  double contained_face_fraction = 0.5;
  double smooth_face_angle_deg = 15;
  double face_step = 0.01;        // m
  double face_arm = 0.02;         // m
  double face_min_length = 0.02;  // m

  FieldOfViewConfig fov;
  RelationsConfig relations;

  // Checks every field (finite, in range). WorldModel::Create calls it once.
  Status Validate() const;
  double weight(DetectionSource s) const;
};

// One step's input.
struct WorldModelInput {
  int64_t step = 0;              // must increase (not necessarily by 1)
  const Frame* frame = nullptr;  // pose, intrinsics, depth (depth may be empty)
  // The support plane found in this frame (camera frame). Detection boxes
  // (Detection::box) are in its support frame. Absent: the boxes are taken
  // to be in the model's support frame already.
  std::optional<SupportPlane> support;
  std::vector<Detection> detections;
};

struct TrackedObject {
  int64_t uid = 0;  // internal serial number, never reused
  std::string id;   // KB atom; empty until first believed
  bool believed = false;
  double confidence = 0;  // Formula 2 value
  double last_delta = 0;  // Δ of the last step
  bool in_view = false;   // f of the last step (1 if seen)
  bool seen = false;      // detected in the last step
  ViewCheck::Reason view_reason = ViewCheck::Reason::kInView;
  Box3 box;           // smoothed, model support frame
  Box3 reported_box;  // quantised with hysteresis (what facts and relations use)
  // Oriented footprint extents in the support plane (x: the extent along
  // the axis nearer the support frame's x), from FitSegmentGeometry on the
  // segmentation masks; smoothed like the box. size/4 reports it instead of
  // the axis-aligned box's x, y (a yawed box's box is larger than the box).
  bool has_footprint = false;
  int footprint_observations = 0;
  Eigen::Vector2d footprint = Eigen::Vector2d::Zero();
  Eigen::Vector2d reported_footprint = Eigen::Vector2d::Zero();
  // Observations of box.oriented (the footprint's rectangle for relations:
  // RelationsConfig::oriented_footprints), smoothed like the box, its yaw
  // through the nearest quarter turn.
  int oriented_observations = 0;
  bool geometry_reported = false;
  int observations = 0;
  int64_t first_step = 0, last_seen_step = 0;
  VoteList types, shapes, colors, materials;

  const std::string& type() const { return types.Best(); }
  bool known() const;  // believed type non-empty and not "unknown"
};

struct WorldModelStats {
  int detections = 0, regions = 0, associated = 0, created = 0, deleted = 0, merged = 0;
  int in_view_unseen = 0, dropped_detections = 0;  // dropped: no 3D region recoverable
};

class WorldModel {
 public:
  using Config = WorldModelConfig;

  // kInvalidArgument when the config does not validate.
  static Result<WorldModel> Create(const Config& config = {});

  // Processes one step. Bad input (no frame, bad intrinsics, depth or mask
  // of the wrong size/type, non-finite boxes, similarity outside [0,1],
  // non-increasing step) returns kInvalidArgument and changes nothing.
  Status Update(const WorldModelInput& input);

  // All tracked objects (believed or not), in creation order.
  const std::vector<TrackedObject>& objects() const { return objects_; }
  std::vector<const TrackedObject*> Believed() const;
  const TrackedObject* Find(const std::string& id) const;

  // Relations among the believed objects' reported boxes, indexed like
  // Believed().
  Relations ComputeBelievedRelations() const;

  // The facts of DESIGN.md's KB schema for the current beliefs: object/1,
  // type/2 (known objects), shape/2, color/2, material/2 (`none` when
  // unknown), size/4 (support-frame extents), position/4 (world frame),
  // confidence/2, known/1 or unknown/1, and the relations. (belief_facts.cpp)
  FactSet BeliefFacts() const;

  const Config& config() const { return config_; }
  int64_t step() const { return step_; }
  bool has_support_frame() const { return has_support_frame_; }
  // Model support frame → world frame.
  const Eigen::Isometry3d& world_T_support() const { return world_T_support_; }
  const WorldModelStats& last_stats() const { return stats_; }

 private:
  explicit WorldModel(const Config& config) : config_(config) {}
  void ReportGeometry(TrackedObject* o) const;
  void AssignId(TrackedObject* o);
  void MergeDuplicates();

  Config config_;
  int64_t step_ = -1;
  bool has_support_frame_ = false;
  Eigen::Isometry3d world_T_support_ = Eigen::Isometry3d::Identity();
  std::vector<TrackedObject> objects_;
  int64_t next_uid_ = 1;
  std::map<std::string, int> id_counters_;
  WorldModelStats stats_;
};

// Lower-case atom-safe slug of a type name ("Big Ball" → "big_ball"); ""
// when nothing usable is left.
std::string IdStem(const std::string& type);

}  // namespace scenekb::perception
