"""The scenekb CLI (query, --json, exit codes, console via stdin and a pty,
watch) against a stock library(mqi) server loaded with a fake scene."""
import json
import re
import os
import pty
import select
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.environ.get(
    "SCENEKB_SOURCE_DIR", os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))),
    "tests", "client"))
import client_support as cs  # noqa: E402

FAKE_SCENE = os.path.join(cs.SOURCE_DIR, "tests", "client", "fake_scene.pl")


def test_query(c, srv):
    r = cs.run_cli(["query", "member(X-Y, [a-1, b-f(c,d)])"], srv.port, srv.password)
    c.eq("query two solutions", r.stdout, "X = a,\nY = 1 ;\nX = b,\nY = f(c, d).\n")
    c.eq("query exit 0", r.returncode, 0)
    r = cs.run_cli(["query", "fail"], srv.port, srv.password)
    c.eq("false output", r.stdout, "false.\n")
    c.eq("false exit 1", r.returncode, 1)
    r = cs.run_cli(["query", "true."], srv.port, srv.password)
    c.eq("true output", (r.stdout, r.returncode), ("true.\n", 0))
    r = cs.run_cli(["query", "X = Y, Z = f(X, _), W = (a:-b), U = 'ü', Q = 'hello world'"],
                   srv.port, srv.password)
    c.eq("toplevel-style bindings", r.stdout,
         "X = Y,\nZ = f(X, _),\nW = (a:-b),\nU = ü,\nQ = 'hello world'.\n")
    r = cs.run_cli(["query", "atom_length(a, b)"], srv.port, srv.password)
    c.eq("exception exit 2", r.returncode, 2)
    # As swipl prints it (print_message/2 text, rendered by the server).
    c.eq("exception on stderr", r.stderr,
         "ERROR: Type error: `integer' expected, found `b' (an atom)\n")
    r = cs.run_cli(["query", "foo("], srv.port, srv.password)
    c.eq("syntax error exit 2", r.returncode, 2)
    c.eq("syntax error with swipl's ** here ** marker", r.stderr,
         "ERROR: Syntax error: Unexpected end of clause\nERROR: foo(\nERROR: ** here **\n"
         "ERROR:  . \n")
    r = cs.run_cli(["query", "sleep(5)", "--timeout", "0.2"], srv.port, srv.password)
    c.eq("time limit exit 2", r.returncode, 2)
    c.eq("time limit named", r.stderr, "ERROR: Time limit exceeded\n")
    r = cs.run_cli(["query", "true"], srv.port, "wrong")
    c.eq("wrong password exit 2", r.returncode, 2)
    c.true("wrong password named", "authentication failed" in r.stderr, r.stderr)
    # --password-file beats the environment.
    pwfile = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"scenekb-cli-pw-{os.getpid()}")
    with open(pwfile, "w") as f:
        f.write(srv.password + "\n")
    r = cs.run_cli(["--password-file", pwfile, "query", "true"], srv.port, "wrong")
    os.unlink(pwfile)
    c.eq("password file", (r.stdout, r.returncode), ("true.\n", 0))
    free = cs.socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    r = cs.run_cli(["query", "true"], port, srv.password)
    c.eq("refused exit 2", r.returncode, 2)
    c.true("refused named", "connection refused" in r.stderr and str(port) in r.stderr, r.stderr)


def test_json(c, srv):
    r = cs.run_cli(["query", "--json", "member(X, [a, 1, 2.5, f(y, [z])])"], srv.port, srv.password)
    c.eq("json exit 0", r.returncode, 0)
    doc = json.loads(r.stdout)
    c.eq("json result", doc["result"], "true")
    c.eq("json solutions", doc["solutions"],
         [{"X": "a"}, {"X": 1}, {"X": 2.5}, {"X": {"functor": "f", "args": ["y", ["z"]]}}])
    r = cs.run_cli(["query", "--json", "fail"], srv.port, srv.password)
    c.eq("json false", (json.loads(r.stdout), r.returncode), ({"result": "false", "solutions": []}, 1))
    r = cs.run_cli(["query", "--json", "X is 1/0"], srv.port, srv.password)
    doc = json.loads(r.stdout)
    c.eq("json error", (doc["result"], doc["error"]["term"]["functor"], r.returncode),
         ("error", "evaluation_error", 2))
    c.true("json error text", "evaluation error" in doc["error"].get("text", ""), doc)
    c.eq("json error only on stdout", r.stderr, "")
    # Unbound variables as MQI sends them: "_" once, "A", "B" when shared.
    r = cs.run_cli(["query", "--json", "X = f(Y, Z, Z, _)"], srv.port, srv.password)
    c.eq("json variables (MQI convention)", json.loads(r.stdout)["solutions"],
         [{"X": {"functor": "f", "args": ["A", "B", "B", "_"]}, "Y": "A", "Z": "B"}])


