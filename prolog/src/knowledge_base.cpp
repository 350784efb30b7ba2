#include "scenekb/prolog/knowledge_base.h"

#include <SWI-Prolog.h>
#include <fmt/format.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <unordered_map>
#include <utility>

#include "history_read.h"
#include "history_store.h"
#include "journal.h"
#include "prolog_util.h"
#include "scenekb/prolog/runtime.h"

namespace scenekb::prolog {

namespace {

using perception::Atom;
using perception::Fact;
using perception::FactSet;
using perception::Value;

enum class ArgType { kAtom, kNumber };

std::atomic<bool> g_kb_open{false};

// See KbCommitSequence(): odd while a commit/reset/rule load changes scene.
std::atomic<uint64_t> g_commit_seq{0};

// Brackets a change of module scene for KbCommitSequence().
struct SequenceBump {
  SequenceBump() { g_commit_seq.fetch_add(1); }
  ~SequenceBump() { g_commit_seq.fetch_add(1); }
};

// The open KB's store, for record_executed/3 (called from any engine).
std::mutex g_exec_mu;
HistoryStore* g_exec_store = nullptr;  // guarded by g_exec_mu

// scene:'$kb_journal_executed'(+ActionText, +T, +Outcome): stores an
// execution record.
foreign_t PlJournalExecuted(term_t text, term_t step, term_t outcome) {
  char* s = nullptr;
  size_t len = 0;
  int64_t t;
  char* o = nullptr;
  if (!PL_get_nchars(text, &len, &s, CVT_STRING | CVT_ATOM | CVT_EXCEPTION | REP_UTF8) ||
      !PL_get_int64_ex(step, &t)) {
    return FALSE;
  }
  std::string action(s, len);
  if (!PL_get_chars(outcome, &o, CVT_ATOM | CVT_EXCEPTION)) return FALSE;
  std::lock_guard lock(g_exec_mu);
  if (!g_exec_store) return TRUE;
  Status st = g_exec_store->AppendExecuted(action, t, o);
  if (st.ok()) return TRUE;
  term_t ex = PL_new_term_ref();
  if (!ex || !PL_unify_term(ex, PL_FUNCTOR_CHARS, "error", 2, PL_FUNCTOR_CHARS, "io_error", 2,
                            PL_CHARS, "write", PL_UTF8_CHARS, st.message().c_str(),
                            PL_VARIABLE)) {
    return FALSE;
  }
  return PL_raise_exception(ex);
}

void SetExecutedStore(HistoryStore* h) {
  std::lock_guard lock(g_exec_mu);
  g_exec_store = h;
}

// '$kb_replay_executed'/1 (restore) or '$kb_migrate_executed'/1 (journal).
Status RecordExecutedText(const std::string& text, const char* how = "$kb_replay_executed") {
  FrameGuard frame;
  term_t a = PL_new_term_ref();
  if (!PL_put_string_nchars(a, text.size(), text.data())) {
    return Status::ResourceExhausted("string");
  }
  predicate_t pred = PL_predicate(how, 1, "scene");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, pred, a);
  Status st;
  if (!PL_next_solution(q)) {
    term_t ex = PL_exception(q);
    st = Status::Corrupt("bad execution record " + text + ": " +
                         (ex ? ExceptionString(ex) : std::string("failed")));
  }
  PL_cut_query(q);
  return st;
}

}  // namespace

struct KnowledgeBase::Impl {
  Options options;
  mutable std::mutex mu;  // serialises Commit/LoadRules; guards the fields below
  FactSet prev;
  std::atomic<int64_t> now{-1};
  std::map<std::pair<std::string, size_t>, std::vector<ArgType>> schema;
  std::map<std::pair<std::string, size_t>, functor_t> functors;
  std::unordered_map<std::string, atom_t> atoms;
  std::vector<std::function<void(const CommitDiff&)>> listeners;
  std::unique_ptr<HistoryStore> store;
  std::map<Fact, int64_t> open_ids;  // store row of each current belief
  std::optional<int64_t> last_checkpoint;  // mirrors scene.pl's last_checkpoint/1
  predicate_t commit_pred = nullptr;
  std::string journal_warning;

  ~Impl() {
    for (auto& [name, a] : atoms) PL_unregister_atom(a);
  }

