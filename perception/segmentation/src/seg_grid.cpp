#include "seg_grid.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <tuple>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include <opencv2/imgproc.hpp>
#include <opencv2/core/types.hpp>

namespace scenekb::perception::seg {

float Grid::CellArea(int i) const {
  const Eigen::Vector3f& q = p[i];
  const float z = q.z();
  const float pix = z * static_cast<float>(step) / static_cast<float>(fx);
  float c = 1.0f;
  if (std::isfinite(n[i].x())) {
    c = std::abs(n[i].dot(q)) / q.norm();
    c = std::max(c, 0.25f);
  }
  return pix * pix / c;
}

bool Grid::Connected(int a, int b) const {
  const Eigen::Vector3f& pa = p[a];
  const float z = std::min(pa.z(), p[b].z());
  const float thr = cluster_k * z * z;
  return (pa - p[b]).squaredNorm() < thr * thr;
}

void BoxSums4(const float* src, int w, int h, int radius, float* dst) {
  const int k = 2 * radius + 1;
  if ((radius != 1 && radius != 2) || w < 1 || h < 1) {
    const cv::Mat in(h, w, CV_32FC4, const_cast<float*>(src));
    cv::Mat out(h, w, CV_32FC4, dst);
    cv::boxFilter(in, out, CV_32F, cv::Size(k, k), cv::Point(-1, -1), false, cv::BORDER_CONSTANT);
    return;
  }
  // cv::boxFilter's steps for a float image (sums in double): each row's
  // window sum over k columns, added left to right (its kernel-3 / 5 case),
  // zeros beyond the row; then per column a running sum over k row sums,
  // started at 0 with the k - 1 rows above the first output, each output
  // row adding the row k / 2 below and, after its value is taken, taking
  // away the row k / 2 above (rows beyond the grid are zeros).
  const int a = radius, n = 4 * w;
  thread_local std::vector<double> pad, rows, sum;
  pad.assign(static_cast<size_t>(4) * (w + 2 * a), 0.0);
  rows.resize(static_cast<size_t>(k + 1) * n);
  sum.assign(static_cast<size_t>(n), 0.0);
  double* const zero = rows.data() + static_cast<size_t>(k) * n;
  std::fill(zero, zero + n, 0.0);
  auto row_sums = [&](int y) -> const double* {  // rows y computed in order
    if (y < 0 || y >= h) return zero;
    double* r = rows.data() + static_cast<size_t>(y % k) * n;
    const float* s = src + static_cast<size_t>(y) * n;
    double* pp = pad.data() + 4 * a;
    const double* q = pad.data();
#if defined(__SSE2__)
    // (two doubles a register: the same IEEE operations, element by element)
    for (int i = 0; i < n; i += 4) {
      const __m128 f = _mm_loadu_ps(s + i);
      _mm_storeu_pd(pp + i, _mm_cvtps_pd(f));
      _mm_storeu_pd(pp + i + 2, _mm_cvtps_pd(_mm_movehl_ps(f, f)));
    }
    for (int i = 0; i < n; i += 2) {
      __m128d v = _mm_add_pd(_mm_loadu_pd(q + i), _mm_loadu_pd(q + i + 4));
      v = _mm_add_pd(v, _mm_loadu_pd(q + i + 8));
      if (k == 5) {
        v = _mm_add_pd(v, _mm_loadu_pd(q + i + 12));
        v = _mm_add_pd(v, _mm_loadu_pd(q + i + 16));
      }
      _mm_storeu_pd(r + i, v);
    }
#else
    for (int i = 0; i < n; ++i) pp[i] = static_cast<double>(s[i]);
    if (k == 5) {
      for (int i = 0; i < n; ++i) r[i] = q[i] + q[i + 4] + q[i + 8] + q[i + 12] + q[i + 16];
    } else {
      for (int i = 0; i < n; ++i) r[i] = q[i] + q[i + 4] + q[i + 8];
    }
#endif
    return r;
  };
  for (int y = -a; y < a; ++y) {
    const double* r = row_sums(y);
    for (int i = 0; i < n; ++i) sum[i] += r[i];
  }
  double* const sm = sum.data();
  for (int y = 0; y < h; ++y) {
    const double* sp = row_sums(y + a);
    const double* sq = (y - a < 0) ? zero : rows.data() + static_cast<size_t>((y - a) % k) * n;
    float* d = dst + static_cast<size_t>(y) * n;
#if defined(__SSE2__)
    for (int i = 0; i < n; i += 4) {
      const __m128d s0 = _mm_add_pd(_mm_loadu_pd(sm + i), _mm_loadu_pd(sp + i));
      const __m128d s1 = _mm_add_pd(_mm_loadu_pd(sm + i + 2), _mm_loadu_pd(sp + i + 2));
      _mm_storeu_ps(d + i, _mm_movelh_ps(_mm_cvtpd_ps(s0), _mm_cvtpd_ps(s1)));
      _mm_storeu_pd(sm + i, _mm_sub_pd(s0, _mm_loadu_pd(sq + i)));
      _mm_storeu_pd(sm + i + 2, _mm_sub_pd(s1, _mm_loadu_pd(sq + i + 2)));
    }
#else
    for (int i = 0; i < n; ++i) {
      const double s0 = sm[i] + sp[i];
      d[i] = static_cast<float>(s0);
      sm[i] = s0 - sq[i];
    }
#endif
  }
}

void ComputeNormals(Grid& g, int radius, float max_depth_change) {
  const int w = g.w, h = g.h;
  // Points and their count in one 4-channel image, summed by one box filter
  // (per channel the same sums as filtering them apart).
  thread_local std::vector<float> xyzc, sums;
  xyzc.resize(static_cast<size_t>(4) * w * h);
  sums.resize(xyzc.size());
  for (int i = 0; i < w * h; ++i) {  // (invalid cells have p = 0)
    float* v = xyzc.data() + 4 * static_cast<size_t>(i);
    v[0] = g.p[i].x();
    v[1] = g.p[i].y();
    v[2] = g.p[i].z();
    v[3] = g.valid[i] ? 1.0f : 0.0f;
  }
  BoxSums4(xyzc.data(), w, h, radius, sums.data());
  const int k = 2 * radius + 1;
  const float min_cnt = 0.5f * static_cast<float>(k * k);
  std::vector<Eigen::Vector3f> sm(static_cast<size_t>(w) * h);
  std::vector<uint8_t> sm_ok(static_cast<size_t>(w) * h, 0);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const int i = y * w + x;
      const float* sr = sums.data() + 4 * static_cast<size_t>(i);
      const float cnt = sr[3];
      if (!g.valid[i] || cnt < min_cnt) continue;
      sm[i] = Eigen::Vector3f(sr[0], sr[1], sr[2]) / cnt;
      sm_ok[i] = 1;
    }
  }
  const Eigen::Vector3f none = Eigen::Vector3f::Constant(std::numeric_limits<float>::quiet_NaN());
  g.n.resize(static_cast<size_t>(w) * h);  // every cell written below (no fill first)
  const int r = std::max(1, radius / 2);
  // A depth jump between the cell and its difference partners is an
  // occluding edge: no normal there.
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const int i = y * w + x;
      g.n[i] = none;
      if (y < radius || y >= h - radius || x < radius || x >= w - radius || !sm_ok[i]) continue;
      const int l = i - r, rr = i + r, u = i - r * w, d = i + r * w;
      if (!(sm_ok[l] & sm_ok[rr] & sm_ok[u] & sm_ok[d])) continue;  // (sm_ok implies valid)
      const float z = g.p[i].z();
      const float lim = max_depth_change * z * static_cast<float>(r);
      const bool edge = (std::abs(g.p[l].z() - z) > lim) | (std::abs(g.p[rr].z() - z) > lim) |
                        (std::abs(g.p[u].z() - z) > lim) | (std::abs(g.p[d].z() - z) > lim);
      if (edge) continue;
      Eigen::Vector3f nn = (sm[rr] - sm[l]).cross(sm[d] - sm[u]);
      const float len = nn.norm();
      if (!(len > 0)) continue;
      nn /= len;
      if (nn.dot(g.p[i]) > 0) nn = -nn;
      g.n[i] = nn;
    }
  }
}

std::vector<std::vector<int>> Components(const Grid& g, const std::vector<int>& cells,
                                         std::vector<int>& scratch) {
  constexpr int kMember = -2;
  for (int c : cells) scratch[c] = kMember;
  std::vector<std::vector<int>> comps;
  std::vector<int> stack;
  for (int seed : cells) {
    if (scratch[seed] != kMember) continue;
    const int id = static_cast<int>(comps.size());
    comps.emplace_back();
    std::vector<int>& comp = comps.back();
    scratch[seed] = id;
    stack.push_back(seed);
    while (!stack.empty()) {
      const int c = stack.back();
      stack.pop_back();
      comp.push_back(c);
      const std::array<int, 4> nb = g.Neighbours4(c);
      for (int q : nb) {
        if (q < 0 || scratch[q] != kMember) continue;
        if (!g.Connected(c, q)) continue;
        scratch[q] = id;
        stack.push_back(q);
      }
    }
  }
  for (int c : cells) scratch[c] = -1;
  return comps;
}

