#include "session.h"

#include <netinet/in.h>
#include <netinet/tcp.h>
#include <spdlog/spdlog.h>
#include <sys/socket.h>

#include <cctype>
#include <cstdlib>
#include <cstring>

#include "server_core.h"
#include "term_json.h"

namespace scenekb::server {

namespace asio = boost::asio;

namespace {

constexpr size_t kMaxPipelined = 64;  // frames buffered while a command waits

const char kTrueEmpty[] = "{\"args\":[[[]]],\"functor\":\"true\"}\n";

std::string ExceptionAtomJson(const char* atom) {
  std::string json = "{\"args\":[";
  AppendJsonString(&json, atom, std::strlen(atom));
  json += "],\"functor\":\"exception\"}\n";
  return json;
}

std::string_view TrimLeft(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  return s;
}

// `word` followed only by optional blanks, '.', blanks.
bool IsBareCommand(std::string_view s, std::string_view word) {
  s = TrimLeft(s);
  if (s.substr(0, word.size()) != word) return false;
  s.remove_prefix(word.size());
  s = TrimLeft(s);
  if (s.empty() || s.front() != '.') return false;
  s.remove_prefix(1);
  return TrimLeft(s).empty();
}

bool StartsWith(std::string_view s, std::string_view prefix) {
  return TrimLeft(s).substr(0, prefix.size()) == prefix;
}

// async_result(T): T a number, -1 or a variable. Returns false when the
// argument is something else (the generic parser then decides).
bool ParseAsyncResult(std::string_view s, double* timeout) {
  s = TrimLeft(s);
  constexpr std::string_view kHead = "async_result(";
  if (s.substr(0, kHead.size()) != kHead) return false;
  s.remove_prefix(kHead.size());
  size_t close = s.find(')');
  if (close == std::string_view::npos) return false;
  std::string arg(TrimLeft(s.substr(0, close)));
  while (!arg.empty() && std::isspace(static_cast<unsigned char>(arg.back()))) arg.pop_back();
  std::string_view rest = TrimLeft(s.substr(close + 1));
  if (rest.empty() || rest.front() != '.' || !TrimLeft(rest.substr(1)).empty()) return false;
  if (arg.empty()) return false;
  if (arg[0] == '_' || std::isupper(static_cast<unsigned char>(arg[0]))) {
    for (char c : arg) {
      if (!std::isalnum(static_cast<unsigned char>(c)) && c != '_') return false;
    }
    *timeout = -1;
    return true;
  }
  char* end = nullptr;
  double v = std::strtod(arg.c_str(), &end);
  if (end == arg.c_str() || *end != '\0') return false;
  *timeout = v;
  return true;
}

bool ConstantTimeEquals(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

}  // namespace

Session::Session(ServerCore* core, Socket socket, uint64_t id, bool tcp)
    : core_(core),
      socket_(std::move(socket)),
      id_(id),
      tcp_(tcp),
      auth_timer_(core->io),
      decoder_(core->options.max_message_bytes),
      async_timer_(core->io) {
  ++core_->unauthed_sessions;
}

Session::~Session() = default;

void Session::Start() {
  std::lock_guard lock(mu_);
  if (tcp_) {
    int one = 1;
    ::setsockopt(socket_.native_handle(), IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    ::setsockopt(socket_.native_handle(), SOL_SOCKET, SO_KEEPALIVE, &one, sizeof one);
  }
  // Until the password arrives: a socket that sends nothing, or half a
  // frame, is closed after auth_timeout_s.
  auth_timer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(core_->options.auth_timeout_s)));
  auth_timer_.async_wait([self = shared_from_this()](const boost::system::error_code& ec) {
    if (ec) return;
    std::lock_guard lock(self->mu_);
    if (self->authed_ || self->closed_) return;
    spdlog::info("session {}: no password within {} s: closed", self->id_,
                 self->core_->options.auth_timeout_s);
    self->Close();
  });
  DoRead();
}

void Session::Shutdown() {
  auto self = shared_from_this();
  std::lock_guard lock(mu_);
  CancelRunning(kAbort);
  Close();
}

bool Session::CloseIfUnauthenticated() {
  auto self = shared_from_this();
  std::lock_guard lock(mu_);
  if (authed_ || closed_) return false;
  Close();
  return true;
}

void Session::DoRead() {
  if (closed_ || reading_) return;
  if (incoming_.size() >= kMaxPipelined) {
    read_paused_ = true;
    return;
  }
  reading_ = true;
  socket_.async_read_some(asio::buffer(read_buf_),
                          [self = shared_from_this()](const boost::system::error_code& ec,
                                                      size_t n) { self->OnRead(ec, n); });
}

void Session::OnRead(const boost::system::error_code& ec, size_t n) {
  std::lock_guard lock(mu_);
  reading_ = false;
  if (closed_) return;
  if (ec) {
    // Peer gone (or reset): its query is of no use to anyone now.
    if (ec != asio::error::operation_aborted) {
      spdlog::debug("session {}: read ended: {}", id_, ec.message());
    }
    CancelRunning(kAbort);
    Close();
    return;
  }
  decoder_.Feed(std::string_view(read_buf_.data(), n));
  bool fatal = false;
  for (;;) {
    FrameDecoder::Result r = decoder_.Next();
    if (r.state == FrameDecoder::State::kNeedMore) break;
    Incoming in;
    if (r.state == FrameDecoder::State::kGood) {
      in.text = std::move(r.message);
    } else {
      in.error = r.error;
      in.fatal = r.fatal;
    }
    incoming_.push_back(std::move(in));
    if (r.fatal) {
      fatal = true;
      break;
    }
  }
  if (tcp_ && !fatal && decoder_.buffered() > 0) {
    // Part of a message is still to come: the stock client writes header
    // and body in two sends, so ACK at once, or its Nagle holds the body
    // back for our delayed ACK (~40 ms). (Not needed, so not paid, when
    // the read held whole messages only.)
    int one = 1;
    ::setsockopt(socket_.native_handle(), IPPROTO_TCP, TCP_QUICKACK, &one, sizeof one);
  }
  ProcessIncoming();
  if (!fatal) DoRead();
}

void Session::ProcessIncoming() {
  while (!closed_ && !closing_ && wait_ == Wait::kIdle && !incoming_.empty()) {
    Incoming in = std::move(incoming_.front());
    incoming_.pop_front();
    if (in.error != FrameDecoder::Error::kNone) {
      ReplyException(FrameErrorName(in.error));
      if (in.fatal) {
        CancelRunning(kAbort);
        CloseAfterWrites();
        return;
      }
      continue;
    }
    if (!authed_) {
      HandleHandshake(in.text);
    } else {
      HandleCommand(in.text);
    }
  }
  if (read_paused_ && incoming_.size() < kMaxPipelined && !closed_) {
    read_paused_ = false;
    DoRead();
  }
}

void Session::HandleHandshake(const std::string& msg) {
  const auto& o = core_->options;
  auto matches = [&](const std::string& pw) {
    return !pw.empty() && ConstantTimeEquals(msg, pw + ".\n");
  };
  bool ok = true;
  if (matches(o.read_password)) {
    role_ = Role::kRead;
  } else if (matches(o.write_password)) {
    role_ = Role::kWrite;
  } else if (matches(o.admin_password)) {
    role_ = Role::kAdmin;
  } else {
    ok = false;
  }
  if (!ok) {
    spdlog::info("session {}: password mismatch", id_);
    ReplyException("password_mismatch");
    CloseAfterWrites();
    return;
  }
  if (core_->authed_sessions.load() >= o.max_connections) {
    Reply(
        "{\"args\":[{\"args\":[\"max_connections\"],\"functor\":\"resource_error\"}],"
        "\"functor\":\"exception\"}\n");
    CloseAfterWrites();
    return;
  }
  std::string comm = "scenekb_conn" + std::to_string(id_) + "_comm";
  std::string goal = "scenekb_pool";
  if (role_ == Role::kAdmin) {
    worker_ = core_->NewDedicatedWorker(id_);
    if (!worker_) {
      Reply(
          "{\"args\":[{\"args\":[\"max_admin_engines\"],\"functor\":\"resource_error\"}],"
          "\"functor\":\"exception\"}\n");
      CloseAfterWrites();
      return;
    }
    goal = worker_->alias();
  }
  authed_ = true;
  --core_->unauthed_sessions;
  ++core_->authed_sessions;
  auth_timer_.cancel();
  spdlog::debug("session {}: authenticated as {}", id_, RoleName(role_));
  std::string json = "{\"args\":[[[{\"args\":[";
  AppendJsonString(&json, comm.data(), comm.size());
  json += ",";
  AppendJsonString(&json, goal.data(), goal.size());
  json += "],\"functor\":\"threads\"},{\"args\":[1,0],\"functor\":\"version\"}]]],\"functor\":\"true\"}\n";
  Reply(json);
}

void Session::HandleCommand(const std::string& msg) {
  double timeout = -1;
  if (IsBareCommand(msg, "close")) {
    HandleControl("close", -1);
  } else if (IsBareCommand(msg, "quit")) {
    HandleControl("quit", -1);
  } else if (IsBareCommand(msg, "cancel_async")) {
    HandleControl("cancel_async", -1);
  } else if (ParseAsyncResult(msg, &timeout)) {
    HandleControl("async_result", timeout);
  } else if (StartsWith(msg, "run_async(")) {
    StartQuery(Job::Kind::kRunAsync, msg, false);
  } else if (StartsWith(msg, "run(")) {
    StartQuery(Job::Kind::kRun, msg, false);
  } else if (role_ == Role::kAdmin && StartsWith(msg, "testThrowGoalThread(")) {
    // library(mqi)'s test hook: the goal thread dies after running
    // run(true, -1); later goals get connection_failed.
    StartQuery(Job::Kind::kRun, "run(true, -1).\n", true);
  } else {
    // Anything else is parsed by Prolog (syntax error or unknownCommand, or a
    // control command spelled unusually), never on this session's own
    // engine so it cannot queue behind a running goal.
    auto job = std::make_shared<Job>();
    job->id = core_->next_job_id++;
    job->kind = Job::Kind::kOther;
    job->role = role_;
    job->text = msg;
    std::weak_ptr<Session> weak = shared_from_this();
    uint64_t jid = job->id;
    job->sink = [weak, jid](JobEvent&& ev) {
      if (auto s = weak.lock()) s->OnJobEvent(jid, std::move(ev));
    };
    other_job_ = job;
    wait_ = Wait::kOtherResult;
    pin_ = shared_from_this();
    if (!core_->shared_queue->Push(job)) {
      other_job_.reset();
      wait_ = Wait::kIdle;
      ReplyException("connection_failed");
      CloseAfterWrites();
    }
  }
}

void Session::HandleControl(const std::string& name, double timeout) {
  if (name == "close") {
    Reply(kTrueEmpty);
    CancelRunning(kAbort);
    CloseAfterWrites();
  } else if (name == "quit") {
    Reply(kTrueEmpty);
    CancelRunning(kAbort);
    CloseAfterWrites();
    if (core_->options.allow_quit) {
      spdlog::info("session {}: quit: stopping the server", id_);
      core_->RequestStop();
    }
  } else if (name == "cancel_async") {
    if (job_ && !job_final_seen_) {
      core_->supervisor.Interrupt(job_, kCancelGoal);
      Reply(kTrueEmpty);
    } else if (query_in_progress_) {
      Reply(kTrueEmpty);
    } else {
      ReplyException("no_query");
    }
  } else if (name == "async_result") {
    if (!query_in_progress_) {
      ReplyException("no_query");
      return;
    }
    wait_ = Wait::kAsyncResult;
    if (!results_.empty()) {
      Pump();
      return;
    }
    if (timeout >= 0) {
      uint64_t seq = ++async_wait_seq_;
      async_timer_armed_ = true;
      async_timer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
          std::chrono::duration<double>(timeout)));
      async_timer_.async_wait([self = shared_from_this(), seq](const boost::system::error_code& ec) {
        std::lock_guard lock(self->mu_);
        if (ec || self->closed_ || self->wait_ != Wait::kAsyncResult ||
            seq != self->async_wait_seq_) {
          return;
        }
        self->ReplyException("result_not_available");
        self->BecomeIdle();
      });
    }
  }
}

