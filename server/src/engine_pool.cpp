#include "engine_pool.h"

#include <SWI-Prolog.h>
#include <SWI-Stream.h>
#include <spdlog/spdlog.h>

#include <pthread.h>
#include <signal.h>
#include <sys/resource.h>
#include <unistd.h>

#include <malloc.h>

#include <algorithm>
#include <cstring>

#include "scenekb/prolog/knowledge_base.h"
#include "scenekb/prolog/runtime.h"
#include "scenekb/server/prolog_text.h"
#include "term_json.h"

namespace scenekb::server {

namespace {

const char kPrologSource[] =
#include "mqi_prolog.inc"
    ;

// The job the calling worker thread is running (set by Worker::RunJob).
thread_local Job* t_job = nullptr;
thread_local Worker* t_worker = nullptr;
thread_local Supervisor* t_supervisor = nullptr;
thread_local PolicyCache* t_cache = nullptr;
thread_local AnswerCache* t_answers = nullptr;
thread_local const ExecLimits* t_limits = nullptr;
thread_local std::shared_ptr<Job> t_job_ref;

const char* ReasonAtom(int reason) {
  switch (reason) {
    case kTimeLimit: return "time_limit_exceeded";
    case kAbort: return "cancel_goal";
    default: return "cancel_goal";
  }
}

void EmitEvent(JobEvent::Kind kind, std::string json, bool final) {
  if (!t_job || !t_job->sink || t_job->abandoned.load()) return;
  if (final && t_job->finished.exchange(true)) return;
  JobEvent ev;
  ev.kind = kind;
  ev.json = std::move(json);
  ev.final = final;
  t_job->sink(std::move(ev));
}

std::string ExceptionJson(const char* atom) {
  std::string json = "{\"args\":[";
  AppendJsonString(&json, atom, std::strlen(atom));
  json += "],\"functor\":\"exception\"}\n";
  return json;
}

const char kAtomSpaceJson[] =
    "{\"args\":[{\"args\":[\"atom_space\"],\"functor\":\"resource_error\"}],"
    "\"functor\":\"exception\"}\n";

// Encodes `t` or raises the Prolog error naming why it cannot be encoded.
bool EncodeOrRaise(term_t t, std::string* json) {
  size_t limit = t_limits ? t_limits->max_answer_bytes : (size_t{8} << 20);
  switch (TermToJson(t, json, limit)) {
    case JsonError::kNone:
      json->push_back('\n');
      return true;
    case JsonError::kTypeError:
      PL_type_error("json_term", t);
      return false;
    case JsonError::kDomainError:
      PL_domain_error("json_key_value", t);
      return false;
    case JsonError::kTooLarge:
      PL_resource_error("max_answer_bytes");
      return false;
    case JsonError::kTooDeep:
      PL_resource_error("json_nesting_depth");
      return false;
  }
  return false;
}

foreign_t PlEmit(term_t reply, term_t final) {
  if (!t_job) return FALSE;
  int fin = 0;
  if (!PL_get_bool_ex(final, &fin)) return FALSE;
  static const functor_t kException = PL_new_functor(PL_new_atom("exception"), 1);
  std::string json;
  if (fin && t_job->over_memory.load() && PL_is_functor(reply, kException)) {
    json = kAtomSpaceJson;
  } else if (fin && t_job->timed_out.load() && PL_is_functor(reply, kException)) {
    // Whatever the goal made of the time limit ('$aborted', a rethrow...).
    json = ExceptionJson("time_limit_exceeded");
  } else if (!EncodeOrRaise(reply, &json)) {
    return FALSE;
  }
  if (fin) t_job->final_sent = true;
  if (fin && t_job->cacheable && t_answers && t_job->kind == Job::Kind::kRun &&
      !PL_is_functor(reply, kException)) {
    t_answers->Insert(t_job->role, t_job->text, t_job->cache_gen, json);
  }
  EmitEvent(JobEvent::Kind::kResult, std::move(json), fin != 0);
  return TRUE;
}

// The running run/2 goal was proven pure (cacheable/1): its final reply may
// be cached for the generation read when the job started.
// Semidet: worth proving the running goal pure (cache on, KB quiet when
// the job started, not admin).
foreign_t PlCacheWanted() {
  return t_job && t_answers && t_answers->enabled() && t_job->cache_gen.quiet &&
         t_job->role != Role::kAdmin && t_job->kind == Job::Kind::kRun;
}

foreign_t PlCacheable() {
  if (t_job && t_job->cache_gen.quiet && t_job->role != Role::kAdmin) t_job->cacheable = true;
  return TRUE;
}

// answer_cache_stats(-Hits, -Misses, -Inserts) for tests and debugging.
foreign_t PlAnswerCacheStats(term_t hits, term_t misses, term_t inserts) {
  if (!t_answers) return FALSE;
  return PL_unify_uint64(hits, t_answers->hits()) && PL_unify_uint64(misses, t_answers->misses()) &&
         PL_unify_uint64(inserts, t_answers->inserts());
}

foreign_t PlAck() {
  EmitEvent(JobEvent::Kind::kAck, {}, false);
  return TRUE;
}

foreign_t PlAckError(term_t reply) {
  if (!t_job) return FALSE;
  std::string json;
  if (!EncodeOrRaise(reply, &json)) {
    PL_clear_exception();
    json = ExceptionJson("couldNotParseCommand");
  }
  t_job->final_sent = true;
  EmitEvent(JobEvent::Kind::kAckError, std::move(json), true);
  return TRUE;
}

foreign_t PlDeadline(term_t seconds) {
  double s;
  if (!PL_get_float_ex(seconds, &s)) return FALSE;
  if (s > 0 && t_supervisor && t_job_ref && t_worker) {
    t_worker->SetDeadline(t_job->id, s);
  }
  return TRUE;
}

// '$scenekb_policy_ok'(+SameGoal): the goal passed the policy; SameGoal is
// true if goal expansion left it unchanged (a variant).
foreign_t PlPolicyOk(term_t same_goal) {
  int same = 0;
  if (!PL_get_bool(same_goal, &same)) same = 0;
  if (t_job && t_cache) t_cache->Insert(t_job->role, t_job->text, same != 0);
  return TRUE;
}

foreign_t PlControl(term_t cmd) {
  if (!t_job) return FALSE;
  JobEvent ev;
  ev.kind = JobEvent::Kind::kControl;
  atom_t name;
  size_t arity;
  if (!PL_get_name_arity(cmd, &name, &arity)) return FALSE;
  ev.control = PL_atom_chars(name);
  if (arity == 1) {
    term_t a = PL_new_term_ref();
    (void)!PL_get_arg(1, cmd, a);
    double t;
    ev.control_timeout = PL_get_float(a, &t) ? t : -1;
  }
  t_job->final_sent = true;
  if (t_job->sink) t_job->sink(std::move(ev));
  return TRUE;
}

// SWI-Prolog leaves the host its signals but SIGSEGV/SIGUSR2, so a
// thread_signal/2 is only seen when the target next enters the VM: a goal
// blocked in sleep/1 or a read would not notice a cancel or time limit.
// After signalling, the supervisor also sends the worker this no-op OS
// signal (installed without SA_RESTART) so the blocking call returns EINTR
// and Prolog handles the pending signal at once.
int WakeSignal() {
  static int sig = [] {
    int s = SIGRTMIN + 4;
    struct sigaction sa {};
    sa.sa_handler = [](int) {};
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = 0;
    sigaction(s, &sa, nullptr);
    return s;
  }();
  return sig;
}

}  // namespace

const char* RoleName(Role role) {
  switch (role) {
    case Role::kRead: return "read";
    case Role::kWrite: return "write";
    case Role::kAdmin: return "admin";
  }
  return "read";
}

std::string InstallProlog() {
  static const char* kModule = "scenekb_mqi";
  PL_register_foreign_in_module(kModule, "$scenekb_emit", 2, reinterpret_cast<pl_function_t>(PlEmit), 0);
  PL_register_foreign_in_module(kModule, "$scenekb_ack", 0, reinterpret_cast<pl_function_t>(PlAck), 0);
  PL_register_foreign_in_module(kModule, "$scenekb_ack_error", 1, reinterpret_cast<pl_function_t>(PlAckError), 0);
  PL_register_foreign_in_module(kModule, "$scenekb_deadline", 1, reinterpret_cast<pl_function_t>(PlDeadline), 0);
  PL_register_foreign_in_module(kModule, "$scenekb_policy_ok", 1, reinterpret_cast<pl_function_t>(PlPolicyOk), 0);
  PL_register_foreign_in_module(kModule, "$scenekb_control", 1, reinterpret_cast<pl_function_t>(PlControl), 0);
  PL_register_foreign_in_module(kModule, "$scenekb_cacheable", 0, reinterpret_cast<pl_function_t>(PlCacheable), 0);
  PL_register_foreign_in_module(kModule, "$scenekb_cache_wanted", 0, reinterpret_cast<pl_function_t>(PlCacheWanted), 0);
  PL_register_foreign_in_module(kModule, "answer_cache_stats", 3,
                                reinterpret_cast<pl_function_t>(PlAnswerCacheStats), 0);

  Status st = LoadPrologText("scenekb_mqi", kPrologSource);
  return st.ok() ? std::string() : st.message();
}

bool SignalPrologThread(int tid, int reason) {
  fid_t fid = PL_open_foreign_frame();
  term_t av = PL_new_term_refs(2);
  term_t goal = PL_new_term_ref();
  bool ok = PL_put_integer(av, tid);
  // abort/0 from a signal does not unwind an attached engine here, so an
  // abort is throw('$aborted'): the same exception, which catch/3 cannot
  // swallow for good.
  term_t ex = PL_new_term_ref();
  ok = ok && PL_put_atom_chars(ex, reason == kAbort ? "$aborted" : ReasonAtom(reason)) &&
       PL_cons_functor(goal, PL_new_functor(PL_new_atom("throw"), 1), ex);
  term_t qualified = PL_new_term_ref();
  term_t user = PL_new_term_ref();
  ok = ok && PL_put_atom_chars(user, "user") &&
       PL_cons_functor(qualified, PL_new_functor(PL_new_atom(":"), 2), user, goal) &&
       PL_put_term(av + 1, qualified);
  if (ok) {
    static predicate_t signal = PL_predicate("thread_signal", 2, "system");
    ok = PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, signal, av);
  }
  PL_discard_foreign_frame(fid);
  return ok;
}

