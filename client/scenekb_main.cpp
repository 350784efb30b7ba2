// scenekb — command-line client of scenekbd (any MQI 1.0 server works).
//
//   scenekb query 'on(X,Y)'      all solutions, printed like the SWI toplevel (or --json)
//   scenekb watch 'on(X,Y)'      `+ on(a,b)` / `- on(a,b)` as the KB changes
//   scenekb console              interactive Prolog console against the live KB
//
// Exit codes: 0 solutions (or a clean end), 1 the goal failed, 2 an error.
// Subcommands live in the table in main(); `export` (issue 6) plugs in there.
#include <fmt/format.h>
#include <signal.h>
#include <termios.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#ifdef SCENEKB_HAVE_LIBEDIT
#include <editline/readline.h>
#endif

#include "scenekb/client/connection.h"
#include "scenekb/client/ilp_export.h"
#include "scenekb/client/toplevel.h"

namespace {

using scenekb::client::AsyncAnswer;
using scenekb::client::Bindings;
using scenekb::client::Connection;
using scenekb::client::ConnectOptions;
using scenekb::client::Status;
using scenekb::client::Value;

constexpr int kExitSolutions = 0;
constexpr int kExitFalse = 1;
constexpr int kExitError = 2;

struct CommonOptions {
  std::string host;
  int port = 0;
  std::string unix_socket;
  std::string password;
  std::string password_file;
  double connect_timeout_s = 5.0;
};

void AddCommonOptions(CLI::App& app, CommonOptions& o) {
  app.add_option("--host", o.host, "server host (default 127.0.0.1, env SCENEKB_HOST)");
  app.add_option("--port", o.port, "server TCP port (default 7474, env SCENEKB_PORT)")
      ->check(CLI::Range(1, 65535));
  app.add_option("--unix", o.unix_socket, "connect to this Unix domain socket instead of TCP");
  app.add_option("--password", o.password,
                 "password (prefer --password-file or env SCENEKB_PASSWORD)");
  app.add_option("--password-file", o.password_file, "file whose first line is the password");
  app.add_option("--connect-timeout", o.connect_timeout_s, "seconds to wait for the connection");
}

std::string Where(const ConnectOptions& o) {
  return o.unix_socket.empty() ? fmt::format("{}:{}", o.host, o.port) : "unix:" + o.unix_socket;
}

// Command line beats environment beats defaults.
scenekb::client::Result<ConnectOptions> ResolveOptions(const CommonOptions& c) {
  auto env = scenekb::client::OptionsFromEnvironment();
  if (!env.ok()) return env.status();
  ConnectOptions o = *env;
  if (!c.host.empty()) o.host = c.host;
  if (c.port != 0) o.port = static_cast<uint16_t>(c.port);
  if (!c.unix_socket.empty()) o.unix_socket = c.unix_socket;
  if (!c.password_file.empty()) {
    auto pw = scenekb::client::ReadPasswordFile(c.password_file);
    if (!pw.ok()) return pw.status();
    o.password = *pw;
  }
  if (!c.password.empty()) o.password = c.password;
  o.connect_timeout = std::chrono::milliseconds(static_cast<int64_t>(c.connect_timeout_s * 1000));
  return o;
}

scenekb::client::Result<std::unique_ptr<Connection>> ConnectFromOptions(const CommonOptions& c) {
  auto o = ResolveOptions(c);
  if (!o.ok()) return o.status();
  auto conn = Connection::Connect(*o);
  if (!conn.ok() && conn.status().message().find(Where(*o)) == std::string::npos) {
    return Status::Make(conn.status().code(),
                        fmt::format("{} ({})", conn.status().message(), Where(*o)));
  }
  return conn;
}

void PrintError(const Status& s) {
  if (s.code() == Status::Code::kPrologException) {
    std::cerr << "ERROR: " << s.message() << "\n";
  } else {
    std::cerr << "scenekb: " << s.ToString() << "\n";
  }
}

nlohmann::json ErrorJson(const Status& s) {
  nlohmann::json e = {{"code", Status::CodeName(s.code())}, {"message", s.message()}};
  if (s.term() != nullptr) e["term"] = nlohmann::json::parse(s.term()->ToJson());
  return {{"result", "error"}, {"error", e}};
}

std::optional<double> TimeoutArg(double t) {
  if (t == 0) return std::nullopt;  // the server's default
  return t;
}

// ---------------------------------------------------------------- query

struct QueryOptions {
  std::string goal;
  bool json = false;
  double timeout_s = 0;
};

int RunQuery(const CommonOptions& common, const QueryOptions& q) {
  auto conn = ConnectFromOptions(common);
  if (!conn.ok()) {
    if (q.json) std::cout << ErrorJson(conn.status()).dump() << "\n";
    PrintError(conn.status());
    return kExitError;
  }
  auto r = (*conn)->Query(q.goal, TimeoutArg(q.timeout_s));
  if (!r.ok()) {
    if (q.json) std::cout << ErrorJson(r.status()).dump() << "\n";
    PrintError(r.status());
    return kExitError;
  }
  if (q.json) {
    std::cout << scenekb::client::AnswersToJson(*r) << "\n";
  } else {
    std::cout << scenekb::client::FormatAnswers(*r);
  }
  return r->empty() ? kExitFalse : kExitSolutions;
}

// ---------------------------------------------------------------- watch

struct WatchOptions {
  std::string goal;
  double timeout_s = 0;  // per wait; 0: the server's default
  int64_t count = 0;     // stop after this many change lines (0: never)
  bool no_initial = false;
};

std::string StripFullStop(std::string g) {
  while (!g.empty() && std::isspace(static_cast<unsigned char>(g.back()))) g.pop_back();
  if (!g.empty() && g.back() == '.' && scenekb::client::EndsWithFullStop(g)) g.pop_back();
  return g;
}

// The solution set as printed instances, from a binding `L` = list of instances.
scenekb::client::Result<std::set<std::string>> Instances(const Bindings& b) {
  const Value* l = b.Find("SCENEKB_L");
  if (l == nullptr || !l->is_list())
    return Status::ProtocolError("answer without the instance list");
  std::set<std::string> out;
  for (const Value& v : l->args()) out.insert(v.ToString());
  return out;
}

int RunWatch(const CommonOptions& common, const WatchOptions& w) {
  auto conn_r = ConnectFromOptions(common);
  if (!conn_r.ok()) {
    PrintError(conn_r.status());
    return kExitError;
  }
  Connection& conn = **conn_r;
  std::string goal = StripFullStop(w.goal);
  // Current step and solution set, in one query.
  auto init = conn.Query(fmt::format("now(SCENEKB_T), findall(({0}), ({0}), SCENEKB_L)", goal));
  if (!init.ok()) {
    PrintError(init.status());
    return kExitError;
  }
  if (init->empty()) {
    std::cerr << "scenekb: the server has no current step (now/1 failed)\n";
    return kExitError;
  }
  Value since = (*init)[0].at("SCENEKB_T");
  auto current = Instances((*init)[0]);
  if (!current.ok()) {
    PrintError(current.status());
    return kExitError;
  }
  int64_t printed = 0;
  auto emit = [&](char sign, const std::string& inst) {
    std::cout << sign << ' ' << inst << '\n' << std::flush;
    ++printed;
    return w.count > 0 && printed >= w.count;
  };
  if (!w.no_initial) {
    for (const auto& inst : *current) {
      if (emit('+', inst)) return kExitSolutions;
    }
  }
  // One blocking run per change: wait_change/4 returns when the solution set
  // differs from that at `since`. The diff printed is computed against what
  // this client last saw, so a commit that lands between wait_change and
  // findall is never lost (the next wait returns at once for it).
  for (;;) {
    auto start = std::chrono::steady_clock::now();
    auto r = conn.Query(fmt::format("wait_change(({0}), {1}, _, _), now(SCENEKB_T), "
                                    "findall(({0}), ({0}), SCENEKB_L)",
                                    goal, since.ToString()),
                        TimeoutArg(w.timeout_s));
    if (!r.ok()) {
      if (r.status().code() == Status::Code::kQueryTimeLimit) continue;  // nothing changed
      PrintError(r.status());
      return kExitError;
    }
    if (r->empty()) {
      // wait_change timed out on its own; avoid spinning if it fails at once.
      if (std::chrono::steady_clock::now() - start < std::chrono::milliseconds(50)) {
        std::this_thread::sleep_for(std::chrono::milliseconds(200));
      }
      continue;
    }
    since = (*r)[0].at("SCENEKB_T");
    auto next = Instances((*r)[0]);
    if (!next.ok()) {
      PrintError(next.status());
      return kExitError;
    }
    for (const auto& inst : *current) {
      if (next->count(inst) == 0 && emit('-', inst)) return kExitSolutions;
    }
    for (const auto& inst : *next) {
      if (current->count(inst) == 0 && emit('+', inst)) return kExitSolutions;
    }
    current = std::move(next);
  }
}

// ---------------------------------------------------------------- console

std::atomic<bool> g_interrupted{false};
void OnSigint(int) { g_interrupted = true; }

// Line input: libedit with history on a terminal, plain stdin otherwise.
class LineInput {
 public:
  LineInput() : tty_(isatty(STDIN_FILENO) != 0) {
#ifdef SCENEKB_HAVE_LIBEDIT
    if (tty_) {
      using_history();
      if (const char* home = std::getenv("HOME"))
        history_file_ = std::string(home) + "/.scenekb_history";
      if (!history_file_.empty()) read_history(history_file_.c_str());
    }
#endif
  }
  ~LineInput() {
#ifdef SCENEKB_HAVE_LIBEDIT
    if (tty_ && !history_file_.empty()) write_history(history_file_.c_str());
#endif
  }
  bool tty() const { return tty_; }

