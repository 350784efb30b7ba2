// Scene description JSON parsing and validation (schema in
// scene_description.h). nlohmann_json stays in this file.
#include "scenekb/perception/sim/scene_description.h"

#include <fmt/format.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <sstream>

namespace scenekb::perception {
namespace {

using json = nlohmann::json;
constexpr double kDeg = M_PI / 180.0;

struct NamedColor {
  const char* name;
  double r, g, b;
};
constexpr NamedColor kColors[] = {
    {"red", 200, 30, 30},     {"green", 40, 160, 60},  {"blue", 40, 70, 200},
    {"yellow", 230, 210, 40}, {"pink", 240, 120, 180}, {"purple", 130, 50, 160},
    {"orange", 245, 140, 30}, {"brown", 120, 75, 35},  {"beige", 225, 205, 160},
    {"white", 235, 235, 235}, {"black", 30, 30, 30},   {"grey", 128, 128, 128},
};
const std::set<std::string> kMaterials = {"plastic",   "wood",   "paper", "metal",
                                          "cardboard", "fabric", "none"};

// Parsing context: every error names the file and the JSON path.
struct Ctx {
  std::string origin;
  Status Bad(const std::string& where, const std::string& what) const {
    return Status::InvalidArgument(fmt::format("{}: {}: {}", origin, where, what));
  }
};

Status GetNumber(const Ctx& c, const json& j, const std::string& key, const std::string& where,
                 double* out) {
  if (!j.contains(key)) return Status::Ok();
  const json& v = j[key];
  if (!v.is_number()) return c.Bad(where + "." + key, "expected a number");
  *out = v.get<double>();
  if (!std::isfinite(*out)) return c.Bad(where + "." + key, "not finite");
  return Status::Ok();
}

Status GetBool(const Ctx& c, const json& j, const std::string& key, const std::string& where,
               bool* out) {
  if (!j.contains(key)) return Status::Ok();
  if (!j[key].is_boolean()) return c.Bad(where + "." + key, "expected true or false");
  *out = j[key].get<bool>();
  return Status::Ok();
}

Status GetString(const Ctx& c, const json& j, const std::string& key, const std::string& where,
                 std::string* out) {
  if (!j.contains(key)) return Status::Ok();
  if (!j[key].is_string()) return c.Bad(where + "." + key, "expected a string");
  *out = j[key].get<std::string>();
  return Status::Ok();
}

// An array of numbers with a length in [min_n, max_n].
Status GetArray(const Ctx& c, const json& v, const std::string& where, size_t min_n, size_t max_n,
                std::vector<double>* out) {
  if (!v.is_array() || v.size() < min_n || v.size() > max_n) {
    return c.Bad(where, min_n == max_n
                            ? fmt::format("expected an array of {} numbers", min_n)
                            : fmt::format("expected an array of {}-{} numbers", min_n, max_n));
  }
  out->clear();
  for (const auto& e : v) {
    if (!e.is_number()) return c.Bad(where, "array elements must be numbers");
    out->push_back(e.get<double>());
    if (!std::isfinite(out->back())) return c.Bad(where, "not finite");
  }
  return Status::Ok();
}

Status GetVec3(const Ctx& c, const json& j, const std::string& key, const std::string& where,
               Eigen::Vector3d* out) {
  if (!j.contains(key)) return Status::Ok();
  std::vector<double> a;
  if (Status s = GetArray(c, j[key], where + "." + key, 3, 3, &a); !s.ok()) return s;
  *out = {a[0], a[1], a[2]};
  return Status::Ok();
}

Status GetColor(const Ctx& c, const json& j, const std::string& key, const std::string& where,
                std::string* name, Eigen::Vector3d* rgb) {
  if (!j.contains(key)) return Status::Ok();
  const json& v = j[key];
  if (v.is_string()) {
    const std::string n = v.get<std::string>();
    if (!ColorByName(n, rgb)) {
      return c.Bad(where + "." + key,
                   fmt::format("unknown color '{}' (use a CONVENTIONS.md name or [r, g, b])", n));
    }
    *name = n;
    return Status::Ok();
  }
  std::vector<double> a;
  if (Status s = GetArray(c, v, where + "." + key, 3, 3, &a); !s.ok()) return s;
  for (double x : a) {
    if (x < 0 || x > 255) return c.Bad(where + "." + key, "rgb components must be in [0, 255]");
  }
  *rgb = {a[0], a[1], a[2]};
  *name = NearestColorName(*rgb);
  return Status::Ok();
}

#define SCENEKB_TRY(expr)               \
  do {                                  \
    if (Status _s = (expr); !_s.ok()) { \
      return _s;                        \
    }                                   \
  } while (0)

Status ParsePose(const Ctx& c, const json& p, const std::string& where, Eigen::Isometry3d* out) {
  if (!p.is_object()) return c.Bad(where, "expected a pose object");
  if (p.contains("position")) {
    Eigen::Vector3d pos = Eigen::Vector3d::Zero(), target = Eigen::Vector3d::Zero();
    SCENEKB_TRY(GetVec3(c, p, "position", where, &pos));
    if (!p.contains("look_at")) return c.Bad(where, "a pose with \"position\" needs \"look_at\"");
    SCENEKB_TRY(GetVec3(c, p, "look_at", where, &target));
    if ((target - pos).norm() < 1e-6) return c.Bad(where, "look_at equals position");
    const Eigen::Vector3d dir = (target - pos).normalized();
    if (std::abs(dir.z()) > 0.9999)
      return c.Bad(where, "camera looks straight up/down; tilt it slightly");
    *out = LookAt(pos, target);
    return Status::Ok();
  }
  if (p.contains("t") && p.contains("q")) {
    Eigen::Vector3d t;
    SCENEKB_TRY(GetVec3(c, p, "t", where, &t));
    std::vector<double> q;
    SCENEKB_TRY(GetArray(c, p["q"], where + ".q", 4, 4, &q));
    Eigen::Quaterniond quat(q[3], q[0], q[1], q[2]);
    if (quat.norm() < 1e-6) return c.Bad(where + ".q", "zero quaternion");
    out->setIdentity();
    out->linear() = quat.normalized().toRotationMatrix();
    out->translation() = t;
    return Status::Ok();
  }
  return c.Bad(where, "expected {\"position\", \"look_at\"} or {\"t\", \"q\"}");
}

Status ParseCamera(const Ctx& c, const json& cam, SceneDescription* s) {
  const std::string w = "camera";
  if (!cam.is_object()) return c.Bad(w, "expected an object");
  Intrinsics& k = s->intrinsics;
  double width = k.width, height = k.height;
  SCENEKB_TRY(GetNumber(c, cam, "width", w, &width));
  SCENEKB_TRY(GetNumber(c, cam, "height", w, &height));
  if (width < 8 || height < 8 || width > 8192 || height > 8192 || width != std::floor(width) ||
      height != std::floor(height)) {
    return c.Bad(w, "width/height must be integers in [8, 8192]");
  }
  k.width = static_cast<int>(width);
  k.height = static_cast<int>(height);
  // Defaults scale with the resolution (525 at VGA).
  k.fx = k.fy = 525.0 * k.width / 640.0;
  k.cx = (k.width - 1) / 2.0;
  k.cy = (k.height - 1) / 2.0;
  SCENEKB_TRY(GetNumber(c, cam, "fx", w, &k.fx));
  SCENEKB_TRY(GetNumber(c, cam, "fy", w, &k.fy));
  SCENEKB_TRY(GetNumber(c, cam, "cx", w, &k.cx));
  SCENEKB_TRY(GetNumber(c, cam, "cy", w, &k.cy));
  if (!(k.fx > 0 && k.fy > 0)) return c.Bad(w, "fx and fy must be positive");
  SCENEKB_TRY(GetNumber(c, cam, "fps", w, &s->fps));
  if (!(s->fps > 0)) return c.Bad(w + ".fps", "must be positive");

  if (!cam.contains("trajectory")) return Status::Ok();
  const json& t = cam["trajectory"];
  const std::string wt = w + ".trajectory";
  if (!t.is_object()) return c.Bad(wt, "expected an object");
  std::string type = "static";
  SCENEKB_TRY(GetString(c, t, "type", wt, &type));
  s->trajectory.clear();
  if (type == "static") {
    Eigen::Isometry3d pose;
    SCENEKB_TRY(ParsePose(c, t, wt, &pose));
    double frames = 1;
    SCENEKB_TRY(GetNumber(c, t, "frames", wt, &frames));
    if (frames < 1 || frames > 100000) return c.Bad(wt + ".frames", "must be in [1, 100000]");
    s->trajectory.assign(static_cast<size_t>(frames), pose);
  } else if (type == "arc") {
    Eigen::Vector3d center = Eigen::Vector3d::Zero();
    double radius = 0.9, height_above = 0.6, from = -20, to = 20, frames = 10;
    SCENEKB_TRY(GetVec3(c, t, "center", wt, &center));
    SCENEKB_TRY(GetNumber(c, t, "radius", wt, &radius));
    SCENEKB_TRY(GetNumber(c, t, "height", wt, &height_above));
    SCENEKB_TRY(GetNumber(c, t, "from_deg", wt, &from));
    SCENEKB_TRY(GetNumber(c, t, "to_deg", wt, &to));
    SCENEKB_TRY(GetNumber(c, t, "frames", wt, &frames));
    if (!(radius > 0.05)) return c.Bad(wt + ".radius", "must be > 0.05 m");
    if (frames < 1 || frames > 100000) return c.Bad(wt + ".frames", "must be in [1, 100000]");
    const int n = static_cast<int>(frames);
    for (int i = 0; i < n; ++i) {
      const double a = (n == 1 ? from : from + (to - from) * i / (n - 1)) * kDeg;
      const Eigen::Vector3d pos =
          center + Eigen::Vector3d(radius * std::sin(a), -radius * std::cos(a), height_above);
      s->trajectory.push_back(LookAt(pos, center));
    }
  } else if (type == "line") {
    // The robot driving past: positions evenly from "from" to "to", looking at
    // "look_at" (or along the motion when absent, level with the camera).
    Eigen::Vector3d from = Eigen::Vector3d::Zero(), to = Eigen::Vector3d::Zero(), target;
    double frames = 10;
    if (!t.contains("from") || !t.contains("to"))
      return c.Bad(wt, "a line needs \"from\" and \"to\"");
    SCENEKB_TRY(GetVec3(c, t, "from", wt, &from));
    SCENEKB_TRY(GetVec3(c, t, "to", wt, &to));
    SCENEKB_TRY(GetNumber(c, t, "frames", wt, &frames));
    if (frames < 1 || frames > 100000) return c.Bad(wt + ".frames", "must be in [1, 100000]");
    const bool has_target = t.contains("look_at");
    if (has_target) SCENEKB_TRY(GetVec3(c, t, "look_at", wt, &target));
    if (!has_target && (to - from).head<2>().norm() < 1e-6) {
      return c.Bad(wt, "a line without \"look_at\" must move horizontally");
    }
    const int n = static_cast<int>(frames);
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector3d pos =
          n == 1 ? from : from + (to - from) * (static_cast<double>(i) / (n - 1));
      const Eigen::Vector3d look =
          has_target ? target : pos + Eigen::Vector3d((to - from).x(), (to - from).y(), 0);
      if ((look - pos).norm() < 1e-6) return c.Bad(wt, "look_at lies on the line");
      s->trajectory.push_back(LookAt(pos, look));
    }
  } else if (type == "poses") {
    if (!t.contains("poses") || !t["poses"].is_array() || t["poses"].empty()) {
      return c.Bad(wt + ".poses", "expected a non-empty array of poses");
    }
    for (size_t i = 0; i < t["poses"].size(); ++i) {
      Eigen::Isometry3d pose;
      SCENEKB_TRY(ParsePose(c, t["poses"][i], fmt::format("{}.poses[{}]", wt, i), &pose));
      s->trajectory.push_back(pose);
    }
  } else {
    return c.Bad(wt + ".type",
                 fmt::format("unknown trajectory type '{}' (static, arc, line, poses)", type));
  }
  return Status::Ok();
}

Status ParseSupport(const Ctx& c, const json& j, SceneDescription* s) {
  const std::string w = "support";
  if (!j.is_object()) return c.Bad(w, "expected an object");
  SupportDesc& sd = s->support;
  SCENEKB_TRY(GetString(c, j, "kind", w, &sd.kind));
  if (sd.kind != "table" && sd.kind != "ground")
    return c.Bad(w + ".kind", "must be \"table\" or \"ground\"");
  if (sd.kind == "ground") {
    // Ground defaults: a large grey floor patch.
    sd.extent = {4.0, 4.0};
    sd.color_name = "grey";
    sd.rgb = {128, 128, 128};
    sd.material = "none";
    sd.texture = "noise";
    sd.texture_scale = 0.2;
  }
  SCENEKB_TRY(GetNumber(c, j, "height", w, &sd.height));
  if (j.contains("extent")) {
    std::vector<double> a;
    SCENEKB_TRY(GetArray(c, j["extent"], w + ".extent", 2, 2, &a));
    if (!(a[0] > 0 && a[1] > 0)) return c.Bad(w + ".extent", "must be positive");
    sd.extent = {a[0], a[1]};
  }
  SCENEKB_TRY(GetColor(c, j, "color", w, &sd.color_name, &sd.rgb));
  SCENEKB_TRY(GetString(c, j, "material", w, &sd.material));
  if (!kMaterials.count(sd.material))
    return c.Bad(w + ".material", fmt::format("unknown material '{}'", sd.material));
  SCENEKB_TRY(GetString(c, j, "texture", w, &sd.texture));
  if (sd.texture != "none" && sd.texture != "wood" && sd.texture != "checker" &&
      sd.texture != "noise") {
    return c.Bad(w + ".texture", "must be none, wood, checker or noise");
  }
  SCENEKB_TRY(GetNumber(c, j, "texture_scale", w, &sd.texture_scale));
  if (!(sd.texture_scale > 0)) return c.Bad(w + ".texture_scale", "must be positive");
  SCENEKB_TRY(GetBool(c, j, "floor", w, &sd.floor));
  std::string floor_name;
  SCENEKB_TRY(GetColor(c, j, "floor_color", w, &floor_name, &sd.floor_rgb));
  if (sd.kind == "table" && !(sd.height > 0.05))
    return c.Bad(w + ".height", "a table must be > 5 cm high");
  return Status::Ok();
}

Status ParseNoise(const Ctx& c, const json& j, NoiseDesc* n) {
  const std::string w = "noise";
  if (!j.is_object()) return c.Bad(w, "expected an object");
  SCENEKB_TRY(GetBool(c, j, "enabled", w, &n->enabled));
  if (j.contains("seed")) {
    if (!j["seed"].is_number_integer() || j["seed"].get<int64_t>() < 0) {
      return c.Bad(w + ".seed", "expected a non-negative integer");
    }
    n->seed = j["seed"].get<uint64_t>();
  }
  if (j.contains("depth_sigma")) {
    std::vector<double> a;
    SCENEKB_TRY(GetArray(c, j["depth_sigma"], w + ".depth_sigma", 3, 3, &a));
    n->sigma_a = a[0];
    n->sigma_b = a[1];
    n->sigma_z0 = a[2];
  }
  SCENEKB_TRY(GetNumber(c, j, "quantization", w, &n->quantization));
  SCENEKB_TRY(GetNumber(c, j, "edge_dropout", w, &n->edge_dropout));
  SCENEKB_TRY(GetNumber(c, j, "edge_jump", w, &n->edge_jump));
  SCENEKB_TRY(GetNumber(c, j, "dark_threshold", w, &n->dark_threshold));
  SCENEKB_TRY(GetNumber(c, j, "dark_dropout", w, &n->dark_dropout));
  SCENEKB_TRY(GetNumber(c, j, "specular_dropout", w, &n->specular_dropout));
  SCENEKB_TRY(GetNumber(c, j, "grazing_cos", w, &n->grazing_cos));
  SCENEKB_TRY(GetNumber(c, j, "color_sigma", w, &n->color_sigma));
  SCENEKB_TRY(GetNumber(c, j, "illumination", w, &n->illumination));
  SCENEKB_TRY(GetNumber(c, j, "min_range", w, &n->min_range));
  SCENEKB_TRY(GetNumber(c, j, "max_range", w, &n->max_range));
  for (double p : {n->edge_dropout, n->dark_dropout, n->specular_dropout}) {
    if (p < 0 || p > 1) return c.Bad(w, "dropout probabilities must be in [0, 1]");
  }
  if (n->sigma_a < 0 || n->sigma_b < 0 || n->quantization < 0 || n->color_sigma < 0 ||
      n->illumination < 0 || n->illumination >= 1 || n->grazing_cos < 0 || n->grazing_cos >= 1) {
    return c.Bad(w,
                 "noise parameters out of range (non-negative; illumination and grazing_cos < 1)");
  }
  if (!(n->max_range > n->min_range) || n->min_range < 0)
    return c.Bad(w, "need 0 <= min_range < max_range");
  return Status::Ok();
}

// Size of an object from "size" / "diameter" / "height" per kind.
Status ParseSize(const Ctx& c, const json& o, const std::string& w, PrimitiveKind kind,
                 Eigen::Vector3d* size) {
  double d = -1, h = -1;
  SCENEKB_TRY(GetNumber(c, o, "diameter", w, &d));
  SCENEKB_TRY(GetNumber(c, o, "height", w, &h));
  if (o.contains("size")) {
    const json& v = o["size"];
    if (v.is_number()) {
      const double x = v.get<double>();
      *size = {x, x, x};
    } else {
      std::vector<double> a;
      SCENEKB_TRY(GetArray(c, v, w + ".size", 1, 3, &a));
      if (a.size() == 3) {
        *size = {a[0], a[1], a[2]};
      } else if (a.size() == 2) {  // [diameter, height]
        *size = {a[0], a[0], a[1]};
      } else {
        *size = {a[0], a[0], a[0]};
      }
    }
  } else if (d > 0 || h > 0) {
    if (kind == PrimitiveKind::kSphere) {
      *size = {d, d, d};
    } else {
      if (!(d > 0 && h > 0)) return c.Bad(w, "needs both \"diameter\" and \"height\"");
      *size = {d, d, h};
    }
  } else {
    return c.Bad(w, "needs \"size\" (or \"diameter\"/\"height\")");
  }
  if (kind == PrimitiveKind::kSphere) {
    const double dd = (*size)[0];
    *size = {dd, dd, dd};
  }
  if ((kind == PrimitiveKind::kCylinder || kind == PrimitiveKind::kPin) &&
      (*size)[0] != (*size)[1]) {
    return c.Bad(w + ".size", "a cylinder/pin has one diameter: size [d, d, h]");
  }
  if (!((*size)[0] > 0.001 && (*size)[1] > 0.001 && (*size)[2] > 0.001)) {
    return c.Bad(w + ".size", "sizes must be > 1 mm");
  }
  if ((*size).maxCoeff() > 20) return c.Bad(w + ".size", "sizes must be < 20 m");
  return Status::Ok();
}

bool KindByName(const std::string& n, PrimitiveKind* k) {
  static const std::map<std::string, PrimitiveKind> kinds = {{"box", PrimitiveKind::kBox},
                                                             {"prism", PrimitiveKind::kBox},
                                                             {"cylinder", PrimitiveKind::kCylinder},
                                                             {"sphere", PrimitiveKind::kSphere},
                                                             {"ball", PrimitiveKind::kSphere},
                                                             {"pin", PrimitiveKind::kPin},
                                                             {"car", PrimitiveKind::kCar}};
  auto it = kinds.find(n);
  if (it == kinds.end()) return false;
  *k = it->second;
  return true;
}

}  // namespace

