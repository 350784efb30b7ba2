// Segmentation on rendered scenes (truth from the renderer's geometry) and on
// bad input. Real captures: segmentation_real_test.cpp.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "scenekb/perception/segmentation/segmentation.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/data.h"

namespace scenekb::perception {
namespace {

struct SceneStats {
  int objects = 0, found = 0, size_ok = 0, segments = 0;
};

// Renders frame `frame` of a scene, segments it and checks every visible
// true object: one segment with mask IoU >= 0.7 (over pixels with depth),
// its box size within 1 cm + 10 % (z directly; x/y as the sorted pair,
// against the box's extent in the segmenter's support frame; x/y skipped
// with heights_only), no extra segments, and the support plane.
SceneStats CheckRendered(const SceneDescription& desc, int frame, bool heights_only = false) {
  SceneStats st;
  const SceneDescription* scene = &desc;
  auto renderer = Renderer::Create(desc);
  EXPECT_TRUE(renderer.ok()) << renderer.status().ToString();
  if (!renderer.ok()) return st;
  const RenderedFrame rf = (*renderer)->Render(frame);
  const bool ground = scene->scenario == "ground";
  const Segmenter seg(ground ? Segmenter::Config::Ground() : Segmenter::Config::Tabletop());
  auto r = seg.Segment(rf.frame);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  if (!r.ok()) return st;
  EXPECT_TRUE(r->has_support) << scene->name;
  if (r->has_support) {
    const SupportPlane& t = rf.truth.support;
    const double angle = std::acos(std::clamp(r->support.normal_camera.dot(t.normal_camera), -1.0, 1.0));
    EXPECT_LT(angle * 180 / M_PI, 2.0) << scene->name << ": support normal";
    EXPECT_NEAR(r->support.d_camera, t.d_camera, 0.01) << scene->name << ": support offset";
  }
  st.segments = static_cast<int>(r->segments.size());
  cv::Mat valid = rf.frame.depth == rf.frame.depth;  // not NaN
  std::string line = scene->name + ":";
  for (const ObjectTruth& obj : rf.truth.objects) {
    if (obj.valid_depth_pixels < 300) continue;  // hardly visible
    ++st.objects;
    cv::Mat truth = (rf.object_ids == obj.label) & valid;
    double best = 0;
    const Segment* bs = nullptr;
    for (const Segment& s : r->segments) {
      const double inter = cv::countNonZero(truth & s.mask);
      const double uni = cv::countNonZero(truth | s.mask);
      const double iou = uni > 0 ? inter / uni : 0;
      if (iou > best) best = iou, bs = &s;
    }
    char buf[200];
    if (best >= 0.7 && bs) {
      ++st.found;
      const Eigen::Vector3d& a = bs->box.size;
      // The segment's box is axis-aligned in the segmenter's support frame,
      // whose x axis is the camera's x axis on the plane: rotated about z by
      // the camera azimuth against the world frame of the truth. Boxes (and
      // cars) are compared with their footprint's extent in that frame.
      Eigen::Vector3d b = obj.box.size;
      if (obj.kind == "box" || obj.kind == "car") {
        const Eigen::Vector3d cam_x = rf.frame.world_T_camera.linear().col(0);
        const double theta = obj.yaw_rad - std::atan2(cam_x.y(), cam_x.x());
        const double c = std::abs(std::cos(theta)), sn = std::abs(std::sin(theta));
        b.x() = c * obj.size.x() + sn * obj.size.y();
        b.y() = sn * obj.size.x() + c * obj.size.y();
      }
      auto ok = [](double got, double want) { return std::abs(got - want) <= 0.01 + 0.1 * want; };
      const bool good = ok(a.z(), b.z()) &&
                        (heights_only || (ok(std::max(a.x(), a.y()), std::max(b.x(), b.y())) &&
                                          ok(std::min(a.x(), a.y()), std::min(b.x(), b.y()))));
      st.size_ok += good;
      // Rounded objects (balls, pins) show only their front: the segmenter
      // takes a part whose surface curves under at its base as deep as it
      // is wide, so their sizes are asserted too.
      std::snprintf(buf, sizeof buf, " %s IoU %.2f size %.3fx%.3fx%.3f (true %.3fx%.3fx%.3f)%s",
                    obj.id.c_str(), best, a.x(), a.y(), a.z(), b.x(), b.y(), b.z(),
                    good ? "" : " SIZE OFF");
      EXPECT_TRUE(good) << scene->name << "/" << obj.id << ": size off";
    } else {
      std::snprintf(buf, sizeof buf, " %s NOT FOUND (best IoU %.2f)", obj.id.c_str(), best);
      ADD_FAILURE() << scene->name << "/" << obj.id << ": best IoU " << best;
    }
    line += buf;
  }
  std::printf("%s  [%d objects, %d found, %d sizes ok, %d segments, %.1f ms]\n", line.c_str(),
              st.objects, st.found, st.size_ok, st.segments,
              r->ms_normals + r->ms_planes + r->ms_clusters + r->ms_features);
  EXPECT_EQ(st.segments, st.objects) << scene->name << ": extra segments";
  return st;
}

SceneStats CheckScene(const std::string& json, bool heights_only = false) {
  auto scene = ParseScene(json, "test scene");
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  if (!scene.ok()) return {};
  return CheckRendered(*scene, 0, heights_only);
}

const char* kTableHead = R"("scenario":"tabletop",
  "support":{"kind":"table","extent":[1.4,0.9],"texture":"wood","floor":true},
  "camera":{"trajectory":{"type":"static","position":[0,-0.8,0.55],"look_at":[0,0.05,0]}},
  "noise":{"enabled":true,"seed":7},)";

std::string Table(const std::string& name, const std::string& objects) {
  return std::string("{\"name\":\"") + name + "\"," + kTableHead + "\"objects\":[" + objects + "]}";
}

TEST(SegmentationRendered, TabletopSingleBox) {
  const auto s = CheckScene(Table("single_box",
      R"({"id":"b","kind":"box","size":[0.12,0.08,0.06],"position":[0,0.05],"color":"red"})"));
  EXPECT_EQ(s.found, s.objects);
}

TEST(SegmentationRendered, TabletopSeparateShapes) {
  const auto s = CheckScene(Table("separate_shapes", R"(
    {"id":"box","kind":"box","size":[0.10,0.07,0.05],"position":[-0.22,0.05],"color":"blue"},
    {"id":"can","kind":"cylinder","diameter":0.066,"height":0.12,"position":[-0.05,0.12],"color":"red"},
    {"id":"ball","kind":"sphere","diameter":0.07,"position":[0.08,-0.02],"color":"orange"},
    {"id":"tall","kind":"box","size":[0.06,0.06,0.15],"position":[0.22,0.10],"color":"green"})"));
  EXPECT_EQ(s.found, s.objects);
}

TEST(SegmentationRendered, TabletopStacks) {
  const auto s = CheckScene(Table("stacks", R"(
    {"id":"base","kind":"box","size":[0.16,0.12,0.06],"position":[-0.15,0.08],"color":"blue"},
    {"id":"top","kind":"box","size":[0.08,0.07,0.08],"on":"base","color":"yellow"},
    {"id":"tin","kind":"cylinder","diameter":0.14,"height":0.07,"position":[0.15,0.05],"color":"white"},
    {"id":"can","kind":"cylinder","diameter":0.06,"height":0.10,"on":"tin","color":"red"})"));
  EXPECT_EQ(s.found, s.objects);
}

TEST(SegmentationRendered, TabletopThreeLevelStack) {
  const auto s = CheckScene(Table("three_level", R"(
    {"id":"l1","kind":"box","size":[0.20,0.14,0.05],"position":[0,0.08],"color":"brown"},
    {"id":"l2","kind":"box","size":[0.14,0.10,0.07],"on":"l1","color":"green"},
    {"id":"l3","kind":"box","size":[0.08,0.06,0.05],"on":"l2","color":"pink"})"));
  EXPECT_EQ(s.found, s.objects);
}

// Books lying on books, each pair one color, seen from above as in the mOSD
// captures (0.5-0.7 m): the lower book (2-2.5 cm) is too thin for a support
// level and there is no color step, so only the concave crease where the
// upper book's side meets the lower one's top separates them; the can's
// convex rim and the box's convex edges must not be cut. (Farther away or
// from lower down, the strip of the lower book left beside the crease gets
// too small to be a piece of its own.)
TEST(SegmentationRendered, BooksLyingOnBooksSplitAtTheirCreases) {
  const auto s = CheckScene(R"({"name":"books_on_books","scenario":"tabletop",
    "support":{"kind":"table","extent":[1.4,0.9],"texture":"wood","floor":true},
    "camera":{"trajectory":{"type":"static","position":[0,-0.5,0.6],"look_at":[0,0.08,0]}},
    "noise":{"enabled":true,"seed":7},"objects":[
    {"id":"book1","kind":"box","size":[0.24,0.17,0.025],"position":[-0.13,0.10],"color":"blue"},
    {"id":"book2","kind":"box","size":[0.17,0.11,0.025],"on":"book1","offset":[0.0,0.02],"yaw_deg":12,"color":"blue"},
    {"id":"book3","kind":"box","size":[0.21,0.15,0.02],"position":[0.14,0.09],"color":"red"},
    {"id":"book4","kind":"box","size":[0.14,0.09,0.02],"on":"book3","offset":[0.01,0.02],"yaw_deg":-10,"color":"red"},
    {"id":"can","kind":"cylinder","diameter":0.066,"height":0.12,"position":[0.02,-0.04],"color":"green"},
    {"id":"box","kind":"box","size":[0.08,0.06,0.10],"position":[0.02,0.26],"yaw_deg":30,"color":"yellow"}]})");
  EXPECT_EQ(s.found, s.objects);
  EXPECT_EQ(s.objects, 6);
}

// Touching neighbours: the low box beside the tall one is split off outside
// the tall box's footprint. Eight objects: o5 stands flush enough on the 4 cm
// box o4 that the uncovered strip of o4's top is too thin for a support
// level (split at the color step instead), and the toy car's cabin on its
// body is one object (same uniform color on both sides of the level).
TEST(SegmentationRendered, TabletopTouchingNeighbours) {
  // A tall box touching a low one, and a can touching a box's side.
  const auto s = CheckScene(Table("touching", R"(
    {"id":"low","kind":"box","size":[0.12,0.10,0.05],"position":[-0.16,0.08],"color":"blue"},
    {"id":"tall","kind":"box","size":[0.07,0.07,0.16],"position":[-0.065,0.08],"color":"red"},
    {"id":"box","kind":"box","size":[0.10,0.10,0.08],"position":[0.14,0.10],"color":"yellow"},
    {"id":"can","kind":"cylinder","diameter":0.06,"height":0.12,"position":[0.14,0.02],"color":"green"})"));
  EXPECT_EQ(s.found, s.objects);
}

TEST(SegmentationRendered, TabletopEightObjects) {
  const auto s = CheckScene(Table("eight", R"(
    {"id":"o1","kind":"box","size":[0.08,0.06,0.05],"position":[-0.30,0.00],"color":"red"},
    {"id":"o2","kind":"cylinder","diameter":0.06,"height":0.10,"position":[-0.18,0.05],"color":"green"},
    {"id":"o3","kind":"sphere","diameter":0.07,"position":[-0.06,-0.02],"color":"blue"},
    {"id":"o4","kind":"box","size":[0.10,0.08,0.04],"position":[0.06,0.02],"color":"yellow"},
    {"id":"o5","kind":"box","size":[0.05,0.05,0.05],"on":"o4","color":"purple"},
    {"id":"o6","kind":"cylinder","diameter":0.08,"height":0.06,"position":[0.20,0.00],"color":"orange"},
    {"id":"o7","kind":"box","size":[0.07,0.07,0.12],"position":[-0.12,0.22],"color":"white"},
    {"id":"o8","kind":"car","size":[0.14,0.07,0.06],"position":[0.12,0.22],"color":"pink"})"));
  EXPECT_EQ(s.found, s.objects);
}

// Flush stacks: a block on a block of the same footprint shows no support
// level (the lower top is hidden), only a color boundary along a horizontal
// line. The example scene over its whole camera arc.
TEST(SegmentationRendered, FlushStackExampleAllFrames) {
  auto scene = LoadScene(testing::SourceDir() + "/examples/scenes/tabletop_blocks.json");
  ASSERT_TRUE(scene.ok()) << scene.status().ToString();
  auto renderer = Renderer::Create(*scene);
  ASSERT_TRUE(renderer.ok());
  const int frames = (*renderer)->frame_count();
  ASSERT_GE(frames, 2);
  int objects = 0, found = 0;
  for (int f = 0; f < frames; ++f) {
    const SceneStats st = CheckRendered(*scene, f);
    objects += st.objects;
    found += st.found;
  }
  EXPECT_EQ(found, objects);
  EXPECT_GE(objects, 3 * frames);
}

// The ten-object example at frame 16 of its arc: the one-colored toy car's
// cabin meets its body at a concave crease, cut by the crease test along
// most of it; a gap narrower than the test's reach is left where the
// crease ends, and the car is one object through it. Config::close_crease_gaps
// (a heap's channel between two creases, segmentation_real_test) closes
// such a gap only where the colors across it differ, so the car stays whole.
TEST(SegmentationRendered, OneColoredCarKeepsTheGapInItsCrease) {
  auto scene = LoadScene(testing::SourceDir() + "/examples/scenes/tabletop_ten.json");
  ASSERT_TRUE(scene.ok()) << scene.status().ToString();
  const SceneStats st = CheckRendered(*scene, 16, /*heights_only=*/true);  // (the car yawed)
  EXPECT_EQ(st.found, st.objects);
  EXPECT_EQ(st.segments, st.objects);
}

// Seeded flush stacks of two and three blocks of different colors (the
// paper's palette), random sizes, yaws, small offsets and camera azimuths,
// on a table and on the ground (sizes x1.8, as in the evaluation suites).
// Sizes: heights are asserted; the footprint of a box yawed against the
// view comes out smaller than its axis-aligned extent (the box is fitted to
// the visible points, 1st-99th percentile), so x/y are printed only.
std::string FlushStackScene(std::mt19937& rng, bool ground, int index) {
  static const char* kPalette[] = {"red", "green", "blue", "yellow", "purple", "orange", "white"};
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<int> colors = {0, 1, 2, 3, 4, 5, 6};
  std::shuffle(colors.begin(), colors.end(), rng);
  const double k = ground ? 1.8 : 1.0;
  const double sx = (0.05 + 0.03 * u(rng)) * k, sy = (0.05 + 0.03 * u(rng)) * k;
  const double yaw = -30 + 60 * u(rng);
  const int levels = index % 3 == 2 ? 3 : 2;
  std::string objects;
  for (int l = 0; l < levels; ++l) {
    const double sz = (0.04 + 0.04 * u(rng)) * k;
    char buf[400];
    if (l == 0) {
      std::snprintf(buf, sizeof buf,
                    R"({"id":"b0","kind":"box","size":[%.3f,%.3f,%.3f],"position":[%.3f,%.3f],)"
                    R"("yaw_deg":%.1f,"color":"%s"})",
                    sx, sy, sz, (u(rng) - 0.5) * 0.1 * k, (u(rng) - 0.5) * 0.06 * k, yaw,
                    kPalette[colors[l]]);
    } else {
      std::snprintf(buf, sizeof buf,
                    R"(,{"id":"b%d","kind":"box","size":[%.3f,%.3f,%.3f],"on":"b%d",)"
                    R"("offset":[%.4f,%.4f],"yaw_deg":%.1f,"color":"%s"})",
                    l, sx, sy, sz, l - 1, (u(rng) - 0.5) * 0.008, (u(rng) - 0.5) * 0.008, yaw,
                    kPalette[colors[l]]);
    }
    objects += buf;
  }
  const double az = (-30 + 60 * u(rng)) * M_PI / 180;
  const double r = ground ? 1.2 : 0.75, h = ground ? 0.6 : 0.5;
  char head[700];
  std::snprintf(head, sizeof head,
                R"({"name":"flush_%s_%d","scenario":"%s","support":%s,)"
                R"("camera":{"trajectory":{"type":"static","position":[%.3f,%.3f,%.3f],)"
                R"("look_at":[0,0,%.3f]}},"noise":{"enabled":true,"seed":%d},"objects":[)",
                ground ? "ground" : "table", index, ground ? "ground" : "tabletop",
                ground ? R"({"kind":"ground","extent":[5,5],"texture":"noise","texture_scale":0.25})"
                       : R"({"kind":"table","extent":[1.4,0.9],"texture":"wood","floor":true})",
                r * std::sin(az), -r * std::cos(az), h, 0.05 * k, 100 + index);
  return std::string(head) + objects + "]}";
}

TEST(SegmentationRendered, FlushStacksSeeded) {
  std::mt19937 rng(20261213);
  int objects = 0, found = 0;
  for (int i = 0; i < 12; ++i) {
    const SceneStats st = CheckScene(FlushStackScene(rng, i >= 6, i), /*heights_only=*/true);
    objects += st.objects;
    found += st.found;
  }
  std::printf("flush stacks: %d of %d blocks found\n", found, objects);
  EXPECT_EQ(found, objects);
  EXPECT_GE(objects, 24);
}

// The number of segments of a scene JSON's first rendered frame under
// `config` (-1 when the scene or the segmentation fails, with the failure).
int SegmentCountWith(const std::string& json, const Segmenter::Config& config) {
  auto scene = ParseScene(json, "test scene");
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  if (!scene.ok()) return -1;
  auto renderer = Renderer::Create(*scene);
  EXPECT_TRUE(renderer.ok()) << renderer.status().ToString();
  if (!renderer.ok()) return -1;
  auto r = Segmenter(config).Segment((*renderer)->Render(0).frame);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? static_cast<int>(r->segments.size()) : -1;
}

// A flat object lying diagonally (a bag, 20 degrees to the view) with a box
// on its middle: the box cuts it into a left and a right piece whose
// footprint depth ranges shift along it and do not nest; they overlap, the
// box between them is nearer and their tops agree, so they are one object
// again (Config::rejoin_min_depth_overlap; at 1, nesting only, the bag
// stays in two pieces).
TEST(SegmentationRendered, DiagonalObjectUnderABoxIsOne) {
  const std::string json = Table("diagonal_bag", R"(
    {"id":"bag","kind":"box","size":[0.34,0.08,0.03],"position":[0,0.08],"yaw_deg":20,"color":"green"},
    {"id":"box","kind":"box","size":[0.10,0.12,0.07],"on":"bag","color":"red"})");
  const auto s = CheckScene(json);
  EXPECT_EQ(s.found, 2);
  EXPECT_EQ(s.segments, 2);
  Segmenter::Config nest_only = Segmenter::Config::Tabletop();
  nest_only.rejoin_min_depth_overlap = 1.0;
  EXPECT_EQ(SegmentCountWith(json, nest_only), 3);  // (the rule's case)
}

// A flat box (a thick book, 5 cm) with a wider box lying across it: the
// book's top shows in front of the box and as a strip beyond it, cut off
// from the rest and raised 5 cm, its foot seemingly hidden behind the box.
// The strip is level with the front part's top and only what lies on the
// book parts them in the image: one object (Config::join_level_tops;
// without it the strip is an object of its own).
TEST(SegmentationRendered, TopBeyondABoxLyingOnItJoinsIt) {
  const std::string json = Table("book_under_box", R"(
    {"id":"book","kind":"box","size":[0.20,0.30,0.05],"position":[0,0.08],"color":"blue"},
    {"id":"box","kind":"box","size":[0.24,0.08,0.05],"on":"book","offset":[0,-0.06],"color":"red"})");
  const auto s = CheckScene(json);
  EXPECT_EQ(s.found, 2);
  EXPECT_EQ(s.segments, 2);
  Segmenter::Config off = Segmenter::Config::Tabletop();
  off.join_level_tops = false;
  EXPECT_EQ(SegmentCountWith(json, off), 3);  // (the rule's case)
}

// A packet standing across a narrow book (overhanging it by 1 cm at the
// front and the back): the book is seen left and right of it, two pieces
// of one top. Between them, in the rows of the packet's foot, the packet
// stands on the hidden part and is no nearer than the line between the
// pieces' ends, so only the rows above its foot showed a nearer object; the
// foot of a part standing on the pieces' top bridges a row too
// (Config::rejoin_under_standing): one book again, as in mOSD test55
// mirrored (its book 3 under a packet); without it the book is in two.
TEST(SegmentationRendered, BookSeenOnBothSidesOfAPacketStandingOnItIsOne) {
  const std::string json = Table("packet_across_book", R"(
    {"id":"book","kind":"box","size":[0.30,0.07,0.03],"position":[0,0.08],"color":"green"},
    {"id":"packet","kind":"box","size":[0.06,0.09,0.12],"on":"book","color":"red"})");
  const auto s = CheckScene(json);
  EXPECT_EQ(s.found, 2);
  EXPECT_EQ(s.segments, 2);
  Segmenter::Config off = Segmenter::Config::Tabletop();
  off.rejoin_under_standing = false;
  EXPECT_EQ(SegmentCountWith(json, off), 3);  // (the rule's case)
}

TEST(SegmentationRendered, GroundObjectsAndStack) {
  const auto s = CheckScene(R"({"name":"ground","scenario":"ground",
    "support":{"kind":"ground","extent":[5,5],"texture":"noise","texture_scale":0.25},
    "camera":{"trajectory":{"type":"static","position":[0,-1.2,0.45],"look_at":[0,0.3,0.05]}},
    "noise":{"enabled":true,"seed":3},
    "objects":[
      {"id":"pin","kind":"pin","diameter":0.06,"height":0.19,"position":[-0.3,0.3],"color":"red"},
      {"id":"cyl","kind":"cylinder","diameter":0.08,"height":0.15,"position":[0,0.3],"color":"blue"},
      {"id":"ball","kind":"sphere","diameter":0.1,"position":[0.2,0.15],"color":"green"},
      {"id":"big","kind":"box","size":[0.2,0.16,0.1],"position":[0.45,0.35],"color":"purple"},
      {"id":"small","kind":"box","size":[0.1,0.08,0.08],"on":"big","color":"yellow"}]})");
  EXPECT_EQ(s.found, s.objects);
}

// The segmenter reuses per-thread buffers across calls (point lists,
// percentile selection, crease reaches and steps): a frame segmented again
// after another, different one gives exactly the segments (pixels, boxes,
// centroids) of its first call.
TEST(SegmentationRendered, SameSegmentsAgainAfterAnotherFrame) {
  std::vector<Frame> frames;
  for (const std::string& json :
       {Table("eight_again", R"(
    {"id":"o1","kind":"box","size":[0.08,0.06,0.05],"position":[-0.30,0.00],"color":"red"},
    {"id":"o2","kind":"cylinder","diameter":0.06,"height":0.10,"position":[-0.18,0.05],"color":"green"},
    {"id":"o4","kind":"box","size":[0.10,0.08,0.04],"position":[0.06,0.02],"color":"yellow"},
    {"id":"o5","kind":"box","size":[0.05,0.05,0.05],"on":"o4","color":"purple"},
    {"id":"o7","kind":"box","size":[0.07,0.07,0.12],"position":[-0.12,0.22],"color":"white"})"),
        Table("one_box_again",
              R"({"id":"b","kind":"box","size":[0.12,0.08,0.06],"position":[0,0.05],"color":"red"})")}) {
    auto scene = ParseScene(json, "test scene");
    ASSERT_TRUE(scene.ok()) << scene.status().ToString();
    auto renderer = Renderer::Create(*scene);
    ASSERT_TRUE(renderer.ok()) << renderer.status().ToString();
    frames.push_back((*renderer)->Render(0).frame);
  }
  const Segmenter seg(Segmenter::Config::Tabletop());
  auto same = [](const SegmentationResult& a, const SegmentationResult& b) {
    if (a.segments.size() != b.segments.size()) return false;
    for (size_t k = 0; k < a.segments.size(); ++k) {
      const Segment& s = a.segments[k];
      const Segment& t = b.segments[k];
      if (s.indices != t.indices || s.box.center != t.box.center || s.box.size != t.box.size ||
          s.center_camera != t.center_camera) {
        return false;
      }
    }
    return true;
  };
  std::vector<SegmentationResult> first;
  for (const Frame& f : frames) {
    auto r = seg.Segment(f);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ASSERT_FALSE(r->segments.empty());
    first.push_back(std::move(*r));
  }
  ASSERT_NE(first[0].segments.size(), first[1].segments.size());  // (different work per frame)
  for (size_t k = 0; k < frames.size(); ++k) {  // after the other frame
    auto r = seg.Segment(frames[k]);
    ASSERT_TRUE(r.ok());
    EXPECT_TRUE(same(*r, first[k])) << "frame " << k << " again";
  }
}

// ---- bad input ----

Frame GoodFrame() {
  Frame f;
  f.color = cv::Mat(480, 640, CV_8UC3, cv::Scalar(100, 100, 100));
  f.depth = cv::Mat(480, 640, CV_32FC1, cv::Scalar(1.0f));
  f.name = "synthetic";
  return f;
}

TEST(SegmentationBadInput, EmptyFrame) {
  Segmenter seg(Segmenter::Config::Tabletop());
  auto r = seg.Segment(Frame{});
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kInvalidArgument);
  EXPECT_NE(r.status().message().find("empty"), std::string::npos) << r.status().ToString();
}

TEST(SegmentationBadInput, AllNanDepth) {
  Segmenter seg(Segmenter::Config::Tabletop());
  Frame f = GoodFrame();
  f.depth.setTo(std::numeric_limits<float>::quiet_NaN());
  auto r = seg.Segment(f);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kInvalidArgument);
  EXPECT_NE(r.status().message().find("no valid depth"), std::string::npos)
      << r.status().ToString();
  // Everything beyond the range cut is the same as no depth.
  f.depth.setTo(5.0f);
  EXPECT_FALSE(seg.Segment(f).ok());
}

TEST(SegmentationBadInput, WrongSizesAndTypes) {
  Segmenter seg(Segmenter::Config::Tabletop());
  Frame f = GoodFrame();
  f.color = cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(0));
  auto r = seg.Segment(f);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("does not match"), std::string::npos) << r.status().ToString();

