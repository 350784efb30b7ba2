"""Latency/throughput of run(on(X,Y), -1) over loopback TCP: scenekbd (with
and without its answer cache) vs stock library(mqi) (swipl mqi_start) serving
the same 100-object KB, side by side in one run, through the SAME clients,
from 1 and 8 clients. Prints a markdown table.

    SCENEKB_BINARY_DIR=build-server python3 bench/mqi_bench.py [--seconds 3] \
        [--engines 2] [--rate 30] [--swiplserver] [--echo] [--clients 1,8]

Servers (all three run during the whole benchmark, rows alternate):
  scenekbd           the default: a run/2 goal proven pure is answered from
                     the answer cache until the next commit (repeating the
                     same query, as here, is its best case);
  scenekbd no-cache  --no-answer-cache: every query runs in Prolog;
  stock mqi          swipl mqi_start on the same facts.
--rate HZ: "while perception writes": scenekbd replays a facts file that
commits a new step HZ times a second (100 objects whose positions change
every step; on/2 stays the same, so every answer stays checkable), and the
stock server runs a thread that retracts and asserts the same position facts
HZ times a second. Every commit empties scenekbd's answer cache.
Clients:
  raw      a minimal raw-socket MQI client in Python (header and body in one
           send, TCP_NODELAY, TCP_QUICKACK before each read so stock MQI's
           split replies are not held by Nagle), one OS process per client so
           the GIL does not cap the 8-client figures;
  c++      bench/mqi_load_bench (one thread per client, same protocol use),
           if built: the Python clients share the 2 cores with the server and
           cost more CPU per query than the server does;
  swiplserver (--swiplserver) the stock Python client (PrologThread.query),
           which sends header and body separately.
--echo adds rows against bench/mqi_echo_bench (a one-thread epoll server that
sends a canned on(X,Y) reply): the ceiling of each client on this machine.
Latency is per query as the client sees it (send to full reply); q/s is all
clients' queries over the wall time.
"""
import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "integration"))
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from raw_mqi import RawMqi  # noqa: E402

# The stock Python client ships with swi-prolog (Debian: /usr/lib/swi-prolog/lib).
sys.path.append(os.path.join(os.environ.get("SWIPL_HOME", "/usr/lib/swi-prolog"), "lib"))

N = 100


def facts(step=None):
    fs = [f"object(o{i})" for i in range(N)]
    fs += [f"on(o{i}, o{i + 1})" for i in range(0, N - 1, 2)]
    if step is not None:  # positions that change with every step
        fs += [f"position(o{i}, {i * 0.1 + step * 0.001:.3f}, 0.5, 0.1)" for i in range(N)]
    return fs


Client = RawMqi  # one connection; .call(text) -> reply bytes


def _client_proc(port, password, seconds, use_swiplserver, start, out):
    if use_swiplserver:
        from swiplserver import PrologMQI
        t = PrologMQI(launch_mqi=False, port=port, password=password).create_thread()
        t.start()

        def call():
            r = t.query("on(X,Y)")
            assert isinstance(r, list) and len(r) == N // 2, r

        close = t.stop
    else:
        c = Client(port, password)

        def call():
            r = c.call("run(on(X,Y), -1).\n")
            assert r.startswith(b"{") and b"o98" in r, r[:80]

        # A dropped connection halts a stock `mqi_start` (exit_main_on_failure).
        def close():
            c.call("close.\n")
    call()  # warm up (policy cache, first-query costs)
    start.wait()
    stop = time.time() + seconds
    mine = []
    while time.time() < stop:
        t0 = time.perf_counter()
        call()
        mine.append(time.perf_counter() - t0)
    close()
    out.put(mine)


