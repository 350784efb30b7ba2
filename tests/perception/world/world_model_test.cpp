// WorldModel: Formula 2 step by step, field of view (frustum, range,
// occlusion), conflicting detections (the paper's beach-ball case), ids,
// quantisation with hysteresis, frames, bad input. The scenes are hand-made
// geometry ray-cast in this file (truth never comes from the code under test).
#include "scenekb/perception/world/world_model.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <random>

namespace scenekb::perception {
namespace {

constexpr double kTol = 1e-12;

Box3 Cube(double x, double y, double s, double z_bottom = 0) {
  Box3 b;
  b.size = {s, s, s};
  b.center = {x, y, z_bottom + s / 2};
  return b;
}

// Camera pose (support/world frame, z up) looking from `eye` at `target`,
// optical frame: x right, y down, z forward.
Eigen::Isometry3d LookFrom(const Eigen::Vector3d& eye, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - eye).normalized();
  Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ());
  if (x.norm() < 1e-6) x = Eigen::Vector3d::UnitX();
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear().col(0) = x;
  t.linear().col(1) = y;
  t.linear().col(2) = z;
  t.translation() = eye;
  return t;
}

// Ray–box intersection (slab method); returns the entry distance or inf. A
// box with an oriented footprint (Box3::oriented) is that rectangle turned,
// between its bottom and top.
double RayBox(Eigen::Vector3d o, Eigen::Vector3d d, Box3 b) {
  if (b.oriented) {
    const Eigen::AngleAxisd back(-b.oriented->yaw_rad, Eigen::Vector3d::UnitZ());
    const Eigen::Vector3d c(b.oriented->center.x(), b.oriented->center.y(), b.center.z());
    o = back * (o - c) + c;
    d = back * d;
    b.size.head<2>() = b.oriented->size;
    b.center = c;
  }
  double t0 = 0, t1 = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 3; ++k) {
    const double lo = b.min()[k], hi = b.max()[k];
    if (std::abs(d[k]) < 1e-12) {
      if (o[k] < lo || o[k] > hi) return std::numeric_limits<double>::infinity();
      continue;
    }
    double a = (lo - o[k]) / d[k], c = (hi - o[k]) / d[k];
    if (a > c) std::swap(a, c);
    t0 = std::max(t0, a);
    t1 = std::min(t1, c);
    if (t0 > t1) return std::numeric_limits<double>::infinity();
  }
  return t0;
}

// Ray–upright-cylinder intersection: the cylinder inscribed in box b (axis
// along z through its centre, radius half its x extent, between its bottom
// and top; side and top cap); the entry distance or inf.
double RayCylinder(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Box3& b) {
  const double r = b.size.x() / 2, inf = std::numeric_limits<double>::infinity();
  double best = inf;
  const Eigen::Vector2d p = o.head<2>() - b.center.head<2>(), q = d.head<2>();
  const double qa = q.squaredNorm(), qb = 2 * p.dot(q), qc = p.squaredNorm() - r * r;
  const double disc = qb * qb - 4 * qa * qc;
  if (qa > 1e-12 && disc >= 0) {
    for (double t : {(-qb - std::sqrt(disc)) / (2 * qa), (-qb + std::sqrt(disc)) / (2 * qa)}) {
      const double z = o.z() + t * d.z();
      if (t > 0 && z >= b.bottom() && z <= b.top()) best = std::min(best, t);
    }
  }
  if (std::abs(d.z()) > 1e-12) {
    const double t = (b.top() - o.z()) / d.z();
    if (t > 0 && (p + t * q).norm() <= r) best = std::min(best, t);
  }
  return best;
}

// A small RGB-D rig over a table (the support frame is the world frame
// shifted by world_T_support).
struct Rig {
  Intrinsics K;
  Eigen::Isometry3d world_T_support = Eigen::Isometry3d::Identity();
  // Indices of the rendered boxes that are upright cylinders (RayCylinder).
  std::vector<size_t> cylinders;
  Rig() { K.width = 320, K.height = 240, K.fx = K.fy = 262.5, K.cx = 159.5, K.cy = 119.5; }