void Session::StartQuery(Job::Kind kind, std::string text, bool exit_worker_after) {
  if (query_in_progress_) {
    // As library(mqi): wait for (and discard) the previous query's results.
    pending_kind_ = kind;
    pending_text_ = std::move(text);
    pending_exit_worker_ = exit_worker_after;
    wait_ = Wait::kDrain;
    ArmHeartbeat();
    Pump();
    return;
  }
  Submit(kind, std::move(text), exit_worker_after);
}

void Session::Submit(Job::Kind kind, std::string text, bool exit_worker_after) {
  if (kind == Job::Kind::kRun && !exit_worker_after && role_ != Role::kAdmin &&
      core_->answer_cache.enabled()) {
    // A pure goal already answered at this KB generation: no Prolog.
    std::string json;
    if (core_->answer_cache.Lookup(role_, text, &json)) {
      Reply(json);
      return;
    }
  }
  auto job = std::make_shared<Job>();
  job->id = core_->next_job_id++;
  job->kind = kind;
  job->role = role_;
  job->exit_worker_after = exit_worker_after;
  job->policy_known =
      role_ != Role::kAdmin ? core_->policy_cache.Find(role_, text) : PolicyCache::kUnknown;
  job->text = std::move(text);
  std::weak_ptr<Session> weak = shared_from_this();
  uint64_t jid = job->id;
  // Called in the worker thread: the session's state is guarded by mu_, so
  // the reply is written from there without a hop to the Asio thread.
  job->sink = [weak, jid](JobEvent&& ev) {
    if (auto s = weak.lock()) s->OnJobEvent(jid, std::move(ev));
  };
  bool pushed = false;
  if (worker_) {
    pushed = !worker_->exited() && worker_->queue()->Push(job);
  } else {
    pushed = core_->shared_queue->Push(job);
  }
  if (!pushed) {
    ReplyException("connection_failed");
    CloseAfterWrites();
    return;
  }
  job_ = job;
  job_final_seen_ = false;
  query_in_progress_ = true;
  pin_ = shared_from_this();  // until the answer (reads may be paused)
  results_.clear();
  if (kind == Job::Kind::kRun) {
    wait_ = Wait::kRunResult;
    ArmHeartbeat();
  } else {
    wait_ = Wait::kAsyncAck;
  }
}

