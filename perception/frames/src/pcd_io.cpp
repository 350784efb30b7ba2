// Organized PCD files <-> Frames. The only place PCD parsing happens.
//
// Reading: the header is parsed and checked here (ParseHeader; never by
// PCL's readHeader). The data of DATA binary and binary_compressed files with a plain
// layout (known field types, COUNT >= 1, fields packed in order: what PCL
// writes; no "_" padding when compressed) is then read in place: binary from the file bytes,
// point-major; binary_compressed LZF-decompressed (pcd_lzf.cpp) into one buffer and read
// field-major, as it is stored. Everything else (DATA ascii, odd layouts) goes through
// pcl::PCDReader::read and a generic per-field conversion, which any x/y/z/rgb(a)/label layout
// works with. Both produce the same PcdFrame bit for bit (the per-point arithmetic is shared);
// pcd_internal.h exposes the choice for the tests and the benchmark.
#include "scenekb/perception/frames/pcd_io.h"

#include <fcntl.h>
#include <fmt/format.h>
#include <pcl/PCLPointCloud2.h>
#include <pcl/common/io.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <optional>
#include <string_view>
#include <vector>

#include "pcd_internal.h"

namespace scenekb::perception {
namespace {

namespace fs = std::filesystem;
using internal::PcdReadPath;

const pcl::PCLPointField* FindField(const pcl::PCLPointCloud2& cloud, const std::string& name) {
  for (const auto& f : cloud.fields) {
    if (f.name == name) return &f;
  }
  return nullptr;
}

size_t FieldSize(uint8_t datatype) {
  switch (datatype) {
    case pcl::PCLPointField::INT8:
    case pcl::PCLPointField::UINT8:
      return 1;
    case pcl::PCLPointField::INT16:
    case pcl::PCLPointField::UINT16:
      return 2;
    case pcl::PCLPointField::INT32:
    case pcl::PCLPointField::UINT32:
    case pcl::PCLPointField::FLOAT32:
      return 4;
    case pcl::PCLPointField::FLOAT64:
      return 8;
    default:
      return 0;
  }
}

template <typename T>
T Load(const uint8_t* q) {
  T v;
  std::memcpy(&v, q, sizeof(T));
  return v;
}

// Reads the value of type `datatype` at `q` as a double (numeric conversion).
double LoadNumber(const uint8_t* q, uint8_t datatype) {
  switch (datatype) {
    case pcl::PCLPointField::INT8:
      return Load<int8_t>(q);
    case pcl::PCLPointField::UINT8:
      return Load<uint8_t>(q);
    case pcl::PCLPointField::INT16:
      return Load<int16_t>(q);
    case pcl::PCLPointField::UINT16:
      return Load<uint16_t>(q);
    case pcl::PCLPointField::INT32:
      return Load<int32_t>(q);
    case pcl::PCLPointField::UINT32:
      return Load<uint32_t>(q);
    case pcl::PCLPointField::FLOAT32:
      return Load<float>(q);
    case pcl::PCLPointField::FLOAT64:
      return Load<double>(q);
    default:
      return std::numeric_limits<double>::quiet_NaN();
  }
}

// Reads field `f` of the point at `p` as a double.
double ReadNumber(const uint8_t* p, const pcl::PCLPointField& f) {
  return LoadNumber(p + f.offset, f.datatype);
}

// Packed color: the 4 bytes of an rgb/rgba field, whatever its declared type
// (PCL writes rgb as FLOAT32 holding the packed bits, rgba as UINT32).
uint32_t ReadPacked(const uint8_t* p, const pcl::PCLPointField& f) {
  return Load<uint32_t>(p + f.offset);
}

cv::Vec3b ColorFromPacked(uint32_t c) {
  return cv::Vec3b(c & 255, (c >> 8) & 255, (c >> 16) & 255);
}

// A label value as int32. Values outside the int32 range (and NaN) become
// INT32_MIN, what the x86 conversion instruction gives; spelt out because a
// C++ cast of an out-of-range double is undefined.
int32_t LabelFromNumber(double d) {
  if (!(d >= -2147483648.0 && d < 2147483648.0)) return std::numeric_limits<int32_t>::min();
  return static_cast<int32_t>(d);
}

// The valid points sampled for the intrinsics fit.
struct FitSamples {
  std::vector<double> ax, au, ay, av;
  explicit FitSamples(size_t n) {
    for (auto* s : {&ax, &au, &ay, &av}) s->reserve(n);
  }
};

// One point (x, y, z) at pixel (u, v): its depth, and whether it is valid.
// The one place the per-point arithmetic lives, for both read paths.
inline bool AddPoint(double x, double y, double z, int u, int v, float* depth,
                     FitSamples* samples) {
  const bool ok = std::isfinite(x) && std::isfinite(y) && std::isfinite(z) && z > 0 &&
                  !(x == 0 && y == 0 && z == 0);
  *depth = ok ? static_cast<float>(z) : std::numeric_limits<float>::quiet_NaN();
  // Subsample for the intrinsics fit (every 4th point is plenty).
  if (ok && ((u + v) & 3) == 0) {
    samples->ax.push_back(x / z);
    samples->au.push_back(u);
    samples->ay.push_back(y / z);
    samples->av.push_back(v);
  }
  return ok;
}

// Least-squares fit of u = f·(x/z) + c over valid points, one axis.
bool FitAxis(const std::vector<double>& a, const std::vector<double>& u, double* f, double* c,
             double* sq_err) {
  const size_t n = a.size();
  if (n < 100) return false;
  double sa = 0, su = 0, saa = 0, sau = 0;
  for (size_t i = 0; i < n; ++i) {
    sa += a[i];
    su += u[i];
    saa += a[i] * a[i];
    sau += a[i] * u[i];
  }
  const double det = n * saa - sa * sa;
  if (std::abs(det) < 1e-9 * n * n) return false;
  *f = (n * sau - sa * su) / det;
  *c = (su - *f * sa) / n;
  double e = 0;
  for (size_t i = 0; i < n; ++i) {
    const double r = *f * a[i] + *c - u[i];
    e += r * r;
  }
  *sq_err = e;
  return std::isfinite(*f) && *f > 0;
}

// The frame's intrinsics from the fit (or the default when it is impossible).
void SetIntrinsics(int w, int h, const FitSamples& s, PcdFrame* out) {
  Intrinsics& k = out->frame.intrinsics;
  k.width = w;
  k.height = h;
  double fxv = 0, cxv = 0, fyv = 0, cyv = 0, ex = 0, ey = 0;
  if (FitAxis(s.ax, s.au, &fxv, &cxv, &ex) && FitAxis(s.ay, s.av, &fyv, &cyv, &ey)) {
    k.fx = fxv;
    k.cx = cxv;
    k.fy = fyv;
    k.cy = cyv;
    out->intrinsics_fit_rms_px = std::sqrt((ex + ey) / (2.0 * s.ax.size()));
  } else {
    k.fx = k.fy = 525.0 * w / 640.0;
    k.cx = (w - 1) / 2.0;
    k.cy = (h - 1) / 2.0;
    out->intrinsics_fit_rms_px = -1;
  }
}

Status NotOrganized(const std::string& path, int64_t w, int64_t h) {
  return Status::InvalidArgument(
      fmt::format("{}: PCD is not organized ({}x{}); an image-shaped cloud is needed", path, w, h));
}

Status NoValidDepth(const std::string& path) {
  return Status::InvalidArgument(
      fmt::format("{}: no valid depth (every point is NaN or zero)", path));
}

Status DataUnreadable(const std::string& path) {
  return Status::Corrupt(fmt::format("{}: cannot read PCD data (damaged or truncated)", path));
}

// The parsed header and what the checks learnt about the data.
struct PcdHeader {
  pcl::PCLPointCloud2 cloud;  // fields, width, height, point_step (no data)
  int data_type = 0;          // 0 ascii, 1 binary, 2 binary_compressed
  unsigned int data_idx = 0;  // byte offset of the data
  uint64_t payload = 0;       // width·height·point_step
  uint32_t compressed_size = 0;
};

// The header, parsed here rather than by pcl::PCDReader::readHeader: PCL's
// parser (not built with the sanitizers, and trusting the file) corrupted the
// heap on some malformed headers, found by tests/fuzz/fuzz_pcd. This one
// reads at most kMaxHeaderBytes, accepts what PCL writes and reads (the PCD
// 0.7 keys in any order, '#' comments, COLUMNS for FIELDS, COUNT and HEIGHT
// optional, POINTS equal to WIDTH x HEIGHT) and refuses anything else with a
// message naming the line; PCL's reader (the generic path) only ever sees a
// header that passed it.
constexpr size_t kMaxHeaderBytes = 1 << 16;
constexpr uint64_t kMaxFieldCount = 1u << 20;

// Whitespace-separated words of a header line (PCL splits on " \t\r").
std::vector<std::string_view> Words(std::string_view line) {
  std::vector<std::string_view> out;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t' || line[i] == '\r')) ++i;
    const size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t' && line[i] != '\r') ++i;
    if (i > start) out.push_back(line.substr(start, i - start));
  }
  return out;
}

bool ParseUnsigned(std::string_view w, uint64_t* out) {
  const auto [end, ec] = std::from_chars(w.data(), w.data() + w.size(), *out);
  return ec == std::errc() && end == w.data() + w.size();
}

int PclDatatype(uint64_t size, std::string_view type) {
  if (type.size() != 1) return -1;
  switch (type[0]) {
    case 'I':
      return size == 1 ? pcl::PCLPointField::INT8
             : size == 2 ? pcl::PCLPointField::INT16
             : size == 4 ? pcl::PCLPointField::INT32
                         : -1;
    case 'U':
      return size == 1 ? pcl::PCLPointField::UINT8
             : size == 2 ? pcl::PCLPointField::UINT16
             : size == 4 ? pcl::PCLPointField::UINT32
                         : -1;
    case 'F':
      return size == 4 ? pcl::PCLPointField::FLOAT32 : size == 8 ? pcl::PCLPointField::FLOAT64 : -1;
    default:
      return -1;
  }
}

Status ParseHeader(const std::string& path, uint64_t file_size, PcdHeader* hd) {
  std::string head(std::min<uint64_t>(file_size, kMaxHeaderBytes), '\0');
  {
    std::ifstream in(path, std::ios::binary);
    if (!in) return Status::IoError(fmt::format("{}: cannot read", path));
    in.read(head.data(), static_cast<std::streamsize>(head.size()));
    head.resize(static_cast<size_t>(in.gcount()));
  }
  auto bad = [&](int line_no, const std::string& why) {
    return Status::Corrupt(fmt::format("{}: PCD header line {}: {}", path, line_no, why));
  };
  std::vector<std::string> names;
  std::vector<uint64_t> sizes, counts;
  std::vector<std::string_view> types;
  std::optional<uint64_t> width, height, points;
  size_t pos = 0;
  int line_no = 0;
  bool data = false;
  while (!data) {
    const size_t nl = head.find('\n', pos);
    if (nl == std::string::npos) {
      if (line_no == 0 && head.find("FIELDS") == std::string::npos) {
        return Status::Corrupt(fmt::format("{}: not a PCD file (no FIELDS in the header)", path));
      }
      return Status::Corrupt(fmt::format(
          "{}: unreadable PCD header (no DATA line within its first {} bytes)", path,
          kMaxHeaderBytes));
    }
    const std::string_view line(head.data() + pos, nl - pos);
    pos = nl + 1;
    ++line_no;
    const auto w = Words(line);
    if (w.empty() || w[0][0] == '#') continue;
    const std::string_view key = w[0];
    const size_t nv = w.size() - 1;
    auto unsigned_list = [&](std::vector<uint64_t>* out) -> Status {
      if (names.empty()) return bad(line_no, fmt::format("{} before FIELDS", key));
      if (nv != names.size()) {
        return bad(line_no, fmt::format("{} has {} values for {} fields", key, nv, names.size()));
      }
      out->clear();
      for (size_t i = 1; i < w.size(); ++i) {
        uint64_t v = 0;
        if (!ParseUnsigned(w[i], &v)) {
          return bad(line_no, fmt::format("{} value '{:.20}' is not a number", key, w[i]));
        }
        out->push_back(v);
      }
      return Status::Ok();
    };
    auto one_unsigned = [&](std::optional<uint64_t>* out) -> Status {
      uint64_t v = 0;
      if (nv != 1 || !ParseUnsigned(w[1], &v) || v > (1ull << 31)) {
        return bad(line_no, fmt::format("{} needs one number below 2^31", key));
      }
      *out = v;
      return Status::Ok();
    };
    Status s = Status::Ok();
    if (key == "VERSION") {
    } else if (key == "FIELDS" || key == "COLUMNS") {
      if (!names.empty()) return bad(line_no, "FIELDS given twice");
      if (nv == 0) return bad(line_no, "FIELDS names no field");
      if (nv > 4096) return bad(line_no, "more than 4096 fields");
      for (size_t i = 1; i < w.size(); ++i) names.emplace_back(w[i]);
    } else if (key == "SIZE") {
      s = unsigned_list(&sizes);
    } else if (key == "COUNT") {
      s = unsigned_list(&counts);
    } else if (key == "TYPE") {
      if (names.empty()) return bad(line_no, "TYPE before FIELDS");
      if (nv != names.size()) {
        return bad(line_no, fmt::format("TYPE has {} values for {} fields", nv, names.size()));
      }
      types.assign(w.begin() + 1, w.end());
    } else if (key == "WIDTH") {
      s = one_unsigned(&width);
    } else if (key == "HEIGHT") {
      s = one_unsigned(&height);
    } else if (key == "POINTS") {
      s = one_unsigned(&points);
    } else if (key == "VIEWPOINT") {
      if (nv != 7) return bad(line_no, "VIEWPOINT needs 7 numbers");
    } else if (key == "DATA") {
      if (nv != 1) return bad(line_no, "DATA needs one of ascii, binary, binary_compressed");
      if (w[1] == "ascii") {
        hd->data_type = 0;
      } else if (w[1] == "binary") {
        hd->data_type = 1;
      } else if (w[1] == "binary_compressed") {
        hd->data_type = 2;
      } else {
        return bad(line_no, fmt::format("unknown DATA '{:.20}'", w[1]));
      }
      data = true;
    } else {
      if (line_no == 1 && names.empty() && key != "VERSION") {
        // Not even the first line looks like PCD.
        if (head.find("FIELDS") == std::string::npos) {
          return Status::Corrupt(fmt::format("{}: not a PCD file (no FIELDS in the header)", path));
        }
      }
      if (std::isdigit(static_cast<unsigned char>(key[0])) || key[0] == '-' || key[0] == '.') {
        return bad(line_no, "numbers before the DATA line (no DATA line?)");
      }
      return bad(line_no, fmt::format("unknown key '{:.20}'", key));
    }
    if (!s.ok()) return s;
  }
  hd->data_idx = static_cast<unsigned int>(pos);
  if (names.empty()) {
    return Status::Corrupt(fmt::format("{}: not a PCD file (no FIELDS in the header)", path));
  }
  if (sizes.empty() || types.empty()) {
    return Status::Corrupt(fmt::format("{}: PCD header has no SIZE or no TYPE", path));
  }
  if (counts.empty()) counts.assign(names.size(), 1);
  if (!width) return Status::Corrupt(fmt::format("{}: PCD header has no WIDTH", path));
  if (!height) height = 1;
  if (points && *points != *width * *height) {
    return Status::Corrupt(fmt::format("{}: PCD header: WIDTH {} x HEIGHT {} != POINTS {}", path,
                                       *width, *height, *points));
  }
  pcl::PCLPointCloud2& c = hd->cloud;
  c.fields.clear();
  uint64_t offset = 0;
  for (size_t i = 0; i < names.size(); ++i) {
    const int datatype = PclDatatype(sizes[i], types[i]);
    // COUNT 0: PCL drops such a field, and its layout then differs from the
    // header's (the fuzzer found heap corruption that way): refused.
    if (datatype < 0 || counts[i] == 0 || counts[i] > kMaxFieldCount) {
      return Status::Corrupt(fmt::format("{}: PCD header has a field of SIZE {} TYPE {:.4} COUNT {}",
                                         path, sizes[i], types[i], counts[i]));
    }
    pcl::PCLPointField f;
    f.name = names[i];
    f.offset = static_cast<uint32_t>(offset);
    f.datatype = static_cast<uint8_t>(datatype);
    f.count = static_cast<uint32_t>(counts[i]);
    c.fields.push_back(f);
    offset += sizes[i] * counts[i];
    if (offset > (1u << 24)) {
      return Status::Corrupt(fmt::format("{}: PCD header declares points of over 16 MB", path));
    }
  }
  c.width = static_cast<uint32_t>(*width);
  c.height = static_cast<uint32_t>(*height);
  c.point_step = static_cast<uint32_t>(offset);
  c.row_step = static_cast<uint32_t>(std::min<uint64_t>(offset * *width, UINT32_MAX));
  // Declared bytes beyond what the file could hold, even LZF-compressed (at
  // most about 100:1), are refused before anything is allocated for them.
  const uint64_t n = *width * *height, record = std::max<uint64_t>(offset, 1);
  constexpr uint64_t kMaxRatio = 128;
  if (n > (kMaxRatio * file_size + 4096) / record) {
    return Status::Corrupt(
        fmt::format("{}: PCD header declares {} points of {} bytes, more than a {}-byte file holds",
                    path, n, record, file_size));
  }
  return Status::Ok();
}

// Reads and checks the header; Ok when the data can be read. May throw (PCL).
Status ReadHeader(const std::string& path, PcdHeader* hd) {
  std::error_code ec;
  const uint64_t file_size = fs::file_size(path, ec);
  if (ec) return Status::IoError(fmt::format("{}: cannot stat: {}", path, ec.message()));
  if (Status s = ParseHeader(path, file_size, hd); !s.ok()) return s;
  const pcl::PCLPointCloud2& header_only = hd->cloud;
  // Validate the header before PCDReader::read: PCL 1.13 crashes on some
  // damaged files (e.g. a header without points) instead of failing.
  if (header_only.fields.empty()) {
    return Status::Corrupt(fmt::format("{}: not a PCD file (no FIELDS in the header)", path));
  }
  if (static_cast<uint64_t>(header_only.width) * header_only.height == 0 ||
      header_only.point_step == 0) {
    return Status::Corrupt(fmt::format("{}: PCD header declares no points", path));
  }
  if (!FindField(header_only, "x") || !FindField(header_only, "y") ||
      !FindField(header_only, "z")) {
    return Status::InvalidArgument(fmt::format("{}: PCD has no x/y/z fields", path));
  }
  const uint64_t payload =
      static_cast<uint64_t>(header_only.width) * header_only.height * header_only.point_step;
  hd->payload = payload;
  const unsigned int data_idx = hd->data_idx;
  if (hd->data_type == 1 && file_size < data_idx + payload) {
    return Status::Corrupt(
        fmt::format("{}: truncated PCD (binary data needs {} bytes, file has {})", path,
                    data_idx + payload, file_size - std::min<uint64_t>(file_size, data_idx)));
  }
  if (hd->data_type == 2) {
    uint32_t sizes[2] = {0, 0};
    std::ifstream in(path, std::ios::binary);
    in.seekg(data_idx);
    in.read(reinterpret_cast<char*>(sizes), sizeof(sizes));
    if (!in) return Status::Corrupt(fmt::format("{}: truncated PCD (no compressed data)", path));
    if (static_cast<uint64_t>(data_idx) + 8 + sizes[0] > file_size) {
      return Status::Corrupt(
          fmt::format("{}: truncated PCD (compressed data needs {} bytes, file has {})", path,
                      sizes[0], file_size - std::min<uint64_t>(file_size, data_idx + 8)));
    }
    if (sizes[1] != payload) {
      return Status::Corrupt(
          fmt::format("{}: damaged PCD (uncompressed size {} but the header needs {})", path,
                      sizes[1], payload));
    }
    hd->compressed_size = sizes[0];
  }
  return Status::Ok();
}

// ---------------------------------------------------------------------------
// The generic path: PCL reads the data into a point-major cloud.

// An unorganized cloud (N x 1 points in the camera frame) put on the image
// grid of `k`: every valid point goes to its pixel round(fx·x/z + cx),
// round(fy·y/z + cy); where several land on one pixel the nearest wins
// (a z-buffer); points outside the image are dropped. depth = z, so
// Unproject gives the point back within half a pixel.
Result<PcdFrame> ProjectUnorganized(const std::string& path, const pcl::PCLPointCloud2& cloud,
                                    const pcl::PCLPointField& fx_field,
                                    const pcl::PCLPointField& fy_field,
                                    const pcl::PCLPointField& fz_field,
                                    const pcl::PCLPointField* color_field,
                                    const pcl::PCLPointField* label_field, const Intrinsics& k) {
  if (k.width < 2 || k.height < 2 || !(k.fx > 0) || !(k.fy > 0)) {
    return Status::InvalidArgument(
        fmt::format("{}: PCD is not organized and the intrinsics to project it are invalid "
                    "({}x{}, fx {}, fy {})",
                    path, k.width, k.height, k.fx, k.fy));
  }
  const size_t n = static_cast<size_t>(cloud.width) * cloud.height;
  PcdFrame out;
  Frame& frame = out.frame;
  frame.name = path;
  frame.intrinsics = k;
  frame.depth.create(k.height, k.width, CV_32FC1);
  frame.depth.setTo(cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  frame.color.create(k.height, k.width, CV_8UC3);
  frame.color.setTo(cv::Scalar(128, 128, 128));
  if (label_field) out.labels = cv::Mat::zeros(k.height, k.width, CV_32SC1);
  size_t valid = 0;
  for (size_t i = 0; i < n; ++i) {
    const uint8_t* p = cloud.data.data() + i * cloud.point_step;
    const double x = ReadNumber(p, fx_field), y = ReadNumber(p, fy_field),
                 z = ReadNumber(p, fz_field);
    if (!(std::isfinite(x) && std::isfinite(y) && std::isfinite(z) && z > 0)) continue;
    const double uf = std::round(k.fx * x / z + k.cx), vf = std::round(k.fy * y / z + k.cy);
    if (!(uf >= 0 && uf < k.width && vf >= 0 && vf < k.height)) continue;
    const int u = static_cast<int>(uf), v = static_cast<int>(vf);
    float& d = frame.depth.at<float>(v, u);
    if (std::isfinite(d) && d <= z) continue;
    valid += !std::isfinite(d);
    d = static_cast<float>(z);
    if (color_field) frame.color.at<cv::Vec3b>(v, u) = ColorFromPacked(ReadPacked(p, *color_field));
    if (label_field) out.labels.at<int32_t>(v, u) = LabelFromNumber(ReadNumber(p, *label_field));
  }
  if (valid == 0) return NoValidDepth(path);
  out.intrinsics_fit_rms_px = 0;
  return out;
}

bool ReadRange(const std::string& path, uint64_t offset, uint64_t length, uint8_t* out);

// One ASCII value into its field's bytes at `q`: integers as integers
// (negative into unsigned wraps, as iostreams do), floats as floats ("nan"
// and anything unreadable NaN); an rgb/rgba field written as an integer
// (PCL writes the packed colour so) keeps those bits even when typed F.
void StoreAscii(std::string_view w, const pcl::PCLPointField& f, uint8_t* q) {
  const char* b = w.data();
  const char* e = b + w.size();
  auto put = [q](auto v) { std::memcpy(q, &v, sizeof(v)); };
  int64_t i = 0;
  const auto [ie, iec] = std::from_chars(b, e, i);
  const bool integer = iec == std::errc() && ie == e;
  uint64_t u = 0;
  bool unsigned_integer = false;
  if (!integer) {  // above INT64_MAX
    const auto [ue, uec] = std::from_chars(b, e, u);
    unsigned_integer = uec == std::errc() && ue == e;
  }
  if (f.datatype == pcl::PCLPointField::FLOAT32 || f.datatype == pcl::PCLPointField::FLOAT64) {
    if ((integer || unsigned_integer) && f.datatype == pcl::PCLPointField::FLOAT32 &&
        (f.name == "rgb" || f.name == "rgba")) {
      put(static_cast<uint32_t>(integer ? static_cast<uint64_t>(i) : u));
      return;
    }
    double d = std::numeric_limits<double>::quiet_NaN();
    const auto [de, dec] = std::from_chars(b, e, d);
    if (dec != std::errc() || de != e) d = std::numeric_limits<double>::quiet_NaN();
    if (f.datatype == pcl::PCLPointField::FLOAT32) {
      put(static_cast<float>(d));
    } else {
      put(d);
    }
    return;
  }
  const uint64_t bits = integer ? static_cast<uint64_t>(i) : unsigned_integer ? u : 0;
  switch (FieldSize(f.datatype)) {
    case 1:
      put(static_cast<uint8_t>(bits));
      break;
    case 2:
      put(static_cast<uint16_t>(bits));
      break;
    default:
      put(static_cast<uint32_t>(bits));
  }
}

// The data of a DATA ascii or DATA binary file, point-major into cloud.data
// with the header's layout: ascii as WIDTH x HEIGHT non-empty lines, each one
// value per field element (a line with another number of values, or too few
// lines, is refused naming the line); binary as the bytes after the header.
Status ReadBody(const std::string& path, const PcdHeader& hd, pcl::PCLPointCloud2* cloud) {
  *cloud = hd.cloud;
  cloud->data.assign(hd.payload, 0);
  if (hd.data_type == 1) {
    return ReadRange(path, hd.data_idx, hd.payload, cloud->data.data()) ? Status::Ok()
                                                                     : DataUnreadable(path);
  }
  std::ifstream in(path, std::ios::binary);
  in.seekg(hd.data_idx);
  if (!in) return DataUnreadable(path);
  size_t elems = 0;
  for (const auto& f : hd.cloud.fields) elems += f.count;
  const uint64_t points = static_cast<uint64_t>(hd.cloud.width) * hd.cloud.height;
  uint64_t got = 0, line_no = 0;
  std::string line;
  std::vector<std::string_view> words;
  while (got < points && std::getline(in, line)) {
    ++line_no;
    words = Words(line);
    if (words.empty()) continue;
    if (words.size() != elems) {
      return Status::Corrupt(fmt::format("{}: PCD data line {} has {} values, the fields need {}",
                                         path, line_no, words.size(), elems));
    }
    uint8_t* p = cloud->data.data() + got * hd.cloud.point_step;
    size_t k = 0;
    for (const auto& f : hd.cloud.fields) {
      const size_t size = FieldSize(f.datatype);
      for (uint32_t c = 0; c < f.count; ++c) StoreAscii(words[k++], f, p + f.offset + c * size);
    }
    ++got;
  }
  if (got < points) {
    return Status::Corrupt(fmt::format("{}: truncated PCD ({} of {} points)", path, got, points));
  }
  return Status::Ok();
}

Result<PcdFrame> ReadGeneric(const std::string& path, const PcdHeader& hd,
                             const PcdReadOptions& options) {
  pcl::PCLPointCloud2 cloud;
  if (hd.data_type == 2) {
    // binary_compressed with "_" padding fields (what PlainLayout leaves
    // out): PCL's reader, given a header that passed ParseHeader and LZF
    // sizes that ReadHeader checked.
    Eigen::Vector4f origin;
    Eigen::Quaternionf orientation;
    int version = 0;
    pcl::PCDReader reader;
    int rc = -1;
    try {
      rc = reader.read(path, cloud, origin, orientation, version);
    } catch (const std::exception& e) {
      return Status::Corrupt(fmt::format("{}: cannot read PCD: {}", path, e.what()));
    }
    if (rc < 0) return DataUnreadable(path);
  } else if (Status s = ReadBody(path, hd, &cloud); !s.ok()) {
    return s;
  }

  const int w = static_cast<int>(cloud.width), h = static_cast<int>(cloud.height);
  if (static_cast<uint64_t>(cloud.data.size()) < static_cast<uint64_t>(w) * h * cloud.point_step) {
    return Status::Corrupt(fmt::format("{}: PCD data shorter than {}x{} points", path, w, h));
  }
  const auto* fx_field = FindField(cloud, "x");
  const auto* fy_field = FindField(cloud, "y");
  const auto* fz_field = FindField(cloud, "z");
  if (!fx_field || !fy_field || !fz_field) {
    return Status::InvalidArgument(fmt::format("{}: PCD has no x/y/z fields", path));
  }
  for (const auto* f : {fx_field, fy_field, fz_field}) {
    if (FieldSize(f->datatype) == 0 || f->offset + FieldSize(f->datatype) > cloud.point_step) {
      return Status::Corrupt(fmt::format("{}: bad x/y/z field layout", path));
    }
  }
  const pcl::PCLPointField* color_field = FindField(cloud, "rgba");
  if (!color_field) color_field = FindField(cloud, "rgb");
  if (color_field &&
      (FieldSize(color_field->datatype) != 4 || color_field->offset + 4 > cloud.point_step)) {
    color_field = nullptr;
  }
  const pcl::PCLPointField* label_field = FindField(cloud, "label");
  if (label_field && (FieldSize(label_field->datatype) == 0 ||
                      label_field->offset + FieldSize(label_field->datatype) > cloud.point_step)) {
    label_field = nullptr;
  }

  if (h <= 1 || w <= 1) {
    return ProjectUnorganized(path, cloud, *fx_field, *fy_field, *fz_field, color_field,
                              label_field, options.unorganized);
  }
  PcdFrame out;
  Frame& frame = out.frame;
  frame.name = path;
  frame.depth.create(h, w, CV_32FC1);
  frame.color.create(h, w, CV_8UC3);
  if (!color_field) frame.color.setTo(cv::Scalar(128, 128, 128));
  if (label_field) out.labels.create(h, w, CV_32SC1);

  FitSamples samples(static_cast<size_t>(w) * h / 4);
  size_t valid = 0;
  for (int v = 0; v < h; ++v) {
    float* drow = frame.depth.ptr<float>(v);
    cv::Vec3b* crow = frame.color.ptr<cv::Vec3b>(v);
    int32_t* lrow = label_field ? out.labels.ptr<int32_t>(v) : nullptr;
    for (int u = 0; u < w; ++u) {
      const uint8_t* p = cloud.data.data() + (static_cast<size_t>(v) * w + u) * cloud.point_step;
      valid += AddPoint(ReadNumber(p, *fx_field), ReadNumber(p, *fy_field),
                        ReadNumber(p, *fz_field), u, v, &drow[u], &samples);
      if (color_field) crow[u] = ColorFromPacked(ReadPacked(p, *color_field));
      if (lrow) lrow[u] = LabelFromNumber(ReadNumber(p, *label_field));
    }
  }
  if (valid == 0) return NoValidDepth(path);
  SetIntrinsics(w, h, samples, &out);
  return out;
}

// ---------------------------------------------------------------------------
// The fast path: the data read in place from the file's bytes.

// True when the fields lie one after the other with known types, as every
// PCL writer stores them; then field f of point i is at
//   binary:            data + i·point_step + offset_f
//   binary_compressed: data + offset_f·points + i·size_f·count_f
// "_" (padding) fields are plain bytes in binary data; PCDReader leaves them
// out of binary_compressed data but not out of the offsets, so those files
// take the generic path, which reproduces what PCL makes of them.
bool PlainLayout(const pcl::PCLPointCloud2& c, bool compressed) {
  uint64_t offset = 0;
  for (const auto& f : c.fields) {
    const size_t size = FieldSize(f.datatype);
    if ((compressed && f.name == "_") || size == 0 || f.count < 1 || f.offset != offset) {
      return false;
    }
    offset += static_cast<uint64_t>(size) * f.count;
  }
  return offset == c.point_step;
}

// Reads `length` bytes at `offset` of the file; false when it cannot.
bool ReadRange(const std::string& path, uint64_t offset, uint64_t length, uint8_t* out) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return false;
  uint64_t done = 0;
  while (done < length) {
    const ssize_t n = ::pread(fd, out + done, length - done, static_cast<off_t>(offset + done));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    done += static_cast<uint64_t>(n);
  }
  ::close(fd);
  return done == length;
}

// One field of every point: element 0 of point i is at p + i·stride.
struct Column {
  const uint8_t* p = nullptr;
  size_t stride = 0;
  uint8_t datatype = 0;
  const uint8_t* at(size_t i) const { return p + i * stride; }
};

// Depth (and the fit samples) from x/y/z; kFloat: all three FLOAT32.
template <bool kFloat>
size_t FillDepth(const Column& x, const Column& y, const Column& z, int w, int h, cv::Mat* depth,
                 FitSamples* samples) {
  size_t valid = 0;
  for (int v = 0; v < h; ++v) {
    float* drow = depth->ptr<float>(v);
    const size_t row = static_cast<size_t>(v) * w;
    for (int u = 0; u < w; ++u) {
      const size_t i = row + u;
      if constexpr (kFloat) {
        valid += AddPoint(Load<float>(x.at(i)), Load<float>(y.at(i)), Load<float>(z.at(i)), u, v,
                          &drow[u], samples);
      } else {
        valid += AddPoint(LoadNumber(x.at(i), x.datatype), LoadNumber(y.at(i), y.datatype),
                          LoadNumber(z.at(i), z.datatype), u, v, &drow[u], samples);
      }
    }
  }
  return valid;
}

void FillColor(const Column& c, cv::Mat* color) {
  const int w = color->cols;
  for (int v = 0; v < color->rows; ++v) {
    cv::Vec3b* crow = color->ptr<cv::Vec3b>(v);
    const size_t row = static_cast<size_t>(v) * w;
    for (int u = 0; u < w; ++u) crow[u] = ColorFromPacked(Load<uint32_t>(c.at(row + u)));
  }
}

void FillLabels(const Column& l, cv::Mat* labels) {
  const int w = labels->cols;
  for (int v = 0; v < labels->rows; ++v) {
    int32_t* lrow = labels->ptr<int32_t>(v);
    const size_t row = static_cast<size_t>(v) * w;
    switch (l.datatype) {
      case pcl::PCLPointField::INT32:
        for (int u = 0; u < w; ++u) lrow[u] = Load<int32_t>(l.at(row + u));
        break;
      case pcl::PCLPointField::UINT32:
        // As LabelFromNumber: above INT32_MAX → INT32_MIN.
        for (int u = 0; u < w; ++u) {
          const uint32_t s = Load<uint32_t>(l.at(row + u));
          lrow[u] =
              s <= 0x7fffffffu ? static_cast<int32_t>(s) : std::numeric_limits<int32_t>::min();
        }
        break;
      default:
        for (int u = 0; u < w; ++u) {
          lrow[u] = LabelFromNumber(LoadNumber(l.at(row + u), l.datatype));
        }
    }
  }
}

Result<PcdFrame> ReadFast(const std::string& path, const PcdHeader& hd) {
  const pcl::PCLPointCloud2& c = hd.cloud;
  const bool compressed = hd.data_type == 2;
  const uint64_t offset = compressed ? hd.data_idx + uint64_t{8} : hd.data_idx;
  const uint64_t length = compressed ? hd.compressed_size : hd.payload;
  std::unique_ptr<uint8_t[]> raw(new uint8_t[length]);
  if (!ReadRange(path, offset, length, raw.get())) return DataUnreadable(path);
  const uint8_t* data = raw.get();
  std::unique_ptr<uint8_t[]> unpacked;
  if (compressed) {
    // LZF gives at most 88 bytes per input byte (a 3-byte back reference
    // copies 264): a larger claim cannot decompress, so do not allocate it.
    if (hd.payload > 88 * length) return DataUnreadable(path);
    unpacked.reset(new uint8_t[hd.payload]);
    const size_t got = internal::LzfDecompress(raw.get(), length, unpacked.get(), hd.payload);
    if (got != hd.payload) return DataUnreadable(path);
    raw.reset();
    data = unpacked.get();
  }

  const int w = static_cast<int>(c.width), h = static_cast<int>(c.height);
  if (h <= 1 || w <= 1) return NotOrganized(path, w, h);
  const uint64_t points = static_cast<uint64_t>(c.width) * c.height;
  auto column = [&](const pcl::PCLPointField* f) {
    if (compressed) {
      return Column{data + f->offset * points, FieldSize(f->datatype) * f->count, f->datatype};
    }
    return Column{data + f->offset, c.point_step, f->datatype};
  };
  const pcl::PCLPointField* fx_field = FindField(c, "x");
  const pcl::PCLPointField* fy_field = FindField(c, "y");
  const pcl::PCLPointField* fz_field = FindField(c, "z");
  const pcl::PCLPointField* color_field = FindField(c, "rgba");
  if (!color_field) color_field = FindField(c, "rgb");
  if (color_field && FieldSize(color_field->datatype) != 4) color_field = nullptr;
  const pcl::PCLPointField* label_field = FindField(c, "label");

  PcdFrame out;
  Frame& frame = out.frame;
  frame.name = path;
  frame.depth.create(h, w, CV_32FC1);
  frame.color.create(h, w, CV_8UC3);
  const Column x = column(fx_field), y = column(fy_field), z = column(fz_field);
  FitSamples samples(static_cast<size_t>(w) * h / 4);
  const bool all_float = x.datatype == pcl::PCLPointField::FLOAT32 &&
                         y.datatype == pcl::PCLPointField::FLOAT32 &&
                         z.datatype == pcl::PCLPointField::FLOAT32;
  const size_t valid = all_float ? FillDepth<true>(x, y, z, w, h, &frame.depth, &samples)
                                 : FillDepth<false>(x, y, z, w, h, &frame.depth, &samples);
  if (color_field) {
    FillColor(column(color_field), &frame.color);
  } else {
    frame.color.setTo(cv::Scalar(128, 128, 128));
  }
  if (label_field) {
    out.labels.create(h, w, CV_32SC1);
    FillLabels(column(label_field), &out.labels);
  }
  if (valid == 0) return NoValidDepth(path);
  SetIntrinsics(w, h, samples, &out);
  return out;
}

}  // namespace

