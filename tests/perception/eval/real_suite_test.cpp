// The real-capture suite on ../shared/data/mosd (52 labelled captures, two of
// them unorganized clouds): the figures reached must not regress. The floors
// are the figures measured when they were set, minus a small margin; raise
// them when segmentation or relations improve.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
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
  const std::map<std::string, Floor> floors = {
      {"boxes", {0.97, 0.97}},     {"stacked", {0.95, 0.95}}, {"occluded", {0.87, 0.93}},
      {"cylindric", {0.94, 0.90}},   {"mixed", {0.95, 0.86}},     {"complex", {0.93, 0.86}}};
  for (const auto& [cat, f] : floors) {
    ASSERT_TRUE(r->categories.count(cat)) << cat;
    const RealTotals& t = r->categories.at(cat);
    EXPECT_GE(t.recall(), f.recall) << cat;
    EXPECT_GE(t.precision(), f.precision) << cat;
  }
  EXPECT_EQ(r->total.no_support, 0);  // (test59: a table cut into pieces by books)
  // Relation F, from the segments (the daemon's path: 0.83 / 0.95 / 0.95 /
  // 0.52 when set) and from the labelled masks (the world model and
  // relations alone: 0.99 / 0.99 / 1.00 / 0.65 when set; what the masks mode
  // misses is the relation code's own).
  const std::map<std::string, double> f_floors = {
      {"on", 0.80}, {"on_table", 0.93}, {"clear", 0.93}, {"near", 0.48}};
  const std::map<std::string, double> mask_f_floors = {
      {"on", 0.98}, {"on_table", 0.98}, {"clear", 0.99}, {"near", 0.62}};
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
