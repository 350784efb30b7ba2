"""A fleet's history in PostgreSQL (--history URL --robot NAME), against a real server.

The test initdb's a cluster into a temp folder (as `nobody` when run as root:
postgres refuses root), starts postgres on a free port on 127.0.0.1 only
(socket in the temp folder), creates database `fleet`, then:
  - two scenekbd, --robot a and --robot b, replay different generated facts
    files (--rate 0) into it with --history-window 8, so most of each history
    is answered from the database; each records one execution (write role);
  - a third scenekbd replays robot a's file into SQLite (--data-dir, same
    window) and a fourth keeps it all in memory (no store): holds/3 (all,
    a pattern, a ground fact), holds_at/2 (ground and not), state_at/2 and
    stamp/2 answer the same on all three, and as the generator says;
  - robot a restarted from the database (no source) answers the same and
    still has its execution; robot b's rows never show up in a's answers;
  - `scenekb export --history URL --aleph DIR` writes both robots' episodes,
    `--robots b` only b's, with the contexts the generator says;
  - bad input: a database with a `steps` table that is not ours is refused
    with an error naming it and left untouched; --history without --robot, or
    of a folder, is refused.
Skipped (exit 77) when scenekbd was built without SCENEKB_POSTGRES or no
PostgreSQL server binaries are installed (/usr/lib/postgresql/*/bin).
Everything started is stopped by pid.
"""
import glob
import os
import pwd
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import (Checks, ScenekbDaemon, find_binary, find_scenekbd, remove_work_dir,  # noqa: E402
                            report)

N_STEPS = 60
WINDOW = 8
# Robot b's history is longer, past two of the store's checkpoints (every 1024
# steps: 0, 1024, 2048), so the export's context of its execution at
# B_LATE_STEP is read from the checkpoint at 2048 plus what changed since.
B_STEPS = 2200
B_LATE_STEP = 2100


def skip(why):
    print(f"SKIP: {why}")
    sys.exit(77)


def facts_at(robot, k):
    """Robot a stacks a on b for k in [10, 30), b is stable 3 steps in 7 and moves every 10;
    robot b has c on d for k in [5, 20)."""
    if robot == "a":
        facts = ["object(a)", "object(b)", "color(a,red)", "color(b,green)"]
        facts += ["on(a,b)", "clear(a)"] if 10 <= k < 30 else ["on_table(a)", "clear(a)", "clear(b)"]
        facts.append("on_table(b)")
        facts.append(f"position(b,{(k // 10) / 10:.1f},0.25,0.001)")  # floats through the store
        if k % 7 < 3:
            facts.append("stable(b)")
    else:
        # Late on, c is on d again from 1500 (before the checkpoint at 2048:
        # in it), near(c,d) holds until 2060 (in it, gone by 2100), e appears
        # at 2050 and stable(d) flips every few steps (after it).
        facts = ["object(c)", "object(d)", "color(c,blue)"]
        facts += ["on(c,d)"] if 5 <= k < 20 or 1500 <= k < 2150 else ["on_table(c)"]
        facts.append("on_table(d)")
        if 1000 <= k < 2060:
            facts.append("near(c,d)")
        if k >= 2050:
            facts.append("object(e)")
        if k >= 1000 and k % 7 < 3:
            facts.append("stable(d)")
    return sorted(facts)


def write_facts(path, robot):
    with open(path, "w") as f:
        for k in range(N_STEPS if robot == "a" else B_STEPS):
            f.write(f"step({k * 0.1:.1f}, [{', '.join(facts_at(robot, k))}]).\n")


def pg_bin_dir():
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if all(os.path.exists(os.path.join(d, b)) for b in ("initdb", "postgres", "pg_isready", "psql")):
            return d
    return None


