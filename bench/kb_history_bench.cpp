// kb_history_bench: memory and history-query latency after a long history
// (default 100,000 steps, 50 objects; 1 h at 30 Hz is 108,000 steps).
//
// Change model (stated in the output): each step 2 of the 50 objects move
// (new quantised position: 2 facts retracted + 2 asserted), and every 10
// steps one object is moved between the table and a stack (on/on_table/
// clear flip: ~3 facts each way). That is ~4.6 changes per step, ~2.3 new
// history intervals per step.
//
//   kb_history_bench [--steps N] [--queries N]
#include <SWI-Prolog.h>
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "kb_bench_util.h"
#include "scenekb/prolog/knowledge_base.h"

namespace {

using scenekb::perception::A;
using scenekb::perception::F;
using scenekb::perception::Fact;
using scenekb::perception::FactSet;
using scenekb::perception::MakeFact;
using Clock = std::chrono::steady_clock;

constexpr int kObjects = 50;


struct World {
  std::vector<int> moves = std::vector<int>(kObjects, 0);
  std::vector<bool> stacked = std::vector<bool>(kObjects, false);

  void Advance(int64_t step) {
    moves[(step * 2) % kObjects]++;
    moves[(step * 2 + 1) % kObjects]++;
    if (step % 10 == 0) {
      int o = static_cast<int>((step / 10) * 7 % kObjects);
      if (o % 2 == 1) stacked[o] = !stacked[o];  // odd objects stack on o-1
    }
  }
  FactSet Facts() const {
    FactSet s;
    static const char* kColors[] = {"red", "green", "blue", "yellow", "pink"};
    for (int i = 0; i < kObjects; ++i) {
      std::string o = fmt::format("o{}", i);
      s.Add(MakeFact("object", A(o)));
      s.Add(MakeFact("type", A(o), A("block")));
      s.Add(MakeFact("shape", A(o), A(i % 3 ? "prism" : "cylinder")));
      s.Add(MakeFact("color", A(o), A(kColors[i % 5])));
      s.Add(MakeFact("material", A(o), A("wood")));
      s.Add(MakeFact("size", A(o), F(0.05), F(0.05), F(0.05)));
      s.Add(MakeFact("position", A(o), F(0.01 * (moves[i] % 50)), F(0.1 * (i / 10)),
                     F(stacked[i] ? 0.075 : 0.025)));
      s.Add(MakeFact("confidence", A(o), F(0.9)));
      s.Add(MakeFact("known", A(o)));
      if (stacked[i]) {
        s.Add(MakeFact("on", A(o), A(fmt::format("o{}", i - 1))));
        s.Add(MakeFact("stable", A(o)));
        s.Add(MakeFact("stability", A(o), F(1.0)));
      } else {
        s.Add(MakeFact("on_table", A(o)));
      }
      bool covered = i % 2 == 0 && i + 1 < kObjects && stacked[i + 1];
      if (!covered) s.Add(MakeFact("clear", A(o)));
    }
    return s;
  }
};

// Runs `goal_text` in module scene `n` times with a different random T each,
// returning the mean latency in microseconds (C API call, as a server would).
double TimeGoal(const std::string& make, int n, int64_t steps, std::mt19937* rng,
                int* hits) {
  std::uniform_int_distribution<int64_t> pick_t(0, steps);
  std::uniform_int_distribution<int> pick_o(0, kObjects - 1);
  std::vector<std::string> goals;
  for (int k = 0; k < n; ++k) {
    int o = pick_o(*rng);
    int64_t t = pick_t(*rng);
    std::string g = make;
    auto rep = [&](const char* key, const std::string& val) {
      for (size_t p; (p = g.find(key)) != std::string::npos;) g.replace(p, std::strlen(key), val);
    };
    rep("$O", fmt::format("o{}", o));
    rep("$P", fmt::format("o{}", o ^ 1));
    rep("$T", std::to_string(t));
    rep("$X", fmt::format("{}", 0.01 * (t % 50)));
    goals.push_back("scene:(" + g + ")");
  }
  return scenekb::bench::TimeGoals(goals, hits);
}

std::string PrologStat(const char* key) {
  fid_t fid = PL_open_foreign_frame();
  term_t a = PL_new_term_refs(2);
  PL_put_atom_chars(a, key);
  std::string out = "?";
  predicate_t p = PL_predicate("statistics", 2, "system");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, p, a);
  int64_t v;
  if (PL_next_solution(q) && PL_get_int64(a + 1, &v)) out = std::to_string(v);
  PL_cut_query(q);
  PL_discard_foreign_frame(fid);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  int64_t steps = 100000;
  int queries = 20000;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--steps") && i + 1 < argc) steps = std::atoll(argv[++i]);
    else if (!std::strcmp(argv[i], "--queries") && i + 1 < argc) queries = std::atoi(argv[++i]);
  }
  long rss0 = scenekb::bench::RssKb();
  auto kb = scenekb::prolog::KnowledgeBase::Open({});
  if (!kb.ok()) {
    fmt::print(stderr, "{}\n", kb.status().ToString());
    return 1;
  }
  long rss1 = scenekb::bench::RssKb();
  World w;
  double changes = 0;
  auto t0 = Clock::now();
  for (int64_t s = 0; s <= steps; ++s) {
    if (s > 0) w.Advance(s);
    auto r = kb.value()->Commit(s, s / 30.0, w.Facts());
    if (!r.ok()) {
      fmt::print(stderr, "step {}: {}\n", s, r.status().ToString());
      return 1;
    }
    if (s > 0) changes += static_cast<double>(r.value().added.size() + r.value().removed.size());
  }
  double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  long rss2 = scenekb::bench::RssKb();
  fmt::print("kb_history_bench: {} objects, {} facts/step, {} steps, {:.2f} changes/step\n",
             kObjects, w.Facts().size(), steps, changes / steps);
  fmt::print("  change model: 2 objects move per step, 1 stack/unstack every 10 steps\n");
  fmt::print("  build: {:.1f} s ({:.1f} us/step incl. building the FactSet)\n", secs,
             secs * 1e6 / steps);
  fmt::print("  RSS: {:.1f} MB before Open, {:.1f} MB after Open, {:.1f} MB after history "
             "(history + current: {:.1f} MB)\n",
             rss0 / 1024.0, rss1 / 1024.0, rss2 / 1024.0, (rss2 - rss1) / 1024.0);
  fmt::print("  Prolog: clauses {}, codes {}, atoms {}\n", PrologStat("clauses"),
             PrologStat("codes"), PrologStat("atoms"));
  std::mt19937 rng(42);
  int hits = 0;
  struct Q {
    const char* name;
    std::string goal;
    int n;
  };
  std::vector<Q> qs = {
      {"holds_at(on_table(O),T) ground", "holds_at(on_table($O),$T)", queries},
      {"holds_at(position(O,X,..),T) ground", "holds_at(position($O,$X,0.0,0.025),$T)", queries},
      {"holds_at(clear(O),T) ground", "holds_at(clear($O),$T)", queries},
      {"holds(on(O,P),F,T) all intervals", "findall(F-T, holds(on($O,$P),F,T), _)", queries / 4},
      {"holds_at(on(X,Y),T) pattern", "findall(X-Y, holds_at(on(X,Y),$T), _)", 200},
      {"state_at(T, Facts)", "state_at($T, _)", 200},
      {"on(X,Y) current (findall)", "findall(X-Y, on(X,Y), _)", queries},
  };
  for (const auto& q : qs) {
    hits = 0;
    double us = TimeGoal(q.goal, q.n, steps, &rng, &hits);
    fmt::print("  {:<40} {:9.2f} us/query  ({} queries, {} succeeded)\n", q.name, us, q.n, hits);
  }
  return 0;
}
