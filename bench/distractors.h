// Distractor models for the benchmarks (`--distractors N[,N...]`): a lifelong
// robot's library grows, and recognition must stay fast. Model k is a
// deterministic random primitive (seed k: a box, cylinder or sphere of
// 3-30 cm in one of the CONVENTIONS.md colors), trained with the rendered
// trainer (TrainFromRendering) into a cache folder once and reused by later
// runs; a library of the scene's models plus the first N distractors is a
// folder of symbolic links into the caches (ModelLibrary follows them).
//
// Header-only, for bench/ (not a library: only benchmarks need it).
#pragma once

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "scenekb/perception/recognition/model.h"
#include "scenekb/perception/recognition/model_library.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/scene_description.h"

namespace scenekb::bench {

namespace sp = scenekb::perception;

// The default cache: $SCENEKB_DISTRACTOR_CACHE or <tmp>/scenekb_distractors.
inline std::string DefaultDistractorCache() {
  if (const char* e = std::getenv("SCENEKB_DISTRACTOR_CACHE"); e && *e) return e;
  return (std::filesystem::temp_directory_path() / "scenekb_distractors").string();
}

// "10,100,1000" -> {10, 100, 1000}; empty on a bad list.
inline std::vector<int> ParseCounts(const std::string& s) {
  std::vector<int> out;
  size_t pos = 0;
  while (pos <= s.size()) {
    const size_t comma = s.find(',', pos);
    const std::string part = s.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
    char* end = nullptr;
    const long v = std::strtol(part.c_str(), &end, 10);
    if (part.empty() || *end != '\0' || v < 0 || v > 100000) return {};
    out.push_back(static_cast<int>(v));
    if (comma == std::string::npos) break;
    pos = comma + 1;
  }
  return out;
}

inline std::string DistractorName(int k) { return fmt::format("distractor_{:04d}", k); }

// The description of distractor k (attempt a > 0: another draw, for a size
// the trainer could not make templates of).
inline sp::ObjectDesc DistractorDesc(int k, int attempt = 0) {
  std::mt19937_64 rng(0x5eed0000ULL + static_cast<uint64_t>(k) * 7919ULL + static_cast<uint64_t>(attempt));
  sp::ObjectDesc o = sp::RandomPrimitive(&rng);
  o.id = DistractorName(k);
  return o;
}

struct DistractorStats {
  int trained = 0;           // this run (the others came from the cache)
  double train_ms = 0;       // wall time of those
  int from_cache = 0;
};

// Where distractor k lives: trained under <cache>/<scenario>/, or, for
// k >= distinct (> 0), a copy of distractor k % distinct under another name
// in <cache>/<scenario>-copies/ (a large library without training every
// model: the same sizes and colors again, the same templates).
inline std::filesystem::path DistractorDir(const std::string& cache, const std::string& scenario, int k,
                                           int distinct) {
  if (distinct > 0 && k >= distinct)
    return std::filesystem::path(cache) / (scenario + "-copies") / DistractorName(k);
  return std::filesystem::path(cache) / scenario / DistractorName(k);
}

// Ensures distractors 0..n-1 exist; trains the missing ones (printing
// progress), copies the ones past `distinct` (0: all trained). False
// (message printed) on failure.
inline bool EnsureDistractors(const std::string& cache, const std::string& scenario, int n,
                              DistractorStats* stats, int distinct = 0) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::path(cache) / scenario;
  std::error_code ec;
  fs::create_directories(dir, ec);
  fs::create_directories(fs::path(cache) / (scenario + "-copies"), ec);
  const int trained = distinct > 0 ? std::min(n, distinct) : n;
  for (int k = 0; k < trained; ++k) {
    const fs::path m = dir / DistractorName(k);
    if (fs::exists(m / "model.json", ec)) {
      ++stats->from_cache;
      continue;
    }
    sp::TrainingOptions opt;
    opt.scenario = scenario;
    const auto t0 = std::chrono::steady_clock::now();
    bool done = false;
    for (int attempt = 0; attempt < 8 && !done; ++attempt) {
      auto model = sp::TrainFromRendering(DistractorName(k), DistractorDesc(k, attempt), opt);
      if (!model.ok()) continue;
      if (auto s = sp::SaveModel(*model, m.string()); !s.ok()) {
        std::fprintf(stderr, "%s\n", s.ToString().c_str());
        return false;
      }
      done = true;
    }
    if (!done) {
      std::fprintf(stderr, "distractor %d: no trainable draw\n", k);
      return false;
    }
    ++stats->trained;
    stats->train_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (stats->trained % 25 == 0)
      std::fprintf(stderr, "  trained %d distractors (%.0f ms each)\n", stats->trained,
                   stats->train_ms / stats->trained);
  }
  for (int k = trained; k < n; ++k) {
    const fs::path m = DistractorDir(cache, scenario, k, distinct);
    if (fs::exists(m / "model.json", ec)) continue;
    auto model = sp::LoadModel(DistractorDir(cache, scenario, k % distinct, distinct).string());
    if (!model.ok()) {
      std::fprintf(stderr, "%s\n", model.status().ToString().c_str());
      return false;
    }
    model->name = DistractorName(k);
    if (auto s = sp::SaveModel(*model, m.string()); !s.ok()) {
      std::fprintf(stderr, "%s\n", s.ToString().c_str());
      return false;
    }
  }
  return true;
}

// A library folder `out` (recreated) holding links to every model of
// `base` and to distractors 0..n-1 of the cache.
inline bool LinkLibrary(const std::string& base, const std::string& cache, const std::string& scenario,
                        int n, const std::string& out, int distinct = 0) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::remove_all(out, ec);
  fs::create_directories(out, ec);
  if (ec) return false;
  for (fs::directory_iterator it(base, ec), end; !ec && it != end; it.increment(ec)) {
    if (!fs::exists(it->path() / "model.json")) continue;
    fs::create_directory_symlink(fs::absolute(it->path()), fs::path(out) / it->path().filename(), ec);
    if (ec) return false;
  }
  for (int k = 0; k < n; ++k) {
    fs::create_directory_symlink(fs::absolute(DistractorDir(cache, scenario, k, distinct)),
                                 fs::path(out) / DistractorName(k), ec);
    if (ec) return false;
  }
  return true;
}

}  // namespace scenekb::bench
