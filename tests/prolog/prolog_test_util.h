// Helpers for the prolog tests: run a Prolog goal given as text and read
// its answers back as text.
#pragma once

#include <SWI-Prolog.h>

#include <string>
#include <vector>

namespace scenekb::prolog::testing {

// Calls `goal_text` (parsed in module scene) once per solution, for up to
// `max` solutions, and returns the text (writeq) of `template_text`'s
// instance per solution. An exception becomes one element "EXCEPTION: ...".
// The calling thread must have a Prolog engine.
inline std::vector<std::string> Query(const std::string& template_text,
                                      const std::string& goal_text, size_t max = 100000) {
  std::vector<std::string> out;
  fid_t fid = PL_open_foreign_frame();
  term_t args = PL_new_term_refs(3);
  std::string text = "q(" + template_text + ",(" + goal_text + "))";
  PL_put_variable(args + 2);
  term_t t = PL_new_term_ref();
  if (!PL_chars_to_term(text.c_str(), t)) {
    out.push_back("EXCEPTION: syntax error in " + text);
    PL_discard_foreign_frame(fid);
    return out;
  }
  term_t tmpl = PL_new_term_ref();
  term_t goal = PL_new_term_ref();
  if (!PL_get_arg(1, t, tmpl) || !PL_get_arg(2, t, goal)) {
    PL_discard_foreign_frame(fid);
    return out;
  }
  term_t qgoal = PL_new_term_ref();
  term_t mod = PL_new_term_ref();
  if (!PL_put_atom_chars(mod, "scene") ||
      !PL_cons_functor(qgoal, PL_new_functor(PL_new_atom(":"), 2), mod, goal)) {
    PL_discard_foreign_frame(fid);
    return out;
  }
  predicate_t call = PL_predicate("call", 1, "user");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, call, qgoal);
  while (out.size() < max && PL_next_solution(q)) {
    char* s = nullptr;
    if (PL_get_chars(tmpl, &s, CVT_WRITEQ | BUF_STACK | REP_UTF8)) out.emplace_back(s);
  }
  if (term_t ex = PL_exception(q)) {
    char* s = nullptr;
    if (PL_get_chars(ex, &s, CVT_WRITEQ | BUF_STACK | REP_UTF8)) {
      out.push_back(std::string("EXCEPTION: ") + s);
    } else {
      out.push_back("EXCEPTION");
    }
  }
  PL_cut_query(q);
  PL_discard_foreign_frame(fid);
  return out;
}

// True if goal_text has a solution.
inline bool Holds(const std::string& goal_text) {
  auto r = Query("x", goal_text, 1);
  return r.size() == 1 && r[0] == "x";
}

// The single answer of template_text for goal_text, or "" if none.
inline std::string One(const std::string& template_text, const std::string& goal_text) {
  auto r = Query(template_text, goal_text, 1);
  return r.empty() ? "" : r[0];
}

}  // namespace scenekb::prolog::testing
