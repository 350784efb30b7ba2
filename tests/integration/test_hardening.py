"""Regression tests of issue 21 (an attack run against the daemon): no
query can crash, tamper with or starve scenekbd, and bad command lines and
facts files get one clear error. Each case failed before the fix: deep
terms crashed the daemon (SIGSEGV), the read role could run scene's
internals, load_rules/1 ran directives, four cleanup loops took every
engine for good, idle sockets took every connection slot."""
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from raw_mqi import RawMqi  # noqa: E402
from scenekb_daemon import ScenekbDaemon, find_scenekbd  # noqa: E402

TIMEOUT = 1.0  # --query-timeout of the daemon under test


def rss_kb(pid, field="VmRSS"):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


class DaemonCase(unittest.TestCase):
    daemon = None

    @classmethod
    def setUpClass(cls):
        cls.daemon = ScenekbDaemon(facts="examples/facts/blocks.facts", write=True,
                                   args=["--query-timeout", str(TIMEOUT), "--engines", "4",
                                         "--no-answer-cache"]).start()
        cls.daemon.wait_for_step(2)  # blocks.facts' 3 steps replayed

    @classmethod
    def tearDownClass(cls):
        t0 = time.time()
        rc = cls.daemon.stop(timeout=10)
        assert rc == 0, f"scenekbd exit code {rc}:\n{cls.daemon.log()}"
        assert time.time() - t0 < 8, "SIGTERM took too long"

    def client(self, role="read"):
        return RawMqi(self.daemon.port, self.daemon.password_for(role), timeout=30)

    def assert_alive(self):
        """The daemon runs and another client is answered within 1 s."""
        self.assertTrue(self.daemon.alive(), self.daemon.log()[-3000:])
        t0 = time.time()
        c = self.client()
        reply = c.call("run(now(N), -1).\n")
        c.s.close()
        self.assertIn(b'"functor":"true"', reply)
        self.assertLess(time.time() - t0, 1.0)


class DeepTerms(DaemonCase):
    def test_deep_query_text(self):
        for opening, closing in (("f(", ")"), ("[", "]")):
            c = self.client()
            text = "run(X = " + opening * 50000 + "z" + closing * 50000 + ", -1).\n"
            reply = c.call(text)
            # (time_limit_exceeded: a loaded machine may not read it in 1 s)
            self.assertRegex(reply, rb"resource_error|time_limit_exceeded", reply[:200])
            self.assert_alive()

    def test_printing_deep_terms(self):
        build = "numlist(1,{n},L), foldl([_,A,f(A)]>>true, L, z, T)"
        for goal in ("term_string(T,S)", "format(atom(S),'~w',[T])", "term_to_atom(T,S)",
                     "format(string(S), '~q', [T])"):
            for n in (20000, 50000):
                c = self.client()
                reply = c.call(f"run(({build.format(n=n)}, {goal}, string_length(S, Len)), -1).\n")
                # A C-stack overflow is a resource error; the JSON encoder's
                # depth limit one too (if the term got that far).
                self.assertRegex(reply, rb"resource_error|time_limit_exceeded|Len", reply[:200])
                self.assert_alive()

    def test_deep_answer(self):
        c = self.client()
        reply = c.call("run((numlist(1,100000,L), foldl([_,A,f(A)]>>true, L, z, T)), -1).\n")
        self.assertRegex(reply, rb"resource_error|time_limit_exceeded", reply[:200])
        self.assert_alive()


