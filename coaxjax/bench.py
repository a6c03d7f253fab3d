"""`coaxjax bench`: throughput of the JAX closed loop against the NumPy and Numba references.

For every controller and every requested number of realisations N, on the paper scenario
(configs/scenarios/paper.toml: full 6-DOF, RK4, Dryden gust, 1 ms control period) and a short
horizon `duration`, it measures in the same run:
  * JAX: `jax.jit(make_batch_rollout(...))`, the path the sweeps use, float32;
  * NumPy: benchmarks/numpy_loop.py, vectorised over realisations, float32, gust in the loop,
    one thread (BLAS threads off);
  * Numba: benchmarks/numba_loop.py, `prange` over realisations, float64, gust in the loop,
    NUMBA_NUM_THREADS threads (all cores).
JAX uses what XLA chooses (its intra-op thread pool). The process CPU time over the wall time
(`cpu_per_wall`) is reported next to every rate: on a shared machine it shows how many cores
each implementation actually got.
Throughput is realisation-steps per second, a realisation-step being one millisecond of
simulated flight of one realisation: N * duration / 1 ms, divided by the median wall time of
`repeats` runs after a warm-up run (JAX: `block_until_ready`). The baselines are slow, so they
run fewer steps (chosen so that one run takes about BASELINE_RUN_S seconds, never more than
`duration`); what is reported is what was measured, with its N and step count, never
extrapolated.

Each implementation runs in its own fresh subprocess (`python -m coaxjax.bench --worker ...`),
so peak memory is the subprocess's peak resident set (`resource.getrusage`, maxrss) and the
JAX compile times are honest: "cold" compiles into an empty persistent compilation cache
(a temporary directory of its own outside DIR, removed afterwards; nothing in DIR is deleted;
`jax_persistent_cache_min_compile_time_secs = 0`), "cached" is a second fresh
process compiling the same function from that cache. Compile time is lowering + XLA
compilation of `jit(make_batch_rollout)` for one N.
"""

from __future__ import annotations

import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

from coaxjax.resources import reference_loops_root
from coaxjax.validation import ConfigError

DEFAULT_REALISATIONS = (1000, 10000, 100000)
DEFAULT_DURATION = 0.25  # s of simulated flight per JAX run (250 control steps)
REPEATS = 3  # timed runs after the warm-up; the median is reported
BASELINE_RUN_S = 1.0  # target wall time of one baseline run [s]
MIN_BASELINE_STEPS = 20
MAX_REALISATIONS = 10_000_000
MAX_DURATION = 3600.0
WORKER_TIMEOUT_S = 3600.0
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
# Throughput targets (reported against, never assumed)
TARGET_JAX_STEPS_PER_S = 2e7
TARGET_OVER_NUMPY = 10.0
TARGET_OVER_NUMBA = 2.0
TARGET_COMPILE_COLD_S = 10.0
TARGET_COMPILE_CACHED_S = 2.0
# Realistic-loop target: the realistic preset's loop (EKF, navigation filter) time per
# realisation-step over the ideal loop's
TARGET_REALISTIC_OVER_IDEAL = 1.5
REALISTIC_SCENARIO = "paper_realistic"
# The realistic/ideal ratio is timed in one worker, the two loops interleaved, minimum wall
# time of each (docs/performance.md): REALISTIC_ROUNDS rounds, each loop flying
# REALISTIC_DURATION s unless --duration is given (longer runs: less relative timer and
# scheduling noise than the 0.25 s default of the rate table)
REALISTIC_ROUNDS = 7
REALISTIC_DURATION = 1.0


def import_benchmarks() -> tuple[ModuleType, ModuleType, ModuleType]:
    """(benchmarks.common, benchmarks.numpy_loop, benchmarks.numba_loop): the top-level
    benchmarks/ of a source checkout, or the copy a wheel ships in coaxjax/_builtin (setup.py)."""
    root = str(_reference_root())
    if root not in sys.path:
        sys.path.insert(0, root)
    from benchmarks import common, numba_loop, numpy_loop

    return common, numpy_loop, numba_loop


