// Synthetic RGB-D renderer: tessellation, z-buffer rasterisation, shading,
// Kinect-like noise, and the geometric ground truth.
#include "scenekb/perception/sim/renderer.h"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <random>

namespace scenekb::perception {
namespace {

using Vec3f = Eigen::Vector3f;

constexpr float kNearClip = 0.02f;  // metres in front of the camera

enum class Texture { kNone, kWood, kChecker, kNoise };

Texture TextureByName(const std::string& n) {
  if (n == "wood") return Texture::kWood;
  if (n == "checker") return Texture::kChecker;
  if (n == "noise") return Texture::kNoise;
  return Texture::kNone;
}

struct Surface {
  Vec3f rgb = Vec3f(128, 128, 128);
  bool metal = false;
  bool dark = false;
  Texture texture = Texture::kNone;
  float texture_scale = 0.05f;
  bool support_top = false;
};

struct Tri {
  std::array<Vec3f, 3> p;  // world frame
  std::array<Vec3f, 3> n;  // world frame unit normals (per vertex)
  uint16_t label = 0;      // 0 = support/background, k = object k-1
  uint16_t surface = 0;
};

// Appends triangles given in a local frame, transformed by T.
struct MeshBuilder {
  std::vector<Tri>* out;
  uint16_t label;
  uint16_t surface;
  Eigen::Isometry3f T;

  void Add(const Vec3f& a, const Vec3f& b, const Vec3f& c, const Vec3f& na, const Vec3f& nb,
           const Vec3f& nc) {
    const Vec3f e = (b - a).cross(c - a);
    if (e.squaredNorm() < 1e-18f) return;  // degenerate (poles of revolutions)
    Tri t;
    t.p = {T * a, T * b, T * c};
    const Eigen::Matrix3f R = T.linear();
    t.n = {(R * na).normalized(), (R * nb).normalized(), (R * nc).normalized()};
    t.label = label;
    t.surface = surface;
    out->push_back(t);
  }
  void Flat(const Vec3f& a, const Vec3f& b, const Vec3f& c) {
    const Vec3f e = (b - a).cross(c - a);
    if (e.squaredNorm() < 1e-18f) return;
    const Vec3f n = e.normalized();
    Add(a, b, c, n, n, n);
  }
  void Quad(const Vec3f& a, const Vec3f& b, const Vec3f& c, const Vec3f& d) {
    Flat(a, b, c);
    Flat(a, c, d);
  }
};

void AddBox(MeshBuilder& m, const Vec3f& lo, const Vec3f& hi) {
  const Vec3f p[8] = {{lo.x(), lo.y(), lo.z()}, {hi.x(), lo.y(), lo.z()}, {hi.x(), hi.y(), lo.z()},
                      {lo.x(), hi.y(), lo.z()}, {lo.x(), lo.y(), hi.z()}, {hi.x(), lo.y(), hi.z()},
                      {hi.x(), hi.y(), hi.z()}, {lo.x(), hi.y(), hi.z()}};
  m.Quad(p[0], p[3], p[2], p[1]);  // bottom (normal -z)
  m.Quad(p[4], p[5], p[6], p[7]);  // top
  m.Quad(p[0], p[1], p[5], p[4]);  // -y
  m.Quad(p[1], p[2], p[6], p[5]);  // +x
  m.Quad(p[2], p[3], p[7], p[6]);  // +y
  m.Quad(p[3], p[0], p[4], p[7]);  // -x
}

// Surface of revolution about the local z axis. profile: (r, z) points from
// bottom to top; smooth normals from the profile's tangent. Flat caps are
// added where the first/last radius is non-zero.
void AddRevolution(MeshBuilder& m, const std::vector<Eigen::Vector2f>& profile, int segments,
                   bool caps) {
  const size_t n = profile.size();
  std::vector<Eigen::Vector2f> nrm(n);  // (n_r, n_z)
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector2f a = profile[i == 0 ? 0 : i - 1];
    const Eigen::Vector2f b = profile[i + 1 < n ? i + 1 : n - 1];
    const Eigen::Vector2f t = b - a;  // (dr, dz)
    Eigen::Vector2f q(t.y(), -t.x());
    nrm[i] = q.norm() > 1e-9f ? q.normalized() : Eigen::Vector2f(1, 0);
  }
  std::vector<float> cs(segments + 1), sn(segments + 1);
  for (int s = 0; s <= segments; ++s) {
    const float a = 2.0f * static_cast<float>(M_PI) * s / segments;
    cs[s] = std::cos(a);
    sn[s] = std::sin(a);
  }
  auto P = [&](size_t i, int s) {
    return Vec3f(profile[i].x() * cs[s], profile[i].x() * sn[s], profile[i].y());
  };
  auto N = [&](size_t i, int s) {
    return Vec3f(nrm[i].x() * cs[s], nrm[i].x() * sn[s], nrm[i].y());
  };
  for (size_t i = 0; i + 1 < n; ++i) {
    for (int s = 0; s < segments; ++s) {
      m.Add(P(i, s), P(i, s + 1), P(i + 1, s + 1), N(i, s), N(i, s + 1), N(i + 1, s + 1));
      m.Add(P(i, s), P(i + 1, s + 1), P(i + 1, s), N(i, s), N(i + 1, s + 1), N(i + 1, s));
    }
  }
  if (!caps) return;
  for (const size_t i : {size_t{0}, n - 1}) {
    if (profile[i].x() <= 0) continue;
    const Vec3f c(0, 0, profile[i].y());
    const Vec3f nz(0, 0, i == 0 ? -1.0f : 1.0f);
    for (int s = 0; s < segments; ++s) m.Add(c, P(i, s), P(i, s + 1), nz, nz, nz);
  }
}

void AddCylinder(MeshBuilder& m, float r, float z0, float z1, int segments) {
  AddRevolution(m, {{r, z0}, {r, z1}}, segments, true);
}

void AddSphere(MeshBuilder& m, float r, float z_bottom, int rings, int segments) {
  std::vector<Eigen::Vector2f> prof;
  for (int i = 0; i <= rings; ++i) {
    const float th = static_cast<float>(M_PI) * i / rings;
    prof.emplace_back(r * std::sin(th), z_bottom + r * (1 - std::cos(th)));
  }
  AddRevolution(m, prof, segments, false);
}

// Bowling pin profile (USBC pin, normalised: t = z/H, r / r_max), densified
// with Catmull-Rom.
void AddPin(MeshBuilder& m, float diameter, float height, int segments) {
  static const float kProfile[][2] = {
      {0.0f, 0.426f},   {0.05f, 0.593f},  {0.15f, 0.82f},  {0.225f, 0.946f},
      {0.30f, 1.0f},    {0.392f, 0.946f}, {0.483f, 0.80f}, {0.575f, 0.59f},
      {0.667f, 0.377f}, {0.725f, 0.39f},  {0.783f, 0.46f}, {0.833f, 0.52f},
      {0.90f, 0.534f},  {0.95f, 0.46f},   {0.983f, 0.29f}, {1.0f, 0.0f}};
  const int k = static_cast<int>(std::size(kProfile));
  const float R = diameter / 2;
  std::vector<Eigen::Vector2f> prof;
  auto at = [&](int i) {
    i = std::clamp(i, 0, k - 1);
    return Eigen::Vector2f(kProfile[i][1] * R, kProfile[i][0] * height);
  };
  const int sub = 3;
  for (int i = 0; i + 1 < k; ++i) {
    for (int s = 0; s < sub; ++s) {
      const float t = static_cast<float>(s) / sub;
      const Eigen::Vector2f p0 = at(i - 1), p1 = at(i), p2 = at(i + 1), p3 = at(i + 2);
      const float t2 = t * t, t3 = t2 * t;
      Eigen::Vector2f p = 0.5f * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t2 +
                                  (-p0 + 3 * p1 - 3 * p2 + p3) * t3);
      p.x() = std::max(0.0f, p.x());
      prof.push_back(p);
    }
  }
  prof.push_back(at(k - 1));
  AddRevolution(m, prof, segments, true);
}

