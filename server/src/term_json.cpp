#include "term_json.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <unordered_map>
#include <utility>
#include <vector>

namespace scenekb::server {

namespace {

constexpr int kMaxDepth = 10000;

// Atoms the encoder tests for, created once (in an engine thread).
struct Atoms {
  atom_t var = PL_new_atom("$VAR");
  atom_t json = PL_new_atom("json");
  atom_t at = PL_new_atom("@");
  atom_t dict = PL_new_atom("dict");
  atom_t null = PL_new_atom("null");
  atom_t true_ = PL_new_atom("true");
  atom_t false_ = PL_new_atom("false");
};
const Atoms& A() {
  static const Atoms atoms;
  return atoms;
}

// Per thread: the JSON text of atoms encoded recently (the same object
// names recur in every answer). Each cached atom is registered so it cannot
// be garbage-collected (and its handle reused) while cached.
struct AtomTextCache {
  static constexpr size_t kMax = 16384;
  std::unordered_map<atom_t, std::string> text;
  void Clear() {
    for (auto& [a, t] : text) PL_unregister_atom(a);
    text.clear();
  }
};
thread_local AtomTextCache t_atom_text;

class Encoder {
 public:
  Encoder(std::string* out, size_t max_bytes) : out_(out), max_bytes_(max_bytes) {}

  JsonError Encode(term_t t, int depth) {
    if (depth > kMaxDepth) return JsonError::kTooDeep;
    if (out_->size() > max_bytes_) return JsonError::kTooLarge;
    switch (PL_term_type(t)) {
      case PL_VARIABLE:
        out_->append("\"_\"");
        return JsonError::kNone;
      case PL_ATOM:
        return EncodeAtom(t);
      case PL_NIL:
        out_->append("[]");
        return JsonError::kNone;
      case PL_STRING:
        return EncodeText(t, CVT_STRING);
      case PL_INTEGER:
        return EncodeInteger(t);
      case PL_RATIONAL:
        return EncodeText(t, CVT_RATIONAL);
      case PL_FLOAT:
        return EncodeFloat(t);
      case PL_LIST_PAIR:
        return EncodeList(t, depth);
      case PL_DICT:
        return EncodeDict(t, depth);
      case PL_TERM: {
        atom_t name;
        size_t arity;
        if (PL_get_name_arity_sz(t, &name, &arity) && name == A().dict && PL_is_dict(t)) {
          return EncodeDict(t, depth);
        }
        return EncodeCompound(t, depth);
      }
      default:
        return JsonError::kTypeError;  // blobs
    }
  }

 private:
  JsonError EncodeAtom(term_t t) {
    atom_t a;
    if (!PL_get_atom(t, &a)) return JsonError::kTypeError;
    return AppendAtom(a);
  }

  // The JSON string of text atom `a` (a blob such as a stream is a type
  // error, as in json_write/2).
  JsonError AppendAtom(atom_t a) {
    auto& cache = t_atom_text;
    if (auto it = cache.text.find(a); it != cache.text.end()) {
      out_->append(it->second);
      return JsonError::kNone;
    }
    PL_blob_t* type = nullptr;
    size_t blob_len = 0;
    if (!PL_blob_data(a, &blob_len, &type) || !type || !(type->flags & PL_BLOB_TEXT)) {
      return JsonError::kTypeError;
    }
    term_t t = PL_new_term_ref();
    PL_put_atom(t, a);
    char* s = nullptr;
    size_t len = 0;
    if (!PL_get_nchars(t, &len, &s, CVT_ATOM | CVT_EXCEPTION | BUF_STACK | REP_UTF8)) {
      PL_clear_exception();
      return JsonError::kTypeError;
    }
    std::string json;
    AppendJsonString(&json, s, len);
    out_->append(json);
    if (cache.text.size() >= AtomTextCache::kMax) cache.Clear();
    PL_register_atom(a);
    cache.text.emplace(a, std::move(json));
    return JsonError::kNone;
  }

