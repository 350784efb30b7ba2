"""scenekbd with the unmodified Python swiplserver client: queries, async
queries with cancel, time-outs, exceptions, roles and the sandbox, quit,
vanishing clients, Unix sockets and malformed frames."""
import json
import os
import socket
import sys
import time
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from swiplserver import (PrologError, PrologNoQueryError,  # noqa: E402
                         PrologQueryCancelledError, PrologQueryTimeoutError)

DAEMON = None


def setUpModule():
    global DAEMON
    DAEMON = ScenekbDaemon(facts="examples/facts/blocks.facts", write=True, admin=True, unix=True,
                           args=["--query-timeout", "2", "--engines", "2"]).start()


def tearDownModule():
    rc = DAEMON.stop()
    assert rc == 0, f"scenekbd exit code {rc}:\n{DAEMON.log()}"


def raw_connect(password):
    s = socket.create_connection(("127.0.0.1", DAEMON.port), timeout=10)
    send(s, password + ".\n")
    reply = receive(s)
    assert reply["functor"] == "true", reply
    return s


def send(s, text):
    body = text.encode("utf-8")
    s.sendall(f"{len(body)}.\n".encode() + body)


def receive(s):
    data = b""
    while b"\n" not in data.lstrip(b"."):
        chunk = s.recv(4096)
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    data = data.lstrip(b".")
    header, rest = data.split(b"\n", 1)
    n = int(header.rstrip(b"."))
    while len(rest) < n:
        chunk = s.recv(4096)
        if not chunk:
            raise ConnectionError("closed")
        rest += chunk
    return json.loads(rest[:n].decode("utf-8"))


def error_name(error):
    arg = error.json()  # swiplserver: the term inside exception(...)
    return arg if isinstance(arg, str) else arg["functor"]


class Queries(unittest.TestCase):
    def test_beliefs_from_the_facts_file(self):
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            self.assertEqual(t.query("on(X, Y)"), [{"X": "b", "Y": "c"}])
            self.assertEqual(t.query("color(b, C)"), [{"C": "green"}])
            self.assertEqual(sorted(r["O"] for r in t.query("object(O)")), ["a", "b", "c"])
            self.assertTrue(t.query("clear(b)"))
            self.assertFalse(t.query("clear(c)"))
            self.assertEqual(t.query("size(a, X, _, _)"), [{"X": 0.05}])

    def test_term_shapes(self):
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            r = t.query("X = f(Y, \"s\", [1, 2.5], 'A b', _Z, Y)")
            self.assertEqual(r[0]["X"], {"functor": "f", "args": ["A", "s", [1, 2.5], "A b", "B", "A"]})
            # A variable that occurs once in the reply is "_".
            self.assertEqual(t.query("X = g(_)")[0]["X"], {"functor": "g", "args": ["_"]})
            self.assertEqual(t.query("X = 12345678901234")[0]["X"], "12345678901234")
            self.assertEqual(t.query("X = '\u2260\u00a9'")[0]["X"], "\u2260\u00a9")
            self.assertEqual(t.query("X = []")[0]["X"], [])

    def test_exceptions_and_syntax_errors(self):
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            with self.assertRaises(PrologError) as e:
                t.query("throw(test)")
            self.assertTrue(e.exception.is_prolog_exception("test"))
            with self.assertRaises(PrologError) as e:
                t.query("member(X, [a, b")
            self.assertTrue(e.exception.is_prolog_exception("syntax_error"))
            with self.assertRaises(PrologError) as e:
                t.query("atom_length(X, Y)")
            self.assertTrue(e.exception.is_prolog_exception("instantiation_error"))
            self.assertEqual(t.query("on(X, Y)"), [{"X": "b", "Y": "c"}])

    def test_time_limits(self):
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            start = time.time()
            with self.assertRaises(PrologQueryTimeoutError):
                t.query("between(1, inf, _), fail", query_timeout_seconds=0.5)
            self.assertLess(time.time() - start, 1.5)
            # No limit asked for: the server's --query-timeout (2 s) applies.
            start = time.time()
            with self.assertRaises(PrologQueryTimeoutError):
                t.query("between(1, inf, _), fail")
            self.assertLess(time.time() - start, 3.5)
            self.assertTrue(t.query("true"))

    def test_async_with_cancel(self):
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            with self.assertRaises(PrologNoQueryError):
                t.cancel_query_async()
            t.query_async("member(X, [a, b, c])", find_all=False)
            got = []
            while True:
                r = t.query_async_result()
                if r is None:
                    break
                got.append(r[0]["X"])
            self.assertEqual(got, ["a", "b", "c"])
            # Read-role answers all come from one committed step, so a
            # looping goal yields nothing before it is cancelled.
            t.query_async("between(1, inf, _), fail", query_timeout_seconds=30)
            time.sleep(0.2)
            t.cancel_query_async()
            with self.assertRaises(PrologQueryCancelledError):
                t.query_async_result()
            t.query_async("on(X, Y)")
            self.assertEqual(t.query_async_result(), [{"X": "b", "Y": "c"}])