namespace {

// std::clamp(std::lround(v), lo, hi) for finite v >= 0 (lo >= 0), without
// the libm call: below hi, v - trunc(v) is exact, so the half-up test is too.
inline int RoundedClamp(float v, int lo, int hi) {
  if (!(v < static_cast<float>(hi))) return hi;
  const int k = static_cast<int>(v);
  return std::clamp(k + (v - static_cast<float>(k) >= 0.5f ? 1 : 0), lo, hi);
}

// Labels every cell of comps[i] with i in `scratch` (the caller resets it to
// -1 afterwards) and calls fn(i, j, c, q) for each pair of 4-neighbouring,
// connected cells c of comps[i] and q of comps[j], i != j — once per pair.
template <typename Fn>
void ForEachComponentContact(const Grid& g, const std::vector<std::vector<int>>& comps,
                             std::vector<int>& scratch, Fn fn) {
  const int n = static_cast<int>(comps.size());
  for (int i = 0; i < n; ++i) {
    for (int c : comps[i]) scratch[c] = i;
  }
  for (int i = 0; i < n; ++i) {
    for (int c : comps[i]) {
      const auto [x, y] = g.ColRow(c);
      const int nbr[2] = {x + 1 < g.w ? c + 1 : -1, y + 1 < g.h ? c + g.w : -1};
      for (int q : nbr) {
        if (q < 0) continue;
        const int j = scratch[q];
        if (j < 0 || j == i || !g.Connected(c, q)) continue;
        fn(i, j, c, q);
      }
    }
  }
}

struct Level {
  float height = 0;
  float area = 0;
};

// Horizontal support levels in a cluster: peaks of the area-weighted height
// histogram of its upward-facing cells.
std::vector<Level> FindLevels(const Grid& g, const std::vector<int>& cells, float base,
                              float top, const SplitParams& sp) {
  constexpr float kBin = 0.005f;
  const int nbins = static_cast<int>((top - base) / kBin) + 3;
  if (nbins < 3 || nbins > 2000) return {};
  std::vector<float> area(nbins, 0.0f), sum_h(nbins, 0.0f);
  std::vector<Eigen::Vector3f> sum_n(nbins, Eigen::Vector3f::Zero());
  for (int c : cells) {
    if (!(g.up[c] > sp.cos_horizontal)) continue;
    const int b = static_cast<int>((g.height[c] - base) / kBin) + 1;
    if (b < 0 || b >= nbins) continue;
    const float a = g.CellArea(c);
    area[b] += a;
    sum_h[b] += a * g.height[c];
    sum_n[b] += a * g.n[c];
  }
  // The plane normal in camera coordinates.
  const Eigen::Vector3f up = g.support_T_camera.linear().row(2).transpose();
  std::vector<float> win(nbins, 0.0f);
  for (int b = 1; b + 1 < nbins; ++b) win[b] = area[b - 1] + area[b] + area[b + 1];
  std::vector<Level> levels;
  for (int b = 1; b + 1 < nbins; ++b) {
    if (win[b] < sp.min_level_area_m2) continue;
    bool peak = true;
    for (int k = -2; k <= 2 && peak; ++k) {
      const int o = b + k;
      if (k == 0 || o < 0 || o >= nbins) continue;
      if (k < 0 ? win[o] >= win[b] : win[o] > win[b]) peak = false;
    }
    if (!peak) continue;
    // A support level is horizontal: its cells' mean normal within the
    // level tilt of the plane's (a tilted face, a book leaning at 20
    // degrees, has its cells of every height facing up within
    // cos_horizontal, but their mean normal is tilted).
    const Eigen::Vector3f mean_n = sum_n[b - 1] + sum_n[b] + sum_n[b + 1];
    const float len = mean_n.norm();
    if (!(len > 0) || mean_n.dot(up) < sp.cos_level_tilt * len) {
      if (sp.trace) {
        std::fprintf(stderr,
                     "  level %.3f area %.4f: tilted (mean normal %.0f deg from the plane's)\n",
                     (sum_h[b - 1] + sum_h[b] + sum_h[b + 1]) / win[b], win[b],
                     std::acos(std::clamp(len > 0 ? mean_n.dot(up) / len : 0.0f, -1.0f, 1.0f)) *
                         180.0f / static_cast<float>(M_PI));
      }
      continue;
    }
    const float hs = sum_h[b - 1] + sum_h[b] + sum_h[b + 1];
    levels.push_back({hs / win[b], win[b]});
  }
  return levels;
}

// Fraction of the outline of the patch at `level` that drops off to lower
// surfaces, the support plane or missing data (a table top or box top), as
// opposed to rising walls (the floor of a bowl).
float DropoffFraction(const Grid& g, const std::vector<int>& cells, float level,
                      const SplitParams& sp, std::vector<int>& scratch) {
  constexpr float kPatchTol = 0.0075f;
  constexpr float kDrop = 0.01f;
  constexpr int kRadius = 5;
  std::vector<int> patch;
  for (int c : cells) {
    if (g.up[c] > sp.cos_horizontal && std::abs(g.height[c] - level) < kPatchTol) {
      patch.push_back(c);
      scratch[c] = -3;
    }
  }
  int outline = 0, drops = 0;
  for (int c : patch) {
    const auto [x, y] = g.ColRow(c);
    bool edge = false;
    const std::array<int, 4> nb = g.Neighbours4(c);
    for (int q : nb) edge = edge || q < 0 || scratch[q] != -3;
    if (!edge) continue;
    ++outline;
    bool drop = false;
    for (int dy = -kRadius; dy <= kRadius && !drop; ++dy) {
      const int yy = y + dy;
      if (yy < 0 || yy >= g.h) continue;
      for (int dx = -kRadius; dx <= kRadius; ++dx) {
        const int xx = x + dx;
        if (xx < 0 || xx >= g.w) continue;
        const int q = yy * g.w + xx;
        if (!g.valid[q] || g.height[q] < level - kDrop) {
          drop = true;
          break;
        }
      }
    }
    drops += drop ? 1 : 0;
  }
  for (int c : patch) scratch[c] = -1;
  return outline > 0 ? static_cast<float>(drops) / static_cast<float>(outline) : 0.0f;
}

float PartArea(const Grid& g, const std::vector<int>& cells) {
  float a = 0;
  for (int c : cells) a += g.CellArea(c);
  return a;
}

// PartArea(g, cells) >= min_area, summing only until it is: the cells'
// areas are positive, so the running float sum never decreases (rounding is
// monotonic) and the whole sum reaches min_area exactly when a partial one
// does.
bool AreaAtLeast(const Grid& g, const std::vector<int>& cells, float min_area) {
  float a = 0;
  for (int c : cells) {
    a += g.CellArea(c);
    if (a >= min_area) return true;
  }
  return a >= min_area;
}

struct UnionFind {
  std::vector<int> parent;
  explicit UnionFind(int n) : parent(n) { std::iota(parent.begin(), parent.end(), 0); }
  int Find(int a) {
    while (parent[a] != a) a = parent[a] = parent[parent[a]];
    return a;
  }
  void Unite(int a, int b) { parent[Find(a)] = Find(b); }
};


// Mean chromaticity of the colored cells of a part and how uniform it is.
struct ColorStats {
  int colored = 0, total = 0;
  Eigen::Vector2f mean = Eigen::Vector2f::Zero();
  float uniform = 0;  // fraction of colored cells within uniform_radius of the mean
};

ColorStats ColorOf(const Grid& g, const std::vector<int>& cells, const SplitParams& sp) {
  ColorStats s;
  s.total = static_cast<int>(cells.size());
  if (g.chroma_ok.empty()) return s;
  for (int c : cells) {
    if (!g.chroma_ok[c]) continue;
    s.mean += g.chroma[c];
    ++s.colored;
  }
  if (s.colored == 0) return s;
  s.mean /= static_cast<float>(s.colored);
  const float r2 = sp.uniform_radius * sp.uniform_radius;
  int in = 0;
  for (int c : cells) in += g.chroma_ok[c] && (g.chroma[c] - s.mean).squaredNorm() < r2;
  s.uniform = static_cast<float>(in) / static_cast<float>(s.colored);
  return s;
}

// Enough colored cells, most of them near the mean.
bool IsUniform(const ColorStats& s, const SplitParams& sp) {
  return s.colored >= 16 && 2 * s.colored >= s.total && s.uniform >= sp.uniform_fraction;
}

// Support-frame footprint of cells: the convex hull of their x/y.
std::vector<cv::Point2f> Footprint(const Grid& g, const std::vector<int>& cells) {
  std::vector<cv::Point2f> pts, hull;
  pts.reserve(cells.size());
  for (int c : cells) {
    const Eigen::Vector3f q = g.support_T_camera * g.p[c];
    pts.emplace_back(q.x(), q.y());
  }
  if (pts.size() >= 3) cv::convexHull(pts, hull);
  return hull;
}

// Whether cells lie in a footprint grown by tol: cv::pointPolygonTest(hull,
// the cell's support-frame x/y, true) >= -tol, for many cells of one hull.
// A cell beyond the hull's bounding box or one edge's line by more than
// tol + kMargin, inside every edge's line by kMargin, or within tol -
// kMargin of its edges is decided here (the hull is convex: beyond an edge's
// line is beyond the hull, at least that far); kMargin (10 um) lies far
// above the rounding of either computation (below 1 um on footprints of a
// few metres), so OpenCV would say the same. Only cells within kMargin of
// the decision's boundary ask OpenCV.
class InFootprint {
 public:
  InFootprint(const Grid& g, const std::vector<cv::Point2f>& hull, float tol)
      : g_(g), hull_(hull), tol_(tol) {
    if (hull.size() < 3) return;
    double area2 = 0;  // (twice the signed area: > 0 counter-clockwise)
    for (size_t i = 0; i < hull.size(); ++i) {
      const cv::Point2f& a = hull[i == 0 ? hull.size() - 1 : i - 1];
      const cv::Point2f& b = hull[i];
      area2 += static_cast<double>(a.x) * b.y - static_cast<double>(b.x) * a.y;
      x0_ = std::min(x0_, static_cast<double>(b.x)), x1_ = std::max(x1_, static_cast<double>(b.x));
      y0_ = std::min(y0_, static_cast<double>(b.y)), y1_ = std::max(y1_, static_cast<double>(b.y));
    }
    if (!(std::abs(area2) > 0)) return;  // (degenerate: OpenCV decides every cell)
    const double sign = area2 > 0 ? -1.0 : 1.0;  // (outward: right of a counter-clockwise edge)
    for (size_t i = 0; i < hull.size(); ++i) {
      const cv::Point2f& a = hull[i == 0 ? hull.size() - 1 : i - 1];
      const cv::Point2f& b = hull[i];
      Edge e;
      e.x = a.x, e.y = a.y;
      e.dx = static_cast<double>(b.x) - a.x, e.dy = static_cast<double>(b.y) - a.y;
      e.len2 = e.dx * e.dx + e.dy * e.dy;
      if (!(e.len2 > 0)) continue;  // (a repeated vertex: no edge)
      e.sx = sign * e.dx, e.sy = sign * e.dy;  // (cross(s, p - a) > 0: outward)
      const double len = std::sqrt(e.len2);
      e.out = (static_cast<double>(tol) + kMargin) * len;
      e.in = -kMargin * len;
      edges_.push_back(e);
    }
    fast_ = edges_.size() >= 3;
  }

