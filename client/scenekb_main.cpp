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
      ->check(CLI::Range(1, 65535))
      ->default_str("");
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

std::string StripFullStop(std::string g) {
  while (!g.empty() && std::isspace(static_cast<unsigned char>(g.back()))) g.pop_back();
  if (!g.empty() && g.back() == '.' && scenekb::client::EndsWithFullStop(g)) g.pop_back();
  return g;
}

// Each line of a print_message/2 text with swipl's "ERROR: " prefix.
void PrintMessageLines(const std::string& text) {
  std::cout << std::flush;  // what the goal printed comes first, as in swipl
  size_t start = 0;
  for (;;) {
    size_t nl = text.find('\n', start);
    std::cerr << "ERROR: " << text.substr(start, nl - start) << "\n";
    if (nl == std::string::npos) break;
    start = nl + 1;
  }
}

// The formal parts of ISO errors, which MQI sends without their error/2
// wrapper (`exception(type_error(integer, b))`).
bool IsErrorFormal(const Value& t) {
  static const std::set<std::pair<std::string, size_t>> kFormal = {
      {"instantiation_error", 0}, {"uninstantiation_error", 1}, {"type_error", 2},
      {"domain_error", 2},        {"existence_error", 2},       {"existence_error", 3},
      {"permission_error", 3},    {"representation_error", 1},  {"evaluation_error", 1},
      {"resource_error", 1},      {"syntax_error", 1}};
  if (t.is_atom()) return kFormal.count({t.text(), 0}) > 0;
  return t.is_compound() && kFormal.count({t.functor(), t.arity()}) > 0;
}

// library(sandbox) reports an unknown predicate with the goal itself,
// existence_error(procedure, scene:foo(_)); swipl reports (and words) it with
// the predicate indicator scene:foo/1.
Value UnknownProcedureAsIndicator(const Value& t) {
  if (!t.is_compound() || t.functor() != "existence_error" || t.arity() != 2 ||
      !t.arg(0).is_atom() || t.arg(0).text() != "procedure") {
    return t;
  }
  const Value& p = t.arg(1);
  const bool qualified = p.is_compound() && p.functor() == ":" && p.arity() == 2;
  const Value& g = qualified ? p.arg(1) : p;
  if (!g.is_atom() && !(g.is_compound() && g.functor() != "/")) return t;
  Value pi = Value::Compound(
      "/",
      {Value::Atom(g.text()), Value::Integer(static_cast<int64_t>(g.is_atom() ? 0 : g.arity()))});
  if (qualified) pi = Value::Compound(":", {p.arg(0), pi});
  return Value::Compound("existence_error", {t.arg(0), pi});
}

// The text swipl's print_message/2 gives for an exception the server sent,
// rendered by the server itself (message_to_string/2 is sandbox-safe), so
// it reads exactly as in swipl. A syntax error in `goal` is re-read there
// to get its position and the `** here **` marker. nullopt when the server
// cannot render it (then the raw term is printed).
std::optional<std::string> RenderException(Connection& conn, const Value& term,
                                           const std::string& goal) {
  std::string query;
  if (term.is_compound() && term.functor() == "syntax_error" && !goal.empty()) {
    query = fmt::format(
        "catch((term_string(_, {}), SCENEKB_M = none), SCENEKB_E, "
        "message_to_string(SCENEKB_E, SCENEKB_M))",
        Value::String(goal).ToString());
  } else if (term.is_atom() && term.text() == "time_limit_exceeded") {
    return "Time limit exceeded";  // library(time)'s text, loaded or not
  } else {
    query = fmt::format("message_to_string({}, SCENEKB_M)",
                        IsErrorFormal(term)
                            ? "error(" + UnknownProcedureAsIndicator(term).ToString() + ", _)"
                            : term.ToString());
  }
  auto r = conn.Query(query, 5.0);
  if (!r.ok() || r->empty()) return std::nullopt;
  const Value* m = (*r)[0].Find("SCENEKB_M");
  if (m == nullptr || m->text() == "none" || m->text() == "_") return std::nullopt;
  return m->text();  // text starting with a capital arrives as a "variable": text() holds it
}

