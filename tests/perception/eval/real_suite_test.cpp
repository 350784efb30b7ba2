// The real-capture suite on ../shared/data/mosd (52 labelled captures, two of
// them unorganized clouds): the figures reached must not regress. The floors
// are the figures measured when they were set, minus a small margin; raise
// them when segmentation or relations improve.
#include <gtest/gtest.h>

#include <filesystem>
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
  const std::map<std::string, double> f_floors = {{"on", 0.69}, {"on_table", 0.87}, {"clear", 0.84}, {"near", 0.25}};
  for (const auto& [rel, f] : f_floors) {
    ASSERT_TRUE(r->total.relations.count(rel)) << rel;
    EXPECT_GE(r->total.relations.at(rel).f_score(), f) << rel;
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
