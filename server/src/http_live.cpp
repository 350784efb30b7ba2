#include "http_live.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <deque>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <string_view>
#include <vector>

#include "engine_pool.h"
#include "scenekb/prolog/knowledge_base.h"
#include "server_core.h"
#include "term_json.h"

namespace scenekb::server {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;
using Clock = std::chrono::steady_clock;

namespace {

constexpr size_t kMaxRequestBytes = 16 << 10;
constexpr size_t kMaxWsMessageBytes = 64 << 10;
constexpr size_t kMaxPendingUpdateBytes = size_t{16} << 20;
constexpr int kMaxGoalsInFlight = 4;
constexpr size_t kMaxPages = 64;  // open WebSockets
constexpr auto kHttpTimeout = std::chrono::seconds(30);
constexpr auto kStuckWrite = std::chrono::seconds(20);
constexpr auto kLoginLifetime = std::chrono::hours(12);
constexpr size_t kMaxLogins = 1024;
constexpr auto kTick = std::chrono::milliseconds(20);
constexpr int64_t kFrameIntervalNs = 100'000'000;  // at most 10 frames/s
// The first update of a page lists the changes of at most this many steps.
constexpr int kRecentSteps = 2000;
const char kCookie[] = "sk_session";

struct Asset {
  const char* name;
  const char* type;
  std::string_view body;
};
// The page: server/web/*, embedded at build time (CMake writes the list).
const Asset kAssets[] = {
#include "web_assets.inc"
};

const Asset* FindAsset(std::string_view name) {
  for (const Asset& a : kAssets) {
    if (name == a.name) return &a;
  }
  return nullptr;
}

// Beast 1.74 has its own string_view.
std::string_view Sv(beast::string_view s) { return {s.data(), s.size()}; }

std::string ExceptionJson(std::string_view atom) {
  std::string json = "{\"args\":[";
  AppendJsonString(&json, atom.data(), atom.size());
  json += "],\"functor\":\"exception\"}";
  return json;
}

std::string_view TrimNewline(std::string_view s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}

bool ConstantTimeEquals(std::string_view a, std::string_view b) {
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  for (size_t i = 0; i < a.size(); ++i) {
    diff |= static_cast<unsigned char>(a[i] ^ (i < b.size() ? b[i] : 0));
  }
  return diff == 0;
}

std::string UrlDecode(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  for (size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '+') {
      out.push_back(' ');
    } else if (s[i] == '%' && i + 2 < s.size() &&
               std::isxdigit(static_cast<unsigned char>(s[i + 1])) &&
               std::isxdigit(static_cast<unsigned char>(s[i + 2]))) {
      out.push_back(static_cast<char>(std::stoi(std::string(s.substr(i + 1, 2)), nullptr, 16)));
      i += 2;
    } else {
      out.push_back(s[i]);
    }
  }
  return out;
}

// The value of `name` in an application/x-www-form-urlencoded text.
std::optional<std::string> FormValue(std::string_view form, std::string_view name) {
  while (!form.empty()) {
    size_t amp = form.find('&');
    std::string_view pair = form.substr(0, amp);
    size_t eq = pair.find('=');
    if (UrlDecode(pair.substr(0, eq)) == name) {
      return eq == std::string_view::npos ? std::string() : UrlDecode(pair.substr(eq + 1));
    }
    if (amp == std::string_view::npos) break;
    form.remove_prefix(amp + 1);
  }
  return std::nullopt;
}

std::string CookieValue(std::string_view header) {
  while (!header.empty()) {
    size_t semi = header.find(';');
    std::string_view part = header.substr(0, semi);
    while (!part.empty() && part.front() == ' ') part.remove_prefix(1);
    std::string_view key = kCookie;
    if (part.size() > key.size() && part.substr(0, key.size()) == key && part[key.size()] == '=') {
      return std::string(part.substr(key.size() + 1));
    }
    if (semi == std::string_view::npos) break;
    header.remove_prefix(semi + 1);
  }
  return {};
}

std::string RandomHex(int bytes) {
  std::random_device rd;
  static const char kHex[] = "0123456789abcdef";
  std::string out;
  for (int i = 0; i < bytes; ++i) {
    unsigned v = rd() & 0xff;
    out.push_back(kHex[v >> 4]);
    out.push_back(kHex[v & 15]);
  }
  return out;
}

// The login form, with a message ("" = none).
std::string LoginPage(std::string_view message) {
  const Asset* a = FindAsset("login.html");
  std::string page(a ? a->body : "<form method=post action=/login><input name=password></form>");
  std::string escaped;
  for (char c : message) {
    if (c == '<')
      escaped += "&lt;";
    else if (c == '&')
      escaped += "&amp;";
    else
      escaped.push_back(c);
  }
  const std::string mark = "<!--MESSAGE-->";
  if (size_t at = page.find(mark); at != std::string::npos) page.replace(at, mark.size(), escaped);
  return page;
}

// A read-role MQI job on the shared pool, like a read-role client's
// run/2 (answer cache, policy cache, limits); `done(json)` runs on the
// Asio thread with the final reply (an MQI JSON term, no newline).
void SubmitRead(ServerCore* core, std::string text, std::function<void(std::string)> done) {
  if (core->answer_cache.enabled()) {
    std::string json;
    if (core->answer_cache.Lookup(Role::kRead, text, &json)) {
      asio::post(core->io,
                 [done = std::move(done), json = std::string(TrimNewline(json))] { done(json); });
      return;
    }
  }
  auto job = std::make_shared<Job>();
  job->id = core->next_job_id++;
  job->kind = Job::Kind::kRun;
  job->role = Role::kRead;
  job->policy_known = core->policy_cache.Find(Role::kRead, text);
  job->text = std::move(text);
  auto shared_done = std::make_shared<std::function<void(std::string)>>(std::move(done));
  asio::io_context* io = &core->io;
  job->sink = [io, shared_done](JobEvent&& ev) {
    std::string json;
    if (ev.kind == JobEvent::Kind::kControl) {
      json = ExceptionJson("not_a_goal");
    } else if ((ev.kind == JobEvent::Kind::kResult || ev.kind == JobEvent::Kind::kAckError) &&
               ev.final) {
      json = std::string(TrimNewline(ev.json));
    } else {
      return;
    }
    asio::post(*io, [shared_done, json = std::move(json)] { (*shared_done)(json); });
  };
  std::shared_ptr<Job> keep = job;
  if (!core->shared_queue->Push(std::move(job))) {
    asio::post(core->io, [shared_done] { (*shared_done)(ExceptionJson("connection_failed")); });
  }
}

}  // namespace

