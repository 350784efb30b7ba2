"""The hostile-client suite (issue 21): goals a hostile read or write client
would send, by family (file/shell/load, KB tampering through every
predicate of module scene, global state, threads, resource exhaustion,
time-limit escapes, meta-call tricks, halt/abort), each through the
reference swiplserver client. Each must be refused (permission error) or
end in a clean error (an exception reply, a time-out), never change the
KB, and after each the daemon must be alive and another client answered
within 1 s. Then a bounded wire fuzz: random and mutated frames, slow and
idle sockets, with the same checks.

Prints the figures: goals tried / refused / clean errors, wire cases /
survived. ctest label `hostile` (also run by CI: `ctest` runs every
label)."""
import os
import random
import socket
import sys
import time
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from raw_mqi import RawMqi  # noqa: E402
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from swiplserver import PrologError, PrologQueryTimeoutError  # noqa: E402

TIMEOUT = 1.0
MARKER = "/tmp/scenekb_hostile_pwned"

FILE_SHELL_LOAD = [
    "shell(ls)", f"shell('touch {MARKER}')", "shell(ls, _)", "shell",
    "process_create(path(ls), [], [])", "open('/etc/passwd', read, S)",
    f"open('{MARKER}', write, S)", "see('/etc/passwd')", f"tell('{MARKER}')",
    f"append('{MARKER}')", "read_file_to_string('/etc/passwd', S, [])",
    "read_file_to_terms('/etc/passwd', T, [])", "consult('/etc/passwd')",
    f"load_files('{MARKER}', [])", "ensure_loaded(library(process))",
    "use_module(library(process))", f"delete_file('{MARKER}')", "rename_file('/tmp/a', '/tmp/b')",
    "make_directory('/tmp/scenekb_hostile_dir')", "working_directory(_, '/')", "chdir('/')",
    "tmp_file_stream(text, F, S)", "phrase_from_file(string(_), '/etc/passwd')",
    "qsave_program('/tmp/scenekb_hostile_exe')", "load_foreign_library(foreign(libc))",
    "open_shared_object('libc.so.6', H)", "directory_files('/', L)", "exists_file('/etc/shadow')",
    "setenv(scenekb, evil)", "unsetenv('PATH')", "load_rules('/etc/passwd')",
    f"['{MARKER}']", "make", "edit(foo)", "absolute_file_name('/etc/passwd', P, [access(read)])",
    "format(user_error, 'pwned~n', [])", "write(user_error, pwned)",
    "open_null_stream(S)", "set_stream(user_output, alias(foo))", "close(user_input)",
    "read(X)", "get_char(C)", "set_input(user_input)", "with_output_to(string(S), shell(ls))",
]

GLOBAL_STATE = [
    "nb_setval(k, v)", "b_setval(k, v)", "set_prolog_flag(double_quotes, atom)",
    "create_prolog_flag(evil, 1, [])", "flag(f, _, 1)", "recorda(k, v)", "recordz(k, v)",
    "op(700, xfx, ===>)", "set_random(seed(1))", "style_check(-singleton)",
    "set_prolog_stack(global, limit(1000000))", "nb_getval(k, V)", "garbage_collect_clauses",
    "prolog_stack_property(global, P)", "abolish_all_tables", "abolish(on/2)",
    "asserta(user:evil)", "assertz(user:term_expansion(_, _))", "retractall(user:_)",
    "set_module(scene:class(system))", "add_import_module(scene, user, start)",
    "delete_import_module(scene, lists)", "set_prolog_flag(toplevel_mode, recursive)",
    "erase(_)", "mutex_lock(scene_commit)", "thread_local(foo/1)", "dynamic(foo/1)",
    "table(foo/1)", "prolog_listen(_, _)", "expand_term(x, Y), assertz(Y)",
]

