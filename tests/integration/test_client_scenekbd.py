"""The scenekb CLI, console, Prolog client and planner example against a real
scenekbd replaying examples/facts/blocks.facts (final step: b on c, a and c
on the table)."""
import json
import os
import re
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE_DIR = os.environ.get("SCENEKB_SOURCE_DIR", os.path.dirname(os.path.dirname(HERE)))
sys.path.insert(0, os.path.join(SOURCE_DIR, "tests", "client"))
sys.path.insert(0, HERE)
import client_support as cs  # noqa: E402
from scenekb_daemon import ScenekbDaemon  # noqa: E402

FACTS = "examples/facts/blocks.facts"
PROLOG_CLIENT = os.path.join(SOURCE_DIR, "client", "prolog", "scenekb_client")


def test_cli(c, d):
    r = cs.run_cli(["query", "on(X, Y)"], d.port, d.password)
    c.eq("query on/2", (r.stdout, r.returncode), ("X = b,\nY = c.\n", 0))
    r = cs.run_cli(["query", "color(O, C), O \\== b"], d.port, d.password)
    c.eq("query two solutions", r.stdout, "O = a,\nC = red ;\nO = c,\nC = yellow.\n")
    r = cs.run_cli(["query", "--json", "color(b, C), size(b, X, _, _)"], d.port, d.password)
    c.eq("query --json", (json.loads(r.stdout) if r.returncode == 0 else r.stderr),
         {"result": "true", "solutions": [{"C": "green", "X": 0.05}]})
    r = cs.run_cli(["query", "on(a, _)"], d.port, d.password)
    c.eq("query false", (r.stdout, r.returncode), ("false.\n", 1))
    r = cs.run_cli(["query", "now(T), integer(T)"], d.port, d.password)
    c.eq("now/1 exists", r.returncode, 0)
    for goal in ("shell(ls)", "assertz(on(a, b))", "halt"):
        r = cs.run_cli(["query", goal], d.port, d.password)
        c.eq(f"unsafe {goal} refused with exit 2", r.returncode, 2)
        c.true(f"unsafe {goal} names an error", "ERROR" in r.stderr or "scenekb:" in r.stderr, r.stderr)
    r = cs.run_cli(["query", "on(X, Y)"], d.port, d.password)
    c.eq("KB unchanged, server alive", r.stdout, "X = b,\nY = c.\n")
    r = cs.run_cli(["query", "true"], d.port, "wrong-password")
    c.eq("wrong password exit 2", r.returncode, 2)
    c.true("wrong password named", "authentication failed" in r.stderr, r.stderr)
    r = cs.run_cli(["query", "atom_length(a, b)"], d.port, d.password)
    c.true("exception as swipl prints it",
           r.returncode == 2 and "Type error: `integer' expected, found `b'" in r.stderr, r.stderr)


def test_console(c, d):
    r = cs.run_cli(["console"], d.port, d.password,
                   stdin_text="color(O,\n  C).\nstack_of(b, S).\nhalt.\n")
    c.eq("console exit", r.returncode, 0)
    c.true("console multi-line, all answers when piped",
           "O = a,\nC = red ;\nO = b,\nC = green ;\nO = c,\nC = yellow.\n" in r.stdout, r.stdout)


def test_prolog_client(c, d):
    goal = (f"use_module('{PROLOG_CLIENT}'), "
            f"scenekb_connect([port({d.port}), password('{d.password}')], C), "
            "findall(X-Y, remote(C, on(X, Y)), L), print(L), nl, "
            "findall(A, remote(C, can(A)), As), msort(As, S), print(S), nl, "
            "catch(remote(C, shell(ls)), E, (print(refused), nl)), "
            "scenekb_close(C)")
    r = subprocess.run([cs.SWIPL, "-q", "-g", goal, "-t", "halt"], capture_output=True, text=True, timeout=60)
    lines = r.stdout.splitlines()
    c.eq("prolog client on/2", lines[:1], ["[b-c]"])
    c.true("prolog client can/1", len(lines) > 1 and "unstack(b,c)" in lines[1] and "pick(a)" in lines[1],
           r.stdout + r.stderr)
    c.true("prolog client unsafe goal raises", "refused" in r.stdout, r.stdout + r.stderr)


def test_planner(c, d):
    p = cs.find_binary("example_planner_preconditions", ("examples",))
    env = dict(os.environ, SCENEKB_PASSWORD=d.password)
    r = subprocess.run([p, "--port", str(d.port), "--plan", "pick(a), unstack(b, c), stack(b, a), stack(a, c)"],
                       capture_output=True, text=True, timeout=60, env=env)
    c.eq("planner exit 1", r.returncode, 1)
    status = [l.split()[2] for l in r.stdout.splitlines() if l.startswith("[")]
    c.eq("planner statuses", status, ["OK", "OK", "OK", "FAIL"])
    c.true("planner names clear(c)", "not: clear(c)" in r.stdout, r.stdout + r.stderr)


def test_watch_replay(c):
    with ScenekbDaemon(facts=FACTS, rate=3) as d:
        env = dict(os.environ, SCENEKB_PASSWORD=d.password)
        try:
            r = subprocess.run([cs.scenekb_cli(), "--port", str(d.port), "watch", "on(X, Y)", "--count", "1"],
                               capture_output=True, text=True, timeout=30, env=env)
            c.true("watch sees on(b,c) during the replay, with step and stamp",
                   r.returncode == 0 and
                   re.fullmatch(r"[+=] on\(b,c\)  % step \d+, stamp 1\.0\n", r.stdout), r.stdout)
            r = subprocess.run([cs.scenekb_cli(), "--port", str(d.port), "watch", "on(a, c)",
                                "--count", "1", "--timeout", "1"],
                               capture_output=True, text=True, timeout=30, env=env)
            c.eq("watch --timeout ends it; --count not reached exits 1", (r.stdout, r.returncode),
                 ("", 1))
        except subprocess.TimeoutExpired:
            c.true("watch sees on(b,c) during the replay", False, "timed out")


def test_unix(c):
    with ScenekbDaemon(facts=FACTS, unix=True) as d:
        r = cs.run_cli(["--unix", d.unix_socket, "query", "on(X, Y)"], d.port, d.password)
        c.eq("query over the Unix socket", (r.stdout, r.returncode), ("X = b,\nY = c.\n", 0))


def main():
    c = cs.Checker()
    with ScenekbDaemon(facts=FACTS) as d:
        for t in (test_cli, test_console, test_prolog_client, test_planner):
            print("--", t.__name__)
            t(c, d)
        if not d.alive():
            c.true("daemon still alive", False, d.log())
    print("-- test_watch_replay")
    test_watch_replay(c)
    print("-- test_unix")
    test_unix(c)
    c.finish()


if __name__ == "__main__":
    main()
