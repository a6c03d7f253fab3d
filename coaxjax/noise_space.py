"""The standard-normal noise space of a scenario's turbulence, for searches over gust
realisations (rare-event estimation, worst-case search).

A sweep draws each turbulence realisation from its PRNG key (coaxjax/gusts/turbulence.py):
x_0 ~ N(0, I) and one N(0, I) vector per gust step. Here the same realisation is the array
xi (n_blocks + 1, n_noise) of those normals (row 0: x_0, row b + 1: gust step b), so a search
can move in the space where the prior is N(0, I):

  shape = gust_noise_shape(scenario)              # (n_blocks + 1, n_noise)
  xi = gust_normals(scenario, keys)               # (N, *shape): what the keys would draw
  batch = make_batch_rollout(scenario, law, gust_model=make_noise_driven_gust(scenario))
  m = batch(gains, keys, intensity, gust_inputs=xi)   # = batch(gains, keys, intensity)

n_blocks is the number of gust steps of one flight (burn-in and duration, `scenario.gust_dt`
each), n_noise the filter order (5 Dryden, 8 von Karman). The keys still seed the rest of the
loop (the realistic loop's sensor noise); with xi = gust_normals(scenario, keys) the metrics are
the key-driven ones bit for bit (tests/test_noise_space.py).

A scenario file replays one realisation with `[gust] noise_file = "xi.npy"` (`replayed_gust`;
`coaxjax worst-case --gust dryden` writes such files, docs/stress.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from coaxjax.config import Scenario
from coaxjax.gusts import TURBULENCE
from coaxjax.gusts import turbulence as _turbulence
from coaxjax.gusts.base import GustModel
from coaxjax.validation import ConfigError


def _gust_options(scenario: Scenario) -> dict:
    # as the rollout builds the scenario's gust (rollout._make_lane_loop)
    return {"altitude": scenario.path.altitude, **dict(scenario.gust_options)}


def _check_turbulence(scenario: Scenario) -> None:
    if scenario.gust not in TURBULENCE:
        raise ConfigError(
            "scenario",
            "gust.model",
            f"{scenario.gust} has no standard-normal noise space (allowed: "
            f"{', '.join(TURBULENCE)})",
        )


def n_gust_blocks(scenario: Scenario) -> int:
    """Gust steps of one flight: (burn-in + duration) / gust_dt (the rollout's gust blocks)."""
    return (scenario.n_burn_steps + scenario.n_steps) // scenario.gust_every


def gust_noise_shape(scenario: Scenario) -> tuple[int, int]:
    """(n_blocks + 1, n_noise): the shape of one realisation's xi (module docstring)."""
    _check_turbulence(scenario)
    return n_gust_blocks(scenario) + 1, _turbulence.noise_size(scenario.gust)


def make_noise_driven_gust(
    scenario: Scenario, winds: tuple[Scenario, ...] | None = None
) -> GustModel:
    """The scenario's turbulence model driven by xi (`turbulence.noise_driven`), sampled at the
    rollout's gust step: init(xi (n_blocks + 1, n_noise), intensity), for the rollout's
    `gust_model=` override. With winds (K > 1 pinned scenarios, as the rollout's `winds=`):
    each lane's filter is that of its wind (`turbulence.tabulated`, driven), init(xi,
    (intensity, wind index))."""
    _check_turbulence(scenario)
    dt = scenario.gust_every * scenario.control_dt
    if winds is None or len(winds) == 1:
        return _turbulence.noise_driven(scenario.gust, dt=dt, **_gust_options(scenario))
    cells = [{"airspeed": None, "altitude": None, **_gust_options(c)} for c in winds]
    return _turbulence.tabulated(scenario.gust, dt, cells, driven=True)


def replayed_gust(scenario: Scenario) -> GustModel:
    """The scenario's turbulence flying the one realisation of its `[gust] noise_file` (xi
    (n_blocks + 1, n_noise), shape checked by `config.check_noise_file`) on every lane: the
    noise-driven model with init(key, intensity) = init(xi, intensity), the key unused (the
    rest of the loop, e.g. the realistic loop's sensor noise, still draws from it). The
    rollout builds it in place of the key-driven model (a `gust_model=` override wins)."""
    import numpy as np

    xi = jnp.asarray(np.load(scenario.gust_noise_file, allow_pickle=False))
    driven = make_noise_driven_gust(scenario)
    return GustModel(lambda key, intensity: driven.init(xi, intensity), driven.step, True)


def gust_normals(scenario: Scenario, keys: jax.Array) -> jax.Array:
    """(N, n_blocks + 1, n_noise) float: the normals the scenario's key-driven turbulence draws
    from each of the keys (N,) (`realisation_keys`), so a search can start from the
    realisations a sweep would fly."""
    n_rows, n = gust_noise_shape(scenario)
    one = lambda k: _turbulence.key_normals(k, n_rows - 1, n)  # noqa: E731
    return jax.vmap(one)(jnp.asarray(keys))
