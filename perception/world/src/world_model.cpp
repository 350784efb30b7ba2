#include "scenekb/perception/world/world_model.h"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <limits>
#include <numeric>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "oriented_footprint.h"

namespace scenekb::perception {

using world_internal::AlignYaw;
using world_internal::FaceYaw;
using world_internal::GrowToHold;
using world_internal::OrientedFromDepth;
using world_internal::OrientedView;

namespace {

constexpr double kEps = 1e-9;  // Formula 2 arithmetic: 0.3 - 3·0.1 is 5.6e-17, i.e. 0

bool Finite(const Eigen::Vector3d& v) { return v.allFinite(); }

bool FiniteIsometry(const Eigen::Isometry3d& t) { return t.matrix().allFinite(); }

int SourceIndex(DetectionSource s) {
  switch (s) {
    case DetectionSource::kLinemod:
      return 0;
    case DetectionSource::kLinemodHs:
      return 1;
    case DetectionSource::kSegmentation:
      return 2;
  }
  return 2;
}

Box3 TransformBox(const Box3& b, const Eigen::Isometry3d& t) {
  Box3 out;
  out.center = t * b.center;
  const Eigen::Matrix3d r = t.rotation();
  if ((r - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() < 1e-9) {
    out.size = b.size;
  } else {
    out.size = r.cwiseAbs() * b.size;  // axis-aligned hull of the rotated box
  }
  return out;
}

// vol(a ∩ b) / vol(smaller), extents clamped to at least min_extent.
double Overlap3d(const Box3& a, const Box3& b, double min_extent) {
  double inter = 1, va = 1, vb = 1;
  for (int k = 0; k < 3; ++k) {
    const double sa = std::max(a.size[k], min_extent), sb = std::max(b.size[k], min_extent);
    const double lo = std::max(a.center[k] - sa / 2, b.center[k] - sb / 2);
    const double hi = std::min(a.center[k] + sa / 2, b.center[k] + sb / 2);
    if (hi <= lo) return 0.0;
    inter *= hi - lo;
    va *= sa;
    vb *= sb;
  }
  return inter / std::min(va, vb);
}

double RectOverlap(const cv::Rect2d& a, const cv::Rect2d& b) {
  const double area = std::min(a.area(), b.area());
  if (area <= 0) return 0.0;
  return (a & b).area() / area;
}

// A validated detection, in the model's support frame.
struct Prepared {
  const Detection* det = nullptr;
  bool has3d = false;
  Box3 box;         // model support frame
  cv::Rect2d rect;  // image region (mask bbox or bbox)
  int group = -1;
  // Where a segment's points end (segment_base_quantile of their heights,
  // model frame; NaN when not measured): its box may put the base elsewhere.
  double points_bottom = std::numeric_limits<double>::quiet_NaN();
};

double MaskOverlap(const Prepared& a, const Prepared& b) {
  const cv::Mat& ma = a.det->mask;
  const cv::Mat& mb = b.det->mask;
  if (ma.empty() || mb.empty()) return RectOverlap(a.rect, b.rect);
  const cv::Rect inter = cv::Rect(a.rect) & cv::Rect(b.rect);
  if (inter.empty()) return 0.0;
  int both = 0;
  for (int v = inter.y; v < inter.y + inter.height; ++v) {
    const uint8_t* pa = ma.ptr<uint8_t>(v);
    const uint8_t* pb = mb.ptr<uint8_t>(v);
    for (int u = inter.x; u < inter.x + inter.width; ++u) both += (pa[u] && pb[u]);
  }
  const int na = cv::countNonZero(ma), nb = cv::countNonZero(mb);
  const int smaller = std::min(na, nb);
  return smaller > 0 ? static_cast<double>(both) / smaller : 0.0;
}

// The axis-aligned box holding both boxes (without a footprint rectangle:
// regions' boxes have none).
Box3 BoxHull(const Box3& a, const Box3& b) {
  const Eigen::Vector3d lo = a.min().cwiseMin(b.min()), hi = a.max().cwiseMax(b.max());
  Box3 out;
  out.center = (lo + hi) / 2;
  out.size = hi - lo;
  return out;
}

// True when segmentation regions a and b look like two pieces of one object
// cut apart by something nearer (WorldModelConfig::join_occluded_pieces,
// pieces_under_occluder). `seg_of`: the segmentation detection of each pixel
// (CV_32SC1, -1 none; may be empty), `dets` what it indexes.
bool OccludedPieces(const Prepared& a, const Prepared& b, const Frame& frame,
                    const cv::Mat& seg_of, const std::vector<Prepared>& dets,
                    const WorldModelConfig& config) {
  const double tol = config.piece_height_tol;
  if (!a.has3d || !b.has3d || a.det->mask.empty() || b.det->mask.empty()) return false;
  if (std::abs(a.box.bottom() - b.box.bottom()) > tol || std::abs(a.box.top() - b.box.top()) > tol)
    return false;
  // Near faces at one distance; else (a yawed object) only when what lies
  // between them rests on them (below).
  const bool aligned = std::abs(a.box.min().y() - b.box.min().y()) <= tol;
  if (!aligned && (!config.pieces_under_occluder || seg_of.empty())) return false;
  if (!(a.box.min().y() < b.box.max().y() && b.box.min().y() < a.box.max().y())) return false;
  // Left and right piece in the image; their rows in common.
  const bool a_left = a.rect.x + a.rect.width / 2 < b.rect.x + b.rect.width / 2;
  const Prepared& l = a_left ? a : b;
  const Prepared& r = a_left ? b : a;
  const cv::Rect lr(l.rect), rr(r.rect);
  const int v0 = std::max(lr.y, rr.y), v1 = std::min(lr.y + lr.height, rr.y + rr.height);
  if (v1 - v0 < 3) return false;
  const int stride = std::max(1, config.depth_box_stride);
  long gap = 0, with_depth = 0, nearer = 0;
  int rows = 0;
  std::map<int, long> between;  // segmentation detection -> nearer gap pixels
  for (int v = v0; v < v1; v += stride) {
    const uint8_t* ml = l.det->mask.ptr<uint8_t>(v);
    const uint8_t* mr = r.det->mask.ptr<uint8_t>(v);
    int ul = -1, ur = -1;
    for (int u = lr.x + lr.width - 1; u >= lr.x; --u) {
      if (ml[u]) {
        ul = u;
        break;
      }
    }
    for (int u = rr.x; u < rr.x + rr.width; ++u) {
      if (mr[u]) {
        ur = u;
        break;
      }
    }
    if (ul < 0 || ur < 0) continue;
    if (ur - ul < 2) return false;  // touching in the image: not cut apart
    const double dl = DepthAt(frame.depth, ul, v), dr = DepthAt(frame.depth, ur, v);
    if (!std::isfinite(dl) || !std::isfinite(dr)) continue;
    const double limit = std::min(dl, dr) - config.occluder_margin;
    ++rows;
    for (int u = ul + 1; u < ur; ++u) {
      ++gap;
      const double d = DepthAt(frame.depth, u, v);
      if (!std::isfinite(d)) continue;
      ++with_depth;
      if (d < limit) {
        ++nearer;
        if (!aligned) ++between[seg_of.at<int32_t>(v, u)];
      }
    }
  }
  // Pixels without depth (a structured-light sensor's shadow beside the
  // nearer object) count neither way; most of the gap must have depth.
  if (!(rows >= 3 && with_depth > 0 && 2 * with_depth >= gap &&
        nearer >= config.piece_occluded_fraction * with_depth)) {
    return false;
  }
  if (aligned) return true;
  // The occluder: the segment holding most of the gap. It rests on the
  // pieces (its base at their top, or above it by less than
  // resting_gap_fraction of its height over it, its base hidden), and its
  // footprint lies over theirs.
  int c = -1;
  long most = 0;
  for (const auto& [l, count] : between) {
    if (l >= 0 && count > most) most = count, c = l;
  }
  if (c < 0 || 2 * most < nearer) return false;
  const Prepared& o = dets[static_cast<size_t>(c)];
  if (!o.has3d) return false;
  const double top = std::max(a.box.top(), b.box.top());
  const double rise = o.box.bottom() - top;
  if (rise < -config.relations.tol_z ||
      rise > config.resting_gap_fraction * (o.box.top() - top) + config.relations.tol_z) {
    return false;
  }
  const Eigen::Vector2d ov = FootprintOverlap(o.box, BoxHull(a.box, b.box));
  return ov.x() > config.relations.tol_xy && ov.y() > config.relations.tol_xy;
}

// What the image shows where two segmentation regions meet
// (WorldModelConfig::convex_face_angle_deg, contained_face_fraction): the
// crossings of their shared boundary along image rows and columns, and for
// those without a depth step the signed bend of the surface across it.
struct FaceBoundary {
  int crossings = 0;         // with depth on both sides
  int continuous = 0;        // ... whose depth step is at most face_step
  double length = 0;         // m: the continuous crossings' pixel sizes summed
  std::vector<double> bend;  // degrees, > 0 convex (the edge bulges toward the camera)
};

// The boundaries between every two segmentation detections that meet in the
// image, keyed (a, b) with a < b (indices into `dets`). `seg_of`: CV_32SC1,
// the segmentation detection of each pixel (-1: none).
std::map<std::pair<int, int>, FaceBoundary> FaceBoundaries(const cv::Mat& seg_of,
                                                           const cv::Rect& roi,
                                                           const Frame& frame,
                                                           const WorldModelConfig& config) {
  constexpr int kMaxGap = 2;  // px without depth between the two sides (mixed edge pixels)
  constexpr double kRad = 3.14159265358979323846 / 180;
  std::map<std::pair<int, int>, FaceBoundary> out;
  const Intrinsics& K = frame.intrinsics;
  // The ROI's depth in metres, NaN where there is none (one pass, so the
  // scans below read plain floats).
  cv::Mat depth;
  if (frame.depth.type() == CV_16UC1) {
    frame.depth(roi).convertTo(depth, CV_32FC1, 0.001);  // mm
  } else {
    frame.depth(roi).copyTo(depth);
  }
  constexpr float kNone = std::numeric_limits<float>::quiet_NaN();
  for (int v = 0; v < roi.height; ++v) {
    float* row = depth.ptr<float>(v);
    for (int u = 0; u < roi.width; ++u) {
      if (!(row[u] > 0 && std::isfinite(row[u]))) row[u] = kNone;
    }
  }
  const cv::Mat labels = seg_of(roi);
  auto point = [&](int u, int v, double z) { return K.Unproject(roi.x + u, roi.y + v, z); };
  // One line of pixels of the ROI: (u0, v0) + i * (du, dv), i < len.
  auto scan = [&](int u0, int v0, int du, int dv, int len) {
    int last_l = -1, last_i = -1;
    double last_z = 0;
    auto at = [&](int i, int* l, double* z) {
      const int u = u0 + du * i, v = v0 + dv * i;
      *l = labels.at<int32_t>(v, u);
      *z = depth.at<float>(v, u);
    };
    for (int i = 0; i < len; ++i) {
      int l;
      double z;
      at(i, &l, &z);
      if (!std::isfinite(z)) continue;
      if (l < 0) {
        last_l = -1;
        continue;
      }
      if (last_l >= 0 && l != last_l && i - last_i <= 1 + kMaxGap) {
        const int a = last_l, b = l;
        FaceBoundary& fb = out[{std::min(a, b), std::max(a, b)}];
        ++fb.crossings;
        if (std::abs(z - last_z) <= config.face_step) {
          ++fb.continuous;
          fb.length += z / K.fx;
          // The arms: face_arm into each side, measured in pixels at the
          // edge's depth; the bend is the angle between them at the edge.
          const int k = std::max(2, static_cast<int>(std::lround(config.face_arm * K.fx / z)));
          const int ia = last_i - k, ib = i + k;
          if (ia >= 0 && ib < len) {
            int la, lb;
            double za, zb;
            at(ia, &la, &za);
            at(ib, &lb, &zb);
            if (la == a && lb == b && std::isfinite(za) && std::isfinite(zb)) {
              const Eigen::Vector3d P = point(u0 + du * last_i, v0 + dv * last_i, last_z);
              const Eigen::Vector3d Q = point(u0 + du * i, v0 + dv * i, z);
              const Eigen::Vector3d M = (P + Q) / 2;
              const Eigen::Vector3d A = point(u0 + du * ia, v0 + dv * ia, za) - M;
              const Eigen::Vector3d B = point(u0 + du * ib, v0 + dv * ib, zb) - M;
              if (A.norm() > kEps && B.norm() > kEps) {
                const double c = std::clamp(A.dot(B) / (A.norm() * B.norm()), -1.0, 1.0);
                const double bend = 180.0 - std::acos(c) / kRad;
                // Convex when the chord between the arms' ends lies farther
                // from the camera than the edge.
                const double bulge = ((A + B) / 2).dot(M.normalized());
                fb.bend.push_back(bulge >= 0 ? bend : -bend);
              }
            }
          }
        }
      }
      last_l = l, last_i = i, last_z = z;
    }
  };
  for (int v = 0; v < roi.height; ++v) scan(0, v, 1, 0, roi.width);
  for (int u = 0; u < roi.width; ++u) scan(u, 0, 0, 1, roi.height);
  return out;
}

double Median(std::vector<double> v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  const size_t m = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<long>(m), v.end());
  return v[m];
}

struct UnionFind {
  std::vector<int> parent;
  explicit UnionFind(int n) : parent(n) { std::iota(parent.begin(), parent.end(), 0); }
  int Find(int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  }
  void Join(int a, int b) {
    a = Find(a), b = Find(b);
    if (a != b) parent[std::max(a, b)] = std::min(a, b);
  }
};

// The segmentation detection (index into `dets`, with a mask and a 3D box)
// of each pixel, -1 none (CV_32SC1 of the depth's size); `roi` gets the
// bounding rectangle of them all.
cv::Mat SegmentLabels(const std::vector<Prepared>& dets, const Frame& frame, cv::Rect* roi) {
  const cv::Rect image(0, 0, frame.depth.cols, frame.depth.rows);
  *roi = cv::Rect();
  if (std::none_of(dets.begin(), dets.end(), [](const Prepared& p) {
        return p.det->source == DetectionSource::kSegmentation && !p.det->mask.empty();
      })) {
    return cv::Mat();
  }
  cv::Mat seg_of(frame.depth.size(), CV_32SC1, cv::Scalar(-1));
  for (size_t i = 0; i < dets.size(); ++i) {
    const Prepared& p = dets[i];
    if (p.det->source != DetectionSource::kSegmentation || p.det->mask.empty() || !p.has3d)
      continue;
    const cv::Rect r = cv::Rect(p.rect) & image;
    if (r.empty()) continue;
    seg_of(r).setTo(cv::Scalar(static_cast<int>(i)), p.det->mask(r));
    *roi = roi->empty() ? r : (*roi | r);
  }
  return seg_of;
}

// Segmentation regions that are faces of one object cut apart by the
// segmenter (WorldModelConfig::convex_face_angle_deg,
// contained_face_fraction) are joined in `uf`. Needs masks and depth.
void JoinFaces(const std::vector<Prepared>& dets, const cv::Mat& seg_of, const cv::Rect& roi,
               const Frame& frame, const WorldModelConfig& config, UnionFind* uf) {
  if (roi.empty()) return;
  const double me = config.assoc_min_extent;
  auto volume = [me](const Box3& b) {
    return std::max(b.size.x(), me) * std::max(b.size.y(), me) * std::max(b.size.z(), me);
  };
  for (const auto& [key, fb] : FaceBoundaries(seg_of, roi, frame, config)) {
    if (fb.length < config.face_min_length || 2 * fb.continuous < fb.crossings ||
        fb.bend.empty()) {
      continue;
    }
    const double bend = Median(fb.bend);
    const Box3& a = dets[static_cast<size_t>(key.first)].box;
    const Box3& b = dets[static_cast<size_t>(key.second)].box;
    bool join = config.convex_face_angle_deg > 0 && bend >= config.convex_face_angle_deg;
    if (!join && config.contained_face_fraction > 0 &&
        std::abs(bend) <= config.smooth_face_angle_deg) {
      const bool a_small = volume(a) < volume(b);
      const Box3& small = a_small ? a : b;
      const Box3& big = a_small ? b : a;
      const double tol = config.piece_height_tol;
      // Inside the larger one's box (grown by face_step: a face lies on its
      // boundary), or level with its top (a piece of the top face, the rest
      // of which the larger one holds).
      Box3 grown = big;
      grown.size += Eigen::Vector3d::Constant(2 * config.face_step);
      join = small.bottom() >= big.bottom() - tol && small.top() <= big.top() + tol &&
             (Overlap3d(small, grown, me) >= config.contained_face_fraction ||
              small.bottom() >= big.top() - tol);
    }
    if (join) uf->Join(key.first, key.second);
  }
}

// Hysteresis quantisation of one coordinate.
double Hysteresis(double value, double reported, bool first, double quantum, double hysteresis) {
  if (first || std::abs(value - reported) >= hysteresis) return Quantize(value, quantum);
  return reported;
}

// Robust box of the depth points under a detection's mask (or image box),
// in the model frame. False when too few points.
// With `second_T_camera` and `second`, the same points are also measured in
// a second frame (one pass over the mask serves both boxes).
bool BoxFromDepth(const Detection& d, const cv::Rect& rect, const Frame& frame,
                  const Eigen::Isometry3d& model_T_camera, const WorldModelConfig& config,
                  Box3* out, const Eigen::Isometry3d* second_T_camera = nullptr,
                  Box3* second = nullptr) {
  if (frame.depth.empty() || rect.empty()) return false;
  const int stride = std::max(1, config.depth_box_stride);
  std::vector<Eigen::Vector3d> cam;
  std::vector<double> zs;
  // Per row, the masked pixels and their depth (NaN where the sensor gave
  // none): an object's silhouette rim is seen at a grazing angle and often
  // has no depth (the renderer and real sensors drop it), which would shrink
  // the measured width by the rim. With a mask, a masked pixel without depth
  // takes the depth of the nearest masked pixel with depth in its row (the
  // mask says the object is there; the rim lies at about the depth next to
  // it), if that pixel is the next one in the same run of mask pixels. Without a mask the image box also holds background: no filling.
  std::vector<std::pair<int, double>> row;
  std::vector<size_t> next_valid;
  for (int v = rect.y; v < rect.y + rect.height; v += stride) {
    row.clear();
    for (int u = rect.x; u < rect.x + rect.width; u += stride) {
      if (!d.mask.empty() && !d.mask.at<uint8_t>(v, u)) continue;
      row.emplace_back(u, DepthAt(frame.depth, u, v));
    }
    // Nearest pixel with depth on each side (two linear passes).
    const bool fill = !d.mask.empty();
    const size_t m = row.size(), none = m;
    next_valid.assign(m, none);
    for (size_t i = m, last = none; i-- > 0;) {
      if (std::isfinite(row[i].second)) last = i;
      next_valid[i] = last;
    }
    for (size_t i = 0, prev = none; i < m; ++i) {
      double z = row[i].second;
      if (std::isfinite(z)) {
        prev = i;
      } else if (fill) {
        // Only from the same run of mask pixels, a few pixels away: across
        // a gap (something nearer occludes the object there) or farther on,
        // the depth is another surface's.
        auto usable = [&](size_t j) {
          constexpr int kMaxFillSteps = 1;
          if (j == none) return false;
          const size_t a = std::min(i, j), b = std::max(i, j);
          return b - a <= kMaxFillSteps &&
                 row[b].first - row[a].first == static_cast<int>(b - a) * stride;
        };
        const size_t r = next_valid[i];
        size_t best = none;
        if (usable(prev)) best = prev;
        if (usable(r) && (best == none || r - i < i - prev)) best = r;
        if (best != none) z = row[best].second;
      }
      if (!std::isfinite(z)) continue;
      cam.push_back(frame.intrinsics.Unproject(row[i].first, v, z));
      zs.push_back(z);
    }
  }
  if (cam.size() < 10) return false;
  // Without a mask the image box also shows what lies behind the object:
  // keep the points near the median depth.
  if (d.mask.empty()) {
    std::vector<double> sorted = zs;
    std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
    const double median = sorted[sorted.size() / 2];
    size_t w = 0;
    for (size_t i = 0; i < cam.size(); ++i) {
      if (std::abs(zs[i] - median) <= 0.15) cam[w++] = cam[i];
    }
    cam.resize(w);
  }
  if (cam.size() < 10) return false;
  const double q = config.depth_box_quantile;
  std::array<std::vector<double>, 3> axes;
  auto measure = [&](const Eigen::Isometry3d& t, Box3* box) {
    for (auto& a : axes) a.clear();
    for (const Eigen::Vector3d& c : cam) {
      const Eigen::Vector3d p = t * c;
      for (int k = 0; k < 3; ++k) axes[k].push_back(p[k]);
    }
    for (int k = 0; k < 3; ++k) {
      auto& a = axes[k];
      // The two order statistics (what a full sort would put there).
      const size_t i_lo = static_cast<size_t>(q * (a.size() - 1));
      const size_t i_hi = static_cast<size_t>((1 - q) * (a.size() - 1));
      std::nth_element(a.begin(), a.begin() + static_cast<long>(i_lo), a.end());
      const double lo = a[i_lo];
      std::nth_element(a.begin(), a.begin() + static_cast<long>(i_hi), a.end());
      const double hi = a[i_hi];
      box->center[k] = (lo + hi) / 2;
      box->size[k] = hi - lo;
    }
  };
  measure(model_T_camera, out);
  if (second_T_camera && second) measure(*second_T_camera, second);
  return true;
}

// Whether a footprint fit (FitSegmentGeometry, the segment's support frame)
// fits the segment's measured box: a round fit's diameter within `tol` of
// the box's extent in x and in y. One that is not (a can lying on its side
// taken for an upright one, a circle enclosing rim noise) is not the
// object's footprint. A rectangle's fit is kept: its top face is seen whole
// from above, while the box may hold more (front faces, a base the
// segmenter completed).
bool FitMatchesBox(const GeometryFit& fit, const Box3& box, double tol) {
  if (fit.shape == "prism") return true;
  return std::abs(fit.size.x() - box.size.x()) <= tol &&
         std::abs(fit.size.y() - box.size.y()) <= tol;
}

// What the image shows just below a region's lower edge (its lowest pixel
// with depth in each image column): another region, the table, or the
// image border (WorldModelConfig::base_occlusion_step).
struct LowerEdge {
  int columns = 0;  // columns with a lowest pixel with depth
  int hidden = 0;   // ... below which a nearer region or the image border hides the rest
  int seen = 0;     // ... below which the table (or the background) is seen
  // Region directly below -> (columns, columns where it is nearer by more
  // than the step: the region's lower part continues behind it).
  std::map<int, std::pair<int, int>> below;
};

// `region_of`: CV_32SC1, the region index of each pixel (-1: none).
std::vector<LowerEdge> LowerEdges(const cv::Mat& region_of, const std::vector<cv::Rect>& rects,
                                  const Frame& frame, double step) {
  constexpr int kLookBelow = 4;  // px: pixels without depth between the two are skipped
  std::vector<LowerEdge> out(rects.size());
  const int H = region_of.rows;
  for (size_t r = 0; r < rects.size(); ++r) {
    const cv::Rect& rect = rects[r];
    LowerEdge& e = out[r];
    for (int u = rect.x; u < rect.x + rect.width; ++u) {
      int v = rect.y + rect.height - 1;
      double za = std::numeric_limits<double>::quiet_NaN();
      for (; v >= rect.y; --v) {
        if (region_of.at<int32_t>(v, u) != static_cast<int32_t>(r)) continue;
        za = DepthAt(frame.depth, u, v);
        if (std::isfinite(za)) break;
      }
      if (!std::isfinite(za)) continue;
      ++e.columns;
      for (int k = 1;; ++k) {
        const int vv = v + k;
        if (vv >= H) {
          // Cut by the image border: reached through pixels without depth
          // only, however many (a sensor's bottom rows often have none).
          ++e.hidden;
          break;
        }
        const int l = region_of.at<int32_t>(vv, u);
        const double z = DepthAt(frame.depth, u, vv);
        if (l == static_cast<int>(r) || !std::isfinite(z)) continue;
        if (k > kLookBelow) break;  // nothing said of what lies that far below
        if (l < 0) {  // the table or the background: the edge is seen
          ++e.seen;
          break;
        }
        auto& b = e.below[l];
        ++b.first;
        if (za - z > step) ++b.second, ++e.hidden;
        break;
      }
    }
  }
  return out;
}

}  // namespace

// ---------------------------------------------------------------- VoteList

void VoteList::Add(const std::string& value, double weight) {
  for (Entry& e : entries_) {
    if (e.value == value) {
      e.weight += weight;
      ++e.count;
      return;
    }
  }
  entries_.push_back(Entry{value, weight, 1});
}

void VoteList::Merge(const VoteList& other) {
  for (const Entry& o : other.entries_) {
    auto it = std::find_if(entries_.begin(), entries_.end(),
                           [&](const Entry& e) { return e.value == o.value; });
    if (it == entries_.end()) {
      entries_.push_back(o);
    } else {
      it->weight += o.weight;
      it->count += o.count;
    }
  }
}

const std::string& VoteList::Best() const {
  static const std::string kEmpty;
  const Entry* best = nullptr;
  for (const Entry& e : entries_) {
    if (!best || e.weight > best->weight + kEps ||
        (std::abs(e.weight - best->weight) <= kEps && e.count > best->count)) {
      best = &e;
    }
  }
  return best ? best->value : kEmpty;
}

bool SourceMask::Has(DetectionSource s) const {
  switch (s) {
    case DetectionSource::kLinemod:
      return linemod;
    case DetectionSource::kLinemodHs:
      return linemod_hs;
    case DetectionSource::kSegmentation:
      return segmentation;
  }
  return false;
}

bool TrackedObject::known() const {
  const std::string& t = types.Best();
  return !t.empty() && t != "unknown";
}

std::string IdStem(const std::string& type) {
  std::string s;
  for (unsigned char c : type) {
    if (std::isalnum(c)) {
      s += static_cast<char>(std::tolower(c));
    } else if (!s.empty() && s.back() != '_') {
      s += '_';
    }
  }
  while (!s.empty() && s.back() == '_') s.pop_back();
  if (!s.empty() && !std::isalpha(static_cast<unsigned char>(s[0]))) s = "o_" + s;
  return s;
}

// ---------------------------------------------------------------- Config

double WorldModelConfig::weight(DetectionSource s) const {
  switch (s) {
    case DetectionSource::kLinemod:
      return weight_linemod;
    case DetectionSource::kLinemodHs:
      return weight_linemod_hs;
    case DetectionSource::kSegmentation:
      return weight_segmentation;
  }
  return 0;
}

Status WorldModelConfig::Validate() const {
  auto bad = [](const char* what) {
    return Status::InvalidArgument(std::string("world model config: ") + what);
  };
  auto nonneg = [](double v) { return std::isfinite(v) && v >= 0; };
  auto pos = [](double v) { return std::isfinite(v) && v > 0; };
  if (!nonneg(weight_linemod) || !nonneg(weight_linemod_hs) || !nonneg(weight_segmentation)) {
    return bad("source weights must be finite and >= 0");
  }
  if (!pos(miss_penalty)) return bad("miss_penalty must be finite and > 0");
  if (!(belief_threshold > 0 && std::isfinite(belief_threshold))) {
    return bad("belief_threshold must be finite and > 0");
  }
  if (!(assoc_min_overlap > 0 && assoc_min_overlap <= 1))
    return bad("assoc_min_overlap must be in (0, 1]");
  if (!(assoc_min_overlap_2d > 0 && assoc_min_overlap_2d <= 1)) {
    return bad("assoc_min_overlap_2d must be in (0, 1]");
  }
  if (!pos(assoc_min_extent)) return bad("assoc_min_extent must be finite and > 0");
  if (!(merge_overlap >= 0 && merge_overlap <= 1)) return bad("merge_overlap must be in [0, 1]");
  if (!(smoothing_alpha_min > 0 && smoothing_alpha_min <= 1)) {
    return bad("smoothing_alpha_min must be in (0, 1]");
  }
  if (!pos(position_quantum) || !pos(size_quantum) || !pos(world_position_quantum) ||
      !pos(confidence_quantum)) {
    return bad("quanta must be finite and > 0");
  }
  if (!nonneg(position_hysteresis) || !nonneg(size_hysteresis)) {
    return bad("hysteresis must be finite and >= 0");
  }
  if (!(depth_box_quantile >= 0 && depth_box_quantile < 0.5)) {
    return bad("depth_box_quantile must be in [0, 0.5)");
  }
  if (depth_box_stride < 1) return bad("depth_box_stride must be >= 1");
  if (!nonneg(rebox_min_angle_rad)) return bad("rebox_min_angle_rad must be finite and >= 0");
  if (!(resting_gap_fraction >= 0 && resting_gap_fraction <= 1)) {
    return bad("resting_gap_fraction must be in [0, 1]");
  }
  if (!pos(base_occlusion_step)) return bad("base_occlusion_step must be finite and > 0");
  if (!pos(footprint_fit_tol)) return bad("footprint_fit_tol must be finite and > 0");
  if (!(oriented_min_fill >= 0 && oriented_min_fill <= 1))
    return bad("oriented_min_fill must be in [0, 1]");
  if (!(oriented_face_yaw_deg >= 0 && oriented_face_yaw_deg <= 45))
    return bad("oriented_face_yaw_deg must be in [0, 45]");
  if (!pos(yaw_quantum) || !nonneg(yaw_hysteresis))
    return bad("yaw_quantum must be finite and > 0, yaw_hysteresis finite and >= 0");
  for (double f : {behind_fraction, hidden_base_fraction, contact_fraction}) {
    if (!(f > 0 && f <= 1)) {
      return bad("behind_fraction, hidden_base_fraction and contact_fraction must be in (0, 1]");
    }
  }
  if (!nonneg(surface_patch_height)) return bad("surface_patch_height must be finite and >= 0");
  if (!(base_seen_fraction >= 0 && base_seen_fraction <= 1)) {
    return bad("base_seen_fraction must be in [0, 1]");
  }
  if (!(merged_view_containment >= 0 && merged_view_containment <= 1)) {
    return bad("merged_view_containment must be in [0, 1]");
  }
  if (!(segment_base_quantile >= 0 && segment_base_quantile < 0.5)) {
    return bad("segment_base_quantile must be in [0, 0.5)");
  }
  if (!nonneg(piece_height_tol) || !nonneg(occluder_margin)) {
    return bad("piece_height_tol and occluder_margin must be finite and >= 0");
  }
  if (!(piece_occluded_fraction > 0 && piece_occluded_fraction <= 1)) {
    return bad("piece_occluded_fraction must be in (0, 1]");
  }
  if (!(convex_face_angle_deg >= 0 && convex_face_angle_deg <= 180) ||
      !(smooth_face_angle_deg >= 0 && smooth_face_angle_deg <= 180)) {
    return bad("convex_face_angle_deg and smooth_face_angle_deg must be in [0, 180]");
  }
  if (!(contained_face_fraction >= 0 && contained_face_fraction <= 1)) {
    return bad("contained_face_fraction must be in [0, 1]");
  }
  if (!pos(face_step) || !pos(face_arm) || !nonneg(face_min_length)) {
    return bad("face_step and face_arm must be finite and > 0, face_min_length >= 0");
  }
  if (Status s = fov.Validate(); !s.ok()) return s;
  if (Status s = relations.Validate(); !s.ok()) return s;
  return Status::Ok();
}

// ---------------------------------------------------------------- WorldModel

Result<WorldModel> WorldModel::Create(const Config& config) {
  if (Status s = config.Validate(); !s.ok()) return s;
  return WorldModel(config);
}

std::vector<const TrackedObject*> WorldModel::Believed() const {
  std::vector<const TrackedObject*> out;
  for (const TrackedObject& o : objects_) {
    if (o.believed) out.push_back(&o);
  }
  return out;
}

const TrackedObject* WorldModel::Find(const std::string& id) const {
  for (const TrackedObject& o : objects_) {
    if (!id.empty() && o.id == id) return &o;
  }
  return nullptr;
}

Relations WorldModel::ComputeBelievedRelations() const {
  std::vector<Box3> boxes;
  for (const TrackedObject* o : Believed()) boxes.push_back(o->reported_box);
  return ComputeRelations(boxes, config_.relations);
}

void WorldModel::AssignId(TrackedObject* o) {
  std::string stem = o->known() ? IdStem(o->type()) : "";
  if (stem.empty()) stem = "unknown";
  o->id = fmt::format("{}_{}", stem, ++id_counters_[stem]);
}

void WorldModel::ReportGeometry(TrackedObject* o) const {
  const bool first = !o->geometry_reported;
  o->geometry_reported = true;
  for (int k = 0; k < 3; ++k) {
    o->reported_box.center[k] = Hysteresis(o->box.center[k], o->reported_box.center[k], first,
                                           config_.position_quantum, config_.position_hysteresis);
    o->reported_box.size[k] = Hysteresis(o->box.size[k], o->reported_box.size[k], first,
                                         config_.size_quantum, config_.size_hysteresis);
  }
  // The rectangle has to explain the box: its axis-aligned hull reaches
  // every side of the box's xy within twice tol_xy (else it was seen from
  // part of the object, a front strip, and the box knows more).
  bool explains = false;
  if (o->box.oriented) {
    const OrientedRect& t = *o->box.oriented;
    const double c = std::abs(std::cos(t.yaw_rad)), sn = std::abs(std::sin(t.yaw_rad));
    const Eigen::Vector2d half =
        Eigen::Vector2d(c * t.size.x() + sn * t.size.y(), sn * t.size.x() + c * t.size.y()) / 2;
    const double slack = 2 * config_.relations.tol_xy;
    explains = (t.center - half - o->box.min().head<2>()).maxCoeff() <= slack &&
               (o->box.max().head<2>() - t.center - half).maxCoeff() <= slack;
  }
  if (!explains) {
    o->reported_box.oriented.reset();
  } else {
    const OrientedRect& t = *o->box.oriented;
    const bool first_or = !o->reported_box.oriented;
    OrientedRect& r = first_or ? o->reported_box.oriented.emplace() : *o->reported_box.oriented;
    for (int k = 0; k < 2; ++k) {
      r.center[k] = Hysteresis(t.center[k], r.center[k], first_or, config_.position_quantum,
                               config_.position_hysteresis);
      r.size[k] =
          Hysteresis(t.size[k], r.size[k], first_or, config_.size_quantum, config_.size_hysteresis);
    }
    if (first_or || std::abs(std::remainder(t.yaw_rad - r.yaw_rad, M_PI)) >= config_.yaw_hysteresis)
      r.yaw_rad = Quantize(t.yaw_rad, config_.yaw_quantum);
  }
  if (o->has_footprint) {
    const bool first_fp = o->reported_footprint.isZero();
    for (int k = 0; k < 2; ++k) {
      o->reported_footprint[k] = Hysteresis(o->footprint[k], o->reported_footprint[k], first_fp,
                                            config_.size_quantum, config_.size_hysteresis);
    }
  }
}

void WorldModel::MergeDuplicates() {
  if (config_.merge_overlap <= 0 || objects_.size() < 2) return;
  const double me = config_.assoc_min_extent;
  const size_t n = objects_.size();
  std::vector<size_t> order(n);
  std::iota(order.begin(), order.end(), 0);
  auto lo = [&](size_t i) {
    return objects_[i].box.center.x() - std::max(objects_[i].box.size.x(), me) / 2;
  };
  auto hi = [&](size_t i) {
    return objects_[i].box.center.x() + std::max(objects_[i].box.size.x(), me) / 2;
  };
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return lo(a) < lo(b); });
  std::vector<std::pair<size_t, size_t>> pairs;  // (older, younger) by index = creation order
  for (size_t a = 0; a < n; ++a) {
    for (size_t b = a + 1; b < n && lo(order[b]) < hi(order[a]); ++b) {
      if (Overlap3d(objects_[order[a]].box, objects_[order[b]].box, me) >= config_.merge_overlap) {
        pairs.emplace_back(std::min(order[a], order[b]), std::max(order[a], order[b]));
      }
    }
  }
  if (pairs.empty()) return;
  std::sort(pairs.begin(), pairs.end());
  std::vector<char> removed(n, 0);
  for (auto [i, j] : pairs) {
    if (removed[i] || removed[j]) continue;
    TrackedObject& a = objects_[i];
    TrackedObject& b = objects_[j];
    // Both seen this step, as two regions: two objects, however their
    // axis-aligned boxes overlap.
    if (a.seen && b.seen && !config_.join_overlapping_segments) continue;
    // Keep the older object unless only the younger already has an id.
    if (a.id.empty() && !b.id.empty()) std::swap(a, b);
    const double wa = a.observations, wb = b.observations;
    if (wa + wb > 0) {
      a.box.center = (a.box.center * wa + b.box.center * wb) / (wa + wb);
      a.box.size = (a.box.size * wa + b.box.size * wb) / (wa + wb);
    }
    if (!a.box.oriented && b.box.oriented) {
      a.box.oriented = b.box.oriented;
      a.oriented_observations = b.oriented_observations;
    }
    a.confidence = std::max(a.confidence, b.confidence);
    a.believed = a.believed || b.believed;
    a.seen = a.seen || b.seen;
    a.in_view = a.in_view || b.in_view;
    a.observations += b.observations;
    a.first_step = std::min(a.first_step, b.first_step);
    a.last_seen_step = std::max(a.last_seen_step, b.last_seen_step);
    a.types.Merge(b.types);
    a.shapes.Merge(b.shapes);
    a.colors.Merge(b.colors);
    a.materials.Merge(b.materials);
    removed[j] = 1;
    ++stats_.merged;
  }
  size_t w = 0;
  for (size_t i = 0; i < n; ++i) {
    if (!removed[i]) {
      if (w != i) objects_[w] = std::move(objects_[i]);
      ++w;
    }
  }
  objects_.resize(w);
}

