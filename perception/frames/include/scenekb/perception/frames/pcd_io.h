// Organized PCD files (pcl::io, binary / binary_compressed / ascii) as Frames,
// e.g. the real mOSD captures in ../shared/data/mosd. PCL stays in pcd_io.cpp.
//
// Fields used: x y z (required, metres, camera frame: x right, y down, z
// forward), rgb or rgba (optional; packed R = (v>>16)&255, G = (v>>8)&255,
// B = v&255; absent → mid-grey image), label (optional, uint32 or int32).
// Invalid points: NaN, or x = y = z = 0 (some writers), both become NaN depth.
// Organized clouds (height > 1): pixel (u, v) is point v*width+u.
// Unorganized clouds (N x 1 points in the camera frame, e.g. mOSD test43 and
// test56) are put on the image grid of PcdReadOptions::unorganized: each point
// at its projected pixel, the nearest one where several meet.
// The sensor viewpoint in the header is ignored (the points are taken as
// camera-frame points, as mOSD and PCL grabbers write them).
//
// Thread-safety: the free functions are reentrant; a source from OpenPcdSource
// is used by one thread at a time.
#pragma once

#include <memory>
#include <opencv2/core/mat.hpp>
#include <string>
#include <utility>
#include <vector>

#include "scenekb/perception/frames/frame_source.h"

namespace scenekb::perception {

struct PcdFrame {
  Frame frame;                       // depth = z of each point; intrinsics fitted from the cloud
  cv::Mat labels;                    // CV_32SC1 per-pixel `label` field (0 on invalid points as
                                     // stored), empty when the file has no label field
  double intrinsics_fit_rms_px = 0;  // RMS reprojection error of the fit
};

// How unorganized clouds are organized: the intrinsics (and image size) they
// are projected with; the default is the Kinect-class 525/525/319.5/239.5 of
// a 640x480 image.
struct PcdReadOptions {
  Intrinsics unorganized;
};

// Reads one PCD file (unorganized ones projected, see above). Intrinsics are fitted by least squares
// (u = fx·x/z + cx, v = fy·y/z + cy) over the valid points; the mOSD data gives
// fx = fy = 525, cx = 319.5, cy = 239.5 with < 0.001 px error. When the fit is
// impossible (fewer than 100 valid points spread over the image) the
// intrinsics default to fx = fy = 525·(width/640), centre pixel.
// Errors name the file: NotFound (missing), Corrupt (unreadable header/data,
// truncated), InvalidArgument (no x/y/z fields, no valid points — all NaN or
// zero or, unorganized, none inside the image; invalid projection intrinsics).
// An unorganized cloud gets options.unorganized as its intrinsics.
Result<PcdFrame> ReadPcdFrame(const std::string& path, const PcdReadOptions& options = {});

// Writes a Frame (and optional CV_32S labels of the frame's size) as an
// organized PCD with fields x y z rgba [label], binary_compressed or ascii.
// Used for test data and by tools. Fails with InvalidArgument on mismatched
// sizes, IoError when the file cannot be written.
Status WritePcdFrame(const std::string& path, const Frame& frame, const cv::Mat& labels = {},
                     bool binary_compressed = true);

// A source over one PCD file or over every *.pcd in a directory, in natural
// name order (learn6 before learn17). stamp_ns = index · 1/30 s. Fails with
// NotFound when the path does not exist or a directory has no *.pcd.
Result<std::unique_ptr<FrameSource>> OpenPcdSource(const std::string& file_or_dir,
                                                   const PcdReadOptions& options = {});

// The same, with labels: the source type behind OpenPcdSource.
class PcdSource : public FrameSource {
 public:
  static Result<std::unique_ptr<PcdSource>> Open(const std::string& file_or_dir,
                                                 const PcdReadOptions& options = {});
  Result<Frame> Next() override;
  // Next frame with its labels; same error model as Next().
  Result<PcdFrame> NextPcd();
  std::optional<size_t> size() const override { return files_.size(); }
  std::string Describe() const override;

 private:
  PcdSource(std::string path, std::vector<std::string> files, PcdReadOptions options)
      : path_(std::move(path)), files_(std::move(files)), options_(options) {}
  std::string path_;
  std::vector<std::string> files_;
  PcdReadOptions options_;
  size_t next_ = 0;
};

}  // namespace scenekb::perception
