#!/usr/bin/env python3
"""mosd_relations.json is consistent: every scene checked by eye, every
relation names labelled objects, clear/1 follows from on/2, and each recorded
eye-check correction is what the file holds. Exit 0 on success, 1 on failure;
with the data folder present ($SCENEKB_DATA/mosd) every scene's file exists."""
import json
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def parse(text):
    m = re.match(r"([a-z_]+)\((\d+)(?:,(\d+))?\)$", text)
    if not m:
        return None
    args = [int(m.group(2))] + ([int(m.group(3))] if m.group(3) else [])
    return m.group(1), args


def check(doc, data_dir):
    errors = []
    scenes = doc["scenes"]
    if len(scenes) != 52:
        errors.append("%d scenes, expected 52" % len(scenes))
    for s in scenes:
        name = s["scene"]
        bad = lambda msg: errors.append("%s: %s" % (name, msg))  # noqa: E731
        ids = {o["id"] for o in s["objects"]}
        if not s.get("eye_check", {}).get("checked"):
            bad("not checked by eye")
        if data_dir and not os.path.exists(os.path.join(data_dir, s["file"])):
            bad("%s missing from %s" % (s["file"], data_dir))
        for t, b in s["on"]:
            if t not in ids or b not in ids or t == b:
                bad("on(%d,%d) names no pair of labelled objects" % (t, b))
        for rel in ("on_table", "clear"):
            for o in s[rel]:
                if o not in ids:
                    bad("%s(%d) names no labelled object" % (rel, o))
        for a, b in s["near"]:
            if a not in ids or b not in ids or [a, b] in s["on"] or [b, a] in s["on"]:
                bad("near(%d,%d) is not a pair of labelled objects apart" % (a, b))
        bottoms = {b for _, b in s["on"]}
        if sorted(s["clear"]) != sorted(ids - bottoms):
            bad("clear %s, but nothing is on %s" % (s["clear"], sorted(ids - bottoms)))
        unc = set(s["uncertain"])
        for text in unc:
            p = parse(text)
            if p is None or p[0] not in ("on", "on_table", "clear", "near") or \
                    any(x not in ids for x in p[1]):
                bad("uncertain %r is no relation of labelled objects" % text)
        if s["source"] == "derived" and set(s.get("uncertain_why", {})) != unc:
            bad("uncertain relations without a reason or reasons without a relation")
        for c in s["eye_check"]["corrections"]:
            rel, args = parse(c["relation"])
            item = args if len(args) == 2 else args[0]
            held = item in s[rel]
            if c["op"] in ("add", "certain") and not held:
                bad("%s %s not applied" % (c["op"], c["relation"]))
            if c["op"] == "certain" and c["relation"] in unc:
                bad("%s still uncertain" % c["relation"])
            if c["op"] == "remove" and held:
                bad("remove %s not applied" % c["relation"])
            if c["op"] == "uncertain" and c["relation"] not in unc:
                bad("uncertain %s not applied" % c["relation"])
            if not c.get("why"):
                bad("correction %s %s without a reason" % (c["op"], c["relation"]))
    return errors


def main():
    with open(os.path.join(HERE, "mosd_relations.json")) as f:
        doc = json.load(f)
    base = os.environ.get("SCENEKB_DATA") or os.environ.get("SCENEKB_DEFAULT_DATA")
    data_dir = os.path.join(base, "mosd") if base and os.path.isdir(os.path.join(base, "mosd")) \
        else None
    errors = check(doc, data_dir)
    # The checker finds a broken file (a clear/1 that contradicts on/2).
    broken = json.loads(json.dumps(doc))
    s = next(x for x in broken["scenes"] if x["on"])
    s["clear"].append(s["on"][0][1])
    if not check(broken, None):
        errors.append("self-check: a clear(bottom) of an on pair went unnoticed")
    for e in errors:
        print("FAIL", e)
    print("%d scenes checked%s: %s" % (len(doc["scenes"]), "" if data_dir else " (data absent)",
                                       "FAIL" if errors else "ok"))
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()
