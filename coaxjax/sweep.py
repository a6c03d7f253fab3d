"""Monte Carlo sweeps (`coaxjax sweep`): controllers x gust intensities x gain sets x
realisations, chunked, sharded over local devices, resumable, with common random numbers.

Semantics (docs/statistics.md section 1, docs/run_directories.md):
* the gust key of realisation i at intensity index j is fold_in(fold_in(key(seed), j), i), so
  every controller and gain set sees the same gusts (paired comparisons) and results do not
  depend on chunk size, device count or resume point;
* each chunk of realisations of one (controller, gain set, intensity) cell is written atomically
  to DIR/chunks/<fingerprint>/ as soon as it is done, its sha256 in the manifest beside it;
  `--resume` skips finished intact chunks (damaged ones are recomputed), and a finished sweep
  is assembled again without recomputation; the fingerprint hashes the resolved settings and
  the content of every input file, so edited inputs are a different sweep;
* DIR is locked for the run; a DIR holding another run is refused unless --resume or
  --overwrite (old results stay until the new ones are complete; coaxjax.rundir);
* failed (diverged) realisations are flagged per realisation, stored with NaN metrics in
  results.nc, excluded from means and counted in the failure rate.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
import os
import re
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax import controllers as ctl
from coaxjax.config import (
    Scenario,
    check_duration,
    lane_winds,
    load_scenario,
    parse_intensities,
    wind_of,
)
from coaxjax.distributed import SINGLE, ProcessGroup
from coaxjax.gusts import MAX_INTENSITY  # noqa: F401 - re-exported (sweep.MAX_INTENSITY)
from coaxjax.metrics import METRIC_KEYS, UNITS, display_unit, summary_metrics
from coaxjax.resources import resolve_sweep
from coaxjax.rollout import LANE_BLOCK, lane_chunk, make_batch_rollout, realisation_keys
from coaxjax.studies import Run
from coaxjax.validation import (
    MAX_REALISATIONS,
    REALISATIONS_WHY,
    ConfigError,
    as_float,
    as_int,
    as_seed,
    as_str,
    check_keys,
    get_table,
    load_toml,
)

SWEEP_KEYS = {
    "sweep": (
        "name",
        "description",
        "controllers",
        "gust",
        "intensities",
        "mean_winds",
        "wind_of",
        "realisations",
        "duration",
        "burn_in",
        "scenario",
        "seed",
        "chunk_size",
    ),
    "gains": ("sets", "samples", "spread"),
    "vehicle": ("mass_spread", "inertia_spread"),
    "envelope": ("metric", "threshold", "probability"),
}
DEFAULT_CHUNK = 512
# Realisations per device are padded to a multiple of rollout.LANE_BLOCK (bitwise invariance).


@dataclasses.dataclass(frozen=True)
class GainSet:
    """A named gain set: `file` (TOML of coaxjax tune or configs/gains) or the defaults,
    optionally multiplied by a log-normal sample of relative spread `spread`."""

    name: str
    file: str | None = None
    sample: int | None = None
    spread: float = 0.0


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A resolved sweep definition."""

    name: str
    controllers: tuple[str, ...]
    gust: str
    intensities: tuple[float, ...]
    intensity_labels: tuple[str, ...]
    realisations: int
    scenario: Scenario
    seed: int
    chunk_size: int
    gain_sets: tuple[GainSet, ...]
    mass_spread: float = 0.0
    inertia_spread: float = 0.0
    envelope_metric: str = "l2_error_roll"
    envelope_threshold: float = 5.0
    envelope_probability: float = 0.95
    description: str = ""
    source: str = ""
    mean_winds: tuple[float, ...] = ()  # [m/s at the vehicle]: a mean wind x intensity grid

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["scenario"] = self.scenario.to_dict()
        d["gain_sets"] = [dataclasses.asdict(g) for g in self.gain_sets]
        if not self.mean_winds:  # a 1-D sweep: its record (and fingerprint) has no grid
            d.pop("mean_winds")
        return d

    @functools.cached_property
    def grid(self) -> tuple[tuple[int, int | None, Scenario], ...]:
        """The cells the sweep flies, in run order: (intensity index i, mean-wind index k or
        None, the cell's scenario with its wind). Without `mean_winds`: one cell per intensity,
        in its own wind (`config.lane_winds`) or the scenario's fixed one. With them: every
        (mean wind, intensity) pair at which Taylor's hypothesis holds
        (`Scenario.in_mean_wind`), wind-major; the others are not flown."""
        if not self.mean_winds:
            winds = lane_winds(self.scenario, self.intensities, self.source,
                               "sweep.intensities")  # fmt: skip
            return tuple((i, None, self.scenario.replace(intensity=x) if winds is None
                          else winds[i]) for i, x in enumerate(self.intensities))  # fmt: skip
        cells = []
        for k, w in enumerate(self.mean_winds):
            for i, x in enumerate(self.intensities):
                sc = self.scenario.in_mean_wind(w, x, self.source, f"sweep.mean_winds[{k}]")
                if sc is not None:
                    cells.append((i, k, sc))
        return tuple(cells)

    @property
    def winds(self) -> tuple[Scenario, ...] | None:
        """The scenario of each cell when the cells fly different winds (`make_batch_rollout`'s
        winds, the lane's cell index its wind_index), else None (one wind)."""
        if not self.mean_winds and not self.scenario.wind_from_intensity:
            return None
        return tuple(sc for _, _, sc in self.grid)

    def cell_name(self, j: int) -> str:
        """Cell j's name in chunk file names: i<i> (1-D) or w<k>_i<i> (mean wind x intensity)."""
        i, k, _ = self.grid[j]
        return f"i{i:02d}" if k is None else f"w{k:02d}_i{i:02d}"

    def taylor_holds(self) -> np.ndarray:
        """(mean winds, intensities) bool: the grid cells that are flown; a sweep without
        mean_winds (each intensity in the scenario's wind, every one flown): (1, intensities)."""
        ok = np.zeros((max(len(self.mean_winds), 1), len(self.intensities)), bool)
        for i, k, _ in self.grid:
            ok[0 if k is None else k, i] = True
        return ok

    def input_files(self) -> tuple[str, ...]:
        """The files the numbers depend on besides the sweep file: gain-set files, the
        scenario and its gains file (the vehicle file enters resolved, in scenario.vehicle)."""
        files = [g.file for g in self.gain_sets if g.file]
        files += [f for f in (self.scenario.gains, self.scenario.source) if f]
        files += [self.scenario.gust_noise_file or ""]  # a [gust] noise_file realisation
        return tuple(sorted({f for f in files if Path(f).is_file()}))

    def fingerprint(self) -> str:
        """Hash of everything that determines the numbers (not the chunking), including the
        content (sha256) of every input file, so that an edited gains file is a new sweep."""
        from coaxjax.rundir import file_digest

        d = self.to_dict()
        for key in ("chunk_size", "source", "description", "envelope_metric",
                    "envelope_threshold", "envelope_probability"):  # fmt: skip
            d.pop(key)  # presentation only: they do not change a single number
        d["input_digests"] = {f: file_digest(f) for f in self.input_files()}
        d["metrics"] = list(METRIC_KEYS)  # what a chunk holds
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def load_sweep(path: str | Path, realisations: int | None = None) -> SweepSpec:
    """Validate a sweep TOML (sweeps/*.toml); `realisations` overrides the file's count."""
    from coaxjax.gusts import GUSTS
    from coaxjax.simulate import resolve_controllers, resolve_gains

    path = resolve_sweep(path)  # a user path against the current directory, or a built-in name
    data = load_toml(path)
    check_keys(data, SWEEP_KEYS, path)
    sw = get_table(data, "sweep", path)
    check_keys(sw, SWEEP_KEYS["sweep"], path, "sweep.")
    for key in ("controllers", "gust", "intensities", "realisations"):
        if key not in sw:
            raise ConfigError(path, f"sweep.{key}", "required key is missing")
    names = sw["controllers"]
    if not (isinstance(names, str) or (isinstance(names, list) and names)):
        raise ConfigError(path, "sweep.controllers", 'must be "all" or a non-empty list')
    if isinstance(names, list):
        for n in names:
            as_str(n, path, "sweep.controllers", list(ctl.CONTROLLERS))
    elif names != "all":
        as_str(names, path, "sweep.controllers", ["all", *ctl.CONTROLLERS])
    controllers = tuple(resolve_controllers(names, str(path)))
    gust = as_str(sw["gust"], path, "sweep.gust", list(GUSTS))
    intensities, labels = parse_intensities(sw["intensities"], gust, path, "sweep.intensities")
    n = as_int(sw["realisations"], path, "sweep.realisations", minimum=1,
               maximum=MAX_REALISATIONS, why=REALISATIONS_WHY)  # fmt: skip
    if realisations is not None:
        n = realisations
    scenario = load_scenario(as_str(sw.get("scenario", "paper"), path, "sweep.scenario"))
    scenario = scenario.with_gust(gust)
    mean_winds = parse_mean_winds(sw, intensities, path)
    if "wind_of" in sw:  # every intensity in the wind of that one intensity
        scenario = wind_of(scenario, sw["wind_of"], path, "sweep.wind_of")
    if not mean_winds:  # the wind of each intensity (or the fixed one), Taylor's check at it
        lane_winds(scenario, intensities, path, "sweep.intensities")
    if "duration" in sw:
        duration = check_duration(sw["duration"], scenario.control_dt, scenario.gust_dt,
                                  scenario.t0, path, "sweep.duration")  # fmt: skip
        scenario = scenario.replace(duration=duration)
    if "burn_in" in sw:  # default: the scenario's (docs/closed_loop.md, "Metric window")
        scenario = scenario.with_burn_in(sw["burn_in"], path, "sweep.burn_in")
    scenario = scenario.check_onset(path, "sweep.duration" if "duration" in sw else "sweep.burn_in")
    seed = as_seed(sw.get("seed", 0), path, "sweep.seed")
    chunk = as_int(sw.get("chunk_size", DEFAULT_CHUNK), path, "sweep.chunk_size", minimum=1)

    g = get_table(data, "gains", path)
    check_keys(g, SWEEP_KEYS["gains"], path, "gains.")
    if scenario.gains:  # the nominal set: every swept controller must be in the file
        resolve_gains(controllers, scenario.gains)
    sets = [GainSet("nominal", scenario.gains)]
    if "sets" in g:
        if not isinstance(g["sets"], list):
            raise ConfigError(path, "gains.sets", "must be a list of {name, file} tables")
        sets = []
        for i, s in enumerate(g["sets"]):
            if not isinstance(s, dict):
                raise ConfigError(path, f"gains.sets[{i}]", "must be a table {name, file}")
            check_keys(s, ("name", "file"), path, f"gains.sets[{i}].")
            nm = as_str(s.get("name", f"set{i}"), path, f"gains.sets[{i}].name")
            file = s.get("file")
            if file:
                file = as_str(file, path, f"gains.sets[{i}].file")
                fpath = Path(file) if Path(file).is_absolute() else path.parent / file
                if not fpath.exists():
                    fpath = Path(file)
                if not fpath.is_file():
                    raise ConfigError(path, f"gains.sets[{i}].file", f"no gains file {file}")
                loaded = ctl.load_gains(fpath)  # validate now, before anything is computed
                missing = [c for c in controllers if c not in loaded]
                if missing:
                    raise ConfigError(
                        path,
                        f"gains.sets[{i}].file",
                        f"{fpath} has no gains for {', '.join(missing)} (it has: "
                        f"{', '.join(loaded) or 'none'}); no silent fallback to the defaults",
                    )
                file = str(fpath)
            sets.append(GainSet(nm, file or None))
        if len({s.name for s in sets}) != len(sets):
            raise ConfigError(path, "gains.sets", "gain-set names must be unique")
    why = "gain sets, each a full set of cells"
    samples = as_int(
        g.get("samples", 0), path, "gains.samples", minimum=0, maximum=MAX_GAIN_SAMPLES, why=why
    )
    spread = as_float(g.get("spread", 0.2), path, "gains.spread", nonnegative=True, high=1.0)
    for k in range(samples):
        sets.append(GainSet(f"sample{k:03d}", sets[0].file, sample=k, spread=spread))

    v = get_table(data, "vehicle", path)
    check_keys(v, SWEEP_KEYS["vehicle"], path, "vehicle.")
    ms = as_float(
        v.get("mass_spread", 0.0), path, "vehicle.mass_spread", nonnegative=True, high=0.3
    )
    js = as_float(v.get("inertia_spread", 0.0), path, "vehicle.inertia_spread", nonnegative=True,
                  high=0.3)  # fmt: skip

    e = get_table(data, "envelope", path)
    check_keys(e, SWEEP_KEYS["envelope"], path, "envelope.")
    metric = as_str(e.get("metric", "l2_error_roll"), path, "envelope.metric",
                    [k for k in METRIC_KEYS if k not in ("failed", "failure_time")])  # fmt: skip
    spec = SweepSpec(
        name=as_str(sw.get("name", path.stem), path, "sweep.name"),
        description=as_str(sw.get("description", ""), path, "sweep.description"),
        controllers=controllers,
        gust=gust,
        intensities=tuple(intensities),
        intensity_labels=tuple(labels),
        realisations=n,
        scenario=scenario,
        seed=seed,
        chunk_size=chunk,
        gain_sets=tuple(sets),
        mass_spread=ms,
        inertia_spread=js,
        envelope_metric=metric,
        envelope_threshold=as_float(
            e.get("threshold", 5.0), path, "envelope.threshold", positive=True
        ),  # fmt: skip
        envelope_probability=as_float(
            e.get("probability", 0.95), path, "envelope.probability", positive=True, high=1.0
        ),  # fmt: skip
        source=str(path),
        mean_winds=mean_winds,
    )
    if spec.mean_winds and not spec.grid:
        raise ConfigError(path, "sweep.mean_winds", "no (mean wind, intensity) cell satisfies "
                          "Taylor's hypothesis (V >= 3 sigma_u): raise the winds or lower the "
                          "intensities")  # fmt: skip
    return spec