def built_with_postgres():
    build = os.environ.get("SCENEKB_BINARY_DIR") or os.path.dirname(os.path.dirname(find_scenekbd()))
    try:
        with open(os.path.join(build, "CMakeCache.txt")) as f:
            return "SCENEKB_POSTGRES:BOOL=ON" in f.read()
    except OSError:
        return False


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """A throwaway PostgreSQL server: initdb into work/pg, listening on 127.0.0.1 only."""

    def __init__(self, bindir, work):
        self.bindir, self.work = bindir, work
        self.port = free_port()
        self.proc = None
        self.user_kw = {}
        if os.geteuid() == 0:  # postgres will not run as root
            pw = pwd.getpwnam("nobody")
            self.user_kw = {"user": pw.pw_uid, "group": pw.pw_gid, "extra_groups": []}
            os.chown(work, pw.pw_uid, pw.pw_gid)

    def bin(self, name):
        return os.path.join(self.bindir, name)

    def start(self):
        """initdb, then run the server."""
        subprocess.run([self.bin("initdb"), "-D", os.path.join(self.work, "pg"), "-U", "scenekb",
                        "--auth=trust", "-E", "UTF8", "--no-sync"], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=self.work,
                       **self.user_kw)
        return self.run()

    def run(self, file_size_limit=None):
        """Starts the server on the initdb'd folder (again after stop()), waits until it is ready.

        file_size_limit: bytes no file of the server may grow past (RLIMIT_FSIZE, SIGXFSZ
        ignored, so a write past it fails as on a full disk)."""
        pgdata = os.path.join(self.work, "pg")
        self.log = open(os.path.join(self.work, "postgres.log"), "ab")

        def limit():
            if file_size_limit:
                signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # inherited through exec
                resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))
        self.proc = subprocess.Popen(
            [self.bin("postgres"), "-D", pgdata, "-p", str(self.port), "-c",
             "listen_addresses=127.0.0.1", "-k", self.work, "-c", "fsync=off"],
            stdout=self.log, stderr=subprocess.STDOUT, cwd=self.work, preexec_fn=limit,
            **self.user_kw)
        deadline = time.time() + 30
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError("postgres exited: " + open(self.log.name).read())
            if subprocess.run([self.bin("pg_isready"), "-q", "-h", "127.0.0.1", "-p",
                               str(self.port)]).returncode == 0:
                return self
            time.sleep(0.1)
        raise RuntimeError("postgres did not start in 30 s")

    def createdb(self, name):
        subprocess.run([self.bin("createdb"), "-h", "127.0.0.1", "-p", str(self.port), "-U",
                        "scenekb", name], check=True)

    def url(self, db):
        return f"postgresql://scenekb@127.0.0.1:{self.port}/{db}"

    def psql(self, db, sql):
        r = subprocess.run([self.bin("psql"), "-X", "-At", "-v", "ON_ERROR_STOP=1", "-d",
                            self.url(db), "-c", sql], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"psql {sql}: {r.stderr}")
        return r.stdout.strip()

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # fast shutdown
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None


def now(kb):
    """now/1 of a client's KB."""
    return kb.query("now(T)")[0]["T"]


def state(kb, t):
    """state_at(t) as sorted fact texts, None when it fails."""
    ans = kb.query(f"state_at({t}, Fs), maplist(term_to_atom, Fs, L)")
    return sorted(ans[0]["L"]) if ans else None


def history_answers(kb, first):
    """The history as the predicates answer it, as comparable Python data."""
    def q(goal, key="L"):
        ans = kb.query(goal)
        return ans[0][key] if ans else None
    out = {
        "now": q("now(T)", "T"),
        "holds": sorted(q("findall(A, (holds(X, F, T), term_to_atom(X-F-T, A)), L)")),
        "holds_pattern": sorted(q("findall(A, (holds(on(X, Y), F, T), "
                                  "term_to_atom(on(X, Y)-F-T, A)), L)")),
        "holds_ground": q("findall(A, (holds(on_table(b), F, T), term_to_atom(F-T, A)), L)"),
        "stamps": q("findall(A, (stamp(T, S), term_to_atom(T-S, A)), L)"),
    }
    for k in (0, 3, 9, 10, 12, 29, 30, 40, N_STEPS - WINDOW - 1, N_STEPS - 2):
        t = first + k
        out[f"state_at {k}"] = q(f"state_at({t}, Fs), maplist(term_to_atom, Fs, L)")
        out[f"holds_at {k}"] = sorted(q(f"findall(A, (holds_at(X, {t}), term_to_atom(X, A)), L)"))
        out[f"holds_at on(a,b) {k}"] = kb.query(f"holds_at(on(a,b), {t})") is not False
    return out


