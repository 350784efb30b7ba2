// kb_lifelong_bench: months of history in the SQLite store, bounded RAM,
// restart without replay (issue 17).
//
// Generates the history of a robot watching 50 objects at 30 Hz directly
// into the history store (the same HistoryStore::AppendStep the KB's commit
// uses, many steps per transaction, without waiting: "the equivalent of D
// days"), then opens a KnowledgeBase on it as a restarted daemon would and
// measures: time to open (restart to serving), RSS, ground holds_at/2 and
// state_at/2 over the whole history (answers checked against the
// generator), and the live commit cost. Repeats at each length of --days
// (cumulative), so the scaling is printed.
//
// Change model (like the rendered tabletop, ~15 intervals/s at 30 Hz):
// every 2nd step one object moves (object (t/2) mod 50; its position
// interval closes and a new one opens: 0.5 intervals/step), and every 3000
// steps one odd object is stacked on / unstacked from its even neighbour
// (on/on_table/clear/stable flip).
//
//   kb_lifelong_bench [--days 0.1,1,3] [--dir DIR] [--keep] [--queries N]
//                     [--window STEPS] [--fsync-every N] [--postgres URL]
//
// --postgres URL: the store is that (empty) PostgreSQL database, as robot
// `bench` (scenekbd --history URL --robot bench), instead of DIR's SQLite.
#include <SWI-Prolog.h>
#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "history_store.h"
#include "kb_bench_util.h"
#include "scenekb/prolog/knowledge_base.h"

namespace {

namespace fs = std::filesystem;
using scenekb::perception::A;
using scenekb::perception::F;
using scenekb::perception::Fact;
using scenekb::perception::FactSet;
using scenekb::perception::MakeFact;
using scenekb::prolog::HistoryStore;
using Clock = std::chrono::steady_clock;

constexpr int kObjects = 50;
constexpr double kRate = 30.0;
constexpr int64_t kStackEvery = 3000;

// CPU time of this process: on a machine shared with other work the wall
// times below stretch with the load, the CPU times much less.
double CpuUs() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e6 + static_cast<double>(ts.tv_nsec) / 1e3;
}


// The generator's ground truth, a pure function of the step.
int64_t Moves(int o, int64_t t) {  // moves of object o at steps 2k <= t with k % 50 == o
  int64_t k = t / 2;
  return k >= o ? (k - o) / kObjects + 1 : 0;
}
bool Stacked(int o, int64_t t) {  // odd o is on o-1 during odd flips of its turn
  if (o % 2 == 0) return false;
  int64_t flips = t / kStackEvery;  // flip f toggles object (f * 7) % 50 when odd
  int64_t n = 0;
  for (int64_t f = 1; f <= flips; ++f) {
    if ((f * 7) % kObjects == o) ++n;
  }
  return n % 2 == 1;
}
Fact Position(int o, int64_t m, bool stacked) {
  return MakeFact("position", A(fmt::format("o{}", o)), F(0.01 * static_cast<double>(m % 40)),
                  F(0.1 * (o / 10) + 0.02 * static_cast<double>((m / 40) % 20)),
                  F(stacked ? 0.075 : 0.025));
}

