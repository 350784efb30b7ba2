// Frame sources: TUM round trip through the renderer's output, organized PCD
// (real mOSD captures with labels), the PCL grabber TIFF pair, every bad-file
// case with its clear error, OpenNI2 without a device.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <set>

#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/frames/tum_source.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sources.h"
#include "support/data.h"

namespace scenekb::perception {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

// A fresh temporary directory per test.
class TempDir {
 public:
  explicit TempDir(const std::string& tag) {
    path_ =
        fs::temp_directory_path() / ("scenekb_sources_" + tag + "_" + std::to_string(::getpid()) +
                                     "_" + std::to_string(counter_++));
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  const fs::path& path() const { return path_; }

 private:
  static inline int counter_ = 0;
  fs::path path_;
};

std::string ScenePath(const std::string& name) {
  return testing::SourceDir() + "/examples/scenes/" + name;
}

// A small scene rendered at 160x120 so the tests stay fast.
std::unique_ptr<Renderer> SmallRenderer(bool noise, int frames = 3) {
  auto scene = LoadScene(ScenePath("tabletop_blocks.json"));
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  scene->intrinsics.width = 160;
  scene->intrinsics.height = 120;
  scene->intrinsics.fx = scene->intrinsics.fy = 525.0 / 4;
  scene->intrinsics.cx = 79.5;
  scene->intrinsics.cy = 59.5;
  scene->trajectory.resize(static_cast<size_t>(frames), scene->trajectory.front());
  scene->noise.enabled = noise;
  auto r = Renderer::Create(std::move(scene).value());
  EXPECT_TRUE(r.ok());
  return std::move(r).value();
}

int CountValid(const cv::Mat& depth) { return cv::countNonZero(depth == depth); }

TEST(NaturalLess, NumbersCompareNumerically) {
  EXPECT_TRUE(NaturalLess("learn6.pcd", "learn17.pcd"));
  EXPECT_FALSE(NaturalLess("learn17.pcd", "learn6.pcd"));
  EXPECT_TRUE(NaturalLess("a2", "a10"));
  EXPECT_TRUE(NaturalLess("a", "b"));
  EXPECT_FALSE(NaturalLess("x1", "x1"));
  EXPECT_TRUE(NaturalLess("x01", "x2"));
}

TEST(DepthUnits, RoundTripAndMissing) {
  cv::Mat m(1, 4, CV_32FC1);
  m.at<float>(0, 0) = 1.2345f;
  m.at<float>(0, 1) = std::numeric_limits<float>::quiet_NaN();
  m.at<float>(0, 2) = 0.0f;
  m.at<float>(0, 3) = 20.0f;  // beyond 65535 units at 5000/m
  cv::Mat u = DepthMetresToUnits(m, 5000);
  EXPECT_EQ(u.at<uint16_t>(0, 0), 6173);
  EXPECT_EQ(u.at<uint16_t>(0, 1), 0);
  EXPECT_EQ(u.at<uint16_t>(0, 2), 0);
  EXPECT_EQ(u.at<uint16_t>(0, 3), 0);
  cv::Mat back = DepthUnitsToMetres(u, 5000);
  EXPECT_NEAR(back.at<float>(0, 0), 1.2346f, 1e-6);
  EXPECT_TRUE(std::isnan(back.at<float>(0, 1)));
}

TEST(TumSource, ReadsRendererOutputBackIdentically) {
  for (double scale : {5000.0, 1000.0}) {
    TempDir dir("tum");
    auto renderer = SmallRenderer(/*noise=*/true);
    DatasetWriteOptions opts;
    opts.depth_scale = scale;
    ASSERT_TRUE(WriteTumDataset(*renderer, dir.path().string(), opts).ok());
    for (const char* f : {"rgb.txt", "depth.txt", "associations.txt", "groundtruth.txt",
                          "camera.json", "truth.json"}) {
      EXPECT_TRUE(fs::exists(dir.path() / f)) << f;
    }
    auto src = OpenSource("tum:" + dir.path().string());
    ASSERT_TRUE(src.ok()) << src.status().ToString();
    ASSERT_EQ((*src)->size(), std::optional<size_t>(3));
    for (int i = 0; i < 3; ++i) {
      RenderedFrame want = renderer->Render(i);
      auto got = (*src)->Next();
      ASSERT_TRUE(got.ok()) << got.status().ToString();
      EXPECT_EQ(cv::norm(got->color, want.frame.color, cv::NORM_INF), 0.0)
          << "color differs in frame " << i;
      ASSERT_EQ(got->depth.size(), want.frame.depth.size());
      int mismatched_missing = 0;
      double max_err = 0;
      for (int v = 0; v < got->depth.rows; ++v) {
        for (int u = 0; u < got->depth.cols; ++u) {
          const float a = got->depth.at<float>(v, u), b = want.frame.depth.at<float>(v, u);
          if (std::isnan(a) != std::isnan(b)) {
            ++mismatched_missing;
          } else if (!std::isnan(a)) {
            max_err = std::max(max_err, static_cast<double>(std::abs(a - b)));
          }
        }
      }
      EXPECT_EQ(mismatched_missing, 0);
      EXPECT_LE(max_err, 0.5 / scale + 1e-6);
      EXPECT_TRUE(got->has_pose);
      EXPECT_TRUE(got->world_T_camera.isApprox(want.frame.world_T_camera, 1e-6));
      EXPECT_EQ(got->stamp_ns, want.frame.stamp_ns);
      EXPECT_DOUBLE_EQ(got->intrinsics.fx, want.frame.intrinsics.fx);
      EXPECT_DOUBLE_EQ(got->intrinsics.cy, want.frame.intrinsics.cy);
      EXPECT_EQ(got->intrinsics.width, 160);
    }
    EXPECT_TRUE((*src)->Next().status().IsEndOfStream());
    EXPECT_TRUE((*src)->Next().status().IsEndOfStream());
    // truth.json is readable and consistent with the renderer.
    std::ifstream in(dir.path() / "truth.json");
    const auto truth = nlohmann::json::parse(in);
    EXPECT_EQ(truth["frames"].size(), 3u);
    EXPECT_EQ(truth["objects"].size(), 3u);
    EXPECT_EQ(truth["relations"]["on"][0][0], "b");
    const cv::Mat labels =
        cv::imread((dir.path() / truth["frames"][0]["labels"].get<std::string>()).string(),
                   cv::IMREAD_UNCHANGED);
    ASSERT_EQ(labels.type(), CV_16UC1);
    EXPECT_EQ(cv::norm(labels, renderer->Render(0).object_ids, cv::NORM_INF), 0.0);
  }
}

TEST(TumSource, RgbAndDepthListsMatchedByNearestTimestamp) {
  TempDir dir("tumlists");
  auto renderer = SmallRenderer(false, 2);
  ASSERT_TRUE(WriteTumDataset(*renderer, dir.path().string()).ok());
  fs::remove(dir.path() / "associations.txt");
  // Shift the depth stamps by 5 ms: still matched (tolerance 20 ms).
  std::ifstream in(dir.path() / "depth.txt");
  std::string line, out;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ss(line);
    double t;
    std::string f;
    ss >> t >> f;
    out += std::to_string(t + 0.005) + " " + f + "\n";
  }
  in.close();
  std::ofstream(dir.path() / "depth.txt") << out;
  auto src = OpenTumSource(dir.path().string());
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  EXPECT_EQ((*src)->size(), std::optional<size_t>(2));
  auto f = (*src)->Next();
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_GT(CountValid(f->depth), 1000);
  // A tolerance below the shift matches nothing: a clear error.
  SourceOptions strict;
  strict.max_time_difference_s = 0.001;
  auto none = OpenTumSource(dir.path().string(), strict);
  ASSERT_FALSE(none.ok());
  EXPECT_THAT(none.status().message(), HasSubstr("within"));
}

TEST(TumSource, DirectoryAndListErrors) {
  auto missing = OpenSource("tum:/nonexistent/scenekb_dir");
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), Status::Code::kNotFound);
  EXPECT_THAT(missing.status().message(), HasSubstr("/nonexistent/scenekb_dir"));

  TempDir empty("tumempty");
  auto nolists = OpenTumSource(empty.path().string());
  ASSERT_FALSE(nolists.ok());
  EXPECT_THAT(nolists.status().message(), HasSubstr("rgb.txt"));

  TempDir dir("tumbadgt");
  auto renderer = SmallRenderer(false, 1);
  ASSERT_TRUE(WriteTumDataset(*renderer, dir.path().string()).ok());
  std::ofstream(dir.path() / "groundtruth.txt", std::ios::app) << "1.0 0 0 zero\n";
  auto bad = OpenTumSource(dir.path().string());
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), Status::Code::kCorrupt);
  EXPECT_THAT(bad.status().message(), HasSubstr("groundtruth.txt:4"));

  std::ofstream(dir.path() / "camera.json") << "{ not json";
  auto badcam = OpenTumSource(dir.path().string());
  ASSERT_FALSE(badcam.ok());
  EXPECT_THAT(badcam.status().message(), HasSubstr("camera.json"));
}

