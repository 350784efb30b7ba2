// The live view (scenekbd --http ADDR:PORT): one page in the browser that
// shows what the robot sees and believes, served by Boost.Beast (HTTP +
// WebSocket) on the server's Asio io_context.
//
//   GET /            the page when logged in, else the login form;
//                    /?token=PASSWORD logs in and redirects to /
//   POST /login      form field `password` (the read role's): a session
//                    cookie, or 401 and the form again
//   GET /live.js /live.css   the page's script and style (no data)
//   GET /ws          WebSocket (session cookie required)
//
// Only the read role exists here: the page's goals are read-role MQI jobs
// on the server's shared engine pool (the same Job, policy and answer
// cache as a read-role MQI client); the write and admin passwords are
// never accepted.
//
// WebSocket messages, server -> page (JSON text unless noted):
//   {"type":"hello","frames":B,"source":S}
//   {"type":"update","replies":[R...]}   R = the MQI reply of the update
//       goal (now, stamp, first step, state_at(now), the changes since the
//       last update from holds/3); several when the page was slow to read
//       (a page never misses a change: updates are merged, not dropped)
//   {"type":"answer","id":N,"reply":R}   a query box goal's reply
//   {"type":"state_at","id":N,"step":T,"reply":R}
//   {"type":"error","id":N,"error":TEXT}
//   binary: a frame: 4-byte big-endian length L, L bytes of overlay JSON,
//       then the JPEG (only the newest frame waits for a slow page)
// page -> server: {"op":"query","id":N,"goal":TEXT},
//   {"op":"state_at","id":N,"step":T}.
//
// Bounds: requests of at most 16 KB, WebSocket messages of at most 64 KB,
// 64 pages open, 4 goals per page in flight, a page whose pending updates pass 16 MB or
// whose write is stuck for 20 s is closed; Beast timeouts on every stream
// (HTTP 30 s per request, WebSocket handshake 10 s and idle 30 s with
// pings).
//
// Thread-safety: everything runs on the Asio thread except FrameWanted()
// and PublishFrame() (any thread).
#pragma once

// clang-format off
#include <utility>  // before Asio: Boost 1.74 awaitable.hpp needs std::exchange
#include <boost/asio.hpp>
// clang-format on

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "scenekb/status.h"

namespace scenekb::server {

struct ServerCore;
class LiveSocket;

class LiveView {
 public:
  // Binds `listen` (HOST:PORT). Asio thread (or before Run).
  static Result<std::unique_ptr<LiveView>> Create(ServerCore* core, const std::string& listen);
  ~LiveView();

  uint16_t port() const { return port_; }
  void Start();
  void Stop();

  // Any thread: a page is open and the last frame is at least 100 ms old
  // (frames go out at most 10 per second).
  bool FrameWanted() const;
  // Any thread: the newest frame message (see the header comment).
  void PublishFrame(std::string message);

  // For the sessions (Asio thread).
  ServerCore* core() const { return core_; }
  bool CheckPassword(const std::string& password) const;
  std::string NewLogin();                           // a session id for a cookie
  bool LoggedIn(const std::string& cookie_header);  // the Cookie header holds a live id
  void Logout(const std::string& cookie_header);
  void Register(const std::shared_ptr<LiveSocket>& socket);
  void Unregister(uint64_t id);
  uint64_t NextId() { return next_id_++; }
  size_t pages() const { return sockets_.size(); }

 private:
  explicit LiveView(ServerCore* core);
  void Accept();
  void Tick();
  void StartUpdate();
  void OnUpdateReply(std::string json);
  std::vector<std::shared_ptr<LiveSocket>> Pages();  // the open pages

  ServerCore* core_;
  std::unique_ptr<boost::asio::ip::tcp::acceptor> acceptor_;
  boost::asio::steady_timer ticker_;
  uint16_t port_ = 0;
  bool stopped_ = false;
  uint64_t next_id_ = 1;
  std::unordered_map<uint64_t, std::weak_ptr<LiveSocket>> sockets_;
  std::unordered_map<std::string, std::chrono::steady_clock::time_point> logins_;  // id -> expiry

  // Updates: one read-role goal per commit (whatever the number of pages).
  uint64_t seen_seq_ = 0;    // KbCommitSequence() of the last update
  int64_t next_lo_ = -1;     // first step whose changes the next update reads
  bool want_recent_ = true;  // a new page: the next update reads the recent history
  bool update_running_ = false;
  std::chrono::steady_clock::time_point update_retry_at_{};  // after a failed update
  std::chrono::steady_clock::time_point last_update_warning_{};

  std::atomic<int> pages_{0};
  std::atomic<int64_t> last_frame_ns_{0};
  std::shared_ptr<const std::string> last_frame_;
};

}  // namespace scenekb::server
