// Internal helpers for calling SWI-Prolog through its C API (not installed).
//
// Thread-safety: every function here must be called by a thread that has a
// Prolog engine (see EnsureEngine); term_t/qid_t/fid_t values are only valid
// in the engine that made them.
#pragma once

#include <SWI-Prolog.h>

#include <string>

#include "scenekb/status.h"

namespace scenekb::prolog {

// Makes sure the calling thread has a Prolog engine for as long as the
// thread lives: the first use on a thread without one attaches an engine
// that is kept (thread_local) and destroyed at thread exit, so repeated
// calls from the same thread do not pay for engine creation.
class EnsureEngine {
 public:
  EnsureEngine();
  bool ok() const { return status_.ok(); }
  const Status& status() const { return status_; }

 private:
  Status status_;
};

// RAII foreign frame: term refs created inside are released on scope exit.
class FrameGuard {
 public:
  FrameGuard() : fid_(PL_open_foreign_frame()) {}
  ~FrameGuard() { PL_discard_foreign_frame(fid_); }
  FrameGuard(const FrameGuard&) = delete;
  FrameGuard& operator=(const FrameGuard&) = delete;

 private:
  fid_t fid_;
};

// Human-readable message of a Prolog exception term (scene:'$error_string'/2).
std::string ExceptionString(term_t ex);

// Calls Module:Name (arity 0), catching exceptions into a Status.
Status CallPrologGoal(const char* module, const char* name);

}  // namespace scenekb::prolog
