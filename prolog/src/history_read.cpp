#include "history_read.h"

#include <fmt/format.h>

#include <atomic>
#include <charconv>
#include <cstdint>
#include <cstring>
#include <memory>
#include <mutex>
#include <string_view>
#include <vector>

#include "history_store.h"
#include "sql_db.h"

namespace scenekb::prolog {

namespace {

using perception::Atom;
using perception::Fact;

struct ReadTarget {
  std::string location;  // "" = none
  std::string robot;
  bool postgres = false;
};
std::mutex g_path_mu;
ReadTarget g_target;  // guarded by g_path_mu
std::atomic<uint64_t> g_generation{0};

// One read-only connection per thread, reopened when the store changes.
struct ReadConnection {
  std::unique_ptr<sql::Db> db;
  uint64_t generation = 0;
  std::unique_ptr<sql::Stmt> holds_at, checkpoint, gone, opened;

  ~ReadConnection() { Close(); }
  void Close() {
    holds_at.reset();
    checkpoint.reset();
    gone.reset();
    opened.reset();
    db.reset();
  }
  // Null when there is no store (or it cannot be opened: *error says why).
  sql::Db* Get(std::string* error) {
    uint64_t gen = g_generation.load();
    if (gen == generation && db) return db.get();
    Close();
    generation = gen;
    ReadTarget target;
    {
      std::lock_guard lock(g_path_mu);
      target = g_target;
    }
    if (target.location.empty()) return nullptr;
    auto opened_db = sql::OpenReader(target.location, target.robot, target.postgres);
    if (!opened_db.ok()) {
      *error = opened_db.status().message();
      return nullptr;
    }
    db = std::move(opened_db).value();
    const struct {
      std::unique_ptr<sql::Stmt>* s;
      const char* sql;
    } all[] = {
        // Intervals of one fact never overlap: the first that stops after T
        // is the only one that can hold at T.
        {&holds_at,
         "SELECT fact, from_step FROM intervals WHERE @R AND key = ?1 AND until_step > ?2 "
         "AND until_step <= ?3 ORDER BY until_step"},
        // ... with the first interval id of the next checkpoint (NULL: none),
        // which bounds the ids opened by T.
        {&checkpoint,
         "SELECT step, next_id, facts, (SELECT next_id FROM checkpoints WHERE @R AND step > ?1 "
         "ORDER BY step LIMIT 1) FROM checkpoints WHERE @R AND step <= ?1 "
         "ORDER BY step DESC LIMIT 1"},
        {&gone,
         "SELECT fact FROM intervals WHERE @R AND until_step > ?1 AND until_step <= ?2 "
         "AND from_step <= ?1"},
        {&opened,
         "SELECT fact, from_step, until_step FROM intervals WHERE @R AND id >= ?1 AND id < ?2 "
         "ORDER BY id"},
    };
    for (const auto& a : all) {
      *a.s = db->Prepare(a.sql);
      if (!*a.s) {
        *error = db->Error("prepare").message();
        Close();
        return nullptr;
      }
    }
    return db.get();
  }
};

thread_local ReadConnection t_conn;

int RaiseStoreError(const std::string& msg) {
  term_t ex = PL_new_term_ref();
  if (!ex || !PL_unify_term(ex, PL_FUNCTOR_CHARS, "error", 2, PL_FUNCTOR_CHARS,
                            "history_store_error", 1, PL_UTF8_STRING, msg.c_str(), PL_VARIABLE)) {
    return FALSE;
  }
  return PL_raise_exception(ex);
}

int RaiseSqlError(sql::Db* db, const char* what) {
  return RaiseStoreError(db->Error(what).message());
}

// Unifies t with the term read from column i.
bool UnifyText(const sql::Stmt* s, int i, term_t t) {
  std::string_view p = s->Text(i);
  term_t v = PL_new_term_ref();
  if (!PutStoredTerm(v, p.data(), p.size())) return false;
  return PL_unify(t, v);
}

// Conses the fact of column i onto list.
bool ConsText(const sql::Stmt* s, int i, term_t list) {
  std::string_view p = s->Text(i);
  term_t v = PL_new_term_ref();
  if (!PutStoredTerm(v, p.data(), p.size())) {
    return true;  // an unreadable row is skipped, not fatal
  }
  return PL_cons_list(list, v, list);
}

struct Cursor {
  sql::Db* db = nullptr;
  std::unique_ptr<sql::Stmt> stmt;
};

// The control half of a nondeterministic predicate over a Cursor: false when
// Prolog pruned it (freed); else *c is null on the first call (the caller
// makes one) or the cursor to resume.
bool ResumeCursor(control_t h, std::unique_ptr<Cursor>* c) {
  switch (PL_foreign_control(h)) {
    case PL_REDO:
      c->reset(static_cast<Cursor*>(PL_foreign_context_address(h)));
      return true;
    case PL_PRUNED:
      delete static_cast<Cursor*>(PL_foreign_context_address(h));
      return false;
    default:
      return true;
  }
}

// Steps c's rows until `unify` succeeds for one (keeping its bindings and
// leaving a choice point) or they run out (false).
template <typename Unify>
foreign_t NextRow(std::unique_ptr<Cursor> c, const Unify& unify) {
  while (c->stmt->Next()) {
    fid_t fid = PL_open_foreign_frame();
    if (unify(c->stmt.get())) {
      PL_close_foreign_frame(fid);
      PL_retry_address(c.release());
    }
    PL_discard_foreign_frame(fid);
  }
  if (c->stmt->failed()) return RaiseSqlError(c->db, "read");
  return FALSE;
}

bool BindArg(sql::Stmt* s, int i, term_t a) {
  char* chars;
  size_t len;
  int64_t n;
  double d;
  if (PL_is_atom(a) && PL_get_nchars(a, &len, &chars, CVT_ATOM | REP_UTF8)) {
    s->Bind(i, std::string_view(chars, len));
    return true;
  }
  if (PL_is_integer(a) && PL_get_int64(a, &n)) {
    s->Bind(i, n);
    return true;
  }
  if (PL_is_float(a) && PL_get_float(a, &d)) {
    s->Bind(i, d);
    return true;
  }
  return false;
}

// '$kb_db_holds'(?Fact, -From, -To, +Boundary)
foreign_t PlDbHolds(term_t a0, int, control_t h) {
  std::unique_ptr<Cursor> c;
  if (!ResumeCursor(h, &c)) return TRUE;
  if (!c) {
    int64_t boundary;
    if (!PL_get_int64_ex(a0 + 3, &boundary)) return FALSE;
    std::string error;
    sql::Db* db = t_conn.Get(&error);
    if (!db) return error.empty() ? FALSE : RaiseStoreError(error);
    c = std::make_unique<Cursor>();
    c->db = db;
    term_t fact = a0;
    atom_t name;
    size_t arity;
    std::string sql =
        "SELECT fact, from_step, to_step FROM intervals WHERE @R AND until_step <= ?1";
    int mode = 0;  // 0 all, 1 ground key, 2 pred, 3 pred + arg1
    term_t arg1 = PL_new_term_ref();
    if (PL_is_ground(fact)) {
      mode = 1;
      sql += " AND key = ?2";
    } else if (PL_get_name_arity(fact, &name, &arity)) {
      mode = 2;
      sql += " AND pred = ?2";
      if (arity > 0 && PL_get_arg(1, fact, arg1) && PL_is_atomic(arg1) &&
          (PL_is_atom(arg1) || PL_is_number(arg1))) {
        mode = 3;
        sql += " AND arg1 = ?3";
      }
    }
    sql += " ORDER BY until_step, close_ord";
    c->stmt = db->Prepare(sql);
    if (!c->stmt) return RaiseSqlError(db, "prepare holds");
    c->stmt->Bind(1, boundary);
    if (mode == 1) {
      auto f = TermToFact(fact);
      if (!f) return FALSE;
      c->stmt->Bind(2, FactKey(FactText(*f)));
    } else if (mode >= 2) {
      c->stmt->Bind(2, std::string_view(PL_atom_chars(name)));
      if (mode == 3 && !BindArg(c->stmt.get(), 3, arg1)) return FALSE;
    }
  }
  return NextRow(std::move(c), [&](const sql::Stmt* s) {
    return UnifyText(s, 0, a0) && PL_unify_int64(a0 + 1, s->Int(1)) &&
           PL_unify_int64(a0 + 2, s->Int(2));
  });
}

// '$kb_db_holds_at'(+GroundFact, +T, +Boundary)
foreign_t PlDbHoldsAt(term_t fact, term_t tt, term_t bt) {
  int64_t t, boundary;
  if (!PL_get_int64_ex(tt, &t) || !PL_get_int64_ex(bt, &boundary)) return FALSE;
  auto f = TermToFact(fact);
  if (!f) return FALSE;
  std::string error;
  sql::Db* db = t_conn.Get(&error);
  if (!db) return error.empty() ? FALSE : RaiseStoreError(error);
  std::string text = FactText(*f);
  sql::Stmt* s = t_conn.holds_at.get();
  s->Bind(1, FactKey(text));
  s->Bind(2, t);
  s->Bind(3, boundary);
  bool found = false;
  while (s->Next()) {
    if (s->Text(0) == text) {  // else a hash collision: another fact
      found = s->Int(1) <= t;
      break;
    }
  }
  bool failed = s->failed();
  s->Reset();
  if (failed) return RaiseSqlError(db, "holds_at");
  return found;
}

// '$kb_db_state_at'(+T, -Checkpoint, -Gone, -New): the stored checkpoint
// at the greatest step C =< T, the facts that held at C and stopped by T,
// and those that started in (C, T] and still held at T.
foreign_t PlDbStateAt(term_t tt, term_t cp, term_t gone, term_t added) {
  int64_t t;
  if (!PL_get_int64_ex(tt, &t)) return FALSE;
  std::string error;
  sql::Db* db = t_conn.Get(&error);
  if (!db) return error.empty() ? FALSE : RaiseStoreError(error);
  sql::Stmt* s = t_conn.checkpoint.get();
  s->Bind(1, t);
  if (!s->Next()) {
    bool failed = s->failed();
    s->Reset();
    return failed ? RaiseSqlError(db, "state_at") : FALSE;
  }
  int64_t c = s->Int(0);
  int64_t next_id = s->Int(1);
  int64_t end_id = s->IsNull(3) ? INT64_MAX : s->Int(3);
  bool ok = UnifyText(s, 2, cp);
  s->Reset();
  if (!ok) return RaiseStoreError(fmt::format("unreadable checkpoint at step {}", c));
  // Conses the facts of the rows that `keep` accepts (it may end the scan).
  auto collect = [&](sql::Stmt* q, term_t out, const auto& keep) {
    term_t list = PL_new_term_ref();
    PL_put_nil(list);
    bool more = true;
    while (more && q->Next()) {
      if (keep(q, &more) && !ConsText(q, 0, list)) break;
    }
    bool failed = q->failed();
    q->Reset();
    if (failed) return PL_exception(0) ? FALSE : RaiseSqlError(db, "state_at");
    return PL_unify(out, list);
  };
  s = t_conn.gone.get();
  s->Bind(1, c);
  s->Bind(2, t);
  if (!collect(s, gone, [](const sql::Stmt*, bool*) { return true; })) return FALSE;
  s = t_conn.opened.get();
  s->Bind(1, next_id);
  s->Bind(2, end_id);
  return collect(s, added, [t](const sql::Stmt* q, bool* more) {
    if (q->Int(1) > t) {  // from_step grows with id
      *more = false;
      return false;
    }
    return q->IsNull(2) || q->Int(2) > t;
  });
}

// The first call of a predicate over rows with a column =< its Boundary
// argument (?1), of the step in step_arg (?2) when that is bound: makes
// *c, or returns what the predicate returns (failure, an error).
std::optional<foreign_t> OpenStepCursor(term_t step_arg, term_t boundary_arg,
                                        const char* bound_sql, const char* all_sql,
                                        std::unique_ptr<Cursor>* c) {
  int64_t boundary, t = 0;
  if (!PL_get_int64_ex(boundary_arg, &boundary)) return FALSE;
  bool bound = !PL_is_variable(step_arg);
  if (bound && !PL_get_int64(step_arg, &t)) return FALSE;
  std::string error;
  sql::Db* db = t_conn.Get(&error);
  if (!db) return error.empty() ? FALSE : RaiseStoreError(error);
  *c = std::make_unique<Cursor>();
  (*c)->db = db;
  (*c)->stmt = db->Prepare(bound ? bound_sql : all_sql);
  if (!(*c)->stmt) return RaiseSqlError(db, "prepare");
  (*c)->stmt->Bind(1, boundary);
  if (bound) (*c)->stmt->Bind(2, t);
  return std::nullopt;
}

// '$kb_db_stamp'(?T, ?Seconds, +Boundary)
foreign_t PlDbStamp(term_t a0, int, control_t h) {
  std::unique_ptr<Cursor> c;
  if (!ResumeCursor(h, &c)) return TRUE;
  if (!c) {
    if (auto r = OpenStepCursor(
            a0, a0 + 2, "SELECT step, stamp FROM steps WHERE @R AND step = ?2 AND step <= ?1",
            "SELECT step, stamp FROM steps WHERE @R AND step <= ?1 ORDER BY step", &c)) {
      return *r;
    }
  }
  return NextRow(std::move(c), [&](const sql::Stmt* s) {
    return PL_unify_int64(a0, s->Int(0)) && PL_unify_float(a0 + 1, s->Double(1));
  });
}

// '$kb_db_executed'(?Action, ?T, ?Outcome, +IdBoundary): the stored
// execution records with ids =< IdBoundary, in the order of recording.
foreign_t PlDbExecuted(term_t a0, int, control_t h) {
  std::unique_ptr<Cursor> c;
  if (!ResumeCursor(h, &c)) return TRUE;
  if (!c) {
    if (auto r = OpenStepCursor(
            a0 + 1, a0 + 3,
            "SELECT action, step, outcome FROM executions WHERE @R AND id <= ?1 AND step = ?2 "
            "ORDER BY id",
            "SELECT action, step, outcome FROM executions WHERE @R AND id <= ?1 ORDER BY id",
            &c)) {
      return *r;
    }
  }
  return NextRow(std::move(c), [&](const sql::Stmt* s) {
    std::string_view o = s->Text(2);
    return UnifyText(s, 0, a0) && PL_unify_int64(a0 + 1, s->Int(1)) &&
           PL_unify_atom_nchars(a0 + 2, o.size(), o.data());
  });
}

// A reader for the store's own text (FactText: name(arg, ...) with plain or
// quoted atoms, integers and floats; checkpoints: a list of them), about ten
// times faster than the Prolog reader, which measures ~4 us a fact here and
// is kept as the fallback for anything else.
class FactReader {
 public:
  FactReader(const char* p, size_t n) : p_(p), end_(p + n) {}

