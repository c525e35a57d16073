#!/usr/bin/env python3
"""A whole session side by side: `pipeline run` cold (an empty output folder: every scan read,
its marker detected and refined, the robot calibrated, the report written) against the marker
script a user would write with Open3D (bench/sphere_open3d.py's detector: Open3D PCA normals,
300 hypotheses c = p - r*n, known-radius Gauss-Newton; given the true sigma) run over the same
scan files, which finds the centres only. Alternating, `--repeats` times each; wall times.

Usage: python3 bench/session_open3d.py SESSION --pipeline target/release/pipeline
       [--truth TRUTH.json] [--sigma 0.02] [--repeats 3]
(`pipeline simulate --out SESSION --truth TRUTH.json` writes both.)
"""
import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sphere_open3d import detect  # noqa: E402


def open3d_session(scans, r, sigma):
    rng = np.random.default_rng(1)
    centres = {}
    for f in scans:
        pts = np.asarray(o3d.io.read_point_cloud(str(f)).points)
        centres[f.stem] = detect(pts, r, sigma, rng)
    return centres


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("session", type=Path)
    ap.add_argument("--pipeline", type=Path, required=True)
    ap.add_argument("--truth", type=Path)
    ap.add_argument("--sigma", type=float, default=0.02)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    toml = tomllib.loads((a.session / "session.toml").read_text())
    r = float(toml["marker"]["radius"])
    scans = sorted((a.session / toml.get("scans", "scans")).glob("*.ply"))
    ours, theirs = [], []
    centres = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        for _ in range(a.repeats):
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            subprocess.run([str(a.pipeline), "-q", "run", str(a.session), "--out", str(out)],
                           check=True)
            ours.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            centres = open3d_session(scans, r, a.sigma)
            theirs.append(time.perf_counter() - t0)
    found = ""
    if a.truth:
        truth = {s["scan"]: np.array(s["center_scanner"]) for s in json.loads(a.truth.read_text())["scans"]}
        ok = sum(1 for k, c in centres.items()
                 if c is not None and k in truth and np.linalg.norm(c - truth[k]) < 0.1 * r)
        found = f"; the Open3D script's centres within 0.1 r of the truth: {ok}/{len(scans)}"
    mo, mt = np.median(ours), np.median(theirs)
    print(f"{len(scans)} scans, r = {r} mm{found}")
    print(f"pipeline run, cold (whole run): {', '.join(f'{t:.2f}' for t in ours)} s, median {mo:.2f} s")
    print(f"Open3D script (centres only):   {', '.join(f'{t:.2f}' for t in theirs)} s, median {mt:.2f} s")
    print(f"ratio of medians: {mt / mo:.1f}x")


if __name__ == "__main__":
    main()
