// Segmentation on real captures: the labelled mOSD learn scenes (object
// recall/precision at mask IoU >= 0.5 against the dataset's per-point labels)
// and the unlabelled PCL grabber floor frame (regions from its SOURCE.md).
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <map>
#include <string>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/segmentation/segmentation.h"
#include "support/data.h"

namespace scenekb::perception {
namespace {

// IoU of a segment mask with the pixels whose label // 10 == id.
double MaskIou(const Segment& s, const cv::Mat& labels, int id) {
  int inter = 0, uni = 0;
  for (int v = 0; v < labels.rows; ++v) {
    const int* lr = labels.ptr<int>(v);
    const uint8_t* mr = s.mask.ptr<uint8_t>(v);
    for (int u = 0; u < labels.cols; ++u) {
      const bool a = mr[u] != 0, b = lr[u] / 10 == id;
      inter += a && b;
      uni += a || b;
    }
  }
  return uni ? static_cast<double>(inter) / uni : 0.0;
}

TEST(SegmentationReal, MosdObjectsRecallPrecision) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  std::ifstream in(testing::SourceDir() + "/tests/data/mosd_expected.json");
  ASSERT_TRUE(in.good());
  const nlohmann::json expected = nlohmann::json::parse(in);
  const double min_iou = expected.at("min_iou");
  Segmenter seg(Segmenter::Config::Tabletop());
  int n_true = 0, n_found = 0, n_segments = 0, n_correct = 0;
  for (const auto& cap : expected.at("captures")) {
    const std::string file = cap.at("file");
    auto pf = ReadPcdFrame(dir + "/" + file);
    ASSERT_TRUE(pf.ok()) << pf.status().ToString();
    ASSERT_FALSE(pf->labels.empty()) << file;
    auto r = seg.Segment(pf->frame);
    ASSERT_TRUE(r.ok()) << file << ": " << r.status().ToString();
    EXPECT_TRUE(r->has_support) << file << ": no table plane";
    // The table: its labelled points (1-9) lie on the reported plane.
    if (r->has_support) {
      int on = 0, total = 0;
      const Eigen::Vector3d n = r->support.normal_camera;
      for (int v = 0; v < pf->labels.rows; v += 2) {
        for (int u = 0; u < pf->labels.cols; u += 2) {
          const int l = pf->labels.at<int>(v, u);
          const float z = pf->frame.depth.at<float>(v, u);
          if (l < 1 || l > 9 || !(z > 0)) continue;
          const Eigen::Vector3d p = pf->frame.intrinsics.Unproject(u, v, z);
          ++total;
          on += std::abs(n.dot(p) + r->support.d_camera) < 0.02;
        }
      }
      EXPECT_GT(on, 0.9 * total) << file << ": table points off the support plane";
    }
    std::string line = file + ":";
    std::vector<bool> seg_ok(r->segments.size(), false);
    for (const auto& obj : cap.at("objects")) {
      const int id = obj.at("id");
      double best = 0;
      int best_k = -1;
      for (size_t k = 0; k < r->segments.size(); ++k) {
        const double iou = MaskIou(r->segments[k], pf->labels, id);
        if (iou > best) best = iou, best_k = static_cast<int>(k);
      }
      ++n_true;
      if (best >= min_iou) {
        ++n_found;
        seg_ok[best_k] = true;
      }
      char buf[64];
      std::snprintf(buf, sizeof buf, " obj%d=%.2f(seg%d)", id, best, best_k + 1);
      line += buf;
    }
    for (size_t k = 0; k < r->segments.size(); ++k) {
      ++n_segments;
      n_correct += seg_ok[k];
      if (!seg_ok[k]) {
        const Segment& s = r->segments[k];
        char buf[128];
        std::snprintf(buf, sizeof buf, " [extra seg%zu: %zu px at (%d,%d %dx%d)]", k + 1,
                      s.indices.size(), s.bbox.x, s.bbox.y, s.bbox.width, s.bbox.height);
        line += buf;
      }
    }
    std::printf("%s  (%.1f ms)\n", line.c_str(),
                r->ms_normals + r->ms_planes + r->ms_clusters + r->ms_features);
  }
  const double recall = n_true ? static_cast<double>(n_found) / n_true : 0;
  const double precision = n_segments ? static_cast<double>(n_correct) / n_segments : 0;
  std::printf("mOSD: %d objects, %d found (recall %.3f); %d segments, %d correct (precision %.3f)\n",
              n_true, n_found, recall, n_segments, n_correct, precision);
  EXPECT_GE(recall, expected.at("min_recall").get<double>());
  EXPECT_GE(precision, expected.at("min_precision").get<double>());
}

// Pieces of one object in a pile that lie mostly inside it: the segments
// whose pixels are at least 80 % object `id`'s (labels // 10).
int PiecesWithin(const SegmentationResult& r, const cv::Mat& labels, int id) {
  int n = 0;
  for (const Segment& s : r.segments) {
    int in = 0;
    for (int i : s.indices) in += labels.at<int>(i / labels.cols, i % labels.cols) / 10 == id;
    n += in >= 0.8 * static_cast<double>(s.indices.size());
  }
  return n;
}

// A heap (mOSD test56, an unorganized cloud): the DVD box (12) lies on a
// white box (11) and, with the juice carton (14), continues below the top
// of what it touches, so the support-level split takes the footprint of
// both together; the middle of box 11 and the top of the toy car (9) lie
// inside it, their other parts outside, where the footprint rule made
// objects of them (11 in three pieces, the car in two). Nothing separates
// those parts from the rest of their objects (no crease, depth step or
// concave patch boundary), so Config::join_footprint_pieces makes each
// object one segment again; without it each has more than one piece.
TEST(SegmentationReal, HeapPiecesOutsideAFootprintJoinTheirObject) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  auto pf = ReadPcdFrame(dir + "/test56.pcd");
  ASSERT_TRUE(pf.ok()) << pf.status().ToString();
  ASSERT_FALSE(pf->labels.empty());
  for (const bool join : {true, false}) {
    Segmenter::Config cfg = Segmenter::Config::Tabletop();
    cfg.join_footprint_pieces = join;
    auto r = Segmenter(cfg).Segment(pf->frame);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const int car = PiecesWithin(*r, pf->labels, 9), box = PiecesWithin(*r, pf->labels, 11);
    double best_car = 0, best_box = 0;
    for (const Segment& s : r->segments) {
      best_car = std::max(best_car, MaskIou(s, pf->labels, 9));
      best_box = std::max(best_box, MaskIou(s, pf->labels, 11));
    }
    std::printf("join_footprint_pieces %d: %zu segments; car 9 in %d (best IoU %.2f), box 11 in %d (%.2f)\n",
                join, r->segments.size(), car, best_car, box, best_box);
    if (join) {
      EXPECT_EQ(car, 1);
      EXPECT_EQ(box, 1);
      EXPECT_GT(best_car, 0.9);
      EXPECT_GT(best_box, 0.8);
    } else {  // (the rule's case: each object in pieces without it)
      EXPECT_GT(car + box, 2);
    }
  }
}