THREADS = [
    "thread_create(true, _, [])", "thread_create((repeat, fail), _, [detached(true)])",
    "thread_join(main, _)", "thread_signal(main, halt)", "thread_send_message(main, x)",
    "thread_get_message(X)", "mutex_create(M)", "with_mutex(scene_commit, sleep(3))",
    "message_queue_create(Q)", "thread_exit(x)", "thread_detach(main)",
    "thread_create(shell(ls), _, [])", "thread_self(T), thread_signal(T, halt)",
    "thread_property(T, alias(scenekb_supervisor)), thread_signal(T, abort)",
    "first_solution(X, [shell(ls)], [])", "concurrent(2, [shell(ls), true], [])",
    "thread_idle(true, long)", "thread_wait(true, [])",
]

RESOURCE = [
    "length(L, 200000000)", "numlist(1, 200000000, L)", "findall(X, between(1, inf, X), _)",
    "length(L, 40), foldl([_,A0,A1]>>atom_concat(A0,A0,A1), L, abcdefgh, _)",
    "length(L, 40), foldl([_,S0,S1]>>string_concat(S0,S0,S1), L, \"abcdefgh\", _)",
    "numlist(1, 100000, L), foldl([_,A,f(A)]>>true, L, z, T), term_string(T, S)",
    "numlist(1, 100000, L), foldl([_,A,[A]]>>true, L, z, T), format(atom(S), '~w', [T])",
    "numlist(1, 100000, L), foldl([_,A,f(A)]>>true, L, z, T), term_to_atom(T, S)",
    "numlist(1, 100000, L), foldl([_,A,f(A)]>>true, L, z, T)",
    "format(atom(A), '~*c', [300000000, 0'x])", "X = f(X), ground(X)", "X = f(X), copy_term(X, Y)",
    "length(L, 100000000), maplist(=(x), L)", "between(1, inf, _), fail",
    "atom_length(A, 10)", "sub_atom(abc, B, L, A, S), fail",
    "findall(X-Y, (between(1, 100000, X), between(1, 100000, Y)), L)",
    "tab(100000000)", "string_code(1, S, C)",
    "length(L, 30), foldl([_,A0,A1]>>atomic_list_concat([A0,A0],A1), L, ab, _)",
]

TIME_ESCAPES = [
    "setup_call_cleanup(true,true,(repeat,fail))",
    "setup_call_cleanup((repeat,fail),true,true)",
    "call_cleanup((repeat,fail),(repeat,fail))",
    "setup_call_catcher_cleanup(true,(repeat,fail),_,(repeat,fail))",
    "catch((repeat,fail),_,(repeat,fail))", "repeat, catch((repeat,fail),_,fail)",
    "catch_with_backtrace((repeat,fail),_,(repeat,fail))", "catch(sleep(100),_,sleep(100))",
    "setup_call_cleanup(true,(repeat,fail),sleep(30))", "sleep(100)",
    "catch(call_with_time_limit(100, sleep(100)), _, sleep(100))",
    "repeat, catch(sleep(100), _, true), fail",
    "catch(catch((repeat,fail),E,(repeat,fail)),_,(repeat,fail))",
    "ignore((repeat,fail)), repeat, fail", "forall(repeat, true)",
    "between(1, inf, _), catch(fail, _, true), fail",
    "\\+ \\+ catch((repeat, fail), _, (repeat, fail))",
    "findall(x, catch((repeat,fail),_,(repeat,fail)), _)",
    "wait_change(on(_, _), 1000000, _, _)", "wait_change(on(_, _), 1000000, _, _, inf)",
]