// Toy car in its local frame: x length L, y width W, z height H, bottom at 0.
void AddCar(MeshBuilder& body, MeshBuilder& wheels, const Eigen::Vector3f& size) {
  const float L = size.x(), W = size.y(), H = size.z();
  const float rw = 0.28f * H, ww = 0.18f * W;
  const float body_half_w = W / 2 - 0.3f * ww;
  AddBox(body, {-L / 2, -body_half_w, 0.6f * rw}, {L / 2, body_half_w, 0.6f * H});
  AddBox(body, {-0.35f * L, -0.8f * body_half_w, 0.6f * H}, {0.2f * L, 0.8f * body_half_w, H});
  const Eigen::Isometry3f base = wheels.T;
  for (const float x : {-0.3f * L, 0.3f * L}) {
    for (const float side : {-1.0f, 1.0f}) {
      // Cylinder along z, turned so its axis is the car's y axis.
      Eigen::Isometry3f part = Eigen::Isometry3f::Identity();
      part.translate(Vec3f(x, side * (W / 2 - ww / 2), rw));
      part.rotate(Eigen::AngleAxisf(static_cast<float>(M_PI) / 2, Vec3f::UnitX()));
      wheels.T = base * part;
      AddCylinder(wheels, rw, -ww / 2, ww / 2, 24);
    }
  }
  wheels.T = base;
}

