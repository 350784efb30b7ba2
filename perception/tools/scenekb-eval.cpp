// scenekb-eval: runs the pipeline on rendered scenario suites and prints the
// paper's experiments (§4) as markdown tables (evaluation.h):
//   relations  Tables 2/4: P/R/F per relation over N on, N near, N no-relation scenes
//   unknown    Tables 1/3: shape/color confusion of unknown objects (models of the
//              paper's known objects trained from rendered views)
//   moving     Tables 5/6: per-object LINE-MOD type and LINE-MOD&HS color detection
//              counts over a moving-robot run and the final interpretation
// With --out DIR the tables are written as .md files; --png DIR (default: the
// --out DIR) gets a PNG figure per table (bar chart / heat maps) and annotated
// frames (segments, detections, believed facts).
//
// Labelled real sequences: --source SPEC --truth FILE runs the pipeline over
// the source's frames and scores the frames the truth file labels (relations;
// types/colors when labelled). The truth file format is documented in
// evaluation.h ("Truth files") and in --help; mOSD's relations.json reads as
// is (every scene its own capture).
#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <iterator>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "scenekb/perception/eval/evaluation.h"
#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sources.h"
#include "scenekb/perception/world/segment_match.h"
#include "tool_cli.h"

using namespace scenekb::perception;

namespace {

constexpr const char* kTruthHelp = R"HELP(
Truth file (--truth FILE), JSON; one entry per labelled frame:
  {"scenario": "tabletop"|"ground",      (optional)
   "independent": false,                 (true: every frame is its own scene)
   "frames": [                           (or "scenes": implies independent)
     {"frame": 0 | "file": "x.pcd" | "timestamp": 1305031102.175,
      "objects": [{"id": "a", "type": "cylinder", "shape": "cylinder", "color": "red",
                   "bbox_xyxy": [x0, y0, x1, y1] | "bbox": [x, y, w, h]}],
      "on": [["top", "bottom"]], "near": [["a", "b"]], "clear": ["a"],
      "on_table": ["a"] | "on_ground": ["a"], "stable": ["a"],
      "uncertain": ["on(a,b)"]}]}
  Relation keys that are missing are not scored; objects are matched to the
  believed objects by image box (the believed box projected, IoU >= 0.3).
  Example: --source pcd:/work/shared/data/mosd --truth /work/shared/data/mosd/relations.json
)HELP";

bool WriteText(const std::string& path, const std::string& text) {
  std::ofstream f(path);
  f << text;
  return bool(f);
}

void Label(cv::Mat& img, const std::string& text, cv::Point at, double scale = 0.45,
           cv::Scalar color = {0, 0, 0}) {
  cv::putText(img, text, at, cv::FONT_HERSHEY_SIMPLEX, scale, color, 1, cv::LINE_AA);
}

// Grouped bar chart: precision, recall, F-score per relation.
cv::Mat RelationChart(const std::vector<std::string>& order,
                      const std::map<std::string, Counts>& counts, const std::string& title) {
  const int w = 720, h = 420, left = 60, bottom = 60, top = 50;
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  const cv::Scalar colors[3] = {{200, 120, 40}, {60, 160, 60}, {40, 40, 200}};
  const char* names[3] = {"precision", "recall", "F-score"};
  int plot_h = h - bottom - top;
  cv::line(img, {left, h - bottom}, {w - 20, h - bottom}, {0, 0, 0}, 1);
  cv::line(img, {left, top}, {left, h - bottom}, {0, 0, 0}, 1);
  for (int t = 0; t <= 4; ++t) {
    int y = h - bottom - plot_h * t / 4;
    cv::line(img, {left - 4, y}, {w - 20, y}, {220, 220, 220}, 1);
    Label(img, fmt::format("{:.2f}", t / 4.0), {8, y + 4}, 0.4);
  }
  int groups = int(order.size());
  int gw = (w - left - 30) / std::max(groups, 1);
  for (int g = 0; g < groups; ++g) {
    auto it = counts.find(order[g]);
    if (it != counts.end()) {
      const Counts& c = it->second;
      double v[3] = {c.precision(), c.recall(), c.f_score()};
      bool defined[3] = {c.has_precision(), c.has_recall(), c.has_f_score()};
      for (int k = 0; k < 3; ++k) {
        int x0 = left + g * gw + 10 + k * (gw - 20) / 3;
        int x1 = x0 + (gw - 20) / 3 - 4;
        if (!defined[k]) {  // nothing measured: no bar, not a full one
          Label(img, "n/a", {x0, h - bottom - 10}, 0.4);
          continue;
        }
        int y = h - bottom - int(plot_h * v[k]);
        cv::rectangle(img, {x0, y}, {x1, h - bottom}, colors[k], cv::FILLED);
      }
    } else {
      Label(img, "n/a", {left + g * gw + 30, h - bottom - 10});
    }
    Label(img, order[g], {left + g * gw + 10, h - bottom + 20}, 0.5);
  }
  for (int k = 0; k < 3; ++k) {
    cv::rectangle(img, {left + k * 130, 15}, {left + k * 130 + 14, 29}, colors[k], cv::FILLED);
    Label(img, names[k], {left + k * 130 + 20, 28}, 0.5);
  }
  Label(img, title, {w - 260, 28}, 0.5);
  return img;
}

