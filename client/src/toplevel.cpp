// Toplevel-style answer formatting.
#include "scenekb/client/toplevel.h"

#include <algorithm>
#include <cctype>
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

namespace {

enum class Token { kFullStopCandidate, kVariable, kOther };

// Scans Prolog text the way the reader splits it into tokens, as far as the
// console needs: comments and layout are skipped, quoted items (with
// escapes and doubled quotes), 0'c codes and numbers are one token each,
// words are variables when they start with a capital or `_`. Calls
// `on(kind, begin, end)` per token. False when a quote or block comment is
// left open (the text needs more lines).
template <typename F>
bool ScanTokens(std::string_view text, F&& on) {
  auto is_symbol = [](char c) {
    return std::string_view("#$&*+-./:<=>?@^~\\").find(c) != std::string_view::npos;
  };
  auto is_space = [](char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; };
  auto is_alnum = [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) != 0 || c == '_' ||
           static_cast<unsigned char>(c) >= 0x80;
  };
  size_t i = 0;
  while (i < text.size()) {
    const char c = text[i];
    if (is_space(c)) {
      ++i;
      continue;
    }
    if (c == '%') {
      while (i < text.size() && text[i] != '\n') ++i;
      continue;
    }
    if (c == '/' && i + 1 < text.size() && text[i + 1] == '*') {
      size_t end = text.find("*/", i + 2);
      if (end == std::string_view::npos) return false;  // open comment
      i = end + 2;
      continue;
    }
    const size_t begin = i;
    if (std::isdigit(static_cast<unsigned char>(c)) != 0) {
      if (c == '0' && i + 1 < text.size() && text[i + 1] == '\'') {
        // 0'c character code: skip the quote and the (possibly escaped) char.
        i += 2;
        if (i < text.size() && text[i] == '\\') ++i;
        if (i < text.size()) ++i;
      } else {
        // Digits, radix/hex letters, `_` digit groups, a fraction and an
        // exponent: 1.5e10 is one token, `1.` followed by layout is not.
        while (i < text.size() && is_alnum(text[i])) ++i;
        if (i + 1 < text.size() && text[i] == '.' &&
            std::isdigit(static_cast<unsigned char>(text[i + 1])) != 0) {
          ++i;
          while (i < text.size() && is_alnum(text[i])) ++i;
          if (i + 1 < text.size() && (text[i] == '+' || text[i] == '-') &&
              (text[i - 1] == 'e' || text[i - 1] == 'E')) {
            ++i;
            while (i < text.size() && is_alnum(text[i])) ++i;
          }
        }
      }
      on(Token::kOther, begin, i);
      continue;
    }
    if (is_alnum(c)) {
      while (i < text.size() && is_alnum(text[i])) ++i;
      const bool var = c == '_' || (c >= 'A' && c <= 'Z');
      on(var ? Token::kVariable : Token::kOther, begin, i);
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
      if (!closed) return false;  // open quote
      i = j + 1;
      on(Token::kOther, begin, i);
      continue;
    }
    if (is_symbol(c)) {
      size_t j = i;
      while (j < text.size() && is_symbol(text[j])) ++j;
      // A lone `.` followed by layout or the end is the full stop.
      const bool stop =
          j == i + 1 && c == '.' && (j == text.size() || is_space(text[j]) || text[j] == '%');
      i = j;
      on(stop ? Token::kFullStopCandidate : Token::kOther, begin, i);
      continue;
    }
    ++i;
    on(Token::kOther, begin, i);
  }
  return true;
}

}  // namespace

size_t FullStopPosition(std::string_view text) {
  size_t ended = std::string_view::npos;  // position of the last token if a full stop
  const bool complete = ScanTokens(text, [&](Token kind, size_t begin, size_t) {
    ended = kind == Token::kFullStopCandidate ? begin : std::string_view::npos;
  });
  return complete ? ended : std::string_view::npos;
}

std::vector<std::string> GoalVariableNames(std::string_view text) {
  std::vector<std::string> names;
  ScanTokens(text, [&](Token kind, size_t begin, size_t end) {
    if (kind != Token::kVariable) return;
    std::string name(text.substr(begin, end - begin));
    if (name != "_" && std::find(names.begin(), names.end(), name) == names.end()) {
      names.push_back(std::move(name));
    }
  });
  return names;
}

bool EndsWithFullStop(std::string_view text) {
  return FullStopPosition(text) != std::string_view::npos;
}

}  // namespace scenekb::client
