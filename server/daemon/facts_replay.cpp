#include "facts_replay.h"

#include <SWI-Prolog.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <cstring>

#include "scenekb/prolog/runtime.h"
#include "scenekb/server/prolog_text.h"

namespace scenekb::daemon {

namespace {

const char kReader[] = R"PL(
:- module(scenekbd_facts, []).
%  '$read_facts'(+File, -Terms): Terms = [t(Line, Term), ...]; a syntax
%  error is rethrown as error(facts_syntax(Message), Line).
'$read_facts'(File, Terms) :-
    setup_call_cleanup(open(File, read, In, [encoding(utf8)]),
                       read_terms(In, Terms),
                       close(In)).
read_terms(In, Terms) :-
    catch(read_term(In, T, [term_position(P), syntax_errors(error)]),
          error(syntax_error(Msg), Ctx), true),
    (   nonvar(Msg)
    ->  ( Ctx = stream(_, Line, _, _) -> true ; Ctx = file(_, Line, _, _) -> true ; Line = 0 ),
        format(atom(Text), '~w', [Msg]),
        throw(error(facts_syntax(Text), Line))
    ;   T == end_of_file
    ->  Terms = []
    ;   stream_position_data(line_count, P, Line),
        Terms = [t(Line, T)|Rest],
        read_terms(In, Rest)
    ).
)PL";

std::string TermText(term_t t) {
  char* s = nullptr;
  if (PL_get_chars(t, &s, CVT_WRITEQ | CVT_ALL | BUF_STACK | REP_UTF8)) return s;
  return "?";
}

Status ToFact(term_t t, perception::Fact* fact) {
  atom_t name;
  size_t arity;
  if (!PL_get_name_arity(t, &name, &arity) || PL_is_variable(t)) {
    return Status::InvalidArgument("not a fact: " + TermText(t));
  }
  fact->name = PL_atom_chars(name);
  fact->args.clear();
  term_t a = PL_new_term_ref();
  for (size_t i = 1; i <= arity; ++i) {
    (void)!PL_get_arg(i, t, a);
    int64_t iv;
    double dv;
    char* s = nullptr;
    size_t len = 0;
    if (PL_is_integer(a) && PL_get_int64(a, &iv)) {
      fact->args.emplace_back(iv);
    } else if (PL_is_float(a) && PL_get_float(a, &dv)) {
      if (!std::isfinite(dv)) return Status::InvalidArgument("non-finite number in " + TermText(t));
      fact->args.emplace_back(dv);
    } else if (PL_is_atom(a) && PL_get_nchars(a, &len, &s, CVT_ATOM | BUF_STACK | REP_UTF8)) {
      fact->args.emplace_back(perception::Atom{std::string(s, len)});
    } else {
      return Status::InvalidArgument("fact arguments must be atoms or numbers: " + TermText(t));
    }
  }
  return Status::Ok();
}

}  // namespace