class Tampering(DaemonCase):
    def test_internals_refused(self):
        c = self.client()
        before = c.call("run(state_at(2, F), -1).\n")
        for goal in ("maybe_checkpoint(1024)", "'$kb_replay_executed'(\"executed(evil_action,1,success)\")",
                     "call(maybe_checkpoint, 1024)", "G = maybe_checkpoint(1024), call(G)",
                     "maplist(maybe_checkpoint, [1024])", "scene:maybe_checkpoint(1024)",
                     "'$kb_commit'(99, 0.0, [object(evil)], [])", "'$kb_reset'",
                     "findall(x, add_all([object(evil)], 99), _)",
                     "wait_change(maybe_checkpoint(1), 0, _, _, 0.1)"):
            reply = c.call(f"run(({goal}), -1).\n")
            # (instantiation_error: the sandbox cannot prove what G calls)
            self.assertRegex(reply, rb"permission_error|instantiation_error", (goal, reply))
        self.assertEqual(c.call("run(state_at(2, F), -1).\n"), before)
        self.assertEqual(b'"false"\n', c.call("run(executed(evil_action, _, _), -1).\n"))
        self.assertEqual(b'"false"\n', c.call("run(object(evil), -1).\n"))
        self.assert_alive()

    def test_read_only_introspection(self):
        c = self.client()
        self.assertIn(b'"functor":"true"', c.call("run(clause(above(X, Y), B), -1).\n"))
        self.assertIn(b'"functor":"true"', c.call("run(clause(scene:can(A), B), -1).\n"))
        reply = c.call("run(with_output_to(string(S), listing(above/2)), -1).\n")
        self.assertIn(b"above_", reply)
        self.assertIn(b'"functor":"true"', c.call("run(current_predicate(scene:above/2), -1).\n"))
        self.assertIn(b"dynamic",
                      c.call("run(findall(P, predicate_property(on(_,_), P), Ps), -1).\n"))
        self.assertIn(b"permission_error", c.call("run(clause(user:foo, B), -1).\n"))
        self.assertIn(b"permission_error",
                      c.call("run(clause(on(a,b), true, R), -1).\n")
                      + c.call("run(assertz(on(x,y)), -1).\n"))

    def test_load_rules_refuses_directives(self):
        marker = os.path.join(self.daemon.tmpdir, "pwned")
        w = self.client("write")
        for text in (f":- shell('touch {marker}').\nfoo.\n",
                     f":- initialization(shell('touch {marker}')).\n",
                     f"term_expansion(foo, bar) :- shell('touch {marker}').\nfoo.\n",
                     f"user:portray(_) :- shell('touch {marker}').\n"):
            path = os.path.join(self.daemon.tmpdir, "bad_rules.pl")
            with open(path, "w") as f:
                f.write(text)
            reply = w.call(f"run(load_rules('{path}'), -1).\n")
            self.assertIn(b"permission_error", reply, (text, reply))
            self.assertFalse(os.path.exists(marker), text)
        path = os.path.join(self.daemon.tmpdir, "good_rules.pl")
        with open(path, "w") as f:
            f.write(":- dynamic spare/1.\ntower_top(X) :- on(X, _), \\+ on(_, X).\n")
        self.assertIn(b'"functor":"true"', w.call(f"run(load_rules('{path}'), -1).\n"))
        r = self.client()
        self.assertIn(b'"functor":"true"', r.call("run(tower_top(X), -1).\n"))
        self.assertIn(b'"false"', r.call("run(spare(X), -1).\n"))


