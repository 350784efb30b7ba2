// Replay of a facts file (--facts FILE): Prolog text with one term
//   step(Stamp, [Fact, ...]).
// per step, Stamp in seconds (never decreasing), each Fact a ground atom or
// compound with atom, integer or float arguments. Each step is committed as
// the whole belief state at that time; --rate HZ paces the commits (0 = all
// at once); --loop replays the file again and again (steps keep
// increasing, stamps are shifted by the file's span each pass).
//
// The file is read one step at a time (FactsReader), so a file of any
// length is read in bounded memory: checked completely once at start-up,
// then read again as it is replayed.
#pragma once

#include <SWI-Prolog.h>

#include <atomic>
#include <memory>
#include <string>
#include <thread>

#include "belief_producer.h"
#include "scenekb/perception/fact_set.h"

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

class FactsReplay : public BeliefProducer {
 public:
  FactsReplay(std::string path, FactsSummary summary, double rate_hz, bool loop)
      : path_(std::move(path)), summary_(summary), rate_hz_(rate_hz), loop_(loop) {}
  ~FactsReplay() override { Join(); }
  std::string name() const override { return "facts replay of " + path_; }
  Status Start(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) override;
  void Join() override {
    if (thread_.joinable()) thread_.join();
  }

 private:
  void Run(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop);

  std::string path_;
  FactsSummary summary_;
  double rate_hz_;
  bool loop_;
  std::thread thread_;
};

}  // namespace scenekb::daemon