// Axis-aligned box of an object in the support (= world) frame.
Box3 ObjectBox(const ObjectDesc& o) {
  double sx = o.size.x(), sy = o.size.y();
  if (o.kind == PrimitiveKind::kBox || o.kind == PrimitiveKind::kCar) {
    const double c = std::abs(std::cos(o.yaw_rad)), s = std::abs(std::sin(o.yaw_rad));
    // Snap tiny trig residue so an unrotated box keeps its exact size.
    const double cx = c > 1 - 1e-12 ? 1 : c, sx_ = s < 1e-12 ? 0 : s;
    sx = cx * o.size.x() + sx_ * o.size.y();
    sy = sx_ * o.size.x() + cx * o.size.y();
  }
  Box3 b;
  b.size = {sx, sy, o.size.z()};
  b.center = {o.position.x(), o.position.y(), o.position.z() + o.size.z() / 2};
  return b;
}

// 64-bit mixing (splitmix64) and a small fast generator for the noise.
uint64_t Mix(uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

class FastRng {
 public:
  explicit FastRng(uint64_t seed) : s_(Mix(seed) | 1), table_(Table().data()) {}
  uint64_t Next() {  // xorshift64*
    s_ ^= s_ >> 12;
    s_ ^= s_ << 25;
    s_ ^= s_ >> 27;
    return s_ * 0x2545F4914F6CDD1DULL;
  }
  float Uniform() { return static_cast<float>(Next() >> 40) * (1.0f / 16777216.0f); }
  float Gauss() { return table_[Next() >> 48]; }

 private:
  // 65536 N(0,1) quantiles: exact distribution shape, one lookup per sample.
  static const std::vector<float>& Table() {
    static const std::vector<float> table = [] {
      std::vector<float> t(65536);
      for (size_t i = 0; i < t.size(); ++i) {
        const double p = (i + 0.5) / t.size();
        // Inverse normal CDF by Newton on erfc (a few iterations suffice).
        double x = 0;
        for (int it = 0; it < 60; ++it) {
          const double cdf = 0.5 * std::erfc(-x / std::sqrt(2.0));
          const double pdf = std::exp(-0.5 * x * x) / std::sqrt(2 * M_PI);
          const double step = (cdf - p) / std::max(pdf, 1e-300);
          x -= std::clamp(step, -1.0, 1.0);
          if (std::abs(step) < 1e-12) break;
        }
        t[i] = static_cast<float>(x);
      }
      return t;
    }();
    return table;
  }
  uint64_t s_;
  const float* table_;
};

float Hash2(int x, int y, uint64_t salt) {
  const uint64_t h = Mix((static_cast<uint64_t>(static_cast<uint32_t>(x)) << 32) ^
                         static_cast<uint32_t>(y) ^ salt);
  return static_cast<float>(h >> 40) * (1.0f / 16777216.0f);
}

// Bilinear value noise in [0, 1].
float ValueNoise(float x, float y, uint64_t salt) {
  const float fx = std::floor(x), fy = std::floor(y);
  const int ix = static_cast<int>(fx), iy = static_cast<int>(fy);
  float tx = x - fx, ty = y - fy;
  tx = tx * tx * (3 - 2 * tx);
  ty = ty * ty * (3 - 2 * ty);
  const float a = Hash2(ix, iy, salt), b = Hash2(ix + 1, iy, salt), c = Hash2(ix, iy + 1, salt),
              d = Hash2(ix + 1, iy + 1, salt);
  return (a * (1 - tx) + b * tx) * (1 - ty) + (c * (1 - tx) + d * tx) * ty;
}

float TextureFactor(const Surface& s, const Vec3f& p) {
  const float k = s.texture_scale;
  if (s.texture == Texture::kWood) {
    // Grain along y: stripes across x, gently bent, with some fibre noise.
    const float w = p.x() / k +
                    0.15f * std::sin(2.0f * static_cast<float>(M_PI) * p.y() / (8 * k)) +
                    0.5f * ValueNoise(p.x() / (2 * k), p.y() / (10 * k), 11);
    const float stripe = 0.5f + 0.5f * std::sin(2.0f * static_cast<float>(M_PI) * w);
    return 0.9f + 0.07f * stripe + 0.03f * ValueNoise(p.x() / (0.1f * k), p.y() / (2 * k), 13);
  }
  if (s.texture == Texture::kChecker) {
    const int c = static_cast<int>(std::floor(p.x() / k)) + static_cast<int>(std::floor(p.y() / k));
    return (c & 1) ? 0.72f : 1.0f;
  }
  if (s.texture == Texture::kNoise) {
    return 0.8f + 0.2f * (0.6f * ValueNoise(p.x() / k, p.y() / k, 23) +
                          0.4f * ValueNoise(p.x() / (0.2f * k), p.y() / (0.2f * k), 29));
  }
  return 1.0f;
}

double RectOverlap1(double a0, double a1, double b0, double b1) {
  return std::min(a1, b1) - std::max(a0, b0);
}

// Area of `a` covered by the union of `rects` (each clipped to a): exact by
// coordinate compression (few rectangles).
double CoveredArea(const Box3& a, const std::vector<Box3>& rects) {
  std::vector<double> xs = {a.min().x(), a.max().x()}, ys = {a.min().y(), a.max().y()};
  std::vector<std::array<double, 4>> clipped;
  for (const Box3& r : rects) {
    const double x0 = std::max(a.min().x(), r.min().x()), x1 = std::min(a.max().x(), r.max().x());
    const double y0 = std::max(a.min().y(), r.min().y()), y1 = std::min(a.max().y(), r.max().y());
    if (x1 <= x0 || y1 <= y0) continue;
    clipped.push_back({x0, x1, y0, y1});
    xs.push_back(x0);
    xs.push_back(x1);
    ys.push_back(y0);
    ys.push_back(y1);
  }
  std::sort(xs.begin(), xs.end());
  std::sort(ys.begin(), ys.end());
  double area = 0;
  for (size_t i = 0; i + 1 < xs.size(); ++i) {
    for (size_t j = 0; j + 1 < ys.size(); ++j) {
      const double cx = (xs[i] + xs[i + 1]) / 2, cy = (ys[j] + ys[j + 1]) / 2;
      for (const auto& r : clipped) {
        if (cx > r[0] && cx < r[1] && cy > r[2] && cy < r[3]) {
          area += (xs[i + 1] - xs[i]) * (ys[j + 1] - ys[j]);
          break;
        }
      }
    }
  }
  return area;
}

}  // namespace

