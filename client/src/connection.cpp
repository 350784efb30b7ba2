// Connection over POSIX sockets: non-blocking fds driven by poll(), so every
// wait has a deadline and Shutdown() from another thread wakes a blocked call.
#include "scenekb/client/connection.h"

#include <fcntl.h>
#include <fmt/format.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <fstream>

namespace scenekb::client {
namespace {

using Clock = std::chrono::steady_clock;
using std::chrono::milliseconds;

std::string ErrnoText(int e) { return std::strerror(e); }

Status ConnectError(int e, const std::string& where) {
  if (e == ECONNREFUSED || e == ENOENT) {
    return Status::Make(Status::Code::kConnectionRefused,
                        fmt::format("nothing listens at {} ({})", where, ErrnoText(e)));
  }
  if (e == ETIMEDOUT) return Status::Timeout(fmt::format("connecting to {} timed out", where));
  return Status::Make(Status::Code::kUnreachable,
                      fmt::format("cannot connect to {}: {}", where, ErrnoText(e)));
}

bool SetNonBlocking(int fd) {
  int flags = fcntl(fd, F_GETFL, 0);
  return flags >= 0 && fcntl(fd, F_SETFL, flags | O_NONBLOCK) == 0;
}

// Waits until `fd` is ready for `events`; 0 timeout waits forever. Returns
// false on timeout.
Result<bool> WaitFor(int fd, short events, milliseconds timeout) {
  pollfd p{fd, events, 0};
  int t = timeout.count() <= 0 ? -1 : static_cast<int>(std::min<int64_t>(timeout.count(), 1 << 30));
  for (;;) {
    int r = ::poll(&p, 1, t);
    if (r > 0) return true;
    if (r == 0) return false;
    if (errno != EINTR) return Status::IoError("poll: " + ErrnoText(errno));
  }
}

// Connects a non-blocking socket with a deadline; returns the fd or -1 with errno set.
int ConnectWithTimeout(int fd, const sockaddr* addr, socklen_t len, milliseconds timeout) {
  if (::connect(fd, addr, len) == 0) return fd;
  if (errno != EINPROGRESS && errno != EINTR) return -1;
  auto ready = WaitFor(fd, POLLOUT, timeout);
  if (!ready.ok()) return -1;
  if (!*ready) {
    errno = ETIMEDOUT;
    return -1;
  }
  int err = 0;
  socklen_t elen = sizeof(err);
  if (getsockopt(fd, SOL_SOCKET, SO_ERROR, &err, &elen) != 0) return -1;
  if (err != 0) {
    errno = err;
    return -1;
  }
  return fd;
}

Result<int> OpenSocket(const ConnectOptions& o) {
  if (!o.unix_socket.empty()) {
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    if (o.unix_socket.size() >= sizeof(addr.sun_path)) {
      return Status::InvalidArgument("Unix socket path too long: " + o.unix_socket);
    }
    std::memcpy(addr.sun_path, o.unix_socket.c_str(), o.unix_socket.size() + 1);
    int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0) return Status::IoError("socket: " + ErrnoText(errno));
    if (!SetNonBlocking(fd) || ConnectWithTimeout(fd, reinterpret_cast<sockaddr*>(&addr),
                                                  sizeof(addr), o.connect_timeout) < 0) {
      int e = errno;
      ::close(fd);
      return ConnectError(e, "unix:" + o.unix_socket);
    }
    return fd;
  }
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* res = nullptr;
  std::string port = std::to_string(o.port);
  std::string where = fmt::format("{}:{}", o.host, o.port);
  int gai = ::getaddrinfo(o.host.c_str(), port.c_str(), &hints, &res);
  if (gai != 0) {
    return Status::Make(Status::Code::kUnreachable,
                        fmt::format("cannot resolve {}: {}", o.host, gai_strerror(gai)));
  }
  int last_errno = ECONNREFUSED;
  int fd = -1;
  for (addrinfo* ai = res; ai != nullptr; ai = ai->ai_next) {
    fd = ::socket(ai->ai_family, ai->ai_socktype | SOCK_CLOEXEC, ai->ai_protocol);
    if (fd < 0) {
      last_errno = errno;
      continue;
    }
    if (SetNonBlocking(fd) &&
        ConnectWithTimeout(fd, ai->ai_addr, ai->ai_addrlen, o.connect_timeout) >= 0) {
      break;
    }
    last_errno = errno;
    ::close(fd);
    fd = -1;
  }
  ::freeaddrinfo(res);
  if (fd < 0) return ConnectError(last_errno, where);
  // Small request/reply messages: never wait for Nagle.
  int one = 1;
  ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
  return fd;
}

}  // namespace