  // Renders depth of the table plane (z = 0, bounded by table_extent) and
  // the boxes, seen from support_T_camera. masks[i] = pixels where box i is
  // the first hit.
  Frame Render(const Eigen::Isometry3d& support_T_camera, const std::vector<Box3>& boxes,
               std::vector<cv::Mat>* masks = nullptr, double table_extent = 1.5) const {
    Frame f;
    f.intrinsics = K;
    f.depth =
        cv::Mat(K.height, K.width, CV_32FC1, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
    f.color = cv::Mat(K.height, K.width, CV_8UC3, cv::Scalar(128, 128, 128));
    f.world_T_camera = world_T_support * support_T_camera;
    f.has_pose = true;
    if (masks) masks->assign(boxes.size(), cv::Mat(K.height, K.width, CV_8UC1, cv::Scalar(0)));
    if (masks) {
      for (auto& m : *masks) m = cv::Mat(K.height, K.width, CV_8UC1, cv::Scalar(0));
    }
    const Eigen::Matrix3d R = support_T_camera.rotation();
    const Eigen::Vector3d o = support_T_camera.translation();
    for (int v = 0; v < K.height; ++v) {
      for (int u = 0; u < K.width; ++u) {
        const Eigen::Vector3d dc((u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0);  // z = 1
        const Eigen::Vector3d d = R * dc;
        double best = std::numeric_limits<double>::infinity();
        int hit = -1;
        if (d.z() < -1e-9) {
          const double t = -o.z() / d.z();
          const Eigen::Vector3d p = o + t * d;
          if (std::abs(p.x()) <= table_extent && std::abs(p.y()) <= table_extent) best = t;
        }
        for (size_t i = 0; i < boxes.size(); ++i) {
          const bool cylinder = std::find(cylinders.begin(), cylinders.end(), i) != cylinders.end();
          const double t = cylinder ? RayCylinder(o, d, boxes[i]) : RayBox(o, d, boxes[i]);
          if (t < best) best = t, hit = static_cast<int>(i);
        }
        if (std::isfinite(best)) f.depth.at<float>(v, u) = static_cast<float>(best);  // dc.z = 1
        if (masks && hit >= 0) (*masks)[hit].at<uint8_t>(v, u) = 255;
      }
    }
    return f;
  }

  // The support plane z = 0 in the camera frame.
  SupportPlane Plane(const Eigen::Isometry3d& support_T_camera) const {
    SupportPlane p;
    const Eigen::Isometry3d camera_T_support = support_T_camera.inverse();
    p.normal_camera = camera_T_support.rotation() * Eigen::Vector3d::UnitZ();
    p.d_camera = -p.normal_camera.dot(camera_T_support.translation());
    p.support_T_camera = support_T_camera;
    p.inliers = 20000;
    return p;
  }
};

Detection Seg(const Box3& b) {
  Detection d;
  d.source = DetectionSource::kSegmentation;
  d.similarity = 1.0;
  d.has_box = true;
  d.box = b;
  return d;
}

Detection Lm(DetectionSource src, const Box3& b, const std::string& type, double sim,
             const std::string& color = "") {
  Detection d;
  d.source = src;
  d.model = type;
  d.type = type;
  d.color = color;
  d.shape = "prism";
  d.similarity = sim;
  d.has_box = true;
  d.box = b;
  return d;
}

std::vector<Detection> SeenSegments(const std::vector<cv::Mat>& masks,
                                    const std::vector<std::optional<Box3>>& boxes_for);

class WorldModelTest : public ::testing::Test {
 protected:
  Rig rig;
  // Looks at the origin from 0.9 m away, 0.6 m up.
  Eigen::Isometry3d cam_a = LookFrom({0, -0.7, 0.6}, {0, 0, 0});
  // Looks away from the table (towards +x, far from the objects).
  Eigen::Isometry3d cam_away = LookFrom({0, -0.7, 0.6}, {-3, -0.7, 0.3});
  // Sees the origin from 3 m (beyond the 2 m recognition range).
  Eigen::Isometry3d cam_far = LookFrom({0, -2.8, 1.2}, {0, 0, 0});
  int64_t step = 0;
  Frame last_frame;

  Status Step(WorldModel& wm, const Eigen::Isometry3d& cam, const std::vector<Box3>& scene,
              std::vector<Detection> dets, bool with_plane = true) {
    last_frame = rig.Render(cam, scene);
    WorldModelInput in;
    in.step = ++step;
    in.frame = &last_frame;
    if (with_plane) in.support = rig.Plane(cam);
    in.detections = std::move(dets);
    return wm.Update(in);
  }
  // Like Step from cam_a, with segmentation detections of the rendered masks
  // (SeenSegments, `boxes_for` as there); `edit` may change the masks first.
  Status StepSeen(WorldModel& wm, const std::vector<Box3>& scene,
                  const std::vector<std::optional<Box3>>& boxes_for = {},
                  const std::function<void(std::vector<cv::Mat>&)>& edit = nullptr) {
    std::vector<cv::Mat> masks;
    last_frame = rig.Render(cam_a, scene, &masks);
    if (edit) edit(masks);
    WorldModelInput in;
    in.step = ++step;
    in.frame = &last_frame;
    in.support = rig.Plane(cam_a);
    in.detections = SeenSegments(masks, boxes_for);
    return wm.Update(in);
  }
  // Moves the pixels of masks[from] whose point (support frame, as seen
  // from cam_a in last_frame) satisfies `where` into a new, last mask.
  void CutSegment(std::vector<cv::Mat>& masks, size_t from,
                  const std::function<bool(const Eigen::Vector3d&)>& where) {
    cv::Mat cut(masks[from].size(), CV_8UC1, cv::Scalar(0));
    for (int v = 0; v < cut.rows; ++v) {
      for (int u = 0; u < cut.cols; ++u) {
        const float z = last_frame.depth.at<float>(v, u);
        if (!masks[from].at<uint8_t>(v, u) || !std::isfinite(z)) continue;
        if (where(cam_a * rig.K.Unproject(u, v, z))) cut.at<uint8_t>(v, u) = 255;
      }
    }
    EXPECT_GT(cv::countNonZero(cut), 100);
    masks[from].setTo(0, cut);
    masks.push_back(cut);
  }
};

WorldModel Make(WorldModelConfig cfg = {}) {
  auto r = WorldModel::Create(cfg);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return std::move(r).value();
}

TEST_F(WorldModelTest, Formula2StepByStep) {
  WorldModel wm = Make();
  const Box3 cube = Cube(0, 0, 0.08);

  // Seen by segmentation alone: Δ = w_seg · 1 = 0.2 per step.
  ASSERT_TRUE(Step(wm, cam_a, {cube}, {Seg(cube)}).ok());
  ASSERT_EQ(wm.objects().size(), 1u);
  EXPECT_NEAR(wm.objects()[0].confidence, 0.2, kTol);
  EXPECT_FALSE(wm.objects()[0].believed);
  EXPECT_TRUE(wm.BeliefFacts().empty());  // below the belief threshold
  ASSERT_TRUE(Step(wm, cam_a, {cube}, {Seg(cube)}).ok());
  EXPECT_NEAR(wm.objects()[0].confidence, 0.4, kTol);
  ASSERT_TRUE(Step(wm, cam_a, {cube}, {Seg(cube)}).ok());
  EXPECT_NEAR(wm.objects()[0].confidence, 0.6, kTol);
  ASSERT_TRUE(wm.objects()[0].believed);
  EXPECT_EQ(wm.objects()[0].id, "unknown_1");
  FactSet facts = wm.BeliefFacts();
  EXPECT_TRUE(facts.Contains(MakeFact("object", A("unknown_1"))));
  EXPECT_TRUE(facts.Contains(MakeFact("unknown", A("unknown_1"))));
  EXPECT_TRUE(facts.Contains(MakeFact("confidence", A("unknown_1"), F(0.6))));

  // Out of view (camera turned away): preserved.
  for (int i = 0; i < 3; ++i) {
    ASSERT_TRUE(Step(wm, cam_away, {cube}, {}).ok());
    ASSERT_EQ(wm.objects().size(), 1u);
    EXPECT_NEAR(wm.objects()[0].confidence, 0.6, kTol);
    EXPECT_FALSE(wm.objects()[0].in_view);
    EXPECT_NE(wm.objects()[0].view_reason, ViewCheck::Reason::kOccluded);
  }
  // Occluded by a nearer object (a board hanging between camera and cube):
  // preserved, not decremented.
  Box3 board;
  board.center = {0, -0.3, 0.35};
  board.size = {0.4, 0.02, 0.4};
  for (int i = 0; i < 2; ++i) {
    ASSERT_TRUE(Step(wm, cam_a, {cube, board}, {}).ok());
    EXPECT_NEAR(wm.objects()[0].confidence, 0.6, kTol);
    EXPECT_EQ(wm.objects()[0].view_reason, ViewCheck::Reason::kOccluded);
  }
  // Beyond the recognition range: preserved.
  ASSERT_TRUE(Step(wm, cam_far, {cube}, {}).ok());
  EXPECT_NEAR(wm.objects()[0].confidence, 0.6, kTol);
  EXPECT_EQ(wm.objects()[0].view_reason, ViewCheck::Reason::kOutOfRange);

  // In view and nobody sees it (it was taken away): −0.1 per step, deleted
  // at 0.
  for (double expected : {0.5, 0.4, 0.3, 0.2, 0.1}) {
    ASSERT_TRUE(Step(wm, cam_a, {}, {}).ok());
    ASSERT_EQ(wm.objects().size(), 1u);
    EXPECT_NEAR(wm.objects()[0].confidence, expected, 1e-9);
    EXPECT_TRUE(wm.objects()[0].in_view);
    EXPECT_NEAR(wm.objects()[0].last_delta, -0.1, kTol);
  }
  ASSERT_TRUE(Step(wm, cam_a, {}, {}).ok());
  EXPECT_TRUE(wm.objects().empty());
  EXPECT_EQ(wm.last_stats().deleted, 1);
  EXPECT_TRUE(wm.BeliefFacts().empty());

  // Seen by two LINE-MOD sources with different weights (and segmentation):
  // Δ = 0.3·0.8 + 0.5·0.9 + 0.2·1 = 0.89.
  const Box3 block = Cube(0.1, 0.05, 0.06);
  auto seen = [&] {
    return std::vector<Detection>{Lm(DetectionSource::kLinemod, block, "cube", 0.8),
                                  Lm(DetectionSource::kLinemodHs, block, "cube", 0.9), Seg(block)};
  };
  ASSERT_TRUE(Step(wm, cam_a, {block}, seen()).ok());
  ASSERT_EQ(wm.objects().size(), 1u);
  EXPECT_NEAR(wm.objects()[0].confidence, 0.89, kTol);
  EXPECT_EQ(wm.objects()[0].id, "cube_1");
  ASSERT_TRUE(Step(wm, cam_a, {block}, seen()).ok());
  EXPECT_NEAR(wm.objects()[0].confidence, 1.78, kTol);  // c^{t-1} = 0.89 < 1
  ASSERT_TRUE(Step(wm, cam_a, {block}, seen()).ok());
  EXPECT_NEAR(wm.objects()[0].confidence, 1.78, kTol);  // c^{t-1} >= 1: held
  EXPECT_NEAR(wm.objects()[0].last_delta, 0.0, kTol);
  EXPECT_TRUE(
      wm.BeliefFacts().Contains(MakeFact("confidence", A("cube_1"), F(1.0))));  // reported min(c,1)
  // Uncapped: it now takes 18 unseen steps to delete it.
  for (int i = 0; i < 17; ++i) ASSERT_TRUE(Step(wm, cam_a, {}, {}).ok());
  ASSERT_EQ(wm.objects().size(), 1u);
  EXPECT_NEAR(wm.objects()[0].confidence, 0.08, 1e-9);
  ASSERT_TRUE(Step(wm, cam_a, {}, {}).ok());
  EXPECT_TRUE(wm.objects().empty());
}

TEST_F(WorldModelTest, SeveralDetectionsOfOneSourceOnOneRegionAreOneObservation) {
  WorldModel wm = Make();
  const Box3 b = Cube(0, 0, 0.08);
  Box3 b2 = b;
  b2.center.x() += 0.01;  // a second template match, slightly shifted
  ASSERT_TRUE(Step(wm, cam_a, {b},
                   {Lm(DetectionSource::kLinemod, b, "cube", 0.7),
                    Lm(DetectionSource::kLinemod, b2, "cube", 0.8)})
                  .ok());
  ASSERT_EQ(wm.objects().size(), 1u);
  EXPECT_NEAR(wm.objects()[0].confidence, 0.3 * 0.8, kTol);  // best similarity of the source
}

TEST_F(WorldModelTest, ClampOptionCapsAtOne) {
  WorldModelConfig cfg;
  cfg.clamp_confidence = true;
  WorldModel wm = Make(cfg);
  const Box3 b = Cube(0, 0, 0.08);
  std::vector<Detection> d = {Lm(DetectionSource::kLinemodHs, b, "cube", 1.0), Seg(b)};
  ASSERT_TRUE(Step(wm, cam_a, {b}, d).ok());
  EXPECT_NEAR(wm.objects()[0].confidence, 0.7, kTol);
  ASSERT_TRUE(Step(wm, cam_a, {b}, d).ok());
  EXPECT_NEAR(wm.objects()[0].confidence, 1.0, kTol);
}

TEST_F(WorldModelTest, BeachBallEqualCountsHigherSimilarityWins) {
  WorldModel wm = Make();
  Box3 ball = Cube(0, 0, 0.3);
  // Table 5: 14 detections as small ball, 14 as big ball; the big-ball ones
  // have higher similarity. Table 6: 8 mixed, 3 yellow (from LINE-MOD & HS).
  for (int i = 0; i < 28; ++i) {
    const bool big = i % 2 == 0;
    std::vector<Detection> d = {
        Lm(DetectionSource::kLinemod, ball, big ? "big_ball" : "small_ball", big ? 0.93 : 0.85)};
    if (i < 11) {
      d.push_back(Lm(DetectionSource::kLinemodHs, ball, big ? "big_ball" : "small_ball", 0.9,
                     i < 8 ? "mixed" : "yellow"));
      // Counts: big/small votes from linemod_hs are balanced below.
    }
    ASSERT_TRUE(Step(wm, cam_a, {ball}, d).ok());
  }
  ASSERT_EQ(wm.objects().size(), 1u);
  const TrackedObject& o = wm.objects()[0];
  EXPECT_EQ(o.type(), "big_ball");
  EXPECT_EQ(o.colors.Best(), "mixed");
  ASSERT_EQ(o.types.entries().size(), 2u);
  int big = 0, small = 0;
  for (const auto& e : o.types.entries()) (e.value == "big_ball" ? big : small) = e.count;
  EXPECT_EQ(big, small + 1);  // 14+6 vs 14+5: linemod_hs saw 6 big, 5 small
  EXPECT_EQ(o.id, "big_ball_1");
}

TEST_F(WorldModelTest, EqualCountsDecidedBySimilarityOnly) {
  WorldModelConfig cfg;
  cfg.type_sources = {true, false, false};
  WorldModel wm = Make(cfg);
  Box3 ball = Cube(0, 0, 0.3);
  for (int i = 0; i < 28; ++i) {
    const bool big = i % 2 == 1;  // the lower-similarity type comes first
    ASSERT_TRUE(Step(wm, cam_a, {ball},
                     {Lm(DetectionSource::kLinemod, ball, big ? "big_ball" : "small_ball",
                         big ? 0.93 : 0.85)})
                    .ok());
  }
  const TrackedObject& o = wm.objects()[0];
  ASSERT_EQ(o.types.entries().size(), 2u);
  EXPECT_EQ(o.types.entries()[0].count, 14);
  EXPECT_EQ(o.types.entries()[1].count, 14);
  EXPECT_EQ(o.type(), "big_ball");
}

TEST_F(WorldModelTest, ConflictingDetectionsOnOneRegionAreOneObject) {
  WorldModel wm = Make();
  Box3 b = Cube(0, 0, 0.1);
  Box3 shifted = b;
  shifted.center += Eigen::Vector3d(0.02, -0.01, 0.005);
  ASSERT_TRUE(Step(wm, cam_a, {b},
                   {Lm(DetectionSource::kLinemodHs, b, "cube", 0.85, "red"),
                    Lm(DetectionSource::kLinemod, shifted, "mug", 0.91, "pink"),
                    Lm(DetectionSource::kLinemodHs, shifted, "mug", 0.95, "pink"), Seg(b)})
                  .ok());
  ASSERT_EQ(wm.objects().size(), 1u);
  const TrackedObject& o = wm.objects()[0];
  EXPECT_EQ(o.type(), "mug");          // 0.91 + 0.95 vs 0.85
  EXPECT_EQ(o.colors.Best(), "pink");  // 0.95 vs 0.85 (colors from linemod_hs)
  EXPECT_EQ(o.types.entries().size(), 2u);
  // Same step: Δ = 0.3·0.91 + 0.5·0.95 + 0.2 (best per source).
  EXPECT_NEAR(o.confidence, 0.3 * 0.91 + 0.5 * 0.95 + 0.2, kTol);

  // Disjoint regions are different objects.
  WorldModel wm2 = Make();
  Box3 far = Cube(0.2, 0, 0.1);
  ASSERT_TRUE(Step(wm2, cam_a, {b, far}, {Seg(b), Seg(far)}).ok());
  EXPECT_EQ(wm2.objects().size(), 2u);
  EXPECT_EQ(wm2.last_stats().regions, 2);
}

TEST_F(WorldModelTest, OneFrameGhostNeverBelievedAndDecays) {
  WorldModel wm = Make();
  Box3 real = Cube(0, 0, 0.08), ghost = Cube(0.15, 0.1, 0.05);
  std::vector<Detection> d = {Lm(DetectionSource::kLinemodHs, real, "cube", 0.9), Seg(real)};
  std::vector<Detection> with_ghost = d;
  with_ghost.push_back(Lm(DetectionSource::kLinemod, ghost, "ball", 0.85));
  ASSERT_TRUE(Step(wm, cam_a, {real}, with_ghost).ok());
  EXPECT_EQ(wm.objects().size(), 2u);
  int steps = 0;
  while (wm.objects().size() > 1 && steps < 10) {
    ASSERT_TRUE(Step(wm, cam_a, {real}, d).ok());
    ++steps;
    for (const Fact& f : wm.BeliefFacts())
      EXPECT_NE(f.ToProlog().find("cube_1"), std::string::npos) << f.ToProlog();
  }
  EXPECT_EQ(steps, 3);  // 0.255 → 0.155 → 0.055 → deleted
  EXPECT_EQ(wm.objects().size(), 1u);
}

TEST_F(WorldModelTest, IdStaysWhenTheBelievedTypeChanges) {
  WorldModel wm = Make();
  Box3 b = Cube(0, 0, 0.08), c = Cube(0.2, 0, 0.08);
  ASSERT_TRUE(Step(wm, cam_a, {b}, {Lm(DetectionSource::kLinemodHs, b, "cube", 0.9), Seg(b)}).ok());
  ASSERT_EQ(wm.objects()[0].id, "cube_1");
  for (int i = 0; i < 3; ++i) {
    ASSERT_TRUE(Step(wm, cam_a, {b, c},
                     {Lm(DetectionSource::kLinemodHs, b, "Toy Mug", 0.95), Seg(b),
                      Lm(DetectionSource::kLinemodHs, c, "cube", 0.9), Seg(c)})
                    .ok());
  }
  const TrackedObject* o = wm.Find("cube_1");
  ASSERT_NE(o, nullptr);
  EXPECT_EQ(o->type(), "Toy Mug");
  FactSet facts = wm.BeliefFacts();
  EXPECT_TRUE(facts.Contains(MakeFact("type", A("cube_1"), A("Toy Mug"))));
  EXPECT_TRUE(facts.Contains(MakeFact("known", A("cube_1"))));
  EXPECT_NE(wm.Find("cube_2"), nullptr);  // per-type counter
  EXPECT_EQ(IdStem("Toy Mug"), "toy_mug");
  EXPECT_EQ(IdStem("3D-box"), "o_3d_box");
}

TEST_F(WorldModelTest, NoisyObservationsDoNotChurnFacts) {
  WorldModel wm = Make();
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0, 0.002);  // 2 mm
  const Box3 truth = Cube(0.05, 0.02, 0.08);
  FactSet prev;
  int changes = 0;
  for (int i = 0; i < 300; ++i) {
    Box3 m = truth;
    for (int k = 0; k < 3; ++k) m.center[k] += noise(rng), m.size[k] += noise(rng);
    ASSERT_TRUE(
        Step(wm, cam_a, {truth}, {Lm(DetectionSource::kLinemodHs, m, "cube", 0.9), Seg(m)}).ok());
    FactSet facts = wm.BeliefFacts();
    if (i > 0 && !(facts == prev)) ++changes;
    prev = facts;
  }
  // The first steps settle the running mean; after that noise of 2 mm never
  // moves the smoothed value by the 4 mm hysteresis.
  EXPECT_LE(changes, 4);
  const TrackedObject& o = wm.objects()[0];
  EXPECT_NEAR(o.reported_box.center.x(), truth.center.x(), 0.005);
  EXPECT_NEAR(o.reported_box.size.z(), 0.08, 0.005);
}

TEST_F(WorldModelTest, PositionIsInTheWorldFrameSizeInTheSupportFrame) {
  rig.world_T_support =
      Eigen::Translation3d(1.0, 2.0, 0.7) * Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ());
  WorldModel wm = Make();
  Box3 b;
  b.center = {0.1, 0.0, 0.05};
  b.size = {0.2, 0.05, 0.1};
  for (int i = 0; i < 2; ++i) {
    ASSERT_TRUE(
        Step(wm, cam_a, {b}, {Lm(DetectionSource::kLinemodHs, b, "book", 0.9), Seg(b)}).ok());
  }
  const Eigen::Vector3d w = rig.world_T_support * b.center;  // (1.0, 2.1, 0.75)
  FactSet facts = wm.BeliefFacts();
  EXPECT_NEAR(w.y(), 2.1, 1e-9);
  EXPECT_TRUE(facts.Contains(MakeFact("position", A("book_1"), F(1.0), F(2.1), F(0.75))))
      << w.transpose();
  EXPECT_TRUE(facts.Contains(MakeFact("size", A("book_1"), F(0.2), F(0.05), F(0.1))));
  EXPECT_TRUE(facts.Contains(MakeFact("shape", A("book_1"), A("prism"))));
  EXPECT_TRUE(facts.Contains(MakeFact("color", A("book_1"), A("none"))));
  EXPECT_TRUE(facts.Contains(MakeFact("material", A("book_1"), A("none"))));
  EXPECT_TRUE(facts.Contains(MakeFact("on_table", A("book_1"))));
  EXPECT_TRUE(facts.Contains(MakeFact("clear", A("book_1"))));
}