// ---------------------------------------------------------------- JobQueue

bool JobQueue::Push(std::shared_ptr<Job> job) {
  {
    std::lock_guard lock(mu_);
    if (closed_) return false;
    jobs_.push_back(std::move(job));
  }
  cv_.notify_one();
  return true;
}

std::shared_ptr<Job> JobQueue::Pop() {
  std::unique_lock lock(mu_);
  cv_.wait(lock, [&] { return closed_ || !jobs_.empty(); });
  if (jobs_.empty()) return nullptr;
  auto job = std::move(jobs_.front());
  jobs_.pop_front();
  return job;
}

void JobQueue::Close() {
  {
    std::lock_guard lock(mu_);
    closed_ = true;
  }
  cv_.notify_all();
}

// ------------------------------------------------------------- PolicyCache

namespace {
// The key of both caches: the role, then the exact command text.
std::string CacheKey(Role role, const std::string& text) {
  std::string key(1, static_cast<char>('0' + static_cast<int>(role)));
  key += text;
  return key;
}
}  // namespace

PolicyCache::Known PolicyCache::Find(Role role, const std::string& text) {
  std::lock_guard lock(mu_);
  auto it = ok_.find(CacheKey(role, text));
  if (it == ok_.end()) return kUnknown;
  return it->second ? kOkSameGoal : kOkExpand;
}

