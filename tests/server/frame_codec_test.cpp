#include "scenekb/server/frame_codec.h"

#include <gtest/gtest.h>

#include <random>
#include <string>

namespace scenekb::server {
namespace {

using State = FrameDecoder::State;
using Error = FrameDecoder::Error;

TEST(FrameCodec, EncodesByteCountInUtf8Bytes) {
  EXPECT_EQ(EncodeFrame("hello.\n"), "7.\nhello.\n");
  // '≠' is three bytes in UTF-8: the count is bytes, not characters (MQI 1.0).
  EXPECT_EQ(EncodeFrame("\xE2\x89\xA0.\n"), "5.\n\xE2\x89\xA0.\n");
  EXPECT_EQ(EncodeFrame(""), "0.\n");
}

TEST(FrameCodec, DecodesOneFrame) {
  FrameDecoder d(1024);
  d.Feed("12.\nrun(true,1).");
  auto r = d.Next();
  ASSERT_EQ(r.state, State::kGood);
  EXPECT_EQ(r.message, "run(true,1).");
  EXPECT_EQ(d.Next().state, State::kNeedMore);
  EXPECT_EQ(d.buffered(), 0u);
}

TEST(FrameCodec, SplitAtEveryByte) {
  const std::string wire = EncodeFrame("run(member(X, [1, \xC2\xA9, \xE2\x89\xA0]), -1).\n");
  for (size_t cut = 0; cut <= wire.size(); ++cut) {
    FrameDecoder d(1024);
    d.Feed(wire.substr(0, cut));
    auto r = d.Next();
    if (cut < wire.size()) {
      ASSERT_EQ(r.state, State::kNeedMore) << "cut " << cut;
      d.Feed(wire.substr(cut));
      r = d.Next();
    }
    ASSERT_EQ(r.state, State::kGood) << "cut " << cut;
    EXPECT_EQ(r.message, "run(member(X, [1, \xC2\xA9, \xE2\x89\xA0]), -1).\n");
  }
}

TEST(FrameCodec, ByteByByte) {
  const std::string wire = EncodeFrame("a.\n") + EncodeFrame("bb.\n");
  FrameDecoder d(1024);
  std::vector<std::string> got;
  for (char c : wire) {
    d.Feed(std::string(1, c));
    for (auto r = d.Next(); r.state == State::kGood; r = d.Next()) got.push_back(r.message);
  }
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0], "a.\n");
  EXPECT_EQ(got[1], "bb.\n");
}

TEST(FrameCodec, SeveralFramesInOneRead) {
  FrameDecoder d(1024);
  d.Feed(EncodeFrame("one.\n") + EncodeFrame("two.\n") + EncodeFrame("three.\n") + "4.\nfo");
  std::vector<std::string> got;
  for (auto r = d.Next(); r.state == State::kGood; r = d.Next()) got.push_back(r.message);
  EXPECT_EQ(got, (std::vector<std::string>{"one.\n", "two.\n", "three.\n"}));
  d.Feed("ur");
  auto r = d.Next();
  ASSERT_EQ(r.state, State::kGood);
  EXPECT_EQ(r.message, "four");
}

TEST(FrameCodec, LeadingWhitespaceBeforeHeaderIsSkipped) {
  FrameDecoder d(1024);
  d.Feed("\n  3.\nab.");
  auto r = d.Next();
  ASSERT_EQ(r.state, State::kGood);
  EXPECT_EQ(r.message, "ab.");
}

TEST(FrameCodec, WrongByteCountIsDetectedAsGarbageNextFrame) {
  // Announces 3 bytes but sends 5: the first frame takes 3, the rest is
  // not a header.
  FrameDecoder d(1024);
  d.Feed("3.\nabcde.\n");
  auto r = d.Next();
  ASSERT_EQ(r.state, State::kGood);
  EXPECT_EQ(r.message, "abc");
  r = d.Next();
  EXPECT_EQ(r.state, State::kBad);
  EXPECT_EQ(r.error, Error::kMalformedHeader);
  EXPECT_TRUE(r.fatal);
}

