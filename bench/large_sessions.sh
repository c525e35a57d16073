#!/usr/bin/env bash
# Sessions of thousands of poses (issue 24): simulated laser-tracker sessions of a UR-like arm
# (0.003° joint noise, 0.02 mm instrument noise, one frame), the whole `pipeline run` with the
# default pairing and with positions, wall time and peak RSS (GNU time), each three times.
# With OLD=path/to/an/older/pipeline, that build runs the same 1 500-pose session with the pairs
# the new default forms (written as pairs.csv, which every build reads) and with `pairs = "all"`,
# its default, side by side. Usage: [OLD=…] bench/large_sessions.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/pipeline-bench-large}
bin=target/release/pipeline
cargo build --release -p pipeline --quiet
mkdir -p "$work"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), commit $(git rev-parse --short HEAD)"
timed() { # label, then the command
  local label=$1
  shift
  /usr/bin/time -f "$label: %e s wall, %M KiB peak RSS" "$@" >/dev/null
}
for n in 1500 12000; do
  for mode in distances positions; do
    s=$work/s$n-$mode
    if [ ! -f "$s/session.toml" ]; then
      "$bin" simulate --robot ur-like --centres --scans $n --seed 5 --joint-noise-deg 0.003 \
        --noise 0.02 --observations $mode --out "$s" --truth "$work/truth$n.json" -q
    fi
    for i in 1 2 3; do
      rm -rf "$work/out"
      timed "$n poses, $mode, run $i" "$bin" run "$s" --out "$work/out" -q
    done
  done
done
if [ -n "${OLD:-}" ]; then
  s=$work/s1500-distances
  old=$work/old1500
  rm -rf "$old" "$work/out"
  cp -r "$s" "$old"
  "$bin" run "$s" --out "$work/out" -q
  # the new default's pairs as a pairs.csv (read from distances.parquet by polars)
  python3 -c "import polars" 2>/dev/null || python3 -m pip install --quiet polars
  python3 -c "import sys, polars as pl; pl.read_parquet(sys.argv[1]).select(['scan_a', 'scan_b']).write_csv(sys.argv[2])" \
    "$work/out/distances.parquet" "$old/pairs.csv"
  sed -i 's/^\[measurement\]$/[measurement]\npairs = "pairs.csv"/' "$old/session.toml"
  for i in 1 2 3; do
    rm -rf "$work/out-old" "$work/out-new"
    timed "old build, the new default's pairs (pairs.csv)" "$OLD" run "$old" --out "$work/out-old" -q
    timed "new build, the same pairs.csv" "$bin" run "$old" --out "$work/out-new" -q
  done
  rm -rf "$work/out-old"
  timed "old build, its default (all pairs)" "$OLD" run "$s" --out "$work/out-old" -q
fi
