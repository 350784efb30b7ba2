/*  scene.pl — the scenekb knowledge base (module scene).

    The live belief state of the robot, one step at a time, with the full
    history of every belief and the actions clients executed.

    BELIEFS (all ground; dynamic; replaced each step by the KB's commit)
      object(O) type(O,T) shape(O,S) color(O,C) material(O,M)
      size(O,X,Y,Z) position(O,X,Y,Z) confidence(O,C) known(O) unknown(O)
      on(A,B) on_table(O) on_ground(O) clear(O) near(A,B) stable(O)
      stability(O,S)
    TIME   now(T): the last committed step (-1 before the first commit);
           stamp(T, Seconds) for every committed step T.
    HISTORY holds(Fact, From, To), holds_at(Fact, T), state_at(T, Facts).
    ACTIONS executed(Action, T, Outcome), Outcome = success | failure.

    Steps are integers that increase with each commit (normally frame
    numbers). The belief state "at step T" is the state committed at the
    greatest committed step =< T; before the first commit it is empty, and
    after now/1 it is unknown (history predicates fail for T > now).

    WRITERS. Only the C++ KnowledgeBase (prolog/src/knowledge_base.cpp)
    changes beliefs, through '$kb_commit'/4, which applies a whole step inside
    one transaction/1 and then wakes wait_change/4,5 waiters with
    thread_update/2. Clients with the write role may call record_executed/3
    and load_rules/1; both are deliberately NOT sandbox-safe (the server
    adds its role policy on top of library(sandbox)).

    READERS AND ISOLATION. With SWI-Prolog 9 a query made of several calls
    may see different database generations between its calls if a commit
    happens meanwhile (e.g. on(a,b) from step 7, then on_table(a) from step
    8). snapshot/1 does NOT fix this in Debian's 9.0.4: measured here, a
    reader inside snapshot/1 still sees part of a concurrently committed
    transaction (~1 in 1,000 reads under a 20 kHz writer; also when the
    snapshot starts only after the writer's transaction/1 returned). Plain
    reads are consistent when no commit runs between the first and last
    call of the query. So the KB uses a sequence lock:

        isolated_findall(Template, Goal, Answers)

    runs findall/3 between two reads of the commit sequence number (odd
    while a commit runs); if a commit ran meanwhile it re-runs the goal
    (up to 3 times) and then falls back to running it under the commit
    mutex, so it always returns the answers of ONE committed step. Goal
    must be free of side effects (it may run more than once): use it for
    read-role queries. query_isolated/2 is the same for the server
    (Solutions = instances of Goal). wait_change/4,5 uses it internally
    and must not be run inside snapshot/1 or transaction/1 (it waits for
    other threads' commits, which SWI forbids in a transaction).

    DYNAMIC STATE (all here, nothing else is dynamic; plus the flag
    scene_commit_seq and the mutex scene_commit, see isolated_findall/3):
      the belief predicates above, now/1, stamp/2,
      hist_executed(Action, T, Outcome)       executed/3 records in memory
      exec_boundary(Id)                       store ids =< Id: in the store
      hist_open(Key, Fact, From)              belief holding since From
      hist_closed(Key, Fact, From, To, Until) held at steps From..To,
                                              stopped at committed step Until
      checkpoint(Bucket, Step, Facts)         sorted belief state after Step,
                                              one per >= 1024 steps
      last_checkpoint(Step)
      hist_stamp(T, Seconds)                  stamp/2 of the steps in memory
      hist_boundary(B), hist_evicted(E)       see LIFELONG HISTORY below
      hist_window(W)                          the window, steps (0: all)
    Key is term_hash/2 of the (ground) Fact, so the first-argument JIT index
    makes holds_at/2 of a ground fact a hash lookup plus a scan of that
    fact's own intervals. hist_closed/5 also gets JIT indexes on From and
    Until, used by state_at/2 to replay at most 1024 steps from the
    nearest checkpoint.

    LIFELONG HISTORY. With a history store (the C++ KB's --data-dir, an
    SQLite database, or --history, a fleet's PostgreSQL database, written
    in the same commit before the step becomes visible here) memory keeps
    only a recent window: every commit that makes a checkpoint moves the
    boundary B to Step - W, and the history up to the previous boundary E
    is forgotten (the closed intervals that
    stopped at or before E, the stamps of steps =< E, the checkpoints
    before E). Queries read B once and take what is =< B from the store
    and what is > B from memory; keeping (E, B] one more checkpoint span
    (>= 1024 steps) means a query that overlaps a commit (outside
    isolated_findall/3) still finds all of it. The part =< B is answered
    from the store by the
    read-only foreign predicates '$kb_db_holds'/4, '$kb_db_holds_at'/3,
    '$kb_db_state_at'/4 and '$kb_db_stamp'/3 (prolog/src/history_read.cpp),
    so holds/3, holds_at/2, state_at/2 and stamp/2 give the same answers,
    in the same order, whichever side of B an interval is. Open intervals
    (current beliefs) always stay in memory. executed/3: a restart loads
    only the records after the last one of a step =< B into memory
    (hist_executed/3); the older ones (store ids =< exec_boundary/1) are
    answered from the store by '$kb_db_executed'/4, first, so the order
    stays the order of recording. Without a store B stays -1 and nothing
    is forgotten.
*/
:- module(scene,
          [ object/1, type/2, shape/2, color/2, material/2, size/4,
            position/4, confidence/2, known/1, unknown/1, on/2,
            on_table/1, on_ground/1, clear/1, near/2, stable/1, stability/2,
            now/1, stamp/2,
            holds/3, holds_at/2, state_at/2,
            executed/3,
            above/2, stack_of/2, can/1,
            belief/1, schema/1,
            wait_change/4, wait_change/5,
            query_isolated/2, isolated_findall/3,
            record_executed/3, load_rules/1
          ]).
