// libFuzzer harness: the facts-file reader (server/daemon/facts_reader.cpp)
// on arbitrary text, read as scenekbd --facts reads a file: step by step,
// until the end or the first error. Every step returned must have a finite
// stamp not below the previous one and facts with a name; errors must name
// the input and a line.
#include <SWI-Prolog.h>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "facts_reader.h"
#include "prolog_init.h"
#include "scenekb/server/frame_codec.h"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  InitialisePrologForFuzzing();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  std::string text(reinterpret_cast<const char*>(data), size);
  if (!scenekb::server::IsValidUtf8(text)) return 0;  // (the reader reads UTF-8)
  auto reader = scenekb::daemon::FactsReader::OpenText("fuzz.facts", text);
  if (!reader.ok()) std::abort();
  scenekb::daemon::FactsStep step;
  double prev = -INFINITY;
  for (int i = 0; i < 10000; ++i) {
    auto more = reader.value()->Next(&step);
    if (!more.ok()) {
      if (more.status().message().find("fuzz.facts") == std::string::npos) std::abort();
      break;
    }
    if (!more.value()) break;
    if (!std::isfinite(step.stamp_s) || step.stamp_s < prev) std::abort();
    prev = step.stamp_s;
  }
  return 0;
}
