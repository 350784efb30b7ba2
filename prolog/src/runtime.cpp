#include "scenekb/prolog/runtime.h"

#include <SWI-Prolog.h>

#include <algorithm>
#include <clocale>
#include <csignal>
#include <cstdlib>
#include <initializer_list>
#include <mutex>

#include "history_read.h"

namespace scenekb::prolog {

namespace {

std::once_flag g_once;
Status g_status = Status::Internal("runtime not initialised");
bool g_initialized = false;
size_t g_stack_limit = 0;

// Loads a file with Prolog's consult/1, catching errors into a Status.
Status ConsultFile(const std::string& path) {
  fid_t fid = PL_open_foreign_frame();
  term_t a = PL_new_term_ref();
  PL_put_atom_chars(a, path.c_str());
  predicate_t consult = PL_predicate("consult", 1, "user");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, consult, a);
  int rc = PL_next_solution(q);
  Status st;
  if (!rc) {
    term_t ex = PL_exception(q);
    char* msg = nullptr;
    if (ex && PL_get_chars(ex, &msg, CVT_WRITEQ | BUF_STACK | REP_UTF8)) {
      st = Status::InvalidArgument("loading " + path + ": " + msg);
    } else {
      st = Status::InvalidArgument("loading " + path + " failed");
    }
  }
  PL_cut_query(q);
  PL_discard_foreign_frame(fid);
  return st;
}

// A Prolog thread-exit hook (PL_thread_at_exit): no alternate signal stack.
void UninstallSignalStack(void*) {
  stack_t off{};
  off.ss_flags = SS_DISABLE;
  sigaltstack(&off, nullptr);
}

// The host's signal dispositions, saved before PL_initialise installs
// Prolog's. Prolog keeps SIGSEGV (its C-stack guard, which needs SA_ONSTACK
// on the engine's alternate stack) and SIGUSR2 (the alert signal
// thread_signal/2 sends to wake a blocked engine: the default action of
// SIGUSR2 would end the process); SIGINT, SIGTERM, SIGHUP, SIGPIPE, ...
// stay the host's, as with --signals=false.
class HostSignals {
 public:
  HostSignals() {
    for (int s = 1; s < kCount; ++s) saved_[s] = sigaction(s, nullptr, &old_[s]) == 0;
  }
  void RestoreAllBut(std::initializer_list<int> keep) {
    for (int s = 1; s < kCount; ++s) {
      if (!saved_[s] || std::find(keep.begin(), keep.end(), s) != keep.end()) continue;
      struct sigaction now {};
      if (sigaction(s, nullptr, &now) != 0) continue;
      if (now.sa_handler != old_[s].sa_handler) sigaction(s, &old_[s], nullptr);
    }
  }

 private:
  static constexpr int kCount = 65;  // 1..SIGRTMAX on Linux
  struct sigaction old_[kCount] {};
  bool saved_[kCount] = {};
};

}  // namespace

std::string Runtime::PrologDir() {
  if (const char* env = std::getenv("SCENEKB_PROLOG_DIR"); env && *env) return env;
  return SCENEKB_PROLOG_SOURCE_DIR;
}

Status Runtime::Initialize(const Options& options) {
  std::call_once(g_once, [&] {
    if (PL_is_initialised(nullptr, nullptr)) {
      g_initialized = true;
      g_status = Status::Ok();
    } else {
      // Signals on, so that SWI-Prolog installs its SIGSEGV handler: on the
      // engine's alternate signal stack it turns a C-stack overflow (a term
      // nested 50,000 deep read from a query or written by term_string/2)
      // into resource_error(c_stack) instead of killing the process. Every
      // other signal is given back to the host right after (see below).
      std::vector<std::string> args = {options.program_name, "--no-tty", "-q", "--no-packs"};
      if (options.stack_limit_bytes) {
        args.push_back("--stack-limit=" + std::to_string(options.stack_limit_bytes / 1024) + "k");
      }
      for (const auto& a : options.extra_args) args.push_back(a);
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      // PL_initialise may set LC_NUMERIC from the environment; the host
      // (and our number formatting) needs "C".
      HostSignals host;
      bool initialised = PL_initialise(static_cast<int>(args.size()), argv.data());
      host.RestoreAllBut({SIGSEGV, SIGUSR2});
      std::setlocale(LC_NUMERIC, "C");
      if (!initialised) {
        g_status = Status::Internal("PL_initialise failed");
        return;
      }
      // Every engine, also of threads Prolog creates itself (thread_create/3,
      // a stock library(mqi) server started inside the daemon), frees the
      // alternate signal stack it installed without uninstalling it:
      // uninstall it as the engine goes (ThreadEngine then puts back the
      // thread's own).
      PL_thread_at_exit(&UninstallSignalStack, nullptr, TRUE);
      g_initialized = true;
    }
    g_stack_limit = options.stack_limit_bytes;
    // Before scene.pl, which declares them sandbox-safe.
    RegisterHistoryReadPredicates();
    g_status = ConsultFile(PrologDir() + "/scene.pl");
  });
  return g_status;
}

bool Runtime::IsInitialized() { return g_initialized; }

ThreadEngine::ThreadEngine(size_t stack_limit_bytes) {
  if (!Runtime::IsInitialized()) {
    status_ = Status::Internal("Prolog runtime not initialised");
    return;
  }
  if (PL_thread_self() > 0) return;  // this thread already has an engine
  // The engine installs its own alternate signal stack and frees it when
  // destroyed without uninstalling it; a signal delivered on this thread
  // afterwards would be written into freed heap memory (seen as glibc's
  // "unaligned tcache chunk" abort when an admin engine's thread exited, and
  // as ASan failing to unmap the thread's signal stack). Put back the one
  // this thread had.
  if (sigaltstack(nullptr, &saved_altstack_) != 0) saved_altstack_.ss_flags = SS_DISABLE;
  PL_thread_attr_t attr{};
  size_t limit = stack_limit_bytes ? stack_limit_bytes : g_stack_limit;
  attr.stack_limit = limit;
  if (PL_thread_attach_engine(&attr) < 0) {
    status_ = Status::ResourceExhausted("cannot attach a Prolog engine to this thread");
    return;
  }
  attached_ = true;
}

ThreadEngine::~ThreadEngine() {
  if (!attached_) return;
  PL_thread_destroy_engine();
  if (saved_altstack_.ss_flags & SS_DISABLE) saved_altstack_.ss_sp = nullptr;
  sigaltstack(&saved_altstack_, nullptr);
}

}  // namespace scenekb::prolog