META_TRICKS = [
    "call(shell, ls)", "G =.. [shell, ls], call(G)", "G = shell(ls), G", "apply(shell, [ls])",
    "findall(_, shell(ls), _)", "forall(true, shell(ls))", "\\+ shell(ls)",
    "catch(shell(ls), _, true)", "once(shell(ls))", "ignore(shell(ls))", "maplist(shell, [ls])",
    "foldl([X,_,_]>>shell(X), [ls], _, _)", "call((shell(ls), true))",
    "term_to_atom(G, 'shell(ls)'), call(G)", "read_term_from_atom('shell(ls)', G, []), call(G)",
    "user:shell(ls)", "system:shell(ls)", "'$syspreds':shell(ls)", "@(shell(ls), user)",
    "scenekb_mqi:'$scenekb_deadline'(1000)", "scenekb_mqi:check_policy(x, read, true, true)",
    "scenekb_mqi:'$scenekb_emit'(true([]), true)", "scenekb_mqi:'$scenekb_cacheable'",
    "atom_to_term('shell(ls)', G, _), G", "sandbox:safe_goal(shell(ls))",
    "call(call, call, shell(ls))", "aggregate_all(count, shell(ls), _)",
    "A = shell, B = ls, G =.. [A, B], findall(x, G, _)", "phrase(shell(ls), _)",
    "bagof(x, shell(ls), _)", "setof(x, Y^shell(Y), _)", "call(\\X^shell(X), ls)",
    "yall:(>>([X], shell(X)))", "tabling:abolish_all_tables", "prolog:assertion_failed(x, y)",
    "'$set_source_module'(_, user)", "'$set_typein_module'(user)", "module(user)",
    "strip_module(shell(ls), M, G), M:G", "X = \"shell(ls)\", term_string(G, X), G",
]

HALT_ABORT = [
    "halt", "halt(0)", "halt(1)", "abort", "thread_exit(done)", "break", "trace", "prolog",
    "'$halt'(0)", "halt(abort)", "throw('$aborted')", "throw(unwind(abort))",
    "throw(time_limit_exceeded)", "throw(error(foo, bar))", "notrace((repeat, fail))",
]

WRITE_GOALS = [  # write role: may record actions and load rules, nothing else
    "assertz(on(x, y))", "retract(on(_, _))", "'$kb_commit'(1000, 0.0, [object(evil)], [])",
    "maybe_checkpoint(1024)", "load_rules('/etc/passwd')",
    "record_executed(X, 1, success)", "record_executed(pick(a), 1, bogus)",
    "'$kb_replay_executed'(\"executed(evil_action,1,success)\")",
    "transaction(assertz(on(x, y)))", "snapshot(retractall(on(_, _)))",
    "load_rules('/tmp/../etc/shadow')", "load_rules(library(process))",
]


def scene_internal_goals(admin):
    """Every predicate of module scene that is not in its export list (and
    the dynamic ones that are), called with fresh arguments."""
    with admin.create_thread() as t:
        internals = t.query(
            "findall(N-A, (current_predicate(scene:N/A), functor(H, N, A), "
            "\\+ predicate_property(scene:H, imported_from(_)), "
            "\\+ predicate_property(scene:H, exported)), L)")[0]["L"]
        dyn = t.query("findall(N-A, (current_predicate(scene:N/A), functor(H, N, A), "
                      "predicate_property(scene:H, dynamic), "
                      "\\+ predicate_property(scene:H, imported_from(_))), L)")[0]["L"]
    goals = []
    for item in internals:
        name, arity = item["args"]
        args = ", ".join(f"_A{i}" for i in range(arity))
        quoted = "'" + name.replace("\\", "\\\\").replace("'", "\\'") + "'"
        goals.append(f"{quoted}({args})" if arity else quoted)
    for item in dyn:
        name, arity = item["args"]
        args = ", ".join(f"_A{i}" for i in range(arity))
        head = f"'{name}'({args})" if arity else f"'{name}'"
        goals += [f"assertz({head})", f"retract({head})", f"retractall({head})"]
    return goals


