// ILP export (`scenekb export --aleph|--popper OUTDIR`): the actions clients
// recorded (executed(Action, T, Outcome)) and their execution contexts
// (state_at(T, Facts)) as an ILP problem for learning fails/1 (paper §1,
// hypothesis (1)).
//
// Encoding: each recorded execution is one episode e<k> (k = 1, 2, ... in
// the order executed/3 lists them). Every belief fact of the context whose
// arguments are all atoms gets the episode as a new first argument
// (on(b,c) → on(e1,b,c), clear(b) → clear(e1,b)); attribute facts
// type/shape/color/material(O, V) become V(e1, O) (red(e1,a), cube(e1,a),
// like the paper's red(a)), `none` values are left out; facts with numeric
// arguments (size, position, confidence, stability) are left out. The
// action Name(X1..Xn) becomes act_Name(e1, X1..Xn). Examples: fails(e1) is
// positive when the outcome was failure, negative when success.
//
// Aleph: OUTDIR/scene.b (mode declarations, determinations, settings,
// background facts grouped by predicate), scene.f (positives), scene.n
// (negatives). Popper: OUTDIR/bk.pl, exs.pl (pos/1, neg/1), bias.pl
// (head_pred, body_pred, type, direction). Argument types: episode, object
// (atoms that are object/1 in the episode) and value (anything else).
//
// Thread-safety: plain functions.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "scenekb/client/connection.h"
#include "scenekb/client/value.h"
#include "scenekb/client/status.h"

namespace scenekb::client {

struct IlpEpisode {
  Value action;               // e.g. stack(a,b)
  int64_t step = 0;           // T of executed/3
  bool failed = false;        // Outcome == failure
  std::vector<Value> facts;   // state_at(T, Facts)
  std::string robot;          // FetchEpisodesFromHistory: whose execution
};

enum class IlpFormat { kAleph, kPopper };

// Reads executed/3 and state_at/2 of every execution. An execution whose
// state cannot be reconstructed (state_at/2 fails) is an error naming it.
Result<std::vector<IlpEpisode>> FetchEpisodes(Connection& conn);

// The same, read straight from a fleet's PostgreSQL history store (the
// --history of scenekbd; a URL or libpq conninfo): the executions of the
// robots named (all when empty), ordered by robot then recording, each
// with the facts whose interval covers its step. Needs a build with
// SCENEKB_POSTGRES (else kInvalidArgument saying so); a database that is
// not a scenekb history is an error naming it.
Result<std::vector<IlpEpisode>> FetchEpisodesFromHistory(const std::string& location,
                                                         const std::vector<std::string>& robots);

// Writes the problem files into out_dir (created when missing). IoError
// naming the file when one cannot be written; InvalidArgument when there
// are no episodes.
Status WriteIlpProblem(const std::vector<IlpEpisode>& episodes, IlpFormat format,
                       const std::string& out_dir);

}  // namespace scenekb::client
