#include "scenekb/server/frame_codec.h"

#include <cstdint>

namespace scenekb::server {

namespace {
constexpr size_t kMaxHeaderDigits = 19;  // fits in uint64 without overflow
}

bool IsValidUtf8(std::string_view s) {
  const auto* p = reinterpret_cast<const unsigned char*>(s.data());
  const unsigned char* end = p + s.size();
  while (p < end) {
    unsigned char c = *p;
    if (c < 0x80) {
      ++p;
      continue;
    }
    int n;
    uint32_t cp;
    if ((c & 0xE0) == 0xC0) {
      n = 1;
      cp = c & 0x1F;
    } else if ((c & 0xF0) == 0xE0) {
      n = 2;
      cp = c & 0x0F;
    } else if ((c & 0xF8) == 0xF0) {
      n = 3;
      cp = c & 0x07;
    } else {
      return false;
    }
    if (end - p <= n) return false;
    for (int i = 1; i <= n; ++i) {
      if ((p[i] & 0xC0) != 0x80) return false;
      cp = (cp << 6) | (p[i] & 0x3F);
    }
    if ((n == 1 && cp < 0x80) || (n == 2 && cp < 0x800) || (n == 3 && cp < 0x10000)) return false;
    if (cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return false;
    p += n + 1;
  }
  return true;
}

const char* FrameErrorName(FrameDecoder::Error error) {
  switch (error) {
    case FrameDecoder::Error::kNone: return "none";
    case FrameDecoder::Error::kMalformedHeader: return "malformed_frame";
    case FrameDecoder::Error::kTooLarge: return "message_too_large";
    case FrameDecoder::Error::kInvalidUtf8: return "invalid_utf8";
  }
  return "unknown";
}

void FrameDecoder::Compact() {
  if (pos_ == buffer_.size()) {
    buffer_.clear();
    pos_ = 0;
  } else if (pos_ > 4096 && pos_ > buffer_.size() / 2) {
    buffer_.erase(0, pos_);
    pos_ = 0;
  }
}

FrameDecoder::Result FrameDecoder::Next() {
  Result r;
  if (broken_) {
    r.state = State::kBad;
    r.error = broken_error_;
    r.fatal = true;
    return r;
  }
  auto fail = [&](Error e) {
    broken_ = true;
    broken_error_ = e;
    r.state = State::kBad;
    r.error = e;
    r.fatal = true;
    return r;
  };
  size_t i = pos_;
  const size_t n = buffer_.size();
  while (i < n && (buffer_[i] == ' ' || buffer_[i] == '\n' || buffer_[i] == '\r' ||
                   buffer_[i] == '\t')) {
    ++i;
  }
  if (i == n) {
    pos_ = i;
    Compact();
    return r;  // need more
  }
  uint64_t count = 0;
  size_t digits = 0;
  while (i < n && buffer_[i] >= '0' && buffer_[i] <= '9') {
    if (++digits > kMaxHeaderDigits) return fail(Error::kMalformedHeader);
    count = count * 10 + static_cast<uint64_t>(buffer_[i] - '0');
    if (count > max_message_bytes_) return fail(Error::kTooLarge);
    ++i;
  }
  if (i == n) return r;  // header incomplete
  if (digits == 0 || buffer_[i] != '.') return fail(Error::kMalformedHeader);
  ++i;
  if (i == n) return r;
  if (buffer_[i] != '\n') return fail(Error::kMalformedHeader);
  ++i;
  if (n - i < count) return r;  // body incomplete
  std::string_view body(buffer_.data() + i, count);
  pos_ = i + count;
  if (!IsValidUtf8(body)) {
    r.state = State::kBad;
    r.error = Error::kInvalidUtf8;
    Compact();
    return r;
  }
  r.state = State::kGood;
  r.message.assign(body);
  Compact();
  return r;
}

std::string EncodeFrame(std::string_view body) {
  std::string out = std::to_string(body.size());
  out += ".\n";
  out.append(body);
  return out;
}

}  // namespace scenekb::server
