// pipeline_step_bench: the whole perception step of DESIGN.md's target —
// segmentation + recognition against 10 models + unknown-object reasoning +
// world model + relations + KB sync — per 640x480 frame, in one process on
// one thread (no server, no clients: bench/pipeline_bench.py measures the
// daemon with clients). Whole-process driver:
//
//   pipeline_step_bench [--scene FILE.json] [--models DIR] [--passes N] [--frames N]
//                       [--threads N]   (OpenCV's threads; 1 = all on one core)
//                       [--default-malloc] (glibc's defaults, not frame_allocator.h's)
//                       [--full-every N] (PipelineConfig::full_library_every; 1 = no tracking)
//                       [--unmatched-every N] (PipelineConfig::unmatched_every)
//                       [--occlusion-slack X] (RecognizerConfig::occlusion_slack; 0 = off)
//                       [--local-tracking 0|1] (RecognizerConfig::local_tracking)
//                       [--distractors N[,N...]] (the scene's models plus N random
//                                   distractor models, bench/distractors.h; one table row
//                                   per N, unpruned and pruned, interleaved)
//                       [--distractor-cache DIR] (default $SCENEKB_DISTRACTOR_CACHE or
//                                   <tmp>/scenekb_distractors; trained once, reused)
//                       [--distractor-distinct D] (distractors past D are renamed copies of
//                                   the first D, for a 1,000-model library without
//                                   training 1,000 models; 0 = all trained)
//                       [--unknown-samples K] (first sightings of an unknown timed, default 12)
//                       [--prune 0|1] (RecognizerConfig::prune; with --distractors
//                                   default both)
//                       [--fallback-models N] (RecognizerConfig::fallback_models: dropped
//                                   models pruning's fallback tries per frame; 0 = all)
//                       [--frame-log] (a line per step: segments, tracks, templates, the
//                                   fallback's work, step wall and pipeline-thread CPU)
//                       [--leave-out K] (the scene's last K objects are not trained: they
//                                   are unknown, reasoned about and learned as the robot
//                                   would; the step times of the frames where an unknown is
//                                   first seen are reported, p99 and max)
//                       [--worker 0|1] (PipelineConfig::unknown_worker: reasoning and
//                                   learning beside the pipeline; with --leave-out default
//                                   both, one after the other)
//                       [--trace]  (pass 1: per segment its true object, the detections
//                                   on it and every model's best raw similarity)
//
// The scene defaults to examples/scenes/tabletop_ten.json (ten objects, an
// arc of 24 frames). Without --models, every object of the scene is trained
// into a temporary library first (not timed). Frames are rendered once
// before timing. Pass 1 includes the one-off reasoning about unknowns;
// passes 2..N (the steady state of a robot looking at its scene) are
// reported separately. Prints median, p90 and mean per stage and frames/s
// (1000 / mean total ms), in wall time, in process CPU time and in the
// pipeline thread's CPU time (with --worker 1 the process's includes the
// worker's reasoning beside the pipeline) — compare ratios within one run,
// the machines are noisy.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <numeric>
#include <string>
#include <vector>

#include <chrono>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <ctime>
#include <sys/resource.h>
#include <unistd.h>

#include "scenekb/perception/frames/frame_allocator.h"
#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "scenekb/prolog/knowledge_base.h"
#include "distractors.h"
#include <fmt/format.h>

namespace sp = scenekb::perception;

namespace {

struct Series {
  std::vector<double> thread_cpu;
  std::vector<double> seg, seg_normals, seg_planes, seg_clusters, seg_features, rec, rec_prepare, rec_match, rec_verify, rec_regions, rec_kpixels, rec_kquantized, rec_templates, rec_tracked, rec_tracked_local, rec_lost, rec_skipped, rec_occ_checked, rec_occ_found, unk, world, facts, kb, total, cpu;
};

double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())))];
}

// CPU time of the process (all threads: OpenCV's and PCL's pools too). On a
// loaded machine the wall time includes waiting for a core; CPU time is
// what the step costs, and with --threads 1 it is the time on one core.
double ProcessCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) / 1e6;
}
// CPU time of this thread alone (with PipelineConfig::unknown_worker the
// worker's CPU time is the process's, not the step's).
double ThreadCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) / 1e6;
}

