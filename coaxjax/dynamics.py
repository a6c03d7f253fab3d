"""Nonlinear 6-DOF model of the coaxial-rotor MAV (paper section 2) and its decoupled axes.

Contract (one realisation; vmap for batches):
  state  (12,) = [x, y, z, xdot, ydot, zdot, phi, theta, psi, p, q, r]
         inertial position [m] and velocity [m/s] (z up), Z-Y-X Euler angles [rad],
         body rates [rad/s].
  thrust ()    collective thrust along body z [N].
  torque (3,)  actuator torques (tau_phi, tau_theta, tau_psi) [N m].
  wind   (3,)  gust velocity w_* in the inertial frame [m/s].

The vector form (1)-(4) is integrated, with the torques (11)-(13) which already contain the
rigid-body coupling -Omega x I Omega (so it is counted once; see docs/model.md, erratum E1).
"""

from __future__ import annotations

import jax.numpy as jnp

from coaxjax.vehicle import VehicleParams

# Below this |cos(theta)| the Euler kinematics (3) are singular; cos is floored to keep the
# derivative finite and `gimbal_singular` flags the state (the rollout marks it failed).
COS_THETA_FLOOR = 1e-3


def rotation_matrix(eta: jnp.ndarray) -> jnp.ndarray:
    """Body-to-inertial rotation Phi(eta) (matrix under eq. 4), eta = (phi, theta, psi), (3, 3)."""
    phi, theta, psi = eta[0], eta[1], eta[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return jnp.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def _safe_cos(c: jnp.ndarray) -> jnp.ndarray:
    """cos(theta) floored at +-COS_THETA_FLOOR, sign kept (finite values and gradients)."""
    return jnp.where(jnp.abs(c) < COS_THETA_FLOOR, jnp.where(c < 0, -1.0, 1.0) * COS_THETA_FLOOR, c)


def euler_rates(eta: jnp.ndarray, omega: jnp.ndarray) -> jnp.ndarray:
    """eta' = W_eta^-1 Omega (eq. 3 and the matrix below it), (3,) [rad/s]."""
    phi, theta = eta[0], eta[1]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct = _safe_cos(jnp.cos(theta))
    tt = jnp.sin(theta) / ct
    p, q, r = omega[0], omega[1], omega[2]
    return jnp.stack(
        [
            p + tt * (sf * q + cf * r),
            cf * q - sf * r,
            (sf * q + cf * r) / ct,
        ]
    )


def body_torques(vehicle: VehicleParams, omega: jnp.ndarray, torque: jnp.ndarray) -> jnp.ndarray:
    """Gamma = (Gamma_L, Gamma_M, Gamma_N) of eqs. (11)-(13), (3,) [N m]."""
    p, q, r = omega[0], omega[1], omega[2]
    h = vehicle.rotor_momentum  # Ir1 omega_r1 - Ir2 omega_r2
    gamma_l = torque[0] + q * h + vehicle.L_bar + q * r * (vehicle.Iyy - vehicle.Izz)  # (11)
    gamma_m = torque[1] - p * h + vehicle.M_bar - p * r * (vehicle.Ixx - vehicle.Izz)  # (12)
    gamma_n = torque[2] + vehicle.N_bar + p * q * (vehicle.Ixx - vehicle.Iyy)  # (13)
    return jnp.stack([gamma_l, gamma_m, gamma_n])


def state_derivative(
    vehicle: VehicleParams,
    state: jnp.ndarray,
    thrust: jnp.ndarray,
    torque: jnp.ndarray,
    wind: jnp.ndarray,
) -> jnp.ndarray:
    """Time derivative of the 12-state (eqs. 1-4 with 11-13), (12,).

    The gust enters the rotation through k_* w_* (eq. 4) and, when the vehicle's drag
    coefficients are non-zero, the translation through a linear air-relative drag force
    -D (V - w) (not in the paper; see docs/model.md, erratum E4).
    """
    vel = state[3:6]
    eta = state[6:9]
    omega = state[9:12]
    drag_coeff = jnp.stack([vehicle.drag_xy, vehicle.drag_xy, vehicle.drag_z])
    drag = drag_coeff.reshape(drag_coeff.shape + (1,) * (vel.ndim - 1)) * (wind - vel)
    # (2) with z up: m V' = Phi (0, 0, T) + (0, 0, -m g) (+ air-relative drag); Phi (0, 0, T)
    # is T times the third column of Phi (written out: no matrix product, so the same code
    # runs on one state (12,) or a batch-last block (12, N))
    phi, theta, psi = eta[0], eta[1], eta[2]
    cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    tm = thrust / vehicle.mass
    acc = (
        jnp.stack(
            [
                tm * (cf * st * cp + sf * sp),
                tm * (cf * st * sp - sf * cp),
                tm * (cf * ct) - vehicle.g,
            ]
        )
        + drag / vehicle.mass
    )
    inertia = jnp.stack([vehicle.Ixx, vehicle.Iyy, vehicle.Izz])
    inertia = inertia.reshape(inertia.shape + (1,) * (omega.ndim - 1))
    # (4) with Gamma from (11)-(13): I Omega' = Gamma + k_* w_*
    omega_dot = (body_torques(vehicle, omega, torque) + vehicle.k_star * wind) / inertia
    return jnp.concatenate([vel, acc, euler_rates(eta, omega), omega_dot])  # (1), (2), (3), (4)


def gimbal_singular(state: jnp.ndarray, margin: float = 1e-2) -> jnp.ndarray:
    """True where |cos(theta)| < margin: the Euler kinematics (3) are (near) singular."""
    return jnp.abs(jnp.cos(state[..., 7])) < margin


def axis_derivative(
    inertia: jnp.ndarray,
    moment: jnp.ndarray,
    k_star: jnp.ndarray,
    x: jnp.ndarray,
    torque: jnp.ndarray,
    wind: jnp.ndarray,
) -> jnp.ndarray:
    """Decoupled single-axis model: angle' = rate, rate' = (tau + moment + k_* w) / I.

    Roll is (14)-(15) with (Ixx, L_bar, w_x); pitch is (16)-(17) with (Iyy, M_bar, w_y).
    x = (..., 2) stacks (angle [rad], rate [rad/s]); broadcasting over leading axes.
    """
    rate_dot = (torque + moment + k_star * wind) / inertia
    return jnp.stack([x[..., 1], rate_dot], axis=-1)


def roll_derivative(vehicle: VehicleParams, x: jnp.ndarray, torque, wind_x) -> jnp.ndarray:
    """Pure roll (14)-(15): x = (phi, p)."""
    return axis_derivative(vehicle.Ixx, vehicle.L_bar, vehicle.k_star, x, torque, wind_x)


def pitch_derivative(vehicle: VehicleParams, x: jnp.ndarray, torque, wind_y) -> jnp.ndarray:
    """Pure pitch (16)-(17): x = (theta, q)."""
    return axis_derivative(vehicle.Iyy, vehicle.M_bar, vehicle.k_star, x, torque, wind_y)


def hover_thrust(vehicle: VehicleParams, phi, theta) -> jnp.ndarray:
    """Thrust that holds altitude at attitude (phi, theta): m g / (cos phi cos theta) [N]."""
    return vehicle.mass * vehicle.g / (jnp.cos(phi) * jnp.cos(theta))
