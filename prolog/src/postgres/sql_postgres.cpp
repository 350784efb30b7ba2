// sql::Db over PostgreSQL with libpq (sql_db.h): the history store of a
// fleet, one database holding the histories of many robots (a robot
// column in every table). Built with SCENEKB_POSTGRES.
#include <fmt/format.h>
#include <libpq-fe.h>

#include <algorithm>
#include <charconv>
#include <map>
#include <cstdlib>
#include <string>
#include <vector>

#include "history_store.h"
#include "sql_db.h"

namespace scenekb::prolog::sql {

namespace {

// THE SCHEMA in PostgreSQL (README "History store"): the SQLite schema
// (sql_sqlite.cpp) with a robot column; scenekb_meta marks the database as
// ours and holds the schema version.
constexpr const char* kSchema = R"sql(
CREATE TABLE scenekb_meta(name TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE steps(
  robot TEXT NOT NULL, step BIGINT NOT NULL, stamp DOUBLE PRECISION NOT NULL,
  PRIMARY KEY(robot, step));
CREATE TABLE intervals(
  id BIGSERIAL PRIMARY KEY, robot TEXT NOT NULL, key BIGINT NOT NULL, pred TEXT NOT NULL,
  arg1 TEXT, fact TEXT NOT NULL, from_step BIGINT NOT NULL, to_step BIGINT,
  until_step BIGINT, close_ord INTEGER);
CREATE INDEX intervals_by_key ON intervals(robot, key, until_step);
CREATE INDEX intervals_by_pred ON intervals(robot, pred, arg1, until_step, close_ord);
CREATE INDEX intervals_by_until ON intervals(robot, until_step, close_ord);
-- state_at/2 reads the ids opened between two checkpoints of one robot.
CREATE INDEX intervals_by_id ON intervals(robot, id);
CREATE TABLE checkpoints(
  robot TEXT NOT NULL, step BIGINT NOT NULL, next_id BIGINT NOT NULL, facts TEXT NOT NULL,
  PRIMARY KEY(robot, step));
CREATE TABLE executions(
  id BIGSERIAL PRIMARY KEY, robot TEXT NOT NULL, action TEXT NOT NULL, step BIGINT NOT NULL,
  outcome TEXT NOT NULL);
CREATE INDEX executions_by_step ON executions(robot, step);
)sql";

constexpr const char* kApplication = "scenekb history";

// The location without its password, for messages.
std::string Shown(const std::string& location) {
  std::string s = location;
  size_t scheme = s.find("://");
  if (scheme != std::string::npos) {
    size_t at = s.find('@', scheme + 3);
    size_t colon = s.find(':', scheme + 3);
    if (at != std::string::npos && colon != std::string::npos && colon < at) {
      s.replace(colon, at - colon, ":***");
    }
    return s;
  }
  size_t p = s.find("password=");
  if (p != std::string::npos) {
    size_t end = s.find(' ', p);
    s.replace(p, (end == std::string::npos ? s.size() : end) - p, "password=***");
  }
  return s;
}

// A libpq message without its trailing newline.
std::string Trimmed(std::string msg) {
  while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
  return msg;
}

std::string Quote(PGconn* c, const std::string& v) {
  char* q = PQescapeLiteral(c, v.data(), v.size());
  std::string out = q ? q : "''";
  PQfreemem(q);
  return out;
}

// The server-side prepared statements of one connection, by SQL text
// (a small fixed set: the store's statements), so a statement is parsed
// and planned once per connection.
struct Prepared {
  std::map<std::string, std::string> names;  // sql -> statement name
  // The name of sql's prepared statement ("" on an error: *res says why).
  std::string Name(PGconn* c, const std::string& sql, int params, PGresult** res) {
    auto it = names.find(sql);
    if (it != names.end()) return it->second;
    std::string name = "skb" + std::to_string(names.size());
    *res = PQprepare(c, name.c_str(), sql.c_str(), params, nullptr);
    if (PQresultStatus(*res) != PGRES_COMMAND_OK) return "";
    PQclear(*res);
    *res = nullptr;
    names.emplace(sql, name);
    return name;
  }
};

// What a statement needs of its connection (PgDb).
class Session {
 public:
  virtual ~Session() = default;
  // True when the connection is up; after the server went away, reconnects
  // when that loses nothing: outside a transaction begun on it (a
  // transaction cut off is rolled back by the server, and its statements
  // must fail up to the caller's ROLLBACK, never run on a new session).
  virtual bool Usable() = 0;
  virtual bool InTx() const = 0;
};

class PgStmt : public Stmt {
 public:
  PgStmt(PGconn* c, std::string sql, int params, std::string* last_state, Prepared* prepared,
         Session* session)
      : c_(c), sql_(std::move(sql)), values_(static_cast<size_t>(params)),
        null_(static_cast<size_t>(params), true), last_state_(last_state), prepared_(prepared),
        session_(session) {}
  ~PgStmt() override { PQclear(res_); }
  void Bind(int i, int64_t v) override { Set(i, std::to_string(v)); }
  void Bind(int i, double v) override { Set(i, DoubleText(v)); }
  void Bind(int i, std::string_view v) override { Set(i, std::string(v)); }
  void BindNull(int i) override {
    if (i >= 1 && static_cast<size_t>(i) <= null_.size()) null_[static_cast<size_t>(i - 1)] = true;
  }
  bool Next() override {
    if (!res_) {
      // A statement outside a transaction that finds the server gone (it
      // restarted since the last one) runs once more on a new connection.
      for (int attempt = 0; attempt < 2; ++attempt) {
        PQclear(res_);
        res_ = nullptr;
        Run();
        if (!failed_ || session_->InTx() || PQstatus(c_) == CONNECTION_OK) break;
      }
      row_ = -1;
    }
    if (failed_) return false;
    return ++row_ < PQntuples(res_);
  }
  bool failed() const override { return failed_; }
  void Reset() override {
    PQclear(res_);
    res_ = nullptr;
    failed_ = false;
  }
  bool IsNull(int c) const override { return PQgetisnull(res_, row_, c); }
  int64_t Int(int c) const override {
    int64_t v = 0;
    std::string_view t = Text(c);
    std::from_chars(t.data(), t.data() + t.size(), v);
    return v;
  }
  double Double(int c) const override {
    std::string_view t = Text(c);
    double v = 0;
    std::from_chars(t.data(), t.data() + t.size(), v);
    return v;
  }
  std::string_view Text(int c) const override {
    return std::string_view(PQgetvalue(res_, row_, c),
                            static_cast<size_t>(PQgetlength(res_, row_, c)));
  }
  int64_t Changes() const override {
    const char* n = res_ ? PQcmdTuples(res_) : "";
    return *n ? std::atoll(n) : 0;
  }

