// The pure part of the MQI 1.0 wire protocol, usable without sockets:
// framing (`<byte count>.\n<body>`), the server's heartbeat dots, and the
// JSON answer shapes (true([[X = ..]]), false, exception(E)).
//
// Thread-safety: FrameDecoder is a plain value owned by one reader; the free
// functions are reentrant.
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "scenekb/client/status.h"
#include "scenekb/client/value.h"

namespace scenekb::client {

// `<utf-8 byte count of body>.\n<body>` — header and body in one buffer so
// they go out in one send.
std::string EncodeFrame(std::string_view body);

// The body of a command message for `goal` (`run((Goal), T).\n` and friends).
// The goal's own trailing `.` and whitespace are dropped; it is wrapped in
// newlines so a trailing `%` comment cannot swallow the rest of the command.
// A timeout of nullopt lets the server use its default (`_`); a negative one
// means no limit (-1).
std::string RunCommand(std::string_view goal, std::optional<double> timeout_s);
std::string RunAsyncCommand(std::string_view goal, std::optional<double> timeout_s, bool find_all);
std::string AsyncResultCommand(std::optional<double> wait_s);  // nullopt: wait forever

// Incremental decoder of the frames a server sends. Leading `.` heartbeats
// before a header are counted and skipped.
class FrameDecoder {
 public:
  explicit FrameDecoder(size_t max_message_bytes = size_t{64} << 20)
      : max_message_bytes_(max_message_bytes) {}

  void Feed(std::string_view bytes) { buffer_.append(bytes.data(), bytes.size()); }
  // The next complete frame body, nullopt when more bytes are needed, or a
  // kProtocolError for a malformed or oversized header (the stream is then
  // unusable).
  Result<std::optional<std::string>> Next();
  // Heartbeat dots skipped so far.
  size_t heartbeats() const { return heartbeats_; }
  // Bytes buffered but not yet returned.
  size_t buffered() const { return buffer_.size(); }

 private:
  size_t max_message_bytes_;
  std::string buffer_;
  size_t heartbeats_ = 0;
};

// Decodes one term in MQI's JSON encoding (see value.h for the rules).
Result<Value> DecodeTermJson(std::string_view json);

// One server reply.
struct Reply {
  enum class Kind { kTrue, kFalse, kException };
  Kind kind = Kind::kFalse;
  std::vector<Bindings> solutions;  // kTrue: one entry per answer
  Value exception;                  // kException: the term inside exception/1
};
// Decodes a reply body; a body that is no MQI reply is a kProtocolError.
Result<Reply> DecodeReply(std::string_view json);

// The Status for an exception reply: time_limit_exceeded -> kQueryTimeLimit,
// cancel_goal -> kCancelled, no_query, result_not_available,
// password_mismatch -> kAuthFailed, connection_failed -> kConnectionClosed,
// anything else -> kPrologException. The term is kept in Status::term().
Status ExceptionStatus(const Value& exception);

}  // namespace scenekb::client
