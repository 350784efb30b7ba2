"""`scenekb export --aleph|--popper` against a real scenekbd: two recorded
executions (a failure and a success) become an ILP problem whose files
consult in swipl and hold the expected examples and episode facts."""
import glob
import os
import re
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon, SOURCE_DIR  # noqa: E402

SWIPL = os.environ.get("SWIPL", "swipl")


def scenekb_cli():
    if os.environ.get("SCENEKB_CLI"):
        return os.environ["SCENEKB_CLI"]
    binary_dir = os.environ.get("SCENEKB_BINARY_DIR")
    if binary_dir and os.path.exists(os.path.join(binary_dir, "client", "scenekb")):
        return os.path.join(binary_dir, "client", "scenekb")
    c = sorted(glob.glob(os.path.join(SOURCE_DIR, "build*", "client", "scenekb")),
               key=os.path.getmtime, reverse=True)
    if not c:
        raise FileNotFoundError("scenekb CLI not found: set SCENEKB_CLI or SCENEKB_BINARY_DIR")
    return c[0]


def check(cond, what):
    if not cond:
        print("FAIL:", what)
        sys.exit(1)
    print("ok:", what)


def consult(files, prelude=""):
    """Loads files into a fresh swipl; returns (rc, output). Any warning or
    error while loading fails (on_warning/on_error = status)."""
    goal = prelude + "maplist([F]>>load_files(F, []), [%s]), halt(0)" % ",".join(
        "'%s'" % f for f in files)
    r = subprocess.run([SWIPL, "--on-warning=status", "--on-error=status", "-q", "-g", goal,
                        "-t", "halt(1)"], capture_output=True, text=True, timeout=60)
    return r.returncode, r.stdout + r.stderr


def query_swipl(files, goal, prelude=""):
    g = prelude + "maplist([F]>>load_files(F, []), [%s]), (%s -> halt(0) ; halt(3))" % (
        ",".join("'%s'" % f for f in files), goal)
    r = subprocess.run([SWIPL, "-q", "-g", g, "-t", "halt(1)"], capture_output=True, text=True,
                       timeout=60)
    return r.returncode


def main():
    with ScenekbDaemon(facts="examples/facts/blocks.facts", write=True) as d:
        mqi = d.mqi(role="write")
        with mqi.create_thread() as t:
            now = t.query("scene:now(T)")[0]["T"]
            check(isinstance(now, int) and now >= 1, f"facts loaded, now = {now}")
            # After on(b,c) holds (the last step), stack(a,b) fails; at the
            # first step stack(b,c) succeeded.
            t.query("scene:record_executed(stack(a,b), %d, failure)" % now)
            t.query("scene:record_executed(stack(b,c), 0, success)")
        mqi.stop()
        env = dict(os.environ, SCENEKB_PASSWORD=d.password)
        cli = scenekb_cli()
        out = tempfile.mkdtemp(prefix="scenekb-ilp-")
        aleph, popper = os.path.join(out, "aleph"), os.path.join(out, "popper")
        r = subprocess.run([cli, "--port", str(d.port), "export", "--aleph", aleph], env=env,
                           capture_output=True, text=True, timeout=60)
        check(r.returncode == 0, "export --aleph exits 0: " + r.stdout + r.stderr)
        r = subprocess.run([cli, "--port", str(d.port), "export", "--popper", popper], env=env,
                           capture_output=True, text=True, timeout=60)
        check(r.returncode == 0, "export --popper exits 0: " + r.stdout + r.stderr)
        r = subprocess.run([cli, "--port", str(d.port), "export"], env=env,
                           capture_output=True, text=True, timeout=60)
        check(r.returncode != 0, "export without a format is an error")

    # Aleph: the directives must be mode/determination/set declarations.
    b, f, n = (os.path.join(aleph, x) for x in ("scene.b", "scene.f", "scene.n"))
    for p in (b, f, n):
        check(os.path.exists(p), p + " written")
    text_b, text_f, text_n = (open(p).read() for p in (b, f, n))
    check(re.search(r"^:- modeh\(1, fails\(\+episode\)\)\.$", text_b, re.M), "modeh fails/1")
    check(re.search(r"^:- modeb\(\*, on\(\+episode,-object,-object\)\)\.$", text_b, re.M),
          "modeb on/3 with objects")
    check(":- determination(fails/1, on/3)." in text_b, "determination fails/1 on/3")
    prelude = ("assertz(modeh(_,_)), assertz(modeb(_,_)), assertz(determination(_,_)), "
               "assertz(set(_,_)), ")
    rc, log = consult([b, f], prelude)
    check(rc == 0, "scene.b + scene.f consult without warnings: " + log)
    rc, log = consult([n])
    check(rc == 0, "scene.n consults without warnings: " + log)
    # e1 = the failure (executed/3 lists it first), e2 = the success.
    check(re.findall(r"^fails\((\w+)\)\.$", text_f, re.M) == ["e1"], "scene.f: fails(e1) only")
    check(re.findall(r"^fails\((\w+)\)\.$", text_n, re.M) == ["e2"], "scene.n: fails(e2) only")
    check(query_swipl([b], "on(e1,b,c), clear(e1,b), red(e1,a), cube(e1,a), "
                      "act_stack(e1,a,b), \\+ on(e2,_,_), clear(e2,c), act_stack(e2,b,c)",
                      prelude) == 0, "episode facts: on(e1,b,c), red(e1,a), act_stack, ...")

    # Popper: bk.pl and exs.pl are Prolog; bias.pl uses clingo's (t,) tuples.
    bk, exs, bias = (os.path.join(popper, x) for x in ("bk.pl", "exs.pl", "bias.pl"))
    rc, log = consult([bk, exs])
    check(rc == 0, "bk.pl + exs.pl consult without warnings: " + log)
    check(query_swipl([exs], "pos(fails(e1)), neg(fails(e2)), \\+ pos(fails(e2))") == 0,
          "exs.pl: pos(fails(e1)), neg(fails(e2))")
    check(query_swipl([bk], "on(e1,b,c), yellow(e2,c), on_table(e2,c)") == 0, "bk.pl facts")
    tb = open(bias).read()
    for line in ("head_pred(fails,1).", "type(fails,(episode,)).", "body_pred(on,3).",
                 "type(on,(episode,object,object)).", "direction(on,(in,out,out)).",
                 "body_pred(act_stack,3)."):
        check(line in tb, "bias.pl has " + line)
    # bias.pl is valid Prolog syntax apart from the 1-tuples.
    fixed = os.path.join(out, "bias_fixed.pl")
    open(fixed, "w").write(tb.replace(",)", ")"))
    rc, log = consult([fixed])
    check(rc == 0, "bias.pl reads as clauses: " + log)
    print("test_ilp_export: all passed")


if __name__ == "__main__":
    main()