// ------------------------------------------------------------- LiveSocket

// One page's WebSocket: reads the page's requests, writes in order the
// queued texts, the merged updates, then the newest frame.
class LiveSocket : public std::enable_shared_from_this<LiveSocket> {
 public:
  LiveSocket(LiveView* live, beast::tcp_stream stream)
      : live_(live), ws_(std::move(stream)), id_(live->NextId()) {}

  uint64_t id() const { return id_; }

  void Run(http::request<http::string_body> req) {
    beast::get_lowest_layer(ws_).expires_never();  // the websocket's own timeouts from here
    websocket::stream_base::timeout t =
        websocket::stream_base::timeout::suggested(beast::role_type::server);
    t.handshake_timeout = std::chrono::seconds(10);
    t.idle_timeout = std::chrono::seconds(30);
    t.keep_alive_pings = true;
    ws_.set_option(t);
    ws_.read_message_max(kMaxWsMessageBytes);
    ws_.auto_fragment(false);  // one frame per message
    ws_.set_option(websocket::stream_base::decorator(
        [](websocket::response_type& res) { res.set(http::field::server, "scenekbd"); }));
    ws_.async_accept(req, [self = shared_from_this()](beast::error_code ec) {
      if (ec) return self->Fail("accept", ec);
      self->registered_ = true;
      self->live_->Register(self);  // queues the hello (and the last frame)
      self->DoRead();
    });
  }

