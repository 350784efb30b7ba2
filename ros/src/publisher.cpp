// Publisher (publisher.h): the believed objects rebuilt from the KB's
// committed diffs, and each step's JSON; publisher_io.cpp puts them on ROS.
#include "scenekb/ros/publisher.h"

#include <fmt/format.h>

#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <string>

#include "publisher_io.h"

namespace scenekb::ros {
namespace {

using perception::Fact;
using perception::Value;

std::string AtomOf(const Value& v) {
  if (const auto* a = std::get_if<perception::Atom>(&v)) return a->name;
  if (const auto* i = std::get_if<int64_t>(&v)) return std::to_string(*i);
  return fmt::format("{}", std::get<double>(v));
}

double NumberOf(const Value& v) {
  if (const auto* d = std::get_if<double>(&v)) return *d;
  if (const auto* i = std::get_if<int64_t>(&v)) return static_cast<double>(*i);
  return 0.0;
}

struct ObjectState {
  std::string type = "unknown", color = "none";
  double size[3] = {0.05, 0.05, 0.05};
  double position[3] = {0, 0, 0};
  double confidence = 0;
  bool is_object = false;
};

}  // namespace

struct Publisher::Impl {
  std::mutex mu;
  std::map<std::string, ObjectState> objects;  // guarded by mu
  std::map<std::string, int> marker_ids;       // stable id per object name
  std::set<std::string> shown;                 // objects with markers out there
  std::shared_ptr<PublisherIo> io;

  void Apply(const Fact& f, bool add) {
    if (f.args.empty()) return;
    const std::string id = AtomOf(f.args[0]);
    if (f.name == "object") {
      if (add) {
        objects[id].is_object = true;
      } else {
        objects.erase(id);
      }
      return;
    }
    auto it = objects.find(id);
    if (it == objects.end()) {
      if (!add) return;
      it = objects.emplace(id, ObjectState{}).first;
    }
    ObjectState& o = it->second;
    if (!add) return;  // the new value of a changed attribute comes in `added`
    if (f.name == "type" && f.args.size() == 2) o.type = AtomOf(f.args[1]);
    if (f.name == "color" && f.args.size() == 2) o.color = AtomOf(f.args[1]);
    if (f.name == "confidence" && f.args.size() == 2) o.confidence = NumberOf(f.args[1]);
    if (f.name == "size" && f.args.size() == 4) {
      for (int k = 0; k < 3; ++k) o.size[k] = NumberOf(f.args[k + 1]);
    }
    if (f.name == "position" && f.args.size() == 4) {
      for (int k = 0; k < 3; ++k) o.position[k] = NumberOf(f.args[k + 1]);
    }
  }

  int MarkerId(const std::string& name) {
    auto [it, inserted] = marker_ids.emplace(name, static_cast<int>(marker_ids.size()) + 1);
    return it->second;
  }

  // Every believed object, and a deleted marker for each shown one that went.
  std::vector<ObjectMarker> Markers() {
    std::vector<ObjectMarker> out;
    std::set<std::string> now;
    for (const auto& [name, o] : objects) {
      if (!o.is_object) continue;
      now.insert(name);
      ObjectMarker m;
      m.id = MarkerId(name);
      m.name = name;
      m.type = o.type;
      m.color = o.color;
      for (int k = 0; k < 3; ++k) {
        m.position[k] = o.position[k];
        m.size[k] = o.size[k];
      }
      m.confidence = o.confidence;
      out.push_back(std::move(m));
    }
    for (const std::string& name : shown) {
      if (now.count(name)) continue;
      ObjectMarker m;
      m.id = MarkerId(name);
      m.name = name;
      m.deleted = true;
      out.push_back(std::move(m));
    }
    shown = std::move(now);
    return out;
  }
};

Publisher::Publisher(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

Publisher::~Publisher() = default;

Result<std::unique_ptr<Publisher>> Publisher::Create() {
  auto impl = std::make_unique<Impl>();
  impl->io = PublisherIo::Start();
  return std::unique_ptr<Publisher>(new Publisher(std::move(impl)));
}

void Publisher::OnCommit(int64_t step, double stamp_s, const std::vector<Fact>& added,
                         const std::vector<Fact>& removed) {
  std::lock_guard lock(impl_->mu);
  for (const Fact& f : removed) impl_->Apply(f, false);
  for (const Fact& f : added) impl_->Apply(f, true);
  if (!impl_->io->ready()) return;
  const std::string frame_id = impl_->io->FrameId();
  nlohmann::json j;
  j["step"] = step;
  j["stamp"] = stamp_s;
  j["frame_id"] = frame_id;
  j["added"] = nlohmann::json::array();
  j["removed"] = nlohmann::json::array();
  for (const Fact& f : added) j["added"].push_back(f.ToProlog());
  for (const Fact& f : removed) j["removed"].push_back(f.ToProlog());
  impl_->io->Publish(step, stamp_s, frame_id, impl_->Markers(), j.dump());
}

}  // namespace scenekb::ros