// Resident memory of the process now (/proc/self/statm), MB.
double ResidentMb() {
  long pages = 0, resident = 0;
  if (FILE* f = std::fopen("/proc/self/statm", "r")) {
    if (std::fscanf(f, "%ld %ld", &pages, &resident) != 2) resident = 0;
    std::fclose(f);
  }
  return static_cast<double>(resident) * static_cast<double>(sysconf(_SC_PAGESIZE)) / (1024.0 * 1024.0);
}

double Mean(const std::vector<double>& v) {
  return v.empty() ? 0 : std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
}

void Print(const char* title, const Series& s) {
  std::printf("\n%s (%zu frames)\n", title, s.total.size());
  std::printf("| stage | median ms | p90 ms | mean ms |\n|---|---:|---:|---:|\n");
  auto row = [](const char* name, const std::vector<double>& v) {
    std::printf("| %s | %.2f | %.2f | %.2f |\n", name, Quantile(v, 0.5), Quantile(v, 0.9), Mean(v));
  };
  row("segmentation", s.seg);
  row("  normals", s.seg_normals);
  row("  planes", s.seg_planes);
  row("  clusters + splits", s.seg_clusters);
  row("  segment features", s.seg_features);
  row("recognition", s.rec);
  row("  prepare (image, regions)", s.rec_prepare);
  row("  LINE-MOD match", s.rec_match);
  row("  NMS, HS, masks, boxes", s.rec_verify);
  row("  (regions matched)", s.rec_regions);
  row("  (kpixels matched)", s.rec_kpixels);
  row("  (kpixels quantized)", s.rec_kquantized);
  row("  (templates tried)", s.rec_templates);
  row("  (segments tracked)", s.rec_tracked);
  row("  (of which searched locally)", s.rec_tracked_local);
  row("  (tracks lost)", s.rec_lost);
  row("  (segments skipped)", s.rec_skipped);
  row("  (occlusion re-checks)", s.rec_occ_checked);
  row("  (occluded matches kept)", s.rec_occ_found);
  row("unknown objects", s.unk);
  row("world model", s.world);
  row("belief facts + relations", s.facts);
  row("KB commit", s.kb);
  row("**total** (wall)", s.total);
  row("**total** (process CPU)", s.cpu);
  row("**total** (pipeline thread CPU)", s.thread_cpu);
  const double mean = Mean(s.total), cpu = Mean(s.cpu), thread = Mean(s.thread_cpu);
  std::printf("frames/s (1000 / mean total): %.1f wall, %.1f per CPU core, %.1f on the pipeline thread's CPU   (target >= 30)\n",
              mean > 0 ? 1000 / mean : 0, cpu > 0 ? 1000 / cpu : 0, thread > 0 ? 1000 / thread : 0);
}

// --trace: per segment, its true object (the renderer's majority id under
// the mask), the recognizer's detections on it, and every model's best raw
// similarity around it (threshold 0.6, the pipeline's scale selection).
void TraceFrame(int index, const sp::Frame& frame, const cv::Mat& ids,
                const std::vector<sp::ObjectTruth>& truth, const sp::StepResult& r,
                const sp::Recognizer& recognizer) {
  std::printf("frame %d\n", index);
  for (const sp::Segment& s : r.segmentation.segments) {
    std::vector<int> count(truth.size() + 1, 0);
    for (int v = s.bbox.y; v < s.bbox.y + s.bbox.height; ++v)
      for (int u = s.bbox.x; u < s.bbox.x + s.bbox.width; ++u)
        if (s.mask.at<uint8_t>(v, u)) {
          const int k = ids.at<uint16_t>(v, u);
          if (k >= 0 && k < static_cast<int>(count.size())) ++count[static_cast<size_t>(k)];
        }
    const int best = static_cast<int>(std::max_element(count.begin(), count.end()) - count.begin());
    if (std::getenv("TRACE_PNG") && index == 0) {
      cv::Mat vis = frame.color.clone();
      vis.setTo(cv::Scalar(255, 0, 255), s.mask);
      cv::Rect roi(s.bbox.x - 30, s.bbox.y - 30, s.bbox.width + 60, s.bbox.height + 60);
      roi &= cv::Rect(0, 0, vis.cols, vis.rows);
      cv::Mat big;
      cv::resize(vis(roi), big, {}, 3, 3, cv::INTER_NEAREST);
      cv::imwrite("/tmp/recog_seg" + std::to_string(s.id) + ".png", big);
    }
    std::printf("  seg %d %-13s box %dx%d z %.2f:", s.id, best == 0 ? "(none)" : truth[static_cast<size_t>(best - 1)].id.c_str(),
                s.bbox.width, s.bbox.height, s.center_camera.z());
    for (const sp::Detection& d : r.detections)
      if (d.segment_id == s.id && d.source != sp::DetectionSource::kSegmentation)
        std::printf(" %s%s %.3f", d.model.c_str(), d.source == sp::DetectionSource::kLinemodHs ? "+hs" : "", d.similarity);
    std::printf("\n     raw:");
    const int m = 8;
    const cv::Rect want(s.bbox.x - m, s.bbox.y - m, s.bbox.width + 2 * m, s.bbox.height + 2 * m);
    for (size_t k = 0; k < recognizer.models().size(); ++k) {
      auto raw = recognizer.Match(frame, want, 0.6, s.center_camera.z(), {static_cast<int>(k)}, s.bbox.size());
      double sim = 0;
      if (raw.ok())
        for (const sp::RawMatch& x : *raw)
          if ((x.box & s.bbox).area() > 0.5 * std::min(x.box.area(), s.bbox.area())) sim = std::max(sim, x.similarity);
      if (sim > 0) std::printf(" %s %.2f", recognizer.models()[k]->name.c_str(), sim);
    }
    std::printf("\n");
  }
}

