// Prolog side of the server (module scenekb_mqi), embedded in the binary.
// Mirrors library(mqi)'s goal_thread/1 and reply_error/2 so answers have
// MQI's exact shapes; C++ does framing, timing and the JSON text.
R"PL(
:- module(scenekb_mqi, []).
:- use_module(library(sandbox)).
:- use_module(library(occurs)).
:- use_module(library(lists)).

%  '$scenekb_job'(+Text, +Kind, +Role, +PolicyOk, +DefaultTimeout)
%  PolicyOk: true (this text passed the policy before and goal expansion
%  leaves it unchanged), expand (passed, but must be expanded) or false.
%  Parses one MQI command (as library(mqi) does) and runs it. Never fails;
%  everything the client must see goes through '$scenekb_emit'/2 & co.
'$scenekb_job'(Text, Kind, Role, PolicyOk, DefaultTimeout) :-
    (   catch(read_term_from_atom(Text, Cmd,
                                  [variable_names(Bindings), module(user)]),
              E, true)
    ->  (   var(E)
        ->  dispatch(Kind, Cmd, Bindings, Role, PolicyOk, DefaultTimeout)
        ;   parse_error(Kind, E)
        )
    ;   parse_error(Kind, error(couldNotParseCommand, _))
    ).

parse_error(run_async, E) :- !, error_reply(E, R), '$scenekb_ack_error'(R).
parse_error(_, E) :- reply_error(E).

dispatch(run, Cmd, B, Role, Ok, D) :-
    Cmd = run(Goal, Timeout), !,
    run_command(Goal, Timeout, B, true, Role, Ok, D).
dispatch(run_async, Cmd, B, Role, Ok, D) :-
    Cmd = run_async(Goal, Timeout, FindAll0), !,
    '$scenekb_ack',
    (   FindAll0 == true -> FindAll = true ; FindAll = false ),
    run_command(Goal, Timeout, B, FindAll, Role, Ok, D).
dispatch(_, Cmd, _, _, _, _) :-
    control_command(Cmd), !,
    '$scenekb_control'(Cmd).
dispatch(Kind, _, _, _, _, _) :-
    parse_error(Kind, unknownCommand).

control_command(close).
control_command(quit).
control_command(cancel_async).
control_command(async_result(T)) :- ( var(T) ; number(T) ), !.

run_command(Goal, Timeout, Bindings, FindAll, Role, PolicyOk, Default) :-
    catch(run_goal(Goal, Timeout, Bindings, FindAll, Role, PolicyOk, Default),
          E, true),
    (   var(E) -> true ; reply_error(E) ).

run_goal(Goal0, Timeout0, Bindings, FindAll, Role, PolicyOk, Default) :-
    effective_timeout(Role, Timeout0, Default, Timeout),
    '$scenekb_deadline'(Timeout),
    (   PolicyOk == true
    ->  Goal = Goal0
    ;   scene:expand_goal(Goal0, Goal),
        check_policy(PolicyOk, Role, Goal, Goal0)
    ),
    isolation(Role, Goal, Iso),
    (   FindAll == true
    ->  collect(Iso, Bindings, Goal, Answers),
        (   Iso == isolated, '$scenekb_cache_wanted', cacheable(Goal)
        ->  '$scenekb_cacheable'
        ;   true
        ),
        (   Answers == []
        ->  emit(false, true)
        ;   emit_answers(Answers, true)
        )
    ;   Iso == isolated
    ->  % run_async(Goal, T, false) in the read/write roles: all answers come
        % from ONE committed step, so they are collected first
        % (isolated_findall/3 may re-run the goal) and then handed out one
        % per async_result/1. Streaming them straight from the running goal
        % would let a commit land between two solutions (a client could get
        % on(a,b) from step 7 and on(b,c) from step 8, a state that never
        % existed); holding the commit mutex while the client fetches would
        % stall perception, and snapshot/1 is not isolated in SWI-Prolog
        % 9.0.4. Consequence: the first async_result/1 waits for all
        % solutions, and a goal with unboundedly many solutions ends with
        % the query time limit or max_answer_bytes instead of streaming.
        % (Admin queries stream, like stock library(mqi).)
        collect(Iso, Bindings, Goal, Answers),
        (   Answers == []
        ->  emit(false, false)
        ;   forall(member(A, Answers), emit_answers([A], false))
        ),
        reply_error(no_more_results)
    ;   findall(x, ( @(scene:Goal, scene), emit_answers([Bindings], false) ), L),
        (   L == [] -> emit(false, false) ; true ),
        reply_error(no_more_results)
    ).