  void SendText(std::string text) {
    if (closed_) return;
    texts_.push_back(std::make_shared<const std::string>(std::move(text)));
    Pump();
  }
  void SendUpdate(const std::string& reply) {
    if (closed_) return;
    update_bytes_ += reply.size();
    if (update_bytes_ > kMaxPendingUpdateBytes) {
      spdlog::warn("live view: page {} reads too slowly ({} MB of updates pending): closed", id_,
                   update_bytes_ >> 20);
      return Close();
    }
    updates_.push_back(reply);
    Pump();
  }
  void SendFrame(std::shared_ptr<const std::string> frame) {
    if (closed_) return;
    frame_ = std::move(frame);  // replaces a frame the page has not had yet
    Pump();
  }
  // Tick: a write stuck for too long closes the page.
  void CheckStuck(Clock::time_point now) {
    if (writing_ && now - write_started_ > kStuckWrite) {
      spdlog::warn("live view: page {} has not read for {} s: closed", id_,
                   std::chrono::duration_cast<std::chrono::seconds>(kStuckWrite).count());
      Close();
    }
  }
  void Close() {
    if (closed_) return;
    closed_ = true;
    beast::error_code ignored;
    beast::get_lowest_layer(ws_).socket().shutdown(tcp::socket::shutdown_both, ignored);
    beast::get_lowest_layer(ws_).close();
    if (registered_) live_->Unregister(id_);
    registered_ = false;
  }

 private:
  void Fail(const char* what, beast::error_code ec) {
    if (ec != websocket::error::closed && ec != asio::error::operation_aborted &&
        ec != beast::error::timeout && ec != asio::error::eof &&
        ec != asio::error::connection_reset) {
      spdlog::info("live view: page {}: {}: {}", id_, what, ec.message());
    }
    Close();
  }

  void DoRead() {
    ws_.async_read(in_, [self = shared_from_this()](beast::error_code ec, size_t) {
      if (ec) return self->Fail("read", ec);
      self->OnMessage();
      self->DoRead();
    });
  }

  void Error(const nlohmann::json& id, const std::string& what) {
    nlohmann::json m = {{"type", "error"}, {"id", id}, {"error", what}};
    SendText(m.dump());
  }

  void OnMessage() {
    std::string text = beast::buffers_to_string(in_.data());
    in_.consume(in_.size());
    if (!ws_.got_text()) return Error(nullptr, "binary messages are not understood");
    nlohmann::json m = nlohmann::json::parse(text, nullptr, false);
    if (m.is_discarded() || !m.is_object()) return Error(nullptr, "not a JSON object");
    nlohmann::json id = m.contains("id") ? m["id"] : nlohmann::json(nullptr);
    if (!id.is_null() && !id.is_number_integer()) return Error(nullptr, "id must be an integer");
    const std::string op =
        m.contains("op") && m["op"].is_string() ? m["op"].get<std::string>() : std::string();
    if (op != "query" && op != "state_at") return Error(id, "unknown op '" + op + "'");
    if (in_flight_ >= kMaxGoalsInFlight) {
      return Error(id,
                   "too many goals running (at most " + std::to_string(kMaxGoalsInFlight) + ")");
    }
    std::string command;
    int64_t step = 0;
    if (op == "query") {
      if (!m.contains("goal") || !m["goal"].is_string()) return Error(id, "goal must be a string");
      std::string goal = m["goal"].get<std::string>();
      while (!goal.empty() &&
             (std::isspace(static_cast<unsigned char>(goal.back())) || goal.back() == '.')) {
        goal.pop_back();
      }
      if (goal.empty()) return Error(id, "empty goal");
      // The goal's text inside an MQI run/2 command; whatever it parses to
      // runs under the read role's policy.
      command = "run((" + goal + "\n), -1)";
    } else {
      if (!m.contains("step") || !m["step"].is_number_integer()) {
        return Error(id, "step must be an integer");
      }
      step = m["step"].get<int64_t>();
      command = "run(state_at(" + std::to_string(step) + ", Facts), -1)";
    }
    ++in_flight_;
    std::weak_ptr<LiveSocket> weak = shared_from_this();
    SubmitRead(live_->core(), std::move(command), [weak, op, id, step](std::string reply) {
      auto self = weak.lock();
      if (!self) return;
      --self->in_flight_;
      std::string out = std::string("{\"type\":\"") + (op == "query" ? "answer" : "state_at") +
                        "\",\"id\":" + id.dump() +
                        (op == "state_at" ? ",\"step\":" + std::to_string(step) : "") +
                        ",\"reply\":" + reply + "}";
      self->SendText(std::move(out));
    });
  }

