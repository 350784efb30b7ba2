// Organized PCD files <-> Frames. The only place PCD parsing happens; fields
// are read generically from pcl::PCLPointCloud2 so any x/y/z/rgb(a)/label
// layout works without template instantiations.
#include "scenekb/perception/pcd_io.h"

#include <fmt/format.h>
#include <pcl/PCLPointCloud2.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>

namespace scenekb::perception {
namespace {

namespace fs = std::filesystem;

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

// Reads field `f` of the point at `p` as a double (numeric conversion).
double ReadNumber(const uint8_t* p, const pcl::PCLPointField& f) {
  const uint8_t* q = p + f.offset;
  switch (f.datatype) {
    case pcl::PCLPointField::INT8: {
      int8_t v;
      std::memcpy(&v, q, 1);
      return v;
    }
    case pcl::PCLPointField::UINT8: {
      uint8_t v;
      std::memcpy(&v, q, 1);
      return v;
    }
    case pcl::PCLPointField::INT16: {
      int16_t v;
      std::memcpy(&v, q, 2);
      return v;
    }
    case pcl::PCLPointField::UINT16: {
      uint16_t v;
      std::memcpy(&v, q, 2);
      return v;
    }
    case pcl::PCLPointField::INT32: {
      int32_t v;
      std::memcpy(&v, q, 4);
      return v;
    }
    case pcl::PCLPointField::UINT32: {
      uint32_t v;
      std::memcpy(&v, q, 4);
      return v;
    }
    case pcl::PCLPointField::FLOAT32: {
      float v;
      std::memcpy(&v, q, 4);
      return v;
    }
    case pcl::PCLPointField::FLOAT64: {
      double v;
      std::memcpy(&v, q, 8);
      return v;
    }
    default:
      return std::numeric_limits<double>::quiet_NaN();
  }
}

// Packed color: the 4 bytes of an rgb/rgba field, whatever its declared type
// (PCL writes rgb as FLOAT32 holding the packed bits, rgba as UINT32).
uint32_t ReadPacked(const uint8_t* p, const pcl::PCLPointField& f) {
  uint32_t v = 0;
  std::memcpy(&v, p + f.offset, 4);
  return v;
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

}  // namespace

Result<PcdFrame> ReadPcdFrame(const std::string& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) return Status::NotFound(fmt::format("{}: no such PCD file", path));
  if (!fs::is_regular_file(path, ec)) {
    return Status::InvalidArgument(fmt::format("{}: not a regular file", path));
  }

  pcl::PCLPointCloud2 cloud;
  Eigen::Vector4f origin;
  Eigen::Quaternionf orientation;
  int version = 0;
  pcl::PCDReader reader;
  int rc = -1;
  try {
    // Header first: PCDReader::read on a damaged header can misreport, so
    // check it separately for a clearer message.
    pcl::PCLPointCloud2 header_only;
    int data_type = 0;
    unsigned int data_idx = 0;
    if (reader.readHeader(path, header_only, origin, orientation, version, data_type, data_idx) <
        0) {
      return Status::Corrupt(fmt::format("{}: unreadable PCD header", path));
    }
    // Validate the header before PCDReader::read: PCL 1.13 crashes on some
    // damaged files (e.g. a header without points) instead of failing.
    if (header_only.fields.empty()) {
      return Status::Corrupt(fmt::format("{}: not a PCD file (no FIELDS in the header)", path));
    }
    if (static_cast<uint64_t>(header_only.width) * header_only.height == 0 ||
        header_only.point_step == 0) {
      return Status::Corrupt(fmt::format("{}: PCD header declares no points", path));
    }
    if (header_only.height <= 1) {
      return Status::InvalidArgument(
          fmt::format("{}: PCD is not organized ({}x{}); an image-shaped cloud is needed", path,
                      header_only.width, header_only.height));
    }
    if (!FindField(header_only, "x") || !FindField(header_only, "y") ||
        !FindField(header_only, "z")) {
      return Status::InvalidArgument(fmt::format("{}: PCD has no x/y/z fields", path));
    }
    const uint64_t payload =
        static_cast<uint64_t>(header_only.width) * header_only.height * header_only.point_step;
    const uint64_t file_size = fs::file_size(path, ec);
    if (ec) return Status::IoError(fmt::format("{}: cannot stat: {}", path, ec.message()));
    if (data_type == 1 && file_size < data_idx + payload) {
      return Status::Corrupt(
          fmt::format("{}: truncated PCD (binary data needs {} bytes, file has {})", path,
                      data_idx + payload, file_size - std::min<uint64_t>(file_size, data_idx)));
    }
    if (data_type == 2) {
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
    }
    rc = reader.read(path, cloud, origin, orientation, version);
  } catch (const std::exception& e) {
    return Status::Corrupt(fmt::format("{}: cannot read PCD: {}", path, e.what()));
  }
  if (rc < 0)
    return Status::Corrupt(fmt::format("{}: cannot read PCD data (damaged or truncated)", path));

