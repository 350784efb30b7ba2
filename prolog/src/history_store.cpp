#include "history_store.h"

#include <fmt/format.h>

#include <algorithm>
#include <charconv>
#include <ctime>
#include <filesystem>
#include <system_error>

namespace scenekb::prolog {

namespace {

namespace fs = std::filesystem;
using perception::Atom;
using perception::Fact;
using perception::Value;

// THE SCHEMA (version HistoryStore::kSchemaVersion; README "History store").
// A new version adds a migration step in Migrate() below.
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

void AppendValue(const Value& v, std::string* out) {
  if (const auto* a = std::get_if<Atom>(&v)) {
    *out += perception::QuoteAtom(a->name);
  } else if (const auto* i = std::get_if<int64_t>(&v)) {
    *out += std::to_string(*i);
  } else {
    char buf[64];
    auto [end, ec] = std::to_chars(buf, buf + sizeof buf, std::get<double>(v));
    std::string s(buf, ec == std::errc() ? end : buf);
    // Prolog reads "1" as an integer and "1e+20" needs no fraction, but keep
    // the float syntax explicit: 1.0, 1.0e+20.
    if (s.find_first_of(".na") == std::string::npos) {
      size_t e = s.find('e');
      s.insert(e == std::string::npos ? s.size() : e, ".0");
    }
    *out += s;
  }
}

}  // namespace

std::string FactText(const Fact& f) {
  std::string out = perception::QuoteAtom(f.name);
  if (f.args.empty()) return out;
  out += '(';
  for (size_t i = 0; i < f.args.size(); ++i) {
    if (i) out += ',';
    AppendValue(f.args[i], &out);
  }
  out += ')';
  return out;
}

int64_t FactKey(const std::string& text) {
  uint64_t h = 14695981039346656037ull;
  for (unsigned char c : text) {
    h ^= c;
    h *= 1099511628211ull;
  }
  return static_cast<int64_t>(h);
}

Status HistoryStore::Error(const std::string& what) const {
  int code = sqlite3_errcode(db_);
  std::string msg = fmt::format("{}: {}: {}", path_, what, sqlite3_errmsg(db_));
  if (code == SQLITE_CORRUPT || code == SQLITE_NOTADB) return Status::Corrupt(msg);
  if (code == SQLITE_FULL) return Status::ResourceExhausted(msg + " (disk full)");
  return Status::IoError(msg);
}

Status HistoryStore::Exec(const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    std::string m = err ? err : "error";
    sqlite3_free(err);
    Status st = Error(sql);
    return st.code() == Status::Code::kOk ? Status::IoError(path_ + ": " + m) : st;
  }
  return Status::Ok();
}

namespace {

// Runs a one-row, one-column integer query; false on error.
bool QueryInt(sqlite3* db, const char* sql, int64_t* out) {
  sqlite3_stmt* s = nullptr;
  if (sqlite3_prepare_v2(db, sql, -1, &s, nullptr) != SQLITE_OK) return false;
  int rc = sqlite3_step(s);
  bool ok = rc == SQLITE_ROW || rc == SQLITE_DONE;
  *out = rc == SQLITE_ROW && sqlite3_column_type(s, 0) != SQLITE_NULL ? sqlite3_column_int64(s, 0)
                                                                      : -1;
  sqlite3_finalize(s);
  return ok;
}

bool Step(sqlite3_stmt* s) {
  int rc = sqlite3_step(s);
  sqlite3_reset(s);
  return rc == SQLITE_DONE || rc == SQLITE_ROW;
}

void BindValue(sqlite3_stmt* s, int i, const Value& v) {
  if (const auto* a = std::get_if<Atom>(&v)) {
    sqlite3_bind_text(s, i, a->name.data(), static_cast<int>(a->name.size()), SQLITE_TRANSIENT);
  } else if (const auto* n = std::get_if<int64_t>(&v)) {
    sqlite3_bind_int64(s, i, *n);
  } else {
    sqlite3_bind_double(s, i, std::get<double>(v));
  }
}

}  // namespace

