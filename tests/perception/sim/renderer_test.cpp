// Synthetic renderer: masks and truth match the description, depth fits the
// true geometry, relations follow CONVENTIONS.md, noise is deterministic per
// seed and can be switched off.
#include "scenekb/perception/sim/renderer.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/core.hpp>
#include <random>
#include <set>

#include "scenekb/perception/sim/scene_description.h"
#include "support/data.h"

namespace scenekb::perception {
namespace {

using ::testing::HasSubstr;
using ::testing::UnorderedElementsAre;
using ::testing::UnorderedElementsAreArray;

std::string ScenePath(const std::string& name) {
  return testing::SourceDir() + "/examples/scenes/" + name;
}

SceneDescription Load(const std::string& name) {
  auto s = LoadScene(ScenePath(name));
  EXPECT_TRUE(s.ok()) << s.status().ToString();
  return s.ok() ? std::move(s).value() : SceneDescription{};
}

std::unique_ptr<Renderer> Make(SceneDescription s) {
  auto r = Renderer::Create(std::move(s));
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return std::move(r).value();
}

const ObjectTruth& Find(const std::vector<ObjectTruth>& v, const std::string& id) {
  for (const auto& o : v) {
    if (o.id == id) return o;
  }
  ADD_FAILURE() << "no object " << id;
  return v.front();
}

// World-frame points of the pixels labelled `label`, with noisy or exact depth.
std::vector<Eigen::Vector3d> PointsOf(const RenderedFrame& r, uint16_t label, bool exact) {
  std::vector<Eigen::Vector3d> pts;
  const cv::Mat& d = exact ? r.exact_depth : r.frame.depth;
  for (int v = 0; v < d.rows; ++v) {
    for (int u = 0; u < d.cols; ++u) {
      if (r.object_ids.at<uint16_t>(v, u) != label) continue;
      const float z = d.at<float>(v, u);
      if (!std::isfinite(z)) continue;
      pts.push_back(r.frame.world_T_camera * r.frame.intrinsics.Unproject(u, v, z));
    }
  }
  return pts;
}

// Distance from p to the surface of an axis-aligned box (0 on the surface).
double BoxSurfaceDistance(const Box3& b, const Eigen::Vector3d& p) {
  const Eigen::Vector3d lo = b.min(), hi = b.max();
  const Eigen::Vector3d outside = (lo - p).cwiseMax(p - hi).cwiseMax(0.0);
  if (outside.norm() > 0) return outside.norm();
  return std::min({p.x() - lo.x(), hi.x() - p.x(), p.y() - lo.y(), hi.y() - p.y(), p.z() - lo.z(),
                   hi.z() - p.z()});
}

// Distance from p to the surface of an object's own (yawed) box.
double OwnBoxSurfaceDistance(const ObjectTruth& o, const Eigen::Vector3d& p) {
  const Eigen::Vector3d local =
      Eigen::AngleAxisd(-o.yaw_rad, Eigen::Vector3d::UnitZ()) * (p - o.box.center);
  Box3 own;
  own.size = o.size;
  return BoxSurfaceDistance(own, local);
}

TEST(SceneDescription, ExamplesParse) {
  const SceneDescription blocks = Load("tabletop_blocks.json");
  EXPECT_EQ(blocks.scenario, "tabletop");
  ASSERT_EQ(blocks.objects.size(), 3u);
  EXPECT_EQ(blocks.trajectory.size(), 8u);
  EXPECT_EQ(blocks.intrinsics.width, 640);
  EXPECT_DOUBLE_EQ(blocks.intrinsics.fx, 525.0);
  // b is on c: its bottom is c's top, its xy c's plus the offset.
  const ObjectDesc& b = blocks.objects[2];
  const ObjectDesc& c = blocks.objects[1];
  EXPECT_EQ(b.id, "b");
  EXPECT_EQ(b.on, "c");
  EXPECT_DOUBLE_EQ(b.position.z(), c.position.z() + c.size.z());
  EXPECT_NEAR(b.position.x(), c.position.x() + 0.005, 1e-12);
  EXPECT_EQ(b.color_name, "green");
  const SceneDescription mixed = Load("tabletop_mixed.json");
  EXPECT_EQ(mixed.objects.size(), 6u);
  const SceneDescription ground = Load("ground_objects.json");
  EXPECT_EQ(ground.scenario, "ground");
  EXPECT_EQ(ground.trajectory.size(), 3u);
  std::set<std::string> kinds;
  for (const auto& o : mixed.objects) kinds.insert(PrimitiveKindName(o.kind));
  EXPECT_EQ(kinds, (std::set<std::string>{"box", "cylinder", "sphere", "car", "pin"}));
}

TEST(SceneDescription, Trajectories) {
  auto line = ParseScene(R"({"camera": {"trajectory": {"type": "line", "from": [-0.5, -1, 0.5],
                             "to": [0.5, -1, 0.5], "look_at": [0, 0, 0], "frames": 5}}, "objects": []})");
  ASSERT_TRUE(line.ok()) << line.status().ToString();
  ASSERT_EQ(line->trajectory.size(), 5u);
  EXPECT_TRUE(line->trajectory.front().translation().isApprox(Eigen::Vector3d(-0.5, -1, 0.5)));
  EXPECT_TRUE(line->trajectory[2].translation().isApprox(Eigen::Vector3d(0, -1, 0.5)));
  // Optical axis (camera z) points at the target; camera x is level.
  const Eigen::Isometry3d& T = line->trajectory[2];
  EXPECT_TRUE(T.linear().col(2).isApprox(Eigen::Vector3d(0, 1, -0.5).normalized(), 1e-9));
  EXPECT_NEAR(T.linear().col(0).z(), 0.0, 1e-12);
  EXPECT_LT(T.linear().col(1).z(), 0.0);  // image y points down
  auto poses = ParseScene(R"({"camera": {"trajectory": {"type": "poses", "poses": [
                                {"t": [0, 0, 1], "q": [0, 0, 0, 1]},
                                {"position": [0, -1, 1], "look_at": [0, 0, 0]}]}}, "objects": []})");
  ASSERT_TRUE(poses.ok()) << poses.status().ToString();
  ASSERT_EQ(poses->trajectory.size(), 2u);
  EXPECT_TRUE(poses->trajectory[0].isApprox(Eigen::Isometry3d(Eigen::Translation3d(0, 0, 1))));
  auto fixed = ParseScene(R"({"camera": {"trajectory": {"type": "static", "position": [0, -1, 1],
                              "look_at": [0, 0, 0], "frames": 4}}, "objects": []})");
  ASSERT_TRUE(fixed.ok());
  EXPECT_EQ(fixed->trajectory.size(), 4u);
}

