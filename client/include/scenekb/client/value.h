// Value: a Prolog term as decoded from an MQI answer, and Bindings: one
// solution (variable name -> Value) in the order the variables appear in the
// goal.
//
// MQI encodes answers with library(term_to_json), which is lossy; decoding
// follows the reference client (swiplserver):
//   - a JSON string starting with an ASCII capital or `_` is a variable
//     (`_` is an anonymous one), any other string is an atom: MQI sends
//     atoms and strings alike, so a Prolog string arrives as an atom;
//   - integers outside 32 bits arrive as digit strings and are decoded as
//     integers (so an atom like '12345678901' is read back as a number);
//   - {"functor": F, "args": [...]} is a compound, a JSON array a proper list;
//     a partial list arrives as '[|]'(H, T) compounds;
//   - 1.0Inf / 1.5NaN (which SWI-Prolog writes unquoted) become floats.
// Strings (kString) can still be built by callers, e.g. to quote a goal
// argument with ToString().
//
// Thread-safety: plain immutable-by-convention values; safe to copy.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace scenekb::client {

class Value {
 public:
  enum class Kind { kAtom, kInteger, kFloat, kString, kCompound, kList, kVariable };

  // An anonymous variable `_`.
  Value() = default;
  static Value Atom(std::string name);
  static Value Integer(int64_t v);
  // An integer of any size from its decimal text (e.g. "-123456789012345678901").
  // Returns nullopt when `decimal` is not an integer.
  static std::optional<Value> BigInteger(std::string_view decimal);
  static Value Float(double v);
  static Value String(std::string text);
  static Value Compound(std::string functor, std::vector<Value> args);
  static Value List(std::vector<Value> items);
  static Value Variable(std::string name);

  Kind kind() const { return kind_; }
  bool is_atom() const { return kind_ == Kind::kAtom; }
  bool is_integer() const { return kind_ == Kind::kInteger; }
  bool is_float() const { return kind_ == Kind::kFloat; }
  bool is_number() const { return is_integer() || is_float(); }
  bool is_string() const { return kind_ == Kind::kString; }
  bool is_compound() const { return kind_ == Kind::kCompound; }
  bool is_list() const { return kind_ == Kind::kList; }
  bool is_variable() const { return kind_ == Kind::kVariable; }
  // Atom name, string text, functor name, variable name, or an integer's
  // decimal text.
  const std::string& text() const { return text_; }
  const std::string& functor() const { return text_; }
  // The integer's value; false from fits_int64() when it has more than 64 bits
  // (then integer() is 0 and text() holds the digits).
  int64_t integer() const { return int_; }
  bool fits_int64() const { return fits_; }
  double float_value() const { return float_; }
  // Any number as a double (integers converted).
  double number() const;
  // Compound arguments or list elements.
  const std::vector<Value>& args() const { return args_; }
  size_t arity() const { return args_.size(); }
  const Value& arg(size_t i) const { return args_.at(i); }

  // Prolog syntax, as writeq/1 prints it: quoted atoms and strings, operators
  // (`a:-b`, `1+2`), lists, {}/1, partial lists ('[|]' chains as [a|T]).
  std::string ToString() const;
  // As the SWI-Prolog toplevel prints answers: like ToString() with a space
  // after argument and list commas (`f(a, b)`, `[1, 2]`), and a term whose
  // operator priority exceeds `max_priority` in parentheses.
  std::string ToToplevelString(int max_priority = 1200) const;
  // The term in MQI's JSON encoding (as library(term_to_json) writes it,
  // except that all 64-bit integers are JSON numbers and non-finite floats
  // are the strings "1.0Inf", "-1.0Inf", "1.5NaN").
  std::string ToJson() const;

  friend bool operator==(const Value& a, const Value& b);
  friend bool operator!=(const Value& a, const Value& b) { return !(a == b); }
  friend bool operator<(const Value& a, const Value& b);  // an arbitrary total order

 private:
  Kind kind_ = Kind::kVariable;
  std::string text_ = "_";
  int64_t int_ = 0;
  bool fits_ = true;
  double float_ = 0.0;
  std::vector<Value> args_;
};

// One solution: the bindings of the goal's named variables, in goal order.
class Bindings {
 public:
  using Entry = std::pair<std::string, Value>;

  Bindings() = default;
  explicit Bindings(std::vector<Entry> entries) : entries_(std::move(entries)) {}

  // The binding of `name`, or nullptr when the goal had no such variable.
  const Value* Find(std::string_view name) const;
  // As Find(), but throws std::out_of_range for a name that is not there
  // (a programming error, like std::map::at).
  const Value& at(std::string_view name) const;
  bool contains(std::string_view name) const { return Find(name) != nullptr; }
  void Set(std::string name, Value value);
  size_t size() const { return entries_.size(); }
  bool empty() const { return entries_.empty(); }
  std::vector<Entry>::const_iterator begin() const { return entries_.begin(); }
  std::vector<Entry>::const_iterator end() const { return entries_.end(); }
  friend bool operator==(const Bindings& a, const Bindings& b) { return a.entries_ == b.entries_; }

 private:
  std::vector<Entry> entries_;
};

// Quotes `name` as Prolog needs it (`a`, `'hello world'`, `'don\'t'`, `[]`).
std::string QuoteAtom(std::string_view name);
// `text` as a Prolog double-quoted string with escapes.
std::string QuoteString(std::string_view text);

}  // namespace scenekb::client
