/*  plunit tests for prolog/scene.pl (rules, history, sandbox safety),
    run without the C++ KB: steps are committed with scene:'$kb_commit'/4.
*/
load_scene :-
    (   getenv('SCENEKB_SOURCE_DIR', Dir)
    ->  true
    ;   prolog_load_context(directory, TestDir),
        atom_concat(TestDir, '/../..', Dir)
    ),
    atom_concat(Dir, '/prolog/scene.pl', File),
    use_module(File).

:- initialization(load_scene, now).

:- use_module(library(plunit)).
:- use_module(library(sandbox)).
:- use_module(library(lists)).
:- use_module(library(ordsets)).

%   commit_state(+Step, +Facts): commits Facts as the whole state of Step.
commit_state(Step, Facts0) :-
    sort(Facts0, Facts),
    scene:state_at_now(Prev),
    ord_subtract(Facts, Prev, Added),
    ord_subtract(Prev, Facts, Removed),
    Stamp is Step * 0.1,
    scene:'$kb_commit'(Step, Stamp, Added, Removed).

scene:state_at_now(Facts) :-
    findall(F, scene:hist_open(_, F, _), Fs),
    sort(Fs, Facts).

%   The blocks world: c on the table, b on c, a on the table.
blocks([ object(a), object(b), object(c),
         on(b, c), on_table(a), on_table(c),
         clear(a), clear(b)
       ]).

setup_blocks :-
    scene:'$kb_reset',
    blocks(Fs),
    commit_state(1, Fs).

:- begin_tests(scene_rules, [setup(setup_blocks)]).

test(pick, all(X == [a])) :-
    scene:can(pick(X)).
test(unstack, all(X-Y == [b-c])) :-
    scene:can(unstack(X, Y)).
test(stack, set(X-Y == [a-b, b-a])) :-
    scene:can(stack(X, Y)).
test(put, all(X == [b])) :-
    scene:can(put(X)).
test(no_stack_on_covered, fail) :-
    scene:can(stack(a, c)).
test(above_direct, nondet) :-
    scene:above(b, c).
test(above_not, fail) :-
    scene:above(c, b).
test(stack_of, set(O-S == [a-[a], b-[b,c], c-[c]])) :-
    scene:stack_of(O, S).

:- end_tests(scene_rules).

:- begin_tests(scene_tower).

test(above_transitive, set(X-Y == [a-b, a-c, b-c])) :-
    scene:'$kb_reset',
    commit_state(1, [ object(a), object(b), object(c),
                      on(a, b), on(b, c), on_table(c), clear(a) ]),
    scene:above(X, Y).
test(stack_of_tower, all(S == [[a,b,c]])) :-
    scene:'$kb_reset',
    commit_state(1, [ object(a), object(b), object(c),
                      on(a, b), on(b, c), on_table(c), clear(a) ]),
    scene:stack_of(a, S).
test(cycle_terminates, true(L == 2)) :-
    scene:'$kb_reset',
    commit_state(1, [ object(a), object(b), on(a, b), on(b, a) ]),
    findall(x, scene:above(a, _), Xs),
    length(Xs, L).

:- end_tests(scene_tower).

%   History: on(a,b) holds at 2..3, again from 6; on_table(a) at 1 and 4..5.
setup_history :-
    scene:'$kb_reset',
    commit_state(1, [object(a), object(b), clear(a), on_table(a)]),
    commit_state(2, [object(a), object(b), clear(a), on(a, b)]),
    commit_state(3, [object(a), object(b), clear(a), on(a, b)]),
    commit_state(4, [object(a), object(b), clear(a), on_table(a)]),
    commit_state(5, [object(a), object(b), clear(a), on_table(a)]),
    commit_state(6, [object(a), object(b), clear(a), on(a, b)]).

:- begin_tests(scene_history, [setup(setup_history)]).

test(now, true(N == 6)) :-
    scene:now(N).
test(stamp, true(S =:= 0.4)) :-
    scene:stamp(4, S).
test(holds_intervals, set(F-T == [2-3, 6-now])) :-
    scene:holds(on(a, b), F, T).
test(holds_on_table, set(F-T == [1-1, 4-5])) :-
    scene:holds(on_table(a), F, T).
test(holds_at_true, forall(member(T, [2, 3, 6]))) :-
    scene:holds_at(on(a, b), T).
test(holds_at_false, forall(member(T, [0, 1, 4, 5, 7]))) :-
    \+ scene:holds_at(on(a, b), T).
test(holds_at_pattern, all(X == [a])) :-
    scene:holds_at(on_table(X), 5).
test(state_at, true(Fs == [clear(a), object(a), object(b), on_table(a)])) :-
    scene:state_at(4, Fs).
test(state_at_before_first, true(Fs == [])) :-
    scene:state_at(0, Fs).
