#include "prolog_util.h"

#include <memory>

#include "scenekb/prolog/runtime.h"

namespace scenekb::prolog {

EnsureEngine::EnsureEngine() {
  if (!Runtime::IsInitialized()) {
    status_ = Status::Internal("Prolog runtime not initialised");
    return;
  }
  if (PL_thread_self() > 0) return;
  thread_local std::unique_ptr<ThreadEngine> engine;
  engine = std::make_unique<ThreadEngine>();
  status_ = engine->status();
}

std::string ExceptionString(term_t ex) {
  fid_t fid = PL_open_foreign_frame();
  std::string out;
  term_t args = PL_new_term_refs(2);
  if (!PL_put_term(args, ex)) {
    PL_discard_foreign_frame(fid);
    return "unprintable Prolog exception";
  }
  predicate_t pred = PL_predicate("$kb_error_string", 2, "scene");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, pred, args);
  char* s = nullptr;
  size_t len = 0;
  if (PL_next_solution(q) &&
      PL_get_nchars(args + 1, &len, &s, CVT_STRING | CVT_ATOM | BUF_STACK | REP_UTF8)) {
    out.assign(s, len);
  }
  PL_cut_query(q);
  if (out.empty() &&
      PL_get_nchars(ex, &len, &s, CVT_WRITEQ | BUF_STACK | REP_UTF8)) {
    out.assign(s, len);
  }
  PL_discard_foreign_frame(fid);
  if (out.empty()) out = "unprintable Prolog exception";
  return out;
}

Status CallPrologGoal(const char* module, const char* name) {
  fid_t fid = PL_open_foreign_frame();
  predicate_t pred = PL_predicate(name, 0, module);
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, pred, 0);
  Status st;
  if (!PL_next_solution(q)) {
    term_t ex = PL_exception(q);
    st = Status::Internal(std::string(module) + ":" + name + " " +
                          (ex ? "raised " + ExceptionString(ex) : std::string("failed")));
  }
  PL_cut_query(q);
  PL_discard_foreign_frame(fid);
  return st;
}

}  // namespace scenekb::prolog