// Every kind of bad frame gets its own clear error naming the file, and the
// source goes on to the next (good) frame.
TEST(TumSource, BadFramesAreReportedAndSkipped) {
  TempDir dir("tumbad");
  auto renderer = SmallRenderer(false, 8);
  ASSERT_TRUE(WriteTumDataset(*renderer, dir.path().string()).ok());
  // Frame files in order (associations.txt lists them).
  std::vector<std::pair<std::string, std::string>> frames;
  {
    std::ifstream in(dir.path() / "associations.txt");
    double t1, t2;
    std::string a, b;
    while (in >> t1 >> a >> t2 >> b) frames.emplace_back(a, b);
  }
  ASSERT_EQ(frames.size(), 8u);
  const fs::path root = dir.path();
  // 0: good. 1: rgb missing. 2: corrupt depth (garbage bytes). 3: truncated rgb.
  // 4: depth is an 8-bit color image. 5: depth of the wrong size. 6: all-zero
  // depth. 7: good.
  fs::remove(root / frames[1].first);
  std::ofstream(root / frames[2].second, std::ios::binary | std::ios::trunc)
      << "this is not a PNG file at all";
  {
    const auto size = fs::file_size(root / frames[3].first);
    fs::resize_file(root / frames[3].first, size / 3);
  }
  cv::imwrite((root / frames[4].second).string(), cv::Mat(120, 160, CV_8UC3, cv::Scalar(1, 2, 3)));
  cv::imwrite((root / frames[5].second).string(), cv::Mat(60, 80, CV_16UC1, cv::Scalar(4000)));
  cv::imwrite((root / frames[6].second).string(), cv::Mat(120, 160, CV_16UC1, cv::Scalar(0)));

  auto src = OpenSource("tum:" + root.string());
  ASSERT_TRUE(src.ok());
  struct Expect {
    bool ok;
    std::string file;
    std::string words;
  };
  const std::vector<Expect> expect = {
      {true, "", ""},
      {false, frames[1].first, "no such image file"},
      {false, frames[2].second, "cannot decode"},
      {false, frames[3].first, "cannot decode"},
      {false, frames[4].second, "single-channel"},
      {false, frames[5].second, "sizes differ"},
      {false, frames[6].second, "no valid depth"},
      {true, "", ""},
  };
  for (size_t i = 0; i < expect.size(); ++i) {
    auto f = (*src)->Next();
    ASSERT_EQ(f.ok(), expect[i].ok) << "frame " << i << ": " << f.status().ToString();
    if (!f.ok()) {
      EXPECT_FALSE(f.status().IsEndOfStream());
      EXPECT_THAT(f.status().message(), HasSubstr(expect[i].file)) << i;
      EXPECT_THAT(f.status().message(), HasSubstr(expect[i].words)) << i;
    } else {
      EXPECT_GT(CountValid(f->depth), 100);
    }
  }
  EXPECT_TRUE((*src)->Next().status().IsEndOfStream());
}

