"""scenekbd on a rendered sequence, end to end: perception -> KB -> MQI.

Two scenes are rendered with scenekb-render and joined into one TUM
directory (same camera trajectory, increasing timestamps): first
examples/scenes/blocks_stack.json (b on c), then
tests/data/scenes/blocks_stack_moved.json (b put on the table beside c). scenekbd replays it with --source tum:DIR
--rate 10 and a swiplserver client checks, against the renderer's truth.json:
  - the objects appear (object/1 count = the scene's objects),
  - on/2 holds for one pair in the first part and for none after the move,
  - the history: holds_at(on(X,Y), T) true at a step of the first part and
    false at the end; holds/3 gives a closed interval for it.
Step <-> part is read from stamp(T, Seconds) (the TUM timestamps).

The lower block c is larger than b: a flush stack of two equal cubes shows no
top face of the lower one, and the segmenter (which splits stacks at visible
support levels) then believes the stack as ONE object — a known limitation
(examples/scenes/tabletop_blocks.json has such a flush stack).
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import Checks, ScenekbDaemon, SOURCE_DIR  # noqa: E402

FRAMES_PER_PART = int(os.environ.get("SCENEKB_TEST_FRAMES", "5"))
PART2_OFFSET_S = 100.0  # timestamps of the second render are shifted by this
# The second scene is replayed this many times (its arc again and again): a
# believed object that vanished loses 0.1 per frame in view (Formula 2), and
# from a confidence near 2 (two LINE-MOD sources + segmentation in its last
# seen frame) that takes up to 20 frames.
PART2_REPEATS = 5
# The first scene is replayed this many times too (stamps 0, 10, 20, ...), so
# that part 1 lasts about a second at --rate 15: the client's first poll comes
# after the daemon starts committing, and a 5-frame part 1 (0.33 s) could be
# over before it (seen when frames are read ahead of the pipeline).
PART1_REPEATS = 4


def find_binary(rel):
    binary_dir = os.environ.get("SCENEKB_BINARY_DIR")
    if binary_dir and os.path.exists(os.path.join(binary_dir, rel)):
        return os.path.join(binary_dir, rel)
    import glob
    cands = sorted(glob.glob(os.path.join(SOURCE_DIR, "build*", rel)), key=os.path.getmtime,
                   reverse=True)
    if not cands:
        raise FileNotFoundError(rel)
    return cands[0]


def render(scene, outdir, frames):
    cmd = [find_binary("perception/scenekb-render"), scene, outdir, "--frames", str(frames)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    with open(os.path.join(outdir, "truth.json")) as f:
        return json.load(f)


def _entries(path):
    with open(path) as f:
        return [line.split() for line in f if line.strip() and not line.startswith("#")]


def join_tum(parts, outdir):
    """Concatenate TUM directories `parts` [(dir, offset_s)] into outdir."""
    os.makedirs(os.path.join(outdir, "rgb"))
    os.makedirs(os.path.join(outdir, "depth"))
    rgb, depth, assoc, gt = [], [], [], []
    for k, (d, offset) in enumerate(parts):
        if k == 0:
            shutil.copy(os.path.join(d, "camera.json"), outdir)

        def moved(stamp, name, sub):
            t = float(stamp) + offset
            new = f"{sub}/{t:.6f}.png"
            shutil.copy(os.path.join(d, name), os.path.join(outdir, new))
            return f"{t:.6f}", new
        for e in _entries(os.path.join(d, "associations.txt")):
            t_rgb, n_rgb = moved(e[0], e[1], "rgb")
            t_d, n_d = moved(e[2], e[3], "depth")
            rgb.append(f"{t_rgb} {n_rgb}")
            depth.append(f"{t_d} {n_d}")
            assoc.append(f"{t_rgb} {n_rgb} {t_d} {n_d}")
        for e in _entries(os.path.join(d, "groundtruth.txt")):
            gt.append(" ".join([f"{float(e[0]) + offset:.6f}"] + e[1:]))
    with open(os.path.join(outdir, "rgb.txt"), "w") as f:
        f.write("# color images\n# timestamp filename\n" + "\n".join(rgb) + "\n")
    with open(os.path.join(outdir, "depth.txt"), "w") as f:
        f.write("# depth images\n# timestamp filename\n" + "\n".join(depth) + "\n")
    with open(os.path.join(outdir, "associations.txt"), "w") as f:
        f.write("\n".join(assoc) + "\n")
    with open(os.path.join(outdir, "groundtruth.txt"), "w") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt) + "\n")
    return len(assoc)


def snapshot(kb):
    ans = kb.query("now(T), stamp(T, S), aggregate_all(count, object(_), NO), "
                   "aggregate_all(count, on(_, _), NOn)")
    if ans is False:
        return None
    a = ans[0]
    return a["T"], float(a["S"]), a["NO"], a["NOn"]


def main():
    work = tempfile.mkdtemp(prefix="scenekb_integ_perc_")
    failures = []
    try:
        t0 = time.time()
        truth1 = render(os.path.join(SOURCE_DIR, "examples/scenes/blocks_stack.json"),
                        os.path.join(work, "p1"), FRAMES_PER_PART)
        truth2 = render(os.path.join(SOURCE_DIR, "tests/data/scenes/blocks_stack_moved.json"),
                        os.path.join(work, "p2"), FRAMES_PER_PART)
        seq = os.path.join(work, "seq")
        n = join_tum([(os.path.join(work, "p1"), 10.0 * k) for k in range(PART1_REPEATS)] +
                     [(os.path.join(work, "p2"), PART2_OFFSET_S * (k + 1))
                      for k in range(PART2_REPEATS)], seq)
        # No models: every object is an unknown found by segmentation, so its
        # color is `none` (nothing to compare its histogram with, paper §3.2).
        print(f"rendered {n} frames in {time.time() - t0:.1f} s")
        n_objects = len(truth1["objects"])
        assert n_objects == len(truth2["objects"]) == 3
        n_on1 = len(truth1["relations"]["on"])
        n_on2 = len(truth2["relations"]["on"])
        assert (n_on1, n_on2) == (1, 0), (truth1["relations"], truth2["relations"])
        last_stamp = max(float(line.split()[0]) for line in
                         open(os.path.join(seq, "associations.txt")))

        args = ["--source", f"tum:{seq}", "--scenario", "tabletop", "--no-learn", "--quiet"]
        with ScenekbDaemon(rate=15, args=args) as d, d.mqi() as mqi, \
                mqi.create_thread() as kb:
            seen = []  # (step, stamp, objects, on-pairs) polled while it runs
            deadline = time.time() + 60
            while time.time() < deadline:
                s = snapshot(kb)
                if s is not None and (not seen or seen[-1] != s):
                    seen.append(s)
                if s is not None and s[1] >= last_stamp - 1e-6:
                    break
                time.sleep(0.03)
            print("polled (step, stamp, objects, on):", seen)
            assert seen and seen[-1][1] >= last_stamp - 1e-6, \
                f"replay did not reach its last frame:\n{d.log()}"
            part1 = [s for s in seen if s[1] < PART2_OFFSET_S]
            final = seen[-1]

            check = Checks(failures)

            check(any(s[2] == n_objects for s in part1),
                  f"objects appear: object/1 count {n_objects} seen live in part 1")
            check(any(s[3] == n_on1 for s in part1),
                  f"on/2 has {n_on1} pair live while b is on c")
            check(final[2] == n_objects, f"object/1 count {n_objects} at the end (got {final[2]})")
            check(final[3] == n_on2, f"on/2 has {n_on2} pairs after b moved (got {final[3]})")

            # The pair is the green cube on the yellow one (truth: b green on c yellow).
            steps = kb.query("findall(T-S, stamp(T, S), L)")[0]["L"]
            stamp_of = {e["args"][0]: float(e["args"][1]) for e in steps}
            p1_steps = sorted(t for t, s in stamp_of.items() if s < PART2_OFFSET_S)
            p2_steps = sorted(t for t, s in stamp_of.items() if s >= PART2_OFFSET_S)
            last1, last2 = p1_steps[-1], p2_steps[-1]
            ans = kb.query(f"holds_at(on(X, Y), {last1}), holds_at(size(X, _, _, ZX), {last1}), "
                           f"holds_at(size(Y, _, _, ZY), {last1})")
            check(ans is not False and len(ans) == 1,
                  f"holds_at(on(X,Y), {last1}) true at the last step of part 1: {ans}")
            if ans:
                # The pair is b on c: the heights of the believed objects match
                # the truth's (within 1 cm + 15 %), top first.
                by_id = {o["id"]: o for o in truth1["objects"]}
                top, below = truth1["relations"]["on"][0]
                zt, zb = by_id[top]["size"][2], by_id[below]["size"][2]
                check(abs(ans[0]["ZX"] - zt) <= 0.01 + 0.15 * zt and
                      abs(ans[0]["ZY"] - zb) <= 0.01 + 0.15 * zb,
                      f"on pair heights {zt} on {zb}: {ans[0]}")
            ans = kb.query(f"holds_at(on(X, Y), {last2})")
            check(ans is False, f"holds_at(on(X,Y), {last2}) false at the end: {ans}")
            ans = kb.query("holds(on(X, Y), From, To), integer(To)")
            check(ans is not False and any(
                a["From"] <= last1 <= a["To"] < last2 for a in ans),
                f"holds(on(X,Y), From, To) closed interval covering step {last1}, ending "
                f"before {last2}: {ans}")
            ans = kb.query("holds(on(X, Y), _, now)")
            check(ans is False, f"no on/2 interval still open at the end: {ans}")
            assert d.alive(), d.log()
    finally:
        if not os.environ.get("SCENEKB_KEEP_TMP"):
            shutil.rmtree(work, ignore_errors=True)
    if failures:
        print(f"FAILED: {len(failures)} checks failed:",
              *failures, sep="\n  ")
        sys.exit(1)
    print("1 passed, 0 failed")


if __name__ == "__main__":
    main()
