"""Multi-process runs on JAX's own multi-controller runtime (`jax.distributed`).

Contract (docs/distributed.md):
* `initialize(coordinator, num_processes, process_id) -> ProcessGroup`: calls
  `jax.distributed.initialize`, which detects SLURM and Open MPI by itself (no flags) and
  otherwise takes the coordinator address HOST:PORT, the process count and this process's id.
  Must run before anything touches a JAX device. CPU processes get the gloo collectives
  (the sweep itself needs none: every process runs whole chunks on its local devices).
* `ProcessGroup(index, count)`: this process's id and the process count; `SINGLE` is the
  one-process run.
* `assign_chunks(sizes, count)`: the share of each process of a work list: contiguous runs of
  the list with (as nearly as whole items allow) equal total size. It depends only on the list
  and the process count, so every process computes the same assignment without talking to the
  others, and consecutive items of one controller stay on one process (one compilation).
  Studies other than the sweep (`rare-event`, the ES population of `tune`) can use it the same.
* `barrier(group, name)` and `publish / receive`: synchronisation and one-string messages
  through the coordination service of `jax.distributed` (its key-value store), not through
  collectives: a process that waits costs no CPU and a process that died is reported by the
  service's heartbeat instead of hanging the others.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from coaxjax.validation import ConfigError

# The slowest process may finish its share hours after the fastest: the end-of-run barrier
# waits that long (7 days, under the int32 milliseconds the coordination service takes).
BARRIER_TIMEOUT_S = 7 * 24 * 3600
# Process 0 prepares the run directory (lock, manifest check) before the others start.
PREPARE_TIMEOUT_S = 3600


@dataclasses.dataclass(frozen=True)
class ProcessGroup:
    """This process's place in a multi-process run: `index` in [0, `count`)."""

    index: int = 0
    count: int = 1

    @property
    def is_main(self) -> bool:
        """Process 0 locks the run directory and assembles the outputs."""
        return self.index == 0


SINGLE = ProcessGroup(0, 1)


def initialize(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> ProcessGroup:
    """jax.distributed.initialize (auto-detection of SLURM / Open MPI where the arguments are
    None); ConfigError (exit 2) for arguments it cannot use. Returns this process's group."""
    import jax

    if coordinator is not None:
        host, _, port = coordinator.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError("--coordinator", "", f"must be HOST:PORT, got {coordinator!r}")
    if num_processes is not None and process_id is not None and process_id >= num_processes:
        raise ConfigError(
            "--process-id", "", f"must be < --num-processes {num_processes}, got {process_id}"
        )
    try:  # CPU collectives between processes (XLA's default CPU client has none)
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, ValueError):  # an accelerator-only build: nothing to set
        pass
    try:
        jax.distributed.initialize(
            coordinator_address=coordinator, num_processes=num_processes, process_id=process_id
        )
    except ValueError as err:
        raise ConfigError(
            "--distributed",
            "",
            f"no cluster environment (SLURM, Open MPI) detected and no complete set of "
            f"--coordinator HOST:PORT --num-processes N --process-id I given ({err})",
        ) from None
    return ProcessGroup(jax.process_index(), jax.process_count())


def assign_chunks(sizes: Sequence[int], count: int) -> list[range]:
    """Indices of `sizes` (work per item, e.g. realisations per chunk) for each of `count`
    processes: contiguous ranges, item i going to the process whose equal share of the total
    work holds the item's midpoint. Deterministic; a process may get an empty range."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    total = sum(sizes)
    owner, done = [], 0
    for s in sizes:
        mid = done + 0.5 * s
        owner.append(min(count - 1, int(mid * count // total)) if total else 0)
        done += s
    return [
        range(owner.index(p), len(owner) - owner[::-1].index(p)) if p in owner else range(0)
        for p in range(count)
    ]


def _client():
    """The coordination-service client of jax.distributed (private in JAX 0.4-0.10: there is
    no public accessor for its key-value store and barriers)."""
    from jax._src import distributed

    client = distributed.global_state.client
    if client is None:
        raise RuntimeError("jax.distributed is not initialised (coaxjax.distributed.initialize)")
    return client


def barrier(group: ProcessGroup, name: str, timeout_s: float = BARRIER_TIMEOUT_S) -> None:
    """Wait until every process of `group` reached the barrier `name` (no-op for one)."""
    if group.count > 1:
        _client().wait_at_barrier(name, int(timeout_s * 1000))


def publish(group: ProcessGroup, key: str, value: str) -> None:
    """Make `value` readable under `key` by every process (no-op for one process)."""
    if group.count > 1:
        _client().key_value_set(key, value, allow_overwrite=True)


def receive(group: ProcessGroup, key: str, timeout_s: float = PREPARE_TIMEOUT_S) -> str:
    """The value published under `key`, waiting for it up to `timeout_s`."""
    return _client().blocking_key_value_get(key, int(timeout_s * 1000))
