// The history store's read side: foreign predicates in module scene that
// answer holds/3, holds_at/2, state_at/2 and stamp/2 for the steps that
// left the KB's in-memory window (internal, not installed).
//
// All of them are read-only: each thread opens its own read-only
// connection (sql::OpenReader: SQLITE_OPEN_READONLY, or a PostgreSQL session
// with default_transaction_read_only) to the store set by
// SetHistoryReadTarget, kept for the thread's life, and sees the rows of
// its robot only. Safe for the read role (declared sandbox-safe
// in scene.pl):
//   '$kb_db_holds'(?Fact, -From, -To, +Boundary)        nondet
//   '$kb_db_holds_at'(+GroundFact, +T, +Boundary)       semidet
//   '$kb_db_state_at'(+T, -Checkpoint, -Gone, -New)     semidet
//   '$kb_db_stamp'(?T, ?Seconds, +Boundary)             nondet
//   '$kb_db_executed'(?Action, ?T, ?Outcome, +IdBound)  nondet
// Only intervals that stopped at or before Boundary and stamps of steps at or
// before it (executions: with store ids =< IdBound) are answered (the rest
// is in memory); a store error raises
// error(history_store_error(Message), _).
#pragma once

#include <SWI-Prolog.h>

#include <optional>
#include <string>

#include "scenekb/fact_set.h"

namespace scenekb::prolog {

// Registers the predicates (once per process).
void RegisterHistoryReadPredicates();
// The store readers use: an SQLite file, or a PostgreSQL location seen as
// `robot` ("" = none: the predicates fail).
void SetHistoryReadTarget(const std::string& location, const std::string& robot, bool postgres);

// Puts the term of a stored text (a fact, or a checkpoint's list of facts)
// in t; false if it cannot be read.
bool PutStoredTerm(term_t t, const char* text, size_t len);

// A ground term of atoms and numbers as a Fact; nullopt otherwise.
std::optional<perception::Fact> TermToFact(term_t t);

}  // namespace scenekb::prolog
