"""scenekbd --http against bad input: the live view's HTTP and WebSocket
sides never block the server or perception.

A raw-socket WebSocket client (RFC 6455 framing written here, so frames can
be malformed on purpose) against `scenekbd --source render:... --loop --http`:
  - HTTP: a request with a 20 KB header gets 413, garbage gets 400, a
    WebSocket upgrade without the session cookie gets 401, one from another
    site's Origin gets 403; an idle connection does not hold up others;
  - WebSocket: a text that is not JSON, an unknown op, a goal that is not a
    string each get an error message and the page stays connected; a fifth
    goal while four run gets "too many"; an unmasked client frame, a
    reserved opcode and a 100 KB message (limit 64 KB) each get the
    connection closed (close code 1002 / 1009), and the daemon goes on;
  - a slow page (small receive buffer, not reading for 5 s while frames and
    updates flow) does not slow perception (now/1 keeps advancing, MQI
    answers at once) nor another page (which keeps getting updates); when
    it reads again, its last update is the KB's current state.
"""
import base64
import http.client
import json
import os
import socket
import struct
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon, SOURCE_DIR  # noqa: E402

SCENE = os.path.join(SOURCE_DIR, "examples", "scenes", "blocks_stack.json")


def http_port(daemon):
    import re
    deadline = time.time() + 30
    while time.time() < deadline:
        m = re.search(r"live view on http://[0-9.]+:(\d+)/", daemon.log())
        if m:
            return int(m.group(1))
        time.sleep(0.05)
    raise AssertionError("no 'live view on' line:\n" + daemon.log())


def login(port, password):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.request("POST", "/login", body="password=" + password,
              headers={"Content-Type": "application/x-www-form-urlencoded"})
    r = c.getresponse()
    r.read()
    cookie = r.getheader("Set-Cookie")
    c.close()
    return r.status, (cookie.split(";")[0] if cookie else None)


