#!/usr/bin/env python3
"""Perception's frame rate with and without a live-view page open
(scenekbd --http), and the page's own rates.

    SCENEKB_BINARY_DIR=build python3 bench/live_view_bench.py [--seconds 15]
        [--scene examples/scenes/tabletop_blocks.json] [--frames 30] [--repeat 2]

Renders the scene once (scenekb-render, --frames camera poses) and replays it
with `--source tum:DIR --loop --rate 0` (as fast as possible). Frames/s is
read from the KB: now/1 over a window of --seconds (MQI, read role), once with
no page and once with a headless Chromium page logged in (python3-selenium,
chromium, chromium-driver), which receives the frames (JPEG, at most 10/s) and
an update per commit. Also printed: the frames and updates the page got per
second, and how long after a commit its step showed in the page (the update
latency, sampled).
"""
import argparse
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
sys.path.insert(0, "/usr/lib/swi-prolog/lib")
from scenekb_daemon import ScenekbDaemon, find_binary  # noqa: E402


def now_step(t):
    return t.query("now(T)")[0]["T"]


def page(url, password):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1280,900"):
        opts.add_argument(a)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver") or "/usr/bin/chromedriver"),
                              options=opts)
    driver.get(url + "?token=" + password)
    return driver


def run(tum, seconds, with_page):
    args = ["--source", "tum:" + tum, "--loop", "--rate", "0", "--http", "127.0.0.1:0"]
    with ScenekbDaemon(args=args, startup_timeout=60) as d:
        m = None
        deadline = time.time() + 30
        while not m and time.time() < deadline:
            m = re.search(r"live view on (http://[0-9.]+:\d+/)", d.log())
            time.sleep(0.05)
        driver = page(m.group(1), d.password) if with_page else None
        try:
            with d.mqi() as mqi, mqi.create_thread() as t:
                # Warm up: the page connected and perception under way.
                time.sleep(3)
                get = (lambda k: int(driver.execute_script(
                    f"return Number(document.body.dataset.{k} || 0)"))) if driver else None
                f0, s0, t0 = (get("frames") if driver else 0), now_step(t), time.time()
                lat = []
                while time.time() - t0 < seconds:
                    if driver:
                        # Update latency: a commit's step, then poll the page until it shows it.
                        target, c0 = now_step(t), time.time()
                        while get("now") < target and time.time() - c0 < 2:
                            time.sleep(0.005)
                        lat.append(time.time() - c0)
                    time.sleep(0.2)
                s1, t1 = now_step(t), time.time()
                f1 = get("frames") if driver else 0
        finally:
            if driver:
                driver.quit()
    fps = (s1 - s0) / (t1 - t0)
    return fps, (f1 - f0) / (t1 - t0), sorted(lat)


def run_raw(tum, seconds):
    """Commit -> WebSocket latency without a browser: a raw WebSocket client
    (tests/integration/test_live_view_bad_input.Ws) takes each update's step
    and arrival time; an MQI client polling now/1 every ~2 ms in a thread
    notes when each step first became visible. Latency = arrival - first
    seen by MQI (so it leaves out the up to 2 ms poll period)."""
    import threading
    from test_live_view_bad_input import Ws, http_port, login
    args = ["--source", "tum:" + tum, "--loop", "--rate", "0", "--http", "127.0.0.1:0"]
    seen, arrived = {}, {}
    with ScenekbDaemon(args=args, startup_timeout=60) as d:
        port = http_port(d)
        _, cookie = login(port, d.password)
        ws = Ws(port, cookie)
        ws.recv_json("hello")
        stop = threading.Event()

        def poll():
            with d.mqi() as mqi, mqi.create_thread() as t:
                while not stop.is_set():
                    s = now_step(t)
                    seen.setdefault(s, time.perf_counter())
                    time.sleep(0.002)
        th = threading.Thread(target=poll)
        th.start()
        t0 = time.time()
        frames = 0
        ws.s.settimeout(1)
        while time.time() - t0 < seconds:
            op, payload = ws.recv()
            if op == 2:
                frames += 1
            elif op == 9:
                ws.send_frame(10, payload)
            elif op == 1:
                import json
                msg = json.loads(payload)
                if msg["type"] == "update":
                    sol = msg["replies"][-1]["args"][0][0]
                    step = {b["args"][0]: b["args"][1] for b in sol}["T"]
                    arrived.setdefault(step, time.perf_counter())
        stop.set()
        th.join()
        ws.close()
    lat = sorted((arrived[s] - seen[s]) * 1000 for s in arrived if s in seen)
    return lat, frames / seconds, len(arrived) / seconds


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=15)
    ap.add_argument("--scene", default=os.path.join(SOURCE_DIR, "examples/scenes/tabletop_blocks.json"))
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-browser", action="store_true", help="only the raw WebSocket client")
    args = ap.parse_args()
    print(f"cores: {os.cpu_count()}, load avg: {os.getloadavg()}")
    work = tempfile.mkdtemp(prefix="scenekb_live_bench_")
    try:
        tum = os.path.join(work, "tum")
        subprocess.run([find_binary("perception/scenekb-render"), args.scene, tum, "--frames",
                        str(args.frames)], check=True, stdout=subprocess.DEVNULL)
        print(f"== {os.path.basename(args.scene)}, {args.frames} frames replayed in a loop, "
              f"{args.seconds:.0f} s windows")
        for _ in range(0 if args.no_browser else args.repeat):
            for with_page in (False, True):
                fps, page_fps, lat = run(tum, args.seconds, with_page)
                line = f"  page {'open' if with_page else 'none'}: perception {fps:.1f} frames/s"
                if with_page:
                    # The poll starts at a commit seen by MQI, so this is commit -> page,
                    # plus up to one poll period (5 ms) and the Selenium round trip.
                    p50 = lat[len(lat) // 2] * 1000 if lat else float("nan")
                    worst = lat[-1] * 1000 if lat else float("nan")
                    line += (f"; page got {page_fps:.1f} frames/s; update shown {p50:.0f} ms "
                             f"(p50), {worst:.0f} ms (max) after MQI saw the commit")
                print(line, flush=True)
        lat, fps, ups = run_raw(tum, args.seconds)
        if lat:
            print(f"  raw WebSocket client: {ups:.1f} updates/s, {fps:.1f} frames/s; commit -> "
                  f"update latency p50 {lat[len(lat) // 2]:.1f} ms, p99 "
                  f"{lat[min(len(lat) - 1, int(0.99 * len(lat)))]:.1f} ms, max {lat[-1]:.1f} ms "
                  f"({len(lat)} steps)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
