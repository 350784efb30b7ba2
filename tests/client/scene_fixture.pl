/*  scene_fixture.pl — load the real KB schema (prolog/scene.pl, module
    scene) into a stock library(mqi) server, so client tests can use the
    real now/1, can/1 and wait_change/4 without scenekbd. commit_state/2
    stands in for the C++ KnowledgeBase: it diffs a whole belief state
    against the current one and applies it with scene:'$kb_commit'/4
    (called '$commit'/4 in earlier versions of scene.pl).
*/
:- prolog_load_context(directory, Dir),
   atomic_list_concat([Dir, '/../../prolog/scene.pl'], Scene),
   use_module(Scene).
:- use_module(library(ordsets)).

%!  commit_state(+Step, +Facts) is det.
commit_state(Step, Facts) :-
    findall(F, belief(F), Old0),
    sort(Old0, Old),
    sort(Facts, New),
    ord_subtract(New, Old, Added),
    ord_subtract(Old, New, Removed),
    (   current_predicate(scene:'$kb_commit'/4)
    ->  scene:'$kb_commit'(Step, Step, Added, Removed)
    ;   scene:'$commit'(Step, Step, Added, Removed)
    ).
