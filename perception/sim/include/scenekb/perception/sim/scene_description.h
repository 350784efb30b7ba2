// SceneDescription: what the synthetic renderer draws (renderer.h), parsed
// from JSON (nlohmann_json stays inside scene_description.cpp).
//
// Frames: the WORLD frame of a rendered scene IS its support frame: origin on
// the support surface (table top or ground) at the support's centre, z up
// (plane normal), x/y in the plane. Camera poses, object positions and truth
// boxes are all given in it. Units: metres, angles in degrees in JSON.
//
// JSON schema (every field optional unless marked; defaults in the structs):
// {
//   "name": "tabletop_blocks",
//   "scenario": "tabletop" | "ground",         // default from support.kind
//   "support": {"kind": "table" | "ground", "height": 0.72,   // table top above floor
//               "extent": [1.2, 0.8], "color": "beige" | [r,g,b], "material": "wood",
//               "texture": "none" | "wood" | "checker" | "noise", "texture_scale": 0.05,
//               "floor": false,                 // tables: draw the floor and legs too
//               "floor_color": "grey"},
//   "camera": {"width": 640, "height": 480, "fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5,
//              "fps": 30,
//              "trajectory":                    // one of:
//                {"type": "static", "position": [x,y,z], "look_at": [x,y,z]}
//                {"type": "arc", "center": [x,y,z], "radius": 0.9, "height": 0.6,
//                 "from_deg": -20, "to_deg": 20, "frames": 10}
//                     // camera at center + (r·sin a, −r·cos a, height), a from→to,
//                     // looking at center (a = 0: on the −y side looking along +y)
//                {"type": "line", "from": [x,y,z], "to": [x,y,z], "frames": 10,
//                 "look_at": [x,y,z]}   // robot moving; without look_at it looks
//                                       // along the motion, level
//                {"type": "poses", "poses": [{"position": [...], "look_at": [...]} |
//                                            {"t": [x,y,z], "q": [qx,qy,qz,qw]}, ...]}
//                     // "t"/"q": world_T_camera, camera optical frame
//                     // (x right, y down, z forward)
//             },
//   "light": {"direction": [0.3, -0.5, 1.0],    // towards the light, world frame
//             "ambient": 0.45, "diffuse": 0.6},
//   "noise": {"enabled": true, "seed": 1, "depth_sigma": [0.0012, 0.0019, 0.4],
//             "quantization": 0.001, "edge_dropout": 0.5, "edge_jump": 0.02,
//             "dark_threshold": 40, "dark_dropout": 0.6, "specular_dropout": 0.8,
//             "grazing_cos": 0.12, "color_sigma": 3.0, "illumination": 0.15,
//             "min_range": 0.4, "max_range": 6.0},
//   "relations": {"tol_z": 0.01, "tol_xy": 0.005, "near_margin": 0.05},
//   "objects": [                                // required (may be empty)
//     {"id": "a",                               // required, unique
//      "kind": "box" | "cylinder" | "sphere" | "pin" | "car",   // required
//      "type": "cube",                          // default: kind
//      "size": [sx, sy, sz],                    // box/car: extents (car: length,
//                                               // width, height); cylinder: [d, d, h]
//                                               // or "diameter"/"height"; sphere: [d]
//                                               // or "diameter"; pin: [d, d, h]
//      "position": [x, y] | [x, y, z_bottom],   // footprint centre; z = bottom height
//                                               // (default: resting on the support)
//      "on": "other_id",                        // rest on the top of another object;
//                                               // xy defaults to its centre
//      "offset": [dx, dy],                      // with "on": xy relative to the other
//      "yaw_deg": 0,
//      "color": "red" | [r, g, b],              // CONVENTIONS.md names (sRGB given)
//      "material": "plastic"}                   // CONVENTIONS.md materials; "metal"
//   ]                                           // is specular
// }
//
// Thread-safety: plain values.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/status.h"

