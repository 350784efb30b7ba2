// LiveFrames: the frames of the live view (scenekbd --http with --source).
// The perception thread offers each step's color frame, segments and
// believed objects (Offer: only while a page looks and at most 10 times a
// second, and then only a copy of the color image and reference-counted
// masks); the encoder thread finds each segment's outline, matches segments
// to believed objects, JPEG-encodes the frame (cv::imencode) and publishes
// it to the server. When the encoder is busy the newest offer replaces the
// waiting one, so perception never waits for it.
//
// Thread-safety: Offer from one (the perception) thread; the rest from the
// thread that owns the object.
#pragma once

#include <chrono>
#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/world/world_model.h"

namespace scenekb::daemon {

class LiveFrames {
 public:
  using Wanted = std::function<bool()>;              // any thread
  using Publish = std::function<void(std::string)>;  // encoder thread
  LiveFrames(Wanted wanted, Publish publish);
  ~LiveFrames();  // stops and joins the encoder
  LiveFrames(const LiveFrames&) = delete;
  LiveFrames& operator=(const LiveFrames&) = delete;

  // Perception thread, after the step's commit.
  void Offer(const perception::Frame& frame, const perception::StepResult& result,
             const perception::WorldModel& world);

  struct Snapshot;

 private:
  void Run();
  // The frame message: overlay JSON length (4 bytes, big-endian), the
  // overlay JSON, the JPEG.
  static std::string Encode(const Snapshot& snap);

  Wanted wanted_;
  Publish publish_;
  std::mutex mu_;
  std::condition_variable cv_;
  // Perception thread: when the last offer was taken (at most one per 100 ms,
  // whether or not the previous one has been published yet).
  std::chrono::steady_clock::time_point last_offer_{};
  std::unique_ptr<Snapshot> waiting_;  // guarded by mu_
  bool stop_ = false;                  // guarded by mu_
  std::thread thread_;
};

}  // namespace scenekb::daemon
