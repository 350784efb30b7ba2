// MQI framing and JSON answer decoding.
#include "scenekb/client/mqi_codec.h"

#include <fmt/format.h>

#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>

#include "scenekb/client/toplevel.h"

namespace scenekb::client {
namespace {

using nlohmann::json;

constexpr char kSpecialFloatTag[] = "\x01scenekb-float:";

std::string_view TrimGoal(std::string_view goal) {
  auto is_space = [](char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; };
  while (!goal.empty() && is_space(goal.front())) goal.remove_prefix(1);
  while (!goal.empty() && is_space(goal.back())) goal.remove_suffix(1);
  // Drop the goal's own terminating full stop and anything after it (layout,
  // comments), as the toplevel reads a goal.
  if (size_t stop = FullStopPosition(goal); stop != std::string_view::npos)
    goal = goal.substr(0, stop);
  while (!goal.empty() && is_space(goal.back())) goal.remove_suffix(1);
  return goal;
}

std::string FormatTimeout(std::optional<double> t) {
  if (!t.has_value()) return "_";
  if (*t < 0 || !std::isfinite(*t)) return "-1";
  return fmt::format("{}", *t);
}

// SWI-Prolog's json_write emits non-finite floats as bare 1.0Inf, -1.0Inf,
// 1.5NaN, which is not JSON. Rewrite such tokens outside strings into tagged
// strings that Decode() turns back into floats.
std::string QuoteSpecialFloats(std::string_view text) {
  std::string out;
  out.reserve(text.size() + 32);
  bool in_string = false;
  for (size_t i = 0; i < text.size(); ++i) {
    char c = text[i];
    if (in_string) {
      out += c;
      if (c == '\\' && i + 1 < text.size()) {
        out += text[++i];
      } else if (c == '"') {
        in_string = false;
      }
      continue;
    }
    if (c == '"') {
      in_string = true;
      out += c;
      continue;
    }
    if (c == '-' || (c >= '0' && c <= '9')) {
      size_t j = i;
      if (text[j] == '-') ++j;
      while (j < text.size() && ((text[j] >= '0' && text[j] <= '9') || text[j] == '.' ||
                                 text[j] == 'e' || text[j] == 'E' || text[j] == '+')) {
        ++j;
      }
      std::string_view rest = text.substr(j);
      if (rest.substr(0, 3) == "Inf" || rest.substr(0, 3) == "NaN") {
        std::string_view token = text.substr(i, j + 3 - i);
        out += '"';
        out += "\\u0001scenekb-float:";
        out += token;
        out += '"';
        i = j + 2;
        continue;
      }
    }
    out += c;
  }
  return out;
}

bool IsVariableName(const std::string& s) {
  return !s.empty() && (s[0] == '_' || (s[0] >= 'A' && s[0] <= 'Z'));
}

Value Decode(const json& j) {
  switch (j.type()) {
    case json::value_t::string: {
      const std::string& s = j.get_ref<const std::string&>();
      if (s.rfind(kSpecialFloatTag, 0) == 0) {
        std::string token = s.substr(sizeof(kSpecialFloatTag) - 1);
        if (token.find("NaN") != std::string::npos) return Value::Float(std::nan(""));
        double inf = std::numeric_limits<double>::infinity();
        return Value::Float(token[0] == '-' ? -inf : inf);
      }
      if (IsVariableName(s)) return Value::Variable(s);
      // term_to_json sends integers outside 32 bits as digit strings.
      if (auto big = Value::BigInteger(s)) {
        if (!big->fits_int64() || big->integer() < -(int64_t{1} << 31) ||
            big->integer() >= (int64_t{1} << 31)) {
          return *big;
        }
      }
      return Value::Atom(s);
    }
    case json::value_t::number_integer:
      return Value::Integer(j.get<int64_t>());
    case json::value_t::number_unsigned: {
      uint64_t u = j.get<uint64_t>();
      return *Value::BigInteger(std::to_string(u));
    }
    case json::value_t::number_float:
      return Value::Float(j.get<double>());
    case json::value_t::boolean:
      return Value::Atom(j.get<bool>() ? "true" : "false");
    case json::value_t::null:
      return Value::Atom("null");
    case json::value_t::array: {
      std::vector<Value> items;
      items.reserve(j.size());
      for (const auto& e : j) items.push_back(Decode(e));
      return Value::List(std::move(items));
    }
    case json::value_t::object: {
      auto f = j.find("functor");
      auto a = j.find("args");
      if (j.size() == 2 && f != j.end() && a != j.end() && f->is_string() && a->is_array()) {
        std::vector<Value> args;
        args.reserve(a->size());
        for (const auto& e : *a) args.push_back(Decode(e));
        return Value::Compound(f->get<std::string>(), std::move(args));
      }
      // A SWI-Prolog dict: represented like the classic json([Key=Value, ...]).
      std::vector<Value> pairs;
      for (auto it = j.begin(); it != j.end(); ++it) {
        pairs.push_back(Value::Compound("=", {Value::Atom(it.key()), Decode(it.value())}));
      }
      return Value::Compound("json", {Value::List(std::move(pairs))});
    }
    default:
      return Value::Atom("null");
  }
}

Result<json> ParseJson(std::string_view text) {
  json j = json::parse(text.begin(), text.end(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) {
    std::string quoted = QuoteSpecialFloats(text);
    j = json::parse(quoted, nullptr, false);
  }
  if (j.is_discarded()) {
    std::string head(text.substr(0, 120));
    return Status::ProtocolError("reply is not valid JSON: " + head);
  }
  return j;
}

json Encode(const Value& v) {
  switch (v.kind()) {
    case Value::Kind::kAtom:
    case Value::Kind::kString:
    case Value::Kind::kVariable:
      return v.text();
    case Value::Kind::kInteger:
      if (v.fits_int64()) return v.integer();
      return v.text();
    case Value::Kind::kFloat:
      if (!std::isfinite(v.float_value())) return v.ToString();
      return v.float_value();
    case Value::Kind::kList: {
      json a = json::array();
      for (const Value& e : v.args()) a.push_back(Encode(e));
      return a;
    }
    case Value::Kind::kCompound: {
      json a = json::array();
      for (const Value& e : v.args()) a.push_back(Encode(e));
      return json{{"functor", v.functor()}, {"args", std::move(a)}};
    }
  }
  return nullptr;
}

}  // namespace

std::string Value::ToJson() const { return Encode(*this).dump(); }

std::string EncodeFrame(std::string_view body) {
  std::string out = fmt::format("{}.\n", body.size());
  out.append(body.data(), body.size());
  return out;
}

std::string RunCommand(std::string_view goal, std::optional<double> timeout_s) {
  return fmt::format("run((\n{}\n), {}).\n", TrimGoal(goal), FormatTimeout(timeout_s));
}

std::string RunAsyncCommand(std::string_view goal, std::optional<double> timeout_s, bool find_all) {
  return fmt::format("run_async((\n{}\n), {}, {}).\n", TrimGoal(goal), FormatTimeout(timeout_s),
                     find_all ? "true" : "false");
}

std::string AsyncResultCommand(std::optional<double> wait_s) {
  if (!wait_s.has_value() || *wait_s < 0) return "async_result(-1).\n";
  return fmt::format("async_result({}).\n", *wait_s);
}

Result<std::optional<std::string>> FrameDecoder::Next() {
  size_t pos = 0;
  while (pos < buffer_.size() && buffer_[pos] == '.') ++pos;
  if (pos > 0) {
    heartbeats_ += pos;
    buffer_.erase(0, pos);
    pos = 0;
  }
  size_t digits = 0;
  while (digits < buffer_.size() && buffer_[digits] >= '0' && buffer_[digits] <= '9') ++digits;
  if (digits > 15) return Status::ProtocolError("frame header too long");
  if (digits == buffer_.size()) return std::optional<std::string>();  // need more
  if (digits == 0) {
    return Status::ProtocolError(
        fmt::format("expected a frame header (digits), got byte 0x{:02x}",
                    static_cast<unsigned>(static_cast<unsigned char>(buffer_[0]))));
  }
  if (buffer_[digits] != '.') return Status::ProtocolError("frame header does not end in '.'");
  if (digits + 1 == buffer_.size()) return std::optional<std::string>();
  if (buffer_[digits + 1] != '\n')
    return Status::ProtocolError("frame header does not end in '.\\n'");
  size_t length = std::stoull(buffer_.substr(0, digits));
  if (length > max_message_bytes_) {
    return Status::ProtocolError(
        fmt::format("reply of {} bytes exceeds the limit of {} bytes", length, max_message_bytes_));
  }
  size_t header = digits + 2;
  if (buffer_.size() - header < length) return std::optional<std::string>();
  std::string body = buffer_.substr(header, length);
  buffer_.erase(0, header + length);
  return std::optional<std::string>(std::move(body));
}

Result<Value> DecodeTermJson(std::string_view text) {
  auto j = ParseJson(text);
  if (!j.ok()) return j.status();
  return Decode(*j);
}

Result<Reply> DecodeReply(std::string_view text) {
  auto term = DecodeTermJson(text);
  if (!term.ok()) return term.status();
  const Value& t = *term;
  Reply reply;
  if (t.is_atom() && t.text() == "false") {
    reply.kind = Reply::Kind::kFalse;
    return reply;
  }
  if (t.is_compound() && t.functor() == "exception" && t.arity() == 1) {
    reply.kind = Reply::Kind::kException;
    reply.exception = t.arg(0);
    return reply;
  }
  if (t.is_compound() && t.functor() == "true" && t.arity() == 1 && t.arg(0).is_list()) {
    reply.kind = Reply::Kind::kTrue;
    for (const Value& answer : t.arg(0).args()) {
      if (!answer.is_list())
        return Status::ProtocolError("answer is not a list: " + answer.ToString());
      Bindings b;
      for (const Value& binding : answer.args()) {
        if (!binding.is_compound() || binding.functor() != "=" || binding.arity() != 2 ||
            (!binding.arg(0).is_variable() && !binding.arg(0).is_atom())) {
          return Status::ProtocolError("binding is not Name = Value: " + binding.ToString());
        }
        b.Set(binding.arg(0).text(), binding.arg(1));
      }
      reply.solutions.push_back(std::move(b));
    }
    return reply;
  }
  return Status::ProtocolError("not an MQI reply: " + t.ToString().substr(0, 200));
}

Status ExceptionStatus(const Value& e) {
  using Code = Status::Code;
  if (e.is_atom()) {
    const std::string& n = e.text();
    if (n == "time_limit_exceeded") return Status::FromException(Code::kQueryTimeLimit, e);
    if (n == "cancel_goal") return Status::FromException(Code::kCancelled, e);
    if (n == "no_query") return Status::FromException(Code::kNoQuery, e);
    if (n == "result_not_available") return Status::FromException(Code::kResultNotAvailable, e);
    if (n == "password_mismatch") return Status::FromException(Code::kAuthFailed, e);
    if (n == "connection_failed") return Status::FromException(Code::kConnectionClosed, e);
  }
  return Status::FromException(Code::kPrologException, e);
}

}  // namespace scenekb::client
