#!/usr/bin/env bash
# Scaling of `coaxjax sweep --distributed` on one machine (docs/distributed.md):
# 1 process on 2 cores (2 CPU devices) against 2 processes pinned to 1 core each (1 device
# each, the coordination service on localhost), the same sweep, the compilation cache warmed by
# a first run of each configuration, then REPS timed repetitions alternating. Reports the
# in-run wall time (summary.json `wall_time_s` of process 0: compute and compilation, from the
# first chunk to the end-of-run barrier) and the command's total wall time, and checks that
# the two configurations' results.nc are identical.
#
# Usage, from the repository root after `make .venv/.installed`, on a quiet 2-core machine:
#   bash benchmarks/distributed_scaling.sh [OUT]      # default out/scaling
# Target: 2 processes reach >= 90 % of the single-process 2-core throughput
# (measured: 0.59 at REALISATIONS=2048, 0.82 at 8192, 0.91 at 32768; docs/distributed.md).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
OUT="${1:-out/scaling}"
REPS="${REPS:-2}"
REALISATIONS="${REALISATIONS:-8192}"
BIN="${BIN:-.venv/bin/coaxjax}"
PY="${PY:-.venv/bin/python}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
export JAX_COMPILATION_CACHE_DIR="$OUT/jax_cache"
cat > "$OUT/scaling.toml" <<TOML
# pd at two intensities, $REALISATIONS realisations of 10 s (+1 s burn-in), chunks of 512
[sweep]
name = "scaling"
controllers = ["pd"]
gust = "dryden"
intensities = [0.5, "light"]
realisations = $REALISATIONS
duration = 10.0
burn_in = 1.0
scenario = "paper"
seed = 0
chunk_size = 512
TOML

one() {  # 1 process x 2 cores
  "$BIN" sweep "$OUT/scaling.toml" --out "$OUT/one" --overwrite > /dev/null 2>&1
}
two() {  # 2 processes x 1 core, coordinator on localhost
  local port=$((20000 + RANDOM % 20000))
  taskset -c 1 "$BIN" sweep "$OUT/scaling.toml" --out "$OUT/two" --overwrite --distributed \
    --coordinator "127.0.0.1:$port" --num-processes 2 --process-id 1 > /dev/null 2>&1 &
  local p1=$!
  taskset -c 0 "$BIN" sweep "$OUT/scaling.toml" --out "$OUT/two" --overwrite --distributed \
    --coordinator "127.0.0.1:$port" --num-processes 2 --process-id 0 > /dev/null 2>&1
  wait "$p1"
}
timed() {  # timed CONFIG -> "in-run total" seconds
  local t0 t1
  t0=$(date +%s.%N)
  "$1"
  t1=$(date +%s.%N)
  "$PY" -c "import json,sys; s=json.load(open('$OUT/$1/summary.json')); \
print(f\"{s['wall_time_s']:.2f} {$t1-$t0:.2f} {s['realisation_steps_per_s']:.4g}\")"
}

one; two  # warm-up: fills the compilation cache
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)" | tee "$OUT/scaling.txt"
echo "configuration rep in_run_s total_s realisation_steps_per_s" | tee -a "$OUT/scaling.txt"
for r in $(seq "$REPS"); do
  echo "one $r $(timed one)" | tee -a "$OUT/scaling.txt"
  echo "two $r $(timed two)" | tee -a "$OUT/scaling.txt"
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$OUT/scaling.txt"
"$PY" - "$OUT" <<'PY' | tee -a "$OUT/scaling.txt"
import sys
import numpy as np
import xarray as xr

out = sys.argv[1]
a, b = (xr.open_dataset(f"{out}/{n}/results.nc") for n in ("one", "two"))
same = all(np.array_equal(a[v].values, b[v].values, equal_nan=True) for v in a.data_vars)
rows = [line.split() for line in open(f"{out}/scaling.txt") if line.startswith(("one ", "two "))]
best = {c: min(float(r[2]) for r in rows if r[0] == c) for c in ("one", "two")}
print(f"results.nc identical: {same}")
print(f"2 processes / 1 process throughput (best in-run): {best['one'] / best['two']:.3f}")
PY
