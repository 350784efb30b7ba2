// QuantizeColorGradient must give, byte for byte, what cv::linemod's own
// ColorGradient modality gives (process, quantize, pyrDown) on the same
// image and mask: rendered and real frames, crops touching the image's
// borders, odd sizes, masks, other thresholds, noise and flat images. And a
// FrameQuantization (crops with margins) must give what both modalities
// give on the whole frame.
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/rgbd/linemod.hpp>

#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/data.h"

#include "../../../perception/recognition/src/linemod_internal.h"

namespace sp = scenekb::perception;
namespace li = scenekb::perception::linemod_internal;

namespace {

// Levels of the modality's own pyramid for `image` and `mask`.
std::vector<cv::Mat> Reference(const cv::Mat& image, const cv::Mat& mask, float weak, int levels) {
  cv::linemod::ColorGradient modality(weak, 63, std::max(weak, 55.0f));
  cv::Ptr<cv::linemod::QuantizedPyramid> pyr = modality.process(image, mask);
  std::vector<cv::Mat> out;
  for (int l = 0; l < levels; ++l) {
    if (l > 0) pyr->pyrDown();
    pyr->quantize(out.emplace_back());
  }
  return out;
}

// Number of differing bytes over all levels (-1: sizes differ).
long Differences(const cv::Mat& image, const cv::Mat& mask, float weak, int levels,
                 long* nonzero = nullptr) {
  const std::vector<cv::Mat> want = Reference(image, mask, weak, levels);
  const std::vector<cv::Mat> got = li::QuantizeColorGradient(image, mask, weak, levels);
  if (want.size() != got.size()) return -1;
  long diff = 0;
  for (size_t l = 0; l < want.size(); ++l) {
    if (want[l].size() != got[l].size() || got[l].type() != CV_8UC1) return -1;
    diff += cv::countNonZero(want[l] != got[l]);
    if (nonzero) *nonzero += cv::countNonZero(want[l]);
  }
  return diff;
}

sp::RenderedFrame RenderTabletop() {
  const std::string scene = R"({"name": "color", "scenario": "tabletop",
    "support": {"kind": "table", "extent": [1.2, 0.8], "height": 0.72, "color": "brown", "texture": "noise", "texture_scale": 0.3},
    "camera": {"trajectory": {"type": "arc", "center": [0, 0, 0.75], "radius": 0.9, "height": 1.3,
               "from_deg": 0, "to_deg": 10, "frames": 2}},
    "noise": {"enabled": true, "seed": 3},
    "objects": [
      {"id": "box", "kind": "box", "size": [0.12, 0.10, 0.10], "position": [-0.2, 0.05], "yaw_deg": 20, "color": "red"},
      {"id": "can", "kind": "cylinder", "diameter": 0.07, "height": 0.12, "position": [0.05, -0.1], "color": "green"},
      {"id": "ball", "kind": "sphere", "diameter": 0.11, "position": [0.15, 0.1], "color": "blue"}]})";
  auto parsed = sp::ParseScene(scene);
  EXPECT_TRUE(parsed.ok()) << parsed.status().ToString();
  auto renderer = sp::Renderer::Create(*parsed);
  EXPECT_TRUE(renderer.ok()) << renderer.status().ToString();
  return (*renderer)->Render(1);
}

}  // namespace

TEST(LinemodColor, RenderedFrameCropsAndMasksEqualOpenCv) {
  const sp::RenderedFrame rf = RenderTabletop();
  const cv::Mat& color = rf.frame.color;
  ASSERT_EQ(color.type(), CV_8UC3);
  // A mask with holes: a disc and a ring.
  cv::Mat mask = cv::Mat::zeros(color.size(), CV_8UC1);
  cv::circle(mask, cv::Point(300, 250), 120, cv::Scalar(255), -1);
  cv::circle(mask, cv::Point(300, 250), 40, cv::Scalar(0), -1);
  long nonzero = 0;
  EXPECT_EQ(Differences(color, cv::Mat(), 10.0f, 2, &nonzero), 0);
  EXPECT_GT(nonzero, 5000) << "the rendered frame should have many oriented gradients";
  EXPECT_EQ(Differences(color, mask, 10.0f, 2), 0);
  // Crops as FrameQuantization takes them: inside, on each border, odd sizes.
  for (const cv::Rect& r : {cv::Rect(100, 80, 200, 160), cv::Rect(0, 0, 97, 61),
                            cv::Rect(color.cols - 75, color.rows - 53, 75, 53),
                            cv::Rect(13, 200, 301, 7), cv::Rect(400, 3, 9, 250)}) {
    SCOPED_TRACE(testing::Message() << r);
    EXPECT_EQ(Differences(color(r).clone(), cv::Mat(), 10.0f, 2), 0);
    EXPECT_EQ(Differences(color(r).clone(), mask(r).clone(), 10.0f, 2), 0);
  }
  // Other thresholds and pyramid depths.
  EXPECT_EQ(Differences(color, cv::Mat(), 25.0f, 3), 0);
  EXPECT_EQ(Differences(color, mask, 3.5f, 1), 0);
}