% Read queries (and write queries that only read) see the beliefs of ONE
% committed step: scene:isolated_findall/3, a sequence lock around the
% KB's commits (snapshot/1 is not enough in SWI-Prolog 9.0.4, see the
% header of prolog/scene.pl). Goals with side effects (the write API) and
% wait_change/4,5 (which waits for commits itself) run plainly; admin
% queries run like stock library(mqi).
isolation(admin, _, plain) :- !.
isolation(_, Goal, plain) :-
    sub_term(S, Goal), compound(S),
    compound_name_arity(S, Name, A),
    (   Name == wait_change, ( A == 4 ; A == 5 )
    ;   write_api(Name)
    ), !.
isolation(_, _, isolated).

collect(isolated, Template, Goal, Answers) :- !,
    scene:isolated_findall(Template, @(scene:Goal, scene), Answers).
collect(_, Template, Goal, Answers) :-
    findall(Template, @(scene:Goal, scene), Answers).

effective_timeout(admin, T0, _, T) :- !,
    (   ( var(T0) ; T0 == -1 ) -> T = -1
    ;   T0 > 0 -> T = T0
    ;   throw(time_limit_exceeded)
    ).
effective_timeout(_, T0, D, T) :-
    (   ( var(T0) ; T0 == -1 ) -> T = D
    ;   T0 > 0 -> T is min(T0, D)
    ;   throw(time_limit_exceeded)
    ).

		 /*******************************
		 *            POLICY            *
		 *******************************/

check_policy(_, admin, _, _) :- !.
check_policy(expand, _, _, _) :- !.
check_policy(_, Role, Goal, Goal0) :-
    (   cyclic_term(Goal)
    ->  throw(error(type_error(acyclic_term, Goal), _))
    ;   true
    ),
    (   denied(Role, Goal, Culprit, Why)
    ->  policy_error(Why, Culprit)
    ;   true
    ),
    (   refused_scene_call(Goal, Culprit)
    ->  policy_error(internal, Culprit)
    ;   true
    ),
    safe_goal(scene:Goal),
    (   Goal =@= Goal0
    ->  '$scenekb_policy_ok'(true)
    ;   '$scenekb_policy_ok'(false)
    ).

%  denied(+Role, +Goal, -Culprit, -Why): Goal mentions (as a goal or as an
%  atom that call/N could complete) something that changes global state.
%  library(sandbox) allows several of these (assertz/1 on local dynamic
%  predicates, syntax flags), so it is checked first and conservatively.
denied(Role, Goal, Culprit, Why) :-
    sub_term(S, Goal),
    (   compound(S)
    ->  compound_name_arity(S, Name, Arity),
        denied_name(Role, Name, Why),
        Culprit = Name/Arity
    ;   atom(S),
        denied_name(Role, S, Why),
        Culprit = S
    ),
    !.

denied_name(Role, Name, Why) :-
    modifies(Name), !,
    Why = modify(Role).
denied_name(read, Name, Why) :-
    write_api(Name), !,
    Why = write_api.
denied_name(_, Name, Why) :-
    uninterruptible(Name), !,
    Why = uninterruptible.

policy_error(modify(Role), Culprit) :-
    format(atom(Msg), 'the ~w role cannot change the KB', [Role]),
    throw(error(permission_error(modify, knowledge_base, Culprit), context(_, Msg))).
policy_error(uninterruptible, Culprit) :-
    throw(error(permission_error(call, uninterruptible, Culprit),
                context(_, 'runs goals with signals blocked: the time limit could not stop it'))).
policy_error(internal, Culprit) :-
    throw(error(permission_error(call, internal_predicate, Culprit),
                context(_, 'not part of the KB\'s API'))).
policy_error(write_api, Culprit) :-
    throw(error(permission_error(call, write_role_required, Culprit),
                context(_, 'needs the write role'))).

