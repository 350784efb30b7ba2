// Helpers shared by the KB benchmarks (kb_history_bench, kb_lifelong_bench).
#pragma once

#include <SWI-Prolog.h>
#include <fmt/format.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

namespace scenekb::bench {

// Resident set size of this process, KB.
inline long RssKb() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::atol(line.c_str() + 6);
  }
  return -1;
}

// Runs each goal (text, module-qualified) once through the C API, as a
// server engine would; returns the mean latency in microseconds and counts
// the goals that succeeded. Exits on a goal that does not parse.
inline double TimeGoals(const std::vector<std::string>& goals, int* hits) {
  predicate_t call = PL_predicate("call", 1, "user");
  double total = 0;
  for (const auto& g : goals) {
    fid_t fid = PL_open_foreign_frame();
    term_t t = PL_new_term_ref();
    if (!PL_chars_to_term(g.c_str(), t)) {
      fmt::print(stderr, "bad goal {}\n", g);
      std::exit(1);
    }
    auto t0 = std::chrono::steady_clock::now();
    qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, call, t);
    if (PL_next_solution(q)) ++*hits;
    PL_cut_query(q);
    total +=
        std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
    PL_discard_foreign_frame(fid);
  }
  return goals.empty() ? 0 : total / static_cast<double>(goals.size());
}

}  // namespace scenekb::bench
