"""A fleet of sessions on an existing engine: ``pipeline fleet`` as three steps, the middle one on
Dask's workers.

``pipeline fleet ROOT --out DIR`` lists the sessions under ROOT, runs each (through its own
cache) and writes the tables. Here the listing and the tables are made where you call
:func:`run`, and each session runs as a task on a ``dask.distributed`` cluster: a ``LocalCluster``
on one machine, or a real cluster whose workers see ROOT and DIR at the same paths (a shared
file system) and have ``robot_calib`` installed. The tables are byte for byte those of
``pipeline fleet`` (the same library writes them)::

    from dask.distributed import Client, LocalCluster
    import robot_calib.fleet

    with LocalCluster(n_workers=2, threads_per_worker=1) as cluster, Client(cluster) as client:
        done = robot_calib.fleet.run("plant/", "fleet/", client=client)

    # on a cluster: Client("tcp://scheduler:8786"), with plant/ and fleet/ on a shared mount
"""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Optional

from . import _native

__all__ = ["run", "run_session"]


def run_session(listing: str, index: int, force: bool = False) -> str:
    """One task: entry ``index`` of ``listing`` (``_native.fleet_list``'s JSON) run through its
    cache and its partition of ``parameters/`` written; returns its sessions.parquet row as
    JSON. A session that fails is a row with its status, not an exception."""
    return _native.fleet_run_entry(listing, int(index), bool(force))


def run(
    root: "os.PathLike[str] | str",
    out: "os.PathLike[str] | str",
    *,
    client: Any = None,
    force: bool = False,
    on_row: Optional[Callable[[dict], None]] = None,
) -> dict:
    """Every session under ``root`` run as a task of ``client`` (a ``dask.distributed.Client``;
    ``None`` runs them here, one after the other), then ``out``'s sessions.parquet,
    changes.parquet and fleet.html written. Returns what ``pipeline fleet`` reports: ``rows``
    (one dict a session, with ``status``), ``changes``, ``written`` and ``removed``.
    ``on_row`` hears each row as its task ends."""
    # absolute: a worker on another machine has another working folder
    root_s, out_s = os.path.abspath(os.fspath(root)), os.path.abspath(os.fspath(out))
    if not os.path.isdir(root_s):
        raise FileNotFoundError(f"root: {root_s} is not a folder")
    listing = _native.fleet_list(root_s, out_s)
    n = len(json.loads(listing)["entries"])
    rows: list = [None] * n
    if client is None:
        for i in range(n):
            rows[i] = run_session(listing, i, force)
            if on_row is not None:
                on_row(json.loads(rows[i]))
    else:
        from dask.distributed import as_completed

        futures = [
            client.submit(run_session, listing, i, force, pure=False) for i in range(n)
        ]
        index = {f.key: i for i, f in enumerate(futures)}
        for future in as_completed(futures):
            row = future.result()
            rows[index[future.key]] = row
            if on_row is not None:
                on_row(json.loads(row))
    return json.loads(_native.fleet_finish(listing, rows))
