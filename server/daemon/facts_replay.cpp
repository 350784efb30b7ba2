#include "facts_replay.h"

#include <SWI-Prolog.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <chrono>

#include "commit_log.h"
#include "scenekb/prolog/runtime.h"

namespace scenekb::daemon {

Status FactsReplay::Start(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) {
  thread_ = std::thread([this, kb, stop] { Run(kb, stop); });
  return Status::Ok();
}

void FactsReplay::Run(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) {
  prolog::ThreadEngine engine;
  if (!engine.ok()) {
    spdlog::error("facts replay: {}", engine.status().ToString());
    return;
  }
  {
    // Clients may list threads (thread_property/2): give this one a name.
    fid_t fid = PL_open_foreign_frame();
    term_t a = PL_new_term_ref();
    PL_put_atom_chars(a, "scenekb_facts_replay");
    PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG,
                      PL_predicate("thread_alias", 1, "system"), a);
    PL_discard_foreign_frame(fid);
  }
  auto t0 = std::chrono::steady_clock::now();
  int64_t first = kb->now() + 1;
  // Each pass of --loop shifts the stamps by the file's span plus one
  // mean step, so stamps keep increasing with the steps.
  double span = summary_.last_stamp_s - summary_.first_stamp_s;
  double shift = summary_.steps > 1 ? span + span / static_cast<double>(summary_.steps - 1) : 1.0;
  if (shift <= 0) shift = 1.0;
  size_t index = 0, committed = 0;
  CommitErrorLog errors("facts replay");
  bool failed = false;
  for (int pass = 0; !stop->load() && !failed; ++pass) {
    auto reader = FactsReader::Open(path_);
    if (!reader.ok()) {
      spdlog::error("facts replay: {}", reader.status().ToString());
      break;
    }
    FactsStep s;
    size_t in_pass = 0;
    while (!stop->load()) {
      auto more = reader.value()->Next(&s);
      if (!more.ok()) {  // changed since it was checked: no further pass
        spdlog::error("facts replay: {}", more.status().ToString());
        failed = true;
        break;
      }
      if (!more.value()) break;
      if (rate_hz_ > 0) {
        auto due = t0 + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(static_cast<double>(index) / rate_hz_));
        while (!stop->load() && std::chrono::steady_clock::now() < due) {
          auto left = due - std::chrono::steady_clock::now();
          std::this_thread::sleep_for(std::min<std::chrono::steady_clock::duration>(
              left, std::chrono::milliseconds(50)));
        }
        if (stop->load()) break;
      }
      double stamp = s.stamp_s + shift * pass;
      auto diff = kb->Commit(first + static_cast<int64_t>(index), stamp, s.facts);
      ++index;
      ++in_pass;
      if (!diff.ok()) {
        if (diff.status().code() == Status::Code::kInvalidArgument) {  // this line's facts
          spdlog::error("{}:{}: step rejected: {}", path_, s.line, diff.status().ToString());
        } else {  // the store: one line, then a count every 10 s
          errors.Failed(first + static_cast<int64_t>(index) - 1,
                        fmt::format("{}:{}: {}", path_, s.line, diff.status().ToString()));
        }
        continue;
      }
      errors.Committed(first + static_cast<int64_t>(index) - 1);
      ++committed;
    }
    if (!loop_ || in_pass == 0) break;
  }
  spdlog::info("facts replay of {}: {} of {} steps committed", path_, committed, index);
}

}  // namespace scenekb::daemon
