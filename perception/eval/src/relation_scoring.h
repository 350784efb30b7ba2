// Believed-to-truth matching and relation scoring shared by the sequence
// evaluator and the real-capture suite (evaluation_sequence.cpp).
#pragma once

#include <map>
#include <string>
#include <vector>

#include "scenekb/perception/eval/evaluation.h"
#include "scenekb/perception/world/world_model.h"

namespace scenekb::perception::eval_internal {

// Names of the believed objects (index-aligned with world.Believed()) from
// the truth objects they match (evaluation.h "Matching"); "" = unmatched.
std::vector<std::string> MatchBelieved(const WorldModel& world, const Frame& frame,
                                       const FrameLabel& label, const SequenceOptions& options);

// Scores the believed relations of `world` against `label` (relations in
// `order`; "stable" only when labelled), adding to `counts` and appending
// "<frame>: FP on(a,b)" texts to `errors`. Unmatched believed objects take
// part as unmatched_<k>.
void ScoreBelievedRelations(const WorldModel& world, const Frame& frame, const FrameLabel& label,
                            const SequenceOptions& options, const std::vector<std::string>& order,
                            std::map<std::string, Counts>* counts,
                            std::vector<std::string>* errors);

}  // namespace scenekb::perception::eval_internal
