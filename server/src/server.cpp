#include "scenekb/server/server.h"

#include <spdlog/spdlog.h>
#include <sys/stat.h>
#include <unistd.h>

#include <utility>  // before Asio: Boost 1.74 awaitable.hpp needs std::exchange

#include <boost/asio.hpp>
#include <algorithm>
#include <chrono>
#include <fstream>
#include <random>
#include <thread>

#include "engine_pool.h"
#include "http_live.h"
#include "scenekb/prolog/runtime.h"
#include "server_core.h"
#include "session.h"

namespace scenekb::server {

namespace asio = boost::asio;
using asio::ip::tcp;

namespace {
std::atomic<int> g_stuck_engines{0};
}  // namespace

int StuckEngines() { return g_stuck_engines.load(); }

// ------------------------------------------------------------- ServerCore

Result<tcp::endpoint> ParseListenAddress(const std::string& listen, const std::string& option) {
  auto colon = listen.rfind(':');
  if (colon == std::string::npos) {
    return Status::InvalidArgument(option + " wants HOST:PORT, got '" + listen + "'");
  }
  std::string host = listen.substr(0, colon);
  if (host.size() > 2 && host.front() == '[' && host.back() == ']') {
    host = host.substr(1, host.size() - 2);
  }
  char* end = nullptr;
  long port = std::strtol(listen.c_str() + colon + 1, &end, 10);
  if (end == listen.c_str() + colon + 1 || *end != '\0' || port < 0 || port > 65535) {
    return Status::InvalidArgument("bad port in " + option + " '" + listen + "'");
  }
  boost::system::error_code ec;
  auto addr = asio::ip::make_address(host == "localhost" || host.empty() ? "127.0.0.1" : host, ec);
  if (ec) return Status::InvalidArgument("bad address '" + host + "': " + ec.message());
  return tcp::endpoint(addr, static_cast<uint16_t>(port));
}

std::shared_ptr<Worker> ServerCore::NewDedicatedWorker(uint64_t session_id) {
  // The limit counts live admin sessions; engines still winding down after
  // their session closed are bounded separately, so a client that connects
  // serially faster than threads exit is not refused.
  if (admin_sessions >= options.max_admin_engines ||
      static_cast<int>(retired.size()) >= options.max_admin_engines) {
    ReapRetired();
    if (admin_sessions >= options.max_admin_engines ||
        static_cast<int>(retired.size()) >= options.max_admin_engines) {
      return nullptr;
    }
  }
  ++admin_sessions;
  auto worker = std::make_shared<Worker>(std::make_shared<JobQueue>(), &supervisor, &policy_cache,
                                         &answer_cache, &limits,
                                         "scenekb_conn" + std::to_string(session_id) + "_goal");
  // Join it as soon as its thread is done (the thread only returns then).
  worker->MakeDedicated([this] { boost::asio::post(io, [this] { ReapRetired(); }); });
  worker->Start();
  return worker;
}

void ServerCore::RetireWorker(std::shared_ptr<Worker> worker) {
  if (!worker) return;
  --admin_sessions;
  worker->queue()->Close();
  retired.push_back(std::move(worker));
  ReapRetired();
}

void ServerCore::ReapRetired() {
  std::erase_if(retired, [](const std::shared_ptr<Worker>& w) {
    if (!w->exited()) return false;
    w->Join();  // the engine is gone already: the thread is returning
    return true;
  });
}

void ServerCore::RemoveSession(uint64_t id) { sessions.erase(id); }

std::shared_ptr<Worker> ServerCore::NewPoolWorker() {
  int n = static_cast<int>(pool.size()) + replaced_engines + 1;
  auto w = std::make_shared<Worker>(shared_queue, &supervisor, &policy_cache, &answer_cache,
                                    &limits, "scenekb_engine_" + std::to_string(n));
  w->Start();
  return w;
}

void ServerCore::ReplaceAbandoned(std::shared_ptr<Worker> worker) {
  std::erase(pool, worker);
  abandoned.push_back(std::move(worker));
  ReapAbandoned();
  if (stopping) return;
  if (static_cast<int>(abandoned.size()) > kMaxAbandoned) {
    spdlog::error("{} engines are stuck in goals that ignore their time limit: not replacing "
                  "another ({} shared engines left)",
                  abandoned.size(), pool.size());
    return;
  }
  ++replaced_engines;
  pool.push_back(NewPoolWorker());
}

void ServerCore::ReapAbandoned() {
  std::erase_if(abandoned, [](const std::shared_ptr<Worker>& w) {
    if (!w->exited()) return false;
    w->Join();
    return true;
  });
}

void ServerCore::RequestStop() {
  if (stopping.exchange(true)) return;
  asio::post(io, [this] {
    if (on_stop) on_stop();
  });
}

// ------------------------------------------------------------ Server::Impl

struct Server::Impl {
  ServerCore core;
  std::unique_ptr<tcp::acceptor> tcp_acceptor;
  std::unique_ptr<asio::local::stream_protocol::acceptor> unix_acceptor;
  asio::signal_set signals{core.io};
  asio::steady_timer reaper{core.io};
  asio::steady_timer ticker{core.io};
  std::unique_ptr<LiveView> live;  // --http
  uint16_t port = 0;
  bool started_threads = false;