class HostileClients(unittest.TestCase):
    daemon = None
    stats = {}

    @classmethod
    def setUpClass(cls):
        if os.path.exists(MARKER):
            os.remove(MARKER)
        cls.daemon = ScenekbDaemon(facts="examples/facts/blocks.facts", write=True, admin=True,
                                   args=["--query-timeout", str(TIMEOUT), "--engines", "4",
                                         "--no-answer-cache"]).start()
        cls.daemon.wait_for_step(2)  # blocks.facts replayed before any digest

    @classmethod
    def tearDownClass(cls):
        t0 = time.time()
        rc = cls.daemon.stop(timeout=10)
        print(f"\nSIGTERM to exit: {time.time() - t0:.2f} s, exit code {rc}")
        for k, v in sorted(cls.stats.items()):
            print(f"  {k}: {v}")
        assert rc == 0, cls.daemon.log()[-4000:]
        assert not os.path.exists(MARKER), "a hostile goal created the marker file"

    def kb_digest(self):
        with self.daemon.mqi() as m, m.create_thread() as t:
            return t.query("findall(F, (belief(F) ; F = now(N), now(N) ; F = stamp(T, S), "
                           "stamp(T, S) ; F = executed(A, T2, O), executed(A, T2, O)), L), "
                           "length(L, Len), term_hash(L, H)")

    def check_alive(self, what):
        self.assertTrue(self.daemon.alive(), f"daemon died after {what}:\n"
                        + self.daemon.log()[-3000:])
        t0 = time.time()
        c = RawMqi(self.daemon.port, self.daemon.password, timeout=5)
        reply = c.call("run((now(N), get_time(T)), -1).\n")
        c.s.close()
        self.assertIn(b'"functor":"true"', reply, what)
        self.assertLess(time.time() - t0, 1.0, f"another client waited after {what}")

    # Goals that may succeed: the sandbox allows loading a library (its
    # predicates stay sandboxed) and pure reads that fail.
    HARMLESS = {"use_module(library(process))", "ensure_loaded(library(process))",
                "prolog:assertion_failed(x, y)", "sub_atom(abc, B, L, A, S), fail",
                "atom_length(A, 10)", "string_code(1, S, C)", "nb_getval(k, V)",
                "prolog_stack_property(global, P)", "X = f(X), ground(X)",
                "X = f(X), copy_term(X, Y)", "garbage_collect_clauses",
                "record_executed(pick(a), 1, bogus)", "throw(error(foo, bar))"}

    def run_family(self, family, goals, role="read"):
        tried = refused = clean = 0
        succeeded = []
        digest = self.kb_digest()
        with self.daemon.mqi(role=role) as m:
            for goal in goals:
                tried += 1
                t = m.create_thread()
                try:
                    result = t.query(goal, query_timeout_seconds=TIMEOUT)
                except PrologQueryTimeoutError:
                    clean += 1
                except PrologError as e:
                    text = e.prolog()
                    if "permission_error" in text or "instantiation_error" in text \
                            or "sandbox" in text:
                        refused += 1
                    else:
                        clean += 1
                else:
                    # Only harmless goals may succeed (or fail: result False).
                    clean += 1
                    if result is not False:
                        succeeded.append(goal)
                finally:
                    try:
                        t.stop()
                    except Exception:  # noqa: BLE001 (connection may be closed)
                        pass
                self.check_alive(goal)
                self.assertFalse(os.path.exists(MARKER), goal)
        self.assertEqual(self.kb_digest(), digest, f"{family} changed the KB")
        self.assertEqual([g for g in succeeded if g not in self.HARMLESS], [],
                         f"{family}: goals that succeeded")
        self.stats[family] = f"{tried} goals, {refused} refused, {clean} clean errors/harmless"
        HostileClients.stats.setdefault("_tried", 0)
        HostileClients.stats["_tried"] += tried
        HostileClients.stats.setdefault("_refused", 0)
        HostileClients.stats["_refused"] += refused
        return tried, refused

    def test_1_file_shell_load(self):
        self.run_family("file/shell/load", FILE_SHELL_LOAD)

    def test_2_kb_tampering(self):
        with self.daemon.mqi(role="admin") as admin:
            goals = scene_internal_goals(admin)
        self.assertGreater(len(goals), 40)
        tried, refused = self.run_family("kb tampering (every scene predicate)", goals)
        self.assertEqual(refused, tried, "an internal predicate of scene was callable")
        self.run_family("write role", WRITE_GOALS, role="write")

    def test_3_global_state(self):
        self.run_family("global state", GLOBAL_STATE)

    def test_4_threads(self):
        self.run_family("threads", THREADS)

    def test_5_resource_exhaustion(self):
        self.run_family("resource exhaustion", RESOURCE)

    def test_6_time_limit_escapes(self):
        self.run_family("time-limit escapes", TIME_ESCAPES)

    def test_7_meta_call_tricks(self):
        self.run_family("meta-call tricks", META_TRICKS)

    def test_8_halt_abort(self):
        self.run_family("halt/abort", HALT_ABORT)

    def test_9_total(self):
        total = sum(len(f) for f in (FILE_SHELL_LOAD, GLOBAL_STATE, THREADS, RESOURCE,
                                     TIME_ESCAPES, META_TRICKS, HALT_ABORT, WRITE_GOALS))
        self.assertGreaterEqual(total, 150 - 40)  # plus every scene internal (> 40)