  std::optional<std::string> ReadLine(const char* prompt) {
#ifdef SCENEKB_HAVE_LIBEDIT
    if (tty_) {
      char* line = readline(prompt);
      if (line == nullptr) return std::nullopt;
      std::string s(line);
      std::free(line);
      return s;
    }
#endif
    if (tty_) std::cout << prompt << std::flush;
    std::string s;
    if (!std::getline(std::cin, s)) return std::nullopt;
    return s;
  }

  void AddHistory(const std::string& entry) {
#ifdef SCENEKB_HAVE_LIBEDIT
    if (tty_) add_history(entry.c_str());
#else
    (void)entry;
#endif
  }

  // The user's answer after a solution: one key on a terminal, else the first
  // character of the next line ('\n' for an empty line, EOF as '\n').
  char ReadAction() {
    if (tty_) {
      termios old{};
      tcgetattr(STDIN_FILENO, &old);
      termios raw = old;
      raw.c_lflag &= static_cast<tcflag_t>(~(ICANON | ECHO));
      raw.c_cc[VMIN] = 1;
      raw.c_cc[VTIME] = 0;
      tcsetattr(STDIN_FILENO, TCSANOW, &raw);
      char c = '\n';
      if (::read(STDIN_FILENO, &c, 1) != 1) c = '\n';
      tcsetattr(STDIN_FILENO, TCSANOW, &old);
      return c;
    }
    std::string s;
    if (!std::getline(std::cin, s)) return '\n';
    auto it = std::find_if(s.begin(), s.end(),
                           [](char ch) { return !std::isspace(static_cast<unsigned char>(ch)); });
    return it == s.end() ? '\n' : *it;
  }

