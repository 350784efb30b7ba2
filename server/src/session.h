// One MQI connection: handshake, the command state machine of library(mqi)
// (run/2, run_async/3, async_result/1, cancel_async/0, close, quit), a
// write queue and heartbeats. Socket reads and timers run on the server's
// Asio thread; goals are handed to engine workers as Jobs, whose JobEvents
// are handled in the worker thread that produced them (OnJobEvent), so a
// reply is written straight from there (a non-blocking send; the Asio
// thread only takes over what does not fit). All state is guarded by mu_:
// each entry point (Start, Shutdown, Heartbeat, OnJobEvent and the Asio
// completion handlers) locks it; nothing called under it waits for Prolog.
// The server's tables (ServerCore) stay Asio-thread only: Close() posts
// there when called elsewhere.
#pragma once

#include <utility>  // before Asio: Boost 1.74 awaitable.hpp needs std::exchange

#include <boost/asio.hpp>

#include <array>
#include <chrono>
#include <deque>
#include <memory>
#include <mutex>
#include <string>

#include "engine_pool.h"
#include "scenekb/server/frame_codec.h"

namespace scenekb::server {

struct ServerCore;

class Session : public std::enable_shared_from_this<Session> {
 public:
  using Socket = boost::asio::generic::stream_protocol::socket;

  Session(ServerCore* core, Socket socket, uint64_t id, bool tcp);
  ~Session();
  void Start();
  // Server shutdown: abort the running goal and close.
  void Shutdown();
  uint64_t id() const { return id_; }
  // Closes the session if it has not authenticated yet (true if it did).
  bool CloseIfUnauthenticated();
  // A job's event (any thread; the job's sink calls it).
  void OnJobEvent(uint64_t job_id, JobEvent ev);
  // Called by the server's periodic tick: sends a heartbeat '.' when a
  // run/2 (or the drain before the next query) has waited heartbeat_s since
  // it started or since the last heartbeat. (No per-query timer: arming and
  // cancelling one cost two timerfd updates per query.)
  void Heartbeat(std::chrono::steady_clock::time_point now);

 private:
  enum class Wait { kIdle, kDrain, kRunResult, kAsyncAck, kAsyncResult, kOtherResult };
  struct Incoming {
    std::string text;
    FrameDecoder::Error error = FrameDecoder::Error::kNone;
    bool fatal = false;
  };

  void DoRead();
  void OnRead(const boost::system::error_code& ec, size_t n);
  void ProcessIncoming();
  void HandleHandshake(const std::string& msg);
  void HandleCommand(const std::string& msg);
  void HandleControl(const std::string& name, double timeout);
  void StartQuery(Job::Kind kind, std::string text, bool exit_worker_after);
  void Submit(Job::Kind kind, std::string text, bool exit_worker_after);
  void Pump();
  void BecomeIdle();
  void ArmHeartbeat();
  void Reply(const std::string& json);
  void ReplyException(const char* atom);
  void Send(std::string bytes);
  void DoWrite();
  void CloseAfterWrites();
  void Close();
  void CancelRunning(int reason);

  std::mutex mu_;  // guards everything below (see the header comment)
  ServerCore* core_;
  Socket socket_;
  uint64_t id_;
  bool tcp_;
  boost::asio::steady_timer auth_timer_;  // closes a session slow to authenticate
  std::array<char, 65536> read_buf_{};
  FrameDecoder decoder_;
  std::deque<Incoming> incoming_;
  bool read_paused_ = false;
  bool reading_ = false;

  bool authed_ = false;
  Role role_ = Role::kRead;
  std::shared_ptr<Worker> worker_;  // admin: dedicated engine

  Wait wait_ = Wait::kIdle;
  Job::Kind pending_kind_ = Job::Kind::kRun;  // kDrain: the command to start
  std::string pending_text_;
  bool pending_exit_worker_ = false;
  bool query_in_progress_ = false;  // results not yet drained (MQI)
  std::shared_ptr<Job> job_;        // the query's job
  bool job_final_seen_ = false;
  std::shared_ptr<Job> other_job_;  // parse-only job of an unusual command
  // Self-reference while a job is out, so the session outlives it even when
  // no read is pending; released when idle again or closed.
  std::shared_ptr<Session> pin_;
  std::deque<JobEvent> results_;

  std::chrono::steady_clock::time_point beat_due_{};
  boost::asio::steady_timer async_timer_;
  bool async_timer_armed_ = false;
  uint64_t async_wait_seq_ = 0;

  std::deque<std::string> writes_;
  bool writing_ = false;
  bool closing_ = false;  // close once writes_ drain
  bool closed_ = false;
};

}  // namespace scenekb::server
