"""Closed-loop stages as (init, step) pairs, composed like `optax.chain`.

A `Stage` is a NamedTuple of two pure functions (optax's GradientTransformation shape):

  init(gains, key, intensity) -> state     one realisation's stage state (any pytree; the loop
                                           maps it over the lanes, so its leaves get a last
                                           lane axis N)
  step(bus, state) -> (bus, state)         one control period on lane-minor signals
  block(state) -> state                    optional: once per gust period (every
                                           scenario.gust_every control periods, before them),
                                           for slow processes such as a bias random walk

`bus` is a dict of named signals (leaves (..., N), the lanes last) that each stage reads and
adds to: the loop seeds it with the step index `k`, the time `t`, the true plant state `x`
(12, N) and the held gust `wind` (3, N); guidance adds the references, sensors the raw
measurements, the estimator what the controller sees, the controller its command, the actuator
and the delay what reaches the plant, the plant the next state, the metrics the failure flag.
The signal names a stage reads and writes are listed in its factory's docstring. A stage that a
preset switches off is not in the chain at all (no identity arithmetic), so the `ideal` loop
computes exactly the operations of the idealised loop.

`chain(*stages)` is a Stage whose state is the tuple of the stages' states: adding a stage is
adding an element to that tuple, not editing the middle of the loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

Bus = dict[str, Any]


class Stage(NamedTuple):
    """One stage of the closed loop (see the module docstring for the contract)."""

    init: Callable[[Any, Any, Any], Any]
    step: Callable[[Bus, Any], tuple[Bus, Any]]
    block: Callable[[Any], Any] | None = None


def frame_steps(rate_hz: float, dt: float) -> int:
    """Control periods per frame of a device updated at `rate_hz` (a PWM frame, a position
    fix): round(1 / (rate dt)); ValueError when that frame rate is more than 1 % away from
    `rate_hz` (a frame must be a whole number of control periods), naming the nearest ones."""
    m = max(1, round(1.0 / (rate_hz * dt)))
    if abs(1.0 / (m * dt) - rate_hz) > 0.01 * rate_hz:
        near = sorted({1.0 / (k * dt) for k in (max(1, m - 1), m, m + 1)}, reverse=True)
        raise ValueError(
            f"{rate_hz:g} Hz is not a whole number of {dt:g} s control periods (within 1 %); "
            f"nearest frame rates: {', '.join(f'{r:.4g}' for r in near)} Hz"
        )
    return m


def stateless(step: Callable[[Bus], Bus]) -> Stage:
    """A stage without state from `step(bus) -> bus` (its state is the empty tuple)."""
    return Stage(lambda gains, key, intensity: (), lambda bus, state: (step(bus), state))


def chain(*stages: Stage) -> Stage:
    """Compose stages in order: the bus flows through them, each keeps its own state."""

    def init(gains, key, intensity):
        return tuple(s.init(gains, key, intensity) for s in stages)

    def step(bus: Bus, state: tuple) -> tuple[Bus, tuple]:
        new = []
        for s, st in zip(stages, state, strict=True):
            bus, st = s.step(bus, st)
            new.append(st)
        return bus, tuple(new)

    def block(state: tuple) -> tuple:
        return tuple(
            st if s.block is None else s.block(st) for s, st in zip(stages, state, strict=True)
        )

    return Stage(init, step, block)
