// Evaluation harness: relation suites scored against the renderer's truth.
#include "scenekb/perception/eval/evaluation.h"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <set>

#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/sim/renderer.h"

namespace scenekb::perception {

namespace {

const char* kColors[] = {"red", "green", "blue", "yellow", "purple", "orange", "white"};

double Uniform(std::mt19937_64& rng, double lo, double hi) {
  return std::uniform_real_distribution<double>(lo, hi)(rng);
}

ObjectDesc RandomObject(std::mt19937_64& rng, bool ground, const std::string& id,
                        bool allow_cylinder) {
  ObjectDesc o;
  o.id = id;
  const double s = ground ? 1.8 : 1.0;
  bool cyl = allow_cylinder && Uniform(rng, 0, 1) < 0.3;
  if (cyl) {
    o.kind = PrimitiveKind::kCylinder;
    o.type = "cylinder";
    double d = Uniform(rng, 0.05, 0.08) * s;
    o.size = {d, d, Uniform(rng, 0.05, 0.09) * s};
  } else {
    o.kind = PrimitiveKind::kBox;
    o.type = "box";
    o.size = {Uniform(rng, 0.05, 0.08) * s, Uniform(rng, 0.05, 0.08) * s,
              Uniform(rng, 0.04, 0.08) * s};
  }
  o.color_name = kColors[std::uniform_int_distribution<int>(0, 6)(rng)];
  ColorByName(o.color_name, &o.rgb);
  o.material = "plastic";
  return o;
}

}  // namespace

const char* RelationSceneKindName(RelationSceneKind kind) {
  switch (kind) {
    case RelationSceneKind::kOn:
      return "on";
    case RelationSceneKind::kNear:
      return "near";
    case RelationSceneKind::kNone:
      return "none";
  }
  return "?";
}

void UseGroundSupport(SceneDescription* scene) {
  scene->scenario = "ground";
  scene->support.kind = "ground";
  scene->support.extent = {5.0, 5.0};
  scene->support.color_name = "grey";
  ColorByName("grey", &scene->support.rgb);
  scene->support.texture = "noise";
  scene->support.texture_scale = 0.25;
  scene->support.height = 0;
}

SceneDescription GenerateRelationScene(RelationSceneKind kind, Scenario scenario, int frames,
                                       std::mt19937_64& rng, const std::string& name) {
  const bool ground = scenario == Scenario::kGround;
  SceneDescription scene;
  scene.name = name;
  scene.scenario = ground ? "ground" : "tabletop";
  if (ground) UseGroundSupport(&scene);
  scene.noise.seed = rng();
  std::vector<ObjectDesc>& objs = scene.objects;
  // Distinct colors per scene so the HS/segmentation cues are not the test.
  auto add = [&](ObjectDesc o) {
    for (int tries = 0; tries < 10; ++tries) {
      bool clash = false;
      for (const auto& p : objs) clash |= p.color_name == o.color_name;
      if (!clash) break;
      o.color_name = kColors[std::uniform_int_distribution<int>(0, 6)(rng)];
      ColorByName(o.color_name, &o.rgb);
    }
    objs.push_back(o);
  };
  const double s = ground ? 1.8 : 1.0;
  switch (kind) {
    case RelationSceneKind::kOn: {
      ObjectDesc bottom = RandomObject(rng, ground, "o1", false);
      bottom.size.x() = std::max(bottom.size.x(), 0.06 * s);
      bottom.size.y() = std::max(bottom.size.y(), 0.06 * s);
      bottom.position = {Uniform(rng, -0.05, 0.05) * s, Uniform(rng, -0.03, 0.03) * s, 0};
      add(bottom);
      ObjectDesc top = RandomObject(rng, ground, "o2", false);
      top.size.x() = std::min(top.size.x(), bottom.size.x());
      top.size.y() = std::min(top.size.y(), bottom.size.y());
      top.position = {bottom.position.x() + Uniform(rng, -0.2, 0.2) * bottom.size.x(),
                      bottom.position.y() + Uniform(rng, -0.2, 0.2) * bottom.size.y(),
                      bottom.size.z()};
      top.on = "o1";
      add(top);
      ObjectDesc far = RandomObject(rng, ground, "o3", true);
      far.position = {bottom.position.x() + (Uniform(rng, 0, 1) < 0.5 ? -1 : 1) * 0.2 * s,
                      bottom.position.y() + Uniform(rng, -0.03, 0.03) * s, 0};
      add(far);
      break;
    }
    case RelationSceneKind::kNear: {
      ObjectDesc a = RandomObject(rng, ground, "o1", true);
      ObjectDesc b = RandomObject(rng, ground, "o2", true);
      double gap = Uniform(rng, 0.015, 0.035);
      double x0 = Uniform(rng, -0.05, 0.05) * s;
      a.position = {x0 - a.size.x() / 2 - gap / 2, Uniform(rng, -0.01, 0.01), 0};
      b.position = {x0 + b.size.x() / 2 + gap / 2, a.position.y() + Uniform(rng, -0.01, 0.01), 0};
      add(a);
      add(b);
      break;
    }
    case RelationSceneKind::kNone: {
      int n = std::uniform_int_distribution<int>(2, 3)(rng);
      double x = -0.18 * s;
      for (int i = 0; i < n; ++i) {
        ObjectDesc o = RandomObject(rng, ground, fmt::format("o{}", i + 1), true);
        o.position = {x + o.size.x() / 2, Uniform(rng, -0.04, 0.04) * s, 0};
        x += o.size.x() + Uniform(rng, 0.12, 0.16) * s;
        add(o);
      }
      break;
    }
  }
  // Camera: a short arc in front of the objects (−y side looking along +y).
  const double radius = ground ? 1.2 : 0.75, height = ground ? 0.6 : 0.5;
  const Eigen::Vector3d center(0, 0, 0.03 * s);
  double from = Uniform(rng, -15, 0), to = from + 12;
  for (int i = 0; i < frames; ++i) {
    double a = (from + (frames > 1 ? (to - from) * i / (frames - 1) : 0)) * M_PI / 180;
    Eigen::Vector3d p =
        center + Eigen::Vector3d(radius * std::sin(a), -radius * std::cos(a), height);
    scene.trajectory.push_back(LookAt(p, center));
  }
  return scene;
}

Result<RelationSuiteResult> RunRelationSuite(const RelationSuiteOptions& options) {
  if (options.scenes_per_kind < 0 || options.frames < 1 || !(options.match_distance_m > 0)) {
    return Status::InvalidArgument(
        fmt::format("relation suite: scenes_per_kind {} must be >= 0, frames {} >= 1",
                    options.scenes_per_kind, options.frames));
  }
  auto t0 = std::chrono::steady_clock::now();
  RelationSuiteResult result;
  result.scenario = options.scenario;
  const std::string support = SupportPredicate(options.scenario);
  result.order = {"on", "stable", support, "clear", "near"};
  for (const auto& k : result.order) result.counts[k];
  std::mt19937_64 rng(options.seed);
  const RelationSceneKind kinds[] = {RelationSceneKind::kOn, RelationSceneKind::kNear,
                                     RelationSceneKind::kNone};
  for (RelationSceneKind kind : kinds) {
    for (int n = 0; n < options.scenes_per_kind; ++n) {
      std::string name = fmt::format("{}_{}", RelationSceneKindName(kind), n);
      SceneDescription scene =
          GenerateRelationScene(kind, options.scenario, options.frames, rng, name);
      auto renderer_r = Renderer::Create(scene);
      if (!renderer_r.ok()) return renderer_r.status();
      const Renderer& renderer = **renderer_r;
      PipelineConfig config = PipelineConfig::For(options.scenario);
      config.learn_unknown = false;
      auto pipe_r = Pipeline::Create(config);
      if (!pipe_r.ok()) return pipe_r.status();
      Pipeline& pipe = **pipe_r;
      for (int i = 0; i < renderer.frame_count(); ++i) {
        RenderedFrame rf = renderer.Render(i);
        auto step = pipe.Process(rf.frame, i);
        ++result.frames_processed;
        if (!step.ok()) ++result.frame_errors;
      }
      // Match believed objects to truth objects.
      const WorldModel& world = pipe.world();
      std::vector<const TrackedObject*> believed = world.Believed();
      const std::vector<ObjectTruth>& truth = renderer.objects();
      struct Cand {
        double d;
        size_t b, t;
      };
      std::vector<Cand> cands;
      for (size_t b = 0; b < believed.size(); ++b) {
        Eigen::Vector3d c = world.world_T_support() * believed[b]->reported_box.center;
        for (size_t t = 0; t < truth.size(); ++t) {
          double d = (c - truth[t].box.center).norm();
          Eigen::Vector3d lo = truth[t].box.min().array() - 0.02,
                          hi = truth[t].box.max().array() + 0.02;
          bool inside = (c.array() >= lo.array()).all() && (c.array() <= hi.array()).all();
          if (d < options.match_distance_m || inside) cands.push_back({d, b, t});
        }
      }
      std::sort(cands.begin(), cands.end(), [](const Cand& a, const Cand& b) { return a.d < b.d; });
      std::vector<std::string> names(believed.size());
      std::vector<bool> truth_used(truth.size(), false);
      SceneOutcome outcome;
      outcome.name = name;
      outcome.kind = kind;
      outcome.truth_objects = int(truth.size());
      outcome.believed = int(believed.size());
      for (const Cand& c : cands) {
        if (!names[c.b].empty() || truth_used[c.t]) continue;
        names[c.b] = truth[c.t].id;
        truth_used[c.t] = true;
        ++outcome.matched;
      }
      for (size_t b = 0; b < believed.size(); ++b) {
        if (names[b].empty()) names[b] = fmt::format("unmatched_{}", b);
      }
      // Relation sets as texts, per relation name.
      std::map<std::string, std::set<std::string>> got, want;
      Relations rel = world.ComputeBelievedRelations();
      for (auto [a, b] : rel.on) got["on"].insert(fmt::format("on({},{})", names[a], names[b]));
      for (int a : rel.stable) got["stable"].insert(fmt::format("stable({})", names[a]));
      for (int a : rel.on_support) got[support].insert(fmt::format("{}({})", support, names[a]));
      for (int a : rel.clear) got["clear"].insert(fmt::format("clear({})", names[a]));
      for (auto [a, b] : rel.near)
        got["near"].insert(fmt::format("near({},{})", names[a], names[b]));
      const SceneRelations& tr = renderer.relations();
      for (auto [a, st] : rel.stability) {
        auto it = tr.stability.find(names[a]);
        outcome.stability.push_back(
            it == tr.stability.end()
                ? fmt::format("stability({}) {:.2f} (no truth)", names[a], st)
                : fmt::format("stability({}) {:.2f} (truth {:.2f})", names[a], st, it->second));
      }
      for (const auto& [a, b] : tr.on) want["on"].insert(fmt::format("on({},{})", a, b));
      for (const auto& a : tr.stable) want["stable"].insert(fmt::format("stable({})", a));
      for (const auto& a : tr.on_support) want[support].insert(fmt::format("{}({})", support, a));
      for (const auto& a : tr.clear) want["clear"].insert(fmt::format("clear({})", a));
      for (const auto& [a, b] : tr.near) want["near"].insert(fmt::format("near({},{})", a, b));
      for (const auto& key : result.order) {
        Counts& c = result.counts[key];
        for (const auto& g : got[key]) {
          if (want[key].count(g)) {
            ++c.tp;
          } else {
            ++c.fp;
            outcome.false_positives.push_back(g);
          }
        }
        for (const auto& w : want[key]) {
          if (!got[key].count(w)) {
            ++c.fn;
            outcome.false_negatives.push_back(w);
          }
        }
      }
      result.scenes.push_back(std::move(outcome));
    }
  }
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

std::string RelationTableMarkdown(const RelationSuiteResult& result) {
  int n_on = 0, n_near = 0, n_none = 0;
  for (const auto& s : result.scenes) {
    (s.kind == RelationSceneKind::kOn     ? n_on
     : s.kind == RelationSceneKind::kNear ? n_near
                                          : n_none)++;
  }
  std::string out = fmt::format(
      "Relations, {} scenario: {} `on`, {} `near`, {} no-relation scenes, {} frames ({} "
      "rejected), {:.1f} s\n\n",
      result.scenario == Scenario::kGround ? "ground" : "tabletop", n_on, n_near, n_none,
      result.frames_processed, result.frame_errors, result.seconds);
  out += "| relation | TP | FP | FN | precision | recall | F-score |\n";
  out += "|---|---:|---:|---:|---:|---:|---:|\n";
  for (const auto& key : result.order) {
    const Counts& c = result.counts.at(key);
    out += fmt::format("| {} | {} |\n", key, c.MarkdownCells());
  }
  return out;
}

std::string Counts::MarkdownCells() const {
  auto ratio = [](bool defined, double v) {
    return defined ? fmt::format("{:.3f}", v) : std::string("n/a");
  };
  return fmt::format("{} | {} | {} | {} | {} | {}", tp, fp, fn, ratio(has_precision(), precision()),
                     ratio(has_recall(), recall()), ratio(has_f_score(), f_score()));
}

}  // namespace scenekb::perception
