"""Stress driver (not a ctest entry): opens and closes admin connections to a
fresh scenekbd serially and concurrently, with the stock swiplserver client,
each step under a client-side deadline, and reports any step that did not
answer in time (the conformance-suite hang of test_multiple_serial_connections).

    SCENEKB_BINARY_DIR=build-server python3 tests/integration/stress_admin_connections.py \
        --serial 2000 --threads 8 --per-thread 500 [--mix] [--deadline 5]

--mix also runs, between connections, the patterns of the suite's earlier
tests (async query cancelled, connection closed mid-query, the goal thread
dying with testThrowGoalThread, queries left in a mutex) so engines retire
while others start. Exit status: 0 if every step answered, 1 otherwise.
"""
import argparse
import os
import random
import socket
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from swiplserver import PrologThread  # noqa: E402


class Stalled(Exception):
    pass


class _DeadlineSocket:
    """Wraps the client's socket: an answer must come within `deadline`
    seconds of the request (heartbeat dots do not count as an answer), and
    EOF raises (the stock client would spin on recv() == b'')."""

    def __init__(self, sock, deadline):
        self._sock = sock
        self._deadline = deadline
        self._since = time.monotonic()

    def sendall(self, data):
        self._since = time.monotonic()
        return self._sock.sendall(data)

    def recv(self, n):
        while True:
            left = self._deadline - (time.monotonic() - self._since)
            if left <= 0:
                raise Stalled("no answer within the deadline")
            self._sock.settimeout(left)
            try:
                data = self._sock.recv(n)
            except socket.timeout:
                raise Stalled("no answer within the deadline (heartbeats only)")
            if not data:
                raise Stalled("the server closed the connection")
            if data.strip(b".") or not data:
                return data

    def __getattr__(self, name):
        return getattr(self._sock, name)


_DEADLINE = [5.0]


class _TimedSocket(socket.socket):
    """The client's socket class: connect and the handshake time out."""

    def connect(self, addr):
        self.settimeout(_DEADLINE[0])
        return super().connect(addr)


socket.socket = _TimedSocket  # swiplserver creates its sockets through socket.socket


def connect(daemon, deadline):
    _DEADLINE[0] = deadline
    t = PrologThread(daemon.mqi(role="admin"))
    try:
        t.start()
    except Exception as e:  # noqa: BLE001
        # Drop the socket ourselves: the client's __del__ would send `close`
        # and spin on the closed connection (recv() == b'' forever).
        if t._socket is not None:
            t._socket.close()
            t._socket = None
        if isinstance(e, socket.timeout):
            raise Stalled("no answer to the password within the deadline")
        raise
    t._socket = _DeadlineSocket(t._socket, deadline)
    return t


def one_connection(daemon, deadline, queries=1):
    t = connect(daemon, deadline)
    try:
        for _ in range(queries):
            if t.query("true") is not True:
                raise Stalled("`true` did not answer true")
    finally:
        t.stop()


def read_frames(sock, n):
    """n MQI frames (heartbeat dots skipped) as stripped strings."""
    buf = b""
    out = []
    while len(out) < n:
        buf = buf.lstrip(b".")
        nl = buf.find(b"\n")
        if nl > 0:
            size = int(buf[:nl].rstrip(b"."))
            if len(buf) >= nl + 1 + size:
                out.append(buf[nl + 1:nl + 1 + size].decode().strip())
                buf = buf[nl + 1 + size:]
                continue
        buf += sock.recv(4096)
    return out


def mix_patterns(daemon, deadline, i):
    k = i % 4
    if k == 0:  # async query cancelled, then closed
        t = connect(daemon, deadline)
        t.query_async("sleep(5)", find_all=False)
        t.cancel_query_async()
        t.stop()
    elif k == 1:  # closed while a synchronous query runs
        t = connect(daemon, deadline)
        t._send("run(sleep(5), -1).\n")
        time.sleep(0.01)
        t._send("close.\n")
        # Both answers may arrive in one recv(), which the stock client
        # cannot split: read them with our own framing.
        replies = read_frames(t._socket, 2)
        if replies[-1] != '{"args":[[[]]],"functor":"true"}':
            raise Stalled(f"close answered {replies[-1]}")
        t._socket.close()
        t._socket = None
    elif k == 2:  # the goal thread dies
        t = connect(daemon, deadline)
        t._send("testThrowGoalThread(test_exception).\n")
        t._receive()
        t._socket.close()
        t._socket = None
    else:  # a query left running and the socket dropped
        t = connect(daemon, deadline)
        t.query_async("sleep(5)", find_all=False)
        t._socket.close()
        t._socket = None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--serial", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=8)
    ap.add_argument("--per-thread", type=int, default=250)
    ap.add_argument("--deadline", type=float, default=5.0)
    ap.add_argument("--mix", action="store_true")
    ap.add_argument("--pause", type=float, default=0.0,
                    help="concurrent phase: random pause up to this many seconds between "
                         "connections (lets engine retirement overlap new connections)")
    ap.add_argument("--admin-engines", type=int, default=32)
    args = ap.parse_args()

    failures = []
    lock = threading.Lock()
    counts = {"ok": 0}

    def record(where, e):
        with lock:
            failures.append(f"{where}: {type(e).__name__}: {e}")
            print(f"STALL {where}: {e}", flush=True)

    with ScenekbDaemon(admin=True, args=["--admin-engines", str(args.admin_engines)]) as daemon:
        t0 = time.time()
        for i in range(args.serial):
            try:
                if args.mix:
                    mix_patterns(daemon, args.deadline, i)
                one_connection(daemon, args.deadline)
                counts["ok"] += 1
            except Exception as e:  # noqa: BLE001
                record(f"serial {i}", e)
                if len(failures) > 5:
                    break
        print(f"serial: {counts['ok']}/{args.serial} ok in {time.time() - t0:.1f} s", flush=True)

        def worker(w):
            for i in range(args.per_thread):
                try:
                    if args.mix and i % 10 == 0:
                        mix_patterns(daemon, args.deadline, i // 10 + w)
                    one_connection(daemon, args.deadline, queries=2)
                    if args.pause:
                        time.sleep(random.uniform(0, args.pause))
                    with lock:
                        counts["ok"] += 1
                except Exception as e:  # noqa: BLE001
                    record(f"thread {w} iteration {i}", e)
                    if len(failures) > 20:
                        return

        t0 = time.time()
        before = counts["ok"]
        threads = [threading.Thread(target=worker, args=(w,)) for w in range(args.threads)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        total = args.threads * args.per_thread
        print(f"concurrent: {counts['ok'] - before}/{total} ok in {time.time() - t0:.1f} s "
              f"({args.threads} threads)", flush=True)
        if not daemon.alive():
            print("scenekbd died:\n" + daemon.log())
            return 1
        # Still serving after the storm?
        try:
            one_connection(daemon, args.deadline)
        except Exception as e:  # noqa: BLE001
            record("final", e)
    print(f"{len(failures)} stalls")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
