// Value construction, comparison and Prolog-syntax printing (writeq-like).
#include "scenekb/client/value.h"

#include <fmt/format.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <stdexcept>
#include <tuple>

namespace scenekb::client {
namespace {

bool IsSymbolChar(char c) { return std::strchr("#$&*+-./:<=>?@^~\\", c) != nullptr && c != '\0'; }
bool IsAsciiAlnum(char c) {
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_';
}

// Decodes one UTF-8 code point at s[i]; advances i. Invalid bytes give -1.
int32_t NextCodePoint(std::string_view s, size_t& i) {
  unsigned char c = static_cast<unsigned char>(s[i]);
  int len = c < 0x80 ? 1 : (c >> 5) == 6 ? 2 : (c >> 4) == 14 ? 3 : (c >> 3) == 30 ? 4 : 0;
  if (len == 0 || i + len > s.size()) {
    ++i;
    return -1;
  }
  int32_t cp = len == 1 ? c : len == 2 ? (c & 0x1F) : len == 3 ? (c & 0x0F) : (c & 0x07);
  for (int k = 1; k < len; ++k) cp = (cp << 6) | (static_cast<unsigned char>(s[i + k]) & 0x3F);
  i += len;
  return cp;
}

// Letters outside ASCII that SWI-Prolog accepts in unquoted atoms. An
// approximation covering Latin, Greek and Cyrillic; anything else is quoted,
// which is always valid syntax.
bool IsLowerLetter(int32_t cp) {
  return (cp >= 'a' && cp <= 'z') || (cp >= 0xDF && cp <= 0xFF && cp != 0xF7) ||
         (cp >= 0x3AC && cp <= 0x3CE) || (cp >= 0x430 && cp <= 0x45F);
}
bool IsAlnumCp(int32_t cp) {
  if (cp < 0x80) return cp >= 0 && IsAsciiAlnum(static_cast<char>(cp));
  return (cp >= 0xC0 && cp <= 0x24F && cp != 0xD7 && cp != 0xF7) || (cp >= 0x386 && cp <= 0x3FF) ||
         (cp >= 0x400 && cp <= 0x4FF);
}

bool IsSoloAtom(std::string_view n) {
  return n == "[]" || n == "!" || n == ";" || n == "{}" || n == "|";
}

bool NeedsQuotes(std::string_view n) {
  if (n.empty()) return true;
  if (IsSoloAtom(n) && n != "|" && n != "[]") return false;
  size_t i = 0;
  int32_t first = NextCodePoint(n, i);
  if (IsLowerLetter(first)) {
    while (i < n.size()) {
      if (!IsAlnumCp(NextCodePoint(n, i))) return true;
    }
    return false;
  }
  for (char c : n) {
    if (!IsSymbolChar(c)) return true;
  }
  return false;
}

void AppendEscaped(std::string& out, std::string_view text, char quote) {
  out += quote;
  for (char c : text) {
    switch (c) {
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\t':
        out += "\\t";
        break;
      case '\r':
        out += "\\r";
        break;
      case '\a':
        out += "\\a";
        break;
      case '\b':
        out += "\\b";
        break;
      case '\f':
        out += "\\f";
        break;
      case '\v':
        out += "\\v";
        break;
      case '\0':
        out += "\\0\\";
        break;
      default:
        if (c == quote) {
          out += '\\';
          out += c;
        } else if (static_cast<unsigned char>(c) < 0x20 || c == 0x7F) {
          out += fmt::format("\\x{:x}\\", static_cast<unsigned>(static_cast<unsigned char>(c)));
        } else {
          out += c;
        }
    }
  }
  out += quote;
}

std::string FormatFloat(double d) {
  if (std::isnan(d)) return "1.5NaN";
  if (std::isinf(d)) return d > 0 ? "1.0Inf" : "-1.0Inf";
  std::string s = fmt::format("{}", d);
  size_t e = s.find_first_of("eE");
  std::string mantissa = s.substr(0, e);
  std::string exponent = e == std::string::npos ? "" : s.substr(e);
  if (mantissa.find('.') == std::string::npos) mantissa += ".0";
  return mantissa + exponent;
}

enum class OpType { kXfx, kXfy, kYfx, kFy, kFx };
struct Op {
  const char* name;
  int priority;
  OpType type;
};

constexpr Op kInfixOps[] = {
    {":-", 1200, OpType::kXfx},  {"-->", 1200, OpType::kXfx}, {";", 1100, OpType::kXfy},
    {"|", 1100, OpType::kXfy},   {"->", 1050, OpType::kXfy},  {"*->", 1050, OpType::kXfy},
    {",", 1000, OpType::kXfy},   {":=", 990, OpType::kXfx},   {"=", 700, OpType::kXfx},
    {"\\=", 700, OpType::kXfx},  {"==", 700, OpType::kXfx},   {"\\==", 700, OpType::kXfx},
    {"@<", 700, OpType::kXfx},   {"@>", 700, OpType::kXfx},   {"@=<", 700, OpType::kXfx},
    {"@>=", 700, OpType::kXfx},  {"=..", 700, OpType::kXfx},  {"is", 700, OpType::kXfx},
    {"=:=", 700, OpType::kXfx},  {"=\\=", 700, OpType::kXfx}, {"<", 700, OpType::kXfx},
    {">", 700, OpType::kXfx},    {"=<", 700, OpType::kXfx},   {">=", 700, OpType::kXfx},
    {">:<", 700, OpType::kXfx},  {":<", 700, OpType::kXfx},   {"as", 700, OpType::kXfx},
    {":", 200, OpType::kXfy},    {"+", 500, OpType::kYfx},    {"-", 500, OpType::kYfx},
    {"/\\", 500, OpType::kYfx},  {"\\/", 500, OpType::kYfx},  {"xor", 500, OpType::kYfx},
    {"*", 400, OpType::kYfx},    {"/", 400, OpType::kYfx},    {"//", 400, OpType::kYfx},
    {"rem", 400, OpType::kYfx},  {"mod", 400, OpType::kYfx},  {"div", 400, OpType::kYfx},
    {"<<", 400, OpType::kYfx},   {">>", 400, OpType::kYfx},   {"divmod", 400, OpType::kYfx},
    {"rdiv", 400, OpType::kYfx}, {"**", 200, OpType::kXfx},   {"^", 200, OpType::kXfy},
};
constexpr Op kPrefixOps[] = {
    {":-", 1200, OpType::kFx}, {"?-", 1200, OpType::kFx}, {"\\+", 900, OpType::kFy},
    {"-", 200, OpType::kFy},   {"+", 200, OpType::kFy},   {"\\", 200, OpType::kFy},
};

const Op* FindOp(const std::string& name, bool infix) {
  if (infix) {
    for (const Op& op : kInfixOps) {
      if (name == op.name) return &op;
    }
  } else {
    for (const Op& op : kPrefixOps) {
      if (name == op.name) return &op;
    }
  }
  return nullptr;
}

bool IsAlphaName(const std::string& n) { return !n.empty() && IsAsciiAlnum(n[0]); }

class Writer {
 public:
  explicit Writer(bool spaced) : spaced_(spaced) {}

