#!/usr/bin/env python3
"""Side-by-side CAD-template location: Open3D's global registration pipeline vs crates/registration.

The scenes (the demo marker on a stem and flange in front of a wall, ray-cast, ~50k points;
tests/mesh_scene.rs) and our result on each come from
  TEMPLATE_SCENES_OUT=DIR cargo test --release -p registration --test template_mesh -- --ignored export_scenes
The Open3D side is the pipeline its tutorials teach (global registration, then ICP): the marker
mesh sampled (10k points, uniform), both clouds voxel-thinned (2.7 mm, our PPF step), normals
(hybrid radius 2 voxels / 30 neighbours), FPFH (radius 5 voxels / 100), RANSAC on feature matches
(distance 1.5 voxels, edge-length and distance checkers, 100k iterations, confidence 0.999),
then point-to-plane ICP on the full scan (1 mm; the scan's normals, radius 2 mm / 30, timed
too). The template model (sampling, its FPFH) is built
once outside the timing, as ours is. A scene counts as found when the tool point is within 1 mm.
Then the divan benchmark (`cargo bench -p registration --bench template`) runs in the same
invocation unless --no-rust.

Usage: python3 bench/template_open3d.py DIR [--no-rust]
"""
import csv
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d


def main():
    out = Path(sys.argv[1])
    rows = list(csv.DictReader(open(out / "scenes.csv")))
    voxel = 2.7
    mesh = o3d.io.read_triangle_mesh(str(out / "marker.stl"))
    model = mesh.sample_points_uniformly(10000)
    model_down = model.voxel_down_sample(voxel)
    model_down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    model_fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        model_down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
    model.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    res = []
    for row in rows:
        scan = o3d.io.read_point_cloud(str(out / f"{row['scene']}.ply"))
        truth = np.array([float(x) for x in row["pose"].split()]).reshape(4, 4)
        t0 = time.perf_counter()
        down = scan.voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        down.orient_normals_towards_camera_location(np.zeros(3))
        fpfh = o3d.pipelines.registration.compute_fpfh_feature(
            down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
        ransac = o3d.pipelines.registration.registration_ransac_based_on_feature_matching(
            model_down, down, model_fpfh, fpfh, True, 1.5 * voxel,
            o3d.pipelines.registration.TransformationEstimationPointToPoint(False), 3,
            [o3d.pipelines.registration.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             o3d.pipelines.registration.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
            o3d.pipelines.registration.RANSACConvergenceCriteria(100000, 0.999))
        scan.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0, max_nn=30))
        icp = o3d.pipelines.registration.registration_icp(
            model, scan, 1.0, ransac.transformation,
            o3d.pipelines.registration.TransformationEstimationPointToPlane())
        ms = (time.perf_counter() - t0) * 1e3
        # the tool point is the template origin
        err = float(np.linalg.norm(icp.transformation[:3, 3] - truth[:3, 3]))
        res.append((row, err, ms))
    ref = np.sqrt(np.mean([float(r["ref_err"]) ** 2 for r, _, _ in res]))
    ours = [float(r["our_err"]) for r, _, _ in res if r["our_status"] == "ok" and float(r["our_err"]) < 1.0]
    o3 = [e for _, e, _ in res if e < 1.0]
    rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")
    n = len(res)
    print(f"{n} scenes, {np.mean([int(r['points']) for r, _, _ in res]):.0f} points each, "
          f"{np.mean([int(r['marker_points']) for r, _, _ in res]):.0f} on the marker")
    print("| | found (≤ 1 mm) | tool point RMS / known-pose reference | median ms |")
    print("| --- | ---: | ---: | ---: |")
    print(f"| registration (PPF + ICP + surface fit) | {len(ours)}/{n} | {rms(ours) / ref:.2f} | "
          f"{np.median([float(r['our_ms']) for r, _, _ in res]):.1f} |")
    print(f"| Open3D 0.20 (FPFH + RANSAC + point-to-plane ICP) | {len(o3)}/{n} | {rms(o3) / ref:.2f} | "
          f"{np.median([ms for _, _, ms in res]):.1f} |")
    if "--no-rust" not in sys.argv:
        subprocess.run(["cargo", "bench", "-p", "registration", "--bench", "template"], check=True)


if __name__ == "__main__":
    main()
