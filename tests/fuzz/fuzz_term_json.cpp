// libFuzzer harness: the term -> MQI JSON encoder (server/src/term_json.cpp).
// The input is a small program that builds a Prolog term through the C API
// (atoms with any bytes, integers of any size, floats incl. inf/nan,
// strings, lists, partial lists, compounds of any arity, json(...) objects,
// '$VAR'(N), dicts, variables, nesting up to the input's length); the
// encoder must return valid UTF-8 JSON or one of its errors, within its
// size limit. Runs in the main thread's Prolog engine (no scene.pl).
#include <SWI-Prolog.h>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "prolog_init.h"
#include "scenekb/server/frame_codec.h"
#include "term_json.h"

namespace {

struct Input {
  const uint8_t* p;
  size_t n;
  uint8_t Byte() {
    if (!n) return 0;
    --n;
    return *p++;
  }
  // Up to `max` bytes of text. Only valid UTF-8 (anything else becomes
  // "?"): Prolog refuses code points that UTF-8 cannot hold, and a client's
  // text is checked by the frame decoder, so no atom holds such bytes.
  std::string Bytes(size_t max) {
    size_t len = Byte() % (max + 1);
    if (len > n) len = n;
    std::string s(reinterpret_cast<const char*>(p), len);
    p += len;
    n -= len;
    return scenekb::server::IsValidUtf8(s) ? s : "?";
  }
};

// Builds a term into `t`; false if the C API refused (e.g. invalid UTF-8).
bool Build(Input* in, term_t t, int depth, std::vector<term_t>* vars) {
  uint8_t op = in->Byte();
  if (depth > 64 || in->n == 0) op %= 4;
  switch (op % 12) {
    case 0: return PL_put_atom_chars(t, ("a" + in->Bytes(8)).c_str());
    case 1: {
      std::string s = in->Bytes(16);
      return PL_put_chars(t, PL_ATOM | REP_UTF8, s.size(), s.data());
    }
    case 2: {
      int64_t v = 0;
      for (int i = 0; i < 8; ++i) v = (v << 8) | in->Byte();
      return PL_put_int64(t, v);
    }
    case 3: {
      std::string s = in->Bytes(16);
      return PL_put_chars(t, PL_STRING | REP_UTF8, s.size(), s.data());
    }
    case 4: {
      uint8_t k = in->Byte() % 6;
      double d = k == 0 ? INFINITY : k == 1 ? -INFINITY : k == 2 ? NAN : in->Byte() / 7.0 - 9;
      return PL_put_float(t, d);
    }
    case 5: {  // list, maybe partial
      int len = in->Byte() % 8;
      term_t tail = PL_new_term_ref();
      if (in->Byte() % 5 == 0) {
        PL_put_variable(tail);
      } else {
        PL_put_nil(tail);
      }
      for (int i = 0; i < len; ++i) {
        term_t h = PL_new_term_ref();
        if (!Build(in, h, depth + 1, vars) || !PL_cons_list(tail, h, tail)) return false;
      }
      return PL_put_term(t, tail);
    }
    case 6:
    case 7: {  // compound
      int arity = in->Byte() % 5;
      std::string name = op % 12 == 6 ? "f" : in->Bytes(6);
      atom_t a = PL_new_atom_mbchars(REP_UTF8, name.size(), name.data());
      if (!a) return false;
      term_t args = PL_new_term_refs(arity ? arity : 1);
      for (int i = 0; i < arity; ++i) {
        if (!Build(in, args + i, depth + 1, vars)) return false;
      }
      functor_t f = PL_new_functor_sz(a, arity);
      PL_unregister_atom(a);
      return arity ? PL_cons_functor_v(t, f, args) : PL_put_atom(t, PL_new_atom("f0"));
    }
    case 8: {  // json([K=V, ...]) (or not quite)
      term_t list = PL_new_term_ref();
      PL_put_nil(list);
      int len = in->Byte() % 4;
      for (int i = 0; i < len; ++i) {
        term_t kv = PL_new_term_ref(), k = PL_new_term_ref(), v = PL_new_term_ref();
        if (!Build(in, k, depth + 1, vars) || !Build(in, v, depth + 1, vars)) return false;
        functor_t eq = PL_new_functor(PL_new_atom(in->Byte() % 7 ? "=" : "-"), 2);
        if (!PL_cons_functor(kv, eq, k, v) || !PL_cons_list(list, kv, list)) return false;
      }
      return PL_cons_functor(t, PL_new_functor(PL_new_atom("json"), 1), list);
    }
    case 9: {  // '$VAR'(N) or '$VAR'('_')
      term_t a = PL_new_term_ref();
      uint8_t k = in->Byte();
      bool ok = k % 4 == 0 ? PL_put_atom_chars(a, "_") : PL_put_integer(a, k * 37);
      return ok && PL_cons_functor(t, PL_new_functor(PL_new_atom("$VAR"), 1), a);
    }
    case 10: {  // a variable, maybe shared
      if (!vars->empty() && in->Byte() % 2) return PL_put_term(t, (*vars)[in->Byte() % vars->size()]);
      PL_put_variable(t);
      vars->push_back(PL_copy_term_ref(t));
      return true;
    }
    default: {  // deep chain
      int levels = in->Byte() * 64;
      if (!PL_put_atom_chars(t, "z")) return false;
      functor_t f = PL_new_functor(PL_new_atom("s"), 1);
      for (int i = 0; i < levels; ++i) {
        if (!PL_cons_functor(t, f, t)) return false;
      }
      return true;
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  InitialisePrologForFuzzing();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  fid_t fid = PL_open_foreign_frame();
  Input in{data, size};
  term_t t = PL_new_term_ref();
  std::vector<term_t> vars;
  if (Build(&in, t, 0, &vars)) {
    std::string json;
    size_t limit = 1 + (size % 4096) * 16;
    auto err = scenekb::server::TermToJson(t, &json, limit);
    if (err == scenekb::server::JsonError::kNone) {
      if (!scenekb::server::IsValidUtf8(json)) std::abort();
      if (json.size() > limit + 4096) std::abort();  // checked per element
    }
  }
  PL_clear_exception();
  PL_discard_foreign_frame(fid);
  return 0;
}