MAX_MEAN_WINDS = 64  # mean winds of a grid sweep (each one multiplies the intensities' cells)
MAX_MEAN_WIND = 100.0  # m/s at the vehicle: far past any flight of a small rotorcraft
# m/s: the slowest wind besides still air; the turbulence filters' time constants L / V grow
# without bound as V -> 0 and their discretisation breaks down far below it (1e-300 m/s)
MIN_MEAN_WIND = 1e-3


def parse_mean_winds(sw: Mapping[str, Any], intensities: list[float], path: Path) -> tuple:
    """`[sweep] mean_winds`: the mean wind speeds [m/s at the vehicle, along the scenario's
    [wind] direction] of a mean wind x intensity grid, ascending (and the intensities with
    them); () without the key (the 1-D sweep). Refused beside `wind_of` (one fixes the wind of
    every intensity, the other sweeps it)."""
    if "mean_winds" not in sw:
        return ()
    raw = sw["mean_winds"]
    key = "sweep.mean_winds"
    if not isinstance(raw, list) or not raw or len(raw) > MAX_MEAN_WINDS:
        raise ConfigError(path, key, f"must be a list of 1 to {MAX_MEAN_WINDS} mean wind "
                          "speeds [m/s at the vehicle]")  # fmt: skip
    if "wind_of" in sw:
        raise ConfigError(path, key, "cannot be combined with sweep.wind_of (mean_winds sweeps "
                          "the mean wind, wind_of fixes it for every intensity)")  # fmt: skip
    winds = tuple(as_float(v, path, f"{key}[{i}]", nonnegative=True, high=MAX_MEAN_WIND,
                           float32=True) for i, v in enumerate(raw))  # fmt: skip
    for i, w in enumerate(winds):
        if 0.0 < w < MIN_MEAN_WIND:
            raise ConfigError(path, f"{key}[{i}]", f"{w:g} m/s: give 0 (still air) or at least "
                              f"{MIN_MEAN_WIND:g} m/s")  # fmt: skip
    for i in range(1, len(winds)):
        if winds[i] <= winds[i - 1]:
            raise ConfigError(path, f"{key}[{i}]", f"{winds[i]:g} m/s after {winds[i - 1]:g}: "
                              "give each wind once, in ascending order")  # fmt: skip
    if list(intensities) != sorted(intensities):
        raise ConfigError(path, "sweep.intensities", "must be ascending with mean_winds (each "
                          "wind's failure onset reads its intensities in order)")  # fmt: skip
    return winds