  Status LoadSchema();
  Status Validate(const Fact& f) const;
  atom_t AtomFor(const std::string& name);
  functor_t FunctorFor(const std::string& name, size_t arity);
  bool PutFact(term_t t, const Fact& f);
  bool PutList(term_t list, const std::vector<Fact>& facts);
  Status ApplyStep(int64_t step, double stamp_s, const std::vector<Fact>& added,
                   const std::vector<Fact>& removed);
  Result<CommitDiff> CommitLocked(int64_t step, double stamp_s, const FactSet& facts,
                                  bool journal_it);
  Status LoadRulesLocked(const std::string& path);
  Status OpenStore();
  Status MigrateJournal();
  Status Restore();
  void AddWarning(const std::string& w) {
    if (w.empty()) return;
    journal_warning += (journal_warning.empty() ? "" : "; ") + w;
  }
};

KnowledgeBase::KnowledgeBase() : impl_(std::make_unique<Impl>()) {}

KnowledgeBase::~KnowledgeBase() {
  if (impl_) {
    std::lock_guard lock(impl_->mu);
    if (impl_->store) {
      SetExecutedStore(nullptr);
      SetHistoryReadTarget("", "", false);
      impl_->store.reset();
    }
  }
  g_kb_open = false;
}

Status KnowledgeBase::Impl::LoadSchema() {
  schema.clear();
  FrameGuard frame;
  term_t spec = PL_new_term_ref();
  predicate_t pred = PL_predicate("schema", 1, "scene");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, pred, spec);
  Status st;
  while (PL_next_solution(q)) {
    atom_t name;
    size_t arity;
    if (!PL_get_name_arity(spec, &name, &arity)) continue;
    std::vector<ArgType> types;
    for (size_t i = 1; i <= arity; ++i) {
      term_t a = PL_new_term_ref();
      atom_t ta;
      if (!PL_get_arg(i, spec, a)) continue;
      if (!PL_get_atom(a, &ta)) {
        st = Status::Internal("scene:schema/1 has a non-atom argument type");
        break;
      }
      std::string tn = PL_atom_chars(ta);
      if (tn == "atom") {
        types.push_back(ArgType::kAtom);
      } else if (tn == "number") {
        types.push_back(ArgType::kNumber);
      } else {
        st = Status::Internal("scene:schema/1: unknown argument type " + tn);
        break;
      }
    }
    if (!st.ok()) break;
    schema[{PL_atom_chars(name), arity}] = std::move(types);
  }
  if (term_t ex = PL_exception(q); ex && st.ok()) {
    st = Status::Internal("scene:schema/1 raised " + ExceptionString(ex));
  }
  PL_cut_query(q);
  if (st.ok() && schema.empty()) st = Status::Internal("scene:schema/1 is empty");
  return st;
}

Status KnowledgeBase::Impl::Validate(const Fact& f) const {
  auto it = schema.find({f.name, f.args.size()});
  if (it == schema.end()) {
    return Status::InvalidArgument(
        fmt::format("fact {}: unknown belief predicate {}/{}", f.ToProlog(), f.name, f.args.size()));
  }
  for (size_t i = 0; i < f.args.size(); ++i) {
    const Value& v = f.args[i];
    if (const auto* a = std::get_if<Atom>(&v)) {
      if (a->name.empty()) {
        return Status::InvalidArgument(
            fmt::format("fact {}: argument {} is an empty atom", f.ToProlog(), i + 1));
      }
      if (it->second[i] != ArgType::kAtom) {
        return Status::InvalidArgument(
            fmt::format("fact {}: argument {} must be a number", f.ToProlog(), i + 1));
      }
    } else {
      if (const auto* d = std::get_if<double>(&v); d && !std::isfinite(*d)) {
        return Status::InvalidArgument(
            fmt::format("fact {}: argument {} is not a finite number", f.ToProlog(), i + 1));
      }
      if (it->second[i] != ArgType::kNumber) {
        return Status::InvalidArgument(
            fmt::format("fact {}: argument {} must be an atom", f.ToProlog(), i + 1));
      }
    }
  }
  return Status::Ok();
}

atom_t KnowledgeBase::Impl::AtomFor(const std::string& name) {
  auto it = atoms.find(name);
  if (it != atoms.end()) return it->second;
  // PL_new_atom_nchars returns a registered (GC-safe) reference, which we keep.
  atom_t a = PL_new_atom_nchars(name.size(), name.data());
  // Bound the cache: ids come and go; beyond this, atoms are built per use.
  if (atoms.size() < 100000) {
    atoms.emplace(name, a);
  }
  return a;
}