 private:
  void Run() {
    if (!session_->Usable()) {
      failed_ = true;
      *last_state_ = "08006";  // connection_failure
      return;
    }
    std::vector<const char*> p(values_.size());
    for (size_t i = 0; i < p.size(); ++i) p[i] = null_[i] ? nullptr : values_[i].c_str();
    std::string name = prepared_->Name(c_, sql_, static_cast<int>(values_.size()), &res_);
    if (!name.empty()) {
      res_ = PQexecPrepared(c_, name.c_str(), static_cast<int>(p.size()), p.data(), nullptr,
                            nullptr, 0);
    }
    ExecStatusType st = PQresultStatus(res_);
    failed_ = st != PGRES_TUPLES_OK && st != PGRES_COMMAND_OK;
    if (failed_) {
      const char* state = PQresultErrorField(res_, PG_DIAG_SQLSTATE);
      *last_state_ = state ? state : "";
    }
  }
  void Set(int i, std::string v) {
    if (i < 1 || static_cast<size_t>(i) > values_.size()) return;
    values_[static_cast<size_t>(i - 1)] = std::move(v);
    null_[static_cast<size_t>(i - 1)] = false;
  }
  PGconn* c_;
  std::string sql_;
  std::vector<std::string> values_;
  std::vector<bool> null_;
  PGresult* res_ = nullptr;
  int row_ = -1;
  bool failed_ = false;
  std::string* last_state_;  // the Db's SQLSTATE of the last failure
  Prepared* prepared_;       // the Db's
  Session* session_;         // the Db
};

// The Status of an error with this SQLSTATE.
Status StateError(const std::string& state, std::string msg) {
  if (state == "53100") return Status::ResourceExhausted(msg + " (disk full)");
  if (state == "XX001" || state == "XX002") return Status::Corrupt(std::move(msg));
  return Status::IoError(std::move(msg));
}

class PgDb : public Db, public Session {
 public:
  PgDb(PGconn* c, std::string shown, const std::string& robot)
      : c_(c), name_(std::move(shown)), robot_(Quote(c, robot)) {}
  ~PgDb() override { PQfinish(c_); }