class Ws:
    """A minimal WebSocket client over a raw socket."""

    def __init__(self, port, cookie, origin=None, rcvbuf=None):
        self.s = socket.socket()
        if rcvbuf:
            self.s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.s.settimeout(10)
        self.s.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        head = (f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n")
        if cookie:
            head += f"Cookie: {cookie}\r\n"
        if origin:
            head += f"Origin: {origin}\r\n"
        self.s.sendall((head + "\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            chunk = self.s.recv(4096)
            if not chunk:
                break
            self.buf += chunk
        head, _, self.buf = self.buf.partition(b"\r\n\r\n")
        self.status = int(head.split(b" ")[1]) if head else 0

    def send_frame(self, opcode, payload, mask=True, fin=True):
        b0 = (0x80 if fin else 0) | opcode
        n = len(payload)
        if n < 126:
            hdr = struct.pack("!BB", b0, (0x80 if mask else 0) | n)
        elif n < 65536:
            hdr = struct.pack("!BBH", b0, (0x80 if mask else 0) | 126, n)
        else:
            hdr = struct.pack("!BBQ", b0, (0x80 if mask else 0) | 127, n)
        if mask:
            key = os.urandom(4)
            payload = bytes(b ^ key[i % 4] for i, b in enumerate(payload))
            hdr += key
        self.s.sendall(hdr + payload)

    def send_json(self, obj):
        self.send_frame(1, json.dumps(obj).encode())

    def _need(self, n):
        while len(self.buf) < n:
            chunk = self.s.recv(1 << 16)
            if not chunk:
                raise EOFError("connection closed")
            self.buf += chunk

    def _frame(self):
        self._need(2)
        b0, b1 = self.buf[0], self.buf[1]
        n, off = b1 & 0x7F, 2
        if n == 126:
            self._need(4)
            n, off = struct.unpack("!H", self.buf[2:4])[0], 4
        elif n == 127:
            self._need(10)
            n, off = struct.unpack("!Q", self.buf[2:10])[0], 10
        self._need(off + n)
        payload, self.buf = self.buf[off:off + n], self.buf[off + n:]
        return bool(b0 & 0x80), b0 & 0x0F, payload

    def recv(self):
        """(opcode, payload) of the next message (fragments joined)."""
        fin, op, payload = self._frame()
        while not fin:
            fin, cont, more = self._frame()
            if cont >= 8:  # a control frame between fragments
                if cont == 9:
                    self.send_frame(10, more)
                continue
            payload += more
        return op, payload

    def recv_json(self, want=None, timeout=10):
        """The next text message (of type `want`), answering pings."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            op, payload = self.recv()
            if op == 9:
                self.send_frame(10, payload)
            elif op == 8:
                raise EOFError(f"closed: {payload[:2].hex()} {payload[2:]!r}")
            elif op == 1:
                msg = json.loads(payload)
                if want is None or msg.get("type") == want:
                    return msg
        raise AssertionError(f"no {want} message in {timeout}s")

    def expect_close(self, code, timeout=5):
        """The server closes: a close frame with `code` (or the socket ends)."""
        self.s.settimeout(timeout)
        try:
            while True:
                op, payload = self.recv()
                if op == 8:
                    got = struct.unpack("!H", payload[:2])[0] if len(payload) >= 2 else None
                    assert got == code, f"close code {got}, wanted {code}"
                    return got
        except (EOFError, ConnectionResetError):
            return None

    def close(self):
        self.s.close()


def answer(ws, goal, timeout=10):
    ws.send_json({"op": "query", "id": 7, "goal": goal})
    return ws.recv_json("answer", timeout)["reply"]


def check_alive(port, cookie, daemon):
    ws = Ws(port, cookie)
    assert ws.status == 101
    assert ws.recv_json("hello")["frames"] is True
    reply = answer(ws, "now(T)")
    assert reply["functor"] == "true", reply
    ws.close()
    with daemon.mqi() as mqi:
        with mqi.create_thread() as t:
            assert t.query("now(T)")


def main():
    with ScenekbDaemon(args=["--source", "render:" + SCENE, "--loop", "--rate", "10",
                             "--http", "127.0.0.1:0"]) as d:
        port = http_port(d)
        status, cookie = login(port, d.password)
        assert status == 303 and cookie, (status, cookie)
        assert login(port, "wrong")[0] == 401

        # -- HTTP
        idle = socket.create_connection(("127.0.0.1", port))  # never sends a byte
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        c.request("GET", "/", headers={"X-Big": "x" * 20000})
        r = c.getresponse()
        assert r.status == 413, r.status
        r.read()
        c.close()
        s = socket.create_connection(("127.0.0.1", port), timeout=10)
        s.sendall(b"\x16\x03\x01 not http at all\r\n\r\n")
        assert b" 400 " in s.recv(4096)
        s.close()
        assert Ws(port, None).status == 401
        assert Ws(port, cookie, origin="http://evil.example").status == 403
        print("HTTP: 413 for a 20 KB header, 400 for garbage, 401 without cookie, 403 cross-origin")

        # -- WebSocket messages the page understands, and ones it does not
        ws = Ws(port, cookie)
        assert ws.status == 101
        ws.recv_json("hello")
        ws.send_frame(1, b"this is not json")
        assert "JSON" in ws.recv_json("error")["error"]
        ws.send_json({"op": "drop_tables", "id": 1})
        assert "unknown op" in ws.recv_json("error")["error"]
        ws.send_json({"op": "query", "id": 2, "goal": 5})
        assert "string" in ws.recv_json("error")["error"]
        ws.send_json({"op": 5})
        ws.recv_json("error")
        for i in range(5):
            ws.send_json({"op": "query", "id": 100 + i, "goal": "sleep(0.5)"})
        err = ws.recv_json("error")
        assert err["id"] == 104 and "too many" in err["error"], err
        replies = [ws.recv_json("answer") for _ in range(4)]
        assert all(r["reply"]["functor"] == "true" for r in replies), replies
        reply = answer(ws, "shell('touch /tmp/scenekb_pwned')")
        assert reply["functor"] == "exception", reply
        assert not os.path.exists("/tmp/scenekb_pwned")
        ws.close()
        print("WebSocket: errors for bad JSON/op/goal, 4 goals in flight, shell/1 refused")

        # -- malformed frames: closed, the daemon goes on
        for what, frame, code in [
                ("unmasked frame", lambda w: w.send_frame(1, b'{"op":"query"}', mask=False), 1002),
                ("reserved opcode", lambda w: w.send_frame(3, b"x"), 1002),
                ("100 KB message", lambda w: w.send_frame(1, b"[" + b"1," * 50000 + b"1]"), 1009)]:
            w = Ws(port, cookie)
            w.recv_json("hello")
            frame(w)
            w.expect_close(code)
            w.close()
            check_alive(port, cookie, d)
            print(f"{what}: closed ({code}); daemon still serving")

        # -- a slow page
        with d.mqi() as mqi:
            with mqi.create_thread() as t:
                slow = Ws(port, cookie, rcvbuf=4096)
                assert slow.status == 101
                fast = Ws(port, cookie)
                fast.recv_json("hello")
                step0 = t.query("now(T)")[0]["T"]
                t0 = time.time()
                updates, worst = 0, 0.0
                while time.time() - t0 < 5:
                    q0 = time.time()
                    t.query("on(X, Y)")
                    worst = max(worst, time.time() - q0)
                    fast.s.settimeout(0.2)
                    try:
                        op, payload = fast.recv()
                        if op == 1 and json.loads(payload)["type"] == "update":
                            updates += 1
                        elif op == 9:
                            fast.send_frame(10, payload)
                    except socket.timeout:
                        pass
                step1 = t.query("now(T)")[0]["T"]
                print(f"slow page for 5 s: perception {step0} -> {step1}, other page {updates} "
                      f"updates, slowest MQI query {worst * 1000:.1f} ms")
                assert step1 - step0 >= 20, "perception slowed down"
                assert updates >= 10, "the other page stopped getting updates"
                assert worst < 1.0
                # The slow page reads again: it has skipped frames, not facts.
                slow.s.settimeout(10)
                last, frames = None, 0
                deadline = time.time() + 10
                now = None
                while time.time() < deadline:
                    op, payload = slow.recv()
                    if op == 2:
                        frames += 1
                    elif op == 9:
                        slow.send_frame(10, payload)
                    elif op == 1 and json.loads(payload)["type"] == "update":
                        last = json.loads(payload)
                        sol = last["replies"][-1]["args"][0][0]
                        got = {b["args"][0]: b["args"][1] for b in sol}
                        now = t.query("now(T)")[0]["T"]
                        if got["T"] == now:
                            break
                assert last is not None and got["T"] == now, (got.get("T"), now)
                print(f"slow page caught up at step {now}, {frames} frames on the way (10/s sent)")
                slow.close()
                fast.close()
        idle.close()
        check_alive(port, cookie, d)
    print("test_live_view_bad_input: OK")


if __name__ == "__main__":
    main()
