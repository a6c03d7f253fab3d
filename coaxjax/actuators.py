"""Actuator stages: the control-vane servos (roll/pitch torque) and the rotor-speed lag (thrust).

Servo (per axis): a first-order lag tau u' = u_c - u with a rate limit |u'| <= R and a position
limit |u| <= u_max, discretised exactly for the lag over one control period (zero-order hold:
u+ = u + (1 - exp(-dt / tau)) (u_c - u)), then the increment clipped to +-R dt, then the output
to +-u_max. The vane deflection maps linearly onto the torque (full deflection = the vehicle's
torque limit), so a servo rated at `rate` deg/s with `max_deflection` deg gives R = u_max rate /
max_deflection N m/s. Rotor: tau T' = T_c - T with tau_up for a rising and tau_down for a falling
command, the same exact discretisation (a first-order lag of the thrust stands for the rotor-
speed lag: thrust ~ Omega^2 is linearised about hover, docs/closed_loop.md).

PWM command (per axis, before the servo): the autopilot sends the servo a pulse once per PWM
frame, every m control periods (m = frame period / dt), and the servo holds it until the next
frame (zero-order hold); a servo with a dead band of width w ignores a new pulse that differs
from the one it is holding by no more than w, and keeps the old one (`pwm_update`). With the
pulse span S for the full travel -max_deflection..+max_deflection (1000 us for 1000-2000 us
pulses), w us of dead band are w / S of the full travel, i.e. 2 w / S torque limits.

Every parameter is per realisation (domain randomisation, coaxjax.realism): the stage states
carry the discretised coefficients.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from coaxjax.loop import Bus, Stage, frame_steps


def lag_coefficient(tau, dt: float):
    """1 - exp(-dt / tau): the exact (zero-order-hold) step of tau y' = u - y over dt."""
    return -jnp.expm1(-dt / jnp.asarray(tau))


def servo_update(u, u_cmd, alpha, max_step, limit):
    """One control period of the rate- and position-limited first-order servo.

    u, u_cmd (2, *lanes) N m; alpha = lag_coefficient(tau, dt); max_step = R dt N m; limit
    (2, 1) N m. Returns (u+, rate_limited (2, *lanes) bool).
    """
    du = alpha * (jnp.clip(u_cmd, -limit, limit) - u)
    step = jnp.clip(du, -max_step, max_step)
    return jnp.clip(u + step, -limit, limit), jnp.abs(du) > max_step


class ServoState(NamedTuple):
    torque: jnp.ndarray  # (2,) vane torque (roll, pitch) [N m]
    alpha: jnp.ndarray  # () 1 - exp(-dt / tau)
    max_step: jnp.ndarray  # () rate limit times dt [N m]


def make_servo(
    tau: float, rate_deg_s: float, max_deflection_deg: float, limit, dt: float, draw=None
) -> Stage:
    """Servo stage on the roll/pitch torque. limit: (2,) torque limits [N m] (full deflection).

    Reads torque (3, N) (its roll/pitch rows are the command); writes torque with those rows
    replaced by the servo output, and rate_limited (2, N). draw(key, name, value) -> that
    setting for one realisation (coaxjax.realism.spread_draw), or None for the nominal values.
    """
    limit = jnp.asarray(limit)
    lim = limit[:, None]
    full = jnp.max(limit)

    def init(gains, key, intensity):
        t = tau if draw is None else draw(key, "servo_tau", tau)
        r = rate_deg_s if draw is None else draw(key, "servo_rate", rate_deg_s)
        rate = full * r / max_deflection_deg  # N m / s: full deflection is the torque limit
        return ServoState(jnp.zeros(2), lag_coefficient(t, dt), jnp.asarray(rate * dt))

    def step(bus: Bus, s: ServoState):
        torque = bus["torque"]
        u, limited = servo_update(s.torque, torque[0:2], s.alpha, s.max_step, lim)
        bus = bus | {"torque": jnp.concatenate([u, torque[2:3]]), "rate_limited": limited}
        return bus, s._replace(torque=u)

    return Stage(init, step)


def pwm_update(held, cmd, frame, deadband):
    """One control period of the PWM command the servo receives (module docstring).

    held, cmd (2, *lanes) N m: the pulse the servo holds and the controller's command; frame:
    () bool, this period starts a PWM frame; deadband: (2, 1) N m, the dead band width (0:
    none). Returns the pulse the servo holds after this period."""
    moved = jnp.abs(cmd - held) > deadband
    return jnp.where(frame & moved, cmd, held)


def make_pwm(rate_hz: float, deadband_us: float, pulse_span_us: float, limit, dt: float):
    """PWM-command stage before the servo: the torque command as the servo receives it.

    rate_hz: PWM frame rate [Hz] (`loop.frame_steps`); deadband_us: the servo's dead band width
    [us]; pulse_span_us: pulse-width change for the full travel [us]; limit: (2,) torque limits
    [N m] (full deflection). Reads k, torque (3, N) (its roll/pitch rows are the command);
    writes torque with those rows replaced by the held pulse. The first frame starts at k = 0
    (frames every m periods, in the burn-in too); until the first frame the servo holds the
    trim pulse (zero torque)."""
    m = frame_steps(rate_hz, dt)
    band = (2.0 * deadband_us / pulse_span_us) * jnp.asarray(limit)[:, None]

    def init(gains, key, intensity):
        return jnp.zeros(2)

    def step(bus: Bus, held):
        torque = bus["torque"]
        frame = jnp.remainder(bus["k"], m) == 0
        held = pwm_update(held, torque[0:2], frame, band)
        return bus | {"torque": jnp.concatenate([held, torque[2:3]])}, held

    return Stage(init, step)


class RotorState(NamedTuple):
    thrust: jnp.ndarray  # () [N]
    alpha_up: jnp.ndarray  # () 1 - exp(-dt / tau_up)
    alpha_down: jnp.ndarray  # () 1 - exp(-dt / tau_down)


def rotor_update(thrust, cmd, alpha_up, alpha_down):
    """One control period of the rotor lag: tau_up while the command is above the thrust."""
    return thrust + jnp.where(cmd > thrust, alpha_up, alpha_down) * (cmd - thrust)


def make_rotor_lag(tau_up: float, tau_down: float, hover_thrust, dt: float, draw=None) -> Stage:
    """Rotor-speed lag on the thrust, starting at `hover_thrust` [N] (trim).

    Reads thrust (N,) (the command); writes thrust (the rotors' output)."""

    def init(gains, key, intensity):
        up = tau_up if draw is None else draw(key, "rotor_tau_up", tau_up)
        down = tau_down if draw is None else draw(key, "rotor_tau_down", tau_down)
        t0 = jnp.asarray(hover_thrust, jnp.zeros(()).dtype)
        return RotorState(t0, lag_coefficient(up, dt), lag_coefficient(down, dt))

    def step(bus: Bus, s: RotorState):
        thrust = rotor_update(s.thrust, bus["thrust"], s.alpha_up, s.alpha_down)
        return bus | {"thrust": thrust}, s._replace(thrust=thrust)

    return Stage(init, step)