def gains_for(spec: SweepSpec, gain_set: GainSet, controller: str) -> Any:
    """The gain pytree of `controller` in `gain_set` (log-normal sample if requested).

    Samples are drawn from numpy's generator seeded by (sweep seed, sample index, controller
    index), so they are the same whatever the chunking or resume point.
    """
    from coaxjax.simulate import resolve_gains

    gains = resolve_gains([controller], gain_set.file, spec.scenario)[controller]
    if gain_set.sample is None or gain_set.spread == 0.0:
        return gains
    idx = list(ctl.CONTROLLERS).index(controller)
    rng = np.random.default_rng([spec.seed, 1 + gain_set.sample, idx])
    leaves, tree = jax.tree.flatten(gains)
    s = gain_set.spread
    new = [np.asarray(x) * np.exp(rng.normal(0.0, s, np.shape(x)) - 0.5 * s**2) for x in leaves]
    return jax.tree.unflatten(tree, [jnp.asarray(x, jnp.asarray(o).dtype) for x, o in
                                     zip(new, leaves, strict=True)])  # fmt: skip


def perturbed_vehicles(spec: SweepSpec, keys: jnp.ndarray):
    """Per-realisation plant (mass and inertia scaled by 1 + spread * N(0,1), clipped to
    +-3 spread), from the realisation key: the same vehicle for every controller (CRN)."""
    from coaxjax.rollout import plant_vehicle

    base = plant_vehicle(spec.scenario)

    def one(key):
        k = jax.random.fold_in(key, 0x7E41C1E)
        z = jnp.clip(jax.random.normal(k, (4,)), -3.0, 3.0)
        sm = 1.0 + spec.mass_spread * z[0]
        sj = 1.0 + spec.inertia_spread * z[1:]
        return base.replace(mass=base.mass * sm, Ixx=base.Ixx * sj[0], Iyy=base.Iyy * sj[1],
                            Izz=base.Izz * sj[2])  # fmt: skip

    return jax.vmap(one)(keys)


def local_mesh():
    """A 1-D mesh over all local devices, realisation axis 'r'."""
    from jax.sharding import Mesh

    return Mesh(np.array(jax.local_devices()), ("r",))


def sharded_batch(
    batch, mesh, with_vehicles: bool, per_lane_intensity: bool = False, with_winds: bool = False
):
    """batch(gains, keys (N,), intensity[, vehicles][, wind_index]) as one program per device
    of `mesh`: keys (and vehicles, the wind index (N,) and the intensity when
    `per_lane_intensity`: then (N,)) split along the realisation axis "r", gains (and a scalar
    intensity) replicated, Metrics leaves (N,) split alike. N must be a multiple of the mesh
    size. Each device runs `make_batch_rollout`'s lane passes on its own share (no
    cross-device work)."""
    from jax.sharding import PartitionSpec as P

    r, rep = P("r"), P()
    i = r if per_lane_intensity else rep
    in_specs = (rep, r, i) + (r,) * with_vehicles + (r,) * with_winds

    def fn(gains, keys, intensity, *lanes):
        vehicles = lanes[0] if with_vehicles else None
        wind_index = lanes[-1] if with_winds else None
        return batch(gains, keys, intensity, vehicles, None, wind_index)

    # check_vma off: the loop's initial carry (the start state) is the same on every device
    # and only becomes device-varying inside the scan, which the check would reject
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=r, check_vma=False)


def make_cell_fn(spec: SweepSpec, controller: str, mesh=None):
    """f(gains, cells, lanes) -> one dict of (C_i,) numpy metric arrays per cell, for `cells` a
    sequence of (cell index j into `spec.grid`, realisation indices (C_i,)) of one controller
    and gain set: the cells run as the lanes of one jit-compiled batch of `lanes` lanes (the
    intensity and the wind one per lane, the keys those of `realisation_keys(seed, i,
    indices)` for the cell's intensity index i, so that every wind of a grid sees the same
    gusts; sum C_i <= lanes, the rest padding), sharded along the realisation axis over
    `mesh`. `lanes` must be a multiple of LANE_BLOCK x the mesh size, so that every lane runs
    in full-width vector code: the lanes are independent, so each realisation's numbers are
    the same whatever it is batched with (tests/test_sweep.py)."""
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    mesh = mesh or local_mesh()
    perturb = spec.mass_spread > 0 or spec.inertia_spread > 0
    winds = spec.winds  # one scenario per cell, or None (one wind)
    several = winds is not None and len(winds) > 1
    rollout = make_batch_rollout(spec.scenario, controller, winds=winds)
    batch = sharded_batch(rollout, mesh, perturb, per_lane_intensity=True, with_winds=several)
    shard = NamedSharding(mesh, P("r"))

    @jax.jit
    def cell(gains, keys, intensity, index):
        keys = jax.lax.with_sharding_constraint(keys, shard)
        lanes = (perturbed_vehicles(spec, keys),) if perturb else ()
        return batch(gains, keys, intensity, *lanes, *((index,) if several else ()))

    ahead: dict[str, Any] = {}  # the executable compiled ahead by `precompile`, its lanes

    def precompile(gains, lanes: int) -> None:
        """Compile for `lanes` lanes before the first call (the sweep does it in a background
        thread while the previous controller computes). The same program as `cell` compiles
        on its first call, so the numbers are the same either way."""
        keys = jax.device_put(realisation_keys(spec.seed, 0, np.arange(lanes, dtype=np.uint32)),
                              shard)  # fmt: skip
        intensity = jax.device_put(np.zeros(lanes, np.float32), shard)
        index = jax.device_put(np.zeros(lanes, np.int32), shard)
        ahead["fn"] = cell.lower(gains, keys, intensity, index).compile()
        ahead["lanes"] = lanes

    def run(gains, cells, lanes: int):
        keys = jnp.concatenate(
            [realisation_keys(spec.seed, spec.grid[j][0], idx) for j, idx in cells]
        )
        intensity = np.concatenate(
            [np.full(len(idx), spec.intensities[spec.grid[j][0]], np.float32) for j, idx in cells]
        )
        index = np.concatenate([np.full(len(idx), j, np.int32) for j, idx in cells])
        n = keys.shape[0]
        pad = np.arange(lanes) % n  # padding lanes repeat the first realisations, dropped
        keys, intensity, index = jax.device_put((keys[pad], intensity[pad], index[pad]), shard)
        fn = ahead["fn"] if ahead.get("lanes") == lanes else cell
        m = fn(gains, keys, intensity, index)
        arrays = {k: np.asarray(getattr(m, k))[:n] for k in METRIC_KEYS}
        bounds = np.cumsum([0] + [len(idx) for _, idx in cells])
        return [{k: v[a:b] for k, v in arrays.items()} for a, b in itertools.pairwise(bounds)]

    run.precompile = precompile
    return run


