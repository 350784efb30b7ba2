// State shared by the server and its sessions (Asio thread unless noted).
#pragma once

#include <utility>  // before Asio: Boost 1.74 awaitable.hpp needs std::exchange

#include <boost/asio.hpp>

#include <atomic>
#include <deque>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "engine_pool.h"
#include "scenekb/server/server.h"

namespace scenekb::server {

class Session;

// "HOST:PORT" (HOST may be [v6], localhost; PORT 0 = ephemeral) as an
// endpoint; `option` names the flag in the error.
Result<boost::asio::ip::tcp::endpoint> ParseListenAddress(const std::string& listen,
                                                          const std::string& option);

struct ServerCore {
  ServerOptions options;
  ExecLimits limits;
  boost::asio::io_context io{1};
  Supervisor supervisor;
  PolicyCache policy_cache;
  AnswerCache answer_cache;
  std::shared_ptr<JobQueue> shared_queue = std::make_shared<JobQueue>();
  std::vector<std::shared_ptr<Worker>> pool;
  std::vector<std::shared_ptr<Worker>> retired;  // dedicated workers to join
  // Pool workers abandoned by the supervisor (a goal that ignored its time
  // limit), joined once their goal ends; Asio thread only.
  std::vector<std::shared_ptr<Worker>> abandoned;
  int replaced_engines = 0;
  int admin_sessions = 0;  // sessions holding a dedicated worker
  // Sessions that passed / have not yet passed the password handshake
  // (any thread).
  std::atomic<int> authed_sessions{0};
  std::atomic<int> unauthed_sessions{0};
  std::deque<std::weak_ptr<Session>> pending_auth;  // oldest first (Asio thread)
  std::unordered_map<uint64_t, std::weak_ptr<Session>> sessions;
  std::atomic<uint64_t> next_job_id{1};
  uint64_t next_session_id = 1;
  std::atomic<bool> stopping{false};

  // Asio thread: a dedicated engine for an admin session, nullptr when the
  // limit is reached.
  std::shared_ptr<Worker> NewDedicatedWorker(uint64_t session_id);
  // The session is done with its worker: close its queue, join it once its
  // thread has exited.
  void RetireWorker(std::shared_ptr<Worker> worker);
  // Joins the retired workers whose threads have exited (never blocks on a
  // running goal).
  void ReapRetired();
  void RemoveSession(uint64_t id);
  // Asio thread: `worker` was abandoned; a new pool worker takes its place
  // (at most kMaxAbandoned abandoned workers may be alive at once: each
  // holds a thread that is still running its goal).
  void ReplaceAbandoned(std::shared_ptr<Worker> worker);
  void ReapAbandoned();
  std::shared_ptr<Worker> NewPoolWorker();
  static constexpr int kMaxAbandoned = 8;
  void RequestStop();
  std::function<void()> on_stop;  // set by Server: closes acceptors etc.
};

}  // namespace scenekb::server