Result<std::unique_ptr<HistoryStore>> HistoryStore::Open(const Options& options,
                                                         std::string* warning) {
  std::error_code ec;
  fs::create_directories(options.dir, ec);
  if (ec) return Status::IoError(fmt::format("history dir {}: {}", options.dir, ec.message()));
  std::unique_ptr<HistoryStore> h(new HistoryStore());
  h->options_ = options;
  if (h->options_.fsync_every_steps < 1) h->options_.fsync_every_steps = 1;
  h->path_ = options.dir + "/scenekb.db";
  for (int attempt = 0; attempt < 2; ++attempt) {
    bool exists = fs::exists(h->path_, ec);
    int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_NOMUTEX | (exists ? 0 : SQLITE_OPEN_CREATE);
    if (sqlite3_open_v2(h->path_.c_str(), &h->db_, flags, nullptr) != SQLITE_OK) {
      Status st = Status::IoError(fmt::format("cannot open the history database {}: {}", h->path_,
                                              h->db_ ? sqlite3_errmsg(h->db_) : "?"));
      sqlite3_close(h->db_);
      h->db_ = nullptr;
      return st;
    }
    sqlite3_busy_timeout(h->db_, 5000);
    int64_t app_id = 0, version = 0, tables = 0;
    bool readable = QueryInt(h->db_, "PRAGMA application_id", &app_id) &&
                    QueryInt(h->db_, "PRAGMA user_version", &version) &&
                    QueryInt(h->db_, "SELECT count(*) FROM sqlite_master", &tables);
    if (!readable) {
      std::string msg = fmt::format(
          "{} is not a readable scenekb history database ({}); nothing was changed "
          "(--recover-history moves it aside and starts a new one)",
          h->path_, sqlite3_errmsg(h->db_));
      sqlite3_close(h->db_);
      h->db_ = nullptr;
      if (!options.recover || attempt > 0) return Status::Corrupt(msg);
      std::string aside = fmt::format("{}.corrupt-{}", h->path_, std::time(nullptr));
      for (const char* suffix : {"", "-wal", "-shm"}) {
        if (fs::exists(h->path_ + suffix, ec)) fs::rename(h->path_ + suffix, aside + suffix, ec);
        if (ec) return Status::IoError(fmt::format("rename {}: {}", h->path_, ec.message()));
      }
      if (warning) *warning = msg + "; it was moved to " + aside;
      continue;
    }
    if (tables > 0 && app_id != kApplicationId) {
      std::string msg = fmt::format(
          "{} is an SQLite database but not a scenekb history (application_id {}); it was "
          "left untouched",
          h->path_, app_id);
      sqlite3_close(h->db_);
      h->db_ = nullptr;
      return Status::Corrupt(msg);
    }
    if (version > kSchemaVersion) {
      sqlite3_close(h->db_);
      h->db_ = nullptr;
      return Status::Corrupt(fmt::format(
          "{} has history schema version {}, newer than this scenekbd's {}; left untouched",
          h->path_, version, kSchemaVersion));
    }
    if (tables == 0) {
      if (Status st = h->Exec("BEGIN IMMEDIATE"); !st.ok()) return st;
      Status st = h->Exec(kSchema);
      if (st.ok()) {
        st = h->Exec(fmt::format("PRAGMA application_id = {}; PRAGMA user_version = {};",
                                 kApplicationId, kSchemaVersion)
                         .c_str());
      }
      if (!st.ok()) {
        (void)h->Exec("ROLLBACK");
        return st;
      }
      if (Status c = h->Exec("COMMIT"); !c.ok()) return c;
    }
    break;
  }
  if (options.recover) {
    sqlite3_stmt* s = nullptr;
    std::string result = "?";
    if (sqlite3_prepare_v2(h->db_, "PRAGMA quick_check(1)", -1, &s, nullptr) == SQLITE_OK &&
        sqlite3_step(s) == SQLITE_ROW) {
      result = reinterpret_cast<const char*>(sqlite3_column_text(s, 0));
    }
    sqlite3_finalize(s);
    if (result != "ok") {
      return Status::Corrupt(fmt::format(
          "{}: quick_check reports damage ({}); salvage it with the sqlite3 shell (.recover)",
          h->path_, result));
    }
  }
  if (Status st = h->Exec("PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL;"); !st.ok()) {
    return st;
  }
  if (Status st = h->Prepare(); !st.ok()) return st;
  return h;
}

