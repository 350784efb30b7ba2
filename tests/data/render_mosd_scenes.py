#!/usr/bin/python3
"""Render mOSD captures for checking their relation labels by eye.

Usage: render_mosd_scenes.py OUT_DIR [SCENE ...]   (scene = file name without .pcd)
  The data folder is $SCENEKB_DATA/mosd or ../shared/data/mosd (as
  derive_mosd_relations.py); no scene given = every capture there.

Writes OUT_DIR/SCENE.png: the capture's colors (invalid points darkened), every
object (id = label // 10) tinted and outlined in its own color with its id at
the median pixel, and prints each object's [2nd, 98th] percentile height above
the table plane, which is what settles a stack a picture leaves open.
Unorganized clouds are projected with the 525 / 319.5 / 239.5 intrinsics.
"""
import os
import struct
import sys
import zlib

import numpy as np

import derive_mosd_relations as derive

FONT = {  # 3 x 5 digits
    "0": ["111", "101", "101", "101", "111"], "1": ["010", "110", "010", "010", "111"],
    "2": ["111", "001", "111", "100", "111"], "3": ["111", "001", "111", "001", "111"],
    "4": ["101", "101", "111", "001", "001"], "5": ["111", "100", "111", "001", "111"],
    "6": ["111", "100", "111", "101", "111"], "7": ["111", "001", "001", "001", "001"],
    "8": ["111", "101", "111", "101", "111"], "9": ["111", "101", "111", "001", "111"]}
PALETTE = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255), (0, 255, 255),
           (255, 128, 0), (128, 0, 255), (0, 128, 0), (128, 128, 255), (255, 128, 128),
           (128, 64, 0), (0, 0, 128), (255, 255, 255), (128, 128, 0), (0, 128, 128)]


def write_png(path, img):
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def draw_number(img, text, x, y, scale, color):
    w, h = len(text) * 4 * scale, 6 * scale
    x = max(0, min(img.shape[1] - w, x - w // 2))
    y = max(0, min(img.shape[0] - h, y - h // 2))
    img[y:y + h, x:x + w] = 0
    for i, ch in enumerate(text):
        for r, row in enumerate(FONT[ch]):
            for c, bit in enumerate(row):
                if bit == "1":
                    yy, xx = y + scale // 2 + r * scale, x + scale // 2 + (i * 4 + c) * scale
                    img[yy:yy + scale, xx:xx + scale] = color


def render(path, out):
    cols, width, height = derive.read_pcd_columns(path)
    lab = cols["label"].astype(np.int64)
    rgba = cols["rgba"].astype(np.uint32)
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float64)
    rgb = np.stack([(rgba >> 16) & 255, (rgba >> 8) & 255, rgba & 255], axis=1).astype(np.float64)
    if height > 1:
        u, v = np.arange(width * height) % width, np.arange(width * height) // width
    else:
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.nan_to_num(np.round(525.0 * xyz[:, 0] / xyz[:, 2] + 319.5)).astype(np.int64)
            v = np.nan_to_num(np.round(525.0 * xyz[:, 1] / xyz[:, 2] + 239.5)).astype(np.int64)
    inside = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
    img = np.zeros((480, 640, 3))
    grid = np.zeros((480, 640), np.int64)
    img[v[inside], u[inside]] = rgb[inside]
    grid[v[inside], u[inside]] = lab[inside]
    oid = np.where(grid >= 10, grid // 10, 0)
    ids = sorted(set(oid[oid > 0].tolist()))
    for i in ids:
        m = oid == i
        edge = m & ~(np.roll(m, 1, 0) & np.roll(m, -1, 0) & np.roll(m, 1, 1) & np.roll(m, -1, 1))
        edge |= np.roll(edge, 1, 0) | np.roll(edge, 1, 1)
        img[m] = 0.75 * img[m] + 0.25 * np.array(PALETTE[i % len(PALETTE)])
        img[edge] = PALETTE[i % len(PALETTE)]
    img[grid == 0] *= 0.35
    img = img.clip(0, 255).astype(np.uint8)
    for i in ids:
        ys, xs = np.nonzero(oid == i)
        draw_number(img, str(i), int(np.median(xs)), int(np.median(ys)), 3, PALETTE[i % len(PALETTE)])
    write_png(out, img)
    valid = np.isfinite(xyz).all(axis=1) & (lab > 0)
    nrm, d, _ = derive.table_plane(xyz[valid & (lab < 10)])
    h = xyz @ nrm + d
    return {i: np.percentile(h[valid & (lab // 10 == i)], [2, 98]) * 100 for i in ids}


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    here = os.path.dirname(os.path.abspath(__file__))
    env = os.environ.get("SCENEKB_DATA")
    data = os.path.join(env, "mosd") if env else os.path.join(here, "../../../shared/data/mosd")
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    names = sys.argv[2:] or sorted((f[:-4] for f in os.listdir(data) if f.endswith(".pcd")),
                                   key=derive.scene_key)
    for name in names:
        heights = render(os.path.join(data, name + ".pcd"), os.path.join(out, name + ".png"))
        print("%s: %s" % (name, " ".join("%d %.1f-%.1f cm" % (i, lo, hi)
                                         for i, (lo, hi) in heights.items())))


if __name__ == "__main__":
    main()