TEST(TumSource, WrongSizeAgainstCameraModel) {
  TempDir dir("tumsize");
  auto renderer = SmallRenderer(false, 1);
  ASSERT_TRUE(WriteTumDataset(*renderer, dir.path().string()).ok());
  std::ofstream(dir.path() / "camera.json")
      << R"({"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480, "depth_scale": 5000})";
  auto src = OpenTumSource(dir.path().string());
  ASSERT_TRUE(src.ok());
  auto f = (*src)->Next();
  ASSERT_FALSE(f.ok());
  EXPECT_THAT(f.status().message(), HasSubstr("camera model says 640x480"));
}

TEST(PcdIo, RealMosdCaptureWithLabels) {
  SCENEKB_REQUIRE_DATA(mosd, "mosd");
  auto r = ReadPcdFrame(mosd + "/learn21.pcd");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const Frame& f = r->frame;
  EXPECT_EQ(f.depth.cols, 640);
  EXPECT_EQ(f.depth.rows, 480);
  EXPECT_EQ(f.color.type(), CV_8UC3);
  EXPECT_EQ(f.depth.type(), CV_32FC1);
  // SOURCE.md: fx = fy = 525, cx = 319.5, cy = 239.5, fit error < 0.001 px.
  EXPECT_NEAR(f.intrinsics.fx, 525.0, 0.05);
  EXPECT_NEAR(f.intrinsics.fy, 525.0, 0.05);
  EXPECT_NEAR(f.intrinsics.cx, 319.5, 0.05);
  EXPECT_NEAR(f.intrinsics.cy, 239.5, 0.05);
  EXPECT_LT(r->intrinsics_fit_rms_px, 0.01);
  ASSERT_EQ(r->labels.type(), CV_32SC1);
  // learn21: table (1-9) and three objects 2, 3, 4 (label // 10).
  std::set<int> objects;
  int table = 0, label0_with_depth = 0, valid = 0;
  for (int v = 0; v < 480; ++v) {
    for (int u = 0; u < 640; ++u) {
      const int l = r->labels.at<int32_t>(v, u);
      const bool has = !std::isnan(f.depth.at<float>(v, u));
      valid += has;
      if (l >= 1 && l <= 9) ++table;
      if (l >= 20) objects.insert(l / 10);
      if (l == 0 && has) ++label0_with_depth;
    }
  }
  EXPECT_EQ(objects, (std::set<int>{2, 3, 4}));
  EXPECT_GT(table, 10000);
  EXPECT_GT(valid, 50000);
  EXPECT_LT(label0_with_depth, valid / 100);  // label 0 = invalid point
  // Depth in a plausible Kinect range, 1 mm steps.
  double lo = 1e9, hi = 0;
  cv::minMaxLoc(f.depth, &lo, &hi, nullptr, nullptr, f.depth == f.depth);
  EXPECT_GT(lo, 0.3);
  EXPECT_LT(hi, 3.0);
  // Color is not blank.
  EXPECT_GT(cv::mean(f.color)[0] + cv::mean(f.color)[1] + cv::mean(f.color)[2], 30.0);
}

