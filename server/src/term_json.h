// Encoding of Prolog terms as MQI's JSON (library(term_to_json) + json_write,
// as used by library(mqi)), done in C++ by walking the term with the C API.
// Mapping: atom/string -> JSON string; integer within 32 bits -> number,
// other integers -> string; float -> number; proper list -> array;
// json(Key=Value list) and dicts -> object; '$VAR'(N) -> "A", "B1"...;
// '$VAR'('_') -> "_"; unbound variable -> "_"; other compounds ->
// {"functor": Name, "args": [...]}.
//
// Callers number the variables first (numbervars/4 with singletons(true)),
// as library(mqi) does. Must run in a thread with a Prolog engine.
#pragma once

#include <SWI-Prolog.h>

#include <cstddef>
#include <string>

namespace scenekb::server {

enum class JsonError {
  kNone,
  kTypeError,    // a blob (stream, clause ref...) that JSON cannot hold
  kDomainError,  // json(...) with an element that is not Key=Value
  kTooLarge,     // output would exceed the size limit
  kTooDeep,      // nesting beyond the depth limit (e.g. cyclic terms)
};

// Appends the JSON text of `t` to `out`. On failure returns the error and
// leaves `out` in an unspecified state.
JsonError TermToJson(term_t t, std::string* out, size_t max_bytes);

// Forgets (and unregisters) the calling thread's cached atom texts; call
// before the thread's engine goes away.
void ReleaseJsonAtomCache();

// Appends `s` as a JSON string literal (quotes and escapes added).
void AppendJsonString(std::string* out, const char* s, size_t len);

}  // namespace scenekb::server
