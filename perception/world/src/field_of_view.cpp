#include "scenekb/perception/world/field_of_view.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace scenekb::perception {

Status FieldOfViewConfig::Validate() const {
  if (!(std::isfinite(min_range) && std::isfinite(max_range) && min_range >= 0 &&
        max_range > min_range)) {
    return Status::InvalidArgument("field of view: need 0 <= min_range < max_range (finite)");
  }
  if (image_margin_px < 0) return Status::InvalidArgument("field of view: image_margin_px < 0");
  if (!(std::isfinite(occlusion_margin) && occlusion_margin >= 0)) {
    return Status::InvalidArgument("field of view: occlusion_margin must be finite and >= 0");
  }
  if (!(min_visible_fraction >= 0 && min_visible_fraction <= 1)) {
    return Status::InvalidArgument("field of view: min_visible_fraction must be in [0, 1]");
  }
  if (samples_per_axis < 1) return Status::InvalidArgument("field of view: samples_per_axis < 1");
  if (!(sample_region > 0 && sample_region <= 1)) {
    return Status::InvalidArgument("field of view: sample_region must be in (0, 1]");
  }
  return Status::Ok();
}

const char* ReasonName(ViewCheck::Reason r) {
  switch (r) {
    case ViewCheck::Reason::kInView:
      return "in view";
    case ViewCheck::Reason::kBehind:
      return "behind the camera";
    case ViewCheck::Reason::kOutOfRange:
      return "out of range";
    case ViewCheck::Reason::kOutsideImage:
      return "outside the image";
    case ViewCheck::Reason::kOccluded:
      return "occluded";
  }
  return "?";
}

double DepthAt(const cv::Mat& depth, int u, int v) {
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  if (u < 0 || v < 0 || u >= depth.cols || v >= depth.rows) return kNaN;
  if (depth.type() == CV_32FC1) {
    const float d = depth.at<float>(v, u);
    return (std::isfinite(d) && d > 0) ? d : kNaN;
  }
  if (depth.type() == CV_16UC1) {
    const uint16_t d = depth.at<uint16_t>(v, u);
    return d > 0 ? d * 0.001 : kNaN;
  }
  return kNaN;
}

ViewCheck CheckFieldOfView(const Box3& box, const Eigen::Isometry3d& camera_T_support,
                           const Intrinsics& intr, const cv::Mat& depth,
                           const FieldOfViewConfig& config) {
  ViewCheck out;
  const Eigen::Vector3d c = camera_T_support * box.center;
  out.center_depth = c.z();
  double umin = std::numeric_limits<double>::infinity(), vmin = umin;
  double umax = -umin, vmax = -umin, zmin = umin;
  bool corners_in_front = true;
  for (int k = 0; k < 8; ++k) {
    const Eigen::Vector3d off((k & 1) ? 0.5 : -0.5, (k & 2) ? 0.5 : -0.5, (k & 4) ? 0.5 : -0.5);
    const Eigen::Vector3d p = camera_T_support * (box.center + off.cwiseProduct(box.size));
    zmin = std::min(zmin, p.z());
    if (p.z() <= 1e-3) {
      corners_in_front = false;
      continue;
    }
    const Eigen::Vector2d uv = intr.Project(p);
    umin = std::min(umin, uv.x()), umax = std::max(umax, uv.x());
    vmin = std::min(vmin, uv.y()), vmax = std::max(vmax, uv.y());
  }
  out.front_depth = zmin;
  if (c.z() <= 1e-3 || (config.require_full_box && !corners_in_front)) {
    out.reason = ViewCheck::Reason::kBehind;
    return out;
  }
  out.projected = cv::Rect2d(umin, vmin, umax - umin, vmax - vmin);
  if (c.z() < config.min_range || c.z() > config.max_range) {
    out.reason = ViewCheck::Reason::kOutOfRange;
    return out;
  }
  const double m = config.image_margin_px;
  const double w = intr.width, h = intr.height;
  if (config.require_full_box) {
    if (umin < m || vmin < m || umax > w - 1 - m || vmax > h - 1 - m) {
      out.reason = ViewCheck::Reason::kOutsideImage;
      return out;
    }
  } else {
    const Eigen::Vector2d uv = intr.Project(c);
    if (uv.x() < m || uv.y() < m || uv.x() > w - 1 - m || uv.y() > h - 1 - m) {
      out.reason = ViewCheck::Reason::kOutsideImage;
      return out;
    }
  }
  if (!depth.empty()) {
    // Sample the central part of the projected box (its rim mostly shows
    // the support surface or neighbours, not the object).
    const double cu = (umin + umax) / 2, cv_ = (vmin + vmax) / 2;
    const double hu = (umax - umin) * config.sample_region / 2;
    const double hv = (vmax - vmin) * config.sample_region / 2;
    const int n = config.samples_per_axis;
    int visible = 0, total = 0;
    const double threshold = std::max(zmin, 0.0) - config.occlusion_margin;
    for (int i = 0; i < n; ++i) {
      const double fu = n == 1 ? 0.0 : -1.0 + 2.0 * i / (n - 1);
      for (int j = 0; j < n; ++j) {
        const double fv = n == 1 ? 0.0 : -1.0 + 2.0 * j / (n - 1);
        const int u = static_cast<int>(std::lround(cu + fu * hu));
        const int v = static_cast<int>(std::lround(cv_ + fv * hv));
        ++total;
        const double d = DepthAt(depth, u, v);
        if (std::isfinite(d) && d >= threshold) ++visible;
      }
    }
    out.visible_fraction = total ? static_cast<double>(visible) / total : 0.0;
    if (out.visible_fraction < config.min_visible_fraction) {
      out.reason = ViewCheck::Reason::kOccluded;
      return out;
    }
  }
  out.in_view = true;
  out.reason = ViewCheck::Reason::kInView;
  return out;
}

}  // namespace scenekb::perception