def test_console_stdin(c, srv):
    # Piped input: every answer is printed (no line is eaten as the answer
    # to "more?"), as `scenekb query` does.
    script = ("member(X,\n  [a,b,c]).\n"          # multi-line goal
              "help.\n"
              "fail.\n"
              "member(X, [p, q]).\n"
              "X is 1/0.\n"
              "format(\"hi ~w~n\", [there]), _Hidden = 1, Y = 2.\n"
              "member(X, [1, 2]), format(\"x~w~n\", [X]).\n"
              "halt.\nX = never_run.\n")
    r = cs.run_cli(["console"], srv.port, srv.password, stdin_text=script)
    out = r.stdout
    c.eq("console exit 0", r.returncode, 0)
    c.true("console multi-line, all answers", "X = a ;\nX = b ;\nX = c.\n" in out, out)
    c.true("console help", "next solution" in out, out)
    c.true("console false", "false.\n" in out, out)
    c.true("console last answer ends with .", "X = p ;\nX = q.\n" in out, out)
    c.true("console error as swipl prints it",
           "ERROR: " in r.stderr and "Arithmetic: evaluation error" in r.stderr, r.stderr)
    c.true("console shows the goal's output, hides _X", "hi there\nY = 2.\n" in out, out)
    c.true("console output before each answer", "x1\nX = 1 ;\nx2\nX = 2.\n" in out, out)
    c.true("console halt stops", "never_run" not in out, out)


def read_until(fd, needle, timeout=10.0):
    buf = b""
    deadline = time.time() + timeout
    while needle.encode() not in buf and time.time() < deadline:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            try:
                data = os.read(fd, 4096)
            except OSError:
                break
            if not data:
                break
            buf += data
    return buf.decode(errors="replace")


def test_console_pty(c, srv):
    pid, fd = pty.fork()
    if pid == 0:
        env = dict(os.environ, SCENEKB_PASSWORD=srv.password, HOME=os.environ.get("TMPDIR", "/tmp"),
                   TERM="dumb")
        os.execve(cs.scenekb_cli(), [cs.scenekb_cli(), "--port", str(srv.port), "console"], env)
    try:
        c.true("pty banner", "?- " in read_until(fd, "?- "))
        os.write(fd, b"between(1, 3,\r")
        c.true("pty continuation prompt", "|" in read_until(fd, "|"))
        os.write(fd, b"X).\r")
        out = read_until(fd, "X = 1 ")
        c.true("pty first answer", "X = 1 " in out, out)
        os.write(fd, b"x")
        out = read_until(fd, "Action? ")
        c.true("pty unknown key says so", "Unknown action: x (h for help)" in out, out)
        os.write(fd, b";")
        out = read_until(fd, "X = 2 ")
        c.true("pty ; gives next", "X = 2 " in out, out)
        os.write(fd, b"\r")
        out = read_until(fd, "?- ")
        c.true("pty enter stops", "?- " in out, out)
        # Ctrl-C cancels a running goal and the console goes on.
        os.write(fd, b"sleep(20).\r")
        time.sleep(0.5)
        start = time.time()
        os.write(fd, b"\x03")
        out = read_until(fd, "?- ")
        c.true("pty Ctrl-C cancels", "Cancelled" in out and time.time() - start < 5, out)
        os.write(fd, b"X = after.\r")
        out = read_until(fd, "X = after")
        c.true("pty usable after cancel", "X = after" in out, out)
        os.write(fd, b"halt.\r")
        _, status = os.waitpid(pid, 0)
        c.eq("pty exit", os.waitstatus_to_exitcode(status), 0)
    finally:
        try:
            os.kill(pid, 9)
        except OSError:
            pass
        os.close(fd)


def test_watch(c, srv):
    env = dict(os.environ, SCENEKB_PASSWORD=srv.password)
    commit = lambda facts: cs.run_cli(["query", f"scene_commit({facts})"], srv.port, srv.password)
    commit("[on(a, b), clear(a)]")
    w = subprocess.Popen([cs.scenekb_cli(), "--port", str(srv.port), "watch", "on(X, Y)", "--count", "4"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    out = cs.LineReader(w)
    # Each commit waits for the line it must produce, so a loaded machine
    # cannot merge two steps into one change.
    try:
        line = out.expect("= on(a,b)")
        c.true("watch initial (marked =, with step)",
               line is not None and re.fullmatch(r"= on\(a,b\)  % step \d+(, stamp [\d.]+)?", line), line)
        commit("[on(a, b), on(c, a)]")
        c.eq("watch addition", (out.expect("+ on(c,a)") or "").split("  %")[0], "+ on(c,a)")
        commit("[on(c, a), clear(b)]")           # unrelated change to clear/1 too
        c.eq("watch removal", (out.expect("- on(a,b)") or "").split("  %")[0], "- on(a,b)")
        commit("[on(c, a), clear(b), clear(d)]")  # no on/2 change: no output
        commit("[]")
        c.eq("watch last removal", (out.expect("- on(c,a)") or "").split("  %")[0], "- on(c,a)")
        c.eq("watch exit after --count", w.wait(timeout=15), 0)
    finally:
        w.kill()
        w.wait()


def main():
    c = cs.Checker()
    with cs.StockMqi(consult=[FAKE_SCENE]) as srv:
        for t in (test_query, test_json, test_console_stdin, test_console_pty, test_watch):
            print("--", t.__name__)
            t(c, srv)
    c.finish()


if __name__ == "__main__":
    main()