TEST_F(WorldModelTest, StackBecomesOnRelationFacts) {
  WorldModelConfig cfg;
  cfg.relations.scenario = Scenario::kGround;
  WorldModel wm = Make(cfg);
  Box3 bottom = Cube(0, 0, 0.1), top = Cube(0.01, 0, 0.06, 0.1);
  for (int i = 0; i < 2; ++i) {
    ASSERT_TRUE(Step(wm, cam_a, {bottom, top},
                     {Lm(DetectionSource::kLinemodHs, bottom, "block", 0.9), Seg(bottom),
                      Lm(DetectionSource::kLinemodHs, top, "cube", 0.9), Seg(top)})
                    .ok());
  }
  ASSERT_EQ(wm.objects().size(), 2u);
  FactSet facts = wm.BeliefFacts();
  EXPECT_TRUE(facts.Contains(MakeFact("on", A("cube_1"), A("block_1"))));
  EXPECT_TRUE(facts.Contains(MakeFact("on_ground", A("block_1"))));
  EXPECT_FALSE(facts.Contains(MakeFact("on_ground", A("cube_1"))));
  EXPECT_TRUE(facts.Contains(MakeFact("clear", A("cube_1"))));
  EXPECT_FALSE(facts.Contains(MakeFact("clear", A("block_1"))));
  EXPECT_TRUE(facts.Contains(MakeFact("stability", A("cube_1"), F(1.0))));
  EXPECT_TRUE(facts.Contains(MakeFact("stable", A("cube_1"))));
  EXPECT_FALSE(facts.Contains(MakeFact("near", A("cube_1"), A("block_1"))));
}

