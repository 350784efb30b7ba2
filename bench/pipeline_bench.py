#!/usr/bin/env python3
"""Whole-pipeline benchmark of a real scenekbd: frames/s with and without
8 clients querying on(X,Y) at full speed, and the query p50/p99 during it.

    PYTHONPATH=/usr/lib/swi-prolog/lib SCENEKB_BINARY_DIR=build \
      python3 bench/pipeline_bench.py [--source tum:DIR|pcd:DIR] [--frames 20]
                                      [--clients 8] [--models DIR] [--repeat 1] [--passes 4]

Without --source it renders examples/scenes/tabletop_blocks.json (640x480, an
arc of --frames camera poses; a static-camera scene gives one frame) with
scenekb-render, and also runs the real mOSD PCDs from $SCENEKB_DATA/mosd or
/work/shared/data/mosd when present, with a library of one model per labelled
mOSD object (scenekb-train labelled: 21 models, one real view each), as a
robot that has seen the objects before would. Frames/s is the daemon's own summary line
(frames committed / wall time of the replay, --rate 0 = as fast as possible).
Latency is measured in the client (swiplserver, one process per client, so
it includes the Python client's JSON work). Targets (DESIGN.md): >= 30 frames/s,
query p50 <= 50 us, p99 <= 1 ms.
"""
import argparse
import multiprocessing as mp
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE_DIR = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(SOURCE_DIR, "tests", "integration"))
from scenekb_daemon import ScenekbDaemon  # noqa: E402

SUMMARY = re.compile(r"perception on .*?: (\d+) frames committed, (\d+) skipped, "
                     r"([\d.]+) frames/s \(([\d.]+) ms perception \+ ([\d.]+) ms KB commit")


def binary(rel):
    d = os.environ.get("SCENEKB_BINARY_DIR")
    if d and os.path.exists(os.path.join(d, rel)):
        return os.path.join(d, rel)
    import glob
    c = sorted(glob.glob(os.path.join(SOURCE_DIR, "build*", rel)), key=os.path.getmtime,
               reverse=True)
    if not c:
        sys.exit(f"{rel} not found: set SCENEKB_BINARY_DIR")
    return c[0]


def client(port, password, stop, ready, out):
    from swiplserver import PrologMQI
    lat = []
    with PrologMQI(launch_mqi=False, port=port, password=password) as mqi, \
            mqi.create_thread() as kb:
        kb.query("true")
        ready.release()
        while not stop.is_set():
            t0 = time.perf_counter_ns()
            kb.query("on(X, Y)")
            lat.append(time.perf_counter_ns() - t0)
    out.put(lat)