// Segments a capture seen in a mirror (columns flipped, cx mirrored, as
// scenekb-eval --mirror does) with and without one rule (`set(config, on)`)
// and checks object `id`: with the rule one segment holding more than 0.9
// of it (IoU), without it `pieces_off` pieces and under 0.7.
template <typename Set>
void MirroredObjectWholeOnlyWith(const std::string& file, int id, int pieces_off, Set set,
                                 const char* rule) {
  auto pf = ReadPcdFrame(file);
  ASSERT_TRUE(pf.ok()) << pf.status().ToString();
  ASSERT_FALSE(pf->labels.empty());
  Frame& f = pf->frame;
  cv::flip(f.color, f.color, 1);
  cv::flip(f.depth, f.depth, 1);
  cv::flip(pf->labels, pf->labels, 1);
  f.intrinsics.cx = (f.depth.cols - 1) - f.intrinsics.cx;
  for (const bool on : {true, false}) {
    Segmenter::Config cfg = Segmenter::Config::Tabletop();
    set(cfg, on);
    auto r = Segmenter(cfg).Segment(f);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const int pieces = PiecesWithin(*r, pf->labels, id);
    double best = 0;
    for (const Segment& s : r->segments) best = std::max(best, MaskIou(s, pf->labels, id));
    std::printf("%s %d: %zu segments; object %d in %d (best IoU %.2f)\n", rule, on,
                r->segments.size(), id, pieces, best);
    if (on) {
      EXPECT_EQ(pieces, 1) << rule;
      EXPECT_GT(best, 0.9) << rule;
    } else {  // (the rule's case)
      EXPECT_EQ(pieces, pieces_off) << rule;
      EXPECT_LT(best, 0.7) << rule;
    }
  }
}

