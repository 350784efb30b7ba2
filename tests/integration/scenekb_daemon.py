"""Start a real scenekbd on a free port for tests (and benchmarks).

    from scenekb_daemon import ScenekbDaemon
    with ScenekbDaemon(facts="examples/facts/blocks.facts", admin=True) as d:
        d.host, d.port, d.password            # read role
        d.write_password, d.admin_password    # None unless asked for
        d.unix_socket                         # None unless unix=True
        mqi = d.mqi()                         # swiplserver.PrologMQI (read role)
        mqi = d.mqi(role="admin")

The daemon binary is $SCENEKBD, else $SCENEKB_BINARY_DIR/server/scenekbd,
else the first build*/server/scenekbd under the source tree. Everything the
daemon writes to stderr is kept in d.log_path (printed if start-up fails).
"""
import glob
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

SOURCE_DIR = os.environ.get(
    "SCENEKB_SOURCE_DIR", os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def find_scenekbd():
    if os.environ.get("SCENEKBD"):
        return os.environ["SCENEKBD"]
    binary_dir = os.environ.get("SCENEKB_BINARY_DIR")
    if binary_dir:
        path = os.path.join(binary_dir, "server", "scenekbd")
        if os.path.exists(path):
            return path
    candidates = sorted(glob.glob(os.path.join(SOURCE_DIR, "build*", "server", "scenekbd")),
                        key=os.path.getmtime, reverse=True)
    if candidates:
        return candidates[0]
    raise FileNotFoundError("scenekbd not found: set SCENEKBD or SCENEKB_BINARY_DIR")


def find_binary(rel):
    """A built binary by its path in the build tree (e.g. perception/scenekb-render):
    under $SCENEKB_BINARY_DIR, else the newest build*/ under the source tree."""
    binary_dir = os.environ.get("SCENEKB_BINARY_DIR")
    if binary_dir and os.path.exists(os.path.join(binary_dir, rel)):
        return os.path.join(binary_dir, rel)
    candidates = sorted(glob.glob(os.path.join(SOURCE_DIR, "build*", rel)), key=os.path.getmtime,
                        reverse=True)
    if not candidates:
        raise FileNotFoundError(f"{rel} not found: set SCENEKB_BINARY_DIR")
    return candidates[0]


class ScenekbDaemon:
    """A scenekbd process serving on an ephemeral 127.0.0.1 port."""

    def __init__(self, facts=None, rate=None, write=False, admin=False, unix=False,
                 args=(), startup_timeout=30.0):
        self.facts = facts
        self.rate = rate
        self.want_write = write
        self.want_admin = admin
        self.want_unix = unix
        self.extra_args = list(args)
        self.startup_timeout = startup_timeout
        self.process = None
        self.host = "127.0.0.1"
        self.port = None
        self.password = None
        self.write_password = None
        self.admin_password = None
        self.unix_socket = None
        self.tmpdir = None
        self.log_path = None

    # -- lifecycle ------------------------------------------------------
    def start(self):
        self.tmpdir = tempfile.mkdtemp(prefix="scenekbd_")
        port_file = os.path.join(self.tmpdir, "port")
        read_pw = os.path.join(self.tmpdir, "read.pw")
        cmd = [find_scenekbd(), "--listen", "127.0.0.1:0", "--port-file", port_file,
               "--password-file", read_pw]
        if self.want_write:
            cmd += ["--write-password-file", os.path.join(self.tmpdir, "write.pw")]
        if self.want_admin:
            cmd += ["--admin-password-file", os.path.join(self.tmpdir, "admin.pw")]
        if self.want_unix:
            self.unix_socket = os.path.join(self.tmpdir, "mqi.sock")
            cmd += ["--unix", self.unix_socket]
        if self.facts:
            facts = self.facts if os.path.isabs(self.facts) else os.path.join(SOURCE_DIR, self.facts)
            cmd += ["--facts", facts]
        if self.rate is not None:
            cmd += ["--rate", str(self.rate)]
        cmd += self.extra_args
        self.log_path = os.path.join(self.tmpdir, "scenekbd.log")
        self._log = open(self.log_path, "wb")
        self.process = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT)
        deadline = time.time() + self.startup_timeout
        while time.time() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"scenekbd exited with {self.process.returncode}:\n{self.log()}")
            if os.path.exists(port_file):
                with open(port_file) as f:
                    text = f.read().strip()
                if text:
                    self.port = int(text)
                    break
            time.sleep(0.02)
        else:
            self.stop()
            raise RuntimeError(f"scenekbd did not start in {self.startup_timeout}s:\n{self.log()}")
        self.password = self._read(read_pw)
        if self.want_write:
            self.write_password = self._read(os.path.join(self.tmpdir, "write.pw"))
        if self.want_admin:
            self.admin_password = self._read(os.path.join(self.tmpdir, "admin.pw"))
        return self

    def stop(self, timeout=10.0):
        """SIGTERM, then SIGKILL after `timeout`. Returns the exit code."""
        rc = None
        if self.process is not None:
            if self.process.poll() is None:
                self.process.send_signal(signal.SIGTERM)
                try:
                    self.process.wait(timeout)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()
            rc = self.process.returncode
            self.process = None
            self._log.close()
        if self.tmpdir and not os.environ.get("SCENEKB_KEEP_TMP"):
            shutil.rmtree(self.tmpdir, ignore_errors=True)
            self.tmpdir = None
        return rc

    def wait_for_step(self, step, timeout=10.0):
        """Waits until now/1 (read role) is at least `step` (e.g. the last
        step of a --facts replay); returns now/1."""
        import re
        from raw_mqi import RawMqi
        c = RawMqi(self.port, self.password, timeout=timeout)
        deadline = time.time() + timeout
        try:
            while True:
                m = re.search(rb'"N",(-?\d+)', c.call("run(now(N), -1).\n"))
                now = int(m.group(1)) if m else -2
                if now >= step or time.time() > deadline:
                    return now
                time.sleep(0.05)
        finally:
            c.s.close()

    def alive(self):
        return self.process is not None and self.process.poll() is None

    def log(self):
        try:
            with open(self.log_path, "rb") as f:
                return f.read().decode("utf-8", "replace")
        except (OSError, TypeError):
            return ""

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # -- clients ----------------------------------------------------------
    def password_for(self, role="read"):
        return {"read": self.password, "write": self.write_password,
                "admin": self.admin_password}[role]

    def mqi(self, role="read", unix=False, **kwargs):
        """A swiplserver.PrologMQI connected to this daemon (not launching one)."""
        from swiplserver import PrologMQI
        if unix:
            return PrologMQI(launch_mqi=False, unix_domain_socket=self.unix_socket,
                             password=self.password_for(role), **kwargs)
        return PrologMQI(launch_mqi=False, port=self.port, password=self.password_for(role),
                         **kwargs)

    @staticmethod
    def _read(path):
        deadline = time.time() + 5
        while time.time() < deadline:
            if os.path.exists(path):
                with open(path) as f:
                    text = f.read().strip()
                if text:
                    return text
            time.sleep(0.02)
        raise RuntimeError(f"password file {path} not written")


def remove_work_dir(work):
    """Removes a test's scratch folder, unless SCENEKB_KEEP_TMP asks to keep it."""
    if not os.environ.get("SCENEKB_KEEP_TMP"):
        shutil.rmtree(work, ignore_errors=True)


class Checks:
    """A test script's check: `check(cond, what)` prints `ok` or `FAIL` and the
    check, keeps a failed one in the list given (what `report` ends with), and
    returns cond."""

    def __init__(self, failures):
        self.failures = failures

    def __call__(self, cond, what):
        print(("ok   " if cond else "FAIL ") + what)
        if not cond:
            self.failures.append(what)
        return cond


def report(failures):
    """Ends a single-check-list test script: the failed checks and exit 1, or
    the plain closing line ctest's log shows."""
    if failures:
        print(f"{len(failures)} checks failed:", *failures, sep="\n  ")
        sys.exit(1)
    print("1 passed, 0 failed")
