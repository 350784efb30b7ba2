// frame_read_bench: reading a replay's frames, the frame reader's work in
// scenekbd (--source tum:DIR). Times, per color + depth PNG pair of a TUM
// directory: cv::imread of both files, DecodePng (libdeflate) of both, and
// the whole Next() of the tum: source (decode + checks + conversion). Without
// a directory it renders examples/scenes/tabletop_ten.json (24 frames) into
// a temporary one first (not timed).
//
// PCD case: ReadPcdFrame on organized PCD captures (default: the mOSD set in
// ../shared/data/mosd, or $SCENEKB_DATA/mosd; skipped with a message when
// absent), its fast path (data read in place) against the generic path
// (pcl::PCDReader::read + per-field conversion), interleaved file by file.
//
//   frame_read_bench [--dir TUM_DIR] [--frames N] [--passes N]
//                    [--pcd-dir DIR] [--pcd-passes N] [--pcd-only]
//
// Frame-sized allocations are set up as scenekbd sets them
// (ConfigureAllocatorForFrames). Prints median and mean ms per pair for each. Compare ratios within
// one run: the machines are noisy.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "../perception/frames/src/pcd_internal.h"
#include "scenekb/perception/frames/frame_allocator.h"
#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/frames/png_decode.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "scenekb/perception/sources.h"
#include "support/temp_dir.h"

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

std::vector<uint8_t> ReadBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<uint8_t>((std::istreambuf_iterator<char>(in)),
                              std::istreambuf_iterator<char>());
}

void Report(const char* what, std::vector<double> ms) {
  std::sort(ms.begin(), ms.end());
  double sum = 0;
  for (double v : ms) sum += v;
  std::printf("| %s | %.2f | %.2f |\n", what, ms[ms.size() / 2],
              sum / static_cast<double>(ms.size()));
}

// Both PcdFrames equal byte for byte (depth, color, labels, intrinsics).
bool SamePcdFrame(const scenekb::perception::PcdFrame& a, const scenekb::perception::PcdFrame& b) {
  auto same = [](const cv::Mat& x, const cv::Mat& y) {
    if (x.size() != y.size() || x.type() != y.type()) return false;
    for (int r = 0; r < x.rows; ++r) {
      if (std::memcmp(x.ptr(r), y.ptr(r), x.cols * x.elemSize()) != 0) return false;
    }
    return true;
  };
  const auto &ka = a.frame.intrinsics, &kb = b.frame.intrinsics;
  return same(a.frame.depth, b.frame.depth) && same(a.frame.color, b.frame.color) &&
         same(a.labels, b.labels) && std::memcmp(&ka.fx, &kb.fx, sizeof(double)) == 0 &&
         std::memcmp(&ka.fy, &kb.fy, sizeof(double)) == 0 &&
         std::memcmp(&ka.cx, &kb.cx, sizeof(double)) == 0 &&
         std::memcmp(&ka.cy, &kb.cy, sizeof(double)) == 0 &&
         std::memcmp(&a.intrinsics_fit_rms_px, &b.intrinsics_fit_rms_px, sizeof(double)) == 0;
}