// A heap (mOSD test56) seen in a mirror: the candy box (6) lies tilted on
// book 5 beside box 7, whose top (10.6 cm) is a support level. The
// support-level split cuts what rises above that level; the walks that tell
// a side continues below did not find the tilted candy box's side going on, so
// its top came out as an object standing on the level, beside box 7's top, over
// no face of anything (Config::join_unsupported_tops). Nothing separates it
// from the box's lower part, so the candy box is one segment; without the
// rule it is in two pieces. (The rule's first case, test59's crinkled packet
// 14 mirrored, is kept whole without it since Config::continue_same_direction
// stands box 7 on box 6 there.)
TEST(SegmentationReal, TopCutAtALevelItOnlyRisesBesideJoinsItsObject) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  MirroredObjectWholeOnlyWith(dir + "/test56.pcd", 6, 2,
                              [](Segmenter::Config& c, bool on) { c.join_unsupported_tops = on; },
                              "join_unsupported_tops");
}

// mOSD test51 seen in a mirror: a book (3) leans on an upturned bowl (2),
// its face inclined 20-24 degrees, and in the mirror a few cells connect the
// two. The support-level split cuts at the bowl's top (7 cm) and slices the
// book there: its face is less steep than the continuation walks follow
// (60 degrees) and more tilted than a level may be, so the upper part went
// with the bowl's top and the book was in two pieces (a stray). The two
// share 0.23 m of boundary through that one face and no crease or depth
// step parts them: one book (Config::join_inclined_seams).
TEST(SegmentationReal, BookLeaningOnABowlSlicedByItsLevelIsOne) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  MirroredObjectWholeOnlyWith(dir + "/test51.pcd", 3, 2,
                              [](Segmenter::Config& c, bool on) { c.join_inclined_seams = on; },
                              "join_inclined_seams");
}