namespace internal {

Result<PcdFrame> ReadPcdFrameVia(const std::string& path, bool allow_fast, PcdReadPath* used,
                                 const PcdReadOptions& options) {
  if (used) *used = PcdReadPath::kNone;
  std::error_code ec;
  if (!fs::exists(path, ec)) return Status::NotFound(fmt::format("{}: no such PCD file", path));
  if (!fs::is_regular_file(path, ec)) {
    return Status::InvalidArgument(fmt::format("{}: not a regular file", path));
  }
  PcdHeader hd;
  try {
    if (Status s = ReadHeader(path, &hd); !s.ok()) return s;
    // Unorganized clouds are projected by the generic path.
    if (allow_fast && hd.data_type != 0 && hd.cloud.height > 1 && hd.cloud.width > 1 &&
        PlainLayout(hd.cloud, hd.data_type == 2)) {
      if (used) *used = hd.data_type == 2 ? PcdReadPath::kCompressed : PcdReadPath::kBinary;
      return ReadFast(path, hd);
    }
  } catch (const std::exception& e) {
    return Status::Corrupt(fmt::format("{}: cannot read PCD: {}", path, e.what()));
  }
  if (used) *used = PcdReadPath::kGeneric;
  return ReadGeneric(path, hd, options);
}

Status WritePclCloud(const std::string& path, const std::vector<PcdFieldSpec>& fields,
                     uint32_t width, uint32_t height, const std::vector<uint8_t>& data,
                     PcdFormat format) {
  pcl::PCLPointCloud2 cloud;
  uint32_t offset = 0;
  for (const auto& spec : fields) {
    pcl::PCLPointField f;
    f.name = spec.name;
    f.offset = offset;
    f.count = spec.count;
    const int type = pcl::getFieldType(static_cast<int>(spec.size), spec.type);
    if (type < 0 || FieldSize(static_cast<uint8_t>(type)) != spec.size) {
      return Status::InvalidArgument(
          fmt::format("{}: bad field type {}{}", path, spec.type, spec.size));
    }
    f.datatype = static_cast<uint8_t>(type);
    offset += spec.size * spec.count;
    cloud.fields.push_back(f);
  }
  cloud.width = width;
  cloud.height = height;
  cloud.point_step = offset;
  cloud.row_step = offset * width;
  cloud.is_dense = false;
  if (data.size() != static_cast<size_t>(cloud.row_step) * height) {
    return Status::InvalidArgument(fmt::format("{}: data size does not match the fields", path));
  }
  cloud.data = data;
  pcl::PCDWriter writer;
  int rc = -1;
  try {
    switch (format) {
      case PcdFormat::kAscii:
        rc = writer.writeASCII(path, cloud);
        break;
      case PcdFormat::kBinary:
        rc = writer.writeBinary(path, cloud);
        break;
      case PcdFormat::kBinaryCompressed:
        rc = writer.writeBinaryCompressed(path, cloud);
        break;
    }
  } catch (const std::exception& e) {
    return Status::IoError(fmt::format("{}: cannot write PCD: {}", path, e.what()));
  }
  if (rc < 0) return Status::IoError(fmt::format("{}: cannot write PCD", path));
  return Status::Ok();
}

}  // namespace internal

