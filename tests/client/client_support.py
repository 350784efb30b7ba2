"""Helpers for the client's Python tests: start a stock library(mqi) server
(or scenekbd) and run the scenekb CLI."""
import os
import socket
import subprocess
import sys
import time

SOURCE_DIR = os.environ.get("SCENEKB_SOURCE_DIR",
                            os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
BINARY_DIR = os.environ.get("SCENEKB_BINARY_DIR", os.path.join(SOURCE_DIR, "build"))
SWIPL = os.environ.get("SWIPL", "swipl")


def find_binary(name, subdirs=("client", "server", "examples", "")):
    for sub in subdirs:
        p = os.path.join(BINARY_DIR, sub, name)
        if os.path.exists(p):
            return p
    return None


def real_data(name, probe):
    """The folder of real data set `name` (e.g. "mosd") holding file `probe`,
    from $SCENEKB_DATA or the build's default (../shared/data beside the
    source tree); None, with a SKIPPED line naming what is missing, when
    there is none."""
    for base in (os.environ.get("SCENEKB_DATA"), os.environ.get("SCENEKB_DEFAULT_DATA")):
        if base and os.path.isfile(os.path.join(base, name, probe)):
            return os.path.join(base, name)
    print(f"SKIPPED: real data '{name}' not found: set SCENEKB_DATA or put ../shared/data "
          "beside the source tree")
    return None


def scenekb_cli():
    p = find_binary("scenekb", ("client",))
    if p is None:
        print("scenekb binary not built in", BINARY_DIR)
        sys.exit(1)
    return p


def _login_probe(port, password):
    """True once the server accepts a login (a bare connect/close would make
    an embedded mqi server halt)."""
    try:
        s = socket.create_connection(("127.0.0.1", port), timeout=2)
    except OSError:
        return False
    try:
        body = (password + ".\n").encode()
        s.sendall(f"{len(body)}.\n".encode() + body)
        if not s.recv(4096):
            return False
        s.sendall(b"7.\nclose.\n")
        s.recv(4096)
        return True
    except OSError:
        return False
    finally:
        s.close()


class StockMqi:
    """swipl running mqi_start on a free port with a known password."""

    def __init__(self, password="cli-test", consult=()):
        self.password = password
        args = [SWIPL, "--quiet"]
        for f in consult:
            args += ["-g", f"consult('{f}')"]
        # mqi_start/1 from a goal, not embedded mode: there a client that
        # disconnects without `close` halts the whole server.
        args += ["-g", f'mqi_start([port(_), password("{password}"), write_connection_values(true)])',
                 "-g", "thread_get_message(_)", "-t", "halt"]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        self.port = int(self.proc.stdout.readline())
        self.proc.stdout.readline()
        deadline = time.time() + 10
        while not _login_probe(self.port, password):
            if time.time() > deadline:
                raise RuntimeError("stock mqi server does not accept logins")
            time.sleep(0.05)

    def stop(self):
        self.proc.kill()
        self.proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def run_cli(args, port, password, stdin_text=None, timeout=30, env_extra=None):
    env = dict(os.environ)
    env["SCENEKB_PASSWORD"] = password
    env.pop("SCENEKB_PASSWORD_FILE", None)
    if env_extra:
        env.update(env_extra)
    return subprocess.run([scenekb_cli(), "--port", str(port)] + list(args), input=stdin_text,
                          capture_output=True, text=True, timeout=timeout, env=env)


class LineReader:
    """Reads a subprocess's stdout line by line with a deadline."""

    def __init__(self, proc):
        self.proc = proc
        self.buf = b""
        self.lines = []

    def expect(self, line, timeout=15.0):
        """Waits for the next line; returns it (or None on timeout/EOF)."""
        import select
        deadline = time.time() + timeout
        fd = self.proc.stdout.fileno()
        while b"\n" not in self.buf and time.time() < deadline:
            r, _, _ = select.select([fd], [], [], 0.1)
            if r:
                data = os.read(fd, 4096)
                if not data:
                    break
                self.buf += data
        if b"\n" not in self.buf:
            return None
        got, self.buf = self.buf.split(b"\n", 1)
        got = got.decode()
        self.lines.append(got)
        return got


class Checker:
    """Collects failures so one run reports all of them."""

    def __init__(self):
        self.failures = []

    def eq(self, what, got, want):
        if got != want:
            self.failures.append(f"{what}: got {got!r}, want {want!r}")
            print("FAIL", what, "\n  got: ", repr(got), "\n  want:", repr(want))
        else:
            print("ok  ", what)

    def true(self, what, cond, detail=""):
        if not cond:
            self.failures.append(f"{what}: {detail}")
            print("FAIL", what, detail)
        else:
            print("ok  ", what)

    def finish(self):
        if self.failures:
            print(f"{len(self.failures)} failure(s)")
            sys.exit(1)
        print("all passed")
        sys.exit(0)