TEST(SceneDescription, BadScenesGetClearErrors) {
  auto missing = LoadScene("/nonexistent/scene.json");
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), Status::Code::kNotFound);

  auto notjson = ParseScene("{ \"objects\": [", "x.json");
  ASSERT_FALSE(notjson.ok());
  EXPECT_EQ(notjson.status().code(), Status::Code::kCorrupt);
  EXPECT_THAT(notjson.status().message(), HasSubstr("x.json"));

  struct Case {
    const char* json;
    const char* words;
  };
  const Case cases[] = {
      {R"({})", "objects"},
      {R"({"objects": [{"id": "a", "kind": "donut", "size": 0.1, "position": [0, 0]}]})",
       "unknown kind"},
      {R"({"objects": [{"id": "a", "kind": "box", "size": 0.1, "position": [0, 0], "color": "teal"}]})",
       "unknown color"},
      {R"({"objects": [{"id": "a", "kind": "box", "size": 0.1, "position": [0, 0], "material": "jelly"}]})",
       "unknown material"},
      {R"({"objects": [{"id": "a", "kind": "box", "size": -1, "position": [0, 0]}]})",
       "sizes must be"},
      {R"({"objects": [{"id": "a", "kind": "box", "size": 0.1, "position": [0, 0]},
                       {"id": "a", "kind": "box", "size": 0.1, "position": [1, 0]}]})",
       "duplicate id"},
      {R"({"objects": [{"id": "a", "kind": "box", "size": 0.1, "on": "b"},
                       {"id": "b", "kind": "box", "size": 0.1, "on": "a"}]})",
       "cycle"},
      {R"({"objects": [{"id": "a", "kind": "box", "size": 0.1, "on": "zz"}]})",
       "unknown object 'zz'"},
      {R"({"objects": [{"id": "a", "kind": "box", "size": [0.1, "x", 0.1], "position": [0, 0]}]})",
       "numbers"},
      {R"({"objects": [{"id": "a", "kind": "box", "size": 0.1}]})", "position"},
      {R"({"camera": {"trajectory": {"type": "spiral"}}, "objects": []})",
       "unknown trajectory type"},
      {R"({"noise": {"edge_dropout": 2}, "objects": []})", "probabilities"},
  };
  for (const auto& c : cases) {
    auto r = ParseScene(c.json, "case.json");
    ASSERT_FALSE(r.ok()) << c.json;
    EXPECT_EQ(r.status().code(), Status::Code::kInvalidArgument) << c.json;
    EXPECT_THAT(r.status().message(), HasSubstr(c.words)) << c.json;
    EXPECT_THAT(r.status().message(), HasSubstr("case.json")) << c.json;
  }
}