// --types: after pass 1, every believed object with its nearest true
// object and its type vote list.
void PrintTypes(const sp::Pipeline& pipeline, const sp::FactSet& facts,
                const std::vector<sp::ObjectTruth>& truth) {
  int right = 0;
  for (const sp::TrackedObject* o : pipeline.world().Believed()) {
    Eigen::Vector3d p = Eigen::Vector3d::Zero();
    for (const sp::Fact& f : facts) {
      if (f.name != "position" || f.args.size() != 4 || std::get<sp::Atom>(f.args[0]).name != o->id) continue;
      for (int k = 0; k < 3; ++k) {
        const sp::Value& v = f.args[static_cast<size_t>(k + 1)];
        p[k] = std::holds_alternative<double>(v) ? std::get<double>(v) : static_cast<double>(std::get<int64_t>(v));
      }
    }
    const sp::ObjectTruth* t = nullptr;
    for (const sp::ObjectTruth& c : truth)
      if ((c.position - p).norm() < 0.04 && (!t || (c.position - p).norm() < (t->position - p).norm())) t = &c;
    right += t && t->type == o->type();
    std::printf("  %-14s %-13s %s %-8s types:", o->id.c_str(), t ? t->id.c_str() : "(ghost)",
                t && t->type == o->type() ? "ok " : "BAD", o->colors.Best().c_str());
    for (const auto& e : o->types.entries()) std::printf(" %s %.2f/%d", e.value.c_str(), e.weight, e.count);
    std::printf("\n");
  }
  std::printf("types right: %d/%zu\n", right, truth.size());
}


struct Options {
  int passes = 3, max_frames = 0;
  bool trace = false, no_mask = false, types = false, quiet = false, stages = false, frame_log = false;
  int dilate = -1, unmatched_every = 0, full_every = 0, local_tracking = -1, prune = -1;
  int fallback_models = -1;  // RecognizerConfig::fallback_models (-1: its default)
  double occlusion_slack = -1;
  int unknown_samples = 12;  // first-sighting reasonings timed (segments of frames 1-2)
  int leave_out = 0;         // scene objects left out of the library (unknown, learned)
  int worker = -1;           // PipelineConfig::unknown_worker (-1: both with --leave-out)
};

// One row of the --distractors table (steady state: passes 2..).
struct Row {
  size_t models = 0;
  bool prune = false;
  double templates = 0, match_ms = 0, step_ms = 0, step_cpu_ms = 0;
  double step_thread_ms = 0;  // the pipeline thread's CPU (without the worker's)
  double unknown_p90 = 0, unknown_first = 0, unknown_cpu_p90 = 0, load_ms = 0;
  double rss_mb = 0;  // resident memory after the pipeline (library, recognizer) was created
  size_t believed = 0;
  bool worker = false;
  // Frames where an unknown was first seen (pass 1): how many, step wall
  // time p99 and max, the pipeline thread's CPU time p99 and max; models
  // learned in the run and the mean ms of a step that learned one.
  int first_frames = 0;
  double first_p99 = 0, first_max = 0, first_thread_p99 = 0, first_thread_max = 0;
  int learned = 0;
  double learn_step_ms = 0, learn_step_thread_ms = 0;
};