struct World {
  std::vector<int64_t> moves = std::vector<int64_t>(kObjects, 0);
  std::vector<bool> stacked = std::vector<bool>(kObjects, false);
  void Advance(int64_t t) {
    if (t % 2 == 0) moves[(t / 2) % kObjects]++;
    if (t > 0 && t % kStackEvery == 0) {
      int o = static_cast<int>((t / kStackEvery) * 7 % kObjects);
      if (o % 2 == 1) stacked[o] = !stacked[o];
    }
  }
  // The objects whose facts step t changes (before Advance(t)).
  std::vector<int> Affected(int64_t t) const {
    std::vector<int> out;
    if (t % 2 == 0) out.push_back(static_cast<int>((t / 2) % kObjects));
    if (t > 0 && t % kStackEvery == 0) {
      int o = static_cast<int>((t / kStackEvery) * 7 % kObjects);
      if (o % 2 == 1) {
        out.push_back(o);
        out.push_back(o - 1);
      }
    }
    return out;
  }
  FactSet ObjectFacts(int i) const {
    FactSet s;
    static const char* kColors[] = {"red", "green", "blue", "yellow", "pink"};
    std::string o = fmt::format("o{}", i);
    s.Add(MakeFact("object", A(o)));
    s.Add(MakeFact("type", A(o), A("block")));
    s.Add(MakeFact("shape", A(o), A(i % 3 ? "prism" : "cylinder")));
    s.Add(MakeFact("color", A(o), A(kColors[i % 5])));
    s.Add(MakeFact("material", A(o), A("wood")));
    s.Add(MakeFact("size", A(o), F(0.05), F(0.05), F(0.05)));
    s.Add(Position(i, moves[i], stacked[i]));
    s.Add(MakeFact("confidence", A(o), F(0.9)));
    s.Add(MakeFact("known", A(o)));
    if (stacked[i]) {
      s.Add(MakeFact("on", A(o), A(fmt::format("o{}", i - 1))));
      s.Add(MakeFact("stable", A(o)));
    } else {
      s.Add(MakeFact("on_table", A(o)));
    }
    bool covered = i % 2 == 0 && i + 1 < kObjects && stacked[i + 1];
    if (!covered) s.Add(MakeFact("clear", A(o)));
    return s;
  }
  FactSet Facts() const {
    FactSet s;
    for (int i = 0; i < kObjects; ++i) {
      for (const Fact& f : ObjectFacts(i)) s.Add(f);
    }
    return s;
  }
  // Advances to step t, updating *cur and returning its diff (O(changes)).
  void Step(int64_t t, FactSet* cur, std::vector<Fact>* added, std::vector<Fact>* removed) {
    if (cur->empty()) {  // the first step: everything is new
      Advance(t);
      FactSet all = Facts();
      FactSet::Diff(*cur, all, added, removed);
      *cur = std::move(all);
      return;
    }
    std::vector<int> aff = Affected(t);
    std::sort(aff.begin(), aff.end());
    aff.erase(std::unique(aff.begin(), aff.end()), aff.end());
    std::vector<FactSet> before;
    for (int i : aff) before.push_back(ObjectFacts(i));
    Advance(t);
    for (size_t k = 0; k < aff.size(); ++k) {
      FactSet::Diff(before[k], ObjectFacts(aff[k]), added, removed);
    }
    std::sort(added->begin(), added->end());
    std::sort(removed->begin(), removed->end());
    for (const Fact& f : *removed) cur->Remove(f);
    for (const Fact& f : *added) cur->Add(f);
  }
};

std::string CheckpointText(const FactSet& s) {
  std::string t = "[";
  for (const Fact& f : s) {
    if (t.size() > 1) t += ',';
    t += scenekb::prolog::FactText(f);
  }
  return t + "]";
}

// Runs each goal once (C API call, as a server engine would), returning the
// mean latency in microseconds and counting successes.
double TimeGoals(const std::vector<std::string>& goals, int* hits, double* cpu_us) {
  std::vector<std::string> qualified;
  for (const auto& g : goals) qualified.push_back("scene:(" + g + ")");
  double cpu0 = CpuUs();
  double us = scenekb::bench::TimeGoals(qualified, hits);
  *cpu_us = (CpuUs() - cpu0) / static_cast<double>(goals.size());
  return us;
}

