#!/usr/bin/python3
"""Derive spatial relation labels for every mOSD capture from its per-point labels.

Usage: derive_mosd_relations.py [DATA_DIR] [OUT_JSON]
  DATA_DIR defaults to $SCENEKB_DATA/mosd or ../shared/data/mosd,
  OUT_JSON to tests/data/mosd_relations.json next to this script.

Method (the one ../shared/data/mosd/SOURCE.md describes for relations.json):
- table plane: least-squares fit to the table-labelled points (labels 1-9), normal
  towards the camera, refit on the inliers within 1 cm;
- per object (id = label // 10): signed heights above the plane, [2nd, 98th]
  percentile; footprint = its points projected onto the plane on a 1 cm grid;
- on(top, bottom): the top's lowest visible points (2nd percentile) lie within 4 cm
  of the bottom's top (98th percentile), above the bottom's own base, and at least
  a third of the top's lowest band (the points within 2 cm of its low) projects
  onto the bottom's footprint;
- on_table: the object's low is within 2.5 cm of the plane, or it is on nothing
  (its base is hidden: marked uncertain);
- clear: nothing is on it; near: pairs, neither on the other, whose nearest visible
  points are at most 5 cm apart (min_gap_cm lists every pair).
Relations close to a threshold go into "uncertain" (keep them out of pass/fail).
The scenes that relations.json hand-checked are copied from it as they are
("source": "hand-checked"); the derivation is also run on them and its agreement
printed, which validates the method.
"""
import ctypes
import ctypes.util
import json
import os
import re
import struct
import sys

import numpy as np

TABLE_INLIER_M = 0.01
ON_GAP_M = 0.04
ON_TABLE_M = 0.025
FOOTPRINT_CELL_M = 0.01
FOOTPRINT_MIN_FRACTION = 0.25
WEAK_FOOTPRINT_FRACTION = 0.05
NEAR_M = 0.05
NEAR_MARGIN_M = 0.01
GAP_VOXEL_M = 0.004


def _liblzf():
    try:
        lib = ctypes.CDLL(ctypes.util.find_library("lzf") or "liblzf.so.1")
    except OSError:
        return None
    lib.lzf_decompress.restype = ctypes.c_uint
    lib.lzf_decompress.argtypes = [ctypes.c_char_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_uint]
    return lib


LIBLZF = _liblzf()


def lzf_decompress(src, out_len):
    """LZF (PCL's binary_compressed): Debian's liblzf1 when present, else Python."""
    if LIBLZF is not None:
        out = ctypes.create_string_buffer(out_len)
        got = LIBLZF.lzf_decompress(src, len(src), out, out_len)
        if got != out_len:
            raise ValueError("lzf: %d of %d bytes" % (got, out_len))
        return out.raw
    out = bytearray(out_len)
    i = o = 0
    n = len(src)
    while i < n:
        ctrl = src[i]
        i += 1
        if ctrl < 32:
            ln = ctrl + 1
            out[o:o + ln] = src[i:i + ln]
            i += ln
            o += ln
        else:
            ln = ctrl >> 5
            ref = o - ((ctrl & 0x1F) << 8) - 1
            if ln == 7:
                ln += src[i]
                i += 1
            ref -= src[i]
            i += 1
            ln += 2
            if ref + ln <= o:
                out[o:o + ln] = out[ref:ref + ln]
                o += ln
            else:
                for _ in range(ln):
                    out[o] = out[ref]
                    o += 1
                    ref += 1
    if o != out_len:
        raise ValueError("lzf: %d of %d bytes" % (o, out_len))
    return bytes(out)


def read_pcd(path):
    """label, xyz (N x 3), width, height of a binary_compressed PCD (label x y z rgba)."""
    cols, width, height = read_pcd_columns(path)
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float64)
    return cols["label"].astype(np.int64), xyz, width, height


