// OpenSource dispatch, image-pair reading (PNG/TIFF), PCL ImageGrabber TIFF
// directories, depth unit conversions.
#include "scenekb/perception/frames/frame_source.h"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <regex>
#include <sstream>
#include <vector>

#include "scenekb/perception/frames/pcd_io.h"
#include "scenekb/perception/frames/png_decode.h"
#include "scenekb/perception/frames/tum_source.h"

namespace scenekb::perception {
namespace {

namespace fs = std::filesystem;

std::string TypeName(const cv::Mat& m) {
  static const char* depths[] = {"8U", "8S", "16U", "16S", "32S", "32F", "64F", "16F"};
  return fmt::format("{}C{}", depths[m.depth()], m.channels());
}

bool IsPngPath(const std::string& path) {
  std::string ext = fs::path(path).extension().string();
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext == ".png";
}

// cv::imread with the failure modes told apart.
Result<cv::Mat> ReadImage(const std::string& path, int flags) {
  std::error_code ec;
  if (!fs::exists(path, ec)) return Status::NotFound(fmt::format("{}: no such image file", path));
  if (!fs::is_regular_file(path, ec)) {
    return Status::InvalidArgument(fmt::format("{}: not a regular file", path));
  }
  const uintmax_t size = fs::file_size(path, ec);
  if (ec) return Status::IoError(fmt::format("{}: cannot stat: {}", path, ec.message()));
  if (size == 0) return Status::Corrupt(fmt::format("{}: empty image file", path));
  cv::Mat m;
  if (flags == cv::IMREAD_UNCHANGED && IsPngPath(path)) {
    // Replays are mostly PNG: the fast decoder, OpenCV for forms it leaves.
    thread_local std::vector<uint8_t> bytes;
    bytes.resize(static_cast<size_t>(size));
    std::ifstream in(path, std::ios::binary);
    if (!in.read(reinterpret_cast<char*>(bytes.data()), static_cast<std::streamsize>(bytes.size())))
      return Status::IoError(fmt::format("{}: cannot read", path));
    if (auto png = DecodePng(bytes.data(), bytes.size())) {
      if (!png->ok()) {
        return Status::Corrupt(
            fmt::format("{}: cannot decode image: {}", path, png->status().message()));
      }
      return std::move(png->value());
    }
  }
  try {
    m = cv::imread(path, flags);
  } catch (const cv::Exception& e) {
    return Status::Corrupt(fmt::format("{}: cannot decode image: {}", path, e.what()));
  }
  if (m.empty()) {
    return Status::Corrupt(
        fmt::format("{}: cannot decode image (corrupt, truncated or unknown format)", path));
  }
  return m;
}

Intrinsics DefaultIntrinsics(int w, int h) {
  Intrinsics k;
  k.width = w;
  k.height = h;
  k.fx = k.fy = 525.0 * w / 640.0;
  k.cx = (w - 1) / 2.0;
  k.cy = (h - 1) / 2.0;
  return k;
}

// Text of the first <tag>…</tag> inside `section` (simple, flat XML).
std::optional<double> XmlNumber(const std::string& xml, const std::string& section,
                                const std::string& tag) {
  size_t begin = 0, end = xml.size();
  if (!section.empty()) {
    const size_t s = xml.find("<" + section + ">");
    if (s == std::string::npos) return std::nullopt;
    const size_t e = xml.find("</" + section + ">", s);
    begin = s;
    end = e == std::string::npos ? xml.size() : e;
  }
  const std::string open = "<" + tag + ">";
  const size_t a = xml.find(open, begin);
  if (a == std::string::npos || a >= end) return std::nullopt;
  const size_t b = xml.find("</" + tag + ">", a);
  if (b == std::string::npos || b > end) return std::nullopt;
  const std::string text = xml.substr(a + open.size(), b - a - open.size());
  char* stop = nullptr;
  const double v = std::strtod(text.c_str(), &stop);
  if (stop == text.c_str() || !std::isfinite(v)) return std::nullopt;
  return v;
}

// A list of (rgb, depth, xml) triples read one by one.
class ImagePairSource : public FrameSource {
 public:
  struct Item {
    std::string rgb, depth, xml;
  };
  ImagePairSource(std::string spec, std::vector<Item> items, SourceOptions options)
      : spec_(std::move(spec)), items_(std::move(items)), options_(std::move(options)) {}