  void AcceptTcp() {
    tcp_acceptor->async_accept([this](const boost::system::error_code& ec, tcp::socket s) {
      if (ec) {
        if (ec != asio::error::operation_aborted && !core.stopping) {
          spdlog::warn("accept: {}", ec.message());
          AcceptTcp();
        }
        return;
      }
      boost::system::error_code e2;
      Session::Socket gs(core.io);
      int family = s.local_endpoint(e2).protocol().family();
      gs.assign(asio::generic::stream_protocol(family, IPPROTO_TCP), s.release(), e2);
      if (!e2) StartSession(std::move(gs), true);
      AcceptTcp();
    });
  }

  void AcceptUnix() {
    unix_acceptor->async_accept(
        [this](const boost::system::error_code& ec, asio::local::stream_protocol::socket s) {
          if (ec) {
            if (ec != asio::error::operation_aborted && !core.stopping) {
              spdlog::warn("accept (unix): {}", ec.message());
              AcceptUnix();
            }
            return;
          }
          boost::system::error_code e2;
          Session::Socket gs(core.io);
          gs.assign(asio::generic::stream_protocol(AF_UNIX, 0), s.release(), e2);
          if (!e2) StartSession(std::move(gs), false);
          AcceptUnix();
        });
  }

  void StartSession(Session::Socket socket, bool is_tcp) {
    // Connections that have not sent the password yet have their own small
    // limit (max_connections counts authenticated sessions only): when it
    // is reached the oldest of them is closed to make room, so idle or
    // slow sockets can neither take a real client's slot nor keep a new
    // client from authenticating.
    while (core.unauthed_sessions.load() >= core.options.max_unauthenticated &&
           !core.pending_auth.empty()) {
      auto oldest = core.pending_auth.front().lock();
      core.pending_auth.pop_front();
      if (oldest && oldest->CloseIfUnauthenticated()) {
        spdlog::info("session {}: closed to make room ({} connections still to authenticate)",
                     oldest->id(), core.options.max_unauthenticated);
      }
    }
    uint64_t id = core.next_session_id++;
    auto session = std::make_shared<Session>(&core, std::move(socket), id, is_tcp);
    core.sessions[id] = session;
    std::erase_if(core.pending_auth, [](const std::weak_ptr<Session>& w) { return w.expired(); });
    core.pending_auth.push_back(session);
    session->Start();
  }

