// Segmenter implementation. The only translation unit that instantiates the
// PCL templates used for segmentation (integral-image normals, the plane
// fit's eigen solver), for pcl::PointXYZ. The multi-plane segmentation and
// the Euclidean connected components are PCL's algorithms
// (OrganizedMultiPlaneSegmentation with PlaneCoefficientComparator,
// OrganizedConnectedComponentSegmentation with EuclideanClusterComparator)
// written out on the grid (seg::OrganizedComponents): the same comparisons
// in the same order, so the same planes and clusters, without a virtual call
// and a cloud copy per pair and frame.
#include "scenekb/perception/segmentation/segmentation.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <string>
#include <tuple>
#include <utility>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include <fmt/format.h>
#include <opencv2/imgproc.hpp>
#include <pcl/common/eigen.h>
#include <pcl/features/integral_image_normal.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include "scenekb/perception/segmentation/hs_histogram.h"
#include "seg_grid.h"

namespace scenekb::perception {
namespace {

using Clock = std::chrono::steady_clock;
double MsSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
constexpr double kDeg = M_PI / 180.0;

// Intrinsics::Unproject's x and y of pixel (u, v) at depth z, as floats:
// the same double operations, both divisions in one (SSE2).
inline Eigen::Vector2f UnprojectXY(const Intrinsics& in, int u, int v, float z) {
#if defined(__SSE2__)
  const __m128d d = _mm_mul_pd(_mm_sub_pd(_mm_set_pd(v, u), _mm_set_pd(in.cy, in.cx)), _mm_set1_pd(z));
  const __m128d r = _mm_div_pd(d, _mm_set_pd(in.fy, in.fx));
  return {static_cast<float>(_mm_cvtsd_f64(r)), static_cast<float>(_mm_cvtsd_f64(_mm_unpackhi_pd(r, r)))};
#else
  return {static_cast<float>((u - in.cx) * z / in.fx), static_cast<float>((v - in.cy) * z / in.fy)};
#endif
}

struct PlaneFit {
  Eigen::Vector3d n;
  double d = 0;
  std::vector<int> cells;  // grid cells
  double extent = 0;       // largest in-plane extent of its inliers, metres
};

// pcl::OrganizedMultiPlaneSegmentation's plane fit of `cells`
// (pcl::computeMeanAndCovarianceMatrix shifted by the first point, eigen33):
// false when the curvature is not below max_curvature. Sets pf.n (towards
// the camera) and pf.d, not pf.cells.
bool FitPlane(const std::vector<Eigen::Vector3f>& p, const std::vector<int>& cells,
              double max_curvature, PlaneFit& pf) {
  Eigen::Matrix<float, 1, 9, Eigen::RowMajor> accu = Eigen::Matrix<float, 1, 9, Eigen::RowMajor>::Zero();
  const Eigen::Vector3f k0 = p[cells.front()];
  for (int c : cells) {
    const float x = p[c].x() - k0.x(), y = p[c].y() - k0.y(), z = p[c].z() - k0.z();
    accu[0] += x * x;
    accu[1] += x * y;
    accu[2] += x * z;
    accu[3] += y * y;
    accu[4] += y * z;
    accu[5] += z * z;
    accu[6] += x;
    accu[7] += y;
    accu[8] += z;
  }
  accu /= static_cast<float>(cells.size());
  Eigen::Vector4f centroid(accu[6] + k0.x(), accu[7] + k0.y(), accu[8] + k0.z(), 1.0f);
  Eigen::Matrix3f cov;
  cov.coeffRef(0) = accu[0] - accu[6] * accu[6];
  cov.coeffRef(1) = accu[1] - accu[6] * accu[7];
  cov.coeffRef(2) = accu[2] - accu[6] * accu[8];
  cov.coeffRef(4) = accu[3] - accu[7] * accu[7];
  cov.coeffRef(5) = accu[4] - accu[7] * accu[8];
  cov.coeffRef(8) = accu[5] - accu[8] * accu[8];
  cov.coeffRef(3) = cov.coeff(1);
  cov.coeffRef(6) = cov.coeff(2);
  cov.coeffRef(7) = cov.coeff(5);
  float eigen_value = 0;
  Eigen::Vector3f eigen_vector;
  pcl::eigen33(cov, eigen_value, eigen_vector);
  const float eig_sum = cov.coeff(0) + cov.coeff(4) + cov.coeff(8);
  const float curvature = eig_sum != 0 ? std::abs(eigen_value / eig_sum) : 0.0f;
  if (!(curvature < max_curvature)) return false;
  Eigen::Vector4f plane(eigen_vector[0], eigen_vector[1], eigen_vector[2], 0.0f);
  plane[3] = -1 * plane.dot(centroid);
  pf.n = Eigen::Vector3d(plane[0], plane[1], plane[2]);
  const double norm = pf.n.norm();
  if (!(norm > 0)) return false;
  pf.n /= norm;
  pf.d = plane[3] / norm;
  if (pf.d < 0) pf.n = -pf.n, pf.d = -pf.d;  // normal towards the camera
  return true;
}

// Per image row of a w x h grid: the leftmost and rightmost of `cells`
// (-1: none in that row).
struct RowSpans {
  std::vector<int> lo, hi;
};
RowSpans RowSpansOf(int w, int h, const std::vector<int>& cells) {
  RowSpans r;
  r.lo.assign(static_cast<size_t>(h), -1);
  r.hi.assign(static_cast<size_t>(h), -1);
  for (int c : cells) {
    const int x = c % w, y = c / w;
    if (r.lo[y] < 0 || x < r.lo[y]) r.lo[y] = x;
    if (x > r.hi[y]) r.hi[y] = x;
  }
  return r;
}

// Support frame from a plane n.p + d = 0 (n towards the camera).
Eigen::Isometry3d SupportFromPlane(const Eigen::Vector3d& n, double d) {
  const Eigen::Vector3d z = n.normalized();
  Eigen::Vector3d x = Eigen::Vector3d::UnitX() - z * z.x();
  if (x.norm() < 1e-6) x = Eigen::Vector3d::UnitZ() - z * z.z();
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d r;  // rows = support axes in camera coordinates
  r.row(0) = x.transpose();
  r.row(1) = y.transpose();
  r.row(2) = z.transpose();
  const Eigen::Vector3d origin_camera = -d * z;  // foot of the camera centre
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() = r;
  t.translation() = -r * origin_camera;
  return t;
}

// Largest in-plane extent of a plane's inliers, metres.
double InPlaneExtent(const PlaneFit& pf, const std::vector<Eigen::Vector3f>& points) {
  const Eigen::Isometry3d st = SupportFromPlane(pf.n, pf.d);
  Eigen::Vector2d lo(1e9, 1e9), hi(-1e9, -1e9);
  for (int c : pf.cells) {
    const Eigen::Vector3d q = st * points[c].cast<double>();
    lo = lo.cwiseMin(q.head<2>());
    hi = hi.cwiseMax(q.head<2>());
  }
  return (hi - lo).maxCoeff();
}

SupportPlane MakeSupportPlane(const PlaneFit& pf, int step) {
  SupportPlane sp;
  sp.normal_camera = pf.n;
  sp.d_camera = pf.d;
  sp.support_T_camera = SupportFromPlane(pf.n, pf.d);
  sp.inliers = pf.cells.size() * static_cast<size_t>(step * step);
  return sp;
}

size_t PercentileRank(size_t n, double q) {
  return std::min(n - 1, static_cast<size_t>(q * static_cast<double>(n)));
}

// The lo and hi quantiles of v: the elements at ranks PercentileRank(n, lo)
// and PercentileRank(n, hi) of the sorted v (seg::ValuesAtRanks).
std::pair<float, float> Percentiles(const std::vector<float>& v, double lo, double hi) {
  const size_t n = v.size();
  return seg::ValuesAtRanks(v.data(), n, n == 0 ? 0 : PercentileRank(n, lo), n == 0 ? 0 : PercentileRank(n, hi));
}

}  // namespace

Segmenter::Config Segmenter::Config::Tabletop() { return Config{}; }

Segmenter::Config Segmenter::Config::Ground() {
  Config c;
  c.min_cluster_points_1m = 500;
  c.max_cluster_points_1m = 200000;
  c.max_object_extent_m = 1.5;
  c.max_object_height_m = 1.5;
  return c;
}

Status Segmenter::Config::Validate() const {
  auto bad = [](const std::string& f) { return Status::InvalidArgument("Segmenter::Config: " + f); };
  if (!(max_range_m > 0)) return bad("max_range_m must be > 0");
  if (subsample < 1 || subsample > 8) return bad("subsample must be in 1..8");
  if (!(normal_smoothing_px > 0)) return bad("normal_smoothing_px must be > 0");
  if (!(normal_max_depth_change > 0)) return bad("normal_max_depth_change must be > 0");
  if (min_plane_inliers < 1) return bad("min_plane_inliers must be >= 1");
  if (min_plane_fragment_inliers < 1) return bad("min_plane_fragment_inliers must be >= 1");
  if (!(max_support_step_m >= 0)) return bad("max_support_step_m must be >= 0");
  if (!(plane_merge_angle_deg >= 0) || !(plane_merge_distance_m >= 0)) {
    return bad("plane_merge_angle_deg and plane_merge_distance_m must be >= 0");
  }
  if (!(plane_angular_threshold_deg > 0) || !(plane_distance_threshold_m > 0)) {
    return bad("plane thresholds must be > 0");
  }
  if (!(cluster_distance_m > 0)) return bad("cluster_distance_m must be > 0");
  if (!(min_cluster_points_1m >= 0) || !(max_cluster_points_1m > min_cluster_points_1m)) {
    return bad("need 0 <= min_cluster_points_1m < max_cluster_points_1m");
  }
  if (!(max_object_extent_m > 0) || !(max_object_height_m > 0)) {
    return bad("max_object_extent_m and max_object_height_m must be > 0");
  }
  if (!(horizontal_max_angle_deg > 0 && horizontal_max_angle_deg < 90)) {
    return bad("horizontal_max_angle_deg must be in (0, 90)");
  }
  if (!(level_max_tilt_deg > 0 && level_max_tilt_deg < 90)) {
    return bad("level_max_tilt_deg must be in (0, 90)");
  }
  if (!(footprint_tolerance_m >= 0)) return bad("footprint_tolerance_m must be >= 0");
  if (!(min_footprint_join_contact_m >= 0)) return bad("min_footprint_join_contact_m must be >= 0");
  if (!(min_inclined_seam_m > 0)) return bad("min_inclined_seam_m must be > 0");
  if (!(min_top_support_fraction >= 0 && min_top_support_fraction <= 1)) {
    return bad("min_top_support_fraction must be in [0, 1]");
  }
  if (!(rejoin_occluder_gap_m >= 0)) return bad("rejoin_occluder_gap_m must be >= 0");
  if (!(rejoin_min_depth_overlap > 0 && rejoin_min_depth_overlap <= 1)) {
    return bad("rejoin_min_depth_overlap must be in (0, 1]");
  }
  if (!(max_hidden_thickness_m >= 0)) return bad("max_hidden_thickness_m must be >= 0");
  if (!(mask_foot_fraction >= 0 && mask_foot_fraction <= 1)) {
    return bad("mask_foot_fraction must be in [0, 1]");
  }
  if (!(color_step > 0) || !(color_uniform_radius > 0)) {
    return bad("color_step and color_uniform_radius must be > 0");
  }
  if (!(crease_offset_m > 0) || !(crease_weak_angle_deg > 0) ||
      !(crease_angle_deg >= crease_weak_angle_deg && crease_angle_deg < 180)) {
    return bad("need crease_offset_m > 0 and 0 < crease_weak_angle_deg <= crease_angle_deg < 180");
  }
  if (!(crease_dip_m >= 0) || !(crease_dip_z2 >= 0) || !(depth_step_z2 > 0) || !(depth_step_ratio >= 1) ||
      !(min_crease_piece_area_m2 > 0) || !(crease_patch_m > 0) ||
      !(crease_convex_patch_deg > 0 && crease_convex_patch_deg < 180)) {
    return bad("need crease_dip_m, crease_dip_z2 >= 0, depth_step_z2 > 0, depth_step_ratio >= 1, "
               "min_crease_piece_area_m2 > 0, crease_patch_m > 0 and crease_convex_patch_deg in (0, 180)");
  }
  if (!(color_uniform_fraction > 0 && color_uniform_fraction <= 1) ||
      !(color_purity > 0 && color_purity <= 1)) {
    return bad("color_uniform_fraction and color_purity must be in (0, 1]");
  }
  if (!(continue_max_turn_deg >= 0 && continue_max_turn_deg < 180)) {
    return bad("continue_max_turn_deg must be in [0, 180)");
  }
  if (!(foot_max_angle_deg >= 0 && foot_max_angle_deg < 90)) {
    return bad("foot_max_angle_deg must be in [0, 90)");
  }
  if (!(foot_max_offset_m >= 0)) return bad("foot_max_offset_m must be >= 0");
  return Status::Ok();
}

Segmenter::Segmenter(Config config) : config_(config), config_status_(config.Validate()) {}

Result<SegmentationResult> Segmenter::Segment(const Frame& frame) const {
  if (!config_status_.ok()) return config_status_;
  const std::string name = frame.name.empty() ? "frame" : frame.name;
  if (frame.depth.empty()) return Status::InvalidArgument(name + ": empty depth image");
  if (frame.depth.type() != CV_32FC1) {
    return Status::InvalidArgument(name + ": depth must be CV_32FC1 metres");
  }
  if (!frame.color.empty() && (frame.color.type() != CV_8UC3 || frame.color.size() != frame.depth.size())) {
    return Status::InvalidArgument(
        fmt::format("{}: color ({}x{}, type {}) does not match depth ({}x{}, CV_8UC3 expected)",
                    name, frame.color.cols, frame.color.rows, frame.color.type(), frame.depth.cols,
                    frame.depth.rows));
  }
  const Intrinsics& in = frame.intrinsics;
  if (in.width != frame.depth.cols || in.height != frame.depth.rows) {
    return Status::InvalidArgument(fmt::format("{}: intrinsics are for {}x{} but the image is {}x{}",
                                               name, in.width, in.height, frame.depth.cols,
                                               frame.depth.rows));
  }
  if (!(in.fx > 0) || !(in.fy > 0)) return Status::InvalidArgument(name + ": bad focal length");
  const int s = config_.subsample;
  const int W = frame.depth.cols, H = frame.depth.rows;
  if (W < 8 * s || H < 8 * s) return Status::InvalidArgument(name + ": image too small");

  SegmentationResult res;
  const auto t0 = Clock::now();

  // ---- 1-2. range cut, subsampled organized cloud (NaN = invalid) ----
  seg::Grid g;
  g.w = W / s;
  g.h = H / s;
  g.step = s;
  g.fx = in.fx;
  g.cluster_k = static_cast<float>(config_.cluster_distance_m);
  const int N = g.size();
  g.p.resize(N);  // every cell written below (no fill first)
  g.valid.resize(N);
  const float max_z = static_cast<float>(config_.max_range_m);
  int n_valid = 0;
  for (int y = 0; y < g.h; ++y) {
    const float* drow = frame.depth.ptr<float>(y * s);
    for (int x = 0; x < g.w; ++x) {
      const float z = drow[x * s];
      const int i = y * g.w + x;
      if (!(z > 0.05f) || z > max_z) {  // NaN fails the first test
        g.p[i] = Eigen::Vector3f::Zero();
        g.valid[i] = 0;
        continue;
      }
      const Eigen::Vector2f q = UnprojectXY(in, x * s, y * s, z);
      g.p[i] = Eigen::Vector3f(q.x(), q.y(), z);
      g.valid[i] = 1;
      ++n_valid;
    }
  }
  if (n_valid == 0) {
    return Status::InvalidArgument(
        fmt::format("{}: no valid depth within {:.2f} m", name, config_.max_range_m));
  }
  // ---- 3. normals ----
  if (config_.normals == Config::Normals::kIntegralImage) {
    auto cloud = std::make_shared<pcl::PointCloud<pcl::PointXYZ>>(g.w, g.h);
    for (int i = 0; i < N; ++i) {
      pcl::PointXYZ& pt = (*cloud)[i];
      if (g.valid[i]) {
        pt.getVector3fMap() = g.p[i];
      } else {
        pt.x = pt.y = pt.z = kNaN;
      }
    }
    cloud->is_dense = false;
    auto normals = std::make_shared<pcl::PointCloud<pcl::Normal>>();
    pcl::IntegralImageNormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
    ne.setNormalEstimationMethod(ne.AVERAGE_3D_GRADIENT);
    ne.setMaxDepthChangeFactor(config_.normal_max_depth_change);
    ne.setNormalSmoothingSize(config_.normal_smoothing_px);
    ne.setInputCloud(cloud);
    ne.compute(*normals);
    g.n.resize(N);
    for (int i = 0; i < N; ++i) {
      const pcl::Normal& nm = (*normals)[i];
      g.n[i] = Eigen::Vector3f(nm.normal_x, nm.normal_y, nm.normal_z);
    }
  } else {
    seg::ComputeNormals(g, static_cast<int>(std::lround(config_.normal_smoothing_px)),
                        config_.normal_max_depth_change);
  }
  res.ms_normals = MsSince(t0);

  // ---- 4. planes ----
  const auto t1 = Clock::now();
  std::vector<PlaneFit> planes;
  {
    // pcl::OrganizedMultiPlaneSegmentation::segment: neighbours join when
    // their normals are within the angular threshold and their planes'
    // distances to the origin (n . p) within the depth-dependent distance
    // threshold; each component with more than min_inliers cells gets a
    // least-squares plane (pcl::computeMeanAndCovarianceMatrix, eigen33),
    // kept when its curvature is below 0.01.
    const unsigned min_inliers = static_cast<unsigned>(std::max(1, config_.min_plane_inliers / (s * s)));
    const float cos_angle = std::cos(static_cast<float>(config_.plane_angular_threshold_deg * kDeg));
    const float dist = static_cast<float>(config_.plane_distance_threshold_m);
    constexpr double kMaxCurvature = 0.01;  // OMPS compares in double
    // Per cell: normal and n . p (NaN for invalid points or normals), and
    // the distance threshold at its depth.
    struct PlaneCell {
      Eigen::Vector3f n;
      float d;
      float thr;
    };
    std::vector<PlaneCell> pc(N);
    for (int i = 0; i < N; ++i) {
      const float z = g.p[i].z();
      pc[i] = {g.n[i], g.valid[i] ? g.p[i].dot(g.n[i]) : kNaN, dist * (z * z)};
    }
    auto ok = [&](int i) { return g.valid[i] != 0; };
    auto same = [&](int i, int j) {
      const PlaneCell& a = pc[i];
      const PlaneCell& b = pc[j];
      return (std::fabs(a.d - b.d) < a.thr) & (a.n.dot(b.n) > cos_angle);  // (no branch)
    };
    // A plane is a plane even when objects cut it into many pieces (a
    // cluttered table): components down to min_plane_fragment_inliers are
    // fitted, coplanar fragments grouped (normals within
    // plane_merge_angle_deg, offsets within plane_merge_distance_m) and
    // every group refitted on all its cells; groups with more than
    // min_plane_inliers cells are the planes. A lone large component is
    // fitted exactly as before.
    const unsigned min_fragment = static_cast<unsigned>(
        std::max(1, config_.min_plane_fragment_inliers / (s * s)));
    std::vector<PlaneFit> fragments;
    for (std::vector<int>& cells :
         seg::OrganizedComponents(g.w, g.h, ok, same, std::min(min_fragment, min_inliers) + 1)) {
      PlaneFit pf;
      if (!FitPlane(g.p, cells, kMaxCurvature, pf)) continue;
      pf.cells = std::move(cells);
      fragments.push_back(std::move(pf));
    }
    std::sort(fragments.begin(), fragments.end(),
              [](const PlaneFit& a, const PlaneFit& b) { return a.cells.size() > b.cells.size(); });
    const double cos_merge = std::cos(config_.plane_merge_angle_deg * kDeg);
    std::vector<uint8_t> grouped(fragments.size(), 0);
    for (size_t a = 0; a < fragments.size(); ++a) {
      if (grouped[a]) continue;
      grouped[a] = 1;
      PlaneFit group = std::move(fragments[a]);
      size_t members = 1;
      for (size_t b = a + 1; b < fragments.size(); ++b) {
        if (grouped[b]) continue;
        const PlaneFit& f = fragments[b];
        if (f.n.dot(group.n) > cos_merge && std::abs(f.d - group.d) < config_.plane_merge_distance_m) {
          group.cells.insert(group.cells.end(), f.cells.begin(), f.cells.end());
          grouped[b] = 1;
          ++members;
        }
      }
      if (group.cells.size() <= min_inliers) continue;
      if (members > 1) {
        PlaneFit refit;
        if (!FitPlane(g.p, group.cells, 1.0, refit)) continue;  // (coplanar by construction)
        if (config_.trace) {
          std::fprintf(stderr, "plane of %zu coplanar fragments, %zu cells\n", members,
                       group.cells.size());
        }
        refit.cells = std::move(group.cells);
        group = std::move(refit);
      }
      planes.push_back(std::move(group));
    }
  }
  std::sort(planes.begin(), planes.end(),
            [](const PlaneFit& a, const PlaneFit& b) { return a.cells.size() > b.cells.size(); });
  int support = -1;
  const double cos_tilt = std::cos(config_.max_support_tilt_deg * kDeg);
  for (size_t k = 0; k < planes.size() && support < 0; ++k) {
    if (planes[k].n.dot(Eigen::Vector3d(0, -1, 0)) > cos_tilt) support = static_cast<int>(k);
  }
  if (support < 0 && !planes.empty()) support = 0;
  if (support < 0) {
    res.ms_planes = MsSince(t1);
    return res;  // no plane: nothing rests on anything
  }
  if (support > 0) std::swap(planes[0], planes[support]);
  {
    // Books or a tray covering most of a table form a larger plane than the
    // table pieces seen between them. The support is the lowest: horizontal
    // cells (normals within plane_merge_angle_deg of the plane's) up to
    // max_support_step_m below it that are many (min_plane_fragment_inliers,
    // in one plane_merge_distance_m band of heights, deeper than that band:
    // not the plane's own noise) are the table the plane lies on; a floor
    // farther below is not.
    const PlaneFit& top = planes[0];
    const Eigen::Vector3f un = top.n.cast<float>();
    const float ud = static_cast<float>(top.d);
    const float cos_h = static_cast<float>(std::cos(config_.plane_merge_angle_deg * kDeg));
    const float step = static_cast<float>(config_.max_support_step_m);
    const float band = static_cast<float>(config_.plane_merge_distance_m);
    const float hmin = std::max(static_cast<float>(config_.min_object_height_m), band);
    constexpr float kBin = 0.005f;
    const int nbins = static_cast<int>(step / kBin) + 1;
    std::vector<int> hist(static_cast<size_t>(nbins), 0);
    // (Each horizontal cell's depth kept for the second pass: NaN for the others.)
    std::vector<float> depth_of(static_cast<size_t>(N));
    for (int i = 0; i < N; ++i) {
      depth_of[i] = kNaN;
      if (!g.valid[i] || !(g.n[i].dot(un) > cos_h)) continue;  // (NaN normals fail)
      const float depth = -(un.dot(g.p[i]) + ud);                // below the plane
      depth_of[i] = depth;
      if (depth < hmin || depth >= step) continue;
      ++hist[static_cast<size_t>(depth / kBin)];
    }
    const int bands = std::max(1, static_cast<int>(band / kBin));
    int best = -1, best_count = 0;
    for (int b = 0; b + bands <= nbins; ++b) {
      int c = 0;
      for (int k = b; k < b + bands; ++k) c += hist[static_cast<size_t>(k)];
      if (c > best_count) best = b, best_count = c;
    }
    if (best >= 0 && best_count * s * s >= config_.min_plane_fragment_inliers) {
      const float lo = static_cast<float>(best) * kBin, hi = lo + static_cast<float>(bands) * kBin;
      std::vector<int> cells;
      for (int i = 0; i < N; ++i) {
        const float depth = depth_of[i];  // (NaN fails)
        if (depth >= lo && depth < hi) cells.push_back(i);
      }
      PlaneFit lower;
      if (FitPlane(g.p, cells, 1.0, lower) && lower.n.dot(top.n) > cos_h) {
        if (config_.trace) {
          std::fprintf(stderr, "support: %zu horizontal cells %.3f-%.3f m below the largest plane: the table under it\n",
                       cells.size(), lo, hi);
        }
        lower.cells = std::move(cells);
        planes.insert(planes.begin(), std::move(lower));
      }
    }
  }
  const PlaneFit& sup = planes[0];
  res.has_support = true;
  res.support = MakeSupportPlane(sup, s);
  for (const PlaneFit& pf : planes) res.planes.push_back(MakeSupportPlane(pf, s));

  // Object candidates: above the support plane, not on it or on a plane too
  // large to be an object face (coplanar parts of the support count as it).
  const Eigen::Vector3f up = sup.n.cast<float>();
  const float d_sup = static_cast<float>(sup.d);
  g.height.assign(N, 0.0f);
  g.up.assign(N, 0.0f);
  g.candidate.assign(N, 0);
  std::vector<uint8_t> removed(N, 0);
  for (size_t k = 0; k < planes.size(); ++k) {
    PlaneFit& pf = planes[k];
    // (Coplanar as the support's fragments are: a book lying on the table,
    // 2 cm above it, is an object.)
    const bool coplanar = k == 0 || (pf.n.dot(sup.n) > std::cos(config_.plane_merge_angle_deg * kDeg) &&
                                     std::abs(pf.d - sup.d) < config_.plane_merge_distance_m);
    if (!coplanar) pf.extent = InPlaneExtent(pf, g.p);  // (the support's own is not needed)
    if (coplanar || pf.extent > config_.max_object_extent_m) {
      for (int c : pf.cells) removed[c] = 1;
    }
  }
  const float hmin_a = static_cast<float>(config_.min_object_height_m);
  const float hmin_b = static_cast<float>(config_.min_object_height_z2);
  const float hmax = static_cast<float>(config_.max_object_height_m);
  for (int i = 0; i < N; ++i) {
    if (!g.valid[i]) continue;
    const float hgt = up.dot(g.p[i]) + d_sup;
    g.height[i] = hgt;
    if (std::isfinite(g.n[i].x())) g.up[i] = g.n[i].dot(up);
    const float z = g.p[i].z();
    if (!removed[i] && hgt > hmin_a + hmin_b * z * z && hgt < hmax) g.candidate[i] = 1;
  }
  res.ms_planes = MsSince(t1);

  // ---- 5. Euclidean connected components on the candidates ----
  const auto t2 = Clock::now();
  // Chromaticity of each candidate cell's s x s pixel block (only the
  // clusters' cells are ever looked at).
  if (!frame.color.empty()) {
    g.chroma.assign(N, Eigen::Vector2f::Zero());
    g.chroma_ok.assign(N, 0);
    for (int y = 0; y < g.h; ++y) {
      for (int x = 0; x < g.w; ++x) {
        const int i = y * g.w + x;
        if (!g.candidate[i]) continue;
        int r = 0, gr = 0, b = 0;
        for (int dy = 0; dy < s; ++dy) {
          const cv::Vec3b* crow = frame.color.ptr<cv::Vec3b>(y * s + dy);
          for (int dx = 0; dx < s; ++dx) {
            const cv::Vec3b& px = crow[x * s + dx];
            b += px[0], gr += px[1], r += px[2];
          }
        }
        const int sum = r + gr + b;
        if (sum < 60 * s * s) continue;  // too dark: chromaticity is noise
        g.chroma[i] = Eigen::Vector2f(static_cast<float>(r), static_cast<float>(gr)) /
                      static_cast<float>(sum);
        g.chroma_ok[i] = 1;
      }
    }
  }

  // pcl::OrganizedConnectedComponentSegmentation with the depth-dependent
  // pcl::EuclideanClusterComparator on the candidates: neighbours join when
  // their distance is below cluster_distance_m * z^2 (z of the later one).
  std::vector<std::vector<int>> cluster_indices;
  {
    const float k = static_cast<float>(config_.cluster_distance_m);
    auto ok = [&](int i) { return g.candidate[i] != 0; };
    auto same = [&](int i, int j) {
      if (!g.candidate[j]) return false;
      const float z = g.p[i].z();
      return (g.p[i] - g.p[j]).norm() < k * (z * z);
    };
    cluster_indices = seg::OrganizedComponents(g.w, g.h, ok, same, 8);
  }

  // ---- 6. size limits, resting test, splitting ----
  seg::SplitParams sp;
  sp.cos_horizontal = static_cast<float>(std::cos(config_.horizontal_max_angle_deg * kDeg));
  sp.cos_level_tilt = static_cast<float>(std::cos(config_.level_max_tilt_deg * kDeg));
  sp.min_level_area_m2 = static_cast<float>(config_.min_level_area_m2);
  sp.min_lower_height_m = static_cast<float>(config_.min_lower_height_m);
  sp.min_upper_height_m = static_cast<float>(config_.min_upper_height_m);
  sp.min_dropoff_fraction = static_cast<float>(config_.min_level_dropoff_fraction);
  sp.footprint_tol_m = static_cast<float>(config_.footprint_tolerance_m);
  sp.color_cues = config_.split_color_steps;
  sp.color_step = static_cast<float>(config_.color_step);
  sp.uniform_radius = static_cast<float>(config_.color_uniform_radius);
  sp.uniform_fraction = static_cast<float>(config_.color_uniform_fraction);
  sp.color_purity = static_cast<float>(config_.color_purity);
  sp.crease_cues = config_.split_creases;
  sp.crease_offset_m = static_cast<float>(config_.crease_offset_m);
  sp.cos_crease = static_cast<float>(std::cos(config_.crease_angle_deg * kDeg));
  sp.cos_weak_crease = static_cast<float>(std::cos(config_.crease_weak_angle_deg * kDeg));
  sp.crease_dip_m = static_cast<float>(config_.crease_dip_m);
  sp.crease_dip_z2 = static_cast<float>(config_.crease_dip_z2);
  sp.depth_step_z2 = static_cast<float>(config_.depth_step_z2);
  sp.depth_step_ratio = static_cast<float>(config_.depth_step_ratio);
  sp.min_crease_piece_area_m2 = static_cast<float>(config_.min_crease_piece_area_m2);
  sp.crease_patch_m = static_cast<float>(config_.crease_patch_m);
  sp.cos_convex_patch = static_cast<float>(std::cos(config_.crease_convex_patch_deg * kDeg));
  sp.rest_tol_m = static_cast<float>(config_.max_base_height_m);
  sp.continue_turn = config_.continue_same_direction;
  sp.continue_max_turn_deg = static_cast<float>(config_.continue_max_turn_deg);
  sp.footprint_slivers = config_.split_footprint_slivers;
  sp.close_crease_gaps = config_.close_crease_gaps;
  sp.trace = config_.trace;
  g.support_T_camera = res.support.support_T_camera.cast<float>();
  std::vector<int> scratch(N, -1);
  std::vector<seg::Part> parts;
  const double s2 = static_cast<double>(s * s);
  auto points_1m = [&](const std::vector<int>& cells) {
    double z2 = 0;
    for (int c : cells) z2 += static_cast<double>(g.p[c].z()) * g.p[c].z();
    return z2 * s2;  // sum over full-resolution points of z^2
  };
  // Footprint (support-frame x/y, 2nd-98th percentile) and height range.
  struct Extent {
    float x0, x1, y0, y1, bottom, top;
  };
  const Eigen::Isometry3f st_grid = res.support.support_T_camera.cast<float>();
  auto extent_of = [&](const std::vector<int>& cells) {
    // (Buffers reused across calls; x and y of st_grid * p summed in the
    // order Eigen's product sums them, inline.)
    thread_local std::vector<float> xs, ys, hs;
    const size_t n = cells.size();
    xs.resize(n);
    ys.resize(n);
    hs.resize(n);
    float* const xp = xs.data();  // (the thread_locals' addresses looked up once)
    float* const yp = ys.data();
    float* const hp = hs.data();
    const Eigen::Matrix3f r = st_grid.linear();
    const Eigen::Vector3f t = st_grid.translation();
    for (size_t i = 0; i < n; ++i) {
      const int c = cells[i];
      const Eigen::Vector3f& q = g.p[c];
      xp[i] = t.x() + (r(0, 0) * q.x() + r(0, 1) * q.y() + r(0, 2) * q.z());
      yp[i] = t.y() + (r(1, 0) * q.x() + r(1, 1) * q.y() + r(1, 2) * q.z());
      hp[i] = g.height[c];
    }
    Extent e;
    std::tie(e.x0, e.x1) = Percentiles(xs, 0.02, 0.98);
    std::tie(e.y0, e.y1) = Percentiles(ys, 0.02, 0.98);
    std::tie(e.bottom, e.top) = Percentiles(hs, 0.02, 0.98);
    return e;
  };
  // Extents of the parts, each computed once and again only after the part
  // changed (changed(k)): the rules below look at every pair of parts.
  std::vector<Extent> part_ext;
  std::vector<uint8_t> part_ext_ok;
  auto ext_of_part = [&](size_t k) {
    if (part_ext.size() < parts.size()) {
      part_ext.resize(parts.size());
      part_ext_ok.resize(parts.size(), 0);
    }
    if (!part_ext_ok[k]) {
      part_ext[k] = parts[k].cells.empty() ? Extent{} : extent_of(parts[k].cells);
      part_ext_ok[k] = 1;
    }
    return part_ext[k];
  };
  auto changed = [&](size_t k) {
    if (k < part_ext_ok.size()) part_ext_ok[k] = 0;
  };
  // A piece that the footprint rule split off (SplitAtSupportLevels: the
  // part of a lower component outside the footprint of a tall object that
  // continues into it) was cut where no surface need end: in a heap the
  // footprint of two tall objects together can cover the middle of a low
  // object behind them, whose ends outside it become pieces of their own.
  // It joins a piece of the same cluster it touches (at least
  // min_footprint_join_contact_m of shared boundary in the image plane)
  // when nothing separates the two at a real boundary: the concave creases,
  // depth steps and patch-scale convexity of SplitAtCreases (LCCP's
  // criterion) leave them one part. A low box beside a tall one meets it at
  // a concave crease or a depth step and stays an object of its own.
  auto join_footprint_pieces = [&](std::vector<seg::Part>& pieces) {
    if (!config_.join_footprint_pieces || pieces.size() < 2) return;
    const float min_contact = static_cast<float>(config_.min_footprint_join_contact_m);
    std::vector<int> owner_of(static_cast<size_t>(N), -1);
    const size_t np = pieces.size();
    std::vector<uint8_t> apart(np * np, 0);  // pairs found cut (until either grows)
    for (bool merged = true; merged;) {
      merged = false;
      for (size_t k = 0; k < pieces.size(); ++k) {
        for (int c : pieces[k].cells) owner_of[c] = static_cast<int>(k);
      }
      for (size_t k = 0; k < pieces.size() && !merged; ++k) {
        if (!pieces[k].footprint_piece || pieces[k].cells.empty()) continue;
        // Shared boundary with each other piece, in metres at the cells'
        // depth (4-neighbours connected in 3-D: not across a depth gap).
        std::vector<float> contact(pieces.size(), 0.0f);
        for (int c : pieces[k].cells) {
          const std::array<int, 4> nb = g.Neighbours4(c);
          for (int q : nb) {
            if (q < 0 || owner_of[q] < 0 || owner_of[q] == static_cast<int>(k) || !g.Connected(c, q)) continue;
            contact[static_cast<size_t>(owner_of[q])] += g.p[c].z() * static_cast<float>(s) / static_cast<float>(g.fx);
            break;
          }
        }
        std::vector<size_t> order;
        for (size_t j = 0; j < pieces.size(); ++j) {
          if (j != k && !apart[k * np + j] && contact[j] >= min_contact) order.push_back(j);
        }
        std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return contact[a] > contact[b]; });
        for (size_t j : order) {
          seg::Part both = pieces[j];
          both.cells.insert(both.cells.end(), pieces[k].cells.begin(), pieces[k].cells.end());
          const size_t n_parts = seg::CreasePartCount(g, both, sp, scratch);
          if (config_.trace) {
            std::fprintf(stderr,
                         "footprint piece of %zu cells and piece of %zu cells (%.3f m of boundary): %s\n",
                         pieces[k].cells.size(), pieces[j].cells.size(), contact[j],
                         n_parts == 1 ? "no crease or depth step between them: one object"
                                      : "cut at a crease or depth step: apart");
          }
          if (n_parts != 1) {
            apart[k * np + j] = 1;
            continue;
          }
          for (size_t o = 0; o < np; ++o) apart[j * np + o] = apart[o * np + j] = 0;
          pieces[j].cells = std::move(both.cells);
          pieces[k].cells.clear();
          merged = true;
          break;
        }
      }
    }
    std::erase_if(pieces, [](const seg::Part& p) { return p.cells.empty(); });
  };
  // A piece standing on a level (its base above its cluster's) stands on
  // a piece of the same cluster that has a horizontal face at that height
  // and reaches under it (seg::StandsOnFace). One that stands on none was
  // cut at a level it only rises beside, where no surface need end: it is
  // marked a footprint piece, so that join_footprint_pieces joins it to a
  // neighbour nothing separates it from.
  // (`levels`: the support-level split's parts; those standing on a level
  // have its height as their base, and so have the pieces the color and
  // crease splits leave standing there. A color band's upper block stands
  // on the hidden top of the block under it, a crease piece on the piece it
  // lies on: their bases are other heights.)
  auto mark_unsupported_tops = [&](std::vector<seg::Part>& pieces, const std::vector<seg::Part>& levels,
                                   float cluster_base) {
    if (!config_.join_unsupported_tops || pieces.size() < 2 || levels.size() < 2) return;
    constexpr float kRaised = 0.01f;   // above the cluster's base by more: stands on something
    constexpr float kFaceTol = 0.01f;  // the face's cells this near the level (the level cut's tolerance)
    const float min_support = static_cast<float>(config_.min_top_support_fraction);
    auto on_a_level = [&](float base) {
      if (!(base > cluster_base + kRaised)) return false;
      for (const seg::Part& lv : levels) {
        if (lv.base_height == base) return true;
      }
      return false;
    };
    for (size_t k = 0; k < pieces.size(); ++k) {
      seg::Part& p = pieces[k];
      if (p.footprint_piece || !on_a_level(p.base_height)) continue;
      std::vector<Eigen::Vector2f> xy;
      xy.reserve(p.cells.size());
      for (int c : p.cells) xy.push_back((st_grid * g.p[c]).head<2>());
      float best = 0.0f, best_face = 0.0f;
      for (size_t j = 0; j < pieces.size() && best < min_support; ++j) {
        if (j == k) continue;
        float face = 0.0f;
        const float f = seg::StandsOnFace(g, xy, pieces[j].cells, p.base_height, kFaceTol, sp.cos_horizontal,
                                          sp.min_level_area_m2, sp.footprint_tol_m, min_support, &face);
        if (f > best) best = f, best_face = face;
      }
      const bool unsupported = best < min_support;
      if (config_.trace) {
        std::fprintf(stderr, "piece of %zu cells on the level %.3f: %.2f of it over a piece with a face there (%.4f m^2)%s\n",
                     p.cells.size(), p.base_height, best, best_face,
                     unsupported ? ": stands on nothing, cut off what it rises beside" : "");
      }
      if (unsupported) p.footprint_piece = true;
    }
  };
  // The support-level split tells an object continuing below a level by
  // walks down its steep sides (steeper than 60 degrees); a face inclined
  // less, but more than a level may be (level_max_tilt_deg: a book leaning
  // on a bowl, 20-24 degrees) crosses the level with no walk, and the cut
  // slices it. Two pieces of a
  // cluster cut by a level whose shared boundary (connected in 3-D) runs
  // for min_inclined_seam_m through such a face, its normals on both sides
  // within 30 degrees of each other on most of it: the smaller is marked a
  // footprint piece, and join_footprint_pieces joins them when no crease or
  // depth step separates them (Config::join_inclined_seams).
  auto mark_inclined_seams = [&](std::vector<seg::Part>& pieces, const std::vector<seg::Part>& levels,
                                 float cluster_base) {
    if (!config_.join_inclined_seams || pieces.size() < 2 || levels.size() < 2) return;
    constexpr float kSteepUp = 0.5f;  // n . up below this: steep (the continuation walks' limit)
    const float cos_agree = std::cos(30.0f * static_cast<float>(kDeg));
    const float min_seam = static_cast<float>(config_.min_inclined_seam_m);
    const size_t np = pieces.size();
    std::vector<int>& owner = scratch;  // (all -1 between uses; restored below)
    for (size_t k = 0; k < np; ++k) {
      for (int c : pieces[k].cells) owner[c] = static_cast<int>(k);
    }
    std::vector<float> seam(np * np, 0.0f), inclined(np * np, 0.0f);
    auto is_inclined = [&](int c) { return g.up[c] > kSteepUp && g.up[c] < sp.cos_level_tilt; };
    // The cut's height: what lies up to kCutTol above a level went with the
    // lower part (SplitAtSupportLevels), so a sliced face parts there. A
    // seam elsewhere (between two blocks above the level, where smoothed
    // normals bend through every angle at the edge) is no slice.
    constexpr float kCutTol = 0.01f;
    std::vector<float> cuts;
    for (const seg::Part& lv : levels) {
      if (lv.base_height > cluster_base + kCutTol) cuts.push_back(lv.base_height + kCutTol);
    }
    auto at_a_cut = [&](int c, int q) {
      const float h = 0.5f * (g.height[c] + g.height[q]);
      for (float cut : cuts) {
        if (std::abs(h - cut) <= kCutTol) return true;
      }
      return false;
    };
    for (size_t k = 0; k < np; ++k) {
      for (int c : pieces[k].cells) {
        const auto [x, y] = g.ColRow(c);
        const int nb[2] = {x + 1 < g.w ? c + 1 : -1, y + 1 < g.h ? c + g.w : -1};  // (each pair once)
        for (int q : nb) {
          if (q < 0 || owner[q] < 0 || owner[q] == static_cast<int>(k) || !g.Connected(c, q)) continue;
          const size_t j = static_cast<size_t>(owner[q]);
          const float len = g.p[c].z() * static_cast<float>(s) / static_cast<float>(g.fx);
          const size_t a = std::min(k, j), b = std::max(k, j);
          seam[a * np + b] += len;
          if (is_inclined(c) && is_inclined(q) && g.n[c].dot(g.n[q]) > cos_agree && at_a_cut(c, q)) {
            inclined[a * np + b] += len;
          }
        }
      }
    }
    for (size_t a = 0; a < np; ++a) {
      for (size_t b = a + 1; b < np; ++b) {
        const float len = seam[a * np + b], inc = inclined[a * np + b];
        if (!(inc >= min_seam) || !(2 * inc >= len)) continue;
        if (config_.trace) {
          std::fprintf(stderr, "pieces of %zu and %zu cells: %.3f of %.3f m of boundary through one inclined face: cut by a level, may join\n",
                       pieces[a].cells.size(), pieces[b].cells.size(), inc, len);
        }
        // (One of them marked, the smaller, will do: a footprint piece tries
        // its neighbours, longest boundary first. A pair with a footprint
        // piece in it is tried already.)
        if (pieces[a].footprint_piece || pieces[b].footprint_piece) continue;
        (pieces[a].cells.size() < pieces[b].cells.size() ? pieces[a] : pieces[b]).footprint_piece = true;
      }
    }
    for (const seg::Part& p : pieces) {
      for (int c : p.cells) owner[c] = -1;
    }
  };
  auto split = [&](seg::Part cl) {
    const float cluster_base = cl.base_height;
    std::vector<seg::Part> levels;
    if (config_.split_support_levels) {
      levels = seg::SplitAtSupportLevels(g, cl, sp, scratch);
    } else {
      levels.push_back(std::move(cl));
    }
    std::vector<seg::Part> pieces;
    for (seg::Part& p : levels) {
      for (auto& q : seg::SplitAtColorSteps(g, p, sp, scratch)) {
        const bool footprint_piece = p.footprint_piece || q.footprint_piece;
        for (auto& r : seg::SplitAtCreases(g, q, sp, scratch)) {
          r.footprint_piece = footprint_piece;
          pieces.push_back(std::move(r));
        }
      }
    }
    mark_unsupported_tops(pieces, levels, cluster_base);
    mark_inclined_seams(pieces, levels, cluster_base);
    join_footprint_pieces(pieces);
    for (seg::Part& r : pieces) parts.push_back(std::move(r));
  };
  // The surface at the lowest visible cells (lowest 10 % with normals)
  // faces down on average (normal . up < -0.1; a vertical side gives 0 within
  // a few degrees): it curves under, out of view.
  auto undercut = [&](const std::vector<int>& cells) {
    std::vector<std::pair<float, float>> hu;  // height, normal . up
    for (int c : cells) {
      if (std::isfinite(g.n[c].x())) hu.emplace_back(g.height[c], g.up[c]);
    }
    if (hu.size() < 20) return false;
    const size_t k = hu.size() / 10;
    std::nth_element(hu.begin(), hu.begin() + static_cast<std::ptrdiff_t>(k), hu.end());
    double sum = 0;
    for (size_t i = 0; i < k; ++i) sum += hu[i].second;
    return k > 0 && sum / static_cast<double>(k) < -0.1;
  };
  struct Raised {
    seg::Part part;
    Extent e;
    bool curves_under = false;
  };
  std::vector<Raised> raised;  // clusters not touching the plane
  std::vector<std::vector<int>> small_feet;  // too small, reaching the plane (join_coplanar_feet)
  for (std::vector<int>& ci : cluster_indices) {
    seg::Part cl;
    cl.cells = std::move(ci);
    const double n1m = points_1m(cl.cells);
    if (n1m < config_.min_cluster_points_1m || n1m > config_.max_cluster_points_1m) {
      if (config_.join_coplanar_feet && n1m < config_.min_cluster_points_1m &&
          extent_of(cl.cells).bottom <= config_.max_base_height_m) {
        small_feet.push_back(cl.cells);
      }
      if (config_.trace) {
        std::fprintf(stderr, "cluster of %zu cells dropped: %.0f points at 1 m, outside [%.0f, %.0f]\n",
                     cl.cells.size(), n1m, config_.min_cluster_points_1m,
                     config_.max_cluster_points_1m);
      }
      continue;
    }
    const Extent e = extent_of(cl.cells);
    const bool curves_under = undercut(cl.cells);
    if (e.bottom <= config_.max_base_height_m) {
      cl.undercut_base = curves_under;
      split(std::move(cl));
      continue;
    }
    if (e.bottom < config_.max_undercut_base_fraction * e.top && curves_under) {
      if (config_.trace) {
        std::fprintf(stderr, "cluster of %zu cells: bottom %.3f m, curving under: rests on the plane\n",
                     cl.cells.size(), e.bottom);
      }
      cl.undercut_base = true;
      split(std::move(cl));
      continue;
    }
    if (config_.trace) {
      std::fprintf(stderr, "cluster of %zu cells raised: bottom %.3f m above the plane (top %.3f)\n",
                   cl.cells.size(), e.bottom, e.top);
    }
    raised.push_back(Raised{std::move(cl), e, curves_under});
  }
  // A raised cluster is kept when it rests on a kept part (the top of a stack
  // that depth edges separated from the rest): its base lies at that part's
  // top and their footprints overlap — or, for a rounded cluster (a ball on
  // a block, its base hidden as on the plane above), its lowest visible
  // points lie above that top by less than max_undercut_base_fraction of its
  // height over it. Repeated for taller stacks.
  // B and A fit in the round footprint of one vessel whose front wall is A:
  // B's middle within A's width (up to occlusion_gap_m), B behind A's front
  // and no deeper than the two together are wide, not above A's rim.
  // Widths from the extreme cells: the 2nd-98th percentiles miss the sides
  // of a round wall, seen at a grazing angle by few cells; a strip of the
  // front wall can be narrower than the inside above it, or show only one
  // side of it.
  auto in_round_footprint = [&](const Extent& ea, const std::vector<int>& a_cells, const Extent& eb,
                                const std::vector<int>& b_cells) {
    const float tol = static_cast<float>(config_.occlusion_gap_m);
    if (!(eb.y0 > ea.y0) || !(eb.top < ea.top + tol)) return false;  // (cheap tests first)
    const Eigen::Vector3f sx = st_grid.linear().row(0).transpose();  // support-frame x of a point
    const float tx = st_grid.translation().x();
    float ax0 = ea.x0, ax1 = ea.x1, bx0 = eb.x0, bx1 = eb.x1;
    for (int c : a_cells) {
      const float x = sx.dot(g.p[c]) + tx;
      ax0 = std::min(ax0, x), ax1 = std::max(ax1, x);
    }
    const float mid_b = 0.5f * (eb.x0 + eb.x1);
    if (!(mid_b > ax0 - tol && mid_b < ax1 + tol)) return false;
    for (int c : b_cells) {
      const float x = sx.dot(g.p[c]) + tx;
      bx0 = std::min(bx0, x), bx1 = std::max(bx1, x);
    }
    const float diameter = std::max(ax1, bx1) - std::min(ax0, bx0);
    return eb.y1 < ea.y0 + diameter + tol;
  };
  // A vessel's inside: its rows' middles this far behind their chords.
  constexpr float kVesselDip = 0.005f;
  const float tol_rest = static_cast<float>(config_.max_base_height_m);
  auto rest_on_parts = [&]() {
    bool any = false;
    for (bool grew = true; grew && !raised.empty();) {
      grew = false;
      std::vector<Extent> kept;
      for (size_t k = 0; k < parts.size(); ++k) kept.push_back(ext_of_part(k));
      for (auto it = raised.begin(); it != raised.end();) {
        const Extent& e = it->e;
        float support_top = -1;
        int support = -1;
        bool rounded_rest = false;
        const float undercut_fraction = static_cast<float>(config_.max_undercut_base_fraction);
        for (size_t k = 0; k < kept.size(); ++k) {
          const Extent& ke = kept[k];
          const bool overlap = std::min(e.x1, ke.x1) > std::max(e.x0, ke.x0) &&
                               std::min(e.y1, ke.y1) > std::max(e.y0, ke.y0);
          if (!overlap || !(ke.top > support_top)) continue;
          const bool rests = std::abs(e.bottom - ke.top) < tol_rest;
          const bool rounded = !rests && it->curves_under && e.bottom > ke.top &&
                               e.bottom - ke.top < undercut_fraction * (e.top - ke.top);
          if (rests || rounded) {
            support_top = ke.top;
            support = static_cast<int>(k);
            rounded_rest = rounded;
          }
        }
        if (support < 0) {
          ++it;
          continue;
        }
        // (A strip of a vessel's front wall below its rim, its lower part
        // curving under out of view, lies before its inside, not on it.)
        const bool front_wall =
            !parts[support].undercut_base && e.y0 < kept[support].y0 &&
            in_round_footprint(e, it->part.cells, kept[support], parts[support].cells) &&
            seg::ConcaveAcrossRows(g, parts[support].cells, kVesselDip, scratch);
        if (parts[support].undercut_base || front_wall) {
          // Nothing stands on a rounded bottom: this is the rest of that
          // object (a bowl's inside above its outer wall, cut off by the rim).
          if (config_.trace) {
            std::fprintf(
                stderr, "raised cluster of %zu cells joins the %s part below it\n",
                it->part.cells.size(),
                front_wall ? "concave inside of a vessel: the front wall of that" : "rounded");
          }
          parts[support].cells.insert(parts[support].cells.end(), it->part.cells.begin(),
                                      it->part.cells.end());
          changed(static_cast<size_t>(support));
        } else {
          if (config_.trace && rounded_rest) {
            std::fprintf(stderr,
                         "raised cluster of %zu cells, curving under: rests on the part below\n",
                         it->part.cells.size());
          }
          it->part.base_height = support_top;
          it->part.undercut_base = rounded_rest;
          split(std::move(it->part));
        }
        it = raised.erase(it);
        grew = true;
        any = true;
      }
    }
    return any;
  };
  // An object standing behind another has its foot hidden by it: a raised
  // cluster left over whose lowest visible cells (within occluded_base_band_m
  // of its bottom) mostly border, below them in the image, object cells nearer to the
  // camera by more than occlusion_gap_m, or the frame's border, rests on the
  // plane behind them.
  std::vector<uint8_t> in_raised(static_cast<size_t>(g.size()), 0);  // the cluster's cells
  // (Thin tops, a horizontal strip with nothing of its sides seen, are
  // looked at last: they may be the rest of a top that a nearer object
  // lies on; see top_continues.)
  auto rest_behind = [&](bool thin_tops) {
    bool any = false;
    if (raised.empty() || config_.min_occluded_base_fraction > 1.0) return any;
    const float thin = static_cast<float>(config_.rejoin_tolerance_m);
    const float gap = static_cast<float>(config_.occlusion_gap_m);
    const float band = static_cast<float>(config_.occluded_base_band_m);
    const float shadow = static_cast<float>(config_.occlusion_shadow_m);
    for (auto it = raised.begin(); it != raised.end();) {
      if ((it->e.top - it->e.bottom < thin) != thin_tops) {
        ++it;
        continue;
      }
      for (int c : it->part.cells) in_raised[c] = 1;
      // The foot lies "down" in the image: the grid direction (of the four)
      // nearest to the image of the support's down direction at the
      // cluster. The base cells whose neighbour that way is not the
      // cluster's are its lower outline; the base band's whole outline
      // (all four directions) is counted too, and either mostly hidden
      // will do.
      Eigen::Vector3f mean = Eigen::Vector3f::Zero();
      for (int c : it->part.cells) mean += g.p[c];
      mean /= static_cast<float>(it->part.cells.size());
      const Eigen::Vector3f below = mean - 0.05f * up;
      const float du = static_cast<float>(frame.intrinsics.fx) * (below.x() / below.z() - mean.x() / mean.z());
      const float dv = static_cast<float>(frame.intrinsics.fy) * (below.y() / below.z() - mean.y() / mean.z());
      const int down[2] = {std::abs(du) > std::abs(dv) ? (du > 0 ? 1 : -1) : 0,
                           std::abs(du) > std::abs(dv) ? 0 : (dv > 0 ? 1 : -1)};
      int boundary = 0, occluded = 0, lower = 0, lower_hidden = 0;
      for (int c : it->part.cells) {
        if (g.height[c] > it->e.bottom + band) continue;
        const int x = c % g.w, y = c / g.w;
        bool edge = false, hidden = false;
        const int nb[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
        // The sensor leaves no depth (a shadow) beside an occluding edge:
        // across invalid cells, up to occlusion_shadow_m in the image plane
        // at the cell's depth, the first valid cell is the neighbour.
        const int max_walk = std::max(
            1, static_cast<int>(shadow * static_cast<float>(g.fx) / (g.p[c].z() * static_cast<float>(s))));
        // The frame's border hides the foot as a nearer object does: the
        // object runs on out of view (a box leaning into the bottom edge).
        for (const auto& d : nb) {
          int xx = x + d[0], yy = y + d[1];
          bool out_of_view = xx < 0 || yy < 0 || xx >= g.w || yy >= g.h;
          int j = out_of_view ? c : yy * g.w + xx;
          if (!out_of_view && in_raised[j]) continue;
          edge = true;
          for (int k = 1; !out_of_view && !g.valid[j] && k < max_walk; ++k) {
            const int x2 = xx + d[0], y2 = yy + d[1];
            if (x2 < 0 || y2 < 0 || x2 >= g.w || y2 >= g.h) {
              out_of_view = true;
              break;
            }
            xx = x2, yy = y2, j = yy * g.w + xx;
          }
          const bool behind = out_of_view || (g.valid[j] && g.candidate[j] && !in_raised[j] &&
                                              g.p[j].norm() + gap < g.p[c].norm());
          hidden = hidden || behind;
          if (d[0] == down[0] && d[1] == down[1]) ++lower, lower_hidden += behind;
        }
        boundary += edge;
        occluded += hidden;
      }
      for (int c : it->part.cells) in_raised[c] = 0;
      const double f = config_.min_occluded_base_fraction;
      if ((boundary == 0 || occluded < f * boundary) && (lower == 0 || lower_hidden < f * lower)) {
        if (config_.trace) {
          std::fprintf(stderr,
                       "raised cluster of %zu cells: %d of %d base edge cells, %d of %d lower outline "
                       "cells behind a nearer object\n",
                       it->part.cells.size(), occluded, boundary, lower_hidden, lower);
        }
        ++it;
        continue;
      }
      if (config_.trace) {
        std::fprintf(stderr,
                     "raised cluster of %zu cells: %d of %d base edge cells behind a nearer "
                     "object: rests on the plane, its foot hidden\n",
                     it->part.cells.size(), occluded, boundary);
      }
      split(std::move(it->part));
      it = raised.erase(it);
      any = true;
    }
    return any;
  };
  // A flat object lying on another whose sides are hidden (a book on a
  // book, its edges seen edge-on or out of view) shows only its top, raised
  // above the top of what it lies on by its own thickness. A raised cluster
  // rests on kept parts that continue under it: along at least
  // min_occluded_base_fraction of its outline the cells beyond it (across
  // sensor shadows) are theirs, lower by more than occlusion_gap_m and
  // farther from the camera (seen past its edge), and its lowest points are
  // at most max_hidden_thickness_m above their tops.
  auto rest_on_hidden = [&]() {
    bool any = false;
    if (raised.empty() || config_.min_occluded_base_fraction > 1.0) return any;
    std::vector<int> owner(static_cast<size_t>(N), -1);
    for (size_t k = 0; k < parts.size(); ++k) {
      for (int c : parts[k].cells) owner[c] = static_cast<int>(k);
    }
    const float gap = static_cast<float>(config_.occlusion_gap_m);
    const float shadow = static_cast<float>(config_.occlusion_shadow_m);
    const float max_thick = static_cast<float>(config_.max_hidden_thickness_m);
    const float on_plane = static_cast<float>(config_.plane_distance_threshold_m);
    const size_t plane = parts.size();  // (index of the support plane in `under`)
    for (auto it = raised.begin(); it != raised.end();) {
      for (int c : it->part.cells) in_raised[c] = 1;
      std::vector<int> under(parts.size() + 1, 0);
      int outline = 0;
      for (int c : it->part.cells) {
        const int x = c % g.w, y = c / g.w;
        const int max_walk = std::max(1, static_cast<int>(shadow * static_cast<float>(g.fx) /
                                                          (g.p[c].z() * static_cast<float>(s))));
        static constexpr int kNb[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
        bool edge = false;
        int below = -1;
        for (const auto& d : kNb) {
          int xx = x + d[0], yy = y + d[1];
          if (xx < 0 || yy < 0 || xx >= g.w || yy >= g.h) continue;
          int j = yy * g.w + xx;
          if (in_raised[j]) continue;
          edge = true;
          for (int k = 1; !g.valid[j] && k < max_walk; ++k) {
            const int x2 = xx + d[0], y2 = yy + d[1];
            if (x2 < 0 || y2 < 0 || x2 >= g.w || y2 >= g.h) break;
            xx = x2, yy = y2, j = yy * g.w + xx;
          }
          // (Lower, and farther along the ray: seen past the cluster's
          // edge, not in front of it as the foot of something behind.)
          if (g.valid[j] && g.height[j] + gap < g.height[c] &&
              g.p[j].squaredNorm() > g.p[c].squaredNorm()) {
            if (owner[j] >= 0) {
              below = owner[j];
            } else if (!g.candidate[j] && std::abs(g.height[j]) < on_plane) {
              below = static_cast<int>(plane);
            }
          }
        }
        outline += edge;
        if (below >= 0) ++under[static_cast<size_t>(below)];
      }
      for (int c : it->part.cells) in_raised[c] = 0;
      const Extent& e = it->e;
      // (What it lies on may be cut into pieces by it: a book's two sides
      // beside a book on it. Their bordering cells count together; the
      // base is the top of the piece bordering most.)
      int support = -1, bordering = 0;
      for (size_t k = 0; k <= parts.size(); ++k) {
        if (under[k] == 0 || (k < plane && parts[k].cells.empty())) continue;
        const float top_k = k == plane ? 0.0f : ext_of_part(k).top;
        if (!(top_k < e.bottom) || e.bottom - top_k > max_thick) continue;
        bordering += under[k];
        if (support < 0 || under[k] > under[static_cast<size_t>(support)])
          support = static_cast<int>(k);
      }
      if (bordering < config_.min_occluded_base_fraction * outline) support = -1;
      if (support < 0) {
        if (config_.trace) {
          std::fprintf(stderr,
                       "raised cluster of %zu cells, %d outline cells: bordering lower parts",
                       it->part.cells.size(), outline);
          for (size_t k = 0; k < parts.size(); ++k) {
            if (under[k] > 0)
              std::fprintf(stderr, " %zu cells (top %.3f): %d", parts[k].cells.size(),
                           ext_of_part(k).top, under[k]);
          }
          if (under[plane] > 0) std::fprintf(stderr, " the plane: %d", under[plane]);
          std::fprintf(stderr, "\n");
        }
        ++it;
        continue;
      }
      const float top = static_cast<size_t>(support) == plane
                            ? 0.0f
                            : ext_of_part(static_cast<size_t>(support)).top;
      if (config_.trace) {
        std::fprintf(
            stderr,
            "raised cluster of %zu cells: %d of %d outline cells border lower surfaces that "
            "continue under it, most %s of %zu cells (top %.3f): lies on it\n",
            it->part.cells.size(), bordering, outline,
            static_cast<size_t>(support) == plane ? "the plane" : "the part",
            static_cast<size_t>(support) == plane
                ? size_t{0}
                : parts[static_cast<size_t>(support)].cells.size(),
            top);
      }
      it->part.base_height = top;
      split(std::move(it->part));
      it = raised.erase(it);
      any = true;
    }
    return any;
  };
  // A flat object with something lying on it (a book under a box) shows
  // its top on both sides of what lies on it (Config::join_level_tops); the strip beyond it, cut
  // off from the rest, is a raised cluster of its own whose foot looks
  // hidden behind the nearer object. A raised cluster that is only such a
  // top (its visible height range within rejoin_tolerance_m), level with
  // the top of a kept part (within rejoin_tolerance_m), its support-frame
  // x range within that part's (by rejoin_tolerance_m), and separated from
  // it in the image only by something lying on it (on at least 80 % of
  // their shared image columns, every valid cell between them a candidate
  // not behind the line between their ends by rejoin_occluder_gap_m, some
  // nearer than it by that much) is the rest of that part's top: it joins
  // it.
  auto top_continues = [&]() {
    bool any = false;
    if (!config_.join_level_tops || raised.empty() || parts.empty()) return any;
    const float gap = static_cast<float>(config_.rejoin_occluder_gap_m);
    const float tol = static_cast<float>(config_.rejoin_tolerance_m);
    auto col_spans = [&](const std::vector<int>& cells) {
      RowSpans c;  // (per column: the topmost and bottommost row)
      c.lo.assign(static_cast<size_t>(g.w), -1);
      c.hi.assign(static_cast<size_t>(g.w), -1);
      for (int i : cells) {
        const int x = i % g.w, y = i / g.w;
        if (c.lo[x] < 0 || y < c.lo[x]) c.lo[x] = y;
        if (y > c.hi[x]) c.hi[x] = y;
      }
      return c;
    };
    for (auto it = raised.begin(); it != raised.end();) {
      const Extent& e = it->e;
      bool joined = false;
      if (e.top - e.bottom < tol) {
        const RowSpans rc = col_spans(it->part.cells);
        for (size_t k = 0; k < parts.size() && !joined; ++k) {
          if (parts[k].cells.empty()) continue;
          const Extent pe = ext_of_part(k);
          if (std::abs(pe.top - e.top) > tol || e.x0 < pe.x0 - tol || e.x1 > pe.x1 + tol) continue;
          const RowSpans pc = col_spans(parts[k].cells);
          int shared = 0, bridged = 0;
          for (int x = 0; x < g.w; ++x) {
            if (rc.lo[x] < 0 || pc.lo[x] < 0) continue;
            // (The cluster above the part in the image or below it.)
            const bool above = rc.hi[x] < pc.lo[x];
            if (!above && !(pc.hi[x] < rc.lo[x])) continue;
            const int y0 = above ? rc.hi[x] : pc.hi[x], y1 = above ? pc.lo[x] : rc.lo[x];
            if (y1 <= y0 + 1) continue;
            ++shared;
            const float r0 = g.p[y0 * g.w + x].norm(), r1 = g.p[y1 * g.w + x].norm();
            // (What lies on the hidden part meets it at its foot: nowhere
            // behind the line, nearer than it by the gap somewhere.)
            bool in_front = true, nearer = false;
            for (int y = y0 + 1; y < y1 && in_front; ++y) {
              const int j = y * g.w + x;
              if (!g.valid[j]) continue;
              const float t = static_cast<float>(y - y0) / static_cast<float>(y1 - y0);
              const float line = r0 + t * (r1 - r0), r = g.p[j].norm();
              in_front = g.candidate[j] && r < line + gap;
              nearer = nearer || r + gap < line;
            }
            bridged += in_front && nearer;
          }
          if (shared < 3 || bridged * 5 < shared * 4) {
            if (config_.trace && shared >= 3) {
              std::fprintf(stderr,
                           "raised top of %zu cells level with the part of %zu cells: only %d of %d shared "
                           "columns bridged by a nearer object\n",
                           it->part.cells.size(), parts[k].cells.size(), bridged, shared);
            }
            continue;
          }
          if (config_.trace) {
            std::fprintf(stderr,
                         "raised top of %zu cells (%.3f-%.3f m) level with the part of %zu cells (top %.3f): "
                         "%d of %d shared columns bridged by a nearer object: the rest of its top\n",
                         it->part.cells.size(), e.bottom, e.top, parts[k].cells.size(), pe.top, bridged,
                         shared);
          }
          parts[k].cells.insert(parts[k].cells.end(), it->part.cells.begin(), it->part.cells.end());
          changed(k);
          joined = true;
        }
      }
      if (!joined) {
        ++it;
        continue;
      }
      it = raised.erase(it);
      any = true;
    }
    return any;
  };
  for (bool any = true; any && !raised.empty();) {
    any = rest_on_parts() || top_continues() || rest_behind(false) || rest_on_hidden() || rest_behind(true);
  }
  // A rounded part (resting on a bottom that curves under) is seen from its
  // front: its footprint is taken as deep as it is wide, away from the
  // camera (support-frame +y). Another resting part inside that footprint is
  // the same object: two objects' footprints do not overlap unless one stands
  // on the other (e.g. a bowl's inside, separated from its outer wall by the
  // occluding rim).
  for (size_t u = 0; u < parts.size(); ++u) {
    // (A rounded part resting on another part — a ball on a block — shares
    // its support's footprint by standing on it.)
    if (!parts[u].undercut_base || parts[u].cells.empty() || parts[u].base_height > 0) continue;
    Extent eu = ext_of_part(u);
    eu.y1 = std::max(eu.y1, eu.y0 + (eu.x1 - eu.x0));
    const float area_u = (eu.x1 - eu.x0) * (eu.y1 - eu.y0);
    for (size_t q = 0; q < parts.size(); ++q) {
      if (q == u || parts[q].cells.empty() || parts[q].base_height > 0) continue;
      const Extent eq = ext_of_part(q);
      const float ox = std::min(eu.x1, eq.x1) - std::max(eu.x0, eq.x0);
      const float oy = std::min(eu.y1, eq.y1) - std::max(eu.y0, eq.y0);
      const float area_q = (eq.x1 - eq.x0) * (eq.y1 - eq.y0);
      if (!(ox > 0 && oy > 0) || ox * oy < 0.5f * std::min(area_u, area_q)) continue;
      if (config_.trace) {
        std::fprintf(stderr, "rounded part of %zu cells and part of %zu cells share a footprint: one object\n",
                     parts[u].cells.size(), parts[q].cells.size());
      }
      parts[q].cells.insert(parts[q].cells.end(), parts[u].cells.begin(), parts[u].cells.end());
      parts[q].undercut_base = true;
      parts[u].cells.clear();
      changed(q);
      changed(u);
      break;
    }
  }
  // An object behind a nearer one can be cut by it into a left and a right
  // piece. Two pieces resting on the plane are one object when, on the
  // image rows they share, what lies between them is a nearer object (in
  // front of the line between the two pieces' ends, where the hidden part
  // is, by more than rejoin_occluder_gap_m; sensor shadows allowed) and they agree in
  // height (top within rejoin_tolerance_m) and in depth on the table (the
  // smaller footprint depth range within the larger, up to
  // rejoin_tolerance_m): the two ends of one box or lying can.
  if (config_.rejoin_occluded_pieces && parts.size() > 1) {
    const float gap = static_cast<float>(config_.rejoin_occluder_gap_m);
    const float tol = static_cast<float>(config_.rejoin_tolerance_m);
    // (Config::rejoin_under_standing: the foot of what stands on the hidden
    // part, a part whose base is the pieces' top, is no nearer than the
    // line between their ends, yet it lies on what it hides.)
    std::vector<int> part_of(static_cast<size_t>(N), -1);
    auto stands_on_top = [&](int k, float top) {
      return config_.rejoin_under_standing && k >= 0 && parts[static_cast<size_t>(k)].base_height > 0 &&
             std::abs(parts[static_cast<size_t>(k)].base_height - top) < tol;
    };
    // (Each part's row spans, made when a pair first needs them and again
    // after a merge changed the part.)
    std::vector<RowSpans> rows(parts.size());
    std::vector<uint8_t> rows_ok(parts.size(), 0);
    auto rows_of = [&](size_t k) -> const RowSpans& {
      if (!rows_ok[k]) rows[k] = RowSpansOf(g.w, g.h, parts[k].cells), rows_ok[k] = 1;
      return rows[k];
    };
    for (bool merged = true; merged;) {
      merged = false;
      std::vector<Extent> ext;
      for (size_t k = 0; k < parts.size(); ++k) ext.push_back(ext_of_part(k));
      std::fill(part_of.begin(), part_of.end(), -1);
      for (size_t k = 0; k < parts.size(); ++k) {
        for (int c : parts[k].cells) part_of[c] = static_cast<int>(k);
      }
      for (size_t a = 0; a < parts.size() && !merged; ++a) {
        if (parts[a].cells.empty() || parts[a].base_height > 0) continue;
        for (size_t b = 0; b < parts.size() && !merged; ++b) {
          if (b == a || parts[b].cells.empty() || parts[b].base_height > 0) continue;
          const Extent& ea = ext[a];
          const Extent& eb = ext[b];
          // (The occluder may hide more of one piece: the smaller depth
          // range lies within the larger one.)
          const bool a_in_b = ea.y0 > eb.y0 - tol && ea.y1 < eb.y1 + tol;
          const bool b_in_a = eb.y0 > ea.y0 - tol && eb.y1 < ea.y1 + tol;
          if (std::abs(ea.top - eb.top) > tol) continue;
          // (An object lying diagonally: its two pieces' depth ranges
          // shift along it, overlapping by rejoin_min_depth_overlap of the
          // shorter one.)
          const float overlap = std::min(ea.y1, eb.y1) - std::max(ea.y0, eb.y0);
          const float shorter = std::min(ea.y1 - ea.y0, eb.y1 - eb.y0);
          const bool diagonal = overlap > 0 && overlap >= static_cast<float>(config_.rejoin_min_depth_overlap) * shorter;
          if (!(a_in_b || b_in_a || diagonal)) {
            if (config_.trace && a < b && overlap > 0) {
              std::fprintf(stderr,
                           "parts of %zu and %zu cells: same top, footprint depth ranges %.3f-%.3f and "
                           "%.3f-%.3f neither nest nor overlap by %.2f\n",
                           parts[a].cells.size(), parts[b].cells.size(), ea.y0, ea.y1, eb.y0, eb.y1,
                           config_.rejoin_min_depth_overlap);
            }
            continue;
          }
          int shared = 0, bridged = 0, by_standing = 0;
          const float pieces_top = std::min(ea.top, eb.top);
          const RowSpans& ra = rows_of(a);
          const RowSpans& rb = rows_of(b);
          for (int y = 0; y < g.h; ++y) {
            if (ra.hi[y] < 0 || rb.lo[y] < 0) continue;
            const int x0 = ra.hi[y], x1 = rb.lo[y];  // a's right end, b's left end
            if (x1 <= x0 + 1) continue;
            ++shared;
            const float r0 = g.p[y * g.w + x0].norm(), r1 = g.p[y * g.w + x1].norm();
            bool nearer = true, any = false, standing = false;
            for (int x = x0 + 1; x < x1 && nearer; ++x) {
              const int j = y * g.w + x;
              if (!g.valid[j]) continue;
              any = true;
              const float t = static_cast<float>(x - x0) / static_cast<float>(x1 - x0);
              nearer = g.candidate[j] && g.p[j].norm() + gap < r0 + t * (r1 - r0);
              if (!nearer && g.candidate[j] && stands_on_top(part_of[j], pieces_top)) {
                nearer = standing = true;
              }
            }
            bridged += nearer && any;
            by_standing += nearer && any && standing;
          }
          if (shared < 3 || bridged * 5 < shared * 4) {
            if (config_.trace && shared >= 3) {
              std::fprintf(stderr,
                           "parts of %zu and %zu cells: only %d of %d shared rows bridged by a "
                           "nearer object\n",
                           parts[a].cells.size(), parts[b].cells.size(), bridged, shared);
            }
            continue;
          }
          if (config_.trace) {
            std::fprintf(stderr,
                         "parts of %zu and %zu cells: %d of %d shared rows bridged by a nearer object "
                         "(%d by what stands on their top), same top and depth: one object behind it\n",
                         parts[a].cells.size(), parts[b].cells.size(), bridged, shared, by_standing);
          }
          parts[a].cells.insert(parts[a].cells.end(), parts[b].cells.begin(), parts[b].cells.end());
          parts[a].undercut_base = parts[a].undercut_base || parts[b].undercut_base;
          parts[b].cells.clear();
          changed(a);
          changed(b);
          rows_ok[a] = rows_ok[b] = 0;
          merged = true;
        }
      }
    }
  }
  // The inside of a vessel (a mug, pot or bowl seen from above) is cut off
  // from its outer wall by the occluding rim. A part B is the inside of a
  // part A (on the plane or on what the vessel stands on, B no lower than
  // that) when B touches A in the image, lies within A's
  // round footprint (in_round_footprint) and is concave towards the camera:
  // on most of its image rows its middle is farther than the chord between
  // its ends, by 5 mm (a box or can behind A bulges the other way or is flat).
  {
    constexpr float dip = kVesselDip;
    std::vector<int> owner(static_cast<size_t>(N), -1);
    for (size_t k = 0; k < parts.size(); ++k) {
      for (int c : parts[k].cells) owner[c] = static_cast<int>(k);
    }
    auto concave = [&](const std::vector<int>& cells) {
      const RowSpans spans = RowSpansOf(g.w, g.h, cells);
      const std::vector<int>& lo = spans.lo;
      const std::vector<int>& hi = spans.hi;
      int rows = 0, dips = 0;
      for (int y = 0; y < g.h; ++y) {
        if (lo[y] < 0 || hi[y] - lo[y] < 4) continue;
        const int l = y * g.w + lo[y], r = y * g.w + hi[y], m = y * g.w + (lo[y] + hi[y]) / 2;
        if (owner[m] != owner[l]) continue;
        ++rows;
        dips += g.p[m].norm() > 0.5f * (g.p[l].norm() + g.p[r].norm()) + dip;
      }
      return rows >= 3 && dips * 5 >= rows * 3;
    };
    for (size_t b = 0; b < parts.size(); ++b) {
      if (parts[b].cells.empty()) continue;
      const Extent eb = ext_of_part(b);
      std::vector<int> contact(parts.size(), 0);
      for (int c : parts[b].cells) {
        const std::array<int, 4> nb = g.Neighbours4(c);
        for (int q : nb) {
          if (q >= 0 && owner[q] >= 0 && owner[q] != static_cast<int>(b)) ++contact[owner[q]];
        }
      }
      bool is_concave = false, tested = false;
      for (size_t a = 0; a < parts.size(); ++a) {
        if (a == b || contact[a] < 3 || parts[a].cells.empty()) continue;
        const Extent ea = ext_of_part(a);
        // (A vessel may stand on something, a bowl on a tin; its inside
        // lies above that, whatever base it was given: the foot of an
        // inside looks hidden behind the vessel's own front wall.)
        if (parts[b].base_height > 0 && parts[b].base_height != parts[a].base_height) continue;
        if (eb.bottom < parts[a].base_height) continue;
        if (!in_round_footprint(ea, parts[a].cells, eb, parts[b].cells)) continue;
        if (!tested) is_concave = concave(parts[b].cells), tested = true;
        if (config_.trace) {
          std::fprintf(
              stderr,
              "part of %zu cells within the round footprint of the part of %zu cells before it: "
              "%s\n",
              parts[b].cells.size(), parts[a].cells.size(),
              is_concave ? "concave" : "not concave (another object)");
        }
        if (!is_concave) break;
        if (config_.trace) {
          std::fprintf(stderr, "part of %zu cells is the concave inside of the part of %zu cells before it: one vessel\n",
                       parts[b].cells.size(), parts[a].cells.size());
        }
        for (int c : parts[b].cells) owner[c] = static_cast<int>(a);
        parts[a].cells.insert(parts[a].cells.end(), parts[b].cells.begin(), parts[b].cells.end());
        parts[b].cells.clear();
        changed(a);
        changed(b);
        break;
      }
    }
  }
  // A small cluster reaching the plane in the face of a part that does not,
  // seen apart from it only across a nearer object
  // (Config::join_coplanar_feet): the foot of a box standing behind that
  // object, beside it.
  if (!small_feet.empty() && !parts.empty()) {
    const float cos_foot = static_cast<float>(std::cos(config_.foot_max_angle_deg * kDeg));
    const float max_offset = static_cast<float>(config_.foot_max_offset_m);
    const float gap = static_cast<float>(config_.occlusion_gap_m);
    std::vector<int> owner(static_cast<size_t>(N), -1);
    for (size_t k = 0; k < parts.size(); ++k) {
      for (int c : parts[k].cells) owner[c] = static_cast<int>(k);
    }
    for (std::vector<int>& foot : small_feet) {
      Eigen::Vector3f nsum = Eigen::Vector3f::Zero(), psum = Eigen::Vector3f::Zero();
      double fx = 0, fy = 0;
      int nn = 0;
      for (int c : foot) {
        const auto [x, y] = g.ColRow(c);
        fx += x, fy += y;
        if (!std::isfinite(g.n[c].x())) continue;
        nsum += g.n[c];
        psum += g.p[c];
        ++nn;
      }
      // (One plane: its normals agree, the mean of unit normals nearly unit.)
      if (nn < 10 || nsum.norm() < cos_foot * static_cast<float>(nn)) continue;
      const Eigen::Vector3f nf = nsum.normalized();
      const Eigen::Vector3f cf = psum / static_cast<float>(nn);
      fx /= static_cast<double>(foot.size()), fy /= static_cast<double>(foot.size());
      for (size_t k = 0; k < parts.size(); ++k) {
        // The part's cells in the foot's plane, and their image centroid.
        int m = 0;
        double px = 0, py = 0;
        for (int q : parts[k].cells) {
          if (!std::isfinite(g.n[q].x()) || g.n[q].dot(nf) < cos_foot ||
              std::abs(nf.dot(g.p[q] - cf)) > max_offset) {
            continue;
          }
          const auto [x, y] = g.ColRow(q);
          ++m, px += x, py += y;
        }
        if (m < static_cast<int>(foot.size())) continue;
        px /= m, py /= m;
        // The image line between the two: cells of neither, none seen
        // behind the plane, most in front of it (a nearer object; unseen
        // cells, its shadow, do not count).
        const int steps = static_cast<int>(std::ceil(std::max(std::abs(px - fx), std::abs(py - fy))));
        int seen = 0, nearer = 0, behind = 0;
        for (int t = 0; t <= steps; ++t) {
          const double a = steps > 0 ? static_cast<double>(t) / steps : 0.0;
          const int x = static_cast<int>(std::lround(fx + a * (px - fx)));
          const int y = static_cast<int>(std::lround(fy + a * (py - fy)));
          const int q = y * g.w + x;
          if (owner[q] == static_cast<int>(k) || !g.valid[q] || !std::isfinite(g.p[q].z())) continue;
          if (std::find(foot.begin(), foot.end(), q) != foot.end()) continue;
          ++seen;
          const float d = nf.dot(g.p[q] - cf);
          nearer += d > gap;
          behind += d < -max_offset;
        }
        const Extent ek = ext_of_part(k);
        const bool hidden = behind == 0 && 2 * nearer > seen;
        const bool reaches = ek.bottom <= config_.max_base_height_m;
        if (config_.trace) {
          std::fprintf(stderr,
                       "cluster of %zu cells at the plane and the part of %zu cells (bottom %.3f m, %d cells "
                       "in its plane): of %d cells between them %d nearer, %d behind%s\n",
                       foot.size(), parts[k].cells.size(), ek.bottom, m, seen, nearer, behind,
                       !hidden ? "" : reaches ? ", but the part reaches the plane already" : ": its foot, joined");
        }
        if (!hidden || reaches) continue;
        for (int c : foot) owner[c] = static_cast<int>(k);
        parts[k].cells.insert(parts[k].cells.end(), foot.begin(), foot.end());
        parts[k].base_height = 0.0f;
        changed(k);
        break;
      }
    }
  }
  // Parts below the size limit after splitting are dropped too.
  std::erase_if(parts, [&](const seg::Part& p) {
    return p.cells.empty() || points_1m(p.cells) < config_.min_cluster_points_1m;
  });

  if (config_.trace) {
    for (size_t k = 0; k < parts.size(); ++k) {
      int x0 = g.w, x1 = -1, y0 = g.h, y1 = -1;
      for (int c : parts[k].cells) {
        x0 = std::min(x0, c % g.w), x1 = std::max(x1, c % g.w);
        y0 = std::min(y0, c / g.w), y1 = std::max(y1, c / g.w);
      }
      std::fprintf(stderr, "segment %zu: %zu cells, pixels x %d-%d y %d-%d, base %.3f%s\n", k + 1,
                   parts[k].cells.size(), x0 * s, x1 * s + s - 1, y0 * s, y1 * s + s - 1,
                   parts[k].base_height, parts[k].undercut_base ? ", rounded" : "");
    }
  }
  // ---- 7. back to full resolution ----
  std::vector<int> cell_label(N, 0);
  for (size_t k = 0; k < parts.size(); ++k) {
    for (int c : parts[k].cells) cell_label[c] = static_cast<int>(k) + 1;
  }
  const int K = static_cast<int>(parts.size());
  // Cells with a labelled cell among their 3 x 3 neighbours: only their
  // pixels can join a segment.
  // Labelled cells whose labelled neighbours all share their label
  // (uniform) give a pixel near enough to them that label without the
  // search: the search could find no other.
  // (Per cell, from its own 3 x 3: near when any is labelled, uniform when
  // labelled and every labelled one has its label; four cells at a time
  // (SSE2) inside the grid, one at a time on its border.)
  std::vector<uint8_t> near_label(N, 0), uniform(N, 0);
  {
    const int w = g.w, h = g.h;
    const int* const lab = cell_label.data();
    auto one_cell = [&](int x, int y) {
      const int c = y * w + x, l = lab[c];
      const int x0 = std::max(0, x - 1), x1 = std::min(w - 1, x + 1);
      bool any = false, same = true;
      for (int yy = std::max(0, y - 1); yy <= std::min(h - 1, y + 1); ++yy) {
        for (int xx = x0; xx <= x1; ++xx) {
          const int o = lab[yy * w + xx];
          any = any | (o != 0);
          same = same & ((o == 0) | (o == l));
        }
      }
      near_label[c] = any;
      uniform[c] = (l != 0) & same;
    };
    for (int y = 0; y < h; ++y) {
      int x = 0;
#if defined(__SSE2__)
      if (y > 0 && y + 1 < h) {
        one_cell(0, y);
        const __m128i zero = _mm_setzero_si128();
        for (x = 1; x + 5 <= w; x += 4) {  // (cells x .. x + 3, their neighbours up to x + 4 < w)
          const int c = y * w + x;
          const __m128i l = _mm_loadu_si128(reinterpret_cast<const __m128i*>(lab + c));
          __m128i all_zero = _mm_cmpeq_epi32(l, zero), all_ok = _mm_set1_epi32(-1);
          for (const int d : {-w - 1, -w, -w + 1, -1, 1, w - 1, w, w + 1}) {
            const __m128i o = _mm_loadu_si128(reinterpret_cast<const __m128i*>(lab + c + d));
            const __m128i o_zero = _mm_cmpeq_epi32(o, zero);
            all_zero = _mm_and_si128(all_zero, o_zero);
            all_ok = _mm_and_si128(all_ok, _mm_or_si128(o_zero, _mm_cmpeq_epi32(o, l)));
          }
          const int none = _mm_movemask_ps(_mm_castsi128_ps(all_zero));
          const int ok = _mm_movemask_ps(_mm_castsi128_ps(all_ok));
          const int unlabelled = _mm_movemask_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(l, zero)));
          for (int k = 0; k < 4; ++k) {
            near_label[c + k] = ((none >> k) & 1) == 0;
            uniform[c + k] = ((unlabelled >> k) & 1) == 0 && ((ok >> k) & 1) != 0;
          }
        }
      }
#endif
      for (; x < w; ++x) one_cell(x, y);
    }
  }
  std::vector<std::vector<int>> full(K);
  // Each pixel's camera-frame point, as the search computed it (step 8's
  // boxes and centroids read them).
  std::vector<std::vector<Eigen::Vector3f>> full_q(K);
  for (int k = 0; k < K; ++k) {  // (about a cell's pixels per cell: fewer reallocations)
    full[k].reserve(parts[k].cells.size() * s * s);
    full_q[k].reserve(parts[k].cells.size() * s * s);
  }
  const float kd = static_cast<float>(config_.cluster_distance_m);
  const float foot = static_cast<float>(config_.mask_foot_fraction);
  // Pixel (u, v) lies in cell (min(u / s, w - 1), min(v / s, h - 1)).
  std::vector<int> near_cols;
  for (int v = 0; v < H; ++v) {
    const float* drow = frame.depth.ptr<float>(v);
    const int cy = std::min(v / s, g.h - 1);
    if (v == 0 || cy != std::min((v - 1) / s, g.h - 1)) {
      near_cols.clear();
      const uint8_t* near_row = near_label.data() + static_cast<size_t>(cy) * g.w;
      for (int cx = 0; cx < g.w; ++cx) {
        if (near_row[cx]) near_cols.push_back(cx);
      }
    }
    for (const int cx : near_cols) {
      const int u_end = cx + 1 < g.w ? (cx + 1) * s : W;
      for (int u = cx * s; u < u_end; ++u) {
        const float z = drow[u];
        if (!(z > 0.05f) || z > max_z) continue;
        // The nearest labelled cell among the 3 x 3 (a uniform own cell near
        // enough: its label).
        int best = 0;
        float best_d = kd * z * z;
        best_d *= best_d;
        const Eigen::Vector2f qxy = UnprojectXY(in, u, v, z);
        const Eigen::Vector3f q(qxy.x(), qxy.y(), z);
        const int own = cy * g.w + cx;
        if (uniform[own] && (g.p[own] - q).squaredNorm() < best_d) {
          best = cell_label[own];
        } else {
          for (int dy = -1; dy <= 1; ++dy) {
            const int yy = cy + dy;
            if (yy < 0 || yy >= g.h) continue;
            for (int dx = -1; dx <= 1; ++dx) {
              const int xx = cx + dx;
              if (xx < 0 || xx >= g.w) continue;
              const int c = yy * g.w + xx;
              const int l = cell_label[c];
              if (l == 0) continue;
              const float dd = (g.p[c] - q).squaredNorm();
              if (dd < best_d) best_d = dd, best = l;
            }
          }
        }
        if (best == 0) continue;
        if (up.dot(q) + d_sup < foot * (hmin_a + hmin_b * z * z)) continue;  // the table itself
        full[best - 1].push_back(v * W + u);
        full_q[best - 1].push_back(q);
      }
    }
  }
  res.ms_clusters = MsSince(t2);

  // ---- 8. segment features ----
  const auto t3 = Clock::now();
  const Eigen::Isometry3f st = res.support.support_T_camera.cast<float>();
  for (int k = 0; k < K; ++k) {
    std::vector<int>& idx = full[k];
    if (idx.empty()) continue;
    const std::vector<Eigen::Vector3f>& qs = full_q[k];
    perception::Segment sg;
    sg.id = static_cast<int>(res.segments.size()) + 1;
    sg.mask = cv::Mat::zeros(H, W, CV_8UC1);
    int u0 = W, v0 = H, u1 = -1, v1 = -1;
    // (Buffers reused across segments; st * q summed in the order Eigen's
    // product sums it, inline.)
    thread_local std::vector<float> xs, ys, zs;
    xs.resize(idx.size());
    ys.resize(idx.size());
    zs.resize(idx.size());
    float* const xp = xs.data();  // (the thread_locals' addresses looked up once)
    float* const yp = ys.data();
    float* const zp = zs.data();
    const Eigen::Matrix3f st_r = st.linear();
    const Eigen::Vector3f st_t = st.translation();
    Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
    int v = 0;  // idx is in raster order: rows only advance
    for (size_t j = 0; j < idx.size(); ++j) {
      const int i = idx[j];
      while (i >= (v + 1) * W) ++v;
      const int u = i - v * W;
      sg.mask.at<uint8_t>(v, u) = 255;
      u0 = std::min(u0, u), u1 = std::max(u1, u);
      v0 = std::min(v0, v), v1 = std::max(v1, v);
      const Eigen::Vector3f& q = qs[j];
      centroid += q.cast<double>();
      xp[j] = st_t.x() + (st_r(0, 0) * q.x() + st_r(0, 1) * q.y() + st_r(0, 2) * q.z());
      yp[j] = st_t.y() + (st_r(1, 0) * q.x() + st_r(1, 1) * q.y() + st_r(1, 2) * q.z());
      zp[j] = st_t.z() + (st_r(2, 0) * q.x() + st_r(2, 1) * q.y() + st_r(2, 2) * q.z());
    }
    sg.bbox = cv::Rect(u0, v0, u1 - u0 + 1, v1 - v0 + 1);
    sg.center_camera = centroid / static_cast<double>(idx.size());
    auto [x0, x1] = Percentiles(xs, 0.01, 0.99);
    auto [y0, y1] = Percentiles(ys, 0.01, 0.99);
    if (parts[k].undercut_base) y1 = std::max(y1, y0 + (x1 - x0));  // rounded: as deep as wide
    if (!parts[k].min_footprint.isEmpty()) {  // hidden under a flush block
      x0 = std::min(x0, parts[k].min_footprint.min().x());
      x1 = std::max(x1, parts[k].min_footprint.max().x());
      y0 = std::min(y0, parts[k].min_footprint.min().y());
      y1 = std::max(y1, parts[k].min_footprint.max().y());
    }
    auto [z0, z1] = Percentiles(zs, 0.01, 0.99);
    // The hidden base: on the plane, or on the support level it was cut at.
    if (parts[k].base_height > 0) {
      z0 = parts[k].base_height;
    } else if (z0 < config_.max_base_height_m || parts[k].undercut_base) {
      z0 = 0;
    }
    sg.box.center = Eigen::Vector3d((x0 + x1) / 2.0, (y0 + y1) / 2.0, (z0 + z1) / 2.0);
    sg.box.size = Eigen::Vector3d(x1 - x0, y1 - y0, std::max(0.0f, z1 - z0));
    if (!frame.color.empty()) {
      sg.hs_hist = ComputeHsHistogram(frame.color, idx);  // (its pixels only, not its box's)
    }
    sg.indices = std::move(idx);
    res.segments.push_back(std::move(sg));
  }
  res.ms_features = MsSince(t3);
  return res;
}

}  // namespace scenekb::perception
