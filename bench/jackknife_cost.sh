#!/usr/bin/env bash
# What the jackknife covariance (`[identification] jackknife_groups`, for `pipeline compare`)
# costs a run: the sessions of bench/large_sessions.sh (UR-like arm, laser-tracker centres, 0.003°
# joint noise, 0.02 mm instrument noise) and the sample, each run with the default 30 groups and
# with none (`jackknife_groups = 0`), alternately, into an empty folder; GNU time.
# Usage: bench/jackknife_cost.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/pipeline-bench-jackknife}
bin=target/release/pipeline
cargo build --release -p pipeline --quiet
mkdir -p "$work"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), commit $(git rev-parse --short HEAD)"
timed() { # label, then the command
  local label=$1
  shift
  /usr/bin/time -f "$label: %e s wall, %U s user, %M KiB peak RSS" "$@" >/dev/null
}
# the same session with the jackknife off: a copy whose session.toml says so
without() {
  local s=$1 off=$1-nojk
  rm -rf "$off"
  cp -r "$s" "$off"
  if grep -q '^\[identification\]' "$off/session.toml"; then
    sed -i 's/^\[identification\]$/[identification]\njackknife_groups = 0/' "$off/session.toml"
  else
    printf '\n[identification]\njackknife_groups = 0\n' >>"$off/session.toml"
  fi
  echo "$off"
}
sample=$work/session1
rm -rf "$sample"
cp -r data/raw/session1 "$sample"
sessions=("$sample")
for n in 1500 12000; do
  s=$work/s$n
  if [ ! -f "$s/session.toml" ]; then
    "$bin" simulate --robot ur-like --centres --scans $n --seed 5 --joint-noise-deg 0.003 \
      --noise 0.02 --out "$s" -q
  fi
  sessions+=("$s")
done
for s in "${sessions[@]}"; do
  off=$(without "$s")
  runs=3
  [[ $s == *12000 ]] && runs=2
  for i in $(seq $runs); do
    rm -rf "$work/out"
    timed "$(basename "$s"), 30 groups, run $i" "$bin" run "$s" --out "$work/out" -q
    rm -rf "$work/out"
    timed "$(basename "$s"), none, run $i" "$bin" run "$off" --out "$work/out" -q
  done
done
