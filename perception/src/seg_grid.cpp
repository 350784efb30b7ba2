#include "seg_grid.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <numeric>

#include <opencv2/imgproc.hpp>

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

void ComputeNormals(Grid& g, int radius, float max_depth_change) {
  const int w = g.w, h = g.h;
  cv::Mat xyz(h, w, CV_32FC3), mask(h, w, CV_32FC1);
  for (int i = 0; i < w * h; ++i) {
    const bool ok = g.valid[i] != 0;
    cv::Vec3f& v = xyz.at<cv::Vec3f>(i / w, i % w);
    v = ok ? cv::Vec3f(g.p[i].x(), g.p[i].y(), g.p[i].z()) : cv::Vec3f(0, 0, 0);
    mask.at<float>(i / w, i % w) = ok ? 1.0f : 0.0f;
  }
  const int k = 2 * radius + 1;
  cv::Mat sum, cnt;
  cv::boxFilter(xyz, sum, CV_32F, cv::Size(k, k), cv::Point(-1, -1), false, cv::BORDER_CONSTANT);
  cv::boxFilter(mask, cnt, CV_32F, cv::Size(k, k), cv::Point(-1, -1), false, cv::BORDER_CONSTANT);
  const float min_cnt = 0.5f * static_cast<float>(k * k);
  std::vector<Eigen::Vector3f> sm(static_cast<size_t>(w) * h);
  std::vector<uint8_t> sm_ok(static_cast<size_t>(w) * h, 0);
  for (int y = 0; y < h; ++y) {
    const cv::Vec3f* sr = sum.ptr<cv::Vec3f>(y);
    const float* cr = cnt.ptr<float>(y);
    for (int x = 0; x < w; ++x) {
      const int i = y * w + x;
      if (!g.valid[i] || cr[x] < min_cnt) continue;
      sm[i] = Eigen::Vector3f(sr[x][0], sr[x][1], sr[x][2]) / cr[x];
      sm_ok[i] = 1;
    }
  }
  const float nan = std::numeric_limits<float>::quiet_NaN();
  g.n.assign(static_cast<size_t>(w) * h, Eigen::Vector3f(nan, nan, nan));
  const int r = std::max(1, radius / 2);
  // A depth jump between the cell and its difference partners is an
  // occluding edge: no normal there.
  for (int y = radius; y < h - radius; ++y) {
    for (int x = radius; x < w - radius; ++x) {
      const int i = y * w + x;
      if (!sm_ok[i]) continue;
      const int l = i - r, rr = i + r, u = i - r * w, d = i + r * w;
      if (!sm_ok[l] || !sm_ok[rr] || !sm_ok[u] || !sm_ok[d]) continue;
      const float z = g.p[i].z();
      const float lim = max_depth_change * z * static_cast<float>(r);
      const int probes[4] = {l, rr, u, d};
      bool edge = false;
      for (int q : probes) edge = edge || !g.valid[q] || std::abs(g.p[q].z() - z) > lim;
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
      const int x = c % g.w, y = c / g.w;
      const int nb[4] = {x > 0 ? c - 1 : -1, x + 1 < g.w ? c + 1 : -1, y > 0 ? c - g.w : -1,
                         y + 1 < g.h ? c + g.w : -1};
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
  for (int c : cells) {
    if (!(g.up[c] > sp.cos_horizontal)) continue;
    const int b = static_cast<int>((g.height[c] - base) / kBin) + 1;
    if (b < 0 || b >= nbins) continue;
    const float a = g.CellArea(c);
    area[b] += a;
    sum_h[b] += a * g.height[c];
  }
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
    const int x = c % g.w, y = c / g.w;
    bool edge = false;
    const int nb[4] = {x > 0 ? c - 1 : -1, x + 1 < g.w ? c + 1 : -1, y > 0 ? c - g.w : -1,
                       y + 1 < g.h ? c + g.w : -1};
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

struct UnionFind {
  std::vector<int> parent;
  explicit UnionFind(int n) : parent(n) { std::iota(parent.begin(), parent.end(), 0); }
  int Find(int a) {
    while (parent[a] != a) a = parent[a] = parent[parent[a]];
    return a;
  }
  void Unite(int a, int b) { parent[Find(a)] = Find(b); }
};

}  // namespace

std::vector<Part> SplitAtSupportLevels(const Grid& g, const Part& cluster, const SplitParams& sp,
                                       std::vector<int>& scratch, int depth, float min_level) {
  if (depth > 6 || cluster.cells.size() < 16) return {cluster};
  std::vector<float> hs;
  hs.reserve(cluster.cells.size());
  for (int c : cluster.cells) hs.push_back(g.height[c]);
  const size_t k98 = hs.size() * 98 / 100;
  std::nth_element(hs.begin(), hs.begin() + k98, hs.end());
  const float top = hs[k98];
  const float base = cluster.base_height;
  std::vector<Level> levels = FindLevels(g, cluster.cells, base, top, sp);
  std::sort(levels.begin(), levels.end(),
            [](const Level& a, const Level& b) { return a.height < b.height; });

  constexpr float kCutTol = 0.01f;
  constexpr float kContinueBelow = 0.02f;
  const float cos_continuous = std::cos(30.0f * static_cast<float>(M_PI) / 180.0f);
  static const bool debug = std::getenv("SCENEKB_SEG_DEBUG") != nullptr;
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
    std::vector<std::vector<int>> comps = Components(g, lower, scratch);
    const int n_lower = static_cast<int>(comps.size());
    for (auto& u : Components(g, upper, scratch)) comps.push_back(std::move(u));
    const int n = static_cast<int>(comps.size());
    if (n < 2) continue;
    for (int i = 0; i < n; ++i) {
      for (int c : comps[i]) scratch[c] = i;
    }
    // Adjacency between components, and the cells of each lower component
    // that touch each upper one.
    std::vector<int> touch(n * n, 0);
    std::vector<std::vector<int>> seeds(n * n);
    for (int i = 0; i < n; ++i) {
      for (int c : comps[i]) {
        const int x = c % g.w, y = c / g.w;
        const int nb[2] = {x + 1 < g.w ? c + 1 : -1, y + 1 < g.h ? c + g.w : -1};
        for (int q : nb) {
          if (q < 0) continue;
          const int j = scratch[q];
          if (j < 0 || j == i || !g.Connected(c, q)) continue;
          ++touch[i * n + j];
          ++touch[j * n + i];
          if (i < n_lower && j >= n_lower) seeds[i * n + j].push_back(c);
          if (j < n_lower && i >= n_lower) seeds[j * n + i].push_back(q);
        }
      }
    }
    UnionFind uf(n);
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
        for (int c0 : sd) {
          if (!(g.up[c0] < 0.5f)) continue;
          ++walks;
          int c = c0;
          for (int step = 0; step < 200; ++step) {
            const int x = c % g.w, y = c / g.w;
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
          }
          far += g.height[c] < lv.height - kContinueBelow;
        }
        const bool continues = walks > 0 && far * 2 > walks;
        if (debug) {
          std::fprintf(stderr, "   pair L%d(%zu) U%d(%zu): touch %d walks %d far %d%s\n", i,
                       comps[i].size(), j, comps[j].size(), touch[i * n + j], walks, far,
                       continues ? " -> same object" : "");
        }
        if (continues) uf.Unite(i, j);
      }
    }
    // Slivers go to the neighbour they touch most.
    for (int i = 0; i < n; ++i) {
      if (PartArea(g, comps[i]) >= sp.min_part_area_m2) continue;
      int best = -1, best_t = 0;
      for (int j = 0; j < n; ++j) {
        if (j != i && touch[i * n + j] > best_t) best = j, best_t = touch[i * n + j];
      }
      if (best >= 0) uf.Unite(i, best);
    }
    for (int i = 0; i < n; ++i) {
      for (int c : comps[i]) scratch[c] = -1;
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
      if (i < n_lower) has_lower[pi] = true;
    }
    if (debug) std::fprintf(stderr, "  cut at %.3f: %d comps (%d lower) -> %zu parts\n", lv.height, n, n_lower, parts.size());
    if (parts.size() < 2) continue;
    std::vector<Part> out;
    for (size_t i = 0; i < parts.size(); ++i) {
      if (PartArea(g, parts[i].cells) < sp.min_part_area_m2) continue;  // isolated sliver
      parts[i].base_height = has_lower[i] ? base : lv.height;
      const float next_min = has_lower[i] ? lv.height + 0.005f : -1e9f;
      for (auto& sub : SplitAtSupportLevels(g, parts[i], sp, scratch, depth + 1, next_min)) {
        out.push_back(std::move(sub));
      }
    }
    return out;
  }
  return {cluster};
}

}  // namespace scenekb::perception::seg