  void Pump() {
    if (writing_ || closed_ || !registered_) return;
    std::shared_ptr<const std::string> msg;
    bool binary = false;
    if (!texts_.empty()) {
      msg = std::move(texts_.front());
      texts_.pop_front();
    } else if (!updates_.empty()) {
      std::string text = "{\"type\":\"update\",\"replies\":[";
      for (size_t i = 0; i < updates_.size(); ++i) {
        if (i) text += ',';
        text += updates_[i];
      }
      text += "]}";
      updates_.clear();
      update_bytes_ = 0;
      msg = std::make_shared<const std::string>(std::move(text));
    } else if (frame_) {
      msg = std::move(frame_);
      frame_.reset();
      binary = true;
    } else {
      return;
    }
    writing_ = true;
    write_started_ = Clock::now();
    ws_.binary(binary);
    ws_.async_write(asio::buffer(*msg),
                    [self = shared_from_this(), msg](beast::error_code ec, size_t) {
                      self->writing_ = false;
                      if (ec) return self->Fail("write", ec);
                      self->Pump();
                    });
  }

  LiveView* live_;
  websocket::stream<beast::tcp_stream> ws_;
  uint64_t id_;
  beast::flat_buffer in_;
  bool registered_ = false;
  bool closed_ = false;
  bool writing_ = false;
  Clock::time_point write_started_{};
  int in_flight_ = 0;
  std::deque<std::shared_ptr<const std::string>> texts_;
  std::vector<std::string> updates_;
  size_t update_bytes_ = 0;
  std::shared_ptr<const std::string> frame_;
};

// ------------------------------------------------------------ HttpSession

namespace {

class HttpSession : public std::enable_shared_from_this<HttpSession> {
 public:
  HttpSession(LiveView* live, tcp::socket socket)
      : live_(live), stream_(std::move(socket)), buffer_(kMaxRequestBytes) {}

  void Run() { DoRead(); }

 private:
  using Request = http::request<http::string_body>;
  using Response = http::response<http::string_body>;

  void DoRead() {
    parser_.emplace();
    parser_->header_limit(kMaxRequestBytes);
    parser_->body_limit(kMaxRequestBytes);
    stream_.expires_after(kHttpTimeout);
    http::async_read(
        stream_, buffer_, *parser_,
        [self = shared_from_this()](beast::error_code ec, size_t) { self->OnRead(ec); });
  }

  void OnRead(beast::error_code ec) {
    if (ec == http::error::end_of_stream || ec == beast::error::timeout ||
        ec == asio::error::operation_aborted || ec == asio::error::connection_reset) {
      return Shutdown();
    }
    if (ec) {
      // A malformed or oversized request: say so, then close.
      bool too_big = ec == http::error::body_limit || ec == http::error::header_limit ||
                     ec == http::error::buffer_overflow;
      auto res = std::make_shared<Response>(
          too_big ? http::status::payload_too_large : http::status::bad_request, 11);
      res->set(http::field::content_type, "text/plain; charset=utf-8");
      res->body() = (too_big ? "request too large: " : "bad request: ") + ec.message() + "\n";
      res->keep_alive(false);
      return Write(res);
    }
    Request req = parser_->release();
    if (websocket::is_upgrade(req)) return Upgrade(std::move(req));
    Handle(req);
  }

  void Upgrade(Request req) {
    if (req.target() != "/ws")
      return Write(Plain(req, http::status::not_found, "no such socket\n"));
    if (!live_->LoggedIn(std::string(Sv(req[http::field::cookie])))) {
      return Write(Plain(req, http::status::unauthorized, "log in first\n"));
    }
    if (live_->pages() >= kMaxPages) {
      return Write(Plain(req, http::status::service_unavailable,
                         "too many pages open (" + std::to_string(kMaxPages) + ")\n"));
    }
    // Pages of other sites may not open it (the cookie is SameSite=Strict
    // too): the Origin's host must be this Host.
    std::string_view origin = Sv(req[http::field::origin]);
    if (!origin.empty()) {
      size_t scheme = origin.find("://");
      std::string_view host = scheme == std::string_view::npos ? origin : origin.substr(scheme + 3);
      if (host != Sv(req[http::field::host])) {
        return Write(Plain(req, http::status::forbidden, "cross-origin socket refused\n"));
      }
    }
    std::make_shared<LiveSocket>(live_, std::move(stream_))->Run(std::move(req));
  }

