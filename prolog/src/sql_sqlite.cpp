// sql::Db over SQLite (sql_db.h): the default history store, one file
// <dir>/scenekb.db per robot.
#include <fmt/format.h>
#include <sqlite3.h>

#include <ctime>
#include <filesystem>
#include <system_error>

#include "history_store.h"
#include "sql_db.h"

namespace scenekb::prolog::sql {

namespace {

namespace fs = std::filesystem;

// THE SCHEMA (version HistoryStore::kSchemaVersion; README "History store").
// A new version adds a migration step here.
constexpr const char* kSchema = R"sql(
CREATE TABLE steps(
  step  INTEGER PRIMARY KEY,   -- a committed step
  stamp REAL NOT NULL          -- its time stamp, seconds
);
CREATE TABLE intervals(
  id         INTEGER PRIMARY KEY,  -- in opening order (so from_step grows with id)
  key        INTEGER NOT NULL,     -- 64-bit FNV-1a of fact
  pred       TEXT NOT NULL,        -- functor name of fact
  arg1,                            -- its first argument (atom as TEXT, or a number)
  fact       TEXT NOT NULL,        -- the fact, canonical Prolog text
  from_step  INTEGER NOT NULL,     -- first step it held
  to_step    INTEGER,              -- last step it held (NULL while it holds)
  until_step INTEGER,              -- the committed step at which it stopped
  close_ord  INTEGER               -- its place among the facts that stopped then
);
CREATE INDEX intervals_by_key ON intervals(key, until_step);
CREATE INDEX intervals_by_pred ON intervals(pred, arg1, until_step, close_ord);
CREATE INDEX intervals_by_until ON intervals(until_step, close_ord);
CREATE TABLE checkpoints(
  step    INTEGER PRIMARY KEY,     -- one per >= 1024 steps
  next_id INTEGER NOT NULL,        -- intervals with id >= next_id opened after step
  facts   TEXT NOT NULL            -- the belief state after step, a Prolog list
);
CREATE TABLE executions(
  id      INTEGER PRIMARY KEY,
  action  TEXT NOT NULL,           -- canonical Prolog text (need not be ground)
  step    INTEGER NOT NULL,
  outcome TEXT NOT NULL            -- success | failure
);
CREATE INDEX executions_by_step ON executions(step);
)sql";

class SqliteStmt : public Stmt {
 public:
  explicit SqliteStmt(sqlite3_stmt* s) : s_(s) {}
  ~SqliteStmt() override { sqlite3_finalize(s_); }
  void Bind(int i, int64_t v) override { sqlite3_bind_int64(s_, i, v); }
  void Bind(int i, double v) override { sqlite3_bind_double(s_, i, v); }
  void Bind(int i, std::string_view v) override {
    sqlite3_bind_text(s_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
  }
  void BindNull(int i) override { sqlite3_bind_null(s_, i); }
  bool Next() override {
    if (done_) return false;
    int rc = sqlite3_step(s_);
    if (rc == SQLITE_ROW) return true;
    done_ = true;
    failed_ = rc != SQLITE_DONE;
    changes_ = failed_ ? 0 : sqlite3_changes(sqlite3_db_handle(s_));
    return false;
  }
  bool failed() const override { return failed_; }
  void Reset() override {
    sqlite3_reset(s_);
    done_ = failed_ = false;
  }
  bool IsNull(int c) const override { return sqlite3_column_type(s_, c) == SQLITE_NULL; }
  int64_t Int(int c) const override { return sqlite3_column_int64(s_, c); }
  double Double(int c) const override { return sqlite3_column_double(s_, c); }
  std::string_view Text(int c) const override {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s_, c));
    return p ? std::string_view(p, static_cast<size_t>(sqlite3_column_bytes(s_, c)))
             : std::string_view();
  }
  int64_t Changes() const override { return changes_; }

 private:
  sqlite3_stmt* s_;
  bool done_ = false, failed_ = false;
  int64_t changes_ = 0;
};

class SqliteDb : public Db {
 public:
  SqliteDb(sqlite3* db, std::string path) : db_(db), path_(std::move(path)) {}
  ~SqliteDb() override { sqlite3_close(db_); }