void PolicyCache::Insert(Role role, const std::string& text, bool same_goal) {
  std::lock_guard lock(mu_);
  if (ok_.size() > 4096) ok_.clear();
  ok_[CacheKey(role, text)] = same_goal;
}

void PolicyCache::Clear() {
  std::lock_guard lock(mu_);
  ok_.clear();
}

// ------------------------------------------------------------- AnswerCache

AnswerCache::Generation AnswerCache::Current() const {
  Generation g;
  // writes_running_ first: a write job increments it before writes_, so a
  // quiet result with an unchanged writes_ means none overlapped.
  int running = writes_running_.load();
  g.writes = writes_.load();
  g.kb = prolog::KbCommitSequence();
  g.quiet = running == 0 && (g.kb & 1) == 0;
  return g;
}

bool AnswerCache::Lookup(Role role, const std::string& text, std::string* json) {
  if (!enabled_ || role == Role::kAdmin) return false;
  Generation g = Current();
  if (!g.quiet) return false;
  std::lock_guard lock(mu_);
  if (!(gen_ == g)) {
    entries_.clear();
    bytes_ = 0;
    gen_ = g;
    ++misses_;
    return false;
  }
  auto it = entries_.find(CacheKey(role, text));
  if (it == entries_.end()) {
    ++misses_;
    return false;
  }
  *json = it->second;
  ++hits_;
  return true;
}

