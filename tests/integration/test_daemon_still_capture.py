#!/usr/bin/env python3
"""A single capture gives its beliefs (issue 14 item 5), through the daemon and MQI.

scenekbd --source on a source of ONE frame runs in still mode (perception_producer.h):
the frame is observed again until the confidences settle under Formula 2, so the
capture's objects and relations end believed, and the log says what it did.

- Rendered: examples/scenes/blocks_stack.json rendered to one frame (tum:DIR of 1
  frame); truth from the renderer's truth.json: 3 objects, b on c, a and c on the
  table, a and b clear; each believed object matched to the truth object nearest in
  3-D (world frame, box centres), and its color/2 (named from its own pixels: no
  model library) must be the truth's color.
- Rendered, off-palette (item 6): tests/data/scenes/offpalette_yawed.json, one frame, no
  model library: dark red, teal, navy, mustard, violet and white objects, boxes yawed up to
  40 degrees; color/2, shape/2 and size/4 (oriented, within 1 cm) from the objects themselves.
- Real: mOSD learn21 (pcd:FILE, with and without --once): 3 boxes stacked, labels
  from ../shared/data/mosd/relations.json (skipped without the data).
- --still off keeps the old behaviour: one observation believes nothing.
"""
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "client"))
import client_support as cs  # noqa: E402
from scenekb_daemon import Checks, SOURCE_DIR, ScenekbDaemon  # noqa: E402
from test_daemon_perception import find_binary  # noqa: E402

FAILURES = []


check = Checks(FAILURES)


