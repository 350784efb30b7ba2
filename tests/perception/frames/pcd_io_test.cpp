// ReadPcdFrame's fast paths (DATA binary / binary_compressed read in place,
// pcd_lzf.cpp's LZF decoder) against the generic path (pcl::PCDReader::read
// and PCL's lzfDecompress): every output byte and every error Status must be
// the same, on clouds PCL writes with various fields and types, on the real
// mOSD captures, and on truncated and bit-flipped files.
#include "scenekb/perception/frames/pcd_io.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <opencv2/core.hpp>
#include <random>
#include <string>
#include <vector>

#include "../../../perception/frames/src/pcd_internal.h"
#include "support/data.h"

namespace scenekb::perception {
namespace {

namespace fs = std::filesystem;
using internal::PcdFieldSpec;
using internal::PcdFormat;
using internal::PcdReadPath;

class TempDir {
 public:
  TempDir() {
    path_ = fs::temp_directory_path() /
            ("scenekb_pcd_io_" + std::to_string(::getpid()) + "_" + std::to_string(counter_++));
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  std::string file(const std::string& name) const { return (path_ / name).string(); }

 private:
  static inline int counter_ = 0;
  fs::path path_;
};

bool SameBytes(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return false;
  for (int r = 0; r < a.rows; ++r) {
    if (std::memcmp(a.ptr(r), b.ptr(r), a.cols * a.elemSize()) != 0) return false;
  }
  return true;
}

bool SameDouble(double a, double b) { return std::memcmp(&a, &b, sizeof(double)) == 0; }

// Both results equal: the same Status, or PcdFrames equal byte for byte.
void ExpectSame(const Result<PcdFrame>& fast, const Result<PcdFrame>& generic,
                const std::string& what) {
  SCOPED_TRACE(what);
  ASSERT_EQ(fast.ok(), generic.ok())
      << "fast: " << fast.status().ToString() << "\ngeneric: " << generic.status().ToString();
  if (!fast.ok()) {
    EXPECT_EQ(fast.status().code(), generic.status().code());
    EXPECT_EQ(fast.status().message(), generic.status().message());
    return;
  }
  const Frame &a = fast->frame, &b = generic->frame;
  EXPECT_TRUE(SameBytes(a.depth, b.depth)) << "depth differs";
  EXPECT_TRUE(SameBytes(a.color, b.color)) << "color differs";
  EXPECT_TRUE(SameBytes(fast->labels, generic->labels)) << "labels differ";
  EXPECT_TRUE(SameDouble(a.intrinsics.fx, b.intrinsics.fx)) << a.intrinsics.fx;
  EXPECT_TRUE(SameDouble(a.intrinsics.fy, b.intrinsics.fy)) << a.intrinsics.fy;
  EXPECT_TRUE(SameDouble(a.intrinsics.cx, b.intrinsics.cx)) << a.intrinsics.cx;
  EXPECT_TRUE(SameDouble(a.intrinsics.cy, b.intrinsics.cy)) << a.intrinsics.cy;
  EXPECT_EQ(a.intrinsics.width, b.intrinsics.width);
  EXPECT_EQ(a.intrinsics.height, b.intrinsics.height);
  EXPECT_TRUE(SameDouble(fast->intrinsics_fit_rms_px, generic->intrinsics_fit_rms_px));
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.stamp_ns, b.stamp_ns);
}

// True when the PCD header at `path` says HEIGHT 1 (an unorganized cloud).
bool HeaderSaysUnorganized(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::string line;
  while (std::getline(in, line) && line.rfind("DATA", 0) != 0) {
    if (line.rfind("HEIGHT ", 0) == 0) return std::stoi(line.substr(7)) == 1;
  }
  return false;
}

// Reads `path` both ways, checks they agree and that the fast one took `path`.
Result<PcdFrame> ReadBothWays(const std::string& path, PcdReadPath expected) {
  PcdReadPath used = PcdReadPath::kNone;
  auto fast = internal::ReadPcdFrameVia(path, true, &used);
  auto generic = internal::ReadPcdFrameGeneric(path);
  ExpectSame(fast, generic, path);
  EXPECT_EQ(static_cast<int>(used), static_cast<int>(expected)) << path;
  return fast;
}

// A synthetic organized cloud, point-major, fields packed in spec order.
class CloudBuilder {
 public:
  CloudBuilder(std::vector<PcdFieldSpec> fields, int w, int h)
      : fields_(std::move(fields)), w_(w), h_(h) {
    for (const auto& f : fields_) {
      offsets_.push_back(step_);
      step_ += f.size * f.count;
    }
    data_.assign(static_cast<size_t>(step_) * w * h, 0);
  }
  // Sets element `e` of field `name` of point i from a double, in the field's type.
  void Set(size_t i, const std::string& name, double value, uint32_t e = 0) {
    const size_t k = Index(name);
    uint8_t* q = &data_[i * step_ + offsets_[k] + e * fields_[k].size];
    const PcdFieldSpec& f = fields_[k];
    auto put = [q](auto v) { std::memcpy(q, &v, sizeof(v)); };
    if (f.type == 'F') {
      if (f.size == 4) put(static_cast<float>(value));
      if (f.size == 8) put(value);
    } else if (f.type == 'U') {
      const uint64_t u = static_cast<uint64_t>(static_cast<int64_t>(value));  // -7 wraps
      if (f.size == 1) put(static_cast<uint8_t>(u));
      if (f.size == 2) put(static_cast<uint16_t>(u));
      if (f.size == 4) put(static_cast<uint32_t>(u));
    } else {
      const int64_t s = static_cast<int64_t>(value);
      if (f.size == 1) put(static_cast<int8_t>(s));
      if (f.size == 2) put(static_cast<int16_t>(s));
      if (f.size == 4) put(static_cast<int32_t>(s));
    }
  }
  // The raw 4 bytes of a packed color.
  void SetBits(size_t i, const std::string& name, uint32_t bits) {
    const size_t k = Index(name);
    std::memcpy(&data_[i * step_ + offsets_[k]], &bits, 4);
  }
  bool Has(const std::string& name) const {
    for (const auto& f : fields_) {
      if (f.name == name) return true;
    }
    return false;
  }
  Status Write(const std::string& path, PcdFormat format) const {
    return internal::WritePclCloud(path, fields_, w_, h_, data_, format);
  }
  int width() const { return w_; }
  int height() const { return h_; }

