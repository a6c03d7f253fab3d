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
from coaxjax.tune.objective import evaluation_keys, make_cost, traced_spend
from coaxjax.tune.outputs import (
    error_ratio,
    gains_numpy,
    heldout_point,
    summarize_evaluation,
    write_outputs,
)
from coaxjax.tune.parameterisation import make_parameterisation, uses_eps
from coaxjax.tune.pareto import run_pareto, weight_config
from coaxjax.tune.steps import (
    eps_stage,
    es_init,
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
    tag: str | None = None,
    functions: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Tune one controller; returns its result dict (also stored in its checkpoint).

    Budget (cfg.budget_for): the training steps simulate exactly budget.realisation_steps,
    counted where the steps call the rollout (SpendLedger) and reported as
    `budget_realisation_steps` beside `wall_s`. Never worse: the returned gains
    (`tuned_gains`) are the better of the start gains and the final iterate on the training
    objective (the in-sample set, true law); held-out results are measured, never selected on.
    tag (a Pareto point, coaxjax.tune.pareto) names the checkpoint <controller>@<tag>.

    With resume, continues from DIR/checkpoints/<controller>.npz (a finished one is returned
    as stored). max_iterations stops this call after that many iterations, as an interruption
    would: the checkpoint is written and the result has complete = False.
    Iteration k uses training batch k and (ES) perturbation key k, both from (seed, k) alone,
    so a resumed run repeats the uninterrupted one exactly.

    functions (a dict, empty at first): the jitted evaluator and training steps are kept in it
    and reused by the next call given the same dict, whose config must differ from this one
    in `objective.lambda_effort` and `objective.risk` at most (the weight, the risk measure
    and the objective scale are traced arguments, never compiled in): the weights and the
    CVaR run of a Pareto study compile once per law (coaxjax.tune.pareto), with results
    bit-identical to separate calls (tests/test_pareto.py).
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
    method = cfg.method_for(controller)
    budget = cfg.budget_for(controller)
    optimizer = make_optimizer(cfg, budget.iterations)
    opt0 = es_init(cfg, theta0, optimizer) if method == "es" else optimizer.init(theta0)
    smooth = method == "gradient" and uses_eps(cfg.scenario, controller)
    stages = cfg.eps_for(controller) if smooth else (0.0,)
    columns = [*HISTORY_FIELDS, *_gain_columns(start)]

    ck = checkpoint_path(out, controller if tag is None else f"{controller}@{tag}")
    try:
        state = load_checkpoint(ck, theta0, opt0) if resume and ck.is_file() else None
    except (KeyError, ValueError, TypeError) as err:  # arrays of the wrong shape or kind
        raise ConfigError(ck, "", f"damaged checkpoint ({type(err).__name__}); rerun with "
                          "--overwrite to start over") from None  # fmt: skip
    if state is not None and state["result"] is not None:
        return state["result"]

    intens = jnp.asarray(cfg.intensities, jnp.float32)
    lam = jnp.asarray(cfg.objective.lambda_effort, jnp.float32)  # traced: one compilation
    cvar = jnp.asarray(cfg.objective.risk == "cvar")  # traced too: both risks share it
    sets = {
        "train": evaluation_keys(cfg.seed, cfg),
        "heldout": evaluation_keys(cfg.heldout_seed, cfg),
    }
    shared = {} if functions is None else functions
    if "evaluate" not in shared:
        # One compiled evaluator (true law) serves the training and held-out sets (same shape)
        eval_cost = make_cost(cfg.scenario, controller, cfg.objective, eps=0.0, winds=cfg.winds)
        shared["evaluate"] = jax.jit(eval_cost)
        shared["eval_spend"] = traced_spend(
            eval_cost.ledger, eval_cost, start, sets["heldout"], intens
        )
        shared["steps"] = {}
    evaluate, eval_spend = shared["evaluate"], shared["eval_spend"]
    j0 = None
    if state is None:
        j0 = call_interruptibly(evaluate, start, sets["train"], intens, lam, cvar)  # compiles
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
    schedule = make_schedule(cfg, budget.iterations)
    scale = jnp.asarray(j_ref, jnp.float32)  # traced, as lam: the steps do not depend on j_ref
    steps: dict[float, tuple[Callable, int]] = shared["steps"]

    def step_fn(eps: float) -> tuple[Callable, int]:  # one compilation per boundary layer
        if eps not in steps:
            if method == "gradient":
                f = make_gradient_step(cfg, controller, param, optimizer, eps, j_ref=1.0)
            else:
                f = make_es_step(cfg, controller, param, optimizer, 1.0, theta0)
            args = (theta0, opt0, jnp.asarray(0, jnp.int32), lam, scale, cvar)
            steps[eps] = jax.jit(f), traced_spend(f.ledger, f, *args)
        return steps[eps]

    def save(k: int, result: dict | None = None) -> None:
        wall = wall0 + time.perf_counter() - t_start
        save_checkpoint(ck, fp, k, theta, opt_state, j_ref, history, columns, wall, result)

    K = budget.iterations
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
                ev = call_interruptibly(evaluate, gains_k, sets["heldout"], intens, lam, cvar)
                held = float(ev.objective)
            eps = eps_stage(stages, K, k)
            step, spend = step_fn(eps)
            theta, opt_state, info = call_interruptibly(  # Ctrl-C stops at once (worker.py)
                step, theta, opt_state, jnp.asarray(k, jnp.int32), lam, scale, cvar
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
                    float(spend),  # float like every history cell (resume: bitwise)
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

    final = gains_numpy(param.gains(theta))
    at = {
        (name, which): evaluate(g, keys, intens, lam, cvar)
        for name, keys in sets.items()
        for which, g in (("start", start), ("final", final))
        if (name, which) != ("train", "start") or j0 is None
    }
    if j0 is not None:  # the same call as j0's (same function and inputs): not repeated
        at["train", "start"] = j0
    # never worse on the training objective: the start gains are a candidate (in-sample set)
    j_train = {w: float(at["train", w].objective) for w in ("start", "final")}
    selected = "final" if j_train["final"] <= j_train["start"] else "start"
    tuned = final if selected == "final" else gains_numpy(start)
    summ = {
        name: {
            "before": summarize_evaluation(at[name, "start"], cfg),
            "after": summarize_evaluation(at[name, selected], cfg),
        }
        for name in sets
    }
    hb, ha = summ["heldout"]["before"]["objective"], summ["heldout"]["after"]["objective"]
    point = {w: heldout_point(at["heldout", w].metrics) for w in ("start", selected)}
    history.append([K, *[math.nan] * 6, ha, math.nan, *_gain_values(tuned)])
    spent = int(sum(h[HISTORY_FIELDS.index("realisation_steps")] for h in history[:K]))
    if spent != budget.realisation_steps:  # counted against planned: a bug, never tolerated
        raise RuntimeError(f"{controller}: spent {spent} realisation-steps, budget "
                           f"{budget.realisation_steps}")  # fmt: skip
    wall = wall0 + time.perf_counter() - t_start
    result = {
        "controller": controller,
        "complete": True,
        "method": method,
        "ad_mode": cfg.ad_mode if method == "gradient" else None,
        "es": "evosax Open_ES" if method == "es" else None,
        "smoothing_used": smooth,
        "eps_stages": list(stages),
        "lambda_effort": cfg.objective.lambda_effort,
        "iterations": K,
        "realisations_per_intensity": budget.realisations,
        "gain_sets_per_iteration": budget.gain_sets,
        "steps_per_rollout": budget.steps_per_rollout,
        "budget_realisation_steps": spent,
        # train/held-out x start/final (j0 being the train/start one when this call made it;
        # a resumed run's j0 was made before), plus the learning curve's held-out points
        "evaluation_realisation_steps": eval_spend
        * (len(at) + (j0 is None) + math.ceil(K / cfg.eval_every)),
        "wall_s": wall,
        "training_realisations": K * budget.intensities * budget.realisations,
        "rollouts_per_iteration": budget.gain_sets * budget.intensities * budget.realisations,
        "objective_scale_j_ref": j_ref,
        "start_gains": ctl.gains_to_dict(controller, gains_numpy(start)),
        "tuned_gains": ctl.gains_to_dict(controller, tuned),
        "final_iterate_gains": ctl.gains_to_dict(controller, final),
        "selected": selected,
        "train_objective_candidates": j_train,
        "heldout_objective_final_iterate": float(at["heldout", "final"].objective),
        "train": summ["train"],
        "heldout": summ["heldout"],
        "heldout_ratio": hb / ha if ha > 0 else None,
        "heldout_point_start": point["start"],
        "heldout_point": point[selected],
        "heldout_l2_error_ratio": error_ratio(point["start"], point[selected]),
        "wall_time_s": wall,
        "history_columns": columns,
        "history": history,
        "fingerprint": fp,
    }
    save(K, result)
    return result


def have_evosax() -> bool:
    """Whether evosax (the optional `tune` extra, the ES method's OpenES) is installed."""
    import importlib.util

    return importlib.util.find_spec("evosax") is not None


def check_es_available(cfg, names) -> None:
    """ConfigError when a controller to tune uses the ES method and evosax is not installed
    (pip install 'coaxjax[tune]'), before anything is written."""
    es = [n for n in names if cfg.method_for(n) == "es"]
    if es and not have_evosax():
        key = f"methods.{es[0]}" if dict(cfg.methods).get(es[0]) == "es" else "tuning.method"
        raise ConfigError(cfg.source, key, f"the evolution strategy ({', '.join(es)}) needs "
                          "evosax, the optional `tune` extra: pip install 'coaxjax[tune]' (make "
                          "test and make tune install it), or tune these with method = "
                          '"gradient"')  # fmt: skip


def check_risk(cfg, names) -> None:
    """ConfigError when the objective is CVaR and a controller to tune trains each gain set on
    so few gusts per intensity that their CVaR is their mean (TuneConfig.cvar_is_mean: the ES
    with one gust per gain set), before anything is written. The Pareto study's CVaR
    comparison leaves such a law out instead (coaxjax.tune.pareto)."""
    flat = [n for n in names if cfg.objective.risk == "cvar" and cfg.cvar_is_mean(n)]
    if flat:
        n = cfg.budget_for(flat[0]).realisations
        alpha = cfg.objective.cvar_level
        raise ConfigError(cfg.source, "objective.risk", f"CVaR at cvar_level = {alpha:g} of the "
                          f"{n} gust(s) per intensity that each gain set of {', '.join(flat)} "
                          "trains on is their mean, so the objective would not be CVaR: give "
                          "each gain set more gusts (tuning.realisations, or es.realisations "
                          "for the ES within the budget; the tail needs ceil((1 - alpha) n) "
                          '< n), tune ES laws with method = "gradient", or use risk = '
                          '"mean"')  # fmt: skip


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
    pareto: int | None = None,
) -> dict[str, Any]:
    """`coaxjax tune`: tune one controller or 'all', each with the same budget; writes
    DIR/gains.toml (multi-controller format, loadable by controllers.load_gains), history.csv,
    summary.json, learning_curves.png, heldout_objective.png and the checkpoints
    DIR/checkpoints/<controller>.npz. Every input is validated before anything is written.
    max_iterations (API only) stops after that many iterations in this call (--resume goes on).
    DIR is the run directory of coaxjax.studies (lock, resume and overwrite rules, the
    manifest); with resume, a checkpoint whose bytes changed or that cannot be read is deleted
    and that controller is tuned from the start (listed in the summary's "warnings").
    pareto (--pareto K) or a [pareto] table in the config: the Pareto study instead
    (coaxjax.tune.pareto.run_pareto: every controller at K effort weights).
    """
    from coaxjax.simulate import resolve_controllers
    from coaxjax.studies import open_run

    cfg = load_tune_config(config, iterations, realisations, pareto)
    names = resolve_controllers(controller)
    check_es_available(cfg, names)
    check_risk(cfg, names)
    fps = {}
    for name in names:  # start gains are checked before anything is written
        start, fps[name] = _start(cfg, name)
        form = cfg.scenario.settings_for(name).get("form")
        make_parameterisation(name, start, cfg.max_log_ratio, cfg.gains or "defaults", form)
    tagged = [(n, None, fps[n]) for n in names]
    if cfg.pareto_weights:
        tagged = [
            (n, f"w{i}", _start(weight_config(cfg, w), n)[1])
            for n in names
            for i, w in enumerate(cfg.pareto_weights)
        ]
    # the run: each checkpoint's fingerprint (config, budget, start gains; coaxjax.studies)
    request = {"checkpoints": {n if t is None else f"{n}@{t}": fp for n, t, fp in tagged}}
    with open_run(out, "tune", request, resume=resume, overwrite=overwrite) as run:
        for name in request["checkpoints"] if run.continued else ():  # before any work
            _check_checkpoint(run, checkpoint_path(run.out, name), name.split("@")[0])
        if cfg.pareto_weights:
            summary = run_pareto(
                cfg, names, run.out, run.continued, progress, max_iterations, tune_controller
            )
        else:
            summary = _tune_all(cfg, names, run.out, run.continued, progress, max_iterations)
        return run.complete(summary)


def _check_checkpoint(run: Any, ck: Path, name: str) -> None:
    """A checkpoint a continued run will read: deleted, with a warning naming it, where its
    bytes differ from those the run recorded or it cannot be read (then `name` is tuned again
    from the start)."""
    if not ck.is_file():
        return
    rel = ck.relative_to(run.out).as_posix()
    why = None
    if rel in run.manifest["files"] and not run.verified(rel):
        why = "damaged checkpoint (not the bytes this run wrote)"
    else:  # written but not yet recorded (a kill between the two): read every array
        try:
            checkpoint_fingerprint(ck)
        except ValueError as err:
            why = str(err)
    if why is not None:
        run.warnings.append(f"{ck}: {why}; {name} is tuned again from the start")
        ck.unlink()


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