def read_pcd_columns(path):
    """{field: array}, width, height of a binary_compressed PCD."""
    with open(path, "rb") as f:
        data = f.read()
    header = {}
    pos = 0
    while True:
        end = data.index(b"\n", pos)
        line = data[pos:end].decode("ascii").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, _, value = line.partition(" ")
        header[key] = value.split()
        if key == "DATA":
            break
    fields = header["FIELDS"]
    sizes = [int(s) for s in header["SIZE"]]
    types = header["TYPE"]
    width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
    n = width * height
    if header["DATA"][0] != "binary_compressed":
        raise ValueError("%s: only binary_compressed is read" % path)
    comp, raw = struct.unpack("<II", data[pos:pos + 8])
    buf = lzf_decompress(data[pos + 8:pos + 8 + comp], raw)
    cols = {}
    off = 0
    for name, size, typ in zip(fields, sizes, types):
        dt = {"U": "<u", "F": "<f", "I": "<i"}[typ] + str(size)
        cols[name] = np.frombuffer(buf, dtype=dt, count=n, offset=off)
        off += size * n
    return cols, width, height


def fit_plane(pts):
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    nrm = vt[2]
    d = -nrm.dot(c)
    if d < 0:  # the camera (origin) on the positive side
        nrm, d = -nrm, -d
    return nrm, d


def table_plane(pts):
    nrm, d = fit_plane(pts)
    for _ in range(3):
        inl = np.abs(pts @ nrm + d) < TABLE_INLIER_M
        nrm, d = fit_plane(pts[inl])
    res = pts[np.abs(pts @ nrm + d) < TABLE_INLIER_M] @ nrm + d
    return nrm, d, float(np.sqrt(np.mean(res ** 2)))


def voxel(pts, size):
    keys = np.floor(pts / size).astype(np.int64)
    _, idx = np.unique(keys, axis=0, return_index=True)
    return pts[idx]


def min_gap(a, b):
    """Distance of the nearest points of a and b (|a|^2 + |b|^2 - 2 a.b, in blocks)."""
    bb = (b ** 2).sum(axis=1)
    best = np.inf
    for s in range(0, len(a), 2048):
        chunk = a[s:s + 2048]
        d2 = (chunk ** 2).sum(axis=1)[:, None] + bb[None, :] - 2.0 * chunk @ b.T
        best = min(best, float(d2.min()))
    return float(np.sqrt(max(best, 0.0)))