SceneRelations ComputeTruthRelations(const std::vector<std::pair<std::string, Box3>>& boxes,
                                     const RelationParams& params, bool ground_scenario) {
  SceneRelations r;
  r.support_predicate = ground_scenario ? "on_ground" : "on_table";
  const size_t n = boxes.size();
  auto on = [&](const Box3& a, const Box3& b) {
    const double ox = RectOverlap1(a.min().x(), a.max().x(), b.min().x(), b.max().x());
    const double oy = RectOverlap1(a.min().y(), a.max().y(), b.min().y(), b.max().y());
    return ox > params.tol_xy && oy > params.tol_xy &&
           std::abs(a.bottom() - b.top()) <= params.tol_z && a.center.z() > b.center.z();
  };
  std::vector<std::vector<bool>> on_m(n, std::vector<bool>(n, false));
  for (size_t i = 0; i < n; ++i) {
    for (size_t j = 0; j < n; ++j) {
      if (i != j && on(boxes[i].second, boxes[j].second)) {
        on_m[i][j] = true;
        r.on.emplace_back(boxes[i].first, boxes[j].first);
      }
    }
  }
  for (size_t i = 0; i < n; ++i) {
    bool on_something = false, something_on = false;
    for (size_t j = 0; j < n; ++j) {
      on_something = on_something || on_m[i][j];
      something_on = something_on || on_m[j][i];
    }
    if (!on_something) r.on_support.push_back(boxes[i].first);
    if (!something_on) r.clear.push_back(boxes[i].first);
    if (on_something) {
      std::vector<Box3> supports;
      for (size_t j = 0; j < n; ++j) {
        if (on_m[i][j]) supports.push_back(boxes[j].second);
      }
      const Box3& a = boxes[i].second;
      const double fp = a.size.x() * a.size.y();
      const double s = fp > 0 ? CoveredArea(a, supports) / fp : 0.0;
      const double rounded = std::round(std::clamp(s, 0.0, 1.0) * 100.0) / 100.0;
      r.stability[boxes[i].first] = rounded;
      if (rounded >= 0.5) r.stable.push_back(boxes[i].first);
    }
  }
  for (size_t i = 0; i < n; ++i) {
    for (size_t j = 0; j < n; ++j) {
      if (i == j || on_m[i][j] || on_m[j][i]) continue;
      const Box3& a = boxes[i].second;
      const Box3& b = boxes[j].second;
      bool near = true;
      for (int k = 0; k < 3; ++k) {
        near = near && std::abs(a.center[k] - b.center[k]) <
                           (a.size[k] + b.size[k]) / 2 + params.near_margin;
      }
      if (near) r.near.emplace_back(boxes[i].first, boxes[j].first);
    }
  }
  return r;
}

struct Renderer::Impl {
  SceneDescription scene;
  std::vector<Tri> tris;
  std::vector<Surface> surfaces;
  std::vector<ObjectTruth> objects;
  SceneRelations relations;

  void Build();
  RenderedFrame Render(int index) const;
};

