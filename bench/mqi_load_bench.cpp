// mqi_load_bench: a C++ MQI load generator, so the server (not a Python
// client) is what gets measured. N client threads, one TCP connection each,
// send `run(GOAL, -1).` back to back for a fixed time and time each reply
// (send to full reply). Raw sockets: header and body in one send,
// TCP_NODELAY, TCP_QUICKACK before each read (stock library(mqi) writes a
// reply's header and body separately).
//
//   mqi_load_bench --port P --password PW [--clients 8] [--seconds 3]
//                  [--goal 'on(X,Y)'] [--expect o98] [--json] [--trace FILE]
//
// Prints `clients p50_us p99_us qps queries errors`, or one JSON object with
// --json (bench/mqi_bench.py uses that). --trace writes one line per query,
// `start_us latency_us client` (start in CLOCK_MONOTONIC µs, the clock of
// scenekbd's commit log), to see when the slow ones happen.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

namespace {

using Clock = std::chrono::steady_clock;

class Conn {
 public:
  ~Conn() {
    if (fd_ >= 0) ::close(fd_);
  }

  bool Connect(int port, std::string* error) {
    for (int attempt = 0; attempt < 50; ++attempt) {
      fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in addr{};
      addr.sin_family = AF_INET;
      addr.sin_port = htons(static_cast<uint16_t>(port));
      addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      if (::connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0) {
        int one = 1;
        ::setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        return true;
      }
      ::close(fd_);
      fd_ = -1;
      // Stock mqi_start listens with a backlog of 5.
      std::this_thread::sleep_for(std::chrono::milliseconds(50 * (attempt + 1)));
    }
    *error = "cannot connect to port " + std::to_string(port);
    return false;
  }

  // Sends one framed message and returns the body of the reply ("" on error).
  bool Call(const std::string& frame, std::string* reply) {
    size_t off = 0;
    while (off < frame.size()) {
      ssize_t n = ::send(fd_, frame.data() + off, frame.size() - off, MSG_NOSIGNAL);
      if (n <= 0) return false;
      off += static_cast<size_t>(n);
    }
    for (;;) {
      if (TakeFrame(reply)) return true;
      int one = 1;
      ::setsockopt(fd_, IPPROTO_TCP, TCP_QUICKACK, &one, sizeof one);
      char buf[65536];
      ssize_t n = ::recv(fd_, buf, sizeof buf, 0);
      if (n <= 0) return false;
      buf_.append(buf, static_cast<size_t>(n));
    }
  }

 private:
  bool TakeFrame(std::string* reply) {
    size_t p = 0;
    while (p < buf_.size() && buf_[p] == '.') ++p;  // heartbeats
    size_t nl = buf_.find('\n', p);
    if (nl == std::string::npos) return false;
    size_t dot = buf_.find('.', p);
    if (dot == std::string::npos || dot > nl) return false;
    size_t len = std::strtoul(buf_.c_str() + p, nullptr, 10);
    if (buf_.size() - nl - 1 < len) return false;
    reply->assign(buf_, nl + 1, len);
    buf_.erase(0, nl + 1 + len);
    return true;
  }

