#include "oriented_footprint.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "scenekb/perception/world/field_of_view.h"

namespace scenekb::perception::world_internal {

bool OrientedFromDepth(const Detection& d, const cv::Rect& rect, const Frame& frame,
                       const Eigen::Isometry3d& model_T_camera, double yaw_rad,
                       const WorldModelConfig& config, OrientedView* out) {
  if (frame.depth.empty() || rect.empty() || d.mask.empty()) return false;
  const int stride = std::max(1, config.depth_box_stride);
  std::vector<cv::Point2f> xy;
  for (int v = rect.y; v < rect.y + rect.height; v += stride) {
    const uint8_t* m = d.mask.ptr<uint8_t>(v);
    for (int u = rect.x; u < rect.x + rect.width; u += stride) {
      if (!m[u]) continue;
      const double z = DepthAt(frame.depth, u, v);
      if (!std::isfinite(z) || z <= 0) continue;
      const Eigen::Vector3d p = model_T_camera * frame.intrinsics.Unproject(u, v, z);
      xy.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()));
    }
  }
  if (xy.size() < 10) return false;
  std::vector<cv::Point2f> hull;
  cv::convexHull(xy, hull);
  if (!std::isfinite(yaw_rad)) yaw_rad = cv::minAreaRect(hull).angle * M_PI / 180.0;
  const Eigen::Vector2d ax(std::cos(yaw_rad), std::sin(yaw_rad)), ay(-ax.y(), ax.x());
  std::array<std::vector<double>, 4> proj;
  for (const cv::Point2f& q : xy) {
    proj[0].push_back(ax.x() * q.x + ax.y() * q.y);
    proj[1].push_back(ay.x() * q.x + ay.y() * q.y);
    proj[2].push_back(q.x);
    proj[3].push_back(q.y);
  }
  const double q = config.depth_box_quantile;
  Eigen::Vector4d lo, hi;
  for (int k = 0; k < 4; ++k) {
    auto& a = proj[k];
    const size_t i_lo = static_cast<size_t>(q * (a.size() - 1));
    const size_t i_hi = static_cast<size_t>((1 - q) * (a.size() - 1));
    std::nth_element(a.begin(), a.begin() + static_cast<long>(i_lo), a.end());
    lo[k] = a[i_lo];
    std::nth_element(a.begin(), a.begin() + static_cast<long>(i_hi), a.end());
    hi[k] = a[i_hi];
  }
  OrientedRect& r = out->rect;
  r.size = (hi - lo).head<2>();
  const Eigen::Vector2d mid = ((lo + hi) / 2).head<2>();
  r.center = ax * mid.x() + ay * mid.y();
  r.yaw_rad = std::remainder(yaw_rad, M_PI);
  out->visible_lo = lo.tail<2>();
  out->visible_hi = hi.tail<2>();
  const double area = r.size.x() * r.size.y();
  out->fill = area > 0 ? cv::contourArea(hull) / area : 0.0;
  return true;
}

bool FaceYaw(const Detection& d, const cv::Rect& rect, const Frame& frame,
             const Eigen::Isometry3d& model_T_camera, const WorldModelConfig& config,
             double* yaw_rad) {
  if (frame.depth.empty() || rect.empty() || d.mask.empty()) return false;
  constexpr double kPi = 3.14159265358979323846;
  const double max_nz = std::sin(15 * kPi / 180), near_peak = 5 * kPi / 180;
  const int stride = std::max(1, config.depth_box_stride);
  const Intrinsics& K = frame.intrinsics;
  const Eigen::Matrix3d R = model_T_camera.rotation();
  const cv::Rect image(0, 0, frame.depth.cols, frame.depth.rows);
  auto masked = [&](int u, int v) {
    return image.contains(cv::Point(u, v)) && d.mask.at<uint8_t>(v, u) != 0;
  };
  std::vector<double> folded;  // 4 * azimuth, in [-pi, pi)
  for (int v = rect.y; v < rect.y + rect.height; v += stride) {
    for (int u = rect.x; u < rect.x + rect.width; u += stride) {
      if (!masked(u, v)) continue;
      const double z = DepthAt(frame.depth, u, v);
      if (!std::isfinite(z)) continue;
      const int k = std::max(1, static_cast<int>(std::lround(config.face_arm * K.fx / z)));
      if (!masked(u - k, v) || !masked(u + k, v) || !masked(u, v - k) || !masked(u, v + k))
        continue;
      const double zl = DepthAt(frame.depth, u - k, v), zr = DepthAt(frame.depth, u + k, v);
      const double zt = DepthAt(frame.depth, u, v - k), zb = DepthAt(frame.depth, u, v + k);
      if (!std::isfinite(zl) || !std::isfinite(zr) || !std::isfinite(zt) || !std::isfinite(zb))
        continue;
      const Eigen::Vector3d du = K.Unproject(u + k, v, zr) - K.Unproject(u - k, v, zl);
      const Eigen::Vector3d dv = K.Unproject(u, v + k, zb) - K.Unproject(u, v - k, zt);
      const Eigen::Vector3d n = R * du.cross(dv);
      const double len = n.norm();
      if (!(len > 0) || std::abs(n.z()) > max_nz * len) continue;
      folded.push_back(std::remainder(4 * std::atan2(n.y(), n.x()), 2 * kPi));
    }
  }
  if (folded.size() < 30) return false;
  // The histogram's peak (bins of 4 degrees of folded angle, 1 of yaw;
  // each bin with its two neighbours), then the circular mean near it.
  constexpr int kBins = 90;
  std::array<int, kBins> hist{};
  auto bin = [&](double a) {
    return std::clamp(static_cast<int>((a + kPi) / (2 * kPi) * kBins), 0, kBins - 1);
  };
  for (double a : folded) ++hist[bin(a)];
  int best = 0, best_count = -1;
  for (int b = 0; b < kBins; ++b) {
    const int c = hist[(b + kBins - 1) % kBins] + hist[b] + hist[(b + 1) % kBins];
    if (c > best_count) best_count = c, best = b;
  }
  const double peak = -kPi + (best + 0.5) * 2 * kPi / kBins;
  double sx = 0, sy = 0;
  size_t close = 0;
  for (double a : folded) {
    if (std::abs(std::remainder(a - peak, 2 * kPi)) > 4 * near_peak) continue;
    sx += std::cos(a), sy += std::sin(a), ++close;
  }
  if (2 * close < folded.size()) return false;
  *yaw_rad = std::atan2(sy, sx) / 4;
  return true;
}

void GrowToHold(OrientedRect* r, const Eigen::Vector2d& p) {
  const Eigen::Vector2d ax(std::cos(r->yaw_rad), std::sin(r->yaw_rad)), ay(-ax.y(), ax.x());
  const Eigen::Vector2d d = p - r->center;
  const Eigen::Vector2d local(ax.dot(d), ay.dot(d));
  const Eigen::Vector2d lo = (-r->size / 2).cwiseMin(local), hi = (r->size / 2).cwiseMax(local);
  const Eigen::Vector2d mid = (lo + hi) / 2;
  r->center += ax * mid.x() + ay * mid.y();
  r->size = hi - lo;
}

OrientedRect AlignYaw(OrientedRect r, double yaw_rad) {
  const double d = std::remainder(r.yaw_rad - yaw_rad, M_PI / 2);
  const long quarter = std::lround((r.yaw_rad - yaw_rad - d) / (M_PI / 2));
  if (quarter % 2 != 0) std::swap(r.size.x(), r.size.y());
  r.yaw_rad = yaw_rad + d;
  return r;
}

}  // namespace scenekb::perception::world_internal