// Heat map of counts: one row per object, column groups separated by a gap;
// the cell shade is the count over the row's total in its group, the count is
// printed; `extra` (optional) is a last text column.
struct HeatGroup {
  std::string title;
  std::vector<std::string> columns;
  std::vector<std::vector<int>> values;  // [row][column]
};
cv::Mat HeatMap(const std::string& title, const std::vector<std::string>& rows,
                const std::vector<HeatGroup>& groups, const std::string& extra_title = "",
                const std::vector<std::string>& extra = {}) {
  const int cell_w = 62, cell_h = 28, row_label_w = 170, top = 95, gap = 20;
  const int extra_w = extra.empty() ? 0 : 130;
  int cols = 0;
  for (const auto& g : groups) cols += int(g.columns.size());
  const int w = row_label_w + cols * cell_w + gap * int(groups.size()) + extra_w + 20;
  const int h = top + int(rows.size()) * cell_h + 20;
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  Label(img, title, {10, 22}, 0.55);
  for (size_t r = 0; r < rows.size(); ++r) {
    Label(img, rows[r], {8, top + int(r) * cell_h + 19}, 0.45);
  }
  int x = row_label_w;
  for (const auto& g : groups) {
    Label(img, g.title, {x, 50}, 0.5);
    for (size_t c = 0; c < g.columns.size(); ++c) {
      std::string name = g.columns[c].substr(0, 9);
      Label(img, name, {x + int(c) * cell_w + 3, top - 10}, 0.38);
    }
    for (size_t r = 0; r < rows.size() && r < g.values.size(); ++r) {
      int total = 0;
      for (int v : g.values[r]) total += v;
      for (size_t c = 0; c < g.columns.size() && c < g.values[r].size(); ++c) {
        const int v = g.values[r][c];
        const double f = total > 0 ? double(v) / total : 0.0;
        const cv::Scalar shade(255 - 200 * f, 255 - 120 * f, 255 - 30 * f);  // white -> orange-red
        cv::Rect cell(x + int(c) * cell_w, top + int(r) * cell_h, cell_w - 2, cell_h - 2);
        cv::rectangle(img, cell, shade, cv::FILLED);
        Label(img, std::to_string(v), {cell.x + 6, cell.y + 19}, 0.45,
              f > 0.6 ? cv::Scalar(255, 255, 255) : cv::Scalar(0, 0, 0));
      }
    }
    x += int(g.columns.size()) * cell_w + gap;
  }
  if (!extra.empty()) {
    Label(img, extra_title, {x, 50}, 0.5);
    for (size_t r = 0; r < rows.size() && r < extra.size(); ++r) {
      Label(img, extra[r], {x, top + int(r) * cell_h + 19}, 0.45, {120, 40, 0});
    }
  }
  return img;
}

cv::Mat UnknownFigure(const UnknownSuiteResult& r, const std::string& sname) {
  HeatGroup shape{"shape", r.shape_columns, {}}, color{"color", r.color_columns, {}};
  shape.columns.push_back("missed");
  std::vector<std::string> rows, truth;
  for (const auto& o : r.objects) {
    rows.push_back(o);
    truth.push_back(r.truth_shape.at(o) + "/" + r.truth_color.at(o));
    std::vector<int> sv, cv_;
    for (const auto& c : r.shape_columns) {
      auto it = r.shapes.find(o);
      sv.push_back(it == r.shapes.end() || !it->second.count(c) ? 0 : it->second.at(c));
    }
    sv.push_back(r.missed.at(o));
    for (const auto& c : r.color_columns) {
      auto it = r.colors.find(o);
      cv_.push_back(it == r.colors.end() || !it->second.count(c) ? 0 : it->second.at(c));
    }
    shape.values.push_back(sv);
    color.values.push_back(cv_);
  }
  return HeatMap(fmt::format("Unknown objects ({}): trials per reasoned shape and color", sname),
                 rows, {shape, color}, "truth", truth);
}

cv::Mat CountFigure(const SequenceResult& r, bool types) {
  HeatGroup g{types ? "LINE-MOD type detections" : "LINE-MOD&HS color detections",
              types ? r.type_columns : r.color_columns,
              {}};
  std::vector<std::string> rows, interp;
  for (const auto& o : r.objects) {
    rows.push_back(o.id);
    const auto& counts = types ? o.type_counts : o.color_counts;
    std::vector<int> v;
    for (const auto& c : g.columns) v.push_back(counts.count(c) ? counts.at(c) : 0);
    g.values.push_back(v);
    interp.push_back(!o.believed ? "-" : types ? o.believed_type : o.believed_color);
  }
  return HeatMap(types ? "Moving run: types (Table 5)" : "Moving run: colors (Table 6)", rows, {g},
                 "interpretation", interp);
}

