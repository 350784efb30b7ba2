// Replay of a facts file (--facts FILE): Prolog text with one term
//   step(Stamp, [Fact, ...]).
// per step, Stamp in seconds, each Fact a ground atom or compound with atom,
// integer or float arguments. Each step is committed as the whole belief
// state at that time; --rate HZ paces the commits (0 = all at once).
#pragma once

#include <thread>
#include <vector>

#include "belief_producer.h"
#include "scenekb/fact_set.h"

namespace scenekb::daemon {

struct FactsStep {
  int line = 0;  // where the step/2 term starts
  double stamp_s = 0;
  perception::FactSet facts;
};

// Reads and checks the whole file (needs a Prolog engine in this thread).
// Errors name the file and line: "blocks.facts:7: syntax error: ...".
Result<std::vector<FactsStep>> ReadFactsFile(const std::string& path);

class FactsReplay : public BeliefProducer {
 public:
  FactsReplay(std::string path, std::vector<FactsStep> steps, double rate_hz)
      : path_(std::move(path)), steps_(std::move(steps)), rate_hz_(rate_hz) {}
  ~FactsReplay() override { Join(); }
  std::string name() const override { return "facts replay of " + path_; }
  Status Start(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) override;
  void Join() override {
    if (thread_.joinable()) thread_.join();
  }

 private:
  std::string path_;
  std::vector<FactsStep> steps_;
  double rate_hz_;
  std::thread thread_;
};

}  // namespace scenekb::daemon