TEST(PcdIo, DirectorySourceInNaturalOrder) {
  SCENEKB_REQUIRE_DATA(mosd, "mosd");
  auto src = PcdSource::Open(mosd);
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  size_t pcds = 0;
  for (const auto& e : fs::directory_iterator(mosd)) pcds += e.path().extension() == ".pcd";
  EXPECT_EQ((*src)->size(), std::optional<size_t>(pcds));
  // Natural order: learn0, learn1, ... learn10 (not learn0, learn1, learn10).
  auto first = (*src)->NextPcd();
  ASSERT_TRUE(first.ok());
  EXPECT_THAT(first->frame.name, HasSubstr("learn0.pcd"));
  auto second = (*src)->NextPcd();
  ASSERT_TRUE(second.ok());
  EXPECT_THAT(second->frame.name, HasSubstr("learn1.pcd"));
  auto third = (*src)->NextPcd();
  ASSERT_TRUE(third.ok());
  EXPECT_THAT(third->frame.name, HasSubstr("learn2.pcd"));
  EXPECT_GT(second->frame.stamp_ns, first->frame.stamp_ns);
  EXPECT_FALSE(second->labels.empty());
  auto via_factory = OpenSource("pcd:" + mosd + "/learn42.pcd");
  ASSERT_TRUE(via_factory.ok());
  EXPECT_TRUE((*via_factory)->Next().ok());
  EXPECT_TRUE((*via_factory)->Next().status().IsEndOfStream());
}

