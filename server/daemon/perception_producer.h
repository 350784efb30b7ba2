// PerceptionProducer (--source SPEC): runs the perception pipeline on the
// frames of a source (tum:, pcd:, pair:, openni2, render:) in its own
// thread and commits each step's believed facts to the KB, so clients see
// the scene live. A bad frame is logged and skipped; the source goes on.
// When the source ends the producer stops (or starts again with --loop) and
// the daemon keeps serving.
//
// Frames are read (decoded, converted) by a reader thread one or two frames
// ahead of the pipeline, so decoding a replay's PNGs overlaps the previous
// frame's perception. A replay (a source with a known size) loses no frame:
// the reader waits when it is read_ahead frames ahead. A live camera keeps
// only the newest frames: when perception is slower than the camera the
// oldest waiting frame is dropped (counted in the summary), so beliefs follow
// the scene instead of lagging further behind.
//
// Still captures (--still): one frame is one observation, and Formula 2
// believes a segment-only object after three (DESIGN.md step 4), so a
// single capture would end with nothing believed. In still mode each frame
// is taken as a view of a static scene and observed again — the same frame,
// the next step, the same stamp — until its beliefs settle: no tracked
// object's confidence changed (every Δ of Formula 2 is 0: each object has
// reached confidence 1 or was deleted) and the KB commit changed no fact, or
// max_still_views views were taken. Every view is committed, so the KB
// history shows the settling; the log says how many views each frame took
// and whether it settled. "auto" (the default) is still mode for a source
// of exactly one frame (pcd:FILE, pair:RGB,DEPTH): a single capture then
// ends with its objects and relations believed. With several frames in
// still mode (pcd:DIR of separate captures) the frames settle in turn, and
// the objects of a capture that the next one does not show decay by
// Formula 2's miss penalty while in view.
#pragma once

#include <atomic>
#include <string>
#include <thread>
#include <vector>

#include "belief_producer.h"
#include "live_frames.h"
#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/pipeline.h"

namespace scenekb::daemon {

struct PerceptionOptions {
  std::string source;                      // OpenSource spec
  perception::SourceOptions source_options;
  perception::PipelineConfig pipeline;
  double rate_hz = 0;   // frames/s pacing of replays (0 = as fast as possible)
  bool loop = false;    // replay the source again when it ends
  bool progress = true; // a progress line (frame k/N, frames/s, objects) each second
  int read_ahead = 2;   // frames decoded ahead of the pipeline (>= 1)
  // Scheduling priority (nice) of the perception and reader threads. Below 0
  // perception keeps its frame rate when clients keep the cores busy: the
  // scheduler still runs a query's short bursts promptly (a thread that
  // slept gets the CPU when it wakes), but the long-running pipeline gets
  // most of the CPU time. Needs CAP_SYS_NICE below 0; without it the threads
  // stay at the daemon's priority (logged once).
  int nice = -5;
  // CPUs the perception thread runs on, and the frame reader and OpenCV
  // workers it starts: "auto" = every CPU the daemon may use but the first,
  // when it may use two or more (the first is left to the server, so a query
  // never waits for a CPU that perception holds); "all" = no placement; or a
  // list "1", "1-3", "1,3". OpenCV gets as many worker threads as perception
  // has CPUs. Measured on 2 CPUs, 8 clients, 30 Hz: query p99 ~0.35 ms
  // placed against 3-4 ms with "all" (perception's bursts on both CPUs).
  std::string cpus = "auto";
  // --http: each committed step is offered here (a cheap copy, only while a
  // page looks; encoded in LiveFrames' own thread). nullptr = none.
  LiveFrames* live_frames = nullptr;
  // Still mode (see the file comment): "auto" (for a source of one frame),
  // "on" or "off".
  std::string still = "auto";
  // Unknown objects' reasoning and learning inside the perception step
  // (deterministic) even for a live source; by default a live source that is
  // not still runs them beside the pipeline (PipelineConfig::unknown_worker)
  // so a new object never stalls a step, and replays run them in-step.
  bool sync_learning = false;
  int max_still_views = 20;  // views of one still frame at most (>= 1)
};

// The CPU set of a --perception-cpus spec, given the CPUs the daemon may use
// (ascending). Empty = no placement ("all", or "auto" with one CPU). An
// error for a bad spec or CPUs the daemon may not use.
Result<std::vector<int>> PerceptionCpus(const std::string& spec, const std::vector<int>& allowed);

class PerceptionProducer : public BeliefProducer {
 public:
  // Opens the source and creates the pipeline (model library loaded) so
  // configuration errors show at start-up, before serving.
  static Result<std::unique_ptr<PerceptionProducer>> Create(PerceptionOptions options);
  ~PerceptionProducer() override { Join(); }

  std::string name() const override { return "perception on " + options_.source; }
  Status Start(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) override;
  void Join() override {
    if (thread_.joinable()) thread_.join();
  }

 private:
  PerceptionProducer(PerceptionOptions options, std::unique_ptr<perception::FrameSource> source,
                     std::unique_ptr<perception::Pipeline> pipeline);
  struct Read;  // one item from the reader thread
  class ReadQueue;
  void Run(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop);
  void ReadFrames(ReadQueue* queue, const std::atomic<bool>* stop);
  bool still() const;

  PerceptionOptions options_;
  std::unique_ptr<perception::FrameSource> source_;
  std::unique_ptr<perception::Pipeline> pipeline_;
  std::thread thread_;
  std::vector<int> cpus_;  // where perception runs (empty = anywhere)
};

}  // namespace scenekb::daemon
