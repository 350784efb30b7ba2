// MQI framing: every message, in both directions, is
//   <decimal byte count>.\n<that many bytes of UTF-8>
// (library(mqi): "<stringByteLength>.\n<stringBytes>"). FrameDecoder is a pure,
// incremental parser of the client->server direction: feed it whatever a
// socket read returned and pull complete messages out. It never throws and
// never reads past its buffer.
//
// Thread-safety: none; one decoder per connection.
#pragma once

#include <cstddef>
#include <string>
#include <string_view>

namespace scenekb::server {

class FrameDecoder {
 public:
  enum class State {
    kGood,      // `message` holds one complete frame body
    kNeedMore,  // no complete frame buffered yet
    kBad,       // `error` says why; see `fatal`
  };
  enum class Error {
    kNone,
    kMalformedHeader,  // header is not <digits>.\n (fatal: framing lost)
    kTooLarge,         // byte count above the limit (fatal)
    kInvalidUtf8,      // body is not valid UTF-8 (frame consumed; not fatal)
  };
  struct Result {
    State state = State::kNeedMore;
    std::string message;
    Error error = Error::kNone;
    // True when the stream cannot be resynchronised: the connection must be
    // closed after reporting the error. Later Next() calls keep returning it.
    bool fatal = false;
  };

  // max_message_bytes bounds the byte count a header may announce.
  explicit FrameDecoder(size_t max_message_bytes) : max_message_bytes_(max_message_bytes) {}

  void Feed(std::string_view bytes) { buffer_.append(bytes); }
  // Extracts the next frame. Leading whitespace before a header is skipped
  // (library(mqi) reads the count with read_term/2, which allows it).
  Result Next();

  size_t buffered() const { return buffer_.size() - pos_; }
  size_t max_message_bytes() const { return max_message_bytes_; }

 private:
  void Compact();

  size_t max_message_bytes_;
  std::string buffer_;
  size_t pos_ = 0;
  bool broken_ = false;
  Error broken_error_ = Error::kNone;
};

// "<n>.\n<body>" where n is body's size in bytes.
std::string EncodeFrame(std::string_view body);

// Human-readable name of a decoder error ("malformed_frame", ...); also the
// atom the server reports in exception(...).
const char* FrameErrorName(FrameDecoder::Error error);

// True if `s` is well-formed UTF-8 (no overlongs, no surrogates, <= U+10FFFF).
bool IsValidUtf8(std::string_view s);

}  // namespace scenekb::server
