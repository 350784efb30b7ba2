// Persistence: the SQLite history store (restart without replay, the
// in-memory window and the store answering the same), migration of old
// journals (truncated, corrupt), and stores that are damaged or not ours.
#include "history_store.h"  // prolog/src: FactText

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include "journal.h"  // prolog/src: to write old journals
#include "prolog/prolog_test_util.h"
#include "scenekb/prolog/knowledge_base.h"
#include "scenekb/prolog/runtime.h"

namespace scenekb::prolog {
namespace {

namespace fs = std::filesystem;
using perception::A;
using perception::F;
using perception::FactSet;
using perception::MakeFact;
using testing::Holds;
using testing::One;
using testing::Query;
using Strings = std::vector<std::string>;

class HistoryStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("scenekb_history_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  KnowledgeBase::Options Opts(const fs::path& dir) {
    KnowledgeBase::Options o;
    o.journal_dir = dir.string();
    return o;
  }
  static FactSet StepFacts(int64_t s) {
    FactSet f;
    f.Add(MakeFact("object", A("a")));
    f.Add(MakeFact("object", A("b")));
    if (s % 3 == 0) {
      f.Add(MakeFact("on", A("a"), A("b")));
    } else {
      f.Add(MakeFact("on_table", A("a")));
    }
    f.Add(MakeFact("position", A("a"), F(0.01 * s), F(0.5), F(-0.25)));
    return f;
  }
  // Writes an old-format journal of steps 1..n (and one execution record
  // after step 3), returning its size after each step.
  std::vector<uintmax_t> WriteJournal(int n) {
    std::vector<uintmax_t> sizes;
    auto j = Journal::Open(dir_.string(), 1);
    EXPECT_TRUE(j.ok()) << j.status().ToString();
    if (!j.ok()) return sizes;
    std::string none;
    EXPECT_TRUE(j.value()
                    ->Replay([](const JournalRecord&) { return Status::Ok(); }, false, &none)
                    .ok());  // writes the header
    sizes.push_back(fs::file_size(journal()));
    FactSet prev;
    for (int s = 1; s <= n; ++s) {
      std::vector<perception::Fact> added, removed;
      FactSet::Diff(prev, StepFacts(s), &added, &removed);
      prev = StepFacts(s);
      EXPECT_TRUE(j.value()->AppendStep(s, s * 0.5, added, removed).ok());
      if (s == 3) {
        EXPECT_TRUE(j.value()->AppendExecuted("executed(stack(a,b),3,failure)").ok());
      }
      sizes.push_back(fs::file_size(journal()));
    }
    return sizes;
  }
  fs::path db() const { return dir_ / "scenekb.db"; }
  fs::path journal() const { return dir_ / "scenekb.journal"; }

