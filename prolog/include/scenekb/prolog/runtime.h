// The embedded SWI-Prolog runtime: initialised once per process, shared by
// the KB, the server's engine pool and tests.
//
// Thread-safety: Initialize() may be called from any thread, any number of
// times (the first call wins; later calls return its status). Every thread
// other than the one that called Initialize() must hold a ThreadEngine while
// it calls into Prolog. No SWI-Prolog type appears in this header.
#pragma once

#include <signal.h>

#include <cstddef>
#include <string>
#include <vector>

#include "scenekb/status.h"

namespace scenekb::prolog {

class Runtime {
 public:
  struct Options {
    std::string program_name = "scenekb";
    // Default stack limit of every engine (bytes); 0 keeps SWI's default.
    size_t stack_limit_bytes = size_t{1} << 30;
    // Extra command-line style flags passed to PL_initialise.
    std::vector<std::string> extra_args;
  };

  // Initialises SWI-Prolog with its signal handling, then gives every
  // signal but SIGSEGV (Prolog's C-stack guard: a C-stack overflow becomes
  // resource_error(c_stack)) and SIGUSR2 (its thread alert) back to the
  // host's handlers; no init file, LC_NUMERIC restored to "C", and loads
  // prolog/scene.pl (module scene). Fails with a Status when the runtime or
  // scene.pl cannot be loaded.
  static Status Initialize(const Options& options);
  static Status Initialize() { return Initialize(Options{}); }
  static bool IsInitialized();

  // Directory holding scene.pl: $SCENEKB_PROLOG_DIR, else the source tree's
  // prolog/ folder this library was built from.
  static std::string PrologDir();
};

// RAII: makes sure the calling thread has a Prolog engine. If the thread has
// none it creates and attaches one (and destroys it on destruction); if the
// thread already has one (e.g. the initialising thread) this is a no-op.
// Not copyable; use from one thread only.
class ThreadEngine {
 public:
  // stack_limit_bytes = 0 uses Runtime::Options::stack_limit_bytes.
  explicit ThreadEngine(size_t stack_limit_bytes = 0);
  ~ThreadEngine();
  ThreadEngine(const ThreadEngine&) = delete;
  ThreadEngine& operator=(const ThreadEngine&) = delete;

  const Status& status() const { return status_; }
  bool ok() const { return status_.ok(); }

 private:
  bool attached_ = false;
  Status status_;
  stack_t saved_altstack_{};  // the thread's signal stack before the engine's
};

}  // namespace scenekb::prolog