const char* PrimitiveKindName(PrimitiveKind kind) {
  switch (kind) {
    case PrimitiveKind::kBox:
      return "box";
    case PrimitiveKind::kCylinder:
      return "cylinder";
    case PrimitiveKind::kSphere:
      return "sphere";
    case PrimitiveKind::kPin:
      return "pin";
    case PrimitiveKind::kCar:
      return "car";
  }
  return "box";
}

const char* ShapeOfKind(PrimitiveKind kind) {
  switch (kind) {
    case PrimitiveKind::kBox:
      return "prism";
    case PrimitiveKind::kCylinder:
      return "cylinder";
    case PrimitiveKind::kSphere:
      return "sphere";
    case PrimitiveKind::kPin:
      return "none";
    case PrimitiveKind::kCar:
      return "prism";
  }
  return "none";
}

bool ColorByName(const std::string& name, Eigen::Vector3d* rgb) {
  for (const auto& c : kColors) {
    if (name == c.name) {
      *rgb = {c.r, c.g, c.b};
      return true;
    }
  }
  if (name == "gray") return ColorByName("grey", rgb);
  return false;
}

ObjectDesc RandomPrimitive(std::mt19937_64* rng) {
  static const char* kNames[] = {"red",    "green", "blue",  "yellow", "pink",  "purple",
                                 "orange", "brown", "beige", "white",  "black", "grey"};
  std::uniform_real_distribution<double> size(0.03, 0.30);
  ObjectDesc o;
  const int kind = static_cast<int>((*rng)() % 3);
  if (kind == 0) {
    o.kind = PrimitiveKind::kBox;
    o.size = {size(*rng), size(*rng), size(*rng)};
  } else if (kind == 1) {
    o.kind = PrimitiveKind::kCylinder;
    const double d = size(*rng);
    o.size = {d, d, size(*rng)};
  } else {
    o.kind = PrimitiveKind::kSphere;
    const double d = size(*rng);
    o.size = {d, d, d};
  }
  o.type = PrimitiveKindName(o.kind);
  o.color_name = kNames[(*rng)() % 12];
  ColorByName(o.color_name, &o.rgb);
  o.material = "plastic";
  return o;
}

