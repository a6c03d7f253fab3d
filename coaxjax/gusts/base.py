"""Gust model interface: `GustModel(init, step)`, one realisation at a time.

A factory closes over the fixed settings (time step, airspeed, altitude, length scales) and
returns:
  init(key, intensity) -> state      key: PRNG key; intensity: () float (sigma [m/s] for Dryden
                                     and von Karman, V_m [m/s] for 1-cosine, amplitude for
                                     sinusoid/step); the key lives in the state
  step(state) -> (wind, state)       wind: (3,) gust velocity (u, v, w) [m/s], inertial axes
                                     x, y, z, sampled at the factory's dt
Both are pure and jittable; vmap over keys and intensities for batches.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class GustModel(NamedTuple):
    """A pure gust generator (see module docstring).

    lane_minor: True if `step` also takes a state of N realisations whose leaves carry a
    trailing lane axis (x (5, N), key (N,), ...) and returns wind (3, N), as the rollout's
    lane-minor loop holds it; otherwise the loop maps `step` over the lanes with vmap.
    """

    init: Callable[[Any, Any], Any]
    step: Callable[[Any], tuple[jnp.ndarray, Any]]
    lane_minor: bool = False


class LaneSelectState(NamedTuple):
    """State of `lane_select`: index () int32 (or (N,)) of the lane's model; inner: the state
    of the models (one structure for all)."""

    index: Any
    inner: Any


def lane_select(models: tuple[GustModel, ...]) -> GustModel:
    """K gust models of one state structure (the same model at K airspeeds) as one model whose
    lane input chooses the model per lane: init(key, (intensity, index)) with index () int in
    [0, K); step -> the chosen model's (wind, state).

    Every model steps and `jnp.where` keeps the lane's own: the lane's numbers are those of its
    model alone, bit for bit (each model's arithmetic is unchanged; only a selection follows).
    Non-float leaves (PRNG keys, step counters) must agree between the models and are taken
    from the first. Cost: K steps per gust sample.
    """
    if len(models) == 1:
        return models[0]

    def pick(index, results):
        def leaf(*xs):
            if not jnp.issubdtype(xs[0].dtype, jnp.inexact):
                return xs[0]
            out = xs[0]
            for k in range(1, len(xs)):
                out = jnp.where(index == k, xs[k], out)
            return out

        return jax.tree.map(leaf, *results)

    def init(key: Any, lane: Any) -> LaneSelectState:
        intensity, index = lane
        index = jnp.asarray(index, jnp.int32)
        return LaneSelectState(index, pick(index, [m.init(key, intensity) for m in models]))

    def step(state: LaneSelectState):
        wind, inner = pick(state.index, [m.step(state.inner) for m in models])
        return wind, LaneSelectState(state.index, inner)

    return GustModel(init, step, lane_minor=all(m.lane_minor for m in models))
