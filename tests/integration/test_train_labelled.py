"""Real data, end to end: models trained from mOSD's labelled objects
(scenekb-train labelled) are recognised by scenekbd in the same capture.

Truth is the dataset's per-point labels (object id = label // 10, ids >= 2),
never the code under test: learn6 has two labelled objects (boxes 2 and 3),
learn42 two (cookie tin 2, can 3 on it). For each capture:
  - scenekb-train labelled writes one model per labelled object, named
    <stem>_<id>, loadable from the library (model.json with one view);
  - scenekbd --source pcd:<capture, repeated 3 frames> --models LIB --no-learn
    believes every labelled object as a known object of its own model's
    type, and no object of a type that is not in the capture.
Skipped (exit 77) when the real data is absent ($SCENEKB_DATA or
../shared/data beside the source tree).
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon  # noqa: E402
from test_daemon_perception import find_binary  # noqa: E402

CAPTURES = {"learn6": {"learn6_2", "learn6_3"}, "learn42": {"learn42_2", "learn42_3"}}


def data_dir():
    for base in (os.environ.get("SCENEKB_DATA"), os.environ.get("SCENEKB_DEFAULT_DATA")):
        if base and os.path.isdir(os.path.join(base, "mosd")):
            return os.path.join(base, "mosd")
    return None


def wait_summary(d, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if "perception on" in d.log() and "frames committed" in d.log():
            return
        time.sleep(0.1)
    raise AssertionError(f"no perception summary:\n{d.log()}")


def main():
    mosd = data_dir()
    if not mosd:
        print("SKIPPED: real data 'mosd' not found: set SCENEKB_DATA or put ../shared/data beside "
              "the source tree")
        return 77
    work = tempfile.mkdtemp(prefix="scenekb_train_labelled_")
    try:
        lib = os.path.join(work, "models")
        pcds = [os.path.join(mosd, f"{c}.pcd") for c in CAPTURES]
        out = subprocess.run([find_binary("perception/scenekb-train"), "labelled", *pcds,
                              "--models", lib], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        all_models = set().union(*CAPTURES.values())
        assert set(os.listdir(lib)) == all_models, sorted(os.listdir(lib))
        for m in all_models:
            with open(os.path.join(lib, m, "model.json")) as f:
                desc = json.load(f)
            assert desc.get("type") == m, desc.get("type")

        # Bad input: a PCD without labels is refused with a clear error.
        empty = os.path.join(work, "nolabel.pcd")
        with open(empty, "w") as f:
            f.write("not a pcd\n")
        bad = subprocess.run([find_binary("perception/scenekb-train"), "labelled", empty,
                              "--models", lib], capture_output=True, text=True)
        assert bad.returncode != 0 and "nolabel.pcd" in bad.stderr, bad.stderr

        for capture, truth in CAPTURES.items():
            frames = os.path.join(work, capture)
            os.makedirs(frames)
            for k in range(3):
                os.symlink(os.path.join(mosd, f"{capture}.pcd"),
                           os.path.join(frames, f"{k:03d}_{capture}.pcd"))
            with ScenekbDaemon(args=["--source", f"pcd:{frames}", "--models", lib,
                                     "--no-learn", "--rate", "0"], startup_timeout=60) as d:
                wait_summary(d)
                with d.mqi() as mqi, mqi.create_thread() as kb:
                    rows = kb.query("known(O), type(O, T)")
                    rows = rows if isinstance(rows, list) else []
                    believed = sorted(r["T"] for r in rows)
                    print(f"{capture}: known objects' types {believed}, truth {sorted(truth)}")
                    for t in truth:
                        assert believed.count(t) == 1, (capture, t, believed)
                    foreign = [t for t in believed if t not in truth]
                    assert not foreign, (capture, foreign)
        print("ok")
        return 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
