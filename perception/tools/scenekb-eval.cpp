// scenekb-eval: runs the pipeline on rendered scenario suites and prints the
// paper's experiments as markdown tables (evaluation.h). With --out DIR it
// writes each table as .md, a PNG bar chart per table and an annotated
// frame of one scene (segments, believed ids, relations).
//
//   scenekb-eval [--suite relations|all] [--scenario tabletop|ground|both]
//                [--scenes N] [--frames F] [--seed S] [--out DIR]
#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "scenekb/perception/evaluation.h"
#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/renderer.h"

using namespace scenekb::perception;

namespace {

bool WriteText(const std::string& path, const std::string& text) {
  std::ofstream f(path);
  f << text;
  return bool(f);
}

// Grouped bar chart: precision, recall, F-score per relation.
cv::Mat RelationChart(const RelationSuiteResult& r) {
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
    cv::putText(img, fmt::format("{:.2f}", t / 4.0), {8, y + 4}, cv::FONT_HERSHEY_SIMPLEX, 0.4,
                {0, 0, 0}, 1);
  }
  int groups = int(r.order.size());
  int gw = (w - left - 30) / std::max(groups, 1);
  for (int g = 0; g < groups; ++g) {
    const Counts& c = r.counts.at(r.order[g]);
    double v[3] = {c.precision(), c.recall(), c.f_score()};
    for (int k = 0; k < 3; ++k) {
      int x0 = left + g * gw + 10 + k * (gw - 20) / 3;
      int x1 = x0 + (gw - 20) / 3 - 4;
      int y = h - bottom - int(plot_h * v[k]);
      cv::rectangle(img, {x0, y}, {x1, h - bottom}, colors[k], cv::FILLED);
    }
    cv::putText(img, r.order[g], {left + g * gw + 10, h - bottom + 20}, cv::FONT_HERSHEY_SIMPLEX,
                0.5, {0, 0, 0}, 1);
  }
  for (int k = 0; k < 3; ++k) {
    cv::rectangle(img, {left + k * 130, 15}, {left + k * 130 + 14, 29}, colors[k], cv::FILLED);
    cv::putText(img, names[k], {left + k * 130 + 20, 28}, cv::FONT_HERSHEY_SIMPLEX, 0.5,
                {0, 0, 0}, 1);
  }
  cv::putText(img,
              fmt::format("{} relations", r.scenario == Scenario::kGround ? "ground" : "tabletop"),
              {w - 220, 28}, cv::FONT_HERSHEY_SIMPLEX, 0.5, {0, 0, 0}, 1);
  return img;
}

// The last frame of one generated `on` scene with the segments, believed ids
// and relation facts drawn on it.
int AnnotatedFrame(Scenario scenario, uint64_t seed, int frames, const std::string& path) {
  std::mt19937_64 rng(seed);
  SceneDescription scene =
      GenerateRelationScene(RelationSceneKind::kOn, scenario, frames, rng, "annotated");
  auto renderer = Renderer::Create(scene);
  if (!renderer.ok()) return 1;
  PipelineConfig config = PipelineConfig::For(scenario);
  config.learn_unknown = false;
  auto pipe = Pipeline::Create(config);
  if (!pipe.ok()) return 1;
  cv::Mat img;
  StepResult last;
  for (int i = 0; i < (*renderer)->frame_count(); ++i) {
    RenderedFrame rf = (*renderer)->Render(i);
    auto step = (*pipe)->Process(rf.frame, i);
    if (step.ok()) last = std::move(*step);
    img = rf.frame.color.clone();
  }
  const cv::Scalar palette[] = {{0, 255, 255}, {255, 0, 255}, {255, 255, 0}, {0, 128, 255}};
  int k = 0;
  for (const Segment& s : last.segmentation.segments) {
    cv::Scalar col = palette[k++ % 4];
    if (!s.mask.empty()) {
      std::vector<std::vector<cv::Point>> contours;
      cv::Mat m = s.mask.clone();
      cv::findContours(m, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
      cv::drawContours(img, contours, -1, col, 2);
    }
    cv::rectangle(img, s.bbox, col, 1);
  }
  for (const Detection& d : last.detections) {
    cv::putText(img, fmt::format("{} {}", d.shape, d.color), {d.bbox.x, d.bbox.y - 4},
                cv::FONT_HERSHEY_SIMPLEX, 0.45, {255, 255, 255}, 1);
  }
  int y = 20;
  for (const auto& f : last.facts) {
    if (f.name == "on" || f.name == "near" || f.name == "clear" || f.name == "stable" ||
        f.name == "on_table" || f.name == "on_ground" || f.name == "type" || f.name == "color") {
      cv::putText(img, f.ToProlog(), {10, y}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0}, 2);
      cv::putText(img, f.ToProlog(), {10, y}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {255, 255, 255}, 1);
      y += 16;
    }
  }
  return cv::imwrite(path, img) ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"scenekb-eval: the paper's experiments on rendered scenario suites"};
  std::string suite = "relations", scenario = "both", out;
  int scenes = 20, frames = 4;
  uint64_t seed = 1;
  app.add_option("--suite", suite, "relations | all (unknown and moving: not implemented yet)")
      ->check(CLI::IsMember({"relations", "all"}));
  app.add_option("--scenario", scenario, "tabletop | ground | both")
      ->check(CLI::IsMember({"tabletop", "ground", "both"}));
  app.add_option("--scenes", scenes, "scenes per kind (on, near, none)")->check(CLI::Range(1, 1000));
  app.add_option("--frames", frames, "frames per scene")->check(CLI::Range(1, 100));
  app.add_option("--seed", seed, "RNG seed of the suite");
  app.add_option("--out", out, "directory for .md tables, PNG figures and an annotated frame");
  CLI11_PARSE(app, argc, argv);
  if (!out.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(out, ec);
    if (ec) {
      std::cerr << "scenekb-eval: cannot create " << out << ": " << ec.message() << "\n";
      return 1;
    }
  }
  std::vector<Scenario> scenarios;
  if (scenario != "ground") scenarios.push_back(Scenario::kTabletop);
  if (scenario != "tabletop") scenarios.push_back(Scenario::kGround);
  int rc = 0;
  for (Scenario sc : scenarios) {
    const std::string sname = sc == Scenario::kGround ? "ground" : "tabletop";
    RelationSuiteOptions o;
    o.scenario = sc;
    o.scenes_per_kind = scenes;
    o.frames = frames;
    o.seed = seed;
    auto r = RunRelationSuite(o);
    if (!r.ok()) {
      std::cerr << "scenekb-eval: " << r.status().ToString() << "\n";
      return 1;
    }
    std::string table = fmt::format("## Relations ({})\n\n{}", sname, RelationTableMarkdown(*r));
    std::cout << table << "\n";
    if (!out.empty()) {
      std::string base = out + "/relations_" + sname;
      if (!WriteText(base + ".md", table) || !cv::imwrite(base + ".png", RelationChart(*r))) {
        std::cerr << "scenekb-eval: cannot write " << base << ".md/.png\n";
        rc = 1;
      }
      if (AnnotatedFrame(sc, seed, frames, out + "/annotated_" + sname + ".png") != 0) {
        std::cerr << "scenekb-eval: cannot write the annotated frame\n";
        rc = 1;
      }
    }
  }
  return rc;
}