namespace scenekb::perception {

enum class PrimitiveKind { kBox, kCylinder, kSphere, kPin, kCar };

// "box", "cylinder", "sphere", "pin", "car".
const char* PrimitiveKindName(PrimitiveKind kind);
// The truth `shape` atom of a kind (CONVENTIONS.md): box → prism, cylinder →
// cylinder, sphere → sphere, pin → none, car → prism.
const char* ShapeOfKind(PrimitiveKind kind);

// Nominal sRGB of a CONVENTIONS.md color name; false for unknown names (and
// for "mixed"/"none", which have no single color).
bool ColorByName(const std::string& name, Eigen::Vector3d* rgb);
// The CONVENTIONS.md name nearest to an sRGB color (Euclidean in RGB).
std::string NearestColorName(const Eigen::Vector3d& rgb);

struct SupportDesc {
  std::string kind = "table";           // "table" or "ground"
  double height = 0.72;                 // table top above the floor (tables only)
  Eigen::Vector2d extent = {1.2, 0.8};  // x, y size of the table top / ground patch
  std::string color_name = "beige";
  Eigen::Vector3d rgb = {225, 205, 160};
  std::string material = "wood";
  std::string texture = "wood";  // none | wood | checker | noise
  double texture_scale = 0.05;   // metres per texture period
  bool floor = false;            // tables: also draw the floor (and legs)
  Eigen::Vector3d floor_rgb = {128, 128, 128};
};

struct ObjectDesc {
  std::string id;
  PrimitiveKind kind = PrimitiveKind::kBox;
  std::string type;                           // e.g. "cube", "mug"; default: the kind name
  Eigen::Vector3d size = {0.05, 0.05, 0.05};  // own extents before yaw
  // Footprint centre (x, y) and bottom height z in the world/support frame,
  // after "on" has been resolved by LoadScene/ParseScene.
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  double yaw_rad = 0;
  std::string on;                  // id of the object it was placed on, or ""
  std::string color_name = "red";  // CONVENTIONS.md name (nearest name for rgb input)
  Eigen::Vector3d rgb = {200, 30, 30};
  std::string material = "plastic";
};

// A seeded random primitive (id left empty): a box, cylinder or sphere, each
// extent drawn from 3-30 cm, in one of twelve palette colors (red, green, blue,
// yellow, pink, purple, orange, brown, beige, white, black, grey), plastic.
// Draws kind, extents, then color from rng, so a seed gives the same objects.
ObjectDesc RandomPrimitive(std::mt19937_64* rng);

struct NoiseDesc {
  bool enabled = true;
  uint64_t seed = 1;
  // Depth noise σ(z) = a + b·(z − z0)² metres (Kinect-like, grows with z²).
  double sigma_a = 0.0012, sigma_b = 0.0019, sigma_z0 = 0.4;
  double quantization = 0.001;              // metres (1 mm); 0 = none
  double edge_dropout = 0.5;                // P(missing) at a depth discontinuity
  double edge_jump = 0.02;                  // metres between neighbours that makes an edge
  double dark_threshold = 40;               // mean sRGB below which a surface is "dark"
  double dark_dropout = 0.6;                // P(missing) on dark surfaces
  double specular_dropout = 0.8;            // P(missing) in metal highlights
  double grazing_cos = 0.12;                // surfaces seen more obliquely than this are missing
  double color_sigma = 3.0;                 // per-channel Gaussian color noise (0-255 units)
  double illumination = 0.15;               // per-frame light gain uniform in [1−x, 1+x]
  double min_range = 0.4, max_range = 6.0;  // sensor range (missing outside)
};

struct LightDesc {
  Eigen::Vector3d direction = Eigen::Vector3d(0.3, -0.5, 1.0).normalized();  // to the light
  double ambient = 0.45;
  double diffuse = 0.6;
};

// Thresholds of the truth relations (CONVENTIONS.md; truth uses tol_z = 1 cm).
struct RelationParams {
  double tol_z = 0.01;
  double tol_xy = 0.005;
  double near_margin = 0.05;
};

struct SceneDescription {
  std::string name;
  std::string scenario = "tabletop";  // "tabletop" | "ground"
  SupportDesc support;
  Intrinsics intrinsics;  // default 640×480, fx = fy = 525 (Xtion-like)
  double fps = 30;
  std::vector<Eigen::Isometry3d> trajectory;  // world_T_camera per frame (≥ 1)
  LightDesc light;
  NoiseDesc noise;
  RelationParams relations;
  std::vector<ObjectDesc> objects;
  std::string source_path;  // the file it came from, for messages
};

// Reads and validates a scene file. Errors name the file: NotFound (missing),
// Corrupt (not JSON, with the parser's position), InvalidArgument (a field of
// the wrong type or value, an unknown kind/color/material, duplicate ids, an
// "on" naming an unknown object or forming a cycle, non-positive sizes, an
// empty trajectory). "on" chains are resolved into positions here.
Result<SceneDescription> LoadScene(const std::string& path);
// The same from JSON text; `origin` names it in messages.
Result<SceneDescription> ParseScene(const std::string& json_text,
                                    const std::string& origin = "<scene>");

// Camera pose looking from `position` at `target` (world z up), optical frame.
Eigen::Isometry3d LookAt(const Eigen::Vector3d& position, const Eigen::Vector3d& target);

}  // namespace scenekb::perception
