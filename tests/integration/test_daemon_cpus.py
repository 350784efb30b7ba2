"""scenekbd --perception-cpus: where the perception threads run.

On a machine with two or more CPUs the default (auto) keeps the perception
thread, and the frame reader it starts, off the first CPU the daemon may use,
so a query never waits for a CPU that perception holds; the server's engine
threads may run anywhere. Checked on the live threads (/proc/PID/task/*/comm
and Cpus_allowed_list), for auto, all and an explicit list; bad specs are
refused at start-up with a clear error.
"""
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import Checks, ScenekbDaemon, SOURCE_DIR, find_scenekbd  # noqa: E402

SCENE = os.path.join(SOURCE_DIR, "examples", "scenes", "blocks_stack.json")
ALLOWED = sorted(os.sched_getaffinity(0))


def parse_cpu_list(text):
    cpus = set()
    for part in text.strip().split(","):
        lo, _, hi = part.partition("-")
        cpus.update(range(int(lo), int(hi or lo) + 1))
    return cpus


def threads_by_name(pid):
    """{comm: [allowed CPU set, ...]} of the process's threads."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                name = f.read().strip()
            with open(f"/proc/{pid}/task/{tid}/status") as f:
                line = next(l for l in f if l.startswith("Cpus_allowed_list:"))
        except (FileNotFoundError, ProcessLookupError):
            continue  # thread ended meanwhile
        out.setdefault(name, []).append(parse_cpu_list(line.split(":", 1)[1]))
    return out


def placement(spec, quiet=True):
    args = ["--source", "render:" + SCENE, "--loop", "--rate", "5"] + (["--quiet"] if quiet else [])
    if spec is not None:
        args += ["--perception-cpus", spec]
    with ScenekbDaemon(args=args) as d:
        deadline = time.time() + 30
        while time.time() < deadline:
            threads = threads_by_name(d.process.pid)
            # The engines name themselves once their Prolog engine is up.
            if all(n in threads for n in ("sk-perception", "sk-reader", "sk-engine")):
                return threads, d.log()
            time.sleep(0.1)
        raise AssertionError(f"no sk-perception/sk-reader/sk-engine thread appeared:\n{d.log()}")


def main():
    failures = []

    check = Checks(failures)

    everything = set(ALLOWED)
    auto_expected = set(ALLOWED[1:]) if len(ALLOWED) >= 2 else everything
    print(f"CPUs this test may use: {ALLOWED}; auto should give {sorted(auto_expected)}")

    threads, _ = placement(None)
    check(threads["sk-perception"] == [auto_expected],
          f"auto: perception thread on {threads['sk-perception']}")
    check(threads["sk-reader"] == [auto_expected], f"auto: reader on {threads['sk-reader']}")
    engines = threads.get("sk-engine", [])
    check(len(engines) >= 1 and all(e == everything for e in engines),
          f"auto: {len(engines)} engine threads, all free to use every CPU")

    threads, _ = placement("all")
    check(threads["sk-perception"] == [everything],
          f"all: perception thread on {threads['sk-perception']}")

    last = ALLOWED[-1]
    threads, log = placement(str(last), quiet=False)
    check(threads["sk-perception"] == [{last}], f"'{last}': perception on {threads['sk-perception']}")
    check(f"perception runs on CPU {last}" in log, "the placement is logged")

    # Bad specs: refused before serving, with the option named in the message.
    for bad in ["4096", "1-0", "x", "2-", ""]:
        r = subprocess.run([find_scenekbd(), "--source", "render:" + SCENE, "--listen",
                            "127.0.0.1:0", "--perception-cpus", bad],
                           capture_output=True, text=True, timeout=60)
        text = r.stdout + r.stderr
        check(r.returncode != 0 and "--perception-cpus" in text,
              f"'{bad}' refused (rc {r.returncode}): {text.strip().splitlines()[-1:]}")

    if failures:
        print(f"{len(failures)} check(s) failed")
        return 1
    print("all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