 private:
  bool tty_;
  std::string history_file_;
};

constexpr const char* kConsoleHelp =
    "scenekb console: Prolog goals run on the live KB (module scene), e.g.\n"
    "  ?- on(X, Y).              which objects are on which\n"
    "  ?- color(O, red), shape(O, S).\n"
    "  ?- holds(on(A, B), From, To).\n"
    "End a goal with '.' (it may span lines). After an answer:\n"
    "  ;  or space, n, r    next solution\n"
    "  Enter, c, a or .     stop\n"
    "Ctrl-C cancels a running goal. help. shows this; halt. or end of input leaves.\n";

// Waits for the next async result, cancelling on Ctrl-C.
scenekb::client::Result<AsyncAnswer> NextAnswer(Connection& conn, bool* cancelled) {
  for (;;) {
    auto a = conn.AsyncResult(0.25);
    if (a.ok() || a.status().code() != Status::Code::kResultNotAvailable) return a;
    if (g_interrupted.exchange(false)) {
      *cancelled = true;
      Status s = conn.CancelAsync();
      if (!s.ok() && s.code() != Status::Code::kNoQuery) return s;
    }
  }
}

// Runs one goal interactively; false when the connection is lost.
bool ConsoleGoal(Connection& conn, LineInput& in, const std::string& goal) {
  Status s = conn.RunAsync(goal, /*find_all=*/false);
  if (!s.ok()) {
    PrintError(s);
    return !s.IsConnectionLost();
  }
  bool cancelled = false;
  auto a = NextAnswer(conn, &cancelled);
  for (;;) {
    if (!a.ok()) {
      if (a.status().code() == Status::Code::kCancelled && cancelled) {
        std::cout << "% Cancelled.\n";
      } else {
        PrintError(a.status());
      }
      return !a.status().IsConnectionLost();
    }
    if (a->kind == AsyncAnswer::Kind::kFalse || a->kind == AsyncAnswer::Kind::kDone) {
      std::cout << "false.\n\n";
      if (a->kind == AsyncAnswer::Kind::kFalse) (void)conn.AsyncResult(5.0);  // its no_more_results
      return true;
    }
    std::string text = scenekb::client::FormatSolution(a->solutions.at(0));
    // Look one answer ahead so a last answer ends with `.` like the toplevel.
    auto ahead = conn.AsyncResult(0.05);
    if (ahead.ok() && ahead->kind == AsyncAnswer::Kind::kDone) {
      std::cout << text << ".\n\n";
      return true;
    }
    if (!ahead.ok() && ahead.status().code() != Status::Code::kResultNotAvailable) {
      std::cout << text << "\n";
      a = std::move(ahead);
      continue;
    }
    std::cout << text << " " << std::flush;
    char action = in.ReadAction();
    if (action == ';' || action == ' ' || action == 'n' || action == 'r' || action == '\t') {
      std::cout << ";\n";
      if (ahead.ok()) {
        a = std::move(ahead);
      } else {
        a = NextAnswer(conn, &cancelled);
      }
      continue;
    }
    std::cout << ".\n\n";
    Status d = conn.CancelAndDrain();
    if (!d.ok()) {
      PrintError(d);
      return !d.IsConnectionLost();
    }
    return true;
  }
}

int RunConsole(const CommonOptions& common) {
  auto conn_r = ConnectFromOptions(common);
  if (!conn_r.ok()) {
    PrintError(conn_r.status());
    return kExitError;
  }
  Connection& conn = **conn_r;
  LineInput in;
  struct sigaction sa {};
  sa.sa_handler = OnSigint;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGINT, &sa, nullptr);
  auto o = ResolveOptions(common);
  std::cout << fmt::format("scenekb console on {} (MQI {}.{}). help. for help, halt. to leave.\n",
                           o.ok() ? Where(*o) : "?", conn.protocol_major(), conn.protocol_minor());
  for (;;) {
    std::string text;
    bool eof = false;
    for (;;) {
      auto line = in.ReadLine(text.empty() ? "?- " : "|    ");
      if (!line.has_value()) {
        eof = true;
        break;
      }
      g_interrupted = false;
      if (text.empty() && line->find_first_not_of(" \t\r") == std::string::npos) continue;
      if (!text.empty()) text += '\n';
      text += *line;
      if (scenekb::client::EndsWithFullStop(text)) break;
    }
    if (eof) {
      if (in.tty()) std::cout << "\n";
      return kExitSolutions;
    }
    in.AddHistory(text);
    std::string goal = StripFullStop(text);
    size_t first = goal.find_first_not_of(" \t\n\r");
    goal = first == std::string::npos ? "" : goal.substr(first);
    if (goal == "halt") return kExitSolutions;
    if (goal == "help") {
      std::cout << kConsoleHelp;
      continue;
    }
    if (!ConsoleGoal(conn, in, goal)) return kExitError;
  }
}