// The PCD case; returns false on a read error or a mismatch.
bool BenchPcd(const std::string& pcd_dir, int passes) {
  namespace internal = scenekb::perception::internal;
  std::vector<std::string> files;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(pcd_dir, ec)) {
    if (e.path().extension() == ".pcd") files.push_back(e.path().string());
  }
  std::sort(files.begin(), files.end());
  if (files.empty()) {
    std::printf("PCD case skipped: no *.pcd in %s\n", pcd_dir.c_str());
    return true;
  }
  std::vector<double> fast_ms, generic_ms;
  internal::PcdReadPath path = internal::PcdReadPath::kNone;
  for (int p = 0; p < passes; ++p) {
    for (const auto& file : files) {
      // Interleaved, alternating which goes first: the machine is noisy.
      for (int k = 0; k < 2; ++k) {
        const bool fast = (k == 0) == (p % 2 == 0);
        auto t0 = Clock::now();
        auto r = internal::ReadPcdFrameVia(file, fast, fast ? &path : nullptr);
        const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
        if (!r.ok()) {
          std::fprintf(stderr, "%s\n", r.status().ToString().c_str());
          return false;
        }
        (fast ? fast_ms : generic_ms).push_back(ms);
      }
      if (p == 0) {
        auto a = internal::ReadPcdFrameVia(file, true, nullptr);
        auto b = internal::ReadPcdFrameGeneric(file);
        if (!SamePcdFrame(*a, *b)) {
          std::fprintf(stderr, "%s: fast and generic PcdFrames differ\n", file.c_str());
          return false;
        }
      }
    }
  }
  const char* used = path == internal::PcdReadPath::kCompressed ? "binary_compressed"
                     : path == internal::PcdReadPath::kBinary   ? "binary"
                                                                : "generic (no fast layout)";
  std::printf(
      "%zu PCD files of %s, %d passes, fast path read them as %s; "
      "fast == generic byte for byte\n\n",
      files.size(), pcd_dir.c_str(), passes, used);
  std::printf("| ReadPcdFrame, one file | median ms | mean ms |\n|---|---:|---:|\n");
  Report("generic (PCDReader::read + per-field conversion)", generic_ms);
  Report("fast (data read in place)", fast_ms);
  std::sort(fast_ms.begin(), fast_ms.end());
  std::sort(generic_ms.begin(), generic_ms.end());
  std::printf("\nspeed-up of the medians: %.1fx\n\n",
              generic_ms[generic_ms.size() / 2] / fast_ms[fast_ms.size() / 2]);
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"frame reading: cv::imread vs DecodePng vs the tum: source"};
  std::string dir;
  int frames = 24, passes = 3, pcd_passes = 5;
  std::string pcd_dir;
  if (const char* env = std::getenv("SCENEKB_DATA"); env && *env) {
    pcd_dir = std::string(env) + "/mosd";
  } else {
    pcd_dir = std::string(SCENEKB_SOURCE_DIR) + "/../shared/data/mosd";
  }
  bool pcd_only = false;
  app.add_option("--dir", dir, "TUM directory (rgb.txt, depth.txt, rgb/, depth/)");
  app.add_option("--pcd-dir", pcd_dir, "Directory of organized *.pcd files")->capture_default_str();
  app.add_option("--pcd-passes", pcd_passes, "Passes over the PCD files")->capture_default_str();
  app.add_flag("--pcd-only", pcd_only, "Only the PCD case");
  app.add_option("--frames", frames, "Frames per pass")->capture_default_str();
  app.add_option("--passes", passes, "Passes over the frames")->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  // As scenekbd does: frame-sized buffers are reused, not mapped afresh.
  scenekb::perception::ConfigureAllocatorForFrames();

  if (fs::is_directory(pcd_dir)) {
    if (!BenchPcd(pcd_dir, pcd_passes)) return 1;
  } else {
    std::printf("PCD case skipped: %s not found (set SCENEKB_DATA or --pcd-dir)\n\n",
                pcd_dir.c_str());
  }
  if (pcd_only) return 0;

  scenekb::testing::TempDir tmp("scenekb_frame_read_bench");
  if (dir.empty()) {
    auto scene = scenekb::perception::LoadScene(std::string(SCENEKB_SOURCE_DIR) +
                                                "/examples/scenes/tabletop_ten.json");
    if (!scene.ok()) {
      std::fprintf(stderr, "%s\n", scene.status().ToString().c_str());
      return 1;
    }
    auto renderer = scenekb::perception::Renderer::Create(*scene);
    if (!renderer.ok() || !scenekb::perception::WriteTumDataset(**renderer, tmp.path()).ok()) {
      std::fprintf(stderr, "cannot render the scene\n");
      return 1;
    }
    dir = tmp.path();
  }
  std::vector<std::pair<std::string, std::string>> pairs;
  // The pairs, from the directory's lists (first N).
  auto list = [&](const char* name) {
    std::vector<std::string> files;
    std::ifstream in(dir + "/" + name);
    std::string line;
    while (std::getline(in, line) && static_cast<int>(files.size()) < frames) {
      if (line.empty() || line[0] == '#') continue;
      files.push_back(dir + "/" + line.substr(line.find(' ') + 1));
    }
    return files;
  };
  auto rgb = list("rgb.txt"), depth = list("depth.txt");
  for (size_t i = 0; i < std::min(rgb.size(), depth.size()); ++i)
    pairs.push_back({rgb[i], depth[i]});
  if (pairs.empty()) {
    std::fprintf(stderr, "%s: no frames\n", dir.c_str());
    return 1;
  }

  auto time = [&](const std::function<bool(const std::pair<std::string, std::string>&)>& fn) {
    std::vector<double> ms;
    for (int p = 0; p < passes; ++p) {
      for (const auto& pr : pairs) {
        auto t0 = Clock::now();
        if (!fn(pr)) return std::vector<double>{};
        ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
      }
    }
    return ms;
  };
  auto imread = time([](const auto& pr) {
    return !cv::imread(pr.first, cv::IMREAD_UNCHANGED).empty() &&
           !cv::imread(pr.second, cv::IMREAD_UNCHANGED).empty();
  });
  auto fast = time([](const auto& pr) {
    for (const auto& path : {pr.first, pr.second}) {
      auto bytes = ReadBytes(path);
      auto m = scenekb::perception::DecodePng(bytes.data(), bytes.size());
      if (!m || !m->ok()) {
        std::fprintf(stderr, "%s: not decoded by DecodePng\n", path.c_str());
        return false;
      }
    }
    return true;
  });
  std::vector<double> source_ms;
  for (int p = 0; p < passes; ++p) {
    auto source = scenekb::perception::OpenSource("tum:" + dir);
    if (!source.ok()) {
      std::fprintf(stderr, "%s\n", source.status().ToString().c_str());
      return 1;
    }
    for (size_t i = 0; i < pairs.size(); ++i) {
      auto t0 = Clock::now();
      auto f = (*source)->Next();
      if (!f.ok()) break;
      source_ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    }
  }
  if (imread.empty() || fast.empty() || source_ms.empty()) return 1;
  std::printf("%zu color + depth pairs of %s, %d passes\n\n", pairs.size(), dir.c_str(), passes);
  std::printf("| reading one pair | median ms | mean ms |\n|---|---:|---:|\n");
  Report("cv::imread x2", imread);
  Report("DecodePng x2 (file read + decode)", fast);
  Report("tum: source Next() (decode + checks + conversion)", source_ms);
  return 0;
}
