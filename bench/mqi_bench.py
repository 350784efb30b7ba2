"""Latency/throughput of run(on(X,Y), -1) over loopback TCP: scenekbd vs stock
library(mqi) (swipl mqi_start) serving the same 100-object KB, side by side in
one run, through the SAME client, from 1 and 8 clients. Prints a markdown
table.

    SCENEKB_BINARY_DIR=build-server python3 bench/mqi_bench.py [--seconds 3] \
        [--engines 2] [--swiplserver]

Client: a minimal raw-socket MQI client (header and body in one send, TCP_NODELAY,
TCP_QUICKACK before each read so stock MQI's split replies are not held by
Nagle), one OS process per client so the Python GIL does not cap the
8-client figures. --swiplserver adds rows with the stock Python client
(PrologThread.query), which sends header and body separately: against stock
MQI over TCP that stalls on Nagle/delayed ACK; scenekbd sets TCP_QUICKACK.
Latency is per query as the client sees it (send to full reply); q/s is all
clients' queries over the wall time.
"""
import argparse
import multiprocessing as mp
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
QUICKACK = getattr(socket, "TCP_QUICKACK", 12)


def facts():
    fs = [f"object(o{i})" for i in range(N)]
    fs += [f"on(o{i}, o{i + 1})" for i in range(0, N - 1, 2)]
    return fs


class Client:
    def __init__(self, port, password):
        for attempt in range(50):  # stock MQI's listen backlog is 5
            try:
                self.s = socket.create_connection(("127.0.0.1", port))
                break
            except ConnectionRefusedError:
                time.sleep(0.05 * (attempt + 1))
        else:
            raise ConnectionError(f"cannot connect to port {port}")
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
            # Stock MQI writes a reply's header and body separately; ACK at
            # once so its Nagle does not hold the body for our delayed ACK.
            self.s.setsockopt(socket.IPPROTO_TCP, QUICKACK, 1)
            chunk = self.s.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk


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
        lat.extend(out.get())
    wall = time.time() - t0
    for p in ps:
        p.join()
    lat.sort()
    return lat[len(lat) // 2] * 1e6, lat[int(len(lat) * 0.99)] * 1e6, len(lat) / wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3)
    ap.add_argument("--engines", type=int, default=2, help="scenekbd --engines")
    ap.add_argument("--swiplserver", action="store_true",
                    help="also measure with the stock swiplserver client")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp()
    ffile = os.path.join(tmp, "kb.facts")
    with open(ffile, "w") as f:
        f.write("step(0.0, [" + ", ".join(facts()) + "]).\n")
    pl = os.path.join(tmp, "kb.pl")
    with open(pl, "w") as f:
        f.write(":- dynamic on/2, object/1.\n" + "".join(x + ".\n" for x in facts()))
    stock = subprocess.Popen([os.environ.get("SWIPL", "swipl"), "--quiet", "-g", "mqi_start",
                              "-t", "halt", pl, "--", "--write_connection_values=true"],
                             stdout=subprocess.PIPE)
    line = b""
    while not line.strip().isdigit():
        line = stock.stdout.readline()
    sport = int(line)
    spw = stock.stdout.readline().decode().strip()
    print(f"KB: {N} objects, {N // 2} on/2 facts; query on(X,Y) ({N // 2} answers); "
          f"{a.seconds:g} s per row; {os.cpu_count()} CPUs; scenekbd --engines {a.engines}")
    print()
    print("| server | client | clients | p50 µs | p99 µs | queries/s |")
    print("|---|---|---:|---:|---:|---:|")
    rows = [("raw", c) for c in (1, 8)]
    if a.swiplserver:
        rows += [("swiplserver", c) for c in (1, 8)]
    try:
        with ScenekbDaemon(facts=ffile, args=["--engines", str(a.engines), "--quiet"]) as d:
            for client, clients in rows:
                for name, port, pw in (("scenekbd", d.port, d.password),
                                       ("stock mqi", sport, spw)):
                    p50, p99, qps = run(port, pw, clients, a.seconds, client == "swiplserver")
                    print(f"| {name} | {client} | {clients} | {p50:.0f} | {p99:.0f} | {qps:.0f} |",
                          flush=True)
    finally:
        stock.kill()


if __name__ == "__main__":
    main()