Result<PcdFrame> ReadPcdFrame(const std::string& path, const PcdReadOptions& options) {
  return internal::ReadPcdFrameVia(path, /*allow_fast=*/true, nullptr, options);
}

Status WritePcdFrame(const std::string& path, const Frame& frame, const cv::Mat& labels,
                     bool binary_compressed) {
  if (frame.depth.empty() || frame.depth.type() != CV_32FC1) {
    return Status::InvalidArgument(fmt::format("{}: frame depth must be CV_32FC1", path));
  }
  if (frame.color.size() != frame.depth.size() || frame.color.type() != CV_8UC3) {
    return Status::InvalidArgument(
        fmt::format("{}: frame color must be CV_8UC3 of the depth's size", path));
  }
  if (!labels.empty() && (labels.size() != frame.depth.size() || labels.type() != CV_32SC1)) {
    return Status::InvalidArgument(
        fmt::format("{}: labels must be CV_32SC1 of the frame's size", path));
  }
  const int w = frame.depth.cols, h = frame.depth.rows;
  pcl::PointCloud<pcl::PointXYZRGBL> cloud(w, h);
  cloud.is_dense = false;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      auto& p = cloud.at(u, v);
      const float z = frame.depth.at<float>(v, u);
      if (std::isfinite(z) && z > 0) {
        const Eigen::Vector3d q = frame.intrinsics.Unproject(u, v, z);
        p.x = static_cast<float>(q.x());
        p.y = static_cast<float>(q.y());
        p.z = z;
      } else {
        p.x = p.y = p.z = nan;
      }
      const cv::Vec3b c = frame.color.at<cv::Vec3b>(v, u);
      p.r = c[2];
      p.g = c[1];
      p.b = c[0];
      p.a = 0;
      p.label = labels.empty() ? 0u : static_cast<uint32_t>(labels.at<int32_t>(v, u));
    }
  }
  pcl::PCDWriter writer;
  int rc = -1;
  try {
    rc = binary_compressed ? writer.writeBinaryCompressed(path, cloud)
                           : writer.writeASCII(path, cloud);
  } catch (const std::exception& e) {
    return Status::IoError(fmt::format("{}: cannot write PCD: {}", path, e.what()));
  }
  if (rc < 0) return Status::IoError(fmt::format("{}: cannot write PCD", path));
  return Status::Ok();
}