TEST_F(WorldModelTest, DetectionWithoutBoxIsBoxedFromMaskAndDepth) {
  WorldModel wm = Make();
  const Box3 b = Cube(0.05, 0.05, 0.1);
  std::vector<cv::Mat> masks;
  last_frame = rig.Render(cam_a, {b}, &masks);
  Detection d;
  d.source = DetectionSource::kLinemodHs;
  d.type = "cube";
  d.similarity = 0.9;
  d.mask = masks[0];
  WorldModelInput in;
  in.step = ++step;
  in.frame = &last_frame;
  in.support = rig.Plane(cam_a);
  in.detections = {d};
  ASSERT_TRUE(wm.Update(in).ok());
  ASSERT_EQ(wm.objects().size(), 1u);
  // Only the visible faces are measured: the centre is pulled towards the
  // camera by at most half the depth of the cube, the top is right.
  const Box3& got = wm.objects()[0].box;
  EXPECT_NEAR(got.center.x(), b.center.x(), 0.01);
  EXPECT_NEAR(got.top(), b.top(), 0.01);
  EXPECT_NEAR(got.bottom(), b.bottom(), 0.01);
  EXPECT_NEAR(got.center.y(), b.center.y(), 0.051);
}

// A long low box behind a tall narrow one, which hides its middle: its two
// visible ends come as two segments. They are one object (join_occluded_pieces);
// two boxes of different heights behind it stay two.
TEST_F(WorldModelTest, PiecesOfABoxCutApartByANearerOneAreOneObject) {
  Box3 back, front;
  back.center = {0, 0.12, 0.04}, back.size = {0.36, 0.06, 0.08};
  front.center = {0, 0, 0.15}, front.size = {0.06, 0.06, 0.30};
  auto run = [&](bool join, double right_height) {
    WorldModelConfig cfg;
    cfg.join_occluded_pieces = join;
    WorldModel wm = Make(cfg);
    Box3 right = back;
    right.size.z() = right_height, right.center.z() = right_height / 2;
    right.size.x() = 0.17, right.center.x() = 0.095;
    Box3 left = back;
    left.size.x() = 0.17, left.center.x() = -0.095;
    for (int i = 0; i < 3; ++i) {
      std::vector<cv::Mat> masks;
      last_frame = rig.Render(cam_a, {left, right, front}, &masks);
      auto seg = [&](const Box3& b, const cv::Mat& mask) {
        Detection d = Seg(b);
        d.mask = mask;
        d.bbox = cv::boundingRect(mask);
        return d;
      };
      EXPECT_GT(cv::countNonZero(masks[0]), 50);
      EXPECT_GT(cv::countNonZero(masks[1]), 50);
      WorldModelInput in;
      in.step = ++step;
      in.frame = &last_frame;
      in.support = rig.Plane(cam_a);
      in.detections = {seg(left, masks[0]), seg(right, masks[1]), seg(front, masks[2])};
      EXPECT_TRUE(wm.Update(in).ok());
    }
    return wm.objects().size();
  };
  EXPECT_EQ(run(true, 0.08), 2u);
  EXPECT_EQ(run(false, 0.08), 3u);
  EXPECT_EQ(run(true, 0.12), 3u);
}

