// BeliefProducer: something that commits belief states to the KB while the
// daemon serves queries — the facts replay (--facts) today, the perception
// pipeline (--source ..., server/daemon/perception_producer.cpp) later.
//
// Start() returns quickly; the producer works in its own thread(s), commits
// with KnowledgeBase::Commit (thread-safe) and returns when it is done or
// when *stop becomes true. Join() waits for that. A producer that runs out
// of input just ends; the daemon keeps serving.
#pragma once

#include <atomic>
#include <memory>
#include <string>

#include "scenekb/prolog/knowledge_base.h"
#include "scenekb/status.h"

namespace scenekb::daemon {

class BeliefProducer {
 public:
  virtual ~BeliefProducer() = default;
  virtual std::string name() const = 0;
  virtual Status Start(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) = 0;
  virtual void Join() = 0;
};

}  // namespace scenekb::daemon
