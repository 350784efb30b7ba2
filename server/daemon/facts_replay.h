// Replay of a facts file (--facts FILE): Prolog text with one term
//   step(Stamp, [Fact, ...]).
// per step, Stamp in seconds (never decreasing), each Fact a ground atom or
// compound with atom, integer or float arguments. Each step is committed as
// the whole belief state at that time; --rate HZ paces the commits (0 = all
// at once); --loop replays the file again and again (steps keep
// increasing, stamps are shifted by the file's span each pass).
//
// The file is read one step at a time (facts_reader.h): checked completely
// once at start-up, then read again as it is replayed.
#pragma once

#include <atomic>
#include <memory>
#include <string>
#include <thread>

#include "belief_producer.h"
#include "facts_reader.h"
#include "scenekb/fact_set.h"

namespace scenekb::daemon {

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
