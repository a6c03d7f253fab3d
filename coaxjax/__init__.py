"""coaxjax: JAX-vectorised Monte Carlo gust-robustness studies for a coaxial-rotor MAV.

The model and controllers of "Path Following with Coaxial-Rotor MAV in the Presence of Wind
Gusts" as pure jittable step functions, vmapped over gust realisations and gain sets.
"""

__version__ = "0.1.0"

__all__ = ["CONTROLLERS", "VehicleParams", "dynamics", "__version__"]


def __getattr__(name: str):
    # The public names are resolved lazily: `import coaxjax` imports no JAX, so the console
    # script installs its Ctrl-C handler before any heavy import (cli.handle_ctrl_c) and the
    # package stays cycle-free.
    if name == "CONTROLLERS":
        from coaxjax.controllers import CONTROLLERS

        return CONTROLLERS
    if name == "VehicleParams":
        from coaxjax.vehicle import VehicleParams

        return VehicleParams
    if name == "dynamics":
        import importlib

        return importlib.import_module("coaxjax.dynamics")
    raise AttributeError(f"module 'coaxjax' has no attribute {name!r}")
