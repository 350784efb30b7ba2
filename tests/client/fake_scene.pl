/*  fake_scene.pl — a tiny stand-in for scenekbd's KB, for client tests run
    against stock library(mqi): now/1, scene_commit/1 (the whole belief state
    of a new step) and wait_change/4 with the scene.pl contract (block until
    Goal's solutions differ from those at step Since, or time out).
    Not the real KB: its wait_change polls, which is fine for a fixture.
*/
:- dynamic on/2, clear/1, now_step/1, state/2.

now_step(0).
state(0, []).

now(T) :- now_step(T).

%!  scene_commit(+Facts) is det.
%   Replaces the belief state with Facts as a new step.
scene_commit(Facts) :-
    with_mutex(fake_scene,
               ( retract(now_step(T0)),
                 T is T0 + 1,
                 retractall(on(_, _)), retractall(clear(_)),
                 forall(member(F, Facts), assertz(F)),
                 assertz(state(T, Facts)),
                 assertz(now_step(T)) )).

solutions_at(Goal, Step, Set) :-
    state(Step, Facts),
    findall(Goal, member(Goal, Facts), L),
    sort(L, Set).

%!  wait_change(+Goal, +Since, -Added, -Removed) is semidet.
%   Fails after 10 s without a change.
wait_change(Goal, Since, Added, Removed) :-
    get_time(T0),
    wait_change_(Goal, Since, T0, Added, Removed).

wait_change_(Goal, Since, T0, Added, Removed) :-
    now(Now),
    solutions_at(Goal, Since, Old),
    solutions_at(Goal, Now, New),
    (   Old \== New
    ->  ord_subtract(New, Old, Added),
        ord_subtract(Old, New, Removed)
    ;   get_time(T), T - T0 < 10,
        sleep(0.02),
        wait_change_(Goal, Since, T0, Added, Removed)
    ).