Status HistoryStore::Prepare() {
  struct {
    sqlite3_stmt** stmt;
    const char* sql;
  } all[] = {
      {&st_.begin, "BEGIN IMMEDIATE"},
      {&st_.commit, "COMMIT"},
      {&st_.rollback, "ROLLBACK"},
      {&st_.ins_step, "INSERT INTO steps(step, stamp) VALUES(?1, ?2)"},
      {&st_.ins_interval,
       "INSERT INTO intervals(key, pred, arg1, fact, from_step) VALUES(?1, ?2, ?3, ?4, ?5)"},
      {&st_.close_interval,
       "UPDATE intervals SET to_step = ?2, until_step = ?3, close_ord = ?4 WHERE id = ?1"},
      {&st_.ins_checkpoint,
       "INSERT INTO checkpoints(step, next_id, facts) "
       "VALUES(?1, (SELECT coalesce(max(id), 0) + 1 FROM intervals), ?2)"},
      {&st_.ins_exec, "INSERT INTO executions(action, step, outcome) VALUES(?1, ?2, ?3)"},
      {&st_.del_step, "DELETE FROM steps WHERE step = ?1"},
      {&st_.del_opened, "DELETE FROM intervals WHERE from_step = ?1 AND until_step IS NULL"},
      {&st_.reopen,
       "UPDATE intervals SET to_step = NULL, until_step = NULL, close_ord = NULL WHERE id = ?1"},
      {&st_.del_checkpoint, "DELETE FROM checkpoints WHERE step = ?1"},
  };
  for (auto& a : all) {
    if (sqlite3_prepare_v3(db_, a.sql, -1, SQLITE_PREPARE_PERSISTENT, a.stmt, nullptr) !=
        SQLITE_OK) {
      return Error(std::string("prepare ") + a.sql);
    }
  }
  return Status::Ok();
}

HistoryStore::~HistoryStore() {
  if (!db_) return;
  if (in_batch_) (void)Exec("COMMIT");
  for (sqlite3_stmt* s : {st_.begin, st_.commit, st_.rollback, st_.ins_step, st_.ins_interval,
                          st_.close_interval, st_.ins_checkpoint, st_.ins_exec, st_.del_step,
                          st_.del_opened, st_.reopen, st_.del_checkpoint}) {
    sqlite3_finalize(s);
  }
  sqlite3_close(db_);
}

int64_t HistoryStore::LastStep() {
  std::lock_guard lock(mu_);
  int64_t v = -1;
  QueryInt(db_, "SELECT max(step) FROM steps", &v);
  return v;
}