  std::shared_ptr<Response> Plain(const Request& req, http::status status, std::string body,
                                  const char* type = "text/plain; charset=utf-8") {
    auto res = std::make_shared<Response>(status, req.version());
    res->set(http::field::server, "scenekbd");
    res->set(http::field::content_type, type);
    res->set(http::field::cache_control, "no-store");
    res->set("X-Content-Type-Options", "nosniff");
    res->set("X-Frame-Options", "DENY");
    res->body() = std::move(body);
    res->keep_alive(req.keep_alive());
    res->prepare_payload();
    return res;
  }

  std::shared_ptr<Response> LoggedInRedirect(const Request& req) {
    auto res = Plain(req, http::status::see_other, "");
    res->set(http::field::location, "/");
    res->set(http::field::set_cookie, std::string(kCookie) + "=" + live_->NewLogin() +
                                          "; Path=/; HttpOnly; SameSite=Strict");
    return res;
  }

  void Handle(const Request& req) {
    std::string_view target = Sv(req.target());
    size_t q = target.find('?');
    std::string_view path = target.substr(0, q);
    std::string_view query = q == std::string_view::npos ? "" : target.substr(q + 1);
    const bool get = req.method() == http::verb::get;
    const char* html = "text/html; charset=utf-8";

    if (path == "/" || path == "/index.html") {
      if (!get) return Write(Plain(req, http::status::method_not_allowed, "GET only\n"));
      if (auto token = FormValue(query, "token")) {
        if (live_->CheckPassword(*token)) return Write(LoggedInRedirect(req));
        return Write(Plain(req, http::status::unauthorized, LoginPage("wrong password"), html));
      }
      if (live_->LoggedIn(std::string(Sv(req[http::field::cookie])))) {
        const Asset* page = FindAsset("index.html");
        return Write(Plain(req, http::status::ok, std::string(page->body), page->type));
      }
      return Write(Plain(req, http::status::ok, LoginPage(""), html));
    }
    if (path == "/login") {
      if (req.method() != http::verb::post) {
        return Write(Plain(req, http::status::method_not_allowed, "POST only\n"));
      }
      auto pw = FormValue(req.body(), "password");
      if (pw && live_->CheckPassword(*pw)) return Write(LoggedInRedirect(req));
      return Write(Plain(req, http::status::unauthorized, LoginPage("wrong password"), html));
    }
    if (path == "/logout") {
      if (req.method() != http::verb::post) {
        return Write(Plain(req, http::status::method_not_allowed, "POST only\n"));
      }
      live_->Logout(std::string(Sv(req[http::field::cookie])));
      auto res = Plain(req, http::status::see_other, "");
      res->set(http::field::location, "/");
      res->set(http::field::set_cookie, std::string(kCookie) + "=; Path=/; Max-Age=0");
      return Write(res);
    }
    if (path == "/favicon.ico") return Write(Plain(req, http::status::no_content, ""));
    if (path.size() > 1 && path != "/login.html") {
      if (const Asset* a = FindAsset(path.substr(1))) {
        if (!get) return Write(Plain(req, http::status::method_not_allowed, "GET only\n"));
        return Write(Plain(req, http::status::ok, std::string(a->body), a->type));
      }
    }
    return Write(Plain(req, http::status::not_found, "not found\n"));
  }

  void Write(std::shared_ptr<Response> res) {
    stream_.expires_after(kHttpTimeout);
    http::async_write(stream_, *res,
                      [self = shared_from_this(), res](beast::error_code ec, size_t) {
                        if (ec || res->need_eof()) return self->Shutdown();
                        self->DoRead();
                      });
  }

  void Shutdown() {
    beast::error_code ignored;
    stream_.socket().shutdown(tcp::socket::shutdown_send, ignored);
    stream_.close();
  }