Connection::Connection(int fd, ConnectOptions options)
    : fd_(fd), options_(std::move(options)), decoder_(options_.max_reply_bytes) {}

Connection::~Connection() {
  if (connected() && !shutdown_) {
    // Best effort: a clean `close` so the server frees the session at once.
    if (Send("close.\n").ok()) (void)Receive(milliseconds(1000));
  }
  CloseSocket();
}

Result<std::unique_ptr<Connection>> Connection::Connect(const ConnectOptions& options) {
  if (options.password.find('\n') != std::string::npos) {
    return Status::InvalidArgument("password must not contain a line break");
  }
  auto fd = OpenSocket(options);
  if (!fd.ok()) return fd.status();
  std::unique_ptr<Connection> c(new Connection(*fd, options));
  Status s = c->Send(options.password + ".\n");
  if (!s.ok()) return s;
  milliseconds idle =
      options.connect_timeout.count() > 0 ? options.connect_timeout : milliseconds(5000);
  // The handshake reply is true([[threads(Comm, Goal), version(Major, Minor)]]).
  for (;;) {
    auto frame = c->decoder_.Next();
    if (!frame.ok()) return c->Fail(frame.status());
    if (frame->has_value()) {
      auto term = DecodeTermJson(**frame);
      if (!term.ok()) return c->Fail(term.status());
      const Value& t = *term;
      if (t.is_compound() && t.functor() == "exception" && t.arity() == 1) {
        Status e = ExceptionStatus(t.arg(0));
        c->CloseSocket();
        if (e.code() == Status::Code::kAuthFailed) {
          return Status::FromException(Status::Code::kAuthFailed, t.arg(0));
        }
        return e;
      }
      if (!t.is_compound() || t.functor() != "true" || t.arity() != 1 || !t.arg(0).is_list() ||
          t.arg(0).arity() != 1 || !t.arg(0).arg(0).is_list()) {
        return c->Fail(Status::ProtocolError("unexpected handshake reply: " + t.ToString()));
      }
      for (const Value& item : t.arg(0).arg(0).args()) {
        if (item.is_compound() && item.functor() == "threads" && item.arity() == 2) {
          c->comm_thread_ = item.arg(0).text();
          c->goal_thread_ = item.arg(1).text();
        } else if (item.is_compound() && item.functor() == "version" && item.arity() == 2 &&
                   item.arg(0).is_integer() && item.arg(1).is_integer()) {
          c->protocol_major_ = static_cast<int>(item.arg(0).integer());
          c->protocol_minor_ = static_cast<int>(item.arg(1).integer());
        }
      }
      if (c->protocol_major_ != 1) {
        return c->Fail(
            Status::ProtocolError(fmt::format("server speaks MQI {}.{}, this client needs 1.x",
                                              c->protocol_major_, c->protocol_minor_)));
      }
      return c;
    }
    auto ready = WaitFor(c->fd_, POLLIN, idle);
    if (!ready.ok()) return c->Fail(ready.status());
    if (!*ready)
      return c->Fail(Status::Timeout("no reply to the password within the connect timeout"));
    char buf[4096];
    ssize_t n = ::recv(c->fd_, buf, sizeof(buf), 0);
    if (n == 0 || (n < 0 && (errno == ECONNRESET || errno == EPIPE))) {
      c->CloseSocket();
      return Status::Make(Status::Code::kAuthFailed,
                          "server closed the connection after the password (wrong password?)");
    }
    if (n < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) continue;
      return c->Fail(Status::IoError("recv: " + ErrnoText(errno)));
    }
    c->decoder_.Feed(std::string_view(buf, static_cast<size_t>(n)));
  }
}

