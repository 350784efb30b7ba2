// DecodePng against two independent references: images whose PNG bytes are
// built here row filter by row filter (the truth is the image we started
// from), and OpenCV's own decoder on PNGs written by cv::imencode at several
// compression levels and strategies. Damaged files give a Corrupt status,
// forms left to OpenCV give nullopt.
#include "scenekb/perception/frames/png_decode.h"

#include <gtest/gtest.h>
#include <libdeflate.h>

#include <array>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <string>
#include <vector>

namespace scenekb::perception {
namespace {

using Bytes = std::vector<uint8_t>;

void PutBe32(Bytes* out, uint32_t v) {
  for (int s = 24; s >= 0; s -= 8) out->push_back(static_cast<uint8_t>(v >> s));
}

void PutChunk(Bytes* out, const char* type, const Bytes& body) {
  PutBe32(out, static_cast<uint32_t>(body.size()));
  Bytes typed(type, type + 4);
  typed.insert(typed.end(), body.begin(), body.end());
  out->insert(out->end(), typed.begin(), typed.end());
  PutBe32(out, libdeflate_crc32(0, typed.data(), typed.size()));
}

uint8_t PaethRef(int a, int b, int c) {
  int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
  return static_cast<uint8_t>(pa <= pb && pa <= pc ? a : pb <= pc ? b : c);
}

// A PNG of `m` (8UC1/3/4 or 16UC1, BGR order as OpenCV keeps it) whose row
// y is filtered with filters[y % filters.size()], split into IDAT chunks of
// `idat_size` bytes.
Bytes EncodePng(const cv::Mat& m, const std::vector<int>& filters, size_t idat_size = 8192) {
  const int channels = m.channels();
  const int bytes_per_sample = m.depth() == CV_16U ? 2 : 1;
  const size_t bpp = static_cast<size_t>(channels * bytes_per_sample);
  const size_t row_bytes = bpp * static_cast<size_t>(m.cols);
  // Raw PNG rows: RGB(A) order, big-endian samples.
  std::vector<Bytes> rows(static_cast<size_t>(m.rows), Bytes(row_bytes));
  for (int y = 0; y < m.rows; ++y) {
    for (int x = 0; x < m.cols; ++x) {
      for (int c = 0; c < channels; ++c) {
        const int src_c = channels >= 3 && c < 3 ? 2 - c : c;  // BGR -> RGB
        uint8_t* dst = &rows[static_cast<size_t>(y)][(static_cast<size_t>(x) * channels + c) *
                                                     bytes_per_sample];
        if (bytes_per_sample == 2) {
          const uint16_t v = m.ptr<uint16_t>(y)[x * channels + src_c];
          dst[0] = static_cast<uint8_t>(v >> 8);
          dst[1] = static_cast<uint8_t>(v);
        } else {
          dst[0] = m.ptr<uint8_t>(y)[x * channels + src_c];
        }
      }
    }
  }
  Bytes filtered;
  for (size_t y = 0; y < rows.size(); ++y) {
    const int f = filters[y % filters.size()];
    filtered.push_back(static_cast<uint8_t>(f));
    for (size_t i = 0; i < row_bytes; ++i) {
      const int a = i >= bpp ? rows[y][i - bpp] : 0;
      const int b = y ? rows[y - 1][i] : 0;
      const int c = (y && i >= bpp) ? rows[y - 1][i - bpp] : 0;
      const int x = rows[y][i];
      int v = x;
      if (f == 1) v = x - a;
      if (f == 2) v = x - b;
      if (f == 3) v = x - ((a + b) >> 1);
      if (f == 4) v = x - PaethRef(a, b, c);
      filtered.push_back(static_cast<uint8_t>(v));
    }
  }
  libdeflate_compressor* comp = libdeflate_alloc_compressor(6);
  Bytes z(libdeflate_zlib_compress_bound(comp, filtered.size()));
  z.resize(libdeflate_zlib_compress(comp, filtered.data(), filtered.size(), z.data(), z.size()));
  libdeflate_free_compressor(comp);

  Bytes png = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  Bytes ihdr;
  PutBe32(&ihdr, static_cast<uint32_t>(m.cols));
  PutBe32(&ihdr, static_cast<uint32_t>(m.rows));
  const uint8_t color = channels == 1 ? 0 : channels == 3 ? 2 : 6;
  ihdr.insert(ihdr.end(), {static_cast<uint8_t>(8 * bytes_per_sample), color, 0, 0, 0});
  PutChunk(&png, "IHDR", ihdr);
  PutChunk(&png, "tEXt", Bytes{'C', 'o', 'm', 'm', 'e', 'n', 't', 0, 'x'});  // ancillary: skipped
  for (size_t off = 0; off < z.size(); off += idat_size) {
    PutChunk(&png, "IDAT", Bytes(z.begin() + static_cast<long>(off),
                                 z.begin() + static_cast<long>(std::min(z.size(), off + idat_size))));
  }
  PutChunk(&png, "IEND", {});
  return png;
}

cv::Mat RandomImage(int rows, int cols, int type, std::mt19937* rng, bool smooth) {
  cv::Mat m(rows, cols, type);
  const double top = CV_MAT_DEPTH(type) == CV_16U ? 65535 : 255;
  if (smooth) {  // a gradient plus a little noise, like a depth or color frame
    std::normal_distribution<double> noise(0, 2);
    for (int y = 0; y < rows; ++y) {
      for (int x = 0; x < cols * m.channels(); ++x) {
        double v = std::fmod(x * 3.1 + y * 1.7 + noise(*rng), top);
        if (CV_MAT_DEPTH(type) == CV_16U) {
          m.ptr<uint16_t>(y)[x] = static_cast<uint16_t>(std::max(0.0, v) * 200);
        } else {
          m.ptr<uint8_t>(y)[x] = static_cast<uint8_t>(std::max(0.0, v));
        }
      }
    }
  } else {
    cv::randu(m, cv::Scalar::all(0), cv::Scalar::all(top + 1));
  }
  return m;
}

bool Same(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::norm(a, b, cv::NORM_INF) == 0;
}

const std::array<int, 4> kTypes = {CV_8UC1, CV_8UC3, CV_8UC4, CV_16UC1};

TEST(DecodePng, EveryRowFilterGivesBackTheImage) {
  std::mt19937 rng(7);
  const std::vector<std::vector<int>> filter_sets = {{0}, {1}, {2}, {3}, {4}, {4, 3, 2, 1, 0}};
  for (int type : kTypes) {
    for (const auto& size : {cv::Size(1, 1), cv::Size(7, 3), cv::Size(64, 48)}) {
      for (const auto& filters : filter_sets) {
        for (bool smooth : {false, true}) {
          const cv::Mat m = RandomImage(size.height, size.width, type, &rng, smooth);
          const Bytes png = EncodePng(m, filters, /*idat_size=*/500);
          auto decoded = DecodePng(png.data(), png.size());
          ASSERT_TRUE(decoded.has_value());
          ASSERT_TRUE(decoded->ok()) << decoded->status().ToString();
          EXPECT_TRUE(Same(decoded->value(), m))
              << "type " << type << " size " << size << " filter " << filters[0];
          // OpenCV reads the same bytes the same way: the encoder here is right.
          const cv::Mat cv_decoded = cv::imdecode(png, cv::IMREAD_UNCHANGED);
          EXPECT_TRUE(Same(cv_decoded, m)) << "OpenCV disagrees with the test's encoder";
        }
      }
    }
  }
}

TEST(DecodePng, EqualsOpenCvOnItsOwnPngs) {
  std::mt19937 rng(11);
  for (int type : kTypes) {
    for (bool smooth : {false, true}) {
      const cv::Mat m = RandomImage(240, 320, type, &rng, smooth);
      for (int level : {0, 1, 3, 9}) {
        for (int strategy : {cv::IMWRITE_PNG_STRATEGY_DEFAULT, cv::IMWRITE_PNG_STRATEGY_FILTERED,
                             cv::IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY, cv::IMWRITE_PNG_STRATEGY_RLE}) {
          std::vector<uint8_t> png;
          ASSERT_TRUE(cv::imencode(".png", m, png,
                                   {cv::IMWRITE_PNG_COMPRESSION, level,
                                    cv::IMWRITE_PNG_STRATEGY, strategy}));
          auto decoded = DecodePng(png.data(), png.size());
          ASSERT_TRUE(decoded.has_value());
          ASSERT_TRUE(decoded->ok()) << decoded->status().ToString();
          EXPECT_TRUE(Same(decoded->value(), cv::imdecode(png, cv::IMREAD_UNCHANGED)))
              << "type " << type << " level " << level << " strategy " << strategy;
          EXPECT_TRUE(Same(decoded->value(), m));
        }
      }
    }
  }
}

TEST(DecodePng, DamagedFilesAreCorruptNeverACrash) {
  std::mt19937 rng(3);
  const cv::Mat m = RandomImage(48, 64, CV_8UC3, &rng, true);
  const Bytes png = EncodePng(m, {4, 1, 2, 3}, 300);
  int corrupt = 0;
  for (size_t cut = 9; cut < png.size(); cut += 37) {  // truncated anywhere after the signature
    auto r = DecodePng(png.data(), cut);
    ASSERT_TRUE(r.has_value());
    EXPECT_FALSE(r->ok()) << "cut at " << cut;
    if (!r->ok()) {
      EXPECT_EQ(r->status().code(), Status::Code::kCorrupt) << r->status().ToString();
      ++corrupt;
    }
  }
  EXPECT_GT(corrupt, 10);
  for (size_t at = 40; at < png.size(); at += 97) {  // one flipped bit: a chunk CRC fails
    Bytes bad = png;
    bad[at] ^= 0x10;
    auto r = DecodePng(bad.data(), bad.size());
    ASSERT_TRUE(r.has_value());
    EXPECT_FALSE(r->ok()) << "flipped byte " << at;
  }
  // A filter type outside 0..4 with intact CRCs.
  Bytes bad_filter = EncodePng(m, {5});
  auto r = DecodePng(bad_filter.data(), bad_filter.size());
  ASSERT_TRUE(r.has_value());
  ASSERT_FALSE(r->ok());
  EXPECT_NE(r->status().message().find("filter"), std::string::npos) << r->status().ToString();
}

TEST(DecodePng, OtherFormsAreLeftToOpenCv) {
  std::mt19937 rng(5);
  const std::string not_png = "GIF89a not a png at all";
  EXPECT_FALSE(DecodePng(reinterpret_cast<const uint8_t*>(not_png.data()), not_png.size()));
  std::vector<uint8_t> png;
  ASSERT_TRUE(cv::imencode(".png", RandomImage(8, 8, CV_16UC3, &rng, false), png));
  EXPECT_FALSE(DecodePng(png.data(), png.size())) << "16-bit color is OpenCV's";
  ASSERT_TRUE(cv::imencode(".png", RandomImage(8, 8, CV_8UC1, &rng, false), png,
                           {cv::IMWRITE_PNG_BILEVEL, 1}));
  EXPECT_FALSE(DecodePng(png.data(), png.size())) << "1-bit gray is OpenCV's";
}

}  // namespace
}  // namespace scenekb::perception
