// The goal side of the server: SWI-Prolog thread engines that run MQI goals,
// and the supervisor that interrupts them (cancel_async, time limits,
// vanished clients).
//
// A Worker is one std::thread holding one attached Prolog engine
// (scenekb::prolog::ThreadEngine). Workers take Jobs from a JobQueue: the
// shared pool's workers share one queue (read and write sessions, no state
// kept between queries); an admin session gets a dedicated Worker with its own
// queue, so its goals always run in the same Prolog thread, as with stock
// library(mqi). Asio threads only push jobs and receive JobEvents through the
// job's sink; they never wait for Prolog.
//
// Thread-safety: all public members are thread-safe unless noted.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <pthread.h>
#include <string>
#include <thread>
#include <unordered_map>
#include <unordered_set>
#include <vector>

namespace scenekb::server {

enum class Role { kRead, kWrite, kAdmin };
const char* RoleName(Role role);

// What a job reports back to its session, in order.
struct JobEvent {
  enum class Kind {
    kAck,       // run_async parsed: reply true([[]])
    kAckError,  // run_async could not be parsed: `json` is the reply
    kResult,    // one MQI result message (`json`), `final` ends the query
    kControl,   // the text was a control command spelled unusually
  };
  Kind kind = Kind::kResult;
  std::string json;
  bool final = false;
  std::string control;         // kControl: close, quit, cancel_async, async_result
  double control_timeout = -1;  // kControl async_result(T): T, -1 = wait forever
};

// Replies to run/2 queries that Prolog proved pure (scenekb_mqi:cacheable/1:
// only KB facts/derived predicates of module scene and side-effect-free
// builtins), keyed by (role, exact command text) and valid for one KB
// generation: the Asio thread answers a repeated query without Prolog until
// the next commit. The generation combines the KB's commit sequence
// (scenekb::prolog::KbCommitSequence(), odd while a commit runs) and a
// counter of write/admin jobs (any of them may change the KB); while a
// commit or a write/admin job runs nothing is cached or served. Bounded
// (entries and bytes; emptied whole when the generation moves).
//
// Thread-safety: all members are thread-safe.
class AnswerCache {
 public:
  struct Generation {
    uint64_t kb = 0;      // KbCommitSequence()
    uint64_t writes = 0;  // write/admin jobs begun + ended
    bool quiet = false;   // no commit and no write/admin job running
    bool operator==(const Generation& o) const { return kb == o.kb && writes == o.writes; }
  };
  // Before any worker starts.
  void set_enabled(bool enabled) { enabled_ = enabled; }
  bool enabled() const { return enabled_; }
  Generation Current() const;
  // The cached reply (JSON line) for `text` at the current generation.
  bool Lookup(Role role, const std::string& text, std::string* json);
  // Stores `json` if the generation is still `gen` (and quiet).
  void Insert(Role role, const std::string& text, const Generation& gen, const std::string& json);
  // A write/admin job starts / ends (brackets everything it runs).
  void BeginWrite();
  void EndWrite();
  uint64_t hits() const { return hits_.load(); }
  uint64_t misses() const { return misses_.load(); }
  uint64_t inserts() const { return inserts_.load(); }

  static constexpr size_t kMaxEntries = 4096;
  static constexpr size_t kMaxBytes = size_t{32} << 20;
  static constexpr size_t kMaxReplyBytes = size_t{256} << 10;

 private:
  bool enabled_ = true;
  std::atomic<uint64_t> writes_{0};       // write/admin jobs begun + ended
  std::atomic<int> writes_running_{0};
  std::atomic<uint64_t> hits_{0}, misses_{0}, inserts_{0};
  std::mutex mu_;
  Generation gen_;  // generation of the entries below
  size_t bytes_ = 0;
  std::unordered_map<std::string, std::string> entries_;
};

struct Job {
  enum class Kind { kRun, kRunAsync, kOther };
  uint64_t id = 0;
  Kind kind = Kind::kRun;
  Role role = Role::kRead;
  std::string text;               // the command as received
  int policy_known = 0;           // PolicyCache::Known for this text
  bool exit_worker_after = false; // testThrowGoalThread: the goal thread dies after
  // Called from the worker thread; must be cheap and thread-safe.
  std::function<void(JobEvent&&)> sink;

