// scenekb-segment --png as a user runs it: the support plane is drawn
// (hatched) where the renderer's truth has the table top, and nowhere on
// the objects or the floor; every segment's id is written large enough to
// read.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <string>

#include <opencv2/imgcodecs.hpp>

#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/temp_dir.h"

namespace scenekb::perception {
namespace {

TEST(SegmentTool, PngHatchesTheSupportPlaneOnlyOnTheTable) {
  const std::string scene_path =
      std::string(SCENEKB_SOURCE_DIR) + "/examples/scenes/tabletop_blocks.json";
  scenekb::testing::TempDir dir("scenekb_segment_png");
  const std::string png = dir.path() + "/seg.png";
  const std::string cmd = std::string(SCENEKB_BINARY_DIR) + "/perception/scenekb-segment render:" +
                          scene_path + " --png " + png + " > " + dir.path() + "/out.txt";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  const cv::Mat img = cv::imread(png, cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());

  // Truth: the first frame as the tool saw it (Render is deterministic).
  auto scene = LoadScene(scene_path);
  ASSERT_TRUE(scene.ok()) << scene.status().ToString();
  auto renderer = Renderer::Create(*scene);
  ASSERT_TRUE(renderer.ok()) << renderer.status().ToString();
  const RenderedFrame rf = (*renderer)->Render(0);
  ASSERT_EQ(img.size(), rf.object_ids.size());
  const cv::Vec3b hatch(160, 110, 80);  // the tool's plane color (BGR)
  int table = 0, table_hatched = 0, object = 0, object_hatched = 0, floor = 0, floor_hatched = 0;
  for (int v = 0; v < img.rows; ++v) {
    for (int u = 0; u < img.cols; ++u) {
      const bool hatched = img.at<cv::Vec3b>(v, u) == hatch;
      const float z = rf.exact_depth.at<float>(v, u);
      if (!(z > 0) || std::isnan(rf.frame.depth.at<float>(v, u))) continue;
      const double height =
          (rf.frame.world_T_camera * rf.frame.intrinsics.Unproject(u, v, z)).z();
      if (rf.object_ids.at<uint16_t>(v, u) != 0) {
        // An object's lowest 1.5 cm lie within the plane's band; above it, none.
        if (height > 0.02) {
          ++object;
          object_hatched += hatched;
        }
        continue;
      }
      // The hatching covers half of the plane's pixels ((u + v) % 8 < 4).
      if (std::abs(height) < 0.005 && (u + v) % 8 < 4) {
        ++table;
        table_hatched += hatched;
      } else if (height < -0.3) {
        ++floor;
        floor_hatched += hatched;
      }
    }
  }
  ASSERT_GT(table, 10000);
  ASSERT_GT(object, 1000);
  EXPECT_GT(table_hatched, 0.9 * table) << table_hatched << " of " << table;
  EXPECT_EQ(object_hatched, 0) << "of " << object;
  EXPECT_EQ(floor_hatched, 0) << "of " << floor;
}

}  // namespace
}  // namespace scenekb::perception
