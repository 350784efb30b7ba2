// The real-capture suite (evaluation.h "Real captures"): every labelled PCD
// of a folder through the daemon's pipeline, segments scored against the
// per-point labels, relations against a truth file.
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <regex>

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

}  // namespace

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

Result<RealSuiteResult> RunRealSuite(const RealSuiteOptions& options) {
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
  return s;
}

}  // namespace scenekb::perception