Status HistoryStore::Load(int64_t boundary, Resume* out) {
  std::lock_guard lock(mu_);
  *out = Resume();
  if (!QueryInt(db_, "SELECT max(step) FROM steps", &out->now) ||
      !QueryInt(db_, "SELECT max(step) FROM checkpoints", &out->last_checkpoint)) {
    return Error("read the last step");
  }
  auto each = [&](const char* sql, int64_t bind, const std::function<void(sqlite3_stmt*)>& row) {
    sqlite3_stmt* s = nullptr;
    if (sqlite3_prepare_v2(db_, sql, -1, &s, nullptr) != SQLITE_OK) return Error(sql);
    sqlite3_bind_int64(s, 1, bind);
    int rc;
    while ((rc = sqlite3_step(s)) == SQLITE_ROW) row(s);
    sqlite3_finalize(s);
    return rc == SQLITE_DONE ? Status::Ok() : Error(sql);
  };
  auto text = [](sqlite3_stmt* s, int i) {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s, i));
    return std::string(p ? p : "", static_cast<size_t>(sqlite3_column_bytes(s, i)));
  };
  Status st = each(
      "SELECT id, fact, from_step FROM intervals WHERE until_step IS NULL ORDER BY id", 0,
      [&](sqlite3_stmt* s) {
        out->open.push_back({sqlite3_column_int64(s, 0), text(s, 1), sqlite3_column_int64(s, 2)});
      });
  if (st.ok()) {
    st = each(
        "SELECT fact, from_step, to_step, until_step FROM intervals WHERE until_step > ?1 "
        "ORDER BY until_step, close_ord",
        boundary, [&](sqlite3_stmt* s) {
          out->closed.push_back({text(s, 0), sqlite3_column_int64(s, 1), sqlite3_column_int64(s, 2),
                                 sqlite3_column_int64(s, 3)});
        });
  }
  if (st.ok()) {
    st = each("SELECT step, stamp FROM steps WHERE step > ?1 ORDER BY step", boundary,
              [&](sqlite3_stmt* s) {
                out->stamps.emplace_back(sqlite3_column_int64(s, 0), sqlite3_column_double(s, 1));
              });
  }
  if (st.ok()) {
    st = each("SELECT step, facts FROM checkpoints WHERE step >= ?1 ORDER BY step", boundary,
              [&](sqlite3_stmt* s) {
                out->checkpoints.emplace_back(sqlite3_column_int64(s, 0), text(s, 1));
              });
  }
  if (st.ok()) {
    st = each("SELECT action, step, outcome FROM executions ORDER BY id", 0, [&](sqlite3_stmt* s) {
      out->executions.push_back(
          fmt::format("executed({},{},{})", text(s, 0), sqlite3_column_int64(s, 1), text(s, 2)));
    });
  }
  return st;
}

Status HistoryStore::Begin(bool sync) {
  // The durability of the transaction's commit: set outside transactions.
  if (sync != synchronous_full_) {
    if (Status st = Exec(sync ? "PRAGMA synchronous = FULL" : "PRAGMA synchronous = NORMAL");
        !st.ok()) {
      return st;
    }
    synchronous_full_ = sync;
  }
  return Step(st_.begin) ? Status::Ok() : Error("begin");
}

Status HistoryStore::CommitStep() {
  if (!Step(st_.commit)) {
    Status st = Error("commit");
    if (!sqlite3_get_autocommit(db_)) Step(st_.rollback);
    return st;
  }
  return Status::Ok();
}