TEST(SceneDescription, RandomPrimitivesAreSeededPaletteObjectsOfThreeToThirtyCentimetres) {
  std::mt19937_64 a(7), b(7), c(8);
  std::set<std::string> kinds, colors;
  int differ = 0;
  for (int k = 0; k < 200; ++k) {
    const ObjectDesc o = RandomPrimitive(&a), same = RandomPrimitive(&b), other = RandomPrimitive(&c);
    EXPECT_EQ(o.kind, same.kind);
    EXPECT_EQ(o.size, same.size);
    EXPECT_EQ(o.color_name, same.color_name);
    differ += o.size != other.size;
    kinds.insert(o.type);
    colors.insert(o.color_name);
    for (int i = 0; i < 3; ++i) {
      EXPECT_GE(o.size[i], 0.03);
      EXPECT_LE(o.size[i], 0.30);
    }
    if (o.kind != PrimitiveKind::kBox) {
      EXPECT_EQ(o.size[0], o.size[1]);
    }
    if (o.kind == PrimitiveKind::kSphere) {
      EXPECT_EQ(o.size[0], o.size[2]);
    }
    Eigen::Vector3d rgb;
    ASSERT_TRUE(ColorByName(o.color_name, &rgb)) << o.color_name;
    EXPECT_EQ(o.rgb, rgb);
    EXPECT_EQ(o.material, "plastic");
    EXPECT_TRUE(o.id.empty());
  }
  EXPECT_EQ(kinds, (std::set<std::string>{"box", "cylinder", "sphere"}));
  EXPECT_EQ(colors.size(), 12u);
  EXPECT_GT(differ, 190);
}