  bool operator()(int c) const {
    if (hull_.size() < 3) return false;
    const Eigen::Vector3f q = g_.support_T_camera * g_.p[c];
    if (fast_) {
      const double px = q.x(), py = q.y();
      const double far = static_cast<double>(tol_) + kMargin;
      if (px < x0_ - far || px > x1_ + far || py < y0_ - far || py > y1_ + far) return false;
      bool inside = true;
      for (const Edge& e : edges_) {
        const double out = e.sx * (py - e.y) - e.sy * (px - e.x);  // (outward distance * length)
        if (out > e.out) return false;
        inside = inside && out < e.in;
      }
      if (inside) return true;
      // Near the hull: the distance to its edges.
      double d2 = std::numeric_limits<double>::infinity();
      for (const Edge& e : edges_) {
        const double ex = px - e.x, ey = py - e.y;
        const double t = std::clamp((ex * e.dx + ey * e.dy) * (1.0 / e.len2), 0.0, 1.0);
        const double fx = ex - t * e.dx, fy = ey - t * e.dy;
        d2 = std::min(d2, fx * fx + fy * fy);
      }
      const double d = std::sqrt(d2);
      if (d < static_cast<double>(tol_) - kMargin) return true;  // (inside or within tol)
    }
    return cv::pointPolygonTest(hull_, cv::Point2f(q.x(), q.y()), true) >= -tol_;
  }

 private:
  static constexpr double kMargin = 1e-5;
  struct Edge {
    double x, y, dx, dy, sx, sy, len2, out, in;
  };
  const Grid& g_;
  const std::vector<cv::Point2f>& hull_;
  const float tol_;
  std::vector<Edge> edges_;
  double x0_ = std::numeric_limits<double>::infinity(), x1_ = -x0_, y0_ = x0_, y1_ = -x0_;
  bool fast_ = false;
};

}  // namespace

std::vector<Part> SplitAtColorSteps(const Grid& g, const Part& cluster, const SplitParams& sp,
                                    std::vector<int>& scratch) {
  if (!sp.color_cues || g.chroma_ok.empty() || cluster.cells.size() < 32) return {cluster};
  std::vector<float> hs;
  hs.reserve(cluster.cells.size());
  for (int c : cluster.cells) hs.push_back(g.height[c]);
  const size_t k98 = hs.size() * 98 / 100;
  const float top = ValuesAtRanks(hs.data(), hs.size(), 0, k98).second;
  const float base = cluster.base_height;
  if (!(top - base > sp.min_lower_height_m + sp.min_upper_height_m)) return {cluster};

  // Color profile along the height: mean chromaticity per 2.5 mm bin.
  constexpr float kBin = 0.0025f;
  const int nb = static_cast<int>((top - base) / kBin) + 1;
  if (nb < 4 || nb > 4000) return {cluster};
  auto bin_of = [&](float h) { return std::clamp(static_cast<int>((h - base) / kBin), 0, nb - 1); };
  std::vector<int> cnt(nb, 0);
  std::vector<Eigen::Vector2f> sum(nb, Eigen::Vector2f::Zero());
  for (int c : cluster.cells) {
    if (!g.chroma_ok[c]) continue;
    const int b = bin_of(g.height[c]);
    ++cnt[b];
    sum[b] += g.chroma[c];
  }

  // Bands: runs of bins of one color, bottom-up.
  struct Band {
    int b0 = 0, b1 = 0;  // bins [b0, b1)
    int n = 0;
    Eigen::Vector2f sum = Eigen::Vector2f::Zero();
    Eigen::Vector2f mean() const { return n > 0 ? Eigen::Vector2f(sum / static_cast<float>(n)) : sum; }
    float height() const { return static_cast<float>(b1 - b0) * kBin; }
  };
  std::vector<Band> bands;
  for (int b = 0; b < nb; ++b) {
    const bool joins = !bands.empty() &&
                       (cnt[b] < 4 || bands.back().n == 0 ||
                        (sum[b] / static_cast<float>(cnt[b]) - bands.back().mean()).norm() <
                            0.5f * sp.color_step);
    if (!joins) bands.push_back(Band{b, b, 0, Eigen::Vector2f::Zero()});
    Band& bd = bands.back();
    bd.b1 = b + 1;
    bd.n += cnt[b];
    bd.sum += sum[b];
  }
  // Thin bands (the mixed bins at a joint, a lid, a print stripe) join the
  // neighbour of the closer color; neighbours of one color merge.
  auto merge = [&](size_t i, size_t j) {  // j = i + 1
    bands[i].b1 = bands[j].b1;
    bands[i].n += bands[j].n;
    bands[i].sum += bands[j].sum;
    bands.erase(bands.begin() + static_cast<std::ptrdiff_t>(j));
  };
  for (bool changed = true; changed && bands.size() > 1;) {
    changed = false;
    size_t thin = bands.size();
    for (size_t i = 0; i < bands.size(); ++i) {
      const float min_h = i == 0 ? sp.min_lower_height_m : sp.min_upper_height_m;
      if (bands[i].height() < 0.5f * min_h && (thin == bands.size() || bands[i].height() < bands[thin].height())) thin = i;
    }
    if (thin < bands.size()) {
      size_t other;
      if (thin == 0) {
        other = 1;
      } else if (thin + 1 == bands.size()) {
        other = thin - 1;
      } else {
        other = (bands[thin].mean() - bands[thin - 1].mean()).norm() <
                        (bands[thin].mean() - bands[thin + 1].mean()).norm()
                    ? thin - 1
                    : thin + 1;
      }
      merge(std::min(thin, other), std::max(thin, other));
      changed = true;
      continue;
    }
    for (size_t i = 0; i + 1 < bands.size(); ++i) {
      if ((bands[i].mean() - bands[i + 1].mean()).norm() < sp.color_step) {
        merge(i, i + 1);
        changed = true;
        break;
      }
    }
  }
  if (bands.size() < 2) return {cluster};

  // Every band tall enough, uniform and its cells (away from the joints) on
  // the side of their color: the cluster is a stack of uniformly colored
  // blocks. Anything else (a printed box) is left alone.
  const int m = static_cast<int>(bands.size());
  std::vector<float> cut(m - 1);
  for (int k = 0; k + 1 < m; ++k) cut[k] = base + static_cast<float>(bands[k].b1) * kBin;
  auto band_of = [&](float h) {
    int k = 0;
    while (k + 1 < m && h >= cut[k]) ++k;
    return k;
  };
  std::vector<std::vector<int>> core(m);
  for (int c : cluster.cells) {
    const float h = g.height[c];
    const int k = band_of(h);
    const bool near_joint = (k > 0 && h < cut[k - 1] + sp.color_band_m) ||
                            (k + 1 < m && h > cut[k] - sp.color_band_m);
    if (!near_joint) core[k].push_back(c);
  }
  bool accept = true;
  std::vector<Eigen::Vector2f> means(m);
  std::vector<float> uniform(m);
  for (int k = 0; k < m; ++k) {
    const float lo = k == 0 ? base : cut[k - 1];
    const float hi = k + 1 < m ? cut[k] : top;
    const float min_h = k == 0 ? sp.min_lower_height_m : sp.min_upper_height_m;
    const ColorStats cs = ColorOf(g, core[k], sp);
    means[k] = cs.mean;
    uniform[k] = cs.uniform;
    // A block, not a skirt of mixed pixels: enough visible area away from
    // the joints.
    accept = accept && hi - lo >= min_h && IsUniform(cs, sp) &&
             AreaAtLeast(g, core[k], sp.min_part_area_m2);
  }
  for (int k = 0; k < m && accept; ++k) {
    int ok = 0, all = 0;
    for (int c : core[k]) {
      if (!g.chroma_ok[c]) continue;
      ++all;
      const float own = (g.chroma[c] - means[k]).squaredNorm();
      bool closer = true;
      if (k > 0) closer = closer && own < (g.chroma[c] - means[k - 1]).squaredNorm();
      if (k + 1 < m) closer = closer && own < (g.chroma[c] - means[k + 1]).squaredNorm();
      ok += closer;
    }
    accept = all > 0 && static_cast<float>(ok) >= sp.color_purity * static_cast<float>(all);
  }
  if (sp.trace) {
    std::fprintf(stderr, "color bands: %zu cells base %.3f top %.3f:", cluster.cells.size(), base, top);
    for (int k = 0; k < m; ++k) {
      std::fprintf(stderr, " [%.3f-%.3f rg (%.2f,%.2f) uniform %.2f]", base + bands[k].b0 * kBin,
                   base + bands[k].b1 * kBin, means[k].x(), means[k].y(), uniform[k]);
    }
    std::fprintf(stderr, "%s\n", accept ? " -> cut" : "");
  }
  if (!accept) return {cluster};

  // Cells near a joint go to the adjacent band of the nearer color.
  std::vector<std::vector<int>> members(m);
  for (int c : cluster.cells) {
    const float h = g.height[c];
    int k = band_of(h);
    if (g.chroma_ok[c]) {
      if (k > 0 && h < cut[k - 1] + sp.color_band_m &&
          (g.chroma[c] - means[k - 1]).squaredNorm() < (g.chroma[c] - means[k]).squaredNorm()) {
        --k;
      } else if (k + 1 < m && h > cut[k] - sp.color_band_m &&
                 (g.chroma[c] - means[k + 1]).squaredNorm() < (g.chroma[c] - means[k]).squaredNorm()) {
        ++k;
      }
    }
    members[k].push_back(c);
  }
  // Connected components per band; small ones (color noise at a joint) join
  // the neighbour they touch most.
  std::vector<std::vector<int>> comps;
  std::vector<int> comp_band;
  for (int k = 0; k < m; ++k) {
    for (auto& comp : Components(g, members[k], scratch)) {
      comps.push_back(std::move(comp));
      comp_band.push_back(k);
    }
  }
  const int n = static_cast<int>(comps.size());
  std::vector<int> touch(static_cast<size_t>(n) * n, 0);
  ForEachComponentContact(g, comps, scratch, [&](int i, int j, int, int) {
    ++touch[i * n + j];
    ++touch[j * n + i];
  });
  for (int i = 0; i < n; ++i) {
    for (int c : comps[i]) scratch[c] = -1;
  }
  UnionFind uf(n);
  for (int i = 0; i < n; ++i) {
    if (AreaAtLeast(g, comps[i], sp.min_part_area_m2)) continue;
    int best = -1, best_t = 0;
    for (int j = 0; j < n; ++j) {
      if (j != i && touch[i * n + j] > best_t) best = j, best_t = touch[i * n + j];
    }
    if (best >= 0) uf.Unite(i, best);
  }
  std::vector<int> root_part(n, -1);
  std::vector<Part> parts;
  std::vector<int> part_band;
  std::vector<size_t> part_band_cells;
  for (int i = 0; i < n; ++i) {
    const int r = uf.Find(i);
    if (root_part[r] < 0) {
      root_part[r] = static_cast<int>(parts.size());
      parts.emplace_back();
      part_band.push_back(comp_band[i]);
      part_band_cells.push_back(0);
    }
    const int p = root_part[r];
    parts[p].cells.insert(parts[p].cells.end(), comps[i].begin(), comps[i].end());
    if (comps[i].size() > part_band_cells[p]) part_band[p] = comp_band[i], part_band_cells[p] = comps[i].size();
  }
  std::vector<Part> out;
  std::vector<int> out_band;
  for (size_t p = 0; p < parts.size(); ++p) {
    if (!AreaAtLeast(g, parts[p].cells, sp.min_part_area_m2)) continue;
    parts[p].base_height = part_band[p] == 0 ? base : cut[part_band[p] - 1];
    parts[p].undercut_base = part_band[p] == 0 && cluster.undercut_base;
    out.push_back(std::move(parts[p]));
    out_band.push_back(part_band[p]);
  }
  if (out.size() < 2) return {cluster};
  // A block under a flush one has its top hidden: its footprint covers at
  // least that of the block on it (support-frame x/y, 2nd-98th percentile).
  std::vector<Eigen::AlignedBox2f> box(out.size());
  for (size_t p = 0; p < out.size(); ++p) {
    std::vector<float> xs, ys;
    for (int c : out[p].cells) {
      const Eigen::Vector3f q = g.support_T_camera * g.p[c];
      xs.push_back(q.x());
      ys.push_back(q.y());
    }
    const size_t lo = xs.size() * 2 / 100, hi = xs.size() * 98 / 100;
    const auto [x0, x1] = ValuesAtRanks(xs.data(), xs.size(), lo, hi);
    const auto [y0, y1] = ValuesAtRanks(ys.data(), ys.size(), lo, hi);
    box[p] = Eigen::AlignedBox2f(Eigen::Vector2f(x0, y0), Eigen::Vector2f(x1, y1));
  }
  // Top band first, so that a block two below gets the footprint of the
  // whole flush column above it.
  std::vector<size_t> order(out.size());
  std::iota(order.begin(), order.end(), size_t{0});
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return out_band[a] > out_band[b]; });
  std::vector<Eigen::AlignedBox2f> covered(out.size());
  for (size_t p : order) {
    out[p].min_footprint = out_band[p] == m - 1 ? cluster.min_footprint : Eigen::AlignedBox2f();
    for (size_t q = 0; q < out.size(); ++q) {
      if (out_band[q] == out_band[p] + 1 && box[q].intersects(box[p])) {
        // What the block on it hides is its top, away from the camera
        // (support-frame +y): across the view (x) the lower block's sides
        // show its own extent, so an upper block sticking out sideways
        // beyond them by more than kOverhang overhangs there (it is not
        // flush) and does not widen the lower footprint on that side.
        constexpr float kOverhang = 0.01f;
        Eigen::AlignedBox2f c = covered[q];
        if (c.min().x() < box[p].min().x() - kOverhang) c.min().x() = box[p].min().x();
        if (c.max().x() > box[p].max().x() + kOverhang) c.max().x() = box[p].max().x();
        out[p].min_footprint.extend(c);
      }
    }
    covered[p] = box[p];
    if (!out[p].min_footprint.isEmpty()) covered[p].extend(out[p].min_footprint);
  }
  return out;
}