  // Answer cache (run/2 of the read/write roles): the KB generation read
  // when the job started, and whether Prolog proved the goal pure.
  AnswerCache::Generation cache_gen;  // .quiet: nothing was changing the KB
  bool cacheable = false;             // worker thread only

  // 0 = run; otherwise the exception to raise as soon as the job starts
  // (cancelled while queued).
  std::atomic<int> cancel_reason{0};
  bool final_sent = false;  // worker thread only
  // Exactly one final event reaches the sink: the worker's, or the
  // supervisor's time-out when it gave up waiting for the worker.
  std::atomic<bool> finished{false};
  std::atomic<bool> abandoned{false};  // the supervisor answered: drop the rest
  std::atomic<bool> timed_out{false};  // its time limit fired: report that
  std::atomic<bool> over_memory{false};  // stopped for atom space: report that
};

enum CancelReason : int { kNotCancelled = 0, kCancelGoal = 1, kAbort = 2, kTimeLimit = 3 };

struct ExecLimits {
  double query_timeout_s = 5.0;       // read/write roles: cap and default
  size_t max_answer_bytes = 8u << 20; // JSON bytes of one reply
  size_t stack_limit_bytes = 256u << 20;
};

class JobQueue {
 public:
  // False if the queue is closed.
  bool Push(std::shared_ptr<Job> job);
  // Blocks; nullptr once closed and drained.
  std::shared_ptr<Job> Pop();
  void Close();

 private:
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::shared_ptr<Job>> jobs_;
  bool closed_ = false;
};

// Remembers command texts that passed the read/write policy, so a repeated
// query skips safe_goal/1, and whether goal expansion left the goal as it
// was (then a repeated query also skips expand_goal/2). Cleared whenever a
// write or admin job runs (it may have changed predicates or expansions).
class PolicyCache {
 public:
  enum Known { kUnknown = 0, kOkSameGoal = 1, kOkExpand = 2 };
  Known Find(Role role, const std::string& text);
  void Insert(Role role, const std::string& text, bool same_goal);
  void Clear();

 private:
  std::mutex mu_;
  std::unordered_map<std::string, bool> ok_;  // -> expansion left it unchanged
};

class Supervisor;

class Worker : public std::enable_shared_from_this<Worker> {
 public:
  // alias: Prolog thread alias ("" = none).
  Worker(std::shared_ptr<JobQueue> queue, Supervisor* supervisor, PolicyCache* cache,
         AnswerCache* answers, const ExecLimits* limits, std::string alias);
  ~Worker();
  // Before Start(): this worker owns its queue (an admin session's): it
  // closes it when its thread ends (after testThrowGoalThread, or when the
  // session closed it) and answers what was still queued. `on_exit` is
  // called once from the worker thread after its engine is destroyed and
  // exited() turned true.
  void MakeDedicated(std::function<void()> on_exit) {
    dedicated_ = true;
    on_exit_ = std::move(on_exit);
  }
  void Start();
  void Join();
  // True once the thread is done with Prolog (its engine destroyed); Join()
  // then returns at once. The queue is closed before that.
  bool exited() const { return exited_.load(); }
  const std::shared_ptr<JobQueue>& queue() const { return queue_; }
  const std::string& alias() const { return alias_; }

  // Supervisor thread only: raise `reason` in this worker if it is running
  // `job_id`. CheckDeadline enforces the running job's time limit, which
  // the goal cannot catch or defer: at the deadline it raises
  // time_limit_exceeded, then every kRefire '$aborted' (which catch/3
  // cannot swallow: its recovery is cut and it is re-thrown), so a goal
  // that catches the first or sleeps in a handler still ends. A goal that
  // still runs kAbandonAfter past the deadline (signals blocked, e.g. in
  // the setup of setup_call_cleanup/3) is abandoned: its client gets the
  // time-out now, the worker's thread (niced to 19, still signalled) ends
  // whenever the goal does, and CheckDeadline returns true so the pool
  // replaces it. Dedicated (admin) workers are never abandoned.
  bool CheckDeadline(std::chrono::steady_clock::time_point now);
  void Interrupt(uint64_t job_id, int reason);
  bool abandoned() const { return abandoned_.load(); }
  // Supervisor thread: the process's atom space grew past the limit while
  // this (read/write) worker ran its job: end the job as if its time limit
  // had passed, reporting resource_error(atom_space). True if it had one.
  bool StopForMemory();
  // A read/write job is running (not an admin's).
  bool busy() {
    std::lock_guard lock(mu_);
    return running_job_ != 0 && !dedicated_;
  }
  // Shutdown: waits up to `timeout` for the thread to finish, then joins
  // it; a thread still running a goal then is detached (false).
  bool JoinFor(std::chrono::steady_clock::duration timeout);