  std::string Sql(std::string_view portable) const override {
    std::string out;
    out.reserve(portable.size());
    for (size_t i = 0; i < portable.size(); ++i) {
      if (portable[i] == '@' && i + 1 < portable.size()) {
        char t = portable[i + 1];
        if (t == 'R') out += '1';
        if (t == 'R' || t == 'C' || t == 'V') {
          ++i;
          continue;
        }
      }
      out += portable[i];
    }
    return out;
  }
  std::unique_ptr<Stmt> Prepare(std::string_view portable) override {
    std::string sql = Sql(portable);
    sqlite3_stmt* s = nullptr;
    if (sqlite3_prepare_v3(db_, sql.c_str(), -1, SQLITE_PREPARE_PERSISTENT, &s, nullptr) !=
        SQLITE_OK) {
      return nullptr;
    }
    return std::make_unique<SqliteStmt>(s);
  }
  Status Exec(std::string_view portable) override {
    std::string sql = Sql(portable);
    char* err = nullptr;
    if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &err) != SQLITE_OK) {
      std::string m = err ? err : "error";
      sqlite3_free(err);
      Status st = Error(sql);
      return st.ok() ? Status::IoError(path_ + ": " + m) : st;
    }
    return Status::Ok();
  }
  Status SetDurable(bool durable) override {
    return Exec(durable ? "PRAGMA synchronous = FULL" : "PRAGMA synchronous = NORMAL");
  }
  Status Begin() override { return Exec("BEGIN IMMEDIATE"); }
  bool InTransaction() override { return !sqlite3_get_autocommit(db_); }
  Status Error(const std::string& what) override {
    int code = sqlite3_errcode(db_);
    std::string msg = fmt::format("{}: {}: {}", path_, what, sqlite3_errmsg(db_));
    if (code == SQLITE_CORRUPT || code == SQLITE_NOTADB) return Status::Corrupt(msg);
    if (code == SQLITE_FULL) return Status::ResourceExhausted(msg + " (disk full)");
    return Status::IoError(msg);
  }
  const std::string& name() const override { return path_; }
  sqlite3* raw() { return db_; }

 private:
  sqlite3* db_;
  std::string path_;
};

Result<std::unique_ptr<SqliteDb>> OpenFile(const std::string& path, int flags) {
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(path.c_str(), &db, flags | SQLITE_OPEN_NOMUTEX, nullptr) != SQLITE_OK) {
    Status st = Status::IoError(fmt::format("cannot open the history database {}: {}", path,
                                            db ? sqlite3_errmsg(db) : "?"));
    sqlite3_close(db);
    return st;
  }
  sqlite3_busy_timeout(db, 5000);
  return std::make_unique<SqliteDb>(db, path);
}

}  // namespace

Result<std::unique_ptr<Db>> OpenSqliteHistory(const std::string& path, bool recover,
                                              std::string* warning) {
  std::error_code ec;
  std::unique_ptr<SqliteDb> h;
  for (int attempt = 0; attempt < 2; ++attempt) {
    bool exists = fs::exists(path, ec);
    auto opened = OpenFile(path, SQLITE_OPEN_READWRITE | (exists ? 0 : SQLITE_OPEN_CREATE));
    if (!opened.ok()) return opened.status();
    h = std::move(opened).value();
    int64_t app_id = 0, version = 0, tables = 0;
    bool readable = h->QueryInt("PRAGMA application_id", &app_id) &&
                    h->QueryInt("PRAGMA user_version", &version) &&
                    h->QueryInt("SELECT count(*) FROM sqlite_master", &tables);
    if (!readable) {
      std::string msg = fmt::format(
          "{} is not a readable scenekb history database ({}); nothing was changed "
          "(--recover-history moves it aside and starts a new one)",
          path, sqlite3_errmsg(h->raw()));
      h.reset();
      if (!recover || attempt > 0) return Status::Corrupt(msg);
      std::string aside = fmt::format("{}.corrupt-{}", path, std::time(nullptr));
      for (const char* suffix : {"", "-wal", "-shm"}) {
        if (fs::exists(path + suffix, ec)) fs::rename(path + suffix, aside + suffix, ec);
        if (ec) return Status::IoError(fmt::format("rename {}: {}", path, ec.message()));
      }
      if (warning) *warning = msg + "; it was moved to " + aside;
      continue;
    }
    if (tables > 0 && app_id != HistoryStore::kApplicationId) {
      return Status::Corrupt(fmt::format(
          "{} is an SQLite database but not a scenekb history (application_id {}); it was "
          "left untouched",
          path, app_id));
    }
    if (version > HistoryStore::kSchemaVersion) {
      return Status::Corrupt(fmt::format(
          "{} has history schema version {}, newer than this scenekbd's {}; left untouched", path,
          version, HistoryStore::kSchemaVersion));
    }
    if (tables == 0) {
      if (Status st = h->Begin(); !st.ok()) return st;
      Status st = h->Exec(kSchema);
      if (st.ok()) {
        st = h->Exec(fmt::format("PRAGMA application_id = {}; PRAGMA user_version = {};",
                                 HistoryStore::kApplicationId, HistoryStore::kSchemaVersion));
      }
      if (!st.ok()) {
        (void)h->Exec("ROLLBACK");
        return st;
      }
      if (Status c = h->Exec("COMMIT"); !c.ok()) return c;
    }
    break;
  }
  if (recover) {
    auto s = h->Prepare("PRAGMA quick_check(1)");
    std::string result = s && s->Next() ? std::string(s->Text(0)) : "?";
    if (result != "ok") {
      return Status::Corrupt(fmt::format(
          "{}: quick_check reports damage ({}); salvage it with the sqlite3 shell (.recover)",
          path, result));
    }
  }
  if (Status st = h->Exec("PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL;"); !st.ok()) {
    return st;
  }
  return std::unique_ptr<Db>(std::move(h));
}

Result<std::unique_ptr<Db>> OpenSqliteReader(const std::string& path) {
  auto opened = OpenFile(path, SQLITE_OPEN_READONLY);
  if (!opened.ok()) return opened.status();
  return std::unique_ptr<Db>(std::move(opened).value());
}

}  // namespace scenekb::prolog::sql
