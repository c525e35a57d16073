#!/usr/bin/env python3
"""Side-by-side PLY read timings: Open3D's read_point_cloud vs registration::read_ply.

Same files, same run: times Open3D first, then runs the divan benchmark
`cargo bench -p registration --bench ply` and prints both with the ratios.

Files:
  - the Stanford bunny bun000.ply (ascii, CRLF, 40 256 vertices + a range_grid element)
  - a 2M-point binary_little_endian float xyz file in $TMPDIR/registration-bench/
    (written by the Rust benchmark; written here with numpy if it does not exist yet, with
    the same header layout)

Usage: python3 bench/ply_read_open3d.py [--repeats N] [--no-rust]
Environment: CARGO_TARGET_DIR is passed through to cargo.
"""
import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d

ROOT = Path(__file__).resolve().parent.parent
BUNNY = ROOT.parent / "shared" / "data" / "stanford-bunny" / "bun000.ply"
BIG = Path(tempfile.gettempdir()) / "registration-bench" / "points_2m_f32_le.ply"


def ensure_big():
    if BIG.exists():
        return
    BIG.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    n = 2_000_000
    pts = np.empty((n, 3), dtype="<f4")
    pts[:, 0] = rng.uniform(-500, 500, n)
    pts[:, 1] = rng.uniform(-500, 500, n)
    pts[:, 2] = rng.uniform(200, 1500, n)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by registration\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    with open(BIG, "wb") as f:
        f.write(header.encode())
        f.write(pts.tobytes())


def time_open3d(path, repeats):
    times = []
    n = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        pc = o3d.io.read_point_cloud(str(path))
        n = len(pc.points)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), n


UNITS = {"ns": 1e-9, "µs": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0}


def parse_divan(text):
    """name -> (fastest, median) seconds from divan's table."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"^[│ ]*[├╰]─ (\S+)\s+(.*)$", line)
        if not m:
            continue
        cols = [c.strip() for c in m.group(2).split("│")]
        vals = []
        for c in cols[:3]:
            mm = re.match(r"([\d.]+) (ns|µs|us|ms|s)$", c)
            vals.append(float(mm.group(1)) * UNITS[mm.group(2)] if mm else None)
        if len(vals) == 3 and vals[0] is not None:
            out[m.group(1)] = (vals[0], vals[2])
    return out


def run_divan(bench):
    """Runs `cargo bench -p registration --bench BENCH`, prints its table, returns it parsed."""
    res = subprocess.run(
        ["cargo", "bench", "-p", "registration", "--bench", bench],
        cwd=ROOT, capture_output=True, text=True, env=os.environ.copy(),
    )
    if res.returncode != 0:
        print(res.stderr, file=sys.stderr)
        sys.exit(1)
    print(res.stdout)
    return parse_divan(res.stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--no-rust", action="store_true")
    args = ap.parse_args()
    ensure_big()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

    o3d_bunny = time_open3d(BUNNY, args.repeats * 2)
    o3d_big = time_open3d(BIG, args.repeats)
    print(f"open3d {o3d.__version__}")
    print(f"  bun000.ply (ascii, {o3d_bunny[2]} points): median {o3d_bunny[0]*1e3:.1f} ms, min {o3d_bunny[1]*1e3:.1f} ms")
    print(f"  2M binary ({o3d_big[2]} points):        median {o3d_big[0]*1e3:.1f} ms, min {o3d_big[1]*1e3:.1f} ms")
    if args.no_rust:
        return
    rust = run_divan("ply")
    print("| file | Open3D median (ms) | registration::read_ply median (ms) | speed-up |")
    print("| --- | ---: | ---: | ---: |")
    for label, key, o3 in [
        ("bun000.ply ascii", "bunny_ascii_read_ply", o3d_bunny),
        ("2M binary float", "binary_2m_read_ply", o3d_big),
    ]:
        if key in rust:
            r = rust[key][1]
            print(f"| {label} | {o3[0]*1e3:.1f} | {r*1e3:.1f} | {o3[0]/r:.1f}× |")


if __name__ == "__main__":
    main()