  fs::path dir_;
};

TEST_F(HistoryStoreTest, RestartRestoresHistoryStampsAndExecutions) {
  {
    auto kb = KnowledgeBase::Open(Opts(dir_));
    ASSERT_TRUE(kb.ok()) << kb.status().ToString();
    for (int s = 1; s <= 6; ++s) ASSERT_TRUE(kb.value()->Commit(s, s * 0.5, StepFacts(s)).ok());
    EXPECT_EQ(Query("R", "R = ok, record_executed(stack(a,b), 3, failure)"), (Strings{"ok"}));
    EXPECT_EQ(Query("R", "R = ok, record_executed(pick('Odd atom',_X), _, success)"),
              (Strings{"ok"}));
  }
  EXPECT_TRUE(fs::exists(db()));
  EXPECT_FALSE(fs::exists(journal()));
  auto kb = KnowledgeBase::Open(Opts(dir_));
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  EXPECT_EQ(kb.value()->now(), 6);
  EXPECT_EQ(kb.value()->current(), StepFacts(6));
  EXPECT_EQ(One("N", "now(N)"), "6");
  EXPECT_EQ(One("S", "stamp(4,S)"), "2.0");
  EXPECT_EQ(Query("F-T", "holds(on(a,b),F,T)"), (Strings{"6-now", "3-3"}));
  EXPECT_EQ(Query("F-T", "holds(on_table(a),F,T)"), (Strings{"1-2", "4-5"}));
  EXPECT_TRUE(Holds("holds_at(position(a,0.03,0.5,-0.25),3)"));
  EXPECT_EQ(Query("A-T-O", "executed(A,T,O), ground(A)"), (Strings{"stack(a,b)-3-failure"}));
  EXPECT_EQ(Query("T-O", "executed(pick('Odd atom',V),T,O), var(V)"), (Strings{"6-success"}));
  // And it continues: the next step goes to the same store.
  ASSERT_TRUE(kb.value()->Commit(7, 3.5, StepFacts(7)).ok());
  kb = Status::Internal("closed");
  auto again = KnowledgeBase::Open(Opts(dir_));
  ASSERT_TRUE(again.ok()) << again.status().ToString();
  EXPECT_EQ(again.value()->now(), 7);
  EXPECT_EQ(Query("F-T", "holds(on(a,b),F,T)"), (Strings{"3-3", "6-6"}));
}

// executed/3 beyond memory: after a restart with a window of 5 steps only
// the records after the last one of a step =< the boundary are in memory;
// the store answers the older ones, first, so every query sees all records
// in the order they were recorded.
TEST_F(HistoryStoreTest, OldExecutionsAreAnsweredFromTheStoreAfterARestart) {
  KnowledgeBase::Options o = Opts(dir_);
  o.history_window_steps = 5;
  {
    auto kb = KnowledgeBase::Open(o);
    ASSERT_TRUE(kb.ok()) << kb.status().ToString();
    for (int s = 1; s <= 30; ++s) {
      ASSERT_TRUE(kb.value()->Commit(s, s * 0.5, StepFacts(s)).ok());
      if (s == 3 || s == 10 || s == 28) {
        EXPECT_EQ(Query("R", fmt::format("R = ok, record_executed(act({}), {}, {})", s, s,
                                         s == 10 ? "success" : "failure")),
                  (Strings{"ok"}));
      }
    }
  }
  auto kb = KnowledgeBase::Open(o);
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  const Strings all = {"act(3)-3-failure", "act(10)-10-success", "act(28)-28-failure"};
  EXPECT_EQ(Query("A-T-O", "executed(A,T,O)"), all);
  EXPECT_EQ(Query("A", "executed(A,10,_)"), (Strings{"act(10)"}));
  EXPECT_EQ(Query("T", "executed(act(3),T,failure)"), (Strings{"3"}));
  // Memory holds only the record after the boundary (step 25).
  EXPECT_EQ(Query("A", "scene:hist_executed(A,_,_)"), (Strings{"act(28)"}));
  // A new record joins them, in order, and all survive the next restart.
  EXPECT_EQ(Query("R", "R = ok, record_executed(act(31), 31, success)"), (Strings{"ok"}));
  kb = Status::Internal("closed");
  auto again = KnowledgeBase::Open(o);
  ASSERT_TRUE(again.ok()) << again.status().ToString();
  Strings more = all;
  more.push_back("act(31)-31-success");
  EXPECT_EQ(Query("A-T-O", "executed(A,T,O)"), more);
}

TEST_F(HistoryStoreTest, AJournalIsMigratedOnceAndKept) {
  auto sizes = WriteJournal(6);
  ASSERT_EQ(sizes.size(), 7u);
  {
    auto kb = KnowledgeBase::Open(Opts(dir_));
    ASSERT_TRUE(kb.ok()) << kb.status().ToString();
    EXPECT_NE(kb.value()->journal_warning().find("migrated 6 steps"), std::string::npos)
        << kb.value()->journal_warning();
    EXPECT_EQ(kb.value()->now(), 6);
  }
  EXPECT_FALSE(fs::exists(journal()));
  EXPECT_EQ(fs::file_size(journal().string() + ".migrated"), sizes.back());
  auto kb = KnowledgeBase::Open(Opts(dir_));  // from the store now
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  EXPECT_EQ(kb.value()->journal_warning(), "");
  EXPECT_EQ(kb.value()->current(), StepFacts(6));
  EXPECT_EQ(Query("F-T", "holds(on(a,b),F,T)"), (Strings{"6-now", "3-3"}));
  EXPECT_EQ(One("S", "stamp(4,S)"), "2.0");
  EXPECT_EQ(Query("A-T-O", "executed(A,T,O)"), (Strings{"stack(a,b)-3-failure"}));
}

TEST_F(HistoryStoreTest, TruncatedJournalMigratesUpToLastWholeStepAndSaysSo) {
  auto sizes = WriteJournal(5);
  ASSERT_EQ(sizes.size(), 6u);
  std::string original;
  {
    std::ifstream in(journal(), std::ios::binary);
    original.assign(std::istreambuf_iterator<char>(in), {});
  }
  for (uintmax_t cut : {sizes[5] - 1, sizes[4] + 3, sizes[2] + 9, sizes[1]}) {
    fs::path d = dir_ / ("cut_" + std::to_string(cut));
    fs::create_directories(d);
    {
      std::ofstream out(d / "scenekb.journal", std::ios::binary);
      out.write(original.data(), static_cast<std::streamsize>(cut));
    }
    int64_t expected = -1;
    for (size_t s = 1; s < sizes.size(); ++s) {
      if (sizes[s] <= cut) expected = static_cast<int64_t>(s);
    }
    auto kb = KnowledgeBase::Open(Opts(d));
    ASSERT_TRUE(kb.ok()) << "cut at " << cut << ": " << kb.status().ToString();
    EXPECT_EQ(kb.value()->now(), expected) << "cut at " << cut;
    EXPECT_EQ(kb.value()->current(), StepFacts(expected));
    const std::string& w = kb.value()->journal_warning();
    if (cut != sizes[expected]) {
      EXPECT_NE(w.find(fmt::format("partial last record of {} bytes at byte {}",
                                   cut - sizes[expected], sizes[expected])),
                std::string::npos)
          << w;
    }
    ASSERT_TRUE(kb.value()->Commit(expected + 1, 99.0, StepFacts(expected + 1)).ok());
    kb = Status::Internal("closed");
    auto again = KnowledgeBase::Open(Opts(d));
    ASSERT_TRUE(again.ok()) << again.status().ToString();
    EXPECT_EQ(again.value()->now(), expected + 1) << "cut at " << cut;
  }
}

TEST_F(HistoryStoreTest, CorruptJournalIsRefusedUntouchedUnlessRecovering) {
  auto sizes = WriteJournal(5);
  ASSERT_EQ(sizes.size(), 6u);
  {
    std::fstream f(journal(), std::ios::in | std::ios::out | std::ios::binary);
    char c = 0;
    f.seekg(static_cast<std::streamoff>(sizes[2] + 12));
    f.get(c);
    f.seekp(static_cast<std::streamoff>(sizes[2] + 12));
    f.put(static_cast<char>(c ^ 0x5A));
  }
  auto size_before = fs::file_size(journal());
  {
    auto kb = KnowledgeBase::Open(Opts(dir_));
    ASSERT_FALSE(kb.ok());
    EXPECT_EQ(kb.status().code(), Status::Code::kCorrupt);
    EXPECT_NE(kb.status().message().find("byte " + std::to_string(sizes[2])), std::string::npos)
        << kb.status().message();
    EXPECT_NE(kb.status().message().find("after step 2"), std::string::npos)
        << kb.status().message();
  }
  EXPECT_EQ(fs::file_size(journal()), size_before);  // untouched, and migrated again next time
  auto opts = Opts(dir_);
  opts.recover_corrupt_journal = true;
  auto kb = KnowledgeBase::Open(opts);
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  EXPECT_EQ(kb.value()->now(), 2);
  EXPECT_EQ(kb.value()->current(), StepFacts(2));
  EXPECT_NE(kb.value()->journal_warning().find("moved to"), std::string::npos);
  EXPECT_TRUE(fs::exists(journal().string() + ".corrupt-" + std::to_string(sizes[2])));
  EXPECT_TRUE(fs::exists(journal().string() + ".migrated"));
}

TEST_F(HistoryStoreTest, NotAJournal) {
  fs::create_directories(dir_);
  {
    std::ofstream out(journal());
    out << "hello world, this is not a journal\n";
  }
  auto kb = KnowledgeBase::Open(Opts(dir_));
  ASSERT_FALSE(kb.ok());
  EXPECT_EQ(kb.status().code(), Status::Code::kCorrupt);
  EXPECT_TRUE(fs::exists(journal()));
}

std::string FileBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

TEST_F(HistoryStoreTest, AnotherDatabaseIsRefusedAndLeftUntouched) {
  fs::create_directories(dir_);
  sqlite3* other = nullptr;
  ASSERT_EQ(sqlite3_open(db().c_str(), &other), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(other,
                         "CREATE TABLE accounts(id INTEGER, name TEXT);"
                         "INSERT INTO accounts VALUES(1, 'x');",
                         nullptr, nullptr, nullptr),
            SQLITE_OK);
  sqlite3_close(other);
  std::string before = FileBytes(db());
  for (bool recover : {false, true}) {
    auto opts = Opts(dir_);
    opts.recover_corrupt_journal = recover;
    auto kb = KnowledgeBase::Open(opts);
    ASSERT_FALSE(kb.ok());
    EXPECT_EQ(kb.status().code(), Status::Code::kCorrupt);
    EXPECT_NE(kb.status().message().find(db().string()), std::string::npos)
        << kb.status().message();
    EXPECT_NE(kb.status().message().find("not a scenekb history"), std::string::npos);
    EXPECT_EQ(FileBytes(db()), before);
    EXPECT_FALSE(fs::exists(db().string() + "-wal"));
  }
}

TEST_F(HistoryStoreTest, ADamagedDatabaseIsRefusedOrMovedAsideOnRequest) {
  {
    auto kb = KnowledgeBase::Open(Opts(dir_));
    ASSERT_TRUE(kb.ok()) << kb.status().ToString();
    for (int s = 1; s <= 3; ++s) ASSERT_TRUE(kb.value()->Commit(s, s * 0.5, StepFacts(s)).ok());
  }
  // Damage the header (as a bad disk or a stray write would).
  {
    std::fstream f(db(), std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(0);
    f.write("garbage garbage!", 16);
  }
  std::string before = FileBytes(db());
  {
    auto kb = KnowledgeBase::Open(Opts(dir_));
    ASSERT_FALSE(kb.ok());
    EXPECT_EQ(kb.status().code(), Status::Code::kCorrupt);
    EXPECT_NE(kb.status().message().find(db().string()), std::string::npos)
        << kb.status().message();
    EXPECT_NE(kb.status().message().find("--recover-history"), std::string::npos);
  }
  EXPECT_EQ(FileBytes(db()), before);
  auto opts = Opts(dir_);
  opts.recover_corrupt_journal = true;
  auto kb = KnowledgeBase::Open(opts);
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  EXPECT_EQ(kb.value()->now(), -1);
  EXPECT_NE(kb.value()->journal_warning().find("moved to"), std::string::npos);
  bool aside = false;
  for (const auto& e : fs::directory_iterator(dir_)) {
    if (e.path().filename().string().rfind("scenekb.db.corrupt-", 0) == 0 &&
        e.path().extension() != ".db-wal") {
      aside = aside || FileBytes(e.path()) == before;
    }
  }
  EXPECT_TRUE(aside);
}

// The in-memory window and the store give the same answers as a KB that
// keeps everything in memory (today's behaviour), over random step
// sequences, before and after a restart.
class WindowProperty : public HistoryStoreTest {
 protected:
  struct StepSpec {
    int64_t step;
    FactSet facts;
  };
  static std::vector<StepSpec> RandomSteps(uint32_t seed, int n) {
    std::mt19937 rng(seed);
    std::vector<StepSpec> out;
    int64_t step = 0;
    const char* objs[] = {"a", "b", "c", "d"};
    std::vector<int> pos(4, 0), support(4, -1);
    for (int i = 0; i < n; ++i) {
      step += 1 + static_cast<int>(rng() % 3);  // gaps: uncommitted steps in between
      int o = static_cast<int>(rng() % 4);
      if (rng() % 4 == 0) pos[o] = static_cast<int>(rng() % 5);
      if (rng() % 9 == 0) {
        int s = static_cast<int>(rng() % 5) - 1;  // -1: the table
        support[o] = (s == o) ? -1 : s;
      }
      FactSet f;
      for (int k = 0; k < 4; ++k) {
        f.Add(MakeFact("object", A(objs[k])));
        f.Add(MakeFact("position", A(objs[k]), F(0.1 * pos[k]), F(0.5), F(k == 2 ? 1.0 : 0.25)));
        if (support[k] < 0) {
          f.Add(MakeFact("on_table", A(objs[k])));
        } else {
          f.Add(MakeFact("on", A(objs[k]), A(objs[support[k]])));
        }
        if (std::find(support.begin(), support.end(), k) == support.end()) {
          f.Add(MakeFact("clear", A(objs[k])));
        }
      }
      out.push_back({step, std::move(f)});
    }
    return out;
  }
  // The answers to a fixed battery of history queries, as text.
  static std::vector<std::string> Answers(int64_t last, uint32_t seed) {
    std::vector<std::string> out;
    auto add = [&](const std::string& tmpl, const std::string& goal) {
      out.push_back(goal + " => ");
      for (const auto& a : Query(tmpl, goal)) out.back() += a + " ";
    };
    add("F/A/B", "holds(F,A,B)");
    add("X/A/B", "holds(on(a,X),A,B)");
    add("X/A/B", "holds(clear(X),A,B)");
    add("P/A/B", "holds(position(b,P,_,_),A,B)");
    add("A/B", "holds(on_table(c),A,B)");
    add("A/B", "holds(position(d,0.2,0.5,0.25),A,B)");
    add("T/S", "stamp(T,S)");
    add("S", "stamp(7,S)");
    add("A-T-O", "executed(A,T,O)");
    std::mt19937 rng(seed * 7 + 1);
    for (int i = 0; i < 150; ++i) {
      int64_t t = static_cast<int64_t>(rng() % static_cast<uint32_t>(last + 3)) - 1;
      std::string ts = std::to_string(t);
      add("F", "state_at(" + ts + ",F)");
      add("x", "holds_at(on(a,b)," + ts + ")");
      add("x", "holds_at(position(b,0.1,0.5,0.25)," + ts + ")");
      add("x", "holds_at(clear(c)," + ts + ")");
      add("X-Y", "holds_at(on(X,Y)," + ts + ")");
      add("S", "stamp(" + ts + ",S)");
    }
    return out;
  }
};

TEST_F(WindowProperty, AnswersAreTheSameAcrossTheMemoryStoreBoundary) {
  for (uint32_t seed : {1u, 2u, 3u}) {
    auto steps = RandomSteps(seed, 2600);  // > 2 checkpoints: the window moves twice
    int64_t last = steps.back().step;
    auto run = [&](KnowledgeBase::Options o) {
      auto kb = KnowledgeBase::Open(o);
      EXPECT_TRUE(kb.ok()) << kb.status().ToString();
      for (const auto& s : steps) {
        auto r = kb.value()->Commit(s.step, static_cast<double>(s.step) * 0.25, s.facts);
        EXPECT_TRUE(r.ok()) << r.status().ToString();
        if (s.step == steps[40].step) {
          EXPECT_TRUE(Holds("record_executed(pick(a), _, success)"));
        }
      }
      return Answers(last, seed);
    };
    KnowledgeBase::Options in_memory;  // today's KB: everything in Prolog
    auto expected = run(in_memory);
    fs::path d = dir_ / std::to_string(seed);
    auto stored = Opts(d);
    stored.fsync_every_steps = 1000;
    stored.history_window_steps = 700;
    auto got = run(stored);
    ASSERT_EQ(got.size(), expected.size());
    for (size_t i = 0; i < got.size(); ++i) EXPECT_EQ(got[i], expected[i]) << "seed " << seed;
    // The window moved: the store answered the older part.
    EXPECT_GT(std::stoll(One("B", "hist_boundary(B)")), 1000) << "seed " << seed;
    // After a restart: the window is now - 700 (not at a checkpoint).
    auto kb = KnowledgeBase::Open(stored);
    ASSERT_TRUE(kb.ok()) << kb.status().ToString();
    EXPECT_EQ(kb.value()->now(), last);
    int64_t memory_stamps = std::stoll(One("N", "aggregate_all(count, hist_stamp(_,_), N)"));
    EXPECT_LT(memory_stamps, 701);
    auto after = Answers(last, seed);
    for (size_t i = 0; i < after.size(); ++i) EXPECT_EQ(after[i], expected[i]) << "seed " << seed;
  }
}

// Readers on their own engines (their own read connections) query old and
// recent history while the window moves under commits: every answer is the
// generator's.
TEST_F(WindowProperty, ConcurrentReadersSeeTheSameHistoryWhileTheWindowMoves) {
  auto steps = RandomSteps(11, 4000);
  auto o = Opts(dir_);
  o.fsync_every_steps = 1000;
  o.history_window_steps = 200;
  auto kb = KnowledgeBase::Open(o);
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  std::atomic<int64_t> committed{-1};
  std::atomic<bool> stop{false};
  std::atomic<int> wrong{0}, reads{0}, errors{0};
  std::vector<std::thread> readers;
  // The state of step i as state_at/2 prints it: the committed facts in
  // standard order (msort), computed before any commit.
  std::vector<std::string> expected(steps.size());
  for (size_t i = 0; i < steps.size(); ++i) {
    std::string list = "[";
    for (const auto& f : steps[i].facts) list += (list.size() > 1 ? "," : "") + FactText(f);
    expected[i] = One("S", "msort(" + list + "], S)");
  }
  for (int r = 0; r < 3; ++r) {
    readers.emplace_back([&, r] {
      ThreadEngine engine;
      if (!engine.ok()) {
        ++errors;
        return;
      }
      std::mt19937 rng(static_cast<uint32_t>(r + 1));
      while (!stop) {
        int64_t c = committed.load();
        if (c < 1) continue;
        size_t i = rng() % static_cast<uint32_t>(c);
        auto ans = Query("S", "state_at(" + std::to_string(steps[i].step) + ", S)");
        if (ans.size() != 1) {
          if (errors++ < 3)
            std::fprintf(stderr, "%zu answers: %s\n", ans.size(),
                         ans.empty() ? "" : ans[0].c_str());
          continue;
        }
        if (ans[0] != expected[i] && wrong++ < 3) {
          std::fprintf(stderr, "step %ld: %s != %s\n", static_cast<long>(steps[i].step),
                       ans[0].c_str(), expected[i].c_str());
        }
        ++reads;
      }
    });
  }
  for (size_t i = 0; i < steps.size(); ++i) {
    ASSERT_TRUE(kb.value()->Commit(steps[i].step, 1.0, steps[i].facts).ok());
    committed = static_cast<int64_t>(i) + 1;
  }
  stop = true;
  for (auto& t : readers) t.join();
  EXPECT_EQ(wrong.load(), 0);
  EXPECT_EQ(errors.load(), 0);
  EXPECT_GT(reads.load(), 100);
  EXPECT_GT(std::stoll(One("B", "hist_boundary(B)")), 5000);
}

TEST_F(WindowProperty, RetentionForgetsOldStepsAndKeepsTheRest) {
  auto steps = RandomSteps(5, 3000);
  int64_t last = steps.back().step;
  std::vector<std::string> probes;
  std::mt19937 rng(9);
  for (int i = 0; i < 200; ++i) {
    std::string ts = std::to_string(rng() % static_cast<uint32_t>(last + 1));
    probes.push_back("state_at(" + ts + ",F)");
    probes.push_back("holds_at(on(a,b)," + ts + ")");
    probes.push_back("holds_at(position(b,0.1,0.5,0.25)," + ts + ")");
    probes.push_back("stamp(" + ts + ",F)");
  }
  auto run = [&](const KnowledgeBase::Options& o, int64_t* first) {
    auto kb = KnowledgeBase::Open(o);
    EXPECT_TRUE(kb.ok()) << kb.status().ToString();
    for (const auto& s : steps) {
      EXPECT_TRUE(kb.value()->Commit(s.step, static_cast<double>(s.step), s.facts).ok());
    }
    *first = std::stoll(One("T", "stamp(T,_)"));
    std::vector<std::string> out;
    for (const auto& p : probes) {
      out.push_back(p);
      for (const auto& a : Query("F", p)) out.back() += " " + a;
    }
    return out;
  };
  int64_t first_all, first_kept;
  auto expected = run(KnowledgeBase::Options{}, &first_all);
  auto o = Opts(dir_);
  o.fsync_every_steps = 1000;
  o.history_window_steps = 300;
  o.history_keep_steps = 2500;  // steps, not seconds
  auto got = run(o, &first_kept);
  // Cut at a checkpoint at least 2500 steps before the last commit; it moves
  // when a commit makes a checkpoint, so up to two checkpoint spans more
  // are kept.
  EXPECT_GT(first_kept, first_all);
  EXPECT_LE(first_kept, last - 2500);
  EXPECT_GT(first_kept, last - 2500 - 2 * 1100);
  size_t compared = 0;
  for (size_t i = 0; i < probes.size(); i += 4) {
    int64_t t = std::stoll(probes[i].substr(9));
    if (t < first_kept) {
      EXPECT_EQ(got[i], probes[i] + " []") << "forgotten";  // as before the first commit
      EXPECT_EQ(got[i + 3], probes[i + 3]) << "no stamp";
      continue;
    }
    for (size_t k = i; k < i + 4; ++k) EXPECT_EQ(got[k], expected[k]);
    ++compared;
  }
  EXPECT_GT(compared, 20u);
  sqlite3* conn = nullptr;
  ASSERT_EQ(sqlite3_open_v2(db().c_str(), &conn, SQLITE_OPEN_READONLY, nullptr), SQLITE_OK);
  sqlite3_stmt* st = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(conn,
                               "SELECT min(step), (SELECT count(*) FROM intervals "
                               "WHERE until_step < ?1) FROM steps",
                               -1, &st, nullptr),
            SQLITE_OK);
  sqlite3_bind_int64(st, 1, first_kept);
  ASSERT_EQ(sqlite3_step(st), SQLITE_ROW);
  EXPECT_EQ(sqlite3_column_int64(st, 0), first_kept);
  EXPECT_EQ(sqlite3_column_int64(st, 1), 0);  // no interval that stopped before the cut
  sqlite3_finalize(st);
  sqlite3_close(conn);
}

}  // namespace
}  // namespace scenekb::prolog