  // Heartbeats for long run/2 queries: one tick for all sessions.
  void Tick() {
    double period = std::clamp(core.options.heartbeat_s / 4, 0.01, 0.5);
    ticker.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(period)));
    ticker.async_wait([this](const boost::system::error_code& ec) {
      if (ec) return;
      auto now = std::chrono::steady_clock::now();
      std::vector<std::shared_ptr<Session>> live;
      live.reserve(core.sessions.size());
      for (auto& [id, weak] : core.sessions) {
        if (auto s = weak.lock()) live.push_back(std::move(s));
      }
      for (auto& s : live) s->Heartbeat(now);  // may close (and remove) s
      Tick();
    });
  }

  // Backstop for ReapRetired (normally run as each dedicated worker exits).
  void Reap() {
    reaper.expires_after(std::chrono::milliseconds(500));
    reaper.async_wait([this](const boost::system::error_code& ec) {
      if (ec) return;
      core.ReapRetired();
      core.ReapAbandoned();
      Reap();
    });
  }

  void DoStop() {
    boost::system::error_code ignored;
    if (tcp_acceptor) tcp_acceptor->close(ignored);
    if (unix_acceptor) {
      unix_acceptor->close(ignored);
      ::unlink(core.options.unix_path.c_str());
    }
    if (live) live->Stop();
    signals.cancel(ignored);
    reaper.cancel();
    ticker.cancel();
    auto sessions = core.sessions;
    for (auto& [id, weak] : sessions) {
      if (auto s = weak.lock()) s->Shutdown();
    }
    core.io.stop();
  }

  // Every running goal was aborted (DoStop); a goal that ignores that too
  // (signals blocked) does not hold up the shutdown: its thread is left
  // running after a grace period and counted in StuckEngines().
  void JoinEngines() {
    if (!started_threads) return;
    core.shared_queue->Close();
    for (auto& w : core.retired) w->queue()->Close();
    std::chrono::milliseconds grace(2000);
    int stuck = 0;
    for (auto* list : {&core.pool, &core.retired, &core.abandoned}) {
      for (auto& w : *list) {
        if (!w->JoinFor(grace)) ++stuck;
        grace = std::chrono::milliseconds(100);  // the others had as long
      }
      list->clear();
    }
    if (stuck > 0) {
      spdlog::warn("{} engine(s) still running a goal that ignores signals: not waiting", stuck);
      g_stuck_engines += stuck;
    } else {
      core.supervisor.Stop();  // (with stuck engines, the supervisor keeps signalling them)
    }
    started_threads = false;
  }
};