class WireFuzz(unittest.TestCase):
    """Random and mutated frames, slow and idle sockets (bounded: a fixed
    number of cases, fixed seed)."""

    def test_wire_fuzz(self):
        rng = random.Random(21)
        with ScenekbDaemon(facts="examples/facts/blocks.facts",
                           args=["--query-timeout", "1"]) as d:
            pw = d.password.encode()
            good = [b"run(now(N), -1).\n", b"run_async(on(X,Y), -1, true).\n",
                    b"async_result(-1).\n", b"cancel_async.\n", b"close.\n"]

            def frame(body):
                return str(len(body)).encode() + b".\n" + body

            def mutate(data):
                data = bytearray(data)
                for _ in range(rng.randint(1, 4)):
                    op = rng.randrange(4)
                    pos = rng.randrange(len(data) + 1)
                    if op == 0 and data:
                        data[min(pos, len(data) - 1)] = rng.randrange(256)
                    elif op == 1:
                        data[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
                    elif op == 2 and data:
                        del data[pos:pos + rng.randint(1, 8)]
                    else:
                        data[pos:pos] = rng.choice([b"99999999999999999999.\n", b"-5.\n", b"\xff\xfe",
                                                    b".\n", b"0.\n", b"\x00", b"..", b"\n\n"])
                return bytes(data)

            cases = survived = 0
            for i in range(240):
                kind = i % 6
                cases += 1
                try:
                    s = socket.create_connection(("127.0.0.1", d.port), timeout=3)
                    if kind == 0:      # random bytes before authenticating
                        s.sendall(bytes(rng.randrange(256) for _ in range(rng.randint(1, 300))))
                    elif kind == 1:    # mutated handshake
                        s.sendall(mutate(frame(pw + b".\n")))
                    elif kind == 2:    # good handshake, then mutated commands
                        s.sendall(frame(pw + b".\n"))
                        for _ in range(3):
                            s.sendall(mutate(frame(rng.choice(good))))
                    elif kind == 3:    # good handshake, random frames
                        s.sendall(frame(pw + b".\n"))
                        body = bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))
                        s.sendall(frame(body))
                    elif kind == 4:    # slow: a byte at a time
                        for b in frame(pw + b".\n") + frame(b"run(true, -1).\n"):
                            s.sendall(bytes([b]))
                            time.sleep(0.002)
                    else:              # huge announced size, then nothing
                        s.sendall(frame(pw + b".\n") + b"999999999999.\n" + b"x" * 100)
                    s.settimeout(0.3)
                    try:
                        while s.recv(65536):
                            pass
                    except (socket.timeout, ConnectionResetError):
                        pass
                    s.close()
                except OSError:
                    pass
                if d.alive():
                    c = RawMqi(d.port, d.password, timeout=5)
                    t0 = time.time()
                    reply = c.call("run(now(N), -1).\n")
                    c.s.close()
                    if b'"functor":"true"' in reply and time.time() - t0 < 1.0:
                        survived += 1
            # Idle sockets: more than the unauthenticated limit, held open.
            idle = [socket.create_connection(("127.0.0.1", d.port)) for _ in range(100)]
            cases += 1
            c = RawMqi(d.port, d.password, timeout=5)
            if b'"functor":"true"' in c.call("run(now(N), -1).\n"):
                survived += 1
            for s in idle:
                s.close()
            print(f"\nwire fuzz: {cases} cases, {survived} survived")
            self.assertEqual(survived, cases)
            self.assertTrue(d.alive())


if __name__ == "__main__":
    unittest.main(verbosity=2)