MAX_GAIN_SAMPLES = 10_000  # sampled gain sets of a sweep (each one multiplies every cell)
CHUNK_DIR = "chunks"  # DIR/chunks/<fingerprint>/: the chunk cache of one sweep
# what a damaged npz or JSON file raises on reading (truncated, overwritten, wrong shapes)
DAMAGED_FILE_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


def _chunk_path(cache: Path, c: str, g: str, cell: str, start: int) -> Path:
    """The chunk file of realisations from `start` of cell `cell` (SweepSpec.cell_name)."""
    return cache / c / g / f"{cell}_{start:08d}.npz"


_CHUNK_NAME = re.compile(r".+_\d{8}\.npz")  # _chunk_path's file names
_PART_NAME = re.compile(r"p\d+\.json")  # a part manifest's (PARTS_DIR)


def _remove_cache(cache: Path, warnings: list[str], edited: str = "left in place") -> None:
    """Delete the files run_sweep wrote into the chunk cache `cache`: the chunks its manifest
    (and its part manifests) list that still hold their recorded bytes, those manifests,
    temporaries; then the folders that leaves empty. Nothing else: a file of another name or
    of other bytes (a user's, or a chunk edited since: a line in `warnings`), the folders
    holding it and symbolic links stay (docs/run_directories.md). A cache whose manifest
    cannot be read is left as it is (its chunks are overwritten by name when recomputed)."""
    from coaxjax.rundir import file_digest, is_temporary

    try:
        manifest = _read_manifest(cache / "manifest.json", cache.name)
    except ValueError:
        return
    listed = dict(manifest["chunks"])
    parts = []  # the part manifests of this sweep (coaxjax.distributed), not a user's p1.json
    for part in sorted((cache / PARTS_DIR).glob("p*.json")):
        if not _PART_NAME.fullmatch(part.name):
            continue
        try:
            listed |= _read_part(part, cache.name)
        except ValueError:
            continue
        parts.append(part)
    for rel, digest in listed.items():
        path = cache / rel
        if path.is_symlink() or not path.is_file() or not path.resolve().is_relative_to(cache):
            continue
        if file_digest(path) == digest:
            path.unlink()
        else:
            warnings.append(f"{path}: a chunk of the replaced run, edited since (its sha256 "
                            f"differs): {edited}")  # fmt: skip
    for path in [*parts, cache / "manifest.json"]:
        path.unlink(missing_ok=True)
    for root, dirs, files in os.walk(cache, topdown=False):  # never follows a symlink
        here = Path(root)
        for name in files:
            if is_temporary(here / name) and not (here / name).is_symlink():
                (here / name).unlink()
        for name in dirs:
            d = here / name
            if not d.is_symlink() and not any(d.iterdir()):
                d.rmdir()
    if cache.is_dir() and not cache.is_symlink() and not any(cache.iterdir()):
        cache.rmdir()


def _read_manifest(path: Path, fingerprint: str) -> dict[str, Any]:
    """The chunk manifest {fingerprint, chunk_size, source, chunks: {relative path: sha256}};
    ValueError when it is not what run_sweep wrote."""
    try:
        m = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"unreadable ({type(err).__name__})") from None
    ok = (
        isinstance(m, dict)
        and m.get("fingerprint") == fingerprint
        and isinstance(m.get("chunk_size"), int)
        and m["chunk_size"] >= 1
        and isinstance(m.get("chunks"), dict)
        and all(isinstance(v, str) for v in m["chunks"].values())
    )
    if not ok:
        raise ValueError("not a chunk manifest of this sweep")
    return m


def _check_chunk_folder(out: Path) -> None:
    """ConfigError where DIR/chunks is a symbolic link or not a folder (checked before the run
    directory is touched: the chunks are written and deleted only inside DIR)."""
    chunks = out / CHUNK_DIR
    if chunks.is_symlink() or (chunks.exists() and not chunks.is_dir()):
        raise ConfigError("--out", "", f"{chunks} is a symbolic link or not a folder: coaxjax "
                          "writes and deletes its chunks only inside DIR; remove it")  # fmt: skip


def _prepare_cache(spec: SweepSpec, cache: Path, continued: bool,
                   warnings: list[str]) -> dict[str, Any]:  # fmt: skip
    """The chunk manifest to continue: this sweep's cache when the run continues (a damaged
    manifest: the cache starts over, with a warning), else a fresh one (a cache of this
    fingerprint left by a replaced run is removed first)."""
    manifest_path = cache / "manifest.json"
    fp = spec.fingerprint()
    if continued and manifest_path.exists():
        try:
            return _read_manifest(manifest_path, fp)
        except ValueError as err:
            warnings.append(f"{manifest_path}: damaged chunk manifest ({err}); every chunk of "
                            "this sweep is recomputed")  # fmt: skip
    if cache.exists():  # this sweep's own cache, started over: its chunks are computed again
        _remove_cache(cache, warnings, "computed again over it")
    return {"fingerprint": fp, "chunk_size": spec.chunk_size, "source": spec.source,
            "chunks": {}}  # fmt: skip


def run_sweep(
    sweep: str | Path,
    out: str | Path,
    realisations: int | None = None,
    chunk_size: int | None = None,
    resume: bool = False,
    progress: bool = True,
    max_chunks: int | None = None,
    overwrite: bool = False,
    group: ProcessGroup = SINGLE,
) -> dict[str, Any]:
    """Run (or resume) a sweep and write results.nc, summary.{csv,md,json} and figures.

    `out` is locked for the whole run (a second run into it is refused); a directory holding
    another run is refused unless `resume` (continue this sweep's chunks) or `overwrite`
    (start over; the old results stay until the new ones are complete). Chunks are checked
    against their sha256 in the manifest; a damaged one is recomputed (listed in "warnings").
    `max_chunks` stops after computing that many chunks (used to test interruption).
    `group` (coaxjax.distributed, docs/distributed.md): one process of a multi-process run;
    every process computes its share of the chunks into the shared `out`, process 0 holds the
    lock and assembles the outputs once all chunks exist.
    """
    from coaxjax.rundir import check_out
    from coaxjax.studies import open_run

    spec = load_sweep(sweep, realisations)
    if chunk_size is not None:
        spec = dataclasses.replace(spec, chunk_size=chunk_size)
    if resume and overwrite:
        raise ConfigError("--overwrite", "", "cannot be combined with --resume (one continues "
                          "the run in --out, the other replaces it)")  # fmt: skip
    out = check_out(out)
    if not group.is_main:
        return _run_worker_process(spec, out, progress, max_chunks, group)
    request = {"sweep": spec.source, "fingerprint": spec.fingerprint()}
    try:
        _check_chunk_folder(out)
        with open_run(out, "sweep", request, resume=resume, overwrite=overwrite,
                      unrecorded=(CHUNK_DIR,)) as run:  # fmt: skip
            return _run_locked(spec, run, progress, max_chunks, group)
    except BaseException as err:  # the other processes wait for "ok" or this error
        from coaxjax import distributed

        why = str(err) if isinstance(err, ConfigError) else f"{type(err).__name__}: {err}"
        distributed.publish(group, PREPARED_KEY, f"error {why}")
        raise


