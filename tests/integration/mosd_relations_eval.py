#!/usr/bin/env python3
"""End-to-end relation scores on labelled real captures (mOSD), through the daemon.

For every scene of a relations file (mOSD's relations.json format: scenes with
`file`, `objects` [{id, centroid_m}], `on` [[top, bottom]], `on_table`, `clear`,
`uncertain`), it starts `scenekbd --source pcd:FILE` exactly as a user would
(a single capture: the daemon's still mode observes it until its beliefs
settle), waits for the producer's summary line in the log, and reads over MQI
(swiplserver, read role) object/1 with position/4, on/2, on_table/1 and
clear/1. Believed objects are matched one-to-one to the labelled objects (see match():
by their position, camera = world frame for a PCD, against the labelled
centroid, or projected into the labelled image box; greedy, nearest first). A
relation of an unmatched believed object counts as a false positive; a
labelled relation of an unmatched object as a false negative. Relations listed
in `uncertain` are left out of the scoring. Prints per scene and in total
P/R/F of on/on_table/clear and the matched-object count.

    python3 tests/integration/mosd_relations_eval.py \
        --relations ../shared/data/mosd/relations.json --data ../shared/data/mosd

--mirror and --shift DX,DY score moved copies of the captures instead (the same
scenes seen in a mirror, or by a sensor DX, DY pixels to the side: the daemon's
subsampled grid then reads other pixels); they are written to a temporary
folder with `scenekb-eval --write-captures` and removed afterwards. --phases
scores the captures as they are, mirrored, shifted 0,1, 1,1 and 1,0 (every
phase of the daemon's 2x2 grid cells), and prints a row for each and their
mean: what to expect on captures nobody tuned to.

Exit 77 when the data is absent; 1 with --min-f F when a total F is below F
(with --phases: a mean F).
"""
import argparse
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
from scenekb_daemon import ScenekbDaemon, find_binary  # noqa: E402


def atoms(ans, var):
    if ans is False:
        return []
    return [a[var] for a in ans]


def run_scene(pcd, extra_args, timeout_s):
    args = ["--source", f"pcd:{pcd}"] + list(extra_args)
    with ScenekbDaemon(args=args) as d:
        deadline = time.time() + timeout_s
        summary = None
        while time.time() < deadline:
            m = re.search(r"perception on .*: \d+ frames committed.*", d.log())
            if m:
                summary = m.group(0)
                break
            if not d.alive():
                raise RuntimeError(f"scenekbd exited:\n{d.log()}")
            time.sleep(0.05)
        if summary is None:
            raise RuntimeError(f"no perception summary in {timeout_s} s:\n{d.log()}")
        still = re.findall(r"frame \d+ is a still capture: .*", d.log())
        with d.mqi() as mqi, mqi.create_thread() as kb:
            pos = kb.query("object(O), position(O, X, Y, Z)")
            objects = {a["O"]: (a["X"], a["Y"], a["Z"]) for a in (pos or [])}
            on = [(a["X"], a["Y"]) for a in (kb.query("on(X, Y)") or [])]
            on_table = atoms(kb.query("on_table(X)"), "X")
            clear = atoms(kb.query("clear(X)"), "X")
        return objects, on, on_table, clear, summary, still


def project(p, fx=525.0, fy=525.0, cx=319.5, cy=239.5):
    return (fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy) if p[2] > 0 else (-1e9, -1e9)


def match(objects, labelled, max_m, margin_px=10):
    """Believed object -> labelled id. By 3-D distance to the labelled centroid when the
    file gives centroids (centroid_m), else by the image: the believed position projected
    with the mOSD intrinsics must fall inside the labelled bbox (+ margin); nearest bbox
    centre first."""
    pairs = []
    for kb_id, p in objects.items():
        for o in labelled:
            if "centroid_m" in o:
                cost = math.dist(p, o["centroid_m"])
                if cost <= max_m:
                    pairs.append((cost, kb_id, o["id"]))
            else:
                u, v = project(p)
                x0, y0, x1, y1 = o["bbox_xyxy"]
                if x0 - margin_px <= u <= x1 + margin_px and y0 - margin_px <= v <= y1 + margin_px:
                    pairs.append((math.dist((u, v), ((x0 + x1) / 2, (y0 + y1) / 2)) / 1000.0,
                                  kb_id, o["id"]))
    pairs.sort()
    kb_to_label, used = {}, set()
    for _, kb_id, lid in pairs:
        if kb_id in kb_to_label or lid in used:
            continue
        kb_to_label[kb_id] = lid
        used.add(lid)
    return kb_to_label


class Score:
    def __init__(self):
        self.tp = self.fp = self.fn = 0

    def add(self, found, truth, skip=()):
        found = {x for x in found if x not in skip}
        truth = {x for x in truth if x not in skip}
        self.tp += len(found & truth)
        self.fp += len(found - truth)
        self.fn += len(truth - found)

    def prf(self):
        p = self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0
        r = self.tp / (self.tp + self.fn) if self.tp + self.fn else 1.0
        f = 2 * p * r / (p + r) if p + r else 0.0
        return p, r, f

    def __str__(self):
        p, r, f = self.prf()
        return f"P {p:.3f} R {r:.3f} F {f:.3f} (tp {self.tp} fp {self.fp} fn {self.fn})"


