#!/usr/bin/env bash
# `pipeline run` on a simulated session of 100 scans × ~1M points (~1.2 GB of binary PLY):
# cold (empty output folder: every scan hashed, parsed, detected, fitted) and warm (nothing
# changed), with wall time and peak memory (GNU time). With OLD=path/to/an/older/pipeline, that
# build's cold runs alternate with this one's on the same files (the machine's drift is larger
# than most differences: compare within one run), and the two markers tables are compared.
# Usage: [OLD=…] bench/session_100x1m.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/pipeline-bench}
bin=target/release/pipeline
cargo build --release -p pipeline --quiet
session=$work/session100
if [ ! -f "$session/session.toml" ]; then
  # 360k cap points → ~72k stem, ~540k background, ~18k strays: ~1M points per scan
  "$bin" simulate --robot youbot --scans 100 --seed 7 --cap-points 360000 --out "$session" --truth "$work/truth100.json" -q
fi
du -sh "$session/scans"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load: $(cut -d' ' -f1-3 /proc/loadavg)"
for jobs in 2; do
  rm -rf "$work/out100"
  # drop the page cache when allowed, so that "cold" includes reading from disk
  sync; (echo 3 > /proc/sys/vm/drop_caches) 2>/dev/null && echo "page cache dropped" || echo "page cache kept"
  /usr/bin/time -f "cold (disk):  %e s wall, %U + %S s CPU, %M KiB peak RSS" "$bin" run "$session" --out "$work/out100" --jobs $jobs -q
  rm -rf "$work/out100"
  /usr/bin/time -f "cold (cached pages): %e s wall, %U + %S s CPU, %M KiB peak RSS" "$bin" run "$session" --out "$work/out100" --jobs $jobs -q
  for i in 1 2 3; do
    /usr/bin/time -f "warm:         %e s wall, %M KiB peak RSS" "$bin" run "$session" --out "$work/out100" --jobs $jobs -q
  done
done
if [ -n "${OLD:-}" ]; then
  for i in 1 2 3; do
    for b in "$OLD" "$bin"; do
      out=$work/out100-$([ "$b" = "$bin" ] && echo new || echo old)
      rm -rf "$out"
      /usr/bin/time -f "cold, $b: %e s wall, %U + %S s CPU, %M KiB peak RSS" "$b" run "$session" --out "$out" --jobs 2 -q
    done
  done
  cmp -s "$work/out100-old/markers.parquet" "$work/out100-new/markers.parquet" \
    && echo "markers.parquet: byte-identical" || echo "markers.parquet: differs (compare the columns)"
fi
"$bin" run "$session" --out "$work/out100" | tail -4
