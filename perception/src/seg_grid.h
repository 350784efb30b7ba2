// Private helpers of the segmenter: the subsampled organized grid (points,
// normals, heights above the support plane) and the support-level splitting
// of merged clusters. No PCL here; segmentation.cpp fills the grid with PCL.
#pragma once

#include <cstdint>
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
  // shading under white light. chroma_ok[i] == 0 where the frame has no color
  // or the block is too dark for a stable estimate.
  std::vector<Eigen::Vector2f> chroma;
  std::vector<uint8_t> chroma_ok;
  // Camera frame to support frame (z up), for footprints.
  Eigen::Isometry3f support_T_camera = Eigen::Isometry3f::Identity();
  // Distance threshold between grid neighbours: k * z^2.
  float cluster_k = 0.02f;

  int size() const { return w * h; }
  // Area (m^2) of the surface seen by one cell.
  float CellArea(int i) const;
  bool Connected(int a, int b) const;
};

// Fills g.n from g.p / g.valid: points box-filtered over a (2*radius+1)^2
// window (cv::boxFilter, missing cells excluded), then the normal is the cross
// product of the smoothed central differences; oriented towards the camera.
// Cells whose neighbours jump in depth by more than max_depth_change * z per
// cell (an occluding edge), or that lack support, get NaN normals.
void ComputeNormals(Grid& g, int radius, float max_depth_change);

struct SplitParams {
  float cos_horizontal = 0.966f;   // cos(15 deg)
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

}  // namespace scenekb::perception::seg