functor_t KnowledgeBase::Impl::FunctorFor(const std::string& name, size_t arity) {
  auto key = std::make_pair(name, arity);
  auto it = functors.find(key);
  if (it != functors.end()) return it->second;
  atom_t a = PL_new_atom_nchars(name.size(), name.data());
  functor_t f = PL_new_functor(a, arity);
  PL_unregister_atom(a);  // the functor keeps the name alive
  functors.emplace(key, f);
  return f;
}

bool KnowledgeBase::Impl::PutFact(term_t t, const Fact& f) {
  term_t args = PL_new_term_refs(f.args.size());
  for (size_t i = 0; i < f.args.size(); ++i) {
    const Value& v = f.args[i];
    term_t a = args + i;
    bool ok;
    if (const auto* at = std::get_if<Atom>(&v)) {
      auto it = atoms.find(at->name);
      if (it != atoms.end()) {
        ok = PL_put_atom(a, it->second);
      } else if (atoms.size() < 100000) {
        ok = PL_put_atom(a, AtomFor(at->name));
      } else {
        ok = PL_put_atom_nchars(a, at->name.size(), at->name.data());
      }
    } else if (const auto* i64 = std::get_if<int64_t>(&v)) {
      ok = PL_put_int64(a, *i64);
    } else {
      ok = PL_put_float(a, std::get<double>(v));
    }
    if (!ok) return false;
  }
  return PL_cons_functor_v(t, FunctorFor(f.name, f.args.size()), args);
}

bool KnowledgeBase::Impl::PutList(term_t list, const std::vector<Fact>& facts) {
  PL_put_nil(list);
  term_t head = PL_new_term_ref();
  for (auto it = facts.rbegin(); it != facts.rend(); ++it) {
    if (!PutFact(head, *it) || !PL_cons_list(list, head, list)) return false;
  }
  return true;
}

Status KnowledgeBase::Impl::ApplyStep(int64_t step, double stamp_s,
                                      const std::vector<Fact>& added,
                                      const std::vector<Fact>& removed) {
  FrameGuard frame;
  term_t args = PL_new_term_refs(4);
  if (!PL_put_int64(args, step) || !PL_put_float(args + 1, stamp_s) ||
      !PutList(args + 2, added) || !PutList(args + 3, removed)) {
    PL_clear_exception();
    return Status::ResourceExhausted(
        fmt::format("step {}: out of Prolog stack building {} facts", step,
                    added.size() + removed.size()));
  }
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, commit_pred, args);
  int rc = PL_next_solution(q);
  Status st;
  if (!rc) {
    term_t ex = PL_exception(q);
    st = ex ? Status::Internal(fmt::format("step {}: commit failed: {}", step,
                                           ExceptionString(ex)))
            : Status::Internal(fmt::format("step {}: commit failed", step));
  }
  PL_cut_query(q);
  return st;
}

Result<std::unique_ptr<KnowledgeBase>> KnowledgeBase::Open(const Options& options) {
  if (Status st = Runtime::Initialize(); !st.ok()) return st;
  if (g_kb_open.exchange(true)) {
    return Status::Internal("a KnowledgeBase is already open in this process");
  }
  std::unique_ptr<KnowledgeBase> kb(new KnowledgeBase());
  Impl& impl = *kb->impl_;
  impl.options = options;
  if (impl.options.fsync_every_steps < 1) impl.options.fsync_every_steps = 1;
  // Memory never holds more history than the store keeps.
  if (impl.options.history_keep_steps > 0 &&
      (impl.options.history_window_steps == 0 ||
       impl.options.history_window_steps > impl.options.history_keep_steps)) {
    impl.options.history_window_steps = impl.options.history_keep_steps;
  }
  std::lock_guard lock(impl.mu);
  EnsureEngine engine;
  if (!engine.ok()) return engine.status();
  static std::once_flag registered;
  std::call_once(registered, [] {
    PL_register_foreign_in_module("scene", "$kb_journal_executed", 3,
                                  reinterpret_cast<pl_function_t>(PlJournalExecuted), 0);
  });
  RegisterHistoryReadPredicates();
  {
    SequenceBump bump;
    if (Status st = CallPrologGoal("scene", "$kb_reset"); !st.ok()) return st;
  }
  impl.commit_pred = PL_predicate("$kb_commit", 4, "scene");
  if (Status st = impl.LoadSchema(); !st.ok()) return st;
  for (const auto& f : options.rule_files) {
    if (Status st = impl.LoadRulesLocked(f); !st.ok()) return st;
  }
  if (!options.journal_dir.empty() || !options.history_location.empty()) {
    if (Status st = impl.OpenStore(); !st.ok()) return st;
  }
  return kb;
}

