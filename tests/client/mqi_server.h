// Test fixtures for the client: a stock SWI-Prolog `library(mqi)` server run
// as a subprocess (the reference implementation of the protocol), and a raw
// fake server for misbehaving peers. Header-only, POSIX.
#pragma once

#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <string>
#include <thread>
#include <vector>

namespace scenekb::testing {

inline std::string SwiplPath() {
  const char* s = std::getenv("SWIPL");
  return (s != nullptr && *s != '\0') ? s : "swipl";
}

inline std::string SourceDir() {
  const char* s = std::getenv("SCENEKB_SOURCE_DIR");
#ifdef SCENEKB_SOURCE_DIR
  if (s == nullptr || *s == '\0') return SCENEKB_SOURCE_DIR;
#endif
  return s != nullptr ? s : ".";
}

// A port nobody listens on (bound, then released).
inline int UnusedPort() {
  int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a));
  socklen_t len = sizeof(a);
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  int port = ntohs(a.sin_port);
  ::close(fd);
  return port;
}

// `swipl` running mqi_start with a known password on a free TCP port (or a
// Unix socket), optionally after consulting Prolog files.
class MqiServer {
 public:
  struct Options {
    std::string password = "test-password";
    std::string unix_socket;  // empty: TCP on a free port
    std::vector<std::string> consult;
    double query_timeout = -1;  // server default time limit, -1: none
  };

  MqiServer() : MqiServer(Options{}) {}
  explicit MqiServer(Options o) : options_(std::move(o)) { Start(); }
  ~MqiServer() { Kill(); }
  MqiServer(const MqiServer&) = delete;
  MqiServer& operator=(const MqiServer&) = delete;

  bool ok() const { return pid_ > 0 && (port_ > 0 || !options_.unix_socket.empty()); }
  int port() const { return port_; }
  pid_t pid() const { return pid_; }
  const std::string& password() const { return options_.password; }
  const std::string& unix_socket() const { return options_.unix_socket; }
  const std::string& error() const { return error_; }

  void Kill() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      int status = 0;
      ::waitpid(pid_, &status, 0);
      pid_ = -1;
    }
    if (out_fd_ >= 0) {
      ::close(out_fd_);
      out_fd_ = -1;
    }
  }

 private:
  void Start() {
    std::vector<std::string> args = {SwiplPath(), "--quiet"};
    for (const auto& f : options_.consult) {
      args.push_back("-g");
      args.push_back("consult('" + f + "')");
    }
    // mqi_start/1 from a goal rather than embedded mode (-g mqi_start), whose
    // exit_main_on_failure would halt the whole server as soon as one client
    // disconnects without `close`.
    std::string opts =
        "[port(_), password(\"" + options_.password + "\"), write_connection_values(true)";
    if (!options_.unix_socket.empty())
      opts += ", unix_domain_socket('" + options_.unix_socket + "')";
    if (options_.query_timeout >= 0)
      opts += ", query_timeout(" + std::to_string(options_.query_timeout) + ")";
    opts += "]";
    args.insert(args.end(),
                {"-g", "mqi_start(" + opts + ")", "-g", "thread_get_message(_)", "-t", "halt"});
    int pipefd[2];
    if (::pipe(pipefd) != 0) {
      error_ = "pipe failed";
      return;
    }
    pid_ = ::fork();
    if (pid_ == 0) {
      ::dup2(pipefd[1], 1);
      ::close(pipefd[0]);
      ::close(pipefd[1]);
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      ::execvp(argv[0], argv.data());
      ::_exit(127);
    }
    ::close(pipefd[1]);
    out_fd_ = pipefd[0];
    std::string first = ReadLine(std::chrono::seconds(20));
    std::string second = ReadLine(std::chrono::seconds(5));
    if (first.empty() || second.empty()) {
      error_ = "swipl mqi server did not start (" + SwiplPath() + ")";
      Kill();
      return;
    }
    if (options_.unix_socket.empty()) port_ = std::atoi(first.c_str());
    // mqi_start prints its port before it listens: wait until a client can
    // log in (a probe that just disconnects would make the embedded server
    // halt, so it logs in and closes cleanly).
    for (int i = 0; i < 200; ++i) {
      if (Probe()) return;
      std::this_thread::sleep_for(std::chrono::milliseconds(25));
    }
    error_ = "swipl mqi server does not accept connections";
    Kill();
  }

  bool Probe() {
    int fd = -1;
    if (options_.unix_socket.empty()) {
      fd = ::socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in a{};
      a.sin_family = AF_INET;
      a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      a.sin_port = htons(static_cast<uint16_t>(port_));
      if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0) {
        ::close(fd);
        return false;
      }
    } else {
      fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
      sockaddr_un a{};
      a.sun_family = AF_UNIX;
      std::snprintf(a.sun_path, sizeof(a.sun_path), "%s", options_.unix_socket.c_str());
      if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0) {
        ::close(fd);
        return false;
      }
    }
    std::string pw = options_.password + ".\n";
    std::string msg = std::to_string(pw.size()) + ".\n" + pw;
    bool ok = ::send(fd, msg.data(), msg.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(msg.size());
    char buf[4096];
    ok = ok && ::recv(fd, buf, sizeof(buf), 0) > 0;  // the handshake reply
    std::string close_msg = "7.\nclose.\n";
    if (ok) {
      ::send(fd, close_msg.data(), close_msg.size(), MSG_NOSIGNAL);
      ::recv(fd, buf, sizeof(buf), 0);
    }
    ::close(fd);
    return ok;
  }

  std::string ReadLine(std::chrono::milliseconds timeout) {
    std::string line;
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      pollfd p{out_fd_, POLLIN, 0};
      if (::poll(&p, 1, 100) <= 0) continue;
      char c;
      ssize_t n = ::read(out_fd_, &c, 1);
      if (n <= 0) return "";
      if (c == '\n') return line;
      line += c;
    }
    return "";
  }

  Options options_;
  pid_t pid_ = -1;
  int out_fd_ = -1;
  int port_ = 0;
  std::string error_;
};

