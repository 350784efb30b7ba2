/*  scenekb_client.pl — query scenekbd (or any MQI 1.0 server) from Prolog.

    Pure SWI-Prolog over library(socket), speaking the Machine Query
    Interface protocol 1.0 of library(mqi), so that an ILP system (Aleph,
    Popper's Prolog side) or a planner written in Prolog can ask the live KB:

        ?- use_module(scenekb_client).
        ?- remote(on(X, Y)).                 % default connection, from env
        ?- scenekb_connect([port(7474), password_file('kb.pw')], C),
           remote(C, on(X, Y)), scenekb_close(C).

    Each remote/2 call runs the goal on the server to completion (run/2,
    findall-style) and then enumerates the solutions locally, so remote
    calls may be nested or interleaved on one connection.

    Answers come back as MQI's JSON (library(term_to_json)), which is lossy
    in the same way for every MQI client: atoms and strings both arrive as
    text and are read back as atoms; text starting with a capital or `_` is
    a (fresh) variable; integers beyond 32 bits arrive as digit strings and
    are read back as integers.

    The password: scenekbd writes it to the file given with --password-file
    (or prints it, labelled, on stdout without that option). Give it as
    password_file(F) / password(P), or in the environment:

        $ SCENEKB_PASSWORD_FILE=kb.pw swipl
        ?- use_module('client/prolog/scenekb_client.pl').
        ?- remote(on(X, Y)).

    Errors: ISO error terms raised by the remote goal are re-thrown as
    error(Formal, context(remote/2, _)) (MQI only sends the formal part);
    time_limit_exceeded as itself; anything else as
    scenekb_remote_exception(E). Connection problems raise
    error(scenekb(Reason), _) with Reason auth_failed, closed or
    protocol(Detail), or the socket library's own errors. All of them print
    with print_message/2 (messages at the end of this file).
*/
:- module(scenekb_client,
          [ scenekb_connect/2,          % +Options, -Conn
            scenekb_close/1,            % +Conn
            remote/1,                   % ?Goal
            remote/2,                   % +Conn, ?Goal
            remote/3                    % +Conn, ?Goal, +Options
          ]).
:- use_module(library(socket)).
:- use_module(library(http/json)).
:- use_module(library(http/http_stream)).
:- use_module(library(option)).
:- use_module(library(error)).
:- use_module(library(lists)).
:- use_module(library(apply)).
:- use_module(library(readutil)).
:- use_module(library(time), []).       % message of time_limit_exceeded

%   The default connection of each thread, made by remote/1 on first use.
:- thread_local default_connection/1.

%!  scenekb_connect(+Options, -Conn) is det.
%
%   Connects and authenticates. Options (each defaulting to the environment
%   variable in brackets, then to the value shown):
%     - host(+Host)               [SCENEKB_HOST] '127.0.0.1'
%     - port(+Port)               [SCENEKB_PORT] 7474
%     - unix(+Path)               [SCENEKB_UNIX] Unix domain socket instead of TCP
%     - password(+Text)           [SCENEKB_PASSWORD]
%     - password_file(+File)      [SCENEKB_PASSWORD_FILE] first line is the password
%     - timeout(+Seconds)         default server-side time limit of remote/2
%     - reply_timeout(+Seconds)   30; longest silence (no byte, no heartbeat)
%                                 before a read raises timeout_error
%                                 (MQI servers send heartbeats every ~2 s)
%   Raises error(scenekb(auth_failed), _) for a wrong password.
scenekb_connect(Options, Conn) :-
    must_be(list, Options),
    connect_address(Options, Address),
    password(Options, Password),
    option(timeout(Timeout), Options, default),
    option(reply_timeout(ReplyTimeout), Options, 30),
    (   number(ReplyTimeout), ReplyTimeout > 0
    ->  true
    ;   must_be(positive_integer, ReplyTimeout)
    ),
    open_socket(Address, Socket, In, Out),
    set_stream(In, timeout(ReplyTimeout)),
    Conn = scenekb_connection(Socket, In, Out, Timeout),
    catch(handshake(Conn, Password), E,
          ( close_streams(In, Out), throw(E) )).

