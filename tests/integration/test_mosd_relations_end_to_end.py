"""The relations of the 52 labelled mOSD captures end to end, as a held-out
set is measured: `scenekbd --source pcd:FILE` per capture (still mode, until
its beliefs settle), read over MQI and scored by mosd_relations_eval.py, run
as typed. The floors are the figures when they were set minus about one
relation: on F 1.000, on_table 0.996, clear 0.997, 192 of 192 labelled
objects matched (0.831 / 0.954 / 0.946 and 189 when the test was written,
0.872 / 0.967 / 0.976 before session 10's heap rules, fragment joins and
oriented footprints, 0.965 / 0.982 / 0.990 before session 11's segmenter and
world-model rules).
It also runs the script's --mirror on two captures (test43 an unorganized
cloud, learn41 a stack), as typed: the moved copies are written, read by the
daemon and matched to the mirrored labels, and every labelled relation of
the two holds. Exit 77 (skipped) without the data."""
import os
import re
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(SRC, "tests", "client"))
import client_support as cs  # noqa: E402
FLOORS = {"on": 0.98, "on_table": 0.985, "clear": 0.985}
MIN_MATCHED = 190


def mirrored_failures(data):
    """--mirror on test43 and learn41: all 9 objects matched, on/on_table/clear all right."""
    r = subprocess.run([sys.executable, os.path.join(HERE, "mosd_relations_eval.py"), "--data", data,
                        "--relations", os.path.join(SRC, "tests", "data", "mosd_relations.json"),
                        "--mirror", "--scenes", "test43,learn41"],
                       capture_output=True, text=True, timeout=300)
    print(r.stdout[-3000:])
    if r.returncode != 0:
        return [f"--mirror: mosd_relations_eval.py exited {r.returncode}\n{r.stderr[-2000:]}"]
    failures = []
    m = re.search(r"^total: 2 scenes, \d+ believed, (\d+)/9 labelled objects matched", r.stdout, re.M)
    if not m or int(m.group(1)) != 9:
        failures.append("--mirror: not 9/9 objects of test43 and learn41 matched")
    for rel in ("on", "on_table", "clear"):
        f = re.search(rf"^  {rel} +P [\d.]+ R [\d.]+ F ([\d.]+)", r.stdout, re.M)
        if not f or float(f.group(1)) < 1.0:
            failures.append(f"--mirror: {rel} F {f.group(1) if f else '?'} on test43 and learn41, not 1.0")
    return failures


def main():
    data = cs.real_data("mosd", "learn0.pcd")
    if data is None:
        sys.exit(77)
    r = subprocess.run([sys.executable, os.path.join(HERE, "mosd_relations_eval.py"), "--data", data,
                        "--relations", os.path.join(SRC, "tests", "data", "mosd_relations.json")],
                       capture_output=True, text=True, timeout=900)
    print(r.stdout[-6000:])
    if r.returncode != 0:
        print(f"FAIL: mosd_relations_eval.py exited {r.returncode}\n{r.stderr[-3000:]}")
        sys.exit(1)
    failures = []
    m = re.search(r"^total: (\d+) scenes, (\d+) believed, (\d+)/(\d+) labelled objects matched",
                  r.stdout, re.M)
    if not m:
        print("FAIL: no total line")
        sys.exit(1)
    if int(m.group(1)) != 52 or int(m.group(4)) != 192:
        failures.append(f"{m.group(1)} scenes / {m.group(4)} labelled objects, not 52 / 192")
    if int(m.group(3)) < MIN_MATCHED:
        failures.append(f"{m.group(3)} objects matched, floor {MIN_MATCHED}")
    for rel, floor in FLOORS.items():
        f = re.search(rf"^  {rel} +P [\d.]+ R [\d.]+ F ([\d.]+)", r.stdout, re.M)
        if not f:
            failures.append(f"no total for {rel}")
        elif float(f.group(1)) < floor:
            failures.append(f"{rel} F {f.group(1)} below {floor}")
        else:
            print(f"ok   {rel} F {f.group(1)} >= {floor}")
    failures += mirrored_failures(data)
    for x in failures:
        print("FAIL:", x)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