Server::Server(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

Server::~Server() {
  Stop();
  if (!impl_->core.io.stopped()) {
    // Run() was never called or did not finish: drive the shutdown here.
    impl_->core.io.restart();
    impl_->core.io.poll();
  }
  int stuck = StuckEngines();
  impl_->JoinEngines();
  if (StuckEngines() > stuck) {
    // Detached threads still use the server's tables: keep them (the
    // process is about to exit; see StuckEngines()).
    (void)impl_.release();
  }
}

Result<std::unique_ptr<Server>> Server::Create(const ServerOptions& options) {
  if (!prolog::Runtime::IsInitialized()) {
    return Status::Internal("the Prolog runtime is not initialised");
  }
  if (options.read_password.empty()) return Status::InvalidArgument("no read password");
  if (options.listen.empty() && options.unix_path.empty()) {
    return Status::InvalidArgument("neither a TCP address nor a Unix socket to listen on");
  }
  if (options.engines < 1) return Status::InvalidArgument("--engines must be >= 1");
  if (!(options.query_timeout_s > 0)) {
    return Status::InvalidArgument("the query time limit must be > 0 seconds");
  }
  auto impl = std::make_unique<Impl>();
  ServerCore& core = impl->core;
  core.options = options;
  core.limits.query_timeout_s = options.query_timeout_s;
  core.limits.max_answer_bytes = options.max_answer_bytes;
  core.limits.stack_limit_bytes = options.stack_limit_bytes;
  core.answer_cache.set_enabled(options.answer_cache);

  {
    static std::once_flag once;
    static std::string error;
    std::call_once(once, [] {
      prolog::ThreadEngine engine;
      error = engine.ok() ? InstallProlog() : engine.status().ToString();
    });
    if (!error.empty()) return Status::Internal(error);
  }

  boost::system::error_code ec;
  if (!options.listen.empty()) {
    auto ep = ParseListenAddress(options.listen, "--listen");
    if (!ep.ok()) return ep.status();
    impl->tcp_acceptor = std::make_unique<tcp::acceptor>(core.io);
    impl->tcp_acceptor->open(ep->protocol(), ec);
    if (!ec) impl->tcp_acceptor->set_option(tcp::acceptor::reuse_address(true), ec);
    if (!ec) impl->tcp_acceptor->bind(ep.value(), ec);
    if (!ec) impl->tcp_acceptor->listen(asio::socket_base::max_listen_connections, ec);
    if (ec) {
      return Status::Unavailable("cannot listen on " + options.listen + ": " + ec.message());
    }
    impl->port = impl->tcp_acceptor->local_endpoint().port();
  }
  if (!options.unix_path.empty()) {
    ::unlink(options.unix_path.c_str());
    asio::local::stream_protocol::endpoint ep(options.unix_path);
    impl->unix_acceptor = std::make_unique<asio::local::stream_protocol::acceptor>(core.io);
    impl->unix_acceptor->open(ep.protocol(), ec);
    if (!ec) impl->unix_acceptor->bind(ep, ec);
    if (!ec) impl->unix_acceptor->listen(asio::socket_base::max_listen_connections, ec);
    if (ec) {
      return Status::Unavailable("cannot listen on " + options.unix_path + ": " + ec.message());
    }
    ::chmod(options.unix_path.c_str(), 0600);
  }

  core.supervisor.set_on_abandon([&core](std::shared_ptr<Worker> w) {
    asio::post(core.io, [&core, w = std::move(w)]() mutable { core.ReplaceAbandoned(std::move(w)); });
  });
  core.supervisor.set_atom_space_limit(options.max_atom_space_growth_bytes);
  core.supervisor.Start();
  for (int i = 0; i < options.engines; ++i) core.pool.push_back(core.NewPoolWorker());
  impl->started_threads = true;
  if (!options.http_listen.empty()) {
    auto live = LiveView::Create(&core, options.http_listen);
    if (!live.ok()) return live.status();
    impl->live = std::move(live).value();
    impl->live->Start();
  }
  Impl* raw = impl.get();
  core.on_stop = [raw] { raw->DoStop(); };
  if (impl->tcp_acceptor) impl->AcceptTcp();
  if (impl->unix_acceptor) impl->AcceptUnix();
  if (options.handle_signals) {
    impl->signals.add(SIGINT);
    impl->signals.add(SIGTERM);
    impl->signals.async_wait([raw](const boost::system::error_code& e, int sig) {
      if (e) return;
      spdlog::info("signal {}: shutting down", sig);
      raw->core.RequestStop();
    });
  }
  impl->Reap();
  impl->Tick();
  return std::unique_ptr<Server>(new Server(std::move(impl)));
}

uint16_t Server::tcp_port() const { return impl_->port; }

uint16_t Server::http_port() const { return impl_->live ? impl_->live->port() : 0; }

bool Server::LiveFrameWanted() const { return impl_->live && impl_->live->FrameWanted(); }

void Server::PublishLiveFrame(std::string message) {
  if (impl_->live) impl_->live->PublishFrame(std::move(message));
}

Status Server::Run() {
  impl_->core.io.run();
  return Status::Ok();
}

void Server::Stop() { impl_->core.RequestStop(); }

bool Server::stopping() const { return impl_->core.stopping; }

std::string GeneratePassword() {
  std::random_device rd;
  std::string pw;
  for (int i = 0; i < 4; ++i) pw += std::to_string(rd());
  return pw;
}

Result<std::string> ReadPasswordFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return Status::NotFound("cannot read password file " + path);
  std::string line;
  std::getline(in, line);
  while (!line.empty() && std::isspace(static_cast<unsigned char>(line.back()))) line.pop_back();
  if (line.empty()) return Status::InvalidArgument("password file " + path + " is empty");
  return line;
}

}  // namespace scenekb::server