Status KnowledgeBase::Impl::OpenStore() {
  HistoryStore::Options ho;
  ho.dir = options.journal_dir;
  ho.fsync_every_steps = options.fsync_every_steps;
  ho.recover = options.recover_corrupt_journal;
  ho.postgres = options.history_location;
  ho.robot = options.robot;
  std::string warning;
  auto opened = HistoryStore::Open(ho, &warning);
  if (!opened.ok()) return opened.status();
  AddWarning(warning);
  store = std::move(opened).value();
  SetExecutedStore(store.get());
  std::error_code ec;
  bool has_journal = !store->postgres() && std::filesystem::exists(store->journal_path(), ec);
  Status st;
  if (has_journal && store->LastStep() < 0) {
    st = MigrateJournal();
  } else {
    if (has_journal) {
      AddWarning(store->journal_path() + " was not migrated: " + store->path() +
                 " already has history");
    }
    st = Restore();
  }
  if (!st.ok()) {
    SetExecutedStore(nullptr);
    store.reset();
    return st;
  }
  SetHistoryReadTarget(store->read_location(), options.robot, store->postgres());
  return Status::Ok();
}

// An old journal: replayed step by step into the KB and the store in one
// store transaction (so a crash midway leaves the store empty and the
// journal is migrated again), then kept as <journal>.migrated.
Status KnowledgeBase::Impl::MigrateJournal() {
  if (Status st = CallPrologGoal("scene", "$kb_reset"); !st.ok()) return st;
  {
    FrameGuard frame;
    term_t w = PL_new_term_ref();
    if (!PL_put_int64(w, options.history_window_steps)) return Status::ResourceExhausted("int");
    predicate_t p = PL_predicate("$kb_set_window", 1, "scene");
    if (!PL_call_predicate(nullptr, PL_Q_NODEBUG, p, w)) {
      return Status::Internal("scene:'$kb_set_window'/1 failed");
    }
  }
  auto journal = Journal::Open(options.journal_dir, 1);
  if (!journal.ok()) return journal.status();
  if (Status st = store->BeginBatch(); !st.ok()) return st;
  size_t steps = 0;
  std::string warning;
  Status replay = journal.value()->Replay(
      [&](const JournalRecord& rec) -> Status {
        if (rec.kind == JournalRecord::Kind::kStep) {
          FactSet next = prev;
          for (const auto& f : rec.removed) next.Remove(f);
          for (const auto& f : rec.added) next.Add(f);
          auto r = CommitLocked(rec.step, rec.stamp_s, next, /*journal_it=*/true);
          ++steps;
          return r.ok() ? Status::Ok() : r.status();
        }
        return RecordExecutedText(rec.executed_text, "$kb_migrate_executed");
      },
      options.recover_corrupt_journal, &warning);
  if (!replay.ok()) {
    (void)store->AbortBatch();
    return replay;
  }
  if (Status st = store->EndBatch(); !st.ok()) return st;
  AddWarning(warning);
  std::string path = journal.value()->path();
  journal.value().reset();
  std::error_code ec;
  std::filesystem::rename(path, path + ".migrated", ec);
  if (ec) return Status::IoError(fmt::format("rename {}: {}", path, ec.message()));
  AddWarning(fmt::format("migrated {} steps of {} into {} (the journal is kept as {}.migrated)",
                         steps, path, store->path(), path));
  return Status::Ok();
}