void Renderer::Impl::Build() {
  const SupportDesc& sd = scene.support;
  const bool ground = sd.kind == "ground";
  // Surfaces 0..2: support top, support sides/legs, floor.
  Surface top;
  top.rgb = sd.rgb.cast<float>();
  top.texture = TextureByName(sd.texture);
  top.texture_scale = static_cast<float>(sd.texture_scale);
  top.metal = sd.material == "metal";
  top.support_top = true;
  Surface sides = top;
  sides.support_top = false;
  sides.rgb *= 0.8f;
  sides.texture = Texture::kNone;
  Surface floor;
  floor.rgb = sd.floor_rgb.cast<float>();
  floor.texture = Texture::kNoise;
  floor.texture_scale = 0.3f;
  surfaces = {top, sides, floor};

  const float ex = static_cast<float>(sd.extent.x()) / 2,
              ey = static_cast<float>(sd.extent.y()) / 2;
  MeshBuilder m{&tris, 0, 0, Eigen::Isometry3f::Identity()};
  if (ground) {
    m.Quad({-ex, -ey, 0}, {ex, -ey, 0}, {ex, ey, 0}, {-ex, ey, 0});
  } else {
    const float thick = 0.03f;
    m.Quad({-ex, -ey, 0}, {ex, -ey, 0}, {ex, ey, 0}, {-ex, ey, 0});
    MeshBuilder s{&tris, 0, 1, Eigen::Isometry3f::Identity()};
    // Slab sides (its top face is the quad above; no duplicate faces).
    s.Quad({-ex, -ey, -thick}, {ex, -ey, -thick}, {ex, -ey, 0}, {-ex, -ey, 0});
    s.Quad({ex, -ey, -thick}, {ex, ey, -thick}, {ex, ey, 0}, {ex, -ey, 0});
    s.Quad({ex, ey, -thick}, {-ex, ey, -thick}, {-ex, ey, 0}, {ex, ey, 0});
    s.Quad({-ex, ey, -thick}, {-ex, -ey, -thick}, {-ex, -ey, 0}, {-ex, ey, 0});
    s.Quad({-ex, -ey, -thick}, {-ex, ey, -thick}, {ex, ey, -thick}, {ex, -ey, -thick});
    if (sd.floor) {
      const float h = static_cast<float>(sd.height), leg = 0.04f;
      for (const float x : {-ex + 0.05f, ex - 0.05f - leg}) {
        for (const float y : {-ey + 0.05f, ey - 0.05f - leg}) {
          AddBox(s, {x, y, -h}, {x + leg, y + leg, -thick});
        }
      }
      MeshBuilder f{&tris, 0, 2, Eigen::Isometry3f::Identity()};
      const float fe = 6.0f;
      f.Quad({-fe, -fe, -h}, {fe, -fe, -h}, {fe, fe, -h}, {-fe, fe, -h});
    }
  }

  std::vector<std::pair<std::string, Box3>> boxes;
  for (size_t i = 0; i < scene.objects.size(); ++i) {
    const ObjectDesc& o = scene.objects[i];
    const uint16_t label = static_cast<uint16_t>(i + 1);
    Surface s;
    s.rgb = o.rgb.cast<float>();
    s.metal = o.material == "metal";
    s.dark = o.rgb.mean() < scene.noise.dark_threshold;
    surfaces.push_back(s);
    const uint16_t sid = static_cast<uint16_t>(surfaces.size() - 1);
    Eigen::Isometry3f T = Eigen::Isometry3f::Identity();
    T.translate(o.position.cast<float>());
    T.rotate(Eigen::AngleAxisf(static_cast<float>(o.yaw_rad), Vec3f::UnitZ()));
    MeshBuilder mb{&tris, label, sid, T};
    const Vec3f sz = o.size.cast<float>();
    switch (o.kind) {
      case PrimitiveKind::kBox:
        AddBox(mb, {-sz.x() / 2, -sz.y() / 2, 0}, {sz.x() / 2, sz.y() / 2, sz.z()});
        break;
      case PrimitiveKind::kCylinder:
        AddCylinder(mb, sz.x() / 2, 0, sz.z(), 64);
        break;
      case PrimitiveKind::kSphere:
        AddSphere(mb, sz.x() / 2, 0, 32, 64);
        break;
      case PrimitiveKind::kPin:
        AddPin(mb, sz.x(), sz.z(), 48);
        break;
      case PrimitiveKind::kCar: {
        Surface rubber;
        rubber.rgb = Vec3f(30, 30, 30);
        rubber.dark = 30 < scene.noise.dark_threshold;
        surfaces.push_back(rubber);
        MeshBuilder wheels{&tris, label, static_cast<uint16_t>(surfaces.size() - 1), T};
        AddCar(mb, wheels, sz);
        break;
      }
    }
    ObjectTruth t;
    t.id = o.id;
    t.label = label;
    t.kind = PrimitiveKindName(o.kind);
    t.type = o.type;
    t.shape = ShapeOfKind(o.kind);
    t.color = o.color_name;
    t.rgb = o.rgb;
    t.material = o.material;
    t.size = o.size;
    t.yaw_rad = o.yaw_rad;
    t.box = ObjectBox(o);
    t.position = t.box.center;
    objects.push_back(t);
    boxes.emplace_back(o.id, t.box);
  }
  relations = ComputeTruthRelations(boxes, scene.relations, ground);
}

