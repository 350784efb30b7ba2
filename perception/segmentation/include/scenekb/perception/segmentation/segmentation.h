// Segmenter: organized point-cloud segmentation of one RGB-D frame into a
// support plane and object candidates (paper §3.2, after Trevor et al.).
//
// Pipeline (all PCL work is inside perception/segmentation/src/*.cpp):
//   1. range cut (points farther than max_range_m become invalid);
//   2. an organized cloud subsampled by `subsample` (2 = every other row and
//      column of a VGA frame, i.e. 320x240), invalid points NaN;
//   3. normals: box-filtered 3D gradients (the AVERAGE_3D_GRADIENT estimate
//      of pcl::IntegralImageNormalEstimation, computed faster; PCL selectable);
//   4. pcl::OrganizedMultiPlaneSegmentation: coplanar plane components
//      (fragments of one table between the objects) grouped; planes with at
//      least min_plane_inliers (counted at full resolution) are reported; the
//      support plane is chosen among them (see Config::max_support_tilt_deg);
//   5. pcl::OrganizedConnectedComponentSegmentation with
//      pcl::EuclideanClusterComparator (depth-dependent threshold) on the
//      points above the support plane (4 and 5 are PCL's algorithms written
//      out on the subsampled grid: the same comparisons in the same order,
//      so the same planes and clusters, at a fraction of the cost);
//   6. clusters not resting on the support plane (or on a kept part), too
//      small or too large are dropped; a rounded cluster whose base is hidden
//      (a ball seen from above) rests on the plane when its surface curves
//      under; merged stacks are split at horizontal support levels (the top
//      face of a lower object that a higher one stands on; a side running on
//      below the level without turning is a tall object's, not a box's lying
//      yawed on another), touching
//      neighbours at the footprint of a tall object, flush stacks at
//      horizontal color bands, and what is left at concave creases and
//      depth discontinuities between surface patches (local convexity, the
//      idea of PCL's LCCP, on the grid: books lying on books, a can on an
//      upturned bowl; see Config::split_creases; a surface seen at a
//      grazing angle, which the sensor measures as a staircase, is no
//      depth discontinuity); a piece that the footprint rule cut off where
//      no crease or depth step parts it from a neighbour joins it (a heap: a
//      low object behind two tall ones), and so does a piece cut at a level
//      it only rises beside (over no face of anything there: a tall packet
//      beside a tub) or sliced by it through an inclined face (a book
//      leaning on a bowl). A cluster whose foot is hidden behind
//      a nearer object or by the frame's border rests on the plane; one whose
//      outline borders a lower surface continuing under it lies on that (a
//      book on a book, its sides hidden; a leaning box); a thin raised top
//      level with a part's top, parted from it only by what lies on it, is the
//      rest of that top (a book under a box); two pieces of one object cut
//      apart by a nearer one are rejoined (also lying diagonally, or seen on
//      both sides of what stands on it); the concave
//      inside of a vessel joins its outer wall (also a strip of the wall below
//      its rim, and a vessel standing on something). Known limits: a
//      same-colored flush stack stays one segment; so does a thin object on
//      another when the strip of the lower one beside the crease is under
//      min_crease_piece_area_m2 (far away, or seen from low down); a tall box
//      standing right behind a low one (its foot hidden) looks like a box
//      standing on the low one, unless a strip of its face beside the low
//      one reaches the plane (see Config::join_coplanar_feet); two touching
//      boxes whose crease leaks at the grid's phase stay one segment (test56
//      shifted a row: box 11 and the DVD box 12 lying on it);
//   7. labels are mapped back to full resolution and each segment gets its
//      mask, indices, support-frame box, centroid and H-S histogram.
//
// Support frame: origin = the point of the support plane nearest to the
// camera centre, z = plane normal (up, towards the camera side), x = the
// camera x axis projected onto the plane, y = z cross x.
//
// Thread-safety: Segment() is const and keeps no state between calls, so one
// Segmenter may be used from several threads at once.
#pragma once

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/segmentation/segment.h"
#include "scenekb/status.h"