// Runs the pipeline over the frames with the library `models`; prints the
// stage tables unless quiet; fills `row`. False on error (printed).
bool RunLibrary(const Options& o, const sp::SceneDescription& scene, const std::string& models,
                const std::vector<sp::Frame>& frames, const std::vector<cv::Mat>& truth_ids,
                const sp::Renderer& renderer, bool prune, bool worker, Row* row) {
  const int n = static_cast<int>(frames.size());
  const sp::Scenario scenario = scene.scenario == "ground" ? sp::Scenario::kGround : sp::Scenario::kTabletop;
  auto config = sp::PipelineConfig::For(scenario);
  config.models_dir = models;
  // The library stays the given models, unless objects were left out: they
  // are learned (into the library folder; removed after the run).
  config.learn_unknown = o.leave_out > 0;
  config.unknown_worker = worker;
  if (o.full_every > 0) config.full_library_every = o.full_every;
  if (o.no_mask) config.recognition.mask_features = false;
  if (o.dilate >= 0) config.recognition.mask_dilation_px = o.dilate;
  if (o.unmatched_every > 0) config.unmatched_every = o.unmatched_every;
  if (o.occlusion_slack >= 0) config.recognition.occlusion_slack = o.occlusion_slack;
  if (o.local_tracking >= 0) config.recognition.local_tracking = o.local_tracking != 0;
  config.recognition.prune = prune;
  config.unknown.prune = prune;
  if (o.fallback_models >= 0) config.recognition.fallback_models = o.fallback_models;
  const auto tl = std::chrono::steady_clock::now();
  auto pipeline = sp::Pipeline::Create(config);
  row->load_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - tl).count();
  row->rss_mb = ResidentMb();
  if (pipeline.ok()) row->models = (*pipeline)->library().size();  // before anything is learned
  if (!pipeline.ok()) {
    std::fprintf(stderr, "%s\n", pipeline.status().ToString().c_str());
    return false;
  }
  auto kb = scenekb::prolog::KnowledgeBase::Open({});
  if (!kb.ok()) {
    std::fprintf(stderr, "%s\n", kb.status().ToString().c_str());
    return false;
  }
  if (!o.quiet)
    std::printf("pipeline_step_bench: %s, %d frames x %d passes, %zu models, prune %d\n",
                scene.name.c_str(), n, o.passes, (*pipeline)->library().size(), prune ? 1 : 0);
  std::vector<double> first_wall, first_thread, learn_wall, learn_thread;
  int learned = 0;
  // First sighting of an unknown: the attribute reasoning (shape and color
  // by similarity, paper §3.2) of a fresh reasoner on the segments of the
  // first two frames (at most 12), as if each were new (the first call includes building
  // the shape matcher over the known models).
  std::vector<double> unknown_ms, unknown_cpu_ms;  // wall, process CPU
  Series first, steady;
  int64_t step = 0;
  size_t believed = 0;
  sp::UnknownObjectReasoner reasoner(config.unknown);
  for (int pass = 0; pass < o.passes; ++pass) {
    Series& s = pass == 0 ? first : steady;
    for (int i = 0; i < n; ++i) {
      // There and back along the trajectory, so consecutive frames stay near.
      const sp::Frame& frame = frames[static_cast<size_t>(pass % 2 == 0 ? i : n - 1 - i)];
      const double cpu0 = ProcessCpuMs(), thread0 = ThreadCpuMs();
      const auto w0 = std::chrono::steady_clock::now();
      auto r = (*pipeline)->Process(frame, ++step);
      const double step_wall =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - w0).count();
      const double step_thread = ThreadCpuMs() - thread0;
      if (!r.ok()) {
        std::fprintf(stderr, "frame %d: %s\n", i, r.status().ToString().c_str());
        continue;
      }
      const auto t0 = std::chrono::steady_clock::now();
      auto diff = (*kb)->Commit(step, static_cast<double>(step) / 30.0, r->facts);
      const double kb_ms =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      if (!diff.ok()) {
        std::fprintf(stderr, "commit: %s\n", diff.status().ToString().c_str());
        return false;
      }
      const double cpu1 = ProcessCpuMs();
      if (pass == 0 && r->unknowns_first_seen > 0) {
        first_wall.push_back(step_wall);
        first_thread.push_back(step_thread);
      }
      if (!r->learned.empty()) {
        learned += static_cast<int>(r->learned.size());
        learn_wall.push_back(step_wall);
        learn_thread.push_back(step_thread);
      }
      if (o.frame_log) {
        const sp::StepTimings& t = r->timings;
        std::printf("step %3lld pass %d: %zu segments, tracked %d, skipped %d, templates %ld (fallback %d "
                    "segments, %ld models, %ld templates, second pass %.1f ms), occlusion %.1f ms, recognition %.1f ms, step %.1f ms "
                    "[thread CPU %.1f], first seen %d, learned %zu, jobs %d\n",
                    static_cast<long long>(step), pass + 1, r->segmentation.segments.size(),
                    t.recognition_tracked, t.recognition_skipped, t.recognition_templates,
                    t.recognition_fallbacks, t.recognition_fallback_models, t.recognition_fallback_templates,
                    t.recognition_fallback_ms,
                    t.recognition_occlusion_ms, t.recognition_ms, step_wall, step_thread,
                    r->unknowns_first_seen, r->learned.size(), r->unknown_jobs_pending);
      }
      if (o.trace && pass == 0) {
        const size_t fi = static_cast<size_t>(i);
        TraceFrame(i, frames[fi], truth_ids[fi], renderer.objects(), *r, (*pipeline)->recognizer());
      }
      if (pass == 0 && i < 2) {
        for (const sp::Segment& sg : r->segmentation.segments) {
          if (static_cast<int>(unknown_ms.size()) >= o.unknown_samples) break;
          const auto u0 = std::chrono::steady_clock::now();
          const double c0 = ProcessCpuMs();
          (void)reasoner.Reason(frame, sg, (*pipeline)->library());
          unknown_cpu_ms.push_back(ProcessCpuMs() - c0);
          unknown_ms.push_back(
              std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - u0).count());
        }
      }
      s.seg.push_back(r->timings.segmentation_ms);
      s.seg_normals.push_back(r->segmentation.ms_normals);
      s.seg_planes.push_back(r->segmentation.ms_planes);
      s.seg_clusters.push_back(r->segmentation.ms_clusters);
      s.seg_features.push_back(r->segmentation.ms_features);
      s.rec.push_back(r->timings.recognition_ms);
      s.rec_prepare.push_back(r->timings.recognition_prepare_ms);
      s.rec_match.push_back(r->timings.recognition_match_ms);
      s.rec_verify.push_back(r->timings.recognition_verify_ms);
      s.rec_regions.push_back(r->timings.recognition_regions);
      s.rec_kpixels.push_back(static_cast<double>(r->timings.recognition_pixels) / 1000.0);
      s.rec_kquantized.push_back(static_cast<double>(r->timings.recognition_quantized) / 1000.0);
      s.rec_templates.push_back(static_cast<double>(r->timings.recognition_templates));
      s.rec_tracked.push_back(r->timings.recognition_tracked);
      s.rec_tracked_local.push_back(r->timings.recognition_tracked_local);
      s.rec_lost.push_back(r->timings.recognition_tracks_lost);
      s.rec_skipped.push_back(r->timings.recognition_skipped);
      s.rec_occ_checked.push_back(r->timings.recognition_occlusion_checked);
      s.rec_occ_found.push_back(r->timings.recognition_occlusion_found);
      s.unk.push_back(r->timings.unknown_ms);
      s.world.push_back(r->timings.world_ms);
      s.facts.push_back(r->timings.facts_ms);
      s.kb.push_back(kb_ms);
      s.total.push_back(r->timings.total_ms() + kb_ms);
      s.cpu.push_back(cpu1 - cpu0);
      s.thread_cpu.push_back(step_thread);
      believed = (*pipeline)->world().Believed().size();
      if (o.types && pass == 0 && i == n - 1) PrintTypes(**pipeline, r->facts, renderer.objects());
    }
  }
  if (!o.quiet) {
    Print("pass 1 (includes reasoning about unknowns)", first);
    if (o.passes > 1) Print("passes 2.. (steady state)", steady);
    std::printf("objects believed at the end: %zu\n", believed);
  }
  const Series& st = o.passes > 1 ? steady : first;
  row->prune = prune;
  row->templates = Mean(st.rec_templates);
  row->match_ms = Mean(st.rec_match);
  row->step_ms = Mean(st.total);
  row->step_cpu_ms = Mean(st.cpu);
  row->step_thread_ms = Mean(st.thread_cpu);
  row->unknown_p90 = Quantile(unknown_ms, 0.9);
  row->unknown_cpu_p90 = Quantile(unknown_cpu_ms, 0.9);
  row->unknown_first = unknown_ms.empty() ? 0 : unknown_ms.front();
  row->believed = believed;
  row->worker = worker;
  row->first_frames = static_cast<int>(first_wall.size());
  row->first_p99 = Quantile(first_wall, 0.99);
  row->first_max = first_wall.empty() ? 0 : *std::max_element(first_wall.begin(), first_wall.end());
  row->first_thread_p99 = Quantile(first_thread, 0.99);
  row->first_thread_max =
      first_thread.empty() ? 0 : *std::max_element(first_thread.begin(), first_thread.end());
  row->learned = learned;
  row->learn_step_ms = Mean(learn_wall);
  row->learn_step_thread_ms = Mean(learn_thread);
  if (o.leave_out > 0) {
    (void)(*pipeline)->WaitForUnknownWorker(5000);
    // Learned models go: the next run starts from the same library.
    for (const std::string& name : (*pipeline)->library().Names())
      if (name.rfind(config.unknown.name_prefix, 0) == 0) std::filesystem::remove_all(std::filesystem::path(models) / name);
  }
  return true;
}