test(state_at_future, fail) :-
    scene:state_at(7, _).
test(holds_at_type, error(type_error(integer, x))) :-
    scene:holds_at(on(a, b), x).

:- end_tests(scene_history).

%   Checkpoints: 3,000 steps where object(o(K)) holds at steps K..K+9.
window(S, Fs) :-
    Lo is max(1, S - 9),
    findall(object(O), ( between(Lo, S, K), atom_concat(o, K, O) ), Fs).

:- begin_tests(scene_checkpoints).

test(long_history) :-
    scene:'$kb_reset',
    forall(between(1, 3000, S), ( window(S, Fs), commit_state(S, Fs) )),
    forall(member(T, [1, 5, 1023, 1024, 1025, 2047, 2048, 2100, 2999, 3000]),
           ( window(T, W0), sort(W0, W),
             scene:state_at(T, Got),
             assertion(Got == W)
           )),
    assertion(scene:holds_at(object(o1500), 1505)),
    assertion(\+ scene:holds_at(object(o1500), 1510)),
    assertion(\+ scene:holds_at(object(o1500), 1499)),
    findall(F-T, scene:holds(object(o1500), F, T), Is),
    assertion(Is == [1500-1509]).

:- end_tests(scene_checkpoints).

:- begin_tests(scene_write_role).

test(record_default_step, true(X == [e(stack(a,b), 6, failure)])) :-
    setup_history,
    scene:record_executed(stack(a, b), _, failure),
    findall(e(A, T, O), scene:executed(A, T, O), X).
test(record_bad_outcome, error(domain_error(_, maybe))) :-
    scene:record_executed(pick(a), 1, maybe).
test(record_bad_step, error(type_error(integer, x))) :-
    scene:record_executed(pick(a), x, success).

:- end_tests(scene_write_role).

:- begin_tests(scene_sandbox).

safe(G) :-
    catch(safe_goal(G), _, fail).

test(read_predicates_safe) :-
    forall(member(G, [ scene:holds_at(on(a, b), 3),
                       scene:state_at(3, _),
                       scene:can(pick(_)),
                       scene:can(stack(_, _)),
                       scene:above(_, _),
                       scene:stack_of(_, _),
                       scene:holds(_, _, _),
                       scene:on(_, _),
                       scene:now(_),
                       scene:stamp(_, _),
                       scene:executed(_, _, _),
                       scene:belief(_),
                       scene:wait_change(scene:on(_, _), 3, _, _),
                       scene:wait_change(scene:can(pick(_)), 3, _, _, 1.0),
                       scene:isolated_findall(X, scene:on(X, _), _),
                       scene:query_isolated(scene:on(_, _), _)
                     ]),
           assertion(safe(G))).
test(write_predicates_unsafe) :-
    forall(member(G, [ scene:record_executed(pick(a), 1, success),
                       scene:load_rules('/tmp/x.pl'),
                       scene:'$kb_commit'(1, 0.0, [], []),
                       scene:'$kb_reset',
                       scene:wait_change(shell(ls), 1, _, _)
                     ]),
           assertion(\+ safe(G))).

:- end_tests(scene_sandbox).

:- begin_tests(scene_wait_change, [setup(setup_history)]).

test(already_changed, true(A-R == [belief(on(a,b))]-[belief(on_table(a))])) :-
    scene:wait_change(scene:belief(_), 5, A, R, 1).
test(derived_goal_changed, true(A-R == []-[pick(a)])) :-
    scene:wait_change(scene:can(pick(_)), 5, A0, R0, 1),
    maplist([can(P), P]>>true, A0, A),
    maplist([can(P), P]>>true, R0, R).
test(timeout, true(A-R == []-[])) :-
    get_time(T0),
    scene:wait_change(scene:on(_, _), 6, A, R, 0.2),
    get_time(T1),
    assertion(T1 - T0 >= 0.19).
test(wakes_on_commit, true(A-R == [on(c,b)]-[])) :-
    thread_create(( sleep(0.2),
                    commit_state(7, [object(a), object(b), on(a, b)]),  % irrelevant: clear(a) goes
                    sleep(0.2),
                    commit_state(8, [object(a), object(b), on(a, b), on(c, b)])
                  ), Id, []),
    get_time(T0),
    scene:wait_change(scene:on(_, _), 6, A, R, 5),
    get_time(T1),
    thread_join(Id, _),
    assertion(T1 - T0 >= 0.35),
    assertion(T1 - T0 < 3).
test(time_limit, throws(time_limit_exceeded)) :-
    call_with_time_limit(0.2, scene:wait_change(scene:on(_, _), 1000000, _, _)).
test(in_transaction, error(permission_error(_, _, _))) :-
    snapshot(scene:wait_change(scene:on(_, _), 1000000, _, _, 0.1)).

:- end_tests(scene_wait_change).
