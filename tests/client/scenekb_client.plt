/*  plunit tests of client/prolog/scenekb_client.pl against a stock
    library(mqi) server started in this process on a free port.
*/
:- use_module(library(plunit)).
:- use_module(library(mqi)).
:- prolog_load_context(directory, Dir),
   atomic_list_concat([Dir, '/../../client/prolog/scenekb_client'], File),
   use_module(File).

:- dynamic test_port/1.

start_server :-
    mqi_start([port(Port), password("plunit-pw"), server_thread(scenekb_client_test_mqi)]),
    retractall(test_port(_)),
    assertz(test_port(Port)),
    wait_listening(100).

% mqi_start/1 returns before its thread listens.
wait_listening(0) :- !, throw(error(mqi_server_not_listening, _)).
wait_listening(N) :-
    (   catch(conn(C), _, fail)
    ->  scenekb_close(C)
    ;   sleep(0.05), N1 is N - 1, wait_listening(N1)
    ).

stop_server :-
    catch(mqi_stop(scenekb_client_test_mqi), _, true).

conn(C) :-
    test_port(Port),
    scenekb_connect([port(Port), password('plunit-pw')], C).

:- begin_tests(scenekb_client, [setup(start_server), cleanup(stop_server)]).

test(solutions, L == [a-1, b-2, c-3]) :-
    conn(C),
    findall(X-Y, remote(C, member(X-Y, [a-1, b-2, c-3])), L),
    scenekb_close(C).

test(failure, fail) :-
    conn(C),
    call_cleanup(remote(C, fail), scenekb_close(C)).

test(true_without_variables, N == 1) :-
    conn(C),
    aggregate_all(count, remote(C, true), N),
    scenekb_close(C).

test(nested_calls_on_one_connection, L == [1-10, 2-20]) :-
    conn(C),
    findall(X-Y, (remote(C, member(X, [1, 2])), remote(C, Y is X * 10)), L),
    scenekb_close(C).

test(typed_values) :-
    conn(C),
    remote(C, X = f(g(1, [x]), [a, 2.5, -7], 'hello world', 'ü', '日本', 12345678901234567890, {a})),
    assertion(X == f(g(1, [x]), [a, 2.5, -7], 'hello world', 'ü', '日本', 12345678901234567890, {a})),
    remote(C, S = "a string"),
    assertion(S == 'a string'),        % MQI sends strings as text: back as an atom
    remote(C, F = 1.0Inf),
    assertion(F =:= inf),
    remote(C, Op = (a :- b, c)),
    assertion(Op == (a :- b, c)),
    scenekb_close(C).

test(shared_and_partial_structures) :-
    conn(C),
    remote(C, (T = f(A, A, _), L = [1, 2|_])),
    scenekb_close(C),
    T = f(P, Q, R),
    assertion(P == Q), assertion(P == A), assertion(var(A)), assertion(P \== R),
    L = [1, 2|Tail],
    assertion(var(Tail)).

test(bound_input_is_sent) :-
    conn(C),
    X = foo,
    remote(C, atom_length(X, N)),
    scenekb_close(C),
    assertion(N == 3).

test(unicode_goal, N == 9) :-
    conn(C),
    remote(C, atom_length('Grüße, 世界', N)),
    scenekb_close(C).

test(iso_error_rethrown, throws(error(type_error(integer, b), _))) :-
    conn(C),
    call_cleanup(remote(C, atom_length(a, b)), scenekb_close(C)).

test(existence_error, throws(error(existence_error(procedure, no_such_pred_xyz/0), _))) :-
    conn(C),
    call_cleanup(remote(C, no_such_pred_xyz), scenekb_close(C)).

test(time_limit, throws(time_limit_exceeded)) :-
    conn(C),
    call_cleanup(remote(C, sleep(3), [timeout(0.2)]), scenekb_close(C)).

test(connection_survives_errors, X == ok) :-
    conn(C),
    catch(remote(C, atom_length(_, _)), _, true),
    remote(C, X = ok),
    scenekb_close(C).

test(wrong_password, throws(error(scenekb(auth_failed), _))) :-
    test_port(Port),
    scenekb_connect([port(Port), password(wrong)], _).

test(refused, throws(error(socket_error(_, _), _))) :-
    tcp_socket(S), tcp_bind(S, '127.0.0.1':Free), tcp_close_socket(S),
    scenekb_connect([port(Free), password(x)], _).

test(default_connection_from_environment, X == 42) :-
    test_port(Port),
    setenv('SCENEKB_PORT', Port),
    setenv('SCENEKB_PASSWORD', 'plunit-pw'),
    remote(X = 42).

% A peer that accepts and never answers: the reply timeout fires.
test(silent_server_times_out, throws(error(timeout_error(read, _), _))) :-
    tcp_socket(S),
    tcp_bind(S, '127.0.0.1':Port),
    tcp_listen(S, 1),
    thread_create(( tcp_accept(S, Client, _), sleep(1), tcp_close_socket(Client) ), Id, []),
    call_cleanup(scenekb_connect([port(Port), password(x), reply_timeout(0.3)], _),
                 ( thread_join(Id, _), tcp_close_socket(S) )).

:- end_tests(scenekb_client).