def wait_summary(d, timeout=600):
    """The daemon's perception summary line (a match of SUMMARY), or None."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        m = SUMMARY.search(d.log())
        if m:
            return m
        time.sleep(0.05)
    return None


def run_cxx(source, n_clients, models, extra, rate, seconds):
    """Perception paced at `rate` frames/s while bench/mqi_load_bench (C++,
    one thread per connection) queries for `seconds` from the start: whether
    perception keeps its rate under the load, and the query latency during it."""
    import json
    args = ["--source", source, "--rate", str(rate)] + extra
    if models:
        args += ["--models", models, "--no-learn"]
    with ScenekbDaemon(args=args, startup_timeout=60) as d:
        load = None
        if n_clients:
            load = subprocess.run([binary("bench/mqi_load_bench"), "--port", str(d.port),
                                   "--password", d.password, "--clients", str(n_clients),
                                   "--seconds", str(seconds), "--json"],
                                  capture_output=True, text=True, timeout=seconds + 120)
            if load.returncode != 0:
                sys.exit(f"mqi_load_bench failed: {load.stderr}")
        m = wait_summary(d)
        if not m:
            sys.exit(f"no summary line from scenekbd:\n{d.log()}")
    frames, skipped, fps, perc_ms, commit_ms = m.groups()
    return int(frames), float(fps), float(perc_ms), json.loads(load.stdout) if load else None


def bench_cxx(name, source, args, models=None):
    models = models or args.models
    print(f"== {name}: {source}, paced at {args.rate} frames/s, C++ clients "
          f"(mqi_load_bench) for {args.load_seconds} s from the start")
    for n in sorted({0, args.clients}):
        for _ in range(args.repeat):
            f, fps, pm, q = run_cxx(source, n, models, args.daemon_args.split(), args.rate,
                                    args.load_seconds)
            line = f"  clients={n}: {f} frames, {fps:.1f} frames/s, {pm:.1f} ms perception per frame"
            if q:
                line += (f"; {q['queries']} queries, {q['qps']:.0f} q/s, p50 {q['p50_us']:.0f} us, "
                         f"p99 {q['p99_us']:.0f} us")
            print(line, flush=True)


def run(source, n_clients, models, extra):
    args = ["--source", source, "--rate", "0"] + extra  # not --quiet: the summary is info
    if models:
        # A fixed library: learning would add models to DIR, so every run
        # (and every repeat) would match against a different library.
        args += ["--models", models, "--no-learn"]
    with ScenekbDaemon(args=args, startup_timeout=60) as d:
        stop, ready, out = mp.Event(), mp.Semaphore(0), mp.Queue()
        procs = [mp.Process(target=client, args=(d.port, d.password, stop, ready, out))
                 for _ in range(n_clients)]
        for p in procs:
            p.start()
        m = wait_summary(d)
        stop.set()
        lats = [x for _ in procs for x in out.get()]
        for p in procs:
            p.join()
        if not m:
            sys.exit(f"no summary line from scenekbd:\n{d.log()}")
    frames, skipped, fps, perc_ms, commit_ms = m.groups()
    return int(frames), int(skipped), float(fps), float(perc_ms), float(commit_ms), sorted(lats)


def pct(sorted_ns, q):
    if not sorted_ns:
        return float("nan")
    return sorted_ns[min(len(sorted_ns) - 1, int(q * len(sorted_ns)))] / 1000.0


def train_labelled(mosd, into):
    """One model per labelled mOSD object (scenekb-train labelled), in `into`."""
    pcds = sorted(os.path.join(mosd, f) for f in os.listdir(mosd) if f.endswith(".pcd"))
    subprocess.run([binary("perception/scenekb-train"), "labelled", *pcds, "--library", into],
                   check=True, stdout=subprocess.DEVNULL)
    print(f"  ({len(os.listdir(into))} models trained from the labelled objects, one view each)")
    return into


def bench(name, source, args, models=None):
    print(f"== {name}: {source}")
    models = models or args.models
    rows = []
    for n in sorted({0, args.clients}):
        for _ in range(args.repeat):
            f, s, fps, pm, cm, lat = run(source, n, models, args.daemon_args.split())
            rows.append((n, fps))
            line = (f"  clients={n}: {f} frames ({s} skipped), {fps:.1f} frames/s, "
                    f"{pm:.1f} ms perception + {cm:.2f} ms KB commit per frame")
            if n:
                line += (f"; {len(lat)} queries, p50 {pct(lat, 0.5):.0f} us, "
                         f"p99 {pct(lat, 0.99):.0f} us, max {pct(lat, 1.0):.0f} us")
            print(line, flush=True)
    fps0 = max(r[1] for r in rows if r[0] == 0)
    if args.clients:
        fpsn = max(r[1] for r in rows if r[0] != 0)
        print(f"  ratio frames/s with {args.clients} clients / without: {fpsn / fps0:.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--source")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--models")
    ap.add_argument("--daemon-args", default="",
                    help="extra scenekbd arguments, e.g. '--perception-nice 0'")
    ap.add_argument("--no-real", action="store_true", help="skip the real mOSD replay")
    ap.add_argument("--cxx-clients", action="store_true",
                    help="C++ load generator instead of swiplserver clients; perception paced "
                         "at --rate, queries for --load-seconds from the start")
    ap.add_argument("--rate", type=float, default=30.0, help="with --cxx-clients")
    ap.add_argument("--load-seconds", type=float, default=4.0, help="with --cxx-clients")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--passes", type=int, default=4,
                    help="join the rendered frames N times; repeat each mOSD capture N times")
    ap.add_argument("--scene", default=os.path.join(SOURCE_DIR, "examples/scenes/tabletop_blocks.json"))
    args = ap.parse_args()
    print(f"cores: {os.cpu_count()}, load avg: {os.getloadavg()}")
    if args.source:
        (bench_cxx if args.cxx_clients else bench)("source", args.source, args)
        return
    work = tempfile.mkdtemp(prefix="scenekb_pipeline_bench_")
    try:
        out = os.path.join(work, "tum")
        subprocess.run([binary("perception/scenekb-render"), args.scene, out, "--frames",
                        str(args.frames)], check=True, stdout=subprocess.DEVNULL)
        if args.passes > 1:  # the arc has a fixed number of poses: replay it several times
            from test_daemon_perception import join_tum
            joined = os.path.join(work, "joined")
            n = join_tum([(out, 10.0 * k) for k in range(args.passes)], joined)
            print(f"(rendered frames joined {args.passes} times: {n} frames)")
            out = joined
        (bench_cxx if args.cxx_clients else bench)(
            f"rendered 640x480 {os.path.basename(args.scene)}", f"tum:{out}", args)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    data = os.environ.get("SCENEKB_DATA", "/work/shared/data")
    mosd = os.path.join(data, "mosd")
    if args.no_real:
        pass
    elif os.path.isdir(mosd):
        work = tempfile.mkdtemp(prefix="scenekb_pipeline_bench_")
        try:
            lib = train_labelled(mosd, os.path.join(work, "models"))
            # A static camera over each scene for --passes frames (the same
            # capture repeated), scene after scene.
            frames = os.path.join(work, "frames")
            os.makedirs(frames)
            pcds = sorted(f for f in os.listdir(mosd) if f.endswith(".pcd"))
            for i, f in enumerate(pcds):
                for k in range(max(1, args.passes)):
                    os.symlink(os.path.join(mosd, f),
                               os.path.join(frames, f"{i * 100 + k:05d}_{f}"))
            print(f"  (each capture repeated {max(1, args.passes)} times: "
                  f"{len(os.listdir(frames))} frames)")
            (bench_cxx if args.cxx_clients else bench)(
                "real mOSD learn PCDs, models of the labelled objects", f"pcd:{frames}", args,
                models=lib)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"(no real data at {mosd}: skipped)")


if __name__ == "__main__":
    main()