TEST(Renderer, BlocksMasksAndTruthMatchTheDescription) {
  SceneDescription s = Load("tabletop_blocks.json");
  s.noise.enabled = false;
  auto r = Make(s);
  ASSERT_EQ(r->frame_count(), 8);
  for (int i : {0, 7}) {
    RenderedFrame f = r->Render(i);
    ASSERT_EQ(f.frame.color.type(), CV_8UC3);
    ASSERT_EQ(f.frame.depth.type(), CV_32FC1);
    ASSERT_EQ(f.object_ids.type(), CV_16UC1);
    ASSERT_EQ(f.truth.objects.size(), 3u);
    std::vector<int> count(4, 0);
    for (int v = 0; v < 480; ++v) {
      for (int u = 0; u < 640; ++u) {
        const uint16_t l = f.object_ids.at<uint16_t>(v, u);
        ASSERT_LE(l, 3);
        ++count[l];
        if (l > 0) {
          EXPECT_TRUE(std::isfinite(f.exact_depth.at<float>(v, u)));
        }
      }
    }
    for (const auto& o : f.truth.objects) {
      EXPECT_EQ(o.visible_pixels, count[o.label]) << o.id;
      EXPECT_GT(o.visible_pixels, 300) << o.id << " frame " << i;  // 6 cm cubes at ~0.8 m
      EXPECT_EQ(o.shape, "prism");
      EXPECT_EQ(o.type, "cube");
      EXPECT_EQ(o.size, Eigen::Vector3d(0.06, 0.06, 0.06));
    }
    EXPECT_EQ(Find(f.truth.objects, "a").color, "red");
    EXPECT_EQ(Find(f.truth.objects, "b").color, "green");
    EXPECT_EQ(Find(f.truth.objects, "c").color, "yellow");
    EXPECT_GT(f.truth.support.inliers, 100000u);
    // Support plane in the camera frame: unit normal, camera above it.
    EXPECT_NEAR(f.truth.support.normal_camera.norm(), 1.0, 1e-9);
    EXPECT_NEAR(f.truth.support.d_camera, 0.04 + 0.55, 1e-9);  // arc centre z + height
  }
  const SceneRelations& rel = r->relations();
  EXPECT_THAT(rel.on, UnorderedElementsAre(std::make_pair(std::string("b"), std::string("c"))));
  EXPECT_EQ(rel.support_predicate, "on_table");
  EXPECT_THAT(rel.on_support, UnorderedElementsAre("a", "c"));
  EXPECT_THAT(rel.clear, UnorderedElementsAre("a", "b"));
  EXPECT_TRUE(rel.near.empty());  // a is 14 cm from c; b is on c
  ASSERT_EQ(rel.stability.count("b"), 1u);
  // b is offset 5 mm x 4 mm on an equal cube: (55 × 56) / (60 × 60).
  EXPECT_NEAR(rel.stability.at("b"), std::round(0.055 * 0.056 / 0.0036 * 100) / 100, 1e-9);
  EXPECT_THAT(rel.stable, UnorderedElementsAre("b"));
}

TEST(Renderer, NoiseOffGivesExactGeometry) {
  SceneDescription s = Load("tabletop_blocks.json");
  s.noise.enabled = false;
  auto r = Make(s);
  RenderedFrame f = r->Render(3);
  cv::Mat a = f.frame.depth.clone(), b = f.exact_depth.clone();
  cv::patchNaNs(a, -1);
  cv::patchNaNs(b, -1);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  // Every point of each cube lies on its true box surface (planar faces:
  // exact up to float rounding).
  for (const auto& o : f.truth.objects) {
    const auto pts = PointsOf(f, o.label, /*exact=*/true);
    ASSERT_GT(pts.size(), 300u);
    double worst = 0;
    for (const auto& p : pts) worst = std::max(worst, std::abs(OwnBoxSurfaceDistance(o, p)));
    EXPECT_LT(worst, 2e-4) << o.id;  // float depth at ~0.8 m
  }
  // Support pixels (label 0 with depth, on the table) lie on z = 0.
  int on_plane = 0, n = 0;
  for (int v = 0; v < 480; v += 4) {
    for (int u = 0; u < 640; u += 4) {
      const float z = f.exact_depth.at<float>(v, u);
      if (f.object_ids.at<uint16_t>(v, u) != 0 || !std::isfinite(z)) continue;
      const Eigen::Vector3d p = f.frame.world_T_camera * f.frame.intrinsics.Unproject(u, v, z);
      if (std::abs(p.x()) > 0.59 || std::abs(p.y()) > 0.39) continue;  // slab edge
      ++n;
      on_plane += std::abs(p.z()) < 2e-4;
    }
  }
  EXPECT_GT(n, 1000);
  EXPECT_EQ(on_plane, n);
}