// Text labels placed so that none overlaps another: each tries its wanted
// spot, then steps up (and then down) by a line until it is free.
class LabelPlacer {
 public:
  explicit LabelPlacer(cv::Size image) : image_(image) {}
  void Put(cv::Mat& img, const std::string& text, cv::Point want, double scale,
           cv::Scalar color) {
    int base = 0;
    const cv::Size sz = cv::getTextSize(text, cv::FONT_HERSHEY_SIMPLEX, scale, 1, &base);
    const int step = sz.height + base + 2;
    cv::Rect r;
    for (int k = 0; k < 40; ++k) {
      const int dy = k < 20 ? -k * step : (k - 19) * step;
      const int x = std::clamp(want.x, 0, std::max(0, image_.width - sz.width - 1));
      const int y = std::clamp(want.y + dy, sz.height + 1, image_.height - base - 1);
      r = cv::Rect(x, y - sz.height - 1, sz.width + 2, sz.height + base + 2);
      if (std::none_of(placed_.begin(), placed_.end(),
                       [&](const cv::Rect& p) { return (p & r).area() > 0; })) {
        break;
      }
    }
    placed_.push_back(r);
    const cv::Point at(r.x + 1, r.y + sz.height + 1);
    cv::putText(img, text, at, cv::FONT_HERSHEY_SIMPLEX, scale, {0, 0, 0}, 3, cv::LINE_AA);
    cv::putText(img, text, at, cv::FONT_HERSHEY_SIMPLEX, scale, color, 1, cv::LINE_AA);
  }

 private:
  cv::Size image_;
  std::vector<cv::Rect> placed_;
};

double Number(const Value& v) {
  if (const auto* d = std::get_if<double>(&v)) return *d;
  if (const auto* i = std::get_if<int64_t>(&v)) return static_cast<double>(*i);
  return 0;
}

// Each believed object (position/4, size/4 of the step's facts, world frame)
// and the index of the segment that shows it in this frame (-1: none).
struct DrawnObject {
  std::string id;
  int segment = -1;
};
std::vector<DrawnObject> BelievedSegments(const Frame& frame, const StepResult& step) {
  std::map<std::string, Box3> boxes;
  for (const Fact& f : step.facts) {
    const auto* id = f.args.empty() ? nullptr : std::get_if<Atom>(&f.args[0]);
    if (!id || f.args.size() != 4) continue;
    const Eigen::Vector3d v(Number(f.args[1]), Number(f.args[2]), Number(f.args[3]));
    if (f.name == "position") boxes[id->name].center = v;
    if (f.name == "size") boxes[id->name].size = v;
  }
  std::vector<DrawnObject> out;
  std::vector<Box3> list;
  for (const auto& [id, box] : boxes) {
    out.push_back({id});
    list.push_back(box);
  }
  std::vector<Eigen::Vector3d> centers;
  for (const Segment& s : step.segmentation.segments) centers.push_back(s.center_camera);
  const std::vector<int> seg =
      MatchObjectsToSegments(list, centers, frame.world_T_camera.inverse());
  for (size_t i = 0; i < out.size(); ++i) out[i].segment = seg[i];
  return out;
}

