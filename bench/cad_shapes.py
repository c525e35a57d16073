#!/usr/bin/env python3
"""Writes the two CAD markers of docs/benchmarks.md's "Other shapes" section as binary STL (mm,
the tool point at the origin), the same geometry as crates/registration/tests/mesh_scene.rs's
`frustum()` and `l_prism()`:

  frustum.stl  a 40 x 30 mm base, a 30 x 22 mm top 22 mm above it, shifted off-centre
  lblock.stl   an L-shaped prism: arms 50 x 12 and 12 x 35 mm (15 wide where they meet), 20 mm high

Usage: python3 bench/cad_shapes.py DIR
then e.g. pipeline simulate --marker-mesh DIR/lblock.stl --scans 30 --seed 3 --out S --truth S.json
"""
import struct
import sys
from pathlib import Path


def write_stl(path, tris):
    with open(path, "wb") as out:
        out.write(b"\0" * 80)
        out.write(struct.pack("<I", len(tris)))
        for t in tris:
            out.write(struct.pack("<3f", 0, 0, 0))
            for v in t:
                out.write(struct.pack("<3f", *v))
            out.write(b"\0\0")


def frustum():
    h, off = 22.0, (-18.0, -14.0, -9.0)
    bot = [(0, 0), (40, 0), (40, 30), (0, 30)]
    top = [(2, 2), (32, 2), (32, 24), (2, 24)]
    p = lambda x, y, z: (x + off[0], y + off[1], z + off[2])
    b = [p(x, y, 0) for x, y in bot]
    t = [p(x, y, h) for x, y in top]
    tris = [(t[0], t[1], t[2]), (t[0], t[2], t[3]), (b[0], b[2], b[1]), (b[0], b[3], b[2])]
    for i in range(4):
        j = (i + 1) % 4
        tris += [(b[i], b[j], t[j]), (b[i], t[j], t[i])]
    return tris


def lblock():
    # counter-clockwise, with the vertices its rectangles share (no T-junctions)
    poly = [(0, 0), (15, 0), (50, 0), (50, 12), (15, 12), (15, 35), (0, 35), (0, 12)]
    rects = [(0, 1, 4, 7), (1, 2, 3, 4), (7, 4, 5, 6)]
    h, off = 20.0, (-18.0, -12.0, -10.0)
    p = lambda i, z: (poly[i][0] + off[0], poly[i][1] + off[1], z + off[2])
    tris = []
    for a, b, c, d in rects:
        tris += [(p(a, h), p(b, h), p(c, h)), (p(a, h), p(c, h), p(d, h))]
        tris += [(p(a, 0), p(c, 0), p(b, 0)), (p(a, 0), p(d, 0), p(c, 0))]
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        tris += [(p(i, 0), p(j, 0), p(j, h)), (p(i, 0), p(j, h), p(i, h))]
    return tris


if __name__ == "__main__":
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    write_stl(out / "frustum.stl", frustum())
    write_stl(out / "lblock.stl", lblock())
