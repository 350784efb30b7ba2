// OpenSource: a frame source from its spec string, with every scheme this
// build has: the frames stage's (tum:, pcd:, pair:, tiff:, openni2;
// frames/frame_source.h) and the synthetic renderer's render:SCENE.json
// (sim/renderer.h), and ros / rosbag:FILE.bag when built with ROS
// (scenekb/ros/ros.h). What `scenekbd --source` and the tools open.
#pragma once

#include <memory>
#include <string>

#include "scenekb/perception/frames/frame_source.h"
#include "scenekb/status.h"

namespace scenekb::perception {

// Fails (NotFound / InvalidArgument / Unavailable / Corrupt) with a message
// naming the spec or file when the source cannot be opened at all — e.g. a
// missing directory, an empty file list, "no OpenNI2 device found". Bad
// individual frames are reported later by Next().
Result<std::unique_ptr<FrameSource>> OpenSource(const std::string& spec,
                                                const SourceOptions& options = {});

}  // namespace scenekb::perception
