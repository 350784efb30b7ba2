#include "facts_reader.h"

#include <SWI-Prolog.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "scenekb/server/prolog_text.h"

namespace scenekb::daemon {

namespace {

const char kReader[] = R"PL(
:- module(scenekbd_facts, []).
%  '$facts_open'(+File, -Stream) / '$facts_open_text'(+Name, +Text, -Stream)
%  '$facts_next'(+Stream, -Line, -Term): Term is end_of_file at the end; a
%  syntax error is rethrown as error(facts_syntax(Message), Line), a term
%  too deep to read (resource_error(c_stack)) as
%  error(facts_resource(Message), Line).
'$facts_open'(File, In) :-
    open(File, read, In, [encoding(utf8)]).
'$facts_open_text'(Name, Text, In) :-
    open_string(Text, In),
    set_stream(In, file_name(Name)).
'$facts_next'(In, Line, T) :-
    stream_property(In, position(P0)),
    stream_position_data(line_count, P0, Line0),
    catch(read_term(In, T, [term_position(P), syntax_errors(error)]),
          E, true),
    (   var(E)
    ->  (   T == end_of_file
        ->  Line = Line0
        ;   stream_position_data(line_count, P, Line)
        )
    ;   E = error(syntax_error(Msg), Ctx)
    ->  ( Ctx = stream(_, Line, _, _) -> true ; Ctx = file(_, Line, _, _) -> true ; Line = Line0 ),
        format(atom(Text), '~w', [Msg]),
        throw(error(facts_syntax(Text), Line))
    ;   E = error(resource_error(R), _)
    ->  format(atom(Text), 'a term too large or too deeply nested to read (~w)', [R]),
        throw(error(facts_resource(Text), Line0))
    ;   throw(E)
    ).
%  '$facts_text'(+Term, -Text): Term written for an error message, at
%  most a few levels deep and a few hundred characters long.
'$facts_text'(T, Text) :-
    format(string(S0), '~W', [T, [quoted(true), max_depth(6), portray(false)]]),
    (   string_length(S0, L), L > 200
    ->  sub_string(S0, 0, 200, _, S1), string_concat(S1, "...", Text)
    ;   Text = S0
    ).
'$facts_message'(E, Text) :-
    catch(message_to_codes(E, Text), _, '$facts_text'(E, Text)).
message_to_codes(E, Text) :-
    '$messages':translate_message(E, Lines, []),
    with_output_to(string(S0), print_message_lines(current_output, '', Lines)),
    split_string(S0, "", "\n ", [Text]).
)PL";

Status EnsureReader() {
  static Status loaded = server::LoadPrologText("scenekbd_facts", kReader);
  return loaded;
}

// Calls scenekbd_facts:Name(In, -Text) and returns Text, or `fallback`.
std::string CallForText(const char* name, term_t in, const char* fallback) {
  predicate_t pred = PL_predicate(name, 2, "scenekbd_facts");
  fid_t fid = PL_open_foreign_frame();
  term_t av = PL_new_term_refs(2);
  std::string out = fallback;
  char* s = nullptr;
  size_t len = 0;
  if (PL_put_term(av, in) &&
      PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, pred, av) &&
      PL_get_nchars(av + 1, &len, &s, CVT_STRING | BUF_DISCARDABLE | REP_UTF8)) {
    out.assign(s, len);
  }
  PL_discard_foreign_frame(fid);
  return out;
}

// Term text for error messages: bounded in depth and length (a fact
// nested 100,000 deep must not be written out whole).
std::string TermText(term_t t) { return CallForText("$facts_text", t, "?"); }

std::string MessageText(term_t ex) { return CallForText("$facts_message", ex, "failed"); }

