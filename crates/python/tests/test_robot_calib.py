"""robot_calib against the CLI: the same runs give the same files, arrays give what the session
of those arrays gives, and bad input is an exception naming the argument.

The CLI is `PIPELINE_BIN` (CI sets it to the binary it built), else target/debug/pipeline, else
`cargo run -p pipeline`. The tests on ../shared/data/real skip, saying so, where it is absent.
"""

from __future__ import annotations

import ast
import inspect
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import polars as pl
import pytest

import robot_calib
from robot_calib import _native

ROOT = Path(__file__).resolve().parents[3]
SAMPLE = ROOT / "data" / "raw" / "session1"
SHARED = ROOT.parent / "shared"
TALOS = SHARED / "data" / "real" / "figaroh-talos-mocap"
#: the files a run writes that must be the same, byte for byte
SAME_FILES = ("markers.parquet", "distances.parquet", "identification.json", "calibrated_robot.toml")


def cli(*args: str) -> subprocess.CompletedProcess:
    exe = os.environ.get("PIPELINE_BIN")
    if exe is None and (ROOT / "target" / "debug" / "pipeline").is_file():
        exe = str(ROOT / "target" / "debug" / "pipeline")
    cmd = [exe] if exe else ["cargo", "run", "-q", "--locked", "-p", "pipeline", "--"]
    return subprocess.run([*cmd, *args], cwd=ROOT, capture_output=True, text=True)


def cli_ok(*args: str) -> str:
    p = cli(*args)
    assert p.returncode == 0, f"pipeline {' '.join(args)}: {p.stderr}"
    return p.stdout


def assert_same_outputs(a: Path, b: Path, but: str = "") -> None:
    for name in (n for n in SAME_FILES if n != but):
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{name} differs between {a} and {b}"