:- use_module(library(error)).
:- use_module(library(lists)).
:- use_module(library(apply)).
:- use_module(library(ordsets)).
:- use_module(library(sandbox)).

		 /*******************************
		 *            SCHEMA            *
		 *******************************/

%!  schema(?Spec) is nondet.
%
%   Spec is a belief predicate with the type of each argument: atom
%   (a non-empty atom), number (an integer or a finite float). The C++
%   KnowledgeBase validates every committed fact against it. Multifile:
%   rule files may declare further belief predicates (they must also
%   declare them dynamic in module scene).

:- multifile schema/1.
:- dynamic schema/1.

schema(object(atom)).
schema(type(atom, atom)).
schema(shape(atom, atom)).
schema(color(atom, atom)).
schema(material(atom, atom)).
schema(size(atom, number, number, number)).
schema(position(atom, number, number, number)).
schema(confidence(atom, number)).
schema(known(atom)).
schema(unknown(atom)).
schema(on(atom, atom)).
schema(on_table(atom)).
schema(on_ground(atom)).
schema(clear(atom)).
schema(near(atom, atom)).
schema(stable(atom)).
schema(stability(atom, number)).

:- dynamic
    object/1, type/2, shape/2, color/2, material/2, size/4, position/4,
    confidence/2, known/1, unknown/1, on/2, on_table/1, on_ground/1,
    clear/1, near/2, stable/1, stability/2.

:- dynamic
    now/1, hist_executed/3, exec_boundary/1, hist_stamp/2,
    hist_open/3, hist_closed/5, checkpoint/3, last_checkpoint/1,
    hist_boundary/1, hist_evicted/1, hist_window/1.

now(-1).
hist_boundary(-1).
hist_evicted(-1).
exec_boundary(0).
hist_window(0).

%!  belief(?Fact) is nondet.
%
%   Fact is a current belief (any schema predicate), e.g.
%   belief(on(X,Y)).

belief(Fact) :-
    schema(Spec),
    functor(Spec, Name, Arity),
    functor(Fact, Name, Arity),
    call(Fact).

%!  object(?O) is nondet.
%!  type(?O, ?T) is nondet.
%!  shape(?O, ?S) is nondet.
%!  color(?O, ?C) is nondet.
%!  material(?O, ?M) is nondet.
%!  size(?O, ?X, ?Y, ?Z) is nondet.
%!  position(?O, ?X, ?Y, ?Z) is nondet.
%!  confidence(?O, ?C) is nondet.
%!  known(?O) is nondet.
%!  unknown(?O) is nondet.
%!  on(?A, ?B) is nondet.
%!  on_table(?O) is nondet.
%!  on_ground(?O) is nondet.
%!  clear(?O) is nondet.
%!  near(?A, ?B) is nondet.
%!  stable(?O) is nondet.
%!  stability(?O, ?S) is nondet.
%
%   The current beliefs (DESIGN.md "The KB"): dynamic facts replaced step
%   by step by the KB's commit. Relations follow CONVENTIONS.md.

%!  now(-T) is det.
%
%   T is the last committed step, -1 before the first commit.

%!  stamp(?T, ?Seconds) is nondet.
%
%   Seconds is the time stamp of committed step T (in step order).

stamp(T, S) :-
    hist_boundary(B),
    (   B >= 0,
        ( var(T) -> true ; integer(T), T =< B ),
        '$kb_db_stamp'(T, S, B)
    ;   hist_stamp(T, S),
        T > B
    ).

%!  executed(?Action, ?T, ?Outcome) is nondet.
%
%   Action was executed at step T with Outcome success or failure (recorded
%   by record_executed/3), in the order of recording.

executed(A, T, O) :-
    exec_boundary(B),
    (   B > 0,
        '$kb_db_executed'(A, T, O, B)
    ;   hist_executed(A, T, O)
    ).

		 /*******************************
		 *        DERIVED RULES         *
		 *******************************/

%!  above(?X, ?Y) is nondet.
%
%   X is above Y: the transitive closure of on/2 (X on Y, or X on Z and Z
%   above Y). Each pair may be reported more than once if there are several
%   support paths; cycles in noisy on/2 beliefs do not loop.

above(X, Y) :-
    above_(X, Y, []).

above_(X, Y, _) :-
    on(X, Y).
above_(X, Y, Seen) :-
    on(X, Z),
    \+ memberchk(Z, Seen),
    above_(Z, Y, [X|Seen]),
    Z \== Y.

%!  stack_of(?O, -Stack) is nondet.
%
%   Stack is a chain of objects from O downwards: [O, O2, ..., Base] with
%   on(O, O2), on(O2, O3) ... and Base not on anything. An object that is
%   on nothing has Stack = [O]. An object resting on several supports has
%   one Stack per support path.

stack_of(O, Stack) :-
    object(O),
    stack_down(O, [O], Stack).

stack_down(O, Seen, [O|Rest]) :-
    (   on(O, Below),
        \+ memberchk(Below, Seen)
    *-> stack_down(Below, [Below|Seen], Rest)
    ;   Rest = []
    ).