connect_address(Options, unix(Path)) :-
    (   option(unix(Path), Options)
    ->  true
    ;   getenv('SCENEKB_UNIX', Path), Path \== ''
    ),
    !.
connect_address(Options, Host:Port) :-
    (   option(host(Host), Options) -> true
    ;   getenv('SCENEKB_HOST', Host), Host \== '' -> true
    ;   Host = '127.0.0.1'
    ),
    (   option(port(Port), Options) -> true
    ;   getenv('SCENEKB_PORT', P), atom_number(P, Port) -> true
    ;   Port = 7474
    ),
    must_be(between(1, 65535), Port).

password(Options, Password) :-
    (   option(password(P), Options) -> text_to_string(P, Password)
    ;   option(password_file(F), Options) -> read_password_file(F, Password)
    ;   getenv('SCENEKB_PASSWORD', P) -> text_to_string(P, Password)
    ;   getenv('SCENEKB_PASSWORD_FILE', F) -> read_password_file(F, Password)
    ;   Password = ""
    ).

read_password_file(File, Password) :-
    setup_call_cleanup(open(File, read, S),
                       read_line_to_string(S, Line),
                       close(S)),
    (   Line == end_of_file -> Password = "" ; Password = Line ).

open_socket(unix(Path), Socket, In, Out) :-
    !,
    unix_domain_socket(Socket),
    tcp_connect(Socket, Path),
    tcp_open_socket(Socket, In, Out),
    setup_streams(In, Out).
open_socket(Host:Port, Socket, In, Out) :-
    tcp_socket(Socket),
    catch(tcp_setopt(Socket, nodelay(true)), _, true),
    tcp_connect(Socket, Host:Port),
    tcp_open_socket(Socket, In, Out),
    setup_streams(In, Out).

setup_streams(In, Out) :-
    set_stream(In, encoding(utf8)),
    set_stream(Out, encoding(utf8)),
    set_stream(Out, buffer(full)).

handshake(Conn, Password) :-
    string_concat(Password, ".\n", Message),
    send_message(Conn, Message),
    (   catch(receive_json(Conn, Reply), error(scenekb(closed), _), fail)
    ->  true
    ;   throw(error(scenekb(auth_failed), context(scenekb_connect/2,
                    'server closed the connection after the password')))
    ),
    (   Reply = json(true, [Items]), memberchk(version(1, _), Items)
    ->  true
    ;   Reply = json(true, _)
    ->  throw(error(scenekb(protocol(unsupported_version(Reply))), _))
    ;   Reply = json(exception, password_mismatch)
    ->  (   Password == ""
        ->  Why = no_password
        ;   Why = password_mismatch
        ),
        throw(error(scenekb(auth_failed), context(scenekb_connect/2, Why)))
    ;   throw(error(scenekb(protocol(Reply)), _))
    ).

%!  scenekb_close(+Conn) is det.
%
%   Ends the session (`close`), leaving the server running.
scenekb_close(scenekb_connection(_, In, Out, _)) :-
    catch(( send_message(scenekb_connection(_, In, Out, _), "close.\n"),
            receive_json(scenekb_connection(_, In, Out, _), _) ), _, true),
    close_streams(In, Out),
    retractall(default_connection(scenekb_connection(_, In, Out, _))).

close_streams(In, Out) :-
    catch(close(Out, [force(true)]), _, true),
    catch(close(In, [force(true)]), _, true).

%!  remote(?Goal) is nondet.
%
%   remote/2 on this thread's default connection, made on first use with
%   scenekb_connect([], Conn) (so from the SCENEKB_* environment). When the
%   server closed that connection (e.g. it restarted), it reconnects once.
remote(Goal) :-
    default_conn(Conn),
    catch(remote(Conn, Goal), error(scenekb(closed), _), Retry = true),
    (   Retry == true
    ->  % The server went away (restart): reconnect once and retry.
        scenekb_close(Conn),
        default_conn(Conn2),
        remote(Conn2, Goal)
    ;   true
    ).

default_conn(Conn) :-
    (   default_connection(Conn)
    ->  true
    ;   scenekb_connect([], Conn),
        assertz(default_connection(Conn))
    ).