TEST(FrameCodec, ShortBodyWaitsForMore) {
  FrameDecoder d(1024);
  d.Feed("10.\nabc");
  EXPECT_EQ(d.Next().state, State::kNeedMore);
  EXPECT_EQ(d.Next().state, State::kNeedMore);
}

TEST(FrameCodec, GarbageHeaders) {
  for (const char* bad : {"abc.\n", "12x.\n", ".\nfoo", "12\nfoo", "12.x", "-3.\nabc", "1 2.\n"}) {
    FrameDecoder d(1024);
    d.Feed(bad);
    auto r = d.Next();
    EXPECT_EQ(r.state, State::kBad) << bad;
    EXPECT_EQ(r.error, Error::kMalformedHeader) << bad;
    EXPECT_TRUE(r.fatal);
    // Sticky: the stream cannot be resynchronised.
    d.Feed(EncodeFrame("ok."));
    EXPECT_EQ(d.Next().state, State::kBad);
  }
}

TEST(FrameCodec, OversizeIsRefusedFromTheHeaderAlone) {
  FrameDecoder d(100);
  d.Feed("101.\n");
  auto r = d.Next();
  EXPECT_EQ(r.state, State::kBad);
  EXPECT_EQ(r.error, Error::kTooLarge);
  EXPECT_TRUE(r.fatal);
  FrameDecoder d2(100);
  d2.Feed("99999999999999999999999999.\n");  // also overflows 64 bits
  EXPECT_EQ(d2.Next().error, Error::kTooLarge);
  FrameDecoder d3(100);
  d3.Feed("100.\n");
  EXPECT_EQ(d3.Next().state, State::kNeedMore);
}

TEST(FrameCodec, InvalidUtf8IsReportedAndTheStreamContinues) {
  FrameDecoder d(1024);
  d.Feed(EncodeFrame("a\xFF\xFE.") + EncodeFrame("\xC0\xAF.") + EncodeFrame("\xED\xA0\x80.") +
         EncodeFrame("\xE2\x89") + EncodeFrame("good."));
  for (int i = 0; i < 4; ++i) {
    auto r = d.Next();
    EXPECT_EQ(r.state, State::kBad) << i;
    EXPECT_EQ(r.error, Error::kInvalidUtf8) << i;
    EXPECT_FALSE(r.fatal) << i;
  }
  auto r = d.Next();
  ASSERT_EQ(r.state, State::kGood);
  EXPECT_EQ(r.message, "good.");
}

TEST(FrameCodec, Utf8Validator) {
  EXPECT_TRUE(IsValidUtf8("plain ascii"));
  EXPECT_TRUE(IsValidUtf8("\xC2\xA9 \xE2\x89\xA0 \xF0\x9F\x98\x80"));
  EXPECT_FALSE(IsValidUtf8("\x80"));
  EXPECT_FALSE(IsValidUtf8("\xC2"));
  EXPECT_FALSE(IsValidUtf8("\xF4\x90\x80\x80"));  // > U+10FFFF
  EXPECT_FALSE(IsValidUtf8("\xE0\x80\xAF"));      // overlong
}

TEST(FrameCodec, RandomBytesNeverCrash) {
  std::mt19937 rng(42);
  for (int round = 0; round < 2000; ++round) {
    FrameDecoder d(64);
    std::string junk(rng() % 200, '\0');
    for (auto& c : junk) c = static_cast<char>(rng() % 256);
    if (round % 3 == 0) junk = std::to_string(rng() % 80) + ".\n" + junk;
    size_t pos = 0;
    int frames = 0;
    while (pos < junk.size()) {
      size_t n = 1 + rng() % 17;
      d.Feed(std::string_view(junk).substr(pos, n));
      pos += n;
      for (;;) {
        auto r = d.Next();
        if (r.state == State::kNeedMore) break;
        if (r.state == State::kGood) {
          EXPECT_LE(r.message.size(), 64u);
          ++frames;
        }
        if (r.fatal) break;
      }
    }
    EXPECT_LE(frames, 200);
  }
}

}  // namespace
}  // namespace scenekb::server
