"""robot_calib.fleet: the fleet job on Dask (a LocalCluster of two worker processes) writes the
same tables, byte for byte, as `pipeline fleet`; DuckDB reads them as one table."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

import robot_calib.fleet

from test_robot_calib import cli_ok


def session(dir: Path, robot: str, seed: int, robot_id: str, date: str) -> None:
    cli_ok("simulate", "--centres", "--robot", robot, "--scans", "30", "--seed", str(seed),
           "--out", str(dir), "--truth", str(dir.parent / f".{dir.name}-truth.json"), "-q")
    toml = dir / "session.toml"
    toml.write_text(f'robot_id = "{robot_id}"\ndate = {date}\n' + toml.read_text())


@pytest.fixture(scope="module")
def plant(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("plant")
    session(root / "cell1" / "a", "youbot", 1, "cell1", "2026-02-01")
    session(root / "cell1" / "b", "youbot", 2, "cell1", "2026-05-01")
    session(root / "cell2" / "a", "ur-like", 3, "cell2", "2026-02-03")
    session(root / "cell2" / "b", "ur-like", 4, "cell2", "2026-05-03")
    # bad entries: a session dated in the future, a link to nothing
    session(root / "cell2" / "c", "ur-like", 5, "cell2", "2099-01-01")
    os.symlink(root / "gone", root / "link")
    return root


def tables(out: Path) -> dict:
    names = ["sessions.parquet", "changes.parquet", "fleet.html"]
    names += sorted(str(p.relative_to(out)) for p in (out / "parameters").rglob("*.parquet"))
    return {n: (out / n).read_bytes() for n in names}


def test_the_dask_job_writes_the_tables_pipeline_fleet_writes(plant, tmp_path):
    from dask.distributed import Client, LocalCluster

    cli_ok("fleet", str(plant), "--out", str(tmp_path / "cli"), "-q")
    heard = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        done = robot_calib.fleet.run(plant, tmp_path / "dask", client=client, on_row=heard.append)
        # the sessions ran on the workers, not here
        assert len(client.scheduler_info()["workers"]) == 2
    cli, dask = tables(tmp_path / "cli"), tables(tmp_path / "dask")
    assert list(cli) == list(dask)
    assert len([n for n in cli if n.startswith("parameters/")]) == 4
    for name in cli:
        assert cli[name] == dask[name], f"{name} differs between pipeline fleet and the Dask job"
    status = {r["session"]: r["status"] for r in done["rows"]}
    assert status == {"cell1/a": "ok", "cell1/b": "ok", "cell2/a": "ok", "cell2/b": "ok",
                      "cell2/c": "invalid", "link": "unreadable"}
    assert sorted(r["session"] for r in heard) == sorted(status)
    assert len(done["changes"]) == 2
    # without a client: the same, here
    robot_calib.fleet.run(plant, tmp_path / "here")
    assert tables(tmp_path / "here") == cli


def test_duckdb_reads_the_fleet_as_one_table(plant, tmp_path):
    import duckdb

    out = tmp_path / "fleet"
    robot_calib.fleet.run(plant, out)
    # the query of docs/session-format.md
    rows = duckdb.sql(f"""
        SELECT p.robot_id, p.date, p.name, p.value, p.std, s.calibrated_rms
        FROM read_parquet('{out}/parameters/**/*.parquet', hive_partitioning = true) p
        JOIN read_parquet('{out}/sessions.parquet') s USING (session)
        WHERE p.kind = 'combination' AND p.name = 'c1'
        ORDER BY p.robot_id, p.date
    """).fetchall()
    assert [(r[0], str(r[1])) for r in rows] == [
        ("cell1", "2026-02-01"), ("cell1", "2026-05-01"), ("cell2", "2026-02-03"), ("cell2", "2026-05-03")]
    assert all(r[4] > 0 and r[5] > 0 for r in rows)


def test_a_root_that_is_not_a_folder_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="root"):
        robot_calib.fleet.run(tmp_path / "none", tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(robot_calib.CalibrationError, match="no session under it"):
        robot_calib.fleet.run(tmp_path / "empty", tmp_path / "out")