 private:
  size_t Index(const std::string& name) const {
    for (size_t k = 0; k < fields_.size(); ++k) {
      if (fields_[k].name == name) return k;
    }
    ADD_FAILURE() << "no field " << name;
    return 0;
  }
  std::vector<PcdFieldSpec> fields_;
  std::vector<uint32_t> offsets_;
  uint32_t step_ = 0;
  int w_, h_;
  std::vector<uint8_t> data_;
};

// Points on a camera model (fx = fy = 200, centre pixel) with NaN holes,
// zero points, negative and infinite depth, random colors and labels
// (including labels outside int32 as uint32, negative as int32).
void FillScene(CloudBuilder* c, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> depth(0.4, 3.0), unit(0, 1);
  const double f = 200, cx = (c->width() - 1) / 2.0, cy = (c->height() - 1) / 2.0;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (int v = 0; v < c->height(); ++v) {
    for (int u = 0; u < c->width(); ++u) {
      const size_t i = static_cast<size_t>(v) * c->width() + u;
      double z = depth(rng), x = (u - cx) * z / f, y = (v - cy) * z / f;
      const double r = unit(rng);
      if (r < 0.2) {
        x = y = z = nan;
      } else if (r < 0.25) {
        x = y = z = 0;
      } else if (r < 0.27) {
        z = -z;
      } else if (r < 0.28) {
        z = std::numeric_limits<double>::infinity();
      } else if (r < 0.29) {
        x = nan;
      }
      c->Set(i, "x", x);
      c->Set(i, "y", y);
      c->Set(i, "z", z);
      for (const char* color : {"rgb", "rgba"}) {
        if (c->Has(color)) c->SetBits(i, color, static_cast<uint32_t>(rng()));
      }
      if (c->Has("label")) {
        const double l = unit(rng) < 0.05 ? (unit(rng) < 0.5 ? 4294967295.0 : -7.0)
                                          : static_cast<double>(rng() % 60);
        c->Set(i, "label", l);
      }
      if (c->Has("normal")) {
        for (uint32_t e = 0; e < 3; ++e) c->Set(i, "normal", unit(rng), e);
      }
      if (c->Has("intensity")) c->Set(i, "intensity", rng() % 65536);
    }
  }
}

struct Layout {
  const char* name;
  std::vector<PcdFieldSpec> fields;
};

std::vector<Layout> Layouts() {
  const PcdFieldSpec x{"x"}, y{"y"}, z{"z"};
  return {
      {"xyz", {x, y, z}},
      {"xyz_rgb_float", {x, y, z, {"rgb", 'F', 4, 1}}},
      {"xyz_rgba_label (PointXYZRGBL)", {x, y, z, {"rgba", 'U', 4, 1}, {"label", 'U', 4, 1}}},
      {"label_xyz_rgba (mOSD)", {{"label", 'U', 4, 1}, x, y, z, {"rgba", 'U', 4, 1}}},
      {"xyz_f64_label_i32",
       {{"x", 'F', 8, 1},
        {"y", 'F', 8, 1},
        {"z", 'F', 8, 1},
        {"label", 'I', 4, 1},
        {"rgb", 'I', 4, 1}}},
      {"extra fields, u8 label, u16",
       {{"normal", 'F', 4, 3}, x, {"intensity", 'U', 2, 1}, y, z, {"label", 'U', 1, 1}}},
      {"i16 label, rgba count 2", {x, y, z, {"label", 'I', 2, 1}, {"rgba", 'U', 4, 2}}},
      {"padding (_) like PointXYZ", {x, y, z, {"_", 'U', 1, 4}, {"rgba", 'U', 4, 1}}},
  };
}

TEST(PcdIoFast, EqualsGenericOnPclWrittenClouds) {
  TempDir dir;
  int n = 0;
  for (const Layout& layout : Layouts()) {
    for (auto [w, h] : {std::pair{64, 48}, std::pair{33, 7}}) {
      CloudBuilder cloud(layout.fields, w, h);
      FillScene(&cloud, 17 + n);
      const bool padding = cloud.Has("_");
      Result<PcdFrame> binary = Status::NotFound("not read yet");
      for (PcdFormat format :
           {PcdFormat::kBinaryCompressed, PcdFormat::kBinary, PcdFormat::kAscii}) {
        const std::string path = dir.file("c" + std::to_string(n++) + ".pcd");
        ASSERT_TRUE(cloud.Write(path, format).ok()) << layout.name;
        SCOPED_TRACE(std::string(layout.name) + " " + std::to_string(static_cast<int>(format)));
        // Whatever PCL writes for padding in compressed data, the generic
        // path reads it (the fast one only without "_" fields).
        PcdReadPath expected = format == PcdFormat::kAscii    ? PcdReadPath::kGeneric
                               : format == PcdFormat::kBinary ? PcdReadPath::kBinary
                                                              : PcdReadPath::kCompressed;
        PcdReadPath used = PcdReadPath::kNone;
        auto fast = internal::ReadPcdFrameVia(path, true, &used);
        ExpectSame(fast, internal::ReadPcdFrameGeneric(path), path);
        if (!(padding && format == PcdFormat::kBinaryCompressed)) {
          EXPECT_EQ(static_cast<int>(used), static_cast<int>(expected));
        }
        ASSERT_TRUE(fast.ok()) << fast.status().ToString();
        // The content, not just agreement: depth is z where valid.
        EXPECT_GT(cv::countNonZero(fast->frame.depth == fast->frame.depth), w * h / 2);
        if (w == 64) {
          EXPECT_NEAR(fast->frame.intrinsics.fx, 200.0, 0.01);
        }
        EXPECT_EQ(fast->labels.empty(), !cloud.Has("label"));
        // The ASCII text PCL wrote reads as its binary bytes do: the same
        // colours and labels, depth to the printed digits.
        if (format == PcdFormat::kBinary) binary = fast;
        if (format == PcdFormat::kAscii) {
          ASSERT_TRUE(binary.ok());
          EXPECT_TRUE(SameBytes(fast->frame.color, binary->frame.color)) << "ascii colors";
          EXPECT_TRUE(SameBytes(fast->labels, binary->labels)) << "ascii labels";
          cv::Mat a = fast->frame.depth, b = binary->frame.depth;
          EXPECT_TRUE(SameBytes(a == a, b == b)) << "ascii valid depth";
          cv::Mat diff;
          cv::absdiff(a, b, diff);
          diff.setTo(0, a != a);
          double worst = 0;
          cv::minMaxLoc(diff, nullptr, &worst);
          EXPECT_LT(worst, 1e-5) << "ascii depth";
        }
      }
    }
  }
}

TEST(PcdIoFast, EqualsGenericOnWritePcdFrameAndRealCaptures) {
  TempDir dir;
  Frame frame;
  frame.intrinsics = Intrinsics{};
  frame.depth = cv::Mat(480, 640, CV_32FC1, cv::Scalar(1.25f));
  frame.depth(cv::Rect(0, 0, 640, 100)).setTo(std::numeric_limits<float>::quiet_NaN());
  frame.depth(cv::Rect(300, 200, 40, 40)).setTo(0.7f);
  frame.color = cv::Mat(480, 640, CV_8UC3, cv::Scalar(10, 200, 30));
  cv::Mat labels(480, 640, CV_32SC1, cv::Scalar(21));
  ASSERT_TRUE(WritePcdFrame(dir.file("w.pcd"), frame, labels).ok());
  auto r = ReadBothWays(dir.file("w.pcd"), PcdReadPath::kCompressed);
  ASSERT_TRUE(r.ok());
  EXPECT_NEAR(r->frame.intrinsics.fx, 525.0, 0.01);
  EXPECT_EQ(r->labels.at<int32_t>(250, 320), 21);

  SCENEKB_REQUIRE_DATA(mosd, "mosd");
  int files = 0;
  for (const auto& e : fs::directory_iterator(mosd)) {
    if (e.path().extension() != ".pcd") continue;
    ++files;
    // SOURCE.md: test43 and test56 are unorganized (N x 1) clouds: the
    // generic reader projects them onto the 640x480 grid of the default
    // intrinsics (SOURCE.md's), both readers giving the same answer.
    const bool organized = !HeaderSaysUnorganized(e.path().string());
    auto m = ReadBothWays(e.path().string(),
                          organized ? PcdReadPath::kCompressed : PcdReadPath::kGeneric);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    EXPECT_NEAR(m->frame.intrinsics.fx, 525.0, 0.05);  // SOURCE.md
    EXPECT_EQ(m->frame.depth.size(), cv::Size(640, 480)) << e.path();
    EXPECT_FALSE(m->labels.empty());
    if (!organized) {
      // The points came from that grid: they land on distinct pixels (a
      // z-buffer keeps one where two meet), every valid pixel labelled, and
      // the table (labels 1-9) and some objects (>= 20) both present.
      int valid = 0, labelled = 0, table = 0, objects = 0;
      for (int v = 0; v < 480; ++v) {
        for (int u = 0; u < 640; ++u) {
          if (!(m->frame.depth.at<float>(v, u) > 0)) continue;
          const int l = m->labels.at<int32_t>(v, u);
          ++valid;
          labelled += l > 0;
          table += l >= 1 && l <= 9;
          objects += l >= 20;
        }
      }
      EXPECT_GT(valid, 100000) << e.path();
      EXPECT_EQ(labelled, valid) << e.path();
      EXPECT_GT(table, valid / 4) << e.path();
      EXPECT_GT(objects, valid / 20) << e.path();
    }
  }
  EXPECT_GE(files, 8);  // at least the 8 scenes of SOURCE.md's first table
}

// A small binary_compressed file and where its data starts.
std::string SmallCompressedPcd(const TempDir& dir, size_t* data_start) {
  CloudBuilder cloud({{"label", 'U', 4, 1}, {"x"}, {"y"}, {"z"}, {"rgba", 'U', 4, 1}}, 40, 30);
  FillScene(&cloud, 5);
  const std::string path = dir.file("small.pcd");
  EXPECT_TRUE(cloud.Write(path, PcdFormat::kBinaryCompressed).ok());
  std::ifstream in(path, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string tag = "DATA binary_compressed\n";
  *data_start = bytes.find(tag) + tag.size();
  return bytes;
}

void WriteBytes(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary | std::ios::trunc) << bytes;
}

TEST(PcdIoFast, TruncatedAndBitFlippedFilesGiveTheSameStatus) {
  TempDir dir;
  size_t data_start = 0;
  const std::string good = SmallCompressedPcd(dir, &data_start);
  ASSERT_GT(good.size(), data_start + 100);
  const std::string path = dir.file("bad.pcd");
  std::mt19937 rng(99);
  int errors = 0, frames = 0;
  auto check = [&](const std::string& bytes, const std::string& what) {
    WriteBytes(path, bytes);
    auto fast = internal::ReadPcdFrameVia(path, true, nullptr);
    ExpectSame(fast, internal::ReadPcdFrameGeneric(path), what);
    if (fast.ok()) {
      ++frames;
    } else {
      ++errors;
      EXPECT_THAT(fast.status().message(), ::testing::HasSubstr("bad.pcd"));
    }
  };
  // Truncations: every length around the size fields, then random ones.
  for (size_t len = data_start; len < data_start + 12; ++len) {
    check(good.substr(0, len), "cut at " + std::to_string(len));
  }
  for (int k = 0; k < 60; ++k) {
    const size_t len = data_start + rng() % (good.size() - data_start);
    check(good.substr(0, len), "cut at " + std::to_string(len));
  }
  // Bit flips and byte changes in the data (sizes and LZF stream).
  for (int k = 0; k < 400; ++k) {
    std::string bad = good;
    const int changes = 1 + static_cast<int>(rng() % 3);
    for (int c = 0; c < changes; ++c) {
      const size_t at = data_start + (k < 32 ? rng() % 8 : rng() % (good.size() - data_start));
      if (rng() % 2) {
        bad[at] = static_cast<char>(bad[at] ^ (1 << (rng() % 8)));
      } else {
        bad[at] = static_cast<char>(rng());
      }
    }
    check(bad, "mutation " + std::to_string(k));
  }
  // Trailing garbage after valid data is ignored by both.
  check(good + std::string(50, '\x7f'), "trailing bytes");
  EXPECT_GT(errors, 50);  // most damage is detected...
  EXPECT_GT(frames, 1);   // ...some (e.g. in a color byte) is just different data
}

TEST(PcdIoFast, DamagedBinaryAndHeadersGiveTheSameStatus) {
  TempDir dir;
  CloudBuilder cloud({{"x"}, {"y"}, {"z"}, {"rgba", 'U', 4, 1}}, 20, 10);
  FillScene(&cloud, 3);
  ASSERT_TRUE(cloud.Write(dir.file("b.pcd"), PcdFormat::kBinary).ok());
  std::ifstream in(dir.file("b.pcd"), std::ios::binary);
  const std::string good((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string path = dir.file("bad.pcd");
  // (PCL pads binary files to a page: cut into the 20x10x16 bytes of data.)
  const size_t data_end = good.find("DATA binary\n") + 12 + 20 * 10 * 16;
  ASSERT_LE(data_end, good.size());
  for (size_t len : {data_end - 1, data_end - 16, data_end - 1600}) {
    WriteBytes(path, good.substr(0, len));
    auto fast = internal::ReadPcdFrameVia(path, true, nullptr);
    ASSERT_FALSE(fast.ok());
    EXPECT_EQ(fast.status().code(), Status::Code::kCorrupt);
    ExpectSame(fast, internal::ReadPcdFrameGeneric(path), "binary cut");
  }
  // Header edits: width 1 (not organized, found after the data is read),
  // a field of 8-byte floats declared as 4 (layout changes), a COUNT of 0.
  const std::string edits[][2] = {
      {"WIDTH 20\nHEIGHT 10", "WIDTH 1\nHEIGHT 200"},
      {"HEIGHT 10", "HEIGHT 1"},
      {"SIZE 4 4 4 4", "SIZE 4 4 8 4"},
      {"COUNT 1 1 1 1", "COUNT 1 1 1 0"},
      {"TYPE F F F U", "TYPE F F F F"},
      {"TYPE F F F U", "TYPE F F F X"},
  };
  for (const auto& e : edits) {
    std::string bad = good;
    const size_t at = bad.find(e[0]);
    ASSERT_NE(at, std::string::npos) << e[0];
    bad.replace(at, e[0].size(), e[1]);
    WriteBytes(path, bad);
    ExpectSame(internal::ReadPcdFrameVia(path, true, nullptr), internal::ReadPcdFrameGeneric(path),
               e[1]);
  }
}

// The LZF decoder against PCL's on valid streams (every copy path: runs of
// period 1..20, short and long references, literals) and on damaged ones.
TEST(PcdIoFast, LzfDecoderMatchesPcl) {
  std::mt19937 rng(7);
  std::vector<std::vector<uint8_t>> inputs;
  for (int period : {1, 2, 3, 4, 5, 7, 8, 12, 16, 20}) {
    std::vector<uint8_t> v(3000);
    for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<uint8_t>(i % period * 37 + 1);
    inputs.push_back(v);
  }
  {
    std::vector<uint8_t> v(20000);  // mixed: runs, noise, repeats
    for (size_t i = 0; i < v.size(); ++i) {
      const size_t block = i / 300 % 4;
      v[i] = block == 0   ? 0
             : block == 1 ? static_cast<uint8_t>(rng())
                          : static_cast<uint8_t>(i % 9);
    }
    inputs.push_back(v);
  }
  {
    std::vector<uint8_t> v(5000);
    for (auto& b : v) b = static_cast<uint8_t>(rng());
    inputs.push_back(v);
  }
  inputs.push_back({42});
  int compared = 0;
  for (const auto& in : inputs) {
    std::vector<uint8_t> packed(in.size() * 2 + 64);
    const size_t n = internal::PclLzfCompress(in.data(), in.size(), packed.data(), packed.size());
    ASSERT_GT(n, 0u);
    packed.resize(n);
    for (int trial = 0; trial < 60; ++trial) {
      std::vector<uint8_t> stream = packed;
      size_t out_len = in.size();
      if (trial == 1) out_len = in.size() - 1;  // output too small
      if (trial == 2) out_len = in.size() + 40;
      if (trial >= 3) {
        const size_t at = rng() % stream.size();
        stream[at] = static_cast<uint8_t>(trial % 2 ? stream[at] ^ (1 << (rng() % 8)) : rng());
        if (trial % 7 == 0) stream.resize(rng() % stream.size());
      }
      std::vector<uint8_t> mine(out_len + 1, 0xAB), pcl(out_len + 1, 0xCD);
      const size_t a = internal::LzfDecompress(stream.data(), stream.size(), mine.data(), out_len);
      // (PCL's reads a byte of an empty stream.)
      const size_t b = stream.empty() ? 0
                                      : internal::PclLzfDecompress(stream.data(), stream.size(),
                                                                   pcl.data(), out_len);
      ASSERT_EQ(a, b) << "input " << compared << " trial " << trial;
      ASSERT_EQ(mine[out_len], 0xAB) << "wrote past the output";
      if (a > 0) {
        ASSERT_EQ(0, std::memcmp(mine.data(), pcl.data(), a));
      }
      if (trial == 0) {
        ASSERT_EQ(0, std::memcmp(mine.data(), in.data(), in.size()));
      }
      ++compared;
    }
  }
  EXPECT_EQ(internal::LzfDecompress(nullptr, 0, nullptr, 0), 0u);
}

// A tiny header declaring 68M points (the PCD fuzzer's find): refused before
// PCL's readHeader allocates gigabytes for them, by both readers alike.
TEST(PcdIoFast, HeaderDeclaringFarMorePointsThanTheFileHoldsIsCorrupt) {
  TempDir dir;
  const std::string path = dir.file("huge.pcd");
  {
    std::ofstream out(path, std::ios::binary);
    out << "VERSION .7\nFIELDS x y z rgba\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n"
           "WIDTH 8192\nHEIGHT 8192\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 67108864\nDATA binary\n";
    out << std::string(64, '\0');
  }
  auto r = ReadBothWays(path, PcdReadPath::kNone);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kCorrupt) << r.status().ToString();
  EXPECT_THAT(r.status().message(), ::testing::HasSubstr("declares 67108864 points"));
}

// The header and ASCII/binary data are parsed by scenekb, not PCL: the inputs
// that once crashed PCL's reader (tests/fuzz/regressions/fuzz_pcd) are
// refused as corrupt, or read (one is a well-formed 3x2 ASCII cloud), and
// every refusal names the file and, for a bad line, its number.
TEST(PcdHeader, FuzzRegressionsAreRefusedAsCorrupt) {
  const std::string dir = testing::SourceDir() + "/tests/fuzz/regressions/fuzz_pcd";
  int n = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    auto r = ReadPcdFrame(e.path().string());
    ++n;
    if (e.path().filename() == "pcl_ascii_body_segv") {  // 6 lines of 6 values: a cloud
      ASSERT_TRUE(r.ok()) << r.status().ToString();
      EXPECT_EQ(r->frame.depth.size(), cv::Size(3, 2));
      continue;
    }
    ASSERT_FALSE(r.ok()) << e.path();
    EXPECT_EQ(r.status().code(), Status::Code::kCorrupt) << r.status().ToString();
    EXPECT_THAT(r.status().message(), ::testing::HasSubstr(e.path().string()));
  }
  EXPECT_GE(n, 3);
}

TEST(PcdHeader, BadLinesAreNamed) {
  TempDir dir;
  const std::string path = dir.file("h.pcd");
  const std::string good =
      "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
      "WIDTH 2\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n"
      "0 0 1\n0.1 0 1\n0 0.1 1\n0.1 0.1 1\n";
  WriteBytes(path, good);
  ASSERT_TRUE(ReadPcdFrame(path).ok()) << ReadPcdFrame(path).status().ToString();
  const std::string cases[][3] = {
      {"POINTS 4", "POINTS 5", "WIDTH 2 x HEIGHT 2 != POINTS 5"},
      {"SIZE 4 4 4", "SIZE 4 4", "line 4: SIZE has 2 values for 3 fields"},
      {"TYPE F F F", "TYPE F F Q", "a field of SIZE 4 TYPE Q"},
      {"WIDTH 2", "WIDTH two", "line 7: WIDTH needs one number"},
      {"VERSION 0.7", "VERSIO 0.7", "line 2: unknown key 'VERSIO'"},
      {"DATA ascii", "DATA zip", "line 11: unknown DATA 'zip'"},
      {"FIELDS x y z\nSIZE", "SIZE", "line 3: SIZE before FIELDS"},
      {"DATA ascii\n", "", "line 11: numbers before the DATA line"},
      {"COUNT 1 1 1", "COUNT 1 1 0", "a field of SIZE 4 TYPE F COUNT 0"},
      {"\n0.1 0 1\n", "\n0.1 0\n", "PCD data line 2 has 2 values, the fields need 3"},
      {"0.1 0.1 1\n", "", "truncated PCD (3 of 4 points)"},
  };
  for (const auto& c : cases) {
    std::string bad = good;
    bad.replace(bad.find(c[0]), c[0].size(), c[1]);
    WriteBytes(path, bad);
    auto r = ReadPcdFrame(path);
    ASSERT_FALSE(r.ok()) << c[1];
    EXPECT_EQ(r.status().code(), Status::Code::kCorrupt) << r.status().ToString();
    EXPECT_THAT(r.status().message(), ::testing::HasSubstr(c[2]));
    EXPECT_THAT(r.status().message(), ::testing::HasSubstr(path));
  }
}

}  // namespace
}  // namespace scenekb::perception
