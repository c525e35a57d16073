#!/usr/bin/env python3
"""Side-by-side sphere-marker detection: a plain Open3D + numpy detector vs crates/registration.

The scenes (whole-cell clutter, tests/sphere_cell.rs) and our result on each come from
  SPHERE_SCENES_OUT=DIR cargo test --release -p registration --test sphere_cell -- --ignored export_scenes
The Open3D side is what a user would write in ~40 lines (issue 16): PCA normals of 20 nearest
neighbours (Open3D), oriented to the scanner at the origin, 300 hypotheses c = p - r*n from random
points, each scored by the points within 3 sigma of the sphere (sigma: the scene's noise, given),
the best refined by known-radius Gauss-Newton on its inliers. Normal estimation is timed too.

Usage: python3 bench/sphere_open3d.py DIR
"""
import csv
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d


def detect(pts, r, sigma, rng, hypotheses=300):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    n = np.asarray(pc.normals)
    band = max(3.0 * sigma, 1e-3 * r)
    idx = rng.choice(len(pts), size=min(hypotheses, len(pts)), replace=False)
    best, best_score = None, -1
    tree = o3d.geometry.KDTreeFlann(pc)
    for i in idx:
        c = pts[i] - r * n[i]
        _, nb, _ = tree.search_radius_vector_3d(c, r + band)
        if len(nb) == 0:
            continue
        d = np.linalg.norm(pts[np.asarray(nb)] - c, axis=1)
        score = int(np.count_nonzero(np.abs(d - r) < band))
        if score > best_score:
            best, best_score = c, score
    if best is None:
        return None
    c = best
    for _ in range(20):
        d = np.linalg.norm(pts - c, axis=1)
        inl = pts[np.abs(d - r) < band]
        if len(inl) < 10:
            return None
        v = inl - c
        dn = np.linalg.norm(v, axis=1)
        u = v / dn[:, None]
        step = np.linalg.solve(u.T @ u, u.T @ (dn - r))
        c = c + step
        if np.linalg.norm(step) < 1e-9:
            break
    return c


def main():
    out = Path(sys.argv[1])
    rows = list(csv.DictReader(open(out / "scenes.csv")))
    rng = np.random.default_rng(1)
    groups = {}
    for row in rows:
        pts = np.asarray(o3d.io.read_point_cloud(str(out / f"{row['scene']}.ply")).points)
        r, sigma = float(row["radius"]), float(row["noise"])
        truth = np.array([float(row["cx"]), float(row["cy"]), float(row["cz"])])
        t0 = time.perf_counter()
        c = detect(pts, r, sigma, rng)
        ms = (time.perf_counter() - t0) * 1e3
        err = np.linalg.norm(c - truth) if c is not None else np.nan
        g = groups.setdefault(row["scene"].split("_")[0], [])
        g.append((float(row["ref_err"]), row["our_status"] == "ok", float(row["our_err"]),
                  float(row["our_ms"]), err, ms, r, sigma, row["support"], row["points"]))
    print("| scenes | ours: found | ours: RMS error / ref | ours: ms | Open3D script: found (≤ 0.1 r) | Open3D: RMS error / ref | Open3D: ms |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for k, g in groups.items():
        ref = np.sqrt(np.mean([x[0] ** 2 for x in g]))
        ours = [x[2] for x in g if x[1]]
        o3 = [x[4] for x in g if np.isfinite(x[4]) and x[4] < 0.1 * x[6]]
        rms = lambda v: np.sqrt(np.mean(np.square(v))) if v else np.nan
        r, sigma, sup, pts = g[0][6], g[0][7], g[0][8], g[0][9]
        print(f"| r {r} mm, σ {sigma} mm, support {float(sup)*100:.1f}%, {pts} points | "
              f"{len(ours)}/{len(g)} | {rms(ours)/ref:.2f} | {np.mean([x[3] for x in g]):.1f} | "
              f"{len(o3)}/{len(g)} | {rms(o3)/ref:.2f} | {np.mean([x[5] for x in g]):.0f} |")


if __name__ == "__main__":
    main()