// Box from its min and max corners (support frame, metres).
Box3 Span(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  Box3 b;
  b.center = (lo + hi) / 2;
  b.size = hi - lo;
  return b;
}

// Two segments of one frame whose axis-aligned boxes overlap (two boxes
// side by side, yawed) are two objects; join_overlapping_segments restores
// the old grouping.
TEST_F(WorldModelTest, SegmentsWhoseBoxesOverlapStayTwoObjects) {
  const Box3 a = Span({-0.10, -0.05, 0}, {0.05, 0.06, 0.14});
  const Box3 b = Span({-0.04, 0.00, 0}, {0.10, 0.12, 0.16});
  for (bool join : {false, true}) {
    WorldModelConfig cfg;
    cfg.join_overlapping_segments = join;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) ASSERT_TRUE(Step(wm, cam_a, {a, b}, {Seg(a), Seg(b)}).ok());
    EXPECT_EQ(wm.Believed().size(), join ? 1u : 2u) << join;
  }
}

// Segmentation detections of rendered masks, boxed by the world model from
// the masks and the depth (what the camera sees of each); `boxes_for` gives
// a detection a box of its own where set (an inflated axis-aligned box).
std::vector<Detection> SeenSegments(const std::vector<cv::Mat>& masks,
                                    const std::vector<std::optional<Box3>>& boxes_for) {
  std::vector<Detection> out;
  for (size_t i = 0; i < masks.size(); ++i) {
    Detection d;
    d.source = DetectionSource::kSegmentation;
    d.similarity = 1.0;
    d.mask = masks[i];
    d.bbox = cv::boundingRect(masks[i]);
    d.segment_id = static_cast<int>(i) + 1;
    if (i < boxes_for.size() && boxes_for[i]) d.has_box = true, d.box = *boxes_for[i];
    out.push_back(std::move(d));
  }
  return out;
}

// A box standing on the table behind a lower one, 2 cm away, its base
// hidden by it; the front box's axis-aligned box reaches under the back one
// (as a yawed box's does). The back box's lower edge passes behind the front
// one (a depth step along it): it stands on the table, not on the front box.
TEST_F(WorldModelTest, BoxStandingBehindALowerOneIsNotOnIt) {
  const Box3 front = Span({-0.10, -0.05, 0}, {0.10, 0.05, 0.10});
  const Box3 back = Span({-0.08, 0.07, 0}, {0.08, 0.14, 0.20});
  const Box3 front_aabb = Span({-0.10, -0.05, 0}, {0.10, 0.09, 0.10});
  auto run = [&](double step_m) {
    WorldModelConfig cfg;
    cfg.base_occlusion_step = step_m;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, {front, back}, {front_aabb, std::nullopt}).ok());
    EXPECT_EQ(wm.Believed().size(), 2u);
    return wm.ComputeBelievedRelations();
  };
  const Relations r = run(0.01);
  EXPECT_TRUE(r.on.empty());
  EXPECT_EQ(r.on_support, (std::vector<int>{0, 1}));
  // Without the depth-step evidence (a step no edge shows), the back box's
  // visible bottom rests on the front box's top.
  EXPECT_EQ(run(1.0).on, (std::vector<std::pair<int, int>>{{1, 0}}));
}

// A box standing at the back edge of a lower one's top, which it hides: its
// footprint overlaps the lower one's visible top by 2 mm. Seen sitting on
// it (its lower edge meets the lower box's top without a step), the lower
// box's top reaches under it: on.
TEST_F(WorldModelTest, BoxSeenSittingOnAHiddenTopIsOnIt) {
  const Box3 bottom = Span({-0.10, -0.10, 0}, {0.10, 0.05, 0.08});
  const Box3 top = Span({-0.08, 0.048, 0.08}, {0.08, 0.09, 0.20});
  auto run = [&](bool complete) {
    WorldModelConfig cfg;
    cfg.complete_resting_base = complete;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, {bottom, top}, {}).ok());
    EXPECT_EQ(wm.Believed().size(), 2u);
    return wm.ComputeBelievedRelations();
  };
  const Relations r = run(true);
  EXPECT_EQ(r.on, (std::vector<std::pair<int, int>>{{1, 0}}));
  EXPECT_EQ(r.clear, std::vector<int>{1});
  EXPECT_TRUE(run(false).on.empty());
}

// Two boxes yawed 35 degrees side by side, 6 cm apart across their long
// sides: their axis-aligned boxes overlap, their footprints lie farther
// apart than near_margin. Each one's footprint rectangle is measured along
// its yaw, and they are not near (with axis-aligned boxes they are).
TEST_F(WorldModelTest, YawedBoxesSideBySideAreNotNear) {
  const double yaw = 35 * M_PI / 180;
  const Eigen::Vector2d across(-std::sin(yaw), std::cos(yaw));
  auto yawed = [&](Eigen::Vector2d c, double h) {
    Box3 b;
    b.center = {c.x(), c.y(), h / 2};
    const double co = std::cos(yaw), si = std::sin(yaw);
    b.size = {co * 0.20 + si * 0.07, si * 0.20 + co * 0.07, h};
    b.oriented = OrientedRect{c, {0.20, 0.07}, yaw};
    return b;
  };
  const Box3 a = yawed({-0.03, 0.0}, 0.05),
             b = yawed(Eigen::Vector2d(-0.03, 0.0) + 0.13 * across, 0.06);
  ASSERT_GT(std::min(FootprintOverlap(a, b).x(), FootprintOverlap(a, b).y()), 0.05);
  auto run = [&](bool oriented) {
    WorldModelConfig cfg;
    cfg.relations.oriented_footprints = oriented;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 4; ++i) EXPECT_TRUE(StepSeen(wm, {a, b}).ok());
    EXPECT_EQ(wm.Believed().size(), 2u);
    for (const TrackedObject* o : wm.Believed()) {
      EXPECT_EQ(o->reported_box.oriented.has_value(), oriented) << o->id;
      if (!o->reported_box.oriented) continue;
      const OrientedRect& r = *o->reported_box.oriented;
      // Its yaw within 3 degrees of the box's (modulo a quarter turn).
      EXPECT_LT(std::abs(std::remainder(r.yaw_rad - yaw, M_PI / 2)), 3 * M_PI / 180) << o->id;
      EXPECT_LT(
          std::min((r.center - a.oriented->center).norm(), (r.center - b.oriented->center).norm()),
          0.01)
          << o->id;
    }
    return wm.ComputeBelievedRelations();
  };
  const Relations r = run(true);
  EXPECT_TRUE(r.on.empty());
  EXPECT_TRUE(r.near.empty());
  EXPECT_EQ(run(false).near.size(), 2u);
}

