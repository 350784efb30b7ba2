// Private helpers of the segmenter: the subsampled organized grid (points,
// normals, heights above the support plane) and the support-level splitting
// of merged clusters. No PCL here; segmentation.cpp fills the grid with PCL.
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <utility>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace scenekb::perception::seg {

// Organized grid of w x h cells (the subsampled cloud). Invalid cells have
// valid[i] == 0. Heights are signed distances above the support plane.
struct Grid {
  int w = 0, h = 0;
  int step = 1;              // subsampling factor to full resolution
  double fx = 525.0;         // focal length of the full-resolution image
  std::vector<Eigen::Vector3f> p;        // camera-frame points
  std::vector<Eigen::Vector3f> n;        // unit normals (towards the camera), NaN if unknown
  std::vector<float> height;             // above the support plane
  std::vector<float> up;                 // n . plane normal (1 = horizontal surface facing up)
  std::vector<uint8_t> valid;
  std::vector<uint8_t> candidate;        // object candidate (above the support plane)
  // Chromaticity (R, G) / (R + G + B) of the cell's pixel block: invariant to
  // shading under white light. chroma_ok[i] == 0 where the frame has no color,
  // the block is too dark for a stable estimate, or the cell is no candidate
  // (only filled for candidates: the clusters' cells).
  std::vector<Eigen::Vector2f> chroma;
  std::vector<uint8_t> chroma_ok;
  // Camera frame to support frame (z up), for footprints.
  Eigen::Isometry3f support_T_camera = Eigen::Isometry3f::Identity();
  // Distance threshold between grid neighbours: k * z^2.
  float cluster_k = 0.02f;
  // SplitAtCreases' crease tests, kept for its later calls on the same cells
  // (the cell's own geometry along a grid direction, whatever the cluster):
  // bit d of a cell's byte set once it was tested along direction d, bit 4 +
  // d if it lies on a crease there; for the split parameters in `params`
  // (refilled when a call brings others).
  struct CreaseMemo {
    static constexpr int kParams = 6;
    std::vector<uint8_t> bits;
    float params[kParams] = {};
  };
  mutable CreaseMemo crease_memo;

  int size() const { return w * h; }
  // Area (m^2) of the surface seen by one cell.
  float CellArea(int i) const;
  bool Connected(int a, int b) const;
  // Cell c's column and row (c % w, c / w) without a division (a multiply
  // and a shift: the grid's loops ask for them once per cell): y = c * m >>
  // 40 with m = ceil(2^40 / w) is c / w exactly while c * w < 2^40 (c * m
  // exceeds c * 2^40 / w by less than c * w / 2^40 < 1 / w, which never
  // reaches the next multiple of w), so for grids of fewer than 2^24 cells
  // at most 2^16 wide.
  std::pair<int, int> ColRow(int c) const {
    if (div_w_ != w) div_w_ = w, div_m_ = ((uint64_t{1} << 40) + static_cast<uint64_t>(w) - 1) / static_cast<uint64_t>(w);
    const int y = static_cast<int>((static_cast<uint64_t>(c) * div_m_) >> 40);
    return {c - y * w, y};
  }
  // The 4-neighbours of cell c (left, right, up, down), -1 beyond the grid.
  std::array<int, 4> Neighbours4(int c) const {
    const auto [x, y] = ColRow(c);
    return {x > 0 ? c - 1 : -1, x + 1 < w ? c + 1 : -1, y > 0 ? c - w : -1, y + 1 < h ? c + w : -1};
  }

 private:
  mutable int div_w_ = 0;  // (ColRow's divisor m for this w, set on first use)
  mutable uint64_t div_m_ = 0;
};

// Connected components of an organized w x h grid, labelled exactly as
// pcl::OrganizedConnectedComponentSegmentation labels them: the same raster
// scan and union of run ids, so the same components in the same order (of
// their first cell), each with its cells ascending. Cells with ok(i) are
// labelled; a cell joins its left and its upper neighbour j when same(i, j)
// (i the later cell; same must be false when !ok(j), as PCL's comparators
// are for NaN points). Only components of at least min_size cells are
// returned. Without PCL's virtual comparator call per pair.
template <typename Ok, typename Same>
std::vector<std::vector<int>> OrganizedComponents(int w, int h, Ok ok, Same same,
                                                  size_t min_size) {
  constexpr unsigned kNone = std::numeric_limits<unsigned>::max();
  const int n = w * h;
  std::vector<unsigned> label(static_cast<size_t>(n), kNone);
  std::vector<unsigned> run;  // run id -> parent run id (a root is its own)
  run.reserve(4096);
  auto root = [&run](unsigned a) {
    unsigned r = a;
    while (run[r] != r) r = run[r];
    while (run[a] != r) {  // path compression: roots (and so the result) unchanged
      const unsigned next = run[a];
      run[a] = r;
      a = next;
    }
    return r;
  };
  auto fresh = [&run]() {
    const unsigned id = static_cast<unsigned>(run.size());
    run.push_back(id);
    return id;
  };
  if (n == 0) return {};
  if (ok(0)) label[0] = fresh();
  for (int x = 1; x < w; ++x) {
    if (!ok(x)) continue;
    label[x] = same(x, x - 1) ? label[x - 1] : fresh();
  }
  for (int y = 1; y < h; ++y) {
    const int row = y * w, prev = row - w;
    if (ok(row)) label[row] = same(row, prev) ? label[prev] : fresh();
    for (int x = 1; x < w; ++x) {
      const int i = row + x;
      if (!ok(i)) continue;
      unsigned& li = label[i];
      // (same(i, j) is false for an unlabelled j, and a j of i's own run
      // changes nothing: no call for either.)
      if (label[i - 1] != kNone && same(i, i - 1)) li = label[i - 1];
      const int u = prev + x;
      if (label[u] != kNone && label[u] != li && same(i, u)) {
        if (li == kNone) {
          li = label[u];
        } else {
          const unsigned r1 = root(li), r2 = root(label[u]);
          if (r1 < r2) {
            run[r2] = r1;
          } else {
            run[r1] = r2;
          }
        }
      }
      if (li == kNone) li = fresh();
    }
  }
  // Components numbered by their smallest run id (a root is the smallest id
  // of its set, as in PCL), then their cells in raster order.
  const size_t runs = run.size();
  std::vector<unsigned> comp(runs);
  std::vector<size_t> count;
  for (size_t r = 0; r < runs; ++r) {
    if (run[r] == r) {
      comp[r] = static_cast<unsigned>(count.size());
      count.push_back(0);
    } else {
      comp[r] = comp[root(static_cast<unsigned>(r))];
    }
  }
  for (int i = 0; i < n; ++i) {
    if (label[i] != kNone) ++count[comp[label[i]]];
  }
  std::vector<int> slot(count.size(), -1);
  std::vector<std::vector<int>> out;
  for (size_t c = 0; c < count.size(); ++c) {
    if (count[c] < min_size) continue;
    slot[c] = static_cast<int>(out.size());
    out.emplace_back().reserve(count[c]);
  }
  for (int i = 0; i < n; ++i) {
    if (label[i] == kNone) continue;
    const int s = slot[comp[label[i]]];
    if (s >= 0) out[static_cast<size_t>(s)].push_back(i);
  }
  return out;
}

// dst = the sums of src (w x h, 4 floats a cell, row-major) over each cell's
// (2*radius+1)^2 window, zeros beyond the grid: cv::boxFilter(src, dst, CV_32F,
// (k, k), centred, unnormalized, BORDER_CONSTANT) bit for bit (its double
// sums in its order for radius 1 and 2, cv::boxFilter itself otherwise).
void BoxSums4(const float* src, int w, int h, int radius, float* dst);

// Fills g.n from g.p / g.valid: points box-filtered over a (2*radius+1)^2
// window (BoxSums4, missing cells excluded), then the normal is the cross
// product of the smoothed central differences; oriented towards the camera.
// Cells whose neighbours jump in depth by more than max_depth_change * z per
// cell (an occluding edge), or that lack support, get NaN normals.
void ComputeNormals(Grid& g, int radius, float max_depth_change);

struct SplitParams {
  float cos_horizontal = 0.966f;   // cos(15 deg)
  float cos_level_tilt = 0.985f;   // cos(10 deg): a level's mean normal at most this tilted
  float min_level_area_m2 = 0.0012f;
  float min_lower_height_m = 0.03f;
  float min_upper_height_m = 0.02f;
  float min_dropoff_fraction = 0.15f;
  float min_part_area_m2 = 0.001f;  // parts smaller than this are merged back
  // Color cues (chromaticity units, see Grid::chroma). Two parts have
  // different colors when their mean chromaticities are at least
  // color_step apart; a part is uniform when at least uniform_fraction of its
  // colored cells lie within uniform_radius of its mean.
  bool color_cues = true;
  float color_step = 0.08f;
  float uniform_radius = 0.05f;
  float uniform_fraction = 0.8f;
  // Color step splitting: cells farther than color_band_m from the cut height
  // must be on the side of their color (at least color_purity of them).
  float color_band_m = 0.008f;
  float color_purity = 0.92f;
  // Touching neighbours: the part of a lower component outside the
  // footprint of a tall object's upper part (grown by footprint_tol_m) is a
  // separate object when its visible area is at least min_level_area_m2.
  float footprint_tol_m = 0.005f;
  // Local convexity (see SplitAtCreases). A cell lies on a concave crease
  // when the normals crease_offset_m to either side of it (along one of four
  // grid directions) differ by more than the crease angle, the connection is
  // concave ((n_a - n_b) . (p_a - p_b) < 0, as in LCCP) and the cell lies
  // behind the chord from p_a to p_b by crease_dip_m + crease_dip_z2 * z^2
  // (the sensor's noise grows with z^2). Between the weak and the full
  // angle a crease counts only where the colors on its two sides differ (by
  // color_step). A depth discontinuity: a neighbour's step along the ray
  // exceeds depth_step_z2 * z^2 and depth_step_ratio times the steps beside
  // it. Pieces smaller than min_crease_piece_area_m2 are not split off.
  bool crease_cues = true;
  float crease_offset_m = 0.012f;
  float cos_crease = 0.866f;       // cos(30 deg)
  float cos_weak_crease = 0.978f;  // cos(12 deg)
  float crease_dip_m = 0.0015f;
  float crease_dip_z2 = 0.002f;
  float depth_step_z2 = 0.008f;
  float depth_step_ratio = 3.0f;
  float min_crease_piece_area_m2 = 0.0025f;
  int crease_grow = 1;           // crease bands grown by this many grid cells (fewer leaks)
  float crease_patch_m = 0.03f;  // a cut must be concave at this scale (see SplitAtCreases)
  float cos_convex_patch = 0.94f;  // cos(20 deg): patches this far apart, convex: one object
  float rest_tol_m = 0.03f;  // a piece's bottom this near another's top rests on it
  // A side that runs on below a support level is one surface with what it
  // continues into only when it keeps its horizontal direction across the
  // level: the median turn of the continuing walks' normals (horizontal
  // parts, from the walk's start to its first cell under the level's band)
  // at most continue_max_turn_deg.
  bool continue_turn = true;
  float continue_max_turn_deg = 20.0f;
  // Slivers of a cut (too small to be parts) that go to a lower component
  // which a tall object continues into, and that lie wholly outside that
  // object's footprint, are split off with the lower cells there.
  bool footprint_slivers = true;
  // Member cells in a gap between crease cells along a row or column, the
  // gap at most crease_offset_m wide, the colors crease_offset_m to either
  // side across it color_step apart, are crease cells (see SplitAtCreases).
  bool close_crease_gaps = true;
  bool trace = false;  // print the splitting decisions to stderr
};

// One object candidate on the grid (cell indices) with the height of the
// surface it stands on (0 = the support plane).
struct Part {
  std::vector<int> cells;
  float base_height = 0.0f;
  // Support-frame x/y box the part's footprint covers at least, beyond its
  // visible cells (the hidden top of a block under a flush one); empty if
  // nothing is known.
  Eigen::AlignedBox2f min_footprint;
  bool undercut_base = false;  // rests on the plane below its lowest visible points
  // Split off at the footprint of a tall object that continues into the
  // same lower component (SplitAtSupportLevels), not at a surface boundary.
  bool footprint_piece = false;
};

// Connected components of `cells` (grid neighbours joined by
// Grid::Connected). `scratch` is a per-cell int buffer of grid size, all -1
// on entry and restored to -1 on exit.
std::vector<std::vector<int>> Components(const Grid& g, const std::vector<int>& cells,
                                         std::vector<int>& scratch);

// Splits a cluster that may hold several stacked objects at the horizontal
// support levels found in it (see segmentation.h). Returns the parts.
std::vector<Part> SplitAtSupportLevels(const Grid& g, const Part& cluster, const SplitParams& sp,
                                       std::vector<int>& scratch, int depth = 0,
                                       float min_level = -1e9f);

// Splits a cluster that is a vertical stack of uniformly colored blocks (a
// flush stack shows no support level, only color boundaries along
// horizontal lines): the cluster's color profile along the height is cut
// into bands of one color; when every band is tall enough, uniform, of a
// color different from its neighbours' and its cells are on the side of
// their color, each band becomes a part (base_height = the band's bottom,
// min_footprint = the footprint of the block on it). Otherwise (a printed or
// one-colored object) the cluster is returned whole.
std::vector<Part> SplitAtColorSteps(const Grid& g, const Part& cluster, const SplitParams& sp,
                                    std::vector<int>& scratch);

// Splits a cluster at concave creases and depth discontinuities between its
// surface patches (the local-convexity criterion of PCL's LCCP, on the
// organized grid instead of a supervoxel graph): cells on a crease (see
// SplitParams) separate the rest into pieces; pieces of at least
// min_crease_piece_area_m2 are grown back over the crease cells (nearest
// piece first). Two pieces whose surfaces within crease_patch_m of their
// shared boundary meet at a convex edge are joined again (LCCP's test on
// larger patches), and so is a piece set into another (most of its
// outline borders it, hardly ever nearer to the camera: a recessed lid).
// What is left are the parts. Convex edges (a box's) never separate,
// and a cluster concave across most of its image rows (the inside of a
// vessel, whose floor meets its wall at a concave crease) is left whole. A
// piece whose lowest points lie on the top of another piece under it
// (footprints overlapping) stands on it: base_height = that top; others
// keep the cluster's base.
std::vector<Part> SplitAtCreases(const Grid& g, const Part& cluster, const SplitParams& sp,
                                 std::vector<int>& scratch);

// SplitAtCreases(g, cluster, sp, scratch).size(), without setting the
// parts' bases.
size_t CreasePartCount(const Grid& g, const Part& cluster, const SplitParams& sp,
                       std::vector<int>& scratch);

// Most image rows of `cells` (at least 3, each 5 or more cells wide) are
// farther from the camera in the middle than the chord between their ends,
// by more than dip_m: a surface concave towards the camera (a vessel's
// inside). Rows whose middle cell is not in `cells` are skipped.
bool ConcaveAcrossRows(const Grid& g, const std::vector<int>& cells, float dip_m,
                       std::vector<int>& scratch);

// What a part standing on a level at height `level` (its base) may stand on:
// `under` shows a horizontal face there (cells within face_tol_m of the
// level, normal . plane normal above cos_horizontal) of at least
// min_face_area_m2, and then the fraction of the part's cells (their
// support-frame x/y: cells_xy) that lie inside the footprint of `under` (the
// convex hull of all its cells, its front faces too: the face may be hidden
// by what stands on it), grown by footprint_tol_m; 0 without such a face.
// Counting stops once `enough` of them are in (the fraction returned is then
// at least `enough`; 0 = count all). *face_area (if given) gets the face's
// area.
float StandsOnFace(const Grid& g, const std::vector<Eigen::Vector2f>& cells_xy,
                   const std::vector<int>& under, float level, float face_tol_m, float cos_horizontal,
                   float min_face_area_m2, float footprint_tol_m, float enough,
                   float* face_area = nullptr);

// The values at ranks r_lo <= r_hi of v[0, n) sorted (what std::nth_element
// would put there; v itself is left as it is), exactly. Fast for ranks near
// the ends (a few per cent from each): see the definition. {0, 0} for n = 0.
std::pair<float, float> ValuesAtRanks(const float* v, size_t n, size_t r_lo, size_t r_hi);

// Angle (degrees) between the horizontal parts (in the support plane) of
// the normals of cells a and b; NaN when either normal is unknown or
// (nearly) vertical.
float HorizontalTurnDeg(const Grid& g, int a, int b);

}  // namespace scenekb::perception::seg
