// OpenSource (sources.h): the frames stage's schemes plus the renderer's.
#include "scenekb/perception/sources.h"

#include <utility>
#include <vector>

#include "scenekb/perception/sim/renderer.h"
#ifdef SCENEKB_HAVE_ROS
#include "scenekb/ros/ros.h"
#endif

namespace scenekb::perception {

Result<std::unique_ptr<FrameSource>> OpenSource(const std::string& spec,
                                                const SourceOptions& options) {
  static const std::vector<SourceScheme> kMore = [] {
    std::vector<SourceScheme> more = {
      {"render", "render:SCENE.json",
       [](const std::string& arg, const SourceOptions&) -> Result<std::unique_ptr<FrameSource>> {
         auto r = RenderSource::Open(arg);
         if (!r.ok()) return r.status();
         return std::unique_ptr<FrameSource>(std::move(r).value());
       }},
    };
#ifdef SCENEKB_HAVE_ROS
    for (SourceScheme& s : scenekb::ros::SourceSchemes()) more.push_back(std::move(s));
#endif
    return more;
  }();
  return OpenFrameSource(spec, options, kMore);
}

}  // namespace scenekb::perception
