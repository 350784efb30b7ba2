// kb_commit_bench: time per KnowledgeBase::Commit of a step with 100
// objects (~1,000 facts) when 1 % of the facts change and when all change.
// Whole-process driver; prints its own numbers.
//
//   kb_commit_bench [--steps N] [--journal DIR]
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <string>
#include <vector>

#include "scenekb/prolog/knowledge_base.h"

namespace {

using scenekb::perception::A;
using scenekb::perception::F;
using scenekb::perception::FactSet;
using scenekb::perception::I;
using scenekb::perception::MakeFact;
using Clock = std::chrono::steady_clock;

constexpr int kObjects = 100;

// ~10 facts per object: object, type, shape, color, material, size,
// position, confidence, known, on_table|on, clear. `moved` objects get a new
// position (in cm steps), `version` shifts every value (all change).
FactSet MakeStep(int step, int moved_per_step, bool all_change) {
  FactSet s;
  static const char* kColors[] = {"red", "green", "blue", "yellow"};
  static const char* kShapes[] = {"prism", "cylinder", "sphere"};
  for (int i = 0; i < kObjects; ++i) {
    std::string o = fmt::format("obj_{}", i);
    int v = all_change ? step : 0;
    s.Add(MakeFact("object", A(o)));
    s.Add(MakeFact("type", A(o), A(all_change ? fmt::format("t{}", v % 7) : "block")));
    s.Add(MakeFact("shape", A(o), A(kShapes[(i + v) % 3])));
    s.Add(MakeFact("color", A(o), A(kColors[(i + v) % 4])));
    s.Add(MakeFact("material", A(o), A(v % 2 ? "wood" : "plastic")));
    s.Add(MakeFact("size", A(o), F(0.05 + 0.001 * v), F(0.05), F(0.05)));
    // Object i moves (1 cm) at each step s with s % period == i % period.
    int moves = 0;
    if (moved_per_step > 0) {
      int period = kObjects / moved_per_step;
      int r = i % period;
      moves = step >= r ? (step - r) / period + 1 : 0;
    }
    double x = 0.01 * (i % 10) + 0.01 * (all_change ? step : moves);
    s.Add(MakeFact("position", A(o), F(x), F(0.01 * (i / 10)), F(0.025)));
    s.Add(MakeFact("confidence", A(o), F(all_change ? 0.5 + 0.001 * (step % 400) : 0.9)));
    s.Add(MakeFact("known", A(o)));
    if (i % 2) {
      s.Add(MakeFact("on", A(o), A(fmt::format("obj_{}", i - 1))));
      s.Add(MakeFact("clear", A(o)));
    } else {
      s.Add(MakeFact("on_table", A(o)));
    }
  }
  return s;
}

struct Stats {
  double mean_us, p50_us, p99_us, max_us;
  double changes;
};

Stats Run(scenekb::prolog::KnowledgeBase* kb, int64_t* step, int steps, int moved,
          bool all_change) {
  std::vector<double> us;
  double changes = 0;
  // Pre-build the fact sets so only Commit is timed.
  std::vector<FactSet> sets;
  for (int k = 0; k < steps; ++k) sets.push_back(MakeStep(static_cast<int>(*step) + k + 1, moved, all_change));
  for (int k = 0; k < steps; ++k) {
    ++*step;
    auto t0 = Clock::now();
    auto r = kb->Commit(*step, *step / 30.0, sets[k]);
    auto t1 = Clock::now();
    if (!r.ok()) {
      fmt::print(stderr, "commit failed: {}\n", r.status().ToString());
      std::exit(1);
    }
    changes += static_cast<double>(r.value().added.size() + r.value().removed.size());
    us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
  }
  std::vector<double> sorted = us;
  std::sort(sorted.begin(), sorted.end());
  double sum = 0;
  for (double u : us) sum += u;
  return {sum / us.size(), sorted[sorted.size() / 2], sorted[sorted.size() * 99 / 100],
          sorted.back(), changes / steps};
}

}  // namespace

int main(int argc, char** argv) {
  int steps = 2000;
  std::string journal;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--steps") && i + 1 < argc) steps = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--journal") && i + 1 < argc) journal = argv[++i];
  }
  scenekb::prolog::KnowledgeBase::Options opts;
  opts.journal_dir = journal;
  auto kb = scenekb::prolog::KnowledgeBase::Open(opts);
  if (!kb.ok()) {
    fmt::print(stderr, "{}\n", kb.status().ToString());
    return 1;
  }
  int64_t step = kb.value()->now();
  FactSet first = MakeStep(static_cast<int>(step + 1), 0, false);
  ++step;
  (void)kb.value()->Commit(step, 0.0, first);
  fmt::print("kb_commit_bench: {} objects, {} facts per step{}\n", kObjects, first.size(),
             journal.empty() ? "" : ", journal " + journal + " (fsync every step)");
  auto print = [](const char* name, const Stats& s) {
    fmt::print("  {:<28} changes/step {:7.1f}  mean {:8.1f} us  p50 {:8.1f} us  p99 {:8.1f} us"
               "  max {:8.1f} us  ({:.2f} us/change)\n",
               name, s.changes, s.mean_us, s.p50_us, s.p99_us, s.max_us,
               s.changes > 0 ? s.mean_us / s.changes : 0.0);
  };
  print("no change", Run(kb.value().get(), &step, steps, 0, false));
  print("1% change (5 objects move)", Run(kb.value().get(), &step, steps, 5, false));
  print("10% change (50 move)", Run(kb.value().get(), &step, steps / 4, 50, false));
  print("all change", Run(kb.value().get(), &step, std::max(20, steps / 20), 0, true));
  // The KB keeps growing its history meanwhile; small commits stay flat.
  print("1% change, after history", Run(kb.value().get(), &step, steps, 5, false));
  return 0;
}
