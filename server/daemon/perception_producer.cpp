#include "perception_producer.h"

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <spdlog/spdlog.h>
#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>
#include <unistd.h>

#include <opencv2/core/utility.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <deque>
#include <mutex>
#include <optional>
#include <sstream>

#include "commit_log.h"
#include "scenekb/perception/sources.h"
#include "scenekb/prolog/runtime.h"

namespace scenekb::daemon {

namespace {
using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// Sets the calling thread's nice value (Linux: per thread).
void SetThreadNice(int nice, const char* what) {
  if (nice == 0) return;
  if (setpriority(PRIO_PROCESS, static_cast<id_t>(gettid()), nice) != 0) {
    spdlog::info("perception: cannot set the {} thread's priority to nice {} ({}); it runs at "
                 "the daemon's priority",
                 what, nice, std::strerror(errno));
  }
}
// The CPUs this thread may run on, ascending.
std::vector<int> AllowedCpus() {
  std::vector<int> out;
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof set, &set) != 0) return out;
  for (int c = 0; c < CPU_SETSIZE; ++c) {
    if (CPU_ISSET(c, &set)) out.push_back(c);
  }
  return out;
}

// Places the calling thread on `cpus` (Linux: per thread; threads it starts
// later inherit it). False, logged, when the kernel refuses.
bool SetThreadCpus(const std::vector<int>& cpus, const char* what) {
  cpu_set_t set;
  CPU_ZERO(&set);
  for (int c : cpus) CPU_SET(c, &set);
  if (sched_setaffinity(0, sizeof set, &set) != 0) {
    spdlog::info("perception: cannot place the {} thread on CPUs {} ({}); it runs on any",
                 what, fmt::join(cpus, ","), std::strerror(errno));
    return false;
  }
  return true;
}
}  // namespace

Result<std::vector<int>> PerceptionCpus(const std::string& spec, const std::vector<int>& allowed) {
  if (spec == "all") return std::vector<int>{};
  if (spec == "auto") {
    if (allowed.size() < 2) return std::vector<int>{};
    return std::vector<int>(allowed.begin() + 1, allowed.end());
  }
  std::vector<int> out;
  std::stringstream ss(spec);
  std::string part;
  auto bad = [&](const std::string& why) {
    return Status::InvalidArgument(
        fmt::format("--perception-cpus {}: {} (expected auto, all or a list like 1,2-3)", spec,
                    why));
  };
  while (std::getline(ss, part, ',')) {
    int lo = 0, hi = 0;
    char dash = 0, extra = 0;
    const int n = std::sscanf(part.c_str(), "%d%c%d%c", &lo, &dash, &hi, &extra);
    if (n == 1) {
      hi = lo;
    } else if (n != 3 || dash != '-') {
      return bad("'" + part + "' is not a CPU number or range");
    }
    if (lo < 0 || hi < lo) return bad("'" + part + "' is not a CPU number or range");
    for (int c = lo; c <= hi; ++c) {
      if (!std::binary_search(allowed.begin(), allowed.end(), c)) {
        return bad(fmt::format("CPU {} is not one the daemon may use ({})", c,
                               fmt::join(allowed, ",")));
      }
      if (std::find(out.begin(), out.end(), c) == out.end()) out.push_back(c);
    }
  }
  if (out.empty()) return bad("no CPU");
  std::sort(out.begin(), out.end());
  return out;
}

// A frame (or the Status of a bad one) from the reader; `end` after the last.
struct PerceptionProducer::Read {
  Result<perception::Frame> frame = Status::EndOfStream();
  bool end = false;
  double read_ms = 0;  // time the reader spent on it (decoding, conversion)
};

// Bounded hand-off from the reader thread to the perception thread.
class PerceptionProducer::ReadQueue {
 public:
  ReadQueue(size_t capacity, bool drop_oldest) : capacity_(capacity), drop_oldest_(drop_oldest) {}