Status WorldModel::Update(const WorldModelInput& in) {
  // ---- validate everything before changing anything
  if (!in.frame) return Status::InvalidArgument("world model: step has no frame");
  const Frame& frame = *in.frame;
  const Intrinsics& K = frame.intrinsics;
  if (!(K.fx > 0 && K.fy > 0 && std::isfinite(K.fx) && std::isfinite(K.fy) && std::isfinite(K.cx) &&
        std::isfinite(K.cy) && K.width > 0 && K.height > 0)) {
    return Status::InvalidArgument("world model: invalid intrinsics in frame '" + frame.name + "'");
  }
  if (!frame.depth.empty() &&
      (frame.depth.cols != K.width || frame.depth.rows != K.height ||
       (frame.depth.type() != CV_32FC1 && frame.depth.type() != CV_16UC1))) {
    return Status::InvalidArgument("world model: depth of frame '" + frame.name +
                                   "' must be CV_32FC1 or CV_16UC1 of the intrinsics' size");
  }
  if (!FiniteIsometry(frame.world_T_camera)) {
    return Status::InvalidArgument("world model: non-finite camera pose");
  }
  if (in.step <= step_) {
    return Status::InvalidArgument(
        fmt::format("world model: step {} after step {}", in.step, step_));
  }
  if (in.support && (!FiniteIsometry(in.support->support_T_camera))) {
    return Status::InvalidArgument("world model: non-finite support plane transform");
  }
  for (size_t i = 0; i < in.detections.size(); ++i) {
    const Detection& d = in.detections[i];
    if (!(d.similarity >= 0 && d.similarity <= 1)) {
      return Status::InvalidArgument(fmt::format(
          "world model: detection {} has similarity {} outside [0,1]", i, d.similarity));
    }
    if (d.has_box && (!Finite(d.box.center) || !Finite(d.box.size) || d.box.size.minCoeff() < 0)) {
      return Status::InvalidArgument(
          fmt::format("world model: detection {} has an invalid box", i));
    }
    if (!d.mask.empty() &&
        (d.mask.type() != CV_8UC1 || d.mask.cols != K.width || d.mask.rows != K.height)) {
      return Status::InvalidArgument(fmt::format(
          "world model: detection {} mask must be CV_8UC1 {}x{}", i, K.width, K.height));
    }
  }

  stats_ = WorldModelStats{};
  stats_.detections = static_cast<int>(in.detections.size());
  step_ = in.step;

  // ---- frames
  if (!has_support_frame_) {
    if (in.support)
      world_T_support_ = frame.world_T_camera * in.support->support_T_camera.inverse();
    else
      world_T_support_ = Eigen::Isometry3d::Identity();
    has_support_frame_ = in.support.has_value() || !in.detections.empty();
  }
  const Eigen::Isometry3d support_T_world = world_T_support_.inverse();
  const Eigen::Isometry3d model_T_camera = support_T_world * frame.world_T_camera;
  const Eigen::Isometry3d camera_T_model = model_T_camera.inverse();
  const Eigen::Isometry3d model_T_frame_support =
      in.support ? model_T_camera * in.support->support_T_camera.inverse()
                 : Eigen::Isometry3d::Identity();

  // ---- prepare detections
  const cv::Rect image(0, 0, K.width, K.height);
  std::vector<Prepared> dets(in.detections.size());
  // Segments present this step, (segment id, detection index): a recognizer
  // detection matched to one of them joins it by id (below), so its own box
  // is never used and is not re-measured.
  std::vector<std::pair<int, int>> segment_dets;
  for (size_t i = 0; i < in.detections.size(); ++i) {
    const Detection& d = in.detections[i];
    if (d.source == DetectionSource::kSegmentation && d.segment_id >= 0)
      segment_dets.emplace_back(d.segment_id, static_cast<int>(i));
  }
  std::sort(segment_dets.begin(), segment_dets.end());
  // The segmentation detection of the segment a recognizer detection was
  // matched to, or -1.
  auto segment_det_of = [&](const Detection& d) {
    if (d.source == DetectionSource::kSegmentation || d.segment_id < 0) return -1;
    auto it = std::lower_bound(segment_dets.begin(), segment_dets.end(), std::pair<int, int>(d.segment_id, -1));
    return it != segment_dets.end() && it->first == d.segment_id ? it->second : -1;
  };
  for (size_t i = 0; i < dets.size(); ++i) {
    Prepared& p = dets[i];
    p.det = &in.detections[i];
    cv::Rect rect;
    if (p.det->mask.empty()) {
      rect = p.det->bbox;
    } else if (const cv::Rect inside = p.det->bbox & image; inside.area() > 0) {
      // The mask lies inside the image box (segments, placed templates):
      // scan only that part of the frame-size mask.
      rect = cv::boundingRect(p.det->mask(inside)) + inside.tl();
    } else {
      rect = cv::boundingRect(p.det->mask);
    }
    rect &= image;
    p.rect = cv::Rect2d(rect);
    const bool joins_by_id = segment_det_of(*p.det) >= 0;
    if (p.det->has_box) {
      // A support frame turned about z against the model's (a moving
      // camera: the segmenter's x axis follows the camera) would inflate the
      // axis-aligned box; with a mask and depth, measure it in the model
      // frame instead.
      const Eigen::Matrix3d r = model_T_frame_support.rotation();
      const bool turned = std::abs(r(0, 1)) > std::sin(config_.rebox_min_angle_rad);
      Box3 visible;  // the same points in the frame's support frame
      if (!(turned && !joins_by_id && !p.det->mask.empty() &&
            BoxFromDepth(*p.det, rect, frame, model_T_camera, config_, &p.box,
                         in.support ? &in.support->support_T_camera : nullptr, &visible))) {
        p.box = TransformBox(p.det->box, model_T_frame_support);
      } else if (in.support) {
        // The re-measured box holds only the visible points; the detection's
        // box may know more (the segmenter puts a base on the plane, gives a
        // block the footprint hidden under the block standing on it). Keep
        // that: measure the same visible points in the frame's support
        // frame, and add what the detection's box adds to them, per side, as
        // it shows in the model frame (the hulls of both turned alike).
        {
          const Box3 known = TransformBox(p.det->box, model_T_frame_support);
          const Box3 seen = TransformBox(visible, model_T_frame_support);
          const Eigen::Vector3d lo =
              p.box.min() - (seen.min() - known.min()).cwiseMax(Eigen::Vector3d::Zero());
          const Eigen::Vector3d hi =
              p.box.max() + (known.max() - seen.max()).cwiseMax(Eigen::Vector3d::Zero());
          p.box.center = (lo + hi) / 2;
          p.box.size = hi - lo;
        }
      }
      // A segment's base as its points show it: the segmenter may have put
      // it on a surface it assumed (its cluster's base); the hidden-base
      // completion below decides from what lies under it in this step.
      if (config_.measure_segment_base && in.support && !joins_by_id &&
          p.det->source == DetectionSource::kSegmentation && !p.det->mask.empty() &&
          !frame.depth.empty()) {
        Box3 seen;
        WorldModelConfig robust = config_;
        robust.depth_box_quantile = config_.segment_base_quantile;
        const bool measured = BoxFromDepth(*p.det, rect, frame, model_T_camera, robust, &seen);
        if (measured) p.points_bottom = seen.bottom();
        if (measured && seen.bottom() > p.box.bottom() && seen.bottom() < p.box.top()) {
          const double top = p.box.top();
          p.box.center.z() = (seen.bottom() + top) / 2;
          p.box.size.z() = top - seen.bottom();
        }
      }
      p.has3d = true;
    } else {
      p.has3d = BoxFromDepth(*p.det, rect, frame, model_T_camera, config_, &p.box);
    }
  }

  // ---- group detections on one region (union-find; 3D sweep over x)
  // Segments are the measured regions: segmentation detections that
  // intersect are one region. Every other detection is ANCHORED to one
  // segment region — the segment it was matched to (segment_id), else the
  // segmentation detection it overlaps most — and joins only that one, so a
  // template whose box or mask spills over a neighbour (a cube matched on a
  // stack of two) never fuses two segments into one object. Detections that
  // overlap no segment group among themselves by overlap, as before.
  const int n = static_cast<int>(dets.size());
  UnionFind uf(n);
  {
    auto is_seg = [&](int i) { return dets[i].det->source == DetectionSource::kSegmentation; };
    std::vector<int> anchor(n, -1);
    std::vector<double> anchor_overlap(n, 0.0);
    for (int i = 0; i < n; ++i) {
      if (const int j = segment_det_of(*dets[i].det); j >= 0) {
        anchor[i] = j;
        anchor_overlap[i] = 2.0;  // beats any geometric overlap
      }
    }
    // Candidate pairs: 3D overlap (sweep over x), then 2D for detections
    // without a 3D box.
    std::vector<std::pair<int, int>> pairs;
    std::vector<double> pair_overlap;
    std::vector<int> idx3;
    for (int i = 0; i < n; ++i) {
      if (dets[i].has3d) idx3.push_back(i);
    }
    const double me = config_.assoc_min_extent;
    auto lo = [&](int i) {
      return dets[i].box.center.x() - std::max(dets[i].box.size.x(), me) / 2;
    };
    auto hi = [&](int i) {
      return dets[i].box.center.x() + std::max(dets[i].box.size.x(), me) / 2;
    };
    std::sort(idx3.begin(), idx3.end(), [&](int a, int b) { return lo(a) < lo(b); });
    for (size_t a = 0; a < idx3.size(); ++a) {
      for (size_t b = a + 1; b < idx3.size() && lo(idx3[b]) < hi(idx3[a]); ++b) {
        const double ov = Overlap3d(dets[idx3[a]].box, dets[idx3[b]].box, me);
        if (ov >= config_.assoc_min_overlap) {
          pairs.emplace_back(idx3[a], idx3[b]);
          pair_overlap.push_back(ov);
        }
      }
    }
    for (int i = 0; i < n; ++i) {
      if (dets[i].has3d) continue;
      for (int j = 0; j < n; ++j) {
        if (j == i || (!dets[j].has3d && j < i)) continue;  // each 2D-2D pair once
        const double ov = MaskOverlap(dets[i], dets[j]);
        if (ov >= config_.assoc_min_overlap_2d) {
          pairs.emplace_back(i, j);
          pair_overlap.push_back(ov);
        }
      }
    }
    // A mixed pair proposes an anchor. Segment-segment pairs join only with
    // join_overlapping_segments: the segmenter's masks are disjoint, and two
    // boxes side by side (yawed, or an L-shaped neighbour) overlap as
    // axis-aligned boxes without being one object.
    for (size_t k = 0; k < pairs.size(); ++k) {
      auto [a, b] = pairs[k];
      if (is_seg(a) && is_seg(b)) {
        if (config_.join_overlapping_segments) uf.Join(a, b);
      } else if (is_seg(a) != is_seg(b)) {
        const int other = is_seg(a) ? b : a, seg = is_seg(a) ? a : b;
        if (pair_overlap[k] > anchor_overlap[other]) {
          anchor[other] = seg;
          anchor_overlap[other] = pair_overlap[k];
        }
      }
    }
    const bool join_faces = config_.convex_face_angle_deg > 0 || config_.contained_face_fraction > 0;
    cv::Mat seg_of;
    cv::Rect seg_roi;
    if (!frame.depth.empty() && (join_faces || (config_.join_occluded_pieces &&
                                                config_.pieces_under_occluder))) {
      seg_of = SegmentLabels(dets, frame, &seg_roi);
    }
    if (config_.join_occluded_pieces && !frame.depth.empty()) {
      for (int a = 0; a < n; ++a) {
        if (!is_seg(a)) continue;
        for (int b = a + 1; b < n; ++b) {
          if (is_seg(b) && uf.Find(a) != uf.Find(b) &&
              OccludedPieces(dets[a], dets[b], frame, seg_of, dets, config_))
            uf.Join(a, b);
        }
      }
    }
    if (join_faces && !seg_of.empty()) JoinFaces(dets, seg_of, seg_roi, frame, config_, &uf);
    for (int i = 0; i < n; ++i) {
      if (anchor[i] >= 0) uf.Join(i, anchor[i]);
    }
    // Unanchored detections (no segment under them) group among themselves.
    for (auto [a, b] : pairs) {
      if (!is_seg(a) && !is_seg(b) && anchor[a] < 0 && anchor[b] < 0) uf.Join(a, b);
    }
  }
  struct Group {
    std::vector<int> members;
    bool has3d = false;
    Box3 box;
    cv::Rect2d rect;
    int object = -1;  // index into objects_
    bool merged_view = false;  // holds other tracked objects (merged_view_containment)
    // The lowest of its segments' points_bottom (NaN: none measured).
    double points_bottom = std::numeric_limits<double>::quiet_NaN();
  };
  std::vector<Group> groups;
  // Region `from` becomes part of region `into`: its detections, the union
  // of the two boxes and image rectangles; `from` is left empty.
  auto merge_group = [&](size_t from, size_t into) {
    Group& A = groups[from];
    Group& B = groups[into];
    B.members.insert(B.members.end(), A.members.begin(), A.members.end());
    B.box = BoxHull(B.box, A.box);
    B.rect = B.rect | A.rect;
    B.points_bottom = std::fmin(B.points_bottom, A.points_bottom);
    for (int i : A.members) dets[i].group = static_cast<int>(into);
    A.members.clear();
    A.has3d = false;
    A.rect = cv::Rect2d();
  };
  {
    std::vector<int> root_to_group(n, -1);
    for (int i = 0; i < n; ++i) {
      const int r = uf.Find(i);
      if (root_to_group[r] < 0) {
        root_to_group[r] = static_cast<int>(groups.size());
        groups.emplace_back();
      }
      dets[i].group = root_to_group[r];
      groups[root_to_group[r]].members.push_back(i);
    }
  }
  // A region's box: the union of its segmentation boxes (measured points;
  // the union also covers an object split into two segments), else the box of
  // its most similar detection.
  for (Group& g : groups) {
    bool have_seg = false;
    Eigen::Vector3d lo, hi;
    const Prepared* best = nullptr;
    for (int i : g.members) {
      const Prepared& p = dets[i];
      g.rect = g.rect.area() > 0 ? (g.rect | p.rect) : p.rect;
      if (!p.has3d) continue;
      if (p.det->source == DetectionSource::kSegmentation) {
        lo = have_seg ? lo.cwiseMin(p.box.min()) : p.box.min();
        hi = have_seg ? hi.cwiseMax(p.box.max()) : p.box.max();
        have_seg = true;
        g.points_bottom = std::fmin(g.points_bottom, p.points_bottom);
      }
      if (!best || p.det->similarity > best->det->similarity) best = &p;
    }
    if (have_seg) {
      g.has3d = true;
      g.box.center = (lo + hi) / 2;
      g.box.size = hi - lo;
    } else if (best) {
      g.has3d = true;
      g.box = best->box;
    }
  }
  // Surface patches: a segment with no height of its own lying level with
  // the top of a region under it is a piece of that top (a lid, a label,
  // a reflection the segmenter cut out), not an object lying on it.
  if (config_.surface_patch_height > 0 && in.support) {
    const double h = config_.surface_patch_height;
    const double tol = config_.relations.tol_xy;
    for (size_t a = 0; a < groups.size(); ++a) {
      Group& A = groups[a];
      if (!A.has3d || A.box.size.z() > h) continue;
      int into = -1;
      double best = 0;
      for (size_t b = 0; b < groups.size(); ++b) {
        const Group& B = groups[b];
        if (b == a || !B.has3d || B.members.empty() || B.box.size.z() <= h) continue;
        // A piece of B's top is smaller than B.
        if (A.box.size.x() * A.box.size.y() >= B.box.size.x() * B.box.size.y()) continue;
        if (std::abs(A.box.top() - B.box.top()) > h || A.box.bottom() < B.box.top() - h) continue;
        const Eigen::Vector2d ov = FootprintOverlap(A.box, B.box);
        if (!(ov.x() > tol && ov.y() > tol) || ov.x() * ov.y() <= best) continue;
        best = ov.x() * ov.y();
        into = static_cast<int>(b);
      }
      if (into < 0) continue;
      merge_group(a, static_cast<size_t>(into));
    }
  }
  stats_.regions = static_cast<int>(groups.size());

  // ---- hidden bases: a region rests on the highest surface under it
  // (see WorldModelConfig::complete_resting_base). rest[g] is the height
  // its base is completed down to, NaN when left as measured. Sweep over x
  // (regions sorted by min x; a support must start within the widest
  // region's width before this one's min x).
  std::vector<double> rest(groups.size(), std::numeric_limits<double>::quiet_NaN());
  // Footprints grown under what is seen standing on them (hidden tops), per
  // region: the point its footprint must reach, NaN when none.
  std::vector<Eigen::Vector2d> reach(
      groups.size(), Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN()));
  std::vector<LowerEdge> edges;
  const bool any_mask = std::any_of(dets.begin(), dets.end(), [](const Prepared& p) {
    return p.det->source == DetectionSource::kSegmentation && !p.det->mask.empty();
  });
  if (config_.complete_resting_base && in.support && !frame.depth.empty() && any_mask) {
    cv::Mat region_of(K.height, K.width, CV_32SC1, cv::Scalar(-1));
    std::vector<cv::Rect> rects(groups.size());
    for (size_t gi = 0; gi < groups.size(); ++gi) {
      for (int i : groups[gi].members) {
        const Prepared& p = dets[i];
        if (p.det->source != DetectionSource::kSegmentation || p.det->mask.empty()) continue;
        const cv::Rect r(p.rect);
        if (r.empty()) continue;
        region_of(r).setTo(cv::Scalar(static_cast<int>(gi)), p.det->mask(r));
        rects[gi] = rects[gi].empty() ? r : (rects[gi] | r);
      }
    }
    edges = LowerEdges(region_of, rects, frame, config_.base_occlusion_step);
  }
  auto behind = [&](size_t a, int b) {  // a's lower edge passes behind b
    if (edges.empty()) return false;
    auto it = edges[a].below.find(b);
    if (it == edges[a].below.end()) return false;
    const auto [cols, nearer] = it->second;
    return nearer >= 3 && nearer >= config_.behind_fraction * cols;
  };
  auto base_hidden = [&](size_t a) {
    return !edges.empty() && edges[a].columns >= 5 &&
           edges[a].hidden >= config_.hidden_base_fraction * edges[a].columns;
  };
  auto base_seen = [&](size_t a) {
    return config_.base_seen_fraction > 0 && !edges.empty() && edges[a].columns >= 5 &&
           edges[a].seen >= config_.base_seen_fraction * edges[a].columns;
  };
  // A region C sits on region H: C's lower edge meets H along a good part of
  // it without passing behind it, and C's base is at H's top.
  auto sits_on = [&](size_t c, size_t h) {
    if (edges.empty() || c == h || !groups[c].has3d || !groups[h].has3d) return false;
    auto it = edges[c].below.find(static_cast<int>(h));
    if (it == edges[c].below.end() || behind(c, static_cast<int>(h))) return false;
    const int cols = it->second.first;
    return cols >= 5 && cols >= config_.contact_fraction * edges[c].columns &&
           std::abs(groups[c].box.bottom() - groups[h].box.top()) <= config_.relations.tol_z;
  };
  // Pieces of a top seen behind what stands on it (top_piece_behind): a
  // flat region level with the top of a region H, whose lower edge passes
  // behind a region C that sits on H, lying across the view within H's
  // extent, is the rest of H's top, hidden in between by C.
  if (config_.top_piece_behind && !edges.empty()) {
    const double tol = config_.piece_height_tol;
    for (size_t p = 0; p < groups.size(); ++p) {
      Group& P = groups[p];
      if (!P.has3d || P.members.empty()) continue;
      int into = -1;
      for (const auto& [c, cb] : edges[p].below) {
        if (into >= 0) break;
        const size_t ci = static_cast<size_t>(c);
        if (!behind(p, c) || !groups[ci].has3d) continue;
        for (const auto& [h, hb] : edges[ci].below) {
          const size_t hi = static_cast<size_t>(h);
          if (hi == p || !sits_on(ci, hi)) continue;
          const Box3& H = groups[hi].box;
          const Box3& A = P.box;
          if (std::abs(A.top() - H.top()) > tol || A.bottom() < H.top() - tol) continue;
          if (A.min().x() < H.min().x() - tol || A.max().x() > H.max().x() + tol) continue;
          if (A.size.x() * A.size.y() >= H.size.x() * H.size.y()) continue;
          into = h;
          break;
        }
      }
      if (into < 0) continue;
      merge_group(p, static_cast<size_t>(into));
    }
  }
  // Hidden tops: a region B that another one, A, is seen sitting on (A's
  // lower edge meets B along a good part of it, without passing behind it,
  // and A's base is at B's top) reaches under A's footprint: what stands on
  // a box hides the back of its top.
  if (!edges.empty()) {
    for (size_t a = 0; a < groups.size(); ++a) {
      if (!groups[a].has3d) continue;
      const Box3& A = groups[a].box;
      for (const auto& [b, cb] : edges[a].below) {
        const size_t bi = static_cast<size_t>(b);
        if (!groups[bi].has3d || behind(a, b)) continue;
        if (cb.first < 5 || cb.first < config_.contact_fraction * edges[a].columns) continue;
        const Box3& B = groups[bi].box;
        if (!(B.center.z() < A.center.z() && B.top() < A.top() &&
              std::abs(A.bottom() - B.top()) <= config_.relations.tol_z)) {
          continue;
        }
        const Eigen::Vector2d ov = FootprintOverlap(A, B);
        if (!(ov.x() > 0 || ov.y() > 0)) continue;  // apart in both axes: not under A
        // B's top continues under A at least by twice relations.tol_xy past
        // the edge where A sits on it (no more is known: an overhanging top
        // stays overhanging).
        const double want = 2 * config_.relations.tol_xy;
        Eigen::Vector2d c = B.center.head<2>();
        for (int k = 0; k < 2; ++k) {
          if (ov[k] >= want) continue;
          c[k] = A.center[k] > B.center[k] ? std::min(A.min()[k] + want, A.center[k])
                                           : std::max(A.max()[k] - want, A.center[k]);
        }
        Eigen::Vector2d& r = reach[bi];
        if (!r.allFinite()) {
          r = c;
        } else {
          // The farthest point to reach (several regions on it).
          for (int k = 0; k < 2; ++k) {
            const double mid = B.center[k];
            if (std::abs(c[k] - mid) > std::abs(r[k] - mid)) r[k] = c[k];
          }
        }
      }
    }
    for (size_t b = 0; b < groups.size(); ++b) {
      if (!reach[b].allFinite()) continue;
      Box3& B = groups[b].box;
      Eigen::Vector3d lo = B.min(), hi = B.max();
      for (int k = 0; k < 2; ++k)
        lo[k] = std::min(lo[k], reach[b][k]), hi[k] = std::max(hi[k], reach[b][k]);
      B.center = (lo + hi) / 2;
      B.size = hi - lo;
    }
  }
  // The top of the region a region's lower edge is seen lying on
  // (base_on_contact): it meets that region along contact_fraction of its
  // columns (and 5) without passing behind it, that region is lower, and
  // the region's points end within relations.tol_z of that region's top
  // (its box's base may be elsewhere: a level the segmenter cut its cluster
  // at). The highest such top; NaN when none.
  auto contact_surface = [&](size_t a) {
    double best = std::numeric_limits<double>::quiet_NaN();
    if (edges.empty() || !groups[a].has3d) return best;
    const Box3& A = groups[a].box;
    const double base =
        std::isfinite(groups[a].points_bottom) ? groups[a].points_bottom : A.bottom();
    for (const auto& [h, hb] : edges[a].below) {
      const size_t hi = static_cast<size_t>(h);
      if (hi == a || !groups[hi].has3d || behind(a, h)) continue;
      if (hb.first < 5 || hb.first < config_.contact_fraction * edges[a].columns) continue;
      const Box3& H = groups[hi].box;
      if (!(H.center.z() < A.center.z() && H.top() < A.top())) continue;
      if (std::abs(base - H.top()) > config_.relations.tol_z) continue;
      best = std::fmax(best, H.top());
    }
    return best;
  };
  if (config_.complete_resting_base && in.support) {
    std::vector<int> idx;
    double max_width = 0;
    for (size_t gi = 0; gi < groups.size(); ++gi) {
      if (!groups[gi].has3d) continue;
      idx.push_back(static_cast<int>(gi));
      max_width = std::max(max_width, groups[gi].box.size.x());
    }
    std::sort(idx.begin(), idx.end(), [&](int a, int b) {
      return groups[a].box.min().x() < groups[b].box.min().x();
    });
    std::vector<double> xmin(idx.size());
    for (size_t k = 0; k < idx.size(); ++k) xmin[k] = groups[idx[k]].box.min().x();
    for (size_t k = 0; k < idx.size(); ++k) {
      const Box3& a = groups[idx[k]].box;
      const double bottom = a.bottom();
      double surface = 0;  // the support plane
      // Seen against the table along its lower edge: it rests on the table,
      // whatever regions its footprint overlaps (base_seen_fraction).
      const bool on_plane = base_seen(static_cast<size_t>(idx[k]));
      auto first = std::lower_bound(xmin.begin(), xmin.end(), a.min().x() - max_width);
      for (size_t j = static_cast<size_t>(first - xmin.begin());
           !on_plane && j < idx.size() && xmin[j] < a.max().x(); ++j) {
        if (j == k) continue;
        const Box3& b = groups[idx[j]].box;
        const Eigen::Vector2d ov = FootprintOverlap(a, b);
        // Every region under it counts, however little its footprint
        // overlaps, also one reaching above its bottom (then it rests
        // there already: gap <= 0, nothing to complete).
        // A region whose lower edge passes behind b stands behind it, its
        // base hidden by b, not on it.
        if (ov.x() > 0 && ov.y() > 0 && b.center.z() < a.center.z() &&
            !behind(static_cast<size_t>(idx[k]), idx[j])) {
          surface = std::max(surface, b.top());
        }
      }
      // Seen lying on a region along its lower edge, its points ending at
      // that region's top: it rests there, wherever its box put the base
      // (base_on_contact).
      const double contact = config_.base_on_contact && !on_plane
                                 ? contact_surface(static_cast<size_t>(idx[k]))
                                 : std::numeric_limits<double>::quiet_NaN();
      if (std::isfinite(contact)) {
        if (contact < bottom) rest[static_cast<size_t>(idx[k])] = contact;
        continue;
      }
      const double gap = bottom - surface;
      if (gap > 0 && (gap < config_.resting_gap_fraction * (a.top() - surface) ||
                      base_hidden(static_cast<size_t>(idx[k])))) {
        rest[static_cast<size_t>(idx[k])] = surface;
      }
    }
  }
  // Regions are matched to tracked objects with their bases completed, as
  // the objects' boxes are (a base measured above the table would lower the
  // overlap with the object it is a view of).
  std::vector<Box3> match_box(groups.size());
  for (size_t gi = 0; gi < groups.size(); ++gi) {
    match_box[gi] = groups[gi].box;
    const double r = rest[gi];
    if (groups[gi].has3d && std::isfinite(r) && r < match_box[gi].bottom()) {
      const double top = match_box[gi].top();
      match_box[gi].center.z() = (r + top) / 2;
      match_box[gi].size.z() = top - r;
    }
  }

  // ---- match regions to tracked objects (best overlap; sorted by min x)
  {
    const double me = config_.assoc_min_extent;
    std::vector<int> order(objects_.size());
    std::iota(order.begin(), order.end(), 0);
    std::vector<double> omin(objects_.size());
    double max_ext = me;
    for (size_t i = 0; i < objects_.size(); ++i) {
      const double sx = std::max(objects_[i].box.size.x(), me);
      omin[i] = objects_[i].box.center.x() - sx / 2;
      max_ext = std::max(max_ext, sx);
    }
    std::sort(order.begin(), order.end(), [&](int a, int b) { return omin[a] < omin[b]; });
    std::vector<double> sorted_min(order.size());
    for (size_t k = 0; k < order.size(); ++k) sorted_min[k] = omin[order[k]];
    std::vector<cv::Rect2d> projected;  // lazily, for 2D-only regions
    for (size_t gi = 0; gi < groups.size(); ++gi) {
      Group& g = groups[gi];
      const Box3& gbox = match_box[gi];
      double best = 0;
      if (g.has3d) {
        const double gx0 = gbox.center.x() - std::max(gbox.size.x(), me) / 2;
        const double gx1 = gbox.center.x() + std::max(gbox.size.x(), me) / 2;
        auto first = std::lower_bound(sorted_min.begin(), sorted_min.end(), gx0 - max_ext);
        for (size_t k = static_cast<size_t>(first - sorted_min.begin());
             k < order.size() && sorted_min[k] < gx1; ++k) {
          const double ov = Overlap3d(gbox, objects_[order[k]].box, me);
          if (ov >= config_.assoc_min_overlap && ov > best) best = ov, g.object = order[k];
        }
      } else {
        if (projected.empty() && !objects_.empty()) {
          projected.resize(objects_.size());
          for (size_t i = 0; i < objects_.size(); ++i) {
            projected[i] =
                CheckFieldOfView(objects_[i].box, camera_T_model, K, cv::Mat(), config_.fov)
                    .projected;
          }
        }
        for (size_t i = 0; i < objects_.size(); ++i) {
          const double ov = RectOverlap(g.rect, projected[i]);
          if (ov >= config_.assoc_min_overlap_2d && ov > best)
            best = ov, g.object = static_cast<int>(i);
        }
      }
    }
  }

  // ---- merged views: a region that also holds tracked objects no region
  // of this step matched (each inside it by merged_view_containment of its
  // own volume) is the segmenter's merged view of them all (a stack cut
  // as one segment in this frame): it confirms them, measures none.
  std::vector<char> covered(objects_.size(), 0);
  if (config_.merged_view_containment > 0) {
    std::vector<char> matched(objects_.size(), 0);
    for (const Group& g : groups) {
      if (g.object >= 0) matched[static_cast<size_t>(g.object)] = 1;
    }
    const double me = config_.assoc_min_extent;
    auto volume = [me](const Box3& b) {
      return std::max(b.size.x(), me) * std::max(b.size.y(), me) * std::max(b.size.z(), me);
    };
    for (size_t gi = 0; gi < groups.size(); ++gi) {
      Group& g = groups[gi];
      if (g.object < 0 || !g.has3d) continue;
      for (size_t j = 0; j < objects_.size(); ++j) {
        if (matched[j] || volume(objects_[j].box) >= volume(match_box[gi])) continue;
        // Only what stands on or under the matched object: a stack cut as
        // one segment (a fragment beside it at its height is no view of a
        // second object).
        const Box3& m = objects_[static_cast<size_t>(g.object)].box;
        const Box3& o = objects_[j].box;
        const double tol = config_.relations.tol_z;
        if (!(o.bottom() >= m.top() - tol || o.top() <= m.bottom() + tol)) continue;
        if (Overlap3d(match_box[gi], objects_[j].box, me) >= config_.merged_view_containment) {
          covered[j] = 1;
          g.merged_view = true;
        }
      }
    }
  }

  // ---- create objects for unmatched 3D regions
  const size_t n_existing = objects_.size();
  for (Group& g : groups) {
    if (g.object >= 0) continue;
    if (!g.has3d) {
      stats_.dropped_detections += static_cast<int>(g.members.size());
      continue;
    }
    TrackedObject o;
    o.uid = next_uid_++;
    o.first_step = in.step;
    o.box = g.box;
    g.object = static_cast<int>(objects_.size());
    objects_.push_back(std::move(o));
    ++stats_.created;
  }

  // ---- observations: Formula 2, votes, geometry
  std::vector<std::vector<int>> obs_groups(objects_.size());
  for (size_t gi = 0; gi < groups.size(); ++gi) {
    if (groups[gi].object >= 0) obs_groups[groups[gi].object].push_back(static_cast<int>(gi));
  }
  for (size_t oi = 0; oi < objects_.size(); ++oi) {
    TrackedObject& o = objects_[oi];
    const double prev = o.confidence;
    o.seen = false;
    if (obs_groups[oi].empty() && oi < covered.size() && covered[oi]) {
      // Inside a merged view: seen by segmentation (c = 1), not measured.
      o.seen = true;
      o.in_view = true;
      o.view_reason = ViewCheck::Reason::kInView;
      o.last_seen_step = in.step;
      o.last_delta = prev < 1 ? config_.weight_segmentation : 0.0;
    } else if (obs_groups[oi].empty()) {
      const ViewCheck vc = CheckFieldOfView(o.box, camera_T_model, K, frame.depth, config_.fov);
      o.in_view = vc.in_view;
      o.view_reason = vc.reason;
      o.last_delta = vc.in_view ? -config_.miss_penalty : 0.0;
      if (vc.in_view) ++stats_.in_view_unseen;
    } else {
      if (oi < n_existing) ++stats_.associated;
      // c_ij: best similarity per source; f_ij = 1 for each detecting source.
      std::array<double, 3> c{0, 0, 0};
      // Per attribute, source and value: the best similarity of the step.
      std::array<std::map<std::string, double>, 3> type_v, shape_v, color_v, material_v;
      bool have_seg = false;
      int seg_masks = 0;
      const Detection* seg_det = nullptr;
      const Prepared* seg_prep = nullptr;
      Eigen::Vector3d lo, hi;
      const Prepared* best_box = nullptr;
      for (int gi : obs_groups[oi]) {
        for (int di : groups[gi].members) {
          const Prepared& p = dets[di];
          const Detection& d = *p.det;
          const int s = SourceIndex(d.source);
          c[s] = std::max(c[s], d.similarity);
          auto vote = [&](const SourceMask& mask, const std::string& value,
                          std::array<std::map<std::string, double>, 3>& acc) {
            if (value.empty() || !mask.Has(d.source)) return;
            double& w = acc[s][value];
            w = std::max(w, d.similarity);
          };
          vote(config_.type_sources, d.type.empty() ? d.model : d.type, type_v);
          vote(config_.shape_sources, d.shape, shape_v);
          vote(config_.color_sources, d.color, color_v);
          vote(config_.material_sources, d.material, material_v);
          if (!p.has3d) continue;
          if (d.source == DetectionSource::kSegmentation) {
            ++seg_masks;
            if (!d.mask.empty()) seg_det = &d, seg_prep = &p;
            lo = have_seg ? lo.cwiseMin(p.box.min()) : p.box.min();
            hi = have_seg ? hi.cwiseMax(p.box.max()) : p.box.max();
            have_seg = true;
          }
          if (!best_box || d.similarity > best_box->det->similarity) best_box = &p;
        }
      }
      const double sum_c = c[0] + c[1] + c[2];
      if (sum_c > 0) {
        o.seen = true;
        o.in_view = true;
        o.view_reason = ViewCheck::Reason::kInView;
        o.last_seen_step = in.step;
        o.last_delta = 0;
        if (prev < 1) {
          o.last_delta = config_.weight_linemod * c[0] + config_.weight_linemod_hs * c[1] +
                         config_.weight_segmentation * c[2];
        }
      } else {
        // Detections with similarity 0 are no sighting; treat as unseen.
        const ViewCheck vc = CheckFieldOfView(o.box, camera_T_model, K, frame.depth, config_.fov);
        o.in_view = vc.in_view;
        o.view_reason = vc.reason;
        o.last_delta = vc.in_view ? -config_.miss_penalty : 0.0;
      }
      for (int s = 0; s < 3; ++s) {
        for (const auto& [v, w] : type_v[s]) o.types.Add(v, w);
        for (const auto& [v, w] : shape_v[s]) o.shapes.Add(v, w);
        for (const auto& [v, w] : color_v[s]) o.colors.Add(v, w);
        for (const auto& [v, w] : material_v[s]) o.materials.Add(v, w);
      }
      // Geometry: measured box, running mean then exponential average.
      Box3 meas;
      bool have_meas = true;
      if (have_seg) {
        meas.center = (lo + hi) / 2;
        meas.size = hi - lo;
      } else if (best_box) {
        meas = best_box->box;
      } else {
        have_meas = false;
      }
      // A hidden top's footprint reaching under what stands on it.
      for (int gi : obs_groups[oi]) {
        const Eigen::Vector2d& r = reach[static_cast<size_t>(gi)];
        if (!have_meas || !r.allFinite()) continue;
        Eigen::Vector3d lo = meas.min(), hi = meas.max();
        for (int k = 0; k < 2; ++k) lo[k] = std::min(lo[k], r[k]), hi[k] = std::max(hi[k], r[k]);
        meas.center = (lo + hi) / 2;
        meas.size = hi - lo;
      }
      // A hidden base completed this step (the lowest of its regions').
      for (int gi : obs_groups[oi]) {
        const double r = rest[static_cast<size_t>(gi)];
        if (!have_meas || !std::isfinite(r) || !(r < meas.bottom())) continue;
        const double top = meas.top();
        meas.center.z() = (r + top) / 2;
        meas.size.z() = top - r;
      }
      // A merged view of several objects measures none of them.
      const bool merged = std::any_of(obs_groups[oi].begin(), obs_groups[oi].end(),
                                      [&](int gi) { return groups[gi].merged_view; });
      if (merged) have_meas = false;
      if (have_meas && o.seen) {
        ++o.observations;
        const double alpha = std::max(1.0 / o.observations, config_.smoothing_alpha_min);
        o.box.center += alpha * (meas.center - o.box.center);
        o.box.size += alpha * (meas.size - o.box.size);
      }
      // Oriented footprint of the one segment this object was seen as.
      const bool oriented = config_.relations.oriented_footprints;
      if ((config_.oriented_size || oriented) && o.seen && !merged && seg_masks == 1 && seg_det &&
          in.support && seg_det->mask.size() == frame.depth.size() &&
          frame.depth.type() == CV_32FC1) {
        Segment view;
        view.mask = seg_det->mask;
        view.bbox = cv::Rect(seg_det->bbox) & cv::Rect(0, 0, frame.depth.cols, frame.depth.rows);
        auto fit = FitSegmentGeometry(frame, view, *in.support);
        const bool fits = fit.ok() && FitMatchesBox(*fit, seg_det->box, config_.footprint_fit_tol);
        // The footprint's rectangle for relations: along the fitted box's
        // yaw (its top face), else the points' minimum-area rectangle; a
        // round fit's footprint is the octagon its box cuts from a square
        // turned 45 degrees (round_footprints), else the box.
        const bool round = fits && fit->shape != "prism";
        std::optional<OrientedRect> observed;
        if (oriented && have_meas && round && config_.round_footprints) {
          // The diagonal sides at half the box's mean width from its centre:
          // the octagon around the circle the box holds (its corners, 41 %
          // of the radius beyond the circle, cut to 8 %).
          OrientedRect& oct = observed.emplace();
          oct.center = meas.center.head<2>();
          oct.size = Eigen::Vector2d::Constant(meas.size.head<2>().mean());
          oct.yaw_rad = M_PI / 4;
        } else if (oriented && have_meas && !round) {
          const Eigen::Matrix3d r = model_T_frame_support.rotation();
          const double yaw = fits ? fit->yaw_rad + std::atan2(r(1, 0), r(0, 0))
                                  : std::numeric_limits<double>::quiet_NaN();
          OrientedView seen_rect;
          // Only a footprint seen whole gives it: not one whose measured box
          // adds to the points by more than twice tol_xy on a side (a base
          // the segmenter completed), nor one the points fill less than
          // oriented_min_fill of. A top reaching under what stands on it
          // (the hidden tops above) reaches as far in the rectangle.
          const double slack = 2 * config_.relations.tol_xy;
          Eigen::Vector2d lo = meas.min().head<2>(), hi = meas.max().head<2>();
          if (OrientedFromDepth(*seg_det, cv::Rect(seg_prep->rect), frame, model_T_camera, yaw,
                                config_, &seen_rect)) {
            // What the reach added to the box is no completion of the points.
            for (int gi : obs_groups[oi]) {
              const Eigen::Vector2d& p = reach[static_cast<size_t>(gi)];
              if (!p.allFinite()) continue;
              GrowToHold(&seen_rect.rect, p);
              for (int k = 0; k < 2; ++k) {
                if (p[k] <= lo[k] + 1e-9) lo[k] = std::min(seen_rect.visible_lo[k], hi[k]);
                if (p[k] >= hi[k] - 1e-9) hi[k] = std::max(seen_rect.visible_hi[k], lo[k]);
              }
            }
          }
          // A footprint partly hidden (filling its rectangle less) still
          // gives it when its vertical faces turn to the rectangle's yaw.
          auto faces_agree = [&]() {
            double f;
            return config_.oriented_face_yaw_deg > 0 &&
                   FaceYaw(*seg_det, cv::Rect(seg_prep->rect), frame, model_T_camera, config_,
                           &f) &&
                   std::abs(std::remainder(seen_rect.rect.yaw_rad - f, M_PI / 2)) <=
                       config_.oriented_face_yaw_deg * M_PI / 180;
          };
          if (seen_rect.rect.size.x() > 0 &&
              (seen_rect.fill >= config_.oriented_min_fill || faces_agree()) &&
              (seen_rect.visible_lo - lo).maxCoeff() <= slack &&
              (hi - seen_rect.visible_hi).maxCoeff() <= slack) {
            observed = seen_rect.rect;
          }
        }
        if (observed) {
          ++o.oriented_observations;
          const double alpha = std::max(1.0 / o.oriented_observations, config_.smoothing_alpha_min);
          if (o.box.oriented) {
            OrientedRect& t = *o.box.oriented;
            const OrientedRect m = AlignYaw(*observed, t.yaw_rad);
            t.center += alpha * (m.center - t.center);
            t.size += alpha * (m.size - t.size);
            t.yaw_rad = std::remainder(t.yaw_rad + alpha * (m.yaw_rad - t.yaw_rad), M_PI);
          } else {
            o.box.oriented = observed;
          }
        } else if (oriented && have_meas && !round && o.box.oriented &&
                   ((o.box.oriented->center - meas.center.head<2>()).array().abs() >
                    meas.size.head<2>().array() / 2)
                       .any()) {
          o.box.oriented.reset();  // moved since: its yaw is unknown again
        }
        if (config_.oriented_size && fits) {
          const double c = std::abs(std::cos(fit->yaw_rad));
          Eigen::Vector2d f = c >= std::sqrt(0.5) ? Eigen::Vector2d(fit->size.x(), fit->size.y())
                                                  : Eigen::Vector2d(fit->size.y(), fit->size.x());
          ++o.footprint_observations;
          const double alpha =
              std::max(1.0 / o.footprint_observations, config_.smoothing_alpha_min);
          o.footprint = o.has_footprint ? Eigen::Vector2d(o.footprint + alpha * (f - o.footprint)) : f;
          o.has_footprint = true;
        }
      }
    }
    o.confidence = prev + o.last_delta;
    if (config_.clamp_confidence) o.confidence = std::min(o.confidence, 1.0);
  }

  // ---- deletions, beliefs, duplicates, reported geometry
  const size_t before = objects_.size();
  objects_.erase(std::remove_if(objects_.begin(), objects_.end(),
                                [](const TrackedObject& o) { return o.confidence <= kEps; }),
                 objects_.end());
  stats_.deleted = static_cast<int>(before - objects_.size());
  MergeDuplicates();
  for (TrackedObject& o : objects_) {
    if (!o.believed && o.confidence + kEps >= config_.belief_threshold) o.believed = true;
    if (o.believed && o.id.empty()) AssignId(&o);
    ReportGeometry(&o);
  }
  return Status::Ok();
}

}  // namespace scenekb::perception
