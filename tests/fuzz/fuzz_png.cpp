// libFuzzer harness: scenekb::perception::DecodePng on arbitrary bytes. It
// must return nullopt, a Corrupt status or an image whose size matches its
// header; never crash, read out of bounds or allocate without bound (the
// harness runs with -rss_limit_mb).
#include <cstddef>
#include <cstdint>
#include <cstdlib>

#include "scenekb/perception/frames/png_decode.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  auto r = scenekb::perception::DecodePng(data, size);
  if (r && r->ok()) {
    const cv::Mat& m = r->value();
    if (m.empty() || m.rows <= 0 || m.cols <= 0) std::abort();
    // Read every byte (ASan checks the buffer is what it claims).
    unsigned sum = 0;
    for (int y = 0; y < m.rows; ++y) {
      const uint8_t* row = m.ptr<uint8_t>(y);
      for (size_t i = 0; i < m.cols * m.elemSize(); ++i) sum += row[i];
    }
    if (sum == 0xffffffffu) std::abort();  // (keeps the loop)
  }
  return 0;
}
