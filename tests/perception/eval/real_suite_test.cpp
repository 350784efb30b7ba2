// The real-capture suite on ../shared/data/mosd (52 labelled captures, two of
// them unorganized clouds): the figures reached must not regress. The floors
// are the figures measured when they were set, minus a small margin; raise
// them when segmentation or relations improve.
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <opencv2/core.hpp>
#include <string>

#include "scenekb/perception/eval/evaluation.h"
#include "support/data.h"

namespace scenekb::perception {
namespace {

struct Floor {
  double recall, precision;
};

TEST(RealSuite, MosdSegmentationAndRelationsDoNotRegress) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  const std::string png = testing::BinaryDir() + "/real_suite_png";
  std::filesystem::remove_all(png);
  RealSuiteOptions o;
  o.data_dir = dir;
  o.relations_file = testing::SourceDir() + "/tests/data/mosd_relations.json";
  o.png_dir = png;
  auto r = RunRealSuite(o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  std::printf("%s", RealTableMarkdown(*r).c_str());
  // Every capture read (test43 and test56 are unorganized: projected, not
  // refused), every labelled object counted.
  EXPECT_EQ(r->total.scenes, 52);
  EXPECT_EQ(r->total.objects, 192);
  EXPECT_EQ(r->total.relation_scenes, 52);
  // (Reached when set: 1.0 / 1.0 in every category but mixed 1.0 / 0.952,
  // where mOSD labels a lying can and the box behind it as one object;
  // complex 1.0 / 1.0 since a heap's pieces outside a footprint, a
  // diagonal bag's two ends and a book's top beyond a box lying on it
  // join their objects, 0.923 before; the floors are about one object
  // lower.)
  const std::map<std::string, Floor> floors = {
      {"boxes", {0.97, 0.97}},     {"stacked", {0.95, 0.95}}, {"occluded", {0.93, 0.93}},
      {"cylindric", {0.97, 0.97}}, {"mixed", {0.95, 0.90}},   {"complex", {0.98, 0.98}}};
  for (const auto& [cat, f] : floors) {
    ASSERT_TRUE(r->categories.count(cat)) << cat;
    const RealTotals& t = r->categories.at(cat);
    EXPECT_GE(t.recall(), f.recall) << cat;
    EXPECT_GE(t.precision(), f.precision) << cat;
  }
  EXPECT_EQ(r->total.no_support, 0);  // (test59: a table cut into pieces by books)
  // Relation F, from the segments (the daemon's path: 0.83 / 0.95 / 0.95 /
  // 0.52 when set; 0.85 / 0.96 / 0.98 / 0.55 before session 10's heap rules,
  // fragment joins and oriented footprints, 0.965 / 0.982 / 0.990 / 0.761
  // after them; 1.000 / 0.996 / 0.997 / 0.804 after session 11's segmenter
  // rules (a continuing side keeps its direction, a tall box's foot,
  // unsupported tops, inclined seams, rejoin under what stands on a piece),
  // the world model's bases on contact, round footprints and faces' yaw,
  // and test57's on_table(6) made uncertain) and from the labelled masks
  // (the world model and relations alone: 1.00 / 1.00 / 1.00 / 0.78 with
  // oriented footprints, 0.99 / 0.99 / 1.00 / 0.65 without, near 0.804 with
  // session 11's; what the masks mode misses is the relation code's own).
  const std::map<std::string, double> f_floors = {
      {"on", 0.98}, {"on_table", 0.98}, {"clear", 0.98}, {"near", 0.78}};
  const std::map<std::string, double> mask_f_floors = {
      {"on", 0.99}, {"on_table", 0.98}, {"clear", 0.99}, {"near", 0.78}};
  for (const auto& [rel, f] : f_floors) {
    ASSERT_TRUE(r->total.relations.count(rel)) << rel;
    EXPECT_GE(r->total.relations.at(rel).f_score(), f) << rel;
  }
  for (const auto& [rel, f] : mask_f_floors) {
    ASSERT_TRUE(r->total.truth_relations.count(rel)) << rel;
    EXPECT_GE(r->total.truth_relations.at(rel).f_score(), f) << "masks " << rel;
  }
  int mask_scenes = 0;
  for (const RealScene& s : r->scenes) mask_scenes += s.truth_relations_scored;
  EXPECT_EQ(mask_scenes, 52);
  // Sizes against the labelled extents: median error of the footprint's
  // long and short side and of the height, in both modes (0.6 / 0.5 / 0.1 cm
  // when set), and every labelled object of a labelled relation measured
  // from its mask.
  EXPECT_EQ(r->total.truth_sizes.size(), 192u);
  for (const auto* sizes : {&r->total.sizes, &r->total.truth_sizes}) {
    EXPECT_LE(MedianSizeError(*sizes, 0), 0.010);
    EXPECT_LE(MedianSizeError(*sizes, 1), 0.010);
    EXPECT_LE(MedianSizeError(*sizes, 2), 0.005);
  }
  // A scene that misses gets its overlay.
  for (const RealScene& s : r->scenes) {
    bool missed = s.correct < s.segments;
    for (const RealObject& ob : s.objects) missed |= !ob.found;
    EXPECT_EQ(missed, !s.png.empty()) << s.file;
    if (!s.png.empty()) {
      EXPECT_TRUE(std::filesystem::exists(s.png)) << s.png;
    }
  }
}

// The same captures seen in a mirror (RealSuiteOptions::mirror) and by a
// sensor one pixel to the side (shift_x/_y): the same physical scenes, but
// the subsampled grid reads the other pixels (mirrored, it reads the odd
// columns). A method that generalizes gives about the same figures; one
// fitted to where the grid's cells fall loses objects. When set (the
// floors above are for shift 0,0: recall 1.000 / precision 0.995):
//   mirrored   1.000 / 0.995, complex 1.000 / 1.000
//   shift 0,1  1.000 / 0.990, complex 1.000 / 0.984
//   shift 1,1  1.000 / 0.995, complex 1.000 / 1.000
//   shift 1,0  1.000 / 0.995, complex 1.000 / 1.000 (the fourth phase of the
//              2x2 cells: a row of --phases since session 12)
// (before session 12's footprint slivers and crease gaps: shift 0,1 0.995 /
// 0.990, complex 0.983 / 0.983, shift 1,1 0.995 / 0.995, complex 0.983 /
// 1.000; before session 11's unsupported tops, inclined seams and rejoin under
// what stands on a piece: precision 0.975 / 0.985 / 0.979, complex 0.952 /
// 0.967 / 0.983; before the heap rules of session 10: precision 0.946 / 0.955 / 0.950,
// complex 0.870 / 0.881 / 0.894; before issue 14's fragment and
// raised-cluster rules: 0.958 / 0.893, 0.964 / 0.916 and 0.958 / 0.902,
// complex 0.917-0.933 / 0.797-0.848).
// Relations from the segments, on / on_table / clear F (masks on F): mirrored
// 1.000 / 0.996 / 0.997 (1.000), shift 0,1 0.977 / 0.989 / 0.993 (1.000),
// shift 1,1 1.000 / 0.996 / 0.997 (1.000), shift 1,0 1.000 / 0.996 / 0.997
// (1.000); mirrored and shift 1,0 0.989 / 0.989 / 0.990 before session 12's
// footprint slivers; before session 11's segmenter and
// world-model rules 0.944 / 0.982 / 0.973, 0.930 / 0.975 / 0.979 and
// 0.930 / 0.978 / 0.976; before session 10's heap rules, fragment joins and
// oriented footprints 0.837 / 0.953 / 0.956 (0.98), 0.826 / 0.946 / 0.963
// and 0.826 / 0.950 / 0.959 (0.99).
// The floors are those minus a small margin. The masks mode must not
// notice any of it.
TEST(RealSuite, MosdMirroredAndShiftedDoNotRegress) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  struct Variant {
    bool mirror;
    int dx, dy;
  };
  for (const Variant v : {Variant{true, 0, 0}, Variant{false, 0, 1}, Variant{false, 1, 1},
                          Variant{false, 1, 0}}) {
    const std::string name = v.mirror ? "mirrored" : fmt::format("shift {},{}", v.dx, v.dy);
    RealSuiteOptions o;
    o.data_dir = dir;
    o.relations_file = testing::SourceDir() + "/tests/data/mosd_relations.json";
    o.mirror = v.mirror;
    o.shift_x = v.dx;
    o.shift_y = v.dy;
    auto r = RunRealSuite(o);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    std::printf("%s:\n%s", name.c_str(), RealTableMarkdown(*r).c_str());
    EXPECT_EQ(r->total.scenes, 52) << name;
    EXPECT_EQ(r->total.objects, 192) << name;
    EXPECT_GE(r->total.recall(), 0.98) << name;
    EXPECT_GE(r->total.precision(), 0.98) << name;
    ASSERT_TRUE(r->categories.count("complex"));
    EXPECT_GE(r->categories.at("complex").recall(), 0.96) << name;
    EXPECT_GE(r->categories.at("complex").precision(), 0.97) << name;
    for (const char* cat : {"boxes", "stacked"}) {
      ASSERT_TRUE(r->categories.count(cat));
      EXPECT_GE(r->categories.at(cat).recall(), 0.95) << name << " " << cat;
      EXPECT_GE(r->categories.at(cat).precision(), 0.95) << name << " " << cat;
    }
    EXPECT_EQ(r->total.no_support, 0) << name;
    const std::map<std::string, double> f_floors = {{"on", 0.96}, {"on_table", 0.97}, {"clear", 0.98}};
    const std::map<std::string, double> mask_f_floors = {{"on", 0.99}, {"on_table", 0.97}, {"clear", 0.98}};
    for (const auto& [rel, f] : f_floors) {
      ASSERT_TRUE(r->total.relations.count(rel)) << rel;
      EXPECT_GE(r->total.relations.at(rel).f_score(), f) << name << " " << rel;
    }
    for (const auto& [rel, f] : mask_f_floors) {
      ASSERT_TRUE(r->total.truth_relations.count(rel)) << rel;
      EXPECT_GE(r->total.truth_relations.at(rel).f_score(), f) << name << " masks " << rel;
    }
  }
}

TEST(RealSuite, ShiftMovesPointsAndBoxes) {
  PcdFrame c;
  c.frame.intrinsics = Intrinsics{50, 50, 3.2, 2.5, 8, 6};
  c.frame.depth = cv::Mat(6, 8, CV_32FC1, cv::Scalar(0.5));
  c.frame.color = cv::Mat(6, 8, CV_8UC3, cv::Scalar(0, 0, 0));
  c.labels = cv::Mat(6, 8, CV_32SC1, cv::Scalar(0));
  c.frame.depth.at<float>(4, 1) = 0.8f;
  c.labels.at<int32_t>(4, 1) = 21;
  const Eigen::Vector3d p = c.frame.intrinsics.Unproject(1, 4, 0.8);
  ShiftCapture(&c, 1, 1);
  EXPECT_EQ(c.frame.depth.at<float>(3, 0), 0.8f);
  EXPECT_EQ(c.labels.at<int32_t>(3, 0), 21);
  EXPECT_TRUE(std::isnan(c.frame.depth.at<float>(5, 3)));  // entered: invalid
  EXPECT_TRUE(std::isnan(c.frame.depth.at<float>(2, 7)));
  EXPECT_EQ(c.frame.depth.at<float>(2, 6), 0.5f);
  const Eigen::Vector3d q = c.frame.intrinsics.Unproject(0, 3, 0.8);
  EXPECT_NEAR((q - p).norm(), 0, 1e-12);
  FrameLabel label;
  label.objects.push_back({});
  label.objects[0].bbox = cv::Rect(1, 2, 3, 2);
  ShiftLabel(&label, 1, 1);
  EXPECT_EQ(label.objects[0].bbox, cv::Rect(0, 1, 3, 2));
}

TEST(RealSuite, MirrorFlipsPointsAndBoxes) {
  PcdFrame c;
  c.frame.intrinsics = Intrinsics{50, 50, 3.2, 2.5, 8, 6};
  c.frame.depth = cv::Mat(6, 8, CV_32FC1, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  c.frame.color = cv::Mat(6, 8, CV_8UC3, cv::Scalar(0, 0, 0));
  c.labels = cv::Mat(6, 8, CV_32SC1, cv::Scalar(0));
  c.frame.depth.at<float>(4, 1) = 0.8f;
  c.frame.color.at<cv::Vec3b>(4, 1) = cv::Vec3b(10, 20, 30);
  c.labels.at<int32_t>(4, 1) = 21;
  const Eigen::Vector3d p = c.frame.intrinsics.Unproject(1, 4, 0.8);
  MirrorCapture(&c);
  EXPECT_DOUBLE_EQ(c.frame.intrinsics.cx, 7 - 3.2);
  EXPECT_EQ(c.frame.depth.at<float>(4, 6), 0.8f);
  EXPECT_TRUE(std::isnan(c.frame.depth.at<float>(4, 1)));
  EXPECT_EQ(c.frame.color.at<cv::Vec3b>(4, 6), cv::Vec3b(10, 20, 30));
  EXPECT_EQ(c.labels.at<int32_t>(4, 6), 21);
  const Eigen::Vector3d q = c.frame.intrinsics.Unproject(6, 4, 0.8);
  EXPECT_NEAR(q.x(), -p.x(), 1e-12);
  EXPECT_NEAR(q.y(), p.y(), 1e-12);
  FrameLabel label;
  label.objects.push_back({});
  label.objects[0].bbox = cv::Rect(1, 2, 3, 2);  // columns 1-3 -> 4-6 of 8
  MirrorLabel(&label, 8);
  EXPECT_EQ(label.objects[0].bbox, cv::Rect(4, 2, 3, 2));
}

TEST(RealSuite, MedianSizeErrorSkipsUnlabelledExtents) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  std::vector<RealSize> sizes = {{2, {0.10, 0.05, 0.08}, {0.11, 0.05, 0.08}},
                                 {3, {0.20, 0.10, nan}, {0.23, 0.10, 0.30}},
                                 {4, {0.10, 0.10, 0.10}, {0.10, 0.12, 0.11}}};
  EXPECT_NEAR(MedianSizeError(sizes, 0), 0.01, 1e-12);
  EXPECT_NEAR(MedianSizeError(sizes, 1), 0.0, 1e-12);
  EXPECT_NEAR(MedianSizeError(sizes, 2), 0.005, 1e-12);  // of 0 and 0.01; the NaN skipped
  EXPECT_TRUE(std::isnan(MedianSizeError({}, 0)));
}

TEST(RealSuite, CategoriesFromFileNames) {
  EXPECT_EQ(OsdCategory("/x/learn0.pcd"), "boxes");
  EXPECT_EQ(OsdCategory("learn16.pcd"), "boxes");
  EXPECT_EQ(OsdCategory("learn17.pcd"), "stacked");
  EXPECT_EQ(OsdCategory("learn25.pcd"), "occluded");
  EXPECT_EQ(OsdCategory("learn44.pcd"), "cylindric");
  EXPECT_EQ(OsdCategory("test43.pcd"), "mixed");
  EXPECT_EQ(OsdCategory("test55.pcd"), "complex");
  EXPECT_EQ(OsdCategory("frame.pcd"), "other");
}

TEST(RealSuite, MissingFolderIsAnError) {
  RealSuiteOptions o;
  o.data_dir = "/nonexistent/mosd";
  auto r = RunRealSuite(o);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kNotFound);
}

}  // namespace
}  // namespace scenekb::perception
