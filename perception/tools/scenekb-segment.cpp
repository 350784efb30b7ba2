// scenekb-segment INPUT [--scenario tabletop|ground] [--json] [--png OUT.png]
//                       [--labels OUT.png] [--frame K] [--trace] [--no-color]
//
// Segments one frame and prints the support plane and the segments (centre,
// size in the support frame, point count). INPUT is an organized PCD file, a
// TUM-style directory (first frame), or an image pair "RGB,DEPTH[,XML]"
// (PNG or TIFF, e.g. a PCL grabber pair), or any source spec of
// frame_source.h (tum:DIR, pcd:FILE, pair:RGB,DEPTH[,XML], tiff:DIR,
// render:SCENE.json). --png draws the masks, boxes and ids on the color
// image, the support plane hatched;
// An unorganized PCD (N x 1 points) is projected onto the image grid of
// --intrinsics fx,fy,cx,cy (default 525,525,319.5,239.5: 640x480).
// --labels writes a 16-bit label image (0 = none, k = segment k). --frame K
// segments the K-th frame of the source (0 = first); --trace prints the
// splitting decisions (support levels, continuity walks, color bands) to
// stderr; --no-color turns the color cues off (Config::split_color_steps).
#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>

#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/segmentation/segmentation.h"
#include "scenekb/perception/sources.h"
#include "tool_cli.h"

namespace sp = scenekb::perception;

