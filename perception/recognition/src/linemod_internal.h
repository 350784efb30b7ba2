// Private helpers around cv::linemod (OpenCV 4.6 contrib rgbd) shared by
// model I/O, training, recognition and unknown-object learning. They keep
// every call inside what linemod handles safely:
//   - images are continuous, CV_8UC3 BGR + CV_16UC1 millimetres, in that order;
//   - width and height are multiples of RegionAlignment() (linemod needs
//     (size >> l) % T[l] == 0 at every level, and SIGSEGVs on widths that
//     are not multiples of 16);
//   - a region is at least the template size plus 8·T[0] pixels on each side
//     (the local refinement reads 16 x 16 cells around each candidate);
//   - templates have 1..63 features per modality.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core/types.hpp>

#include <opencv2/core/mat.hpp>
#include <opencv2/rgbd/linemod.hpp>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/perception/recognition/model.h"
#include "scenekb/status.h"

namespace scenekb::perception::linemod_internal {

inline constexpr int kNumModalities = 2;  // ColorGradient, DepthNormal

cv::Ptr<cv::linemod::Detector> MakeDetector(const LinemodParams& params);
// A detector with the two modalities and `levels` pyramid levels, for reading
// and writing templates (thresholds do not matter there).
cv::Ptr<cv::linemod::Detector> MakeIoDetector(int levels);

// Image sizes handed to linemod are multiples of this.
int RegionAlignment(const LinemodParams& params);
// Extra pixels each side of a template that a matching region needs.
int RegionBorder(const LinemodParams& params);

// Depth in metres (CV_32F, NaN = missing) or CV_16U millimetres to CV_16U
// millimetres (0 = missing).
cv::Mat DepthToMillimetres(const cv::Mat& depth);

// Color and depth padded (replicate / zero) to aligned dimensions.
struct LinemodImage {
  cv::Mat color;     // CV_8UC3, padded
  cv::Mat depth_mm;  // CV_16UC1, padded
  cv::Size original; // size before padding
};
Result<LinemodImage> PrepareImage(const cv::Mat& color_bgr, const cv::Mat& depth,
                                  const LinemodParams& params);

// An aligned rectangle inside `image` (itself aligned) that contains as much
// of `want` as fits and is at least `min_size`; centred on `want`, its
// corner moved down to a multiple of `origin_align` (FrameQuantization needs
// its coarsest level's grid: 2^(levels - 1)).
cv::Rect FitRegion(const cv::Rect& want, cv::Size min_size, cv::Size image, int align,
                   int origin_align = 1);

// Continuous copies of a region, ready for Detector::match/addTemplate.
std::vector<cv::Mat> Sources(const LinemodImage& image, const cv::Rect& region);

// "" when the template pyramid is safe to match; else what is wrong.
std::string CheckTemplates(const std::vector<cv::linemod::Template>& templates, int levels);

// Median of the valid depths (metres) of `depth_mm` under `mask`; 0 if none.
double MedianDepthM(const cv::Mat& depth_mm, const cv::Mat& mask);

// Extracts one template view from an aligned image where `mask` (CV_8UC1,
// same size) marks the object. NotFound when the object has too few
// features for the configured counts (too small, too little contrast).
// `box` (optional) receives the template box in the sources' coordinates.
Result<ModelView> ExtractView(const LinemodParams& params, const std::vector<cv::Mat>& sources,
                              const cv::Mat& mask, cv::Rect* box = nullptr);

// Level-0 quantized orientations of one region, spread by T (what
// cv::linemod computes its response maps from), one image per modality in
// the detector's order. For re-scoring a match with some features ignored.
struct QuantizedRegion {
  cv::Rect region;              // frame (padded image) coordinates
  std::vector<cv::Mat> spread;  // CV_8UC1, bit l = orientation l within T pixels
};
Result<QuantizedRegion> QuantizeRegion(const cv::linemod::Detector& detector,
                                       const LinemodImage& image, const cv::Rect& region,
                                       const cv::Mat& mask, int T);

// cv::linemod's similarity in [0, 1] of a view's level-0 templates (one per
// modality) with their box's top-left at `pos` (frame coordinates),
// counting only the features where `ignore` (frame-size CV_8UC1, may be
// empty) is zero; `visible` gets the fraction of features counted.
double ScoreTemplates(const QuantizedRegion& q, const std::vector<cv::linemod::Template>& templates,
                      cv::Point pos, const cv::Mat& ignore, double* visible);

// Quantization shared by all regions of a frame. cv::linemod::Detector::match
// quantizes (gradients, normals) every region it is given, border included:
// regions of neighbouring segments overlap, and a region is at least a
// template plus RegionBorder() each side, so a frame's regions add up to
// about twice the pixels under its segments. A FrameQuantization computes
// each pixel's quantized orientation once per frame (with the modalities'
// own process()/pyrDown()/quantize(), on crops with a margin), only where
// the feature mask can be non-zero; a caching detector (MakeCachingDetector)
// serves region crops of it to Detector::match when the region's sources are
// ROIs of the registered image. Matching (spread, response maps, templates)
// is cv::linemod's own, unchanged.
class FrameQuantization {
 public:
  // `mask` (frame-size CV_8UC1) is the feature mask of every match this
  // cache serves: quantized orientations are zero where it is zero.
  // `areas` (frame coordinates) hold every non-zero pixel of the mask.
  FrameQuantization(const cv::linemod::Detector& detector, const LinemodImage& image,
                    const cv::Mat& mask, std::vector<cv::Rect> areas);
  ~FrameQuantization();
  FrameQuantization(const FrameQuantization&) = delete;
  FrameQuantization& operator=(const FrameQuantization&) = delete;

