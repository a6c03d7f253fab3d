"""Gain auto-tuning with optax (`coaxjax tune`, docs/tuning.md).

Objective, per gust realisation i (units chosen so the terms are comparable, docs/tuning.md):
  c_i = L2[e_roll]^2 + L2[e_pitch]^2                                  [deg^2], eq. (54)
        + lambda ((L2[u_roll] / u_max_roll)^2 + (L2[u_pitch] / u_max_pitch)^2)   eq. (55),
          effort as a fraction of the torque limit, lambda in deg^2
        + w_pos rms_position_error^2                                  w_pos in deg^2 / m^2
  a failed realisation costs P (1 + lost) instead, P = failure_penalty [deg^2] and lost =
  (T - t_fail) / (T - t0) the flight lost in window lengths (above 1 for a failure before t0,
  burn-in included): penalised, never dropped, the earlier the more.
J = mean over the training intensities of a risk measure over the N realisations at each:
the mean, or CVaR_alpha = mean of the worst ceil((1 - alpha) N) costs (Rockafellar & Uryasev
2000, empirical distribution).

Parameterisation (`make_parameterisation`): theta = log(gain / start gain), so every gain stays
positive and every parameter is O(1) whatever its unit. Constraints are built in: nested
saturation tunes a2_margin > 0 of a2 = 2 a1 + a2_margin (its GAS condition a2 > 2 a1, eq. 25);
smc2 tunes beta1 - beta2 > 0 (its reaching condition) and its differentiator's L as a ratio to
beta1 + beta2; hosm tunes L as a ratio to alpha (L bounds |s'''| = alpha |psi|); Levant's
differentiator coefficients lambda_i L^(i/(n+1)) stay tied to the one L (Levant 2003). Each
update is projected onto |theta| <= max_log_ratio (gains within exp(max_log_ratio) of start).

Optimizer: optax.chain(zero_nans, clip_by_global_norm, adam(schedule)) over theta, on J / J_start.
Method "gradient": autodiff through the closed loop (forward mode by default: 4 to 8 parameters,
memory independent of the horizon; reverse mode selectable) with the sign functions smoothed by
a boundary layer eps (`make_batch_rollout(..., eps=eps)`); eps is a static Python float closed
over by the controller factory, so the shrinking boundary layer is a few discrete stages, each
its own compilation. Method "es": evosax's OpenES (antithetic evolution-strategy estimate of
the gradient of the true law, eps = 0) with the same chain as its optimizer. Every evaluation
uses the true law; results are reported on held-out gust seeds disjoint from the training seeds.

Budget: every controller and method simulates the same number of realisation-steps
(`TuneConfig.budget_for`; the ES runs its 2P gain sets on fewer gusts per step), counted where
the rollout is called; the returned gains are the better of the hand gains and the final
iterate on the training objective. `pareto`: error-effort fronts over K effort weights.

Modules: `config` (configs/tuning/*.toml -> TuneConfig, Budget), `objective` (cost, risk,
keys, spend ledger), `parameterisation` (theta <-> gains), `steps` (optimizer, gradient and
evosax OpenES steps), `checkpoint` (resume), `outputs` (summaries and result files), `pareto`
(fronts, equal-effort comparison, CVaR against mean), `run` (the loop and `run_tune`). Every public
name is re-exported here: `from coaxjax.tune import run_tune, ObjectiveSpec, ...` keeps working.
"""

from __future__ import annotations

from coaxjax.tune.checkpoint import (
    HISTORY_FIELDS,
    checkpoint_fingerprint,
    checkpoint_path,
    load_checkpoint,
    save_checkpoint,
)
from coaxjax.tune.config import (
    AD_MODES,
    DEFAULT_CONFIG,
    ES_STREAM,
    MAX_INTENSITY,
    METHODS,
    PARETO_RANGE,
    RISKS,
    SCHEDULES,
    TUNE_KEYS,
    Budget,
    ObjectiveSpec,
    TuneConfig,
    load_tune_config,
    pareto_weights,
)
from coaxjax.tune.objective import (
    Evaluation,
    SpendLedger,
    evaluation_keys,
    make_cost,
    realisation_cost,
    risk_measure,
    traced_spend,
    training_keys,
)
from coaxjax.tune.outputs import (
    error_ratio,
    gains_numpy,
    heldout_point,
    summarize_evaluation,
    write_outputs,
)
from coaxjax.tune.parameterisation import (
    Parameterisation,
    make_parameterisation,
    relations,
    uses_eps,
)
from coaxjax.tune.pareto import (
    equal_effort_table,
    error_at_effort,
    mark_front,
    risk_comparison,
    run_pareto,
)
from coaxjax.tune.run import run_tune, tune_controller
from coaxjax.tune.steps import (
    StepInfo,
    eps_stage,
    es_gradient,
    es_init,
    es_key,
    make_es_step,
    make_gradient_step,
    make_open_es,
    make_optimizer,
    make_schedule,
)

__all__ = [
    "AD_MODES",
    "Budget",
    "PARETO_RANGE",
    "SpendLedger",
    "equal_effort_table",
    "error_at_effort",
    "error_ratio",
    "es_init",
    "heldout_point",
    "make_open_es",
    "mark_front",
    "pareto_weights",
    "risk_comparison",
    "run_pareto",
    "traced_spend",
    "DEFAULT_CONFIG",
    "ES_STREAM",
    "Evaluation",
    "HISTORY_FIELDS",
    "MAX_INTENSITY",
    "METHODS",
    "ObjectiveSpec",
    "Parameterisation",
    "RISKS",
    "SCHEDULES",
    "StepInfo",
    "TUNE_KEYS",
    "TuneConfig",
    "checkpoint_fingerprint",
    "checkpoint_path",
    "eps_stage",
    "es_gradient",
    "es_key",
    "evaluation_keys",
    "gains_numpy",
    "load_checkpoint",
    "load_tune_config",
    "make_cost",
    "make_es_step",
    "make_gradient_step",
    "make_optimizer",
    "make_parameterisation",
    "relations",
    "make_schedule",
    "realisation_cost",
    "risk_measure",
    "run_tune",
    "save_checkpoint",
    "summarize_evaluation",
    "training_keys",
    "tune_controller",
    "uses_eps",
    "write_outputs",
]