void AnswerCache::Insert(Role role, const std::string& text, const Generation& gen,
                         const std::string& json) {
  if (!enabled_ || role == Role::kAdmin || !gen.quiet || json.size() > kMaxReplyBytes) return;
  Generation now = Current();
  if (!now.quiet || !(now == gen)) return;  // the KB changed while it ran
  std::lock_guard lock(mu_);
  if (!(gen_ == gen)) {
    entries_.clear();
    bytes_ = 0;
    gen_ = gen;
  }
  if (entries_.size() >= kMaxEntries || bytes_ + json.size() > kMaxBytes) {
    entries_.clear();
    bytes_ = 0;
  }
  auto [it, added] = entries_.try_emplace(CacheKey(role, text), json);
  if (added) {
    bytes_ += json.size();
    ++inserts_;
  }
}

void AnswerCache::BeginWrite() {
  writes_running_.fetch_add(1);
  writes_.fetch_add(1);
}

void AnswerCache::EndWrite() {
  writes_.fetch_add(1);
  writes_running_.fetch_sub(1);
}

// ------------------------------------------------------------------ Worker

Worker::Worker(std::shared_ptr<JobQueue> queue, Supervisor* supervisor, PolicyCache* cache,
               AnswerCache* answers, const ExecLimits* limits, std::string alias)
    : queue_(std::move(queue)),
      supervisor_(supervisor),
      cache_(cache),
      answers_(answers),
      limits_(limits),
      alias_(std::move(alias)) {}

Worker::~Worker() {
  if (thread_.joinable()) {
    if (thread_.get_id() == std::this_thread::get_id()) {
      thread_.detach();
    } else {
      queue_->Close();
      thread_.join();
    }
  }
}

void Worker::Start() {
  WakeSignal();
  thread_ = std::thread([this] { Main(); });
}

void Worker::Join() {
  if (thread_.joinable()) thread_.join();
}

void Worker::SetDeadline(uint64_t job_id, double seconds) {
  std::lock_guard lock(mu_);
  if (running_job_ != job_id) return;
  deadline_ = std::chrono::steady_clock::now() +
              std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                  std::chrono::duration<double>(seconds));
  has_deadline_ = true;
}

void Worker::Interrupt(uint64_t job_id, int reason) {
  std::lock_guard lock(mu_);
  if (running_job_ != job_id || job_id == 0) return;
  if (SignalPrologThread(prolog_tid_.load(), reason)) pthread_kill(native_, WakeSignal());
}

