#include "history_store.h"

#include <fmt/format.h>

#include <algorithm>
#include <filesystem>
#include <system_error>

#include "scenekb/bytes.h"

namespace scenekb::prolog {

namespace {

namespace fs = std::filesystem;
using perception::Atom;
using perception::Fact;
using perception::Value;


void AppendValue(const Value& v, std::string* out) {
  if (const auto* a = std::get_if<Atom>(&v)) {
    *out += perception::QuoteAtom(a->name);
  } else if (const auto* i = std::get_if<int64_t>(&v)) {
    *out += std::to_string(*i);
  } else {
    std::string s = sql::DoubleText(std::get<double>(v));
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

int64_t FactKey(const std::string& text) { return static_cast<int64_t>(Fnv1a64(text)); }

namespace {

void BindValue(sql::Stmt* s, int i, const Value& v) {
  if (const auto* a = std::get_if<Atom>(&v)) {
    s->Bind(i, std::string_view(a->name));
  } else if (const auto* n = std::get_if<int64_t>(&v)) {
    s->Bind(i, *n);
  } else {
    s->Bind(i, std::get<double>(v));
  }
}

}  // namespace

Result<std::unique_ptr<HistoryStore>> HistoryStore::Open(const Options& options,
                                                         std::string* warning) {
  std::unique_ptr<HistoryStore> h(new HistoryStore());
  h->options_ = options;
  if (h->options_.fsync_every_steps < 1) h->options_.fsync_every_steps = 1;
  auto db = [&]() -> Result<std::unique_ptr<sql::Db>> {
    if (!options.postgres.empty()) {
      if (!sql::IsPostgresLocation(options.postgres)) {
        return Status::InvalidArgument(fmt::format(
            "--history {}: not a PostgreSQL location (postgresql://HOST[:PORT]/DB or a libpq "
            "conninfo \"host=... dbname=...\"); an SQLite store is --data-dir DIR",
            options.postgres));
      }
      h->read_location_ = options.postgres;
      return sql::OpenPostgresHistory(options.postgres, options.robot);
    }
    std::error_code ec;
    fs::create_directories(options.dir, ec);
    if (ec) return Status::IoError(fmt::format("history dir {}: {}", options.dir, ec.message()));
    h->read_location_ = options.dir + "/scenekb.db";
    return sql::OpenSqliteHistory(h->read_location_, options.recover, warning);
  }();
  if (!db.ok()) return db.status();
  h->db_ = std::move(db).value();
  h->path_ = h->db_->name();
  if (Status st = h->Prepare(); !st.ok()) return st;
  return h;
}

Status HistoryStore::Prepare() {
  struct {
    std::unique_ptr<sql::Stmt>* stmt;
    const char* sql;
  } all[] = {
      {&st_.ins_step, "INSERT INTO steps(@Cstep, stamp) VALUES(@V?1, ?2)"},
      {&st_.ins_interval,
       "INSERT INTO intervals(@Ckey, pred, arg1, fact, from_step) VALUES(@V?1, ?2, ?3, ?4, ?5) "
       "RETURNING id"},
      {&st_.close_interval,
       "UPDATE intervals SET to_step = ?2, until_step = ?3, close_ord = ?4 WHERE id = ?1"},
      {&st_.ins_checkpoint,
       "INSERT INTO checkpoints(@Cstep, next_id, facts) "
       "VALUES(@V?1, (SELECT coalesce(max(id), 0) + 1 FROM intervals WHERE @R), ?2)"},
      {&st_.ins_exec, "INSERT INTO executions(@Caction, step, outcome) VALUES(@V?1, ?2, ?3)"},
      {&st_.del_step, "DELETE FROM steps WHERE @R AND step = ?1"},
      {&st_.del_opened,
       "DELETE FROM intervals WHERE @R AND from_step = ?1 AND until_step IS NULL"},
      {&st_.reopen,
       "UPDATE intervals SET to_step = NULL, until_step = NULL, close_ord = NULL WHERE id = ?1"},
      {&st_.del_checkpoint, "DELETE FROM checkpoints WHERE @R AND step = ?1"},
      {&st_.closed_by,
       "SELECT id FROM intervals WHERE @R AND until_step = ?1 ORDER BY close_ord"},
  };
  for (auto& a : all) {
    *a.stmt = db_->Prepare(a.sql);
    if (!*a.stmt) return db_->Error(std::string("prepare ") + a.sql);
  }
  return Status::Ok();
}

HistoryStore::~HistoryStore() {
  if (db_ && in_batch_) (void)db_->Exec("COMMIT");
}

int64_t HistoryStore::LastStep() {
  std::lock_guard lock(mu_);
  int64_t v = -1;
  db_->QueryInt("SELECT max(step) FROM steps WHERE @R", &v);
  return v;
}

Status HistoryStore::Load(int64_t boundary, Resume* out) {
  std::lock_guard lock(mu_);
  *out = Resume();
  if (!db_->QueryInt("SELECT max(step) FROM steps WHERE @R", &out->now) ||
      !db_->QueryInt("SELECT max(step) FROM checkpoints WHERE @R", &out->last_checkpoint)) {
    return db_->Error("read the last step");
  }
  auto each = [&](const char* sql, int64_t bind, const std::function<void(sql::Stmt*)>& row) {
    auto s = db_->Prepare(sql);
    if (!s) return db_->Error(sql);
    s->Bind(1, bind);
    while (s->Next()) row(s.get());
    return s->failed() ? db_->Error(sql) : Status::Ok();
  };
  auto text = [](sql::Stmt* s, int i) { return std::string(s->Text(i)); };
  Status st = each(
      "SELECT id, fact, from_step FROM intervals WHERE @R AND until_step IS NULL ORDER BY id", 0,
      [&](sql::Stmt* s) { out->open.push_back({s->Int(0), text(s, 1), s->Int(2)}); });
  if (st.ok()) {
    st = each(
        "SELECT fact, from_step, to_step, until_step FROM intervals WHERE @R AND until_step > ?1 "
        "ORDER BY until_step, close_ord",
        boundary, [&](sql::Stmt* s) {
          out->closed.push_back({text(s, 0), s->Int(1), s->Int(2), s->Int(3)});
        });
  }
  if (st.ok()) {
    st = each("SELECT step, stamp FROM steps WHERE @R AND step > ?1 ORDER BY step", boundary,
              [&](sql::Stmt* s) { out->stamps.emplace_back(s->Int(0), s->Double(1)); });
  }
  if (st.ok()) {
    st = each("SELECT step, facts FROM checkpoints WHERE @R AND step >= ?1 ORDER BY step",
              boundary,
              [&](sql::Stmt* s) { out->checkpoints.emplace_back(s->Int(0), text(s, 1)); });
  }
  if (st.ok() && boundary >= 0 &&
      !db_->QueryInt(fmt::format("SELECT coalesce(max(id), 0) FROM executions WHERE @R AND "
                                 "step <= {}",
                                 boundary),
                     &out->exec_boundary)) {
    st = db_->Error("read the executions");
  }
  if (st.ok()) {
    st = each("SELECT action, step, outcome FROM executions WHERE @R AND id > ?1 ORDER BY id",
              out->exec_boundary,
              [&](sql::Stmt* s) {
                out->executions.push_back(
                    fmt::format("executed({},{},{})", text(s, 0), s->Int(1), text(s, 2)));
              });
  }
  return st;
}

Status HistoryStore::Begin(bool sync) {
  // The durability of the transaction's commit: set outside transactions.
  if (sync != synchronous_full_) {
    if (Status st = db_->SetDurable(sync); !st.ok()) return st;
    synchronous_full_ = sync;
  }
  return db_->Begin();
}

void HistoryStore::Rollback() {
  if (db_->InTransaction()) (void)db_->Exec("ROLLBACK");
}

Status HistoryStore::CommitStep() {
  if (Status st = db_->Exec("COMMIT"); !st.ok()) {
    Rollback();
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
    Status st = db_->Error(fmt::format("step {}: {}", step, what));
    if (!in_batch_) Rollback();
    return st;
  };
  st_.ins_step->Bind(1, step);
  st_.ins_step->Bind(2, stamp_s);
  if (!st_.ins_step->Run()) return fail("insert step");
  int64_t ord = 0;
  for (const Fact& f : removed) {
    auto it = open_ids->find(f);
    if (it == open_ids->end()) continue;  // not opened in this store (cannot happen)
    sql::Stmt* s = st_.close_interval.get();
    s->Bind(1, it->second);
    s->Bind(2, prev_step);
    s->Bind(3, step);
    s->Bind(4, ord++);
    if (!s->Run()) return fail("close interval");
  }
  for (const Fact& f : added) {
    std::string text = FactText(f);
    sql::Stmt* s = st_.ins_interval.get();
    s->Bind(1, FactKey(text));
    s->Bind(2, std::string_view(f.name));
    if (f.args.empty()) {
      s->BindNull(3);
    } else {
      BindValue(s, 3, f.args[0]);
    }
    s->Bind(4, std::string_view(text));
    s->Bind(5, step);
    bool row = s->Next();
    int64_t id = row ? s->Int(0) : -1;
    s->Reset();
    if (!row) return fail("insert interval");
    opened.emplace_back(f, id);
  }
  if (!checkpoint.empty()) {
    st_.ins_checkpoint->Bind(1, step);
    st_.ins_checkpoint->Bind(2, std::string_view(checkpoint));
    if (!st_.ins_checkpoint->Run()) return fail("insert checkpoint");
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
    sql::Stmt* s = st_.closed_by.get();
    s->Bind(1, step);
    size_t i = 0;
    while (i < removed.size() && s->Next()) reopened.emplace_back(removed[i++], s->Int(0));
    s->Reset();
  }
  if (!in_batch_) {
    if (Status st = Begin(true); !st.ok()) return st;
  }
  bool ok = true;
  for (auto& [f, id] : reopened) {
    st_.reopen->Bind(1, id);
    ok = ok && st_.reopen->Run();
  }
  st_.del_opened->Bind(1, step);
  st_.del_step->Bind(1, step);
  st_.del_checkpoint->Bind(1, step);
  ok = ok && st_.del_opened->Run() && st_.del_step->Run() && st_.del_checkpoint->Run();
  if (!ok) {
    Status st = db_->Error(fmt::format("undo step {}", step));
    if (!in_batch_) Rollback();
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
  sql::Stmt* s = st_.ins_exec.get();
  s->Bind(1, std::string_view(action_text));
  s->Bind(2, step);
  s->Bind(3, std::string_view(outcome));
  if (in_batch_) return s->Run() ? Status::Ok() : db_->Error("insert execution");
  // Executions are rare and precious: always synced.
  if (Status st = Begin(true); !st.ok()) return st;
  if (!s->Run()) {
    Status st = db_->Error("insert execution");
    Rollback();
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
  return db_->Exec("ROLLBACK");
}

Result<int64_t> HistoryStore::ApplyRetention(int64_t keep_steps, double keep_seconds, int64_t now,
                                             double now_stamp) {
  std::lock_guard lock(mu_);
  if (in_batch_ || (keep_steps <= 0 && keep_seconds <= 0)) return int64_t{0};
  int64_t dropped = 0;
  auto run = [&](const char* sql, int64_t v, bool count) {
    auto s = db_->Prepare(sql);
    if (!s) return false;
    s->Bind(1, v);
    s->Next();
    if (count) dropped += s->Changes();
    return !s->failed();
  };
  // Cut at checkpoints, oldest first: the second-oldest checkpoint becomes
  // the first kept step when it is old enough (a few per call: commits
  // make one checkpoint per 1024 steps, so this keeps up).
  for (int round = 0; round < 16; ++round) {
    int64_t cut = -1;
    double cut_stamp = 0;
    {
      auto s = db_->Prepare(
          "SELECT c.step, (SELECT stamp FROM steps WHERE @R AND step = c.step) "
          "FROM checkpoints c WHERE @R ORDER BY c.step LIMIT 1 OFFSET 1");
      if (!s) return db_->Error("retention");
      if (s->Next()) {
        cut = s->Int(0);
        cut_stamp = s->Double(1);
      }
      if (s->failed()) return db_->Error("retention");
    }
    bool old_enough = cut >= 0 && ((keep_steps > 0 && cut <= now - keep_steps) ||
                                   (keep_seconds > 0 && cut_stamp <= now_stamp - keep_seconds));
    if (!old_enough) break;
    if (Status st = Begin(false); !st.ok()) return st;
    // Intervals that stopped at or before `cut` hold at no kept step.
    bool ok = run("DELETE FROM intervals WHERE @R AND until_step <= ?1", cut, true) &&
              run("DELETE FROM steps WHERE @R AND step < ?1", cut, false) &&
              run("DELETE FROM checkpoints WHERE @R AND step < ?1", cut, false);
    if (!ok) {
      Status st = db_->Error("retention");
      Rollback();
      return st;
    }
    if (Status st = CommitStep(); !st.ok()) return st;
  }
  return dropped;
}

}  // namespace scenekb::prolog
