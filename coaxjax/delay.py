"""Transport delay of k control periods between the controller and the plant.

A first-in-first-out buffer of the last k commands (roll, pitch, yaw torque and thrust): the
plant receives at step n what the loop produced at step n - k, exactly (tests/test_realism.py).
Before k commands exist it receives zero torque and the hover thrust (trim).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from coaxjax.loop import Bus, Stage


class DelayState(NamedTuple):
    buffer: jnp.ndarray  # (k, 4) oldest first: torque (3) [N m], thrust [N]


def make_delay(steps: int, hover_thrust) -> Stage:
    """Delay stage of `steps` >= 1 control periods. Reads and writes torque (3, N), thrust (N,)."""
    if steps < 1:
        raise ValueError(f"delay steps must be >= 1, got {steps}")

    def init(gains, key, intensity):
        row = jnp.zeros(4).at[3].set(hover_thrust)
        return DelayState(jnp.broadcast_to(row, (steps, 4)))

    def step(bus: Bus, s: DelayState):
        now = jnp.concatenate([bus["torque"], bus["thrust"][None]])  # (4, N)
        out = s.buffer[0]
        buffer = jnp.concatenate([s.buffer[1:], now[None]])
        return bus | {"torque": out[0:3], "thrust": out[3]}, DelayState(buffer)

    return Stage(init, step)
