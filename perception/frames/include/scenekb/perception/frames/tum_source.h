// TUM RGB-D style directories (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats)
// and the output of `scenekb-render`.
//
// Layout read:
//   DIR/rgb/*.png            8-bit color images
//   DIR/depth/*.png          16-bit depth, `depth_scale` units per metre (TUM: 5000)
//   DIR/associations.txt     "t_rgb rgb/F.png t_depth depth/F.png" per line, or, when
//                            absent, DIR/rgb.txt + DIR/depth.txt ("t file" per line)
//                            matched by nearest timestamp (≤ max_time_difference_s)
//   DIR/groundtruth.txt      optional "t tx ty tz qx qy qz qw" (world_T_camera), matched
//                            to each color timestamp by nearest time → has_pose
//   DIR/camera.json          optional {"fx","fy","cx","cy","width","height",
//                            "depth_scale"}; also accepted: intrinsics.json, or a TUM
//                            style "camera.txt"/"intrinsics.txt" with "fx fy cx cy"
// Lines starting with '#' are comments. Frame::name is the color file's path,
// Frame::stamp_ns the color timestamp.
//
// Bad frames (missing/corrupt/truncated images, wrong sizes, no valid depth)
// come back from Next() as a Status naming the file; the source moves on.
// Thread-safety: as FrameSource (one thread at a time).
#pragma once

#include <memory>
#include <string>

#include "scenekb/perception/frames/frame_source.h"

namespace scenekb::perception {

// Opens a TUM directory. Fails with NotFound when DIR or its lists are missing,
// Corrupt when a list line cannot be parsed (message: "FILE:LINE: …"),
// InvalidArgument when the lists match no frame at all.
Result<std::unique_ptr<FrameSource>> OpenTumSource(const std::string& dir,
                                                   const SourceOptions& options = {});

}  // namespace scenekb::perception