%!  can(?Action) is nondet.
%
%   Blocks-world preconditions checked against the LIVE beliefs (there is no
%   model of the hand: the robot is assumed free). Action is one of:
%
%     - pick(X):       X is an object, clear(X), on the table or the ground
%                      (pick it up from the support surface).
%     - unstack(X, Y): on(X, Y) and clear(X) (lift X off Y).
%     - stack(X, Y):   X \== Y, both objects, clear(X), clear(Y), not
%                      already on(X, Y) and Y not above X (put X on Y).
%     - put(X):        X is an object, clear(X) and on some object (it can
%                      be put down on the support surface).
%
%   Multifile: rule files may add further actions.

:- multifile can/1.

can(pick(X)) :-
    object(X),
    clear(X),
    ( on_table(X) -> true ; on_ground(X) ).
can(unstack(X, Y)) :-
    on(X, Y),
    clear(X).
can(stack(X, Y)) :-
    object(X),
    clear(X),
    object(Y),
    X \== Y,
    clear(Y),
    \+ on(X, Y),
    \+ above(Y, X).
can(put(X)) :-
    object(X),
    clear(X),
    once(on(X, _)).

		 /*******************************
		 *           HISTORY            *
		 *******************************/

%!  holds(?Fact, ?From, ?To) is nondet.
%
%   Fact was believed at every committed step from From to To (inclusive;
%   To is the last step it held). While Fact still holds, To is the atom
%   `now`. A fact that held several times has one solution per interval.
%   Fast (hash lookup) when Fact is ground; otherwise all intervals are
%   enumerated.

holds(Fact, From, To) :-
    fact_key(Fact, Key),
    (   hist_open(Key, Fact, From),
        To = now
    ;   hist_boundary(B),
        (   B >= 0,
            '$kb_db_holds'(Fact, From, To, B)
        ;   hist_closed(Key, Fact, From, To, Until),
            Until > B
        )
    ).

fact_key(Fact, Key) :-
    (   ground(Fact)
    ->  term_hash(Fact, Key)
    ;   true
    ).

%!  holds_at(?Fact, +T) is nondet.
%
%   Fact was believed at step T (the state committed at the greatest
%   committed step =< T). Fails for T > now. Also true after Fact stopped
%   holding. A ground Fact is a hash lookup; a non-ground Fact enumerates
%   state_at(T, Facts).

holds_at(Fact, T) :-
    must_be(integer, T),
    (   ground(Fact)
    ->  isolated_findall(t, holds_at_ground(Fact, T), [_])
    ;   state_at(T, Facts),
        member(Fact, Facts)
    ).

% Its calls (now/1, the intervals in memory, the boundary) must see one
% committed step, hence isolated_findall/3 above (as in state_at/2).
holds_at_ground(Fact, T) :-
    now(Now),
    T =< Now,
    term_hash(Fact, Key),
    (   hist_open(Key, Fact, From),
        From =< T
    ->  true
    ;   hist_closed(Key, Fact, From, _, Until),
        From =< T,
        T < Until
    ->  true
    ;   hist_boundary(B),
        T < B
    ->  '$kb_db_holds_at'(Fact, T, B)
    ).

%!  state_at(+T, -Facts) is semidet.
%
%   Facts is the sorted list of all beliefs at step T (for framing
%   hypotheses over an execution context). [] before the first commit;
%   fails for T > now. Cost: one checkpoint plus at most 1024 steps of
%   changes. All its reads see one committed step (isolated_findall/3):
%   now/1 and the current beliefs read by two calls could otherwise come
%   from two steps when a commit runs between them.

state_at(T, Facts) :-
    must_be(integer, T),
    isolated_findall(Fs, state_at_(T, Fs), [Facts]).

state_at_(T, Facts) :-
    now(Now),
    T =< Now,
    (   T =:= Now
    ->  findall(F, hist_open(_, F, _), Fs),
        sort(Fs, Facts)
    ;   \+ ( hist_window(W), W > 0 ),       % no store: all in memory
        latest_checkpoint(T, C, CpFacts)
    ->  state_from_checkpoint(C, CpFacts, T, Facts)
    ;   hist_window(W),                     % with a store (measured: its
        W > 0,                              % replay is 4x cheaper)
        '$kb_db_state_at'(T, Cp0, Gone0, New0)
    ->  sort(Cp0, CpFacts),
        sort(Gone0, Gone),
        sort(New0, New),
        ord_subtract(CpFacts, Gone, Kept),
        ord_union(Kept, New, Facts)
    ;   Facts = []
    ).

cp_bucket_size(1024).

