#!/usr/bin/env bash
# A Python with the reference writers of the scan formats (pye57 on libE57Format, laspy with
# lazrs, Open3D) and of ROS 2 bags (rosbags) for crates/pipeline/tests/scan_formats.rs and
# import_bag.rs, and the readers of the fleet tables (DuckDB, Polars) for fleet.rs. Called by
# .ci/run, which exports
# INTEROP_PYTHON; safe to run again (an existing venv whose imports work is kept).
set -euo pipefail
VENV="${INTEROP_VENV:-$HOME/.cache/robot-calib/interop-venv}"
PY="$VENV/bin/python"
if [ -x "$PY" ] && "$PY" -c "import pye57, laspy, lazrs, open3d, numpy, rosbags" 2>/dev/null; then
    # a venv made before the fleet tables: add their readers
    "$PY" -c "import duckdb, polars" 2>/dev/null || "$PY" -m pip install -q duckdb polars >&2
    "$PY" -c "import duckdb, polars" >&2
    echo "interop venv: $VENV" >&2
    echo "$PY"
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
# Open3D's wheel needs these shared libraries (Debian), venv needs ensurepip
missing=()
for pkg in libgomp1 libusb-1.0-0; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if ! python3 -m venv --help >/dev/null 2>&1 || ! python3 -c "import ensurepip" 2>/dev/null; then
    missing+=(python3-venv)
fi
if [ ${#missing[@]} -gt 0 ]; then
    $SUDO apt-get update >&2
    $SUDO apt-get install -y "${missing[@]}" >&2
fi
rm -rf "$VENV"
python3 -m venv "$VENV" >&2
"$PY" -m pip install -q --upgrade pip >&2
"$PY" -m pip install -q numpy pye57 laspy lazrs open3d-cpu rosbags duckdb polars >&2
"$PY" -c "import pye57, laspy, lazrs, open3d, numpy, rosbags, duckdb, polars" >&2
echo "$PY"