  Result<Frame> Next() override {
    if (next_ >= items_.size()) return Status::EndOfStream();
    const size_t index = next_++;
    const Item& it = items_[index];
    double scale = options_.depth_scale.value_or(1000.0);
    std::optional<Intrinsics> k = options_.intrinsics;
    if (!it.xml.empty()) {
      auto xml = ReadGrabberXml(it.xml, k ? k->width : 640, k ? k->height : 480);
      if (!xml.ok()) return xml.status();
      if (!options_.depth_scale) scale = xml->depth_scale;
      if (!options_.intrinsics) {
        k = xml->intrinsics;
        k->width = 0;  // fixed from the image size below
      }
    }
    std::optional<Intrinsics> check = k;
    if (check && check->width == 0) check.reset();
    auto frame = ReadImagePair(it.rgb, it.depth, scale, check, options_.min_valid_depth_fraction);
    if (!frame.ok()) return frame.status();
    if (k && k->width == 0) {
      k->width = frame->depth.cols;
      k->height = frame->depth.rows;
      frame->intrinsics = *k;
    }
    frame->stamp_ns = static_cast<int64_t>(index) * 1'000'000'000LL / 30;
    return frame;
  }
  std::optional<size_t> size() const override { return items_.size(); }
  std::string Describe() const override {
    return fmt::format("{} ({} frame{})", spec_, items_.size(), items_.size() == 1 ? "" : "s");
  }

 private:
  std::string spec_;
  std::vector<Item> items_;
  SourceOptions options_;
  size_t next_ = 0;
};

std::vector<std::string> Split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string part;
  while (std::getline(ss, part, sep)) out.push_back(part);
  return out;
}

Result<std::unique_ptr<FrameSource>> OpenPairSpec(const std::string& spec, const std::string& arg,
                                                  const SourceOptions& options) {
  const auto parts = Split(arg, ',');
  if (parts.size() < 2 || parts.size() > 3) {
    return Status::InvalidArgument(
        fmt::format("{}: expected pair:RGB_IMAGE,DEPTH_IMAGE[,INTRINSICS.xml]", spec));
  }
  ImagePairSource::Item item{parts[0], parts[1], parts.size() == 3 ? parts[2] : ""};
  std::error_code ec;
  for (const auto& p : {item.rgb, item.depth, item.xml}) {
    if (!p.empty() && !fs::exists(p, ec))
      return Status::NotFound(fmt::format("{}: no such file", p));
  }
  return std::unique_ptr<FrameSource>(new ImagePairSource(spec, {std::move(item)}, options));
}

// PCL ImageGrabber layout: frame_<T>_rgb.tiff + frame_<T>_depth.tiff, and an
// optional frame_<T>.xml (or a single *.xml) with the intrinsics.
Result<std::unique_ptr<FrameSource>> OpenTiffDir(const std::string& spec, const std::string& dir,
                                                 const SourceOptions& options) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec))
    return Status::NotFound(fmt::format("{}: no such directory", dir));
  std::vector<std::string> rgbs;
  std::vector<std::string> xmls;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    if (name.size() > 9 &&
        (name.ends_with("_rgb.tiff") || name.ends_with("_rgb.tif") || name.ends_with("_rgb.png"))) {
      rgbs.push_back(e.path().string());
    } else if (name.ends_with(".xml")) {
      xmls.push_back(e.path().string());
    }
  }
  std::sort(rgbs.begin(), rgbs.end(), NaturalLess);
  std::vector<ImagePairSource::Item> items;
  for (const auto& rgb : rgbs) {
    const size_t cut = rgb.rfind("_rgb.");
    const std::string stem = rgb.substr(0, cut);
    const std::string ext = rgb.substr(cut + 4);
    ImagePairSource::Item item{rgb, stem + "_depth" + ext, ""};
    if (fs::exists(stem + ".xml", ec)) {
      item.xml = stem + ".xml";
    } else if (xmls.size() == 1) {
      item.xml = xmls[0];
    }
    items.push_back(std::move(item));
  }
  if (items.empty()) {
    return Status::NotFound(
        fmt::format("{}: no *_rgb.tiff / *_depth.tiff pairs in the directory", dir));
  }
  return std::unique_ptr<FrameSource>(new ImagePairSource(spec, std::move(items), options));
}

}  // namespace

