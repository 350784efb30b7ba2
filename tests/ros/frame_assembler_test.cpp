// FrameAssembler (ros/src/ros_internal.h): sensor_msgs/Image pairs to
// Frames — every supported encoding, byte order, missing depth, the
// approximate-time pairing, and what is dropped and counted. No master.
// (C++17, like every file with ROS 1 message headers.)
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <vector>

#include "ros_internal.h"

namespace scenekb::ros {
namespace {

sensor_msgs::ImagePtr MakeImage(const std::string& encoding, int w, int h, int bytes_per_pixel,
                                double stamp_s) {
  auto m = boost::make_shared<sensor_msgs::Image>();
  m->header.stamp = ::ros::Time(stamp_s);
  m->header.frame_id = "/cam";
  m->encoding = encoding;
  m->width = static_cast<uint32_t>(w);
  m->height = static_cast<uint32_t>(h);
  m->step = static_cast<uint32_t>(w * bytes_per_pixel);
  m->data.assign(static_cast<size_t>(m->step) * h, 0);
  return m;
}

struct Fixture : ::testing::Test {
  void SetUp() override { ::ros::Time::init(); }
  FrameAssembler Make(Options o = {}) {
    return FrameAssembler(
        std::move(o),
        [this](const std::string& camera, const ::ros::Time&) -> Result<Eigen::Isometry3d> {
          lookups.push_back(camera);
          if (camera != "cam") return Status::NotFound("no such frame");
          Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
          t.translation() = Eigen::Vector3d(1, 2, 3);
          return t;
        },
        [this](perception::Frame f) { frames.push_back(std::move(f)); });
  }
  // Adds color + depth at stamps k * 0.1 (k = 0..n-1); approximate-time
  // pairing emits a pair once a later message shows it is complete.
  void Feed(FrameAssembler& a, int n, const std::string& color_enc, int color_bpp,
            sensor_msgs::ImagePtr depth_template) {
    for (int k = 0; k < n; ++k) {
      auto c = MakeImage(color_enc, 4, 2, color_bpp, 1.0 + 0.1 * k);
      for (size_t i = 0; i < c->data.size(); ++i) c->data[i] = static_cast<uint8_t>(i % 251);
      auto d = boost::make_shared<sensor_msgs::Image>(*depth_template);
      d->header.stamp = c->header.stamp;
      a.AddColor(c);
      a.AddDepth(d);
    }
  }
  std::vector<perception::Frame> frames;
  std::vector<std::string> lookups;
};

sensor_msgs::ImagePtr Depth16(uint16_t mm, bool big_endian = false) {
  auto d = MakeImage("16UC1", 4, 2, 2, 0);
  d->is_bigendian = big_endian;
  for (size_t i = 0; i < d->data.size(); i += 2) {
    const uint16_t v = i == 0 ? 0 : mm;  // pixel 0: no depth
    d->data[i] = static_cast<uint8_t>(big_endian ? v >> 8 : v & 0xff);
    d->data[i + 1] = static_cast<uint8_t>(big_endian ? v & 0xff : v >> 8);
  }
  return d;
}

TEST_F(Fixture, Rgb8And16UC1Millimetres) {
  auto a = Make();
  Feed(a, 3, "rgb8", 3, Depth16(1500));
  ASSERT_GE(frames.size(), 1u);
  const perception::Frame& f = frames[0];
  ASSERT_EQ(f.color.type(), CV_8UC3);
  ASSERT_EQ(f.depth.type(), CV_32FC1);
  // rgb8 bytes 0,1,2 become B=2, G=1, R=0.
  EXPECT_EQ(f.color.at<cv::Vec3b>(0, 0), cv::Vec3b(2, 1, 0));
  EXPECT_TRUE(std::isnan(f.depth.at<float>(0, 0)));
  EXPECT_FLOAT_EQ(f.depth.at<float>(0, 1), 1.5f);
  EXPECT_EQ(f.stamp_ns, 1'000'000'000);
  EXPECT_FALSE(f.has_pose);
  EXPECT_TRUE(lookups.empty());
}

TEST_F(Fixture, BigEndianDepthAndBgra8) {
  auto a = Make();
  Feed(a, 3, "bgra8", 4, Depth16(2000, /*big_endian=*/true));
  ASSERT_GE(frames.size(), 1u);
  EXPECT_EQ(frames[0].color.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 1, 2));  // alpha byte 3 dropped
  EXPECT_EQ(frames[0].color.at<cv::Vec3b>(0, 1), cv::Vec3b(4, 5, 6));
  EXPECT_FLOAT_EQ(frames[0].depth.at<float>(0, 1), 2.0f);
}

TEST_F(Fixture, Float32MetresWithNaN) {
  auto d = MakeImage("32FC1", 4, 2, 4, 0);
  const float values[8] = {NAN, 0.75f, 0.f, -1.f, 1.25f, 1.25f, 1.25f, 1.25f};
  std::memcpy(d->data.data(), values, sizeof values);
  auto a = Make();
  Feed(a, 3, "bgr8", 3, d);
  ASSERT_GE(frames.size(), 1u);
  const cv::Mat& z = frames[0].depth;
  EXPECT_TRUE(std::isnan(z.at<float>(0, 0)));
  EXPECT_FLOAT_EQ(z.at<float>(0, 1), 0.75f);
  EXPECT_TRUE(std::isnan(z.at<float>(0, 2)));  // 0 = no depth
  EXPECT_TRUE(std::isnan(z.at<float>(0, 3)));  // negative = no depth
  EXPECT_EQ(frames[0].color.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 1, 2));  // bgr8 as is
}

TEST_F(Fixture, IntrinsicsFromCameraInfoScaledToTheImage) {
  auto a = Make();
  sensor_msgs::CameraInfo info;
  info.width = 8;
  info.height = 4;
  info.K = {500, 0, 3.5, 0, 400, 1.5, 0, 0, 1};
  a.AddInfo(info);
  Feed(a, 3, "rgb8", 3, Depth16(1000));
  ASSERT_GE(frames.size(), 1u);
  EXPECT_DOUBLE_EQ(frames[0].intrinsics.fx, 250);  // 4 of 8 columns
  EXPECT_DOUBLE_EQ(frames[0].intrinsics.fy, 200);
  EXPECT_DOUBLE_EQ(frames[0].intrinsics.cx, 1.75);
  EXPECT_EQ(frames[0].intrinsics.width, 4);
}

TEST_F(Fixture, UnsupportedEncodingIsDroppedAndCounted) {
  auto a = Make();
  Feed(a, 4, "yuv422", 2, Depth16(1000));
  EXPECT_TRUE(frames.empty());
  EXPECT_GE(a.counts().bad_encoding, 2u);
  EXPECT_EQ(a.counts().frames, 0u);
  EXPECT_NE(a.Summary().find("with an unsupported encoding"), std::string::npos);
}

TEST_F(Fixture, OutOfOrderMessagesAreDroppedAndCounted) {
  auto a = Make();
  Feed(a, 3, "rgb8", 3, Depth16(1000));
  auto old = Depth16(1000);
  old->header.stamp = ::ros::Time(1.05);  // before the last depth (1.2)
  a.AddDepth(old);
  EXPECT_EQ(a.counts().out_of_order, 1u);
  EXPECT_EQ(a.counts().depth, 4u);
}

TEST_F(Fixture, PoseFromTfWithTheLeadingSlashStripped) {
  Options o;
  o.world_frame = "map";
  auto a = Make(o);
  Feed(a, 3, "rgb8", 3, Depth16(1000));
  ASSERT_GE(frames.size(), 1u);
  EXPECT_EQ(lookups.front(), "cam");  // "/cam" as TUM writes it
  EXPECT_TRUE(frames[0].has_pose);
  EXPECT_EQ(frames[0].world_T_camera.translation(), Eigen::Vector3d(1, 2, 3));
}

TEST_F(Fixture, NoTransformDropsTheFrame) {
  Options o;
  o.world_frame = "map";
  auto a = Make(o);
  auto c = MakeImage("rgb8", 4, 2, 3, 1.0);
  c->header.frame_id = "elsewhere";
  for (int k = 0; k < 3; ++k) {
    auto ck = boost::make_shared<sensor_msgs::Image>(*c);
    ck->header.stamp = ::ros::Time(1.0 + 0.1 * k);
    auto d = Depth16(1000);
    d->header.stamp = ck->header.stamp;
    a.AddColor(ck);
    a.AddDepth(d);
  }
  EXPECT_TRUE(frames.empty());
  EXPECT_GE(a.counts().no_tf, 1u);
}

TEST_F(Fixture, ColorAndDepthOfDifferentSizesAreDropped) {
  auto a = Make();
  Feed(a, 3, "rgb8", 3, MakeImage("16UC1", 2, 2, 2, 0));
  EXPECT_TRUE(frames.empty());
  EXPECT_GE(a.counts().bad_encoding, 1u);
}

TEST_F(Fixture, FlushEmitsThePairThePolicyHoldsBack) {
  auto a = Make();
  for (int k = 0; k < 4; ++k) {  // depth 10 ms after its color, as in TUM's bags
    auto c = MakeImage("rgb8", 4, 2, 3, 1.0 + 0.1 * k);
    auto d = Depth16(1000);
    d->header.stamp = ::ros::Time(1.01 + 0.1 * k);
    a.AddColor(c);
    a.AddDepth(d);
  }
  EXPECT_LT(frames.size(), 4u);
  a.Flush();
  ASSERT_EQ(frames.size(), 4u);
  EXPECT_EQ(frames.back().stamp_ns, 1'300'000'000);
  EXPECT_EQ(a.counts().frames, 4u);
  EXPECT_EQ(a.counts().bad_encoding, 0u);  // the sentinels are not frames
  EXPECT_NE(a.Summary().find(", 0 color images unpaired"), std::string::npos) << a.Summary();
}

}  // namespace
}  // namespace scenekb::ros