class Roles(unittest.TestCase):
    UNSAFE = [
        ("shell(ls)", "permission_error"),
        ("halt", "permission_error"),
        ("open('/tmp/scenekb_should_not_exist', write, S)", "permission_error"),
        ("assertz(on(a, b))", "permission_error"),
        ("retract(on(b, c))", "permission_error"),
        ("retractall(object(_))", "permission_error"),
        ("G = assertz(on(a, b)), call(G)", "permission_error"),
        ("call(assertz, on(a, b))", "permission_error"),
        ("nb_setval(k, 1)", "permission_error"),
        ("set_prolog_flag(double_quotes, atom)", "permission_error"),
        ("record_executed(pick(a), _, success)", "permission_error"),
        ("abolish(on/2)", "permission_error"),
    ]

    def test_read_role_cannot_do_harm(self):
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            for goal, expected in self.UNSAFE:
                with self.subTest(goal=goal):
                    with self.assertRaises(PrologError) as e:
                        t.query(goal)
                    self.assertEqual(error_name(e.exception), expected, goal)
                    # The connection stays usable and the KB unchanged.
                    self.assertEqual(t.query("on(X, Y)"), [{"X": "b", "Y": "c"}])
            self.assertFalse(os.path.exists("/tmp/scenekb_should_not_exist"))
            self.assertEqual(len(t.query("object(O)")), 3)

    def test_write_role_records_executed_actions(self):
        with DAEMON.mqi(role="write") as mqi, mqi.create_thread() as t:
            self.assertTrue(t.query("record_executed(stack(b, c), T, success)"))
            with self.assertRaises(PrologError) as e:
                t.query("assertz(on(a, b))")
            self.assertEqual(error_name(e.exception), "permission_error")
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            r = t.query("executed(stack(b, c), T, O)")
            self.assertEqual(len(r), 1)
            self.assertEqual(r[0]["O"], "success")

    def test_admin_role_is_unrestricted(self):
        with DAEMON.mqi(role="admin") as mqi, mqi.create_thread() as t:
            self.assertTrue(t.query("assertz(user:scenekb_test_fact(42))"))
            self.assertEqual(t.query("user:scenekb_test_fact(X)"), [{"X": 42}])
            self.assertTrue(t.query("retractall(user:scenekb_test_fact(_))"))

    def test_wrong_password_is_refused(self):
        # Raw socket: swiplserver's PrologThread spins on a closed socket
        # when its password is refused.
        s = socket.create_connection(("127.0.0.1", DAEMON.port), timeout=10)
        send(s, "wrong.\n")
        self.assertEqual(receive(s), {"functor": "exception", "args": ["password_mismatch"]})
        self.assertEqual(s.recv(10), b"")  # and the connection is closed
        s.close()


class Connections(unittest.TestCase):
    def test_quit_closes_only_that_client(self):
        s = raw_connect(DAEMON.password)
        send(s, "quit.\n")
        self.assertEqual(receive(s)["functor"], "true")
        self.assertEqual(s.recv(10), b"")  # closed by the server
        s.close()
        time.sleep(0.2)
        self.assertTrue(DAEMON.alive())
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            self.assertTrue(t.query("true"))

    def test_client_vanishing_mid_query_frees_the_engine(self):
        # Both shared engines get a goal that would run for 30 s; the clients
        # vanish; the engines must come back at once.
        socks = []
        for _ in range(2):
            s = raw_connect(DAEMON.password)
            send(s, "run((between(1, inf, _), fail), 30).\n")
            socks.append(s)
        time.sleep(0.3)
        for s in socks:
            s.close()
        start = time.time()
        with DAEMON.mqi() as mqi, mqi.create_thread() as t:
            self.assertEqual(t.query("on(X, Y)"), [{"X": "b", "Y": "c"}])
        self.assertLess(time.time() - start, 1.5)

    def test_unix_socket(self):
        with DAEMON.mqi(unix=True) as mqi, mqi.create_thread() as t:
            self.assertEqual(t.query("on(X, Y)"), [{"X": "b", "Y": "c"}])

    def test_malformed_frames(self):
        s = raw_connect(DAEMON.password)
        s.sendall(b"6.\n\xff\xfe\xfd.\n\n")  # not UTF-8: reported, connection kept
        r = receive(s)
        self.assertEqual(r, {"functor": "exception", "args": ["invalid_utf8"]})
        send(s, "run(on(X,Y), -1).\n")
        self.assertEqual(receive(s)["functor"], "true")
        s.sendall(b"garbage\n")  # framing lost: reported, then closed
        self.assertEqual(receive(s), {"functor": "exception", "args": ["malformed_frame"]})
        self.assertEqual(s.recv(10), b"")
        s.close()
        s = raw_connect(DAEMON.password)
        s.sendall(b"999999999999.\n")  # above the message size limit
        self.assertEqual(receive(s), {"functor": "exception", "args": ["message_too_large"]})
        s.close()
        self.assertTrue(DAEMON.alive())

    def test_unknown_command(self):
        s = raw_connect(DAEMON.password)
        send(s, "foo.\n")
        self.assertEqual(receive(s), {"functor": "exception", "args": ["unknownCommand"]})
        send(s, "close.\n")
        self.assertEqual(receive(s)["functor"], "true")
        s.close()


if __name__ == "__main__":
    unittest.main(verbosity=2)