  // Quantizes what is not done yet of the rectangles (frame coordinates).
  Status Ensure(const std::vector<cv::Rect>& rects);
  // True while registered (a caching detector serves this image from it).
  // Registration fails when another cache holds the same image buffers.
  bool Register();
  bool registered() const { return registered_; }

  // Quantized image of `modality` at `level` for the level-0 frame rect
  // `roi` (copied), or false when not computed there.
  bool Crop(int modality, int level, const cv::Rect& roi, cv::Mat* out) const;
  const uchar* key(int modality) const { return modality == 0 ? color_key_ : depth_key_; }
  cv::Size size() const { return size_; }
  int levels() const { return levels_; }
  const std::vector<cv::Rect>& areas() const { return areas_; }
  long pixels() const { return pixels_; }  // level-0 pixels quantized (with margins)

 private:
  std::vector<cv::Ptr<cv::linemod::Modality>> base_;
  const LinemodImage& image_;
  cv::Mat mask_;
  std::vector<cv::Rect> areas_;
  const uchar* color_key_ = nullptr;
  const uchar* depth_key_ = nullptr;
  cv::Size size_;
  int levels_ = 1;
  std::vector<std::vector<cv::Mat>> q_;  // [level][modality]
  cv::Mat covered_;                      // level 0, non-zero where q_ is valid
  long pixels_ = 0;
  bool registered_ = false;
};

// Spread orientations (bit l at (y, x): orientation l within [y, y+T) x
// [x, x+T) at that level) of one region, per pyramid level and modality,
// as Detector::match computes them from the region's quantization.
struct RegionSpread {
  cv::Rect region;                        // level-0 frame coordinates
  std::vector<std::vector<cv::Mat>> s;    // [level][modality], region >> level
  // Refinement levels (all but the coarsest), per modality and phase
  // (py, px) of that level's T: phases[l][m][py * T + px](16 + i, 16 + j) =
  // s[l][m](i * T + py, j * T + px), zero outside: a window's T-spaced
  // positions are contiguous bytes (MatchPyramid scores 16 at once).
  std::vector<std::vector<std::vector<cv::Mat>>> phases;
  // The coarsest level as cv::linemod's linear memories: per modality and
  // phase (py, px) of its T, linear[m][py * T + px][cy * cells.width + cx] =
  // s[top][m](cy * T + py, cx * T + px) for the whole cells of that level,
  // then kLinearPad zero bytes. A template's score at grid position (c, r) is
  // then one byte per feature at r * cells.width + c plus a fixed offset, so
  // MatchPyramid scores 32 positions at once with AVX2 (and, as linemod does,
  // templates running past the right edge read on in the next row of cells).
  static constexpr int kLinearPad = 64;
  cv::Size cells;
  std::vector<std::vector<std::vector<uint8_t>>> linear;
};
Result<RegionSpread> SpreadRegion(const FrameQuantization& q, const cv::Rect& region,
                                  const std::vector<int>& T);

// Detector::match's de-duplication of matches (one per class, position and
// similarity: the lowest template id), in an order and with a result that
// do not depend on the other classes in the list. cv::linemod's own
// (std::sort by similarity and template id, then std::unique, whose
// Match::operator== ignores the template id) merges only adjacent
// duplicates: whether a view's match survived depended on which other
// classes had matches of the same similarity in the region, so pruning
// models changed the views (boxes, masks) of the models it kept. Sorted by
// class, similarity (best first), position and template id.
void DedupMatches(std::vector<cv::linemod::Match>* matches);

// MatchPyramid's vector code (AVX2, SSSE3) on or off, for tests of its
// scalar fallback; on by default (where the CPU has it).
void UseVectorInstructions(bool on);

// A match of MatchPyramid, in the region's level-0 coordinates, as
// cv::linemod::Match gives it (similarity in percent).
struct PyramidMatch {
  int x = 0, y = 0;
  float similarity = 0;
};
// cv::linemod::Detector::match's search for one template pyramid (level-major,
// one template per modality and level), done on a RegionSpread: every
// position of the coarsest level's grid, candidates above its raw threshold
// refined level by level in the 16 x 16 cells around them, kept at
// `threshold` (percent). Same scores and positions as Detector::match on the
// same region, without its response maps and linear memories (which cost
// more than scoring a few templates). Appends to `out`.
//
// `near` (region level-0 coordinates, optional, two-level pyramids): only
// the coarse positions whose refinement window (16 x 16 cells of T[0]
// around them) can reach a template top-left within that rectangle: a local
// search, whose matches are those of the full search that come from there.
//
// `coarse` (optional): the pyramid's coarsest level as PackCoarse gave it,
// read instead of the templates' own features there (the same matches; a
// library's templates are scattered over the heap, and most of them end at
// that level, so a packed copy in one buffer is what is read for them).
struct PackedCoarse {
  int width = 0, height = 0;           // the coarsest level's template box
  const uint32_t* features = nullptr;  // PackCoarse's words, both modalities
  int count = 0;
};
void MatchPyramid(const RegionSpread& spread, const std::vector<int>& T,
                  const std::vector<cv::linemod::Template>& pyramid, float threshold,
                  std::vector<PyramidMatch>* out, const cv::Rect* near = nullptr,
                  const PackedCoarse* coarse = nullptr);

// MatchPyramid in two steps, for a search that refines only some
// templates, best first (the unknown-object reasoner's): the coarsest
// level's candidates (cell positions as MatchPyramid refines them, raw
// score and similarity), appended to `out`, `near` and `coarse` as
// MatchPyramid's; only with `near`, the rows of cells that cannot reach it
// are not scored.
struct CoarseCandidate {
  int x = 0, y = 0;  // coarsest level coordinates
  int raw = 0;       // summed responses
  float similarity = 0;
};
void CoarseCandidates(const RegionSpread& spread, const std::vector<int>& T,
                      const std::vector<cv::linemod::Template>& pyramid, float threshold,
                      std::vector<CoarseCandidate>* out, const cv::Rect* near = nullptr,
                      const PackedCoarse* coarse = nullptr, const PackedCoarse* finest = nullptr);
// Their refinement: of `candidates` (CoarseCandidates' at a threshold not
// above `threshold`), those MatchPyramid at `threshold` keeps, refined level
// by level as it does, the finest level's matches kept only at
// `final_threshold` or above (a search that needs nothing below the best
// match so far: the windows give up sooner). With final_threshold <=
// threshold, MatchPyramid's matches from these candidates. Appends to `out`.
// `finest` (optional, here and above; with two levels): the finest level
// packed (PackCoarse of that level alone with T[0]: its box and features),
// read instead of the templates' own; `coarse` as MatchPyramid's.
void RefineCandidates(const RegionSpread& spread, const std::vector<int>& T,
                      const std::vector<cv::linemod::Template>& pyramid, float threshold,
                      float final_threshold, const CoarseCandidate* candidates, size_t count,
                      std::vector<PyramidMatch>* out, const PackedCoarse* finest = nullptr,
                      const PackedCoarse* coarse = nullptr);

// The coarsest level's features of `pyramid` for matching with `T`, in
// MatchPyramid's order (modality, then feature), one word each: cell row and
// column of that level's T, phase (row % T * T + column % T), modality and
// label. False (nothing appended) when the pyramid does not fit T's levels
// or a feature lies 256 cells or more from the box's corner.
bool PackCoarse(const std::vector<cv::linemod::Template>& pyramid, const std::vector<int>& T,
                std::vector<uint32_t>* out);

// cv::linemod::ColorGradient's quantized orientations of `color` (CV_8UC3)
// at `levels` pyramid levels, byte for byte what ColorGradient(weak_threshold,
// ...)::process(color, mask) followed by quantize() (and pyrDown() before
// each further level) gives, in about a fifth of its time: GaussianBlur,
// Sobel, phase and pyrDown are OpenCV's own calls; the per-pixel choice of
// the strongest channel and the 3 x 3 orientation vote are vector code
// (linemod_color.cpp).
std::vector<cv::Mat> QuantizeColorGradient(const cv::Mat& color, const cv::Mat& mask,
                                           float weak_threshold, int levels);

// A detector whose modalities serve registered FrameQuantizations (and
// compute as the plain ones for any other image). Same templates, same
// matching as MakeDetector's.
cv::Ptr<cv::linemod::Detector> MakeCachingDetector(const LinemodParams& params);

// The plain modalities of a detector (the caching detector's wrapped ones).
std::vector<cv::Ptr<cv::linemod::Modality>> BaseModalities(const cv::linemod::Detector& detector);

}  // namespace scenekb::perception::linemod_internal
