#include "scenekb/fact_set.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <iterator>

namespace scenekb::perception {

namespace {

bool IsPlainAtom(const std::string& s) {
  if (s.empty() || !std::islower(static_cast<unsigned char>(s[0]))) return false;
  return std::all_of(s.begin(), s.end(), [](unsigned char c) {
    return std::isalnum(c) || c == '_';
  });
}

void AppendValue(const Value& v, std::string* out) {
  if (const auto* a = std::get_if<Atom>(&v)) {
    *out += QuoteAtom(a->name);
  } else if (const auto* i = std::get_if<int64_t>(&v)) {
    *out += std::to_string(*i);
  } else {
    double d = std::get<double>(v);
    char buf[64];
    // %.15g round-trips the values we produce; force a float syntax.
    std::snprintf(buf, sizeof buf, "%.15g", d);
    std::string s(buf);
    if (s.find_first_of(".eEn") == std::string::npos) s += ".0";
    *out += s;
  }
}

}  // namespace

std::string QuoteAtom(const std::string& name) {
  if (IsPlainAtom(name) || name == "[]") return name;
  std::string q = "'";
  for (char c : name) {
    if (c == '\'') q += "\\'";
    else if (c == '\\') q += "\\\\";
    else if (c == '\n') q += "\\n";
    else q += c;
  }
  q += "'";
  return q;
}

std::string Fact::ToProlog() const {
  std::string out = QuoteAtom(name);
  if (args.empty()) return out;
  out += '(';
  for (size_t i = 0; i < args.size(); ++i) {
    if (i) out += ',';
    AppendValue(args[i], &out);
  }
  out += ')';
  return out;
}

void FactSet::Diff(const FactSet& prev, const FactSet& next,
                   std::vector<Fact>* added, std::vector<Fact>* removed) {
  if (added) {
    std::set_difference(next.begin(), next.end(), prev.begin(), prev.end(),
                        std::back_inserter(*added));
  }
  if (removed) {
    std::set_difference(prev.begin(), prev.end(), next.begin(), next.end(),
                        std::back_inserter(*removed));
  }
}

}  // namespace scenekb::perception
