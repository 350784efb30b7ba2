// ObjectModel: what the robot knows about one kind of object (paper §3.1):
// its attributes (type, shape, color, material, size), its LINE-MOD template
// views and its Hue-Saturation histogram. Models are trained by
// scenekb-train (training.h), learned for unknown objects
// (unknown_objects.h) and kept in a ModelLibrary (model_library.h).
//
// On disk a model is a directory:
//   model.json       attributes, provenance and the LINE-MOD layout
//   templates.yml.gz the template pyramids, written by
//                    cv::linemod::Detector::writeClass (read back with
//                    readClass), class id = model name
//   views.yml.gz     per view: the object mask over the template box and the
//                    object's depth when the view was taken; the H-S histogram
//
// Thread-safety: plain values.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core/mat.hpp>
#include <opencv2/rgbd/linemod.hpp>

#include "scenekb/status.h"

namespace scenekb::perception {

// LINE-MOD settings shared by training and matching. Templates record only
// their features, so a model trained with one set of parameters can be
// matched with another as long as the modalities and pyramid_levels agree
// (T may differ).
struct LinemodParams {
  // ColorGradient (cv::linemod defaults 10 / 63 / 55).
  float weak_threshold = 10.0f;
  int color_features = 63;  // per template at level 0; OpenCV 4.6 allows <= 63
  float strong_threshold = 55.0f;
  // DepthNormal (defaults 2000 / 50 / 63 / 2), depth in millimetres.
  int depth_distance_threshold_mm = 3000;
  int depth_difference_threshold_mm = 50;
  int depth_features = 63;
  int depth_extract_threshold = 2;
  // Sampling step per pyramid level. {4, 8} keeps the image size constraint
  // of linemod at multiples of 32 pixels (see RegionAlignment()).
  std::vector<int> T = {4, 8};

  int pyramid_levels() const { return static_cast<int>(T.size()); }
  // InvalidArgument naming the bad field.
  Status Validate() const;
};

// A view's object mask, held as run lengths (a mask is a blob, a few runs a
// row): as a plain image it is 17 KB a view on average, 600 MB for a
// 1,000-model library of 36 views each; as runs about 1 KB a view.
// Plain value.
class ViewMask {
 public:
  ViewMask() = default;
  // The non-zero pixels of `image` (CV_8UC1; any other type gives an empty
  // mask) are inside.
  explicit ViewMask(const cv::Mat& image);
  // Run lengths row-major over rows x cols, alternating from outside (the
  // first may be 0). False, and the mask left as it was, when they do not
  // cover the rows x cols pixels exactly.
  bool AssignRuns(int rows, int cols, std::vector<uint32_t> runs);

  bool empty() const { return rows_ <= 0 || cols_ <= 0; }
  int rows() const { return rows_; }
  int cols() const { return cols_; }
  cv::Size size() const { return {cols_, rows_}; }
  const std::vector<uint32_t>& runs() const { return runs_; }
  // CV_8UC1, 255 inside, 0 outside; empty when the mask is.
  cv::Mat Image() const;
  // The part `roi` (mask coordinates, clipped to the mask) into `dst`
  // (CV_8UC1 of roi's size, e.g. a ROI of a frame-size mask): 255 inside,
  // 0 outside.
  void CopyTo(const cv::Rect& roi, cv::Mat dst) const;
  bool operator==(const ViewMask& o) const {
    return rows_ == o.rows_ && cols_ == o.cols_ && runs_ == o.runs_;
  }

 private:
  int rows_ = 0, cols_ = 0;
  std::vector<uint32_t> runs_;  // canonical: no empty run but the first
};

// One view of the object: a LINE-MOD template pyramid plus what turns a match
// into a detection.
struct ModelView {
  // pyramid_levels x 2 templates in linemod order (level-major, then
  // ColorGradient, DepthNormal), features relative to the template box.
  std::vector<cv::linemod::Template> templates;
  ViewMask mask;        // object mask over the level-0 template box (may be empty)
  double depth_m = 0;   // median object depth in the view (selects scale bands)

  int width() const { return templates.empty() ? 0 : templates[0].width; }
  int height() const { return templates.empty() ? 0 : templates[0].height; }
};

struct ObjectModel {
  std::string name;                 // unique in a library; see IsValidModelName()
  std::string type;                 // KB type/2 value; defaults to name
  std::string shape = "none";       // CONVENTIONS.md shape atoms
  std::string color = "none";       // CONVENTIONS.md color names
  std::string material = "none";
  Eigen::Vector3d size = Eigen::Vector3d::Zero();  // metres, support-frame extents
  bool learned = false;             // created by UnknownObjectReasoner (not modelled by hand)
  std::string origin;               // provenance, e.g. "rendered", "crops", "segment"
  int pyramid_levels = 2;           // of every view's template pyramid
  cv::Mat hs_hist;                  // CV_32F H-S histogram (hs_histogram.h); may be empty
  std::vector<ModelView> views;
};

// Names are directory names: 1-64 of [A-Za-z0-9_-], not starting with '-'.
bool IsValidModelName(std::string_view name);

// Checks a model's attributes and templates against what cv::linemod can
// match safely (1..63 features per template, labels 0..7, features inside
// the template box, a consistent pyramid, masks matching the boxes).
// InvalidArgument naming the model and the first problem.
Status ValidateModel(const ObjectModel& model);

// Writes the model directory `dir` (created if missing; files are written to
// temporaries and renamed, so a crash leaves the old files or the new ones).
// IoError naming the file that could not be written.
Status SaveModel(const ObjectModel& model, const std::string& dir);

// Reads a model directory. NotFound when a file is missing, Corrupt when a
// file cannot be parsed or fails validation; the message names the file.
Result<ObjectModel> LoadModel(const std::string& dir);

}  // namespace scenekb::perception
