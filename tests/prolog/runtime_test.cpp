#include "scenekb/prolog/runtime.h"

#include <gtest/gtest.h>

#include <thread>

namespace scenekb::prolog {
namespace {

TEST(RuntimeTest, InitialisesOnceAndAttachesThreads) {
  ASSERT_TRUE(Runtime::Initialize().ok()) << Runtime::Initialize().ToString();
  EXPECT_TRUE(Runtime::IsInitialized());
  Status from_thread;
  std::thread t([&] {
    ThreadEngine engine;
    from_thread = engine.status();
  });
  t.join();
  EXPECT_TRUE(from_thread.ok()) << from_thread.ToString();
}

}  // namespace
}  // namespace scenekb::prolog