void Connection::CloseSocket() {
  int fd = fd_.exchange(-1);
  if (fd >= 0) ::close(fd);
}

void Connection::Shutdown() {
  shutdown_ = true;
  int fd = fd_.load();
  if (fd >= 0) ::shutdown(fd, SHUT_RDWR);
}

Status Connection::Fail(Status s) {
  if (s.IsConnectionLost()) CloseSocket();
  return s;
}

Status Connection::Send(std::string_view body) {
  if (!connected()) return Status::ConnectionClosed("not connected");
  std::string frame = EncodeFrame(body);
  size_t off = 0;
  while (off < frame.size()) {
    ssize_t n = ::send(fd_, frame.data() + off, frame.size() - off, MSG_NOSIGNAL);
    if (n > 0) {
      off += static_cast<size_t>(n);
      continue;
    }
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
      auto ready = WaitFor(fd_, POLLOUT, options_.reply_timeout);
      if (!ready.ok()) return Fail(ready.status());
      if (!*ready) return Fail(Status::Timeout("server does not accept data"));
      continue;
    }
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && (errno == EPIPE || errno == ECONNRESET)) {
      return Fail(Status::ConnectionClosed("server closed the connection"));
    }
    return Fail(Status::IoError("send: " + ErrnoText(errno)));
  }
  return Status::Ok();
}

Result<Reply> Connection::Receive(milliseconds idle) {
  size_t heartbeats_before = decoder_.heartbeats();
  for (;;) {
    auto frame = decoder_.Next();
    if (!frame.ok()) return Fail(frame.status());
    if (frame->has_value()) {
      last_heartbeats_ = decoder_.heartbeats() - heartbeats_before;
      auto reply = DecodeReply(**frame);
      if (!reply.ok()) return Fail(reply.status());
      return reply;
    }
    if (!connected()) return Status::ConnectionClosed("not connected");
    auto ready = WaitFor(fd_, POLLIN, idle);
    if (!ready.ok()) return Fail(ready.status());
    if (!*ready) {
      return Fail(Status::Timeout(
          fmt::format("no reply or heartbeat from the server for {} ms", idle.count())));
    }
    char buf[65536];
    ssize_t n = ::recv(fd_, buf, sizeof(buf), 0);
    if (n == 0 || (n < 0 && (errno == ECONNRESET || errno == EPIPE))) {
      return Fail(Status::ConnectionClosed(shutdown_ ? "connection shut down by the client"
                                                     : "server closed the connection while a "
                                                       "reply was pending"));
    }
    if (n < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) continue;
      return Fail(Status::IoError("recv: " + ErrnoText(errno)));
    }
    decoder_.Feed(std::string_view(buf, static_cast<size_t>(n)));
  }
}

Result<Reply> Connection::Call(std::string_view body, milliseconds idle) {
  Status s = Send(body);
  if (!s.ok()) return s;
  return Receive(idle);
}

Result<std::vector<Bindings>> Connection::Query(std::string_view goal,
                                                std::optional<double> timeout_s) {
  auto reply = Call(RunCommand(goal, timeout_s), options_.reply_timeout);
  if (!reply.ok()) return reply.status();
  switch (reply->kind) {
    case Reply::Kind::kTrue:
      return std::move(reply->solutions);
    case Reply::Kind::kFalse:
      return std::vector<Bindings>{};
    case Reply::Kind::kException:
      return ExceptionStatus(reply->exception);
  }
  return Status::ProtocolError("unreachable");
}

Status Connection::RunAsync(std::string_view goal, bool find_all, std::optional<double> timeout_s) {
  auto reply = Call(RunAsyncCommand(goal, timeout_s, find_all), options_.reply_timeout);
  if (!reply.ok()) return reply.status();
  if (reply->kind == Reply::Kind::kException) return ExceptionStatus(reply->exception);
  if (reply->kind != Reply::Kind::kTrue)
    return Fail(Status::ProtocolError("run_async replied false"));
  return Status::Ok();
}