  bool Term(term_t t) {
    if (p_ >= end_ || *p_ != '[') return Fact(t);
    ++p_;
    term_t list = PL_new_term_ref();
    PL_put_nil(list);
    if (p_ < end_ && *p_ == ']') {
      ++p_;
      return PL_put_term(t, list);
    }
    std::vector<term_t> heads;  // read front to back, consed from the end
    while (true) {
      term_t h = PL_new_term_ref();
      if (!Fact(h)) return false;
      heads.push_back(h);
      if (p_ < end_ && *p_ == ',') {
        ++p_;
      } else if (p_ < end_ && *p_ == ']') {
        ++p_;
        break;
      } else {
        return false;
      }
    }
    for (auto it = heads.rbegin(); it != heads.rend(); ++it) {
      if (!PL_cons_list(list, *it, list)) return false;
    }
    return PL_put_term(t, list);
  }
  bool AtEnd() const { return p_ == end_; }

 private:
  bool Fact(term_t t) {
    std::string name;
    if (!AtomText(&name)) return false;
    atom_t a = PL_new_atom_nchars(name.size(), name.data());
    if (p_ >= end_ || *p_ != '(') {
      bool ok = PL_put_atom(t, a);
      PL_unregister_atom(a);
      return ok;
    }
    ++p_;
    term_t args = PL_new_term_refs(8);
    size_t n = 0;
    while (true) {
      if (n == 8 || !Arg(args + n)) {
        PL_unregister_atom(a);
        return false;
      }
      ++n;
      if (p_ < end_ && *p_ == ',') {
        ++p_;
        continue;
      }
      if (p_ < end_ && *p_ == ')') {
        ++p_;
        break;
      }
      PL_unregister_atom(a);
      return false;
    }
    functor_t f = PL_new_functor_sz(a, n);
    PL_unregister_atom(a);
    return PL_cons_functor_v(t, f, args);
  }
  bool Arg(term_t t) {
    if (p_ >= end_) return false;
    char c = *p_;
    if (c == '-' || (c >= '0' && c <= '9')) {
      const char* q = p_;
      if (*q == '-') ++q;
      while (q < end_ && ((*q >= '0' && *q <= '9') || *q == '.' || *q == 'e' || *q == 'E' ||
                          *q == '+' || *q == '-')) {
        ++q;
      }
      std::string_view num(p_, static_cast<size_t>(q - p_));
      if (num.find_first_of(".eE") == std::string_view::npos) {
        int64_t v;
        auto r = std::from_chars(p_, q, v);
        if (r.ec != std::errc() || r.ptr != q) return false;
        p_ = q;
        return PL_put_int64(t, v);
      }
      double d;
      auto r = std::from_chars(p_, q, d);
      if (r.ec != std::errc() || r.ptr != q) return false;
      p_ = q;
      return PL_put_float(t, d);
    }
    std::string name;
    if (!AtomText(&name)) return false;
    return PL_put_atom_nchars(t, name.size(), name.data());
  }
  // A plain atom (lower-case letter, then alphanumerics and _), [] or a
  // quoted atom with QuoteAtom's escapes.
  bool AtomText(std::string* out) {
    if (p_ >= end_) return false;
    if (*p_ == '\'') {
      ++p_;
      while (p_ < end_) {
        char c = *p_++;
        if (c == '\'') {
          if (p_ < end_ && *p_ == '\'') {  // '' inside quotes
            out->push_back('\'');
            ++p_;
            continue;
          }
          return true;
        }
        if (c == '\\') {
          if (p_ >= end_) return false;
          char e = *p_++;
          if (e == 'n') {
            out->push_back('\n');
          } else if (e == '\\' || e == '\'') {
            out->push_back(e);
          } else {
            return false;  // other escapes: the Prolog reader
          }
          continue;
        }
        out->push_back(c);
      }
      return false;
    }
    if (end_ - p_ >= 2 && p_[0] == '[' && p_[1] == ']') {
      p_ += 2;
      *out = "[]";
      return true;
    }
    if (!(*p_ >= 'a' && *p_ <= 'z')) return false;
    const char* q = p_;
    while (q < end_ && ((*q >= 'a' && *q <= 'z') || (*q >= 'A' && *q <= 'Z') ||
                        (*q >= '0' && *q <= '9') || *q == '_')) {
      ++q;
    }
    out->assign(p_, static_cast<size_t>(q - p_));
    p_ = q;
    return true;
  }