def uncertain_keys(scene):
    """Relations of `uncertain` as ('on', (a, b)) / ('on_table', a) / ('clear', a); entries
    are texts like "on(3,2)" (or lists of them) or [rel, args...] lists."""
    out = set()
    items = []
    for u in scene.get("uncertain", []):
        items += u if isinstance(u, list) and all(isinstance(x, str) for x in u) else [u]
    for u in items:
        rel, args = None, []
        if isinstance(u, str):
            m = re.match(r"\s*(\w+)\((.*)\)\s*$", u)
            if m:
                rel, args = m.group(1), [int(x) for x in m.group(2).split(",") if x.strip()]
        elif isinstance(u, dict):
            rel, args = u.get("relation") or u.get("rel"), u.get("args") or []
        elif isinstance(u, (list, tuple)) and u:
            rel, args = u[0], list(u[1:])
        if rel == "on" and len(args) == 2:
            out.add(("on", tuple(args)))
        elif rel in ("on_table", "clear") and args:
            out.add((rel, args[0]))
    return out


def mirrored_scene(scene, width):
    """The scene's labels as the mirrored capture shows them: image boxes flipped left to
    right (a mirrored cloud's x is negated, so its projection is u' = width - 1 - u)."""
    out = dict(scene)
    out["objects"] = []
    for o in scene["objects"]:
        o = dict(o)
        if "bbox_xyxy" in o:
            x0, y0, x1, y1 = o["bbox_xyxy"]
            o["bbox_xyxy"] = [width - 1 - x1, y0, width - 1 - x0, y1]
        if "centroid_m" in o:
            o["centroid_m"] = [-o["centroid_m"][0]] + list(o["centroid_m"][1:])
        out["objects"].append(o)
    return out


def pcd_width(path):
    with open(path, "rb") as f:
        for _ in range(20):
            line = f.readline().decode("ascii", "replace")
            if line.startswith("WIDTH"):
                return int(line.split()[1])
    return 640


def run_scenes(scenes, data, a, mirror=False, quiet=False):
    """Every scene through the daemon; the totals and the matched / labelled / believed
    counts. `mirror`: the captures in `data` are mirrored copies."""
    totals = {k: Score() for k in ("on", "on_table", "clear")}
    matched = labelled_n = believed_n = 0
    for scene in scenes:
        pcd = os.path.join(data, scene["file"])
        if not os.path.exists(pcd):
            print(f"skipped: {pcd} not found")
            sys.exit(77)
        if mirror:
            scene = mirrored_scene(scene, pcd_width(pcd))
        t0 = time.time()
        try:
            objects, on, on_table, clear, summary, still = run_scene(pcd, a.daemon_args,
                                                                     a.timeout)
        except RuntimeError as e:  # e.g. a file the daemon refuses: nothing believed
            print(f"{scene['scene']}: daemon failed: {str(e).splitlines()[0]}")
            objects, on, on_table, clear, summary, still = {}, [], [], [], "", []
        m = match(objects, scene["objects"], a.match_m)
        # Unmatched believed objects get ids no label has (so they count as FP).
        lab = lambda kb_id: m.get(kb_id, "kb:" + kb_id)  # noqa: E731
        unc = uncertain_keys(scene)
        s_on, s_t, s_c = Score(), Score(), Score()
        for score, total, found, truth, skip in (
                (s_on, totals["on"], {(lab(x), lab(y)) for x, y in on},
                 {tuple(p) for p in scene["on"]}, {k[1] for k in unc if k[0] == "on"}),
                (s_t, totals["on_table"], {lab(x) for x in on_table}, set(scene["on_table"]),
                 {k[1] for k in unc if k[0] == "on_table"}),
                (s_c, totals["clear"], {lab(x) for x in clear}, set(scene["clear"]),
                 {k[1] for k in unc if k[0] == "clear"})):
            score.add(found, truth, skip)
            total.add(found, truth, skip)
        matched += len(m)
        labelled_n += len(scene["objects"])
        believed_n += len(objects)
        if quiet and not (s_on.fp or s_on.fn or s_t.fp or s_t.fn or s_c.fp or s_c.fn):
            continue
        print(f"{scene['scene']}: {len(objects)} believed, {len(m)}/{len(scene['objects'])} "
              f"matched; on {s_on.tp}/{s_on.tp + s_on.fn} (+{s_on.fp} fp), "
              f"on_table {s_t.tp}/{s_t.tp + s_t.fn} (+{s_t.fp}), "
              f"clear {s_c.tp}/{s_c.tp + s_c.fn} (+{s_c.fp}); {time.time() - t0:.1f} s")
        print(f"  kb on={sorted(on)} on_table={sorted(on_table)} clear={sorted(clear)} "
              f"match={m}")
        for line in still:
            print("  " + line)
    print(f"total: {len(scenes)} scenes, {believed_n} believed, {matched}/{labelled_n} labelled "
          f"objects matched")
    for k, s in totals.items():
        print(f"  {k:9s} {s}")
    return totals, matched, labelled_n


