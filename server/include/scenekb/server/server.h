// scenekb::server::Server — a Boost.Asio server speaking SWI-Prolog's Machine
// Query Interface (MQI protocol 1.0, as library(mqi)), so stock MQI clients
// (Python swiplserver, ...) query the live KB (module scene) unchanged.
//
// One Asio thread does the socket reads, framing and protocol state; goals
// run in a bounded pool of SWI-Prolog thread engines (plus one dedicated
// engine per admin connection, like stock MQI's goal thread), so the Asio
// thread never waits for Prolog. An engine writes its reply to the socket
// itself (non-blocking; the Asio thread takes over what does not fit). The
// reply of a run/2 goal proven pure is kept until the KB next changes and
// a repeated query is answered on the Asio thread (answer_cache below).
// Roles (each with its own password):
//   read  - sandboxed (library(sandbox) safe_goal/1 plus a write policy: no
//           assert/retract/flags/global variables/...), each query's answers
//           from one committed step (scene:isolated_findall/3);
//   write - as read, plus scene:record_executed/3 and scene:load_rules/1,
//           each query inside transaction/1;
//   admin - unrestricted, like stock library(mqi) (off unless a password).
//
// Thread-safety: Create/Run/destructor from one thread; Stop() and
// tcp_port() from any thread. Requires scenekb::prolog::Runtime to be
// initialised (Create fails otherwise).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

#include "scenekb/status.h"

namespace scenekb::server {

struct ServerOptions {
  // TCP address "HOST:PORT" (port 0 = ephemeral); "" disables TCP.
  std::string listen = "127.0.0.1:7474";
  // Unix domain socket path; "" = none. An existing socket file is replaced.
  std::string unix_path;
  std::string read_password;   // required
  std::string write_password;  // "" = no write role
  std::string admin_password;  // "" = no admin role
  bool allow_quit = false;     // `quit` stops the daemon (else closes the client)
  int engines = 4;             // shared engines for read/write queries
  int max_admin_engines = 16;  // dedicated engines (one per admin connection)
  int max_connections = 256;     // authenticated sessions
  // Connections still to send the password: at most this many at once, and
  // each must authenticate within auth_timeout_s or it is closed.
  int max_unauthenticated = 32;
  double auth_timeout_s = 5.0;
  // read/write: default and cap per query (> 0). A goal that ignores it
  // (catches the time-out, blocks signals) is abandoned: see
  // Worker::CheckDeadline in src/engine_pool.h.
  double query_timeout_s = 5.0;
  size_t max_answer_bytes = size_t{8} << 20;
  size_t max_message_bytes = size_t{16} << 20;
  size_t stack_limit_bytes = size_t{256} << 20;  // per engine
  // Atom space (outside the stacks) that running read/write queries may
  // add before they are stopped with resource_error(atom_space); 0 = none.
  size_t max_atom_space_growth_bytes = size_t{256} << 20;
  double heartbeat_s = 2.0;
  // Reuse the reply of a run/2 goal proven pure (only KB predicates and
  // side-effect-free builtins) until the KB next changes (scenekbd
  // --no-answer-cache turns it off).
  bool answer_cache = true;
  bool handle_signals = false;  // Run() stops on SIGINT/SIGTERM
  // Live view in the browser (scenekbd --http, server/src/http_live.h):
  // "HOST:PORT" of its HTTP/WebSocket listener, "" = off. The page logs in
  // with read_password and runs its goals in the read role.
  std::string http_listen;
  bool http_frames = false;  // frames will come (PublishLiveFrame); the page says so
  std::string http_source;   // what the beliefs come from, shown on the page
};

class Server {
 public:
  // Binds the sockets and starts the engines. Errors: bad address, port in
  // use, missing read password, Prolog runtime not initialised.
  static Result<std::unique_ptr<Server>> Create(const ServerOptions& options);
  ~Server();  // stops, aborts running goals, joins every engine thread
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  // The bound TCP port (useful with port 0), 0 if no TCP listener.
  uint16_t tcp_port() const;
  // The live view's bound port, 0 if off.
  uint16_t http_port() const;
  // Any thread: true when a live-view page is open and the last frame is at
  // least 100 ms old (so frames are made at most 10 times a second, and
  // only while someone looks).
  bool LiveFrameWanted() const;
  // Any thread: the newest frame for the live view's pages: a 4-byte
  // big-endian length L, L bytes of overlay JSON, then the JPEG. A page
  // still receiving the previous frame gets only the newest one.
  void PublishLiveFrame(std::string message);
  // Serves until Stop() (or a signal if handle_signals). Returns OK on a
  // clean stop.
  Status Run();
  void Stop();
  // True once Stop() was requested (by a call, a signal or `quit` with
  // allow_quit).
  bool stopping() const;

  struct Impl;

 private:
  explicit Server(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// Engines that were still running a goal that ignores every signal when a
// Server was destroyed: their threads were left running (and that Server's
// memory with them). A process should then exit without waiting for them
// (scenekbd does, with _Exit, after its other threads are done).
int StuckEngines();

// A fresh random password (128 bits, decimal digits, like library(mqi)'s).
std::string GeneratePassword();
// Reads a password file: its first line, trailing whitespace stripped.
// Errors: missing/unreadable file, empty password.
Result<std::string> ReadPasswordFile(const std::string& path);

}  // namespace scenekb::server
