#include "scenekb/server/prolog_text.h"

#include <SWI-Prolog.h>
#include <SWI-Stream.h>

namespace scenekb::server {

Status LoadPrologText(const std::string& name, const std::string& text) {
  fid_t fid = PL_open_foreign_frame();
  Status result;
  IOSTREAM* in = Sopen_string(nullptr, const_cast<char*>(text.data()), text.size(), "r");
  term_t av = PL_new_term_refs(2);
  term_t stream = PL_new_term_ref();
  if (!in || !PL_unify_stream(stream, in)) {
    PL_discard_foreign_frame(fid);
    return Status::Internal("cannot open a string stream for " + name);
  }
  PL_put_atom_chars(av, name.c_str());
  term_t opts = PL_new_term_ref();
  PL_put_nil(opts);
  functor_t f_stream = PL_new_functor(PL_new_atom("stream"), 1);
  functor_t f_silent = PL_new_functor(PL_new_atom("silent"), 1);
  term_t o1 = PL_new_term_ref();
  term_t o2 = PL_new_term_ref();
  term_t t_true = PL_new_term_ref();
  PL_put_atom_chars(t_true, "true");
  if (!PL_cons_functor(o1, f_stream, stream) || !PL_cons_functor(o2, f_silent, t_true) ||
      !PL_cons_list(opts, o2, opts) || !PL_cons_list(opts, o1, opts) ||
      !PL_put_term(av + 1, opts)) {
    PL_discard_foreign_frame(fid);
    return Status::Internal("cannot build load_files/2 options");
  }
  predicate_t load = PL_predicate("load_files", 2, "system");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, load, av);
  if (!PL_next_solution(q)) {
    term_t ex = PL_exception(q);
    char* msg = nullptr;
    if (ex && PL_get_chars(ex, &msg, CVT_WRITEQ | BUF_STACK | REP_UTF8)) {
      result = Status::Internal("loading " + name + ": " + msg);
    } else {
      result = Status::Internal("loading " + name + " failed");
    }
  }
  PL_cut_query(q);
  Sclose(in);
  PL_discard_foreign_frame(fid);
  return result;
}

}  // namespace scenekb::server
