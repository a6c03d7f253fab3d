"""coaxjax: JAX-vectorised Monte Carlo gust-robustness studies for a coaxial-rotor MAV.

The model and controllers of "Path Following with Coaxial-Rotor MAV in the Presence of Wind
Gusts" as pure jittable step functions, vmapped over gust realisations and gain sets.
"""

from coaxjax import dynamics
from coaxjax.vehicle import VehicleParams

__version__ = "0.1.0"

__all__ = ["CONTROLLERS", "VehicleParams", "dynamics", "__version__"]


def __getattr__(name: str):
    # CONTROLLERS is resolved lazily so `import coaxjax` stays cheap and cycle-free.
    if name == "CONTROLLERS":
        from coaxjax.controllers import CONTROLLERS

        return CONTROLLERS
    raise AttributeError(f"module 'coaxjax' has no attribute {name!r}")
