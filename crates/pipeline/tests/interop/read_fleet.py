"""Reads a `pipeline fleet` output folder with the readers the docs name (DuckDB, Polars) and
checks that they see its Hive-layout parameters table as one table, with the partition columns
typed (robot_id text, date a DATE), and that it joins sessions.parquet. Used by
crates/pipeline/tests/fleet.rs; exits non-zero with a message on any mismatch.

    read_fleet.py DIR
"""
import sys
from pathlib import Path

import duckdb
import polars as pl

out = Path(sys.argv[1])
params = str(out / "parameters" / "**" / "*.parquet")
sessions = str(out / "sessions.parquet")


def check(cond, what):
    if not cond:
        sys.exit(f"read_fleet.py: {what}")


con = duckdb.connect()
types = {
    r[0]: r[1]
    for r in con.execute(
        f"DESCRIBE SELECT * FROM read_parquet('{params}', hive_partitioning = true)"
    ).fetchall()
}
check(types.get("robot_id") == "VARCHAR", f"robot_id is {types.get('robot_id')}")
check(types.get("date") == "DATE", f"date is {types.get('date')}")
check(types.get("std") == "DOUBLE", f"std is {types.get('std')}")

# the query of docs/session-format.md: each robot's combinations per session, with σ
per_partition = con.execute(
    f"""
    SELECT robot_id, date, count(DISTINCT session) AS sessions, count(*) AS rows
    FROM read_parquet('{params}', hive_partitioning = true)
    WHERE kind = 'combination'
    GROUP BY ALL ORDER BY robot_id, date
    """
).fetchall()
n_sessions = con.execute(
    f"SELECT count(*) FROM read_parquet('{sessions}') WHERE status IN ('ok', 'duplicate')"
).fetchone()[0]
check(sum(r[2] for r in per_partition) == n_sessions,
      f"{per_partition} against {n_sessions} calibrated sessions")

# every parameters row belongs to a session row with the same robot and day
mismatched = con.execute(
    f"""
    SELECT count(*) FROM read_parquet('{params}', hive_partitioning = true) p
    LEFT JOIN read_parquet('{sessions}') s USING (session)
    WHERE s.robot_id IS DISTINCT FROM p.robot_id OR s.date IS DISTINCT FROM p.date
    """
).fetchone()[0]
check(mismatched == 0, f"{mismatched} parameters rows do not join sessions.parquet")

# Polars: the same table from the folder, the same rows
pl_params = pl.read_parquet(out / "parameters", hive_partitioning=True)
check(pl_params.schema["date"] == pl.Date, f"Polars reads date as {pl_params.schema['date']}")
total = con.execute(
    f"SELECT count(*) FROM read_parquet('{params}', hive_partitioning = true)"
).fetchone()[0]
check(pl_params.height == total, f"Polars {pl_params.height} rows, DuckDB {total}")
print(f"read_fleet.py: {total} rows in {len(per_partition)} partitions, {n_sessions} sessions")
