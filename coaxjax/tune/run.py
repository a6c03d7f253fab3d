"""Tuning one controller (the training loop) and `run_tune`, the `coaxjax tune` command.

Part of the `coaxjax.tune` package (its docstring and docs/tuning.md describe the method).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from coaxjax.config import (
    ConfigError,
)
from coaxjax.tune.checkpoint import (
    HISTORY_FIELDS,
    _gain_columns,
    _gain_values,
    checkpoint_fingerprint,
    checkpoint_path,
    load_checkpoint,
    save_checkpoint,
)
from coaxjax.tune.config import TuneConfig, load_tune_config
from coaxjax.tune.objective import evaluation_keys, make_cost
from coaxjax.tune.outputs import gains_numpy, summarize_evaluation, write_outputs
from coaxjax.tune.parameterisation import make_parameterisation, uses_eps
from coaxjax.tune.steps import (
    eps_stage,
    make_es_step,
    make_gradient_step,
    make_optimizer,
    make_schedule,
)

# --------------------------------------------------------------------------------------------
# Tuning one controller, and the command
# --------------------------------------------------------------------------------------------


def _start(cfg: TuneConfig, controller: str) -> tuple[Any, str]:
    """Start gains of `controller` (cfg.gains file or defaults) and its run fingerprint."""
    from coaxjax import controllers as ctl
    from coaxjax.simulate import resolve_gains

    start = resolve_gains([controller], cfg.gains, cfg.scenario)[controller]
    fp = cfg.fingerprint(controller, ctl.gains_to_dict(controller, gains_numpy(start)))
    return start, fp


def tune_controller(
    cfg: TuneConfig,
    controller: str,
    out: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    max_iterations: int | None = None,
) -> dict[str, Any]:
    """Tune one controller; returns its result dict (also stored in its checkpoint).

    With resume, continues from DIR/checkpoints/<controller>.npz (a finished one is returned
    as stored). max_iterations stops this call after that many iterations, as an interruption
    would: the checkpoint is written and the result has complete = False.
    Iteration k uses training batch k and (ES) perturbation key k, both from (seed, k) alone,
    so a resumed run repeats the uninterrupted one exactly.
    """
    from tqdm import tqdm

    from coaxjax import controllers as ctl
    from coaxjax.worker import call_interruptibly

    out = Path(out)
    t_start = time.perf_counter()
    start, fp = _start(cfg, controller)
    form = cfg.scenario.settings_for(controller).get("form")
    param = make_parameterisation(
        controller, start, cfg.max_log_ratio, cfg.gains or "defaults", form
    )
    theta0 = {k: jnp.zeros(np.shape(v), jnp.float32) for k, v in param.init(start).items()}
    optimizer = make_optimizer(cfg)
    opt0 = optimizer.init(theta0)
    method = cfg.method_for(controller)
    smooth = method == "gradient" and uses_eps(cfg.scenario, controller)
    stages = cfg.eps_for(controller) if smooth else (0.0,)
    columns = [*HISTORY_FIELDS, *_gain_columns(start)]

    ck = checkpoint_path(out, controller)
    try:
        state = load_checkpoint(ck, theta0, opt0) if resume and ck.is_file() else None
    except (KeyError, ValueError, TypeError) as err:  # arrays of the wrong shape or kind
        raise ConfigError(ck, "", f"damaged checkpoint ({type(err).__name__}); rerun with "
                          "--overwrite to start over") from None  # fmt: skip
    if state is not None and state["result"] is not None:
        return state["result"]

    # One compiled evaluator (true law) serves the training and the held-out sets (same shape).
    evaluate = jax.jit(make_cost(cfg.scenario, controller, cfg.objective, eps=0.0))
    intens = jnp.asarray(cfg.intensities, jnp.float32)
    sets = {
        "train": evaluation_keys(cfg.seed, cfg),
        "heldout": evaluation_keys(cfg.heldout_seed, cfg),
    }
    if state is None:
        j0 = call_interruptibly(evaluate, start, sets["train"], intens)  # compiles: long
        j_ref = max(float(j0.objective), 1e-6)
        state = {
            "theta": theta0,
            "opt_state": opt0,
            "iteration": 0,
            "j_ref": j_ref,
            "history": [],
            "wall": 0.0,
        }
    theta, opt_state, k0, j_ref = (state[k] for k in ("theta", "opt_state", "iteration", "j_ref"))
    history, wall0 = state["history"], state["wall"]
    schedule = make_schedule(cfg)
    steps: dict[float, Callable] = {}

    def step_fn(eps: float) -> Callable:  # one compilation per boundary-layer stage
        if eps not in steps:
            if method == "gradient":
                f = make_gradient_step(cfg, controller, param, optimizer, eps, j_ref)
            else:
                f = make_es_step(cfg, controller, param, optimizer, j_ref)
            steps[eps] = jax.jit(f)
        return steps[eps]

    def save(k: int, result: dict | None = None) -> None:
        wall = wall0 + time.perf_counter() - t_start
        save_checkpoint(ck, fp, k, theta, opt_state, j_ref, history, columns, wall, result)

    K = cfg.iterations
    stop = K if max_iterations is None else min(K, k0 + max_iterations)
    bar = tqdm(
        total=K,
        initial=k0,
        desc=f"tune {controller}",
        disable=not progress,
        dynamic_ncols=True,
        leave=True,
    )
    try:
        for k in range(k0, stop):
            gains_k = param.gains(theta)
            held = math.nan
            if k % cfg.eval_every == 0:  # learning curve on held-out seeds, true law
                ev = call_interruptibly(evaluate, gains_k, sets["heldout"], intens)
                held = float(ev.objective)
            eps = eps_stage(stages, K, k)
            theta, opt_state, info = call_interruptibly(  # Ctrl-C stops at once (worker.py)
                step_fn(eps), theta, opt_state, jnp.asarray(k, jnp.int32)
            )
            history.append(
                [
                    k,
                    eps,
                    float(schedule(k)),
                    float(info.objective),
                    float(info.grad_norm),
                    float(info.failed),
                    float(info.nonfinite),
                    held,
                    *_gain_values(gains_k),
                ]
            )
            bar.update(1)
            bar.set_postfix(J=f"{float(info.objective):.4g}", eps=f"{eps:g}")
            if (k + 1) % cfg.checkpoint_every == 0 or k + 1 == stop:
                save(k + 1)
    finally:
        bar.close()
    if stop < K:
        return {"controller": controller, "complete": False, "iteration": stop}

    tuned = gains_numpy(param.gains(theta))
    summ = {
        name: {
            "before": summarize_evaluation(evaluate(start, keys, intens), cfg),
            "after": summarize_evaluation(evaluate(tuned, keys, intens), cfg),
        }
        for name, keys in sets.items()
    }
    hb, ha = summ["heldout"]["before"]["objective"], summ["heldout"]["after"]["objective"]
    history.append(
        [K, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, ha, *_gain_values(tuned)]
    )
    per_iter = len(cfg.intensities) * cfg.realisations
    result = {
        "controller": controller,
        "complete": True,
        "method": method,
        "ad_mode": cfg.ad_mode if method == "gradient" else None,
        "smoothing_used": smooth,
        "eps_stages": list(stages),
        "iterations": K,
        "realisations_per_intensity": cfg.realisations,
        "training_realisations": K * per_iter,
        "rollouts_per_iteration": per_iter * (1 + 2 * cfg.es_pairs if method == "es" else 1),
        "objective_scale_j_ref": j_ref,
        "start_gains": ctl.gains_to_dict(controller, gains_numpy(start)),
        "tuned_gains": ctl.gains_to_dict(controller, tuned),
        "train": summ["train"],
        "heldout": summ["heldout"],
        "heldout_ratio": hb / ha if ha > 0 else None,
        "wall_time_s": wall0 + time.perf_counter() - t_start,
        "history_columns": columns,
        "history": history,
        "fingerprint": fp,
    }
    save(K, result)
    return result


def run_tune(
    controller: str,
    config: str | Path | None,
    iterations: int | None,
    realisations: int | None,
    out: str | Path,
    resume: bool,
    *,
    progress: bool = True,
    max_iterations: int | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """`coaxjax tune`: tune one controller or 'all', each with the same budget; writes
    DIR/gains.toml (multi-controller format, loadable by controllers.load_gains), history.csv,
    summary.json, learning_curves.png, heldout_objective.png and the checkpoints
    DIR/checkpoints/<controller>.npz. Every input is validated before anything is written.
    max_iterations (API only) stops after that many iterations in this call (--resume goes on).
    DIR is locked for the run; a DIR that holds another run is refused unless resume or
    overwrite (coaxjax.rundir); with resume, a damaged checkpoint is deleted and that
    controller is tuned from the start (listed in the summary's "warnings").
    """
    from coaxjax.rundir import check_out, holds_run, lock
    from coaxjax.simulate import resolve_controllers

    cfg = load_tune_config(config, iterations, realisations)
    names = resolve_controllers(controller)
    if resume and overwrite:
        raise ConfigError("--overwrite", "", "cannot be combined with --resume")
    fps = {}
    for name in names:  # start gains are checked before anything is written
        start, fps[name] = _start(cfg, name)
        form = cfg.scenario.settings_for(name).get("form")
        make_parameterisation(name, start, cfg.max_log_ratio, cfg.gains or "defaults", form)
    with lock(check_out(out)) as out:
        if not resume and not overwrite and holds_run(out):
            raise ConfigError("--out", "", f"{out} already holds a run; continue it with "
                              "--resume, replace it with --overwrite, or choose another "
                              "directory")  # fmt: skip
        warnings = []
        for name in names if resume else ():  # checkpoints are checked before any work
            ck = checkpoint_path(out, name)
            try:
                old = checkpoint_fingerprint(ck)
            except ValueError as err:
                warnings.append(f"{ck}: {err}; {name} is tuned again from the start")
                ck.unlink()
                continue
            if old is not None and old != fps[name]:
                raise ConfigError(
                    ck,
                    "",
                    "checkpoint made with another tuning config, budget or "
                    "start gains; rerun with the same options, or with --overwrite",
                )
        summary = _tune_all(cfg, names, out, resume, progress, max_iterations)
        return summary | {"warnings": warnings}


def _tune_all(cfg, names, out, resume, progress, max_iterations) -> dict[str, Any]:
    t0 = time.perf_counter()
    per: dict[str, dict] = {}
    budget = max_iterations
    for name in names:
        per[name] = tune_controller(
            cfg, name, out, resume=resume, progress=progress, max_iterations=budget
        )
        if not per[name]["complete"]:
            return {
                "command": "tune",
                "complete": False,
                "stopped_at": per[name],
                "message": f"coaxjax tune: stopped at iteration {per[name]['iteration']} "
                f"of {name}; continue with --resume",
            }
    (out / "summary.json").unlink(missing_ok=True)  # no stale summary beside new results
    return write_outputs(cfg, per, out, time.perf_counter() - t0)
