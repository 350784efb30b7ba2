// FetchEpisodesFromHistory (ilp_export.h): the executions and contexts of a
// fleet read straight from its PostgreSQL history store (the schema of
// prolog/src/postgres/sql_postgres.cpp, README "History store"), no daemon
// needed. Built with SCENEKB_POSTGRES.
#include <libpq-fe.h>

#include <algorithm>
#include <charconv>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <set>
#include <string_view>
#include <utility>
#include <vector>

#include "scenekb/client/ilp_export.h"

namespace scenekb::client {

namespace {

// Reads the store's text of a term: write_canonical output (record_executed
// stores actions with ~k) and the canonical facts (atoms, quoted atoms,
// numbers); also variables, strings and lists. No operators.
class TermReader {
 public:
  explicit TermReader(std::string_view s) : s_(s) {}

  std::optional<Value> Read() {
    auto v = Term();
    Skip();
    if (!v || i_ != s_.size()) return std::nullopt;
    return v;
  }

 private:
  void Skip() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\n' || s_[i_] == '\t')) ++i_;
  }
  bool Eat(char c) {
    Skip();
    if (i_ < s_.size() && s_[i_] == c) {
      ++i_;
      return true;
    }
    return false;
  }
  static bool Alnum(char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_';
  }
  std::optional<std::string> Quoted(char q) {
    std::string out;
    ++i_;
    while (i_ < s_.size()) {
      char c = s_[i_++];
      if (c == q) {
        if (i_ < s_.size() && s_[i_] == q) {
          out += q;
          ++i_;
          continue;
        }
        return out;
      }
      if (c == '\\' && i_ < s_.size()) {
        char e = s_[i_++];
        out += e == 'n' ? '\n' : e == 't' ? '\t' : e;
        continue;
      }
      out += c;
    }
    return std::nullopt;
  }
  std::optional<std::vector<Value>> Args(char close) {
    std::vector<Value> args;
    while (true) {
      auto a = Term();
      if (!a) return std::nullopt;
      args.push_back(std::move(*a));
      if (Eat(',')) continue;
      if (Eat(close)) return args;
      return std::nullopt;
    }
  }
  std::optional<Value> Term() {
    Skip();
    if (i_ >= s_.size()) return std::nullopt;
    char c = s_[i_];
    if (c == '[') {
      ++i_;
      if (Eat(']')) return Value::Atom("[]");
      auto items = Args(']');
      if (!items) return std::nullopt;
      return Value::List(std::move(*items));
    }
    if (c == '"') {
      auto t = Quoted('"');
      if (!t) return std::nullopt;
      return Value::String(std::move(*t));
    }
    if (c == '-' || (c >= '0' && c <= '9')) {
      size_t j = i_ + (c == '-' ? 1 : 0);
      bool is_float = false;
      while (j < s_.size() && ((s_[j] >= '0' && s_[j] <= '9') || s_[j] == '.' || s_[j] == 'e' ||
                               s_[j] == 'E' || ((s_[j] == '+' || s_[j] == '-') &&
                                                (s_[j - 1] == 'e' || s_[j - 1] == 'E')))) {
        is_float = is_float || s_[j] == '.' || s_[j] == 'e' || s_[j] == 'E';
        ++j;
      }
      std::string_view num = s_.substr(i_, j - i_);
      i_ = j;
      if (is_float) {
        double d = 0;
        auto r = std::from_chars(num.data(), num.data() + num.size(), d);
        if (r.ec != std::errc()) return std::nullopt;
        return Value::Float(d);
      }
      return Value::BigInteger(num);
    }
    std::string name;
    if (c == '\'') {
      auto t = Quoted('\'');
      if (!t) return std::nullopt;
      name = std::move(*t);
    } else if (Alnum(c)) {
      size_t j = i_;
      while (j < s_.size() && Alnum(s_[j])) ++j;
      name = std::string(s_.substr(i_, j - i_));
      i_ = j;
      if (c == '_' || (c >= 'A' && c <= 'Z')) return Value::Variable(name);
    } else {
      return std::nullopt;
    }
    if (i_ < s_.size() && s_[i_] == '(') {
      ++i_;
      auto args = Args(')');
      if (!args) return std::nullopt;
      return Value::Compound(std::move(name), std::move(*args));
    }
    return Value::Atom(std::move(name));
  }