def run(port, password, clients, seconds, use_swiplserver=False):
    start = mp.Event()
    out = mp.Queue()
    ps = [mp.Process(target=_client_proc,
                     args=(port, password, seconds, use_swiplserver, start, out))
          for _ in range(clients)]
    for p in ps:
        p.start()
    time.sleep(0.5)  # all connected and warmed up
    t0 = time.time()
    start.set()
    lat = []
    for _ in ps:
        lat.extend(out.get(timeout=seconds + 60))  # a client that died raises queue.Empty
    wall = time.time() - t0
    for p in ps:
        p.join()
    lat.sort()
    return lat[len(lat) // 2] * 1e6, lat[int(len(lat) * 0.99)] * 1e6, len(lat) / wall


def run_cxx(binary, port, password, clients, seconds):
    r = subprocess.run([binary, "--port", str(port), "--password", password, "--clients",
                        str(clients), "--seconds", str(seconds), "--expect", "o98", "--json"],
                       capture_output=True, text=True, timeout=seconds + 60)
    if r.returncode != 0:
        raise RuntimeError(f"mqi_load_bench failed: {r.stdout} {r.stderr}")
    j = json.loads(r.stdout)
    return j["p50_us"], j["p99_us"], j["qps"]


def binary_dir():
    return os.environ.get("SCENEKB_BINARY_DIR", os.path.join(HERE, "..", "build"))


def start_stock(pl):
    stock = subprocess.Popen([os.environ.get("SWIPL", "swipl"), "--quiet", "-g", "mqi_start",
                              "-t", "halt", pl, "--", "--write_connection_values=true"],
                             stdout=subprocess.PIPE)
    line = b""
    while not line.strip().isdigit():
        line = stock.stdout.readline()
    return stock, int(line), stock.stdout.readline().decode().strip()


def start_echo(binary, tmp):
    reply = os.path.join(tmp, "reply.json")
    c = None
    one = os.path.join(tmp, "one_step.facts")
    with open(one, "w") as f:
        f.write("step(0.0, [" + ", ".join(facts()) + "]).\n")
    with ScenekbDaemon(facts=one, args=["--quiet"]) as d:
        c = Client(d.port, d.password)
        text = c.call("run(on(X,Y), -1).\n")
        c.call("close.\n")
    with open(reply, "wb") as f:
        f.write(text)
    p = subprocess.Popen([binary, "--reply-file", reply], stdout=subprocess.PIPE)
    return p, int(p.stdout.readline())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3)
    ap.add_argument("--engines", type=int, default=2, help="scenekbd --engines")
    ap.add_argument("--clients", default="1,8", help="client counts, comma-separated")
    ap.add_argument("--rate", type=float, default=0,
                    help="commit a step this many times a second during the run (0 = static KB)")
    ap.add_argument("--swiplserver", action="store_true",
                    help="also measure with the stock swiplserver client")
    ap.add_argument("--no-cxx", action="store_true", help="skip the C++ client rows")
    ap.add_argument("--echo", action="store_true",
                    help="also measure each client against a trivial echo server")
    a = ap.parse_args()
    counts = [int(x) for x in a.clients.split(",")]
    cxx = os.path.join(binary_dir(), "bench", "mqi_load_bench")
    have_cxx = not a.no_cxx and os.path.exists(cxx)
    tmp = tempfile.mkdtemp()
    ffile = os.path.join(tmp, "kb.facts")
    kinds = ["raw"] + (["c++"] if have_cxx else []) + (["swiplserver"] if a.swiplserver else [])
    rows = len(kinds) * len(counts) * (4 if a.echo else 3)
    # Enough steps to keep committing until the last row ends (~2 s per row
    # on top of the measurement: client start-up, warm-up).
    steps = int(a.rate * (rows * (a.seconds + 2.5) + 20)) if a.rate > 0 else 1
    with open(ffile, "w") as f:
        for k in range(steps):
            f.write(f"step({k / max(a.rate, 1):.3f}, [" +
                    ", ".join(facts(k if a.rate > 0 else None)) + "]).\n")
    pl = os.path.join(tmp, "kb.pl")
    with open(pl, "w") as f:
        f.write(":- dynamic on/2, object/1, position/4.\n" +
                "".join(x + ".\n" for x in facts(0 if a.rate > 0 else None)))
        if a.rate > 0:
            # The stock server's "perception": one thread replaces the
            # positions HZ times a second, one transaction per step.
            f.write(f"""
writer(K) :-
    sleep({1 / a.rate}),
    transaction(( retractall(position(_, _, _, _)),
                  forall(between(0, {N - 1}, I),
                         ( atom_concat(o, I, O), X is I * 0.1 + K * 0.001,
                           assertz(position(O, X, 0.5, 0.1)) )) )),
    K1 is K + 1,
    writer(K1).
:- initialization(thread_create(writer(1), _, [detached(true)])).
""")
    stock, sport, spw = start_stock(pl)
    print(f"KB: {N} objects, {N // 2} on/2 facts; query on(X,Y) ({N // 2} answers); "
          f"{a.seconds:g} s per row; {os.cpu_count()} CPUs; scenekbd --engines {a.engines}; "
          + (f"commits at {a.rate:g} Hz ({N} position facts change per step)" if a.rate > 0
             else "static KB (no commits)"))
    print()
    print("| server | client | clients | p50 µs | p99 µs | queries/s |")
    print("|---|---|---:|---:|---:|---:|")
    rate_args = ["--rate", str(a.rate)] if a.rate > 0 else []
    echo = None
    try:
        if a.echo:
            eb = os.path.join(binary_dir(), "bench", "mqi_echo_bench")
            echo, eport = start_echo(eb, tmp)
        common = ["--engines", str(a.engines), "--quiet"] + rate_args
        d = ScenekbDaemon(facts=ffile, args=common, startup_timeout=600)
        dn = ScenekbDaemon(facts=ffile, args=common + ["--no-answer-cache"], startup_timeout=600)
        # Started together, so both replays begin (and end) at the same time.
        starters = [threading.Thread(target=x.start) for x in (d, dn)]
        for t in starters:
            t.start()
        for t in starters:
            t.join()
        try:
            servers = [("scenekbd", d.port, d.password),
                       ("scenekbd no-cache", dn.port, dn.password),
                       ("stock mqi", sport, spw)]
            if echo:
                servers.append(("echo (no server work)", eport, "echo"))
            def now(daemon):
                c = Client(daemon.port, daemon.password)
                r = c.call("run(now(N), -1).\n")
                c.call("close.\n")
                return json.loads(r)["args"][0][0][0]["args"][1]

            n0, t0 = now(d), time.time()
            for kind in kinds:
                for clients in counts:
                    for name, port, pw in servers:
                        if kind == "c++":
                            p50, p99, qps = run_cxx(cxx, port, pw, clients, a.seconds)
                        else:
                            p50, p99, qps = run(port, pw, clients, a.seconds,
                                                kind == "swiplserver")
                        print(f"| {name} | {kind} | {clients} | {p50:.0f} | {p99:.0f} | "
                              f"{qps:.0f} |", flush=True)
            if a.rate > 0:
                n1, t1 = now(d), time.time()
                print(f"\nscenekbd committed {n1 - n0} steps during the rows "
                      f"({(n1 - n0) / (t1 - t0):.1f} per second)")
        finally:
            d.stop()
            dn.stop()
    finally:
        stock.kill()
        if echo:
            echo.kill()


if __name__ == "__main__":
    main()