namespace scenekb::perception {

class Segmenter {
 public:
  struct Config {
    // --- input ---
    double max_range_m = 2.0;  // points farther than this are ignored
    int subsample = 2;         // 1 = full resolution, 2 = half (default)

    // --- normals, on the subsampled grid ---
    // kBoxFilter: points box-filtered (OpenCV) and crossed central
    // differences, the same estimate as PCL's AVERAGE_3D_GRADIENT integral
    // images at a fraction of the cost; kIntegralImage: PCL's
    // IntegralImageNormalEstimation (AVERAGE_3D_GRADIENT), slower.
    enum class Normals { kBoxFilter, kIntegralImage };
    Normals normals = Normals::kBoxFilter;
    float normal_smoothing_px = 2.0f;        // window half-size, subsampled pixels
    float normal_max_depth_change = 0.02f;   // depth jump factor (per pixel, times z)

    // --- planes (pcl::OrganizedMultiPlaneSegmentation) ---
    int min_plane_inliers = 10000;           // at full resolution (scaled by subsample^2)
    double plane_angular_threshold_deg = 3.0;
    double plane_distance_threshold_m = 0.02;
    // A table cut into pieces by the objects on it is still one plane:
    // plane components down to this size (full resolution) are fitted, and
    // coplanar ones (normals within plane_merge_angle_deg, offsets from the
    // camera within plane_merge_distance_m) form one plane, refitted on all
    // of them; a group is a plane when it has min_plane_inliers in all.
    int min_plane_fragment_inliers = 1500;
    double plane_merge_angle_deg = 5.0;
    double plane_merge_distance_m = 0.015;
    // The support plane is the largest plane whose normal is within this angle
    // of the image "up" direction (-y of the camera); if none is, the largest.
    double max_support_tilt_deg = 75.0;
    // Books or trays covering most of a table make a larger plane than the
    // table between them: a band of horizontal cells up to this far below
    // the largest plane (many: min_plane_fragment_inliers) is the support
    // instead; a floor lies farther below.
    double max_support_step_m = 0.1;
    // Points higher than this (depth-dependent: a + b*z^2) above the support
    // plane are object candidates.
    double min_object_height_m = 0.008;
    double min_object_height_z2 = 0.004;
    // Other planes whose in-plane extent exceeds this are walls/shelves, not
    // object faces, and their inliers are removed as well.
    double max_object_extent_m = 1.0;
    double max_object_height_m = 1.0;  // candidates above this are ignored
    // Full-resolution pixels next to a segment join it down to this fraction
    // of the candidate height above (the object's foot, which the cluster
    // threshold leaves to the plane).
    double mask_foot_fraction = 0.5;