  void Write(const Value& v, int max_priority, std::string& out) const {
    switch (v.kind()) {
      case Value::Kind::kAtom:
        WriteAtom(v.text(), max_priority, out);
        return;
      case Value::Kind::kInteger:
        out += v.text();
        return;
      case Value::Kind::kFloat:
        out += FormatFloat(v.float_value());
        return;
      case Value::Kind::kString:
        AppendEscaped(out, v.text(), '"');
        return;
      case Value::Kind::kVariable:
        out += v.text();
        return;
      case Value::Kind::kList:
        WriteList(v.args(), nullptr, out);
        return;
      case Value::Kind::kCompound:
        WriteCompound(v, max_priority, out);
        return;
    }
  }

 private:
  void WriteAtom(const std::string& name, int max_priority, std::string& out) const {
    // An operator atom standing alone as an operand is bracketed, as writeq does.
    const Op* op = FindOp(name, true);
    if (op == nullptr) op = FindOp(name, false);
    bool bracket = op != nullptr && op->priority > max_priority && max_priority < 999 &&
                   name != "," && name != "|";
    if (bracket) out += '(';
    if (name == "," || name == "|") {
      out += '\'';
      out += name;
      out += '\'';
    } else {
      out += QuoteAtom(name);
    }
    if (bracket) out += ')';
  }

