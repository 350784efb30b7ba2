// libFuzzer harness: the MQI frame decoder (client -> server bytes). The
// input is split into chunks (as socket reads would be) by its first byte;
// every frame the decoder returns must be valid UTF-8 and re-encode to the
// bytes it came from, and a fatal error must stay fatal.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <string_view>

#include "scenekb/server/frame_codec.h"

using scenekb::server::EncodeFrame;
using scenekb::server::FrameDecoder;
using scenekb::server::IsValidUtf8;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  size_t chunk = 1 + data[0] % 64;
  std::string_view in(reinterpret_cast<const char*>(data) + 1, size - 1);
  FrameDecoder decoder(4096);
  bool fatal = false;
  for (size_t pos = 0; pos < in.size() && !fatal; pos += chunk) {
    decoder.Feed(in.substr(pos, chunk));
    for (;;) {
      FrameDecoder::Result r = decoder.Next();
      if (r.state == FrameDecoder::State::kNeedMore) break;
      if (r.state == FrameDecoder::State::kGood) {
        if (!IsValidUtf8(r.message) || r.message.size() > decoder.max_message_bytes()) std::abort();
        std::string again = EncodeFrame(r.message);
        FrameDecoder d2(4096);
        d2.Feed(again);
        FrameDecoder::Result r2 = d2.Next();
        if (r2.state != FrameDecoder::State::kGood || r2.message != r.message) std::abort();
      } else if (r.fatal) {
        fatal = true;
        if (decoder.Next().state != FrameDecoder::State::kBad) std::abort();
        break;
      }
    }
  }
  return 0;
}