bool NaturalLess(const std::string& a, const std::string& b) {
  size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    const bool da = std::isdigit(static_cast<unsigned char>(a[i]));
    const bool db = std::isdigit(static_cast<unsigned char>(b[j]));
    if (da && db) {
      size_t ie = i, je = j;
      while (ie < a.size() && std::isdigit(static_cast<unsigned char>(a[ie]))) ++ie;
      while (je < b.size() && std::isdigit(static_cast<unsigned char>(b[je]))) ++je;
      // Compare numerically without overflow: strip leading zeros, then length.
      size_t is = i, js = j;
      while (is + 1 < ie && a[is] == '0') ++is;
      while (js + 1 < je && b[js] == '0') ++js;
      if (ie - is != je - js) return ie - is < je - js;
      const int c = a.compare(is, ie - is, b, js, je - js);
      if (c != 0) return c < 0;
      i = ie;
      j = je;
    } else {
      if (a[i] != b[j]) return static_cast<unsigned char>(a[i]) < static_cast<unsigned char>(b[j]);
      ++i;
      ++j;
    }
  }
  return a.size() - i < b.size() - j;
}

cv::Mat DepthUnitsToMetres(const cv::Mat& depth16, double units_per_metre) {
  cv::Mat out(depth16.size(), CV_32FC1);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const double inv = 1.0 / units_per_metre;
  for (int v = 0; v < depth16.rows; ++v) {
    const uint16_t* s = depth16.ptr<uint16_t>(v);
    float* d = out.ptr<float>(v);
    for (int u = 0; u < depth16.cols; ++u) d[u] = s[u] == 0 ? nan : static_cast<float>(s[u] * inv);
  }
  return out;
}

cv::Mat DepthMetresToUnits(const cv::Mat& depth_m, double units_per_metre) {
  cv::Mat out(depth_m.size(), CV_16UC1);
  for (int v = 0; v < depth_m.rows; ++v) {
    const float* s = depth_m.ptr<float>(v);
    uint16_t* d = out.ptr<uint16_t>(v);
    for (int u = 0; u < depth_m.cols; ++u) {
      const double x = s[u];
      if (!std::isfinite(x) || x <= 0) {
        d[u] = 0;
        continue;
      }
      const double q = std::round(x * units_per_metre);
      d[u] = q > 65535.0 || q < 1.0 ? 0 : static_cast<uint16_t>(q);
    }
  }
  return out;
}

Result<Frame> ReadImagePair(const std::string& rgb_path, const std::string& depth_path,
                            double depth_scale, const std::optional<Intrinsics>& intrinsics,
                            double min_valid_depth_fraction) {
  if (!(depth_scale > 0) || !std::isfinite(depth_scale)) {
    return Status::InvalidArgument(
        fmt::format("{}: depth scale must be positive, got {}", depth_path, depth_scale));
  }
  auto color = ReadImage(rgb_path, cv::IMREAD_UNCHANGED);
  if (!color.ok()) return color.status();
  auto depth = ReadImage(depth_path, cv::IMREAD_UNCHANGED);
  if (!depth.ok()) return depth.status();

  Frame f;
  f.name = rgb_path;
  cv::Mat c = *color;
  if (c.depth() == CV_16U) c.convertTo(c, CV_8U, 1.0 / 257.0);
  if (c.depth() != CV_8U) {
    return Status::InvalidArgument(
        fmt::format("{}: color image must be 8-bit, got {}", rgb_path, TypeName(c)));
  }
  switch (c.channels()) {
    case 3:
      f.color = c;
      break;
    case 4:
      cv::cvtColor(c, f.color, cv::COLOR_BGRA2BGR);
      break;
    case 1:
      cv::cvtColor(c, f.color, cv::COLOR_GRAY2BGR);
      break;
    default:
      return Status::InvalidArgument(
          fmt::format("{}: color image has {} channels", rgb_path, c.channels()));
  }
  const cv::Mat& d = *depth;
  if (d.channels() != 1) {
    return Status::InvalidArgument(fmt::format(
        "{}: depth image must be single-channel 16-bit, got {} (is this a color image?)",
        depth_path, TypeName(d)));
  }
  if (d.type() == CV_16UC1) {
    f.depth = DepthUnitsToMetres(d, depth_scale);
  } else if (d.type() == CV_32FC1) {
    f.depth = d.clone();
    f.depth.setTo(std::numeric_limits<float>::quiet_NaN(), f.depth <= 0);
  } else {
    return Status::InvalidArgument(
        fmt::format("{}: depth image must be 16-bit unsigned (or 32-bit float metres), got {}",
                    depth_path, TypeName(d)));
  }
  if (f.color.size() != f.depth.size()) {
    return Status::InvalidArgument(
        fmt::format("{} is {}x{} but {} is {}x{}: color and depth sizes differ", rgb_path,
                    f.color.cols, f.color.rows, depth_path, f.depth.cols, f.depth.rows));
  }
  if (intrinsics) {
    if (intrinsics->width != f.depth.cols || intrinsics->height != f.depth.rows) {
      return Status::InvalidArgument(
          fmt::format("{}: image is {}x{} but the camera model says {}x{}", depth_path,
                      f.depth.cols, f.depth.rows, intrinsics->width, intrinsics->height));
    }
    f.intrinsics = *intrinsics;
  } else {
    f.intrinsics = DefaultIntrinsics(f.depth.cols, f.depth.rows);
  }
  const int valid = cv::countNonZero(f.depth == f.depth);  // NaN != NaN
  const double frac = static_cast<double>(valid) / std::max(1, f.depth.cols * f.depth.rows);
  if (valid == 0 || frac < min_valid_depth_fraction) {
    return Status::InvalidArgument(fmt::format("{}: no valid depth ({} of {} pixels have depth)",
                                               depth_path, valid, f.depth.cols * f.depth.rows));
  }
  return f;
}

