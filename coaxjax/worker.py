"""Long computations that Ctrl-C can stop at once.

A compiled XLA program (a sweep chunk, a tuning iteration, its first compilation) runs in native
code for as long as it takes; Python delivers SIGINT to the main thread only between bytecodes,
so a main thread inside that call would see Ctrl-C minutes later. `call_interruptibly` runs the
call in a daemon worker thread and has the main thread wait on an Event, which a signal
interrupts: KeyboardInterrupt is raised in the caller at once while the worker is abandoned.
Files are written atomically (coaxjax.results), so an interrupted run keeps exactly the chunks,
checkpoints or controllers finished before; a worker runs in a copy of its caller's context
(the run directory's recorder, `results.recording`).
`in_background` starts such a worker without waiting (the sweep compiles the next controller
ahead with it). `busy()` tells the CLI that an abandoned worker is still running, so that it
ends the process with os._exit instead of waiting for the worker at interpreter shutdown.
"""

from __future__ import annotations

import contextvars
import threading
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")
_active: set[threading.Thread] = set()
# set by the CLI's SIGINT handler (cli.handle_ctrl_c): a Ctrl-C whose KeyboardInterrupt was
# lost (raised inside a garbage-collector callback) still stops the waits below
INTERRUPTED = threading.Event()


def _wait(done: threading.Event) -> None:
    """Wait for `done`, returning to the interpreter every 0.2 s so that signals get through;
    KeyboardInterrupt once a Ctrl-C was recorded (INTERRUPTED)."""
    while not done.wait(0.2):
        if INTERRUPTED.is_set():
            raise KeyboardInterrupt


def call_interruptibly(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """fn(*args, **kwargs) computed in a daemon thread; the caller waits interruptibly.

    Returns fn's value or re-raises its exception; KeyboardInterrupt while waiting propagates
    to the caller immediately (the worker keeps running until the process ends).
    """
    box: dict[str, Any] = {}
    done = threading.Event()
    context = contextvars.copy_context()  # the caller's (results.recording: files it lists)

    def target() -> None:
        try:
            box["value"] = context.run(fn, *args, **kwargs)
        except BaseException as err:  # noqa: BLE001 - handed to the caller's thread
            box["error"] = err
        finally:
            _active.discard(threading.current_thread())
            done.set()

    worker = threading.Thread(target=target, name="coaxjax-compute", daemon=True)
    _active.add(worker)
    worker.start()
    _wait(done)
    if "error" in box:
        raise box["error"]
    return box["value"]


def busy() -> bool:
    """True while a worker started by call_interruptibly has not finished."""
    return any(t.is_alive() for t in list(_active))


def in_background(fn: Callable[..., T], *args: Any) -> Callable[[], T]:
    """Start fn(*args) in a daemon worker thread now; returns a function that waits for its
    value (interruptibly, as call_interruptibly) and re-raises its exception. The thread
    counts for `busy()`, so an interrupted CLI does not wait for it at shutdown."""
    box: dict[str, Any] = {}
    done = threading.Event()
    context = contextvars.copy_context()

    def target() -> None:
        try:
            box["value"] = context.run(fn, *args)
        except BaseException as err:  # noqa: BLE001 - handed to the waiting thread
            box["error"] = err
        finally:
            _active.discard(threading.current_thread())
            done.set()

    worker = threading.Thread(target=target, name="coaxjax-background", daemon=True)
    _active.add(worker)
    worker.start()

    def result() -> T:
        _wait(done)
        if "error" in box:
            raise box["error"]
        return box["value"]

    return result