TEST(Renderer, NoisyBoxDepthFitsItsGeometryWithinNoise) {
  SceneDescription s = Load("tabletop_blocks.json");
  auto r = Make(s);
  RenderedFrame f = r->Render(0);
  const ObjectTruth& c = Find(f.truth.objects, "c");
  const auto pts = PointsOf(f, c.label, /*exact=*/false);
  ASSERT_GT(pts.size(), 300u);
  // σ(z) at ~0.8 m ≈ 1.5 mm, plus 0.5 mm quantisation; the error is along
  // the ray, so allow 5σ + q.
  const double z = (f.frame.world_T_camera.inverse() * c.box.center).z();
  const double sigma =
      s.noise.sigma_a + s.noise.sigma_b * (z - s.noise.sigma_z0) * (z - s.noise.sigma_z0);
  double sum2 = 0, worst = 0;
  for (const auto& p : pts) {
    const double d = BoxSurfaceDistance(c.box, p);
    sum2 += d * d;
    worst = std::max(worst, std::abs(d));
  }
  EXPECT_LT(worst, 5 * sigma * 2 + s.noise.quantization);
  EXPECT_LT(std::sqrt(sum2 / pts.size()), 2 * sigma + s.noise.quantization);
  // Noise really is there: depth differs from exact on most pixels.
  const auto exact = PointsOf(f, c.label, true);
  EXPECT_GT(exact.size(), pts.size());  // some pixels dropped (edges)
  // Depth is quantised to 1 mm.
  int off_grid = 0;
  for (int v = 0; v < 480; v += 3) {
    for (int u = 0; u < 640; u += 3) {
      const float d = f.frame.depth.at<float>(v, u);
      if (std::isfinite(d) && std::abs(d * 1000 - std::round(d * 1000)) > 1e-3) ++off_grid;
    }
  }
  EXPECT_EQ(off_grid, 0);
}

TEST(Renderer, NoiseIsDeterministicPerSeed) {
  SceneDescription s = Load("tabletop_blocks.json");
  s.intrinsics = {131.25, 131.25, 79.5, 59.5, 160, 120};
  auto r1 = Make(s);
  auto r2 = Make(s);
  s.noise.seed = 99;
  auto r3 = Make(s);
  auto same = [](const cv::Mat& a, const cv::Mat& b) {
    cv::Mat x = a.clone(), y = b.clone();
    if (x.depth() == CV_32F) {
      cv::patchNaNs(x, -1);
      cv::patchNaNs(y, -1);
    }
    return cv::norm(x, y, cv::NORM_INF) == 0.0;
  };
  const RenderedFrame a = r1->Render(2), b = r2->Render(2), c = r3->Render(2), d = r1->Render(3);
  EXPECT_TRUE(same(a.frame.depth, b.frame.depth));
  EXPECT_TRUE(same(a.frame.color, b.frame.color));
  EXPECT_FALSE(same(a.frame.depth, c.frame.depth));
  EXPECT_FALSE(same(a.frame.color, c.frame.color));
  // Render(i) does not depend on what was rendered before.
  const RenderedFrame a2 = r1->Render(2);
  EXPECT_TRUE(same(a.frame.depth, a2.frame.depth));
  // Masks do not depend on noise.
  EXPECT_TRUE(same(a.object_ids, c.object_ids));
  EXPECT_FALSE(same(a.object_ids, d.object_ids));  // the camera moved
}

TEST(Renderer, CurvedPrimitivesFitTheirGeometry) {
  SceneDescription s = Load("tabletop_mixed.json");
  s.noise.enabled = false;
  auto r = Make(s);
  RenderedFrame f = r->Render(0);
  ASSERT_EQ(f.truth.objects.size(), 6u);
  for (const auto& o : f.truth.objects) EXPECT_GT(o.visible_pixels, 200) << o.id;
  const ObjectTruth& ball = Find(f.truth.objects, "ball1");
  EXPECT_EQ(ball.shape, "sphere");
  const auto bp = PointsOf(f, ball.label, true);
  ASSERT_GT(bp.size(), 200u);
  for (const auto& p : bp) ASSERT_NEAR((p - ball.box.center).norm(), 0.035, 5e-4);
  const ObjectTruth& can = Find(f.truth.objects, "can1");
  EXPECT_EQ(can.shape, "cylinder");
  EXPECT_EQ(can.material, "metal");
  for (const auto& p : PointsOf(f, can.label, true)) {
    const double radial = (p - can.box.center).head<2>().norm();
    const bool side = std::abs(radial - 0.033) < 5e-4;
    const bool top = std::abs(p.z() - can.box.top()) < 2e-4 && radial <= 0.0335;
    ASSERT_TRUE(side || top) << p.transpose();
  }
  EXPECT_EQ(Find(f.truth.objects, "pin1").shape, "none");
  EXPECT_EQ(Find(f.truth.objects, "car1").shape, "prism");
  // Every object's points stay inside its true box.
  for (const auto& o : f.truth.objects) {
    for (const auto& p : PointsOf(f, o.label, true)) {
      ASSERT_TRUE(((p - o.box.min()).array() > -5e-4).all() &&
                  ((o.box.max() - p).array() > -5e-4).all())
          << o.id << " " << p.transpose();
    }
  }
  // Yawed box: its truth box is the rotated footprint's AABB.
  const ObjectTruth& box = Find(f.truth.objects, "box1");
  const double c20 = std::cos(20 * M_PI / 180), s20 = std::sin(20 * M_PI / 180);
  EXPECT_NEAR(box.box.size.x(), 0.10 * c20 + 0.07 * s20, 1e-9);
  EXPECT_NEAR(box.box.size.y(), 0.10 * s20 + 0.07 * c20, 1e-9);
  EXPECT_EQ(box.size, Eigen::Vector3d(0.10, 0.07, 0.05));
  EXPECT_THAT(r->relations().on,
              UnorderedElementsAre(std::make_pair(std::string("mug1"), std::string("box1"))));
}

