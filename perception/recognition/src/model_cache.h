// A compact binary copy of a model's templates, masks and histogram beside
// its YAML files (issue 15: a 1,000-model library must load in <= 2 s, and
// parsing templates.yml.gz / views.yml.gz with cv::FileStorage costs
// 15-30 ms a model).
//
// <model dir>/linemod.cache holds what ReadTemplates/ReadViews give,
// keyed by the size and modification time of both YAML files and the
// model's pyramid levels: a cache whose key differs (the YAML rewritten,
// copied, touched) or that is short, truncated or of another format is
// ignored and the YAML is read (and the cache rewritten). The YAML files
// stay the model's truth; the cache is only ever derived from them, so
// deleting it is always safe.
#pragma once

#include <string>

#include "scenekb/perception/recognition/model.h"
#include "scenekb/status.h"

namespace scenekb::perception::model_cache {

inline constexpr char kFile[] = "linemod.cache";

// The key of the YAML files `templates` and `views` (their sizes and
// modification times); empty when either cannot be stat'ed.
std::string KeyOf(const std::string& templates, const std::string& views, int pyramid_levels);

// Fills m->views (templates, masks, depths) and m->hs_hist from `file` when
// its key is `key`. NotFound when absent or its key differs (the caller
// reads the YAML), Corrupt when it does not parse.
Status Read(const std::string& file, const std::string& key, ObjectModel* m);

// Writes `m`'s views and histogram under `key` (through a temporary and a
// rename, so readers never see half a file). IoError on failure (the
// caller may ignore it: the cache is an optimisation).
Status Write(const std::string& file, const std::string& key, const ObjectModel& m);

}  // namespace scenekb::perception::model_cache