def wait_summary(d, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        m = re.search(r"perception on .*: \d+ frames committed.*", d.log())
        if m:
            return m.group(0)
        if not d.alive():
            break
        time.sleep(0.05)
    raise RuntimeError(f"no perception summary:\n{d.log()}")


def beliefs(kb):
    pos = kb.query("object(O), position(O, X, Y, Z), color(O, C)") or []
    objects = {a["O"]: ((a["X"], a["Y"], a["Z"]), a["C"]) for a in pos}
    on = {(a["X"], a["Y"]) for a in (kb.query("on(X, Y)") or [])}
    on_table = {a["X"] for a in (kb.query("on_table(X)") or [])}
    clear = {a["X"] for a in (kb.query("clear(X)") or [])}
    return objects, on, on_table, clear


def nearest(objects, target, dims):
    best, best_d = None, 1e9
    for kb_id, (p, _) in objects.items():
        d = math.dist(p[:dims], target[:dims])
        if d < best_d:
            best, best_d = kb_id, d
    return best, best_d


def render_one_frame(scene, out):
    """Renders one frame of `scene` (relative to the source tree) to the TUM dir `out`."""
    subprocess.run([find_binary("perception/scenekb-render"), os.path.join(SOURCE_DIR, scene),
                    out, "--frames", "1"], check=True, stdout=subprocess.DEVNULL)
    return json.load(open(os.path.join(out, "truth.json")))


def rendered(work):
    out = os.path.join(work, "r")
    truth = render_one_frame("examples/scenes/blocks_stack.json", out)
    args = ["--source", f"tum:{out}", "--no-learn"]
    with ScenekbDaemon(args=args) as d:
        summary = wait_summary(d)
        print(summary)
        check(re.search(r"still mode \(a source of one frame\)", d.log()) is not None,
              "the log says it runs in still mode")
        m = re.search(r"frame 1 is a still capture: observed (\d+) times \(until the "
                      r"confidences settled", d.log())
        check(m is not None and int(m.group(1)) >= 3,
              f"the log says how often the frame was observed and that it settled: "
              f"{m.group(0) if m else d.log()}")
        with d.mqi() as mqi, mqi.create_thread() as kb:
            objects, on, on_table, clear = beliefs(kb)
    n = len(truth["objects"])
    check(len(objects) == n, f"{n} objects believed (got {len(objects)}: {objects})")
    name = {}
    for o in truth["objects"]:
        kb_id, dist = nearest(objects, o["box"]["center"], 3)
        check(kb_id is not None and dist < 0.03,
              f"truth {o['id']} at {o['position'][:2]} believed ({kb_id}, {dist:.3f} m)")
        if kb_id is not None:
            name[o["id"]] = kb_id
            check(objects[kb_id][1] == o["color"],
                  f"color of {o['id']}: {objects[kb_id][1]} (truth {o['color']})")
    rel = truth["relations"]
    check(on == {(name.get(a), name.get(b)) for a, b in rel["on"]},
          f"on/2 {sorted(on)} (truth {rel['on']})")
    check(on_table == {name.get(a) for a in rel["on_table"]},
          f"on_table/1 {sorted(on_table)} (truth {rel['on_table']})")
    check(clear == {name.get(a) for a in rel["clear"]},
          f"clear/1 {sorted(clear)} (truth {rel['clear']})")

    # The old behaviour stays available: one observation believes nothing.
    with ScenekbDaemon(args=args + ["--still", "off"]) as d:
        wait_summary(d)
        with d.mqi() as mqi, mqi.create_thread() as kb:
            objects, _, _, _ = beliefs(kb)
    check(not objects, f"--still off: one observation, nothing believed (got {objects})")


# The name a person gives each off-palette color of tests/data/scenes/offpalette_yawed.json
# (the renderer's truth.json names an [r, g, b] color by the nearest palette RGB, which calls
# dark red brown, navy black and mustard orange).
OFFPALETTE_NAMES = {"darkred_box": "red", "teal_can": "green", "navy_box": "blue",
                    "mustard_ball": "yellow", "violet_can": "purple", "white_box": "white"}
# (A black box is left out here: on this table the segmenter does not find it, issue 14
# item 3; tests/perception/recognition/unknown_objects_test.cpp names black from truth masks.)


def offpalette(work):
    """Issue 14 item 6 end to end: an empty library, off-palette colors, yawed boxes."""
    out = os.path.join(work, "o")
    truth = render_one_frame("tests/data/scenes/offpalette_yawed.json", out)
    with ScenekbDaemon(args=["--source", f"tum:{out}", "--no-learn"]) as d:
        print(wait_summary(d))
        with d.mqi() as mqi, mqi.create_thread() as kb:
            rows = kb.query("object(O), position(O, X, Y, Z), color(O, C), shape(O, S), "
                            "size(O, SX, SY, SZ)") or []
    objects = {a["O"]: ((a["X"], a["Y"], a["Z"]), a) for a in rows}
    check(len(objects) == len(truth["objects"]),
          f"off-palette: {len(truth['objects'])} objects believed (got {len(objects)})")
    color_ok = shape_ok = 0
    worst = 0.0
    for o in truth["objects"]:
        kb_id, dist = nearest(objects, o["box"]["center"], 3)
        if kb_id is None or dist > 0.04:
            check(False, f"off-palette: {o['id']} believed (nearest {kb_id} at {dist:.3f} m)")
            continue
        a = objects[kb_id][1]
        size = sorted([a["SX"], a["SY"]], reverse=True) + [a["SZ"]]
        want = sorted(o["size"][:2], reverse=True) + [o["size"][2]]
        err = max(abs(x - y) for x, y in zip(size, want))
        worst = max(worst, err)
        color_ok += a["C"] == OFFPALETTE_NAMES[o["id"]]
        shape_ok += a["S"] == o["shape"]
        print(f"  {o['id']}: color {a['C']} shape {a['S']} size {size} (truth "
              f"{OFFPALETTE_NAMES[o['id']]} {o['shape']} {want}, err {100 * err:.1f} cm)")
        check(a["C"] == OFFPALETTE_NAMES[o["id"]], f"off-palette: color of {o['id']}: {a['C']}")
        check(a["S"] == o["shape"], f"off-palette: shape of {o['id']}: {a['S']}")
        check(err <= 0.01, f"off-palette: size of {o['id']} within 1 cm ({100 * err:.1f} cm)")
    print(f"off-palette: color right {color_ok}/{len(truth['objects'])}, shape right "
          f"{shape_ok}/{len(truth['objects'])}, worst size error {100 * worst:.1f} cm")


def real():
    mosd = cs.real_data("mosd", "relations.json")
    if mosd is None:  # (the real part skipped)
        return False
    scene = next(s for s in json.load(open(os.path.join(mosd, "relations.json")))["scenes"]
                 if s["scene"] == "learn21")
    for extra in ([], ["--once"]):
        args = ["--source", f"pcd:{os.path.join(mosd, scene['file'])}"] + extra
        with ScenekbDaemon(args=args) as d:
            print(wait_summary(d))
            with d.mqi() as mqi, mqi.create_thread() as kb:
                objects, on, on_table, clear = beliefs(kb)
        what = "learn21" + (" --once" if extra else "")
        check(len(objects) == len(scene["objects"]),
              f"{what}: {len(scene['objects'])} objects believed (got {len(objects)})")
        name = {}
        for o in scene["objects"]:
            kb_id, dist = nearest(objects, o["centroid_m"], 3)
            if kb_id is not None and dist < 0.08:
                name[o["id"]] = kb_id
        check(len(set(name.values())) == len(scene["objects"]),
              f"{what}: each labelled box has its own believed object ({name})")
        check(on == {(name.get(a), name.get(b)) for a, b in scene["on"]},
              f"{what}: on/2 {sorted(on)} (labels {scene['on']})")
        check(on_table == {name.get(a) for a in scene["on_table"]},
              f"{what}: on_table/1 {sorted(on_table)} (labels {scene['on_table']})")
        check(clear == {name.get(a) for a in scene["clear"]},
              f"{what}: clear/1 {sorted(clear)} (labels {scene['clear']})")
    return True


def main():
    work = tempfile.mkdtemp(prefix="scenekb_still_")
    try:
        rendered(work)
        offpalette(work)
        real()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if FAILURES:
        print(f"FAILED: {len(FAILURES)} checks failed:", *FAILURES, sep="\n  ")
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