  const int w = static_cast<int>(cloud.width), h = static_cast<int>(cloud.height);
  if (h <= 1 || w <= 1) {
    return Status::InvalidArgument(fmt::format(
        "{}: PCD is not organized ({}x{}); an image-shaped cloud is needed", path, w, h));
  }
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

  PcdFrame out;
  Frame& frame = out.frame;
  frame.name = path;
  frame.depth.create(h, w, CV_32FC1);
  frame.color.create(h, w, CV_8UC3);
  if (!color_field) frame.color.setTo(cv::Scalar(128, 128, 128));
  if (label_field) out.labels.create(h, w, CV_32SC1);

  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::vector<double> ax, au, ay, av;
  ax.reserve(static_cast<size_t>(w) * h / 4);
  au.reserve(ax.capacity());
  ay.reserve(ax.capacity());
  av.reserve(ax.capacity());
  size_t valid = 0;
  for (int v = 0; v < h; ++v) {
    float* drow = frame.depth.ptr<float>(v);
    cv::Vec3b* crow = frame.color.ptr<cv::Vec3b>(v);
    int32_t* lrow = label_field ? out.labels.ptr<int32_t>(v) : nullptr;
    for (int u = 0; u < w; ++u) {
      const uint8_t* p = cloud.data.data() + (static_cast<size_t>(v) * w + u) * cloud.point_step;
      const double x = ReadNumber(p, *fx_field);
      const double y = ReadNumber(p, *fy_field);
      const double z = ReadNumber(p, *fz_field);
      const bool ok = std::isfinite(x) && std::isfinite(y) && std::isfinite(z) && z > 0 &&
                      !(x == 0 && y == 0 && z == 0);
      drow[u] = ok ? static_cast<float>(z) : nan;
      if (ok) {
        ++valid;
        // Subsample for the intrinsics fit (every 4th point is plenty).
        if (((u + v) & 3) == 0) {
          ax.push_back(x / z);
          au.push_back(u);
          ay.push_back(y / z);
          av.push_back(v);
        }
      }
      if (color_field) {
        const uint32_t c = ReadPacked(p, *color_field);
        crow[u] = cv::Vec3b(c & 255, (c >> 8) & 255, (c >> 16) & 255);
      }
      if (lrow) lrow[u] = static_cast<int32_t>(ReadNumber(p, *label_field));
    }
  }
  if (valid == 0) {
    return Status::InvalidArgument(
        fmt::format("{}: no valid depth (every point is NaN or zero)", path));
  }

  Intrinsics& k = frame.intrinsics;
  k.width = w;
  k.height = h;
  double fxv = 0, cxv = 0, fyv = 0, cyv = 0, ex = 0, ey = 0;
  if (FitAxis(ax, au, &fxv, &cxv, &ex) && FitAxis(ay, av, &fyv, &cyv, &ey)) {
    k.fx = fxv;
    k.cx = cxv;
    k.fy = fyv;
    k.cy = cyv;
    out.intrinsics_fit_rms_px = std::sqrt((ex + ey) / (2.0 * ax.size()));
  } else {
    k.fx = k.fy = 525.0 * w / 640.0;
    k.cx = (w - 1) / 2.0;
    k.cy = (h - 1) / 2.0;
    out.intrinsics_fit_rms_px = -1;
  }
  return out;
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

Result<std::unique_ptr<PcdSource>> PcdSource::Open(const std::string& file_or_dir) {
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
  return std::unique_ptr<PcdSource>(new PcdSource(file_or_dir, std::move(files)));
}

Result<PcdFrame> PcdSource::NextPcd() {
  if (next_ >= files_.size()) return Status::EndOfStream();
  const size_t index = next_++;
  auto r = ReadPcdFrame(files_[index]);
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

Result<std::unique_ptr<FrameSource>> OpenPcdSource(const std::string& file_or_dir) {
  auto r = PcdSource::Open(file_or_dir);
  if (!r.ok()) return r.status();
  return std::unique_ptr<FrameSource>(std::move(r).value());
}

}  // namespace scenekb::perception