std::vector<Part> SplitAtSupportLevels(const Grid& g, const Part& cluster, const SplitParams& sp,
                                       std::vector<int>& scratch, int depth, float min_level) {
  if (depth > 6 || cluster.cells.size() < 16) return {cluster};
  std::vector<float> hs;
  hs.reserve(cluster.cells.size());
  for (int c : cluster.cells) hs.push_back(g.height[c]);
  const size_t k98 = hs.size() * 98 / 100;
  const float top = ValuesAtRanks(hs.data(), hs.size(), 0, k98).second;
  const float base = cluster.base_height;
  std::vector<Level> levels = FindLevels(g, cluster.cells, base, top, sp);
  std::sort(levels.begin(), levels.end(),
            [](const Level& a, const Level& b) { return a.height < b.height; });

  constexpr float kCutTol = 0.01f;
  constexpr float kContinueBelow = 0.02f;
  const float cos_continuous = std::cos(30.0f * static_cast<float>(M_PI) / 180.0f);
  const bool debug = sp.trace;
  if (debug) {
    std::fprintf(stderr, "cluster depth %d: %zu cells base %.3f top %.3f area %.4f\n", depth,
                 cluster.cells.size(), base, top, PartArea(g, cluster.cells));
    for (const Level& lv : levels) {
      std::fprintf(stderr, "  level %.3f area %.4f dropoff %.2f\n", lv.height, lv.area,
                   DropoffFraction(g, cluster.cells, lv.height, sp, scratch));
    }
  }
  for (const Level& lv : levels) {
    if (lv.height <= min_level) continue;
    if (lv.height - base < sp.min_lower_height_m) continue;
    if (top - lv.height < sp.min_upper_height_m) continue;
    if (DropoffFraction(g, cluster.cells, lv.height, sp, scratch) < sp.min_dropoff_fraction) {
      continue;
    }
    std::vector<int> lower, upper;
    for (int c : cluster.cells) (g.height[c] <= lv.height + kCutTol ? lower : upper).push_back(c);
    {
      // The cut tolerance also gives the lower part the foot (the lowest
      // kCutTol) of what stands on the level. Where that object overhangs,
      // its foot lies outside everything the lower part shows below the
      // level, and would widen the lower footprint under the overhang (a
      // block judged stable under a top that hangs off it): steep cells
      // above the level there belong to the upper part.
      std::vector<int> below;
      for (int c : lower) {
        if (g.height[c] < lv.height - kCutTol) below.push_back(c);
      }
      const std::vector<cv::Point2f> hull = Footprint(g, below);
      if (hull.size() >= 3) {
        const InFootprint in_footprint(g, hull, sp.footprint_tol_m);
        std::vector<int> keep;
        for (int c : lower) {
          const bool foot = g.height[c] > lv.height + 0.003f && g.up[c] < 0.5f &&
                            !in_footprint(c);
          (foot ? upper : keep).push_back(c);
        }
        lower = std::move(keep);
      }
    }
    std::vector<std::vector<int>> comps = Components(g, lower, scratch);
    const int n_lower = static_cast<int>(comps.size());
    for (auto& u : Components(g, upper, scratch)) comps.push_back(std::move(u));
    const int n = static_cast<int>(comps.size());
    if (n < 2) continue;
    // Adjacency between components, and the cells of each lower component
    // that touch each upper one.
    std::vector<int> touch(n * n, 0);
    std::vector<std::vector<int>> seeds(n * n);
    ForEachComponentContact(g, comps, scratch, [&](int i, int j, int c, int q) {
      ++touch[i * n + j];
      ++touch[j * n + i];
      if (i < n_lower && j >= n_lower) seeds[i * n + j].push_back(c);
      if (j < n_lower && i >= n_lower) seeds[j * n + i].push_back(q);
    });
    UnionFind uf(n);
    std::vector<std::vector<int>> continuing(n);  // lower i -> upper parts it continues into
    // (Each component's colors, taken once for all its pairs.)
    std::vector<ColorStats> colors(static_cast<size_t>(n));
    std::vector<uint8_t> colors_ok(static_cast<size_t>(n), 0);
    auto color_of = [&](int k) -> const ColorStats& {
      if (!colors_ok[k]) colors[k] = ColorOf(g, comps[k], sp), colors_ok[k] = 1;
      return colors[k];
    };
    // An upper component whose side surface runs on, without a horizontal
    // step, to well below the level is one object with what it continues
    // into (a tall box beside a low one), not something standing on the
    // level. From each contact cell walk steepest-descent down the surface
    // (steep, smooth, on the tangent plane); most walks of a continuing side
    // get far below the level, those of a stacked object stop at its foot.
    auto steep_ok = [&](int c, int q) {
      if (!(g.up[q] < 0.5f) || !(g.n[c].dot(g.n[q]) > cos_continuous) || !g.Connected(c, q)) {
        return false;
      }
      const float zc = g.p[c].z();
      return std::abs(g.n[c].dot(g.p[q] - g.p[c])) < 0.003f + 0.003f * zc * zc;
    };
    for (int i = 0; i < n_lower; ++i) {
      for (int j = n_lower; j < n; ++j) {
        const std::vector<int>& sd = seeds[i * n + j];
        if (sd.empty()) continue;
        int walks = 0, far = 0;
        std::vector<float> turns;  // of the walks that get far (sp.continue_turn)
        for (int c0 : sd) {
          if (!(g.up[c0] < 0.5f)) continue;
          ++walks;
          int c = c0, below = -1;  // below: the walk's first cell under the level's band
          for (int step = 0; step < 200; ++step) {
            const auto [x, y] = g.ColRow(c);
            int best = -1;
            float best_h = g.height[c];
            for (int dy = -1; dy <= 1; ++dy) {
              for (int dx = -1; dx <= 1; ++dx) {
                const int xx = x + dx, yy = y + dy;
                if ((dx == 0 && dy == 0) || xx < 0 || yy < 0 || xx >= g.w || yy >= g.h) continue;
                const int q = yy * g.w + xx;
                if (scratch[q] != i || !(g.height[q] < best_h) || !steep_ok(c, q)) continue;
                best = q;
                best_h = g.height[q];
              }
            }
            if (best < 0) break;
            c = best;
            if (below < 0 && g.height[c] < lv.height - kCutTol) below = c;
          }
          if (g.height[c] < lv.height - kContinueBelow) {
            ++far;
            if (below >= 0) turns.push_back(HorizontalTurnDeg(g, c0, below));
          }
        }
        bool continues = walks > 0 && far * 2 > walks;
        // (One surface keeps its direction across the level; a box lying
        // yawed on another, its side above the other's face, turns by the
        // yaw between them.)
        float turn = 0.0f;
        if (continues && sp.continue_turn && !turns.empty()) {
          std::nth_element(turns.begin(), turns.begin() + static_cast<std::ptrdiff_t>(turns.size() / 2), turns.end());
          turn = turns[turns.size() / 2];
          continues = !(turn > sp.continue_max_turn_deg);  // (NaN: no turn known)
        }
        if (debug) {
          std::fprintf(stderr, "   pair L%d(%zu) U%d(%zu): touch %d walks %d far %d, median turn %.0f deg%s\n", i,
                       comps[i].size(), j, comps[j].size(), touch[i * n + j], walks, far, turn,
                       continues ? " -> same object" : (far * 2 > walks ? " -> turns: a face of another object" : ""));
        }
        if (continues) {
          uf.Unite(i, j);
          continuing[i].push_back(j);
          continue;
        }
        // Stacked, but one uniformly colored object with what it stands on
        // (a toy car's cabin on its body): the same color on both sides.
        if (sp.color_cues) {
          const ColorStats& cl = color_of(i);
          const ColorStats& cu = color_of(j);
          const bool same = IsUniform(cl, sp) && IsUniform(cu, sp) &&
                            (cl.mean - cu.mean).norm() < 0.5f * sp.color_step;
          if (debug) {
            std::fprintf(stderr, "   pair L%d U%d: colors %.3f apart, uniform %.2f/%.2f%s\n", i, j,
                         (cl.mean - cu.mean).norm(), cl.uniform, cu.uniform,
                         same ? " -> same object" : "");
          }
          if (same) uf.Unite(i, j);
        }
      }
    }
    // Slivers go to the neighbour they touch most.
    std::vector<int> sliver_of(static_cast<size_t>(n), -1);  // sliver -> that neighbour
    for (int i = 0; i < n; ++i) {
      if (AreaAtLeast(g, comps[i], sp.min_part_area_m2)) continue;
      int best = -1, best_t = 0;
      for (int j = 0; j < n; ++j) {
        if (j != i && touch[i * n + j] > best_t) best = j, best_t = touch[i * n + j];
      }
      if (best >= 0) uf.Unite(i, best), sliver_of[static_cast<size_t>(i)] = best;
    }
    for (int i = 0; i < n; ++i) {
      for (int c : comps[i]) scratch[c] = -1;
    }
    // A tall object continuing into a lower component may touch a low one
    // there: what lies outside the tall object's footprint (the convex hull
    // of its part above the level, grown by a tolerance) is another object.
    std::vector<std::vector<int>> extra;  // split off lower components
    for (int i = 0; i < n_lower; ++i) {
      if (continuing[i].empty()) continue;
      std::vector<int> above_cells;
      for (int j : continuing[i]) above_cells.insert(above_cells.end(), comps[j].begin(), comps[j].end());
      const std::vector<cv::Point2f> hull = Footprint(g, above_cells);
      std::vector<int> inside, outside;
      const InFootprint in_footprint(g, hull, sp.footprint_tol_m);
      for (int c : comps[i]) (in_footprint(c) ? inside : outside).push_back(c);
      if (inside.empty() || outside.empty()) continue;
      if (sp.footprint_slivers) {
        // A sliver that went to this lower component (cells of its surface
        // just over the cut: the noise on a face at the level's height)
        // lies where it does: outside the footprint it goes with the cells
        // it touches there, not with the tall object.
        for (int j = n_lower; j < n; ++j) {
          if (sliver_of[static_cast<size_t>(j)] != i || comps[j].empty()) continue;
          if (std::any_of(comps[j].begin(), comps[j].end(), [&](int c) { return in_footprint(c); })) continue;
          if (debug) std::fprintf(stderr, "   U%d: sliver of %zu cells outside the footprint: with L%d's cells there\n", j, comps[j].size(), i);
          outside.insert(outside.end(), comps[j].begin(), comps[j].end());
          comps[j].clear();
        }
      }
      std::vector<int> keep = std::move(inside);
      for (auto& o : Components(g, outside, scratch)) {
        if (AreaAtLeast(g, o, sp.min_level_area_m2) && AreaAtLeast(g, o, sp.min_part_area_m2)) {
          if (debug) std::fprintf(stderr, "   L%d: %zu cells outside the footprint of what continues into it -> own object\n", i, o.size());
          extra.push_back(std::move(o));
        } else {
          keep.insert(keep.end(), o.begin(), o.end());
        }
      }
      comps[i] = std::move(keep);
    }
    std::vector<int> root_to_part(n, -1);
    std::vector<Part> parts;
    std::vector<bool> has_lower;
    for (int i = 0; i < n; ++i) {
      const int r = uf.Find(i);
      if (root_to_part[r] < 0) {
        root_to_part[r] = static_cast<int>(parts.size());
        parts.emplace_back();
        has_lower.push_back(false);
      }
      const int pi = root_to_part[r];
      parts[pi].cells.insert(parts[pi].cells.end(), comps[i].begin(), comps[i].end());
      // (A lower sliver joined to an upper part does not make it a lower one.)
      if (i < n_lower && AreaAtLeast(g, comps[i], sp.min_part_area_m2)) has_lower[pi] = true;
    }
    for (auto& e : extra) {
      parts.emplace_back();
      parts.back().cells = std::move(e);
      parts.back().footprint_piece = true;
      has_lower.push_back(true);
    }
    if (debug) std::fprintf(stderr, "  cut at %.3f: %d comps (%d lower) -> %zu parts\n", lv.height, n, n_lower, parts.size());
    if (parts.size() < 2) continue;
    std::vector<Part> out;
    for (size_t i = 0; i < parts.size(); ++i) {
      if (!AreaAtLeast(g, parts[i].cells, sp.min_part_area_m2)) continue;  // isolated sliver
      parts[i].base_height = has_lower[i] ? base : lv.height;
      parts[i].undercut_base = has_lower[i] && cluster.undercut_base;
      const float next_min = has_lower[i] ? lv.height + 0.005f : -1e9f;
      for (auto& sub : SplitAtSupportLevels(g, parts[i], sp, scratch, depth + 1, next_min)) {
        sub.footprint_piece = sub.footprint_piece || parts[i].footprint_piece;
        out.push_back(std::move(sub));
      }
    }
    return out;
  }
  return {cluster};
}