// A frame with the step's segments (outlined, with the KB id of the believed
// object each shows) and detections (and the labelled truth boxes, when
// given) drawn on it, and the believed facts in a panel on its right. No
// label covers another.
cv::Mat Annotate(const Frame& frame, const StepResult& step, const FrameLabel* truth = nullptr) {
  cv::Mat img = frame.color.clone();
  LabelPlacer labels(img.size());
  if (truth) {  // labelled boxes, red, with their ids
    for (const TruthObject& t : truth->objects) {
      if (t.bbox.empty()) continue;
      cv::rectangle(img, t.bbox, {0, 0, 220}, 1);
    }
  }
  const cv::Scalar palette[] = {{0, 255, 255}, {255, 0, 255}, {255, 255, 0}, {0, 128, 255}};
  const auto& segments = step.segmentation.segments;
  for (size_t k = 0; k < segments.size(); ++k) {
    const Segment& s = segments[k];
    if (s.mask.empty()) continue;
    std::vector<std::vector<cv::Point>> contours;
    cv::Mat m = s.mask.clone();
    cv::findContours(m, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
    cv::drawContours(img, contours, -1, palette[k % 4], 2);
  }
  // KB ids first (the most wanted labels get their spot), at the top left of
  // the object's segment.
  for (const DrawnObject& o : BelievedSegments(frame, step)) {
    if (o.segment < 0) continue;
    const cv::Rect& b = segments[o.segment].bbox;
    labels.Put(img, o.id, {b.x + 2, b.y + 16}, 0.55, palette[o.segment % 4]);
  }
  for (const Detection& d : step.detections) {
    if (d.source == DetectionSource::kSegmentation) continue;
    cv::rectangle(
        img, d.bbox,
        d.source == DetectionSource::kLinemodHs ? cv::Scalar(0, 200, 0) : cv::Scalar(0, 140, 255),
        1);
    labels.Put(img,
               fmt::format("{} {} {:.2f}", d.type.empty() ? d.model : d.type,
                           d.color.empty() ? "-" : d.color, d.similarity),
               {d.bbox.x, d.bbox.y - 4}, 0.4, {255, 255, 255});
  }
  if (truth) {
    for (const TruthObject& t : truth->objects) {
      if (t.bbox.empty()) continue;
      labels.Put(img, "truth " + t.id, {t.bbox.x, t.bbox.br().y + 14}, 0.4, {80, 80, 255});
    }
  }
  std::vector<std::string> lines;
  for (const auto& f : step.facts) {
    if (f.name == "on" || f.name == "near" || f.name == "clear" || f.name == "stable" ||
        f.name == "on_table" || f.name == "on_ground" || f.name == "type" || f.name == "color" ||
        f.name == "shape") {
      lines.push_back(f.ToProlog());
    }
  }
  const int columns = std::max(1, int((lines.size() * 14 + img.rows - 30) / (img.rows - 20)));
  cv::Mat out(img.rows, img.cols + 250 * columns, CV_8UC3, cv::Scalar(255, 255, 255));
  img.copyTo(out(cv::Rect(0, 0, img.cols, img.rows)));
  Label(out, fmt::format("step {}: believed facts", step.step), {img.cols + 8, 16}, 0.45,
        {120, 40, 0});
  for (size_t i = 0; i < lines.size(); ++i) {
    int per_column = (img.rows - 30) / 14;
    int c = int(i) / per_column, r = int(i) % per_column;
    Label(out, lines[i], {img.cols + 8 + 250 * c, 32 + 14 * r}, 0.4);
  }
  return out;
}

// The last frame of one generated `on` scene, annotated.
cv::Mat AnnotatedRelationScene(Scenario scenario, uint64_t seed, int frames) {
  std::mt19937_64 rng(seed);
  SceneDescription scene =
      GenerateRelationScene(RelationSceneKind::kOn, scenario, frames, rng, "annotated");
  auto renderer = Renderer::Create(scene);
  if (!renderer.ok()) return {};
  PipelineConfig config = PipelineConfig::For(scenario);
  config.learn_unknown = false;
  auto pipe = Pipeline::Create(config);
  if (!pipe.ok()) return {};
  cv::Mat img;
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    RenderedFrame rf = (*renderer)->Render(i);
    auto step = (*pipe)->Process(rf.frame, i);
    if (step.ok()) img = Annotate(rf.frame, *step);
  }
  return img;
}

struct Outputs {
  std::string md_dir, png_dir;
  int rc = 0;
  void Table(const std::string& base, const std::string& text) {
    std::cout << text << "\n";
    if (!md_dir.empty() && !WriteText(md_dir + "/" + base + ".md", text)) {
      std::cerr << "scenekb-eval: cannot write " << md_dir << "/" << base << ".md\n";
      rc = 2;
    }
  }
  void Png(const std::string& base, const cv::Mat& img) {
    if (png_dir.empty()) return;
    const std::string path = png_dir + "/" + base + ".png";
    if (img.empty() || !cv::imwrite(path, img)) {
      std::cerr << "scenekb-eval: cannot write " << path << "\n";
      rc = 2;
    }
  }
};

bool MakeDir(const std::string& dir) {
  if (dir.empty()) return true;
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) std::cerr << "scenekb-eval: cannot create " << dir << ": " << ec.message() << "\n";
  return !ec;
}