% Only from a checkpoint at or after the boundary is a replay from memory
% complete.
latest_checkpoint(T, C, Facts) :-
    cp_bucket_size(K),
    B0 is T // K,
    hist_boundary(HB),
    Low is max(0, HB // K),
    between_down(B0, Low, B),
    checkpoint(B, C, Facts),
    C =< T,
    C >= HB,
    !.

between_down(H, L, X) :-
    H >= L,
    (   X = H
    ;   H1 is H - 1,
        between_down(H1, L, X)
    ).

% Every committed step in (C, T] is < C + K (a later step would have made a
% checkpoint), so only those steps need replaying.
state_from_checkpoint(C, CpFacts, T, Facts) :-
    cp_bucket_size(K),
    S0 is C + 1,
    S1 is min(T, C + K - 1),
    findall(F,
            ( between(S0, S1, S),
              hist_closed(_, F, From, _, S),
              From =< C
            ),
            Gone0),
    findall(F,
            ( between(S0, S1, S),
              (   hist_open(_, F, S)
              ;   hist_closed(_, F, S, _, Until),
                  Until > T
              )
            ),
            New0),
    sort(Gone0, Gone),
    sort(New0, New),
    ord_subtract(CpFacts, Gone, Kept),
    ord_union(Kept, New, Facts).

		 /*******************************
		 *            COMMIT            *
		 *******************************/

%   '$kb_commit'(+Step, +Stamp, +Added, +Removed)
%
%   Applies one step: retracts Removed, asserts Added (lists of ground
%   facts, already validated and diffed by the C++ KB), closes/opens their
%   history intervals, sets now/1 and stamp/2, all in one transaction; then
%   wakes wait_change/4,5. Not exported; for the C++ KB (and tests) only.

'$kb_commit'(Step, Stamp, Added, Removed) :-
    with_mutex(scene_commit, commit_locked(Step, Stamp, Added, Removed)),
    thread_update(true, [module(scene)]).

commit_locked(Step, Stamp, Added, Removed) :-
    flag(scene_commit_seq, S0, S0 + 1),             % odd: commit running
    call_cleanup(transaction(commit_(Step, Stamp, Added, Removed)),
                 flag(scene_commit_seq, S1, S1 + 1)).  % even again

commit_(Step, Stamp, Added, Removed) :-
    retract(now(Prev)),
    (   Step > Prev
    ->  true
    ;   domain_error(step_after(Prev), Step)
    ),
    remove_all(Removed, Prev, Step),
    add_all(Added, Step),
    assertz(now(Step)),
    assertz(hist_stamp(Step, Stamp)),
    maybe_checkpoint(Step).

remove_all([], _, _).
remove_all([F|Fs], Prev, Step) :-
    (   retract(F)
    ->  true
    ;   existence_error(belief, F)
    ),
    term_hash(F, Key),
    retract(hist_open(Key, F, From)),
    assertz(hist_closed(Key, F, From, Prev, Step)),
    remove_all(Fs, Prev, Step).

add_all([], _).
add_all([F|Fs], Step) :-
    assertz(F),
    term_hash(F, Key),
    assertz(hist_open(Key, F, Step)),
    add_all(Fs, Step).

maybe_checkpoint(Step) :-
    (   last_checkpoint(L),
        cp_bucket_size(K),
        Step - L < K
    ->  true
    ;   retractall(last_checkpoint(_)),
        assertz(last_checkpoint(Step)),
        cp_bucket_size(K),
        B is Step // K,
        findall(F, hist_open(_, F, _), Fs),
        sort(Fs, Facts),
        assertz(checkpoint(B, Step, Facts)),
        evict_window(Step)
    ).

% With a store and a window W: forget what stopped at or before Step - W
% (the store has it). Stamps are per committed step and every Until is a
% committed step, so walking the steps from the oldest stamp in memory
% finds all of them by index.
evict_window(Step) :-
    hist_window(W),
    W > 0,
    B is Step - W,
    hist_boundary(B0),
    B > B0,
    !,
    hist_evicted(E0),
    (   hist_stamp(First, _)
    ->  S0 is max(E0 + 1, First)
    ;   S0 = B0
    ),
    retract(hist_boundary(B0)),
    assertz(hist_boundary(B)),
    retract(hist_evicted(E0)),
    assertz(hist_evicted(B0)),
    forall(between(S0, B0, S),
           ( retractall(hist_stamp(S, _)),
             retractall(hist_closed(_, _, _, _, S))
           )),
    forall(( checkpoint(Bk, C, _), C < B0 ),
           retractall(checkpoint(Bk, C, _))).
evict_window(_).

		 /*******************************
		 *         WRITE ROLE           *
		 *******************************/

%!  record_executed(+Action, ?T, +Outcome) is det.
%
%   Records executed(Action, T, Outcome): Action is a callable term (need
%   not be ground), T an integer step (the current step if unbound),
%   Outcome success or failure. Journalled when the KB has a journal.
%   Write role only (not sandbox-safe).

record_executed(Action, T, Outcome) :-
    must_be(callable, Action),
    (   memberchk(Outcome, [success, failure])
    ->  true
    ;   must_be(atom, Outcome),
        domain_error(outcome, Outcome)
    ),
    (   var(T)
    ->  now(T)
    ;   must_be(integer, T)
    ),
    copy_term(Action, A),
    with_mutex(scene_executed,
               ( journal_executed(A, T, Outcome),
                 assertz(hist_executed(A, T, Outcome))
               )).

% '$kb_journal_executed'/3 (foreign, defined by the C++ KnowledgeBase)
% stores the record in the KB's history store when it has one. Neither it
% nor with_mutex/2 is sandbox-safe, which keeps record_executed/3 out of
% the sandbox.
journal_executed(A, T, Outcome) :-
    (   current_predicate('$kb_journal_executed'/3)
    ->  format(string(S), "~k", [A]),
        '$kb_journal_executed'(S, T, Outcome)
    ;   true
    ).

%   '$kb_replay_executed'(+Text) is det.
%
%   Re-asserts an execution record read back from the store.

'$kb_replay_executed'(Text) :-
    term_string(executed(A, T, O), Text),
    assertz(hist_executed(A, T, O)).

%   '$kb_set_exec_boundary'(+Id) is det.
%
%   After a restore: the store answers the execution records with ids =< Id.

'$kb_set_exec_boundary'(Id) :-
    retractall(exec_boundary(_)),
    assertz(exec_boundary(Id)).

%   '$kb_migrate_executed'(+Text) is det.
%
%   An execution record of an old journal: asserted and stored.

'$kb_migrate_executed'(Text) :-
    term_string(executed(A, T, O), Text),
    journal_executed(A, T, O),
    assertz(hist_executed(A, T, O)).

%!  load_rules(+File) is det.
%
%   Loads a user rule file into module scene: clauses (facts, rules, DCG
%   rules) and only the declarations dynamic/1, discontiguous/1,
%   multifile/1 (of schema/1 and can/1), table/1 and op/3. The file is
%   read once, completely, and checked before anything of it is loaded
%   (from the text read, so it cannot change in between):
%
%     - a syntax error throws error(syntax_error(Msg), file(File, Line,
%       LinePos, CharNo));
%     - any other directive (shell/1, initialization/1, use_module/1...),
%       a clause for another module, for term_expansion/2 & co. or for a
%       built-in throws error(permission_error(load, rule_file, Culprit),
%       context(_, 'File:Line: why'));
%     - a declaration that raises an error throws
%       error(rule_directive(File, Line, Directive, Message), _).
%
%   The predicates it defines become callable by the read/write roles
%   (client_callable/1); their clauses are still checked by the sandbox
%   when called. Write role only (not sandbox-safe).

load_rules(File) :-
    must_be(atom, File),
    absolute_file_name(File, Path, [access(read), extensions(['', pl])]),
    read_file_to_string(Path, Text, [encoding(utf8)]),
    setup_call_cleanup(
        open_string(Text, In),
        ( set_stream(In, file_name(Path)), read_rules(In, Path, Terms) ),
        close(In)),
    check_rules(Terms, Path),
    setup_call_cleanup(
        open_string(Text, In2),
        load_files(scene:Path, [stream(In2), if(true), silent(true)]),
        close(In2)),
    forall(( member(t(_, T), Terms), defines(T, PI), \+ rule_predicate(PI) ),
           assertz(rule_predicate(PI))).

:- dynamic rule_predicate/1.            % Name/Arity defined by a rule file

% PI is defined or declared by the rule-file term T.
defines(T, N/A) :-
    rule_head(T, H0),
    strip_module(H0, _, H),
    functor(H, N, A).
defines((:- D), PI) :-
    nonvar(D),
    D =.. [Decl, Spec],
    memberchk(Decl, [dynamic, discontiguous, table]),
    comma_member(PI0, Spec),
    nonvar(PI0),
    strip_module(PI0, _, PI1),
    (   PI1 = N/A -> true
    ;   PI1 = N//A0, integer(A0) -> A is A0 + 2
    ;   callable(PI1), \+ PI1 = _/_ -> functor(PI1, N, A)   % table p(_,_)
    ),
    atom(N), integer(A),
    PI = N/A.

% Reads all terms (with their line), applying op/3 directives as it goes
% so later terms parse as load_files/2 will parse them.
read_rules(In, Path, Terms) :-
    catch(read_term(In, T, [module(scene), syntax_errors(error),
                            term_position(Pos)]),
          error(syntax_error(Msg), Ctx), true),
    (   nonvar(Msg)
    ->  syntax_context(Ctx, Path, Line, LinePos, CharNo),
        throw(error(syntax_error(Msg), file(Path, Line, LinePos, CharNo)))
    ;   T == end_of_file
    ->  Terms = []
    ;   stream_position_data(line_count, Pos, Line),
        (   T = (:- op(P, Type, Ops))
        ->  rule_directive(Path, Line, op(P, Type, scene:Ops))
        ;   true
        ),
        Terms = [t(Line, T)|Rest],
        read_rules(In, Path, Rest)
    ).

check_rules([], _).
check_rules([t(Line, T)|Ts], Path) :-
    check_rule(T, Path, Line),
    check_rules(Ts, Path).

check_rule(T, Path, Line) :-
    var(T), !,
    rule_refused(Path, Line, T, 'a variable is not a clause').
check_rule((:- D), Path, Line) :- !,
    (   allowed_directive(D)
    ->  (   D = op(_, _, _)
        ->  true                            % applied while reading
        ;   rule_directive(Path, Line, D)
        )
    ;   rule_refused(Path, Line, (:- D),
                     'only dynamic/1, discontiguous/1, multifile/1, table/1 and op/3 \c
                      directives are allowed in a rule file')
    ).
check_rule((?- D), Path, Line) :- !,
    check_rule((:- D), Path, Line).
check_rule(T, Path, Line) :-
    (   rule_head(T, H)
    ->  (   var(H)
        ->  rule_refused(Path, Line, T, 'the head is a variable')
        ;   H = M:_, M \== scene
        ->  rule_refused(Path, Line, T, 'clauses must be for module scene')
        ;   strip_module(H, _, PH), \+ callable(PH)
        ->  rule_refused(Path, Line, T, 'the head is not callable')
        ;   strip_module(H, _, PH), functor(PH, N, A),
            forbidden_rule_head(N, A)
        ->  rule_refused(Path, Line, N/A, 'this predicate cannot be defined by a rule file')
        ;   strip_module(H, _, PH),
            predicate_property(system:PH, built_in)
        ->  functor(PH, N, A),
            rule_refused(Path, Line, N/A, 'a built-in predicate cannot be redefined')
        ;   true
        )
    ;   rule_refused(Path, Line, T, 'not a clause')
    ).

% The head of a clause or DCG rule (a DCG rule N//A defines N/(A+2)).
rule_head(T, _) :- var(T), !, fail.
rule_head((:- _), _) :- !, fail.
rule_head((?- _), _) :- !, fail.
rule_head((H0 --> B), H) :- !,
    catch(dcg_translate_rule((H0 --> B), (H :- _)), _, fail).
rule_head((H :- _), H) :- !.
rule_head(H, H).

forbidden_rule_head(term_expansion, 2).
forbidden_rule_head(term_expansion, 4).
forbidden_rule_head(goal_expansion, 2).
forbidden_rule_head(goal_expansion, 4).
forbidden_rule_head(N, A) :-                % scene.pl's own (non-multifile) code
    functor(H, N, A),
    predicate_property(scene:H, file(F)),
    module_property(scene, file(F)),
    \+ predicate_property(scene:H, multifile).
forbidden_rule_head(N, _) :-
    sub_atom(N, 0, _, _, '$').

allowed_directive(D) :- var(D), !, fail.
allowed_directive(dynamic(_)).
allowed_directive(discontiguous(_)).
allowed_directive(table(_)).
allowed_directive(op(_, _, _)).
allowed_directive(multifile(Spec)) :-
    nonvar(Spec),
    forall(comma_member(PI, Spec),
           ( nonvar(PI),
             ( PI = scene:PI1 -> true ; PI1 = PI ),
             memberchk(PI1, [schema/1, can/1]) )).

comma_member(X, V) :- var(V), !, X = V.
comma_member(X, (A, B)) :- !, ( comma_member(X, A) ; comma_member(X, B) ).
comma_member(X, L) :- is_list(L), !, member(X, L).
comma_member(X, X).

% Runs an allowed declaration in module scene; an error names the file,
% the line and the directive.
rule_directive(Path, Line, D) :-
    catch(scene:D, E, true),
    (   var(E)
    ->  true
    ;   '$kb_error_string'(E, Msg),
        throw(error(rule_directive(Path, Line, D, Msg), _))
    ).

rule_refused(Path, Line, Culprit, Why) :-
    format(atom(Msg), '~w:~w: ~w', [Path, Line, Why]),
    throw(error(permission_error(load, rule_file, Culprit), context(_, Msg))).

:- multifile prolog:error_message//1.
prolog:error_message(rule_directive(Path, Line, D, Msg)) -->
    [ '~w:~w: directive ~q failed: ~w'-[Path, Line, D, Msg] ].

syntax_context(stream(_, Line, LinePos, CharNo), _, Line, LinePos, CharNo) :- !.
syntax_context(file(_, Line, LinePos, CharNo), _, Line, LinePos, CharNo) :- !.
syntax_context(string(_, CharNo), _, 0, 0, CharNo) :- !.
syntax_context(_, _, 0, 0, 0).

		 /*******************************
		 *        SUBSCRIPTIONS         *
		 *******************************/

:- meta_predicate
    wait_change(0, +, -, -),
    wait_change(0, +, -, -, +),
    query_isolated(0, -),
    isolated_findall(?, 0, -),
    isolated_findall(?, 0, -, +).

%!  wait_change(:Goal, +Since, -Added, -Removed) is det.
%!  wait_change(:Goal, +Since, -Added, -Removed, +Timeout) is det.
%
%   Blocks until the solution set of Goal differs from the one it had at
%   step Since, then returns the differences: Added are the instances of
%   Goal that are solutions now but were not at Since, Removed the reverse
%   (sorted, duplicates removed; Goal's own variables stay unbound).
%
%   Semantics. The solutions at Since are those of Goal evaluated against
%   the belief state of step Since: the live state if Since >= now,
%   otherwise the state reconstructed from the history (state_at/2, put
%   in place of the beliefs inside a discarded snapshot/1), so derived
%   rules such as can/1 work too (but Goal sees now/1, stamp/2, history and
%   executed/3 as they are). The current solutions are evaluated with
%   isolated_findall/3 after each commit. If the
%   sets already differ when called, it returns at once. The baseline stays
%   the set at Since, so a change that is undone before the waiter looked
%   again is not reported.
%
%   Timeout is in seconds (number or `inf`); when it expires without a
%   change, Added = Removed = [] (a real change always has a non-empty
%   list). Waiting is woken by each commit (thread_update/2) and wakes at
%   least every 0.1 s to handle signals, so call_with_time_limit/2 and
%   thread_signal/2 (query cancel) interrupt it within ~0.1 s.
%   Must not run inside snapshot/1 or transaction/1 (permission error).

wait_change(Goal, Since, Added, Removed) :-
    wait_change(Goal, Since, Added, Removed, inf).

wait_change(M:Goal, Since, Added, Removed, Timeout) :-
    must_be(callable, Goal),
    must_be(integer, Since),
    (   Timeout == inf
    ->  Deadline = inf
    ;   must_be(number, Timeout),
        (   Timeout >= 0
        ->  true
        ;   domain_error(nonneg_seconds, Timeout)
        ),
        get_time(T0),
        Deadline is T0 + Timeout
    ),
    (   current_transaction(_)
    ->  permission_error(wait_change, transaction, M:Goal)
    ;   true
    ),
    solutions_at(M:Goal, Since, Base),
    wait_loop(M:Goal, Base, Deadline, Added, Removed).

wait_loop(MG, Base, Deadline, Added, Removed) :-
    isolated_findall(N-Cur, ( now(N), solutions(MG, Cur) ), [N-Cur]),
    (   Cur \== Base
    ->  ord_subtract(Cur, Base, Added),
        ord_subtract(Base, Cur, Removed)
    ;   '$kb_wait_commit'(N, Deadline)
    ->  wait_loop(MG, Base, Deadline, Added, Removed)
    ;   Added = [],
        Removed = []
    ).

solutions(M:Goal, Set) :-
    findall(Goal, M:Goal, L),
    sort(L, Set).

solutions_at(MG, Since, Set) :-
    isolated_findall(Now-Facts,
                     ( now(Now),
                       (   Since >= Now
                       ->  Facts = current
                       ;   state_at(Since, Facts)
                       )
                     ),
                     [_-Facts]),
    (   Facts == current
    ->  isolated_findall(S, solutions(MG, S), [Set])
    ;   % Evaluate Goal against the beliefs of step Since: replace the
        % beliefs by Facts in a snapshot, whose changes are discarded.
        snapshot(( forall(( schema(Spec), functor(Spec, N, A),
                            functor(H, N, A) ),
                          retractall(H)),
                   forall(member(F, Facts), assertz(F)),
                   solutions(MG, Set)
                 ))
    ).

%!  isolated_findall(+Template, :Goal, -List) is det.
%
%   Like findall/3, but all of Goal's calls see the beliefs of one
%   committed step (see READERS AND ISOLATION above). Goal must be free of
%   side effects: it may be run more than once.

isolated_findall(Template, Goal, List) :-
    isolated_findall(Template, Goal, List, 3).

isolated_findall(Template, Goal, List, Tries) :-
    flag(scene_commit_seq, S0, S0),
    (   Tries =< 0
    ->  with_mutex(scene_commit, findall(Template, Goal, List))
    ;   S0 mod 2 =:= 1
    ->  with_mutex(scene_commit, true),            % wait for the commit
        isolated_findall(Template, Goal, List, Tries)
    ;   findall(Template, Goal, List0),
        flag(scene_commit_seq, S1, S1),
        (   S1 =:= S0
        ->  List = List0
        ;   Tries1 is Tries - 1,
            isolated_findall(Template, Goal, List, Tries1)
        )
    ).

%   '$kb_wait_commit'(+Seen, +Deadline) is semidet.
%
%   Waits until now/1 > Seen (true) or Deadline (absolute time or inf)
%   passes (false). Declared a safe primitive: it only reads now/1.

'$kb_wait_commit'(Seen, Deadline) :-
    (   Deadline == inf
    ->  Opts = []
    ;   Opts = [deadline(Deadline)]
    ),
    thread_wait(( now(N), N > Seen ),
                [ module(scene), db(false), retry_every(0.1) | Opts ]).

%!  query_isolated(:Goal, -Solutions) is det.
%
%   Solutions is the list of instances of Goal, evaluated in one
%   consistent state of the KB (isolated_findall/3) — the recommended way
%   for the server to run a read-role query. A goal that is (or whose
%   conjunction contains) wait_change/4,5 is run once with plain findall/3:
%   it waits for other threads' commits and isolates its own evaluations.

query_isolated(M:Goal, Solutions) :-
    (   contains_wait(Goal)
    ->  findall(Goal, M:Goal, Solutions)
    ;   isolated_findall(Goal, M:Goal, Solutions)
    ).

contains_wait(G) :-
    var(G), !, fail.
contains_wait(_:G) :- !, contains_wait(G).
contains_wait((A, B)) :- !, ( contains_wait(A) -> true ; contains_wait(B) ).
contains_wait((A ; B)) :- !, ( contains_wait(A) -> true ; contains_wait(B) ).
contains_wait((A -> B)) :- !, ( contains_wait(A) -> true ; contains_wait(B) ).
contains_wait(G) :-
    compound(G),
    compound_name_arity(G, wait_change, Ar),
    memberchk(Ar, [4, 5]).

		 /*******************************
		 *           SANDBOX            *
		 *******************************/

:- multifile
    sandbox:safe_primitive/1,
    sandbox:safe_meta/2.

sandbox:safe_primitive(scene:'$kb_wait_commit'(_, _)).
sandbox:safe_meta(scene:wait_change(G, _, _, _), [G]).
sandbox:safe_meta(scene:wait_change(G, _, _, _, _), [G]).
sandbox:safe_meta(scene:query_isolated(G, _), [G]).
sandbox:safe_meta(scene:isolated_findall(_, G, _), [G]).
sandbox:safe_primitive(scene:belief(_)).
% The history store's readers (read-only connections, history_read.cpp,
% registered before this file is loaded). Loaded without the C++ KB (plain
% swipl, scene.plt) there is no store: they fail.
:- if(\+ current_predicate('$kb_db_holds'/4)).
'$kb_db_holds'(_, _, _, _) :- fail.
'$kb_db_holds_at'(_, _, _) :- fail.
'$kb_db_state_at'(_, _, _, _) :- fail.
'$kb_db_stamp'(_, _, _) :- fail.
'$kb_db_executed'(_, _, _, _) :- fail.
:- endif.
sandbox:safe_primitive(scene:'$kb_db_holds'(_, _, _, _)).
sandbox:safe_primitive(scene:'$kb_db_holds_at'(_, _, _)).
sandbox:safe_primitive(scene:'$kb_db_state_at'(_, _, _, _)).
sandbox:safe_primitive(scene:'$kb_db_stamp'(_, _, _)).
sandbox:safe_primitive(scene:'$kb_db_executed'(_, _, _, _)).

% Read-only introspection of module scene (the read role may look at the
% rules it queries): clause/2, predicate_property/2 and current_predicate/1
% on scene's predicates, and listing/1 of them (its text goes to the
% current output: with_output_to/2 collects it).
% (Written as sandbox:(Head :- Body): library(sandbox)'s check of
% safe_primitive/1 declarations refuses meta-predicates such as these, whose
% argument here is restricted to module scene by the body.)
sandbox:(safe_primitive(system:clause(H, _)) :- scene:scene_head(H)).
sandbox:(safe_primitive('$syspreds':predicate_property(H, _)) :- scene:scene_head(H)).
sandbox:(safe_primitive(system:current_predicate(Spec)) :- scene:scene_spec(Spec)).
sandbox:(safe_primitive(system:current_predicate(_, H)) :- scene:scene_head(H)).
sandbox:(safe_primitive(prolog_listing:listing(Spec)) :- scene:scene_spec(Spec)).

scene_head(H) :-
    nonvar(H),
    strip_module(H, M, H1),
    M == scene,
    ( var(H1) -> true ; callable(H1) ).

scene_spec(Spec) :-
    nonvar(Spec),
    strip_module(Spec, M, S),
    M == scene,
    (   var(S) -> true
    ;   S = N/A -> ( var(N) ; atom(N) ), ( var(A) ; integer(A) )
    ;   atom(S)
    ).

		 /*******************************
		 *        FOR THE C++ KB        *
		 *******************************/

%   '$kb_reset' is det.
%
%   Forgets all beliefs, history, stamps and executions (a new
%   KnowledgeBase starts empty before replaying its journal).

'$kb_reset' :-
    with_mutex(scene_commit,
               ( flag(scene_commit_seq, S0, S0 + 1),
                 call_cleanup(transaction(reset_),
                              flag(scene_commit_seq, S1, S1 + 1))
               )),
    thread_update(true, [module(scene)]).

reset_ :-
    forall(( schema(Spec), functor(Spec, N, A), functor(H, N, A) ),
           retractall(H)),
    retractall(now(_)),
    retractall(hist_stamp(_, _)),
    retractall(hist_boundary(_)),
    retractall(hist_evicted(_)),
    retractall(hist_window(_)),
    retractall(hist_executed(_, _, _)),
    retractall(exec_boundary(_)),
    assertz(exec_boundary(0)),
    retractall(hist_open(_, _, _)),
    retractall(hist_closed(_, _, _, _, _)),
    retractall(checkpoint(_, _, _)),
    retractall(last_checkpoint(_)),
    assertz(now(-1)),
    assertz(hist_boundary(-1)),
    assertz(hist_evicted(-1)),
    assertz(hist_window(0)).

%   '$kb_restore'(+Window, +Now, +Boundary, +LastCp, +Open, +Closed,
%                 +Stamps, +Checkpoints) is det.
%
%   Resumes from a history store without replaying it: Open are Fact-From
%   (the current beliefs), Closed c(Fact, From, To, Until) with Until >
%   Boundary in closing order, Stamps T-Seconds of the steps > Boundary,
%   Checkpoints Step-Facts of the checkpoints >= Boundary.

'$kb_restore'(W, Now, B, LastCp, Open, Closed, Stamps, Cps) :-
    with_mutex(scene_commit,
               ( flag(scene_commit_seq, S0, S0 + 1),
                 call_cleanup(transaction(restore_(W, Now, B, LastCp, Open, Closed,
                                                   Stamps, Cps)),
                              flag(scene_commit_seq, S1, S1 + 1))
               )),
    thread_update(true, [module(scene)]).

restore_(W, Now, B, LastCp, Open, Closed, Stamps, Cps) :-
    reset_,
    retractall(now(_)),
    assertz(now(Now)),
    retractall(hist_boundary(_)),
    assertz(hist_boundary(B)),
    retractall(hist_evicted(_)),
    assertz(hist_evicted(B)),
    retractall(hist_window(_)),
    assertz(hist_window(W)),
    (   LastCp >= 0
    ->  assertz(last_checkpoint(LastCp))
    ;   true
    ),
    forall(member(F-From, Open),
           ( assertz(F),
             term_hash(F, Key),
             assertz(hist_open(Key, F, From))
           )),
    forall(member(c(F, From, To, Until), Closed),
           ( term_hash(F, Key),
             assertz(hist_closed(Key, F, From, To, Until))
           )),
    forall(member(T-S, Stamps), assertz(hist_stamp(T, S))),
    cp_bucket_size(K),
    forall(member(C-Fs0, Cps),
           ( Bk is C // K,
             sort(Fs0, Fs),
             assertz(checkpoint(Bk, C, Fs))
           )).

%   '$kb_set_window'(+W) is det.
%
%   Keeps W steps of history in memory (0: all), the rest in the store.

'$kb_set_window'(W) :-
    retractall(hist_window(_)),
    assertz(hist_window(W)).

%   '$kb_error_string'(+Error, -String) is det.
%
%   String is the human-readable message of Error (as print_message/2
%   would print it, without the "ERROR: " prefix).

'$kb_error_string'(E, S) :-
    catch(( '$messages':translate_message(E, Lines, []),
            with_output_to(string(S0),
                           print_message_lines(current_output, '', Lines)),
            split_string(S0, "", "\n ", [S])
          ),
          _,
          format(string(S), "~q", [E])).