  JsonError EncodeText(term_t t, int cvt) {
    char* s = nullptr;
    size_t len = 0;
    if (!PL_get_nchars(t, &len, &s, cvt | CVT_EXCEPTION | BUF_STACK | REP_UTF8)) {
      PL_clear_exception();
      return JsonError::kTypeError;
    }
    AppendJsonString(out_, s, len);
    return JsonError::kNone;
  }

  JsonError EncodeInteger(term_t t) {
    int64_t v;
    if (PL_get_int64(t, &v)) {
      if (v >= -(int64_t{1} << 31) && v < (int64_t{1} << 31)) {
        char buf[24];
        auto [p, ec] = std::to_chars(buf, buf + sizeof buf, v);
        out_->append(buf, p);
        return JsonError::kNone;
      }
    }
    // library(term_to_json) writes integers outside 32 bits as strings.
    return EncodeText(t, CVT_INTEGER);
  }

  JsonError EncodeFloat(term_t t) {
    double d;
    if (!PL_get_float(t, &d)) return JsonError::kTypeError;
    if (std::isnan(d)) {
      out_->append("NaN");
      return JsonError::kNone;
    }
    if (std::isinf(d)) {
      out_->append(d > 0 ? "Infinity" : "-Infinity");
      return JsonError::kNone;
    }
    // As json_write/2 (stock MQI): Prolog's own float syntax (shortest text
    // that reads back, "1.0", "10000000000.0", "1.0e-10").
    char* s = nullptr;
    size_t len = 0;
    if (!PL_get_nchars(t, &len, &s, CVT_FLOAT | BUF_STACK | REP_UTF8)) {
      char buf[40];
      auto [p, ec] = std::to_chars(buf, buf + sizeof buf, d);
      out_->append(buf, p);
      return JsonError::kNone;
    }
    out_->append(s, len);
    return JsonError::kNone;
  }

  JsonError EncodeList(term_t t, int depth) {
    // Only proper lists are arrays; partial lists are compounds '[|]'(H,T)
    // (PL_skip_list also stops on cyclic lists).
    size_t n = 0;
    if (PL_skip_list(t, 0, &n) != PL_LIST) return EncodeCompound(t, depth);
    term_t head = PL_new_term_ref();
    term_t tail = PL_copy_term_ref(t);
    out_->push_back('[');
    bool first = true;
    while (PL_get_list(tail, head, tail)) {
      if (!first) out_->push_back(',');
      first = false;
      if (auto e = Encode(head, depth + 1); e != JsonError::kNone) return e;
      if (out_->size() > max_bytes_) return JsonError::kTooLarge;
    }
    out_->push_back(']');
    return JsonError::kNone;
  }

  JsonError EncodeDict(term_t t, int depth) {
    // dict_pairs(+Dict, -Tag, -Pairs): keys in standard order, as term_to_json.
    static predicate_t dict_pairs = PL_predicate("dict_pairs", 3, "system");
    term_t args = PL_new_term_refs(3);
    if (!PL_put_term(args, t) ||
        !PL_call_predicate(nullptr, PL_Q_NODEBUG | PL_Q_CATCH_EXCEPTION, dict_pairs, args)) {
      return JsonError::kTypeError;
    }
    return EncodePairs(args + 2, depth, '-');
  }

  // Pairs is a list of Key-Value (sep '-') or Key=Value (sep '=').
  JsonError EncodePairs(term_t pairs, int depth, char sep) {
    term_t list = PL_copy_term_ref(pairs);
    term_t pair = PL_new_term_ref();
    term_t key = PL_new_term_ref();
    term_t value = PL_new_term_ref();
    out_->push_back('{');
    bool first = true;
    while (PL_get_list(list, pair, list)) {
      atom_t name;
      size_t arity;
      if (!PL_get_name_arity(pair, &name, &arity) || arity != 2 ||
          std::strcmp(PL_atom_chars(name), sep == '-' ? "-" : "=") != 0) {
        return JsonError::kDomainError;
      }
      if (!PL_get_arg(1, pair, key) || !PL_get_arg(2, pair, value)) return JsonError::kDomainError;
      if (!PL_is_atom(key) && !PL_is_integer(key)) return JsonError::kDomainError;
      if (!first) out_->push_back(',');
      first = false;
      char* s = nullptr;
      size_t len = 0;
      if (!PL_get_nchars(key, &len, &s, CVT_ATOM | CVT_INTEGER | BUF_STACK | REP_UTF8)) {
        return JsonError::kDomainError;
      }
      AppendJsonString(out_, s, len);
      out_->push_back(':');
      if (auto e = Encode(value, depth + 1); e != JsonError::kNone) return e;
    }
    if (!PL_get_nil(list)) return JsonError::kDomainError;
    out_->push_back('}');
    return JsonError::kNone;
  }