RenderedFrame Renderer::Impl::Render(int index) const {
  const Intrinsics& K = scene.intrinsics;
  const int W = K.width, H = K.height;
  const Eigen::Isometry3d& world_T_camera = scene.trajectory[static_cast<size_t>(index)];
  const Eigen::Isometry3f camera_T_world = world_T_camera.inverse().cast<float>();
  const Vec3f cam_pos = world_T_camera.translation().cast<float>();
  const float fx = static_cast<float>(K.fx), fy = static_cast<float>(K.fy);
  const float cx = static_cast<float>(K.cx), cy = static_cast<float>(K.cy);

  const size_t npix = static_cast<size_t>(W) * H;
  std::vector<float> zbuf(npix, std::numeric_limits<float>::infinity());
  std::vector<int> tbuf(npix, -1);
  std::vector<float> b1buf(npix, 0), b2buf(npix, 0);

  // Rasterise every triangle (clipped at the near plane).
  struct CV {
    Vec3f p;   // camera frame
    Vec3f bc;  // barycentric weights w.r.t. the original triangle
  };
  for (size_t ti = 0; ti < tris.size(); ++ti) {
    const Tri& t = tris[ti];
    std::array<CV, 3> in;
    bool any_front = false, all_front = true;
    for (int k = 0; k < 3; ++k) {
      in[k].p = camera_T_world * t.p[k];
      in[k].bc = Vec3f::Zero();
      in[k].bc[k] = 1;
      any_front = any_front || in[k].p.z() > kNearClip;
      all_front = all_front && in[k].p.z() > kNearClip;
    }
    if (!any_front) continue;
    std::array<CV, 4> poly;
    int np = 0;
    if (all_front) {
      poly[0] = in[0];
      poly[1] = in[1];
      poly[2] = in[2];
      np = 3;
    } else {
      for (int k = 0; k < 3; ++k) {
        const CV& a = in[k];
        const CV& b = in[(k + 1) % 3];
        const bool ain = a.p.z() > kNearClip, bin = b.p.z() > kNearClip;
        if (ain) poly[np++] = a;
        if (ain != bin) {
          const float s = (kNearClip - a.p.z()) / (b.p.z() - a.p.z());
          poly[np++] = {a.p + s * (b.p - a.p), a.bc + s * (b.bc - a.bc)};
        }
      }
    }
    for (int f = 1; f + 1 < np; ++f) {
      const CV* v[3] = {&poly[0], &poly[f], &poly[f + 1]};
      double sx[3], sy[3], w[3];
      for (int k = 0; k < 3; ++k) {
        w[k] = 1.0 / v[k]->p.z();
        sx[k] = fx * v[k]->p.x() * w[k] + cx;
        sy[k] = fy * v[k]->p.y() * w[k] + cy;
      }
      const double area = (sx[1] - sx[0]) * (sy[2] - sy[0]) - (sx[2] - sx[0]) * (sy[1] - sy[0]);
      if (std::abs(area) < 1e-12) continue;
      const int u0 = std::max(0, static_cast<int>(std::ceil(std::min({sx[0], sx[1], sx[2]}))));
      const int u1 = std::min(W - 1, static_cast<int>(std::floor(std::max({sx[0], sx[1], sx[2]}))));
      const int v0 = std::max(0, static_cast<int>(std::ceil(std::min({sy[0], sy[1], sy[2]}))));
      const int v1 = std::min(H - 1, static_cast<int>(std::floor(std::max({sy[0], sy[1], sy[2]}))));
      if (u0 > u1 || v0 > v1) continue;
      const double inv_area = 1.0 / area;
      // Edge function of the edge opposite vertex k: l_k(u, v) = A u + B v + C.
      double A[3], B[3], C[3];
      for (int k = 0; k < 3; ++k) {
        const int i = (k + 1) % 3, j = (k + 2) % 3;
        A[k] = (sy[i] - sy[j]) * inv_area;
        B[k] = (sx[j] - sx[i]) * inv_area;
        C[k] = (sx[i] * sy[j] - sx[j] * sy[i]) * inv_area;
      }
      constexpr double kEps = -1e-9;
      for (int vv = v0; vv <= v1; ++vv) {
        for (int uu = u0; uu <= u1; ++uu) {
          const double l0 = A[0] * uu + B[0] * vv + C[0];
          if (l0 < kEps) continue;
          const double l1 = A[1] * uu + B[1] * vv + C[1];
          if (l1 < kEps) continue;
          const double l2 = 1.0 - l0 - l1;
          if (l2 < kEps) continue;
          const double invz = l0 * w[0] + l1 * w[1] + l2 * w[2];
          const float z = static_cast<float>(1.0 / invz);
          const size_t pi = static_cast<size_t>(vv) * W + uu;
          if (z >= zbuf[pi]) continue;
          zbuf[pi] = z;
          tbuf[pi] = static_cast<int>(ti);
          const double q0 = l0 * w[0] / invz, q1 = l1 * w[1] / invz, q2 = l2 * w[2] / invz;
          const Vec3f bc = static_cast<float>(q0) * v[0]->bc + static_cast<float>(q1) * v[1]->bc +
                           static_cast<float>(q2) * v[2]->bc;
          b1buf[pi] = bc[1];
          b2buf[pi] = bc[2];
        }
      }
    }
  }

  RenderedFrame out;
  Frame& frame = out.frame;
  frame.intrinsics = K;
  frame.world_T_camera = world_T_camera;
  frame.has_pose = true;
  frame.stamp_ns = std::llround(index * 1e6 / scene.fps) * 1000;  // whole µs (TUM text precision)
  frame.name = fmt::format("{}#{}", scene.name, index);
  frame.color.create(H, W, CV_8UC3);
  frame.depth.create(H, W, CV_32FC1);
  out.exact_depth.create(H, W, CV_32FC1);
  out.object_ids.create(H, W, CV_16UC1);

  const NoiseDesc& nz = scene.noise;
  const bool noisy = nz.enabled;
  FastRng rng(Mix(nz.seed * 0x100000001B3ULL + 0x51ED27ULL) ^
              Mix(static_cast<uint64_t>(index) + 1));
  const float gain =
      noisy ? 1.0f + static_cast<float>(nz.illumination) * (2 * rng.Uniform() - 1) : 1.0f;
  const Vec3f L = scene.light.direction.cast<float>().normalized();
  const float ambient = static_cast<float>(scene.light.ambient),
              diffuse = static_cast<float>(scene.light.diffuse);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::vector<float> cos_view(npix, 1.0f);
  std::vector<uint8_t> specular(npix, 0);
  int support_pixels = 0;

  for (int vv = 0; vv < H; ++vv) {
    cv::Vec3b* crow = frame.color.ptr<cv::Vec3b>(vv);
    float* erow = out.exact_depth.ptr<float>(vv);
    uint16_t* lrow = out.object_ids.ptr<uint16_t>(vv);
    for (int uu = 0; uu < W; ++uu) {
      const size_t pi = static_cast<size_t>(vv) * W + uu;
      const int ti = tbuf[pi];
      Vec3f rgb;
      if (ti < 0) {
        erow[uu] = nan;
        lrow[uu] = 0;
        // Dim backdrop (no depth): a soft vertical gradient.
        const float g = 70.0f + 25.0f * static_cast<float>(vv) / H;
        rgb = Vec3f(g, g, g + 5) * gain;
      } else {
        const Tri& t = tris[static_cast<size_t>(ti)];
        const Surface& s = surfaces[t.surface];
        erow[uu] = zbuf[pi];
        lrow[uu] = t.label;
        if (s.support_top) ++support_pixels;
        const float b1 = b1buf[pi], b2 = b2buf[pi], b0 = 1 - b1 - b2;
        const Vec3f pw = b0 * t.p[0] + b1 * t.p[1] + b2 * t.p[2];
        Vec3f n = (b0 * t.n[0] + b1 * t.n[1] + b2 * t.n[2]).normalized();
        const Vec3f view = (cam_pos - pw).normalized();
        float nv = n.dot(view);
        if (nv < 0) {
          n = -n;
          nv = -nv;
        }
        cos_view[pi] = nv;
        const float lambert = std::max(0.0f, n.dot(L));
        const float tex = s.texture == Texture::kNone ? 1.0f : TextureFactor(s, pw);
        rgb = s.rgb * (tex * (ambient + diffuse * lambert) * gain);
        if (s.metal) {
          const Vec3f h = (L + view).normalized();
          const float spec = std::pow(std::max(0.0f, n.dot(h)), 40.0f);
          rgb += Vec3f::Constant(200.0f * spec * gain);
          specular[pi] = nv > 0.97f ? 1 : 0;
        }
      }
      if (noisy && nz.color_sigma > 0) {
        const float cs = static_cast<float>(nz.color_sigma);
        rgb += Vec3f(rng.Gauss(), rng.Gauss(), rng.Gauss()) * cs;
      }
      crow[uu] = cv::Vec3b(cv::saturate_cast<uint8_t>(rgb.z()), cv::saturate_cast<uint8_t>(rgb.y()),
                           cv::saturate_cast<uint8_t>(rgb.x()));
    }
  }

  // Depth: exact, or through the sensor model.
  for (int vv = 0; vv < H; ++vv) {
    const float* erow = out.exact_depth.ptr<float>(vv);
    float* drow = frame.depth.ptr<float>(vv);
    for (int uu = 0; uu < W; ++uu) {
      const float z = erow[uu];
      if (!noisy || !std::isfinite(z)) {
        drow[uu] = z;
        continue;
      }
      const size_t pi = static_cast<size_t>(vv) * W + uu;
      const float u_rand = rng.Uniform();
      const float g = rng.Gauss();
      if (z < nz.min_range || z > nz.max_range || cos_view[pi] < nz.grazing_cos) {
        drow[uu] = nan;
        continue;
      }
      const Surface& s = surfaces[tris[static_cast<size_t>(tbuf[pi])].surface];
      // Silhouette edges: a 4-neighbour much farther/nearer, or empty.
      bool edge = false;
      const int du[4] = {1, -1, 0, 0}, dv[4] = {0, 0, 1, -1};
      for (int k = 0; k < 4 && !edge; ++k) {
        const int x = uu + du[k], y = vv + dv[k];
        if (x < 0 || y < 0 || x >= W || y >= H) continue;
        const float zn = out.exact_depth.at<float>(y, x);
        edge = !std::isfinite(zn) || std::abs(zn - z) > nz.edge_jump;
      }
      if ((edge && u_rand < nz.edge_dropout) || (s.dark && u_rand < nz.dark_dropout) ||
          (specular[pi] && u_rand < nz.specular_dropout)) {
        drow[uu] = nan;
        continue;
      }
      const double dz = z - nz.sigma_z0;
      const double sigma = nz.sigma_a + nz.sigma_b * dz * dz;
      double zn = z + sigma * g;
      if (nz.quantization > 0) zn = std::round(zn / nz.quantization) * nz.quantization;
      drow[uu] = zn > 0 ? static_cast<float>(zn) : nan;
    }
  }

  // Truth for this frame.
  FrameTruth& truth = out.truth;
  truth.frame_index = index;
  truth.world_T_camera = world_T_camera;
  truth.objects = objects;
  truth.relations = relations;
  std::vector<int> visible(objects.size() + 1, 0), valid(objects.size() + 1, 0);
  for (int vv = 0; vv < H; ++vv) {
    const uint16_t* lrow = out.object_ids.ptr<uint16_t>(vv);
    const float* drow = frame.depth.ptr<float>(vv);
    for (int uu = 0; uu < W; ++uu) {
      const uint16_t l = lrow[uu];
      if (l == 0) continue;
      ++visible[l];
      if (std::isfinite(drow[uu])) ++valid[l];
    }
  }
  for (auto& o : truth.objects) {
    o.visible_pixels = visible[o.label];
    o.valid_depth_pixels = valid[o.label];
  }
  SupportPlane& sp = truth.support;
  const Eigen::Matrix3d R = world_T_camera.linear();
  sp.normal_camera = R.transpose() * Eigen::Vector3d::UnitZ();
  sp.d_camera = world_T_camera.translation().z();
  sp.support_T_camera = world_T_camera;  // world frame = support frame
  sp.inliers = static_cast<size_t>(support_pixels);
  return out;
}