%!  remote(+Conn, ?Goal) is nondet.
%!  remote(+Conn, ?Goal, +Options) is nondet.
%
%   True for each solution of Goal on the server, binding Goal's variables.
%   Options: timeout(Seconds) (server-side limit; -1 for none).
remote(Conn, Goal) :-
    remote(Conn, Goal, []).

remote(Conn, Goal, Options) :-
    must_be(callable, Goal),
    Conn = scenekb_connection(_, _, _, DefaultTimeout),
    option(timeout(Timeout), Options, DefaultTimeout),
    term_variables(Goal, Vars),
    length(Vars, N),
    numlist_names(N, Names),
    pairs_names_vars(Names, Vars, Bindings),
    format(string(GoalText), "~W",
           [Goal, [quoted(true), ignore_ops(true), variable_names(Bindings)]]),
    (   Timeout == default -> TimeoutText = "_" ; format(string(TimeoutText), "~w", [Timeout]) ),
    format(string(Command), "run((~s\n), ~s).\n", [GoalText, TimeoutText]),
    send_message(Conn, Command),
    receive_json(Conn, Reply),
    (   Reply = json(true, Answers)
    ->  member(Answer, Answers),
        bind_answer(Answer, Bindings)
    ;   Reply = json(false, _)
    ->  fail
    ;   Reply = json(exception, E)
    ->  throw_remote(E)
    ;   throw(error(scenekb(protocol(Reply)), _))
    ).

numlist_names(0, []) :- !.
numlist_names(N, Names) :-
    N1 is N - 1,
    numlist(0, N1, Is),
    maplist(var_name, Is, Names).

var_name(I, Name) :- format(atom(Name), 'SCENEKB_V~d', [I]).

pairs_names_vars([], [], []).
pairs_names_vars([N|Ns], [V|Vs], [N=V|Bs]) :- pairs_names_vars(Ns, Vs, Bs).

