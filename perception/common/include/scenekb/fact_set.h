// FactSet: the ground facts believed at one step (DESIGN.md "The KB"), built
// without Prolog. The world model produces it; scenekb::prolog commits it.
//
// A Fact is name(arg, ...) with atom, integer or float arguments. Ordering and
// equality are exact (floats compare by value), so callers should quantise
// continuous values (positions, sizes, confidences) before adding them, or
// every step would change every fact.
//
// Thread-safety: plain value types.
#pragma once

#include <cmath>
#include <cstdint>
#include <set>
#include <string>
#include <utility>
#include <variant>
#include <vector>

namespace scenekb::perception {

struct Atom {
  std::string name;
  auto operator<=>(const Atom&) const = default;
};

// One argument: an atom, an integer or a float.
using Value = std::variant<Atom, int64_t, double>;

struct Fact {
  std::string name;           // functor name, e.g. "on"
  std::vector<Value> args;    // arity = args.size()

  auto operator<=>(const Fact&) const = default;
  bool operator==(const Fact&) const = default;

  // Canonical Prolog text, e.g. on(cube_1,'Box 2'), size(a,0.05,0.05,0.1).
  std::string ToProlog() const;
};

// Quote an atom for Prolog text when needed ('Box 2', 'it''s', []).
std::string QuoteAtom(const std::string& name);

// Helpers for building facts tersely:  MakeFact("on", A("a"), A("b")).
inline Value A(std::string name) { return Atom{std::move(name)}; }
inline Value I(int64_t v) { return v; }
inline Value F(double v) { return v; }
template <typename... Args>
Fact MakeFact(std::string name, Args&&... args) {
  return Fact{std::move(name), std::vector<Value>{std::forward<Args>(args)...}};
}

class FactSet {
 public:
  using const_iterator = std::set<Fact>::const_iterator;

  void Add(Fact f) { facts_.insert(std::move(f)); }
  bool Remove(const Fact& f) { return facts_.erase(f) > 0; }
  bool Contains(const Fact& f) const { return facts_.count(f) > 0; }
  size_t size() const { return facts_.size(); }
  bool empty() const { return facts_.empty(); }
  void clear() { facts_.clear(); }
  const_iterator begin() const { return facts_.begin(); }
  const_iterator end() const { return facts_.end(); }
  bool operator==(const FactSet&) const = default;

  // Facts in `next` not in `prev` (added) and in `prev` not in `next`
  // (removed), both in order. O(|prev| + |next|).
  static void Diff(const FactSet& prev, const FactSet& next,
                   std::vector<Fact>* added, std::vector<Fact>* removed);

 private:
  std::set<Fact> facts_;
};

}  // namespace scenekb::perception
