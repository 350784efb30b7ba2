// mqi_echo_bench: a trivial MQI-framed server (one thread, epoll) that
// answers every message with a fixed reply, to measure what a CLIENT can
// do on this machine without any server work (bench/mqi_bench.py --echo).
// The first message (the password) gets MQI's handshake reply; `close.`
// gets true([[]]); everything else gets the reply file's text.
//
//   mqi_echo_bench --reply-file FILE [--port-file FILE]
//
// Prints the port on stdout. Runs until killed.
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/epoll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>
#include <unordered_map>

namespace {

std::string Frame(const std::string& body) { return std::to_string(body.size()) + ".\n" + body; }

struct Conn {
  std::string in;
  bool authed = false;
};

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"MQI echo server: a fixed reply to every query"};
  std::string reply_file, port_file;
  app.add_option("--reply-file", reply_file, "The JSON reply to send to every query")->required();
  app.add_option("--port-file", port_file, "Write the port here");
  CLI11_PARSE(app, argc, argv);
  std::ifstream rf(reply_file);
  std::stringstream ss;
  ss << rf.rdbuf();
  const std::string reply = Frame(ss.str());
  const std::string hello =
      Frame("{\"args\":[[[{\"args\":[\"echo_comm\",\"echo_goal\"],\"functor\":\"threads\"},"
            "{\"args\":[1,0],\"functor\":\"version\"}]]],\"functor\":\"true\"}\n");
  const std::string closed = Frame("{\"args\":[[[]]],\"functor\":\"true\"}\n");

  int lfd = ::socket(AF_INET, SOCK_STREAM, 0);
  int one = 1;
  ::setsockopt(lfd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::bind(lfd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0 || ::listen(lfd, 128) != 0) {
    std::perror("bind/listen");
    return 1;
  }
  socklen_t len = sizeof addr;
  ::getsockname(lfd, reinterpret_cast<sockaddr*>(&addr), &len);
  int port = ntohs(addr.sin_port);
  std::printf("%d\n", port);
  std::fflush(stdout);
  if (!port_file.empty()) std::ofstream(port_file) << port << "\n";

  int ep = ::epoll_create1(0);
  epoll_event ev{};
  ev.events = EPOLLIN;
  ev.data.fd = lfd;
  ::epoll_ctl(ep, EPOLL_CTL_ADD, lfd, &ev);
  std::unordered_map<int, Conn> conns;
  epoll_event events[64];
  char buf[65536];
  for (;;) {
    int n = ::epoll_wait(ep, events, 64, -1);
    for (int i = 0; i < n; ++i) {
      int fd = events[i].data.fd;
      if (fd == lfd) {
        int c = ::accept(lfd, nullptr, nullptr);
        if (c < 0) continue;
        ::setsockopt(c, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        epoll_event cev{};
        cev.events = EPOLLIN;
        cev.data.fd = c;
        ::epoll_ctl(ep, EPOLL_CTL_ADD, c, &cev);
        conns[c];
        continue;
      }
      ssize_t r = ::recv(fd, buf, sizeof buf, 0);
      if (r <= 0) {
        ::epoll_ctl(ep, EPOLL_CTL_DEL, fd, nullptr);
        ::close(fd);
        conns.erase(fd);
        continue;
      }
      Conn& c = conns[fd];
      c.in.append(buf, static_cast<size_t>(r));
      std::string out;
      for (;;) {
        size_t nl = c.in.find('\n');
        if (nl == std::string::npos) break;
        size_t body = std::strtoul(c.in.c_str(), nullptr, 10);
        if (c.in.size() - nl - 1 < body) break;
        std::string msg = c.in.substr(nl + 1, body);
        c.in.erase(0, nl + 1 + body);
        if (!c.authed) {
          c.authed = true;
          out += hello;
        } else if (msg.rfind("close.", 0) == 0) {
          out += closed;
        } else {
          out += reply;
        }
      }
      if (c.in.size() > 0) ::setsockopt(fd, IPPROTO_TCP, TCP_QUICKACK, &one, sizeof one);
      size_t off = 0;
      while (off < out.size()) {
        ssize_t w = ::send(fd, out.data() + off, out.size() - off, MSG_NOSIGNAL);
        if (w <= 0) break;
        off += static_cast<size_t>(w);
      }
    }
  }
}