bool Worker::CheckDeadline(std::chrono::steady_clock::time_point now) {
  std::shared_ptr<Job> give_up;
  {
    std::lock_guard lock(mu_);
    if (running_job_ == 0) return false;
    if (abandoned_) {
      // Still signalled, now and then, in case the goal becomes
      // interruptible again.
      if (now - last_fire_ >= std::chrono::milliseconds(500)) {
        last_fire_ = now;
        if (SignalPrologThread(prolog_tid_.load(), kAbort)) pthread_kill(native_, WakeSignal());
      }
      return false;
    }
    if (!has_deadline_ || now < deadline_) return false;
    if (!fired_) {
      fired_ = true;
      first_fire_ = last_fire_ = now;
      if (running_ref_) running_ref_->timed_out = true;
      if (SignalPrologThread(prolog_tid_.load(), kTimeLimit)) pthread_kill(native_, WakeSignal());
      return false;
    }
    if (now - last_fire_ >= kRefire) {
      last_fire_ = now;
      if (SignalPrologThread(prolog_tid_.load(), kAbort)) pthread_kill(native_, WakeSignal());
    }
    if (dedicated_ || now - first_fire_ < kAbandonAfter) return false;
    abandoned_ = true;
    give_up = running_ref_;
  }
  if (int tid = os_tid_.load()) setpriority(PRIO_PROCESS, static_cast<id_t>(tid), 19);
  spdlog::warn("engine {}: a goal ignored its time limit for {} ms; its client got "
               "time_limit_exceeded and the engine is replaced",
               alias_, kAbandonAfter.count());
  if (give_up) {
    give_up->abandoned = true;
    if (!give_up->finished.exchange(true) && give_up->sink) {
      JobEvent ev;
      if (give_up->kind == Job::Kind::kRunAsync) {
        // The ack was sent when it started; this is the result.
        ev.kind = JobEvent::Kind::kResult;
      }
      ev.json = give_up->over_memory ? std::string(kAtomSpaceJson)
                                     : ExceptionJson("time_limit_exceeded");
      ev.final = true;
      give_up->sink(std::move(ev));
    }
  }
  return true;
}

bool Worker::StopForMemory() {
  std::lock_guard lock(mu_);
  if (running_job_ == 0 || dedicated_ || abandoned_ || !running_ref_) return false;
  running_ref_->over_memory = true;
  auto now = std::chrono::steady_clock::now();
  if (!has_deadline_ || deadline_ > now) deadline_ = now;
  has_deadline_ = true;
  return true;
}

bool Worker::JoinFor(std::chrono::steady_clock::duration timeout) {
  if (!thread_.joinable()) return true;
  auto end = std::chrono::steady_clock::now() + timeout;
  while (!exited_.load() && std::chrono::steady_clock::now() < end) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  if (exited_.load()) {
    thread_.join();
    return true;
  }
  thread_.detach();
  return false;
}

void Worker::Main() {
  pthread_setname_np(pthread_self(), "sk-engine");  // shown by top -H, perf, gdb
  os_tid_ = static_cast<int>(gettid());
  {
    prolog::ThreadEngine engine(limits_->stack_limit_bytes);
    if (engine.ok()) {
      Serve();
    } else {
      spdlog::error("worker: {}", engine.status().ToString());
    }
    // A dedicated worker owns its queue: from here on a Push fails (the
    // session answers connection_failed), and a job that got in before the
    // queue closed is answered here, so no client waits for a goal thread
    // that is gone. (A pool worker without an engine answers the shared
    // queue's jobs with resource_error until shutdown closes it.)
    if (dedicated_) queue_->Close();
    // (An abandoned pool worker leaves the shared queue to its replacement.)
    while (!abandoned_) {
      auto job = queue_->Pop();
      if (!job) break;
      if (!job->sink) continue;
      JobEvent ev;
      if (job->kind == Job::Kind::kRunAsync) {
        ev.kind = JobEvent::Kind::kAckError;
      }
      ev.json = ExceptionJson(engine.ok() ? "connection_failed" : "resource_error");
      ev.final = true;
      job->sink(std::move(ev));
    }
  }  // the Prolog engine is destroyed here, before exited() turns true
  exited_ = true;
  if (on_exit_) on_exit_();
}

void Worker::Serve() {
  if (!alias_.empty()) {
    fid_t fid = PL_open_foreign_frame();
    term_t a = PL_new_term_ref();
    PL_put_atom_chars(a, alias_.c_str());
    static predicate_t set_alias = PL_predicate("thread_alias", 1, "system");
    PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, set_alias, a);
    PL_discard_foreign_frame(fid);
  }
  prolog_tid_ = PL_thread_self();
  {
    std::lock_guard lock(mu_);
    native_ = pthread_self();
  }
  if (supervisor_) supervisor_->Register(shared_from_this());
  t_supervisor = supervisor_;
  t_cache = cache_;
  t_answers = answers_;
  t_limits = limits_;
  t_worker = this;
  while (!abandoned_) {
    auto job = queue_->Pop();
    if (!job) break;
    RunJob(job);
    if (job->exit_worker_after) break;
  }
  {
    std::lock_guard lock(mu_);
    prolog_tid_ = -1;
  }
  ReleaseJsonAtomCache();
  t_worker = nullptr;
}

