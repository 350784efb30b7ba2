#include "scenekb/prolog/knowledge_base.h"

#include <SWI-Prolog.h>
#include <fmt/format.h>

#include <atomic>
#include <cmath>
#include <map>
#include <mutex>
#include <unordered_map>
#include <utility>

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

// The open KB's journal, for record_executed/3 (called from any engine).
std::mutex g_exec_mu;
Journal* g_exec_journal = nullptr;  // guarded by g_exec_mu

// scene:'$kb_journal_executed'(+Text): appends an execution record.
foreign_t PlJournalExecuted(term_t text) {
  char* s = nullptr;
  size_t len = 0;
  if (!PL_get_nchars(text, &len, &s, CVT_STRING | CVT_ATOM | CVT_EXCEPTION | REP_UTF8)) {
    return FALSE;
  }
  std::lock_guard lock(g_exec_mu);
  if (!g_exec_journal) return TRUE;
  Status st = g_exec_journal->AppendExecuted(std::string(s, len));
  if (st.ok()) return TRUE;
  term_t ex = PL_new_term_ref();
  if (!ex || !PL_unify_term(ex, PL_FUNCTOR_CHARS, "error", 2, PL_FUNCTOR_CHARS, "io_error", 2,
                            PL_CHARS, "write", PL_UTF8_CHARS, st.message().c_str(),
                            PL_VARIABLE)) {
    return FALSE;
  }
  return PL_raise_exception(ex);
}

void SetExecutedJournal(Journal* j) {
  std::lock_guard lock(g_exec_mu);
  g_exec_journal = j;
}

Status RecordExecutedText(const std::string& text) {
  FrameGuard frame;
  term_t a = PL_new_term_ref();
  if (!PL_put_string_nchars(a, text.size(), text.data())) {
    return Status::ResourceExhausted("string");
  }
  predicate_t pred = PL_predicate("$kb_replay_executed", 1, "scene");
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
  std::unique_ptr<Journal> journal;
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
};

KnowledgeBase::KnowledgeBase() : impl_(std::make_unique<Impl>()) {}

KnowledgeBase::~KnowledgeBase() {
  if (impl_) {
    std::lock_guard lock(impl_->mu);
    if (impl_->journal) {
      SetExecutedJournal(nullptr);
      (void)impl_->journal->Sync();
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
  std::lock_guard lock(impl.mu);
  EnsureEngine engine;
  if (!engine.ok()) return engine.status();
  static std::once_flag registered;
  std::call_once(registered, [] {
    PL_register_foreign_in_module("scene", "$kb_journal_executed", 1,
                                  reinterpret_cast<pl_function_t>(PlJournalExecuted), 0);
  });
  {
    SequenceBump bump;
    if (Status st = CallPrologGoal("scene", "$kb_reset"); !st.ok()) return st;
  }
  impl.commit_pred = PL_predicate("$kb_commit", 4, "scene");
  if (Status st = impl.LoadSchema(); !st.ok()) return st;
  for (const auto& f : options.rule_files) {
    if (Status st = impl.LoadRulesLocked(f); !st.ok()) return st;
  }
  if (!options.journal_dir.empty()) {
    auto journal = Journal::Open(options.journal_dir, impl.options.fsync_every_steps);
    if (!journal.ok()) return journal.status();
    impl.journal = std::move(journal).value();
    Status replay = impl.journal->Replay(
        [&](const JournalRecord& rec) -> Status {
          if (rec.kind == JournalRecord::Kind::kStep) {
            FactSet next = impl.prev;
            for (const auto& f : rec.removed) next.Remove(f);
            for (const auto& f : rec.added) next.Add(f);
            auto r = impl.CommitLocked(rec.step, rec.stamp_s, next, /*journal_it=*/false);
            return r.ok() ? Status::Ok() : r.status();
          }
          return RecordExecutedText(rec.executed_text);
        },
        options.recover_corrupt_journal, &impl.journal_warning);
    if (!replay.ok()) return replay;
    SetExecutedJournal(impl.journal.get());
  }
  return kb;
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
  uint64_t journal_mark = 0;
  if (journal_it && journal) {
    auto mark = journal->AppendStep(step, stamp_s, diff.added, diff.removed);
    if (!mark.ok()) return mark.status();
    journal_mark = mark.value();
  }
  Status applied;
  {
    SequenceBump bump;
    applied = ApplyStep(step, stamp_s, diff.added, diff.removed);
  }
  if (Status st = applied; !st.ok()) {
    if (journal_it && journal) journal->TruncateTo(journal_mark);
    return st;
  }
  // Update the C++ mirror by the diff (O(changes log n)), not by copying
  // the whole set.
  for (const Fact& f : diff.removed) prev.Remove(f);
  for (const Fact& f : diff.added) prev.Add(f);
  now = step;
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
