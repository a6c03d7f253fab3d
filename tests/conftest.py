"""Shared fixtures. Tests run on the CPU in float32 unless they enter `jax.enable_x64(True)`."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Share compiled programs between tests (and test runs) through JAX's persistent cache.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