bool ConcaveAcrossRows(const Grid& g, const std::vector<int>& cells, float dip_m,
                       std::vector<int>& scratch) {
  constexpr int kIn = -5;
  std::vector<int> lo(static_cast<size_t>(g.h), -1), hi(static_cast<size_t>(g.h), -1);
  for (int c : cells) {
    scratch[c] = kIn;
    const auto [x, y] = g.ColRow(c);
    if (lo[y] < 0 || x < lo[y]) lo[y] = x;
    if (x > hi[y]) hi[y] = x;
  }
  int rows = 0, dips = 0;
  for (int y = 0; y < g.h; ++y) {
    if (lo[y] < 0 || hi[y] - lo[y] < 4) continue;
    const int l = y * g.w + lo[y], r = y * g.w + hi[y], m = y * g.w + (lo[y] + hi[y]) / 2;
    if (scratch[m] != kIn) continue;
    ++rows;
    dips += g.p[m].norm() > 0.5f * (g.p[l].norm() + g.p[r].norm()) + dip_m;
  }
  for (int c : cells) scratch[c] = -1;
  return rows >= 3 && dips * 5 >= rows * 3;
}

namespace {

// The crease test looks crease_offset_m to either side of a cell, so it
// cannot tell what a strip narrower than that between two crease cells is:
// where two creases meet (a corner of a heap) the cells between them can
// leave a channel through which two pieces connect. A member cell between
// crease cells along its row or column, the gap (member cells only) at most
// `reach_at(c)` cells (crease_offset_m at the cell's depth) wide, becomes a
// crease cell when the cells `reach_at(c)` to either side across the gap
// differ in color by color_step (the second cue: a gap inside one object
// stays); returns how many did. (The gaps are found from the crease cells
// that start them: reach is at most kMaxCreaseReach, so only runs that short
// count.)
constexpr int kMaxCreaseReach = 8;  // (the crease test's reach, in cells, is clamped to 1..8)
template <typename ReachAt>
int CloseCreaseGaps(const Grid& g, const std::vector<int>& cells, const ReachAt& reach_at, int member,
                    int crease, float color_step, std::vector<int>& scratch) {
  if (g.chroma_ok.empty()) return 0;
  std::vector<int> closed;
  for (int s : cells) {
    if (scratch[s] != crease) continue;
    const auto [x, y] = g.ColRow(s);
    for (int d = 0; d < 2; ++d) {
      const int off = d == 0 ? 1 : g.w, pos = d == 0 ? x : y, len = d == 0 ? g.w : g.h;
      // (The member cells after s up to the next cell that is none: a gap
      // when that is a crease cell.)
      int run = 0;
      while (run <= kMaxCreaseReach && pos + run + 1 < len && scratch[s + (run + 1) * off] == member) ++run;
      if (run == 0 || run > kMaxCreaseReach || pos + run + 1 >= len || scratch[s + (run + 1) * off] != crease) continue;
      const int across = d == 0 ? g.w : 1, alen = d == 0 ? g.h : g.w;
      for (int j = 1; j <= run; ++j) {
        const int c = s + j * off;
        const int reach = reach_at(c);
        if (run > reach) continue;
        // (The cells the crease offset to either side across the gap: what
        // the gap would part. Only where their colors differ, as for a weak
        // crease.)
        const int apos = d == 0 ? y : x;
        if (apos - reach < 0 || apos + reach >= alen) continue;
        const int a = c - reach * across, b = c + reach * across;
        if (g.chroma_ok[a] && g.chroma_ok[b] && (g.chroma[a] - g.chroma[b]).norm() >= color_step) {
          closed.push_back(c);
        }
      }
    }
  }
  // (A cell in a gap along its row and along its column counts once.)
  std::sort(closed.begin(), closed.end());
  closed.erase(std::unique(closed.begin(), closed.end()), closed.end());
  for (int c : closed) scratch[c] = crease;
  return static_cast<int>(closed.size());
}

// SplitAtCreases; without `bases`, the parts' base heights and footprints
// are not set (only how many parts there are is wanted).
std::vector<Part> SplitAtCreasesImpl(const Grid& g, const Part& cluster, const SplitParams& sp,
                                     std::vector<int>& scratch, bool bases) {
  if (!sp.crease_cues || cluster.cells.size() < 64) return {cluster};
  // (Too small to hold two pieces: nothing to look for.)
  if (!AreaAtLeast(g, cluster.cells, 2 * sp.min_crease_piece_area_m2)) return {cluster};
  const std::vector<int>& cells = cluster.cells;
  constexpr int kMember = -2, kCrease = -4;
  for (int c : cells) scratch[c] = kMember;
  auto member = [&](int q) {
    const int v = scratch[q];
    return (v == kMember) | (v == kCrease);  // (no branch)
  };
  const bool color = !g.chroma_ok.empty();
  const float cell_m = static_cast<float>(g.step) / static_cast<float>(g.fx);  // per metre of depth
  // The crease tests of earlier calls (the footprint joins test pieces'
  // unions again), valid for these parameters.
  const float memo_params[Grid::CreaseMemo::kParams] = {sp.crease_offset_m, sp.cos_crease,
                                                        sp.cos_weak_crease, sp.crease_dip_m,
                                                        sp.crease_dip_z2, sp.color_step};
  if (g.crease_memo.bits.size() != static_cast<size_t>(g.size()) ||
      !std::equal(memo_params, memo_params + Grid::CreaseMemo::kParams, g.crease_memo.params)) {
    g.crease_memo.bits.assign(static_cast<size_t>(g.size()), 0);
    std::copy(memo_params, memo_params + Grid::CreaseMemo::kParams, g.crease_memo.params);
  }
  uint8_t* const memo = g.crease_memo.bits.data();
  // 1. Crease cells: concave creases (four grid directions) and depth
  // discontinuities (right and down neighbours).
  int n_crease = 0, n_jump = 0;
  // The crease cells, in the order found (the bands grow from them), and
  // the grown ones.
  thread_local std::vector<int> creased_buf;
  if (creased_buf.size() < cells.size()) creased_buf.resize(cells.size());
  int* const creased = creased_buf.data();
  static constexpr int kDirs[4][2] = {{1, 0}, {0, 1}, {1, 1}, {1, -1}};
  // How many cells crease_offset_m spans at cell c's depth (clamped to
  // 1..kMaxCreaseReach); per cell (in the order of `cells`) with its grid
  // position, for both passes.
  auto reach_at = [&](int c) {
    return RoundedClamp(sp.crease_offset_m / (g.p[c].z() * cell_m), 1, kMaxCreaseReach);
  };
  struct Reach {
    int x, y, cells;
  };
  thread_local std::vector<Reach> reach_buf;
  reach_buf.resize(cells.size());
  Reach* const reach_of = reach_buf.data();  // (a thread_local's address looked up once)
  // (Taken for all cells first: the crease tests' partner addresses then
  // wait on no division.)
  for (size_t k = 0; k < cells.size(); ++k) {
    const int c = cells[k];
    const auto [x, y] = g.ColRow(c);
    reach_of[k] = {x, y, reach_at(c)};
  }
  for (size_t k = 0; k < cells.size(); ++k) {
    const int c = cells[k];
    const Eigen::Vector3f& pc = g.p[c];
    const float z = pc.z();
    const int x = reach_of[k].x, y = reach_of[k].y;
    const int r = std::max(2, reach_of[k].cells);
    const float min_dip = sp.crease_dip_m + sp.crease_dip_z2 * z * z;
    // (Inside the grid by r on every side: every direction's partners are.)
    const bool inside = x >= r && x + r < g.w && y >= r && y + r < g.h;
    // (Whether c lies on a crease between its partners a and b: the cell's
    // own geometry, whatever the cluster; memo keeps the answer.)
    auto crease = [&](int a, int b) {
      const Eigen::Vector3f& na = g.n[a];
      const Eigen::Vector3f& nb = g.n[b];
      const float cs = na.dot(nb);  // (NaN normals fail every test below)
      if (!(cs < sp.cos_weak_crease)) return false;
      if (!((na - nb).dot(g.p[a] - g.p[b]) < 0)) return false;  // convex (or NaN)
      Eigen::Vector3f nm = na + nb;
      const float len = nm.norm();
      if (!(len > 1e-3f)) return false;
      if (!((0.5f * (g.p[a] + g.p[b]) - pc).dot(nm) > min_dip * len)) return false;  // not behind the chord
      return cs < sp.cos_crease ||
             (color && g.chroma_ok[a] && g.chroma_ok[b] && (g.chroma[a] - g.chroma[b]).norm() >= sp.color_step);
    };
    bool on = false;
    for (int di = 0; di < 4; ++di) {
      const int dx = kDirs[di][0], dy = kDirs[di][1];
      if (!inside) {
        const int xa = x - r * dx, ya = y - r * dy, xb = x + r * dx, yb = y + r * dy;
        if (xa < 0 || xb < 0 || xa >= g.w || xb >= g.w || ya < 0 || yb < 0 || ya >= g.h || yb >= g.h) {
          continue;
        }
      }
      const int off = r * (dy * g.w + dx);
      const int a = c - off, b = c + off;
      if (!member(a) || !member(b)) continue;
      const uint8_t tested = static_cast<uint8_t>(1u << di), found = static_cast<uint8_t>(16u << di);
      uint8_t& m = memo[c];
      if (!(m & tested)) m |= tested | (crease(a, b) ? found : 0);
      if (m & found) {
        on = true;
        break;
      }
    }
    if (on) {
      scratch[c] = kCrease;
      creased[n_crease++] = c;
    }
  }
  // The squared step from each cell to the next cell right of it and below
  // it (kDirs[0], kDirs[1]), -1 where that one is outside the grid or the
  // cluster: the discontinuity test's steps and the walks beside them read
  // these (the same differences, so the same values).
  thread_local std::vector<float> next_buf[2];
  for (auto& v : next_buf) {
    if (v.size() < static_cast<size_t>(g.size())) v.resize(static_cast<size_t>(g.size()));
  }
  float* const next2[2] = {next_buf[0].data(), next_buf[1].data()};
  // (Which cells have a step that is not clearly short, either way: the
  // test below skips all others at its first two checks. Their indices in
  // `cells`, in its order.)
  thread_local std::vector<uint32_t> long_buf;
  if (long_buf.size() < cells.size()) long_buf.resize(cells.size());
  uint32_t* const long_k = long_buf.data();
  size_t n_long = 0;
  for (size_t k = 0; k < cells.size(); ++k) {
    const int c = cells[k];
    const int x = reach_of[k].x, y = reach_of[k].y;
    const float s0 = x + 1 < g.w && member(c + 1) ? (g.p[c + 1] - g.p[c]).squaredNorm() : -1.0f;
    const float s1 = y + 1 < g.h && member(c + g.w) ? (g.p[c + g.w] - g.p[c]).squaredNorm() : -1.0f;
    next2[0][c] = s0;
    next2[1][c] = s1;
    const float z = g.p[c].z();
    const float min_step = sp.depth_step_z2 * z * z;
    const float clearly_short = 0.999f * min_step * min_step;
    long_k[n_long] = static_cast<uint32_t>(k);
    n_long += (!(s0 < 0) & !(s0 < clearly_short)) | (!(s1 < 0) & !(s1 < clearly_short));
  }
  for (size_t i = 0; i < n_long; ++i) {
    const size_t k = long_k[i];
    const int c = cells[k];
    const int x = reach_of[k].x, y = reach_of[k].y;
    const float z = g.p[c].z();
    const float min_step = sp.depth_step_z2 * z * z;
    // (A step is the norm of the difference, sqrt of its squared norm: one
    // whose squared norm is clearly below min_step^2 is none, without the
    // root.)
    const float clearly_short = 0.999f * min_step * min_step;
    // The steps beside it are looked for within crease_offset_m on either
    // side: a surface seen at a grazing angle is measured as a staircase
    // (the sensor's depth quantization), one long step every few cells with
    // flat treads between; its next riser lies within that reach, while
    // the surfaces on both sides of a real discontinuity are smooth.
    const int reach = reach_of[k].cells;
    for (int k2 = 0; k2 < 2; ++k2) {
      const float* const next = next2[k2];
      const float step2 = next[c];
      if (step2 < 0) continue;  // (no neighbour that way in the cluster)
      if (step2 < clearly_short) continue;
      const float step = std::sqrt(step2);
      if (!(step > min_step)) continue;
      const int off = k2 == 0 ? 1 : g.w;
      const int q = c + off;
      // The steps beside it, on a continuous surface about as long (the
      // longest: the root of the largest squared norm), along the members
      // of the cluster: from c backwards (a step b -> b + off is next[b]),
      // and from q onwards (next[a] until one leaves the cluster).
      float beside2 = 0;
      int n_beside = 0;
      const int back = std::min(reach, k2 == 0 ? x : y);  // (within the grid)
      for (int j = 0, a = c; j < back; ++j) {
        const int b2 = a - off;
        if (!member(b2)) break;
        beside2 = std::max(beside2, next[b2]);
        ++n_beside;
        a = b2;
      }
      for (int j = 0, a = q; j < reach; ++j) {
        const float s2 = next[a];
        if (s2 < 0) break;
        beside2 = std::max(beside2, s2);
        ++n_beside;
        a += off;
      }
      if (n_beside == 0 || !(step > sp.depth_step_ratio * std::sqrt(beside2))) continue;
      for (int e : {c, q}) {
        if (scratch[e] == kCrease) continue;
        scratch[e] = kCrease;
        creased[n_crease + n_jump++] = e;
      }
    }
  }
  auto restore = [&]() {
    for (int c : cells) scratch[c] = -1;
  };
  if (n_crease + n_jump == 0) {
    restore();
    return {cluster};
  }
  // A crease found on a cell or two less leaks: the band is grown by
  // crease_grow cells (each time the members beside the cells it holds,
  // found from the cells added last).
  int n_marked = n_crease + n_jump;  // (creased[0, n_marked): every cell at most once)
  for (int k = 0, from = 0; k < sp.crease_grow; ++k) {
    constexpr int kGrown = -8;
    const int to = n_marked;
    for (int i = from; i < to; ++i) {
      const std::array<int, 4> nb = g.Neighbours4(creased[i]);
      for (int q : nb) {
        if (q >= 0 && scratch[q] == kMember) scratch[q] = kGrown, creased[n_marked++] = q;
      }
    }
    for (int i = to; i < n_marked; ++i) scratch[creased[i]] = kCrease;
    from = to;
  }
  int n_closed = 0;
  if (sp.close_crease_gaps) n_closed = CloseCreaseGaps(g, cells, reach_at, kMember, kCrease, sp.color_step, scratch);
  // 2. Pieces: connected components of the other cells.
  std::vector<int> open;
  open.reserve(cells.size());
  for (int c : cells)
    if (scratch[c] == kMember) open.push_back(c);
  const std::vector<std::vector<int>> comps = Components(g, open, scratch);
  std::vector<int> piece_of(comps.size(), -1);
  int n_pieces = 0;
  for (size_t i = 0; i < comps.size(); ++i) {
    if (AreaAtLeast(g, comps[i], sp.min_crease_piece_area_m2)) piece_of[i] = n_pieces++;
  }
  if (sp.trace) {
    std::fprintf(stderr, "creases: %zu cells base %.3f: %d crease, %d depth-step cells, %zu pieces, %d large\n",
                 cells.size(), cluster.base_height, n_crease, n_jump, comps.size(), n_pieces);
    if (n_closed > 0) std::fprintf(stderr, "  %d cells close gaps between crease cells\n", n_closed);
  }
  if (n_pieces < 2 || ConcaveAcrossRows(g, cells, 0.005f, scratch)) {
    if (sp.trace && n_pieces >= 2) std::fprintf(stderr, "  concave across its rows (a vessel's inside): whole\n");
    restore();
    return {cluster};
  }
  // (ConcaveAcrossRows reset the scratch: relabel.)
  constexpr int kFree = -6;
  for (int c : cells) scratch[c] = kFree;
  std::vector<Part> out(static_cast<size_t>(n_pieces));
  std::vector<int> queue;
  queue.reserve(cells.size());
  for (size_t i = 0; i < comps.size(); ++i) {
    if (piece_of[i] < 0) continue;
    for (int c : comps[i]) {
      scratch[c] = piece_of[i];
      queue.push_back(c);
    }
  }
  // 3. Grow the pieces over the crease cells and small pieces, nearest first.
  for (size_t head = 0; head < queue.size(); ++head) {
    const int c = queue[head];
    const int id = scratch[c];
    const std::array<int, 4> nb = g.Neighbours4(c);
    for (int q : nb) {
      if (q < 0 || scratch[q] != kFree || !g.Connected(c, q)) continue;
      scratch[q] = id;
      queue.push_back(q);
    }
  }
  // (Cells the growth did not reach, across a step wider than the cluster
  // threshold of Grid::Connected, go to the largest piece.)
  int largest = -1;
  for (size_t i = 0; i < comps.size(); ++i) {
    if (piece_of[i] >= 0 && (largest < 0 || comps[i].size() > comps[static_cast<size_t>(largest)].size())) {
      largest = static_cast<int>(i);
    }
  }
  for (int c : cells) {
    const int id = scratch[c] >= 0 ? scratch[c] : piece_of[static_cast<size_t>(largest)];
    out[static_cast<size_t>(id)].cells.push_back(c);
  }
  // 4. The convexity of each cut at the scale of objects: two pieces whose
  // surfaces within crease_patch_m of their shared boundary (mean normal,
  // centroid) meet at a clearly convex edge (normals more than the weak
  // angle apart, (n_p - n_q) . (c_p - c_q) > 0) are one object whose
  // small-scale crease is a detail (a lid recessed in its rim, a seam).
  if (out.size() > 1) {
    const int np = static_cast<int>(out.size());
    for (int k = 0; k < np; ++k) {
      for (int c : out[static_cast<size_t>(k)].cells) scratch[c] = k;
    }
    // Contact cells of each piece, per neighbouring piece.
    std::vector<std::vector<int>> seeds(static_cast<size_t>(np * np));
    for (int k = 0; k < np; ++k) {
      for (int c : out[static_cast<size_t>(k)].cells) {
        const std::array<int, 4> nb = g.Neighbours4(c);
        for (int q : nb) {
          if (q >= 0 && scratch[q] >= 0 && scratch[q] != k) {
            seeds[static_cast<size_t>(k * np + scratch[q])].push_back(c);
            break;
          }
        }
      }
    }
    // Mean normal and centroid of piece k's cells within the patch radius
    // of its seeds (a breadth-first walk inside the piece).
    auto patch = [&](int k, const std::vector<int>& sd, Eigen::Vector3f& n, Eigen::Vector3f& ctr) {
      std::vector<std::pair<int, int>> q;  // cell, steps
      constexpr int kSeen = -7;
      for (int c : sd) {
        if (scratch[c] == k) scratch[c] = kSeen, q.emplace_back(c, 0);
      }
      const float z = g.p[sd.front()].z();
      const int r = std::max(2, static_cast<int>(sp.crease_patch_m / (z * cell_m)));
      n.setZero();
      ctr.setZero();
      int nn = 0;
      for (size_t h = 0; h < q.size(); ++h) {
        const int c = q[h].first;
        ctr += g.p[c];
        if (std::isfinite(g.n[c].x())) n += g.n[c], ++nn;
        if (q[h].second >= r) continue;
        const std::array<int, 4> nb = g.Neighbours4(c);
        for (int o : nb) {
          if (o >= 0 && scratch[o] == k) scratch[o] = kSeen, q.emplace_back(o, q[h].second + 1);
        }
      }
      for (const auto& e : q) scratch[e.first] = k;
      ctr /= static_cast<float>(q.size());
      const float len = n.norm();
      if (nn < 8 || !(len > 0)) return false;
      n /= len;
      return true;
    };
    std::vector<int> parent(static_cast<size_t>(np));
    std::iota(parent.begin(), parent.end(), 0);
    auto find = [&](int a) {
      while (parent[static_cast<size_t>(a)] != a) a = parent[static_cast<size_t>(a)];
      return a;
    };
    for (int a = 0; a < np; ++a) {
      for (int b = a + 1; b < np; ++b) {
        const auto& sa = seeds[static_cast<size_t>(a * np + b)];
        const auto& sb = seeds[static_cast<size_t>(b * np + a)];
        if (sa.size() < 4 || sb.size() < 4) continue;
        Eigen::Vector3f na, ca, nb, cb;
        if (!patch(a, sa, na, ca) || !patch(b, sb, nb, cb)) continue;
        const float cs = na.dot(nb);
        const float convexity = (na - nb).dot(ca - cb);
        const bool convex = cs < sp.cos_convex_patch && convexity > 0;
        if (sp.trace) {
          std::fprintf(stderr, "  pieces %d|%d: %zu/%zu contact cells, patch normals %.0f deg apart, %s\n", a, b,
                       sa.size(), sb.size(), std::acos(std::clamp(cs, -1.0f, 1.0f)) * 180.0f / static_cast<float>(M_PI),
                       convex ? "convex: one object" : "concave or parallel: cut");
        }
        if (convex) parent[static_cast<size_t>(find(a))] = find(b);
      }
    }
    std::vector<Part> joined;
    std::vector<int> slot(static_cast<size_t>(np), -1);
    for (int k = 0; k < np; ++k) {
      const int r = find(k);
      if (slot[static_cast<size_t>(r)] < 0) slot[static_cast<size_t>(r)] = static_cast<int>(joined.size()), joined.emplace_back();
      Part& j = joined[static_cast<size_t>(slot[static_cast<size_t>(r)])];
      j.cells.insert(j.cells.end(), out[static_cast<size_t>(k)].cells.begin(), out[static_cast<size_t>(k)].cells.end());
    }
    out = std::move(joined);
  }
  // 5. A piece set into another (a recessed lid inside its rim, an inset
  // panel) is part of it: most of its outline borders that piece, and
  // there it is hardly ever nearer to the camera than its neighbour.
  // Merged into the neighbour, in order of size (smallest first).
  for (bool merged = true; merged && out.size() > 1;) {
    merged = false;
    for (size_t k = 0; k < out.size(); ++k) {
      for (int c : out[k].cells) scratch[c] = static_cast<int>(k);
    }
    std::vector<size_t> order(out.size());
    std::iota(order.begin(), order.end(), size_t{0});
    std::sort(order.begin(), order.end(),
              [&](size_t a, size_t b) { return out[a].cells.size() < out[b].cells.size(); });
    for (size_t k : order) {
      int outline = 0;
      std::vector<int> contact(out.size(), 0), nearer(out.size(), 0);
      for (int c : out[k].cells) {
        const std::array<int, 4> nb = g.Neighbours4(c);
        int other = -1;
        bool edge = false;
        for (int q : nb) {
          if (q >= 0 && scratch[q] == static_cast<int>(k)) continue;
          edge = true;
          if (q >= 0 && scratch[q] >= 0) other = scratch[q];
        }
        if (!edge) continue;
        ++outline;
        if (other < 0) continue;
        ++contact[static_cast<size_t>(other)];
        // (Nearest other neighbour's depth along the ray.)
        float z_other = 1e9f;
        for (int q : nb) {
          if (q >= 0 && scratch[q] == other) z_other = std::min(z_other, g.p[q].norm());
        }
        const float z = g.p[c].norm();
        nearer[static_cast<size_t>(other)] += g.p[c].norm() + sp.depth_step_z2 * z * z < z_other;
      }
      size_t best = k;
      for (size_t j = 0; j < out.size(); ++j) {
        if (j != k && (best == k || contact[j] > contact[best])) best = j;
      }
      if (best == k || !(contact[best] >= 0.6f * static_cast<float>(outline)) ||
          !(nearer[best] <= 0.2f * static_cast<float>(contact[best]))) {
        continue;
      }
      if (sp.trace) {
        std::fprintf(stderr, "  piece of %zu cells set into one of %zu (%d of %d outline cells, %d nearer): merged\n",
                     out[k].cells.size(), out[best].cells.size(), contact[best], outline, nearer[best]);
      }
      out[best].cells.insert(out[best].cells.end(), out[k].cells.begin(), out[k].cells.end());
      out.erase(out.begin() + static_cast<std::ptrdiff_t>(k));
      merged = true;
      break;
    }
  }
  restore();
  if (out.size() < 2) return {cluster};
  if (!bases && !sp.trace) return out;  // (the trace prints the bases)
  // 6. Bases: a piece whose lowest points lie on the top of another under
  // it stands on that one.
  struct Ext {
    float x0, x1, y0, y1, bottom, top;
  };
  std::vector<Ext> ext(out.size());
  auto quantiles = [](std::vector<float>& v, float& lo, float& hi) {
    std::tie(lo, hi) = ValuesAtRanks(v.data(), v.size(), v.size() * 2 / 100, v.size() * 98 / 100);
  };
  for (size_t k = 0; k < out.size(); ++k) {
    std::vector<float> xs, ys, hs;
    for (int c : out[k].cells) {
      const Eigen::Vector3f q = g.support_T_camera * g.p[c];
      xs.push_back(q.x());
      ys.push_back(q.y());
      hs.push_back(g.height[c]);
    }
    quantiles(xs, ext[k].x0, ext[k].x1);
    quantiles(ys, ext[k].y0, ext[k].y1);
    quantiles(hs, ext[k].bottom, ext[k].top);
  }
  constexpr float kRaised = 0.01f;       // above the cluster's base by more: stands on something
  constexpr float kOverlap = 0.3f;       // of the smaller footprint
  size_t biggest = 0;
  for (size_t k = 0; k < out.size(); ++k) {
    if (out[k].cells.size() > out[biggest].cells.size()) biggest = k;
  }
  for (size_t k = 0; k < out.size(); ++k) {
    Part& p = out[k];
    p.base_height = cluster.base_height;
    p.undercut_base = cluster.undercut_base;
    if (k == biggest) p.min_footprint = cluster.min_footprint;
    const Ext& e = ext[k];
    if (!(e.bottom > cluster.base_height + kRaised)) continue;
    float best_top = -1e9f;
    for (size_t j = 0; j < out.size(); ++j) {
      const Ext& f = ext[j];
      if (j == k || !(f.bottom < e.bottom) || std::abs(e.bottom - f.top) > sp.rest_tol_m) continue;
      const float ox = std::min(e.x1, f.x1) - std::max(e.x0, f.x0);
      const float oy = std::min(e.y1, f.y1) - std::max(e.y0, f.y0);
      const float smaller = std::min((e.x1 - e.x0) * (e.y1 - e.y0), (f.x1 - f.x0) * (f.y1 - f.y0));
      if (!(ox > 0 && oy > 0) || ox * oy < kOverlap * smaller) continue;
      best_top = std::max(best_top, f.top);
    }
    if (best_top > -1e9f) {
      p.base_height = std::min(best_top, e.bottom);
      p.undercut_base = false;
    }
  }
  if (sp.trace) {
    for (size_t k = 0; k < out.size(); ++k) {
      std::fprintf(stderr, "  piece %zu: %zu cells height %.3f-%.3f base %.3f\n", k, out[k].cells.size(),
                   ext[k].bottom, ext[k].top, out[k].base_height);
    }
  }
  return out;
}

}  // namespace