Status ToFact(term_t t, perception::Fact* fact) {
  atom_t name;
  size_t arity;
  if (PL_is_variable(t) || !PL_get_name_arity(t, &name, &arity)) {
    return Status::InvalidArgument("not a fact: " + TermText(t));
  }
  size_t len = 0;
  if (const char* n = PL_atom_nchars(name, &len)) {
    fact->name.assign(n, len);
  } else {
    char* s = nullptr;
    term_t nt = PL_new_term_ref();
    PL_put_atom(nt, name);
    if (!PL_get_nchars(nt, &len, &s, CVT_ATOM | BUF_DISCARDABLE | REP_UTF8)) {
      return Status::InvalidArgument("not a fact: " + TermText(t));
    }
    fact->name.assign(s, len);
  }
  fact->args.clear();
  term_t a = PL_new_term_ref();
  for (size_t i = 1; i <= arity; ++i) {
    (void)!PL_get_arg(i, t, a);
    int64_t iv;
    double dv;
    char* s = nullptr;
    if (PL_is_integer(a) && PL_get_int64(a, &iv)) {
      fact->args.emplace_back(iv);
    } else if (PL_is_float(a) && PL_get_float(a, &dv)) {
      if (!std::isfinite(dv)) return Status::InvalidArgument("non-finite number in " + TermText(t));
      fact->args.emplace_back(dv);
    } else if (PL_is_atom(a) && PL_get_nchars(a, &len, &s, CVT_ATOM | BUF_DISCARDABLE | REP_UTF8)) {
      fact->args.emplace_back(perception::Atom{std::string(s, len)});
    } else {
      return Status::InvalidArgument("fact arguments must be atoms or numbers: " + TermText(t));
    }
  }
  return Status::Ok();
}

std::string FormatStamp(double s) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.17g", s);
  return buf;
}

// Opens with '$facts_open'(Arg1, Stream) or '$facts_open_text'(Name, Text, Stream).
Result<atom_t> OpenStream(const std::string& name, const std::string* text) {
  if (Status st = EnsureReader(); !st.ok()) return st;
  fid_t fid = PL_open_foreign_frame();
  term_t av = PL_new_term_refs(3);
  bool ok = PL_put_atom_chars(av, name.c_str());
  predicate_t open;
  term_t out;
  if (text) {
    ok = ok && PL_put_chars(av + 1, PL_STRING | REP_UTF8, text->size(), text->data());
    open = PL_predicate("$facts_open_text", 3, "scenekbd_facts");
    out = av + 2;
  } else {
    open = PL_predicate("$facts_open", 2, "scenekbd_facts");
    out = av + 1;
  }
  Status st;
  atom_t stream = 0;
  if (ok) {
    qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, open, av);
    if (PL_next_solution(q) && PL_get_atom(out, &stream)) {
      PL_register_atom(stream);
    } else {
      term_t ex = PL_exception(q);
      st = Status::NotFound("cannot read facts file " + name + ": " +
                            (ex ? MessageText(ex) : std::string("failed")));
      stream = 0;
    }
    PL_cut_query(q);
  } else {
    st = Status::Internal("cannot open facts file " + name);
  }
  PL_discard_foreign_frame(fid);
  if (!st.ok()) return st;
  return stream;
}

}  // namespace

Result<std::unique_ptr<FactsReader>> FactsReader::Open(const std::string& path) {
  // A plain line, not a Prolog error term, for the usual mistakes.
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return Status::NotFound("cannot read facts file " + path + ": " + std::strerror(errno));
  std::fclose(f);
  auto stream = OpenStream(path, nullptr);
  if (!stream.ok()) return stream.status();
  return std::unique_ptr<FactsReader>(new FactsReader(path, stream.value()));
}

Result<std::unique_ptr<FactsReader>> FactsReader::OpenText(const std::string& name,
                                                           const std::string& text) {
  auto stream = OpenStream(name, &text);
  if (!stream.ok()) return stream.status();
  return std::unique_ptr<FactsReader>(new FactsReader(name, stream.value()));
}

FactsReader::~FactsReader() {
  fid_t fid = PL_open_foreign_frame();
  term_t s = PL_new_term_ref();
  PL_put_atom(s, stream_);
  static predicate_t close = PL_predicate("close", 1, "system");
  PL_call_predicate(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, close, s);
  PL_discard_foreign_frame(fid);
  PL_unregister_atom(stream_);
}

