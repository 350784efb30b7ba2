// Connection: one authenticated MQI session with scenekbd (or any server
// speaking SWI-Prolog's Machine Query Interface 1.0, e.g. library(mqi)).
//
// Each connection has one goal thread on the server, so calls are strictly
// one at a time: Connection is NOT thread-safe, except Shutdown(), which any
// thread may call to make a blocked call return kConnectionClosed.
//
// Every method reports failure as a Status value: kConnectionRefused /
// kUnreachable / kAuthFailed from Connect, kPrologException (with the term)
// for an exception in the goal, kQueryTimeLimit when the server's time limit
// cut it, kTimeout when the client's own reply timeout expired,
// kConnectionClosed when the server went away (e.g. mid-query) and
// kProtocolError when the peer does not speak MQI. After a status with
// IsConnectionLost() the connection is closed and every later call fails.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "scenekb/client/mqi_codec.h"
#include "scenekb/client/status.h"
#include "scenekb/client/value.h"

namespace scenekb::client {

struct ConnectOptions {
  std::string host = "127.0.0.1";
  uint16_t port = 7474;
  // When set, connect to this Unix domain socket instead of TCP.
  std::string unix_socket;
  std::string password;
  std::chrono::milliseconds connect_timeout{5000};
  // How long a reply may stay silent (no byte, no heartbeat) before the
  // client gives up with kTimeout and closes the connection. MQI servers send
  // a heartbeat every ~2 s while a run/2 goal works, so this detects dead
  // peers. Zero waits forever. async_result(Wait) adds Wait to it, and an
  // unbounded async_result waits forever (servers send no heartbeats there).
  std::chrono::milliseconds reply_timeout{30000};
  // Replies larger than this are a kProtocolError.
  size_t max_reply_bytes = size_t{256} << 20;
};

// One step of an asynchronous query (see Connection::AsyncResult).
struct AsyncAnswer {
  enum class Kind {
    kSolutions,  // `solutions` holds the next answer(s)
    kFalse,      // the goal failed (had no more answers)
    kDone,       // no more results: the query is finished
  };
  Kind kind = Kind::kDone;
  std::vector<Bindings> solutions;
};

class Connection {
 public:
  // Connects and authenticates. Fails with kConnectionRefused, kUnreachable,
  // kTimeout, kAuthFailed (wrong password) or kProtocolError.
  static Result<std::unique_ptr<Connection>> Connect(const ConnectOptions& options);

  ~Connection();  // sends `close` when still connected, then closes the socket
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;

  // Runs `goal` to completion (all solutions, findall-style). An empty vector
  // means the goal failed; a goal without variables that succeeds gives one
  // empty Bindings per solution. `timeout_s`: the server-side time limit
  // (nullopt: the server's default; negative: none).
  Result<std::vector<Bindings>> Query(std::string_view goal,
                                      std::optional<double> timeout_s = std::nullopt);

  // Starts `goal` without waiting (run_async). With find_all the first
  // AsyncResult returns all solutions at once; otherwise one per call. A
  // syntax error in the goal is reported here.
  Status RunAsync(std::string_view goal, bool find_all = false,
                  std::optional<double> timeout_s = std::nullopt);
  // The next result of the async query: waits at most `wait_s` seconds
  // (nullopt: forever). kResultNotAvailable when nothing arrived in time (the
  // query goes on); kNoQuery without a query; kCancelled after CancelAsync;
  // kQueryTimeLimit / kPrologException when the goal stopped that way.
  Result<AsyncAnswer> AsyncResult(std::optional<double> wait_s = std::nullopt);
  // Asks the server to cancel the running async query (cancel_async). The
  // query's results still need to be collected (or are discarded by the next
  // Query/RunAsync). kNoQuery when there is none.
  Status CancelAsync();
  // Cancels the async query and drains its remaining results, so the
  // connection is idle again.
  Status CancelAndDrain();

  // Ends the session cleanly (`close`); the server keeps running.
  Status Close();
  // Asks the server to stop (`quit`). scenekbd only honours it when started
  // with --allow-quit; otherwise it closes this session only.
  Status Quit();
  // Thread-safe: shuts the socket down so a blocked call in another thread
  // returns kConnectionClosed.
  void Shutdown();

  bool connected() const { return fd_ >= 0; }
  int protocol_major() const { return protocol_major_; }
  int protocol_minor() const { return protocol_minor_; }
  // Server thread names from the handshake (threads(Comm, Goal)).
  const std::string& communication_thread() const { return comm_thread_; }
  const std::string& goal_thread() const { return goal_thread_; }
  // Heartbeat dots received while waiting for the last reply.
  size_t last_heartbeats() const { return last_heartbeats_; }

 private:
  Connection(int fd, ConnectOptions options);
  Status Send(std::string_view body);
  // Waits for one reply; `idle` is the allowed silence (zero: forever).
  Result<Reply> Receive(std::chrono::milliseconds idle);
  Result<Reply> Call(std::string_view body, std::chrono::milliseconds idle);
  void CloseSocket();
  Status Fail(Status s);

  std::atomic<int> fd_{-1};
  ConnectOptions options_;
  FrameDecoder decoder_;
  int protocol_major_ = 0;
  int protocol_minor_ = 0;
  std::string comm_thread_;
  std::string goal_thread_;
  size_t last_heartbeats_ = 0;
  std::atomic<bool> shutdown_{false};
};

// Reads connection settings from the environment: SCENEKB_HOST,
// SCENEKB_PORT, SCENEKB_UNIX, SCENEKB_PASSWORD, SCENEKB_PASSWORD_FILE (first
// line). Unset variables keep `base`'s values.
Result<ConnectOptions> OptionsFromEnvironment(ConnectOptions base = {});
// The first line of a password file, without its line end.
Result<std::string> ReadPasswordFile(const std::string& path);

}  // namespace scenekb::client