def fleet_test(prefix, body):
    """The frame of a test against a throwaway PostgreSQL server: skips (exit 77) without
    the server binaries or a SCENEKB_POSTGRES build; else initdb's and starts one, creates
    database `fleet`, runs body(cluster, work, check), stops the server by pid, removes
    the work folder and reports the checks."""
    bindir = pg_bin_dir()
    if not bindir:
        skip("no PostgreSQL server binaries (/usr/lib/postgresql/*/bin/initdb, postgres)")
    if not built_with_postgres():
        skip("scenekbd was built without SCENEKB_POSTGRES (libpq-dev)")
    work = tempfile.mkdtemp(prefix=prefix)
    failures = []

    check = Checks(failures)

    cluster = Cluster(bindir, work)
    try:
        cluster.start()
        cluster.createdb("fleet")
        body(cluster, work, check)
    finally:
        cluster.stop()
        if os.geteuid() == 0:
            os.chown(work, 0, 0)
        remove_work_dir(work)
    report(failures)


def run(cluster, work, check):
    url = cluster.url("fleet")
    facts = {}
    for r in ("a", "b"):
        facts[r] = os.path.join(work, f"{r}.facts")
        write_facts(facts[r], r)
    window = ["--history-window", str(WINDOW)]
    fleet = {r: ScenekbDaemon(facts=facts[r], rate=0, write=True,
                              args=["--history", url, "--robot", r] + window) for r in "ab"}
    answers = {}
    try:
        for d in fleet.values():
            d.start()
        for r, d in fleet.items():
            n = N_STEPS if r == "a" else B_STEPS
            check(d.wait_for_step(n - 1, timeout=120) == n - 1,
                  f"robot {r} replayed {n} steps into PostgreSQL")
        with fleet["a"].mqi(role="write") as m, m.create_thread() as kb:
            kb.query("record_executed(stack(a, b), 20, failure)")
            answers["pg"] = history_answers(kb, 0)
        with fleet["b"].mqi(role="write") as m, m.create_thread() as kb:
            kb.query("record_executed(pick(c), 40, success)")
            kb.query(f"record_executed(pick(e), {B_LATE_STEP}, failure)")
            b_holds = kb.query("findall(A, (holds(X, _, _), term_to_atom(X, A)), L)")[0]["L"]
        counts = cluster.psql("fleet", "SELECT string_agg(robot || ':' || n, ',' ORDER BY robot) "
                              "FROM (SELECT robot, count(*) n FROM steps GROUP BY robot) s")
        check(counts == f"a:{N_STEPS},b:{B_STEPS}", f"the database has both robots' steps: {counts}")
        cps = cluster.psql("fleet", "SELECT string_agg(step::text, ',' ORDER BY step) "
                           "FROM checkpoints WHERE robot = 'b'")
        check(cps == "0,1024,2048", f"robot b's checkpoints are at 0, 1024 and 2048: {cps}")
    finally:
        for d in fleet.values():
            d.stop()
    check("on(c,d)" in b_holds and
          not any(h.startswith(("on(a", "color(a", "object(a")) for h in b_holds),
          f"robot b's history holds only b's facts: {sorted(set(b_holds))}")

    data_dir = os.path.join(work, "sqlite")
    with ScenekbDaemon(facts=facts["a"], rate=0, args=["--data-dir", data_dir] + window) as d, \
            d.mqi() as m, m.create_thread() as kb:
        d.wait_for_step(N_STEPS - 1, timeout=60)
        answers["sqlite"] = history_answers(kb, 0)
    with ScenekbDaemon(facts=facts["a"], rate=0) as d, d.mqi() as m, m.create_thread() as kb:
        d.wait_for_step(N_STEPS - 1, timeout=60)
        answers["memory"] = history_answers(kb, 0)
    with ScenekbDaemon(args=["--history", url, "--robot", "a"] + window) as d, d.mqi() as m, \
            m.create_thread() as kb:
        answers["pg restarted"] = history_answers(kb, 0)
        ex = kb.query("executed(stack(a, b), T, O)")
        check(ex == [{"T": 20, "O": "failure"}], f"robot a's execution survives the restart: {ex}")
        check(kb.query("executed(pick(c), _, _)") is False, "robot b's execution is not a's")

    mem = answers["memory"]
    check(mem["now"] == N_STEPS - 1 and len(mem["holds"]) > 5,
          f"the in-memory reference has {len(mem['holds'])} intervals")
    for k in (3, 10, 29, 30):
        check(mem[f"holds_at on(a,b) {k}"] == (10 <= k < 30),
              f"holds_at(on(a,b), {k}) is {10 <= k < 30} as generated")
        check(sorted(mem[f"state_at {k}"]) == facts_at("a", k),
              f"state_at({k}) is the generated state")
    for name in ("sqlite", "pg", "pg restarted"):
        diff = [key for key in mem if answers[name].get(key) != mem[key]]
        check(not diff, f"{name}: the same history answers as in memory; differ: "
              + "; ".join(f"{k}: {answers[name].get(k)} vs {mem[k]}" for k in diff[:3]))

    # One export reads both robots from the database, no daemon running.
    scenekb = find_binary("client/scenekb")
    out_all = os.path.join(work, "aleph_all")
    r = subprocess.run([scenekb, "export", "--history", url, "--aleph", out_all],
                       capture_output=True, text=True, timeout=60)
    check(r.returncode == 0 and "wrote 3 episodes (2 failed, 1 succeeded)" in r.stdout,
          f"export of all robots (exit {r.returncode}): {r.stdout.strip()} {r.stderr.strip()}")
    if r.returncode == 0:
        bk = open(os.path.join(out_all, "scene.b")).read()
        pos = open(os.path.join(out_all, "scene.f")).read()
        check("on(e1,a,b)." in bk and "on(e2,c,d)." not in bk and "on_table(e2,c)." in bk,
              "contexts as generated: a's on(a,b) at 20, b's c on the table at 40")
        check("fails(e1)." in pos and "fails(e2)" not in pos, "robot a's failure is positive")
        # b's late execution: its context from the checkpoint at 2048 and
        # the changes after it, exactly as generated.
        late = sorted(line for line in bk.splitlines() if line.endswith(".") and "(e3" in line)
        want = sorted(f"{f[:f.index('(') + 1]}e3,{f[f.index('(') + 1:]}."
                      for f in facts_at("b", B_LATE_STEP) if not f.startswith("color("))
        got = [line for line in late if not line.startswith(("act_", "blue("))]
        check(got == want and "blue(e3,c)." in late,
              f"the context of b's execution at {B_LATE_STEP} is the generated state: {late} vs {want}")
        check("robot a" in bk and "robot b" in bk, "the episodes name their robots")
    out_b = os.path.join(work, "aleph_b")
    r = subprocess.run([scenekb, "export", "--history", url, "--robots", "b", "--aleph", out_b],
                       capture_output=True, text=True, timeout=60)
    check(r.returncode == 0 and "wrote 2 episodes (1 failed, 1 succeeded)" in r.stdout,
          f"export --robots b (exit {r.returncode}): {r.stdout.strip()} {r.stderr.strip()}")

    # Bad input: a database that is not ours, and no --robot.
    cluster.createdb("other")
    cluster.psql("other", "CREATE TABLE steps(x int); INSERT INTO steps VALUES (42)")
    other = cluster.url("other")
    r = subprocess.run([find_scenekbd(), "--listen", "127.0.0.1:0", "--history", other,
                        "--robot", "a"], capture_output=True, text=True, timeout=60)
    msg = r.stdout + r.stderr
    check(r.returncode != 0 and "not a scenekb history" in msg and "/other" in msg,
          f"a foreign database is refused, naming it: {msg.strip()[-200:]}")
    check(cluster.psql("other", "SELECT string_agg(tablename, ',') FROM pg_tables "
                       "WHERE schemaname = 'public'") == "steps" and
          cluster.psql("other", "SELECT x FROM steps") == "42", "and left untouched")
    r = subprocess.run([find_scenekbd(), "--listen", "127.0.0.1:0", "--history", url],
                       capture_output=True, text=True, timeout=60)
    check(r.returncode != 0 and "--robot" in r.stdout + r.stderr,
          f"--history without --robot is refused: {(r.stdout + r.stderr).strip()[-160:]}")
    r = subprocess.run([find_scenekbd(), "--listen", "127.0.0.1:0", "--history",
                        os.path.join(work, "a_folder"), "--robot", "a"],
                       capture_output=True, text=True, timeout=60)
    check(r.returncode != 0 and "not a PostgreSQL location" in r.stdout + r.stderr,
          f"--history of a folder is refused: {(r.stdout + r.stderr).strip()[-160:]}")
    r = subprocess.run([scenekb, "export", "--history", other, "--aleph",
                        os.path.join(work, "x")], capture_output=True, text=True, timeout=60)
    check(r.returncode != 0 and "not a scenekb history" in r.stdout + r.stderr,
          f"export from a foreign database is refused: {(r.stdout + r.stderr).strip()[-160:]}")


def main():
    fleet_test("scenekb_integ_pg_", run)


if __name__ == "__main__":
    main()
