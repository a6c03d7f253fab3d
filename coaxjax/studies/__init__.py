"""Studies: each command's run as a validated, fingerprinted request computed unit by unit,
and the one driver that owns its run directory (`coaxjax.studies.driver`)."""

from coaxjax.studies.driver import (
    MANIFEST,
    Run,
    Study,
    describe,
    fingerprint,
    open_run,
    read_manifest,
    run_study,
)

__all__ = [
    "MANIFEST",
    "Run",
    "Study",
    "describe",
    "fingerprint",
    "open_run",
    "read_manifest",
    "run_study",
]