  std::string_view s_;
  size_t i_ = 0;
};

struct Result_ {  // owns r; never copied (a copy would clear it twice)
  PGresult* r;
  ~Result_() { PQclear(r); }
};

// Runs a query with text parameters; an error Status says what it read.
Result<std::unique_ptr<Result_>> Query(PGconn* c, const std::string& location, const char* sql,
                                      const std::vector<std::string>& params,
                                      const std::string& what) {
  std::vector<const char*> p;
  for (const auto& v : params) p.push_back(v.c_str());
  auto r = std::make_unique<Result_>(Result_{nullptr});
  r->r = PQexecParams(c, sql, static_cast<int>(p.size()), nullptr, p.data(), nullptr, nullptr, 0);
  if (PQresultStatus(r->r) != PGRES_TUPLES_OK) {
    return Status::IoError(location + ": read " + what + ": " + PQresultErrorMessage(r->r));
  }
  return r;
}

Result<Value> ReadStored(const std::string& location, const char* text, const char* what) {
  auto v = TermReader(text).Read();
  if (!v) return Status::InvalidArgument(location + ": unreadable " + what + " " + text);
  return std::move(*v);
}

// The context, state_at(T) of `robot`: as history_read.cpp's '$kb_db_state_at'
// does it, from the stored checkpoint at the greatest step C =< T (written
// every HistoryStore::kCheckpointEvery steps), minus the facts that held at C
// and stopped by T, plus those that started in (C, T] and still held at T,
// so an execution a month back costs one checkpoint and the changes of at
// most one checkpoint period, not a scan of everything after it. Without a
// checkpoint at or before T (a store written before checkpoints, or one
// whose older history was dropped), the intervals covering T.
// Sorted by their text, as the store prints them.
Result<std::vector<Value>> StateAt(PGconn* c, const std::string& location,
                                   const std::string& robot, int64_t t) {
  std::string ts = std::to_string(t), what = "the state of robot " + robot + " at " + ts;
  std::vector<Value> out;
  auto cp = Query(c, location,
                  "SELECT step, next_id, facts, (SELECT next_id FROM checkpoints WHERE robot = $1 "
                  "AND step > $2 ORDER BY step LIMIT 1) FROM checkpoints WHERE robot = $1 AND "
                  "step <= $2 ORDER BY step DESC LIMIT 1",
                  {robot, ts}, what);
  if (!cp.ok()) return cp.status();
  PGresult* r = cp.value()->r;
  if (PQntuples(r) == 0) {
    auto all = Query(c, location,
                     "SELECT fact FROM intervals WHERE robot = $1 AND from_step <= $2 "
                     "AND (until_step IS NULL OR until_step > $2)",
                     {robot, ts}, what);
    if (!all.ok()) return all.status();
    for (int k = 0; k < PQntuples(all.value()->r); ++k) {
      auto f = ReadStored(location, PQgetvalue(all.value()->r, k, 0), "fact");
      if (!f.ok()) return f.status();
      out.push_back(std::move(f).value());
    }
  } else {
    std::string step = PQgetvalue(r, 0, 0), next_id = PQgetvalue(r, 0, 1);
    std::string end_id = PQgetisnull(r, 0, 3) ? std::to_string(INT64_MAX) : PQgetvalue(r, 0, 3);
    auto list = ReadStored(location, PQgetvalue(r, 0, 2), "checkpoint");
    if (!list.ok()) return list.status();
    std::set<Value> held;
    if (list.value().is_list()) {
      for (const Value& f : list.value().args()) held.insert(f);
    }
    auto gone = Query(c, location,
                      "SELECT fact FROM intervals WHERE robot = $1 AND until_step > $2 "
                      "AND until_step <= $3 AND from_step <= $2",
                      {robot, step, ts}, what);
    if (!gone.ok()) return gone.status();
    for (int k = 0; k < PQntuples(gone.value()->r); ++k) {
      auto f = ReadStored(location, PQgetvalue(gone.value()->r, k, 0), "fact");
      if (!f.ok()) return f.status();
      held.erase(f.value());
    }
    auto opened = Query(c, location,
                        "SELECT fact FROM intervals WHERE robot = $1 AND id >= $2 AND id < $3 "
                        "AND from_step <= $4 AND (until_step IS NULL OR until_step > $4)",
                        {robot, next_id, end_id, ts}, what);
    if (!opened.ok()) return opened.status();
    for (int k = 0; k < PQntuples(opened.value()->r); ++k) {
      auto f = ReadStored(location, PQgetvalue(opened.value()->r, k, 0), "fact");
      if (!f.ok()) return f.status();
      held.insert(std::move(f).value());
    }
    out.assign(held.begin(), held.end());
  }
  std::vector<std::pair<std::string, Value>> keyed;
  for (Value& f : out) keyed.emplace_back(f.ToString(), std::move(f));
  std::sort(keyed.begin(), keyed.end(),
            [](const auto& a, const auto& b) { return a.first < b.first; });
  out.clear();
  for (auto& [text, f] : keyed) out.push_back(std::move(f));
  return out;
}

}  // namespace

