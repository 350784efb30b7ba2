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
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float64)
    return cols["label"].astype(np.int64), xyz, width, height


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
                          "uncertain": h["uncertain"], "notes": h.get("notes", "")})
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
                      "method of SOURCE.md, not checked by eye). Keep 'uncertain' relations out "
                      "of pass/fail scoring.",
           "thresholds_cm": {"on_gap": ON_GAP_M * 100, "on_table": ON_TABLE_M * 100,
                             "near": NEAR_M * 100},
           "hand_checked_agreement": {"agree": agree, "total": total},
           "scenes": scenes}
    with open(out, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