// Two cans (upright cylinders, 8 cm across) side by side along a diagonal,
// 7 cm apart: their boxes are 2.6 cm apart in x and in y, so as squares
// they are near; as the octagons round_footprints gives round fits, they
// are as far apart as the cans.
TEST_F(WorldModelTest, CansSideBySideAlongADiagonalAreNotNear) {
  const double a = (0.08 + 0.07) / (2 * std::sqrt(2.0));
  const Box3 left = Span({-a - 0.04, -a - 0.04, 0}, {-a + 0.04, -a + 0.04, 0.10});
  const Box3 right = Span({a - 0.04, a - 0.04, 0}, {a + 0.04, a + 0.04, 0.12});
  rig.cylinders = {0, 1};
  auto run = [&](bool round) {
    WorldModelConfig cfg;
    cfg.round_footprints = round;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 4; ++i) EXPECT_TRUE(StepSeen(wm, {left, right}, {left, right}).ok());
    EXPECT_EQ(wm.Believed().size(), 2u);
    for (const TrackedObject* o : wm.Believed()) {
      EXPECT_EQ(o->reported_box.oriented.has_value(), round) << o->id;
    }
    return wm.ComputeBelievedRelations();
  };
  const Relations r = run(true);
  EXPECT_TRUE(r.on.empty());
  EXPECT_TRUE(r.near.empty());
  EXPECT_EQ(run(false).near.size(), 2u);
}

// Two yawed boxes side by side, 6 cm apart (as above, taller), with the
// back corner of the first one's top out of its segment (a triangle 12 cm
// along its long side and across its whole width, as something lying on
// it would hide it): its points fill less than oriented_min_fill of its
// rectangle, but its vertical faces turn to the rectangle's yaw, so the
// rectangle is its footprint and the boxes are not near (without the
// faces' yaw the first keeps its axis-aligned box, near the second).
TEST_F(WorldModelTest, YawedBoxWithACornerHiddenKeepsItsYawByItsFaces) {
  const double yaw = 35 * M_PI / 180;
  const Eigen::Vector2d along(std::cos(yaw), std::sin(yaw)), across(-along.y(), along.x());
  auto yawed = [&](Eigen::Vector2d c, double h) {
    Box3 b;
    b.center = {c.x(), c.y(), h / 2};
    b.size = {along.x() * 0.20 + along.y() * 0.07, along.y() * 0.20 + along.x() * 0.07, h};
    b.oriented = OrientedRect{c, {0.20, 0.07}, yaw};
    return b;
  };
  const Eigen::Vector2d ca(-0.03, 0.0);
  const Box3 a = yawed(ca, 0.08), b = yawed(ca + 0.13 * across, 0.09);
  auto hide_corner = [&](std::vector<cv::Mat>& m) {
    CutSegment(m, 0, [&](const Eigen::Vector3d& p) {
      const Eigen::Vector2d d = p.head<2>() - ca;
      return (along.dot(d) + 0.10) / 0.12 + (0.035 - across.dot(d)) / 0.07 < 1;
    });
    m.pop_back();  // in no segment
  };
  auto run = [&](double face_yaw_deg) {
    WorldModelConfig cfg;
    cfg.oriented_face_yaw_deg = face_yaw_deg;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 4; ++i) EXPECT_TRUE(StepSeen(wm, {a, b}, {}, hide_corner).ok());
    EXPECT_EQ(wm.Believed().size(), 2u);
    const TrackedObject* first = wm.Believed()[0];
    EXPECT_EQ(first->reported_box.oriented.has_value(), face_yaw_deg > 0);
    if (first->reported_box.oriented) {
      EXPECT_LT(std::abs(std::remainder(first->reported_box.oriented->yaw_rad - yaw, M_PI / 2)),
                3 * M_PI / 180);
    }
    return wm.ComputeBelievedRelations();
  };
  const Relations r = run(5);
  EXPECT_TRUE(r.on.empty());
  EXPECT_TRUE(r.near.empty());
  EXPECT_EQ(run(0).near.size(), 2u);
}

// A stack the segmenter cuts as one segment in some frames: that segment
// is a view of both boxes (each inside it), so neither is missed and
// neither box takes the stack's extent.
TEST_F(WorldModelTest, MergedViewOfAStackConfirmsBothMeasuresNone) {
  const Box3 bottom = Span({-0.06, -0.06, 0}, {0.06, 0.06, 0.07});
  const Box3 top = Span({-0.04, -0.04, 0.07}, {0.04, 0.04, 0.13});
  const Box3 both = Span({-0.06, -0.06, 0}, {0.06, 0.06, 0.13});
  for (double containment : {0.9, 0.0}) {
    WorldModelConfig cfg;
    cfg.merged_view_containment = containment;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) {
      ASSERT_TRUE(Step(wm, cam_a, {bottom, top}, {Seg(bottom), Seg(top)}).ok());
    }
    ASSERT_EQ(wm.Believed().size(), 2u);
    for (int i = 0; i < 2; ++i) ASSERT_TRUE(Step(wm, cam_a, {bottom, top}, {Seg(both)}).ok());
    ASSERT_EQ(wm.objects().size(), 2u) << containment;
    const TrackedObject& a = wm.objects()[0];
    const TrackedObject& b = wm.objects()[1];
    if (containment > 0) {
      EXPECT_NEAR(a.confidence, 1.0, 1e-9);
      EXPECT_NEAR(b.confidence, 1.0, 1e-9);
      EXPECT_NEAR(a.box.size.z(), 0.07, 1e-9);
      EXPECT_NEAR(b.box.size.z(), 0.06, 1e-9);
      EXPECT_EQ(wm.ComputeBelievedRelations().on, (std::vector<std::pair<int, int>>{{1, 0}}));
    } else {
      // The merged segment is one observation of one of them; the other,
      // in view and unseen, loses 0.1 a step, and the seen one takes the
      // stack's height.
      EXPECT_NEAR(std::min(a.confidence, b.confidence), 0.4, 1e-9);
      EXPECT_GT(std::max(a.box.size.z(), b.box.size.z()), 0.08);
    }
  }
}

// A box lying on a wider one, its segment boxed down to the table (as a
// segmenter that puts a segment's base on its cluster's base does): its
// points end at the lower box's top, so it rests there.
TEST_F(WorldModelTest, SegmentBaseIsWhereItsPointsEnd) {
  const Box3 bottom = Span({-0.10, -0.08, 0}, {0.10, 0.08, 0.06});
  const Box3 top = Span({-0.06, -0.05, 0.06}, {0.06, 0.05, 0.10});
  const Box3 claimed = Span({-0.06, -0.05, 0}, {0.06, 0.05, 0.10});
  auto run = [&](bool measure) {
    WorldModelConfig cfg;
    cfg.measure_segment_base = measure;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, {bottom, top}, {bottom, claimed}).ok());
    EXPECT_EQ(wm.Believed().size(), 2u);
    return wm.ComputeBelievedRelations();
  };
  const Relations r = run(true);
  EXPECT_EQ(r.on, (std::vector<std::pair<int, int>>{{1, 0}}));
  EXPECT_EQ(r.on_support, std::vector<int>{0});
  EXPECT_EQ(r.clear, std::vector<int>{1});
  EXPECT_TRUE(run(false).on.empty());
}