  void WriteList(const std::vector<Value>& items, const Value* tail, std::string& out) const {
    out += '[';
    for (size_t i = 0; i < items.size(); ++i) {
      if (i > 0) out += spaced_ ? ", " : ",";
      Write(items[i], 999, out);
    }
    if (tail != nullptr) {
      out += '|';
      Write(*tail, 999, out);
    }
    out += ']';
  }

  void WriteCompound(const Value& v, int max_priority, std::string& out) const {
    const std::string& f = v.functor();
    const auto& args = v.args();
    if (f == "[|]" && args.size() == 2) {
      std::vector<Value> items;
      const Value* cur = &v;
      while (cur->is_compound() && cur->functor() == "[|]" && cur->arity() == 2) {
        items.push_back(cur->arg(0));
        cur = &cur->arg(1);
      }
      if (cur->is_list()) {
        items.insert(items.end(), cur->args().begin(), cur->args().end());
        WriteList(items, nullptr, out);
      } else {
        WriteList(items, cur, out);
      }
      return;
    }
    if (f == "{}" && args.size() == 1) {
      out += '{';
      Write(args[0], 1200, out);
      out += '}';
      return;
    }
    if (args.size() == 2) {
      if (const Op* op = FindOp(f, true)) {
        int p = op->priority;
        int lp = op->type == OpType::kYfx ? p : p - 1;
        int rp = op->type == OpType::kXfy ? p : p - 1;
        bool paren = p > max_priority;
        if (paren) out += '(';
        std::string left, right;
        Write(args[0], lp, left);
        Write(args[1], rp, right);
        out += left;
        if (f == ",") {
          out += spaced_ ? ", " : ",";
        } else if (IsAlphaName(f)) {
          out += ' ';
          out += f;
          out += ' ';
        } else {
          // Symbolic operators glue to their operands unless that would merge
          // tokens (`1- -1`, `a= \\+b`).
          if (!left.empty() && IsSymbolChar(left.back())) out += ' ';
          out += f == "|" ? "'|'" : QuoteAtom(f);
          if (!right.empty() && IsSymbolChar(right[0])) out += ' ';
        }
        out += right;
        if (paren) out += ')';
        return;
      }
    }
    if (args.size() == 1 && f != "-" && f != "+") {
      if (const Op* op = FindOp(f, false)) {
        WritePrefix(*op, args[0], max_priority, out);
        return;
      }
    }
    if (args.size() == 1 && (f == "-" || f == "+")) {
      WritePrefix(*FindOp(f, false), args[0], max_priority, out);
      return;
    }
    out += QuoteAtom(f);
    out += '(';
    for (size_t i = 0; i < args.size(); ++i) {
      if (i > 0) out += spaced_ ? ", " : ",";
      Write(args[i], 999, out);
    }
    out += ')';
  }

  void WritePrefix(const Op& op, const Value& arg, int max_priority, std::string& out) const {
    int p = op.priority;
    int ap = op.type == OpType::kFy ? p : p - 1;
    bool paren = p > max_priority;
    if (paren) out += '(';
    out += QuoteAtom(op.name);
    std::string a;
    // An operand that is itself an operator term gets its own brackets and a
    // space, as in `- (1+2)`; numbers need a space so `- 1` is not `-1`.
    bool arg_is_op =
        arg.is_compound() && ((arg.arity() == 2 && FindOp(arg.functor(), true) != nullptr &&
                               FindOp(arg.functor(), true)->priority > ap) ||
                              (arg.arity() == 1 && FindOp(arg.functor(), false) != nullptr));
    Write(arg, arg_is_op && arg.arity() == 2 ? 0 : ap, a);
    if (arg.is_number() || arg_is_op || IsAlphaName(op.name) ||
        (!a.empty() && (IsSymbolChar(a[0]) || a[0] == '('))) {
      out += ' ';
    }
    out += a;
    if (paren) out += ')';
  }

