"""Robot kinematic calibration from 3D-scanner point clouds, from Python.

The same library as the ``pipeline`` CLI (``crates/pipeline``), not a re-implementation:

>>> import robot_calib
>>> r = robot_calib.run("data/raw/session1", out="/tmp/s1")   # the same run as `pipeline run`
>>> r.accuracy["calibrated_rms"]   # identification.json's accuracy, as a dict
>>> r.markers, r.distances         # polars DataFrames of the two tables

``calibrate(robot, joints, centres)`` calibrates from arrays (marker centres measured by a laser
tracker, motion capture, …) without a session folder; ``load(out_dir)`` reads a run's outputs
back. Errors are exceptions: ``ValueError`` for an argument that cannot be used (naming it),
``FileNotFoundError`` for a missing folder or file, ``CalibrationError`` for what the CLI would
print after ``error:``. The GIL is released while the pipeline works.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
import polars as pl

from . import _native
from ._native import CalibrationError

__all__ = ["Calibration", "CalibrationError", "calibrate", "compare", "load", "run"]

PathLike = Union[str, "os.PathLike[str]"]

#: the output files of a run (SESSION_FORMAT.md, "Output")
_TABLES = ("markers.parquet", "distances.parquet")


@dataclass
class Calibration:
    """A run's outputs, read back from its folder (or kept in memory when it was temporary)."""

    #: the output folder; ``None`` when ``calibrate`` ran in a temporary one (now removed)
    out_dir: Optional[Path]
    #: identification.json, whole
    identification: dict
    #: markers.parquet: one row per scan, its status and centre
    markers: pl.DataFrame
    #: distances.parquet: one row per pair of scans used
    distances: pl.DataFrame
    #: calibrated_robot.toml's text (the nominal robot when nothing beat it)
    calibrated_robot_toml: str
    #: what the run did (counts, flagged scans and why, stage timings); empty from ``load``
    summary: dict = field(default_factory=dict)

    @property
    def accuracy(self) -> dict:
        """identification.json's ``accuracy``: ``nominal_rms``, ``calibrated_rms``,
        ``predicted_rms`` (mm, cross-validated), ``folds``, ``improved``."""
        return self.identification.get("accuracy") or {}

    @property
    def rank(self) -> int:
        """The numerical rank of the identification Jacobian."""
        return int(self.identification["rank"])

    @property
    def improved(self) -> bool:
        """Whether the calibrated model beats the nominal one on left-out scans."""
        return bool(self.accuracy.get("improved", False))


def _folder(argument: str, path: PathLike) -> Path:
    p = Path(os.fspath(path))
    if not p.is_dir():
        what = "is not a folder" if p.exists() else "does not exist"
        raise FileNotFoundError(f"{argument}: {p} {what}")
    return p


def load(out_dir: PathLike) -> Calibration:
    """Reads a run's output folder (``pipeline run``'s ``--out``): its tables, identification.json
    and calibrated robot."""
    out = _folder("out_dir", out_dir)
    missing = [
        f for f in (*_TABLES, "identification.json", "calibrated_robot.toml") if not (out / f).is_file()
    ]
    if missing:
        raise FileNotFoundError(f"out_dir: {out} has no {', '.join(missing)} (is it a run's output folder?)")
    return Calibration(
        out_dir=out,
        identification=json.loads((out / "identification.json").read_text(encoding="utf-8")),
        # read whole into memory: the folder may be a temporary one, removed next
        markers=pl.read_parquet(io.BytesIO((out / "markers.parquet").read_bytes())),
        distances=pl.read_parquet(io.BytesIO((out / "distances.parquet").read_bytes())),
        calibrated_robot_toml=(out / "calibrated_robot.toml").read_text(encoding="utf-8"),
    )


def _jobs(jobs: Optional[int]) -> Optional[int]:
    if jobs is None:
        return None
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise ValueError(f"jobs: {jobs!r} is not a number of workers (an int ≥ 1)")
    return int(jobs)


def run(
    session: PathLike,
    out: Optional[PathLike] = None,
    *,
    jobs: Optional[int] = None,
    force: bool = False,
) -> Calibration:
    """``pipeline run SESSION [--out OUT]``: markers, distances, identification and report, cached
    as the CLI caches them (a second run with nothing changed does no work). ``out`` defaults to
    the CLI's (``data/raw/NAME`` → ``data/derived/NAME``)."""
    session_dir = _folder("session", session)
    summary = json.loads(
        _native.run(
            str(session_dir),
            None if out is None else os.fspath(out),
            _jobs(jobs),
            bool(force),
        )
    )
    result = load(summary["out_dir"])
    result.summary = summary
    return result


def _matrix(argument: str, values: Any, cols: Optional[int]) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{argument}: not an array of numbers ({e})") from None
    if a.ndim != 2 or (cols is not None and a.shape[1] != cols):
        want = f"(n, {cols})" if cols is not None else "(n, joints)"
        raise ValueError(f"{argument}: shape {a.shape}, expected {want}")
    bad = np.argwhere(~np.isfinite(a))
    if bad.size:
        i, j = (int(v) for v in bad[0])
        raise ValueError(f"{argument}[{i}, {j}] is {a[i, j]}: every value must be finite ({len(bad)} are not)")
    return np.ascontiguousarray(a, dtype="<f8")