int LabelledSequence(const std::string& source_spec, const std::string& truth_path,
                     const std::string& scenario_opt, const std::string& models, int repeat,
                     bool independent_flag, Outputs& out) {
  auto truth = LoadTruthFile(truth_path);
  if (!truth.ok()) {
    std::cerr << "scenekb-eval: " << truth.status().ToString() << "\n";
    return 2;
  }
  std::string sname = !truth->scenario.empty() ? truth->scenario
                      : scenario_opt == "both" ? "tabletop"
                                               : scenario_opt;
  auto source = OpenSource(source_spec);
  if (!source.ok()) {
    std::cerr << "scenekb-eval: " << source.status().ToString() << "\n";
    return 2;
  }
  SequenceOptions so;
  so.scenario = sname == "ground" ? Scenario::kGround : Scenario::kTabletop;
  so.models_dir = models;
  so.independent = truth->independent || independent_flag;
  so.repeat = repeat;
  auto ev = SequenceEvaluator::Create(so);
  if (!ev.ok()) {
    std::cerr << "scenekb-eval: " << ev.status().ToString() << "\n";
    return 2;
  }
  int index = 0, bad = 0;
  cv::Mat annotated;
  for (;;) {
    auto frame = (*source)->Next();
    if (!frame.ok()) {
      if (frame.status().code() == scenekb::Status::Code::kEndOfStream) break;
      std::cerr << "scenekb-eval: skipped: " << frame.status().ToString() << "\n";
      ++bad;
      ++index;
      continue;
    }
    const TruthFileFrame* tf = FindTruthFrame(*truth, index, *frame);
    if (scenekb::Status st = (*ev)->Add(*frame, tf ? &tf->label : nullptr); !st.ok()) {
      std::cerr << "scenekb-eval: " << st.ToString() << "\n";
      return 2;
    }
    if (tf && (*ev)->last_step()) annotated = Annotate(*frame, *(*ev)->last_step(), &tf->label);
    ++index;
  }
  SequenceResult r = (*ev)->Finish();
  std::cout << fmt::format("Source {}: {} frames read ({} unreadable), truth {}\n\n",
                           (*source)->Describe(), index, bad, truth_path);
  out.Table("labelled_relations",
            "## Relations (labelled sequence)\n\n" + SequenceRelationTableMarkdown(r));
  for (const auto& e : r.relation_errors) std::cerr << "  " << e << "\n";
  out.Png("labelled_relations",
          RelationChart(r.relation_order, r.relation_counts, "labelled " + sname));
  if (!r.type_columns.empty() || !r.color_columns.empty()) {
    out.Table("labelled_types", "## Types (labelled sequence)\n\n" + TypeTableMarkdown(r));
    out.Table("labelled_colors", "## Colors (labelled sequence)\n\n" + ColorTableMarkdown(r));
    out.Png("labelled_types", CountFigure(r, true));
    out.Png("labelled_colors", CountFigure(r, false));
  }
  if (!annotated.empty()) out.Png("labelled_annotated", annotated);
  return 0;
}

// "fx,fy,cx,cy" (image size 640x480 scaled by cx, cy: 2·c + 1).
bool ParseIntrinsics(const std::string& text, Intrinsics* k) {
  double v[4];
  if (std::sscanf(text.c_str(), "%lf,%lf,%lf,%lf", &v[0], &v[1], &v[2], &v[3]) != 4) return false;
  if (!(v[0] > 0 && v[1] > 0 && v[2] > 0 && v[3] > 0)) return false;
  k->fx = v[0], k->fy = v[1], k->cx = v[2], k->cy = v[3];
  k->width = int(std::lround(2 * v[2] + 1));
  k->height = int(std::lround(2 * v[3] + 1));
  return true;
}

// The real suite's options for a folder, its relations, the intrinsics of
// unorganized clouds and the steps per capture.
RealSuiteOptions RealOptions(const std::string& data, const std::string& relations,
                             const Intrinsics& k, int repeat) {
  RealSuiteOptions ro;
  ro.data_dir = data;
  ro.relations_file = relations;
  ro.read.unorganized = k;
  ro.repeat = repeat;
  return ro;
}

// --phases: the suite on the captures as they are, mirrored and shifted by
// 0,1, 1,1 and 1,0 pixels (the subsampled grid reads the other pixels each
// time: with the 2x2 cells, every grid phase once and the mirror), a row
// each and their mean: how a change does on captures it was not tuned to.
int RealPhases(const std::string& data, const std::string& relations, const Intrinsics& k,
               int repeat, Outputs& out) {
  struct Variant {
    const char* name;
    bool mirror;
    int dx, dy;
  };
  const Variant variants[] = {{"as captured", false, 0, 0},
                              {"mirrored", true, 0, 0},
                              {"shift 0,1", false, 0, 1},
                              {"shift 1,1", false, 1, 1},
                              {"shift 1,0", false, 1, 0}};
  const std::vector<std::string> rels = {"on", "on_table", "clear", "near"};
  // The labelled masks through the world model (relations without the
  // segmenter's errors).
  const std::vector<std::string> mask_rels = {"on", "near"};
  std::string md =
      "| captures | recall | precision | complex recall | complex precision | on F | on_table F | "
      "clear F | near F | on F masks | near F masks |\n"
      "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  std::vector<double> sum(4 + rels.size() + mask_rels.size(), 0.0);
  for (const Variant& v : variants) {
    RealSuiteOptions ro = RealOptions(data, relations, k, repeat);
    ro.mirror = v.mirror;
    ro.shift_x = v.dx;
    ro.shift_y = v.dy;
    auto r = RunRealSuite(ro);
    if (!r.ok()) {
      std::cerr << "scenekb-eval: " << r.status().ToString() << "\n";
      return 1;
    }
    const RealTotals none;
    const RealTotals& c = r->categories.count("complex") ? r->categories.at("complex") : none;
    std::vector<double> row = {r->total.recall(), r->total.precision(), c.recall(), c.precision()};
    for (const auto& rel : rels) {
      row.push_back(r->total.relations.count(rel) ? r->total.relations.at(rel).f_score() : 0.0);
    }
    for (const auto& rel : mask_rels) {
      const auto& t = r->total.truth_relations;
      row.push_back(t.count(rel) ? t.at(rel).f_score() : 0.0);
    }
    md += fmt::format("| {} |", v.name);
    for (size_t i = 0; i < row.size(); ++i) {
      md += fmt::format(" {:.3f} |", row[i]);
      sum[i] += row[i];
    }
    md += "\n";
  }
  md += "| **mean** |";
  for (size_t i = 0; i < sum.size(); ++i) {
    md += fmt::format(" **{:.3f}** |", sum[i] / static_cast<double>(std::size(variants)));
  }
  md += "\n";
  out.Table("real_phases", fmt::format("## Real captures, moved ({})\n\n{}", data, md));
  return 0;
}

