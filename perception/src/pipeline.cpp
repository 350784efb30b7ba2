#include "scenekb/perception/pipeline.h"

#include "scenekb/perception/recognition/training.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <optional>
#include <thread>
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

// A deep copy: the worker must not share pixels with a caller that may
// reuse its buffers.
Frame CopyFrame(const Frame& f) {
  Frame c = f;
  c.color = f.color.clone();
  c.depth = f.depth.clone();
  return c;
}
Segment CopySegment(const Segment& s) {
  Segment c;
  c.id = s.id;
  c.mask = s.mask.clone();
  c.bbox = s.bbox;
  c.box = s.box;
  c.center_camera = s.center_camera;
  c.hs_hist = s.hs_hist.clone();
  return c;  // point indices are not needed off the pipeline
}

}  // namespace

// The worker beside the pipeline (PipelineConfig::unknown_worker): one
// thread, a bounded queue of jobs, a list of answers. Jobs own copies of
// what they read (frame, segment, a snapshot of the models), so the
// pipeline's library and recognizer are never touched here; the reasoner is
// const (its shape-matcher cache has its own mutex).
class Pipeline::UnknownWorker {
 public:
  enum class Kind { kReason, kLearn, kGrow };
  struct Job {
    Kind kind = Kind::kReason;
    uint64_t uid = 0;         // the pending unknown
    std::string model;        // kGrow: the learned model's name
    size_t room = 0;          // kGrow: views it may still get
    Frame frame;
    Segment segment;
    std::optional<SupportPlane> support;
    std::vector<std::shared_ptr<const ObjectModel>> models;  // kReason: the snapshot
    LearnedObject reasoning;  // kLearn: the first sighting's
  };
  struct Answer {
    Kind kind = Kind::kReason;
    uint64_t uid = 0;
    std::string model;
    Status status;
    LearnedObject object;          // kReason: attributes; kLearn: the model, unnamed
    std::vector<ModelView> views;  // kGrow
  };

  UnknownWorker(const UnknownObjectReasoner& reasoner, size_t capacity)
      : reasoner_(reasoner), capacity_(std::max<size_t>(1, capacity)), thread_([this] { Run(); }) {}
  ~UnknownWorker() {
    {
      std::lock_guard lock(mu_);
      stop_ = true;
      jobs_.clear();
    }
    stopping_.store(true);  // a reasoning in progress ends early
    cv_.notify_all();
    thread_.join();
  }

  // Queues the job unless the queue is full (then false: try again later).
  bool TryPush(Job job) {
    {
      std::lock_guard lock(mu_);
      if (jobs_.size() >= capacity_) return false;
      jobs_.push_back(std::move(job));
    }
    cv_.notify_all();
    return true;
  }
  bool Full() const {
    std::lock_guard lock(mu_);
    return jobs_.size() >= capacity_;
  }
  std::vector<Answer> TakeAnswers() {
    std::lock_guard lock(mu_);
    return std::exchange(answers_, {});
  }
  int Pending() const {
    std::lock_guard lock(mu_);
    return static_cast<int>(jobs_.size()) + (busy_ ? 1 : 0);
  }
  bool WaitIdle(int timeout_ms) const {
    std::unique_lock lock(mu_);
    return idle_.wait_for(lock, std::chrono::milliseconds(std::max(0, timeout_ms)),
                          [&] { return jobs_.empty() && !busy_; });
  }

 private:
  void Run() {
    for (;;) {
      Job job;
      {
        std::unique_lock lock(mu_);
        cv_.wait(lock, [&] { return stop_ || !jobs_.empty(); });
        if (stop_) return;
        job = std::move(jobs_.front());
        jobs_.pop_front();
        busy_ = true;
      }
      Answer a = Do(job);
      {
        std::lock_guard lock(mu_);
        answers_.push_back(std::move(a));
        busy_ = false;
      }
      idle_.notify_all();
    }
  }
  Answer Do(const Job& job) const {
    Answer a;
    a.kind = job.kind;
    a.uid = job.uid;
    a.model = job.model;
    switch (job.kind) {
      case Kind::kReason: {
        auto r = reasoner_.Reason(job.frame, job.segment, job.models,
                                  job.support ? &*job.support : nullptr, &stopping_);
        if (r.ok()) a.object = std::move(r).value(); else a.status = r.status();
        break;
      }
      case Kind::kLearn: {
        auto r = reasoner_.MakeModel(job.frame, job.segment, job.reasoning);
        if (r.ok()) a.object = std::move(r).value(); else a.status = r.status();
        break;
      }
      case Kind::kGrow:
        a.views = LearnedViews(reasoner_.config(), job.frame, job.segment, job.room);
        break;
    }
    return a;
  }

