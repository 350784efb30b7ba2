// Where tests find the real captures: $SCENEKB_DATA, else ../shared/data
// beside the source tree. Tests that need them call SCENEKB_REQUIRE_DATA(sub)
// and are skipped with a clear message on a fresh clone that has neither.
#pragma once

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>

namespace scenekb::testing {

inline std::optional<std::string> SharedDataDir(const std::string& sub = "") {
  namespace fs = std::filesystem;
  std::string base;
  if (const char* env = std::getenv("SCENEKB_DATA"); env && *env) {
    base = env;
  } else {
#ifdef SCENEKB_DEFAULT_DATA
    base = SCENEKB_DEFAULT_DATA;
#endif
  }
  if (base.empty()) return std::nullopt;
  fs::path p = sub.empty() ? fs::path(base) : fs::path(base) / sub;
  if (!fs::exists(p)) return std::nullopt;
  return p.string();
}

inline std::string SourceDir() { return SCENEKB_SOURCE_DIR; }
inline std::string BinaryDir() { return SCENEKB_BINARY_DIR; }

}  // namespace scenekb::testing

// Skips the current test when the shared data folder `sub` is absent.
#define SCENEKB_REQUIRE_DATA(var, sub)                                              \
  auto var##_opt = ::scenekb::testing::SharedDataDir(sub);                          \
  if (!var##_opt) {                                                                 \
    GTEST_SKIP() << "real data '" << (sub) << "' not found: set SCENEKB_DATA or "    \
                 << "place ../shared/data beside the source tree";                 \
  }                                                                                 \
  const std::string var = *var##_opt
