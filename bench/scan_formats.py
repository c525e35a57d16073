#!/usr/bin/env python3
"""Side-by-side scan-format read timings, per million points: the reference libraries' readers
(pye57 on libE57Format, laspy with lazrs, Open3D) against registration::read_scan_bytes
(`cargo bench -p registration --bench formats`) on the same files, in one run.

Writes, once, into $TMPDIR/registration-bench/formats/: a 1M-point cloud (a 100 mm sphere cap
and a wall, 1-2 m from the scanner, metres for E57/LAS and mm for PLY/PCD) as binary float PLY,
E57 (pye57), LAS and LAZ (laspy, 1e-7 m steps), PCD binary and binary_compressed (Open3D).

Usage: python3 bench/scan_formats.py [--repeats N] [--no-rust]
Needs numpy, pye57, laspy, lazrs, open3d (`pip install pye57 laspy lazrs open3d-cpu`).
"""
import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import laspy
import numpy as np
import open3d as o3d
import pye57

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ply_read_open3d import run_divan  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DIR = Path(tempfile.gettempdir()) / "registration-bench" / "formats"
N = 1_000_000


def cloud_mm():
    rng = np.random.default_rng(11)
    p = np.empty((N, 3))
    p[:, 0] = rng.uniform(-400, 400, N)
    p[:, 1] = rng.uniform(-400, 400, N)
    p[:, 2] = 1500 + rng.normal(0, 0.02, N)
    return p.astype(np.float32).astype(np.float64)


def ensure_files():
    DIR.mkdir(parents=True, exist_ok=True)
    if (DIR / "points_1m_compressed.pcd").exists():
        return
    p = cloud_mm()
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {N}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    with open(DIR / "points_1m.ply", "wb") as f:
        f.write(header.encode())
        f.write(p.astype("<f4").tobytes())
    m = p / 1000.0
    e57 = pye57.E57(str(DIR / "points_1m.e57"), mode="w")
    e57.write_scan_raw({"cartesianX": m[:, 0], "cartesianY": m[:, 1], "cartesianZ": m[:, 2]})
    e57.close()
    for ext in ("las", "laz"):
        h = laspy.LasHeader(point_format=0, version="1.2")
        h.scales = np.array([1e-7] * 3)
        h.offsets = np.round(m.mean(axis=0), 3)
        las = laspy.LasData(h)
        las.x, las.y, las.z = m[:, 0], m[:, 1], m[:, 2]
        las.write(str(DIR / f"points_1m.{ext}"))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    o3d.io.write_point_cloud(str(DIR / "points_1m_binary.pcd"), cloud)
    o3d.io.write_point_cloud(str(DIR / "points_1m_compressed.pcd"), cloud, compressed=True)


def timed(f, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = f()
        times.append(time.perf_counter() - t0)
        assert n == N, n
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--no-rust", action="store_true")
    args = ap.parse_args()
    ensure_files()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    # the libraries read from the file (cached by the OS after the first repeat); the Rust
    # benchmark parses bytes already in memory
    ref = {
        "ply_1m": ("Open3D", lambda: len(o3d.io.read_point_cloud(str(DIR / "points_1m.ply")).points)),
        "e57_1m": ("pye57", lambda: len(pye57.E57(str(DIR / "points_1m.e57")).read_scan_raw(0)["cartesianX"])),
        "las_1m": ("laspy", lambda: len(laspy.read(str(DIR / "points_1m.las")).xyz)),
        "laz_1m": ("laspy+lazrs", lambda: len(laspy.read(str(DIR / "points_1m.laz")).xyz)),
        "pcd_binary_1m": ("Open3D", lambda: len(o3d.io.read_point_cloud(str(DIR / "points_1m_binary.pcd")).points)),
        "pcd_compressed_1m": ("Open3D", lambda: len(o3d.io.read_point_cloud(str(DIR / "points_1m_compressed.pcd")).points)),
    }
    ref_t = {k: timed(f, args.repeats) for k, (_, f) in ref.items()}
    if args.no_rust:
        for k, t in ref_t.items():
            print(f"{k}: {ref[k][0]} {t * 1e3:.1f} ms")
        return
    rust = run_divan("formats")
    ply = rust.get("ply_1m", (None, None))[1]
    print("| 1M points | reference reader, median (ms) | read_scan_bytes, median (ms) | reference ÷ ours | ours ÷ our PLY |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for k, (who, _) in ref.items():
        if k in rust:
            r = rust[k][1]
            print(f"| {k} | {who} {ref_t[k] * 1e3:.1f} | {r * 1e3:.1f} | {ref_t[k] / r:.1f}× | {r / ply:.2f} |")


if __name__ == "__main__":
    main()
