"""The tools behave alike and say what they do: scenekbd's labelled
port/password lines, --models created only when learning (and logged), the
summary line counting objects seen but not yet believed (on a 2-frame
replay: the truth is the renderer's object count, believed needs 3 frames of
segmentation alone), and one exit-code convention for scenekb, scenekbd,
scenekb-train, -eval, -segment, -render and the planner example: 0 ok,
1 false/failed, 2 usage or error (never CLI11's 105-109)."""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "client"))
import client_support as cs  # noqa: E402
from scenekb_daemon import SOURCE_DIR, find_scenekbd  # noqa: E402

BIN = os.environ.get("SCENEKB_BINARY_DIR", os.path.join(SOURCE_DIR, "build"))
TOOLS = {
    "scenekb": os.path.join(BIN, "client", "scenekb"),
    "scenekbd": find_scenekbd(),
    "scenekb-train": os.path.join(BIN, "perception", "scenekb-train"),
    "scenekb-eval": os.path.join(BIN, "perception", "scenekb-eval"),
    "scenekb-segment": os.path.join(BIN, "perception", "scenekb-segment"),
    "scenekb-render": os.path.join(BIN, "perception", "scenekb-render"),
    "example_planner_preconditions": os.path.join(BIN, "examples", "example_planner_preconditions"),
}
SCENE = os.path.join(SOURCE_DIR, "examples", "scenes", "blocks_stack.json")
C = cs.Checker()


def check(cond, what, detail=""):
    C.true(what, cond, str(detail)[:3000])


def run(args, timeout=60, **kw):
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, **kw)


def test_exit_codes():
    for name, path in TOOLS.items():
        r = run([path, "--no-such-option"])
        check(r.returncode == 2, f"{name} --no-such-option exits 2", r.returncode)
        r = run([path, "--help"])
        check(r.returncode == 0, f"{name} --help exits 0", r.returncode)
    r = run([TOOLS["scenekb"], "qurey", "on(X, Y)"])
    check(r.returncode == 2 and "unknown command 'qurey'" in r.stderr,
          "scenekb names a mistyped command", r.stderr)
    r = run([TOOLS["scenekb-train"], "scene", SCENE, "--models", "/tmp/x", "--scenario", "moon"])
    check(r.returncode == 2 and "moon" in r.stderr, "scenekb-train --scenario is a checked choice",
          r.stderr)
    r = run([TOOLS["scenekb-train"], "crops", "--help"])
    check("--models" in r.stdout and "--library" not in r.stdout and "color/2" in r.stdout,
          "scenekb-train crops: --models, every option explained", r.stdout)
    r = run([TOOLS["scenekb-segment"], "--help"])
    check("tiff:DIR" in r.stdout and "=tabletop" in r.stdout,
          "scenekb-segment --help: source specs and defaults", r.stdout)
    r = run([TOOLS["scenekb-render"], "/no/such/scene.json", "/tmp/out"])
    check(r.returncode == 2, "scenekb-render of a missing scene exits 2", r.returncode)
    r = run([TOOLS["scenekb-eval"], "--suite", "real", "--data", "/tmp", "--shift", "9,0"])
    check(r.returncode == 2 and "--shift" in r.stderr, "scenekb-eval --shift is range-checked",
          r.stderr)
    r = run([TOOLS["scenekb-eval"], "--suite", "real", "--data", "/tmp", "--phases", "--mirror"])
    check(r.returncode == 2 and "--phases" in r.stderr,
          "scenekb-eval --phases with --mirror is refused, saying why", r.stderr)


def test_eval_phases():
    mosd = cs.real_data("mosd", "learn21.pcd")
    if mosd is None:  # (eval --phases skipped)
        return
    # A stack of three boxes (learn21), as a user would type it.
    r = run([TOOLS["scenekb-eval"], "--suite", "real", "--data", os.path.join(mosd, "learn21.pcd"),
             "--relations", os.path.join(SOURCE_DIR, "tests", "data", "mosd_relations.json"),
             "--phases"], timeout=120)
    rows = re.findall(r"^\| (as captured|mirrored|shift \d,\d|\*\*mean\*\*) \|(.*)\|$",
                      r.stdout, re.M)
    check(r.returncode == 0 and [n for n, _ in rows] ==
          ["as captured", "mirrored", "shift 0,1", "shift 1,1", "shift 1,0", "**mean**"],
          "scenekb-eval --phases: a row per moved copy and the mean", r.stdout + r.stderr)
    for name, cells in rows:
        values = [float(v.strip().strip("*")) for v in cells.split("|")]
        # learn21's three stacked boxes are found in every copy.
        check(len(values) == 10 and values[0] == 1.0, f"--phases {name}: recall 1.000", cells)


def daemon(args, wait_for, timeout=60):
    """Runs scenekbd until `wait_for` (regex) appears in its output; returns
    (stdout, stderr, rc) after stopping it by its pid."""
    p = subprocess.Popen([TOOLS["scenekbd"], "--listen", "127.0.0.1:0", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out, deadline = "", time.time() + timeout
    os.set_blocking(p.stdout.fileno(), False)
    while time.time() < deadline and p.poll() is None and not re.search(wait_for, out):
        chunk = p.stdout.read()
        out += chunk.decode(errors="replace") if chunk else ""
        time.sleep(0.05)
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        rest, _ = p.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        p.kill()
        rest, _ = p.communicate()
    return out + (rest or b"").decode(errors="replace"), p.returncode


def test_daemon_messages():
    tmp = tempfile.mkdtemp(prefix="scenekb-conv-")
    try:
        facts = os.path.join(SOURCE_DIR, "examples", "facts", "blocks.facts")
        out, _ = daemon(["--facts", facts], r"password: \S+")
        check(re.search(r"^port: \d+$", out, re.M) and re.search(r"^password: \S+ ", out, re.M),
              "scenekbd labels the port and password lines", out)
        models = os.path.join(tmp, "nolearn")
        out, rc = daemon(["--source", "render:" + SCENE, "--models", models, "--no-learn"], r"(?!)")
        check(rc == 2 and not os.path.exists(models) and "--no-learn" in out,
              "--models DIR with --no-learn: an error, nothing created", (rc, out))
        # A 2-frame replay: every object is seen, none believed (3 frames needed).
        frames = os.path.join(tmp, "frames")
        r = run([TOOLS["scenekb-render"], SCENE, frames, "--frames", "2"], timeout=120)
        check(r.returncode == 0, "render 2 frames", r.stderr)
        truth = json.load(open(os.path.join(frames, "truth.json")))
        n = len(truth["objects"])
        models = os.path.join(tmp, "learn")
        out, _ = daemon(["--source", "tum:" + frames, "--models", models, "--password-file",
                         os.path.join(tmp, "pw")], r"objects believed", timeout=120)
        check(os.path.isdir(models) and "created the model library " + models in out,
              "--models DIR is created when learning, and logged", out)
        check(re.search(rf"0 objects believed, {n} seen but not yet believed \(an object is "
                        r"believed at confidence 0\.5: 3 frames seen by segmentation alone", out),
              f"summary line: {n} objects seen, none believed, 3 frames needed", out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main():
    for t in (test_exit_codes, test_eval_phases, test_daemon_messages):
        print("--", t.__name__)
        t()
    C.finish()


if __name__ == "__main__":
    main()
