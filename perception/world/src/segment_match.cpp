#include "scenekb/perception/world/segment_match.h"

#include <algorithm>

namespace scenekb::perception {

std::vector<int> MatchObjectsToSegments(const std::vector<Box3>& object_boxes,
                                        const std::vector<Eigen::Vector3d>& segment_centers,
                                        const Eigen::Isometry3d& camera_T_support) {
  struct Pair {
    double d;
    size_t o, s;
  };
  std::vector<Pair> pairs;
  for (size_t o = 0; o < object_boxes.size(); ++o) {
    const Eigen::Vector3d center = camera_T_support * object_boxes[o].center;
    const double limit = 0.5 * object_boxes[o].size.maxCoeff() + 0.03;
    for (size_t s = 0; s < segment_centers.size(); ++s) {
      const double d = (segment_centers[s] - center).norm();
      if (d <= limit) pairs.push_back({d, o, s});
    }
  }
  std::stable_sort(pairs.begin(), pairs.end(),
                   [](const Pair& a, const Pair& b) { return a.d < b.d; });
  std::vector<int> segment_of(object_boxes.size(), -1);
  std::vector<bool> taken(segment_centers.size(), false);
  for (const Pair& p : pairs) {
    if (segment_of[p.o] >= 0 || taken[p.s]) continue;
    segment_of[p.o] = static_cast<int>(p.s);
    taken[p.s] = true;
  }
  return segment_of;
}

}  // namespace scenekb::perception
