"""scenekbd's answer cache (run/2 replies of goals proven pure, reused until
the KB changes) never serves a stale or impure answer.

  1. While --facts --rate 50 commits a step every 20 ms, a read client asks
     the same pure goal `now(N), position(a, X, _, _)` back to back: every
     answer must be of ONE step (N - X is the same in all; step K of the
     generated file puts a at x = K) and the answers must follow the
     commits (many distinct steps, the last one once the replay is done).
     The admin role reads the cache counters: the goal was served from the
     cache (hits > 0), so this tests the cache and not only Prolog.
  2. Impure goals are never cached: `X is random(1000000000)` and
     `random(X)` give fresh answers every time and add no cache entry.
  3. A write-role record_executed/3 changes the answer of a cached
     `executed(A, T, O)` at once (no commit involved).
  4. run_async(Goal, -1, false) hands out one solution per async_result/1,
     all from one step, even with commits between the fetches.
  5. --no-answer-cache: the same repeated goal is never served from the
     cache (hits stay 0).
"""
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from raw_mqi import RawMqi  # noqa: E402

STEPS = 150
RATE_HZ = 50  # 3 s of commits


class Raw(RawMqi):
    """Exact command texts, replies as parsed JSON."""

    def __init__(self, port, password):
        super().__init__(port, password, timeout=10)
        r = self.auth_reply  # parsed by call() below
        assert r["functor"] == "true", r

    def call(self, text):
        return json.loads(super().call(text))

    def run(self, goal):
        return self.call(f"run(({goal}), -1).\n")

    def close(self):
        self.call("close.\n")
        self.s.close()


def bindings(reply):
    """[{name: value}] of a true([[...]]) reply, [] for false."""
    if reply == "false":
        return []
    assert isinstance(reply, dict) and reply["functor"] == "true", reply
    return [{b["args"][0]: b["args"][1] for b in answer} for answer in reply["args"][0]]


def stats(admin):
    [b] = bindings(admin.run("scenekb_mqi:answer_cache_stats(H, M, I)"))
    return b["H"], b["M"], b["I"]


def write_facts(path):
    with open(path, "w") as f:
        for k in range(STEPS):
            facts = [f"object(o{i})" for i in range(1, 4)] + ["object(a)"]
            facts += [f"position(o{i}, {k}, 0, 0)" for i in range(1, 4)]
            facts += [f"position(a, {k}, 0, 0)"]
            f.write(f"step({k * 0.02:.2f}, [{', '.join(facts)}]).\n")


def check_follows_commits(daemon, admin):
    c = Raw(daemon.port, daemon.password)
    seen, offsets = set(), set()
    h0, _, _ = stats(admin)
    deadline = time.time() + 10
    last = None
    while time.time() < deadline:
        [b] = bindings(c.run("now(N), position(a, X, _, _)"))
        offsets.add(b["N"] - b["X"])
        seen.add(b["X"])
        last = b["X"]
        if last == STEPS - 1:
            break
    assert len(offsets) == 1, f"answers mixing steps: N - X took {sorted(offsets)}"
    assert last == STEPS - 1, f"never saw the last step ({last})"
    assert len(seen) >= 20, f"answers did not follow the commits: {len(seen)} distinct steps"
    # After the replay: repeated queries are answered from the cache.
    for _ in range(20):
        [b] = bindings(c.run("now(N), position(a, X, _, _)"))
        assert b["X"] == STEPS - 1, b
    h1, _, _ = stats(admin)
    assert h1 - h0 >= 19, f"cache hits {h0} -> {h1}: the cache was not used"
    print(f"ok   pure goal followed {len(seen)} steps, N - X constant, {h1 - h0} cache hits")
    c.close()


def check_impure(daemon, admin):
    c = Raw(daemon.port, daemon.password)
    for goal in ["X is random(1000000000)", "random(X)"]:
        _, _, i0 = stats(admin)
        values = [bindings(c.run(goal))[0]["X"] for _ in range(20)]
        _, _, i1 = stats(admin)
        assert len(set(values)) == len(values), f"{goal}: repeated answers {values}"
        assert i1 == i0, f"{goal}: {i1 - i0} cache entries added"
        print(f"ok   {goal}: 20 fresh answers, not cached")
    c.close()


def check_write_invalidates(daemon, admin):
    reader = Raw(daemon.port, daemon.password)
    writer = Raw(daemon.port, daemon.write_password)
    assert bindings(reader.run("executed(A, T, O)")) == []
    assert bindings(reader.run("executed(A, T, O)")) == []  # now cached
    r = writer.run("record_executed(pick(a), 7, success)")
    assert r["functor"] == "true", r
    got = bindings(reader.run("executed(A, T, O)"))
    assert got == [{"A": {"args": ["a"], "functor": "pick"}, "T": 7, "O": "success"}], got
    print("ok   record_executed/3 (write role) changed a cached answer at once")
    reader.close()
    writer.close()


def check_async_one_step(daemon):
    c = Raw(daemon.port, daemon.password)
    for _ in range(5):
        assert c.call("run_async(position(O, X, _, _), -1, false).\n")["functor"] == "true"
        xs = []
        while True:
            r = c.call("async_result(-1).\n")
            if r.get("functor") == "exception":
                assert r["args"] == ["no_more_results"], r
                break
            [b] = bindings(r)
            xs.append(b["X"])
            time.sleep(0.025)  # a commit lands between two fetches
        assert len(xs) == 4 and len(set(xs)) == 1, f"run_async answers from several steps: {xs}"
    print("ok   run_async(..., false): one solution per async_result, all of one step")
    c.close()


def check_disabled(facts):
    with ScenekbDaemon(facts=facts, admin=True, args=["--no-answer-cache", "--quiet"]) as d:
        admin = Raw(d.port, d.admin_password)
        c = Raw(d.port, d.password)
        for _ in range(10):
            assert len(bindings(c.run("position(O, X, _, _)"))) == 4
        h, m, i = stats(admin)
        assert h == 0 and i == 0, (h, m, i)
        print("ok   --no-answer-cache: no hits, no entries")
        c.close()
        admin.close()


def main():
    tmp = tempfile.mkdtemp(prefix="answer_cache_")
    facts = os.path.join(tmp, "steps.facts")
    write_facts(facts)
    with ScenekbDaemon(facts=facts, rate=RATE_HZ, write=True, admin=True,
                       args=["--quiet"]) as d:
        admin = Raw(d.port, d.admin_password)
        check_async_one_step(d)
        check_follows_commits(d, admin)
        check_impure(d, admin)
        check_write_invalidates(d, admin)
        admin.close()
    check_disabled(facts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