  LiveView* live_;
  beast::tcp_stream stream_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::string_body>> parser_;
};

}  // namespace

// --------------------------------------------------------------- LiveView

LiveView::LiveView(ServerCore* core) : core_(core), ticker_(core->io) {}

LiveView::~LiveView() = default;

Result<std::unique_ptr<LiveView>> LiveView::Create(ServerCore* core, const std::string& listen) {
  // A bare port is on the loopback interface.
  auto ep = ParseListenAddress(
      listen.find(':') == std::string::npos ? "127.0.0.1:" + listen : listen, "--http");
  if (!ep.ok()) return ep.status();
  std::unique_ptr<LiveView> live(new LiveView(core));
  boost::system::error_code ec;
  live->acceptor_ = std::make_unique<tcp::acceptor>(core->io);
  live->acceptor_->open(ep->protocol(), ec);
  if (!ec) live->acceptor_->set_option(tcp::acceptor::reuse_address(true), ec);
  if (!ec) live->acceptor_->bind(ep.value(), ec);
  if (!ec) live->acceptor_->listen(asio::socket_base::max_listen_connections, ec);
  if (ec) return Status::Unavailable("cannot listen on " + listen + " (--http): " + ec.message());
  live->port_ = live->acceptor_->local_endpoint().port();
  return live;
}

void LiveView::Start() {
  Accept();
  Tick();
}

void LiveView::Stop() {
  stopped_ = true;
  boost::system::error_code ignored;
  if (acceptor_) acceptor_->close(ignored);
  ticker_.cancel();
  for (auto& s : Pages()) s->Close();
  sockets_.clear();
}

void LiveView::Accept() {
  acceptor_->async_accept([this](const boost::system::error_code& ec, tcp::socket s) {
    if (ec) {
      if (ec != asio::error::operation_aborted && !stopped_) {
        spdlog::warn("live view accept: {}", ec.message());
        Accept();
      }
      return;
    }
    std::make_shared<HttpSession>(this, std::move(s))->Run();
    Accept();
  });
}

bool LiveView::CheckPassword(const std::string& password) const {
  return !core_->options.read_password.empty() &&
         ConstantTimeEquals(password, core_->options.read_password);
}

std::string LiveView::NewLogin() {
  auto now = Clock::now();
  std::erase_if(logins_, [&](const auto& kv) { return kv.second < now; });
  if (logins_.size() >= kMaxLogins) {
    auto oldest =
        std::min_element(logins_.begin(), logins_.end(),
                         [](const auto& a, const auto& b) { return a.second < b.second; });
    logins_.erase(oldest);
  }
  std::string id = RandomHex(16);
  logins_[id] = now + kLoginLifetime;
  return id;
}

bool LiveView::LoggedIn(const std::string& cookie_header) {
  std::string id = CookieValue(cookie_header);
  if (id.empty()) return false;
  auto it = logins_.find(id);
  if (it == logins_.end()) return false;
  if (it->second < Clock::now()) {
    logins_.erase(it);
    return false;
  }
  return true;
}

void LiveView::Logout(const std::string& cookie_header) {
  logins_.erase(CookieValue(cookie_header));
}

void LiveView::Register(const std::shared_ptr<LiveSocket>& socket) {
  sockets_[socket->id()] = socket;
  pages_ = static_cast<int>(sockets_.size());
  nlohmann::json hello = {{"type", "hello"},
                          {"frames", core_->options.http_frames},
                          {"source", core_->options.http_source}};
  socket->SendText(hello.dump());
  if (last_frame_) socket->SendFrame(last_frame_);
  // A new page gets the whole current state and the recent changes (the
  // pages open already ignore the changes they have).
  want_recent_ = true;
  seen_seq_ = ~uint64_t{0};
}

std::vector<std::shared_ptr<LiveSocket>> LiveView::Pages() {
  std::vector<std::shared_ptr<LiveSocket>> out;
  out.reserve(sockets_.size());
  for (auto& [id, weak] : sockets_) {
    if (auto s = weak.lock()) out.push_back(std::move(s));
  }
  return out;
}

