"""`coaxjax bench` (WIP)."""

from __future__ import annotations

import sys
from types import ModuleType

from coaxjax.config import REPO_ROOT


def import_benchmarks() -> tuple[ModuleType, ModuleType, ModuleType]:
    """(benchmarks.common, benchmarks.numpy_loop, benchmarks.numba_loop), importable from the
    repository root (benchmarks/ is not part of the installed package)."""
    root = str(REPO_ROOT)
    if root not in sys.path:
        sys.path.insert(0, root)
    from benchmarks import common, numba_loop, numpy_loop

    return common, numpy_loop, numba_loop