// `export --aleph DIR | --popper DIR`: the recorded executions and their
// contexts as an ILP problem (ilp_export.h).
struct ExportOptions {
  std::string aleph_dir, popper_dir;
};

int RunExport(const CommonOptions& common, const ExportOptions& x) {
  if (x.aleph_dir.empty() == x.popper_dir.empty()) {
    std::cerr << "scenekb export: give exactly one of --aleph DIR, --popper DIR\n";
    return kExitError;
  }
  auto conn_r = ConnectFromOptions(common);
  if (!conn_r.ok()) {
    PrintError(conn_r.status());
    return kExitError;
  }
  auto episodes = scenekb::client::FetchEpisodes(**conn_r);
  if (!episodes.ok()) {
    PrintError(episodes.status());
    return kExitError;
  }
  bool aleph = !x.aleph_dir.empty();
  const std::string& dir = aleph ? x.aleph_dir : x.popper_dir;
  Status s = scenekb::client::WriteIlpProblem(
      *episodes, aleph ? scenekb::client::IlpFormat::kAleph : scenekb::client::IlpFormat::kPopper,
      dir);
  if (!s.ok()) {
    PrintError(s);
    return kExitError;
  }
  size_t failed = 0;
  for (const auto& e : *episodes) failed += e.failed ? 1 : 0;
  std::cout << fmt::format("wrote {} episodes ({} failed, {} succeeded) to {} ({})\n",
                           episodes->size(), failed, episodes->size() - failed, dir,
                           aleph ? "scene.b, scene.f, scene.n" : "bk.pl, exs.pl, bias.pl");
  return kExitSolutions;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"scenekb: query the live scene knowledge base of scenekbd (MQI 1.0)"};
  app.require_subcommand(1);
  app.fallthrough();
  CommonOptions common;
  AddCommonOptions(app, common);

  QueryOptions q;
  CLI::App* query =
      app.add_subcommand("query", "run a goal, print all solutions like the SWI toplevel");
  query->add_option("goal", q.goal, "Prolog goal, e.g. 'on(X, Y)'")->required();
  query->add_flag("--json", q.json, "print the solutions as JSON");
  query->add_option("--timeout", q.timeout_s,
                    "server-side time limit in seconds (0: server default, <0: none)");

  WatchOptions w;
  CLI::App* watch = app.add_subcommand("watch", "print + / - lines as the goal's solutions change");
  watch->add_option("goal", w.goal, "Prolog goal, e.g. 'on(X, Y)'")->required();
  watch->add_option("--timeout", w.timeout_s,
                    "time limit of one wait in seconds (0: server default)");
  watch->add_option("--count", w.count, "exit after this many + / - lines");
  watch->add_flag("--no-initial", w.no_initial, "do not print the current solutions first");

  CLI::App* console =
      app.add_subcommand("console", "interactive Prolog console against the live KB");

  ExportOptions x;
  CLI::App* exp = app.add_subcommand(
      "export", "write the recorded executions and their contexts as an ILP problem");
  exp->add_option("--aleph", x.aleph_dir, "directory for scene.b, scene.f, scene.n (Aleph)");
  exp->add_option("--popper", x.popper_dir, "directory for bk.pl, exs.pl, bias.pl (Popper)");

  CLI11_PARSE(app, argc, argv);
  ::signal(SIGPIPE, SIG_IGN);
  if (*query) return RunQuery(common, q);
  if (*watch) return RunWatch(common, w);
  if (*console) return RunConsole(common);
  if (*exp) return RunExport(common, x);
  return kExitError;
}