  // Waits while full (replays), or drops the oldest frame (live cameras).
  // False when the consumer has gone.
  bool Push(Read item, const std::atomic<bool>* stop) {
    std::unique_lock lock(mu_);
    if (drop_oldest_ && !item.end) {
      while (items_.size() >= capacity_ && !items_.front().end) {
        items_.pop_front();
        ++dropped_;
      }
    } else {
      while (items_.size() >= capacity_ && !closed_ && !stop->load()) {
        cv_.wait_for(lock, std::chrono::milliseconds(50));
      }
    }
    if (closed_ || stop->load()) return false;
    items_.push_back(std::move(item));
    cv_.notify_all();
    return true;
  }
  // The next item; nullopt when *stop became true.
  std::optional<Read> Pop(const std::atomic<bool>* stop) {
    std::unique_lock lock(mu_);
    while (items_.empty() && !stop->load()) cv_.wait_for(lock, std::chrono::milliseconds(50));
    if (items_.empty()) return std::nullopt;
    Read item = std::move(items_.front());
    items_.pop_front();
    cv_.notify_all();
    return item;
  }
  void Close() {
    std::lock_guard lock(mu_);
    closed_ = true;
    cv_.notify_all();
  }
  size_t dropped() {
    std::lock_guard lock(mu_);
    return dropped_;
  }

 private:
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Read> items_;
  const size_t capacity_;
  const bool drop_oldest_;
  bool closed_ = false;
  size_t dropped_ = 0;
};

Result<std::unique_ptr<PerceptionProducer>> PerceptionProducer::Create(PerceptionOptions options) {
  auto cpus = PerceptionCpus(options.cpus, AllowedCpus());
  if (!cpus.ok()) return cpus.status();
  auto source = perception::OpenSource(options.source, options.source_options);
  if (!source.ok()) return source.status();
  {
    const std::optional<size_t> frames = source.value()->size();
    const bool still = options.still == "on" ||
                       (options.still == "auto" && frames == std::optional<size_t>(1) && !options.loop);
    options.pipeline.unknown_worker = !options.sync_learning && !frames.has_value() && !still;
  }
  auto pipeline = perception::Pipeline::Create(options.pipeline);
  if (!pipeline.ok()) return pipeline.status();
  if (options.pipeline.unknown_worker && options.pipeline.learn_unknown)
    spdlog::info("unknown objects are reasoned about and learned beside the pipeline (--sync-learning: in the step)");
  for (const auto& e : pipeline.value()->load_errors()) {
    spdlog::warn("model library: {}", e.ToString());
  }
  spdlog::info("source {}; {} models", source.value()->Describe(),
               pipeline.value()->library().size());
  auto producer = std::unique_ptr<PerceptionProducer>(new PerceptionProducer(
      std::move(options), std::move(source).value(), std::move(pipeline).value()));
  producer->cpus_ = std::move(cpus).value();
  return producer;
}

PerceptionProducer::PerceptionProducer(PerceptionOptions options,
                                       std::unique_ptr<perception::FrameSource> source,
                                       std::unique_ptr<perception::Pipeline> pipeline)
    : options_(std::move(options)), source_(std::move(source)), pipeline_(std::move(pipeline)) {}

Status PerceptionProducer::Start(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) {
  thread_ = std::thread([this, kb, stop] { Run(kb, stop); });
  return Status::Ok();
}

bool PerceptionProducer::still() const {
  if (options_.still == "on") return true;
  if (options_.still == "off") return false;
  return source_->size() == std::optional<size_t>(1) && !options_.loop;
}

