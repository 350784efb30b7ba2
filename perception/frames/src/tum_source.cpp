// TUM RGB-D style directories (see tum_source.h for the layout).
#include "scenekb/perception/frames/tum_source.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <sstream>
#include <vector>

namespace scenekb::perception {
namespace {

namespace fs = std::filesystem;

struct Stamped {
  double t = 0;
  std::string file;
};

struct Pose {
  double t = 0;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
};

// Calls parse(line, line_number) for each data line of a TUM text file
// (blank lines and '#' comments skipped); stops at the first error.
Status ForEachDataLine(const fs::path& path,
                       const std::function<Status(const std::string&, int)>& parse) {
  std::ifstream in(path);
  if (!in) return Status::NotFound(fmt::format("{}: cannot open", path.string()));
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    if (line.empty() || line[0] == '#' || line.find_first_not_of(" \t\r") == std::string::npos)
      continue;
    if (Status st = parse(line, n); !st.ok()) return st;
  }
  return Status::Ok();
}

// Reads "t file" lines (TUM rgb.txt / depth.txt).
Result<std::vector<Stamped>> ReadList(const fs::path& path) {
  std::vector<Stamped> out;
  Status st = ForEachDataLine(path, [&](const std::string& line, int n) {
    std::istringstream ss(line);
    Stamped s;
    if (!(ss >> s.t >> s.file)) {
      return Status::Corrupt(
          fmt::format("{}:{}: expected 'timestamp filename', got '{}'", path.string(), n, line));
    }
    out.push_back(std::move(s));
    return Status::Ok();
  });
  if (!st.ok()) return st;
  std::sort(out.begin(), out.end(), [](const Stamped& a, const Stamped& b) { return a.t < b.t; });
  return out;
}

Result<std::vector<Pose>> ReadPoses(const fs::path& path) {
  std::vector<Pose> out;
  Status st = ForEachDataLine(path, [&](const std::string& line, int n) {
    std::istringstream ss(line);
    double t, tx, ty, tz, qx, qy, qz, qw;
    if (!(ss >> t >> tx >> ty >> tz >> qx >> qy >> qz >> qw)) {
      return Status::Corrupt(fmt::format(
          "{}:{}: expected 'timestamp tx ty tz qx qy qz qw', got '{}'", path.string(), n, line));
    }
    Eigen::Quaterniond q(qw, qx, qy, qz);
    if (!(q.norm() > 1e-6) || !std::isfinite(q.norm())) {
      return Status::Corrupt(fmt::format("{}:{}: zero or invalid quaternion", path.string(), n));
    }
    Pose p;
    p.t = t;
    p.T.linear() = q.normalized().toRotationMatrix();
    p.T.translation() = Eigen::Vector3d(tx, ty, tz);
    out.push_back(p);
    return Status::Ok();
  });
  if (!st.ok()) return st;
  std::sort(out.begin(), out.end(), [](const Pose& a, const Pose& b) { return a.t < b.t; });
  return out;
}

// Index of the element of a sorted list nearest to t, or -1 beyond max_dt.
template <typename T>
int Nearest(const std::vector<T>& list, double t, double max_dt) {
  if (list.empty()) return -1;
  auto it =
      std::lower_bound(list.begin(), list.end(), t, [](const T& a, double x) { return a.t < x; });
  int best = -1;
  double best_dt = max_dt;
  for (auto cand : {it, it == list.begin() ? it : it - 1}) {
    if (cand == list.end()) continue;
    const double dt = std::abs(cand->t - t);
    if (dt <= best_dt) {
      best_dt = dt;
      best = static_cast<int>(cand - list.begin());
    }
  }
  return best;
}

struct Item {
  double t = 0;
  std::string rgb, depth;
  std::optional<Eigen::Isometry3d> pose;
};

class TumSource : public FrameSource {
 public:
  TumSource(std::string dir, std::vector<Item> items, double scale, std::optional<Intrinsics> k,
            SourceOptions options)
      : dir_(std::move(dir)),
        items_(std::move(items)),
        scale_(scale),
        k_(k),
        options_(std::move(options)) {}

  Result<Frame> Next() override {
    if (next_ >= items_.size()) return Status::EndOfStream();
    const Item& it = items_[next_++];
    const bool sized = k_ && k_->width > 0;
    auto f = ReadImagePair(it.rgb, it.depth, scale_, sized ? k_ : std::nullopt,
                           options_.min_valid_depth_fraction);
    if (!f.ok()) return f.status();
    if (k_ && !sized) {
      f->intrinsics = *k_;
      f->intrinsics.width = f->depth.cols;
      f->intrinsics.height = f->depth.rows;
    }
    f->stamp_ns = static_cast<int64_t>(std::llround(it.t * 1e9));
    if (it.pose) {
      f->world_T_camera = *it.pose;
      f->has_pose = true;
    }
    return f;
  }
  std::optional<size_t> size() const override { return items_.size(); }
  std::string Describe() const override {
    return fmt::format("tum:{} ({} frames, depth scale {})", dir_, items_.size(), scale_);
  }

