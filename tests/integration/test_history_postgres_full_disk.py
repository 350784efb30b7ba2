"""The disk of a fleet's PostgreSQL history fills up mid-run.

The test's PostgreSQL server (test_history_postgres.Cluster: initdb into a temp
folder as `nobody`, 127.0.0.1 only, stopped by pid) runs with a file size limit
(RLIMIT_FSIZE 24 MB, SIGXFSZ ignored: extending a table past it fails as on a
full disk, "could not extend file"). A scenekbd (--history URL --robot r,
--history-window 40) replays facts with long atoms at 200 steps/s into it:
  - once a table reaches the limit, now/1 stops advancing and the log names the
    store and the rejected step;
  - the daemon stays up and answers: the last committed step's state, an old
    step from the database, a second client within 1 s;
  - the server is restarted without the limit (the disk freed): commits resume
    by themselves while the replay goes on;
  - every stored step answers state_at/2 as generated; a daemon restarted on
    the database starts at the last stored step with its beliefs.
Skipped (exit 77) as test_history_postgres is. Everything started is stopped by pid.
"""
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from test_history_postgres import fleet_test, now, state  # noqa: E402

N_STEPS = 8000
RATE = 200
WINDOW = 40
LIMIT = 24 << 20  # > one 16 MB WAL segment: the tables fill first
PAD = "x" * 200


def facts_at(k):
    """40 objects whose long color atoms all change every step (~12 KB of intervals a step)."""
    return sorted([f"object(o{i})" for i in range(40)] + [f"color(o{i},c{PAD}{k})" for i in range(40)])


def run(cluster, work, check):
    daemon = None
    try:
        cluster.stop()
        cluster.run(file_size_limit=LIMIT)
        url = cluster.url("fleet")
        os.makedirs(os.path.join(work, "in"), exist_ok=True)
        facts = os.path.join(work, "in", "r.facts")
        with open(facts, "w") as f:
            for k in range(N_STEPS):
                f.write(f"step({k * 0.005:.3f}, [{', '.join(facts_at(k))}]).\n")
        daemon = ScenekbDaemon(facts=facts, rate=RATE,
                               args=["--history", url, "--robot", "r", "--history-window", str(WINDOW)])
        daemon.start()
        with daemon.mqi() as m, m.create_thread() as kb:
            deadline, stuck, last = time.time() + 60, None, -1
            while time.time() < deadline:  # until now/1 stands still for 1.5 s
                t = now(kb)
                if t == last and stuck and time.time() - stuck > 1.5:
                    break
                if t != last:
                    last, stuck = t, time.time()
                time.sleep(0.1)
            full_at = now(kb)
            check(0 < full_at < N_STEPS - 1000, f"commits stop when the disk is full (at step {full_at})")
            log = daemon.log()
            check("could not extend" in log and "fleet" in log and f"step {full_at + 1}" in log,
                  "the log names the store, the cause and the rejected step: "
                  + " | ".join(line for line in log.splitlines() if "extend" in line)[:300])
            check(daemon.alive(), "the daemon stays up")
            check(state(kb, full_at) == facts_at(full_at), "the last committed step's state is served")
            check(state(kb, 20) == facts_at(20), "an old step is answered from the database")
            t0 = time.time()
            with daemon.mqi() as m2, m2.create_thread() as kb2:
                check(now(kb2) == full_at and time.time() - t0 < 1.0, "a second client within 1 s")

            cluster.stop()
            cluster.run()  # the disk freed
            resumed = daemon.wait_for_step(full_at + 100, timeout=60)
            check(resumed >= full_at + 100, f"commits resume once there is room ({full_at} -> {resumed})")
            check("resum" in daemon.log().lower(), "the log says commits resumed")
            stored = [int(x) for x in cluster.psql(
                "fleet", "SELECT string_agg(step::text, ',' ORDER BY step) FROM steps "
                f"WHERE robot = 'r' AND step <= {now(kb)}").split(",")]
            probes = [k for k in stored if k % 131 == 0 or k in (full_at, stored[-1])]
            probes += [k for k in stored if k > full_at][:1]
            bad = [k for k in probes if state(kb, k) != facts_at(k)]
            check(not bad, f"{len(probes)} stored steps before and after answer state_at/2 as "
                  f"generated; wrong: {bad[:5]}")
        daemon.stop()
        daemon = None
        last = int(cluster.psql("fleet", "SELECT max(step) FROM steps WHERE robot = 'r'"))
        with ScenekbDaemon(args=["--history", url, "--robot", "r", "--history-window", str(WINDOW)]) as d, \
                d.mqi() as m, m.create_thread() as kb:
            check(now(kb) == last and state(kb, last) == facts_at(last),
                  f"a restarted daemon starts at the last stored step {last} with its beliefs")
    finally:
        if daemon is not None:
            daemon.stop()


def main():
    fleet_test("scenekb_integ_pgfull_", run)


if __name__ == "__main__":
    main()