  const UnknownObjectReasoner& reasoner_;
  const size_t capacity_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  mutable std::condition_variable idle_;
  std::deque<Job> jobs_;
  std::vector<Answer> answers_;
  bool busy_ = false;
  bool stop_ = false;
  std::atomic<bool> stopping_{false};
  std::thread thread_;  // last: started once the rest is set up
};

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
      config.unmatched_every < 1 || config.unknown_queue < 1 ||
      !(config.track_match_m >= 0)) {
    return Status::InvalidArgument(
        "pipeline: learn_after_frames, pending_match_m, pending_forget_frames, "
        "max_learned_views, max_reasoning_per_step, full_library_every, unmatched_every and "
        "unknown_queue must be positive, track_match_m not negative");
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
  if (config.unknown_worker)
    p->worker_ = std::make_unique<UnknownWorker>(p->reasoner_, static_cast<size_t>(config.unknown_queue));
  return p;
}

Pipeline::~Pipeline() = default;  // worker_ first (declared last): stops its thread

int Pipeline::unknown_jobs_pending() const { return worker_ ? worker_->Pending() : 0; }

bool Pipeline::WaitForUnknownWorker(int timeout_ms) const {
  return !worker_ || worker_->WaitIdle(timeout_ms);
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

std::vector<ModelView> Pipeline::LearnedViews(const UnknownObjectConfig& config, const Frame& frame,
                                              const Segment& segment, size_t room) {
  std::vector<ModelView> out;
  for (double scale : config.scales) {
    if (out.size() >= room) break;
    auto view = ExtractModelView(frame.color, frame.depth, segment.mask, config.linemod, scale);
    if (view.ok()) out.push_back(std::move(view).value());
  }
  return out;
}

bool Pipeline::GrowLearned(const std::string& name, std::vector<ModelView> views) {
  auto current = library_.Find(name);
  if (!current || views.empty()) return false;
  ObjectModel grown = *current;
  for (ModelView& v : views) {
    if (static_cast<int>(grown.views.size()) >= config_.max_learned_views) break;
    grown.views.push_back(std::move(v));
  }
  if (grown.views.size() == current->views.size()) return false;
  if (!library_.Add(std::move(grown), /*replace=*/true).ok()) return false;
  const auto& known = recognizer_.models();
  const auto at = std::find_if(known.begin(), known.end(), [&](const auto& m) { return m->name == name; });
  if (at == known.end() ||
      !recognizer_.ExtendModel(static_cast<size_t>(at - known.begin()), library_.Find(name)).ok())
    (void)recognizer_.SetModels(library_);
  return true;
}

bool Pipeline::AddLearnedViews(const Frame& frame, const Segment& segment,
                               const std::string& name) {
  auto current = library_.Find(name);
  if (!current || static_cast<int>(current->views.size()) >= config_.max_learned_views) return false;
  const size_t room = static_cast<size_t>(config_.max_learned_views) - current->views.size();
  return GrowLearned(name, LearnedViews(config_.unknown, frame, segment, room));
}

Result<std::string> Pipeline::AddLearned(ObjectModel model) {
  model.name = library_.NextName(config_.unknown.name_prefix);
  model.type = model.name;
  const std::string name = model.name;
  if (Status s = library_.Add(std::move(model)); !s.ok()) return s;
  // Where SetModels(library_) would put it (both in the library's order, by name).
  const auto& known = recognizer_.models();
  const auto at = std::lower_bound(known.begin(), known.end(), name,
                                   [](const auto& m, const std::string& n) { return m->name < n; });
  if (!recognizer_.InsertModel(static_cast<size_t>(at - known.begin()), library_.Find(name)).ok())
    (void)recognizer_.SetModels(library_);
  return name;
}

Pipeline::PendingUnknown* Pipeline::PendingByUid(uint64_t uid) {
  for (PendingUnknown& p : pending_)
    if (p.uid == uid) return &p;
  return nullptr;
}

void Pipeline::ApplyWorkerResults(StepResult* out) {
  for (UnknownWorker::Answer& a : worker_->TakeAnswers()) {
    PendingUnknown* p = PendingByUid(a.uid);
    switch (a.kind) {
      case UnknownWorker::Kind::kReason:
        if (!p) break;  // forgotten meanwhile
        p->reasoning_queued = false;
        if (a.status.ok()) {
          p->reasoned = true;
          p->provisional = false;
          p->shape = a.object.model.shape;
          p->color = a.object.model.color;
          p->reasoning = std::move(a.object);
          ++out->reasonings_arrived;
        }  // else: a bad segment; reasoned about at its next sighting
        break;
      case UnknownWorker::Kind::kLearn: {
        if (p) p->learning_queued = false;
        if (!a.status.ok()) {
          if (p) p->learn_failed = true;  // e.g. too few features: stays a segment-only unknown
          break;
        }
        // Learned even when the pending unknown was forgotten meanwhile: the
        // object was seen learn_after_frames times.
        auto name = AddLearned(std::move(a.object.model));
        if (!name.ok()) {
          if (p) p->learn_failed = true;
          break;
        }
        out->learned.push_back(*name);
        if (p) {
          p->model = *name;
          p->sightings = 0;
        }
        break;
      }
      case UnknownWorker::Kind::kGrow:
        if (p) p->learning_queued = false;
        if (GrowLearned(a.model, std::move(a.views))) out->grown.push_back(a.model);
        break;
    }
  }
}

void Pipeline::ProcessUnknowns(const Frame& frame, int64_t step, StepResult* out_ptr) {
  StepResult& out = *out_ptr;
  if (worker_) ApplyWorkerResults(&out);
  std::vector<int> unexplained = reasoner_.UnexplainedSegments(out.segmentation, out.detections);
  // Index into pending_ per segment id (-1: none); indices, because
  // pending_ grows while we go.
  std::vector<int> pending_of_segment(out.segmentation.segments.size() + 1, -1);
  std::vector<char> taken(pending_.size(), 0);  // pending unknowns matched this frame
  int reasoning_left = config_.max_reasoning_per_step;
  const SupportPlane* support = out.segmentation.has_support ? &out.segmentation.support : nullptr;
  // The worker's jobs share one copy of the frame's pixels.
  std::optional<Frame> frame_copy;
  auto job_for = [&](UnknownWorker::Kind kind, const PendingUnknown& p, const Segment& s) {
    if (!frame_copy) frame_copy = CopyFrame(frame);
    UnknownWorker::Job job;
    job.kind = kind;
    job.uid = p.uid;
    job.frame = *frame_copy;
    job.segment = CopySegment(s);
    if (support) job.support = *support;
    return job;
  };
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
      fresh.uid = next_pending_uid_++;
      fresh.position_world = pw;
      pending_.push_back(std::move(fresh));
      index = static_cast<int>(pending_.size()) - 1;
      ++out.unknowns_first_seen;
    }
    if (!worker_ && !pending_[index].reasoned && reasoning_left > 0) {
      // Matching every known template against the segment is the costly
      // part (~0.1 s with 10 models): at most max_reasoning_per_step a
      // frame, the others wait for their next sighting.
      --reasoning_left;
      pending_[index].reasoned = true;
      if (auto reasoned = reasoner_.Reason(frame, *s, library_, support); reasoned.ok()) {
        pending_[index].shape = reasoned->model.shape;
        pending_[index].color = reasoned->model.color;
        pending_[index].reasoning = std::move(reasoned).value();
      } else {
        pending_[index].reasoned = false;  // bad segment: reason at the next sighting
      }
    } else if (worker_ && !pending_[index].reasoned) {
      PendingUnknown& p = pending_[index];
      if (!p.provisional) {
        // Until the reasoning arrives: what the segment says of itself.
        p.provisional = true;
        p.own_color = ColorNameOfPixels(frame.color, s->mask);
        p.own_shape = "none";
        if (support && config_.unknown.shape_from_geometry)
          if (auto fit = FitSegmentGeometry(frame, *s, *support, config_.unknown.geometry); fit.ok())
            p.own_shape = fit->shape;
        if (!config_.unknown.color_from_pixels) p.own_color = "none";
      }
      if (!p.reasoning_queued && reasoning_left > 0 && !worker_->Full()) {
        UnknownWorker::Job job = job_for(UnknownWorker::Kind::kReason, p, *s);
        job.models = library_.models();  // shared, immutable: the snapshot
        if (worker_->TryPush(std::move(job))) {
          --reasoning_left;
          p.reasoning_queued = true;
        }
      }
    }
    if (taken.size() < pending_.size()) taken.resize(pending_.size(), 0);
    taken[index] = 1;
    PendingUnknown* p = &pending_[index];
    if (p->last_step != step) ++p->sightings;
    p->last_step = step;
    p->position_world = 0.7 * p->position_world + 0.3 * pw;
    if (config_.learn_unknown && !p->learn_failed && !p->learning_queued &&
        p->sightings >= config_.learn_after_frames) {
      if (!p->model.empty()) {
        // Learned before, unexplained from this view: grow its model.
        if (worker_) {
          auto current = library_.Find(p->model);
          if (current && static_cast<int>(current->views.size()) < config_.max_learned_views) {
            UnknownWorker::Job job = job_for(UnknownWorker::Kind::kGrow, *p, *s);
            job.model = p->model;
            job.room = static_cast<size_t>(config_.max_learned_views) - current->views.size();
            if (worker_->TryPush(std::move(job))) p->learning_queued = true;
          }
        } else if (AddLearnedViews(frame, *s, p->model)) {
          out.grown.push_back(p->model);
        }
        p->sightings = 0;
      } else if (p->reasoned) {
        // Learning reuses the reasoning of the first sighting (shape and
        // color); this view gives the templates, histogram and size.
        if (worker_) {
          UnknownWorker::Job job = job_for(UnknownWorker::Kind::kLearn, *p, *s);
          job.reasoning = p->reasoning;
          if (worker_->TryPush(std::move(job))) p->learning_queued = true;
        } else if (auto learned = reasoner_.MakeModel(frame, *s, p->reasoning); learned.ok()) {
          if (auto name = AddLearned(std::move(learned->model)); name.ok()) {
            out.learned.push_back(*name);
            p->model = *name;
            p->sightings = 0;
          } else {
            p->learn_failed = true;
          }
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
      // than a vote for `none` that would outweigh the reasoned value later;
      // with the worker, the segment's own attributes until it answers.
      const PendingUnknown* p = &pending_[pending_of_segment[s.id]];
      if (p->reasoned) {
        d.shape = p->shape.empty() ? "none" : p->shape;
        d.color = p->color.empty() ? "none" : p->color;
      } else if (p->provisional) {
        d.shape = p->own_shape;
        d.color = p->own_color;
      }
    }
    out.detections.push_back(std::move(d));
  }
  // Learned unknowns are kept (one per learned model); the others are
  // forgotten when not seen for a while (not while the worker makes their model).
  std::erase_if(pending_, [&](const PendingUnknown& p) {
    return p.model.empty() && !p.learning_queued && step - p.last_step > config_.pending_forget_frames;
  });
  if (worker_) out.unknown_jobs_pending = worker_->Pending();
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
          // Skipped, or matched again as left unverified before (with what
          // pruning's fallback tried on it).
          SegmentTrack h;
          h.segment_id = segments[k].id;
          h.skip = step - t.last_full < config_.unmatched_every;
          h.fallback_hits = t.fallback_hits;
          h.fallback_next = t.fallback_next;
          hints.push_back(std::move(h));
        } else if (step - t.last_full < config_.full_library_every) {
          SegmentTrack h;
          h.segment_id = segments[k].id;
          h.model = t.model;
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
    out.timings.recognition_fallbacks = rec->pruning_fallbacks;
    out.timings.recognition_fallback_models = rec->fallback_models;
    out.timings.recognition_fallback_templates = rec->fallback_templates;
    out.timings.recognition_fallback_ms = rec->ms_fallback;
    out.timings.recognition_occlusion_ms = rec->ms_occlusion;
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
        // the recognizer may look for it occluded, and pruning's fallback
        // goes on where it stopped.
        Track t;
        t.position_world = SegmentWorldCenter(frame, segments[k]);
        t.last_full = skipped ? track_of[k]->last_full : step;
        auto f = std::find_if(rec->fallbacks.begin(), rec->fallbacks.end(),
                              [&](const RecognitionResult::Fallback& x) { return x.segment_id == segments[k].id; });
        if (f != rec->fallbacks.end()) {
          t.fallback_hits = std::move(f->hits);
          t.fallback_next = std::move(f->next);
        } else if (track_of[k] && track_of[k]->model.empty()) {
          t.fallback_hits = track_of[k]->fallback_hits;
          t.fallback_next = track_of[k]->fallback_next;
        }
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
  ProcessUnknowns(frame, step, &out);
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
