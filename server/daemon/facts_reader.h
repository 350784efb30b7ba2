// Reading facts files (--facts FILE): Prolog text with one term
//   step(Stamp, [Fact, ...]).
// per step, Stamp in seconds (never decreasing), each Fact a ground atom or
// compound with atom, integer or float arguments. Read one step at a time,
// so a file of any length is read in bounded memory.
#pragma once

#include <SWI-Prolog.h>

#include <memory>
#include <string>

#include "scenekb/fact_set.h"
#include "scenekb/status.h"

namespace scenekb::daemon {

struct FactsStep {
  int line = 0;  // where the step/2 term starts
  double stamp_s = 0;
  perception::FactSet facts;
};

// Reads the steps of one facts file in order. Needs a Prolog engine in the
// calling thread (the one that opened it). Errors name the file and line:
// "blocks.facts:7: syntax error: ...", "blocks.facts:9: the stamp 3.0 is
// earlier than the previous step's 4.0"; a missing or unreadable file is
// one plain line naming it.
class FactsReader {
 public:
  static Result<std::unique_ptr<FactsReader>> Open(const std::string& path);
  // Same, reading `text` (named `name` in errors) instead of a file.
  static Result<std::unique_ptr<FactsReader>> OpenText(const std::string& name,
                                                       const std::string& text);
  ~FactsReader();
  FactsReader(const FactsReader&) = delete;
  FactsReader& operator=(const FactsReader&) = delete;

  // The next step into *step: true, or false at the end of the file.
  Result<bool> Next(FactsStep* step);

 private:
  FactsReader(std::string path, atom_t stream) : path_(std::move(path)), stream_(stream) {}
  std::string path_;
  atom_t stream_;  // the Prolog stream (a registered blob)
  bool have_prev_ = false;
  double prev_stamp_ = 0;
};

// Reads the whole file once (a step at a time) and checks it: the number
// of steps and the first and last stamps.
struct FactsSummary {
  size_t steps = 0;
  double first_stamp_s = 0;
  double last_stamp_s = 0;
};
Result<FactsSummary> CheckFactsFile(const std::string& path);

}  // namespace scenekb::daemon
