// Evaluation harness, unknown objects (paper Tables 1 and 3): models of the
// known objects are trained from rendered views; every unknown object is
// rendered alone in `trials` random trials, segmented by the real Segmenter,
// and reasoned about against the library. Truth: the renderer's scene.
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "scenekb/perception/eval/evaluation.h"
#include "scenekb/perception/recognition/model_library.h"
#include "scenekb/perception/recognition/recognizer.h"
#include "scenekb/perception/recognition/unknown_objects.h"
#include "scenekb/perception/segmentation/hs_histogram.h"
#include "scenekb/perception/segmentation/segmentation.h"
#include "scenekb/perception/sim/renderer.h"

namespace scenekb::perception {

namespace {

ObjectDesc Make(const std::string& id, PrimitiveKind kind, const Eigen::Vector3d& size,
                const std::string& color, const std::string& type = "",
                const std::string& material = "plastic") {
  ObjectDesc o;
  o.id = id;
  o.kind = kind;
  o.type = type.empty() ? PrimitiveKindName(kind) : type;
  o.size = size;
  o.color_name = color;
  ColorByName(color, &o.rgb);
  o.material = material;
  return o;
}

double Uniform(std::mt19937_64& rng, double lo, double hi) {
  return std::uniform_real_distribution<double>(lo, hi)(rng);
}

// One trial: the object alone at a random pose, seen from a random point of
// an arc in front of it.
SceneDescription TrialScene(const ObjectDesc& object, Scenario scenario, std::mt19937_64& rng) {
  const bool ground = scenario == Scenario::kGround;
  SceneDescription scene;
  scene.name = "unknown_" + object.id;
  scene.scenario = ground ? "ground" : "tabletop";
  if (ground) UseGroundSupport(&scene);
  scene.noise.enabled = true;
  scene.noise.seed = rng();
  ObjectDesc o = object;
  o.position = {Uniform(rng, -0.1, 0.1), Uniform(rng, -0.05, 0.05), 0};
  o.yaw_rad = Uniform(rng, -45, 45) * M_PI / 180;
  o.on.clear();
  scene.objects.push_back(o);
  const double radius = ground ? 1.05 : 0.7, height = ground ? 0.45 : 0.42;
  const Eigen::Vector3d center(o.position.x(), o.position.y(), std::min(0.05, o.size.z() / 2));
  const double a = Uniform(rng, -12, 12) * M_PI / 180;
  scene.trajectory.push_back(LookAt(
      center + Eigen::Vector3d(radius * std::sin(a), -radius * std::cos(a), height), center));
  return scene;
}

double MaskIou(const cv::Mat& a, const cv::Mat& b) {
  int inter = cv::countNonZero(a & b), uni = cv::countNonZero(a | b);
  return uni == 0 ? 0.0 : double(inter) / uni;
}

Segment SegmentFromMask(const RenderedFrame& rf, const cv::Mat& mask, int id) {
  Segment s;
  s.id = id;
  s.mask = mask.clone();
  s.bbox = cv::boundingRect(mask);
  const ObjectTruth& o = rf.truth.objects.at(0);
  s.box = o.box;
  s.center_camera = rf.truth.world_T_camera.inverse() * o.box.center;
  s.hs_hist = ComputeHsHistogram(rf.frame.color, mask);
  return s;
}

}  // namespace

UnknownSuiteOptions PaperUnknownSuite(Scenario scenario) {
  UnknownSuiteOptions o;
  o.scenario = scenario;
  using K = PrimitiveKind;
  if (scenario == Scenario::kGround) {
    o.known = {Make("large_black_box", K::kBox, {0.26, 0.18, 0.16}, "black", "box", "cardboard"),
               Make("beach_ball", K::kSphere, {0.30, 0.30, 0.30}, "yellow", "big_ball"),
               Make("green_cylinder", K::kCylinder, {0.08, 0.08, 0.15}, "green"),
               Make("red_cylinder", K::kCylinder, {0.08, 0.08, 0.15}, "red")};
    o.unknown = {Make("green_pin", K::kPin, {0.06, 0.06, 0.19}, "green", "pin"),
                 Make("red_pin", K::kPin, {0.06, 0.06, 0.19}, "red", "pin"),
                 Make("pink_ball", K::kSphere, {0.10, 0.10, 0.10}, "pink", "small_ball"),
                 Make("black_box", K::kBox, {0.12, 0.09, 0.08}, "black", "box", "cardboard")};
    // Black at (45,45,45): still named black, but above the renderer's
    // dark-surface depth dropout threshold (40), as the paper's sensor saw
    // its black boxes (at (30,30,30) the small box loses most of its depth
    // and is never segmented).
    for (ObjectDesc* d : {&o.known[0], &o.unknown[3]}) d->rgb = {45, 45, 45};
    o.training.scenario = "ground";
    o.training.sphere.distances_m = {0.8, 1.05, 1.35};
    o.training.sphere.elevations_deg = {18, 30};
    o.training.sphere.azimuths = 6;
  } else {
    o.known = {Make("pink_box", K::kBox, {0.10, 0.07, 0.06}, "pink", "box", "paper"),
               Make("brown_tape", K::kCylinder, {0.10, 0.10, 0.05}, "brown", "tape"),
               Make("yellow_car", K::kCar, {0.11, 0.05, 0.05}, "yellow", "car"),
               Make("beige_globe", K::kSphere, {0.12, 0.12, 0.12}, "beige", "globe")};
    o.unknown = {Make("red_car", K::kCar, {0.10, 0.05, 0.05}, "red", "car"),
                 Make("pumpkin", K::kSphere, {0.08, 0.08, 0.08}, "orange", "pumpkin"),
                 Make("wagon", K::kBox, {0.10, 0.06, 0.05}, "beige", "wagon", "wood"),
                 Make("plastic_bag", K::kSphere, {0.09, 0.09, 0.09}, "white", "bag")};
    o.training.scenario = "tabletop";
    o.training.sphere.distances_m = {0.6, 0.8, 1.05};
    o.training.sphere.elevations_deg = {25, 40};
    o.training.sphere.azimuths = 6;
  }
  return o;
}

double UnknownSuiteResult::shape_accuracy() const {
  int n = 0, ok = 0;
  for (const auto& t : trials) {
    if (!t.segmented) continue;
    ++n;
    ok += t.shape == truth_shape.at(t.object);
  }
  return n == 0 ? 0.0 : double(ok) / n;
}

double UnknownSuiteResult::color_accuracy() const {
  int n = 0, ok = 0;
  for (const auto& t : trials) {
    if (!t.segmented) continue;
    ++n;
    ok += t.color == truth_color.at(t.object);
  }
  return n == 0 ? 0.0 : double(ok) / n;
}

Result<UnknownSuiteResult> RunUnknownSuite(const UnknownSuiteOptions& options) {
  if (options.known.empty() || options.unknown.empty() || options.trials < 1) {
    return Status::InvalidArgument(fmt::format(
        "unknown suite: needs known ({}) and unknown ({}) objects and trials >= 1 (got {})",
        options.known.size(), options.unknown.size(), options.trials));
  }
  const auto t0 = std::chrono::steady_clock::now();
  UnknownSuiteResult result;
  result.scenario = options.scenario;
  const bool ground = options.scenario == Scenario::kGround;

  // The library of known objects, trained from rendered views.
  ModelLibrary library;
  TrainingOptions training = options.training;
  if (training.scenario.empty()) training.scenario = ground ? "ground" : "tabletop";
  result.shape_columns = {"prism", "cylinder", "sphere", "none"};
  for (const ObjectDesc& k : options.known) {
    auto model = TrainFromRendering(k.id, k, training);
    if (!model.ok()) return model.status();
    if (std::find(result.color_columns.begin(), result.color_columns.end(), model->color) ==
        result.color_columns.end()) {
      result.color_columns.push_back(model->color);
    }
    if (Status st = library.Add(std::move(model).value()); !st.ok()) return st;
  }
  result.color_columns.push_back("none");
  result.train_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

  Segmenter segmenter(ground ? Segmenter::Config::Ground() : Segmenter::Config::Tabletop());
  UnknownObjectReasoner reasoner(ground ? UnknownObjectConfig::Ground()
                                        : UnknownObjectConfig::Tabletop());
  Recognizer recognizer(ground ? RecognizerConfig::Ground() : RecognizerConfig::Tabletop());
  if (Status st = recognizer.SetModels(library); !st.ok()) return st;
  std::mt19937_64 rng(options.seed);
  for (const ObjectDesc& object : options.unknown) {
    result.objects.push_back(object.id);
    result.truth_shape[object.id] = ShapeOfKind(object.kind);
    result.truth_color[object.id] = object.color_name;
    result.missed[object.id] = 0;
    result.recognized[object.id] = 0;
    for (int trial = 0; trial < options.trials; ++trial) {
      UnknownTrial t;
      t.object = object.id;
      t.trial = trial;
      auto renderer = Renderer::Create(TrialScene(object, options.scenario, rng));
      if (!renderer.ok()) return renderer.status();
      RenderedFrame rf = (*renderer)->Render(0);
      const cv::Mat truth_mask = rf.object_ids == 1;
      Segment segment;
      if (options.truth_segments) {
        if (cv::countNonZero(truth_mask) > 0) {
          segment = SegmentFromMask(rf, truth_mask, 1);
          t.segmented = true;
          t.segment_iou = 1;
        }
      } else {
        auto seg = segmenter.Segment(rf.frame);
        if (seg.ok()) {
          for (const Segment& s : seg->segments) {
            double iou = MaskIou(s.mask, truth_mask);
            if (iou > t.segment_iou) {
              t.segment_iou = iou;
              segment = s;
            }
          }
          t.segmented = t.segment_iou >= options.min_segment_iou;
        } else {
          t.error = seg.status().ToString();
        }
      }
      ++result.trials_run;
      if (!t.segmented) {
        ++result.missed[object.id];
        result.trials.push_back(std::move(t));
        continue;
      }
      {
        SegmentationResult one;
        one.has_support = true;
        one.support = rf.truth.support;
        one.segments = {segment};
        auto rec = recognizer.Recognize(rf.frame, &one);
        if (rec.ok() && reasoner.UnexplainedSegments(one, rec->detections).empty()) {
          for (const Detection& d : rec->detections) {
            if (d.source == DetectionSource::kLinemodHs) {
              t.recognized_as = d.model;
              break;
            }
          }
          if (!t.recognized_as.empty()) ++result.recognized[object.id];
        }
      }
      auto reasoned = reasoner.Reason(rf.frame, segment, library);
      if (reasoned.ok()) {
        t.shape = reasoned->model.shape;
        t.color = reasoned->model.color;
        t.shape_model = reasoned->shape_model;
        t.color_model = reasoned->color_model;
        t.shape_similarity = reasoned->shape_similarity;
        t.color_correlation = reasoned->color_correlation;
      } else {
        // Too few features for a template: nothing could be reasoned out.
        t.shape = "none";
        t.color = "none";
        t.error = reasoned.status().ToString();
      }
      ++result.shapes[object.id][t.shape];
      ++result.colors[object.id][t.color];
      for (auto* cols : {&result.shape_columns, &result.color_columns}) {
        const std::string& v = cols == &result.shape_columns ? t.shape : t.color;
        if (std::find(cols->begin(), cols->end(), v) == cols->end()) {
          cols->insert(cols->end() - 1, v);  // before "none"
        }
      }
      result.trials.push_back(std::move(t));
    }
  }
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

std::string UnknownTableMarkdown(const UnknownSuiteResult& r) {
  std::string out = fmt::format(
      "Unknown objects, {} scenario: {} objects x {} trials, real segmentation; shape accuracy "
      "{:.2f}, color accuracy {:.2f} (of segmented trials); training {:.1f} s, total {:.1f} s\n\n",
      r.scenario == Scenario::kGround ? "ground" : "tabletop", r.objects.size(),
      r.objects.empty() ? 0 : r.trials_run / int(r.objects.size()), r.shape_accuracy(),
      r.color_accuracy(), r.train_seconds, r.seconds);
  out += "| object | truth shape/color |";
  // Both groups end in "none": say whose.
  for (const auto& c : r.shape_columns) out += " " + (c == "none" ? "no shape" : c) + " |";
  for (const auto& c : r.color_columns) out += " " + (c == "none" ? "no color" : c) + " |";
  out += " not segmented | recognized as known |\n|---|---|";
  for (size_t i = 0; i < r.shape_columns.size() + r.color_columns.size() + 2; ++i) out += "---:|";
  out += "\n";
  auto count = [](const std::map<std::string, std::map<std::string, int>>& m,
                  const std::string& row, const std::string& col) {
    auto it = m.find(row);
    if (it == m.end()) return 0;
    auto jt = it->second.find(col);
    return jt == it->second.end() ? 0 : jt->second;
  };
  for (const auto& o : r.objects) {
    out += fmt::format("| {} | {}/{} |", o, r.truth_shape.at(o), r.truth_color.at(o));
    for (const auto& c : r.shape_columns) out += fmt::format(" {} |", count(r.shapes, o, c));
    for (const auto& c : r.color_columns) out += fmt::format(" {} |", count(r.colors, o, c));
    out += fmt::format(" {} | {} |\n", r.missed.at(o), r.recognized.at(o));
  }
  return out;
}

}  // namespace scenekb::perception