// A TCP server on a free loopback port that runs `handler(fd)` for the first
// connection, in a thread. For peers that misbehave on purpose.
class FakeServer {
 public:
  explicit FakeServer(std::function<void(int fd)> handler) {
    listen_fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ::bind(listen_fd_, reinterpret_cast<sockaddr*>(&a), sizeof(a));
    ::listen(listen_fd_, 4);
    socklen_t len = sizeof(a);
    ::getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&a), &len);
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this, handler = std::move(handler)] {
      int fd = ::accept(listen_fd_, nullptr, nullptr);
      if (fd >= 0) {
        handler(fd);
        ::close(fd);
      }
    });
  }
  ~FakeServer() {
    ::shutdown(listen_fd_, SHUT_RDWR);
    ::close(listen_fd_);
    if (thread_.joinable()) thread_.join();
  }
  int port() const { return port_; }

  // Reads one MQI frame (header + body) from fd; empty on EOF.
  static std::string ReadFrame(int fd) {
    std::string header;
    char c;
    while (::read(fd, &c, 1) == 1) {
      header += c;
      if (c == '\n') break;
    }
    if (header.empty()) return "";
    size_t n = std::strtoull(header.c_str(), nullptr, 10);
    std::string body(n, '\0');
    size_t got = 0;
    while (got < n) {
      ssize_t r = ::read(fd, body.data() + got, n - got);
      if (r <= 0) return "";
      got += static_cast<size_t>(r);
    }
    return body;
  }
  static void Write(int fd, const std::string& bytes) {
    size_t off = 0;
    while (off < bytes.size()) {
      ssize_t r = ::send(fd, bytes.data() + off, bytes.size() - off, MSG_NOSIGNAL);
      if (r <= 0) return;
      off += static_cast<size_t>(r);
    }
  }
  static void WriteFrame(int fd, const std::string& body) {
    Write(fd, std::to_string(body.size()) + ".\n" + body);
  }
  static constexpr const char* kHandshake =
      R"({"functor":"true","args":[[[{"functor":"threads","args":["c","g"]},)"
      R"({"functor":"version","args":[1,0]}]]]})";

 private:
  int listen_fd_ = -1;
  int port_ = 0;
  std::thread thread_;
};

}  // namespace scenekb::testing
