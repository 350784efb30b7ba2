"""Runs a README's recipes the way a user types them.

A recipe is a fenced code block right after a `<!-- recipe: NAME -->`
comment in a Markdown file. Its command lines (with `\\` continuations) run
as one bash script in a scratch directory that looks like the source tree
(build -> the build tree, examples, client, .ci -> the sources), so relative
paths work as typed. `# ` lines right after a command are its expected output;
`run()` returns each command's output and exit code beside them.

Two things differ from a terminal, both about waiting and ports:
  - a command ending in `&` (the daemon) is followed by a wait until
    127.0.0.1:$SCENEKB_PORT accepts connections, as a user waits for it;
  - `export SCENEKB_PORT=N` (the recipe's "any free port") gets a free port
    picked by the test, so tests running at once do not collide; without such
    a line SCENEKB_PORT is set to a free port in the environment (the
    recipe then means the default 7474).
Background processes are killed by their pid when the script ends.
"""
import os
import re
import socket
import subprocess
import tempfile

SOURCE_DIR = os.environ.get(
    "SCENEKB_SOURCE_DIR", os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
BINARY_DIR = os.environ.get("SCENEKB_BINARY_DIR", os.path.join(SOURCE_DIR, "build"))


def recipes(markdown_path):
    """{name: [lines]} of the recipe blocks of a Markdown file."""
    text = open(markdown_path, encoding="utf-8").read()
    out = {}
    for m in re.finditer(r"<!-- recipe: ([\w-]+) -->\s*\n```[a-z]*\n(.*?)```", text, re.S):
        out[m.group(1)] = m.group(2).splitlines()
    return out


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def split(lines):
    """[(command, expected output lines or None)]: continuations joined."""
    steps, cur = [], ""
    for line in lines:
        if not cur and line.startswith("#") and steps:
            out = steps[-1][1] if steps[-1][1] is not None else []
            out.append(line[2:] if line.startswith("# ") else line[1:])
            steps[-1] = (steps[-1][0], out)
            continue
        if not line.strip() and not cur:
            continue
        cur += line + "\n"
        if not line.rstrip().endswith("\\"):
            steps.append((cur.rstrip("\n"), None))
            cur = ""
    if cur:
        steps.append((cur.rstrip("\n"), None))
    return steps


def script(steps, outdir):
    body = ["pids=()", "trap 'for p in \"${pids[@]}\"; do kill $p 2>/dev/null; done; "
            "wait 2>/dev/null' EXIT"]
    for i, (c, _) in enumerate(steps):
        if re.match(r"export SCENEKB_PORT=\S+", c):
            body.append("export SCENEKB_PORT=$SCENEKB_TEST_PORT")
            continue
        if c.rstrip().endswith("&"):
            body.append(c)
            body.append("pids+=($!)")
            body.append("for _ in $(seq 300); do (exec 3<>/dev/tcp/127.0.0.1/$SCENEKB_PORT) "
                        "2>/dev/null && break; sleep 0.1; done")
        else:
            out = os.path.join(outdir, f"{i}.out")
            body.append(f"{c} > {out}\necho $? > {out}.rc; cat {out}")
    return "\n".join(body) + "\n"


def scratch_tree():
    d = tempfile.mkdtemp(prefix="scenekb-recipe-")
    for name in ("examples", "client", "prolog", ".ci"):
        os.symlink(os.path.join(SOURCE_DIR, name), os.path.join(d, name))
    os.symlink(BINARY_DIR, os.path.join(d, "build"))
    return d


def run(lines, env=None, timeout=300, cwd=None):
    """Runs a recipe. Returns (CompletedProcess, [(command, expected, got, rc)],
    cwd): expected is None for commands without `# ` output lines, got and rc
    (exit code) None for background commands."""
    steps = split(lines)
    cwd = cwd or scratch_tree()
    outdir = tempfile.mkdtemp(prefix="scenekb-recipe-out-")
    port = free_port()
    e = dict(os.environ if env is None else env)
    for k in ("SCENEKB_PASSWORD", "SCENEKB_PASSWORD_FILE", "SCENEKB_UNIX", "SCENEKB_HOST"):
        e.pop(k, None)
    e["SCENEKB_TEST_PORT"] = str(port)
    e["SCENEKB_PORT"] = str(port)
    r = subprocess.run(["bash", "-c", script(steps, outdir)], cwd=cwd, env=e, capture_output=True,
                       text=True, timeout=timeout)
    results = []
    for i, (c, expected) in enumerate(steps):
        path = os.path.join(outdir, f"{i}.out")
        got = open(path).read().splitlines() if os.path.exists(path) else None
        rc = int(open(path + ".rc").read()) if os.path.exists(path + ".rc") else None
        results.append((c, expected, got, rc))
    return r, results, cwd
