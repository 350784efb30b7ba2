// CommitErrorLog: logs the KB's commit errors without flooding the log. A
// store that keeps failing (a full disk, a lost database) rejects every
// step: the first error is logged at once, then, at most every `period`,
// one line with the count since and the last error, and one line when
// commits succeed again.
//
// Thread-safety: one per producer thread.
#pragma once

#include <spdlog/spdlog.h>

#include <chrono>
#include <cstdint>
#include <string>

namespace scenekb::daemon {

class CommitErrorLog {
 public:
  using Clock = std::chrono::steady_clock;
  explicit CommitErrorLog(std::string what, Clock::duration period = std::chrono::seconds(10))
      : what_(std::move(what)), period_(period) {}

  // A rejected step; `now` for tests.
  void Failed(int64_t step, const std::string& error, Clock::time_point now = Clock::now()) {
    ++total_;
    if (in_run_++ == 0) {
      spdlog::error("{}: step rejected: {} (step {}; until commits resume, one line every {:.0f} s)",
                    what_, error, step, std::chrono::duration<double>(period_).count());
      last_log_ = now;
      pending_ = 0;
      return;
    }
    ++pending_;
    if (now - last_log_ >= period_) {
      spdlog::error("{}: {} more steps rejected in {:.0f} s (last: step {}: {})", what_, pending_,
                    std::chrono::duration<double>(now - last_log_).count(), step, error);
      last_log_ = now;
      pending_ = 0;
    }
  }
  // A committed step: ends a run of errors.
  void Committed(int64_t step) {
    if (in_run_ == 0) return;
    spdlog::info("{}: commits resume at step {} after {} rejected steps", what_, step, in_run_);
    pending_ = in_run_ = 0;
  }
  int64_t total() const { return total_; }

 private:
  std::string what_;
  Clock::duration period_;
  Clock::time_point last_log_{};
  int64_t pending_ = 0;  // rejected since the last line
  int64_t in_run_ = 0;   // rejected since the last commit
  int64_t total_ = 0;
};

}  // namespace scenekb::daemon
