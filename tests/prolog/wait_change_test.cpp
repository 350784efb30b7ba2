// wait_change/4,5 driven by KnowledgeBase commits, and user rule files.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

#include "prolog/prolog_test_util.h"
#include "scenekb/prolog/knowledge_base.h"
#include "scenekb/prolog/runtime.h"

namespace scenekb::prolog {
namespace {

namespace fs = std::filesystem;
using perception::A;
using perception::FactSet;
using perception::MakeFact;
using testing::Holds;
using testing::One;
using testing::Query;
using Clock = std::chrono::steady_clock;
using Strings = std::vector<std::string>;

double Since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

FactSet Scene(bool a_on_b, bool with_c) {
  FactSet s;
  s.Add(MakeFact("object", A("a")));
  s.Add(MakeFact("object", A("b")));
  s.Add(MakeFact("clear", A("a")));
  if (a_on_b) {
    s.Add(MakeFact("on", A("a"), A("b")));
  } else {
    s.Add(MakeFact("on_table", A("a")));
    s.Add(MakeFact("clear", A("b")));
  }
  s.Add(MakeFact("on_table", A("b")));
  if (with_c) s.Add(MakeFact("object", A("c")));
  return s;
}

TEST(WaitChangeTest, WakesOnARelevantCommitOnly) {
  auto kb = KnowledgeBase::Open({});
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  ASSERT_TRUE(kb.value()->Commit(1, 0.0, Scene(false, false)).ok());
  std::string answer;
  double waited = 0;
  std::thread waiter([&] {
    ThreadEngine engine;
    auto t0 = Clock::now();
    auto r = Query("Ad-Rm", "wait_change(on(_,_), 1, Ad, Rm, 10)");
    waited = Since(t0);
    answer = r.empty() ? "none" : r[0];
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  ASSERT_TRUE(kb.value()->Commit(2, 0.1, Scene(false, true)).ok());  // irrelevant
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_TRUE(answer.empty()) << "woke early with " << answer;
  ASSERT_TRUE(kb.value()->Commit(3, 0.2, Scene(true, true)).ok());
  waiter.join();
  EXPECT_EQ(answer, "[on(a,b)]-[]");
  EXPECT_GE(waited, 0.55);
  EXPECT_LT(waited, 3.0);

  // Already different from step 1 (reconstructed from the history): at once.
  auto t0 = Clock::now();
  EXPECT_EQ(Query("Ad-Rm", "wait_change(can(pick(_)), 1, Ad, Rm, 10)"),
            (Strings{"[]-[can(pick(a)),can(pick(b))]"}));
  EXPECT_LT(Since(t0), 1.0);
  EXPECT_EQ(Query("Ad-Rm", "wait_change(on_table(_), 2, Ad, Rm, 10)"),
            (Strings{"[]-[on_table(a)]"}));
}

TEST(WaitChangeTest, HonoursTimeoutTimeLimitAndSignals) {
  auto kb = KnowledgeBase::Open({});
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  ASSERT_TRUE(kb.value()->Commit(1, 0.0, Scene(false, false)).ok());
  std::thread t([&] {
    ThreadEngine engine;
    auto t0 = Clock::now();
    EXPECT_EQ(Query("Ad-Rm", "wait_change(on(_,_), 1, Ad, Rm, 0.3)"), (Strings{"[]-[]"}));
    double d = Since(t0);
    EXPECT_GE(d, 0.29);
    EXPECT_LT(d, 1.5);
    t0 = Clock::now();
    EXPECT_EQ(Query("E", "catch(call_with_time_limit(0.3, wait_change(on(_,_), 1, _, _)),"
                         " E, true)"),
              (Strings{"time_limit_exceeded"}));
    d = Since(t0);
    EXPECT_GE(d, 0.29);
    EXPECT_LT(d, 1.5);
    // A signal from another thread (how the server cancels a query).
    t0 = Clock::now();
    EXPECT_EQ(Query("E", "thread_self(Me),"
                         " thread_create((sleep(0.3), thread_signal(Me, throw(cancelled))),"
                         " _, [detached(true)]),"
                         " catch(wait_change(on(_,_), 1, _, _), E, true)"),
              (Strings{"cancelled"}));
    d = Since(t0);
    EXPECT_GE(d, 0.29);
    EXPECT_LT(d, 1.5);
  });
  t.join();
}

class RulesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("scenekb_rules_test_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string Write(const std::string& name, const std::string& text) {
    fs::path p = dir_ / name;
    std::ofstream(p) << text;
    return p.string();
  }
  fs::path dir_;
};

TEST_F(RulesTest, LoadsRulesAndReportsSyntaxErrorsWithFileAndLine) {
  std::string good = Write("good.pl",
                           "% user rules\n"
                           "tower(X) :- on(X, _), on(_, X).\n"
                           "scene:can(wave(X)) :- object(X).\n");
  std::string bad = Write("bad.pl",
                          "ok_rule(X) :- object(X).\n"
                          "\n"
                          "broken(X) :- on(X,, Y).\n"
                          "later(1).\n");
  KnowledgeBase::Options opts;
  opts.rule_files = {good};
  auto kb = KnowledgeBase::Open(opts);
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  FactSet s;
  for (const char* o : {"a", "b", "c"}) s.Add(MakeFact("object", A(o)));
  s.Add(MakeFact("on", A("a"), A("b")));
  s.Add(MakeFact("on", A("b"), A("c")));
  s.Add(MakeFact("clear", A("a")));
  ASSERT_TRUE(kb.value()->Commit(1, 0.0, s).ok());
  EXPECT_EQ(Query("X", "tower(X)"), (Strings{"b"}));
  EXPECT_TRUE(Holds("can(wave(a))"));
  EXPECT_TRUE(Holds("can(unstack(a,b))"));  // scene.pl's own can/1 is kept

  Status st = kb.value()->LoadRules(bad);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.code(), Status::Code::kInvalidArgument);
  EXPECT_NE(st.message().find(bad + ":3:"), std::string::npos) << st.message();
  EXPECT_NE(st.message().find("rror"), std::string::npos) << st.message();
  // Nothing of the bad file, everything else kept.
  EXPECT_FALSE(Holds("current_predicate(ok_rule/1)"));
  EXPECT_FALSE(Holds("current_predicate(later/1)"));
  EXPECT_EQ(Query("X", "tower(X)"), (Strings{"b"}));
  EXPECT_EQ(One("N", "now(N)"), "1");
  EXPECT_TRUE(Holds("on(a,b)"));
  // Missing file: a clear error too.
  st = kb.value()->LoadRules((dir_ / "missing.pl").string());
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find("missing.pl"), std::string::npos) << st.message();
  // And commits still work.
  ASSERT_TRUE(kb.value()->Commit(2, 0.1, FactSet{}).ok());
}

TEST_F(RulesTest, OpenFailsCleanlyOnABadRuleFile) {
  std::string bad = Write("bad2.pl", "x :- .\n");
  KnowledgeBase::Options opts;
  opts.rule_files = {bad};
  auto kb = KnowledgeBase::Open(opts);
  ASSERT_FALSE(kb.ok());
  EXPECT_NE(kb.status().message().find(bad + ":1:"), std::string::npos)
      << kb.status().message();
  // The process can open a KB again afterwards.
  auto kb2 = KnowledgeBase::Open({});
  EXPECT_TRUE(kb2.ok()) << kb2.status().ToString();
}

}  // namespace
}  // namespace scenekb::prolog