def write_moved(data, mirror, shift, tmp):
    """Moved copies of the captures in data, written by scenekb-eval into a new folder
    under tmp; the folder."""
    out = tempfile.mkdtemp(prefix="moved-", dir=tmp)
    cmd = [find_binary("perception/scenekb-eval"), "--suite", "real", "--data", data,
           "--write-captures", out]
    if mirror:
        cmd.append("--mirror")
    if shift != (0, 0):
        cmd += ["--shift", f"{shift[0]},{shift[1]}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {r.returncode}: {r.stderr[-2000:]}")
    return out


def parse_shift(text):
    try:
        dx, dy = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shift wants DX,DY (0-7), not {text!r}")
    if not (0 <= dx <= 7 and 0 <= dy <= 7):
        raise argparse.ArgumentTypeError(f"--shift wants DX,DY in 0-7, not {text!r}")
    return dx, dy


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    data_default = ""
    for base in (os.environ.get("SCENEKB_DATA"), os.environ.get("SCENEKB_DEFAULT_DATA")):
        if base and os.path.isdir(os.path.join(base, "mosd")):
            data_default = os.path.join(base, "mosd")
            break
    ap.add_argument("--data", default=data_default, help="default: $SCENEKB_DATA/mosd")
    ap.add_argument("--relations", default=None, help="default: DATA/relations.json")
    ap.add_argument("--match-m", type=float, default=0.08)
    ap.add_argument("--timeout", type=float, default=120)
    ap.add_argument("--min-f", type=float, default=None)
    ap.add_argument("--scenes", default=None, help="comma-separated scene names to run")
    ap.add_argument("--mirror", action="store_true",
                    help="score the captures mirrored left to right")
    ap.add_argument("--shift", type=parse_shift, default=(0, 0),
                    help="DX,DY: score the captures shifted by DX, DY pixels (0-7)")
    ap.add_argument("--phases", action="store_true",
                    help="as captured, mirrored, shifted 0,1, 1,1 and 1,0: a row each and the mean "
                         "(per-scene lines only for scenes with an error)")
    ap.add_argument("daemon_args", nargs="*", help="extra scenekbd arguments (after --)")
    a = ap.parse_args()
    if a.phases and (a.mirror or a.shift != (0, 0)):
        ap.error("--phases runs its own mirrored and shifted copies: no --mirror or --shift")
    rel_path = a.relations or os.path.join(a.data, "relations.json")
    if not os.path.exists(rel_path):
        print(f"skipped: {rel_path} not found (set SCENEKB_DATA)")
        sys.exit(77)
    if not os.path.isdir(a.data):
        print(f"skipped: {a.data} not found (set SCENEKB_DATA)")
        sys.exit(77)
    scenes = json.load(open(rel_path))["scenes"]
    if a.scenes:
        keep = set(a.scenes.split(","))
        scenes = [s for s in scenes if s.get("scene") in keep]
    if a.phases:
        variants = [("as captured", False, (0, 0)), ("mirrored", True, (0, 0)),
                    ("shift 0,1", False, (0, 1)), ("shift 1,1", False, (1, 1)),
                    ("shift 1,0", False, (1, 0))]
    else:
        variants = [(None, a.mirror, a.shift)]
    rows = []
    tmp = tempfile.mkdtemp(prefix="scenekb-mosd-")
    try:
        for name, mirror, shift in variants:
            if name:
                print(f"## {name}")
            data = a.data if not mirror and shift == (0, 0) else write_moved(a.data, mirror,
                                                                            shift, tmp)
            totals, matched, labelled_n = run_scenes(scenes, data, a, mirror, quiet=a.phases)
            rows.append((name, totals, matched, labelled_n))
            if data != a.data:
                shutil.rmtree(data, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    means = {k: sum(r[1][k].prf()[2] for r in rows) / len(rows) for k in rows[0][1]}
    if a.phases:
        print("\n| captures | on F | on_table F | clear F | matched |")
        print("|---|---:|---:|---:|---:|")
        for name, totals, matched, labelled_n in rows:
            print(f"| {name} | " + " | ".join(f"{totals[k].prf()[2]:.3f}" for k in totals) +
                  f" | {matched}/{labelled_n} |")
        print("| **mean** | " + " | ".join(f"**{means[k]:.3f}**" for k in means) + " | |")
    if a.min_f is not None:
        low = [k for k, f in means.items() if f < a.min_f]
        if low:
            print(f"FAIL: F below {a.min_f}: {low}")
            sys.exit(1)


if __name__ == "__main__":
    main()