def _reference_root() -> Path:
    """Where the reference loops are, or ConfigError (exit 2) saying what to install."""
    root = reference_loops_root()
    if root is None:
        raise ConfigError(
            "baselines",
            "",
            "the NumPy/Numba reference loops (benchmarks/) are not installed: install coaxjax "
            "from a source checkout or a wheel built from one, or pass --no-baselines",
        )
    return root


def check_baselines() -> None:
    """Before any timing: the reference loops and numba are importable (else exit 2)."""
    import importlib.util

    _reference_root()
    if importlib.util.find_spec("numba") is None:
        raise ConfigError(
            "baselines",
            "",
            "the Numba baseline needs numba: pip install 'coaxjax[bench]', or pass --no-baselines",
        )


# --------------------------------------------------------------------------------------------
# Workers (run in a fresh subprocess each)
# --------------------------------------------------------------------------------------------


def _peak_rss_mb() -> float:
    """Peak resident set size of this process so far [MiB] (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _scenario(duration: float, name: str = "paper"):
    from coaxjax.config import load_scenario

    # throughput of the loop itself: no burn-in (the NumPy / Numba references have none, and
    # every step counted is a step of the window); the paper scenario's wind stays on
    return load_scenario(name).replace(duration=duration, burn_in=0.0)


def _realisation_steps(scenario: Any, n: int, steps: int) -> float:
    """N * steps control periods in units of 1 ms of simulated flight."""
    return n * steps * scenario.control_dt / 1e-3


def _jax_worker(spec: dict[str, Any]) -> dict[str, Any]:
    import jax

    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)  # as the CLI (sweeps)
    jax.config.update("jax_compilation_cache_dir", spec["cache_dir"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    import jax.numpy as jnp
    import numpy as np

    from coaxjax import controllers as ctl
    from coaxjax.rollout import make_batch_rollout, realisation_keys

    sc = _scenario(spec["duration"], spec.get("scenario", "paper"))
    gains = ctl.default_gains(spec["controller"], sc.settings_for(spec["controller"]).get("form"))
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    from coaxjax.sweep import local_mesh, sharded_batch

    mesh = local_mesh()  # realisations sharded over one device per core, as in the sweeps
    shard = NamedSharding(mesh, P("r"))
    fn = jax.jit(sharded_batch(make_batch_rollout(sc, spec["controller"]), mesh, False))
    intensity = jnp.float32(sc.intensity)
    rows = []
    rss0 = _peak_rss_mb()
    for n in spec["realisations"]:
        n_pad = -(-n // mesh.size) * mesh.size
        keys = jax.device_put(realisation_keys(0, 0, np.arange(n_pad)), shard)
        t = time.perf_counter()
        lowered = fn.lower(gains, keys, intensity)
        t_lower = time.perf_counter() - t
        compiled = lowered.compile()
        t_compile = time.perf_counter() - t
        row: dict[str, Any] = {
            "n": n,
            "devices": mesh.size,
            "steps": sc.n_steps,
            "lower_s": t_lower,
            "compile_s": t_compile,
        }
        try:
            mem = compiled.memory_analysis()
            row["xla_temp_bytes"] = int(mem.temp_size_in_bytes)
            row["xla_argument_bytes"] = int(mem.argument_size_in_bytes)
        except Exception:  # noqa: BLE001 - memory analysis is optional on some backends
            pass
        if spec["time"]:
            t = time.perf_counter()
            jax.block_until_ready(compiled(gains, keys, intensity))  # warm-up
            row["first_run_s"] = time.perf_counter() - t
            walls, cpus = [], []
            for _ in range(spec["repeats"]):
                w, c = time.perf_counter(), time.process_time()
                jax.block_until_ready(compiled(gains, keys, intensity))
                walls.append(time.perf_counter() - w)
                cpus.append(time.process_time() - c)
            row |= _rates(sc, n, sc.n_steps, walls, cpus)
        row["peak_rss_mb"] = _peak_rss_mb()
        rows.append(row)
    cache_files = sum(1 for p in Path(spec["cache_dir"]).rglob("*") if p.is_file())
    return {
        "rows": rows,
        "rss_after_import_mb": rss0,
        "cache_entries": cache_files,
        "devices": [str(d) for d in jax.devices()],
    }


def _jax_pair_worker(spec: dict[str, Any]) -> dict[str, Any]:
    """The ideal (paper) and the realistic (paper_realistic) loop of one controller at one N in
    ONE process, compiled first, then run interleaved (ideal, realistic, ideal, ...) for
    spec["rounds"] rounds; the ratio is of the minimum wall times. Load on a shared machine only
    ever adds time and hits both loops alike when they alternate, so min-of-interleaved is a
    steadier ratio than medians taken in two processes minutes apart (docs/performance.md)."""
    import jax

    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)  # as the CLI (sweeps)
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    from coaxjax import controllers as ctl
    from coaxjax.rollout import make_batch_rollout, realisation_keys
    from coaxjax.sweep import local_mesh, sharded_batch

    mesh = local_mesh()
    n = spec["n"]
    n_pad = -(-n // mesh.size) * mesh.size
    keys = jax.device_put(realisation_keys(0, 0, np.arange(n_pad)), NamedSharding(mesh, P("r")))
    loops = {}
    for label, name in (("ideal", "paper"), ("realistic", REALISTIC_SCENARIO)):
        sc = _scenario(spec["duration"], name)
        c = spec["controller"]
        gains = ctl.default_gains(c, sc.settings_for(c).get("form"))
        fn = jax.jit(sharded_batch(make_batch_rollout(sc, c), mesh, False))
        args = (gains, keys, jnp.float32(sc.intensity))
        compiled = fn.lower(*args).compile()
        jax.block_until_ready(compiled(*args))  # warm-up
        loops[label] = (compiled, args, sc)
    walls: dict[str, list[float]] = {label: [] for label in loops}
    for _ in range(spec["rounds"]):
        for label, (compiled, args, _) in loops.items():
            t = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            walls[label].append(time.perf_counter() - t)
    sc = loops["ideal"][2]
    rs = _realisation_steps(sc, n, sc.n_steps)
    best = {label: min(w) for label, w in walls.items()}
    return {
        "n": n,
        "devices": mesh.size,
        "duration": spec["duration"],
        "rounds": spec["rounds"],
        "wall_s": walls,
        "ideal_steps_per_s": rs / best["ideal"],
        "realistic_steps_per_s": rs / best["realistic"],
        "realistic_time_over_ideal": best["realistic"] / best["ideal"],
    }


def _rates(sc: Any, n: int, steps: int, walls: list[float], cpus: list[float]) -> dict:
    import numpy as np

    med = float(np.median(walls))
    rs = _realisation_steps(sc, n, steps)
    return {
        "wall_s": walls,
        "wall_s_median": med,
        "cpu_s_median": float(np.median(cpus)),
        "steps_per_s": rs / med,
        "cpu_per_wall": float(np.median(cpus)) / med,
    }


def _baseline_worker(spec: dict[str, Any]) -> dict[str, Any]:
    import numpy as np

    from coaxjax import controllers as ctl

    common, numpy_loop, numba_loop = import_benchmarks()
    impl = spec["impl"]
    full = _scenario(spec["duration"])
    gains = ctl.default_gains(spec["controller"], full.settings_for(spec["controller"]).get("form"))
    gust = common.dryden_filter(full, full.intensity)
    rss0 = _peak_rss_mb()

    def params(steps: int):
        return common.extract(
            full.replace(duration=steps * full.control_dt), spec["controller"], gains
        )

    if impl == "numpy":
        run = lambda p, n: numpy_loop.simulate(p, n=n, gust=gust, dtype=np.float32)
        first = None
    else:
        if impl == "numba_f32":  # float32 lane blocks, SIMD layout (benchmarks/numba_f32_loop.py)
            from benchmarks import numba_f32_loop

            run = lambda p, n: numba_f32_loop.simulate(p, n=n, gust=gust)
        else:
            run = lambda p, n: numba_loop.simulate(p, n=n, gust=gust)
        t = time.perf_counter()
        run(params(2), 2)  # compiles, or loads benchmarks/__pycache__ (cache=True)
        first = time.perf_counter() - t
    rows = []
    for n in spec["realisations"]:
        probe = min(MIN_BASELINE_STEPS, full.n_steps)
        t = time.perf_counter()
        run(params(probe), n)
        per_step = (time.perf_counter() - t) / probe
        steps = int(min(full.n_steps, max(probe, BASELINE_RUN_S / max(per_step, 1e-12))))
        p = params(steps)
        walls, cpus = [], []
        for _ in range(spec["repeats"]):
            w, c = time.perf_counter(), time.process_time()
            run(p, n)
            walls.append(time.perf_counter() - w)
            cpus.append(time.process_time() - c)
        rows.append(
            {
                "n": n,
                "steps": steps,
                **_rates(full, n, steps, walls, cpus),
                "peak_rss_mb": _peak_rss_mb(),
            }
        )
    out: dict[str, Any] = {"rows": rows, "rss_after_import_mb": rss0}
    if first is not None:
        out["first_call_s"] = first
        import numba

        out["threads"] = numba.config.NUMBA_NUM_THREADS
    return out


def _worker_main(arg: str) -> None:
    spec = json.loads(arg)
    if spec["impl"] == "jax_pair":
        result = _jax_pair_worker(spec)
    else:
        result = _jax_worker(spec) if spec["impl"] == "jax" else _baseline_worker(spec)
    print("BENCH-RESULT " + json.dumps(result), flush=True)


def _spawn(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one worker in a fresh interpreter; returns its result dict."""
    env = dict(os.environ)
    root = reference_loops_root()  # the workers import `benchmarks` from there
    paths = [str(root)] if root is not None else []
    env["PYTHONPATH"] = os.pathsep.join([*paths, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the worker sets its own cache directory
    if spec["impl"] == "numpy":  # the NumPy baseline is single-threaded: no BLAS threads for
        for var in BLAS_THREAD_VARS:  # its (N, 5) x (5, 5) gust products
            env[var] = "1"
    proc = subprocess.run(
        [sys.executable, "-m", "coaxjax.bench", "--worker", json.dumps(spec)],
        capture_output=True,
        text=True,
        env=env,
        timeout=WORKER_TIMEOUT_S,
    )
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("BENCH-RESULT "):
            return json.loads(line[len("BENCH-RESULT ") :])
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
    raise RuntimeError(
        f"bench worker {spec['impl']}/{spec['controller']} failed "
        f"(exit {proc.returncode}): {tail[0]}"
    )


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------


def machine_info() -> dict[str, Any]:
    """CPU model, core count, load average and library versions (for docs/performance.md)."""
    import jax
    import numpy as np

    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "cpu_model": model,
        "cores": os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
    }
    try:
        import numba

        info["numba"] = numba.__version__
    except ImportError:
        info["numba"] = None
    return info


def _validate(realisations: list[int] | None, duration: float | None, controllers: str):
    from coaxjax.simulate import resolve_controllers

    names = resolve_controllers(controllers)
    ns = list(DEFAULT_REALISATIONS if realisations is None else realisations)
    for n in ns:
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_REALISATIONS:
            raise ConfigError(
                "--realisations", "", f"must be integers in [1, {MAX_REALISATIONS}], got {n!r}"
            )
    d = DEFAULT_DURATION if duration is None else float(duration)
    dt = _scenario(DEFAULT_DURATION).control_dt
    if not (math.isfinite(d) and dt <= d <= MAX_DURATION):
        raise ConfigError(
            "--duration",
            "",
            f"must be in [{dt:g}, {MAX_DURATION:g}] s (at least "
            f"one control period), got {duration!r}",
        )
    return names, sorted(set(ns)), d


def _best(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The row of the largest N (the headline number)."""
    timed = [r for r in rows if "steps_per_s" in r]
    return max(timed, key=lambda r: r["n"]) if timed else None


def run_bench(
    realisations: list[int] | None = None,
    duration: float | None = None,
    controllers: str = "all",
    baselines: bool = True,
    out: str | Path = "out/bench",
    as_json: bool = False,
    repeats: int = REPEATS,
    realistic: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Measure and write DIR/summary.json (DIR: a run directory of coaxjax.studies, replaced
    only with `overwrite`); returns the summary (summary["message"]: the table
    or, with as_json, the JSON text). realistic: also time the JAX loop of
    configs/scenarios/paper_realistic.toml (servos, rotor lag, IMU, estimator, delay) against
    the ideal one at the largest N, both in one worker, interleaved, REALISTIC_ROUNDS runs of
    REALISTIC_DURATION s each (or `duration` when given), and report the ratio of the minimum
    times per realisation-step (`_jax_pair_worker`)."""

    from coaxjax.studies import open_run

    names, ns, d = _validate(realisations, duration, controllers)
    if baselines:
        check_baselines()
    request = {"controllers": names, "realisations": ns, "duration": d, "repeats": repeats,
               "baselines": baselines, "realistic": realistic}  # fmt: skip
    with open_run(
        out, "bench", request, overwrite=overwrite, resumable=False
    ) as run:  # before the timings
        summary = run.complete(_bench(names, ns, d, duration, baselines, repeats, realistic,
                                      run.out))  # fmt: skip
    summary["message"] = (
        (run.out / "summary.json").read_text().rstrip() if as_json else summary["table"]
    )
    return summary


def _bench(names: list[str], ns: list[int], d: float, duration: float | None, baselines: bool,
           repeats: int, realistic: bool, out: Path) -> dict[str, Any]:  # fmt: skip
    """The timings of `run_bench`; writes DIR/summary.md, returns the summary."""
    from coaxjax import results
    from coaxjax.laws import REGISTRY

    # the cold compile's empty cache: a directory of the benchmark's own, never one in DIR
    cache_dir = Path(tempfile.mkdtemp(prefix="coaxjax-bench-jax-cache-"))
    before = machine_info()
    t_start = time.perf_counter()
    per: dict[str, Any] = {}
    try:  # the temporary cache goes whatever stops the loop
        for name in names:
            shutil.rmtree(cache_dir, ignore_errors=True)  # cold: an empty persistent cache
            cache_dir.mkdir(parents=True, exist_ok=True)
            base = {
                "controller": name,
                "realisations": ns,
                "duration": d,
                "repeats": repeats,
                "cache_dir": str(cache_dir.resolve()),
            }
            cold = _spawn(base | {"impl": "jax", "time": True})
            cached = _spawn(base | {"impl": "jax", "time": False})
            entry: dict[str, Any] = {"jax": cold, "jax_cached": cached}
            if realistic:  # both loops in one worker, interleaved (_jax_pair_worker)
                pair = {
                    "impl": "jax_pair",
                    "controller": name,
                    "n": max(ns),
                    "rounds": REALISTIC_ROUNDS,
                }
                pair["duration"] = REALISTIC_DURATION if duration is None else d
                entry["jax_realistic"] = _spawn(pair)
            # the reference loops of benchmarks/ implement the laws whose LawSpec names one
            if baselines and REGISTRY[name].reference is not None:
                entry["numpy"] = _spawn(base | {"impl": "numpy"})
                entry["numba"] = _spawn(base | {"impl": "numba"})
                entry["numba_f32"] = _spawn(base | {"impl": "numba_f32"})
            per[name] = _headline(entry)
    finally:
        shutil.rmtree(cache_dir, ignore_errors=True)
    summary: dict[str, Any] = {
        "command": "bench",
        "scenario": "paper",
        "duration_s": d,
        "realisations": ns,
        "repeats": repeats,
        "baselines": baselines,
        "unit": "realisation-steps per second (1 step = 1 ms of simulated flight)",
        "machine": before,
        "load_average_after": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "wall_time_s": time.perf_counter() - t_start,
        "controllers": per,
        "targets": _targets(per),
        "files": ["summary.json", "summary.md"],
    }
    text = _table(summary)
    summary["table"] = text
    results.write_text(out / "summary.md", text)
    return summary


def _headline(entry: dict[str, Any]) -> dict[str, Any]:
    """Per-controller summary: the three headline rates (largest N), compile, memory, details."""
    jax_rows = entry["jax"]["rows"]
    best = _best(jax_rows)
    h: dict[str, Any] = {
        "jax_steps_per_s": best["steps_per_s"] if best else None,
        "numpy_steps_per_s": None,
        "numba_steps_per_s": None,
        "numba_f32_steps_per_s": None,
        "n": best["n"] if best else None,
        "compile_cold_s": jax_rows[0]["compile_s"],
        "compile_cached_s": entry["jax_cached"]["rows"][0]["compile_s"],
        "jax_peak_rss_mb": max(r["peak_rss_mb"] for r in jax_rows),
        "jax_cpu_per_wall": best["cpu_per_wall"] if best else None,
    }
    for impl in ("numpy", "numba", "numba_f32"):
        if impl in entry:
            b = _best(entry[impl]["rows"])
            h[f"{impl}_steps_per_s"] = b["steps_per_s"]
            h[f"{impl}_n"], h[f"{impl}_steps"] = b["n"], b["steps"]
            h[f"{impl}_peak_rss_mb"] = max(r["peak_rss_mb"] for r in entry[impl]["rows"])
            h[f"{impl}_cpu_per_wall"] = b["cpu_per_wall"]
            h[f"jax_over_{impl}"] = h["jax_steps_per_s"] / b["steps_per_s"]
    if "jax_realistic" in entry:  # the paired, interleaved measurement (_jax_pair_worker)
        pair = entry["jax_realistic"]
        h["jax_ideal_paired_steps_per_s"] = pair["ideal_steps_per_s"]
        h["jax_realistic_steps_per_s"] = pair["realistic_steps_per_s"]
        h["realistic_time_over_ideal"] = pair["realistic_time_over_ideal"]
    h["details"] = entry
    return h


def _targets(per: dict[str, Any]) -> dict[str, Any]:
    """Throughput targets evaluated on the measurements (JAX rate at N >= 1e4 only)."""
    out: dict[str, Any] = {}
    for name, h in per.items():
        big = (h["n"] or 0) >= 10_000
        t = {
            "jax_steps_per_s_ge_2e7": (h["jax_steps_per_s"] >= TARGET_JAX_STEPS_PER_S)
            if big
            else None,
            "compile_cold_lt_10s": h["compile_cold_s"] < TARGET_COMPILE_COLD_S,
            "compile_cached_lt_2s": h["compile_cached_s"] < TARGET_COMPILE_CACHED_S,
        }
        if h.get("jax_over_numpy") is not None:
            t["jax_ge_10x_numpy"] = h["jax_over_numpy"] >= TARGET_OVER_NUMPY
            t["jax_ge_2x_numba"] = h["jax_over_numba"] >= TARGET_OVER_NUMBA
        if h.get("jax_over_numba_f32") is not None:  # JAX >= the f32 SIMD loop
            t["jax_ge_numba_f32"] = h["jax_over_numba_f32"] >= 1.0
        if h.get("realistic_time_over_ideal") is not None:
            t["realistic_le_1.5x_ideal"] = (
                h["realistic_time_over_ideal"] <= TARGET_REALISTIC_OVER_IDEAL
            )
        out[name] = t
    return out


def _fmt(v: float | None, fmt: str = "{:.3g}") -> str:
    return "-" if v is None else fmt.format(v)


def _table(s: dict[str, Any]) -> str:
    from coaxjax.results import markdown_table

    m = s["machine"]
    lines = [
        f"coaxjax bench: paper scenario, {s['duration_s']:g} s per JAX run, N = "
        f"{', '.join(str(n) for n in s['realisations'])}; {m['cpu_model']}, {m['cores']} cores, "
        f"load average {m['load_average'][0]:.2f} before, {s['load_average_after'][0]:.2f} after",
        "realisation-steps/s (1 step = 1 ms of flight of one realisation); baselines at the "
        "N and step count shown, measured, not extrapolated; cores used = CPU time / wall time",
        "",
    ]
    head = [
        "controller",
        "JAX",
        "NumPy (N, steps)",
        "Numba (N, steps)",
        "Numba f32 lanes (N, steps)",
        "JAX/NumPy",
        "JAX/Numba",
        "JAX/Numba f32",
        "compile cold [s]",
        "compile cached [s]",
        "peak RSS JAX [MiB]",
        "cores used J/Np/Nb",
    ]
    rows = []
    for name, h in s["controllers"].items():

        def base(impl: str, h: dict = h) -> str:
            if h[f"{impl}_steps_per_s"] is None:
                return "-"
            return f"{h[f'{impl}_steps_per_s']:.3g} ({h[f'{impl}_n']}, {h[f'{impl}_steps']})"

        rows.append(
            [
                name,
                f"{_fmt(h['jax_steps_per_s'])} (N={h['n']})",
                base("numpy"),
                base("numba"),
                base("numba_f32"),
                _fmt(h.get("jax_over_numpy")),
                _fmt(h.get("jax_over_numba")),
                _fmt(h.get("jax_over_numba_f32")),
                f"{h['compile_cold_s']:.2f}",
                f"{h['compile_cached_s']:.2f}",
                f"{h['jax_peak_rss_mb']:.0f}",
                "/".join(
                    _fmt(h.get(f"{i}_cpu_per_wall"), "{:.1f}") for i in ("jax", "numpy", "numba")
                ),
            ]
        )
    lines.append(markdown_table(head, rows))
    per_n = ["controller", *[f"JAX N={n}" for n in s["realisations"]]]
    rows = []
    for name, h in s["controllers"].items():
        by_n = {r["n"]: r for r in h["details"]["jax"]["rows"]}
        rows.append([name, *[_fmt(by_n[n].get("steps_per_s")) for n in s["realisations"]]])
    lines.append(markdown_table(per_n, rows))
    if any("jax_realistic_steps_per_s" in h for h in s["controllers"].values()):
        head = ["controller", "JAX ideal", "JAX realistic", "time per step, realistic / ideal"]
        rows = [
            [
                name, _fmt(h.get("jax_ideal_paired_steps_per_s")),
                _fmt(h.get("jax_realistic_steps_per_s")),
                _fmt(h.get("realistic_time_over_ideal"), "{:.2f}"),
            ]
            for name, h in s["controllers"].items()
        ]  # fmt: skip
        pair = next(iter(s["controllers"].values()))["details"]["jax_realistic"]
        lines.append(
            f"Realistic loop ({REALISTIC_SCENARIO}) against the ideal one, largest N, "
            f"{pair['duration']:g} s of flight, one worker, interleaved, minimum of "
            f"{pair['rounds']} runs each:"
        )
        lines.append(markdown_table(head, rows))
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        _worker_main(sys.argv[2])
    else:
        print(
            "usage: coaxjax bench ... (this module's __main__ is the internal worker)",
            file=sys.stderr,
        )
        sys.exit(2)
