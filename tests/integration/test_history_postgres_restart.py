"""The PostgreSQL server of a fleet's history goes away and comes back mid-run.

A scenekbd (--history URL --robot r, --history-window 40) replays a generated
facts file at 100 steps/s into a real PostgreSQL server started by the test
(test_history_postgres.Cluster: initdb into a temp folder as `nobody`, 127.0.0.1
only, stopped by pid). While it runs:
  - a step older than the window is answered from the database;
  - the server is stopped (fast shutdown): commits fail with a logged error, the
    daemon keeps serving current beliefs over MQI, now/1 stops advancing, and a
    query that needs the database gets an error, not a hang or a crash;
  - the server is started again: commits resume by themselves (logged), now/1
    advances, the store's reader connections reconnect, and every step in the
    database answers state_at/2 as the generator says, before and after the
    outage, whether in memory or in the store;
  - a restarted daemon (no source) on the database has the last committed
    step's beliefs and the same history answers.
Skipped (exit 77) as test_history_postgres is. Everything started is stopped by pid.
"""
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from test_history_postgres import fleet_test, now, state  # noqa: E402

N_STEPS = 3000
RATE = 100
WINDOW = 40


def facts_at(k):
    """a moves every 5 steps; a is on b in [100, 400) and again from 1500 on; c comes at 2000."""
    facts = ["object(a)", "object(b)", "on_table(b)", f"position(a,{(k // 5) % 50},0,0)"]
    facts += ["on(a,b)"] if 100 <= k < 400 or k >= 1500 else ["on_table(a)", "clear(b)"]
    facts.append("clear(a)")
    if k >= 2000:
        facts.append("object(c)")
    return sorted(facts)


def run(cluster, work, check):
    daemon = None
    try:
        url = cluster.url("fleet")
        os.makedirs(os.path.join(work, "in"), exist_ok=True)
        facts = os.path.join(work, "in", "r.facts")
        with open(facts, "w") as f:
            for k in range(N_STEPS):
                f.write(f"step({k * 0.01:.2f}, [{', '.join(facts_at(k))}]).\n")
        daemon = ScenekbDaemon(facts=facts, rate=RATE,
                               args=["--history", url, "--robot", "r", "--history-window", str(WINDOW),
                                     "--query-timeout", "20"])
        daemon.start()
        check(daemon.wait_for_step(300, timeout=60) >= 300, "the replay is running into PostgreSQL")
        with daemon.mqi() as m, m.create_thread() as kb:
            check(state(kb, 150) == facts_at(150), "step 150, older than the window, from the database")

            cluster.stop()
            down_at = time.time()
            time.sleep(1.0)
            t1 = now(kb)
            time.sleep(1.5)
            t2 = now(kb)
            check(t1 == t2 and t1 < N_STEPS - 1, f"no step is committed while the server is down ({t1}, {t2})")
            check(kb.query("object(a)") is not False and kb.query("position(a, _, _, _)") is not False,
                  "current beliefs are served while the server is down")
            t0 = time.time()
            try:
                kb.query("state_at(150, _)")
                old = "answered"
            except Exception as e:  # noqa: BLE001
                old = str(e)
            check("history_store_error" in old and time.time() - t0 < 10,
                  f"a query that needs the database gets its error: {old[:160]}")
            log = daemon.log()
            check("commit" in log.lower() and "fleet" in log,
                  "the failing commits are logged, naming the store: "
                  + " | ".join(line for line in log.splitlines() if "commit" in line.lower())[:300])
            check(daemon.alive() and time.time() - down_at < 30, "the daemon lives through the outage")

            cluster.run()
            resumed = daemon.wait_for_step(t2 + 200, timeout=60)
            check(resumed >= t2 + 200, f"commits resume when the server is back ({t2} -> {resumed})")
            check("resum" in daemon.log().lower(), "the log says commits resumed")
            check(state(kb, 150) == facts_at(150),
                  "the store's reader reconnects: step 150 answered from the database again")
            resumed_now = now(kb)
            stored = [int(x) for x in cluster.psql(
                "fleet", "SELECT string_agg(step::text, ',' ORDER BY step) FROM steps "
                f"WHERE robot = 'r' AND step <= {resumed_now}").split(",")]
            gap = [k for k in range(stored[0], stored[-1] + 1) if k not in set(stored)]
            check(len(gap) > 0, f"the steps of the outage are not in the database ({len(gap)} missing)")
            # every 97th, the last before the outage, the first after it, the
            # first out of the window and the last
            first_after = gap[-1] + 1 if gap else t2
            probes = [k for k in stored if k % 97 == 0 or k in (t2, first_after, stored[-1])]
            probes.append(max(k for k in stored if k < resumed_now - WINDOW))
            bad = [k for k in probes if state(kb, k) != facts_at(k)]
            check(not bad, f"{len(probes)} stored steps, before and after the outage, in memory and "
                  f"in the store, answer state_at/2 as generated; wrong: {bad[:5]}")
        daemon.stop()
        daemon = None
        last = int(cluster.psql("fleet", "SELECT max(step) FROM steps WHERE robot = 'r'"))
        with ScenekbDaemon(args=["--history", url, "--robot", "r", "--history-window", str(WINDOW)]) as d, \
                d.mqi() as m, m.create_thread() as kb:
            check(now(kb) == last, f"a restarted daemon starts at the last stored step {last}")
            check(state(kb, last) == facts_at(last), "with its beliefs")
            got = {k: state(kb, k) for k in probes}
            bad = [k for k in probes if got[k] != facts_at(k)]
            check(not bad, "and the same history answers; wrong: "
                  + "; ".join(f"{k}: {got[k]} vs {facts_at(k)}" for k in bad[:2]))
    finally:
        if daemon is not None:
            daemon.stop()


def main():
    fleet_test("scenekb_integ_pgrestart_", run)


if __name__ == "__main__":
    main()