% An answer is a list of Name = Value with the values already decoded
% (sharing the answer's own variables); unify them with the goal's.
bind_answer(Answer, Bindings) :-
    maplist(bind_one(Answer), Bindings).

bind_one(Answer, Name = Var) :-
    (   memberchk(Name = Value, Answer) -> Var = Value ; true ).

throw_remote(time_limit_exceeded) :- !, throw(time_limit_exceeded).
throw_remote(existence_error(procedure, M:G)) :-
    % library(sandbox) names the goal; print_message/2 wants Name/Arity.
    callable(G), \+ G = _/_, !,
    functor(G, Name, Arity),
    throw(error(existence_error(procedure, M:Name/Arity), context(remote/2, _))).
throw_remote(E) :-
    iso_error(E), !,
    throw(error(E, context(remote/2, _))).
throw_remote(E) :-
    throw(scenekb_remote_exception(E)).

iso_error(instantiation_error).
iso_error(uninstantiation_error(_)).
iso_error(type_error(_, _)).
iso_error(domain_error(_, _)).
iso_error(existence_error(_, _)).
iso_error(existence_error(_, _, _)).
iso_error(permission_error(_, _, _)).
iso_error(representation_error(_)).
iso_error(evaluation_error(_)).
iso_error(resource_error(_)).
iso_error(syntax_error(_)).

		 /*******************************
		 *            FRAMES            *
		 *******************************/

%   <utf-8 byte count>.\n<body>, header and body flushed together.
send_message(scenekb_connection(_, _, Out, _), Body) :-
    utf8_length(Body, Length),
    catch(( format(Out, "~d.\n~s", [Length, Body]),
            flush_output(Out) ),
          error(E, _),
          throw(error(scenekb(closed), context(send, E)))).

utf8_length(Text, Length) :-
    setup_call_cleanup(open_null_stream(Null),
                       ( set_stream(Null, encoding(utf8)),
                         write(Null, Text),
                         byte_count(Null, Length) ),
                       close(Null)).

%   Reads one reply and decodes it to json(true, Answers), json(false, _)
%   or json(exception, Term); anything else as json(other, Term).
receive_json(scenekb_connection(_, In, _, _), Reply) :-
    read_header(In, Length),
    setup_call_cleanup(stream_range_open(In, Range, [size(Length)]),
                       ( set_stream(Range, encoding(utf8)),
                         read_string(Range, _, Text) ),
                       close(Range)),
    parse_json(Text, Json),
    reply_shape(Json, Reply).

read_header(In, Length) :-
    read_header_codes(In, Codes),
    (   Codes \== [], catch(number_codes(Length, Codes), _, fail), integer(Length)
    ->  true
    ;   throw(error(scenekb(protocol(bad_header(Codes))), _))
    ).

%   Digits up to ".\n"; leading "." are the server's heartbeats.
read_header_codes(In, Codes) :-
    get_code(In, C0),
    skip_heartbeats(C0, In, C1),
    header_digits(C1, In, Codes).

skip_heartbeats(0'., In, C) :- !, get_code(In, C1), skip_heartbeats(C1, In, C).
skip_heartbeats(-1, _, _) :- !, throw(error(scenekb(closed), context(receive, end_of_file))).
skip_heartbeats(C, _, C).

header_digits(0'., In, []) :- !,
    get_code(In, NL),
    (   NL == 0'\n -> true ; throw(error(scenekb(protocol(bad_header_end(NL))), _)) ).
header_digits(-1, _, _) :- !, throw(error(scenekb(closed), context(receive, end_of_file))).
header_digits(C, In, [C|Cs]) :-
    (   code_type(C, digit) -> true ; throw(error(scenekb(protocol(bad_header_byte(C))), _)) ),
    get_code(In, C1),
    header_digits(C1, In, Cs).

%   SWI-Prolog writes non-finite floats as bare 1.0Inf / 1.5NaN, which is not
%   JSON; quote them into tagged strings on a second attempt.
parse_json(Text, Json) :-
    catch(json_from_string(Text, Json), _, fail), !.
parse_json(Text, Json) :-
    foldl(tag_special, ["-1.0Inf", "1.0Inf", "1.5NaN"], Text, Tagged),
    catch(json_from_string(Tagged, Json), E,
          throw(error(scenekb(protocol(bad_json(E))), _))).

json_from_string(Text, Json) :-
    setup_call_cleanup(open_string(Text, S),
                       json_read(S, Json, [value_string_as(string)]),
                       close(S)).

tag_special(Token, In, Out) :-
    atomic_list_concat(Parts, Token, In),
    format(string(Q), "\"\u0001~s\"", [Token]),
    atomic_list_concat(Parts, Q, Atom),
    atom_string(Atom, Out).

%   MQI JSON -> term. Variables of one reply with the same name are shared.
json_to_term(Json, Term) :-
    empty_assoc(A0),
    j2t(Json, Term, A0, _).

j2t(json(Pairs), Term, A0, A) :-
    memberchk(functor=F, Pairs), memberchk(args=Args, Pairs), is_list(Args), !,
    atom_string(FA, F),
    foldl_args(Args, TArgs, A0, A),
    compound_name_arguments(Term, FA, TArgs).
j2t(json(Pairs), json(TPairs), A0, A) :- !,
    foldl_pairs(Pairs, TPairs, A0, A).
j2t(List, Terms, A0, A) :- is_list(List), !,
    foldl_args(List, Terms, A0, A).
j2t(S, Term, A0, A) :- string(S), !,
    string_term(S, Term, A0, A).
j2t(@(true), true, A, A) :- !.
j2t(@(false), false, A, A) :- !.
j2t(@(null), null, A, A) :- !.
j2t(X, X, A, A).

foldl_args([], [], A, A).
foldl_args([J|Js], [T|Ts], A0, A) :- j2t(J, T, A0, A1), foldl_args(Js, Ts, A1, A).

foldl_pairs([], [], A, A).
foldl_pairs([K=J|Ps], [K=T|Ts], A0, A) :- j2t(J, T, A0, A1), foldl_pairs(Ps, Ts, A1, A).

string_term("_", _, A, A) :- !.
string_term(S, Var, A0, A) :-
    sub_string(S, 0, 1, _, First),
    (First == "_" ; char_type(First, upper)), !,
    (   get_assoc(S, A0, Var) -> A = A0 ; put_assoc(S, A0, Var, A) ).
string_term(S, F, A, A) :-
    sub_string(S, 0, 1, _, "\u0001"), !,
    sub_string(S, 1, _, 0, Token),
    (   Token == "1.5NaN" -> F is nan
    ;   Token == "-1.0Inf" -> F is -inf
    ;   F is inf
    ).
string_term(S, N, A, A) :-
    string_codes(S, Cs), Cs = [C|_], (code_type(C, digit) ; C == 0'-),
    catch(number_codes(N, Cs), _, fail), integer(N),
    \+ between(-2147483648, 2147483647, N), !.
string_term(S, Atom, A, A) :-
    atom_string(Atom, S).

%   true([[Name = Value, ...], ...]): the names stay atoms, each answer's
%   values share that answer's variables. The handshake's true([[threads(..),
%   version(..)]]) has no bindings and is decoded as plain terms.
reply_shape(Json, json(true, Answers)) :-
    json_functor(Json, "true", [AnswersJ]),
    is_list(AnswersJ),
    !,
    maplist(answer_term, AnswersJ, Answers).
reply_shape(Json, json(false, _)) :-
    Json == "false",
    !.
reply_shape(Json, json(exception, E)) :-
    json_functor(Json, "exception", [EJ]),
    !,
    json_to_term(EJ, E).
reply_shape(Json, json(other, T)) :-
    json_to_term(Json, T).

json_functor(json(Pairs), F, Args) :-
    memberchk(functor=F, Pairs),
    memberchk(args=Args, Pairs).

answer_term(BindingsJ, Answer) :-
    empty_assoc(A0),
    foldl(binding_term, BindingsJ, Answer, A0, _).

binding_term(J, Name = Value, A0, A) :-
    json_functor(J, "=", [NameS, ValueJ]),
    string(NameS),
    !,
    atom_string(Name, NameS),
    j2t(ValueJ, Value, A0, A).
binding_term(J, T, A0, A) :-
    j2t(J, T, A0, A).

		 /*******************************
		 *           MESSAGES           *
		 *******************************/

%   print_message/2 texts for the errors this library raises. Remote
%   errors carry no server-side context (MQI sends only the formal part), so
%   resource errors are described here instead of by the stack-overflow
%   message, which needs the local stack statistics.
:- multifile prolog:message//1.

prolog:message(error(scenekb(Reason), context(Where, Detail))) -->
    { ground(Where) },
    [ '~q: '-[Where] ],
    scenekb_message(Reason, Detail).
prolog:message(error(scenekb(Reason), Context)) -->
    { \+ ( nonvar(Context), Context = context(W, _), ground(W) ) },
    scenekb_message(Reason, Context).
prolog:message(error(resource_error(Resource), context(remote/2, _))) -->
    [ 'remote/2: Not enough resources on the server: ~w'-[Resource], nl,
      '  (the goal hit the server\'s stack or answer-size limit; scenekbd \c
      --stack-limit-mb, --max-answer-kb)'-[] ].
prolog:message(scenekb_remote_exception(E)) -->
    [ 'remote/2: the server raised ~p'-[E] ].

scenekb_message(auth_failed, no_password) -->
    !,
    [ 'no password given: set SCENEKB_PASSWORD_FILE (the file scenekbd \c
      --password-file wrote) or SCENEKB_PASSWORD, or pass password_file(File) \c
      to scenekb_connect/2'-[] ].
scenekb_message(auth_failed, _) -->
    !,
    [ 'the server refused the password (check SCENEKB_PASSWORD_FILE / \c
      SCENEKB_PASSWORD or the password_file(File) option: the file scenekbd \c
      --password-file wrote)'-[] ].
scenekb_message(closed, _) -->
    !,
    [ 'the server closed the connection'-[] ].
scenekb_message(protocol(Detail), _) -->
    !,
    [ 'MQI protocol error: ~p'-[Detail] ].
scenekb_message(Reason, _) -->
    [ '~p'-[Reason] ].
