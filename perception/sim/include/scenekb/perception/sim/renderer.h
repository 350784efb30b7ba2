// Synthetic RGB-D renderer with ground truth (DESIGN.md "The synthetic
// renderer"). Pure C++ on the CPU: primitives are tessellated once and
// z-buffer rasterised (exact depth for planar faces, < 0.1 mm tessellation
// error on curved ones), then shaded (Lambertian, one light, ambient term;
// metal adds a specular highlight) and passed through the Kinect-like noise
// model of SceneDescription::noise.
//
// Truth is computed from the scene GEOMETRY (never from perception code):
// per-pixel object ids, each object's attributes, its axis-aligned box in the
// support frame and the relations on / on_table|on_ground / clear / near /
// stable with the exact definitions of notes/CONVENTIONS.md.
//
// Thread-safety: a Renderer is immutable after Create(); Render() is const
// and may be called from several threads at once. Render(i) is deterministic:
// the noise of frame i depends only on (noise.seed, i).
#pragma once

#include <map>
#include <memory>
#include <opencv2/core/mat.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/frames/geometry.h"
#include "scenekb/perception/sim/scene_description.h"

namespace scenekb::perception {

struct ObjectTruth {
  std::string id;
  uint16_t label = 0;  // value in RenderedFrame::object_ids (object index + 1)
  std::string kind;    // primitive kind name: box, cylinder, sphere, pin, car
  std::string type;    // e.g. "cube", "mug"
  std::string shape;   // prism, cylinder, sphere, none (CONVENTIONS.md)
  std::string color;   // CONVENTIONS.md color name
  Eigen::Vector3d rgb = Eigen::Vector3d::Zero();  // nominal sRGB
  std::string material;
  Eigen::Vector3d size = Eigen::Vector3d::Zero();      // own extents (before yaw)
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // centre of its box, world = support frame
  double yaw_rad = 0;
  Box3 box;                    // axis-aligned box in the support frame (after yaw)
  int visible_pixels = 0;      // pixels of this object in object_ids, this frame
  int valid_depth_pixels = 0;  // of those, pixels with depth after noise
};

// Relations among the objects, from their true boxes (CONVENTIONS.md).
struct SceneRelations {
  std::vector<std::pair<std::string, std::string>> on;  // (top, bottom)
  std::vector<std::string> on_support;         // on_table / on_ground (see `support_predicate`)
  std::string support_predicate = "on_table";  // "on_table" or "on_ground"
  std::vector<std::string> clear;
  std::vector<std::pair<std::string, std::string>> near;  // both directions listed
  std::map<std::string, double> stability;  // for each top of an on pair, rounded to 0.01
  std::vector<std::string> stable;          // stability ≥ 0.5
};

// Computes the relations of named boxes in the support frame with the
// CONVENTIONS.md definitions: on(A,B) iff footprint overlap > tol_xy in x and
// y, |bottom(A) − top(B)| ≤ tol_z and centre_z(A) > centre_z(B); on_support(O)
// iff O is on nothing; clear(O) iff nothing is on O; near(A,B) iff A ≠ B,
// neither on the other, and |c_A,k − c_B,k| < (s_A,k + s_B,k)/2 + near_margin
// for k = x, y, z; stability(A) = area(fp(A) ∩ ∪ fp(supports)) / area(fp(A)).
// Pure function, usable by any test as an oracle over truth boxes.
SceneRelations ComputeTruthRelations(const std::vector<std::pair<std::string, Box3>>& boxes,
                                     const RelationParams& params, bool ground_scenario);

struct FrameTruth {
  int frame_index = 0;
  Eigen::Isometry3d world_T_camera = Eigen::Isometry3d::Identity();
  // The support surface in this frame's camera frame (normal towards the
  // camera) with support_T_camera; `inliers` = support pixels visible.
  SupportPlane support;
  std::vector<ObjectTruth> objects;  // in scene order; objects[k].label == k + 1
  SceneRelations relations;
};

struct RenderedFrame {
  Frame frame;          // noisy (unless noise.enabled is false) color + depth
  cv::Mat object_ids;   // CV_16UC1: 0 = background/support, k = objects[k-1]
  cv::Mat exact_depth;  // CV_32FC1 noise-free depth (metres, NaN = nothing hit)
  FrameTruth truth;
};

class Renderer {
 public:
  // Builds the meshes. Fails with InvalidArgument for degenerate scenes
  // (zero-size image, no trajectory).
  static Result<std::unique_ptr<Renderer>> Create(SceneDescription scene);
  ~Renderer();

  int frame_count() const;
  const SceneDescription& scene() const;

  // Renders frame `frame_index` (clamped to [0, frame_count()-1]).
  RenderedFrame Render(int frame_index) const;

  // The frame-independent part of the truth (objects without pixel counts,
  // relations). Same for every frame of a scene.
  const std::vector<ObjectTruth>& objects() const;
  const SceneRelations& relations() const;

 private:
  struct Impl;
  explicit Renderer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// FrameSource over a Renderer ("render:SCENE.json"): yields frames 0 …
// frame_count()-1, then EndOfStream. Frames carry poses (has_pose = true).
class RenderSource : public FrameSource {
 public:
  static Result<std::unique_ptr<RenderSource>> Open(const std::string& scene_path);
  explicit RenderSource(std::unique_ptr<Renderer> renderer);
  Result<Frame> Next() override;
  std::optional<size_t> size() const override;
  std::string Describe() const override;
  // The full rendering (ids, truth) of the frame Next() returned last; null
  // before the first frame.
  const RenderedFrame* last() const { return last_ ? &*last_ : nullptr; }
  const Renderer& renderer() const { return *renderer_; }

 private:
  std::unique_ptr<Renderer> renderer_;
  int next_ = 0;
  std::optional<RenderedFrame> last_;
};

// Writes frames [0, frame_count()) as a TUM-style directory (what
// `scenekb-render SCENE.json OUTDIR` does):
//   OUTDIR/rgb/T.png, OUTDIR/depth/T.png (16-bit, `depth_scale` units per m,
//   0 = missing), rgb.txt, depth.txt, associations.txt, groundtruth.txt
//   (world_T_camera), camera.json (intrinsics + depth_scale), truth/T.png
//   (16-bit object ids) and truth.json (scene name, scenario, per frame:
//   timestamp, file names, pose, support plane, objects with attributes,
//   boxes and pixel counts, relations). T = timestamp "%.6f" seconds.
// The TUM reader (tum_source.h) reads the result back identically (depth to
// 1/depth_scale). Fails with IoError naming the file that cannot be written.
struct DatasetWriteOptions {
  double depth_scale = 5000;  // 5000 (TUM) or 1000 (mm)
  int max_frames = -1;        // -1: all
};
Status WriteTumDataset(const Renderer& renderer, const std::string& out_dir,
                       const DatasetWriteOptions& options = {});

}  // namespace scenekb::perception