void Worker::RunJob(const std::shared_ptr<Job>& job) {
  t_job = job.get();
  t_job_ref = job;
  {
    std::lock_guard lock(mu_);
    running_job_ = job->id;
    running_ref_ = job;
    has_deadline_ = false;
    fired_ = false;
  }
  // A cancel that arrived while queued (or just now, before running_job_
  // was published) is honoured here; later ones are delivered as signals.
  int reason = job->cancel_reason.load();
  // A write/admin job may change the KB from its first to its last call.
  bool writer = job->role != Role::kRead && job->kind != Job::Kind::kOther;
  if (answers_) {
    if (writer) answers_->BeginWrite();
    job->cache_gen = answers_->Current();
  }
  if (reason == kNotCancelled) {
    static predicate_t run = PL_predicate("$scenekb_job", 5, "scenekb_mqi");
    fid_t fid = PL_open_foreign_frame();
    term_t av = PL_new_term_refs(5);
    const char* kind = job->kind == Job::Kind::kRun        ? "run"
                       : job->kind == Job::Kind::kRunAsync ? "run_async"
                                                           : "other";
    bool ok = PL_put_chars(av, PL_STRING | REP_UTF8, job->text.size(), job->text.data()) &&
              PL_put_atom_chars(av + 1, kind) && PL_put_atom_chars(av + 2, RoleName(job->role)) &&
              PL_put_atom_chars(av + 3, job->policy_known == PolicyCache::kOkSameGoal ? "true"
                                        : job->policy_known == PolicyCache::kOkExpand ? "expand"
                                                                                      : "false") &&
              PL_put_float(av + 4, limits_->query_timeout_s);
    std::string escaped;
    if (ok) {
      qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, run, av);
      if (!PL_next_solution(q)) {
        if (term_t ex = PL_exception(q)) {
          atom_t a;
          escaped = PL_get_atom(ex, &a) ? PL_atom_chars(a) : "cancel_goal";
          if (escaped == "$aborted") escaped = "cancel_goal";
        }
      }
      PL_cut_query(q);
    }
    {
      std::lock_guard lock(mu_);
      running_job_ = 0;
      running_ref_.reset();
      has_deadline_ = false;
    }
    if (job->timed_out.load()) escaped = "time_limit_exceeded";
    if (job->over_memory.load()) escaped = "$atom_space";
    // Signals sent before running_job_ was cleared are still pending
    // (several, if the goal sat in one long C call while the supervisor
    // re-raised its time limit): run them all now so none hits the next job.
    for (int i = 0; i < 1000 && PL_handle_signals() < 0; ++i) PL_clear_exception();
    PL_discard_foreign_frame(fid);
    if (!job->final_sent) {
      job->final_sent = true;
      EmitEvent(JobEvent::Kind::kResult,
                escaped == "$atom_space"
                    ? std::string(kAtomSpaceJson)
                    : ExceptionJson(escaped.empty() ? "cancel_goal" : escaped.c_str()),
                true);
    }
  } else {
    {
      std::lock_guard lock(mu_);
      running_job_ = 0;
      running_ref_.reset();
    }
    job->final_sent = true;
    if (job->kind == Job::Kind::kRunAsync) EmitEvent(JobEvent::Kind::kAck, {}, false);
    EmitEvent(JobEvent::Kind::kResult, ExceptionJson(ReasonAtom(reason)), true);
  }
  if (job->role != Role::kRead && cache_) cache_->Clear();
  if (answers_ && writer) answers_->EndWrite();
  t_job = nullptr;
  t_job_ref.reset();
}

// -------------------------------------------------------------- Supervisor

Supervisor::~Supervisor() { Stop(); }

void Supervisor::Start() {
  thread_ = std::thread([this] { Main(); });
}