// A box lying yawed on a wider flat box (mOSD learn25: cereal box 3, its
// bottom 6.9 cm up, on box 2, 6.4 cm tall): near one corner the upper
// box's side stands right above the lower box's front face, so walks down
// that side run on over the lower face to the table, and the support-level
// split took box 3 for a tall object continuing below box 2's top (one
// object with box 2's front face under it, resting on the table). The two
// faces differ in direction by the yaw between the boxes (about 40
// degrees), so with Config::continue_same_direction box 3 stands on box 2's
// top and box 2 keeps its front face; without it box 3's segment reaches
// the table.
TEST(SegmentationReal, BoxLyingYawedOnABoxStandsOnIt) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  auto pf = ReadPcdFrame(dir + "/learn25.pcd");
  ASSERT_TRUE(pf.ok()) << pf.status().ToString();
  ASSERT_FALSE(pf->labels.empty());
  for (const bool same_direction : {true, false}) {
    Segmenter::Config cfg = Segmenter::Config::Tabletop();
    cfg.continue_same_direction = same_direction;
    auto r = Segmenter(cfg).Segment(pf->frame);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    // Each box's best segment: its IoU and the height of its box's bottom.
    double iou[2] = {0, 0}, bottom[2] = {0, 0};
    for (const Segment& s : r->segments) {
      for (int k = 0; k < 2; ++k) {
        const double v = MaskIou(s, pf->labels, k + 2);
        if (v > iou[k]) iou[k] = v, bottom[k] = s.box.center.z() - 0.5 * s.box.size.z();
      }
    }
    std::printf("continue_same_direction %d: %zu segments; box 2 IoU %.2f, bottom %.3f m; box 3 IoU %.2f, "
                "bottom %.3f m\n",
                same_direction, r->segments.size(), iou[0], bottom[0], iou[1], bottom[1]);
    if (same_direction) {
      EXPECT_GT(iou[0], 0.9);
      EXPECT_GT(iou[1], 0.95);
      EXPECT_NEAR(bottom[1], 0.064, 0.01);  // (box 2's labelled top)
    } else {  // (the rule's case: box 3 on the table with box 2's front face)
      EXPECT_LT(bottom[1], 0.01);
    }
  }
}

// A tall box standing right behind a lower one (mOSD learn24: box 4,
// 19.7 cm tall, touching the back of box 2, 14 cm tall): above box 2's top
// box 4 looks like a box standing on it; beside box 2 a narrow strip of box
// 4's side face reaches the table, too small a cluster on its own, box 2
// nearer between the two in the image. With Config::join_coplanar_feet that
// strip joins box 4's part, which then reaches the table; without it box 4's
// segment starts at box 2's top.
TEST(SegmentationReal, BoxBehindALowerOneReachesTheTable) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  auto pf = ReadPcdFrame(dir + "/learn24.pcd");
  ASSERT_TRUE(pf.ok()) << pf.status().ToString();
  ASSERT_FALSE(pf->labels.empty());
  for (const bool join : {true, false}) {
    Segmenter::Config cfg = Segmenter::Config::Tabletop();
    cfg.join_coplanar_feet = join;
    auto r = Segmenter(cfg).Segment(pf->frame);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    // Each box's best segment: its IoU and the height of its box's bottom
    // and top.
    double iou[2] = {0, 0}, bottom[2] = {0, 0}, top[2] = {0, 0};
    for (const Segment& s : r->segments) {
      for (int k = 0; k < 2; ++k) {
        const double v = MaskIou(s, pf->labels, k == 0 ? 2 : 4);
        if (v > iou[k]) {
          iou[k] = v;
          bottom[k] = s.box.center.z() - 0.5 * s.box.size.z();
          top[k] = s.box.center.z() + 0.5 * s.box.size.z();
        }
      }
    }
    std::printf("join_coplanar_feet %d: %zu segments; box 2 IoU %.2f, %.3f-%.3f m; box 4 IoU %.2f, "
                "%.3f-%.3f m\n",
                join, r->segments.size(), iou[0], bottom[0], top[0], iou[1], bottom[1], top[1]);
    EXPECT_GT(iou[0], 0.85);
    EXPECT_NEAR(top[0], 0.14, 0.01);  // (box 2's labelled height)
    if (join) {
      EXPECT_GT(iou[1], 0.7);
      EXPECT_LT(bottom[1], 0.01);
      EXPECT_NEAR(top[1], 0.197, 0.015);  // (box 4's labelled height)
    } else {  // (the rule's case: box 4 seemingly on box 2)
      EXPECT_NEAR(bottom[1], top[0], 0.02);
    }
  }
}