// What learning a model costs the recognizer: a rebuild over the library
// (SetModels, as before issue 15) against adding the one model
// (Recognizer::InsertModel), CPU time of this thread.
void PrintRecognizerUpdate(const std::string& dir, const sp::RecognizerConfig& rc) {
  sp::ModelLibrary lib;
  if (!lib.Load(dir).ok() || lib.size() < 2) return;
  auto models = lib.models();
  const size_t k = models.size() / 2;
  auto rest = models;
  rest.erase(rest.begin() + static_cast<long>(k));
  sp::Recognizer grown(rc), rebuilt(rc);
  (void)grown.SetModels(rest);
  double t0 = ThreadCpuMs();
  (void)grown.InsertModel(k, models[k]);
  const double insert_ms = ThreadCpuMs() - t0;
  t0 = ThreadCpuMs();
  (void)rebuilt.SetModels(models);
  const double rebuild_ms = ThreadCpuMs() - t0;
  std::printf("recognizer update when a model is learned, %zu models (%zu templates): rebuild %.1f ms, "
              "InsertModel %.2f ms (CPU)\n",
              models.size(), rebuilt.template_count(), rebuild_ms, insert_ms);
}

}  // namespace

int main(int argc, char** argv) {
  std::string scene_path = std::string(SCENEKB_SOURCE_DIR) + "/examples/scenes/tabletop_ten.json";
  std::string models, distractors, cache = scenekb::bench::DefaultDistractorCache();
  bool default_malloc = false;
  int distinct = 0;
  Options o;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--scene") && i + 1 < argc) scene_path = argv[++i];
    else if (!std::strcmp(argv[i], "--models") && i + 1 < argc) models = argv[++i];
    else if (!std::strcmp(argv[i], "--passes") && i + 1 < argc) o.passes = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--frames") && i + 1 < argc) o.max_frames = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--threads") && i + 1 < argc) cv::setNumThreads(std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--default-malloc")) default_malloc = true;
    else if (!std::strcmp(argv[i], "--trace")) o.trace = true;
    else if (!std::strcmp(argv[i], "--frame-log")) o.frame_log = true;
    else if (!std::strcmp(argv[i], "--no-mask-features")) o.no_mask = true;
    else if (!std::strcmp(argv[i], "--types")) o.types = true;
    else if (!std::strcmp(argv[i], "--stages")) o.stages = true;
    else if (!std::strcmp(argv[i], "--local-tracking") && i + 1 < argc) o.local_tracking = std::atoi(argv[++i]) != 0;
    else if (!std::strcmp(argv[i], "--occlusion-slack") && i + 1 < argc) o.occlusion_slack = std::atof(argv[++i]);
    else if (!std::strcmp(argv[i], "--unmatched-every") && i + 1 < argc) o.unmatched_every = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--dilate") && i + 1 < argc) o.dilate = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--full-every") && i + 1 < argc) o.full_every = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--distractors") && i + 1 < argc) distractors = argv[++i];
    else if (!std::strcmp(argv[i], "--distractor-cache") && i + 1 < argc) cache = argv[++i];
    else if (!std::strcmp(argv[i], "--unknown-samples") && i + 1 < argc) o.unknown_samples = std::max(0, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--prune") && i + 1 < argc) o.prune = std::atoi(argv[++i]) != 0;
    else if (!std::strcmp(argv[i], "--fallback-models") && i + 1 < argc) o.fallback_models = std::max(0, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--leave-out") && i + 1 < argc) o.leave_out = std::max(0, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--worker") && i + 1 < argc) o.worker = std::atoi(argv[++i]) != 0;
    else if (!std::strcmp(argv[i], "--distractor-distinct") && i + 1 < argc) distinct = std::max(0, std::atoi(argv[++i]));
    else {
      std::fprintf(stderr, "usage: %s [--scene FILE.json] [--models DIR] [--passes N] [--frames N] [--threads N] [--default-malloc] [--full-every N] [--unmatched-every N] [--occlusion-slack X] [--local-tracking 0|1] [--distractors N[,N...]] [--distractor-cache DIR] [--distractor-distinct D] [--unknown-samples K] [--prune 0|1] [--fallback-models N] [--leave-out K] [--worker 0|1] [--trace] [--types] [--stages]\n",
                   argv[0]);
      return 2;
    }
  }
  std::vector<int> counts;
  if (!distractors.empty()) {
    counts = scenekb::bench::ParseCounts(distractors);
    if (counts.empty()) {
      std::fprintf(stderr, "--distractors: a comma-separated list of counts, e.g. 10,100,1000\n");
      return 2;
    }
  }
  // As scenekbd does (frame_allocator.h); --default-malloc to see the difference.
  if (!default_malloc && !sp::ConfigureAllocatorForFrames()) {
    std::fprintf(stderr, "warning: allocator settings not applied\n");
  }
  auto scene = sp::LoadScene(scene_path);
  if (!scene.ok()) {
    std::fprintf(stderr, "%s\n", scene.status().ToString().c_str());
    return 1;
  }
  std::string tmp;
  if (models.empty()) {
    tmp = (std::filesystem::temp_directory_path() / "scenekb_pipeline_step_bench").string();
    std::filesystem::remove_all(tmp);
    sp::ModelLibrary lib;
    if (auto st = lib.Load(tmp, /*create=*/true); !st.ok()) {
      std::fprintf(stderr, "%s\n", st.ToString().c_str());
      return 1;
    }
    const size_t keep = scene->objects.size() - std::min(scene->objects.size(), static_cast<size_t>(o.leave_out));
    for (size_t k = 0; k < keep; ++k) {
      const sp::ObjectDesc& od = scene->objects[k];
      sp::TrainingOptions opt;
      if (scene->scenario == "ground") opt.scenario = "ground";
      auto m = sp::TrainFromRendering(od.id, od, opt);
      if (!m.ok() || !lib.Add(std::move(m).value()).ok()) {
        std::fprintf(stderr, "training %s failed\n", od.id.c_str());
        return 1;
      }
    }
    models = tmp;
  }
  auto renderer = sp::Renderer::Create(*scene);
  if (!renderer.ok()) return 1;
  int n = (*renderer)->frame_count();
  if (o.max_frames > 0) n = std::min(n, o.max_frames);
  std::vector<sp::Frame> frames;
  std::vector<cv::Mat> truth_ids;  // renderer object ids per pixel (for --trace)
  for (int i = 0; i < n; ++i) {
    sp::RenderedFrame rf = (*renderer)->Render(i);
    frames.push_back(std::move(rf.frame));
    truth_ids.push_back(rf.object_ids);
  }

  int rc = 0;
  std::vector<int> workers = {o.worker < 0 ? 0 : o.worker};
  if (o.worker < 0 && o.leave_out > 0) workers = {0, 1};
  auto first_sightings = [](const Row& r) {
    return fmt::format("{} | {:.0f} / {:.0f} | [{:.0f} / {:.0f}] | {} ({:.0f} [{:.0f}] ms)", r.first_frames, r.first_p99,
                       r.first_max, r.first_thread_p99, r.first_thread_max, r.learned, r.learn_step_ms,
                       r.learn_step_thread_ms);
  };
  if (counts.empty()) {
    for (int w : workers) {
      Row row;
      if (!RunLibrary(o, *scene, models, frames, truth_ids, **renderer, o.prune != 0, w != 0, &row)) rc = 1;
      if (o.leave_out > 0)
        std::printf("worker %d: frames with a first sighting | step p99 / max ms (wall) | [pipeline "
                    "thread CPU p99 / max] | learned (mean ms of those steps [thread CPU]): %s\n",
                    w, first_sightings(row).c_str());
    }
  } else {
    const std::string scenario = scene->scenario == "ground" ? "ground" : "tabletop";
    const int most = *std::max_element(counts.begin(), counts.end());
    scenekb::bench::DistractorStats ds;
    const auto t0 = std::chrono::steady_clock::now();
    if (!scenekb::bench::EnsureDistractors(cache, scenario, most, &ds, distinct)) return 1;
    std::printf("distractors: %d from the cache %s, %d trained now (%.0f ms per model, %.1f s in all)%s\n",
                ds.from_cache, cache.c_str(), ds.trained, ds.trained ? ds.train_ms / ds.trained : 0.0,
                std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(),
                distinct > 0 ? fmt::format("; past {}, renamed copies", distinct).c_str() : "");
    o.quiet = !o.stages;  // --stages: each library's stage tables too
    std::printf("\n%s, %d frames x %d passes, steady state (passes 2..), cv threads %d\n",
                scene->name.c_str(), n, o.passes, cv::getNumThreads());
    std::printf("| library | pruned | templates tried / frame | LINE-MOD match ms | whole step ms (mean) | "
                "frames/s (wall) | frames/s (CPU) | frames/s (pipeline thread CPU) | first sighting of an unknown p90 ms (first) [CPU p90] | "
                "pipeline create ms | RSS after create MB | believed | worker | frames with a first sighting "
                "| their step p99 / max ms (wall) | [pipeline thread CPU p99 / max] | learned (mean ms of those steps [thread CPU]) |\n"
                "|---:|:-:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:-:|---:|---:|---:|---:|\n");
    std::fflush(stdout);
    for (int c : counts) {
      const std::string lib =
          (std::filesystem::temp_directory_path() /
           fmt::format("scenekb_distractor_lib_{}_{}", c, getpid()))  // two runs at once do not share it
              .string();
      if (!scenekb::bench::LinkLibrary(models, cache, scenario, c, lib, distinct)) {
        std::fprintf(stderr, "cannot make the library %s\n", lib.c_str());
        return 1;
      }
      if (o.leave_out > 0) {
        PrintRecognizerUpdate(lib, scene->scenario == "ground" ? sp::RecognizerConfig::Ground()
                                                                : sp::RecognizerConfig::Tabletop());
        std::fflush(stdout);
      }
      // Unpruned then pruned, one after the other (the machine's load drifts).
      for (int p : {0, 1}) {
        if (o.prune >= 0 && p != o.prune) continue;
        for (int w : workers) {
        Row row;
        if (!RunLibrary(o, *scene, lib, frames, truth_ids, **renderer, p != 0, w != 0, &row)) return 1;
        const Row& r = row;
        std::printf("| %zu | %s | %.0f | %.1f | %.1f | %.1f | %.1f | %.1f | %.0f (%.0f) [%.0f] | %.0f | %.0f | %zu | %s | %s |\n", r.models,
                    r.prune ? "yes" : "no", r.templates, r.match_ms, r.step_ms,
                    r.step_ms > 0 ? 1000 / r.step_ms : 0, r.step_cpu_ms > 0 ? 1000 / r.step_cpu_ms : 0,
                    r.step_thread_ms > 0 ? 1000 / r.step_thread_ms : 0,
                    r.unknown_p90, r.unknown_first, r.unknown_cpu_p90, r.load_ms, r.rss_mb, r.believed,
                    r.worker ? "yes" : "no", first_sightings(r).c_str());
        std::fflush(stdout);
        std::fprintf(stderr, "  %zu models, prune %d, worker %d: %.1f ms/step\n", row.models, p, w, row.step_ms);
        }
      }
      std::filesystem::remove_all(lib);
    }
    rusage ru{};
    getrusage(RUSAGE_SELF, &ru);
    std::printf("peak RSS of the process: %.0f MB\n", static_cast<double>(ru.ru_maxrss) / 1024.0);
  }
  if (!tmp.empty()) std::filesystem::remove_all(tmp);
  return rc;
}