Result<GrabberXml> ReadGrabberXml(const std::string& path, int width, int height) {
  std::ifstream in(path);
  if (!in) return Status::NotFound(fmt::format("{}: cannot open intrinsics XML", path));
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string xml = ss.str();
  GrabberXml out;
  out.intrinsics = DefaultIntrinsics(width, height);
  // Depth intrinsics (registered data: identical to rgb); fall back to <rgb>.
  for (const char* section : {"depth", "rgb"}) {
    auto fx = XmlNumber(xml, section, "focal_length_x");
    auto fy = XmlNumber(xml, section, "focal_length_y");
    auto cx = XmlNumber(xml, section, "principal_point_x");
    auto cy = XmlNumber(xml, section, "principal_point_y");
    if (fx && fy && cx && cy) {
      if (!(*fx > 0 && *fy > 0))
        return Status::Corrupt(fmt::format("{}: non-positive focal length", path));
      out.intrinsics.fx = *fx;
      out.intrinsics.fy = *fy;
      out.intrinsics.cx = *cx;
      out.intrinsics.cy = *cy;
      if (auto z = XmlNumber(xml, section, "z_multiplication_factor")) {
        if (!(*z > 0))
          return Status::Corrupt(fmt::format("{}: non-positive z_multiplication_factor", path));
        out.depth_scale = 1.0 / *z;
      }
      return out;
    }
  }
  return Status::Corrupt(
      fmt::format("{}: no <depth>/<rgb> focal_length_x/y and principal_point_x/y elements", path));
}

Result<std::unique_ptr<FrameSource>> OpenFrameSource(const std::string& spec,
                                                     const SourceOptions& options,
                                                     const std::vector<SourceScheme>& more) {
  const size_t colon = spec.find(':');
  const std::string scheme = colon == std::string::npos ? spec : spec.substr(0, colon);
  const std::string arg = colon == std::string::npos ? "" : spec.substr(colon + 1);
  if (scheme == "openni2") return OpenOpenNI2Source(arg);
  // "a, b, ... or z" of every scheme's usage; the names for an unknown one.
  std::vector<std::string> usages = {"tum:DIR", "pcd:FILE_OR_DIR", "pair:RGB,DEPTH[,XML]",
                                     "tiff:DIR", "openni2[:DEVICE]"};
  std::vector<std::string> names = {"tum", "pcd", "pair", "tiff", "openni2"};
  for (const SourceScheme& s : more) {
    usages.push_back(s.usage);
    names.push_back(s.name);
  }
  const std::string last = usages.back();
  usages.pop_back();
  const std::string expected = fmt::format("{} or {}", fmt::join(usages, ", "), last);
  for (const SourceScheme& s : more) {
    if (arg.empty() && s.argument_optional && scheme == s.name) return s.open(arg, options);
  }
  if (arg.empty()) {
    return Status::InvalidArgument(fmt::format("'{}': expected {}", spec, expected));
  }
  if (scheme == "tum") return OpenTumSource(arg, options);
  if (scheme == "pcd") return OpenPcdSource(arg);
  if (scheme == "pair") return OpenPairSpec(spec, arg, options);
  if (scheme == "tiff") return OpenTiffDir(spec, arg, options);
  for (const SourceScheme& s : more) {
    if (scheme == s.name) return s.open(arg, options);
  }
  return Status::InvalidArgument(
      fmt::format("'{}': unknown source '{}' ({})", spec, scheme, fmt::join(names, ", ")));
}

}  // namespace scenekb::perception