// A box lying on a wider, flat one, its segment boxed from 9 cm up (as a
// segmenter that cut its cluster at the level of a neighbour's top does):
// its points end at the lower box's top, 3 cm lower, and its lower edge is
// seen lying on that top along its whole width, so it rests there (with
// base_on_contact off its box floats 3 cm above it, on nothing).
TEST_F(WorldModelTest, BoxSeenLyingOnAnotherRestsOnItWhereverItsBoxPutsTheBase) {
  const Box3 bottom = Span({-0.10, -0.08, 0}, {0.10, 0.08, 0.06});
  const Box3 top = Span({-0.06, -0.05, 0.06}, {0.06, 0.05, 0.10});
  const Box3 claimed = Span({-0.06, -0.05, 0.09}, {0.06, 0.05, 0.10});
  auto run = [&](bool contact) {
    WorldModelConfig cfg;
    cfg.base_on_contact = contact;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, {bottom, top}, {bottom, claimed}).ok());
    EXPECT_EQ(wm.Believed().size(), 2u);
    return wm.ComputeBelievedRelations();
  };
  const Relations r = run(true);
  EXPECT_EQ(r.on, (std::vector<std::pair<int, int>>{{1, 0}}));
  EXPECT_EQ(r.on_support, std::vector<int>{0});
  EXPECT_EQ(r.clear, std::vector<int>{1});
  const Relations off = run(false);
  EXPECT_TRUE(off.on.empty());
  EXPECT_EQ(off.on_support, (std::vector<int>{0, 1}));
}

// A piece of a box's top face cut out as a segment of its own (a label, a
// lid) has no height above that top: it is part of the box, not an object
// lying on it.
TEST_F(WorldModelTest, ThinPatchLevelWithATopIsPartOfIt) {
  const Box3 box = Span({-0.10, -0.08, 0}, {0.10, 0.08, 0.08});
  auto run = [&](double patch_height) {
    WorldModelConfig cfg;
    cfg.surface_patch_height = patch_height;
    cfg.contained_face_fraction = 0;  // would join it too (FacesOfOneBoxCutApartAreOneObject)
    WorldModel wm = Make(cfg);
    // The top face's pixels left of x = -0.02 become a second segment.
    auto cut_patch = [&](std::vector<cv::Mat>& masks) {
      cv::Mat patch(masks[0].size(), CV_8UC1, cv::Scalar(0));
      for (int v = 0; v < patch.rows; ++v) {
        for (int u = 0; u < patch.cols; ++u) {
          const float z = last_frame.depth.at<float>(v, u);
          if (!masks[0].at<uint8_t>(v, u) || !std::isfinite(z)) continue;
          const Eigen::Vector3d p = cam_a * rig.K.Unproject(u, v, z);
          if (p.z() > 0.079 && p.x() < -0.02) patch.at<uint8_t>(v, u) = 255;
        }
      }
      EXPECT_GT(cv::countNonZero(patch), 200);
      masks[0].setTo(0, patch);
      masks.push_back(patch);
    };
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, {box}, {}, cut_patch).ok());
    return wm.Believed().size();
  };
  EXPECT_EQ(run(0.01), 1u);
  EXPECT_EQ(run(0.0), 2u);  // disabled: the patch is an object of its own
}

// Faces of one box the segmenter cut apart are one object: its top face
// (a convex edge, 90 degrees, between it and the front face) and a piece of
// its front face (flat across, inside the box). Two boxes side by side with
// their fronts flush, or one standing flush on another, meet flat too but
// neither lies inside the other: two objects; a box against a taller one
// meets it at a concave crease.
TEST_F(WorldModelTest, FacesOfOneBoxCutApartAreOneObject) {
  const Box3 box = Span({-0.10, -0.08, 0}, {0.10, 0.08, 0.10});
  auto run = [&](const WorldModelConfig& cfg, const std::vector<Box3>& scene,
                 const std::function<void(std::vector<cv::Mat>&)>& edit) {
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, scene, {}, edit).ok());
    return wm.Believed().size();
  };
  const WorldModelConfig on;
  WorldModelConfig no_convex, no_contained;
  no_convex.convex_face_angle_deg = 0;
  no_contained.contained_face_fraction = 0;
  auto top_face = [&](std::vector<cv::Mat>& m) {
    CutSegment(m, 0, [](const Eigen::Vector3d& p) { return p.z() > 0.099; });
  };
  auto front_piece = [&](std::vector<cv::Mat>& m) {
    CutSegment(m, 0, [](const Eigen::Vector3d& p) {
      return p.y() < -0.079 && p.x() < -0.03 && p.z() < 0.05;
    });
  };
  EXPECT_EQ(run(on, {box}, top_face), 1u);
  EXPECT_EQ(run(no_convex, {box}, top_face), 2u);
  EXPECT_EQ(run(on, {box}, front_piece), 1u);
  EXPECT_EQ(run(no_contained, {box}, front_piece), 2u);

  const Box3 left = Span({-0.16, -0.08, 0}, {0, 0.08, 0.10});
  const Box3 right = Span({0, -0.08, 0}, {0.16, 0.08, 0.10});
  EXPECT_EQ(run(on, {left, right}, nullptr), 2u);
  const Box3 upper = Span({-0.10, -0.08, 0.10}, {0.06, 0.02, 0.16});
  EXPECT_EQ(run(on, {box, upper}, nullptr), 2u);
  const Box3 tall = Span({-0.10, 0.08, 0}, {0.10, 0.14, 0.25});
  EXPECT_EQ(run(on, {box, tall}, nullptr), 2u);
}

// A flat object under a box standing across it shows its two ends (the box
// overhangs its front); its near face is stepped (as a yawed one's ends lie
// at two distances), so the ends are one object only because the box
// between them rests on them. A box standing on the table in front of two
// such ends does not rest on them: three objects.
TEST_F(WorldModelTest, EndsOfAFlatObjectUnderABoxAreOneObject) {
  const Box3 left = Span({-0.18, -0.05, 0}, {0, 0.05, 0.03});
  const Box3 right = Span({0, 0.0, 0}, {0.18, 0.10, 0.03});
  const Box3 across = Span({-0.06, -0.10, 0.03}, {0.06, 0.12, 0.13});
  const Box3 in_front = Span({-0.06, -0.12, 0}, {0.06, -0.06, 0.16});
  auto run = [&](bool under, const Box3& occluder) {
    WorldModelConfig cfg;
    cfg.pieces_under_occluder = under;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, {left, right, occluder}).ok());
    return wm.Believed().size();
  };
  EXPECT_EQ(run(true, across), 2u);
  EXPECT_EQ(run(false, across), 3u);
  EXPECT_EQ(run(true, in_front), 3u);
}

// A box standing on a flat book hides the middle of its top; the strip of
// the top seen behind the box is a segment of its own, level with the
// book's top: it is the rest of that top, not an object lying on the book.
TEST_F(WorldModelTest, TopSeenBehindWhatStandsOnItIsPartOfIt) {
  const Box3 book = Span({-0.05, -0.10, 0}, {0.05, 0.16, 0.03});
  const Box3 box = Span({-0.05, -0.03, 0.03}, {0.05, 0.03, 0.07});
  auto behind = [&](std::vector<cv::Mat>& m) {
    CutSegment(m, 0, [](const Eigen::Vector3d& p) { return p.y() > 0.03; });
  };
  auto run = [&](bool join) {
    WorldModelConfig cfg;
    cfg.top_piece_behind = join;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, {book, box}, {}, behind).ok());
    return wm.Believed().size();
  };
  EXPECT_EQ(run(true), 2u);
  EXPECT_EQ(run(false), 3u);
}

