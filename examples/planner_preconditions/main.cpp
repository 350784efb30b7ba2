// example_planner_preconditions — check the STRIPS preconditions of a
// blocks-world plan against the live scene KB before each action.
//
// For every action of the plan (in order) it asks the KB
//   1. the KB's own rule, can(Action) (prolog/scene.pl), and
//   2. each explicit STRIPS precondition of the action, one query each,
// and reports the action as executable or lists the preconditions that do
// not hold. With --wait SEC, an action whose preconditions fail is re-checked
// whenever the KB changes (wait_change/5 on can(Action)) for up to SEC
// seconds: the robot (or a replay) is expected to make the world catch up.
// The KB is never changed, except with --record (write role), which records
// executed(Action, T, success|failure) for each checked action.
//
// Exit codes: 0 every action's preconditions held, 1 some did not, 2 error.
#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <optional>
#include <string>
#include <vector>

#include "scenekb/client/connection.h"
#include "scenekb/client/toplevel.h"

namespace {

using scenekb::client::Connection;
using scenekb::client::ConnectOptions;
using scenekb::client::Status;
using scenekb::client::Value;

// One STRIPS precondition: a goal over the action's arguments and a text.
struct Precondition {
  std::string goal;
  std::string text;
};

// The STRIPS preconditions of the four blocks-world operators, written as KB
// queries; they mirror can/1 in prolog/scene.pl (no model of the hand: the
// robot is assumed free). X and Y are replaced by the action's arguments.
std::optional<std::vector<Precondition>> Preconditions(const Value& action) {
  auto arg = [&](size_t i) { return action.arg(i).ToString(); };
  if (!action.is_compound()) return std::nullopt;
  const std::string& f = action.functor();
  if (f == "pick" && action.arity() == 1) {
    std::string x = arg(0);
    return std::vector<Precondition>{
        {fmt::format("object({})", x), fmt::format("{} is a believed object", x)},
        {fmt::format("clear({})", x), fmt::format("nothing is on {}", x)},
        {fmt::format("(on_table({0}) ; on_ground({0}))", x),
         fmt::format("{} rests on the support surface", x)},
    };
  }
  if (f == "unstack" && action.arity() == 2) {
    std::string x = arg(0), y = arg(1);
    return std::vector<Precondition>{
        {fmt::format("on({}, {})", x, y), fmt::format("{} is on {}", x, y)},
        {fmt::format("clear({})", x), fmt::format("nothing is on {}", x)},
    };
  }
  if (f == "stack" && action.arity() == 2) {
    std::string x = arg(0), y = arg(1);
    return std::vector<Precondition>{
        {fmt::format("object({})", x), fmt::format("{} is a believed object", x)},
        {fmt::format("object({})", y), fmt::format("{} is a believed object", y)},
        {fmt::format("{} \\== {}", x, y), "the two blocks differ"},
        {fmt::format("clear({})", x), fmt::format("nothing is on {}", x)},
        {fmt::format("clear({})", y), fmt::format("nothing is on {}", y)},
        {fmt::format("\\+ on({}, {})", x, y), fmt::format("{} is not already on {}", x, y)},
        {fmt::format("\\+ above({}, {})", y, x), fmt::format("{} is not above {}", y, x)},
    };
  }
  if (f == "put" && action.arity() == 1) {
    std::string x = arg(0);
    return std::vector<Precondition>{
        {fmt::format("object({})", x), fmt::format("{} is a believed object", x)},
        {fmt::format("clear({})", x), fmt::format("nothing is on {}", x)},
        {fmt::format("on({}, _)", x), fmt::format("{} is on some object", x)},
    };
  }
  return std::nullopt;
}

// Parses "unstack(c,a), put(c), pick(a)" into action terms with the server's
// own reader (so any Prolog syntax works): L is the plan as a list.
scenekb::client::Result<std::vector<Value>> ParsePlan(Connection& conn, const std::string& plan) {
  auto r = conn.Query(
      fmt::format("term_string(T, {}), comma_list(T, L)", Value::String(plan).ToString()));
  if (!r.ok()) return r.status();
  if (r->empty()) return Status::InvalidArgument("cannot parse the plan: " + plan);
  const Value& l = (*r)[0].at("L");
  if (!l.is_list()) return Status::InvalidArgument("the plan is not a conjunction of actions");
  return l.args();
}

struct Check {
  bool can = false;                  // can(Action) holds
  std::vector<std::string> failing;  // explicit preconditions that do not hold
};

scenekb::client::Result<Check> CheckAction(Connection& conn, const Value& action,
                                           const std::vector<Precondition>& pre) {
  Check c;
  auto can = conn.Query(fmt::format("can({})", action.ToString()));
  if (!can.ok()) return can.status();
  c.can = !can->empty();
  for (const Precondition& p : pre) {
    auto r = conn.Query(p.goal);
    if (!r.ok()) return r.status();
    if (r->empty()) c.failing.push_back(fmt::format("{}  ({})", p.goal, p.text));
  }
  return c;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Check the STRIPS preconditions of a blocks-world plan against the live scene KB"};
  app.option_defaults()->always_capture_default();
  ConnectOptions options;
  std::string host, password, password_file, unix_socket;
  int port = 0;
  std::string plan = "unstack(c, a), put(c), pick(a), stack(a, b)";
  double wait_s = 0;
  bool record = false;
  app.add_option("--host", host, "server host (default 127.0.0.1, env SCENEKB_HOST)");
  app.add_option("--port", port, "server TCP port (default 7474, env SCENEKB_PORT)")
      ->default_str("");
  app.add_option("--unix", unix_socket, "Unix domain socket instead of TCP");
  app.add_option("--password", password, "password (or env SCENEKB_PASSWORD)");
  app.add_option("--password-file", password_file, "file whose first line is the password");
  app.add_option("--plan", plan, "the plan: actions separated by commas");
  app.add_option("--wait", wait_s,
                 "seconds to wait for the KB to satisfy a failing action (0: no wait)");
  app.add_flag("--record", record, "record executed(Action, T, Outcome) (write role)");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;  // usage errors exit 2, as for every scenekb tool
  }

