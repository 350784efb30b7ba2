#include "scenekb/prolog/knowledge_base.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <thread>

#include "prolog/prolog_test_util.h"
#include "scenekb/prolog/runtime.h"

namespace scenekb::prolog {
namespace {

using perception::A;
using perception::F;
using perception::Fact;
using perception::FactSet;
using perception::MakeFact;
using testing::Holds;
using testing::One;
using testing::Query;

FactSet Facts(std::initializer_list<Fact> facts) {
  FactSet s;
  for (const auto& f : facts) s.Add(f);
  return s;
}

std::unique_ptr<KnowledgeBase> OpenKb(KnowledgeBase::Options options = {}) {
  auto kb = KnowledgeBase::Open(options);
  EXPECT_TRUE(kb.ok()) << kb.status().ToString();
  return kb.ok() ? std::move(kb).value() : nullptr;
}

std::vector<std::string> Texts(const std::vector<Fact>& facts) {
  std::vector<std::string> out;
  for (const auto& f : facts) out.push_back(f.ToProlog());
  return out;
}

using Strings = std::vector<std::string>;

TEST(KnowledgeBaseTest, CommitDiffsAppearPersistVanishReappear) {
  auto kb = OpenKb();
  ASSERT_TRUE(kb);
  EXPECT_EQ(kb->now(), -1);
  EXPECT_EQ(One("N", "now(N)"), "-1");
  Fact oab = MakeFact("on", A("a"), A("b"));
  Fact ota = MakeFact("on_table", A("a"));
  Fact ob = MakeFact("object", A("b"));
  Fact oa = MakeFact("object", A("a"));

  // Step 1: a and b appear, a on the table.
  auto d1 = kb->Commit(1, 0.1, Facts({oa, ob, ota}));
  ASSERT_TRUE(d1.ok()) << d1.status().ToString();
  EXPECT_EQ(Texts(d1.value().added), (Strings{"object(a)", "object(b)", "on_table(a)"}));
  EXPECT_TRUE(d1.value().removed.empty());
  // Step 2: nothing changes.
  auto d2 = kb->Commit(2, 0.2, Facts({oa, ob, ota}));
  ASSERT_TRUE(d2.ok());
  EXPECT_TRUE(d2.value().added.empty());
  EXPECT_TRUE(d2.value().removed.empty());
  // Step 3: a is stacked on b.
  auto d3 = kb->Commit(3, 0.3, Facts({oa, ob, oab}));
  ASSERT_TRUE(d3.ok());
  EXPECT_EQ(Texts(d3.value().added), (Strings{"on(a,b)"}));
  EXPECT_EQ(Texts(d3.value().removed), (Strings{"on_table(a)"}));
  // Step 5 (4 skipped): back on the table.
  auto d5 = kb->Commit(5, 0.5, Facts({oa, ob, ota}));
  ASSERT_TRUE(d5.ok());
  EXPECT_EQ(Texts(d5.value().added), (Strings{"on_table(a)"}));
  EXPECT_EQ(Texts(d5.value().removed), (Strings{"on(a,b)"}));
  EXPECT_EQ(kb->now(), 5);
  EXPECT_EQ(kb->current(), Facts({oa, ob, ota}));

  EXPECT_EQ(One("N", "now(N)"), "5");
  EXPECT_EQ(One("S", "stamp(3,S)"), "0.3");
  EXPECT_EQ(Query("X", "on_table(X)"), (Strings{"a"}));
  EXPECT_TRUE(Query("X-Y", "on(X,Y)").empty());
  EXPECT_EQ(Query("F-T", "holds(on_table(a),F,T)"), (Strings{"5-now", "1-2"}));
  EXPECT_EQ(Query("F-T", "holds(on(a,b),F,T)"), (Strings{"3-3"}));
  EXPECT_EQ(Query("F-T", "holds(object(a),F,T)"), (Strings{"1-now"}));
  // Non-ground history query enumerates all intervals.
  EXPECT_EQ(Query("X-F-T", "holds(on_table(X),F,T)").size(), 2u);

  EXPECT_FALSE(Holds("holds_at(on(a,b),2)"));
  EXPECT_TRUE(Holds("holds_at(on(a,b),3)"));
  EXPECT_TRUE(Holds("holds_at(on(a,b),4)"));  // step 4 not committed: state of 3
  EXPECT_FALSE(Holds("holds_at(on(a,b),5)"));
  EXPECT_FALSE(Holds("holds_at(object(a),0)"));
  EXPECT_FALSE(Holds("holds_at(object(a),6)"));  // future
  EXPECT_EQ(Query("X", "holds_at(on(X,b),3)"), (Strings{"a"}));
  EXPECT_EQ(One("Fs", "state_at(3,Fs)"), "[object(a),object(b),on(a,b)]");
  EXPECT_EQ(One("Fs", "state_at(2,Fs)"), "[object(a),object(b),on_table(a)]");
  EXPECT_EQ(One("Fs", "state_at(0,Fs)"), "[]");
  EXPECT_EQ(One("Fs", "state_at(5,Fs)"), "[object(a),object(b),on_table(a)]");
}

TEST(KnowledgeBaseTest, InvalidFactsRejectNothingApplied) {
  auto kb = OpenKb();
  ASSERT_TRUE(kb);
  Fact oa = MakeFact("object", A("a"));
  ASSERT_TRUE(kb->Commit(1, 1.0, Facts({oa})).ok());
  const Fact bad[] = {
      MakeFact("flying", A("a")),                                    // unknown predicate
      MakeFact("on", A("a")),                                        // wrong arity
      MakeFact("object", A("")),                                     // empty atom
      MakeFact("size", A("a"), F(0.1), F(NAN), F(0.1)),              // NaN
      MakeFact("position", A("a"), F(INFINITY), F(0.0), F(0.0)),     // inf
      MakeFact("size", A("a"), A("big"), F(0.1), F(0.1)),            // atom for number
      MakeFact("on", A("a"), F(1.0)),                                // number for atom
  };
  for (const Fact& b : bad) {
    FactSet s = Facts({MakeFact("object", A("b")), MakeFact("on_table", A("b")), b});
    auto r = kb->Commit(2, 2.0, s);
    ASSERT_FALSE(r.ok()) << b.ToProlog();
    EXPECT_EQ(r.status().code(), Status::Code::kInvalidArgument);
    EXPECT_NE(r.status().message().find(b.ToProlog()), std::string::npos)
        << r.status().message();
    // Nothing of the step is visible, and object(a) is still there.
    EXPECT_EQ(kb->now(), 1);
    EXPECT_EQ(One("N", "now(N)"), "1");
    EXPECT_FALSE(Holds("object(b)"));
    EXPECT_FALSE(Holds("on_table(b)"));
    EXPECT_TRUE(Holds("object(a)"));
    EXPECT_FALSE(Holds("stamp(2,_)"));
  }
  // Steps must increase; stamps must be finite.
  EXPECT_EQ(kb->Commit(1, 1.0, Facts({})).status().code(), Status::Code::kInvalidArgument);
  EXPECT_EQ(kb->Commit(3, std::numeric_limits<double>::quiet_NaN(), Facts({})).status().code(),
            Status::Code::kInvalidArgument);
  // And the KB still works.
  ASSERT_TRUE(kb->Commit(2, 2.0, Facts({})).ok());
  EXPECT_FALSE(Holds("object(a)"));
  EXPECT_EQ(Query("F-T", "holds(object(a),F,T)"), (Strings{"1-1"}));
}

TEST(KnowledgeBaseTest, ListenersSeeTheDiffAfterItIsVisible) {
  auto kb = OpenKb();
  ASSERT_TRUE(kb);
  std::vector<CommitDiff> seen;
  bool visible = false;
  kb->AddCommitListener([&](const CommitDiff& d) {
    seen.push_back(d);
    visible = Holds("object(z)");
  });
  ASSERT_TRUE(kb->Commit(7, 0.7, Facts({MakeFact("object", A("z"))})).ok());
  ASSERT_EQ(seen.size(), 1u);
  EXPECT_EQ(seen[0].step, 7);
  EXPECT_EQ(Texts(seen[0].added), (Strings{"object(z)"}));
  EXPECT_TRUE(visible);
}

TEST(KnowledgeBaseTest, AtomsWithQuotesAndIntegersRoundTrip) {
  auto kb = OpenKb();
  ASSERT_TRUE(kb);
  FactSet s = Facts({MakeFact("object", A("Box 2")), MakeFact("type", A("Box 2"), A("it's")),
                     MakeFact("confidence", A("Box 2"), perception::I(1))});
  ASSERT_TRUE(kb->Commit(0, 0.0, s).ok());
  EXPECT_TRUE(Holds("type('Box 2','it''s')"));
  EXPECT_EQ(One("C", "confidence('Box 2',C)"), "1");
}

// Readers in their own threads never see a torn step: each step has either
// on(a,b) (and not on_table(a)) or on_table(a) (and not on(a,b)), plus a
// step counter fact that must match now/1.
TEST(KnowledgeBaseTest, ConcurrentReadersNeverSeeATornStep) {
  auto kb = OpenKb();
  ASSERT_TRUE(kb);
  auto step_facts = [](int64_t step) {
    FactSet s;
    s.Add(MakeFact("object", A("a")));
    s.Add(MakeFact("object", A("b")));
    if (step % 2) {
      s.Add(MakeFact("on", A("a"), A("b")));
      s.Add(MakeFact("clear", A("a")));
    } else {
      s.Add(MakeFact("on_table", A("a")));
      s.Add(MakeFact("clear", A("b")));
    }
    s.Add(MakeFact("confidence", A("a"), perception::I(step)));
    return s;
  };
  ASSERT_TRUE(kb->Commit(0, 0.0, step_facts(0)).ok());
  std::atomic<bool> stop{false};
  std::atomic<int> torn{0}, reads{0}, errors{0};
  std::vector<std::thread> readers;
  for (int r = 0; r < 4; ++r) {
    readers.emplace_back([&] {
      ThreadEngine engine;
      if (!engine.ok()) {
        ++errors;
        return;
      }
      while (!stop) {
        // One isolated query: now, the counter and both relations.
        auto ans = Query("N-C-X-Y",
                         "isolated_findall(N-C-X-Y, (now(N), confidence(a,C),"
                         " (on(a,b) -> X = 1 ; X = 0), (on_table(a) -> Y = 1 ; Y = 0)),"
                         " [N-C-X-Y])");
        if (ans.size() != 1 || ans[0].rfind("EXCEPTION", 0) == 0) {
          ++errors;
          continue;
        }
        long n, c, x, y;
        if (std::sscanf(ans[0].c_str(), "%ld-%ld-%ld-%ld", &n, &c, &x, &y) != 4) {
          ++errors;
          continue;
        }
        bool ok = n == c && x + y == 1 && x == (n % 2);
        if (!ok && torn++ < 5) std::fprintf(stderr, "torn: %s\n", ans[0].c_str());
        ++reads;
      }
    });
  }
  auto t0 = std::chrono::steady_clock::now();
  int64_t step = 1;
  while (std::chrono::steady_clock::now() - t0 < std::chrono::seconds(2)) {
    auto r = kb->Commit(step, step * 0.033, step_facts(step));
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ++step;
  }
  stop = true;
  for (auto& t : readers) t.join();
  EXPECT_EQ(torn.load(), 0);
  EXPECT_EQ(errors.load(), 0);
  EXPECT_GT(reads.load(), 100);
  EXPECT_GT(step, 100);
  // History agrees with what was committed.
  EXPECT_TRUE(Holds("holds_at(on(a,b),1)"));
  EXPECT_TRUE(Holds("holds_at(on_table(a),2)"));
  EXPECT_FALSE(Holds("holds_at(on(a,b),2)"));
}

}  // namespace
}  // namespace scenekb::prolog
