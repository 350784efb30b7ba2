// MatchObjectsToSegments: which segment shows which believed object (the KB
// ids drawn by the live view and scenekb-eval's annotated frames).
#include "scenekb/perception/world/segment_match.h"

#include <gtest/gtest.h>

namespace scenekb::perception {
namespace {

Box3 B(Eigen::Vector3d center, Eigen::Vector3d size) {
  Box3 b;
  b.center = center;
  b.size = size;
  return b;
}

TEST(SegmentMatch, NearestSegmentWithinReachEachSegmentOnce) {
  // Support frame = camera frame moved 1 m along z.
  Eigen::Isometry3d camera_T_support = Eigen::Isometry3d::Identity();
  camera_T_support.translation() = Eigen::Vector3d(0, 0, 1);
  const std::vector<Box3> objects = {
      B({0, 0, 0}, {0.1, 0.1, 0.1}),        // 0: centre at camera (0, 0, 1)
      B({0.02, 0, 0}, {0.1, 0.1, 0.1}),     // 1: 2 cm beside it
      B({0.5, 0, 0}, {0.06, 0.06, 0.06}),   // 2: far from every segment
  };
  // The visible part's centroid is nearer the camera than the box centre.
  const std::vector<Eigen::Vector3d> segments = {
      {0.021, 0, 0.97},  // nearest object 1 (d 3.0 cm), also within object 0's reach
      {0.0, 0, 0.965},   // object 0 (d 3.5 cm)
      {0.3, 0, 1.0},     // nobody's: object 2's reach is 6 cm
  };
  const std::vector<int> got = MatchObjectsToSegments(objects, segments, camera_T_support);
  ASSERT_EQ(got.size(), 3u);
  EXPECT_EQ(got[1], 0);
  EXPECT_EQ(got[0], 1);
  EXPECT_EQ(got[2], -1);
}

TEST(SegmentMatch, OneSegmentTwoObjectsGoesToTheNearer) {
  const std::vector<Box3> objects = {B({0, 0, 1}, {0.1, 0.1, 0.1}),
                                     B({0.04, 0, 1}, {0.1, 0.1, 0.1})};
  const std::vector<int> got =
      MatchObjectsToSegments(objects, {{0.035, 0, 1}}, Eigen::Isometry3d::Identity());
  EXPECT_EQ(got, (std::vector<int>{-1, 0}));
  EXPECT_TRUE(MatchObjectsToSegments({}, {{0, 0, 1}}, Eigen::Isometry3d::Identity()).empty());
  EXPECT_EQ(MatchObjectsToSegments(objects, {}, Eigen::Isometry3d::Identity()),
            (std::vector<int>{-1, -1}));
}

}  // namespace
}  // namespace scenekb::perception