std::string NearestColorName(const Eigen::Vector3d& rgb) {
  const char* best = "none";
  double best_d = 1e18;
  for (const auto& c : kColors) {
    const double d = (rgb - Eigen::Vector3d(c.r, c.g, c.b)).squaredNorm();
    if (d < best_d) {
      best_d = d;
      best = c.name;
    }
  }
  return best;
}

Eigen::Isometry3d LookAt(const Eigen::Vector3d& position, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - position).normalized();
  Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ());
  if (x.norm() < 1e-9) x = Eigen::Vector3d::UnitX();
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear().col(0) = x;
  T.linear().col(1) = y;
  T.linear().col(2) = z;
  T.translation() = position;
  return T;
}

Result<SceneDescription> ParseScene(const std::string& json_text, const std::string& origin) {
  Ctx c{origin};
  json j;
  try {
    j = json::parse(json_text);
  } catch (const json::parse_error& e) {
    return Status::Corrupt(fmt::format("{}: not valid JSON: {}", origin, e.what()));
  }
  if (!j.is_object())
    return Status::InvalidArgument(fmt::format("{}: a scene must be a JSON object", origin));

  SceneDescription s;
  s.source_path = origin;
  SCENEKB_TRY(GetString(c, j, "name", "scene", &s.name));
  if (s.name.empty()) s.name = std::filesystem::path(origin).stem().string();
  if (j.contains("support")) SCENEKB_TRY(ParseSupport(c, j["support"], &s));
  s.scenario = s.support.kind == "ground" ? "ground" : "tabletop";
  SCENEKB_TRY(GetString(c, j, "scenario", "scene", &s.scenario));
  if (s.scenario != "tabletop" && s.scenario != "ground") {
    return c.Bad("scenario", "must be \"tabletop\" or \"ground\"");
  }
  // Default camera: static, looking down at the scene centre like a robot head.
  if (s.scenario == "ground") {
    s.trajectory = {LookAt({0, -1.4, 0.6}, {0, 0, 0.1})};
  } else {
    s.trajectory = {LookAt({0, -0.8, 0.55}, {0, 0, 0.05})};
  }
  if (j.contains("camera")) SCENEKB_TRY(ParseCamera(c, j["camera"], &s));
  if (s.trajectory.empty()) return c.Bad("camera.trajectory", "has no frames");

  if (j.contains("light")) {
    const json& l = j["light"];
    if (!l.is_object()) return c.Bad("light", "expected an object");
    Eigen::Vector3d dir = s.light.direction;
    SCENEKB_TRY(GetVec3(c, l, "direction", "light", &dir));
    if (dir.norm() < 1e-9) return c.Bad("light.direction", "zero vector");
    s.light.direction = dir.normalized();
    SCENEKB_TRY(GetNumber(c, l, "ambient", "light", &s.light.ambient));
    SCENEKB_TRY(GetNumber(c, l, "diffuse", "light", &s.light.diffuse));
    if (s.light.ambient < 0 || s.light.diffuse < 0)
      return c.Bad("light", "ambient/diffuse must be >= 0");
  }
  if (j.contains("noise")) SCENEKB_TRY(ParseNoise(c, j["noise"], &s.noise));
  if (j.contains("seed")) {
    if (!j["seed"].is_number_integer() || j["seed"].get<int64_t>() < 0) {
      return c.Bad("seed", "expected a non-negative integer");
    }
    s.noise.seed = j["seed"].get<uint64_t>();
  }
  if (j.contains("relations")) {
    const json& r = j["relations"];
    if (!r.is_object()) return c.Bad("relations", "expected an object");
    SCENEKB_TRY(GetNumber(c, r, "tol_z", "relations", &s.relations.tol_z));
    SCENEKB_TRY(GetNumber(c, r, "tol_xy", "relations", &s.relations.tol_xy));
    SCENEKB_TRY(GetNumber(c, r, "near_margin", "relations", &s.relations.near_margin));
  }

  if (!j.contains("objects")) return c.Bad("objects", "missing (use [] for an empty scene)");
  if (!j["objects"].is_array()) return c.Bad("objects", "expected an array");
  std::map<std::string, size_t> index;
  std::vector<bool> explicit_z;
  std::vector<std::optional<Eigen::Vector2d>> xy, offset;
  for (size_t i = 0; i < j["objects"].size(); ++i) {
    const json& o = j["objects"][i];
    const std::string w = fmt::format("objects[{}]", i);
    if (!o.is_object()) return c.Bad(w, "expected an object");
    ObjectDesc d;
    SCENEKB_TRY(GetString(c, o, "id", w, &d.id));
    if (d.id.empty()) return c.Bad(w + ".id", "missing or empty");
    const std::string wi = fmt::format("objects[{}] ('{}')", i, d.id);
    if (index.count(d.id)) return c.Bad(wi, "duplicate id");
    std::string kind;
    SCENEKB_TRY(GetString(c, o, "kind", wi, &kind));
    if (kind.empty()) return c.Bad(wi + ".kind", "missing (box, cylinder, sphere, pin, car)");
    if (!KindByName(kind, &d.kind)) {
      return c.Bad(wi + ".kind",
                   fmt::format("unknown kind '{}' (box, cylinder, sphere, pin, car)", kind));
    }
    d.type = PrimitiveKindName(d.kind);
    SCENEKB_TRY(GetString(c, o, "type", wi, &d.type));
    SCENEKB_TRY(ParseSize(c, o, wi, d.kind, &d.size));
    std::optional<Eigen::Vector2d> p_xy, p_off;
    bool has_z = false;
    if (o.contains("position")) {
      std::vector<double> a;
      SCENEKB_TRY(GetArray(c, o["position"], wi + ".position", 2, 3, &a));
      p_xy = Eigen::Vector2d(a[0], a[1]);
      if (a.size() == 3) {
        d.position.z() = a[2];
        has_z = true;
      }
    }
    if (o.contains("offset")) {
      std::vector<double> a;
      SCENEKB_TRY(GetArray(c, o["offset"], wi + ".offset", 2, 2, &a));
      p_off = Eigen::Vector2d(a[0], a[1]);
    }
    SCENEKB_TRY(GetString(c, o, "on", wi, &d.on));
    if (!d.on.empty() && has_z) return c.Bad(wi, "\"on\" and a position z are exclusive");
    if (p_off && d.on.empty()) return c.Bad(wi + ".offset", "only with \"on\"");
    if (p_off && p_xy) return c.Bad(wi, "give \"position\" or \"offset\", not both");
    if (d.on.empty() && !p_xy) return c.Bad(wi, "needs \"position\" (or \"on\")");
    double yaw_deg = 0;
    SCENEKB_TRY(GetNumber(c, o, "yaw_deg", wi, &yaw_deg));
    d.yaw_rad = yaw_deg * kDeg;
    if (o.contains("color")) {
      SCENEKB_TRY(GetColor(c, o, "color", wi, &d.color_name, &d.rgb));
    }
    SCENEKB_TRY(GetString(c, o, "material", wi, &d.material));
    if (!kMaterials.count(d.material)) {
      return c.Bad(wi + ".material",
                   fmt::format("unknown material '{}' (plastic, wood, paper, metal, cardboard, "
                               "fabric, none)",
                               d.material));
    }
    index[d.id] = i;
    explicit_z.push_back(has_z);
    xy.push_back(p_xy);
    offset.push_back(p_off);
    s.objects.push_back(std::move(d));
  }
  // Resolve "on" chains in dependency order; detect unknown ids and cycles.
  const size_t n = s.objects.size();
  std::vector<int> state(n, 0);  // 0 unresolved, 1 in progress, 2 done
  std::function<Status(size_t)> resolve = [&](size_t i) -> Status {
    if (state[i] == 2) return Status::Ok();
    ObjectDesc& d = s.objects[i];
    if (state[i] == 1) return c.Bad(fmt::format("objects '{}'", d.id), "\"on\" forms a cycle");
    state[i] = 1;
    if (d.on.empty()) {
      d.position.x() = (*xy[i]).x();
      d.position.y() = (*xy[i]).y();
      if (!explicit_z[i]) d.position.z() = 0;
    } else {
      auto it = index.find(d.on);
      if (it == index.end())
        return c.Bad(fmt::format("objects '{}'.on", d.id),
                     fmt::format("unknown object '{}'", d.on));
      if (it->second == i)
        return c.Bad(fmt::format("objects '{}'.on", d.id), "an object cannot be on itself");
      SCENEKB_TRY(resolve(it->second));
      const ObjectDesc& base = s.objects[it->second];
      Eigen::Vector2d p = base.position.head<2>();
      if (xy[i]) p = *xy[i];
      if (offset[i]) p += *offset[i];
      d.position = {p.x(), p.y(), base.position.z() + base.size.z()};
    }
    state[i] = 2;
    return Status::Ok();
  };
  for (size_t i = 0; i < n; ++i) SCENEKB_TRY(resolve(i));
  return s;
}

Result<SceneDescription> LoadScene(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec))
    return Status::NotFound(fmt::format("{}: no such scene file", path));
  std::ifstream in(path);
  if (!in) return Status::IoError(fmt::format("{}: cannot open scene file", path));
  std::stringstream ss;
  ss << in.rdbuf();
  return ParseScene(ss.str(), path);
}

}  // namespace scenekb::perception
