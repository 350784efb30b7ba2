// FrameSource: where RGB-D frames come from (paper §3.2, DESIGN.md data flow
// step 1). Every source yields frames in the frame.h conventions (color
// CV_8UC3 BGR, depth CV_32FC1 metres with NaN = missing), so later stages
// never convert.
//
// Sources and their spec strings (OpenFrameSource below; OpenSource in
// scenekb/perception/sources.h adds render:):
//   tum:DIR                 TUM RGB-D style directory (see tum_source.h)
//   pcd:FILE_OR_DIR         organized PCD file, or a directory of them (pcd_io.h)
//   pair:RGB,DEPTH[,XML]    one registered color + 16-bit depth image pair
//                           (PNG or TIFF; optional PCL ImageGrabber XML with
//                           the intrinsics and z_multiplication_factor)
//   tiff:DIR                a PCL ImageGrabber directory: *_rgb.tiff +
//                           *_depth.tiff (+ *.xml intrinsics) per frame
//   openni2[:DEVICE]        a live OpenNI2 camera (Xtion/Kinect class) through
//                           pcl::io::OpenNI2Grabber; DEVICE is an OpenNI2 URI
//                           or "#1", "#2" … as PCL understands it
//   render:SCENE.json       the synthetic renderer (sim/renderer.h; sources.h)
//   ros, rosbag:FILE.bag    ROS 1 camera topics, live or from a bag (ros/,
//                           built with SCENEKB_ROS; sources.h)
//
// Error model: Next() returns
//   - a Frame, or
//   - a non-OK Status other than EndOfStream for one bad frame (missing,
//     truncated or corrupt file, wrong size, no valid depth …). The message
//     names the file. The source has already moved past that frame: the
//     caller logs the Status and calls Next() again — nothing else is lost.
//   - Status::EndOfStream() when there are no more frames (it keeps
//     returning EndOfStream after that).
//   A live camera that stops delivering returns Status::Unavailable from
//   Next() (the caller may retry).
//
// Thread-safety: a FrameSource is used by one thread at a time (Next() mutates
// its position). Distinct sources are independent.
#pragma once

#include <cstddef>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "scenekb/perception/frames/frame.h"
#include "scenekb/status.h"

namespace scenekb::perception {

class FrameSource {
 public:
  virtual ~FrameSource() = default;

  // The next frame, a Status for a bad frame (skipped; call again), or
  // Status::EndOfStream(). See the error model above.
  virtual Result<Frame> Next() = 0;

  // Number of frames (good and bad) the source will yield, when known
  // (files); std::nullopt for live cameras.
  virtual std::optional<size_t> size() const { return std::nullopt; }

  // One line for logs, e.g. "tum:/data/fr1_desk (798 frames, depth scale 5000)".
  virtual std::string Describe() const = 0;
};

// Options shared by the file sources. Unset fields mean "from the data, else
// the default".
struct SourceOptions {
  // Depth PNG/TIFF units per metre (TUM: 5000; millimetre images: 1000).
  // Unset: camera.json / XML of the data, else 5000 for tum:, 1000 for
  // pair:/tiff: (PCL grabber TIFFs are millimetres).
  std::optional<double> depth_scale;
  // Camera model. Unset: camera.json / intrinsics file of the data, else
  // fx = fy = 525, cx = (w-1)/2, cy = (h-1)/2 for the image size.
  std::optional<Intrinsics> intrinsics;
  // TUM rgb.txt/depth.txt/groundtruth.txt matching: the largest timestamp
  // difference (seconds) accepted between a color image and its depth image
  // or pose.
  double max_time_difference_s = 0.02;
  // Frames whose valid-depth fraction is below this are rejected as bad
  // ("no valid depth"). 0 rejects only frames with no valid depth at all.
  double min_valid_depth_fraction = 0.0;
};

// Opens a source from its spec string (see the list at the top of this file).
// Fails (NotFound / InvalidArgument / Unavailable / Corrupt) with a message
// naming the spec or file when the source cannot be opened at all — e.g. a
// missing directory, an empty file list, "no OpenNI2 device found". Bad
// individual frames are reported later by Next().
//
// This is the frames stage's part: the schemes above that need no other
// stage. `more` adds schemes (the renderer's render:, ROS); OpenSource
// (scenekb/perception/sources.h) is this with every scheme the build has.
struct SourceScheme {
  std::string name;   // e.g. "render"
  std::string usage;  // e.g. "render:SCENE.json", for messages
  std::function<Result<std::unique_ptr<FrameSource>>(const std::string& arg,
                                                     const SourceOptions& options)>
      open;
  bool argument_optional = false;  // the spec may be the bare name (e.g. "ros")
};
Result<std::unique_ptr<FrameSource>> OpenFrameSource(const std::string& spec,
                                                     const SourceOptions& options = {},
                                                     const std::vector<SourceScheme>& more = {});

// Reads one registered color + depth image pair (PNG, TIFF or anything
// cv::imread reads). Depth must be single-channel 16-bit unsigned (0 =
// missing), converted to metres with `depth_scale` units per metre; a
// single-channel 32-bit float depth image is taken as metres already. Errors
// name the file: NotFound (missing), Corrupt (undecodable/truncated),
// InvalidArgument (wrong channel count or bit depth, color/depth size mismatch,
// size different from `intrinsics`' width × height when given, no valid depth).
Result<Frame> ReadImagePair(const std::string& rgb_path, const std::string& depth_path,
                            double depth_scale,
                            const std::optional<Intrinsics>& intrinsics = std::nullopt,
                            double min_valid_depth_fraction = 0.0);

// Reads a PCL ImageGrabber intrinsics XML (<depth><focal_length_x>… and
// <z_multiplication_factor>, in metres per unit). Sets width/height from the
// given image size. Fails with NotFound/Corrupt naming the file.
struct GrabberXml {
  Intrinsics intrinsics;
  double depth_scale = 1000.0;  // units per metre (1 / z_multiplication_factor)
};
Result<GrabberXml> ReadGrabberXml(const std::string& path, int width = 640, int height = 480);

// A live OpenNI2 camera through pcl::io::OpenNI2Grabber (registered depth,
// VGA). `device` is "" for the first device, or an OpenNI2 URI / "#N".
// Fails with Status::Unavailable("no OpenNI2 device found …") when no device is
// attached (never throws, never crashes). Next() waits up to `timeout_ms` for a
// frame and returns Unavailable when the camera stops delivering (unplugged).
Result<std::unique_ptr<FrameSource>> OpenOpenNI2Source(const std::string& device = "",
                                                       int timeout_ms = 2000);

// Converts 16-bit depth units (0 = missing) to metres (NaN = missing). Exposed
// for the sources and the tests.
cv::Mat DepthUnitsToMetres(const cv::Mat& depth16, double units_per_metre);
// Inverse: metres (NaN/≤0 = missing) to 16-bit units, rounded, 0 = missing;
// values above 65535 units become 0 (missing).
cv::Mat DepthMetresToUnits(const cv::Mat& depth_m, double units_per_metre);

// "Natural" file name order: digit runs compare as numbers ("learn6" <
// "learn17"), everything else byte-wise. Used for directory sources.
bool NaturalLess(const std::string& a, const std::string& b);

}  // namespace scenekb::perception