    // --- clusters (OrganizedConnectedComponentSegmentation + EuclideanClusterComparator) ---
    // Neighbours join when their 3D distance < cluster_distance_m * z^2
    // (depth-dependent, z in metres), measured on the subsampled grid.
    double cluster_distance_m = 0.02;
    // Cluster size limits in "points at 1 m": n * z^2, with n the number of
    // full-resolution points and z the cluster's median depth. This makes the
    // limits independent of distance (an object of 2,000-20,000 points at
    // 0.7-0.9 m has 1,000-16,000).
    double min_cluster_points_1m = 300;
    double max_cluster_points_1m = 100000;
    // A cluster rests on the support plane when its lowest points (2nd
    // percentile) are at most this high.
    double max_base_height_m = 0.03;
    // A rounded object seen from above (a ball) shows no points near its
    // base: it rests on the plane too when its surface curves under at its
    // lowest visible points (mean normal . up below -0.1 there) and those
    // are lower than this fraction of its top height.
    double max_undercut_base_fraction = 0.5;
    // An object behind another (its foot hidden) rests on the plane when at
    // least this fraction of the edge cells of its lowest visible band
    // (occluded_base_band_m high) border object cells nearer to the camera
    // by more than occlusion_gap_m (> 1 disables the test).
    double min_occluded_base_fraction = 0.3;
    double occluded_base_band_m = 0.02;
    double occlusion_gap_m = 0.02;
    // Depth shadow beside an occluding edge looked across (image-plane width).
    double occlusion_shadow_m = 0.03;
    // A raised cluster whose outline mostly borders a lower kept part (by
    // more than occlusion_gap_m, min_occluded_base_fraction of it) that
    // continues under it lies on that part when its lowest points are at
    // most this far above the part's top (a book on a book, its sides hidden).
    double max_hidden_thickness_m = 0.08;
    // A box behind a nearer object, cut by it into a left and a right piece,
    // is one object again when the pieces agree in top height, the depth
    // range of one footprint lies within the other's (both within
    // rejoin_tolerance_m) or overlaps it (rejoin_min_depth_overlap), and
    // what lies between them is nearer than the
    // line between their ends by rejoin_occluder_gap_m (a book lying on the
    // hidden part, seen from 45 degrees up, is nearer by 0.7 of its
    // thickness; see segmentation.cpp).
    bool rejoin_occluded_pieces = true;
    double rejoin_tolerance_m = 0.015;
    double rejoin_occluder_gap_m = 0.01;
    // An object lying diagonally under or behind the nearer one: its
    // pieces' footprint depth ranges shift along it and need not nest;
    // overlapping by this fraction of the shorter range will do (a bag
    // under a box, seen on both sides of it; 1 = nest only).
    double rejoin_min_depth_overlap = 0.2;
    // What lies between the two pieces may stand on the hidden part (a
    // packet standing on a book, the book seen on both sides of it): the
    // foot of what stands there, a part whose base lies within
    // rejoin_tolerance_m of the pieces' top, is no nearer than the line
    // between their ends, yet lies on what it hides, and bridges a row too.
    bool rejoin_under_standing = true;
    // A flat object under another (a book under a box lying across it)
    // shows its top beyond it as a strip cut off from the rest, raised,
    // its foot seemingly hidden behind the nearer object: a raised cluster
    // that is only a top (visible height range within rejoin_tolerance_m)
    // level with a kept part's top, its support-frame x range within that
    // part's, and parted from it in the image only by what lies on it
    // (image columns; nothing behind the line between their ends, some of
    // it nearer by rejoin_occluder_gap_m) joins that part.
    bool join_level_tops = true;

