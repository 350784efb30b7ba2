// ModelLibrary: the folder of object models (`scenekbd --models DIR`), one
// subdirectory per model (model.h). Learned models are added at run time and
// saved at once, so they survive a restart (paper §3.2, lifelong learning).
//
// Thread-safety: not synchronised. Models are held as shared_ptr<const>, so
// a Recognizer built from a library keeps working while the library gets new
// models; callers serialise Load/Add with readers.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "scenekb/perception/recognition/model.h"
#include "scenekb/status.h"

namespace scenekb::perception {

class ModelLibrary {
 public:
  ModelLibrary() = default;  // empty, in memory only (Add does not save)

  // Replaces the contents with every model directory under `dir` (a
  // subdirectory holding model.json) and remembers `dir` for Add. When
  // `create` is true a missing `dir` is created. Returns NotFound / IoError
  // only when `dir` itself cannot be read; a model that fails to load is
  // skipped, its error (naming the file) kept in load_errors(), and the rest
  // still loads.
  Status Load(const std::string& dir, bool create = false);

  // Adds a model (validated with ValidateModel). When the library has a
  // directory, the model is saved to <dir>/<name> first; nothing is added if
  // saving fails. An existing model of the same name is an InvalidArgument
  // unless `replace` is true.
  Status Add(ObjectModel model, bool replace = false);

  // The model of that name, or null.
  std::shared_ptr<const ObjectModel> Find(std::string_view name) const;

  const std::vector<std::shared_ptr<const ObjectModel>>& models() const { return models_; }
  std::vector<std::string> Names() const;
  size_t size() const { return models_.size(); }
  bool empty() const { return models_.empty(); }

  // The errors of the last Load, one per model that failed.
  const std::vector<Status>& load_errors() const { return load_errors_; }
  const std::string& directory() const { return directory_; }

  // Incremented by every successful Load/Add (recognizers rebuild on change).
  uint64_t generation() const { return generation_; }

  // A free name `<prefix><N>` with N one more than the largest in use (>= 1).
  std::string NextName(std::string_view prefix = "unknown_") const;

 private:
  std::string directory_;
  std::vector<std::shared_ptr<const ObjectModel>> models_;  // sorted by name
  std::vector<Status> load_errors_;
  uint64_t generation_ = 0;
};

}  // namespace scenekb::perception