// A capture seen by a sensor dx, dy pixels to the side, as scenekb-eval
// --shift does: pixel (u, v) shows what (u + dx, v + dy) showed, cx and cy
// move with it.
void ShiftCapture(PcdFrame* pf, int dx, int dy) {
  auto shift = [&](cv::Mat& m, const cv::Scalar& fill) {
    cv::Mat out(m.size(), m.type(), fill);
    m(cv::Rect(dx, dy, m.cols - dx, m.rows - dy)).copyTo(out(cv::Rect(0, 0, m.cols - dx, m.rows - dy)));
    m = out;
  };
  shift(pf->frame.color, cv::Scalar(0, 0, 0));
  shift(pf->frame.depth, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  shift(pf->labels, cv::Scalar(0));
  pf->frame.intrinsics.cx -= dx;
  pf->frame.intrinsics.cy -= dy;
}

// mOSD test59 seen by a sensor one pixel to the side (the columns shifted
// by one, cx with them, as scenekb-eval --shift 1,0 does): the cut at the
// top of box 9 (10.4 cm) leaves a few cells of that top's noise above the
// cut's band, slivers that go to the lower component they touch. The
// crinkled packet 14 continues into that component, whose cells outside
// the packet's footprint (box 9) are split off; the slivers lay there too
// but stayed with the packet, 7 cm above its top edge in the image, and
// the packet's box reached over box 9 (its world-model object then matched
// no labelled one). With Config::split_footprint_slivers they go with box
// 9; without it the packet's segment reaches above its labelled box.
TEST(SegmentationReal, SliversOutsideAFootprintStayWithTheirSurface) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  auto pf = ReadPcdFrame(dir + "/test59.pcd");
  ASSERT_TRUE(pf.ok()) << pf.status().ToString();
  ASSERT_FALSE(pf->labels.empty());
  ShiftCapture(&*pf, 1, 0);
  Frame& f = pf->frame;
  int label_top = pf->labels.rows;  // packet 14's top image row
  for (int v = 0; v < pf->labels.rows; ++v) {
    for (int u = 0; u < pf->labels.cols; ++u) {
      if (pf->labels.at<int>(v, u) / 10 == 14) label_top = std::min(label_top, v);
    }
  }
  for (const bool on : {true, false}) {
    Segmenter::Config cfg = Segmenter::Config::Tabletop();
    cfg.split_footprint_slivers = on;
    auto r = Segmenter(cfg).Segment(f);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    double best = 0;
    int top = -1;
    for (const Segment& s : r->segments) {
      const double v = MaskIou(s, pf->labels, 14);
      if (v > best) best = v, top = s.bbox.y;
    }
    std::printf("split_footprint_slivers %d: %zu segments; packet 14 IoU %.2f, top row %d (labelled %d)\n",
                on, r->segments.size(), best, top, label_top);
    EXPECT_GT(best, 0.95);
    if (on) {
      EXPECT_GE(top, label_top - 4);
    } else {  // (the rule's case: the slivers on box 9's top with the packet)
      EXPECT_LT(top, label_top - 40);
    }
  }
}

// mOSD test56 (a heap, an unorganized cloud) seen by a sensor one pixel
// lower (scenekb-eval --shift 0,1): the DVD box 12 stands on white box 11,
// its front face meeting the box's top and its side at two concave creases
// (79 and 59 degrees). Where the two creases meet, a strip of cells between
// them, narrower than the crease test's reach, is on neither, and at this
// grid phase it runs through from the DVD's face to the box: one piece, box
// 11 at IoU 0.31. The box and the DVD differ in color across the strip:
// with Config::close_crease_gaps it is part of the crease and the two are
// apart.
TEST(SegmentationReal, CreaseGapsNarrowerThanTheTestCloseAtACorner) {
  SCENEKB_REQUIRE_DATA(dir, "mosd");
  auto pf = ReadPcdFrame(dir + "/test56.pcd");
  ASSERT_TRUE(pf.ok()) << pf.status().ToString();
  ASSERT_FALSE(pf->labels.empty());
  ShiftCapture(&*pf, 0, 1);
  for (const bool on : {true, false}) {
    Segmenter::Config cfg = Segmenter::Config::Tabletop();
    cfg.close_crease_gaps = on;
    auto r = Segmenter(cfg).Segment(pf->frame);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    double box = 0, dvd = 0;
    for (const Segment& s : r->segments) {
      box = std::max(box, MaskIou(s, pf->labels, 11));
      dvd = std::max(dvd, MaskIou(s, pf->labels, 12));
    }
    std::printf("close_crease_gaps %d: %zu segments; box 11 IoU %.2f, DVD 12 IoU %.2f\n", on,
                r->segments.size(), box, dvd);
    if (on) {
      EXPECT_GT(box, 0.85);
      EXPECT_GT(dvd, 0.9);
    } else {  // (the rule's case: one segment of both)
      EXPECT_LT(box, 0.5);
    }
  }
}

