#!/usr/bin/env python3
"""Side-by-side ICP benchmark: Open3D 0.20 registration_icp vs crates/registration, in one run.

Same files (Stanford bunny bun045 -> bun000), same start (5 deg about (1,2,3)/sqrt(14) through the
source centroid, then 5 mm along (2,-1,1)/sqrt(6), on top of the bun.conf pose), same schedule
(max correspondence distance 4 -> 2 -> 1 -> 0.5 mm, each stage started from the previous result),
same iteration cap (30 per stage) and same stall test (|d fitness| < 1e-6 and |d rmse| < 1e-6 mm;
our step test is switched off in the benchmark), target normals from 20 nearest neighbours computed
outside the ICP timing in both.

Usage: python3 bench/icp_open3d.py [--repeats N] [--no-rust]
The Rust side is `cargo bench -p registration --bench icp` (release), run from here and parsed.
"""
import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data" / "stanford-bunny"
reg = o3d.pipelines.registration

STAGES_MM = [4.0, 2.0, 1.0, 0.5]
MAX_IT = 30


def conf_pose(name):
    """T = [R(q)^T | t] (common_from_scan), metres; scalar-last quaternion."""
    for line in (DATA / "bun.conf").read_text().splitlines():
        f = line.split()
        if len(f) == 9 and f[0] == "bmesh" and f[1] == name:
            t = np.array([float(v) for v in f[2:5]])
            qx, qy, qz, qw = (float(v) for v in f[5:9])
            r = o3d.geometry.get_rotation_matrix_from_quaternion([qw, qx, qy, qz])
            m = np.eye(4)
            m[:3, :3] = r.T
            m[:3, 3] = t
            return m
    raise KeyError(name)


def axis_angle(axis, deg):
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a) * np.radians(deg)
    return o3d.geometry.get_rotation_matrix_from_axis_angle(a)


def start_pose(truth, src):
    c = truth[:3, :3] @ np.asarray(src.points).mean(axis=0) + truth[:3, 3]
    r = axis_angle([1, 2, 3], 5.0)
    shift = np.array([2.0, -1.0, 1.0]) / np.sqrt(6.0) * 0.005
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = c + shift - r @ c
    return m @ truth


def mean_disp_mm(pts, a, b):
    pa = pts @ a[:3, :3].T + a[:3, 3]
    pb = pts @ b[:3, :3].T + b[:3, 3]
    return 1e3 * np.linalg.norm(pa - pb, axis=1).mean()


def run_icp(src, tgt, init, method, kernel):
    t = init
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-9, max_iteration=MAX_IT)
    res = None
    for d_mm in STAGES_MM:
        d = d_mm * 1e-3
        if method == "point_to_plane":
            est = reg.TransformationEstimationPointToPlane(
                reg.TukeyLoss(k=d) if kernel == "tukey" else reg.L2Loss())
        else:
            est = reg.TransformationEstimationPointToPoint()
        res = reg.registration_icp(src, tgt, d, t, est, crit)
        t = res.transformation
    return res, t


def run_icp_tensor(src_t, tgt_t, init):
    """Tensor-API point-to-plane L2 (reports its iteration count)."""
    tr = o3d.t.pipelines.registration
    t = o3d.core.Tensor(init)
    iters = 0
    res = None
    for d_mm in STAGES_MM:
        res = tr.icp(src_t, tgt_t, d_mm * 1e-3, t, tr.TransformationEstimationPointToPlane(),
                     tr.ICPConvergenceCriteria(1e-6, 1e-9, MAX_IT))
        t = res.transformation
        iters += res.num_iterations
    return res, t.numpy(), iters


def small_gicp_case(src_pts, tgt_pts, init, truth, repeats):
    """Second comparison, if small_gicp is installed: PLANE_ICP on the prepared target (20-NN
    normals, kd-tree), same stages and cap, 2 threads. Its stopping rule is a step test
    (rotation < 1e-7 rad and translation < 1e-5 mm), like our default, not Open3D's stall test."""
    try:
        import small_gicp
    except ImportError:
        print("small_gicp not installed: skipped")
        return None
    tgt = small_gicp.PointCloud(tgt_pts)
    tree = small_gicp.KdTree(tgt_pts, num_threads=2)
    small_gicp.estimate_normals(tgt, tree, num_neighbors=20, num_threads=2)
    src = small_gicp.PointCloud(src_pts)

    def run():
        t = init
        iters = 0
        for d_mm in STAGES_MM:
            r = small_gicp.align(tgt, src, tree, t, registration_type="PLANE_ICP",
                                 max_correspondence_distance=d_mm * 1e-3, num_threads=2,
                                 max_iterations=MAX_IT, rotation_epsilon=1e-7, translation_epsilon=1e-8)
            t = r.T_target_source
            iters += r.iterations
        return t, iters

    t, iters = run()
    tm = median_time(run, repeats)
    print(f"small_gicp PLANE_ICP (step test): {1e3 * tm:8.2f} ms  error {mean_disp_mm(src_pts, t, truth):.4f} mm  "
          f"iterations {iters}")
    return tm