Result<std::vector<IlpEpisode>> FetchEpisodesFromHistory(const std::string& location,
                                                         const std::vector<std::string>& robots) {
  std::unique_ptr<PGconn, decltype(&PQfinish)> c(PQconnectdb(location.c_str()), &PQfinish);
  if (!c || PQstatus(c.get()) != CONNECTION_OK) {
    std::string why = c ? PQerrorMessage(c.get()) : "out of memory";
    while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) why.pop_back();
    return Status::IoError("cannot open the history database " + location + ": " + why);
  }
  {
    Result_ meta{PQexec(c.get(),
                        "SELECT value FROM scenekb_meta WHERE name = 'application' "
                        "AND value = 'scenekb history'")};
    if (PQresultStatus(meta.r) != PGRES_TUPLES_OK || PQntuples(meta.r) != 1) {
      return Status::InvalidArgument(location + " is not a scenekb history database (" +
                                     PQresultErrorMessage(meta.r) + ")");
    }
  }
  // The robots as a text array literal for = ANY($1); NULL = all.
  std::string list = "{";
  for (size_t i = 0; i < robots.size(); ++i) {
    list += (i ? ",\"" : "\"");
    for (char ch : robots[i]) {
      if (ch == '"' || ch == '\\') list += '\\';
      list += ch;
    }
    list += '"';
  }
  list += '}';
  const char* param[1] = {robots.empty() ? nullptr : list.c_str()};
  Result_ ex{PQexecParams(c.get(),
                          "SELECT robot, action, step, outcome FROM executions "
                          "WHERE $1::text[] IS NULL OR robot = ANY($1::text[]) "
                          "ORDER BY robot, id",
                          1, nullptr, param, nullptr, nullptr, 0)};
  if (PQresultStatus(ex.r) != PGRES_TUPLES_OK) {
    return Status::IoError(location + ": read the executions: " + PQresultErrorMessage(ex.r));
  }
  std::vector<IlpEpisode> out;
  for (int row = 0; row < PQntuples(ex.r); ++row) {
    IlpEpisode ep;
    ep.robot = PQgetvalue(ex.r, row, 0);
    std::string action = PQgetvalue(ex.r, row, 1);
    auto a = TermReader(action).Read();
    if (!a) return Status::InvalidArgument(location + ": unreadable action " + action);
    ep.action = std::move(*a);
    ep.step = std::atoll(PQgetvalue(ex.r, row, 2));
    ep.failed = std::string_view(PQgetvalue(ex.r, row, 3)) == "failure";
    auto facts = StateAt(c.get(), location, ep.robot, ep.step);
    if (!facts.ok()) return facts.status();
    ep.facts = std::move(facts).value();
    out.push_back(std::move(ep));
  }
  return out;
}

}  // namespace scenekb::client