std::vector<Part> SplitAtCreases(const Grid& g, const Part& cluster, const SplitParams& sp,
                                 std::vector<int>& scratch) {
  return SplitAtCreasesImpl(g, cluster, sp, scratch, true);
}

size_t CreasePartCount(const Grid& g, const Part& cluster, const SplitParams& sp,
                       std::vector<int>& scratch) {
  return SplitAtCreasesImpl(g, cluster, sp, scratch, false).size();
}

float StandsOnFace(const Grid& g, const std::vector<Eigen::Vector2f>& cells_xy,
                   const std::vector<int>& under, float level, float face_tol_m, float cos_horizontal,
                   float min_face_area_m2, float footprint_tol_m, float enough, float* face_area) {
  // The face: cells of `under` within face_tol_m of the level, their normals
  // within the horizontal angle of the plane's.
  float area = 0;
  for (int c : under) {
    if (std::abs(g.height[c] - level) <= face_tol_m && g.up[c] > cos_horizontal) area += g.CellArea(c);
  }
  if (face_area != nullptr) *face_area = area;
  if (!(area >= min_face_area_m2) || cells_xy.empty()) return 0.0f;
  const std::vector<cv::Point2f> hull = Footprint(g, under);
  if (hull.size() < 3) return 0.0f;
  float x0 = hull[0].x, x1 = x0, y0 = hull[0].y, y1 = y0;
  for (const cv::Point2f& v : hull) {
    x0 = std::min(x0, v.x), x1 = std::max(x1, v.x);
    y0 = std::min(y0, v.y), y1 = std::max(y1, v.y);
  }
  x0 -= footprint_tol_m, x1 += footprint_tol_m, y0 -= footprint_tol_m, y1 += footprint_tol_m;
  const size_t need = static_cast<size_t>(std::ceil(enough * static_cast<float>(cells_xy.size())));
  size_t in = 0;
  for (const Eigen::Vector2f& q : cells_xy) {
    if (q.x() < x0 || q.x() > x1 || q.y() < y0 || q.y() > y1) continue;  // (outside the grown hull's box)
    in += cv::pointPolygonTest(hull, cv::Point2f(q.x(), q.y()), true) >= -footprint_tol_m;
    if (need > 0 && in >= need) break;  // (enough: no need to count on)
  }
  return static_cast<float>(in) / static_cast<float>(cells_xy.size());
}