def median_time(f, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


DIVAN_UNITS = {"ns": 1e-9, "µs": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0}
DIVAN_ROW = re.compile(r"[├╰]─ (\S+)\s+([\d.]+) (\S+)\s+│\s+[\d.]+ \S+\s+│\s+([\d.]+) (\S+)")


def rust_bench():
    """Runs the divan bench; returns ({name: (fastest s, median s)}, raw output)."""
    env = dict(os.environ)
    env.setdefault("CARGO_TARGET_DIR", str(ROOT / "target"))
    out = subprocess.run(
        ["cargo", "bench", "-p", "registration", "--bench", "icp"],
        cwd=ROOT, env=env, capture_output=True, text=True, check=True).stdout
    rows = {}
    for line in out.splitlines():
        m = DIVAN_ROW.search(line)
        if m:
            rows[m.group(1)] = (float(m.group(2)) * DIVAN_UNITS[m.group(3)],
                                float(m.group(4)) * DIVAN_UNITS[m.group(5)])
    return rows, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--no-rust", action="store_true")
    args = ap.parse_args()

    print(f"Open3D {o3d.__version__}, threads: all ({os.cpu_count()} cores)")
    t0 = time.perf_counter()
    tgt = o3d.io.read_point_cloud(str(DATA / "bun000.ply"))
    src = o3d.io.read_point_cloud(str(DATA / "bun045.ply"))
    print(f"read both: {1e3 * (time.perf_counter() - t0):.1f} ms; {len(src.points)} -> {len(tgt.points)} points")
    truth = np.linalg.inv(conf_pose("bun000.ply")) @ conf_pose("bun045.ply")
    init = start_pose(truth, src)
    src_pts = np.asarray(src.points)
    print(f"start: {mean_disp_mm(src_pts, init, truth):.3f} mm mean displacement from bun.conf")

    knn = o3d.geometry.KDTreeSearchParamKNN(20)
    t_normals = median_time(lambda: o3d.geometry.PointCloud(tgt).estimate_normals(knn), args.repeats)
    tgt.estimate_normals(knn)

    o3d_times = {}
    cases = [("point_to_plane", "l2"), ("point_to_plane", "tukey"), ("point_to_point", "l2")]
    for method, kernel in cases:
        res, t = run_icp(src, tgt, init, method, kernel)
        tm = median_time(lambda: run_icp(src, tgt, init, method, kernel), args.repeats)
        o3d_times[f"{method}_{kernel}"] = tm
        print(f"open3d {method:15s} {kernel:5s}: {1e3 * tm:8.2f} ms  "
              f"error {mean_disp_mm(src_pts, t, truth):.4f} mm  rmse {1e3 * res.inlier_rmse:.4f} mm  "
              f"fitness {res.fitness:.4f}")
    src_t = o3d.t.geometry.PointCloud.from_legacy(src)
    tgt_t = o3d.t.geometry.PointCloud.from_legacy(tgt)
    res, t, iters = run_icp_tensor(src_t, tgt_t, init)
    tm = median_time(lambda: run_icp_tensor(src_t, tgt_t, init), args.repeats)
    o3d_times["tensor_point_to_plane_l2"] = tm
    print(f"open3d.t point_to_plane  l2   : {1e3 * tm:8.2f} ms  error {mean_disp_mm(src_pts, t, truth):.4f} mm  "
          f"rmse {1e3 * res.inlier_rmse.item() if hasattr(res.inlier_rmse, 'item') else 1e3 * res.inlier_rmse:.4f} mm  "
          f"fitness {res.fitness if isinstance(res.fitness, float) else res.fitness.item():.4f}  iterations {iters}")
    print(f"open3d estimate_normals KNN(20): {1e3 * t_normals:.2f} ms")
    o3d_times["small_gicp"] = small_gicp_case(src_pts, np.asarray(tgt.points), init, truth, args.repeats)
    o3d_full = o3d_times["point_to_plane_tukey"] + t_normals

    if args.no_rust:
        return
    print("\nrunning cargo bench -p registration --bench icp ...", flush=True)
    rows_rs, raw = rust_bench()
    print(raw)
    rows = [("ICP point-to-plane L2", "point_to_plane_l2", o3d_times["point_to_plane_l2"]),
            ("ICP point-to-plane Tukey", "point_to_plane_tukey", o3d_times["point_to_plane_tukey"]),
            ("ICP point-to-point L2", "point_to_point_l2", o3d_times["point_to_point_l2"]),
            ("normals KNN 20", "normals_k20", t_normals),
            ("default opts vs small_gicp", "icp_default_options", o3d_times.get("small_gicp")),
            ("normals + ICP p2plane Tukey", "icp_full", o3d_full)]
    print(f"{'case':30s} {'open3d median':>14s} {'rust median':>12s} {'rust fastest':>13s} {'ratio (median)':>15s}")
    for label, key, t_o3d in rows:
        if t_o3d is None:
            continue
        if key not in rows_rs:
            print(f"{label:30s} {1e3 * t_o3d:12.1f}ms {'?':>12s}")
            continue
        fastest, med = rows_rs[key]
        print(f"{label:30s} {1e3 * t_o3d:12.1f}ms {1e3 * med:10.1f}ms {1e3 * fastest:11.1f}ms {t_o3d / med:14.2f}x")


if __name__ == "__main__":
    sys.exit(main())