  const char* p_;
  const char* end_;
};

}  // namespace

bool PutStoredTerm(term_t t, const char* text, size_t len) {
  {
    fid_t fid = PL_open_foreign_frame();
    FactReader r(text, len);
    if (r.Term(t) && r.AtEnd()) {
      PL_close_foreign_frame(fid);
      return true;
    }
    PL_discard_foreign_frame(fid);
  }
  if (!PL_put_term_from_chars(t, REP_UTF8, len, text)) {
    PL_clear_exception();
    return false;
  }
  return true;
}

std::optional<Fact> TermToFact(term_t t) {
  atom_t name;
  size_t arity;
  if (!PL_get_name_arity(t, &name, &arity)) return std::nullopt;
  Fact f;
  size_t len;
  const char* n = PL_atom_nchars(name, &len);
  if (!n) return std::nullopt;
  f.name.assign(n, len);
  term_t a = PL_new_term_ref();
  for (size_t i = 1; i <= arity; ++i) {
    if (!PL_get_arg(i, t, a)) return std::nullopt;
    int64_t v;
    double d;
    char* chars;
    if (PL_is_atom(a) && PL_get_nchars(a, &len, &chars, CVT_ATOM | REP_UTF8)) {
      f.args.emplace_back(Atom{std::string(chars, len)});
    } else if (PL_is_integer(a) && PL_get_int64(a, &v)) {
      f.args.emplace_back(v);
    } else if (PL_is_float(a) && PL_get_float(a, &d)) {
      f.args.emplace_back(d);
    } else {
      return std::nullopt;
    }
  }
  return f;
}

void RegisterHistoryReadPredicates() {
  static std::once_flag once;
  std::call_once(once, [] {
    PL_register_foreign_in_module("scene", "$kb_db_holds", 4,
                                  reinterpret_cast<pl_function_t>(PlDbHolds),
                                  PL_FA_NONDETERMINISTIC | PL_FA_VARARGS);
    PL_register_foreign_in_module("scene", "$kb_db_holds_at", 3,
                                  reinterpret_cast<pl_function_t>(PlDbHoldsAt), 0);
    PL_register_foreign_in_module("scene", "$kb_db_state_at", 4,
                                  reinterpret_cast<pl_function_t>(PlDbStateAt), 0);
    PL_register_foreign_in_module("scene", "$kb_db_stamp", 3,
                                  reinterpret_cast<pl_function_t>(PlDbStamp),
                                  PL_FA_NONDETERMINISTIC | PL_FA_VARARGS);
    PL_register_foreign_in_module("scene", "$kb_db_executed", 4,
                                  reinterpret_cast<pl_function_t>(PlDbExecuted),
                                  PL_FA_NONDETERMINISTIC | PL_FA_VARARGS);
  });
}

void SetHistoryReadTarget(const std::string& location, const std::string& robot, bool postgres) {
  std::lock_guard lock(g_path_mu);
  g_target = {location, robot, postgres};
  g_generation.fetch_add(1);
}

}  // namespace scenekb::prolog