// --write-captures DIR: every labelled capture of `data`, moved as --mirror /
// --shift say, written to DIR under its own name (organized, with its labels),
// so that other tools (scenekbd, mosd_relations_eval.py) can read the moved
// copies. Unorganized captures are written organized, projected with `k`.
int WriteCaptures(const std::string& data, const Intrinsics& k, bool mirror,
                  const std::vector<int>& shift, const std::string& dir) {
  PcdReadOptions read;
  read.unorganized = k;
  auto source = PcdSource::Open(data, read);
  if (!source.ok()) {
    std::cerr << "scenekb-eval: " << source.status().ToString() << "\n";
    return 1;
  }
  if (!MakeDir(dir)) return 2;
  int written = 0;
  for (;;) {
    auto pf = (*source)->NextPcd();
    if (pf.status().code() == scenekb::Status::Code::kEndOfStream) break;
    if (!pf.ok()) {
      std::cerr << "scenekb-eval: " << pf.status().ToString() << "\n";
      return 1;
    }
    if (pf->labels.empty()) continue;  // not labelled
    ShiftCapture(&*pf, shift[0], shift[1]);
    if (mirror) MirrorCapture(&*pf);
    const std::string path =
        (std::filesystem::path(dir) / std::filesystem::path(pf->frame.name).filename()).string();
    if (scenekb::Status st = WritePcdFrame(path, pf->frame, pf->labels); !st.ok()) {
      std::cerr << "scenekb-eval: " << st.ToString() << "\n";
      return 1;
    }
    ++written;
  }
  std::cerr << fmt::format("scenekb-eval: {} captures{}{} written to {}\n", written,
                           mirror ? ", mirrored" : "",
                           shift[0] || shift[1] ? fmt::format(", shifted {},{} px", shift[0], shift[1]) : "",
                           dir);
  return written > 0 ? 0 : 1;
}

