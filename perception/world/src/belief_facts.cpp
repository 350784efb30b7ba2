// WorldModel::BeliefFacts: the believed objects and their relations as the
// ground facts of DESIGN.md's KB schema.
#include <string>
#include <vector>

#include "scenekb/perception/world/world_model.h"

namespace scenekb::perception {

namespace {
std::string OrNone(const std::string& s) { return s.empty() ? "none" : s; }
}  // namespace

FactSet WorldModel::BeliefFacts() const {
  FactSet out;
  const std::vector<const TrackedObject*> believed = Believed();
  std::vector<std::string> ids;
  std::vector<Box3> boxes;
  ids.reserve(believed.size());
  boxes.reserve(believed.size());
  const double pq = config_.world_position_quantum;
  for (const TrackedObject* o : believed) {
    const Value id = A(o->id);
    ids.push_back(o->id);
    boxes.push_back(o->reported_box);
    out.Add(MakeFact("object", id));
    if (o->known()) {
      out.Add(MakeFact("type", id, A(o->type())));
      out.Add(MakeFact("known", id));
    } else {
      out.Add(MakeFact("unknown", id));
    }
    out.Add(MakeFact("shape", id, A(OrNone(o->shapes.Best()))));
    out.Add(MakeFact("color", id, A(OrNone(o->colors.Best()))));
    out.Add(MakeFact("material", id, A(OrNone(o->materials.Best()))));
    Eigen::Vector3d s = o->reported_box.size;
    if (o->has_footprint) s.head<2>() = o->reported_footprint;  // oriented, not axis-aligned
    out.Add(MakeFact("size", id, F(Quantize(s.x(), config_.size_quantum)),
                     F(Quantize(s.y(), config_.size_quantum)),
                     F(Quantize(s.z(), config_.size_quantum))));
    // The reported centre changes only through hysteresis, so its world
    // position (rounded for readable facts) is as stable as it is.
    const Eigen::Vector3d p = world_T_support_ * o->reported_box.center;
    out.Add(MakeFact("position", id, F(Quantize(p.x(), pq)), F(Quantize(p.y(), pq)),
                     F(Quantize(p.z(), pq))));
    const double c = std::min(o->confidence, 1.0);
    out.Add(MakeFact("confidence", id, F(Quantize(c, config_.confidence_quantum))));
  }
  AddRelationFacts(ComputeRelations(boxes, config_.relations), ids, config_.relations, &out);
  return out;
}

}  // namespace scenekb::perception