# process 0 publishes "ok <fingerprint>" or "error <message>" under this key once the run
# directory is prepared; the other processes wait for it (and compare the fingerprints)
PREPARED_KEY = "coaxjax/sweep/prepared"


def _run_locked(
    spec: SweepSpec,
    run: Run,
    progress: bool,
    max_chunks: int | None,
    group: ProcessGroup = SINGLE,
) -> dict[str, Any]:
    from coaxjax import distributed, results
    from coaxjax.rundir import file_digest

    out, warnings = run.out, run.warnings
    cache = out / CHUNK_DIR / spec.fingerprint()
    manifest_path = cache / "manifest.json"
    manifest = _prepare_cache(spec, cache, run.continued, warnings)
    spec = dataclasses.replace(spec, chunk_size=int(manifest["chunk_size"]))
    _merge_parts(cache, manifest, spec.fingerprint(), warnings)  # of an interrupted run
    _drop_damaged_chunks(spec, cache, manifest, warnings)
    results.write_json(manifest_path, manifest)
    # the other processes wait for this preparation (run_sweep publishes an error instead)
    distributed.publish(group, PREPARED_KEY, f"ok {spec.fingerprint()}")

    todo = pending_chunks(spec, manifest)
    mine = [todo[i] for i in distributed.assign_chunks(_chunk_sizes(spec, todo), group.count)[0]]
    n_dev = local_mesh().size * group.count

    def record(path: Path) -> None:
        manifest["chunks"][path.relative_to(cache).as_posix()] = file_digest(path)
        results.write_json(manifest_path, manifest)

    t_start = time.perf_counter()
    computed = _compute_chunks(spec, cache, mine, record, progress, max_chunks, group)
    distributed.barrier(group, f"coaxjax/sweep/{spec.fingerprint()}/computed")
    wall = time.perf_counter() - t_start
    if group.count > 1:  # the other processes' chunks, from their part manifests
        _merge_parts(cache, manifest, spec.fingerprint(), warnings)
        results.write_json(manifest_path, manifest)
    remaining = len(pending_chunks(spec, manifest))
    if remaining or computed < len(mine):
        return {
            "command": "sweep",
            "complete": False,
            "chunks_left": remaining,
            "warnings": warnings,
            "message": f"coaxjax sweep: stopped with {remaining} chunks left; --resume",
        }
    C, N = spec.chunk_size, spec.realisations
    done_reals = sum(min(s + C, N) - s for (_, _, _, s) in todo)
    steps_per_real = spec.scenario.n_steps
    ds = assemble(spec, cache)
    summary = write_outputs(spec, ds, out)
    summary |= {
        "command": "sweep",
        "complete": True,
        "fingerprint": spec.fingerprint(),
        "units": UNITS,
        "wall_time_s": wall,
        "realisations_computed": done_reals,
        "realisation_steps_per_s": done_reals * steps_per_real / wall if done_reals else None,
        "devices": n_dev,
        "processes": group.count,
        "message": f"coaxjax sweep: {spec.name} done in {wall:.1f} s; results in {out}",
    }
    for other in sorted((out / CHUNK_DIR).iterdir()):  # of the replaced run: superseded now
        # only a chunk cache of this tool (a folder named by its manifest's fingerprint)
        if other != cache and _is_chunk_cache(other):
            _remove_cache(other, warnings)
    return run.complete(summary)  # summary.json last, then the replaced run's files go


def _is_chunk_cache(path: Path) -> bool:
    """Whether `path` is a chunk cache this tool wrote: a real folder (not a symbolic link)
    holding a chunk manifest of the fingerprint it is named by (a user's copy of one under
    another name is not)."""
    if not path.is_dir() or path.is_symlink():
        return False
    try:
        _read_manifest(path / "manifest.json", path.name)
    except ValueError:
        return False
    return True


def _run_worker_process(
    spec: SweepSpec, out: Path, progress: bool, max_chunks: int | None, group: ProcessGroup
) -> dict[str, Any]:
    """Process k > 0 of a multi-process sweep: wait for process 0 to prepare `out`, compute
    this process's share of the pending chunks, record their digests in its own part
    manifest (chunks/<fingerprint>/parts/p<k>.json: one writer per file), wait for the
    others. Process 0 merges the parts and assembles the outputs."""
    from coaxjax import distributed, results
    from coaxjax.rundir import file_digest

    status, _, detail = distributed.receive(group, PREPARED_KEY).partition(" ")
    if status != "ok":  # process 0 refused the run directory: the same refusal here
        raise ConfigError(out, "", f"process 0 stopped: {detail}")
    if detail != spec.fingerprint():
        raise ConfigError(
            "--distributed",
            "",
            f"process 0 runs another sweep (fingerprint {detail}, here {spec.fingerprint()}): "
            "give every process the same sweep file, flags and input files",
        )
    cache = out / CHUNK_DIR / spec.fingerprint()
    manifest = _read_manifest(cache / "manifest.json", spec.fingerprint())
    spec = dataclasses.replace(spec, chunk_size=int(manifest["chunk_size"]))
    todo = pending_chunks(spec, manifest)
    share = distributed.assign_chunks(_chunk_sizes(spec, todo), group.count)[group.index]
    mine = [todo[i] for i in share]
    part_path = cache / PARTS_DIR / f"p{group.index:04d}.json"
    part = {"fingerprint": spec.fingerprint(), "chunks": {}}

    def record(path: Path) -> None:
        part["chunks"][path.relative_to(cache).as_posix()] = file_digest(path)
        results.write_json(part_path, part)

    computed = _compute_chunks(spec, cache, mine, record, progress, max_chunks, group)
    distributed.barrier(group, f"coaxjax/sweep/{spec.fingerprint()}/computed")
    return {
        "command": "sweep",
        "complete": computed == len(mine),
        "process": group.index,
        "processes": group.count,
        "chunks_computed": computed,
        "message": f"coaxjax sweep: process {group.index} of {group.count} computed "
        f"{computed} of its {len(mine)} chunks; process 0 writes the results in {out}",
    }


PARTS_DIR = "parts"  # chunks/<fingerprint>/parts/p<k>.json: digests of process k's chunks


def _merge_parts(cache: Path, manifest: dict[str, Any], fp: str, warnings: list[str]) -> None:
    """Move the chunk digests of the part manifests (processes k > 0 of a multi-process run,
    finished or interrupted) into `manifest`, and delete the parts."""
    parts = cache / PARTS_DIR
    for path in sorted(parts.glob("p*.json")) if parts.is_dir() else []:
        try:
            manifest["chunks"].update(_read_part(path, fp))
        except ValueError as err:
            warnings.append(f"{path}: damaged part manifest ({err}); its chunks are recomputed")
        path.unlink(missing_ok=True)
    if parts.is_dir() and not any(parts.iterdir()):
        parts.rmdir()