Result<AsyncAnswer> Connection::AsyncResult(std::optional<double> wait_s) {
  milliseconds idle{0};
  if (wait_s.has_value() && *wait_s >= 0 && options_.reply_timeout.count() > 0) {
    idle = options_.reply_timeout + milliseconds(static_cast<int64_t>(*wait_s * 1000.0));
  }
  auto reply = Call(AsyncResultCommand(wait_s), idle);
  if (!reply.ok()) return reply.status();
  AsyncAnswer a;
  switch (reply->kind) {
    case Reply::Kind::kTrue:
      a.kind = AsyncAnswer::Kind::kSolutions;
      a.solutions = std::move(reply->solutions);
      return a;
    case Reply::Kind::kFalse:
      a.kind = AsyncAnswer::Kind::kFalse;
      return a;
    case Reply::Kind::kException:
      if (reply->exception.is_atom() && reply->exception.text() == "no_more_results") {
        a.kind = AsyncAnswer::Kind::kDone;
        return a;
      }
      return ExceptionStatus(reply->exception);
  }
  return Status::ProtocolError("unreachable");
}

Status Connection::CancelAsync() {
  auto reply = Call("cancel_async.\n", options_.reply_timeout);
  if (!reply.ok()) return reply.status();
  if (reply->kind == Reply::Kind::kException) return ExceptionStatus(reply->exception);
  return Status::Ok();
}

Status Connection::CancelAndDrain() {
  Status s = CancelAsync();
  if (s.code() == Status::Code::kNoQuery) return Status::Ok();
  if (!s.ok()) return s;
  for (;;) {
    auto a = AsyncResult(10.0);
    if (a.ok()) {
      if (a->kind == AsyncAnswer::Kind::kDone) return Status::Ok();
      continue;
    }
    switch (a.status().code()) {
      case Status::Code::kCancelled:
      case Status::Code::kNoQuery:
      case Status::Code::kQueryTimeLimit:
      case Status::Code::kPrologException:
        return Status::Ok();
      default:
        return a.status();
    }
  }
}

Status Connection::Close() {
  if (!connected()) return Status::Ok();
  auto reply = Call("close.\n", milliseconds(5000));
  CloseSocket();
  if (!reply.ok() && reply.status().code() != Status::Code::kConnectionClosed)
    return reply.status();
  return Status::Ok();
}

Status Connection::Quit() {
  auto reply = Call("quit.\n", options_.reply_timeout);
  CloseSocket();
  if (!reply.ok() && reply.status().code() != Status::Code::kConnectionClosed)
    return reply.status();
  return Status::Ok();
}

Result<std::string> ReadPasswordFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return Status::InvalidArgument("cannot read password file " + path);
  std::string line;
  std::getline(in, line);
  while (!line.empty() && (line.back() == '\r' || line.back() == '\n')) line.pop_back();
  return line;
}

Result<ConnectOptions> OptionsFromEnvironment(ConnectOptions base) {
  if (const char* h = std::getenv("SCENEKB_HOST"); h != nullptr && *h != '\0') base.host = h;
  if (const char* p = std::getenv("SCENEKB_PORT"); p != nullptr && *p != '\0') {
    char* end = nullptr;
    long v = std::strtol(p, &end, 10);
    if (*end != '\0' || v <= 0 || v > 65535) {
      return Status::InvalidArgument(fmt::format("SCENEKB_PORT is not a port: {}", p));
    }
    base.port = static_cast<uint16_t>(v);
  }
  if (const char* u = std::getenv("SCENEKB_UNIX"); u != nullptr && *u != '\0') base.unix_socket = u;
  if (const char* f = std::getenv("SCENEKB_PASSWORD_FILE"); f != nullptr && *f != '\0') {
    auto pw = ReadPasswordFile(f);
    if (!pw.ok()) return pw.status();
    base.password = *pw;
  }
  if (const char* pw = std::getenv("SCENEKB_PASSWORD"); pw != nullptr) base.password = pw;
  return base;
}

}  // namespace scenekb::client
