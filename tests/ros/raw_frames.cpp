// scenekb_test_raw_frames SOURCE OUTDIR: the frames of a source (e.g. the
// tum:DIR scenekb-render writes) as raw pixels for the ROS tests' Python
// publisher and bag writer (Debian's python3 has numpy but no PNG decoder):
// OUTDIR/NNN.bgr (8UC3), OUTDIR/NNN.f32 (32FC1 metres, NaN = none) and
// OUTDIR/index.json with each frame's stamp, intrinsics and world_T_camera.
#include <fmt/format.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "scenekb/perception/sources.h"

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: scenekb_test_raw_frames SOURCE OUTDIR\n");
    return 2;
  }
  auto source = scenekb::perception::OpenSource(argv[1]);
  if (!source.ok()) {
    std::fprintf(stderr, "%s\n", source.status().ToString().c_str());
    return 2;
  }
  const std::filesystem::path out = argv[2];
  std::filesystem::create_directories(out);
  nlohmann::json index = nlohmann::json::array();
  for (int n = 0;; ++n) {
    auto frame = source.value()->Next();
    if (!frame.ok()) {
      if (frame.status().IsEndOfStream()) break;
      std::fprintf(stderr, "%s\n", frame.status().ToString().c_str());
      return 1;
    }
    const auto& f = frame.value();
    const std::string stem = fmt::format("{:03d}", n);
    auto write = [&](const std::string& name, const cv::Mat& m) {
      std::ofstream o(out / name, std::ios::binary);
      for (int v = 0; v < m.rows; ++v) {
        o.write(reinterpret_cast<const char*>(m.ptr(v)),
                static_cast<std::streamsize>(m.cols * m.elemSize()));
      }
      return static_cast<bool>(o);
    };
    if (!write(stem + ".bgr", f.color) || !write(stem + ".f32", f.depth)) return 1;
    nlohmann::json pose = nlohmann::json::array();
    for (int r = 0; r < 4; ++r) {
      for (int c = 0; c < 4; ++c) pose.push_back(f.world_T_camera.matrix()(r, c));
    }
    index.push_back({{"color", stem + ".bgr"},
                     {"depth", stem + ".f32"},
                     {"stamp_ns", f.stamp_ns},
                     {"width", f.color.cols},
                     {"height", f.color.rows},
                     {"fx", f.intrinsics.fx},
                     {"fy", f.intrinsics.fy},
                     {"cx", f.intrinsics.cx},
                     {"cy", f.intrinsics.cy},
                     {"has_pose", f.has_pose},
                     {"world_T_camera", pose}});
  }
  std::ofstream(out / "index.json") << index.dump(1) << "\n";
  std::printf("%zu frames\n", index.size());
  return 0;
}
