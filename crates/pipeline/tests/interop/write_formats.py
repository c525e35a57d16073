"""Writes PLY scans (mm) in the formats scanner software and PCL write, with the reference
writers: pye57 (libE57Format) for E57, laspy (lazrs) for LAS/LAZ, Open3D for PCD. PTS, PTX and
xyz have no reference writer installed here (CloudCompare's is a GUI-first build): they are
written by hand to the Leica layouts. Used by crates/pipeline/tests/scan_formats.rs.

    write_formats.py [--scanner-at X,Y,Z] FORMAT SRC.ply DST [FORMAT SRC DST ...]

FORMAT: e57, e57-pose (points in a scanner frame, the pose in the file), e57-two (two scans in
one file), las, laz, pcd-ascii, pcd-binary, pcd-compressed, pcd-organised (NaN rows, viewpoint),
pts, ptx (organised, pose matrix, empty returns). The poses put the scanner at X,Y,Z metres
(0.4,-0.2,1.1 when not given) turned 30 degrees about z and 10 about x.
"""
import sys

import laspy
import numpy as np
import open3d as o3d
import pye57


def num(v):
    """A number's shortest text that reads back as the same double."""
    return repr(float(v))


def points_mm(src):
    return np.asarray(o3d.io.read_point_cloud(src).points, dtype=np.float64)


SCANNER_AT = np.array([0.4, -0.2, 1.1])


def pose():
    """The scanner's pose: turned 30 degrees about z and 10 about x, at SCANNER_AT (m)."""
    a, b = np.radians(30.0), np.radians(10.0)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return rz @ rx, SCANNER_AT.copy()


def quaternion(r):
    w = np.sqrt(max(0.0, 1.0 + np.trace(r))) / 2.0
    return np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)])


def write_e57(p_m, dst, with_pose=False, scans=1):
    """pye57 stores single precision. The plain form adds five points flagged invalid
    (cartesianInvalidState 2) at the origin."""
    e57 = pye57.E57(dst, mode="w")
    for k in range(scans):
        if with_pose:
            r, t = pose()
            local = (p_m - t) @ r  # rows: r^T (p - t)
            data = {"cartesianX": local[:, 0], "cartesianY": local[:, 1], "cartesianZ": local[:, 2]}
            e57.write_scan_raw(data, name=f"scan {k + 1}", rotation=quaternion(r), translation=t)
        else:
            q = np.vstack([p_m, np.zeros((5, 3))])
            state = np.zeros(len(q), dtype=np.int8)
            state[-5:] = 2
            data = {"cartesianX": q[:, 0], "cartesianY": q[:, 1], "cartesianZ": q[:, 2], "cartesianInvalidState": state}
            e57.write_scan_raw(data, name=f"scan {k + 1}")
    e57.close()


def write_las(p_m, dst):
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([1e-7, 1e-7, 1e-7])  # 0.1 µm
    header.offsets = np.round(p_m.mean(axis=0), 3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = p_m[:, 0], p_m[:, 1], p_m[:, 2]
    las.write(dst)  # .laz: compressed by lazrs


def write_pcd(p_mm, dst, ascii=False, compressed=False):
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p_mm))
    if not o3d.io.write_point_cloud(dst, cloud, write_ascii=ascii, compressed=compressed):
        sys.exit(f"Open3D could not write {dst}")


def write_pcd_organised(p_mm, dst):
    """An organised cloud (HEIGHT > 1) with NaN where nothing returned, and the scanner's
    position as its viewpoint (mm, the session's unit)."""
    width = 100
    rows = -(-len(p_mm) // width) + 1
    grid = np.full((rows * width, 3), np.nan, dtype=np.float32)
    grid[width : width + len(p_mm)] = p_mm  # the first row has no returns
    with open(dst, "wb") as f:
        f.write(
            (
                "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
                f"SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {width}\nHEIGHT {rows}\n"
                f"VIEWPOINT {' '.join(num(v) for v in SCANNER_AT * 1000.0)} 1 0 0 0\nPOINTS {rows * width}\nDATA binary\n"
            ).encode()
        )
        f.write(grid.astype("<f4").tobytes())


def write_pts(p_mm, dst):
    rng = np.random.default_rng(0)
    with open(dst, "w") as f:
        f.write(f"{len(p_mm)}\n")
        for p in p_mm:
            f.write(f"{num(p[0])} {num(p[1])} {num(p[2])} {int(rng.integers(-2048, 2047))} 128 128 128\n")


def write_ptx(p_mm, dst):
    """Points in the scanner's frame (the pose above, mm), a matrix to the file's frame, every
    seventh cell an empty return."""
    r, t = pose()
    t = t * 1000.0
    local = (p_mm - t) @ r
    cells = []
    it = iter(local)
    for k in range(len(local) + len(local) // 6 + 1):
        if k % 7 == 3:
            cells.append(None)
        else:
            p = next(it, None)
            if p is None:
                break
            cells.append(p)
    cols = 50
    rows = -(-len(cells) // cols)
    cells += [None] * (rows * cols - len(cells))
    m = np.eye(4)
    m[:3, :3] = r.T  # row vectors: [x y z 1] · M
    m[3, :3] = t
    with open(dst, "w") as f:
        f.write(f"{cols}\n{rows}\n{num(t[0])} {num(t[1])} {num(t[2])}\n")
        for axis in r.T:
            f.write(" ".join(num(v) for v in axis) + "\n")
        for row in m:
            f.write(" ".join(num(v) for v in row) + "\n")
        for p in cells:
            f.write("0 0 0 0.5\n" if p is None else f"{num(p[0])} {num(p[1])} {num(p[2])} 0.25\n")


def main(args):
    global SCANNER_AT
    if args[:1] == ["--scanner-at"]:
        SCANNER_AT = np.array([float(v) for v in args[1].split(",")])
        args = args[2:]
    if len(args) % 3 != 0 or not args:
        sys.exit(__doc__)
    for fmt, src, dst in zip(args[0::3], args[1::3], args[2::3]):
        p = points_mm(src)
        m = p / 1000.0
        if fmt == "e57":
            write_e57(m, dst)
        elif fmt == "e57-pose":
            write_e57(m, dst, with_pose=True)
        elif fmt == "e57-two":
            write_e57(m, dst, scans=2)
        elif fmt in ("las", "laz"):
            write_las(m, dst)
        elif fmt == "pcd-ascii":
            write_pcd(p, dst, ascii=True)
        elif fmt == "pcd-binary":
            write_pcd(p, dst)
        elif fmt == "pcd-compressed":
            write_pcd(p, dst, compressed=True)
        elif fmt == "pcd-organised":
            write_pcd_organised(p, dst)
        elif fmt == "pts":
            write_pts(p, dst)
        elif fmt == "ptx":
            write_ptx(p, dst)
        else:
            sys.exit(f"unknown format {fmt!r}\n{__doc__}")


if __name__ == "__main__":
    main(sys.argv[1:])