void Session::OnJobEvent(uint64_t job_id, JobEvent ev) {
  std::lock_guard lock(mu_);
  if (closed_) return;
  if (other_job_ && job_id == other_job_->id) {
    if (ev.kind == JobEvent::Kind::kResult || ev.kind == JobEvent::Kind::kAckError) {
      other_job_.reset();
      Reply(ev.json);
      BecomeIdle();
    } else if (ev.kind == JobEvent::Kind::kControl) {
      other_job_.reset();
      wait_ = Wait::kIdle;
      HandleControl(ev.control, ev.control_timeout);
      if (wait_ == Wait::kIdle) ProcessIncoming();
    }
    return;
  }
  if (!job_ || job_id != job_->id) return;
  switch (ev.kind) {
    case JobEvent::Kind::kAck:
      if (wait_ == Wait::kAsyncAck) {
        Reply(kTrueEmpty);
        BecomeIdle();
      }
      break;
    case JobEvent::Kind::kAckError:
      job_final_seen_ = true;
      query_in_progress_ = false;
      if (wait_ == Wait::kAsyncAck) {
        Reply(ev.json);
        BecomeIdle();
      }
      break;
    case JobEvent::Kind::kResult:
      if (ev.final) job_final_seen_ = true;
      results_.push_back(std::move(ev));
      Pump();
      break;
    case JobEvent::Kind::kControl:
      // A run/run_async text that parsed as a control command: not MQI.
      job_final_seen_ = true;
      results_.push_back(JobEvent{JobEvent::Kind::kResult, ExceptionAtomJson("unknownCommand"),
                                  true, {}, -1});
      Pump();
      break;
  }
}