Result<std::vector<FactsStep>> ReadFactsFile(const std::string& path) {
  static Status loaded = server::LoadPrologText("scenekbd_facts", kReader);
  if (!loaded.ok()) return loaded;
  fid_t fid = PL_open_foreign_frame();
  term_t av = PL_new_term_refs(2);
  PL_put_atom_chars(av, path.c_str());
  predicate_t read = PL_predicate("$read_facts", 2, "scenekbd_facts");
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, read, av);
  Status st;
  if (!PL_next_solution(q)) {
    term_t ex = PL_exception(q);
    term_t formal = PL_new_term_ref();
    term_t ctx = PL_new_term_ref();
    term_t text = PL_new_term_ref();
    int line = 0;
    if (ex && PL_is_functor(ex, PL_new_functor(PL_new_atom("error"), 2)) &&
        PL_get_arg(1, ex, formal) && PL_get_arg(2, ex, ctx) &&
        PL_is_functor(formal, PL_new_functor(PL_new_atom("facts_syntax"), 1)) &&
        PL_get_arg(1, formal, text) && PL_get_integer(ctx, &line)) {
      st = Status::InvalidArgument(path + ":" + std::to_string(line) +
                                   ": syntax error: " + TermText(text));
    } else {
      st = Status::InvalidArgument("cannot read facts file " + path + ": " +
                                   (ex ? TermText(ex) : std::string("failed")));
    }
    PL_cut_query(q);
    PL_discard_foreign_frame(fid);
    return st;
  }
  std::vector<FactsStep> steps;
  term_t list = PL_copy_term_ref(av + 1);
  term_t item = PL_new_term_ref();
  term_t line_t = PL_new_term_ref();
  term_t term = PL_new_term_ref();
  term_t stamp = PL_new_term_ref();
  term_t facts = PL_new_term_ref();
  term_t fact = PL_new_term_ref();
  functor_t f_step = PL_new_functor(PL_new_atom("step"), 2);
  while (st.ok() && PL_get_list(list, item, list)) {
    int line = 0;
    (void)!PL_get_arg(1, item, line_t);
    (void)!PL_get_arg(2, item, term);
    (void)!PL_get_integer(line_t, &line);
    std::string where = path + ":" + std::to_string(line) + ": ";
    FactsStep step;
    step.line = line;
    if (!PL_is_functor(term, f_step)) {
      st = Status::InvalidArgument(where + "expected step(Stamp, [Fact, ...]), got " +
                                   TermText(term));
      break;
    }
    (void)!PL_get_arg(1, term, stamp);
    (void)!PL_get_arg(2, term, facts);
    if (!PL_get_float(stamp, &step.stamp_s) || !std::isfinite(step.stamp_s)) {
      st = Status::InvalidArgument(where + "the stamp must be a number of seconds, got " +
                                   TermText(stamp));
      break;
    }
    term_t tail = PL_copy_term_ref(facts);
    while (PL_get_list(tail, fact, tail)) {
      perception::Fact f;
      if (Status fs = ToFact(fact, &f); !fs.ok()) {
        st = Status::InvalidArgument(where + fs.message());
        break;
      }
      step.facts.Add(std::move(f));
    }
    if (st.ok() && !PL_get_nil(tail)) {
      st = Status::InvalidArgument(where + "the facts must be a proper list");
    }
    if (st.ok()) steps.push_back(std::move(step));
  }
  PL_cut_query(q);
  PL_discard_foreign_frame(fid);
  if (!st.ok()) return st;
  return steps;
}

Status FactsReplay::Start(prolog::KnowledgeBase* kb, const std::atomic<bool>* stop) {
  thread_ = std::thread([this, kb, stop] {
    prolog::ThreadEngine engine;
    if (!engine.ok()) {
      spdlog::error("facts replay: {}", engine.status().ToString());
      return;
    }
    {
      // Clients may list threads (thread_property/2): give this one a name.
      fid_t fid = PL_open_foreign_frame();
      term_t a = PL_new_term_ref();
      PL_put_atom_chars(a, "scenekb_facts_replay");
      PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG,
                        PL_predicate("thread_alias", 1, "system"), a);
      PL_discard_foreign_frame(fid);
    }
    auto t0 = std::chrono::steady_clock::now();
    int64_t first = kb->now() + 1;
    size_t committed = 0;
    for (size_t i = 0; i < steps_.size() && !stop->load(); ++i) {
      if (rate_hz_ > 0) {
        auto due = t0 + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(static_cast<double>(i) / rate_hz_));
        while (!stop->load() && std::chrono::steady_clock::now() < due) {
          auto left = due - std::chrono::steady_clock::now();
          std::this_thread::sleep_for(std::min<std::chrono::steady_clock::duration>(
              left, std::chrono::milliseconds(50)));
        }
        if (stop->load()) break;
      }
      const FactsStep& s = steps_[i];
      auto diff = kb->Commit(first + static_cast<int64_t>(i), s.stamp_s, s.facts);
      if (!diff.ok()) {
        spdlog::error("{}:{}: step rejected: {}", path_, s.line, diff.status().ToString());
        continue;
      }
      ++committed;
    }
    spdlog::info("facts replay of {}: {} of {} steps committed", path_, committed,
                 steps_.size());
  });
  return Status::Ok();
}

}  // namespace scenekb::daemon
