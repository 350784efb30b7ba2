// TopicsPreset (scenekb/ros/ros.h): the drivers' default topic names.
#include <gtest/gtest.h>

#include "scenekb/ros/ros.h"

namespace scenekb::ros {
namespace {

TEST(TopicsPreset, DriversDefaults) {
  auto openni = TopicsPreset("openni2");
  ASSERT_TRUE(openni.ok());
  EXPECT_EQ(openni->color, "/camera/rgb/image_raw");
  EXPECT_EQ(openni->depth, "/camera/depth_registered/image_raw");
  EXPECT_EQ(openni->info, "/camera/rgb/camera_info");
  auto astra = TopicsPreset("astra");
  ASSERT_TRUE(astra.ok());
  EXPECT_EQ(astra->depth, openni->depth);
  auto rs = TopicsPreset("realsense");
  ASSERT_TRUE(rs.ok());
  EXPECT_EQ(rs->color, "/camera/color/image_raw");
  EXPECT_EQ(rs->depth, "/camera/aligned_depth_to_color/image_raw");
  EXPECT_EQ(rs->info, "/camera/color/camera_info");
  auto tum = TopicsPreset("tum");
  ASSERT_TRUE(tum.ok());
  EXPECT_EQ(tum->color, "/camera/rgb/image_color");
  EXPECT_EQ(tum->depth, "/camera/depth/image");
  // The default Options are the openni2 preset.
  Options o;
  EXPECT_EQ(o.topics.color, openni->color);
  EXPECT_EQ(o.topics.depth, openni->depth);
  EXPECT_EQ(o.topics.info, openni->info);
}

TEST(TopicsPreset, UnknownNamesThePresets) {
  auto bad = TopicsPreset("kinect9");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("openni2, astra, realsense or tum"), std::string::npos);
}

}  // namespace
}  // namespace scenekb::ros
