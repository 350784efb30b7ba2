"""scenekbd answers exactly as stock library(mqi) does: the same goals are
run against a stock `swipl mqi_start` and a scenekbd (read role) serving the
same facts, and the replies are compared.

Compared byte for byte after removing the whitespace outside JSON strings:
stock writes its replies with json_write/2's pretty layout (newlines, tabs,
spaces after commas), scenekbd writes the same JSON compactly; the keys are
in the same (standard) order and numbers, strings and escapes are the same
bytes. The replies are also compared as parsed JSON.

Known, deliberate differences (checked below, not hidden):
  - floats inf and nan: stock writes 1.0Inf / 1.5NaN, which is not JSON (the
    stock Python client cannot parse it); scenekbd writes Infinity / NaN,
    which Python's json module reads.
  - rationals (1r3): stock writes {"args": [], "functor": 0.333...} (the
    rational taken apart as a compound); scenekbd writes the string "1r3".
Not compared: `X = json([a=1])`, on which stock mqi_start (Debian 9.0.4)
drops the connection.
"""
import json
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from raw_mqi import RawMqi  # noqa: E402

GOALS = [
    "on(X, Y)", "fail", "X = abc", "X = 'hello world'", "X = 'it''s'", "X = '[]'", "X = ''",
    "X = \"a string\"", "X = \"\"", "X = \"a\\\"b\"", "X = \"tab\\there\"", "X = \"\\u0001\"",
    "X = \"é\\n\"", "X = 'Ω'", "X = true", "X = @(true)", "X = null", "X = @(null)",
    "X = 1", "X = -5", "X = 2147483647", "X = 2147483648", "X = -2147483648",
    "X = 3000000000", "X = 12345678901234567890",
    "X = 1.0", "X = 0.1", "X = -0.0", "X = 2.5", "X = 1.0e10", "X = 1.0e15", "X = 1.0e-10",
    "X = 123456789012.5", "X = 1.5e300",
    "X = []", "X = [1, 2.5, \"s\", a]", "X = [a|b]", "X = [A|B]", "X = [[1], [2, [3]]]",
    "X = f(x)", "X = f(_)", "X = f(A, B, A)", "X = f(Y), Y = 1", "X = (a :- b)",
    "X = f(g(h(1)))", "X = 'hello'(world)", "X = point{x: 1, y: \"s\"}",
    "member(X, [a, b, c])", "length(L, 2)", "X = \"\\\\\"", "throw(oops)", "throw(f(x))",
    "atom_length(X, 3)",
]


def normalize(raw):
    """The reply with all whitespace outside JSON strings removed."""
    out, in_str, esc = [], False, False
    for ch in raw.decode("utf-8"):
        if in_str:
            out.append(ch)
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
            out.append(ch)
        elif not ch.isspace():
            out.append(ch)
    return "".join(out)


def Raw(port, password):
    return RawMqi(port, password, timeout=10)


def main():
    tmp = tempfile.mkdtemp(prefix="json_conf_")
    facts = ["on(o0, o1)", "on(o2, o3)", "object(o0)"]
    ffile = os.path.join(tmp, "kb.facts")
    with open(ffile, "w") as f:
        f.write(f"step(0.0, [{', '.join(facts)}]).\n")
    pl = os.path.join(tmp, "kb.pl")
    with open(pl, "w") as f:
        f.write(":- dynamic on/2, object/1.\n" + "".join(x + ".\n" for x in facts))
    stock = subprocess.Popen([os.environ.get("SWIPL", "swipl"), "--quiet", "-g", "mqi_start",
                              "-t", "halt", pl, "--", "--write_connection_values=true"],
                             stdout=subprocess.PIPE)
    failures = []
    try:
        line = b""
        while not line.strip().isdigit():
            line = stock.stdout.readline()
            if not line:
                raise RuntimeError("stock mqi_start did not start")
        sport, spw = int(line), stock.stdout.readline().decode().strip()
        with ScenekbDaemon(facts=ffile, args=["--quiet"]) as d:
            ours, theirs = Raw(d.port, d.password), Raw(sport, spw)
            for goal in GOALS:
                cmd = f"run(({goal}), -1).\n"
                a, b = ours.call(cmd), theirs.call(cmd)
                if normalize(a) != normalize(b):
                    failures.append(f"{goal}:\n  scenekbd {normalize(a)}\n  stock    {normalize(b)}")
                elif json.loads(a) != json.loads(b):
                    failures.append(f"{goal}: parsed JSON differs")
                else:
                    print(f"ok   {goal}: {normalize(a)[:100]}")
            # The documented differences.
            a, b = ours.call("run((X is inf, Y is nan), -1).\n"), theirs.call(
                "run((X is inf, Y is nan), -1).\n")
            assert b"1.0Inf" in b and b"1.5NaN" in b, b
            v = json.loads(a)["args"][0][0]
            assert v[0]["args"][1] == float("inf") and v[1]["args"][1] != v[1]["args"][1], a
            print("ok   inf/nan: stock writes 1.0Inf/1.5NaN (not JSON), scenekbd Infinity/NaN")
            a = ours.call("run(X = 1r3, -1).\n")
            assert json.loads(a)["args"][0][0][0]["args"][1] == "1r3", a
            print("ok   1r3: scenekbd writes the string \"1r3\"")
            for c in (ours, theirs):
                c.call("close.\n")
    finally:
        stock.kill()
    for f in failures:
        print("FAIL", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
