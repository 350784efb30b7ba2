// CommitErrorLog (server/daemon/commit_log.h): a store that rejects every
// step logs one line, then one count per period, then one line when
// commits resume; not one line per step.
#include "commit_log.h"  // server/daemon

#include <gtest/gtest.h>
#include <spdlog/sinks/ringbuffer_sink.h>
#include <spdlog/spdlog.h>

#include <regex>
#include <string>
#include <vector>

namespace scenekb::daemon {
namespace {

TEST(CommitErrorLogTest, AFailingStoreLogsOnceThenACountPerPeriod) {
  auto sink = std::make_shared<spdlog::sinks::ringbuffer_sink_mt>(1000);
  auto logger = std::make_shared<spdlog::logger>("test", sink);
  logger->set_pattern("%v");
  auto previous = spdlog::default_logger();
  spdlog::set_default_logger(logger);

  CommitErrorLog log("replay", std::chrono::seconds(10));
  auto t0 = CommitErrorLog::Clock::now();
  // 30 Hz for 25 s: 750 rejected steps (a full disk).
  const int kSteps = 750;
  for (int i = 0; i < kSteps; ++i) {
    log.Failed(100 + i, "scenekb.db: database or disk is full",
               t0 + std::chrono::milliseconds(i * 1000 / 30));
  }
  log.Committed(100 + kSteps);
  log.Committed(101 + kSteps);  // no run of errors: nothing to say

  spdlog::set_default_logger(previous);
  std::vector<std::string> lines = sink->last_formatted();
  ASSERT_EQ(lines.size(), 4u) << "one line, a count at 10 s and at 20 s, one on resuming";
  EXPECT_NE(lines[0].find("step rejected: scenekb.db: database or disk is full (step 100;"),
            std::string::npos)
      << lines[0];
  // The counts add up to every rejected step after the first.
  int counted = 0;
  std::regex more("(\\d+) more steps rejected");
  for (int i = 1; i <= 2; ++i) {
    std::smatch m;
    ASSERT_TRUE(std::regex_search(lines[i], m, more)) << lines[i];
    counted += std::stoi(m[1]);
  }
  std::smatch m;
  ASSERT_TRUE(std::regex_search(lines[3], m, std::regex("resume at step (\\d+) after (\\d+)")))
      << lines[3];
  EXPECT_EQ(std::stoi(m[1]), 100 + kSteps);
  EXPECT_EQ(std::stoi(m[2]), kSteps);
  EXPECT_GE(counted, 2 * 300 - 2);  // 10 s at 30 Hz each
  EXPECT_LT(counted, kSteps);
  EXPECT_EQ(log.total(), kSteps);
}

}  // namespace
}  // namespace scenekb::daemon