  int fd_ = -1;
  std::string buf_;
};

std::string Frame(const std::string& body) { return std::to_string(body.size()) + ".\n" + body; }

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"MQI load generator: run(GOAL, -1) from N connections"};
  int port = 0, clients = 8;
  double seconds = 3;
  std::string password, password_file, goal = "on(X,Y)", expect;
  bool json = false;
  std::string trace;
  app.add_option("--port", port, "TCP port on 127.0.0.1")->required();
  app.add_option("--password", password, "Password");
  app.add_option("--password-file", password_file, "Read the password from this file");
  app.add_option("--clients", clients, "Connections (one thread each)")->capture_default_str();
  app.add_option("--seconds", seconds, "Measurement time")->capture_default_str();
  app.add_option("--goal", goal, "Goal of run(Goal, -1)")->capture_default_str();
  app.add_option("--expect", expect, "Every reply must contain this text");
  app.add_flag("--json", json, "Print one JSON object");
  app.add_option("--trace", trace, "Write `start_us latency_us client` per query to this file");
  CLI11_PARSE(app, argc, argv);
  if (!password_file.empty()) {
    std::ifstream in(password_file);
    std::getline(in, password);
  }
  const std::string query = Frame("run(" + goal + ", -1).\n");

  std::vector<std::unique_ptr<Conn>> conns;
  for (int i = 0; i < clients; ++i) {
    auto c = std::make_unique<Conn>();
    std::string err, reply;
    if (!c->Connect(port, &err)) {
      std::fprintf(stderr, "mqi_load_bench: %s\n", err.c_str());
      return 1;
    }
    if (!c->Call(Frame(password + ".\n"), &reply) || reply.find("\"true\"") == std::string::npos) {
      std::fprintf(stderr, "mqi_load_bench: handshake failed: %s\n", reply.c_str());
      return 1;
    }
    if (!c->Call(query, &reply) || reply.find(expect) == std::string::npos) {  // warm up
      std::fprintf(stderr, "mqi_load_bench: unexpected reply: %.200s\n", reply.c_str());
      return 1;
    }
    conns.push_back(std::move(c));
  }

  std::atomic<bool> go{false};
  std::atomic<long> errors{0};
  std::vector<std::vector<float>> lat(static_cast<size_t>(clients));
  std::vector<std::vector<int64_t>> starts(static_cast<size_t>(clients));
  std::vector<std::thread> threads;
  auto deadline = Clock::now() + std::chrono::hours(1);
  std::atomic<int64_t> deadline_ns{0};
  for (int i = 0; i < clients; ++i) {
    threads.emplace_back([&, i] {
      while (!go.load(std::memory_order_acquire)) std::this_thread::yield();
      Clock::time_point end(Clock::duration(deadline_ns.load()));
      std::string reply;
      auto& mine = lat[static_cast<size_t>(i)];
      auto& my_starts = starts[static_cast<size_t>(i)];
      mine.reserve(1 << 18);
      if (!trace.empty()) my_starts.reserve(1 << 18);
      for (;;) {
        auto t0 = Clock::now();
        if (t0 >= end) break;
        if (!conns[static_cast<size_t>(i)]->Call(query, &reply)) {
          ++errors;
          break;
        }
        auto t1 = Clock::now();
        if (reply.find(expect) == std::string::npos) ++errors;
        mine.push_back(std::chrono::duration<float, std::micro>(t1 - t0).count());
        if (!trace.empty()) {
          my_starts.push_back(
              std::chrono::duration_cast<std::chrono::microseconds>(t0.time_since_epoch()).count());
        }
      }
    });
  }
  auto t0 = Clock::now();
  deadline = t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
  deadline_ns = deadline.time_since_epoch().count();
  go.store(true, std::memory_order_release);
  for (auto& t : threads) t.join();
  double wall = std::chrono::duration<double>(Clock::now() - t0).count();
  for (auto& c : conns) {
    std::string reply;
    c->Call(Frame("close.\n"), &reply);  // a dropped connection halts stock mqi_start
  }
  if (!trace.empty()) {
    std::FILE* f = std::fopen(trace.c_str(), "w");
    if (f == nullptr) {
      std::fprintf(stderr, "mqi_load_bench: cannot write %s\n", trace.c_str());
      return 1;
    }
    for (size_t c = 0; c < lat.size(); ++c) {
      for (size_t k = 0; k < lat[c].size(); ++k) {
        std::fprintf(f, "%lld %.1f %zu\n", static_cast<long long>(starts[c][k]), lat[c][k], c);
      }
    }
    std::fclose(f);
  }
  std::vector<float> all;
  for (auto& v : lat) all.insert(all.end(), v.begin(), v.end());
  std::sort(all.begin(), all.end());
  double p50 = all.empty() ? 0 : all[all.size() / 2];
  double p99 = all.empty() ? 0 : all[static_cast<size_t>(static_cast<double>(all.size()) * 0.99)];
  double qps = static_cast<double>(all.size()) / wall;
  if (json) {
    std::printf("{\"clients\":%d,\"p50_us\":%.1f,\"p99_us\":%.1f,\"qps\":%.1f,\"queries\":%zu,"
                "\"errors\":%ld}\n",
                clients, p50, p99, qps, all.size(), errors.load());
  } else {
    std::printf("clients %d p50 %.1f us p99 %.1f us %.0f q/s (%zu queries, %ld errors)\n", clients,
                p50, p99, qps, all.size(), errors.load());
  }
  return errors.load() == 0 ? 0 : 2;
}