%  refused_scene_call(+Goal, -Culprit): Goal calls, itself or through a
%  meta-argument (call/N, findall/3, maplist/2, wait_change/4, ...), a
%  predicate defined in module scene that is not client_callable/1: an
%  explicit allow-list, so scene's internals ('$kb_commit'/4,
%  maybe_checkpoint/1, '$kb_replay_executed'/1, ...), which
%  library(sandbox) would accept because they only assert into scene,
%  stay out of reach. The exported predicates may still call them.
refused_scene_call(Goal, Culprit) :-
    called_goal(Goal, G),
    scene_defined(G),
    \+ client_callable(G),
    functor(G, N, A),
    Culprit = N/A,
    !.

called_goal(G, _) :- var(G), !, fail.
called_goal(_:G, S) :- !, called_goal(G, S).
called_goal(G, _) :- \+ callable(G), !, fail.
called_goal(G, G).
called_goal(G, S) :-
    catch('$define_predicate'(scene:G), _, true),      % autoload: meta spec
    predicate_property(scene:G, meta_predicate(Spec)),
    arg(I, Spec, K),
    arg(I, G, A0),
    meta_goal(K, A0, A),
    called_goal(A, S).

meta_goal(K, A0, A) :-
    integer(K), !,
    nonvar(A0),
    strip_module(A0, _, C),
    callable(C),
    length(Extra, K),
    C =.. L0, append(L0, Extra, L), A =.. L.