void Supervisor::Stop() {
  {
    std::lock_guard lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void Supervisor::Register(std::shared_ptr<Worker> worker) {
  std::lock_guard lock(mu_);
  workers_.push_back(worker);
}

void Supervisor::Interrupt(std::shared_ptr<Job> job, int reason) {
  int expected = kNotCancelled;
  job->cancel_reason.compare_exchange_strong(expected, reason);
  {
    std::lock_guard lock(mu_);
    requests_.push_back({job, reason});
  }
  cv_.notify_all();
}

namespace {
// statistics(atom_space, Bytes), or -1.
int64_t AtomSpace() {
  static predicate_t stats = PL_predicate("statistics", 2, "system");
  fid_t fid = PL_open_foreign_frame();
  term_t av = PL_new_term_refs(2);
  int64_t bytes = -1;
  if (PL_put_atom_chars(av, "atom_space") &&
      PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, stats, av)) {
    if (!PL_get_int64(av + 1, &bytes)) bytes = -1;
  }
  PL_discard_foreign_frame(fid);
  return bytes;
}

void CollectAtoms() {
  static predicate_t agc = PL_predicate("garbage_collect_atoms", 0, "system");
  PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, agc, PL_new_term_refs(0));
  malloc_trim(0);  // give the freed atom texts back to the system
}
}  // namespace

void Supervisor::WatchAtomSpace(const std::vector<std::weak_ptr<Worker>>& workers,
                                std::chrono::steady_clock::time_point now) {
  if (now < next_atom_check_) return;
  next_atom_check_ = now + std::chrono::milliseconds(50);
  int64_t space = AtomSpace();
  if (space < 0) return;
  bool busy = false;
  for (auto& w : workers) {
    if (auto worker = w.lock(); worker && worker->busy()) busy = true;
  }
  if (!busy) {
    if (atom_collect_pending_) {
      atom_collect_pending_ = false;
      CollectAtoms();
      space = AtomSpace();
    }
    atom_baseline_ = space;
    return;
  }
  if (atom_baseline_ < 0) atom_baseline_ = space;
  if (space - atom_baseline_ <= static_cast<int64_t>(atom_space_limit_)) return;
  int stopped = 0;
  for (auto& w : workers) {
    if (auto worker = w.lock(); worker && worker->StopForMemory()) ++stopped;
  }
  if (stopped > 0) {
    spdlog::warn("atom space grew by {} MB during queries: stopped {} of them", 
                 (space - atom_baseline_) >> 20, stopped);
    atom_collect_pending_ = true;
    atom_baseline_ = space;  // (stop each only once for this growth)
  }
}

void Supervisor::Main() {
  pthread_setname_np(pthread_self(), "sk-supervisor");
  prolog::ThreadEngine engine;
  if (!engine.ok()) {
    spdlog::error("supervisor: {}", engine.status().ToString());
    return;
  }
  {
    fid_t fid = PL_open_foreign_frame();
    term_t a = PL_new_term_ref();
    PL_put_atom_chars(a, "scenekb_supervisor");
    PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG,
                      PL_predicate("thread_alias", 1, "system"), a);
    PL_discard_foreign_frame(fid);
  }
  std::unique_lock lock(mu_);
  while (!stop_) {
    cv_.wait_for(lock, std::chrono::milliseconds(20),
                 [&] { return stop_ || !requests_.empty(); });
    if (stop_) break;
    auto requests = std::move(requests_);
    requests_.clear();
    auto workers = workers_;
    lock.unlock();
    for (auto& r : requests) {
      auto job = r.job.lock();
      if (!job) continue;
      for (auto& w : workers) {
        if (auto worker = w.lock()) worker->Interrupt(job->id, r.reason);
      }
    }
    auto now = std::chrono::steady_clock::now();
    if (atom_space_limit_ > 0) WatchAtomSpace(workers, now);
    bool prune = false;
    for (auto& w : workers) {
      if (auto worker = w.lock()) {
        if (worker->CheckDeadline(now) && on_abandon_) on_abandon_(worker);
      } else {
        prune = true;
      }
    }
    lock.lock();
    if (prune) {
      std::erase_if(workers_, [](const std::weak_ptr<Worker>& w) { return w.expired(); });
    }
  }
}

}  // namespace scenekb::server