def _read_part(path: Path, fp: str) -> dict[str, str]:
    """The chunk digests of a part manifest of the sweep `fp`; ValueError if it is not one."""
    try:
        part = json.loads(path.read_text())
        if part.get("fingerprint") != fp or not isinstance(part.get("chunks"), dict):
            raise ValueError("not a part manifest of this sweep")
        return {str(k): str(v) for k, v in part["chunks"].items()}
    except (OSError, UnicodeDecodeError, ValueError, AttributeError) as err:
        raise ValueError(str(err) or type(err).__name__) from None


def _drop_damaged_chunks(
    spec: SweepSpec, cache: Path, manifest: dict[str, Any], warnings: list[str]
) -> None:
    """Check every chunk file against its sha256 in `manifest`: a recorded chunk that changed
    or vanished leaves the manifest (warning); an unrecorded file (written, then killed
    before the manifest) is deleted. Afterwards the manifest lists exactly the intact chunks."""
    from coaxjax.rundir import file_digest

    for c, g, j, s in _all_chunks(spec):
        path = _chunk_path(cache, c, g.name, spec.cell_name(j), s)
        rel = path.relative_to(cache).as_posix()
        digest = manifest["chunks"].get(rel)
        if path.is_file() and digest is not None and file_digest(path) == digest:
            continue  # finished and intact
        if digest is not None:  # recorded, but changed or removed since
            warnings.append(f"{path}: damaged or missing chunk (sha256 differs from the "
                            "manifest); recomputed")  # fmt: skip
            del manifest["chunks"][rel]
        path.unlink(missing_ok=True)


def _all_chunks(spec: SweepSpec) -> list[tuple[str, GainSet, int, int]]:
    """Every chunk (controller, gain set, cell index into spec.grid, first realisation), in run
    order: controller-major, so that one controller's chunks are consecutive (one
    compilation), and the cells of the same realisations next to each other (they run as one
    call)."""
    return [(c, g, j, s) for c in spec.controllers for g in spec.gain_sets
            for s in range(0, spec.realisations, spec.chunk_size)
            for j in range(len(spec.grid))]  # fmt: skip


def pending_chunks(
    spec: SweepSpec, manifest: dict[str, Any]
) -> list[tuple[str, GainSet, int, int]]:
    """The chunks the manifest does not record (after `_drop_damaged_chunks`: those to compute)."""
    cache = Path(".")
    return [t for t in _all_chunks(spec)
            if _chunk_path(cache, t[0], t[1].name, spec.cell_name(t[2]), t[3]).as_posix()
            not in manifest["chunks"]]  # fmt: skip


def _chunk_sizes(spec: SweepSpec, chunks: list) -> list[int]:
    """Realisations per chunk (the last chunk of a cell may be short): the work to balance."""
    return [min(s + spec.chunk_size, spec.realisations) - s for (_, _, _, s) in chunks]