void LiveView::Unregister(uint64_t id) {
  sockets_.erase(id);
  pages_ = static_cast<int>(sockets_.size());
}

bool LiveView::FrameWanted() const {
  if (pages_.load() == 0) return false;
  int64_t now =
      std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch()).count();
  return now - last_frame_ns_.load() >= kFrameIntervalNs;
}

void LiveView::PublishFrame(std::string message) {
  last_frame_ns_ =
      std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch()).count();
  auto frame = std::make_shared<const std::string>(std::move(message));
  asio::post(core_->io, [this, frame] {
    if (stopped_) return;
    last_frame_ = frame;
    for (auto& s : Pages()) s->SendFrame(frame);
  });
}

void LiveView::Tick() {
  ticker_.expires_after(kTick);
  ticker_.async_wait([this](const boost::system::error_code& ec) {
    if (ec || stopped_) return;
    if (!sockets_.empty()) {
      auto now = Clock::now();
      for (auto& s : Pages()) s->CheckStuck(now);
      StartUpdate();
    }
    Tick();
  });
}

// One read-role goal per commit: the current state (state_at(now)) and the
// changes since the last update (holds/3 of the steps in between), shared by
// every page.
void LiveView::StartUpdate() {
  if (update_running_ || Clock::now() < update_retry_at_) return;
  const uint64_t seq = prolog::KbCommitSequence();
  if ((seq & 1) != 0 || seq == seen_seq_) return;  // a commit is running, or nothing new
  seen_seq_ = seq;
  update_running_ = true;
  const std::string lo = std::to_string(want_recent_ ? -1 : next_lo_);
  want_recent_ = false;
  // Changes at step S: facts whose interval starts at S (added) or whose
  // last step was S - 1 (removed at S; steps are consecutive).
  std::string goal =
      "run((now(T), (stamp(F0, _) -> true ; F0 = -1), (stamp(T, S) -> true ; S = 0), "
      "state_at(T, Facts), Lo is max(" +
      lo + ", max(F0, T - " + std::to_string(kRecentSteps) +
      ")), findall(c(F, From, To), ((between(Lo, T, From), holds(F, From, To)) ; "
      "(L1 is Lo - 1, T1 is T - 1, between(L1, T1, To), holds(F, From, To))), Changes)), -1)";
  SubmitRead(core_, std::move(goal), [this](std::string json) { OnUpdateReply(std::move(json)); });
}

void LiveView::OnUpdateReply(std::string json) {
  update_running_ = false;
  if (stopped_) return;
  // true([[T = Step, ...]]): Step is where the next update's changes start.
  const nlohmann::json reply = nlohmann::json::parse(json, nullptr, false);
  int64_t step = -2;
  auto array_at = [](const nlohmann::json& j, size_t i) -> const nlohmann::json* {
    return j.is_array() && j.size() > i ? &j[i] : nullptr;
  };
  if (reply.is_object() && reply.contains("functor") && reply["functor"] == "true" &&
      reply.contains("args")) {
    const nlohmann::json* solutions = array_at(reply["args"], 0);
    const nlohmann::json* first = solutions ? array_at(*solutions, 0) : nullptr;
    for (const auto& b : first ? *first : nlohmann::json::array()) {
      const nlohmann::json* args = b.is_object() && b.contains("args") ? &b["args"] : nullptr;
      const nlohmann::json* name = args ? array_at(*args, 0) : nullptr;
      const nlohmann::json* value = args ? array_at(*args, 1) : nullptr;
      if (name && value && *name == "T" && value->is_number_integer()) {
        step = value->get<int64_t>();
      }
    }
  }
  if (step == -2) {
    // Tried again a second later; logged at most once a minute.
    auto now = Clock::now();
    if (now - last_update_warning_ > std::chrono::minutes(1)) {
      last_update_warning_ = now;
      spdlog::warn("live view: the update goal failed: {}", json.substr(0, 300));
    }
    seen_seq_ = ~uint64_t{0};
    update_retry_at_ = now + std::chrono::seconds(1);
    return;
  }
  next_lo_ = step + 1;
  for (auto& s : Pages()) s->SendUpdate(json);
}

}  // namespace scenekb::server