// Prints a failed query's status as swipl would: the message text for a
// Prolog exception (raw term if that cannot be rendered), else our own.
void PrintQueryError(Connection& conn, const Status& s, const std::string& goal) {
  if (s.code() == Status::Code::kPrologException && s.term() != nullptr) {
    if (auto text = RenderException(conn, *s.term(), goal)) {
      PrintMessageLines(*text);
      return;
    }
  } else if (s.code() == Status::Code::kQueryTimeLimit) {
    PrintMessageLines("Time limit exceeded");
    return;
  }
  PrintError(s);
}

// {"result":"error","error":{"code":..., "message":..., "term":<MQI JSON>,
//  "text":<print_message text>}}: `term` only for Prolog exceptions, `text`
// when the server could render it.
nlohmann::json ErrorJson(const Status& s, const std::optional<std::string>& text = std::nullopt) {
  nlohmann::json e = {{"code", Status::CodeName(s.code())}, {"message", s.message()}};
  if (s.term() != nullptr) e["term"] = nlohmann::json::parse(s.term()->ToJson());
  if (text.has_value()) e["text"] = *text;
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
    if (q.json) {
      std::cout << ErrorJson(conn.status()).dump() << "\n";
      return kExitError;
    }
    PrintError(conn.status());
    return kExitError;
  }
  auto r = (*conn)->Query(q.goal, TimeoutArg(q.timeout_s));
  if (!r.ok()) {
    if (q.json) {
      std::optional<std::string> text;
      if (r.status().term() != nullptr) {
        text = RenderException(**conn, *r.status().term(), StripFullStop(q.goal));
      }
      std::cout << ErrorJson(r.status(), text).dump() << "\n";
      return kExitError;
    }
    PrintQueryError(**conn, r.status(), StripFullStop(q.goal));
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
  double timeout_s = 0;  // end the watch after this long (0: never)
  int64_t count = 0;     // stop after this many change lines (0: never)
  bool no_initial = false;
};

// The solution set as printed instances, from a binding `L` = list of instances.
scenekb::client::Result<std::set<std::string>> Instances(const Bindings& b) {
  const Value* l = b.Find("SCENEKB_L");
  if (l == nullptr || !l->is_list())
    return Status::ProtocolError("answer without the instance list");
  std::set<std::string> out;
  for (const Value& v : l->args()) out.insert(v.ToString());
  return out;
}

// "  % step 7, stamp 3.5": where a line's solution set comes from. The stamp
// is stamp/2's (seconds of the source), absent on servers without it.
std::string StepNote(const Bindings& b) {
  const Value* t = b.Find("SCENEKB_T");
  const Value* s = b.Find("SCENEKB_S");
  std::string note = "  % step " + (t != nullptr ? t->ToString() : "?");
  if (s != nullptr && s->is_number()) note += ", stamp " + s->ToString();
  return note;
}