  // ?N -> $N; @R, @C, @V -> the robot condition, column and value.
  std::string Sql(std::string_view portable) const override {
    std::string out;
    out.reserve(portable.size() + 32);
    for (size_t i = 0; i < portable.size(); ++i) {
      char ch = portable[i];
      if (ch == '?') {
        out += '$';
      } else if (ch == '@' && i + 1 < portable.size() &&
                 (portable[i + 1] == 'R' || portable[i + 1] == 'C' || portable[i + 1] == 'V')) {
        char t = portable[++i];
        out += t == 'R' ? "robot = " + robot_ : t == 'C' ? std::string("robot, ") : robot_ + ", ";
      } else {
        out += ch;
      }
    }
    return out;
  }
  std::unique_ptr<Stmt> Prepare(std::string_view portable) override {
    if (!Usable()) return nullptr;
    int params = 0;
    for (size_t i = 0; i + 1 < portable.size(); ++i) {
      int n = 0;
      if (portable[i] == '?') {
        std::from_chars(portable.data() + i + 1, portable.data() + portable.size(), n);
      }
      params = std::max(params, n);
    }
    return std::make_unique<PgStmt>(c_, Sql(portable), params, &last_state_, &prepared_, this);
  }
  Status Exec(std::string_view portable) override {
    std::string sql = Sql(portable);
    bool ends_tx = sql.rfind("COMMIT", 0) == 0 || sql.rfind("ROLLBACK", 0) == 0;
    if (ends_tx && PQstatus(c_) != CONNECTION_OK) {
      // The server went away mid-transaction: it rolled it back already.
      tx_ = false;
      if (sql.rfind("ROLLBACK", 0) == 0) return Status::Ok();
      last_state_ = "08006";
      return StateError(last_state_, fmt::format("{}: {}: the connection was lost", name_, sql));
    }
    if (!Usable()) return Error("connect");
    PGresult* r = PQexec(c_, sql.c_str());
    ExecStatusType st = PQresultStatus(r);
    Status out = st == PGRES_COMMAND_OK || st == PGRES_TUPLES_OK ? Status::Ok()
                                                                   : ResultError(r, sql);
    PQclear(r);
    if (ends_tx) tx_ = false;
    return out;
  }
  Status SetDurable(bool durable) override {
    return SetSession(durable ? "SET synchronous_commit = on" : "SET synchronous_commit = off");
  }
  Status Begin() override {
    Status st = Exec("BEGIN");
    tx_ = st.ok();
    return st;
  }
  // Runs a SET that holds for the session, and again on every new
  // connection after the server went away.
  Status SetSession(const std::string& set) {
    std::string var = set.substr(0, set.find('='));
    settings_.erase(std::remove_if(settings_.begin(), settings_.end(),
                                   [&](const std::string& s) { return s.rfind(var, 0) == 0; }),
                    settings_.end());
    settings_.push_back(set);
    return Exec(set);
  }
  bool Usable() override {
    if (PQstatus(c_) == CONNECTION_OK) return true;
    if (tx_) return false;
    PQreset(c_);
    prepared_.names.clear();  // gone with the old session
    if (PQstatus(c_) != CONNECTION_OK) return false;
    for (const auto& set : settings_) {
      PGresult* r = PQexec(c_, set.c_str());
      bool ok = PQresultStatus(r) == PGRES_COMMAND_OK;
      PQclear(r);
      if (!ok) return false;
    }
    return true;
  }
  bool InTx() const override { return tx_; }
  bool InTransaction() override { return PQtransactionStatus(c_) != PQTRANS_IDLE; }
  Status Error(const std::string& what) override {
    return StateError(last_state_,
                      Trimmed(fmt::format("{}: {}: {}", name_, what, PQerrorMessage(c_))));
  }
  const std::string& name() const override { return name_; }
  PGconn* raw() { return c_; }

  Status ResultError(PGresult* r, const std::string& what) {
    const char* state = PQresultErrorField(r, PG_DIAG_SQLSTATE);
    last_state_ = state ? state : "";
    return StateError(last_state_,
                      Trimmed(fmt::format("{}: {}: {}", name_, what, PQresultErrorMessage(r))));
  }