// A thing standing in front of a lower box whose base the camera does not
// see (a can lying on the table, its base under its own curve: here the
// lowest 3 cm of a box's face left out of its mask), its box reaching into
// the lower box's footprint (as a segmenter's box with mixed pixels does).
// Below its lower edge the image shows the table, not the box: it rests on
// the table, not on the box whose top is level with its visible base.
TEST_F(WorldModelTest, ThingSeenAgainstTheTableRestsOnIt) {
  const Box3 low = Span({-0.10, 0.02, 0}, {0.10, 0.12, 0.045});
  const Box3 front = Span({-0.05, -0.06, 0}, {0.05, 0.0, 0.08});
  const Box3 claimed = Span({-0.05, -0.06, 0}, {0.05, 0.04, 0.08});
  auto hide_base = [&](std::vector<cv::Mat>& m) {
    CutSegment(m, 1, [](const Eigen::Vector3d& p) { return p.z() < 0.03; });
    m.pop_back();  // left out of every segment
  };
  auto run = [&](double seen_fraction) {
    WorldModelConfig cfg;
    cfg.base_seen_fraction = seen_fraction;
    WorldModel wm = Make(cfg);
    for (int i = 0; i < 3; ++i) {
      EXPECT_TRUE(StepSeen(wm, {low, front}, {std::nullopt, claimed}, hide_base).ok());
    }
    EXPECT_EQ(wm.Believed().size(), 2u);
    return wm.ComputeBelievedRelations();
  };
  const Relations r = run(0.8);
  EXPECT_TRUE(r.on.empty());
  EXPECT_EQ(r.on_support, (std::vector<int>{0, 1}));
  EXPECT_EQ(run(0).on, (std::vector<std::pair<int, int>>{{1, 0}}));
}

// A flat box lying on a wider one, both running out of the image at its
// bottom; of the upper one only the top is seen, 3 cm above the lower one's
// top (more than tol_z), so its base must be completed down to it. The
// sensor gives no depth in the image's last rows (as a Kinect's often does
// not): the lower edge is still cut by the image border, reached through
// pixels without depth only, however many. With all rows measured, or with
// the rows without depth, the upper box is on the lower one.
TEST_F(WorldModelTest, BaseCutByTheImageBorderThroughRowsWithoutDepth) {
  const Box3 lower = Span({-0.15, -0.60, 0}, {0.15, -0.25, 0.04});
  const Box3 upper = Span({-0.08, -0.60, 0.04}, {0.08, -0.30, 0.07});
  auto run = [&](int rows_without_depth) {
    WorldModel wm = Make();
    auto blank = [&](std::vector<cv::Mat>& masks) {
      const int h = last_frame.depth.rows;
      for (int v = h - rows_without_depth; v < h; ++v) {
        last_frame.depth.row(v).setTo(std::numeric_limits<float>::quiet_NaN());
        for (cv::Mat& m : masks) m.row(v).setTo(0);
      }
    };
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(StepSeen(wm, {lower, upper}, {}, blank).ok());
    EXPECT_EQ(wm.Believed().size(), 2u);
    return wm.ComputeBelievedRelations();
  };
  const std::vector<std::pair<int, int>> upper_on_lower = {{1, 0}};
  EXPECT_EQ(run(0).on, upper_on_lower);
  const Relations r = run(8);
  EXPECT_EQ(r.on, upper_on_lower);
  EXPECT_EQ(r.on_support, std::vector<int>{0});
}

TEST_F(WorldModelTest, BadInputIsRejectedAndChangesNothing) {
  WorldModel wm = Make();
  const Box3 b = Cube(0, 0, 0.08);
  ASSERT_TRUE(Step(wm, cam_a, {b}, {Seg(b)}).ok());
  const double c = wm.objects()[0].confidence;

  WorldModelInput none;
  none.step = 100;
  EXPECT_EQ(wm.Update(none).code(), Status::Code::kInvalidArgument);

  Detection bad = Seg(b);
  bad.similarity = 1.5;
  Status s = Step(wm, cam_a, {b}, {Seg(b), bad});
  EXPECT_EQ(s.code(), Status::Code::kInvalidArgument);
  EXPECT_NE(s.message().find("similarity"), std::string::npos);

  Detection nan = Seg(b);
  nan.box.center.x() = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(Step(wm, cam_a, {b}, {nan}).ok());

  Detection mask = Seg(b);
  mask.mask = cv::Mat(10, 10, CV_8UC1, cv::Scalar(255));
  EXPECT_FALSE(Step(wm, cam_a, {b}, {mask}).ok());

  Frame f = rig.Render(cam_a, {b});
  f.depth = cv::Mat(5, 5, CV_32FC1, cv::Scalar(1.0));
  WorldModelInput in;
  in.step = 200;
  in.frame = &f;
  EXPECT_FALSE(wm.Update(in).ok());

  Frame ok_frame = rig.Render(cam_a, {b});
  in.frame = &ok_frame;
  in.step = 0;  // not after step 1
  EXPECT_FALSE(wm.Update(in).ok());

  ASSERT_EQ(wm.objects().size(), 1u);
  EXPECT_EQ(wm.objects()[0].confidence, c);
  EXPECT_EQ(wm.step(), 1);
}

TEST(WorldModelConfigTest, InvalidConfigsAreRejected) {
  WorldModelConfig cfg;
  EXPECT_TRUE(WorldModel::Create(cfg).ok());
  cfg.weight_linemod = -0.1;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.belief_threshold = 0;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.fov.max_range = 0.1;  // below min_range
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.relations.tol_z = -1;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.piece_occluded_fraction = 0;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.occluder_margin = -0.01;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.base_seen_fraction = 1.5;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.convex_face_angle_deg = 200;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.contained_face_fraction = 1.5;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.face_arm = 0;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.face_step = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
  cfg = {};
  cfg.oriented_face_yaw_deg = 50;
  EXPECT_FALSE(WorldModel::Create(cfg).ok());
}

TEST_F(WorldModelTest, FieldOfViewChecks) {
  const Box3 b = Cube(0, 0, 0.08);
  FieldOfViewConfig fov;
  const Eigen::Isometry3d camera_T_support = cam_a.inverse();
  Frame clear = rig.Render(cam_a, {b});
  ViewCheck v = CheckFieldOfView(b, camera_T_support, rig.K, clear.depth, fov);
  EXPECT_TRUE(v.in_view) << ReasonName(v.reason);
  EXPECT_NEAR(v.center_depth, std::hypot(0.7, 0.6 - 0.04) * std::cos(0), 0.05);
  // Object gone (table behind visible): still expected in view.
  Frame gone = rig.Render(cam_a, {});
  EXPECT_TRUE(CheckFieldOfView(b, camera_T_support, rig.K, gone.depth, fov).in_view);
  // All depth missing: not expected (cannot be measured).
  Frame nodepth = gone;
  nodepth.depth = cv::Mat(rig.K.height, rig.K.width, CV_32FC1,
                          cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  EXPECT_EQ(CheckFieldOfView(b, camera_T_support, rig.K, nodepth.depth, fov).reason,
            ViewCheck::Reason::kOccluded);
  // 16-bit millimetre depth works the same.
  cv::Mat mm;
  clear.depth.convertTo(mm, CV_16UC1, 1000.0);
  EXPECT_TRUE(CheckFieldOfView(b, camera_T_support, rig.K, mm, fov).in_view);
  // Partly outside the image.
  Box3 edge = Cube(0.55, 0, 0.08);
  EXPECT_EQ(CheckFieldOfView(edge, camera_T_support, rig.K, cv::Mat(), fov).reason,
            ViewCheck::Reason::kOutsideImage);
  // Behind the camera.
  Box3 behind = Cube(0, -1.5, 0.08);
  EXPECT_FALSE(CheckFieldOfView(behind, camera_T_support, rig.K, cv::Mat(), fov).in_view);
}

}  // namespace
}  // namespace scenekb::perception