@pytest.fixture(scope="module")
def sample_cli(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "session1"
    cli_ok("run", str(SAMPLE), "--out", str(out), "-q")
    return out


def test_run_on_the_sample_writes_what_the_cli_writes(sample_cli, tmp_path):
    r = robot_calib.run(SAMPLE, out=tmp_path / "py")
    assert_same_outputs(sample_cli, tmp_path / "py")
    cli_json = json.loads((sample_cli / "identification.json").read_text())
    assert r.accuracy == cli_json["accuracy"]
    assert r.improved and r.accuracy["calibrated_rms"] < r.accuracy["nominal_rms"]
    assert r.rank == cli_json["rank"]
    assert r.markers.equals(pl.read_parquet(sample_cli / "markers.parquet"))
    assert r.distances.equals(pl.read_parquet(sample_cli / "distances.parquet"))
    # the sample's three defects are flagged, with the CLI's reasons
    flagged = r.markers.filter(pl.col("status") != "ok")
    assert flagged.height == 3
    assert sorted(r.summary["flagged"]) == sorted(flagged["scan"].to_list())
    assert r.summary["scans_used"] == r.markers.height - 3
    assert r.calibrated_robot_toml == (sample_cli / "calibrated_robot.toml").read_text()


def test_a_second_run_does_no_work_and_load_reads_the_same(tmp_path):
    first = robot_calib.run(SAMPLE, out=tmp_path)
    assert first.summary["fitted"], "a fresh folder fits every scan"
    again = robot_calib.run(SAMPLE, out=tmp_path, jobs=1)
    assert again.summary["fitted"] == [] and again.summary["written"] == []
    loaded = robot_calib.load(tmp_path)
    assert loaded.identification == first.identification
    assert loaded.markers.equals(first.markers) and loaded.distances.equals(first.distances)
    assert loaded.summary == {}


def centres_session(cli_out: Path, session: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The sample's measured centres (the CLI's markers.parquet) and joints as a centres session
    written here by hand, and the same as arrays."""
    ok = pl.read_parquet(cli_out / "markers.parquet").filter(pl.col("status") == "ok")
    joints = pl.read_csv(SAMPLE / "joints.csv", schema_overrides={"scan": pl.String})
    rows = ok.select("scan", "x", "y", "z").join(joints, on="scan", how="inner", maintain_order="left")
    session.mkdir()
    shutil.copy(SAMPLE / "robot.toml", session / "robot.toml")
    (session / "session.toml").write_text(
        'robot = "robot.toml"\njoints = "joints.csv"\njoint_unit = "deg"\ncentres = "centres.csv"\n'
    )
    rows.select(["scan", *joints.columns[1:]]).write_csv(session / "joints.csv", float_precision=None)
    rows.select("scan", "x", "y", "z").write_csv(session / "centres.csv")
    return (
        rows.select(joints.columns[1:]).to_numpy(),
        rows.select("x", "y", "z").to_numpy(),
        rows["scan"].to_list(),
    )


def test_calibrate_from_arrays_equals_the_cli_on_their_session(sample_cli, tmp_path):
    joints, centres, scans = centres_session(sample_cli, tmp_path / "session")
    cli_ok("run", str(tmp_path / "session"), "--out", str(tmp_path / "cli"), "-q")
    r = robot_calib.calibrate(
        SAMPLE / "robot.toml", joints, centres, scans=scans, joint_unit="deg", out=tmp_path / "py"
    )
    assert_same_outputs(tmp_path / "cli", tmp_path / "py")
    assert r.accuracy["calibrated_rms"] < 0.1 * r.accuracy["nominal_rms"], r.accuracy
    # without out: the same, in memory, from a temporary folder that is gone after
    r2 = robot_calib.calibrate(SAMPLE / "robot.toml", joints, centres, scans=scans, joint_unit="deg")
    assert r2.out_dir is None
    assert r2.identification == r.identification and r2.distances.equals(r.distances)
    # radians and default ids: the same numbers, other names
    r3 = robot_calib.calibrate(SAMPLE / "robot.toml", np.radians(joints), centres)
    assert r3.markers["scan"].to_list()[:2] == ["0001", "0002"]
    assert r3.accuracy["calibrated_rms"] == pytest.approx(r.accuracy["calibrated_rms"], rel=1e-6)


def test_calibrate_equals_the_cli_on_a_simulated_instruments_session(tmp_path):
    """`pipeline simulate --centres` writes the session (its own writer, not ours)."""
    session = tmp_path / "sim"
    cli_ok("simulate", "--centres", "--scans", "40", "--seed", "7", "--out", str(session), "-q")
    cli_ok("run", str(session), "--out", str(tmp_path / "cli"), "-q")
    joints = pl.read_csv(session / "joints.csv", schema_overrides={"scan": pl.String})
    centres = pl.read_csv(session / "centres.csv", schema_overrides={"scan": pl.String})
    text = (session / "session.toml").read_text()
    repeatability = float(re.search(r"joint_repeatability_deg = ([0-9.e-]+)", text)[1])
    r = robot_calib.calibrate(
        session / "robot.toml",
        joints.drop("scan").to_numpy(),
        centres.select("x", "y", "z").to_numpy(),
        scans=joints["scan"].to_list(),
        joint_unit="deg",
        settings={"measurement": {"joint_repeatability_deg": repeatability}},
        out=tmp_path / "py",
    )
    assert_same_outputs(tmp_path / "cli", tmp_path / "py")
    assert r.improved


def test_calibrate_takes_session_settings(sample_cli, tmp_path):
    joints, centres, scans = centres_session(sample_cli, tmp_path / "session")
    r = robot_calib.calibrate(
        SAMPLE / "robot.toml",
        joints,
        centres,
        joint_unit="deg",
        settings={"identification": {"folds": 4}},
        session=tmp_path / "kept",
    )
    assert r.accuracy["folds"] == 4
    assert "folds = 4" in (tmp_path / "kept" / "session.toml").read_text()
    with pytest.raises(ValueError, match=r"^settings: .*raduis"):
        robot_calib.calibrate(SAMPLE / "robot.toml", joints, centres, settings={"marker": {"raduis": 1}})
    with pytest.raises(ValueError, match=r"^settings: `robot` is set by calibrate"):
        robot_calib.calibrate(SAMPLE / "robot.toml", joints, centres, settings={"robot": "x.toml"})


def test_calibrate_leaves_groups_out_together(sample_cli, tmp_path):
    """joints.csv's `group` column from `groups=`: every group in one fold."""
    joints, centres, scans = centres_session(sample_cli, tmp_path / "session")
    groups = [f"g{i // 4}" for i in range(len(joints))]
    groups[0] = None
    r = robot_calib.calibrate(
        SAMPLE / "robot.toml", joints, centres, scans=scans, joint_unit="deg", groups=groups,
        session=tmp_path / "kept",
    )
    header = (tmp_path / "kept" / "joints.csv").read_text().splitlines()[0]
    assert header.endswith(",group")
    assert r.identification["fold_groups"] == len(set(groups) - {None})
    folds = r.identification["folds"]
    by_group = {}
    for scan, g in zip(scans, groups):
        if g is not None and scan in folds:
            by_group.setdefault(g, set()).add(folds[scan])
    assert by_group and all(len(f) == 1 for f in by_group.values())
    assert r.identification["model_family"]["chosen"] in ("nominal", "offsets", "geometry")
    with pytest.raises(ValueError, match=r"^groups: 2 names for \d+ postures"):
        robot_calib.calibrate(SAMPLE / "robot.toml", joints, centres, groups=["a", "b"])


def test_bad_arguments_are_exceptions_naming_them(sample_cli, tmp_path):
    joints, centres, _ = centres_session(sample_cli, tmp_path / "session")
    robot = SAMPLE / "robot.toml"
    cases = [
        ((robot, joints[:, :4], centres), r"^joints: row 0 has 4 values; the robot has 5 joints"),
        ((robot, joints[0], centres), r"^joints: shape \(5,\), expected \(n, joints\)"),
        ((robot, joints, centres[:, :2]), r"^centres: shape \(\d+, 2\), expected \(n, 3\)"),
        ((robot, joints, centres[:-1]), r"^centres: \d+ rows for \d+ postures"),
        ((robot, joints, [["a", "b", "c"]] * len(joints)), r"^centres: not an array of numbers"),
        ((robot, np.empty((0, 5)), np.empty((0, 3))), r"^joints: no postures"),
    ]
    nan = centres.copy()
    nan[3, 1] = np.nan
    cases.append(((robot, joints, nan), r"^centres\[3, 1\] is nan"))
    inf = joints.copy()
    inf[2, 4] = np.inf
    cases.append(((robot, inf, centres), r"^joints\[2, 4\] is inf"))
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            robot_calib.calibrate(*args)
    with pytest.raises(ValueError, match=r"^scans: \[0\] and \[1\] are both \"a\""):
        robot_calib.calibrate(robot, joints, centres, scans=["a"] * len(joints))
    with pytest.raises(ValueError, match=r"^sigma: \[0\] is -1"):
        robot_calib.calibrate(robot, joints, centres, sigma=[-1.0] * len(joints))
    with pytest.raises(ValueError, match=r"^sigma: not numbers"):
        robot_calib.calibrate(robot, joints, centres, sigma=["x"] * len(joints))
    with pytest.raises(ValueError, match=r"^joint_unit: "):
        robot_calib.calibrate(robot, joints, centres, joint_unit="grad")
    with pytest.raises(ValueError, match=r"^jobs: 0 is not"):
        robot_calib.run(SAMPLE, out=tmp_path / "o", jobs=0)
    with pytest.raises(FileNotFoundError, match=r"^robot: .*missing.toml is not a file"):
        robot_calib.calibrate(tmp_path / "missing.toml", joints, centres)
    with pytest.raises(FileNotFoundError, match=r"^session: .*nowhere does not exist"):
        robot_calib.run(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match=r"^out_dir: "):
        robot_calib.load(tmp_path)
    # the interpreter is still here, and still works
    assert robot_calib.calibrate(robot, joints, centres, joint_unit="deg").improved


def test_a_run_that_fails_says_what_the_cli_says(tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(SAMPLE, broken, ignore=shutil.ignore_patterns("scans"))
    text = (broken / "session.toml").read_text().replace("radius = 12.7", "radius = -1")
    (broken / "session.toml").write_text(text)
    p = cli("run", str(broken), "--out", str(tmp_path / "cli"))
    assert p.returncode == 1 and p.stderr.startswith("error: "), p.stderr
    with pytest.raises(robot_calib.CalibrationError) as e:
        robot_calib.run(broken, out=tmp_path / "py")
    assert str(e.value) == p.stderr.strip().removeprefix("error: ")
    assert "marker.radius" in str(e.value)


def test_compare_gives_what_the_cli_gives(sample_cli, tmp_path):
    joints, centres, scans = centres_session(sample_cli, tmp_path / "session")
    a = robot_calib.calibrate(SAMPLE / "robot.toml", joints[::2], centres[::2], joint_unit="deg", out=tmp_path / "a")
    b = robot_calib.calibrate(SAMPLE / "robot.toml", joints[1::2], centres[1::2], joint_unit="deg", out=tmp_path / "b")
    c = robot_calib.compare(a.out_dir, b.out_dir)
    assert c == json.loads(cli_ok("compare", str(a.out_dir), str(b.out_dir), "--json"))
    assert set(c) >= {"changed", "p_value", "chi2", "dof", "joints", "covariance"}
    # a calibration against itself: nothing moved
    same = robot_calib.compare(a.out_dir, a.out_dir)
    assert not same["changed"] and same["chi2"] == 0.0 and same["p_value"] == 1.0
    with pytest.raises(ValueError, match=r"^alpha: 0.7 is not"):
        robot_calib.compare(a.out_dir, b.out_dir, alpha=0.7)
    with pytest.raises(robot_calib.CalibrationError, match=r"identification.json: cannot read"):
        robot_calib.compare(a.out_dir, tmp_path)


def test_the_gil_is_released_while_it_works(tmp_path):
    """Another Python thread runs while a calibration works (it would stop if the GIL were held)."""
    done: dict = {}

    def work():
        done["start"] = time.monotonic()
        robot_calib.run(SAMPLE, out=tmp_path, force=True, jobs=1)
        done["end"] = time.monotonic()

    t = threading.Thread(target=work)
    ticks = []
    t.start()
    while t.is_alive():
        ticks.append(time.monotonic())
        time.sleep(0.001)
    t.join()
    assert done["end"] - done["start"] > 0.05, "the run was too short to tell"
    inside = [x for x in ticks if done["start"] + 0.01 < x < done["end"] - 0.01]
    # with the GIL held through the run, this thread would not tick at all in between
    span = done["end"] - done["start"] - 0.02
    assert len(inside) > 0.25 * span / 0.0011, (len(inside), span)


def test_the_stubs_say_what_the_module_takes():
    stub = ast.parse((Path(_native.__file__).parent / "_native.pyi").read_text())
    stubbed = {f.name: f for f in stub.body if isinstance(f, ast.FunctionDef)}
    for name in ("run", "write_centres_session", "compare", "fleet_list", "fleet_run_entry", "fleet_finish"):
        runtime = inspect.signature(getattr(_native, name))
        args = stubbed[name].args
        names = [a.arg for a in args.args + args.kwonlyargs]
        assert names == list(runtime.parameters), name
        kwonly = [p for p, v in runtime.parameters.items() if v.kind is inspect.Parameter.KEYWORD_ONLY]
        assert [a.arg for a in args.kwonlyargs] == kwonly, name
    assert issubclass(robot_calib.CalibrationError, RuntimeError)
    assert (Path(robot_calib.__file__).parent / "py.typed").is_file()


@pytest.mark.skipif(not TALOS.is_dir(), reason=f"{TALOS} absent (a clone of the project alone; CI has it)")
def test_talos_motion_capture_from_arrays_equals_the_cli(tmp_path):
    session = tmp_path / "talos"
    urdf = TALOS / "talos_full_v2.urdf"
    cli_ok(
        "import-mocap", str(TALOS / "qualisys_2022-03-15-1354_left_static_postures.csv"),
        "--robot", str(urdf), "--base-link", "base_link", "--tip-link", "arm_left_7_link",
        "--marker=-60,2,-71.6", "--body", "endeffector", "--reference", "waist",
        "--id-column", "plateau", "--out", str(session),
    )  # fmt: skip
    cli_ok("run", str(session), "--out", str(tmp_path / "cli"), "-q")
    joints = pl.read_csv(session / "joints.csv", schema_overrides={"scan": pl.String})
    centres = pl.read_csv(session / "centres.csv", schema_overrides={"scan": pl.String})
    assert joints["scan"].to_list() == centres["scan"].to_list()
    r = robot_calib.calibrate(
        session / "talos_full_v2.urdf",
        joints.drop("scan").to_numpy(),
        centres.select("x", "y", "z").to_numpy(),
        scans=joints["scan"].to_list(),
        frame=centres["frame"][0],
        joint_unit=re.search(r'joint_unit = "(\w+)"', (session / "session.toml").read_text())[1],
        base_link="base_link",
        tip_link="arm_left_7_link",
        marker=[-60, 2, -71.6],
        out=tmp_path / "py",
    )
    # the same files, but for where each session's URDF is
    assert_same_outputs(tmp_path / "cli", tmp_path / "py", but=SAME_FILES[2])
    cli_json = json.loads((tmp_path / "cli" / "identification.json").read_text())
    assert cli_json.pop("urdf")["file"] == str(session / "talos_full_v2.urdf")
    kept = Path(r.identification.pop("urdf")["file"])
    assert kept == tmp_path / "py" / "session" / "talos_full_v2.urdf" and kept.is_file()
    assert r.identification == cli_json
    # the real arm: joint compliance under gravity is chosen, and beats the nominal by far
    assert r.identification["compliance"]["family"] == "geometry+compliance"
    assert r.accuracy["improved"] and r.accuracy["calibrated_rms"] < 0.2 * r.accuracy["nominal_rms"]


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