namespace {

std::string SpecOf(const std::string& input) {
  namespace fs = std::filesystem;
  if (input.find(':') != std::string::npos && !fs::exists(input)) return input;  // a spec
  if (input.find(',') != std::string::npos) return "pair:" + input;
  if (fs::is_directory(input)) {
    for (const auto& e : fs::directory_iterator(input)) {
      const std::string n = e.path().filename().string();
      if (n.size() > 10 && n.substr(n.size() - 10) == "_rgb.tiff") return "tiff:" + input;
    }
    return "tum:" + input;
  }
  if (fs::path(input).extension() == ".json") return "render:" + input;
  return "pcd:" + input;
}

// BGR, like the frames: the support plane's hatching (grey-blue, unlike
// every segment color).
const cv::Scalar kPlaneColor(160, 110, 80);

cv::Scalar ColorOf(int k) {
  static const cv::Scalar kColors[] = {{60, 60, 230},  {60, 200, 60},  {230, 120, 40},
                                       {40, 220, 230}, {230, 60, 200}, {200, 200, 40},
                                       {130, 60, 160}, {40, 140, 250}};
  return kColors[k % 8];
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Segment one RGB-D frame into a support plane and object segments"};
  std::string input, scenario = "tabletop", png, labels_png, intrinsics = "525,525,319.5,239.5";
  bool json = false, trace = false, no_color = false;
  int frame_index = 0;
  app.option_defaults()->always_capture_default();
  app.add_option("INPUT", input,
                 "organized PCD, TUM directory, RGB,DEPTH[,XML] pair or source spec (tum:DIR, "
                 "pcd:FILE, pair:RGB,DEPTH[,XML], tiff:DIR, render:SCENE.json)")
      ->required();
  app.add_option("--scenario", scenario, "tabletop or ground")
      ->check(CLI::IsMember({"tabletop", "ground"}));
  app.add_flag("--json", json, "print JSON");
  app.add_option("--png", png, "write the color image with masks and boxes");
  app.add_option("--labels", labels_png, "write a 16-bit label image (k = segment k)");
  app.add_option("--frame", frame_index, "segment the K-th frame of the source (0 = first)")
      ->check(CLI::NonNegativeNumber);
  app.add_flag("--trace", trace, "print the splitting decisions to stderr");
  app.add_flag("--no-color", no_color, "do not use color cues for splitting");
  app.add_option("--intrinsics", intrinsics,
                 "fx,fy,cx,cy that an unorganized PCD is projected with (image 2cx+1 x 2cy+1)");
  if (int rc = scenekb::tools::ParseCommandLine(app, argc, argv); rc >= 0) return rc;

  const std::string spec = SpecOf(input);
  sp::PcdReadOptions read;
  {
    double v[4];
    if (std::sscanf(intrinsics.c_str(), "%lf,%lf,%lf,%lf", &v[0], &v[1], &v[2], &v[3]) != 4 ||
        !(v[0] > 0 && v[1] > 0 && v[2] > 0 && v[3] > 0)) {
      std::fprintf(stderr, "scenekb-segment: --intrinsics wants fx,fy,cx,cy (positive)\n");
      return 2;
    }
    read.unorganized = {v[0], v[1], v[2], v[3], int(std::lround(2 * v[2] + 1)),
                        int(std::lround(2 * v[3] + 1))};
  }
  auto source = spec.rfind("pcd:", 0) == 0 ? sp::OpenPcdSource(spec.substr(4), read)
                                            : sp::OpenSource(spec);
  if (!source.ok()) {
    std::fprintf(stderr, "scenekb-segment: %s\n", source.status().ToString().c_str());
    return 2;
  }
  auto frame = (*source)->Next();
  for (int k = 0; k < frame_index && frame.ok(); ++k) frame = (*source)->Next();
  if (!frame.ok()) {
    std::fprintf(stderr, "scenekb-segment: %s\n", frame.status().ToString().c_str());
    return 2;
  }
  sp::Segmenter::Config config =
      scenario == "ground" ? sp::Segmenter::Config::Ground() : sp::Segmenter::Config::Tabletop();
  config.trace = trace;
  config.split_color_steps = !no_color;
  const sp::Segmenter seg(config);
  auto r = seg.Segment(*frame);
  if (!r.ok()) {
    std::fprintf(stderr, "scenekb-segment: %s\n", r.status().ToString().c_str());
    return 2;
  }

  if (json) {
    nlohmann::json j;
    j["input"] = input;
    j["scenario"] = scenario;
    j["width"] = frame->depth.cols;
    j["height"] = frame->depth.rows;
    j["has_support"] = r->has_support;
    if (r->has_support) {
      const auto& n = r->support.normal_camera;
      j["support"] = {{"normal_camera", {n.x(), n.y(), n.z()}},
                      {"d_camera", r->support.d_camera},
                      {"inliers", r->support.inliers}};
    }
    j["planes"] = nlohmann::json::array();
    for (const auto& p : r->planes) {
      j["planes"].push_back({{"normal_camera", {p.normal_camera.x(), p.normal_camera.y(),
                                                p.normal_camera.z()}},
                             {"d_camera", p.d_camera},
                             {"inliers", p.inliers}});
    }
    j["segments"] = nlohmann::json::array();
    for (const auto& s : r->segments) {
      j["segments"].push_back(
          {{"id", s.id},
           {"points", s.indices.size()},
           {"center", {s.box.center.x(), s.box.center.y(), s.box.center.z()}},
           {"size", {s.box.size.x(), s.box.size.y(), s.box.size.z()}},
           {"center_camera", {s.center_camera.x(), s.center_camera.y(), s.center_camera.z()}},
           {"bbox_xywh", {s.bbox.x, s.bbox.y, s.bbox.width, s.bbox.height}}});
    }
    j["ms"] = {{"normals", r->ms_normals},
               {"planes", r->ms_planes},
               {"clusters", r->ms_clusters},
               {"features", r->ms_features}};
    std::printf("%s\n", j.dump(1).c_str());
  } else {
    std::printf("%s (%dx%d, %s)\n", input.c_str(), frame->depth.cols, frame->depth.rows,
                scenario.c_str());
    if (r->has_support) {
      const auto& n = r->support.normal_camera;
      std::printf("support plane: n = (%.3f, %.3f, %.3f), d = %.3f m, %zu inliers; %zu planes\n",
                  n.x(), n.y(), n.z(), r->support.d_camera, r->support.inliers, r->planes.size());
    } else {
      std::printf("no support plane found\n");
    }
    for (const auto& s : r->segments) {
      std::printf(
          "segment %d: centre (%.3f, %.3f, %.3f) m, size %.3f x %.3f x %.3f m, %zu points, "
          "pixels %d,%d %dx%d\n",
          s.id, s.box.center.x(), s.box.center.y(), s.box.center.z(), s.box.size.x(),
          s.box.size.y(), s.box.size.z(), s.indices.size(), s.bbox.x, s.bbox.y, s.bbox.width,
          s.bbox.height);
    }
    std::printf("time: normals %.1f ms, planes %.1f ms, clusters %.1f ms, features %.1f ms\n",
                r->ms_normals, r->ms_planes, r->ms_clusters, r->ms_features);
  }

  if (!png.empty()) {
    cv::Mat img = frame->color.empty() ? cv::Mat(frame->depth.size(), CV_8UC3, cv::Scalar::all(128))
                                       : frame->color.clone();
    if (r->has_support) {
      // The support plane: every point within kPlaneBand of it, hatched.
      constexpr double kPlaneBand = 0.015;
      const cv::Mat& depth = frame->depth;  // CV_32FC1 metres, NaN = none
      cv::Mat on_plane = cv::Mat::zeros(depth.size(), CV_8UC1);
      for (int v = 0; v < depth.rows; ++v) {
        for (int u = 0; u < depth.cols; ++u) {
          const float z = depth.at<float>(v, u);
          if (!(z > 0)) continue;
          const Eigen::Vector3d p = frame->intrinsics.Unproject(u, v, z);
          const double h = r->support.normal_camera.dot(p) + r->support.d_camera;
          if (std::abs(h) < kPlaneBand && (u + v) % 8 < 4) on_plane.at<uint8_t>(v, u) = 255;
        }
      }
      img.setTo(kPlaneColor, on_plane);
    }
    for (const auto& s : r->segments) {
      cv::Mat overlay = img.clone();
      overlay.setTo(ColorOf(s.id - 1), s.mask);
      cv::addWeighted(overlay, 0.5, img, 0.5, 0, img);
    }
    // Ids large enough to read: white digits with a dark outline on a box of
    // the segment's color, inside the bounding box's corner.
    for (const auto& s : r->segments) {
      cv::rectangle(img, s.bbox, ColorOf(s.id - 1), 2);
      const std::string id = std::to_string(s.id);
      int base = 0;
      const cv::Size text = cv::getTextSize(id, cv::FONT_HERSHEY_SIMPLEX, 1.0, 2, &base);
      const cv::Point at = s.bbox.tl() + cv::Point(4, text.height + 6);
      cv::rectangle(img, s.bbox.tl(), at + cv::Point(text.width + 4, base + 2),
                    ColorOf(s.id - 1), cv::FILLED);
      cv::putText(img, id, at, cv::FONT_HERSHEY_SIMPLEX, 1.0, cv::Scalar::all(0), 5);
      cv::putText(img, id, at, cv::FONT_HERSHEY_SIMPLEX, 1.0, cv::Scalar::all(255), 2);
    }
    if (!cv::imwrite(png, img)) {
      std::fprintf(stderr, "scenekb-segment: cannot write %s\n", png.c_str());
      return 2;
    }
  }
  if (!labels_png.empty()) {
    cv::Mat lab = cv::Mat::zeros(frame->depth.size(), CV_16UC1);
    for (const auto& s : r->segments) lab.setTo(cv::Scalar(s.id), s.mask);
    if (!cv::imwrite(labels_png, lab)) {
      std::fprintf(stderr, "scenekb-segment: cannot write %s\n", labels_png.c_str());
      return 2;
    }
  }
  return 0;
}