    // --- splitting merged clusters ---
    bool split_support_levels = true;
    // A horizontal patch (normal within this angle of the plane normal).
    double horizontal_max_angle_deg = 25.0;
    // A support level is horizontal: the mean normal of its patch's cells
    // within this angle of the plane normal (a face tilted by more, e.g. a
    // book leaning on a bowl, has horizontal-ish cells at every height but
    // no level).
    double level_max_tilt_deg = 10.0;
    // Minimum visible area of a support level's patch, m^2.
    double min_level_area_m2 = 0.0012;
    // Minimum height of an object below a support level (keeps laptops,
    // trays and lids whole), and minimum height of what stands on it.
    double min_lower_height_m = 0.03;
    double min_upper_height_m = 0.02;
    // A support level's patch must drop off (to lower points or no data) along
    // at least this fraction of its outline; concave floors (the inside of a
    // bowl or mug) never do.
    double min_level_dropoff_fraction = 0.15;
    // A tall object that continues below a support level may touch a low
    // object standing beside it: the part of the lower cluster outside the
    // tall object's footprint (grown by this) is split off.
    double footprint_tolerance_m = 0.005;
    // The cut leaves slivers (under the smallest part) where a face at the
    // level's height pokes through the cut's band (noise on a box top);
    // each goes with the component it touches most. One that lies wholly
    // outside such a tall object's footprint goes with the lower cells
    // split off there (it is of their surface), not with the tall object.
    bool split_footprint_slivers = true;
    // Such a piece was cut where no surface need end (in a heap, the
    // footprint of two tall objects together covers the middle of a low
    // object behind them): it joins a piece of the same cluster that it
    // borders along at least min_footprint_join_contact_m when no concave
    // crease, depth step or concave patch boundary (split_creases' tests)
    // separates the two.
    bool join_footprint_pieces = true;
    double min_footprint_join_contact_m = 0.01;
    // A piece standing on a level stands on a piece of its cluster that
    // shows a horizontal face at that height (min_level_area_m2 of it) and
    // reaches under it: at least min_top_support_fraction of the piece's
    // cells lie within that piece's footprint (grown by
    // footprint_tolerance_m; 0.02: any of it beyond a few stray cells, for
    // what lies on a book can hide most of the book, whose visible strip
    // then holds only 5-20 % of it). A piece that stands on none was cut at a level
    // it only rises beside (a crinkled packet beside a tub, its side too rough
    // for the walks that tell it continues below the tub's top): it joins a
    // piece of its cluster as a footprint piece does (join_footprint_pieces'
    // test: no crease or depth step between them).
    bool join_unsupported_tops = true;
    double min_top_support_fraction = 0.02;
    // The walks that tell an object continuing below a level follow steep
    // sides (over 60 degrees); a face inclined less, but more than a level
    // may be (level_max_tilt_deg; a book leaning on a bowl), is sliced by
    // the cut with no walk. Two pieces of a cluster cut at a level that share
    // at least min_inclined_seam_m of boundary through one such face at the
    // cut's height (its normals on both sides within 30 degrees, along most
    // of the boundary; elsewhere the smoothed normals at a block's edge bend
    // through every angle) join as footprint pieces do (no crease or depth
    // step between them).
    bool join_inclined_seams = true;
    double min_inclined_seam_m = 0.05;

    // Color cues (chromaticity (R,G)/(R+G+B), which ignores shading). Used
    // only where the frame has color:
    //  - flush stacks (a block on an equal-footprint block shows no support
    //    level): a cluster whose color profile along the height falls into
    //    horizontal bands, each uniform, at least min_lower/min_upper_height
    //    tall and color_step away from its neighbours' color (the cells away
    //    from the joints on the side of their color), is cut at the band
    //    boundaries; a block's hidden top is taken to cover the footprint of
    //    the block on it;
    //  - a support-level cut between two parts of the same uniform color is
    //    undone (a toy car's cabin on its body).
    // So same-colored stacks of uniform color stay one segment; textured
    // objects (not uniform) are never cut or joined by color.
    bool split_color_steps = true;
    double color_step = 0.08;           // chromaticity distance of different colors
    double color_uniform_radius = 0.05; // a uniform part: most cells within this ...
    double color_uniform_fraction = 0.8;  // ... fraction of its colored cells
    double color_purity = 0.92;         // cells on the side of their color