namespace {

// The value at rank k < n of a[0, n) sorted (the one std::nth_element puts
// there), by quickselect with a three-way partition that does not branch on
// the values (std::nth_element's compare-and-branch mispredicts about every
// other value on unordered data): each round writes every value to the
// values below the pivot (in place, a[0, nl)) and to those above it
// (tmp[0, ng)), and goes on in the side holding rank k, or returns the
// pivot when k falls among the values equal to it. The pivot is the median
// of the first, middle and last value, one of the values: every round drops
// at least it. a is overwritten; tmp holds n floats. After 2 log2(n) + 8
// rounds (an unlucky order) std::nth_element selects in what is left. For
// values without NaN (a NaN is neither below nor above a pivot); of -0 and
// +0 at rank k either may come back (they compare equal).
float SelectRank(float* a, float* tmp, size_t n, size_t k) {
  constexpr size_t kSmall = 16;
  int rounds = 8;
  for (size_t m = n; m > 1; m >>= 1) rounds += 2;
  while (n > kSmall) {
    if (--rounds < 0) {
      std::nth_element(a, a + k, a + n);
      return a[k];
    }
    const float x = a[0], y = a[n / 2], z = a[n - 1];
    const float p = std::max(std::min(x, y), std::min(std::max(x, y), z));
    size_t nl = 0, ng = 0;
    for (size_t i = 0; i < n; ++i) {
      const float v = a[i];  // (read before a[nl], nl <= i, is written)
      a[nl] = v;
      nl += v < p;
      tmp[ng] = v;
      ng += p < v;
    }
    if (k < nl) {
      n = nl;
    } else if (k < n - ng) {
      return p;
    } else {
      k -= n - ng;
      n = ng;
      std::swap(a, tmp);
    }
  }
  for (size_t i = 1; i < n; ++i) {  // (insertion sort of the few left)
    const float v = a[i];
    size_t j = i;
    for (; j > 0 && v < a[j - 1]; --j) a[j] = a[j - 1];
    a[j] = v;
  }
  return a[k];
}

}  // namespace