// Resumes from the store: the current beliefs and the recent window only.
Status KnowledgeBase::Impl::Restore() {
  int64_t window = std::max<int64_t>(0, options.history_window_steps);
  int64_t last = store->LastStep();
  int64_t boundary = window > 0 && last >= 0 ? std::max<int64_t>(-1, last - window) : -1;
  HistoryStore::Resume r;
  if (Status st = store->Load(boundary, &r); !st.ok()) return st;
  FrameGuard frame;
  term_t args = PL_new_term_refs(8);
  functor_t minus = PL_new_functor(PL_new_atom("-"), 2);
  functor_t c4 = PL_new_functor(PL_new_atom("c"), 4);
  auto parse = [&](const std::string& text, term_t t) -> Status {
    if (!PutStoredTerm(t, text.data(), text.size())) {
      return Status::Corrupt(fmt::format("{}: unreadable fact {}", store->path(), text));
    }
    return Status::Ok();
  };
  term_t f = PL_new_term_ref(), x = PL_new_term_ref(), y = PL_new_term_ref(),
         z = PL_new_term_ref(), cell = PL_new_term_ref();
  if (!PL_put_int64(args, window) || !PL_put_int64(args + 1, r.now) ||
      !PL_put_int64(args + 2, boundary) || !PL_put_int64(args + 3, r.last_checkpoint)) {
    return Status::ResourceExhausted("restore");
  }
  bool ok = true;
  PL_put_nil(args + 4);
  for (auto it = r.open.rbegin(); ok && it != r.open.rend(); ++it) {
    if (Status st = parse(it->fact, f); !st.ok()) return st;
    auto fact = TermToFact(f);
    if (!fact) return Status::Corrupt(store->path() + ": not a belief: " + it->fact);
    prev.Add(*fact);
    open_ids[*fact] = it->id;
    ok = PL_put_int64(x, it->from) && PL_cons_functor(cell, minus, f, x) &&
         PL_cons_list(args + 4, cell, args + 4);
  }
  PL_put_nil(args + 5);
  for (auto it = r.closed.rbegin(); ok && it != r.closed.rend(); ++it) {
    if (Status st = parse(it->fact, f); !st.ok()) return st;
    term_t u = PL_new_term_ref();
    ok = PL_put_int64(x, it->from) && PL_put_int64(y, it->to) && PL_put_int64(u, it->until) &&
         PL_cons_functor(cell, c4, f, x, y, u) && PL_cons_list(args + 5, cell, args + 5);
  }
  PL_put_nil(args + 6);
  for (auto it = r.stamps.rbegin(); ok && it != r.stamps.rend(); ++it) {
    ok = PL_put_int64(x, it->first) && PL_put_float(y, it->second) &&
         PL_cons_functor(cell, minus, x, y) && PL_cons_list(args + 6, cell, args + 6);
  }
  PL_put_nil(args + 7);
  for (auto it = r.checkpoints.rbegin(); ok && it != r.checkpoints.rend(); ++it) {
    if (Status st = parse(it->second, z); !st.ok()) return st;
    ok = PL_put_int64(x, it->first) && PL_cons_functor(cell, minus, x, z) &&
         PL_cons_list(args + 7, cell, args + 7);
  }
  if (!ok) {
    PL_clear_exception();
    return Status::ResourceExhausted("out of Prolog stack restoring the history window");
  }
  {
    SequenceBump bump;
    predicate_t p = PL_predicate("$kb_restore", 8, "scene");
    qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, p, args);
    int rc = PL_next_solution(q);
    Status st;
    if (!rc) {
      term_t ex = PL_exception(q);
      st = Status::Internal("restore failed: " + (ex ? ExceptionString(ex) : std::string("?")));
    }
    PL_cut_query(q);
    if (!st.ok()) return st;
  }
  now = r.now;
  if (r.last_checkpoint >= 0) last_checkpoint = r.last_checkpoint;
  for (const auto& e : r.executions) {
    if (Status st = RecordExecutedText(e); !st.ok()) return st;
  }
  if (r.exec_boundary > 0) {
    FrameGuard f2;
    term_t b = PL_new_term_ref();
    if (!PL_put_int64(b, r.exec_boundary) ||
        !PL_call_predicate(nullptr, PL_Q_NODEBUG, PL_predicate("$kb_set_exec_boundary", 1, "scene"),
                           b)) {
      return Status::Internal("scene:'$kb_set_exec_boundary'/1 failed");
    }
  }
  return Status::Ok();
}