def _compute_chunks(
    spec: SweepSpec,
    cache: Path,
    todo: list[tuple[str, GainSet, int, int]],
    record,
    progress: bool,
    max_chunks: int | None,
    group: ProcessGroup = SINGLE,
) -> int:
    """Compute the chunks `todo` on the local devices, writing each atomically and calling
    `record(path)` after it; returns the number computed (< len(todo) when `max_chunks`)."""
    from tqdm.auto import tqdm

    from coaxjax import results
    from coaxjax.worker import call_interruptibly, in_background

    mesh = local_mesh()
    n_dev = mesh.size
    C, N = spec.chunk_size, spec.realisations
    # up to `per_call` chunks of one controller, gain set and first realisation (the same
    # realisations in different cells) run as the lanes of one call, the intensity and wind
    # one per lane: as many lanes as one cache-sized pass per device holds (rollout.LANE_CHUNK),
    # instead of one narrow call per cell
    block = n_dev * LANE_BLOCK
    n_cells = len(spec.grid)
    per_call = max(1, min(n_cells, lane_chunk() * n_dev // -(-C // block * block)))
    # as few calls as that allows, equally filled (10 cells at 8 per call: two calls of 5, not
    # 8 + 2 padded to 8)
    per_call = -(-n_cells // -(-n_cells // per_call))
    groups = _call_groups(todo, per_call)
    # compiled lane count (one program for every call): the largest group's realisations,
    # rounded up to a multiple of LANE_BLOCK per device, so that every realisation runs in
    # full-width vector code whatever the chunk size or device count (bitwise invariance)
    widest = max((sum(_chunk_sizes(spec, m)) for m in groups), default=1)
    lanes = -(-widest // block) * block
    n_todo = sum(_chunk_sizes(spec, todo))
    desc = f"sweep {spec.name}" + (f" [{group.index}/{group.count}]" if group.count > 1 else "")
    bar = tqdm(total=n_todo, unit="real", desc=desc, disable=not progress, smoothing=0.1)
    gains_cache: dict[tuple[str, str], Any] = {}

    def gains_of(c: str, g: GainSet):
        if (c, g.name) not in gains_cache:
            gains_cache[(c, g.name)] = gains_for(spec, g, c)
        return gains_cache[(c, g.name)]

    def prepare(c: str, g: GainSet):
        fn = make_cell_fn(spec, c, mesh)
        fn.precompile(gains_of(c, g), lanes)
        return fn

    # compile the next controller in a background thread while this one computes: XLA's
    # compiler runs on one core, so a serial compile leaves the other cores idle; the first two
    # compile together (nothing computes yet)
    first_of = {}
    for c, g, _, _ in todo:
        first_of.setdefault(c, g)
    order = list(first_of) if max_chunks != 0 else []
    pending = {c: in_background(prepare, c, first_of[c]) for c in order[:2]}
    fns: dict[str, Any] = {}
    computed = 0
    try:  # the bar is closed (its line ended) whatever stops the loop, Ctrl-C included
        for members in groups:
            if max_chunks is not None:
                if computed >= max_chunks:
                    break
                members = members[: max_chunks - computed]
            c, g = members[0][0], members[0][1]
            if c not in fns:
                fns = {c: pending.pop(c)()}  # one compiled controller at a time (plus the next)
                nxt = order.index(c) + 1
                if nxt < len(order) and order[nxt] not in pending:
                    pending[order[nxt]] = in_background(prepare, order[nxt], first_of[order[nxt]])
            cells = [(j, np.arange(s, min(s + C, N), dtype=np.uint32)) for _, _, j, s in members]
            # in a worker thread, so that Ctrl-C stops the run at once (coaxjax.worker)
            out = call_interruptibly(fns[c], gains_of(c, g), cells, lanes)
            for (_, _, j, s), m in zip(members, out, strict=True):
                stop = min(s + C, N)
                path = _chunk_path(cache, c, g.name, spec.cell_name(j), s)
                results.write_npz(path, **m)
                record(path)
                computed += 1
                bar.update(stop - s)
    finally:
        bar.close()
    return computed


def _call_groups(
    todo: list[tuple[str, GainSet, int, int]], per_call: int
) -> list[list[tuple[str, GainSet, int, int]]]:
    """The chunks `todo` (run order) grouped into calls: chunks of the same controller, gain
    set and first realisation (the same realisation indices at different intensities), at
    most `per_call` per group, the groups in the order of their first chunk."""
    buckets: dict[tuple[str, str, int], list] = {}
    for t in todo:
        buckets.setdefault((t[0], t[1].name, t[3]), []).append(t)
    return [b[i : i + per_call] for b in buckets.values() for i in range(0, len(b), per_call)]


def assemble(spec: SweepSpec, cache: Path):
    """Gather every chunk of the cache DIR/chunks/<fingerprint> into an xarray Dataset
    controller x intensity x gain_set x realisation, or controller x mean_wind x intensity x
    gain_set x realisation for a mean wind x intensity grid (failed realisations: NaN metrics,
    failed = 1; cells not flown (coordinate taylor_holds false): NaN metrics, failed = 0). A
    chunk that cannot be read raises ConfigError naming it."""
    import xarray as xr

    import coaxjax

    C, N = spec.chunk_size, spec.realisations
    grid = bool(spec.mean_winds)
    lead = (len(spec.mean_winds),) if grid else ()
    shape = (len(spec.controllers), *lead, len(spec.intensities), len(spec.gain_sets), N)
    arrays = {k: np.full(shape, np.nan, np.float32) for k in METRIC_KEYS if k != "failed"}
    failed = np.zeros(shape, np.int8)
    for a, c in enumerate(spec.controllers):
        for b, g in enumerate(spec.gain_sets):
            for j, (i, k, _) in enumerate(spec.grid):
                at = (a, *((k,) if grid else ()), i, b)
                for s in range(0, N, C):
                    path = _chunk_path(cache, c, g.name, spec.cell_name(j), s)
                    try:
                        with np.load(path) as z:
                            f = z["failed"].astype(bool)
                            failed[(*at, slice(s, s + f.size))] = f
                            for key in arrays:
                                v = z[key].astype(np.float32)
                                if key != "failure_time":
                                    v = np.where(f, np.nan, v)
                                arrays[key][(*at, slice(s, s + f.size))] = v
                    except DAMAGED_FILE_ERRORS as err:
                        why = f"damaged chunk ({type(err).__name__}); --resume recomputes it"
                        raise ConfigError(path, "", why) from None
    dims = ("controller", *(("mean_wind",) if grid else ()), "intensity", "gain_set",
            "realisation")  # fmt: skip
    data = {k: (dims, v) for k, v in arrays.items()}
    data["failed"] = (dims, failed)
    coords = {
        "controller": list(spec.controllers),
        "intensity": np.asarray(spec.intensities, np.float64),
        "intensity_label": ("intensity", list(spec.intensity_labels)),
        "gain_set": [g.name for g in spec.gain_sets],
        "realisation": np.arange(N),
    }
    if grid:  # the mean wind speed [m/s] at the vehicle is a dimension of its own
        coords["mean_wind"] = np.asarray(spec.mean_winds, np.float64)
        coords["taylor_holds"] = (("mean_wind", "intensity"), spec.taylor_holds())
    else:  # the mean wind speed [m/s] at the vehicle of each intensity's cell
        coords["mean_wind"] = ("intensity", [math.hypot(*sc.mean_wind) for _, _, sc in spec.grid])
    ds = xr.Dataset(
        data,
        coords=coords,
        attrs={
            "config": json.dumps(spec.to_dict(), default=str),
            "seed": spec.seed,
            "gust": spec.gust,
            "coaxjax_version": coaxjax.__version__,
            "jax_version": jax.__version__,
            "fingerprint": spec.fingerprint(),
        },
    )

    for k in METRIC_KEYS:
        ds[k].attrs["units"] = UNITS[k]
    return ds


def wind_slices(ds) -> list[tuple[float | None, Any]]:
    """[(mean wind [m/s] or None, a 1-D Dataset over the intensities flown in it)]: one entry,
    the whole Dataset, for a 1-D sweep; one per mean wind of a grid, with only the cells where
    Taylor's hypothesis holds (an ascending prefix of the intensities)."""
    if "mean_wind" not in ds.dims:
        return [(None, ds)]
    return [(float(w), ds.isel(mean_wind=k, intensity=np.flatnonzero(ds.taylor_holds.values[k])))
            for k, w in enumerate(ds.mean_wind.values)]  # fmt: skip


def cell_statistics(ds, metric: str, **kw) -> list[dict[str, Any]]:
    """stats.summarize for every (controller, intensity, gain_set) cell of `metric`."""
    from coaxjax import stats

    rows = []
    for c in ds.controller.values:
        for j, x in enumerate(ds.intensity.values):
            for g in ds.gain_set.values:
                sel = dict(controller=c, gain_set=g)
                v = ds[metric].sel(**sel).isel(intensity=j).values
                f = ds["failed"].sel(**sel).isel(intensity=j).values.astype(bool)
                rows.append({"controller": str(c), "intensity": float(x), "gain_set": str(g),
                             "metric": metric} | stats.summarize(v, f, **kw))  # fmt: skip
    return rows


def tolerance_envelope(ds, metric: str, threshold: float, probability: float) -> dict:
    """Largest swept intensity up to which each (controller, gain set) keeps P(metric <=
    threshold) >= probability at every intensity (failures count as exceeding)."""
    env: dict[str, dict[str, float | None]] = {}
    for c in ds.controller.values:
        env[str(c)] = {}
        for g in ds.gain_set.values:
            best = None
            for j, x in enumerate(ds.intensity.values):
                v = ds[metric].sel(controller=c, gain_set=g).isel(intensity=j).values
                ok = np.isfinite(v) & (v <= threshold)
                if ok.mean() >= probability:
                    best = float(x)
                else:
                    break
            env[str(c)][str(g)] = best
    return env


def failure_onsets(ds) -> dict[str, dict[str, dict[str, Any]]]:
    """stats.failure_onset of every (controller, gain set): the largest intensity with
    P(failure) <= 1 %, with its interval."""
    from coaxjax import stats

    x = ds.intensity.values
    return {str(c): {str(g): stats.failure_onset(
        x, ds["failed"].sel(controller=c, gain_set=g).values.astype(bool))
        for g in ds.gain_set.values} for c in ds.controller.values}  # fmt: skip


def onset_text(o: dict[str, Any]) -> str:
    """A failure onset as summary.md shows it: 'x [lower, upper]', '>=' at the grid's top,
    '< first' below its first intensity, '-' for a bound the grid cannot give."""
    if o["at_most"]:
        return "below the grid (fails at its first intensity)"
    up = "-" if o["upper"] is None else f"{o['upper']:.3g}"
    up = f">= {up}" if o["at_least"] else up
    lo = "-" if o["lower"] is None else f"{o['lower']:.3g}"
    point = f">= {o['intensity']:.3g}" if o["at_least"] and o["intensity"] == o["upper"] else (
        f"{o['intensity']:.3g}")  # fmt: skip
    return f"{point} [{lo}, {up}]"


def _at_least(value: float | None, intensities: Any) -> str | None:
    """The envelope cell of summary.md: '>= x' where x is the grid's top (a lower bound)."""
    if value is None or not len(intensities) or value < max(intensities):
        return value
    return f">= {value:g}"


def write_outputs(spec: SweepSpec, ds, out: Path) -> dict[str, Any]:
    """results.nc, summary.csv, summary.md and the figures; returns the summary dict. A mean
    wind x intensity grid has the statistics, envelope and failure onset of every mean wind
    (over the intensities flown in it) and the wind maps as figures."""
    from coaxjax import results, stats
    from coaxjax.plots import sweep as sweep_plots
    from coaxjax.stats import SUMMARY_FIELDS

    with results.atomic_path(out / "results.nc") as tmp:
        ds.to_netcdf(tmp, engine="scipy")
    grid = bool(spec.mean_winds)
    slices = [(w, sub) for w, sub in wind_slices(ds) if sub.sizes["intensity"]]
    shown = summary_metrics(spec.scenario.estimated)
    rows = [({"mean_wind": w} if grid else {}) | r for m in shown for w, sub in slices
            for r in cell_statistics(sub, m, seed=spec.seed)]  # fmt: skip
    lead = ["controller", *(["mean_wind"] if grid else []), "intensity", "gain_set", "metric"]
    header = [*lead, *SUMMARY_FIELDS]
    results.write_csv(out / "summary.csv", header, [[r[h] for h in header] for r in rows])
    envs = {w: tolerance_envelope(sub, spec.envelope_metric, spec.envelope_threshold,
                                  spec.envelope_probability) for w, sub in slices}  # fmt: skip
    onsets_of = {w: failure_onsets(sub) for w, sub in slices}
    tops = {w: float(sub.intensity.values.max()) for w, sub in slices}  # top flown intensity
    winds = [w for w, _ in slices]  # None for a 1-D sweep
    per_wind = [(c, g.name, w) for c in spec.controllers for g in spec.gain_sets for w in winds]
    md = [f"# Sweep `{spec.name}`\n", spec.description + "\n" if spec.description else "",
          f"{spec.realisations} realisations per cell, gust `{spec.gust}`, seed {spec.seed}, "
          f"scenario `{spec.scenario.name}` ({spec.scenario.duration:g} s).\n"]  # fmt: skip
    if grid:
        md.append(
            f"\nMean wind x intensity grid: {len(spec.mean_winds)} mean winds [m/s at the "
            f"vehicle] x {len(spec.intensities)} intensities; {len(spec.grid)} cells flown, "
            "the others ('-') not: Taylor's hypothesis fails there (V < 3 sigma_u).\n"
        )
    cell = {(r["metric"], r["controller"], r["gain_set"], r.get("mean_wind"), r["intensity"]): r
            for r in rows}  # fmt: skip
    wind_col = ["mean wind [m/s]"] if grid else []
    for m in shown:
        scale, unit = display_unit(m)  # efforts in mN m, as the README (CSV/JSON stay in N m)
        md.append(f"\n## {m} [{unit}] (mean [95% CI], failure rate)\n\n")
        head = ["controller", "gain set", *wind_col, *spec.intensity_labels]
        body = []
        for c, g, w in per_wind:
            texts = []
            for x in spec.intensities:
                r = cell.get((m, c, g, w, x))
                texts.append(
                    "-"
                    if r is None
                    else f"{scale * r['mean']:.3g} [{scale * r['ci_low']:.3g}, "
                    f"{scale * r['ci_high']:.3g}] {100 * r['failure_rate']:.0f}%"
                )
            body.append([c, g, *([f"{w:g}"] if grid else []), *texts])
        md.append(results.markdown_table(head, body))
    by_law = [(c, w) for c in spec.controllers for w in winds]
    md.append(
        f"\n## Gust-tolerance envelope [m/s]\n\nLargest intensity at which "
        f"P({spec.envelope_metric} <= {spec.envelope_threshold:g} "
        f"{UNITS[spec.envelope_metric]}) >= {spec.envelope_probability:g}:\n\n"
    )
    md.append(results.markdown_table(
        ["controller", *wind_col, *[g.name for g in spec.gain_sets]],
        [[c, *([f"{w:g}"] if grid else []),
          *[_at_least(envs[w][c][g.name], [tops[w]]) for g in spec.gain_sets]]
         for c, w in by_law],
    ))  # fmt: skip
    top_of = "the top intensity flown in that wind" if grid else "the grid's top intensity"
    md.append(
        f"\n'>= x': {top_of} passed, so x is a lower bound, not the envelope "
        "(`coaxjax envelope` searches for it).\n"
    )
    md.append(
        f"\n## Failure onset [m/s]\n\nLargest intensity at which P(failure) <= "
        f"{100 * stats.MAX_FAILURE_RATE:g} % (failure: the scenario's attitude or position "
        "limit, or a non-finite state), with its 95 % interval [demonstrated at every intensity "
        "up to it (Wilson lower bound), not ruled out (upper bound)]; '>=': at "
        f"{top_of}, so a lower bound; '-': the grid cannot bound it (too few realisations, or "
        "failures from the first intensity):\n\n"
    )
    md.append(results.markdown_table(
        ["controller", *wind_col, *[g.name for g in spec.gain_sets]],
        [[c, *([f"{w:g}"] if grid else []),
          *[onset_text(onsets_of[w][c][g.name]) for g in spec.gain_sets]] for c, w in by_law],
    ))  # fmt: skip
    if not grid:
        md.append(
            "\nMean winds [m/s at the vehicle] of the intensities: "
            + ", ".join(
                f"{lab}: {w:.3g}"
                for lab, w in zip(spec.intensity_labels, ds.mean_wind.values, strict=True)
            )  # fmt: skip
            + ".\n"
        )
    results.write_text(out / "summary.md", "".join(md))

    def per(table: dict) -> dict:  # controller -> gain set -> value (1-D) or [value per wind]
        if not grid:
            return table[None]
        return {c: {g.name: [table[w][c][g.name] if w in table else None
                             for w in spec.mean_winds] for g in spec.gain_sets}
                for c in spec.controllers}  # fmt: skip

    edge = {w: {c: {g: v is not None and v >= tops[w] for g, v in e.items()}
                for c, e in env.items()} for w, env in envs.items()}  # fmt: skip
    if grid:
        figures = sweep_plots.wind_map_figures(ds, spec, out)
        flown = {(k, i): sc for i, k, sc in spec.grid}  # the cells' own scenarios
        per_cell = [[flown[k, i].turbulence() if (k, i) in flown else None
                     for i in range(len(spec.intensities))]
                    for k in range(len(spec.mean_winds))]  # fmt: skip
        turbulence = spec.scenario.turbulence() | {"per_cell": per_cell}
    else:
        figures = sweep_plots.sweep_figures(ds, rows, envs[None], spec, out, onsets_of[None],
                                            shown)  # fmt: skip
        # the scenario's own intensity, and per swept intensity in the wind of that intensity
        turbulence = spec.scenario.turbulence() | {
            "per_intensity": [spec.scenario.turbulence(x) for x in spec.intensities]
        }
    summary = {
        "sweep": spec.to_dict(),
        "turbulence": turbulence,
        "cells": rows,
        "envelope": {
            "metric": spec.envelope_metric,
            "threshold": spec.envelope_threshold,
            "probability": spec.envelope_probability,
            "intensity": per(envs),
            # the top intensity flown passed: the value is a lower bound (coaxjax envelope)
            "at_grid_edge": per(edge),
        },
        "failure_onset": {
            "max_failure_rate": stats.MAX_FAILURE_RATE,
            "level": 0.95,
            # controller -> gain set -> stats.failure_onset (a list over the mean winds of a
            # grid, None for a wind in which no intensity is flown)
            "intensity": per(onsets_of),
        },
        "files": ["results.nc", "summary.csv", "summary.md", *[f.name for f in figures]],
    }
    if grid:  # which cells are flown: [mean wind][intensity]
        summary["grid"] = {"mean_winds": list(spec.mean_winds),
                           "intensities": list(spec.intensities),
                           "taylor_holds": spec.taylor_holds().tolist()}  # fmt: skip
    return summary


def load_results(out: str | Path):
    """Open DIR/results.nc as an xarray Dataset (loaded into memory)."""
    import xarray as xr

    with xr.open_dataset(Path(out) / "results.nc", engine="scipy") as ds:
        return ds.load()


def failure_summary(ds) -> Mapping[str, Any]:
    """Failure rate per controller and intensity (all gain sets pooled)."""
    f = ds["failed"].astype(float).mean(dim=("gain_set", "realisation"))
    return {str(c): f.sel(controller=c).values.tolist() for c in ds.controller.values}