 private:
  std::string dir_;
  std::vector<Item> items_;
  double scale_;
  std::optional<Intrinsics> k_;
  SourceOptions options_;
  size_t next_ = 0;
};

// camera.json / intrinsics.json: {"fx","fy","cx","cy","width","height","depth_scale"}.
Status ReadCameraJson(const fs::path& path, std::optional<Intrinsics>* k,
                      std::optional<double>* scale) {
  std::ifstream in(path);
  if (!in) return Status::NotFound(fmt::format("{}: cannot open", path.string()));
  nlohmann::json j;
  try {
    in >> j;
    if (j.contains("intrinsics") && j["intrinsics"].is_object()) {
      auto d = j["depth_scale"];
      j = j["intrinsics"];
      if (!d.is_null()) j["depth_scale"] = d;
    }
    if (j.contains("fx")) {
      Intrinsics c;
      c.fx = j.at("fx").get<double>();
      c.fy = j.at("fy").get<double>();
      c.cx = j.at("cx").get<double>();
      c.cy = j.at("cy").get<double>();
      c.width = j.value("width", 640);
      c.height = j.value("height", 480);
      if (!(c.fx > 0 && c.fy > 0 && c.width > 0 && c.height > 0)) {
        return Status::Corrupt(fmt::format("{}: non-positive focal length or size", path.string()));
      }
      *k = c;
    }
    if (j.contains("depth_scale")) {
      const double s = j.at("depth_scale").get<double>();
      if (!(s > 0))
        return Status::Corrupt(fmt::format("{}: depth_scale must be positive", path.string()));
      *scale = s;
    }
  } catch (const std::exception& e) {
    return Status::Corrupt(fmt::format("{}: bad camera description: {}", path.string(), e.what()));
  }
  return Status::Ok();
}

// camera.txt / intrinsics.txt: "fx fy cx cy [width height]".
Status ReadCameraTxt(const fs::path& path, std::optional<Intrinsics>* k) {
  std::ifstream in(path);
  if (!in) return Status::NotFound(fmt::format("{}: cannot open", path.string()));
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ss(line);
    Intrinsics c;
    if (!(ss >> c.fx >> c.fy >> c.cx >> c.cy) || !(c.fx > 0 && c.fy > 0)) {
      return Status::Corrupt(
          fmt::format("{}: expected 'fx fy cx cy [width height]'", path.string()));
    }
    int w = 0, h = 0;
    c.width = c.height = 0;  // unknown: taken from each image
    if (ss >> w >> h && w > 0 && h > 0) {
      c.width = w;
      c.height = h;
    }
    *k = c;
    return Status::Ok();
  }
  return Status::Corrupt(fmt::format("{}: no intrinsics line", path.string()));
}

}  // namespace

Result<std::unique_ptr<FrameSource>> OpenTumSource(const std::string& dir_str,
                                                   const SourceOptions& options) {
  const fs::path dir(dir_str);
  std::error_code ec;
  if (!fs::is_directory(dir, ec))
    return Status::NotFound(fmt::format("{}: no such directory", dir_str));

  std::optional<Intrinsics> k;
  std::optional<double> scale;
  for (const char* name : {"camera.json", "intrinsics.json"}) {
    if (fs::exists(dir / name, ec)) {
      if (Status s = ReadCameraJson(dir / name, &k, &scale); !s.ok()) return s;
      break;
    }
  }
  if (!k) {
    for (const char* name : {"camera.txt", "intrinsics.txt"}) {
      if (fs::exists(dir / name, ec)) {
        if (Status s = ReadCameraTxt(dir / name, &k); !s.ok()) return s;
        break;
      }
    }
  }
  if (options.intrinsics) k = options.intrinsics;
  if (options.depth_scale) scale = options.depth_scale;
  // Without a camera file ReadImagePair uses the defaults for the image size
  // (fx = fy = 525 at VGA, centre pixel), as the TUM tools do.

  std::vector<Item> items;
  const double max_dt = options.max_time_difference_s;
  if (fs::exists(dir / "associations.txt", ec)) {
    Status st = ForEachDataLine(dir / "associations.txt", [&](const std::string& line, int n) {
      std::istringstream ss(line);
      double t1, t2;
      std::string f1, f2;
      if (!(ss >> t1 >> f1 >> t2 >> f2)) {
        return Status::Corrupt(
            fmt::format("{}:{}: expected 't_rgb rgb_file t_depth depth_file', got '{}'",
                        (dir / "associations.txt").string(), n, line));
      }
      // associate.py may put depth first; tell by folder name.
      if (f1.find("depth") != std::string::npos && f2.find("rgb") != std::string::npos) {
        std::swap(t1, t2);
        std::swap(f1, f2);
      }
      items.push_back({t1, (dir / f1).string(), (dir / f2).string(), std::nullopt});
      return Status::Ok();
    });
    if (!st.ok()) return st;
  } else {
    auto rgb = ReadList(dir / "rgb.txt");
    if (!rgb.ok()) {
      return Status::NotFound(
          fmt::format("{}: neither associations.txt nor rgb.txt + depth.txt ({})", dir_str,
                      rgb.status().message()));
    }
    auto depth = ReadList(dir / "depth.txt");
    if (!depth.ok()) return depth.status();
    for (const auto& r : *rgb) {
      const int j = Nearest(*depth, r.t, max_dt);
      if (j < 0) continue;  // no depth within max_dt: not a frame
      items.push_back(
          {r.t, (dir / r.file).string(), (dir / (*depth)[j].file).string(), std::nullopt});
    }
    if (items.empty() && !rgb->empty()) {
      return Status::InvalidArgument(
          fmt::format("{}: no rgb.txt entry has a depth.txt entry within {} s", dir_str, max_dt));
    }
  }
  if (items.empty())
    return Status::InvalidArgument(fmt::format("{}: the frame lists are empty", dir_str));

  if (fs::exists(dir / "groundtruth.txt", ec)) {
    auto poses = ReadPoses(dir / "groundtruth.txt");
    if (!poses.ok()) return poses.status();
    for (auto& it : items) {
      const int j = Nearest(*poses, it.t, max_dt);
      if (j >= 0) it.pose = (*poses)[j].T;
    }
  }
  return std::unique_ptr<FrameSource>(
      new TumSource(dir_str, std::move(items), scale.value_or(5000.0), k, options));
}

}  // namespace scenekb::perception
