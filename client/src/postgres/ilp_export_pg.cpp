// FetchEpisodesFromHistory (ilp_export.h): the executions and contexts of a
// fleet read straight from its PostgreSQL history store (the schema of
// prolog/src/postgres/sql_postgres.cpp, README "History store"), no daemon
// needed. Built with SCENEKB_POSTGRES.
#include <libpq-fe.h>

#include <charconv>
#include <cstdlib>
#include <memory>
#include <string_view>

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

struct Result_ {
  PGresult* r;
  ~Result_() { PQclear(r); }
};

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
    // The context, state_at(T): the facts whose interval covers T.
    std::string t = std::to_string(ep.step);
    const char* p[2] = {ep.robot.c_str(), t.c_str()};
    Result_ st{PQexecParams(c.get(),
                            "SELECT fact FROM intervals WHERE robot = $1 AND from_step <= $2 "
                            "AND (until_step IS NULL OR until_step > $2) ORDER BY fact",
                            2, nullptr, p, nullptr, nullptr, 0)};
    if (PQresultStatus(st.r) != PGRES_TUPLES_OK) {
      return Status::IoError(location + ": read the state of robot " + ep.robot + " at " + t +
                             ": " + PQresultErrorMessage(st.r));
    }
    for (int k = 0; k < PQntuples(st.r); ++k) {
      std::string text = PQgetvalue(st.r, k, 0);
      auto f = TermReader(text).Read();
      if (!f) return Status::InvalidArgument(location + ": unreadable fact " + text);
      ep.facts.push_back(std::move(*f));
    }
    out.push_back(std::move(ep));
  }
  return out;
}

}  // namespace scenekb::client