  f = GoodFrame();
  f.intrinsics.width = 320;
  r = seg.Segment(f);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("intrinsics"), std::string::npos) << r.status().ToString();

  f = GoodFrame();
  f.depth.convertTo(f.depth, CV_16UC1);
  r = seg.Segment(f);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("CV_32FC1"), std::string::npos) << r.status().ToString();
}

TEST(SegmentationBadInput, FlatWallHasNoObjects) {
  // A fronto-parallel wall: a plane, but nothing on it and no crash.
  Segmenter seg(Segmenter::Config::Tabletop());
  auto r = seg.Segment(GoodFrame());
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_TRUE(r->segments.empty());
}

TEST(SegmentationBadInput, BadConfig) {
  Segmenter::Config c = Segmenter::Config::Tabletop();
  c.subsample = 0;
  EXPECT_FALSE(c.Validate().ok());
  Segmenter seg(c);
  auto r = seg.Segment(GoodFrame());
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("subsample"), std::string::npos);
  c = Segmenter::Config::Ground();
  c.min_cluster_points_1m = 10;
  c.max_cluster_points_1m = 5;
  EXPECT_FALSE(c.Validate().ok());
  c = Segmenter::Config::Tabletop();
  c.crease_angle_deg = 10;  // below the weak (color-backed) angle
  EXPECT_NE(c.Validate().message().find("crease"), std::string::npos);
  c = Segmenter::Config::Tabletop();
  c.depth_step_ratio = 0.5;
  EXPECT_NE(c.Validate().message().find("depth_step_ratio"), std::string::npos);
  c = Segmenter::Config::Tabletop();
  c.crease_convex_patch_deg = 0;
  EXPECT_FALSE(c.Validate().ok());
  c = Segmenter::Config::Tabletop();
  c.min_footprint_join_contact_m = -0.01;
  EXPECT_NE(c.Validate().message().find("min_footprint_join_contact_m"), std::string::npos);
  c = Segmenter::Config::Tabletop();
  c.rejoin_min_depth_overlap = 0;
  EXPECT_NE(c.Validate().message().find("rejoin_min_depth_overlap"), std::string::npos);
  c = Segmenter::Config::Tabletop();
  c.min_top_support_fraction = 1.5;
  EXPECT_NE(c.Validate().message().find("min_top_support_fraction"), std::string::npos);
  c = Segmenter::Config::Tabletop();
  c.min_inclined_seam_m = 0;
  EXPECT_NE(c.Validate().message().find("min_inclined_seam_m"), std::string::npos);
  c = Segmenter::Config::Tabletop();
  c.continue_max_turn_deg = -1;
  EXPECT_NE(c.Validate().message().find("continue_max_turn_deg"), std::string::npos);
  c = Segmenter::Config::Tabletop();
  c.foot_max_angle_deg = 90;
  EXPECT_NE(c.Validate().message().find("foot_max_angle_deg"), std::string::npos);
  c = Segmenter::Config::Tabletop();
  c.foot_max_offset_m = -0.01;
  EXPECT_NE(c.Validate().message().find("foot_max_offset_m"), std::string::npos);
}

}  // namespace
}  // namespace scenekb::perception