 private:
  PGconn* c_;
  std::string name_;
  std::string robot_;  // quoted literal
  std::string last_state_;
  Prepared prepared_;
  bool tx_ = false;                    // a BEGIN ran on this connection, no COMMIT/ROLLBACK yet
  std::vector<std::string> settings_;  // SETs of the session (SetSession)
};

Result<std::unique_ptr<PgDb>> Connect(const std::string& location, const std::string& robot) {
  std::string shown = Shown(location);
  if (robot.empty()) {
    return Status::InvalidArgument("history " + shown + ": a shared PostgreSQL store needs --robot NAME");
  }
  // A server that does not answer stops a connection attempt (and every
  // reconnection after the server went away, on the commit path too) after
  // 5 s rather than the TCP default of minutes; the location's own
  // connect_timeout, given later, overrides it.
  const char* keys[] = {"connect_timeout", "dbname", nullptr};
  const char* values[] = {"5", location.c_str(), nullptr};
  PGconn* c = PQconnectdbParams(keys, values, /*expand_dbname=*/1);
  if (!c || PQstatus(c) != CONNECTION_OK) {
    std::string why = Trimmed(c ? PQerrorMessage(c) : "out of memory");
    PQfinish(c);
    return Status::IoError(fmt::format("cannot open the history database {}: {}", shown, why));
  }
  auto db = std::make_unique<PgDb>(c, shown, robot);
  if (Status st = db->SetSession("SET client_min_messages = warning"); !st.ok()) return st;
  return db;
}

// Whether the database holds our schema (1), nothing of ours and no table
// of ours (0), or something else (an error naming it).
Result<int> CheckOurs(PgDb* db) {
  int64_t meta = 0, tables = 0, version = 0;
  if (!db->QueryInt("SELECT count(*) FROM pg_tables WHERE schemaname = current_schema() AND "
                    "tablename = 'scenekb_meta'",
                    &meta) ||
      !db->QueryInt("SELECT count(*) FROM pg_tables WHERE schemaname = current_schema() AND "
                    "tablename IN ('steps', 'intervals', 'checkpoints', 'executions')",
                    &tables)) {
    return db->Error("read the catalog");
  }
  if (meta == 0) {
    if (tables > 0) {
      return Status::Corrupt(fmt::format(
          "{} has tables steps/intervals/checkpoints/executions but is not a scenekb history "
          "(no scenekb_meta); it was left untouched",
          db->name()));
    }
    return 0;
  }
  auto s = db->Prepare("SELECT value FROM scenekb_meta WHERE name = 'application'");
  std::string app = s && s->Next() ? std::string(s->Text(0)) : "";
  if (app != kApplication) {
    return Status::Corrupt(fmt::format(
        "{}: its scenekb_meta does not name a scenekb history; it was left untouched",
        db->name()));
  }
  if (!db->QueryInt("SELECT value::bigint FROM scenekb_meta WHERE name = 'schema_version'",
                    &version)) {
    return db->Error("read the schema version");
  }
  if (version > HistoryStore::kSchemaVersion) {
    return Status::Corrupt(fmt::format(
        "{} has history schema version {}, newer than this scenekbd's {}; left untouched",
        db->name(), version, HistoryStore::kSchemaVersion));
  }
  return 1;
}

}  // namespace

Result<std::unique_ptr<Db>> OpenPostgresHistory(const std::string& location,
                                                const std::string& robot) {
  auto opened = Connect(location, robot);
  if (!opened.ok()) return opened.status();
  std::unique_ptr<PgDb> db = std::move(opened).value();
  // Two robots starting together: one creates the schema, under a lock.
  if (Status st = db->Exec("BEGIN; SELECT pg_advisory_xact_lock(1397441602)"); !st.ok()) {
    return st;
  }
  auto ours = CheckOurs(db.get());
  Status st = ours.ok() ? Status::Ok() : ours.status();
  if (st.ok() && ours.value() == 0) {
    st = db->Exec(kSchema);
    if (st.ok()) {
      st = db->Exec(fmt::format(
          "INSERT INTO scenekb_meta VALUES('application', '{}'), ('schema_version', '{}')",
          kApplication, HistoryStore::kSchemaVersion));
    }
  }
  if (!st.ok()) {
    (void)db->Exec("ROLLBACK");
    return st;
  }
  if (Status c = db->Exec("COMMIT"); !c.ok()) return c;
  return std::unique_ptr<Db>(std::move(db));
}

Result<std::unique_ptr<Db>> OpenPostgresReader(const std::string& location,
                                               const std::string& robot) {
  auto opened = Connect(location, robot);
  if (!opened.ok()) return opened.status();
  std::unique_ptr<PgDb> db = std::move(opened).value();
  auto ours = CheckOurs(db.get());
  if (!ours.ok()) return ours.status();
  if (ours.value() == 0) {
    return Status::NotFound(fmt::format("{} holds no scenekb history", db->name()));
  }
  if (Status st = db->SetSession("SET default_transaction_read_only = on"); !st.ok()) return st;
  return std::unique_ptr<Db>(std::move(db));
}

}  // namespace scenekb::prolog::sql