class Starvation(DaemonCase):
    ESCAPES = [
        "setup_call_cleanup(true,true,(repeat,fail))",
        "setup_call_cleanup((repeat,fail),true,true)",
        "call_cleanup((repeat,fail),(repeat,fail))",
        "setup_call_catcher_cleanup(true,(repeat,fail),_,(repeat,fail))",
        "catch((repeat,fail),_,(repeat,fail))",
        "repeat, catch((repeat,fail),_,fail)",
        "catch_with_backtrace((repeat,fail),_,(repeat,fail))",
        "catch(sleep(100),_,sleep(100))",
        "setup_call_cleanup(true,(repeat,fail),sleep(30))",
    ]

    def run_all_at_once(self, goals):
        """Runs the goals on concurrent clients; returns [(reply, seconds)]."""
        out = [None] * len(goals)

        def one(i, goal):
            c = self.client()
            t0 = time.time()
            try:
                reply = c.call(f"run(({goal}), -1).\n")
            except OSError as e:
                reply = repr(e).encode()
            out[i] = (reply, time.time() - t0)
            c.s.close()

        threads = [threading.Thread(target=one, args=(i, g)) for i, g in enumerate(goals)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        return [r or (b"no reply within 60 s", 60.0) for r in out]

    def test_time_limit_cannot_be_escaped(self):
        # Four at a time: as many as there are engines.
        for i in range(0, len(self.ESCAPES), 4):
            goals = self.ESCAPES[i:i + 4]
            results = self.run_all_at_once(goals)
            for goal, (reply, secs) in zip(goals, results):
                self.assertTrue(b"time_limit_exceeded" in reply or b"permission_error" in reply,
                                (goal, reply))
                self.assertLess(secs, TIMEOUT + 4.0, goal)
            # The pool recovered: a query that is not cached is answered.
            t0 = time.time()
            c = self.client()
            self.assertIn(b'"functor":"true"', c.call("run((now(N), get_time(T)), -1).\n"))
            self.assertLess(time.time() - t0, 1.5, goals)
            self.assert_alive()

    def test_atom_space_is_bounded(self):
        pid = self.daemon.process.pid
        before = rss_kb(pid)
        c = self.client()
        reply = c.call("run((length(L, 40), foldl([_,A0,A1]>>atom_concat(A0,A0,A1), L, "
                       "abcdefghijklmnopqrstuvwxyz0123456789, _)), 30).\n")
        self.assertTrue(b"resource_error" in reply or b"time_limit_exceeded" in reply, reply[:300])
        time.sleep(1.0)  # atom garbage collection and malloc_trim
        after = rss_kb(pid)
        self.assertLess(after - before, 400 * 1024, (before, after))
        self.assert_alive()


class Connections(unittest.TestCase):
    def test_idle_sockets_do_not_starve_clients(self):
        with ScenekbDaemon(facts="examples/facts/blocks.facts",
                           args=["--max-connections", "8"]) as d:
            idle = []
            for i in range(300):
                try:
                    s = socket.create_connection(("127.0.0.1", d.port), timeout=5)
                except OSError:
                    continue
                if i % 3 == 1:
                    s.sendall(b"100.\nhalf a fra")
                elif i % 3 == 2:
                    s.sendall(b"12")
                idle.append(s)
            # Real clients still get in, up to --max-connections of them.
            clients = [RawMqi(d.port, d.password, timeout=10) for _ in range(8)]
            for c in clients:
                self.assertIn(b'"functor":"true"', c.auth_reply)
                self.assertIn(b'"functor":"true"', c.call("run(now(N), -1).\n"))
            extra = RawMqi(d.port, d.password, timeout=10)
            self.assertIn(b"max_connections", extra.auth_reply)
            # Idle ones are closed within the authentication deadline.
            time.sleep(6.5)
            closed = 0
            for s in idle:
                s.settimeout(2)
                try:
                    if s.recv(100) == b"":
                        closed += 1
                except (ConnectionResetError, socket.timeout):
                    closed += 1 if isinstance(sys.exc_info()[1], ConnectionResetError) else 0
                s.close()
            self.assertEqual(closed, len(idle))
            for c in clients:
                self.assertIn(b'"functor":"true"', c.call("run(now(N), -1).\n"))
            self.assertTrue(d.alive())


def now_of(client):
    m = re.search(rb'"N",(-?\d+)', client.call("run(now(N), -1).\n"))
    return int(m.group(1)) if m else -2


def run_daemon(args, timeout=60):
    return subprocess.run([find_scenekbd(), "--listen", "127.0.0.1:0"] + args, capture_output=True,
                          text=True, timeout=timeout)


class CommandLine(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.mkdtemp(prefix="scenekb_hardening_")

    def write(self, name, text):
        path = os.path.join(self.tmp, name)
        with open(path, "w") as f:
            f.write(text)
        return path

    def test_query_timeout_must_be_positive(self):
        for value in ("-1", "0"):
            r = run_daemon(["--query-timeout", value])
            self.assertNotEqual(r.returncode, 0)
            self.assertIn("--query-timeout", r.stderr + r.stdout)

    def test_facts_and_source_refused(self):
        r = run_daemon(["--facts", "x.facts", "--source", "pcd:y"])
        self.assertNotEqual(r.returncode, 0)
        self.assertIn("--facts and --source", r.stderr)

    def test_missing_facts_file(self):
        path = os.path.join(self.tmp, "missing.facts")
        r = run_daemon(["--facts", path])
        self.assertNotEqual(r.returncode, 0)
        lines = [l for l in r.stderr.splitlines() if l.strip()]
        self.assertEqual(len(lines), 1, r.stderr)
        self.assertIn(path, lines[0])
        self.assertIn("No such file", lines[0])
        self.assertNotIn("error(", lines[0])

    def test_decreasing_stamps_refused(self):
        path = self.write("dec.facts", "step(1.0, [object(a)]).\nstep(0.5, [object(a)]).\n")
        r = run_daemon(["--facts", path])
        self.assertNotEqual(r.returncode, 0)
        self.assertIn(f"{path}:2:", r.stderr)
        self.assertIn("earlier", r.stderr)

    def test_deep_fact_refused(self):
        path = self.write("deep.facts", "step(0.0, [object(" + "f(" * 100000 + "a" + ")" * 100000
                          + ")]).\n")
        r = run_daemon(["--facts", path])
        self.assertNotEqual(r.returncode, 0)
        self.assertNotEqual(r.returncode, -11, "SIGSEGV")
        self.assertIn(path, r.stderr)
        self.assertLess(len(r.stderr), 2000)

    def test_rule_directive_errors_name_file_and_directive(self):
        path = self.write("boom.pl", "ok(1).\n:- throw(boom).\n")
        r = run_daemon(["--rules", path])
        self.assertNotEqual(r.returncode, 0)
        self.assertIn(f"{path}:2", r.stderr)
        self.assertIn("throw(boom)", r.stderr)
        self.assertNotIn("Unknown message", r.stderr)
        path = self.write("bad_decl.pl", ":- dynamic 3.\n")
        r = run_daemon(["--rules", path])
        self.assertNotEqual(r.returncode, 0)
        self.assertIn(f"{path}:1", r.stderr)
        self.assertIn("dynamic", r.stderr)

    def test_long_facts_file(self):
        # 40,000 steps of 10 objects (about 16 MB): read a step at a time.
        path = os.path.join(self.tmp, "long.facts")
        n = 40000
        with open(path, "w") as f:
            for i in range(n):
                objs = ", ".join(f"object(o{k}), position(o{k}, {i % 7}.0, {k}.5, 0.25), "
                                 f"color(o{k}, c{(i + k) % 5})" for k in range(10))
                f.write(f"step({i * 0.1:.1f}, [{objs}]).\n")
        self.assertGreater(os.path.getsize(path), 10 << 20)
        with ScenekbDaemon(facts=path, startup_timeout=120) as d:
            c = RawMqi(d.port, d.password, timeout=30)
            deadline = time.time() + 180
            while time.time() < deadline:
                if now_of(c) >= n - 1:
                    break
                time.sleep(0.5)
            self.assertEqual(now_of(c), n - 1)
            self.assertTrue(d.alive())

    def test_facts_loop(self):
        path = self.write("three.facts", "step(0.0, [object(a)]).\nstep(0.1, [object(b)]).\n"
                          "step(0.2, [object(c)]).\n")
        with ScenekbDaemon(facts=path, rate=50, args=["--loop"]) as d:
            c = RawMqi(d.port, d.password, timeout=10)
            deadline = time.time() + 10
            now = -1
            while time.time() < deadline and now < 8:
                now = now_of(c)
                time.sleep(0.1)
            self.assertGreaterEqual(now, 8)
            # Stamps keep increasing across passes.
            reply = c.call("run((stamp(2, S2), stamp(5, S5), S5 > S2), -1).\n")
            self.assertIn(b'"functor":"true"', reply)


if __name__ == "__main__":
    unittest.main(verbosity=2)