int RealSuite(const std::string& data, const std::string& relations, const Intrinsics& k,
              int repeat, bool mirror, const std::vector<int>& shift, Outputs& out) {
  RealSuiteOptions ro = RealOptions(data, relations, k, repeat);
  ro.mirror = mirror;
  ro.shift_x = shift[0];
  ro.shift_y = shift[1];
  ro.png_dir = out.png_dir;
  auto r = RunRealSuite(ro);
  if (!r.ok()) {
    std::cerr << "scenekb-eval: " << r.status().ToString() << "\n";
    return 1;
  }
  for (const RealScene& s : r->scenes) {
    std::string line = fmt::format("  {} ({}){}:", s.file, s.category,
                                   s.has_support ? "" : " NO SUPPORT PLANE");
    for (const RealObject& o : s.objects) {
      line += fmt::format(" {}={:.2f}{}", o.id, o.best_iou, o.found ? "" : "!");
    }
    line += fmt::format("; {} segments, {} stray, {} over, {} under, {:.0f} ms", s.segments,
                        s.segments - s.correct, s.over, s.under, s.ms_per_frame);
    if (!s.png.empty()) line += " -> " + s.png;
    std::cerr << line << "\n";
    for (const auto& e : s.relation_errors) std::cerr << "    " << e << "\n";
    for (const auto& e : s.truth_relation_errors) std::cerr << "    masks " << e << "\n";
    for (const RealSize& z : s.sizes) {
      std::cerr << fmt::format(
          "    size {}: {:.1f} x {:.1f} x {:.1f} cm (labelled {:.1f} x {:.1f} x {:.1f})\n", z.id,
          100 * z.measured.x(), 100 * z.measured.y(), 100 * z.measured.z(), 100 * z.truth.x(),
          100 * z.truth.y(), 100 * z.truth.z());
    }
  }
  out.Table("real", fmt::format("## Real captures ({}{})\n\n{}", data, (mirror ? ", mirrored" : "") + (shift[0] || shift[1] ? fmt::format(", shifted {},{} px", shift[0], shift[1]) : ""),
                                RealTableMarkdown(*r)));
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "scenekb-eval: the paper's experiments (Tables 1-6) on rendered suites or labelled "
      "sequences"};
  app.footer(kTruthHelp);
  std::string suite = "relations", scenario = "both", out, png, source, truth, models, scene_file;
  std::string data, relations, intrinsics = "525,525,319.5,239.5";
  int scenes = 20, frames = 4, trials = 5, moving_frames = 40, repeat = 3;
  bool independent = false, mirror = false, phases = false;
  uint64_t seed = 1;
  app.option_defaults()->always_capture_default();
  app.add_option("--suite", suite,
                 "relations (Tables 2/4) | unknown (1/3) | moving (5/6) | all (the rendered "
                 "ones) | real (labelled real captures: --data)")
      ->check(CLI::IsMember({"relations", "unknown", "moving", "all", "real"}));
  app.add_option("--data", data,
                 "real: folder of labelled PCD captures (mOSD: object id = label // 10, "
                 "table = labels 1-9)");
  app.add_option("--relations", relations,
                 "real: relation truth file (e.g. tests/data/mosd_relations.json)");
  app.add_option("--intrinsics", intrinsics,
                 "real: fx,fy,cx,cy that unorganized clouds are projected with");
  app.add_flag("--mirror", mirror,
               "real: every capture mirrored left to right first (the same scenes seen in a "
               "mirror: a check that the figures do not depend on scan direction or grid phase)");
  app.add_flag("--phases", phases,
               "real: a summary row for the captures as they are, mirrored, and shifted by 0,1, "
               "1,1 and 1,0 pixels, and their mean (how a change does on captures it was not tuned to)");
  std::vector<int> shift = {0, 0};
  app.add_option("--shift", shift,
                 "real: DX,DY: every capture shifted by DX, DY pixels first (0-7; the same scenes "
                 "seen by a sensor a pixel to the side: subsampled grids read the other pixels)")
      ->delimiter(',')
      ->expected(2)
      ->check(CLI::Range(0, 7));
  std::string write_captures;
  app.add_option("--write-captures", write_captures,
                 "real: write every labelled capture, moved as --mirror / --shift say, to this "
                 "directory (organized PCDs with their labels) instead of evaluating");
  app.add_option("--scenario", scenario, "tabletop | ground | both (moving: always ground)")
      ->check(CLI::IsMember({"tabletop", "ground", "both"}));
  app.add_option("--scenes", scenes, "relations: scenes per kind (on, near, none)")
      ->check(CLI::Range(1, 1000));
  app.add_option("--frames", frames, "relations: frames per scene")->check(CLI::Range(1, 100));
  app.add_option("--trials", trials, "unknown: trials per unknown object")
      ->check(CLI::Range(1, 1000));
  app.add_option("--moving-frames", moving_frames, "moving: frames of the robot's run")
      ->check(CLI::Range(2, 10000));
  app.add_option(
      "--scene", scene_file,
      "moving: a scene JSON instead of the paper's 10-object run (models are trained for "
      "its objects, its trajectory rendered)");
  app.add_option("--seed", seed, "RNG seed of the suites");
  app.add_option("--out", out, "directory for the .md tables (and the PNGs unless --png)");
  app.add_option("--png", png, "directory for a PNG figure per table and annotated frames");
  app.add_option("--source", source,
                 "labelled sequence: tum:DIR | pcd:FILE_OR_DIR | pair:... | render:...");
  app.add_option("--truth", truth, "labelled sequence: truth file (format below)");
  app.add_option("--models", models, "labelled sequence: model library directory");
  app.add_option("--repeat", repeat, "independent frames: steps per frame")
      ->check(CLI::Range(1, 100));
  app.add_flag("--independent", independent, "labelled sequence: every frame its own scene");
  if (int rc = scenekb::tools::ParseCommandLine(app, argc, argv); rc >= 0) return rc;
  if (source.empty() != truth.empty()) {
    std::cerr << "scenekb-eval: --source and --truth go together\n";
    return 2;
  }
  Outputs o{out, png.empty() ? out : png};
  if (!MakeDir(o.md_dir) || !MakeDir(o.png_dir)) return 2;
  if (suite == "real") {
    Intrinsics k;
    if (data.empty() || !ParseIntrinsics(intrinsics, &k)) {
      std::cerr << "scenekb-eval: --suite real needs --data DIR (and --intrinsics "
                   "fx,fy,cx,cy with positive values)\n";
      return 2;
    }
    if (phases && (mirror || shift[0] || shift[1])) {
      std::cerr << "scenekb-eval: --phases runs its own mirrored and shifted copies: "
                   "no --mirror or --shift with it\n";
      return 2;
    }
    if (!write_captures.empty()) {
      if (phases) {
        std::cerr << "scenekb-eval: --write-captures writes one moved copy: --mirror or "
                     "--shift, not --phases\n";
        return 2;
      }
      return WriteCaptures(data, k, mirror, shift, write_captures);
    }
    int rc = phases ? RealPhases(data, relations, k, repeat, o)
                    : RealSuite(data, relations, k, repeat, mirror, shift, o);
    return rc != 0 ? rc : o.rc;
  }
  if (!source.empty()) {
    int rc = LabelledSequence(source, truth, scenario, models, repeat, independent, o);
    return rc != 0 ? rc : o.rc;
  }
  std::vector<Scenario> scenarios;
  if (scenario != "ground") scenarios.push_back(Scenario::kTabletop);
  if (scenario != "tabletop") scenarios.push_back(Scenario::kGround);
  const bool all = suite == "all";
  for (Scenario sc : scenarios) {
    const std::string sname = sc == Scenario::kGround ? "ground" : "tabletop";
    if (all || suite == "unknown") {
      UnknownSuiteOptions uo = PaperUnknownSuite(sc);
      uo.trials = trials;
      uo.seed = seed;
      auto u = RunUnknownSuite(uo);
      if (!u.ok()) {
        std::cerr << "scenekb-eval: " << u.status().ToString() << "\n";
        return 2;
      }
      o.Table("unknown_" + sname,
              fmt::format("## Unknown objects ({}; paper Table {})\n\n{}", sname,
                          sc == Scenario::kGround ? 1 : 3, UnknownTableMarkdown(*u)));
      for (const auto& t : u->trials) {
        std::cerr << fmt::format(
            "  {} #{}: segment IoU {:.2f} shape {} ({} {:.2f}) color {} ({} {:.2f}){}{}\n",
            t.object, t.trial, t.segment_iou, t.segmented ? t.shape : "-", t.shape_model,
            t.shape_similarity, t.segmented ? t.color : "-", t.color_model, t.color_correlation,
            t.recognized_as.empty() ? "" : " recognized as " + t.recognized_as,
            t.error.empty() ? "" : " " + t.error);
      }
      o.Png("unknown_" + sname, UnknownFigure(*u, sname));
    }
    if (all || suite == "relations") {
      RelationSuiteOptions ro;
      ro.scenario = sc;
      ro.scenes_per_kind = scenes;
      ro.frames = frames;
      ro.seed = seed;
      auto r = RunRelationSuite(ro);
      if (!r.ok()) {
        std::cerr << "scenekb-eval: " << r.status().ToString() << "\n";
        return 2;
      }
      o.Table("relations_" + sname,
              fmt::format("## Relations ({}; paper Table {})\n\n{}", sname,
                          sc == Scenario::kGround ? 2 : 4, RelationTableMarkdown(*r)));
      for (const auto& s : r->scenes) {
        for (const auto& e : s.false_positives) std::cerr << "  " << s.name << ": FP " << e << "\n";
        for (const auto& e : s.false_negatives) std::cerr << "  " << s.name << ": FN " << e << "\n";
        for (const auto& e : s.stability) std::cerr << "  " << s.name << ": " << e << "\n";
      }
      o.Png("relations_" + sname, RelationChart(r->order, r->counts, sname + " relations"));
      o.Png("annotated_" + sname, AnnotatedRelationScene(sc, seed, frames));
    }
  }
  if (all || suite == "moving") {
    MovingRunOptions mo;
    if (scene_file.empty()) {
      mo.scene = PaperMovingScene(moving_frames, seed);
      mo.training.sphere.distances_m = {0.9, 1.2, 1.6};
      mo.training.sphere.elevations_deg = {15, 28};
      mo.training.sphere.azimuths = 6;
    } else {
      auto scene = LoadScene(scene_file);
      if (!scene.ok()) {
        std::cerr << "scenekb-eval: " << scene.status().ToString() << "\n";
        return 2;
      }
      mo.scene = std::move(scene).value();
      moving_frames = int(mo.scene.trajectory.size());
    }
    cv::Mat annotated;
    mo.on_frame = [&](const Frame& frame, const StepResult& step, int index) {
      if (index == moving_frames / 2) annotated = Annotate(frame, step);
    };
    auto r = RunMovingRun(mo);
    if (!r.ok()) {
      std::cerr << "scenekb-eval: " << r.status().ToString() << "\n";
      return 2;
    }
    if (!scene_file.empty()) std::cout << "Scene " << scene_file << "\n\n";
    o.Table("moving_types", "## Moving robot: types (paper Table 5)\n\n" + TypeTableMarkdown(*r));
    o.Table("moving_colors",
            "## Moving robot: colors (paper Table 6)\n\n" + ColorTableMarkdown(*r));
    o.Table("moving_relations",
            "## Moving robot: relations\n\n" + SequenceRelationTableMarkdown(*r));
    o.Png("moving_types", CountFigure(*r, true));
    o.Png("moving_colors", CountFigure(*r, false));
    o.Png("moving_relations",
          RelationChart(r->relation_order, r->relation_counts, "moving run relations"));
    o.Png("moving_annotated", annotated);
  }
  return o.rc;
}
