"""Writes a session (joints.csv in deg, PLY scans in mm, revolute joints) as the ROS 2 bag a lab
would record, with the rosbags package: sensor_msgs/msg/JointState on /joint_states at 50 Hz
(joints in another order than robot.toml's, plus a gripper joint the robot does not have) and
sensor_msgs/msg/PointCloud2 on /points, the arm moving 1 s between poses and standing 1.5 s at
each, a cloud 1 s into each stop, and one more cloud half-way through the move to the fourth
pose (it must not become a scan). Used by crates/pipeline/tests/import_bag.rs.

    write_bag.py SESSION BAG [--storage mcap|sqlite3] [--float32]

The clouds are organised (2 rows, NaN where the row is short, a 4-byte pad at each row's end),
x y z FLOAT64 in metres (FLOAT32 with --float32) and an intensity.
"""
import argparse
import csv
import math
from pathlib import Path

import numpy as np
import open3d as o3d
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
JointState = TS.types["sensor_msgs/msg/JointState"]
PointCloud2 = TS.types["sensor_msgs/msg/PointCloud2"]
PointField = TS.types["sensor_msgs/msg/PointField"]
Header = TS.types["std_msgs/msg/Header"]
Time = TS.types["builtin_interfaces/msg/Time"]


def header(t):
    sec = int(t)
    return Header(stamp=Time(sec=sec, nanosec=int(round((t - sec) * 1e9))), frame_id="scanner")


def joint_msg(t, names, q):
    order = list(range(len(names)))[::-1]  # not robot.toml's order
    return JointState(
        header=header(t),
        name=[names[k] for k in order] + ["gripper_finger"],
        position=np.array([q[k] for k in order] + [0.01], dtype=np.float64),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )


def cloud_msg(t, p_m, float32):
    n = len(p_m)
    width = -(-n // 2)
    grid = np.full((2 * width, 3), np.nan)
    grid[:n] = p_m
    if float32:
        dt, size, cdt = 7, 4, np.float32
    else:
        dt, size, cdt = 8, 8, np.float64
    point_step = 3 * size + 4
    row_step = width * point_step + 4
    data = np.zeros(2 * row_step, dtype=np.uint8)
    rec = np.zeros(2 * width, dtype=[("x", cdt), ("y", cdt), ("z", cdt), ("i", np.float32)])
    rec["x"], rec["y"], rec["z"], rec["i"] = grid[:, 0], grid[:, 1], grid[:, 2], 0.5
    raw = rec.tobytes()
    for row in range(2):
        data[row * row_step : row * row_step + width * point_step] = np.frombuffer(
            raw[row * width * point_step : (row + 1) * width * point_step], dtype=np.uint8
        )
    fields = [
        PointField(name=a, offset=k * size, datatype=dt, count=1) for k, a in enumerate("xyz")
    ] + [PointField(name="intensity", offset=3 * size, datatype=7, count=1)]
    return PointCloud2(
        header=header(t), height=2, width=width, fields=fields, is_bigendian=False,
        point_step=point_step, row_step=row_step, data=data, is_dense=False,
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("session", type=Path)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    ap.add_argument("--float32", action="store_true")
    args = ap.parse_args()
    with open(args.session / "joints.csv") as f:
        rows = list(csv.reader(f))
    names = rows[0][1:]
    poses = [(r[0], [math.radians(float(v)) for v in r[1:]]) for r in rows[1:]]
    plugin = StoragePlugin.MCAP if args.storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(args.bag, version=8, storage_plugin=plugin) as w:
        cj = w.add_connection("/joint_states", JointState.__msgtype__, typestore=TS)
        cc = w.add_connection("/points", PointCloud2.__msgtype__, typestore=TS)
        t, q = 1.0, poses[0][1]
        for i, (scan, target) in enumerate(poses):
            points = np.asarray(o3d.io.read_point_cloud(str(args.session / "scans" / f"{scan}.ply")).points) / 1000.0
            for k in range(50):  # the move, 1 s
                s = (k + 1) / 50
                qk = [a + s * (b - a) for a, b in zip(q, target)]
                w.write(cj, int(t * 1e9), TS.serialize_cdr(joint_msg(t, names, qk), JointState.__msgtype__))
                if i == 3 and k == 25:
                    w.write(cc, int(t * 1e9), TS.serialize_cdr(cloud_msg(t, points, args.float32), PointCloud2.__msgtype__))
                t += 0.02
            q = target
            for k in range(75):  # the stop, 1.5 s; the cloud 1 s into it
                w.write(cj, int(t * 1e9), TS.serialize_cdr(joint_msg(t, names, q), JointState.__msgtype__))
                if k == 50:
                    w.write(cc, int(t * 1e9) + 1, TS.serialize_cdr(cloud_msg(t, points, args.float32), PointCloud2.__msgtype__))
                t += 0.02


if __name__ == "__main__":
    main()