TEST(PcdIo, WriteReadRoundTrip) {
  TempDir dir("pcdrt");
  auto renderer = SmallRenderer(false, 1);
  RenderedFrame r = renderer->Render(0);
  cv::Mat labels;
  r.object_ids.convertTo(labels, CV_32S);
  for (bool compressed : {true, false}) {
    const std::string path = (dir.path() / (compressed ? "c.pcd" : "a.pcd")).string();
    ASSERT_TRUE(WritePcdFrame(path, r.frame, labels, compressed).ok());
    auto back = ReadPcdFrame(path);
    ASSERT_TRUE(back.ok()) << back.status().ToString();
    EXPECT_NEAR(back->frame.intrinsics.fx, r.frame.intrinsics.fx, 0.01);
    EXPECT_NEAR(back->frame.intrinsics.cx, r.frame.intrinsics.cx, 0.01);
    EXPECT_EQ(cv::norm(back->frame.color, r.frame.color, cv::NORM_INF), 0.0);
    EXPECT_EQ(cv::norm(back->labels, labels, cv::NORM_INF), 0.0);
    EXPECT_EQ(CountValid(back->frame.depth), CountValid(r.frame.depth));
  }
}

// Writes `text` as a file and returns its path.
std::string WriteFile(const fs::path& p, const std::string& text) {
  std::ofstream(p, std::ios::binary | std::ios::trunc) << text;
  return p.string();
}

TEST(PcdIo, BadFilesGetClearErrors) {
  TempDir dir("pcdbad");
  auto missing = ReadPcdFrame((dir.path() / "missing.pcd").string());
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), Status::Code::kNotFound);
  EXPECT_THAT(missing.status().message(), HasSubstr("missing.pcd"));

  auto garbage = ReadPcdFrame(
      WriteFile(dir.path() / "garbage.pcd", "hello, I am not a point cloud\n\x01\x02"));
  ASSERT_FALSE(garbage.ok());
  EXPECT_THAT(garbage.status().message(), HasSubstr("garbage.pcd"));

  const std::string header =
      "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n";
  auto unorganized = ReadPcdFrame(WriteFile(
      dir.path() / "flat.pcd", header + "WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\n"
                                        "DATA ascii\n0 0 1\n0.1 0 1\n0 0.1 1\n"));
  // Not refused: projected onto the default 640x480 grid (fx = fy = 525,
  // cx = 319.5, cy = 239.5; pixel = round(f·x/z + c)).
  ASSERT_TRUE(unorganized.ok()) << unorganized.status().ToString();
  ASSERT_EQ(unorganized->frame.depth.size(), cv::Size(640, 480));
  EXPECT_EQ(cv::countNonZero(unorganized->frame.depth == unorganized->frame.depth), 3);
  EXPECT_FLOAT_EQ(unorganized->frame.depth.at<float>(240, 320), 1.0f);
  EXPECT_FLOAT_EQ(unorganized->frame.depth.at<float>(240, 372), 1.0f);
  EXPECT_FLOAT_EQ(unorganized->frame.depth.at<float>(292, 320), 1.0f);
  // Other intrinsics: a 320x240 grid at half the focal length.
  PcdReadOptions half;
  half.unorganized = {262.5, 262.5, 159.5, 119.5, 320, 240};
  auto small = ReadPcdFrame((dir.path() / "flat.pcd").string(), half);
  ASSERT_TRUE(small.ok()) << small.status().ToString();
  ASSERT_EQ(small->frame.depth.size(), cv::Size(320, 240));
  EXPECT_FLOAT_EQ(small->frame.depth.at<float>(120, 186), 1.0f);
  EXPECT_DOUBLE_EQ(small->frame.intrinsics.fx, 262.5);
  half.unorganized.fx = 0;
  auto bad_k = ReadPcdFrame((dir.path() / "flat.pcd").string(), half);
  ASSERT_FALSE(bad_k.ok());
  EXPECT_THAT(bad_k.status().message(), HasSubstr("flat.pcd"));

  auto all_nan = ReadPcdFrame(
      WriteFile(dir.path() / "nan.pcd",
                header + "WIDTH 2\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n"
                         "nan nan nan\nnan nan nan\nnan nan nan\nnan nan nan\n"));
  ASSERT_FALSE(all_nan.ok());
  EXPECT_THAT(all_nan.status().message(), HasSubstr("no valid depth"));

  auto all_zero = ReadPcdFrame(
      WriteFile(dir.path() / "zero.pcd",
                header + "WIDTH 2\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n"
                         "0 0 0\n0 0 0\n0 0 0\n0 0 0\n"));
  ASSERT_FALSE(all_zero.ok());
  EXPECT_THAT(all_zero.status().message(), HasSubstr("no valid depth"));

  auto no_xyz =
      ReadPcdFrame(WriteFile(dir.path() / "noxyz.pcd",
                             "# .PCD v0.7\nVERSION 0.7\nFIELDS a b\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\n"
                             "WIDTH 2\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n"
                             "1 1\n1 1\n1 1\n1 1\n"));
  ASSERT_FALSE(no_xyz.ok());
  EXPECT_THAT(no_xyz.status().message(), HasSubstr("x/y/z"));

  // Truncated files: binary_compressed and ascii clouds cut in half, and a
  // hand-made binary cloud missing its last point.
  auto renderer = SmallRenderer(false, 1);
  RenderedFrame r = renderer->Render(0);
  for (bool compressed : {true, false}) {
    const fs::path p = dir.path() / (compressed ? "cut_c.pcd" : "cut_a.pcd");
    ASSERT_TRUE(WritePcdFrame(p.string(), r.frame, {}, compressed).ok());
    fs::resize_file(p, fs::file_size(p) / 2);
    auto cut = ReadPcdFrame(p.string());
    ASSERT_FALSE(cut.ok()) << p;
    EXPECT_THAT(cut.status().message(), HasSubstr(p.filename().string()));
  }
  {
    std::string bin =
        header + "WIDTH 2\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA binary\n";
    const float pts[9] = {0, 0, 1, 0.1f, 0, 1, 0, 0.1f, 1};  // 3 of 4 points
    bin.append(reinterpret_cast<const char*>(pts), sizeof(pts));
    auto cut = ReadPcdFrame(WriteFile(dir.path() / "cut_b.pcd", bin));
    ASSERT_FALSE(cut.ok());
    EXPECT_EQ(cut.status().code(), Status::Code::kCorrupt);
    EXPECT_THAT(cut.status().message(), HasSubstr("cut_b.pcd"));
    EXPECT_THAT(cut.status().message(), HasSubstr("truncated"));
  }

  // A directory source reports the bad file and goes on.
  TempDir seq("pcdseq");
  ASSERT_TRUE(WritePcdFrame((seq.path() / "f1.pcd").string(), r.frame).ok());
  WriteFile(seq.path() / "f2.pcd", "broken");
  ASSERT_TRUE(WritePcdFrame((seq.path() / "f3.pcd").string(), r.frame).ok());
  auto src = OpenSource("pcd:" + seq.path().string());
  ASSERT_TRUE(src.ok());
  EXPECT_TRUE((*src)->Next().ok());
  auto bad = (*src)->Next();
  ASSERT_FALSE(bad.ok());
  EXPECT_FALSE(bad.status().IsEndOfStream());
  EXPECT_THAT(bad.status().message(), HasSubstr("f2.pcd"));
  EXPECT_TRUE((*src)->Next().ok());
  EXPECT_TRUE((*src)->Next().status().IsEndOfStream());

  TempDir empty("pcdempty");
  auto none = OpenSource("pcd:" + empty.path().string());
  ASSERT_FALSE(none.ok());
  EXPECT_THAT(none.status().message(), HasSubstr("no *.pcd"));
}

