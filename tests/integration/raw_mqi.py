"""A minimal raw-socket MQI client for tests and benchmarks: exact command
texts in, reply bytes out (MQI framing `<bytes>.\\n<text>`, leading `.`
heartbeats skipped). The reference client is swiplserver; this one sends
the texts it is given unchanged and costs little per query.

    c = RawMqi(port, password)      # authenticates; c.auth_reply is the reply
    reply = c.call("run(on(X, Y), -1).\\n")
"""
import socket
import time

QUICKACK = getattr(socket, "TCP_QUICKACK", 12)


class RawMqi:
    def __init__(self, port, password, timeout=None):
        for attempt in range(50):  # stock MQI's listen backlog is 5
            try:
                self.s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
                break
            except ConnectionRefusedError:
                time.sleep(0.05 * (attempt + 1))
        else:
            raise ConnectionError(f"cannot connect to port {port}")
        self.s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""
        self.auth_reply = self.call(password + ".\n")

    def call(self, text):
        """Sends one command text; returns the reply's bytes."""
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