// The PCL grabber TIFF pair: floor plane, the laptop and the box touching it
// (regions given by eye in ../shared/data/pcl-grabber-floor/SOURCE.md).
TEST(SegmentationReal, GrabberFloorLaptopAndBox) {
  SCENEKB_REQUIRE_DATA(dir, "pcl-grabber-floor");
  const std::string stem = dir + "/frame_20121214T142255.814212";
  auto xml = ReadGrabberXml(stem + ".xml");
  ASSERT_TRUE(xml.ok()) << xml.status().ToString();
  auto frame = ReadImagePair(stem + "_rgb.tiff", stem + "_depth.tiff", xml->depth_scale,
                             xml->intrinsics);
  ASSERT_TRUE(frame.ok()) << frame.status().ToString();
  Segmenter seg(Segmenter::Config::Ground());
  auto r = seg.Segment(*frame);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_TRUE(r->has_support);
  // SOURCE.md: n = (0.068, -0.692, -0.719), d = 0.71 m.
  const Eigen::Vector3d n_ref(0.068, -0.692, -0.719);
  const double angle = std::acos(std::min(1.0, std::abs(r->support.normal_camera.dot(n_ref.normalized()))));
  std::printf("floor: n = (%.3f, %.3f, %.3f), d = %.3f, angle to reference %.1f deg, %zu segments\n",
              r->support.normal_camera.x(), r->support.normal_camera.y(),
              r->support.normal_camera.z(), r->support.d_camera, angle * 180 / M_PI,
              r->segments.size());
  EXPECT_LT(angle, 5 * M_PI / 180);
  EXPECT_NEAR(r->support.d_camera, 0.71, 0.05);
  // Each object: one segment covering most of its region and lying mostly
  // inside it (a segment that merged laptop and box would fail the second).
  struct Region {
    const char* name;
    cv::Rect rect;
  };
  const Region regions[] = {{"laptop", cv::Rect(130, 145, 375 - 130, 320 - 145)},
                            {"box", cv::Rect(375, 180, 505 - 375, 315 - 180)}};
  for (const Region& reg : regions) {
    int valid = 0;
    for (int v = reg.rect.y; v < reg.rect.br().y; ++v) {
      for (int u = reg.rect.x; u < reg.rect.br().x; ++u) valid += frame->depth.at<float>(v, u) > 0;
    }
    double best_cover = 0, best_inside = 0;
    for (const Segment& s : r->segments) {
      const int in_region = cv::countNonZero(s.mask(reg.rect));
      const double cover = static_cast<double>(in_region) / valid;
      if (cover > best_cover) {
        best_cover = cover;
        best_inside = static_cast<double>(in_region) / s.indices.size();
      }
    }
    std::printf("%s: best segment covers %.2f of the region's valid pixels, %.2f of it inside\n",
                reg.name, best_cover, best_inside);
    EXPECT_GT(best_cover, 0.4) << reg.name;
    EXPECT_GT(best_inside, 0.8) << reg.name;
  }
}

}  // namespace
}  // namespace scenekb::perception
