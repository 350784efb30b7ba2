"""Latency/throughput of run(on(X,Y), -1) over loopback TCP: scenekbd vs stock
library(mqi) (swipl mqi_start) serving the same 100-object KB, side by side,
through the SAME minimal raw-socket MQI client (one send per message).

    python3 bench/mqi_bench.py [--seconds 3]
"""
import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "integration"))
from scenekb_daemon import ScenekbDaemon  # noqa: E402

N = 100


def facts():
    fs = [f"object(o{i})" for i in range(N)]
    fs += [f"on(o{i}, o{i + 1})" for i in range(0, N - 1, 2)]
    return fs


class Client:
    def __init__(self, port, password):
        self.s = socket.create_connection(("127.0.0.1", port))
        self.s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""
        self.call(password + ".\n")

    def call(self, text):
        body = text.encode()
        self.s.sendall(f"{len(body)}.\n".encode() + body)
        while True:
            data = self.buf.lstrip(b".")
            nl = data.find(b"\n")
            if nl >= 0:
                n = int(data[:nl].rstrip(b"."))
                if len(data) - nl - 1 >= n:
                    msg = data[nl + 1:nl + 1 + n]
                    self.buf = data[nl + 1 + n:]
                    return msg
            chunk = self.s.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk


def run(port, password, clients, seconds):
    lat = []
    lock = threading.Lock()
    stop = time.time() + seconds

    def worker():
        c = Client(port, password)
        mine = []
        while time.time() < stop:
            t0 = time.perf_counter()
            r = c.call("run(on(X,Y), -1).\n")
            mine.append(time.perf_counter() - t0)
            assert r.startswith(b"{") and b"o98" in r, r[:80]
        with lock:
            lat.extend(mine)

    ts = [threading.Thread(target=worker) for _ in range(clients)]
    t0 = time.time()
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    wall = time.time() - t0
    lat.sort()
    return lat[len(lat) // 2] * 1e6, lat[int(len(lat) * 0.99)] * 1e6, len(lat) / wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3)
    a = ap.parse_args()
    tmp = tempfile.mkdtemp()
    ffile = os.path.join(tmp, "kb.facts")
    with open(ffile, "w") as f:
        f.write("step(0.0, [" + ", ".join(facts()) + "]).\n")
    pl = os.path.join(tmp, "kb.pl")
    with open(pl, "w") as f:
        f.write(":- dynamic on/2, object/1.\n" + "".join(x + ".\n" for x in facts()))
    stock = subprocess.Popen(["swipl", "--quiet", "-g", "mqi_start", "-t", "halt", pl, "--",
                              "--write_connection_values=true"], stdout=subprocess.PIPE)
    line = b""
    while not line.strip().isdigit():
        line = stock.stdout.readline()
    sport = int(line)
    spw = stock.stdout.readline().decode().strip()
    print(f"KB: {N} objects, {N // 2} on/2 facts; query run(on(X,Y), -1); {a.seconds:.0f} s per run")
    print(f"{'server':10} {'clients':>7} {'p50 us':>9} {'p99 us':>9} {'q/s':>9}")
    with ScenekbDaemon(facts=ffile, args=["--engines", "2", "--quiet"]) as d:
        for clients in (1, 8):
            for name, port, pw in (("scenekbd", d.port, d.password), ("stock mqi", sport, spw)):
                p50, p99, qps = run(port, pw, clients, a.seconds)
                print(f"{name:10} {clients:7d} {p50:9.1f} {p99:9.1f} {qps:9.0f}")
    stock.kill()


if __name__ == "__main__":
    main()
