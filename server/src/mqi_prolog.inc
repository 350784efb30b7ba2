// Prolog side of the server (module scenekb_mqi), embedded in the binary.
// Mirrors library(mqi)'s goal_thread/1 and reply_error/2 so answers have
// MQI's exact shapes; C++ does framing, timing and the JSON text.
R"PL(
:- module(scenekb_mqi, []).
:- use_module(library(sandbox)).
:- use_module(library(occurs)).
:- use_module(library(lists)).

%  '$scenekb_job'(+Text, +Kind, +Role, +PolicyOk, +DefaultTimeout)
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
    scene:expand_goal(Goal0, Goal),
    check_policy(PolicyOk, Role, Goal),
    isolation(Role, Goal, Iso),
    (   FindAll == true
    ->  collect(Iso, Bindings, Goal, Answers),
        (   Answers == []
        ->  emit(false, true)
        ;   emit_answers(Answers, true)
        )
    ;   Iso == isolated
    ->  % All answers come from one committed step, so they are collected
        % first (isolated_findall/3 may re-run the goal) and then sent.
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

check_policy(_, admin, _) :- !.
check_policy(true, _, _) :- !.
check_policy(_, Role, Goal) :-
    (   cyclic_term(Goal)
    ->  throw(error(type_error(acyclic_term, Goal), _))
    ;   true
    ),
    (   denied(Role, Goal, Culprit, Why)
    ->  policy_error(Why, Culprit)
    ;   true
    ),
    safe_goal(scene:Goal),
    '$scenekb_policy_ok'.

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

policy_error(modify(Role), Culprit) :-
    format(atom(Msg), 'the ~w role cannot change the KB', [Role]),
    throw(error(permission_error(modify, knowledge_base, Culprit), context(_, Msg))).
policy_error(write_api, Culprit) :-
    throw(error(permission_error(call, write_role_required, Culprit),
                context(_, 'needs the write role'))).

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

write_api(record_executed).
write_api(load_rules).

:- multifile sandbox:safe_primitive/1.
sandbox:safe_primitive(scene:record_executed(_,_,_)).
sandbox:safe_primitive(scene:load_rules(_)).

		 /*******************************
		 *           REPLIES            *
		 *******************************/

emit_answers(Answers, Final) :-
    handle_constraints(Answers, Final_Answers),
    emit(true(Final_Answers), Final).

% As library(mqi): variables are numbered over the whole reply, singletons
% become '_'; the bindings of the running goal are left alone.
emit(Term, Final) :-
    catch(\+ \+ ( numbervars(Term, 0, _, [singletons(true)]),
                  '$scenekb_emit'(Term, Final) ),
          error(E, _),
          conversion_error(E, Final)).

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