void Session::Pump() {
  switch (wait_) {
    case Wait::kDrain:
      while (!results_.empty()) {
        bool final = results_.front().final;
        results_.pop_front();
        if (final) query_in_progress_ = false;
      }
      if (!query_in_progress_) {
        wait_ = Wait::kIdle;
        Submit(pending_kind_, std::move(pending_text_), pending_exit_worker_);
        if (wait_ == Wait::kIdle) BecomeIdle();  // answered from the cache
      }
      break;
    case Wait::kRunResult:
    case Wait::kAsyncResult:
      if (!results_.empty()) {
        JobEvent ev = std::move(results_.front());
        results_.pop_front();
        if (ev.final) query_in_progress_ = false;
        Reply(ev.json);
        BecomeIdle();
      }
      break;
    default:
      break;
  }
}

void Session::BecomeIdle() {
  // The session may be held only by pin_ (reading paused): keep it alive
  // to the end of this call.
  auto keep = std::move(pin_);
  wait_ = Wait::kIdle;
  if (async_timer_armed_) {
    async_timer_armed_ = false;
    ++async_wait_seq_;
    async_timer_.cancel();
  }
  ProcessIncoming();
}

void Session::ArmHeartbeat() {
  beat_due_ = std::chrono::steady_clock::now() +
              std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                  std::chrono::duration<double>(core_->options.heartbeat_s));
}