int RunWatch(const CommonOptions& common, const WatchOptions& w) {
  auto conn_r = ConnectFromOptions(common);
  if (!conn_r.ok()) {
    PrintError(conn_r.status());
    return kExitError;
  }
  Connection& conn = **conn_r;
  std::string goal = StripFullStop(w.goal);
  using Clock = std::chrono::steady_clock;
  const bool has_deadline = w.timeout_s > 0;
  const Clock::time_point deadline =
      Clock::now() + std::chrono::duration_cast<Clock::duration>(
                         std::chrono::duration<double>(has_deadline ? w.timeout_s : 0.0));
  // The step, its stamp and the solution set, in one query.
  const std::string state = fmt::format(
      "now(SCENEKB_T), (catch(stamp(SCENEKB_T, SCENEKB_S), _, fail) -> true ; SCENEKB_S = none), "
      "findall(({0}), ({0}), SCENEKB_L)",
      goal);
  auto init = conn.Query(state);
  if (!init.ok()) {
    PrintQueryError(conn, init.status(), goal);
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
  // `=` lines: the solutions when the watch started; `+` / `-`: changes.
  // --count counts them all, so `watch G --count 1` waits until G holds.
  auto emit = [&](char sign, const std::string& inst, const std::string& note) {
    std::cout << sign << ' ' << inst << note << '\n' << std::flush;
    ++printed;
    return w.count > 0 && printed >= w.count;
  };
  if (!w.no_initial) {
    const std::string note = StepNote((*init)[0]);
    for (const auto& inst : *current) {
      if (emit('=', inst, note)) return kExitSolutions;
    }
  }
  // One blocking run per change: wait_change/4 returns when the solution set
  // differs from that at `since`. The diff printed is computed against what
  // this client last saw, so a commit that lands between wait_change and
  // findall is never lost (the next wait returns at once for it).
  for (;;) {
    std::optional<double> limit;  // the server's default per wait
    if (has_deadline) {
      double left = std::chrono::duration<double>(deadline - Clock::now()).count();
      if (left <= 0) break;
      limit = left;
    }
    auto start = Clock::now();
    auto r = conn.Query(
        fmt::format("wait_change(({0}), {1}, _, _), {2}", goal, since.ToString(), state), limit);
    if (!r.ok()) {
      if (r.status().code() == Status::Code::kQueryTimeLimit) continue;  // nothing changed
      PrintQueryError(conn, r.status(), goal);
      return kExitError;
    }
    if (r->empty()) {
      // wait_change timed out on its own; avoid spinning if it fails at once.
      if (Clock::now() - start < std::chrono::milliseconds(50)) {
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
    const std::string note = StepNote((*r)[0]);
    for (const auto& inst : *current) {
      if (next->count(inst) == 0 && emit('-', inst, note)) return kExitSolutions;
    }
    for (const auto& inst : *next) {
      if (current->count(inst) == 0 && emit('+', inst, note)) return kExitSolutions;
    }
    current = std::move(next);
  }
  // --timeout ended it: fine without --count, short of it with one.
  return w.count > 0 ? kExitFalse : kExitSolutions;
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
    "  ;  or space, n, r, Tab    next solution\n"
    "  Enter, c, a or .          stop\n"
    "  h or ?                    these keys\n"
    "Variables starting with _ are not shown; what the goal prints is shown\n"
    "before its answer. With input from a pipe every answer is printed.\n"
    "Ctrl-C cancels a running goal. help. shows this; halt. or end of input leaves.\n";

constexpr const char* kActionHelp =
    "Actions:\n"
    "; (n,r,space,TAB): next solution    c (a,RET,.): stop\n"
    "h (?):             help\n";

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

// The goal as the console sends it: all solutions of the user's goal as a
// list of its variables' values (SCENEKB_L), what it printed (SCENEKB_O,
// each solution's output ended by \x01, since MQI servers send a goal's
// output to their own stdout) and, for an error, its print_message/2 text
// rendered on the server with the error's full context (SCENEKB_M).
std::string ConsoleGoalText(const std::string& goal, const std::vector<std::string>& names) {
  std::string tmpl = "[";
  for (size_t i = 0; i < names.size(); ++i) tmpl += (i ? "," : "") + names[i];
  tmpl += "]";
  return fmt::format(
      "with_output_to(string(SCENEKB_O), catch(findall({0}, (({1}\n), format('\\x01\\', [])), "
      "SCENEKB_L), error(SCENEKB_F, SCENEKB_C), message_to_string(error(SCENEKB_F, SCENEKB_C), "
      "SCENEKB_M)))",
      tmpl, goal);
}

// Splits the captured output at the \x01 marks: one piece before each
// solution, and what was printed after the last one.
std::vector<std::string> OutputPieces(const std::string& out) {
  std::vector<std::string> pieces(1);
  for (char c : out) {
    if (c == '\x01') {
      pieces.emplace_back();
    } else {
      pieces.back() += c;
    }
  }
  return pieces;
}

// Runs one goal; false when the connection is lost.
bool ConsoleGoal(Connection& conn, LineInput& in, const std::string& goal) {
  const std::vector<std::string> names = scenekb::client::GoalVariableNames(goal);
  Status s = conn.RunAsync(ConsoleGoalText(goal, names), /*find_all=*/true);
  if (!s.ok()) {
    PrintQueryError(conn, s, goal);
    return !s.IsConnectionLost();
  }
  bool cancelled = false;
  auto a = NextAnswer(conn, &cancelled);
  if (!a.ok()) {
    if (a.status().code() == Status::Code::kCancelled && cancelled) {
      std::cout << "% Cancelled.\n";
    } else {
      std::cout << std::flush;
      PrintQueryError(conn, a.status(), goal);
    }
    return !a.status().IsConnectionLost();
  }
  if (a->kind != AsyncAnswer::Kind::kSolutions || a->solutions.empty()) {
    std::cout << "false.\n\n";  // cannot happen: the wrapper always succeeds
    return true;
  }
  const Bindings& reply = a->solutions.at(0);
  const Value* out = reply.Find("SCENEKB_O");
  const Value* msg = reply.Find("SCENEKB_M");
  const Value* list = reply.Find("SCENEKB_L");
  std::vector<std::string> pieces = OutputPieces(out != nullptr ? out->text() : "");
  if (msg != nullptr && msg->text() != "_") {
    std::string all;
    for (const auto& p : pieces) all += p;
    std::cout << all << std::flush;
    PrintMessageLines(msg->text());
    return true;
  }
  if (list == nullptr || !list->is_list()) {
    PrintError(Status::ProtocolError("answer without the solution list"));
    return true;
  }
  const std::vector<Value>& solutions = list->args();
  for (size_t i = 0; i < solutions.size(); ++i) {
    std::cout << pieces.at(i);
    Bindings b;
    const Value& values = solutions[i];
    for (size_t k = 0; k < names.size() && k < values.arity(); ++k) {
      if (names[k][0] != '_') b.Set(names[k], values.arg(k));  // swipl hides _X too
    }
    std::cout << scenekb::client::FormatSolution(b);
    // The last answer ends with `.` unless the goal printed more while
    // looking for another (then it is shown on `;`, with `false.`).
    const bool last = i + 1 == solutions.size() && pieces.back().empty();
    if (last) {
      std::cout << ".\n\n";
      return true;
    }
    if (!in.tty()) {  // piped: every answer, as `scenekb query` prints them
      std::cout << " ;\n";
      continue;
    }
    std::cout << " " << std::flush;
    for (;;) {
      char action = in.ReadAction();
      if (action == ';' || action == ' ' || action == 'n' || action == 'r' || action == '\t') {
        std::cout << ";\n";
        break;
      }
      if (action == '\n' || action == '\r' || action == 'c' || action == 'a' || action == '.') {
        std::cout << ".\n\n";
        return true;
      }
      if (action == 'h' || action == '?') {
        std::cout << "\n" << kActionHelp << "Action? " << std::flush;
        continue;
      }
      std::cout << "Unknown action: " << action << " (h for help)\nAction? " << std::flush;
    }
  }
  std::cout << pieces.back() << "false.\n\n";
  return true;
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
  std::string history;              // a fleet's PostgreSQL store instead of a daemon
  std::vector<std::string> robots;  // of history; empty = all
};

int RunExport(const CommonOptions& common, const ExportOptions& x) {
  if (x.aleph_dir.empty() == x.popper_dir.empty()) {
    std::cerr << "scenekb export: give exactly one of --aleph DIR, --popper DIR\n";
    return kExitError;
  }
  auto episodes = [&]() -> scenekb::client::Result<std::vector<scenekb::client::IlpEpisode>> {
    if (!x.history.empty()) return scenekb::client::FetchEpisodesFromHistory(x.history, x.robots);
    auto conn_r = ConnectFromOptions(common);
    if (!conn_r.ok()) return conn_r.status();
    return scenekb::client::FetchEpisodes(**conn_r);
  }();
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
  app.option_defaults()->always_capture_default();
  app.footer(
      "Exit codes: 0 solutions (or a clean end), 1 the goal failed (watch: --count not reached "
      "in --timeout), 2 usage or error.");
  CommonOptions common;
  AddCommonOptions(app, common);

  QueryOptions q;
  CLI::App* query =
      app.add_subcommand("query", "run a goal, print all solutions like the SWI toplevel");
  query->add_option("goal", q.goal, "Prolog goal, e.g. 'on(X, Y)'")->required();
  query->add_flag("--json", q.json,
                  "print {\"result\": \"true\"|\"false\", \"solutions\": [{VAR: VALUE}]} "
                  "with values in MQI's JSON: atoms and strings as JSON strings, compounds as "
                  "{\"functor\": F, \"args\": [...]}, lists as arrays; an unbound variable is a "
                  "string starting with _ or a capital (\"_\" alone when it occurs once, \"A\", "
                  "\"B\", ... when shared), exactly as MQI clients such as swiplserver get it; "
                  "errors as {\"result\": \"error\", \"error\": {\"code\", \"message\", "
                  "\"term\", \"text\"}}");
  query->add_option("--timeout", q.timeout_s,
                    "server-side time limit in seconds (0: server default, <0: none)");

  WatchOptions w;
  CLI::App* watch = app.add_subcommand("watch", "print + / - lines as the goal's solutions change");
  watch->add_option("goal", w.goal, "Prolog goal, e.g. 'on(X, Y)'")->required();
  watch->add_option("--timeout", w.timeout_s,
                    "end the watch after this many seconds (0: never); with --count, exit 1 "
                    "when fewer changes came");
  watch->add_option("--count", w.count,
                    "exit after this many = / + / - lines (0: never; 1: until the goal holds)");
  watch->add_flag("--no-initial", w.no_initial,
                  "do not print the current solutions (the `=` lines) first");
  watch->footer(
      "Prints `= on(a,b)  % step 7, stamp 3.5` for each solution when it starts, then "
      "`+ ...` / `- ...` lines with the step and stamp of the change.");

  CLI::App* console =
      app.add_subcommand("console", "interactive Prolog console against the live KB");

  ExportOptions x;
  CLI::App* exp = app.add_subcommand(
      "export", "write the recorded executions and their contexts as an ILP problem");
  exp->add_option("--aleph", x.aleph_dir, "directory for scene.b, scene.f, scene.n (Aleph)");
  exp->add_option("--popper", x.popper_dir, "directory for bk.pl, exs.pl, bias.pl (Popper)");
  auto* exp_history = exp->add_option(
      "--history", x.history,
      "read every robot's executions from this PostgreSQL history store (scenekbd --history), "
      "not from a daemon");
  exp->add_option("--robots", x.robots, "only these robots of --history (a,b; default: all)")
      ->delimiter(',')
      ->needs(exp_history);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // A mistyped command: CLI11 would only say that one is required.
    if (dynamic_cast<const CLI::RequiredError*>(&e) != nullptr && app.get_subcommands().empty()) {
      for (const std::string& arg : app.remaining()) {
        if (!arg.empty() && arg[0] != '-') {
          std::cerr << "scenekb: unknown command '" << arg
                    << "' (commands: query, watch, console, export; --help for more)\n";
          return kExitError;
        }
      }
    }
    return app.exit(e) == 0 ? kExitSolutions : kExitError;  // CLI11's 105-109 are usage errors
  }
  ::signal(SIGPIPE, SIG_IGN);
  if (*query) return RunQuery(common, q);
  if (*watch) return RunWatch(common, w);
  if (*console) return RunConsole(common);
  if (*exp) return RunExport(common, x);
  return kExitError;
}