    // Local convexity (the criterion of PCL's LCCP, on the organized grid):
    // a cluster is cut where two surface patches meet at a concave crease
    // or at a depth discontinuity, and each side of at least
    // min_crease_piece_area_m2 becomes a part. A cell is on a crease when
    // the normals crease_offset_m to either side of it (along a row, a
    // column or a diagonal) are more than crease_angle_deg apart, the
    // connection is concave ((n_a - n_b) . (p_a - p_b) < 0) and the cell
    // lies behind the chord from p_a to p_b by crease_dip_m +
    // crease_dip_z2 * z^2; between crease_weak_angle_deg and
    // crease_angle_deg only where the colors on its two sides differ by
    // color_step (the second cue). A depth discontinuity is a step between
    // neighbours longer than depth_step_z2 * z^2 (the sensor's noise grows
    // with z^2) and depth_step_ratio times the steps beside it. Each cut is
    // then judged at the scale of objects, as LCCP judges supervoxels: the
    // two sides' surfaces within crease_patch_m of their shared boundary
    // (mean normal, centroid) meeting at a convex edge (more than
    // crease_convex_patch_deg apart) are one object (a lid recessed in its
    // rim), nearly parallel ones (a thin box lying on another) stay cut; so are a piece set into another (most of
    // its outline bordering it, hardly ever nearer). Convex edges (a box's)
    // never cut; a cluster concave across most of its rows (a vessel's
    // inside, its floor creased against its wall) is left whole.
    bool split_creases = true;
    double crease_offset_m = 0.012;
    double crease_angle_deg = 30.0;
    double crease_weak_angle_deg = 12.0;
    double crease_dip_m = 0.0015;
    double crease_dip_z2 = 0.002;
    double depth_step_z2 = 0.008;
    double depth_step_ratio = 3.0;
    double min_crease_piece_area_m2 = 0.0025;
    double crease_patch_m = 0.03;
    double crease_convex_patch_deg = 20.0;
    // The crease test looks crease_offset_m to either side of a cell and
    // cannot tell what lies in a strip narrower than that between two crease
    // cells; where two creases meet (the corner of a box under a book) such
    // a strip can leave a channel that joins the pieces on both sides. With
    // close_crease_gaps a gap between crease cells along a row or a column
    // at most crease_offset_m wide (at its depth) is part of the crease
    // where the colors crease_offset_m to either side across it differ (by
    // color_step: the second cue, as for a weak crease; a one-colored toy
    // car's cabin and body keep the gap that joins them).
    bool close_crease_gaps = true;

    // --- boxes touching or lying on boxes ---
    // A tall object's side that runs on below a support level is one
    // object with what it continues into (see split_support_levels) only
    // when that side keeps its horizontal direction across the level: the
    // median turn of the continuing surface's normal (its part in the
    // support plane, from just above the level to its first point more
    // than 1 cm below it) at most continue_max_turn_deg. A box lying yawed
    // on another, its side just above the other's front face, turns there
    // by the yaw between them and stands on the level instead.
    bool continue_same_direction = true;
    double continue_max_turn_deg = 20.0;
    // A box standing right behind a nearer one shows its face above the
    // nearer one's top and, beside the nearer one, a narrow strip of that
    // face reaching down to the support plane: too small a cluster on its
    // own, parted from the rest by the nearer box. Such a cluster (under
    // min_cluster_points_1m, its lowest points within max_base_height_m of
    // the plane, one plane: its mean normal within foot_max_angle_deg of its
    // cells') joins a part that does not reach the plane when that part has
    // at least as many cells in its plane (normals within
    // foot_max_angle_deg, within foot_max_offset_m of it) and of what is
    // seen on the image line between the two nothing lies behind that plane
    // (by foot_max_offset_m) and most in front of it by occlusion_gap_m: the
    // part stands on the plane behind the nearer box, not on it.
    bool join_coplanar_feet = true;
    double foot_max_angle_deg = 10.0;
    double foot_max_offset_m = 0.02;

    // Print the splitting decisions (support levels, walks, color steps) to
    // stderr; for debugging a scene (scenekb-segment --trace).
    bool trace = false;

    // Defaults for a table seen from a robot (tabletop) and for the floor.
    static Config Tabletop();
    static Config Ground();

    // InvalidArgument naming the first bad field.
    Status Validate() const;
  };

  explicit Segmenter(Config config);

  const Config& config() const { return config_; }

  // Segments one frame. Fails with InvalidArgument when the frame is empty,
  // its color and depth differ in size or type, or its intrinsics do not
  // match the image size; with NotFound when no support plane is found
  // (e.g. all depth missing or out of range) — then no segments are returned.
  // A config that failed Validate() makes every call fail.
  Result<SegmentationResult> Segment(const Frame& frame) const;

 private:
  Config config_;
  Status config_status_;
};

}  // namespace scenekb::perception