  static constexpr std::chrono::milliseconds kRefire{100};
  static constexpr std::chrono::milliseconds kAbandonAfter{1500};
  // Worker thread: the running job must finish within `seconds`.
  void SetDeadline(uint64_t job_id, double seconds);

 private:
  void Main();
  void Serve();
  void RunJob(const std::shared_ptr<Job>& job);

  std::shared_ptr<JobQueue> queue_;
  Supervisor* supervisor_;
  PolicyCache* cache_;
  AnswerCache* answers_;
  const ExecLimits* limits_;
  std::string alias_;
  bool dedicated_ = false;
  std::function<void()> on_exit_;
  std::thread thread_;
  std::atomic<bool> exited_{false};
  std::atomic<int> prolog_tid_{-1};
  pthread_t native_{};  // guarded by mu_ (set once the engine is up)

  std::atomic<bool> abandoned_{false};
  std::atomic<int> os_tid_{0};

  std::mutex mu_;               // guards the members below
  uint64_t running_job_ = 0;    // job inside Prolog, 0 = none
  std::shared_ptr<Job> running_ref_;
  bool has_deadline_ = false;
  std::chrono::steady_clock::time_point deadline_;
  bool fired_ = false;          // the time limit was raised at least once
  std::chrono::steady_clock::time_point first_fire_, last_fire_;

  friend struct WorkerAccess;
};

// One thread with its own engine that delivers interrupts
// (thread_signal/2) to workers: cancel requests at once, query deadlines
// within ~20 ms (it scans the workers' deadlines; no per-query timer).
class Supervisor {
 public:
  Supervisor() = default;
  ~Supervisor();
  void Start();
  void Stop();

  void Register(std::shared_ptr<Worker> worker);
  // Before Start(): called (supervisor thread) with each worker abandoned
  // by CheckDeadline.
  void set_on_abandon(std::function<void(std::shared_ptr<Worker>)> f) {
    on_abandon_ = std::move(f);
  }
  // Before Start(): atoms and strings live outside the Prolog stacks, so
  // the stack limit does not bound them (atom_concat/3 doubling an atom):
  // when the atom space grows more than `bytes` above what it was while no
  // read/write job ran, the running read/write jobs are stopped
  // (resource_error(atom_space)), then atoms are collected and the freed
  // memory is given back to the system. 0 = no limit.
  void set_atom_space_limit(size_t bytes) { atom_space_limit_ = bytes; }
  // Cancels `job`: if it is still queued it will not run; if it runs, the
  // worker gets throw(cancel_goal) (kCancelGoal) or abort (kAbort).
  void Interrupt(std::shared_ptr<Job> job, int reason);

 private:
  struct Request {
    std::weak_ptr<Job> job;
    int reason;
  };
  void Main();
  void WatchAtomSpace(const std::vector<std::weak_ptr<Worker>>& workers,
                      std::chrono::steady_clock::time_point now);

  std::chrono::steady_clock::time_point next_atom_check_{};
  int64_t atom_baseline_ = -1;  // supervisor thread only
  bool atom_collect_pending_ = false;
  std::mutex mu_;
  std::condition_variable cv_;
  std::vector<Request> requests_;
  std::vector<std::weak_ptr<Worker>> workers_;
  bool stop_ = false;
  std::thread thread_;
  std::function<void(std::shared_ptr<Worker>)> on_abandon_;
  size_t atom_space_limit_ = 0;
};

// Loads the server's Prolog module (scenekb_mqi) and registers its foreign
// predicates. Call once, from a thread with an engine, after
// Runtime::Initialize. Returns an error message or "".
std::string InstallProlog();

// Signals a Prolog thread (by id) from the calling engine thread.
bool SignalPrologThread(int tid, int reason);

}  // namespace scenekb::server