def _names(values: Union[None, str, Sequence[Any]]) -> Optional[list]:
    if values is None:
        return None
    if isinstance(values, str):
        return [values]
    return [str(v) for v in values]


def calibrate(
    robot: PathLike,
    joints: Any,
    centres: Any,
    *,
    scans: Optional[Sequence[Any]] = None,
    frame: Union[None, str, Sequence[str]] = None,
    joint_unit: str = "rad",
    sigma: Any = None,
    groups: Optional[Sequence[Any]] = None,
    settings: Optional[Mapping[str, Any]] = None,
    base_link: Optional[str] = None,
    tip_link: Optional[str] = None,
    marker: Optional[Sequence[float]] = None,
    session: Optional[PathLike] = None,
    out: Optional[PathLike] = None,
    jobs: Optional[int] = None,
    force: bool = False,
) -> Calibration:
    """Calibrates from arrays, without a session folder: ``joints`` (n × joints, the robot's
    order; revolute joints in ``joint_unit``, prismatic ones in mm) and ``centres`` (n × 3, mm, the
    marker centre of each posture measured in one fixed frame, or in ``frame[i]``). The same
    identification as ``pipeline run`` on a centres session of those tables (SESSION_FORMAT.md,
    "Measured centres"), and the same accuracy.

    ``robot``: a robot.toml, or a URDF with ``base_link``, ``tip_link`` and ``marker`` (mm in the
    tip link). ``scans``: each posture's id (default ``0001``, ``0002``, …). ``sigma``: each centre's
    σ per coordinate (mm). ``groups``: each posture's group (joints.csv's ``group`` column: the
    postures of a group, a sweep or a fixture placement, are left out of the cross-validation
    together; ``None`` or ``""``: none). ``settings``: other session.toml tables, e.g.
    ``{"identification": {"folds": 10}, "gravity": {"compliance": "off"}}``. ``out``: the output folder
    (else a temporary one, removed once its tables are read); the session folder the arrays make is
    kept in ``out/session`` (identification.json names its robot file), or in ``session`` (an
    existing one is replaced only with ``force``)."""
    robot_path = Path(os.fspath(robot))
    if not robot_path.is_file():
        raise FileNotFoundError(f"robot: {robot_path} is not a file")
    j = _matrix("joints", joints, None)
    c = _matrix("centres", centres, 3)
    if c.shape[0] != j.shape[0]:
        raise ValueError(f"centres: {c.shape[0]} rows for {j.shape[0]} postures (one centre per row of joints)")
    s = None
    if sigma is not None:
        try:
            s = np.asarray(sigma, dtype=np.float64).ravel()
        except (TypeError, ValueError) as e:
            raise ValueError(f"sigma: not numbers ({e})") from None
        if s.shape[0] != j.shape[0]:
            raise ValueError(f"sigma: {s.shape[0]} values for {j.shape[0]} postures")
        s = [float(v) for v in s]
    try:
        settings_json = json.dumps(dict(settings or {}), allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"settings: {e} (session.toml's tables as a dict of str, numbers, bools and lists)") from None
    with tempfile.TemporaryDirectory(prefix="robot_calib-") as tmp:
        # the session is kept in the output folder (identification.json names its robot file,
        # which `pipeline export` reads) unless it goes elsewhere or the output is temporary too
        if session is not None:
            session_dir, replace = Path(os.fspath(session)), bool(force)
        elif out is not None:
            session_dir, replace = Path(os.fspath(out)) / "session", True
        else:
            session_dir, replace = Path(tmp) / "session", False
        _native.write_centres_session(
            str(session_dir),
            str(robot_path),
            j.tobytes(),
            j.shape,
            c.tobytes(),
            scans=_names(scans),
            frames=_names(frame),
            joint_unit=joint_unit,
            sigma=s,
            groups=None if groups is None else ["" if g is None else str(g) for g in groups],
            settings=settings_json,
            base_link=base_link,
            tip_link=tip_link,
            marker=None if marker is None else [float(v) for v in marker],
            force=replace,
        )
        out_dir = Path(os.fspath(out)) if out is not None else Path(tmp) / "out"
        result = run(session_dir, out_dir, jobs=jobs, force=force)
        if out is None:
            result.out_dir = None
        return result


def compare(out_a: PathLike, out_b: PathLike, *, alpha: float = 0.05, marker: bool = False) -> dict:
    """``pipeline compare OUT_A OUT_B --json``: has the robot changed between two calibrations?
    The dict has ``changed``, ``p_value``, ``sigma``, ``chi2``, ``dof``, each joint's share
    (``joints``, largest first) and the combination that moved most (docs/session-format.md)."""
    a, b = _folder("out_a", out_a), _folder("out_b", out_b)
    if not (isinstance(alpha, (int, float)) and 0.0 < float(alpha) < 0.5):
        raise ValueError(f"alpha: {alpha!r} is not a false-alarm rate in (0, 0.5)")
    return json.loads(_native.compare(str(a), str(b), float(alpha), bool(marker)))