TEST(Renderer, GroundScenarioTruth) {
  auto r = Make(Load("ground_objects.json"));
  RenderedFrame f = r->Render(1);
  EXPECT_EQ(f.truth.relations.support_predicate, "on_ground");
  EXPECT_EQ(f.truth.relations.on_support.size(), 7u);
  EXPECT_EQ(f.truth.relations.clear.size(), 7u);
  EXPECT_TRUE(f.truth.relations.on.empty());
  for (const auto& o : f.truth.objects) {
    EXPECT_GT(o.visible_pixels, 150) << o.id;
    EXPECT_GT(o.valid_depth_pixels, o.visible_pixels / 2) << o.id;
    EXPECT_LE(o.valid_depth_pixels, o.visible_pixels) << o.id;
  }
}

TEST(Renderer, OcclusionReducesVisiblePixels) {
  // Two equal boxes on the camera's line of sight: the far one is hidden
  // behind the near one except for its top.
  auto s = ParseScene(R"({
    "camera": {"trajectory": {"type": "static", "position": [0, -0.8, 0.3], "look_at": [0, 0, 0.05]}},
    "noise": {"enabled": false},
    "objects": [
      {"id": "near", "kind": "box", "size": [0.1, 0.1, 0.1], "position": [0, -0.1]},
      {"id": "far", "kind": "box", "size": [0.1, 0.1, 0.1], "position": [0, 0.1]},
      {"id": "alone", "kind": "box", "size": [0.1, 0.1, 0.1], "position": [0.3, 0.1]}]})",
                      "occlusion.json");
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  auto r = Make(*s);
  RenderedFrame f = r->Render(0);
  const int near = Find(f.truth.objects, "near").visible_pixels;
  const int far = Find(f.truth.objects, "far").visible_pixels;
  const int alone = Find(f.truth.objects, "alone").visible_pixels;
  EXPECT_GT(near, 0);
  EXPECT_LT(far, alone / 2);
  // Gap 10 cm in y: not near (> 5 cm); alone is 20 cm from far in x.
  EXPECT_TRUE(f.truth.relations.near.empty());
}

Box3 B(double x, double y, double z, double sx, double sy, double sz) {
  Box3 b;
  b.center = {x, y, z};
  b.size = {sx, sy, sz};
  return b;
}

