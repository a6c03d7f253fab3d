"""Vehicle parameters of the coaxial-rotor MAV (paper section 2).

`VehicleParams` is a frozen dataclass registered as a JAX pytree: every field is a leaf, so a
batch of vehicles is a `VehicleParams` whose fields have a leading axis and can be `jax.vmap`-ed
(mass and inertia perturbation studies). Symbols follow the paper. SI units throughout.

Defaults are the Skybotix CoaX figures (mfaessle/coax-control, parameter.m) where those exist;
every other value is an estimate marked `# est.` and justified in docs/model.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VehicleParams:
    """Physical constants of the vehicle. All fields are scalars (or arrays with a batch axis).

    Attributes:
      mass: total mass m [kg].
      g: gravitational acceleration [m/s^2].
      Ixx, Iyy, Izz: principal moments of inertia [kg m^2].
      Ir1, Ir2: rotor moments of inertia (upper, lower) [kg m^2].
      omega_r1, omega_r2: hover rotor speeds (upper, lower) [rad/s].
      rho: air density [kg/m^3].
      V: hover airspeed over the ailerons (rotor downwash) used in L_bar, M_bar [m/s].
      S: aileron area [m^2]. b: aileron span [m]. c_bar: mean aileron chord [m].
      C_l, C_m: roll / pitch aerodynamic moment coefficients [-].
      N_bar: constant yaw aerodynamic moment [N m].
      k_star: gust-to-torque gain k_* of eq. (4) [N m / (m/s)].
      rotor_diameter: [m].
      tau_phi_max, tau_theta_max, tau_psi_max: actuator torque limits [N m].
      thrust_max: collective thrust limit [N].
      tilt_max: tilt limit of the commanded attitude [rad].
      drag_xy, drag_z: linear air-relative drag coefficients [N s/m] (set 0 to switch off).
    """

    mass: Any = 0.302
    g: Any = 9.81
    Ixx: Any = 1.837e-3
    Iyy: Any = 1.837e-3
    Izz: Any = 2.7786e-4
    Ir1: Any = 9.7e-5  # est.: two blades as thin rods, 2 * (1/3) m_b R^2, m_b = 5 g, R = 0.171 m
    Ir2: Any = 9.7e-5  # est.: same rotor as Ir1
    omega_r1: Any = 211.0
    omega_r2: Any = 230.0
    rho: Any = 1.225
    V: Any = 3.6  # est.: momentum-theory induced velocity sqrt(T / (2 rho A)) at hover
    S: Any = 0.01  # est.: aileron area
    b: Any = 0.1  # est.: aileron span
    c_bar: Any = 0.1  # est.: mean aileron chord
    C_l: Any = 0.02  # est.: small trim-offset roll coefficient
    C_m: Any = 0.02  # est.: small trim-offset pitch coefficient
    N_bar: Any = 0.0  # yaw moment balanced by the counter-rotating rotors
    k_star: Any = 2.0e-3  # est.: 1 m/s of gust ~ 3 % of the torque authority
    rotor_diameter: Any = 0.342
    tau_phi_max: Any = 0.077  # est.: T_hover sin(15 deg) * 0.1 m hub-to-CoG lever arm
    tau_theta_max: Any = 0.077  # est.: as tau_phi_max
    tau_psi_max: Any = 0.02  # est.: differential rotor torque
    thrust_max: Any = 5.9  # est.: twice hover thrust
    tilt_max: Any = math.radians(30.0)  # est.: keeps the outer loop's commands modest
    drag_xy: Any = 0.05  # est.: rotor drag, 0.5 N at 10 m/s of relative air speed
    drag_z: Any = 0.025  # est.: vertical drag, half the horizontal

    @classmethod
    def default(cls) -> VehicleParams:
        """The Skybotix CoaX vehicle with the estimates documented in docs/model.md."""
        return cls()

    def replace(self, **fields: Any) -> VehicleParams:
        """A copy with `fields` replaced (unknown names raise TypeError)."""
        return dataclasses.replace(self, **fields)

    @property
    def L_bar(self) -> Any:
        """Constant roll moment 1/2 rho V^2 S b C_l (under eq. 15) [N m]."""
        return 0.5 * self.rho * self.V**2 * self.S * self.b * self.C_l

    @property
    def M_bar(self) -> Any:
        """Constant pitch moment 1/2 rho V^2 S c_bar C_m (under eq. 17) [N m]."""
        return 0.5 * self.rho * self.V**2 * self.S * self.c_bar * self.C_m

    @property
    def rotor_momentum(self) -> Any:
        """Net rotor angular momentum Ir1 omega_r1 - Ir2 omega_r2 of (11)-(12) [N m s]."""
        return self.Ir1 * self.omega_r1 - self.Ir2 * self.omega_r2


FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(VehicleParams))
POSITIVE_FIELDS: frozenset[str] = frozenset(
    {
        "mass",
        "g",
        "Ixx",
        "Iyy",
        "Izz",
        "Ir1",
        "Ir2",
        "rho",
        "rotor_diameter",
        "tau_phi_max",
        "tau_theta_max",
        "tau_psi_max",
        "thrust_max",
        "tilt_max",
    }
)
NONNEGATIVE_FIELDS: frozenset[str] = frozenset(
    {"k_star", "drag_xy", "drag_z", "V", "S", "b", "c_bar"}
)
