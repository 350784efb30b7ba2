#include "scenekb/perception/pipeline.h"

#include "scenekb/perception/recognition/training.h"

#include <algorithm>
#include <chrono>
#include <utility>

namespace scenekb::perception {

namespace {

using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

Eigen::Vector3d SegmentWorldCenter(const Frame& frame, const Segment& s) {
  return frame.world_T_camera * s.center_camera;
}

}  // namespace

PipelineConfig PipelineConfig::For(Scenario scenario) {
  PipelineConfig c;
  c.scenario = scenario;
  const bool ground = scenario == Scenario::kGround;
  c.segmentation = ground ? Segmenter::Config::Ground() : Segmenter::Config::Tabletop();
  c.recognition = ground ? RecognizerConfig::Ground() : RecognizerConfig::Tabletop();
  c.unknown = ground ? UnknownObjectConfig::Ground() : UnknownObjectConfig::Tabletop();
  c.world.relations.scenario = scenario;
  return c;
}

Result<std::unique_ptr<Pipeline>> Pipeline::Create(const PipelineConfig& config) {
  if (Status st = config.segmentation.Validate(); !st.ok()) return st;
  if (Status st = config.recognition.Validate(); !st.ok()) return st;
  if (config.learn_after_frames < 1 || !(config.pending_match_m > 0) ||
      config.pending_forget_frames < 1 || config.max_learned_views < 1 ||
      config.max_reasoning_per_step < 1 || config.full_library_every < 1 ||
      config.unmatched_every < 1 ||
      !(config.track_match_m >= 0)) {
    return Status::InvalidArgument(
        "pipeline: learn_after_frames, pending_match_m, pending_forget_frames, "
        "max_learned_views, max_reasoning_per_step, full_library_every and unmatched_every must "
        "be positive, "
        "track_match_m not negative");
  }
  auto world = WorldModel::Create(config.world);
  if (!world.ok()) return world.status();
  std::unique_ptr<Pipeline> p(new Pipeline(config, std::move(world).value()));
  if (!config.models_dir.empty()) {
    if (Status st = p->library_.Load(config.models_dir, /*create=*/true); !st.ok()) return st;
  }
  if (!p->library_.empty()) {
    // Models that do not fit the recognizer are skipped and reported; the
    // rest are used, so this is not fatal.
    (void)p->recognizer_.SetModels(p->library_);
  }
  return p;
}

Pipeline::Pipeline(const PipelineConfig& config, WorldModel world)
    : config_(config),
      segmenter_(config.segmentation),
      recognizer_(config.recognition),
      reasoner_(config.unknown),
      world_(std::move(world)) {}

int Pipeline::FindPending(const Eigen::Vector3d& position_world, double max_distance,
                          const std::vector<char>& taken) const {
  int best = -1;
  double best_d = max_distance;
  for (size_t i = 0; i < pending_.size(); ++i) {
    if (i < taken.size() && taken[i]) continue;
    double d = (pending_[i].position_world - position_world).norm();
    if (d <= best_d) {
      best_d = d;
      best = static_cast<int>(i);
    }
  }
  return best;
}

bool Pipeline::AddLearnedViews(const Frame& frame, const Segment& segment,
                               const std::string& name) {
  auto current = library_.Find(name);
  if (!current || static_cast<int>(current->views.size()) >= config_.max_learned_views) return false;
  ObjectModel grown = *current;
  for (double scale : config_.unknown.scales) {
    if (static_cast<int>(grown.views.size()) >= config_.max_learned_views) break;
    auto view = ExtractModelView(frame.color, frame.depth, segment.mask, config_.unknown.linemod, scale);
    if (view.ok()) grown.views.push_back(std::move(view).value());
  }
  if (grown.views.size() == current->views.size()) return false;
  return library_.Add(std::move(grown), /*replace=*/true).ok();
}

Result<StepResult> Pipeline::Process(const Frame& frame, int64_t step) {
  StepResult out;
  out.step = step;

  auto t0 = Clock::now();
  auto seg = segmenter_.Segment(frame);
  out.timings.segmentation_ms = MsSince(t0);
  if (!seg.ok()) {
    return Status(seg.status().code() == Status::Code::kNotFound
                      ? Status::NotFound(frame.name + ": " + seg.status().message())
                      : Status::InvalidArgument(frame.name + ": " + seg.status().message()));
  }
  out.segmentation = std::move(seg).value();

  t0 = Clock::now();
  if (!recognizer_.models().empty()) {
    // Tracks: segments near where a model held last step (pipeline.h).
    const auto& segments = out.segmentation.segments;
    std::vector<const Track*> track_of(segments.size(), nullptr);
    std::vector<SegmentTrack> hints;
    if (config_.full_library_every > 1) {
      std::vector<char> taken(tracks_.size(), 0);
      for (size_t k = 0; k < segments.size(); ++k) {
        const Eigen::Vector3d pw = SegmentWorldCenter(frame, segments[k]);
        const double reach =
            std::min(config_.track_match_m, std::max(0.02, 0.5 * segments[k].box.size.minCoeff()));
        int best = -1;
        double best_d = reach;
        for (size_t t = 0; t < tracks_.size(); ++t) {
          const double d = (tracks_[t].position_world - pw).norm();
          if (!taken[t] && d <= best_d) best_d = d, best = static_cast<int>(t);
        }
        if (best < 0) continue;
        taken[static_cast<size_t>(best)] = 1;
        track_of[k] = &tracks_[static_cast<size_t>(best)];
        const Track& t = *track_of[k];
        if (t.model.empty()) {
          // Skipped, or matched again as left unverified before.
          hints.push_back({segments[k].id, "", step - t.last_full < config_.unmatched_every});
        } else if (step - t.last_full < config_.full_library_every) {
          SegmentTrack h{segments[k].id, t.model, false};
          if (t.box.area() > 0 && t.segment_bbox.area() > 0) {
            // The model's last box, moved as its segment moved.
            const cv::Rect& now = segments[k].bbox;
            const cv::Point shift(
                (2 * now.x + now.width - 2 * t.segment_bbox.x - t.segment_bbox.width) / 2,
                (2 * now.y + now.height - 2 * t.segment_bbox.y - t.segment_bbox.height) / 2);
            h.box = t.box + shift;
          }
          hints.push_back(std::move(h));
        }
      }
    }
    auto rec = recognizer_.Recognize(frame, &out.segmentation, hints);
    if (!rec.ok()) return Status::InvalidArgument(frame.name + ": " + rec.status().message());
    out.timings.recognition_prepare_ms = rec->ms_prepare;
    out.timings.recognition_match_ms = rec->ms_match;
    out.timings.recognition_verify_ms = rec->ms_verify;
    out.timings.recognition_regions = rec->regions;
    out.timings.recognition_pixels = rec->pixels_matched;
    out.timings.recognition_templates = rec->templates_matched;
    out.timings.recognition_quantized = rec->pixels_quantized;
    out.timings.recognition_tracked = rec->tracked;
    out.timings.recognition_tracked_local = rec->tracked_local;
    out.timings.recognition_tracks_lost = rec->tracks_lost;
    out.timings.recognition_skipped = rec->skipped;
    out.timings.recognition_occlusion_checked = rec->occlusion_checked;
    out.timings.recognition_occlusion_found = rec->occlusion_found;
    // Next step's tracks: per segment, the best HS-verified model on it.
    std::vector<Track> next;
    for (size_t k = 0; k < segments.size(); ++k) {
      const Detection* best = nullptr;
      for (const Detection& d : rec->detections)
        if (d.segment_id == segments[k].id && d.source == DetectionSource::kLinemodHs &&
            (!best || d.similarity > best->similarity))
          best = &d;
      std::string hinted;
      bool skipped = false;
      for (const SegmentTrack& h : hints)
        if (h.segment_id == segments[k].id && (h.skip || !h.model.empty()))
          hinted = h.model, skipped = h.skip;
      if (!best) {
        // Nothing verified: remembered, so the next frame(s) may skip it,
        // and the recognizer may look for it occluded.
        Track t;
        t.position_world = SegmentWorldCenter(frame, segments[k]);
        t.last_full = skipped ? track_of[k]->last_full : step;
        next.push_back(std::move(t));
        continue;
      }
      bool held = false;  // the hinted model held: the library was skipped
      for (const Detection& d : rec->detections)
        held = held || (!hinted.empty() && d.segment_id == segments[k].id && d.model == hinted &&
                        d.source == DetectionSource::kLinemodHs);
      Track t;
      t.model = best->model;
      t.position_world = SegmentWorldCenter(frame, segments[k]);
      // A box clipped at the frame's left or top edge does not give the
      // template's position.
      if (best->bbox.x > 0 && best->bbox.y > 0) t.box = best->bbox;
      t.segment_bbox = segments[k].bbox;
      // New tracks are staggered, so segments get the whole library on
      // different frames.
      t.last_full = held ? track_of[k]->last_full
                  : track_of[k] ? step
                                : step - static_cast<int64_t>(k) % config_.full_library_every;
      next.push_back(std::move(t));
    }
    tracks_ = std::move(next);
    for (auto& d : rec->detections) {
      auto model = library_.Find(d.model);
      // A learned model names an object whose type nobody told us: it keeps
      // its reasoned shape and color and votes the type `unknown`, so the
      // object stays unknown/1 (DESIGN.md step 5).
      if (model && model->learned) d.type = "unknown";
      out.detections.push_back(std::move(d));
    }
  }
  out.timings.recognition_ms = MsSince(t0);

  // Unknown objects: reasoning (once per pending unknown) and learning.
  t0 = Clock::now();
  std::vector<int> unexplained = reasoner_.UnexplainedSegments(out.segmentation, out.detections);
  // Index into pending_ per segment id (-1: none); indices, because
  // pending_ grows while we go.
  std::vector<int> pending_of_segment(out.segmentation.segments.size() + 1, -1);
  std::vector<char> taken(pending_.size(), 0);  // pending unknowns matched this frame
  int reasoning_left = config_.max_reasoning_per_step;
  for (int id : unexplained) {
    const Segment* s = nullptr;
    for (const auto& cand : out.segmentation.segments) {
      if (cand.id == id) s = &cand;
    }
    if (!s) continue;
    Eigen::Vector3d pw = SegmentWorldCenter(frame, *s);
    // The same pending unknown lies within pending_match_m and within half
    // the segment's smallest extent (a cube on a block has its centre
    // 5.5 cm above the block's: two objects), and serves one segment a frame.
    const double reach = std::min(config_.pending_match_m, 0.5 * s->box.size.minCoeff());
    int index = FindPending(pw, reach, taken);
    if (index < 0) {
      PendingUnknown fresh;
      fresh.position_world = pw;
      pending_.push_back(std::move(fresh));
      index = static_cast<int>(pending_.size()) - 1;
    }
    if (!pending_[index].reasoned && reasoning_left > 0) {
      // Matching every known template against the segment is the costly
      // part (~0.1 s with 10 models): at most max_reasoning_per_step a
      // frame, the others wait for their next sighting.
      --reasoning_left;
      pending_[index].reasoned = true;
      if (auto reasoned = reasoner_.Reason(
              frame, *s, library_,
              out.segmentation.has_support ? &out.segmentation.support : nullptr);
          reasoned.ok()) {
        pending_[index].shape = reasoned->model.shape;
        pending_[index].color = reasoned->model.color;
        pending_[index].reasoning = std::move(reasoned).value();
      } else {
        pending_[index].reasoned = false;  // bad segment: reason at the next sighting
      }
    }
    if (taken.size() < pending_.size()) taken.resize(pending_.size(), 0);
    taken[index] = 1;
    PendingUnknown* p = &pending_[index];
    if (p->last_step != step) ++p->sightings;
    p->last_step = step;
    p->position_world = 0.7 * p->position_world + 0.3 * pw;
    if (config_.learn_unknown && !p->learn_failed && p->sightings >= config_.learn_after_frames) {
      if (!p->model.empty()) {
        // Learned before, unexplained from this view: grow its model.
        if (AddLearnedViews(frame, *s, p->model)) {
          out.grown.push_back(p->model);
          (void)recognizer_.SetModels(library_);
        }
        p->sightings = 0;
      } else if (p->reasoned) {
        // Learning reuses the reasoning of the first sighting (shape and
        // color); this view gives the templates, histogram and size.
        if (auto learned = reasoner_.Learn(frame, *s, library_, p->reasoning); learned.ok()) {
          out.learned.push_back(learned->model.name);
          (void)recognizer_.SetModels(library_);
          p->model = learned->model.name;
          p->sightings = 0;
        } else {
          p->learn_failed = true;  // e.g. too few features: stays a segment-only unknown
        }
      }
    }
    if (static_cast<size_t>(id) < pending_of_segment.size()) pending_of_segment[id] = index;
  }

  // Every segment is a detection of source `segmentation` (similarity 1).
  for (const auto& s : out.segmentation.segments) {
    Detection d;
    d.source = DetectionSource::kSegmentation;
    d.similarity = 1.0;
    d.bbox = s.bbox;
    d.mask = s.mask;
    d.has_box = true;
    d.box = s.box;
    d.position_world = SegmentWorldCenter(frame, s);
    d.segment_id = s.id;
    if (static_cast<size_t>(s.id) < pending_of_segment.size() && pending_of_segment[s.id] >= 0) {
      // Not reasoned about yet (max_reasoning_per_step): no vote, rather
      // than a vote for `none` that would outweigh the reasoned value later.
      const PendingUnknown* p = &pending_[pending_of_segment[s.id]];
      if (p->reasoned) {
        d.shape = p->shape.empty() ? "none" : p->shape;
        d.color = p->color.empty() ? "none" : p->color;
      }
    }
    out.detections.push_back(std::move(d));
  }
  // Learned unknowns are kept (one per learned model); the others are
  // forgotten when not seen for a while.
  std::erase_if(pending_, [&](const PendingUnknown& p) {
    return p.model.empty() && step - p.last_step > config_.pending_forget_frames;
  });
  out.timings.unknown_ms = MsSince(t0);

  t0 = Clock::now();
  WorldModelInput input;
  input.step = step;
  input.frame = &frame;
  if (out.segmentation.has_support) input.support = out.segmentation.support;
  input.detections = out.detections;
  if (Status st = world_.Update(input); !st.ok()) {
    return Status::InvalidArgument(frame.name + ": " + st.message());
  }
  out.timings.world_ms = MsSince(t0);

  t0 = Clock::now();
  out.facts = world_.BeliefFacts();
  out.timings.facts_ms = MsSince(t0);
  return out;
}

}  // namespace scenekb::perception