TEST(ImagePair, PclGrabberTiffPair) {
  SCENEKB_REQUIRE_DATA(floor, "pcl-grabber-floor");
  const std::string stem = floor + "/frame_20121214T142255.814212";
  auto src = OpenSource("tiff:" + floor);
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  EXPECT_EQ((*src)->size(), std::optional<size_t>(1));
  auto f = (*src)->Next();
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_EQ(f->color.size(), cv::Size(640, 480));
  EXPECT_EQ(f->color.type(), CV_8UC3);
  // The XML: fx = fy = 525, cx = 320, cy = 240, z factor 0.001.
  EXPECT_DOUBLE_EQ(f->intrinsics.fx, 525.0);
  EXPECT_DOUBLE_EQ(f->intrinsics.cx, 320.0);
  EXPECT_DOUBLE_EQ(f->intrinsics.cy, 240.0);
  double lo = 0, hi = 0;
  cv::minMaxLoc(f->depth, &lo, &hi, nullptr, nullptr, f->depth == f->depth);
  // SOURCE.md: depth range 0.67-1.71 m.
  EXPECT_NEAR(lo, 0.67, 0.02);
  EXPECT_NEAR(hi, 1.71, 0.02);
  EXPECT_GT(CountValid(f->depth), 100000);
  EXPECT_TRUE((*src)->Next().status().IsEndOfStream());

  auto pair = OpenSource("pair:" + stem + "_rgb.tiff," + stem + "_depth.tiff," + stem + ".xml");
  ASSERT_TRUE(pair.ok()) << pair.status().ToString();
  auto g = (*pair)->Next();
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(cv::norm(g->color, f->color, cv::NORM_INF), 0.0);
  // Depth the same (NaN-aware).
  cv::Mat a = f->depth.clone(), b = g->depth.clone();
  cv::patchNaNs(a, -1);
  cv::patchNaNs(b, -1);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);

  // Without the XML: millimetres by default for pair:, default intrinsics.
  auto noxml = OpenSource("pair:" + stem + "_rgb.tiff," + stem + "_depth.tiff");
  ASSERT_TRUE(noxml.ok());
  auto h = (*noxml)->Next();
  ASSERT_TRUE(h.ok());
  cv::minMaxLoc(h->depth, &lo, &hi, nullptr, nullptr, h->depth == h->depth);
  EXPECT_NEAR(hi, 1.71, 0.02);
  EXPECT_DOUBLE_EQ(h->intrinsics.cx, 319.5);

  // Swapped files: the color image as depth is rejected clearly.
  auto swapped = OpenSource("pair:" + stem + "_depth.tiff," + stem + "_rgb.tiff");
  ASSERT_TRUE(swapped.ok());
  auto s = (*swapped)->Next();
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(s.status().message(), HasSubstr("_rgb.tiff"));
  EXPECT_THAT(s.status().message(), HasSubstr("single-channel"));
}