Result<std::unique_ptr<PcdSource>> PcdSource::Open(const std::string& file_or_dir,
                                                   const PcdReadOptions& options) {
  std::error_code ec;
  if (!fs::exists(file_or_dir, ec)) {
    return Status::NotFound(fmt::format("{}: no such PCD file or directory", file_or_dir));
  }
  std::vector<std::string> files;
  if (fs::is_directory(file_or_dir, ec)) {
    for (const auto& e : fs::directory_iterator(file_or_dir, ec)) {
      if (e.path().extension() == ".pcd") files.push_back(e.path().string());
    }
    std::sort(files.begin(), files.end(), NaturalLess);
    if (files.empty())
      return Status::NotFound(fmt::format("{}: directory has no *.pcd files", file_or_dir));
  } else {
    files.push_back(file_or_dir);
  }
  return std::unique_ptr<PcdSource>(new PcdSource(file_or_dir, std::move(files), options));
}

Result<PcdFrame> PcdSource::NextPcd() {
  if (next_ >= files_.size()) return Status::EndOfStream();
  const size_t index = next_++;
  auto r = ReadPcdFrame(files_[index], options_);
  if (!r.ok()) return r.status();
  r->frame.stamp_ns = static_cast<int64_t>(index) * 1'000'000'000LL / 30;
  return r;
}

Result<Frame> PcdSource::Next() {
  auto r = NextPcd();
  if (!r.ok()) return r.status();
  return std::move(r->frame);
}

std::string PcdSource::Describe() const {
  return fmt::format("pcd:{} ({} file{})", path_, files_.size(), files_.size() == 1 ? "" : "s");
}

Result<std::unique_ptr<FrameSource>> OpenPcdSource(const std::string& file_or_dir,
                                                   const PcdReadOptions& options) {
  auto r = PcdSource::Open(file_or_dir, options);
  if (!r.ok()) return r.status();
  return std::unique_ptr<FrameSource>(std::move(r).value());
}

}  // namespace scenekb::perception