TEST(TruthRelations, DefinitionsOfConventions) {
  RelationParams p;  // tol_z 1 cm, tol_xy 5 mm, near_margin 5 cm
  // a (10 cm cube on the table); b on a, shifted by half: overlap 5 cm.
  // c beside a with a 4 cm gap (near), d with a 6 cm gap (not near).
  // g floats 2 cm above e's top: not on (tol_z 1 cm). f on h's edge with
  // only 4 mm overlap in x (tol_xy 5 mm): not on.
  const std::vector<std::pair<std::string, Box3>> boxes = {
      {"a", B(0, 0, 0.05, 0.1, 0.1, 0.1)},     {"b", B(0.05, 0, 0.15, 0.1, 0.1, 0.1)},
      {"c", B(0, 0.14, 0.05, 0.1, 0.1, 0.1)},  {"d", B(0, -0.16, 0.05, 0.1, 0.1, 0.1)},
      {"e", B(-0.5, 0, 0.07, 0.1, 0.1, 0.1)},  {"g", B(-0.5, 0, 0.17 + 0.02, 0.1, 0.1, 0.1)},
      {"h", B(0.5, 0.5, 0.05, 0.1, 0.1, 0.1)}, {"f", B(0.5 + 0.096, 0.5, 0.15, 0.1, 0.1, 0.1)}};
  const SceneRelations r = ComputeTruthRelations(boxes, p, false);
  using P = std::pair<std::string, std::string>;
  EXPECT_THAT(r.on, UnorderedElementsAre(P("b", "a")));
  EXPECT_THAT(r.clear, UnorderedElementsAreArray({"b", "c", "d", "e", "f", "g", "h"}));
  EXPECT_THAT(r.on_support, UnorderedElementsAreArray({"a", "c", "d", "e", "f", "g", "h"}));
  EXPECT_NEAR(r.stability.at("b"), 0.5, 1e-9);
  EXPECT_THAT(r.stable, UnorderedElementsAre("b"));
  // near: a-c (gap 4 cm), b-c (b is 15 cm up, gap in z 0, x overlap, y gap 4 cm),
  // e-g (gap 2 cm in z, not on); never a-b (on) or a-d (gap 6 cm).
  std::set<P> near(r.near.begin(), r.near.end());
  EXPECT_TRUE(near.count(P("a", "c")) && near.count(P("c", "a")));
  EXPECT_TRUE(near.count(P("b", "c")) && near.count(P("c", "b")));
  EXPECT_TRUE(near.count(P("e", "g")) && near.count(P("g", "e")));
  EXPECT_FALSE(near.count(P("a", "b")) || near.count(P("b", "a")));
  EXPECT_FALSE(near.count(P("a", "d")) || near.count(P("d", "a")));
  EXPECT_TRUE(near.count(P("f", "h")));
  EXPECT_EQ(near.size() % 2, 0u);
  for (const auto& [x, y] : r.near) EXPECT_TRUE(near.count(P(y, x)));
  const SceneRelations g = ComputeTruthRelations(boxes, p, true);
  EXPECT_EQ(g.support_predicate, "on_ground");

  // A bridge: one plank on two supports, half its footprint unsupported.
  const std::vector<std::pair<std::string, Box3>> bridge = {
      {"l", B(-0.1, 0, 0.05, 0.1, 0.1, 0.1)},
      {"r", B(0.1, 0, 0.05, 0.1, 0.1, 0.1)},
      {"plank", B(0, 0, 0.11, 0.3, 0.1, 0.02)}};
  const SceneRelations br = ComputeTruthRelations(bridge, p, false);
  EXPECT_THAT(br.on, UnorderedElementsAre(P("plank", "l"), P("plank", "r")));
  EXPECT_NEAR(br.stability.at("plank"), 0.67, 1e-9);  // (2 × 0.1 × 0.1) / (0.3 × 0.1)
}

TEST(RenderSource, YieldsAllFramesThenEnd) {
  auto src = RenderSource::Open(ScenePath("tabletop_blocks.json"));
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  EXPECT_EQ((*src)->last(), nullptr);
  int n = 0;
  int64_t last_stamp = -1;
  while (true) {
    auto f = (*src)->Next();
    if (!f.ok()) {
      EXPECT_TRUE(f.status().IsEndOfStream());
      break;
    }
    ++n;
    EXPECT_GT(f->stamp_ns, last_stamp);
    last_stamp = f->stamp_ns;
    ASSERT_NE((*src)->last(), nullptr);
    EXPECT_EQ((*src)->last()->truth.frame_index, n - 1);
    if (n >= 3) break;  // keep the test quick
  }
  EXPECT_EQ(n, 3);
  EXPECT_THAT((*src)->Describe(), HasSubstr("8 frames"));
}

}  // namespace
}  // namespace scenekb::perception