uintmax_t DirBytes(const fs::path& d) {
  uintmax_t n = 0;
  for (const auto& e : fs::directory_iterator(d)) n += e.file_size();
  return n;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<double> days = {0.1, 1, 3};
  std::string dir = fmt::format("/tmp/kb_lifelong_bench_{}", ::getpid());
  bool keep = false;
  int queries = 2000;
  int64_t window = 36000;
  int fsync_every = 30;
  std::string postgres;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--days") && i + 1 < argc) {
      days.clear();
      std::stringstream ss(argv[++i]);
      for (std::string d; std::getline(ss, d, ',');) days.push_back(std::stod(d));
    } else if (!std::strcmp(argv[i], "--dir") && i + 1 < argc) {
      dir = argv[++i];
    } else if (!std::strcmp(argv[i], "--keep")) {
      keep = true;
    } else if (!std::strcmp(argv[i], "--queries") && i + 1 < argc) {
      queries = std::atoi(argv[++i]);
    } else if (!std::strcmp(argv[i], "--fsync-every") && i + 1 < argc) {
      fsync_every = std::atoi(argv[++i]);
    } else if (!std::strcmp(argv[i], "--window") && i + 1 < argc) {
      window = std::atoll(argv[++i]);
    } else if (!std::strcmp(argv[i], "--postgres") && i + 1 < argc) {
      postgres = argv[++i];
    } else {
      fmt::print(stderr,
                 "usage: kb_lifelong_bench [--days 0.1,1,3] [--dir DIR] [--keep] "
                 "[--queries N] [--window STEPS] [--fsync-every N] [--postgres URL]\n");
      return 2;
    }
  }
  fs::remove_all(dir);
  fmt::print(
      "kb_lifelong_bench: {} objects at {} Hz, ~{:.1f} intervals/s; store {}; window {} "
      "steps\n",
      kObjects, kRate, kRate * (0.5 + 8.0 / kStackEvery), postgres.empty() ? dir : postgres,
      window);
  World w;
  FactSet prev;
  std::map<Fact, int64_t> open_ids;
  int64_t next = 0;  // next step to generate
  int64_t last_cp = -1;
  double gen_secs = 0;
  long rss_start = scenekb::bench::RssKb();
  for (double d : days) {
    int64_t target = static_cast<int64_t>(d * 86400 * kRate);
    // ---- generate (bulk) -------------------------------------------------
    {
      std::string warning;
      auto store = HistoryStore::Open({dir, 1000000, false, postgres, "bench"}, &warning);
      if (!store.ok()) {
        fmt::print(stderr, "{}\n", store.status().ToString());
        return 1;
      }
      auto t0 = Clock::now();
      while (next < target) {
        if (!store.value()->BeginBatch().ok()) return 1;
        for (int k = 0; k < 200000 && next < target; ++k, ++next) {
          std::vector<Fact> added, removed;
          w.Step(next, &prev, &added, &removed);
          bool cp = last_cp < 0 || next - last_cp >= HistoryStore::kCheckpointEvery;
          auto st =
              store.value()->AppendStep(next, next - 1, static_cast<double>(next) / kRate, added,
                                        removed, cp ? CheckpointText(prev) : "", &open_ids);
          if (!st.ok()) {
            fmt::print(stderr, "step {}: {}\n", next, st.ToString());
            return 1;
          }
          if (cp) last_cp = next;
        }
        if (!store.value()->EndBatch().ok()) return 1;
      }
      gen_secs += std::chrono::duration<double>(Clock::now() - t0).count();
    }
    int64_t last = next - 1;
    std::fflush(stdout);
    fmt::print("\n{} days = {} steps ({:.1f} h): generated in {:.0f} s total; store {:.2f} GB\n", d,
               next, static_cast<double>(next) / kRate / 3600, gen_secs,
               postgres.empty() ? static_cast<double>(DirBytes(dir)) / 1e9 : 0.0);
    // ---- restart: open a KB on it --------------------------------------------
    scenekb::prolog::KnowledgeBase::Options o;
    o.journal_dir = postgres.empty() ? dir : "";
    o.history_location = postgres;
    o.robot = "bench";
    o.fsync_every_steps = fsync_every;
    o.history_window_steps = window;
    long rss0 = scenekb::bench::RssKb();
    auto t0 = Clock::now();
    double cpu0 = CpuUs();
    auto kb = scenekb::prolog::KnowledgeBase::Open(o);
    double open_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    double open_cpu_ms = (CpuUs() - cpu0) / 1e3;
    if (!kb.ok()) {
      fmt::print(stderr, "{}\n", kb.status().ToString());
      return 1;
    }
    long rss1 = scenekb::bench::RssKb();
    bool same = kb.value()->now() == last && kb.value()->current() == prev;
    fmt::print(
        "  restart (KnowledgeBase::Open): {:.0f} ms ({:.0f} ms CPU); now {}, current beliefs {} "
        "({})\n",
        open_ms, open_cpu_ms, kb.value()->now(), kb.value()->current().size(),
        same ? "= generator" : "DIFFER from the generator");
    // ---- queries over the whole history -------------------------------------
    std::mt19937_64 rng(7);
    std::uniform_int_distribution<int64_t> pick_t(0, last);
    std::uniform_int_distribution<int> pick_o(0, kObjects - 1);
    std::vector<std::string> ground, ground_old, states, states_old;
    int64_t old_limit = std::max<int64_t>(0, last - window - 1);
    std::uniform_int_distribution<int64_t> pick_old(0, old_limit);
    for (int k = 0; k < queries; ++k) {
      for (bool old : {false, true}) {
        int o = pick_o(rng);
        int64_t t = old ? pick_old(rng) : pick_t(rng);
        Fact p = Position(o, Moves(o, t), Stacked(o, t));
        (old ? ground_old : ground)
            .push_back(fmt::format("holds_at({},{})", scenekb::prolog::FactText(p), t));
        if (k < queries / 10) {
          (old ? states_old : states)
              .push_back(fmt::format("state_at({},S), aggregate_all(count, "
                                     "member(position(_,_,_,_),S), {})",
                                     t, kObjects));
        }
      }
    }
    auto report = [](const char* what, const std::vector<std::string>& goals) {
      int hits = 0;
      double cpu = 0;
      double us = TimeGoals(goals, &hits, &cpu);
      fmt::print("  {:<44} {:9.1f} us ({:.1f} us CPU)  ({} of {} right)\n", what, us, cpu, hits,
                 goals.size());
    };
    report("holds_at(position(O,X,Y,Z),T) ground, any T", ground);
    report("  ... T older than the window (store)", ground_old);
    report("state_at(T,S) any T", states);
    report("  ... T older than the window (store)", states_old);
    // ---- live commits (the daemon's path, fsync every 30 steps) --------------
    {
      double commit_us = 0;
      int n = 3000;
      for (int k = 0; k < n; ++k) {
        std::vector<Fact> added, removed;
        w.Step(next + k, &prev, &added, &removed);
        auto c0 = Clock::now();
        auto r = kb.value()->Commit(next + k, static_cast<double>(next + k) / kRate, prev);
        commit_us += std::chrono::duration<double, std::micro>(Clock::now() - c0).count();
        if (!r.ok()) {
          fmt::print(stderr, "commit: {}\n", r.status().ToString());
          return 1;
        }
      }
      fmt::print("  live KnowledgeBase::Commit (Prolog + store, fsync every {}): {:.0f} us/step\n",
                 fsync_every, commit_us / n);
      next += n;
    }
    long rss2 = scenekb::bench::RssKb();
    fmt::print(
        "  RSS: {:.0f} MB at start, {:.0f} MB before Open, {:.0f} MB after Open, {:.0f} MB "
        "after the queries and commits\n",
        rss_start / 1024.0, rss0 / 1024.0, rss1 / 1024.0, rss2 / 1024.0);
    kb = scenekb::Status::Internal("closed");
    // The generator continues from the store's own open intervals.
    std::string warning;
    auto store = HistoryStore::Open({dir, 1000000, false, postgres, "bench"}, &warning);
    HistoryStore::Resume r;
    if (!store.ok() || !store.value()->Load(next, &r).ok()) return 1;
    open_ids.clear();
    for (const auto& oi : r.open) {
      for (const Fact& f : prev) {
        if (scenekb::prolog::FactText(f) == oi.fact) open_ids[f] = oi.id;
      }
    }
    last_cp = r.last_checkpoint;
  }
  if (!keep) fs::remove_all(dir);
  return 0;
}
