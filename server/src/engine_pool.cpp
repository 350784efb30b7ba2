#include "engine_pool.h"

#include <SWI-Prolog.h>
#include <SWI-Stream.h>
#include <spdlog/spdlog.h>

#include <pthread.h>
#include <signal.h>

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
  if (!t_job || !t_job->sink) return;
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
  std::string json;
  if (!EncodeOrRaise(reply, &json)) return FALSE;
  if (fin) t_job->final_sent = true;
  static const functor_t kException = PL_new_functor(PL_new_atom("exception"), 1);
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

// SWI-Prolog runs with --signals=false (the host owns signals), so a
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

Status LoadPrologText(const std::string& name, const std::string& text) {
  fid_t fid = PL_open_foreign_frame();
  Status result;
  IOSTREAM* in = Sopen_string(nullptr, const_cast<char*>(text.data()), text.size(), "r");
  term_t av = PL_new_term_refs(2);
  term_t stream = PL_new_term_ref();
  if (!in || !PL_unify_stream(stream, in)) {
    PL_discard_foreign_frame(fid);
    return Status::Internal("cannot open a string stream for " + name);
  }
  PL_put_atom_chars(av, name.c_str());
  term_t opts = PL_new_term_ref();
  PL_put_nil(opts);
  functor_t f_stream = PL_new_functor(PL_new_atom("stream"), 1);
  functor_t f_silent = PL_new_functor(PL_new_atom("silent"), 1);
  term_t o1 = PL_new_term_ref();
  term_t o2 = PL_new_term_ref();
  term_t t_true = PL_new_term_ref();
  PL_put_atom_chars(t_true, "true");
  if (!PL_cons_functor(o1, f_stream, stream) || !PL_cons_functor(o2, f_silent, t_true) ||
      !PL_cons_list(opts, o2, opts) || !PL_cons_list(opts, o1, opts) ||
      !PL_put_term(av + 1, opts)) {
    PL_discard_foreign_frame(fid);
    return Status::Internal("cannot build load_files/2 options");
  }
  predicate_t load = PL_predicate("load_files", 2, "system");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, load, av);
  if (!PL_next_solution(q)) {
    term_t ex = PL_exception(q);
    char* msg = nullptr;
    if (ex && PL_get_chars(ex, &msg, CVT_WRITEQ | BUF_STACK | REP_UTF8)) {
      result = Status::Internal("loading " + name + ": " + msg);
    } else {
      result = Status::Internal("loading " + name + " failed");
    }
  }
  PL_cut_query(q);
  Sclose(in);
  PL_discard_foreign_frame(fid);
  return result;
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
  if (reason == kTimeLimit) has_deadline_ = false;  // fire once
  if (SignalPrologThread(prolog_tid_.load(), reason)) pthread_kill(native_, WakeSignal());
}

bool Worker::CheckDeadline(std::chrono::steady_clock::time_point now) {
  std::lock_guard lock(mu_);
  if (!has_deadline_ || running_job_ == 0 || now < deadline_) return false;
  has_deadline_ = false;
  if (SignalPrologThread(prolog_tid_.load(), kTimeLimit)) pthread_kill(native_, WakeSignal());
  return true;
}

void Worker::Main() {
  pthread_setname_np(pthread_self(), "sk-engine");  // shown by top -H, perf, gdb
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
    while (auto job = queue_->Pop()) {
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
  while (auto job = queue_->Pop()) {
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
    has_deadline_ = false;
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
      has_deadline_ = false;
    }
    // A signal sent just before running_job_ was cleared is still pending:
    // run it now so it cannot hit the next job.
    if (PL_handle_signals() < 0) PL_clear_exception();
    PL_discard_foreign_frame(fid);
    if (!job->final_sent) {
      job->final_sent = true;
      EmitEvent(JobEvent::Kind::kResult,
                ExceptionJson(escaped.empty() ? "cancel_goal" : escaped.c_str()), true);
    }
  } else {
    {
      std::lock_guard lock(mu_);
      running_job_ = 0;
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
    bool prune = false;
    for (auto& w : workers) {
      if (auto worker = w.lock()) {
        worker->CheckDeadline(now);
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
