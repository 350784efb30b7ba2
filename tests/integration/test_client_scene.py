"""The scenekb CLI's watch and the planner example against a stock
library(mqi) server running the real KB schema (prolog/scene.pl: now/1,
can/1, wait_change/4,5), with commits made through tests/client/scene_fixture.pl."""
import os
import re
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.environ.get(
    "SCENEKB_SOURCE_DIR", os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))),
    "tests", "client"))
import client_support as cs  # noqa: E402

FIXTURE = os.path.join(cs.SOURCE_DIR, "tests", "client", "scene_fixture.pl")
STACKED = "[object(a), object(b), object(c), on(c, a), clear(c), clear(b), on_table(a), on_table(b)]"
UNSTACKED = "[object(a), object(b), object(c), clear(a), clear(b), clear(c), on_table(a), on_table(b), on_table(c)]"
ON_B = "[object(a), object(b), object(c), on(a, b), clear(a), clear(c), on_table(b), on_table(c)]"


def commit(srv, step, facts):
    r = cs.run_cli(["query", f"commit_state({step}, {facts})"], srv.port, srv.password)
    if r.returncode != 0:
        raise RuntimeError(f"commit failed: {r.stdout} {r.stderr}")


def test_watch(c, srv):
    env = dict(os.environ, SCENEKB_PASSWORD=srv.password)
    w = subprocess.Popen([cs.scenekb_cli(), "--port", str(srv.port), "watch", "on(X, Y)", "--count", "3"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    out = cs.LineReader(w)
    try:
        line = out.expect("= on(c,a)") or ""
        c.true("watch initial (real scene.pl): = line with step and stamp",
               re.fullmatch(r"= on\(c,a\)  % step \d+, stamp [\d.]+", line), line)
        commit(srv, 2, UNSTACKED)
        c.eq("watch removal", (out.expect("- on(c,a)") or "").split("  %")[0], "- on(c,a)")
        commit(srv, 3, UNSTACKED.replace("clear(a), ", ""))  # no on/2 change: nothing printed
        commit(srv, 4, ON_B)
        c.eq("watch addition", (out.expect("+ on(a,b)") or "").split("  %")[0], "+ on(a,b)")
        c.eq("watch exit", w.wait(timeout=15), 0)
        c.eq("watch stderr", w.stderr.read().decode(), "")
    finally:
        w.kill()
        w.wait()


def planner():
    p = cs.find_binary("example_planner_preconditions", ("examples",))
    if p is None:
        print("example_planner_preconditions not built")
        sys.exit(1)
    return p


def run_planner(srv, args, timeout=30):
    env = dict(os.environ, SCENEKB_PASSWORD=srv.password)
    return subprocess.run([planner(), "--port", str(srv.port)] + args, capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_planner(c, srv):
    commit(srv, 10, STACKED)
    r = run_planner(srv, ["--plan", "unstack(c, a), put(c), pick(a), stack(a, b), stack(b, b)"])
    c.eq("planner exit 1 when some fail", r.returncode, 1)
    lines = r.stdout.splitlines()
    c.eq("planner action lines", [l.split()[1] + " " + l.split()[2] for l in lines if l.startswith("[")],
         ["unstack(c,a) OK", "put(c) OK", "pick(a) FAIL", "stack(a,b) FAIL", "stack(b,b) FAIL"])
    c.true("planner names the failing precondition", "not: clear(a)" in r.stdout, r.stdout)
    c.true("planner names X \\== Y", "not: b \\== b" in r.stdout, r.stdout)
    c.true("planner summary", "2 of 5 actions executable" in r.stdout, r.stdout)
    r = run_planner(srv, ["--plan", "unstack(c, a), put(c)"])
    c.eq("planner exit 0 when all hold", r.returncode, 0)
    r = run_planner(srv, ["--plan", "fly(a)"])
    c.eq("planner unknown action exit 2", r.returncode, 2)
    # --wait: pick(a) fails now and holds once the KB shows c taken off a.
    env = dict(os.environ, SCENEKB_PASSWORD=srv.password)
    start = time.time()
    p = subprocess.Popen([planner(), "--port", str(srv.port), "--plan", "unstack(c, a), pick(a)", "--wait", "10"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(0.8)
    commit(srv, 11, UNSTACKED)
    out, err = p.communicate(timeout=20)
    elapsed = time.time() - start
    c.eq("planner --wait follows the KB", (p.returncode, "[2] pick(a)" in out and "OK" in out.splitlines()[1]),
         (0, True))
    c.true("planner --wait blocked until the commit", 0.7 < elapsed < 8, f"{elapsed:.2f}s {out} {err}")
    # --record (stock mqi has no roles, so it is allowed here).
    r = run_planner(srv, ["--plan", "pick(a)", "--record"])
    q = cs.run_cli(["query", "executed(pick(a), T, O)"], srv.port, srv.password)
    c.eq("planner --record", q.stdout, "T = 11,\nO = success.\n")


def main():
    c = cs.Checker()
    with cs.StockMqi(consult=[FIXTURE]) as srv:
        commit(srv, 1, STACKED)
        for t in (test_watch, test_planner):
            print("--", t.__name__)
            t(c, srv)
    c.finish()


if __name__ == "__main__":
    main()