Result<bool> FactsReader::Next(FactsStep* step) {
  static predicate_t next = PL_predicate("$facts_next", 3, "scenekbd_facts");
  static functor_t f_error = PL_new_functor(PL_new_atom("error"), 2);
  static functor_t f_syntax = PL_new_functor(PL_new_atom("facts_syntax"), 1);
  static functor_t f_resource = PL_new_functor(PL_new_atom("facts_resource"), 1);
  static functor_t f_step = PL_new_functor(PL_new_atom("step"), 2);
  // One frame per step: the term read and every string taken from it are
  // released before the next one.
  Status st;
  bool more = false;
  PL_STRINGS_MARK();  // (a block, closed by PL_STRINGS_RELEASE)
  fid_t fid = PL_open_foreign_frame();
  term_t av = PL_new_term_refs(3);
  PL_put_atom(av, stream_);
  qid_t q = PL_open_query(nullptr, PL_Q_CATCH_EXCEPTION | PL_Q_NODEBUG, next, av);
  if (!PL_next_solution(q)) {
    term_t ex = PL_exception(q);
    term_t formal = PL_new_term_ref();
    term_t ctx = PL_new_term_ref();
    term_t text = PL_new_term_ref();
    int line = 0;
    char* s = nullptr;
    size_t len = 0;
    if (ex && PL_is_functor(ex, f_error) && PL_get_arg(1, ex, formal) && PL_get_arg(2, ex, ctx) &&
        (PL_is_functor(formal, f_syntax) || PL_is_functor(formal, f_resource)) &&
        PL_get_arg(1, formal, text) && PL_get_integer(ctx, &line) &&
        PL_get_nchars(text, &len, &s, CVT_ATOM | BUF_DISCARDABLE | REP_UTF8)) {
      st = Status::InvalidArgument(path_ + ":" + std::to_string(line) + ": " +
                                   (PL_is_functor(formal, f_syntax) ? "syntax error: " : "") +
                                   std::string(s, len));
    } else {
      st = Status::InvalidArgument("cannot read facts file " + path_ + ": " +
                                   (ex ? MessageText(ex) : std::string("failed")));
    }
  } else {
    term_t line_t = av + 1;
    term_t term = av + 2;
    int line = 0;
    (void)!PL_get_integer(line_t, &line);
    std::string where = path_ + ":" + std::to_string(line) + ": ";
    atom_t eof;
    if (PL_get_atom(term, &eof) && std::strcmp(PL_atom_chars(eof), "end_of_file") == 0) {
      more = false;
    } else if (!PL_is_functor(term, f_step)) {
      st = Status::InvalidArgument(where + "expected step(Stamp, [Fact, ...]), got " +
                                   TermText(term));
    } else {
      *step = FactsStep{};
      step->line = line;
      term_t stamp = PL_new_term_ref();
      term_t facts = PL_new_term_ref();
      term_t fact = PL_new_term_ref();
      (void)!PL_get_arg(1, term, stamp);
      (void)!PL_get_arg(2, term, facts);
      if (!PL_is_number(stamp) || !PL_get_float(stamp, &step->stamp_s) ||
          !std::isfinite(step->stamp_s)) {
        st = Status::InvalidArgument(where + "the stamp must be a number of seconds, got " +
                                     TermText(stamp));
      } else if (have_prev_ && step->stamp_s < prev_stamp_) {
        st = Status::InvalidArgument(where + "the stamp " + FormatStamp(step->stamp_s) +
                                     " is earlier than the previous step's " +
                                     FormatStamp(prev_stamp_) + " (stamps must not decrease)");
      }
      term_t tail = PL_copy_term_ref(facts);
      while (st.ok() && PL_get_list(tail, fact, tail)) {
        perception::Fact f;
        if (Status fs = ToFact(fact, &f); !fs.ok()) {
          st = Status::InvalidArgument(where + fs.message());
          break;
        }
        step->facts.Add(std::move(f));
      }
      if (st.ok() && !PL_get_nil(tail)) {
        st = Status::InvalidArgument(where + "the facts must be a proper list");
      }
      if (st.ok()) {
        have_prev_ = true;
        prev_stamp_ = step->stamp_s;
        more = true;
      }
    }
  }
  PL_cut_query(q);
  PL_discard_foreign_frame(fid);
  PL_STRINGS_RELEASE();
  if (!st.ok()) return st;
  return more;
}

Result<FactsSummary> CheckFactsFile(const std::string& path) {
  auto reader = FactsReader::Open(path);
  if (!reader.ok()) return reader.status();
  FactsSummary sum;
  FactsStep step;
  for (;;) {
    auto more = reader.value()->Next(&step);
    if (!more.ok()) return more.status();
    if (!more.value()) break;
    if (sum.steps == 0) sum.first_stamp_s = step.stamp_s;
    sum.last_stamp_s = step.stamp_s;
    ++sum.steps;
  }
  return sum;
}

}  // namespace scenekb::daemon
