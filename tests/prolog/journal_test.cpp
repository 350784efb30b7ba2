// Persistence: journal replay, truncated (crashed) journals and corruption.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "prolog/prolog_test_util.h"
#include "scenekb/prolog/knowledge_base.h"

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

class JournalTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("scenekb_journal_test_" + std::to_string(::getpid()) + "_" +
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
  // Commits steps 1..n, returning the journal size after each step.
  std::vector<uintmax_t> WriteSteps(int n) {
    std::vector<uintmax_t> sizes;
    auto kb = KnowledgeBase::Open(Opts(dir_));
    EXPECT_TRUE(kb.ok()) << kb.status().ToString();
    if (!kb.ok()) return sizes;
    sizes.push_back(fs::file_size(journal()));  // header only
    for (int s = 1; s <= n; ++s) {
      auto r = kb.value()->Commit(s, s * 0.5, StepFacts(s));
      EXPECT_TRUE(r.ok()) << r.status().ToString();
      sizes.push_back(fs::file_size(journal()));
    }
    return sizes;
  }
  fs::path journal() const { return dir_ / "scenekb.journal"; }

  fs::path dir_;
};

TEST_F(JournalTest, ReplayRestoresHistoryStampsAndExecutions) {
  {
    auto kb = KnowledgeBase::Open(Opts(dir_));
    ASSERT_TRUE(kb.ok()) << kb.status().ToString();
    for (int s = 1; s <= 6; ++s) ASSERT_TRUE(kb.value()->Commit(s, s * 0.5, StepFacts(s)).ok());
    EXPECT_EQ(Query("R", "R = ok, record_executed(stack(a,b), 3, failure)"), (Strings{"ok"}));
    EXPECT_EQ(Query("R", "R = ok, record_executed(pick('Odd atom',_X), _, success)"),
              (Strings{"ok"}));
  }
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
  // And it continues: the next step appends to the same journal.
  ASSERT_TRUE(kb.value()->Commit(7, 3.5, StepFacts(7)).ok());
  kb = Status::Internal("closed");
  auto again = KnowledgeBase::Open(Opts(dir_));
  ASSERT_TRUE(again.ok()) << again.status().ToString();
  EXPECT_EQ(again.value()->now(), 7);
  EXPECT_EQ(Query("F-T", "holds(on(a,b),F,T)"), (Strings{"3-3", "6-6"}));
}

TEST_F(JournalTest, TruncatedJournalLoadsUpToLastWholeStep) {
  auto sizes = WriteSteps(5);
  ASSERT_EQ(sizes.size(), 6u);
  std::string original;
  {
    std::ifstream in(journal(), std::ios::binary);
    original.assign(std::istreambuf_iterator<char>(in), {});
  }
  ASSERT_EQ(original.size(), sizes.back());
  // Cut at every byte of the last record, and around each boundary.
  std::vector<uintmax_t> cuts;
  for (uintmax_t c = sizes[4]; c < sizes[5]; ++c) cuts.push_back(c);
  for (size_t i = 0; i < 3; ++i) {
    cuts.push_back(sizes[i]);
    cuts.push_back(sizes[i] + 1);
    if (sizes[i] > 0) cuts.push_back(sizes[i] - 1);
  }
  cuts.push_back(0);
  cuts.push_back(5);  // inside the header
  for (uintmax_t cut : cuts) {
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
    auto opts = Opts(d);
    opts.fsync_every_steps = 100;  // keep the test quick
    auto kb = KnowledgeBase::Open(opts);
    ASSERT_TRUE(kb.ok()) << "cut at " << cut << ": " << kb.status().ToString();
    EXPECT_EQ(kb.value()->now(), expected) << "cut at " << cut;
    if (expected >= 1) {
      EXPECT_EQ(kb.value()->current(), StepFacts(expected));
    }
    // The partial record is gone; a new step appends cleanly and survives.
    ASSERT_TRUE(kb.value()->Commit(expected + 1, 99.0, StepFacts(expected + 1)).ok());
    kb = Status::Internal("closed");
    auto again = KnowledgeBase::Open(opts);
    ASSERT_TRUE(again.ok()) << again.status().ToString();
    EXPECT_EQ(again.value()->now(), expected + 1) << "cut at " << cut;
  }
}

TEST_F(JournalTest, CorruptRecordIsAClearErrorAndThePrefixIsKept) {
  auto sizes = WriteSteps(5);
  ASSERT_EQ(sizes.size(), 6u);
  // Flip a byte inside the payload of step 3's record.
  {
    std::fstream f(journal(), std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(static_cast<std::streamoff>(sizes[2] + 12));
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
  EXPECT_EQ(fs::file_size(journal()), size_before);  // untouched
  auto opts = Opts(dir_);
  opts.recover_corrupt_journal = true;
  auto kb = KnowledgeBase::Open(opts);
  ASSERT_TRUE(kb.ok()) << kb.status().ToString();
  EXPECT_EQ(kb.value()->now(), 2);
  EXPECT_EQ(kb.value()->current(), StepFacts(2));
  EXPECT_FALSE(kb.value()->journal_warning().empty());
  EXPECT_TRUE(fs::exists(journal().string() + ".corrupt-" + std::to_string(sizes[2])));
  EXPECT_EQ(fs::file_size(journal()), sizes[2]);
}

TEST_F(JournalTest, NotAJournal) {
  fs::create_directories(dir_);
  {
    std::ofstream out(journal());
    out << "hello world, this is not a journal\n";
  }
  auto kb = KnowledgeBase::Open(Opts(dir_));
  ASSERT_FALSE(kb.ok());
  EXPECT_EQ(kb.status().code(), Status::Code::kCorrupt);
}

}  // namespace
}  // namespace scenekb::prolog
