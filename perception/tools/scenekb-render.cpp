// scenekb-render SCENE.json OUTDIR: renders a scene description into a
// TUM-style directory (rgb/, depth/, rgb.txt, depth.txt, associations.txt,
// groundtruth.txt, camera.json) plus truth.json and truth/ label PNGs.
#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <string>

#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "tool_cli.h"

// Exit codes: 0 written, 2 usage or error (as every scenekb tool).
int main(int argc, char** argv) {
  using namespace scenekb::perception;
  CLI::App app{
      "Render a scenekb scene description into a TUM-style RGB-D directory with ground truth"};
  std::string scene_path, out_dir;
  double depth_scale = 5000;
  int max_frames = -1;
  bool no_noise = false;
  int64_t seed = -1;
  app.option_defaults()->always_capture_default();
  app.add_option("scene", scene_path, "scene description (JSON)")->required();
  app.add_option("outdir", out_dir, "output directory (created)")->required();
  app.add_option("--depth-scale", depth_scale, "depth PNG units per metre (5000 = TUM, 1000 = mm)")
      ->check(CLI::IsMember({5000.0, 1000.0}));
  app.add_option("--frames", max_frames, "write at most this many frames (-1: all)");
  app.add_flag("--no-noise", no_noise, "switch the sensor noise model off (exact depth)");
  app.add_option("--seed", seed, "override the noise seed (-1: the scene's)");
  if (int rc = scenekb::tools::ParseCommandLine(app, argc, argv); rc >= 0) return rc;

  auto scene = LoadScene(scene_path);
  if (!scene.ok()) {
    std::fprintf(stderr, "scenekb-render: %s\n", scene.status().ToString().c_str());
    return 2;
  }
  if (no_noise) scene->noise.enabled = false;
  if (seed >= 0) scene->noise.seed = static_cast<uint64_t>(seed);
  auto renderer = Renderer::Create(std::move(scene).value());
  if (!renderer.ok()) {
    std::fprintf(stderr, "scenekb-render: %s\n", renderer.status().ToString().c_str());
    return 2;
  }
  const auto t0 = std::chrono::steady_clock::now();
  DatasetWriteOptions opts;
  opts.depth_scale = depth_scale;
  opts.max_frames = max_frames;
  if (auto s = WriteTumDataset(**renderer, out_dir, opts); !s.ok()) {
    std::fprintf(stderr, "scenekb-render: %s\n", s.ToString().c_str());
    return 2;
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const int n = max_frames < 0 ? (*renderer)->frame_count()
                               : std::min(max_frames, (*renderer)->frame_count());
  std::printf("%s", fmt::format("wrote {} frame{} of '{}' ({} objects) to {} in {:.2f} s\n", n,
                                n == 1 ? "" : "s", (*renderer)->scene().name,
                                (*renderer)->objects().size(), out_dir, secs)
                        .c_str());
  return 0;
}
