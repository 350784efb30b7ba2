"""Every recipe the READMEs give, run as typed (readme_recipes.py), against
real daemons: the main README's query and Prolog-client snippets,
examples/blocks_world (facts replay and the perception pipeline on the
rendered scene), examples/ilp_export end to end (problem files with both a
positive and a negative example) and examples/planner_preconditions (its
sample output, compared line by line), and the demo's answers the README
quotes. So documentation and behaviour
cannot drift apart."""
import json
import os
import re
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "client"))
import client_support as cs  # noqa: E402
import readme_recipes as rr  # noqa: E402

SRC = rr.SOURCE_DIR
C = cs.Checker()


def check(cond, what, detail=""):
    C.true(what, cond, str(detail)[:3000])


def show(r):
    return f"rc {r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}"


def check_outputs(name, r, results):
    for command, expected, got, rc in results:
        if expected is not None:
            check(got == expected, f"{name}: output of `{command.splitlines()[0]}` as documented",
                  f"documented: {expected}\ngot:        {got}\n{show(r)}")


def test_main_readme():
    rec = rr.recipes(os.path.join(SRC, "README.md"))
    check("query" in rec and "prolog-client" in rec, "README has the query and Prolog recipes")
    # One daemon for both: the Prolog snippet follows the query recipe's.
    r, results, cwd = rr.run(rec["query"] + rec["prolog-client"])
    check_outputs("README", r, results)
    for command, _, got, rc in results:
        if rc is not None:
            check(rc == 0, f"README: `{command.splitlines()[0]}` exits 0", show(r))
    # Remote errors print with print_message/2 (no "Unknown message", no
    # type error from the stack-overflow message), through the same client.
    goal = ("use_module('client/prolog/scenekb_client.pl'), "
            "forall(member(G, [foo(_), atom_length(_, _), between(1, inf, _)]), "
            "catch(remote(G), E, print_message(error, E))), "
            "catch(scenekb_connect([password(wrong)], _), E2, print_message(error, E2))")
    rec2 = ["build/server/scenekbd --facts examples/facts/blocks.facts --password-file kb.pw "
            "--query-timeout 1 &",
            f"SCENEKB_PASSWORD_FILE=kb.pw swipl -g \"{goal}\" -t halt 2>&1"]
    r, results, _ = rr.run(rec2)
    out = r.stdout + r.stderr  # print_message/2 writes to stderr (2>&1 above)
    check("remote/2: Unknown procedure: scene:foo/1" in out,
          "remote existence error prints", out)
    check("Arguments are not sufficiently instantiated" in out, "remote instantiation error prints",
          out)
    check(("Time limit exceeded" in out or "Not enough resources on the server" in out)
          and "Unknown message" not in out and "dict" not in out,
          "remote(between(1, inf, N)) error prints", out)
    check("the server refused the password" in out, "wrong password prints", out)
    # Without a password: the message says where the password comes from.
    r = subprocess.run(["swipl", "-g", "use_module('client/prolog/scenekb_client.pl')",
                        "-g", "catch(scenekb_connect([port(1)], _), E, (print_message(error, E)))",
                        "-t", "halt"], cwd=cwd, capture_output=True, text=True, timeout=60)
    check("Unknown error term" not in r.stderr, "connection errors print", r.stderr)


def test_demo():
    """The main job: the README's excerpt of the demo's answers is what the
    demo prints (run as the README says, on a free port)."""
    rec = rr.recipes(os.path.join(SRC, "README.md"))
    excerpt = "\n".join(rec["demo-excerpt"]) + "\n"
    cwd = rr.scratch_tree()
    r = subprocess.run(["bash", "examples/demo/run.sh", "--exit", "--port", str(rr.free_port())],
                       cwd=cwd, capture_output=True, text=True, timeout=600)
    check(r.returncode == 0, "demo: exits 0", show(r))
    check(excerpt in r.stdout, "demo: prints the README's excerpt", f"excerpt:\n{excerpt}\n{show(r)}")
    check("objects believed" in r.stderr, "demo: scenekbd's summary line", r.stderr[-2000:])