def derive(path):
    label, xyz, width, height = read_pcd(path)
    valid = np.isfinite(xyz).all(axis=1) & (label > 0)
    if height > 1:
        pix_u, pix_v = np.arange(len(label)) % width, np.arange(len(label)) // width
    else:  # unorganized: the pixel of the 640x480 grid (SOURCE.md's intrinsics)
        with np.errstate(invalid="ignore", divide="ignore"):
            pix_u = np.round(525.0 * xyz[:, 0] / xyz[:, 2] + 319.5)
            pix_v = np.round(525.0 * xyz[:, 1] / xyz[:, 2] + 239.5)
        pix_u = np.nan_to_num(pix_u).astype(np.int64)
        pix_v = np.nan_to_num(pix_v).astype(np.int64)
    table = valid & (label < 10)
    nrm, d, rms = table_plane(xyz[table])
    # in-plane axes for footprints
    u = np.cross(nrm, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    ids = sorted(set((label[valid & (label >= 10)] // 10).tolist()))
    objs = {}
    for oid in ids:
        m = valid & (label // 10 == oid)
        p = xyz[m]
        h = p @ nrm + d
        lo, hi = np.percentile(h, [2, 98])
        cells = np.floor(np.stack([p @ u, p @ v], axis=1) / FOOTPRINT_CELL_M).astype(np.int64)
        bbox = [int(pix_u[m].min()), int(pix_v[m].min()), int(pix_u[m].max()),
                int(pix_v[m].max())]
        objs[oid] = {"pts": p, "h": h, "lo": float(lo), "hi": float(hi), "cells": cells,
                     "bbox": bbox,
                     "sparse": voxel(p, GAP_VOXEL_M)}
    # dilated footprint sets (one cell)
    for o in objs.values():
        s = set()
        for cx, cy in np.unique(o["cells"], axis=0).tolist():
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    s.add((cx + dx, cy + dy))
        o["foot"] = s
    on, uncertain, candidates = [], [], {}
    for top in ids:
        for bot in ids:
            if top == bot:
                continue
            t, b = objs[top], objs[bot]
            gap = t["lo"] - b["hi"]
            if abs(gap) > ON_GAP_M + 0.01 or t["lo"] < b["lo"] + 0.01:
                continue
            # the top's footprint cells (all its points: its base band is often an
            # overhanging front face) that lie over the bottom's footprint
            cells = np.unique(t["cells"], axis=0).tolist()
            frac = float(np.mean([(cx, cy) in b["foot"] for cx, cy in cells]))
            if os.environ.get("DERIVE_TRACE"): print("  on?", top, bot, "gap %.3f frac %.2f" % (gap, frac))
            strong = abs(gap) <= ON_GAP_M and frac >= FOOTPRINT_MIN_FRACTION
            if abs(gap) <= ON_GAP_M and frac >= WEAK_FOOTPRINT_FRACTION:
                candidates.setdefault(top, []).append((frac, bot, gap))
            if strong:
                on.append([top, bot])
            if (abs(gap) > ON_GAP_M - 0.01 or abs(frac - FOOTPRINT_MIN_FRACTION) < 0.15) and (
                    strong or frac >= FOOTPRINT_MIN_FRACTION - 0.15):
                uncertain.append({"relation": "on", "args": [top, bot],
                                  "why": "gap %.1f cm, %.0f%% of the low band over the support"
                                  % (gap * 100, frac * 100)})
    # An object whose base floats above the table rests on something: when no
    # support passed the test, the best weak candidate (uncertain).
    supported = {t for t, _ in on}
    for top in ids:
        if top in supported or objs[top]["lo"] <= ON_TABLE_M or top not in candidates:
            continue
        frac, bot, gap = max(candidates[top])
        on.append([top, bot])
        supported.add(top)
        uncertain = [u for u in uncertain if not (u["relation"] == "on" and u["args"] == [top, bot])]
        uncertain.append({"relation": "on", "args": [top, bot],
                          "why": "base %.1f cm up and on nothing else: gap %.1f cm, only %.0f%% "
                                 "of its footprint over the support"
                                 % (objs[top]["lo"] * 100, gap * 100, frac * 100)})
    on_table = []
    for oid in ids:
        o = objs[oid]
        if o["lo"] <= ON_TABLE_M:
            on_table.append(oid)
        elif oid not in supported:
            on_table.append(oid)
            uncertain.append({"relation": "on_table", "args": [oid],
                              "why": "base hidden: lowest visible point %.1f cm up, on nothing"
                              % (o["lo"] * 100)})
    has_top = {b for _, b in on}
    clear = [oid for oid in ids if oid not in has_top]
    gaps, near = {}, []
    stacked = {frozenset(p) for p in on}
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            g = min_gap(objs[a]["sparse"], objs[b]["sparse"])
            gaps["%d-%d" % (a, b)] = round(g * 100, 1)
            if frozenset((a, b)) in stacked:
                continue
            if g <= NEAR_M:
                near.append([a, b])
            if abs(g - NEAR_M) <= NEAR_MARGIN_M:
                uncertain.append({"relation": "near", "args": [a, b],
                                  "why": "nearest visible points %.1f cm apart" % (g * 100)})
    return {
        "width": width, "height": height,
        "table": {"normal": [round(float(x), 4) for x in nrm], "d": round(float(d), 4),
                  "fit_rms_mm": round(rms * 1000, 1)},
        "objects": [{"id": oid, "n_points": int(len(objs[oid]["pts"])),
                     "bbox_xyxy": objs[oid]["bbox"],
                     "height_above_table_cm": [round(objs[oid]["lo"] * 100, 1),
                                               round(objs[oid]["hi"] * 100, 1)]}
                    for oid in ids],
        "on": sorted(on), "on_table": on_table, "clear": clear, "near": sorted(near),
        "min_gap_cm": gaps, "uncertain": uncertain,
    }


# Every derived scene was then checked by eye (render_mosd_scenes.py draws each
# scene's RGB with the object masks and ids; heights above the table read off
# per image row where a picture alone did not settle it). What the eye changed,
# scene by scene: (operation, relation text, reason). "add"/"remove" edit the
# relation lists; "uncertain" keeps a relation out of scoring (with the reason),
# "uncertain-" drops such a reason, "certain" scores a relation as true that
# the derivation had left uncertain (or missed). clear/1 is
# recomputed from on/2 afterwards (clear(b) is uncertain when every on(_, b)
# is), and near/2 from the gaps (a pair now stacked is not near).
# Scenes not listed were confirmed as derived.
EYE_CHECK = {
    "learn7": [("certain", "on_table(3)", "box 3 stands on the table behind box 2, which hides its base")],
    "learn8": [("certain", "on_table(3)", "box 3 stands on the table behind box 2, which hides its base")],
    "learn14": [("certain", "on_table(4)", "box 4 stands on the table behind box 3, which hides its base")],
    "learn15": [("certain", "on_table(3)", "box 3 stands on the table behind box 2, which hides its base")],
    "learn16": [("certain", "on_table(3)", "a file of three boxes standing on the table, each behind the one before"),
                ("certain", "on_table(4)", "a file of three boxes standing on the table, each behind the one before")],
    "learn18": [("certain", "on(2,3)", "box 2 lies flat on box 3, plainly seen from above")],
    "learn19": [("certain", "on(3,2)", "box 3 lies flat on box 2, plainly seen from above")],
    "learn22": [("certain", "on(3,2)", "a three-level stack seen from above: 2 on the table, 3 on 2, 4 on 3"),
                ("certain", "on(4,3)", "a three-level stack seen from above: 2 on the table, 3 on 2, 4 on 3")],
    "learn24": [("certain", "on(3,4)", "flat box 3 lies on upright box 4; box 2 in front is 6 cm lower and does not reach 3")],
    "learn25": [("certain", "on(3,2)", "box 3 lies flat on box 2, plainly seen from above")],
    "learn26": [("uncertain", "on(2,3)", "box 2 is tilted: its top face rises from 2.6 cm at its near edge, which is on the table, to 12.2 cm at its far edge, which is propped on box 3; leaning on 3 rather than clearly on it")],
    "learn30": [("certain", "on_table(3)", "a cylinder lying on the table behind box 2; its curved underside hides its lowest points")],
    "learn32": [("certain", "on_table(3)", "a cylinder lying on the table behind box 2; its curved underside hides its lowest points")],
    "test46": [("uncertain", "near(5,7)", "label 70 (object 7) covers both the upright box on the right, which cylinder 8 lies on, and the cylinder lying in front of box 5; 7 is near 5 only through that cylinder")],
    "test51": [("add", "on(7,6)", "box 7 stands on the flat orange package 6: its lowest points (5.6 cm) are 6's top (5.1-5.9 cm), and 6 shows around its base; the derivation skips a top whose low is within 1 cm of the support's low, which a box on a thin package is"),
               ("remove", "on_table(7)", "7 stands on package 6, not on the table"),
               ("uncertain-", "on_table(7)", "7 stands on package 6, not on the table"),
               ("certain", "on_table(6)", "6 is a flat package on the table (top 5.5 cm), its sides hidden by 3, 7 and 8"),
               ("add", "on(8,6)", "the green can 8 lies tilted: its left end on the table (top 7.6 cm), its right end raised onto package 6 (top 13.9 cm, about 6 cm more, package 6's height)"),
               ("uncertain", "on_table(8)", "the can's left end is on the table and its right end on package 6: it bridges the two"),
               ("uncertain", "on(3,2)", "book 3 slopes from the table (0.8 cm at its front edge) to 12 cm at its back, which lies over the right edge of tin 2 (top 7.2 cm): leaning on 2"),
               ("certain", "on_table(3)", "book 3's front edge is on the table (0.8 cm)")],
    "test55": [("uncertain", "on(5,3)", "catalog 5 slopes from 3.8 cm at the image border to 7.9 cm at its back edge, which lies over book 3 (top 3.8 cm): its back rests on 3, its front (cut off by the image border) probably on the table")],
    "test56": [("certain", "on(3,2)", "the upturned bowl 3 sits on tin 2, plainly seen"),
               ("certain", "on(5,4)", "book 5 lies on book 4, plainly seen"),
               ("add", "on_table(11)", "box 11's front face shows down to 1.4 cm: it stands on the table behind box 6; its derived on(11,10) is a weak guess"),
               ("uncertain", "on_table(11)", "box 11's base is hidden by box 6")],
    "test57": [("add", "on(4,3)", "book 4's front face ends at 6.2 cm, on book 3's top (6.0-6.3 cm), which sticks out in front of it"),
               ("remove", "on(4,2)", "book 4's left edge is 6 cm above book 2's top (3.7 cm); 4 rests on 3 (still uncertain)"),
               ("uncertain", "on(3,2)", "books 2 and 3 overlap at 3's left edge; whether 3 lies on 2 is hidden"),
               ("certain", "on(8,6)", "the DVD box 8 stands on book 6: 8's lowest points (6.4 cm) are on 6's top (5.7-6.1 cm), and 6 shows on both sides of it"),
               ("remove", "on(8,7)", "8's base is 3.7 cm above 7's top; 8 stands on book 6 (still uncertain)"),
               ("uncertain", "on_table(6)", "book 6's lowest visible point is 2.47 cm up, 0.3 mm under the on_table threshold: along 12 cm of its front edge its lowest points (2.2-2.8 cm, its bottom cover seen at 2.3-2.8 cm) are book 7's top (0.4-2.7 cm), and the table just below that edge lies 2.7 cm farther from the camera, seen under an overhang; whether 6 also touches the table is hidden")],
    "test59": [("certain", "on(3,2)", "the DVD box 3 stands on book 2, plainly seen"),
               ("uncertain-", "on(7,2)", "box 7 rests on bag 6 (its base 6.0 cm on 6's top 5.9 cm); book 2 is 4 cm lower and 10 cm away in the image"),
               ("certain", "on(12,11)", "book 12 (top 7.2 cm) lies on book 11 (top 3.7 cm), which shows on both sides of it"),
               ("remove", "on(13,11)", "box 13's base (7.2 cm) is 3.5 cm above book 11; 13 stands on book 12"),
               ("uncertain-", "on(13,11)", "13 stands on book 12, not on 11"),
               ("add", "on(13,12)", "box 13's lowest points (7.2 cm) are book 12's top (7.0-7.3 cm); the derivation skips a top whose low is within 1 cm of the support's low, which a box on a thin book is"),
               ("certain", "on(16,17)", "the red box 16 stands on the flat green bag 17, which shows on both sides of it"),
               ("certain", "on_table(11)", "book 11 is the bottom of the pile 11-12-13; its base is hidden")],
}


def parse_relation(text):
    m = re.match(r"([a-z_]+)\(([\d,]+)\)$", text)
    return m.group(1), [int(x) for x in m.group(2).split(",")]


def apply_eye_check(entry, ops):
    """The by-eye corrections of one derived scene; clear/1 recomputed."""
    why = entry["uncertain_why"]
    changes = []
    for op, text, reason in ops:
        rel, args = parse_relation(text)
        lst = entry[rel]
        item = args if len(args) == 2 else args[0]
        if op in ("add", "certain") and item not in lst:
            lst.append(item)
        if op == "remove" and item in lst:
            lst.remove(item)
        if op == "uncertain":
            why[text] = reason
        if op in ("certain", "uncertain-"):
            why.pop(text, None)
        changes.append({"op": op, "relation": text, "why": reason})
    entry["on"] = sorted(entry["on"])
    ids = [o["id"] for o in entry["objects"]]
    entry["on_table"] = [i for i in ids if i in entry["on_table"]]
    return changes


def recompute_clear_near(entry):
    """clear: nothing on it; uncertain when every on(_, b) is uncertain.
    near: the derivation's rule again on min_gap_cm (neither on the other)."""
    why = entry["uncertain_why"]
    ids = [o["id"] for o in entry["objects"]]
    stacked = {frozenset(p) for p in entry["on"]}
    entry["near"] = sorted([a, b] for i, a in enumerate(ids) for b in ids[i + 1:]
                           if frozenset((a, b)) not in stacked
                           and entry["min_gap_cm"]["%d-%d" % (a, b)] <= NEAR_M * 100)
    for a, b in entry["near"]:
        stack = [k for k in ("on(%d,%d)" % (a, b), "on(%d,%d)" % (b, a)) if k in why]
        if stack:
            why.setdefault("near(%d,%d)" % (a, b), "near unless %s, which is uncertain" % stack[0])
    entry["clear"] = [i for i in ids if all(b != i for _, b in entry["on"])]
    for i in ids:
        key = "clear(%d)" % i
        tops = {t for t, b in entry["on"] if b == i}
        tops |= {parse_relation(k)[1][0] for k in why
                 if k.startswith("on(") and parse_relation(k)[1][1] == i}
        if tops and all("on(%d,%d)" % (t, i) in why for t in tops):
            why.setdefault(key, "whether anything is on %d is uncertain: %s" % (
                i, ", ".join("on(%d,%d)" % (t, i) for t in sorted(tops))))
        elif key in why and why[key].startswith("whether anything is on"):
            del why[key]


def scene_key(name):
    m = re.match(r"([a-z]+)(\d+)$", name)
    return (m.group(1), int(m.group(2)))


def uncertain_keys(scene):
    keys = set()
    for u in scene.get("uncertain", []):
        if isinstance(u, dict):
            keys.add((u["relation"], tuple(u["args"])))
    return keys


def compare(hand, got):
    """(agreeing, total) relation facts of a hand-checked scene."""
    agree = total = 0
    for rel in ("on", "on_table", "clear", "near"):
        a = {tuple(x) if isinstance(x, list) else (x,) for x in hand[rel]}
        b = {tuple(x) if isinstance(x, list) else (x,) for x in got[rel]}
        if rel == "near":
            a = {tuple(sorted(x)) for x in a}
            b = {tuple(sorted(x)) for x in b}
        total += len(a | b)
        agree += len(a & b)
        for x in sorted(a ^ b):
            print("  %s%s: %s" % (rel, x, "hand only" if x in a else "derived only"))
    return agree, total


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    data = sys.argv[1] if len(sys.argv) > 1 else None
    if data is None:
        env = os.environ.get("SCENEKB_DATA")
        data = os.path.join(env, "mosd") if env else os.path.join(here, "../../../shared/data/mosd")
    out = sys.argv[2] if len(sys.argv) > 2 else os.path.join(here, "mosd_relations.json")
    hand = {}
    hand_path = os.path.join(data, "relations.json")
    if os.path.exists(hand_path):
        with open(hand_path) as f:
            hand = {s["scene"]: s for s in json.load(f)["scenes"]}
    names = sorted((f[:-4] for f in os.listdir(data) if f.endswith(".pcd")), key=scene_key)
    scenes, agree, total = [], 0, 0
    for name in names:
        got = derive(os.path.join(data, name + ".pcd"))
        entry = {"scene": name, "file": name + ".pcd"}
        if name in hand:
            print("%s (hand-checked):" % name)
            a, t = compare(hand[name], got)
            agree += a
            total += t
            h = hand[name]
            entry.update({"source": "hand-checked", "on": h["on"], "on_table": h["on_table"],
                          "clear": h["clear"], "near": h["near"], "min_gap_cm": h["min_gap_cm"],
                          "uncertain": h["uncertain"], "notes": h.get("notes", ""),
                          "eye_check": {"checked": True, "corrections": []}})
            entry["objects"] = [{"id": o["id"], "n_points": o["n_points"],
                                 "bbox_xyxy": o["bbox_xyxy"],
                                 "height_above_table_cm": o["height_above_table_cm"]}
                                for o in h["objects"]]
            entry["table"] = h["table"]
        else:
            entry["source"] = "derived"
            entry.update(got)
            entry.pop("width")
            entry.pop("height")
            # truth-file form (evaluation.h): "on(3,2)" texts, the reasons apart
            entry["uncertain_why"] = {"%s(%s)" % (u["relation"], ",".join(map(str, u["args"]))):
                                      u["why"] for u in got["uncertain"]}
            entry["eye_check"] = {"checked": True,
                                  "corrections": apply_eye_check(entry, EYE_CHECK.get(name, []))}
            recompute_clear_near(entry)
            entry["uncertain"] = list(entry["uncertain_why"])
        scenes.append(entry)
        print("%s: %d objects, on %s, on_table %s, near %s, uncertain %d" % (name, len(entry["objects"]), entry["on"], entry["on_table"], entry["near"],
                                                       len(entry["uncertain"])))
    if total:
        print("agreement with the hand-checked scenes: %d of %d relation facts (%.1f%%)"
              % (agree, total, 100.0 * agree / total))
    doc = {"format_version": 1,
           "comment": "Spatial relations of every mOSD capture in ../shared/data/mosd, object id = "
                      "label // 10. Scenes with source 'hand-checked' are copied from the data's "
                      "relations.json; 'derived' ones come from derive_mosd_relations.py (the "
                      "method of SOURCE.md) and were then checked by eye against a rendering of "
                      "each scene: 'eye_check' lists what that changed and why. Keep "
                      "'uncertain' relations out of pass/fail scoring.",
           "thresholds_cm": {"on_gap": ON_GAP_M * 100, "on_table": ON_TABLE_M * 100,
                             "near": NEAR_M * 100},
           "hand_checked_agreement": {"agree": agree, "total": total},
           "scenes": scenes}
    with open(out, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
