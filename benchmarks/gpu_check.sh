#!/usr/bin/env bash
# GPU check of coaxjax: a fresh virtual environment with the CUDA build of JAX, the
# closed-loop and sweep tests on the GPU, and `coaxjax bench` at N = 1e5 and 1e6 for every
# controller. Figures go to $OUT (default benchmarks/gpu_results/<date>-<host>): gpu.txt
# (nvidia-smi), tests.txt, bench_1e5/summary.json, bench_1e6/summary.json and figures.md
# (the realisation-steps per second per controller, for docs/performance.md).
#
# Usage, from the repository root on a machine with an NVIDIA GPU and CUDA 12 drivers:
#   bash benchmarks/gpu_check.sh                # or: OUT=/some/dir bash benchmarks/gpu_check.sh
# Target: >= 1e9 realisation-steps/s at N = 1e6 on one H100-class GPU, every law.
# Needs network access to PyPI (pip install "jax[cuda12]"), or a local wheel index in PIP_*.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${VENV:-$ROOT/.venv-gpu}"
OUT="${OUT:-$ROOT/benchmarks/gpu_results/$(date +%Y%m%d-%H%M%S)-$(hostname -s)}"
DURATION="${DURATION:-0.25}"   # simulated seconds per timed run (250 control steps)
mkdir -p "$OUT"

command -v nvidia-smi > /dev/null || { echo "gpu_check: no nvidia-smi: no NVIDIA GPU here" >&2; exit 2; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"

# 1. a fresh venv: coaxjax with its test and bench extras, then the CUDA build of JAX
if [ ! -x "$VENV/bin/python" ]; then python3 -m venv "$VENV"; fi
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e '.[test,bench]'
JAX_VERSION="$("$VENV/bin/python" -c 'import jax; print(jax.__version__)')"
"$VENV/bin/python" -m pip install -q "jax[cuda12]==$JAX_VERSION"
"$VENV/bin/python" - <<'PY' | tee -a "$OUT/gpu.txt"
import jax
print("jax", jax.__version__, "backend", jax.default_backend(), "devices", jax.devices())
assert jax.default_backend() == "gpu", "the CUDA build of JAX did not find the GPU"
PY

# 2. the closed-loop and sweep tests on the GPU (tests/conftest.py defaults to the CPU)
export JAX_PLATFORMS=cuda
export JAX_COMPILATION_CACHE_DIR="$OUT/jax_cache"
set +e
"$VENV/bin/python" -m pytest -q tests/test_closed_loop.py tests/test_sweep.py 2>&1 | tee "$OUT/tests.txt"
TESTS_RC=${PIPESTATUS[0]}
set -e

# 3. throughput at N = 1e5 and 1e6, every controller, JAX path only (the CPU baselines are
#    measured on the CPU machines, docs/performance.md)
for N in 100000 1000000; do
  tag="bench_$( [ "$N" = 100000 ] && echo 1e5 || echo 1e6 )"
  "$VENV/bin/coaxjax" bench --realisations "$N" --duration "$DURATION" --no-baselines \
    --out "$OUT/$tag" > "$OUT/$tag.txt" 2>&1 || echo "bench N=$N failed (see $OUT/$tag.txt)"
done

# 4. the figures, one table
"$VENV/bin/python" - "$OUT" "$TESTS_RC" <<'PY'
import json, sys
from pathlib import Path
out, tests_rc = Path(sys.argv[1]), int(sys.argv[2])
gpu = (out / "gpu.txt").read_text().splitlines()[1] if (out / "gpu.txt").exists() else "?"
lines = [f"# coaxjax GPU check: {gpu}", "", f"tests (closed loop, sweep): exit {tests_rc}", "",
         "| controller | N | realisation-steps/s | compile cold [s] | >= 1e9 |", "|---|---|---|---|---|"]
for tag in ("bench_1e5", "bench_1e6"):
    path = out / tag / "summary.json"
    if not path.exists():
        lines.append(f"| (bench {tag} failed) | | | | |")
        continue
    s = json.loads(path.read_text())
    for c, h in s.get("controllers", {}).items():
        rate = h.get("jax_steps_per_s")
        lines.append(f"| {c} | {h.get('n')} | {rate:.3g} | {h.get('compile_cold_s', float('nan')):.1f} "
                     f"| {'yes' if rate and rate >= 1e9 else 'no'} |")
(out / "figures.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
PY
echo "gpu_check: figures in $OUT/figures.md"
exit "$TESTS_RC"
