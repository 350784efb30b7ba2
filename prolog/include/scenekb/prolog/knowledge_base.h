// KnowledgeBase: the beliefs of module `scene` in the embedded SWI-Prolog,
// updated one step at a time from perception's FactSet, with full history.
//
// CONTRACT (issue 2 implements it; others code against it):
//   - Commit() diffs the step's facts against the previous step and
//     asserts/retracts only the changes, inside one Prolog transaction, so a
//     concurrent reader sees the whole old or whole new state. It updates the
//     history (holds/3), now/1 and stamp/2, and returns the diff.
//   - Invalid facts (unknown predicate or arity, non-finite float, empty
//     atom) reject the whole step with kInvalidArgument; nothing is applied.
//
// Thread-safety: Commit() and LoadRules() may be called from any thread
// (they attach an engine if needed) and are serialised internally. Readers
// (the server's engines) query module scene directly in Prolog.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "scenekb/fact_set.h"
#include "scenekb/status.h"

namespace scenekb::prolog {

struct CommitDiff {
  int64_t step = 0;
  double stamp_s = 0.0;
  std::vector<perception::Fact> added;
  std::vector<perception::Fact> removed;
};

class KnowledgeBase {
 public:
  struct Options {
    std::vector<std::string> rule_files;  // --rules FILE, loaded into scene
    // --data-dir: the history store <journal_dir>/scenekb.db (SQLite; an old
    // scenekb.journal there is migrated once and kept as .migrated).
    // "" = no persistence.
    std::string journal_dir;
    // fsync the store every N steps (1 = every step); the steps between
    // survive a crash of the process, not of the machine.
    int fsync_every_steps = 1;
    // A damaged store is refused (Open() fails with kCorrupt naming the
    // file, which is left untouched). With this set (--recover-history) a
    // damaged database is moved aside to scenekb.db.corrupt-<time> and a new
    // one started, and a journal being migrated keeps its valid prefix (the
    // rest moved to <journal>.corrupt-<offset>); journal_warning() says what
    // was set aside.
    bool recover_corrupt_journal = false;
    // With a store: the steps of history kept in Prolog memory (older
    // closed intervals and stamps are answered from the store by the same
    // predicates). 0 = keep everything in memory.
    int64_t history_window_steps = 36000;
    // With a store: retention, forget history older than this many steps
    // or seconds of stamps (0 = keep everything).
    int64_t history_keep_steps = 0;
    double history_keep_seconds = 0;
    // --history postgresql://HOST[:PORT]/DB (or a libpq conninfo; PG*
    // environment variables fill in the rest): the store is that PostgreSQL
    // database, shared by a fleet, instead of journal_dir's SQLite file;
    // this KB's rows there carry robot (--robot NAME, required).
    std::string history_location;
    std::string robot;
  };

  // Initialises the Prolog runtime if needed, loads scene.pl, the rule files
  // and, if journal_dir has a journal, replays it (up to its last whole step).
  static Result<std::unique_ptr<KnowledgeBase>> Open(const Options& options);
  ~KnowledgeBase();

  // Commits the whole belief state of `step` (steps must increase).
  Result<CommitDiff> Commit(int64_t step, double stamp_s, const perception::FactSet& facts);

  // Loads a user rule file into module scene; on a syntax error the Status
  // names file, line and message and nothing else is lost.
  Status LoadRules(const std::string& path);

  // Last committed step (-1 before any) and its beliefs.
  int64_t now() const;
  perception::FactSet current() const;

  // Non-empty after Open() recovered from a damaged store or journal, cut a
  // journal's partial last record or migrated a journal (to be logged).
  const std::string& journal_warning() const;

  // Called after each successful commit, in the committing thread, after the
  // transaction is visible. Listeners must be quick and must not commit.
  void AddCommitListener(std::function<void(const CommitDiff&)> listener);

 private:
  KnowledgeBase();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// The commit sequence of module scene as seen from C++ (process-wide, any
// thread, no engine, one atomic load): +1 when a KnowledgeBase commit, reset
// or rule load starts and +1 once it is visible, so it is odd while one
// runs and a value read before and after a read-only query is unchanged
// only if no such change overlapped it. (The server's answer cache keys on
// it; Prolog readers use the flag scene_commit_seq, see prolog/scene.pl.)
uint64_t KbCommitSequence();

}  // namespace scenekb::prolog