  JsonError EncodeCompound(term_t t, int depth) {
    atom_t name;
    size_t arity;
    if (!PL_get_compound_name_arity_sz(t, &name, &arity)) return JsonError::kTypeError;
    if (arity == 1 && name == A().var) {
      term_t a = PL_new_term_ref();
      (void)!PL_get_arg(1, t, a);
      int64_t n;
      if (PL_get_int64(a, &n) && n >= 0) {
        std::string v(1, static_cast<char>('A' + n % 26));
        if (n >= 26) v += std::to_string(n / 26);
        AppendJsonString(out_, v.data(), v.size());
        return JsonError::kNone;
      }
      if (PL_is_atom(a) || PL_is_string(a)) return EncodeText(a, CVT_ATOM | CVT_STRING);
    }
    if (arity == 1 && name == A().json) {
      term_t a = PL_new_term_ref();
      (void)!PL_get_arg(1, t, a);
      if (PL_is_list(a) || PL_get_nil(a)) return EncodePairs(a, depth, '=');
      return JsonError::kTypeError;  // must_be(list, Pairs) in term_to_json
    }
    if (arity == 1 && name == A().at) {
      term_t a = PL_new_term_ref();
      (void)!PL_get_arg(1, t, a);
      atom_t sym;
      if (PL_get_atom(a, &sym) && (sym == A().null || sym == A().true_ || sym == A().false_)) {
        return AppendAtom(sym);
      }
    }
    // Keys in standard order, as json_write/2 writes term_to_json's dict.
    out_->append("{\"args\":[");
    term_t a = PL_new_term_ref();
    for (size_t i = 1; i <= arity; ++i) {
      if (i > 1) out_->push_back(',');
      (void)!PL_get_arg_sz(i, t, a);
      if (auto e = Encode(a, depth + 1); e != JsonError::kNone) return e;
    }
    out_->append("],\"functor\":");
    if (auto e = AppendAtom(name); e != JsonError::kNone) return e;
    out_->push_back('}');
    return JsonError::kNone;
  }

  std::string* out_;
  size_t max_bytes_;
};

}  // namespace

void AppendJsonString(std::string* out, const char* s, size_t len) {
  static const char kHex[] = "0123456789abcdef";
  out->push_back('"');
  size_t start = 0;
  for (size_t i = 0; i < len; ++i) {
    unsigned char c = static_cast<unsigned char>(s[i]);
    if (c >= 0x20 && c != '"' && c != '\\') continue;
    out->append(s + start, i - start);
    start = i + 1;
    switch (c) {
      case '"': out->append("\\\""); break;
      case '\\': out->append("\\\\"); break;
      case '\n': out->append("\\n"); break;
      case '\r': out->append("\\r"); break;
      case '\t': out->append("\\t"); break;
      case '\b': out->append("\\b"); break;
      case '\f': out->append("\\f"); break;
      default: {
        char u[7] = {'\\', 'u', '0', '0', kHex[c >> 4], kHex[c & 15], 0};
        out->append(u, 6);
      }
    }
  }
  out->append(s + start, len - start);
  out->push_back('"');
}

void ReleaseJsonAtomCache() { t_atom_text.Clear(); }

JsonError TermToJson(term_t t, std::string* out, size_t max_bytes) {
  fid_t fid = PL_open_foreign_frame();
  Encoder enc(out, max_bytes);
  JsonError e = enc.Encode(t, 0);
  if (e == JsonError::kNone && out->size() > max_bytes) e = JsonError::kTooLarge;
  PL_close_foreign_frame(fid);
  return e;
}

}  // namespace scenekb::server