  bool spaced_;
};

}  // namespace

Value Value::Atom(std::string name) {
  Value v;
  v.kind_ = Kind::kAtom;
  v.text_ = std::move(name);
  return v;
}

Value Value::Integer(int64_t i) {
  Value v;
  v.kind_ = Kind::kInteger;
  v.int_ = i;
  v.text_ = std::to_string(i);
  return v;
}

std::optional<Value> Value::BigInteger(std::string_view decimal) {
  size_t start = (!decimal.empty() && decimal[0] == '-') ? 1 : 0;
  if (decimal.size() <= start) return std::nullopt;
  for (size_t i = start; i < decimal.size(); ++i) {
    if (decimal[i] < '0' || decimal[i] > '9') return std::nullopt;
  }
  // Normalise leading zeros ("007" -> 7, "-0" -> 0).
  size_t first = start;
  while (first + 1 < decimal.size() && decimal[first] == '0') ++first;
  std::string digits(decimal.substr(first));
  bool negative = start == 1 && digits != "0";
  Value v;
  v.kind_ = Kind::kInteger;
  v.text_ = (negative ? "-" : "") + digits;
  errno = 0;
  char* end = nullptr;
  long long parsed = std::strtoll(v.text_.c_str(), &end, 10);
  v.fits_ = errno != ERANGE && end != nullptr && *end == '\0';
  v.int_ = v.fits_ ? static_cast<int64_t>(parsed) : 0;
  return v;
}

Value Value::Float(double d) {
  Value v;
  v.kind_ = Kind::kFloat;
  v.float_ = d;
  v.text_.clear();
  return v;
}

Value Value::String(std::string text) {
  Value v;
  v.kind_ = Kind::kString;
  v.text_ = std::move(text);
  return v;
}

Value Value::Compound(std::string functor, std::vector<Value> args) {
  Value v;
  v.kind_ = Kind::kCompound;
  v.text_ = std::move(functor);
  v.args_ = std::move(args);
  return v;
}

Value Value::List(std::vector<Value> items) {
  Value v;
  v.kind_ = Kind::kList;
  v.text_ = "[]";
  v.args_ = std::move(items);
  return v;
}

Value Value::Variable(std::string name) {
  Value v;
  v.kind_ = Kind::kVariable;
  v.text_ = std::move(name);
  return v;
}

double Value::number() const {
  if (kind_ == Kind::kFloat) return float_;
  if (kind_ == Kind::kInteger)
    return fits_ ? static_cast<double>(int_) : std::strtod(text_.c_str(), nullptr);
  return std::nan("");
}

std::string Value::ToString() const {
  std::string out;
  Writer(false).Write(*this, 1200, out);
  return out;
}

std::string Value::ToToplevelString(int max_priority) const {
  std::string out;
  Writer(true).Write(*this, max_priority, out);
  return out;
}

bool operator==(const Value& a, const Value& b) {
  if (a.kind_ != b.kind_) return false;
  if (a.kind_ == Value::Kind::kFloat) {
    return a.float_ == b.float_ || (std::isnan(a.float_) && std::isnan(b.float_));
  }
  return a.text_ == b.text_ && a.args_ == b.args_;
}

bool operator<(const Value& a, const Value& b) {
  if (a.kind_ != b.kind_) return a.kind_ < b.kind_;
  if (a.kind_ == Value::Kind::kFloat) return a.float_ < b.float_;
  return std::tie(a.text_, a.args_) < std::tie(b.text_, b.args_);
}

const Value* Bindings::Find(std::string_view name) const {
  for (const auto& [n, v] : entries_) {
    if (n == name) return &v;
  }
  return nullptr;
}

const Value& Bindings::at(std::string_view name) const {
  const Value* v = Find(name);
  if (v == nullptr) throw std::out_of_range("no binding for variable " + std::string(name));
  return *v;
}

void Bindings::Set(std::string name, Value value) {
  for (auto& [n, v] : entries_) {
    if (n == name) {
      v = std::move(value);
      return;
    }
  }
  entries_.emplace_back(std::move(name), std::move(value));
}

std::string QuoteAtom(std::string_view name) {
  if (!NeedsQuotes(name)) return std::string(name);
  std::string out;
  AppendEscaped(out, name, '\'');
  return out;
}

std::string QuoteString(std::string_view text) {
  std::string out;
  AppendEscaped(out, text, '"');
  return out;
}

}  // namespace scenekb::client