Result<CommitDiff> KnowledgeBase::Impl::CommitLocked(int64_t step, double stamp_s,
                                                     const FactSet& facts, bool journal_it) {
  int64_t current = now.load();
  if (step <= current) {
    return Status::InvalidArgument(
        fmt::format("step {} is not after the last committed step {}", step, current));
  }
  if (!std::isfinite(stamp_s)) {
    return Status::InvalidArgument(fmt::format("step {}: stamp is not finite", step));
  }
  CommitDiff diff;
  diff.step = step;
  diff.stamp_s = stamp_s;
  FactSet::Diff(prev, facts, &diff.added, &diff.removed);
  // Facts already in the KB were validated when they were added.
  for (const Fact& f : diff.added) {
    if (Status st = Validate(f); !st.ok()) {
      return Status::InvalidArgument(fmt::format("step {}: {}", step, st.message()));
    }
  }
  EnsureEngine engine;
  if (!engine.ok()) return engine.status();
  bool checkpoint =
      !last_checkpoint || step - *last_checkpoint >= HistoryStore::kCheckpointEvery;
  bool persist = journal_it && store;
  if (persist) {
    std::string cp_text;
    if (checkpoint) {
      FactSet next = prev;
      for (const Fact& f : diff.removed) next.Remove(f);
      for (const Fact& f : diff.added) next.Add(f);
      cp_text = "[";
      for (const Fact& f : next) {
        if (cp_text.size() > 1) cp_text += ',';
        cp_text += FactText(f);
      }
      cp_text += ']';
    }
    if (Status st = store->AppendStep(step, current, stamp_s, diff.added, diff.removed, cp_text,
                                      &open_ids);
        !st.ok()) {
      return st;
    }
  }
  Status applied;
  {
    SequenceBump bump;
    applied = ApplyStep(step, stamp_s, diff.added, diff.removed);
  }
  if (Status st = applied; !st.ok()) {
    if (persist) (void)store->UndoStep(step, diff.added, diff.removed, &open_ids);
    return st;
  }
  // Update the C++ mirror by the diff (O(changes log n)), not by copying
  // the whole set.
  for (const Fact& f : diff.removed) prev.Remove(f);
  for (const Fact& f : diff.added) prev.Add(f);
  now = step;
  if (checkpoint) {
    last_checkpoint = step;
    if (persist && (options.history_keep_steps > 0 || options.history_keep_seconds > 0)) {
      auto dropped = store->ApplyRetention(options.history_keep_steps,
                                           options.history_keep_seconds, step, stamp_s);
      if (!dropped.ok()) AddWarning(dropped.status().ToString());
    }
  }
  for (const auto& l : listeners) l(diff);
  return diff;
}

Result<CommitDiff> KnowledgeBase::Commit(int64_t step, double stamp_s, const FactSet& facts) {
  std::lock_guard lock(impl_->mu);
  return impl_->CommitLocked(step, stamp_s, facts, /*journal_it=*/true);
}

Status KnowledgeBase::Impl::LoadRulesLocked(const std::string& path) {
  SequenceBump bump;
  EnsureEngine engine;
  if (!engine.ok()) return engine.status();
  FrameGuard frame;
  term_t a = PL_new_term_ref();
  if (!PL_put_atom_chars(a, path.c_str())) return Status::ResourceExhausted("atom");
  predicate_t pred = PL_predicate("load_rules", 1, "scene");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, pred, a);
  int rc = PL_next_solution(q);
  Status st;
  if (!rc) {
    term_t ex = PL_exception(q);
    std::string msg = ex ? ExceptionString(ex) : "failed";
    st = Status::InvalidArgument(fmt::format("rules {}: {}", path, msg));
  }
  PL_cut_query(q);
  if (st.ok()) st = LoadSchema();
  return st;
}

Status KnowledgeBase::LoadRules(const std::string& path) {
  std::lock_guard lock(impl_->mu);
  return impl_->LoadRulesLocked(path);
}

int64_t KnowledgeBase::now() const { return impl_->now.load(); }

perception::FactSet KnowledgeBase::current() const {
  std::lock_guard lock(impl_->mu);
  return impl_->prev;
}

const std::string& KnowledgeBase::journal_warning() const { return impl_->journal_warning; }

void KnowledgeBase::AddCommitListener(std::function<void(const CommitDiff&)> listener) {
  std::lock_guard lock(impl_->mu);
  impl_->listeners.push_back(std::move(listener));
}

uint64_t KbCommitSequence() { return g_commit_seq.load(); }

}  // namespace scenekb::prolog
