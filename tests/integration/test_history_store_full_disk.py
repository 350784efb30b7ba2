"""A full disk stops commits with a logged error; queries keep being served
(issue 17, issue 21).

The disk is made "full" for the daemon alone: it is started with a file size
limit (ulimit -f, 1 MB; SIGXFSZ ignored, so a write past it fails with
EFBIG as it would with ENOSPC) and replays a facts file into --data-dir. Once
the store's WAL reaches the limit:
  - now/1 stops advancing and the log names the store and the rejected steps,
  - the daemon stays up and answers: now/1, state_at/2 of the last step,
    history of an old step, and a second client within 1 s,
  - after it is stopped, the store passes integrity_check and a daemon
    without the limit resumes at the last step it committed, which holds
    every fact the generator says.
"""
import os
import sqlite3
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import Checks, ScenekbDaemon, find_scenekbd, remove_work_dir, report  # noqa: E402

LIMIT = 1 << 20
N_STEPS = 4000


def facts_at(k):
    f = ["object(a)", "object(b)", "object(c)"]
    f.append("on(a,b)" if (k // 10) % 2 else "on_table(a)")
    f += [f"position({o},{(k + i) % 50 / 100:.2f},0.5,0.25)" for i, o in enumerate("abc")]
    return f


def main():
    work = tempfile.mkdtemp(prefix="scenekb_integ_full_")
    failures = []

    check = Checks(failures)
    try:
        facts = os.path.join(work, "run.facts")
        with open(facts, "w") as out:
            for k in range(N_STEPS):
                out.write(f"step({k * 0.05:.2f}, [{', '.join(facts_at(k))}]).\n")
        data_dir = os.path.join(work, "kb")
        # The limit and the ignored SIGXFSZ for the daemon alone: a wrapper
        # that sets both and execs it (Popen would reset SIGXFSZ itself).
        real = find_scenekbd()
        wrapper = os.path.join(work, "scenekbd-limited")
        with open(wrapper, "w") as out:
            out.write(f"#!/bin/sh\ntrap '' XFSZ\nulimit -f {LIMIT // 1024}\n"
                      f"exec '{real}' \"$@\"\n")
        os.chmod(wrapper, 0o755)
        os.environ["SCENEKBD"] = wrapper
        d = ScenekbDaemon(facts=facts, rate=200,
                          args=["--data-dir", data_dir, "--fsync-every", "10"])
        try:
            d.start()
        finally:
            del os.environ["SCENEKBD"]
        try:
            with d.mqi() as mqi, mqi.create_thread() as kb:
                deadline = time.time() + 40
                last, since = -2, time.time()
                while time.time() < deadline:
                    now = kb.query("now(T)")[0]["T"]
                    if now != last:
                        last, since = now, time.time()
                    elif time.time() - since > 1.5:
                        break
                    time.sleep(0.05)
                stuck = last
                check(0 < stuck < N_STEPS - 1,
                      f"commits stopped at step {stuck} of {N_STEPS} (the disk is full)")
                log = d.log()
                check("step rejected" in log and "scenekb.db" in log,
                      "the log names the store and the rejected steps: " +
                      next((ln for ln in log.splitlines() if "rejected" in ln), "(none)")[:200])
                check(d.alive(), "the daemon is still running")
                ans = kb.query(f"state_at({stuck}, Fs), maplist(term_to_atom, Fs, As)")
                check(ans and sorted(ans[0]["As"]) == sorted(facts_at(stuck)),
                      f"state_at({stuck}) is served and right")
                ans = kb.query("holds_at(on(a,b), 15)")
                check(ans is True, "holds_at(on(a,b), 15) is served (true)")
                t0 = time.time()
                with d.mqi() as mqi2, mqi2.create_thread() as kb2:
                    n2 = kb2.query("now(T)")[0]["T"]
                check(n2 == stuck and time.time() - t0 < 1.0,
                      f"a second client is answered in {time.time() - t0:.2f} s")
        finally:
            d.stop()
        db = sqlite3.connect(os.path.join(data_dir, "scenekb.db"))
        result = db.execute("PRAGMA integrity_check").fetchall()
        stored = db.execute("SELECT max(step) FROM steps").fetchone()[0]
        db.close()
        check(result == [("ok",)], f"integrity_check: {result}")
        check(stored == stuck, f"the store's last step {stored} is the last one served {stuck}")
        with ScenekbDaemon(args=["--data-dir", data_dir]) as d2, d2.mqi() as mqi, \
                mqi.create_thread() as kb:
            now = kb.query("now(T)")[0]["T"]
            ans = kb.query(f"state_at({now}, Fs), maplist(term_to_atom, Fs, As)")
            check(now == stuck and ans and sorted(ans[0]["As"]) == sorted(facts_at(now)),
                  f"a restart without the limit resumes at step {now} with its beliefs")
    finally:
        remove_work_dir(work)
    report(failures)


if __name__ == "__main__":
    main()