TEST(LinemodColor, NoiseFlatAndTinyImagesEqualOpenCv) {
  cv::Mat noise(123, 157, CV_8UC3);
  cv::RNG rng(11);
  rng.fill(noise, cv::RNG::UNIFORM, 0, 256);
  long nonzero = 0;
  EXPECT_EQ(Differences(noise, cv::Mat(), 10.0f, 2, &nonzero), 0);
  EXPECT_GT(nonzero, 100);
  // Stripes: ties between channels and orientations on bin edges.
  cv::Mat stripes(64, 96, CV_8UC3);
  for (int r = 0; r < stripes.rows; ++r)
    for (int c = 0; c < stripes.cols; ++c)
      stripes.at<cv::Vec3b>(r, c) = ((r + c) / 5) % 2 ? cv::Vec3b(200, 200, 200) : cv::Vec3b(20, 20, 20);
  EXPECT_EQ(Differences(stripes, cv::Mat(), 10.0f, 2), 0);
  const cv::Mat flat(50, 40, CV_8UC3, cv::Scalar(90, 120, 30));
  nonzero = 0;
  EXPECT_EQ(Differences(flat, cv::Mat(), 10.0f, 2, &nonzero), 0);
  EXPECT_EQ(nonzero, 0);
  for (const cv::Size s : {cv::Size(2, 2), cv::Size(3, 3), cv::Size(17, 3), cv::Size(3, 17)}) {
    cv::Mat tiny(s, CV_8UC3);
    rng.fill(tiny, cv::RNG::UNIFORM, 0, 256);
    EXPECT_EQ(Differences(tiny, cv::Mat(), 10.0f, 1), 0) << s;
  }
}

TEST(LinemodColor, RealCaptureEqualsOpenCv) {
  SCENEKB_REQUIRE_DATA(mosd, "mosd");
  auto frame = sp::ReadPcdFrame(mosd + "/learn21.pcd");
  ASSERT_TRUE(frame.ok()) << frame.status().ToString();
  const cv::Mat& color = frame->frame.color;
  long nonzero = 0;
  EXPECT_EQ(Differences(color, cv::Mat(), 10.0f, 2, &nonzero), 0);
  EXPECT_GT(nonzero, 5000);
  cv::Mat mask = cv::Mat::zeros(color.size(), CV_8UC1);
  mask(cv::Rect(150, 100, 300, 250)).setTo(255);
  EXPECT_EQ(Differences(color(cv::Rect(130, 80, 340, 290)).clone(),
                        mask(cv::Rect(130, 80, 340, 290)).clone(), 10.0f, 2),
            0);
}

// FrameQuantization computes crops around its areas with a margin per
// modality: inside the areas, the same bytes as the modalities on the whole
// frame, at both levels, for color gradients and normals.
TEST(LinemodQuantization, FrameCropsEqualWholeFrame) {
  const sp::RenderedFrame rf = RenderTabletop();
  const sp::LinemodParams params;
  cv::Ptr<cv::linemod::Detector> detector = li::MakeDetector(params);
  auto image = li::PrepareImage(rf.frame.color, rf.frame.depth, params);
  ASSERT_TRUE(image.ok()) << image.status().ToString();
  const cv::Rect frame(0, 0, image->color.cols, image->color.rows);
  cv::Mat mask = cv::Mat::zeros(image->color.size(), CV_8UC1);
  cv::circle(mask, cv::Point(300, 250), 150, cv::Scalar(255), -1);
  // Areas: each object's box with some room, overlapping, plus pieces on
  // every edge of the frame.
  std::vector<cv::Rect> areas = {cv::Rect(0, 0, 64, 48), cv::Rect(frame.width - 70, frame.height - 40, 70, 40),
                                 cv::Rect(0, 300, 41, 77), cv::Rect(333, 0, 58, 31)};
  for (const sp::ObjectTruth& o : rf.truth.objects) {
    const cv::Rect box = cv::boundingRect(rf.object_ids == o.label);
    ASSERT_GT(box.area(), 100) << o.id;
    areas.push_back(cv::Rect(box.x - 11, box.y - 7, box.width + 23, box.height + 15) & frame);
  }
  for (const cv::Mat& m : {cv::Mat(), mask}) {
    li::FrameQuantization q(*detector, *image, m, areas);
    ASSERT_TRUE(q.Ensure(areas).ok());
    const std::vector<cv::Ptr<cv::linemod::Modality>> modalities = detector->getModalities();
    const std::vector<cv::Mat> sources = {image->color, image->depth_mm};
    long nonzero = 0;
    for (size_t i = 0; i < modalities.size(); ++i) {
      cv::Ptr<cv::linemod::QuantizedPyramid> pyr = modalities[i]->process(sources[i], m);
      for (int l = 0; l < detector->pyramidLevels(); ++l) {
        if (l > 0) pyr->pyrDown();
        cv::Mat whole;
        pyr->quantize(whole);
        for (const cv::Rect& a : areas) {
          const cv::Rect inside = a & frame;
          cv::Mat got;
          ASSERT_TRUE(q.Crop(static_cast<int>(i), l, inside, &got));
          const cv::Rect at_l(inside.x >> l, inside.y >> l, inside.width >> l, inside.height >> l);
          ASSERT_EQ(got.size(), at_l.size());
          EXPECT_EQ(cv::countNonZero(got != whole(at_l)), 0)
              << modalities[i]->name() << " level " << l << " area " << a << (m.empty() ? "" : " masked");
          nonzero += cv::countNonZero(got);
        }
      }
    }
    EXPECT_GT(nonzero, 5000);
  }
}