Status HistoryStore::AppendStep(int64_t step, int64_t prev_step, double stamp_s,
                                const std::vector<Fact>& added, const std::vector<Fact>& removed,
                                const std::string& checkpoint, std::map<Fact, int64_t>* open_ids) {
  std::lock_guard lock(mu_);
  bool sync = unsynced_ + 1 >= options_.fsync_every_steps;
  if (!in_batch_) {
    if (Status st = Begin(sync); !st.ok()) return st;
  }
  std::vector<std::pair<Fact, int64_t>> opened;
  auto fail = [&](const std::string& what) {
    Status st = Error(fmt::format("step {}: {}", step, what));
    if (!in_batch_) {
      Step(st_.rollback);
    }
    return st;
  };
  sqlite3_bind_int64(st_.ins_step, 1, step);
  sqlite3_bind_double(st_.ins_step, 2, stamp_s);
  if (!Step(st_.ins_step)) return fail("insert step");
  int ord = 0;
  for (const Fact& f : removed) {
    auto it = open_ids->find(f);
    if (it == open_ids->end()) continue;  // not opened in this store (cannot happen)
    sqlite3_bind_int64(st_.close_interval, 1, it->second);
    sqlite3_bind_int64(st_.close_interval, 2, prev_step);
    sqlite3_bind_int64(st_.close_interval, 3, step);
    sqlite3_bind_int64(st_.close_interval, 4, ord++);
    if (!Step(st_.close_interval)) return fail("close interval");
  }
  for (const Fact& f : added) {
    std::string text = FactText(f);
    sqlite3_bind_int64(st_.ins_interval, 1, FactKey(text));
    sqlite3_bind_text(st_.ins_interval, 2, f.name.data(), static_cast<int>(f.name.size()),
                      SQLITE_TRANSIENT);
    if (f.args.empty()) {
      sqlite3_bind_null(st_.ins_interval, 3);
    } else {
      BindValue(st_.ins_interval, 3, f.args[0]);
    }
    sqlite3_bind_text(st_.ins_interval, 4, text.data(), static_cast<int>(text.size()),
                      SQLITE_TRANSIENT);
    sqlite3_bind_int64(st_.ins_interval, 5, step);
    if (!Step(st_.ins_interval)) return fail("insert interval");
    opened.emplace_back(f, sqlite3_last_insert_rowid(db_));
  }
  if (!checkpoint.empty()) {
    sqlite3_bind_int64(st_.ins_checkpoint, 1, step);
    sqlite3_bind_text(st_.ins_checkpoint, 2, checkpoint.data(), static_cast<int>(checkpoint.size()),
                      SQLITE_TRANSIENT);
    if (!Step(st_.ins_checkpoint)) return fail("insert checkpoint");
  }
  if (!in_batch_) {
    if (Status st = CommitStep(); !st.ok()) return st;
    unsynced_ = sync ? 0 : unsynced_ + 1;
  }
  for (const Fact& f : removed) open_ids->erase(f);
  for (auto& [f, id] : opened) (*open_ids)[f] = id;
  return Status::Ok();
}

Status HistoryStore::UndoStep(int64_t step, const std::vector<Fact>& added,
                              const std::vector<Fact>& removed, std::map<Fact, int64_t>* open_ids) {
  std::lock_guard lock(mu_);
  // The ids of the intervals the step closed.
  std::vector<std::pair<Fact, int64_t>> reopened;
  {
    sqlite3_stmt* s = nullptr;
    if (sqlite3_prepare_v2(db_, "SELECT id FROM intervals WHERE until_step = ?1 ORDER BY close_ord",
                           -1, &s, nullptr) != SQLITE_OK) {
      return Error("undo");
    }
    sqlite3_bind_int64(s, 1, step);
    size_t i = 0;
    while (sqlite3_step(s) == SQLITE_ROW && i < removed.size()) {
      reopened.emplace_back(removed[i++], sqlite3_column_int64(s, 0));
    }
    sqlite3_finalize(s);
  }
  if (!in_batch_) {
    if (Status st = Begin(true); !st.ok()) return st;
  }
  bool ok = true;
  for (auto& [f, id] : reopened) {
    sqlite3_bind_int64(st_.reopen, 1, id);
    ok = ok && Step(st_.reopen);
  }
  sqlite3_bind_int64(st_.del_opened, 1, step);
  sqlite3_bind_int64(st_.del_step, 1, step);
  sqlite3_bind_int64(st_.del_checkpoint, 1, step);
  ok = ok && Step(st_.del_opened) && Step(st_.del_step) && Step(st_.del_checkpoint);
  if (!ok) {
    Status st = Error(fmt::format("undo step {}", step));
    if (!in_batch_) Step(st_.rollback);
    return st;
  }
  if (!in_batch_) {
    if (Status st = CommitStep(); !st.ok()) return st;
  }
  for (const Fact& f : added) open_ids->erase(f);
  for (auto& [f, id] : reopened) (*open_ids)[f] = id;
  return Status::Ok();
}