meta_goal(^, A0, A) :- !, nonvar(A0), strip_carets(A0, A).
meta_goal(//, A0, A) :- !, meta_goal(2, A0, A).

scene_defined(G) :-
    predicate_property(scene:G, defined),
    predicate_property(scene:G, implementation_module(scene)).

client_callable(G) :- predicate_property(scene:G, exported), !.
client_callable(G) :- functor(G, N, A), scene:rule_predicate(N/A).

modifies(assert).      modifies(asserta).     modifies(assertz).
modifies(retract).     modifies(retractall).  modifies(abolish).
modifies(erase).       modifies(recorda).     modifies(recordz).
modifies(flag).        modifies(nb_setval).   modifies(b_setval).
modifies(nb_linkval).  modifies(nb_delete).   modifies(set_prolog_flag).
modifies(create_prolog_flag).                 modifies(set_prolog_stack).
modifies(abolish_all_tables).                 modifies(abolish_private_tables).
modifies(abolish_shared_tables).              modifies(abolish_table_subgoals).
modifies(abolish_module_tables).              modifies(abolish_nonincremental_tables).
modifies(setenv).      modifies(unsetenv).    modifies(set_stream).
modifies(set_random).  modifies(mutex_lock).

% SWI-Prolog runs their Setup (and, once the goal is done, the Cleanup)
% with signals blocked: a loop there would outlast any time limit and keep
% a thread busy for good (the server abandons such an engine, see
% Worker::CheckDeadline, but cannot stop its thread).
uninterruptible(setup_call_cleanup).
uninterruptible(setup_call_catcher_cleanup).
uninterruptible(call_cleanup).

write_api(record_executed).
write_api(load_rules).

:- multifile sandbox:safe_primitive/1.
sandbox:safe_primitive(scene:record_executed(_,_,_)).
sandbox:safe_primitive(scene:load_rules(_)).

		 /*******************************
		 *     ANSWER CACHE: PURITY     *
		 *******************************/

%  cacheable(+Goal): Goal (run in module scene) is PROVEN pure: its answer
%  is a function of the goal text and the KB state, so the server may
%  reuse it until the next commit (C++ AnswerCache). Every goal it calls is
%  a control construct, a whitelisted side-effect-free builtin or library
%  predicate, a dynamic predicate of module scene that has no rules (the
%  beliefs, now/1, stamp/2, executed/3, history), or a static predicate of
%  module scene whose clauses are all (transitively) cacheable. Anything
%  else — a variable goal, another module, random/1, get_time/1,
%  statistics, flag/3, nb_*, thread_*, wait_change, I/O, foreign code —
%  makes it not cacheable. Arithmetic is accepted only on expressions that
%  are ground in the goal text (a variable could be bound at run time to an
%  impure evaluable such as cputime or random_float).
cacheable(Goal) :-
    catch(pure_goal(Goal, [], _), _, fail).

pure_goal(G, _, _) :- var(G), !, fail.
pure_goal(M:G, V0, V) :- !, M == scene, pure_goal(G, V0, V).
pure_goal(G, V, V) :- pure_atomic_goal(G), !.
pure_goal(G, V0, V) :- pure_control(G, Subs), !, pure_goals(Subs, V0, V).
pure_goal(G, V, V) :- pure_arith(G), !.
pure_goal(G, V, V) :- callable(G), functor(G, N, A), pure_builtin(N, A), !.
pure_goal(G, V0, V) :-
    callable(G),
    functor(G, N, A),
    (   memberchk(N/A, V0)
    ->  V = V0                                  % recursion: being checked
    ;   length(V0, Len), Len < 200,
        functor(H, N, A),
        predicate_property(scene:H, defined),
        \+ predicate_property(scene:H, imported_from(_)),
        \+ predicate_property(scene:H, foreign),
        \+ predicate_property(scene:H, tabled),
        (   predicate_property(scene:H, dynamic)
        ->  predicate_property(scene:H, number_of_rules(0)),
            V = V0
        ;   findall(B, clause(scene:H, B), Bodies),
            pure_goals(Bodies, [N/A|V0], V)
        )
    ).

pure_goals([], V, V).
pure_goals([G|Gs], V0, V) :- pure_goal(G, V0, V1), pure_goals(Gs, V1, V).

pure_atomic_goal(true).  pure_atomic_goal(fail).  pure_atomic_goal(false).
pure_atomic_goal(!).

pure_control((A, B), [A, B]).
pure_control((A ; B), [A, B]).
pure_control((A -> B), [A, B]).
pure_control((A *-> B), [A, B]).
pure_control(\+ A, [A]).
pure_control(call(A), [A]).
pure_control(once(A), [A]).
pure_control(ignore(A), [A]).
pure_control(forall(A, B), [A, B]).
pure_control(findall(_, G, _), [G]).
pure_control(findall(_, G, _, _), [G]).
pure_control(aggregate_all(S, G, _), [G]) :- nonvar(S), memberchk(S, [count, bag(_), set(_)]).
pure_control(bagof(_, G, _), [G1]) :- strip_carets(G, G1).
pure_control(setof(_, G, _), [G1]) :- strip_carets(G, G1).

strip_carets(G, G) :- var(G), !.
strip_carets(_^G0, G) :- !, strip_carets(G0, G).
strip_carets(G, G).

pure_arith(G) :-
    compound(G),
    compound_name_arity(G, N, 2),
    memberchk(N, [is, =:=, =\=, <, >, =<, >=]),
    G =.. [_, L, R],
    (   N == is -> true ; ground(L), pure_expr(L) ),
    ground(R), pure_expr(R).

pure_expr(E) :- number(E), !.
pure_expr(E) :- atom(E), !, \+ memberchk(E, [cputime, realtime, random, random_float, e_random]).
pure_expr(E) :-
    compound(E),
    compound_name_arguments(E, N, Args),
    \+ memberchk(N, [random, random_float, cputime, realtime]),
    forall(member(A, Args), pure_expr(A)).

% Side-effect-free builtins and library predicates (by name/arity; a
% predicate of that name defined locally in scene is checked by its clauses
% instead, see pure_goal/3, because pure_builtin/2 is tried first only for
% names that scene imports or that are system predicates).
pure_builtin(N, A) :-
    pure_builtin_(N, A),
    functor(H, N, A),
    (   predicate_property(scene:H, built_in)
    ->  true
    ;   predicate_property(scene:H, imported_from(M)),
        memberchk(M, [lists, apply, ordsets, pairs, system])
    ;   \+ predicate_property(scene:H, defined)   % autoloadable library
    ->  true
    ).

pure_builtin_(=, 2).       pure_builtin_(\=, 2).      pure_builtin_(==, 2).
pure_builtin_(\==, 2).     pure_builtin_(@<, 2).      pure_builtin_(@>, 2).
pure_builtin_(@=<, 2).     pure_builtin_(@>=, 2).     pure_builtin_(compare, 3).
pure_builtin_(var, 1).     pure_builtin_(nonvar, 1).  pure_builtin_(atom, 1).
pure_builtin_(number, 1).  pure_builtin_(integer, 1). pure_builtin_(float, 1).
pure_builtin_(atomic, 1).  pure_builtin_(compound, 1).
pure_builtin_(callable, 1). pure_builtin_(is_list, 1). pure_builtin_(ground, 1).
pure_builtin_(string, 1).
pure_builtin_(functor, 3). pure_builtin_(arg, 3).     pure_builtin_(=.., 2).
pure_builtin_(copy_term, 2). pure_builtin_(length, 2).
pure_builtin_(atom_codes, 2). pure_builtin_(atom_chars, 2).
pure_builtin_(atom_length, 2). pure_builtin_(atom_concat, 3).
pure_builtin_(sub_atom, 5). pure_builtin_(atom_number, 2).
pure_builtin_(atom_string, 2). pure_builtin_(number_codes, 2).
pure_builtin_(upcase_atom, 2). pure_builtin_(downcase_atom, 2).
pure_builtin_(string_concat, 3). pure_builtin_(string_chars, 2).
pure_builtin_(string_codes, 2). pure_builtin_(sub_string, 5).
pure_builtin_(split_string, 4). pure_builtin_(number_string, 2).
pure_builtin_(term_variables, 2).
pure_builtin_(sort, 2).    pure_builtin_(msort, 2).   pure_builtin_(sort, 4).
pure_builtin_(keysort, 2). pure_builtin_(between, 3).
pure_builtin_(member, 2).  pure_builtin_(memberchk, 2).
pure_builtin_(append, 3).  pure_builtin_(append, 2).  pure_builtin_(nth0, 3).
pure_builtin_(nth1, 3).    pure_builtin_(last, 2).    pure_builtin_(reverse, 2).
pure_builtin_(select, 3).  pure_builtin_(subtract, 3).
pure_builtin_(intersection, 3). pure_builtin_(union, 3).
pure_builtin_(delete, 3).
pure_builtin_(list_to_set, 2). pure_builtin_(numlist, 3).
% (not sum_list/max_list/min_list: they evaluate the elements, see above)
pure_builtin_(max_member, 2). pure_builtin_(min_member, 2).
pure_builtin_(ord_subtract, 3). pure_builtin_(ord_union, 3).
pure_builtin_(ord_memberchk, 2). pure_builtin_(ord_subset, 2).
pure_builtin_(ord_intersection, 3). pure_builtin_(list_to_ord_set, 2).
pure_builtin_(pairs_keys_values, 3). pure_builtin_(pairs_keys, 2).
pure_builtin_(pairs_values, 2). pure_builtin_(term_hash, 2).

		 /*******************************
		 *           REPLIES            *
		 *******************************/

emit_answers(Answers, Final) :-
    (   ground(Answers)                 % the common case: nothing to number
    ->  emit_ground(true(Answers), Final)
    ;   handle_constraints(Answers, Final_Answers),
        emit(true(Final_Answers), Final)
    ).

% As library(mqi): variables are numbered over the whole reply, singletons
% become '_'; the bindings of the running goal are left alone.
emit(Term, Final) :-
    (   ground(Term)
    ->  emit_ground(Term, Final)
    ;   catch(\+ \+ ( numbervars(Term, 0, _, [singletons(true)]),
                      '$scenekb_emit'(Term, Final) ),
              error(E, _),
              conversion_error(E, Final))
    ).

emit_ground(Term, Final) :-
    catch('$scenekb_emit'(Term, Final), error(E, _), conversion_error(E, Final)).

conversion_error(resource_error(R), Final) :- !,
    '$scenekb_emit'(exception(resource_error(R)), Final).
conversion_error(E, Final) :-
    (   compound(E) -> compound_name_arity(E, N, _) ; N = E ),
    '$scenekb_emit'(exception(N), Final).

reply_error(E) :-
    error_reply(E, R),
    emit(R, true).

error_reply(E, R) :-
    (   nonvar(E), E = error(V, _) -> R = exception(V)
    ;   atom(E) -> R = exception(E)
    ;   compound(E) -> compound_name_arity(E, N, _), R = exception(N)
    ;   R = exception(E)
    ).

handle_constraints(Answer, Final_Answer) :-
    (   term_attvars(Answer, [])
    ->  Final_Answer = Answer
    ;   findall(Single_Answer_With_Attributes,
                (   member(Single_Answer, Answer),
                    copy_term(Single_Answer, Single_Answer_Copy, Attributes),
                    append(['$residuals' = Attributes], Single_Answer_Copy,
                           Single_Answer_With_Attributes)
                ),
                Final_Answer)
    ).
)PL"
