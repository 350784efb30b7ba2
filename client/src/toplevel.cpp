// Toplevel-style answer formatting.
#include "scenekb/client/toplevel.h"

#include <map>

namespace scenekb::client {
namespace {

bool IsFreeVar(const Value& v) { return v.is_variable() && v.text() != "_"; }

Value Rename(const Value& v, const std::map<std::string, std::string>& reps) {
  if (v.is_variable()) {
    if (v.text() == "_") return v;
    auto it = reps.find(v.text());
    return Value::Variable(it != reps.end() ? it->second : "_" + v.text());
  }
  if (v.is_compound() || v.is_list()) {
    std::vector<Value> args;
    args.reserve(v.arity());
    for (const Value& a : v.args()) args.push_back(Rename(a, reps));
    return v.is_list() ? Value::List(std::move(args))
                       : Value::Compound(v.functor(), std::move(args));
  }
  return v;
}

}  // namespace

std::string FormatSolution(const Bindings& solution) {
  // The first query variable bound to a free variable names it.
  std::map<std::string, std::string> reps;
  for (const auto& [name, value] : solution) {
    if (IsFreeVar(value)) reps.emplace(value.text(), name);
  }
  std::string out;
  for (const auto& [name, value] : solution) {
    std::string line;
    if (value.is_variable()) {
      if (value.text() == "_") continue;
      const std::string& rep = reps.at(value.text());
      if (rep == name) continue;
      line = rep + " = " + name;
    } else {
      line = name + " = " + Rename(value, reps).ToToplevelString(699);
    }
    if (!out.empty()) out += ",\n";
    out += line;
  }
  return out.empty() ? "true" : out;
}

std::string FormatAnswers(const std::vector<Bindings>& solutions) {
  if (solutions.empty()) return "false.\n";
  std::string out;
  for (size_t i = 0; i < solutions.size(); ++i) {
    if (i > 0) out += " ;\n";
    out += FormatSolution(solutions[i]);
  }
  out += ".\n";
  return out;
}

std::string AnswersToJson(const std::vector<Bindings>& solutions) {
  std::string out = solutions.empty() ? R"({"result":"false","solutions":[)"
                                      : R"({"result":"true","solutions":[)";
  for (size_t i = 0; i < solutions.size(); ++i) {
    if (i > 0) out += ',';
    out += '{';
    bool first = true;
    for (const auto& [name, value] : solutions[i]) {
      if (!first) out += ',';
      first = false;
      out += Value::String(name).ToJson();
      out += ':';
      out += value.ToJson();
    }
    out += '}';
  }
  out += "]}";
  return out;
}

size_t FullStopPosition(std::string_view text) {
  auto is_symbol = [](char c) {
    return std::string_view("#$&*+-./:<=>?@^~\\").find(c) != std::string_view::npos;
  };
  auto is_space = [](char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; };
  size_t ended = std::string_view::npos;  // position of the last token if a full stop
  size_t i = 0;
  while (i < text.size()) {
    char c = text[i];
    if (is_space(c)) {
      ++i;
      continue;
    }
    // Comments do not change whether the text ended with a full stop.
    if (c == '%') {
      while (i < text.size() && text[i] != '\n') ++i;
      continue;
    }
    if (c == '/' && i + 1 < text.size() && text[i + 1] == '*') {
      size_t end = text.find("*/", i + 2);
      if (end == std::string_view::npos) return std::string_view::npos;  // open comment
      i = end + 2;
      continue;
    }
    ended = std::string_view::npos;
    if (c == '0' && i + 1 < text.size() && text[i + 1] == '\'') {
      // 0'c character code: skip the quote and the (possibly escaped) char.
      i += 2;
      if (i < text.size() && text[i] == '\\') ++i;
      if (i < text.size()) ++i;
      continue;
    }
    if (c == '\'' || c == '"' || c == '`') {
      size_t j = i + 1;
      bool closed = false;
      while (j < text.size()) {
        if (text[j] == '\\') {
          j += 2;
          continue;
        }
        if (text[j] == c) {
          if (j + 1 < text.size() && text[j + 1] == c) {  // doubled quote
            j += 2;
            continue;
          }
          closed = true;
          break;
        }
        ++j;
      }
      if (!closed) return std::string_view::npos;  // open quote
      i = j + 1;
      continue;
    }
    if (is_symbol(c)) {
      size_t j = i;
      while (j < text.size() && is_symbol(text[j])) ++j;
      // A lone `.` followed by layout or the end is the full stop.
      if (j == i + 1 && c == '.' && (j == text.size() || is_space(text[j]) || text[j] == '%')) {
        ended = i;
      }
      i = j;
      continue;
    }
    ++i;
  }
  return ended;
}

bool EndsWithFullStop(std::string_view text) {
  return FullStopPosition(text) != std::string_view::npos;
}

}  // namespace scenekb::client
