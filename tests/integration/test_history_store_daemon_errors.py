"""scenekbd refuses a history store it cannot use BEFORE it listens, with a
message naming the file, and changes nothing (issue 17, issue 21):
  - DIR/scenekb.db is someone else's SQLite database (even with
    --recover-history),
  - DIR/scenekb.db is damaged (its header overwritten); with
    --recover-history it is moved aside and the daemon serves a new store,
  - DIR/scenekb.journal (an old journal to migrate) has a corrupt record,
  - --history-keep is not a number of steps or a duration.
"Before it listens": no port file is written and the exit code is 2 (a start-up error).
"""
import os
import sqlite3
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import Checks, ScenekbDaemon, find_scenekbd, remove_work_dir, report  # noqa: E402


def run_refused(work, data_dir, extra=()):
    port_file = os.path.join(work, "port")
    if os.path.exists(port_file):
        os.remove(port_file)
    p = subprocess.run([find_scenekbd(), "--listen", "127.0.0.1:0", "--port-file", port_file,
                        "--password-file", os.path.join(work, "pw"), "--data-dir", data_dir,
                        *extra], capture_output=True, text=True, timeout=60)
    return p.returncode, p.stdout + p.stderr, os.path.exists(port_file)


def main():
    work = tempfile.mkdtemp(prefix="scenekb_integ_storeerr_")
    failures = []

    check = Checks(failures)
    try:
        # Someone else's database.
        other = os.path.join(work, "other")
        os.makedirs(other)
        db_path = os.path.join(other, "scenekb.db")
        db = sqlite3.connect(db_path)
        db.execute("CREATE TABLE accounts(id INTEGER, name TEXT)")
        db.execute("INSERT INTO accounts VALUES(1, 'x')")
        db.commit()
        db.close()
        before = open(db_path, "rb").read()
        for extra in ([], ["--recover-history"]):
            rc, out, listened = run_refused(work, other, extra)
            check(rc == 2 and not listened and db_path in out and "not a scenekb history" in out,
                  f"another database{' ' + extra[0] if extra else ''}: refused before listening "
                  f"naming it (rc {rc}): {out.strip()[-160:]}")
            check(open(db_path, "rb").read() == before and sorted(os.listdir(other)) ==
                  ["scenekb.db"], "  ... and left untouched")
        # A damaged store.
        dmg = os.path.join(work, "damaged")
        with ScenekbDaemon(args=["--data-dir", dmg]):
            pass
        path = os.path.join(dmg, "scenekb.db")
        with open(path, "r+b") as f:
            f.write(b"garbage garbage!")
        before = open(path, "rb").read()
        rc, out, listened = run_refused(work, dmg)
        check(rc == 2 and not listened and path in out and "--recover-history" in out,
              f"a damaged store: refused before listening naming it: {out.strip()[-160:]}")
        check(open(path, "rb").read() == before, "  ... and left untouched")
        with ScenekbDaemon(args=["--data-dir", dmg, "--recover-history"]) as d, d.mqi() as mqi, \
                mqi.create_thread() as kb:
            check(kb.query("now(T)") == [{"T": -1}], "--recover-history serves a new store")
            log = d.log()
        aside = [n for n in os.listdir(dmg) if n.startswith("scenekb.db.corrupt-")
                 and not n.endswith(("-wal", "-shm"))]
        check(len(aside) == 1 and open(os.path.join(dmg, aside[0]), "rb").read() == before and
              "moved to" in log, f"  ... the damaged one moved aside, logged: {aside}")
        # A corrupt journal to migrate.
        jdir = os.path.join(work, "journal")
        os.makedirs(jdir)
        jpath = os.path.join(jdir, "scenekb.journal")
        with open(jpath, "wb") as f:
            f.write(b"SCENEKBJ1\n" + b"\x10\x00\x00\x00\xde\xad\xbe\xef" + b"x" * 16)
        before = open(jpath, "rb").read()
        rc, out, listened = run_refused(work, jdir)
        check(rc == 2 and not listened and jpath in out and "checksum" in out,
              f"a corrupt journal: refused before listening naming it: {out.strip()[-160:]}")
        check(open(jpath, "rb").read() == before, "  ... and left untouched")
        # A bad --history-keep.
        rc, out, listened = run_refused(work, os.path.join(work, "fresh"),
                                        ["--history-keep", "30 days"])
        check(rc == 2 and not listened and "--history-keep" in out,
              f"--history-keep '30 days' is refused: {out.strip()[-120:]}")
    finally:
        remove_work_dir(work)
    report(failures)


if __name__ == "__main__":
    main()