void Session::Heartbeat(std::chrono::steady_clock::time_point now) {
  std::lock_guard lock(mu_);
  if (closed_ || (wait_ != Wait::kDrain && wait_ != Wait::kRunResult) || now < beat_due_) return;
  // A '.' before the next header; clients skip it. A dead peer makes this
  // write fail, which closes the session and aborts the goal.
  Send(".");
  ArmHeartbeat();
}

void Session::Reply(const std::string& json) { Send(EncodeFrame(json)); }

void Session::ReplyException(const char* atom) { Reply(ExceptionAtomJson(atom)); }

void Session::Send(std::string bytes) {
  if (closed_) return;
  if (!writing_ && writes_.empty()) {
    // Nothing queued: hand the bytes to the kernel right here (this may be a
    // worker thread), so a reply costs no wake-up of the Asio thread. What
    // does not fit, and any error, goes the asynchronous way.
    ssize_t n = ::send(socket_.native_handle(), bytes.data(), bytes.size(),
                       MSG_DONTWAIT | MSG_NOSIGNAL);
    if (n == static_cast<ssize_t>(bytes.size())) return;
    if (n > 0) bytes.erase(0, static_cast<size_t>(n));
  }
  writes_.push_back(std::move(bytes));
  if (!writing_) DoWrite();
}

void Session::DoWrite() {
  if (writes_.empty()) {
    writing_ = false;
    if (closing_) Close();
    return;
  }
  writing_ = true;
  // Coalesce queued messages into one write.
  if (writes_.size() > 1) {
    std::string all;
    for (auto& w : writes_) all += w;
    writes_.clear();
    writes_.push_back(std::move(all));
  }
  asio::async_write(socket_, asio::buffer(writes_.front()),
                    [self = shared_from_this()](const boost::system::error_code& ec, size_t) {
                      std::lock_guard lock(self->mu_);
                      if (self->closed_) return;
                      if (ec) {
                        spdlog::debug("session {}: write failed: {}", self->id_, ec.message());
                        self->CancelRunning(kAbort);
                        self->Close();
                        return;
                      }
                      self->writes_.pop_front();
                      self->DoWrite();
                    });
}

void Session::CloseAfterWrites() {
  closing_ = true;
  if (!writing_) Close();
}

void Session::CancelRunning(int reason) {
  if (job_ && !job_final_seen_) core_->supervisor.Interrupt(job_, reason);
  if (other_job_) other_job_->cancel_reason = reason;
}

void Session::Close() {
  if (closed_) return;
  closed_ = true;
  if (authed_) {
    --core_->authed_sessions;
  } else {
    --core_->unauthed_sessions;
  }
  auto keep = std::move(pin_);
  boost::system::error_code ignored;
  async_timer_.cancel();
  auth_timer_.cancel();
  socket_.shutdown(Socket::shutdown_both, ignored);
  socket_.close(ignored);
  if (worker_) worker_->queue()->Close();
  if (core_->io.get_executor().running_in_this_thread()) {
    if (worker_) core_->RetireWorker(std::move(worker_));
    core_->RemoveSession(id_);
  } else {
    // A worker thread closed us (a reply it wrote failed, or a control
    // command it parsed): the server's tables belong to the Asio thread.
    asio::post(core_->io, [core = core_, id = id_, w = std::move(worker_)]() mutable {
      if (w) core->RetireWorker(std::move(w));
      core->RemoveSession(id);
    });
  }
  worker_.reset();
}

}  // namespace scenekb::server