void PerceptionProducer::ReadFrames(ReadQueue* queue, const std::atomic<bool>* stop) {
  pthread_setname_np(pthread_self(), "sk-reader");
  SetThreadNice(options_.nice, "frame reader");
  size_t pass_frames = 0;
  while (!stop->load()) {
    const auto t0 = Clock::now();
    Read item;
    item.frame = source_->Next();
    item.read_ms = MsSince(t0);
    if (!item.frame.ok() && item.frame.status().IsEndOfStream()) {
      if (!options_.loop || pass_frames == 0) break;
      auto reopened = perception::OpenSource(options_.source, options_.source_options);
      if (!reopened.ok()) {
        spdlog::error("perception: cannot reopen {}: {}", options_.source,
                      reopened.status().ToString());
        break;
      }
      source_ = std::move(reopened).value();
      pass_frames = 0;
      continue;
    }
    if (item.frame.ok()) ++pass_frames;
    if (!queue->Push(std::move(item), stop)) return;
  }
  Read end;
  end.end = true;
  queue->Push(std::move(end), stop);
}

void PerceptionProducer::Run(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) {
  pthread_setname_np(pthread_self(), "sk-perception");
  SetThreadNice(options_.nice, "perception");
  if (!cpus_.empty() && SetThreadCpus(cpus_, "perception")) {
    cv::setNumThreads(static_cast<int>(cpus_.size()));
    spdlog::info("perception runs on CPU{} {}", cpus_.size() == 1 ? "" : "s",
                 fmt::join(cpus_, ","));
  }
  prolog::ThreadEngine engine;
  if (!engine.ok()) {
    spdlog::error("perception: {}", engine.status().ToString());
    return;
  }
  const auto t_start = Clock::now();
  auto t_last_progress = t_start;
  int64_t step = kb->now() + 1;  // continue the journal's step numbering
  size_t frames = 0, bad = 0;
  double perception_ms = 0, commit_ms = 0;
  std::optional<size_t> total = source_->size();

  const bool live = !total.has_value();
  const bool still_mode = still();
  size_t still_repeats = 0;  // views beyond the first of still frames
  if (still_mode) {
    spdlog::info(
        "perception: still mode{}: each frame is observed again (same frame, next step) until "
        "no confidence changes under Formula 2 and no fact changes (at most {} views)",
        options_.still == "auto" ? " (a source of one frame)" : "",
        std::max(1, options_.max_still_views));
  }
  ReadQueue queue(static_cast<size_t>(std::max(1, options_.read_ahead)), live);
  std::thread reader([this, &queue, stop] { ReadFrames(&queue, stop); });
  double read_ms = 0;
  CommitErrorLog commit_errors("perception");

  while (!stop->load()) {
    if (options_.rate_hz > 0) {
      auto due = t_start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(
                               static_cast<double>(frames + bad) / options_.rate_hz));
      while (!stop->load() && Clock::now() < due) {
        std::this_thread::sleep_for(
            std::min<Clock::duration>(due - Clock::now(), std::chrono::milliseconds(50)));
      }
      if (stop->load()) break;
    }
    std::optional<Read> read = queue.Pop(stop);
    if (!read || read->end) break;
    read_ms += read->read_ms;
    Result<perception::Frame>& frame = read->frame;
    if (!frame.ok()) {
      ++bad;
      spdlog::warn("perception: frame skipped: {}", frame.status().ToString());
      continue;
    }
    // One view (still mode: several views of the same frame, until settled).
    const int max_views = still_mode ? std::max(1, options_.max_still_views) : 1;
    int views = 0;
    bool settled = false;
    double stamp_s = 0;
    while (views < max_views && !stop->load()) {
      auto t0 = Clock::now();
      auto result = pipeline_->Process(frame.value(), step);
      perception_ms += MsSince(t0);
      if (!result.ok()) {
        spdlog::warn("perception: {}", result.status().ToString());
        break;
      }
      for (const auto& name : result->learned) spdlog::info("learned a model: {}", name);
      for (const auto& name : result->grown) spdlog::info("learned model {}: more views", name);
      // Replays keep the recording's stamps (0 is a valid first stamp); a live
      // camera without stamps gets the time since start.
      if (views == 0) {
        stamp_s = (frame->stamp_ns > 0 || total)
                      ? static_cast<double>(frame->stamp_ns) * 1e-9
                      : std::chrono::duration<double>(Clock::now() - t_start).count();
      }
      auto t1 = Clock::now();
      auto diff = kb->Commit(step, stamp_s, result->facts);
      commit_ms += MsSince(t1);
      if (!diff.ok()) {
        commit_errors.Failed(step, diff.status().ToString());
        break;
      }
      commit_errors.Committed(step);
      if (options_.live_frames) options_.live_frames->Offer(frame.value(), *result, pipeline_->world());
      ++step;
      ++views;
      if (views > 1) ++still_repeats;
      if (!still_mode) break;
      // Settled: Formula 2 moved no confidence and no fact changed.
      const auto& objects = pipeline_->world().objects();
      const bool confidences_still =
          pipeline_->world().last_stats().deleted == 0 &&
          std::all_of(objects.begin(), objects.end(),
                      [](const perception::TrackedObject& o) { return o.last_delta == 0; });
      if (views > 1 && confidences_still && diff->added.empty() && diff->removed.empty()) {
        settled = true;
        break;
      }
    }
    if (views == 0) {
      ++bad;
      continue;
    }
    if (still_mode) {
      spdlog::info(
          "perception: frame {} is a still capture: observed {} time{} ({}), {} objects "
          "believed, {} tracked",
          frames + 1, views, views == 1 ? "" : "s",
          settled ? "until the confidences settled under Formula 2"
                  : fmt::format("stopped at --max-still-views {} before the confidences settled",
                                max_views),
          pipeline_->world().Believed().size(), pipeline_->world().objects().size());
    }
    ++frames;
    if (options_.progress && Clock::now() - t_last_progress > std::chrono::seconds(1)) {
      t_last_progress = Clock::now();
      double secs = std::chrono::duration<double>(t_last_progress - t_start).count();
      std::fprintf(stderr, "\rframe %zu%s, %.1f frames/s, %zu objects believed   ", frames,
                   total ? ("/" + std::to_string(*total)).c_str() : "",
                   static_cast<double>(frames) / secs, pipeline_->world().Believed().size());
      std::fflush(stderr);
    }
  }
  queue.Close();
  reader.join();
  if (options_.progress && frames > 0) std::fprintf(stderr, "\n");
  // Objects tracked but below the belief threshold are not in the KB yet:
  // say how many frames that takes, so a short replay is not a mystery.
  const perception::WorldModelConfig& wc = pipeline_->world().config();
  const size_t believed = pipeline_->world().Believed().size();
  const size_t pending = pipeline_->world().objects().size() - believed;
  std::string pending_text;
  if (pending > 0) {
    pending_text = fmt::format(
        ", {} seen but not yet believed (an object is believed at confidence {:.2g}: {} frames "
        "seen by segmentation alone, 1 when a model and its colors match)",
        pending, wc.belief_threshold,
        wc.weight_segmentation > 0
            ? static_cast<int>(std::ceil(wc.belief_threshold / wc.weight_segmentation - 1e-9))
            : 0);
  }
  double secs = std::chrono::duration<double>(Clock::now() - t_start).count();
  spdlog::info(
      "perception on {}: {} frames committed{}, {} skipped, {:.1f} frames/s "
      "({:.1f} ms perception + {:.2f} ms KB commit per view; frames read ahead, {:.1f} ms "
      "each{}), {} objects believed{}, {} models",
      options_.source, frames,
      still_repeats ? fmt::format(" (+{} repeated views of still frames)", still_repeats)
                    : std::string(),
      bad, secs > 0 ? static_cast<double>(frames) / secs : 0.0,
      frames ? perception_ms / static_cast<double>(frames + still_repeats) : 0.0,
      frames ? commit_ms / static_cast<double>(frames + still_repeats) : 0.0,
      frames + bad ? read_ms / static_cast<double>(frames + bad) : 0.0,
      queue.dropped() ? fmt::format(", {} dropped as perception fell behind", queue.dropped())
                      : std::string(),
      believed, pending_text, pipeline_->library().size());
}

}  // namespace scenekb::daemon