Status HistoryStore::AppendExecuted(const std::string& action_text, int64_t step,
                                    const std::string& outcome) {
  std::lock_guard lock(mu_);
  sqlite3_bind_text(st_.ins_exec, 1, action_text.data(), static_cast<int>(action_text.size()),
                    SQLITE_TRANSIENT);
  sqlite3_bind_int64(st_.ins_exec, 2, step);
  sqlite3_bind_text(st_.ins_exec, 3, outcome.data(), static_cast<int>(outcome.size()),
                    SQLITE_TRANSIENT);
  if (in_batch_) return Step(st_.ins_exec) ? Status::Ok() : Error("insert execution");
  // Executions are rare and precious: always synced.
  if (Status st = Begin(true); !st.ok()) return st;
  if (!Step(st_.ins_exec)) {
    Status st = Error("insert execution");
    Step(st_.rollback);
    return st;
  }
  return CommitStep();
}

Status HistoryStore::BeginBatch() {
  std::lock_guard lock(mu_);
  if (in_batch_) return Status::Internal("nested history batch");
  if (Status st = Begin(true); !st.ok()) return st;
  in_batch_ = true;
  return Status::Ok();
}

Status HistoryStore::EndBatch() {
  std::lock_guard lock(mu_);
  if (!in_batch_) return Status::Internal("no history batch");
  in_batch_ = false;
  return CommitStep();
}

Status HistoryStore::AbortBatch() {
  std::lock_guard lock(mu_);
  if (!in_batch_) return Status::Internal("no history batch");
  in_batch_ = false;
  return Step(st_.rollback) ? Status::Ok() : Error("rollback");
}

Result<int64_t> HistoryStore::ApplyRetention(int64_t keep_steps, double keep_seconds, int64_t now,
                                             double now_stamp) {
  std::lock_guard lock(mu_);
  if (in_batch_ || (keep_steps <= 0 && keep_seconds <= 0)) return int64_t{0};
  auto run = [&](const char* sql, int64_t v) {
    sqlite3_stmt* s = nullptr;
    bool ok = sqlite3_prepare_v2(db_, sql, -1, &s, nullptr) == SQLITE_OK;
    if (ok) {
      sqlite3_bind_int64(s, 1, v);
      ok = sqlite3_step(s) == SQLITE_DONE;
    }
    sqlite3_finalize(s);
    return ok;
  };
  int64_t dropped = 0;
  // Cut at checkpoints, oldest first: the second-oldest checkpoint becomes
  // the first kept step when it is old enough (a few per call: commits
  // make one checkpoint per 1024 steps, so this keeps up).
  for (int round = 0; round < 16; ++round) {
    int64_t cut = -1;
    double cut_stamp = 0;
    sqlite3_stmt* s = nullptr;
    if (sqlite3_prepare_v2(db_,
                           "SELECT c.step, s.stamp FROM checkpoints c JOIN steps s USING(step) "
                           "ORDER BY c.step LIMIT 1 OFFSET 1",
                           -1, &s, nullptr) != SQLITE_OK) {
      return Error("retention");
    }
    if (sqlite3_step(s) == SQLITE_ROW) {
      cut = sqlite3_column_int64(s, 0);
      cut_stamp = sqlite3_column_double(s, 1);
    }
    sqlite3_finalize(s);
    bool old_enough = cut >= 0 && ((keep_steps > 0 && cut <= now - keep_steps) ||
                                   (keep_seconds > 0 && cut_stamp <= now_stamp - keep_seconds));
    if (!old_enough) break;
    if (Status st = Begin(false); !st.ok()) return st;
    // Intervals that stopped at or before `cut` hold at no kept step.
    bool ok = run("DELETE FROM intervals WHERE until_step <= ?1", cut);
    dropped += sqlite3_changes(db_);
    ok = ok && run("DELETE FROM steps WHERE step < ?1", cut) &&
         run("DELETE FROM checkpoints WHERE step < ?1", cut);
    if (!ok) {
      Status st = Error("retention");
      Step(st_.rollback);
      return st;
    }
    if (Status st = CommitStep(); !st.ok()) return st;
  }
  return dropped;
}

}  // namespace scenekb::prolog
