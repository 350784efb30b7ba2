// libFuzzer harness: scenekb::perception::ReadPcdFrame on arbitrary file
// contents (written to a temporary file: the reader's API takes a path).
// It must return a Frame or an error Status; never crash or read out of
// bounds.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "scenekb/perception/frames/pcd_io.h"

namespace scenekb::perception {
// pcd_io.cpp sorts a directory's file names with frame_source.cpp's
// NaturalLess; ReadPcdFrame (one file) never calls it. Defined here so the
// harness needs only the PCD reader's own sources, not every frame source.
bool NaturalLess(const std::string& a, const std::string& b) { return a < b; }
}  // namespace scenekb::perception

namespace {
std::string TempPath() {
  static std::string path = [] {
    const char* dir = std::getenv("TMPDIR");
    return std::string(dir && *dir ? dir : "/tmp") + "/scenekb_fuzz_pcd_" +
           std::to_string(getpid()) + ".pcd";
  }();
  return path;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string& path = TempPath();
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) std::abort();
  if (size && std::fwrite(data, 1, size, f) != size) std::abort();
  std::fclose(f);
  auto r = scenekb::perception::ReadPcdFrame(path);
  if (r.ok()) {
    const auto& fr = r.value().frame;
    if (fr.depth.empty()) std::abort();
  }
  std::remove(path.c_str());
  return 0;
}