TEST(ImagePair, BadXmlAndSpecs) {
  TempDir dir("xml");
  const std::string xml = WriteFile(dir.path() / "k.xml", "<rgb><nothing/></rgb>");
  auto r = ReadGrabberXml(xml);
  ASSERT_FALSE(r.ok());
  EXPECT_THAT(r.status().message(), HasSubstr("k.xml"));
  EXPECT_FALSE(ReadGrabberXml((dir.path() / "none.xml").string()).ok());

  auto bad = OpenSource("pair:onlyone.png");
  ASSERT_FALSE(bad.ok());
  EXPECT_THAT(bad.status().message(), HasSubstr("pair:RGB_IMAGE,DEPTH_IMAGE"));
  auto missing = OpenSource("pair:/nope/a.png,/nope/b.png");
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), Status::Code::kNotFound);
  auto unknown = OpenSource("kinect:foo");
  ASSERT_FALSE(unknown.ok());
  EXPECT_THAT(unknown.status().message(), HasSubstr("unknown source"));
  auto noarg = OpenSource("tum:");
  ASSERT_FALSE(noarg.ok());
  EXPECT_EQ(noarg.status().code(), Status::Code::kInvalidArgument);
  auto tiffs = OpenSource("tiff:" + dir.path().string());
  ASSERT_FALSE(tiffs.ok());
  EXPECT_THAT(tiffs.status().message(), HasSubstr("_rgb.tiff"));
}

TEST(OpenNI2, NoDeviceIsAClearError) {
  // The test machines have no camera; with one attached this test is moot.
  auto src = OpenSource("openni2");
  if (src.ok()) GTEST_SKIP() << "an OpenNI2 device is attached: " << (*src)->Describe();
  std::cout << "OpenNI2 without a device: " << src.status().ToString() << "\n";
  EXPECT_EQ(src.status().code(), Status::Code::kUnavailable);
  EXPECT_THAT(src.status().message(), HasSubstr("no OpenNI2 device found"));
  auto named = OpenOpenNI2Source("#3");
  ASSERT_FALSE(named.ok());
  EXPECT_THAT(named.status().message(), HasSubstr("no OpenNI2 device found"));
}

TEST(RenderSource, ThroughTheFactory) {
  auto src = OpenSource("render:" + ScenePath("ground_objects.json"));
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  ASSERT_EQ((*src)->size(), std::optional<size_t>(3));
  auto f = (*src)->Next();
  ASSERT_TRUE(f.ok());
  EXPECT_TRUE(f->has_pose);
  EXPECT_EQ(f->depth.size(), cv::Size(640, 480));
  auto missing = OpenSource("render:/nope/scene.json");
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), Status::Code::kNotFound);
}

}  // namespace
}  // namespace scenekb::perception