def test_blocks_world():
    rec = rr.recipes(os.path.join(SRC, "examples", "blocks_world", "README.md"))
    r, results, _ = rr.run(rec["facts"])
    out = r.stdout
    check(results[0][3] == 0, "blocks_world (facts): exits 0", show(r))
    check("on(b, c) holds, a is free" in out and "can(stack(a, b)) -> yes" in out and
          "recorded executed(stack(a, b)" in out, "blocks_world (facts): stack(a, b) fails", out)
    for fact in ("on(b,c)", "clear(b)", "on_table(c)", "color(a,red)", "type(a,cube)"):
        check(f"  {fact}\n" in out, f"blocks_world (facts): context has {fact}", out)
    # Perception: ids come from the KB; the truth is the scene description.
    scene = json.load(open(os.path.join(SRC, "examples", "scenes", "tabletop_blocks.json")))
    stacked = [o for o in scene["objects"] if "on" in o]
    r, results, _ = rr.run(rec["perception"], timeout=300)
    out = r.stdout
    check(results[0][3] == 0, "blocks_world (perception): exits 0", show(r))
    m = re.search(r"on\((\w+), (\w+)\) holds, (\w+) is free", out)
    check(m is not None, "blocks_world (perception): a stacked pair and a free object", show(r))
    if m:
        top, bottom, free = m.groups()
        check(len({top, bottom, free}) == 3 and "recorded executed(stack(%s, %s)" % (free, top) in out,
              "blocks_world (perception): stack(Free, Top) recorded as failed", out)
        objects = re.findall(r"^  object\((\w+)\)$", out, re.M)
        check(len(objects) == len(scene["objects"]) and len(stacked) == 1,
              f"blocks_world (perception): {len(scene['objects'])} objects believed, as rendered",
              out)
        check(f"  on({top},{bottom})\n" in out and f"  clear({free})\n" in out,
              "blocks_world (perception): context has on(Top,Bottom), clear(Free)", out)


def test_ilp_export():
    rec = rr.recipes(os.path.join(SRC, "examples", "ilp_export", "README.md"))
    r, results, cwd = rr.run(rec["ilp"])
    for command, _, got, rc in results:
        if rc is not None:
            check(rc == 0, f"ilp_export: `{command.splitlines()[0][:70]}` exits 0", show(r))
    aleph, popper = os.path.join(cwd, "ilp_out", "aleph"), os.path.join(cwd, "ilp_out", "popper")
    read = lambda p: open(p).read() if os.path.exists(p) else ""  # noqa: E731
    f, n, b = (read(os.path.join(aleph, x)) for x in ("scene.f", "scene.n", "scene.b"))
    check(re.findall(r"^fails\((\w+)\)\.$", f, re.M) == ["e1"], "ilp_export: scene.f positive", f)
    check(re.findall(r"^fails\((\w+)\)\.$", n, re.M) == ["e2"], "ilp_export: scene.n negative", n)
    check("act_stack(e1,a,b)." in b and "on(e1,b,c)." in b and "act_stack(e2,b,c)." in b,
          "ilp_export: scene.b has both episodes' facts", b[:2000])
    exs = read(os.path.join(popper, "exs.pl"))
    check("pos(fails(e1))." in exs and "neg(fails(e2))." in exs, "ilp_export: exs.pl pos + neg",
          exs)
    check("Aleph" in r.stdout and "not in Debian" in r.stdout.replace("not installed", "")
          or "use_module(library(aleph))" in r.stdout, "ilp_export: run.sh says how to get Aleph",
          r.stdout)


def test_planner():
    rec = rr.recipes(os.path.join(SRC, "examples", "planner_preconditions", "README.md"))
    r, results, _ = rr.run(rec["planner"])
    check_outputs("planner_preconditions", r, results)
    check(any(e is not None for _, e, _, _ in results), "planner_preconditions: has sample output")
    check(results[-1][3] == 1, "planner_preconditions: exit 1 (an action fails), as documented",
          show(r))


def main():
    for t in (test_main_readme, test_demo, test_blocks_world, test_ilp_export, test_planner):
        print("--", t.__name__)
        t()
    C.finish()


if __name__ == "__main__":
    main()
