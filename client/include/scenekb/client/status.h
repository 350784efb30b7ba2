// Status and Result<T> of the scenekb client: expected failures (a refused
// connection, a wrong password, a Prolog exception, a time-out) are values,
// never exceptions. The client has its own status type so that it depends on
// nothing but the wire protocol.
//
// Thread-safety: plain values; safe to copy between threads.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <utility>

#include "scenekb/client/value.h"

namespace scenekb::client {

class Status {
 public:
  enum class Code {
    kOk = 0,
    kInvalidArgument,     // bad input from the caller (empty goal, bad options)
    kConnectionRefused,   // nobody listens at the address
    kUnreachable,         // the address could not be resolved or reached
    kAuthFailed,          // the server rejected the password
    kProtocolError,       // the peer does not speak MQI 1.0 (bad frame, bad JSON)
    kConnectionClosed,    // the server closed the connection (maybe mid-query)
    kIoError,             // the OS failed to read or write the socket
    kTimeout,             // the client gave up waiting for a reply
    kPrologException,     // the goal raised a Prolog exception; see term()
    kQueryTimeLimit,      // the server cut the goal: time_limit_exceeded
    kCancelled,           // the goal was cancelled (cancel_goal)
    kNoQuery,             // async_result/cancel_async without a query (no_query)
    kResultNotAvailable,  // async_result timed out waiting (result_not_available)
  };

  Status() = default;
  static Status Ok() { return Status(); }
  static Status Make(Code code, std::string message) { return Status(code, std::move(message)); }
  static Status InvalidArgument(std::string m) { return {Code::kInvalidArgument, std::move(m)}; }
  static Status ProtocolError(std::string m) { return {Code::kProtocolError, std::move(m)}; }
  static Status ConnectionClosed(std::string m) { return {Code::kConnectionClosed, std::move(m)}; }
  static Status IoError(std::string m) { return {Code::kIoError, std::move(m)}; }
  static Status Timeout(std::string m) { return {Code::kTimeout, std::move(m)}; }
  // An exception reported by the server; `term` is the exception term as MQI
  // sends it (for error(E, _) only E; for other terms only the name).
  static Status FromException(Code code, Value term) {
    Status s(code, term.ToString());
    s.term_ = std::make_shared<const Value>(std::move(term));
    return s;
  }

  bool ok() const { return code_ == Code::kOk; }
  Code code() const { return code_; }
  const std::string& message() const { return message_; }
  // The exception term, for kPrologException, kQueryTimeLimit, kCancelled,
  // kNoQuery, kResultNotAvailable and kAuthFailed; nullptr otherwise.
  const Value* term() const { return term_.get(); }
  // True when the connection cannot be used any more after this failure.
  bool IsConnectionLost() const {
    return code_ == Code::kConnectionClosed || code_ == Code::kIoError ||
           code_ == Code::kProtocolError || code_ == Code::kTimeout || code_ == Code::kAuthFailed ||
           code_ == Code::kConnectionRefused || code_ == Code::kUnreachable;
  }

  std::string ToString() const {
    if (ok()) return "OK";
    return std::string(CodeName(code_)) + ": " + message_;
  }
  static const char* CodeName(Code c) {
    switch (c) {
      case Code::kOk:
        return "OK";
      case Code::kInvalidArgument:
        return "invalid argument";
      case Code::kConnectionRefused:
        return "connection refused";
      case Code::kUnreachable:
        return "unreachable";
      case Code::kAuthFailed:
        return "authentication failed";
      case Code::kProtocolError:
        return "protocol error";
      case Code::kConnectionClosed:
        return "connection closed";
      case Code::kIoError:
        return "I/O error";
      case Code::kTimeout:
        return "timeout";
      case Code::kPrologException:
        return "Prolog exception";
      case Code::kQueryTimeLimit:
        return "query time limit exceeded";
      case Code::kCancelled:
        return "query cancelled";
      case Code::kNoQuery:
        return "no query";
      case Code::kResultNotAvailable:
        return "result not available";
    }
    return "unknown";
  }

 private:
  Status(Code c, std::string m) : code_(c), message_(std::move(m)) {}
  Code code_ = Code::kOk;
  std::string message_;
  std::shared_ptr<const Value> term_;
};

// A value or the Status saying why there is none.
template <typename T>
class Result {
 public:
  Result(T value) : value_(std::move(value)) {}          // NOLINT(google-explicit-constructor)
  Result(Status status) : status_(std::move(status)) {}  // NOLINT(google-explicit-constructor)

  bool ok() const { return value_.has_value(); }
  const Status& status() const { return status_; }
  T& value() & { return *value_; }
  const T& value() const& { return *value_; }
  T&& value() && { return std::move(*value_); }
  T* operator->() { return &*value_; }
  const T* operator->() const { return &*value_; }
  T& operator*() & { return *value_; }
  const T& operator*() const& { return *value_; }

 private:
  std::optional<T> value_;
  Status status_;
};

}  // namespace scenekb::client
