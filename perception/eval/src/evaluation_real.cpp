// The real-capture suite (evaluation.h "Real captures"): every labelled PCD
// of a folder through the daemon's pipeline, segments scored against the
// per-point labels, relations against a truth file.
#include <fmt/format.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <regex>
#include <set>

#include "relation_scoring.h"
#include "scenekb/perception/eval/evaluation.h"
#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/pipeline.h"

namespace scenekb::perception {
namespace {

namespace fs = std::filesystem;

// A segment and a truth object with more than half of one inside the other.
constexpr double kPartFraction = 0.5;
// ... and that piece at least this share of the other (over-segmentation).
constexpr double kPieceFraction = 0.1;

cv::Scalar PaletteColor(int k) {
  static const cv::Scalar kColors[] = {{60, 60, 230},  {60, 200, 60},  {230, 120, 40},
                                       {40, 220, 230}, {230, 60, 200}, {200, 200, 40},
                                       {130, 60, 160}, {40, 140, 250}};
  return kColors[((k % 8) + 8) % 8];
}

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// The [lo, hi] quantiles of v (v is reordered).
std::pair<double, double> Quantiles(std::vector<double>& v, double lo, double hi) {
  if (v.empty()) return {kNaN, kNaN};
  const size_t i = static_cast<size_t>(lo * (v.size() - 1));
  const size_t j = static_cast<size_t>(hi * (v.size() - 1));
  std::nth_element(v.begin(), v.begin() + long(i), v.end());
  const double a = v[i];
  std::nth_element(v.begin(), v.begin() + long(j), v.end());
  return {a, v[j]};
}

// Labelled points of one capture, camera frame: object id -> points (with
// their pixel), and the table's.
struct LabelledPoints {
  std::map<int, std::vector<std::pair<cv::Point, Eigen::Vector3d>>> objects;
  std::vector<Eigen::Vector3d> table;
};

LabelledPoints CollectLabelled(const Frame& frame, const cv::Mat& labels) {
  LabelledPoints out;
  for (int v = 0; v < labels.rows; ++v) {
    const int32_t* lr = labels.ptr<int32_t>(v);
    for (int u = 0; u < labels.cols; ++u) {
      const int l = lr[u];
      if (l <= 0) continue;
      const double z = DepthAt(frame.depth, u, v);
      if (!std::isfinite(z)) continue;
      const Eigen::Vector3d p = frame.intrinsics.Unproject(u, v, z);
      if (l < 10) {
        out.table.push_back(p);
      } else if (l / 10 >= 2) {
        out.objects[l / 10].emplace_back(cv::Point(u, v), p);
      }
    }
  }
  return out;
}

// Each labelled object as the segmenter's detection of it would be: mask,
// image box, the 1st-99th percentile box of its points in the support frame.
std::vector<Detection> LabelledDetections(const Frame& frame, const LabelledPoints& pts,
                                          const SupportPlane& support) {
  std::vector<Detection> out;
  int id = 0;
  for (const auto& [oid, points] : pts.objects) {
    if (points.size() < 50) continue;  // a few stray labelled pixels
    Detection d;
    d.source = DetectionSource::kSegmentation;
    d.similarity = 1.0;
    d.mask = cv::Mat::zeros(frame.intrinsics.height, frame.intrinsics.width, CV_8UC1);
    std::array<std::vector<double>, 3> axes;
    Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
    for (const auto& [px, p] : points) {
      d.mask.at<uint8_t>(px) = 255;
      const Eigen::Vector3d q = support.support_T_camera * p;
      for (int k = 0; k < 3; ++k) axes[k].push_back(q[k]);
      centroid += p;
    }
    d.bbox = cv::boundingRect(d.mask);
    Eigen::Vector3d lo, hi;
    for (int k = 0; k < 3; ++k) std::tie(lo[k], hi[k]) = Quantiles(axes[k], 0.01, 0.99);
    d.has_box = true;
    d.box.center = (lo + hi) / 2;
    d.box.size = hi - lo;
    d.position_world = frame.world_T_camera * (centroid / double(points.size()));
    d.segment_id = ++id;
    out.push_back(std::move(d));
  }
  return out;
}

// Least-squares plane n.p + d = 0 through the table points (n towards the
// camera), refitted three times on the points within 1 cm.
bool FitTable(const std::vector<Eigen::Vector3d>& table, Eigen::Vector3d* n, double* d) {
  std::vector<const Eigen::Vector3d*> use;
  for (const auto& p : table) use.push_back(&p);
  for (int it = 0; it < 4; ++it) {
    if (use.size() < 100) return false;
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (const auto* p : use) c += *p;
    c /= double(use.size());
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (const auto* p : use) cov += (*p - c) * (*p - c).transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
    *n = es.eigenvectors().col(0);
    *d = -n->dot(c);
    if (*d < 0) *n = -*n, *d = -*d;
    use.clear();
    for (const auto& p : table) {
      if (std::abs(n->dot(p) + *d) < 0.01) use.push_back(&p);
    }
  }
  return true;
}

// Labelled extents (evaluation.h "Sizes") of every object the truth puts on
// the table or on something: id -> (long, short, height); height NaN when
// its base is not labelled one way.
std::map<int, Eigen::Vector3d> LabelledExtents(const LabelledPoints& pts,
                                               const TruthRelationsLabel& rel) {
  std::map<int, Eigen::Vector3d> out;
  Eigen::Vector3d n;
  double d = 0;
  if (!FitTable(pts.table, &n, &d)) return out;
  Eigen::Vector3d e1 = n.cross(Eigen::Vector3d::UnitX());
  if (e1.norm() < 1e-6) e1 = n.cross(Eigen::Vector3d::UnitY());
  e1.normalize();
  const Eigen::Vector3d e2 = n.cross(e1);
  std::map<int, double> top;
  std::map<int, Eigen::Vector2d> footprint;
  for (const auto& [oid, points] : pts.objects) {
    if (points.size() < 50) continue;
    std::vector<double> h;
    std::vector<cv::Point2f> xy;
    for (const auto& [px, p] : points) {
      h.push_back(n.dot(p) + d);
      xy.emplace_back(float(e1.dot(p)), float(e2.dot(p)));
    }
    top[oid] = Quantiles(h, 0.02, 0.98).second;
    const cv::RotatedRect r = cv::minAreaRect(xy);
    const double a = r.angle * M_PI / 180;
    const Eigen::Vector2d ax(std::cos(a), std::sin(a)), ay(-std::sin(a), std::cos(a));
    std::vector<double> s, t;
    for (const cv::Point2f& q : xy) {
      s.push_back(ax.x() * q.x + ax.y() * q.y);
      t.push_back(ay.x() * q.x + ay.y() * q.y);
    }
    const auto [s0, s1] = Quantiles(s, 0.01, 0.99);
    const auto [t0, t1] = Quantiles(t, 0.01, 0.99);
    footprint[oid] = Eigen::Vector2d(std::max(s1 - s0, t1 - t0), std::min(s1 - s0, t1 - t0));
  }
  std::set<std::string> on_table(rel.on_support.begin(), rel.on_support.end());
  std::map<std::string, double> support_top;  // top id -> highest support's top
  for (const auto& [a, b] : rel.on) {
    const int bi = std::atoi(b.c_str());
    if (!top.count(bi)) continue;
    auto [it, added] = support_top.emplace(a, top[bi]);
    if (!added) it->second = std::max(it->second, top[bi]);
  }
  for (const auto& [oid, fp] : footprint) {
    const std::string id = std::to_string(oid);
    const bool table = on_table.count(id) > 0, on = support_top.count(id) > 0;
    if (!table && !on) continue;
    double height = kNaN;
    if (table && !on) height = top[oid];
    if (on && !table) height = top[oid] - support_top[id];
    out[oid] = Eigen::Vector3d(fp.x(), fp.y(), height);
  }
  return out;
}

// The measured sizes of the believed objects matched to labelled ones.
std::vector<RealSize> MeasuredSizes(const WorldModel& world, const Frame& frame,
                                    const FrameLabel& label,
                                    const std::map<int, Eigen::Vector3d>& truth) {
  std::vector<RealSize> out;
  SequenceOptions so;
  so.scenario = Scenario::kTabletop;
  const std::vector<std::string> names = eval_internal::MatchBelieved(world, frame, label, so);
  const std::vector<const TrackedObject*> believed = world.Believed();
  for (size_t b = 0; b < names.size(); ++b) {
    if (names[b].empty()) continue;
    auto it = truth.find(std::atoi(names[b].c_str()));
    if (it == truth.end()) continue;
    const TrackedObject& o = *believed[b];
    Eigen::Vector2d f =
        o.has_footprint ? o.reported_footprint : Eigen::Vector2d(o.reported_box.size.head<2>());
    if (f.x() < f.y()) std::swap(f.x(), f.y());
    out.push_back({it->first, it->second, Eigen::Vector3d(f.x(), f.y(), o.reported_box.size.z())});
  }
  return out;
}

}  // namespace

double MedianSizeError(const std::vector<RealSize>& sizes, int k) {
  std::vector<double> e;
  for (const RealSize& s : sizes) {
    if (std::isfinite(s.truth[k])) e.push_back(std::abs(s.measured[k] - s.truth[k]));
  }
  if (e.empty()) return kNaN;
  std::nth_element(e.begin(), e.begin() + long(e.size() / 2), e.end());
  if (e.size() % 2) return e[e.size() / 2];
  const double upper = e[e.size() / 2];
  return (upper + *std::max_element(e.begin(), e.begin() + long(e.size() / 2))) / 2;
}

std::string OsdCategory(const std::string& file_name) {
  static const std::regex re(R"((learn|test)(\d+)\.pcd$)");
  std::smatch m;
  if (!std::regex_search(file_name, m, re)) return "other";
  const int n = std::stoi(m[2]);
  if (m[1] == "learn") {
    if (n <= 16) return "boxes";
    if (n <= 24) return "stacked";
    if (n <= 32) return "occluded";
    if (n <= 44) return "cylindric";
    return "other";
  }
  // OSD test split: boxes 0-15, stacked 16-23 (SOURCE.md), mixed 43-54,
  // complex 55-65; 24-42 hold the occluded and cylindric scenes.
  if (n <= 15) return "boxes";
  if (n <= 23) return "stacked";
  if (n <= 42) return "occluded/cylindric";
  if (n <= 54) return "mixed";
  return "complex";
}

void MirrorCapture(PcdFrame* capture) {
  Frame& f = capture->frame;
  if (!f.color.empty()) cv::flip(f.color, f.color, 1);
  if (!f.depth.empty()) cv::flip(f.depth, f.depth, 1);
  if (!capture->labels.empty()) cv::flip(capture->labels, capture->labels, 1);
  const int w = !f.depth.empty() ? f.depth.cols : f.intrinsics.width;
  f.intrinsics.cx = (w - 1) - f.intrinsics.cx;
}

void MirrorLabel(FrameLabel* label, int width) {
  for (TruthObject& o : label->objects) {
    if (o.bbox.area() > 0) o.bbox.x = width - o.bbox.x - o.bbox.width;
    // (World boxes: a PCD capture's world frame is its camera frame.)
    if (o.has_box) o.box.center.x() = -o.box.center.x();
  }
  if (!label->labels.empty()) cv::flip(label->labels, label->labels, 1);
}

namespace {
// m shifted by (dx, dy): out(u, v) = m(u + dx, v + dy), `fill` where that is
// outside m.
void ShiftMat(cv::Mat& m, int dx, int dy, const cv::Scalar& fill) {
  if (m.empty() || (dx == 0 && dy == 0)) return;
  cv::Mat out(m.size(), m.type(), fill);
  const int w = m.cols - std::abs(dx), h = m.rows - std::abs(dy);
  if (w > 0 && h > 0) {
    m(cv::Rect(std::max(dx, 0), std::max(dy, 0), w, h))
        .copyTo(out(cv::Rect(std::max(-dx, 0), std::max(-dy, 0), w, h)));
  }
  m = out;
}
}  // namespace

void ShiftCapture(PcdFrame* capture, int dx, int dy) {
  Frame& f = capture->frame;
  ShiftMat(f.color, dx, dy, cv::Scalar(0, 0, 0));
  ShiftMat(f.depth, dx, dy, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  ShiftMat(capture->labels, dx, dy, cv::Scalar(0));
  f.intrinsics.cx -= dx;
  f.intrinsics.cy -= dy;
}

void ShiftLabel(FrameLabel* label, int dx, int dy) {
  for (TruthObject& o : label->objects) {
    if (o.bbox.area() > 0) o.bbox -= cv::Point(dx, dy);
  }
  ShiftMat(label->labels, dx, dy, cv::Scalar(0));
}

Result<RealSuiteResult> RunRealSuite(const RealSuiteOptions& options) {
  if (options.shift_x < 0 || options.shift_x > 7 || options.shift_y < 0 || options.shift_y > 7) {
    return Status::InvalidArgument("real suite: shifts must be in 0..7 pixels");
  }
  auto source = PcdSource::Open(options.data_dir, options.read);
  if (!source.ok()) return source.status();
  TruthFile truth;
  if (!options.relations_file.empty()) {
    auto t = LoadTruthFile(options.relations_file);
    if (!t.ok()) return t.status();
    truth = std::move(t).value();
  }
  if (!options.png_dir.empty()) {
    std::error_code ec;
    fs::create_directories(options.png_dir, ec);
    if (ec) return Status::IoError(fmt::format("{}: {}", options.png_dir, ec.message()));
  }
  RealSuiteResult result;
  result.relation_order = {"on", "on_table", "clear", "near"};
  for (int index = 0;; ++index) {
    auto pf = (*source)->NextPcd();
    if (pf.status().code() == Status::Code::kEndOfStream) break;
    if (!pf.ok()) return pf.status();
    if (pf->labels.empty()) continue;  // not labelled
    ShiftCapture(&*pf, options.shift_x, options.shift_y);
    if (options.mirror) MirrorCapture(&*pf);
    const Frame& frame = pf->frame;
    RealScene scene;
    scene.file = fs::path(frame.name).filename().string();
    scene.category = OsdCategory(scene.file);

    SequenceOptions so;
    so.scenario = Scenario::kTabletop;
    so.independent = true;
    so.repeat = options.repeat;
    auto ev = SequenceEvaluator::Create(so);
    if (!ev.ok()) return ev.status();
    const TruthFileFrame* tf = truth.frames.empty() ? nullptr : FindTruthFrame(truth, -1, frame);
    TruthFileFrame moved;
    if (tf && (options.mirror || options.shift_x || options.shift_y)) {
      moved = *tf;
      ShiftLabel(&moved.label, options.shift_x, options.shift_y);
      if (options.mirror) MirrorLabel(&moved.label, frame.depth.cols);
      tf = &moved;
    }
    const auto t0 = std::chrono::steady_clock::now();
    if (Status st = (*ev)->Add(frame, tf ? &tf->label : nullptr); !st.ok()) return st;
    scene.ms_per_frame =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() /
        options.repeat;
    const SequenceResult seq = (*ev)->Finish();
    if (tf && tf->label.relations.labelled) {
      scene.relations_scored = true;
      scene.relation_counts = seq.relation_counts;
      scene.relation_errors = seq.relation_errors;
    }
    const StepResult* step = (*ev)->last_step();
    static const std::vector<Segment> kNone;
    const std::vector<Segment>& segs = step ? step->segmentation.segments : kNone;
    scene.has_support = step && step->segmentation.has_support;
    if (step) scene.segmentation_ms = step->timings.segmentation_ms;

    if (tf && tf->label.relations.labelled) {
      const LabelledPoints pts = CollectLabelled(frame, pf->labels);
      const std::map<int, Eigen::Vector3d> extents = LabelledExtents(pts, tf->label.relations);
      scene.sizes = MeasuredSizes((*ev)->world(), frame, tf->label, extents);
      if (options.truth_masks && scene.has_support) {
        // The labelled masks through the world model (evaluation.h "Truth masks").
        auto world = WorldModel::Create(PipelineConfig::For(Scenario::kTabletop).world);
        if (!world.ok()) return world.status();
        WorldModelInput in;
        in.frame = &frame;
        in.support = step->segmentation.support;
        in.detections = LabelledDetections(frame, pts, step->segmentation.support);
        for (int k = 0; k < options.repeat; ++k) {
          in.step = k;
          if (Status st = world->Update(in); !st.ok()) return st;
        }
        SequenceOptions so;
        so.scenario = Scenario::kTabletop;
        scene.truth_relations_scored = true;
        eval_internal::ScoreBelievedRelations(*world, frame, tf->label, so, result.relation_order,
                                              &scene.truth_relation_counts,
                                              &scene.truth_relation_errors);
        scene.truth_sizes = MeasuredSizes(*world, frame, tf->label, extents);
      }
    }

    // Truth objects (label // 10 >= 2) and the overlap table.
    std::map<int, int> object_of;  // object id -> row
    std::vector<int> object_ids, object_px;
    const cv::Mat& lab = pf->labels;
    cv::Mat seg_of(lab.size(), CV_32SC1, cv::Scalar(-1));
    for (size_t k = 0; k < segs.size(); ++k) seg_of.setTo(cv::Scalar(int(k)), segs[k].mask);
    std::vector<int> seg_px(segs.size(), 0);
    std::vector<std::vector<int>> inter;  // [object][segment]
    for (int v = 0; v < lab.rows; ++v) {
      const int32_t* lr = lab.ptr<int32_t>(v);
      const int32_t* sr = seg_of.ptr<int32_t>(v);
      for (int u = 0; u < lab.cols; ++u) {
        const int s = sr[u];
        if (s >= 0) ++seg_px[s];
        const int id = lr[u] / 10;
        if (id < 2) continue;
        auto [it, added] = object_of.emplace(id, int(object_ids.size()));
        if (added) {
          object_ids.push_back(id);
          object_px.push_back(0);
          inter.emplace_back(segs.size(), 0);
        }
        ++object_px[it->second];
        if (s >= 0) ++inter[it->second][s];
      }
    }
    const int no = int(object_ids.size()), ns = int(segs.size());
    std::vector<char> seg_matched(ns, 0);
    std::vector<int> best_seg(no, -1);
    for (int o = 0; o < no; ++o) {
      RealObject ro;
      ro.id = object_ids[o];
      ro.pixels = object_px[o];
      int pieces = 0;
      for (int s = 0; s < ns; ++s) {
        const int i = inter[o][s];
        const double iou = double(i) / (object_px[o] + seg_px[s] - i);
        if (iou > ro.best_iou) ro.best_iou = iou, best_seg[o] = s;
        pieces += seg_px[s] > 0 && i > kPartFraction * seg_px[s] && i > kPieceFraction * object_px[o];
      }
      // IoU >= 0.5 pairs are one-to-one (masks are disjoint on both sides).
      ro.found = ro.best_iou >= options.min_iou;
      if (ro.found) seg_matched[best_seg[o]] = 1;
      ro.over_segmented = !ro.found && pieces >= 2;
      scene.over += ro.over_segmented;
      scene.objects.push_back(ro);
    }
    for (int s = 0; s < ns; ++s) {
      int covered = 0;
      for (int o = 0; o < no; ++o) covered += inter[o][s] > kPartFraction * object_px[o];
      scene.under += covered >= 2;
      scene.segments += 1;
      scene.correct += seg_matched[s];
    }

    const bool missed = scene.correct < scene.segments ||
                        std::any_of(scene.objects.begin(), scene.objects.end(),
                                    [](const RealObject& o) { return !o.found; });
    if (missed && !options.png_dir.empty()) {
      cv::Mat img = frame.color.clone();
      for (int s = 0; s < ns; ++s) {
        cv::Mat overlay = img.clone();
        overlay.setTo(PaletteColor(s), segs[s].mask);
        cv::addWeighted(overlay, 0.45, img, 0.55, 0, img);
      }
      for (int o = 0; o < no; ++o) {
        cv::Mat m = cv::Mat(lab.size(), CV_8UC1, cv::Scalar(0));
        for (int v = 0; v < lab.rows; ++v) {
          const int32_t* lr = lab.ptr<int32_t>(v);
          uint8_t* mr = m.ptr<uint8_t>(v);
          for (int u = 0; u < lab.cols; ++u) mr[u] = lr[u] / 10 == object_ids[o] ? 255 : 0;
        }
        std::vector<std::vector<cv::Point>> contours;
        cv::findContours(m, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
        const bool found = scene.objects[o].found;
        const cv::Scalar c = found ? cv::Scalar(0, 200, 0) : cv::Scalar(0, 0, 255);
        cv::drawContours(img, contours, -1, c, 2);
        const cv::Rect r = cv::boundingRect(m);
        cv::putText(img, fmt::format("{} {:.2f}", object_ids[o], scene.objects[o].best_iou),
                    r.tl() + cv::Point(2, -3), cv::FONT_HERSHEY_SIMPLEX, 0.45, c, 1, cv::LINE_AA);
      }
      for (int s = 0; s < ns; ++s) {
        cv::putText(img, fmt::format("s{}", segs[s].id), segs[s].bbox.br() - cv::Point(24, 4),
                    cv::FONT_HERSHEY_SIMPLEX, 0.45, PaletteColor(s), 1, cv::LINE_AA);
      }
      cv::putText(img,
                  fmt::format("{}: truth outline (green found, red missed), segments filled{}",
                              scene.file, scene.has_support ? "" : "; NO SUPPORT PLANE"),
                  {6, 16}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {255, 255, 255}, 1, cv::LINE_AA);
      const std::string out =
          (fs::path(options.png_dir) / (fs::path(scene.file).stem().string() + "_miss.png"))
              .string();
      if (!cv::imwrite(out, img)) return Status::IoError(out + ": cannot write PNG");
      scene.png = out;
    }
    result.scenes.push_back(std::move(scene));
  }
  if (result.scenes.empty()) {
    return Status::NotFound(options.data_dir + ": no labelled PCD captures");
  }
  // Per category and total.
  auto add = [&](RealTotals& t, const RealScene& s) {
    ++t.scenes;
    t.no_support += !s.has_support;
    for (const RealObject& o : s.objects) {
      ++t.objects;
      t.found += o.found;
      t.iou_sum += o.best_iou;
    }
    t.segments += s.segments;
    t.correct += s.correct;
    t.over += s.over;
    t.under += s.under;
    t.ms_sum += s.ms_per_frame;
    t.segmentation_ms_sum += s.segmentation_ms;
    if (s.relations_scored) {
      ++t.relation_scenes;
      for (const auto& [rel, c] : s.relation_counts) {
        const std::string name = rel == "on_ground" ? "on_table" : rel;
        Counts& d = t.relations[name];
        d.tp += c.tp, d.fp += c.fp, d.fn += c.fn;
      }
    }
    for (const auto& [rel, c] : s.truth_relation_counts) {
      Counts& d = t.truth_relations[rel];
      d.tp += c.tp, d.fp += c.fp, d.fn += c.fn;
    }
    t.sizes.insert(t.sizes.end(), s.sizes.begin(), s.sizes.end());
    t.truth_sizes.insert(t.truth_sizes.end(), s.truth_sizes.begin(), s.truth_sizes.end());
  };
  for (const RealScene& s : result.scenes) {
    if (!result.categories.count(s.category)) result.category_order.push_back(s.category);
    add(result.categories[s.category], s);
    add(result.total, s);
  }
  static const std::vector<std::string> kOrder = {"boxes",   "stacked", "occluded",
                                                  "cylindric", "occluded/cylindric", "mixed",
                                                  "complex", "other"};
  std::sort(result.category_order.begin(), result.category_order.end(),
            [](const std::string& a, const std::string& b) {
              return std::find(kOrder.begin(), kOrder.end(), a) <
                     std::find(kOrder.begin(), kOrder.end(), b);
            });
  return result;
}

std::string RealTableMarkdown(const RealSuiteResult& r) {
  std::string s =
      "| category | scenes | objects | recall | precision | mean best IoU | over | under | no "
      "plane | ms/frame | seg ms |";
  for (const auto& rel : r.relation_order) s += fmt::format(" {} P/R/F |", rel);
  s += "\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|";
  for (size_t k = 0; k < r.relation_order.size(); ++k) s += "---|";
  s += "\n";
  auto row = [&](const std::string& name, const RealTotals& t) {
    s += fmt::format("| {} | {} | {} | {:.3f} | {:.3f} | {:.3f} | {} | {} | {} | {:.1f} | {:.1f} |",
                     name, t.scenes, t.objects, t.recall(), t.precision(), t.mean_iou(), t.over,
                     t.under, t.no_support, t.scenes ? t.ms_sum / t.scenes : 0.0,
                     t.scenes ? t.segmentation_ms_sum / t.scenes : 0.0);
    for (const auto& rel : r.relation_order) {
      auto it = t.relations.find(rel);
      if (it == t.relations.end() || t.relation_scenes == 0) {
        s += " - |";
      } else {
        const Counts& c = it->second;
        s += fmt::format(" {:.2f}/{:.2f}/{:.2f} |", c.precision(), c.recall(), c.f_score());
      }
    }
    s += "\n";
  };
  for (const auto& c : r.category_order) row(c, r.categories.at(c));
  row("**total**", r.total);

  // Relations: segmenter vs labelled masks; sizes.
  s += "\nRelations from the segments (seg) and from the labelled masks (masks), P/R/F:\n\n"
       "| category |";
  for (const auto& rel : r.relation_order) s += fmt::format(" {} seg | {} masks |", rel, rel);
  s += "\n|---|";
  for (size_t k = 0; k < 2 * r.relation_order.size(); ++k) s += "---|";
  s += "\n";
  auto prf = [](const std::map<std::string, Counts>& m, const std::string& rel) -> std::string {
    auto it = m.find(rel);
    if (it == m.end() || !it->second.has_f_score()) return "-";
    const Counts& c = it->second;
    return fmt::format("{:.2f}/{:.2f}/{:.2f}", c.precision(), c.recall(), c.f_score());
  };
  auto rel_row = [&](const std::string& name, const RealTotals& t) {
    s += "| " + name + " |";
    for (const auto& rel : r.relation_order) {
      s += " " + prf(t.relations, rel) + " | " + prf(t.truth_relations, rel) + " |";
    }
    s += "\n";
  };
  for (const auto& c : r.category_order) rel_row(c, r.categories.at(c));
  rel_row("**total**", r.total);

  s += "\nMedian size error (cm) against the labelled extents, long / short / height (objects):\n\n"
       "| category | segments | labelled masks |\n|---|---|---|\n";
  auto med = [](const std::vector<RealSize>& v) -> std::string {
    if (v.empty()) return "-";
    return fmt::format("{:.1f} / {:.1f} / {:.1f} ({})", 100 * MedianSizeError(v, 0),
                       100 * MedianSizeError(v, 1), 100 * MedianSizeError(v, 2), v.size());
  };
  auto size_row = [&](const std::string& name, const RealTotals& t) {
    s += fmt::format("| {} | {} | {} |\n", name, med(t.sizes), med(t.truth_sizes));
  };
  for (const auto& c : r.category_order) size_row(c, r.categories.at(c));
  size_row("**total**", r.total);
  return s;
}

}  // namespace scenekb::perception
