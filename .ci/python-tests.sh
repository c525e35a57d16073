#!/usr/bin/env bash
# robot_calib (crates/python) as a user gets it: a fresh venv, `pip install ./crates/python`
# (maturin builds the wheel), then pytest against the CLI (crates/python/tests). Called by
# .ci/run after `cargo test --workspace`: the dev profile and the workspace's target folder let
# the wheel reuse what the tests built (a user's `pip install` builds in release; README).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! python3 -m venv --help >/dev/null 2>&1 || ! python3 -c "import ensurepip" 2>/dev/null; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get update
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y python3-venv
fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
python3 -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install -q --upgrade pip
start=$(date +%s)
MATURIN_PEP517_ARGS="--profile dev --locked" "$tmp/venv/bin/python" -m pip install -q "./crates/python[test]"
built=$(date +%s)
echo "robot_calib: wheel built and installed in $((built - start)) s"
PIPELINE_BIN="$(pwd)/target/debug/pipeline" "$tmp/venv/bin/python" -m pytest -q crates/python/tests
echo "robot_calib: pytest in $(($(date +%s) - built)) s"
