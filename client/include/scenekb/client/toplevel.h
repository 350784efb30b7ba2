// Formatting of answers the way the SWI-Prolog toplevel prints them, shared
// by the `scenekb` CLI and console.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "scenekb/client/value.h"

namespace scenekb::client {

// One solution: `X = a,\nY = f(b, c)`, or `true` when nothing is bound.
// Unbound variables are left out; variables bound to each other print as
// `X = Y`; other free variables as `_A`.
std::string FormatSolution(const Bindings& solution);

// All solutions: `X = a ;\nX = b.\n`, `true.\n` or `false.\n`.
std::string FormatAnswers(const std::vector<Bindings>& solutions);

// A JSON document for the solutions, e.g.
// {"result":"true","solutions":[{"X":"a"}]} or {"result":"false","solutions":[]};
// values use Value::ToJson().
std::string AnswersToJson(const std::vector<Bindings>& solutions);

// True when `text` ends with a Prolog full stop: a `.` outside quotes and
// comments, not part of a symbol-char token like `=..`, followed by white
// space or the end. The console reads lines until this holds.
bool EndsWithFullStop(std::string_view text);
// The offset of that terminating `.`, or std::string_view::npos.
size_t FullStopPosition(std::string_view text);

// The named variables of a goal text in order of first occurrence (the
// anonymous `_` left out), by Prolog's token rules: not inside quotes,
// 0'c codes or comments. The console builds its answer template from them.
std::vector<std::string> GoalVariableNames(std::string_view text);

}  // namespace scenekb::client