// Ranks near the ends (the 1-2 % and 98-99 % used here) of many values: a
// strided sample of v (about n / 64 values) gives for each rank a bound a
// few sample ranks beyond it; one pass collects the values up to the lo
// bound and from the hi bound on, and each rank is selected among those
// few. A bound that holds too few values (a sample unlike the whole), ranks
// far from the ends or few values (below 512) select in a copy of all of v:
// the same elements either way.
std::pair<float, float> ValuesAtRanks(const float* v, size_t n, size_t r_lo, size_t r_hi) {
  if (n == 0) return {0.0f, 0.0f};
  const size_t rank[2] = {r_lo, r_hi};
  thread_local std::vector<float> buf_lo, buf_hi, buf_tmp;  // (reused: no allocation per call)
  if (buf_tmp.size() < n) buf_tmp.resize(n);
  float* const tmp = buf_tmp.data();
  auto select_all = [&]() {
    buf_lo.assign(v, v + n);
    const float out_lo = SelectRank(buf_lo.data(), tmp, n, rank[0]);
    buf_lo.assign(v, v + n);
    return std::pair<float, float>(out_lo, SelectRank(buf_lo.data(), tmp, n, rank[1]));
  };
  constexpr size_t kSmall = 512, kMaxSample = 256;
  if (n < kSmall) return select_all();
  // A sample of about n / 64 (a power of two, 32 to kMaxSample); each bound
  // lies 4 + 2 sqrt(e) sample ranks beyond the rank's expected sample rank e.
  size_t m = 32, log2_m = 5;
  while (m < kMaxSample && m * 64 < n) m *= 2, ++log2_m;
  const size_t above = n - 1 - rank[1];  // values after the hi rank
  auto bound = [](size_t e) { return e + 4 + static_cast<size_t>(2.0 * std::sqrt(static_cast<double>(e))); };
  const size_t j_lo = bound(rank[0] * m / n), j_hi = bound(above * m / n);
  if (j_lo >= m / 4 || j_hi >= m / 4) return select_all();  // (ranks far from the ends)
  float sample[kMaxSample], sample2[kMaxSample];
  for (size_t i = 0; i < m; ++i) sample[i] = sample2[i] = v[(i * n) >> log2_m];  // (i * n / m)
  const float t_lo = SelectRank(sample, tmp, m, j_lo);
  const float t_hi = SelectRank(sample2, tmp, m, m - 1 - j_hi);
  if (buf_lo.size() < n) buf_lo.resize(n);
  if (buf_hi.size() < n) buf_hi.resize(n);
  float* const a = buf_lo.data();
  float* const b = buf_hi.data();
  size_t na = 0, nb = 0;
  auto keep = [&](size_t i0, size_t i1) {
    for (size_t i = i0; i < i1; ++i) {
      const float x = v[i];  // (branchless: every value written, kept when beyond a bound)
      a[na] = x;
      na += x <= t_lo;
      b[nb] = x;
      nb += x >= t_hi;
    }
  };
#if defined(__SSE2__)
  // Four values at a time compared with both bounds; only a group with one
  // beyond a bound is written (the same values kept, in the same order: a
  // NaN is beyond neither either way). Most groups hold none.
  const __m128 lo4 = _mm_set1_ps(t_lo), hi4 = _mm_set1_ps(t_hi);
  size_t i = 0;
  for (; i + 4 <= n; i += 4) {
    const __m128 x4 = _mm_loadu_ps(v + i);
    const __m128 beyond = _mm_or_ps(_mm_cmple_ps(x4, lo4), _mm_cmpge_ps(x4, hi4));
    if (_mm_movemask_ps(beyond) != 0) keep(i, i + 4);
  }
  keep(i, n);
#else
  keep(0, n);
#endif
  // The na smallest values of v are a[0, na) (all others exceed t_lo), the
  // nb largest b[0, nb).
  if (na <= rank[0] || nb <= above) return select_all();
  const float out_lo = SelectRank(a, tmp, na, rank[0]);
  return {out_lo, SelectRank(b, tmp, nb, nb - 1 - above)};
}

float HorizontalTurnDeg(const Grid& g, int a, int b) {
  const Eigen::Vector3f up = g.support_T_camera.linear().row(2).transpose();
  const Eigen::Vector3f ha = g.n[a] - g.n[a].dot(up) * up, hb = g.n[b] - g.n[b].dot(up) * up;
  const float la = ha.norm(), lb = hb.norm();
  if (!(la > 1e-3f) || !(lb > 1e-3f)) return std::numeric_limits<float>::quiet_NaN();
  return std::acos(std::clamp(ha.dot(hb) / (la * lb), -1.0f, 1.0f)) * 180.0f / static_cast<float>(M_PI);
}

}  // namespace scenekb::perception::seg