  auto env = scenekb::client::OptionsFromEnvironment();
  if (!env.ok()) {
    fmt::print(stderr, "{}\n", env.status().ToString());
    return 2;
  }
  options = *env;
  if (!host.empty()) options.host = host;
  if (port != 0) options.port = static_cast<uint16_t>(port);
  if (!unix_socket.empty()) options.unix_socket = unix_socket;
  if (!password_file.empty()) {
    auto pw = scenekb::client::ReadPasswordFile(password_file);
    if (!pw.ok()) {
      fmt::print(stderr, "{}\n", pw.status().ToString());
      return 2;
    }
    options.password = *pw;
  }
  if (!password.empty()) options.password = password;

  auto conn_r = Connection::Connect(options);
  if (!conn_r.ok()) {
    fmt::print(stderr, "cannot connect: {}\n", conn_r.status().ToString());
    return 2;
  }
  Connection& conn = **conn_r;
  auto actions = ParsePlan(conn, plan);
  if (!actions.ok()) {
    fmt::print(stderr, "{}\n", actions.status().ToString());
    return 2;
  }

  int failed = 0;
  for (size_t i = 0; i < actions->size(); ++i) {
    const Value& action = (*actions)[i];
    auto pre = Preconditions(action);
    if (!pre.has_value()) {
      fmt::print(stderr, "unknown action {} (known: pick/1, unstack/2, stack/2, put/1)\n",
                 action.ToString());
      return 2;
    }
    auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(wait_s);
    scenekb::client::Result<Check> check = CheckAction(conn, action, *pre);
    for (;;) {
      if (!check.ok()) {
        fmt::print(stderr, "{}: {}\n", action.ToString(), check.status().ToString());
        return 2;
      }
      bool ok = check->can && check->failing.empty();
      double left =
          std::chrono::duration<double>(deadline - std::chrono::steady_clock::now()).count();
      if (ok || left <= 0) break;
      // Block until can(Action)'s truth may have changed, then check again.
      auto now = conn.Query("now(T)");
      if (!now.ok() || now->empty()) break;
      // Whole seconds: scene.pl's wait_change/5 checks its timeout with
      // must_be(nonneg, _), which takes integers only.
      int64_t wait_whole = std::max<int64_t>(1, static_cast<int64_t>(std::ceil(left)));
      auto w = conn.Query(fmt::format("wait_change(can({}), {}, _, _, {})", action.ToString(),
                                      now->at(0).at("T").ToString(), wait_whole),
                          static_cast<double>(wait_whole) + 5.0);
      if (!w.ok() && w.status().code() != Status::Code::kQueryTimeLimit) {
        fmt::print(stderr, "waiting for a change: {}\n", w.status().ToString());
        return 2;
      }
      check = CheckAction(conn, action, *pre);
    }
    bool ok = check->can && check->failing.empty();
    fmt::print("[{}] {:<16} {}\n", i + 1, action.ToString(), ok ? "OK" : "FAIL");
    for (const std::string& f : check->failing) fmt::print("      not: {}\n", f);
    if (check->can != check->failing.empty()) {
      fmt::print("      note: can/1 says {} but the explicit preconditions say {}\n",
                 check->can ? "yes" : "no", check->failing.empty() ? "yes" : "no");
    }
    if (!ok) ++failed;
    if (record) {
      auto r = conn.Query(
          fmt::format("record_executed({}, _, {})", action.ToString(), ok ? "success" : "failure"));
      if (!r.ok()) {
        fmt::print(stderr, "cannot record: {}\n", r.status().ToString());
        return 2;
      }
    }
  }
  fmt::print("{} of {} actions executable\n", actions->size() - failed, actions->size());
  return failed == 0 ? 0 : 1;
}