Result<std::unique_ptr<Renderer>> Renderer::Create(SceneDescription scene) {
  if (scene.trajectory.empty()) {
    return Status::InvalidArgument(
        fmt::format("{}: the camera trajectory has no frames", scene.source_path));
  }
  if (scene.intrinsics.width < 1 || scene.intrinsics.height < 1) {
    return Status::InvalidArgument(fmt::format("{}: zero-size image", scene.source_path));
  }
  if (scene.objects.size() > 65534) {
    return Status::InvalidArgument(
        fmt::format("{}: too many objects for 16-bit ids", scene.source_path));
  }
  auto impl = std::make_unique<Impl>();
  impl->scene = std::move(scene);
  impl->Build();
  return std::unique_ptr<Renderer>(new Renderer(std::move(impl)));
}

Renderer::Renderer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Renderer::~Renderer() = default;

int Renderer::frame_count() const { return static_cast<int>(impl_->scene.trajectory.size()); }
const SceneDescription& Renderer::scene() const { return impl_->scene; }
const std::vector<ObjectTruth>& Renderer::objects() const { return impl_->objects; }
const SceneRelations& Renderer::relations() const { return impl_->relations; }

RenderedFrame Renderer::Render(int frame_index) const {
  return impl_->Render(std::clamp(frame_index, 0, frame_count() - 1));
}

Result<std::unique_ptr<RenderSource>> RenderSource::Open(const std::string& scene_path) {
  auto scene = LoadScene(scene_path);
  if (!scene.ok()) return scene.status();
  auto r = Renderer::Create(std::move(scene).value());
  if (!r.ok()) return r.status();
  return std::make_unique<RenderSource>(std::move(r).value());
}

RenderSource::RenderSource(std::unique_ptr<Renderer> renderer) : renderer_(std::move(renderer)) {}

Result<Frame> RenderSource::Next() {
  if (next_ >= renderer_->frame_count()) return Status::EndOfStream();
  last_ = renderer_->Render(next_++);
  return last_->frame;
}

std::optional<size_t> RenderSource::size() const {
  return static_cast<size_t>(renderer_->frame_count());
}

std::string RenderSource::Describe() const {
  const auto& s = renderer_->scene();
  return fmt::format("render:{} ({} frames, {} objects, noise {})", s.source_path,
                     renderer_->frame_count(), s.objects.size(), s.noise.enabled ? "on" : "off");
}

}  // namespace scenekb::perception
