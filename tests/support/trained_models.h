// Models trained from renderings, for tests that need a library of known
// objects (tabletop_ten's, distractors).
#pragma once

#include <utility>
#include <vector>

#include <fmt/format.h>

#include "scenekb/perception/recognition/model_library.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/scene_description.h"
#include "scenekb/status.h"

namespace scenekb::testing {

// Trains every object of `objects` (named by its id) into `lib`; the first
// failure, naming its object.
inline Status TrainInto(perception::ModelLibrary& lib, const std::vector<perception::ObjectDesc>& objects,
                        const perception::TrainingOptions& opt = {}) {
  for (const perception::ObjectDesc& o : objects) {
    auto model = perception::TrainFromRendering(o.id, o, opt);
    if (!model.ok()) return Status::InvalidArgument(fmt::format("{}: {}", o.id, model.status().ToString()));
    if (Status st = lib.Add(std::move(model).value()); !st.ok()) {
      return Status::InvalidArgument(fmt::format("{}: {}", o.id, st.ToString()));
    }
  }
  return Status::Ok();
}

}  // namespace scenekb::testing
